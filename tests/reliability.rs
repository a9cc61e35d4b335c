//! Integration tests: reliability. The table of bad inputs, each run through
//! the real binary by one `check` helper, and the loaders' property tests
//! (`fuzz`, which replace the earlier seeded mutation loops).

#[path = "fuzz/mod.rs"]
mod fuzz;

use crate::common::{root, selfwire, tiff_header, TWO_CELLS};
use std::path::Path;

/// A PNG whose (well-formed, correctly checksummed) header claims a `w` x
/// `h` 8-bit grey image, with no pixel data.
fn png_header(w: u32, h: u32) -> Vec<u8> {
    png_header_bits(w, h, 8)
}

/// [`png_header`] with `bits` per sample.
fn png_header_bits(w: u32, h: u32, bits: u8) -> Vec<u8> {
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[bits, 0, 0, 0, 0]);
    let mut b = b"\x89PNG\r\n\x1a\n".to_vec();
    b.extend_from_slice(&13u32.to_be_bytes());
    b.extend_from_slice(&ihdr);
    b.extend_from_slice(&fuzz::crc32(&ihdr).to_be_bytes());
    // An empty IDAT: the decoder reads the header up to the first one.
    b.extend_from_slice(&0u32.to_be_bytes());
    b.extend_from_slice(b"IDAT");
    b.extend_from_slice(&fuzz::crc32(b"IDAT").to_be_bytes());
    b.extend_from_slice(&0u32.to_be_bytes());
    b.extend_from_slice(b"IEND");
    b.extend_from_slice(&fuzz::crc32(b"IEND").to_be_bytes());
    b
}

/// A 64 x 64 8-bit grey TIFF whose resolution tags (unit centimetre) say
/// `px_per_cm` pixels per cm as the rational `n / d`.
fn tiff_with_resolution(n: u32, d: u32) -> Vec<u8> {
    use tiff::encoder::{colortype, Rational, TiffEncoder};
    use tiff::tags::ResolutionUnit;
    let mut buf = std::io::Cursor::new(Vec::new());
    {
        let mut enc = TiffEncoder::new(&mut buf).unwrap();
        let mut im = enc.new_image::<colortype::Gray8>(64, 64).unwrap();
        im.resolution(ResolutionUnit::Centimeter, Rational { n, d });
        im.write_data(&[40u8; 64 * 64]).unwrap();
    }
    buf.into_inner()
}

