//! Command-line interface: the only module that knows clap. Each subcommand has
//! its own file with its flags (`Args`) and a `run` that turns them into a
//! checked configuration before calling the library.

use clap::{Parser, Subcommand};

mod scenario;
mod simulate;

#[derive(Parser)]
#[command(name = "selfwire", version, about = "Segment neuron cultures, simulate chemotactic self-wiring, compare and plan")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a culture (replicates in parallel, deterministic per seed).
    Simulate(simulate::Args),
    /// List or run the paper's numerical experiments.
    Scenario(scenario::Args),
}

/// Parse the command line and run; returns the process exit code.
pub fn run() -> anyhow::Result<i32> {
    let cli = Cli::parse();
    match cli.command {
        Command::Simulate(a) => simulate::run(a),
        Command::Scenario(a) => scenario::run(a),
    }
}
