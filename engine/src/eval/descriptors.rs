//! Descriptor evaluation on triplets, as the paper's Table 1 and Figure 5:
//!
//! * **accuracy**: % of triplets with `d(ref, pos) < d(ref, neg)`;
//! * **ROC**: every triplet split into a positive and a negative pair, TPR over FPR for all
//!   thresholds ("match" if the distance is at most the threshold), with the area under the
//!   curve (ties counted half) and the FPR at 95 % TPR;
//! * **robustness** (Bailer et al. 2017): for each positive pair, every candidate within
//!   distance `r` of the correct match competes with it — along the epipolar line for stereo,
//!   in the disc for flow; robustness(r) = % of references whose correct match is strictly
//!   closer than all of them (falls with r). **robustness_at(r)** uses only the candidates *at*
//!   distance r (rounded: `r - 1 < |o| <= r`), which is the curve that rises with the distance
//!   as in the paper's Figure 5.
//!
//! Float descriptors are sampled bilinearly at sub-pixel positions; binary ones at the nearest
//! pixel. Robustness works on the pixel grid: the positive rounded to the nearest pixel and
//! candidates at integer offsets from it.

use crate::descriptor::{float_distance, hamming, Distance, FeatureMap, Features};
use crate::scene::triplets::Triplet;
use crate::scene::Task;

/// A descriptor vector read from a feature map.
#[derive(Debug, Clone, PartialEq)]
pub enum Vector {
    Float(Vec<f32>),
    Binary(Vec<u64>),
}

/// The descriptor at a sub-pixel position (clamped into the image).
pub fn vector_at(f: &FeatureMap, p: (f32, f32)) -> Vector {
    let (w, h) = (f.width(), f.height());
    let x = p.0.clamp(0.0, (w - 1) as f32);
    let y = p.1.clamp(0.0, (h - 1) as f32);
    match &f.features {
        Features::Float(img) => {
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = (x - x0 as f32, y - y0 as f32);
            let mut v = vec![0f32; img.channels()];
            for (px, wt) in [
                (img.pixel(x0, y0), (1.0 - fx) * (1.0 - fy)),
                (img.pixel(x1, y0), fx * (1.0 - fy)),
                (img.pixel(x0, y1), (1.0 - fx) * fy),
                (img.pixel(x1, y1), fx * fy),
            ] {
                if wt != 0.0 {
                    for (a, b) in v.iter_mut().zip(px) {
                        *a += wt * b;
                    }
                }
            }
            Vector::Float(v)
        }
        Features::Binary { words, .. } => {
            Vector::Binary(words.pixel(x.round() as usize, y.round() as usize).to_vec())
        }
    }
}

/// Distance between two vectors of the same descriptor.
pub fn distance(a: &Vector, b: &Vector, metric: Distance) -> f32 {
    match (a, b) {
        (Vector::Float(p), Vector::Float(q)) => float_distance(p, q, metric),
        (Vector::Binary(p), Vector::Binary(q)) => hamming(p, q),
        _ => f32::INFINITY,
    }
}

/// Distance between a vector and the descriptor at integer pixel `(x, y)` of `f`, without
/// allocating (the robustness inner loop).
fn distance_to_pixel(a: &Vector, f: &FeatureMap, x: usize, y: usize) -> f32 {
    match (a, &f.features) {
        (Vector::Float(p), Features::Float(img)) => float_distance(p, img.pixel(x, y), f.distance),
        (Vector::Binary(p), Features::Binary { words, .. }) => hamming(p, words.pixel(x, y)),
        _ => f32::INFINITY,
    }
}

/// Positive and negative pair distances of triplets.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PairDistances {
    pub positive: Vec<f32>,
    pub negative: Vec<f32>,
}

impl PairDistances {
    /// Distances of `triplets` between feature maps of the first and second image.
    pub fn from_triplets(first: &FeatureMap, second: &FeatureMap, triplets: &[Triplet]) -> Self {
        let mut out = Self::default();
        for t in triplets {
            let r = vector_at(first, t.reference);
            out.positive
                .push(distance(&r, &vector_at(second, t.positive), first.distance));
            out.negative
                .push(distance(&r, &vector_at(second, t.negative), first.distance));
        }
        out
    }

