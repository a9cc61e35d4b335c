//! Memory estimate of a simulation, checked before anything is allocated, so
//! a culture that would not fit is refused with the estimate and the limit
//! instead of being killed by the OS hours into a run.
//!
//! The estimate counts what grows with the lattice and the somata:
//!
//! - shared by all replicates (`Prepared`): the domain's two `f32` planes, the
//!   steady R and A fields (`f32` each), and while they are solved the
//!   conjugate-gradient solver's six `f64` vectors: 64 bytes per site;
//! - per replicate running at the same time: the transient T and A fields
//!   (value, next value, centre coefficient and the tick propagator's
//!   scratch plane, `f32` each) and the neurite
//!   contact grid (one `Vec` header per a0 cell): 56 bytes per site;
//! - per soma: its lattice site, state, k-d tree entry and copy in the output;
//! - per walker of every replicate kept for the output: its record, and an
//!   allowance for its path of `4 L_c / d` points (a walker rarely grows past
//!   a few L_c before it connects or degenerates), counted four times over for
//!   the path's copies and its JSON text.
//!
//! [`check`] also applies the lattice-site cap (`lattice.max_sites`), which
//! `Prepared::new` checks again for callers that do not come through here.

use super::Params;
use crate::culture::Culture;
use crate::error::{Error, Result};

/// Bytes per lattice site shared by all replicates (see the module docs).
pub const SHARED_BYTES_PER_SITE: u64 = 2 * 4 + 2 * 4 + 6 * 8;
/// Bytes per lattice site of one running replicate.
pub const REPLICATE_BYTES_PER_SITE: u64 = 2 * 4 * 4 + 24;
/// Bytes per soma (site, state, index entry, culture copies).
pub const BYTES_PER_SOMA: u64 = 512;
/// Bytes of one walker record without its path.
pub const BYTES_PER_WALKER: u64 = 256;
/// Bytes per path point: two `f64`, kept as a path and a rounded copy, and
/// its JSON text (about 32 bytes pretty-printed).
pub const BYTES_PER_PATH_POINT: u64 = 4 * 16;
/// Fixed cost of the process, bytes.
pub const BASE_BYTES: u64 = 64 * 1024 * 1024;

/// A simulation's estimated size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Estimate {
    /// Lattice sites including the ghost frame.
    pub sites: u64,
    /// Estimated peak memory, bytes.
    pub bytes: u64,
}

/// Estimate the peak memory of `replicates` replicates of `culture`, of which
/// at most `threads` run at the same time.
pub fn estimate(culture: &Culture, p: &Params, replicates: u64, threads: u64) -> Estimate {
    // Saturating arithmetic throughout: a field of 1e5 um on a 1 um lattice
    // with many replicates must give a huge estimate, never wrap around.
    let edge = |um: f64| (um / p.a0_um).ceil().max(1.0) as u64 + 2;
    let sites = edge(culture.size_um[0]).saturating_mul(edge(culture.size_um[1]));
    let running = replicates.clamp(1, threads.max(1));
    let somata = culture.somata.len() as u64;
    let walkers_per_replicate = somata.saturating_mul(p.max_neurites as u64);
    let path_points = (4.0 * p.lc_um / p.step_um).ceil().clamp(2.0, 1.0e9) as u64;
    let per_walker = BYTES_PER_WALKER + path_points * BYTES_PER_PATH_POINT;
    let bytes = BASE_BYTES
        .saturating_add(sites.saturating_mul(REPLICATE_BYTES_PER_SITE.saturating_mul(running).saturating_add(SHARED_BYTES_PER_SITE)))
        .saturating_add(somata.saturating_mul(BYTES_PER_SOMA))
        .saturating_add(replicates.saturating_mul(walkers_per_replicate).saturating_mul(per_walker));
    Estimate { sites, bytes }
}

