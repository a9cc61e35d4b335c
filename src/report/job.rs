//! The main job after segmentation: simulate a segmented culture, compare the
//! simulation with what was observed, draw the plots and write the report,
//! all into one output directory that appears whole or not at all (it is
//! built in a temporary directory beside it and renamed at the end).

use crate::compare::{self, Options, Sample};
use crate::culture::Culture;
use crate::error::{Error, Result};
use crate::sim::Params;
use rayon::prelude::*;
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
}

/// Refuse an output directory that exists and is not empty; say so before any work.
pub fn check_output_dir(dir: &Path) -> Result<()> {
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

/// Run the job on `culture` (with its `observed` block) into `dir`.
/// `overlay_png` is the segmentation overlay, if any.
/// `progress` is called once per simulated replicate.
pub fn run_job(
    culture: &Culture,
    culture_path: &Path,
    overlay_png: Option<&[u8]>,
    job: &Job,
    dir: &Path,
    progress: &(dyn Fn() + Sync),
) -> Result<JobOutput> {
    check_output_dir(dir)?;
    if culture.somata.is_empty() {
        return Err(Error::invalid(culture_path, "somata", "[]", "no somata were found; nothing to simulate"));
    }
    let obs = Sample::from_culture(culture, culture_path)?;
    // As `sim::simulate`, with a progress callback per replicate.
    let prep = crate::sim::Prepared::new(culture, &job.params)?;
    let reps: Vec<crate::network::Replicate> = (0..job.replicates)
        .into_par_iter()
        .map(|r| {
            let rep = crate::sim::engine::run(&prep, job.seed, r);
            progress();
            rep
        })
        .collect();
    let net = crate::sim::network(&prep, job.seed, reps);
    let sim = Sample::from_network(&net, Path::new("net.json"))?;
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
    // Build beside the target, then rename: no half-written DIR.
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = dir
        .file_name()
        .ok_or_else(|| Error::Usage(format!("{}: not a directory path", dir.display())))?
        .to_string_lossy()
        .to_string();
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    crate::io::create_dir(&tmp)?;
    let mut files = Vec::new();
    let result = (|| -> Result<()> {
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
        put("report.html", html.as_bytes())?;
        if dir.exists() {
            // Checked empty above.
            std::fs::remove_dir(dir).map_err(|source| Error::Io { path: dir.to_path_buf(), source })?;
        }
        std::fs::rename(&tmp, dir).map_err(|source| Error::Io { path: dir.to_path_buf(), source })
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    Ok(JobOutput { dir: dir.to_path_buf(), files, reading: cmp.reading.clone() })
}

/// Pretty JSON with a trailing newline, as `io::write_json` writes it.
fn json_bytes<T: serde::Serialize>(v: &T) -> Result<Vec<u8>> {
    let mut b = serde_json::to_vec_pretty(v).map_err(|e| Error::Parse { path: "".into(), msg: format!("cannot serialize: {e}") })?;
    b.push(b'\n');
    Ok(b)
}
