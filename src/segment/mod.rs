//! Segmentation: a culture micrograph in, a [`Culture`] out (somata in um,
//! stripes or null, field size) with what was observed in it (connections,
//! their length histogram, alignment with the stripes, neurite length).
//!
//! Stages, each a module with its own tests:
//! `load` (decode, header limits, pixel size) -> `preprocess` (flat-field,
//! background, denoise, foreground-bright z-scores) -> `soma` (threshold,
//! opening, distance transform + watershed, size limits) -> `neurite`
//! (multi-scale Hessian ridge, hysteresis, thinning, spur pruning) -> `graph`
//! (segments, connections, alignment) and `stripes` (spectral). `overlay` and
//! `swc` draw and export; `score` matches detections to truth.
//!
//! Everything here is deterministic: no randomness, no parallel reductions.

pub mod bench;
pub mod ccl;
pub mod cv;
pub mod graph;
pub mod load;
pub mod neurite;
pub mod overlay;
pub mod preprocess;
pub mod score;
pub mod soma;
pub mod stripes;
pub mod swc;

use crate::culture::{Alignment, Contacts, Culture, Histogram, Observed, ObservedConnection, Provenance, Soma, SomaKind, Stripes};
use crate::error::{Error, Result};
use load::Gray;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Imaging modality; decides inversion, flat-field and denoising.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Modality {
    /// Phase contrast: bright somata with halos on a mid-grey background.
    Phase,
    /// Digital holographic microscopy phase: bright somata, no halo.
    Dhm,
    /// Brightfield: dark objects on a light background (inverted first).
    Brightfield,
    /// Fluorescence: bright objects on a dark, additive background.
    Fluorescence,
    /// Decide from the grey-level distribution.
    Auto,
}