/// Refuse a lattice over the documented site cap (`lattice.max_sites`),
/// whatever the machine; otherwise return the one-replicate estimate.
pub fn check_sites(culture: &Culture, p: &Params) -> Result<Estimate> {
    let e = estimate(culture, p, 1, 1);
    if e.sites as f64 > p.max_sites {
        let edge = |um: f64| (um / p.a0_um).ceil().max(1.0) as u64;
        return Err(Error::Resource {
            what: format!(
                "lattice of {} x {} sites for a {} x {} um field",
                edge(culture.size_um[0]),
                edge(culture.size_um[1]),
                culture.size_um[0],
                culture.size_um[1]
            ),
            needed: format!("{} sites", e.sites),
            limit: format!("{} sites", p.max_sites),
            hint: "raise lattice.max_sites in a --params file or simulate a smaller field".into(),
        });
    }
    Ok(e)
}

/// Refuse a simulation whose estimate exceeds `max_bytes`; otherwise return
/// the estimate.
pub fn check(culture: &Culture, p: &Params, replicates: u64, threads: u64, max_bytes: u64) -> Result<Estimate> {
    // The documented site cap first (the same check `Prepared::new` makes
    // for every caller), so its message does not depend on the machine.
    check_sites(culture, p)?;
    let e = estimate(culture, p, replicates, threads);
    if e.bytes > max_bytes {
        return Err(Error::Resource {
            what: format!(
                "simulating {replicates} replicate(s) of {} somata on a {} x {} um field ({} lattice sites)",
                culture.somata.len(),
                culture.size_um[0],
                culture.size_um[1],
                e.sites
            ),
            needed: format!("~{:.2} GB of memory", e.bytes as f64 / 1e9),
            limit: format!("{:.2} GB", max_bytes as f64 / 1e9),
            hint: "raise it with --max-memory-gb, or run fewer replicates or a smaller field".into(),
        });
    }
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::culture::{Soma, SomaKind};

    fn culture(w: f64, n: u32) -> Culture {
        let mut c = Culture::new(w, w);
        for id in 0..n {
            c.somata.push(Soma { id, x_um: w / 2.0, y_um: w / 2.0, radius_um: 6.0, kind: SomaKind::Normal });
        }
        c
    }

    #[test]
    fn estimate_grows_with_area_replicates_and_threads() {
        let p = Params::default();
        let small = estimate(&culture(1000.0, 10), &p, 1, 1);
        // 100 x 100 sites plus the ghost frame.
        assert_eq!(small.sites, 102 * 102);
        let big = estimate(&culture(10_000.0, 10), &p, 1, 1);
        // Same somata and walkers: the difference is the lattice alone.
        assert_eq!(big.bytes - small.bytes, (big.sites - small.sites) * (SHARED_BYTES_PER_SITE + REPLICATE_BYTES_PER_SITE));
        let two = estimate(&culture(10_000.0, 10), &p, 2, 2);
        assert_eq!(two.bytes - big.bytes, big.sites * REPLICATE_BYTES_PER_SITE + 10 * 4 * (BYTES_PER_WALKER + 96 * BYTES_PER_PATH_POINT));
        // More threads than replicates do not add field copies.
        assert_eq!(estimate(&culture(10_000.0, 10), &p, 2, 8), two);
    }

    #[test]
    fn check_reports_estimate_and_limit() {
        let p = Params::default();
        let c = culture(100_000.0, 3);
        let e = check(&c, &p, 4, 2, u64::MAX).unwrap_err().to_string();
        assert!(e.contains("lattice of 10000 x 10000 sites") && e.contains("limit is 50000000 sites"), "{e}");
        let c = culture(60_000.0, 3);
        let e = check(&c, &p, 4, 2, 1_000_000_000).unwrap_err().to_string();
        assert!(e.contains("GB of memory") && e.contains("limit is 1.00 GB") && e.contains("--max-memory-gb"), "{e}");
        assert!(!e.contains('\n'));
        assert!(check(&culture(1000.0, 3), &p, 4, 2, 1_000_000_000).is_ok());
    }

    #[test]
    fn extreme_inputs_saturate() {
        let mut p = Params::default();
        p.a0_um = 1.0;
        let e = estimate(&culture(100_000.0, 200_000), &p, u64::MAX, u64::MAX);
        assert_eq!(e.bytes, u64::MAX);
    }
}
