//! Stripe detection by spectral analysis. Somata and neurites are masked out
//! (their pixels take the mean of the rest), the image is block-averaged to
//! at most ~512 px, Hann-windowed and Fourier transformed; the strongest
//! spectral peak relative to the median power of its frequency ring is the
//! candidate. It is accepted only above a significance ratio, so a plain
//! culture yields none. Period and angle are refined by maximising the
//! continuous Fourier amplitude around the peak; width and phase come from
//! the image folded modulo the period along the stripe normal.

use super::cv::{self, cv_err};
use super::load::Gray;
use crate::culture::Stripes;
use crate::error::Result;
use opencv::core::{self, Mat};
use opencv::prelude::*;
use std::f64::consts::PI;

/// Settings in pixels of the full-resolution image.
#[derive(Debug, Clone, Copy)]
pub struct StripePx {
    pub min_period_px: f64,
    /// Peak power over its ring's median power needed to report stripes.
    pub min_snr: f64,
}

/// What the spectral search found (also reported when below threshold, for
/// diagnostics).
#[derive(Debug, Clone, Copy)]
pub struct Detection {
    pub stripes: Stripes,
    pub snr: f64,
}

/// Detect stripes in `flat` (foreground-bright, flattened), ignoring pixels
/// where `exclude` is non-zero. Returns the best candidate and its ratio;
/// the caller compares the ratio with the threshold.
pub fn detect(flat: &Gray, exclude: Option<&[u8]>, um_per_px: f64, p: StripePx) -> Result<Option<Detection>> {
    let (w, h) = (flat.w, flat.h);
    if w < 16 || h < 16 {
        return Ok(None);
    }
    let f = ((w.max(h) as f64 / 512.0).ceil()).min((p.min_period_px / 4.0).floor()).max(1.0) as usize;
    let (sw, sh) = (w / f, h / f);
    if sw < 16 || sh < 16 {
        return Ok(None);
    }
    // Block average over unmasked pixels.
    let mut sum = vec![0f64; sw * sh];
    let mut cnt = vec![0u32; sw * sh];
    // Row by row, a block's `f` pixels at a time: each block still adds its
    // pixels in the same order, without a division per pixel.
    for y in 0..sh * f {
        let row = &flat.data[y * w..y * w + sw * f];
        let bs = &mut sum[(y / f) * sw..(y / f + 1) * sw];
        let bc = &mut cnt[(y / f) * sw..(y / f + 1) * sw];
        match exclude {
            Some(m) => {
                let mrow = &m[y * w..y * w + sw * f];
                // Without a branch: an excluded pixel adds 0 (which leaves
                // a sum as it is) and counts 0.
                for (((s, c), px), mx) in bs.iter_mut().zip(bc.iter_mut()).zip(row.chunks_exact(f)).zip(mrow.chunks_exact(f)) {
                    for (&v, &e) in px.iter().zip(mx) {
                        let keep = e == 0;
                        *s += if keep { v as f64 } else { 0.0 };
                        *c += u32::from(keep);
                    }
                }
            }
            None => {
                for ((s, c), px) in bs.iter_mut().zip(bc.iter_mut()).zip(row.chunks_exact(f)) {
                    for &v in px {
                        *s += v as f64;
                    }
                    *c += f as u32;
                }
            }
        }
    }
    let total: u64 = cnt.iter().map(|&c| c as u64).sum();
    if total < (sw * sh * f * f / 10) as u64 {
        return Ok(None);
    }
    let mean = sum.iter().sum::<f64>() / total as f64;
    let wx: Vec<f64> = (0..sw).map(|i| 0.5 - 0.5 * (2.0 * PI * (i as f64 + 0.5) / sw as f64).cos()).collect();
    let wy: Vec<f64> = (0..sh).map(|i| 0.5 - 0.5 * (2.0 * PI * (i as f64 + 0.5) / sh as f64).cos()).collect();
    let mut g = vec![0f32; sw * sh];
    for y in 0..sh {
        for x in 0..sw {
            let j = y * sw + x;
            let v = if cnt[j] > 0 { sum[j] / cnt[j] as f64 - mean } else { 0.0 };
            g[j] = (v * wx[x] * wy[y]) as f32;
        }
    }
    let pw = core::get_optimal_dft_size(sw as i32).map_err(cv_err)? as usize;
    let ph = core::get_optimal_dft_size(sh as i32).map_err(cv_err)? as usize;
    let mut padded = vec![0f32; pw * ph];
    for y in 0..sh {
        padded[y * pw..y * pw + sw].copy_from_slice(&g[y * sw..(y + 1) * sw]);
    }
    let padded = Gray { w: pw, h: ph, data: padded };
    let src = cv::to_mat(&padded)?;
    let mut spec = Mat::default();
    core::dft(&src, &mut spec, core::DFT_COMPLEX_OUTPUT, 0).map_err(cv_err)?;
    let c = spec.data_typed::<core::Vec2f>().map_err(cv_err)?;
    // Frequencies are read within one period of the spectrum's range
    // (u in [-pw/2 - 1, pw/2], v in [-1, ph/2 + 1]): one wrap each way
    // stands for the remainder, whose division was a third of the search.
    let wrap = |k: i64, n: usize| -> usize {
        let n = n as i64;
        (if k < 0 { k + n } else if k >= n { k - n } else { k }) as usize
    };
    let power = |u: i64, v: i64| -> f64 {
        let z = c[wrap(v, ph) * pw + wrap(u, pw)];
        (z[0] as f64).powi(2) + (z[1] as f64).powi(2)
    };
    // Ring index: radial frequency in units of the larger padded edge.
    let scale = pw.max(ph) as f64;
    let (hu, hv) = (pw as i64 / 2, ph as i64 / 2);
    let ring_of = |fx: f64, fy: f64| -> usize { ((fx * fx + fy * fy).sqrt() * scale).round() as usize };
    let nr = ring_of(hu as f64 / pw as f64, hv as f64 / ph as f64) + 2;
    // The half plane searched (v in 0..=hv, u in -hu..hu, without v = 0,
    // u <= 0), in that order: each frequency's ring and power are made
    // once, from the same expressions the ring medians and the search
    // read. A frequency not searched is put in an extra ring, `nr`, whose
    // median is not taken.
    let fxs: Vec<f64> = (-hu..hu).map(|u| u as f64 / pw as f64).collect();
    let cells = (hv as usize + 1) * fxs.len();
    let mut ring = vec![nr as u32; cells];
    let mut pow = vec![0f64; cells];
    let searched = |v: i64, u: i64| v > 0 || u > 0;
    // The period of a frequency, in downsampled pixels.
    let period = |fx: f64, fy: f64| 1.0 / (fx * fx + fy * fy).sqrt();
    for v in 0..=hv {
        let fy = v as f64 / ph as f64;
        for (k, u) in (-hu..hu).enumerate() {
            if !searched(v, u) {
                continue;
            }
            let i = v as usize * fxs.len() + k;
            ring[i] = ring_of(fxs[k], fy) as u32;
            pow[i] = power(u, v);
        }
    }
    // Each ring's powers in one block (a counting sort of the frequencies
    // by ring), as the sort keys of their medians, which are selected in
    // place: the powers are copied once.
    let (start, mut keys) = cv::bucket_sort(ring.iter().zip(&pow).map(|(&r, &p)| (r as usize, cv::total_order_bits(p as f32))), nr + 1);
    let ring_med: Vec<f64> = (0..nr).map(|r| cv::median_of_bits(&mut keys[start[r]..start[r + 1]]) as f64).collect();
    drop(keys);
    // Periods in downsampled pixels allowed: at least min_period, at most a
    // third of the smaller edge (three periods must be seen).
    let min_p = p.min_period_px / f as f64;
    let max_p = sw.min(sh) as f64 / 3.0;
    let is_peak = |u: i64, v: i64| -> bool {
        let pv = power(u, v);
        for dv in -1..=1 {
            for du in -1..=1 {
                if (du, dv) != (0, 0) && power(u + du, v + dv) > pv {
                    return false;
                }
            }
        }
        true
    };
    // Among significant local maxima take the most powerful: a square
    // wave's fundamental carries more power than any harmonic, whereas the
    // harmonics can have the larger ratio against the ring medians, which
    // fall with frequency. Without a significant peak, report the best ratio
    // (for diagnostics; the caller rejects it).
    let mut best: Option<(f64, f64, i64, i64)> = None; // (power, snr, u, v)
    let mut best_ratio: Option<(f64, i64, i64)> = None;
    for v in 0..=hv {
        let fy = v as f64 / ph as f64;
        for (k, u) in (-hu..hu).enumerate() {
            let i = v as usize * fxs.len() + k;
            if !searched(v, u) {
                continue;
            }
            let per = period(fxs[k], fy);
            if per < min_p || per > max_p {
                continue;
            }
            let s = pow[i] / ring_med[ring[i] as usize].max(1e-30);
            if s >= p.min_snr && best.is_none_or(|b| pow[i] > b.0) && is_peak(u, v) {
                best = Some((pow[i], s, u, v));
            }
            if best_ratio.is_none_or(|b| s > b.0) && is_peak(u, v) {
                best_ratio = Some((s, u, v));
            }
        }
    }
    let (snr, bu, bv) = match (best, best_ratio) {
        (Some((_, s, u, v)), _) => (s, u, v),
        (None, Some(b)) => b,
        (None, None) => return Ok(None),
    };
    // Refine on the continuous spectrum of the (unpadded) windowed image.
    let (mut fx, mut fy) = (bu as f64 / pw as f64, bv as f64 / ph as f64);
    for (half, step) in [(1.0 / pw.min(ph) as f64, 0.1 / pw.min(ph) as f64), (0.12 / pw.min(ph) as f64, 0.01 / pw.min(ph) as f64)] {
        let n = (half / step).round() as i64;
        let fxs: Vec<f64> = (-n..=n).map(|k| fx + k as f64 * step).collect();
        let fys: Vec<f64> = (-n..=n).map(|k| fy + k as f64 * step).collect();
        let (bx, by) = dtft_argmax(&g, sw, sh, &fxs, &fys);
        fx = bx;
        fy = by;
    }
    let fmag = (fx * fx + fy * fy).sqrt();
    let period_um = f as f64 * um_per_px / fmag;
    let angle = (fy.atan2(fx).to_degrees() - 90.0).rem_euclid(180.0);
    let (width_um, phase_um) = width_phase(flat, exclude, um_per_px, angle, period_um);
    Ok(Some(Detection { stripes: Stripes { angle_deg: angle, period_um, width_um, phase_um }, snr }))
}

