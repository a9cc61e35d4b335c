//! Calibration (schema `selfwire.calibration/1`): fit the critical length L_c
//! (and optionally the stripe anisotropy factor) to an observation by
//! simulating replicates of the observed culture on a grid of parameter
//! values.
//!
//! Statistics. Each field (one image, or one replicate of a net.json) is
//! reduced to a few numbers: the mean straight-line connection length (the
//! paper's histogram, section 5), the total neurite length, and, when the
//! anisotropy is fitted, the stripe alignment. The connection lengths alone
//! hardly pin L_c down: on 40 cells at the paper's density the mean length
//! moves about 10 um per factor sqrt(2) in L_c while one field's mean scatters
//! by about 8 um between replicates, so one image constrains L_c to about
//! +-30 % (one standard deviation). L_c also sets how far a walker can grow
//! (its primed energy is proportional to L_c), and the total neurite length
//! moves about 2.5 of its replicate standard deviations per factor sqrt(2):
//! it carries about four times the information. `--statistics` chooses the
//! set; the Wasserstein distance of the lengths is reported at every grid
//! point for reference.
//!
//! Objective. Replicate k of every grid point runs on RNG stream
//! [`CRN_STREAM_BASE`] + k (common random numbers). In this model replicates
//! decorrelate within a few hours of simulated time, so the grid points'
//! noise is nearly independent, and a minimum picked from the noisy grid
//! means (as the first version did, with a parabola through the five points
//! around it) follows the noise. Instead each statistic's mean, and the
//! covariance of the statistics across replicates, is smoothed over the whole
//! grid by a local quadratic regression (tricube kernel, in log L_c and
//! linearly in the anisotropy). The objective is the synthetic-likelihood
//! chi-square `(o - mu(theta))' [S(theta) (1/n_obs + 1/R)]^-1 (o - mu(theta))`
//! of the observed statistics o (averaged over its n_obs fields), evaluated
//! on a fine grid and minimised there.
//!
//! Uncertainty. The 95 % interval is the profile interval where the
//! chi-square is within 3.84 of its minimum; a bootstrap (replicates resampled
//! at every grid point, the observed statistics redrawn from the fitted
//! covariance) gives the standard deviation and a percentile interval. The
//! minimum chi-square is also a goodness-of-fit test: when the statistics
//! cannot be matched together (for example a segmentation that misses long
//! connections or merges bundled neurites), calibrate says so. A minimum or
//! an interval reaching the edge of the grid is flagged, and an anisotropy
//! whose profile interval spans (nearly) the whole grid is reported as not
//! identified by the observation.

use super::{knobs, Variant};
use crate::compare::{stats, Input};
use crate::culture::{Contacts, Culture};
use crate::error::{Error, Result};
use crate::network::{Fate, Replicate};
use crate::sim::Params;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Schema name of calibration files.
pub const CALIBRATION_SCHEMA: &str = "selfwire.calibration/1";

/// Bootstrap resamples of the objective surface.
pub const CALIBRATION_RESAMPLES: usize = 200;

/// Replicate k of every grid point runs on RNG stream `CRN_STREAM_BASE + k`.
/// The offset keeps calibration replicates apart from the streams 0, 1, ... of
/// a net.json simulated with the same seed, which would otherwise reproduce
/// the observation exactly at the true parameters.
pub const CRN_STREAM_BASE: u64 = 1 << 40;

/// Chi-square quantile for a 95 % profile interval of one parameter.
pub const PROFILE_CHI2_95: f64 = 3.841_458_820_694_124;

/// Points of the fine evaluation grid along log L_c and along the anisotropy.
const FINE_LC: usize = 241;
const FINE_AN: usize = 61;

/// A number calibrate matches between observation and simulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Statistic {
    /// Mean straight-line length of the distinct connected soma pairs, um.
    MeanLength,
    /// Length of the neurites present at the end, per soma, um.
    NeuriteLength,
    /// Stripe alignment order parameter.
    Alignment,
}

impl Statistic {
    /// The name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Statistic::MeanLength => "mean-length",
            Statistic::NeuriteLength => "neurite-length-per-soma",
            Statistic::Alignment => "alignment",
        }
    }

    /// Parse a comma list of `length` / `mean-length`, `neurite` /
    /// `neurite-length` and `alignment`.
    pub fn parse_list(spec: &str) -> Result<Vec<Statistic>> {
        let mut out = Vec::new();
        for item in spec.split(',').map(str::trim) {
            let s = match item {
                "length" | "mean-length" => Statistic::MeanLength,
                "neurite" | "neurite-length" | "neurite-length-per-soma" => Statistic::NeuriteLength,
                "alignment" => Statistic::Alignment,
                _ => {
                    return Err(Error::invalid(
                        "",
                        "--statistics",
                        format!("{item:?}"),
                        "expected a list of length, neurite and alignment",
                    ))
                }
            };
            out.push(s);
        }
        out.sort();
        out.dedup();
        Ok(out)
    }
}

/// The default statistics: both length statistics.
pub fn default_statistics() -> Vec<Statistic> {
    vec![Statistic::MeanLength, Statistic::NeuriteLength]
}

/// One field reduced to what calibration compares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Field {
    /// Straight-line lengths of the distinct connected soma pairs, um.
    pub lengths_um: Vec<f64>,
    /// Neurite length per soma, um: the total traced or simulated neurite
    /// length over the somata of the culture (null when the input does not
    /// carry it). Per soma, so that somata a segmentation invents or misses
    /// change it less than they change the total.
    pub neurite_length_um: Option<f64>,
    /// Stripe alignment (null without stripes).
    pub alignment: Option<f64>,
}

impl Field {
    /// A simulated replicate: distinct pairs (a pair wired both ways counts
    /// once, as in `compare`), and the neurites that were not removed.
    pub fn from_replicate(rep: &Replicate, somata: usize, contacts: Contacts) -> Field {
        let pairs = super::distinct_pairs(rep, contacts);
        let total: f64 = rep.walkers.iter().filter(|w| w.fate != Fate::Degenerated).map(|w| w.path_length_um).sum();
        let neurite = total / somata.max(1) as f64;
        Field { lengths_um: pairs.iter().map(|p| p.2).collect(), neurite_length_um: Some(neurite), alignment: rep.alignment }
    }

    /// The value of one statistic, if defined for this field.
    pub fn value(&self, s: Statistic) -> Option<f64> {
        match s {
            Statistic::MeanLength => stats::mean(&self.lengths_um),
            Statistic::NeuriteLength => self.neurite_length_um.filter(|v| v.is_finite() && *v > 0.0),
            Statistic::Alignment => self.alignment.filter(|v| v.is_finite()),
        }
    }
}

/// What calibration is fitted to: the fields of an observation and the
/// culture to simulate.
#[derive(Debug, Clone)]
pub struct Observation {
    pub fields: Vec<Field>,
    pub culture: Culture,
    /// How its simulated replicates are to be measured.
    pub measurement: Measurement,
}

