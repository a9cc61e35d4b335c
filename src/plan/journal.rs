//! Interruption-safe runs: a journal directory of finished units of work.
//!
//! `run`, `plan`, `validate` and `calibrate` are lists of independent units
//! (replicates, or variant x replicate). Each finished unit is written, at
//! once and atomically, into a journal beside the output (`<output>.parts/`,
//! or `<DIR>.parts/` for `run`). After Ctrl-C or a kill the finished units are
//! on disk and a unit in progress is simply lost; `--resume` loads the
//! finished ones, runs only the missing ones and writes the same bytes an
//! uninterrupted run writes, because a unit's result is a pure function of
//! the job and the unit's index (its own RNG stream). On success the journal
//! is removed.
//!
//! Layout of a journal directory:
//!
//! ```text
//! job.json             {"schema": "selfwire.journal/1", "version", "kind", "seed", "fingerprint"}
//! unit-00000007.json   {"schema": "selfwire.journal-unit/1", "fingerprint", "index": 7, "result": {...}}
//! ```
//!
//! The fingerprint is the SHA-256 of everything the units' results depend
//! on: the tool version, the command, the seed, the replicate count, the
//! content of the input files and every simulated variant (culture and
//! parameters). A journal, or a single unit file, with another fingerprint
//! belongs to another job and is refused with an error, never mixed in.
//!
//! The same format shards a sweep onto a cluster (a Slurm array): `plan`,
//! `validate` and `calibrate` take `--shard K/N`, with which the command runs
//! only the units whose index i has i % N == K (round-robin, so every shard
//! gets a similar mix of variants), stores them in the journal and exits
//! without writing the output. Shards start concurrently on a shared
//! filesystem, so a shard joins the journal ([`Mode::Join`]): it creates the
//! directory if absent, publishes `job.json` atomically if absent (a hard
//! link of a fully written temporary file, so exactly one shard's copy wins
//! and no one reads a partial file), and refuses the journal if its
//! fingerprint is another job's. A shard never removes the journal, nor the
//! temporary files in it (they may be another shard's unit being written).
//! When all shards are done, an ordinary `--resume` run gathers the units
//! (running any still missing) and writes the output, byte-identical to a
//! single-machine run with the same seed.

use super::{Unit, UnitResult, Variant};
use crate::error::{Error, Result};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Schema name of a journal's `job.json`.
pub const JOURNAL_SCHEMA: &str = "selfwire.journal/1";
/// Schema name of one finished unit.
pub const UNIT_SCHEMA: &str = "selfwire.journal-unit/1";

/// The journal directory of an output: `<output>.parts` beside it.
pub fn dir_for(output: &Path) -> PathBuf {
    let mut s = output.as_os_str().to_os_string();
    s.push(".parts");
    PathBuf::from(s)
}

/// Hex SHA-256 of the canonical JSON of `job` (serde_json writes object keys
/// in a fixed order and floats in their shortest exact form).
pub fn fingerprint(job: &serde_json::Value) -> String {
    crate::segment::sha256_hex(&serde_json::to_vec(job).unwrap_or_default())
}

/// Hex SHA-256 of each file's content, in order.
pub fn hash_inputs(paths: &[&Path]) -> Result<Vec<String>> {
    paths.iter().map(|p| Ok(crate::segment::sha256_hex(&crate::io::read_bytes(p)?))).collect()
}

/// Refuse an existing journal unless resuming. Called before any work, so
/// the user hears about it at once.
pub fn check_absent(dir: &Path, resume: bool) -> Result<()> {
    if !resume && dir.exists() {
        return Err(Error::Usage(format!(
            "{}: a journal of an interrupted run exists; pass --resume to continue it, or remove it to start afresh",
            dir.display()
        )));
    }
    Ok(())
}

/// One shard of a sweep (`--shard K/N`): the units whose index i has
/// i % N == K.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub k: u64,
    pub n: u64,
}

impl Shard {
    /// Parse `K/N` with N >= 1 and 0 <= K < N.
    pub fn parse(s: &str) -> Result<Shard> {
        let bad = |msg: &str| Error::invalid("", "--shard", format!("{s:?}"), msg);
        let (k, n) = s.split_once('/').ok_or_else(|| bad("expected K/N, e.g. 3/10 ($SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT)"))?;
        let num = |x: &str| x.trim().parse::<u64>().map_err(|_| bad("K and N must be whole numbers >= 0, as in K/N = 3/10"));
        let (k, n) = (num(k)?, num(n)?);
        if n == 0 {
            return Err(bad("N must be >= 1"));
        }
        if k >= n {
            return Err(bad("K must be in 0..N (shards are numbered from 0)"));
        }
        Ok(Shard { k, n })
    }