/// Frequencies per pass over a row in [`dtft_argmax`], their cosines and
/// sines interleaved per x in one table: each sum still adds its terms in
/// x order (the same result), but the sixteen chains of additions run side
/// by side in vector lanes.
const GROUP: usize = 8;

/// The (fx, fy) of largest |sum g(x,y) exp(-2 pi i (fx x + fy y))| on a grid,
/// computed separably (row sums per fx, then column sums per fy).
fn dtft_argmax(g: &[f32], w: usize, h: usize, fxs: &[f64], fys: &[f64]) -> (f64, f64) {
    // A last, partial group of `GROUP` frequencies is padded with zero terms
    // whose sums are not read.
    let groups = fxs.len().div_ceil(GROUP);
    let mut tables = vec![0f64; groups * w * 2 * GROUP];
    for (j, &fx) in fxs.iter().enumerate() {
        let tab = &mut tables[(j / GROUP) * w * 2 * GROUP..];
        for x in 0..w {
            let a = -2.0 * PI * fx * x as f64;
            tab[x * 2 * GROUP + j % GROUP] = a.cos();
            tab[x * 2 * GROUP + GROUP + j % GROUP] = a.sin();
        }
    }
    let mut rows = vec![(0f64, 0f64); fxs.len() * h];
    row_sums(g, w, h, &tables, fxs.len(), &mut rows);
    let mut best = (f64::MIN, fxs[0], fys[0]);
    for &fy in fys {
        let (cs, sn): (Vec<f64>, Vec<f64>) = (0..h).map(|y| {
            let a = -2.0 * PI * fy * y as f64;
            (a.cos(), a.sin())
        }).unzip();
        for (j, &fx) in fxs.iter().enumerate() {
            let (mut re, mut im) = (0.0, 0.0);
            for y in 0..h {
                let (a, b) = rows[j * h + y];
                re += a * cs[y] - b * sn[y];
                im += a * sn[y] + b * cs[y];
            }
            let p = re * re + im * im;
            if p > best.0 {
                best = (p, fx, fy);
            }
        }
    }
    (best.1, best.2)
}

