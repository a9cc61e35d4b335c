//! Reaction-diffusion fields on the square lattice, in lattice units (length
//! a0, time s): dC/dt = D lap C - lambda C + sources.
//!
//! The Laplacian is the isotropic nine-point stencil
//! `lap c = (4 sum_edges (c_j - c) + sum_corners (c_k - c)) / (6 a0^2)`, whose
//! leading error term is rotationally invariant, so a point source spreads as
//! a circle rather than a diamond (the paper uses a triangular lattice for the
//! same reason). Edges are no-flux and barrier cells block diffusion: a flux
//! term exists only between two open cells. Because blocked and ghost cells
//! hold zero, this is an ordinary stencil with a per-site centre coefficient,
//! `c' = cc_i c_i + r_i sum_j w_j c_j`, and stays as fast as a plain stencil.
//!
//! Transient fields (the quanta of T and A) are stepped only on active tiles:
//! a tile is active while any of its values exceeds a cutoff, and its
//! neighbours are stepped too so a spreading front is never clipped. Static
//! fields (R from the somata, A from fixed sources) are solved once for their
//! steady state by preconditioned conjugate gradients on the same operator.

use super::tick::{self, TickKernel};
use rayon::prelude::*;

/// Edge of a square activity tile, in sites.
pub const TILE: usize = 32;
const W_EDGE: f32 = 4.0 / 6.0;
const W_CORNER: f32 = 1.0 / 6.0;

/// Which cells are open to diffusion; shared by all fields of a run.
#[derive(Debug, Clone)]
pub struct Domain {
    pub nx: usize,
    pub ny: usize,
    /// Row stride of padded arrays (`nx + 2`).
    pub stride: usize,
    /// 1.0 for open cells, 0.0 for barrier and ghost cells (padded layout).
    pub open: Vec<f32>,
    /// Sum of stencil weights to open neighbours (padded layout).
    pub wsum: Vec<f32>,
    pub tiles_x: usize,
    pub tiles_y: usize,
    /// No barrier cells: every site is open, so [`Domain::is_open`] needs
    /// only the bounds (the mask lookup was a cache miss per walker
    /// direction, 7% of a 10,000-soma run).
    pub all_open: bool,
}

impl Domain {
    /// A domain of `nx` x `ny` sites; `blocked(i, j)` marks barrier cells.
    pub fn new(nx: usize, ny: usize, blocked: impl Fn(usize, usize) -> bool) -> Self {
        let stride = nx + 2;
        let mut open = vec![0.0f32; stride * (ny + 2)];
        for j in 0..ny {
            for i in 0..nx {
                if !blocked(i, j) {
                    open[(j + 1) * stride + i + 1] = 1.0;
                }
            }
        }
        let mut wsum = vec![0.0f32; open.len()];
        for j in 1..=ny {
            for i in 1..=nx {
                let k = j * stride + i;
                if open[k] == 0.0 {
                    continue;
                }
                let e = open[k - 1] + open[k + 1] + open[k - stride] + open[k + stride];
                let c = open[k - stride - 1] + open[k - stride + 1] + open[k + stride - 1] + open[k + stride + 1];
                wsum[k] = W_EDGE * e + W_CORNER * c;
            }
        }
        let all_open = (1..=ny).all(|j| open[j * stride + 1..j * stride + 1 + nx].iter().all(|&o| o != 0.0));
        Domain {
            nx,
            ny,
            stride,
            open,
            wsum,
            tiles_x: nx.div_ceil(TILE),
            tiles_y: ny.div_ceil(TILE),
            all_open,
        }
    }

    /// Padded index of site (i, j).
    #[inline]
    pub fn idx(&self, i: usize, j: usize) -> usize {
        (j + 1) * self.stride + i + 1
    }

    /// Whether site (i, j) is open.
    #[inline]
    pub fn is_open(&self, i: usize, j: usize) -> bool {
        i < self.nx && j < self.ny && (self.all_open || self.open[self.idx(i, j)] != 0.0)
    }
}

/// One diffusing, decaying chemical.
#[derive(Debug, Clone)]
pub struct Field {
    /// Concentration per site (padded layout; ghosts and barriers hold 0).
    pub c: Vec<f32>,
    next: Vec<f32>,
    /// `D dt / a0^2`.
    r: f32,
    /// Padded indices of barrier cells inside the field (zeroed after each step).
    closed: Vec<usize>,
    /// Centre coefficient `1 - r wsum - lambda dt` (0 on closed cells).
    cc: Vec<f32>,
    /// Tile activity flags (`tiles_x * tiles_y`).
    active: Vec<bool>,
    /// Values below this are treated as zero for tile activity.
    cutoff: f32,
    /// Site updates performed (for benchmarks): one per site and explicit
    /// step, or per site and tick propagation.
    pub updates: u64,
    /// The exact per-tick propagator, on barrier-free domains (see
    /// [`super::tick`]), and its scratch plane.
    tick: Option<TickKernel>,
    tmp: tick::AlignedPlane,
    /// Tiles of `tmp` the last horizontal pass wrote (the rest is zero).
    tmp_tiles: Vec<bool>,
    /// The horizontal pass's transpose scratch (tick::hpass16, hpass8),
    /// kept from tick to tick on serial passes: allocated and zero-filled
    /// for each band it had been 2% of a stripes-80 run.
    hscratch: Vec<f32>,
    /// Propagation batched over several ticks, if set (see [`Batch`]).
    batch: Option<Batch>,
}

/// A deposit waiting in a batch: `amount` spread with the separable
/// cloud-in-cell weights `wx` over columns `i` and `wy` over rows `j` (a
/// deposit at one site has weights 1 and 0), made at batch age `age`.
#[derive(Debug, Clone, Copy)]
struct Deposit {
    age: usize,
    i: [usize; 2],
    j: [usize; 2],
    wx: [f32; 2],
    wy: [f32; 2],
    amount: f32,
}

impl Deposit {
    /// Its weight at site `i` (columns) under the taps `g` after `a` ticks:
    /// the taps of each of its two columns, mirrored, by their weights
    /// (`a = 0`: the weights themselves).
    #[inline]
    fn profile(a: usize, g: &[f32], at: usize, sites: [usize; 2], w: [f32; 2], n: usize) -> f32 {
        if a == 0 {
            (if at == sites[0] { w[0] } else { 0.0 }) + (if at == sites[1] { w[1] } else { 0.0 })
        } else {
            w[0] * mirrored_tap(g, at, sites[0], n) + w[1] * mirrored_tap(g, at, sites[1], n)
        }
    }
}

/// Propagation of a barrier-free field batched over `every` ticks.
///
/// Nothing reads a transient field but a few hundred or thousand walkers and
/// somata, each at the four sites of a bilinear sample, so the plane `c`
/// need not be propagated every tick: it is propagated once every `every`
/// ticks by the exact kernel of that many ticks (a Gaussian is the
/// composition of Gaussians: variances add), which costs far fewer taps per
/// tick (19 a tick for one tick, 37 for four, 9.25 a tick). In between, a
/// read at age `j` (ticks since `c` was propagated) evaluates the `j`-tick
/// kernel on the sites it needs only, and deposits wait in `pending` until
/// the next propagation, when each is stamped with the kernel of its own
/// age; reads add their contribution directly. The values are those of
/// propagating every tick, up to rounding.
#[derive(Debug, Clone)]
struct Batch {
    /// `kernels[a - 1]` propagates `a` ticks, for a = 1 ..= every.
    kernels: Vec<TickKernel>,
    /// The same taps, two-sided (`2h + 1`, centre in the middle), for
    /// reads: horizontal, and vertical with the decay.
    full: Vec<(Vec<f32>, Vec<f32>)>,
    /// Ticks advanced since `c` was last propagated (0 ..= every - 1).
    age: usize,
    /// Deposits since then.
    pending: Vec<Deposit>,
    /// Per tile, the indices in `pending` of the deposits in it.
    by_tile: Vec<Vec<u32>>,
    /// Tiles with an entry in `by_tile`.
    touched: Vec<usize>,
    /// Per tile, an upper bound of the plane `c` in it.
    tile_max: Vec<f32>,
    /// Propagations so far: a [`ReadCache`] holds values of one round.
    round: u64,
}

/// Ages of a batch a [`ReadCache`] keeps (a batch of `every` ticks has
/// `every - 1` ages that read windows; the default is 4).
const CACHED_AGES: usize = 7;

/// The plane's part of one reader's batched reads (see [`Field::sample_cached`]):
/// within a batch the plane and its tile flags do not change, so a
/// reader that stays on the same four sites reads the same window at every
/// age. Its first read of a round sums the window under the kernels of
/// that age and of every later one, one after the other, while the rows
/// are in the first level of cache; the later reads take the sums from
/// here. A walker moves once every `n_c` draws or more, so most of its
/// reads are on the sites of the one before: the sums are as many, but on
/// a lattice whose planes outgrow the last level of cache (2000 x 2000:
/// 16 MB a plane) each windowed read had been a trip to memory. A cache
/// belongs to one reader of one field.
#[derive(Debug, Clone, Copy)]
pub struct ReadCache {
    round: u64,
    sites: [usize; 4],
    /// Bit `a` set: `plane[a - 1]` holds the sums at age `a`.
    valid: u32,
    plane: [[f32; 4]; CACHED_AGES],
}

impl Default for ReadCache {
    fn default() -> Self {
        ReadCache { round: u64::MAX, sites: [usize::MAX; 4], valid: 0, plane: [[0.0; 4]; CACHED_AGES] }
    }
}

impl ReadCache {
    fn holds(&self, b: &Batch, sites: [usize; 4]) -> bool {
        self.round == b.round && self.sites == sites && self.valid & (1 << b.age) != 0
    }
}

impl Batch {
    /// Keep `d` until the next propagation, filed under the tile of its
    /// first site (lookups reach one site further for the second).
    fn wait(&mut self, dom: &Domain, d: Deposit) {
        let tile = (d.j[0] / TILE) * dom.tiles_x + d.i[0] / TILE;
        if self.by_tile[tile].is_empty() {
            self.touched.push(tile);
        }
        self.by_tile[tile].push(self.pending.len() as u32);
        self.pending.push(d);
    }
}

impl Field {
    /// A zero field with diffusion number `r = D dt / a0^2` and decay per step
    /// `lambda dt`. `r` must be at most 0.3 for positivity (0.375 for stability).
    pub fn new(dom: &Domain, r: f32, decay_dt: f32, cutoff: f32) -> Self {
        let n = dom.open.len();
        let mut cc = vec![0.0f32; n];
        let mut closed = Vec::new();
        for j in 0..dom.ny {
            for i in 0..dom.nx {
                let k = dom.idx(i, j);
                if dom.open[k] != 0.0 {
                    cc[k] = 1.0 - r * dom.wsum[k] - decay_dt;
                } else {
                    closed.push(k);
                }
            }
        }
        Field {
            c: vec![0.0; n],
            next: vec![0.0; n],
            r,
            closed,
            cc,
            active: vec![false; dom.tiles_x * dom.tiles_y],
            cutoff,
            updates: 0,
            tick: None,
            tmp: tick::AlignedPlane::default(),
            tmp_tiles: Vec::new(),
            hscratch: Vec::new(),
            batch: None,
        }
    }

    /// Advance by one walker tick with the exact propagator `kernel` instead
    /// of explicit steps. Only for domains without barrier cells (the
    /// Gaussian does not know walls); returns whether it was taken.
    pub fn use_tick_kernel(&mut self, dom: &Domain, kernel: TickKernel) -> bool {
        if !self.closed.is_empty() {
            return false;
        }
        self.tmp = tick::AlignedPlane::new(dom.nx, dom.ny);
        self.tmp_tiles = vec![false; dom.tiles_x * dom.tiles_y];
        self.tick = Some(kernel);
        true
    }

    /// Propagate only every `kernels.len()` ticks, with `kernels[a - 1]` the
    /// exact kernel of `a` ticks (see [`Batch`]). Needs a tick kernel (a
    /// barrier-free domain); with one kernel this is the plain tick
    /// propagator. Returns whether batching was taken.
    pub fn batch_ticks(&mut self, dom: &Domain, kernels: Vec<TickKernel>) -> bool {
        if self.tick.is_none() || kernels.is_empty() || kernels.iter().any(|k| k.h > MAX_BATCH_H) {
            return false;
        }
        let every = kernels.len();
        self.tick = Some(kernels[every - 1].clone());
        if every == 1 {
            return true;
        }
        let full = kernels
            .iter()
            .map(|k| {
                let two_sided = |g: &[f32]| (0..=2 * k.h).map(|m| g[m.abs_diff(k.h)]).collect();
                (two_sided(&k.gx), two_sided(&k.gy))
            })
            .collect();
        self.batch = Some(Batch {
            kernels,
            full,
            age: 0,
            pending: Vec::new(),
            by_tile: vec![Vec::new(); dom.tiles_x * dom.tiles_y],
            touched: Vec::new(),
            tile_max: vec![0.0; dom.tiles_x * dom.tiles_y],
            round: 0,
        });
        true
    }

    /// Advance by one walker tick of `steps` explicit steps: one propagation
    /// with the tick kernel if there is one, else `steps` stencil steps with
    /// activity recounted on the last.
    pub fn advance(&mut self, dom: &Domain, steps: usize) {
        if let Some(b) = self.batch.as_mut() {
            b.age += 1;
            if b.age == b.kernels.len() {
                if !self.active.iter().any(|&a| a) {
                    b.tile_max.fill(0.0);
                }
                self.propagate(dom);
                self.stamp_pending(dom);
            }
        } else if self.tick.is_some() {
            self.propagate(dom);
        } else {
            for s in 0..steps {
                self.step(dom, s + 1 == steps);
            }
        }
    }

    /// Add `amount` (concentration x site area) at site (i, j) if it is open.
    pub fn add(&mut self, dom: &Domain, i: usize, j: usize, amount: f32) {
        if let Some(b) = self.batch.as_mut() {
            if dom.is_open(i, j) && amount != 0.0 {
                b.wait(dom, Deposit { age: b.age, i: [i, i], j: [j, j], wx: [1.0, 0.0], wy: [1.0, 0.0], amount });
            }
        } else if dom.is_open(i, j) {
            let k = dom.idx(i, j);
            self.c[k] += amount;
            self.active[(j / TILE) * dom.tiles_x + i / TILE] = true;
        }
    }

    /// Add `amount` at lattice position (x, y), spread over the surrounding
    /// open cells with cloud-in-cell weights, so the discrete field is centred
    /// on the true position (site (i, j) has its centre at (i + 0.5, j + 0.5)).
    pub fn add_at(&mut self, dom: &Domain, x: f64, y: f64, amount: f32) {
        if let Some(b) = self.batch.as_mut() {
            // Batching runs on barrier-free lattices only, where the
            // weights are the product of one pair along x and one along y
            // (as in `deposit_weights`): one separable deposit.
            let gx = (x - 0.5).clamp(0.0, (dom.nx - 1) as f64);
            let gy = (y - 0.5).clamp(0.0, (dom.ny - 1) as f64);
            let (i0, j0) = (gx.floor() as usize, gy.floor() as usize);
            let (fx, fy) = (gx - i0 as f64, gy - j0 as f64);
            if amount != 0.0 {
                b.wait(
                    dom,
                    Deposit {
                        age: b.age,
                        i: [i0, (i0 + 1).min(dom.nx - 1)],
                        j: [j0, (j0 + 1).min(dom.ny - 1)],
                        wx: [(1.0 - fx) as f32, fx as f32],
                        wy: [(1.0 - fy) as f32, fy as f32],
                        amount,
                    },
                );
            }
            return;
        }
        let (w, n) = deposit_weights(dom, x, y);
        for &(i, j, f) in &w[..n] {
            self.add(dom, i, j, amount * f as f32);
        }
    }

    /// The value of [`Field::sample`] at lattice position (x, y), without
    /// reading the sites when all of them lie in inactive tiles (which hold
    /// exactly zero, so the sample is exactly zero too).
    pub fn value_at(&self, dom: &Domain, x: f64, y: f64) -> f64 {
        if self.batch.is_some() {
            return self.sample(dom, x, y).0;
        }
        let ([i0, j0, i1, j1], _, _) = stencil_of(dom, x, y);
        let tx = dom.tiles_x;
        let live = |i: usize, j: usize| self.active[(j / TILE) * tx + i / TILE];
        if live(i0, j0) || live(i1, j0) || live(i0, j1) || live(i1, j1) {
            sample(dom, &self.c, x, y).0
        } else {
            0.0
        }
    }

    /// [`Field::value_at`] where it may exceed `floor`; elsewhere some value
    /// at most `floor` (zero), known without evaluating the sample. Under
    /// batching the bound is the largest value in the tiles within the
    /// kernel's reach (its taps sum to at most one) plus every deposit
    /// waiting there, so a caller that only compares the value with `floor`
    /// decides exactly as with the value itself.
    pub fn value_if_above(&self, dom: &Domain, x: f64, y: f64, floor: f64) -> f64 {
        let Some(b) = self.batch.as_ref().filter(|b| b.age > 0) else {
            return self.value_at(dom, x, y);
        };
        let ([i0, j0, i1, j1], _, _) = stencil_of(dom, x, y);
        let (nx, ny, tx) = (dom.nx, dom.ny, dom.tiles_x);
        // One site further for the deposits' second sites.
        let h = b.kernels[b.age - 1].h + 1;
        let (ta, tb) = (i0.saturating_sub(h) / TILE, (i1 + h).min(nx - 1) / TILE);
        let (ua, ub) = (j0.saturating_sub(h) / TILE, (j1 + h).min(ny - 1) / TILE);
        let mut bound = 0.0f64;
        let mut waiting = 0.0f64;
        for u in ua..=ub {
            for t in ta..=tb {
                bound = bound.max(b.tile_max[u * tx + t] as f64);
                waiting += b.by_tile[u * tx + t].iter().map(|&e| b.pending[e as usize].amount as f64).sum::<f64>();
            }
        }
        // Rounding in the sums stays far inside this margin.
        if (bound + waiting) * (1.0 + 1e-4) <= floor {
            0.0
        } else {
            self.value_at(dom, x, y)
        }
    }

