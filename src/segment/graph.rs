//! The neurite graph and what is read from it: segments between junctions,
//! ends and somata; observed connections (soma pairs joined through the
//! graph, following the straightest continuation through crossings); the
//! alignment of neurite segments with the stripe axis; total length.

use super::neurite::{crossing, OFFS};
use std::collections::{BTreeSet, HashSet, VecDeque};

/// A node: a junction, an end, or a place where the skeleton touches a soma.
#[derive(Debug, Clone)]
pub struct Node {
    pub x: f32,
    pub y: f32,
    /// Soma label (1-based) when the node touches a soma.
    pub soma: Option<u32>,
}

/// A segment between two nodes, as pixel-centre points from `a` to `b`.
#[derive(Debug, Clone)]
pub struct Edge {
    pub a: usize,
    pub b: usize,
    pub pts: Vec<[f32; 2]>,
}

#[derive(Debug, Clone, Default)]
pub struct Graph {
    pub nodes: Vec<Node>,
    pub edges: Vec<Edge>,
}

/// Grow soma labels outwards by up to `r` pixels (8-neighbour steps).
/// The labels alone: no plane of distances is made.
pub fn territory(labels: &[u32], w: usize, h: usize, r: usize) -> Vec<u32> {
    grow_labels(labels, w, h, r, None)
}

/// Grow soma labels outwards by up to `r` pixels, with the number of
/// 8-neighbour steps from the soma (0 inside it).
///
/// Breadth-first, one level at a time: the pixels of each level are
/// expanded in the order they were reached (the seeds in index order), each
/// trying its neighbours in `OFFS` order, so a pixel within reach of two
/// somata takes the label a first-in first-out queue would give it. The
/// levels carry coordinates, which spares the divisions of recovering them
/// from an index, and pixels off the image border are expanded through
/// fixed index offsets without bounds tests.
pub fn territory_dist(labels: &[u32], w: usize, h: usize, r: usize) -> (Vec<u32>, Vec<u32>) {
    let mut dist: Vec<u32> = labels.iter().map(|&l| if l != 0 { 0 } else { u32::MAX }).collect();
    let t = grow_labels(labels, w, h, r, Some(&mut dist));
    (t, dist)
}

/// [`territory_dist`]'s growth, writing the step counts into `dist` (0 at
/// the somata, `u32::MAX` elsewhere on entry) when it is given. A pixel is
/// reached when its label is set: every label grown from is non-zero, so
/// the labels mark the pixels reached as the distances would.
fn grow_labels(labels: &[u32], w: usize, h: usize, r: usize, dist: Option<&mut [u32]>) -> Vec<u32> {
    let mut t = labels.to_vec();
    let mut level: Vec<(usize, usize)> = Vec::new();
    for y in 0..h {
        super::cv::for_each_nonzero(&t[y * w..(y + 1) * w], |x, _| level.push((x, y)));
    }
    match dist {
        Some(dist) => grow_in_place(&mut t, w, h, level, r, |j, d| dist[j] = d),
        None => grow_in_place(&mut t, w, h, level, r, |_, _| {}),
    }
    t
}

/// The growth of [`territory_dist`] in the label plane `t` itself, from
/// the pixels `level` (as coordinates; every one labelled, the order
/// being the one a first-in first-out queue would take them in) by up to
/// `r` steps: each unlabelled pixel reached takes the label of the pixel
/// it is reached from, and `reached(index, steps)` is told of it.
pub fn grow_in_place(t: &mut [u32], w: usize, h: usize, mut level: Vec<(usize, usize)>, r: usize, mut reached: impl FnMut(usize, u32)) {
    let step = OFFS.map(|(dx, dy)| dy as isize * w as isize + dx as isize);
    let mut next = Vec::new();
    for d in 1..=r.min(u32::MAX as usize - 1) as u32 {
        if level.is_empty() {
            break;
        }
        next.clear();
        for (n, &(x, y)) in level.iter().enumerate() {
            // The pixels of a level lie scattered over the plane; those
            // `AHEAD` further on have their neighbourhood fetched.
            const AHEAD: usize = 16;
            if let Some(&(ax, ay)) = level.get(n + AHEAD) {
                let j = ay * w + ax;
                super::cv::prefetch(&t[j]);
                if ay > 0 {
                    super::cv::prefetch(&t[j - w]);
                }
                if ay + 1 < h {
                    super::cv::prefetch(&t[j + w]);
                }
            }
            let i = y * w + x;
            let l = t[i];
            if x > 0 && y > 0 && x + 1 < w && y + 1 < h {
                for (k, &s) in step.iter().enumerate() {
                    let j = i.wrapping_add_signed(s);
                    if t[j] == 0 {
                        reached(j, d);
                        t[j] = l;
                        next.push(((x as i64 + OFFS[k].0) as usize, (y as i64 + OFFS[k].1) as usize));
                    }
                }
            } else {
                for (dx, dy) in OFFS {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if t[j] == 0 {
                        reached(j, d);
                        t[j] = l;
                        next.push((nx as usize, ny as usize));
                    }
                }
            }
        }
        std::mem::swap(&mut level, &mut next);
    }
}

