//! Integration tests: interruption-safe runs. A real `selfwire` process is
//! killed (SIGKILL) part-way, then `--resume` must finish with the bytes of an
//! uninterrupted run; journals of another job are refused.

use crate::common::{assert_bad_input, bin, root, selfwire};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Run `selfwire args` in `dir` with `threads` rayon threads.
fn run_with(dir: &Path, args: &[&str], threads: &str) -> Output {
    Command::new(bin()).args(args).current_dir(dir).env("RAYON_NUM_THREADS", threads).output().unwrap()
}

fn ok(out: &Output) {
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
}

fn unit_files(journal: &Path) -> usize {
    std::fs::read_dir(journal)
        .map(|d| d.flatten().filter(|e| e.file_name().to_string_lossy().starts_with("unit-")).count())
        .unwrap_or(0)
}

/// Start `selfwire args` on one thread, wait until `n` units are in
/// `journal`, then SIGKILL it. Returns how many units were on disk.
fn kill_after(dir: &Path, args: &[&str], journal: &Path, n: usize) -> usize {
    let mut child: Child = Command::new(bin())
        .args(args)
        .current_dir(dir)
        .env("RAYON_NUM_THREADS", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while unit_files(journal) < n {
        if let Some(st) = child.try_wait().unwrap() {
            panic!("selfwire ended ({st}) before {n} units were in {}", journal.display());
        }
        assert!(start.elapsed() < Duration::from_secs(300), "no progress in {}", journal.display());
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap(); // SIGKILL: no chance to clean up
    child.wait().unwrap();
    unit_files(journal)
}

/// Every file of a directory, by name.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| (e.file_name().to_string_lossy().to_string(), std::fs::read(e.path()).unwrap()))
        .collect()
}

/// The check: a plan killed halfway, resumed, equals an
/// uninterrupted plan byte for byte. The two-cell culture keeps each of the
/// 6 units (3 spacings x 2 replicates) well under a second.
#[test]
fn plan_killed_halfway_resumes_to_the_same_bytes() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    ok(&selfwire(p, &["scenario", "culture", "two-cell", "default", "-o", "c.json"]));
    let plan = |out: &'static str| -> Vec<&'static str> {
        vec!["plan", "c.json", "--spacings", "5,10,20", "--replicates", "2", "--seed", "3", "-o", out]
    };
    ok(&run_with(p, &plan("ref.json"), "2"));
    assert!(!p.join("ref.json.parts").exists(), "the journal is removed after success");

    let journal = p.join("p.json.parts");
    let done = kill_after(p, &plan("p.json"), &journal, 3);
    assert!((3..6).contains(&done), "{done} of 6 units on disk at the kill");
    assert!(!p.join("p.json").exists(), "a killed plan wrote its output");

    // Without --resume the journal is an error that says what to do.
    let out = selfwire(p, &plan("p.json"));
    assert_bad_input(&out, "pass --resume");
    // A journal of another job (another seed) is refused, not mixed in.
    let mut other = plan("p.json");
    other[7] = "4";
    other.push("--resume");
    assert_bad_input(&selfwire(p, &other), "different job");
    assert_eq!(unit_files(&journal), done, "a refused resume touched the journal");

    let mut resume = plan("p.json");
    resume.push("--resume");
    let out = run_with(p, &resume, "2");
    ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("resumed {done} finished units")), "{err}");
    assert_eq!(std::fs::read(p.join("p.json")).unwrap(), std::fs::read(p.join("ref.json")).unwrap(), "resumed plan differs");
    assert!(!journal.exists(), "the journal is removed after success");
}

