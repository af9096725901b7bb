//! `sdc describe`: the dense descriptor of each image written as a NumPy `.npy` array, for
//! matchers and analyses outside SDC Explorer (`np.load`); optionally the maps' PCA as PNG,
//! one projection fitted on all the images so that corresponding pixels look alike.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use sdc_engine::descriptor::{stored, Distance, FeatureMap, Features};
use sdc_engine::eval::analysis::Pca;
use sdc_engine::eval::report;
use sdc_engine::io::{self, Limits};
use sdc_engine::{budget, viz};

use crate::args::DescriptorArgs;
use crate::compute::PAIR_FILES;

#[derive(Debug, clap::Args)]
pub struct DescribeArgs {
    /// Images to describe (PNG, JPEG, PPM / PGM): each gets `<stem>.<descriptor>.npy` in
    /// --out, an array of shape (height, width, dim): float32 for float descriptors, the
    /// packed bits as uint8 for census and BRIEF (`np.unpackbits(a, axis=2,
    /// bitorder='little')`).
    #[arg(required_unless_present = "data", conflicts_with = "data")]
    pub images: Vec<PathBuf>,
    /// Every scene under this folder instead: each pair's maps go to
    /// `--out/<scene>[/<task>]/first.npy` and `second.npy` (the layout `sdc eval --data
    /// --features-dir` reads).
    #[arg(long)]
    pub data: Option<PathBuf>,
    #[command(flatten)]
    pub descriptor: DescriptorArgs,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write `<stem>.<descriptor>.pca.png`: the three leading principal components as
    /// RGB, one projection fitted on all the images.
    #[arg(long)]
    pub pca: bool,
    /// Store float maps as float16 (half the size; values rounded to 11 significant bits,
    /// so matcher results may move slightly). Binary maps are bits either way.
    #[arg(long)]
    pub float16: bool,
    /// Replace existing files in --out.
    #[arg(long)]
    pub overwrite: bool,
}

/// The output names of `image`: the array and the PCA picture.
fn output_names(image: &Path, descriptor: &str) -> Result<(String, String)> {
    let stem = image
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty())
        .with_context(|| format!("{}: not a file name", image.display()))?;
    Ok((
        format!("{stem}.{descriptor}.npy"),
        format!("{stem}.{descriptor}.pca.png"),
    ))
}

/// How a map is stored and compared, for the summary line.
fn layout(map: &FeatureMap, float16: bool) -> String {
    match &map.features {
        Features::Float(_) => format!(
            "{} {} per pixel, compared with {}",
            map.dim(),
            if float16 { "float16" } else { "float32" },
            distance_name(map.distance)
        ),
        Features::Binary { bits, .. } => format!(
            "{} bits as {} uint8 per pixel, compared with hamming",
            bits,
            bits.div_ceil(8)
        ),
    }
}

fn distance_name(d: Distance) -> &'static str {
    match d {
        Distance::L1 => "l1",
        Distance::L2 => "l2",
        Distance::Hamming => "hamming",
    }
}

const PAIR_PCA: [&str; 2] = ["first.pca.png", "second.pca.png"];