/// Split segments where they turn back close to a soma. Two neurites that
/// leave a soma at a narrow angle fuse into one ridge near it, and the
/// thinned trace runs out along one, turns a few pixels off the soma and
/// runs back along the other without touching the soma. Where a segment
/// comes within `near` (labels grown from the somata, with their step
/// distance) and turns there by more than 90 degrees (over `k` points each
/// way), the closest point becomes a node on that soma. A neurite passing
/// by goes straight on and is left alone. A junction node within `near`
/// through which no two segments continue each other within `straight_deg`
/// (the fork's apex, when thinning left one) joins the soma the same way.
pub fn split_hairpins(g: &mut Graph, lab: &[u32], dist: &[u32], w: usize, k: usize, straight_deg: f64) {
    let k = k.max(2);
    let mut out = Vec::with_capacity(g.edges.len());
    for e in std::mem::take(&mut g.edges) {
        let mut rest = e;
        loop {
            let n = rest.pts.len();
            let at = |p: [f32; 2]| (p[1] as usize) * w + p[0] as usize;
            let mut best: Option<(u32, usize)> = None;
            let mut i = k;
            while i + k < n {
                let q = at(rest.pts[i]);
                let l = lab[q];
                if l == 0 {
                    i += 1;
                    continue;
                }
                // The run of points near soma `l`: its closest point.
                let mut j = i;
                let mut arg = i;
                while j + k < n && lab[at(rest.pts[j])] == l {
                    if dist[at(rest.pts[j])] < dist[at(rest.pts[arg])] {
                        arg = j;
                    }
                    j += 1;
                }
                let p = rest.pts[arg];
                let d1 = unit([rest.pts[arg - k][0] - p[0], rest.pts[arg - k][1] - p[1]]);
                let d2 = unit([rest.pts[arg + k][0] - p[0], rest.pts[arg + k][1] - p[1]]);
                let ends_there = [rest.a, rest.b].iter().any(|&v| g.nodes[v].soma == Some(l));
                if d1[0] * d2[0] + d1[1] * d2[1] > 0.0 && !ends_there {
                    best = Some((l, arg));
                    break;
                }
                i = j.max(i + 1);
            }
            let Some((l, i)) = best else {
                out.push(rest);
                break;
            };
            let v = g.nodes.len();
            g.nodes.push(Node { x: rest.pts[i][0], y: rest.pts[i][1], soma: Some(l) });
            out.push(Edge { a: rest.a, b: v, pts: rest.pts[..=i].to_vec() });
            rest = Edge { a: v, b: rest.b, pts: rest.pts[i..].to_vec() };
        }
    }
    g.edges = out;
    // A fork whose apex the thinning made a junction node, not a turn
    // inside a segment: the same reading, unless a neurite runs straight
    // through it (a crossing beside the soma).
    let cos_max = straight_deg.to_radians().cos() as f32;
    let mut inc: Vec<Vec<(usize, bool)>> = vec![Vec::new(); g.nodes.len()];
    for (i, e) in g.edges.iter().enumerate() {
        inc[e.a].push((i, true));
        inc[e.b].push((i, false));
    }
    for v in 0..g.nodes.len() {
        let nd = &g.nodes[v];
        if nd.soma.is_some() || inc[v].len() < 2 {
            continue;
        }
        let l = lab[(nd.y as usize) * w + nd.x as usize];
        if l == 0 {
            continue;
        }
        let dirs: Vec<[f32; 2]> = inc[v].iter().map(|&(e, fa)| out_dir(&g.edges[e], fa, k)).collect();
        let through = (0..dirs.len()).any(|i| (i + 1..dirs.len()).any(|j| -(dirs[i][0] * dirs[j][0] + dirs[i][1] * dirs[j][1]) >= cos_max));
        if !through {
            g.nodes[v].soma = Some(l);
        }
    }
}

/// Shallow crossings. Two neurites that cross at a small angle run as one
/// ridge over a stretch several widths long, so the skeleton shows two
/// forks joined by a shared segment. Where a segment no longer than
/// `max_px` joins two junctions of degree three, and at each end the two
/// other segments leave within 60 degrees of straight away from it (a fork
/// opening outwards at both ends), the two junctions become one crossing
/// and the shared segment is dropped; the pairing in `connections` then
/// matches the four arms straightest first.
pub fn merge_forks(g: &mut Graph, max_px: f32, k: usize) {
    let n = g.nodes.len();
    let mut inc: Vec<Vec<(usize, bool)>> = vec![Vec::new(); n];
    for (i, e) in g.edges.iter().enumerate() {
        inc[e.a].push((i, true));
        inc[e.b].push((i, false));
    }
    let fork = |v: usize, e: usize, fa: bool| -> bool {
        if g.nodes[v].soma.is_some() || inc[v].len() != 3 {
            return false;
        }
        let u = out_dir(&g.edges[e], fa, k);
        inc[v].iter().filter(|&&(e2, _)| e2 != e).all(|&(e2, fa2)| {
            let d = out_dir(&g.edges[e2], fa2, k);
            d[0] * u[0] + d[1] * u[1] < -0.5
        })
    };
    let mut drop = vec![false; g.edges.len()];
    let mut into: Vec<usize> = (0..n).collect();
    let mut touched = vec![false; n];
    for (i, e) in g.edges.iter().enumerate() {
        if e.a == e.b || touched[e.a] || touched[e.b] || polyline_len(&e.pts) > max_px {
            continue;
        }
        if fork(e.a, i, true) && fork(e.b, i, false) {
            drop[i] = true;
            into[e.b] = e.a;
            touched[e.a] = true;
            touched[e.b] = true;
        }
    }
    for (i, e) in g.edges.iter_mut().enumerate() {
        if !drop[i] {
            e.a = into[e.a];
            e.b = into[e.b];
        }
    }
    for v in 0..n {
        if into[v] != v {
            let (a, b) = (g.nodes[into[v]].clone(), g.nodes[v].clone());
            g.nodes[into[v]].x = 0.5 * (a.x + b.x);
            g.nodes[into[v]].y = 0.5 * (a.y + b.y);
        }
    }
    let mut keep = drop.iter().map(|d| !d);
    g.edges.retain(|_| keep.next().unwrap_or(true));
}

