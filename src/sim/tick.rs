//! The exact propagator of one walker tick for a barrier-free lattice.
//!
//! Between two walker ticks nothing is deposited into the transient fields
//! and nobody reads them, so the only thing a run needs is the field one tick
//! later. Without barriers that is a convolution with the heat kernel of the
//! continuous equation, `exp(-lambda tau) G_sigma`, with
//! `sigma^2 = 2 D tau / a0^2` per axis, and the no-flux edges are mirror
//! images (the edge lies on the cell faces, so site `-1 - k` mirrors site
//! `k`). The Gaussian is separable: a horizontal pass, then a vertical one,
//! with the decay folded into the vertical taps.
//!
//! Against the explicit nine-point steps it replaces (nine per tick by
//! default), this makes two passes over the data instead of nine with
//! about the same arithmetic (19 taps a pass against nine stencils), and
//! `selfwire bench sim` measures it 2.3x faster; it is also exact where
//! the steps are only consistent: their per-tick error in the
//! short-wavelength modes that point deposits excite is gone. The taps are the sampled Gaussian, truncated
//! where the two-sided tail mass drops below [`TAIL`] and renormalised, so
//! mass is conserved to rounding; the sampled width is widened slightly so
//! the taps' variance is `sigma^2` exactly (checked in the tests).
//!
//! Arithmetic: every output is `g0 x0`, then `+ g_k (x-k + xk)` for k = 1,
//! 2, ... as one fused multiply-add each, in single precision. A fused
//! multiply-add rounds once wherever it runs (the FMA unit on AVX-512
//! machines, the correctly rounded `fmaf` elsewhere, slower but equal), so
//! the result is byte-identical on any x86-64; the AVX-512 instantiation is
//! checked against the portable one in the tests.

/// Two-sided tail mass of the Gaussian left out by the truncation.
pub const TAIL: f64 = 1e-4;

/// The smallest per-tick variance (sites^2) the sampled Gaussian serves:
/// below it the sampling aliases (the variance comes out 6% short at 0.3)
/// and a tick is only a step or two of the explicit scheme anyway.
pub const MIN_SIGMA2: f64 = 1.0;

/// Lanes of one register-blocked chunk (four AVX-512 registers).
const CHUNK: usize = 64;

/// Lanes of one AVX-512 register: the remainder of a row is done a vector
/// at a time.
pub const LANES: usize = 16;

/// A zeroed plane of `f32` rows that each start on a 64-byte boundary (the
/// propagator's scratch: the vertical pass reads `2h + 1` rows per output
/// row, and aligned rows spare it split cache-line loads).
#[derive(Debug, Clone, Default)]
pub struct AlignedPlane {
    data: Vec<Lane>,
    /// Row stride in `f32`, a multiple of 16.
    pub stride: usize,
}

#[repr(C, align(64))]
#[derive(Debug, Clone, Copy)]
struct Lane([f32; 16]);

impl AlignedPlane {
    pub fn new(nx: usize, ny: usize) -> Self {
        let stride = nx.div_ceil(16) * 16;
        AlignedPlane { data: vec![Lane([0.0; 16]); stride / 16 * ny], stride }
    }

    pub fn as_slice(&self) -> &[f32] {
        // SAFETY: `Lane` is `repr(C)` around `[f32; 16]` (size 64, no
        // padding), so the vector is `16 * len` contiguous initialised `f32`.
        unsafe { std::slice::from_raw_parts(self.data.as_ptr().cast::<f32>(), self.data.len() * 16) }
    }

    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        // SAFETY: as in `as_slice`, borrowed mutably once.
        unsafe { std::slice::from_raw_parts_mut(self.data.as_mut_ptr().cast::<f32>(), self.data.len() * 16) }
    }
}

/// Taps of the per-tick heat kernel.
#[derive(Debug, Clone)]
pub struct TickKernel {
    /// Half-width in sites.
    pub h: usize,
    /// Horizontal taps `g_0 ..= g_h`, `g_0 + 2 sum g_k = 1`.
    pub gx: Vec<f32>,
    /// Vertical taps, the horizontal ones times `exp(-lambda tau)`.
    pub gy: Vec<f32>,
}

impl TickKernel {
    /// The kernels of 1 ..= `every` ticks for a batch (`Field::batch_ticks`)
    /// of a field whose tick has per-axis variance `sigma2` (sites^2) and
    /// which decays at rate `lambda` over ticks of `tick` (same time unit):
    /// variances add, decays multiply.
    pub fn batch(sigma2: f64, lambda: f64, tick: f64, every: usize) -> Vec<Self> {
        (1..=every).map(|a| TickKernel::new(a as f64 * sigma2, (-lambda * a as f64 * tick).exp())).collect()
    }

    /// The kernel of a tick with per-axis variance `sigma2` (sites^2) and
    /// decay factor `decay` over the tick.
    pub fn new(sigma2: f64, decay: f64) -> Self {
        assert!(sigma2 >= MIN_SIGMA2 && sigma2.is_finite() && (0.0..=1.0).contains(&decay));
        let taps = |s2: f64| {
            let raw = |k: usize| (-((k * k) as f64) / (2.0 * s2)).exp();
            // The total over all integers, to the precision that matters.
            let far = (40.0 * s2.sqrt()).ceil() as usize + 1;
            let total: f64 = raw(0) + 2.0 * (1..=far).map(raw).sum::<f64>();
            let mut h = 1;
            let mut inside = raw(0) + 2.0 * raw(1);
            while (total - inside) / total > TAIL {
                h += 1;
                inside += 2.0 * raw(h);
            }
            (0..=h).map(|k| raw(k) / inside).collect::<Vec<f64>>()
        };
        let var = |g: &[f64]| 2.0 * g.iter().enumerate().map(|(k, v)| (k * k) as f64 * v).sum::<f64>();
        // The truncation trims the variance (0.1% at sigma^2 = 2); sample a
        // slightly wider Gaussian so the taps' variance is sigma^2 exactly.
        let mut s2 = sigma2;
        let mut g = taps(s2);
        for _ in 0..20 {
            let miss = sigma2 - var(&g);
            if miss.abs() <= 1e-12 * sigma2 {
                break;
            }
            s2 += miss;
            g = taps(s2);
        }
        let h = g.len() - 1;
        TickKernel { h, gx: g.iter().map(|&v| v as f32).collect(), gy: g.iter().map(|&v| (v * decay) as f32).collect() }
    }

    /// The variance of the taps, in sites^2.
    pub fn variance(&self) -> f64 {
        let g: Vec<f64> = self.gx.iter().map(|&v| v as f64).collect();
        let mass = g[0] + 2.0 * g[1..].iter().sum::<f64>();
        2.0 * g.iter().enumerate().map(|(k, v)| (k * k) as f64 * v).sum::<f64>() / mass
    }
}

/// Site index `i` (any integer) folded into `0..n` by mirror images at the
/// cell faces `0` and `n` (repeatedly, for lattices narrower than a kernel).
#[inline]
pub fn reflect(i: isize, n: usize) -> usize {
    let m = n as isize;
    // The common cases without a division.
    if (0..m).contains(&i) {
        return i as usize;
    }
    if (-m..0).contains(&i) {
        return (-1 - i) as usize;
    }
    if (m..2 * m).contains(&i) {
        return (2 * m - 1 - i) as usize;
    }
    let p = 2 * n as isize;
    let m = i.rem_euclid(p) as usize;
    if m < n {
        m
    } else {
        2 * n - 1 - m
    }
}

