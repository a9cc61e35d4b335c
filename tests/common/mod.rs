//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A small valid culture: two normal cells 240 um apart on stripes.
pub const TWO_CELLS: &str = r#"{
  "schema": "selfwire.culture/1",
  "size_um": [600, 400],
  "somata": [
    {"id": 1, "x_um": 180, "y_um": 200, "radius_um": 6, "kind": "normal"},
    {"id": 2, "x_um": 420, "y_um": 203, "radius_um": 6, "kind": "normal"}
  ],
  "stripes": {"angle_deg": 0, "period_um": 60, "width_um": 20, "phase_um": 190}
}"#;

/// Path of the built `selfwire` binary.
pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_selfwire"))
}

/// Run `selfwire` with `args` in `dir`.
pub fn selfwire(dir: &Path, args: &[&str]) -> Output {
    Command::new(bin())
        .args(args)
        .current_dir(dir)
        .output()
        .expect("failed to start selfwire")
}

/// Repository root (for `samples/`, `calibration/`).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `../shared/data/real` if present (validation data that is not in the repo).
pub fn real_data() -> Option<PathBuf> {
    let p = root().join("../shared/data/real");
    p.is_dir().then_some(p)
}

/// Assert a failed run: exit code 2, one error line naming `needle`, no panic.
pub fn assert_bad_input(out: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    assert!(err.contains(needle), "expected {needle:?} in: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
}

/// A minimal little-endian TIFF: one IFD claiming a `w` x `h` grey image of
/// `bits` per sample and TIFF `sample_format`, and a strip of 16 bytes, far
/// fewer than it claims: the header alone must decide.
pub fn tiff_header(w: u32, h: u32, bits: u16, sample_format: u16) -> Vec<u8> {
    let mut b = b"II*\0".to_vec();
    b.extend_from_slice(&8u32.to_le_bytes());
    let tags: [(u16, u16, u32, u32); 9] = [
        (256, 4, 1, w),
        (257, 4, 1, h),
        (258, 3, 1, bits as u32),
        (259, 3, 1, 1),
        (262, 3, 1, 1),
        (273, 4, 1, 200),
        (277, 3, 1, 1),
        (279, 4, 1, 16),
        (339, 3, 1, sample_format as u32),
    ];
    b.extend_from_slice(&(tags.len() as u16).to_le_bytes());
    for (tag, ty, n, v) in tags {
        b.extend_from_slice(&tag.to_le_bytes());
        b.extend_from_slice(&ty.to_le_bytes());
        b.extend_from_slice(&n.to_le_bytes());
        if ty == 3 {
            b.extend_from_slice(&(v as u16).to_le_bytes());
            b.extend_from_slice(&[0, 0]);
        } else {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    b.extend_from_slice(&0u32.to_le_bytes());
    b.resize(216, 0);
    b
}
