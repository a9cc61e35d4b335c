//! `selfwire synth`: render a culture, a simulated network or a random scene
//! as a micrograph with its truth JSON.

use selfwire::culture::Stripes;
use selfwire::synth::{self, Look, RenderParams, SceneSpec};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum LookArg {
    Phase,
    Dhm,
    Fluorescence,
    Brightfield,
}

#[derive(clap::Args)]
pub struct Args {
    /// Culture JSON to render (neurites are grown on it).
    #[arg(long, conflicts_with_all = ["network", "random"])]
    pub culture: Option<PathBuf>,
    /// Network JSON to render (replicate 0's neurites and connections).
    #[arg(long, conflicts_with = "random")]
    pub network: Option<PathBuf>,
    /// Generate a random culture with this many somata.
    #[arg(long)]
    pub random: Option<usize>,
    /// Field size of a random culture, um: W,H.
    #[arg(long, default_value = "600,600", value_delimiter = ',')]
    pub size: Vec<f64>,
    /// Stripes of the field: ANGLE,PERIOD,WIDTH[,PHASE] (deg, um); with
    /// --culture they replace the culture's own.
    #[arg(long, value_delimiter = ',', conflicts_with = "network")]
    pub stripes: Option<Vec<f64>>,
    /// Imaging look to render: phase contrast, digital holography (DHM),
    /// fluorescence or brightfield.
    #[arg(long, value_enum, default_value = "phase")]
    pub look: LookArg,
    /// Pixel size of the rendered image, um (0.01 to 100; written into the
    /// TIFF's ImageJ calibration).
    #[arg(long = "um-per-px", default_value_t = 1.0)]
    pub um_per_px: f64,
    /// Seed of the scene (ChaCha8 stream 0) and the noise (stream 1); the
    /// same seed gives the same bytes. Recorded in the truth file.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output image (.tif: 16-bit with ImageJ calibration; .png: 8 or 16-bit).
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// Output truth JSON.
    #[arg(long)]
    pub truth: PathBuf,
    /// Bits per sample of the output image: 8 or 16 (TIFF output is 16-bit).
    #[arg(long = "bit-depth", default_value_t = 16)]
    pub bit_depth: u8,
    /// Debris particles per mm^2 of field, 0.6-2 um in radius (0 to 100000; default 120).
    #[arg(long = "debris-per-mm2")]
    pub debris_per_mm2: Option<f64>,
    /// Fraction of somata given a touching partner (0 to 1).
    #[arg(long = "touching-fraction", default_value_t = 0.15)]
    pub touching_fraction: f64,
    /// Expected photons per pixel at the background (at a soma's peak in
    /// fluorescence), which sets the Poisson noise (1 to 1000000; fewer is
    /// noisier; default 1000).
    #[arg(long)]
    pub photons: Option<f64>,
    /// Peak-to-centre variation of the uneven illumination, a fraction (0 to
    /// 0.9; default 0.25).
    #[arg(long)]
    pub illumination: Option<f64>,
    /// Contrast of the stripes relative to a soma's amplitude (0 to 1;
    /// default 0.04).
    #[arg(long = "stripe-contrast")]
    pub stripe_contrast: Option<f64>,
}

pub fn run(a: Args) -> anyhow::Result<i32> {
    selfwire::io::check_outputs(&[("-o", &a.output), ("--truth", &a.truth)])?;
    let mut rp = RenderParams {
        look: match a.look {
            LookArg::Phase => Look::Phase,
            LookArg::Dhm => Look::Dhm,
            LookArg::Fluorescence => Look::Fluorescence,
            LookArg::Brightfield => Look::Brightfield,
        },
        um_per_px: a.um_per_px,
        bit_depth: a.bit_depth,
        ..RenderParams::default()
    };
    if let Some(v) = a.debris_per_mm2 {
        rp.debris_per_mm2 = v;
    }
    if let Some(v) = a.photons {
        rp.photons = v;
    }
    if let Some(v) = a.illumination {
        rp.illumination = v;
    }
    if let Some(v) = a.stripe_contrast {
        rp.stripe_contrast = v;
    }
    rp.validate()?;
    if a.size.len() != 2 {
        return Err(selfwire::Error::invalid("--size", "size", format!("{:?}", a.size), "expected W,H in um").into());
    }
    let [w, h] = [a.size[0], a.size[1]];
    if !(w.is_finite() && h.is_finite() && w >= 20.0 && h >= 20.0 && w <= 1.0e5 && h <= 1.0e5) {
        return Err(selfwire::Error::invalid("--size", "size", format!("{w},{h}"), "each edge must be in [20, 100000] um").into());
    }
    let stripes = match &a.stripes {
        Some(v) if !(3..=4).contains(&v.len()) => {
            return Err(selfwire::Error::invalid("--stripes", "stripes", format!("{v:?}"), "expected ANGLE,PERIOD,WIDTH[,PHASE]").into());
        }
        Some(v) => Some(Stripes { angle_deg: v[0], period_um: v[1], width_um: v[2], phase_um: v.get(3).copied().unwrap_or(0.0) }),
        None => None,
    };
    if !(0.0..=1.0).contains(&a.touching_fraction) {
        return Err(selfwire::Error::invalid("--touching-fraction", "touching_fraction", a.touching_fraction, "must be in [0, 1]").into());
    }
    if a.culture.is_none() {
        check_stripes(stripes, [w, h], Path::new("--stripes"))?;
    }
    let spec = SceneSpec { somata: a.random.unwrap_or(0), size_um: [w, h], stripes, touching_fraction: a.touching_fraction, ..SceneSpec::default() };
    let (scene, source) = if let Some(p) = &a.network {
        // The same check compare applies (one function for both).
        let n = selfwire::Network::load(p)?;
        (synth::scene_from_network(&n), format!("network:{}", p.display()))
    } else if let Some(p) = &a.culture {
        let mut c = selfwire::Culture::load(p)?;
        if stripes.is_some() {
            check_stripes(stripes, c.size_um, Path::new(&format!("--stripes (on the field of {})", p.display())))?;
            c.stripes = stripes;
        }
        (synth::scene_from_culture(c, &spec, a.seed), format!("culture:{}", p.display()))
    } else if let Some(n) = a.random {
        if n > 100_000 {
            return Err(selfwire::Error::invalid("--random", "random", n, "at most 100000 somata").into());
        }
        (synth::random_scene(&spec, a.seed), "random".to_string())
    } else {
        return Err(selfwire::Error::Usage("give one of --culture FILE, --network FILE or --random N".into()).into());
    };
    let img = synth::render(&scene, &rp, a.seed)?;
    let bytes = synth::encode(&img, &rp, &a.output)?;
    let params = serde_json::json!({
        "source": source,
        "image": a.output.file_name().map(|s| s.to_string_lossy().to_string()),
        "render": rp,
        "scene": spec,
    });
    let truth = synth::truth(&scene, a.seed, params);
    // Both files are written together: one that cannot be written leaves
    // neither, and an existing image is not replaced without its truth.
    let truth_bytes = selfwire::io::json_bytes(&a.truth, &truth)?;
    selfwire::io::write_files(&[(&a.output, &bytes), (&a.truth, &truth_bytes)])?;
    Ok(0)
}

/// Check stripes against the field they are drawn on (the period's bound is
/// the field's), as a culture's own are checked; `name` is what errors name.
fn check_stripes(stripes: Option<Stripes>, [w, h]: [f64; 2], name: &Path) -> selfwire::Result<()> {
    let mut c = selfwire::Culture::new(w, h);
    c.stripes = stripes;
    c.validate(name)
}