    pub fn extend(&mut self, other: PairDistances) {
        self.positive.extend(other.positive);
        self.negative.extend(other.negative);
    }

    /// % of triplets whose positive is strictly closer than their negative.
    pub fn accuracy(&self) -> f64 {
        if self.positive.is_empty() {
            return 0.0;
        }
        let ok = self
            .positive
            .iter()
            .zip(&self.negative)
            .filter(|(p, n)| p < n)
            .count();
        100.0 * ok as f64 / self.positive.len() as f64
    }
}

/// ROC curve of pair distances.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Roc {
    /// `(fpr, tpr)` from (0, 0) to (1, 1), at most ~`max_points` points.
    pub points: Vec<(f64, f64)>,
    pub auc: f64,
    /// FPR at the smallest threshold reaching 95 % TPR.
    pub fpr95: f64,
}

/// ROC of `positive` (should be small) against `negative` distances.
pub fn roc(positive: &[f32], negative: &[f32], max_points: usize) -> Roc {
    let (np, nn) = (positive.len(), negative.len());
    if np == 0 || nn == 0 {
        return Roc {
            points: vec![(0.0, 0.0), (1.0, 1.0)],
            auc: 0.5,
            fpr95: 1.0,
        };
    }
    let mut all: Vec<(f32, bool)> = positive
        .iter()
        .map(|&d| (d, true))
        .chain(negative.iter().map(|&d| (d, false)))
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut points = vec![(0.0, 0.0)];
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut auc = 0.0;
    let mut fpr95 = 1.0;
    let mut found95 = false;
    let mut i = 0;
    let step = (all.len() / max_points.max(2)).max(1);
    let mut since = 0;
    while i < all.len() {
        // All pairs at the same distance switch at the same threshold.
        let d = all[i].0;
        let (mut dtp, mut dfp) = (0, 0);
        // Equal in the total order (a NaN equals itself here, so the loop always advances).
        while i < all.len() && all[i].0.total_cmp(&d).is_eq() {
            if all[i].1 {
                dtp += 1;
            } else {
                dfp += 1;
            }
            i += 1;
        }
        let (tpr0, fpr0) = (tp as f64 / np as f64, fp as f64 / nn as f64);
        tp += dtp;
        fp += dfp;
        let (tpr, fpr) = (tp as f64 / np as f64, fp as f64 / nn as f64);
        auc += (fpr - fpr0) * (tpr + tpr0) / 2.0;
        if !found95 && tpr >= 0.95 {
            fpr95 = fpr;
            found95 = true;
        }
        since += dtp + dfp;
        if since >= step || i == all.len() {
            points.push((fpr, tpr));
            since = 0;
        }
    }
    Roc { points, auc, fpr95 }
}

/// Integer offsets `o` with `r - 1 < |o| <= r` (flow) or `(±r, 0)` (stereo).
fn ring(task: Task, r: usize) -> Vec<(isize, isize)> {
    let r = r as isize;
    match task {
        Task::Stereo => vec![(-r, 0), (r, 0)],
        Task::Flow => {
            let mut v = Vec::new();
            for dy in -r..=r {
                for dx in -r..=r {
                    let q = dx * dx + dy * dy;
                    if q > (r - 1) * (r - 1) && q <= r * r {
                        v.push((dx, dy));
                    }
                }
            }
            v
        }
    }
}

/// Robustness counts for radii `1..=max_radius`: `robust[r - 1]` references of `total` whose
/// correct match beats every candidate within `r`, `robust_at[r - 1]` those beating every
/// candidate at distance `r`.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustnessCounts {
    pub robust: Vec<usize>,
    pub robust_at: Vec<usize>,
    pub total: usize,
}

fn percent_curve(counts: &[usize], total: usize) -> Vec<(usize, f64)> {
    counts
        .iter()
        .enumerate()
        .map(|(i, &n)| {
            let p = if total == 0 {
                0.0
            } else {
                100.0 * n as f64 / total as f64
            };
            (i + 1, p)
        })
        .collect()
}

