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
//! against the lattice propagator bounds the difference. Quanta are emitted
//! at walker ticks and read at later ticks, so every term's age is a whole
//! number of ticks and its prefactor, `1 / (4 D tau)` and reach come from
//! tables. A term is dropped where it is below `eps` (the lattice's
//! `fields.cutoff` over 10: ten dropped terms stay below what the lattice
//! drops per tile), which bounds how far a quantum reaches at each age.
//!
//! Somata and quanta do not move, so each reading point keeps, in its
//! inbox, its squared distance to every live quantum (and mirror image)
//! within the largest reach and the quantum's emission tick, in emission
//! order; the points sit in square buckets of an eighth of that reach, so
//! emitting a quantum visits only the points near it. A point is read only
//! when asked, and only against a threshold: a soma in its refractory time
//! does not ask (about half of them in a dense culture), and since every
//! term is positive the running sum can stop as soon as it passes the
//! threshold, with the answer the full sum would give.

use super::expo;
use std::f64::consts::PI;

/// Longest a quantum is kept, in ticks (the tables' length).
const MAX_LIFE_TICKS: usize = 1 << 20;

/// Terms summed per lane between two looks at the running sum.
const LOOK_EVERY: usize = 2;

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

/// One reading point's pairs with the live quanta: squared distances from
/// each quantum and its mirror images within the largest reach, and the
/// quantum's emission tick, in emission order. Entries before `head` have
/// expired (the tables no longer hold their age).
#[derive(Debug, Clone, Default)]
struct Inbox {
    r2: Vec<f64>,
    tick: Vec<u64>,
    head: usize,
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
    /// Emission ticks of the live quanta, oldest first, and the pairs each
    /// made.
    live: std::collections::VecDeque<(u64, usize)>,
    /// Per reading point, in the order given.
    inbox: Vec<Inbox>,
    /// Pairs in the inboxes, expired ones not yet swept included.
    held: usize,
    /// The next tick at which [`Quanta::expire`] sweeps the inboxes (a
    /// sweep visits every point; reads pass over expired pairs anyway).
    next_sweep: u64,
    readers: Readers,
    /// Per age in ticks (index 0 unused: a quantum adds nothing in the
    /// tick it is emitted, nor once its age is past the tables):
    /// `q / (4 pi D tau) exp(-lambda tau)`, `1 / (4 D tau)`, and the
    /// squared reach where the term falls to `eps`.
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
        Quanta {
            w,
            h,
            live: Default::default(),
            inbox: vec![Inbox::default(); points.len()],
            held: 0,
            next_sweep: 0,
            readers,
            pref,
            inv4dt,
            reach2,
            widest,
        }
    }

    /// Ticks a quantum is kept (its term is below `eps` afterwards).
    pub fn life_ticks(&self) -> u64 {
        self.pref.len() as u64
    }

    /// The largest distance at which a quantum adds `eps` or more (um).
    pub fn reach_um(&self) -> f64 {
        self.widest
    }

    /// Ticks between two sweeps of the inboxes.
    fn sweep_every(&self) -> u64 {
        (self.life_ticks() / 4).max(1)
    }

    /// An upper estimate of the pairs held at once when `emitters` sources
    /// each emit at most one quantum every `every` ticks: per quantum the
    /// reading points within the largest reach (by their density, at most
    /// all of them) times the mirror images along each axis, times the
    /// quanta a life and the time between sweeps can hold.
    pub fn pairs_bound(&self, emitters: usize, every: f64) -> f64 {
        let reach = self.reach_um();
        let n = self.readers.x.len() as f64;
        let near = n * (PI * reach * reach / (self.w * self.h)).min(1.0);
        let images = (1.0 + 2.0 * reach / self.w) * (1.0 + 2.0 * reach / self.h);
        let kept = (self.life_ticks() + self.sweep_every()) as f64;
        let live = emitters as f64 * (kept / every.max(1.0) + 1.0);
        near * images * live
    }

    /// Pairs held now (expired ones not yet swept included).
    pub fn held(&self) -> usize {
        self.held
    }

    /// Emit a quantum at walker tick `tick` at `pos` (um) for the reader
    /// `owner` (`u32::MAX`: for none), which does not read it. Ticks must
    /// not decrease.
    pub fn push(&mut self, tick: u64, pos: [f64; 2], owner: u32) {
        debug_assert!(self.live.back().is_none_or(|q| q.0 <= tick));
        let r = &self.readers;
        let reach = self.reach_um();
        let reach2 = reach * reach;
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        // The quantum's mirror images under the box's edges within reach of
        // the box, its own position first (|p - q'| = |p' - q|).
        images(pos[1], self.h, reach, &mut ys);
        images(pos[0], self.w, reach, &mut xs);
        let mut made = 0;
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
                            let b = &mut self.inbox[r.id[k] as usize];
                            b.r2.push(d2);
                            b.tick.push(tick);
                            made += 1;
                        }
                    }
                }
            }
        }
        self.held += made;
        self.live.push_back((tick, made));
    }

    /// Drop the quanta too old to add anything at tick `now`; every
    /// quarter of a life, their pairs too.
    pub fn expire(&mut self, now: u64) {
        let life = self.life_ticks();
        while self.live.front().is_some_and(|q| now - q.0 >= life) {
            self.live.pop_front();
        }
        if now < self.next_sweep {
            return;
        }
        self.next_sweep = now + self.sweep_every();
        let mut held = 0;
        for b in &mut self.inbox {
            while b.head < b.tick.len() && now - b.tick[b.head] >= life {
                b.head += 1;
            }
            // Drop the expired pairs once they are half the inbox.
            if b.head > 0 && 2 * b.head >= b.tick.len() {
                b.r2.drain(..b.head);
                b.tick.drain(..b.head);
                b.head = 0;
            }
            held += b.tick.len();
        }
        self.held = held;
    }

    /// Quanta held.
    pub fn len(&self) -> usize {
        self.live.len()
    }

    pub fn is_empty(&self) -> bool {
        self.live.is_empty()
    }

    /// The concentration at walker tick `now` at reading point `k`, of the
    /// quanta not its own: its terms added in emission order (the quantum
    /// before its images), the `i`-th pair the inbox holds into running sum
    /// `i mod 8`, the eight sums added in a fixed tree, whatever lanes
    /// compute them.
    pub fn value(&self, k: usize, now: u64) -> f64 {
        self.sum_until(k, now, f64::INFINITY)
    }

    /// Whether [`Quanta::value`] at point `k` and tick `now` exceeds
    /// `threshold`, with the same answer. The terms are positive, so the
    /// running sums only grow and the tree of them too (rounding is
    /// monotone): the sum can stop once the tree passes the threshold.
    pub fn exceeds(&self, k: usize, now: u64, threshold: f64) -> bool {
        self.sum_until(k, now, threshold) > threshold
    }

    /// The sum of [`Quanta::value`], or an earlier tree of its running sums
    /// once that exceeds `stop`.
    fn sum_until(&self, k: usize, now: u64, stop: f64) -> f64 {
        let b = &self.inbox[k];
        let (r2, tick) = (&b.r2[b.head..], &b.tick[b.head..]);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked just above).
            return unsafe { sum_until_avx512(self.tables(), r2, tick, now, stop) };
        }
        sum_until_portable(self.tables(), r2, tick, now, stop)
    }

    fn tables(&self) -> Tables<'_> {
        Tables { pref: &self.pref, inv4dt: &self.inv4dt, reach2: &self.reach2 }
    }
}

