//! Neurite tracing: a multi-scale Hessian ridge filter (bright, elongated
//! structure; blobs score zero), hysteresis thresholding in noise units,
//! Zhang-Suen thinning and spur pruning. The graph of segments is built from
//! the pruned skeleton in `graph`.

use super::cv::{self, cv_err};
use super::load::Gray;
use crate::error::Result;
use opencv::core::Mat;
use opencv::prelude::*;


/// Ridge strength: max over scales of sigma^2 * (-l2 - |l1|)+, where l2 <= l1
/// are the Hessian eigenvalues. A bright line has l2 << 0 and l1 ~ 0; a
/// bright blob has l1 ~ l2 and scores about zero, which keeps somata and
/// debris out of the neurite mask.
///
/// Each scale is OpenCV's Gaussian blur, then the Hessian of the blurred
/// plane by Sobel's 3 x 3 stencils (second differences smoothed across by
/// [1 2 1] / 4, the cross term by central differences / 4; reflected
/// edges, as OpenCV's `BORDER_REFLECT`) taken and scored in one pass
/// ([`hessian_max`]): OpenCV's three Sobel filters and the pass reading
/// their planes cost three times as much (each filter copies its source
/// rows into a buffer of its own), and no derivative plane is stored.
pub fn ridge(z: &Gray, scales_px: &[f64]) -> Result<Gray> {
    let (w, h) = (z.w, z.h);
    let mut best = Gray::new(w, h);
    if w == 0 || h == 0 {
        return Ok(best);
    }
    let src = cv::to_mat(z)?;
    // One smoothed plane serves every scale: OpenCV writes each scale's
    // result over the last one's instead of allocating a fresh plane.
    let mut g = Mat::default();
    let mut rows = HessianRows::new(w);
    for &s in scales_px {
        if s > 0.0 {
            opencv::imgproc::gaussian_blur(&src, &mut g, opencv::core::Size::new(0, 0), s, s, opencv::core::BORDER_REFLECT).map_err(cv_err)?;
        } else {
            src.copy_to(&mut g).map_err(cv_err)?;
        }
        hessian_max(g.data_typed::<f32>().map_err(cv_err)?, w, h, (s * s) as f32, &mut best.data, &mut rows);
    }
    Ok(best)
}

/// Scratch rows of [`hessian_max`]: per column of the current row, the
/// vertical [1 2 1] sum, second difference and first difference of the
/// rows above and below, with one reflected column at either end.
pub struct HessianRows {
    smooth: Vec<f32>,
    second: Vec<f32>,
    first: Vec<f32>,
}

impl HessianRows {
    pub fn new(w: usize) -> Self {
        HessianRows { smooth: vec![0.0; w + 2], second: vec![0.0; w + 2], first: vec![0.0; w + 2] }
    }
}

