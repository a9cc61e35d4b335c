//! Calibration (schema `selfwire.calibration/1`): fit the critical length L_c
//! (and optionally the stripe anisotropy factor) to an observation by grid
//! search, simulating replicates of the observed culture at each grid point.
//!
//! Objective. Fitting L_c alone minimises the Wasserstein-1 distance (um)
//! between the observed connection lengths and the simulated ones, pooled over
//! replicates: L_c sets where the histogram's second maximum sits (paper,
//! section 5), and W1 measures such shifts in um without binning. Fitting the
//! anisotropy too adds the alignment mismatch: W1 / (observed mean length) +
//! |observed - simulated mean alignment|, both dimensionless.
//!
//! Estimate and uncertainty. The grid minimum is refined by a parabola
//! through it and its neighbours (in log L_c, and linearly in the anisotropy).
//! The uncertainty is a bootstrap: observed lengths and simulated replicates
//! are resampled with replacement, the objective surface recomputed and
//! re-minimised; the spread of those minima gives the standard deviation and
//! the 95 % interval. A minimum on the edge of the grid is flagged.

use super::{knobs, run_units, units, UnitResult, Variant};
use crate::compare::{stats, Sample};
use crate::culture::Culture;
use crate::error::{Error, Result};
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

/// One grid point's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GridPoint {
    pub lc_um: f64,
    pub anisotropy: Option<f64>,
    pub objective: f64,
    pub wasserstein_um: Option<f64>,
    pub alignment_mean: Option<f64>,
    pub connections: usize,
}

/// The fitted values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub lc_um: f64,
    pub lc_sd_um: f64,
    pub lc_ci95_um: [f64; 2],
    pub anisotropy: Option<f64>,
    pub anisotropy_sd: Option<f64>,
    pub anisotropy_ci95: Option<[f64; 2]>,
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
    pub objective: String,
    pub replicates: u64,
    pub bootstrap_resamples: usize,
    /// The objective surface, anisotropy-major then L_c ascending.
    pub grid: Vec<GridPoint>,
    pub estimate: Estimate,
    pub warnings: Vec<String>,
    pub reading: String,
}

struct Surface {
    lc: Vec<f64>,
    an: Vec<Option<f64>>,
}

/// Refine the minimum at index `i` of `ys` over `xs`: a least-squares
/// parabola through the grid minimum and up to two neighbours on each side
/// (five points average out some of the replicate noise that a three-point
/// parabola would follow), its vertex clamped to the window. Falls back to the
/// grid point when the fit is not convex.
fn refine(xs: &[f64], ys: &[f64], i: usize) -> f64 {
    let lo = i.saturating_sub(2);
    let hi = (i + 2).min(xs.len() - 1);
    if hi - lo < 2 || !ys[lo..=hi].iter().all(|y| y.is_finite()) {
        return xs[i];
    }
    // Centre x for conditioning.
    let x0 = xs[i];
    let mut m = [[0.0f64; 3]; 3];
    let mut v = [0.0f64; 3];
    for k in lo..=hi {
        let x = xs[k] - x0;
        let basis = [x * x, x, 1.0];
        for r in 0..3 {
            for c in 0..3 {
                m[r][c] += basis[r] * basis[c];
            }
            v[r] += basis[r] * ys[k];
        }
    }
    let Some([a, b, _]) = solve3(m, v) else { return xs[i] };
    if !(a > 0.0 && a.is_finite()) {
        return xs[i];
    }
    (x0 - b / (2.0 * a)).clamp(xs[lo], xs[hi])
}

