//! `selfwire segment`: flags, checked into a `FileJob`, then the library.

use anyhow::Context;
use selfwire::segment::{self, load::Channel, FileJob, Modality, Params, PixelSizeArg};
use std::path::PathBuf;

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ModalityArg {
    Phase,
    Dhm,
    Brightfield,
    Fluorescence,
    Auto,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ChannelArg {
    Mean,
    R,
    G,
    B,
}

#[derive(clap::Args)]
pub struct Args {
    /// Micrograph: 8/16-bit grayscale or RGB TIFF, PNG or JPEG.
    pub image: PathBuf,
    /// Output culture JSON.
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// Microscope name from the calibration file (pixel size).
    #[arg(long, conflicts_with = "um_per_px")]
    pub microscope: Option<String>,
    /// Pixel size in um (used when the file states none).
    #[arg(long = "um-per-px")]
    pub um_per_px: Option<f64>,
    /// Microscope calibration file.
    #[arg(long, default_value = "calibration/microscopes.toml")]
    pub calibration: PathBuf,
    #[arg(long, value_enum, default_value = "auto")]
    pub modality: ModalityArg,
    /// Channel of an RGB image.
    #[arg(long, value_enum, default_value = "mean")]
    pub channel: ChannelArg,
    /// Page of a multi-page TIFF (0-based).
    #[arg(long, default_value_t = 0)]
    pub page: usize,
    /// Separately imaged stripe pattern of the same field.
    #[arg(long)]
    pub pattern: Option<PathBuf>,
    /// Write an overlay PNG.
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    /// Write the traced neurites as SWC.
    #[arg(long)]
    pub swc: Option<PathBuf>,
    /// Segmentation parameters (JSON object; missing fields take defaults).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Score against a truth file (synth truth JSON or a soma label image)
    /// and print the scores as JSON on stdout.
    #[arg(long)]
    pub score: Option<PathBuf>,
    /// Print per-stage timings on stderr.
    #[arg(long)]
    pub timings: bool,
}

pub fn run(a: Args) -> anyhow::Result<i32> {
    let pixel_size = match (&a.microscope, a.um_per_px) {
        (Some(m), _) => PixelSizeArg::Microscope(m.clone()),
        (None, Some(v)) => {
            if !(v.is_finite() && v > 0.0 && v < 1000.0) {
                return Err(selfwire::Error::invalid("--um-per-px", "um_per_px", v, "must be in (0, 1000)").into());
            }
            PixelSizeArg::UmPerPx(v)
        }
        (None, None) => PixelSizeArg::None,
    };
    let params: Params = match &a.params {
        Some(p) => selfwire::io::read_json(p)?,
        None => Params::default(),
    };
    params.validate(a.params.as_deref().unwrap_or(std::path::Path::new("params")))?;
    let job = FileJob {
        image: a.image.clone(),
        pixel_size,
        calibration: a.calibration.clone(),
        modality: match a.modality {
            ModalityArg::Phase => Modality::Phase,
            ModalityArg::Dhm => Modality::Dhm,
            ModalityArg::Brightfield => Modality::Brightfield,
            ModalityArg::Fluorescence => Modality::Fluorescence,
            ModalityArg::Auto => Modality::Auto,
        },
        channel: match a.channel {
            ChannelArg::Mean => Channel::Mean,
            ChannelArg::R => Channel::R,
            ChannelArg::G => Channel::G,
            ChannelArg::B => Channel::B,
        },
        page: a.page,
        pattern: a.pattern.clone(),
        params,
    };
    // Score inputs are read before any output is written, so a bad truth
    // file leaves nothing behind.
    let truth = match &a.score {
        Some(t) => Some(segment::score::Truth::load(t)?),
        None => None,
    };
    let seg = segment::segment_file(&job)?;
    // Outputs are rendered in memory first, then written.
    let overlay = match &a.overlay {
        Some(p) => {
            let bytes = selfwire::io::read_bytes(&a.image)?;
            let img = segment::load::decode(&a.image, &bytes, job.channel, job.page)?.image;
            Some((p, segment::overlay::png(&img, &seg, p)?))
        }
        None => None,
    };
    selfwire::io::write_json(&a.output, &seg.culture)?;
    if let Some((p, bytes)) = overlay {
        selfwire::io::write_atomic(p, &bytes)?;
    }
    if let Some(p) = &a.swc {
        selfwire::io::write_atomic(p, segment::swc::write(&seg).as_bytes())?;
    }
    if a.timings {
        let total: f64 = seg.timings.iter().map(|t| t.1).sum();
        let parts: Vec<String> = seg.timings.iter().map(|(n, t)| format!("{n} {:.3}s", t)).collect();
        eprintln!("timings: {} (total {:.3}s)", parts.join(", "), total);
    }
    if let Some(t) = truth {
        let s = t.score(&seg.culture);
        println!("{}", serde_json::to_string(&s).context("serialising scores")?);
    }
    Ok(0)
}
