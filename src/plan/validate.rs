//! Dwir-style validation (schema `selfwire.validation/1`): cultures grown on
//! different stripe spacings, each simulated from its own somata and stripes
//! and compared with what was observed; then the trend of alignment across
//! spacings, observed against simulated (Spearman's rho).
//!
//! Manifest (TOML, paths relative to the manifest):
//!
//! ```toml
//! seed = 1          # optional, default 0
//! replicates = 8    # optional, default 8
//! [[culture]]
//! path = "spacing-50um.json"   # a segmented culture with `observed` and stripes
//! spacing_um = 50              # optional: overrides the culture's stripe period
//! ```

use super::{run_units, sample_of, units, UnitResult, Variant};
use crate::compare::{self, stats, Comparison, Options, Sample};
use crate::culture::Culture;
use crate::error::{Error, Result};
use crate::sim::Params;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Schema name of validation files.
pub const VALIDATION_SCHEMA: &str = "selfwire.validation/1";

/// Raw manifest, as TOML fills it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawManifest {
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_replicates")]
    pub replicates: u64,
    pub culture: Vec<RawEntry>,
}

fn default_replicates() -> u64 {
    8
}

/// One manifest entry.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawEntry {
    pub path: PathBuf,
    #[serde(default)]
    pub spacing_um: Option<f64>,
}

/// A checked manifest: loaded cultures with their spacings.
#[derive(Debug, Clone)]
pub struct Manifest {
    pub path: PathBuf,
    pub seed: u64,
    pub replicates: u64,
    /// (file, culture, spacing um), in manifest order.
    pub entries: Vec<(PathBuf, Culture, f64)>,
}

impl Manifest {
    /// Read and check a manifest and every culture it lists.
    pub fn load(path: &Path) -> Result<Manifest> {
        let raw: RawManifest = crate::io::read_toml(path)?;
        if raw.culture.len() < 2 {
            return Err(Error::invalid(path, "culture", format!("{} entries", raw.culture.len()), "list at least two cultures (a trend needs several spacings)"));
        }
        super::check_replicates(path, "replicates", raw.replicates)?;
        super::check_units(
            raw.culture.len() as u128 * raw.replicates as u128,
            &format!("{} cultures x {} replicates", raw.culture.len(), raw.replicates),
        )
        .map_err(|e| Error::Parse { path: path.to_path_buf(), msg: e.to_string() })?;
        let base = path.parent().unwrap_or(Path::new("."));
        let mut entries = Vec::new();
        for (i, e) in raw.culture.iter().enumerate() {
            let p = base.join(&e.path);
            // The culture's own error names the culture file; say which
            // manifest entry listed it too.
            let c = Culture::load(&p).map_err(|e| Error::Parse { path: path.to_path_buf(), msg: format!("culture[{i}]: {e}") })?;
            if c.observed.is_none() {
                return Err(Error::Parse { path: p, msg: "culture has no \"observed\" block (segment the image first)".into() });
            }
            if c.somata.is_empty() {
                return Err(Error::invalid(&p, "somata", "[]", "the culture has no somata to simulate"));
            }
            let spacing = match (e.spacing_um, c.stripes) {
                (Some(s), _) if s.is_finite() && s > 0.0 => s,
                (Some(s), _) => return Err(Error::invalid(path, format!("culture[{i}].spacing_um"), s, "must be > 0")),
                (None, Some(st)) => st.period_um,
                (None, None) => {
                    return Err(Error::invalid(&p, "stripes", "null", "no stripes detected; give spacing_um in the manifest"))
                }
            };
            // The spacing is checked like plan's: the culture's stripes must
            // fit in the period (simulate refuses a wider stripe), and the
            // period must fit on the field.
            let field = format!("culture[{i}].spacing_um");
            if let Some(st) = c.stripes.filter(|st| st.width_um > spacing) {
                return Err(Error::invalid(
                    path,
                    field,
                    spacing,
                    format!("narrower than the stripes of {} ({:.1} um wide); the period must be at least the width", p.display(), st.width_um),
                ));
            }
            super::check_spacings(&c, &p, &[spacing], &field).map_err(|e| match e {
                Error::Invalid { field, value, msg, .. } => Error::Invalid { path: path.to_path_buf(), field, value, msg },
                e => e,
            })?;
            entries.push((p, c, spacing));
        }
        Ok(Manifest { path: path.to_path_buf(), seed: raw.seed, replicates: raw.replicates, entries })
    }
}

