//! Property tests of every loader a user's file reaches: the image decoder
//! (arbitrary bytes, and structured mutations of valid TIFF, PNG and JPEG
//! files), the culture JSON, the parameter TOML and the validation manifest.
//!
//! This is the project's fuzzing. cargo-fuzz needs a nightly toolchain, which
//! CI does not have, so the targets are proptest properties on stable: each
//! input must end in a value that satisfies the loader's invariants or in an
//! error whose text is one line naming the file, and never in a panic or a
//! hang (each case runs on its own thread under a time budget).
//!
//! Case counts (1,024-4,096 per target, 22,528 in all) keep the whole set at
//! about 5 seconds on two cores, so it runs on every `cargo test --release`;
//! `PROPTEST_CASES` overrides them and `PROPTEST_RNG_SEED` the fixed seed
//! (`tests/fuzz/long.sh` runs 100,000 cases per target).

use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestCaseError};
use selfwire::culture::Culture;
use selfwire::segment::load::{self, decode, Channel};
use selfwire::sim::params::{DEFAULT_TOML, SPECS};
use selfwire::sim::Params;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

/// Wall-clock budget of one case. Far above what any case needs (the largest
/// decodes a 500 x 500 sample in milliseconds), so only a hang or runaway
/// work trips it, even on a loaded machine.
const BUDGET: Duration = Duration::from_secs(20);

/// Seed of the CI runs, so that a finding reproduces by rerunning the test.
const CI_SEED: u64 = 0x5e1f_3175;

/// The configuration of every target: `default_cases` cases and the fixed
/// seed unless `PROPTEST_CASES` / `PROPTEST_RNG_SEED` say otherwise.
fn config(default_cases: u32) -> Config {
    let mut c = Config::default();
    if std::env::var_os("PROPTEST_CASES").is_none() {
        c.cases = default_cases;
    }
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        c.rng_seed = RngSeed::Fixed(CI_SEED);
    }
    // Failures are reproduced from the seed; no regression files in the tree.
    c.failure_persistence = None;
    if std::env::var_os("PROPTEST_MAX_SHRINK_TIME").is_none() {
        c.max_shrink_time = 60_000;
    }
    c
}

/// Run `f` on its own thread; a panic or a run past [`BUDGET`] fails the case.
fn bounded<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Result<T, TestCaseError> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
        let _ = tx.send(r);
    });
    match rx.recv_timeout(BUDGET) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(p)) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            Err(TestCaseError::fail(format!("panicked: {msg}")))
        }
        // The thread is left running; the failure is reported now.
        Err(_) => Err(TestCaseError::fail(format!("no result within {BUDGET:?} (hang or unbounded work)"))),
    }
}

/// An error must be one line naming `name` (the file).
fn one_line_naming(e: &selfwire::Error, name: &str) -> Result<(), TestCaseError> {
    let s = e.to_string();
    prop_assert!(!s.contains('\n') && !s.contains('\r'), "multi-line error: {s:?}");
    prop_assert!(s.contains(name), "error does not name {name}: {s}");
    Ok(())
}

// ---------------------------------------------------------------- mutations

/// A structured mutation of a file's bytes. Positions are fractions of the
/// length or, half of the time, offsets into the first 256 bytes, where the
/// headers (sizes, offsets, counts) live.
#[derive(Debug, Clone)]
enum Mutation {
    FlipBit { at: Pos, bit: u8 },
    SetByte { at: Pos, v: u8 },
    /// Overwrite a 2- or 4-byte word with an interesting value (sizes and
    /// offsets: 0, 1, 0xFFFF, 0x7FFF_FFFF, 100000, ...), little or big endian.
    Word { at: Pos, v: u32, wide: bool, big_endian: bool },
    Truncate { at: Pos },
    Insert { at: Pos, bytes: Vec<u8> },
    Delete { at: Pos, len: usize },
    /// Copy a run of the file over another place (duplicated chunks, IFDs).
    Splice { from: Pos, to: Pos, len: usize },
}

