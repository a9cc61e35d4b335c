//! Synthetic micrographs with ground truth. A scene (somata, neurite
//! polylines, connections, stripes) comes from a `Culture` (neurites grown
//! here), a simulated `Network` (neurites = replicate 0's walker paths) or is
//! generated at random; it is rendered as a phase, DHM, fluorescence or
//! brightfield image with halos, blur, Poisson and read noise, uneven
//! illumination, debris, touching and dim somata and faint stripes.
//!
//! Randomness: one ChaCha8 seed, stream 0 for the scene and stream 1 for
//! the rendering noise, so the same seed gives the same bytes.

use crate::culture::{Alignment, Contacts, Culture, Observed, ObservedConnection, Soma, SomaKind, Stripes};
use crate::error::{Error, Result};
use crate::network::{Contact, Fate, Network, Replicate, WalkerRecord};
use crate::segment::load::Gray;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Schema of truth files.
pub const TRUTH_SCHEMA: &str = "selfwire.synth-truth/1";

/// Image look.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Look {
    /// Phase contrast: bright somata with bright halos on grey.
    Phase,
    /// DHM phase: dome-shaped bright somata, no halo.
    Dhm,
    /// Fluorescence: bright on a dark background, shot-noise limited.
    Fluorescence,
    /// Brightfield: dark on light.
    Brightfield,
}

/// Rendering parameters (all lengths um).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderParams {
    pub look: Look,
    pub um_per_px: f64,
    /// Gaussian PSF sigma, um.
    pub psf_sigma_um: f64,
    /// Expected photons per pixel at the background (phase, DHM,
    /// brightfield) or at a soma's peak (fluorescence).
    pub photons: f64,
    /// Read noise, photon units (rms).
    pub read_noise: f64,
    /// Peak-to-centre illumination variation (fraction).
    pub illumination: f64,
    /// Debris particles per mm^2 (radius 0.6-2 um, smaller than any soma).
    pub debris_per_mm2: f64,
    /// Halo amplitude relative to the soma (phase look only).
    pub halo: f64,
    /// Stripe contrast relative to a soma's amplitude.
    pub stripe_contrast: f64,
    /// Neurite FWHM, um.
    pub neurite_width_um: f64,
    /// Neurite amplitude relative to a soma.
    pub neurite_contrast: f64,
    /// Fraction of somata rendered dim (35-50% amplitude).
    pub dim_fraction: f64,
    /// Output bit depth (8 or 16).
    pub bit_depth: u8,
}

impl Default for RenderParams {
    fn default() -> Self {
        RenderParams {
            look: Look::Phase,
            um_per_px: 1.0,
            psf_sigma_um: 0.7,
            photons: 1000.0,
            read_noise: 3.0,
            illumination: 0.25,
            debris_per_mm2: 120.0,
            halo: 0.3,
            stripe_contrast: 0.04,
            neurite_width_um: 1.5,
            neurite_contrast: 0.55,
            dim_fraction: 0.15,
            bit_depth: 16,
        }
    }
}

impl RenderParams {
    pub fn validate(&self) -> Result<()> {
        let chk = |f: &str, v: f64, lo: f64, hi: f64| -> Result<()> {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(Error::invalid("synth", f, v, format!("must be in [{lo}, {hi}]")));
            }
            Ok(())
        };
        chk("um_per_px", self.um_per_px, 0.01, 100.0)?;
        chk("psf_sigma_um", self.psf_sigma_um, 0.0, 50.0)?;
        chk("photons", self.photons, 1.0, 1.0e6)?;
        chk("read_noise", self.read_noise, 0.0, 1.0e4)?;
        chk("illumination", self.illumination, 0.0, 0.9)?;
        chk("debris_per_mm2", self.debris_per_mm2, 0.0, 1.0e5)?;
        chk("halo", self.halo, 0.0, 2.0)?;
        chk("stripe_contrast", self.stripe_contrast, 0.0, 1.0)?;
        chk("neurite_width_um", self.neurite_width_um, 0.1, 20.0)?;
        chk("neurite_contrast", self.neurite_contrast, 0.0, 2.0)?;
        chk("dim_fraction", self.dim_fraction, 0.0, 1.0)?;
        if self.bit_depth != 8 && self.bit_depth != 16 {
            return Err(Error::invalid("synth", "bit_depth", self.bit_depth, "must be 8 or 16"));
        }
        Ok(())
    }
}