impl Observation {
    /// A segmented culture (one field, its `observed` block) or a net.json
    /// (one field per replicate).
    pub fn from_input(input: &Input, path: &Path) -> Result<Observation> {
        let sample = input.sample(path)?;
        let (mut culture, neurites): (Culture, Vec<Option<f64>>) = match input {
            Input::Culture(c) => {
                let n = c.observed.as_ref().map(|o| o.neurite_length_um / c.somata.len().max(1) as f64);
                ((**c).clone(), vec![n])
            }
            Input::Network(n) => (
                n.culture.clone(),
                n.replicates.iter().map(|r| Field::from_replicate(r, n.culture.somata.len(), Contacts::All).neurite_length_um).collect(),
            ),
        };
        culture.observed = None;
        let fields = sample
            .graphs
            .iter()
            .zip(neurites)
            .map(|(g, n)| Field { lengths_um: g.lengths_um.clone(), neurite_length_um: n, alignment: g.alignment })
            .collect();
        Ok(Observation { fields, culture, measurement: Measurement::Direct(sample.contacts) })
    }
}

/// How each simulated replicate is measured before it is compared.
#[derive(Debug, Clone, PartialEq)]
pub enum Measurement {
    /// Straight from the simulator: the connections of the kind the
    /// observation counts, and every neurite, as simulated.
    Direct(Contacts),
    /// Rendered as a micrograph with `synth` and segmented with the
    /// observation's pixel size, modality and segmentation parameters, so
    /// simulated and observed networks pass through the same measurement
    /// (the missed and invented connections and somata, the merged bundles).
    Segmented {
        render: crate::synth::RenderParams,
        modality: crate::segment::Modality,
        params: crate::segment::Params,
    },
}

impl Measurement {
    /// The measurement that produced a segmented culture, from its provenance
    /// (pixel size, modality used and segmentation parameters), rendered with
    /// synth's default look of that modality.
    pub fn segmented_like(c: &Culture, path: &Path) -> Result<Measurement> {
        use crate::segment::Modality;
        use crate::synth::Look;
        let p = c.provenance.as_ref().ok_or_else(|| {
            Error::invalid(path, "provenance", "null", "measuring through segmentation needs a culture written by `selfwire segment`")
        })?;
        let modality: Modality = serde_json::from_value(p.params["modality_used"].clone())
            .map_err(|_| Error::invalid(path, "provenance.params.modality_used", &p.params["modality_used"], "expected a modality"))?;
        let look = match modality {
            Modality::Phase | Modality::Auto => Look::Phase,
            Modality::Dhm => Look::Dhm,
            Modality::Brightfield => Look::Brightfield,
            Modality::Fluorescence => Look::Fluorescence,
        };
        let params: crate::segment::Params = match p.params.get("segment") {
            Some(v) => serde_json::from_value(v.clone())
                .map_err(|e| Error::invalid(path, "provenance.params.segment", "{..}", format!("not segmentation parameters: {e}")))?,
            None => crate::segment::Params::default(),
        };
        let render = crate::synth::RenderParams { look, um_per_px: p.um_per_px, ..crate::synth::RenderParams::default() };
        render.validate()?;
        Ok(Measurement::Segmented { render, modality: if modality == Modality::Auto { Modality::Phase } else { modality }, params })
    }

    /// Measure one simulated replicate of `culture`. `seed` drives the
    /// rendering noise.
    pub fn measure(&self, culture: &Culture, rep: &Replicate, seed: u64) -> Result<Field> {
        match self {
            Measurement::Direct(contacts) => Ok(Field::from_replicate(rep, culture.somata.len(), *contacts)),
            Measurement::Segmented { render, modality, params } => {
                let neurites = crate::synth::drawn_neurites(culture, rep);
                let mut c = culture.clone();
                c.observed = None;
                let scene = crate::synth::Scene { culture: c, neurites, connections: Vec::new(), contacts: crate::culture::Contacts::Soma };
                let img = crate::synth::render(&scene, render, seed)?;
                let max = if render.bit_depth == 8 { 255.0 } else { 65535.0 };
                let gray = crate::segment::load::Gray {
                    w: img.w,
                    h: img.h,
                    data: img.samples.iter().map(|&v| (v as f32 / max).min(1.0)).collect(),
                };
                let seg = crate::segment::segment(&gray, render.um_per_px, *modality, params, crate::segment::PatternSource::Image)?;
                let n = seg.culture.somata.len();
                let o = seg.culture.observed.as_ref();
                Ok(Field {
                    lengths_um: o.map(|o| o.connections.iter().map(|c| c.length_um).collect()).unwrap_or_default(),
                    neurite_length_um: o.map(|o| o.neurite_length_um / n.max(1) as f64),
                    alignment: o.and_then(|o| o.alignment.map(|a| a.order_parameter)),
                })
            }
        }
    }
}

/// Checked calibration configuration.
#[derive(Debug, Clone)]
pub struct CalibrateSpec {
    /// L_c grid, um, ascending.
    pub lc_grid_um: Vec<f64>,
    /// Anisotropy grid; `None` fits L_c only.
    pub anisotropy_grid: Option<Vec<f64>>,
    pub replicates: u64,
    pub seed: u64,
    pub params: Params,
    /// Statistics matched; the alignment is added when the anisotropy is fitted.
    pub statistics: Vec<Statistic>,
}

/// The default L_c grid: 2 a0 to 60 a0, 12 points evenly spaced in log L_c.
pub fn default_lc_grid(a0_um: f64) -> Vec<f64> {
    geometric(2.0 * a0_um, 60.0 * a0_um, 12)
}

/// `n` points from `lo` to `hi`, evenly spaced in log.
pub fn geometric(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if n <= 1 {
        return vec![lo];
    }
    (0..n).map(|i| lo * (hi / lo).powf(i as f64 / (n - 1) as f64)).collect()
}

/// Parse `MIN:MAX:N` (geometric) or a comma list; values in um (`um`
/// suffix optional) for L_c, plain numbers for the anisotropy.
pub fn parse_grid(spec: &str, what: &str, geometric_spacing: bool) -> Result<Vec<f64>> {
    let num = |s: &str| -> Result<f64> {
        let t = s.trim();
        let t = t.strip_suffix("um").unwrap_or(t);
        match t.parse::<f64>() {
            Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
            _ => Err(Error::invalid("", what, format!("{s:?}"), "expected a number > 0")),
        }
    };
    let parts: Vec<&str> = spec.split(':').collect();
    let mut g = if parts.len() == 3 {
        let (lo, hi) = (num(parts[0])?, num(parts[1])?);
        let n: usize = parts[2]
            .trim()
            .parse()
            .ok()
            .filter(|&n| (2..=100).contains(&n))
            .ok_or_else(|| Error::invalid("", what, parts[2], "the point count must be 2..=100"))?;
        if hi <= lo {
            return Err(Error::invalid("", what, spec, "MAX must exceed MIN"));
        }
        if geometric_spacing {
            geometric(lo, hi, n)
        } else {
            (0..n).map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64).collect()
        }
    } else {
        spec.split(',').map(num).collect::<Result<Vec<f64>>>()?
    };
    g.sort_by(f64::total_cmp);
    g.dedup();
    if g.len() < 3 {
        return Err(Error::invalid("", what, spec, "a grid needs at least 3 distinct points"));
    }
    Ok(g)
}