/// Segmentation parameters. Lengths in micrometres; thresholds in units of
/// the background noise of the stage's own response. Defaults are chosen
/// for cultured rat/mouse neurons (soma diameters 8-25 um, neurites 0.5-3 um).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    /// Smallest soma radius, um (4: neuronal somata are at least ~8 um
    /// across; smaller bright blobs are debris or neurite junctions).
    pub soma_radius_min_um: f64,
    /// Smallest radius of a small soma, um (2.75: the smallest neuronal
    /// somata, cerebellar granule cells, are 5.5-8 um across; debris is
    /// smaller). Regions between this and `soma_radius_min_um`
    /// are found by a second, stricter pass: apart from other somata,
    /// compact, with little of their surroundings above half their height
    /// (`soma_small_ring_max`) and a peak `soma_threshold_z` noise sigmas
    /// above them. At or above `soma_radius_min_um`: no such pass.
    pub soma_radius_small_um: f64,
    /// Largest fraction of a 2-pixel ring around a small soma that may lie
    /// above half its height (0.15: each neurite leaving a small soma
    /// covers 5-10% of the ring; the four arms where two neurites cross
    /// cover 30-45% on synthetic cultures, a node of a dense mesh more).
    pub soma_small_ring_max: f64,
    /// Largest soma radius, um (20: larger regions are clumps or glia).
    pub soma_radius_max_um: f64,
    /// Side of the blocks in which the soma threshold is measured locally,
    /// um (100: five background windows; a block holds dozens of soma
    /// diameters, so somata and neurites stay a minority of its pixels and
    /// its median and MAD measure the substrate, yet it is small against
    /// the changes of culture density across a field). The threshold is
    /// `soma_threshold_z` sigmas above each block's median, by its MAD,
    /// interpolated between blocks, and never above the image-wide one:
    /// dense neurite mesh inflates the image-wide noise figure, and dim
    /// somata in sparser parts clear it only against their own
    /// surroundings.
    pub soma_noise_window_um: f64,
    /// Soma mask threshold above the background, in noise sigmas of the
    /// soma-scale smoothed image (2.5; the half-maximum cut, opening and
    /// compactness test reject what noise passes; higher loses dim somata
    /// in dense cultures).
    pub soma_threshold_z: f64,
    /// Background window radius, um (20: above a soma, well below the
    /// illumination's scale).
    pub background_radius_um: f64,
    /// Ridge filter scales (Gaussian sigma), um; neurites 0.5-3 um wide.
    pub neurite_scales_um: [f64; 3],
    /// Hysteresis thresholds on the ridge response, in robust sigmas.
    pub neurite_high_z: f64,
    pub neurite_low_z: f64,
    /// Neurite pieces shorter than this are dropped, um.
    pub neurite_min_length_um: f64,
    /// Skeleton end branches shorter than this are pruned, um.
    pub spur_length_um: f64,
    /// Skeleton within this distance of a soma attaches to it, um.
    pub attach_um: f64,
    /// Junctions joined by a segment shorter than this are one crossing, um
    /// (a shallow crossing of two blurred neurites splits into two
    /// junctions up to ~3 neurite widths apart). Two forks joined by a shared
    /// ridge of up to three times this are one shallow crossing.
    pub junction_merge_um: f64,
    /// A free neurite end pointing at a soma this close joins it, um (the
    /// ridge response fades over about a soma radius where a neurite
    /// widens into its soma). Within the same distance of a soma a trace
    /// that turns back, or a fork with no straight continuation, is that
    /// soma's (its neurites fused into one ridge as they leave it).
    pub bridge_um: f64,
    /// Two free neurite ends this close that face each other are joined, um
    /// (traces break where a neurite dims or crosses another).
    pub gap_um: f64,
    /// Largest turn that still counts as going straight on at a junction, degrees.
    pub straight_deg: f64,
    /// Follow a neurite into both directions where it ends on the side of
    /// another (false: the image cannot tell which soma owns the other
    /// neurite, so such contacts are not reported; true reports both ends).
    pub side_branches: bool,
    /// Chord length for measuring neurite length and angle, um.
    pub chord_um: f64,
    /// Smallest stripe period searched, um.
    pub stripe_min_period_um: f64,
    /// Spectral peak over ring median needed to report stripes (60: pure
    /// noise peaks stay below ~20).
    pub stripe_min_snr: f64,
    /// Bin width of the connection length histogram, um.
    pub histogram_bin_um: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            soma_radius_min_um: 4.0,
            soma_radius_small_um: 2.75,
            soma_small_ring_max: 0.15,
            soma_radius_max_um: 20.0,
            soma_noise_window_um: 100.0,
            soma_threshold_z: 2.5,
            background_radius_um: 20.0,
            neurite_scales_um: [0.8, 1.3, 2.0],
            neurite_high_z: 8.0,
            neurite_low_z: 2.0,
            neurite_min_length_um: 15.0,
            spur_length_um: 6.0,
            attach_um: 3.0,
            junction_merge_um: 10.0,
            bridge_um: 8.0,
            gap_um: 15.0,
            straight_deg: 45.0,
            side_branches: false,
            chord_um: 8.0,
            stripe_min_period_um: 8.0,
            stripe_min_snr: 60.0,
            histogram_bin_um: 25.0,
        }
    }
}