/// How a random scene is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    /// Somata placed (before touching partners are added).
    pub somata: usize,
    pub size_um: [f64; 2],
    pub stripes: Option<Stripes>,
    /// Fraction of somata given a touching partner.
    pub touching_fraction: f64,
    /// Probability that a soma sends a neurite to another soma.
    pub connect_probability: f64,
    /// Free (unconnected) neurites per soma, mean.
    pub free_neurites: f64,
}

impl Default for SceneSpec {
    fn default() -> Self {
        SceneSpec {
            somata: 60,
            size_um: [600.0, 600.0],
            stripes: None,
            touching_fraction: 0.15,
            connect_probability: 0.6,
            free_neurites: 0.8,
        }
    }
}

/// A scene to render.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub culture: Culture,
    /// Neurite polylines, um.
    pub neurites: Vec<Vec<[f64; 2]>>,
    /// Soma id pairs (low first) joined by a neurite, and what the
    /// neurite reached: the other soma, or a neurite of the other cell.
    pub connections: Vec<(u32, u32, Contact)>,
    /// Which contacts `connections` holds.
    pub contacts: Contacts,
}

/// The truth file written beside a synthetic image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Truth {
    pub schema: String,
    pub version: String,
    pub seed: u64,
    pub params: serde_json::Value,
    /// The culture with `observed` filled from the scene itself.
    pub culture: Culture,
    pub neurites_um: Vec<Vec<[f64; 2]>>,
}

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Random somata (with touching pairs) and grown neurites.
pub fn random_scene(spec: &SceneSpec, seed: u64) -> Scene {
    let mut r = rng(seed, 0);
    let [w, h] = spec.size_um;
    let mut c = Culture::new(w, h);
    c.stripes = spec.stripes;
    let mut somata: Vec<Soma> = Vec::new();
    let clear = |s: &[Soma], x: f64, y: f64, rad: f64, skip: Option<usize>| {
        s.iter().enumerate().all(|(i, o)| Some(i) == skip || dist([x, y], [o.x_um, o.y_um]) > rad + o.radius_um + 6.0)
    };
    let mut tries = 0;
    while somata.len() < spec.somata && tries < spec.somata * 200 {
        tries += 1;
        let rad = r.random_range(5.0..8.5);
        let x = r.random_range(rad + 4.0..w - rad - 4.0);
        let y = r.random_range(rad + 4.0..h - rad - 4.0);
        if clear(&somata, x, y, rad, None) {
            somata.push(Soma { id: 0, x_um: x, y_um: y, radius_um: rad, kind: SomaKind::Normal });
        }
    }
    let base = somata.len();
    for i in 0..base {
        if r.random::<f64>() >= spec.touching_fraction {
            continue;
        }
        let a = somata[i].clone();
        let rad = r.random_range(5.0..8.0);
        let d = (a.radius_um + rad) * r.random_range(0.85..1.0);
        let th = r.random_range(0.0..2.0 * PI);
        let (x, y) = (a.x_um + d * th.cos(), a.y_um + d * th.sin());
        if x < rad + 4.0 || y < rad + 4.0 || x > w - rad - 4.0 || y > h - rad - 4.0 {
            continue;
        }
        if clear(&somata, x, y, rad, Some(i)) {
            somata.push(Soma { id: 0, x_um: x, y_um: y, radius_um: rad, kind: SomaKind::Normal });
        }
    }
    for (k, s) in somata.iter_mut().enumerate() {
        s.id = k as u32;
    }
    c.somata = somata;
    grow_neurites(c, spec, &mut r)
}

/// Does the polyline keep clear of every soma but `skip`?
fn clear_of_somata(p: &[[f64; 2]], s: &[Soma], skip: &[usize], margin: f64) -> bool {
    p.iter().all(|q| s.iter().enumerate().all(|(i, o)| skip.contains(&i) || dist(*q, [o.x_um, o.y_um]) > o.radius_um + margin))
}