/// `run` on the bundled sample: killed after 2 of 8 replicates, resumed,
/// every file of DIR equals an uninterrupted run's; a different seed is
/// refused and DIR never appears half-written.
#[test]
fn run_killed_part_way_resumes_to_the_same_directory() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let img = root().join("samples/phase_stripes.tif");
    let img = img.to_str().unwrap();
    let args = |dir: &'static str, seed: &'static str| vec!["run", img, "-o", dir, "--replicates", "8", "--seed", seed, "--quiet"];
    ok(&run_with(p, &args("ref", "1"), "2"));

    let journal = p.join("job.parts");
    let done = kill_after(p, &args("job", "1"), &journal, 2);
    assert!((2..8).contains(&done), "{done} of 8 replicates on disk at the kill");
    assert!(!p.join("job").exists(), "a killed run left a DIR");

    assert_bad_input(&selfwire(p, &args("job", "1")), "pass --resume");
    let mut other = args("job", "2");
    other.push("--resume");
    assert_bad_input(&selfwire(p, &other), "different job");
    assert!(!p.join("job").exists());

    let mut resume = args("job", "1");
    resume.push("--resume");
    ok(&run_with(p, &resume, "2"));
    let (a, b) = (files(&p.join("ref")), files(&p.join("job")));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, bytes) in &a {
        assert!(bytes == &b[name], "{name} differs after resume");
    }
    assert!(!journal.exists(), "the journal is removed after success");
    let left: Vec<String> = std::fs::read_dir(p).unwrap().flatten().map(|e| e.file_name().to_string_lossy().to_string()).collect();
    assert!(left.iter().all(|n| !n.contains(".tmp")), "temporary directories left: {left:?}");
}

/// `calibrate` journals its units too (as `validate` does, through the same
/// runner): killed after 2 of 6 units it resumes to the same bytes, and a
/// journal is refused once the observation it was computed for has changed.
#[test]
fn calibrate_resumes_and_refuses_a_journal_of_another_observation() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    ok(&selfwire(p, &["scenario", "culture", "five-cell", "high-feeding", "-o", "c.json"]));
    for (seed, out) in [("5", "obs.json"), ("6", "obs2.json")] {
        ok(&selfwire(p, &["simulate", "--culture", "c.json", "--replicates", "2", "--seed", seed, "-o", out]));
    }
    let cal = |out: &'static str| vec!["calibrate", "obs.json", "--lc-grid", "60:240:3", "--replicates", "2", "--seed", "1", "-o", out];
    ok(&selfwire(p, &cal("ref.json")));

    let journal = p.join("fit.json.parts");
    let done = kill_after(p, &cal("fit.json"), &journal, 2);
    assert!((2..6).contains(&done), "{done} of 6 units on disk at the kill");
    assert!(!p.join("fit.json").exists());
    let mut resume = cal("fit.json");
    resume.push("--resume");
    std::fs::rename(p.join("obs.json"), p.join("obs.bak")).unwrap();
    std::fs::copy(p.join("obs2.json"), p.join("obs.json")).unwrap();
    assert_bad_input(&selfwire(p, &resume), "different job");
    std::fs::rename(p.join("obs.bak"), p.join("obs.json")).unwrap();
    let out = selfwire(p, &resume);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stderr).contains(&format!("resumed {done} finished units")));
    assert_eq!(std::fs::read(p.join("fit.json")).unwrap(), std::fs::read(p.join("ref.json")).unwrap(), "resumed fit differs");
    assert!(!journal.exists());
}

/// The names of a journal's unit files, sorted.
fn unit_names(journal: &Path) -> Vec<String> {
    files(journal).into_keys().filter(|n| n.starts_with("unit-")).collect()
}

/// A shard's stderr: exit 0 and the one line saying what it stored where.
fn shard_ok(out: &Output, shard: &str, units: usize, journal: &str) {
    ok(out);
    let err = String::from_utf8_lossy(&out.stderr);
    let want = format!("shard {shard}: {units} units stored in {journal}; gather with --resume when all shards are done");
    assert_eq!(err.trim_end(), want, "{err}");
}

