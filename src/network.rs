//! The `Network` hub type (schema `selfwire.network/1`): the result of
//! simulating a culture, one entry per replicate, with the culture and the
//! parameters it ran with. Compare, plan, synthesis and rendering read it.

use crate::culture::Culture;
use crate::error::{Error, Result};
use crate::io::num;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Schema name of network files.
pub const NETWORK_SCHEMA: &str = "selfwire.network/1";

/// A simulated network: every replicate of one culture under one parameter set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Network {
    /// Always `selfwire.network/1`.
    pub schema: String,
    /// Tool version.
    pub version: String,
    /// Base seed; replicate `k` runs on RNG stream `k` of this seed.
    pub seed: u64,
    /// The parameters, exactly as the simulator used them (micrometres, seconds).
    pub params: serde_json::Value,
    /// How the culture was mapped onto the lattice.
    pub lattice: LatticeInfo,
    /// The culture simulated.
    pub culture: Culture,
    /// One entry per replicate, in replicate order.
    pub replicates: Vec<Replicate>,
}

/// How a culture's field was mapped onto the simulation lattice.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatticeInfo {
    /// Lattice constant a0, um.
    pub a0_um: f64,
    /// Lattice sites `[nx, ny]`; site (i, j) has its centre at ((i+0.5) a0, (j+0.5) a0).
    pub sites: [usize; 2],
    /// Largest distance between a soma's position and its lattice cell centre, um.
    pub max_soma_shift_um: f64,
    /// Somata whose lattice cell already holds another soma (ids). They stay
    /// separate somata and targets: sources are deposited at exact positions,
    /// but the lattice cannot resolve their fields apart.
    #[serde(default)]
    pub shared_cell_somata: Vec<u32>,
}

/// One replicate's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Replicate {
    /// Replicate index (RNG stream).
    pub replicate: u64,
    /// The seed (same as `Network::seed`).
    pub seed: u64,
    /// Synapses formed, in time order.
    pub connections: Vec<Connection>,
    /// Every walker (neurite) that was sent, in emission order.
    pub walkers: Vec<WalkerRecord>,
    /// Length-weighted <cos 2(theta - stripe axis)> over neurite segments of
    /// the neurites present at the end (null without stripes).
    pub alignment: Option<f64>,
    /// Simulated time at the end, s.
    pub t_end_s: f64,
    /// Why the run stopped: `quiescent` (no walker left and no soma can send
    /// one) or `time-limit`.
    pub stop: String,
}

/// A synapse: the walker of soma `from` reached soma `to` or one of its neurites.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Connection {
    pub from: u32,
    pub to: u32,
    pub contact: Contact,
    /// Time of contact, s.
    pub t: f64,
    /// Straight-line distance between the two somata, um.
    pub length_um: f64,
    /// Index of the walker (in `walkers`) that made it.
    pub walker: usize,
}

/// What a walker touched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Contact {
    Soma,
    Neurite,
}

/// A walker's fate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fate {
    Connected,
    Degenerated,
    Growing,
}

/// One walker (growth cone) and its neurite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WalkerRecord {
    /// Id of the soma that sent it.
    pub soma: u32,
    pub fate: Fate,
    /// Time it was sent, s.
    pub t_start: f64,
    /// Time it connected or degenerated (or the end time if still growing), s.
    pub t_end: f64,
    /// Neurite length, um.
    pub path_length_um: f64,
    /// Triggering-agent quanta it emitted.
    pub t_quanta: u32,
    /// Neurite length when it first emitted T (null if it never did), um.
    pub first_trigger_length_um: Option<f64>,
    /// Its critical length L_c = (Gamma - Omega)/lambda at that moment, um.
    /// With attractant uptake dE/dt turns negative only past it, so the first
    /// trigger length is never shorter.
    pub first_trigger_lc_um: Option<f64>,
    /// Unit heading of each move, as `[cos, sin]` sums over the moves made
    /// before and after the switch length L_c (for the pipette experiment).
    pub heading_before_lc: [f64; 2],
    pub heading_after_lc: [f64; 2],
    /// Path of the neurite `[x, y]` in um, from the soma to the tip. Degenerated
    /// neurites keep their path here but are removed from the culture.
    pub path_um: Vec<[f64; 2]>,
}

impl WalkerRecord {
    /// A neurite known only by its path `[x, y]` in um, from the soma to the
    /// tip (a tracing, a hand-made network): its length is the path's; it
    /// has no times, trigger quanta or headings.
    pub fn along(soma: u32, fate: Fate, path_um: Vec<[f64; 2]>) -> Self {
        let path_length_um = path_um.windows(2).map(|s| (s[1][0] - s[0][0]).hypot(s[1][1] - s[0][1])).sum();
        WalkerRecord {
            soma,
            fate,
            t_start: 0.0,
            t_end: 0.0,
            path_length_um,
            t_quanta: 0,
            first_trigger_length_um: None,
            first_trigger_lc_um: None,
            heading_before_lc: [0.0, 0.0],
            heading_after_lc: [0.0, 0.0],
            path_um,
        }
    }
}

impl Network {
    /// Read and validate a network file (the one check compare, synth and
    /// calibrate all apply).
    pub fn load(path: &Path) -> Result<Self> {
        let n: Network = crate::io::read_json(path)?;
        n.validate(path)?;
        Ok(n)
    }