/// Grow neurites on a culture: soma-to-soma connections along gently bent
/// curves that keep clear of other somata, and free neurites as persistent
/// random walks (pulled toward the stripe axis when there are stripes).
pub fn grow_neurites(culture: Culture, spec: &SceneSpec, r: &mut ChaCha8Rng) -> Scene {
    let s = &culture.somata;
    let [w, h] = culture.size_um;
    let axis = culture.stripes.map(|st| st.angle_deg.to_radians());
    let mut neurites: Vec<Vec<[f64; 2]>> = Vec::new();
    let mut conns: Vec<(u32, u32)> = Vec::new();
    let mut degree = vec![0usize; s.len()];
    for i in 0..s.len() {
        if r.random::<f64>() >= spec.connect_probability || degree[i] >= 3 {
            continue;
        }
        let mut cand: Vec<usize> = (0..s.len())
            .filter(|&j| {
                let d = dist([s[i].x_um, s[i].y_um], [s[j].x_um, s[j].y_um]);
                j != i && d > s[i].radius_um + s[j].radius_um + 25.0 && d < 220.0 && degree[j] < 3
            })
            .filter(|&j| !conns.contains(&(s[i].id.min(s[j].id), s[i].id.max(s[j].id))))
            .collect();
        if let Some(ax) = axis {
            // On stripes most connections run along the axis.
            if r.random::<f64>() < 0.7 {
                cand.retain(|&j| {
                    let a = (s[j].y_um - s[i].y_um).atan2(s[j].x_um - s[i].x_um);
                    let d = (a - ax).rem_euclid(PI);
                    d.min(PI - d) < 25f64.to_radians()
                });
            }
        }
        for _ in 0..6 {
            if cand.is_empty() {
                break;
            }
            let j = cand.swap_remove(r.random_range(0..cand.len()));
            let (a, b) = ([s[i].x_um, s[i].y_um], [s[j].x_um, s[j].y_um]);
            let d = dist(a, b);
            let off = r.random_range(-0.2..0.2) * d;
            let (nx, ny) = (-(b[1] - a[1]) / d, (b[0] - a[0]) / d);
            let ctrl = [(a[0] + b[0]) / 2.0 + off * nx, (a[1] + b[1]) / 2.0 + off * ny];
            let n = (d / 2.0).ceil() as usize;
            let pts: Vec<[f64; 2]> = (0..=n)
                .map(|k| {
                    let t = k as f64 / n as f64;
                    let u = 1.0 - t;
                    [u * u * a[0] + 2.0 * u * t * ctrl[0] + t * t * b[0], u * u * a[1] + 2.0 * u * t * ctrl[1] + t * t * b[1]]
                })
                .filter(|p| dist(*p, a) >= s[i].radius_um - 1.0 && dist(*p, b) >= s[j].radius_um - 1.0)
                .collect();
            if pts.len() >= 2 && clear_of_somata(&pts, s, &[i, j], 10.0) {
                neurites.push(pts);
                conns.push((s[i].id.min(s[j].id), s[i].id.max(s[j].id)));
                degree[i] += 1;
                degree[j] += 1;
                break;
            }
        }
    }
    // Free neurites.
    for i in 0..s.len() {
        let k = (spec.free_neurites + r.random::<f64>() - 0.5).round().max(0.0) as usize;
        for _ in 0..k {
            let mut th = match axis {
                Some(ax) if r.random::<f64>() < 0.6 => ax + if r.random::<bool>() { 0.0 } else { PI } + r.random_range(-0.3..0.3),
                _ => r.random_range(0.0..2.0 * PI),
            };
            let len = r.random_range(30.0..140.0);
            let mut p = [s[i].x_um + (s[i].radius_um - 1.0) * th.cos(), s[i].y_um + (s[i].radius_um - 1.0) * th.sin()];
            let mut pts = vec![p];
            let mut l = 0.0;
            while l < len {
                th += r.random_range(-0.15..0.15);
                if let Some(ax) = axis {
                    th += 0.08 * (2.0 * (ax - th)).sin();
                }
                let q = [p[0] + 2.0 * th.cos(), p[1] + 2.0 * th.sin()];
                // A growth cone that stops right at another soma would be
                // a connection to any reader of the image: free neurites
                // keep 20 um from other somata so the truth is unambiguous.
                if q[0] < 2.0 || q[1] < 2.0 || q[0] > w - 2.0 || q[1] > h - 2.0 || !clear_of_somata(&[q], s, &[i], 20.0) {
                    break;
                }
                p = q;
                pts.push(p);
                l += 2.0;
            }
            // A tip ending on another neurite would read as a connection;
            // trim it back until it is clear.
            while pts.len() > 2 {
                let tip = pts[pts.len() - 1];
                if neurites.iter().any(|n| n.iter().any(|q| dist(*q, tip) < 6.0)) {
                    pts.truncate(pts.len() - 3.min(pts.len() - 2));
                } else {
                    break;
                }
            }
            if pts.len() * 2 >= 15 {
                neurites.push(pts);
            }
        }
    }
    conns.sort_unstable();
    Scene { culture, neurites, connections: conns.into_iter().map(|(a, b)| (a, b, Contact::Soma)).collect(), contacts: Contacts::Soma }
}