/// Refuse grid values the simulator would refuse, naming the flag: L_c and
/// the anisotropy within their ranges in `sim::params::SPECS` (as in a
/// `--params` file), and L_c no shorter than one walker step d (a neurite
/// shorter than one move is no neurite: the fit would read "L_c = 0 um").
pub fn check_grids(spec: &CalibrateSpec) -> Result<()> {
    knobs::check_sweep_values("--lc-grid", knobs::LC_KEY, &spec.lc_grid_um)?;
    let d = knobs::step_um(&spec.params);
    if let Some(&lc) = spec.lc_grid_um.iter().find(|&&lc| lc < d) {
        return Err(Error::invalid("", "--lc-grid", lc, format!("L_c must be at least one walker step (walker.step_um = {d} um)")));
    }
    if let Some(g) = &spec.anisotropy_grid {
        knobs::check_sweep_values("--anisotropy-grid", knobs::ANISOTROPY_KEY, g)?;
    }
    Ok(())
}

/// One grid point's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GridPoint {
    pub lc_um: f64,
    pub anisotropy: Option<f64>,
    /// Chi-square of the observed statistics against this point's own
    /// replicate means (raw, unsmoothed).
    pub objective: f64,
    /// Chi-square against the smoothed surface at this point (what is minimised).
    pub objective_smoothed: f64,
    /// Wasserstein-1 distance between the observed and the pooled simulated
    /// connection lengths, um (for reference; not minimised).
    pub wasserstein_um: Option<f64>,
    /// Mean of each statistic over this point's replicates, one per observation.
    pub means: BTreeMap<String, Vec<f64>>,
    /// Replicate standard deviation of each statistic, one per observation.
    pub sds: BTreeMap<String, Vec<f64>>,
    pub alignment_mean: Option<f64>,
    /// Connections over all replicates.
    pub connections: usize,
    /// Replicates in which every statistic was defined, per observation.
    pub replicates_used: Vec<usize>,
}

/// One point of a profile curve: the objective minimised over the other parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProfilePoint {
    pub value: f64,
    pub objective: f64,
}

/// The fitted values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub lc_um: f64,
    /// 95 % profile interval (chi-square within 3.84 of its minimum).
    pub lc_ci95_um: [f64; 2],
    /// Bootstrap standard deviation and percentile interval.
    pub lc_sd_um: f64,
    pub lc_bootstrap_ci95_um: [f64; 2],
    pub anisotropy: Option<f64>,
    pub anisotropy_ci95: Option<[f64; 2]>,
    pub anisotropy_sd: Option<f64>,
    pub anisotropy_bootstrap_ci95: Option<[f64; 2]>,
    /// False when the anisotropy's profile interval spans nearly its whole
    /// grid: the observation does not determine it.
    pub anisotropy_identified: Option<bool>,
    /// Minimum chi-square, its degrees of freedom (statistics minus fitted
    /// parameters) and p-value (null without degrees of freedom).
    pub chi2_min: f64,
    pub chi2_dof: usize,
    pub chi2_p_value: Option<f64>,
}

/// The observed statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservedStats {
    pub fields: usize,
    pub connections: usize,
    /// Mean of each statistic over the fields.
    pub values: BTreeMap<String, f64>,
}

/// The calibration file (`selfwire.calibration/1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub schema: String,
    pub version: String,
    pub seed: u64,
    pub params: serde_json::Value,
    pub inputs: BTreeMap<String, String>,
    pub fit: Vec<String>,
    pub statistics: Vec<Statistic>,
    pub objective: String,
    pub replicates: u64,
    pub bootstrap_resamples: usize,
    /// The observed statistics, one entry per observation file.
    pub observed: Vec<ObservedStats>,
    /// The objective surface, anisotropy-major then L_c ascending.
    pub grid: Vec<GridPoint>,
    /// The smoothed objective along L_c (minimised over the anisotropy).
    pub profile_lc: Vec<ProfilePoint>,
    /// The smoothed objective along the anisotropy (minimised over L_c).
    pub profile_anisotropy: Vec<ProfilePoint>,
    pub estimate: Estimate,
    pub warnings: Vec<String>,
    pub reading: String,
}

/// Mean vector and covariance (row-major d x d) of grid point g's replicates.
#[derive(Debug, Clone)]
struct Moments {
    n: usize,
    mean: Vec<f64>,
    cov: Vec<f64>,
}

fn moments(rows: &[Vec<f64>], d: usize) -> Moments {
    let n = rows.len();
    let mut mean = vec![0.0; d];
    for r in rows {
        for (m, v) in mean.iter_mut().zip(r) {
            *m += v / n.max(1) as f64;
        }
    }
    let mut cov = vec![0.0; d * d];
    if n >= 2 {
        for r in rows {
            for i in 0..d {
                for j in 0..d {
                    cov[i * d + j] += (r[i] - mean[i]) * (r[j] - mean[j]) / (n - 1) as f64;
                }
            }
        }
    }
    Moments { n, mean, cov }
}