impl Params {
    /// Check every field; `path` names the parameter source in errors.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let pos = |f: &str, v: f64, max: f64| -> Result<()> {
            if !(v.is_finite() && v > 0.0 && v <= max) {
                return Err(Error::invalid(path, f, v, format!("must be in (0, {max}]")));
            }
            Ok(())
        };
        pos("soma_radius_min_um", self.soma_radius_min_um, 1000.0)?;
        pos("soma_radius_small_um", self.soma_radius_small_um, 1000.0)?;
        pos("soma_small_ring_max", self.soma_small_ring_max, 1.0)?;
        pos("soma_radius_max_um", self.soma_radius_max_um, 1000.0)?;
        pos("soma_noise_window_um", self.soma_noise_window_um, 1.0e5)?;
        if self.soma_radius_max_um < self.soma_radius_min_um {
            return Err(Error::invalid(path, "soma_radius_max_um", self.soma_radius_max_um, "must be >= soma_radius_min_um"));
        }
        pos("soma_threshold_z", self.soma_threshold_z, 1000.0)?;
        pos("background_radius_um", self.background_radius_um, 1.0e4)?;
        for (i, s) in self.neurite_scales_um.iter().enumerate() {
            pos(&format!("neurite_scales_um[{i}]"), *s, 100.0)?;
        }
        pos("neurite_high_z", self.neurite_high_z, 1000.0)?;
        pos("neurite_low_z", self.neurite_low_z, 1000.0)?;
        if self.neurite_low_z > self.neurite_high_z {
            return Err(Error::invalid(path, "neurite_low_z", self.neurite_low_z, "must be <= neurite_high_z"));
        }
        pos("neurite_min_length_um", self.neurite_min_length_um, 1.0e4)?;
        pos("spur_length_um", self.spur_length_um, 1.0e4)?;
        pos("attach_um", self.attach_um, 1000.0)?;
        pos("junction_merge_um", self.junction_merge_um, 1000.0)?;
        pos("bridge_um", self.bridge_um, 1000.0)?;
        pos("gap_um", self.gap_um, 1000.0)?;
        pos("straight_deg", self.straight_deg, 90.0)?;
        pos("chord_um", self.chord_um, 1000.0)?;
        pos("stripe_min_period_um", self.stripe_min_period_um, 1.0e5)?;
        pos("stripe_min_snr", self.stripe_min_snr, 1.0e12)?;
        pos("histogram_bin_um", self.histogram_bin_um, 1.0e5)?;
        Ok(())
    }
}

/// Where the stripes come from.
pub enum PatternSource<'a> {
    /// Detect in the culture image itself.
    Image,
    /// A separately imaged pattern (same field and pixel size).
    Pattern(&'a Gray),
}