/// `best = max(best, s2 * (-l2 - |l1|)+)` over the `w` x `h` plane `g`,
/// with the Hessian eigenvalues l2 <= l1 from the 3 x 3 Sobel stencils
/// (see [`ridge`]). The vector instantiations run the same operations in
/// the same order (Rust does not fuse multiplies and adds), so every CPU
/// gives the same bits; a test checks them against the portable body.
pub fn hessian_max(g: &[f32], w: usize, h: usize, s2: f32, best: &mut [f32], rows: &mut HessianRows) {
    assert!(g.len() >= w * h && best.len() >= w * h && rows.smooth.len() >= w + 2);
    #[cfg(target_arch = "x86_64")]
    {
        if crate::simd::avx512f() {
            // SAFETY: the CPU supports AVX-512F (checked); the body is safe code.
            return unsafe { hessian_max_avx512(g, w, h, s2, best, rows) };
        }
        if crate::simd::avx2() {
            // SAFETY: the CPU supports AVX2 (checked); the body is safe code.
            return unsafe { hessian_max_avx2(g, w, h, s2, best, rows) };
        }
    }
    hessian_max_body(g, w, h, s2, best, rows)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn hessian_max_avx512(g: &[f32], w: usize, h: usize, s2: f32, best: &mut [f32], rows: &mut HessianRows) {
    hessian_max_body(g, w, h, s2, best, rows)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn hessian_max_avx2(g: &[f32], w: usize, h: usize, s2: f32, best: &mut [f32], rows: &mut HessianRows) {
    hessian_max_body(g, w, h, s2, best, rows)
}

#[inline(always)]
fn hessian_max_body(g: &[f32], w: usize, h: usize, s2_scale: f32, best: &mut [f32], rows: &mut HessianRows) {
    let HessianRows { smooth, second, first } = rows;
    let (smooth, second, first) = (&mut smooth[..w + 2], &mut second[..w + 2], &mut first[..w + 2]);
    for y in 0..h {
        // Rows -1 and h reflect to rows 0 and h - 1.
        let up = &g[y.saturating_sub(1) * w..][..w];
        let mid = &g[y * w..][..w];
        let dn = &g[(y + 1).min(h - 1) * w..][..w];
        for ((((s, e), d), (&u, &m)), &n) in smooth[1..w + 1].iter_mut().zip(&mut second[1..w + 1]).zip(&mut first[1..w + 1]).zip(up.iter().zip(mid)).zip(dn) {
            *s = u + 2.0 * m + n;
            *e = u - 2.0 * m + n;
            *d = n - u;
        }
        for r in [&mut *smooth, &mut *second, &mut *first] {
            r[0] = r[1];
            r[w + 1] = r[w];
        }
        let out = &mut best[y * w..][..w];
        // Each column's three neighbours as slices of the row's length, so
        // the loop runs without bounds checks and vectorises.
        let (s0, s1, s2) = (&smooth[..w], &smooth[1..w + 1], &smooth[2..w + 2]);
        let (e0, e1, e2) = (&second[..w], &second[1..w + 1], &second[2..w + 2]);
        let (d0, d2) = (&first[..w], &first[2..w + 2]);
        for (x, o) in out.iter_mut().enumerate() {
            // xx: the second difference along x of the smoothed column sums;
            // yy: the vertical second differences smoothed along x; xy.
            let a = 0.25 * (s0[x] - 2.0 * s1[x] + s2[x]);
            let b = 0.25 * (e0[x] + 2.0 * e1[x] + e2[x]);
            let c = 0.25 * (d2[x] - d0[x]);
            let mean = 0.5 * (a + b);
            let rad = (0.25 * (a - b) * (a - b) + c * c).sqrt();
            let l1 = mean + rad;
            let l2 = mean - rad;
            let r = s2_scale * (-l2 - l1.abs()).max(0.0);
            // A select rather than a conditional store, so the loop vectorises.
            *o = if r > *o { r } else { *o };
        }
    }
}

/// Hysteresis: keep 8-connected components of `r > low` that contain a pixel
/// `r > high` and at least `min_px` pixels.
pub fn hysteresis(r: &Gray, low: f32, high: f32, min_px: usize) -> Vec<u8> {
    let (w, h) = (r.w, r.h);
    // The components by their runs (see [`super::ccl`]), not by OpenCV's
    // label plane; the low mask itself becomes the output, the runs of the
    // components that fail cleared.
    let mut m: Vec<u8> = r.data.iter().map(|&v| u8::from(v > low)).collect();
    let cc = super::ccl::components8(&m, w, h);
    let mut strong = vec![false; cc.comps.len()];
    for run in &cc.runs {
        let l = run.comp as usize;
        if !strong[l] {
            let at = run.y as usize * w;
            strong[l] = r.data[at + run.x0 as usize..at + run.x1 as usize].iter().any(|&v| v > high);
        }
    }
    for run in &cc.runs {
        let l = run.comp as usize;
        if !(strong[l] && cc.comps[l].area >= min_px) {
            let at = run.y as usize * w;
            m[at + run.x0 as usize..at + run.x1 as usize].fill(0);
        }
    }
    m
}

/// The 8-neighbourhood of the pixel at index `i` (not on the image border)
/// of a 0/1 mask as a byte: bit k is neighbour P(k+2) of Zhang and Suen,
/// in the order N, NE, E, SE, S, SW, W, NW.
#[inline]
fn code_at(m: &[u8], w: usize, i: usize) -> usize {
    let p = [m[i - w], m[i - w + 1], m[i + 1], m[i + w + 1], m[i + w], m[i + w - 1], m[i - 1], m[i - w - 1]];
    p.iter().enumerate().fold(0, |c, (k, &v)| c | (v as usize) << k)
}

/// Bit k of a neighbourhood code, as 0 or 1.
const fn bit(c: usize, k: usize) -> u8 {
    ((c >> (k % 8)) & 1) as u8
}

/// 0->1 transitions around the neighbourhood `c`, in order.
const fn transitions(c: usize) -> u8 {
    let mut a = 0;
    let mut k = 0;
    while k < 8 {
        if bit(c, k) == 0 && bit(c, k + 1) == 1 {
            a += 1;
        }
        k += 1;
    }
    a
}

/// Zhang and Suen's deletion test, for each sub-iteration and each
/// neighbourhood code: 2 to 6 set neighbours, one 0->1 transition, and the
/// sub-iteration's two products of P2, P4, P6, P8 zero. A table look-up per
/// pixel in place of the test.
const DELETABLE: [[bool; 256]; 2] = {
    let mut t = [[false; 256]; 2];
    let mut c = 0;
    while c < 256 {
        let (p2, p4, p6, p8) = (bit(c, 0), bit(c, 2), bit(c, 4), bit(c, 6));
        let b = c.count_ones();
        if b >= 2 && b <= 6 && transitions(c) == 1 {
            t[0][c] = p2 * p4 * p6 == 0 && p4 * p6 * p8 == 0;
            t[1][c] = p2 * p4 * p8 == 0 && p2 * p6 * p8 == 0;
        }
        c += 1;
    }
    t
};

/// [`crossing`] of each neighbourhood code.
const CROSSING: [u8; 256] = {
    let mut t = [0; 256];
    let mut c = 0;
    while c < 256 {
        t[c] = transitions(c);
        c += 1;
    }
    t
};

/// Zhang-Suen thinning (1984) of a 0/1 mask. The one-pixel border is
/// cleared first so the neighbourhood reads never leave the image.
pub fn thin(mask: &[u8], w: usize, h: usize) -> Vec<u8> {
    let mut m = mask.to_vec();
    if w < 3 || h < 3 {
        return vec![0; w * h];
    }
    for x in 0..w {
        m[x] = 0;
        m[(h - 1) * w + x] = 0;
    }
    for y in 0..h {
        m[y * w] = 0;
        m[y * w + w - 1] = 0;
    }
    let mut active = cv::nonzero_indices(&m);
    let mut del = Vec::new();
    loop {
        let mut changed = false;
        for deletable in &DELETABLE {
            del.clear();
            for &i in &active {
                // Set pixels are off the cleared border: the neighbours
                // are read by index, without the coordinates' divisions.
                if m[i] != 0 && deletable[code_at(&m, w, i)] {
                    del.push(i);
                }
            }
            for &i in &del {
                m[i] = 0;
            }
            changed |= !del.is_empty();
        }
        active.retain(|&i| m[i] != 0);
        if !changed {
            break;
        }
    }
    m
}

/// Crossing number of the pixel at (x, y), not on the border, of a 0/1
/// mask: 0->1 transitions around the 8-neighbourhood. 1 is an end, 2 a
/// line pixel, 3 or more a junction (0 an isolated pixel or one with all
/// neighbours set); robust to staircase corners that a plain neighbour
/// count would call junctions.
#[inline]
pub fn crossing(m: &[u8], w: usize, x: usize, y: usize) -> u8 {
    CROSSING[code_at(m, w, y * w + x)]
}

pub const OFFS: [(i64, i64); 8] = [(0, -1), (1, -1), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1)];

/// Remove end branches shorter than `spur_px` that end on a junction, twice
/// (pruning can expose new short spurs). Isolated short pieces are left for
/// the length filter, so pruning never deletes a whole neurite.
pub fn prune(sk: &mut [u8], w: usize, h: usize, spur_px: usize) {
    for _ in 0..2 {
        // Interior pixels row by row, the skeleton tested first: most
        // pixels are background, and deriving each one's coordinates from
        // its index (two divisions) cost more than the test itself.
        let mut ends = Vec::new();
        for y in 1..h.saturating_sub(1) {
            for x in 1..w.saturating_sub(1) {
                if sk[y * w + x] != 0 && crossing(sk, w, x, y) == 1 {
                    ends.push(y * w + x);
                }
            }
        }
        for e in ends {
            if sk[e] == 0 {
                continue;
            }
            let mut path = vec![e];
            let mut prev = usize::MAX;
            let mut cur = e;
            let mut hit_junction = false;
            while path.len() <= spur_px {
                let (x, y) = (cur % w, cur / w);
                // Any junction next to the current pixel ends the spur; this
                // must be checked before stepping on, or the trace would turn
                // into the main line diagonally and miss the junction.
                let mut next = None;
                for (k, (dx, dy)) in OFFS.iter().enumerate() {
                    let (nx, ny) = ((x as i64 + dx) as usize, (y as i64 + dy) as usize);
                    let j = ny * w + nx;
                    if sk[j] == 0 || j == prev || path.contains(&j) {
                        continue;
                    }
                    if nx > 0 && ny > 0 && nx + 1 < w && ny + 1 < h && crossing(sk, w, nx, ny) >= 3 {
                        hit_junction = true;
                    }
                    if next.is_none() || k % 2 == 0 {
                        next = Some(j);
                    }
                }
                if hit_junction {
                    break;
                }
                let Some(n) = next else { break };
                let (nx, ny) = (n % w, n / w);
                if nx == 0 || ny == 0 || nx + 1 >= w || ny + 1 >= h {
                    break;
                }
                prev = cur;
                cur = n;
                path.push(n);
            }
            if hit_junction && path.len() < spur_px {
                for &p in &path {
                    sk[p] = 0;
                }
            }
        }
    }
}

/// Remove skeleton pieces (8-connected) with fewer than `min_px` pixels:
/// noise ridges survive hysteresis as short isolated strokes.
pub fn drop_short(sk: &mut [u8], w: usize, h: usize, min_px: usize) {
    // By runs (see [`super::ccl`]): no label plane.
    let cc = super::ccl::components8(sk, w, h);
    for run in &cc.runs {
        if cc.comps[run.comp as usize].area < min_px {
            let at = run.y as usize * w;
            sk[at + run.x0 as usize..at + run.x1 as usize].fill(0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ridge_prefers_lines_to_blobs() {
        let (w, h) = (80, 60);
        let mut g = Gray::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let line = (-(y as f32 - 15.0).powi(2) / 2.0).exp();
                let d2 = (x as f32 - 40.0).powi(2) + (y as f32 - 42.0).powi(2);
                let blob = if d2 < 49.0 { 1.0 } else { 0.0 };
                g.data[y * w + x] = line + blob;
            }
        }
        let r = ridge(&g, &[1.0, 2.0]).unwrap();
        assert!(r.at(40, 15) > 5.0 * r.at(40, 42).max(1e-3), "{} {}", r.at(40, 15), r.at(40, 42));
    }

    /// A `w` x `h` plane of pseudo-random values in [0, 1).
    fn noise(w: usize, h: usize, seed: u32) -> Gray {
        let mut z = Gray::new(w, h);
        let mut v = seed;
        for p in z.data.iter_mut() {
            v = v.wrapping_mul(1664525).wrapping_add(1013904223);
            *p = (v >> 8) as f32 / (1u32 << 24) as f32;
        }
        z
    }

    /// The ridge score `weight * (-l2 - |l1|)+` of `g` from OpenCV's three
    /// Sobel filters (scale 1/4, reflected edges).
    fn sobel_ridge(g: &Mat, weight: f32) -> Vec<f32> {
        let d = |dx: i32, dy: i32| {
            let mut out = Mat::default();
            opencv::imgproc::sobel(g, &mut out, opencv::core::CV_32F, dx, dy, 3, 0.25, 0.0, opencv::core::BORDER_REFLECT).unwrap();
            out.data_typed::<f32>().unwrap().to_vec()
        };
        let (xx, yy, xy) = (d(2, 0), d(0, 2), d(1, 1));
        (0..xx.len())
            .map(|i| {
                let (a, b, c) = (xx[i], yy[i], xy[i]);
                let mean = 0.5 * (a + b);
                let rad = (0.25 * (a - b) * (a - b) + c * c).sqrt();
                weight * (-(mean - rad) - (mean + rad).abs()).max(0.0)
            })
            .collect()
    }

    /// The one-pass Hessian of `g` at `weight` over a plane already holding
    /// values (below and above the scores, so the select is exercised) is
    /// the larger of those and OpenCV's score, to float rounding (a wrong
    /// stencil or edge rule would be off by the values' own size; -l2 -
    /// |l1| is -(xx + yy) or the discriminant's root, sums in which a few
    /// ulps of derivatives of order one can cancel); and every
    /// instantiation this CPU runs gives the portable body's bits.
    fn check_hessian(g: &Mat, w: usize, h: usize, weight: f32) {
        let own = sobel_ridge(g, weight);
        let top = own.iter().fold(0.0f32, |a, &b| a.max(b));
        assert!(top > 0.0, "{w} x {h}");
        let base: Vec<f32> = (0..w * h).map(|i| top * ((i * 7 % 5) as f32 / 4.0)).collect();
        let gd = g.data_typed::<f32>().unwrap();
        let mut rows = HessianRows::new(w);
        let mut plain = base.clone();
        hessian_max_body(gd, w, h, weight, &mut plain, &mut rows);
        for (i, (&p, (&b, &o))) in plain.iter().zip(base.iter().zip(&own)).enumerate() {
            assert!((p - b.max(o)).abs() <= 1e-4 * top, "{w} x {h}, pixel ({}, {}): {p} against {}", i % w, i / w, b.max(o));
        }
        #[cfg(target_arch = "x86_64")]
        for (ok, f) in [
            (std::arch::is_x86_feature_detected!("avx2"), hessian_max_avx2 as unsafe fn(&[f32], usize, usize, f32, &mut [f32], &mut HessianRows)),
            (std::arch::is_x86_feature_detected!("avx512f"), hessian_max_avx512),
        ] {
            if ok {
                let mut out = base.clone();
                unsafe { f(gd, w, h, weight, &mut out, &mut rows) };
                assert!(out.iter().zip(&plain).all(|(a, b)| a.to_bits() == b.to_bits()));
            }
        }
        let mut out = base.clone();
        hessian_max(gd, w, h, weight, &mut out, &mut rows);
        assert!(out.iter().zip(&plain).all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    /// The one-pass Hessian is OpenCV's: on a noise image taller and wider
    /// than a vector's lanes, at each scale's blurred plane (the plane
    /// itself at scale 0, whose ridge [`ridge`] weighs by 0, so it is
    /// checked at weight 1), see [`check_hessian`]; and the ridge from
    /// the Gaussian blur and OpenCV's Sobel filters, maximised over the
    /// scales, agrees with [`ridge`] at every pixel, edges included.
    #[test]
    fn one_pass_hessian_is_opencvs_sobel_hessian() {
        let (w, h) = (70, 41);
        let z = noise(w, h, 12345);
        let scales = [0.0, 1.0, 2.5];
        let got = ridge(&z, &scales).unwrap();
        let src = cv::to_mat(&z).unwrap();
        let mut want = vec![0.0f32; w * h];
        for &s in &scales {
            let mut g = Mat::default();
            if s > 0.0 {
                opencv::imgproc::gaussian_blur(&src, &mut g, opencv::core::Size::new(0, 0), s, s, opencv::core::BORDER_REFLECT).unwrap();
            } else {
                src.copy_to(&mut g).unwrap();
            }
            for (w, r) in want.iter_mut().zip(sobel_ridge(&g, (s * s) as f32)) {
                *w = if r > *w { r } else { *w };
            }
            check_hessian(&g, w, h, if s > 0.0 { (s * s) as f32 } else { 1.0 });
        }
        let top = want.iter().fold(0.0f32, |a, &b| a.max(b));
        assert!(top > 0.0);
        for (i, (a, b)) in got.data.iter().zip(&want).enumerate() {
            assert!((a - b).abs() <= 1e-4 * top, "pixel ({}, {}): {a} against {b} (largest {top})", i % w, i / w);
        }
    }

    /// Planes narrower or shorter than the stencils (one, two, three
    /// pixels) and empty ones: the ridge filter gives a plane of the
    /// image's size, finite and non-negative, and its one-pass Hessian is
    /// OpenCV's there too (both reflect the edges, a one-pixel edge onto
    /// itself).
    #[test]
    fn ridge_handles_tiny_and_odd_images() {
        for (k, (w, h)) in [(1, 1), (3, 5), (5, 3), (2, 7), (7, 2), (1, 6), (6, 1)].into_iter().enumerate() {
            let z = noise(w, h, 7 + k as u32);
            let r = ridge(&z, &[0.7, 1.0, 2.5]).unwrap();
            assert_eq!((r.w, r.h, r.data.len()), (w, h, w * h));
            assert!(r.data.iter().all(|v| v.is_finite() && *v >= 0.0), "{w} x {h}: {:?}", r.data);
            // A one-pixel plane has no curvature to score.
            if w * h > 1 {
                let mut g = Mat::default();
                cv::to_mat(&z).unwrap().copy_to(&mut g).unwrap();
                check_hessian(&g, w, h, 1.0);
            } else {
                assert_eq!(r.data, [0.0]);
            }
        }
        for (w, h) in [(0, 0), (0, 4), (4, 0)] {
            assert!(ridge(&Gray::new(w, h), &[1.0]).unwrap().data.is_empty());
        }
    }

    /// The whole pipeline on planes smaller than any soma or stripe period
    /// (down to one pixel), in every modality: it runs, and reports an
    /// empty culture of the image's size, with planes of the image's size.
    #[test]
    fn segment_pipeline_handles_tiny_and_odd_images() {
        use super::super::{segment, Modality, Params, PatternSource};
        for (k, (w, h)) in [(1, 1), (3, 5), (5, 3), (2, 7), (7, 2), (1, 6), (17, 9)].into_iter().enumerate() {
            let z = noise(w, h, 99 + k as u32);
            for modality in [Modality::Auto, Modality::Phase, Modality::Dhm, Modality::Brightfield, Modality::Fluorescence] {
                let seg = segment(&z, 1.0, modality, &Params::default(), PatternSource::Image).unwrap();
                let c = &seg.culture;
                assert_eq!((seg.w, seg.h, c.size_um), (w, h, [w as f64, h as f64]));
                assert_eq!((seg.soma_labels.len(), seg.skeleton.len()), (w * h, w * h));
                assert!(c.somata.is_empty() && c.stripes.is_none(), "{w} x {h} {modality:?}");
                let o = c.observed.as_ref().unwrap();
                assert!(o.connections.is_empty() && o.soma_count == 0 && o.neurite_length_um.is_finite() && o.neurite_length_um >= 0.0, "{w} x {h} {modality:?}");
            }
        }
    }

    #[test]
    fn thinning_gives_one_pixel_line_and_prune_drops_spur() {
        let (w, h) = (60, 30);
        let mut m = vec![0u8; w * h];
        for y in 13..17 {
            for x in 5..55 {
                m[y * w + x] = 1;
            }
        }
        // A short side branch.
        for y in 8..13 {
            m[y * w + 30] = 1;
            m[y * w + 31] = 1;
        }
        let mut sk = thin(&m, w, h);
        for x in 10..50 {
            let col: u8 = (0..h).map(|y| sk[y * w + x]).sum();
            assert!(col >= 1, "column {x} empty");
        }
        prune(&mut sk, w, h, 8);
        let above: u8 = (0..12).map(|y| sk[y * w + 30] + sk[y * w + 31]).sum();
        assert_eq!(above, 0);
        let n: usize = sk.iter().map(|&v| v as usize).sum();
        assert!(n > 35 && n < 55, "{n}");
    }
}
