//! `selfwire calibrate observed.json --fit lc[,anisotropy] -o fit.json`.

use anyhow::Result;
use selfwire::compare::{self, Input};
use selfwire::plan::calibrate::{self, CalibrateSpec};
use selfwire::plan::journal::SweepJournal;
use selfwire::plan::knobs;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The observation: a segmented culture.json (with `observed`) or a net.json.
    pub observed: PathBuf,
    /// What to fit: `lc` or `lc,anisotropy`.
    #[arg(long, default_value = "lc")]
    pub fit: String,
    /// L_c grid in um: MIN:MAX:N (log-spaced) or a list (default 2 a0 to 60 a0, 12 points).
    #[arg(long)]
    pub lc_grid: Option<String>,
    /// Anisotropy grid: MIN:MAX:N (linear) or a list (default 1:5:5).
    #[arg(long)]
    pub anisotropy_grid: Option<String>,
    /// Replicates per grid point.
    #[arg(long, default_value_t = 8)]
    pub replicates: u64,
    /// Base seed; unit k runs on RNG stream k.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Model parameter overrides (TOML).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Output fit file (selfwire.calibration/1).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Also plot the objective curve as a PNG.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Continue an interrupted run from its journal `OUTPUT.parts`.
    #[arg(long)]
    pub resume: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(a: Args) -> Result<i32> {
    let fit_an = match a.fit.as_str() {
        "lc" => false,
        "lc,anisotropy" | "anisotropy,lc" => true,
        other => anyhow::bail!("--fit = {other:?}: expected `lc` or `lc,anisotropy`"),
    };
    let params = super::plan::load_params(&a.params)?;
    let a0 = knobs::a0_um(&params);
    let lc_grid = match &a.lc_grid {
        Some(s) => calibrate::parse_grid(s, "--lc-grid", true)?,
        None => calibrate::default_lc_grid(a0),
    };
    let anisotropy_grid = match (fit_an, &a.anisotropy_grid) {
        (true, Some(s)) => Some(calibrate::parse_grid(s, "--anisotropy-grid", false)?),
        (true, None) => Some(calibrate::parse_grid("1:5:5", "--anisotropy-grid", false)?),
        (false, Some(_)) => anyhow::bail!("--anisotropy-grid needs --fit lc,anisotropy"),
        (false, None) => None,
    };
    let input = compare::load_input(&a.observed)?;
    let sample = input.sample(&a.observed)?;
    let culture = match &input {
        Input::Culture(c) => (**c).clone(),
        Input::Network(n) => n.culture.clone(),
    };
    let spec = CalibrateSpec { lc_grid_um: lc_grid, anisotropy_grid, replicates: a.replicates, seed: a.seed, params };
    let n = (spec.lc_grid_um.len() * spec.anisotropy_grid.as_ref().map_or(1, |g| g.len())) as u64 * spec.replicates;
    let sj = SweepJournal::new(&a.output, a.resume, "calibrate", a.seed, a.replicates, &[&a.observed])?;
    let pb = super::plan::progress_bar(n, a.quiet, "calibrate");
    let seed = spec.seed;
    let cal = calibrate::calibrate_with(&sample, &culture, &a.observed, &spec, |v, u| sj.run_unit(v, u, |v, u| selfwire::plan::run_unit(v, seed, u)), &|| pb.inc(1));
    pb.finish_and_clear();
    let cal = super::plan::finish_sweep(&sj, cal, a.quiet)?;
    let png = match &a.plot {
        Some(_) => Some(selfwire::report::calibration_png(&cal)?),
        None => None,
    };
    if let (Some(p), Some(png)) = (&a.plot, &png) {
        selfwire::io::write_atomic(p, png)?;
    }
    selfwire::io::write_json(&a.output, &cal)?;
    if let Err(e) = sj.finish() {
        eprintln!("warning: {e}");
    }
    eprintln!("{}", cal.reading);
    for w in &cal.warnings {
        eprintln!("warning: {w}");
    }
    Ok(0)
}