/// Everything segmentation produced, for the culture file, overlay and SWC.
pub struct Segmentation {
    pub culture: Culture,
    pub soma_labels: Vec<u32>,
    pub skeleton: Vec<u8>,
    pub graph: graph::Graph,
    pub modality: Modality,
    /// Spectral significance of the best stripe candidate (0 when none).
    pub stripe_snr: f64,
    pub w: usize,
    pub h: usize,
    pub um_per_px: f64,
    /// Time spent per stage, seconds (load excluded), in pipeline order.
    pub timings: Vec<(&'static str, f64)>,
}

fn px(um: f64, um_per_px: f64) -> f64 {
    um / um_per_px
}

/// Longest length the pipeline derives from the pixel size, px: the
/// background window's radius, the largest soma radius and the ridge
/// filter's scales become kernels and windows of about this size, so
/// bounding them bounds every allocation and the time of every filter
/// (at the default 20 um background radius it allows pixels down to
/// 0.02 um, below any light microscope's resolution).
pub const MAX_SCALE_PX: f64 = 1024.0;

/// Refuse a pixel size under which a kernel would not be bounded: a length
/// the pipeline derives from it (background radius, largest soma radius,
/// ridge scale) over [`MAX_SCALE_PX`]. (Images smaller than a soma are
/// fine: they segment into an empty culture. The soma noise window is a
/// block size, clamped to the image where used.) Returns the problem, for
/// the caller to name the image and where the pixel size came from.
pub fn check_scale(um_per_px: f64, p: &Params) -> std::result::Result<(), String> {
    use crate::io::num;
    if !(um_per_px.is_finite() && um_per_px > 0.0) {
        return Err("not a finite number > 0".into());
    }
    let scale = p.neurite_scales_um.iter().copied().fold(0.0, f64::max);
    for (name, um) in [
        ("background_radius_um", p.background_radius_um),
        ("soma_radius_max_um", p.soma_radius_max_um),
        ("neurite_scales_um", scale),
    ] {
        let l = px(um, um_per_px);
        if l > MAX_SCALE_PX {
            return Err(format!("too small: {name} ({} um) would be {} px, over the limit of {} px", num(um), num(l.round()), MAX_SCALE_PX));
        }
    }
    Ok(())
}

/// How a pixel-size source reads in an error message.
fn source_words(src: &str) -> String {
    match src {
        "cli" => "from --um-per-px".into(),
        "tiff-resolution" => "from the TIFF resolution tags".into(),
        "tiff-imagej" => "from the ImageJ calibration".into(),
        "tiff-ome" => "from the OME-XML PhysicalSizeX".into(),
        other => match other.strip_prefix("microscope:") {
            Some(name) => format!("from microscope {name}"),
            None => format!("from {other}"),
        },
    }
}

/// Run the pipeline on a decoded image.
pub fn segment(img: &Gray, um_per_px: f64, modality: Modality, p: &Params, pattern: PatternSource) -> Result<Segmentation> {
    segment_cow(std::borrow::Cow::Borrowed(img), um_per_px, modality, p, pattern)
}

/// [`segment`] of an image it may own: an owned image is dropped as soon as
/// the preprocessing has made its planes from it, so its pixels are not
/// held through the later stages (the peak of a run is within them).
fn segment_cow(img: std::borrow::Cow<Gray>, um_per_px: f64, modality: Modality, p: &Params, pattern: PatternSource) -> Result<Segmentation> {
    check_scale(um_per_px, p).map_err(|m| Error::invalid("", "um_per_px", crate::io::num(um_per_px), m))?;
    let (w, h) = (img.w, img.h);
    let mut timings = Vec::new();
    let mut t = std::time::Instant::now();
    let mut lap = |name: &'static str, timings: &mut Vec<(&'static str, f64)>| {
        timings.push((name, t.elapsed().as_secs_f64()));
        t = std::time::Instant::now();
    };
    let prep = preprocess::prepare(&img, modality, px(p.background_radius_um, um_per_px))?;
    drop(img);
    let preprocess::Prepared { z, flat, modality: prep_modality } = prep;
    lap("preprocess", &mut timings);
    let mut som = soma::detect(
        &z,
        soma::SomaPx {
            r_min: px(p.soma_radius_min_um, um_per_px),
            r_max: px(p.soma_radius_max_um, um_per_px),
            threshold_z: p.soma_threshold_z,
            local_max_factor: 1.5,
            r_small: px(p.soma_radius_small_um, um_per_px),
            small_ring_max: p.soma_small_ring_max,
            noise_window: px(p.soma_noise_window_um, um_per_px),
            small_extent: matches!(prep_modality, Modality::Phase | Modality::Dhm),
            shoulders: matches!(prep_modality, Modality::Phase | Modality::Brightfield),
            pairs: matches!(prep_modality, Modality::Phase | Modality::Brightfield),
        },
    )?;
    lap("somata", &mut timings);
    // Ridge response, with somata (grown by a pixel) cut out.
    let scales: Vec<f64> = p.neurite_scales_um.iter().map(|s| px(*s, um_per_px).max(0.7)).collect();
    let mut r = neurite::ridge(&z, &scales)?;
    drop(z);
    // One growth of the soma labels serves every stage that needs a
    // neighbourhood of the somata: each takes the pixels within its own reach.
    let attach = px(p.attach_um, um_per_px).ceil().max(1.0) as usize;
    let near_px = px(p.bridge_um, um_per_px).ceil() as usize;
    let reach = near_px.max(attach * 2).max(3);
    let near = graph::territory_dist(&som.labels, w, h, reach);
    let within = |r: usize| -> Vec<u32> { near.0.iter().zip(&near.1).map(|(&l, &d)| if d as usize <= r { l } else { 0 }).collect() };
    for ((v, &l), &d) in r.data.iter_mut().zip(&near.0).zip(&near.1) {
        if l != 0 && d <= 1 {
            *v = 0.0;
        }
    }
    // Noise level of the ridge response from its positive values: where the
    // background is clean, most pixels score exactly zero and the median
    // and MAD of all pixels would collapse to zero.
    let positive: Vec<f32> = r.data.iter().copied().filter(|&v| v > 0.0).collect();
    let (rm, rs) = cv::robust_stats(&positive);
    drop(positive);
    let rs = rs.max(1e-6);
    let min_px = (px(p.neurite_min_length_um, um_per_px) * 2.0).ceil() as usize;
    let mask = neurite::hysteresis(&r, rm + p.neurite_low_z as f32 * rs, rm + p.neurite_high_z as f32 * rs, min_px);
    drop(r);
    lap("ridge+hysteresis", &mut timings);
    let mut sk = neurite::thin(&mask, w, h);
    neurite::prune(&mut sk, w, h, px(p.spur_length_um, um_per_px).ceil() as usize);
    neurite::drop_short(&mut sk, w, h, px(p.neurite_min_length_um, um_per_px).ceil() as usize);
    lap("thin+prune", &mut timings);
    let mut terr = within(attach);
    let chord = px(p.chord_um, um_per_px).round().max(3.0) as usize;
    let mut g = graph::build(&sk, w, h, &terr, px(p.junction_merge_um, um_per_px) as f32, p.straight_deg, chord.min(8));
    graph::merge_forks(&mut g, 3.0 * px(p.junction_merge_um, um_per_px) as f32, chord.min(8));
    // Every grown pixel lies within `reach`, so at that radius the growth
    // itself is the neighbourhood, without a copy.
    let hair = if near_px >= reach { std::borrow::Cow::Borrowed(&near.0[..]) } else { std::borrow::Cow::Owned(within(near_px)) };
    graph::split_hairpins(&mut g, &hair, &near.1, w, chord.min(8), p.straight_deg);
    // Blobs found only by their extent, or too narrow to hold a disc of the
    // smallest radius, that neurites run straight through are crossings.
    let r_min = px(p.soma_radius_min_um, um_per_px);
    let a_min = std::f64::consts::PI * r_min * r_min;
    let mut small = vec![false; som.blobs.len() + 1];
    let mut centre = vec![[0f32; 2]; som.blobs.len() + 1];
    for b in &som.blobs {
        small[b.label as usize] = (b.area_px as f64) < a_min || b.inscribed_px < r_min;
        centre[b.label as usize] = [b.x_px as f32, b.y_px as f32];
    }
    let gone = graph::dissolve_crossed_somata(&mut g, &small, &centre, p.straight_deg, chord.min(8));
    if !gone.is_empty() {
        let mut remap = vec![0u32; som.blobs.len() + 1];
        let mut kept = Vec::new();
        for b in &som.blobs {
            if gone.binary_search(&b.label).is_err() {
                remap[b.label as usize] = kept.len() as u32 + 1;
                kept.push(soma::Blob { label: kept.len() as u32 + 1, ..*b });
            }
        }
        som.blobs = kept;
        som.labels.iter_mut().for_each(|l| *l = remap[*l as usize]);
        terr.iter_mut().for_each(|l| *l = remap[*l as usize]);
        for nd in &mut g.nodes {
            nd.soma = nd.soma.map(|l| remap[l as usize]).filter(|&l| l != 0);
        }
    }
    graph::bridge_ends(&mut g, &terr, w, h, px(p.bridge_um, um_per_px) as f32, px(p.gap_um, um_per_px) as f32, chord.min(8));
    let pairs = graph::connections(&g, p.straight_deg, chord.min(8), p.side_branches);
    lap("graph+connections", &mut timings);