/// Horizontal pass: `out[q] = g0 ext[q + h] + sum_k g_k (ext[q + h - k] +
/// ext[q + h + k])`, with `ext` the row extended by `h` sites on each side.
pub fn hpass(ext: &[f32], out: &mut [f32], g: &[f32]) {
    let h = g.len() - 1;
    assert_eq!(ext.len(), out.len() + 2 * h);
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx512f() && crate::simd::fma() {
        // SAFETY: the CPU supports AVX-512F and FMA (checked); the body is safe code.
        unsafe { hpass_avx512(ext, out, g) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx2_fma() {
        // SAFETY: the CPU supports AVX2 and FMA (checked); the body is safe code.
        unsafe { hpass_avx2(ext, out, g) };
        return;
    }
    hpass_body(ext, out, g);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn hpass_avx512(ext: &[f32], out: &mut [f32], g: &[f32]) {
    hpass_body(ext, out, g)
}

/// [`hpass_body`] for x86-64 without AVX-512 (e.g. AMD Zen 1-3): without a
/// hardware FMA in the instantiation, every `mul_add` would be a call to
/// the software `fmaf` (measured: a plan took minutes instead of seconds).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn hpass_avx2(ext: &[f32], out: &mut [f32], g: &[f32]) {
    hpass_body(ext, out, g)
}

/// The portable body, instantiated per target feature. Chunks of [`CHUNK`]
/// outputs keep their accumulators in registers across all taps; the
/// per-output order of operations is the same in chunks and in the tail.
#[inline(always)]
pub fn hpass_body(ext: &[f32], out: &mut [f32], g: &[f32]) {
    let n = out.len();
    let mut q0 = 0;
    while q0 + CHUNK <= n {
        hblock::<CHUNK>(ext, out, g, q0);
        q0 += CHUNK;
    }
    while q0 + LANES <= n {
        hblock::<LANES>(ext, out, g, q0);
        q0 += LANES;
    }
    if q0 < n {
        if n >= LANES {
            // One more whole vector ending at the row's end: the outputs it
            // recomputes get the same bits again.
            hblock::<LANES>(ext, out, g, n - LANES);
        } else {
            hblock_tail(ext, out, g, q0);
        }
    }
}

/// `W` outputs of [`hpass_body`] from `q0`, accumulated in registers.
#[inline(always)]
fn hblock<const W: usize>(ext: &[f32], out: &mut [f32], g: &[f32], q0: usize) {
    let h = g.len() - 1;
    let mut acc = [0.0f32; W];
    for (a, &x) in acc.iter_mut().zip(&ext[q0 + h..q0 + h + W]) {
        *a = g[0] * x;
    }
    for (k, &gk) in g.iter().enumerate().skip(1) {
        let (l, r) = (&ext[q0 + h - k..q0 + h - k + W], &ext[q0 + h + k..q0 + h + k + W]);
        for ((a, &x), &y) in acc.iter_mut().zip(l).zip(r) {
            *a = gk.mul_add(x + y, *a);
        }
    }
    out[q0..q0 + W].copy_from_slice(&acc);
}

/// The outputs of [`hpass_body`] from `q0` to the end of a row shorter than
/// one vector.
#[inline(always)]
fn hblock_tail(ext: &[f32], out: &mut [f32], g: &[f32], q0: usize) {
    let h = g.len() - 1;
    let tail = &mut out[q0..];
    let m = tail.len();
    for (a, &x) in tail.iter_mut().zip(&ext[q0 + h..q0 + h + m]) {
        *a = g[0] * x;
    }
    for (k, &gk) in g.iter().enumerate().skip(1) {
        let (l, r) = (&ext[q0 + h - k..q0 + h - k + m], &ext[q0 + h + k..q0 + h + k + m]);
        for ((a, &x), &y) in tail.iter_mut().zip(l).zip(r) {
            *a = gk.mul_add(x + y, *a);
        }
    }
}

/// Vertical pass: `out[q] = g0 rows[h][q] + sum_k g_k (rows[h - k][q] +
/// rows[h + k][q])`, with `rows` the `2h + 1` input rows centred on the
/// output row. With `colmax`, also raises `colmax[q]` to `out[q]` where that
/// is larger (the caller's running column maxima, from which it tells which
/// tiles still hold a value above the activity cutoff).
pub fn vpass(rows: &[&[f32]], out: &mut [f32], g: &[f32], colmax: Option<&mut [f32]>) {
    let h = g.len() - 1;
    assert!(rows.len() == 2 * h + 1 && rows.iter().all(|r| r.len() == out.len()));
    assert!(colmax.as_ref().is_none_or(|m| m.len() == out.len()));
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx512f() && crate::simd::fma() {
        // SAFETY: the CPU supports AVX-512F and FMA (checked); the body is
        // safe code.
        unsafe { vpass_avx512(rows, out, g, colmax) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx2_fma() {
        // SAFETY: the CPU supports AVX2 and FMA (checked); the body is safe code.
        unsafe { vpass_avx2(rows, out, g, colmax) };
        return;
    }
    vpass_body(rows, out, g, colmax);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn vpass_avx512(rows: &[&[f32]], out: &mut [f32], g: &[f32], colmax: Option<&mut [f32]>) {
    vpass_body(rows, out, g, colmax)
}

/// [`vpass_body`] for x86-64 without AVX-512 (see [`hpass_avx2`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn vpass_avx2(rows: &[&[f32]], out: &mut [f32], g: &[f32], colmax: Option<&mut [f32]>) {
    vpass_body(rows, out, g, colmax)
}

/// The portable body of [`vpass`] (see [`hpass_body`]); the column maxima
/// are raised while the outputs are still in registers.
#[inline(always)]
pub fn vpass_body(rows: &[&[f32]], out: &mut [f32], g: &[f32], colmax: Option<&mut [f32]>) {
    let n = out.len();
    let mut none = [0.0f32; 0];
    let (track, colmax) = match colmax {
        Some(m) => (true, m),
        None => (false, &mut none[..]),
    };
    let mut q0 = 0;
    while q0 + CHUNK <= n {
        vblock::<CHUNK>(rows, out, g, q0, track, colmax);
        q0 += CHUNK;
    }
    while q0 + LANES <= n {
        vblock::<LANES>(rows, out, g, q0, track, colmax);
        q0 += LANES;
    }
    if q0 < n {
        if n >= LANES {
            // One more whole vector ending at the row's end (see hpass_body;
            // raising a maximum twice to the same value changes nothing).
            vblock::<LANES>(rows, out, g, n - LANES, track, colmax);
        } else {
            vblock_tail(rows, out, g, q0);
            if track {
                raise(&mut colmax[q0..], &out[q0..]);
            }
        }
    }
}

/// `m[q] = max(m[q], v[q])`, written so that it is one `vmaxps` a vector.
#[inline(always)]
fn raise(m: &mut [f32], v: &[f32]) {
    for (m, &v) in m.iter_mut().zip(v) {
        *m = if v > *m { v } else { *m };
    }
}

/// `W` outputs of [`vpass_body`] from `q0`, accumulated in registers; with
/// `track`, the column maxima from `q0` are raised to them.
#[inline(always)]
fn vblock<const W: usize>(rows: &[&[f32]], out: &mut [f32], g: &[f32], q0: usize, track: bool, colmax: &mut [f32]) {
    let h = g.len() - 1;
    let mut acc = [0.0f32; W];
    for (a, &x) in acc.iter_mut().zip(&rows[h][q0..q0 + W]) {
        *a = g[0] * x;
    }
    for (k, &gk) in g.iter().enumerate().skip(1) {
        let (u, d) = (&rows[h - k][q0..q0 + W], &rows[h + k][q0..q0 + W]);
        for ((a, &x), &y) in acc.iter_mut().zip(u).zip(d) {
            *a = gk.mul_add(x + y, *a);
        }
    }
    out[q0..q0 + W].copy_from_slice(&acc);
    if track {
        raise(&mut colmax[q0..q0 + W], &acc);
    }
}

/// The outputs of [`vpass_body`] from `q0` to the end of a row shorter than
/// one vector.
#[inline(always)]
fn vblock_tail(rows: &[&[f32]], out: &mut [f32], g: &[f32], q0: usize) {
    let h = g.len() - 1;
    let tail = &mut out[q0..];
    let m = tail.len();
    for (a, &x) in tail.iter_mut().zip(&rows[h][q0..q0 + m]) {
        *a = g[0] * x;
    }
    for (k, &gk) in g.iter().enumerate().skip(1) {
        let (u, d) = (&rows[h - k][q0..q0 + m], &rows[h + k][q0..q0 + m]);
        for ((a, &x), &y) in tail.iter_mut().zip(u).zip(d) {
            *a = gk.mul_add(x + y, *a);
        }
    }
}

/// Where the input rows of [`vpass4`] start in its source plane: row `d`
/// (0 ..= 2h + 3) at `first + d * stride` (a band away from the edges) or
/// at `table[d]` (mirror images).
#[derive(Debug, Clone, Copy)]
pub enum Rows<'a> {
    Affine { first: usize, stride: usize },
    Table(&'a [usize]),
}

impl Rows<'_> {
    #[inline(always)]
    fn at(&self, d: usize) -> usize {
        match *self {
            Rows::Affine { first, stride } => first + d * stride,
            Rows::Table(t) => t[d],
        }
    }
}

/// [`vpass`] for four consecutive output rows at once: `outs[r]` gets the
/// pass centred on input row `h + r` of `rows` (`2h + 4` rows of `n` sites
/// in `src`). Each output's operations are those of [`vpass`], in the same
/// order, so the bits are the same; but the four share their loads: going
/// out one tap, each output's upper row is the one its upper neighbour
/// used a tap earlier, and its lower row its lower neighbour's, so a tap
/// loads two rows for four outputs instead of two for one. (A single-row
/// pass is bound by its two loads a tap; measured with `selfwire bench sim`.)
pub fn vpass4(src: &[f32], rows: Rows, n: usize, outs: [&mut [f32]; 4], g: &[f32], colmax: Option<&mut [f32]>) {
    let h = g.len() - 1;
    assert!((0..2 * h + 4).all(|d| rows.at(d) + n <= src.len()));
    assert!(outs.iter().all(|o| o.len() == n) && colmax.as_ref().is_none_or(|m| m.len() == n));
    #[cfg(target_arch = "x86_64")]
    if n >= 16 && crate::simd::avx512f() {
        // SAFETY: the CPU supports AVX-512F (checked); the rows and
        // outputs hold n >= 16 sites (asserted).
        unsafe { vpass4_avx512(src, rows, n, outs, g, colmax) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if n >= 8
        && crate::simd::avx2()
        && crate::simd::fma()
    {
        // SAFETY: the CPU supports AVX2 and FMA (checked); the rows and
        // outputs hold n >= 8 sites (asserted).
        unsafe { vpass4_avx2(src, rows, n, outs, g, colmax) };
        return;
    }
    // Elsewhere the single-row pass, row by row. (On an Intel Xeon with
    // AVX-512 the four-row blocks, AVX2 or AVX-512, made the batched
    // propagator 1.6x and more faster than the single-row pass in 64-lane
    // AVX-512 chunks, `selfwire bench sim`; an older AVX-512 machine had
    // measured two rows sharing loads at 0.96x.)
    let mut colmax = colmax;
    for (r, out) in outs.into_iter().enumerate() {
        let inputs: Vec<&[f32]> = (r..r + 2 * h + 1).map(|d| &src[rows.at(d)..rows.at(d) + n]).collect();
        vpass(&inputs, out, g, colmax.as_deref_mut());
    }
}

/// [`vpass4`] in AVX2 registers, written out: one register a row and
/// output, so the twelve live rows and four accumulators fit the sixteen
/// registers (a portable body over rotating arrays spilled them and was
/// slower than the single-row pass). The operations per output are
/// [`vpass`]'s, so are the bits.
///
/// # Safety
/// AVX2 and FMA must be present, `n >= 8`, and the rows and outputs
/// as [`vpass4`] asserts them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn vpass4_avx2(src: &[f32], rows: Rows, n: usize, outs: [&mut [f32]; 4], g: &[f32], colmax: Option<&mut [f32]>) {
    // SAFETY (both): vpass4 checked that every input row holds n sites.
    match rows {
        Rows::Affine { first, stride } => unsafe { vpass4_avx2_at(src, |d| first + d * stride, n, outs, g, colmax) },
        Rows::Table(t) => unsafe { vpass4_avx2_at(src, |d| t[d], n, outs, g, colmax) },
    }
}

/// [`vpass4_avx2`] in AVX-512 registers: sixteen lanes a register, the
/// same operations per output, so the same bits.
///
/// # Safety
/// AVX-512F must be present, `n >= 16`, and the rows and outputs as
/// [`vpass4`] asserts them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn vpass4_avx512(src: &[f32], rows: Rows, n: usize, outs: [&mut [f32]; 4], g: &[f32], colmax: Option<&mut [f32]>) {
    // SAFETY (both): vpass4 checked that every input row holds n sites.
    match rows {
        Rows::Affine { first, stride } => unsafe { vpass4_avx512_at(src, |d| first + d * stride, n, outs, g, colmax) },
        Rows::Table(t) => unsafe { vpass4_avx512_at(src, |d| t[d], n, outs, g, colmax) },
    }
}

/// The filter of [`four_outputs`] in AVX-512 registers, shared by the
/// vertical pass and the sixteen-row horizontal one: four outputs, input
/// `d` loaded by the caller's macro `$ld!(d)`, taps `$g` (centre first);
/// evaluates to the four sums. The same operations per lane, in the same
/// order, as the portable body.
#[cfg(target_arch = "x86_64")]
macro_rules! taps4_avx512 {
    ($ld:ident, $g:expr) => {{
        let g: &[f32] = $g;
        let h = g.len() - 1;
        let g0 = _mm512_set1_ps(g[0]);
        let (c0, c1, c2, c3) = ($ld!(h), $ld!(h + 1), $ld!(h + 2), $ld!(h + 3));
        let (mut a0, mut a1, mut a2, mut a3) = (_mm512_mul_ps(g0, c0), _mm512_mul_ps(g0, c1), _mm512_mul_ps(g0, c2), _mm512_mul_ps(g0, c3));
        #[allow(unused_assignments)]
        let (mut u0, mut u1, mut u2, mut u3) = (c0, c1, c2, c3);
        #[allow(unused_assignments)]
        let (mut d0, mut d1, mut d2, mut d3) = (c0, c1, c2, c3);
        macro_rules! tap {
            ($k:expr) => {{
                let k = $k;
                let gk = _mm512_set1_ps(g[k]);
                (u3, u2, u1, u0) = (u2, u1, u0, $ld!(h - k));
                (d0, d1, d2, d3) = (d1, d2, d3, $ld!(h + 3 + k));
                a0 = _mm512_fmadd_ps(gk, _mm512_add_ps(u0, d0), a0);
                a1 = _mm512_fmadd_ps(gk, _mm512_add_ps(u1, d1), a1);
                a2 = _mm512_fmadd_ps(gk, _mm512_add_ps(u2, d2), a2);
                a3 = _mm512_fmadd_ps(gk, _mm512_add_ps(u3, d3), a3);
            }};
        }
        // Four taps an iteration: after four the rotation has replaced
        // every u and d, so it is register renaming rather than five
        // register moves a tap (a third of the loop's instructions).
        let mut k = 1;
        while k + 3 <= h {
            tap!(k);
            tap!(k + 1);
            tap!(k + 2);
            tap!(k + 3);
            k += 4;
        }
        while k <= h {
            tap!(k);
            k += 1;
        }
        [a0, a1, a2, a3]
    }};
}

/// The loop of [`vpass4_avx512`] with the row starts `at(d)`.
///
/// # Safety
/// AVX-512F must be present; `at(d) + n <= src.len()` for every
/// d in 0 ..= 2h + 3, `n >= 16`, and each output and `colmax` hold n sites.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn vpass4_avx512_at(src: &[f32], at: impl Fn(usize) -> usize, n: usize, mut outs: [&mut [f32]; 4], g: &[f32], mut colmax: Option<&mut [f32]>) {
    use std::arch::x86_64::*;
    let p = src.as_ptr();
    let mut q0 = 0;
    loop {
        // The last block ends at the row's end (see vpass_body).
        let q = q0.min(n - 16);
        let base = p.wrapping_add(q);
        macro_rules! ld {
            ($d:expr) => {
                // SAFETY: row d holds n sites from at(d), and q + 16 <= n.
                unsafe { _mm512_loadu_ps(base.add(at($d))) }
            };
        }
        // four_outputs in sixteen lanes.
        let [a0, a1, a2, a3] = taps4_avx512!(ld, g);
        for (out, a) in outs.iter_mut().zip([a0, a1, a2, a3]) {
            // SAFETY: q + 16 <= n = out.len().
            unsafe { _mm512_storeu_ps(out.as_mut_ptr().add(q), a) };
        }
        if let Some(m) = colmax.as_deref_mut() {
            // SAFETY: q + 16 <= n = m.len(); the rule of vpass4_avx2_at.
            unsafe {
                let mp = m.as_mut_ptr().add(q);
                let mut v = _mm512_loadu_ps(mp);
                for a in [a0, a1, a2, a3] {
                    v = _mm512_max_ps(a, v);
                }
                _mm512_storeu_ps(mp, v);
            }
        }
        if q + 16 >= n {
            return;
        }
        q0 += 16;
    }
}

/// The loop of [`vpass4_avx2`] with the row starts `at(d)`.
///
/// # Safety
/// AVX2 and FMA must be present; `at(d) + n <= src.len()` for every
/// d in 0 ..= 2h + 3, `n >= 8`, and each output and `colmax` hold n sites.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn vpass4_avx2_at(src: &[f32], at: impl Fn(usize) -> usize, n: usize, mut outs: [&mut [f32]; 4], g: &[f32], mut colmax: Option<&mut [f32]>) {
    use std::arch::x86_64::*;
    let p = src.as_ptr();
    let mut q0 = 0;
    loop {
        // The last block ends at the row's end (see vpass_body).
        let q = q0.min(n - 8);
        // SAFETY: row d holds n sites from at(d), and q + 8 <= n.
        let [a0, a1, a2, a3] = unsafe { four_outputs(p.wrapping_add(q), &at, g) };
        for (out, a) in outs.iter_mut().zip([a0, a1, a2, a3]) {
            // SAFETY: q + 8 <= n = out.len().
            unsafe { _mm256_storeu_ps(out.as_mut_ptr().add(q), a) };
        }
        if let Some(m) = colmax.as_deref_mut() {
            // SAFETY: q + 8 <= n = m.len(). `max(v, m)` is `v > m ? v : m`,
            // raise()'s rule, applied row after row as vpass does.
            unsafe {
                let mp = m.as_mut_ptr().add(q);
                let mut v = _mm256_loadu_ps(mp);
                for a in [a0, a1, a2, a3] {
                    v = _mm256_max_ps(a, v);
                }
                _mm256_storeu_ps(mp, v);
            }
        }
        if q + 8 >= n {
            return;
        }
        q0 += 8;
    }
}

/// [`hpass`] for eight rows at once, on CPUs with AVX2 and FMA (also
/// those with AVX-512, see [`vpass4`]; `false` elsewhere, and nothing is
/// written):
/// `outs[r][q]` gets the pass of `rows[r]` at column `p + q`, the row
/// extended past its ends `0` and `nx = rows[r].len()` by mirror images
/// (as [`reflect`]). The eight rows are transposed in 8 x 8 blocks into
/// `scratch`, so each column of eight is one register; the columns are
/// filtered four at a time as [`vpass4`] filters rows, two loads a tap for
/// four outputs instead of two for one; and the outputs are transposed
/// back. Each output's operations are [`hpass`]'s, in its order, so the
/// bits are the same.
pub fn hpass8(rows: [&[f32]; 8], p: usize, outs: [&mut [f32]; 8], g: &[f32], scratch: &mut Vec<f32>) -> bool {
    let (nx, n, h) = (rows[0].len(), outs[0].len(), g.len() - 1);
    assert!(rows.iter().all(|r| r.len() == nx) && outs.iter().all(|o| o.len() == n) && p + n <= nx);
    #[cfg(target_arch = "x86_64")]
    if n >= 8
        && crate::simd::avx2()
        && crate::simd::fma()
    {
        // Every float of the scratch is written before it is read, so it
        // is only grown, never cleared (zeroing it was a memset a call).
        let need = 8 * (n + 2 * h + n);
        if scratch.len() < need {
            scratch.resize(need, 0.0);
        }
        let scratch = &mut scratch[..need];
        // SAFETY: the CPU supports AVX2 and FMA, and AVX-512F for the wide
        // path (checked); the lengths were checked above and the scratch
        // holds m + n columns of eight.
        unsafe {
            if crate::simd::avx512f() {
                hpass8_avx512(rows, p, nx, h, outs, g, scratch)
            } else {
                hpass8_avx2(rows, p, nx, h, outs, g, scratch)
            }
        };
        return true;
    }
    let _ = (rows, p, outs, g, scratch, h);
    false
}

/// [`hpass8`] for sixteen rows at once, on CPUs with AVX-512F, AVX2 and
/// FMA (`false` elsewhere, or for outputs shorter than eight, and nothing
/// is written). A column of sixteen rows is one AVX-512 register, 64-byte
/// aligned in the scratch, so the columns are filtered four at a time
/// exactly as [`vpass4`] filters rows: two aligned loads a tap for four
/// outputs. (hpass8's columns of eight take two loads a tap for each pair
/// of columns, half of them split across cache lines; its filter loop was
/// load-bound.) The transposes are hpass8's 8 x 8 blocks, two per block of
/// eight columns. Each output's operations are [`hpass`]'s, in its order,
/// so the bits are the same.
pub fn hpass16(rows: [&[f32]; 16], p: usize, outs: [&mut [f32]; 16], g: &[f32], scratch: &mut Vec<f32>) -> bool {
    let (nx, n, h) = (rows[0].len(), outs[0].len(), g.len() - 1);
    assert!(rows.iter().all(|r| r.len() == nx) && outs.iter().all(|o| o.len() == n) && p + n <= nx);
    #[cfg(target_arch = "x86_64")]
    if n >= 8
        && crate::simd::avx512f()
        && crate::simd::avx2()
        && crate::simd::fma()
    {
        // Room for m + n columns of sixteen from a 64-byte boundary; only
        // grown (every float used is written before it is read).
        let need = 16 * (n + 2 * h + n) + 16;
        if scratch.len() < need {
            scratch.resize(need, 0.0);
        }
        let off = scratch.as_ptr().align_offset(64);
        assert!(off < 16);
        // SAFETY: the CPU supports AVX-512F, AVX2 and FMA (checked); the
        // lengths were checked above and the scratch holds m + n columns
        // of sixteen from a 64-byte boundary.
        unsafe { hpass16_avx512(rows, p, nx, h, outs, g, &mut scratch[off..off + need - 16]) };
        return true;
    }
    let _ = (rows, p, outs, g, scratch, h);
    false
}

/// The body of [`hpass16`].
///
/// # Safety
/// AVX-512F, AVX2 and FMA must be present; every row holds `nx` sites,
/// every output `n >= 8` with `p + n <= nx`, and `scratch` is
/// `16 (n + 2h + n)` floats from a 64-byte boundary.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn hpass16_avx512(rows: [&[f32]; 16], p: usize, nx: usize, h: usize, mut outs: [&mut [f32]; 16], g: &[f32], scratch: &mut [f32]) {
    use std::arch::x86_64::*;
    let n = outs[0].len();
    let m = n + 2 * h;
    let (ext, res) = scratch.split_at_mut(16 * m);
    // Extended column e (rows 0-7, then 8-15) is source column
    // reflect(p + e - h).
    let first_inside = h.saturating_sub(p);
    let end_inside = (nx + h - p).min(m);
    // The columns inside the rows: blocks of eight transposed, the rest one
    // by one.
    let gather = |ext: &mut [f32], e: usize| {
        let s = reflect(p as isize + e as isize - h as isize, nx);
        for (r, row) in rows.iter().enumerate() {
            ext[16 * e + r] = row[s];
        }
    };
    let mut e = first_inside;
    while e + 8 <= end_inside {
        let s = p + e - h;
        for half in 0..2 {
            // SAFETY: columns s .. s + 8 lie inside every row; the eight
            // destination columns inside ext.
            unsafe {
                let v: [__m256; 8] = std::array::from_fn(|r| _mm256_loadu_ps(rows[8 * half + r].as_ptr().add(s)));
                for (k, c) in transpose8(v).into_iter().enumerate() {
                    _mm256_storeu_ps(ext.as_mut_ptr().add(16 * (e + k) + 8 * half), c);
                }
            }
        }
        e += 8;
    }
    for e in e..end_inside {
        gather(ext, e);
    }
    // The mirror images past the ends: a copy of the inside column they
    // fold onto, one register (gathering them, sixteen scalar moves each,
    // was a fifth of the function at 200 sites), or gathered where that
    // column is not in the scratch.
    for e in (0..first_inside).chain(end_inside..m) {
        let es = reflect(p as isize + e as isize - h as isize, nx) as isize + h as isize - p as isize;
        if (first_inside as isize..end_inside as isize).contains(&es) {
            // SAFETY: columns es and e of sixteen floats lie in ext
            // (es < end_inside <= m, e < m).
            unsafe { _mm512_storeu_ps(ext.as_mut_ptr().add(16 * e), _mm512_loadu_ps(ext.as_ptr().add(16 * es as usize))) };
        } else {
            gather(ext, e);
        }
    }
    // Four output columns at a time (the last block ends at the row's end).
    let mut q0 = 0;
    loop {
        let q = q0.min(n - 4);
        assert!(ext.len() >= 16 * (q + 2 * h + 4) && res.len() >= 16 * (q + 4));
        // SAFETY: columns q ..= q + 2h + 3 of sixteen floats lie in ext,
        // columns q .. q + 4 in res (asserted).
        unsafe {
            let a = four_columns16(ext.as_ptr().add(16 * q), g);
            for (k, a) in a.into_iter().enumerate() {
                _mm512_storeu_ps(res.as_mut_ptr().add(16 * (q + k)), a);
            }
        }
        if q + 4 >= n {
            break;
        }
        q0 += 4;
    }
    // Back to rows, eight columns a block (the last block ends at the end).
    let mut c0 = 0;
    loop {
        let c = c0.min(n - 8);
        assert!(res.len() >= 16 * (c + 8));
        for half in 0..2 {
            // SAFETY: columns c .. c + 8 <= n of res (asserted) and of
            // every output.
            unsafe {
                let v: [__m256; 8] = std::array::from_fn(|k| _mm256_loadu_ps(res.as_ptr().add(16 * (c + k) + 8 * half)));
                for (out, row) in outs[8 * half..].iter_mut().zip(transpose8(v)) {
                    _mm256_storeu_ps(out.as_mut_ptr().add(c), row);
                }
            }
        }
        if c + 8 >= n {
            break;
        }
        c0 += 8;
    }
}

