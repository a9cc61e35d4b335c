//! `selfwire run IMAGE -o DIR` (or `--culture culture.json -o DIR`): the whole
//! job. Several images, a folder or a glob make a batch: each image into
//! `DIR/<stem>/`, a `DIR/summary.json`, exit code 1 if any image failed.

use anyhow::Result;
use selfwire::report::batch;
use selfwire::report::job::{self, Job};
use selfwire::segment::{self, load::Channel, FileJob, Modality, PixelSizeArg};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// The micrograph(s) to segment: one image, several, a folder, or a
    /// quoted glob such as 'samples/*.tif' (several make a batch).
    pub image: Vec<PathBuf>,
    /// Start from an already segmented culture.json instead of an image.
    #[arg(long, conflicts_with = "image")]
    pub culture: Option<PathBuf>,
    /// Output directory (must not exist, or be empty; a batch with --resume
    /// continues into it).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Pixel size in um (used when the image file states none).
    #[arg(long = "um-per-px")]
    pub um_per_px: Option<f64>,
    /// Microscope name from the calibration file (pixel size).
    #[arg(long, conflicts_with = "um_per_px")]
    pub microscope: Option<String>,
    /// Microscope calibration file [default: calibration/microscopes.toml,
    /// or the copy built into the binary when that is absent from the
    /// working directory; a file named here must exist].
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Separately imaged stripe pattern of the same field (one image only).
    #[arg(long)]
    pub pattern: Option<PathBuf>,
    /// Replicates to simulate.
    #[arg(long, default_value_t = 10)]
    pub replicates: u64,
    /// Base seed; replicate k runs on RNG stream k.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Model parameter overrides (TOML).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Continue an interrupted run: reuse the replicates in `DIR.parts` (and,
    /// in a batch, skip images whose folder is complete).
    #[arg(long)]
    pub resume: bool,
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(a: Args) -> Result<i32> {
    selfwire::plan::check_replicates(Path::new(""), "--replicates", a.replicates)?;
    let params = super::plan::load_params(&a.params)?;
    let pixel_size = match (&a.microscope, a.um_per_px) {
        (Some(m), _) => PixelSizeArg::Microscope(m.clone()),
        (None, Some(v)) if v.is_finite() && v > 0.0 && v < 1000.0 => PixelSizeArg::UmPerPx(v),
        (None, Some(v)) => anyhow::bail!("--um-per-px = {v}: must be in (0, 1000)"),
        (None, None) => PixelSizeArg::None,
    };
    let calibration = segment::calibration_path(a.calibration.as_deref())?;
    let file_job = |img: &Path| FileJob {
        image: img.to_path_buf(),
        pixel_size: pixel_size.clone(),
        calibration: calibration.clone(),
        modality: Modality::Auto,
        channel: Channel::Mean,
        page: 0,
        pattern: a.pattern.clone(),
        params: segment::Params::default(),
    };
    let j = Job { seed: a.seed, replicates: a.replicates, params, image: None };
    if a.culture.is_none() && batch::is_batch(&a.image) {
        if a.pattern.is_some() {
            anyhow::bail!("--pattern images the stripes of one field; it cannot apply to a batch of images");
        }
        return run_batch(&a, &j, &calibration, &file_job);
    }
    job::check_start(&a.output, a.resume)?;
    let (culture, path, overlay) = match (&a.culture, a.image.as_slice()) {
        (Some(c), _) => (selfwire::Culture::load(c)?, c.clone(), None),
        (None, [img]) => {
            let (culture, png) = job::segment_image(&file_job(img), &a.output.join("overlay.png"))?;
            (culture, img.clone(), Some(png))
        }
        (None, _) => anyhow::bail!("give an IMAGE or --culture culture.json"),
    };
    let j = Job { image: a.image.first().map(|p| p.display().to_string()), ..j };
    let pb = super::plan::progress_bar(a.replicates, a.quiet, "simulate");
    let out = job::run_job(&culture, &path, overlay.as_deref(), &j, &a.output, a.resume, &|| pb.inc(1))?;
    pb.finish_and_clear();
    if !a.quiet {
        for l in &out.reading {
            eprintln!("{l}");
        }
        if out.resumed > 0 {
            eprintln!("resumed {} of {} replicates from {}", out.resumed, a.replicates, job::journal_dir(&a.output).display());
        }
        eprintln!("wrote {}: {}", out.dir.display(), out.files.join(", "));
    }
    Ok(0)
}

/// Batch mode: every image into its own folder, a summary, exit 1 on any failure.
fn run_batch(a: &Args, j: &Job, calibration: &Path, file_job: &dyn Fn(&Path) -> FileJob) -> Result<i32> {
    let images = batch::expand_inputs(&a.image)?;
    let n = images.len();
    let pb = super::plan::progress_bar(n as u64 * a.replicates, a.quiet, "batch");
    let seg = |img: &Path| job::segment_image(&file_job(img), &img.with_extension("overlay.png"));
    let on_image = |i: usize, e: &batch::BatchEntry| {
        if !a.quiet {
            let what = match &e.reason {
                Some(r) => format!("failed: {r}"),
                None => format!("ok: {}", e.input),
            };
            pb.suspend(|| eprintln!("[{}/{n}] {what}", i + 1));
        }
    };
    // A finished image's pixel size, unless the file stated it, came from
    // the flags; resuming with other flags would mix two jobs.
    let pixel_size = |p: &selfwire::culture::Provenance| match p.pixel_size_source.as_str() {
        "cli" => a.um_per_px == Some(p.um_per_px) && a.microscope.is_none(),
        s if s.starts_with("microscope:") => {
            a.microscope.as_deref() == s.strip_prefix("microscope:")
                && a.microscope.as_ref().and_then(|m| segment::microscope(calibration, m).ok()).is_some_and(|m| m.um_per_px == p.um_per_px)
        }
        _ => true,
    };
    let s = batch::run_batch(&images, &a.output, j, a.resume, &seg, &pixel_size, &|| pb.inc(1), &on_image)?;
    pb.finish_and_clear();
    print!("{}", batch::table(&s));
    Ok(if s.failed > 0 { 1 } else { 0 })
}
