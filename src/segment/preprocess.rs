//! Flat-field / background correction and denoising. The output is always
//! "foreground bright" in units of the background noise (z-scores), whatever
//! the modality, so the later stages need no per-modality thresholds.

use super::cv::{self, cv_err};
use super::load::Gray;
use super::Modality;
use crate::error::Result;
use opencv::core::{Mat, Size};


/// The planes the later stages work on.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Background-corrected, denoised, foreground-bright image in noise units.
    pub z: Gray,
    /// Foreground-bright image flattened only by a smooth (quadratic)
    /// illumination fit, so large periodic structure such as stripes survives.
    pub flat: Gray,
    /// The modality used (resolved from `auto`).
    pub modality: Modality,
}

/// Decide dark-on-light versus light-on-dark and fluorescence versus phase
/// from the grey-level distribution: the background is the mode of the image,
/// objects are the tail on one side of it.
pub fn detect_modality(g: &Gray) -> Modality {
    let stride = (g.data.len() / 200_000).max(1);
    let mut s: Vec<u32> = g.data.iter().step_by(stride).map(|&v| cv::total_order_bits(v)).collect();
    if s.is_empty() {
        return Modality::Phase;
    }
    // Three order statistics of the sample, each selected (on integer
    // keys in the floats' `total_cmp` order) rather than sorting it all.
    let mut q = |p: f64| {
        let k = ((s.len() - 1) as f64 * p) as usize;
        cv::from_total_order_bits(*s.select_nth_unstable(k).1)
    };
    let (lo, med, hi) = (q(0.01), q(0.5), q(0.99));
    if hi - lo < 1e-6 {
        return Modality::Phase;
    }
    // Skew of the tails about the median: a long dark tail means dark objects.
    let dark_tail = med - lo;
    let bright_tail = hi - med;
    if dark_tail > 1.5 * bright_tail {
        Modality::Brightfield
    } else if med < 0.15 && bright_tail > 2.0 * dark_tail {
        Modality::Fluorescence
    } else {
        Modality::Phase
    }
}

/// Fit `a + bx + cy + dx^2 + exy + fy^2` to a subsample by least squares,
/// twice, the second time ignoring points beyond 2.5 robust sigmas (objects).
pub fn fit_quadratic(g: &Gray) -> Vec<f64> {
    let step = ((g.w * g.h) as f64 / 20_000.0).sqrt().max(1.0) as usize;
    let mut pts = Vec::new();
    for y in (step / 2..g.h).step_by(step) {
        for x in (step / 2..g.w).step_by(step) {
            let u = x as f64 / g.w as f64 - 0.5;
            let v = y as f64 / g.h as f64 - 0.5;
            pts.push((u, v, g.at(x, y) as f64));
        }
    }
    let basis = |u: f64, v: f64| [1.0, u, v, u * u, u * v, v * v];
    let solve = |pts: &[(f64, f64, f64)]| -> Option<[f64; 6]> {
        let mut a = [[0.0f64; 7]; 6];
        for &(u, v, z) in pts {
            let b = basis(u, v);
            for i in 0..6 {
                for j in 0..6 {
                    a[i][j] += b[i] * b[j];
                }
                a[i][6] += b[i] * z;
            }
        }
        // Gaussian elimination with partial pivoting.
        for c in 0..6 {
            let p = (c..6).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
            a.swap(c, p);
            if a[c][c].abs() < 1e-12 {
                return None;
            }
            for r in 0..6 {
                if r != c {
                    let f = a[r][c] / a[c][c];
                    for k in c..7 {
                        a[r][k] -= f * a[c][k];
                    }
                }
            }
        }
        let mut x = [0.0; 6];
        for i in 0..6 {
            x[i] = a[i][6] / a[i][i];
        }
        Some(x)
    };
    let mean = pts.iter().map(|p| p.2).sum::<f64>() / pts.len().max(1) as f64;
    let Some(c1) = solve(&pts) else { return vec![mean, 0.0, 0.0, 0.0, 0.0, 0.0] };
    let eval = |c: &[f64; 6], u: f64, v: f64| basis(u, v).iter().zip(c).map(|(b, c)| b * c).sum::<f64>();
    let res: Vec<f32> = pts.iter().map(|&(u, v, z)| (z - eval(&c1, u, v)) as f32).collect();
    let (m, s) = cv::robust_stats(&res);
    let keep: Vec<_> = pts
        .iter()
        .zip(&res)
        .filter(|(_, r)| ((**r - m).abs() as f64) <= 2.5 * (s as f64).max(1e-9))
        .map(|(p, _)| *p)
        .collect();
    solve(&keep).unwrap_or(c1).to_vec()
}

