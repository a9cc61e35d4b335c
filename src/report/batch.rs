//! Batch mode of `selfwire run`: several micrographs (listed, a folder, or a
//! glob), each processed into its own subfolder `OUT/<stem>/` exactly as a
//! single run would, going on past images that fail. `OUT/summary.json`
//! (schema `selfwire.batch/1`) lists each image with its status, the reason
//! of a failure and its output folder.
//!
//! A subfolder is renamed into place whole ([`super::job`]), so with
//! `resume` an image whose subfolder has its `report.html` is done and is
//! skipped; an image that was interrupted mid-simulation resumes from its
//! journal `OUT/<stem>.parts`.

use super::job::{self, Job};
use crate::culture::Culture;
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Schema name of a batch summary.
pub const BATCH_SCHEMA: &str = "selfwire.batch/1";

/// File extensions taken from a folder (case-insensitive).
pub const IMAGE_EXTENSIONS: [&str; 5] = ["tif", "tiff", "png", "jpg", "jpeg"];

/// One image of a batch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchEntry {
    /// The image as named (folder entries and glob matches joined to their folder).
    pub input: String,
    /// `ok` or `failed`.
    pub status: String,
    /// Why the image failed (the one-line error), null when ok.
    pub reason: Option<String>,
    /// The output subfolder, relative to OUT; null when failed.
    pub output: Option<String>,
}

/// `OUT/summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchSummary {
    pub schema: String,
    pub version: String,
    pub seed: u64,
    pub replicates: u64,
    pub params: serde_json::Value,
    pub images: Vec<BatchEntry>,
    pub ok: usize,
    pub failed: usize,
}

fn has_glob(s: &str) -> bool {
    s.contains(['*', '?', '['])
}

/// Whether the positional inputs of `run` make a batch: several paths, a
/// folder, or a glob pattern.
pub fn is_batch(inputs: &[PathBuf]) -> bool {
    match inputs {
        [] => false,
        [one] => one.is_dir() || has_glob(&one.to_string_lossy()),
        _ => true,
    }
}

/// Expand the inputs into image files: a folder gives its image files
/// ([`IMAGE_EXTENSIONS`], not hidden, sorted by name); a pattern with `*`,
/// `?` or `[...]` in its file name gives the matching files (sorted); any
/// other path is taken as given (a missing file fails as an image).
pub fn expand_inputs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        let s = p.to_string_lossy();
        if p.is_dir() {
            let mut found: Vec<PathBuf> = list_dir(p)?
                .into_iter()
                .filter(|f| {
                    let ext = f.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
                    IMAGE_EXTENSIONS.contains(&ext.as_str())
                })
                .collect();
            if found.is_empty() {
                return Err(Error::Usage(format!("{}: no image files (.{}) in this folder", p.display(), IMAGE_EXTENSIONS.join(", ."))));
            }
            out.append(&mut found);
        } else if has_glob(&s) {
            let name = p.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
            let parent = p.parent().filter(|d| !d.as_os_str().is_empty());
            if parent.is_some_and(|d| has_glob(&d.to_string_lossy())) || !has_glob(&name) {
                return Err(Error::Usage(format!("{s}: wildcards (*, ?, [...]) are supported in the file name only")));
            }
            let dir = parent.map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
            let pat: Vec<char> = name.chars().collect();
            let mut found: Vec<PathBuf> = list_dir(&dir)?
                .into_iter()
                .filter(|f| {
                    let n: Vec<char> = f.file_name().map(|n| n.to_string_lossy().chars().collect()).unwrap_or_default();
                    glob_match(&pat, &n)
                })
                .map(|f| match parent {
                    Some(_) => f,
                    // `*.tif` names files of the current folder as `x.tif`, not `./x.tif`.
                    None => PathBuf::from(f.file_name().unwrap_or_default()),
                })
                .collect();
            if found.is_empty() {
                return Err(Error::Usage(format!("{s}: no file matches this pattern")));
            }
            out.append(&mut found);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

/// Regular, non-hidden files of `dir`, sorted by name.
fn list_dir(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|source| Error::Io { path: dir.to_path_buf(), source })?;
    let mut v: Vec<PathBuf> = rd
        .flatten()
        .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    Ok(v)
}

