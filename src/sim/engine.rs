//! One replicate of the model: somata, walkers and fields stepped together.
//!
//! Units: positions in um (off-lattice), fields in lattice units inside
//! [`crate::sim::field`]. Each field step lasts `dt_s`; every `tick_s` the
//! somata and walkers act in a fixed order (somata by index, then walkers by
//! emission order), so a replicate depends only on its seed and stream.

use super::contact::{NeuriteGrid, SomaIndex};
use super::expo;
use super::field::{self, Domain, Field, ReadCache};
use super::green::{Kinetics, Quanta};
use super::params::Params;
use super::tick::{self, TickKernel};
use crate::culture::{Culture, SomaKind};
use crate::error::{Error, Result};
use crate::network::{Connection, Contact, Fate, LatticeInfo, Replicate, WalkerRecord};
use rand::Rng;
use rayon::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_1_PI, PI};

/// A culture mapped onto the lattice, shared (read-only) by all replicates.
pub struct Prepared {
    pub p: Params,
    pub culture: Culture,
    pub dom: Domain,
    /// Steady chemo-repellent from all somata.
    pub r_static: Vec<f32>,
    /// Steady chemo-attractant from fixed sources, plus the uniform background.
    pub a_static: Vec<f32>,
    pub somata: Vec<SomaSite>,
    pub index: SomaIndex,
    pub lattice: LatticeInfo,
    /// Burst unit of each soma: firing groups share one unit; others have their own.
    pub burst_unit: Vec<usize>,
    pub n_burst_units: usize,
}

/// A soma with its lattice cell.
#[derive(Debug, Clone)]
pub struct SomaSite {
    pub id: u32,
    pub pos: [f64; 2],
    pub radius: f64,
    pub cell: (usize, usize),
    pub normal: bool,
}

impl Prepared {
    pub fn new(culture: &Culture, p: &Params) -> Result<Self> {
        let a0 = p.a0_um;
        let nx = (culture.size_um[0] / a0).ceil().max(1.0) as usize;
        let ny = (culture.size_um[1] / a0).ceil().max(1.0) as usize;
        // The documented site cap, for every caller (simulate also checks
        // memory before it gets here, see `limits`).
        super::limits::check_sites(culture, p)?;
        let blocked = |i: usize, j: usize| {
            let (x, y) = ((i as f64 + 0.5) * a0, (j as f64 + 0.5) * a0);
            culture.barriers.iter().any(|b| {
                // A cell is blocked if its centre or any corner is inside, so
                // thin or diagonal walls leave no gaps between cells.
                b.contains(x, y)
                    || [(-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)]
                        .iter()
                        .any(|(dx, dy)| b.contains(x + dx * a0 * 0.999, y + dy * a0 * 0.999))
            })
        };
        let dom = Domain::new(nx, ny, blocked);
        let mut somata = Vec::with_capacity(culture.somata.len());
        let mut max_shift: f64 = 0.0;
        let mut shared = Vec::new();
        let mut occupied = std::collections::BTreeMap::new();
        for s in &culture.somata {
            let i = ((s.x_um / a0).floor() as usize).min(nx - 1);
            let j = ((s.y_um / a0).floor() as usize).min(ny - 1);
            let (cx, cy) = ((i as f64 + 0.5) * a0, (j as f64 + 0.5) * a0);
            max_shift = max_shift.max((s.x_um - cx).hypot(s.y_um - cy));
            if occupied.insert((i, j), s.id).is_some() {
                // Both stay separate somata and targets; only their fields
                // are not resolved apart by the lattice.
                shared.push(s.id);
            }
            if !dom.is_open(i, j) {
                return Err(Error::invalid("", format!("somata[id={}]", s.id), format!("({}, {})", s.x_um, s.y_um), "lies inside a barrier"));
            }
            somata.push(SomaSite {
                id: s.id,
                pos: [s.x_um, s.y_um],
                radius: s.radius_um,
                cell: (i, j),
                normal: s.kind == SomaKind::Normal,
            });
        }
        let a2 = a0 * a0;
        let r_sources: Vec<(f64, f64, f64)> = somata.iter().map(|s| (s.pos[0] / a0, s.pos[1] / a0, p.gamma_r / a2)).collect();
        let r_static = field::steady_state_cached(&dom, p.d_r / a2, p.lambda_r, &r_sources);
        let a_sources: Vec<(f64, f64, f64)> = culture.sources.iter().map(|s| (s.x_um / a0, s.y_um / a0, s.rate / a2)).collect();
        let mut a_static = field::steady_state_cached(&dom, p.d_a / a2, p.lambda_a, &a_sources);
        if culture.background.a > 0.0 {
            for (v, o) in a_static.iter_mut().zip(&dom.open) {
                if *o != 0.0 {
                    *v += culture.background.a as f32;
                }
            }
        }
        let index = SomaIndex::new(somata.iter().map(|s| s.pos).collect(), somata.iter().map(|s| s.radius).collect());
        let mut burst_unit = vec![usize::MAX; somata.len()];
        let mut units = 0;
        if let Some(act) = &culture.activity {
            for g in &act.groups {
                for id in g {
                    if let Some(k) = somata.iter().position(|s| s.id == *id) {
                        burst_unit[k] = units;
                    }
                }
                units += 1;
            }
            for u in burst_unit.iter_mut() {
                if *u == usize::MAX {
                    *u = units;
                    units += 1;
                }
            }
        }
        Ok(Prepared {
            p: *p,
            culture: culture.clone(),
            lattice: LatticeInfo { a0_um: a0, sites: [nx, ny], max_soma_shift_um: max_shift, shared_cell_somata: shared },
            dom,
            r_static,
            a_static,
            somata,
            index,
            burst_unit,
            n_burst_units: units,
        })
    }
}

/// A growth cone and its neurite.
struct Walker {
    soma: usize,
    /// Neurites the soma had sent before this one (N_j for the feeding rate).
    ordinal: u32,
    pos: [f64; 2],
    heading: f64,
    /// `(cos, sin)` of the 12 directions relative to `heading` (see
    /// [`directions`]): recomputed only when the heading changes.
    dirs: [[f64; 2]; 12],
    /// What it reads and weighs that depends only on its position and
    /// heading (see [`Still`]): recomputed only when it moves.
    still: Still,
    counters: [u16; 12],
    energy: f64,
    length: f64,
    fate: Fate,
    t_start: f64,
    t_end: f64,
    triggered: bool,
    /// Start of the current interval tau_T after a trigger, and whether in
    /// it the walker has sensed A at or above the threshold or had
    /// dE/dt >= 0 (then it does not call again at the interval's end).
    last_t: f64,
    heard: bool,
    t_quanta: u32,
    /// Neurite length and the walker's L_c when it first emitted T.
    first_trigger: Option<(f64, f64)>,
    head_before: [f64; 2],
    head_after: [f64; 2],
    path: Vec<[f64; 2]>,
}

struct SomaState {
    sent: u32,
    connections: u32,
    walker: Option<usize>,
    next_start: f64,
    refractory_until: f64,
    /// Recent A quanta this soma emitted: (time, amount), all at the soma's
    /// position, so its own walkers can discount them.
    a_quanta: Vec<(f64, f64)>,
    /// Time of the oldest entry of `a_quanta` (infinite when empty), so the
    /// expiry check does not have to reach every soma's list each tick (it
    /// was a cache miss per soma per tick, 7% of a 10,000-soma run).
    a_oldest: f64,
    /// Recent T quanta of this soma's own walkers: (time, position), so the
    /// soma can discount them without scanning everyone's (with T on the
    /// lattice only: [`Trigger::Green`] leaves them out exactly).
    t_own: Vec<(f64, [f64; 2])>,
}

