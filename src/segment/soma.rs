//! Soma detection: threshold the noise-normalised image at soma scale, open
//! with a disc narrower than the smallest soma (neurites and debris vanish),
//! split touching somata by a marker-controlled watershed on the distance
//! transform, and keep regions whose area lies within the soma size limits.
//! A region elongated like two touching discs whose neck blur has filled
//! (phase, brightfield) is cut in two along their radical axis.
//! A region that lies wholly below half the height of the brighter maximum
//! whose intensity basin it belongs to (a flank of that object: the mesh
//! or a neurite leaving a soma) is not a soma. A second, stricter pass
//! finds isolated small somata below the main pass's floor, which its
//! opening removes, and splits clusters of touching ones.

use super::cv::{self, cv_err};
use super::load::Gray;
use crate::error::Result;
use opencv::core::Mat;
use opencv::prelude::*;

use std::collections::BinaryHeap;

/// A detected soma, in pixel units (centre at pixel-centre coordinates + 0.5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Label in the label image (1-based).
    pub label: u32,
    pub x_px: f64,
    pub y_px: f64,
    pub area_px: usize,
    /// Radius of the largest disc inside the core, pixels.
    pub inscribed_px: f64,
}

/// Soma labels (0 = background, 1.. = somata in `blobs` order) and the blobs.
pub struct Somata {
    pub labels: Vec<u32>,
    pub blobs: Vec<Blob>,
}

/// Parameters already converted to pixels.
#[derive(Debug, Clone, Copy)]
pub struct SomaPx {
    pub r_min: f64,
    pub r_max: f64,
    pub threshold_z: f64,
    /// Neighbourhood of the local maximum for the half-maximum cut, in r_min.
    pub local_max_factor: f64,
    /// Smallest radius of the small-soma pass ([`small_somata`]); no such
    /// pass when it is not below `r_min`.
    pub r_small: f64,
    /// Largest fraction of a small soma's surrounding ring above its half height.
    pub small_ring_max: f64,
    /// Side of the blocks in which the local noise threshold is measured
    /// ([`local_threshold_rows`]), pixels.
    pub noise_window: f64,
    /// Whether the small pass measures its size floor on the extent (as
    /// the main pass does) rather than on the half-maximum core: for the
    /// dome-shaped somata of phase and DHM images, whose half-height
    /// contour lies inside the edge. In fluorescence a soma is a blurred
    /// flat disc whose half-height contour is its edge, and the extent of
    /// a particle lying on a neurite would count the neurite's blur.
    /// Only with it does the small pass split clusters of touching small
    /// somata: the dense, touching small domes of phase and DHM cultures;
    /// in fluorescence and brightfield a cluster of that size is more
    /// often a neurite crossing or a bead of debris than several somata
    /// (the synthetic sweep lost 0.010 soma F1 on fluorescence with it).
    pub small_extent: bool,
    /// Whether a second cut looks for dim somata touching a brighter one
    /// (see [`detect`]): phase and brightfield, whose somata are discs.
    /// In fluorescence the flanks of bright stripes, and in DHM the dense
    /// neurite mesh around somata, form plateaus the second cut would take
    /// for dim somata (the synthetic sweep lost 0.10 soma F1 on striped
    /// fluorescence with it, the real DHM images up to 0.01).
    pub shoulders: bool,
    /// Whether a region elongated like two touching discs is split in two
    /// ([`split_elongated`]): phase and brightfield, whose somata are
    /// discs. DHM somata are domes and fluorescent ones blurred discs, and
    /// in the real DHM cultures many somata are spindles or elongated
    /// bodies as long as two discs (soma F1 there fell by 0.006-0.015 with
    /// it, on the synthetic fluorescence images by 0.002; phase gained
    /// 0.0036, DHM and brightfield were unchanged).
    pub pairs: bool,
}