/// One validated spacing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidationRow {
    pub path: String,
    pub spacing_um: f64,
    pub alignment_observed: Option<f64>,
    pub alignment_simulated_mean: Option<f64>,
    /// 95 % interval of observed - simulated.
    pub alignment_difference_ci95: Option<[f64; 2]>,
    pub ks_p_value: Option<f64>,
    pub wasserstein_um: Option<f64>,
    pub chi2_p_value: Option<f64>,
    pub spectrum_distance: Option<f64>,
    /// What could not be computed for this culture.
    pub unavailable: Vec<String>,
}

/// Agreement of the trend across spacings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trend {
    /// Spearman rho between observed and simulated alignment across spacings.
    pub spearman_rho: Option<f64>,
    /// Spearman rho of spacing against observed / simulated alignment.
    pub observed_vs_spacing_rho: Option<f64>,
    pub simulated_vs_spacing_rho: Option<f64>,
    pub reading: String,
}

/// The validation file (`selfwire.validation/1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Validation {
    pub schema: String,
    pub version: String,
    pub seed: u64,
    pub params: serde_json::Value,
    pub inputs: BTreeMap<String, String>,
    pub replicates: u64,
    pub rows: Vec<ValidationRow>,
    pub trend: Trend,
}

fn why<T>(s: &compare::Stat<T>) -> Option<String> {
    match s {
        compare::Stat::Unavailable { unavailable } => Some(unavailable.clone()),
        compare::Stat::Value(_) => None,
    }
}

fn row_of(path: &Path, spacing: f64, c: &Comparison) -> ValidationRow {
    let mut unavailable = Vec::new();
    for (name, w) in [("histogram", why(&c.histogram)), ("alignment", why(&c.alignment)), ("spectrum", why(&c.spectrum))] {
        if let Some(w) = w {
            unavailable.push(format!("{name}: {w}"));
        }
    }
    let h = c.histogram.value();
    let a = c.alignment.value();
    ValidationRow {
        path: path.display().to_string(),
        spacing_um: spacing,
        alignment_observed: a.map(|a| a.observed),
        alignment_simulated_mean: a.map(|a| a.simulated_mean),
        alignment_difference_ci95: a.map(|a| a.ci95),
        ks_p_value: h.map(|h| h.ks_p_value),
        wasserstein_um: h.map(|h| h.wasserstein_um),
        chi2_p_value: h.and_then(|h| h.chi2_p_value),
        spectrum_distance: c.spectrum.value().map(|s| s.distance),
        unavailable,
    }
}

