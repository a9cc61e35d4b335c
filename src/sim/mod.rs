//! The Segev & Ben-Jacob communicating-walkers model of chemotactic self-wiring.
//! (Scaffolding: the public API below is what the other stages call.)

use crate::culture::Culture;
use crate::error::Result;
use crate::network::{Network, Replicate};

/// Model parameters (see `calibration/model.toml`).
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// Critical length L_c of the first neurite, um.
    pub lc_um: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params { lc_um: 100.0 }
    }
}

/// Simulate one replicate (RNG stream `replicate` of `seed`).
pub fn simulate_replicate(_c: &Culture, _p: &Params, _seed: u64, _replicate: u64) -> Result<Replicate> {
    unimplemented!("scaffolding")
}

/// Simulate `replicates` replicates in parallel; identical to a serial run.
pub fn simulate(_c: &Culture, _p: &Params, _seed: u64, _replicates: u64) -> Result<Network> {
    unimplemented!("scaffolding")
}