pub fn detect(z: &Gray, p: SomaPx) -> Result<Somata> {
    let (w, h) = (z.w, z.h);
    // Smoothing at a quarter of the smallest radius suppresses pixel noise
    // without rounding off the necks between touching somata.
    let s = cv::gauss(z, (0.25 * p.r_min).max(1.0))?;
    let (m, sd) = cv::robust_stats(&s.data);
    let thr = m + p.threshold_z as f32 * sd.max(1e-6);
    // Core: above the noise threshold and above half the local maximum
    // (within 1.5 r_min). The half-maximum contour is where a soma's edge
    // is, whatever its brightness, so dim somata keep their size, halos and
    // blur stay outside, and touching somata keep a neck between them.
    // A square window: separable, so fast on large images; the exact
    // shape of the neighbourhood does not matter for a half-maximum cut.
    let window = {
        let r = (p.local_max_factor * p.r_min).round().max(1.0) as i32;
        opencv::imgproc::get_structuring_element(opencv::imgproc::MORPH_RECT, opencv::core::Size::new(2 * r + 1, 2 * r + 1), opencv::core::Point::new(-1, -1))
            .map_err(cv_err)?
    };
    let window_max = |g: &Gray| -> Result<Gray> {
        let src = cv::to_mat(g)?;
        // SAFETY: a dilation writes every pixel of its output.
        unsafe { cv::into_plane(w, h, |dst| opencv::imgproc::dilate_def(&src, dst, &window).map_err(cv_err)) }
    };
    let mut local_max = window_max(&s)?;
    // The image-wide noise figure is an upper bound: where dense neurite
    // mesh covers much of the field its texture inflates the spread, and
    // dim somata in the sparser parts fall below a threshold they clear
    // against their own surroundings. The threshold is lowered, never
    // raised, to the level measured in blocks of the image.
    // Every later use of the threshold is the one test of a pixel against
    // it: kept as a byte per pixel, made row by row as the thresholds are,
    // so no plane of them is made. The lowest threshold is folded in the
    // same raster order as over a plane.
    let mut thr_min = thr;
    let mut over: Vec<bool> = Vec::with_capacity(w * h);
    local_threshold_rows(&s, p.noise_window.round().max(8.0) as usize, p.threshold_z as f32, 0.25 * sd, thr, |y, t| {
        thr_min = t.iter().fold(thr_min, |a, &b| a.min(b));
        over.extend(s.data[y * w..(y + 1) * w].iter().zip(t).map(|(&v, &t)| v > t));
    });
    // Peak of every pixel's intensity basin (see [`basins`]), for the
    // flank test below and the shoulder cut.
    let basins = basins(&s, thr_min, p.threshold_z as f32 * sd.max(1e-6));
    // Pixels above the noise threshold and half of the way from the
    // background to their local maximum (the core), and a quarter of the
    // way (the extent mask, see below, cut now so the planes it is cut from
    // can go as soon as their other uses are past): both in one pass.
    let (mut mask, mut ext_raw) = (vec![0u8; w * h], vec![0u8; w * h]);
    for ((((c, e), &v), &lm), &over) in mask.iter_mut().zip(&mut ext_raw).zip(&s.data).zip(&local_max.data).zip(&over) {
        *c = u8::from(over & (v >= 0.5 * (lm - m) + m));
        *e = u8::from(over & (v >= 0.25 * (lm - m) + m));
    }
    // A region far larger than any soma is bright substrate (a stripe, a
    // glial carpet) that the background window could not follow, perhaps
    // with somata on it: its median becomes the local background and the
    // noise and half-maximum tests are applied again above it. The
    // shoulder cut below leaves those regions as they are: their pixels
    // are cleared in the plane of the noise test, whose only later use
    // that cut is, rather than marked in a plane of their own.
    {
        // Only the regions found too large by their area have their pixels
        // gathered (from their runs, in raster order); most images have none.
        let cc = super::ccl::components8(&mask, w, h);
        let big = std::f64::consts::PI * p.r_max * p.r_max;
        let mut members: Vec<Option<Vec<usize>>> = cc.comps.iter().enumerate().map(|(l, c)| (l > 0 && c.area as f64 > big).then(Vec::new)).collect();
        for r in &cc.runs {
            if let Some(px) = &mut members[r.comp as usize] {
                px.extend(r.y as usize * w + r.x0 as usize..r.y as usize * w + r.x1 as usize);
            }
        }
        for px in members.iter().flatten() {
            let base = cv::median_of(px.iter().map(|&i| s.data[i]));
            for &i in px {
                let v = s.data[i];
                let keep = v - base > p.threshold_z as f32 * sd && v >= 0.5 * (local_max.data[i] - base) + base;
                if !keep {
                    mask[i] = 0;
                }
                over[i] = false;
            }
        }
    }
    let mm = cv::mask_to_mat(&mask, w, h)?;
    // Opening with a disc of ~3/4 the smallest soma radius removes what is
    // thinner than a soma: neurites, their crossings, debris.
    let mut opened = Mat::default();
    let r_open = (0.75 * p.r_min).ceil().max(1.0) as i32;
    opencv::imgproc::morphology_ex_def(&mm, &mut opened, opencv::imgproc::MORPH_OPEN, &cv::disc(r_open)?).map_err(cv_err)?;
    let mut mask = cv::mat_u8(&opened)?;
    drop(opened);
    // Shoulders: a dim soma touching a bright one has no dip between them
    // (it is a plateau on the bright one's flank, one intensity basin), so
    // the half-maximum cut against the bright neighbour leaves only a
    // crescent of it, which the opening removes or the flank test rejects.
    // A second cut measures what lies outside the first one's somata
    // against the brightest such pixel nearby: the core kept is the opened
    // mask above half its basin's peak (a crescent below it is a flank of
    // the bright soma and is cut again with the rest), the pixels within
    // one pixel of the core are left out (so the second cut's regions stay
    // apart from the first's), and the rest is cut at half the local
    // maximum of the pixels outside that margin, and opened alike. Its
    // regions are measured for the marker surface against that maximum.
    // Past this cut the local maximum is read only by the marker surface,
    // so the second cut's maximum is written over it at that cut's regions.
    let mut shoulder_m = Mat::default();
    let mut shoulder: &[u8] = &[];
    if p.shoulders {
        // Blocks outside the opened mask (most of the image) are passed
        // over whole.
        for (at, block) in cv::nonzero_blocks_mut(&mut mask) {
            for (i, v) in (at..).zip(block.iter_mut()) {
                if *v != 0 && s.data[i] < 0.5 * (basins.peak(&s, i) - m) + m {
                    *v = 0;
                }
            }
        }
        let k3 = opencv::imgproc::get_structuring_element(opencv::imgproc::MORPH_RECT, opencv::core::Size::new(3, 3), opencv::core::Point::new(-1, -1))
            .map_err(cv_err)?;
        let mut near_m = Mat::default();
        opencv::imgproc::dilate_def(&cv::mask_to_mat(&mask, w, h)?, &mut near_m, &k3).map_err(cv_err)?;
        let near = near_m.data_typed::<u8>().map_err(cv_err)?;
        let outside = Gray { w, h, data: s.data.iter().zip(near).map(|(&v, &n)| if n != 0 { m } else { v }).collect() };
        let lm2 = window_max(&outside)?;
        drop(outside);
        // Bright substrate measured above its own median stays as it was
        // (its pixels were cleared in `over` when it was measured). The
        // tests are combined without branches, so the loop vectorises.
        // The cut is made in the plane of the noise test, whose last use it
        // is, rather than in a fresh one.
        for (((o, &n), &v), &l2) in over.iter_mut().zip(near).zip(&s.data).zip(&lm2.data) {
            *o = (n == 0) & *o & (v >= 0.5 * (l2 - m) + m);
        }
        drop(near_m);
        // SAFETY: a bool is a byte holding 0 or 1, so the plane read as
        // bytes is the 0/1 mask of the cut.
        let cut: &[u8] = unsafe { std::slice::from_raw_parts(over.as_ptr().cast::<u8>(), over.len()) };
        opencv::imgproc::morphology_ex_def(&cv::mask_to_mat(cut, w, h)?, &mut shoulder_m, opencv::imgproc::MORPH_OPEN, &cv::disc(r_open)?).map_err(cv_err)?;
        // Read in its Mat, not copied out.
        shoulder = shoulder_m.data_typed::<u8>().map_err(cv_err)?;
        cv::for_each_nonzero(shoulder, |i, _| {
            mask[i] = 1;
            local_max.data[i] = lm2.data[i];
        });
    }
    drop(over);
    let mask = mask;
    let dt = distance(&mask, w, h)?;
    // Marker surface: the distance transform weighted by brightness relative
    // to the local maximum. Blur and the half-maximum cut fill the neck
    // between touching somata in the mask, but their brightness still dips
    // there; a soma's own centre is its brightest part.
    let surf = Gray {
        w,
        h,
        data: dt
            .data
            .iter()
            .zip(&s.data)
            .zip(&local_max.data)
            .map(|((&d, &v), &lm)| d * ((v - m) / (lm - m).max(1e-6)).clamp(0.0, 1.0))
            .collect(),
    };
    drop(local_max);
    let markers = find_markers(&surf, &dt, &mask, p.r_min);
    let mut labels = watershed(&surf, &mask, &markers);
    drop(surf);
    let n = if p.pairs { split_elongated(&mut labels, markers.len(), w, h, p.r_min)? } else { markers.len() };
    // Region statistics in one pass over the labels: centroid sums, area,
    // inscribed radius, the brightest pixel (the first in raster order
    // among equals) and whether a region touches another (4-adjacent).
    let mut sx = vec![0f64; n + 1];
    let mut sy = vec![0f64; n + 1];
    let mut area = vec![0usize; n + 1];
    let mut inscribed = vec![0f32; n + 1];
    let mut peak = vec![f32::MIN; n + 1];
    let mut peak_at = vec![0usize; n + 1];
    let mut touches = vec![false; n + 1];
    for y in 0..h {
        // Blocks of background pixels are passed over whole (see
        // [`cv::nonzero_blocks`]): somata cover a few percent of the
        // image. The pixels of regions are met in raster order still.
        cv::for_each_nonzero(&labels[y * w..(y + 1) * w], |x, l| {
            let (i, l) = (y * w + x, l as usize);
            inscribed[l] = inscribed[l].max(dt.data[i]);
            sx[l] += x as f64 + 0.5;
            sy[l] += y as f64 + 0.5;
            area[l] += 1;
            if s.data[i] > peak[l] {
                peak[l] = s.data[i];
                peak_at[l] = i;
            }
            for j in [(x + 1 < w).then(|| i + 1), (y + 1 < h).then(|| i + w)].into_iter().flatten() {
                let k = labels[j] as usize;
                if k != 0 && k != l {
                    touches[l] = true;
                    touches[k] = true;
                }
            }
        });
    }
    drop(dt);
    // Contrast with the surroundings: the brightest pixel of a region against
    // the median of a 2-pixel ring just outside it (pixels of no region). A
    // soma stands out from what surrounds it by at least 30% of its height
    // above the background; a flat patch of bright substrate that passed
    // the cuts does not.
    // Flanks: the half-maximum cut above measures each pixel against the
    // brightest pixel within 1.5 r_min, so a region beyond that reach keeps
    // pixels that lie on the flank of a brighter object: a patch of dense
    // neurite mesh running down from a soma, a neurite widening into it.
    // The intensity basin of a region's peak (see [`basins`]) tells
    // which maximum it belongs to, however far; a region whose own peak
    // lies below half that maximum's height is its flank, outside its
    // half-maximum contour, and not a soma. A dim soma beside a bright one
    // keeps its own basin when its peak rises `threshold_z` noise sigmas
    // above the saddle between them (the same test as against the
    // background), and then is measured against itself.
    let basin: Vec<f32> = peak_at.iter().map(|&i| basins.peak(&s, i)).collect();
    drop(basins);
    let flank = |l: usize| -> bool { l > 0 && peak[l] < 0.5 * (basin[l] - m) + m };
    // The labelled pixels in index order: the seeds of the ring's growth
    // and of the extent's.
    let seeds = cv::nonzero_indices(&labels);
    let ring = ring_values(&mut labels, w, h, &seeds, &s, n);
    let stands_out = |l: usize| -> bool {
        if ring[l].is_empty() {
            return true;
        }
        let around = cv::median(&ring[l]);
        peak[l] - around >= 0.3 * (peak[l] - m)
    };
    // Extent: the half-maximum core lies inside a soma's edge wherever the
    // soma is dome-shaped (DHM, phase: the half-height contour of a dome is
    // at 0.87 of its radius) or blurred, so a small soma's core falls below
    // the size limit. The size limit is applied to the core grown by up to
    // half the smallest radius through pixels above the noise threshold and
    // a quarter of the local maximum, where the profile meets the
    // background, after the same opening as the core: neurites leaving a
    // soma, or crossing at a blob too small to be one, add no extent.
    let ext_area = {
        let mut opened = Mat::default();
        opencv::imgproc::morphology_ex_def(&cv::mask_to_mat(&ext_raw, w, h)?, &mut opened, opencv::imgproc::MORPH_OPEN, &cv::disc(r_open)?)
            .map_err(cv_err)?;
        let ext = opened.data_typed::<u8>().map_err(cv_err)?;
        let grow = (0.5 * p.r_min).ceil().max(1.0) as u32;
        let mut area_ext = area.clone();
        // Grown in the label plane itself, the pixels taken listed and
        // cleared again afterwards, rather than in a copy of the plane.
        // The seeds are the ring's, listed above.
        let mut taken = Vec::new();
        grow4(w, h, seeds, grow, |i, j| {
            if labels[j] == 0 && ext[j] != 0 {
                labels[j] = labels[i];
                area_ext[labels[i] as usize] += 1;
                taken.push(j);
                true
            } else {
                false
            }
        });
        for j in taken {
            labels[j] = 0;
        }
        area_ext
    };
    let a_min = std::f64::consts::PI * p.r_min * p.r_min;
    let a_max = std::f64::consts::PI * p.r_max * p.r_max;
    let mut remap = vec![0u32; n + 1];
    let mut blobs = Vec::new();
    for l in 1..=n {
        let a = area[l] as f64;
        let compact = compact(inscribed[l] as f64, a);
        // A watershed fragment wedged between touching somata has no edge of
        // its own to grow into: the extent counts only for free regions.
        let size = if touches[l] { a } else { ext_area[l] as f64 };
        // A region of the shoulder cut lies on a brighter soma's flank by
        // construction: instead of the flank test it must stand out from
        // its ring by half its height (mesh plateaus on phase and
        // brightfield images stand out less).
        let own = if !shoulder.is_empty() && shoulder[peak_at[l]] != 0 {
            !ring[l].is_empty() && peak[l] - cv::median(&ring[l]) >= 0.5 * (peak[l] - m)
        } else {
            stands_out(l) && !flank(l)
        };
        if size >= a_min && a <= a_max && compact && own {
            let new = blobs.len() as u32 + 1;
            remap[l] = new;
            blobs.push(Blob { label: new, x_px: sx[l] / a, y_px: sy[l] / a, area_px: area[l], inscribed_px: inscribed[l] as f64 });
        }
    }
    // In place, passing over blocks of background pixels (label 0 stays 0).
    for (_, block) in cv::nonzero_blocks_mut(&mut labels) {
        block.iter_mut().for_each(|l| *l = remap[*l as usize]);
    }
    if p.r_small < p.r_min {
        let small = small_somata(&s, &mm, &ext_raw, &labels, SmallPx { r_small: p.r_small, r_max: p.r_min, r_open_main: r_open, m, sd, threshold_z: p.threshold_z, ring_max: p.small_ring_max, extent: p.small_extent })?;
        for (px, b) in small {
            let label = blobs.len() as u32 + 1;
            for i in px {
                labels[i] = label;
            }
            blobs.push(Blob { label, ..b });
        }
    }
    Ok(Somata { labels, blobs })
}

/// Smallest ratio of the long to the short axis (from the second moments)
/// of a region that is taken for two touching somata (1.75). A disc-shaped
/// soma (phase, brightfield; see [`SomaPx::pairs`]) is at most a 4:5
/// ellipse, rarely beyond 2:3 (aspect 1.5); two equal discs of radius r whose centres lie d apart have aspect
/// about sqrt(1 + (d / r)^2), 1.8 where they overlap by a quarter of their
/// diameter (d = 1.5 r) and 2.2 where they just touch. Blur and the
/// half-maximum cut fill the neck between them, so the shape shows no
/// neck for [`find_markers`] to see, but the elongation remains.
const PAIR_ASPECT: f64 = 1.75;

