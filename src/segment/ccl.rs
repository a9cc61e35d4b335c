//! 8-connected components of a sparse 0/1 mask, found on its runs of set
//! pixels rather than pixel by pixel: OpenCV's labelling writes a 32-bit
//! label for every pixel of the image (16 MB at 2048 x 2048, each page of
//! it faulted in fresh) and its statistics pass reads them all back, where
//! the masks labelled here (soma cores, neurite masks) are a few percent of
//! the image and have some ten thousand runs. The rows are scanned eight
//! bytes at a time past the empty stretches, the runs joined by union-find
//! with the runs of the row above that they touch (diagonals included), and
//! no label plane is made: a caller reads a component's pixels from its
//! runs. The partition is the one every 8-connected labelling gives;
//! components are numbered from 1 in the raster order of their first pixel.

/// A run of set pixels `x0..x1` in row `y`, of component `comp` (1-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Run {
    pub y: u32,
    pub x0: u32,
    pub x1: u32,
    pub comp: u32,
}

/// Pixel count and bounding box (inclusive) of a component.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Comp {
    pub area: usize,
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

/// The runs of a mask in raster order and its components: `comps[0]` stands
/// for the background (as label 0 does in OpenCV's statistics) and is empty,
/// so `comps.len()` is OpenCV's label count.
pub struct Components {
    pub runs: Vec<Run>,
    pub comps: Vec<Comp>,
}

impl Components {
    /// The indices into `runs` of each component's runs, in raster order
    /// (a stable counting sort by component): `starts[l]..starts[l + 1]` of `order`.
    pub fn by_comp(&self) -> (Vec<usize>, Vec<u32>) {
        super::cv::bucket_sort(self.runs.iter().zip(0u32..).map(|(r, k)| (r.comp as usize, k)), self.comps.len())
    }
}

/// The runs of one row (`y`), appended to `out` with component 0.
#[inline]
fn row_runs(row: &[u8], y: u32, out: &mut Vec<Run>) {
    let n = row.len();
    let mut x = 0;
    loop {
        while x + 8 <= n && u64::from_ne_bytes(row[x..x + 8].try_into().unwrap()) == 0 {
            x += 8;
        }
        if x >= n {
            break;
        }
        if row[x] == 0 {
            x += 1;
            continue;
        }
        let s = x;
        while x < n && row[x] != 0 {
            x += 1;
        }
        out.push(Run { y, x0: s as u32, x1: x as u32, comp: 0 });
    }
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let g = parent[parent[x as usize] as usize];
        parent[x as usize] = g;
        x = g;
    }
    x
}

