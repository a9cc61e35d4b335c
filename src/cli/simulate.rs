//! `selfwire simulate`: run replicates of a culture and write `net.json`.

use anyhow::Context;
use selfwire::sim::{self, Params};
use selfwire::{io, Culture};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Culture file (schema selfwire.culture/1), e.g. from `selfwire segment`.
    #[arg(long)]
    culture: PathBuf,
    /// Parameter overrides (TOML, same keys as calibration/model.toml).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Base seed; replicate k uses RNG stream k.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of replicates.
    #[arg(long, default_value_t = 1)]
    replicates: u64,
    /// Output network file.
    #[arg(short = 'o', long)]
    output: PathBuf,
    /// Also draw replicate 0 as a PNG.
    #[arg(long)]
    render: Option<PathBuf>,
    /// Also write replicate 0's neurites as SWC (um).
    #[arg(long)]
    swc: Option<PathBuf>,
}

pub fn run(a: Args) -> anyhow::Result<i32> {
    if a.replicates == 0 || a.replicates > 100_000 {
        anyhow::bail!("--replicates = {}: must be between 1 and 100000", a.replicates);
    }
    let culture = Culture::load(&a.culture)?;
    let params = match &a.params {
        Some(p) => Params::load(p)?,
        None => Params::default(),
    };
    let net = sim::simulate(&culture, &params, a.seed, a.replicates).map_err(|e| e.with_path(&a.culture))?;
    io::write_json(&a.output, &net)?;
    if let Some(png) = &a.render {
        selfwire::render::network_png(&net, 0, png).with_context(|| format!("{}", png.display()))?;
    }
    if let Some(swc) = &a.swc {
        io::write_atomic(swc, selfwire::render::network_swc(&net, 0).as_bytes())?;
    }
    let l = &net.lattice;
    eprintln!(
        "selfwire: {} replicate(s) on {} x {} sites (a0 = {} um); somata moved at most {:.2} um onto the lattice{}",
        net.replicates.len(),
        l.sites[0],
        l.sites[1],
        l.a0_um,
        l.max_soma_shift_um,
        if l.shared_cell_somata.is_empty() { String::new() } else { format!("; {} somata share a cell with another", l.shared_cell_somata.len()) }
    );
    Ok(0)
}