/// Background at the scale of `radius_px`: grey opening (objects narrower than
/// the disc vanish) on a block-averaged copy, smoothed and scaled back up.
/// Working on the reduced copy keeps this cheap on large images.
fn background(g: &Gray, radius_px: f64) -> Result<Gray> {
    let k = (radius_px / 6.0).floor().max(1.0) as i32;
    let src = cv::to_mat(g)?;
    let (sw, sh) = (((g.w as i32) + k - 1) / k, ((g.h as i32) + k - 1) / k);
    let mut small = Mat::default();
    opencv::imgproc::resize(&src, &mut small, Size::new(sw.max(1), sh.max(1)), 0.0, 0.0, opencv::imgproc::INTER_AREA)
        .map_err(cv_err)?;
    let r = (radius_px / k as f64).ceil() as i32;
    let mut opened = Mat::default();
    opencv::imgproc::morphology_ex_def(&small, &mut opened, opencv::imgproc::MORPH_OPEN, &cv::disc(r)?).map_err(cv_err)?;
    let mut smooth = Mat::default();
    let s = (r as f64).max(1.0);
    opencv::imgproc::gaussian_blur(&opened, &mut smooth, Size::new(0, 0), s, s, opencv::core::BORDER_REFLECT)
        .map_err(cv_err)?;
    // SAFETY: resizing writes every pixel of its output.
    unsafe {
        cv::into_plane(g.w, g.h, |big| {
            opencv::imgproc::resize(&smooth, big, Size::new(g.w as i32, g.h as i32), 0.0, 0.0, opencv::imgproc::INTER_LINEAR)
                .map_err(cv_err)
        })
    }
}