    /// Whether unit `index` belongs to this shard.
    pub fn contains(&self, index: u64) -> bool {
        index % self.n == self.k
    }

    /// How many of the units 0..units belong to this shard.
    pub fn count(&self, units: u64) -> u64 {
        if self.k < units {
            (units - self.k - 1) / self.n + 1
        } else {
            0
        }
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.k, self.n)
    }
}

/// How [`Journal::open_mode`] treats an existing journal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A fresh run: an existing journal is an error.
    Fresh,
    /// `--resume`: continue an existing journal of this job (or start one).
    Resume,
    /// A shard: create the journal or join the one of this job that other
    /// shards, possibly running at the same moment, created.
    Join,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JobFile {
    schema: String,
    version: String,
    kind: String,
    seed: u64,
    fingerprint: String,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct UnitFile<T> {
    schema: String,
    fingerprint: String,
    index: u64,
    result: T,
}

/// An open journal: finished units of one job, by index.
#[derive(Debug)]
pub struct Journal {
    dir: PathBuf,
    fingerprint: String,
    /// Units already stored when the journal was opened.
    resumed: usize,
}

impl Journal {
    /// Open the journal at `dir` for the job with `fingerprint`, creating it
    /// if absent. An existing journal is an error unless `resume`, and with
    /// `resume` it must belong to this job. Leftover temporary files of a
    /// killed run (a unit that was being written) are removed.
    pub fn open(dir: &Path, kind: &str, seed: u64, fingerprint: &str, resume: bool) -> Result<Journal> {
        Journal::open_mode(dir, kind, seed, fingerprint, if resume { Mode::Resume } else { Mode::Fresh })
    }

    /// [`Journal::open`] with the treatment of an existing journal spelled
    /// out; [`Mode::Join`] is race-safe against other shards of the job.
    pub fn open_mode(dir: &Path, kind: &str, seed: u64, fingerprint: &str, mode: Mode) -> Result<Journal> {
        if mode != Mode::Join {
            check_absent(dir, mode == Mode::Resume)?;
        }
        let job_path = dir.join("job.json");
        let job = JobFile {
            schema: JOURNAL_SCHEMA.into(),
            version: crate::VERSION.into(),
            kind: kind.into(),
            seed,
            fingerprint: fingerprint.into(),
        };
        if mode == Mode::Join {
            // create_dir_all succeeds when another shard created the
            // directory first, even at the same moment.
            crate::io::create_dir(dir)?;
            if !job_path.exists() {
                crate::io::write_new(&job_path, &crate::io::json_bytes(&job_path, &job)?)?;
            }
            check_job(dir, &job_path, kind, seed, fingerprint)?;
        } else {
            // A run killed between creating the directory and writing job.json
            // left nothing to resume: start it afresh.
            let started = dir.exists() && (job_path.exists() || count_units(dir) > 0);
            if started {
                check_job(dir, &job_path, kind, seed, fingerprint)?;
                for e in std::fs::read_dir(dir).map_err(|source| Error::Io { path: dir.to_path_buf(), source })?.flatten() {
                    let name = e.file_name().to_string_lossy().to_string();
                    if name.starts_with('.') && name.ends_with(".tmp") {
                        let _ = std::fs::remove_file(e.path());
                    }
                }
            } else {
                // Only the journal itself is created: a missing parent folder
                // (a mistyped output path) is an error, never made here.
                match std::fs::create_dir(dir) {
                    Ok(()) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && dir.is_dir() => {}
                    Err(source) => return Err(Error::Io { path: dir.to_path_buf(), source }),
                }
                crate::io::write_json(&job_path, &job)?;
            }
        }
        let mut j = Journal { dir: dir.to_path_buf(), fingerprint: fingerprint.into(), resumed: 0 };
        j.resumed = j.finished();
        Ok(j)
    }

    /// How many units were already stored when the journal was opened.
    pub fn resumed(&self) -> usize {
        self.resumed
    }

    /// The journal directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The file of unit `index`.
    pub fn unit_path(&self, index: u64) -> PathBuf {
        self.dir.join(format!("unit-{index:08}.json"))
    }

    /// The stored result of unit `index`, if it finished.
    pub fn load<T: DeserializeOwned>(&self, index: u64) -> Result<Option<T>> {
        let p = self.unit_path(index);
        if !p.exists() {
            return Ok(None);
        }
        let u: UnitFile<T> = crate::io::read_json(&p)?;
        if u.schema != UNIT_SCHEMA || u.fingerprint != self.fingerprint || u.index != index {
            return Err(Error::Parse {
                path: p,
                msg: format!(
                    "unit {} of another job (fingerprint {}, expected {}); remove the journal {} to start afresh",
                    u.index,
                    short(&u.fingerprint),
                    short(&self.fingerprint),
                    self.dir.display()
                ),
            });
        }
        Ok(Some(u.result))
    }

    /// Store the result of unit `index` (atomically: it is there whole or not at all).
    pub fn store<T: Serialize>(&self, index: u64, result: &T) -> Result<()> {
        let u = UnitFile { schema: UNIT_SCHEMA.into(), fingerprint: self.fingerprint.clone(), index, result };
        crate::io::write_json(&self.unit_path(index), &u)
    }

    /// The stored result of unit `index`, or run `f` and store what it returns.
    pub fn get_or_run<T, F>(&self, index: u64, f: F) -> Result<T>
    where
        T: Serialize + DeserializeOwned,
        F: FnOnce() -> Result<T>,
    {
        if let Some(r) = self.load(index)? {
            return Ok(r);
        }
        let r = f()?;
        self.store(index, &r)?;
        Ok(r)
    }

    /// How many units are stored.
    pub fn finished(&self) -> usize {
        count_units(&self.dir)
    }

    /// Remove the journal (the job's output is written).
    pub fn remove(&self) -> Result<()> {
        std::fs::remove_dir_all(&self.dir).map_err(|source| Error::Io { path: self.dir.clone(), source })
    }

    /// After a failure: remove the journal if it holds no finished unit
    /// (nothing to resume, so nothing is left behind); keep it otherwise.
    pub fn abandon(&self) {
        if self.finished() == 0 {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Refuse the journal at `dir` unless its `job.json` is this job's.
fn check_job(dir: &Path, job_path: &Path, kind: &str, seed: u64, fingerprint: &str) -> Result<()> {
    let job: JobFile = crate::io::read_json(job_path)?;
    if job.schema != JOURNAL_SCHEMA || job.fingerprint != fingerprint {
        return Err(Error::Usage(format!(
            "{}: this journal belongs to a different job ({} {}, seed {}, fingerprint {}; this job is {kind} {}, seed {seed}, fingerprint {}): its inputs, parameters, seed or selfwire version differ; remove it to start afresh",
            dir.display(),
            job.kind,
            job.version,
            job.seed,
            short(&job.fingerprint),
            crate::VERSION,
            short(fingerprint),
        )));
    }
    Ok(())
}

fn count_units(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .filter(|e| {
                    let n = e.file_name();
                    let n = n.to_string_lossy();
                    n.starts_with("unit-") && n.ends_with(".json")
                })
                .count()
        })
        .unwrap_or(0)
}

fn short(f: &str) -> &str {
    &f[..f.len().min(12)]
}

/// A journal for a sweep (`plan`, `validate`, `calibrate`), whose variants
/// are built inside the sweep: it is opened at the first unit, with a
/// fingerprint over the variants that unit is given, so it covers exactly
/// what the units' results depend on. Use [`SweepJournal::run_unit`] as the
/// sweep's unit runner.
///
/// With a [`Shard`] the runner runs (or loads) only the shard's units and
/// answers every other unit with [`Error::OtherShard`]; the sweep's unit
/// loop ([`super::run_parallel`]) runs on past those and then ends the sweep
/// with that marker instead of aggregating.
#[derive(Debug)]
pub struct SweepJournal {
    dir: PathBuf,
    resume: bool,
    shard: Option<Shard>,
    /// Units of this shard run or loaded.
    stored: std::sync::atomic::AtomicUsize,
    kind: &'static str,
    seed: u64,
    replicates: u64,
    inputs: Vec<String>,
    journal: OnceLock<std::result::Result<Journal, String>>,
}

impl SweepJournal {
    /// A journal beside `output` for a sweep of `kind` over the files
    /// `inputs`. Fails at once if a journal exists and `resume` is off,
    /// unless this is a `shard`, which joins an existing journal of its job.
    pub fn new(
        output: &Path,
        resume: bool,
        shard: Option<Shard>,
        kind: &'static str,
        seed: u64,
        replicates: u64,
        inputs: &[&Path],
    ) -> Result<SweepJournal> {
        let dir = dir_for(output);
        if shard.is_none() {
            check_absent(&dir, resume)?;
        }
        Ok(SweepJournal {
            dir,
            resume,
            shard,
            stored: Default::default(),
            kind,
            seed,
            replicates,
            inputs: hash_inputs(inputs)?,
            journal: OnceLock::new(),
        })
    }

    /// The shard this sweep runs, if any.
    pub fn shard(&self) -> Option<Shard> {
        self.shard
    }

    /// How many of a sweep's `units` this one runs: its shard's, or all.
    pub fn share(&self, units: u64) -> u64 {
        self.shard.map_or(units, |s| s.count(units))
    }

    /// How many units of this shard were run or loaded (all units without a shard).
    pub fn stored(&self) -> usize {
        self.stored.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// A unit of another shard is answered with the marker [`Error::OtherShard`].
    fn check_shard(&self, index: u64) -> Result<()> {
        match self.shard {
            Some(s) if !s.contains(index) => Err(Error::OtherShard),
            _ => Ok(()),
        }
    }

    /// The journal directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn open(&self, variants: &[Variant]) -> Result<&Journal> {
        let j = self.journal.get_or_init(|| {
            let vs: Vec<serde_json::Value> = variants
                .iter()
                .map(|v| {
                    serde_json::json!({
                        "culture": serde_json::to_value(&v.culture).unwrap_or_default(),
                        "params": super::knobs::params_json(&v.params),
                    })
                })
                .collect();
            let fp = fingerprint(&serde_json::json!({
                "version": crate::VERSION,
                "kind": self.kind,
                "seed": self.seed,
                "replicates": self.replicates,
                "inputs": self.inputs,
                "variants": vs,
            }));
            let mode = match (self.shard, self.resume) {
                (Some(_), _) => Mode::Join,
                (None, true) => Mode::Resume,
                (None, false) => Mode::Fresh,
            };
            Journal::open_mode(&self.dir, self.kind, self.seed, &fp, mode).map_err(|e| e.to_string())
        });
        j.as_ref().map_err(|m| Error::Usage(m.clone()))
    }

    /// Unit runner: the stored result of `unit`, or `f`'s, stored.
    pub fn run_unit<F>(&self, variants: &[Variant], unit: Unit, f: F) -> Result<UnitResult>
    where
        F: FnOnce(&[Variant], Unit) -> Result<UnitResult>,
    {
        let j = self.open(variants)?;
        self.check_shard(unit.index)?;
        let r = j.get_or_run(unit.index, || f(variants, unit))?;
        self.stored.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        if r.unit != unit {
            return Err(Error::Parse {
                path: j.unit_path(unit.index),
                msg: format!("holds {:?}, expected {unit:?}; remove the journal {} to start afresh", r.unit, j.dir.display()),
            });
        }
        Ok(r)
    }

    /// Runner for sweeps whose units return another type (calibrate's
    /// fields): the stored result of unit `index`, or `f`'s, stored.
    pub fn run_indexed<T, F>(&self, variants: &[Variant], index: u64, f: F) -> Result<T>
    where
        T: Serialize + DeserializeOwned,
        F: FnOnce() -> Result<T>,
    {
        let j = self.open(variants)?;
        self.check_shard(index)?;
        let r = j.get_or_run(index, f)?;
        self.stored.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Ok(r)
    }

    /// How many units were already stored when the journal was opened.
    pub fn resumed(&self) -> usize {
        match self.journal.get() {
            Some(Ok(j)) => j.resumed(),
            _ => 0,
        }
    }

    /// The output is written: remove the journal (never a shard's: the
    /// journal is shared with the other shards).
    pub fn finish(&self) -> Result<()> {
        if self.shard.is_some() {
            return Ok(());
        }
        match self.journal.get() {
            Some(Ok(j)) => j.remove(),
            _ => Ok(()),
        }
    }

    /// The sweep failed: keep the journal only if it holds finished units
    /// (and always a shard's, which other shards may be filling).
    pub fn abandon(&self) {
        if self.shard.is_some() {
            return;
        }
        if let Some(Ok(j)) = self.journal.get() {
            j.abandon();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_round_trip_and_foreign_journals_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path().join("out.json.parts");
        let j = Journal::open(&dir, "plan", 1, "aaaa", false).unwrap();
        // Values that need all 17 digits survive the round trip bit for bit.
        let v = vec![0.1 + 0.2, 1.0 / 3.0, 2.0f64.sqrt() * 1e-300, 123456.78901234567];
        let got: Vec<f64> = j.get_or_run(3, || Ok(v.clone())).unwrap();
        assert_eq!(got, v);
        let again: Vec<f64> = j.get_or_run(3, || panic!("unit 3 is stored")).unwrap();
        assert_eq!(again.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), v.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
        assert_eq!(j.finished(), 1);
        // Without --resume an existing journal is an error naming --resume.
        let e = Journal::open(&dir, "plan", 1, "aaaa", false).unwrap_err().to_string();
        assert!(e.contains("--resume") && e.contains("out.json.parts"), "{e}");
        // With --resume, another job's journal is refused.
        let e = Journal::open(&dir, "plan", 2, "bbbb", true).unwrap_err().to_string();
        assert!(e.contains("different job"), "{e}");
        // A unit file copied in from another job is refused too.
        let other = Journal { dir: dir.clone(), fingerprint: "cccc".into(), resumed: 0 };
        other.store(4, &vec![1.0f64]).unwrap();
        let e = j.load::<Vec<f64>>(4).unwrap_err().to_string();
        assert!(e.contains("unit-00000004.json") && e.contains("another job"), "{e}");
        j.remove().unwrap();
        assert!(!dir.exists());
    }

    #[test]
    fn shards_parse_and_split_round_robin() {
        assert_eq!(Shard::parse("3/10").unwrap(), Shard { k: 3, n: 10 });
        assert_eq!(Shard::parse("0/1").unwrap().to_string(), "0/1");
        for bad in ["3/2", "2/2", "a/b", "0/0", "-1/4", "3", "", "1/2/3"] {
            let e = Shard::parse(bad).unwrap_err().to_string();
            assert!(e.starts_with("--shard = ") && !e.contains('\n'), "{bad}: {e}");
        }
        // Every unit in exactly one shard.
        let shards: Vec<Shard> = (0..3).map(|k| Shard { k, n: 3 }).collect();
        for i in 0..10 {
            assert_eq!(shards.iter().filter(|s| s.contains(i)).count(), 1);
        }
        assert!(shards[1].contains(4) && !shards[1].contains(5));
        for n in 0..10 {
            for s in &shards {
                assert_eq!(s.count(n), (0..n).filter(|&i| s.contains(i)).count() as u64, "{s} of {n}");
            }
        }
    }

    #[test]
    fn shards_join_one_journal_at_the_same_moment() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path().join("nested").join("out.json.parts");
        std::thread::scope(|s| {
            for k in 0..8u64 {
                let dir = &dir;
                s.spawn(move || {
                    let j = Journal::open_mode(dir, "plan", 1, "aaaa", Mode::Join).unwrap();
                    j.store(k, &k).unwrap();
                });
            }
        });
        assert_eq!(count_units(&dir), 8);
        let names: Vec<String> = std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.file_name().to_string_lossy().to_string()).collect();
        assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
        let job: JobFile = crate::io::read_json(&dir.join("job.json")).unwrap();
        assert_eq!(job.fingerprint, "aaaa");
        // Joining needs no --resume, but another job's journal is refused.
        Journal::open_mode(&dir, "plan", 1, "aaaa", Mode::Join).unwrap();
        let e = Journal::open_mode(&dir, "plan", 2, "bbbb", Mode::Join).unwrap_err().to_string();
        assert!(e.contains("different job") && e.contains("out.json.parts"), "{e}");
        // A fresh run still refuses it; a resume of the same job continues it.
        assert!(Journal::open_mode(&dir, "plan", 1, "aaaa", Mode::Fresh).is_err());
        assert_eq!(Journal::open_mode(&dir, "plan", 1, "aaaa", Mode::Resume).unwrap().resumed(), 8);
    }

    #[test]
    fn abandon_keeps_only_journals_with_finished_units() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path().join("x.parts");
        Journal::open(&dir, "run", 0, "f", false).unwrap().abandon();
        assert!(!dir.exists());
        let j = Journal::open(&dir, "run", 0, "f", false).unwrap();
        j.store(0, &1u32).unwrap();
        j.abandon();
        assert!(dir.join("unit-00000000.json").exists());
    }
}
