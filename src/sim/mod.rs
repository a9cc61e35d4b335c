//! The Segev & Ben-Jacob communicating-walkers model of chemotactic
//! self-wiring (paper in `shared/seed`, sections 3-5).
//!
//! - Somata are stationary, one lattice cell each; they emit the
//!   chemo-repellent R continuously and answer a walker's triggering agent T
//!   with a quantum of chemo-attractant A.
//! - Walkers (growth cones) move off-lattice by steps d in one of 12
//!   directions relative to their last move, drawn from
//!   `P(n) = P0(n) + G_A S(A) grad_n A - G_R S(R) grad_n R` with direction
//!   counters and threshold N_C; their internal energy obeys
//!   `dE/dt = Gamma(N_j) - Omega - lambda L + K A`.
//! - Fields obey `dC/dt = D lap C - lambda C + sources` on the lattice
//!   ([`field`]).
//!
//! `sim` does no I/O. Each replicate is a unit of work with its own RNG
//! stream (`ChaCha8Rng::seed_from_u64(seed)` with `set_stream(replicate)`), so
//! replicates may run in any order, on any thread or machine, and give the
//! same bytes.

pub mod bench;
pub mod contact;
pub mod engine;
pub mod expo;
pub mod field;
pub mod green;
pub mod limits;
pub mod params;
pub mod scenario;
pub mod tick;

pub use engine::Prepared;
pub use params::Params;

use crate::culture::Culture;
use crate::error::Result;
use crate::network::{Network, Replicate, NETWORK_SCHEMA};
use rayon::prelude::*;

/// Simulate one replicate (RNG stream `replicate` of `seed`).
pub fn simulate_replicate(culture: &Culture, params: &Params, seed: u64, replicate: u64) -> Result<Replicate> {
    let prep = Prepared::new(culture, params)?;
    Ok(engine::run(&prep, seed, replicate))
}

/// Simulate replicates `0..replicates` in parallel; identical to a serial run.
pub fn simulate(culture: &Culture, params: &Params, seed: u64, replicates: u64) -> Result<Network> {
    let prep = Prepared::new(culture, params)?;
    let reps: Vec<Replicate> = (0..replicates).into_par_iter().map(|r| engine::run(&prep, seed, r)).collect();
    Ok(network(&prep, seed, reps))
}

/// Assemble a `Network` from replicates run on `prep`.
pub fn network(prep: &Prepared, seed: u64, replicates: Vec<Replicate>) -> Network {
    Network {
        schema: NETWORK_SCHEMA.into(),
        version: crate::VERSION.into(),
        seed,
        params: prep.p.to_json(),
        lattice: prep.lattice.clone(),
        culture: prep.culture.clone(),
        replicates,
    }
}

/// Length-weighted `<cos 2(theta - axis)>` over the segments of `paths`
/// (axial order parameter: 1 all along the axis, -1 all across, 0 isotropic);
/// `None` if there is no length.
pub fn alignment(paths: &[Vec<[f64; 2]>], axis_deg: f64) -> Option<f64> {
    let ax = axis_deg.to_radians();
    let (mut num, mut den) = (0.0, 0.0);
    for path in paths {
        for s in path.windows(2) {
            let (dx, dy) = (s[1][0] - s[0][0], s[1][1] - s[0][1]);
            let l = dx.hypot(dy);
            if l > 0.0 {
                num += l * (2.0 * (dy.atan2(dx) - ax)).cos();
                den += l;
            }
        }
    }
    (den > 0.0).then(|| num / den)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_of_known_paths() {
        let along = vec![vec![[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]];
        assert!((alignment(&along, 0.0).unwrap() - 1.0).abs() < 1e-12);
        assert!((alignment(&along, 180.0).unwrap() - 1.0).abs() < 1e-12);
        assert!((alignment(&along, 90.0).unwrap() + 1.0).abs() < 1e-12);
        let diag = vec![vec![[0.0, 0.0], [10.0, 10.0]]];
        assert!(alignment(&diag, 0.0).unwrap().abs() < 1e-12);
        assert_eq!(alignment(&[], 0.0), None);
    }
}
