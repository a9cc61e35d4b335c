//! Integration tests: pipeline (report, plan, validate, calibrate).

use crate::common::{assert_bad_input, selfwire};
use crate::compare::{hand_culture, hand_network, observed_from, write};
use std::path::Path;

const CHROMIUM: &str = "/usr/bin/chromium";

#[test]
fn report_html_is_self_contained_and_shows_its_images_in_chromium() {
    let d = tempfile::tempdir().unwrap();
    let c = hand_culture();
    let net = hand_network(&c, 2, 3, 4);
    write(d.path(), "obs.json", &observed_from(&hand_network(&c, 1, 3, 1), 0));
    write(d.path(), "sim.json", &net);
    let out = selfwire(d.path(), &["compare", "obs.json", "sim.json", "-o", "cmp.json", "--report", "report.html"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let html = std::fs::read_to_string(d.path().join("report.html")).unwrap();
    // Self-contained: every image is a data URL, nothing is fetched.
    assert_eq!(html.matches("<img ").count(), 2);
    assert_eq!(html.matches("src=\"data:image/png;base64,").count(), 2);
    assert!(!html.contains("http://") && !html.contains("https://"));
    assert!(html.contains("Simulation seed 2"));
    if !Path::new(CHROMIUM).exists() {
        eprintln!("skipping the browser check: {CHROMIUM} not installed (apt-get install chromium)");
        return;
    }
    let script = crate::common::root().join("tests/peers/report_screenshot.sh");
    let shot = d.path().join("shot.png");
    let st = std::process::Command::new("bash")
        .arg(&script)
        .arg(d.path().join("report.html"))
        .arg(&shot)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let img = image::open(&shot).unwrap().to_rgb8();
    // The somata of the embedded network render are drawn in (200, 30, 30)
    // and the simulated bars in a light blue: both must be on the page.
    let count = |f: &dyn Fn(&image::Rgb<u8>) -> bool| img.pixels().filter(|p| f(p)).count();
    let red = count(&|p| p[0] > 170 && p[1] < 70 && p[2] < 70);
    let blue = count(&|p| p[2] > 180 && p[0] < 200 && p[0] + 20 < p[2]);
    assert!(red > 500, "soma pixels {red}: network image not shown");
    assert!(blue > 5000, "blue pixels {blue}: plots not shown");
}

#[test]
fn plan_and_calibrate_reject_bad_arguments() {
    let d = tempfile::tempdir().unwrap();
    let c = hand_culture();
    write(d.path(), "c.json", &c);
    write(d.path(), "empty.json", &selfwire::Culture::new(100.0, 100.0));
    write(d.path(), "obs.json", &observed_from(&hand_network(&c, 1, 3, 1), 0));
    std::fs::write(d.path().join("m.toml"), "seed = 1\n[[culture]]\npath = \"obs.json\"\n").unwrap();
    std::fs::write(d.path().join("bad.toml"), "seeds = 1\n").unwrap();
    let cases: [(&[&str], &str); 8] = [
        (&["plan", "c.json", "--spacings", "5,10", "--objective", "min-cost", "-o", "p.json"], "unknown objective"),
        (&["plan", "c.json", "--spacings", "5,abc", "-o", "p.json"], "--spacings"),
        (&["plan", "empty.json", "--spacings", "5,10", "-o", "p.json"], "no somata"),
        (&["plan", "missing.json", "--spacings", "5", "-o", "p.json"], "missing.json"),
        (&["calibrate", "obs.json", "--fit", "lc,colour", "-o", "p.json"], "--fit"),
        (&["calibrate", "c.json", "-o", "p.json"], "no \"observed\" block"),
        (&["validate", "m.toml", "-o", "p.json"], "at least two cultures"),
        (&["validate", "bad.toml", "-o", "p.json"], "bad.toml"),
    ];
    for (args, needle) in cases {
        let out = selfwire(d.path(), args);
        assert_bad_input(&out, needle);
        assert!(!d.path().join("p.json").exists(), "{args:?} wrote output");
    }
}

// ---- Tests on the real simulator ----

use selfwire::plan::knobs;
use selfwire::sim::Params;

/// `n` random somata on a `side` x `side` um field (the paper's stripes
/// figure: 80 cells on 200 x 200 a0), optionally with stripes.
fn random_culture(n: u32, side: f64, seed: u64) -> selfwire::Culture {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut c = selfwire::Culture::new(side, side);
    for id in 0..n {
        c.somata.push(selfwire::culture::Soma {
            id,
            x_um: rng.random_range(0.05 * side..0.95 * side),
            y_um: rng.random_range(0.05 * side..0.95 * side),
            radius_um: 6.0,
            kind: selfwire::culture::SomaKind::Normal,
        });
    }
    c
}

fn params_lc(lc_um: f64) -> Params {
    let mut p = Params::default();
    knobs::set_lc_um(&mut p, lc_um);
    p
}

fn simulate(c: &selfwire::Culture, p: &Params, seed: u64, reps: u64) -> selfwire::Network {
    selfwire::sim::simulate(c, p, seed, reps).expect("simulate")
}

fn json(d: &Path, name: &str) -> serde_json::Value {
    selfwire::io::read_json(&d.join(name)).unwrap()
}

/// Self-consistency: one culture, two seeds, alike (KS p > 0.05); L_c = 5 a0
/// against 50 a0, different (p < 0.01). 40 cells at the paper's density
/// (80 on 200 x 200 a0), 4 replicates per side: about 300 connections each,
/// which separates the two L_c by far (measured p < 1e-6) while the same
/// model gives p = 0.3-0.9 across seed pairs tried.
#[test]
fn simulations_compare_alike_across_seeds_and_apart_across_lc() {
    let d = tempfile::tempdir().unwrap();
    let c = random_culture(40, 1400.0, 1);
    let a0 = knobs::a0_um(&Params::default());
    let p = Params::default();
    write(d.path(), "s1.json", &simulate(&c, &p, 1, 4));
    write(d.path(), "s2.json", &simulate(&c, &p, 2, 4));
    write(d.path(), "lc5.json", &simulate(&c, &params_lc(5.0 * a0), 3, 4));
    write(d.path(), "lc50.json", &simulate(&c, &params_lc(50.0 * a0), 4, 4));
    let out = selfwire(d.path(), &["compare", "s1.json", "s2.json", "-o", "same.json"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let out = selfwire(d.path(), &["compare", "lc5.json", "lc50.json", "-o", "diff.json"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let same = json(d.path(), "same.json")["histogram"]["ks_p_value"].as_f64().unwrap();
    let diff = json(d.path(), "diff.json")["histogram"]["ks_p_value"].as_f64().unwrap();
    eprintln!("measured: KS p same model two seeds = {same:.4}, L_c 5 a0 vs 50 a0 = {diff:.3e}");
    assert!(same > 0.05, "same model, two seeds: KS p = {same}");
    assert!(diff < 0.01, "L_c 5 a0 vs 50 a0: KS p = {diff}");
}

/// The paper's stripes figure (stripes-80: 80 cells on 200 x 200 a0, stripes
/// 2 a0 wide): 5 a0 spacing aligns neurites more than 30 a0. 3 replicates per
/// spacing; the alignment means differ by far more than their spread.
#[test]
fn plan_on_stripes_80_aligns_more_on_dense_stripes() {
    let d = tempfile::tempdir().unwrap();
    let (c, _) = knobs::scenario("stripes-80", "none", 1).unwrap();
    write(d.path(), "c.json", &c);
    let out = selfwire(
        d.path(),
        &["plan", "c.json", "--spacings", "5,30", "--replicates", "3", "--seed", "4", "-o", "p.json", "--plot", "p.png", "--quiet"],
    );
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let v = json(d.path(), "p.json");
    assert_eq!(v["schema"], "selfwire.plan/1");
    let rows = v["rows"].as_array().unwrap();
    let a5 = rows[0]["alignment_mean"].as_f64().unwrap();
    let a30 = rows[1]["alignment_mean"].as_f64().unwrap();
    eprintln!("measured: stripes-80 alignment at 5 a0 = {a5:.3}, at 30 a0 = {a30:.3}");
    assert!(a5 > a30, "alignment at 5 a0 {a5} vs 30 a0 {a30}");
    assert_eq!(v["recommendation"]["spacing_um"], rows[0]["spacing_um"]);
    assert!(image::open(d.path().join("p.png")).is_ok());
}

/// Plan output is byte-identical with one thread and with two.
#[test]
fn plan_is_identical_at_any_thread_count() {
    let d = tempfile::tempdir().unwrap();
    write(d.path(), "c.json", &random_culture(15, 800.0, 2));
    let run = |threads: &str, out: &str| {
        let o = std::process::Command::new(crate::common::bin())
            .args(["plan", "c.json", "--spacings", "5,30", "--replicates", "2", "--seed", "4", "--quiet", "-o", out])
            .current_dir(d.path())
            .env("RAYON_NUM_THREADS", threads)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    };
    run("1", "p1.json");
    run("2", "p2.json");
    assert_eq!(std::fs::read(d.path().join("p1.json")).unwrap(), std::fs::read(d.path().join("p2.json")).unwrap());
}

/// Validation over three spacings of simulated "observations".
#[test]
fn validate_reports_per_spacing_rows_and_the_trend() {
    let d = tempfile::tempdir().unwrap();
    let base = random_culture(25, 1000.0, 5);
    let mut manifest = String::from("seed = 3\nreplicates = 3\n");
    for (i, s) in [50.0, 150.0, 400.0].iter().enumerate() {
        let c = selfwire::plan::with_stripes(&base, *s, 20.0);
        let net = simulate(&c, &Params::default(), 20 + i as u64, 1);
        write(d.path(), &format!("c{i}.json"), &observed_from(&net, 0));
        manifest.push_str(&format!("[[culture]]\npath = \"c{i}.json\"\n"));
    }
    std::fs::write(d.path().join("m.toml"), manifest).unwrap();
    let out = selfwire(d.path(), &["validate", "m.toml", "-o", "v.json", "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let v = json(d.path(), "v.json");
    assert_eq!(v["schema"], "selfwire.validation/1");
    assert_eq!(v["rows"].as_array().unwrap().len(), 3);
    assert!(v["rows"][0]["ks_p_value"].is_number());
    assert!(v["trend"]["spearman_rho"].is_number(), "{}", v["trend"]);
    assert!(!d.path().join("v.json.parts").exists(), "the journal is removed after success");
    // Sharded (`--shard K/N`, a Slurm array) and gathered with --resume: the
    // same bytes; a shard writes no output.
    for k in ["0/2", "1/2"] {
        let out = selfwire(d.path(), &["validate", "m.toml", "-o", "vs.json", "--quiet", "--shard", k]);
        assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
        assert!(!d.path().join("vs.json").exists(), "shard {k} wrote the output");
    }
    let out = selfwire(d.path(), &["validate", "m.toml", "-o", "vs.json", "--quiet", "--resume"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read(d.path().join("vs.json")).unwrap(), std::fs::read(d.path().join("v.json")).unwrap(), "gathered validation differs");
}

/// `run --culture`: a whole DIR, or none at all.
#[test]
fn run_writes_a_whole_directory_or_nothing() {
    let d = tempfile::tempdir().unwrap();
    let c = random_culture(20, 1000.0, 6);
    let net = simulate(&c, &Params::default(), 1, 1);
    write(d.path(), "obs.json", &observed_from(&net, 0));
    let out = selfwire(d.path(), &["run", "--culture", "obs.json", "-o", "out", "--replicates", "3", "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["culture.json", "net.json", "comparison.json", "network.png", "histogram.png", "report.html"] {
        assert!(d.path().join("out").join(f).is_file(), "{f} missing");
    }
    write(d.path(), "empty.json", &selfwire::Culture::new(100.0, 100.0));
    let out = selfwire(d.path(), &["run", "--culture", "empty.json", "-o", "out2"]);
    assert_bad_input(&out, "no somata");
    assert!(!d.path().join("out2").exists());
    let out = selfwire(d.path(), &["run", "--culture", "obs.json", "-o", "out"]);
    assert_bad_input(&out, "not empty");
    let left: Vec<_> = std::fs::read_dir(d.path()).unwrap().filter_map(|e| e.ok()).filter(|e| e.file_name().to_string_lossy().contains(".tmp")).collect();
    assert!(left.is_empty(), "temporary directories left behind");
}

/// The main job on the bundled sample: segment, simulate, compare, report.
#[test]
fn run_on_the_bundled_sample_writes_the_report_with_its_overlay() {
    let d = tempfile::tempdir().unwrap();
    let img = crate::common::root().join("samples/phase_stripes.tif");
    let img = img.to_str().unwrap();
    let out = selfwire(d.path(), &["run", img, "-o", "job", "--replicates", "2", "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["culture.json", "net.json", "comparison.json", "overlay.png", "network.png", "histogram.png", "report.html"] {
        assert!(d.path().join("job").join(f).is_file(), "{f} missing");
    }
    let html = std::fs::read_to_string(d.path().join("job/report.html")).unwrap();
    assert_eq!(html.matches("src=\"data:image/png;base64,").count(), 3);
    let v = json(&d.path().join("job"), "comparison.json");
    assert!(v["histogram"]["ks_p_value"].is_number(), "{}", v["histogram"]);
    assert!(v["alignment"]["observed"].is_number(), "the sample has stripes: {}", v["alignment"]);
    // A picture that is not an image: exit 2, nothing written.
    std::fs::write(d.path().join("junk.tif"), b"not a tiff").unwrap();
    let out = selfwire(d.path(), &["run", "junk.tif", "-o", "job2"]);
    assert_bad_input(&out, "junk.tif");
    assert!(!d.path().join("job2").exists());
}

/// Batch mode: the bundled samples plus three corrupt files (empty, a
/// truncated TIFF, a JPEG named .tif cut short in its headers). Every good image gets its
/// folder with the content of a single run, the three are reported with
/// their reasons, and the exit code is 1. `--resume` skips finished images.
#[test]
fn run_batch_processes_good_images_and_reports_bad_ones() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let imgs = p.join("imgs");
    std::fs::create_dir(&imgs).unwrap();
    let mut good = Vec::new();
    for e in std::fs::read_dir(crate::common::root().join("samples")).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name.ends_with(".tif") || name.ends_with(".png") {
            std::fs::copy(e.path(), imgs.join(&name)).unwrap();
            good.push(name);
        }
    }
    good.sort();
    assert_eq!(good.len(), 5, "{good:?}");
    std::fs::write(imgs.join("empty.tif"), b"").unwrap();
    let tiff = std::fs::read(imgs.join("phase_plain.tif")).unwrap();
    std::fs::write(imgs.join("truncated.tif"), &tiff[..tiff.len() / 3]).unwrap();
    let mut jpeg = Vec::new();
    let noise = image::GrayImage::from_fn(256, 256, |x, y| image::Luma([((x * 7 + y * 13) % 251) as u8]));
    image::DynamicImage::ImageLuma8(noise).write_to(&mut std::io::Cursor::new(&mut jpeg), image::ImageFormat::Jpeg).unwrap();
    // Cut inside the headers (the decoder fills in a truncated scan, so a
    // JPEG cut later still decodes, as some cameras' files need).
    jpeg.truncate(100);
    std::fs::write(imgs.join("photo.tif"), &jpeg).unwrap();
    let bad = ["empty.tif", "photo.tif", "truncated.tif"];

    // --um-per-px for the PNG, which states no pixel size; the TIFFs carry theirs.
    let args = ["run", "imgs", "-o", "out", "--replicates", "1", "--um-per-px", "1"];
    let out = selfwire(p, &args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let table = String::from_utf8_lossy(&out.stdout);
    let s = json(&p.join("out"), "summary.json");
    assert_eq!(s["schema"], "selfwire.batch/1");
    assert_eq!((s["ok"].as_u64(), s["failed"].as_u64()), (Some(5), Some(3)), "{s}");
    let images = s["images"].as_array().unwrap();
    assert_eq!(images.len(), 8);
    for e in images {
        let input = e["input"].as_str().unwrap();
        let name = Path::new(input).file_name().unwrap().to_str().unwrap();
        assert!(table.contains(input), "{input} not in the table:\n{table}");
        if bad.contains(&name) {
            assert_eq!(e["status"], "failed", "{e}");
            let reason = e["reason"].as_str().unwrap();
            assert!(reason.contains(name) && reason.len() > name.len() + 10, "reason {reason:?}");
            assert!(e["output"].is_null());
        } else {
            assert_eq!(e["status"], "ok", "{e}");
            let stem = name.rsplit_once('.').unwrap().0;
            assert_eq!(e["output"], stem);
            for f in ["culture.json", "net.json", "comparison.json", "overlay.png", "report.html"] {
                assert!(p.join("out").join(stem).join(f).is_file(), "{stem}/{f} missing");
            }
        }
    }
    eprintln!("batch summary:\n{table}");
    // Same content as a single run of that image.
    let single = selfwire(p, &["run", "imgs/phase_stripes.tif", "-o", "single", "--replicates", "1", "--quiet"]);
    assert_eq!(single.status.code(), Some(0), "{}", String::from_utf8_lossy(&single.stderr));
    for f in ["culture.json", "net.json", "comparison.json", "overlay.png", "network.png", "histogram.png", "report.html"] {
        let a = std::fs::read(p.join("single").join(f)).unwrap();
        assert!(a == std::fs::read(p.join("out/phase_stripes").join(f)).unwrap(), "{f}: batch differs from a single run");
    }

    // An existing OUT needs --resume; with it the finished images are skipped
    // (their folders untouched), the bad ones tried again, the summary the same.
    assert_bad_input(&selfwire(p, &args), "not empty");
    let stamp = |stem: &str| std::fs::metadata(p.join("out").join(stem).join("net.json")).unwrap().modified().unwrap();
    let before = stamp("phase_plain");
    let summary = std::fs::read(p.join("out/summary.json")).unwrap();
    let mut resume = args.to_vec();
    resume.push("--resume");
    let out = selfwire(p, &resume);
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(stamp("phase_plain"), before, "a finished image was run again");
    assert_eq!(std::fs::read(p.join("out/summary.json")).unwrap(), summary);

    // A glob of good images only: exit 0. Bad arguments: exit 2.
    let out = selfwire(p, &["run", "imgs/phase_*.tif", "-o", "globbed", "--replicates", "1", "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(json(&p.join("globbed"), "summary.json")["ok"], 2);
    assert_bad_input(&selfwire(p, &["run", "imgs/*.gif", "-o", "none"]), "no file matches");
    assert!(!p.join("none").exists());
}

/// Every file and folder under `d`, by relative path (to see that a refused
/// run created nothing).
fn tree(d: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![d.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            out.push(e.path().strip_prefix(d).unwrap().display().to_string());
            if e.path().is_dir() {
                stack.push(e.path());
            }
        }
    }
    out.sort();
    out
}

/// The inputs of the sweep-refusal tests: the hand culture as `c.json` and
/// two observations of it, `obs.json` and `obs2.json`.
fn sweep_inputs(p: &Path) {
    let c = hand_culture();
    write(p, "c.json", &c);
    write(p, "obs.json", &observed_from(&hand_network(&c, 1, 3, 1), 0));
    write(p, "obs2.json", &observed_from(&hand_network(&c, 2, 3, 1), 0));
}

/// Outputs that could not be written at the end (a directory where the file
/// goes, a missing folder, the plot on the output's path) are refused before
/// the journal exists or a unit runs: exit 2, one line, nothing created, no
/// journal left to block the next run, and no missing folder made.
#[test]
fn sweeps_refuse_unwritable_outputs_before_creating_anything() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    sweep_inputs(p);
    std::fs::write(p.join("m.toml"), "replicates = 1\n[[culture]]\npath = \"obs.json\"\n[[culture]]\npath = \"obs2.json\"\n").unwrap();
    std::fs::create_dir(p.join("outdir")).unwrap();
    let plan = ["plan", "c.json", "--spacings", "10", "--replicates", "1", "--quiet"];
    let cal = ["calibrate", "obs.json", "--lc-grid", "60:240:3", "--replicates", "2", "--quiet"];
    let cases: Vec<(Vec<&str>, &str)> = vec![
        ([&plan[..], &["-o", "outdir"]].concat(), "outdir: --output: is a directory"),
        ([&plan[..], &["-o", "p.json", "--plot", "nodir/p.png"]].concat(), "nodir/p.png: --plot: the folder nodir does not exist"),
        ([&plan[..], &["-o", "nodir/p.json"]].concat(), "No such file or directory"),
        ([&plan[..], &["-o", "p.json", "--plot", "./p.json"]].concat(), "--output and --plot name the same file"),
        (vec!["validate", "m.toml", "--quiet", "-o", "outdir"], "outdir: --output: is a directory"),
        (vec!["validate", "m.toml", "--quiet", "-o", "nodir/v.json"], "nodir/v.json: --output: the folder nodir does not exist"),
        ([&cal[..], &["-o", "outdir"]].concat(), "outdir: --output: is a directory"),
        ([&cal[..], &["-o", "f.json", "--plot", "nodir/f.png"]].concat(), "nodir/f.png: --plot"),
        ([&cal[..], &["-o", "nodir/f.json"]].concat(), "nodir/f.json: --output"),
        // DIR of run and scenario run may be new, but never their parent.
        (vec!["run", "--culture", "obs.json", "--replicates", "1", "-o", "nodir/job"], "nodir/job: --output: the folder nodir does not exist"),
        (vec!["scenario", "run", "two-cell", "--seeds", "1", "-o", "nodir/sc"], "nodir/sc: --output: the folder nodir does not exist"),
    ];
    let before = tree(p);
    for (args, needle) in &cases {
        assert_bad_input(&selfwire(p, args), needle);
        assert_eq!(tree(p), before, "{args:?} left files behind");
    }
    // Nothing blocks the next run: no journal needs --resume.
    let out = selfwire(p, &[&plan[..], &["-o", "p.json", "--plot", "p.png"]].concat());
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(p.join("p.json").is_file() && p.join("p.png").is_file() && !p.join("p.json.parts").exists());
}

/// Sweep values are checked before any work against the limits the rest of
/// selfwire keeps: the replicate cap, the units of a sweep, distinct values,
/// the parameter ranges of `sim::params` (naming the flag) and stripe
/// periods that fit the field and the stripes' width.
#[test]
fn sweeps_refuse_values_out_of_range_duplicates_and_too_many_units() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    sweep_inputs(p);
    let manifest = |head: &str, spacing: &str| {
        format!("{head}\n[[culture]]\npath = \"obs.json\"\n{spacing}\n[[culture]]\npath = \"obs2.json\"\n")
    };
    std::fs::write(p.join("reps.toml"), manifest("replicates = 100001", "")).unwrap();
    std::fs::write(p.join("narrow.toml"), manifest("replicates = 1", "spacing_um = 5")).unwrap();
    std::fs::write(p.join("far.toml"), manifest("replicates = 1", "spacing_um = 1e7")).unwrap();
    let eleven = "1,2,3,4,5,6,7,8,9,10,11";
    let cases: [(&[&str], &str); 17] = [
        (&["plan", "c.json", "--spacings", "5", "--replicates", "100001", "-o", "o.json"], "--replicates = 100001: must be between 1 and 100000"),
        (&["calibrate", "obs.json", "--replicates", "100001", "-o", "o.json"], "--replicates = 100001: must be between 1 and 100000"),
        (&["run", "--culture", "obs.json", "--replicates", "100001", "-o", "job"], "--replicates = 100001: must be between 1 and 100000"),
        (&["validate", "reps.toml", "-o", "o.json"], "replicates = 100001: must be between 1 and 100000"),
        (&["plan", "c.json", "--spacings", eleven, "--replicates", "100000", "-o", "o.json"], "needs 1100000 units (11 spacings x 1 widths x 100000 replicates), limit is 1000000 units"),
        (
            &["calibrate", "obs.json", "--fit", "lc,anisotropy", "--lc-grid", "20:600:100", "--anisotropy-grid", "1:5:100", "--replicates", "1000", "-o", "o.json"],
            "limit is 1000000 units",
        ),
        (&["plan", "c.json", "--spacings", "5,5", "-o", "o.json"], "--spacings = 5,5: 5 and 5 are the same length (50 um)"),
        (&["plan", "c.json", "--spacings", "5,50um", "-o", "o.json"], "5 and 50um are the same length"),
        (&["plan", "c.json", "--spacings", "6", "--widths", "2,20um", "-o", "o.json"], "--widths = 2,20um: 2 and 20um are the same length"),
        (&["plan", "c.json", "--spacings", "1e9", "-o", "o.json"], "--spacings = 10000000000 um: longer than the diagonal of the field of c.json (1414 um)"),
        (&["calibrate", "obs.json", "--lc-grid", "1e9,2e9,3e9", "-o", "o.json"], "--lc-grid = 1000000000: out of range [0, 1000000] um (the range of energy.lc_um in --params)"),
        (&["calibrate", "obs.json", "--lc-grid", "1e-9,100,200", "-o", "o.json"], "--lc-grid = 0.000000001: L_c must be at least one walker step"),
        (
            &["calibrate", "obs.json", "--fit", "lc,anisotropy", "--anisotropy-grid", "1e9,2e9,3e9", "-o", "o.json"],
            "--anisotropy-grid = 1000000000: out of range [0, 1000] 1 (the range of stripes.factor in --params)",
        ),
        (&["validate", "narrow.toml", "-o", "o.json"], "narrow.toml: culture[0].spacing_um = 5: narrower than the stripes"),
        (&["validate", "far.toml", "-o", "o.json"], "far.toml: culture[0].spacing_um = 10000000 um: longer than the diagonal"),
        (&["plan", "c.json", "--spacings", "0", "-o", "o.json"], "--spacings = 0: must be > 0"),
        (&["plan", "c.json", "--spacings", "5", "--replicates", "0", "-o", "o.json"], "--replicates = 0: must be between 1 and 100000"),
    ];
    for (args, needle) in cases {
        assert_bad_input(&selfwire(p, args), needle);
        assert!(!p.join("o.json").exists() && !p.join("o.json.parts").exists() && !p.join("job").exists(), "{args:?} wrote output");
    }
}

/// `plan --plot` and `calibrate --plot` draw different things and say so.
#[test]
fn plan_and_calibrate_describe_their_own_plots() {
    let d = tempfile::tempdir().unwrap();
    let help = |cmd: &str| {
        let out = selfwire(d.path(), &[cmd, "--help"]);
        assert_eq!(out.status.code(), Some(0));
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        // The --plot line and its description, up to the next flag.
        let mut lines = text.lines().skip_while(|l| !l.trim_start().starts_with("--plot"));
        let first = lines.next().expect("--plot in the help").to_string();
        let rest: Vec<&str> = lines.take_while(|l| !l.trim_start().starts_with('-')).collect();
        format!("{first} {}", rest.join(" ")).split_whitespace().collect::<Vec<_>>().join(" ")
    };
    let (plan, cal) = (help("plan"), help("calibrate"));
    assert!(plan.contains("alignment against stripe spacing") && !plan.contains("calibration"), "{plan}");
    assert!(cal.contains("calibration objective") && !cal.contains("spacing"), "{cal}");
}

/// A scenario's summary.json names the parameters it started from `params`,
/// as every other output does (it was `base_params`); each variant's entry
/// and net.json keep their own.
#[test]
fn scenario_summary_names_its_starting_parameters_params() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    std::fs::write(p.join("lc.toml"), "[energy]\nlc_um = 200\n").unwrap();
    let out = selfwire(p, &["scenario", "run", "two-cell", "--seeds", "1", "--params", "lc.toml", "-o", "sc"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let s = json(&p.join("sc"), "summary.json");
    assert_eq!(s["schema"], "selfwire.scenario-summary/3");
    assert!(s.get("base_params").is_none(), "{s}");
    assert_eq!(s["params"], Params::load(&p.join("lc.toml")).unwrap().to_json());
    assert_eq!(s["params"]["energy"]["lc_um"], 200.0);
    let net = json(&p.join("sc"), "default.net.json");
    assert_eq!(s["variants"]["default"]["params"], net["params"]);
}