    /// The bilinear sample of the field now (see the free [`sample`]): its
    /// value and gradient per site at lattice position (x, y). With batched
    /// propagation the four sites are evaluated at the current age.
    pub fn sample(&self, dom: &Domain, x: f64, y: f64) -> (f64, [f64; 2]) {
        self.sample_with(dom, x, y, |b, st| self.plane_now(dom, b, b.age, st))
    }

    /// [`Field::sample`] for a reader that keeps `cache` (see [`ReadCache`]):
    /// the same values, the plane's part of a batched read taken from the
    /// cache when the reader is on the sites of its last read of this
    /// round.
    pub fn sample_cached(&self, dom: &Domain, x: f64, y: f64, cache: &mut ReadCache) -> (f64, [f64; 2]) {
        self.sample_with(dom, x, y, |b, st| {
            if b.age > CACHED_AGES {
                return self.plane_now(dom, b, b.age, st);
            }
            if !cache.holds(b, st) {
                *cache = ReadCache { round: b.round, sites: st, ..ReadCache::default() };
                for a in b.age..b.kernels.len().min(CACHED_AGES + 1) {
                    cache.plane[a - 1] = self.plane_now(dom, b, a, st);
                    cache.valid |= 1 << a;
                }
            }
            cache.plane[b.age - 1]
        })
    }

    /// [`Field::sample`] with the plane's part of a batched read at age
    /// >= 1 given by `plane(batch, sites)`.
    fn sample_with(&self, dom: &Domain, x: f64, y: f64, plane: impl FnOnce(&Batch, [usize; 4]) -> [f32; 4]) -> (f64, [f64; 2]) {
        match &self.batch {
            Some(b) if b.age > 0 || !b.pending.is_empty() => {
                let (st, fx, fy) = stencil_of(dom, x, y);
                let plane = (b.age > 0).then(|| plane(b, st));
                interpolate(dom, st, fx, fy, self.block_with(dom, b, st, plane))
            }
            _ => sample(dom, &self.c, x, y),
        }
    }

    /// [`Field::prefetch_sample`] for [`Field::sample_cached`]: nothing
    /// when the plane's part is in the cache.
    #[inline]
    pub fn prefetch_sample_cached(&self, dom: &Domain, x: f64, y: f64, cache: &ReadCache) {
        if let Some(b) = self.batch.as_ref().filter(|b| b.age > 0) {
            if cache.holds(b, stencil_of(dom, x, y).0) {
                return;
            }
        }
        self.prefetch_sample(dom, x, y);
    }

    /// [`prefetch`] for [`Field::value_at`] and [`Field::sample`]: only
    /// where it will read the plane directly.
    #[inline]
    pub fn prefetch_value(&self, dom: &Domain, x: f64, y: f64) {
        if self.batch.as_ref().is_some_and(|b| b.age > 0) {
            return;
        }
        let ([i0, j0, _, _], _, _) = stencil_of(dom, x, y);
        if self.active[(j0 / TILE) * dom.tiles_x + i0 / TILE] {
            prefetch(dom, &self.c, x, y);
        }
    }

