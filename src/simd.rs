//! Which vector paths the hot loops may take.
//!
//! Every vector path (AVX2 + FMA, AVX-512) of the simulator and the
//! segmentation does, lane for lane, the operations of its portable code,
//! so outputs are byte-identical on any x86-64 CPU. These checks are the
//! CPU's features, capped by the environment variable `SELFWIRE_SIMD`:
//! `portable` (no vector paths, no FMA), `avx2` (AVX2, FMA and SSE4.1 but not
//! AVX-512) or `avx512` (everything the CPU has; the default). A run on one
//! machine can so reproduce what a machine without those features computes,
//! and the tests check that the paths agree byte for byte (`tests/simulate.rs`).
//! A check implies the CPU has the feature, so it guards `unsafe` calls of
//! `#[target_feature]` functions as the bare detection macro does.

use std::sync::atomic::{AtomicU8, Ordering};

/// The widest vector paths allowed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Cap {
    Portable = 1,
    Avx2 = 2,
    Avx512 = 3,
}

/// The environment variable that caps the paths.
pub const ENV: &str = "SELFWIRE_SIMD";

static CAP: AtomicU8 = AtomicU8::new(0);

/// `SELFWIRE_SIMD`'s value as a cap; `Err` with the value for anything but
/// the three names (an unset or empty variable is `avx512`).
pub fn parse_cap(v: Option<&str>) -> Result<Cap, String> {
    match v.map(str::trim) {
        None | Some("") | Some("avx512") => Ok(Cap::Avx512),
        Some("avx2") => Ok(Cap::Avx2),
        Some("portable") => Ok(Cap::Portable),
        Some(other) => Err(other.to_string()),
    }
}

/// The cap in force, read from the environment once (an invalid value
/// counts as unset here; the binary refuses it at start).
#[inline]
pub fn cap() -> Cap {
    match CAP.load(Ordering::Relaxed) {
        1 => Cap::Portable,
        2 => Cap::Avx2,
        3 => Cap::Avx512,
        _ => {
            let c = parse_cap(std::env::var(ENV).ok().as_deref()).unwrap_or(Cap::Avx512);
            CAP.store(c as u8, Ordering::Relaxed);
            c
        }
    }
}

macro_rules! feature {
    ($(#[$doc:meta])* $name:ident, $feat:tt, $min:expr) => {
        $(#[$doc])*
        #[inline]
        pub fn $name() -> bool {
            #[cfg(target_arch = "x86_64")]
            {
                cap() >= $min && std::arch::is_x86_feature_detected!($feat)
            }
            #[cfg(not(target_arch = "x86_64"))]
            {
                false
            }
        }
    };
}

feature!(/// AVX-512F may be used.
    avx512f, "avx512f", Cap::Avx512);
feature!(/// AVX2 may be used.
    avx2, "avx2", Cap::Avx2);
feature!(/// Fused multiply-add instructions may be used.
    fma, "fma", Cap::Avx2);
feature!(/// SSE4.1 may be used.
    sse41, "sse4.1", Cap::Avx2);

/// AVX2 and FMA may both be used (what every AVX2 lane here needs).
#[inline]
pub fn avx2_fma() -> bool {
    avx2() && fma()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn caps_parse() {
        assert_eq!(parse_cap(None), Ok(Cap::Avx512));
        assert_eq!(parse_cap(Some("")), Ok(Cap::Avx512));
        assert_eq!(parse_cap(Some("avx2")), Ok(Cap::Avx2));
        assert_eq!(parse_cap(Some(" portable ")), Ok(Cap::Portable));
        assert_eq!(parse_cap(Some("sse")), Err("sse".to_string()));
        assert!(Cap::Portable < Cap::Avx2 && Cap::Avx2 < Cap::Avx512);
    }
}