/// Run the correction for `modality` with a background scale of `bg_radius_px`.
pub fn prepare(img: &Gray, modality: Modality, bg_radius_px: f64) -> Result<Prepared> {
    let modality = if modality == Modality::Auto { detect_modality(img) } else { modality };
    // Everything below assumes bright objects: brightfield is dark on light.
    // Fluorescence is shot-noise limited: the square root (Anscombe's
    // transform up to scale) makes the noise level the same on bright
    // neurites as on the dark background, so one z threshold fits both.
    // Phase and DHM are used as they are, without a copy.
    let fg: std::borrow::Cow<Gray> = match modality {
        Modality::Brightfield => std::borrow::Cow::Owned(Gray { w: img.w, h: img.h, data: img.data.iter().map(|v| 1.0 - *v).collect() }),
        Modality::Fluorescence => std::borrow::Cow::Owned(Gray { w: img.w, h: img.h, data: img.data.iter().map(|v| v.max(0.0).sqrt()).collect() }),
        _ => std::borrow::Cow::Borrowed(img),
    };
    // Denoising suited to the modality: shot noise and hot pixels in
    // fluorescence call for a median first; phase, DHM and brightfield noise is
    // closer to Gaussian and a light Gaussian suffices.
    let den = if modality == Modality::Fluorescence {
        let src = cv::to_mat(&fg)?;
        // SAFETY: a median blur writes every pixel of its output.
        let med = unsafe { cv::into_plane(fg.w, fg.h, |dst| opencv::imgproc::median_blur(&src, dst, 3).map_err(cv_err)) }?;
        cv::gauss(&med, 0.6)?
    } else {
        cv::gauss(&fg, 0.8)?
    };
    drop(fg);
    let bg = background(&den, bg_radius_px)?;
    // Flat-field: transmitted-light images are multiplied by the illumination,
    // so divide; fluorescence sits on an additive background, so subtract.
    let divide = modality != Modality::Fluorescence;
    let (_, bg_level) = {
        let (m, _) = cv::robust_stats(&bg.data);
        (m, m)
    };
    let floor = (bg_level.abs() * 0.05).max(1e-4);
    // The branch on the modality is taken once, outside the loops, so each
    // loop vectorises; the plane is made by them, not zeroed first.
    let pixels = den.data.iter().zip(&bg.data);
    let mut corr = Gray {
        w: img.w,
        h: img.h,
        data: if divide { pixels.map(|(&d, &b)| d / b.max(floor) - 1.0).collect() } else { pixels.map(|(&d, &b)| d - b).collect() },
    };
    drop(bg);
    let (m, s) = cv::robust_stats(&corr.data);
    let s = s.max(1e-6);
    corr.data.iter_mut().for_each(|v| *v = (*v - m) / s);

    let c = fit_quadratic(&den);
    // The illumination fit is evaluated row by row as it is used, not
    // stored as a plane of its own, at (u, v) in [-0.5, 0.5) as fitted. Its
    // terms in u alone are the same in every row and are made once; each
    // pixel adds the terms in the order a + bu + cv + du^2 + euv + fv^2, in
    // which the fit is written, so the value is the same as from one
    // expression per pixel.
    let us: Vec<f64> = (0..img.w).map(|x| x as f64 / img.w as f64 - 0.5).collect();
    let terms_x: Vec<[f64; 3]> = us.iter().map(|&u| [c[1] * u, c[3] * u * u, c[4] * u]).collect();
    let mut flat = Gray { w: img.w, h: img.h, data: Vec::with_capacity(img.w * img.h) };
    for y in 0..img.h {
        let v = y as f64 / img.h as f64 - 0.5;
        let (cv, cvv) = (c[2] * v, c[5] * v * v);
        let row = y * img.w..(y + 1) * img.w;
        flat.data.extend(den.data[row].iter().zip(&terms_x).map(|(&d, t)| {
            let q = (c[0] + t[0] + cv + t[1] + t[2] * v + cvv) as f32;
            if divide {
                d / q.max(floor) - 1.0
            } else {
                d - q
            }
        }));
    }
    Ok(Prepared { z: corr, flat, modality })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_is_removed_and_objects_kept() {
        let (w, h) = (200, 150);
        let mut g = Gray::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let illum = 0.4 + 0.3 * x as f32 / w as f32;
                let d2 = (x as f32 - 100.0).powi(2) + (y as f32 - 75.0).powi(2);
                let obj = if d2 < 36.0 { 0.3 } else { 0.0 };
                // Deterministic pseudo-noise so the noise scale is defined.
                let n = (((x * 7919 + y * 104729) % 1000) as f32 / 1000.0 - 0.5) * 0.1;
                g.data[y * w + x] = illum * (1.0 + obj) + n;
            }
        }
        let p = prepare(&g, Modality::Phase, 20.0).unwrap();
        let left = p.z.at(20, 20);
        let right = p.z.at(180, 130);
        assert!((left - right).abs() < 3.0, "{left} {right}");
        assert!(p.z.at(100, 75) > 8.0, "{}", p.z.at(100, 75));
        // Dark-on-light is inverted so the object is bright.
        let inv = Gray { w, h, data: g.data.iter().map(|v| 1.0 - v).collect() };
        let p = prepare(&inv, Modality::Brightfield, 20.0).unwrap();
        assert!(p.z.at(100, 75) > 5.0);
    }
}
