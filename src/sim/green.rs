//! A transient field read at a few points, evaluated as the sum of its
//! quanta's Green's functions instead of on the lattice.
//!
//! The triggering agent T is emitted in quanta by walkers and read only at
//! the somata, only against a threshold. On a lattice without barriers its
//! solution is known in closed form: a quantum `q` released at `x_q` is,
//! `tau` later, `q / (4 pi D tau) exp(-|x - x_q|^2 / (4 D tau) - lambda tau)`,
//! and the no-flux edges of the box `[0, W] x [0, H]` are its mirror images
//! (`2 k W +- x_q` along x, likewise along y). Summing the live quanta at the
//! somata costs a few thousand terms a tick where stepping the plane cost
//! two passes over every active site (half the propagation time of a run,
//! with its deposits and windowed reads): the plane is never built.
//!
//! This is the continuum solution the lattice field discretises; the test
//! against the lattice propagator bounds the difference. Quanta are emitted at walker ticks and read at later ticks,
//! so every term's age is a whole number of ticks and its prefactor,
//! `1 / (4 D tau)` and reach come from tables. A term is dropped where it is
//! below `eps` (the lattice's `fields.cutoff` over 10: ten dropped terms
//! stay below what the lattice drops per tile), which bounds
//! how far a quantum reaches at each age. The reading points sit in square
//! buckets of an eighth of the largest reach, so emitting a quantum visits
//! only the points near it. Somata and quanta do not move, so each quantum
//! keeps its distances to the points it can reach, nearest first, and a
//! read at an age takes those within that age's reach.

use super::expo;
use rayon::prelude::*;
use std::f64::consts::PI;

/// Longest a quantum is kept, in ticks (the tables' length).
const MAX_LIFE_TICKS: usize = 1 << 20;

/// One quantum, emitted at walker tick `tick`: its pairs are `len` entries
/// from `start` of the arena ([`Quanta::r2`], [`Quanta::who`]). Its pairs do
/// not change while it lives, so a read at age `a` takes the prefix of them
/// within that age's reach, `within` long at the last read (the reach
/// rises and falls with age, a few pairs a tick).
#[derive(Debug, Clone, Copy)]
struct Quantum {
    tick: u64,
    start: usize,
    len: u32,
    within: u32,
}

/// The fixed reading points, sorted into square buckets so that the points
/// of a row of buckets are contiguous.
#[derive(Debug, Clone)]
struct Readers {
    cell: f64,
    nx: usize,
    ny: usize,
    /// `start[b]..start[b + 1]`: the points of bucket `b` (row-major), in
    /// the sorted arrays below.
    start: Vec<usize>,
    x: Vec<f64>,
    y: Vec<f64>,
    /// Each sorted point's own index (its quanta are not its to read).
    id: Vec<u32>,
}

impl Readers {
    fn new(points: &[[f64; 2]], w: f64, h: f64, cell: f64) -> Self {
        let nx = ((w / cell).ceil() as usize).clamp(1, 4096);
        let ny = ((h / cell).ceil() as usize).clamp(1, 4096);
        let cell = (w / nx as f64).max(h / ny as f64);
        let bucket = |p: &[f64; 2]| {
            let i = ((p[0] / cell).max(0.0) as usize).min(nx - 1);
            let j = ((p[1] / cell).max(0.0) as usize).min(ny - 1);
            j * nx + i
        };
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        // Stable: points of one bucket keep their order.
        order.sort_by_key(|&k| bucket(&points[k as usize]));
        let mut start = vec![0usize; nx * ny + 1];
        for p in points {
            start[bucket(p) + 1] += 1;
        }
        for b in 0..nx * ny {
            start[b + 1] += start[b];
        }
        Readers {
            cell,
            nx,
            ny,
            start,
            x: order.iter().map(|&k| points[k as usize][0]).collect(),
            y: order.iter().map(|&k| points[k as usize][1]).collect(),
            id: order,
        }
    }

    /// Buckets along one axis (`n` of them) overlapping `[lo, hi]`: `[from, to)`.
    fn span(&self, lo: f64, hi: f64, n: usize) -> (usize, usize) {
        if hi < 0.0 || lo > n as f64 * self.cell {
            return (0, 0);
        }
        let at = |v: f64| ((v / self.cell).max(0.0) as usize).min(n - 1);
        (at(lo), at(hi) + 1)
    }
}