/// Touching somata whose neck is filled in: a watershed region elongated
/// past [`PAIR_ASPECT`] with room for two somata (twice the smallest
/// soma's area) is split in two along the radical axis of the largest
/// discs inside it on either side of its centroid along its long axis.
/// The split stands only when the discs are at least `r_min` in radius
/// (as for a neck in [`find_markers`]; a neurite stub or a knob is
/// narrower) and both pieces pass the main pass's size floor and
/// compactness test (an elongated single soma cut in two gives two halves
/// far from round). New labels follow the `n`
/// existing ones; returns the new count.
fn split_elongated(labels: &mut [u32], n: usize, w: usize, h: usize, r_min: f64) -> Result<usize> {
    let a_min = std::f64::consts::PI * r_min * r_min;
    // Per region: area, coordinate sums, second-moment sums and bounding box.
    let mut mom = vec![[0f64; 6]; n + 1];
    let mut bbox = vec![(usize::MAX, usize::MAX, 0usize, 0usize); n + 1];
    for y in 0..h {
        // Blocks of background pixels are passed over whole; the pixels
        // of regions are met in raster order still.
        cv::for_each_nonzero(&labels[y * w..(y + 1) * w], |x, l| {
            let (fx, fy) = (x as f64, y as f64);
            let m = &mut mom[l as usize];
            m[0] += 1.0;
            m[1] += fx;
            m[2] += fy;
            m[3] += fx * fx;
            m[4] += fy * fy;
            m[5] += fx * fy;
            let b = &mut bbox[l as usize];
            *b = (b.0.min(x), b.1.min(y), b.2.max(x), b.3.max(y));
        });
    }
    let mut count = n;
    for l in 1..=n {
        let m = mom[l];
        if m[0] < 2.0 * a_min {
            continue;
        }
        let (cx, cy) = (m[1] / m[0], m[2] / m[0]);
        let (vxx, vyy, vxy) = (m[3] / m[0] - cx * cx, m[4] / m[0] - cy * cy, m[5] / m[0] - cx * cy);
        let half_tr = 0.5 * (vxx + vyy);
        let disc = (0.25 * (vxx - vyy).powi(2) + vxy * vxy).sqrt();
        let (l1, l2) = (half_tr + disc, (half_tr - disc).max(1e-9));
        if l1 < PAIR_ASPECT * PAIR_ASPECT * l2 {
            continue;
        }
        // Long axis: the eigenvector of the larger eigenvalue.
        let (ex, ey) = if vxy.abs() > 1e-12 { (vxy, l1 - vxx) } else if vxx >= vyy { (1.0, 0.0) } else { (0.0, 1.0) };
        let norm = (ex * ex + ey * ey).sqrt();
        let (ex, ey) = (ex / norm, ey / norm);
        // Local planes with a margin of a pixel: the region (1), the rest (0).
        let (x0, y0, x1, y1) = bbox[l];
        let (bx0, by0) = (x0.saturating_sub(1), y0.saturating_sub(1));
        let (bw, bh) = ((x1 + 2).min(w) - bx0, (y1 + 2).min(h) - by0);
        let at = |k: usize| (by0 + k / bw) * w + bx0 + k % bw;
        let local: Vec<u32> = (0..bw * bh).map(|k| u32::from(labels[at(k)] as usize == l)).collect();
        let dt = local_dt(&local, 1, bw, bh)?;
        // The deepest pixel on either side, among equals the farthest out
        // along the axis (the distance transform of two overlapping discs
        // whose neck is filled is flat between their centres), then the
        // first in raster order.
        let mut best = [(f32::MIN, 0f64, 0usize); 2];
        for k in 0..bw * bh {
            if local[k] == 0 {
                continue;
            }
            let (x, y) = ((bx0 + k % bw) as f64, (by0 + k / bw) as f64);
            let t = (x - cx) * ex + (y - cy) * ey;
            let side = usize::from(t > 0.0);
            let (d, b) = (dt.data[k], &mut best[side]);
            if d > b.0 || (d == b.0 && t.abs() > b.1) {
                *b = (d, t.abs(), k);
            }
        }
        if best.iter().any(|&(d, _, _)| (d as f64) < r_min) {
            continue;
        }
        // The two discs' radical axis (the line through the points where
        // their circles cross) divides the region: each pixel goes to the
        // disc of the smaller power, its squared distance from the centre
        // less the squared radius. A flood would not do: with no dip
        // between them, the brighter marker's flood runs over the neck.
        let disc: Vec<(f64, f64, f64)> = best.iter().map(|&(d, _, k)| ((k % bw) as f64, (k / bw) as f64, d as f64)).collect();
        let split: Vec<u32> = (0..bw * bh)
            .map(|k| {
                if local[k] == 0 {
                    return 0;
                }
                let (x, y) = ((k % bw) as f64, (k / bw) as f64);
                let pow = |&(px, py, r): &(f64, f64, f64)| (x - px).powi(2) + (y - py).powi(2) - r * r;
                if pow(&disc[0]) <= pow(&disc[1]) { 1 } else { 2 }
            })
            .collect();
        let round = |k: u32| -> Result<bool> {
            let a = split.iter().filter(|&&v| v == k).count() as f64;
            let inscribed = deepest(&local_dt(&split, k, bw, bh)?);
            Ok(a >= a_min && compact(inscribed, a))
        };
        if !(round(1)? && round(2)?) {
            continue;
        }
        count += 1;
        for k in 0..bw * bh {
            if split[k] == 2 {
                labels[at(k)] = count as u32;
            }
        }
    }
    Ok(count)
}

/// Per-pixel noise threshold, never above `thr_max` (the image-wide one),
/// handed to `f` one row at a time (row index, the row's thresholds), for
/// a caller that tests each pixel against its threshold once and needs no
/// plane of them: the median plus `z` times 1.4826 MAD of `s` in blocks of
/// `win` pixels (every second pixel of every second row when the block is
/// 32 pixels or more; [`cv::robust_stats`], which subsamples further only
/// past 400,000 pixels), interpolated bilinearly between block centres.
/// The MAD is kept at or above `sd_floor`, so a flat or saturated block
/// does not let every pixel above its median through. Somata and neurites
/// in a block are a minority of its pixels and move its median and MAD
/// little.
pub fn local_threshold_rows(s: &Gray, win: usize, z: f32, sd_floor: f32, thr_max: f32, mut f: impl FnMut(usize, &[f32])) {
    let (w, h) = (s.w, s.h);
    if w == 0 || h == 0 {
        return;
    }
    let win = win.max(8);
    let (bw, bh) = (w.div_ceil(win), h.div_ceil(win));
    let step = if win >= 32 { 2 } else { 1 };
    let mut bt = vec![0f32; bw * bh];
    let mut v = Vec::with_capacity(win.min(w) * win.min(h));
    for by in 0..bh {
        for bx in 0..bw {
            v.clear();
            for y in (by * win..((by + 1) * win).min(h)).step_by(step) {
                v.extend(s.data[y * w + bx * win..y * w + ((bx + 1) * win).min(w)].iter().step_by(step));
            }
            let (med, sd) = cv::robust_stats(&v);
            bt[by * bw + bx] = (med + z * sd.max(sd_floor)).min(thr_max);
        }
    }
    // Block index pair and weight of the second for pixel p along an axis of n blocks.
    let coord = |p: usize, n: usize| -> (usize, usize, f32) {
        let t = ((p as f32 + 0.5) / win as f32 - 0.5).max(0.0);
        let i0 = (t.floor() as usize).min(n - 1);
        let i1 = (i0 + 1).min(n - 1);
        (i0, i1, (t - i0 as f32).clamp(0.0, 1.0))
    };
    let xs: Vec<(usize, usize, f32)> = (0..w).map(|x| coord(x, bw)).collect();
    // The interpolation along x depends only on the pair of block rows, which
    // changes once per block: it is made once per pair, and each pixel row
    // only blends the two.
    let along_x = |by: usize| -> Vec<f32> { xs.iter().map(|&(x0, x1, fx)| bt[by * bw + x0] * (1.0 - fx) + bt[by * bw + x1] * fx).collect() };
    let mut row = Vec::with_capacity(w);
    let (mut pair, mut a, mut b) = ((usize::MAX, usize::MAX), Vec::new(), Vec::new());
    for y in 0..h {
        let (y0, y1, fy) = coord(y, bh);
        if (y0, y1) != pair {
            (pair, a, b) = ((y0, y1), along_x(y0), along_x(y1));
        }
        row.clear();
        row.extend(a.iter().zip(&b).map(|(&a, &b)| (a * (1.0 - fy) + b * fy).min(thr_max)));
        f(y, &row);
    }
}

/// The basins of [`basins`]: each pixel's basin and each basin's peak.
pub struct Basins {
    /// Basin of each pixel, `u32::MAX` for a pixel that is its own peak;
    /// empty when every pixel is.
    basin: Vec<u32>,
    top: Vec<f32>,
}

impl Basins {
    /// The peak of the basin of pixel `i` of `s`, the image the basins are of.
    #[inline]
    pub fn peak(&self, s: &Gray, i: usize) -> f32 {
        match self.basin.get(i) {
            Some(&b) if b != u32::MAX => self.top[b as usize],
            _ => s.data[i],
        }
    }
}

/// The peak of the intensity basin of every pixel (a pixel at or below
/// `thr` is its own peak), as each pixel's basin and each basin's peak,
/// read at the pixels asked for ([`Basins::peak`]): the soma stage reads it
/// only at the pixels of its masks, a few percent of the image, and the
/// plane of peaks (a full pass and 16 MB of fresh pages at 2048 x 2048) is
/// not made. Pixels above `thr` are flooded in
/// decreasing order, 4-connected, building the max-tree by union-find:
/// where two basins meet, the lower joins the higher unless its peak rises
/// at least `dynamic` above the meeting point (the saddle), so noise bumps
/// and shoulders join the maximum they sit on and a separate maximum keeps
/// its own basin. Ties are broken by pixel index, so the result is
/// deterministic. Pixel indices are kept in 32 bits: on an image of 2^32
/// pixels or more (far beyond the default limits) every pixel is its own
/// peak, and no region is taken for a flank.
pub fn basins(s: &Gray, thr: f32, dynamic: f32) -> Basins {
    let (w, h) = (s.w, s.h);
    if w * h >= u32::MAX as usize {
        return Basins { basin: Vec::new(), top: Vec::new() };
    }
    // Sort keys: the value's bits mapped to an unsigned order (flipped, so
    // brightest first) above the pixel index; sorting plain integers is
    // several times faster than comparing through the image. The keys are
    // made in index order, so a stable sort by the value alone orders them
    // as a sort of the whole key would.
    // One pass without branches: every pixel's key is written at the end
    // of the list and the end moves on only for a pixel above `thr` (the
    // branch of a filter mispredicts on a fifth of the pixels). The block
    // is reserved for every pixel but only the part written is touched.
    let mut order: Vec<u64> = Vec::with_capacity(w * h);
    let mut len = 0;
    {
        let spare = &mut order.spare_capacity_mut()[..w * h];
        for (i, &v) in s.data[..w * h].iter().enumerate() {
            spare[len.min(w * h - 1)].write((u64::from(!cv::total_order_bits(v)) << 32) | i as u64);
            len += usize::from(v > thr);
        }
    }
    // SAFETY: the first `len` keys were written (each before its end moved past it).
    unsafe { order.set_len(len) };
    radix_sort_high(&mut order);
    const NONE: u32 = u32::MAX;
    // Basin of each flooded pixel (as first joined), parent links between
    // basins and each basin's peak.
    let mut basin = vec![NONE; w * h];
    let mut parent: Vec<u32> = Vec::new();
    let mut peak: Vec<f32> = Vec::new();
    fn root(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            let g = parent[parent[x as usize] as usize];
            parent[x as usize] = g;
            x = g;
        }
        x
    }
    let mut roots: Vec<u32> = Vec::with_capacity(4);
    // Pixels this far ahead in the order have their neighbourhood fetched.
    const AHEAD: usize = 16;
    for (n, &k) in order.iter().enumerate() {
        if let Some(&ahead) = order.get(n + AHEAD) {
            let j = (ahead & 0xFFFF_FFFF) as usize;
            cv::prefetch(&basin[j]);
            if j >= w {
                cv::prefetch(&basin[j - w]);
            }
            if j + w < basin.len() {
                cv::prefetch(&basin[j + w]);
            }
        }
        let i = (k & 0xFFFF_FFFF) as usize;
        // The value from its key, not from the image: read in this order,
        // the image is a cache miss a pixel.
        let v = cv::from_total_order_bits(!((k >> 32) as u32));
        let (x, y) = (i % w, i / w);
        let nb = [
            if x > 0 { basin[i - 1] } else { NONE },
            if x + 1 < w { basin[i + 1] } else { NONE },
            if y > 0 { basin[i - w] } else { NONE },
            if y + 1 < h { basin[i + w] } else { NONE },
        ];
        roots.clear();
        for b in nb {
            if b != NONE {
                let r = root(&mut parent, b);
                if !roots.contains(&r) {
                    roots.push(r);
                }
            }
        }
        if roots.is_empty() {
            basin[i] = parent.len() as u32;
            parent.push(parent.len() as u32);
            peak.push(v);
            continue;
        }
        roots.sort_by(|&a, &b| peak[b as usize].total_cmp(&peak[a as usize]).then(a.cmp(&b)));
        let top = roots[0];
        basin[i] = top;
        for &r in &roots[1..] {
            if peak[r as usize] - v < dynamic {
                parent[r as usize] = top;
            }
        }
    }
    let top: Vec<f32> = (0..parent.len() as u32).map(|b| peak[root(&mut parent, b) as usize]).collect();
    Basins { basin, top }
}

