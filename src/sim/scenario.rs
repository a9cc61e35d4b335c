//! The paper's numerical experiments (its figures) as named scenarios, each
//! with variants, a culture builder and the summary figures it is judged by.
//! Geometry is given in lattice constants a0 and converted to um here.

use super::params::Params;
use crate::culture::{Activity, Background, Barrier, Culture, Soma, SomaKind, Source, Stripes};
use crate::error::{Error, Result};
use crate::network::{Fate, Network};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Map, Value};

/// A scenario: name, what it reproduces, its variants.
pub struct Scenario {
    pub name: &'static str,
    pub figure: &'static str,
    pub variants: &'static [&'static str],
}

/// All scenarios, in the paper's order.
pub const SCENARIOS: &[Scenario] = &[
    Scenario { name: "two-cell", figure: "figure 8: two normal cells 25 a0 apart wire efficiently", variants: &["default"] },
    Scenario { name: "two-cell-variance", figure: "figure 9: a normal cell wires to a variance cell; random walkers rarely do", variants: &["chemotaxis", "random-walk"] },
    Scenario { name: "barrier", figure: "figure 10: a barrier between the cells; communication lets walkers round it", variants: &["communication", "no-communication"] },
    Scenario { name: "saturated-medium", figure: "figure 13: attractant-saturated medium suppresses triggering and wiring", variants: &["saturated", "control"] },
    Scenario { name: "micro-pipette", figure: "figure 14: an attractant source does not steer walkers before L_c", variants: &["default"] },
    Scenario { name: "five-cell", figure: "figure 11: feeding rate sets how many corner cells the centre wires to", variants: &["low-feeding", "high-feeding"] },
    Scenario { name: "regulation-29", figure: "figure 12: feeding doubles after two connections; later neurites reach next-nearest neighbours", variants: &["default"] },
    Scenario { name: "stripes-two-cell", figure: "figure 15: stripes parallel or perpendicular to the line between two cells", variants: &["parallel", "perpendicular"] },
    Scenario { name: "stripes-80", figure: "figures 16-17: 80 cells on 200 x 200 a0 with stripe spacing 5 a0, 30 a0 or none", variants: &["spacing-5", "spacing-30", "none"] },
    Scenario { name: "histogram", figure: "figure 18: connection-length histograms for L_c from 1.25 to 50 a0 and random walkers", variants: &["lc-1.25", "lc-5", "lc-20", "lc-50", "random-walk"] },
    Scenario { name: "correlated-activity", figure: "figure 19: cells that fire with the centre are wired first", variants: &["default"] },
];

/// Look up a scenario by name.
pub fn find(name: &str) -> Result<&'static Scenario> {
    SCENARIOS.iter().find(|s| s.name == name).ok_or_else(|| {
        let names: Vec<&str> = SCENARIOS.iter().map(|s| s.name).collect();
        Error::Usage(format!("unknown scenario {name:?}; known: {}", names.join(", ")))
    })
}

fn soma(id: u32, x: f64, y: f64, a0: f64, kind: SomaKind) -> Soma {
    Soma { id, x_um: x * a0, y_um: y * a0, radius_um: 0.6 * a0, kind }
}

/// Uniform random positions in a `w` x `h` (a0) field, at least `min_sep` apart.
pub fn random_layout(n: usize, w: f64, h: f64, min_sep: f64, seed: u64) -> Vec<(f64, f64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5e1f_0001);
    let mut pts: Vec<(f64, f64)> = Vec::with_capacity(n);
    let mut tries = 0;
    while pts.len() < n && tries < 1_000_000 {
        tries += 1;
        let (x, y) = (rng.random_range(1.0..w - 1.0), rng.random_range(1.0..h - 1.0));
        if pts.iter().all(|&(a, b)| (a - x).hypot(b - y) >= min_sep) {
            pts.push((x, y));
        }
    }
    pts
}

