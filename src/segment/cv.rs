//! Thin bridges between `Gray` planes and OpenCV `Mat`s, so the rest of the
//! segmentation speaks plain slices and only this file knows the binding's API.

use super::load::Gray;
use crate::error::{Error, Result};
use opencv::boxed_ref::BoxedRef;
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
/// over the plane's memory, so OpenCV writes its result in place instead of
/// into a buffer of its own that would then be copied out. Should OpenCV
/// reallocate the output anyway, its result is copied back.
///
/// The plane is not zeroed first (16 MB at 2048 x 2048, several times per
/// image): `f` must be an OpenCV operation that writes every pixel of an
/// output of its size and type (filters, morphology, resizing, distance
/// transforms), which reuses a given output of the right size and type
/// rather than reallocating it.
///
/// # Safety
/// `f` must write every pixel of `dst` (as the operations named above do);
/// otherwise the plane holds memory nobody wrote. A reallocated output is
/// copied back and needs nothing of `f`.
pub unsafe fn into_plane(w: usize, h: usize, f: impl FnOnce(&mut Mat) -> Result<()>) -> Result<Gray> {
    let n = w * h;
    let (rows, cols) = (i32::try_from(h).map_err(|_| Error::Usage(format!("plane of {h} rows")))?, i32::try_from(w).map_err(|_| Error::Usage(format!("plane of {w} columns")))?);
    let mut data: Vec<f32> = Vec::with_capacity(n);
    let ptr = data.as_mut_ptr();
    let moved = {
        // SAFETY: the header covers `rows * cols = n` floats of `data`'s
        // capacity, which outlives it (the header is dropped at the end of
        // this block); nothing reads them before `f` writes them (this
        // function's contract).
        let mut dst = unsafe { Mat::new_rows_cols_with_data_unsafe_def(rows, cols, core::CV_32F, ptr.cast()) }.map_err(cv_err)?;
        f(&mut dst)?;
        if dst.data() as *const f32 != ptr as *const f32 || dst.rows() != rows || dst.cols() != cols || dst.typ() != core::CV_32F {
            Some(from_mat(&dst)?)
        } else {
            None
        }
    };
    match moved {
        Some(g) => Ok(g),
        None => {
            // SAFETY: OpenCV wrote its output, all `n` pixels, into the
            // header's memory (the pointer, size and type are unchanged).
            unsafe { data.set_len(n) };
            Ok(Gray { w, h, data })
        }
    }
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
    // SAFETY: a Gaussian blur writes every pixel of its output.
    unsafe {
        into_plane(g.w, g.h, |dst| {
            opencv::imgproc::gaussian_blur(&src, dst, Size::new(0, 0), sigma, sigma, core::BORDER_REFLECT).map_err(cv_err)
        })
    }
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

/// Ask for the cache line holding `v` ahead of its use. Loops that visit
/// pixels in an order known beforehand but scattered over a plane (by
/// value, along a flood front) would otherwise wait on each miss in turn.
#[inline(always)]
pub fn prefetch<T>(v: &T) {
    // SAFETY: SSE is part of every x86-64 target, and a prefetch only
    // hints: it reads nothing the program sees and cannot fault.
    #[cfg(target_arch = "x86_64")]
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>((v as *const T).cast())
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = v;
}

/// An element of a plane that [`nonzero_blocks`] can scan: zero is its
/// `Default`, and an OR of a block is zero only when every element is.
pub trait Word: Copy + Default + PartialEq + std::ops::BitOr<Output = Self> {}
impl<T: Copy + Default + PartialEq + std::ops::BitOr<Output = T>> Word for T {}

/// Elements per block of [`nonzero_blocks`]: 64 bytes' worth.
const fn block_len<T>() -> usize {
    let n = 64 / std::mem::size_of::<T>();
    if n == 0 { 1 } else { n }
}

/// Whether every element of `b` is zero: an OR of the block, which
/// vectorises, where a test per element would branch on each.
#[inline]
fn all_zero<T: Word>(b: &[T]) -> bool {
    b.iter().fold(T::default(), |a, &v| a | v) == T::default()
}

/// The blocks of 64 bytes of `m` that hold a non-zero element, each with
/// the index of its first element, in increasing order: the planes scanned
/// this way (skeletons, neurite and soma masks, soma labels) are a few
/// percent of an image, and the empty blocks are passed over whole.
#[inline]
pub fn nonzero_blocks<T: Word>(m: &[T]) -> impl Iterator<Item = (usize, &[T])> {
    m.chunks(block_len::<T>()).enumerate().filter(|(_, b)| !all_zero(b)).map(|(c, b)| (c * block_len::<T>(), b))
}

/// [`nonzero_blocks`], writable.
#[inline]
pub fn nonzero_blocks_mut<T: Word>(m: &mut [T]) -> impl Iterator<Item = (usize, &mut [T])> {
    m.chunks_mut(block_len::<T>()).enumerate().filter(|(_, b)| !all_zero(b)).map(|(c, b)| (c * block_len::<T>(), b))
}

/// `f(index, value)` for each non-zero element of `m`, in increasing
/// order of index (see [`nonzero_blocks`]).
#[inline]
pub fn for_each_nonzero<T: Word>(m: &[T], mut f: impl FnMut(usize, T)) {
    for (at, b) in nonzero_blocks(m) {
        for (i, &v) in (at..).zip(b) {
            if v != T::default() {
                f(i, v);
            }
        }
    }
}

/// Indices of the non-zero elements of `m`, in increasing order (see
/// [`nonzero_blocks`]).
pub fn nonzero_indices<T: Word>(m: &[T]) -> Vec<usize> {
    let mut out = Vec::new();
    for_each_nonzero(m, |i, _| out.push(i));
    out
}

/// A stable counting sort into `n` buckets: `items` yields each item's
/// bucket (below `n`) and value, and is run twice (counting, then
/// placing). Returns `(starts, sorted)`: the values of bucket `b`, in the
/// order `items` yields them, are `sorted[starts[b]..starts[b + 1]]`.
pub fn bucket_sort<T: Copy + Default>(items: impl Iterator<Item = (usize, T)> + Clone, n: usize) -> (Vec<usize>, Vec<T>) {
    let mut starts = vec![0usize; n + 1];
    for (b, _) in items.clone() {
        starts[b + 1] += 1;
    }
    for b in 0..n {
        starts[b + 1] += starts[b];
    }
    let mut at = starts.clone();
    let mut sorted = vec![T::default(); starts[n]];
    for (b, v) in items {
        sorted[at[b]] = v;
        at[b] += 1;
    }
    (starts, sorted)
}

/// The bits of `v` as an unsigned integer ordered as `f32::total_cmp` orders
/// the values: sorting and selecting on these compares plain integers.
#[inline]
pub fn total_order_bits(v: f32) -> u32 {
    let b = v.to_bits();
    if b >> 31 == 1 {
        !b
    } else {
        b | 0x8000_0000
    }
}

/// The value whose [`total_order_bits`] are `o`.
#[inline]
pub fn from_total_order_bits(o: u32) -> f32 {
    f32::from_bits(if o >> 31 == 1 { o & 0x7FFF_FFFF } else { !o })
}

/// Median of a sample (the element at the middle of its `total_cmp` order;
/// selects in a copy); 0 for an empty sample.
pub fn median(v: &[f32]) -> f32 {
    median_of(v.iter().copied())
}

/// [`median`] of the values `it` yields. The selection runs on their
/// [`total_order_bits`], which pick the same element faster than
/// comparing the floats, and a sample made on the fly is not copied again.
pub fn median_of(it: impl Iterator<Item = f32>) -> f32 {
    let mut keys: Vec<u32> = it.map(total_order_bits).collect();
    median_of_bits(&mut keys)
}

/// [`median`] of the values whose [`total_order_bits`] are `keys`,
/// selected in place (their order is changed).
pub fn median_of_bits(keys: &mut [u32]) -> f32 {
    if keys.is_empty() {
        return 0.0;
    }
    let mid = keys.len() / 2;
    from_total_order_bits(*keys.select_nth_unstable(mid).1)
}

/// Robust location and scale (median, 1.4826 x MAD) from a strided subsample.
pub fn robust_stats(v: &[f32]) -> (f32, f32) {
    let stride = (v.len() / 400_000).max(1);
    let m = median_of(v.iter().step_by(stride).copied());
    (m, 1.4826 * median_of(v.iter().step_by(stride).map(|x| (x - m).abs())))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The integer order of the bits is `total_cmp`'s, and the value comes back.
    #[test]
    fn bits_order_as_total_cmp_and_round_trip() {
        let v = [f32::NEG_INFINITY, -3.5, -1e-30, -0.0, 0.0, 1e-30, 2.0, 7.25, f32::INFINITY, f32::NAN, -f32::NAN];
        for &a in &v {
            assert_eq!(from_total_order_bits(total_order_bits(a)).to_bits(), a.to_bits());
            for &b in &v {
                assert_eq!(total_order_bits(a).cmp(&total_order_bits(b)), a.total_cmp(&b), "{a} {b}");
            }
        }
    }

    /// The block-skipping scan lists exactly the non-zero bytes, in order,
    /// across block edges and a partial last block.
    #[test]
    fn nonzero_indices_are_the_set_bytes() {
        let mut m = vec![0u8; 64 * 5 + 17];
        for i in [0usize, 63, 64, 200, 201, 319, 320, 336] {
            m[i] = (i % 7 + 1) as u8;
        }
        let want: Vec<usize> = (0..m.len()).filter(|&i| m[i] != 0).collect();
        assert_eq!(nonzero_indices(&m), want);
        assert!(nonzero_indices(&[0u8; 100]).is_empty());
        // Wider elements (16 to a block) and flags give the same indices.
        let wide: Vec<u32> = m.iter().map(|&v| u32::from(v) << 24).collect();
        assert_eq!(nonzero_indices(&wide), want);
        let flags: Vec<bool> = m.iter().map(|&v| v != 0).collect();
        assert_eq!(nonzero_indices(&flags), want);
        let mut seen = Vec::new();
        for_each_nonzero(&wide, |i, v| seen.push((i, v)));
        assert_eq!(seen, want.iter().map(|&i| (i, wide[i])).collect::<Vec<_>>());
        // The writable blocks are the readable ones, at the same offsets.
        let mut copy = wide.clone();
        let offsets: Vec<usize> = nonzero_blocks(&wide).map(|(at, _)| at).collect();
        assert_eq!(nonzero_blocks_mut(&mut copy).map(|(at, _)| at).collect::<Vec<_>>(), offsets);
        assert_eq!(offsets, [0, 48, 64, 192, 304, 320, 336]);
    }

    /// The counting sort keeps each bucket's items in the order they came.
    #[test]
    fn bucket_sort_is_a_stable_sort() {
        let keys = [2usize, 0, 2, 1, 0, 2, 3, 0];
        let (starts, order) = bucket_sort(keys.iter().copied().zip(0u32..), 5);
        assert_eq!(starts, [0, 3, 4, 7, 8, 8]);
        assert_eq!(order, [1, 4, 7, 3, 0, 2, 5, 6]);
        assert_eq!(bucket_sort(std::iter::empty::<(usize, u8)>(), 2), (vec![0, 0, 0], Vec::new()));
    }

    /// The median is the middle element of a full sort, ties and signed zeros included.
    #[test]
    fn median_is_the_middle_of_the_sorted_sample() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for n in [1usize, 2, 3, 10, 999, 1000] {
            let v: Vec<f32> = (0..n).map(|_| [-0.0, 0.0, 1.5][rng.random_range(0..3)] + rng.random_range(-2..3) as f32).collect();
            let mut s = v.clone();
            s.sort_by(f32::total_cmp);
            assert_eq!(median(&v).to_bits(), s[n / 2].to_bits(), "n {n}");
        }
        assert_eq!(median(&[]), 0.0);
        let mut none: [u32; 0] = [];
        assert_eq!(median_of_bits(&mut none), 0.0);
    }
}
