//! `selfwire scenario list|run`: the paper's experiments.

use selfwire::sim::{self, scenario, Params};
use selfwire::io;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Subcommand)]
enum Cmd {
    /// List scenarios and their variants.
    List,
    /// Write one variant's culture (and nothing else), e.g. to `plan` it.
    Culture {
        /// Scenario name.
        name: String,
        /// Variant name.
        variant: String,
        /// Seed of random layouts.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output culture file.
        #[arg(short = 'o', long)]
        output: PathBuf,
    },
    /// Run every variant of a scenario.
    Run {
        /// Scenario name (see `selfwire scenario list`).
        name: String,
        /// Replicates (seeds) per variant.
        #[arg(long, default_value_t = 4)]
        seeds: u64,
        /// Base seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Parameter overrides applied before the scenario's own settings.
        #[arg(long)]
        params: Option<PathBuf>,
        /// Output directory, new or empty (its parent must exist): VARIANT.net.json per variant and summary.json, written whole or not at all.
        #[arg(short = 'o', long)]
        output: PathBuf,
    },
}

pub fn run(a: Args) -> anyhow::Result<i32> {
    match a.cmd {
        Cmd::List => {
            for s in scenario::SCENARIOS {
                println!("{:<20} {:<45} {}", s.name, s.variants.join(","), s.figure);
            }
            Ok(0)
        }
        Cmd::Culture { name, variant, seed, output } => {
            let (culture, _) = scenario::setup(&name, &variant, seed, &Params::default())?;
            io::write_json(&output, &culture)?;
            Ok(0)
        }
        Cmd::Run { name, seeds, seed, params, output } => {
            if seeds == 0 || seeds > 10_000 {
                anyhow::bail!("--seeds = {seeds}: must be between 1 and 10000");
            }
            // DIR may be new (its parent must exist: it is never created) or
            // empty, as for `run -o DIR`: a DIR holding other files, say an
            // earlier run's variants, is refused before any work, so it
            // never ends up a mix of two runs.
            selfwire::plan::outputs::check_dir("--output", &output)?;
            selfwire::report::job::check_output_dir(&output)?;
            let sc = scenario::find(&name)?;
            let base = match &params {
                Some(p) => Params::load(p)?,
                None => Params::default(),
            };
            // The files are written into a folder beside DIR that then takes
            // its place: DIR appears whole or not at all, and a variant that
            // fails leaves nothing behind.
            let variants = selfwire::report::job::build_dir(&output, |staging| {
                let mut variants = serde_json::Map::new();
                for v in sc.variants {
                    let (culture, p) = scenario::setup(&name, v, seed, &base)?;
                    let net = sim::simulate(&culture, &p, seed, seeds)?;
                    io::write_json(&staging.join(format!("{v}.net.json")), &net)?;
                    let mut summary = scenario::summarize(&name, &net);
                    // The parameters this variant ran with (the base plus the
                    // scenario's own settings), as in its net.json.
                    summary["params"] = p.to_json();
                    variants.insert(v.to_string(), summary);
                }
                let summary = serde_json::json!({
                    "schema": "selfwire.scenario-summary/3",
                    "version": selfwire::VERSION,
                    "scenario": name,
                    "figure": sc.figure,
                    "seed": seed,
                    "seeds": seeds,
                    // `params`, as in every other output: the parameters the
                    // scenario started from (the defaults or --params); each
                    // variant's net.json and entry below hold its own.
                    "params": base.to_json(),
                    "variants": variants,
                });
                io::write_json(&staging.join("summary.json"), &summary)?;
                Ok(variants)
            })?;
            let metrics: serde_json::Map<String, serde_json::Value> = variants
                .iter()
                .map(|(k, v)| {
                    let mut m = v.clone();
                    m.as_object_mut().map(|o| o.remove("params"));
                    (k.clone(), m)
                })
                .collect();
            println!("{}", serde_json::to_string_pretty(&metrics)?);
            Ok(0)
        }
    }
}
