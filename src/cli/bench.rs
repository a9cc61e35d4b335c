//! `selfwire bench sim`: benchmarks that print ratios against a peer measured
//! in the same run. Figures are recorded in README.md.

use selfwire::sim::{self, bench, scenario, Params};
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// The simulator: field solver vs a plain stencil, stripes-80, scaling.
    Sim {
        /// Also run the 10,000-soma, 2000 x 2000 a0 culture (about a minute).
        #[arg(long)]
        large: bool,
    },
}

pub fn run(a: Args) -> anyhow::Result<i32> {
    match a.what {
        What::Sim { large } => sim_bench(large),
    }
}

fn sim_bench(large: bool) -> anyhow::Result<i32> {
    let n = 200;
    let ours = bench::field_updates_per_s(n, 400);
    let plain = bench::plain_stencil_updates_per_s(n, 400);
    println!("field solver, {n} x {n} sites, all tiles active:");
    println!("  selfwire nine-point, barriers, decay: {:>8.1} M site-updates/s", ours / 1e6);
    println!("  plain five-point stencil (roofline):  {:>8.1} M site-updates/s", plain / 1e6);
    println!("  ratio: {:.2} (goal >= 0.50)", ours / plain);

    let p = Params::default();
    println!("stripes-80 (80 cells, 200 x 200 a0, default parameters), one replicate each, one thread:");
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    for v in ["none", "spacing-5", "spacing-30"] {
        let (c, pv) = scenario::setup("stripes-80", v, 1, &p)?;
        let t0 = Instant::now();
        let net = pool.install(|| sim::simulate(&c, &pv, 1, 1))?;
        let dt = t0.elapsed().as_secs_f64();
        let r = &net.replicates[0];
        println!("  {v:<11} {dt:>6.2} s  ({} connections, simulated {:.0} s, goal <= 1 s)", r.connections.len(), r.t_end_s);
    }
    if large {
        println!("scaling (random layouts, default parameters, all cores):");
        for (cells, side) in [(2500usize, 1000.0f64), (10_000, 2000.0)] {
            let mut c = selfwire::Culture::new(side * p.a0_um, side * p.a0_um);
            let layout = scenario::random_layout(cells, side, side, 4.0, 7);
            for (k, (x, y)) in layout.into_iter().enumerate() {
                c.somata.push(selfwire::culture::Soma { id: k as u32, x_um: x * p.a0_um, y_um: y * p.a0_um, radius_um: 6.0, kind: Default::default() });
            }
            let t0 = Instant::now();
            let net = sim::simulate(&c, &p, 1, 1)?;
            let dt = t0.elapsed().as_secs_f64();
            println!("  {cells:>6} somata on {side} x {side} a0: {dt:>7.1} s ({} connections)", net.replicates[0].connections.len());
        }
    }
    Ok(0)
}