/// The per-age tables of [`Quanta`], all of one length.
#[derive(Clone, Copy)]
struct Tables<'a> {
    pref: &'a [f64],
    inv4dt: &'a [f64],
    reach2: &'a [f64],
}

/// The running sums' fixed tree.
#[inline(always)]
fn tree8(v: [f64; 8]) -> f64 {
    ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7]))
}

/// [`Quanta::sum_until`] lane by lane: pair `i` at age `now - tick[i]`
/// (age 0, or one past the tables, adds nothing) adds
/// `pref * exp(-r2 inv4dt)` within its age's reach.
fn sum_until_portable(t: Tables, r2: &[f64], tick: &[u64], now: u64, stop: f64) -> f64 {
    let life = t.pref.len() as u64;
    let mut s = [0.0f64; 8];
    for (c, (r2, tick)) in r2.chunks(8).zip(tick.chunks(8)).enumerate() {
        for (l, (&d2, &tq)) in r2.iter().zip(tick).enumerate() {
            let age = now.wrapping_sub(tq);
            let a = if age < life { age as usize } else { 0 };
            if d2 < t.reach2[a] {
                s[l] += t.pref[a] * expo::exp(-d2 * t.inv4dt[a]);
            }
        }
        if c % LOOK_EVERY == LOOK_EVERY - 1 {
            let v = tree8(s);
            if v > stop {
                return v;
            }
        }
    }
    tree8(s)
}