/// Build the culture and parameters of `name`/`variant`; `seed` fixes random layouts.
pub fn setup(name: &str, variant: &str, seed: u64, base: &Params) -> Result<(Culture, Params)> {
    let sc = find(name)?;
    if !sc.variants.contains(&variant) {
        return Err(Error::Usage(format!("scenario {name} has no variant {variant:?}; variants: {}", sc.variants.join(", "))));
    }
    let mut p = *base;
    let a0 = p.a0_um;
    let n = SomaKind::Normal;
    let v = SomaKind::Variance;
    let two = |left: SomaKind| {
        let mut c = Culture::new(100.0 * a0, 60.0 * a0);
        c.somata = vec![soma(0, 37.5, 30.0, a0, left), soma(1, 62.5, 30.0, a0, n)];
        c
    };
    let c = match (name, variant) {
        ("two-cell", _) => {
            p.max_neurites = 3.0;
            two(n)
        }
        ("two-cell-variance", var) => {
            if var == "random-walk" {
                p.chemotaxis = 0.0;
            }
            two(v)
        }
        ("barrier", var) => {
            if var == "no-communication" {
                p.q_t = 0.0;
            }
            let mut c = two(v);
            // A wall across the line between the cells, 16 a0 long and 2 a0 thick.
            c.barriers.push(Barrier {
                polygon_um: vec![[49.0 * a0, 22.0 * a0], [51.0 * a0, 22.0 * a0], [51.0 * a0, 38.0 * a0], [49.0 * a0, 38.0 * a0]],
            });
            c
        }
        ("saturated-medium", var) => {
            let mut c = two(v);
            if var == "saturated" {
                // Artificially enriched: about a hundred times what answering
                // somata make near themselves (1-30 cu), so the uptake K A
                // keeps dE/dt positive for the whole growth (paper, section
                // 4.4 and figure 13) and saturates the receptors.
                c.background = Background { a: 2000.0 };
            }
            c
        }
        ("micro-pipette", _) => {
            p.max_neurites = 10.0;
            let mut c = Culture::new(100.0 * a0, 60.0 * a0);
            c.somata = vec![soma(0, 35.0, 30.0, a0, n)];
            c.sources.push(Source { x_um: 60.0 * a0, y_um: 30.0 * a0, agent: crate::culture::Agent::A, rate: 300.0 });
            c
        }
        ("five-cell", var) => {
            p.max_neurites = 10.0;
            // Corners 18 sqrt(2) = 25.5 a0 from the centre; L_c much smaller
            // than that (low feeding) or about half of it (high feeding).
            p.lc_um = if var == "low-feeding" { 1.5 * a0 } else { 12.7 * a0 };
            let mut c = Culture::new(80.0 * a0, 80.0 * a0);
            c.somata.push(soma(0, 40.0, 40.0, a0, n));
            for (k, (dx, dy)) in [(-18.0, -18.0), (18.0, -18.0), (-18.0, 18.0), (18.0, 18.0)].into_iter().enumerate() {
                c.somata.push(soma(k as u32 + 1, 40.0 + dx, 40.0 + dy, a0, v));
            }
            c
        }
        ("regulation-29", _) => {
            p.max_neurites = 5.0;
            // About half the inter-cell distance at first; doubled after two connections.
            p.lc_um = 11.0 * a0;
            p.regulation_after = 2.0;
            p.regulation_factor = 2.0;
            // Figure 12's schedule is the whole feeding rule: low, then doubled.
            p.feeding_decay = 0.0;
            let mut c = Culture::new(120.0 * a0, 120.0 * a0);
            let mut id = 0;
            let mut cells: Vec<(i32, i32)> = Vec::new();
            for j in -2..=2 {
                for i in -2..=2 {
                    cells.push((i, j));
                }
            }
            cells.extend([(3, 0), (-3, 0), (0, 3), (0, -3)]);
            for (i, j) in cells {
                let kind = if (i, j) == (0, 0) { n } else { v };
                c.somata.push(soma(id, 60.0 + 20.0 * i as f64, 60.0 + 20.0 * j as f64, a0, kind));
                id += 1;
            }
            c
        }
        ("stripes-two-cell", var) => {
            p.max_neurites = 3.0;
            // PLL everywhere, the stripes printed on it (paper, section 4.6:
            // walkers cross the surface between the stripes).
            let mut c = two(n);
            c.stripes = Some(Stripes {
                angle_deg: if var == "parallel" { 0.0 } else { 90.0 },
                period_um: 6.0 * a0,
                width_um: a0,
                // Parallel: a stripe runs through both somata. Perpendicular:
                // one runs through the left soma; the right one, 25 a0 away
                // (no multiple of the period), sits between two stripes.
                phase_um: if var == "parallel" { 29.5 * a0 } else { -38.0 * a0 },
            });
            c
        }
        ("stripes-80", var) => {
            let mut c = Culture::new(200.0 * a0, 200.0 * a0);
            for (k, (x, y)) in random_layout(80, 200.0, 200.0, 4.0, seed).into_iter().enumerate() {
                c.somata.push(soma(k as u32, x, y, a0, n));
            }
            let spacing = match var {
                "spacing-5" => Some(5.0),
                "spacing-30" => Some(30.0),
                _ => None,
            };
            // Stripes a0 wide (figure 15's comb): at a spacing of 5 a0 they
            // cover 20% of the surface, the low end of the paper's 33%-20%
            // (section 4.6).
            c.stripes = spacing.map(|s| Stripes { angle_deg: 0.0, period_um: s * a0, width_um: a0, phase_um: 0.0 });
            c
        }
        ("histogram", var) => {
            let lc = match var {
                "lc-1.25" => 1.25,
                "lc-5" => 5.0,
                "lc-20" => 20.0,
                "lc-50" => 50.0,
                _ => 5.0,
            };
            p.lc_um = lc * a0;
            if var == "random-walk" {
                p.chemotaxis = 0.0;
            }
            let mut c = Culture::new(200.0 * a0, 200.0 * a0);
            // 30 random cells on 200 x 200 a0: mean nearest-neighbour distance
            // about 21 a0 for the default layout (seed 1), the paper's "inter-cellular distance of about 20 a0".
            for (k, (x, y)) in random_layout(30, 200.0, 200.0, 5.0, seed).into_iter().enumerate() {
                c.somata.push(soma(k as u32, x, y, a0, n));
            }
            c
        }
        ("correlated-activity", _) => {
            p.max_neurites = 4.0;
            let mut c = Culture::new(80.0 * a0, 80.0 * a0);
            c.somata.push(soma(0, 40.0, 40.0, a0, n));
            // Eight variance cells on a circle, all at the same distance; those
            // at 0, 90, 180 and 270 degrees fire with the centre.
            for k in 0..8 {
                let th = k as f64 * std::f64::consts::PI / 4.0;
                c.somata.push(soma(k + 1, 40.0 + 20.0 * th.cos(), 40.0 + 20.0 * th.sin(), a0, v));
            }
            c.activity = Some(Activity { groups: vec![vec![0, 1, 3, 5, 7]] });
            c
        }
        _ => unreachable!("variant checked above"),
    };
    c.validate(std::path::Path::new(name))?;
    Ok((c, p))
}

