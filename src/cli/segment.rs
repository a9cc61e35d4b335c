//! `selfwire segment`: flags, checked into a `FileJob`, then the library.

use anyhow::Context;
use selfwire::segment::{self, load, load::Channel, FileJob, Modality, Params, PixelSizeArg};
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
    /// Microscope calibration file [default: calibration/microscopes.toml,
    /// or the copy built into the binary when that is absent from the
    /// working directory; a file named here must exist].
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Imaging modality (auto: detected from the image).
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
    /// Segmentation parameters: a JSON object inline (`'{"side_branches": true}'`)
    /// or a file holding one; missing fields take defaults.
    #[arg(long)]
    pub params: Option<String>,
    /// Score against a truth file (synth truth JSON or a soma label image)
    /// and print the scores as JSON on stdout.
    #[arg(long)]
    pub score: Option<PathBuf>,
    /// Print per-stage timings on stderr.
    #[arg(long)]
    pub timings: bool,
    /// Refuse images with more pixels than this (default 268435456, 256 Mpx;
    /// at most 16384 px per edge in any case).
    #[arg(long = "max-pixels")]
    pub max_pixels: Option<u64>,
    /// Refuse images whose segmentation is estimated to need more memory
    /// than this many GB (default: 8, or three quarters of the physical
    /// memory where that is less).
    #[arg(long = "max-memory-gb")]
    pub max_memory_gb: Option<f64>,
}

/// The resource limits the flags ask for, checked.
fn limits(a: &Args) -> anyhow::Result<load::Limits> {
    let mut l = load::Limits::default();
    if let Some(px) = a.max_pixels {
        if px == 0 {
            return Err(selfwire::Error::invalid("", "--max-pixels", px, "must be >= 1").into());
        }
        l.max_pixels = px;
    }
    if let Some(gb) = a.max_memory_gb {
        l.max_memory_bytes = selfwire::io::memory_limit_from_gb("--max-memory-gb", gb)?;
    }
    Ok(l)
}

pub fn run(a: Args) -> anyhow::Result<i32> {
    let limits = limits(&a)?;
    load::set_limits(limits);
    // The file is read whole before its header is looked at; one larger than
    // the memory limit is refused before that read.
    if let Ok(m) = std::fs::metadata(&a.image) {
        let need = load::BASE_BYTES + m.len();
        if m.is_file() && need > limits.max_memory_bytes {
            return Err(selfwire::Error::Resource {
                what: format!("{}: reading a {} file", a.image.display(), load::gb(m.len())),
                needed: format!("~{} of memory", load::gb(need)),
                limit: load::gb(limits.max_memory_bytes),
                hint: "raise it with --max-memory-gb".into(),
            }
            .into());
        }
    }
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
    let calibration = segment::calibration_path(a.calibration.as_deref())?;
    let mut outputs: Vec<(&str, &std::path::Path)> = vec![("-o", &a.output)];
    if let Some(p) = &a.overlay {
        outputs.push(("--overlay", p));
    }
    if let Some(p) = &a.swc {
        outputs.push(("--swc", p));
    }
    selfwire::io::check_outputs(&outputs)?;
    let (params, params_name) = match &a.params {
        Some(p) => segment_params(p)?,
        None => (Params::default(), PathBuf::from("params")),
    };
    params.validate(&params_name)?;
    let job = FileJob {
        image: a.image.clone(),
        pixel_size,
        calibration,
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
    if let (Some(t), Some(p)) = (&truth, &a.score) {
        t.check_size(p, &a.image, seg.w, seg.h, seg.um_per_px)?;
    }
    // Outputs are rendered in memory first, then written.
    let overlay = match &a.overlay {
        Some(p) => {
            let bytes = selfwire::io::read_bytes(&a.image)?;
            let img = segment::load::decode(&a.image, &bytes, job.channel, job.page)?.image;
            Some((p, segment::overlay::png(&img, &seg, p)?))
        }
        None => None,
    };
    // All outputs are written together: one that cannot be written leaves
    // none of the others behind.
    let json = selfwire::io::json_bytes(&a.output, &seg.culture)?;
    let swc = a.swc.as_ref().map(|p| (p, segment::swc::write(&seg)));
    let mut files: Vec<(&std::path::Path, &[u8])> = vec![(&a.output, &json)];
    if let Some((p, bytes)) = &overlay {
        files.push((p, bytes));
    }
    if let Some((p, s)) = &swc {
        files.push((p, s.as_bytes()));
    }
    selfwire::io::write_files(&files)?;
    if a.timings {
        let total: f64 = seg.timings.iter().map(|t| t.1).sum();
        let parts: Vec<String> = seg.timings.iter().map(|(n, t)| format!("{n} {:.3}s", t)).collect();
        eprintln!("timings: {} (total {:.3}s)", parts.join(", "), total);
    }
    if let (Some(t), Some(p)) = (truth, &a.score) {
        let s = t.score(&seg.culture);
        let report = segment::score::ScoreReport {
            schema: segment::score::SCORE_SCHEMA,
            version: selfwire::VERSION,
            seed: None,
            image: a.image.display().to_string(),
            truth: p.display().to_string(),
            scores: &s,
        };
        println!("{}", serde_json::to_string(&report).context("serialising scores")?);
    }
    Ok(0)
}

/// `--params`: an inline JSON object when the value starts with `{`, else a
/// file holding one. Anything but an object (an array would fill the fields
/// by position) is refused. Returns the parameters and the name errors use.
fn segment_params(arg: &str) -> anyhow::Result<(Params, PathBuf)> {
    let inline = arg.trim_start().starts_with('{');
    let name = PathBuf::from(if inline { "--params" } else { arg });
    let v: serde_json::Value = if inline {
        serde_json::from_str(arg)
            .map_err(|e| selfwire::Error::Parse { path: name.clone(), msg: format!("invalid JSON: {e}") })?
    } else {
        selfwire::io::read_json(&name)?
    };
    if !v.is_object() {
        let kind = match &v {
            serde_json::Value::Array(_) => "an array",
            serde_json::Value::String(_) => "a string",
            serde_json::Value::Number(_) => "a number",
            serde_json::Value::Bool(_) => "a boolean",
            _ => "null",
        };
        return Err(selfwire::Error::Parse {
            path: name,
            msg: format!("expected a JSON object of segmentation parameters, found {kind}"),
        }
        .into());
    }
    let p: Params = serde_json::from_value(v).map_err(|e| selfwire::Error::Parse { path: name.clone(), msg: format!("invalid parameters: {e}") })?;
    Ok((p, name))
}