/// [`four_outputs`] in AVX-512 registers over columns of sixteen floats:
/// input `d` is the register at `base + 16 d`. The same operations per
/// lane, in the same order, so the same bits.
///
/// # Safety
/// AVX-512F must be present, and sixteen floats readable at `base + 16 d`
/// for every d in 0 ..= 2h + 3.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn four_columns16(base: *const f32, g: &[f32]) -> [std::arch::x86_64::__m512; 4] {
    use std::arch::x86_64::*;
    macro_rules! ld {
        ($d:expr) => {
            // SAFETY: readable by the caller's contract.
            unsafe { _mm512_loadu_ps(base.add(16 * ($d))) }
        };
    }
    taps4_avx512!(ld, g)
}

/// [`hpass8`] in AVX2 registers.
///
/// # Safety
/// AVX2 and FMA must be present; every row holds `nx` sites, every output
/// `n >= 8` with `p + n <= nx`, and `scratch` `8 (n + 2h + n)` floats.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn hpass8_avx2(rows: [&[f32]; 8], p: usize, nx: usize, h: usize, outs: [&mut [f32]; 8], g: &[f32], scratch: &mut [f32]) {
    // SAFETY: as this function's contract.
    unsafe { hpass8_body::<false>(rows, p, nx, h, outs, g, scratch) }
}

