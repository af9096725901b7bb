//! The `sdc` tool: command-line interface and the desktop explorer ([`gui`]).
//!
//! `main.rs` only forwards `argv` to [`main_with_args`], so tests drive the very same code.

pub mod args;
pub mod breakdown_text;
pub mod cli;
pub mod commands;
pub mod compute;
pub mod gui;
pub mod headless;
pub mod jobs;
pub mod rerun_out;
pub mod sample;
pub mod table;

use std::ffi::OsString;
use std::process::ExitCode;

/// Runs the tool; errors are printed as one line on stderr with a non-zero exit code.
pub fn main_with_args<I, T>(args: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    use clap::Parser;
    let cli = match cli::Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            // clap prints help/version to stdout (exit 0) and usage errors to stderr (exit 2).
            let _ = e.print();
            return ExitCode::from(e.exit_code().clamp(0, 255) as u8);
        }
    };
    match cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            let msg = error_text(&err);
            eprintln!("error: {msg}");
            ExitCode::FAILURE
        }
    }
}

/// An error and its causes on one line, each cause once: many errors already name their
/// source in their own text (`X: cannot read: …`), which `{:#}` would repeat.
pub fn error_text(err: &anyhow::Error) -> String {
    let mut msg = err.to_string();
    for cause in err.chain().skip(1) {
        let c = cause.to_string();
        if !msg.contains(&c) {
            msg.push_str(": ");
            msg.push_str(&c);
        }
    }
    msg.replace('\n', " ")
}
