//! Scoring detections against truth: one-to-one matching of points within a
//! distance by the Hungarian method (per connected group of candidate pairs,
//! so large fields stay fast), F1 of somata and of connections.

use serde::Serialize;

/// Counts and rates of a matching.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct F1 {
    pub tp: usize,
    pub fp: usize,
    #[serde(rename = "fn")]
    pub fn_: usize,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

impl F1 {
    pub fn from_counts(tp: usize, n_det: usize, n_truth: usize) -> F1 {
        let fp = n_det - tp;
        let fn_ = n_truth - tp;
        let precision = if n_det > 0 { tp as f64 / n_det as f64 } else { 1.0 };
        let recall = if n_truth > 0 { tp as f64 / n_truth as f64 } else { 1.0 };
        let f1 = if n_det + n_truth == 0 { 1.0 } else { 2.0 * tp as f64 / (n_det + n_truth) as f64 };
        F1 { tp, fp, fn_, precision, recall, f1 }
    }
}

/// Minimum-cost assignment of rows to columns (rows <= cols), O(n^2 m).
/// Returns, for each row, its column.
pub fn hungarian(cost: &[Vec<f64>]) -> Vec<usize> {
    let n = cost.len();
    if n == 0 {
        return Vec::new();
    }
    let m = cost[0].len();
    assert!(n <= m, "hungarian: more rows than columns");
    let inf = f64::INFINITY;
    let (mut u, mut v) = (vec![0.0; n + 1], vec![0.0; m + 1]);
    let mut p = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![inf; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = inf;
            let mut j1 = 0;
            for j in 1..=m {
                if !used[j] {
                    let cur = cost[i0 - 1][j - 1] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![0usize; n];
    for j in 1..=m {
        if p[j] > 0 {
            out[p[j] - 1] = j - 1;
        }
    }
    out
}

/// Match detections to truth one-to-one within `max_d`, minimising total
/// distance. Returns the F1 and, per detection, its truth index.
pub fn match_points(truth: &[[f64; 2]], det: &[[f64; 2]], max_d: f64) -> (F1, Vec<Option<usize>>) {
    // Candidate pairs via a grid.
    let cell = max_d.max(1e-9);
    let key = |p: &[f64; 2]| ((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64);
    let mut grid: std::collections::BTreeMap<(i64, i64), Vec<usize>> = std::collections::BTreeMap::new();
    for (i, t) in truth.iter().enumerate() {
        grid.entry(key(t)).or_default().push(i);
    }
    let nt = truth.len();
    // Union-find over truth (0..nt) and detections (nt..).
    let mut parent: Vec<usize> = (0..nt + det.len()).collect();
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    let mut pairs = Vec::new();
    for (j, d) in det.iter().enumerate() {
        let (kx, ky) = key(d);
        for gy in ky - 1..=ky + 1 {
            for gx in kx - 1..=kx + 1 {
                if let Some(v) = grid.get(&(gx, gy)) {
                    for &i in v {
                        let dist = ((truth[i][0] - d[0]).powi(2) + (truth[i][1] - d[1]).powi(2)).sqrt();
                        if dist <= max_d {
                            pairs.push((i, j, dist));
                            let (a, b) = (find(&mut parent, i), find(&mut parent, nt + j));
                            parent[a.max(b)] = a.min(b);
                        }
                    }
                }
            }
        }
    }
    let mut groups: std::collections::BTreeMap<usize, (Vec<usize>, Vec<usize>)> = std::collections::BTreeMap::new();
    for &(i, j, _) in &pairs {
        let r = find(&mut parent, i);
        let g = groups.entry(r).or_default();
        if !g.0.contains(&i) {
            g.0.push(i);
        }
        if !g.1.contains(&j) {
            g.1.push(j);
        }
    }
    let mut assign = vec![None; det.len()];
    let big = 1.0e6 * max_d.max(1.0);
    let mut tp = 0;
    for (_, (ts, ds)) in groups {
        let cost_of = |i: usize, j: usize| {
            let d = ((truth[i][0] - det[j][0]).powi(2) + (truth[i][1] - det[j][1]).powi(2)).sqrt();
            if d <= max_d { d } else { big }
        };
        let rows_are_truth = ts.len() <= ds.len();
        let (rows, cols) = if rows_are_truth { (&ts, &ds) } else { (&ds, &ts) };
        let cost: Vec<Vec<f64>> = rows
            .iter()
            .map(|&r| cols.iter().map(|&c| if rows_are_truth { cost_of(r, c) } else { cost_of(c, r) }).collect())
            .collect();
        for (ri, ci) in hungarian(&cost).into_iter().enumerate() {
            if cost[ri][ci] <= max_d {
                let (t, d) = if rows_are_truth { (rows[ri], cols[ci]) } else { (cols[ci], rows[ri]) };
                assign[d] = Some(t);
                tp += 1;
            }
        }
    }
    (F1::from_counts(tp, det.len(), truth.len()), assign)
}

/// F1 of detected soma pairs against true pairs, detections translated to
/// truth indices by `assign` (pairs with an unmatched soma are false positives).
pub fn pair_f1(truth: &[(usize, usize)], det: &[(usize, usize)], assign: &[Option<usize>]) -> F1 {
    let norm = |a: usize, b: usize| (a.min(b), a.max(b));
    let t: std::collections::BTreeSet<_> = truth.iter().map(|&(a, b)| norm(a, b)).collect();
    let d: std::collections::BTreeSet<_> = det
        .iter()
        .filter_map(|&(a, b)| Some(norm(assign.get(a).copied().flatten()?, assign.get(b).copied().flatten()?)))
        .collect();
    let tp = d.intersection(&t).count();
    let n_det: std::collections::BTreeSet<_> = det.iter().map(|&(a, b)| norm(a, b)).collect();
    F1::from_counts(tp, n_det.len().max(tp), t.len())
}

/// Centroids (pixel-centre convention) of the instances in a label image.
pub fn label_centroids(labels: &[u32], w: usize) -> Vec<[f64; 2]> {
    let mut acc: std::collections::BTreeMap<u32, (f64, f64, f64)> = std::collections::BTreeMap::new();
    for (i, &l) in labels.iter().enumerate() {
        if l != 0 {
            let e = acc.entry(l).or_default();
            e.0 += (i % w) as f64 + 0.5;
            e.1 += (i / w) as f64 + 0.5;
            e.2 += 1.0;
        }
    }
    acc.values().map(|&(x, y, n)| [x / n, y / n]).collect()
}

/// Ground truth to score a segmentation against.
pub enum Truth {
    /// A `selfwire synth` truth file.
    Synth(Box<crate::synth::Truth>),
    /// A soma instance-label image (0 background), its pixel size assumed
    /// equal to the segmented image's.
    Labels { centroids_px: Vec<[f64; 2]>, size_px: [usize; 2] },
}

/// Scores of one segmentation.
#[derive(Debug, Clone, Serialize)]
pub struct Scores {
    pub somata: F1,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub connections: Option<F1>,
    /// True and detected stripes (null when absent).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stripes: Option<StripeScore>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alignment_error: Option<f64>,
}

/// What `segment --score` prints: the scores with the schema, the tool
/// version, the seed (segmentation draws none: null) and the inputs.
#[derive(Debug, Clone, Serialize)]
pub struct ScoreReport<'a> {
    /// `selfwire.segment-score/1`.
    pub schema: &'static str,
    pub version: &'static str,
    pub seed: Option<u64>,
    pub image: String,
    pub truth: String,
    #[serde(flatten)]
    pub scores: &'a Scores,
}

/// Schema of [`ScoreReport`].
pub const SCORE_SCHEMA: &str = "selfwire.segment-score/1";

#[derive(Debug, Clone, Serialize)]
pub struct StripeScore {
    pub truth: Option<crate::culture::Stripes>,
    pub detected: Option<crate::culture::Stripes>,
    pub period_rel_error: Option<f64>,
    pub angle_error_deg: Option<f64>,
}

/// Distance (um) within which a detected soma matches a true one.
pub const MATCH_UM: f64 = 6.0;

/// Axial angle difference in [0, 90] degrees.
pub fn axial_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(180.0);
    d.min(180.0 - d)
}

impl Truth {
    pub fn load(path: &std::path::Path) -> crate::Result<Truth> {
        let bytes = crate::io::read_bytes(path)?;
        if bytes.first() == Some(&b'{') {
            let t: crate::synth::Truth = crate::io::read_json(path)?;
            t.culture.validate(path)?;
            return Ok(Truth::Synth(Box::new(t)));
        }
        let (labels, w) = super::load::decode_labels(path, &bytes)?;
        let h = if w == 0 { 0 } else { labels.len() / w };
        Ok(Truth::Labels { centroids_px: label_centroids(&labels, w), size_px: [w, h] })
    }

    /// Refuse a truth that is not of the segmented image's field: a label
    /// image of another size in pixels, or a synth truth whose field, at the
    /// segmentation's `um_per_px`, is more than a pixel off the image's
    /// `w` x `h` (synth renders round(field / pixel size) pixels per edge).
    /// Scores against another field's truth would only measure the mismatch.
    /// `path` is the truth file, `image` the segmented one.
    pub fn check_size(&self, path: &std::path::Path, image: &std::path::Path, w: usize, h: usize, um_per_px: f64) -> crate::Result<()> {
        let msg = match self {
            Truth::Labels { size_px, .. } if *size_px != [w, h] => format!(
                "the label image is {} x {} px but {} is {w} x {h} px; labels must be the segmented image's size",
                size_px[0],
                size_px[1],
                image.display()
            ),
            Truth::Synth(t) => {
                let [fw, fh] = t.culture.size_um;
                let off = |field: f64, px: usize| (field / um_per_px - px as f64).abs() > 1.0;
                if !(off(fw, w) || off(fh, h)) {
                    return Ok(());
                }
                let num = crate::io::num;
                format!(
                    "the truth's field is {} x {} um ({} x {} px at {} um/px) but {} is {w} x {h} px; the truth must be of the segmented image's field",
                    num(fw),
                    num(fh),
                    (fw / um_per_px).round(),
                    (fh / um_per_px).round(),
                    num(um_per_px),
                    image.display()
                )
            }
            Truth::Labels { .. } => return Ok(()),
        };
        Err(crate::Error::Image { path: path.to_path_buf(), msg })
    }

    pub fn score(&self, c: &crate::culture::Culture) -> Scores {
        let det: Vec<[f64; 2]> = c.somata.iter().map(|s| [s.x_um, s.y_um]).collect();
        match self {
            Truth::Labels { centroids_px, .. } => {
                let um = c.provenance.as_ref().map_or(1.0, |p| p.um_per_px);
                let t: Vec<[f64; 2]> = centroids_px.iter().map(|p| [p[0] * um, p[1] * um]).collect();
                Scores { somata: match_points(&t, &det, MATCH_UM).0, connections: None, stripes: None, alignment_error: None }
            }
            Truth::Synth(t) => {
                let tc = &t.culture;
                let tp: Vec<[f64; 2]> = tc.somata.iter().map(|s| [s.x_um, s.y_um]).collect();
                let (somata, assign) = match_points(&tp, &det, MATCH_UM);
                let tidx = |id: u32| tc.somata.iter().position(|s| s.id == id);
                let didx = |id: u32| c.somata.iter().position(|s| s.id == id);
                // Truth of a simulated network also lists neurites ending on
                // another's; a segmentation that does not report those is
                // scored on the soma contacts.
                let all = c.observed.as_ref().is_some_and(|o| o.contacts == crate::culture::Contacts::All);
                let tpairs: Vec<(usize, usize)> = tc
                    .observed
                    .iter()
                    .flat_map(|o| o.connections.iter())
                    .filter(|k| all || k.contact != Some(crate::network::Contact::Neurite))
                    .filter_map(|k| Some((tidx(k.a)?, tidx(k.b)?)))
                    .collect();
                let dpairs: Vec<(usize, usize)> =
                    c.observed.iter().flat_map(|o| o.connections.iter()).filter_map(|k| Some((didx(k.a)?, didx(k.b)?))).collect();
                let connections = Some(pair_f1(&tpairs, &dpairs, &assign));
                let (ts, ds) = (tc.stripes, c.stripes);
                let stripes = Some(StripeScore {
                    truth: ts,
                    detected: ds,
                    period_rel_error: ts.zip(ds).map(|(a, b)| (b.period_um - a.period_um).abs() / a.period_um),
                    angle_error_deg: ts.zip(ds).map(|(a, b)| axial_diff(a.angle_deg, b.angle_deg)),
                });
                let al = |c: &crate::culture::Culture| c.observed.as_ref().and_then(|o| o.alignment).map(|a| a.order_parameter);
                let alignment_error = al(tc).zip(al(c)).map(|(a, b)| (a - b).abs());
                Scores { somata, connections, stripes, alignment_error }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_synth_truth_of_another_field_is_refused() {
        let t = Truth::Synth(Box::new(crate::synth::Truth {
            schema: crate::synth::TRUTH_SCHEMA.into(),
            version: String::new(),
            seed: 1,
            params: serde_json::Value::Null,
            culture: crate::culture::Culture::new(300.0, 200.0),
            neurites_um: vec![],
        }));
        let (p, img) = (std::path::Path::new("t.json"), std::path::Path::new("i.tif"));
        t.check_size(p, img, 300, 200, 1.0).unwrap();
        t.check_size(p, img, 600, 400, 0.5).unwrap();
        // Within a pixel: the render rounds the field to whole pixels.
        t.check_size(p, img, 461, 308, 0.65).unwrap();
        for (w, h, um) in [(200, 200, 1.0), (300, 200, 2.0), (300, 199, 0.99)] {
            let e = t.check_size(p, img, w, h, um).unwrap_err().to_string();
            assert!(e.starts_with("t.json: the truth's field is 300 x 200 um") && e.contains("i.tif"), "{e}");
        }
    }

    #[test]
    fn neurite_contacts_count_only_against_a_segmentation_that_reports_them() {
        use crate::culture::{Contacts, Culture, Soma, SomaKind};
        use crate::network::Contact;
        let mut c = Culture::new(400.0, 100.0);
        for (id, x) in [(0, 50.0), (1, 150.0), (2, 250.0)] {
            c.somata.push(Soma { id, x_um: x, y_um: 50.0, radius_um: 6.0, kind: SomaKind::Normal });
        }
        // Truth of a simulated network: 0-1 through a soma, 1-2 on a neurite.
        let scene = crate::synth::Scene {
            culture: c.clone(),
            neurites: vec![],
            connections: vec![(0, 1, Contact::Soma), (1, 2, Contact::Neurite)],
            contacts: Contacts::All,
        };
        let mut tc = c.clone();
        tc.observed = Some(crate::synth::observe(&scene, 25.0));
        let truth = Truth::Synth(Box::new(crate::synth::Truth {
            schema: String::new(),
            version: String::new(),
            seed: 0,
            params: serde_json::Value::Null,
            culture: tc,
            neurites_um: vec![],
        }));
        // A segmentation that found 0-1 only.
        let mut det = c.clone();
        let mut o = crate::synth::observe(&crate::synth::Scene { connections: vec![(0, 1, Contact::Soma)], contacts: Contacts::Soma, ..scene }, 25.0);
        let f = |d: &crate::culture::Culture| truth.score(d).connections.unwrap();
        det.observed = Some(o.clone());
        let soma = f(&det);
        assert_eq!((soma.tp, soma.fp, soma.fn_), (1, 0, 0));
        // Claiming to report neurite contacts too, it missed one.
        o.contacts = Contacts::All;
        det.observed = Some(o);
        let all = f(&det);
        assert_eq!((all.tp, all.fp, all.fn_), (1, 0, 1));
    }

    #[test]
    fn hungarian_matches_brute_force() {
        // Seeded pseudo-random 5x6 cost matrices against all permutations.
        let mut s = 12345u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
            (s >> 40) as f64 / (1u64 << 24) as f64
        };
        for _ in 0..20 {
            let c: Vec<Vec<f64>> = (0..5).map(|_| (0..6).map(|_| rnd()).collect()).collect();
            let a = hungarian(&c);
            let got: f64 = a.iter().enumerate().map(|(i, &j)| c[i][j]).sum();
            let mut best = f64::MAX;
            let mut perm: Vec<usize> = (0..6).collect();
            permute(&mut perm, 0, &mut |p| {
                best = best.min((0..5).map(|i| c[i][p[i]]).sum());
            });
            assert!((got - best).abs() < 1e-9, "{got} {best}");
        }
    }

    fn permute(p: &mut Vec<usize>, k: usize, f: &mut dyn FnMut(&[usize])) {
        if k == p.len() {
            f(p);
            return;
        }
        for i in k..p.len() {
            p.swap(k, i);
            permute(p, k + 1, f);
            p.swap(k, i);
        }
    }

    #[test]
    fn matching_is_one_to_one_within_distance() {
        let t = [[0.0, 0.0], [10.0, 0.0], [100.0, 100.0]];
        let d = [[1.0, 0.0], [2.0, 0.0], [10.5, 0.0], [50.0, 50.0]];
        let (f, a) = match_points(&t, &d, 6.0);
        assert_eq!((f.tp, f.fp, f.fn_), (2, 2, 1));
        assert_eq!(a[2], Some(1));
        let p = pair_f1(&[(0, 1)], &[(0, 2)], &a);
        assert_eq!(p.tp, 1);
    }
}
