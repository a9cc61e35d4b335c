//! Comparison of an observed network with a simulated one (schema
//! `selfwire.comparison/1`): connection-length histograms on common bins
//! (KS, Wasserstein-1, chi-square), stripe alignment with a bootstrap interval
//! over replicates, degree distributions, and the distance between the
//! normalised-Laplacian spectra of the wiring graphs (the paper's conclusion
//! proposes characterising a network by its adjacency spectrum).
//!
//! Both sides are first reduced to a [`Sample`]: the vertices (soma ids) and,
//! per replicate, the distinct connected soma pairs with their straight-line
//! lengths (the paper's connection length) and the alignment. Simulated
//! connections are directed synapses; a pair wired both ways counts once, so
//! simulated and segmented networks are measured alike.
//!
//! A statistic that cannot be computed is reported as
//! `{"unavailable": "why"}`, and the rest is still computed.

pub mod stats;

use crate::culture::{Contacts, Culture};
use crate::error::{Error, Result};
use crate::network::Network;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Schema name of comparison files.
pub const COMPARISON_SCHEMA: &str = "selfwire.comparison/1";

/// Largest number of connected vertices per graph for the spectral distance
/// (Jacobi is O(n^3) per sweep; 600 vertices take about a second).
pub const MAX_SPECTRUM_VERTICES: usize = 600;

/// One replicate's wiring graph.
#[derive(Debug, Clone, PartialEq)]
pub struct Graph {
    /// Distinct connected pairs, as vertex indices (smaller first), sorted.
    pub edges: Vec<(usize, usize)>,
    /// Straight-line length of each pair, um (same order as `edges`).
    pub lengths_um: Vec<f64>,
    /// Stripe alignment order parameter, if defined.
    pub alignment: Option<f64>,
}

/// A network reduced to what the comparison needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// `culture` (segmented observation) or `network` (simulation output).
    pub kind: &'static str,
    /// Soma ids, one per vertex, ascending.
    pub vertices: Vec<u32>,
    /// Field size, um.
    pub size_um: [f64; 2],
    /// One graph per replicate (a segmented culture has one).
    pub graphs: Vec<Graph>,
    /// Seed of the simulation (networks only).
    pub seed: Option<u64>,
    /// Histogram bin width the observation used, if any, um.
    pub bin_um: Option<f64>,
    /// Which contacts the connections hold.
    pub contacts: Contacts,
    /// Synapses of the network that `contacts` left out (on neurites).
    pub left_out: usize,
}

fn index_of(ids: &BTreeMap<u32, usize>, id: u32, path: &Path, what: &str) -> Result<usize> {
    ids.get(&id)
        .copied()
        .ok_or_else(|| Error::invalid(path, what, id, "no soma has this id"))
}

fn graph_from_pairs(pairs: Vec<(usize, usize, f64)>, alignment: Option<f64>) -> Graph {
    let mut pairs: Vec<(usize, usize, f64)> =
        pairs.into_iter().filter(|p| p.0 != p.1).map(|(a, b, l)| (a.min(b), a.max(b), l)).collect();
    pairs.sort_by_key(|x| (x.0, x.1));
    pairs.dedup_by(|x, y| x.0 == y.0 && x.1 == y.1);
    Graph {
        edges: pairs.iter().map(|p| (p.0, p.1)).collect(),
        lengths_um: pairs.iter().map(|p| p.2).collect(),
        alignment,
    }
}