/// `plan --shard K/N` as Slurm array tasks: each shard stores its
/// round-robin share of the units in the shared journal and writes no
/// output; `--resume` gathers the bytes of a single-machine run. A shard of
/// another job (another seed) is refused, naming the journal.
#[test]
fn plan_shards_gather_to_the_bytes_of_a_single_run() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    ok(&selfwire(p, &["scenario", "culture", "two-cell", "default", "-o", "c.json"]));
    let plan = |seed: &'static str, extra: &[&'static str]| -> Vec<&'static str> {
        let mut a = vec!["plan", "c.json", "--spacings", "5,10", "--replicates", "2", "--seed", seed, "-o", "p.json"];
        a.extend_from_slice(extra);
        a
    };
    let mut reference = plan("3", &[]);
    reference[9] = "ref.json";
    ok(&run_with(p, &reference, "2"));

    let journal = p.join("p.json.parts");
    // Shard 0 of 2 starts the journal with units 0 and 2 (of 4).
    shard_ok(&run_with(p, &plan("3", &["--shard", "0/2"]), "2"), "0/2", 2, "p.json.parts");
    assert!(!p.join("p.json").exists(), "a shard wrote the output");
    assert_eq!(unit_names(&journal), ["unit-00000000.json", "unit-00000002.json"]);
    // Shard 1 joins it without --resume.
    shard_ok(&run_with(p, &plan("3", &["--shard", "1/2"]), "2"), "1/2", 2, "p.json.parts");
    assert!(!p.join("p.json").exists(), "a shard wrote the output");
    let all = ["unit-00000000.json", "unit-00000001.json", "unit-00000002.json", "unit-00000003.json"];
    assert_eq!(unit_names(&journal), all);
    assert_eq!(files(&journal).len(), 5, "job.json and the units only: {:?}", files(&journal).keys());
    // --quiet silences the shard's line; a re-run shard loads its units.
    let out = selfwire(p, &plan("3", &["--shard", "1/2", "--quiet"]));
    ok(&out);
    assert!(out.stderr.is_empty(), "{}", String::from_utf8_lossy(&out.stderr));

    // A shard of another job is refused and leaves the journal as it was.
    let before = files(&journal);
    let out = selfwire(p, &plan("4", &["--shard", "1/2"]));
    assert_bad_input(&out, "p.json.parts: this journal belongs to a different job");
    assert_eq!(files(&journal), before, "a refused shard touched the journal");

    let out = run_with(p, &plan("3", &["--resume"]), "2");
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stderr).contains("resumed 4 finished units"));
    assert_eq!(std::fs::read(p.join("p.json")).unwrap(), std::fs::read(p.join("ref.json")).unwrap(), "gathered plan differs");
    assert!(!journal.exists(), "the journal is removed after the gather");
}

/// Bad `--shard` values are one-line usage errors with exit code 2.
#[test]
fn bad_shard_values_are_usage_errors() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    std::fs::write(p.join("c.json"), crate::common::TWO_CELLS).unwrap();
    for (v, why) in [("3/2", "K must be in 0..N"), ("a/b", "K and N must be whole numbers"), ("0/0", "N must be >= 1"), ("-1/4", "K and N must be whole numbers"), ("3", "expected K/N")] {
        let out = selfwire(p, &["plan", "c.json", "--spacings", "5", "-o", "p.json", "--shard", v]);
        assert_bad_input(&out, &format!("invalid value '{v}' for '--shard <K/N>': {why}"));
        assert!(!p.join("p.json.parts").exists());
    }
    for cmd in [&["validate", "m.toml", "-o", "v.json"][..], &["calibrate", "obs.json", "-o", "f.json"][..]] {
        let mut a = cmd.to_vec();
        a.extend(["--shard", "2/2"]);
        assert_bad_input(&selfwire(p, &a), "K must be in 0..N");
    }
}

/// `calibrate --shard` through the same runner: two of three shards run,
/// and the gathering `--resume` runs the missing shard's units itself.
#[test]
fn calibrate_shards_gather_and_the_gather_runs_missing_units() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    ok(&selfwire(p, &["scenario", "culture", "five-cell", "high-feeding", "-o", "c.json"]));
    ok(&selfwire(p, &["simulate", "--culture", "c.json", "--replicates", "2", "--seed", "5", "-o", "obs.json"]));
    let cal = |out: &'static str| vec!["calibrate", "obs.json", "--lc-grid", "60:240:3", "--replicates", "2", "--seed", "1", "-o", out];
    ok(&selfwire(p, &cal("ref.json")));
    let journal = p.join("fit.json.parts");
    for shard in ["0/3", "2/3"] {
        let mut a = cal("fit.json");
        a.extend(["--shard", shard]);
        shard_ok(&selfwire(p, &a), shard, 2, "fit.json.parts");
    }
    assert!(!p.join("fit.json").exists());
    assert_eq!(unit_names(&journal), ["unit-00000000.json", "unit-00000002.json", "unit-00000003.json", "unit-00000005.json"]);
    let mut resume = cal("fit.json");
    resume.push("--resume");
    let out = selfwire(p, &resume);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stderr).contains("resumed 4 finished units"));
    assert_eq!(std::fs::read(p.join("fit.json")).unwrap(), std::fs::read(p.join("ref.json")).unwrap(), "gathered fit differs");
    assert!(!journal.exists());
}