    // Stripes.
    let min_period_px = px(p.stripe_min_period_um, um_per_px);
    let sp = stripes::StripePx { min_period_px, min_snr: p.stripe_min_snr };
    let det = match pattern {
        PatternSource::Pattern(pat) => {
            if (pat.w, pat.h) != (w, h) {
                return Err(Error::Usage(format!(
                    "the pattern image is {} x {} px but the culture image is {w} x {h} px; they must show the same field",
                    pat.w, pat.h
                )));
            }
            let pp = preprocess::prepare(pat, Modality::Auto, px(p.background_radius_um, um_per_px))?;
            stripes::detect(&pp.flat, None, um_per_px, sp)?
        }
        PatternSource::Image => {
            // Mask somata and neurites (grown by a few pixels) so only the substrate speaks.
            let grow = (attach * 2).max(3) as u32;
            let ex: Vec<u8> =
                near.0.iter().zip(&near.1).zip(&mask).map(|((&l, &d), &m)| u8::from((l != 0 && d <= grow) || m != 0)).collect();
            let ex = dilate(&ex, w, h, 2)?;
            stripes::detect(&flat, Some(&ex), um_per_px, sp)?
        }
    };
    let stripe_snr = det.map_or(0.0, |d| d.snr);
    let stripes: Option<Stripes> = det.filter(|d| d.snr >= p.stripe_min_snr).map(|d| d.stripes);
    lap("stripes", &mut timings);