impl Sample {
    /// The observation carried by a segmented culture. Errors when the culture
    /// has no `observed` block.
    pub fn from_culture(c: &Culture, path: &Path) -> Result<Sample> {
        let obs = c.observed.as_ref().ok_or_else(|| Error::Parse {
            path: path.to_path_buf(),
            msg: "culture has no \"observed\" block (segment an image, or pass a net.json)".into(),
        })?;
        let mut vertices: Vec<u32> = c.somata.iter().map(|s| s.id).collect();
        vertices.sort_unstable();
        let ids: BTreeMap<u32, usize> = vertices.iter().enumerate().map(|(i, &id)| (id, i)).collect();
        let mut pairs = Vec::with_capacity(obs.connections.len());
        for (k, oc) in obs.connections.iter().enumerate() {
            let a = index_of(&ids, oc.a, path, &format!("observed.connections[{k}].a"))?;
            let b = index_of(&ids, oc.b, path, &format!("observed.connections[{k}].b"))?;
            if !oc.length_um.is_finite() || oc.length_um < 0.0 {
                return Err(Error::invalid(
                    path,
                    format!("observed.connections[{k}].length_um"),
                    oc.length_um,
                    "must be a finite number >= 0",
                ));
            }
            pairs.push((a, b, oc.length_um));
        }
        let alignment = obs.alignment.map(|a| a.order_parameter);
        let bin = obs.connection_length_histogram.bin_um;
        Ok(Sample {
            kind: "culture",
            vertices,
            size_um: c.size_um,
            graphs: vec![graph_from_pairs(pairs, alignment)],
            seed: None,
            bin_um: (bin.is_finite() && bin > 0.0).then_some(bin),
            contacts: obs.contacts,
            left_out: 0,
        })
    }

    /// Every replicate of a simulated network; every soma is a vertex. Only
    /// the synapses `contacts` names count (the observation's kind).
    pub fn from_network(n: &Network, path: &Path, contacts: Contacts) -> Result<Sample> {
        let mut vertices: Vec<u32> = n.culture.somata.iter().map(|s| s.id).collect();
        vertices.sort_unstable();
        let ids: BTreeMap<u32, usize> = vertices.iter().enumerate().map(|(i, &id)| (id, i)).collect();
        let mut graphs = Vec::with_capacity(n.replicates.len());
        let mut left_out = 0;
        for (r, rep) in n.replicates.iter().enumerate() {
            let mut pairs = Vec::with_capacity(rep.connections.len());
            for (k, c) in rep.connections.iter().enumerate() {
                let f = |s: &str| format!("replicates[{r}].connections[{k}].{s}");
                let a = index_of(&ids, c.from, path, &f("from"))?;
                let b = index_of(&ids, c.to, path, &f("to"))?;
                if contacts.counts(c.contact) {
                    pairs.push((a, b, c.length_um));
                } else {
                    left_out += 1;
                }
            }
            graphs.push(graph_from_pairs(pairs, rep.alignment));
        }
        Ok(Sample {
            kind: "network",
            vertices,
            size_um: n.culture.size_um,
            graphs,
            seed: Some(n.seed),
            bin_um: None,
            contacts,
            left_out,
        })
    }

    /// All connection lengths of all replicates, um.
    pub fn lengths(&self) -> Vec<f64> {
        self.graphs.iter().flat_map(|g| g.lengths_um.iter().copied()).collect()
    }

    /// Number of distinct connected pairs over all replicates.
    pub fn connection_count(&self) -> usize {
        self.graphs.iter().map(|g| g.edges.len()).sum()
    }

    /// Alignment of each replicate where defined.
    pub fn alignments(&self) -> Vec<f64> {
        self.graphs.iter().filter_map(|g| g.alignment).collect()
    }

    /// Degrees of every vertex in every replicate, pooled.
    pub fn degrees(&self) -> Vec<f64> {
        self.graphs
            .iter()
            .flat_map(|g| stats::degrees(self.vertices.len(), &g.edges).into_iter().map(|d| d as f64))
            .collect()
    }

    /// Fraction of vertices with at least one connection, averaged over replicates.
    pub fn connected_fraction(&self) -> Option<f64> {
        if self.vertices.is_empty() {
            return None;
        }
        let per: Vec<f64> = self
            .graphs
            .iter()
            .map(|g| {
                let d = stats::degrees(self.vertices.len(), &g.edges);
                d.iter().filter(|&&k| k > 0).count() as f64 / d.len() as f64
            })
            .collect();
        stats::mean(&per)
    }
}

/// What `compare` was handed: a culture with an observation, or a network.
#[derive(Debug, Clone)]
pub enum Input {
    Culture(Box<Culture>),
    Network(Box<Network>),
}