    /// [`Field::prefetch_value`] for a read of [`Field::sample`] that will
    /// happen: under batching, the rows of the window it will sum. (Somata
    /// do not use it: most of their batched reads are spared by
    /// [`Field::value_if_above`].)
    #[inline]
    pub fn prefetch_sample(&self, dom: &Domain, x: f64, y: f64) {
        let Some(b) = self.batch.as_ref().filter(|b| b.age > 0) else {
            return self.prefetch_value(dom, x, y);
        };
        #[cfg(target_arch = "x86_64")]
        {
            let ([i0, j0, i1, j1], _, _) = stencil_of(dom, x, y);
            let h = b.kernels[b.age - 1].h;
            let (lo, hi) = (i0.saturating_sub(h), (i1 + h).min(dom.nx - 1));
            for j in j0.saturating_sub(h)..=(j1 + h).min(dom.ny - 1) {
                let row = dom.idx(0, j);
                let mut k = row + lo;
                while k <= row + hi {
                    // SAFETY: the index is inside `c`; a prefetch never
                    // faults and has no effect the program can observe.
                    unsafe { std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T1 }>(self.c.as_ptr().add(k).cast::<i8>()) };
                    k += 16;
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (b, dom, x, y);
    }

    /// Whether any tile is active (or a batched deposit is waiting).
    pub fn any_active(&self) -> bool {
        self.active.iter().any(|&a| a) || self.batch.as_ref().is_some_and(|b| !b.pending.is_empty())
    }

    /// The plane `c` propagated by `age` (>= 1) ticks at the four sites
    /// (separable: the window's column sums, then one dot product per
    /// site; zero where the window reaches no active tile).
    fn plane_now(&self, dom: &Domain, b: &Batch, age: usize, [i0, j0, i1, j1]: [usize; 4]) -> [f32; 4] {
        let (nx, ny, tx) = (dom.nx, dom.ny, dom.tiles_x);
        let k = &b.kernels[age - 1];
        let (h, g, gv) = (k.h, &b.full[age - 1].0, &b.full[age - 1].1);
        let (lo_i, hi_i) = (i0 as isize - h as isize, i1 + h);
        let (lo_j, hi_j) = (j0 as isize - h as isize, j1 + h);
        // Tiles the window reaches (mirror images fold it onto itself).
        let (ta, tb) = (lo_i.max(0) as usize / TILE, hi_i.min(nx - 1) / TILE);
        let (ua, ub) = (lo_j.max(0) as usize / TILE, hi_j.min(ny - 1) / TILE);
        if (ua..=ub).any(|u| (ta..=tb).any(|t| self.active[u * tx + t])) {
            let win = Window { lo_i, lo_j, di: i1 - i0, dj: j1 - j0, nx, ny };
            window_sums(dom, &self.c, &win, g, gv)
        } else {
            [0.0; 4]
        }
    }

    /// The values now at sites `(i0, j0), (i1, j0), (i0, j1), (i1, j1)`
    /// under batching: the plane's part `plane`, the plane propagated by
    /// `b.age` ticks on just these sites (`None` at age 0, where the sites
    /// are read directly), plus the waiting deposits, each propagated by
    /// its own age.
    fn block_with(&self, dom: &Domain, b: &Batch, [i0, j0, i1, j1]: [usize; 4], plane: Option<[f32; 4]>) -> [f64; 4] {
        let (nx, ny, tx) = (dom.nx, dom.ny, dom.tiles_x);
        let corners = [(i0, j0), (i1, j0), (i0, j1), (i1, j1)];
        let mut out = match plane {
            None => corners.map(|(i, j)| self.c[dom.idx(i, j)] as f64),
            Some(v) => v.map(|v| v as f64),
        };
        // Waiting deposits in the tiles within reach of the block (one site
        // further for their second sites).
        let reach = b.kernels[b.age.max(1) - 1].h + 1;
        let (ta, tb) = (i0.saturating_sub(reach) / TILE, (i1 + reach).min(nx - 1) / TILE);
        let (ua, ub) = (j0.saturating_sub(reach) / TILE, (j1 + reach).min(ny - 1) / TILE);
        for u in ua..=ub {
            for t in ta..=tb {
                for &e in &b.by_tile[u * tx + t] {
                    let d = b.pending[e as usize];
                    let a = b.age - d.age;
                    let (gx, gy): (&[f32], &[f32]) = if a == 0 { (&[], &[]) } else { (&b.kernels[a - 1].gx, &b.kernels[a - 1].gy) };
                    let px = [Deposit::profile(a, gx, i0, d.i, d.wx, nx), Deposit::profile(a, gx, i1, d.i, d.wx, nx)];
                    let py = [Deposit::profile(a, gy, j0, d.j, d.wy, ny), Deposit::profile(a, gy, j1, d.j, d.wy, ny)];
                    for (q, (x, y)) in [(0, 0), (1, 0), (0, 1), (1, 1)].into_iter().enumerate() {
                        out[q] += (d.amount * px[x] * py[y]) as f64;
                    }
                }
            }
        }
        out
    }

    /// Stamp the waiting deposits into the just-propagated plane, each with
    /// the kernel of the ticks it has waited, and restart the batch.
    fn stamp_pending(&mut self, dom: &Domain) {
        let Some(b) = self.batch.as_mut() else { return };
        let (nx, ny, tx, stride) = (dom.nx, dom.ny, dom.tiles_x, dom.stride);
        let every = b.kernels.len();
        let kernel = |d: &Deposit| &b.kernels[every - d.age - 1];
        // The bands of TILE rows each deposit's rows reach, mirror images
        // included, in pending order. Each band then adds its rows of its
        // deposits in that order, so every site receives its contributions
        // in the order of one pass over the deposits, whichever thread
        // takes the band (stamping was a serial 4% of a 10,000-soma run).
        let bands = ny.div_ceil(TILE);
        let mut in_band: Vec<Vec<u32>> = vec![Vec::new(); bands];
        for (e, d) in b.pending.iter().enumerate() {
            let h = kernel(d).h as isize;
            for y in d.j[0] as isize - h..=(d.j[1] as isize + h) {
                let list = &mut in_band[tick::reflect(y, ny) / TILE];
                if list.last() != Some(&(e as u32)) {
                    list.push(e as u32);
                }
            }
        }
        // Each deposit's column and row profiles over its window (before
        // mirroring: i[0] - h ..= i[1] + h), once: a deposit reaches two
        // or three bands, which had each computed them again.
        let mut flat: Vec<f32> = Vec::new();
        let mut at: Vec<(usize, usize, usize)> = Vec::with_capacity(b.pending.len());
        for d in &b.pending {
            let k = kernel(d);
            let h = k.h;
            let mut profile = |g: &[f32], s: [usize; 2], w: [f32; 2]| {
                let span = s[1] - s[0] + 2 * h + 1;
                flat.extend((0..span).map(|m| {
                    let tap = |c: usize| if m >= c && m - c <= 2 * h { g[(m - c).abs_diff(h)] } else { 0.0 };
                    w[0] * tap(0) + w[1] * tap(s[1] - s[0])
                }));
                span
            };
            let sx = profile(&k.gx, d.i, d.wx);
            let sy = profile(&k.gy, d.j, d.wy);
            at.push((flat.len() - sx - sy, sx, sy));
        }
        let (pending, in_band, flat, at) = (&b.pending, &in_band, &flat, &at);
        let work = |(u, band): (usize, &mut [f32])| {
            let rows = u * TILE..((u + 1) * TILE).min(ny);
            for &e in &in_band[u] {
                let d = &pending[e as usize];
                let h = kernel(d).h;
                let (start, sx, sy) = at[e as usize];
                let (px, py) = flat[start..start + sx + sy].split_at(sx);
                let (lo_i, lo_j) = (d.i[0] as isize - h as isize, d.j[0] as isize - h as isize);
                let inside = lo_i >= 0 && lo_i as usize + px.len() <= nx;
                for (r, &wy) in py.iter().enumerate() {
                    let j = tick::reflect(lo_j + r as isize, ny);
                    if !rows.contains(&j) {
                        continue;
                    }
                    // Site (i, j) of the padded plane, in this band.
                    let row = (j - rows.start) * stride + 1;
                    let wy = d.amount * wy;
                    if inside {
                        let dst = &mut band[row + lo_i as usize..][..px.len()];
                        for (c, &g) in dst.iter_mut().zip(px) {
                            *c += wy * g;
                        }
                    } else {
                        for (m, &g) in px.iter().enumerate() {
                            band[row + tick::reflect(lo_i + m as isize, nx)] += wy * g;
                        }
                    }
                }
            }
        };
        let body = &mut self.c[stride..stride + ny * stride];
        if nx * ny >= 250_000 {
            body.par_chunks_mut(TILE * stride).enumerate().for_each(work);
        } else {
            body.chunks_mut(TILE * stride).enumerate().for_each(work);
        }
        for d in &b.pending {
            let k = kernel(d);
            let h = k.h;
            let (ta, tb) = (d.i[0].saturating_sub(h) / TILE, (d.i[1] + h).min(nx - 1) / TILE);
            let (ua, ub) = (d.j[0].saturating_sub(h) / TILE, (d.j[1] + h).min(ny - 1) / TILE);
            // No site receives more than the deposit times the central tap
            // per axis, twice that where one mirror image folds onto it,
            // and never more than all the taps (windows wider than the
            // lattice fold more than once).
            let fold = |g0: f32, n: usize| if 2 * h + 2 <= n { (2.0 * g0).min(1.0) } else { 1.0 };
            let peak = d.amount * fold(k.gx[0], nx) * fold(k.gy[0], ny);
            for u in ua..=ub {
                self.active[u * tx + ta..=u * tx + tb].fill(true);
                for m in &mut b.tile_max[u * tx + ta..=u * tx + tb] {
                    *m += peak;
                }
            }
        }
        b.pending.clear();
        for &t in &b.touched {
            b.by_tile[t].clear();
        }
        b.touched.clear();
        b.age = 0;
        b.round += 1;
    }

    /// Value at site (i, j).
    #[inline]
    pub fn at(&self, dom: &Domain, i: usize, j: usize) -> f32 {
        self.c[dom.idx(i, j)]
    }

    /// One explicit Euler step on the active tiles and their neighbours.
    ///
    /// With `recount`, tile activity is re-measured (a tile stays active while
    /// a value exceeds the cutoff; an inactive tile is zeroed). Without it the
    /// active set is kept, so the same tiles are stepped again: callers
    /// recount once per walker tick, when deposits may have changed it. In
    /// between, a spreading front moves about one site a step, well inside
    /// the one-tile (32-site) margin stepped around the active tiles.
    pub fn step(&mut self, dom: &Domain, recount: bool) {
        let (tx, ty) = (dom.tiles_x, dom.tiles_y);
        // Tiles to update: active ones dilated by one tile.
        let Some(todo) = dilate(&self.active, tx, ty, 1, 1) else { return };
        let stride = dom.stride;
        let (c, r, cc, cutoff) = (&self.c, self.r, &self.cc, self.cutoff);
        let rows_per_band = TILE * stride;
        // Each band of TILE rows is a disjoint slice of `next`, so bands run in
        // parallel on large lattices and the result never depends on the
        // thread count.
        let first = stride; // skip the top ghost row
        let body = &mut self.next[first..first + dom.ny * stride];
        let work = |(t, band): (usize, &mut [f32])| -> (u64, Vec<(usize, bool)>) {
            let mut n = 0u64;
            let mut flags = Vec::new();
            let j0 = t * TILE + 1;
            let j1 = ((t + 1) * TILE).min(dom.ny) + 1;
            let mut s = 0;
            while s < tx {
                if !todo[t * tx + s] {
                    s += 1;
                    continue;
                }
                // A run of consecutive tiles to update: rows are processed
                // across the whole run so inner loops are long and vectorise.
                let s0 = s;
                while s < tx && todo[t * tx + s] {
                    s += 1;
                }
                let mut above = vec![0u32; s - s0];
                let i0 = s0 * TILE + 1;
                let i1 = (s * TILE).min(dom.nx) + 1;
                let span = |row: usize| row + i0 - 1..row + i1 + 1;
                let mut j = j0;
                while j < j1 {
                    let row = j * stride;
                    let o = (j - j0) * stride;
                    if j + 1 < j1 {
                        // Two rows at once share the loads of their middle rows.
                        let (out0, out1) = band[o..o + 2 * stride].split_at_mut(stride);
                        row_pair_kernel(
                            [&c[span(row - stride)], &c[span(row)], &c[span(row + stride)], &c[span(row + 2 * stride)]],
                            [&cc[row + i0..row + i1], &cc[row + stride + i0..row + stride + i1]],
                            [&mut out0[i0..i1], &mut out1[i0..i1]],
                            r,
                            cutoff,
                            &mut above,
                            recount,
                        );
                        j += 2;
                    } else {
                        let out = &mut band[o..o + stride];
                        row_kernel(&c[span(row - stride)], &c[span(row)], &c[span(row + stride)], &cc[row + i0..row + i1], &mut out[i0..i1], r, cutoff, &mut above, recount);
                        j += 1;
                    }
                }
                for (q, tile) in (s0..s).enumerate() {
                    let w = ((tile + 1) * TILE).min(dom.nx) - tile * TILE;
                    n += (w * (j1 - j0)) as u64;
                    if recount {
                        flags.push((t * tx + tile, above[q] > 0));
                    }
                }
            }
            (n, flags)
        };
        let results: Vec<(u64, Vec<(usize, bool)>)> = if dom.nx * dom.ny >= 250_000 {
            body.par_chunks_mut(rows_per_band).enumerate().map(work).collect()
        } else {
            body.chunks_mut(rows_per_band).enumerate().map(work).collect()
        };
        // Barrier cells received a stencil sum; they hold no chemical.
        for &k in &self.closed {
            self.next[k] = 0.0;
        }
        self.finish(dom, results, false);
    }

    /// Swap in the new values and apply the recounted tile activity: an
    /// inactive tile is zero in both buffers, so every tile outside the
    /// active set is exactly zero whichever buffer is current. With
    /// `zeroed` the caller has zeroed the tiles that went off already (the
    /// propagator, band by band); the explicit step cannot, since its bands
    /// read the current plane's rows across their edges while they run.
    fn finish(&mut self, dom: &Domain, results: Vec<(u64, Vec<(usize, bool)>)>, zeroed: bool) {
        let tx = dom.tiles_x;
        std::mem::swap(&mut self.c, &mut self.next);
        for (n, flags) in results {
            self.updates += n;
            for (tile, on) in flags {
                self.active[tile] = on;
                if !on && !zeroed {
                    // Values below the cutoff are dropped in both buffers so an
                    // inactive tile is exactly zero whichever buffer is current.
                    let (s, t) = (tile % tx, tile / tx);
                    for j in t * TILE..((t + 1) * TILE).min(dom.ny) {
                        let a = dom.idx(s * TILE, j);
                        let b = dom.idx(((s + 1) * TILE).min(dom.nx) - 1, j) + 1;
                        self.c[a..b].fill(0.0);
                        self.next[a..b].fill(0.0);
                    }
                }
            }
        }
    }

    /// One tick of the exact propagator (see [`super::tick`]) on the active
    /// tiles and every tile within the kernel's reach of them; activity is
    /// recounted.
    fn propagate(&mut self, dom: &Domain) {
        let Some(k) = self.tick.as_ref() else { return };
        let (tx, ty) = (dom.tiles_x, dom.tiles_y);
        let m = k.h.div_ceil(TILE);
        let Some(hx) = dilate(&self.active, tx, ty, m, 0) else { return };
        let todo = dilate(&self.active, tx, ty, m, m).expect("there are active tiles");
        let (stride, nx, ny, h) = (dom.stride, dom.nx, dom.ny, k.h);
        let parallel = nx * ny >= 250_000;
        let band_len = TILE * stride;
        let ts = self.tmp.stride;
        // tmp must be zero outside this tick's horizontal pass: clear what
        // the last one wrote and this one will not overwrite.
        for (tile, (&was, &now)) in self.tmp_tiles.iter().zip(&hx).enumerate() {
            if was && !now {
                let (i0, t) = ((tile % tx) * TILE, tile / tx);
                let i1 = (i0 + TILE).min(nx);
                for j in t * TILE..((t + 1) * TILE).min(ny) {
                    self.tmp.as_mut_slice()[j * ts + i0..j * ts + i1].fill(0.0);
                }
            }
        }
        // Horizontal pass, c -> tmp, on the active tiles widened along x
        // (elsewhere the result is zero, and so is tmp).
        {
            let (c, gx) = (&self.c, &k.gx);
            let body = self.tmp.as_mut_slice();
            let work = |scratch: &mut Vec<f32>, (t, band): (usize, &mut [f32])| {
                let mut ext = Vec::new();
                let (j0, j1) = (t * TILE, ((t + 1) * TILE).min(ny));
                for (s0, s1) in runs(&hx[t * tx..(t + 1) * tx]) {
                    let (i0, i1) = (s0 * TILE, (s1 * TILE).min(nx));
                    // Outputs in [a, b) read the row in place; those whose
                    // taps reach past an edge read a copy with the mirror
                    // images, at least a vector wide (copying whole rows
                    // cost 10% of a 2000 x 2000 run, in memmove). Rows up
                    // to COPY_ROWS_UP_TO sites are copied whole: then the
                    // copy is cheap and one unbroken run of register-blocked
                    // chunks is faster (see the constant).
                    let e = h.max(tick::LANES);
                    let (a, b) = if nx <= COPY_ROWS_UP_TO {
                        (i1, i1)
                    } else {
                        let a = if i0 < h { (i0 + e).min(i1) } else { i0 };
                        (a, if i1 + h > nx { i1.saturating_sub(e).max(a) } else { i1 })
                    };
                    // The copies: [p - h, q + h) for (p, q) = (i0, a) and
                    // (b, i1), as the mirrored sites before the row, the
                    // part inside it (copied as a block), the mirrored
                    // sites after it.
                    let copy_of = |p: usize, q: usize| {
                        if q <= p {
                            return (p, q, Vec::new(), 0..0, Vec::new());
                        }
                        let (lo, hi) = (p as isize - h as isize, (q + h) as isize);
                        let before: Vec<usize> = (lo..0).map(|i| tick::reflect(i, nx)).collect();
                        let after: Vec<usize> = (nx as isize..hi).map(|i| tick::reflect(i, nx)).collect();
                        (p, q, before, lo.max(0) as usize..hi.min(nx as isize) as usize, after)
                    };
                    let copies = [copy_of(i0, a), copy_of(b, i1)];
                    // Sixteen rows, then eight, at a time where the CPU
                    // gains by it (see tick::hpass16 and tick::hpass8),
                    // reading the plane in place with the mirror images;
                    // the rest row by row.
                    let mut j = j0;
                    while j + 16 <= j1 && i1 - i0 >= 8 {
                        let rows: [&[f32]; 16] = std::array::from_fn(|r| &c[dom.idx(0, j + r)..dom.idx(0, j + r) + nx]);
                        let mut rest = &mut band[(j - j0) * ts..];
                        let outs: [&mut [f32]; 16] = std::array::from_fn(|_| {
                            let (row, tail) = std::mem::take(&mut rest).split_at_mut(ts);
                            rest = tail;
                            &mut row[i0..i1]
                        });
                        if !tick::hpass16(rows, i0, outs, gx, scratch) {
                            break;
                        }
                        j += 16;
                    }
                    while j + 8 <= j1 && i1 - i0 >= 8 {
                        let rows: [&[f32]; 8] = std::array::from_fn(|r| &c[dom.idx(0, j + r)..dom.idx(0, j + r) + nx]);
                        let mut rest = &mut band[(j - j0) * ts..];
                        let outs: [&mut [f32]; 8] = std::array::from_fn(|_| {
                            let (row, tail) = std::mem::take(&mut rest).split_at_mut(ts);
                            rest = tail;
                            &mut row[i0..i1]
                        });
                        if !tick::hpass8(rows, i0, outs, gx, scratch) {
                            break;
                        }
                        j += 8;
                    }
                    for j in j..j1 {
                        let row = &c[dom.idx(0, j)..dom.idx(0, j) + nx];
                        let o = (j - j0) * ts;
                        if b > a {
                            tick::hpass(&row[a - h..b + h], &mut band[o + a..o + b], gx);
                        }
                        for (p, q, before, inside, after) in &copies {
                            if q > p {
                                ext.clear();
                                ext.extend(before.iter().map(|&i| row[i]));
                                ext.extend_from_slice(&row[inside.clone()]);
                                ext.extend(after.iter().map(|&i| row[i]));
                                tick::hpass(&ext, &mut band[o + p..o + q], gx);
                            }
                        }
                    }
                }
            };
            if parallel {
                body.par_chunks_mut(TILE * ts).enumerate().for_each_init(Vec::new, work);
            } else {
                let scratch = &mut self.hscratch;
                body.chunks_mut(TILE * ts).enumerate().for_each(|band| work(scratch, band));
            }
        }
        // Vertical pass with the decay, tmp -> next, on the dilated tiles.
        let results: Vec<(u64, Vec<(usize, bool)>, Vec<f32>)> = {
            let (tmp, gy, cutoff) = (self.tmp.as_slice(), &k.gy, self.cutoff);
            // Row j - h + d of the extended plane is row mirror[j + d] of tmp.
            let mirror: Vec<usize> = (0..ny + 2 * h).map(|j| tick::reflect(j as isize - h as isize, ny)).collect();
            let mirror = &mirror;
            let body = &mut self.next[stride..stride + ny * stride];
            // The current plane's rows of each band, to zero there the tiles
            // that go off (the horizontal pass has read it): both buffers
            // hold exactly zero on inactive tiles, whichever is current
            // (this was a serial 1% of a 10,000-soma run).
            let old = &mut self.c[stride..stride + ny * stride];
            let work = |(t, (band, old)): (usize, (&mut [f32], &mut [f32]))| -> (u64, Vec<(usize, bool)>, Vec<f32>) {
                let (mut n, mut flags, mut maxima) = (0u64, Vec::new(), Vec::new());
                let (j0, j1) = (t * TILE, ((t + 1) * TILE).min(ny));
                let mut rows: Vec<&[f32]> = Vec::with_capacity(2 * h + 1);
                let mut offs: Vec<usize> = Vec::with_capacity(2 * h + 4);
                for (s0, s1) in runs(&todo[t * tx..(t + 1) * tx]) {
                    let (i0, i1) = (s0 * TILE, (s1 * TILE).min(nx));
                    // Running maxima per column of the run, over the band's rows.
                    let mut colmax = vec![f32::NEG_INFINITY; i1 - i0];
                    // Four rows at a time (they share their loads), then the rest.
                    let mut j = j0;
                    while j + 4 <= j1 {
                        let rows_at = if j >= h && j + 3 + h < ny {
                            tick::Rows::Affine { first: (j - h) * ts + i0, stride: ts }
                        } else {
                            offs.clear();
                            offs.extend(mirror[j..j + 2 * h + 4].iter().map(|&r| r * ts + i0));
                            tick::Rows::Table(&offs)
                        };
                        let o = (j - j0) * stride + 1;
                        let (r0, rest) = band[o + i0..].split_at_mut(stride);
                        let (r1, rest) = rest.split_at_mut(stride);
                        let (r2, r3) = rest.split_at_mut(stride);
                        let n = i1 - i0;
                        let outs = [&mut r0[..n], &mut r1[..n], &mut r2[..n], &mut r3[..n]];
                        tick::vpass4(tmp, rows_at, n, outs, gy, Some(&mut colmax));
                        j += 4;
                    }
                    for j in j..j1 {
                        rows.clear();
                        rows.extend(mirror[j..=j + 2 * h].iter().map(|&r| &tmp[r * ts + i0..r * ts + i1]));
                        let o = (j - j0) * stride + 1;
                        tick::vpass(&rows, &mut band[o + i0..o + i1], gy, Some(&mut colmax));
                    }
                    for (q, tile) in (s0..s1).enumerate() {
                        let w = ((tile + 1) * TILE).min(nx) - tile * TILE;
                        n += (w * (j1 - j0)) as u64;
                        let max = colmax[q * TILE..q * TILE + w].iter().fold(f32::NEG_INFINITY, |a, &m| a.max(m));
                        flags.push((t * tx + tile, max > cutoff));
                        maxima.push(max);
                        if !(max > cutoff) {
                            for r in 0..j1 - j0 {
                                let o = r * stride + 1 + tile * TILE;
                                band[o..o + w].fill(0.0);
                                old[o..o + w].fill(0.0);
                            }
                        }
                    }
                }
                (n, flags, maxima)
            };
            if parallel {
                body.par_chunks_mut(band_len).zip(old.par_chunks_mut(band_len)).enumerate().map(work).collect()
            } else {
                body.chunks_mut(band_len).zip(old.chunks_mut(band_len)).enumerate().map(work).collect()
            }
        };
        self.tmp_tiles = hx;
        if let Some(b) = self.batch.as_mut() {
            // Tiles outside this pass hold zero.
            b.tile_max.fill(0.0);
            for (_, flags, maxima) in &results {
                for (&(tile, on), &m) in flags.iter().zip(maxima) {
                    b.tile_max[tile] = if on { m.max(0.0) } else { 0.0 };
                }
            }
        }
        self.finish(dom, results.into_iter().map(|(n, flags, _)| (n, flags)).collect(), true);
    }
}

/// Lattices up to this wide have their rows copied whole, with the mirror
/// images, for the horizontal pass; wider ones are read in place and only
/// their ends copied. Measured (a loop of ticks with every tile active,
/// one core, quiet machine): at 200 sites copying is 1.1-1.2x faster
/// (6,350-6,950 vs 5,680-5,710 M site-updates/s equivalent), at 400 the
/// two are within noise, at 1,000 reading in place is 1.25x faster than
/// copying (5,880-5,900 vs 4,590-4,740).
const COPY_ROWS_UP_TO: usize = 400;

/// `active` dilated by `mx` tiles along x and `my` along y; `None` if no
/// tile is active.
fn dilate(active: &[bool], tx: usize, ty: usize, mx: usize, my: usize) -> Option<Vec<bool>> {
    let mut out = vec![false; tx * ty];
    let mut any = false;
    for t in 0..ty {
        for s in 0..tx {
            if active[t * tx + s] {
                any = true;
                for u in t.saturating_sub(my)..=(t + my).min(ty - 1) {
                    out[u * tx + s.saturating_sub(mx)..=u * tx + (s + mx).min(tx - 1)].fill(true);
                }
            }
        }
    }
    any.then_some(out)
}

/// The maximal runs `(start, end)` of `true` in `flags`.
fn runs(flags: &[bool]) -> impl Iterator<Item = (usize, usize)> + '_ {
    let mut s = 0;
    std::iter::from_fn(move || {
        while s < flags.len() && !flags[s] {
            s += 1;
        }
        if s >= flags.len() {
            return None;
        }
        let s0 = s;
        while s < flags.len() && flags[s] {
            s += 1;
        }
        Some((s0, s))
    })
}

/// One row of the stencil over a run of tiles: `out[x] = cc[x] mid[x+1] +
/// r (edges + corners)` with `up`, `mid`, `dn` the rows above, at and below,
/// one cell wider on each side. With `count`, adds to `above[q]` how many
/// outputs of the run's tile `q` exceed `cutoff`.
///
/// Every path (AVX-512, AVX2, scalar) does the same IEEE single-precision
/// operations in the same order, with no FMA contraction, so every output
/// byte is the same on any x86-64 whatever vector width it runs at.
#[allow(clippy::too_many_arguments)]
fn row_kernel(up: &[f32], mid: &[f32], dn: &[f32], cc: &[f32], out: &mut [f32], r: f32, cutoff: f32, above: &mut [u32], count: bool) {
    let n = out.len();
    assert!(up.len() == n + 2 && mid.len() == n + 2 && dn.len() == n + 2 && cc.len() == n);
    assert!(!count || above.len() >= n.div_ceil(TILE));
    let (we, wc) = (r * W_EDGE, r * W_CORNER);
    #[cfg(target_arch = "x86_64")]
    {
        let done = if crate::simd::avx512f() {
            // SAFETY: the CPU supports AVX-512F (checked above); the slice
            // lengths were checked above, and the kernel reads and writes only
            // within them.
            unsafe { simd::row_avx512(up, mid, dn, cc, out, we, wc, cutoff, above, count) }
        } else if crate::simd::avx2() {
            // SAFETY: as above, for AVX2.
            unsafe { simd::row_avx2(up, mid, dn, cc, out, we, wc, cutoff, above, count) }
        } else {
            0
        };
        row_scalar(up, mid, dn, cc, out, we, wc, cutoff, above, count, done);
    }
    #[cfg(not(target_arch = "x86_64"))]
    row_scalar(up, mid, dn, cc, out, we, wc, cutoff, above, count, 0);
}

/// [`row_kernel`] on two consecutive rows: `rows` are the four input rows
/// (above, first, second, below), each one cell wider on each side.
#[allow(clippy::too_many_arguments)]
fn row_pair_kernel(rows: [&[f32]; 4], cc: [&[f32]; 2], out: [&mut [f32]; 2], r: f32, cutoff: f32, above: &mut [u32], count: bool) {
    let [out0, out1] = out;
    let n = out0.len();
    #[cfg(target_arch = "x86_64")]
    {
        assert!(rows.iter().all(|q| q.len() == n + 2) && cc.iter().all(|q| q.len() == n) && out1.len() == n);
        assert!(!count || above.len() >= n.div_ceil(TILE));
        if crate::simd::avx512f() {
            // SAFETY: the CPU supports AVX-512F (checked above); the slice
            // lengths were checked above, and the kernel reads and writes only
            // within them.
            unsafe { simd::pair_avx512(rows, cc, [out0, out1], r * W_EDGE, r * W_CORNER, cutoff, above, count) };
            return;
        }
    }
    row_kernel(rows[0], rows[1], rows[2], cc[0], out0, r, cutoff, above, count);
    row_kernel(rows[1], rows[2], rows[3], cc[1], out1, r, cutoff, above, count);
}

/// The stencil on outputs `from..`: the reference arithmetic the vector
/// paths reproduce lane by lane, and their remainder loop.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn row_scalar(up: &[f32], mid: &[f32], dn: &[f32], cc: &[f32], out: &mut [f32], we: f32, wc: f32, cutoff: f32, above: &mut [u32], count: bool, from: usize) {
    for x in from..out.len() {
        let e = mid[x] + mid[x + 2] + up[x + 1] + dn[x + 1];
        let k = up[x] + up[x + 2] + dn[x] + dn[x + 2];
        let v = cc[x] * mid[x + 1] + we * e + wc * k;
        out[x] = v;
        if count && v > cutoff {
            above[x / TILE] += 1;
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod simd {
    use super::TILE;
    use std::arch::x86_64::*;

    /// AVX-512 body of [`super::row_kernel`] in 16-lane chunks, the last one
    /// masked; returns how many outputs it wrote (all of them). Chunks never
    /// straddle a tile (TILE is a multiple of 16).
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn row_avx512(up: &[f32], mid: &[f32], dn: &[f32], cc: &[f32], out: &mut [f32], we: f32, wc: f32, cutoff: f32, above: &mut [u32], count: bool) -> usize {
        let n = out.len();
        let (pu, pm, pd, pc, po) = (up.as_ptr(), mid.as_ptr(), dn.as_ptr(), cc.as_ptr(), out.as_mut_ptr());
        let (vwe, vwc, vcut) = (_mm512_set1_ps(we), _mm512_set1_ps(wc), _mm512_set1_ps(cutoff));
        let mut x = 0;
        while x < n {
            // The last chunk is masked: lanes past the row's end are neither
            // read nor written.
            let lanes: __mmask16 = if n - x >= 16 { 0xFFFF } else { (1u16 << (n - x)) - 1 };
            // SAFETY (all loads and the store): lanes cover x..min(x + 16, n),
            // and the neighbour rows are n + 2 long, so offsets up to x + 2
            // stay inside them.
            let ld = |p: *const f32| _mm512_maskz_loadu_ps(lanes, p);
            let e = _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(ld(pm.add(x)), ld(pm.add(x + 2))), ld(pu.add(x + 1))), ld(pd.add(x + 1)));
            let k = _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(ld(pu.add(x)), ld(pu.add(x + 2))), ld(pd.add(x))), ld(pd.add(x + 2)));
            let v = _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(ld(pc.add(x)), ld(pm.add(x + 1))), _mm512_mul_ps(vwe, e)), _mm512_mul_ps(vwc, k));
            _mm512_mask_storeu_ps(po.add(x), lanes, v);
            if count {
                let m = _mm512_mask_cmp_ps_mask::<_CMP_GT_OQ>(lanes, v, vcut);
                above[x / TILE] += m.count_ones();
            }
            x += 16;
        }
        n
    }

    /// AVX-512 body of [`super::row_pair_kernel`]: per output the same
    /// operations as [`row_avx512`], with each input row loaded once for
    /// both outputs.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn pair_avx512(rows: [&[f32]; 4], cc: [&[f32]; 2], out: [&mut [f32]; 2], we: f32, wc: f32, cutoff: f32, above: &mut [u32], count: bool) {
        let n = out[0].len();
        let [p0, p1, p2, p3] = rows.map(|q| q.as_ptr());
        let (c0, c1) = (cc[0].as_ptr(), cc[1].as_ptr());
        let [o0, o1] = out.map(|q| q.as_mut_ptr());
        let (vwe, vwc, vcut) = (_mm512_set1_ps(we), _mm512_set1_ps(wc), _mm512_set1_ps(cutoff));
        let mut x = 0;
        while x < n {
            let lanes: __mmask16 = if n - x >= 16 { 0xFFFF } else { (1u16 << (n - x)) - 1 };
            // SAFETY: as in row_avx512.
            let ld = |p: *const f32| _mm512_maskz_loadu_ps(lanes, p);
            let row = |p: *const f32| [ld(p.add(x)), ld(p.add(x + 1)), ld(p.add(x + 2))];
            let (a, b, c, d) = (row(p0), row(p1), row(p2), row(p3));
            let one = |u: [__m512; 3], m: [__m512; 3], dn: [__m512; 3], cc: *const f32| {
                let e = _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(m[0], m[2]), u[1]), dn[1]);
                let k = _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(u[0], u[2]), dn[0]), dn[2]);
                _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(ld(cc.add(x)), m[1]), _mm512_mul_ps(vwe, e)), _mm512_mul_ps(vwc, k))
            };
            let v0 = one(a, b, c, c0);
            let v1 = one(b, c, d, c1);
            _mm512_mask_storeu_ps(o0.add(x), lanes, v0);
            _mm512_mask_storeu_ps(o1.add(x), lanes, v1);
            if count {
                let m0 = _mm512_mask_cmp_ps_mask::<_CMP_GT_OQ>(lanes, v0, vcut);
                let m1 = _mm512_mask_cmp_ps_mask::<_CMP_GT_OQ>(lanes, v1, vcut);
                above[x / TILE] += m0.count_ones() + m1.count_ones();
            }
            x += 16;
        }
    }

    /// AVX2 body of [`super::row_kernel`] over whole 8-lane chunks; returns
    /// how many outputs it wrote (the rest is the scalar remainder).
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn row_avx2(up: &[f32], mid: &[f32], dn: &[f32], cc: &[f32], out: &mut [f32], we: f32, wc: f32, cutoff: f32, above: &mut [u32], count: bool) -> usize {
        let n = out.len();
        let (pu, pm, pd, pc, po) = (up.as_ptr(), mid.as_ptr(), dn.as_ptr(), cc.as_ptr(), out.as_mut_ptr());
        let (vwe, vwc, vcut) = (_mm256_set1_ps(we), _mm256_set1_ps(wc), _mm256_set1_ps(cutoff));
        let mut x = 0;
        while x + 8 <= n {
            // SAFETY: as in row_avx512, with 8 lanes.
            let e = _mm256_add_ps(
                _mm256_add_ps(_mm256_add_ps(_mm256_loadu_ps(pm.add(x)), _mm256_loadu_ps(pm.add(x + 2))), _mm256_loadu_ps(pu.add(x + 1))),
                _mm256_loadu_ps(pd.add(x + 1)),
            );
            let k = _mm256_add_ps(
                _mm256_add_ps(_mm256_add_ps(_mm256_loadu_ps(pu.add(x)), _mm256_loadu_ps(pu.add(x + 2))), _mm256_loadu_ps(pd.add(x))),
                _mm256_loadu_ps(pd.add(x + 2)),
            );
            let v = _mm256_add_ps(
                _mm256_add_ps(_mm256_mul_ps(_mm256_loadu_ps(pc.add(x)), _mm256_loadu_ps(pm.add(x + 1))), _mm256_mul_ps(vwe, e)),
                _mm256_mul_ps(vwc, k),
            );
            _mm256_storeu_ps(po.add(x), v);
            if count {
                let m = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(v, vcut)) as u32;
                above[x / TILE] += m.count_ones();
            }
            x += 8;
        }
        x
    }
}

