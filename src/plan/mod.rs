//! Sweeps over simulations: `plan` (which stripe spacing and width to print),
//! `validate` (does the model follow cultures grown on several spacings) and
//! `calibrate` (fit L_c and the stripe anisotropy to an observation).
//!
//! All three are sets of independent units of work (culture x variant x
//! replicate). Each [`Unit`] is self-contained: it names its variant and its
//! RNG stream, which is the unit's index, so `run_unit` is a pure function of
//! (job, unit). Units run in parallel with rayon and results are kept in unit
//! order, so the output is byte-identical at any thread count, and a unit list
//! can be sharded across Slurm array tasks (`--shard K/N`, see [`journal`])
//! and gathered afterwards.

pub mod bench;
pub mod calibrate;
pub mod journal;
pub mod knobs;
pub mod outputs;
pub mod validate;

use crate::compare::stats;
use crate::culture::{Contacts, Culture, Stripes};
use crate::error::{Error, Result};
use crate::network::Replicate;
use crate::sim::Params;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Schema name of plan files.
pub const PLAN_SCHEMA: &str = "selfwire.plan/1";

/// Bootstrap resamples for the confidence intervals of sweep rows.
pub const RESAMPLES: usize = 2000;

/// Most replicates of any command (README, Limits): `run`, `plan`,
/// `validate` and `calibrate` check it before any work.
pub const MAX_REPLICATES: u64 = 100_000;

/// Most units of one sweep (variants x replicates: spacings x widths x
/// replicates for `plan`, cultures x replicates for `validate`, observations
/// x L_c grid x anisotropy grid x replicates for `calibrate`). A unit is one
/// simulation (about a second on a small culture), so a million is already
/// days of a cluster's time, and the journal holds one file per unit.
pub const MAX_UNITS: u64 = 1_000_000;

/// Refuse a replicate count outside 1..=[`MAX_REPLICATES`]; `what` names the
/// flag (or the manifest field), `path` the file it came from (empty for a flag).
pub fn check_replicates(path: &std::path::Path, what: &str, n: u64) -> Result<()> {
    if n == 0 || n > MAX_REPLICATES {
        return Err(Error::invalid(path, what, n, format!("must be between 1 and {MAX_REPLICATES}")));
    }
    Ok(())
}

/// Refuse a sweep of more than [`MAX_UNITS`] units; `shape` says what
/// multiplied to `units` (e.g. "3 spacings x 1 width x 10 replicates").
pub fn check_units(units: u128, shape: &str) -> Result<()> {
    if units > MAX_UNITS as u128 {
        return Err(Error::Resource {
            what: "sweep".into(),
            needed: format!("{units} units ({shape})"),
            limit: format!("{MAX_UNITS} units"),
            hint: "give fewer values or replicates".into(),
        });
    }
    Ok(())
}

/// One variant of a sweep: a culture with a parameter set.
#[derive(Debug, Clone)]
pub struct Variant {
    pub culture: Culture,
    pub params: Params,
}

/// One unit of work: replicate `replicate` of variant `variant`, simulated on
/// RNG stream `index` of the job's seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Unit {
    pub index: u64,
    pub variant: usize,
    pub replicate: u64,
}

/// The unit list of `variants` variants with `replicates` replicates each, in
/// index order (variant-major).
pub fn units(variants: usize, replicates: u64) -> Vec<Unit> {
    (0..variants)
        .flat_map(|v| (0..replicates).map(move |r| (v, r)))
        .enumerate()
        .map(|(i, (variant, replicate))| Unit { index: i as u64, variant, replicate })
        .collect()
}

/// What one unit measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnitResult {
    pub unit: Unit,
    /// Stripe alignment order parameter (null without stripes).
    pub alignment: Option<f64>,
    /// Fraction of somata with at least one connection.
    pub connected_fraction: f64,
    /// Straight-line lengths of the distinct connected soma pairs, um.
    pub lengths_um: Vec<f64>,
    /// Distinct connected pairs, as soma ids (smaller first).
    pub pairs: Vec<(u32, u32)>,
    /// Per pair: whether a neurite of one reached the other's soma (else
    /// every synapse between them is on a neurite), for comparisons with
    /// an observation that sees only those.
    pub reach_soma: Vec<bool>,
}