/// What a walker senses at its position (see `run`).
#[derive(Debug, Clone, Copy)]
struct Sensed {
    a: f64,
    ga: [f64; 2],
    r: f64,
    gr: [f64; 2],
}

/// Quanta of the own-A discount taken together (see [`own_discount`]).
const OWN_BATCH: usize = 8;

/// What walker `w` senses at time `t` where it stands: A (less its own
/// soma's share, from that soma's recent quanta `own`, all emitted at its
/// position) with its gradient, and R with its gradient, per um.
fn sense(prep: &Prepared, a_dyn: &Field, own: &[(f64, f64)], w: &Walker, t: f64, cache: &mut ReadCache) -> Sensed {
    let (p, dom) = (&prep.p, &prep.dom);
    let a0 = p.a0_um;
    let (lx, ly) = (w.pos[0] / a0, w.pos[1] / a0);
    let Still { a_stat, ga_stat, r, gr, .. } = w.still;
    let (a_dyn, ga_dyn) = a_dyn.sample_cached(dom, lx, ly, cache);
    // Growth cones ignore their own soma's attractant (self-avoidance, as for
    // the trigger): its share, estimated with the free-space Green's
    // function, is taken off the sensed value and gradient (see
    // `own_discount`).
    let x = prep.somata[w.soma].pos;
    let (dx, dy) = (w.pos[0] - x[0], w.pos[1] - x[1]);
    let (own_a, own_g) = own_discount(own, t, p.d_a, p.lambda_a, dx, dy);
    Sensed {
        a: (a_stat + a_dyn - own_a).max(0.0),
        ga: [(ga_stat[0] + ga_dyn[0]) / a0 - own_g[0], (ga_stat[1] + ga_dyn[1]) / a0 - own_g[1]],
        r,
        gr: [gr[0] / a0, gr[1] / a0],
    }
}

/// The own-A discount of [`sense`]: the free-space concentration and its
/// gradient at offset (`dx`, `dy`) um from the soma, at time `t`, of the
/// soma's recent quanta `own` (time, amount), with diffusion `d` and decay
/// `lambda`. A quantum not yet a tick old adds nothing.
///
/// Each quantum's terms are those of `green` and its gradient, with one
/// division, `u = 1 / (4 D tau)`, and [`expo::exp`] (the same to the last
/// few bits). The quanta are taken eight at a time into eight running sums
/// per term, added up in a fixed tree at the end: with AVX-512 one lane per
/// sum (with AVX2 two registers of four), the same bits as the portable
/// lanes. (A walker's soma has about 19
/// recent quanta; summed one after the other, with libm's `exp` (8%) and
/// four divisions each, they were about 12.7% of a stripes-80 run, now
/// about 5%.)
fn own_discount(own: &[(f64, f64)], t: f64, d: f64, lambda: f64, dx: f64, dy: f64) -> (f64, [f64; 2]) {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx512f() {
        // SAFETY: the CPU has AVX-512F (checked just above).
        return unsafe { own_discount_avx512(own, t, d, lambda, dx, dy) };
    }
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        return unsafe { own_discount_avx2(own, t, d, lambda, dx, dy) };
    }
    own_discount_portable(own, t, d, lambda, dx, dy)
}

/// Eight quanta of `own` from `start`: times and amounts, the missing ones
/// emitted at `t` (so not yet a tick old: they add nothing).
#[inline(always)]
fn own_batch(own: &[(f64, f64)], start: usize, t: f64) -> ([f64; OWN_BATCH], [f64; OWN_BATCH]) {
    let (mut tq, mut q) = ([t; OWN_BATCH], [0.0; OWN_BATCH]);
    for (l, &(a, b)) in own[start..].iter().take(OWN_BATCH).enumerate() {
        (tq[l], q[l]) = (a, b);
    }
    (tq, q)
}

/// The running sums' fixed tree.
#[inline(always)]
fn tree8(v: [f64; 8]) -> f64 {
    ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7]))
}

/// [`own_discount`] lane by lane.
fn own_discount_portable(own: &[(f64, f64)], t: f64, d: f64, lambda: f64, dx: f64, dy: f64) -> (f64, [f64; 2]) {
    let r2 = dx * dx + dy * dy;
    let (mut sa, mut sx, mut sy) = ([0.0f64; OWN_BATCH], [0.0f64; OWN_BATCH], [0.0f64; OWN_BATCH]);
    for start in (0..own.len()).step_by(OWN_BATCH) {
        let (tq, q) = own_batch(own, start, t);
        for l in 0..OWN_BATCH {
            let tau = t - tq[l];
            let u = 1.0 / (4.0 * d * tau);
            let e = -r2 * u - lambda * tau;
            let c = q[l] * FRAC_1_PI * u * expo::exp(e);
            if tau > 0.0 {
                sa[l] += c;
                sx[l] -= c * (2.0 * dx) * u;
                sy[l] -= c * (2.0 * dy) * u;
            }
        }
    }
    (tree8(sa), [tree8(sx), tree8(sy)])
}

/// [`own_discount_portable`] with AVX2 and FMA, the same operations lane for
/// lane: the eight sums of each term as two registers of four.
///
/// # Safety
/// AVX2 and FMA must be present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn own_discount_avx2(own: &[(f64, f64)], t: f64, d: f64, lambda: f64, dx: f64, dy: f64) -> (f64, [f64; 2]) {
    use std::arch::x86_64::*;
    let set = _mm256_set1_pd;
    let r2 = dx * dx + dy * dy;
    let zero = _mm256_setzero_pd();
    let (mut sa, mut sx, mut sy) = ([zero; 2], [zero; 2], [zero; 2]);
    for start in (0..own.len()).step_by(OWN_BATCH) {
        let (tq, q) = own_batch(own, start, t);
        for h in 0..2 {
            // SAFETY: each array holds OWN_BATCH = 8 doubles; h * 4 + 4 <= 8.
            let (tq, q) = unsafe { (_mm256_loadu_pd(tq.as_ptr().add(4 * h)), _mm256_loadu_pd(q.as_ptr().add(4 * h))) };
            let tau = _mm256_sub_pd(set(t), tq);
            let u = _mm256_div_pd(set(1.0), _mm256_mul_pd(set(4.0 * d), tau));
            let e = _mm256_sub_pd(_mm256_mul_pd(set(-r2), u), _mm256_mul_pd(set(lambda), tau));
            // SAFETY: AVX2 and FMA are present (this function's contract).
            let c = _mm256_mul_pd(_mm256_mul_pd(_mm256_mul_pd(q, set(FRAC_1_PI)), u), unsafe { expo::exp4(e) });
            // Lanes with tau <= 0 keep their sums, as the portable `if`.
            let live = _mm256_cmp_pd::<_CMP_GT_OQ>(tau, zero);
            sa[h] = _mm256_blendv_pd(sa[h], _mm256_add_pd(sa[h], c), live);
            sx[h] = _mm256_blendv_pd(sx[h], _mm256_sub_pd(sx[h], _mm256_mul_pd(_mm256_mul_pd(c, set(2.0 * dx)), u)), live);
            sy[h] = _mm256_blendv_pd(sy[h], _mm256_sub_pd(sy[h], _mm256_mul_pd(_mm256_mul_pd(c, set(2.0 * dy)), u)), live);
        }
    }
    let lanes = |v: [__m256d; 2]| {
        let mut o = [0.0f64; 8];
        // SAFETY: o holds 8 doubles.
        unsafe {
            _mm256_storeu_pd(o.as_mut_ptr(), v[0]);
            _mm256_storeu_pd(o.as_mut_ptr().add(4), v[1]);
        }
        o
    };
    (tree8(lanes(sa)), [tree8(lanes(sx)), tree8(lanes(sy))])
}

