//! Contact queries: which other cell's soma or neurite a moving growth cone
//! touches. Somata sit in a kiddo k-d tree (static); neurite segments in a
//! uniform grid of a0-sized cells, because they are inserted while walkers
//! move (a degenerated neurite's segments stay in the grid; the engine's
//! query filter passes over them) and often share coordinates (a neurite
//! along a stripe keeps one y), which a bucketed k-d tree handles badly.

use kiddo::{KdTree, SquaredEuclidean};

/// Distance from point `p` to segment `a`-`b`.
pub fn point_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 { (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0) } else { 0.0 };
    let (qx, qy) = (a[0] + t * dx, a[1] + t * dy);
    ((p[0] - qx).powi(2) + (p[1] - qy).powi(2)).sqrt()
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Shortest distance between segments `p1`-`p2` and `q1`-`q2` (0 if they cross).
pub fn segment_segment(p1: [f64; 2], p2: [f64; 2], q1: [f64; 2], q2: [f64; 2]) -> f64 {
    let d1 = cross(q1, q2, p1);
    let d2 = cross(q1, q2, p2);
    let d3 = cross(p1, p2, q1);
    let d4 = cross(p1, p2, q2);
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0)) && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0)) {
        return 0.0;
    }
    point_segment(p1, q1, q2)
        .min(point_segment(p2, q1, q2))
        .min(point_segment(q1, p1, p2))
        .min(point_segment(q2, p1, p2))
}

/// The somata as a k-d tree of centres.
pub struct SomaIndex {
    tree: KdTree<f64, 2>,
    pos: Vec<[f64; 2]>,
    radius: Vec<f64>,
    max_radius: f64,
}

impl SomaIndex {
    pub fn new(pos: Vec<[f64; 2]>, radius: Vec<f64>) -> Self {
        let mut tree: KdTree<f64, 2> = KdTree::new();
        for (k, p) in pos.iter().enumerate() {
            tree.add(p, k as u64);
        }
        let max_radius = radius.iter().cloned().fold(0.0, f64::max);
        SomaIndex { tree, pos, radius, max_radius }
    }

    /// The soma (other than `own`) that segment `a`-`b` comes within its radius
    /// plus `contact` of; the closest one if several.
    pub fn touched(&self, a: [f64; 2], b: [f64; 2], own: usize, contact: f64) -> Option<usize> {
        // Every point of the segment is within half its length of the midpoint.
        let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
        let reach = self.max_radius + contact + (b[0] - a[0]).hypot(b[1] - a[1]) / 2.0;
        let mut best: Option<(f64, usize)> = None;
        for nb in self.tree.within_unsorted::<SquaredEuclidean>(&mid, reach * reach) {
            let k = nb.item as usize;
            if k == own {
                continue;
            }
            let d = point_segment(self.pos[k], a, b) - self.radius[k];
            if d <= contact && best.is_none_or(|(bd, bk)| d < bd || (d == bd && k < bk)) {
                best = Some((d, k));
            }
        }
        best.map(|(_, k)| k)
    }

    /// The nearest soma to `p`, and its distance.
    pub fn nearest(&self, p: [f64; 2]) -> Option<(usize, f64)> {
        if self.pos.is_empty() {
            return None;
        }
        let nb = self.tree.nearest_one::<SquaredEuclidean>(&p);
        Some((nb.item as usize, nb.distance.sqrt()))
    }
}

/// Neurite segments in a uniform grid.
pub struct NeuriteGrid {
    cell: f64,
    nx: usize,
    ny: usize,
    /// Per cell: (walker, segment index) pairs in insertion order.
    cells: Vec<Vec<(u32, u32)>>,
}

impl NeuriteGrid {
    pub fn new(width: f64, height: f64, cell: f64) -> Self {
        let nx = ((width / cell).ceil() as usize).max(1);
        let ny = ((height / cell).ceil() as usize).max(1);
        NeuriteGrid { cell, nx, ny, cells: vec![Vec::new(); nx * ny] }
    }

    fn range(&self, a: [f64; 2], b: [f64; 2], pad: f64) -> (usize, usize, usize, usize) {
        let c = |v: f64, n: usize| ((v / self.cell).floor().max(0.0) as usize).min(n - 1);
        (
            c(a[0].min(b[0]) - pad, self.nx),
            c(a[0].max(b[0]) + pad, self.nx),
            c(a[1].min(b[1]) - pad, self.ny),
            c(a[1].max(b[1]) + pad, self.ny),
        )
    }