/// A `w` x `h` 8-bit grey PNG of one value.
fn grey_png(w: u32, h: u32) -> Vec<u8> {
    let img = image::GrayImage::from_pixel(w, h, image::Luma([30]));
    let mut out = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageLuma8(img).write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// A sample re-encoded as JPEG.
fn jpeg() -> Vec<u8> {
    let img = image::open(root().join("samples/brightfield_plain.png")).unwrap().into_luma8();
    let mut out = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageLuma8(img).write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}

/// Whether the tests run with root's permissions, which `chmod 000` does not stop.
fn is_root(dir: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    let probe = dir.join(".uid-probe");
    std::fs::write(&probe, b"").unwrap();
    let uid = std::fs::metadata(&probe).unwrap().uid();
    std::fs::remove_file(&probe).unwrap();
    uid == 0
}

/// Every bad input the table reads, written into `dir/in`.
fn write_inputs(dir: &Path) {
    let d = dir.join("in");
    std::fs::create_dir_all(&d).unwrap();
    let w = |name: &str, bytes: &[u8]| std::fs::write(d.join(name), bytes).unwrap();
    let samples = root().join("samples");
    let tif = std::fs::read(samples.join("phase_plain.tif")).unwrap();
    let mut png = std::fs::read(samples.join("brightfield_plain.png")).unwrap();
    let jpg = jpeg();

    // Images.
    w("empty.tif", b"");
    w("trunc.tif", &tif[..3000]);
    w("huge.tif", &tiff_header(100_000, 100_000, 8, 1));
    w("wide.tif", &tiff_header(20_000, 100, 8, 1));
    w("big.tif", &tiff_header(15_000, 15_000, 8, 1));
    w("huge.png", &png_header(100_000, 100_000));
    w("big.png", &png_header(15_000, 15_000));
    png[29] ^= 0xFF; // the IHDR chunk's CRC
    w("badcrc.png", &png);
    w("jpeg.tif", &jpg);
    w("truncjpeg.tif", &jpg[..jpg.len() / 3]);
    w("text.tif", b"hello, this is not an image\n");
    // 10^7 px/cm: 0.001 um/px; 10^-4 px/cm: 10^8 um/px.
    w("tinyres.tif", &tiff_with_resolution(10_000_000, 1));
    w("hugeres.tif", &tiff_with_resolution(1, 10_000));
    w("bit1.png", &png_header_bits(64, 64, 1));
    w("small.png", &grey_png(50, 50));
    w("tinycal.toml", b"[microscope.m]\nobjective = \"o\"\ncamera = \"c\"\num_per_px = 1e-3\n");

    // Cultures.
    let c = |name: &str, from: &str, to: &str| {
        assert!(TWO_CELLS.contains(from), "{from}");
        w(name, TWO_CELLS.replacen(from, to, 1).as_bytes());
    };
    w("good.json", TWO_CELLS.as_bytes());
    w("empty.json", b"");
    c("nan.json", r#""x_um": 180"#, r#""x_um": NaN"#);
    c("inf.json", "[600, 400]", "[Infinity, 400]");
    c("ninf.json", r#""radius_um": 6"#, r#""radius_um": -Infinity"#);
    c("bigexp.json", r#""y_um": 200"#, r#""y_um": 1e999"#);
    c("negradius.json", r#""radius_um": 6"#, r#""radius_um": -6"#);
    c("zeroradius.json", r#""radius_um": 6"#, r#""radius_um": 0"#);
    c("zerosize.json", "[600, 400]", "[0, 400]");
    c("negsize.json", "[600, 400]", "[600, -400]");
    c("outside.json", r#""x_um": 420"#, r#""x_um": 4200"#);
    c("period0.json", r#""period_um": 60"#, r#""period_um": 0"#);
    c("unknownkey.json", r#""somata""#, r#""colour": 1, "somata""#);
    c("hugefield.json", "[600, 400]", "[100000, 100000]");
    c("bigfield.json", "[600, 400]", "[60000, 60000]");
    c("bigradius.json", r#""radius_um": 6"#, r#""radius_um": 1e6"#);
    c("hugeperiod.json", r#""period_um": 60"#, r#""period_um": 1e300"#);
    c("hugeangle.json", r#""angle_deg": 0"#, r#""angle_deg": 1e300"#);
    c("farx.json", r#""x_um": 420"#, r#""x_um": 1e308"#);
    w("nosomata.json", br#"{"schema": "selfwire.culture/1", "size_um": [600, 400], "somata": []}"#);
    // 10^6 somata on a 50 x 50 mm field.
    let mut m = String::from(r#"{"schema":"selfwire.culture/1","size_um":[50000,50000],"somata":["#);
    for i in 0..1_000_000u32 {
        if i > 0 {
            m.push(',');
        }
        m.push_str(&format!(r#"{{"id":{i},"x_um":{},"y_um":{},"radius_um":5}}"#, (i % 1000) * 50, (i / 1000) * 50));
    }
    m.push_str("]}");
    w("million.json", m.as_bytes());

    // Model parameters (TOML).
    w("nan.toml", b"[energy]\nlc_um = nan\n");
    w("inf.toml", b"[energy]\nlc_um = inf\n");
    w("unknown.toml", b"[energy]\nlc = 3\n");
    w("zeroa0.toml", b"[lattice]\na0_um = 0\n");
    w("negstep.toml", b"[walker]\nstep_um = -5\n");
    w("broken.toml", b"[energy\nlc_um = 3\n");

    // Segmentation parameters (JSON).
    w("seg-nan.json", br#"{"soma_radius_min_um": NaN}"#);
    w("seg-zero.json", br#"{"soma_radius_min_um": 0}"#);
    w("seg-neg.json", br#"{"background_radius_um": -20}"#);
    w("seg-unknown.json", br#"{"soma_radius_um": 5}"#);
    w("seg-array.json", b"[1, 2]");

    // Validation manifests.
    w("nan-spacing.toml", b"[[culture]]\npath = \"seg.json\"\nspacing_um = nan\n[[culture]]\npath = \"seg.json\"\nspacing_um = 50\n");
    w("unknown-manifest.toml", b"replicas = 3\n[[culture]]\npath = \"seg.json\"\n");

    // A regular file, for output paths that lead through it.
    w("afile", b"not a directory\n");
}

/// Run `selfwire` with `args` (whitespace-separated; `{o}` is this case's
/// empty output directory) and assert a clean refusal: exit code 2, exactly
/// one line on stderr that names `file` and contains `problem`, no panic,
/// and nothing left in the output directory (neither outputs nor temporary
/// files).
fn check(dir: &Path, case: usize, args: &str, file: &str, problem: &str) {
    let out = format!("out{case}");
    std::fs::create_dir_all(dir.join(&out)).unwrap();
    let args = args.replace("{o}", &out);
    let argv: Vec<&str> = args.split_whitespace().collect();
    let o = selfwire(dir, &argv);
    let err = String::from_utf8_lossy(&o.stderr);
    let ctx = format!("`selfwire {args}`:\n{err}");
    assert_eq!(o.status.code(), Some(2), "exit code, {ctx}");
    assert!(!err.contains("panicked"), "panic, {ctx}");
    assert_eq!(err.trim_end().lines().count(), 1, "not one line, {ctx}");
    assert!(err.contains(file), "file {file:?} not named, {ctx}");
    assert!(err.contains(problem), "problem {problem:?} not stated, {ctx}");
    let left: Vec<_> = std::fs::read_dir(dir.join(&out)).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(left.is_empty(), "left behind {left:?}, {ctx}");
    let stray: Vec<_> = std::fs::read_dir(dir.join("in"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(stray.is_empty(), "temporary files left in in/: {stray:?}, {ctx}");
}

/// Run a command that must succeed (setting up valid inputs).
fn ok(dir: &Path, args: &str) {
    let argv: Vec<&str> = args.split_whitespace().collect();
    let o = selfwire(dir, &argv);
    assert!(o.status.success(), "`selfwire {args}`: {}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn bad_inputs_are_refused_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    write_inputs(dir);
    let sample = root().join("samples/phase_plain.tif");
    let sample = sample.to_str().unwrap();
    // A valid observed culture and its simulation, for compare and validate.
    ok(dir, &format!("segment {sample} -o in/seg.json"));
    ok(dir, "simulate --culture in/seg.json -o in/net.json");
    // Synthetic images with their truth, of two fields.
    ok(dir, "synth --random 4 --size 300,200 -o in/syn-300x200.tif --truth in/syn-300x200.json");
    ok(dir, "synth --random 4 --size 200,200 -o in/syn-200x200.tif --truth in/syn-200x200.json");
    let png = root().join("samples/brightfield_plain.png");
    let png = png.to_str().unwrap();
    // Observations and networks with values out of range, made from those.
    let edit = |from: &str, to: &str, f: &dyn Fn(&mut serde_json::Value)| {
        let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("in").join(from)).unwrap()).unwrap();
        f(&mut v);
        std::fs::write(dir.join("in").join(to), serde_json::to_vec(&v).unwrap()).unwrap();
    };
    edit("seg.json", "seg-align7.json", &|v| v["observed"]["alignment"] = serde_json::json!({"order_parameter": 7.0, "fraction_within_10deg": 0.5}));
    edit("net.json", "net-align5.json", &|v| v["replicates"][0]["alignment"] = serde_json::json!(5.0));
    edit("net.json", "net-norep.json", &|v| v["replicates"] = serde_json::json!([]));
    edit("net.json", "net-badfrom.json", &|v| {
        let to = v["culture"]["somata"][0]["id"].clone();
        let c = serde_json::json!({"from": 999999, "to": to, "contact": "soma", "t": 1.0, "length_um": 1.0, "walker": 0});
        v["replicates"][0]["connections"].as_array_mut().unwrap().insert(0, c);
    });
    // The same field, but soma 0 moved 100 um: a simulation of another culture.
    edit("net.json", "net-moved.json", &|v| {
        let s = &mut v["culture"]["somata"][0];
        let x = s["x_um"].as_f64().unwrap();
        s["x_um"] = serde_json::json!(if x > 250.0 { x - 100.0 } else { x + 100.0 });
    });

    #[rustfmt::skip]
    let table: Vec<(String, &str, &str)> = vec![
        // segment: images.
        (format!("segment in/empty.tif -o {{o}}/c.json --um-per-px 1"), "in/empty.tif", "empty file"),
        (format!("segment in/trunc.tif -o {{o}}/c.json --um-per-px 1"), "in/trunc.tif", "cannot decode TIFF"),
        (format!("segment in/huge.tif -o {{o}}/c.json --um-per-px 1"), "in/huge.tif", "image is 100000 x 100000 px; the limit is"),
        (format!("segment in/wide.tif -o {{o}}/c.json --um-per-px 1"), "in/wide.tif", "16384 px per edge"),
        (format!("segment in/big.tif -o {{o}}/c.json --um-per-px 1 --max-memory-gb 4"), "in/big.tif", "segmenting a 15000 x 15000 px image: needs ~14.02 GB of memory, limit is 4.00 GB"),
        (format!("segment in/huge.png -o {{o}}/c.json --um-per-px 1"), "in/huge.png", "image is 100000 x 100000 px; the limit is"),
        (format!("segment in/big.png -o {{o}}/c.json --um-per-px 1 --max-memory-gb 4"), "in/big.png", "segmenting a 15000 x 15000 px image: needs ~"),
        (format!("segment in/badcrc.png -o {{o}}/c.json --um-per-px 1"), "in/badcrc.png", "CRC error"),
        (format!("segment in/truncjpeg.tif -o {{o}}/c.json --um-per-px 1"), "in/truncjpeg.tif", "truncated JPEG"),
        (format!("segment in/jpeg.tif -o {{o}}/c.json"), "in/jpeg.tif", "states no pixel size"),
        (format!("segment in/text.tif -o {{o}}/c.json --um-per-px 1"), "in/text.tif", "not a TIFF, PNG or JPEG"),
        (format!("segment in/missing.tif -o {{o}}/c.json --um-per-px 1"), "in/missing.tif", "No such file"),
        // segment: flags and parameters.
        (format!("segment {sample} -o {{o}}/c.json --um-per-px 0"), "--um-per-px", "must be in (0, 1000)"),
        (format!("segment {sample} -o {{o}}/c.json --um-per-px=-1"), "--um-per-px", "must be in (0, 1000)"),
        (format!("segment {sample} -o {{o}}/c.json --um-per-px nan"), "--um-per-px", "must be in (0, 1000)"),
        (format!("segment {sample} -o {{o}}/c.json --params in/seg-nan.json"), "in/seg-nan.json", "NaN is not a JSON number"),
        (format!("segment {sample} -o {{o}}/c.json --params in/seg-zero.json"), "in/seg-zero.json", "soma_radius_min_um = 0: must be in"),
        (format!("segment {sample} -o {{o}}/c.json --params in/seg-neg.json"), "in/seg-neg.json", "background_radius_um = -20"),
        (format!("segment {sample} -o {{o}}/c.json --params in/seg-unknown.json"), "in/seg-unknown.json", "unknown field `soma_radius_um`"),
        // segment: resource limits and outputs.
        (format!("segment {sample} -o {{o}}/c.json --max-pixels 1000"), "phase_plain.tif", "the limit is 16384 px per edge and 1000 px in all"),
        (format!("segment {sample} -o {{o}}/c.json --max-memory-gb 0.075"), "phase_plain.tif", "segmenting a 500 x 500 px image: needs ~0.08 GB of memory, limit is 0.07 GB"),
        (format!("segment {sample} -o {{o}}/c.json --max-memory-gb 0"), "--max-memory-gb", "must be in (0"),
        (format!("segment {sample} -o in/afile/c.json"), "in/afile/c.json", "Not a directory"),
        (format!("segment {sample} -o {{o}}/c.json --overlay in/afile/o.png"), "in/afile/o.png", "Not a directory"),
        (format!("segment {sample} -o {{o}}/c.json --swc in/afile/n.swc"), "in/afile/n.swc", "Not a directory"),
        (format!("segment {sample} -o {{o}}/c.json --overlay {{o}}/c.json"), "c.json", "-o and --overlay name the same file"),
        (format!("segment {sample} -o {{o}}/c.json --overlay in"), "in", "--overlay: is a directory"),
        // segment: pixel sizes under which a soma or a kernel would not fit, from every source.
        (format!("segment {png} -o {{o}}/c.json --um-per-px 0.001"), "brightfield_plain.png", "pixel size 0.001 um/px (from --um-per-px) is too small: background_radius_um (20 um) would be 20000 px"),
        (format!("segment {png} -o {{o}}/c.json --um-per-px 1e-300"), "brightfield_plain.png", "pixel size 1e-300 um/px (from --um-per-px) is too small"),
        (format!("segment {png} -o {{o}}/c.json --um-per-px 0.019"), "brightfield_plain.png", "background_radius_um (20 um) would be 1053 px, over the limit of 1024 px"),
        (format!("segment {png} -o {{o}}/c.json --microscope m --calibration in/tinycal.toml"), "brightfield_plain.png", "pixel size 0.001 um/px (from microscope m) is too small"),
        // A calibration file named with --calibration must exist, even when it is
        // the default path: only the default, when none is named, falls back to
        // the built-in copy (the working directory here has no calibration/).
        (format!("segment {png} -o {{o}}/c.json --microscope nikon-ti2-10x-orca-flash4 --calibration calibration/microscopes.toml"), "calibration/microscopes.toml", "No such file"),
        (format!("run {png} -o {{o}}/job --microscope nikon-ti2-10x-orca-flash4 --calibration calibration/microscopes.toml"), "calibration/microscopes.toml", "No such file"),
        (format!("segment {png} -o {{o}}/c.json --um-per-px 1 --calibration in/broken.toml"), "in/broken.toml", "invalid TOML"),
        ("segment in/tinyres.tif -o {o}/c.json".into(), "in/tinyres.tif", "pixel size 0.001 um/px (from the TIFF resolution tags) is too small"),
        ("segment in/hugeres.tif -o {o}/c.json".into(), "in/hugeres.tif", "the pixel size the file states (1e8 um/px, from the TIFF resolution tags) is out of range"),
        // segment: 1-bit PNGs are refused as 1-bit TIFFs are.
        ("segment in/bit1.png -o {o}/c.json --um-per-px 1".into(), "in/bit1.png", "unsupported bit depth 1 (8 or 16 bits per sample expected)"),
        (format!("segment {png} -o {{o}}/c.json --um-per-px 1 --pattern in/small.png"), "in/small.png", "the pattern image is 50 x 50 px but the culture image"),
        (format!("segment {png} -o {{o}}/c.json --um-per-px 1 --score in/small.png"), "in/small.png", "the label image is 50 x 50 px but"),
        ("segment in/syn-200x200.tif -o {o}/c.json --score in/syn-300x200.json".into(), "in/syn-300x200.json", "the truth's field is 300 x 200 um (300 x 200 px at 1 um/px) but in/syn-200x200.tif is 200 x 200 px"),
        (format!("segment {sample} -o {{o}}/c.json --params in/seg-array.json"), "in/seg-array.json", "expected a JSON object of segmentation parameters, found an array"),
        (format!("segment {sample} -o {{o}}/c.json --params {{\"soma_radius_um\":5}}"), "--params", "unknown field `soma_radius_um`"),
        // simulate: culture JSON.
        ("simulate --culture in/empty.json -o {o}/n.json".into(), "in/empty.json", "EOF while parsing"),
        ("simulate --culture in/nan.json -o {o}/n.json".into(), "in/nan.json", "NaN is not a JSON number"),
        ("simulate --culture in/inf.json -o {o}/n.json".into(), "in/inf.json", "infinity is not a JSON number"),
        ("simulate --culture in/ninf.json -o {o}/n.json".into(), "in/ninf.json", "infinity is not a JSON number"),
        ("simulate --culture in/bigexp.json -o {o}/n.json".into(), "in/bigexp.json", "number out of range"),
        ("simulate --culture in/negradius.json -o {o}/n.json".into(), "in/negradius.json", "somata[0].radius_um = -6: must be > 0"),
        ("simulate --culture in/zeroradius.json -o {o}/n.json".into(), "in/zeroradius.json", "somata[0].radius_um = 0: must be > 0"),
        ("simulate --culture in/zerosize.json -o {o}/n.json".into(), "in/zerosize.json", "size_um[0] = 0: must be > 0"),
        ("simulate --culture in/negsize.json -o {o}/n.json".into(), "in/negsize.json", "size_um[1] = -400: must be > 0"),
        ("simulate --culture in/outside.json -o {o}/n.json".into(), "in/outside.json", "somata[1].x_um = 4200: outside the field [0, 600]"),
        ("simulate --culture in/period0.json -o {o}/n.json".into(), "in/period0.json", "stripes.period_um = 0: must be > 0"),
        ("simulate --culture in/unknownkey.json -o {o}/n.json".into(), "in/unknownkey.json", "unknown field `colour`"),
        ("simulate --culture in/million.json -o {o}/n.json".into(), "in/million.json", "somata = 1000000 entries: at most 200000 somata"),
        ("simulate --culture in/nosomata.json -o {o}/n.json".into(), "in/nosomata.json", "somata = []: the culture has no somata to simulate"),
        ("simulate --culture in/bigradius.json -o {o}/n.json".into(), "in/bigradius.json", "somata[0].radius_um = 1e6: larger than the field"),
        ("simulate --culture in/hugeperiod.json -o {o}/n.json".into(), "in/hugeperiod.json", "stripes.period_um = 1e300: must be at most twice the field's diagonal"),
        ("simulate --culture in/hugeangle.json -o {o}/n.json".into(), "in/hugeangle.json", "stripes.angle_deg = 1e300: must be in [-360, 360]"),
        ("simulate --culture in/farx.json -o {o}/n.json".into(), "in/farx.json", "somata[1].x_um = 1e308: outside the field [0, 600]"),
        ("simulate --culture in/good.json -o {o}/n.json --render {o}/n.json".into(), "n.json", "-o and --render name the same file"),
        ("simulate --culture in/hugefield.json -o {o}/n.json".into(), "in/hugefield.json", "lattice of 10000 x 10000 sites for a 100000 x 100000 um field: needs 100040004 sites, limit is 50000000 sites"),
        ("simulate --culture in/bigfield.json --max-memory-gb 1 -o {o}/n.json".into(), "in/bigfield.json", "(36024004 lattice sites): needs ~4.39 GB of memory, limit is 1.00 GB"),
        // simulate: parameter TOML.
        ("simulate --culture in/good.json --params in/nan.toml -o {o}/n.json".into(), "in/nan.toml", "energy.lc_um = NaN: must be a finite number"),
        ("simulate --culture in/good.json --params in/inf.toml -o {o}/n.json".into(), "in/inf.toml", "energy.lc_um = inf: must be a finite number"),
        ("simulate --culture in/good.json --params in/unknown.toml -o {o}/n.json".into(), "in/unknown.toml", "energy.lc = 3: unknown parameter"),
        ("simulate --culture in/good.json --params in/zeroa0.toml -o {o}/n.json".into(), "in/zeroa0.toml", "lattice.a0_um = 0: out of range"),
        ("simulate --culture in/good.json --params in/negstep.toml -o {o}/n.json".into(), "in/negstep.toml", "walker.step_um = -5: out of range"),
        ("simulate --culture in/good.json --params in/broken.toml -o {o}/n.json".into(), "in/broken.toml", "invalid TOML"),
        // simulate: resource limits and outputs.
        ("simulate --culture in/good.json --max-memory-gb 0.01 -o {o}/n.json".into(), "in/good.json", "needs ~0.07 GB of memory, limit is 0.01 GB"),
        ("simulate --culture in/good.json -o in/afile/n.json".into(), "in/afile/n.json", "Not a directory"),
        ("simulate --culture in/good.json -o {o}/n.json --render in/afile/n.png".into(), "in/afile/n.png", "Not a directory"),
        ("simulate --culture in/good.json -o {o}/n.json --swc in/afile/n.swc".into(), "in/afile/n.swc", "Not a directory"),
        // compare.
        ("compare in/nan.json in/net.json -o {o}/c.json".into(), "in/nan.json", "NaN is not a JSON number"),
        ("compare in/seg.json in/empty.json -o {o}/c.json".into(), "in/empty.json", "EOF while parsing"),
        ("compare in/seg.json in/good.json -o {o}/c.json".into(), "in/good.json", "the simulated side must be a network"),
        ("compare in/seg.json in/net.json -o {o}/c.json --bin-um 0".into(), "--bin-um", "must be > 0"),
        ("compare in/seg.json in/net.json -o in/afile/c.json --plot {o}/h.png".into(), "in/afile/c.json", "Not a directory"),
        ("compare in/seg.json in/net.json -o {o}/c.json --plot in/afile/h.png".into(), "in/afile/h.png", "Not a directory"),
        ("compare in/seg.json in/net.json -o {o}/c.json --resamples 100000000000".into(), "--resamples", "must be between 1 and 1000000"),
        ("compare in/seg-align7.json in/net.json -o {o}/c.json".into(), "in/seg-align7.json", "observed.alignment.order_parameter = 7: must be in [-1, 1]"),
        ("compare in/seg.json in/net-align5.json -o {o}/c.json".into(), "in/net-align5.json", "replicates[0].alignment = 5: must be in [-1, 1]"),
        ("compare in/seg.json in/net-norep.json -o {o}/c.json".into(), "in/net-norep.json", "the network has no replicates"),
        ("compare in/seg.json in/net-badfrom.json -o {o}/c.json".into(), "in/net-badfrom.json", "connections[0].from = 999999: no soma has this id"),
        ("compare in/seg.json in/net-moved.json -o {o}/c.json".into(), "in/seg.json and in/net-moved.json", "not the same culture"),
        // synth: networks are checked as compare checks them.
        ("synth --network in/net-align5.json -o {o}/s.tif --truth {o}/s.json".into(), "in/net-align5.json", "replicates[0].alignment = 5: must be in [-1, 1]"),
        ("synth --network in/net-norep.json -o {o}/s.tif --truth {o}/s.json".into(), "in/net-norep.json", "the network has no replicates"),
        ("synth --network in/net-badfrom.json -o {o}/s.tif --truth {o}/s.json".into(), "in/net-badfrom.json", "connections[0].from = 999999: no soma has this id"),
        ("synth --culture in/bigradius.json -o {o}/s.tif --truth {o}/s.json".into(), "in/bigradius.json", "somata[0].radius_um = 1e6"),
        ("synth --random 3 --size 100,100 -o {o}/s.tif --truth {o}/s.tif".into(), "s.tif", "-o and --truth name the same file"),
        // synth: --stripes are checked against the field they are drawn on, a
        // culture's as --size's (a 600 x 400 um field allows periods up to 1442 um).
        ("synth --random 3 --size 600,400 --stripes 0,1500,20 -o {o}/s.tif --truth {o}/s.json".into(), "--stripes", "stripes.period_um = 1500: must be at most twice the field's diagonal"),
        ("synth --culture in/good.json --stripes 0,1500,20 -o {o}/s.tif --truth {o}/s.json".into(), "in/good.json", "stripes.period_um = 1500: must be at most twice the field's diagonal"),
        ("synth --network in/net.json --stripes 0,60,20 -o {o}/s.tif --truth {o}/s.json".into(), "--network", "cannot be used with"),
        // bench.
        ("bench segment --repeats 0".into(), "--repeats", "must be between 1 and 1000"),
        // plan.
        ("plan in/nan.json --spacings 5 --replicates 1 -o {o}/p.json".into(), "in/nan.json", "NaN is not a JSON number"),
        ("plan in/period0.json --spacings 5 --replicates 1 -o {o}/p.json".into(), "in/period0.json", "stripes.period_um = 0"),
        ("plan in/million.json --spacings 5 --replicates 1 -o {o}/p.json".into(), "in/million.json", "at most 200000 somata"),
        // Refused before any unit runs, not when the first unit builds its lattice.
        ("plan in/hugefield.json --spacings 50,100 --replicates 1 -o {o}/p.json".into(), "in/hugefield.json", "needs 100040004 sites, limit is 50000000 sites"),
        ("plan in/good.json --spacings 5 --replicates 1 --params in/unknown.toml -o {o}/p.json".into(), "in/unknown.toml", "unknown parameter"),
        ("plan in/good.json --spacings 0 --replicates 1 -o {o}/p.json".into(), "--spacings", "must be > 0"),
        ("plan in/good.json --spacings 5 --replicates 1 -o in/afile/p.json".into(), "in/afile/p.json", "Not a directory"),
        // validate.
        ("validate in/nan-spacing.toml -o {o}/v.json".into(), "in/nan-spacing.toml", "culture[0].spacing_um = NaN"),
        ("validate in/unknown-manifest.toml -o {o}/v.json".into(), "in/unknown-manifest.toml", "unknown field `replicas`"),
    ];
    for (k, (args, file, problem)) in table.iter().enumerate() {
        check(dir, k, args, file, problem);
    }

    // An output directory without permissions. Root ignores them, so there
    // the cases above that write under a regular file stand in for it.
    if is_root(dir) {
        eprintln!("reliability: running as root; chmod 000 does not block writes, unreadable-directory cases skipped");
        return;
    }
    use std::os::unix::fs::PermissionsExt;
    let locked = dir.join("locked");
    std::fs::create_dir(&locked).unwrap();
    std::fs::set_permissions(&locked, std::fs::Permissions::from_mode(0o000)).unwrap();
    let cases = [
        format!("segment {sample} -o locked/c.json"),
        "simulate --culture in/good.json -o locked/n.json".to_string(),
        "simulate --culture in/good.json -o {o}/n.json --render locked/n.png".to_string(),
        "compare in/seg.json in/net.json -o locked/c.json".to_string(),
        "plan in/good.json --spacings 5 --replicates 1 -o locked/p.json".to_string(),
    ];
    for (k, args) in cases.iter().enumerate() {
        check(dir, 1000 + k, args, "locked/", "Permission denied");
    }
    std::fs::set_permissions(&locked, std::fs::Permissions::from_mode(0o755)).unwrap();
    assert_eq!(std::fs::read_dir(&locked).unwrap().count(), 0, "files left in the locked directory");
}

/// A command whose extra output cannot be written (a directory in its way)
/// leaves the existing main output as it was: every output is staged, and
/// none is renamed into place unless all could be.
#[test]
fn a_failing_extra_output_leaves_existing_outputs_untouched() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::create_dir(dir.join("somedir")).unwrap();
    std::fs::write(dir.join("good.json"), TWO_CELLS).unwrap();
    let png = root().join("samples/brightfield_plain.png");
    let png = png.to_str().unwrap();
    ok(dir, &format!("segment {png} --um-per-px 1 -o seg.json"));
    ok(dir, "simulate --culture seg.json -o sim.json");
    let cases = [
        (format!("segment {png} --um-per-px 1 -o out.json --overlay somedir"), "out.json", "--overlay"),
        ("simulate --culture good.json -o net.json --render somedir".to_string(), "net.json", "--render"),
        ("compare seg.json sim.json -o cmp.json --plot somedir".to_string(), "cmp.json", "--plot"),
        ("synth --random 3 --size 100,100 -o img.tif --truth somedir".to_string(), "img.tif", "--truth"),
    ];
    for (args, main, flag) in cases {
        std::fs::write(dir.join(main), b"ORIGINAL\n").unwrap();
        let argv: Vec<&str> = args.split_whitespace().collect();
        let o = selfwire(dir, &argv);
        crate::common::assert_bad_input(&o, &format!("somedir: {flag}: is a directory"));
        assert_eq!(std::fs::read(dir.join(main)).unwrap(), b"ORIGINAL\n", "`selfwire {args}` replaced {main}");
        assert_eq!(std::fs::read_dir(dir.join("somedir")).unwrap().count(), 0, "`selfwire {args}` wrote into somedir");
    }
    let stray: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).filter(|n| n.starts_with('.')).collect();
    assert!(stray.is_empty(), "temporary files left: {stray:?}");
}

/// `synth --culture C --stripes ...` draws the culture on the stripes given
/// (they replace its own), not on its own with the flag silently dropped.
#[test]
fn synth_stripes_replace_a_given_cultures_own() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::write(dir.join("good.json"), TWO_CELLS).unwrap();
    ok(dir, "synth --culture good.json --stripes 30,80,25,5 -o s.tif --truth s.json");
    let t: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("s.json")).unwrap()).unwrap();
    let st = &t["culture"]["stripes"];
    assert_eq!((st["angle_deg"].as_f64(), st["period_um"].as_f64(), st["width_um"].as_f64(), st["phase_um"].as_f64()), (Some(30.0), Some(80.0), Some(25.0), Some(5.0)), "{st}");
    assert_eq!(t["culture"]["size_um"], serde_json::json!([600.0, 400.0]));
}

/// `scenario run -o DIR` treats DIR as `run -o DIR` does: new or empty, and
/// written whole; one holding other files (an earlier run's variants) is
/// refused before any work and left as it was, never mixed with new files.
#[test]
fn scenario_run_refuses_a_non_empty_output_dir() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let listing = |d: &str| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir.join(d)).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).collect();
        v.sort();
        v
    };
    std::fs::create_dir(dir.join("old")).unwrap();
    std::fs::write(dir.join("old/stale.net.json"), b"OLD\n").unwrap();
    let o = selfwire(dir, &["scenario", "run", "two-cell", "--seeds", "1", "-o", "old"]);
    crate::common::assert_bad_input(&o, "old: exists and is not empty; choose a new output directory");
    assert_eq!(listing("old"), ["stale.net.json"]);
    assert_eq!(std::fs::read(dir.join("old/stale.net.json")).unwrap(), b"OLD\n");
    // An empty DIR and a new one are written whole.
    std::fs::create_dir(dir.join("empty")).unwrap();
    ok(dir, "scenario run two-cell --seeds 1 -o empty");
    ok(dir, "scenario run two-cell --seeds 1 -o new");
    assert_eq!(listing("empty"), ["default.net.json", "summary.json"]);
    assert_eq!(listing("new"), listing("empty"));
    // Running again into a finished DIR is refused as well.
    let o = selfwire(dir, &["scenario", "run", "two-cell", "--seeds", "1", "-o", "new"]);
    crate::common::assert_bad_input(&o, "new: exists and is not empty");
    // No staging folder is left beside them.
    assert_eq!(listing("."), ["empty", "new", "old"]);
    // A link to an empty folder: the folder is written, the link kept.
    std::fs::create_dir(dir.join("target")).unwrap();
    std::os::unix::fs::symlink("target", dir.join("link")).unwrap();
    ok(dir, "scenario run two-cell --seeds 1 -o link");
    assert!(std::fs::symlink_metadata(dir.join("link")).unwrap().file_type().is_symlink());
    assert_eq!(listing("target"), listing("new"));
    assert_eq!(listing("link"), listing("new"));
    // A dangling link is refused before any work.
    std::os::unix::fs::symlink("nowhere", dir.join("dangling")).unwrap();
    let o = selfwire(dir, &["scenario", "run", "two-cell", "--seeds", "1", "-o", "dangling"]);
    crate::common::assert_bad_input(&o, "dangling: --output: a symbolic link to no folder");
    std::fs::remove_file(dir.join("dangling")).unwrap();
    // `.` cannot be replaced by a finished folder: refused before any work,
    // naming the flag.
    std::fs::create_dir(dir.join("here")).unwrap();
    let o = selfwire(&dir.join("here"), &["scenario", "run", "two-cell", "--seeds", "1", "-o", "."]);
    crate::common::assert_bad_input(&o, "--output: name the directory");
    assert_eq!(listing("here"), Vec::<String>::new());
    assert_eq!(listing("."), ["empty", "here", "link", "new", "old", "target"]);
}

#[test]
fn a_jpeg_named_tif_is_read_by_its_content() {
    // The format comes from the file's first bytes, not its name: a JPEG
    // saved as .tif segments (it is refused above only for lacking a pixel
    // size, and when truncated the error says JPEG, not TIFF).
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("photo.tif"), jpeg()).unwrap();
    ok(tmp.path(), "segment photo.tif --um-per-px 1 -o c.json");
    let c = selfwire::Culture::load(&tmp.path().join("c.json")).unwrap();
    assert!(!c.somata.is_empty());
}

/// A reader that goes away (`selfwire ... | head`) ends the process the
/// Unix way, without a panic message.
#[test]
fn closed_stdout_is_not_a_panic() {
    use std::process::{Command, Stdio};
    for _ in 0..3 {
        let mut child = Command::new(crate::common::bin()).args(["scenario", "list"]).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("panicked"), "stderr: {err}");
    }
}