/// Somata that neurites run straight through are crossings. Where two
/// neurites cross, blur makes a bright blob that can pass for a small soma;
/// but neurites start at a soma and do not pass over it. For each label
/// flagged in `small` (1-based; somata found only by their extent or
/// narrower than the smallest soma) whose
/// segments pair up into straight continuations (within `straight_deg`;
/// one arm may stay unpaired), its soma nodes become one junction at
/// `centre`. Returns the labels so dissolved, ascending.
pub fn dissolve_crossed_somata(g: &mut Graph, small: &[bool], centre: &[[f32; 2]], straight_deg: f64, k: usize) -> Vec<u32> {
    let cos_max = straight_deg.to_radians().cos() as f32;
    let mut ends: std::collections::BTreeMap<u32, Vec<(usize, bool)>> = Default::default();
    for (i, e) in g.edges.iter().enumerate() {
        for (v, fa) in [(e.a, true), (e.b, false)] {
            if let Some(l) = g.nodes[v].soma {
                if small.get(l as usize).copied().unwrap_or(false) {
                    ends.entry(l).or_default().push((i, fa));
                }
            }
        }
    }
    let mut out = Vec::new();
    for (l, ends) in ends {
        if ends.len() < 2 {
            continue;
        }
        let dirs: Vec<[f32; 2]> = ends.iter().map(|&(e, fa)| out_dir(&g.edges[e], fa, k)).collect();
        let mut cand = Vec::new();
        for i in 0..dirs.len() {
            for j in i + 1..dirs.len() {
                let through = -(dirs[i][0] * dirs[j][0] + dirs[i][1] * dirs[j][1]);
                if through >= cos_max {
                    cand.push((through, i, j));
                }
            }
        }
        cand.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut paired = vec![false; dirs.len()];
        for (_, i, j) in cand {
            if !paired[i] && !paired[j] {
                paired[i] = true;
                paired[j] = true;
            }
        }
        // One arm may be missing: where a neurite enters the blob at a
        // shallow angle it fuses with it and leaves no trace of its own.
        if paired.iter().filter(|&&p| !p).count() > 1 {
            continue;
        }
        let v = g.nodes.len();
        let c = centre[l as usize];
        g.nodes.push(Node { x: c[0], y: c[1], soma: None });
        for (e, fa) in ends {
            let ed = &mut g.edges[e];
            if fa {
                ed.a = v;
            } else {
                ed.b = v;
            }
        }
        out.push(l);
    }
    out
}