/// Solve `m x = v` (n x n, row-major) by Gaussian elimination with partial
/// pivoting; `None` when singular.
fn solve(mut m: Vec<f64>, mut v: Vec<f64>) -> Option<Vec<f64>> {
    let n = v.len();
    for col in 0..n {
        let piv = (col..n).max_by(|&a, &b| m[a * n + col].abs().total_cmp(&m[b * n + col].abs()))?;
        let scale = (0..n).map(|c| m[piv * n + c].abs()).fold(0.0, f64::max).max(1e-300);
        if m[piv * n + col].abs() < 1e-12 * scale {
            return None;
        }
        for c in 0..n {
            m.swap(col * n + c, piv * n + c);
        }
        v.swap(col, piv);
        for r in col + 1..n {
            let f = m[r * n + col] / m[col * n + col];
            for c in col..n {
                m[r * n + c] -= f * m[col * n + c];
            }
            v[r] -= f * v[col];
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let s: f64 = (r + 1..n).map(|c| m[r * n + c] * x[c]).sum();
        x[r] = (v[r] - s) / m[r * n + r];
    }
    Some(x)
}

fn tricube(u: f64) -> f64 {
    if u >= 1.0 {
        0.0
    } else {
        let t = 1.0 - u * u * u;
        t * t * t
    }
}

/// Local-regression weights: for each query point, the linear combination of
/// the design points' means that a tricube-weighted local quadratic fit
/// evaluates to there, and the kernel weights that pool the covariances.
/// Both depend only on the design, so the bootstrap reuses them.
struct Smoother {
    /// `mean_w[q][g]`: the smoothed mean at q is `sum_g mean_w[q][g] * mean_g`.
    mean_w: Vec<Vec<f64>>,
    /// `cov_w[q][g]`, summing to 1: the covariance at q pools the points' covariances.
    cov_w: Vec<Vec<f64>>,
}

fn basis(x: &[f64; 2], dims: usize, degree: usize) -> Vec<f64> {
    let mut b = vec![1.0, x[0]];
    if dims == 2 {
        b.push(x[1]);
    }
    if degree >= 2 {
        b.push(x[0] * x[0]);
        if dims == 2 {
            b.push(x[1] * x[1]);
            b.push(x[0] * x[1]);
        }
    }
    b
}

impl Smoother {
    /// `design`: normalised coordinates of the grid points; `counts`: their
    /// replicate counts (a point without two usable replicates gets none).
    fn new(design: &[[f64; 2]], counts: &[usize], dims: usize, queries: &[[f64; 2]]) -> Smoother {
        let g = design.len();
        let usable: Vec<usize> = (0..g).filter(|&i| counts[i] >= 2).collect();
        // Span: enough neighbours for a quadratic with room to average noise.
        let k = usable.len().min(if dims == 2 { 9 } else { 5 });
        let mut mean_w = Vec::with_capacity(queries.len());
        let mut cov_w = Vec::with_capacity(queries.len());
        for q in queries {
            let dist = |i: usize| ((design[i][0] - q[0]).powi(2) + (design[i][1] - q[1]).powi(2)).sqrt();
            let mut ds: Vec<f64> = usable.iter().map(|&i| dist(i)).collect();
            ds.sort_by(f64::total_cmp);
            let h = (ds.get(k.saturating_sub(1)).copied().unwrap_or(1.0) * 1.5).max(1e-9);
            let kw: Vec<f64> =
                (0..g).map(|i| if counts[i] >= 2 { counts[i] as f64 * tricube(dist(i) / h) } else { 0.0 }).collect();
            let mut mw = vec![0.0; g];
            let mut fitted = false;
            for degree in [2usize, 1] {
                let p = basis(&[0.0, 0.0], dims, degree).len();
                if usable.iter().filter(|&&i| kw[i] > 0.0).count() < p + 1 {
                    continue;
                }
                // Weighted least squares centred on q: the intercept is the value at q.
                let mut xtx = vec![0.0; p * p];
                let rows: Vec<Vec<f64>> = (0..g).map(|i| basis(&[design[i][0] - q[0], design[i][1] - q[1]], dims, degree)).collect();
                for i in 0..g {
                    for r in 0..p {
                        for c in 0..p {
                            xtx[r * p + c] += kw[i] * rows[i][r] * rows[i][c];
                        }
                    }
                }
                let mut e0 = vec![0.0; p];
                e0[0] = 1.0;
                // Row 0 of (X'WX)^-1 X'W: solve (X'WX) a = e0 (symmetric), then w_i = kw_i a.x_i.
                if let Some(a) = solve(xtx, e0) {
                    for i in 0..g {
                        mw[i] = kw[i] * rows[i].iter().zip(&a).map(|(x, y)| x * y).sum::<f64>();
                    }
                    fitted = true;
                    break;
                }
            }
            let tot: f64 = kw.iter().sum();
            if !fitted {
                // Too few points for a slope: the kernel-weighted mean.
                for i in 0..g {
                    mw[i] = if tot > 0.0 { kw[i] / tot } else { 0.0 };
                }
            }
            let cw: Vec<f64> = (0..g)
                .map(|i| if tot > 0.0 && counts[i] >= 2 { kw[i] * (counts[i] - 1) as f64 / counts[i] as f64 } else { 0.0 })
                .collect();
            let ct: f64 = cw.iter().sum();
            cov_w.push(cw.iter().map(|w| if ct > 0.0 { w / ct } else { 0.0 }).collect());
            mean_w.push(mw);
        }
        Smoother { mean_w, cov_w }
    }

    /// Chi-square of `obs` at every query point.
    fn objective(&self, m: &[Moments], obs: &[f64], scale: f64) -> Vec<f64> {
        let d = obs.len();
        (0..self.mean_w.len())
            .map(|q| {
                let mut mu = vec![0.0; d];
                let mut cov = vec![0.0; d * d];
                for (g, mg) in m.iter().enumerate() {
                    let (w, c) = (self.mean_w[q][g], self.cov_w[q][g]);
                    if w != 0.0 {
                        for s in 0..d {
                            mu[s] += w * mg.mean[s];
                        }
                    }
                    if c != 0.0 {
                        for s in 0..d * d {
                            cov[s] += c * mg.cov[s];
                        }
                    }
                }
                chi2(obs, &mu, &cov, scale)
            })
            .collect()
    }
}

/// `(o - mu)' (scale cov)^-1 (o - mu)`, infinite when the covariance is singular.
fn chi2(o: &[f64], mu: &[f64], cov: &[f64], scale: f64) -> f64 {
    let d = o.len();
    let diff: Vec<f64> = o.iter().zip(mu).map(|(a, b)| a - b).collect();
    let mut c: Vec<f64> = cov.iter().map(|v| v * scale).collect();
    // A statistic that never varied between replicates (a floor of 1e-9 of
    // its diagonal) must not make the matrix singular.
    for s in 0..d {
        c[s * d + s] += 1e-9 * c[s * d + s].abs() + 1e-300;
    }
    match solve(c, diff.clone()) {
        Some(x) => diff.iter().zip(&x).map(|(a, b)| a * b).sum::<f64>().max(0.0),
        None => f64::INFINITY,
    }
}

fn sd(v: &[f64]) -> f64 {
    let m = stats::mean(v).unwrap_or(0.0);
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len().max(2) - 1) as f64).sqrt()
}

fn ci(v: &[f64]) -> [f64; 2] {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    [stats::quantile_sorted(&s, 0.025), stats::quantile_sorted(&s, 0.975)]
}

/// The fine grid: normalised coordinates and the parameter values there.
struct Fine {
    nl: usize,
    na: usize,
    x: Vec<[f64; 2]>,
}

impl Fine {
    fn at(&self, il: usize, ia: usize) -> usize {
        ia * self.nl + il
    }
}

/// Profiles of an objective on the fine grid: along L_c (min over the
/// anisotropy) and along the anisotropy (min over L_c).
fn profiles(f: &Fine, obj: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let pl = (0..f.nl).map(|il| (0..f.na).map(|ia| obj[f.at(il, ia)]).fold(f64::INFINITY, f64::min)).collect();
    let pa = (0..f.na).map(|ia| (0..f.nl).map(|il| obj[f.at(il, ia)]).fold(f64::INFINITY, f64::min)).collect();
    (pl, pa)
}

fn argmin(v: &[f64]) -> usize {
    (0..v.len()).min_by(|&a, &b| v[a].total_cmp(&v[b])).unwrap_or(0)
}

/// The contiguous index range around the minimum where `p <= min + 3.84`.
fn profile_interval(p: &[f64]) -> (usize, usize) {
    let i = argmin(p);
    let lim = p[i] + PROFILE_CHI2_95;
    let (mut lo, mut hi) = (i, i);
    while lo > 0 && p[lo - 1] <= lim {
        lo -= 1;
    }
    while hi + 1 < p.len() && p[hi + 1] <= lim {
        hi += 1;
    }
    (lo, hi)
}