/// Validate with unit runner `f` (the real simulator in [`validate`]).
pub fn validate_with<F>(m: &Manifest, params: &Params, f: F, progress: &(dyn Fn() + Sync)) -> Result<Validation>
where
    F: Fn(&[Variant], super::Unit) -> Result<UnitResult> + Sync,
{
    let variants: Vec<Variant> = m
        .entries
        .iter()
        .map(|(_, c, s)| {
            let mut c = c.clone();
            c.observed = None;
            if let Some(st) = c.stripes.as_mut() {
                // Manifest::load checked width <= spacing.
                st.period_um = *s;
            }
            Variant { culture: super::with_stripes(&c, *s, c.stripes.map(|x| x.width_um).unwrap_or(s / 5.0)), params: *params }
        })
        .collect();
    super::check_memory(&variants, m.replicates, &m.path)?;
    let us = units(variants.len(), m.replicates);
    let results = run_units(&us, |u| f(&variants, u), progress)?;
    let mut rows = Vec::new();
    for (v, (p, c, s)) in m.entries.iter().enumerate() {
        let rs: Vec<&UnitResult> = results.iter().filter(|r| r.unit.variant == v).collect();
        let contacts = c.observed.as_ref().map_or(crate::culture::Contacts::All, |o| o.contacts);
        let sim: Sample = sample_of(&variants[v].culture, &rs, m.seed, contacts);
        let obs = Sample::from_culture(c, p)?;
        let opts = Options { bin_um: None, resamples: super::RESAMPLES, seed: m.seed.wrapping_add(v as u64) };
        let cmp = compare::compare(&obs, p, &sim, Path::new("(simulated)"), &serde_json::Value::Null, &opts)?;
        rows.push(row_of(p, *s, &cmp));
    }
    let both: Vec<(f64, f64, f64)> = rows
        .iter()
        .filter_map(|r| Some((r.spacing_um, r.alignment_observed?, r.alignment_simulated_mean?)))
        .collect();
    let (sp, ob, si): (Vec<f64>, Vec<f64>, Vec<f64>) = (
        both.iter().map(|x| x.0).collect(),
        both.iter().map(|x| x.1).collect(),
        both.iter().map(|x| x.2).collect(),
    );
    let rho = stats::spearman(&ob, &si);
    let (ro, rs) = (stats::spearman(&sp, &ob), stats::spearman(&sp, &si));
    let reading = match (rho, ro, rs) {
        (Some(r), Some(o), Some(s)) => format!(
            "Across {} spacings, observed and simulated alignment rank alike with rho = {r:.2}; alignment {} with spacing in the cultures (rho {o:.2}) and {} in the model (rho {s:.2}){}.",
            both.len(),
            if o < 0.0 { "falls" } else { "rises" },
            if s < 0.0 { "falls" } else { "rises" },
            if (o < 0.0) == (s < 0.0) { ": the model follows the trend" } else { ": the model does NOT follow the trend" }
        ),
        _ => format!(
            "The trend cannot be judged: {} spacing(s) have both an observed and a simulated alignment, and Spearman's rho needs two with distinct values.",
            both.len()
        ),
    };
    let mut inputs = BTreeMap::new();
    inputs.insert("manifest".to_string(), m.path.display().to_string());
    Ok(Validation {
        schema: VALIDATION_SCHEMA.into(),
        version: crate::VERSION.into(),
        seed: m.seed,
        params: super::knobs::params_json(params),
        inputs,
        replicates: m.replicates,
        rows,
        trend: Trend { spearman_rho: rho, observed_vs_spacing_rho: ro, simulated_vs_spacing_rho: rs, reading },
    })
}

/// Validate with the real simulator.
pub fn validate(m: &Manifest, params: &Params, progress: &(dyn Fn() + Sync)) -> Result<Validation> {
    let seed = m.seed;
    validate_with(m, params, |v, u| super::run_unit(v, seed, u), progress)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::culture::{Histogram, Observed, ObservedConnection, Stripes};

    fn observed_culture(period: f64, align: f64) -> Culture {
        let mut c = super::super::tests::grid_culture(25);
        c.stripes = Some(Stripes { angle_deg: 0.0, period_um: period, width_um: 10.0, phase_um: 0.0 });
        let conns: Vec<ObservedConnection> =
            (0..20).map(|i| ObservedConnection { a: i, b: i + 1, length_um: 150.0 + 10.0 * (i % 5) as f64, contact: None }).collect();
        c.observed = Some(Observed {
            connections: conns,
            contacts: crate::culture::Contacts::Soma,
            connection_length_histogram: Histogram { bin_um: 20.0, counts: vec![] },
            alignment: Some(crate::culture::Alignment { order_parameter: align, fraction_within_10deg: 0.3 }),
            neurite_length_um: 1000.0,
            soma_count: 25,
        });
        c
    }

    #[test]
    fn validation_reports_rows_and_trend() {
        let m = Manifest {
            path: "m.toml".into(),
            seed: 2,
            replicates: 4,
            entries: [50.0, 100.0, 300.0]
                .iter()
                .enumerate()
                .map(|(i, &s)| (PathBuf::from(format!("c{i}.json")), observed_culture(s, 0.6 - 0.2 * i as f64), s))
                .collect(),
        };
        let v = validate_with(&m, &Params::default(), |vs, u| super::super::tests::fake_unit(vs, 2, u), &|| {}).unwrap();
        assert_eq!(v.rows.len(), 3);
        assert!(v.rows.iter().all(|r| r.ks_p_value.is_some() && r.alignment_simulated_mean.is_some()));
        // The stand-in model's alignment falls with spacing, as the observations do.
        assert!((v.trend.spearman_rho.unwrap() - 1.0).abs() < 1e-12, "{:?}", v.trend);
        assert!(v.trend.reading.contains("follows the trend"), "{}", v.trend.reading);
    }
}