/// Read `path` as a culture (`selfwire.culture/1`) or a network
/// (`selfwire.network/1`), by its `schema` field.
pub fn load_input(path: &Path) -> Result<Input> {
    let v: serde_json::Value = crate::io::read_json(path)?;
    let schema = v.get("schema").and_then(|s| s.as_str()).unwrap_or("");
    let parse = |e: serde_json::Error| Error::Parse { path: path.to_path_buf(), msg: format!("invalid JSON: {e}") };
    match schema {
        crate::culture::CULTURE_SCHEMA => {
            let c: Culture = serde_json::from_value(v).map_err(parse)?;
            c.validate(path)?;
            Ok(Input::Culture(Box::new(c)))
        }
        crate::network::NETWORK_SCHEMA => {
            let n: Network = serde_json::from_value(v).map_err(parse)?;
            n.validate(path)?;
            Ok(Input::Network(Box::new(n)))
        }
        other => Err(Error::invalid(
            path,
            "schema",
            format!("{other:?}"),
            format!(
                "expected \"{}\" or \"{}\"",
                crate::culture::CULTURE_SCHEMA,
                crate::network::NETWORK_SCHEMA
            ),
        )),
    }
}

impl Input {
    /// Reduce to a [`Sample`].
    pub fn sample(&self, path: &Path) -> Result<Sample> {
        match self {
            Input::Culture(c) => Sample::from_culture(c, path),
            Input::Network(n) => Sample::from_network(n, path, Contacts::All),
        }
    }
}

/// Checked comparison options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Common histogram bin width, um; `None` takes the observation's bin
    /// width, else [`DEFAULT_BIN_UM`].
    pub bin_um: Option<f64>,
    /// Bootstrap resamples for confidence intervals.
    pub resamples: usize,
    /// Seed of the bootstrap RNG.
    pub seed: u64,
}

/// Most bootstrap resamples accepted (each is a mean over the replicates;
/// a million already pins a 95% interval far below its own sampling error).
pub const MAX_RESAMPLES: usize = 1_000_000;

/// Histogram bin width when neither the user nor the observation gives one:
/// two lattice constants, fine enough to resolve the paper's two length scales.
pub const DEFAULT_BIN_UM: f64 = 20.0;

impl Default for Options {
    fn default() -> Self {
        Options { bin_um: None, resamples: 2000, seed: 0 }
    }
}

/// A statistic, or why it could not be computed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Stat<T> {
    Value(T),
    Unavailable { unavailable: String },
}

impl<T> Stat<T> {
    fn none(why: impl Into<String>) -> Self {
        Stat::Unavailable { unavailable: why.into() }
    }
    /// The value, if computed.
    pub fn value(&self) -> Option<&T> {
        match self {
            Stat::Value(v) => Some(v),
            Stat::Unavailable { .. } => None,
        }
    }
}

/// Connection-length histogram statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistogramStats {
    pub ks_statistic: f64,
    pub ks_p_value: f64,
    /// `exact` or `asymptotic`.
    pub ks_method: String,
    /// Wasserstein-1 distance between the length samples, um.
    pub wasserstein_um: f64,
    /// Chi-square on the common bins, after merging sparse bins (null when
    /// fewer than two merged bins remain).
    pub chi2: Option<f64>,
    pub chi2_dof: Option<usize>,
    pub chi2_p_value: Option<f64>,
    /// Mean connection length of each side, um.
    pub observed_mean_um: f64,
    pub simulated_mean_um: f64,
}

/// Alignment comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlignmentStats {
    pub observed: f64,
    pub simulated_mean: f64,
    /// observed - simulated_mean.
    pub difference: f64,
    /// 95 % bootstrap interval of the difference (resampling replicates).
    pub ci95: [f64; 2],
    /// Standard deviation of the simulated replicates' alignments (the
    /// spread one culture shows from growth to growth).
    pub simulated_sd: f64,
    /// Simulated replicates with an alignment.
    pub simulated_replicates: usize,
}

/// Degree comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DegreeStats {
    pub observed_mean: f64,
    pub simulated_mean: f64,
    pub ks_p_value: f64,
}