/// The neurites of a simulated replicate as an image shows them: the paths
/// of the walkers that were not removed. A walker stops when it comes
/// within its contact distance of a soma or another cell's neurite (a growth
/// cone's reach, several um); in the image the growth cone touches what it
/// synapsed on, so each connected path is drawn on to the contact: the
/// soma's edge, or the nearest point of the other cell's neurites.
pub fn drawn_neurites(culture: &Culture, rep: &Replicate) -> Vec<Vec<[f64; 2]>> {
    let alive = |w: &WalkerRecord| w.fate != Fate::Degenerated && w.path_um.len() >= 2;
    // Each walker's (first) synapse, and each soma's drawn walkers, looked
    // up rather than searched for per walker.
    let mut synapse = vec![None; rep.walkers.len()];
    for c in &rep.connections {
        if let Some(slot @ None) = synapse.get_mut(c.walker) {
            *slot = Some(c);
        }
    }
    let mut of_soma: std::collections::BTreeMap<u32, Vec<usize>> = Default::default();
    for (j, o) in rep.walkers.iter().enumerate() {
        if alive(o) {
            of_soma.entry(o.soma).or_default().push(j);
        }
    }
    let mut nr = Vec::new();
    for (i, w) in rep.walkers.iter().enumerate() {
        if !alive(w) {
            continue;
        }
        let mut path = w.path_um.clone();
        let tip = path[path.len() - 1];
        let target = synapse[i].and_then(|c| match c.contact {
            Contact::Soma => culture.somata.iter().find(|s| s.id == c.to).map(|s| {
                let (dx, dy) = (tip[0] - s.x_um, tip[1] - s.y_um);
                let d = dx.hypot(dy).max(1e-9);
                let r = (s.radius_um - 1.0).max(0.0).min(d);
                [s.x_um + dx / d * r, s.y_um + dy / d * r]
            }),
            Contact::Neurite => of_soma
                .get(&c.to)?
                .iter()
                .filter(|&&j| j != i)
                .flat_map(|&j| rep.walkers[j].path_um.windows(2).map(|s| nearest_on_segment(tip, s[0], s[1])))
                .min_by(|a, b| dist(*a, tip).total_cmp(&dist(*b, tip))),
        });
        if let Some(q) = target.filter(|q| dist(*q, tip) > 0.5) {
            path.push(q);
        }
        nr.push(path);
    }
    nr
}