/// Stable sort of `keys` by their upper 32 bits: a least-significant-digit
/// radix sort in three passes of 11 bits, each a counting scatter, in place
/// of the comparison sort's log2(n) passes over the keys. A pass whose
/// digit is the same in every key would leave the order as it is and is
/// skipped (the values of one image share their exponent bits).
fn radix_sort_high(keys: &mut Vec<u64>) {
    const BITS: u32 = 11;
    const BUCKETS: usize = 1 << BITS;
    let digit = |k: u64, pass: u32| ((k >> (32 + BITS * pass)) as usize) & (BUCKETS - 1);
    let mut hist = vec![[0usize; BUCKETS]; 3];
    for &k in keys.iter() {
        for (pass, hp) in hist.iter_mut().enumerate() {
            hp[digit(k, pass as u32)] += 1;
        }
    }
    let mut buf = vec![0u64; keys.len()];
    for (pass, hp) in hist.iter().enumerate() {
        if hp.iter().any(|&c| c == keys.len()) {
            continue;
        }
        let mut pos = [0usize; BUCKETS];
        let mut at = 0;
        for (p, &c) in pos.iter_mut().zip(hp) {
            *p = at;
            at += c;
        }
        for &k in keys.iter() {
            let d = digit(k, pass as u32);
            buf[pos[d]] = k;
            pos[d] += 1;
        }
        std::mem::swap(keys, &mut buf);
    }
}

/// OpenCV's exact Euclidean distance transform (`DIST_L2`, precise) of a
/// 0/1 mask, computed per 8-connected region on its bounding box grown by
/// one pixel, which is all a region's distances depend on: the nearest zero
/// pixel to a region's pixel is never in another region (a pixel of one
/// region is never 8-adjacent to another, so the step from it towards the
/// pixel would be a nearer pixel outside the region), and lies within the
/// grown box (a step towards the pixel from beyond the box is nearer and
/// still outside the region). Somata cover a few percent of an image, so
/// this does a few percent of the full-image transform's work. A region
/// spanning the image's full height (where OpenCV's column pass would see no
/// zero in the box) falls back to the full-image transform.
pub fn distance(mask: &[u8], w: usize, h: usize) -> Result<Gray> {
    let full = || -> Result<Gray> {
        let src = cv::mask_to_mat(mask, w, h)?;
        // SAFETY: a distance transform writes every pixel of its output.
        unsafe {
            cv::into_plane(w, h, |dst| {
                opencv::imgproc::distance_transform(&src, dst, opencv::imgproc::DIST_L2, opencv::imgproc::DIST_MASK_PRECISE, opencv::core::CV_32F)
                    .map_err(cv_err)
            })
        }
    };
    // The regions by their runs (see [`super::ccl`]): no label plane is
    // made, and each region's local mask is set from its runs.
    let cc = super::ccl::components8(mask, w, h);
    let n = cc.comps.len();
    let bbox = |l: usize| -> (usize, usize, usize, usize) {
        let c = &cc.comps[l];
        (c.x0.saturating_sub(1), c.y0.saturating_sub(1), (c.x1 + 2).min(w), (c.y1 + 2).min(h))
    };
    if (1..n).any(|l| {
        let (_, y0, _, y1) = bbox(l);
        y0 == 0 && y1 == h
    }) {
        return full();
    }
    let (starts, order) = cc.by_comp();
    let mut dt = Gray::new(w, h);
    let mut local = Vec::new();
    for l in 1..n {
        let (x0, y0, x1, y1) = bbox(l);
        let (bw, bh) = (x1 - x0, y1 - y0);
        let runs = || order[starts[l]..starts[l + 1]].iter().map(|&k| cc.runs[k as usize]);
        local.clear();
        local.resize(bw * bh, 0u8);
        for r in runs() {
            let at = (r.y as usize - y0) * bw + r.x0 as usize - x0;
            local[at..at + (r.x1 - r.x0) as usize].fill(1);
        }
        let src = cv::mask_to_mat(&local, bw, bh)?;
        // SAFETY: a distance transform writes every pixel of its output.
        let d = unsafe {
            cv::into_plane(bw, bh, |dst| {
                opencv::imgproc::distance_transform(&src, dst, opencv::imgproc::DIST_L2, opencv::imgproc::DIST_MASK_PRECISE, opencv::core::CV_32F)
                    .map_err(cv_err)
            })
        }?;
        for r in runs() {
            let (at, to, len) = ((r.y as usize - y0) * bw + r.x0 as usize - x0, r.y as usize * w + r.x0 as usize, (r.x1 - r.x0) as usize);
            dt.data[to..to + len].copy_from_slice(&d.data[at..at + len]);
        }
    }
    Ok(dt)
}

/// What the small-soma pass needs, in pixels and in the units of `s`.
#[derive(Debug, Clone, Copy)]
struct SmallPx {
    r_small: f64,
    /// Candidates must be smaller than a disc of this radius (the main pass's floor).
    r_max: f64,
    /// Radius of the main pass's opening; the pass looks only at what it removed.
    r_open_main: i32,
    /// Background level and noise of `s`.
    m: f32,
    sd: f32,
    threshold_z: f64,
    /// Largest fraction of the ring above half the candidate's height.
    ring_max: f64,
    /// Size floor on the extent ([`SomaPx::small_extent`]).
    extent: bool,
}

/// Small somata: regions of the core mask that the main pass's opening
/// removed (narrower than 3/4 r_min) but that an opening scaled to
/// `r_small` keeps. A region this small has only its shape and its
/// surroundings to tell it from a bright spot on a neurite, a crossing or
/// a node of a dense mesh, so the tests are stricter than for large ones:
/// it must lie apart from every soma (a piece beside one is that soma's
/// edge or a watershed fragment) and be compact; at most `ring_max` of a
/// 2-pixel ring just outside it may lie above half its height (a soma is
/// a dome whose half-maximum contour is its edge, crossed there only by
/// the neurite or two that leave it; the four arms of a crossing, or a
/// node of a bright mesh, cover far more); and its peak must rise
/// `threshold_z` noise sigmas above the ring's median (the noise test
/// against its own surroundings, not only the global background). The
/// size floor applies to the region's extent (`ext_raw`: the main pass's
/// extent mask, before its opening), as in the main pass: a small dome's
/// half-maximum core lies inside its edge. A region larger than a small
/// soma or not compact (up to four small somata's area) is a cluster of
/// touching small somata, split by the main pass's marker watershed at the
/// small scale; each piece is then judged as a region of its own, its ring
/// taken outside the cluster. Returns each region's pixels and blob (label
/// left for the caller).
fn small_somata(s: &Gray, mm: &impl opencv::core::ToInputArray, ext_raw: &[u8], labels: &[u32], p: SmallPx) -> Result<Vec<(Vec<usize>, Blob)>> {
    let (w, h) = (s.w, s.h);
    // Rounded to the nearest pixel, not up as in the main pass: this opening
    // only proposes candidates, and rounding up would often make its disc
    // the main pass's own, leaving nothing to find.
    let r_open = (0.75 * p.r_small).round().max(1.0) as i32;
    if r_open >= p.r_open_main {
        return Ok(Vec::new());
    }
    let mut opened = Mat::default();
    opencv::imgproc::morphology_ex_def(mm, &mut opened, opencv::imgproc::MORPH_OPEN, &cv::disc(r_open)?).map_err(cv_err)?;
    // The regions by their runs (see [`super::ccl`]), without a label plane.
    let opened = opened.data_typed::<u8>().map_err(cv_err)?;
    let cc = super::ccl::components8(opened, w, h);
    let n = cc.comps.len();
    // Each region's pixels (its area and box are `cc`'s).
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut near_soma = vec![false; n];
    for r in &cc.runs {
        let (c, y, x0, x1) = (r.comp as usize, r.y as usize, r.x0 as usize, r.x1 as usize);
        members[c].extend(y * w + x0..y * w + x1);
        // A soma within the 3 x 3 neighbourhood of a pixel of the run.
        if !near_soma[c] {
            let (nx0, nx1) = (x0.saturating_sub(1), (x1 + 1).min(w));
            near_soma[c] = (y.saturating_sub(1)..(y + 2).min(h)).any(|ny| labels[ny * w + nx0..ny * w + nx1].iter().any(|&l| l != 0));
        }
    }
    // A region that is just one imprint of the opening's disc has the
    // disc's size and roundness, not its own: all it says is that the disc
    // fitted there once (a blob too small to be a soma, a neurite end or
    // crossing just wide enough). It must be larger than the disc as well
    // as than the smallest soma.
    let disc_area = cv::mat_u8(&cv::disc(r_open)?)?.iter().filter(|&&v| v != 0).count();
    let a_min = std::f64::consts::PI * p.r_small * p.r_small;
    let a_max = std::f64::consts::PI * p.r_max * p.r_max;
    let a_cluster_max = 4.0 * a_max;
    let cand: Vec<usize> = (1..n)
        .filter(|&c| {
            let a = cc.comps[c].area;
            !near_soma[c] && a > disc_area && (a as f64) < a_cluster_max
        })
        .collect();
    // Extent, as in the main pass: a small dome's half-maximum core lies
    // inside its edge, so the size floor is applied to the core grown by up
    // to half the smallest radius through pixels above the noise threshold
    // and a quarter of the local maximum, after the same opening as the
    // core (a neurite leaving it adds no extent), and outside every soma.
    let ext = if !p.extent {
        Vec::new()
    } else {
        let mut opened = Mat::default();
        opencv::imgproc::morphology_ex_def(&cv::mask_to_mat(ext_raw, w, h)?, &mut opened, opencv::imgproc::MORPH_OPEN, &cv::disc(r_open)?)
            .map_err(cv_err)?;
        cv::mat_u8(&opened)?
    };
    let grow = (0.5 * p.r_small).ceil().max(1.0) as u32;
    let cand: Vec<usize> = cand
        .into_iter()
        .filter(|&c| {
            if cc.comps[c].area as f64 >= a_min {
                return true;
            }
            if !p.extent {
                return false;
            }
            let px = &members[c];
            let mut seen: std::collections::HashSet<usize> = px.iter().copied().collect();
            // A pixel of another region is not taken, nor one of this
            // region (already seen): only pixels outside the opened mask.
            grow4(w, h, px.iter().copied(), grow, |_, j| ext[j] != 0 && labels[j] == 0 && opened[j] == 0 && seen.insert(j));
            seen.len() as f64 >= a_min
        })
        .collect();
    if cand.is_empty() {
        return Ok(Vec::new());
    }
    // Distance transform and ring only where needed: each candidate's box
    // grown by the ring, so large images with few candidates stay cheap.
    let mut out = Vec::new();
    for c in cand {
        let px = &members[c];
        let super::ccl::Comp { area, x0, y0, x1, y1 } = cc.comps[c];
        // Local planes with a margin of 3 pixels: the region (1), the rest (0).
        let (bx0, by0) = (x0.saturating_sub(3), y0.saturating_sub(3));
        let (bx1, by1) = ((x1 + 4).min(w), (y1 + 4).min(h));
        let (bw, bh) = (bx1 - bx0, by1 - by0);
        let mut local = vec![0u32; bw * bh];
        for &i in px {
            local[(i / w - by0) * bw + (i % w - bx0)] = 1;
        }
        let a = area as f64;
        let whole = local_dt(&local, 1, bw, bh)?;
        let inscribed = deepest(&whole);
        let single = a < a_max && compact(inscribed, a);
        let pieces = if single {
            1
        } else if !p.extent {
            continue;
        } else {
            // A cluster: larger than a small soma, or not compact. Split it
            // as the main pass splits touching somata, at the small scale:
            // markers on the distance transform weighted by brightness
            // relative to the cluster's peak, a watershed from them.
            let peak = px.iter().map(|&i| s.data[i]).fold(f32::MIN, f32::max);
            let mut surf = whole.clone();
            for k in 0..bw * bh {
                let v = s.data[(by0 + k / bw) * w + bx0 + k % bw];
                surf.data[k] *= ((v - p.m) / (peak - p.m).max(1e-6)).clamp(0.0, 1.0);
            }
            let bin: Vec<u8> = local.iter().map(|&l| l as u8).collect();
            let markers = find_markers(&surf, &whole, &bin, p.r_small);
            if markers.len() < 2 {
                continue;
            }
            local = watershed(&surf, &bin, &markers);
            markers.len()
        };
        let ring_lab = super::graph::territory(&local, bw, bh, 2);
        for k in 1..=pieces as u32 {
            let piece: Vec<usize> = (0..bw * bh).filter(|&j| local[j] == k).map(|j| (by0 + j / bw) * w + bx0 + j % bw).collect();
            let a = piece.len() as f64;
            let inscribed = if single { inscribed } else {
                if piece.len() <= disc_area || a < a_min || a >= a_max {
                    continue;
                }
                deepest(&local_dt(&local, k, bw, bh)?)
            };
            if !compact(inscribed, a) {
                continue;
            }
            // The ring: pixels outside the cluster within 2 px of the piece
            // (a neighbouring piece is a soma of its own, not surroundings).
            let ring: Vec<f32> = (0..bw * bh)
                .filter(|&j| local[j] == 0 && ring_lab[j] == k)
                .map(|j| s.data[(by0 + j / bw) * w + bx0 + j % bw])
                .collect();
            let peak = piece.iter().map(|&i| s.data[i]).fold(f32::MIN, f32::max);
            let half = p.m + 0.5 * (peak - p.m);
            let above = ring.iter().filter(|&&v| v > half).count();
            if ring.is_empty() || above as f64 > p.ring_max * ring.len() as f64 || peak - cv::median(&ring) < p.threshold_z as f32 * p.sd {
                continue;
            }
            let (sx, sy) = piece.iter().fold((0f64, 0f64), |(sx, sy), &i| (sx + (i % w) as f64 + 0.5, sy + (i / w) as f64 + 0.5));
            out.push((piece, Blob { label: 0, x_px: sx / a, y_px: sy / a, area_px: a as usize, inscribed_px: inscribed }));
        }
    }
    Ok(out)
}

