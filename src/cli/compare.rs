//! `selfwire compare OBSERVED SIMULATED -o comparison.json [--plot hist.png]`.

use anyhow::Result;
use selfwire::compare::{self, Options};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Observed network: a segmented culture.json (with `observed`) or a net.json.
    pub observed: PathBuf,
    /// Simulated network: a net.json from `selfwire simulate`.
    pub simulated: PathBuf,
    /// Output comparison file (selfwire.comparison/1).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Also draw the observed vs simulated histograms as a PNG.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Also write a self-contained report.html (images embedded).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Common histogram bin width in um (default: the observation's, else 20).
    #[arg(long)]
    pub bin_um: Option<f64>,
    /// Seed of the bootstrap.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Bootstrap resamples.
    #[arg(long, default_value_t = 2000)]
    pub resamples: usize,
}

pub fn run(a: Args) -> Result<i32> {
    if let Some(b) = a.bin_um {
        if !(b.is_finite() && b > 0.0) {
            anyhow::bail!("--bin-um = {b}: must be > 0");
        }
    }
    if a.resamples == 0 || a.resamples > compare::MAX_RESAMPLES {
        return Err(selfwire::Error::invalid("", "--resamples", a.resamples, format!("must be between 1 and {}", compare::MAX_RESAMPLES)).into());
    }
    let mut outputs: Vec<(&str, &std::path::Path)> = vec![("-o", &a.output)];
    if let Some(p) = &a.plot {
        outputs.push(("--plot", p));
    }
    if let Some(p) = &a.report {
        outputs.push(("--report", p));
    }
    selfwire::io::check_outputs(&outputs)?;
    let opts = Options { bin_um: a.bin_um, resamples: a.resamples, seed: a.seed };
    let c = compare::compare_files(&a.observed, &a.simulated, &opts)?;
    // Everything is computed before anything is written.
    let hist = selfwire::report::histogram_png(&c)?;
    let html = match &a.report {
        Some(_) => {
            let net = selfwire::Network::load(&a.simulated)?;
            let net_png = selfwire::report::network_png(&net, 0)?;
            Some(selfwire::report::report_html(&selfwire::report::ReportInput {
                title: format!("selfwire: {} against {}", a.observed.display(), a.simulated.display()),
                image: None,
                overlay_png: None,
                network: &net,
                network_png: &net_png,
                comparison: &c,
                histogram_png: &hist,
            }))
        }
        None => None,
    };
    // All outputs are written together: one that cannot be written leaves
    // none of the others behind.
    let json = selfwire::io::json_bytes(&a.output, &c)?;
    let mut files: Vec<(&std::path::Path, &[u8])> = vec![(&a.output, &json)];
    if let Some(p) = &a.plot {
        files.push((p, &hist));
    }
    if let (Some(p), Some(h)) = (&a.report, &html) {
        files.push((p, h.as_bytes()));
    }
    selfwire::io::write_files(&files)?;
    for line in &c.reading {
        eprintln!("{line}");
    }
    Ok(0)
}