#[derive(Debug, Clone, Copy)]
enum Pos {
    Header(usize),
    Fraction(f64),
}

impl Pos {
    fn index(self, len: usize) -> usize {
        if len == 0 {
            return 0;
        }
        match self {
            Pos::Header(i) => i.min(len - 1),
            Pos::Fraction(f) => ((f * len as f64) as usize).min(len - 1),
        }
    }
}

fn pos() -> impl Strategy<Value = Pos> {
    prop_oneof![(0usize..256).prop_map(Pos::Header), (0.0f64..1.0).prop_map(Pos::Fraction)]
}

fn interesting_u32() -> impl Strategy<Value = u32> {
    prop_oneof![
        Just(0u32),
        Just(1),
        Just(2),
        Just(0xFF),
        Just(0xFFFF),
        Just(0x1_0000),
        Just(100_000),
        Just(16_385),
        Just(0x7FFF_FFFF),
        Just(0xFFFF_FFFF),
        any::<u32>(),
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (pos(), 0u8..8).prop_map(|(at, bit)| Mutation::FlipBit { at, bit }),
        (pos(), any::<u8>()).prop_map(|(at, v)| Mutation::SetByte { at, v }),
        (pos(), interesting_u32(), any::<bool>(), any::<bool>()).prop_map(|(at, v, wide, big_endian)| Mutation::Word { at, v, wide, big_endian }),
        pos().prop_map(|at| Mutation::Truncate { at }),
        (pos(), prop::collection::vec(any::<u8>(), 1..32)).prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
        (pos(), 1usize..64).prop_map(|(at, len)| Mutation::Delete { at, len }),
        (pos(), pos(), 1usize..128).prop_map(|(from, to, len)| Mutation::Splice { from, to, len }),
    ]
}

fn apply(b: &mut Vec<u8>, m: &Mutation) {
    if b.is_empty() {
        return;
    }
    let n = b.len();
    match m {
        Mutation::FlipBit { at, bit } => b[at.index(n)] ^= 1 << bit,
        Mutation::SetByte { at, v } => b[at.index(n)] = *v,
        Mutation::Word { at, v, wide, big_endian } => {
            let bytes: Vec<u8> = match (wide, big_endian) {
                (true, false) => v.to_le_bytes().to_vec(),
                (true, true) => v.to_be_bytes().to_vec(),
                (false, false) => (*v as u16).to_le_bytes().to_vec(),
                (false, true) => (*v as u16).to_be_bytes().to_vec(),
            };
            let i = at.index(n);
            for (k, x) in bytes.into_iter().enumerate() {
                if i + k < n {
                    b[i + k] = x;
                }
            }
        }
        Mutation::Truncate { at } => b.truncate(at.index(n)),
        Mutation::Insert { at, bytes } => {
            let i = at.index(n);
            b.splice(i..i, bytes.iter().copied());
        }
        Mutation::Delete { at, len } => {
            let i = at.index(n);
            b.drain(i..(i + len).min(n));
        }
        Mutation::Splice { from, to, len } => {
            let (f, t) = (from.index(n), to.index(n));
            let chunk: Vec<u8> = b[f..(f + len).min(n)].to_vec();
            for (k, x) in chunk.into_iter().enumerate() {
                if t + k < n {
                    b[t + k] = x;
                }
            }
        }
    }
}

/// CRC-32 (IEEE) as PNG chunks use it.
pub fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &x in data {
        c ^= x as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

/// Recompute the CRC of every PNG chunk that is still well framed, so a
/// mutation reaches the decoder's parsing of the chunk's content instead of
/// stopping at the checksum.
fn fix_png_crcs(b: &mut [u8]) {
    let mut i = 8;
    while i + 12 <= b.len() {
        let len = u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]) as usize;
        let end = match (i + 8).checked_add(len) {
            Some(e) if e + 4 <= b.len() => e,
            _ => break,
        };
        let crc = crc32(&b[i + 4..end]);
        b[end..end + 4].copy_from_slice(&crc.to_be_bytes());
        i = end + 4;
    }
}

