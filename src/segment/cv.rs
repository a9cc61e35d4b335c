//! Thin bridges between `Gray` planes and OpenCV `Mat`s, so the rest of the
//! segmentation speaks plain slices and only this file knows the binding's API.

use super::load::Gray;
use crate::error::{Error, Result};
use opencv::boxed_ref::{BoxedRef, BoxedRefMut};
use opencv::core::{self, Mat, Size};
use opencv::prelude::*;

/// OpenCV failures are internal (the inputs were checked before); they still
/// surface as one-line errors rather than panics.
pub fn cv_err(e: opencv::Error) -> Error {
    Error::Usage(format!("OpenCV: {}", crate::io::one_line(&e.to_string())))
}

/// A CV_32F `Mat` header over a plane's own pixels: no copy, for inputs.
pub fn to_mat(g: &Gray) -> Result<BoxedRef<'_, Mat>> {
    Mat::new_rows_cols_with_data(g.h as i32, g.w as i32, &g.data).map_err(cv_err)
}

/// A `w` x `h` plane filled by `f`, which is given a CV_32F `Mat` header
/// over the plane's pixels, so OpenCV writes its result in place instead of
/// into a buffer of its own that would then be copied out. Should OpenCV
/// reallocate the output anyway, its result is copied back.
pub fn into_plane(w: usize, h: usize, f: impl FnOnce(&mut BoxedRefMut<Mat>) -> Result<()>) -> Result<Gray> {
    let mut out = Gray::new(w, h);
    let ptr = out.data.as_ptr();
    let moved = {
        let mut dst = Mat::new_rows_cols_with_data_mut(h as i32, w as i32, &mut out.data).map_err(cv_err)?;
        f(&mut dst)?;
        if dst.data() as *const f32 != ptr || dst.rows() != h as i32 || dst.cols() != w as i32 {
            Some(from_mat(&dst)?)
        } else {
            None
        }
    };
    Ok(moved.unwrap_or(out))
}

/// Copy a CV_32F `Mat` back into a plane.
pub fn from_mat(m: &impl MatTraitConst) -> Result<Gray> {
    let (w, h) = (m.cols() as usize, m.rows() as usize);
    // A continuous Mat is read in place (`Mat::clone` is a deep copy); only
    // a view with row gaps is compacted first.
    let data = if m.is_continuous() {
        m.data_typed::<f32>().map_err(cv_err)?.to_vec()
    } else {
        m.try_clone().map_err(cv_err)?.data_typed::<f32>().map_err(cv_err)?.to_vec()
    };
    Ok(Gray { w, h, data })
}

/// A CV_8U `Mat` header over a 0/1 byte mask: no copy, for inputs.
pub fn mask_to_mat(m: &[u8], w: usize, h: usize) -> Result<BoxedRef<'_, Mat>> {
    Mat::new_rows_cols_with_data(h as i32, w as i32, m).map_err(cv_err)
}

pub fn mat_u8(m: &Mat) -> Result<Vec<u8>> {
    Ok(m.data_typed::<u8>().map_err(cv_err)?.to_vec())
}

/// Gaussian blur with standard deviation `sigma` pixels (kernel +-3 sigma).
pub fn gauss(g: &Gray, sigma: f64) -> Result<Gray> {
    if sigma <= 0.0 {
        return Ok(g.clone());
    }
    let src = to_mat(g)?;
    into_plane(g.w, g.h, |dst| {
        opencv::imgproc::gaussian_blur(&src, dst, Size::new(0, 0), sigma, sigma, core::BORDER_REFLECT).map_err(cv_err)
    })
}

/// Disc structuring element of radius `r` pixels.
pub fn disc(r: i32) -> Result<Mat> {
    let r = r.max(1);
    opencv::imgproc::get_structuring_element(
        opencv::imgproc::MORPH_ELLIPSE,
        Size::new(2 * r + 1, 2 * r + 1),
        core::Point::new(-1, -1),
    )
    .map_err(cv_err)
}

/// Median of a sample (sorts a copy); 0 for an empty sample.
pub fn median(v: &[f32]) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    let mid = s.len() / 2;
    let (_, m, _) = s.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m
}

/// Robust location and scale (median, 1.4826 x MAD) from a strided subsample.
pub fn robust_stats(v: &[f32]) -> (f32, f32) {
    let stride = (v.len() / 400_000).max(1);
    let sample: Vec<f32> = v.iter().step_by(stride).copied().collect();
    let m = median(&sample);
    let dev: Vec<f32> = sample.iter().map(|x| (x - m).abs()).collect();
    (m, 1.4826 * median(&dev))
}
