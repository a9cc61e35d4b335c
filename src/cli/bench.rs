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
        /// Also run the 2,500- and 10,000-soma cultures (minutes).
        #[arg(long)]
        large: bool,
        /// Python interpreter with py-pde installed, to time it on the same field problem
        /// (see tests/peers/README.md); skipped when absent.
        #[arg(long)]
        peer: Option<std::path::PathBuf>,
    },
    /// A 10-spacing x 10-replicate plan of the 80-cell stripes-80 culture.
    Plan {
        /// Base seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Segmentation of a synthetic 2048 x 2048 16-bit image, against a
    /// scikit-image + skan peer doing the same steps (tests/peers/segment_peer.py).
    Segment {
        /// Python interpreter with scikit-image and skan; skipped when absent.
        #[arg(long)]
        peer: Option<std::path::PathBuf>,
        /// Timed repetitions (best is reported).
        #[arg(long, default_value_t = 3)]
        repeats: usize,
    },
}

pub fn run(a: Args) -> anyhow::Result<i32> {
    match a.what {
        What::Sim { large, peer } => sim_bench(large, peer),
        What::Plan { seed } => {
            let b = selfwire::plan::bench::bench_plan(seed)?;
            println!(
                "plan: {} units on {} threads in {:.1} s ({:.2} s per unit); budget 30 s / measured = {:.2} (goal >= 1)",
                b.units, b.threads, b.seconds, b.seconds_per_unit, b.budget_ratio
            );
            Ok(0)
        }
        What::Segment { peer, repeats } => {
            if !(1..=1000).contains(&repeats) {
                return Err(selfwire::Error::invalid("", "--repeats", repeats, "must be between 1 and 1000").into());
            }
            let dir = tempfile_dir()?;
            let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/segment_peer.py");
            let cmd: Option<Vec<String>> = peer.map(|p| vec![p.display().to_string(), script.display().to_string()]);
            let report = selfwire::segment::bench::run(&dir, 2048, repeats, cmd.as_deref())?;
            let _ = std::fs::remove_dir_all(&dir);
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(0)
        }
    }
}

/// A fresh scratch directory under the system temp dir.
fn tempfile_dir() -> anyhow::Result<std::path::PathBuf> {
    let d = std::env::temp_dir().join(format!("selfwire-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

fn sim_bench(large: bool, peer: Option<std::path::PathBuf>) -> anyhow::Result<i32> {
    let n = 200;
    let steps = 900;
    let race = bench::stencil_race(n, steps, 7);
    let ours = race.ours;
    println!("field solver, {n} x {n} sites, D dt/a0^2 = 0.25, lambda dt = 5e-4, {steps} steps, all tiles active, 7 alternating rounds:");
    println!("  selfwire nine-point, barriers, decay: {:>8.1} M site-updates/s (best round)", ours / 1e6);
    println!("  plain five-point stencil (roofline):  {:>8.1} M site-updates/s (best round)", race.plain / 1e6);
    println!("  ratio: {:.2} (median of per-round ratios; goal >= 0.50)", race.ratio);
    // Runs take nine steps a tick; D dt / a0^2 = 0.25 is the py-pde problem
    // below (the runs' 0.29 gives the same number of taps).
    let every = Params::default().propagate_every as usize;
    let tr = bench::tick_race(n, steps / 9, 9, 0.25, every, 7);
    println!("the same field over the same horizon ({} ticks of 9 steps, D dt/a0^2 = 0.25), every tile active, 7 alternating rounds:", steps / 9);
    println!("  explicit nine-point steps:        {:>8.1} M site-updates/s (best round)", tr.stencil / 1e6);
    println!("  exact per-tick propagator:        {:>8.1} M site-updates/s equivalent: sites x steps covered / s (best round)", tr.propagator / 1e6);
    println!("  ratio: {:.2} (median of per-round ratios)", tr.ratio);
    println!("  batched, {every} ticks a pass (runs): {:>8.1} M site-updates/s equivalent (best round)", tr.batched / 1e6);
    println!("  ratio: {:.2} (median of per-round ratios; lattice.propagate_every = {every})", tr.batched_ratio);
    if let Some(py) = peer {
        // Same grid, D = 1 a0^2/s, dt = 0.25 s, lambda = 0.002/s, same horizon.
        let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/pypde_field.py");
        let out = std::process::Command::new(&py)
            .arg(&script)
            .args(["--n", &n.to_string(), "--d", "1.0", "--lam", "0.002", "--dt", "0.25", "--steps", &steps.to_string(), "--threads", "1", "--repeats", "3"])
            .output();
        match out {
            Ok(o) if o.status.success() => {
                let v: serde_json::Value = serde_json::from_slice(&o.stdout)?;
                let theirs = v["site_updates_per_s"].as_f64().unwrap_or(f64::NAN);
                println!(
                    "  py-pde {} explicit Euler ({}, {}): {:>8.1} M site-updates/s; over the same horizon selfwire as the runs use it ({every} ticks a pass) is {:.1}x faster (goal >= 10x; per-tick propagator {:.1}x; explicit steps alone {:.1}x)",
                    v["version"].as_str().unwrap_or("?"),
                    v["backend"].as_str().unwrap_or("?"),
                    v["dtype"].as_str().unwrap_or("?"),
                    theirs / 1e6,
                    tr.batched / theirs,
                    tr.propagator / theirs,
                    ours / theirs
                );
            }
            Ok(o) => println!("  py-pde peer failed: {}", String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or("")),
            Err(e) => println!("  py-pde peer not run ({}): {e}", py.display()),
        }
    }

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