/// A scene from a simulated network: replicate 0's drawn neurites and its
/// connections, soma and neurite contacts alike.
pub fn scene_from_network(n: &Network) -> Scene {
    let culture = n.culture.clone();
    let (neurites, connections) = match n.replicates.first() {
        Some(rep) => {
            // One entry per pair, a soma contact if either synapse is one.
            let mut c: Vec<(u32, u32, Contact)> =
                rep.connections.iter().filter(|c| c.from != c.to).map(|c| (c.from.min(c.to), c.from.max(c.to), c.contact)).collect();
            c.sort_by_key(|k| (k.0, k.1, k.2 != Contact::Soma));
            c.dedup_by_key(|k| (k.0, k.1));
            (drawn_neurites(&culture, rep), c)
        }
        None => (Vec::new(), Vec::new()),
    };
    Scene { culture, neurites, connections, contacts: Contacts::All }
}

/// The point of segment `a`-`b` nearest to `p`.
fn nearest_on_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 { (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0) } else { 0.0 };
    [a[0] + t * dx, a[1] + t * dy]
}

/// Observed quantities of a scene, as segmentation would report them.
pub fn observe(scene: &Scene, bin_um: f64) -> Observed {
    let s = &scene.culture.somata;
    let conns: Vec<ObservedConnection> = scene
        .connections
        .iter()
        .filter_map(|&(a, b, k)| {
            let (sa, sb) = (s.iter().find(|x| x.id == a)?, s.iter().find(|x| x.id == b)?);
            let contact = (scene.contacts == Contacts::All).then_some(k);
            Some(ObservedConnection { a, b, length_um: dist([sa.x_um, sa.y_um], [sb.x_um, sb.y_um]), contact })
        })
        .collect();
    let lengths: Vec<f64> = conns.iter().map(|c| c.length_um).collect();
    let pieces = || scene.neurites.iter().flat_map(|p| p.windows(2).map(|w| (w[0], w[1])));
    let alignment = scene.culture.stripes.and_then(|st| {
        crate::segment::graph::alignment(pieces(), st.angle_deg).map(|(o, f)| Alignment { order_parameter: o, fraction_within_10deg: f })
    });
    Observed {
        connection_length_histogram: crate::segment::histogram(&lengths, bin_um),
        connections: conns,
        contacts: scene.contacts,
        alignment,
        neurite_length_um: pieces().map(|(a, b)| dist(a, b)).sum(),
        soma_count: s.len(),
    }
}

fn normal(r: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = r.random::<f64>().max(1e-300);
    let u2: f64 = r.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}

fn poisson(r: &mut ChaCha8Rng, lam: f64) -> f64 {
    if lam <= 0.0 {
        return 0.0;
    }
    if lam > 40.0 {
        return (lam + lam.sqrt() * normal(r)).max(0.0).round();
    }
    let l = (-lam).exp();
    let mut k = 0.0;
    let mut p = 1.0;
    loop {
        p *= r.random::<f64>();
        if p <= l {
            return k;
        }
        k += 1.0;
    }
}

/// A rendered image (row-major samples at the chosen bit depth).
pub struct Rendered {
    pub w: usize,
    pub h: usize,
    pub samples: Vec<u16>,
}