impl RobustnessCounts {
    pub fn new(max_radius: usize) -> Self {
        Self {
            robust: vec![0; max_radius],
            robust_at: vec![0; max_radius],
            total: 0,
        }
    }

    pub fn add(&mut self, other: &RobustnessCounts) {
        for (a, b) in self.robust.iter_mut().zip(&other.robust) {
            *a += b;
        }
        for (a, b) in self.robust_at.iter_mut().zip(&other.robust_at) {
            *a += b;
        }
        self.total += other.total;
    }

    /// `(r, percent)` for r = 1 ..= max_radius, candidates within `r`.
    pub fn curve(&self) -> Vec<(usize, f64)> {
        percent_curve(&self.robust, self.total)
    }

    /// `(r, percent)` for r = 1 ..= max_radius, candidates at distance `r`.
    pub fn curve_at(&self) -> Vec<(usize, f64)> {
        percent_curve(&self.robust_at, self.total)
    }
}

/// Robustness of the positive pairs of `triplets` (see the module docs).
pub fn robustness(
    first: &FeatureMap,
    second: &FeatureMap,
    triplets: &[Triplet],
    task: Task,
    max_radius: usize,
) -> RobustnessCounts {
    use rayon::prelude::*;
    let rings: Vec<Vec<(isize, isize)>> = (1..=max_radius).map(|r| ring(task, r)).collect();
    let (w, h) = (second.width() as isize, second.height() as isize);
    let per: Vec<Vec<bool>> = triplets
        .par_iter()
        .map(|t| {
            let r = vector_at(first, t.reference);
            let (px, py) = (t.positive.0.round() as isize, t.positive.1.round() as isize);
            let d0 = distance(
                &r,
                &vector_at(second, (px as f32, py as f32)),
                first.distance,
            );
            // ring_ok[i]: the correct match beats every candidate at distance i + 1.
            rings
                .iter()
                .map(|offs| {
                    !offs.iter().any(|&(dx, dy)| {
                        let (x, y) = (px + dx, py + dy);
                        x >= 0
                            && y >= 0
                            && x < w
                            && y < h
                            && distance_to_pixel(&r, second, x as usize, y as usize) <= d0
                    })
                })
                .collect::<Vec<bool>>()
        })
        .collect();
    let mut counts = RobustnessCounts::new(max_radius);
    counts.total = per.len();
    for ring_ok in per {
        let mut all_so_far = true;
        for (i, ok) in ring_ok.into_iter().enumerate() {
            all_so_far &= ok;
            counts.robust[i] += usize::from(all_so_far);
            counts.robust_at[i] += usize::from(ok);
        }
    }
    counts
}

/// Results of one descriptor over a set of scenes (what `sdc triplets --json` prints for it).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DescriptorReport {
    /// % of triplets with the positive closer than the negative.
    pub accuracy: f64,
    pub auc: f64,
    pub fpr95: f64,
    /// `[r, percent]` for r = 1 ..= max radius: candidates within r (falls with r).
    pub robustness: Vec<(usize, f64)>,
    /// `[r, percent]`: candidates at distance r (rises with r, the paper's Figure 5).
    pub robustness_at: Vec<(usize, f64)>,
    pub triplets: usize,
    /// Seconds spent describing the images.
    pub describe_seconds: f64,
    #[serde(skip)]
    pub roc: Vec<(f64, f64)>,
    /// Accuracy and AUC per bin of the reference pixels' texture, distance to a GT
    /// discontinuity and GT magnitude ([`evaluate_sources_binned`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub breakdown: Option<Vec<TripletBreakdown>>,
}

/// The triplets of one bin of a [`crate::eval::breakdown::Criterion`] (by their reference pixel).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TripletBin {
    /// As [`crate::eval::breakdown::BinMetrics::label`].
    pub label: String,
    pub triplets: usize,
    /// `None` without triplets.
    pub accuracy: Option<f64>,
    pub auc: Option<f64>,
}

/// One criterion's triplet bins.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TripletBreakdown {
    pub criterion: crate::eval::breakdown::Criterion,
    pub bins: Vec<TripletBin>,
}