/// The values in `s` of the ring of each region of `labels` (1..=`n`):
/// the pixels of no region within two 8-neighbour steps of it, each taken
/// by the region [`super::graph::territory`] grown by two pixels gives it
/// (the same growth, [`super::graph::grow_in_place`], from the same seeds
/// in index order). It is made in the label plane itself: the pixels taken
/// are listed as they are reached and cleared afterwards, rather than a
/// copy of the plane made and scanned, so `labels` is as it was on return.
/// `seeds` are the labelled pixels in index order. The values are listed
/// in the order the pixels are reached; only the ring's median and size
/// are used, which do not depend on it.
fn ring_values(labels: &mut [u32], w: usize, h: usize, seeds: &[usize], s: &Gray, n: usize) -> Vec<Vec<f32>> {
    let mut taken = Vec::new();
    super::graph::grow_in_place(labels, w, h, seeds.iter().map(|&i| (i % w, i / w)).collect(), 2, |j, _| taken.push(j));
    let mut ring: Vec<Vec<f32>> = vec![Vec::new(); n + 1];
    for j in taken {
        ring[labels[j] as usize].push(s.data[j]);
        labels[j] = 0;
    }
    ring
}

/// Breadth-first growth from `seeds` over 4-neighbours, at most `steps`
/// pixels deep: `admit(from, to)` decides whether `to` joins (and does the
/// caller's bookkeeping); only admitted pixels grow further.
fn grow4(w: usize, h: usize, seeds: impl IntoIterator<Item = usize>, steps: u32, mut admit: impl FnMut(usize, usize) -> bool) {
    let mut q: std::collections::VecDeque<(usize, u32)> = seeds.into_iter().map(|i| (i, 0)).collect();
    while let Some((i, d)) = q.pop_front() {
        if d >= steps {
            continue;
        }
        let (x, y) = (i % w, i / w);
        let near = [(x > 0).then(|| i - 1), (x + 1 < w).then(|| i + 1), (y > 0).then(|| i - w), (y + 1 < h).then(|| i + w)];
        for j in near.into_iter().flatten() {
            if admit(i, j) {
                q.push_back((j, d + 1));
            }
        }
    }
}

/// OpenCV's exact distance transform of the pixels of `local` equal to `k`.
/// Whether a region of `area` px with inscribed radius `inscribed` px is
/// compact enough for a soma: the inscribed radius of a disc equals its
/// equivalent radius, of a 4:5 ellipse 0.9 of it; a bundle of neurites
/// that survived the opening is far thinner than it is long.
fn compact(inscribed: f64, area: f64) -> bool {
    inscribed + 0.5 >= 0.75 * (area / std::f64::consts::PI).sqrt()
}

/// The largest value of a distance transform: the inscribed radius, px.
fn deepest(dt: &Gray) -> f64 {
    dt.data.iter().fold(0f32, |a, &b| a.max(b)) as f64
}

fn local_dt(local: &[u32], k: u32, bw: usize, bh: usize) -> Result<Gray> {
    let bin: Vec<u8> = local.iter().map(|&l| u8::from(l == k)).collect();
    let src = cv::mask_to_mat(&bin, bw, bh)?;
    // SAFETY: a distance transform writes every pixel of its output.
    unsafe {
        cv::into_plane(bw, bh, |dst| {
            opencv::imgproc::distance_transform(&src, dst, opencv::imgproc::DIST_L2, opencv::imgproc::DIST_MASK_PRECISE, opencv::core::CV_32F).map_err(cv_err)
        })
    }
}

/// Markers: local maxima of the marker surface `dt`, strongest first; a
/// candidate joins an accepted marker when the straight line between them
/// never dips more than `h` below the candidate on `dt`, and the shape
/// (`geo`, the plain distance transform of the mask) has no neck between
/// them. The distance transform of a convex region is concave, so along a
/// segment it never falls below the chord between its end values; two
/// touching or overlapping somata whose neck blur and the half-maximum cut
/// have filled in (the dip below the lower centre is then a fraction of a
/// pixel) still fall well below it. It is a neck when the transform falls
/// more than 1/sqrt(2) px below the chord (a sample rounded to the nearest
/// pixel lies up to that far off the segment, and the transform changes by
/// at most the distance moved), each centre lies outside the other's inscribed disc (true of
/// two discs overlapping by less than the smaller radius; a saddle between
/// two centres lies inside both), and both inscribed discs are at least
/// `r_min` (a knob on a soma's edge where a neurite leaves is narrower).
pub fn find_markers(dt: &Gray, geo: &Gray, mask: &[u8], r_min: f64) -> Vec<(usize, usize)> {
    let (w, h) = (dt.w, dt.h);
    let floor = (0.5 * r_min) as f32;
    let mut cand = Vec::new();
    // Only the mask's pixels off the image border, found by passing over
    // blocks of 64 empty bytes whole (the candidates are sorted below, so
    // the order they are met in does not matter).
    for i in cv::nonzero_indices(&mask[..w * h]) {
        let (x, y) = (i % w, i / w);
        if x == 0 || y == 0 || x + 1 >= w || y + 1 >= h {
            continue;
        }
        let v = dt.data[i];
        if v < floor {
            continue;
        }
        let mut is_max = true;
        'n: for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                let j = ((y as i64 + dy) as usize) * w + (x as i64 + dx) as usize;
                if dt.data[j] > v {
                    is_max = false;
                    break 'n;
                }
            }
        }
        if is_max {
            cand.push((v, x, y));
        }
    }
    cand.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.2.cmp(&b.2)).then(a.1.cmp(&b.1)));
    // Accepted markers in a coarse grid so each test looks only nearby.
    let cell = (2.0 * r_min).max(4.0);
    let gw = (w as f64 / cell).ceil() as usize + 1;
    let gh = (h as f64 / cell).ceil() as usize + 1;
    let mut grid: Vec<Vec<usize>> = vec![Vec::new(); gw * gh];
    let mut acc: Vec<(f32, usize, usize)> = Vec::new();
    for &(v, x, y) in &cand {
        let hdrop = (0.1 * v).max(0.4);
        let reach = 2.0 * v as f64 + 2.0 * r_min;
        let (gx, gy) = ((x as f64 / cell) as i64, (y as f64 / cell) as i64);
        let k = (reach / cell).ceil() as i64;
        let mut merged = false;
        'outer: for cy in (gy - k).max(0)..=(gy + k).min(gh as i64 - 1) {
            for cx in (gx - k).max(0)..=(gx + k).min(gw as i64 - 1) {
                for &ai in &grid[cy as usize * gw + cx as usize] {
                    let (av, ax, ay) = acc[ai];
                    let d = ((ax as f64 - x as f64).powi(2) + (ay as f64 - y as f64).powi(2)).sqrt();
                    if d > (av + v) as f64 + 1.0 {
                        continue;
                    }
                    // A neck in the shape (see the function's doc), tested
                    // only where the surface itself does not separate them.
                    let neck = || {
                        let (g, ga) = (geo.at(x, y), geo.at(ax, ay));
                        d > g.max(ga) as f64 && g.min(ga) as f64 >= r_min && chord_deficit(geo, (ax, ay), (x, y)) > std::f32::consts::FRAC_1_SQRT_2
                    };
                    if line_min(dt, (ax, ay), (x, y)) >= v - hdrop && !neck() {
                        merged = true;
                        break 'outer;
                    }
                }
            }
        }
        if !merged {
            let ci = (gy as usize).min(gh - 1) * gw + (gx as usize).min(gw - 1);
            grid[ci].push(acc.len());
            acc.push((v, x, y));
        }
    }
    acc.into_iter().map(|(_, x, y)| (x, y)).collect()
}

