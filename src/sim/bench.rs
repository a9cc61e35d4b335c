//! Benchmarks of the simulator, measured side by side in one run: the field
//! solver against a plain five-point stencil on the same grid (the roofline
//! a stencil can reach here), and whole scenarios. `selfwire bench sim`
//! prints them; nothing here asserts a time.

use super::field::{Domain, Field};
use std::time::Instant;

/// Site updates per second of [`Field::step`] on an `n` x `n` lattice with every
/// tile active, over `steps` steps (best of three).
pub fn field_updates_per_s(n: usize, steps: usize) -> f64 {
    let dom = Domain::new(n, n, |_, _| false);
    let mut best: f64 = 0.0;
    for _ in 0..3 {
        let mut f = Field::new(&dom, 0.25, 0.0005, 0.0);
        // A uniform start keeps every tile active, as in a dense culture.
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
        let dt = t0.elapsed().as_secs_f64();
        best = best.max(f.updates as f64 / dt);
    }
    best
}

/// Site updates per second of a plain five-point explicit stencil (no masks,
/// no decay, fixed edges) on an `n` x `n` grid: the peer roofline.
pub fn plain_stencil_updates_per_s(n: usize, steps: usize) -> f64 {
    let s = n + 2;
    let mut a = vec![1.0f32; s * s];
    let mut b = vec![0.0f32; s * s];
    let r = 0.2f32;
    let mut best: f64 = 0.0;
    for _ in 0..3 {
        let t0 = Instant::now();
        for _ in 0..steps {
            for j in 1..=n {
                let row = j * s;
                let (up, mid, dn) = (&a[row - s..row - s + s], &a[row..row + s], &a[row + s..row + 2 * s]);
                let out = &mut b[row..row + s];
                for i in 1..=n {
                    out[i] = mid[i] + r * (mid[i - 1] + mid[i + 1] + up[i] + dn[i] - 4.0 * mid[i]);
                }
            }
            std::mem::swap(&mut a, &mut b);
        }
        let dt = t0.elapsed().as_secs_f64();
        best = best.max((n * n * steps) as f64 / dt);
    }
    std::hint::black_box(&a);
    best
}
