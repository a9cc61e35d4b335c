//! `selfwire validate manifest.toml -o validation.json`.

use anyhow::Result;
use selfwire::plan::journal::SweepJournal;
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
    /// Continue an interrupted run from its journal `OUTPUT.parts`.
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub shard: super::plan::ShardArg,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(a: Args) -> Result<i32> {
    super::plan::check_outputs(&a.output, None)?;
    let params = super::plan::load_params(&a.params)?;
    let m = Manifest::load(&a.manifest)?;
    let mut inputs: Vec<&std::path::Path> = vec![&a.manifest];
    inputs.extend(m.entries.iter().map(|e| e.0.as_path()));
    let sj = SweepJournal::new(&a.output, a.resume, a.shard.shard, "validate", m.seed, m.replicates, &inputs)?;
    let pb = super::plan::progress_bar(sj.share(m.entries.len() as u64 * m.replicates), a.quiet, "validate");
    let seed = m.seed;
    let v = validate::validate_with(&m, &params, |vs, u| sj.run_unit(vs, u, |vs, u| selfwire::plan::run_unit(vs, seed, u)), &|| pb.inc(1));
    pb.finish_and_clear();
    let Some(v) = super::plan::finish_sweep(&sj, v, a.quiet)? else {
        return Ok(0);
    };
    super::plan::write_outputs(&a.output, &v, None)?;
    if let Err(e) = sj.finish() {
        eprintln!("warning: {e}");
    }
    eprintln!("{}", v.trend.reading);
    Ok(0)
}