/// Reference axis of a scenario's alignment: the stripe axis, or 0 degrees
/// (the axis the striped variants use) without stripes.
fn axis(net: &Network) -> f64 {
    net.culture.stripes.map(|s| s.angle_deg).unwrap_or(0.0)
}

/// Peaks of a length sample: local maxima of a Gaussian-smoothed histogram
/// (bin `bin`, smoothing 1.5 bins) that stand out by at least 25% of the highest.
pub fn length_peaks(lengths: &[f64], bin: f64) -> Vec<f64> {
    if lengths.is_empty() {
        return Vec::new();
    }
    let max = lengths.iter().cloned().fold(0.0, f64::max);
    let nb = (max / bin).ceil() as usize + 4;
    let mut h = vec![0.0f64; nb];
    for &l in lengths {
        h[((l / bin) as usize).min(nb - 1)] += 1.0;
    }
    let sigma = 1.5;
    let sm: Vec<f64> = (0..nb)
        .map(|i| {
            (0..nb)
                .map(|j| h[j] * (-((i as f64 - j as f64).powi(2)) / (2.0 * sigma * sigma)).exp())
                .sum()
        })
        .collect();
    let top = sm.iter().cloned().fold(0.0, f64::max);
    let mut peaks = Vec::new();
    for i in 0..nb {
        let left = if i > 0 { sm[i - 1] } else { 0.0 };
        let right = if i + 1 < nb { sm[i + 1] } else { 0.0 };
        if sm[i] > left && sm[i] >= right && sm[i] >= 0.25 * top {
            // Prominence: the deeper of the two valleys to the nearest higher ground.
            let lmin = sm[..i].iter().rev().take_while(|&&v| v <= sm[i]).cloned().fold(sm[i], f64::min);
            let rmin = sm[i + 1..].iter().take_while(|&&v| v <= sm[i]).cloned().fold(sm[i], f64::min);
            if sm[i] - lmin.max(rmin) >= 0.25 * top || peaks.is_empty() && sm[i] == top {
                peaks.push((i as f64 + 0.5) * bin);
            }
        }
    }
    peaks
}