    // The culture.
    let mut c = Culture::new(w as f64 * um_per_px, h as f64 * um_per_px);
    for b in &som.blobs {
        c.somata.push(Soma {
            id: b.label - 1,
            x_um: (b.x_px * um_per_px).clamp(0.0, c.size_um[0]),
            y_um: (b.y_px * um_per_px).clamp(0.0, c.size_um[1]),
            radius_um: (b.area_px as f64 / std::f64::consts::PI).sqrt() * um_per_px,
            kind: SomaKind::Normal,
        });
    }
    c.stripes = stripes;
    let connections: Vec<ObservedConnection> = pairs
        .iter()
        .map(|&(a, b)| {
            let (sa, sb) = (&c.somata[a as usize - 1], &c.somata[b as usize - 1]);
            ObservedConnection { a: sa.id, b: sb.id, length_um: ((sa.x_um - sb.x_um).powi(2) + (sa.y_um - sb.y_um).powi(2)).sqrt(), contact: None }
        })
        .collect();
    let lengths: Vec<f64> = connections.iter().map(|c| c.length_um).collect();
    let alignment = stripes.and_then(|st| {
        let pieces = g.edges.iter().flat_map(|e| graph::chords(&e.pts, chord)).map(|(a, b)| {
            ([a[0] as f64, a[1] as f64], [b[0] as f64, b[1] as f64])
        });
        graph::alignment(pieces, st.angle_deg).map(|(o, f)| Alignment { order_parameter: o, fraction_within_10deg: f })
    });
    c.observed = Some(Observed {
        connections,
        contacts: if p.side_branches { Contacts::All } else { Contacts::Soma },
        connection_length_histogram: histogram(&lengths, p.histogram_bin_um),
        alignment,
        neurite_length_um: graph::total_length(&g, chord) * um_per_px,
        soma_count: c.somata.len(),
    });
    lap("culture", &mut timings);
    Ok(Segmentation { culture: c, soma_labels: som.labels, skeleton: sk, graph: g, modality: prep_modality, stripe_snr, w, h, um_per_px, timings })
}

fn dilate(m: &[u8], w: usize, h: usize, r: i32) -> Result<Vec<u8>> {
    let src = cv::mask_to_mat(m, w, h)?;
    let mut dst = opencv::core::Mat::default();
    opencv::imgproc::dilate_def(&src, &mut dst, &cv::disc(r)?).map_err(cv::cv_err)?;
    cv::mat_u8(&dst)
}

/// Histogram with bins `[i*bin, (i+1)*bin)`, as many as the longest value needs.
pub fn histogram(v: &[f64], bin: f64) -> Histogram {
    let n = v.iter().map(|x| (x / bin).floor() as usize + 1).max().unwrap_or(0);
    let mut counts = vec![0u64; n];
    for x in v {
        counts[(x / bin).floor() as usize] += 1;
    }
    Histogram { bin_um: bin, counts }
}

/// How the pixel size was given on the command line.
#[derive(Debug, Clone, PartialEq)]
pub enum PixelSizeArg {
    None,
    Microscope(String),
    UmPerPx(f64),
}

/// One microscope entry of `calibration/microscopes.toml`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Microscope {
    pub objective: String,
    pub camera: String,
    pub um_per_px: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct MicroscopeFile {
    microscope: std::collections::BTreeMap<String, Microscope>,
}

/// The default calibration file, relative to the working directory.
pub const DEFAULT_CALIBRATION: &str = "calibration/microscopes.toml";

/// `calibration/microscopes.toml` as compiled into the binary: used when no
/// calibration file is named and the working directory has no default one
/// (selfwire run outside its source tree).
pub const BUILTIN_CALIBRATION: &str = include_str!("../../calibration/microscopes.toml");

/// Which calibration a lookup of `file` reads: the file itself, or the
/// built-in copy when `file` is the default path and absent. The name is
/// recorded in provenance.
pub fn calibration_used(file: &Path) -> String {
    if file == Path::new(DEFAULT_CALIBRATION) && !file.exists() {
        format!("built-in {DEFAULT_CALIBRATION}")
    } else {
        file.display().to_string()
    }
}