/// Render a scene. `seed` drives stream 1 (appearance and noise).
pub fn render(scene: &Scene, p: &RenderParams, seed: u64) -> Result<Rendered> {
    p.validate()?;
    let mut r = rng(seed, 1);
    let um = p.um_per_px;
    let [fw, fh] = scene.culture.size_um;
    let (w, h) = ((fw / um).round().max(1.0) as usize, (fh / um).round().max(1.0) as usize);
    if (w as u64) * (h as u64) > crate::segment::load::MAX_PIXELS {
        return Err(Error::Resource {
            what: "synthetic image".into(),
            needed: format!("{w} x {h} px"),
            limit: format!("{} px", crate::segment::load::MAX_PIXELS),
            hint: "use a smaller field or a larger --um-per-px".into(),
        });
    }
    let mut sig = vec![0f32; w * h];
    let mut extra = vec![0f32; w * h];
    let put_max = |buf: &mut Vec<f32>, x: usize, y: usize, v: f32| {
        let i = y * w + x;
        if v > buf[i] {
            buf[i] = v;
        }
    };
    let bbox = |cx: f64, cy: f64, rad: f64| {
        let x0 = ((cx - rad) / um).floor().max(0.0) as usize;
        let x1 = (((cx + rad) / um).ceil() as usize).min(w);
        let y0 = ((cy - rad) / um).floor().max(0.0) as usize;
        let y1 = (((cy + rad) / um).ceil() as usize).min(h);
        (x0, x1, y0, y1)
    };
    // Somata: soft ellipses, some dim; halos in the phase look; domes in DHM.
    for s in &scene.culture.somata {
        let dim = r.random::<f64>() < p.dim_fraction;
        let amp = if dim { r.random_range(0.35..0.5) } else { r.random_range(0.8..1.2) } as f32;
        let ecc = r.random_range(0.8..1.0);
        let rot = r.random_range(0.0..PI);
        let (ca, sa) = (rot.cos(), rot.sin());
        let (x0, x1, y0, y1) = bbox(s.x_um, s.y_um, s.radius_um + 5.0);
        for y in y0..y1 {
            for x in x0..x1 {
                let (dx, dy) = ((x as f64 + 0.5) * um - s.x_um, (y as f64 + 0.5) * um - s.y_um);
                let (u, v) = (dx * ca + dy * sa, (-dx * sa + dy * ca) / ecc);
                let d = (u * u + v * v).sqrt() * ecc.sqrt();
                let rr = s.radius_um;
                let edge = 1.0 / (1.0 + ((d - rr) / 0.4).exp());
                let shape = match p.look {
                    Look::Dhm => (1.0 - (d / rr).powi(2)).max(0.0).sqrt() * 0.7 + 0.3 * edge,
                    _ => edge,
                };
                put_max(&mut sig, x, y, amp * shape as f32);
                if p.look == Look::Phase && d > rr {
                    let halo = p.halo * (-(d - rr - 1.5).powi(2) / (2.0 * 0.8 * 0.8)).exp();
                    let i = y * w + x;
                    extra[i] = extra[i].max(amp * halo as f32);
                }
            }
        }
    }
    // Neurites: Gaussian cross-section, max-combined so crossings do not add.
    let sigma = p.neurite_width_um / 2.355;
    for n in &scene.neurites {
        let amp = (p.neurite_contrast * r.random_range(0.7..1.3)) as f32;
        for seg in n.windows(2) {
            let (a, b) = (seg[0], seg[1]);
            let reach = 3.0 * sigma + um;
            let (x0, x1, y0, y1) = bbox((a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0, dist(a, b) / 2.0 + reach);
            let (vx, vy) = (b[0] - a[0], b[1] - a[1]);
            let l2 = (vx * vx + vy * vy).max(1e-12);
            for y in y0..y1 {
                for x in x0..x1 {
                    let (px, py) = ((x as f64 + 0.5) * um, (y as f64 + 0.5) * um);
                    let t = (((px - a[0]) * vx + (py - a[1]) * vy) / l2).clamp(0.0, 1.0);
                    let d2 = (px - a[0] - t * vx).powi(2) + (py - a[1] - t * vy).powi(2);
                    if d2 < reach * reach {
                        put_max(&mut sig, x, y, amp * (-d2 / (2.0 * sigma * sigma)).exp() as f32);
                    }
                }
            }
        }
    }
    // Debris: small bright particles, always smaller than a soma.
    let area_mm2 = fw * fh * 1e-6;
    let nd = poisson(&mut r, p.debris_per_mm2 * area_mm2) as usize;
    for _ in 0..nd {
        let (cx, cy) = (r.random_range(0.0..fw), r.random_range(0.0..fh));
        let rad = r.random_range(0.6..2.0);
        let amp = r.random_range(0.5..1.5) as f32;
        let (x0, x1, y0, y1) = bbox(cx, cy, rad + 2.0);
        for y in y0..y1 {
            for x in x0..x1 {
                let d = dist([(x as f64 + 0.5) * um, (y as f64 + 0.5) * um], [cx, cy]);
                put_max(&mut sig, x, y, amp * (1.0 / (1.0 + ((d - rad) / 0.3).exp())) as f32);
            }
        }
    }
    // Stripes, anti-aliased over a pixel.
    if let Some(st) = scene.culture.stripes {
        let nrm = st.normal();
        for y in 0..h {
            for x in 0..w {
                let s = ((x as f64 + 0.5) * nrm[0] + (y as f64 + 0.5) * nrm[1]) * um - st.phase_um;
                let m = s.rem_euclid(st.period_um);
                let inside = (m.min(st.width_um - m)).min(0.5 * st.width_um);
                let outside = (m - st.width_um).min(st.period_um - m);
                let cover = if m < st.width_um { (0.5 + inside / um).min(1.0) } else { (0.5 - outside / um).max(0.0) };
                extra[y * w + x] += (p.stripe_contrast * cover) as f32;
            }
        }
    }
    // Optical image in expected photons, blurred by the PSF.
    let (a1, a2) = (r.random_range(-1.0..1.0) * p.illumination, r.random_range(-1.0..1.0) * p.illumination);
    let mut e = Gray::new(w, h);
    for y in 0..h {
        let v = y as f64 / h as f64 - 0.5;
        for x in 0..w {
            let u = x as f64 / w as f64 - 0.5;
            let illum = 1.0 + a1 * u + a2 * v - p.illumination * 2.0 * (u * u + v * v);
            let i = y * w + x;
            let s = (sig[i] + extra[i]) as f64;
            let level = match p.look {
                Look::Fluorescence => 0.04 + 0.96 * s,
                Look::Phase | Look::Dhm => 0.5 + 0.3 * s,
                Look::Brightfield => 0.85 - 0.35 * s,
            };
            e.data[i] = (p.photons * level.max(0.0) * illum) as f32;
        }
    }
    let e = crate::segment::cv::gauss(&e, p.psf_sigma_um / um)?;
    let peak = p.photons * 1.6 * (1.0 + p.illumination);
    let (max_dn, offset) = if p.bit_depth == 16 { (65535.0, 100.0) } else { (255.0, 4.0) };
    let gain = (max_dn - offset) / (peak + 6.0 * p.read_noise + 6.0 * peak.sqrt());
    let samples = e
        .data
        .iter()
        .map(|&lam| {
            let c = poisson(&mut r, lam as f64) + p.read_noise * normal(&mut r);
            (offset + c * gain).round().clamp(0.0, max_dn) as u16
        })
        .collect();
    Ok(Rendered { w, h, samples })
}

/// Encode a rendering: TIFF (with ImageJ calibration) or PNG by extension.
pub fn encode(img: &Rendered, p: &RenderParams, path: &std::path::Path) -> Result<Vec<u8>> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    match ext.as_str() {
        "tif" | "tiff" => {
            if p.bit_depth != 16 {
                return Err(Error::Usage(format!("{}: TIFF output is 16-bit; use .png for 8-bit", path.display())));
            }
            crate::segment::load::encode_tiff16(img.w as u32, img.h as u32, &img.samples, p.um_per_px)
        }
        "png" => {
            let mut out = Vec::new();
            let enc = image::codecs::png::PngEncoder::new(&mut out);
            let res = if p.bit_depth == 16 {
                let bytes: Vec<u8> = img.samples.iter().flat_map(|v| v.to_be_bytes()).collect();
                image::ImageEncoder::write_image(enc, &bytes, img.w as u32, img.h as u32, image::ExtendedColorType::L16)
            } else {
                let bytes: Vec<u8> = img.samples.iter().map(|&v| v as u8).collect();
                image::ImageEncoder::write_image(enc, &bytes, img.w as u32, img.h as u32, image::ExtendedColorType::L8)
            };
            res.map_err(|e| Error::Image { path: path.to_path_buf(), msg: format!("cannot encode PNG: {e}") })?;
            Ok(out)
        }
        _ => Err(Error::Usage(format!("{}: output must end in .tif, .tiff or .png", path.display()))),
    }
}