    /// Check a network read from a file; `path` names it in errors. The
    /// schema, the culture (as [`Culture::validate`]), at least one
    /// replicate, every connection and walker naming a soma of the culture,
    /// finite non-negative lengths and alignments within [-1, 1].
    pub fn validate(&self, path: &Path) -> Result<()> {
        if self.schema != NETWORK_SCHEMA {
            return Err(Error::invalid(path, "schema", format!("{:?}", self.schema), format!("expected \"{NETWORK_SCHEMA}\"")));
        }
        self.culture.validate(path).map_err(|e| match e {
            Error::Invalid { path, field, value, msg } => Error::Invalid { path, field: format!("culture.{field}"), value, msg },
            other => other,
        })?;
        if self.replicates.is_empty() {
            return Err(Error::invalid(path, "replicates", "[]", "the network has no replicates"));
        }
        let mut ids: Vec<u32> = self.culture.somata.iter().map(|s| s.id).collect();
        ids.sort_unstable();
        let known = |id: u32| ids.binary_search(&id).is_ok();
        for (r, rep) in self.replicates.iter().enumerate() {
            for (k, c) in rep.connections.iter().enumerate() {
                let f = |s: &str| format!("replicates[{r}].connections[{k}].{s}");
                for (name, id) in [("from", c.from), ("to", c.to)] {
                    if !known(id) {
                        return Err(Error::invalid(path, f(name), id, "no soma has this id"));
                    }
                }
                if !(c.length_um.is_finite() && c.length_um >= 0.0) {
                    return Err(Error::invalid(path, f("length_um"), num(c.length_um), "must be a finite number >= 0"));
                }
                if c.walker >= rep.walkers.len() {
                    return Err(Error::invalid(path, f("walker"), c.walker, format!("no such walker (the replicate has {})", rep.walkers.len())));
                }
            }
            for (k, w) in rep.walkers.iter().enumerate() {
                if !known(w.soma) {
                    return Err(Error::invalid(path, format!("replicates[{r}].walkers[{k}].soma"), w.soma, "no soma has this id"));
                }
                if !(w.path_length_um.is_finite() && w.path_length_um >= 0.0) {
                    let f = format!("replicates[{r}].walkers[{k}].path_length_um");
                    return Err(Error::invalid(path, f, num(w.path_length_um), "must be a finite number >= 0"));
                }
                if let Some(p) = w.path_um.iter().flatten().find(|v| !v.is_finite()) {
                    return Err(Error::invalid(path, format!("replicates[{r}].walkers[{k}].path_um"), num(*p), "must be finite"));
                }
            }
            if let Some(a) = rep.alignment {
                if !(a.is_finite() && a.abs() <= 1.0 + 1e-9) {
                    return Err(Error::invalid(path, format!("replicates[{r}].alignment"), num(a), "must be in [-1, 1]"));
                }
            }
        }
        Ok(())
    }

    /// All connection lengths of all replicates, um.
    pub fn connection_lengths(&self) -> Vec<f64> {
        self.replicates
            .iter()
            .flat_map(|r| r.connections.iter().map(|c| c.length_um))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::culture::{Soma, SomaKind};

    fn net() -> Network {
        let mut c = Culture::new(200.0, 200.0);
        for (id, x) in [(1, 50.0), (2, 150.0)] {
            c.somata.push(Soma { id, x_um: x, y_um: 100.0, radius_um: 6.0, kind: SomaKind::Normal });
        }
        let w = WalkerRecord::along(1, Fate::Connected, vec![[50.0, 100.0], [150.0, 100.0]]);
        Network {
            schema: NETWORK_SCHEMA.into(),
            version: crate::VERSION.into(),
            seed: 1,
            params: serde_json::Value::Null,
            lattice: LatticeInfo { a0_um: 10.0, sites: [20, 20], max_soma_shift_um: 0.0, shared_cell_somata: vec![] },
            culture: c,
            replicates: vec![Replicate {
                replicate: 0,
                seed: 1,
                connections: vec![Connection { from: 1, to: 2, contact: Contact::Soma, t: 1.0, length_um: 100.0, walker: 0 }],
                walkers: vec![w],
                alignment: Some(0.2),
                t_end_s: 1.0,
                stop: "quiescent".into(),
            }],
        }
    }

    #[test]
    fn validation_refuses_what_compare_and_synth_cannot_use() {
        let p = Path::new("n.json");
        net().validate(p).unwrap();
        let check = |f: &dyn Fn(&mut Network), needle: &str| {
            let mut n = net();
            f(&mut n);
            let e = n.validate(p).unwrap_err().to_string();
            assert!(e.starts_with("n.json: ") && e.contains(needle), "{e}");
        };
        check(&|n| n.replicates.clear(), "replicates = []: the network has no replicates");
        check(&|n| n.replicates[0].connections[0].from = 9, "replicates[0].connections[0].from = 9: no soma has this id");
        check(&|n| n.replicates[0].walkers[0].soma = 7, "replicates[0].walkers[0].soma = 7: no soma has this id");
        check(&|n| n.replicates[0].alignment = Some(5.0), "replicates[0].alignment = 5: must be in [-1, 1]");
        check(&|n| n.replicates[0].connections[0].length_um = -1.0, "length_um = -1");
        check(&|n| n.culture.somata[0].radius_um = 1e6, "culture.somata[0].radius_um = 1e6");
        check(&|n| n.schema = "selfwire.network/9".into(), "schema");
    }
}