/// Cloud-in-cell weights of a point at lattice position (x, y) over the up
/// to four open cells around it (renormalised if some are closed; all on the
/// nearest open cell if all four are).
pub fn deposit_weights(dom: &Domain, x: f64, y: f64) -> ([(usize, usize, f64); 4], usize) {
    let gx = (x - 0.5).clamp(0.0, (dom.nx - 1) as f64);
    let gy = (y - 0.5).clamp(0.0, (dom.ny - 1) as f64);
    let i0 = gx.floor() as usize;
    let j0 = gy.floor() as usize;
    let (fx, fy) = (gx - i0 as f64, gy - j0 as f64);
    let i1 = (i0 + 1).min(dom.nx - 1);
    let j1 = (j0 + 1).min(dom.ny - 1);
    let cand = [
        (i0, j0, (1.0 - fx) * (1.0 - fy)),
        (i1, j0, fx * (1.0 - fy)),
        (i0, j1, (1.0 - fx) * fy),
        (i1, j1, fx * fy),
    ];
    let mut out = [(0, 0, 0.0); 4];
    let mut n = 0;
    let mut total = 0.0;
    for (i, j, f) in cand {
        if f > 0.0 && dom.is_open(i, j) {
            // Merge duplicates at the clamped border.
            if let Some(e) = out[..n].iter_mut().find(|e| e.0 == i && e.1 == j) {
                e.2 += f;
            } else {
                out[n] = (i, j, f);
                n += 1;
            }
            total += f;
        }
    }
    if n == 0 || total <= 0.0 {
        let (i, j) = ((x.floor().max(0.0) as usize).min(dom.nx - 1), (y.floor().max(0.0) as usize).min(dom.ny - 1));
        if dom.is_open(i, j) {
            out[0] = (i, j, 1.0);
            return (out, 1);
        }
        return (out, 0);
    }
    for e in &mut out[..n] {
        e.2 /= total;
    }
    (out, n)
}

/// [`steady_state`], remembered per process: the answer depends only on the
/// domain, `d`, `lambda` and the sources, and the units of a plan, a
/// calibration or a validation (spacings, widths, L_c, replicates) share
/// the culture's somata and so its chemo-repellent. The key is compared in
/// full (mask and sources bit for bit), so a hit returns the very bytes the
/// solver would; a few recent lattices of moderate size are kept.
pub fn steady_state_cached(dom: &Domain, d: f64, lambda: f64, sources: &[(f64, f64, f64)]) -> Vec<f32> {
    use std::sync::Mutex;
    type Key = (usize, usize, Vec<u32>, u64, u64, Vec<[u64; 3]>);
    /// Entries kept, and the largest lattice kept (sites): a plan's lattice
    /// is a few hundred thousand sites; huge single runs gain nothing.
    const KEEP: usize = 4;
    const MAX_SITES: usize = 1 << 21;
    static CACHE: Mutex<Vec<(Key, Vec<f32>)>> = Mutex::new(Vec::new());
    if dom.open.len() > MAX_SITES {
        return steady_state(dom, d, lambda, sources);
    }
    let key: Key = (
        dom.nx,
        dom.ny,
        dom.open.iter().map(|v| v.to_bits()).collect(),
        d.to_bits(),
        lambda.to_bits(),
        sources.iter().map(|&(x, y, q)| [x.to_bits(), y.to_bits(), q.to_bits()]).collect(),
    );
    if let Some((_, v)) = CACHE.lock().unwrap_or_else(|e| e.into_inner()).iter().find(|(k, _)| *k == key) {
        return v.clone();
    }
    let v = steady_state(dom, d, lambda, sources);
    let mut cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
    if !cache.iter().any(|(k, _)| *k == key) {
        if cache.len() == KEEP {
            cache.remove(0);
        }
        cache.push((key, v.clone()));
    }
    v
}

/// Steady state of `dC/dt = D lap C - lambda C + S` with the same discrete
/// operator as [`Field::step`], by preconditioned conjugate gradients.
/// `sources` are `(x, y, rate)`: lattice position and amount per second; `d` is D/a0^2 per second.
/// Returns the padded concentration array.
///
/// The preconditioner is two-level and additive, `M = S + P A_c^-1 P^T`: a
/// smoother `S`, a degree-one polynomial in `D^-1 A` times `D^-1` (D the
/// diagonal), plus an exact solve on a coarse lattice of square aggregates
/// (`P` is 1 on the open cells of each block, `A_c = P^T A P`, factored once
/// by banded Cholesky). Plain Jacobi leaves the smooth modes, the ones the
/// screening length lets live longest, to converge at the pace of the
/// condition number (about `(lambda + 8 D / a0^2) / lambda`); the coarse
/// solve removes them and the smoother evens out the rest, which cuts the
/// iterations about four-fold (332 to 78 on R's defaults). Each iteration
/// is two parallel passes over fixed chunks of rows (one block row each):
/// the new direction with its matrix product and `p.Ap`, then the updates of
/// x and r with `r.r`, `r.S r` and the block sums of r (matrix products are
/// recomputed from the rows at hand rather than stored: memory traffic, not
/// arithmetic, is what costs). Every reduction adds per-column partials
/// within a chunk and chunk totals in chunk order, so the result does not
/// depend on the number of threads.
pub fn steady_state(dom: &Domain, d: f64, lambda: f64, sources: &[(f64, f64, f64)]) -> Vec<f32> {
    let n = dom.open.len();
    let mut r = vec![0.0f64; n];
    for &(x, y, q) in sources {
        let (w, m) = deposit_weights(dom, x, y);
        for &(i, j, f) in &w[..m] {
            r[dom.idx(i, j)] += q * f;
        }
    }
    if r.iter().all(|&v| v == 0.0) {
        return vec![0.0; n];
    }
    let cg = Cg::new(dom, d, lambda);
    let coarse = CoarseSolve::new(&cg);
    let mut x = vec![0.0f64; n];
    let mut p = vec![0.0f64; n];
    let mut q = vec![0.0f64; n];
    // With alpha = 0 and p = 0 the update pass leaves x and r alone and
    // only measures r = b.
    let (rr, mut rzf, mut rc) = cg.update(&mut x, &mut r, &p, 0.0);
    let bnorm = rr.sqrt();
    let (ncx, ncy) = (cg.ncx, cg.ncy);
    let mut ec = vec![0.0f64; ncx * ncy];
    let mut ecx = vec![0.0f64; ncy * dom.stride];
    let mut rz_old = 0.0;
    // Stop at a relative residual of 1e-9: the relative error is at most
    // that times the condition number, about (lambda + 8 D / a0^2) / lambda,
    // which is under 2,000 for the default parameters (R and A), so the
    // error stays below f32 resolution; a far smaller lambda loosens this.
    for it in 0..20_000 {
        // r.z, with z = S r + P A_c^-1 P^T r (formed row by row below).
        let mut rz = rzf;
        if let Some(c) = &coarse {
            c.solve(&rc, &mut ec);
            rz += dot(&rc, &ec);
            cg.expand(&ec, &mut ecx);
        }
        let beta = if it == 0 { 0.0 } else { rz / rz_old };
        let pap = cg.direction(&r, &p, &mut q, &ecx, beta);
        std::mem::swap(&mut p, &mut q);
        if pap <= 0.0 {
            break;
        }
        let alpha = rz / pap;
        let (rr, f, c) = cg.update(&mut x, &mut r, &p, alpha);
        if rr.sqrt() <= 1e-9 * bnorm {
            break;
        }
        (rzf, rc, rz_old) = (f, c, rz);
    }
    x.par_iter()
        .zip(&dom.open)
        .map(|(&v, &o)| if o != 0.0 { v.max(0.0) as f32 } else { 0.0 })
        .collect()
}

/// The operator of [`steady_state`] and its two fused passes. Rows are
/// worked in chunks of `bs` (padded rows `1 + J bs ..`), which are also the
/// block rows of the coarse aggregates (`bs` x `bs` sites).
struct Cg<'a> {
    dom: &'a Domain,
    d: f64,
    lambda: f64,
    we: f64,
    wc: f64,
    bs: usize,
    ncx: usize,
    ncy: usize,
    /// The smoother `S = (c0 + c1 D^-1 A) D^-1`.
    c0: f64,
    c1: f64,
    /// `D^-1` per site, rounded to f32 (any fixed positive diagonal makes
    /// an SPD preconditioner; this saves a division per use and the read
    /// of the open mask: 0 marks closed and ghost cells).
    inv: Vec<f32>,
}

impl<'a> Cg<'a> {
    fn new(dom: &'a Domain, d: f64, lambda: f64) -> Self {
        // Aggregates of 16 sites (near the screening length of R), larger
        // on huge lattices so the coarse band stays at most ~128 wide.
        let bs = 16usize.max(dom.nx.max(dom.ny).div_ceil(128));
        // The smoother's polynomial: 1 - t (c0 + c1 t) is the Chebyshev
        // polynomial of degree 2 on [a, b] (t an eigenvalue of D^-1 A, in
        // (0, 2) by Gershgorin), so S A is flat over the upper spectrum
        // the coarse space leaves alone; a + b = 2 keeps S positive definite.
        let (a, b) = (0.1, 1.9);
        let (kap, x0) = (2.0 / (b - a), (b + a) / (b - a));
        let sg = 2.0 * x0 * x0 - 1.0;
        Cg {
            dom,
            d,
            lambda,
            we: d * W_EDGE as f64,
            wc: d * W_CORNER as f64,
            bs,
            ncx: dom.nx.div_ceil(bs),
            ncy: dom.ny.div_ceil(bs),
            c0: 4.0 * x0 * kap / sg,
            c1: -2.0 * kap * kap / sg,
            inv: dom.wsum.par_iter().zip(&dom.open).map(|(&w, &o)| if o != 0.0 { (1.0 / (d * w as f64 + lambda)) as f32 } else { 0.0 }).collect(),
        }
    }

    /// Diagonal of the operator at an open site.
    #[inline(always)]
    fn diag(&self, wsum: f32) -> f64 {
        self.d * wsum as f64 + self.lambda
    }

    /// `(A v)_i` on a row, from the rows of `v` above, at and below.
    #[inline(always)]
    fn apply_at(&self, up: &[f64], mid: &[f64], dn: &[f64], dg: f64, inv: f32, i: usize) -> f64 {
        let e = mid[i - 1] + mid[i + 1] + up[i] + dn[i];
        let c = up[i - 1] + up[i + 1] + dn[i - 1] + dn[i + 1];
        let v = dg * mid[i] - (self.we * e + self.wc * c);
        if inv != 0.0 {
            v
        } else {
            0.0
        }
    }

    /// The coarse correction spread over each block row's sites (`ecx` is
    /// `ncy` rows of `stride`).
    fn expand(&self, ec: &[f64], ecx: &mut [f64]) {
        let (nx, bs, ncx) = (self.dom.nx, self.bs, self.ncx);
        ecx.par_chunks_mut(self.dom.stride).zip(ec.par_chunks(ncx)).for_each(|(row, e)| {
            for (cb, seg) in row[1..=nx].chunks_mut(bs).enumerate() {
                seg.fill(e[cb]);
            }
        });
    }

    /// Padded row `j` of `y = D^-1 r` into `out` (0 outside the lattice).
    #[inline(always)]
    fn y_row(&self, j: isize, r: &[f64], out: &mut [f64]) {
        let (s, nx, w) = (self.dom.stride, self.dom.nx, self.dom.nx + 2);
        if j < 0 || j > self.dom.ny as isize + 1 {
            out.fill(0.0);
            return;
        }
        let k0 = j as usize * s;
        let (r, iv, out) = (&r[k0..k0 + w], &self.inv[k0..k0 + w], &mut out[..w]);
        for i in 1..nx + 1 {
            out[i] = r[i] * iv[i] as f64;
        }
    }

    /// Padded row `j` of the new direction `z + beta p_old`, with
    /// `z = S r + P e_c`, from rows `j - 1 ..= j + 1` of `y = D^-1 r`, into
    /// `out` (ghost columns are left alone: 0).
    #[inline(always)]
    fn direction_row(&self, j: usize, y: [&[f64]; 3], p: &[f64], ecx: &[f64], beta: f64, out: &mut [f64]) {
        let (dom, s, nx, w) = (self.dom, self.dom.stride, self.dom.nx, self.dom.nx + 2);
        let k0 = j * s;
        let (p, ws, iv) = (&p[k0..k0 + w], &dom.wsum[k0..k0 + w], &self.inv[k0..k0 + w]);
        let [up, mid, dn] = y.map(|v| &v[..w]);
        let e = &ecx[(j - 1) / self.bs * s..][..w];
        let out = &mut out[..w];
        for i in 1..nx + 1 {
            let ay = self.apply_at(up, mid, dn, self.diag(ws[i]), iv[i], i);
            let z = self.c0 * mid[i] + self.c1 * ay * iv[i] as f64 + e[i];
            out[i] = if iv[i] != 0.0 { z } else { 0.0 } + beta * p[i];
        }
    }

    /// One chunk of [`Cg::direction`]: writes its rows of `q`, returns its part of `q.Aq`.
    #[inline(always)]
    fn direction_chunk(&self, cj: usize, qc: &mut [f64], r: &[f64], p: &[f64], ecx: &[f64], beta: f64) -> f64 {
        let (dom, s, nx, ny, bs) = (self.dom, self.dom.stride, self.dom.nx, self.dom.ny, self.bs);
        let w = nx + 2;

        let j0 = 1 + cj * bs;
        let rows = qc.len() / s;
        // Rows of y in a ring of three; the rows of q just outside
        // the chunk are recomputed here (their owners write them
        // concurrently); ghost rows are 0.
        let mut ring = [vec![0.0f64; s], vec![0.0f64; s], vec![0.0f64; s]];
        let mut top = vec![0.0f64; s];
        let mut bot = vec![0.0f64; s];
        let mut acc = vec![0.0f64; s];
        // Step t makes y row j0 - 2 + t, q row j0 - 3 + t, and the
        // matrix product on row j0 - 4 + t.
        for t in 0..rows + 4 {
            self.y_row(j0 as isize - 2 + t as isize, r, &mut ring[t % 3]);
            if t < 2 {
                continue;
            }
            let b = j0 + t - 3;
            if (1..=ny).contains(&b) {
                let out = if b + 1 == j0 {
                    &mut top[..]
                } else if b == j0 + rows {
                    &mut bot[..]
                } else {
                    &mut qc[(b - j0) * s..(b - j0 + 1) * s]
                };
                self.direction_row(b, [&ring[(t - 2) % 3], &ring[(t - 1) % 3], &ring[t % 3]], p, ecx, beta, out);
            }
            if t < 4 {
                continue;
            }
            let c = j0 + t - 4;
            let jj = c - j0;
            let up = if jj == 0 { &top[..] } else { &qc[(jj - 1) * s..jj * s] };
            let mid = &qc[jj * s..(jj + 1) * s];
            let dn = if jj + 1 == rows { &bot[..] } else { &qc[(jj + 1) * s..(jj + 2) * s] };
            let k0 = c * s;
            let (up, mid, dn) = (&up[..w], &mid[..w], &dn[..w]);
            let (ws, iv, acc) = (&dom.wsum[k0..k0 + w], &self.inv[k0..k0 + w], &mut acc[..w]);
            for i in 1..nx + 1 {
                let ap = self.apply_at(up, mid, dn, self.diag(ws[i]), iv[i], i);
                acc[i] += mid[i] * ap;
            }
        }
        sum8(&acc)
    }