/// The calibration file a job looks microscopes up in: the one named with
/// `--calibration` (`given`), refused before any work when it cannot be read
/// as one (absent, unreadable, not TOML of microscopes), else the default
/// path. Only the default, when no file was named, falls back to the
/// built-in copy; a file named is never replaced by it, even when it is the
/// default path.
pub fn calibration_path(given: Option<&Path>) -> Result<PathBuf> {
    match given {
        Some(p) => {
            crate::io::read_toml::<MicroscopeFile>(p)?;
            Ok(p.to_path_buf())
        }
        None => Ok(PathBuf::from(DEFAULT_CALIBRATION)),
    }
}

/// Look a microscope up in a calibration file (the built-in copy for the
/// default path when it is absent, see [`calibration_used`]).
pub fn microscope(file: &Path, name: &str) -> Result<Microscope> {
    let f: MicroscopeFile = if file == Path::new(DEFAULT_CALIBRATION) && !file.exists() {
        toml::from_str(BUILTIN_CALIBRATION).map_err(|e| Error::Parse {
            path: file.to_path_buf(),
            msg: format!("built-in copy: invalid TOML: {}", crate::io::one_line(&e.to_string())),
        })?
    } else {
        crate::io::read_toml(file)?
    };
    let m = f.microscope.get(name).cloned().ok_or_else(|| {
        let known: Vec<&str> = f.microscope.keys().map(String::as_str).collect();
        Error::Usage(format!("{}: no microscope named {name:?} (known: {})", file.display(), known.join(", ")))
    })?;
    if !(m.um_per_px.is_finite() && m.um_per_px > 0.0 && m.um_per_px < 1000.0) {
        return Err(Error::invalid(file, format!("microscope.{name}.um_per_px"), crate::io::num(m.um_per_px), "must be in (0, 1000)"));
    }
    Ok(m)
}

/// Pixel size by priority: the file's own calibration, then the named
/// microscope, then the explicit value. A pixel size the file states outside
/// (0, 1000) um is not used: the flags stand in for it, and without them the
/// error says the file's value is out of range.
pub fn resolve_pixel_size(image: &Path, from_file: Option<(f64, &'static str)>, arg: &PixelSizeArg, calib: &Path) -> Result<(f64, String)> {
    let mut bad_file = None;
    if let Some((v, src)) = from_file {
        if v.is_finite() && v > 0.0 && v < 1000.0 {
            return Ok((v, src.to_string()));
        }
        bad_file = Some((v, src));
    }
    match arg {
        PixelSizeArg::Microscope(name) => Ok((microscope(calib, name)?.um_per_px, format!("microscope:{name}"))),
        PixelSizeArg::UmPerPx(v) => Ok((*v, "cli".into())),
        PixelSizeArg::None => Err(Error::Image {
            path: image.to_path_buf(),
            msg: match bad_file {
                Some((v, src)) => format!(
                    "the pixel size the file states ({} um/px, {}) is out of range (0, 1000); give one with --um-per-px F or --microscope NAME",
                    crate::io::num(v),
                    source_words(src)
                ),
                None => "the file states no pixel size; give one with --um-per-px F or --microscope NAME (see calibration/microscopes.toml)".into(),
            },
        }),
    }
}

/// Hex SHA-256 of the file's bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let d = ring::digest::digest(&ring::digest::SHA256, bytes);
    d.as_ref().iter().map(|b| format!("{b:02x}")).collect()
}

/// Checked inputs of a segmentation run from a file.
#[derive(Debug, Clone)]
pub struct FileJob {
    pub image: std::path::PathBuf,
    pub pixel_size: PixelSizeArg,
    pub calibration: std::path::PathBuf,
    pub modality: Modality,
    pub channel: load::Channel,
    pub page: usize,
    pub pattern: Option<std::path::PathBuf>,
    pub params: Params,
}

