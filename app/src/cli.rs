//! The top-level command line: the parser and the dispatch to [`crate::commands`].

use anyhow::Result;
use clap::{Parser, Subcommand};

use crate::commands::average::AverageArgs;
use crate::commands::bench::{BenchDescriptorArgs, BenchMatcherArgs, BenchTrainArgs};
use crate::commands::describe::DescribeArgs;
use crate::commands::eval_args::EvalArgs;
use crate::commands::explore::GuiArgs;
use crate::commands::export::ExportArgs;
use crate::commands::train::TrainArgs;
use crate::commands::triplets::TripletsArgs;

/// SDC Explorer: learned dense descriptors for stereo, optical flow and scene flow.
///
/// Without a subcommand `sdc` opens the explorer window (on the embedded sample, a scene folder,
/// or --left/--right); `sdc --headless --out DIR` renders the same app offscreen.
#[derive(Debug, Parser)]
#[command(name = "sdc", version, about, long_about = None, args_conflicts_with_subcommands = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    #[command(flatten)]
    pub gui: GuiArgs,
    /// Memory budget for everything sized by the input (cost volumes, feature maps), e.g.
    /// 1500M or 4G. Default: three quarters of the memory available at start. A request over
    /// it is refused with what would fit (a smaller --max-disp, a downscale).
    #[arg(long, global = true, value_name = "SIZE", value_parser = sdc_engine::budget::parse_size)]
    pub memory_budget: Option<u64>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Describe a pair, match it and compare with the ground truth. Without a pair, runs on the
    /// embedded sample scene (Middlebury 2003 cones).
    Eval(EvalArgs),
    /// Write the dense descriptor of each image as a NumPy .npy array (for matchers outside
    /// SDC Explorer), optionally with the maps' PCA as PNG.
    Describe(DescribeArgs),
    /// Evaluate descriptors on triplets sampled from the ground truth: accuracy, ROC (AUC,
    /// FPR at 95 % TPR) and robustness curves (the paper's Table 1 and Figure 5).
    Triplets(TripletsArgs),
    /// Train SDC, Tiny or one of Table 1's learned baselines on triplets from scenes with ground
    /// truth.
    Train(TrainArgs),
    /// Average several weights of one architecture (e.g. checkpoints of one run) into one.
    Average(AverageArgs),
    /// Write learned weights (the shipped ones, or --weights) as one .safetensors file for
    /// PyTorch (bench/sdc_torch.py) and --weights.
    Export(ExportArgs),
    /// Benchmarks (speed is measured here, not in tests).
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time dense description of a synthetic image: median of --repeat runs.
    Descriptor(BenchDescriptorArgs),
    /// Time one triplet training step (forward + backward + Adam) on the embedded sample.
    TrainStep(BenchTrainArgs),
    /// Time a stereo matcher on a synthetic pair (descriptor computed once, not timed).
    Matcher(BenchMatcherArgs),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    if let Some(bytes) = cli.memory_budget {
        sdc_engine::budget::set_default(bytes);
    }
    match cli.command {
        Some(Command::Eval(args)) => crate::commands::eval::run(&args),
        Some(Command::Describe(args)) => crate::commands::describe::run(&args),
        Some(Command::Triplets(args)) => crate::commands::triplets::run(&args),
        Some(Command::Train(args)) => crate::commands::train::run(&args),
        Some(Command::Average(args)) => crate::commands::average::run(&args),
        Some(Command::Export(args)) => crate::commands::export::run(&args),
        Some(Command::Bench(BenchCommand::Descriptor(args))) => {
            crate::commands::bench::descriptor(&args)
        }
        Some(Command::Bench(BenchCommand::TrainStep(args))) => {
            crate::commands::bench::train_step(&args)
        }
        Some(Command::Bench(BenchCommand::Matcher(args))) => crate::commands::bench::matcher(&args),
        None => crate::commands::explore::run(&cli.gui),
    }
}