/// One observation file's part of the fit.
struct Part {
    o: Vec<f64>,
    n_obs: usize,
    lengths: Vec<f64>,
    rows: Vec<Vec<Vec<f64>>>,
    m: Vec<Moments>,
    sm: Smoother,
    at_design: Smoother,
    scale: f64,
}

/// One unit of a calibration: replicate `stream - CRN_STREAM_BASE` of
/// variant `variant`, which simulates observation `observation`. `index`
/// numbers the units in order (variant-major), for journals.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Job {
    pub index: u64,
    pub variant: usize,
    pub observation: usize,
    pub stream: u64,
}

/// Run one job with the real simulator and measure it as its observation
/// asks: pure in (observations, variants, seed, job).
pub fn run_job(obs: &[Observation], variants: &[Variant], seed: u64, j: Job) -> Result<Field> {
    let v = &variants[j.variant];
    let rep = crate::sim::simulate_replicate(&v.culture, &v.params, seed, j.stream)?;
    obs[j.observation].measurement.measure(&v.culture, &rep, seed ^ j.stream.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// Calibrate with job runner `f(variants, job)` ([`run_job`] in
/// [`calibrate`]; tests inject a stand-in). Several observations (images
/// of sister cultures, or several fields of one dish) are fitted together:
/// each is simulated from its own somata and their chi-squares add up.
/// `paths` name them, in order.
pub fn calibrate_with<F>(
    obs: &[Observation],
    paths: &[&Path],
    spec: &CalibrateSpec,
    f: F,
    progress: &(dyn Fn() + Sync),
) -> Result<Calibration>
where
    F: Fn(&[Variant], Job) -> Result<Field> + Sync,
{
    if obs.is_empty() || obs.len() != paths.len() {
        return Err(Error::Usage("calibrate needs one path per observation".into()));
    }
    if spec.replicates < 2 {
        return Err(Error::invalid("", "--replicates", spec.replicates, "calibration needs >= 2 replicates per grid point"));
    }
    super::check_replicates(Path::new(""), "--replicates", spec.replicates)?;
    check_grids(spec)?;
    let na = spec.anisotropy_grid.as_ref().map_or(1, |g| g.len());
    super::check_units(
        obs.len() as u128 * spec.lc_grid_um.len() as u128 * na as u128 * spec.replicates as u128,
        &format!("{} observations x {} L_c x {na} anisotropy x {} replicates", obs.len(), spec.lc_grid_um.len(), spec.replicates),
    )?;
    let fit_an = spec.anisotropy_grid.is_some();
    let mut statistics = spec.statistics.clone();
    if fit_an && !statistics.contains(&Statistic::Alignment) {
        statistics.push(Statistic::Alignment);
    }
    statistics.sort();
    statistics.dedup();
    if statistics.is_empty() {
        return Err(Error::invalid("", "--statistics", "[]", "no statistic to match"));
    }
    let d = statistics.len();
    // Observed statistics: each must be defined on every field.
    let mut observed = Vec::new();
    for (ob, path) in obs.iter().zip(paths) {
        let lengths: Vec<f64> = ob.fields.iter().flat_map(|f| f.lengths_um.iter().copied()).collect();
        if lengths.is_empty() {
            return Err(Error::invalid(path, "observed.connections", "[]", "no connections to fit L_c to"));
        }
        if ob.culture.somata.is_empty() {
            return Err(Error::invalid(path, "somata", "[]", "the culture has no somata to simulate"));
        }
        let mut o = Vec::new();
        for &s in &statistics {
            let v: Vec<f64> = ob.fields.iter().filter_map(|f| f.value(s)).collect();
            if v.len() != ob.fields.len() {
                let why = match s {
                    Statistic::Alignment => "cannot fit the anisotropy without an observed alignment (no stripes)",
                    Statistic::NeuriteLength => "the observation carries no neurite length: leave `neurite` out of --statistics",
                    Statistic::MeanLength => "a field has no connections: leave `length` out of --statistics",
                };
                return Err(Error::invalid(path, format!("observed {}", s.name()), "null", why));
            }
            o.push(stats::mean(&v).unwrap_or(0.0));
        }
        observed.push((o, lengths));
    }
    let lc_grid = &spec.lc_grid_um;
    let an_grid: Vec<Option<f64>> = match &spec.anisotropy_grid {
        Some(g) => g.iter().map(|&x| Some(x)).collect(),
        None => vec![None],
    };
    let (nl, na) = (lc_grid.len(), an_grid.len());
    let ng = nl * na;
    // Variants: observation-major, then anisotropy, then L_c ascending.
    let mut variants = Vec::new();
    for ob in obs {
        for an in &an_grid {
            for &lc in lc_grid {
                let mut p = spec.params;
                knobs::set_lc_um(&mut p, lc);
                if let Some(a) = an {
                    // Checked by check_grids; an error here still names the flag.
                    knobs::set_anisotropy(&mut p, *a).map_err(|e| Error::invalid("", "--anisotropy-grid", a, crate::io::one_line(&e.to_string())))?;
                }
                variants.push(Variant { culture: ob.culture.clone(), params: p });
            }
        }
    }
    let r = spec.replicates as usize;
    let jobs: Vec<(usize, u64)> = (0..variants.len()).flat_map(|v| (0..spec.replicates).map(move |k| (v, k))).collect();
    let fields: Vec<Field> = super::run_parallel(
        &jobs,
        |i, &(v, k)| f(&variants, Job { index: i as u64, variant: v, observation: v / ng, stream: CRN_STREAM_BASE + k }),
        progress,
    )?;
    let per: Vec<&[Field]> = fields.chunks(r).collect();
    // Normalised design: log L_c and the anisotropy each on [0, 1].
    let (l0, l1) = (lc_grid[0].ln(), lc_grid[nl - 1].ln());
    let an_vals: Vec<f64> = an_grid.iter().map(|a| a.unwrap_or(0.0)).collect();
    let (a0, a1) = (an_vals[0], an_vals[na - 1]);
    let xl = |lc: f64| (lc.ln() - l0) / (l1 - l0);
    let xa = |a: f64| if na > 1 { (a - a0) / (a1 - a0) } else { 0.0 };
    let dims = if na > 1 { 2 } else { 1 };
    let design: Vec<[f64; 2]> =
        (0..na).flat_map(|ia| (0..nl).map(move |il| (ia, il))).map(|(ia, il)| [xl(lc_grid[il]), xa(an_vals[ia])]).collect();
    let fine_na = if na > 1 { FINE_AN } else { 1 };
    let fine = Fine {
        nl: FINE_LC,
        na: fine_na,
        x: (0..fine_na)
            .flat_map(|ia| (0..FINE_LC).map(move |il| (ia, il)))
            .map(|(ia, il)| [il as f64 / (FINE_LC - 1) as f64, if fine_na > 1 { ia as f64 / (fine_na - 1) as f64 } else { 0.0 }])
            .collect(),
    };
    let lc_of = |x: f64| (l0 + x * (l1 - l0)).exp();
    let an_of = |x: f64| a0 + x * (a1 - a0);
    let mut parts = Vec::new();
    for (q, ((o, lengths), ob)) in observed.into_iter().zip(obs).enumerate() {
        // Replicate rows where every statistic is defined.
        let rows: Vec<Vec<Vec<f64>>> = per[q * ng..(q + 1) * ng]
            .iter()
            .map(|reps| reps.iter().filter_map(|fl| statistics.iter().map(|&s| fl.value(s)).collect::<Option<Vec<f64>>>()).collect())
            .collect();
        let m: Vec<Moments> = rows.iter().map(|rw| moments(rw, d)).collect();
        if m.iter().filter(|x| x.n >= 2).count() < 3 {
            return Err(Error::Usage(format!(
                "calibration of {} failed: fewer than three grid points produced connections in two or more replicates",
                paths[q].display()
            )));
        }
        let counts: Vec<usize> = m.iter().map(|x| x.n).collect();
        let n_obs = ob.fields.len();
        parts.push(Part {
            o,
            n_obs,
            lengths,
            sm: Smoother::new(&design, &counts, dims, &fine.x),
            at_design: Smoother::new(&design, &counts, dims, &design),
            rows,
            m,
            scale: 1.0 / n_obs as f64 + 1.0 / r as f64,
        });
    }
    let total = |objs: Vec<Vec<f64>>| -> Vec<f64> {
        let mut t = vec![0.0; objs[0].len()];
        for o in objs {
            for (a, b) in t.iter_mut().zip(o) {
                *a += b;
            }
        }
        t
    };
    let obj = total(parts.iter().map(|p| p.sm.objective(&p.m, &p.o, p.scale)).collect());
    if obj.iter().all(|v| !v.is_finite()) {
        return Err(Error::Usage("calibration failed: the objective is undefined everywhere (no replicate spread)".into()));
    }
    let best = argmin(&obj);
    let (bl, ba) = (best % fine.nl, best / fine.nl);
    let (pl, pa) = profiles(&fine, &obj);
    let (il0, il1) = profile_interval(&pl);
    let (ia0, ia1) = profile_interval(&pa);
    let lc_hat = lc_of(fine.x[best][0]);
    let an_hat = fit_an.then(|| an_of(fine.x[best][1]));

    // Bootstrap: resample each grid point's replicates; redraw the observed
    // statistics from the fitted covariance at the estimate (one image has
    // no replicates of its own to resample).
    let chols: Vec<Vec<f64>> = parts
        .iter()
        .map(|p| {
            let mut c = vec![0.0; d * d];
            for (g, mg) in p.m.iter().enumerate() {
                for s in 0..d * d {
                    c[s] += p.sm.cov_w[best][g] * mg.cov[s] / p.n_obs as f64;
                }
            }
            cholesky(&c, d)
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    rng.set_stream(u64::MAX);
    let (mut blc, mut ban) = (Vec::new(), Vec::new());
    for _ in 0..CALIBRATION_RESAMPLES {
        let mut objs = Vec::new();
        for (p, chol) in parts.iter().zip(&chols) {
            let mb: Vec<Moments> = p
                .rows
                .iter()
                .map(|rw| {
                    let pick: Vec<Vec<f64>> = (0..rw.len()).map(|_| rw[rng.random_range(0..rw.len())].clone()).collect();
                    moments(&pick, d)
                })
                .collect();
            let z: Vec<f64> = (0..d).map(|_| normal(&mut rng)).collect();
            let ob: Vec<f64> = (0..d).map(|i| p.o[i] + (0..=i).map(|j| chol[i * d + j] * z[j]).sum::<f64>()).collect();
            objs.push(p.sm.objective(&mb, &ob, p.scale));
        }
        let b = argmin(&total(objs));
        blc.push(lc_of(fine.x[b][0]));
        if fit_an {
            ban.push(an_of(fine.x[b][1]));
        }
    }

    let chi2_min = obj[best];
    let dof = (d * parts.len()).saturating_sub(if fit_an { 2 } else { 1 });
    let chi2_p = (dof > 0).then(|| stats::chi2_sf(chi2_min, dof as f64));
    let mut warnings = Vec::new();
    if bl == 0 || bl + 1 == fine.nl {
        warnings.push(format!("the L_c minimum is on the edge of the grid ({lc_hat:.0} um): widen --lc-grid"));
    } else if il0 == 0 || il1 + 1 == fine.nl {
        warnings.push("the 95% interval of L_c reaches the edge of the grid, so it is open on that side: widen --lc-grid".into());
    }
    let mut identified = None;
    if fit_an {
        if ba == 0 || ba + 1 == fine.na {
            warnings.push("the anisotropy minimum is on the edge of the grid: widen --anisotropy-grid".into());
        }
        let ok = (ia1 - ia0) as f64 / (fine.na - 1) as f64 <= 0.8;
        identified = Some(ok);
        if !ok {
            warnings.push(format!(
                "the anisotropy is not identified: its 95% profile interval {:.2}-{:.2} spans most of the grid {:.2}-{:.2}",
                an_of(fine.x[fine.at(0, ia0)][1]),
                an_of(fine.x[fine.at(0, ia1)][1]),
                a0,
                a1
            ));
        }
    }
    if let Some(p) = chi2_p {
        if p < 0.01 {
            warnings.push(format!(
                "the statistics cannot be matched together (chi-square {chi2_min:.1} on {dof} degrees of freedom, p = {p:.1e}): \
                 the model does not reproduce this observation, or its measurement is biased (a segmentation that misses long \
                 connections or merges bundled neurites); compare the observed and simulated values in `grid`"
            ));
        }
    }
    let estimate = Estimate {
        lc_um: lc_hat,
        lc_ci95_um: [lc_of(fine.x[il0][0]), lc_of(fine.x[il1][0])],
        lc_sd_um: sd(&blc),
        lc_bootstrap_ci95_um: ci(&blc),
        anisotropy: an_hat,
        anisotropy_ci95: fit_an.then(|| [an_of(fine.x[fine.at(0, ia0)][1]), an_of(fine.x[fine.at(0, ia1)][1])]),
        anisotropy_sd: fit_an.then(|| sd(&ban)),
        anisotropy_bootstrap_ci95: fit_an.then(|| ci(&ban)),
        anisotropy_identified: identified,
        chi2_min,
        chi2_dof: dof,
        chi2_p_value: chi2_p,
    };

    // Per grid point, summed over observations: raw chi-square from each
    // point's own means with the pooled covariance there (a point's own
    // covariance from a few replicates is singular as soon as there are as
    // many statistics as replicates), and the smoothed one.
    let raw: Vec<Vec<f64>> = parts
        .iter()
        .map(|p| {
            p.m.iter()
                .enumerate()
                .map(|(g, mg)| {
                    if mg.n < 2 {
                        return f64::INFINITY;
                    }
                    let mut c = vec![0.0; d * d];
                    for (h, mh) in p.m.iter().enumerate() {
                        for s in 0..d * d {
                            c[s] += p.at_design.cov_w[g][h] * mh.cov[s];
                        }
                    }
                    chi2(&p.o, &mg.mean, &c, p.scale)
                })
                .collect()
        })
        .collect();
    let raw_obj = total(raw);
    let smooth_obj = total(parts.iter().map(|p| p.at_design.objective(&p.m, &p.o, p.scale)).collect());
    let lo_all: Vec<f64> = parts.iter().flat_map(|p| p.lengths.iter().copied()).collect();
    let mut grid = Vec::new();
    for ia in 0..na {
        for il in 0..nl {
            let g = ia * nl + il;
            let reps: Vec<&Field> = (0..parts.len()).flat_map(|q| per[q * ng + g].iter()).collect();
            let sl: Vec<f64> = reps.iter().flat_map(|fl| fl.lengths_um.iter().copied()).collect();
            let al: Vec<f64> = reps.iter().filter_map(|fl| fl.alignment).collect();
            let named = |v: &dyn Fn(&Moments, usize) -> f64| -> BTreeMap<String, Vec<f64>> {
                statistics
                    .iter()
                    .enumerate()
                    .map(|(s, st)| (st.name().to_string(), parts.iter().map(|p| if p.m[g].n > 0 { v(&p.m[g], s) } else { f64::NAN }).collect()))
                    .collect()
            };
            grid.push(GridPoint {
                lc_um: lc_grid[il],
                anisotropy: an_grid[ia],
                objective: raw_obj[g],
                objective_smoothed: smooth_obj[g],
                wasserstein_um: stats::wasserstein1(&lo_all, &sl),
                means: named(&|m, s| m.mean[s]),
                sds: named(&|m, s| m.cov[s * d + s].max(0.0).sqrt()),
                alignment_mean: stats::mean(&al),
                connections: sl.len(),
                replicates_used: parts.iter().map(|p| p.m[g].n).collect(),
            });
        }
    }
    let profile_lc = (0..fine.nl).map(|il| ProfilePoint { value: lc_of(fine.x[il][0]), objective: pl[il] }).collect();
    let profile_anisotropy = if fit_an {
        (0..fine.na).map(|ia| ProfilePoint { value: an_of(fine.x[fine.at(0, ia)][1]), objective: pa[ia] }).collect()
    } else {
        Vec::new()
    };
    let e = &estimate;
    let mut reading = format!(
        "The observed {} are best reproduced with L_c = {:.0} um (about {:.1} lattice constants; 95% profile interval {:.0}-{:.0} um, bootstrap sd {:.0} um)",
        statistics.iter().map(|s| s.name()).collect::<Vec<_>>().join(", "),
        e.lc_um,
        e.lc_um / knobs::a0_um(&spec.params),
        e.lc_ci95_um[0],
        e.lc_ci95_um[1],
        e.lc_sd_um,
    );
    match (e.anisotropy, e.anisotropy_ci95, e.anisotropy_identified) {
        (Some(a), Some(c), Some(true)) => {
            reading.push_str(&format!(" and a stripe anisotropy factor of {a:.2} (95% profile interval {:.2}-{:.2})", c[0], c[1]))
        }
        (Some(_), Some(c), _) => reading.push_str(&format!(
            "; the stripe anisotropy factor is not determined by this observation (95% profile interval {:.2}-{:.2}, most of the grid)",
            c[0], c[1]
        )),
        _ => {}
    }
    reading.push('.');
    let mut inputs = BTreeMap::new();
    for (q, path) in paths.iter().enumerate() {
        let key = if q == 0 { "observed".to_string() } else { format!("observed_{q}") };
        inputs.insert(key, path.display().to_string());
    }
    Ok(Calibration {
        schema: CALIBRATION_SCHEMA.into(),
        version: crate::VERSION.into(),
        seed: spec.seed,
        params: knobs::params_json(&spec.params),
        inputs,
        fit: if fit_an { vec!["lc".into(), "anisotropy".into()] } else { vec!["lc".into()] },
        objective: format!(
            "synthetic-likelihood chi-square of ({}) against their smoothed simulated means and covariance, summed over observations",
            statistics.iter().map(|s| s.name()).collect::<Vec<_>>().join(", ")
        ),
        statistics: statistics.clone(),
        replicates: spec.replicates,
        bootstrap_resamples: CALIBRATION_RESAMPLES,
        observed: parts
            .iter()
            .map(|p| ObservedStats {
                fields: p.n_obs,
                connections: p.lengths.len(),
                values: statistics.iter().zip(&p.o).map(|(s, v)| (s.name().to_string(), *v)).collect(),
            })
            .collect(),
        grid,
        profile_lc,
        profile_anisotropy,
        estimate,
        warnings,
        reading,
    })
}

/// Lower-triangular Cholesky factor (row-major), with negative pivots clamped
/// to zero (a statistic without spread is redrawn without noise).
fn cholesky(a: &[f64], d: usize) -> Vec<f64> {
    let mut l = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i * d + k] * l[j * d + k]).sum();
            if i == j {
                l[i * d + i] = (a[i * d + i] - s).max(0.0).sqrt();
            } else {
                l[i * d + j] = if l[j * d + j] > 0.0 { (a[i * d + j] - s) / l[j * d + j] } else { 0.0 };
            }
        }
    }
    l
}

