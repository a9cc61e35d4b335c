//! Integration tests: compare (the real binary on hand-made and simulated networks).

use crate::common::{assert_bad_input, selfwire};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selfwire::culture::{Alignment, Histogram, Observed, ObservedConnection, Soma, SomaKind, Stripes};
use selfwire::network::{Connection, Contact, Fate, LatticeInfo, Replicate, WalkerRecord};
use selfwire::{Culture, Network};
use std::path::Path;

/// 60 random somata on a 1000 x 1000 um field with stripes every 60 um.
pub fn hand_culture() -> Culture {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut c = Culture::new(1000.0, 1000.0);
    for id in 0..60 {
        c.somata.push(Soma {
            id,
            x_um: rng.random_range(20.0..980.0),
            y_um: rng.random_range(20.0..980.0),
            radius_um: 6.0,
            kind: SomaKind::Normal,
        });
    }
    c.stripes = Some(Stripes { angle_deg: 0.0, period_um: 60.0, width_um: 20.0, phase_um: 0.0 });
    c
}

fn dist(c: &Culture, a: usize, b: usize) -> f64 {
    let (p, q) = (&c.somata[a], &c.somata[b]);
    ((p.x_um - q.x_um).powi(2) + (p.y_um - q.y_um).powi(2)).sqrt()
}

/// A hand-made network: each soma wires to one of its `reach` nearest
/// neighbours, so `reach` sets the length scale (a stand-in for L_c).
pub fn hand_network(c: &Culture, seed: u64, reach: usize, replicates: u64) -> Network {
    let n = c.somata.len();
    let reps = (0..replicates)
        .map(|k| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(k);
            let mut conns = Vec::new();
            let mut walkers = Vec::new();
            for i in 0..n {
                let mut near: Vec<usize> = (0..n).filter(|&j| j != i).collect();
                near.sort_by(|&a, &b| dist(c, i, a).total_cmp(&dist(c, i, b)));
                let j = near[rng.random_range(0..reach)];
                let (s, t) = (&c.somata[i], &c.somata[j]);
                walkers.push(WalkerRecord {
                    soma: s.id,
                    fate: Fate::Connected,
                    t_start: 0.0,
                    t_end: 1.0,
                    path_length_um: dist(c, i, j),
                    t_quanta: 1,
                    first_trigger_length_um: None,
                    first_trigger_lc_um: None,
                    heading_before_lc: [0.0, 0.0],
                    heading_after_lc: [0.0, 0.0],
                    path_um: vec![[s.x_um, s.y_um], [t.x_um, t.y_um]],
                });
                conns.push(Connection { from: s.id, to: t.id, contact: Contact::Soma, t: 1.0, length_um: dist(c, i, j), walker: i });
            }
            Replicate {
                replicate: k,
                seed,
                connections: conns,
                walkers,
                alignment: Some(0.3 + rng.random_range(-0.05..0.05)),
                t_end_s: 10.0,
                stop: "quiescent".into(),
            }
        })
        .collect();
    Network {
        schema: selfwire::network::NETWORK_SCHEMA.into(),
        version: selfwire::VERSION.into(),
        seed,
        params: serde_json::json!({"reach": reach}),
        lattice: LatticeInfo { a0_um: 10.0, sites: [100, 100], max_soma_shift_um: 5.0, shared_cell_somata: vec![] },
        culture: c.clone(),
        replicates: reps,
    }
}

/// The culture with replicate `k` of `net` as its observation.
pub fn observed_from(net: &Network, k: usize) -> Culture {
    let mut c = net.culture.clone();
    let mut pairs: Vec<ObservedConnection> = net.replicates[k]
        .connections
        .iter()
        .map(|x| ObservedConnection { a: x.from.min(x.to), b: x.from.max(x.to), length_um: x.length_um })
        .collect();
    pairs.sort_by_key(|p| (p.a, p.b));
    pairs.dedup_by_key(|p| (p.a, p.b));
    c.observed = Some(Observed {
        connections: pairs,
        connection_length_histogram: Histogram { bin_um: 20.0, counts: vec![] },
        alignment: net.replicates[k].alignment.map(|a| Alignment { order_parameter: a, fraction_within_10deg: 0.2 }),
        neurite_length_um: 1.0,
        soma_count: c.somata.len(),
    });
    c
}