/// Largest fall of the distance transform below the straight line joining
/// its values at `a` and `b`, sampled along the segment between them.
fn chord_deficit(dt: &Gray, a: (usize, usize), b: (usize, usize)) -> f32 {
    let (va, vb) = (dt.at(a.0, a.1), dt.at(b.0, b.1));
    along(dt, a, b).fold(0f32, |m, (t, v)| m.max(va + (vb - va) * t as f32 - v))
}

/// Smallest distance-transform value sampled along a straight line.
fn line_min(dt: &Gray, a: (usize, usize), b: (usize, usize)) -> f32 {
    along(dt, a, b).fold(f32::INFINITY, |m, (_, v)| m.min(v))
}

/// `(t, value)` at the pixels nearest to `a + t (b - a)` for t in n + 1
/// even steps from 0 to 1, n the segment's longer extent in pixels.
fn along(dt: &Gray, a: (usize, usize), b: (usize, usize)) -> impl Iterator<Item = (f64, f32)> + '_ {
    let (dx, dy) = (b.0 as f64 - a.0 as f64, b.1 as f64 - a.1 as f64);
    let n = dx.abs().max(dy.abs()).ceil().max(1.0) as usize;
    (0..=n).map(move |k| {
        let t = k as f64 / n as f64;
        let x = (a.0 as f64 + t * dx).round() as usize;
        let y = (a.1 as f64 + t * dy).round() as usize;
        (t, dt.at(x.min(dt.w - 1), y.min(dt.h - 1)))
    })
}

/// Priority flooding from the markers over the mask, highest distance first:
/// the watershed of the negated distance transform.
pub fn watershed(dt: &Gray, mask: &[u8], markers: &[(usize, usize)]) -> Vec<u32> {
    let (w, h) = (dt.w, dt.h);
    let mut lab = vec![0u32; w * h];
    for (k, &(x, y)) in markers.iter().enumerate() {
        lab[y * w + x] = k as u32 + 1;
    }
    // Floods meet only within a region of the mask (4-connected, as they
    // move; a marker counts as part of it), and the order of the queue
    // within a region does not depend on the others. A region holding one
    // marker is that marker's whole, found by a plain breadth-first search;
    // only regions holding several are flooded through the queue (most
    // somata stand alone).
    let mut region = vec![0u32; w * h];
    let mut shared: Vec<bool> = Vec::new();
    let mut px: Vec<usize> = Vec::new();
    for &(x, y) in markers {
        let i = y * w + x;
        if region[i] != 0 {
            continue;
        }
        let id = shared.len() as u32 + 1;
        region[i] = id;
        px.clear();
        px.push(i);
        let mut seeds = 0;
        let mut k = 0;
        while let Some(&p) = px.get(k) {
            k += 1;
            seeds += usize::from(lab[p] != 0);
            let (x, y) = (p % w, p / w);
            for j in [(x > 0).then(|| p - 1), (x + 1 < w).then(|| p + 1), (y > 0).then(|| p - w), (y + 1 < h).then(|| p + w)].into_iter().flatten() {
                if (mask[j] != 0 || lab[j] != 0) && region[j] == 0 {
                    region[j] = id;
                    px.push(j);
                }
            }
        }
        shared.push(seeds > 1);
        if seeds == 1 {
            let l = lab[i];
            for &p in &px {
                lab[p] = l;
            }
        }
    }
    let seeds: Vec<usize> = markers.iter().map(|&(x, y)| y * w + x).filter(|&i| shared[region[i] as usize - 1]).collect();
    drop(region);
    // Ties go to the earliest queued, so the order of the queue is total and
    // any priority queue floods alike. Each pixel is queued at most once
    // (and each marker), so on any image the loader accepts the sequence
    // number fits in 32 bits beside the distance's: one integer compares
    // faster than a float and a sequence number.
    if dt.data.len() + markers.len() < u32::MAX as usize {
        flood(dt, mask, &mut lab, &seeds, |v, seq| (u64::from(cv::total_order_bits(v)) << 32) | u64::from(!(seq as u32)));
    } else {
        flood(dt, mask, &mut lab, &seeds, |v, seq| (cv::total_order_bits(v), std::cmp::Reverse(seq)));
    }
    lab
}

/// The queue of [`watershed`] from the labelled pixels `seeds`, ordered by
/// `key(distance, sequence number)` (largest first).
fn flood<K: Ord>(dt: &Gray, mask: &[u8], lab: &mut [u32], seeds: &[usize], key: impl Fn(f32, u64) -> K) {
    let (w, h) = (dt.w, dt.h);
    let mut heap = BinaryHeap::new();
    let mut seq = 0u64;
    for &i in seeds {
        heap.push((key(dt.data[i], seq), i));
        seq += 1;
    }
    while let Some((_, i)) = heap.pop() {
        let (x, y) = (i % w, i / w);
        let l = lab[i];
        for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
            let (nx, ny) = (x as i64 + dx, y as i64 + dy);
            if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                continue;
            }
            let j = ny as usize * w + nx as usize;
            if mask[j] != 0 && lab[j] == 0 {
                lab[j] = l;
                heap.push((key(dt.data[j], seq), j));
                seq += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc_image(w: usize, h: usize, discs: &[(f32, f32, f32)]) -> Gray {
        let mut g = Gray::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let mut v = (((x * 31 + y * 17) % 13) as f32 - 6.0) / 6.0;
                for &(cx, cy, r) in discs {
                    let d = ((x as f32 + 0.5 - cx).powi(2) + (y as f32 + 0.5 - cy).powi(2)).sqrt();
                    if d < r {
                        v += 30.0;
                    }
                }
                g.data[y * w + x] = v;
            }
        }
        g
    }

    #[test]
    fn touching_discs_are_split_and_debris_dropped() {
        // Two touching discs (centre distance 1.8 r), one lone disc, one speck.
        let g = disc_image(120, 80, &[(30.0, 40.0, 8.0), (44.4, 40.0, 8.0), (90.0, 40.0, 8.0), (60.0, 10.0, 1.5)]);
        let s = detect(&g, SomaPx { r_min: 4.0, r_max: 20.0, threshold_z: 4.0, local_max_factor: 1.0, r_small: 4.0, small_ring_max: 0.15, noise_window: 100.0, small_extent: true, shoulders: false, pairs: false }).unwrap();
        assert_eq!(s.blobs.len(), 3, "{:?}", s.blobs);
        let mut xs: Vec<f64> = s.blobs.iter().map(|b| b.x_px).collect();
        xs.sort_by(f64::total_cmp);
        assert!((xs[0] - 30.0).abs() < 2.0 && (xs[1] - 44.4).abs() < 2.0 && (xs[2] - 90.0).abs() < 1.0, "{xs:?}");
    }
}
/// Synthetic test images.
#[cfg(test)]
mod scenes {
    use super::Gray;

    /// Discs (cx, cy, r) with a logistic edge of width `edge` px, ellipses
    /// (cx, cy, a, b) with the same edge scaled to their smaller semi-axis,
    /// and lines (x0, y0, x1, y1) of Gaussian cross-section (sigma 1 px),
    /// all of height 30 and max-combined, on deterministic pseudo-noise of
    /// unit scale.
    pub fn soft(w: usize, h: usize, discs: &[(f32, f32, f32)], ellipses: &[(f32, f32, f32, f32)], lines: &[(f32, f32, f32, f32)], edge: f32) -> Gray {
        let mut g = Gray::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                let mut v: f32 = 0.0;
                for &(cx, cy, r) in discs {
                    let d = ((px - cx).powi(2) + (py - cy).powi(2)).sqrt();
                    v = v.max(1.0 / (1.0 + ((d - r) / edge).exp()));
                }
                for &(cx, cy, a, b) in ellipses {
                    // Distance to the edge along the ray, scaled to the radius.
                    let q = (((px - cx) / a).powi(2) + ((py - cy) / b).powi(2)).sqrt();
                    let r = a.min(b);
                    v = v.max(1.0 / (1.0 + ((q - 1.0) * r / edge).exp()));
                }
                for &(x0, y0, x1, y1) in lines {
                    let (vx, vy) = (x1 - x0, y1 - y0);
                    let t = (((px - x0) * vx + (py - y0) * vy) / (vx * vx + vy * vy)).clamp(0.0, 1.0);
                    let d2 = (px - x0 - t * vx).powi(2) + (py - y0 - t * vy).powi(2);
                    v = v.max((-d2 / 2.0).exp());
                }
                g.data[y * w + x] = 30.0 * v + (((x * 31 + y * 17) % 13) as f32 - 6.0) / 6.0;
            }
        }
        g
    }
}

#[cfg(test)]
mod small {
    use super::*;

    /// Soft-edged discs (cx, cy, r) and lines (x0, y0, x1, y1): see
    /// [`scenes::soft`].
    fn scene(w: usize, h: usize, discs: &[(f32, f32, f32)], lines: &[(f32, f32, f32, f32)]) -> Gray {
        scenes::soft(w, h, discs, &[], lines, 0.4)
    }

    fn found(g: &Gray, r_small: f64) -> Vec<(f64, f64)> {
        found_ring(g, r_small, 0.15)
    }

    fn found_ring(g: &Gray, r_small: f64, small_ring_max: f64) -> Vec<(f64, f64)> {
        let p = SomaPx { r_min: 4.0, r_max: 20.0, threshold_z: 2.5, local_max_factor: 1.5, r_small, small_ring_max, noise_window: 100.0, small_extent: true, shoulders: false, pairs: false };
        detect(g, p).unwrap().blobs.iter().map(|b| (b.x_px, b.y_px)).collect()
    }

    /// A lone disc of radius 3.2 px (below r_min = 4, above r_small = 2.75)
    /// is found by the small pass, and only by it; a speck of radius 1.5 px
    /// is not; nor is the crossing of two lines 2.4 px wide, nor a disc
    /// of the same size sitting on such a crossing.
    #[test]
    fn lone_small_disc_is_found_crossings_and_specks_are_not() {
        let lone = scene(60, 60, &[(30.0, 30.0, 3.2)], &[]);
        let f = found(&lone, 2.75);
        assert_eq!(f.len(), 1, "{f:?}");
        assert!((f[0].0 - 30.0).abs() < 1.0 && (f[0].1 - 30.0).abs() < 1.0, "{f:?}");
        assert!(found(&lone, 4.0).is_empty(), "the main pass alone must not find it");
        assert!(found(&scene(60, 60, &[(30.0, 30.0, 1.5)], &[]), 2.75).is_empty());
        let cross = [(5.0, 30.0, 55.0, 30.0), (30.0, 5.0, 30.0, 55.0)];
        assert!(found(&scene(60, 60, &[], &cross), 2.75).is_empty());
        let on_cross = scene(60, 60, &[(30.0, 30.0, 3.2)], &cross);
        assert!(found(&on_cross, 2.75).is_empty());
        // It is the ring test that tells it from a soma: the four arms.
        assert_eq!(found_ring(&on_cross, 2.75, 1.0).len(), 1);
    }