/// Mean distance from each soma to its nearest neighbour, um.
pub fn mean_nn_distance(net: &Network) -> f64 {
    let s = &net.culture.somata;
    if s.len() < 2 {
        return f64::NAN;
    }
    let total: f64 = s
        .iter()
        .map(|a| {
            s.iter()
                .filter(|b| b.id != a.id)
                .map(|b| (a.x_um - b.x_um).hypot(a.y_um - b.y_um))
                .fold(f64::INFINITY, f64::min)
        })
        .sum();
    total / s.len() as f64
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Summary figures of one variant's network (means over replicates).
pub fn summarize(name: &str, net: &Network) -> Value {
    let reps = &net.replicates;
    let walkers: Vec<_> = reps.iter().flat_map(|r| r.walkers.iter()).collect();
    let nw = walkers.len().max(1) as f64;
    let frac = |f: Fate| walkers.iter().filter(|w| w.fate == f).count() as f64 / nw;
    let mut m = Map::new();
    m.insert("walkers".into(), json!(walkers.len()));
    m.insert("connected_fraction".into(), json!(frac(Fate::Connected)));
    m.insert("degenerated_fraction".into(), json!(frac(Fate::Degenerated)));
    m.insert("t_quanta_per_walker".into(), json!(walkers.iter().map(|w| w.t_quanta as f64).sum::<f64>() / nw));
    // A quantum before dE/dt < 0 would show as a first trigger short of L_c.
    let triggers: Vec<(f64, f64)> = walkers.iter().filter_map(|w| Some((w.first_trigger_length_um?, w.first_trigger_lc_um?))).collect();
    let excess = triggers.iter().map(|(l, lc)| l - lc).fold(f64::INFINITY, f64::min);
    m.insert("min_trigger_excess_um".into(), if triggers.is_empty() { Value::Null } else { json!(excess) });
    m.insert(
        "mean_first_trigger_length_um".into(),
        if triggers.is_empty() { Value::Null } else { json!(triggers.iter().map(|t| t.0).sum::<f64>() / triggers.len() as f64) },
    );
    let ax = axis(net);
    let al: Vec<f64> = reps
        .iter()
        .filter_map(|r| {
            // From where each neurite leaves its soma (see `engine::run`).
            let paths: Vec<Vec<[f64; 2]>> = r.walkers.iter().filter(|w| w.fate != Fate::Degenerated).map(|w| w.path_um.get(1..).unwrap_or_default().to_vec()).collect();
            super::alignment(&paths, ax)
        })
        .collect();
    m.insert("alignment".into(), if al.is_empty() { Value::Null } else { json!(al.iter().sum::<f64>() / al.len() as f64) });
    m.insert("connections_per_replicate".into(), json!(reps.iter().map(|r| r.connections.len()).sum::<usize>() as f64 / reps.len().max(1) as f64));
    let somata = &net.culture.somata;
    let pos = |id: u32| somata.iter().find(|s| s.id == id).map(|s| [s.x_um, s.y_um]).unwrap_or([0.0, 0.0]);
    let a0 = net.lattice.a0_um;
    match name {
        "five-cell" => {
            let deg: Vec<f64> = reps
                .iter()
                .map(|r| {
                    let mut t: Vec<u32> = r.connections.iter().filter(|c| c.from == 0).map(|c| c.to).collect();
                    t.sort_unstable();
                    t.dedup();
                    t.len() as f64
                })
                .collect();
            m.insert("center_degree".into(), json!(deg.iter().sum::<f64>() / deg.len().max(1) as f64));
        }
        "regulation-29" => {
            // The normal cell sits at the centre; NN at 20 a0, NNN at 20 sqrt(2) a0 and 40 a0.
            let centre = somata.iter().find(|s| s.kind == SomaKind::Normal).map(|s| (s.id, [s.x_um, s.y_um]));
            let (cid, cpos) = centre.unwrap_or((u32::MAX, [0.0, 0.0]));
            let ring = |to: u32| {
                let [x, y] = pos(to);
                let d = (x - cpos[0]).hypot(y - cpos[1]) / (20.0 * a0);
                if (d - 1.0).abs() < 0.1 {
                    1
                } else if (d - 2f64.sqrt()).abs() < 0.1 || (d - 2.0).abs() < 0.1 {
                    2
                } else {
                    3
                }
            };
            let (mut first, mut first_nn, mut later, mut later_nnn) = (0, 0, 0, 0);
            for r in reps {
                for (k, c) in r.connections.iter().filter(|c| c.from == cid).enumerate() {
                    if k < 2 {
                        first += 1;
                        first_nn += (ring(c.to) == 1) as usize;
                    } else {
                        later += 1;
                        later_nnn += (ring(c.to) == 2) as usize;
                    }
                }
            }
            m.insert("first_two_nn_fraction".into(), json!(first_nn as f64 / first.max(1) as f64));
            m.insert("later_nnn_fraction".into(), json!(later_nnn as f64 / later.max(1) as f64));
            m.insert("later_connections".into(), json!(later));
        }
        "micro-pipette" => {
            let (src, som) = match (net.culture.sources.first(), net.culture.somata.first()) {
                (Some(s), Some(c)) => ([s.x_um, s.y_um], [c.x_um, c.y_um]),
                _ => ([0.0, 0.0], [0.0, 0.0]),
            };
            let dir = {
                let (dx, dy) = (src[0] - som[0], src[1] - som[1]);
                let l = dx.hypot(dy).max(1e-12);
                [dx / l, dy / l]
            };
            let cosine = |h: [f64; 2]| {
                let l = h[0].hypot(h[1]);
                (l > 0.0).then(|| (h[0] * dir[0] + h[1] * dir[1]) / l)
            };
            let early: Vec<f64> = walkers.iter().filter_map(|w| cosine(w.heading_before_lc)).collect();
            let late: Vec<f64> = walkers.iter().filter_map(|w| cosine(w.heading_after_lc)).collect();
            let mean = |v: &[f64]| if v.is_empty() { Value::Null } else { json!(v.iter().sum::<f64>() / v.len() as f64) };
            m.insert("early_heading_cos".into(), mean(&early));
            m.insert("late_heading_cos".into(), mean(&late));
        }
        "histogram" => {
            let mut l = net.connection_lengths();
            l.sort_by(|a, b| a.total_cmp(b));
            m.insert("length_peaks_um".into(), json!(length_peaks(&l, a0 * 2.5)));
            m.insert("length_iqr_um".into(), json!(quantile(&l, 0.75) - quantile(&l, 0.25)));
            m.insert("length_median_um".into(), json!(quantile(&l, 0.5)));
            m.insert("inter_cell_distance_um".into(), json!(mean_nn_distance(net)));
        }
        "correlated-activity" => {
            let group: Vec<u32> = net.culture.activity.as_ref().and_then(|a| a.groups.first().cloned()).unwrap_or_default();
            let targets: Vec<u32> = net.culture.somata.iter().filter(|s| s.id != 0).map(|s| s.id).collect();
            let in_group = |id: u32| group.contains(&id);
            let firsts: Vec<u32> = reps.iter().filter_map(|r| r.connections.iter().find(|c| c.from == 0).map(|c| c.to)).collect();
            let co = firsts.iter().filter(|&&t| in_group(t)).count() as f64 / firsts.len().max(1) as f64;
            let chance = targets.iter().filter(|&&t| in_group(t)).count() as f64 / targets.len().max(1) as f64;
            m.insert("cofiring_first_fraction".into(), json!(co));
            m.insert("cofiring_chance".into(), json!(chance));
        }
        _ => {}
    }
    Value::Object(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_variant_builds_a_valid_culture() {
        let p = Params::default();
        for s in SCENARIOS {
            for v in s.variants {
                let (c, _) = setup(s.name, v, 1, &p).unwrap();
                assert!(!c.somata.is_empty(), "{}/{}", s.name, v);
            }
        }
        assert!(setup("nope", "x", 1, &p).is_err());
        assert!(setup("two-cell", "x", 1, &p).is_err());
    }

    #[test]
    fn peaks_of_known_mixtures() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let normal = |rng: &mut ChaCha8Rng, m: f64, s: f64| {
            let u: f64 = rng.random::<f64>().max(1e-12);
            let v: f64 = rng.random();
            m + s * (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
        };
        let one: Vec<f64> = (0..400).map(|_| normal(&mut rng, 200.0, 30.0)).collect();
        let p1 = length_peaks(&one, 25.0);
        assert_eq!(p1.len(), 1, "{p1:?}");
        assert!((p1[0] - 200.0).abs() < 30.0);
        let mut two: Vec<f64> = (0..300).map(|_| normal(&mut rng, 200.0, 30.0)).collect();
        two.extend((0..200).map(|_| normal(&mut rng, 550.0, 40.0)));
        let p2 = length_peaks(&two, 25.0);
        assert_eq!(p2.len(), 2, "{p2:?}");
    }
}
