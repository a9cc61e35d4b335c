//! `selfwire run` (placeholder until its issue lands).
#[derive(clap::Args)]
pub struct Args {}
pub fn run(_a: Args) -> anyhow::Result<i32> {
    anyhow::bail!("selfwire run: not available in this build")
}