/// [`hpass8`] filtering two columns of eight in each AVX-512 register (the
/// transposes stay in AVX2 registers).
///
/// # Safety
/// As [`hpass8_avx2`], and AVX-512F must be present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn hpass8_avx512(rows: [&[f32]; 8], p: usize, nx: usize, h: usize, outs: [&mut [f32]; 8], g: &[f32], scratch: &mut [f32]) {
    // SAFETY: as this function's contract.
    unsafe { hpass8_body::<true>(rows, p, nx, h, outs, g, scratch) }
}

/// The body of [`hpass8`]; `WIDE` filters in AVX-512 registers.
///
/// # Safety
/// As [`hpass8_avx2`], and AVX-512F must be present when `WIDE`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn hpass8_body<const WIDE: bool>(rows: [&[f32]; 8], p: usize, nx: usize, h: usize, mut outs: [&mut [f32]; 8], g: &[f32], scratch: &mut [f32]) {
    use std::arch::x86_64::*;
    let n = outs[0].len();
    let m = n + 2 * h;
    let (ext, res) = scratch.split_at_mut(8 * m);
    // Extended column e is source column reflect(p + e - h).
    let first_inside = h.saturating_sub(p);
    let end_inside = (nx + h - p).min(m);
    let mut e = 0;
    while e < m {
        if e >= first_inside && e + 8 <= end_inside {
            let s = p + e - h;
            // SAFETY: columns s .. s + 8 lie inside every row; the eight
            // destination columns inside ext.
            unsafe {
                let v = rows.map(|r| _mm256_loadu_ps(r.as_ptr().add(s)));
                let t = transpose8(v);
                for (k, c) in t.into_iter().enumerate() {
                    _mm256_storeu_ps(ext.as_mut_ptr().add(8 * (e + k)), c);
                }
            }
            e += 8;
        } else {
            let s = reflect(p as isize + e as isize - h as isize, nx);
            for (r, row) in rows.iter().enumerate() {
                ext[8 * e + r] = row[s];
            }
            e += 1;
        }
    }
    // Eight output columns at a time in AVX-512 registers, two a register,
    // or four at a time in AVX2 (the last block ends at the row's end).
    let mut q0 = 0;
    if WIDE {
        loop {
            let q = q0.min(n - 8);
            assert!(ext.len() >= 8 * (q + 2 * h + 8));
            // SAFETY: columns q ..= q + 2h + 7 of eight floats lie in ext
            // (asserted), columns q .. q + 8 <= n in res.
            unsafe {
                let a = eight_columns(ext.as_ptr().add(8 * q), g);
                for (k, a) in a.into_iter().enumerate() {
                    _mm512_storeu_ps(res.as_mut_ptr().add(16 * k + 8 * q), a);
                }
            }
            if q + 8 >= n {
                break;
            }
            q0 += 8;
        }
    } else {
        loop {
            let q = q0.min(n - 4);
            assert!(ext.len() >= 8 * (q + 2 * h + 4));
            // SAFETY: columns q ..= q + 2h + 3 of eight floats lie in ext (asserted).
            let [a0, a1, a2, a3] = unsafe { four_outputs(ext.as_ptr().add(8 * q), &|d| 8 * d, g) };
            // SAFETY: columns q .. q + 4 < n of res.
            unsafe {
                for (k, a) in [a0, a1, a2, a3].into_iter().enumerate() {
                    _mm256_storeu_ps(res.as_mut_ptr().add(8 * (q + k)), a);
                }
            }
            if q + 4 >= n {
                break;
            }
            q0 += 4;
        }
    }
    // Back to rows, eight columns a block (the last block ends at the end).
    let mut c0 = 0;
    loop {
        let c = c0.min(n - 8);
        // SAFETY: columns c .. c + 8 <= n of res and of every output.
        unsafe {
            let v: [__m256; 8] = std::array::from_fn(|k| _mm256_loadu_ps(res.as_ptr().add(8 * (c + k))));
            let t = transpose8(v);
            for (out, row) in outs.iter_mut().zip(t) {
                _mm256_storeu_ps(out.as_mut_ptr().add(c), row);
            }
        }
        if c + 8 >= n {
            break;
        }
        c0 += 8;
    }
}