/// One agent's quanta: amount `q` (cu um^2), diffusion `d` (um^2/s),
/// decay `lambda` (1/s).
#[derive(Debug, Clone, Copy)]
pub struct Kinetics {
    pub q: f64,
    pub d: f64,
    pub lambda: f64,
}

/// Live quanta of one agent in a box with no-flux edges, read at a fixed
/// set of points, and the tables their terms come from.
#[derive(Debug, Clone)]
pub struct Quanta {
    /// Box size (um).
    w: f64,
    h: f64,
    /// In emission order (oldest first).
    live: std::collections::VecDeque<Quantum>,
    /// The pairs of the live quanta, one block per quantum in emission
    /// order: squared distances from the quantum and its mirror images to
    /// the reading points within the largest reach (ascending within a
    /// block) and those points. Contiguous, so a read streams through them.
    /// Entry `i` sits at `i - base`.
    r2: Vec<f64>,
    who: Vec<u32>,
    base: usize,
    readers: Readers,
    /// Per age in ticks (index 0 unused: a quantum adds nothing in the
    /// tick it is emitted): `q / (4 pi D tau) exp(-lambda tau)`,
    /// `1 / (4 D tau)`, and the squared reach where the term falls to
    /// `eps`.
    pref: Vec<f64>,
    inv4dt: Vec<f64>,
    reach2: Vec<f64>,
    /// The largest reach over all ages (um).
    widest: f64,
}

impl Quanta {
    /// Quanta of `kinetics` in the box `[w, h]` um, read at `points` (um)
    /// at whole ticks of `tick` s, terms below `eps` (cu) dropped. With
    /// `eps` zero, terms below 1e-15 of a quantum's peak one tick old are.
    pub fn new([w, h]: [f64; 2], Kinetics { q, d, lambda }: Kinetics, tick: f64, eps: f64, points: &[[f64; 2]]) -> Self {
        assert!(w > 0.0 && h > 0.0 && q >= 0.0 && d > 0.0 && lambda >= 0.0 && tick > 0.0 && eps >= 0.0);
        let pref_of = |age: usize| {
            let tau = age as f64 * tick;
            q / (4.0 * PI * d * tau) * (-lambda * tau).exp()
        };
        let eps = eps.max(pref_of(1) * 1e-15);
        let (mut pref, mut inv4dt, mut reach2) = (vec![0.0], vec![0.0], vec![-1.0]);
        // The prefactor falls with age: the first age below eps ends life.
        for age in 1..MAX_LIFE_TICKS {
            let c = pref_of(age);
            if c.is_nan() || c <= eps {
                break;
            }
            let tau = age as f64 * tick;
            let r2 = 4.0 * d * tau * (c / eps).ln();
            pref.push(c);
            inv4dt.push(1.0 / (4.0 * d * tau));
            reach2.push(r2);
        }
        let widest = reach2.iter().fold(0.0f64, |a, &r2| a.max(r2)).sqrt();
        let readers = Readers::new(points, w, h, (widest / 8.0).max(1e-3));
        Quanta { w, h, live: Default::default(), r2: Vec::new(), who: Vec::new(), base: 0, readers, pref, inv4dt, reach2, widest }
    }

    /// Ticks a quantum is kept (its term is below `eps` afterwards).
    pub fn life_ticks(&self) -> u64 {
        self.pref.len() as u64
    }

    /// The largest distance at which a quantum adds `eps` or more (um).
    pub fn reach_um(&self) -> f64 {
        self.widest
    }

    /// An upper estimate of the pairs the live quanta hold at once when
    /// `emitters` sources each emit at most one quantum every `every`
    /// ticks: per quantum the reading points within the largest reach (by
    /// their density, at most all of them) times the mirror images along
    /// each axis, times the quanta a life can hold.
    pub fn pairs_bound(&self, emitters: usize, every: f64) -> f64 {
        let reach = self.reach_um();
        let n = self.readers.x.len() as f64;
        let near = n * (PI * reach * reach / (self.w * self.h)).min(1.0);
        let images = (1.0 + 2.0 * reach / self.w) * (1.0 + 2.0 * reach / self.h);
        let live = emitters as f64 * (self.life_ticks() as f64 / every.max(1.0) + 1.0);
        near * images * live
    }