/// Shell-style match of a whole file name: `*` any run, `?` one character,
/// `[abc]`, `[a-z]` and `[!abc]` one character of (not of) a set.
pub fn glob_match(pat: &[char], s: &[char]) -> bool {
    match pat.first() {
        None => s.is_empty(),
        Some('*') => (0..=s.len()).any(|k| glob_match(&pat[1..], &s[k..])),
        Some('?') => !s.is_empty() && glob_match(&pat[1..], &s[1..]),
        Some('[') => {
            let Some(close) = pat.iter().skip(2).position(|&c| c == ']').map(|i| i + 2) else {
                return s.first() == Some(&'[') && glob_match(&pat[1..], &s[1..]);
            };
            let Some(&c) = s.first() else { return false };
            let (negate, set) = match pat[1] {
                '!' | '^' => (true, &pat[2..close]),
                _ => (false, &pat[1..close]),
            };
            let mut hit = false;
            let mut i = 0;
            while i < set.len() {
                if i + 2 < set.len() && set[i + 1] == '-' {
                    hit |= set[i] <= c && c <= set[i + 2];
                    i += 3;
                } else {
                    hit |= set[i] == c;
                    i += 1;
                }
            }
            hit != negate && glob_match(&pat[close + 1..], &s[1..])
        }
        Some(&p) => s.first() == Some(&p) && glob_match(&pat[1..], &s[1..]),
    }
}

/// Output subfolder names: each image's stem, or its whole file name where
/// two stems collide (`a.tif` and `a.png`). Names that still collide (the
/// same file name in two folders) are an error.
pub fn folder_names(images: &[PathBuf]) -> Result<Vec<String>> {
    let stem = |p: &PathBuf| p.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    let file = |p: &PathBuf| p.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    let stems: Vec<String> = images.iter().map(stem).collect();
    let names: Vec<String> = images
        .iter()
        .zip(&stems)
        .map(|(p, s)| if stems.iter().filter(|t| *t == s).count() > 1 { file(p) } else { s.clone() })
        .collect();
    for (i, n) in names.iter().enumerate() {
        if n.is_empty() || n == "summary.json" || n.starts_with('.') {
            return Err(Error::Usage(format!("{}: cannot name an output folder after this path", images[i].display())));
        }
        if let Some(j) = names[..i].iter().position(|m| m == n) {
            return Err(Error::Usage(format!(
                "{} and {}: both would be written to the folder {n}; run them in separate batches",
                images[j].display(),
                images[i].display()
            )));
        }
    }
    Ok(names)
}

/// Turns one image into its culture and overlay PNG (segmentation).
pub type Segmenter<'a> = dyn Fn(&Path) -> Result<(Culture, Vec<u8>)> + 'a;

/// Whether a finished image folder's provenance agrees with the pixel size
/// the batch is given now: a size the file states itself is the file's
/// (checked with its checksum); one from the command line must be the same.
pub type PixelSizeCheck<'a> = dyn Fn(&crate::culture::Provenance) -> bool + 'a;