/// [`sum_until_portable`] eight pairs at a time with AVX-512 (the tables
/// gathered by age): the same operations lane for lane ([`expo::exp8`] is
/// [`expo::exp`] bit for bit).
///
/// # Safety
/// AVX-512F must be present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn sum_until_avx512(t: Tables, r2: &[f64], tick: &[u64], now: u64, stop: f64) -> f64 {
    use std::arch::x86_64::*;
    let n = r2.len().min(tick.len());
    let (vnow, life, sign) = (_mm512_set1_epi64(now as i64), _mm512_set1_epi64(t.pref.len() as i64), _mm512_set1_pd(-0.0));
    let lanes = |v: __m512d| {
        let mut o = [0.0f64; 8];
        // SAFETY: o holds 8 doubles.
        unsafe { _mm512_storeu_pd(o.as_mut_ptr(), v) };
        o
    };
    let mut s = _mm512_setzero_pd();
    let (mut k, mut c) = (0, 0);
    while k < n {
        let m: __mmask8 = if n - k >= 8 { 0xff } else { (1u8 << (n - k)) - 1 };
        // SAFETY: lanes k .. k + 8 masked to those below n, in both slices;
        // the gathered indices are ages below the tables' length, or 0.
        unsafe {
            let d2 = _mm512_maskz_loadu_pd(m, r2.as_ptr().add(k));
            let age = _mm512_sub_epi64(vnow, _mm512_maskz_loadu_epi64(m, tick.as_ptr().add(k).cast::<i64>()));
            let valid = _mm512_mask_cmplt_epu64_mask(m, age, life);
            let a = _mm512_maskz_mov_epi64(valid, age);
            let within = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(valid, d2, _mm512_i64gather_pd::<8>(a, t.reach2.as_ptr()));
            // -d2 by its sign bit, as the portable negation.
            let neg = _mm512_castsi512_pd(_mm512_xor_si512(_mm512_castpd_si512(d2), _mm512_castpd_si512(sign)));
            let e = _mm512_mul_pd(neg, _mm512_i64gather_pd::<8>(a, t.inv4dt.as_ptr()));
            let term = _mm512_mul_pd(_mm512_i64gather_pd::<8>(a, t.pref.as_ptr()), expo::exp8(e));
            s = _mm512_mask_add_pd(s, within, s, term);
        }
        if c % LOOK_EVERY == LOOK_EVERY - 1 {
            let v = tree8(lanes(s));
            if v > stop {
                return v;
            }
        }
        k += 8;
        c += 1;
    }
    tree8(lanes(s))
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

    /// The value at every reading point.
    fn sums(quanta: &Quanta, now: u64, out: &mut Vec<f64>) {
        out.clear();
        out.extend((0..quanta.inbox.len()).map(|k| quanta.value(k, now)));
    }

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
                sums(&quanta, now, &mut green);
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
            sums(&quanta, now, &mut field);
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
        sums(&quanta, 4, &mut v);
        assert_eq!(v, vec![0.0; 3]);
        let tau = 6.0 * TICK;
        let g = |x: f64, y: f64| {
            let r2 = (at[0] - x).powi(2) + (at[1] - y).powi(2);
            q / (4.0 * PI * D * tau) * (-r2 / (4.0 * D * tau) - LAMBDA * tau).exp()
        };
        sums(&quanta, 10, &mut v);
        assert!((v[0] / g(10030.0, 9990.0) - 1.0).abs() < 1e-13, "{v:?}");
        assert_eq!(v[1], 0.0);
        assert!((v[2] / (g(10000.0, 10000.0) + g(10030.0, 9990.0)) - 1.0).abs() < 1e-13);
        let life = quanta.life_ticks();
        assert!(life > 10);
        quanta.expire(4 + life - 1);
        assert_eq!(quanta.len(), 2);
        quanta.expire(4 + life);
        assert!(quanta.is_empty());
        sums(&quanta, 4 + life, &mut v);
        assert_eq!(v, vec![0.0; 3]);
    }

    /// Against the threshold, the early stop gives the full sum's answer:
    /// at thresholds just below, at and just above each point's value and
    /// each of its partial trees; and the sums are the free-space sums (no
    /// edge within reach) to rounding.
    #[test]
    fn exceeds_answers_as_the_full_sum() {
        let (w, h) = (40000.0, 40000.0);
        let q = 5e5;
        let points: Vec<[f64; 2]> = (0..100).map(|k| [19000.0 + 97.0 * (k % 10) as f64, 19000.0 + 89.0 * (k / 10) as f64]).collect();
        let mut quanta = Quanta::new([w, h], Kinetics { q, d: D, lambda: LAMBDA }, TICK, 1e-5, &points);
        let emitted: Vec<(u64, [f64; 2], u32)> = (0..57u64).map(|k| (k / 3, [19500.0 + 41.0 * (k % 7) as f64, 19400.0 + 53.0 * (k % 11) as f64], (k * 13 % 100) as u32)).collect();
        for &(t, pos, owner) in &emitted {
            quanta.push(t, pos, owner);
        }
        let now = 40;
        let mut checked = 0;
        for (k, p) in points.iter().enumerate() {
            let v = quanta.value(k, now);
            let want: f64 = emitted
                .iter()
                .filter(|e| e.2 != k as u32)
                .map(|&(t, x, _)| {
                    let tau = (now - t) as f64 * TICK;
                    let r2 = (p[0] - x[0]).powi(2) + (p[1] - x[1]).powi(2);
                    q / (4.0 * PI * D * tau) * (-r2 / (4.0 * D * tau) - LAMBDA * tau).exp()
                })
                .sum();
            assert!((v - want).abs() <= 1e-12 * want + 1e-5 * 57.0, "point {k}: {v} vs {want}");
            // Every partial tree the sum can stop at, and the value itself.
            let b = &quanta.inbox[k];
            let mut stops: Vec<f64> = (1..=b.r2.len().div_ceil(8)).map(|c| sum_until_portable(quanta.tables(), &b.r2[..(8 * c).min(b.r2.len())], &b.tick, now, f64::INFINITY)).collect();
            stops.push(v);
            for s in stops {
                for thr in [s.next_down(), s, s.next_up(), 0.5 * s] {
                    assert_eq!(quanta.exceeds(k, now, thr), v > thr, "point {k}, threshold {thr}, value {v}");
                    checked += 1;
                }
            }
        }
        assert!(checked > 1000);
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
            most = most.max(quanta.held());
        }
        assert!(most > 0 && most as f64 <= bound, "{most} pairs held, bound {bound}");
    }

    /// The vector lanes give the portable sums' bits, tails included, with
    /// pairs of every kind: within and beyond their age's reach, emitted
    /// this tick, expired; and stop where the portable sums stop.
    #[test]
    fn lanes_match_the_portable_sums() {
        let quanta = Quanta::new([20000.0, 20000.0], Kinetics { q: 5e5, d: D, lambda: LAMBDA }, TICK, 1e-5, &[]);
        let life = quanta.life_ticks();
        let now = life + 3;
        let r2: Vec<f64> = (0..43).map(|k| (23.7 * k as f64).powi(2)).collect();
        // Ages 0 (this tick), 1 .. life - 1, life (expired) and beyond.
        let tick: Vec<u64> = (0..43u64).map(|k| now - (k * 29 % 43) * (life + 2) / 42).collect();
        assert!(tick.contains(&now) && tick.iter().any(|&t| now - t >= life));
        for len in [0, 1, 7, 8, 9, 16, 17, 43] {
            for stop in [f64::INFINITY, 0.0, 1e-3, 0.05] {
                let a = sum_until_portable(quanta.tables(), &r2[..len], &tick[..len], now, stop);
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512F (checked just above).
                    let b = unsafe { sum_until_avx512(quanta.tables(), &r2[..len], &tick[..len], now, stop) };
                    assert_eq!(a.to_bits(), b.to_bits(), "{len} pairs, stop {stop}");
                }
                assert!(a >= 0.0 && a.is_finite());
                if len == 43 && stop == f64::INFINITY {
                    assert!(a > 0.0);
                }
            }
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