    /// Emit a quantum at walker tick `tick` at `pos` (um) for the reader
    /// `owner` (`u32::MAX`: for none), which does not read it. Ticks must
    /// not decrease.
    pub fn push(&mut self, tick: u64, pos: [f64; 2], owner: u32) {
        debug_assert!(self.live.back().is_none_or(|q| q.tick <= tick));
        let r = &self.readers;
        let reach = self.reach_um();
        let reach2 = reach * reach;
        let mut pairs: Vec<(f64, u32)> = Vec::new();
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        // The quantum's mirror images under the box's edges within reach of
        // the box, its own position first (|p - q'| = |p' - q|).
        images(pos[1], self.h, reach, &mut ys);
        images(pos[0], self.w, reach, &mut xs);
        for &qy in &ys {
            let (j0, j1) = r.span(qy - reach, qy + reach, r.ny);
            for &qx in &xs {
                let (i0, i1) = r.span(qx - reach, qx + reach, r.nx);
                if i0 >= i1 {
                    continue;
                }
                for j in j0..j1 {
                    for k in r.start[j * r.nx + i0]..r.start[j * r.nx + i1] {
                        let (dx, dy) = (r.x[k] - qx, r.y[k] - qy);
                        let d2 = dx * dx + dy * dy;
                        if d2 < reach2 && r.id[k] != owner {
                            pairs.push((d2, r.id[k]));
                        }
                    }
                }
            }
        }
        // Nearest first; ties keep the order found (stable).
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let start = self.base + self.r2.len();
        self.r2.extend(pairs.iter().map(|p| p.0));
        self.who.extend(pairs.iter().map(|p| p.1));
        self.live.push_back(Quantum { tick, start, len: pairs.len() as u32, within: 0 });
    }

    /// Drop the quanta too old to add anything at tick `now`.
    pub fn expire(&mut self, now: u64) {
        let life = self.life_ticks();
        while self.live.front().is_some_and(|q| now - q.tick >= life) {
            self.live.pop_front();
        }
        // Drop the expired pairs once they are half the arena.
        let first = self.live.front().map_or(self.base + self.r2.len(), |q| q.start);
        let gone = first - self.base;
        if gone > 0 && 2 * gone >= self.r2.len() {
            self.r2.drain(..gone);
            self.who.drain(..gone);
            self.base = first;
        }
    }

    /// Quanta held.
    pub fn len(&self) -> usize {
        self.live.len()
    }

    pub fn is_empty(&self) -> bool {
        self.live.is_empty()
    }

    /// The concentration at walker tick `now` at every reading point, of the
    /// quanta not its own, into `out` (one per point, in their order). Each
    /// point's terms are added quantum by quantum in emission order, nearest
    /// image first, whatever lanes compute them. With many points the live
    /// quanta are cut into `PARTS` runs of equal count, summed in parallel
    /// and added run by run in order: the cut depends on the count alone,
    /// so the sums are the same on any number of threads.
    pub fn sums(&mut self, now: u64, out: &mut Vec<f64>) {
        let n = self.readers.x.len();
        out.clear();
        out.resize(n, 0.0);
        let life = self.life_ticks();
        let (r2, who, base) = (&self.r2, &self.who, self.base);
        let (pref, inv4dt, reach2) = (&self.pref, &self.inv4dt, &self.reach2);
        let run = |quanta: &mut [Quantum], out: &mut [f64]| {
            let mut terms = Vec::new();
            for q in quanta {
                let age = now.wrapping_sub(q.tick);
                if age == 0 || age >= life {
                    continue;
                }
                let a = age as usize;
                let (r2, who) = (&r2[q.start - base..][..q.len as usize], &who[q.start - base..][..q.len as usize]);
                // The prefix within this age's reach, moved on from the last.
                let reach2 = reach2[a];
                let mut within = q.within as usize;
                while within < r2.len() && r2[within] < reach2 {
                    within += 1;
                }
                while within > 0 && r2[within - 1] >= reach2 {
                    within -= 1;
                }
                q.within = within as u32;
                terms.resize(within, 0.0);
                gaussians(pref[a], inv4dt[a], &r2[..within], &mut terms);
                for (&k, &c) in who[..within].iter().zip(&terms) {
                    out[k as usize] += c;
                }
            }
        };
        let live = self.live.make_contiguous();
        if n < PARALLEL_POINTS || live.len() < PARTS {
            run(live, out);
            return;
        }
        let per = live.len().div_ceil(PARTS);
        let parts: Vec<Vec<f64>> = live
            .par_chunks_mut(per)
            .map(|quanta| {
                let mut part = vec![0.0; n];
                run(quanta, &mut part);
                part
            })
            .collect();
        for part in &parts {
            for (o, v) in out.iter_mut().zip(part) {
                *o += v;
            }
        }
    }
}