/// Spectral comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpectrumStats {
    /// Wasserstein-1 distance between the eigenvalue distributions of the
    /// normalised Laplacians (observed vs all simulated replicates pooled), in [0, 2].
    pub distance: f64,
    /// Mean distance of one simulated replicate from the other replicates
    /// pooled: the model's own spread, for scale (null with one replicate).
    pub simulated_spread: Option<f64>,
    pub method: String,
}

/// The histograms on their common bins.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bins {
    pub bin_um: f64,
    /// Observed counts per bin (all observed replicates pooled).
    pub observed: Vec<u64>,
    /// Simulated counts per bin, all replicates pooled.
    pub simulated: Vec<u64>,
    /// Number of replicates on each side (to scale pooled counts).
    pub observed_replicates: usize,
    pub simulated_replicates: usize,
}

/// Description of one input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputInfo {
    pub path: String,
    pub kind: String,
    pub somata: usize,
    pub replicates: usize,
    pub connections: usize,
}

/// The seeds involved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Seeds {
    pub observed: Option<u64>,
    pub simulated: Option<u64>,
    pub bootstrap: u64,
}

/// The comparison file (`selfwire.comparison/1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    pub schema: String,
    pub version: String,
    pub seeds: Seeds,
    pub inputs: BTreeMap<String, InputInfo>,
    /// Comparison options and the simulation's parameters.
    pub params: serde_json::Value,
    /// Which connections both sides count: `soma`, neurites that reach
    /// another cell's soma; `all`, also those ending on its neurites.
    pub contacts: Contacts,
    pub bins: Bins,
    pub histogram: Stat<HistogramStats>,
    pub alignment: Stat<AlignmentStats>,
    pub degree: Stat<DegreeStats>,
    pub spectrum: Stat<SpectrumStats>,
    /// Notes on the inputs (e.g. differing soma counts).
    pub notes: Vec<String>,
    /// The statistics in plain words.
    pub reading: Vec<String>,
}

fn spectrum_of(n: usize, g: &Graph) -> Option<Vec<f64>> {
    let connected = stats::degrees(n, &g.edges).iter().filter(|&&d| d > 0).count();
    (connected <= MAX_SPECTRUM_VERTICES).then(|| stats::normalized_laplacian_spectrum(n, &g.edges))
}