    /// Two touching small discs (radius 3.4 px, centres 6.4 px apart) form
    /// one region too large and too elongated for one small soma: the
    /// small-scale watershed splits it and both are found. A small blurred
    /// disc whose core is below the floor but whose extent is not is found;
    /// a speck of radius 1.5 px still is not.
    #[test]
    fn touching_small_discs_are_split_and_extent_counts() {
        let pair = scene(60, 60, &[(26.8, 30.0, 3.4), (33.2, 30.0, 3.4)], &[]);
        let f = found(&pair, 2.75);
        assert_eq!(f.len(), 2, "{f:?}");
        assert!(f.iter().all(|&(x, y)| (y - 30.0).abs() < 1.0 && ((x - 26.8).abs() < 1.5 || (x - 33.2).abs() < 1.5)), "{f:?}");
        // Without the extent rule (fluorescence, brightfield) a cluster is
        // not split, and too large for one small soma it is dropped.
        let p = SomaPx { r_min: 4.0, r_max: 20.0, threshold_z: 2.5, local_max_factor: 1.5, r_small: 2.75, small_ring_max: 0.15, noise_window: 100.0, small_extent: false, shoulders: false, pairs: false };
        assert!(detect(&pair, p).unwrap().blobs.is_empty());
        // A blurred disc (half height at 2.3 px, edge 1 px wide): its core
        // after the small opening is two imprints of its disc (22 px),
        // below the floor (24 px); its extent is not.
        let mut soft = scene(60, 60, &[], &[]);
        for y in 0..60 {
            for x in 0..60 {
                let d = ((x as f32 + 0.5 - 30.5).powi(2) + (y as f32 + 0.5 - 30.0).powi(2)).sqrt();
                soft.data[y * 60 + x] += 30.0 / (1.0 + (d - 2.3).exp());
            }
        }
        let f = found(&soft, 2.75);
        assert_eq!(f.len(), 1, "{f:?}");
        assert!((f[0].0 - 30.5).abs() < 1.0 && (f[0].1 - 30.0).abs() < 1.0, "{f:?}");
        assert!(found(&scene(60, 60, &[(30.0, 30.0, 1.5)], &[]), 2.75).is_empty());
    }
}

#[cfg(test)]
mod distance {
    use super::*;

    fn opencv_full(mask: &[u8], w: usize, h: usize) -> Vec<f32> {
        let mut dt = Mat::default();
        opencv::imgproc::distance_transform(&cv::mask_to_mat(mask, w, h).unwrap(), &mut dt, opencv::imgproc::DIST_L2, opencv::imgproc::DIST_MASK_PRECISE, opencv::core::CV_32F)
            .unwrap();
        cv::from_mat(&dt).unwrap().data
    }

    /// The per-region transform equals OpenCV's full-image one bit for bit,
    /// on seeded random discs, ellipses and specks (touching, overlapping,
    /// cut by the image edges) and on a region spanning the full height.
    #[test]
    fn per_region_transform_equals_the_full_image_one() {
        use rand::{Rng, SeedableRng};
        for seed in 0..6u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let (w, h) = (rng.random_range(40..400), rng.random_range(40..400));
            let mut m = vec![0u8; w * h];
            for _ in 0..rng.random_range(1..80) {
                let (cx, cy) = (rng.random_range(-10.0..w as f64 + 10.0), rng.random_range(-10.0..h as f64 + 10.0));
                let (rx, ry) = (rng.random_range(0.5..25.0), rng.random_range(0.5..25.0));
                for y in 0..h {
                    for x in 0..w {
                        if ((x as f64 - cx) / rx).powi(2) + ((y as f64 - cy) / ry).powi(2) <= 1.0 {
                            m[y * w + x] = 1;
                        }
                    }
                }
            }
            assert_eq!(distance(&m, w, h).unwrap().data, opencv_full(&m, w, h), "seed {seed}");
            for y in 0..h {
                m[y * w + w / 2] = 1;
            }
            assert_eq!(distance(&m, w, h).unwrap().data, opencv_full(&m, w, h), "seed {seed}, full height");
        }
    }
}

#[cfg(test)]
mod peanut {
    use super::*;
    /// Unequal touching somata (radii 7 and 5 px, centres 11.5 px apart)
    /// drawn with soft edges: a peanut whose neck is shallow in the distance
    /// transform. Both must be found.
    #[test]
    fn unequal_touching_somata_are_split() {
        let (w, h) = (60, 40);
        let mut g = Gray::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let d1 = ((x as f32 - 24.0).powi(2) + (y as f32 - 20.0).powi(2)).sqrt();
                let d2 = ((x as f32 - 35.5).powi(2) + (y as f32 - 20.0).powi(2)).sqrt();
                let v = (1.0 / (1.0 + ((d1 - 7.0) / 0.5).exp())).max(1.0 / (1.0 + ((d2 - 5.0) / 0.5).exp()));
                g.data[y * w + x] = 30.0 * v + (((x * 31 + y * 17) % 13) as f32 - 6.0) / 6.0;
            }
        }
        let s = detect(&g, SomaPx { r_min: 4.0, r_max: 20.0, threshold_z: 3.5, local_max_factor: 1.5, r_small: 4.0, small_ring_max: 0.15, noise_window: 100.0, small_extent: true, shoulders: false, pairs: false }).unwrap();
        assert_eq!(s.blobs.len(), 2, "{:?}", s.blobs);
    }
}

#[cfg(test)]
mod flank {
    use super::*;

    /// The peak of every pixel's basin, as a plane.
    fn basin_plane(s: &Gray, thr: f32, dynamic: f32) -> Vec<f32> {
        let b = basins(s, thr, dynamic);
        (0..s.data.len()).map(|i| b.peak(s, i)).collect()
    }

    /// A bright soft disc (radius 8 px, height 30) at (30, 30) on
    /// deterministic pseudo-noise, and a dim patch (radius 7 px) centred at
    /// (51, 30) whose brightness is `patch(x)`.
    fn scene(patch: impl Fn(f32) -> f32, bridge: bool) -> Gray {
        let (w, h) = (90, 60);
        let mut g = Gray::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                let d1 = ((px - 30.0).powi(2) + (py - 30.0).powi(2)).sqrt();
                let d2 = ((px - 51.0).powi(2) + (py - 30.0).powi(2)).sqrt();
                let mut v = 30.0 / (1.0 + ((d1 - 8.0) / 0.5).exp());
                let inside = d2 < 7.0 || (bridge && px > 36.0 && px < 46.0 && (py - 30.0).abs() < 5.0);
                if inside {
                    v = v.max(patch(px));
                }
                g.data[y * w + x] = v + (((x * 31 + y * 17) % 13) as f32 - 6.0) / 6.0;
            }
        }
        g
    }

    fn found(g: &Gray) -> Vec<(f64, f64)> {
        let p = SomaPx { r_min: 4.0, r_max: 20.0, threshold_z: 2.5, local_max_factor: 1.5, r_small: 4.0, small_ring_max: 0.15, noise_window: 100.0, small_extent: true, shoulders: false, pairs: false };
        detect(g, p).unwrap().blobs.iter().map(|b| (b.x_px, b.y_px)).collect()
    }

    /// A patch that falls away from the disc without a dip (a flank: mesh
    /// running down from a soma) lies beyond the reach of the half-maximum
    /// window, so it passes that cut, but its basin is the disc's and its
    /// peak is below half the disc's height: only the disc is a soma. The
    /// same patch standing on its own (background between the two) is a
    /// dim soma and is kept.
    #[test]
    fn flank_of_a_bright_soma_is_not_a_soma_but_a_dim_neighbour_is() {
        let ramp = |x: f32| 13.0 - 0.2 * (x - 36.0);
        let f = found(&scene(ramp, true));
        assert_eq!(f.len(), 1, "{f:?}");
        assert!((f[0].0 - 30.0).abs() < 1.5, "{f:?}");
        let f = found(&scene(|_| 12.0, false));
        assert_eq!(f.len(), 2, "{f:?}");
    }

    /// A dim disc (radius 6 px, height 12) overlapping a bright one (height
    /// 30) by a pixel: a shoulder of the bright disc, one basin with it.
    /// The shoulder cut finds both; the bright one alone is found without it.
    #[test]
    fn dim_soma_on_the_shoulder_of_a_bright_one_is_found() {
        let (w, h) = (80, 60);
        let mut g = Gray::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                let d1 = ((px - 30.0).powi(2) + (py - 30.0).powi(2)).sqrt();
                let d2 = ((px - 41.0).powi(2) + (py - 30.0).powi(2)).sqrt();
                let v = (30.0 / (1.0 + ((d1 - 6.0) / 0.5).exp())).max(12.0 / (1.0 + ((d2 - 6.0) / 0.5).exp()));
                g.data[y * w + x] = v + (((x * 31 + y * 17) % 13) as f32 - 6.0) / 6.0;
            }
        }
        let p = SomaPx { r_min: 4.0, r_max: 20.0, threshold_z: 2.5, local_max_factor: 1.5, r_small: 4.0, small_ring_max: 0.15, noise_window: 100.0, small_extent: true, shoulders: true, pairs: false };
        let mut f: Vec<(f64, f64)> = detect(&g, p).unwrap().blobs.iter().map(|b| (b.x_px, b.y_px)).collect();
        f.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert_eq!(f.len(), 2, "{f:?}");
        assert!((f[0].0 - 30.0).abs() < 1.5 && (f[1].0 - 41.0).abs() < 2.0 && f.iter().all(|q| (q.1 - 30.0).abs() < 1.5), "{f:?}");
        let f = found(&g);
        assert!(f.len() == 1 && (f[0].0 - 30.0).abs() < 1.5, "{f:?}");
    }

    /// Basins: two maxima with background between them keep their own
    /// peaks; a shoulder rising into a brighter maximum without a dip joins it.
    #[test]
    fn basins_separate_maxima_and_join_shoulders() {
        let (w, h) = (40, 1);
        let mut g = Gray::new(w, h);
        for x in 0..w {
            let xf = x as f32;
            // Peak 10 at x = 5, background at 10..15, peak 20 at x = 25 with
            // a shoulder (a plateau at 8, rising) at x = 30..35.
            g.data[x] = (10.0 - 2.0 * (xf - 5.0).abs()).max(0.0).max(20.0 - 2.0 * (xf - 25.0).abs());
            if (30..36).contains(&x) {
                g.data[x] = g.data[x].max(8.0 - 0.1 * (xf - 30.0));
            }
        }
        let at = |plane: Vec<f32>| [5usize, 25, 33].map(|i| plane[i]);
        assert_eq!(at(basin_plane(&g, 0.5, 1.0)), [10.0, 20.0, 20.0]);
        // A dynamic above the smaller peak's height joins it to the larger.
        assert_eq!(at(basin_plane(&g, -1.0, 50.0)), [20.0, 20.0, 20.0]);
    }
}

