//! Command-line interface: the only module that knows clap. Each subcommand has
//! its own file with its flags (`Args`) and a `run` that turns them into a
//! checked configuration before calling the library.

use clap::{Parser, Subcommand};

mod bench;
mod calibrate;
mod compare;
mod plan;
mod run;
mod scenario;
mod segment;
mod simulate;
mod synth;
mod validate;

#[derive(Parser)]
#[command(
    name = "selfwire",
    version,
    about = "Segment neuron cultures, simulate chemotactic self-wiring, compare and plan stripe patterns"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Segment a micrograph into a culture (somata, neurites, stripes, connections).
    Segment(segment::Args),
    /// Render a culture or simulated network as a synthetic micrograph with truth.
    Synth(synth::Args),
    /// Simulate a culture (replicates in parallel, deterministic per seed).
    Simulate(simulate::Args),
    /// List or run the paper's numerical experiments.
    Scenario(scenario::Args),
    /// Compare observed and simulated networks.
    Compare(compare::Args),
    /// Sweep stripe spacings and widths and recommend one.
    Plan(plan::Args),
    /// Validate the model against cultures grown on several spacings.
    Validate(validate::Args),
    /// Fit L_c (and stripe anisotropy) to an observed culture.
    Calibrate(calibrate::Args),
    /// The whole job: segment, simulate, compare, report.
    Run(run::Args),
    /// Benchmarks with side-by-side ratios.
    Bench(bench::Args),
}

/// Parse the command line and run; returns the process exit code.
pub fn run() -> anyhow::Result<i32> {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // --help and --version print as clap lays them out, and succeed.
        Err(e) if !e.use_stderr() => {
            e.print()?;
            return Ok(0);
        }
        // A usage error is one line, like every other error (clap's own
        // layout adds a tip, the usage and a pointer to --help).
        Err(e) => {
            let text = e.render().to_string();
            let first = text.lines().next().unwrap_or("invalid arguments");
            let first = first.strip_prefix("error: ").unwrap_or(first);
            anyhow::bail!("{first} (see selfwire --help)");
        }
    };
    match cli.command {
        Command::Segment(a) => segment::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Scenario(a) => scenario::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Plan(a) => plan::run(a),
        Command::Validate(a) => validate::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Run(a) => run::run(a),
        Command::Bench(a) => bench::run(a),
    }
}