/// Compare `obs` with `sim`. `sim_params` is recorded as given.
pub fn compare(
    obs: &Sample,
    obs_path: &Path,
    sim: &Sample,
    sim_path: &Path,
    sim_params: &serde_json::Value,
    opts: &Options,
) -> Result<Comparison> {
    if sim.graphs.is_empty() {
        return Err(Error::invalid(sim_path, "replicates", "[]", "the network has no replicates"));
    }
    if obs.graphs.is_empty() {
        return Err(Error::invalid(obs_path, "replicates", "[]", "the network has no replicates"));
    }
    for k in 0..2 {
        let (a, b) = (obs.size_um[k], sim.size_um[k]);
        if (a - b).abs() > 0.01 * a.max(b) {
            return Err(Error::Usage(format!(
                "{} and {}: fields differ ({} x {} um observed, {} x {} um simulated); simulate the observed culture",
                obs_path.display(),
                sim_path.display(),
                obs.size_um[0],
                obs.size_um[1],
                sim.size_um[0],
                sim.size_um[1]
            )));
        }
    }
    let mut notes = Vec::new();
    if obs.contacts != sim.contacts {
        return Err(Error::invalid(
            sim_path,
            "contacts",
            sim.contacts.name(),
            format!("the observation counts \"{}\" contacts; count the simulated ones alike", obs.contacts.name()),
        ));
    }
    if sim.left_out > 0 {
        notes.push(format!(
            "{} simulated synapses on another cell's neurite are not counted: the observation reports only neurites that reach a soma (segment with side_branches to report both)",
            sim.left_out
        ));
    }
    if obs.vertices.len() != sim.vertices.len() {
        notes.push(format!(
            "observed has {} somata, the simulation {} (differing somata)",
            obs.vertices.len(),
            sim.vertices.len()
        ));
    }
    let bin = opts.bin_um.or(obs.bin_um).unwrap_or(DEFAULT_BIN_UM);
    if !(bin.is_finite() && bin > 0.0) {
        return Err(Error::invalid("", "bin_um", bin, "must be > 0"));
    }
    let (lo, ls) = (obs.lengths(), sim.lengths());
    let max_len = lo.iter().chain(&ls).copied().fold(0.0, f64::max);
    let nbins = ((max_len / bin).floor() as usize + 1).min(100_000);
    let (ho, hs) = (stats::histogram(&lo, bin, nbins), stats::histogram(&ls, bin, nbins));
    let mut reading = Vec::new();

    // Connection lengths.
    let histogram = if lo.is_empty() {
        Stat::none(format!("{} has no connections", if obs.kind == "culture" { "observed culture" } else { "observed network" }))
    } else if ls.is_empty() {
        Stat::none("simulated network has no connections")
    } else {
        let ks = stats::ks_two_sample(&lo, &ls).expect("both non-empty");
        let w = stats::wasserstein1(&lo, &ls).expect("both non-empty");
        let (rt, st) = (lo.len() as f64, ls.len() as f64);
        // Merge bins until each side's expected count is at least 5.
        let min_total = (5.0 * (rt + st) / rt.min(st)).ceil() as u64;
        let (mr, ms, _) = stats::merge_sparse_bins(&ho, &hs, min_total);
        let chi = stats::chi2_two_sample(&mr, &ms);
        let h = HistogramStats {
            ks_statistic: ks.statistic,
            ks_p_value: ks.p_value,
            ks_method: ks.method.into(),
            wasserstein_um: w,
            chi2: chi.map(|c| c.statistic),
            chi2_dof: chi.map(|c| c.dof),
            chi2_p_value: chi.map(|c| c.p_value),
            observed_mean_um: stats::mean(&lo).unwrap_or(0.0),
            simulated_mean_um: stats::mean(&ls).unwrap_or(0.0),
        };
        let verdict = if h.ks_p_value >= 0.05 { "are consistent with each other" } else { "differ" };
        let longer = if h.simulated_mean_um > h.observed_mean_um { "longer" } else { "shorter" };
        reading.push(format!(
            "Connection lengths {verdict} (KS {}; Wasserstein distance {:.0} um). Simulated connections are on average {:.0} um {longer} than observed ({:.0} um vs {:.0} um).",
            p_text(h.ks_p_value),
            h.wasserstein_um,
            (h.simulated_mean_um - h.observed_mean_um).abs(),
            h.simulated_mean_um,
            h.observed_mean_um
        ));
        Stat::Value(h)
    };
    if let Stat::Unavailable { unavailable } = &histogram {
        reading.push(format!("Connection lengths cannot be compared: {unavailable}."));
    }

    // Alignment.
    let (ao, asim) = (obs.alignments(), sim.alignments());
    let alignment = if ao.is_empty() {
        Stat::none(if obs.kind == "culture" {
            "observed culture has no alignment (no stripes were detected)"
        } else {
            "observed network has no alignment (no stripes)"
        })
    } else if asim.is_empty() {
        Stat::none("simulated network has no alignment (no stripes)")
    } else {
        let (o, s) = (stats::mean(&ao).unwrap_or(0.0), stats::mean(&asim).unwrap_or(0.0));
        let ci = stats::bootstrap_diff_ci(&ao, &asim, 0.95, opts.resamples, opts.seed).unwrap_or([o - s; 2]);
        let sd = if asim.len() > 1 {
            (asim.iter().map(|x| (x - s).powi(2)).sum::<f64>() / (asim.len() - 1) as f64).sqrt()
        } else {
            0.0
        };
        let a = AlignmentStats {
            observed: o,
            simulated_mean: s,
            difference: o - s,
            ci95: ci,
            simulated_sd: sd,
            simulated_replicates: asim.len(),
        };
        let agree = if ci[0] <= 0.0 && 0.0 <= ci[1] {
            "includes 0: the alignments agree".to_string()
        } else if sd > 0.0 && (o - s).abs() <= 2.0 * sd {
            format!("excludes 0, but the observation lies within two replicate standard deviations ({sd:.2}) of the model")
        } else {
            "excludes 0: the alignments differ".to_string()
        };
        reading.push(format!(
            "Neurite alignment with the stripes (1 = along, 0 = no preference, -1 = across): observed {:.2}, simulated {:.2}; difference {:+.2}, 95% interval [{:+.2}, {:+.2}] {agree}.",
            a.observed, a.simulated_mean, a.difference, ci[0], ci[1]
        ));
        Stat::Value(a)
    };
    if let Stat::Unavailable { unavailable } = &alignment {
        reading.push(format!("Alignment cannot be compared: {unavailable}."));
    }

    // Degrees.
    let (dobs, dsim) = (obs.degrees(), sim.degrees());
    let degree = match stats::ks_two_sample(&dobs, &dsim) {
        None => Stat::none("a network has no somata"),
        Some(ks) => {
            let d = DegreeStats {
                observed_mean: stats::mean(&dobs).unwrap_or(0.0),
                simulated_mean: stats::mean(&dsim).unwrap_or(0.0),
                ks_p_value: ks.p_value,
            };
            reading.push(format!(
                "Connections per soma: observed {:.2}, simulated {:.2} on average (KS {}).",
                d.observed_mean,
                d.simulated_mean,
                p_text(d.ks_p_value)
            ));
            Stat::Value(d)
        }
    };

    // Spectra.
    let spectrum = spectrum_stats(obs, sim);
    match &spectrum {
        Stat::Value(s) => reading.push(match s.simulated_spread {
            Some(sp) => format!(
                "Wiring-graph spectra: distance {:.3} between observed and simulated, against {:.3} between simulated replicates ({}).",
                s.distance,
                sp,
                if s.distance <= 2.0 * sp { "the observed graph looks like a simulated one" } else { "the observed graph is wired differently" }
            ),
            None => format!("Wiring-graph spectra: distance {:.3} (one simulated replicate: no scale to judge it by).", s.distance),
        }),
        Stat::Unavailable { unavailable } => reading.push(format!("Spectra cannot be compared: {unavailable}.")),
    }

    let mut inputs = BTreeMap::new();
    for (name, s, p) in [("observed", obs, obs_path), ("simulated", sim, sim_path)] {
        inputs.insert(
            name.to_string(),
            InputInfo {
                path: p.display().to_string(),
                kind: s.kind.into(),
                somata: s.vertices.len(),
                replicates: s.graphs.len(),
                connections: s.connection_count(),
            },
        );
    }
    Ok(Comparison {
        schema: COMPARISON_SCHEMA.into(),
        version: crate::VERSION.into(),
        seeds: Seeds { observed: obs.seed, simulated: sim.seed, bootstrap: opts.seed },
        inputs,
        params: serde_json::json!({
            "bin_um": bin,
            "bootstrap_resamples": opts.resamples,
            "simulation": sim_params,
        }),
        contacts: obs.contacts,
        bins: Bins {
            bin_um: bin,
            observed: ho,
            simulated: hs,
            observed_replicates: obs.graphs.len(),
            simulated_replicates: sim.graphs.len(),
        },
        histogram,
        alignment,
        degree,
        spectrum,
        notes,
        reading,
    })
}

