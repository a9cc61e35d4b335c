//! Integration tests: the paper's experiments through `selfwire scenario run`.
//! Each asserts the figure the issue names, over the seeds stated; the seeds
//! are fixed, so a pass is reproducible, and their number was chosen as the
//! fewest that keep the figure on its side of the bound across base seeds.

use crate::common::selfwire;
use serde_json::Value;

/// Run a scenario and return its summary's `variants`.
fn scenario(name: &str, seeds: u64) -> Value {
    let dir = tempfile::tempdir().unwrap();
    let o = selfwire(dir.path(), &["scenario", "run", name, "--seeds", &seeds.to_string(), "-o", "out"]);
    assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
    let s: Value = serde_json::from_slice(&std::fs::read(dir.path().join("out/summary.json")).unwrap()).unwrap();
    assert_eq!(s["scenario"], name);
    assert_eq!(s["seeds"], seeds);
    for v in s["variants"].as_object().unwrap().keys() {
        assert!(dir.path().join(format!("out/{v}.net.json")).exists());
    }
    s["variants"].clone()
}

fn f(v: &Value, variant: &str, key: &str) -> f64 {
    v[variant][key].as_f64().unwrap_or_else(|| panic!("{variant}.{key} missing in {v}"))
}

#[test]
fn scenario_list_names_every_experiment() {
    let dir = tempfile::tempdir().unwrap();
    let o = selfwire(dir.path(), &["scenario", "list"]);
    let out = String::from_utf8_lossy(&o.stdout);
    for n in ["two-cell", "two-cell-variance", "barrier", "saturated-medium", "micro-pipette", "five-cell", "regulation-29", "stripes-two-cell", "stripes-80", "histogram", "correlated-activity"] {
        assert!(out.lines().any(|l| l.starts_with(n)), "{n} missing");
    }
    let o = selfwire(dir.path(), &["scenario", "run", "nope", "-o", "x"]);
    crate::common::assert_bad_input(&o, "unknown scenario \"nope\"");
}
