//! `selfwire validate manifest.toml -o validation.json`.

use anyhow::Result;
use selfwire::plan::validate::{self, Manifest};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Manifest listing observed cultures grown on different stripe spacings.
    pub manifest: PathBuf,
    /// Output validation file (selfwire.validation/1).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Model parameter overrides (TOML).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(a: Args) -> Result<i32> {
    let params = super::plan::load_params(&a.params)?;
    let m = Manifest::load(&a.manifest)?;
    let pb = super::plan::progress_bar(m.entries.len() as u64 * m.replicates, a.quiet, "validate");
    let v = validate::validate(&m, &params, &|| pb.inc(1))?;
    pb.finish_and_clear();
    selfwire::io::write_json(&a.output, &v)?;
    eprintln!("{}", v.trend.reading);
    Ok(0)
}
