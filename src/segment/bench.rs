//! Segmentation benchmark runner: synthesise a 2048 x 2048 16-bit culture,
//! time `segment` on it (one OpenCV thread, best of `repeats`) and, when
//! given, a peer command run on the same image in the same run; report both
//! times, their ratio and both F1 scores. The peer is any program that takes
//! `IMAGE TRUTH` and prints one JSON line with `seconds`, `soma_f1` and
//! `connection_f1` (tests/peers/segment_peer.py does, with scikit-image + skan).

use super::{score, FileJob, Modality, Params, PixelSizeArg};
use crate::error::{Error, Result};
use crate::synth::{self, RenderParams, SceneSpec};
use serde::Serialize;
use std::path::Path;

/// What the peer printed.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct PeerResult {
    pub seconds: f64,
    pub soma_f1: f64,
    pub connection_f1: f64,
}

/// Both sides of one benchmark run.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub schema: &'static str,
    pub version: &'static str,
    pub seed: u64,
    pub image_px: [usize; 2],
    pub somata_truth: usize,
    /// Best wall time of `segment_file` (decode included), seconds.
    pub selfwire_seconds: f64,
    /// The best repeat's stages, seconds, in pipeline order: `load` (the
    /// repeat's wall time less the pipeline's stages: reading and decoding
    /// the file, its checksum, the pixel size and provenance), then
    /// [`super::Segmentation::timings`].
    pub selfwire_stages: Vec<(&'static str, f64)>,
    pub selfwire_soma_f1: f64,
    pub selfwire_connection_f1: f64,
    pub peer: Option<PeerResult>,
    /// Peer seconds over selfwire seconds.
    pub speed_ratio: Option<f64>,
}

/// Run the benchmark in `dir` (image and truth are written there).
pub fn run(dir: &Path, seed: u64, repeats: usize, peer: Option<&[String]>) -> Result<BenchReport> {
    if repeats == 0 {
        return Err(crate::Error::invalid("", "repeats", repeats, "must be >= 1 (the best of the timed runs is reported)"));
    }
    let spec = SceneSpec { somata: 800, size_um: [2048.0, 2048.0], ..SceneSpec::default() };
    let scene = synth::random_scene(&spec, seed);
    let rp = RenderParams::default();
    let img = synth::render(&scene, &rp, seed)?;
    let image = dir.join("bench_2048.tif");
    let truth_path = dir.join("bench_2048.truth.json");
    crate::io::write_atomic(&image, &synth::encode(&img, &rp, &image)?)?;
    let truth = synth::truth(&scene, seed, serde_json::json!({ "render": rp, "scene": spec }));
    crate::io::write_json(&truth_path, &truth)?;
    // One core: OpenCV's own pool is limited to one thread for the timing.
    let threads = opencv::core::get_num_threads().map_err(super::cv::cv_err)?;
    opencv::core::set_num_threads(1).map_err(super::cv::cv_err)?;
    let job = FileJob {
        image: image.clone(),
        pixel_size: PixelSizeArg::None,
        calibration: dir.join("none.toml"),
        modality: Modality::Auto,
        channel: super::load::Channel::Mean,
        page: 0,
        pattern: None,
        params: Params::default(),
    };
    let mut best = f64::INFINITY;
    let mut stages = Vec::new();
    let mut seg = None;
    for _ in 0..repeats.max(1) {
        let t = std::time::Instant::now();
        let s = super::segment_file(&job)?;
        let dt = t.elapsed().as_secs_f64();
        if dt < best {
            best = dt;
            let staged: f64 = s.timings.iter().map(|(_, v)| v).sum();
            stages = std::iter::once(("load", dt - staged)).chain(s.timings.iter().copied()).collect();
        }
        seg = Some(s);
    }
    opencv::core::set_num_threads(threads).map_err(super::cv::cv_err)?;
    let seg = seg.ok_or_else(|| Error::Usage("benchmark ran no repeat".into()))?;
    let scores = score::Truth::Synth(Box::new(truth)).score(&seg.culture);
    let peer = match peer {
        Some(cmd) if !cmd.is_empty() => {
            let out = std::process::Command::new(&cmd[0])
                .args(&cmd[1..])
                .arg(&image)
                .arg(&truth_path)
                .output()
                .map_err(|e| Error::Usage(format!("cannot run peer {:?}: {e}", cmd[0])))?;
            if !out.status.success() {
                return Err(Error::Usage(format!(
                    "peer {:?} failed: {}",
                    cmd[0],
                    crate::io::one_line(&String::from_utf8_lossy(&out.stderr))
                )));
            }
            let text = String::from_utf8_lossy(&out.stdout);
            let line = text.lines().last().unwrap_or("");
            Some(serde_json::from_str::<PeerResult>(line).map_err(|e| Error::Usage(format!("peer output is not the expected JSON: {e}")))?)
        }
        _ => None,
    };
    Ok(BenchReport {
        schema: "selfwire.bench-segment/1",
        version: crate::VERSION,
        seed,
        image_px: [img.w, img.h],
        somata_truth: scene.culture.somata.len(),
        selfwire_seconds: best,
        selfwire_stages: stages,
        selfwire_soma_f1: scores.somata.f1,
        selfwire_connection_f1: scores.connections.map_or(0.0, |c| c.f1),
        speed_ratio: peer.as_ref().map(|p| p.seconds / best),
        peer,
    })
}