// ------------------------------------------------------------------- images

/// Valid images to mutate: the bundled samples (a 16-bit ImageJ TIFF and an
/// 8-bit PNG), a JPEG re-encoded from a sample, and small images of other
/// layouts (RGB TIFF, 16-bit and RGB PNG, grey JPEG), whose headers are a
/// larger share of the file and so are hit more often.
fn seeds() -> &'static [(&'static str, Vec<u8>)] {
    static SEEDS: OnceLock<Vec<(&'static str, Vec<u8>)>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let root = crate::common::root().join("samples");
        let tif = std::fs::read(root.join("phase_plain.tif")).unwrap();
        let png = std::fs::read(root.join("brightfield_plain.png")).unwrap();
        let grey = image::load_from_memory(&png).unwrap().into_luma8();
        let small = image::imageops::resize(&grey, 40, 30, image::imageops::FilterType::Triangle);
        let rgb = image::DynamicImage::ImageLuma8(small.clone()).into_rgb8();
        let encode = |img: image::DynamicImage, f: image::ImageFormat| {
            let mut out = std::io::Cursor::new(Vec::new());
            img.write_to(&mut out, f).unwrap();
            out.into_inner()
        };
        let small16: Vec<u16> = small.as_raw().iter().map(|&v| v as u16 * 257).collect();
        vec![
            ("sample.tif", tif),
            ("sample.png", png),
            ("sample.jpg", encode(image::DynamicImage::ImageLuma8(grey), image::ImageFormat::Jpeg)),
            ("small16.tif", load::encode_tiff16(40, 30, &small16, 0.65).unwrap()),
            ("rgb8.tif", encode(image::DynamicImage::ImageRgb8(rgb.clone()), image::ImageFormat::Tiff)),
            ("grey16.png", encode(image::DynamicImage::ImageLuma16(image::ImageBuffer::from_raw(40, 30, small16).unwrap()), image::ImageFormat::Png)),
            ("rgb8.png", encode(image::DynamicImage::ImageRgb8(rgb.clone()), image::ImageFormat::Png)),
            ("grey.jpg", encode(image::DynamicImage::ImageLuma8(small), image::ImageFormat::Jpeg)),
            ("rgb.jpg", encode(image::DynamicImage::ImageRgb8(rgb), image::ImageFormat::Jpeg)),
        ]
    })
}

/// Decode and check: a decoded image is within the limits and normalised;
/// an error is one line naming the file.
fn check_decode(name: &'static str, bytes: Vec<u8>, channel: Channel, page: usize) -> Result<(), TestCaseError> {
    let r = bounded(move || decode(Path::new(name), &bytes, channel, page))?;
    match r {
        Ok(l) => {
            let g = &l.image;
            prop_assert!(g.w > 0 && g.h > 0 && g.data.len() == g.w * g.h, "{} x {} with {} values", g.w, g.h, g.data.len());
            prop_assert!((g.w * g.h) as u64 <= load::limits().max_pixels);
            prop_assert!(g.data.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)), "values outside [0, 1]");
            prop_assert!(l.bit_depth == 8 || l.bit_depth == 16);
            if let Some((um, _)) = l.pixel_size {
                prop_assert!(um.is_finite() && um > 0.0, "pixel size {um}");
            }
        }
        Err(e) => one_line_naming(&e, name)?,
    }
    Ok(())
}

fn channel() -> impl Strategy<Value = Channel> {
    prop_oneof![Just(Channel::Mean), Just(Channel::R), Just(Channel::G), Just(Channel::B)]
}

