//! The plan benchmark: 10 spacings x 10 replicates on the 80-cell culture of
//! the paper's stripes figure (`stripes-80`), run on the global rayon pool.
//! `selfwire bench plan` prints its figure; the README records it.

use super::{plan, Objective, PlanSpec};
use crate::error::Result;
use std::time::Instant;

/// What one benchmark run measured.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanBench {
    pub units: usize,
    pub threads: usize,
    pub seconds: f64,
    /// Seconds per unit of work (one simulated replicate).
    pub seconds_per_unit: f64,
    /// The budget the issue sets (30 s on two cores) over the time taken.
    pub budget_ratio: f64,
}

/// Spacings of the benchmark, in a0: from well below to well above the
/// inter-cellular distance (~22 a0).
pub const BENCH_SPACINGS_A0: [f64; 10] = [5.0, 7.0, 10.0, 14.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0];

/// Run the 10 x 10 plan benchmark with `seed`.
pub fn bench_plan(seed: u64) -> Result<PlanBench> {
    let (culture, params) = super::knobs::scenario("stripes-80", "none", seed)?;
    let a0 = super::knobs::a0_um(&params);
    // The stripes of the stripes-80 figure variants are 2 a0 wide.
    let width = 2.0 * a0;
    let spec = PlanSpec {
        spacings_um: BENCH_SPACINGS_A0.iter().map(|s| s * a0).collect(),
        widths_um: vec![width],
        replicates: 10,
        seed,
        objective: Objective::MaxAlignment,
        params,
    };
    let t = Instant::now();
    let p = plan(&culture, "stripes-80".as_ref(), &spec, &|| {})?;
    let seconds = t.elapsed().as_secs_f64();
    Ok(PlanBench {
        units: p.units,
        threads: rayon::current_num_threads(),
        seconds,
        seconds_per_unit: seconds / p.units.max(1) as f64,
        budget_ratio: 30.0 / seconds,
    })
}
