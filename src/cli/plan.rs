//! `selfwire plan CULTURE --spacings 5,10,20,30,60 [--widths ...] -o plan.json`.

use anyhow::Result;
use selfwire::plan::journal::{Shard, SweepJournal};
use selfwire::plan::{self, knobs, Objective, PlanSpec};
use selfwire::sim::Params;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// The culture to plan for (culture.json).
    pub culture: PathBuf,
    /// Stripe spacings (centre to centre), in a0 or with a unit suffix: 5,10,50um.
    #[arg(long)]
    pub spacings: String,
    /// Stripe widths, in a0 or with a unit suffix (default: the culture's, else 2 a0).
    #[arg(long)]
    pub widths: Option<String>,
    /// Replicates per spacing and width.
    #[arg(long, default_value_t = 10)]
    pub replicates: u64,
    /// max-alignment, or target-length=UM.
    #[arg(long, default_value = "max-alignment")]
    pub objective: String,
    /// Output plan file (selfwire.plan/1).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Also write a PNG of mean alignment against stripe spacing (one line
    /// per width, with 95% intervals).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    #[command(flatten)]
    pub sweep: SweepArgs,
}

/// Flags every sweep over units shares (`plan`, `calibrate`).
#[derive(clap::Args)]
pub struct SweepArgs {
    /// Base seed; unit k runs on RNG stream k.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Model parameter overrides (TOML).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Continue an interrupted run from its journal `OUTPUT.parts`.
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub shard: ShardArg,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// `--shard K/N`, shared by `plan`, `validate` and `calibrate`.
#[derive(clap::Args)]
pub struct ShardArg {
    /// Run only the units i with i % N == K (one Slurm array task:
    /// $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT), store them in the
    /// journal `OUTPUT.parts` (joining the other shards') and exit without
    /// writing OUTPUT; gather with --resume when all shards are done.
    #[arg(long, value_name = "K/N", value_parser = parse_shard, allow_hyphen_values = true)]
    pub shard: Option<Shard>,
}

/// clap names the flag and the value itself; say only what is wrong.
fn parse_shard(s: &str) -> std::result::Result<Shard, String> {
    Shard::parse(s).map_err(|e| match e {
        selfwire::Error::Invalid { msg, .. } => msg,
        e => e.to_string(),
    })
}

/// A progress bar on stderr, hidden with `--quiet` or when stderr is not a terminal.
pub fn progress_bar(len: u64, quiet: bool, what: &str) -> indicatif::ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(len);
    if let Ok(style) = indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} units, {elapsed} (eta {eta})") {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_message(what.to_string());
    pb
}

/// After a sweep: on failure keep the journal only if it holds finished
/// units; on success say how many units came from it. `None`: a shard's
/// units are stored (said on stderr), and the output is not to be written.
pub fn finish_sweep<T>(sj: &SweepJournal, r: selfwire::Result<T>, quiet: bool) -> Result<Option<T>> {
    if let Some(shard) = sj.shard() {
        return match r {
            Ok(_) | Err(selfwire::Error::OtherShard) => {
                if !quiet {
                    eprintln!(
                        "shard {shard}: {} units stored in {}; gather with --resume when all shards are done",
                        sj.stored(),
                        sj.dir().display()
                    );
                }
                Ok(None)
            }
            Err(e) => Err(e.into()),
        };
    }
    match r {
        Ok(v) => {
            if sj.resumed() > 0 && !quiet {
                eprintln!("resumed {} finished units from {}", sj.resumed(), sj.dir().display());
            }
            Ok(Some(v))
        }
        Err(e) => {
            sj.abandon();
            Err(e.into())
        }
    }
}

/// Refuse, before the journal exists or a unit runs, outputs that could not
/// be written at the end: `-o` and an optional `--plot` (see
/// [`selfwire::io::check_outputs`]).
pub fn check_outputs(output: &Path, plot: Option<&Path>) -> Result<()> {
    let mut outs: Vec<(&str, &Path)> = vec![("--output", output)];
    if let Some(p) = plot {
        outs.push(("--plot", p));
    }
    selfwire::io::check_outputs(&outs)?;
    Ok(())
}

/// Write the output file and its optional plot together (both or neither).
pub fn write_outputs<T: serde::Serialize>(output: &Path, value: &T, plot: Option<(&Path, Vec<u8>)>) -> Result<()> {
    let json = selfwire::io::json_bytes(output, value)?;
    let mut files: Vec<(&Path, &[u8])> = vec![(output, &json)];
    if let Some((p, png)) = &plot {
        files.push((p, png));
    }
    selfwire::io::write_files(&files)?;
    Ok(())
}

/// Default parameters, or the defaults overridden by a TOML file.
pub fn load_params(p: &Option<PathBuf>) -> Result<Params> {
    Ok(match p {
        Some(p) => knobs::load_params(p)?,
        None => Params::default(),
    })
}

pub fn run(a: Args) -> Result<i32> {
    check_outputs(&a.output, a.plot.as_deref())?;
    plan::check_replicates(Path::new(""), "--replicates", a.replicates)?;
    let params = load_params(&a.sweep.params)?;
    let objective = Objective::parse(&a.objective)?;
    let culture = selfwire::Culture::load(&a.culture)?;
    let a0 = knobs::a0_um(&params);
    let spacings = plan::parse_lengths(&a.spacings, a0, "--spacings")?;
    let widths = match &a.widths {
        Some(w) => plan::parse_lengths(w, a0, "--widths")?,
        None => vec![culture.stripes.map(|s| s.width_um).unwrap_or(2.0 * a0)],
    };
    let spec = PlanSpec { spacings_um: spacings, widths_um: widths, replicates: a.replicates, seed: a.sweep.seed, objective, params };
    let n = (spec.spacings_um.len() * spec.widths_um.len()) as u64 * spec.replicates;
    let sj = SweepJournal::new(&a.output, a.sweep.resume, a.sweep.shard.shard, "plan", a.sweep.seed, a.replicates, &[&a.culture])?;
    let pb = progress_bar(sj.share(n), a.sweep.quiet, "plan");
    let seed = spec.seed;
    let p = plan::plan_with(&culture, &a.culture, &spec, |v, u| sj.run_unit(v, u, |v, u| plan::run_unit(v, seed, u)), &|| pb.inc(1));
    pb.finish_and_clear();
    let Some(p) = finish_sweep(&sj, p, a.sweep.quiet)? else {
        return Ok(0);
    };
    let png = match &a.plot {
        Some(path) => Some((path.as_path(), selfwire::report::plan_png(&p)?)),
        None => None,
    };
    write_outputs(&a.output, &p, png)?;
    if let Err(e) = sj.finish() {
        eprintln!("warning: {e}");
    }
    if let Some(r) = &p.recommendation {
        eprintln!("recommended: spacing {:.0} um, width {:.0} um: {}", r.spacing_um, r.width_um, r.reason);
    }
    Ok(0)
}