    /// One chunk of [`Cg::update`]: updates its rows of x and r, returns its
    /// parts of `r.r`, `r.y`, `y.Ay` (without the couplings to the row above
    /// the chunk) and its block sums of r.
    #[inline(always)]
    fn update_chunk(&self, cj: usize, xc: &mut [f64], rc: &mut [f64], p: &[f64], alpha: f64) -> ([f64; 3], Vec<f64>) {
        let (dom, s, nx, bs) = (self.dom, self.dom.stride, self.dom.nx, self.bs);
        let (we, wc, w) = (self.we, self.wc, nx + 2);

        let mut acc_rr = vec![0.0f64; s];
        let mut acc_ry = vec![0.0f64; s];
        let mut acc_yay = vec![0.0f64; s];
        let mut acc_r = vec![0.0f64; s];
        // y = D^-1 r on this row and the one above (0 above the
        // chunk: the couplings across chunk edges come after).
        let mut ycur = vec![0.0f64; s];
        let mut yup = vec![0.0f64; s];
        for (jj, (xrow, rrow)) in xc.chunks_mut(s).zip(rc.chunks_mut(s)).enumerate() {
            let k0 = (1 + cj * bs + jj) * s;
            let (up, mid, dn) = (&p[k0 - s..k0 - s + w], &p[k0..k0 + w], &p[k0 + s..k0 + s + w]);
            let (ws, iv) = (&dom.wsum[k0..k0 + w], &self.inv[k0..k0 + w]);
            let (xrow, rrow) = (&mut xrow[..w], &mut rrow[..w]);
            let (a1, a2, a4, y) = (&mut acc_rr[..w], &mut acc_ry[..w], &mut acc_r[..w], &mut ycur[..w]);
            for i in 1..nx + 1 {
                let ap = self.apply_at(up, mid, dn, self.diag(ws[i]), iv[i], i);
                xrow[i] += alpha * mid[i];
                let v = rrow[i] - alpha * ap;
                rrow[i] = v;
                let yv = v * iv[i] as f64;
                y[i] = yv;
                a1[i] += v * v;
                a2[i] += v * yv;
                a4[i] += v;
            }
            // y.Ay = sum dg y^2 - 2 sum over couplings (each once:
            // left, up-left, up, up-right).
            let (y, yu, a3) = (&ycur[..w], &yup[..w], &mut acc_yay[..w]);
            for i in 1..nx + 1 {
                let dg = self.diag(ws[i]);
                let cpl = we * (y[i - 1] + yu[i]) + wc * (yu[i - 1] + yu[i + 1]);
                a3[i] += y[i] * (dg * y[i] - 2.0 * cpl);
            }
            std::mem::swap(&mut ycur, &mut yup);
        }
        let blocks: Vec<f64> = acc_r[1..=nx].chunks(bs).map(|b| b.iter().sum()).collect();
        ([sum8(&acc_rr), sum8(&acc_ry), sum8(&acc_yay)], blocks)
    }


    /// [`Cg::direction_chunk`] in the widest instantiation the CPU runs.
    fn direction_chunk_best(&self, cj: usize, qc: &mut [f64], r: &[f64], p: &[f64], ecx: &[f64], beta: f64) -> f64 {
        #[cfg(target_arch = "x86_64")]
        if crate::simd::avx2() {
            // SAFETY: the CPU supports AVX2 (checked); the body is safe code.
            return unsafe { self.direction_chunk_avx2(cj, qc, r, p, ecx, beta) };
        }
        self.direction_chunk(cj, qc, r, p, ecx, beta)
    }

    /// [`Cg::direction_chunk`] compiled for AVX2: four f64 lanes a vector
    /// instead of SSE2's two. The loops only vectorise across columns, and
    /// nothing is fused or reassociated (Rust never contracts a multiply
    /// and an add), so the bits are the same; the solve of R's steady
    /// state was 8% of a one-thread stripes-80 run.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn direction_chunk_avx2(&self, cj: usize, qc: &mut [f64], r: &[f64], p: &[f64], ecx: &[f64], beta: f64) -> f64 {
        self.direction_chunk(cj, qc, r, p, ecx, beta)
    }

    /// [`Cg::update_chunk`] in the widest instantiation the CPU runs.
    fn update_chunk_best(&self, cj: usize, xc: &mut [f64], rc: &mut [f64], p: &[f64], alpha: f64) -> ([f64; 3], Vec<f64>) {
        #[cfg(target_arch = "x86_64")]
        if crate::simd::avx2() {
            // SAFETY: the CPU supports AVX2 (checked); the body is safe code.
            return unsafe { self.update_chunk_avx2(cj, xc, rc, p, alpha) };
        }
        self.update_chunk(cj, xc, rc, p, alpha)
    }

    /// [`Cg::update_chunk`] compiled for AVX2 (see [`Cg::direction_chunk_avx2`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn update_chunk_avx2(&self, cj: usize, xc: &mut [f64], rc: &mut [f64], p: &[f64], alpha: f64) -> ([f64; 3], Vec<f64>) {
        self.update_chunk(cj, xc, rc, p, alpha)
    }

    /// Pass 1: `q = z + beta p` and `q.Aq` (ghost rows of `q` stay 0).
    fn direction(&self, r: &[f64], p: &[f64], q: &mut [f64], ecx: &[f64], beta: f64) -> f64 {
        let (s, ny, bs) = (self.dom.stride, self.dom.ny, self.bs);
        let parts: Vec<f64> = q[s..(ny + 1) * s]
            .par_chunks_mut(bs * s)
            .enumerate()
            .map(|(cj, qc)| self.direction_chunk_best(cj, qc, r, p, ecx, beta))
            .collect();
        parts.iter().sum()
    }

    /// Pass 2: `x += alpha p`, `r -= alpha A p`; returns `r.r`, `r.S r` and
    /// the block sums `P^T r`.
    fn update(&self, x: &mut [f64], r: &mut [f64], p: &[f64], alpha: f64) -> (f64, f64, Vec<f64>) {
        let (s, nx, ny, bs, ncx) = (self.dom.stride, self.dom.nx, self.dom.ny, self.bs, self.ncx);
        let (we, wc, w) = (self.we, self.wc, nx + 2);
        let parts: Vec<([f64; 3], Vec<f64>)> = x[s..(ny + 1) * s]
            .par_chunks_mut(bs * s)
            .zip(r[s..(ny + 1) * s].par_chunks_mut(bs * s))
            .enumerate()
            .map(|(cj, (xc, rc))| self.update_chunk_best(cj, xc, rc, p, alpha))
            .collect();
        // The couplings across chunk edges, now that every row of r is new.
        let r: &[f64] = r;
        let cross: Vec<f64> = (1..ny.div_ceil(bs))
            .into_par_iter()
            .map(|cj| {
                let j0 = 1 + cj * bs;
                let (mut ya, mut yb, mut acc) = (vec![0.0f64; s], vec![0.0f64; s], vec![0.0f64; s]);
                self.y_row(j0 as isize - 1, r, &mut ya);
                self.y_row(j0 as isize, r, &mut yb);
                let (ya, yb, acc) = (&ya[..w], &yb[..w], &mut acc[..w]);
                for i in 1..nx + 1 {
                    acc[i] = yb[i] * (we * ya[i] + wc * (ya[i - 1] + ya[i + 1]));
                }
                -2.0 * sum8(&acc)
            })
            .collect();
        let mut rc = Vec::with_capacity(ncx * self.ncy);
        let (mut rr, mut ry, mut yay) = (0.0, 0.0, 0.0);
        for ([a, b, c], bl) in parts {
            rr += a;
            ry += b;
            yay += c;
            rc.extend(bl);
        }
        yay += cross.iter().sum::<f64>();
        (rr, self.c0 * ry + self.c1 * yay, rc)
    }
}

/// The coarse operator `A_c = P^T A P` of [`steady_state`]'s preconditioner,
/// as its banded Cholesky factor (aggregates in row order; half-bandwidth
/// `ncx + 1`).
struct CoarseSolve {
    n: usize,
    bw: usize,
    /// Row `i` holds `L[i][i - bw ..= i]` (entries before column 0 unused),
    /// rounded to f32 after an f64 factorisation: `L L^T` stays exactly
    /// symmetric positive definite, so the preconditioner stays valid, and
    /// the two sweeps per iteration read half the memory.
    l: Vec<f32>,
}

impl CoarseSolve {
    /// `None` if the coarse operator is not numerically positive definite
    /// (lambda = 0 leaves it singular); the solver is then plain Jacobi.
    fn new(cg: &Cg) -> Option<Self> {
        let (dom, s, nx, ny, bs, ncx) = (cg.dom, cg.dom.stride, cg.dom.nx, cg.dom.ny, cg.bs, cg.ncx);
        if !(cg.lambda > 0.0) {
            return None;
        }
        let n = ncx * cg.ncy;
        let bw = ncx + 1;
        let w = bw + 1;
        let mut l = vec![0.0f64; n * w];
        // Assemble the lower band; each block row writes its own rows.
        l.par_chunks_mut(ncx * w).enumerate().for_each(|(cj, band)| {
            let nbrs = [(-1isize, 0isize, cg.we), (1, 0, cg.we), (0, -1, cg.we), (0, 1, cg.we), (-1, -1, cg.wc), (1, -1, cg.wc), (-1, 1, cg.wc), (1, 1, cg.wc)];
            for j in 1 + cj * bs..(1 + (cj + 1) * bs).min(ny + 1) {
                for i in 1..nx + 1 {
                    let k = j * s + i;
                    if dom.open[k] == 0.0 {
                        continue;
                    }
                    let ib = cj * ncx + (i - 1) / bs;
                    let row = &mut band[(ib - cj * ncx) * w..][..w];
                    row[bw] += cg.diag(dom.wsum[k]);
                    for &(di, dj, wt) in &nbrs {
                        let (ii, jn) = ((i as isize + di) as usize, (j as isize + dj) as usize);
                        if dom.open[jn * s + ii] == 0.0 {
                            continue;
                        }
                        let jb = (jn - 1) / bs * ncx + (ii - 1) / bs;
                        if jb <= ib {
                            row[jb + bw - ib] -= wt;
                        }
                    }
                }
            }
        });
        for (i, row) in l.chunks_mut(w).enumerate() {
            if row[bw] == 0.0 {
                // An aggregate with no open cell: its residual is always 0.
                debug_assert!(row.iter().all(|&v| v == 0.0), "{i}");
                row[bw] = 1.0;
            }
        }
        // In-place banded Cholesky.
        for i in 0..n {
            let i0 = i.saturating_sub(bw);
            for j in i0..=i {
                let (head, tail) = l.split_at_mut(i * w);
                let li = &mut tail[..w];
                let lj: &[f64] = if j == i { &li[..] } else { &head[j * w..(j + 1) * w] };
                let v = li[j + bw - i] - dot(&li[i0 + bw - i..j + bw - i], &lj[i0 + bw - j..bw]);
                if j == i {
                    if !(v > 1e-12 * li[bw].abs()) {
                        return None;
                    }
                    li[bw] = v.sqrt();
                } else {
                    let ljj = lj[bw];
                    li[j + bw - i] = v / ljj;
                }
            }
        }
        Some(CoarseSolve { n, bw, l: l.par_iter().map(|&v| v as f32).collect() })
    }

    /// `e = A_c^-1 rc`.
    fn solve(&self, rc: &[f64], e: &mut [f64]) {
        let (n, bw, w) = (self.n, self.bw, self.bw + 1);
        for i in 0..n {
            let i0 = i.saturating_sub(bw);
            let row = &self.l[i * w..(i + 1) * w];
            e[i] = (rc[i] - dot32(&row[i0 + bw - i..bw], &e[i0..i])) / row[bw] as f64;
        }
        for i in (0..n).rev() {
            let i0 = i.saturating_sub(bw);
            let row = &self.l[i * w..(i + 1) * w];
            e[i] /= row[bw] as f64;
            let v = e[i];
            for (ek, &lk) in e[i0..i].iter_mut().zip(&row[i0 + bw - i..bw]) {
                *ek -= lk as f64 * v;
            }
        }
    }
}