/// [`own_discount_portable`] with AVX-512, the same operations lane for lane.
///
/// # Safety
/// AVX-512F must be present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn own_discount_avx512(own: &[(f64, f64)], t: f64, d: f64, lambda: f64, dx: f64, dy: f64) -> (f64, [f64; 2]) {
    use std::arch::x86_64::*;
    let set = _mm512_set1_pd;
    let r2 = dx * dx + dy * dy;
    let (mut sa, mut sx, mut sy) = (_mm512_setzero_pd(), _mm512_setzero_pd(), _mm512_setzero_pd());
    for start in (0..own.len()).step_by(OWN_BATCH) {
        let (tq, q) = own_batch(own, start, t);
        // SAFETY: each array holds OWN_BATCH = 8 doubles.
        let (tq, q) = unsafe { (_mm512_loadu_pd(tq.as_ptr()), _mm512_loadu_pd(q.as_ptr())) };
        let tau = _mm512_sub_pd(set(t), tq);
        let u = _mm512_div_pd(set(1.0), _mm512_mul_pd(set(4.0 * d), tau));
        let e = _mm512_sub_pd(_mm512_mul_pd(set(-r2), u), _mm512_mul_pd(set(lambda), tau));
        // SAFETY: AVX-512F is present (this function's contract).
        let c = _mm512_mul_pd(_mm512_mul_pd(_mm512_mul_pd(q, set(FRAC_1_PI)), u), unsafe { expo::exp8(e) });
        let live = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(tau, _mm512_setzero_pd());
        sa = _mm512_mask_add_pd(sa, live, sa, c);
        sx = _mm512_mask_sub_pd(sx, live, sx, _mm512_mul_pd(_mm512_mul_pd(c, set(2.0 * dx)), u));
        sy = _mm512_mask_sub_pd(sy, live, sy, _mm512_mul_pd(_mm512_mul_pd(c, set(2.0 * dy)), u));
    }
    let lanes = |v: __m512d| {
        let mut o = [0.0f64; 8];
        // SAFETY: o holds 8 doubles.
        unsafe { _mm512_storeu_pd(o.as_mut_ptr(), v) };
        o
    };
    (tree8(lanes(sa)), [tree8(lanes(sx)), tree8(lanes(sy))])
}

/// `(cos, sin)` of `heading + n pi / 6` for the 12 directions n a walker
/// chooses from: the heading's own `(cos, sin)` rotated by each multiple of
/// 30 degrees (one `sin_cos` a move instead of twelve; they were 1.5% of a
/// stripes-80 run). The step moves along these very values, so the cached
/// directions and the move agree to the bit.
fn directions(heading: f64) -> [[f64; 2]; 12] {
    const H: f64 = 0.866_025_403_784_438_6; // sqrt(3) / 2, correctly rounded
    const ROT: [[f64; 2]; 12] = [
        [1.0, 0.0],
        [H, 0.5],
        [0.5, H],
        [0.0, 1.0],
        [-0.5, H],
        [-H, 0.5],
        [-1.0, 0.0],
        [-H, -0.5],
        [-0.5, -H],
        [0.0, -1.0],
        [0.5, -H],
        [H, -0.5],
    ];
    let (s, c) = heading.sin_cos();
    ROT.map(|[rc, rs]| [c * rc - s * rs, s * rc + c * rs])
}

/// The part of a walker's turn that depends only on where it stands and
/// where it heads, computed exactly as the turn did, so keeping it between
/// moves changes no bit. A walker moves once every `n_c` draws or more, and
/// these were a quarter of its turn: two bilinear samples of the static
/// fields, and per direction the bounds and barrier test of its end, the
/// stripe tests (a `sin`/`cos` and a `rem_euclid` each) and the P0 weight.
#[derive(Debug, Clone, Copy)]
struct Still {
    /// The static A sample and its gradient per site.
    a_stat: f64,
    ga_stat: [f64; 2],
    /// The static R sample and its gradient per site.
    r: f64,
    gr: [f64; 2],
    /// Bit n set: direction n ends inside the culture on an open cell.
    open: u16,
    /// P0 of each open direction with the stripe factors (0 elsewhere).
    base: [f64; 12],
}

impl Still {
    fn new(prep: &Prepared, p0: &[f64; 12], pos: [f64; 2], heading: f64, dirs: &[[f64; 2]; 12]) -> Self {
        let p = &prep.p;
        let (dom, a0) = (&prep.dom, p.a0_um);
        let (lx, ly) = (pos[0] / a0, pos[1] / a0);
        let (a_stat, ga_stat) = field::sample(dom, &prep.a_static, lx, ly);
        let (r, gr) = field::sample(dom, &prep.r_static, lx, ly);
        let [w_um, h_um] = prep.culture.size_um;
        let stripes = prep.culture.stripes;
        let axis = stripes.map(|st| st.angle_deg.to_radians());
        let on_stripe = stripes.map(|s| s.contains(pos[0], pos[1])).unwrap_or(false);
        // P0 with the stripe factors, renormalised to P0's own total: the
        // surface biases the walker's own distribution (paper, section 4.6)
        // without changing its weight against the gradient terms. Moves that
        // leave the culture or end on a barrier are closed afterwards, as
        // walls are: they clip, they do not bias.
        let (mut open, mut base) = (0u16, [0.0f64; 12]);
        for n in 0..12 {
            let mut b = p0[n];
            if let (Some(st), Some(ax)) = (stripes, axis) {
                let th = heading + n as f64 * PI / 6.0;
                let [c, s] = dirs[n];
                let end = [pos[0] + p.step_um * c, pos[1] + p.step_um * s];
                if on_stripe && along_axis(th, ax) {
                    b *= p.stripe_factor;
                }
                if p.off_stripe_factor < 1.0 && !st.contains(end[0], end[1]) {
                    b *= p.off_stripe_factor;
                }
            }
            base[n] = b;
        }
        if stripes.is_some() {
            let (plain, biased): (f64, f64) = (p0.iter().sum(), base.iter().sum());
            if biased > 0.0 {
                base.iter_mut().for_each(|b| *b *= plain / biased);
            }
        }
        for n in 0..12 {
            let [c, s] = dirs[n];
            let end = [pos[0] + p.step_um * c, pos[1] + p.step_um * s];
            let inside = end[0] >= 0.0 && end[1] >= 0.0 && end[0] <= w_um && end[1] <= h_um;
            let (ei, ej) = (((end[0] / a0) as usize).min(dom.nx - 1), ((end[1] / a0) as usize).min(dom.ny - 1));
            if inside && dom.is_open(ei, ej) {
                open |= 1 << n;
            } else {
                base[n] = 0.0;
            }
        }
        Still { a_stat, ga_stat, r, gr, open, base }
    }
}