proptest! {
    #![proptest_config(config(4096))]

    /// Arbitrary bytes, half of them behind a valid signature so they reach
    /// a decoder.
    #[test]
    fn image_decode_arbitrary_bytes(
        magic in prop_oneof![
            Just(&b""[..]), Just(&b"II*\0"[..]), Just(&b"MM\0*"[..]), Just(&b"II+\0"[..]),
            Just(&b"\x89PNG\r\n\x1a\n"[..]), Just(&b"\xFF\xD8\xFF"[..]),
        ],
        tail in prop::collection::vec(any::<u8>(), 0..2048),
        channel in channel(),
        page in prop_oneof![Just(0usize), 1usize..4],
    ) {
        let mut bytes = magic.to_vec();
        bytes.extend_from_slice(&tail);
        check_decode("arbitrary.img", bytes, channel, page)?;
    }

    /// Structured mutations of valid files of every supported layout.
    #[test]
    fn image_decode_mutated_files(
        seed in 0usize..9,
        muts in prop::collection::vec(mutation(), 1..6),
        fix_crc in any::<bool>(),
        channel in channel(),
    ) {
        let (name, base) = &seeds()[seed];
        let mut b = base.clone();
        for m in &muts {
            apply(&mut b, m);
        }
        if fix_crc && name.ends_with(".png") {
            fix_png_crcs(&mut b);
        }
        check_decode(name, b, channel, 0)?;
    }
}

#[test]
fn image_seeds_decode_unmutated() {
    // The mutation target starts from files that decode, or its findings
    // would say nothing about the decoders' deeper paths.
    for (name, b) in seeds() {
        let l = decode(Path::new(name), b, Channel::Mean, 0).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(l.image.w >= 40, "{name}");
    }
    let mut png = seeds()[1].1.clone();
    png[20] ^= 1; // inside IHDR: the CRC no longer matches ...
    assert!(decode(Path::new("p.png"), &png, Channel::Mean, 0).is_err());
    fix_png_crcs(&mut png); // ... until it is recomputed
    assert_eq!(crc32(b"IEND"), 0xAE42_6082);
}

// ----------------------------------------------------------------- cultures

/// A JSON number token, including what JSON cannot hold (NaN, infinities,
/// out-of-range exponents) and values of the wrong type.
fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (-2000.0f64..2000.0).prop_map(|v| format!("{v}")),
        2 => (0u32..1000).prop_map(|v| v.to_string()),
        1 => prop_oneof![
            Just("0"), Just("-0"), Just("-1"), Just("1e308"), Just("1e309"), Just("-1e400"), Just("1e-400"),
            Just("NaN"), Just("Infinity"), Just("-Infinity"), Just("18446744073709551616"), Just("1e5"), Just("100000.0001"),
            Just("\"5\""), Just("null"), Just("true"), Just("[]"), Just("{}"),
        ].prop_map(str::to_string),
    ]
}

fn maybe<S: Strategy<Value = String>>(p: f64, s: S) -> impl Strategy<Value = Option<String>> {
    prop::option::weighted(p, s)
}