/// Dot product in eight interleaved partial sums (vectorises; the order is
/// fixed, so the result does not depend on the machine's thread count).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// [`dot`] of an f32 and an f64 vector, in f64.
fn dot32(a: &[f32], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(&x, y)| x as f64 * y).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] as f64 * y[l];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// Sum in eight interleaved partial sums, in a fixed order like [`dot`].
fn sum8(a: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let c = a.chunks_exact(8);
    let tail: f64 = c.remainder().iter().sum();
    for x in c {
        for l in 0..8 {
            acc[l] += x[l];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// The sites `[i0, j0, i1, j1]` a bilinear sample at lattice position
/// (x, y) reads and its weights `fx`, `fy` along x and y.
#[inline]
fn stencil_of(dom: &Domain, x: f64, y: f64) -> ([usize; 4], f64, f64) {
    let gx = (x - 0.5).clamp(0.0, (dom.nx - 1) as f64);
    let gy = (y - 0.5).clamp(0.0, (dom.ny - 1) as f64);
    let i0 = (gx.floor() as usize).min(dom.nx.saturating_sub(2));
    let j0 = (gy.floor() as usize).min(dom.ny.saturating_sub(2));
    let i1 = (i0 + 1).min(dom.nx - 1);
    let j1 = (j0 + 1).min(dom.ny - 1);
    ([i0, j0, i1, j1], gx - i0 as f64, gy - j0 as f64)
}

/// Ask the cache for the sites [`sample`] at (x, y) would read from `c`,
/// ahead of the read (a hint: it changes no value). Walkers and somata sit
/// far apart on large lattices, so each sample is a cache miss otherwise.
#[inline]
pub fn prefetch(dom: &Domain, c: &[f32], x: f64, y: f64) {
    #[cfg(target_arch = "x86_64")]
    {
        let ([i0, j0, _, j1], _, _) = stencil_of(dom, x, y);
        for j in [j0, j1] {
            let k = dom.idx(i0, j);
            if k < c.len() {
                // SAFETY: the pointer is inside `c`; a prefetch never faults
                // and has no effect the program can observe.
                unsafe { std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(c.as_ptr().add(k).cast::<i8>()) };
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (dom, c, x, y);
}

/// Bilinear sample of a padded array at lattice position (x, y) (site (i, j)
/// has its centre at (i + 0.5, j + 0.5)); returns the value and gradient
/// (per lattice unit). Closed cells contribute the nearest open value so a
/// walker beside a barrier does not see a false gradient into it.
pub fn sample(dom: &Domain, c: &[f32], x: f64, y: f64) -> (f64, [f64; 2]) {
    let (st, fx, fy) = stencil_of(dom, x, y);
    let [i0, j0, i1, j1] = st;
    let vals = [(i0, j0), (i1, j0), (i0, j1), (i1, j1)].map(|(i, j)| if dom.is_open(i, j) { c[dom.idx(i, j)] as f64 } else { 0.0 });
    interpolate(dom, st, fx, fy, vals)
}

/// The bilinear value and gradient from the values at the four sites of
/// [`stencil_of`] (closed sites' values are ignored).
fn interpolate(dom: &Domain, [i0, j0, i1, j1]: [usize; 4], fx: f64, fy: f64, mut vals: [f64; 4]) -> (f64, [f64; 2]) {
    let corners = [(i0, j0), (i1, j0), (i0, j1), (i1, j1)];
    let (mut sum, mut open) = (0.0, 0);
    for (q, &(i, j)) in corners.iter().enumerate() {
        if dom.is_open(i, j) {
            sum += vals[q];
            open += 1;
        } else {
            vals[q] = 0.0;
        }
    }
    if open > 0 && open < 4 {
        // Closed corners take the mean of the open ones: no flux, so no
        // gradient into a barrier.
        let mean = sum / open as f64;
        for (q, &(i, j)) in corners.iter().enumerate() {
            if !dom.is_open(i, j) {
                vals[q] = mean;
            }
        }
    }
    let [v00, v10, v01, v11] = vals;
    let val = v00 * (1.0 - fx) * (1.0 - fy) + v10 * fx * (1.0 - fy) + v01 * (1.0 - fx) * fy + v11 * fx * fy;
    let dx = if i1 > i0 { (v10 - v00) * (1.0 - fy) + (v11 - v01) * fy } else { 0.0 };
    let dy = if j1 > j0 { (v01 - v00) * (1.0 - fx) + (v11 - v10) * fx } else { 0.0 };
    (val, [dx, dy])
}

/// The largest kernel half-width a batched read serves (a batch of 16
/// default ticks has h = 36).
pub const MAX_BATCH_H: usize = 64;

/// Lanes of the read kernel's column chunks.
const RL: usize = 16;

/// Chunks of [`RL`] columns a window of the widest batched kernel spans.
const WINDOW_CHUNKS: usize = (2 * MAX_BATCH_H + 2).div_ceil(RL);

/// A batched read's window: columns `lo_i ..` and rows `lo_j ..` (before
/// mirroring) for the 2 x 2 (or narrower) block at offsets `di`, `dj`.
struct Window {
    lo_i: isize,
    lo_j: isize,
    di: usize,
    dj: usize,
    nx: usize,
    ny: usize,
}

/// The block's four values under the taps `g` (horizontal) and `gv`
/// (vertical, with the decay), both two-sided of length `2h + 1`. Vertical
/// first, across the window's columns in `C` chunks of [`RL`] lanes (the
/// columns are contiguous) held in registers, then one dot product per
/// output. Every operation is a fused multiply-add or an add in a fixed
/// order (as in [`super::tick`]), so every instantiation gives the same
/// bytes.
fn window_sums(dom: &Domain, c: &[f32], win: &Window, g: &[f32], gv: &[f32]) -> [f32; 4] {
    // Windows inside the rows (most) read the plane in place with the
    // column sums in AVX-512 registers; the others gather their rows.
    #[cfg(target_arch = "x86_64")]
    {
        let (len, chunks) = (g.len() + win.di, (g.len() + win.di).div_ceil(RL));
        let in_place = win.lo_i >= 0 && win.lo_i as usize + len <= win.nx && dom.idx(0, win.ny - 1) + win.lo_i as usize + chunks * RL <= c.len();
        if in_place && chunks <= 4 && crate::simd::avx512f() && crate::simd::fma() {
            // SAFETY: the CPU has AVX-512F and FMA, checked just above; every
            // row's span lies inside `c` (checked for the last row).
            return unsafe {
                match chunks {
                    1 => window_sums_avx512::<1>(dom, c, win, g, gv),
                    2 => window_sums_avx512::<2>(dom, c, win, g, gv),
                    3 => window_sums_avx512::<3>(dom, c, win, g, gv),
                    _ => window_sums_avx512::<4>(dom, c, win, g, gv),
                }
            };
        }
        if crate::simd::avx512f() && crate::simd::fma() {
            // SAFETY: as above (the mirrored path checks its own span).
            if let Some(v) = unsafe { window_sums_mirrored_avx512(dom, c, win, g, gv) } {
                return v;
            }
            // SAFETY: as above.
            return unsafe { window_sums_gathered_avx512(dom, c, win, g, gv) };
        }
        if crate::simd::avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA, checked just above; for the
            // in-place path every row's span lies inside `c` (as above).
            return unsafe {
                match chunks {
                    1 if in_place => window_sums_avx2_in_place::<1>(dom, c, win, g, gv),
                    2 if in_place => window_sums_avx2_in_place::<2>(dom, c, win, g, gv),
                    3 if in_place => window_sums_avx2_in_place::<3>(dom, c, win, g, gv),
                    _ => window_sums_avx2(dom, c, win, g, gv),
                }
            };
        }
    }
    window_sums_portable(dom, c, win, g, gv)
}

/// [`window_sums_portable`] compiled for AVX2 and FMA, for x86-64 without
/// AVX-512: without a hardware FMA each `mul_add` is a call to the
/// software `fmaf`. The same bytes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn window_sums_avx2(dom: &Domain, c: &[f32], win: &Window, g: &[f32], gv: &[f32]) -> [f32; 4] {
    window_sums_portable(dom, c, win, g, gv)
}

/// [`window_sums_portable`] compiled for AVX-512 and FMA (the fused
/// multiply-adds in hardware, the same bytes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn window_sums_gathered_avx512(dom: &Domain, c: &[f32], win: &Window, g: &[f32], gv: &[f32]) -> [f32; 4] {
    window_sums_portable(dom, c, win, g, gv)
}

/// [`window_sums`] without vector intrinsics (the reference the AVX-512
/// path is checked against, bit for bit).
#[inline(always)]
fn window_sums_portable(dom: &Domain, c: &[f32], win: &Window, g: &[f32], gv: &[f32]) -> [f32; 4] {
    match (g.len() + win.di).div_ceil(RL) {
        1 => window_sums_body::<1>(dom, c, win, g, gv),
        2 => window_sums_body::<2>(dom, c, win, g, gv),
        3 => window_sums_body::<3>(dom, c, win, g, gv),
        4 => window_sums_body::<4>(dom, c, win, g, gv),
        _ => window_sums_body::<WINDOW_CHUNKS>(dom, c, win, g, gv),
    }
}

/// Lanes of a read window: the widest kernel's `2h + 2` columns, rounded up.
const WINDOW_LANES: usize = WINDOW_CHUNKS * RL;

/// How each row of a read window is gathered: in place inside the row, or
/// from the row and one mirror image (past the left or the right edge), or
/// through the mirrored column indices (a window wider than the lattice).
struct RowSource {
    inside: bool,
    left: bool,
    right: bool,
    len: usize,
    cols: [usize; WINDOW_LANES],
}

impl RowSource {
    #[inline(always)]
    fn new(win: &Window, len: usize) -> Self {
        let (lo, nx) = (win.lo_i, win.nx as isize);
        let end = lo + len as isize;
        let inside = lo >= 0 && end <= nx;
        let left = lo < 0 && -lo <= nx && end <= nx;
        let right = lo >= 0 && lo < nx && end > nx && end - nx <= nx;
        let mut cols = [0usize; WINDOW_LANES];
        if !inside && !left && !right {
            for (q, col) in cols[..len].iter_mut().enumerate() {
                *col = tick::reflect(lo + q as isize, win.nx);
            }
        }
        RowSource { inside, left, right, len, cols }
    }
}

/// Row `r` of the window, `span` lanes (at least the window's length): in
/// place when the window is inside the row (lanes past its end read
/// whatever follows in the plane; their sums are never used), else
/// gathered into `ext`.
#[inline(always)]
fn window_row<'a>(dom: &Domain, c: &'a [f32], win: &Window, src: &RowSource, r: usize, span: usize, ext: &'a mut [f32; WINDOW_LANES]) -> &'a [f32] {
    let y = tick::reflect(win.lo_j + r as isize, win.ny);
    let start = dom.idx(0, y);
    let (lo, len) = (win.lo_i, src.len);
    if src.inside && start + lo as usize + span <= c.len() {
        return &c[start + lo as usize..][..span];
    }
    let row = &c[start..][..win.nx];
    if src.inside {
        ext[..len].copy_from_slice(&row[lo as usize..][..len]);
    } else if src.left {
        // Mirrored sites before the row, then the row.
        let m = (-lo) as usize;
        for (e, &v) in ext[..m].iter_mut().zip(row[..m].iter().rev()) {
            *e = v;
        }
        ext[m..len].copy_from_slice(&row[..len - m]);
    } else if src.right {
        // The row to its end, then its mirror image.
        let m = win.nx - lo as usize;
        ext[..m].copy_from_slice(&row[lo as usize..]);
        for (e, &v) in ext[m..len].iter_mut().zip(row.iter().rev()) {
            *e = v;
        }
    } else {
        for (e, &col) in ext[..len].iter_mut().zip(&src.cols[..len]) {
            *e = row[col];
        }
    }
    &ext[..span]
}

/// The four outputs from the column sums `v0` (row j0) and `v1` (row j1).
#[inline(always)]
fn window_dots<const C: usize>(g: &[f32], win: &Window, v0: &[[f32; RL]; C], v1: &[[f32; RL]; C]) -> [f32; 4] {
    #[inline(always)]
    fn dot<const C: usize>(g: &[f32], v: &[[f32; RL]; C], o: usize) -> f32 {
        let w = g.len();
        let mut acc = [0.0f32; 8];
        let mut m = 0;
        while m + 8 <= w {
            for l in 0..8 {
                let q = o + m + l;
                acc[l] = g[m + l].mul_add(v[q / RL][q % RL], acc[l]);
            }
            m += 8;
        }
        let mut tail = 0.0f32;
        while m < w {
            let q = o + m;
            tail = g[m].mul_add(v[q / RL][q % RL], tail);
            m += 1;
        }
        acc.iter().sum::<f32>() + tail
    }
    let v1 = if win.dj == 0 { v0 } else { v1 };
    [dot(g, v0, 0), dot(g, v0, win.di), dot(g, v1, 0), dot(g, v1, win.di)]
}

#[inline(always)]
fn window_sums_body<const C: usize>(dom: &Domain, c: &[f32], win: &Window, g: &[f32], gv: &[f32]) -> [f32; 4] {
    let w = g.len();
    let src = RowSource::new(win, w + win.di);
    let mut ext = [0.0f32; WINDOW_LANES];
    let (mut v0, mut v1) = ([[0.0f32; RL]; C], [[0.0f32; RL]; C]);
    #[inline(always)]
    fn fma<const C: usize>(v: &mut [[f32; RL]; C], a: f32, x: &[f32]) {
        let x = &x[..C * RL];
        for q in 0..C {
            for l in 0..RL {
                v[q][l] = a.mul_add(x[q * RL + l], v[q][l]);
            }
        }
    }
    for r in 0..w + win.dj {
        let x = window_row(dom, c, win, &src, r, C * RL, &mut ext);
        if r < w {
            fma(&mut v0, gv[r], x);
        }
        if r >= win.dj && win.dj > 0 {
            fma(&mut v1, gv[r - win.dj], x);
        }
    }
    window_dots(g, win, &v0, &v1)
}

/// [`window_sums_body`] with the column sums in AVX-512 registers (the
/// same fused multiply-adds in the same order, so the same bytes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn window_sums_avx512<const C: usize>(dom: &Domain, c: &[f32], win: &Window, g: &[f32], gv: &[f32]) -> [f32; 4] {
    // SAFETY: as this function's contract (the window's columns are read
    // from lo_i).
    let (s0, s1) = unsafe { column_sums_avx512::<C>(dom, c, win.lo_i as usize, win, gv) };
    window_dots(g, win, &s0, &s1)
}

/// The vertical sums of [`window_sums_avx512`] over `C` chunks of [`RL`]
/// columns from plane column `col0` (rows as the window's): for the block's
/// first row in `.0`, its second in `.1`; chunks past `C` stay zero. Each
/// lane's sum depends only on its column and the rows, not on the chunk
/// that holds it.
///
/// # Safety
/// AVX-512F and FMA must be present, and `C * RL` floats from column
/// `col0` of every row readable in `c`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn column_sums_avx512<const C: usize>(dom: &Domain, c: &[f32], col0: usize, win: &Window, gv: &[f32]) -> ([[f32; RL]; 4], [[f32; RL]; 4]) {
    use std::arch::x86_64::*;
    let w = gv.len();
    // Accumulators as named registers, four chunks each at most (64 lanes,
    // kernels of h <= 31), and no call inside the loop: an array of them,
    // or a row copy, kept them in memory, each row waiting on a store.
    let z = _mm512_setzero_ps();
    let (mut a0, mut a1, mut a2, mut a3) = (z, z, z, z);
    let (mut b0, mut b1, mut b2, mut b3) = (z, z, z, z);
    let base = c.as_ptr().wrapping_add(col0);
    for r in 0..w + win.dj {
        let y = tick::reflect(win.lo_j + r as isize, win.ny);
        // SAFETY: the caller checked that C * RL lanes from column col0 of
        // any row lie inside `c`; chunk q is read only when q < C.
        let p = unsafe { base.add(dom.idx(0, y)) };
        let ld = |q: usize| unsafe { _mm512_loadu_ps(p.add(q * RL)) };
        let (x0, x1, x2, x3) = (ld(0), if C > 1 { ld(1) } else { z }, if C > 2 { ld(2) } else { z }, if C > 3 { ld(3) } else { z });
        // One weight times the row's chunks into four accumulators (a
        // macro, so they stay named registers).
        macro_rules! fma4 {
            ($g:expr, $v0:ident, $v1:ident, $v2:ident, $v3:ident) => {{
                let a = _mm512_set1_ps($g);
                $v0 = _mm512_fmadd_ps(a, x0, $v0);
                if C > 1 {
                    $v1 = _mm512_fmadd_ps(a, x1, $v1);
                }
                if C > 2 {
                    $v2 = _mm512_fmadd_ps(a, x2, $v2);
                }
                if C > 3 {
                    $v3 = _mm512_fmadd_ps(a, x3, $v3);
                }
            }};
        }
        if r < w {
            fma4!(gv[r], a0, a1, a2, a3);
        }
        if r >= win.dj && win.dj > 0 {
            fma4!(gv[r - win.dj], b0, b1, b2, b3);
        }
    }
    let (mut s0, mut s1) = ([[0.0f32; RL]; 4], [[0.0f32; RL]; 4]);
    for (q, (va, vb)) in [(a0, b0), (a1, b1), (a2, b2), (a3, b3)].into_iter().take(C).enumerate() {
        // SAFETY: each destination is RL = 16 floats.
        unsafe {
            _mm512_storeu_ps(s0[q].as_mut_ptr(), va);
            _mm512_storeu_ps(s1[q].as_mut_ptr(), vb);
        }
    }
    (s0, s1)
}

/// [`window_sums`] for a window past the left or the right edge of the
/// rows (not both), with AVX-512: a mirror image is the same column
/// permutation in every row, so the vertical sums are taken in place over
/// the plane columns the window folds onto (one contiguous span from the
/// edge, see [`column_sums_avx512`]) and put in window order before the
/// dot products. Each sum is the one the gathered rows give for its column
/// (the same fused multiply-adds over the same rows), so are the bits.
/// `None` for other windows. (Gathering the rows, element by element for
/// the mirrored part, was 4% of a stripes-80 run: a third of its reads lie
/// within a kernel's reach of a side.)
///
/// # Safety
/// AVX-512F and FMA must be present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn window_sums_mirrored_avx512(dom: &Domain, c: &[f32], win: &Window, g: &[f32], gv: &[f32]) -> Option<[f32; 4]> {
    let len = g.len() + win.di;
    let (lo, nx, l) = (win.lo_i, win.nx as isize, len as isize);
    let end = lo + l;
    // Past the left edge, window lane q < m is plane column m - 1 - q and
    // the rest q - m; past the right edge, lane q < m is lo + q and the
    // rest nx - 1 - (q - m). The span of plane columns from `first`.
    let left = lo < 0 && -lo <= nx && end <= nx;
    let right = lo >= 0 && lo < nx && end > nx && end - nx <= nx;
    let (first, span, m) = if left {
        (0, (-lo).max(end), -lo)
    } else if right {
        let m = nx - lo;
        let first = lo.min(nx - (l - m));
        (first, nx - first, m)
    } else {
        return None;
    };
    let col = |q: isize| match (left, q < m) {
        (true, true) => m - 1 - q,
        (true, false) => q - m,
        (false, true) => lo + q,
        (false, false) => nx - 1 - (q - m),
    };
    let span = span as usize;
    let chunks = span.div_ceil(RL);
    if chunks > 4 || dom.idx(0, win.ny - 1) + first as usize + chunks * RL > c.len() {
        return None;
    }
    let col0 = first as usize;
    // SAFETY: chunks * RL floats from column col0 of every row lie in c
    // (checked for the last row); the CPU has AVX-512F and FMA.
    let (p0, p1) = unsafe {
        match chunks {
            1 => column_sums_avx512::<1>(dom, c, col0, win, gv),
            2 => column_sums_avx512::<2>(dom, c, col0, win, gv),
            3 => column_sums_avx512::<3>(dom, c, col0, win, gv),
            _ => column_sums_avx512::<4>(dom, c, col0, win, gv),
        }
    };
    // In window order the sums may take more chunks than the span they
    // fold onto (a batch of 14 default ticks or more has windows of 66
    // columns and more): as many as the widest window.
    let (mut s0, mut s1) = ([[0.0f32; RL]; WINDOW_CHUNKS], [[0.0f32; RL]; WINDOW_CHUNKS]);
    for q in 0..len {
        let k = (col(q as isize) - first) as usize;
        s0[q / RL][q % RL] = p0[k / RL][k % RL];
        s1[q / RL][q % RL] = p1[k / RL][k % RL];
    }
    Some(window_dots(g, win, &s0, &s1))
}

/// [`window_sums_body`] read in place with the column sums in AVX2
/// registers: two 8-lane halves per chunk, up to three chunks (12
/// accumulators of the 16 registers; four chunks would spill). Each lane
/// gets the same fused multiply-adds in the same order, so the same bytes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn window_sums_avx2_in_place<const C: usize>(dom: &Domain, c: &[f32], win: &Window, g: &[f32], gv: &[f32]) -> [f32; 4] {
    use std::arch::x86_64::*;
    const H: usize = RL / 2;
    let w = g.len();
    let z = _mm256_setzero_ps();
    let (mut a0, mut a1, mut a2, mut a3, mut a4, mut a5) = (z, z, z, z, z, z);
    let (mut b0, mut b1, mut b2, mut b3, mut b4, mut b5) = (z, z, z, z, z, z);
    let base = c.as_ptr().wrapping_add(win.lo_i as usize);
    for r in 0..w + win.dj {
        let y = tick::reflect(win.lo_j + r as isize, win.ny);
        // SAFETY: the caller checked that C * RL lanes from column lo_i of
        // any row lie inside `c`; half q is read only when q < 2 C.
        let p = unsafe { base.add(dom.idx(0, y)) };
        let (ta, tb) = (r < w, r >= win.dj && win.dj > 0);
        let ga = _mm256_set1_ps(if ta { gv[r] } else { 0.0 });
        let gb = _mm256_set1_ps(if tb { gv[r - win.dj] } else { 0.0 });
        // One half of the row into its two accumulators (a macro, so they
        // stay named registers); each half is loaded once, used at once.
        macro_rules! half {
            ($q:expr, $va:ident, $vb:ident) => {{
                if $q < 2 * C {
                    let x = unsafe { _mm256_loadu_ps(p.add($q * H)) };
                    if ta {
                        $va = _mm256_fmadd_ps(ga, x, $va);
                    }
                    if tb {
                        $vb = _mm256_fmadd_ps(gb, x, $vb);
                    }
                }
            }};
        }
        half!(0, a0, b0);
        half!(1, a1, b1);
        half!(2, a2, b2);
        half!(3, a3, b3);
        half!(4, a4, b4);
        half!(5, a5, b5);
    }
    let (mut s0, mut s1) = ([[0.0f32; RL]; C], [[0.0f32; RL]; C]);
    for (q, (va, vb)) in [(a0, b0), (a1, b1), (a2, b2), (a3, b3), (a4, b4), (a5, b5)].into_iter().take(2 * C).enumerate() {
        // SAFETY: each destination is H = 8 floats inside an RL-lane chunk.
        unsafe {
            _mm256_storeu_ps(s0[q / 2].as_mut_ptr().add((q % 2) * H), va);
            _mm256_storeu_ps(s1[q / 2].as_mut_ptr().add((q % 2) * H), vb);
        }
    }
    window_dots(g, win, &s0, &s1)
}