/// Refuse a sweep whose variants would not fit in memory (the default limit
/// of `simulate`), before any unit runs: units run on every thread at once,
/// and a sweep's variants are its culture with other stripes, so each is
/// checked as if all threads ran it.
pub fn check_memory(variants: &[Variant], replicates: u64, path: &std::path::Path) -> Result<()> {
    let threads = rayon::current_num_threads() as u64;
    for v in variants {
        crate::sim::limits::check(&v.culture, &v.params, replicates, threads, crate::io::default_memory_limit())
            .map_err(|e| e.with_path(path))?;
    }
    Ok(())
}

/// A replicate's connected pairs `(low id, high id, soma distance um)`, each
/// once: a pair wired both ways counts once, as in `compare`.
pub fn distinct_pairs(rep: &Replicate, contacts: Contacts) -> Vec<(u32, u32, f64)> {
    let mut pairs: Vec<(u32, u32, f64)> = rep
        .connections
        .iter()
        .filter(|c| c.from != c.to && contacts.counts(c.contact))
        .map(|c| (c.from.min(c.to), c.from.max(c.to), c.length_um))
        .collect();
    pairs.sort_by_key(|a| (a.0, a.1));
    pairs.dedup_by(|a, b| a.0 == b.0 && a.1 == b.1);
    pairs
}

/// Reduce a simulated replicate to what sweeps aggregate.
pub fn summarise(culture: &Culture, unit: Unit, rep: &Replicate) -> UnitResult {
    let pairs = distinct_pairs(rep, Contacts::All);
    let soma = distinct_pairs(rep, Contacts::Soma);
    let mut touched: Vec<u32> = pairs.iter().flat_map(|p| [p.0, p.1]).collect();
    touched.sort_unstable();
    touched.dedup();
    let n = culture.somata.len().max(1);
    UnitResult {
        unit,
        alignment: rep.alignment,
        connected_fraction: touched.len() as f64 / n as f64,
        lengths_um: pairs.iter().map(|p| p.2).collect(),
        pairs: pairs.iter().map(|p| (p.0, p.1)).collect(),
        reach_soma: pairs.iter().map(|p| soma.binary_search_by_key(&(p.0, p.1), |s| (s.0, s.1)).is_ok()).collect(),
    }
}

/// Simulate one unit with the real simulator: pure in (variants, seed, unit).
pub fn run_unit(variants: &[Variant], seed: u64, unit: Unit) -> Result<UnitResult> {
    let v = &variants[unit.variant];
    let rep = crate::sim::simulate_replicate(&v.culture, &v.params, seed, unit.index)?;
    Ok(summarise(&v.culture, unit, &rep))
}

/// Run every unit with `f` in parallel, calling `progress` after each, and
/// return the results in unit order (rayon's indexed collect keeps order).
pub fn run_units<F>(units: &[Unit], f: F, progress: &(dyn Fn() + Sync)) -> Result<Vec<UnitResult>>
where
    F: Fn(Unit) -> Result<UnitResult> + Sync,
{
    run_parallel(units, |_, &u| f(u), progress)
}

/// The unit loop of every sweep: run `f(i, item)` for every item in
/// parallel and return the results in order, calling `progress` after each
/// unit that ran. The first error stops the sweep, except the marker
/// [`Error::OtherShard`] of a sharded sweep's runner: the other units still
/// run (so the shard's own units are all stored), and the sweep then ends
/// with that marker instead of aggregating an incomplete list.
pub fn run_parallel<I, T, F>(items: &[I], f: F, progress: &(dyn Fn() + Sync)) -> Result<Vec<T>>
where
    I: Sync,
    T: Send,
    F: Fn(usize, &I) -> Result<T> + Sync,
{
    let out: Vec<Option<T>> = items
        .par_iter()
        .enumerate()
        .map(|(i, item)| match f(i, item) {
            Err(Error::OtherShard) => Ok(None),
            r => {
                progress();
                r.map(Some)
            }
        })
        .collect::<Result<Vec<Option<T>>>>()?;
    out.into_iter().map(|r| r.ok_or(Error::OtherShard)).collect()
}