/// The row sums of [`dtft_argmax`]: row `y` of `g` against each group of
/// [`GROUP`] frequencies' interleaved cosines and sines (`nf` in all), into
/// `rows[f * h + y]`.
fn row_sums(g: &[f32], w: usize, h: usize, tables: &[f64], nf: usize, rows: &mut [(f64, f64)]) {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx512f() {
        // SAFETY: the CPU supports AVX-512F (checked); the body is safe code.
        unsafe { row_sums_avx512(g, w, h, tables, nf, rows) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx2() {
        // SAFETY: the CPU supports AVX2 (checked); the body is safe code.
        unsafe { row_sums_avx2(g, w, h, tables, nf, rows) };
        return;
    }
    row_sums_body(g, w, h, tables, nf, rows);
}

/// [`row_sums_body`] in 8-lane vectors: one register holds a group's
/// cosine or sine sums. The same sums as the other widths (see
/// [`row_sums_avx2`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn row_sums_avx512(g: &[f32], w: usize, h: usize, tables: &[f64], nf: usize, rows: &mut [(f64, f64)]) {
    row_sums_body(g, w, h, tables, nf, rows)
}

/// [`row_sums_body`] in 4-lane vectors. Without FMA enabled each term is
/// still a rounded product added to its own sum, as in any other lane width.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn row_sums_avx2(g: &[f32], w: usize, h: usize, tables: &[f64], nf: usize, rows: &mut [(f64, f64)]) {
    row_sums_body(g, w, h, tables, nf, rows)
}

