//! `sdc describe`: the dense descriptor of each image written as a NumPy `.npy` array, for
//! matchers and analyses outside SDC Explorer (`np.load`); optionally the maps' PCA as PNG,
//! one projection fitted on all the images so that corresponding pixels look alike.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use sdc_engine::analysis::Pca;
use sdc_engine::descriptor::{stored, Distance, FeatureMap, Features};
use sdc_engine::io::{self, Limits};
use sdc_engine::{budget, report, viz};

use crate::args::DescriptorArgs;

#[derive(Debug, clap::Args)]
pub struct DescribeArgs {
    /// Images to describe (PNG, JPEG, PPM / PGM): each gets `<stem>.<descriptor>.npy` in
    /// --out, an array of shape (height, width, dim): float32 for float descriptors, the
    /// packed bits as uint8 for census and BRIEF (`np.unpackbits(a, axis=2,
    /// bitorder='little')`).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    #[command(flatten)]
    pub descriptor: DescriptorArgs,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write `<stem>.<descriptor>.pca.png`: the three leading principal components as
    /// RGB, one projection fitted on all the images.
    #[arg(long)]
    pub pca: bool,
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
fn layout(map: &FeatureMap) -> String {
    match &map.features {
        Features::Float(_) => format!(
            "{} float32 per pixel, compared with {}",
            map.dim(),
            distance_name(map.distance)
        ),
        Features::Binary { bits, .. } => format!(
            "{} bits as {} uint8 per pixel, compared with hamming",
            bits,
            bits.div_ceil(8)
        ),
    }
}

pub(crate) fn distance_name(d: Distance) -> &'static str {
    match d {
        Distance::L1 => "l1",
        Distance::L2 => "l2",
        Distance::Hamming => "hamming",
    }
}

pub fn run(args: &DescribeArgs) -> Result<()> {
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
        // The maps are held together for the shared projection.
        let values_per_pixel = descriptor.dim().max(1) as u64;
        let bytes: u64 = images
            .iter()
            .map(|i| (i.len_pixels() as u64).saturating_mul(values_per_pixel * 4))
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
        stored::write_feature_map(&staging.path(npy), &map, true)?;
        eprintln!(
            "{}: {}x{}, {} -> {}",
            path.display(),
            map.width(),
            map.height(),
            layout(&map),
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