/// Build the graph from a one-pixel skeleton (border pixels must be 0) and the
/// soma territory. Skeleton inside a territory is dropped; skeleton pixels
/// next to one become soma nodes. Junction clusters joined by a segment
/// shorter than `merge_px` are merged, so a shallow crossing (two junctions
/// a few pixels apart) reads as one crossing.
pub fn build(sk_in: &[u8], w: usize, h: usize, terr: &[u32], merge_px: f32, straight_deg: f64, k: usize) -> Graph {
    let mut sk = sk_in.to_vec();
    // The skeleton's pixels outside the territory, in index order: the
    // passes below visit only these (a skeleton is a percent or two of the
    // image), in the order a scan of the whole plane would meet them.
    let mut pix = super::cv::nonzero_indices(&sk_in[..w * h]);
    pix.retain(|&i| {
        let keep = terr[i] == 0;
        if !keep {
            sk[i] = 0;
        }
        keep
    });
    let inside = |x: i64, y: i64| x > 0 && y > 0 && x < w as i64 - 1 && y < h as i64 - 1;
    let mut attached = vec![0u32; w * h];
    let mut is_node = vec![false; w * h];
    for &i in &pix {
        let (x, y) = (i % w, i / w);
        if !inside(x as i64, y as i64) {
            continue;
        }
        for (dx, dy) in OFFS {
            let j = ((y as i64 + dy) as usize) * w + (x as i64 + dx) as usize;
            if terr[j] != 0 {
                attached[i] = terr[j];
                break;
            }
        }
        is_node[i] = attached[i] != 0 || crossing(&sk, w, x, y) != 2;
    }
    // Node clusters.
    // Cluster ids in 32 bits (fewer than the pixels, which the loader
    // keeps far below 2^32): half the plane of a usize per pixel.
    let mut cluster = vec![u32::MAX; w * h];
    let mut nodes: Vec<Node> = Vec::new();
    for &i in &pix {
        if !is_node[i] || cluster[i] != u32::MAX {
            continue;
        }
        let id = nodes.len();
        let (mut sx, mut sy, mut n) = (0f64, 0f64, 0f64);
        let mut soma = None;
        let mut q = vec![i];
        cluster[i] = id as u32;
        while let Some(p) = q.pop() {
            let (x, y) = (p % w, p / w);
            sx += x as f64 + 0.5;
            sy += y as f64 + 0.5;
            n += 1.0;
            if attached[p] != 0 && soma.is_none() {
                soma = Some(attached[p]);
            }
            for (dx, dy) in OFFS {
                let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                if !inside(nx, ny) {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                if is_node[j] && cluster[j] == u32::MAX {
                    cluster[j] = id as u32;
                    q.push(j);
                }
            }
        }
        nodes.push(Node { x: (sx / n) as f32, y: (sy / n) as f32, soma });
    }
    // Trace segments from every node pixel.
    let mut used = vec![false; w * h];
    let mut edges = Vec::new();
    let pt = |p: usize| [(p % w) as f32 + 0.5, (p / w) as f32 + 0.5];
    for &s in &pix {
        if !is_node[s] {
            continue;
        }
        let (sx, sy) = (s % w, s / w);
        for (dx, dy) in OFFS {
            let (nx, ny) = (sx as i64 + dx, sy as i64 + dy);
            if !inside(nx, ny) {
                continue;
            }
            let first = ny as usize * w + nx as usize;
            if sk[first] == 0 || is_node[first] || used[first] {
                continue;
            }
            let mut path = vec![s, first];
            used[first] = true;
            let mut prev = s;
            let mut cur = first;
            let end;
            loop {
                let (cx, cy) = (cur % w, cur / w);
                let mut node_next = None;
                let mut line_next = None;
                for (k, (dx, dy)) in OFFS.iter().enumerate() {
                    let (nx, ny) = (cx as i64 + dx, cy as i64 + dy);
                    if !inside(nx, ny) {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if sk[j] == 0 || j == prev {
                        continue;
                    }
                    if is_node[j] {
                        if cluster[j] != cluster[s] || path.len() > 3 {
                            node_next.get_or_insert(j);
                        }
                    } else if !used[j] {
                        // Prefer 4-neighbours (even offsets) so diagonal
                        // shortcuts do not skip a staircase pixel.
                        match line_next {
                            None => line_next = Some((k % 2, j)),
                            Some((odd, _)) if odd == 1 && k % 2 == 0 => line_next = Some((0, j)),
                            _ => {}
                        }
                    }
                }
                if let Some(j) = node_next {
                    path.push(j);
                    end = cluster[j] as usize;
                    break;
                }
                if let Some((_, j)) = line_next {
                    used[j] = true;
                    prev = cur;
                    cur = j;
                    path.push(j);
                    continue;
                }
                // A dead end without an end pixel (a broken staircase): make it a node.
                let id = nodes.len();
                let p = pt(cur);
                nodes.push(Node { x: p[0], y: p[1], soma: None });
                end = id;
                break;
            }
            edges.push(Edge { a: cluster[s] as usize, b: end, pts: path.iter().map(|&p| pt(p)).collect() });
        }
    }
    merge_short(Graph { nodes, edges }, merge_px, straight_deg, k)
}

/// Close gaps at free ends. The ridge filter fades where a neurite widens
/// into its soma (the Hessian there is blob-like) and where a neurite dims,
/// so traces stop short of their soma or break in two. A free end whose
/// forward cone (+-20 degrees) meets a soma within `soma_gap_px` joins it; two
/// free ends within `gap_px` that face each other (each within 30 degrees
/// of the line joining them) are joined by a straight segment.
pub fn bridge_ends(g: &mut Graph, labels: &[u32], w: usize, h: usize, soma_gap_px: f32, gap_px: f32, k: usize) {
    let mut degree = vec![0usize; g.nodes.len()];
    let mut end_edge = vec![(usize::MAX, false); g.nodes.len()];
    for (i, e) in g.edges.iter().enumerate() {
        degree[e.a] += 1;
        degree[e.b] += 1;
        end_edge[e.a] = (i, true);
        end_edge[e.b] = (i, false);
    }
    let free: Vec<usize> = (0..g.nodes.len()).filter(|&n| degree[n] == 1 && g.nodes[n].soma.is_none()).collect();
    let fwd: Vec<[f32; 2]> = free
        .iter()
        .map(|&n| {
            let (e, fa) = end_edge[n];
            let d = out_dir(&g.edges[e], fa, k);
            [-d[0], -d[1]]
        })
        .collect();
    // Somata first: a trace that points at a soma ends there.
    let steps = soma_gap_px.ceil() as usize;
    for (fi, &n) in free.iter().enumerate() {
        let (x0, y0) = (g.nodes[n].x, g.nodes[n].y);
        'rays: for t in 1..=steps {
            for rot in [0.0f32, 0.175, -0.175, 0.35, -0.35] {
                let (c, s) = (rot.cos(), rot.sin());
                let d = [fwd[fi][0] * c - fwd[fi][1] * s, fwd[fi][0] * s + fwd[fi][1] * c];
                let (x, y) = (x0 + d[0] * t as f32, y0 + d[1] * t as f32);
                if x < 0.0 || y < 0.0 || x >= w as f32 || y >= h as f32 {
                    continue;
                }
                let l = labels[y as usize * w + x as usize];
                if l != 0 {
                    g.nodes[n].soma = Some(l);
                    break 'rays;
                }
            }
        }
    }
    // Then end-to-end gaps, closest pairs first.
    let cos30 = 30f32.to_radians().cos();
    let mut cand = Vec::new();
    for i in 0..free.len() {
        for j in i + 1..free.len() {
            let (a, b) = (&g.nodes[free[i]], &g.nodes[free[j]]);
            if a.soma.is_some() || b.soma.is_some() {
                continue;
            }
            let v = [b.x - a.x, b.y - a.y];
            let d = (v[0] * v[0] + v[1] * v[1]).sqrt();
            if d > gap_px || d < 1e-3 {
                continue;
            }
            let u = [v[0] / d, v[1] / d];
            let ca = fwd[i][0] * u[0] + fwd[i][1] * u[1];
            let cb = -(fwd[j][0] * u[0] + fwd[j][1] * u[1]);
            if ca >= cos30 && cb >= cos30 {
                cand.push((d, free[i], free[j]));
            }
        }
    }
    cand.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let mut used = vec![false; g.nodes.len()];
    for (d, a, b) in cand {
        if used[a] || used[b] {
            continue;
        }
        used[a] = true;
        used[b] = true;
        let (pa, pb) = ([g.nodes[a].x, g.nodes[a].y], [g.nodes[b].x, g.nodes[b].y]);
        let n = d.ceil().max(1.0) as usize;
        let pts = (0..=n).map(|t| {
            let f = t as f32 / n as f32;
            [pa[0] + f * (pb[0] - pa[0]), pa[1] + f * (pb[1] - pa[1])]
        });
        g.edges.push(Edge { a, b, pts: pts.collect() });
    }
}

/// Merge nodes joined by edges shorter than `merge_px` (union-find), unless
/// both are soma nodes of different somata, and drop those edges.
///
/// A junction next to a soma joins the soma only when no two of its other
/// segments continue each other within `straight_deg`: two neurites that
/// leave a soma side by side fuse into one ridge for a few pixels and fork
/// there (the fork belongs to the soma), but a neurite that passes close by
/// a soma, crossing that soma's own neurite, runs straight through its
/// junction and must not end at the soma.
fn merge_short(g: Graph, merge_px: f32, straight_deg: f64, k: usize) -> Graph {
    let n = g.nodes.len();
    let cos_max = straight_deg.to_radians().cos() as f32;
    let mut inc: Vec<Vec<(usize, bool)>> = vec![Vec::new(); n];
    for (i, e) in g.edges.iter().enumerate() {
        inc[e.a].push((i, true));
        inc[e.b].push((i, false));
    }
    let mut passing: Vec<bool> = (0..n)
        .map(|v| {
            if g.nodes[v].soma.is_some() {
                return false;
            }
            // Segments that are short stubs to a soma do not count: they are the soma's side.
            let dirs: Vec<[f32; 2]> = inc[v]
                .iter()
                .filter(|&&(e, fa)| {
                    let ed = &g.edges[e];
                    let other = if fa { ed.b } else { ed.a };
                    !(g.nodes[other].soma.is_some() && polyline_len(&ed.pts) < merge_px)
                })
                .map(|&(e, fa)| out_dir(&g.edges[e], fa, k))
                .collect();
            (0..dirs.len()).any(|i| (i + 1..dirs.len()).any(|j| -(dirs[i][0] * dirs[j][0] + dirs[i][1] * dirs[j][1]) >= cos_max))
        })
        .collect();
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    let mut soma: Vec<Option<u32>> = g.nodes.iter().map(|n| n.soma).collect();
    let mut keep = Vec::new();
    for e in g.edges {
        let len = polyline_len(&e.pts);
        let (ra, rb) = (find(&mut parent, e.a), find(&mut parent, e.b));
        let conflict = match (soma[ra], soma[rb]) {
            (Some(x), Some(y)) => x != y,
            (Some(_), None) => passing[rb],
            (None, Some(_)) => passing[ra],
            (None, None) => false,
        };
        if len < merge_px && ra != rb && !conflict {
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            parent[hi] = lo;
            soma[lo] = soma[lo].or(soma[hi]);
            passing[lo] = passing[lo] || passing[hi];
        } else if len >= merge_px || ra != rb {
            keep.push(e);
        }
    }
    // Renumber roots.
    let mut idx = vec![usize::MAX; n];
    let mut nodes = Vec::new();
    let mut acc: Vec<(f64, f64, f64)> = Vec::new();
    for i in 0..n {
        let r = find(&mut parent, i);
        if idx[r] == usize::MAX {
            idx[r] = nodes.len();
            nodes.push(Node { x: 0.0, y: 0.0, soma: soma[r] });
            acc.push((0.0, 0.0, 0.0));
        }
        let k = idx[r];
        acc[k].0 += g.nodes[i].x as f64;
        acc[k].1 += g.nodes[i].y as f64;
        acc[k].2 += 1.0;
    }
    for (k, nd) in nodes.iter_mut().enumerate() {
        nd.x = (acc[k].0 / acc[k].2) as f32;
        nd.y = (acc[k].1 / acc[k].2) as f32;
    }
    let edges = keep
        .into_iter()
        .map(|e| Edge { a: idx[find(&mut parent, e.a)], b: idx[find(&mut parent, e.b)], pts: e.pts })
        .filter(|e| e.a != e.b || e.pts.len() > 8)
        .collect();
    Graph { nodes, edges }
}

pub fn polyline_len(p: &[[f32; 2]]) -> f32 {
    p.windows(2).map(|s| ((s[1][0] - s[0][0]).powi(2) + (s[1][1] - s[0][1]).powi(2)).sqrt()).sum()
}

/// Chords of about `k` points along a pixel path: the pixel staircase is
/// smoothed out, so lengths and angles are not biased by 8-connectivity.
pub fn chords(p: &[[f32; 2]], k: usize) -> Vec<([f32; 2], [f32; 2])> {
    let k = k.max(1);
    let mut out = Vec::new();
    if p.len() < 2 {
        return out;
    }
    let mut i = 0;
    while i + 1 < p.len() {
        let j = (i + k).min(p.len() - 1);
        out.push((p[i], p[j]));
        i = j;
    }
    out
}

/// Total length of the graph in pixels, measured over chords.
pub fn total_length(g: &Graph, k: usize) -> f64 {
    g.edges
        .iter()
        .flat_map(|e| chords(&e.pts, k))
        .map(|(a, b)| (((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)) as f64).sqrt())
        .sum()
}

/// Length-weighted `<cos 2(theta - axis)>` and the fraction of length within
/// 10 degrees of the axis, over straight pieces `(a, b)`; None without length.
pub fn alignment(pieces: impl Iterator<Item = ([f64; 2], [f64; 2])>, axis_deg: f64) -> Option<(f64, f64)> {
    let ax = axis_deg.to_radians();
    let (mut sw, mut sc, mut sn) = (0.0, 0.0, 0.0);
    for (a, b) in pieces {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l = (dx * dx + dy * dy).sqrt();
        if l <= 0.0 {
            continue;
        }
        let d = dy.atan2(dx) - ax;
        sw += l;
        sc += l * (2.0 * d).cos();
        // Axial difference folded into [0, 90] degrees.
        let mut deg = d.to_degrees().rem_euclid(180.0);
        if deg > 90.0 {
            deg = 180.0 - deg;
        }
        if deg <= 10.0 {
            sn += l;
        }
    }
    (sw > 0.0).then(|| (sc / sw, sn / sw))
}

fn unit(v: [f32; 2]) -> [f32; 2] {
    let l = (v[0] * v[0] + v[1] * v[1]).sqrt().max(1e-6);
    [v[0] / l, v[1] / l]
}

/// Direction of travel when leaving node `from` along edge `e` (over `k` points).
fn out_dir(e: &Edge, from_a: bool, k: usize) -> [f32; 2] {
    let n = e.pts.len();
    let k = k.min(n - 1).max(1);
    if from_a {
        unit([e.pts[k][0] - e.pts[0][0], e.pts[k][1] - e.pts[0][1]])
    } else {
        unit([e.pts[n - 1 - k][0] - e.pts[n - 1][0], e.pts[n - 1 - k][1] - e.pts[n - 1][1]])
    }
}

/// Soma pairs (labels, low first) joined through the graph.
///
/// At every junction the incident segments are first paired into
/// through-paths, straightest pair first, when they continue each other
/// within `straight_deg` (a crossing gives two pairs, a smooth branch one).
/// A front leaves every soma along each of its segments; arriving at a
/// junction on a paired segment it continues only into the partner, so a
/// path that runs on past a crossing pairs its own two ends and nothing it
/// merely crosses. On an unpaired segment (a neurite ending on the side of
/// another, a side branch) it stops, unless `side_branches`, when it
/// continues into all the others: the image does not show which soma owns
/// the neurite it ends on, so both ends would be paired. Fronts stop at somata.
pub fn connections(g: &Graph, straight_deg: f64, k: usize, side_branches: bool) -> Vec<(u32, u32)> {
    let cos_max = (straight_deg.to_radians().cos()) as f32;
    // Incidence: for each node, (edge, leaving from end a?).
    let mut inc: Vec<Vec<(usize, bool)>> = vec![Vec::new(); g.nodes.len()];
    for (i, e) in g.edges.iter().enumerate() {
        inc[e.a].push((i, true));
        inc[e.b].push((i, false));
    }
    // partner[node][slot] = slot of the through-path partner.
    let mut partner: Vec<Vec<Option<usize>>> = Vec::with_capacity(g.nodes.len());
    for ends in &inc {
        let dirs: Vec<[f32; 2]> = ends.iter().map(|&(e, fa)| out_dir(&g.edges[e], fa, k)).collect();
        let mut cand = Vec::new();
        for i in 0..ends.len() {
            for j in i + 1..ends.len() {
                let through = -(dirs[i][0] * dirs[j][0] + dirs[i][1] * dirs[j][1]);
                if through >= cos_max {
                    cand.push((through, i, j));
                }
            }
        }
        cand.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut p = vec![None; ends.len()];
        for (_, i, j) in cand {
            if p[i].is_none() && p[j].is_none() {
                p[i] = Some(j);
                p[j] = Some(i);
            }
        }
        partner.push(p);
    }
    let mut pairs = BTreeSet::new();
    let mut seen: HashSet<(usize, bool, u32)> = HashSet::new();
    let mut q: VecDeque<(usize, bool, u32)> = VecDeque::new();
    for (n, node) in g.nodes.iter().enumerate() {
        if let Some(l) = node.soma {
            for &(e, fa) in &inc[n] {
                if seen.insert((e, fa, l)) {
                    q.push_back((e, fa, l));
                }
            }
        }
    }
    while let Some((e, fa, l)) = q.pop_front() {
        let edge = &g.edges[e];
        let far = if fa { edge.b } else { edge.a };
        if let Some(m) = g.nodes[far].soma {
            if m != l {
                pairs.insert((l.min(m), l.max(m)));
            }
            continue;
        }
        // The slot by which the front arrives at `far`.
        let Some(slot) = inc[far].iter().position(|&(e2, fa2)| e2 == e && fa2 != fa) else { continue };
        let next: Vec<usize> = match partner[far][slot] {
            Some(p) => vec![p],
            None if side_branches => (0..inc[far].len()).filter(|&i| i != slot).collect(),
            None => Vec::new(),
        };
        for i in next {
            let (e2, fa2) = inc[far][i];
            if seen.insert((e2, fa2, l)) {
                q.push_back((e2, fa2, l));
            }
        }
    }
    pairs.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn draw(m: &mut [u8], w: usize, a: (i64, i64), b: (i64, i64)) {
        let n = (b.0 - a.0).abs().max((b.1 - a.1).abs());
        for k in 0..=n {
            let x = a.0 + (b.0 - a.0) * k / n.max(1);
            let y = a.1 + (b.1 - a.1) * k / n.max(1);
            m[y as usize * w + x as usize] = 1;
        }
    }

    fn soma(l: &mut [u32], w: usize, c: (i64, i64), r: i64, id: u32) {
        for y in c.1 - r..=c.1 + r {
            for x in c.0 - r..=c.0 + r {
                if (x - c.0).pow(2) + (y - c.1).pow(2) <= r * r {
                    l[y as usize * w + x as usize] = id;
                }
            }
        }
    }

    #[test]
    fn crossing_does_not_pair_the_crossed() {
        // A-B horizontal, C-D vertical, crossing in the middle; plus a
        // neurite from E that ends at the crossing's junction-free middle of A-B? no: E is alone.
        let (w, h) = (200, 200);
        let mut sk = vec![0u8; w * h];
        let mut lab = vec![0u32; w * h];
        soma(&mut lab, w, (20, 100), 6, 1);
        soma(&mut lab, w, (180, 100), 6, 2);
        soma(&mut lab, w, (100, 20), 6, 3);
        soma(&mut lab, w, (100, 180), 6, 4);
        soma(&mut lab, w, (40, 160), 6, 5);
        draw(&mut sk, w, (27, 100), (173, 100));
        draw(&mut sk, w, (100, 27), (100, 173));
        // A dangling neurite from soma 5 that ends free.
        draw(&mut sk, w, (46, 155), (70, 140));
        let t = territory(&lab, w, h, 2);
        let g = build(&sk, w, h, &t, 4.0, 45.0, 6);
        let c = connections(&g, 45.0, 6, true);
        assert_eq!(c, vec![(1, 2), (3, 4)]);
        assert_eq!(connections(&g, 45.0, 6, false), vec![(1, 2), (3, 4)]);
        let len = total_length(&g, 6);
        assert!((len - (2.0 * 146.0 + 29.0)).abs() < 25.0, "{len}");
    }

    #[test]
    fn t_junction_pairs_with_both_ends() {
        let (w, h) = (200, 120);
        let mut sk = vec![0u8; w * h];
        let mut lab = vec![0u32; w * h];
        soma(&mut lab, w, (20, 30), 6, 1);
        soma(&mut lab, w, (180, 30), 6, 2);
        soma(&mut lab, w, (100, 100), 6, 3);
        draw(&mut sk, w, (27, 30), (173, 30));
        draw(&mut sk, w, (100, 31), (100, 93));
        let t = territory(&lab, w, h, 2);
        let g = build(&sk, w, h, &t, 4.0, 45.0, 6);
        let c = connections(&g, 45.0, 6, true);
        assert_eq!(c, vec![(1, 2), (1, 3), (2, 3)]);
        assert_eq!(connections(&g, 45.0, 6, false), vec![(1, 2)]);
    }

    /// The graph stages in pipeline order, as `segment` runs them.
    fn pairs(sk: &[u8], lab: &[u32], w: usize, h: usize) -> Vec<(u32, u32)> {
        let t = territory(lab, w, h, 2);
        let mut g = build(sk, w, h, &t, 6.0, 45.0, 6);
        merge_forks(&mut g, 30.0, 6);
        let (near, dist) = territory_dist(lab, w, h, 8);
        split_hairpins(&mut g, &near, &dist, w, 6, 45.0);
        bridge_ends(&mut g, &t, w, h, 8.0, 15.0, 6);
        connections(&g, 45.0, 6, false)
    }

    #[test]
    fn neurites_fused_beside_their_soma_are_both_its_own() {
        // Soma 1 sends neurites to 2 and 3 at a narrow angle; the traces fuse
        // into a hairpin 5 px off soma 1 that does not touch it.
        let (w, h) = (220, 160);
        let (mut sk, mut lab) = (vec![0u8; w * h], vec![0u32; w * h]);
        soma(&mut lab, w, (30, 80), 6, 1);
        soma(&mut lab, w, (126, 12), 6, 2);
        soma(&mut lab, w, (126, 148), 6, 3);
        draw(&mut sk, w, (41, 80), (120, 19));
        draw(&mut sk, w, (41, 80), (120, 141));
        assert_eq!(pairs(&sk, &lab, w, h), vec![(1, 2), (1, 3)]);
    }

    #[test]
    fn a_neurite_crossing_beside_a_soma_runs_past_it() {
        // 2-3 runs 5 px below soma 1; soma 1's own neurite crosses it to 4.
        let (w, h) = (220, 160);
        let (mut sk, mut lab) = (vec![0u8; w * h], vec![0u32; w * h]);
        soma(&mut lab, w, (110, 40), 6, 1);
        soma(&mut lab, w, (20, 51), 6, 2);
        soma(&mut lab, w, (200, 51), 6, 3);
        soma(&mut lab, w, (110, 150), 6, 4);
        draw(&mut sk, w, (27, 51), (193, 51));
        draw(&mut sk, w, (110, 47), (110, 143));
        assert_eq!(pairs(&sk, &lab, w, h), vec![(1, 4), (2, 3)]);
    }

    #[test]
    fn a_shallow_crossing_with_a_shared_ridge_pairs_straight_through() {
        // 1 -> 4 and 2 -> 3 cross at a small angle and share 20 px of ridge.
        let (w, h) = (260, 120);
        let (mut sk, mut lab) = (vec![0u8; w * h], vec![0u32; w * h]);
        soma(&mut lab, w, (15, 30), 6, 1);
        soma(&mut lab, w, (15, 90), 6, 2);
        soma(&mut lab, w, (245, 30), 6, 3);
        soma(&mut lab, w, (245, 90), 6, 4);
        draw(&mut sk, w, (22, 32), (120, 60));
        draw(&mut sk, w, (22, 88), (120, 60));
        draw(&mut sk, w, (120, 60), (140, 60));
        draw(&mut sk, w, (140, 60), (238, 32));
        draw(&mut sk, w, (140, 60), (238, 88));
        assert_eq!(pairs(&sk, &lab, w, h), vec![(1, 4), (2, 3)]);
    }

    #[test]
    fn a_small_blob_that_neurites_cross_is_a_junction() {
        // Lines 1-2 and 3-4 cross at a blob labelled 5; flagged small, it dissolves.
        let (w, h) = (200, 200);
        let (mut sk, mut lab) = (vec![0u8; w * h], vec![0u32; w * h]);
        soma(&mut lab, w, (20, 100), 6, 1);
        soma(&mut lab, w, (180, 100), 6, 2);
        soma(&mut lab, w, (100, 20), 6, 3);
        soma(&mut lab, w, (100, 180), 6, 4);
        soma(&mut lab, w, (100, 100), 3, 5);
        draw(&mut sk, w, (27, 100), (173, 100));
        draw(&mut sk, w, (100, 27), (100, 173));
        let t = territory(&lab, w, h, 2);
        let mut g = build(&sk, w, h, &t, 6.0, 45.0, 6);
        let c = [[0.0f32; 2], [20.5, 100.5], [180.5, 100.5], [100.5, 20.5], [100.5, 180.5], [100.5, 100.5]];
        let mut small = vec![false; 6];
        assert_eq!(dissolve_crossed_somata(&mut g.clone(), &small, &c, 45.0, 6), Vec::<u32>::new());
        assert_eq!(connections(&g, 45.0, 6, false), vec![(1, 5), (2, 5), (3, 5), (4, 5)]);
        small[5] = true;
        assert_eq!(dissolve_crossed_somata(&mut g, &small, &c, 45.0, 6), vec![5]);
        assert_eq!(connections(&g, 45.0, 6, false), vec![(1, 2), (3, 4)]);
    }

    #[test]
    fn alignment_of_known_pieces() {
        let p = vec![([0.0, 0.0], [10.0, 0.0]), ([0.0, 0.0], [0.0, 10.0])];
        let (s, f) = alignment(p.into_iter(), 0.0).unwrap();
        assert!(s.abs() < 1e-12 && (f - 0.5).abs() < 1e-12);
        let p = vec![([0.0, 0.0], [-10.0, -0.1])];
        let (s, f) = alignment(p.into_iter(), 180.0).unwrap();
        assert!(s > 0.99 && f == 1.0);
    }
}