/// The portable body, instantiated per target feature.
#[inline(always)]
fn row_sums_body(g: &[f32], w: usize, h: usize, tables: &[f64], nf: usize, rows: &mut [(f64, f64)]) {
    for (c, tab) in tables.chunks_exact(w * 2 * GROUP).enumerate() {
        // ROWS rows at a time: each sum is still one chain of additions in
        // x order, but the rows' chains are independent, so the additions'
        // latency overlaps instead of bounding the loop (one row's chains
        // are only as many as its sums' vector registers). The rows left
        // over are summed one at a time by the same code.
        let mut y = 0;
        while y + ROWS <= h {
            rows_at::<ROWS>(g, w, h, tab, c, nf, y, rows);
            y += ROWS;
        }
        for y in y..h {
            rows_at::<1>(g, w, h, tab, c, nf, y, rows);
        }
    }
}

/// Rows `y..y + R` of [`row_sums_body`] against the group `c` of
/// frequencies (its table `tab`), side by side.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn rows_at<const R: usize>(g: &[f32], w: usize, h: usize, tab: &[f64], c: usize, nf: usize, y: usize, rows: &mut [(f64, f64)]) {
    let mut acc = [[0f64; 2 * GROUP]; R];
    let lines: [&[f32]; R] = std::array::from_fn(|r| &g[(y + r) * w..(y + r + 1) * w]);
    for (x, t) in tab.chunks_exact(2 * GROUP).enumerate() {
        for (a, line) in acc.iter_mut().zip(&lines) {
            let v = line[x] as f64;
            for (a, &t) in a.iter_mut().zip(t) {
                *a += v * t;
            }
        }
    }
    for (r, a) in acc.iter().enumerate() {
        for t in 0..GROUP.min(nf - c * GROUP) {
            rows[(c * GROUP + t) * h + y + r] = (a[t], a[GROUP + t]);
        }
    }
}

/// Rows [`row_sums_body`] sums side by side.
const ROWS: usize = 4;

/// Bins of the profile [`width_phase`] folds the image into.
const NB: usize = 90;

/// What [`fold_body`] reads.
struct Fold<'a> {
    flat: &'a Gray,
    exclude: Option<&'a [u8]>,
    um: f64,
    n: [f64; 2],
    period: f64,
    step: usize,
}

/// `s.rem_euclid(p)` for `p > 0`, without the division loop of `fmod`:
/// the quotient `k = floor(s / p)` is the true one or one above it, and
/// `s - k p` in one rounding (a fused multiply-add) is then the true
/// remainder, exact, or that minus `p`, exact as well (Sterbenz: the true
/// remainder is then within an ulp of `p`); one correction gives the true
/// remainder. For negative `s` both this and `rem_euclid` round the true
/// remainder once. The only differences are a zero's sign and `p` itself
/// in place of 0, which give the same bin in [`bin_of`].
#[inline(always)]
fn euclid_rem(s: f64, p: f64) -> f64 {
    let k = (s / p).floor();
    let r = (-k).mul_add(p, s);
    if r < 0.0 {
        r + p
    } else if r >= p {
        r - p
    } else {
        r
    }
}

