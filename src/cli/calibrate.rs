//! `selfwire calibrate observed.json --fit lc[,anisotropy] -o fit.json`.

use anyhow::Result;
use selfwire::compare;
use selfwire::plan::calibrate::{self, CalibrateSpec, Measurement, Observation, Statistic};
use selfwire::plan::journal::SweepJournal;
use selfwire::plan::knobs;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The observation: a segmented culture.json (with `observed`) or a
    /// net.json; several (images of sister cultures) are fitted together.
    #[arg(required = true, num_args = 1..)]
    pub observed: Vec<PathBuf>,
    /// What to fit: `lc` or `lc,anisotropy`.
    #[arg(long, default_value = "lc")]
    pub fit: String,
    /// L_c grid in um: MIN:MAX:N (log-spaced) or a list (default 2 a0 to 60 a0, 12 points).
    #[arg(long)]
    pub lc_grid: Option<String>,
    /// Anisotropy grid: MIN:MAX:N (linear) or a list (default 1:5:5).
    #[arg(long)]
    pub anisotropy_grid: Option<String>,
    /// Statistics to match: a list of `length` (mean connection length) and
    /// `neurite` (total neurite length); `alignment` is added with the anisotropy.
    #[arg(long, default_value = "length,neurite")]
    pub statistics: String,
    /// Render every simulated replicate with synth and segment it like the
    /// observation (a culture written by `selfwire segment`), so both sides
    /// pass through the same measurement.
    #[arg(long)]
    pub through_segmentation: bool,
    /// Replicates per grid point.
    #[arg(long, default_value_t = 8)]
    pub replicates: u64,
    /// Output fit file (selfwire.calibration/1).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Also write a PNG of the calibration objective (chi-square) against
    /// L_c, with the fitted profile and its 95% interval.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    #[command(flatten)]
    pub sweep: super::plan::SweepArgs,
}

pub fn run(a: Args) -> Result<i32> {
    let fit_an = match a.fit.as_str() {
        "lc" => false,
        "lc,anisotropy" | "anisotropy,lc" => true,
        other => anyhow::bail!("--fit = {other:?}: expected `lc` or `lc,anisotropy`"),
    };
    super::plan::check_outputs(&a.output, a.plot.as_deref())?;
    selfwire::plan::check_replicates(std::path::Path::new(""), "--replicates", a.replicates)?;
    let params = super::plan::load_params(&a.sweep.params)?;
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
    let mut obs = Vec::new();
    for path in &a.observed {
        let input = compare::load_input(path)?;
        let mut o = Observation::from_input(&input, path)?;
        o.measurement = match (&input, a.through_segmentation) {
            (_, false) => o.measurement.clone(),
            (compare::Input::Culture(c), true) => Measurement::segmented_like(c, path)?,
            (compare::Input::Network(_), true) => {
                anyhow::bail!("{}: --through-segmentation needs a segmented culture.json, not a net.json", path.display())
            }
        };
        obs.push(o);
    }
    let paths: Vec<&std::path::Path> = a.observed.iter().map(|p| p.as_path()).collect();
    let statistics = Statistic::parse_list(&a.statistics)?;
    let spec = CalibrateSpec { lc_grid_um: lc_grid, anisotropy_grid, replicates: a.replicates, seed: a.sweep.seed, params, statistics };
    calibrate::check_grids(&spec)?;
    let n = (obs.len() * spec.lc_grid_um.len() * spec.anisotropy_grid.as_ref().map_or(1, |g| g.len())) as u64 * spec.replicates;
    // The measurement changes what a unit's result means, so it names the journal's kind.
    let kind = if a.through_segmentation { "calibrate-through-segmentation" } else { "calibrate" };
    let sj = SweepJournal::new(&a.output, a.sweep.resume, a.sweep.shard.shard, kind, a.sweep.seed, a.replicates, &paths)?;
    let pb = super::plan::progress_bar(sj.share(n), a.sweep.quiet, "calibrate");
    let seed = spec.seed;
    let cal = calibrate::calibrate_with(
        &obs,
        &paths,
        &spec,
        |vs, j| sj.run_indexed(vs, j.index, || calibrate::run_job(&obs, vs, seed, j)),
        &|| pb.inc(1),
    );
    pb.finish_and_clear();
    let Some(cal) = super::plan::finish_sweep(&sj, cal, a.sweep.quiet)? else {
        return Ok(0);
    };
    let png = match &a.plot {
        Some(p) => Some((p.as_path(), selfwire::report::calibration_png(&cal)?)),
        None => None,
    };
    super::plan::write_outputs(&a.output, &cal, png)?;
    if let Err(e) = sj.finish() {
        eprintln!("warning: {e}");
    }
    eprintln!("{}", cal.reading);
    for w in &cal.warnings {
        eprintln!("warning: {w}");
    }
    Ok(0)
}