pub fn write(dir: &Path, name: &str, v: &impl serde::Serialize) {
    selfwire::io::write_json(&dir.join(name), v).unwrap();
}

fn read(dir: &Path, name: &str) -> serde_json::Value {
    selfwire::io::read_json(&dir.join(name)).unwrap()
}

#[test]
fn compare_writes_every_statistic_and_a_real_plot() {
    let d = tempfile::tempdir().unwrap();
    let c = hand_culture();
    write(d.path(), "obs.json", &observed_from(&hand_network(&c, 1, 3, 1), 0));
    write(d.path(), "sim.json", &hand_network(&c, 2, 3, 6));
    let out = selfwire(d.path(), &["compare", "obs.json", "sim.json", "-o", "cmp.json", "--plot", "h.png"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let v = read(d.path(), "cmp.json");
    assert_eq!(v["schema"], "selfwire.comparison/1");
    assert_eq!(v["version"], selfwire::VERSION);
    assert_eq!(v["seeds"]["simulated"], 2);
    for k in ["ks_statistic", "ks_p_value", "wasserstein_um", "chi2", "chi2_p_value"] {
        assert!(v["histogram"][k].is_number(), "histogram.{k}: {}", v["histogram"]);
    }
    for k in ["observed", "simulated_mean", "difference"] {
        assert!(v["alignment"][k].is_number(), "alignment.{k}");
    }
    assert_eq!(v["alignment"]["ci95"].as_array().unwrap().len(), 2);
    for k in ["observed_mean", "simulated_mean", "ks_p_value"] {
        assert!(v["degree"][k].is_number(), "degree.{k}");
    }
    assert!(v["spectrum"]["distance"].is_number());
    // Same generator, different seeds: alike.
    assert!(v["histogram"]["ks_p_value"].as_f64().unwrap() > 0.05, "{}", v["histogram"]);
    let img = image::open(d.path().join("h.png")).unwrap();
    assert_eq!((img.width(), img.height()), (900, 560));
}

#[test]
fn compare_tells_different_length_scales_apart() {
    let d = tempfile::tempdir().unwrap();
    let c = hand_culture();
    write(d.path(), "near.json", &hand_network(&c, 1, 2, 6));
    write(d.path(), "far.json", &hand_network(&c, 2, 12, 6));
    let out = selfwire(d.path(), &["compare", "near.json", "far.json", "-o", "cmp.json"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let v = read(d.path(), "cmp.json");
    assert!(v["histogram"]["ks_p_value"].as_f64().unwrap() < 0.01, "{}", v["histogram"]);
    assert_eq!(v["inputs"]["observed"]["kind"], "network");
}

#[test]
fn compare_without_observed_connections_reports_the_rest() {
    let d = tempfile::tempdir().unwrap();
    let c = hand_culture();
    let net = hand_network(&c, 2, 3, 4);
    let mut obs = observed_from(&net, 0);
    obs.observed.as_mut().unwrap().connections.clear();
    write(d.path(), "obs.json", &obs);
    write(d.path(), "sim.json", &net);
    let out = selfwire(d.path(), &["compare", "obs.json", "sim.json", "-o", "cmp.json"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let v = read(d.path(), "cmp.json");
    assert_eq!(v["histogram"]["unavailable"], "observed culture has no connections");
    assert!(v["alignment"]["observed"].is_number());
    assert_eq!(v["degree"]["observed_mean"], 0.0);
    assert!(v["spectrum"]["distance"].is_number());
    let reading = v["reading"].to_string();
    assert!(reading.contains("cannot be compared: observed culture has no connections"), "{reading}");
}

#[test]
fn compare_is_byte_identical_across_runs() {
    let d = tempfile::tempdir().unwrap();
    let c = hand_culture();
    write(d.path(), "obs.json", &observed_from(&hand_network(&c, 1, 3, 1), 0));
    write(d.path(), "sim.json", &hand_network(&c, 2, 3, 5));
    for o in ["a.json", "b.json"] {
        let out = selfwire(d.path(), &["compare", "obs.json", "sim.json", "-o", o, "--seed", "9"]);
        assert_eq!(out.status.code(), Some(0));
    }
    assert_eq!(std::fs::read(d.path().join("a.json")).unwrap(), std::fs::read(d.path().join("b.json")).unwrap());
}

#[test]
fn compare_bad_input_fails_cleanly() {
    let d = tempfile::tempdir().unwrap();
    let c = hand_culture();
    let net = hand_network(&c, 2, 3, 2);
    write(d.path(), "sim.json", &net);
    write(d.path(), "obs.json", &observed_from(&net, 0));
    write(d.path(), "plain.json", &c);
    let mut small = observed_from(&net, 0);
    small.size_um = [500.0, 500.0];
    small.somata.retain(|s| s.x_um <= 500.0 && s.y_um <= 500.0);
    small.observed.as_mut().unwrap().connections.clear();
    write(d.path(), "small.json", &small);
    std::fs::write(d.path().join("junk.json"), "{not json").unwrap();
    let cases: [(&[&str], &str); 6] = [
        (&["compare", "missing.json", "sim.json", "-o", "x.json"], "missing.json"),
        (&["compare", "obs.json", "obs.json", "-o", "x.json"], "must be a network"),
        (&["compare", "plain.json", "sim.json", "-o", "x.json"], "no \"observed\" block"),
        (&["compare", "small.json", "sim.json", "-o", "x.json"], "fields differ"),
        (&["compare", "junk.json", "sim.json", "-o", "x.json"], "junk.json: invalid JSON"),
        (&["compare", "obs.json", "sim.json", "-o", "x.json", "--bin-um", "0"], "--bin-um"),
    ];
    for (args, needle) in cases {
        let out = selfwire(d.path(), args);
        assert_bad_input(&out, needle);
        assert!(!d.path().join("x.json").exists(), "{args:?} wrote output");
    }
}

#[test]
fn somata_sharing_a_lattice_cell_stay_vertices() {
    // Two somata 4 um apart share a 10 um cell; the simulator keeps both as
    // targets, so compare must accept connections to either of them.
    let dir = tempfile::tempdir().unwrap();
    let mut c = Culture::new(600.0, 400.0);
    for (id, x, y) in [(1, 150.0, 200.0), (2, 153.0, 203.0), (3, 400.0, 200.0)] {
        c.somata.push(Soma { id, x_um: x, y_um: y, radius_um: 2.0, kind: SomaKind::Normal });
    }
    std::fs::write(dir.path().join("c.json"), serde_json::to_string(&c).unwrap()).unwrap();
    let o = selfwire(dir.path(), &["simulate", "--culture", "c.json", "--replicates", "4", "-o", "n.json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let n = read(dir.path(), "n.json");
    assert_eq!(n["lattice"]["shared_cell_somata"], serde_json::json!([2]));
    let touches_shared = n["replicates"].as_array().unwrap().iter().flat_map(|r| r["connections"].as_array().unwrap().clone()).any(|c| c["from"] == 2 || c["to"] == 2);
    assert!(touches_shared, "soma 2 should take part in the wiring");
    let o = selfwire(dir.path(), &["compare", "n.json", "n.json", "-o", "cmp.json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cmp = read(dir.path(), "cmp.json");
    assert!(cmp["degree"]["observed_mean"].as_f64().unwrap() > 0.0, "{cmp}");
}
