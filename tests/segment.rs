//! Segmentation and synthesis, end to end through the binary: accuracy on
//! the synthetic samples (the issue's figures), stripes, determinism, pixel
//! size sources, bad input, and the real-image validation (skipped when
//! `../shared/data/real/` is absent).

use crate::common::{assert_bad_input, real_data, root, selfwire, tiff_header};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn samples() -> PathBuf {
    root().join("samples")
}

fn json(p: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

/// Segment `image` with `extra` flags, scoring against `truth`; returns
/// (scores, culture).
fn segment_scored(dir: &Path, image: &Path, truth: &Path, extra: &[&str]) -> (Value, Value) {
    let out = dir.join("c.json");
    let mut args = vec!["segment", image.to_str().unwrap(), "-o", out.to_str().unwrap(), "--score", truth.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = selfwire(dir, &args);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let scores: Value = serde_json::from_slice(&o.stdout).unwrap();
    (scores, json(&out))
}

const SAMPLES: &[(&str, &str, &[&str])] = &[
    ("phase_plain.tif", "phase_plain.truth.json", &[]),
    ("phase_stripes.tif", "phase_stripes.truth.json", &[]),
    ("fluo_plain.tif", "fluo_plain.truth.json", &[]),
    ("dhm_stripes.tif", "dhm_stripes.truth.json", &[]),
    ("brightfield_plain.png", "brightfield_plain.truth.json", &["--um-per-px", "1"]),
];

/// The issue's accuracy figures on the sample set. Expected (README):
/// soma F1 >= 0.95 on average and >= 0.93 on each; stripes within 2% and
/// 2 degrees; none on plain cultures; alignment within 0.05; connection F1
/// >= 0.80 on average (measured 0.805: 0.918, 0.898, 0.680, 0.800, 0.731).
#[test]
fn accuracy_on_synthetic_samples() {
    let dir = tempfile::tempdir().unwrap();
    let (mut soma, mut conn) = (Vec::new(), Vec::new());
    for (img, truth, extra) in SAMPLES {
        let (s, c) = segment_scored(dir.path(), &samples().join(img), &samples().join(truth), extra);
        let f = s["somata"]["f1"].as_f64().unwrap();
        assert!(f >= 0.93, "{img}: soma F1 {f}");
        soma.push(f);
        conn.push(s["connections"]["f1"].as_f64().unwrap());
        let st = &s["stripes"];
        if st["truth"].is_null() {
            assert!(c["stripes"].is_null(), "{img}: stripes invented on a plain culture: {}", c["stripes"]);
            assert!(c["observed"]["alignment"].is_null());
        } else {
            let pe = st["period_rel_error"].as_f64().unwrap_or(1.0);
            let ae = st["angle_error_deg"].as_f64().unwrap_or(90.0);
            assert!(pe < 0.02, "{img}: period error {pe}");
            assert!(ae < 2.0, "{img}: angle error {ae}");
            let al = s["alignment_error"].as_f64().unwrap();
            assert!(al < 0.05, "{img}: alignment error {al}");
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(mean(&soma) >= 0.95, "mean soma F1 {soma:?}");
    assert!(mean(&conn) >= 0.80, "mean connection F1 {conn:?}");
}

/// Fresh random cultures (not the samples): the method, not the set.
#[test]
fn accuracy_on_fresh_random_cultures() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut soma = Vec::new();
    for (seed, look, stripes) in [(7u64, "phase", None), (8, "fluorescence", Some("75,80,25")), (9, "dhm", None)] {
        let seed_s = seed.to_string();
        let mut args = vec!["synth", "--random", "40", "--size", "400,400", "--seed", &seed_s, "--look", look, "-o", "r.tif", "--truth", "r.json"];
        if let Some(s) = stripes {
            args.extend_from_slice(&["--stripes", s]);
        }
        let o = selfwire(d, &args);
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
        let (s, c) = segment_scored(d, &d.join("r.tif"), &d.join("r.json"), &[]);
        soma.push(s["somata"]["f1"].as_f64().unwrap());
        if stripes.is_some() {
            assert!(s["stripes"]["period_rel_error"].as_f64().unwrap() < 0.02, "{s}");
            assert!(s["stripes"]["angle_error_deg"].as_f64().unwrap() < 2.0, "{s}");
        } else {
            assert!(c["stripes"].is_null());
        }
    }
    assert!(soma.iter().all(|&f| f >= 0.9), "{soma:?}");
}

#[test]
fn culture_file_has_schema_provenance_and_observed() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let img = samples().join("phase_stripes.tif");
    let o = selfwire(d, &["segment", img.to_str().unwrap(), "-o", "c.json", "--overlay", "o.png", "--swc", "n.swc"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let c = json(&d.join("c.json"));
    assert_eq!(c["schema"], "selfwire.culture/1");
    assert_eq!(c["version"], env!("CARGO_PKG_VERSION"));
    let p = &c["provenance"];
    assert_eq!(p["pixel_size_source"], "tiff-imagej");
    assert!((p["um_per_px"].as_f64().unwrap() - 1.0).abs() < 1e-6);
    assert_eq!(p["image_sha256"].as_str().unwrap().len(), 64);
    assert!(p["params"]["segment"]["soma_radius_min_um"].is_number());
    let obs = &c["observed"];
    assert_eq!(obs["soma_count"].as_u64().unwrap() as usize, c["somata"].as_array().unwrap().len());
    let hist: u64 = obs["connection_length_histogram"]["counts"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(hist as usize, obs["connections"].as_array().unwrap().len());
    assert!(obs["alignment"]["order_parameter"].is_number());
    // The culture is one the simulator accepts.
    selfwire::Culture::load(&d.join("c.json")).unwrap();
    // Overlay: a PNG of the image's size. SWC: one type-1 node per soma.
    let ov = image::open(d.join("o.png")).unwrap();
    assert_eq!((ov.width(), ov.height()), (500, 500));
    let swc = std::fs::read_to_string(d.join("n.swc")).unwrap();
    let rows: Vec<Vec<&str>> = swc.lines().filter(|l| !l.starts_with('#')).map(|l| l.split_whitespace().collect()).collect();
    assert!(rows.iter().all(|r| r.len() == 7));
    assert_eq!(rows.iter().filter(|r| r[1] == "1").count(), c["somata"].as_array().unwrap().len());
    // Every parent precedes its child.
    for r in &rows {
        let (id, parent): (i64, i64) = (r[0].parse().unwrap(), r[6].parse().unwrap());
        assert!(parent == -1 || (parent >= 1 && parent < id), "{r:?}");
    }
}

#[test]
fn same_input_gives_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let img = samples().join("fluo_plain.tif");
    for out in ["a.json", "b.json"] {
        let o = selfwire(d, &["segment", img.to_str().unwrap(), "-o", out]);
        assert_eq!(o.status.code(), Some(0));
    }
    assert_eq!(std::fs::read(d.join("a.json")).unwrap(), std::fs::read(d.join("b.json")).unwrap());
}

/// The samples are what `selfwire synth` makes from the parameters in their
/// truth files: regenerating one gives the same bytes.
#[test]
fn samples_regenerate_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let t = json(&samples().join("phase_stripes.truth.json"));
    assert_eq!(t["schema"], "selfwire.synth-truth/1");
    let o = selfwire(d, &["synth", "--random", "50", "--size", "500,500", "--seed", "102", "--look", "phase", "--stripes", "30,60,20,7", "-o", "x.tif", "--truth", "x.json"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(d.join("x.tif")).unwrap(), std::fs::read(samples().join("phase_stripes.tif")).unwrap());
    assert_eq!(json(&d.join("x.json"))["culture"], t["culture"]);
}

#[test]
fn stripes_from_a_separate_pattern_image() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A pattern image alone (no cells), then a plain culture of the same field.
    let o = selfwire(d, &["synth", "--random", "0", "--size", "300,300", "--stripes", "45,50,15", "--stripe-contrast", "0.3", "--seed", "3", "-o", "pat.tif", "--truth", "pat.json"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let o = selfwire(d, &["synth", "--random", "20", "--size", "300,300", "--seed", "4", "-o", "cul.tif", "--truth", "cul.json"]);
    assert_eq!(o.status.code(), Some(0));
    let o = selfwire(d, &["segment", "cul.tif", "--pattern", "pat.tif", "-o", "c.json"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let c = json(&d.join("c.json"));
    let st = &c["stripes"];
    assert!((st["period_um"].as_f64().unwrap() - 50.0).abs() < 1.0, "{st}");
    let a = st["angle_deg"].as_f64().unwrap();
    assert!(selfwire::segment::score::axial_diff(a, 45.0) < 2.0, "{st}");
    assert!((st["width_um"].as_f64().unwrap() - 15.0).abs() < 3.0, "{st}");
    // Without the pattern the plain culture has none.
    let o = selfwire(d, &["segment", "cul.tif", "-o", "c2.json"]);
    assert_eq!(o.status.code(), Some(0));
    assert!(json(&d.join("c2.json"))["stripes"].is_null());
}

#[test]
fn pixel_size_sources_and_missing_pixel_size() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let png = samples().join("brightfield_plain.png");
    let calib = root().join("calibration/microscopes.toml");
    let o = selfwire(d, &["segment", png.to_str().unwrap(), "-o", "c.json", "--microscope", "nikon-ti2-10x-orca-flash4", "--calibration", calib.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let c = json(&d.join("c.json"));
    assert_eq!(c["provenance"]["pixel_size_source"], "microscope:nikon-ti2-10x-orca-flash4");
    assert_eq!(c["provenance"]["um_per_px"], 0.65);
    let o = selfwire(d, &["segment", png.to_str().unwrap(), "-o", "c2.json", "--um-per-px", "0.5"]);
    assert_eq!(o.status.code(), Some(0));
    assert_eq!(json(&d.join("c2.json"))["provenance"]["pixel_size_source"], "cli");
    // None given: a clear error saying how to give one, nothing written.
    let o = selfwire(d, &["segment", png.to_str().unwrap(), "-o", "c3.json"]);
    assert_bad_input(&o, "--um-per-px");
    assert!(!d.join("c3.json").exists());
    let o = selfwire(d, &["segment", png.to_str().unwrap(), "-o", "c3.json", "--microscope", "nope", "--calibration", calib.to_str().unwrap()]);
    assert_bad_input(&o, "nope");
    assert!(!d.join("c3.json").exists());
}

#[test]
fn bad_input_is_one_line_exit_2_nothing_written() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = std::fs::read(samples().join("phase_plain.tif")).unwrap();
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("text.tif", b"this is not an image\n".to_vec(), "not a TIFF"),
        ("empty.tif", Vec::new(), "empty"),
        ("truncated.tif", good[..good.len() / 3].to_vec(), "truncated.tif"),
        ("huge.tif", tiff_header(100_000, 100_000, 8, 1), "limit"),
        ("zero.tif", tiff_header(0, 10, 8, 1), "zero.tif"),
        ("float.tif", tiff_header(10, 10, 32, 3), "bit depth 32"),
        ("twelve.tif", tiff_header(10, 10, 12, 1), "twelve.tif"),
    ];
    for (name, bytes, needle) in cases {
        std::fs::write(d.join(name), &bytes).unwrap();
        let o = selfwire(d, &["segment", name, "-o", "out.json", "--um-per-px", "1", "--overlay", "o.png", "--swc", "s.swc"]);
        assert_bad_input(&o, needle);
        assert!(!d.join("out.json").exists() && !d.join("o.png").exists() && !d.join("s.swc").exists(), "{name}: output written");
    }
    // A truncated PNG as well.
    let png = std::fs::read(samples().join("brightfield_plain.png")).unwrap();
    std::fs::write(d.join("cut.png"), &png[..png.len() / 2]).unwrap();
    let o = selfwire(d, &["segment", "cut.png", "-o", "out.json", "--um-per-px", "1"]);
    assert_bad_input(&o, "cut.png");
    let o = selfwire(d, &["segment", "missing.tif", "-o", "out.json", "--um-per-px", "1"]);
    assert_bad_input(&o, "missing.tif");
    assert!(!d.join("out.json").exists());
}

#[test]
fn black_and_white_images_give_zero_somata() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for (name, v) in [("black.png", 0u8), ("white.png", 255u8)] {
        image::GrayImage::from_pixel(200, 150, image::Luma([v])).save(d.join(name)).unwrap();
        let o = selfwire(d, &["segment", name, "-o", "c.json", "--um-per-px", "1", "--overlay", "o.png"]);
        assert_eq!(o.status.code(), Some(0), "{name}: {}", String::from_utf8_lossy(&o.stderr));
        let c = json(&d.join("c.json"));
        assert_eq!(c["somata"].as_array().unwrap().len(), 0, "{name}");
        assert_eq!(c["observed"]["soma_count"], 0);
        assert!(c["stripes"].is_null());
    }
}

/// Golden culture for one sample (soma positions within 0.5 um, connections
/// equal). Rewrite on purpose with `REGENERATE=1`.
#[test]
fn golden_culture_of_phase_plain() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let img = samples().join("phase_plain.tif");
    let o = selfwire(d, &["segment", img.to_str().unwrap(), "-o", "c.json"]);
    assert_eq!(o.status.code(), Some(0));
    let got = json(&d.join("c.json"));
    let golden = root().join("tests/data/truth/phase_plain.culture.json");
    if std::env::var_os("REGENERATE").is_some() {
        // The image path is machine-specific; the golden file keeps it relative.
        let mut g = got.clone();
        g["provenance"]["image"] = Value::from("samples/phase_plain.tif");
        std::fs::create_dir_all(golden.parent().unwrap()).unwrap();
        std::fs::write(&golden, serde_json::to_string_pretty(&g).unwrap() + "\n").unwrap();
    }
    let want = json(&golden);
    let (gs, ws) = (got["somata"].as_array().unwrap(), want["somata"].as_array().unwrap());
    assert_eq!(gs.len(), ws.len());
    for (g, w) in gs.iter().zip(ws) {
        for k in ["x_um", "y_um", "radius_um"] {
            assert!((g[k].as_f64().unwrap() - w[k].as_f64().unwrap()).abs() < 0.5, "{g} vs {w}");
        }
    }
    assert_eq!(got["observed"]["connections"].as_array().unwrap().len(), want["observed"]["connections"].as_array().unwrap().len());
    let pairs = |v: &Value| v["observed"]["connections"].as_array().unwrap().iter().map(|c| (c["a"].as_u64(), c["b"].as_u64())).collect::<Vec<_>>();
    assert_eq!(pairs(&got), pairs(&want));
}

/// Real micrographs with manual soma labels: prints soma F1 per image (goal
/// >= 0.85; README records the figures). Not a gate: run with `--ignored`.
#[test]
#[ignore]
fn validate_real_soma_f1() {
    let Some(real) = real_data() else {
        eprintln!("skipped: ../shared/data/real/ is absent");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    for name in ["zy_RatNeuron2", "zy_D12_CS2"] {
        let img = real.join(format!("{name}_DHM5x.tif"));
        let labels = real.join(format!("{name}_GT_soma_labels.png"));
        if !img.exists() || !labels.exists() {
            eprintln!("skipped {name}: files absent");
            continue;
        }
        let (s, _) = segment_scored(dir.path(), &img, &labels, &["--um-per-px", "1", "--modality", "dhm"]);
        eprintln!("{name}: soma {}", s["somata"]);
        assert!(s["somata"]["f1"].as_f64().unwrap() > 0.0);
    }
}

/// The benchmark runner the `bench segment` subcommand calls (slow: a
/// 2048 x 2048 image; run with `--ignored`). No timing is asserted.
#[test]
#[ignore]
fn bench_runner_reports_both_sides() {
    let dir = tempfile::tempdir().unwrap();
    let r = selfwire::segment::bench::run(dir.path(), 2048, 1, None).unwrap();
    assert_eq!(r.image_px, [2048, 2048]);
    assert!(r.selfwire_seconds > 0.0 && r.selfwire_soma_f1 > 0.9, "{r:?}");
    eprintln!("{}", serde_json::to_string(&r).unwrap());
}

/// `synth --network`: replicate 0's surviving neurites and connections are
/// the truth; degenerated walkers are not drawn.
#[test]
fn synth_renders_a_simulated_network() {
    use selfwire::network::{Connection, Contact, Fate, LatticeInfo, Network, Replicate, WalkerRecord};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut c = selfwire::Culture::new(300.0, 200.0);
    for (i, x) in [60.0, 240.0, 150.0].into_iter().enumerate() {
        c.somata.push(selfwire::culture::Soma { id: i as u32, x_um: x, y_um: 100.0, radius_um: 7.0, kind: Default::default() });
    }
    let net = Network {
        schema: selfwire::network::NETWORK_SCHEMA.into(),
        version: selfwire::VERSION.into(),
        seed: 1,
        params: serde_json::json!({}),
        lattice: LatticeInfo { a0_um: 5.0, sites: [60, 40], max_soma_shift_um: 0.0, shared_cell_somata: vec![] },
        culture: c,
        replicates: vec![Replicate {
            replicate: 0,
            seed: 1,
            connections: vec![Connection { from: 0, to: 1, contact: Contact::Soma, t: 1.0, length_um: 180.0, walker: 0 }],
            walkers: vec![
                WalkerRecord::along(0, Fate::Connected, (0..=83).map(|k| [67.0 + 2.0 * k as f64, 100.0 + 20.0 * (k as f64 / 83.0 * 3.14).sin()]).collect()),
                WalkerRecord::along(2, Fate::Degenerated, vec![[150.0, 107.0], [150.0, 180.0]]),
            ],
            alignment: None,
            t_end_s: 1.0,
            stop: "quiescent".into(),
        }],
    };
    selfwire::io::write_json(&d.join("n.json"), &net).unwrap();
    let o = selfwire(d, &["synth", "--network", "n.json", "--seed", "2", "-o", "n.tif", "--truth", "t.json"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let t = json(&d.join("t.json"));
    assert_eq!(t["neurites_um"].as_array().unwrap().len(), 1);
    assert_eq!(t["culture"]["observed"]["connections"].as_array().unwrap().len(), 1);
    let (s, _) = segment_scored(d, &d.join("n.tif"), &d.join("t.json"), &[]);
    assert_eq!(s["somata"]["f1"], 1.0, "{s}");
    assert_eq!(s["connections"]["f1"], 1.0, "{s}");
}

/// Samples of a 16-bit grayscale TIFF.
fn tiff_u16(path: &Path) -> (u32, u32, Vec<u16>) {
    let mut d = tiff::decoder::Decoder::new(std::io::Cursor::new(std::fs::read(path).unwrap())).unwrap();
    let (w, h) = d.dimensions().unwrap();
    match d.read_image().unwrap() {
        tiff::decoder::DecodingResult::U16(v) => (w, h, v),
        _ => panic!("{}: not 16-bit", path.display()),
    }
}

/// `--page N` reads the N-th image of a multi-page TIFF: a two-page file
/// with a blank first page and a sample culture on the second.
#[test]
fn page_selects_an_image_of_a_multi_page_tiff() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (w, h, culture) = tiff_u16(&samples().join("phase_plain.tif"));
    let blank = vec![20_000u16; culture.len()];
    let mut bytes = std::io::Cursor::new(Vec::new());
    {
        let mut enc = tiff::encoder::TiffEncoder::new(&mut bytes).unwrap();
        enc.write_image::<tiff::encoder::colortype::Gray16>(w, h, &blank).unwrap();
        enc.write_image::<tiff::encoder::colortype::Gray16>(w, h, &culture).unwrap();
    }
    std::fs::write(d.join("two.tif"), bytes.into_inner()).unwrap();
    let somata = |args: &[&str]| -> usize {
        let o = selfwire(d, &[&["segment", "-o", "c.json", "--um-per-px", "1"], args].concat());
        assert_eq!(o.status.code(), Some(0), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
        let c = json(&d.join("c.json"));
        assert_eq!(c["provenance"]["params"]["page"], args.get(2).map_or(0, |p| p.parse::<u64>().unwrap()), "{args:?}");
        c["somata"].as_array().unwrap().len()
    };
    let want = somata(&[samples().join("phase_plain.tif").to_str().unwrap()]);
    assert!(want > 30, "{want}");
    assert_eq!(somata(&["two.tif"]), 0, "the first page is the default");
    assert_eq!(somata(&["two.tif", "--page", "0"]), 0);
    assert_eq!(somata(&["two.tif", "--page", "1"]), want, "page 1 is the culture");
    let o = selfwire(d, &["segment", "two.tif", "--page", "2", "-o", "c2.json", "--um-per-px", "1"]);
    assert_bad_input(&o, "fewer pages");
    assert!(!d.join("c2.json").exists());
}

/// A complete uncompressed little-endian palette TIFF of `w` x `h` indices
/// (`bits` per index) with colour map `cmap` (all reds, then greens, then
/// blues), ImageJ-style: one strip, no resolution tags.
fn palette_tiff(w: u32, h: u32, bits: u16, indices: &[u16], cmap: &[u16]) -> Vec<u8> {
    let data: Vec<u8> = match bits {
        8 => indices.iter().map(|&i| i as u8).collect(),
        16 => indices.iter().flat_map(|&i| i.to_le_bytes()).collect(),
        // Two 4-bit indices a byte (rows padded to a byte).
        _ => (0..h as usize)
            .flat_map(|y| {
                let row = &indices[y * w as usize..(y + 1) * w as usize];
                row.chunks(2).map(|p| (p[0] as u8) << 4 | p.get(1).map_or(0, |&v| v as u8)).collect::<Vec<u8>>()
            })
            .collect(),
    };
    let tags: Vec<(u16, u16, u32, u32)> = vec![
        (256, 4, 1, w),
        (257, 4, 1, h),
        (258, 3, 1, bits as u32),
        (259, 3, 1, 1),
        (262, 3, 1, 3),
        (273, 4, 1, 0), // strip offset, filled in below
        (277, 3, 1, 1),
        (278, 4, 1, h),
        (279, 4, 1, data.len() as u32),
        (320, 3, cmap.len() as u32, 0), // colour map offset, filled in below
    ];
    let ifd_len = 2 + 12 * tags.len() + 4;
    let cmap_at = 8 + ifd_len as u32;
    let data_at = cmap_at + 2 * cmap.len() as u32;
    let mut b = b"II*\0".to_vec();
    b.extend_from_slice(&8u32.to_le_bytes());
    b.extend_from_slice(&(tags.len() as u16).to_le_bytes());
    for (tag, ty, n, v) in tags {
        let v = match tag {
            273 => data_at,
            320 => cmap_at,
            _ => v,
        };
        b.extend_from_slice(&tag.to_le_bytes());
        b.extend_from_slice(&ty.to_le_bytes());
        b.extend_from_slice(&n.to_le_bytes());
        if ty == 3 && n == 1 {
            b.extend_from_slice(&(v as u16).to_le_bytes());
            b.extend_from_slice(&[0, 0]);
        } else {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    b.extend_from_slice(&0u32.to_le_bytes());
    cmap.iter().for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
    b.extend_from_slice(&data);
    b
}

/// Palette (indexed-colour) TIFFs, as ImageJ saves 8-bit images with a LUT:
/// a ramp LUT (grey or one colour) keeps the indices as intensities, an
/// inverting LUT inverts them, a colour table is mapped to RGB and reduced
/// like RGB; other index depths and a colour map of the wrong length are
/// refused with one line, exit 2, nothing written.
#[test]
fn palette_tiffs_decode_through_their_colour_map() {
    use selfwire::segment::load::{decode, Channel};
    let (w, h) = (4u32, 2u32);
    let idx: Vec<u16> = (0..w * h).map(|i| (i * 30) as u16).collect();
    let ramp: Vec<u16> = (0..256u32).map(|v| (v * 257) as u16).collect();
    let zeros = vec![0u16; 256];
    let decoded = |b: &[u8], ch: Channel| decode(Path::new("p.tif"), b, ch, 0).unwrap();
    // Grey ramp and a green-only ramp (ImageJ's "Green"): the indices.
    for cmap in [[ramp.clone(), ramp.clone(), ramp.clone()].concat(), [zeros.clone(), ramp.clone(), zeros.clone()].concat()] {
        let l = decoded(&palette_tiff(w, h, 8, &idx, &cmap), Channel::Mean);
        assert_eq!((l.image.w, l.image.h, l.bit_depth), (4, 2, 8));
        let want: Vec<f32> = idx.iter().map(|&i| i as f32 / 255.0).collect();
        assert_eq!(l.image.data, want);
    }
    // An inverting LUT: index 0 shows white.
    let inv: Vec<u16> = ramp.iter().rev().cloned().collect();
    let l = decoded(&palette_tiff(w, h, 8, &idx, &[inv.clone(), inv.clone(), inv].concat()), Channel::Mean);
    assert_eq!(l.image.data, idx.iter().map(|&i| 1.0 - i as f32 / 255.0).collect::<Vec<f32>>());
    // A colour table (luminance not monotone over the indices in use): RGB.
    let mut r = vec![0u16; 256];
    let mut g = vec![0u16; 256];
    let b = vec![0u16; 256];
    for (k, &i) in idx.iter().enumerate() {
        (r[i as usize], g[i as usize]) = (if k % 2 == 0 { 65535 } else { 0 }, if k % 2 == 0 { 0 } else { 13107 });
    }
    let file = palette_tiff(w, h, 8, &idx, &[r, g, b].concat());
    let mean = decoded(&file, Channel::Mean);
    let red = decoded(&file, Channel::R);
    for k in 0..8 {
        let (want_mean, want_red) = if k % 2 == 0 { (1.0 / 3.0, 1.0) } else { (0.2 / 3.0, 0.0) };
        assert!((mean.image.data[k] - want_mean).abs() < 1e-6 && red.image.data[k] == want_red, "pixel {k}");
    }
    // 16-bit indices with a 65,536-entry grey map.
    let big: Vec<u16> = (0..65536u32).map(|v| v as u16).collect();
    let idx16: Vec<u16> = (0..w * h).map(|i| (i * 9000) as u16).collect();
    let l = decoded(&palette_tiff(w, h, 16, &idx16, &[big.clone(), big.clone(), big].concat()), Channel::Mean);
    assert_eq!(l.bit_depth, 16);
    assert_eq!(l.image.data, idx16.iter().map(|&i| i as f32 / 65535.0).collect::<Vec<f32>>());

    // Through the command line, the refusals.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let small: Vec<u16> = (0..16u32).map(|v| (v * 4369) as u16).collect();
    let cases: [(&str, Vec<u8>, &str); 2] = [
        ("p4.tif", palette_tiff(w, h, 4, &idx.iter().map(|i| i % 16).collect::<Vec<_>>(), &[small.clone(), small.clone(), small].concat()), "4-bit indices"),
        ("short.tif", palette_tiff(w, h, 8, &idx, &ramp), "ColorMap has 256 values"),
    ];
    for (name, bytes, needle) in cases {
        std::fs::write(d.join(name), &bytes).unwrap();
        let o = selfwire(d, &["segment", name, "-o", "c.json", "--um-per-px", "1"]);
        assert_bad_input(&o, needle);
        assert!(String::from_utf8_lossy(&o.stderr).contains(name));
        assert!(!d.join("c.json").exists());
    }
    // A good one segments.
    std::fs::write(d.join("ok.tif"), palette_tiff(w, h, 8, &idx, &[ramp.clone(), ramp.clone(), ramp].concat())).unwrap();
    let o = selfwire(d, &["segment", "ok.tif", "-o", "c.json", "--um-per-px", "1"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn params_inline_score_schema_and_builtin_calibration() {
    // Run outside the source tree: no calibration/ in the working directory.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let img = samples().join("phase_plain.tif");
    let truth = samples().join("phase_plain.truth.json");
    // `--params` takes an inline JSON object, as the README shows.
    let (scores, c) = segment_scored(d, &img, &truth, &["--params", r#"{"side_branches": true}"#]);
    assert_eq!(c["observed"]["contacts"], "all", "inline --params not applied");
    assert_eq!(c["provenance"]["params"]["segment"]["side_branches"], true);
    // Segmentation draws no random numbers: the seed is stated as null.
    assert!(c["provenance"]["params"].get("seed").is_some_and(Value::is_null), "{}", c["provenance"]["params"]);
    // The scores carry schema, version and seed like every JSON output.
    assert_eq!(scores["schema"], "selfwire.segment-score/1");
    assert_eq!(scores["version"], env!("CARGO_PKG_VERSION"));
    assert!(scores.get("seed").is_some_and(Value::is_null));
    assert!(scores["somata"]["f1"].as_f64().unwrap() > 0.9, "{scores}");
    // --microscope without --calibration falls back to the built-in copy and says so.
    let png = samples().join("brightfield_plain.png");
    let o = selfwire(d, &["segment", png.to_str().unwrap(), "-o", "m.json", "--microscope", "nikon-ti2-10x-orca-flash4"]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let m = json(&d.join("m.json"));
    assert_eq!(m["provenance"]["um_per_px"], 0.65);
    assert_eq!(m["provenance"]["params"]["calibration"], "built-in calibration/microscopes.toml");
}

#[test]
fn synth_help_describes_every_flag() {
    let dir = tempfile::tempdir().unwrap();
    let o = selfwire(dir.path(), &["synth", "--help"]);
    assert_eq!(o.status.code(), Some(0));
    let help = String::from_utf8_lossy(&o.stdout).to_string();
    let lines: Vec<&str> = help.lines().collect();
    for flag in ["--bit-depth", "--debris-per-mm2", "--photons", "--illumination", "--stripe-contrast", "--look", "--um-per-px", "--seed", "--touching-fraction"] {
        let i = lines.iter().position(|l| l.trim_start().starts_with(flag)).unwrap_or_else(|| panic!("{flag} not in help:\n{help}"));
        // Long help puts the description on the next line; without one,
        // clap prints only the default there.
        let next = lines.get(i + 1).map(|l| l.trim()).unwrap_or("");
        assert!(!next.is_empty() && !next.starts_with('[') && !next.starts_with('-'), "{flag} has no description:\n{help}");
    }
}