/// Growing walkers (or somata) from which sensing runs in parallel.
const PARALLEL_SENSING: usize = 256;

/// Samples whose sites are prefetched together before they are read (six
/// cache lines each at most: 12 KB, well inside L1).
const PREFETCH_BATCH: usize = 32;

/// Walkers ahead of the current one, in turn order, whose state is
/// prefetched during the turns (a walker's state was a cache miss a turn).
const WALKER_PREFETCH: usize = 4;

/// Ask for every cache line of `w` (its state, not its path).
#[inline]
fn prefetch_walker(w: &Walker) {
    #[cfg(target_arch = "x86_64")]
    {
        let base = (w as *const Walker).cast::<i8>();
        let mut o = 0;
        while o < std::mem::size_of::<Walker>() {
            // SAFETY: the address lies inside `w`; a prefetch never faults
            // and has no effect the program can observe.
            unsafe { std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(base.wrapping_add(o)) };
            o += 64;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = w;
}

/// Bucket edge for recent T quanta. Contributions from farther than one
/// bucket are below 1e-3 of the soma threshold for the default parameters
/// (r^2 / 4 D tau > 5 for every age that still matters), so a soma reads only
/// the 3 x 3 buckets around it.
const QUANTA_CELL_UM: f64 = 1500.0;

/// The triggering agent T of a run, in one of two forms.
enum Trigger {
    /// Summed at the somata from its quanta (see `green`), this tick's
    /// sums one per soma; a soma's sum leaves out its own walkers' quanta.
    Green { quanta: Quanta, sums: Vec<f64> },
    /// Stepped on the lattice, with the recent quanta of all walkers
    /// bucketed for the somata's estimate of their own walkers' share (see
    /// [`answers`]; each soma keeps its own in `SomaState::t_own`).
    Lattice { field: Field, recent: QuantaGrid },
}

/// Recent trigger quanta `(time, position, soma of the walker)` in a coarse grid.
struct QuantaGrid {
    cell: f64,
    nx: usize,
    ny: usize,
    buckets: Vec<Vec<(f64, [f64; 2], usize)>>,
}

impl QuantaGrid {
    fn new(w: f64, h: f64, cell: f64) -> Self {
        let nx = ((w / cell).ceil() as usize).max(1);
        let ny = ((h / cell).ceil() as usize).max(1);
        QuantaGrid { cell, nx, ny, buckets: vec![Vec::new(); nx * ny] }
    }

    fn bucket(&self, p: [f64; 2]) -> (usize, usize) {
        (((p[0] / self.cell) as usize).min(self.nx - 1), ((p[1] / self.cell) as usize).min(self.ny - 1))
    }

    fn push(&mut self, q: (f64, [f64; 2], usize)) {
        let (i, j) = self.bucket(q.1);
        self.buckets[j * self.nx + i].push(q);
    }

    fn retain(&mut self, t: f64, life: f64) {
        for b in &mut self.buckets {
            b.retain(|q| t - q.0 < life);
        }
    }

    /// Quanta in the 3 x 3 buckets around `p`, in a fixed order.
    fn near(&self, p: [f64; 2]) -> impl Iterator<Item = &(f64, [f64; 2], usize)> {
        let (i, j) = self.bucket(p);
        let (i0, i1, j0, j1) = (i.saturating_sub(1), (i + 1).min(self.nx - 1), j.saturating_sub(1), (j + 1).min(self.ny - 1));
        (j0..=j1).flat_map(move |jj| (i0..=i1).flat_map(move |ii| self.buckets[jj * self.nx + ii].iter()))
    }
}

/// Free-space concentration at distance^2 `r2` (um^2), time `tau` (s) after a
/// quantum `q`, with diffusion `d` and decay `lambda`.
fn green(q: f64, d: f64, lambda: f64, r2: f64, tau: f64) -> f64 {
    if tau <= 0.0 {
        return 0.0;
    }
    q / (4.0 * PI * d * tau) * (-r2 / (4.0 * d * tau) - lambda * tau).exp()
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Whether axial direction `theta` (rad) lies within 15 degrees of `axis` (rad).
fn along_axis(theta: f64, axis: f64) -> bool {
    let d = (theta - axis).rem_euclid(PI);
    d <= PI / 12.0 + 1e-9 || d >= PI - PI / 12.0 - 1e-9
}

/// Whether soma `k` at `site` answers the T it senses, `sensed`, at time
/// `t`. A soma is blind to its own growth cones' trigger (self-avoidance).
/// Their share is estimated with the free-space Green's function. Where it
/// is small it is subtracted; where it dominates, walls may have reflected
/// it well above the estimate, so the sensed value is split in the ratio of
/// the own and foreign estimates instead, which reflections scale alike.
/// It reads only the soma's own state and the walkers' quanta, which no
/// soma changes, so all somata decide at once on large cultures.
fn answers(p: &Params, site: &SomaSite, k: usize, st: &mut SomaState, sensed: f64, t: f64, recent: &QuantaGrid) -> bool {
    if sensed <= p.t_threshold {
        return false;
    }
    let near = |q: &(f64, [f64; 2], usize)| {
        let tau = t - q.0;
        let r2 = (q.1[0] - site.pos[0]).powi(2) + (q.1[1] - site.pos[1]).powi(2);
        if tau > 0.0 && r2 < 64.0 * p.d_t * tau { green(p.q_t, p.d_t, p.lambda_t, r2, tau) } else { 0.0 }
    };
    let life = quantum_life(p);
    st.t_own.retain(|q| t - q.0 < life);
    let own: f64 = st.t_own.iter().map(|&(tq, x)| near(&(tq, x, k))).sum();
    let foreign_share = if own <= 0.3 * sensed {
        sensed - own
    } else {
        let foreign: f64 = recent.near(site.pos).filter(|q| q.2 != k).map(near).sum();
        sensed * foreign / (foreign + own)
    };
    foreign_share > p.t_threshold
}

/// The most pairs the Green's-function T may hold at once by
/// [`Quanta::pairs_bound`] (12 bytes each: 1.6 GB); beyond, T stays on the
/// lattice, whose memory `limits` bounds. Default parameters estimate
/// 0.8 M for stripes-80 and 40 M for 10,000 somata (which hold about
/// 0.5 M).
const MAX_T_PAIRS: f64 = (1u64 << 27) as f64;

/// How long a T quantum counts for the somata: eight decay times.
fn quantum_life(p: &Params) -> f64 {
    8.0 / p.lambda_t
}

/// A growing walker's turn up to its random draw: its energy balance and the
/// weights of its 12 directions. It depends only on the walker, the
/// connections of its soma (which only this walker changes while it grows)
/// and what it senses, so on large cultures every walker decides in
/// parallel before the turns are taken in emission order.
#[derive(Debug, Clone, Copy, Default)]
struct Decision {
    a_here: f64,
    /// The feeding rate Gamma(N_j) and dE/dt.
    gamma: f64,
    dedt: f64,
    /// Weights of the directions and their total (zero: boxed in, it waits).
    prob: [f64; 12],
    total: f64,
}

/// [`Decision`] of walker `w` whose soma has made `connections`, sensing
/// `here`; `bursting` when its soma bursts.
fn decide(prep: &Prepared, w: &Walker, connections: u32, here: Sensed, bursting: bool) -> Decision {
    let p = &prep.p;
    let a_here = here.a;
    let gamma = p.feeding(w.ordinal, connections);
    // K(A) A with a constant absorption coefficient K = k_abs (paper,
    // section 3.5): in an attractant-rich medium the uptake keeps dE/dt
    // positive (figure 13).
    let dedt = gamma - p.omega - p.lambda_e * w.length + p.k_abs * a_here;
    // Direction probabilities.
    let x = (dedt / (p.lambda_e * p.gain_width_um)).clamp(-50.0, 50.0);
    let mut gain_a = p.g_a * sigmoid(-x);
    if bursting {
        gain_a *= p.burst_gain;
    }
    // G_R rises linearly with dE/dt from zero (paper, sections 3.3 and
    // 3.6: more sensitive to R the closer to its soma, i.e. the larger
    // dE/dt; insensitive once dE/dt < 0), up to g_r. A soma that feeds
    // faster therefore makes its walkers more repelled at every length,
    // which is how doubled feeding sends them past the nearest
    // neighbours (figure 12).
    let gain_r = p.g_r * (dedt / (p.lambda_e * p.g_r_ramp_um)).clamp(0.0, 1.0);
    let (r_val, gr, ga) = (here.r, here.gr, here.ga);
    let s_r = p.k_r / (p.k_r + r_val).powi(2);
    let s_a = p.k_a / (p.k_a + a_here).powi(2);
    let chemo = p.chemotaxis != 0.0;
    let mut prob = [0.0f64; 12];
    let mut total = 0.0;
    // P0 of the open directions, for a walker whose every open
    // direction the gradients clip to zero.
    let mut plain = [0.0f64; 12];
    let mut plain_total = 0.0;
    for n in 0..12 {
        if w.still.open & (1 << n) == 0 {
            continue;
        }
        let [c, s] = w.dirs[n];
        let base = w.still.base[n];
        plain[n] = base;
        plain_total += base;
        let mut v = base;
        if chemo {
            v += gain_a * s_a * (ga[0] * c + ga[1] * s) - gain_r * s_r * (gr[0] * c + gr[1] * s);
        }
        let v = v.max(0.0);
        prob[n] = v;
        total += v;
    }
    if total <= 0.0 {
        // Pressed against a wall or barrier by the repellent, with every
        // open direction clipped: it would wait there for ever with
        // dE/dt > 0 (never calling, never degenerating). It draws from
        // P0 of the open directions instead and slides along (or, boxed
        // in, waits).
        prob = plain;
        total = plain_total;
    }
    Decision { a_here, gamma, dedt, prob, total }
}

/// Run one replicate on RNG stream `replicate` of `seed`.
pub fn run(prep: &Prepared, seed: u64, replicate: u64) -> Replicate {
    let p = &prep.p;
    let dom = &prep.dom;
    let a0 = p.a0_um;
    let a2 = a0 * a0;
    let [w_um, h_um] = prep.culture.size_um;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(replicate);

    let steps_per_tick = (p.tick_s / p.dt_s).round().max(1.0) as u64;
    let tick = steps_per_tick as f64 * p.dt_s;
    // Without barriers T is read at the somata as the sum of its quanta's
    // Green's functions (see `green`), where the lattice would take the
    // tick kernel, unless a quantum outreaches the box many times over
    // (slow decay in a small box: too many mirror images); otherwise it
    // lives on the lattice.
    let (box_w, box_h) = (dom.nx as f64 * a0, dom.ny as f64 * a0);
    // A field's variance per tick (a0^2); the tick kernel needs MIN_SIGMA2.
    let sigma2 = |d: f64| 2.0 * d * tick / a2;
    let green = (p.t_green != 0.0 && dom.all_open && sigma2(p.d_t) >= tick::MIN_SIGMA2)
        .then(|| {
            let somata: Vec<[f64; 2]> = prep.somata.iter().map(|s| s.pos).collect();
            Quanta::new([box_w, box_h], Kinetics { q: p.q_t, d: p.d_t, lambda: p.lambda_t }, tick, p.cutoff / 10.0, &somata)
        })
        .filter(|g| {
            // Every normal soma's one growing walker emitting every tau_T.
            let emitters = prep.somata.iter().filter(|s| s.normal).count();
            g.reach_um() <= 8.0 * box_w.max(box_h) && g.pairs_bound(emitters, p.tau_t_s / tick) <= MAX_T_PAIRS
        });
    let mut trigger = match green {
        Some(quanta) => Trigger::Green { quanta, sums: Vec::new() },
        None => Trigger::Lattice {
            field: Field::new(dom, (p.d_t * p.dt_s / a2) as f32, (p.lambda_t * p.dt_s) as f32, p.cutoff as f32),
            recent: QuantaGrid::new(w_um, h_um, QUANTA_CELL_UM),
        },
    };
    let mut a_field = Field::new(dom, (p.d_a * p.dt_s / a2) as f32, (p.lambda_a * p.dt_s) as f32, p.cutoff as f32);
    if p.tick_propagator != 0.0 {
        // Without barriers each field takes the exact kernel of a tick (see
        // `tick`); with barriers both keep the explicit steps.
        // Both are propagated once every `propagate_every` ticks, with the
        // sites walkers and somata read evaluated in between (see
        // `field::Batch`).
        let t_field = match &mut trigger {
            Trigger::Lattice { field, .. } => Some(field),
            Trigger::Green { .. } => None,
        };
        for (f, d, lambda) in [(t_field, p.d_t, p.lambda_t), (Some(&mut a_field), p.d_a, p.lambda_a)] {
            let Some(f) = f else { continue };
            let s2 = sigma2(d);
            if s2 >= tick::MIN_SIGMA2 && f.use_tick_kernel(dom, TickKernel::new(s2, (-lambda * tick).exp())) {
                let every = p.propagate_every as usize;
                if every > 1 {
                    f.batch_ticks(dom, TickKernel::batch(s2, lambda, tick, every));
                }
            }
        }
    }
    let p0 = p.p0();
    let chemo = p.chemotaxis != 0.0;

    let mut somata: Vec<SomaState> = prep
        .somata
        .iter()
        .map(|_| SomaState {
            sent: 0,
            connections: 0,
            walker: None,
            next_start: rng.random_range(0.0..=p.start_jitter_s),
            refractory_until: 0.0,
            a_quanta: Vec::new(),
            a_oldest: f64::INFINITY,
            t_own: Vec::new(),
        })
        .collect();
    // Bursting: each unit bursts in [start, start + duration), then waits an
    // exponential interval; drawn from the same stream, in unit order.
    let mut burst_next: Vec<f64> = (0..prep.n_burst_units).map(|_| rng.random_range(0.0..p.burst_period_s)).collect();
    let mut burst_end: Vec<f64> = vec![f64::NEG_INFINITY; prep.n_burst_units];

    let mut walkers: Vec<Walker> = Vec::new();
    // Indices of the walkers still growing, in emission order (scanning
    // every walker ever emitted each tick reached 40,000 of them).
    let mut growing: Vec<usize> = Vec::new();
    // Each growing walker's cache of its A reads (see `field::ReadCache`),
    // in the order of `growing`.
    let mut caches: Vec<ReadCache> = Vec::new();
    // Places in `growing` of the walkers that stopped growing in the last
    // turns, in increasing order (reading each walker's fate to find them
    // was a cache miss per walker and tick, serial).
    let mut ended: Vec<usize> = Vec::new();
    let mut grid = NeuriteGrid::new(w_um, h_um, a0);
    let mut connections: Vec<Connection> = Vec::new();
    let max_steps = (p.t_max_s / p.dt_s).ceil() as u64;
    let quantum_life = quantum_life(p);
    let a_life = 8.0 / p.lambda_a;

    // The walkers' decisions of a tick, when they are made in parallel.
    let mut decided: Vec<Decision> = Vec::new();
    let mut step: u64 = 0;
    let mut stop = "time-limit";
    while step < max_steps {
        let t = step as f64 * p.dt_s;
        let now = step / steps_per_tick;
        // --- Bursting units.
        for u in 0..prep.n_burst_units {
            if t >= burst_next[u] {
                burst_end[u] = burst_next[u] + p.burst_duration_s;
                let gap: f64 = -p.burst_period_s * (1.0 - rng.random::<f64>()).ln();
                burst_next[u] = burst_end[u] + gap;
            }
        }
        match &mut trigger {
            Trigger::Green { quanta, sums } => {
                quanta.expire(now);
                if chemo {
                    quanta.sums(now, sums);
                }
            }
            Trigger::Lattice { recent, .. } => recent.retain(t, quantum_life),
        }
        let bursting = |k: usize| prep.n_burst_units > 0 && t < burst_end[prep.burst_unit[k]];

        // --- Somata: answer triggers, burst, sprout. What each senses of T
        // is read before any of them acts (only walkers deposit T), in
        // parallel on large cultures.
        // Only whether it exceeds the threshold matters, which spares most
        // reads under batched propagation (see `Field::value_if_above`),
        // and only for a soma out of its refractory time: in dense cultures
        // T stays above the threshold at most somata, and most of those
        // have just answered (the read is skipped, the decision is the same).
        // Whether soma `k` answers: the foreign quanta's sum against the
        // threshold, or the lattice T with the own walkers' share estimated.
        let answers_now = |k: usize, site: &SomaSite, st: &mut SomaState| match &trigger {
            Trigger::Green { sums, .. } => sums[k] > p.t_threshold,
            Trigger::Lattice { field, recent } => {
                let sensed = field.value_if_above(dom, site.pos[0] / a0, site.pos[1] / a0, p.t_threshold);
                answers(p, site, k, st, sensed, t, recent)
            }
        };
        let answered: Vec<bool> = if chemo && prep.somata.len() >= PARALLEL_SENSING {
            let answers_now = &answers_now;
            somata
                .par_chunks_mut(PREFETCH_BATCH)
                .zip(prep.somata.par_chunks(PREFETCH_BATCH))
                .enumerate()
                .flat_map_iter(|(c, (states, batch))| {
                    for (st, site) in states.iter().zip(batch) {
                        if let Trigger::Lattice { field, .. } = &trigger {
                            if t >= st.refractory_until {
                                field.prefetch_value(dom, site.pos[0] / a0, site.pos[1] / a0);
                            }
                        }
                    }
                    states
                        .iter_mut()
                        .zip(batch)
                        .enumerate()
                        .map(move |(o, (st, site))| t >= st.refractory_until && answers_now(c * PREFETCH_BATCH + o, site, st))
                })
                .collect()
        } else {
            Vec::new()
        };
        for (k, site) in prep.somata.iter().enumerate() {
            let st = &mut somata[k];
            if chemo && t >= st.refractory_until {
                let fires = if answered.is_empty() { answers_now(k, site, st) } else { answered[k] };
                if fires {
                    a_field.add_at(dom, site.pos[0] / a0, site.pos[1] / a0, (p.q_as / a2) as f32);
                    st.a_quanta.push((t, p.q_as));
                    st.a_oldest = st.a_oldest.min(t);
                    st.refractory_until = t + p.tau_a_s;
                }
            }
            if bursting(k) && p.burst_a_rate > 0.0 {
                a_field.add_at(dom, site.pos[0] / a0, site.pos[1] / a0, (p.burst_a_rate * tick / a2) as f32);
                st.a_quanta.push((t, p.burst_a_rate * tick));
                st.a_oldest = st.a_oldest.min(t);
            }
            if t - st.a_oldest >= a_life {
                st.a_quanta.retain(|(tq, _)| t - tq < a_life);
                st.a_oldest = st.a_quanta.first().map_or(f64::INFINITY, |q| q.0);
            }
            if site.normal && st.walker.is_none() && (st.sent as f64) < p.max_neurites && t >= st.next_start {
                let th: f64 = rng.random_range(0.0..2.0 * PI);
                let start = [
                    (site.pos[0] + site.radius * th.cos()).clamp(0.0, w_um),
                    (site.pos[1] + site.radius * th.sin()).clamp(0.0, h_um),
                ];
                let dirs = directions(th);
                st.walker = Some(walkers.len());
                growing.push(walkers.len());
                caches.push(ReadCache::default());
                walkers.push(Walker {
                    soma: k,
                    ordinal: st.sent,
                    pos: start,
                    heading: th,
                    dirs,
                    still: Still::new(prep, &p0, start, th, &dirs),
                    counters: [0; 12],
                    energy: p.e0 + (p.feeding(st.sent, st.connections) - p.omega) * p.prime_s,
                    length: 0.0,
                    fate: Fate::Growing,
                    t_start: t,
                    t_end: t,
                    triggered: false,
                    last_t: f64::NEG_INFINITY,
                    heard: false,
                    t_quanta: 0,
                    first_trigger: None,
                    head_before: [0.0; 2],
                    head_after: [0.0; 2],
                    path: vec![site.pos, start],
                });
                st.sent += 1;
            }
        }

        // --- Walkers, in emission order.
        // Nothing a walker does in its turn changes what the others sense
        // unless walkers emit A themselves, so on large cultures every
        // growing walker senses in parallel first; the values are the same.
        if !ended.is_empty() {
            let (mut kept, mut e) = (0, 0);
            for g in 0..growing.len() {
                if ended.get(e) == Some(&g) {
                    e += 1;
                    continue;
                }
                (growing[kept], caches[kept]) = (growing[g], caches[g]);
                kept += 1;
            }
            growing.truncate(kept);
            caches.truncate(kept);
            ended.clear();
        }
        debug_assert!(growing.iter().all(|&wi| walkers[wi].fate == Fate::Growing));
        decided.clear();
        if p.q_agc == 0.0 && growing.len() >= PARALLEL_SENSING {
            let (walkers, somata, a_dyn) = (&walkers, &somata, &a_field);
            // Written in place (a collected vector was moved in pieces,
            // 1.3 MB a tick at 10,000 walkers).
            decided.resize(growing.len(), Decision::default());
            let work = |((out, batch), caches): ((&mut [Decision], &[usize]), &mut [ReadCache])| {
                for (&wi, cache) in batch.iter().zip(caches.iter()) {
                    let (x, y) = (walkers[wi].pos[0] / a0, walkers[wi].pos[1] / a0);
                    a_dyn.prefetch_sample_cached(dom, x, y, cache);
                }
                for ((d, &wi), cache) in out.iter_mut().zip(batch).zip(caches) {
                    let (w, st) = (&walkers[wi], &somata[walkers[wi].soma]);
                    *d = decide(prep, w, st.connections, sense(prep, a_dyn, &st.a_quanta, w, t, cache), bursting(w.soma));
                }
            };
            decided
                .par_chunks_mut(PREFETCH_BATCH)
                .zip(growing.par_chunks(PREFETCH_BATCH))
                .zip(caches.par_chunks_mut(PREFETCH_BATCH))
                .for_each(work);
        }
        for (g, &wi) in growing.iter().enumerate() {
            if let Some(&next) = growing.get(g + WALKER_PREFETCH) {
                prefetch_walker(&walkers[next]);
            }
            if walkers[wi].fate != Fate::Growing {
                continue;
            }
            let k = walkers[wi].soma;
            let w = &walkers[wi];
            let (lx, ly) = (w.pos[0] / a0, w.pos[1] / a0);
            let d = if decided.is_empty() {
                decide(prep, w, somata[k].connections, sense(prep, &a_field, &somata[k].a_quanta, w, t, &mut caches[g]), bursting(k))
            } else {
                decided[g]
            };
            let (a_here, gamma, dedt) = (d.a_here, d.gamma, d.dedt);
            let w = &mut walkers[wi];
            w.energy += dedt * tick;
            if w.energy <= 0.0 {
                w.fate = Fate::Degenerated;
                ended.push(g);
                w.t_end = t;
                somata[k].walker = None;
                somata[k].next_start = t;
                continue;
            }
            // Triggering agent: first when dE/dt turns negative; then, at the
            // end of each interval tau_T, again unless during the interval
            // the walker sensed enough A or dE/dt turned positive (paper,
            // section 3.6: "if during tau_T the growth cone senses sufficient
            // concentration of chemo-attractant, or dE/dt becomes positive,
            // it will not emit another quantum"). Each interval end starts
            // the next interval, whether it called or not.
            if w.triggered && (a_here >= p.a_threshold || dedt >= 0.0) {
                w.heard = true;
            }
            let calls = if !w.triggered {
                chemo && dedt < 0.0
            } else if t - w.last_t >= p.tau_t_s {
                let unanswered = !w.heard;
                w.last_t = t;
                w.heard = false;
                unanswered
            } else {
                false
            };
            if calls {
                match &mut trigger {
                    Trigger::Green { quanta, .. } => quanta.push(now, w.pos, k as u32),
                    Trigger::Lattice { field, recent } => {
                        field.add_at(dom, lx, ly, (p.q_t / a2) as f32);
                        recent.push((t, w.pos, k));
                        somata[k].t_own.push((t, w.pos));
                    }
                }
                if p.q_agc > 0.0 {
                    a_field.add_at(dom, lx, ly, (p.q_agc / a2) as f32);
                }
                if !w.triggered {
                    w.first_trigger = Some((w.length, (gamma - p.omega) / p.lambda_e));
                }
                w.triggered = true;
                w.last_t = t;
                w.heard = false;
                // A call without communication (q_t = 0, figure 10's
                // control) follows the same rule but emits nothing: no quantum.
                if p.q_t > 0.0 {
                    w.t_quanta += 1;
                }
            }
            let (prob, total) = (d.prob, d.total);
            if total <= 0.0 {
                continue; // boxed in: wait
            }
            let mut u: f64 = rng.random::<f64>() * total;
            let mut n = 11;
            for (m, &v) in prob.iter().enumerate() {
                if u < v {
                    n = m;
                    break;
                }
                u -= v;
            }
            while prob[n] == 0.0 {
                n -= 1; // rounding fell past the last non-zero entry
            }
            w.counters[n] += 1;
            if (w.counters[n] as f64) < p.n_c {
                continue;
            }
            // Move.
            let th = w.heading + n as f64 * PI / 6.0;
            let [c, s] = w.dirs[n];
            let from = w.pos;
            let to = [from[0] + p.step_um * c, from[1] + p.step_um * s];
            w.counters = [0; 12];
            w.heading = th.rem_euclid(2.0 * PI);
            w.dirs = directions(w.heading);
            w.pos = to;
            w.still = Still::new(prep, &p0, to, w.heading, &w.dirs);
            w.length += p.step_um;
            w.path.push(to);
            let lc_w = (gamma - p.omega) / p.lambda_e;
            let hd = if w.length <= lc_w {
                &mut w.head_before
            } else {
                &mut w.head_after
            };
            hd[0] += c;
            hd[1] += s;
            let seg = (w.path.len() - 2) as u32;
            // Contacts: another cell's soma first, then another cell's neurite.
            let soma_hit = prep.index.touched(from, to, k, p.soma_contact_um);
            let neurite_hit = if soma_hit.is_none() {
                let ws = &walkers;
                grid.touched(
                    from,
                    to,
                    p.contact_um,
                    |o| ws[o as usize].soma != k && ws[o as usize].fate != Fate::Degenerated,
                    |o, s| (ws[o as usize].path[s as usize], ws[o as usize].path[s as usize + 1]),
                )
            } else {
                None
            };
            let target = soma_hit.map(|s| (s, Contact::Soma)).or(neurite_hit.map(|(o, _)| (walkers[o as usize].soma, Contact::Neurite)));
            grid.insert(wi as u32, seg, from, to);
            if let Some((target, contact)) = target {
                let w = &mut walkers[wi];
                w.fate = Fate::Connected;
                ended.push(g);
                w.t_end = t;
                let (a, b) = (prep.somata[k].pos, prep.somata[target].pos);
                connections.push(Connection {
                    from: prep.somata[k].id,
                    to: prep.somata[target].id,
                    contact,
                    t,
                    length_um: (a[0] - b[0]).hypot(a[1] - b[1]),
                    walker: wi,
                });
                somata[k].connections += 1;
                somata[k].walker = None;
                somata[k].next_start = t;
            }
        }

        // Every walker in `growing` grew into this tick; `ended` holds those that stopped in it.
        let any_growing = ended.len() < growing.len();
        let can_sprout = prep
            .somata
            .iter()
            .zip(&somata)
            .any(|(s, st)| s.normal && (st.sent as f64) < p.max_neurites);
        if !any_growing && !can_sprout {
            stop = "quiescent";
            break;
        }
        // The fields go on to the next tick. A last partial tick is not
        // stepped: nothing reads the fields after the run.
        if step + steps_per_tick <= max_steps {
            if let Trigger::Lattice { field, .. } = &mut trigger {
                field.advance(dom, steps_per_tick as usize);
            }
            a_field.advance(dom, steps_per_tick as usize);
        }
        step = (step + steps_per_tick).min(max_steps);
    }
    let t_end = step as f64 * p.dt_s;
    let records: Vec<WalkerRecord> = walkers
        .into_iter()
        .map(|w| WalkerRecord {
            soma: prep.somata[w.soma].id,
            fate: w.fate,
            t_start: w.t_start,
            t_end: if w.fate == Fate::Growing { t_end } else { w.t_end },
            path_length_um: w.length,
            t_quanta: w.t_quanta,
            first_trigger_length_um: w.first_trigger.map(|f| f.0),
            first_trigger_lc_um: w.first_trigger.map(|f| f.1),
            heading_before_lc: w.head_before,
            heading_after_lc: w.head_after,
            path_um: w.path.iter().map(|q| [round2(q[0]), round2(q[1])]).collect(),
        })
        .collect();
    let alignment = prep.culture.stripes.and_then(|s| {
        // The neurites from where they leave the soma: a path's first point
        // is the soma's centre, inside the soma.
        let paths: Vec<Vec<[f64; 2]>> = records.iter().filter(|w| w.fate != Fate::Degenerated).map(|w| w.path_um[1..].to_vec()).collect();
        super::alignment(&paths, s.angle_deg)
    });
    Replicate {
        replicate,
        seed,
        connections,
        walkers: records,
        alignment,
        t_end_s: t_end,
        stop: stop.into(),
    }
}

fn round2(v: f64) -> f64 {
    (v * 100.0).round() / 100.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The rotated directions are the twelve headings' cosines and sines
    /// (and unit vectors): to the reference's own error, the rounding of
    /// its argument `heading + n pi / 6` (up to 12.6, one ulp 1.8e-15),
    /// which the rotation does not have.
    #[test]
    fn directions_are_the_rotated_headings() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..2000 {
            let heading = rng.random_range(0.0..2.0 * PI);
            for (n, [c, s]) in directions(heading).into_iter().enumerate() {
                let th = heading + n as f64 * PI / 6.0;
                assert!((c - th.cos()).abs() < 4e-15 && (s - th.sin()).abs() < 4e-15, "{heading} + {n} pi/6: {c} {s}");
                assert!((c.hypot(s) - 1.0).abs() < 5e-16);
            }
        }
    }

    /// On a stripe the two along-axis directions carry `stripes.factor` times
    /// their P0 and the whole is renormalised to P0's total; moves ending off
    /// the stripes are damped by `off_stripe_factor` before that; closed
    /// directions (leaving the culture) are zero afterwards, not renormalised.
    #[test]
    fn stripes_bias_p0_and_keep_its_total() {
        use crate::culture::{Culture, Soma, SomaKind, Stripes};
        let mut c = Culture::new(400.0, 400.0);
        c.somata.push(Soma { id: 0, x_um: 200.0, y_um: 200.0, radius_um: 5.0, kind: SomaKind::Normal });
        // Horizontal stripes 20 um wide every 60 um, one over y in [190, 210).
        c.stripes = Some(Stripes { angle_deg: 0.0, period_um: 60.0, width_um: 20.0, phase_um: 190.0 });
        let mut p = Params::default();
        p.stripe_factor = 4.0;
        let prep = Prepared::new(&c, &p).unwrap();
        let p0 = prep.p.p0();
        let total: f64 = p0.iter().sum();
        // Mid-stripe, heading along +x: directions 0 and 6 lie on the axis.
        let (pos, heading) = ([100.0, 200.0], 0.0);
        let st = Still::new(&prep, &p0, pos, heading, &directions(heading));
        assert_eq!(st.open, 0xfff);
        let biased = total + 3.0 * (p0[0] + p0[6]);
        for n in 0..12 {
            let f = if n == 0 || n == 6 { 4.0 } else { 1.0 };
            assert!((st.base[n] - f * p0[n] * total / biased).abs() < 1e-12, "direction {n}: {}", st.base[n]);
        }
        assert!((st.base.iter().sum::<f64>() - total).abs() < 1e-12);
        // Off the stripes, unbiased.
        let st = Still::new(&prep, &p0, [100.0, 300.0], heading, &directions(heading));
        assert!(st.base.iter().zip(&p0).all(|(b, q)| (b - q).abs() < 1e-15));
        // Stripes-only PLL: 1 um inside the stripe's lower edge, heading +y,
        // the moves ending below y = 210 stay (forward ends at 213.9: out).
        let mut p = p;
        p.off_stripe_factor = 0.0;
        let prep = Prepared::new(&c, &p).unwrap();
        let heading = PI / 2.0;
        let dirs = directions(heading);
        let pos = [100.0, 209.0];
        let st = Still::new(&prep, &p0, pos, heading, &dirs);
        for n in 0..12 {
            let on = pos[1] + prep.p.step_um * dirs[n][1] < 210.0;
            assert_eq!(st.base[n] > 0.0, on, "direction {n}");
        }
        assert!((st.base.iter().sum::<f64>() - total).abs() < 1e-12);
        // Near the culture's edge the closed directions are zero and the rest
        // keep their (unrenormalised) weights.
        let mut p = Params::default();
        p.stripe_factor = 1.0;
        let prep = Prepared::new(&c, &p).unwrap();
        let st = Still::new(&prep, &p0, [2.0, 300.0], PI, &directions(PI));
        assert_eq!(st.base[0], 0.0);
        assert!(st.open & 1 == 0);
        assert_eq!(st.base[3], p0[3]);
    }

    /// The batched own-A discount is `green` and its gradient summed over
    /// the quanta (up to the last bits of `exp`), skips quanta not yet
    /// emitted, and its AVX-512 and AVX2 lanes give the portable lanes' bits.
    #[test]
    fn own_discount_is_the_sum_of_green_terms() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let (d, lambda) = (10.0, 0.001);
        for n in [0usize, 1, 7, 8, 9, 23] {
            let t = 50_000.0;
            let own: Vec<(f64, f64)> = (0..n).map(|k| (if k == 3 { t } else { t - rng.random_range(1.0..8000.0) }, 1e5)).collect();
            let (dx, dy) = (rng.random_range(-200.0..200.0), rng.random_range(-200.0..200.0));
            let (a, g) = own_discount(&own, t, d, lambda, dx, dy);
            let r2 = dx * dx + dy * dy;
            let (mut ea, mut eg) = (0.0, [0.0, 0.0]);
            for &(tq, q) in &own {
                let tau = t - tq;
                let c = green(q, d, lambda, r2, tau);
                ea += c;
                if tau > 0.0 {
                    eg[0] -= c * dx / (2.0 * d * tau);
                    eg[1] -= c * dy / (2.0 * d * tau);
                }
            }
            let close = |u: f64, v: f64| (u - v).abs() <= 1e-13 * (u.abs() + v.abs()) + 1e-300;
            assert!(close(a, ea) && close(g[0], eg[0]) && close(g[1], eg[1]), "{n} quanta: {a} {g:?} vs {ea} {eg:?}");
            if n > 0 {
                assert!(a > 0.0);
            }
            let slow = own_discount_portable(&own, t, d, lambda, dx, dy);
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: AVX-512F is present (checked).
                let fast = unsafe { own_discount_avx512(&own, t, d, lambda, dx, dy) };
                let bits = |(a, g): (f64, [f64; 2])| [a, g[0], g[1]].map(f64::to_bits);
                assert_eq!(bits(fast), bits(slow), "{n} quanta");
            }
            #[cfg(target_arch = "x86_64")]
            if crate::simd::avx2_fma() {
                // SAFETY: AVX2 and FMA are present (checked).
                let fast = unsafe { own_discount_avx2(&own, t, d, lambda, dx, dy) };
                let bits = |(a, g): (f64, [f64; 2])| [a, g[0], g[1]].map(f64::to_bits);
                assert_eq!(bits(fast), bits(slow), "{n} quanta, AVX2");
            }
        }
    }
}