/// Four outputs of a pass whose input `d` (0 ..= 2h + 3) is the register
/// at `base + at(d)`, output `r` centred on input `h + r`: each tap loads
/// two inputs for the four, the others rotate through registers (output
/// `r`'s upper input at tap k is output `r - 1`'s at tap k - 1, its lower
/// one output `r + 1`'s). The rows of [`vpass4`], the columns of [`hpass8`].
///
/// # Safety
/// AVX2 and FMA must be present, and eight floats readable at
/// `base + at(d)` for every d in 0 ..= 2h + 3.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn four_outputs(base: *const f32, at: &impl Fn(usize) -> usize, g: &[f32]) -> [std::arch::x86_64::__m256; 4] {
    use std::arch::x86_64::*;
    let h = g.len() - 1;
    macro_rules! ld {
        ($d:expr) => {
            // SAFETY: readable by the caller's contract.
            unsafe { _mm256_loadu_ps(base.add(at($d))) }
        };
    }
    let g0 = _mm256_set1_ps(g[0]);
    let (c0, c1, c2, c3) = (ld!(h), ld!(h + 1), ld!(h + 2), ld!(h + 3));
    let (mut a0, mut a1, mut a2, mut a3) = (_mm256_mul_ps(g0, c0), _mm256_mul_ps(g0, c1), _mm256_mul_ps(g0, c2), _mm256_mul_ps(g0, c3));
    // u_r is input h + r - k and d_r input h + r + k at tap k (the initial
    // u3 and d0 are rotated out unread).
    #[allow(unused_assignments)]
    let (mut u0, mut u1, mut u2, mut u3) = (c0, c1, c2, c3);
    #[allow(unused_assignments)]
    let (mut d0, mut d1, mut d2, mut d3) = (c0, c1, c2, c3);
    for (k, &gk) in g.iter().enumerate().skip(1) {
        let gk = _mm256_set1_ps(gk);
        (u3, u2, u1, u0) = (u2, u1, u0, ld!(h - k));
        (d0, d1, d2, d3) = (d1, d2, d3, ld!(h + 3 + k));
        a0 = _mm256_fmadd_ps(gk, _mm256_add_ps(u0, d0), a0);
        a1 = _mm256_fmadd_ps(gk, _mm256_add_ps(u1, d1), a1);
        a2 = _mm256_fmadd_ps(gk, _mm256_add_ps(u2, d2), a2);
        a3 = _mm256_fmadd_ps(gk, _mm256_add_ps(u3, d3), a3);
    }
    [a0, a1, a2, a3]
}