#[cfg(test)]
mod watershed_regions {
    use super::*;

    /// Flooding through the queue only the regions shared by several
    /// markers gives the labels of one flood from all markers (with the
    /// wide key), on seeded random masks whose distances tie often.
    #[test]
    fn flooding_shared_regions_only_equals_one_flood() {
        use rand::{Rng, SeedableRng};
        for seed in 0..8u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let (w, h) = (rng.random_range(20..120), rng.random_range(20..120));
            let mut mask = vec![0u8; w * h];
            for _ in 0..rng.random_range(1..30) {
                let (cx, cy, r) = (rng.random_range(0.0..w as f64), rng.random_range(0.0..h as f64), rng.random_range(1.0..15.0));
                for y in 0..h {
                    for x in 0..w {
                        if (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r {
                            mask[y * w + x] = 1;
                        }
                    }
                }
            }
            let dt = Gray { w, h, data: (0..w * h).map(|_| rng.random_range(0..6) as f32 * 0.5).collect() };
            let markers: Vec<(usize, usize)> = (0..w * h).filter(|&i| mask[i] != 0 && rng.random_bool(0.01)).map(|i| (i % w, i / w)).collect();
            let mut want = vec![0u32; w * h];
            for (k, &(x, y)) in markers.iter().enumerate() {
                want[y * w + x] = k as u32 + 1;
            }
            let all: Vec<usize> = markers.iter().map(|&(x, y)| y * w + x).collect();
            flood(&dt, &mask, &mut want, &all, |v, seq| (cv::total_order_bits(v), std::cmp::Reverse(seq)));
            assert_eq!(watershed(&dt, &mask, &markers), want, "seed {seed}");
        }
    }
}

#[cfg(test)]
mod radix {
    use super::*;

    /// The radix sort of keys made in index order equals a full sort, on
    /// values spread over every digit and on values sharing their upper ones.
    #[test]
    fn radix_sort_equals_a_full_sort() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for spread in [u32::MAX, 0x3FF, 7] {
            let mut keys: Vec<u64> = (0..5000u64).map(|i| (u64::from(rng.random::<u32>() & spread) << 32) | i).collect();
            let mut want = keys.clone();
            want.sort_unstable();
            radix_sort_high(&mut keys);
            assert_eq!(keys, want, "spread {spread:#x}");
        }
    }
}

#[cfg(test)]
mod local_threshold_tests {
    use super::*;

    /// The thresholds of [`local_threshold_rows`] as a plane.
    fn local_threshold(s: &Gray, win: usize, z: f32, sd_floor: f32, thr_max: f32) -> Vec<f32> {
        let mut out = Vec::with_capacity(s.w * s.h);
        local_threshold_rows(s, win, z, sd_floor, thr_max, |_, row| out.extend_from_slice(row));
        out
    }

    /// A field whose right half carries texture ten times the left half's
    /// (a dense mesh beside sparse substrate): the threshold on the left
    /// falls well below the image-wide one and below the right half's, and
    /// nowhere does it exceed the image-wide one.
    #[test]
    fn threshold_falls_where_the_substrate_is_quiet_and_never_rises() {
        let (w, h) = (200, 100);
        let mut g = Gray::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let n = (((x * 31 + y * 17) % 13) as f32 - 6.0) / 6.0;
                g.data[y * w + x] = if x < w / 2 { 0.1 * n } else { n };
            }
        }
        let (m, sd) = cv::robust_stats(&g.data);
        let thr = m + 2.5 * sd;
        let t = local_threshold(&g, 50, 2.5, 0.25 * sd, thr);
        assert!(t.iter().all(|&v| v <= thr));
        let (left, right) = (t[50 * w + 10], t[50 * w + 190]);
        assert!(left < 0.75 * thr && left < right, "{left} {right} vs {thr}");
        assert!(local_threshold(&Gray::new(0, 0), 50, 2.5, 0.0, 1.0).is_empty());
    }
}

#[cfg(test)]
mod ring {
    use super::*;

    /// The ring grown in the label plane is the growth of
    /// [`super::super::graph::territory`] by two pixels less the regions,
    /// pixel for pixel and soma for soma (pixels within reach of two
    /// regions included), and the plane is left as it was: seeded random
    /// labelled discs, touching and cut by the image edges, on odd sizes.
    #[test]
    fn ring_is_the_territory_of_two_pixels_less_the_regions() {
        use rand::{Rng, SeedableRng};
        for seed in 0..10u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let (w, h) = (rng.random_range(1..90), rng.random_range(1..70));
            let n = rng.random_range(1..12usize);
            let mut labels = vec![0u32; w * h];
            for l in 1..=n as u32 {
                let (cx, cy, r) = (rng.random_range(-5.0..w as f64 + 5.0), rng.random_range(-5.0..h as f64 + 5.0), rng.random_range(0.5..9.0));
                for y in 0..h {
                    for x in 0..w {
                        if (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r {
                            labels[y * w + x] = l;
                        }
                    }
                }
            }
            // Each pixel's value is its index, so the ring's values name its pixels.
            let s = Gray { w, h, data: (0..w * h).map(|i| i as f32).collect() };
            let mut plane = labels.clone();
            let ring = ring_values(&mut plane, w, h, &cv::nonzero_indices(&labels), &s, n);
            assert_eq!(plane, labels, "seed {seed}");
            assert!(ring[0].is_empty());
            let t = super::super::graph::territory(&labels, w, h, 2);
            for (l, vals) in ring.iter().enumerate().skip(1) {
                let mut got: Vec<usize> = vals.iter().map(|&v| v as usize).collect();
                got.sort_unstable();
                let want: Vec<usize> = (0..w * h).filter(|&j| labels[j] == 0 && t[j] == l as u32).collect();
                assert_eq!(got, want, "seed {seed} soma {l}");
            }
        }
    }
}

#[cfg(test)]
mod neck {
    use super::*;

    /// The mask of discs (cx, cy, r) and ellipses (cx, cy, a, b) on a w x h
    /// grid, its distance transform, and the markers found on it.
    fn markers(w: usize, h: usize, discs: &[(f64, f64, f64)], ellipses: &[(f64, f64, f64, f64)], r_min: f64) -> Vec<(usize, usize)> {
        let mut m = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let inside = discs.iter().any(|&(cx, cy, r)| (px - cx).powi(2) + (py - cy).powi(2) <= r * r)
                    || ellipses.iter().any(|&(cx, cy, a, b)| ((px - cx) / a).powi(2) + ((py - cy) / b).powi(2) <= 1.0);
                m[y * w + x] = u8::from(inside);
            }
        }
        let dt = distance(&m, w, h).unwrap();
        find_markers(&dt, &dt, &m, r_min)
    }

    /// Two overlapping somata (radii 7 and 5.5 px, overlap 1.5 px) whose
    /// neck is filled in (as blur and the half-maximum cut fill it: a disc
    /// of radius 5 px at the neck), so the transform dips less than the
    /// old tolerance below the smaller centre: the chord test splits them.
    /// A single elongated soma (semi-axes 10 and 6.5 px) and a soma with a
    /// knob narrower than r_min on its edge stay one.
    #[test]
    fn filled_neck_is_split_ellipse_and_knob_are_not() {
        let pair = markers(60, 40, &[(20.0, 20.0, 7.0), (31.0, 20.0, 5.5), (26.0, 20.0, 5.0)], &[], 4.0);
        assert_eq!(pair.len(), 2, "{pair:?}");
        assert!(pair.iter().any(|&(x, _)| (x as f64 + 0.5 - 20.0).abs() < 2.0) && pair.iter().any(|&(x, _)| (x as f64 + 0.5 - 31.0).abs() < 2.0), "{pair:?}");
        for rot in [false, true] {
            let (a, b) = if rot { (6.5, 10.0) } else { (10.0, 6.5) };
            let one = markers(60, 60, &[], &[(30.0, 30.0, a, b)], 4.0);
            assert_eq!(one.len(), 1, "{one:?}");
        }
        let knob = markers(60, 40, &[(20.0, 20.0, 7.0), (27.5, 20.0, 3.0)], &[], 4.0);
        assert_eq!(knob.len(), 1, "{knob:?}");
    }
}

#[cfg(test)]
mod pairs {
    use super::*;

    /// Soft-edged discs (cx, cy, r) and ellipses (cx, cy, a, b): see
    /// [`scenes::soft`].
    fn scene(w: usize, h: usize, discs: &[(f32, f32, f32)], ellipses: &[(f32, f32, f32, f32)]) -> Gray {
        scenes::soft(w, h, discs, ellipses, &[], 0.5)
    }

    fn found(g: &Gray, pairs: bool) -> Vec<(f64, f64)> {
        let p = SomaPx { r_min: 4.0, r_max: 20.0, threshold_z: 2.5, local_max_factor: 1.5, r_small: 4.0, small_ring_max: 0.15, noise_window: 100.0, small_extent: true, shoulders: true, pairs };
        let mut f: Vec<(f64, f64)> = detect(g, p).unwrap().blobs.iter().map(|b| (b.x_px, b.y_px)).collect();
        f.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
        f
    }

    /// Two equal discs (radius 6 px) whose centres lie 10 px apart, the
    /// neck between them filled (a third such disc at the middle, as
    /// blur and the half-maximum cut fill it): no neck for the marker test,
    /// so without the split they are one soma; with it, two, each near its
    /// centre, also on a diagonal. One soma of aspect 1.5 (semi-axes 9 and
    /// 6 px), and a disc, stay one.
    #[test]
    fn filled_neck_pair_is_split_single_elongated_soma_is_not() {
        let pair = scene(70, 50, &[(30.0, 25.0, 6.0), (40.0, 25.0, 6.0), (35.0, 25.0, 6.0)], &[]);
        let one = found(&pair, false);
        assert_eq!(one.len(), 1, "{one:?}");
        let two = found(&pair, true);
        assert_eq!(two.len(), 2, "{two:?}");
        assert!((two[0].0 - 30.0).abs() < 1.5 && (two[1].0 - 40.0).abs() < 1.5 && two.iter().all(|q| (q.1 - 25.0).abs() < 1.0), "{two:?}");
        let k = std::f32::consts::FRAC_1_SQRT_2 * 10.0;
        let diag = scene(70, 70, &[(30.0, 30.0, 6.0), (30.0 + k, 30.0 + k, 6.0), (30.0 + 0.5 * k, 30.0 + 0.5 * k, 6.0)], &[]);
        assert_eq!(found(&diag, true).len(), 2);
        for (a, b) in [(9.0, 6.0), (6.0, 9.0)] {
            let f = found(&scene(70, 70, &[], &[(35.0, 35.0, a, b)]), true);
            assert_eq!(f.len(), 1, "{f:?}");
        }
        assert_eq!(found(&scene(70, 70, &[(35.0, 35.0, 7.0)], &[]), true).len(), 1);
    }
}