/// The 8-connected components of the non-zero pixels of the `w` x `h` mask `m`.
pub fn components8(m: &[u8], w: usize, h: usize) -> Components {
    assert!(m.len() >= w * h && w < u32::MAX as usize && h < u32::MAX as usize);
    let mut runs: Vec<Run> = Vec::new();
    // Provisional labels (one per run that touches no earlier run), linked
    // larger to smaller, so a set's root is its earliest label.
    let mut parent: Vec<u32> = Vec::new();
    let mut prev = 0..0;
    for y in 0..h {
        let start = runs.len();
        row_runs(&m[y * w..(y + 1) * w], y as u32, &mut runs);
        let mut j = prev.start;
        for k in start..runs.len() {
            let (a, b) = (runs[k].x0, runs[k].x1);
            // Runs above ending left of a - 1 touch neither this run nor a later one.
            while j < prev.end && runs[j].x1 < a {
                j += 1;
            }
            let mut label = u32::MAX;
            let mut i = j;
            while i < prev.end && runs[i].x0 <= b {
                let r = find(&mut parent, runs[i].comp);
                if label == u32::MAX {
                    label = r;
                } else if r != label {
                    let (lo, hi) = (r.min(label), r.max(label));
                    parent[hi as usize] = lo;
                    label = lo;
                }
                i += 1;
            }
            if label == u32::MAX {
                label = parent.len() as u32;
                parent.push(label);
            }
            runs[k].comp = label;
        }
        prev = start..runs.len();
    }
    // Roots numbered in the order of their labels: the raster order of each
    // component's first run.
    let mut fin = vec![0u32; parent.len()];
    let mut n = 0u32;
    for i in 0..parent.len() {
        let r = find(&mut parent, i as u32) as usize;
        if r == i {
            n += 1;
            fin[i] = n;
        } else {
            fin[i] = fin[r];
        }
    }
    let mut comps = vec![Comp { area: 0, x0: usize::MAX, y0: usize::MAX, x1: 0, y1: 0 }; n as usize + 1];
    comps[0] = Comp { area: 0, x0: 0, y0: 0, x1: 0, y1: 0 };
    // Every provisional label's final number is in `fin`, its root's.
    for r in &mut runs {
        r.comp = fin[r.comp as usize];
        let c = &mut comps[r.comp as usize];
        c.area += (r.x1 - r.x0) as usize;
        c.x0 = c.x0.min(r.x0 as usize);
        c.x1 = c.x1.max(r.x1 as usize - 1);
        c.y0 = c.y0.min(r.y as usize);
        c.y1 = c.y1.max(r.y as usize);
    }
    Components { runs, comps }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::prelude::*;

    /// Components, areas and boxes equal OpenCV's 8-connected labelling on seeded random
    /// masks: sparse and dense specks, discs, lines touching only at
    /// corners, runs across the eight-byte blocks and the row ends.
    #[test]
    fn runs_label_as_opencv() {
        use rand::{Rng, SeedableRng};
        for seed in 0..12u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let (w, h) = (rng.random_range(1..300), rng.random_range(1..200));
            let p = [0.02, 0.3, 0.6][seed as usize % 3];
            let mut m: Vec<u8> = (0..w * h).map(|_| u8::from(rng.random_bool(p))).collect();
            for _ in 0..rng.random_range(0..20) {
                let (cx, cy, r) = (rng.random_range(0.0..w as f64), rng.random_range(0.0..h as f64), rng.random_range(0.5..12.0));
                for y in 0..h {
                    for x in 0..w {
                        if (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r {
                            m[y * w + x] = 255;
                        }
                    }
                }
            }
            let src = Mat::new_rows_cols_with_data(h as i32, w as i32, &m).unwrap();
            let (mut lab, mut stats, mut cent) = (Mat::default(), Mat::default(), Mat::default());
            let n = opencv::imgproc::connected_components_with_stats(&src, &mut lab, &mut stats, &mut cent, 8, opencv::core::CV_32S).unwrap() as usize;
            let lab = lab.data_typed::<i32>().unwrap();
            let stats = stats.data_typed::<i32>().unwrap();
            let c = components8(&m, w, h);
            assert_eq!(c.comps.len(), n, "seed {seed}");
            // The same partition (OpenCV's block-wise scan may number it
            // otherwise): a one-to-one map between the labels.
            let (mut to, mut from) = (vec![-1i32; n], vec![-1i32; n]);
            let mut plane = vec![0i32; w * h];
            for r in &c.runs {
                for x in r.x0..r.x1 {
                    plane[r.y as usize * w + x as usize] = r.comp as i32;
                }
            }
            for i in 0..w * h {
                let mine = plane[i];
                assert_eq!(mine == 0, lab[i] == 0, "seed {seed}");
                assert!(to[mine as usize] == -1 || to[mine as usize] == lab[i], "seed {seed}");
                assert!(from[lab[i] as usize] == -1 || from[lab[i] as usize] == mine, "seed {seed}");
                to[mine as usize] = lab[i];
                from[lab[i] as usize] = mine;
            }
            for l in 1..n {
                let s = &stats[to[l] as usize * 5..to[l] as usize * 5 + 5];
                let k = c.comps[l];
                assert_eq!([k.x0, k.y0, k.x1 - k.x0 + 1, k.y1 - k.y0 + 1, k.area], [s[0], s[1], s[2], s[3], s[4]].map(|v| v as usize), "seed {seed} label {l}");
            }
            // Numbered in raster order of first pixels.
            let firsts: Vec<u32> = c.runs.iter().map(|r| r.comp).fold(Vec::new(), |mut v, l| {
                if l as usize > v.len() {
                    v.push(l);
                }
                v
            });
            assert_eq!(firsts, (1..n as u32).collect::<Vec<_>>(), "seed {seed}");
            let (starts, order) = c.by_comp();
            for l in 0..n {
                let rs: Vec<Run> = order[starts[l]..starts[l + 1]].iter().map(|&k| c.runs[k as usize]).collect();
                assert!(rs.iter().all(|r| r.comp as usize == l) && rs.windows(2).all(|p| (p[0].y, p[0].x0) < (p[1].y, p[1].x0)));
            }
        }
    }
}