/// Run `indices` in parallel with `f`, storing each result in `journal` as
/// it completes and loading those already stored instead of running them,
/// and return the results in index order. `progress` is called after each.
pub fn run_journaled<T, F>(
    indices: &[u64],
    journal: &journal::Journal,
    f: F,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<T>>
where
    T: Serialize + serde::de::DeserializeOwned + Send,
    F: Fn(u64) -> Result<T> + Sync,
{
    indices
        .par_iter()
        .map(|&i| {
            let r = journal.get_or_run(i, || f(i));
            progress();
            r
        })
        .collect()
}

/// Parse a comma-separated list of lengths: bare numbers are in lattice
/// constants (`a0_um`), a `um` suffix gives micrometres, an `a0` suffix is
/// explicit. `what` names the flag in errors.
pub fn parse_lengths(spec: &str, a0_um: f64, what: &str) -> Result<Vec<f64>> {
    let mut out = Vec::new();
    for item in spec.split(',').map(str::trim) {
        let (num, scale) = if let Some(n) = item.strip_suffix("um") {
            (n, 1.0)
        } else if let Some(n) = item.strip_suffix("a0") {
            (n, a0_um)
        } else {
            (item, a0_um)
        };
        let v: f64 = num.trim().parse().map_err(|_| {
            Error::invalid("", what, format!("{item:?}"), "expected a number, optionally with `um` or `a0` (e.g. 5,10,50um)")
        })?;
        if !(v.is_finite() && v > 0.0) {
            return Err(Error::invalid("", what, item, "must be > 0"));
        }
        let um = v * scale;
        // Two values naming one length (5 and 50um with a0 = 10 um) would
        // run the same rows twice and compare a row with itself.
        if let Some(k) = out.iter().position(|&o: &f64| (o - um).abs() <= 1e-9 * um) {
            let first = spec.split(',').map(str::trim).nth(k).unwrap_or("");
            return Err(Error::invalid("", what, spec, format!("{first} and {item} are the same length ({um} um); give each value once")));
        }
        out.push(um);
    }
    if out.is_empty() {
        return Err(Error::invalid("", what, spec, "no values given"));
    }
    Ok(out)
}

/// What the plan optimises.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Objective {
    /// The largest mean alignment with the stripes.
    MaxAlignment,
    /// Mean connection length closest to this many um.
    TargetLength(f64),
}

impl Objective {
    /// Parse `max-alignment` or `target-length=UM` (UM in um, `um` suffix optional).
    pub fn parse(s: &str) -> Result<Objective> {
        if s == "max-alignment" {
            return Ok(Objective::MaxAlignment);
        }
        if let Some(v) = s.strip_prefix("target-length=") {
            let v = v.strip_suffix("um").unwrap_or(v);
            return match v.parse::<f64>() {
                Ok(x) if x.is_finite() && x > 0.0 => Ok(Objective::TargetLength(x)),
                _ => Err(Error::invalid("", "--objective", s, "target-length needs a length > 0 in um")),
            };
        }
        Err(Error::invalid("", "--objective", s, "unknown objective (expected max-alignment or target-length=UM)"))
    }

    /// The objective as written in files.
    pub fn name(&self) -> String {
        match self {
            Objective::MaxAlignment => "max-alignment".into(),
            Objective::TargetLength(x) => format!("target-length={x}um"),
        }
    }
}

/// Checked plan configuration.
#[derive(Debug, Clone)]
pub struct PlanSpec {
    /// Stripe periods (centre-to-centre spacing), um.
    pub spacings_um: Vec<f64>,
    /// Stripe widths, um (each row needs width <= spacing).
    pub widths_um: Vec<f64>,
    pub replicates: u64,
    pub seed: u64,
    pub objective: Objective,
    pub params: Params,
}

/// One row of a plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanRow {
    pub spacing_um: f64,
    pub width_um: f64,
    /// Fraction of the surface covered by stripes.
    pub coverage: f64,
    pub alignment_mean: Option<f64>,
    pub alignment_ci95: Option<[f64; 2]>,
    /// Fraction of somata with at least one connection, mean over replicates.
    pub connected_fraction: f64,
    /// Mean connection length, um (null when no replicate connected).
    pub length_mean_um: Option<f64>,
    /// Maxima of the connection-length histogram (20 um bins), um.
    pub length_peaks_um: Vec<f64>,
    /// Connections over all replicates.
    pub connections: usize,
    pub replicates: u64,
}

/// A recommended row and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Recommendation {
    pub spacing_um: f64,
    pub width_um: f64,
    pub reason: String,
}

/// The plan file (`selfwire.plan/1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub schema: String,
    pub version: String,
    pub seed: u64,
    pub params: serde_json::Value,
    pub inputs: BTreeMap<String, String>,
    pub objective: String,
    pub replicates: u64,
    pub units: usize,
    pub rows: Vec<PlanRow>,
    /// Spacing/width pairs that were not run, and why.
    pub skipped: Vec<String>,
    pub recommendation: Option<Recommendation>,
}