fn spectrum_stats(obs: &Sample, sim: &Sample) -> Stat<SpectrumStats> {
    let spectra = |s: &Sample| -> Option<Vec<Vec<f64>>> { s.graphs.iter().map(|g| spectrum_of(s.vertices.len(), g)).collect() };
    let (Some(so), Some(ss)) = (spectra(obs), spectra(sim)) else {
        return Stat::none(format!("a graph has more than {MAX_SPECTRUM_VERTICES} connected somata"));
    };
    let po: Vec<f64> = so.concat();
    let ps: Vec<f64> = ss.concat();
    let Some(distance) = stats::wasserstein1(&po, &ps) else {
        return Stat::none("a network has no somata");
    };
    let spread = (ss.len() >= 2).then(|| {
        let d: Vec<f64> = (0..ss.len())
            .filter_map(|i| {
                let rest: Vec<f64> = ss.iter().enumerate().filter(|(j, _)| *j != i).flat_map(|(_, v)| v.iter().copied()).collect();
                stats::wasserstein1(&ss[i], &rest)
            })
            .collect();
        stats::mean(&d).unwrap_or(0.0)
    });
    Stat::Value(SpectrumStats {
        distance,
        simulated_spread: spread,
        method: "wasserstein-1 between normalised-Laplacian eigenvalue distributions (isolated somata as 0)".into(),
    })
}