/// Profile bin of a position `s` along the normal, period `p`.
#[inline(always)]
fn bin_of(s: f64, p: f64) -> usize {
    ((euclid_rem(s, p) / p) * NB as f64) as usize % NB
}

/// [`fold_body`] with fused multiply-adds and SSE4.1 rounding inlined
/// (the portable build calls libm for both; the results are the same,
/// each being correctly rounded).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "fma,sse4.1")]
unsafe fn fold_fma(f: &Fold, sum: &mut [f64; NB], cnt: &mut [u64; NB]) {
    fold_body(f, sum, cnt)
}

/// Sum and count the image's pixels (every `step`-th each way, excluded
/// ones left out) per bin of their position along the normal.
#[inline(always)]
fn fold_body(f: &Fold, sum: &mut [f64; NB], cnt: &mut [u64; NB]) {
    let w = f.flat.w;
    for y in (0..f.flat.h).step_by(f.step) {
        for x in (0..w).step_by(f.step) {
            let i = y * w + x;
            if f.exclude.is_some_and(|m| m[i] != 0) {
                continue;
            }
            let s = ((x as f64 + 0.5) * f.n[0] + (y as f64 + 0.5) * f.n[1]) * f.um;
            let b = bin_of(s, f.period);
            sum[b] += f.flat.data[i] as f64;
            cnt[b] += 1;
        }
    }
}