/// Eight output columns of [`hpass8`]'s filter, two in each AVX-512
/// register: register `r` holds columns `2r` and `2r + 1`, centred on the
/// columns of eight `h + 2r` and `h + 2r + 1` at `base`; tap k loads the
/// pair k columns before and the pair k after. Each lane's operations are
/// [`four_outputs`]'s, in its order, so the bits are the same.
///
/// # Safety
/// AVX-512F must be present, and columns 0 ..= 2h + 7 of eight floats
/// readable at `base`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn eight_columns(base: *const f32, g: &[f32]) -> [std::arch::x86_64::__m512; 4] {
    use std::arch::x86_64::*;
    let h = g.len() - 1;
    macro_rules! ld {
        ($c:expr) => {
            // SAFETY: readable by the caller's contract (c + 1 <= 2h + 7).
            unsafe { _mm512_loadu_ps(base.add(8 * ($c))) }
        };
    }
    let g0 = _mm512_set1_ps(g[0]);
    let mut a: [__m512; 4] = std::array::from_fn(|r| _mm512_mul_ps(g0, ld!(h + 2 * r)));
    for (k, &gk) in g.iter().enumerate().skip(1) {
        let gk = _mm512_set1_ps(gk);
        for (r, a) in a.iter_mut().enumerate() {
            *a = _mm512_fmadd_ps(gk, _mm512_add_ps(ld!(h + 2 * r - k), ld!(h + 2 * r + k)), *a);
        }
    }
    a
}