/// `p = 0.123` or `p < 0.001`.
pub fn p_text(p: f64) -> String {
    if p < 0.001 {
        "p < 0.001".into()
    } else if p > 0.999 {
        "p > 0.999".into()
    } else {
        format!("p = {p:.3}")
    }
}

/// A p-value for people: three decimals, or "< 0.001".
pub fn fmt_p(p: f64) -> String {
    if p < 0.001 {
        "< 0.001".into()
    } else {
        format!("{p:.3}")
    }
}

/// Load both files and compare (the library side of `selfwire compare`).
pub fn compare_files(observed: &Path, simulated: &Path, opts: &Options) -> Result<Comparison> {
    let oi = load_input(observed)?;
    let obs = oi.sample(observed)?;
    let si = load_input(simulated)?;
    let Input::Network(net) = &si else {
        return Err(Error::invalid(
            simulated,
            "schema",
            "\"selfwire.culture/1\"",
            "the simulated side must be a network (selfwire.network/1) from `selfwire simulate`",
        ));
    };
    let sim = Sample::from_network(net, simulated, obs.contacts)?;
    let obs_culture = match &oi {
        Input::Culture(c) => c.as_ref(),
        Input::Network(n) => &n.culture,
    };
    same_somata(obs_culture, observed, net, simulated)?;
    compare(&obs, observed, &sim, simulated, &net.params, opts)
}

/// Refuse a simulation of another culture than the observed one: the same
/// soma ids, each within half a lattice cell's diagonal (plus rounding) of
/// its observed position, since the simulator maps somata onto a lattice
/// of constant a0. Fields of equal size but other somata would otherwise be
/// compared as if they were the same culture.
pub fn same_somata(obs: &Culture, obs_path: &Path, net: &Network, sim_path: &Path) -> Result<()> {
    let sim = &net.culture;
    let both = format!("{} and {}", obs_path.display(), sim_path.display());
    let fix = "simulate the observed culture";
    // Fields of different sizes get `compare`'s own error, which says so.
    if (0..2).any(|k| (obs.size_um[k] - sim.size_um[k]).abs() > 0.01 * obs.size_um[k].max(sim.size_um[k])) {
        return Ok(());
    }
    if obs.somata.len() != sim.somata.len() {
        return Err(Error::Usage(format!(
            "{both}: not the same culture ({} somata observed, {} simulated); {fix}",
            obs.somata.len(),
            sim.somata.len()
        )));
    }
    let a0 = if net.lattice.a0_um.is_finite() && net.lattice.a0_um > 0.0 { net.lattice.a0_um } else { 0.0 };
    let tol = 0.5 * a0 * std::f64::consts::SQRT_2 + 1e-6 * obs.size_um[0].max(obs.size_um[1]) + 1e-9;
    let by_id: BTreeMap<u32, &crate::culture::Soma> = sim.somata.iter().map(|s| (s.id, s)).collect();
    for o in &obs.somata {
        let Some(s) = by_id.get(&o.id) else {
            return Err(Error::Usage(format!("{both}: not the same culture (soma {} is not in the simulation); {fix}", o.id)));
        };
        let d = (o.x_um - s.x_um).hypot(o.y_um - s.y_um);
        if d > tol {
            return Err(Error::Usage(format!(
                "{both}: not the same culture (soma {} at ({:.1}, {:.1}) um observed, ({:.1}, {:.1}) um simulated); {fix}",
                o.id, o.x_um, o.y_um, s.x_um, s.y_um
            )));
        }
    }
    Ok(())
}
