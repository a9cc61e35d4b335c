//! `selfwire run IMAGE -o DIR` (or `--culture culture.json -o DIR`): the whole job.

use anyhow::Result;
use selfwire::report::job::{self, Job};
use selfwire::segment::{self, load::Channel, FileJob, Modality, PixelSizeArg};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The micrograph to segment.
    pub image: Option<PathBuf>,
    /// Start from an already segmented culture.json instead of an image.
    #[arg(long, conflicts_with = "image")]
    pub culture: Option<PathBuf>,
    /// Output directory (must not exist, or be empty).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Pixel size in um (used when the image file states none).
    #[arg(long = "um-per-px")]
    pub um_per_px: Option<f64>,
    /// Microscope name from the calibration file (pixel size).
    #[arg(long, conflicts_with = "um_per_px")]
    pub microscope: Option<String>,
    /// Microscope calibration file.
    #[arg(long, default_value = "calibration/microscopes.toml")]
    pub calibration: PathBuf,
    /// Separately imaged stripe pattern of the same field.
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
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(a: Args) -> Result<i32> {
    job::check_output_dir(&a.output)?;
    let params = super::plan::load_params(&a.params)?;
    if a.replicates == 0 {
        anyhow::bail!("--replicates = 0: must be >= 1");
    }
    let (culture, path, overlay) = match (&a.culture, &a.image) {
        (Some(c), _) => (selfwire::Culture::load(c)?, c.clone(), None),
        (None, Some(img)) => {
            let pixel_size = match (&a.microscope, a.um_per_px) {
                (Some(m), _) => PixelSizeArg::Microscope(m.clone()),
                (None, Some(v)) if v.is_finite() && v > 0.0 && v < 1000.0 => PixelSizeArg::UmPerPx(v),
                (None, Some(v)) => anyhow::bail!("--um-per-px = {v}: must be in (0, 1000)"),
                (None, None) => PixelSizeArg::None,
            };
            let fj = FileJob {
                image: img.clone(),
                pixel_size,
                calibration: a.calibration.clone(),
                modality: Modality::Auto,
                channel: Channel::Mean,
                page: 0,
                pattern: a.pattern.clone(),
                params: segment::Params::default(),
            };
            let seg = segment::segment_file(&fj)?;
            let bytes = selfwire::io::read_bytes(img)?;
            let gray = segment::load::decode(img, &bytes, fj.channel, fj.page)?.image;
            let png = segment::overlay::png(&gray, &seg, &a.output.join("overlay.png"))?;
            (seg.culture, img.clone(), Some(png))
        }
        (None, None) => anyhow::bail!("give an IMAGE or --culture culture.json"),
    };
    let j = Job { seed: a.seed, replicates: a.replicates, params, image: a.image.as_ref().map(|p| p.display().to_string()) };
    let pb = super::plan::progress_bar(a.replicates, a.quiet, "simulate");
    let out = job::run_job(&culture, &path, overlay.as_deref(), &j, &a.output, &|| pb.inc(1))?;
    pb.finish_and_clear();
    if !a.quiet {
        for l in &out.reading {
            eprintln!("{l}");
        }
        eprintln!("wrote {}: {}", out.dir.display(), out.files.join(", "));
    }
    Ok(0)
}