/// The 8 x 8 transpose of eight AVX2 registers (row r, lane c -> row c,
/// lane r); moves only, no arithmetic.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn transpose8(v: [std::arch::x86_64::__m256; 8]) -> [std::arch::x86_64::__m256; 8] {
    use std::arch::x86_64::*;
    let t0 = _mm256_unpacklo_ps(v[0], v[1]);
    let t1 = _mm256_unpackhi_ps(v[0], v[1]);
    let t2 = _mm256_unpacklo_ps(v[2], v[3]);
    let t3 = _mm256_unpackhi_ps(v[2], v[3]);
    let t4 = _mm256_unpacklo_ps(v[4], v[5]);
    let t5 = _mm256_unpackhi_ps(v[4], v[5]);
    let t6 = _mm256_unpacklo_ps(v[6], v[7]);
    let t7 = _mm256_unpackhi_ps(v[6], v[7]);
    let s0 = _mm256_shuffle_ps::<0x44>(t0, t2);
    let s1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
    let s2 = _mm256_shuffle_ps::<0x44>(t1, t3);
    let s3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
    let s4 = _mm256_shuffle_ps::<0x44>(t4, t6);
    let s5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
    let s6 = _mm256_shuffle_ps::<0x44>(t5, t7);
    let s7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
    [
        _mm256_permute2f128_ps::<0x20>(s0, s4),
        _mm256_permute2f128_ps::<0x20>(s1, s5),
        _mm256_permute2f128_ps::<0x20>(s2, s6),
        _mm256_permute2f128_ps::<0x20>(s3, s7),
        _mm256_permute2f128_ps::<0x31>(s0, s4),
        _mm256_permute2f128_ps::<0x31>(s1, s5),
        _mm256_permute2f128_ps::<0x31>(s2, s6),
        _mm256_permute2f128_ps::<0x31>(s3, s7),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_conserve_mass_and_variance() {
        for sigma2 in [MIN_SIGMA2, 2.0, 5.22, 20.0, 200.0] {
            let k = TickKernel::new(sigma2, 1.0);
            let mass: f64 = k.gx[0] as f64 + 2.0 * k.gx[1..].iter().map(|&v| v as f64).sum::<f64>();
            assert!((mass - 1.0).abs() < 1e-6, "sigma2 {sigma2}: mass {mass}");
            let var = k.variance();
            assert!((var - sigma2).abs() < 1e-6 * sigma2, "sigma2 {sigma2}: variance {var}");
            assert!(k.h as f64 >= 3.5 * sigma2.sqrt() && (k.h as f64) <= 4.5 * sigma2.sqrt() + 1.0, "h {}", k.h);
        }
        let k = TickKernel::new(5.22, 0.5);
        assert!(k.gy.iter().zip(&k.gx).all(|(y, x)| (y - 0.5 * x).abs() <= 1e-7 * x));
    }

    #[test]
    fn reflect_folds_at_the_faces() {
        let n = 5;
        let got: Vec<usize> = (-7..12).map(|i| reflect(i, n)).collect();
        assert_eq!(got, [3, 4, 4, 3, 2, 1, 0, 0, 1, 2, 3, 4, 4, 3, 2, 1, 0, 0, 1]);
        assert_eq!(reflect(-1, 1), 0);
        assert_eq!(reflect(7, 1), 0);
    }

    /// Eight rows at once give the bytes of eight single-row passes over
    /// rows extended by their mirror images, for output ranges touching
    /// either edge, both or neither.
    #[test]
    fn eight_row_pass_matches_single_rows() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(13);
        let mut scratch = Vec::new();
        for sigma2 in [5.22, 20.9] {
            let k = TickKernel::new(sigma2, 1.0);
            for nx in [8usize, 9, 13, 31, 64, 100, 203] {
                let src: Vec<Vec<f32>> = (0..8).map(|_| (0..nx).map(|_| rng.random::<f32>()).collect()).collect();
                for (p, n) in [(0, nx), (0, 8.min(nx)), (nx - 8, 8), (nx / 3, nx - nx / 3), (nx / 4, (nx / 2).max(8).min(nx - nx / 4))] {
                    if n < 8 || p + n > nx {
                        continue;
                    }
                    let want = single_row_passes(&src, p, n, &k);
                    let mut got = vec![vec![0.0f32; n]; 8];
                    let rows: [&[f32]; 8] = std::array::from_fn(|r| src[r].as_slice());
                    let outs = rows_mut::<8>(&mut got);
                    if !hpass8(rows, p, outs, &k.gx, &mut scratch) {
                        return; // not this CPU's path
                    }
                    for r in 0..8 {
                        assert!(got[r].iter().zip(&want[r]).all(|(x, y)| x.to_bits() == y.to_bits()), "sigma2 {sigma2} nx {nx} p {p} n {n} row {r}");
                    }
                    // The AVX2 body too where the dispatch took AVX-512.
                    #[cfg(target_arch = "x86_64")]
                    if std::arch::is_x86_feature_detected!("avx512f") {
                        let mut got = vec![vec![0.0f32; n]; 8];
                        let outs = rows_mut::<8>(&mut got);
                        let hu = k.h;
                        scratch.clear();
                        scratch.resize(8 * (2 * n + 2 * hu), 0.0);
                        // SAFETY: AVX2 and FMA are present (hpass8 took a
                        // vector path); the lengths are as hpass8 checks.
                        unsafe { hpass8_avx2(rows, p, nx, hu, outs, &k.gx, &mut scratch) };
                        for r in 0..8 {
                            assert!(got[r].iter().zip(&want[r]).all(|(x, y)| x.to_bits() == y.to_bits()), "avx2 sigma2 {sigma2} nx {nx} p {p} n {n} row {r}");
                        }
                    }
                }
            }
        }
    }

    /// Sixteen rows at once give the bytes of sixteen single-row passes
    /// over rows extended by their mirror images, for output ranges
    /// touching either edge, both or neither, lattices narrower than the
    /// kernel, and every remainder of the blocks of four and eight columns.
    #[test]
    fn sixteen_row_pass_matches_single_rows() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(14);
        let mut scratch = Vec::new();
        for k in kernels_of_every_tap_remainder(1.0) {
            let sigma2 = k.variance();
            for nx in [8usize, 9, 13, 31, 64, 100, 203] {
                let src: Vec<Vec<f32>> = (0..16).map(|_| (0..nx).map(|_| rng.random::<f32>()).collect()).collect();
                let mut cases = vec![(0, nx), (0, 8.min(nx)), (nx - 8, 8), (nx / 3, nx - nx / 3), (nx / 4, (nx / 2).max(8).min(nx - nx / 4))];
                cases.extend((9..=nx.min(23)).map(|n| (nx - n, n)));
                for (p, n) in cases {
                    if n < 8 || p + n > nx {
                        continue;
                    }
                    let want = single_row_passes(&src, p, n, &k);
                    let mut got = vec![vec![0.0f32; n]; 16];
                    let rows: [&[f32]; 16] = std::array::from_fn(|r| src[r].as_slice());
                    let outs = rows_mut::<16>(&mut got);
                    if !hpass16(rows, p, outs, &k.gx, &mut scratch) {
                        return; // not this CPU's path
                    }
                    for r in 0..16 {
                        assert!(got[r].iter().zip(&want[r]).all(|(x, y)| x.to_bits() == y.to_bits()), "sigma2 {sigma2} nx {nx} p {p} n {n} row {r}");
                    }
                }
            }
        }
    }

    /// The single-row pass over each row of `src`, extended by its mirror
    /// images, for outputs `p .. p + n`: what the multi-row passes must give.
    fn single_row_passes(src: &[Vec<f32>], p: usize, n: usize, k: &TickKernel) -> Vec<Vec<f32>> {
        let h = k.h as isize;
        src.iter()
            .map(|row| {
                let ext: Vec<f32> = (p as isize - h..(p + n) as isize + h).map(|i| row[reflect(i, row.len())]).collect();
                let mut out = vec![0.0f32; n];
                hpass_body(&ext, &mut out, &k.gx);
                out
            })
            .collect()
    }

    /// The `R` rows of `got` as the output array of a multi-row pass.
    fn rows_mut<const R: usize>(got: &mut [Vec<f32>]) -> [&mut [f32]; R] {
        let mut it = got.iter_mut();
        std::array::from_fn(|_| it.next().expect("R rows").as_mut_slice())
    }

    /// Kernels whose half-widths leave every remainder modulo four: the
    /// AVX-512 filters take four taps an iteration, then the rest one by one.
    fn kernels_of_every_tap_remainder(decay: f64) -> Vec<TickKernel> {
        let ks: Vec<TickKernel> = [1.0, 1.6, 2.3, 3.0, 5.22, 20.9].into_iter().map(|s2| TickKernel::new(s2, decay)).collect();
        let rem: std::collections::BTreeSet<usize> = ks.iter().map(|k| k.h % 4).collect();
        assert_eq!(rem.len(), 4, "half-widths {:?}", ks.iter().map(|k| k.h).collect::<Vec<_>>());
        ks
    }

    /// Four rows at once give the bytes of four single-row passes, and the
    /// same column maxima, at every length, for both row layouts and in
    /// every instantiation, for kernels of every tap remainder.
    #[test]
    fn four_row_pass_matches_single_rows() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        for k in kernels_of_every_tap_remainder(0.95) {
        let h = k.h;
        for n in (1..=70usize).chain([129, 200]) {
            let stride = n + 3;
            let nrows = 2 * h + 9;
            let src: Vec<f32> = (0..nrows * stride).map(|_| rng.random::<f32>()).collect();
            let start: Vec<f32> = (0..n).map(|_| rng.random::<f32>() * 0.1).collect();
            // Input row d at row 2 + d of src (affine), or at rows picked
            // at random (a table, like mirror images).
            let table: Vec<usize> = (0..2 * h + 4).map(|_| rng.random_range(0..nrows) * stride + 1).collect();
            for rows in [Rows::Affine { first: 2 * stride + 1, stride }, Rows::Table(&table)] {
                let mut want = vec![vec![0.0f32; n]; 4];
                let mut want_max = start.clone();
                for (r, out) in want.iter_mut().enumerate() {
                    let inputs: Vec<&[f32]> = (r..r + 2 * h + 1).map(|d| &src[rows.at(d)..rows.at(d) + n]).collect();
                    vpass_body(&inputs, out, &k.gy, Some(&mut want_max));
                }
                let mut paths: Vec<(&str, Box<dyn Fn([&mut [f32]; 4], Option<&mut [f32]>)>)> = vec![
                    ("dispatch", Box::new(|o, m| vpass4(&src, rows, n, o, &k.gy, m))),
                ];
                #[cfg(target_arch = "x86_64")]
                if n >= 8 && std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: AVX2 and FMA are present (checked), n >= 8.
                    paths.push(("avx2", Box::new(|o, m| unsafe { vpass4_avx2(&src, rows, n, o, &k.gy, m) })));
                }
                #[cfg(target_arch = "x86_64")]
                if n >= 16 && std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: AVX-512F is present (checked), n >= 16.
                    paths.push(("avx512", Box::new(|o, m| unsafe { vpass4_avx512(&src, rows, n, o, &k.gy, m) })));
                }
                for (name, f) in &paths {
                    let mut got = vec![vec![0.0f32; n]; 4];
                    let mut got_max = start.clone();
                    let [a, b, c, d] = &mut got[..] else { unreachable!() };
                    f([a, b, c, d], Some(&mut got_max));
                    for r in 0..4 {
                        assert!(got[r].iter().zip(&want[r]).all(|(x, y)| x.to_bits() == y.to_bits()), "{name} {rows:?} n={n} row {r}");
                    }
                    assert_eq!(got_max, want_max, "{name} column maxima n={n}");
                }
            }
        }
        }
    }

    /// The AVX-512 and AVX2 instantiations write the same bytes as the
    /// portable body at every length (every chunk remainder).
    #[test]
    fn vector_paths_agree_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let k = TickKernel::new(5.22, 0.9);
        let h = k.h;
        for n in 1..=200usize {
            let ext: Vec<f32> = (0..n + 2 * h).map(|_| rng.random::<f32>()).collect();
            let (mut a, mut b) = (vec![0.0f32; n], vec![0.0f32; n]);
            hpass(&ext, &mut a, &k.gx);
            hpass_body(&ext, &mut b, &k.gx);
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "hpass n={n}");
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                let mut c = vec![0.0f32; n];
                // SAFETY: AVX2 and FMA are present (checked).
                unsafe { hpass_avx2(&ext, &mut c, &k.gx) };
                assert!(c.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "hpass avx2 n={n}");
            }
            let rows: Vec<Vec<f32>> = (0..2 * h + 1).map(|_| (0..n).map(|_| rng.random::<f32>()).collect()).collect();
            let refs: Vec<&[f32]> = rows.iter().map(|r| r.as_slice()).collect();
            let start: Vec<f32> = (0..n).map(|_| rng.random::<f32>() * 0.1).collect();
            let mut ma = start.clone();
            vpass(&refs, &mut a, &k.gy, Some(&mut ma));
            let mut mb = start.clone();
            vpass_body(&refs, &mut b, &k.gy, Some(&mut mb));
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "vpass n={n}");
            assert_eq!(ma, mb, "column maxima n={n}");
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                let (mut c, mut mc) = (vec![0.0f32; n], start.clone());
                // SAFETY: AVX2 and FMA are present (checked).
                unsafe { vpass_avx2(&refs, &mut c, &k.gy, Some(&mut mc)) };
                assert!(c.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "vpass avx2 n={n}");
                assert_eq!(mc, mb, "column maxima avx2 n={n}");
            }
            let want: Vec<f32> = start.iter().zip(&b).map(|(&m, &v)| m.max(v)).collect();
            assert_eq!(mb, want, "column maxima n={n}");
            let mut c = vec![0.0f32; n];
            vpass(&refs, &mut c, &k.gy, None);
            assert!(c.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "vpass without maxima n={n}");
        }
    }
}