/// Reading points from which [`Quanta::sums`] runs in parallel (a plan's 80
/// somata gain nothing from it; 10,000 somata had it a serial 11% of the
/// samples), and the runs it cuts the quanta into.
const PARALLEL_POINTS: usize = 256;
const PARTS: usize = 4;

/// `out[k] = pref exp(-r2[k] inv4dt)`.
fn gaussians(pref: f64, inv4dt: f64, r2: &[f64], out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx512f() {
        // SAFETY: the CPU has AVX-512F (checked just above).
        return unsafe { gaussians_avx512(pref, inv4dt, r2, out) };
    }
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        return unsafe { gaussians_avx2(pref, inv4dt, r2, out) };
    }
    gaussians_portable(pref, inv4dt, r2, out)
}

/// [`gaussians`] one by one.
fn gaussians_portable(pref: f64, inv4dt: f64, r2: &[f64], out: &mut [f64]) {
    for (o, &d2) in out.iter_mut().zip(r2) {
        *o = pref * expo::exp(-d2 * inv4dt);
    }
}

/// [`gaussians_portable`] eight at a time with AVX-512: the same operations
/// lane for lane ([`expo::exp8`] is [`expo::exp`] bit for bit).
///
/// # Safety
/// AVX-512F must be present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn gaussians_avx512(pref: f64, inv4dt: f64, r2: &[f64], out: &mut [f64]) {
    use std::arch::x86_64::*;
    let n = out.len().min(r2.len());
    let (pref, u, sign) = (_mm512_set1_pd(pref), _mm512_set1_pd(inv4dt), _mm512_set1_pd(-0.0));
    let mut k = 0;
    while k < n {
        let m: __mmask8 = if n - k >= 8 { 0xff } else { (1u8 << (n - k)) - 1 };
        // SAFETY: lanes k .. k + 8 masked to those below n, in both slices.
        unsafe {
            let d2 = _mm512_maskz_loadu_pd(m, r2.as_ptr().add(k));
            // -d2 by its sign bit, as the portable negation.
            let e = _mm512_mul_pd(_mm512_castsi512_pd(_mm512_xor_si512(_mm512_castpd_si512(d2), _mm512_castpd_si512(sign))), u);
            _mm512_mask_storeu_pd(out.as_mut_ptr().add(k), m, _mm512_mul_pd(pref, expo::exp8(e)));
        }
        k += 8;
    }
}

/// [`gaussians_portable`] four at a time with AVX2 and FMA, lane for lane
/// the same operations ([`expo::exp4`] is [`expo::exp`] bit for bit).
///
/// # Safety
/// AVX2 and FMA must be present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gaussians_avx2(pref: f64, inv4dt: f64, r2: &[f64], out: &mut [f64]) {
    use std::arch::x86_64::*;
    let n = out.len().min(r2.len());
    let (pref, u, sign) = (_mm256_set1_pd(pref), _mm256_set1_pd(inv4dt), _mm256_set1_pd(-0.0));
    // -d2 by its sign bit, as the portable negation.
    let term = |d2: __m256d| _mm256_mul_pd(pref, expo::exp4(_mm256_mul_pd(_mm256_xor_pd(d2, sign), u)));
    let mut k = 0;
    while k + 4 <= n {
        // SAFETY: lanes k .. k + 4 lie below n, in both slices.
        unsafe { _mm256_storeu_pd(out.as_mut_ptr().add(k), term(_mm256_loadu_pd(r2.as_ptr().add(k)))) };
        k += 4;
    }
    if k < n {
        let mut d2 = [0.0f64; 4];
        d2[..n - k].copy_from_slice(&r2[k..n]);
        let mut o = [0.0f64; 4];
        // SAFETY: both arrays hold 4 doubles.
        unsafe { _mm256_storeu_pd(o.as_mut_ptr(), term(_mm256_loadu_pd(d2.as_ptr()))) };
        out[k..n].copy_from_slice(&o[..n - k]);
    }
}

