//! Integration tests: `selfwire simulate` end to end — determinism, lattice
//! mapping report and bad input.

use crate::common::{assert_bad_input, selfwire, TWO_CELLS};
use std::path::Path;
use std::process::Command;

fn write(dir: &Path, name: &str, text: &str) -> String {
    std::fs::write(dir.join(name), text).unwrap();
    name.to_string()
}

#[test]
fn same_seed_gives_identical_bytes_at_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let c = write(dir.path(), "c.json", TWO_CELLS);
    let run = |threads: &str, out: &str| {
        let o = Command::new(crate::common::bin())
            .args(["simulate", "--culture", &c, "--seed", "7", "--replicates", "3", "-o", out])
            .env("RAYON_NUM_THREADS", threads)
            .current_dir(dir.path())
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read(dir.path().join(out)).unwrap()
    };
    let serial = run("1", "a.json");
    let parallel = run("2", "b.json");
    assert_eq!(serial, parallel, "parallel replicates differ from serial ones");

    // Replicate 0 of a 3-replicate run is the same unit of work as a 1-replicate run.
    let o = selfwire(dir.path(), &["simulate", "--culture", &c, "--seed", "7", "-o", "one.json"]);
    assert!(o.status.success());
    let many: serde_json::Value = serde_json::from_slice(&serial).unwrap();
    let one: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("one.json")).unwrap()).unwrap();
    assert_eq!(many["replicates"][0], one["replicates"][0]);
    // Different seeds give different networks.
    assert_ne!(many["replicates"][0], many["replicates"][1]);

    // Every output carries schema, version, seed and parameters.
    assert_eq!(many["schema"], "selfwire.network/1");
    assert_eq!(many["seed"], 7);
    assert!(many["version"].is_string());
    assert_eq!(many["params"]["lattice"]["a0_um"], 10.0);
    // Stripes present: a replicate with surviving neurites has an alignment in [-1, 1].
    for r in many["replicates"].as_array().unwrap() {
        let surviving = r["walkers"].as_array().unwrap().iter().any(|w| w["fate"] != "degenerated");
        match r["alignment"].as_f64() {
            Some(a) => assert!((-1.0..=1.0).contains(&a)),
            None => assert!(!surviving, "alignment missing with surviving neurites"),
        }
    }
}

/// The vector paths (AVX-512, AVX2 + FMA) do the portable code's operations
/// lane for lane, so every output is the same bytes on any x86-64 CPU:
/// checked here by capping the paths (`SELFWIRE_SIMD`, see `selfwire::simd`)
/// on scenarios that take every kind of field step (the per-tick propagator
/// with stripes, the explicit steps and lattice T round a barrier, Green's
/// function T) and on the segmentation of two samples.
#[test]
fn outputs_are_the_same_bytes_on_every_vector_path() {
    let dir = tempfile::tempdir().unwrap();
    let samples = crate::common::root().join("samples");
    let run = |cap: &str| -> Vec<(String, Vec<u8>)> {
        let out = dir.path().join(cap);
        std::fs::create_dir(&out).unwrap();
        let go = |args: &[&str]| {
            let o = Command::new(crate::common::bin()).args(args).env("SELFWIRE_SIMD", cap).current_dir(&out).output().unwrap();
            assert!(o.status.success(), "{cap} {args:?}: {}", String::from_utf8_lossy(&o.stderr));
        };
        for (sc, seeds) in [("stripes-two-cell", "2"), ("barrier", "1"), ("two-cell", "2")] {
            go(&["scenario", "run", sc, "--seeds", seeds, "-o", sc]);
        }
        for img in ["phase_stripes.tif", "fluo_plain.tif"] {
            go(&["segment", samples.join(img).to_str().unwrap(), "-o", &format!("{img}.json")]);
        }
        let mut files: Vec<(String, Vec<u8>)> = Vec::new();
        let mut stack = vec![out.clone()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    files.push((p.strip_prefix(&out).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
                }
            }
        }
        files.sort();
        files
    };
    let widest = run("avx512");
    assert_eq!(widest.len(), 3 + 3 + 2 + 2, "{:?}", widest.iter().map(|f| &f.0).collect::<Vec<_>>());
    for cap in ["avx2", "portable"] {
        let other = run(cap);
        assert_eq!(other.len(), widest.len());
        for ((name, a), (_, b)) in widest.iter().zip(&other) {
            assert!(a == b, "{name} differs between the widest paths and {cap}");
        }
    }
    // A mistyped cap is refused, not ignored.
    let o = Command::new(crate::common::bin()).args(["scenario", "list"]).env("SELFWIRE_SIMD", "sse").output().unwrap();
    assert_bad_input(&o, "SELFWIRE_SIMD");
}