/// With `resume`, refuse (before any work) an OUT that another job wrote:
/// its `summary.json`, or a finished image folder, with another seed,
/// replicate count, parameters or selfwire version, or a finished folder of
/// an image whose content or pixel size changed since. Without this a
/// resumed batch would skip those folders and mix two jobs in one OUT.
pub fn check_resumable(images: &[PathBuf], names: &[String], out: &Path, job: &Job, pixel_size: &PixelSizeCheck) -> Result<()> {
    let params = job.params.to_json();
    let refuse = |path: &Path, what: String| {
        Error::Usage(format!(
            "{}: written by a different job ({what}; this job is selfwire {}, seed {}, {} replicates); a resumed batch never mixes jobs: remove {} or choose a new output directory",
            path.display(),
            crate::VERSION,
            job.seed,
            job.replicates,
            out.display()
        ))
    };
    let summary_path = out.join("summary.json");
    if summary_path.is_file() {
        let s: serde_json::Value = crate::io::read_json(&summary_path)?;
        if s["version"] != crate::VERSION || s["seed"] != job.seed || s["replicates"] != job.replicates || s["params"] != params {
            return Err(refuse(&summary_path, format!("selfwire {}, seed {}, {} replicates{}", s["version"].as_str().unwrap_or("?"), s["seed"], s["replicates"], if s["params"] != params { ", other parameters" } else { "" })));
        }
    }
    for (img, name) in images.iter().zip(names) {
        let dir = out.join(name);
        if !dir.join("report.html").is_file() {
            continue;
        }
        let net_path = dir.join("net.json");
        let net: serde_json::Value = crate::io::read_json(&net_path)?;
        let reps = net["replicates"].as_array().map_or(0, |r| r.len()) as u64;
        if net["version"] != crate::VERSION || net["seed"] != job.seed || reps != job.replicates || net["params"] != params {
            return Err(refuse(&net_path, format!("selfwire {}, seed {}, {reps} replicates{}", net["version"].as_str().unwrap_or("?"), net["seed"], if net["params"] != params { ", other parameters" } else { "" })));
        }
        let culture_path = dir.join("culture.json");
        let culture = Culture::load(&culture_path)?;
        let sha = crate::segment::sha256_hex(&crate::io::read_bytes(img)?);
        match &culture.provenance {
            Some(p) if p.image_sha256 == sha && pixel_size(p) => {}
            Some(p) if p.image_sha256 == sha => {
                return Err(refuse(&culture_path, format!("{} at {} um per pixel ({})", img.display(), p.um_per_px, p.pixel_size_source)));
            }
            _ => return Err(refuse(&culture_path, format!("another content of {}", img.display()))),
        }
    }
    Ok(())
}

/// Run the job on every image into `out/<name>/`, going on past failures,
/// and write `out/summary.json`. `out` must be absent or empty unless
/// `resume`, and with `resume` it must be this job's ([`check_resumable`]).
/// `on_image` hears about each image when it is done.
#[allow(clippy::too_many_arguments)]
pub fn run_batch(
    images: &[PathBuf],
    out: &Path,
    job: &Job,
    resume: bool,
    segment: &Segmenter,
    pixel_size: &PixelSizeCheck,
    progress: &(dyn Fn() + Sync),
    on_image: &dyn Fn(usize, &BatchEntry),
) -> Result<BatchSummary> {
    crate::plan::outputs::check_dir("--output", out)?;
    if !resume {
        job::check_output_dir(out)?;
    }
    let names = folder_names(images)?;
    if resume {
        check_resumable(images, &names, out, job, pixel_size)?;
    }
    crate::plan::outputs::create_dir("--output", out)?;
    let mut entries = Vec::new();
    for (i, (img, name)) in images.iter().zip(&names).enumerate() {
        let dir = out.join(name);
        let done = resume && dir.join("report.html").is_file();
        let result = if done {
            Ok(())
        } else {
            // A panic in one image must not end a weekend's batch: it is
            // reported as that image's failure (its message is on stderr).
            let one = || -> Result<()> {
                let (culture, overlay) = segment(img)?;
                let j = Job { image: Some(img.display().to_string()), ..job.clone() };
                job::run_job(&culture, img, Some(&overlay), &j, &dir, resume, progress).map(|_| ())
            };
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(one)).unwrap_or_else(|p| {
                let msg = p
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| p.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                Err(Error::Usage(format!("{}: internal error (panic: {msg})", img.display())))
            })
        };
        let e = match result {
            Ok(()) => BatchEntry { input: img.display().to_string(), status: "ok".into(), reason: None, output: Some(name.clone()) },
            Err(e) => BatchEntry { input: img.display().to_string(), status: "failed".into(), reason: Some(e.to_string()), output: None },
        };
        on_image(i, &e);
        entries.push(e);
    }
    let ok = entries.iter().filter(|e| e.status == "ok").count();
    let summary = BatchSummary {
        schema: BATCH_SCHEMA.into(),
        version: crate::VERSION.into(),
        seed: job.seed,
        replicates: job.replicates,
        params: job.params.to_json(),
        failed: entries.len() - ok,
        ok,
        images: entries,
    };
    crate::io::write_json(&out.join("summary.json"), &summary)?;
    Ok(summary)
}