/// A batch `--resume` continues only its own job: an OUT whose summary or
/// finished image folders another job wrote (another seed, replicate count,
/// parameters, image content or pixel size) is refused with one line and
/// left as it was, never mixed with the new job's folders. That holds for a
/// finished batch (with summary.json) and an interrupted one (without).
#[test]
fn batch_resume_refuses_an_out_of_another_job() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    std::fs::create_dir(p.join("imgs")).unwrap();
    let sample = root().join("samples/phase_stripes.tif");
    std::fs::copy(&sample, p.join("imgs/a.tif")).unwrap();
    std::fs::copy(&sample, p.join("imgs/b.tif")).unwrap();
    let job = |reps: &'static str, seed: &'static str| vec!["run", "imgs", "-o", "out", "--replicates", reps, "--seed", seed, "--quiet", "--resume"];
    ok(&selfwire(p, &job("1", "0")));
    let before = files(&p.join("out/a"));
    let summary = std::fs::read(p.join("out/summary.json")).unwrap();
    std::fs::write(p.join("lc.toml"), "[energy]\nlc_um = 200\n").unwrap();
    let mut params = job("1", "0");
    params.extend(["--params", "lc.toml"]);
    let check = |args: &[&str], needle: &str| {
        assert_bad_input(&selfwire(p, args), needle);
        assert!(files(&p.join("out/a")) == before, "{args:?} changed out/a");
        let names: Vec<String> = std::fs::read_dir(p.join("out")).unwrap().flatten().map(|e| e.file_name().to_string_lossy().to_string()).collect();
        assert!(names.iter().all(|n| !n.ends_with(".parts")), "{args:?} left a journal: {names:?}");
    };
    check(&job("2", "0"), &format!("out/summary.json: written by a different job (selfwire {}, seed 0, 1 replicates", selfwire::VERSION));
    check(&job("1", "9"), "this job is selfwire");
    check(&params, "other parameters");
    assert_eq!(std::fs::read(p.join("out/summary.json")).unwrap(), summary);
    // An interrupted batch has no summary yet: the finished folders decide.
    std::fs::remove_file(p.join("out/summary.json")).unwrap();
    check(&job("3", "9"), "out/a/net.json: written by a different job");
    // The same job, but an image changed since, or its pixel size would.
    std::fs::copy(root().join("samples/phase_plain.tif"), p.join("imgs/b.tif")).unwrap();
    check(&job("1", "0"), "out/b/culture.json: written by a different job (another content of imgs/b.tif");
    std::fs::copy(&sample, p.join("imgs/b.tif")).unwrap();
    // The job itself resumes: nothing to redo, the summary as before.
    ok(&selfwire(p, &job("1", "0")));
    assert_eq!(std::fs::read(p.join("out/summary.json")).unwrap(), summary);
    assert!(files(&p.join("out/a")) == before);

    // A file that states no pixel size took it from --um-per-px: another
    // value on resume is another job.
    std::fs::create_dir(p.join("png")).unwrap();
    std::fs::copy(root().join("samples/brightfield_plain.png"), p.join("png/bf.png")).unwrap();
    let px = |um: &'static str| vec!["run", "png", "-o", "pout", "--replicates", "1", "--um-per-px", um, "--quiet", "--resume"];
    ok(&selfwire(p, &px("1")));
    assert_bad_input(&selfwire(p, &px("2")), "pout/bf/culture.json: written by a different job (png/bf.png at 1 um per pixel (cli)");
    ok(&selfwire(p, &px("1")));
}