/// The weight with which a unit at site `s` reaches site `i` under the
/// one-sided taps `g` (`g[0] ..= g[h]`) with mirror edges on `0..n`: the sum
/// over the window's offsets whose mirrored site is `s`.
fn mirrored_tap(g: &[f32], i: usize, s: usize, n: usize) -> f32 {
    let h = g.len() - 1;
    if i >= h && i + h < n {
        // No mirror image within reach.
        return if i.abs_diff(s) <= h { g[i.abs_diff(s)] } else { 0.0 };
    }
    // The positions x = i + d (|d| <= h) that fold onto s are its images
    // s + 2kn and -1 - s + 2kn (never both: 2s + 1 is odd). They are
    // visited in increasing x, so the taps are added in the order of a scan
    // over d (`mirrored_tap_scan`, the same bits), without a reflect per
    // offset (37 of them per tap near an edge, most of a batched read's
    // deposit term there).
    let (lo, hi, p) = (i as isize - h as isize, (i + h) as isize, 2 * n as isize);
    let first = |r: isize| lo + (r - lo).rem_euclid(p);
    let (mut a, mut b) = (first(s as isize), first(-1 - s as isize));
    let mut w = 0.0;
    loop {
        let x = a.min(b);
        if x > hi {
            return w;
        }
        w += g[(x - i as isize).unsigned_abs()];
        if a < b {
            a += p;
        } else {
            b += p;
        }
    }
}