/// Bin width of the length histograms whose peaks the rows report, um.
pub const PEAK_BIN_UM: f64 = 20.0;

/// The culture with a stripe comb of the given period and width. An existing
/// comb keeps its angle and phase; a plain culture gets stripes along +x.
pub fn with_stripes(base: &Culture, period_um: f64, width_um: f64) -> Culture {
    let mut c = base.clone();
    let (angle_deg, phase_um) = base.stripes.map(|s| (s.angle_deg, s.phase_um)).unwrap_or((0.0, 0.0));
    c.stripes = Some(Stripes { angle_deg, period_um, width_um, phase_um });
    c
}

/// Aggregate results (in unit order) into one row per variant.
pub fn aggregate_row(spacing_um: f64, width_um: f64, results: &[&UnitResult], seed: u64) -> PlanRow {
    let al: Vec<f64> = results.iter().filter_map(|r| r.alignment).collect();
    let lengths: Vec<f64> = results.iter().flat_map(|r| r.lengths_um.iter().copied()).collect();
    let cf: Vec<f64> = results.iter().map(|r| r.connected_fraction).collect();
    let max = lengths.iter().copied().fold(0.0, f64::max);
    let nb = (max / PEAK_BIN_UM) as usize + 1;
    PlanRow {
        spacing_um,
        width_um,
        coverage: (width_um / spacing_um).min(1.0),
        alignment_mean: stats::mean(&al),
        alignment_ci95: stats::bootstrap_mean_ci(&al, 0.95, RESAMPLES, seed),
        connected_fraction: stats::mean(&cf).unwrap_or(0.0),
        length_mean_um: stats::mean(&lengths),
        length_peaks_um: stats::histogram_peaks(&stats::histogram(&lengths, PEAK_BIN_UM, nb), PEAK_BIN_UM, 0.2),
        connections: lengths.len(),
        replicates: results.len() as u64,
    }
}

fn fmt_ci(ci: Option<[f64; 2]>) -> String {
    ci.map(|c| format!("95% CI [{:.2}, {:.2}]", c[0], c[1])).unwrap_or_else(|| "no CI".into())
}

/// Pick the row the objective prefers and say why.
pub fn recommend(rows: &[PlanRow], objective: Objective) -> Option<Recommendation> {
    match objective {
        Objective::MaxAlignment => {
            let mut ranked: Vec<&PlanRow> = rows.iter().filter(|r| r.alignment_mean.is_some()).collect();
            ranked.sort_by(|a, b| b.alignment_mean.unwrap_or(0.0).total_cmp(&a.alignment_mean.unwrap_or(0.0)));
            let best = *ranked.first()?;
            let a = best.alignment_mean.unwrap_or(0.0);
            let mut reason = format!(
                "highest mean alignment with the stripes: {a:.2} ({}) over {} replicates",
                fmt_ci(best.alignment_ci95),
                best.replicates
            );
            if let Some(next) = ranked.get(1) {
                let overlap = match (best.alignment_ci95, next.alignment_ci95) {
                    (Some(b), Some(n)) => b[0] <= n[1],
                    _ => true,
                };
                reason.push_str(&format!(
                    "; next best is spacing {:.0} um / width {:.0} um at {:.2} ({}){}",
                    next.spacing_um,
                    next.width_um,
                    next.alignment_mean.unwrap_or(0.0),
                    fmt_ci(next.alignment_ci95),
                    if overlap {
                        ": the intervals overlap, so run more replicates before choosing between them"
                    } else {
                        ": clearly lower"
                    }
                ));
            }
            Some(Recommendation { spacing_um: best.spacing_um, width_um: best.width_um, reason })
        }
        Objective::TargetLength(t) => {
            let best = rows
                .iter()
                .filter(|r| r.length_mean_um.is_some())
                .min_by(|a, b| {
                    (a.length_mean_um.unwrap_or(0.0) - t).abs().total_cmp(&(b.length_mean_um.unwrap_or(0.0) - t).abs())
                })?;
            let l = best.length_mean_um.unwrap_or(0.0);
            Some(Recommendation {
                spacing_um: best.spacing_um,
                width_um: best.width_um,
                reason: format!(
                    "mean connection length {l:.0} um is the closest to the target {t:.0} um ({:+.0} um); peaks at {} um",
                    l - t,
                    best.length_peaks_um.iter().map(|p| format!("{p:.0}")).collect::<Vec<_>>().join(", ")
                ),
            })
        }
    }
}