    /// Insert segment `seg` of `walker` (from `a` to `b`).
    pub fn insert(&mut self, walker: u32, seg: u32, a: [f64; 2], b: [f64; 2]) {
        let (i0, i1, j0, j1) = self.range(a, b, 0.0);
        for j in j0..=j1 {
            for i in i0..=i1 {
                self.cells[j * self.nx + i].push((walker, seg));
            }
        }
    }

    /// The closest segment within `contact` of `a`-`b` among those `accept`ed;
    /// `segment(w, s)` returns the endpoints of segment `s` of walker `w`.
    pub fn touched(
        &self,
        a: [f64; 2],
        b: [f64; 2],
        contact: f64,
        accept: impl Fn(u32) -> bool,
        segment: impl Fn(u32, u32) -> ([f64; 2], [f64; 2]),
    ) -> Option<(u32, u32)> {
        let (i0, i1, j0, j1) = self.range(a, b, contact);
        let mut best: Option<(f64, u32, u32)> = None;
        for j in j0..=j1 {
            for i in i0..=i1 {
                for &(w, s) in &self.cells[j * self.nx + i] {
                    if !accept(w) {
                        continue;
                    }
                    let (p, q) = segment(w, s);
                    let d = segment_segment(a, b, p, q);
                    if d <= contact && best.is_none_or(|(bd, bw, bs)| d < bd || (d == bd && (w, s) < (bw, bs))) {
                        best = Some((d, w, s));
                    }
                }
            }
        }
        best.map(|(_, w, s)| (w, s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn segment_distances() {
        assert_eq!(segment_segment([0.0, 0.0], [2.0, 2.0], [0.0, 2.0], [2.0, 0.0]), 0.0);
        assert!((segment_segment([0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]) - 1.0).abs() < 1e-12);
        assert!((point_segment([5.0, 3.0], [0.0, 0.0], [10.0, 0.0]) - 3.0).abs() < 1e-12);
    }

    #[test]
    fn soma_index_agrees_with_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let pos: Vec<[f64; 2]> = (0..300).map(|_| [rng.random_range(0.0..1000.0), rng.random_range(0.0..1000.0)]).collect();
        let radius: Vec<f64> = (0..300).map(|_| rng.random_range(3.0..9.0)).collect();
        let idx = SomaIndex::new(pos.clone(), radius.clone());
        for _ in 0..2000 {
            let a = [rng.random_range(0.0..1000.0), rng.random_range(0.0..1000.0)];
            let ang: f64 = rng.random_range(0.0..6.3);
            let b = [a[0] + 5.0 * ang.cos(), a[1] + 5.0 * ang.sin()];
            let own = rng.random_range(0..300);
            let brute = (0..300)
                .filter(|&k| k != own)
                .map(|k| (point_segment(pos[k], a, b) - radius[k], k))
                .filter(|&(d, _)| d <= 3.0)
                .min_by(|x, y| x.partial_cmp(y).unwrap())
                .map(|(_, k)| k);
            assert_eq!(idx.touched(a, b, own, 3.0), brute);
        }
    }

    #[test]
    fn neurite_grid_agrees_with_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut segs: Vec<([f64; 2], [f64; 2])> = Vec::new();
        let mut grid = NeuriteGrid::new(500.0, 500.0, 10.0);
        for s in 0..2000u32 {
            let a = [rng.random_range(0.0..500.0), rng.random_range(0.0..500.0)];
            let ang: f64 = rng.random_range(0.0..6.3);
            let b = [(a[0] + 5.0 * ang.cos()).clamp(0.0, 500.0), (a[1] + 5.0 * ang.sin()).clamp(0.0, 500.0)];
            segs.push((a, b));
            grid.insert(s % 7, s, a, b);
        }
        for _ in 0..2000 {
            let a = [rng.random_range(0.0..500.0), rng.random_range(0.0..500.0)];
            let b = [a[0] + 4.0, a[1] - 3.0];
            let got = grid.touched(a, b, 3.0, |w| w != 2, |_, s| segs[s as usize]);
            let brute = segs
                .iter()
                .enumerate()
                .filter(|(s, _)| (*s as u32) % 7 != 2)
                .map(|(s, (p, q))| (segment_segment(a, b, *p, *q), s as u32 % 7, s as u32))
                .filter(|&(d, _, _)| d <= 3.0)
                .min_by(|x, y| x.partial_cmp(y).unwrap())
                .map(|(_, _, s)| s);
            assert_eq!(got.map(|(_, s)| s), brute);
        }
    }
}