/// Solve a 3x3 linear system by Gaussian elimination with partial pivoting.
fn solve3(mut m: [[f64; 3]; 3], mut v: [f64; 3]) -> Option<[f64; 3]> {
    for col in 0..3 {
        let piv = (col..3).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))?;
        if m[piv][col].abs() < 1e-300 {
            return None;
        }
        m.swap(col, piv);
        v.swap(col, piv);
        for r in col + 1..3 {
            let f = m[r][col] / m[col][col];
            for c in col..3 {
                m[r][c] -= f * m[col][c];
            }
            v[r] -= f * v[col];
        }
    }
    let mut x = [0.0; 3];
    for r in (0..3).rev() {
        let s: f64 = (r + 1..3).map(|c| m[r][c] * x[c]).sum();
        x[r] = (v[r] - s) / m[r][r];
    }
    Some(x)
}

/// Minimise a surface `obj[a][l]`: (lc estimate, anisotropy estimate, indices).
fn minimise(s: &Surface, obj: &[Vec<f64>]) -> (f64, Option<f64>, (usize, usize)) {
    let mut best = (0, 0);
    for (a, row) in obj.iter().enumerate() {
        for (l, &v) in row.iter().enumerate() {
            if v < obj[best.0][best.1] {
                best = (a, l);
            }
        }
    }
    let logs: Vec<f64> = s.lc.iter().map(|x| x.ln()).collect();
    let lc = refine(&logs, &obj[best.0], best.1).exp();
    let an = if s.an.len() > 1 {
        let xs: Vec<f64> = s.an.iter().map(|x| x.unwrap_or(0.0)).collect();
        let col: Vec<f64> = obj.iter().map(|r| r[best.1]).collect();
        Some(refine(&xs, &col, best.0))
    } else {
        s.an[0]
    };
    (lc, an, best)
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

/// Calibrate with unit runner `f` (the real simulator in [`calibrate`]).
pub fn calibrate_with<F>(
    observed: &Sample,
    culture: &Culture,
    path: &Path,
    spec: &CalibrateSpec,
    f: F,
    progress: &(dyn Fn() + Sync),
) -> Result<Calibration>
where
    F: Fn(&[Variant], super::Unit) -> Result<UnitResult> + Sync,
{
    let lo = observed.lengths();
    if lo.is_empty() {
        return Err(Error::invalid(path, "observed.connections", "[]", "no connections to fit L_c to"));
    }
    if culture.somata.is_empty() {
        return Err(Error::invalid(path, "somata", "[]", "the culture has no somata to simulate"));
    }
    if spec.replicates < 2 {
        return Err(Error::invalid("", "--replicates", spec.replicates, "calibration needs >= 2 replicates per grid point"));
    }
    let obs_align = stats::mean(&observed.alignments());
    if spec.anisotropy_grid.is_some() && obs_align.is_none() {
        return Err(Error::invalid(path, "observed.alignment", "null", "cannot fit the anisotropy without an observed alignment (no stripes)"));
    }
    let surface = Surface {
        lc: spec.lc_grid_um.clone(),
        an: match &spec.anisotropy_grid {
            Some(g) => g.iter().map(|&x| Some(x)).collect(),
            None => vec![None],
        },
    };
    let mut sim_culture = culture.clone();
    sim_culture.observed = None;
    let mut variants = Vec::new();
    for an in &surface.an {
        for &lc in &surface.lc {
            let mut p = spec.params;
            knobs::set_lc_um(&mut p, lc);
            if let Some(a) = an {
                knobs::set_anisotropy(&mut p, *a)?;
            }
            variants.push(Variant { culture: sim_culture.clone(), params: p });
        }
    }
    let us = units(variants.len(), spec.replicates);
    let results = run_units(&us, |u| f(&variants, u), progress)?;
    let r = spec.replicates as usize;
    let nl = surface.lc.len();
    // per[v][k]: replicate k of variant v.
    let per: Vec<&[UnitResult]> = results.chunks(r).collect();
    let mean_obs = stats::mean(&lo).unwrap_or(1.0).max(1e-9);
    let fit_an = spec.anisotropy_grid.is_some();
    let objective_of = |obs_l: &[f64], reps: &[&UnitResult]| -> (f64, Option<f64>, Option<f64>, usize) {
        let sl: Vec<f64> = reps.iter().flat_map(|u| u.lengths_um.iter().copied()).collect();
        let w = stats::wasserstein1(obs_l, &sl);
        let al = stats::mean(&reps.iter().filter_map(|u| u.alignment).collect::<Vec<_>>());
        // No simulated connection at all is as far as a fit can be.
        let wv = w.unwrap_or(f64::INFINITY);
        let o = if fit_an {
            wv / mean_obs + match (obs_align, al) {
                (Some(a), Some(b)) => (a - b).abs(),
                _ => 2.0,
            }
        } else {
            wv
        };
        (o, w, al, sl.len())
    };
    let mut grid = Vec::new();
    let mut obj = vec![vec![0.0; nl]; surface.an.len()];
    for (a, an) in surface.an.iter().enumerate() {
        for (l, &lc) in surface.lc.iter().enumerate() {
            let reps: Vec<&UnitResult> = per[a * nl + l].iter().collect();
            let (o, w, al, n) = objective_of(&lo, &reps);
            obj[a][l] = o;
            grid.push(GridPoint { lc_um: lc, anisotropy: *an, objective: o, wasserstein_um: w, alignment_mean: al, connections: n });
        }
    }
    if obj.iter().flatten().all(|v| !v.is_finite()) {
        return Err(Error::Usage("calibration failed: no grid point produced any simulated connection".into()));
    }
    let (lc, an, (ba, bl)) = minimise(&surface, &obj);
    let mut warnings = Vec::new();
    if bl == 0 || bl + 1 == nl {
        warnings.push(format!("the L_c minimum is on the edge of the grid ({:.0} um): widen --lc-grid", surface.lc[bl]));
    }
    if fit_an && (ba == 0 || ba + 1 == surface.an.len()) {
        warnings.push("the anisotropy minimum is on the edge of the grid: widen --anisotropy-grid".into());
    }
    // Bootstrap the whole surface.
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    rng.set_stream(u64::MAX);
    let (mut blc, mut ban) = (Vec::new(), Vec::new());
    for _ in 0..CALIBRATION_RESAMPLES {
        let ol: Vec<f64> = (0..lo.len()).map(|_| lo[rng.random_range(0..lo.len())]).collect();
        let idx: Vec<usize> = (0..r).map(|_| rng.random_range(0..r)).collect();
        let mut o = vec![vec![0.0; nl]; surface.an.len()];
        for (a, row) in o.iter_mut().enumerate() {
            for (l, cell) in row.iter_mut().enumerate() {
                let reps: Vec<&UnitResult> = idx.iter().map(|&k| &per[a * nl + l][k]).collect();
                *cell = objective_of(&ol, &reps).0;
            }
        }
        let (x, y, _) = minimise(&surface, &o);
        blc.push(x);
        if let Some(y) = y {
            ban.push(y);
        }
    }
    let estimate = Estimate {
        lc_um: lc,
        lc_sd_um: sd(&blc),
        lc_ci95_um: ci(&blc),
        anisotropy: an,
        anisotropy_sd: fit_an.then(|| sd(&ban)),
        anisotropy_ci95: fit_an.then(|| ci(&ban)),
    };
    let reading = format!(
        "The observed connection lengths are best reproduced with L_c = {:.0} um (about {:.1} lattice constants; 95% interval {:.0}-{:.0} um){}.",
        estimate.lc_um,
        estimate.lc_um / knobs::a0_um(&spec.params),
        estimate.lc_ci95_um[0],
        estimate.lc_ci95_um[1],
        match (estimate.anisotropy, estimate.anisotropy_ci95) {
            (Some(a), Some(c)) => format!(" and a stripe anisotropy factor of {a:.2} (95% interval {:.2}-{:.2})", c[0], c[1]),
            _ => String::new(),
        }
    );
    let mut inputs = BTreeMap::new();
    inputs.insert("observed".to_string(), path.display().to_string());
    Ok(Calibration {
        schema: CALIBRATION_SCHEMA.into(),
        version: crate::VERSION.into(),
        seed: spec.seed,
        params: knobs::params_json(&spec.params),
        inputs,
        fit: if fit_an { vec!["lc".into(), "anisotropy".into()] } else { vec!["lc".into()] },
        objective: if fit_an {
            "wasserstein_um / observed_mean_length_um + |alignment difference|".into()
        } else {
            "wasserstein_um".into()
        },
        replicates: spec.replicates,
        bootstrap_resamples: CALIBRATION_RESAMPLES,
        grid,
        estimate,
        warnings,
        reading,
    })
}

/// Calibrate with the real simulator.
pub fn calibrate(
    observed: &Sample,
    culture: &Culture,
    path: &Path,
    spec: &CalibrateSpec,
    progress: &(dyn Fn() + Sync),
) -> Result<Calibration> {
    let seed = spec.seed;
    calibrate_with(observed, culture, path, spec, |v, u| super::run_unit(v, seed, u), progress)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::tests::{fake_unit, grid_culture};

    #[test]
    fn refine_finds_parabola_vertex() {
        let xs = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let ys: Vec<f64> = xs.iter().map(|x| 2.0 * (x - 2.3f64).powi(2) + 1.0).collect();
        assert!((refine(&xs, &ys, 2) - 2.3).abs() < 1e-9);
        // Three points at the edge still fit; a concave fit keeps the grid point.
        assert!((refine(&xs, &ys, 0) - 2.0).abs() < 1e-9, "clamped to the window");
        let cave: Vec<f64> = xs.iter().map(|x| -(x - 2.0f64).powi(2)).collect();
        assert_eq!(refine(&xs, &cave, 2), 2.0);
    }

    #[test]
    fn grids_parse() {
        let g = parse_grid("20:320:5", "--lc-grid", true).unwrap();
        assert_eq!(g.len(), 5);
        assert!((g[2] - 80.0).abs() < 1e-9);
        assert_eq!(parse_grid("1,2,3um", "--lc-grid", true).unwrap(), vec![1.0, 2.0, 3.0]);
        assert!(parse_grid("1,2", "--lc-grid", true).is_err());
        assert!(parse_grid("5:1:3", "--lc-grid", true).is_err());
    }

    #[test]
    fn recovers_lc_of_the_stand_in_model() {
        // Observation: the stand-in model at L_c = 120 um, 4 replicates pooled.
        let c = grid_culture(64);
        let mut p = Params::default();
        knobs::set_lc_um(&mut p, 120.0);
        let vs = vec![Variant { culture: c.clone(), params: p }];
        let graphs = (0..4u64)
            .map(|k| {
                let r = fake_unit(&vs, 99, crate::plan::Unit { index: 1000 + k, variant: 0, replicate: k }).unwrap();
                crate::compare::Graph { edges: vec![], lengths_um: r.lengths_um, alignment: None }
            })
            .collect();
        let obs = Sample { kind: "network", vertices: vec![], size_um: c.size_um, graphs, seed: None, bin_um: None };
        let spec = CalibrateSpec {
            lc_grid_um: geometric(40.0, 400.0, 9),
            anisotropy_grid: None,
            replicates: 4,
            seed: 5,
            params: p,
        };
        let cal = calibrate_with(&obs, &c, "o.json".as_ref(), &spec, |v, u| fake_unit(v, 5, u), &|| {}).unwrap();
        let e = &cal.estimate;
        assert!((e.lc_um - 120.0).abs() < 0.25 * 120.0, "{e:?}");
        assert!(e.lc_ci95_um[0] <= e.lc_um && e.lc_um <= e.lc_ci95_um[1], "{e:?}");
        assert_eq!(cal.grid.len(), 9);
        assert!(cal.warnings.is_empty(), "{:?}", cal.warnings);
    }
}