fn soma() -> impl Strategy<Value = String> {
    (number(), number(), number(), number(), prop_oneof![Just("\"normal\""), Just("\"variance\""), Just("\"glia\""), Just("3")], any::<bool>())
        .prop_map(|(id, x, y, r, kind, with_kind)| {
            let kind = if with_kind { format!(r#","kind":{kind}"#) } else { String::new() };
            format!(r#"{{"id":{id},"x_um":{x},"y_um":{y},"radius_um":{r}{kind}}}"#)
        })
}

fn point() -> impl Strategy<Value = String> {
    (number(), number()).prop_map(|(x, y)| format!("[{x},{y}]"))
}

/// A culture document assembled from random parts: mostly well formed, with
/// any value possibly out of range or of the wrong type, keys sometimes
/// missing or unknown, and the schema sometimes wrong.
fn culture_json() -> impl Strategy<Value = String> {
    (
        prop_oneof![8 => Just("selfwire.culture/1"), 1 => Just("selfwire.culture/2"), 1 => Just("")],
        prop::option::weighted(0.95, (number(), number())),
        prop::collection::vec(soma(), 0..6),
        maybe(0.4, (number(), number(), number(), number()).prop_map(|(a, p, w, ph)| format!(r#"{{"angle_deg":{a},"period_um":{p},"width_um":{w},"phase_um":{ph}}}"#))),
        maybe(0.3, prop::collection::vec(prop::collection::vec(point(), 0..5).prop_map(|v| format!(r#"{{"polygon_um":[{}]}}"#, v.join(","))), 0..3).prop_map(|v| v.join(","))),
        maybe(0.3, prop::collection::vec((number(), number(), number()).prop_map(|(x, y, r)| format!(r#"{{"x_um":{x},"y_um":{y},"agent":"A","rate":{r}}}"#)), 0..3).prop_map(|v| v.join(","))),
        maybe(0.3, number()),
        maybe(0.2, prop::collection::vec(prop::collection::vec(number(), 0..4).prop_map(|v| format!("[{}]", v.join(","))), 0..3).prop_map(|v| v.join(","))),
        maybe(0.05, Just("\"colour\":1".to_string())),
    )
        .prop_map(|(schema, size, somata, stripes, barriers, sources, background, groups, extra)| {
            let mut parts = vec![format!(r#""schema":"{schema}""#)];
            if let Some((w, h)) = size {
                parts.push(format!(r#""size_um":[{w},{h}]"#));
            }
            parts.push(format!(r#""somata":[{}]"#, somata.join(",")));
            if let Some(s) = stripes {
                parts.push(format!(r#""stripes":{s}"#));
            }
            if let Some(b) = barriers {
                parts.push(format!(r#""barriers":[{b}]"#));
            }
            if let Some(s) = sources {
                parts.push(format!(r#""sources":[{s}]"#));
            }
            if let Some(a) = background {
                parts.push(format!(r#""background":{{"A":{a}}}"#));
            }
            if let Some(g) = groups {
                parts.push(format!(r#""activity":{{"groups":[{g}]}}"#));
            }
            parts.extend(extra);
            format!("{{{}}}", parts.join(","))
        })
}

/// A valid culture with everything a culture can hold, as JSON bytes.
fn valid_culture_json() -> &'static [u8] {
    static TEXT: OnceLock<Vec<u8>> = OnceLock::new();
    TEXT.get_or_init(|| {
        let (mut c, _) = selfwire::sim::scenario::setup("barrier", "communication", 1, &Params::default()).unwrap();
        c.stripes = Some(selfwire::culture::Stripes { angle_deg: 30.0, period_um: 60.0, width_um: 20.0, phase_um: 3.0 });
        c.activity = Some(selfwire::culture::Activity { groups: vec![vec![c.somata[0].id]] });
        serde_json::to_vec_pretty(&c).unwrap()
    })
}

fn scratch() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| tempfile::tempdir().unwrap()).path()
}

/// A file in the scratch directory unique to this case (cases of different
/// targets run on parallel test threads).
fn scratch_file(stem: &str, ext: &str) -> PathBuf {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    scratch().join(format!("{stem}-{}.{ext}", N.fetch_add(1, Ordering::Relaxed)))
}

/// Load a culture file and check: a loaded culture satisfies the invariants
/// the simulator relies on, survives a write/read round trip unchanged, and
/// (on a small field) maps onto the lattice without a panic.
fn check_culture(text: Vec<u8>) -> Result<(), TestCaseError> {
    let p = scratch_file("culture", "json");
    std::fs::write(&p, &text).unwrap();
    let name = p.file_name().unwrap().to_string_lossy().to_string();
    let path = p.clone();
    let r = bounded(move || Culture::load(&path))?;
    match r {
        Ok(c) => {
            let [w, h] = c.size_um;
            prop_assert!(w.is_finite() && h.is_finite() && w > 0.0 && h > 0.0);
            for s in &c.somata {
                prop_assert!((0.0..=w).contains(&s.x_um) && (0.0..=h).contains(&s.y_um), "soma outside: {s:?}");
                prop_assert!(s.radius_um.is_finite() && s.radius_um > 0.0);
            }
            let mut ids: Vec<u32> = c.somata.iter().map(|s| s.id).collect();
            ids.sort_unstable();
            ids.dedup();
            prop_assert_eq!(ids.len(), c.somata.len(), "duplicate ids");
            if let Some(st) = c.stripes {
                prop_assert!(st.period_um > 0.0 && st.width_um > 0.0 && st.width_um <= st.period_um);
            }
            let back: Culture = serde_json::from_slice(&serde_json::to_vec(&c).unwrap()).unwrap();
            prop_assert_eq!(&back, &c);
            if w * h <= 4.0e6 {
                let prepared = bounded(move || selfwire::sim::Prepared::new(&c, &Params::default()).map(|_| ()))?;
                if let Err(e) = prepared {
                    prop_assert!(!e.to_string().contains('\n'), "{e}");
                }
            }
        }
        Err(e) => one_line_naming(&e, &name)?,
    }
    let _ = std::fs::remove_file(&p);
    Ok(())
}

proptest! {
    #![proptest_config(config(2048))]

    #[test]
    fn culture_json_assembled(text in culture_json()) {
        check_culture(text.into_bytes())?;
    }

    #[test]
    fn culture_json_mutated(muts in prop::collection::vec(mutation(), 1..5)) {
        let mut b = valid_culture_json().to_vec();
        for m in &muts {
            apply(&mut b, m);
        }
        check_culture(b)?;
    }
}

// --------------------------------------------------------------- parameters

/// A TOML value for a parameter: in range, at or just past the bounds,
/// non-finite, of the wrong type, or the `{ value, unit, origin }` form with
/// the right or a wrong unit or an unknown field.
fn param_value(k: usize) -> impl Strategy<Value = String> {
    let s = SPECS[k];
    let (lo, hi) = (s.min, s.max);
    let unit = s.unit;
    prop_oneof![
        4 => (0.0f64..1.0).prop_map(move |f| format!("{:?}", lo + f * (hi - lo))),
        2 => prop_oneof![
            Just(format!("{lo:?}")), Just(format!("{hi:?}")), Just(format!("{:?}", lo - 1.0)), Just(format!("{:?}", hi * 2.0 + 1.0)),
            Just("nan".to_string()), Just("inf".to_string()), Just("-inf".to_string()), Just("0".to_string()), Just("-0.0".to_string()),
            Just("1e400".to_string()), Just("3".to_string()), Just("2.5".to_string()), Just("\"5\"".to_string()), Just("true".to_string()),
            Just("[1, 2]".to_string()), Just("9223372036854775807".to_string()),
        ],
        2 => ((0.0f64..1.0), prop_oneof![Just(unit.to_string()), Just("a0".to_string()), Just(String::new())], any::<bool>(), any::<bool>())
            .prop_map(move |(f, u, origin, extra)| {
                let mut t = format!("{{ value = {:?}, unit = \"{u}\"", lo + f * (hi - lo));
                if origin { t.push_str(", origin = \"fuzz\""); }
                if extra { t.push_str(", colour = 1"); }
                t.push_str(" }");
                t
            }),
    ]
}

/// A parameter file: a few keys of the table (sometimes an unknown key or
/// section, or `energy.gamma0`), grouped into their sections.
fn params_toml() -> impl Strategy<Value = String> {
    let entry = prop_oneof![
        10 => (0..SPECS.len()).prop_flat_map(|k| param_value(k).prop_map(move |v| (SPECS[k].key.to_string(), v))),
        1 => prop_oneof![
            Just(("energy.gamma0".to_string(), "0.05".to_string())),
            Just(("energy.gamma0".to_string(), "-1".to_string())),
            Just(("energy.lc".to_string(), "3".to_string())),
            Just(("colour.red".to_string(), "1".to_string())),
        ],
    ];
    (prop::collection::vec(entry, 0..8), prop::option::weighted(0.05, Just("stray = 1\n")))
        .prop_map(|(entries, stray)| {
            let mut sections: std::collections::BTreeMap<String, Vec<String>> = Default::default();
            for (key, v) in entries {
                let (sec, name) = key.split_once('.').unwrap();
                sections.entry(sec.to_string()).or_default().push(format!("{name} = {v}"));
            }
            let mut out = stray.unwrap_or("").to_string();
            for (sec, lines) in sections {
                // A key drawn twice is a TOML error; keep that case too.
                out.push_str(&format!("[{sec}]\n{}\n", lines.join("\n")));
            }
            out
        })
}

fn check_params(text: Vec<u8>) -> Result<(), TestCaseError> {
    let p = scratch_file("params", "toml");
    std::fs::write(&p, &text).unwrap();
    let name = p.file_name().unwrap().to_string_lossy().to_string();
    let path = p.clone();
    let r = bounded(move || Params::load(&path))?;
    match r {
        Ok(params) => {
            for s in SPECS {
                let v = params.value(s.key).unwrap();
                prop_assert!(v.is_finite() && v >= s.min && v <= s.max, "{} = {v} outside [{}, {}]", s.key, s.min, s.max);
                prop_assert!(!s.integer || v.fract() == 0.0, "{} = {v} not whole", s.key);
            }
            let dmax = params.d_r.max(params.d_a).max(params.d_t);
            prop_assert!(dmax * params.dt_s / (params.a0_um * params.a0_um) <= 0.3 + 1e-12);
            prop_assert!(params.p0().iter().sum::<f64>() > 0.0);
            prop_assert_eq!(Params::from_json(&params.to_json()).unwrap(), params);
        }
        Err(e) => one_line_naming(&e, &name)?,
    }
    let _ = std::fs::remove_file(&p);
    Ok(())
}

proptest! {
    #![proptest_config(config(2048))]

    #[test]
    fn params_toml_assembled(text in params_toml()) {
        check_params(text.into_bytes())?;
    }

    #[test]
    fn params_toml_mutated(muts in prop::collection::vec(mutation(), 1..5)) {
        let mut b = DEFAULT_TOML.as_bytes().to_vec();
        for m in &muts {
            apply(&mut b, m);
        }
        check_params(b)?;
    }
}

// ----------------------------------------------------------------- manifest

/// Culture files a manifest may list: valid with stripes, valid without,
/// valid but never segmented (no `observed`), with no somata, invalid JSON,
/// and missing.
fn manifest_dir() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        use selfwire::culture::{Contacts, Histogram, Observed, Soma, SomaKind, Stripes};
        let d = tempfile::tempdir().unwrap();
        let mut c = Culture::new(400.0, 300.0);
        for (id, x) in [100.0, 300.0].into_iter().enumerate() {
            c.somata.push(Soma { id: id as u32, x_um: x, y_um: 150.0, radius_um: 6.0, kind: SomaKind::Normal });
        }
        let observed = Observed {
            connections: vec![],
            contacts: Contacts::Soma,
            connection_length_histogram: Histogram { bin_um: 25.0, counts: vec![] },
            alignment: None,
            neurite_length_um: 0.0,
            soma_count: 2,
        };
        let mut striped = c.clone();
        striped.stripes = Some(Stripes { angle_deg: 0.0, period_um: 50.0, width_um: 20.0, phase_um: 0.0 });
        striped.observed = Some(observed.clone());
        let mut plain = c.clone();
        plain.observed = Some(observed.clone());
        let mut empty = Culture::new(400.0, 300.0);
        empty.observed = Some(observed);
        for (name, culture) in [("striped.json", &striped), ("plain.json", &plain), ("unobserved.json", &c), ("empty.json", &empty)] {
            std::fs::write(d.path().join(name), serde_json::to_vec(culture).unwrap()).unwrap();
        }
        std::fs::write(d.path().join("nan.json"), br#"{"schema":"selfwire.culture/1","size_um":[NaN,1],"somata":[]}"#).unwrap();
        d
    })
    .path()
}

fn toml_int() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (0u64..20).prop_map(|v| v.to_string()),
        1 => prop_oneof![Just("-1"), Just("0"), Just("18446744073709551615"), Just("9223372036854775807"), Just("1.5"), Just("nan"), Just("\"3\"")].prop_map(str::to_string),
    ]
}

fn manifest_toml() -> impl Strategy<Value = String> {
    let entry = (
        prop_oneof![
            Just("striped.json"), Just("striped.json"), Just("plain.json"), Just("unobserved.json"), Just("empty.json"),
            Just("nan.json"), Just("missing.json"), Just(""), Just("."),
        ],
        prop::option::weighted(0.5, prop_oneof![
            3 => (0.1f64..200.0).prop_map(|v| format!("{v:?}")),
            1 => prop_oneof![Just("0"), Just("-5"), Just("nan"), Just("inf"), Just("-inf"), Just("\"50\""), Just("1e400")].prop_map(str::to_string),
        ]),
        prop::option::weighted(0.03, Just("colour = 1")),
    )
        .prop_map(|(path, spacing, extra)| {
            let mut s = format!("[[culture]]\npath = \"{path}\"\n");
            if let Some(v) = spacing {
                s.push_str(&format!("spacing_um = {v}\n"));
            }
            if let Some(e) = extra {
                s.push_str(e);
                s.push('\n');
            }
            s
        });
    (prop::option::weighted(0.5, toml_int()), prop::option::weighted(0.5, toml_int()), prop::collection::vec(entry, 0..5))
        .prop_map(|(seed, reps, entries)| {
            let mut s = String::new();
            if let Some(v) = seed {
                s.push_str(&format!("seed = {v}\n"));
            }
            if let Some(v) = reps {
                s.push_str(&format!("replicates = {v}\n"));
            }
            s.push_str(&entries.concat());
            s
        })
}

fn check_manifest(text: Vec<u8>) -> Result<(), TestCaseError> {
    use selfwire::plan::validate::Manifest;
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let p = manifest_dir().join(format!("manifest-{}.toml", N.fetch_add(1, Ordering::Relaxed)));
    std::fs::write(&p, &text).unwrap();
    let path = p.clone();
    let r = bounded(move || Manifest::load(&path))?;
    match r {
        Ok(m) => {
            prop_assert!(m.entries.len() >= 2 && m.replicates >= 1);
            for (f, c, spacing) in &m.entries {
                prop_assert!(spacing.is_finite() && *spacing > 0.0, "{}: spacing {spacing}", f.display());
                prop_assert!(c.observed.is_some() && !c.somata.is_empty());
            }
        }
        // The error names the manifest or a culture file it lists (which a
        // mutation may have made absolute, e.g. `/lain.json`).
        Err(e) => {
            let s = e.to_string();
            prop_assert!(!s.contains('\n'), "multi-line error: {s:?}");
            let listed: Vec<String> = toml::from_str::<toml::Table>(&String::from_utf8_lossy(&text))
                .ok()
                .and_then(|t| t.get("culture").and_then(|c| c.as_array()).cloned())
                .unwrap_or_default()
                .iter()
                .filter_map(|c| c.get("path").and_then(|p| p.as_str()))
                .map(|p| manifest_dir().join(p).display().to_string())
                .collect();
            let named = s.contains(&*p.to_string_lossy()) || listed.iter().any(|f| s.starts_with(f.as_str()));
            prop_assert!(named, "error names neither the manifest nor a listed file: {s}");
        }
    }
    let _ = std::fs::remove_file(&p);
    Ok(())
}

proptest! {
    #![proptest_config(config(1024))]

    #[test]
    fn manifest_toml_assembled(text in manifest_toml()) {
        check_manifest(text.into_bytes())?;
    }

    #[test]
    fn manifest_toml_mutated(muts in prop::collection::vec(mutation(), 1..4)) {
        let mut b = b"seed = 3\nreplicates = 2\n[[culture]]\npath = \"striped.json\"\n[[culture]]\npath = \"plain.json\"\nspacing_um = 80\n".to_vec();
        for m in &muts {
            apply(&mut b, m);
        }
        check_manifest(b)?;
    }
}