/// Refuse stripe periods a culture cannot show: one longer than the field's
/// diagonal puts at most one stripe on the field, so it is no spacing at
/// all (and a recommendation of it means nothing). `what` names the flag or
/// field, `path` the culture.
pub fn check_spacings(culture: &Culture, path: &std::path::Path, spacings_um: &[f64], what: &str) -> Result<()> {
    let [w, h] = culture.size_um;
    let diagonal = w.hypot(h);
    if let Some(&s) = spacings_um.iter().find(|&&s| s > diagonal) {
        return Err(Error::invalid(
            "",
            what,
            format!("{s} um"),
            format!("longer than the diagonal of the field of {} ({diagonal:.0} um), which would show at most one stripe", path.display()),
        ));
    }
    Ok(())
}

/// Run a plan over `culture` with the unit runner `f` (the real simulator in
/// [`plan`]; tests inject a model). `path` names the culture file.
pub fn plan_with<F>(
    culture: &Culture,
    path: &std::path::Path,
    spec: &PlanSpec,
    f: F,
    progress: &(dyn Fn() + Sync),
) -> Result<Plan>
where
    F: Fn(&[Variant], Unit) -> Result<UnitResult> + Sync,
{
    if culture.somata.is_empty() {
        return Err(Error::invalid(path, "somata", "[]", "the culture has no somata to simulate"));
    }
    check_replicates(std::path::Path::new(""), "--replicates", spec.replicates)?;
    check_spacings(culture, path, &spec.spacings_um, "--spacings")?;
    check_units(
        spec.spacings_um.len() as u128 * spec.widths_um.len() as u128 * spec.replicates as u128,
        &format!("{} spacings x {} widths x {} replicates", spec.spacings_um.len(), spec.widths_um.len(), spec.replicates),
    )?;
    let mut variants = Vec::new();
    let mut grid = Vec::new();
    let mut skipped = Vec::new();
    for &s in &spec.spacings_um {
        for &w in &spec.widths_um {
            if w > s {
                skipped.push(format!("spacing {s} um with width {w} um: the stripe is wider than its period"));
                continue;
            }
            variants.push(Variant { culture: with_stripes(culture, s, w), params: spec.params });
            grid.push((s, w));
        }
    }
    if variants.is_empty() {
        return Err(Error::invalid("", "--widths", "all", "every width exceeds every spacing"));
    }
    check_memory(&variants, spec.replicates, path)?;
    let us = units(variants.len(), spec.replicates);
    let results = run_units(&us, |u| f(&variants, u), progress)?;
    let rows: Vec<PlanRow> = grid
        .iter()
        .enumerate()
        .map(|(v, &(s, w))| {
            let rs: Vec<&UnitResult> = results.iter().filter(|r| r.unit.variant == v).collect();
            aggregate_row(s, w, &rs, spec.seed ^ (v as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
        })
        .collect();
    let recommendation = recommend(&rows, spec.objective);
    let mut inputs = BTreeMap::new();
    inputs.insert("culture".to_string(), path.display().to_string());
    Ok(Plan {
        schema: PLAN_SCHEMA.into(),
        version: crate::VERSION.into(),
        seed: spec.seed,
        params: knobs::params_json(&spec.params),
        inputs,
        objective: spec.objective.name(),
        replicates: spec.replicates,
        units: us.len(),
        rows,
        skipped,
        recommendation,
    })
}

/// Run a plan with the real simulator.
pub fn plan(culture: &Culture, path: &std::path::Path, spec: &PlanSpec, progress: &(dyn Fn() + Sync)) -> Result<Plan> {
    let seed = spec.seed;
    plan_with(culture, path, spec, |v, u| run_unit(v, seed, u), progress)
}

/// The simulated replicates of one variant as a comparison sample, counting
/// the pairs `contacts` names.
pub fn sample_of(culture: &Culture, results: &[&UnitResult], seed: u64, contacts: Contacts) -> crate::compare::Sample {
    let mut left_out = 0;
    let mut vertices: Vec<u32> = culture.somata.iter().map(|s| s.id).collect();
    vertices.sort_unstable();
    let ids: BTreeMap<u32, usize> = vertices.iter().enumerate().map(|(i, &id)| (id, i)).collect();
    let graphs = results
        .iter()
        .map(|r| {
            let mut edges = Vec::new();
            let mut lengths = Vec::new();
            for ((&(a, b), &l), &soma) in r.pairs.iter().zip(&r.lengths_um).zip(&r.reach_soma) {
                if contacts == Contacts::Soma && !soma {
                    left_out += 1;
                    continue;
                }
                if let (Some(&i), Some(&j)) = (ids.get(&a), ids.get(&b)) {
                    edges.push((i.min(j), i.max(j)));
                    lengths.push(l);
                }
            }
            crate::compare::Graph { edges, lengths_um: lengths, alignment: r.alignment }
        })
        .collect();
    crate::compare::Sample {
        kind: "network",
        vertices,
        size_um: culture.size_um,
        graphs,
        seed: Some(seed),
        bin_um: None,
        contacts,
        left_out,
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::culture::{Soma, SomaKind};
    use crate::network::{Connection, Contact};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A grid culture of `n` somata on a square field.
    pub fn grid_culture(n: u32) -> Culture {
        let mut c = Culture::new(1000.0, 1000.0);
        let side = (n as f64).sqrt().ceil() as u32;
        for i in 0..n {
            let (x, y) = ((i % side) as f64, (i / side) as f64);
            c.somata.push(Soma {
                id: i,
                x_um: 50.0 + x * 900.0 / side as f64,
                y_um: 50.0 + y * 900.0 / side as f64,
                radius_um: 6.0,
                kind: SomaKind::Normal,
            });
        }
        c
    }

    /// A stand-in simulator whose alignment falls with the stripe period and
    /// whose connections join random nearby pairs: enough structure to test
    /// the sweep machinery without the real model. Deterministic in
    /// (seed, unit index), like the real one.
    pub fn fake_unit(variants: &[Variant], seed: u64, u: Unit) -> Result<UnitResult> {
        let v = &variants[u.variant];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(u.index);
        let period = v.culture.stripes.map(|s| s.period_um).unwrap_or(1e9);
        let lc = v.params.lc_um;
        let mut conns = Vec::new();
        let n = v.culture.somata.len();
        for k in 0..n {
            let j = rng.random_range(0..n);
            let (a, b) = (&v.culture.somata[k], &v.culture.somata[j]);
            let len = ((a.x_um - b.x_um).powi(2) + (a.y_um - b.y_um).powi(2)).sqrt();
            if len > 0.0 && len < 2.0 * lc + rng.random_range(0.0..lc) {
                conns.push(Connection { from: a.id, to: b.id, contact: Contact::Soma, t: 0.0, length_um: len, walker: k });
            }
        }
        let rep = Replicate {
            replicate: u.index,
            seed,
            connections: conns,
            walkers: vec![],
            alignment: Some(100.0 / (100.0 + period) + rng.random_range(-0.05..0.05)),
            t_end_s: 0.0,
            stop: "quiescent".into(),
        };
        Ok(summarise(&v.culture, u, &rep))
    }

    fn spec() -> PlanSpec {
        PlanSpec {
            spacings_um: vec![50.0, 100.0, 300.0],
            widths_um: vec![20.0, 60.0],
            replicates: 6,
            seed: 3,
            objective: Objective::MaxAlignment,
            params: Params::default(),
        }
    }

    #[test]
    fn sample_of_counts_the_contacts_asked_for() {
        let c = grid_culture(9);
        let unit = Unit { index: 0, variant: 0, replicate: 0 };
        let conns = vec![
            Connection { from: 0, to: 1, contact: Contact::Soma, t: 1.0, length_um: 10.0, walker: 0 },
            // 2 -> 3 on a neurite, 3 -> 2 on the soma: one pair, a soma contact.
            Connection { from: 2, to: 3, contact: Contact::Neurite, t: 1.0, length_um: 20.0, walker: 1 },
            Connection { from: 3, to: 2, contact: Contact::Soma, t: 2.0, length_um: 20.0, walker: 2 },
            Connection { from: 4, to: 5, contact: Contact::Neurite, t: 1.0, length_um: 30.0, walker: 3 },
        ];
        let rep = Replicate { replicate: 0, seed: 0, connections: conns, walkers: vec![], alignment: None, t_end_s: 1.0, stop: "quiescent".into() };
        let r = summarise(&c, unit, &rep);
        assert_eq!(r.pairs, vec![(0, 1), (2, 3), (4, 5)]);
        assert_eq!(r.reach_soma, vec![true, true, false]);
        let soma = sample_of(&c, &[&r], 1, Contacts::Soma);
        assert_eq!((soma.graphs[0].lengths_um.clone(), soma.left_out), (vec![10.0, 20.0], 1));
        let all = sample_of(&c, &[&r], 1, Contacts::All);
        assert_eq!((all.graphs[0].lengths_um.len(), all.left_out), (3, 0));
    }

    #[test]
    fn units_are_variant_major_with_unique_streams() {
        let u = units(3, 4);
        assert_eq!(u.len(), 12);
        assert_eq!(u[5], Unit { index: 5, variant: 1, replicate: 1 });
        assert!(u.iter().enumerate().all(|(i, x)| x.index == i as u64));
    }

    #[test]
    fn plan_is_identical_at_any_thread_count() {
        let c = grid_culture(30);
        let s = spec();
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| plan_with(&c, "c.json".as_ref(), &s, |v, u| fake_unit(v, 3, u), &|| {}).unwrap())
        };
        let a = serde_json::to_string(&run(1)).unwrap();
        let b = serde_json::to_string(&run(2)).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn plan_rows_skip_and_recommend() {
        let c = grid_culture(30);
        let p = plan_with(&c, "c.json".as_ref(), &spec(), |v, u| fake_unit(v, 3, u), &|| {}).unwrap();
        // 60 um wide stripes do not fit a 50 um period.
        assert_eq!(p.rows.len(), 5);
        assert_eq!(p.skipped.len(), 1);
        let r = p.recommendation.unwrap();
        assert_eq!(r.spacing_um, 50.0, "{}", r.reason);
        assert!(r.reason.contains("highest mean alignment"), "{}", r.reason);
        let row = &p.rows[0];
        let ci = row.alignment_ci95.unwrap();
        assert!(ci[0] <= row.alignment_mean.unwrap() && row.alignment_mean.unwrap() <= ci[1]);
        assert!(row.connected_fraction > 0.0 && row.connected_fraction <= 1.0);
        let t = plan_with(
            &c,
            "c.json".as_ref(),
            &PlanSpec { objective: Objective::TargetLength(1.0), ..spec() },
            |v, u| fake_unit(v, 3, u),
            &|| {},
        )
        .unwrap();
        assert!(t.recommendation.unwrap().reason.contains("closest to the target"));
    }

    #[test]
    fn plan_rejects_empty_culture() {
        let c = Culture::new(100.0, 100.0);
        let e = plan_with(&c, "c.json".as_ref(), &spec(), |v, u| fake_unit(v, 3, u), &|| {}).unwrap_err();
        assert!(e.to_string().contains("c.json: somata"), "{e}");
    }

    #[test]
    fn lengths_and_objectives_parse() {
        assert_eq!(parse_lengths("5, 10,60um,2a0", 10.0, "--spacings").unwrap(), vec![50.0, 100.0, 60.0, 20.0]);
        // A length given twice, also in two units, would run a row twice.
        for dup in ["5,5", "5, 10,50um", "0.5,5um"] {
            let e = parse_lengths(dup, 10.0, "--widths").unwrap_err().to_string();
            assert!(e.starts_with("--widths = ") && e.contains("are the same length"), "{dup}: {e}");
        }
        assert!(parse_lengths("5,x", 10.0, "--spacings").unwrap_err().to_string().contains("--spacings"));
        assert!(parse_lengths("0", 10.0, "--spacings").is_err());
        assert_eq!(Objective::parse("target-length=120um").unwrap(), Objective::TargetLength(120.0));
        assert_eq!(Objective::parse("max-alignment").unwrap(), Objective::MaxAlignment);
        // The shared caps.
        assert!(check_replicates(std::path::Path::new(""), "--replicates", MAX_REPLICATES).is_ok());
        let e = check_replicates(std::path::Path::new(""), "--replicates", MAX_REPLICATES + 1).unwrap_err().to_string();
        assert_eq!(e, "--replicates = 100001: must be between 1 and 100000");
        assert!(check_units(MAX_UNITS as u128, "x").is_ok());
        assert!(check_units(MAX_UNITS as u128 + 1, "x").unwrap_err().to_string().contains("limit is 1000000 units"));
        let e = Objective::parse("min-cost").unwrap_err().to_string();
        assert!(e.contains("unknown objective"), "{e}");
    }
}