/// The summary as a plain-text table: image, status, output folder or reason.
pub fn table(s: &BatchSummary) -> String {
    let w = s.images.iter().map(|e| e.input.chars().count()).max().unwrap_or(5).max(5);
    let mut t = format!("{:<w$}  {:<6}  output / reason\n", "image", "status");
    for e in &s.images {
        let what = e.output.as_deref().or(e.reason.as_deref()).unwrap_or("");
        t.push_str(&format!("{:<w$}  {:<6}  {what}\n", e.input, e.status));
    }
    t.push_str(&format!("{} ok, {} failed\n", s.ok, s.failed));
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(p: &str, s: &str) -> bool {
        glob_match(&p.chars().collect::<Vec<_>>(), &s.chars().collect::<Vec<_>>())
    }

    #[test]
    fn globs_match_like_a_shell() {
        assert!(m("*.tif", "a.tif") && m("*.tif", ".tif") && !m("*.tif", "a.tiff"));
        assert!(m("p?ase_*.t*", "phase_plain.tif"));
        assert!(m("[a-c]x", "bx") && !m("[a-c]x", "dx") && m("[!a-c]x", "dx"));
        assert!(m("*[0-9].png", "img12.png") && !m("*[0-9].png", "img.png"));
        assert!(m("[x", "[x"), "an unclosed bracket is literal");
    }

    #[test]
    fn folders_are_stems_unless_they_collide() {
        let p = |v: &[&str]| v.iter().map(PathBuf::from).collect::<Vec<_>>();
        assert_eq!(folder_names(&p(&["s/a.tif", "s/b.png"])).unwrap(), vec!["a", "b"]);
        assert_eq!(folder_names(&p(&["s/a.tif", "s/a.png", "c.tif"])).unwrap(), vec!["a.tif", "a.png", "c"]);
        let e = folder_names(&p(&["x/a.tif", "y/a.tif"])).unwrap_err().to_string();
        assert!(e.contains("x/a.tif and y/a.tif"), "{e}");
    }

    #[test]
    fn folders_and_patterns_expand_sorted() {
        let d = tempfile::tempdir().unwrap();
        for f in ["b.tif", "a.PNG", "a.truth.json", ".hidden.tif", "c.jpeg"] {
            std::fs::write(d.path().join(f), b"x").unwrap();
        }
        let names = |v: Vec<PathBuf>| v.iter().map(|p| p.file_name().unwrap().to_string_lossy().to_string()).collect::<Vec<_>>();
        assert_eq!(names(expand_inputs(&[d.path().to_path_buf()]).unwrap()), vec!["a.PNG", "b.tif", "c.jpeg"]);
        assert_eq!(names(expand_inputs(&[d.path().join("*.t*")]).unwrap()), vec!["a.truth.json", "b.tif"]);
        let e = expand_inputs(&[d.path().join("*.gif")]).unwrap_err().to_string();
        assert!(e.contains("no file matches"), "{e}");
        assert!(is_batch(&[d.path().to_path_buf()]) && is_batch(&[d.path().join("*.tif")]));
        assert!(!is_batch(&[d.path().join("b.tif")]));
    }
}
