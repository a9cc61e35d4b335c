//! `selfwire run IMAGE -o DIR` (or `--culture culture.json -o DIR`): the whole job.

use anyhow::Result;
use selfwire::report::job::{self, Job};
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
    let (culture, path) = match (&a.culture, &a.image) {
        (Some(c), _) => (selfwire::Culture::load(c)?, c.clone()),
        (None, Some(img)) => anyhow::bail!(
            "{}: segmentation is not in this build yet; segment with `selfwire segment` and pass --culture",
            img.display()
        ),
        (None, None) => anyhow::bail!("give an IMAGE or --culture culture.json"),
    };
    let j = Job { seed: a.seed, replicates: a.replicates, params, image: a.image.as_ref().map(|p| p.display().to_string()) };
    let pb = super::plan::progress_bar(a.replicates, a.quiet, "simulate");
    let out = job::run_job(&culture, &path, None, &j, &a.output, &|| pb.inc(1))?;
    pb.finish_and_clear();
    if !a.quiet {
        for l in &out.reading {
            eprintln!("{l}");
        }
        eprintln!("wrote {}: {}", out.dir.display(), out.files.join(", "));
    }
    Ok(0)
}