/// The images of coordinate `v` in `[0, len]` under the mirrors at 0 and
/// `len` (`2 k len + v` and `2 k len - v`) that lie within `reach` of the
/// interval, `v` first, into `out`.
fn images(v: f64, len: f64, reach: f64, out: &mut Vec<f64>) {
    out.clear();
    out.push(v);
    let k = (reach / (2.0 * len)).ceil() as i64 + 1;
    for m in -k..=k {
        let base = 2.0 * m as f64 * len;
        for (c, first) in [(base + v, m == 0), (base - v, false)] {
            if !first && c > -reach && c < len + reach {
                out.push(c);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::field::{Domain, Field};
    use crate::sim::tick::{self, TickKernel};

    const A0: f64 = 10.0;
    const D: f64 = 10.0;
    const LAMBDA: f64 = 5e-4;
    const TICK: f64 = 26.1;

    /// The lattice propagator (one exact kernel per tick) and the sum of
    /// Green's functions agree at every site where the field matters, in a
    /// box small enough for quanta to reflect from several edges: one in a
    /// corner, one on an edge, one inside, emitted at different ticks.
    #[test]
    fn agrees_with_the_lattice_propagator() {
        let n = 40;
        let dom = Domain::new(n, n, |_, _| false);
        let a2 = A0 * A0;
        let q = 5e5;
        let mut field = Field::new(&dom, (D * 2.9 / a2) as f32, (LAMBDA * 2.9) as f32, 0.0);
        let sigma2 = 2.0 * D * TICK / a2;
        assert!(sigma2 >= tick::MIN_SIGMA2);
        assert!(field.use_tick_kernel(&dom, TickKernel::new(sigma2, (-LAMBDA * TICK).exp())));
        let (w, h) = (n as f64 * A0, n as f64 * A0);
        let sites: Vec<[f64; 2]> = (0..n * n).map(|k| [((k % n) as f64 + 0.5) * A0, ((k / n) as f64 + 0.5) * A0]).collect();
        let mut quanta = Quanta::new([w, h], Kinetics { q, d: D, lambda: LAMBDA }, TICK, 1e-7, &sites);
        let mut green = Vec::new();
        let emits: [(u64, [f64; 2]); 3] = [(0, [12.0, 7.0]), (3, [200.0, 2.0]), (10, [151.0, 263.0])];
        let mut worst = 0.0f64;
        for now in 0..=120u64 {
            // Read before this tick's quanta are emitted, as somata do,
            // once the last is four ticks old.
            if now >= 14 {
                let peak = (0..n * n).map(|k| field.at(&dom, k % n, k / n) as f64).fold(0.0, f64::max);
                quanta.sums(now, &mut green);
                for (k, &g) in green.iter().enumerate() {
                    let lattice = field.at(&dom, k % n, k / n) as f64;
                    if lattice > 0.01 * peak {
                        worst = worst.max((g - lattice).abs() / lattice);
                    }
                }
            }
            for &(t, pos) in &emits {
                if t == now {
                    field.add_at(&dom, pos[0] / A0, pos[1] / A0, (q / a2) as f32);
                    quanta.push(now, pos, u32::MAX);
                }
            }
            field.advance(&dom, 9);
        }
        // The lattice's cloud-in-cell deposit spreads a quantum over a cell,
        // 1/6 a0^2 more variance per axis than the continuum's: 15% in the
        // tails at 1% of the peak one tick after emission, 3.9% here.
        assert!(worst < 0.05, "largest relative difference {worst}");
    }

    /// No-flux edges keep every quantum's mass: the field summed over the
    /// sites is q exp(-lambda tau) at every age, also once it has reflected
    /// from all four edges several times.
    #[test]
    fn mirror_images_conserve_mass() {
        let n = 30;
        let (w, h) = (n as f64 * A0, 0.5 * n as f64 * A0);
        let q = 1e5;
        let sites: Vec<[f64; 2]> = (0..n * n / 2).map(|k| [((k % n) as f64 + 0.5) * A0, ((k / n) as f64 + 0.5) * A0]).collect();
        let mut quanta = Quanta::new([w, h], Kinetics { q, d: D, lambda: LAMBDA }, TICK, 0.0, &sites);
        quanta.push(0, [3.0, 140.0], u32::MAX);
        let mut field = Vec::new();
        for now in [1u64, 5, 40, 300] {
            quanta.sums(now, &mut field);
            let mass: f64 = field.iter().sum::<f64>() * A0 * A0;
            let want = q * (-LAMBDA * now as f64 * TICK).exp();
            // The midpoint rule over a field whose width is at least 2.3 a0.
            assert!((mass / want - 1.0).abs() < 2e-3, "age {now}: {mass} vs {want}");
        }
    }

    /// Each term is the free-space Green's function away from the edges;
    /// a point does not read its own quanta; the tick of emission adds
    /// nothing; expired quanta are gone; the lanes agree with the portable
    /// sums bit for bit.
    #[test]
    fn terms_owners_and_expiry() {
        let (w, h) = (20000.0, 20000.0);
        let q = 5e5;
        let at = [10050.0, 10020.0];
        let probe = Quanta::new([w, h], Kinetics { q, d: D, lambda: LAMBDA }, TICK, 1e-5, &[]);
        let far = [10000.0 + probe.reach_um() + 1.0, 10000.0];
        // Points 0 and 2 at the same place; point 1 beyond every reach.
        let mut quanta = Quanta::new([w, h], Kinetics { q, d: D, lambda: LAMBDA }, TICK, 1e-5, &[at, far, at]);
        quanta.push(4, [10000.0, 10000.0], 0);
        quanta.push(4, [10030.0, 9990.0], 1);
        let mut v = Vec::new();
        quanta.sums(4, &mut v);
        assert_eq!(v, vec![0.0; 3]);
        let tau = 6.0 * TICK;
        let g = |x: f64, y: f64| {
            let r2 = (at[0] - x).powi(2) + (at[1] - y).powi(2);
            q / (4.0 * PI * D * tau) * (-r2 / (4.0 * D * tau) - LAMBDA * tau).exp()
        };
        quanta.sums(10, &mut v);
        assert!((v[0] / g(10030.0, 9990.0) - 1.0).abs() < 1e-13, "{v:?}");
        assert_eq!(v[1], 0.0);
        assert!((v[2] / (g(10000.0, 10000.0) + g(10030.0, 9990.0)) - 1.0).abs() < 1e-13);
        let life = quanta.life_ticks();
        assert!(life > 10);
        quanta.expire(4 + life - 1);
        assert_eq!(quanta.len(), 2);
        quanta.expire(4 + life);
        assert!(quanta.is_empty());
        quanta.sums(4 + life, &mut v);
        assert_eq!(v, vec![0.0; 3]);
    }

    /// With many points the quanta are summed in parallel runs: the same
    /// bits on one thread and on four, and the free-space sums (no edge
    /// within reach) to rounding.
    #[test]
    fn parallel_runs_are_thread_independent() {
        let (w, h) = (40000.0, 40000.0);
        let q = 5e5;
        let points: Vec<[f64; 2]> = (0..400).map(|k| [19000.0 + 97.0 * (k % 20) as f64, 19000.0 + 89.0 * (k / 20) as f64]).collect();
        let mut quanta = Quanta::new([w, h], Kinetics { q, d: D, lambda: LAMBDA }, TICK, 1e-5, &points);
        assert!(points.len() >= PARALLEL_POINTS);
        let emitted: Vec<(u64, [f64; 2], u32)> = (0..37u64).map(|k| (k / 3, [19500.0 + 41.0 * (k % 7) as f64, 19400.0 + 53.0 * (k % 11) as f64], (k * 13 % 400) as u32)).collect();
        for &(t, pos, owner) in &emitted {
            quanta.push(t, pos, owner);
        }
        let now = 40;
        let on = |threads: usize, quanta: &mut Quanta| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let mut v = Vec::new();
            pool.install(|| quanta.sums(now, &mut v));
            v
        };
        let (one, four) = (on(1, &mut quanta), on(4, &mut quanta));
        assert_eq!(one.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), four.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
        for (k, p) in points.iter().enumerate() {
            let want: f64 = emitted
                .iter()
                .filter(|e| e.2 != k as u32)
                .map(|&(t, x, _)| {
                    let tau = (now - t) as f64 * TICK;
                    let r2 = (p[0] - x[0]).powi(2) + (p[1] - x[1]).powi(2);
                    q / (4.0 * PI * D * tau) * (-r2 / (4.0 * D * tau) - LAMBDA * tau).exp()
                })
                .sum();
            assert!((one[k] - want).abs() <= 1e-12 * want + 1e-5 * 37.0, "point {k}: {} vs {want}", one[k]);
        }
    }

    /// The estimate of pairs held bounds what emitters at the assumed rate
    /// make the quanta hold, edges and images included.
    #[test]
    fn pairs_bound_holds() {
        let (w, h) = (2000.0, 1500.0);
        let points: Vec<[f64; 2]> = (0..60).map(|k| [(37.0 * k as f64) % w, (53.0 * k as f64) % h]).collect();
        let mut quanta = Quanta::new([w, h], Kinetics { q: 5e5, d: D, lambda: LAMBDA }, TICK, 1e-4, &points);
        let (emitters, every) = (5usize, 23u64);
        let bound = quanta.pairs_bound(emitters, every as f64);
        let mut most = 0usize;
        for now in 0..3 * quanta.life_ticks() {
            quanta.expire(now);
            if now % every == 0 {
                for e in 0..emitters {
                    quanta.push(now, [(10.0 + 397.0 * e as f64) % w, (5.0 + 311.0 * e as f64) % h], e as u32);
                }
            }
            most = most.max(quanta.live.iter().map(|q| q.len as usize).sum());
        }
        assert!(most > 0 && most as f64 <= bound, "{most} pairs held, bound {bound}");
    }

    /// The vector lanes give the portable terms' bits, tails included.
    #[test]
    fn lanes_match_the_portable_terms() {
        let r2: Vec<f64> = (0..27).map(|k| (13.7 * k as f64).powi(2)).collect();
        for len in [0, 1, 7, 8, 9, 27] {
            let (mut a, mut b) = (vec![0.5; len], vec![0.5; len]);
            gaussians_portable(3.7, 1.0 / 2088.0, &r2[..len], &mut a);
            gaussians(3.7, 1.0 / 2088.0, &r2[..len], &mut b);
            let bits = |v: &[f64]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b));
            #[cfg(target_arch = "x86_64")]
            if crate::simd::avx2_fma() {
                let mut c = vec![0.5; len];
                // SAFETY: AVX2 and FMA are present (checked).
                unsafe { gaussians_avx2(3.7, 1.0 / 2088.0, &r2[..len], &mut c) };
                assert_eq!(bits(&a), bits(&c), "AVX2 lanes, {len} terms");
            }
            assert!(a.iter().all(|&v| v > 0.0 && v <= 3.7));
        }
    }

    #[test]
    fn images_cover_the_reach() {
        let mut v = Vec::new();
        // Far from the edges: the point alone.
        images(500.0, 1000.0, 100.0, &mut v);
        assert_eq!(v, vec![500.0]);
        // Near 0: its mirror at -v.
        images(30.0, 1000.0, 100.0, &mut v);
        assert_eq!(v, vec![30.0, -30.0]);
        // A reach beyond the box: every image within it, each once.
        images(30.0, 100.0, 250.0, &mut v);
        let mut want: Vec<f64> = vec![30.0, -30.0, 170.0, -170.0, 230.0, -230.0];
        want.sort_by(f64::total_cmp);
        let mut got = v.clone();
        got.sort_by(f64::total_cmp);
        assert_eq!(got, want);
    }
}