pub fn run(args: &DescribeArgs) -> Result<()> {
    if let Some(data) = &args.data {
        return run_data(args, data);
    }
    let name = args.descriptor.name().to_string();
    let mut names = Vec::new();
    let mut stems = BTreeSet::new();
    for image in &args.images {
        let (npy, png) = output_names(image, &name)?;
        if !stems.insert(npy.clone()) {
            bail!(
                "{}: another image of the same name is listed; both would be written to {npy}",
                image.display()
            );
        }
        names.push((npy, png));
    }
    let mut all: Vec<&str> = names.iter().map(|(n, _)| n.as_str()).collect();
    if args.pca {
        all.extend(names.iter().map(|(_, p)| p.as_str()));
    }
    // Refused before computing: existing outputs, unreadable images, a wrong descriptor.
    report::check_outputs(&args.out, &all, args.overwrite)?;
    let limits = Limits::default();
    let images = args
        .images
        .iter()
        .map(|p| Ok(io::read_image(p, &limits)?.image))
        .collect::<Result<Vec<_>>>()?;
    let (descriptor, weights) = args.descriptor.build()?;
    if args.pca {
        // The maps are held together for the shared projection: floats, or 64-bit words
        // of packed bits.
        let bytes_per_pixel = match descriptor.distance() {
            Distance::Hamming => descriptor.dim().div_ceil(64) * 8,
            Distance::L1 | Distance::L2 => descriptor.dim() * 4,
        } as u64;
        let bytes: u64 = images
            .iter()
            .map(|i| (i.len_pixels() as u64).saturating_mul(bytes_per_pixel))
            .sum();
        budget::check(
            &format!("--pca over {} maps of `{name}`", images.len()),
            bytes,
            None,
            "describe fewer images per run, or leave out --pca",
        )?;
    }
    let staging = report::Staging::new(&args.out, &all, args.overwrite)?;
    let mut maps = Vec::new();
    for ((path, image), (npy, _)) in args.images.iter().zip(&images).zip(&names) {
        let map = descriptor.describe(image)?;
        stored::write_feature_map(&staging.path(npy), &map, args.float16, true)?;
        eprintln!(
            "{}: {}x{}, {} -> {}",
            path.display(),
            map.width(),
            map.height(),
            layout(&map, args.float16),
            args.out.join(npy).display()
        );
        if args.pca {
            maps.push(map);
        }
    }
    if args.pca {
        let refs: Vec<&FeatureMap> = maps.iter().collect();
        let pca = Pca::fit(&refs, 4000, 0).with_context(|| format!("{name}: empty feature map"))?;
        for (map, (_, png)) in maps.iter().zip(&names) {
            viz::write_png(&staging.path(png), &pca.to_rgb(map), true)?;
        }
    }
    staging.commit(&all, &all)?;
    if let Some(w) = weights {
        eprintln!("{name} weights: {w}");
    }
    Ok(())
}

/// `--data`: every pair under `data` into `--out/<scene>[/<task>]/`, scene by scene; a scene
/// that fails is reported and the others go on (the exit status says some failed).
fn run_data(args: &DescribeArgs, data: &Path) -> Result<()> {
    let found = sdc_engine::scene::discover_scenes(data);
    if found.is_empty() {
        bail!("{}: no scenes found", data.display());
    }
    let mut names: Vec<&str> = PAIR_FILES.to_vec();
    if args.pca {
        names.extend(PAIR_PCA);
    }
    for f in &found {
        report::check_outputs(&f.out_dir(&args.out), &names, args.overwrite)?;
    }
    let (descriptor, weights) = args.descriptor.build()?;
    let limits = Limits::default();
    let mut failed = 0;
    for f in &found {
        let dir = f.out_dir(&args.out);
        let one = || -> Result<String> {
            let scene = f.load(&limits)?;
            let staging = report::Staging::new(&dir, &names, args.overwrite)?;
            let maps = [&scene.first, &scene.second].map(|i| descriptor.describe(i));
            let [a, b] = maps;
            let maps = [a?, b?];
            for (map, file) in maps.iter().zip(PAIR_FILES) {
                stored::write_feature_map(&staging.path(file), map, args.float16, true)?;
            }
            if args.pca {
                let pca = Pca::fit(&[&maps[0], &maps[1]], 4000, 0).context("empty feature map")?;
                for (map, file) in maps.iter().zip(PAIR_PCA) {
                    viz::write_png(&staging.path(file), &pca.to_rgb(map), true)?;
                }
            }
            staging.commit(&names, &names)?;
            Ok(format!(
                "{}x{} {} pair, {}",
                scene.width(),
                scene.height(),
                scene.task,
                layout(&maps[0], args.float16)
            ))
        };
        match one() {
            Ok(what) => eprintln!("{}: {what} -> {}", f.name, dir.display()),
            Err(e) => {
                eprintln!("error: {}: {}", f.name, crate::error_text(&e));
                failed += 1;
            }
        }
    }
    if let Some(w) = weights {
        eprintln!("{} weights: {w}", args.descriptor.name());
    }
    if failed > 0 {
        bail!("{failed} of {} pairs failed (see above)", found.len());
    }
    Ok(())
}
