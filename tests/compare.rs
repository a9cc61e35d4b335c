//! Integration tests: compare (the real binary on hand-made and simulated networks).

use crate::common::{assert_bad_input, selfwire};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selfwire::culture::{Alignment, Contacts, Histogram, Observed, ObservedConnection, Soma, SomaKind, Stripes};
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
                walkers.push(WalkerRecord::along(s.id, Fate::Connected, vec![[s.x_um, s.y_um], [t.x_um, t.y_um]]));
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
        .map(|x| ObservedConnection { a: x.from.min(x.to), b: x.from.max(x.to), length_um: x.length_um, contact: Some(x.contact) })
        .collect();
    pairs.sort_by_key(|p| (p.a, p.b));
    pairs.dedup_by_key(|p| (p.a, p.b));
    c.observed = Some(Observed {
        connections: pairs,
        contacts: Contacts::All,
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

/// The network with every other connection made on a neurite of the
/// other cell instead of its soma.
fn half_on_neurites(mut n: Network) -> Network {
    for r in &mut n.replicates {
        for (k, c) in r.connections.iter_mut().enumerate() {
            if k % 2 == 1 {
                c.contact = Contact::Neurite;
            }
        }
    }
    n
}

/// Distinct pairs (low first) with a soma contact, over all replicates.
fn soma_pairs(n: &Network) -> usize {
    n.replicates
        .iter()
        .map(|r| {
            let mut p: Vec<(u32, u32)> =
                r.connections.iter().filter(|c| c.contact == Contact::Soma).map(|c| (c.from.min(c.to), c.from.max(c.to))).collect();
            p.sort_unstable();
            p.dedup();
            p.len()
        })
        .sum()
}

#[test]
fn compare_counts_the_simulated_contacts_the_observation_can_see() {
    let d = tempfile::tempdir().unwrap();
    let c = hand_culture();
    let sim = half_on_neurites(hand_network(&c, 2, 3, 4));
    write(d.path(), "sim.json", &sim);
    // A segmented culture sees neurites that reach a soma.
    let mut soma_only = observed_from(&hand_network(&c, 1, 3, 1), 0);
    soma_only.observed.as_mut().unwrap().contacts = Contacts::Soma;
    write(d.path(), "soma.json", &soma_only);
    let mut all = soma_only.clone();
    all.observed.as_mut().unwrap().contacts = Contacts::All;
    write(d.path(), "all.json", &all);
    let total: usize = sim.replicates.iter().map(|r| r.connections.len()).sum();
    let (soma, left) = (soma_pairs(&sim), total / 2);
    assert!(soma > 0 && left > 0);
    for (obs, contacts) in [("soma.json", "soma"), ("all.json", "all")] {
        let out = selfwire(d.path(), &["compare", obs, "sim.json", "-o", "cmp.json"]);
        assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
        let v = read(d.path(), "cmp.json");
        assert_eq!(v["contacts"], contacts);
        let counted = v["inputs"]["simulated"]["connections"].as_u64().unwrap() as usize;
        let note = v["notes"].as_array().unwrap().iter().any(|n| n.as_str().unwrap().contains(&format!("{left} simulated synapses")));
        if contacts == "soma" {
            assert_eq!(counted, soma, "{v}");
            assert!(note, "{}", v["notes"]);
        } else {
            assert!(counted > soma, "{v}");
            assert!(!note, "{}", v["notes"]);
        }
    }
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
fn compare_refuses_a_simulation_of_another_culture() {
    let d = tempfile::tempdir().unwrap();
    let c = hand_culture();
    write(d.path(), "sim.json", &hand_network(&c, 2, 3, 2));
    // Another culture on a field of the same size: refused, naming both files.
    let mut other = c.clone();
    other.somata[5].x_um = if other.somata[5].x_um > 500.0 { other.somata[5].x_um - 200.0 } else { other.somata[5].x_um + 200.0 };
    write(d.path(), "other.json", &observed_from(&hand_network(&other, 1, 3, 1), 0));
    let out = selfwire(d.path(), &["compare", "other.json", "sim.json", "-o", "x.json"]);
    assert_bad_input(&out, "other.json and sim.json: not the same culture (soma 5");
    // Fewer somata: refused too.
    let mut fewer = c.clone();
    fewer.somata.pop();
    write(d.path(), "fewer.json", &observed_from(&hand_network(&fewer, 1, 3, 1), 0));
    assert_bad_input(&selfwire(d.path(), &["compare", "fewer.json", "sim.json", "-o", "x.json"]), "59 somata observed, 60 simulated");
    assert!(!d.path().join("x.json").exists());
    // The same somata, each within a lattice cell (a0 = 10 um) of the
    // simulated position: the same culture.
    let mut near = observed_from(&hand_network(&c, 1, 3, 1), 0);
    for s in &mut near.somata {
        s.x_um += 3.0;
        s.y_um -= 3.0;
    }
    write(d.path(), "near.json", &near);
    let out = selfwire(d.path(), &["compare", "near.json", "sim.json", "-o", "x.json"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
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

// ---- Calibration on the real simulator ----

use selfwire::plan::knobs;
use selfwire::sim::Params;

/// `n` random somata on a `side` x `side` um field. 40 cells on 1400 um is
/// the paper's density (80 cells on 200 x 200 a0) on half the area, which
/// keeps a replicate near one CPU-second.
fn random_culture(n: u32, side: f64, seed: u64) -> Culture {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut c = Culture::new(side, side);
    for id in 0..n {
        c.somata.push(Soma {
            id,
            x_um: rng.random_range(0.05 * side..0.95 * side),
            y_um: rng.random_range(0.05 * side..0.95 * side),
            radius_um: 6.0,
            kind: SomaKind::Normal,
        });
    }
    c
}

fn simulate_at(c: &Culture, lc_um: f64, anisotropy: Option<f64>, seed: u64, replicates: u64) -> Network {
    let mut p = Params::default();
    knobs::set_lc_um(&mut p, lc_um);
    if let Some(a) = anisotropy {
        knobs::set_anisotropy(&mut p, a).unwrap();
    }
    selfwire::sim::simulate(c, &p, seed, replicates).expect("simulate")
}

/// Run `calibrate` in `d` and return fit.json, printing the measured figures.
fn calibrate(d: &Path, args: &[&str], what: &str) -> serde_json::Value {
    let mut all = vec!["calibrate"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["-o", "fit.json", "--plot", "fit.png", "--quiet"]);
    let out = selfwire(d, &all);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let v = read(d, "fit.json");
    let e = &v["estimate"];
    eprintln!(
        "measured ({what}): L_c = {:.1} um, 95% profile interval {}, bootstrap sd {:.1} um; anisotropy {} (interval {}, identified {}); chi2 {:.2}; observed {}; warnings {}",
        e["lc_um"].as_f64().unwrap(),
        e["lc_ci95_um"],
        e["lc_sd_um"].as_f64().unwrap(),
        e["anisotropy"],
        e["anisotropy_ci95"],
        e["anisotropy_identified"],
        e["chi2_min"].as_f64().unwrap(),
        v["observed"],
        v["warnings"],
    );
    assert!(image::open(d.join("fit.png")).is_ok());
    assert!(!v["profile_lc"].as_array().unwrap().is_empty());
    v
}

/// Check an estimate with its 95 % interval against the truth: within
/// `tol` (relative), the interval brackets the estimate and is finite.
fn assert_recovers(v: &serde_json::Value, truth: f64, tol: f64) {
    let e = &v["estimate"];
    let lc = e["lc_um"].as_f64().unwrap();
    let ci = [e["lc_ci95_um"][0].as_f64().unwrap(), e["lc_ci95_um"][1].as_f64().unwrap()];
    assert!((lc - truth).abs() <= tol * truth, "L_c {lc} vs truth {truth}: {}", v["grid"]);
    assert!(ci[0] <= lc && lc <= ci[1], "interval {ci:?} around {lc}");
    assert!(ci[0] <= truth && truth <= ci[1], "the 95% interval {ci:?} misses the truth {truth}");
    assert!(e["lc_sd_um"].as_f64().unwrap() > 0.0);
}

/// Recovery on simulated data: three fields of 40 cells at L_c = 100 um
/// (a net.json of 3 replicates), calibrated on a 40-250 um grid with 4
/// replicates per point. Measured here: 97.7 um (95 % profile interval
/// 77-120 um). On another culture with observation seeds 10-14 (truth
/// 100 um): 90, 100, 88, 91, 93 um; at 70 um: 71, 70 um; at 150 um: 141,
/// 142 um; intervals about +-14 %, covering the truth 9 times in 9 (README,
/// Calibrate). The test asserts the 25 % and that the interval
/// covers the truth.
#[test]
fn calibrate_recovers_lc_of_a_simulated_culture() {
    let d = tempfile::tempdir().unwrap();
    let c = random_culture(40, 1400.0, 3);
    let truth = 100.0;
    write(d.path(), "obs.json", &simulate_at(&c, truth, None, 10, 3));
    let v = calibrate(d.path(), &["obs.json", "--lc-grid", "40:250:5", "--replicates", "4", "--seed", "1"], "simulated");
    assert_recovers(&v, truth, 0.25);
    assert_eq!(v["warnings"].as_array().unwrap().len(), 0, "{}", v["warnings"]);
}

/// The stripe anisotropy (`stripes.factor`, the P0 multiplier along the
/// stripes, P0 renormalised after it) is identified by the alignment: on 40
/// cells with stripes 20 um wide every 50 um, three fields at a factor of 3
/// (observed alignment 0.13) give 3.38 (95 % profile interval 2.10-5.32)
/// with L_c 95 um (88-103 um), fifteenth session. Before P0 was
/// renormalised the alignment was about 0.10 at 1.5, 0.29 at 3 and 0.45 at
/// 6 and the fit gave 3.68 (2.70-4.95). The stated tolerance is 40 %, and
/// the 95 % profile interval must cover the truth.
#[test]
fn calibrate_recovers_the_stripe_anisotropy_of_a_simulated_culture() {
    let d = tempfile::tempdir().unwrap();
    let mut c = random_culture(40, 1400.0, 3);
    c.stripes = Some(Stripes { angle_deg: 0.0, period_um: 50.0, width_um: 20.0, phase_um: 0.0 });
    let (truth_lc, truth_an) = (100.0, 3.0);
    write(d.path(), "obs.json", &simulate_at(&c, truth_lc, Some(truth_an), 40, 3));
    let v = calibrate(
        d.path(),
        &[
            "obs.json", "--fit", "lc,anisotropy", "--lc-grid", "60:160:3", "--anisotropy-grid", "1.5,3,6", "--replicates", "3",
            "--seed", "1",
        ],
        "anisotropy",
    );
    let e = &v["estimate"];
    assert_eq!(e["anisotropy_identified"], true, "{e}");
    let a = e["anisotropy"].as_f64().unwrap();
    let ci = [e["anisotropy_ci95"][0].as_f64().unwrap(), e["anisotropy_ci95"][1].as_f64().unwrap()];
    assert!((a - truth_an).abs() <= 0.4 * truth_an, "anisotropy {a} vs truth {truth_an}: {e}");
    assert!(ci[0] <= truth_an && truth_an <= ci[1], "interval {ci:?} misses {truth_an}");
    assert!(v["profile_anisotropy"].as_array().unwrap().len() > 10);
    assert_recovers(&v, truth_lc, 0.25);
}

/// Recovery through the pipeline: three cultures of 40 cells at L_c = 100 um
/// are simulated, rendered with `selfwire synth` (phase contrast, 1 um/px)
/// and segmented; `calibrate --through-segmentation` fits the three images
/// together, measuring every simulated replicate the same way.
///
/// Why the measurement must be simulated too: segmentation sees a different
/// network. Measured on the first culture at 2 um/px: 52 somata for 40 (the
/// 14 false ones, 4.7-7.5 um in radius, sit 29-124 um from any soma, on
/// neurite crossings), 23 connected pairs for 63 (recall 17 %, precision
/// 48 %), mean connection length 115 um for 160 um and neurite length 29 %
/// short. At 1 um/px the false somata go (38 for 40, 1 false) but recall
/// stays near 20 % and the neurite length is 19 % short, so a direct fit
/// lands far below the truth. Through segmentation one such image gives
/// 86 um (95 % interval 60-125 um) and another 117 um (80-156 um): about
/// +-20 % each, hence three images, and six replicates per grid point: with
/// three, the grid means and covariances were noisy enough to pull the fit
/// up (sixteenth session, walkers primed for 75,000 s: 120, 91, 117 and
/// 122 um on four sets of three cultures, three intervals missing the
/// truth). With six: 106.6 um here (95 % interval 93-122 um); the other
/// sets (culture and observation seeds moved by 100, 200, 300, 400) 94
/// (77-114), 117 (102-132), 116 (98-137) and 91 um (74-111).
#[test]
fn calibrate_recovers_lc_through_synth_and_segmentation() {
    let d = tempfile::tempdir().unwrap();
    let truth = 100.0;
    let mut names = Vec::new();
    for k in 0..3u64 {
        let c = random_culture(40, 1400.0, 3 + k);
        write(d.path(), &format!("net{k}.json"), &simulate_at(&c, truth, None, 10 + k, 1));
        let (img, t, cul) = (format!("img{k}.tif"), format!("truth{k}.json"), format!("culture{k}.json"));
        let out = selfwire(
            d.path(),
            &["synth", "--network", &format!("net{k}.json"), "--um-per-px", "1", "--seed", &(k + 1).to_string(), "-o", &img, "--truth", &t],
        );
        assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
        let out = selfwire(d.path(), &["segment", &img, "-o", &cul]);
        assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
        names.push(cul);
    }
    let mut args: Vec<&str> = names.iter().map(|s| s.as_str()).collect();
    args.extend_from_slice(&["--through-segmentation", "--lc-grid", "50:200:4", "--replicates", "6", "--seed", "1"]);
    let v = calibrate(d.path(), &args, "through synth and segmentation");
    assert_eq!(v["observed"].as_array().unwrap().len(), 3);
    assert_recovers(&v, truth, 0.25);
}