#[test]
fn lattice_mapping_is_reported_and_within_half_a_cell() {
    let dir = tempfile::tempdir().unwrap();
    let c = write(dir.path(), "c.json", TWO_CELLS);
    let o = selfwire(dir.path(), &["simulate", "--culture", &c, "-o", "n.json", "--render", "n.png", "--swc", "n.swc"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("60 x 40 sites"), "{err}");
    let n: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("n.json")).unwrap()).unwrap();
    let shift = n["lattice"]["max_soma_shift_um"].as_f64().unwrap();
    assert!(shift <= 10.0 / 2f64.sqrt() + 1e-9, "{shift}");
    let png = image::open(dir.path().join("n.png")).unwrap();
    assert!(png.width() > 100);
    let swc = std::fs::read_to_string(dir.path().join("n.swc")).unwrap();
    assert_eq!(swc.lines().filter(|l| l.split(' ').nth(1) == Some("1")).count(), 2, "two soma nodes");
}

#[test]
fn bad_cultures_and_parameters_are_one_line_errors_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let ok = write(dir.path(), "ok.json", TWO_CELLS);
    let cases: &[(&str, String, &str)] = &[
        ("nan.json", TWO_CELLS.replace("\"x_um\": 180", "\"x_um\": NaN"), "nan.json"),
        ("outside.json", TWO_CELLS.replace("\"x_um\": 420", "\"x_um\": 4200"), "somata[1].x_um = 4200: outside the field"),
        ("unknown.json", TWO_CELLS.replace("\"size_um\"", "\"colour\": 3, \"size_um\""), "unknown field `colour`"),
        ("period.json", TWO_CELLS.replace("\"period_um\": 60", "\"period_um\": 0"), "stripes.period_um = 0: must be > 0"),
        ("negative.json", TWO_CELLS.replace("\"radius_um\": 6, \"kind\": \"normal\"}\n  ]", "\"radius_um\": -6, \"kind\": \"normal\"}\n  ]"), "somata[1].radius_um = -6"),
        ("size.json", TWO_CELLS.replace("[600, 400]", "[0, 400]"), "size_um[0] = 0"),
        ("empty.json", String::new(), "empty.json: invalid JSON"),
    ];
    for (name, text, needle) in cases {
        let f = write(dir.path(), name, text);
        let out = format!("{name}.out");
        let o = selfwire(dir.path(), &["simulate", "--culture", &f, "-o", &out]);
        assert_bad_input(&o, needle);
        assert!(!dir.path().join(&out).exists(), "{name}: output written");
    }
    let params: &[(&str, &str, &str)] = &[
        ("key.toml", "[energy]\nlc = 5\n", "energy.lc = 5: unknown parameter"),
        ("inf.toml", "[energy]\nlc_um = inf\n", "energy.lc_um = inf: must be a finite number"),
        ("range.toml", "[walker]\nn_c = 0\n", "walker.n_c = 0: out of range"),
        ("section.toml", "[nope]\nx = 1\n", "nope.x = 1: unknown parameter"),
    ];
    for (name, text, needle) in params {
        let p = write(dir.path(), name, text);
        let o = selfwire(dir.path(), &["simulate", "--culture", &ok, "--params", &p, "-o", "x.json"]);
        assert_bad_input(&o, needle);
        assert!(o.status.code() == Some(2));
        assert!(!dir.path().join("x.json").exists());
    }
    // A lattice beyond the site limit is refused with the estimate and the limit.
    let huge = write(dir.path(), "huge.json", &TWO_CELLS.replace("[600, 400]", "[90000, 90000]"));
    let o = selfwire(dir.path(), &["simulate", "--culture", &huge, "-o", "x.json"]);
    assert_bad_input(&o, "limit is 50000000 sites");
    // An unwritable output location.
    let o = selfwire(dir.path(), &["simulate", "--culture", &ok, "-o", "no/such/dir/x.json"]);
    assert_bad_input(&o, "no/such/dir/x.json");
}