/// Load, segment and fill in provenance.
pub fn segment_file(job: &FileJob) -> Result<Segmentation> {
    let bytes = crate::io::read_bytes(&job.image)?;
    let loaded = load::decode(&job.image, &bytes, job.channel, job.page)?;
    // The file's bytes are needed only for their checksum, taken now so
    // they are not held through the segmentation.
    let image_sha256 = sha256_hex(&bytes);
    drop(bytes);
    let load::Loaded { image, bit_depth, pixel_size } = loaded;
    let (um, src) = resolve_pixel_size(&job.image, pixel_size, &job.pixel_size, &job.calibration)?;
    check_scale(um, &job.params).map_err(|m| Error::Image {
        path: job.image.clone(),
        msg: format!("pixel size {} um/px ({}) is {m}", crate::io::num(um), source_words(&src)),
    })?;
    let pat = match &job.pattern {
        Some(pp) => {
            let b = crate::io::read_bytes(pp)?;
            let g = load::decode(pp, &b, job.channel, 0)?.image;
            if (g.w, g.h) != (image.w, image.h) {
                return Err(Error::Image {
                    path: pp.clone(),
                    msg: format!(
                        "the pattern image is {} x {} px but the culture image {} is {} x {} px; they must show the same field",
                        g.w,
                        g.h,
                        job.image.display(),
                        image.w,
                        image.h
                    ),
                });
            }
            Some(g)
        }
        None => None,
    };
    let calibration = src.starts_with("microscope:").then(|| calibration_used(&job.calibration));
    let source = match &pat {
        Some(g) => PatternSource::Pattern(g),
        None => PatternSource::Image,
    };
    let mut seg = segment_cow(std::borrow::Cow::Owned(image), um, job.modality, &job.params, source)?;
    seg.culture.provenance = Some(Provenance {
        image: job.image.display().to_string(),
        image_sha256,
        um_per_px: um,
        pixel_size_source: src,
        params: serde_json::json!({
            "schema": "selfwire.segment-params/1",
            "modality_requested": job.modality,
            "modality_used": seg.modality,
            "channel": job.channel,
            "page": job.page,
            "bit_depth": bit_depth,
            "pattern": job.pattern.as_ref().map(|p| p.display().to_string()),
            "stripe_snr": (seg.stripe_snr * 1000.0).round() / 1000.0,
            "calibration": calibration,
            // Segmentation draws no random numbers; the key is there
            // because every output states its seed.
            "seed": null,
            "segment": job.params,
        }),
    });
    Ok(seg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_bins() {
        let h = histogram(&[0.0, 24.9, 25.0, 80.0], 25.0);
        assert_eq!(h.counts, vec![2, 1, 0, 1]);
        assert!(histogram(&[], 25.0).counts.is_empty());
    }

    #[test]
    fn params_are_checked() {
        let mut p = Params::default();
        p.validate(Path::new("p")).unwrap();
        p.soma_radius_max_um = 1.0;
        let e = p.validate(Path::new("p")).unwrap_err().to_string();
        assert!(e.contains("soma_radius_max_um"), "{e}");
    }

    #[test]
    fn pixel_sizes_that_would_blow_up_a_kernel_are_refused() {
        let p = Params::default();
        check_scale(1.0, &p).unwrap();
        check_scale(0.05, &p).unwrap();
        let e = check_scale(0.001, &p).unwrap_err();
        assert!(e.contains("background_radius_um (20 um) would be 20000 px, over the limit of 1024 px"), "{e}");
        let e = check_scale(1e-300, &p).unwrap_err();
        assert!(e.contains("would be 2e301 px"), "{e}");
        // Parameters scale the kernels as the pixel size does.
        let big = Params { background_radius_um: 5000.0, ..Params::default() };
        assert!(check_scale(1.0, &big).unwrap_err().contains("background_radius_um (5000 um)"));
        let wide = Params { soma_radius_max_um: 900.0, background_radius_um: 10.0, ..Params::default() };
        assert!(check_scale(0.5, &wide).unwrap_err().contains("soma_radius_max_um (900 um) would be 1800 px"));
        assert!(check_scale(f64::NAN, &p).is_err());
        assert!(check_scale(0.0, &p).is_err());
    }

    #[test]
    fn sha256_known_vector() {
        assert_eq!(sha256_hex(b"abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    }
}