/// [`mirrored_tap`] by the definition: a scan over the window's offsets.
#[cfg(test)]
fn mirrored_tap_scan(g: &[f32], i: usize, s: usize, n: usize) -> f32 {
    let h = g.len() as isize - 1;
    let mut w = 0.0;
    for d in -h..=h {
        if tick::reflect(i as isize + d, n) == s {
            w += g[d.unsigned_abs()];
        }
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every vector path of the row kernel writes the same bytes and counts
    /// the same tiles as the scalar reference, at every row length (so every
    /// remainder) and with values around the cutoff.
    /// The images' walk gives the bits of the scan over offsets, for sites
    /// near either edge or both, lattices narrower than the kernel and
    /// kernels of several widths.
    #[test]
    fn mirrored_tap_equals_the_scan() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        for sigma2 in [1.0, 5.22, 20.9] {
            let k = TickKernel::new(sigma2, 0.97);
            for g in [&k.gx, &k.gy] {
                let g: Vec<f32> = g.iter().map(|&v| v * (1.0 + rng.random::<f32>())).collect();
                for n in [1usize, 2, 3, 5, 8, 17, 40, 100] {
                    for i in 0..n {
                        for s in 0..n {
                            let (a, b) = (mirrored_tap(&g, i, s, n), mirrored_tap_scan(&g, i, s, n));
                            assert_eq!(a.to_bits(), b.to_bits(), "sigma2 {sigma2} n {n} i {i} s {s}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn row_kernel_paths_agree_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (mut above_total, mut sites) = (0usize, 0usize);
        for n in 1..=100usize {
            let row = |rng: &mut rand_chacha::ChaCha8Rng| -> Vec<f32> { (0..n + 2).map(|_| rng.random_range(0.0f32..0.004)).collect() };
            let (up, mid, dn) = (row(&mut rng), row(&mut rng), row(&mut rng));
            let cc: Vec<f32> = (0..n).map(|_| rng.random_range(0.0f32..0.1)).collect();
            let tiles = n.div_ceil(TILE);
            let (mut want, mut want_above) = (vec![0.0f32; n], vec![0u32; tiles]);
            row_scalar(&up, &mid, &dn, &cc, &mut want, 0.07, 0.02, 0.001, &mut want_above, true, 0);
            #[cfg(target_arch = "x86_64")]
            for path in 0..2 {
                let (mut got, mut above) = (vec![0.0f32; n], vec![0u32; tiles]);
                // SAFETY: each path runs only where the CPU has its features.
                let done = unsafe {
                    match path {
                        0 if std::arch::is_x86_feature_detected!("avx512f") => simd::row_avx512(&up, &mid, &dn, &cc, &mut got, 0.07, 0.02, 0.001, &mut above, true),
                        1 if std::arch::is_x86_feature_detected!("avx2") => simd::row_avx2(&up, &mid, &dn, &cc, &mut got, 0.07, 0.02, 0.001, &mut above, true),
                        _ => 0,
                    }
                };
                row_scalar(&up, &mid, &dn, &cc, &mut got, 0.07, 0.02, 0.001, &mut above, true, done);
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got), bits(&want), "path {path}, n = {n}");
                assert_eq!(above, want_above, "path {path}, n = {n}");
            }
            // The two-row kernel against the scalar reference on both rows.
            let below = row(&mut rng);
            let cc1: Vec<f32> = (0..n).map(|_| rng.random_range(0.0f32..0.1)).collect();
            let (mut got0, mut got1, mut pair_above) = (vec![0.0f32; n], vec![0.0f32; n], vec![0u32; tiles]);
            row_pair_kernel([&up, &mid, &dn, &below], [&cc, &cc1], [&mut got0, &mut got1], 1.0, 0.001, &mut pair_above, true);
            // With r = 1 the weights are exactly W_EDGE and W_CORNER.
            let (mut ref0, mut ref1, mut ref_above) = (vec![0.0f32; n], vec![0.0f32; n], vec![0u32; tiles]);
            row_scalar(&up, &mid, &dn, &cc, &mut ref0, W_EDGE, W_CORNER, 0.001, &mut ref_above, true, 0);
            row_scalar(&mid, &dn, &below, &cc1, &mut ref1, W_EDGE, W_CORNER, 0.001, &mut ref_above, true, 0);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!((bits(&got0), bits(&got1)), (bits(&ref0), bits(&ref1)), "pair, n = {n}");
            assert_eq!(pair_above, ref_above, "pair counts, n = {n}");
            above_total += want_above.iter().sum::<u32>() as usize;
            sites += n;
        }
        let frac = above_total as f64 / sites as f64;
        assert!((0.1..0.9).contains(&frac), "the data must straddle the cutoff ({frac})");
    }

    /// Modified Bessel function K0 (Abramowitz & Stegun 9.8.5-9.8.6).
    fn bessel_k0(x: f64) -> f64 {
        if x <= 2.0 {
            let t = x * x / 4.0;
            let i0 = {
                let t = (x / 3.75).powi(2);
                1.0 + t * (3.5156229 + t * (3.0899424 + t * (1.2067492 + t * (0.2659732 + t * (0.0360768 + t * 0.0045813)))))
            };
            -(x / 2.0).ln() * i0 - 0.57721566
                + t * (0.42278420 + t * (0.23069756 + t * (0.03488590 + t * (0.00262698 + t * (0.00010750 + t * 0.0000074)))))
        } else {
            let t = 2.0 / x;
            (-x).exp() / x.sqrt()
                * (1.25331414 + t * (-0.07832358 + t * (0.02189568 + t * (-0.01062446 + t * (0.00587872 + t * (-0.00251540 + t * 0.00053208))))))
        }
    }

    #[test]
    fn k0_reference_values() {
        assert!((bessel_k0(0.5) - 0.9244190712).abs() < 1e-6);
        assert!((bessel_k0(1.0) - 0.4210244382).abs() < 1e-6);
        assert!((bessel_k0(3.0) - 0.0347395044).abs() < 1e-6);
    }

    /// Sample along a ray from the source at angle `deg`.
    fn ray(dom: &Domain, c: &[f32], cx: f64, cy: f64, deg: f64, r: f64) -> f64 {
        let a = deg.to_radians();
        sample(dom, c, cx + r * a.cos(), cy + r * a.sin()).0
    }

    #[test]
    fn point_source_matches_k0_and_is_isotropic() {
        // D = 1 a0^2/s, lambda = 0.01/s: screening length 10 a0.
        let n = 161;
        let dom = Domain::new(n, n, |_, _| false);
        let (d, lambda, q) = (1.0, 0.01, 1.0);
        let c = steady_state(&dom, d, lambda, &[(80.5, 80.5, q)]);
        let (cx, cy) = (80.5, 80.5);
        let ell = (d / lambda as f64).sqrt();
        for r in [3.0, 5.0, 10.0, 20.0, 30.0] {
            let exact = q / (2.0 * std::f64::consts::PI * d) * bessel_k0(r / ell);
            let along = [0.0, 30.0, 45.0].map(|deg| ray(&dom, &c, cx, cy, deg, r));
            for (k, v) in along.iter().enumerate() {
                let rel = (v - exact).abs() / exact;
                assert!(rel < 0.02, "r={r} dir={k}: {v} vs K0 {exact} ({rel:.4})");
            }
            let spread = (along.iter().cloned().fold(f64::MIN, f64::max) - along.iter().cloned().fold(f64::MAX, f64::min)) / exact;
            assert!(spread < 0.02, "r={r}: anisotropy {spread:.4}");
        }
    }

    /// A field advanced by the tick propagator, with a kernel of variance
    /// `sigma2` and decay `decay` per tick.
    fn propagated(dom: &Domain, sigma2: f64, decay: f64, cutoff: f32) -> Field {
        let mut f = Field::new(dom, 0.29, 0.0, cutoff);
        assert!(f.use_tick_kernel(dom, TickKernel::new(sigma2, decay)));
        f
    }

    /// Free-space heat kernel in lattice units: mass 1 at the origin after
    /// per-axis variance `var`.
    fn gauss2(r2: f64, var: f64) -> f64 {
        (-r2 / (2.0 * var)).exp() / (2.0 * std::f64::consts::PI * var)
    }

    #[test]
    fn tick_propagator_is_the_continuous_heat_kernel() {
        // D = 10 um^2/s, a0 = 10 um, tick 26.1 s: the runs' default kernel.
        let n = 121;
        let dom = Domain::new(n, n, |_, _| false);
        let (sigma2, lambda_tau) = (2.0 * 0.1 * 26.1, 0.0005 * 26.1);
        let mut f = propagated(&dom, sigma2, (-lambda_tau as f64).exp(), 0.0);
        f.add(&dom, 60, 60, 1.0);
        let ticks = 12;
        for _ in 0..ticks {
            f.advance(&dom, 9);
        }
        let var = ticks as f64 * sigma2;
        let decay = (-(ticks as f64) * lambda_tau).exp();
        let mut mass = 0.0f64;
        for j in 0..n {
            for i in 0..n {
                mass += f.at(&dom, i, j) as f64;
            }
        }
        assert!((mass / decay - 1.0).abs() < 1e-5, "mass {mass} vs {decay}");
        // Every site within three standard deviations, and all directions
        // alike (0, 30, 45 degrees at equal radii).
        let mut worst: f64 = 0.0;
        for j in 0..n {
            for i in 0..n {
                let r2 = ((i as f64 - 60.0).powi(2) + (j as f64 - 60.0).powi(2)) as f64;
                if r2 <= 9.0 * var {
                    let exact = decay * gauss2(r2, var);
                    worst = worst.max((f.at(&dom, i, j) as f64 / exact - 1.0).abs());
                }
            }
        }
        assert!(worst < 0.01, "worst relative deviation from the heat kernel {worst}");
        // A deposit in the corner cell: the continuous no-flux solution is the
        // deposit plus its three mirror images in the faces x = 0 and y = 0.
        let mut g = propagated(&dom, sigma2, (-lambda_tau as f64).exp(), 0.0);
        g.add(&dom, 0, 0, 1.0);
        for _ in 0..ticks {
            g.advance(&dom, 9);
        }
        let mut worst_corner: f64 = 0.0;
        for j in 0..n {
            for i in 0..n {
                let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
                if x * x + y * y <= 9.0 * var {
                    let images: f64 = [(0.5, 0.5), (-0.5, 0.5), (0.5, -0.5), (-0.5, -0.5)].iter().map(|(u, v)| gauss2((x - u) * (x - u) + (y - v) * (y - v), var)).sum();
                    worst_corner = worst_corner.max((g.at(&dom, i, j) as f64 / (decay * images) - 1.0).abs());
                }
            }
        }
        assert!(worst_corner < 0.01, "corner deposit vs mirror images: {worst_corner}");
        for r in [4.0, 8.0, 12.0] {
            let along = [0.0, 30.0, 45.0].map(|deg| ray(&dom, &f.c, 60.5, 60.5, deg, r));
            let exact = decay * gauss2(r * r, var);
            for v in along {
                assert!((v / exact - 1.0).abs() < 0.02, "r={r}: {v} vs {exact}");
            }
        }
    }

    /// The AVX-512 read windows (in place and gathered) write the same
    /// bytes as the portable ones, inside the plane and across every edge.
    #[test]
    fn read_window_paths_agree_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        // Windows the in-place mirrored path took (past one side).
        let mut mirrored = 0;
        for (nx, ny) in [(150usize, 97usize), (40, 23), (9, 7)] {
            let dom = Domain::new(nx, ny, |_, _| false);
            let mut c = vec![0.0f32; dom.open.len()];
            for j in 0..ny {
                for i in 0..nx {
                    c[dom.idx(i, j)] = rng.random_range(0.0..2.0);
                }
            }
            // Up to 16 ticks, the widest batch the parameters allow (its
            // windows of 74 columns overran the mirrored path's four chunks),
            // and the two narrowest kernels served (a short tick or slow
            // diffusion: per-tick variance 1 and 2 sites^2), whose windows
            // take the fewest chunks.
            let kernels: Vec<(f64, f64)> =
                [tick::MIN_SIGMA2, 2.0].into_iter().map(|s2| (s2, 0.99)).chain([1usize, 2, 3, 4, 6, 16].into_iter().map(|a| (a as f64 * 5.22, 0.97f64.powi(a as i32)))).collect();
            for (s2, decay) in kernels {
                let a = s2 / 5.22;
                let k = TickKernel::new(s2, decay);
                let two = |g: &[f32]| (0..=2 * k.h).map(|m| g[m.abs_diff(k.h)]).collect::<Vec<f32>>();
                let (g, gv) = (two(&k.gx), two(&k.gy));
                for _ in 0..200 {
                    let (i0, j0) = (rng.random_range(0..nx - 1), rng.random_range(0..ny - 1));
                    let win = Window { lo_i: i0 as isize - k.h as isize, lo_j: j0 as isize - k.h as isize, di: 1, dj: 1, nx, ny };
                    let (fast, slow) = (window_sums(&dom, &c, &win, &g, &gv), window_sums_portable(&dom, &c, &win, &g, &gv));
                    assert_eq!(fast.map(f32::to_bits), slow.map(f32::to_bits), "{nx} x {ny}, {a} ticks, block at ({i0}, {j0})");
                    #[cfg(target_arch = "x86_64")]
                    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                        // SAFETY: AVX2 and FMA are present (checked).
                        let avx2 = unsafe { window_sums_avx2(&dom, &c, &win, &g, &gv) };
                        assert_eq!(avx2.map(f32::to_bits), slow.map(f32::to_bits), "avx2: {nx} x {ny}, {a} ticks, block at ({i0}, {j0})");
                    }
                    #[cfg(target_arch = "x86_64")]
                    if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma") {
                        // SAFETY: AVX-512F and FMA are present (checked).
                        if let Some(v) = unsafe { window_sums_mirrored_avx512(&dom, &c, &win, &g, &gv) } {
                            assert_eq!(v.map(f32::to_bits), slow.map(f32::to_bits), "mirrored: {nx} x {ny}, {a} ticks, block at ({i0}, {j0})");
                            mirrored += 1;
                        }
                    }
                }
            }
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma") {
            assert!(mirrored > 100, "only {mirrored} windows took the mirrored path");
        }
    }

    /// Batched propagation reads what propagating every tick would give:
    /// deposits at every age of a batch, near edges and corners and in the
    /// open, read (values and gradients) at every age, on a lattice whose
    /// activity comes and goes; and the threshold shortcut never hides a
    /// value above its floor.
    #[test]
    fn batched_propagation_reads_what_every_tick_gives() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (nx, ny) = (150, 97);
        let dom = Domain::new(nx, ny, |_, _| false);
        let (sigma2, decay) = (5.22, (-0.001f64 * 26.1).exp());
        for every in [2usize, 4, 5] {
            let mut plain = propagated(&dom, sigma2, decay, 1e-4);
            let mut batched = propagated(&dom, sigma2, decay, 1e-4);
            let kernels = (1..=every).map(|a| TickKernel::new(a as f64 * sigma2, decay.powi(a as i32))).collect();
            assert!(batched.batch_ticks(&dom, kernels));
            let (mut worst, mut checked, mut shortcut) = (0.0f64, 0, 0);
            for tick in 0..60 {
                // A burst of deposits early on and another later, so tiles
                // switch on and off.
                let n = if tick < 8 || (30..34).contains(&tick) { 3 } else { 0 };
                for _ in 0..n {
                    let (x, y) = match rng.random_range(0..4) {
                        0 => (rng.random_range(0.0..3.0), rng.random_range(0.0..3.0)),
                        1 => (nx as f64 - rng.random_range(0.0..3.0), rng.random_range(0.0..ny as f64)),
                        _ => (rng.random_range(0.0..nx as f64), rng.random_range(0.0..ny as f64)),
                    };
                    let q = rng.random_range(0.5..5.0);
                    plain.add_at(&dom, x, y, q);
                    batched.add_at(&dom, x, y, q);
                }
                for _ in 0..40 {
                    let (x, y) = (rng.random_range(0.0..nx as f64), rng.random_range(0.0..ny as f64));
                    let (va, ga) = plain.sample(&dom, x, y);
                    let (vb, gb) = batched.sample(&dom, x, y);
                    // Relative to the value, and absolute to two cutoffs
                    // (2e-3 of value + 0.1): a tile whose values fell below
                    // the cutoff is dropped at the next propagation, which
                    // comes later under batching; and the truncated tails
                    // of one k-tick kernel and of k one-tick kernels differ
                    // by a few 1e-6 far out.
                    let scale = va.abs() + 0.1;
                    worst = worst.max((va - vb).abs() / scale).max((ga[0] - gb[0]).abs() / scale).max((ga[1] - gb[1]).abs() / scale);
                    checked += 1;
                    let floor = va * rng.random_range(0.5..1.5);
                    let v = batched.value_if_above(&dom, x, y, floor);
                    if v == 0.0 && vb > 0.0 {
                        shortcut += 1;
                        assert!(vb <= floor, "shortcut hid {vb} above floor {floor}");
                    } else {
                        assert_eq!(v, vb);
                    }
                }
                plain.advance(&dom, 9);
                batched.advance(&dom, 9);
            }
            assert!(checked == 2400 && shortcut > 0, "every {every}: {shortcut} shortcuts");
            assert!(worst < 2e-3, "every {every}: worst relative difference {worst}");
            eprintln!("every {every}: worst {worst:.2e}, {shortcut} of {checked} threshold reads spared");
        }
    }

    #[test]
    fn cached_reads_are_the_reads() {
        // Readers that stay on their sites for a while, move, jump across a
        // propagation or stand at an edge read through their caches exactly
        // (bit for bit) what an uncached read gives, at every age, with
        // deposits waiting and tiles switching on and off.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (nx, ny) = (120, 90);
        let dom = Domain::new(nx, ny, |_, _| false);
        let (sigma2, decay) = (5.22, (-0.001f64 * 26.1).exp());
        for every in [3usize, 4, 9] {
            let mut f = propagated(&dom, sigma2, decay, 1e-4);
            assert!(f.batch_ticks(&dom, (1..=every).map(|a| TickKernel::new(a as f64 * sigma2, decay.powi(a as i32))).collect()));
            let mut readers: Vec<([f64; 2], ReadCache)> = (0..30)
                .map(|k| {
                    let edge = k % 5 == 0;
                    let x = if edge { rng.random_range(0.0..2.0) } else { rng.random_range(0.0..nx as f64) };
                    ([x, rng.random_range(0.0..ny as f64)], ReadCache::default())
                })
                .collect();
            let (mut hits, mut reads) = (0, 0);
            for tick in 0..40 {
                if tick < 6 || tick % 7 == 0 {
                    for _ in 0..4 {
                        let (x, y) = (rng.random_range(0.0..nx as f64), rng.random_range(0.0..ny as f64));
                        f.add_at(&dom, x, y, rng.random_range(0.5..5.0));
                    }
                }
                for (pos, cache) in &mut readers {
                    // Most stay on their cell; some move within it or out of it.
                    match rng.random_range(0..10) {
                        0 => *pos = [(pos[0] + 1.3).min(nx as f64 - 0.01), pos[1]],
                        1 => pos[1] = (pos[1] + 0.2).min(ny as f64 - 0.01),
                        _ => {}
                    }
                    let b = f.batch.as_ref().unwrap();
                    if b.age > 0 && cache.holds(b, stencil_of(&dom, pos[0], pos[1]).0) {
                        hits += 1;
                    }
                    let (v, g) = f.sample(&dom, pos[0], pos[1]);
                    let (vc, gc) = f.sample_cached(&dom, pos[0], pos[1], cache);
                    assert_eq!((v.to_bits(), g.map(f64::to_bits)), (vc.to_bits(), gc.map(f64::to_bits)), "every {every}, tick {tick}");
                    reads += 1;
                }
                f.advance(&dom, 9);
            }
            // The cache is used (every ages after the first of a round).
            eprintln!("every {every}: {hits} of {reads} reads from the cache");
            assert!(hits * every * 2 > reads * (every - 2), "every {every}: {hits} hits in {reads} reads");
        }
    }

    #[test]
    fn tick_propagator_agrees_with_explicit_steps() {
        let n = 90;
        let dom = Domain::new(n, n, |_, _| false);
        let (r, lambda_dt) = (0.29f32, 0.0005 * 2.9);
        let mut steps = Field::new(&dom, r, lambda_dt as f32, 0.0);
        let mut tick = propagated(&dom, 2.0 * r as f64 * 9.0, (-9.0 * lambda_dt as f64).exp(), 0.0);
        // One deposit in the middle, one beside an edge and one in a corner.
        for f in [&mut steps, &mut tick] {
            f.add(&dom, 45, 45, 1.0);
            f.add(&dom, 1, 40, 1.0);
            f.add(&dom, 0, 0, 1.0);
        }
        for _ in 0..20 {
            steps.advance(&dom, 9);
            tick.advance(&dom, 9);
        }
        // Within two standard deviations of a deposit (20 ticks: sigma = 10.2
        // sites).
        let reach2 = 4.0 * 20.0 * 2.0 * r as f64 * 9.0;
        let (mut worst, mut worst_inside): (f64, f64) = (0.0, 0.0);
        let (mut m1, mut m2) = (0.0f64, 0.0f64);
        for j in 0..n {
            for i in 0..n {
                let (a, b) = (steps.at(&dom, i, j) as f64, tick.at(&dom, i, j) as f64);
                m1 += a;
                m2 += b;
                let near = [(45.0, 45.0), (1.0, 40.0), (0.0, 0.0)].iter().any(|(x, y)| (i as f64 - x).powi(2) + (j as f64 - y).powi(2) <= reach2);
                if near {
                    let rel = (a / b - 1.0).abs();
                    worst = worst.max(rel);
                    if (i as f64 - 45.0).powi(2) + (j as f64 - 45.0).powi(2) <= reach2 {
                        worst_inside = worst_inside.max(rel);
                    }
                }
            }
        }
        // The explicit steps are consistent, not exact; they conserve the
        // same mass. (Far out they fall behind: 14% short at three standard
        // deviations of a corner deposit, where the propagator still matches
        // the continuous solution.)
        assert!(worst_inside < 0.01, "explicit steps vs propagator, interior: {worst_inside}");
        // Along the edges the explicit scheme is off by a few per cent: its
        // no-flux rule drops the diagonal fluxes through a wall, which the
        // mirror images (the continuous Neumann solution, tested below) keep.
        assert!(worst < 0.06, "explicit steps vs propagator, at the edges: {worst}");
        // Explicit decay is first order: (1 - lambda dt)^n, not exp(-lambda n dt).
        let euler = (180.0 * (1.0 - lambda_dt as f64).ln() + 180.0 * lambda_dt as f64).exp();
        assert!((m1 / m2 / euler - 1.0).abs() < 1e-5, "mass {m1} vs {m2}");
    }

    /// The tiled propagator equals a dense separable convolution with mirror
    /// edges, over several ticks with deposits in between, on a lattice
    /// where most tiles stay inactive and tile runs end inside the lattice.
    #[test]
    fn tiled_propagator_equals_a_dense_convolution() {
        // Rows read in place (wider than COPY_ROWS_UP_TO), rows copied
        // whole, one-tile rows that are all edge, and a lattice narrower
        // than the kernel, whose mirror images fold twice.
        assert!(450 > COPY_ROWS_UP_TO && 150 <= COPY_ROWS_UP_TO);
        for (nx, ny) in [(450usize, 40usize), (150, 110), (40, 33), (12, 7)] {
            let dom = Domain::new(nx, ny, |_, _| false);
            let k = TickKernel::new(5.22, 0.98);
            let mut f = propagated(&dom, 5.22, 0.98, 0.0);
            let mut dense = vec![0.0f64; nx * ny];
            let conv = |src: &[f64], g: &[f32], horizontal: bool| -> Vec<f64> {
                let mut out = vec![0.0f64; nx * ny];
                for j in 0..ny {
                    for i in 0..nx {
                        let mut v = g[0] as f64 * src[j * nx + i];
                        for (q, &gq) in g.iter().enumerate().skip(1) {
                            let (a, b) = if horizontal {
                                (j * nx + tick::reflect(i as isize - q as isize, nx), j * nx + tick::reflect(i as isize + q as isize, nx))
                            } else {
                                (tick::reflect(j as isize - q as isize, ny) * nx + i, tick::reflect(j as isize + q as isize, ny) * nx + i)
                            };
                            v += gq as f64 * (src[a] + src[b]);
                        }
                        out[j * nx + i] = v;
                    }
                }
                out
            };
            let deposits = [[(5usize, 5usize, 1.0f32), (140, 100, 2.0)], [(70, 3, 0.5), (149, 50, 1.0)], [(20, 90, 1.5), (449, 60, 0.25)]];
            for round in deposits {
                for (i, j, a) in round {
                    let (i, j) = (i % nx, j % ny);
                    f.add(&dom, i, j, a);
                    dense[j * nx + i] += a as f64;
                }
                for _ in 0..3 {
                    f.advance(&dom, 9);
                    dense = conv(&conv(&dense, &k.gx, true), &k.gy, false);
                }
            }
            let peak = dense.iter().cloned().fold(0.0, f64::max);
            for j in 0..ny {
                for i in 0..nx {
                    let (a, b) = (f.at(&dom, i, j) as f64, dense[j * nx + i]);
                    assert!((a - b).abs() <= 1e-5 * peak, "{nx} x {ny} ({i}, {j}): tiled {a} vs dense {b}");
                }
            }
        }
    }

    #[test]
    fn barrier_domains_keep_the_explicit_steps() {
        let dom = Domain::new(40, 40, |i, _| i == 20);
        let mut f = Field::new(&dom, 0.25, 0.0, 0.0);
        assert!(!f.use_tick_kernel(&dom, TickKernel::new(4.5, 1.0)));
    }

    #[test]
    fn time_stepping_converges_to_the_steady_state() {
        let n = 64;
        let dom = Domain::new(n, n, |i, j| i == 40 && j > 10);
        let (dt, d, lambda) = (0.25, 1.0, 0.05);
        let mut f = Field::new(&dom, (d * dt) as f32, (lambda * dt) as f32, 0.0);
        let steady = steady_state(&dom, d, lambda, &[(20.5, 30.5, 1.0)]);
        for _ in 0..4000 {
            f.add(&dom, 20, 30, dt as f32);
            f.step(&dom, true);
        }
        // Emission is added before each step, so the source cell itself lags
        // the continuous steady state by exactly one step's emission.
        let src = dom.idx(20, 30);
        assert!(((f.c[src] + dt as f32) - steady[src]).abs() < 1e-3 * steady[src]);
        let mut worst: f64 = 0.0;
        for j in 0..n {
            for i in 0..n {
                let k = dom.idx(i, j);
                if k != src && steady[k] > 1e-3 {
                    worst = worst.max(((f.c[k] - steady[k]) / steady[k]).abs() as f64);
                }
            }
        }
        assert!(worst < 1e-3, "worst relative deviation {worst}");
    }

    #[test]
    fn barrier_blocks_and_edges_conserve_mass() {
        let n = 24;
        // A full wall at i = 12: nothing may cross it.
        let dom = Domain::new(n, n, |i, _| i == 12);
        let mut f = Field::new(&dom, 0.25, 0.0, 0.0);
        f.add(&dom, 10, 10, 100.0);
        for _ in 0..3000 {
            f.step(&dom, true);
        }
        let mut left = 0.0f64;
        let mut right = 0.0f64;
        for j in 0..n {
            for i in 0..n {
                let v = f.at(&dom, i, j) as f64;
                if i < 12 { left += v } else { right += v }
            }
        }
        assert!(right == 0.0, "leaked {right}");
        assert!((left - 100.0).abs() < 1e-2, "mass {left}");
        // Reached equilibrium on its side: nearly uniform.
        let a = f.at(&dom, 0, 0);
        let b = f.at(&dom, 11, 23);
        assert!(((a - b) / a).abs() < 0.05, "{a} vs {b}");
    }

    #[test]
    fn tiles_switch_off_and_on() {
        let dom = Domain::new(100, 100, |_, _| false);
        let mut f = Field::new(&dom, 0.25, 0.2, 1e-6);
        assert!(!f.any_active());
        f.add(&dom, 50, 50, 1.0);
        assert!(f.any_active());
        for _ in 0..400 {
            f.step(&dom, true);
        }
        assert!(!f.any_active(), "a fast-decaying quantum must fade out");
        assert!(f.c.iter().all(|&v| v == 0.0));
        let mut g = propagated(&dom, 4.5, (-0.2f64 * 9.0).exp(), 1e-6);
        g.add(&dom, 50, 50, 1.0);
        for _ in 0..40 {
            g.advance(&dom, 9);
        }
        assert!(!g.any_active(), "a fast-decaying quantum must fade out");
        assert!(g.c.iter().all(|&v| v == 0.0));
    }

    /// The remembered steady state is the computed one, and a change of any
    /// part of the key (a source, lambda, the mask) is not served from it.
    #[test]
    fn cached_steady_state_is_the_steady_state() {
        let dom = Domain::new(40, 30, |_, _| false);
        let walled = Domain::new(40, 30, |i, j| i == 20 && j < 25);
        let src = [(10.5, 7.5, 1.0), (30.25, 20.0, 0.5)];
        let moved = [(10.5, 7.5, 1.0), (30.25, 21.0, 0.5)];
        for _ in 0..2 {
            for (dm, s, l) in [(&dom, &src[..], 0.01), (&dom, &moved[..], 0.01), (&dom, &src[..], 0.02), (&walled, &src[..], 0.01)] {
                let want = steady_state(dm, 1.0, l, s);
                assert_eq!(steady_state_cached(dm, 1.0, l, s), want);
            }
        }
    }

    /// A reference for [`steady_state`]: plain Jacobi-preconditioned
    /// conjugate gradients, serial, to a relative residual of 1e-12.
    fn steady_state_reference(dom: &Domain, d: f64, lambda: f64, sources: &[(f64, f64, f64)]) -> Vec<f64> {
        let (n, s) = (dom.open.len(), dom.stride);
        let diag: Vec<f64> = (0..n).map(|k| if dom.open[k] != 0.0 { d * dom.wsum[k] as f64 + lambda } else { 1.0 }).collect();
        let (we, wc) = (d * W_EDGE as f64, d * W_CORNER as f64);
        let apply = |x: &[f64], y: &mut [f64]| {
            for k in s + 1..n - s - 1 {
                let e = x[k - 1] + x[k + 1] + x[k - s] + x[k + s];
                let c = x[k - s - 1] + x[k - s + 1] + x[k + s - 1] + x[k + s + 1];
                y[k] = dom.open[k] as f64 * (diag[k] * x[k] - (we * e + wc * c));
            }
        };
        let mut r = vec![0.0f64; n];
        for &(x, y, q) in sources {
            let (w, m) = deposit_weights(dom, x, y);
            for &(i, j, f) in &w[..m] {
                r[dom.idx(i, j)] += q * f;
            }
        }
        let bnorm = dot(&r, &r).sqrt();
        let mut x = vec![0.0f64; n];
        let mut z: Vec<f64> = r.iter().zip(&diag).map(|(r, d)| r / d).collect();
        let mut p = z.clone();
        let mut ap = vec![0.0f64; n];
        let mut rz = dot(&r, &z);
        for _ in 0..100_000 {
            apply(&p, &mut ap);
            let alpha = rz / dot(&p, &ap);
            for k in 0..n {
                x[k] += alpha * p[k];
                r[k] -= alpha * ap[k];
                z[k] = r[k] / diag[k];
            }
            if dot(&r, &r).sqrt() <= 1e-12 * bnorm {
                break;
            }
            let rz_new = dot(&r, &z);
            for k in 0..n {
                p[k] = z[k] + rz_new / rz * p[k];
            }
            rz = rz_new;
        }
        x
    }

    /// Sources at random positions, and a domain with walls and gaps that
    /// split coarse aggregates and touch the lattice edges, and single
    /// blocked cells.
    fn solver_case(nx: usize, ny: usize, count: usize) -> (Domain, Vec<(f64, f64, f64)>) {
        let dom = Domain::new(nx, ny, |i, j| (i % 37 == 20 && j % 50 > 6) || (j == 70 && i > 30) || (i % 9 == 4 && j % 9 == 4 && i > 200));
        let mut s = 99u64;
        let mut rnd = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let sources = (0..count).map(|_| (rnd() * nx as f64, rnd() * ny as f64, 0.5 + rnd())).collect();
        (dom, sources)
    }

    #[test]
    fn steady_state_matches_a_plain_jacobi_solve() {
        let (dom, sources) = solver_case(230, 150, 60);
        for (d, lambda) in [(0.1, 0.0005), (1.0, 0.05), (0.1, 0.02)] {
            let want = steady_state_reference(&dom, d, lambda, &sources);
            let got = steady_state(&dom, d, lambda, &sources);
            let top = want.iter().cloned().fold(0.0, f64::max);
            for (k, (&g, &w)) in got.iter().zip(&want).enumerate() {
                if dom.open[k] == 0.0 {
                    assert_eq!(g, 0.0);
                } else {
                    // f32 rounding, plus a residual of 1e-9 times the condition number.
                    assert!((g as f64 - w).abs() <= 2e-7 * w.abs() + 1e-7 * top, "d {d} lambda {lambda} site {k}: {g} vs {w}");
                }
            }
        }
    }

    #[test]
    fn steady_state_does_not_depend_on_the_thread_count() {
        // Many chunks of rows (19) and coarse blocks, barriers, and a short
        // last chunk.
        let (dom, sources) = solver_case(300, 290, 200);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| steady_state(&dom, 0.1, 0.0005, &sources))
        };
        let one = run(1);
        assert!(one.iter().any(|&v| v > 0.0));
        for threads in [2, 3, 8] {
            let other = run(threads);
            assert!(one.iter().zip(&other).all(|(a, b)| a.to_bits() == b.to_bits()), "{threads} threads");
        }
    }

    /// `value_at` skips inactive tiles and still returns the bilinear
    /// sample bit for bit, with either way of advancing, as the field
    /// spreads and fades (positions include tile borders and lattice edges).
    #[test]
    fn value_at_equals_the_sample_everywhere() {
        let dom = Domain::new(150, 90, |_, _| false);
        for prop in [false, true] {
            let mut f = if prop { propagated(&dom, 4.5, (-0.05f64 * 9.0).exp(), 1e-6) } else { Field::new(&dom, 0.25, 0.05, 1e-6) };
            f.add(&dom, 40, 31, 1.0);
            f.add(&dom, 149, 0, 0.5);
            let (mut skipped, mut read) = (0, 0);
            for tick in 0..30 {
                f.advance(&dom, 9);
                for k in 0..400 {
                    let (x, y) = ((k * 37 % 1510) as f64 * 0.1, (k * 53 % 905) as f64 * 0.1);
                    let want = sample(&dom, &f.c, x, y).0;
                    let got = f.value_at(&dom, x, y);
                    assert_eq!(got.to_bits(), want.to_bits(), "prop {prop} tick {tick} at ({x}, {y})");
                    if want == 0.0 { skipped += 1 } else { read += 1 }
                }
            }
            assert!(skipped > 0 && read > 0, "both cases exercised: {skipped} zero, {read} nonzero");
        }
    }
}
