//! Integration tests: reliability. Seeded mutation fuzzing of every loader a
//! user's file reaches (images, culture JSON, parameter TOML): each mutated
//! input must end in a value or an error, never a panic. (A first step of the
//! reliability issue; coverage-guided targets come with it.)

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selfwire::segment::load::{decode, Channel};
use std::path::Path;

/// One random mutation: flip bytes, truncate, insert, or overwrite a run
/// with 0x00/0xFF (which hits size fields in headers).
fn mutate(rng: &mut ChaCha8Rng, src: &[u8]) -> Vec<u8> {
    let mut b = src.to_vec();
    if b.is_empty() {
        return b;
    }
    match rng.random_range(0..4) {
        0 => {
            for _ in 0..rng.random_range(1..8) {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
        }
        1 => b.truncate(rng.random_range(0..b.len())),
        2 => {
            let i = rng.random_range(0..b.len());
            let n = rng.random_range(1..16);
            for _ in 0..n {
                b.insert(i, rng.random());
            }
        }
        _ => {
            let i = rng.random_range(0..b.len().min(64));
            let v = if rng.random::<bool>() { 0xFF } else { 0x00 };
            for k in i..(i + rng.random_range(1..6)).min(b.len()) {
                b[k] = v;
            }
        }
    }
    b
}

#[test]
fn mutated_images_decode_or_fail_cleanly() {
    let root = crate::common::root();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut ok, mut err) = (0, 0);
    for name in ["brightfield_plain.png", "phase_plain.tif"] {
        let bytes = std::fs::read(root.join("samples").join(name)).unwrap();
        for _ in 0..300 {
            let m = mutate(&mut rng, &bytes);
            match decode(Path::new(name), &m, Channel::Mean, 0) {
                Ok(_) => ok += 1,
                Err(e) => {
                    let s = e.to_string();
                    assert!(!s.contains('\n') && s.starts_with(name), "{s}");
                    err += 1;
                }
            }
        }
    }
    assert!(ok > 0 && err > 0, "mutations should both survive and break decoding ({ok} ok, {err} errors)");
}

#[test]
fn mutated_cultures_parse_or_fail_cleanly() {

    // A valid culture: the simulator's own scenario culture.
    let (c, _) = selfwire::sim::scenario::setup("two-cell", "default", 1, &selfwire::sim::Params::default()).unwrap();
    let text = serde_json::to_vec(&c).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let (mut ok, mut err) = (0, 0);
    for k in 0..1000 {
        let p = dir.path().join(format!("c{k}.json"));
        std::fs::write(&p, mutate(&mut rng, &text)).unwrap();
        match selfwire::Culture::load(&p) {
            Ok(_) => ok += 1,
            Err(e) => {
                let s = e.to_string();
                assert!(!s.contains('\n') && s.contains(&format!("c{k}.json")), "{s}");
                err += 1;
            }
        }
    }
    assert!(err > 0, "{ok} ok");
}

#[test]
fn mutated_parameter_files_parse_or_fail_cleanly() {
    let text = selfwire::sim::params::DEFAULT_TOML.as_bytes();
    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let (mut ok, mut err) = (0, 0);
    for k in 0..1000 {
        let p = dir.path().join(format!("p{k}.toml"));
        std::fs::write(&p, mutate(&mut rng, text)).unwrap();
        match selfwire::sim::Params::load(&p) {
            Ok(_) => ok += 1,
            Err(e) => {
                let s = e.to_string();
                assert!(!s.contains('\n') && s.contains(&format!("p{k}.toml")), "{s}");
                err += 1;
            }
        }
    }
    assert!(ok > 0 && err > 0, "{ok} ok, {err} errors");
}