/// Width and phase from the image folded modulo the period along the
/// normal: the stripe is the longest run brighter than the profile's mid level.
fn width_phase(flat: &Gray, exclude: Option<&[u8]>, um: f64, angle: f64, period: f64) -> (f64, f64) {
    let n = Stripes { angle_deg: angle, period_um: period, width_um: period, phase_um: 0.0 }.normal();
    let mut sum = [0f64; NB];
    let mut cnt = [0u64; NB];
    // Every other pixel on large images: a million samples over 90 bins
    // are plenty, and this loop would otherwise dominate the stage.
    let step = if flat.w * flat.h > 1 << 20 { 2 } else { 1 };
    let fold = Fold { flat, exclude, um, n, period, step };
    #[cfg(target_arch = "x86_64")]
    let done = if crate::simd::fma() && crate::simd::sse41() {
        // SAFETY: the CPU supports FMA and SSE4.1 (checked); the body is safe code.
        unsafe { fold_fma(&fold, &mut sum, &mut cnt) };
        true
    } else {
        false
    };
    #[cfg(not(target_arch = "x86_64"))]
    let done = false;
    if !done {
        fold_body(&fold, &mut sum, &mut cnt);
    }
    let raw: Vec<f64> = (0..NB).map(|b| if cnt[b] > 0 { sum[b] / cnt[b] as f64 } else { f64::NAN }).collect();
    let mean = raw.iter().filter(|v| v.is_finite()).sum::<f64>() / raw.iter().filter(|v| v.is_finite()).count().max(1) as f64;
    let raw: Vec<f64> = raw.iter().map(|v| if v.is_finite() { *v } else { mean }).collect();
    let prof: Vec<f64> = (0..NB).map(|b| (raw[(b + NB - 1) % NB] + 2.0 * raw[b] + raw[(b + 1) % NB]) / 4.0).collect();
    let (lo, hi) = prof.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let thr = 0.5 * (lo + hi);
    let above: Vec<bool> = prof.iter().map(|&v| v > thr).collect();
    if above.iter().all(|&a| a) || !above.iter().any(|&a| a) {
        return (0.5 * period, 0.0);
    }
    // Longest circular run of `above`, starting after a below bin.
    let start0 = (0..NB).find(|&b| !above[b]).unwrap_or(0);
    let (mut best_len, mut best_start) = (0usize, 0usize);
    let mut k = 0;
    while k < NB {
        let b = (start0 + k) % NB;
        if above[b] {
            let s = b;
            let mut len = 0;
            while k < NB && above[(start0 + k) % NB] {
                len += 1;
                k += 1;
            }
            if len > best_len {
                best_len = len;
                best_start = s;
            }
        } else {
            k += 1;
        }
    }
    // Sub-bin edges by linear interpolation of the threshold crossing.
    let cross = |below: usize, abv: usize| -> f64 {
        let (a, b) = (prof[below], prof[abv]);
        let t = if (b - a).abs() > 1e-12 { (thr - a) / (b - a) } else { 0.5 };
        below as f64 + 0.5 + t.clamp(0.0, 1.0) * if abv == (below + 1) % NB { 1.0 } else { -1.0 }
    };
    let rise = cross((best_start + NB - 1) % NB, best_start);
    let last = (best_start + best_len - 1) % NB;
    let fall = cross((last + 1) % NB, last);
    let mut len_bins = fall - rise;
    if len_bins <= 0.0 {
        len_bins += NB as f64;
    }
    let bin = period / NB as f64;
    let width = (len_bins * bin).clamp(bin, period - bin);
    let phase = ((rise - 0.5) * bin).rem_euclid(period);
    (width, phase)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn striped(w: usize, h: usize, st: Stripes, contrast: f32, seed: u64) -> Gray {
        let mut g = Gray::new(w, h);
        let mut s = seed;
        for y in 0..h {
            for x in 0..w {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let noise = ((s >> 33) as f32 / (1u64 << 31) as f32) - 0.5;
                let on = st.contains(x as f64 + 0.5, y as f64 + 0.5);
                g.data[y * w + x] = if on { contrast } else { 0.0 } + noise;
            }
        }
        g
    }

    #[test]
    fn finds_period_angle_width_phase() {
        let st = Stripes { angle_deg: 27.0, period_um: 37.0, width_um: 12.0, phase_um: 5.0 };
        let g = striped(400, 300, st, 0.3, 1);
        let d = detect(&g, None, 1.0, StripePx { min_period_px: 8.0, min_snr: 60.0 }).unwrap().unwrap();
        let s = d.stripes;
        assert!(d.snr > 60.0, "{}", d.snr);
        assert!((s.period_um - 37.0).abs() < 0.37, "{s:?}");
        let da = ((s.angle_deg - 27.0 + 90.0).rem_euclid(180.0) - 90.0).abs();
        assert!(da < 1.0, "{s:?}");
        assert!((s.width_um - 12.0).abs() < 2.0, "{s:?}");
        // Membership agrees with truth on most of the field.
        let mut agree = 0;
        for y in (0..300).step_by(3) {
            for x in (0..400).step_by(3) {
                agree += usize::from(s.contains(x as f64 + 0.5, y as f64 + 0.5) == st.contains(x as f64 + 0.5, y as f64 + 0.5));
            }
        }
        assert!(agree as f64 > 0.9 * (134 * 100) as f64, "{agree}");
    }

    #[test]
    fn noise_alone_is_not_significant() {
        let st = Stripes { angle_deg: 0.0, period_um: 30.0, width_um: 10.0, phase_um: 0.0 };
        let g = striped(300, 300, st, 0.0, 7);
        let d = detect(&g, None, 1.0, StripePx { min_period_px: 8.0, min_snr: 60.0 }).unwrap();
        assert!(d.is_none_or(|d| d.snr < 60.0), "{d:?}");
    }

    /// The remainder without `fmod` falls in the bin `rem_euclid` gives,
    /// near multiples of the period (where the quotient rounds up), at
    /// zero and for negative positions included.
    #[test]
    fn euclid_rem_bins_as_rem_euclid() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let old = |s: f64, p: f64| ((s.rem_euclid(p) / p) * NB as f64) as usize % NB;
        for _ in 0..200_000 {
            let p: f64 = rng.random_range(1.0..500.0);
            let k = rng.random_range(-5000i64..5000) as f64;
            let s = match rng.random_range(0..4) {
                0 => rng.random_range(-3.0e5..3.0e5),
                // At and beside a multiple of the period, to the last ulps.
                1 => k * p,
                2 => f64::from_bits((k * p).to_bits().wrapping_add(rng.random_range(0..4))),
                _ => f64::from_bits((k * p).to_bits().wrapping_sub(rng.random_range(0..4))),
            };
            if !s.is_finite() {
                continue; // below the bits of 0.0 lie NaNs
            }
            assert_eq!(bin_of(s, p), old(s, p), "s {s:e} p {p:e}");
            let (a, b) = (euclid_rem(s, p), s.rem_euclid(p));
            assert!(a == b || (a == 0.0 && (b == 0.0 || b == p)), "s {s:e} p {p:e}: {a:e} against {b:e}");
        }
    }

    /// Every instantiation of the fold and of the row sums this CPU runs
    /// gives the portable body's sums, bit for bit.
    #[test]
    fn vector_paths_equal_the_portable_bodies() {
        let st = Stripes { angle_deg: 63.0, period_um: 23.0, width_um: 9.0, phase_um: 2.0 };
        let g = striped(257, 131, st, 0.5, 9);
        let ex: Vec<u8> = (0..g.data.len()).map(|i| u8::from(i % 7 == 0)).collect();
        let n = st.normal();
        for (exclude, step) in [(None, 1), (Some(&ex[..]), 2)] {
            let f = Fold { flat: &g, exclude, um: 1.3, n, period: 23.0, step };
            let (mut s0, mut c0) = ([0f64; NB], [0u64; NB]);
            fold_body(&f, &mut s0, &mut c0);
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("fma") && std::arch::is_x86_feature_detected!("sse4.1") {
                let (mut s1, mut c1) = ([0f64; NB], [0u64; NB]);
                unsafe { fold_fma(&f, &mut s1, &mut c1) };
                assert_eq!(c0, c1);
                assert_eq!(s0.map(f64::to_bits), s1.map(f64::to_bits));
            }
            assert_eq!(c0.iter().sum::<u64>(), (0..g.h).step_by(step).flat_map(|y| (0..g.w).step_by(step).map(move |x| y * g.w + x)).filter(|&i| exclude.is_none_or(|m| m[i] == 0)).count() as u64);
        }
        let fxs: Vec<f64> = (0..19).map(|k| 0.01 + 0.003 * k as f64).collect();
        let tables = {
            let groups = fxs.len().div_ceil(GROUP);
            let mut t = vec![0f64; groups * g.w * 2 * GROUP];
            for (j, &fx) in fxs.iter().enumerate() {
                for x in 0..g.w {
                    let a = -2.0 * PI * fx * x as f64;
                    t[(j / GROUP) * g.w * 2 * GROUP + x * 2 * GROUP + j % GROUP] = a.cos();
                    t[(j / GROUP) * g.w * 2 * GROUP + x * 2 * GROUP + GROUP + j % GROUP] = a.sin();
                }
            }
            t
        };
        let bits = |r: &[(f64, f64)]| -> Vec<(u64, u64)> { r.iter().map(|&(a, b)| (a.to_bits(), b.to_bits())).collect() };
        let mut r0 = vec![(0f64, 0f64); fxs.len() * g.h];
        row_sums_body(&g.data, g.w, g.h, &tables, fxs.len(), &mut r0);
        // The body's rows side by side give each sum as one chain in x
        // order (131 rows: the last three are the one-row tail).
        for (j, &fx) in fxs.iter().enumerate() {
            for y in 0..g.h {
                let (mut re, mut im) = (0f64, 0f64);
                for x in 0..g.w {
                    let v = g.data[y * g.w + x] as f64;
                    re += v * tables[(j / GROUP) * g.w * 2 * GROUP + x * 2 * GROUP + j % GROUP];
                    im += v * tables[(j / GROUP) * g.w * 2 * GROUP + x * 2 * GROUP + GROUP + j % GROUP];
                }
                assert_eq!((re.to_bits(), im.to_bits()), (r0[j * g.h + y].0.to_bits(), r0[j * g.h + y].1.to_bits()), "fx {fx} y {y}");
            }
        }
        #[cfg(target_arch = "x86_64")]
        for (feature, run) in [
            ("avx2", row_sums_avx2 as unsafe fn(&[f32], usize, usize, &[f64], usize, &mut [(f64, f64)])),
            ("avx512f", row_sums_avx512),
        ] {
            if std::arch::is_x86_feature_detected!("avx2") && (feature == "avx2" || std::arch::is_x86_feature_detected!("avx512f")) {
                let mut r1 = vec![(0f64, 0f64); fxs.len() * g.h];
                unsafe { run(&g.data, g.w, g.h, &tables, fxs.len(), &mut r1) };
                assert_eq!(bits(&r0), bits(&r1), "{feature}");
            }
        }
        let mut r2 = vec![(0f64, 0f64); fxs.len() * g.h];
        row_sums(&g.data, g.w, g.h, &tables, fxs.len(), &mut r2);
        assert_eq!(bits(&r0), bits(&r2));
    }
}
