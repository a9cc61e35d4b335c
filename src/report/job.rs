//! The main job after segmentation: simulate a segmented culture, compare the
//! simulation with what was observed, draw the plots and write the report,
//! all into one output directory that appears whole or not at all (it is
//! built in a temporary directory beside it and renamed at the end).
//!
//! Each replicate is a unit of work stored in the journal `<DIR>.parts`
//! beside DIR as soon as it finishes ([`crate::plan::journal`]), so an
//! interrupted job resumes (`resume`) with the replicates it had and ends
//! with the same bytes; the journal is removed once DIR is in place.

use crate::compare::{self, Options, Sample};
use crate::culture::Culture;
use crate::error::{Error, Result};
use crate::plan::journal::{self, Journal};
use crate::segment::{self, FileJob};
use crate::sim::Params;
use std::path::{Path, PathBuf};

/// Checked job configuration.
#[derive(Debug, Clone)]
pub struct Job {
    pub seed: u64,
    pub replicates: u64,
    pub params: Params,
    /// The source image, if the culture came from one (named in the report).
    pub image: Option<String>,
}

/// What the job wrote.
#[derive(Debug, Clone)]
pub struct JobOutput {
    pub dir: PathBuf,
    pub files: Vec<String>,
    pub reading: Vec<String>,
    /// Replicates taken from an interrupted run's journal.
    pub resumed: usize,
}

/// Refuse an output directory that exists and is not empty; say so before any work.
pub fn check_output_dir(dir: &Path) -> Result<()> {
    // The finished folder replaces DIR by its name, so `.` and `..` (and a
    // path ending in them) cannot be one.
    if dir.file_name().is_none() {
        return Err(Error::Usage(format!("{}: --output: name the directory (the finished one takes its place), not . or ..", dir.display())));
    }
    // A link is followed to the folder it names (see `build_dir`), so it must name one.
    if std::fs::symlink_metadata(dir).is_ok_and(|m| m.file_type().is_symlink()) && !dir.is_dir() {
        return Err(Error::Usage(format!("{}: --output: a symbolic link to no folder", dir.display())));
    }
    if dir.exists() {
        let empty = std::fs::read_dir(dir)
            .map_err(|source| Error::Io { path: dir.to_path_buf(), source })?
            .next()
            .is_none();
        if !empty {
            return Err(Error::Usage(format!("{}: exists and is not empty; choose a new output directory", dir.display())));
        }
    }
    Ok(())
}

/// The journal directory of the job writing `dir`: `<DIR>.parts` beside it.
pub fn journal_dir(dir: &Path) -> PathBuf {
    journal::dir_for(dir)
}

/// Refuse, before any work, what `run_job` would refuse: a DIR whose parent
/// folder does not exist (DIR itself is created, its parents never are), a
/// DIR that is not empty, and an interrupted job's journal without `resume`.
pub fn check_start(dir: &Path, resume: bool) -> Result<()> {
    crate::plan::outputs::check_dir("--output", dir)?;
    check_output_dir(dir)?;
    journal::check_absent(&journal_dir(dir), resume)
}

/// Segment the micrograph of `fj` and draw the overlay (`overlay_name` names
/// it in errors): the culture and the overlay PNG.
pub fn segment_image(fj: &FileJob, overlay_name: &Path) -> Result<(Culture, Vec<u8>)> {
    let seg = segment::segment_file(fj)?;
    let bytes = crate::io::read_bytes(&fj.image)?;
    let gray = segment::load::decode(&fj.image, &bytes, fj.channel, fj.page)?.image;
    let png = segment::overlay::png(&gray, &seg, overlay_name)?;
    Ok((seg.culture, png))
}

/// Run the job on `culture` (with its `observed` block) into `dir`.
/// `overlay_png` is the segmentation overlay, if any. With `resume`, the
/// replicates stored in the journal `<DIR>.parts` by an interrupted run of
/// the same job are reused. `progress` is called once per replicate.
pub fn run_job(
    culture: &Culture,
    culture_path: &Path,
    overlay_png: Option<&[u8]>,
    job: &Job,
    dir: &Path,
    resume: bool,
    progress: &(dyn Fn() + Sync),
) -> Result<JobOutput> {
    check_start(dir, resume)?;
    if culture.somata.is_empty() {
        return Err(Error::invalid(culture_path, "somata", "[]", "no somata were found; nothing to simulate"));
    }
    let obs = Sample::from_culture(culture, culture_path)?;
    let prep = crate::sim::Prepared::new(culture, &job.params)?;
    // Replicate r is a pure function of (culture, parameters, seed, r): that
    // and the input file's content are the journal's fingerprint.
    let fp = journal::fingerprint(&serde_json::json!({
        "version": crate::VERSION,
        "kind": "run",
        "seed": job.seed,
        "inputs": journal::hash_inputs(&[culture_path])?,
        "culture": serde_json::to_value(culture).map_err(|e| Error::Parse { path: culture_path.to_path_buf(), msg: format!("cannot serialize: {e}") })?,
        "params": job.params.to_json(),
    }));
    let jr = Journal::open(&journal_dir(dir), "run", job.seed, &fp, resume)?;
    if resume && !cleanup_stale_builds(dir) {
        jr.abandon();
        return Err(Error::Usage(format!("{}: cannot remove the temporary directory of an interrupted run", dir.display())));
    }
    let result = finish_job(culture, culture_path, overlay_png, job, dir, &prep, obs, &jr, progress);
    match &result {
        // DIR is in place; a journal that cannot be removed is only clutter.
        Ok(_) => {
            let _ = jr.remove();
        }
        Err(_) => jr.abandon(),
    }
    result
}

