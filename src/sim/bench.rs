//! Benchmarks of the simulator, measured side by side in one run: the field
//! solver against a plain five-point stencil on the same grid (the roofline
//! a stencil can reach here), and whole scenarios. `selfwire bench sim`
//! prints them; nothing here asserts a time.

use super::field::{Domain, Field};
use super::tick::TickKernel;
use std::time::Instant;

/// The field solver against a plain five-point stencil on an `n` x `n`
/// lattice, `steps` steps each, measured alternately `rounds` times so both
/// see the same machine load.
#[derive(Debug, Clone, Copy)]
pub struct StencilRace {
    /// Best site updates per second of [`Field::step`], every tile active.
    pub ours: f64,
    /// Best site updates per second of the plain stencil.
    pub plain: f64,
    /// Median over rounds of the per-round ratio ours / plain.
    pub ratio: f64,
}

pub fn stencil_race(n: usize, steps: usize, rounds: usize) -> StencilRace {
    let mut ratios = Vec::with_capacity(rounds);
    let (mut ours, mut plain) = (0.0f64, 0.0f64);
    for _ in 0..rounds.max(1) {
        let a = field_round(n, steps);
        let b = plain_round(n, steps);
        ours = ours.max(a);
        plain = plain.max(b);
        ratios.push(a / b);
    }
    ratios.sort_by(f64::total_cmp);
    StencilRace { ours, plain, ratio: ratios[ratios.len() / 2] }
}

/// Site updates per second of one round of [`Field::step`] with every tile
/// active (a uniform start, as in a dense culture).
fn field_round(n: usize, steps: usize) -> f64 {
    let dom = Domain::new(n, n, |_, _| false);
    let mut f = Field::new(&dom, 0.25, 0.0005, 0.0);
    for j in 0..n {
        for i in 0..n {
            f.add(&dom, i, j, 1.0);
        }
    }
    let t0 = Instant::now();
    // Activity recounted every ninth step, as in a run (nine steps a tick).
    for k in 0..steps {
        f.step(&dom, k % 9 == 8);
    }
    f.updates as f64 / t0.elapsed().as_secs_f64()
}

/// Site updates per second of one round of a plain five-point explicit
/// stencil (no masks, no decay, fixed edges) on an `n` x `n` grid: the peer
/// roofline.
fn plain_round(n: usize, steps: usize) -> f64 {
    let s = n + 2;
    let mut a = vec![1.0f32; s * s];
    let mut b = vec![0.0f32; s * s];
    let r = 0.2f32;
    let t0 = Instant::now();
    for _ in 0..steps {
        for j in 1..=n {
            let row = j * s;
            // Exact-length slices, so the compiler drops the bounds checks
            // and vectorises (for the crate's target, as any user's loop).
            let (up, mid, dn) = (&a[row - s + 1..row - s + 1 + n], &a[row..row + n + 2], &a[row + s + 1..row + s + 1 + n]);
            let out = &mut b[row + 1..row + 1 + n];
            for (i, o) in out.iter_mut().enumerate() {
                *o = mid[i + 1] + r * (mid[i] + mid[i + 2] + up[i] + dn[i] - 4.0 * mid[i + 1]);
            }
        }
        std::mem::swap(&mut a, &mut b);
    }
    let dt = t0.elapsed().as_secs_f64();
    std::hint::black_box(&a);
    (n * n * steps) as f64 / dt
}

/// The same field problem advanced over the same horizon by the explicit
/// steps and by the exact per-tick propagator (`ticks` ticks of
/// `steps_per_tick` steps, diffusion number `r`, every tile active).
#[derive(Debug, Clone, Copy)]
pub struct TickRace {
    /// Best equivalent site updates per second (sites x explicit steps
    /// covered, per second) of the stencil path.
    pub stencil: f64,
    /// The same for the propagator.
    pub propagator: f64,
    /// Median over rounds of the per-round ratio propagator / stencil.
    pub ratio: f64,
    /// The same for the batched propagator (one pass of the exact kernel of
    /// `every` ticks every `every` ticks, as the runs do by default with
    /// `lattice.propagate_every`), over the whole batches of the horizon.
    pub batched: f64,
    /// Median over rounds of the per-round ratio batched / stencil.
    pub batched_ratio: f64,
}

pub fn tick_race(n: usize, ticks: usize, steps_per_tick: usize, r: f64, every: usize, rounds: usize) -> TickRace {
    // mode 0: explicit steps; 1: the per-tick propagator; 2: batched.
    let run = |mode: u8| {
        let dom = Domain::new(n, n, |_, _| false);
        let decay = 0.0005;
        let mut f = Field::new(&dom, r as f32, decay as f32, 0.0);
        let tau = steps_per_tick as f64;
        let mut ticks = ticks;
        if mode > 0 {
            f.use_tick_kernel(&dom, TickKernel::new(2.0 * r * tau, (-decay * tau).exp()));
        }
        // The initial state goes straight into the plane (with batching
        // each deposit would wait and be stamped with its own kernel).
        for j in 0..n {
            for i in 0..n {
                f.add(&dom, i, j, 1.0);
            }
        }
        if mode == 2 {
            let every = every.max(1);
            f.batch_ticks(&dom, TickKernel::batch(2.0 * r * tau, decay, tau, every));
            ticks = ticks / every * every;
        }
        let t0 = Instant::now();
        for _ in 0..ticks {
            f.advance(&dom, steps_per_tick);
        }
        std::hint::black_box(&f.c);
        (n * n * ticks * steps_per_tick) as f64 / t0.elapsed().as_secs_f64()
    };
    let (mut stencil, mut propagator, mut batched) = (0.0f64, 0.0f64, 0.0f64);
    let (mut ratios, mut batched_ratios) = (Vec::with_capacity(rounds), Vec::with_capacity(rounds));
    for _ in 0..rounds.max(1) {
        let a = run(0);
        let b = run(1);
        let c = run(2);
        stencil = stencil.max(a);
        propagator = propagator.max(b);
        batched = batched.max(c);
        ratios.push(b / a);
        batched_ratios.push(c / a);
    }
    ratios.sort_by(f64::total_cmp);
    batched_ratios.sort_by(f64::total_cmp);
    TickRace { stencil, propagator, ratio: ratios[ratios.len() / 2], batched, batched_ratio: batched_ratios[batched_ratios.len() / 2] }
}