/// The truth of a scene.
pub fn truth(scene: &Scene, seed: u64, params: serde_json::Value) -> Truth {
    let mut culture = scene.culture.clone();
    culture.observed = Some(observe(scene, 25.0));
    culture.version = Some(crate::VERSION.into());
    // Neurite points to 1 nm keep truth files small without changing any figure.
    let neurites_um = scene.neurites.iter().map(|n| n.iter().map(|p| [(p[0] * 1e3).round() / 1e3, (p[1] * 1e3).round() / 1e3]).collect()).collect();
    Truth { schema: TRUTH_SCHEMA.into(), version: crate::VERSION.into(), seed, params, culture, neurites_um }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_pixels_and_scene_is_clean() {
        let spec = SceneSpec { somata: 20, size_um: [300.0, 200.0], ..SceneSpec::default() };
        let a = random_scene(&spec, 5);
        let b = random_scene(&spec, 5);
        assert_eq!(a, b);
        a.culture.validate(std::path::Path::new("scene")).unwrap();
        let p = RenderParams::default();
        let ra = render(&a, &p, 5).unwrap();
        let rb = render(&b, &p, 5).unwrap();
        assert_eq!(ra.samples, rb.samples);
        assert_eq!((ra.w, ra.h), (300, 200));
        let c = render(&a, &p, 6).unwrap();
        assert_ne!(ra.samples, c.samples);
    }

    #[test]
    fn connected_walkers_are_drawn_on_to_their_contact() {
        use crate::network::Connection;
        let mut c = Culture::new(300.0, 300.0);
        for (id, x) in [(0, 100.0), (1, 200.0)] {
            c.somata.push(Soma { id, x_um: x, y_um: 100.0, radius_um: 6.0, kind: SomaKind::Normal });
        }
        let conn = |from: u32, to: u32, contact: Contact, walker: usize| Connection { from, to, contact, t: 1.0, length_um: 100.0, walker };
        let rep = Replicate {
            replicate: 0,
            seed: 0,
            walkers: vec![
                // Stopped 12 um short of soma 1, on the line through both centres.
                WalkerRecord::along(0, Fate::Connected, vec![[106.0, 100.0], [182.0, 100.0]]),
                // Soma 1's neurite running down (still growing); soma 0's
                // second one stops 4 um beside it.
                WalkerRecord::along(1, Fate::Connected, vec![[200.0, 106.0], [200.0, 180.0]]),
                WalkerRecord::along(0, Fate::Connected, vec![[104.0, 104.0], [196.0, 150.0]]),
                // Removed: not drawn, and no contact point on it.
                WalkerRecord::along(1, Fate::Degenerated, vec![[194.0, 100.0], [150.0, 150.0]]),
            ],
            connections: vec![conn(0, 1, Contact::Soma, 0), conn(0, 1, Contact::Neurite, 2)],
            alignment: None,
            t_end_s: 1.0,
            stop: "quiescent".into(),
        };
        let d = drawn_neurites(&c, &rep);
        assert_eq!(d.len(), 3);
        let end = |k: usize| *d[k].last().unwrap();
        assert!(dist(end(0), [195.0, 100.0]) < 1e-9, "{:?}", end(0));
        assert_eq!(d[0].len(), 3);
        // No synapse: drawn as it grew.
        assert_eq!(d[1], rep.walkers[1].path_um);
        assert!(dist(end(2), [200.0, 150.0]) < 1e-9, "{:?}", end(2));
    }

    #[test]
    fn observed_alignment_of_axis_parallel_neurites() {
        let mut c = Culture::new(100.0, 100.0);
        c.stripes = Some(Stripes { angle_deg: 0.0, period_um: 20.0, width_um: 5.0, phase_um: 0.0 });
        let scene = Scene { culture: c, neurites: vec![vec![[0.0, 10.0], [50.0, 10.0]]], connections: vec![], contacts: Contacts::Soma };
        let o = observe(&scene, 25.0);
        assert!((o.alignment.unwrap().order_parameter - 1.0).abs() < 1e-12);
        assert!((o.neurite_length_um - 50.0).abs() < 1e-12);
    }
}

/// A scene from a given culture: its somata and stripes, neurites grown here.
pub fn scene_from_culture(c: Culture, spec: &SceneSpec, seed: u64) -> Scene {
    let mut r = rng(seed, 0);
    grow_neurites(c, spec, &mut r)
}
