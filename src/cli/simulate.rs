//! `selfwire simulate`: run replicates of a culture and write `net.json`.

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
    /// Refuse a run whose estimated memory exceeds this many GB (default: 8,
    /// or three quarters of the physical memory where that is less).
    #[arg(long = "max-memory-gb")]
    max_memory_gb: Option<f64>,
}

pub fn run(a: Args) -> anyhow::Result<i32> {
    selfwire::plan::check_replicates(std::path::Path::new(""), "--replicates", a.replicates)?;
    let max_memory = match a.max_memory_gb {
        Some(gb) => io::memory_limit_from_gb("--max-memory-gb", gb)?,
        None => io::default_memory_limit(),
    };
    let mut outputs: Vec<(&str, &std::path::Path)> = vec![("-o", &a.output)];
    if let Some(p) = &a.render {
        outputs.push(("--render", p));
    }
    if let Some(p) = &a.swc {
        outputs.push(("--swc", p));
    }
    io::check_outputs(&outputs)?;
    let culture = Culture::load(&a.culture)?;
    if culture.somata.is_empty() {
        return Err(selfwire::Error::invalid(&a.culture, "somata", "[]", "the culture has no somata to simulate").into());
    }
    let params = match &a.params {
        Some(p) => Params::load(p)?,
        None => Params::default(),
    };
    // Refused before anything is allocated: replicates run in parallel, each
    // with its own transient fields.
    sim::limits::check(&culture, &params, a.replicates, rayon::current_num_threads() as u64, max_memory)
        .map_err(|e| e.with_path(&a.culture))?;
    let net = sim::simulate(&culture, &params, a.seed, a.replicates).map_err(|e| e.with_path(&a.culture))?;
    // Every output is rendered in memory, then all are written together, so
    // a failure on one (say an unwritable --render path) leaves none behind.
    let net_bytes = io::json_bytes(&a.output, &net)?;
    let png = match &a.render {
        Some(p) => Some((p, selfwire::report::network_png(&net, 0).map_err(|e| e.with_path(p))?)),
        None => None,
    };
    let swc = a.swc.as_ref().map(|p| (p, selfwire::render::network_swc(&net, 0)));
    let mut files: Vec<(&std::path::Path, &[u8])> = vec![(&a.output, &net_bytes)];
    if let Some((p, b)) = &png {
        files.push((p, b));
    }
    if let Some((p, s)) = &swc {
        files.push((p, s.as_bytes()));
    }
    io::write_files(&files)?;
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