/// Remove `.DIR.tmp-*` build directories that a killed run left beside DIR.
fn cleanup_stale_builds(dir: &Path) -> bool {
    let Ok(dir) = resolve_link(dir) else { return false };
    let (parent, name) = split_dir(&dir);
    let Some(name) = name else { return true };
    let prefix = format!(".{name}.tmp-");
    let Ok(entries) = std::fs::read_dir(&parent) else { return true };
    entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .all(|e| std::fs::remove_dir_all(e.path()).is_ok())
}

fn split_dir(dir: &Path) -> (PathBuf, Option<String>) {
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    (parent, dir.file_name().map(|n| n.to_string_lossy().to_string()))
}

#[allow(clippy::too_many_arguments)]
fn finish_job(
    culture: &Culture,
    culture_path: &Path,
    overlay_png: Option<&[u8]>,
    job: &Job,
    dir: &Path,
    prep: &crate::sim::Prepared,
    obs: Sample,
    jr: &Journal,
    progress: &(dyn Fn() + Sync),
) -> Result<JobOutput> {
    let indices: Vec<u64> = (0..job.replicates).collect();
    let reps: Vec<crate::network::Replicate> =
        crate::plan::run_journaled(&indices, jr, |r| Ok(crate::sim::engine::run(prep, job.seed, r)), progress)?;
    let net = crate::sim::network(prep, job.seed, reps);
    let sim = Sample::from_network(&net, Path::new("net.json"), obs.contacts)?;
    let opts = Options { bin_um: None, resamples: 2000, seed: job.seed };
    let cmp = compare::compare(&obs, Path::new("culture.json"), &sim, Path::new("net.json"), &net.params, &opts)?;
    let hist = super::histogram_png(&cmp)?;
    let net_png = super::network_png(&net, 0)?;
    let html = super::report_html(&super::ReportInput {
        title: format!(
            "selfwire report: {}",
            job.image.clone().unwrap_or_else(|| culture_path.display().to_string())
        ),
        image: job.image.clone(),
        overlay_png,
        network: &net,
        network_png: &net_png,
        comparison: &cmp,
        histogram_png: &hist,
    });
    let mut files = Vec::new();
    build_dir(dir, |tmp| {
        let mut put = |f: &str, bytes: &[u8]| -> Result<()> {
            crate::io::write_atomic(&tmp.join(f), bytes)?;
            files.push(f.to_string());
            Ok(())
        };
        put("culture.json", &json_bytes(culture)?)?;
        put("net.json", &json_bytes(&net)?)?;
        put("comparison.json", &json_bytes(&cmp)?)?;
        if let Some(o) = overlay_png {
            put("overlay.png", o)?;
        }
        put("network.png", &net_png)?;
        put("histogram.png", &hist)?;
        put("report.html", html.as_bytes())
    })?;
    Ok(JobOutput { dir: dir.to_path_buf(), files, reading: cmp.reading.clone(), resumed: jr.resumed() })
}

/// Write the folder `dir` whole or not at all: `fill` writes its files into
/// a build folder `.NAME.tmp-PID` beside it, which then takes the place of
/// `dir` (new or empty: see [`check_output_dir`]). On any error the build
/// folder is removed and `dir` is left as it was. A `dir` that is a symbolic
/// link to a folder is resolved first, so the link ends up pointing at the
/// finished folder. A killed process leaves its build folder behind (`run
/// --resume` removes those of its DIR).
pub fn build_dir<T>(dir: &Path, fill: impl FnOnce(&Path) -> Result<T>) -> Result<T> {
    check_output_dir(dir)?;
    let resolved = resolve_link(dir)?;
    let dir = resolved.as_path();
    let (parent, name) = split_dir(dir);
    let name = name.ok_or_else(|| Error::Usage(format!("{}: --output: not a directory path", dir.display())))?;
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir(&tmp).map_err(|source| Error::Io { path: tmp.clone(), source })?;
    let result = fill(&tmp).and_then(|v| {
        if dir.exists() {
            // Checked empty by the caller before its work, and again here.
            check_output_dir(dir)?;
            std::fs::remove_dir(dir).map_err(|source| Error::Io { path: dir.to_path_buf(), source })?;
        }
        std::fs::rename(&tmp, dir).map_err(|source| Error::Io { path: dir.to_path_buf(), source })?;
        Ok(v)
    });
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

/// `dir`, or the folder it links to when it is a symbolic link: the build
/// folder goes beside the real one, and replaces it.
fn resolve_link(dir: &Path) -> Result<PathBuf> {
    match std::fs::symlink_metadata(dir) {
        Ok(m) if m.file_type().is_symlink() => std::fs::canonicalize(dir).map_err(|source| Error::Io { path: dir.to_path_buf(), source }),
        _ => Ok(dir.to_path_buf()),
    }
}

/// Pretty JSON with a trailing newline, as `io::write_json` writes it.
fn json_bytes<T: serde::Serialize>(v: &T) -> Result<Vec<u8>> {
    let mut b = serde_json::to_vec_pretty(v).map_err(|e| Error::Parse { path: "".into(), msg: format!("cannot serialize: {e}") })?;
    b.push(b'\n');
    Ok(b)
}