/// Settings of [`evaluate_descriptors`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DescriptorEvalConfig {
    /// Triplets over all scenes (split evenly, at least one scene's share each).
    pub triplets: crate::scene::triplets::TripletConfig,
    /// Largest robustness radius. Default 100.
    pub max_radius: usize,
    /// Triplets per scene used for robustness (the most expensive part). Default 500.
    pub robustness_triplets: usize,
}

impl Default for DescriptorEvalConfig {
    fn default() -> Self {
        Self {
            triplets: crate::scene::triplets::TripletConfig::default(),
            max_radius: 100,
            robustness_triplets: 500,
        }
    }
}

/// Samples the same triplets for every descriptor on every scene with ground truth and
/// evaluates them. Scenes without usable ground truth are skipped.
pub fn evaluate_descriptors(
    scenes: &[crate::scene::Scene],
    descriptors: &[&dyn crate::descriptor::Descriptor],
    config: &DescriptorEvalConfig,
) -> Result<Vec<(String, DescriptorReport)>, crate::descriptor::DescriptorError> {
    let sources: Vec<Source<'_>> = descriptors.iter().map(|d| Source::Descriptor(*d)).collect();
    evaluate_sources(scenes, &sources, config)
}

/// What [`evaluate_sources`] measures.
#[derive(Clone, Copy)]
pub enum Source<'a> {
    /// A descriptor, run on each scene's two images.
    Descriptor(&'a dyn crate::descriptor::Descriptor),
    /// Feature maps computed already (e.g. read from `.npy` files): one `[first, second]`
    /// pair per scene of the list, in its order, each of its scene's size.
    Maps {
        name: &'a str,
        maps: &'a [[&'a FeatureMap; 2]],
    },
    /// Feature maps read scene by scene, so one scene's are in memory at a time: `load`
    /// gets the scene's index in the list (and says what failed, e.g. a missing file).
    Load {
        name: &'a str,
        load: &'a (dyn Fn(usize) -> Result<[FeatureMap; 2], String> + Sync),
    },
}

impl std::fmt::Debug for Source<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Descriptor(d) => write!(f, "Descriptor({})", d.name()),
            Self::Maps { name, maps } => write!(f, "Maps({name}, {} pairs)", maps.len()),
            Self::Load { name, .. } => write!(f, "Load({name})"),
        }
    }
}