/// A standard normal draw (Box-Muller).
fn normal(r: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = r.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = r.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Calibrate with the real simulator.
pub fn calibrate(obs: &[Observation], paths: &[&Path], spec: &CalibrateSpec, progress: &(dyn Fn() + Sync)) -> Result<Calibration> {
    calibrate_with(obs, paths, spec, |vs, j| run_job(obs, vs, spec.seed, j), progress)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::tests::grid_culture;

    /// A stand-in model: the mean length rises by 30 um and the neurite
    /// length by 7000 um per unit of ln L_c, the alignment rises with the
    /// anisotropy, each with replicate noise of the real model's size.
    fn stand_in(v: &Variant, seed: u64, stream: u64) -> Result<Field> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream ^ v.params.lc_um.to_bits() ^ v.params.stripe_factor.to_bits().rotate_left(17));
        let x = (v.params.lc_um / 100.0).ln();
        let m = 160.0 + 30.0 * x + 8.0 * normal(&mut rng);
        let lengths: Vec<f64> = (0..50).map(|k| m + 40.0 * ((k as f64 - 24.5) / 14.4)).collect();
        let neurite = 25_000.0 + 7_000.0 * x + 1_000.0 * normal(&mut rng);
        let a = v.params.stripe_factor;
        let alignment = 0.5 * (a - 1.0) / (a + 2.0) + 0.03 * normal(&mut rng);
        Ok(Field { lengths_um: lengths, neurite_length_um: Some(neurite), alignment: v.culture.stripes.map(|_| alignment) })
    }

    fn observation(lc: f64, an: f64, fields: u64, stripes: bool) -> Observation {
        let mut c = grid_culture(16);
        if stripes {
            c = crate::plan::with_stripes(&c, 50.0, 20.0);
        }
        let mut p = Params::default();
        knobs::set_lc_um(&mut p, lc);
        knobs::set_anisotropy(&mut p, an).unwrap();
        let v = Variant { culture: c.clone(), params: p };
        let fields = (0..fields).map(|k| stand_in(&v, 99, k).unwrap()).collect();
        Observation { fields, culture: c, measurement: Measurement::Direct(Contacts::All) }
    }

    fn spec(an: Option<Vec<f64>>) -> CalibrateSpec {
        CalibrateSpec {
            lc_grid_um: geometric(40.0, 400.0, 7),
            anisotropy_grid: an,
            replicates: 6,
            seed: 5,
            params: Params::default(),
            statistics: default_statistics(),
        }
    }

    #[test]
    fn grids_and_statistics_parse() {
        let g = parse_grid("20:320:5", "--lc-grid", true).unwrap();
        assert_eq!(g.len(), 5);
        assert!((g[2] - 80.0).abs() < 1e-9);
        assert_eq!(parse_grid("1,2,3um", "--lc-grid", true).unwrap(), vec![1.0, 2.0, 3.0]);
        assert!(parse_grid("1,2", "--lc-grid", true).is_err());
        assert!(parse_grid("5:1:3", "--lc-grid", true).is_err());
        assert_eq!(Statistic::parse_list("neurite, length").unwrap(), default_statistics());
        assert!(Statistic::parse_list("length,colour").unwrap_err().to_string().contains("--statistics"));
    }

    #[test]
    fn smoother_reproduces_a_quadratic_exactly() {
        // A local quadratic fit must return a quadratic unchanged, between
        // and beyond the design points.
        let xs: Vec<[f64; 2]> = (0..7).map(|i| [i as f64 / 6.0, 0.0]).collect();
        let f = |x: f64| 3.0 - 2.0 * x + 5.0 * x * x;
        let m: Vec<Moments> = xs.iter().map(|x| Moments { n: 4, mean: vec![f(x[0])], cov: vec![1.0] }).collect();
        let q: Vec<[f64; 2]> = (0..11).map(|i| [i as f64 / 10.0, 0.0]).collect();
        let s = Smoother::new(&xs, &[4; 7], 1, &q);
        for (qi, w) in q.iter().zip(&s.mean_w) {
            let v: f64 = w.iter().zip(&m).map(|(w, m)| w * m.mean[0]).sum();
            assert!((v - f(qi[0])).abs() < 1e-9, "{} at {}", v, qi[0]);
        }
    }

    #[test]
    fn recovers_lc_of_the_stand_in_model_with_an_interval() {
        for (truth, seed) in [(120.0, 5u64), (70.0, 6), (200.0, 7)] {
            let obs = observation(truth, 6.0, 2, false);
            let s = CalibrateSpec { seed, ..spec(None) };
            let cal = calibrate_with(std::slice::from_ref(&obs), &["o.json".as_ref()], &s, |vs, j| stand_in(&vs[j.variant], seed, j.stream), &|| {}).unwrap();
            let e = &cal.estimate;
            assert!((e.lc_um / truth).ln().abs() < 0.2, "truth {truth}: {e:?}");
            assert!(e.lc_ci95_um[0] <= e.lc_um && e.lc_um <= e.lc_ci95_um[1], "{e:?}");
            assert!(e.lc_ci95_um[1] / e.lc_ci95_um[0] < 2.0, "the interval is informative: {e:?}");
            assert!(e.lc_sd_um > 0.0);
            assert_eq!(cal.grid.len(), 7);
            assert_eq!(cal.profile_lc.len(), FINE_LC);
            assert_eq!(e.chi2_dof, 1);
            assert!(cal.warnings.is_empty(), "{:?}", cal.warnings);
        }
    }

    #[test]
    fn observations_of_several_cultures_add_up() {
        let a = observation(120.0, 6.0, 1, false);
        let mut b = observation(120.0, 6.0, 1, false);
        b.culture = grid_culture(25);
        let cal = calibrate_with(&[a, b], &["a.json".as_ref(), "b.json".as_ref()], &spec(None), |vs, j| stand_in(&vs[j.variant], 5, j.stream), &|| {})
            .unwrap();
        assert_eq!(cal.observed.len(), 2);
        assert_eq!(cal.estimate.chi2_dof, 3);
        assert_eq!(cal.grid[0].means["mean-length"].len(), 2);
        assert!((cal.estimate.lc_um / 120.0).ln().abs() < 0.2, "{:?}", cal.estimate);
        assert_eq!(cal.inputs["observed_1"], "b.json");
    }

    #[test]
    fn a_statistic_that_contradicts_the_others_is_flagged() {
        // Neurite length 40 % short of what the lengths imply, as a
        // segmentation that merges bundled neurites would report.
        let mut obs = observation(120.0, 6.0, 2, false);
        for f in &mut obs.fields {
            f.neurite_length_um = f.neurite_length_um.map(|v| v * 0.6);
        }
        let cal = calibrate_with(std::slice::from_ref(&obs), &["o.json".as_ref()], &spec(None), |vs, j| stand_in(&vs[j.variant], 5, j.stream), &|| {}).unwrap();
        assert!(cal.warnings.iter().any(|w| w.contains("cannot be matched together")), "{:?}", cal.warnings);
    }

    #[test]
    fn fits_the_anisotropy_when_the_alignment_depends_on_it() {
        let obs = observation(120.0, 4.0, 2, true);
        let s = spec(Some(vec![1.0, 2.0, 3.0, 5.0, 7.0, 9.0]));
        let cal = calibrate_with(std::slice::from_ref(&obs), &["o.json".as_ref()], &s, |vs, j| stand_in(&vs[j.variant], 5, j.stream), &|| {}).unwrap();
        let e = &cal.estimate;
        assert_eq!(e.anisotropy_identified, Some(true), "{e:?} {:?}", cal.warnings);
        let a = e.anisotropy.unwrap();
        assert!((a - 4.0).abs() < 1.5, "{e:?}");
        let c = e.anisotropy_ci95.unwrap();
        assert!(c[0] <= a && a <= c[1]);
        assert_eq!(cal.profile_anisotropy.len(), FINE_AN);
        assert!(cal.statistics.contains(&Statistic::Alignment));
    }

    #[test]
    fn an_anisotropy_the_observation_does_not_see_is_reported_unidentified() {
        // The stand-in's alignment saturates: 0.5 (a - 1)/(a + 2) hardly moves
        // between 20 and 60, so a fit over that range cannot tell.
        let obs = observation(120.0, 40.0, 2, true);
        let s = spec(Some(vec![20.0, 30.0, 40.0, 50.0, 60.0]));
        let cal = calibrate_with(std::slice::from_ref(&obs), &["o.json".as_ref()], &s, |vs, j| stand_in(&vs[j.variant], 5, j.stream), &|| {}).unwrap();
        assert_eq!(cal.estimate.anisotropy_identified, Some(false), "{:?}", cal.estimate);
        assert!(cal.reading.contains("not determined"), "{}", cal.reading);
    }

    #[test]
    fn calibration_is_identical_at_any_thread_count() {
        let obs = observation(120.0, 6.0, 2, false);
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| calibrate_with(std::slice::from_ref(&obs), &["o.json".as_ref()], &spec(None), |vs, j| stand_in(&vs[j.variant], 5, j.stream), &|| {}).unwrap())
        };
        assert_eq!(serde_json::to_string(&run(1)).unwrap(), serde_json::to_string(&run(2)).unwrap());
    }
}