/// [`evaluate_descriptors`] on descriptors and feature maps computed elsewhere alike: the
/// same triplets for all of them.
pub fn evaluate_sources(
    scenes: &[crate::scene::Scene],
    sources: &[Source<'_>],
    config: &DescriptorEvalConfig,
) -> Result<Vec<(String, DescriptorReport)>, crate::descriptor::DescriptorError> {
    evaluate_sources_binned(scenes, sources, config, None)
}

/// [`evaluate_sources`] with, given `bins`, each report's accuracy and AUC per bin of the
/// reference pixels ([`crate::eval::breakdown`]: texture, distance to a GT discontinuity, GT
/// magnitude): is a descriptor itself weaker in flat regions or near discontinuities, or only
/// inside a matcher?
pub fn evaluate_sources_binned(
    scenes: &[crate::scene::Scene],
    sources: &[Source<'_>],
    config: &DescriptorEvalConfig,
    bins: Option<&crate::eval::breakdown::BreakdownConfig>,
) -> Result<Vec<(String, DescriptorReport)>, crate::descriptor::DescriptorError> {
    let failed = |name: &str, message: String| crate::descriptor::DescriptorError::Failed {
        descriptor: name.to_string(),
        message,
    };
    // Maps that do not fit their scene would be measured silently wrong.
    let check_pair = |name: &str, s: &crate::scene::Scene, pair: [&FeatureMap; 2]| {
        for m in pair {
            if (m.width(), m.height()) != s.first.size() {
                return Err(failed(
                    name,
                    format!(
                        "a feature map of {}x{} for scene `{}` of {}x{}",
                        m.width(),
                        m.height(),
                        s.name,
                        s.width(),
                        s.height()
                    ),
                ));
            }
        }
        pair[0]
            .check_same_kind(pair[1])
            .map_err(|e| failed(name, format!("scene `{}`: {e}", s.name)))
    };
    for source in sources {
        if let Source::Maps { name, maps } = source {
            if maps.len() != scenes.len() {
                return Err(failed(
                    name,
                    format!("{} map pairs for {} scenes", maps.len(), scenes.len()),
                ));
            }
            for (s, pair) in scenes.iter().zip(maps.iter()) {
                check_pair(name, s, *pair)?;
            }
        }
    }
    let usable: Vec<usize> = (0..scenes.len())
        .filter(|&i| scenes[i].gt.is_some())
        .collect();
    let per_scene = config.triplets.count.div_ceil(usable.len().max(1));
    let sampled: Vec<Vec<Triplet>> = usable
        .iter()
        .enumerate()
        .map(|(i, &s)| {
            let c = crate::scene::triplets::TripletConfig {
                count: per_scene,
                seed: config.triplets.seed.wrapping_add(i as u64),
                ..config.triplets
            };
            crate::scene::triplets::sample_triplets(&scenes[s], &c)
        })
        .collect();
    if sampled.iter().all(Vec::is_empty) {
        // Accuracy 0 / AUC 0.5 of an empty set would look like a (terrible) measurement.
        return Err(crate::descriptor::DescriptorError::NoTriplets {
            scenes: scenes
                .iter()
                .map(|s| s.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    // Each usable scene's pixel classes, made once for every source.
    let classes: Vec<Option<crate::eval::breakdown::PixelClasses>> = match bins {
        Some(b) => usable
            .iter()
            .map(|&i| crate::eval::breakdown::PixelClasses::of_scene(&scenes[i], b))
            .collect::<Result<_, _>>()
            .map_err(|e| failed("breakdown", e.to_string()))?,
        None => usable.iter().map(|_| None).collect(),
    };
    let mut out = Vec::new();
    for source in sources {
        let mut acc = Accumulator::new(config, bins);
        for ((&i, t), classes) in usable.iter().zip(&sampled).zip(&classes) {
            if t.is_empty() {
                continue;
            }
            let s = &scenes[i];
            let c = classes.as_ref();
            match source {
                Source::Descriptor(d) => {
                    let t0 = std::time::Instant::now();
                    let f1 = d.describe(&s.first)?;
                    let f2 = d.describe(&s.second)?;
                    acc.seconds += t0.elapsed().as_secs_f64();
                    acc.add(&f1, &f2, t, s.task, c);
                }
                Source::Maps { maps, .. } => acc.add(maps[i][0], maps[i][1], t, s.task, c),
                Source::Load { name, load } => {
                    let [a, b] = load(i).map_err(|m| failed(name, m))?;
                    check_pair(name, s, [&a, &b])?;
                    acc.add(&a, &b, t, s.task, c);
                }
            }
        }
        let name = match source {
            Source::Descriptor(d) => d.name(),
            Source::Maps { name, .. } | Source::Load { name, .. } => name,
        };
        // A NaN or infinite distance has no place in a ROC: it would be a silent wrong number.
        let all = acc.dist.positive.len() + acc.dist.negative.len();
        let bad = acc
            .dist
            .positive
            .iter()
            .chain(&acc.dist.negative)
            .filter(|d| !d.is_finite())
            .count();
        if bad > 0 {
            return Err(failed(
                name,
                format!(
                    "{bad} of {all} triplet distances are not finite (NaN or infinite features: \
                     check the weights or the feature values)"
                ),
            ));
        }
        out.push((name.to_string(), acc.finish()));
    }
    Ok(out)
}

/// Distances and robustness counts gathered over scenes, turned into a [`DescriptorReport`].
struct Accumulator {
    dist: PairDistances,
    rob: RobustnessCounts,
    seconds: f64,
    robustness_triplets: usize,
    max_radius: usize,
    /// With a breakdown: per criterion its edges and each bin's distances.
    bins: Option<Vec<BinDistances>>,
}

/// One criterion of a triplet breakdown: its bin edges and each bin's distances.
type BinDistances = (
    crate::eval::breakdown::Criterion,
    Vec<f32>,
    Vec<PairDistances>,
);

impl Accumulator {
    fn new(
        config: &DescriptorEvalConfig,
        bins: Option<&crate::eval::breakdown::BreakdownConfig>,
    ) -> Self {
        Self {
            dist: PairDistances::default(),
            rob: RobustnessCounts::new(config.max_radius),
            seconds: 0.0,
            robustness_triplets: config.robustness_triplets,
            max_radius: config.max_radius,
            bins: bins.map(|b| {
                crate::eval::breakdown::Criterion::ALL
                    .iter()
                    .map(|&c| {
                        let e = b.edges(c).to_vec();
                        let n = e.len() + 1;
                        (c, e, vec![PairDistances::default(); n])
                    })
                    .collect()
            }),
        }
    }

    /// Adds one scene's triplets; `classes`: the scene's pixel classes, for the breakdown.
    fn add(
        &mut self,
        f1: &FeatureMap,
        f2: &FeatureMap,
        t: &[Triplet],
        task: crate::scene::Task,
        classes: Option<&crate::eval::breakdown::PixelClasses>,
    ) {
        let d = PairDistances::from_triplets(f1, f2, t);
        if let (Some(bins), Some(classes)) = (self.bins.as_mut(), classes) {
            let (w, h) = (classes.width(), f1.height());
            // Each triplet's reference pixel, once for every criterion.
            let pixels: Vec<usize> = t
                .iter()
                .map(|tr| {
                    let x = (tr.reference.0.round().max(0.0) as usize).min(w - 1);
                    let y = (tr.reference.1.round().max(0.0) as usize).min(h - 1);
                    y * w + x
                })
                .collect();
            for (criterion, _, slots) in bins.iter_mut() {
                let Some(class) = classes.bins(*criterion) else {
                    continue;
                };
                for (k, &p) in pixels.iter().enumerate() {
                    if let Some(slot) = slots.get_mut(usize::from(class[p])) {
                        slot.positive.push(d.positive[k]);
                        slot.negative.push(d.negative[k]);
                    }
                }
            }
        }
        self.dist.extend(d);
        let n = t.len().min(self.robustness_triplets);
        self.rob
            .add(&robustness(f1, f2, &t[..n], task, self.max_radius));
    }

    fn finish(self) -> DescriptorReport {
        let r = roc(&self.dist.positive, &self.dist.negative, 200);
        DescriptorReport {
            accuracy: self.dist.accuracy(),
            auc: r.auc,
            fpr95: r.fpr95,
            robustness: self.rob.curve(),
            robustness_at: self.rob.curve_at(),
            triplets: self.dist.positive.len(),
            describe_seconds: self.seconds,
            roc: r.points,
            breakdown: self.bins.map(|bins| {
                bins.into_iter()
                    .map(|(criterion, edges, slots)| TripletBreakdown {
                        criterion,
                        bins: slots
                            .iter()
                            .enumerate()
                            .map(|(i, d)| {
                                let some = !d.positive.is_empty();
                                TripletBin {
                                    label: crate::eval::breakdown::bin_label(&edges, i),
                                    triplets: d.positive.len(),
                                    accuracy: some.then(|| d.accuracy()),
                                    auc: some.then(|| roc(&d.positive, &d.negative, 200).auc),
                                }
                            })
                            .collect(),
                    })
                    .collect()
            }),
        }
    }
}

/// [`evaluate_descriptors`] on one scene whose feature maps are already computed (the
/// explorer's curves): `maps` are `(name, first-image map, second-image map)`.
pub fn evaluate_feature_maps(
    scene: &crate::scene::Scene,
    maps: &[(&str, &FeatureMap, &FeatureMap)],
    config: &DescriptorEvalConfig,
) -> Vec<(String, DescriptorReport)> {
    let triplets = crate::scene::triplets::sample_triplets(scene, &config.triplets);
    maps.iter()
        .map(|(name, f1, f2)| {
            let mut acc = Accumulator::new(config, None);
            if !triplets.is_empty() {
                acc.add(f1, f2, &triplets, scene.task, None);
            }
            (name.to_string(), acc.finish())
        })
        .collect()
}

#[cfg(test)]
mod tests;
