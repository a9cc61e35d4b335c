//! Pictures and the report: plots (connection-length histograms, plan and
//! calibration curves), a render of a simulated network, and `report.html`,
//! one self-contained page with every image embedded as base64 PNG.
//!
//! Plots are drawn by `plotters` into an RGB buffer and encoded with `image`;
//! text uses DejaVu Sans compiled into the binary (through `ab_glyph`), so
//! nothing depends on fontconfig or system fonts on a headless machine.
//! Rendering is deterministic: same input, same PNG bytes.

pub mod batch;
pub mod job;

use crate::compare::{Comparison, Stat};
use crate::culture::Culture;
use crate::error::{Error, Result};
use crate::network::{Fate, Network};
use crate::plan::calibrate::Calibration;
use crate::plan::Plan;
use base64::Engine;
use plotters::prelude::*;
use std::sync::Once;

/// DejaVu Sans (Bitstream Vera licence, see src/report/fonts/DejaVuSans.LICENSE.txt).
static FONT: &[u8] = include_bytes!("fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

fn init_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in and known to parse; failure would be a build defect.
        let ok = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok();
        assert!(ok, "the bundled font does not parse");
    });
}

fn plot_err<E: std::fmt::Display>(what: &str) -> impl Fn(E) -> Error + '_ {
    move |e| Error::Usage(format!("cannot draw the {what}: {e}"))
}

fn encode_png(buf: Vec<u8>, w: u32, h: u32) -> Result<Vec<u8>> {
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| Error::Usage("plot buffer has the wrong size".into()))?;
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).map_err(plot_err("PNG"))?;
    Ok(out.into_inner())
}

const W: u32 = 900;
const H: u32 = 560;
const OBS_COLOR: RGBColor = RGBColor(200, 60, 40);
const SIM_COLOR: RGBColor = RGBColor(40, 90, 180);

/// Observed vs simulated connection-length histograms, as fractions of each
/// side's connections per bin.
pub fn histogram_png(c: &Comparison) -> Result<Vec<u8>> {
    init_font();
    let b = &c.bins;
    let frac = |v: &[u64]| -> Vec<f64> {
        let t: u64 = v.iter().sum();
        v.iter().map(|&x| if t > 0 { x as f64 / t as f64 } else { 0.0 }).collect()
    };
    let (fo, fs) = (frac(&b.observed), frac(&b.simulated));
    let n = fo.len().max(1);
    let xmax = n as f64 * b.bin_um;
    let ymax = fo.iter().chain(&fs).copied().fold(0.0, f64::max).max(0.05) * 1.15;
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err("histogram"))?;
        let title = match &c.histogram {
            Stat::Value(h) => format!(
                "Connection lengths (KS {}, W1 = {:.0} um)",
                crate::compare::p_text(h.ks_p_value),
                h.wasserstein_um
            ),
            Stat::Unavailable { unavailable } => format!("Connection lengths ({unavailable})"),
        };
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FAMILY, 22))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..xmax, 0.0..ymax)
            .map_err(plot_err("histogram"))?;
        chart
            .configure_mesh()
            .x_desc("connection length (straight line between somata), um")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_desc("fraction of connections per bin")
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 17))
            .draw()
            .map_err(plot_err("histogram"))?;
        let bw = b.bin_um;
        chart
            .draw_series(fs.iter().enumerate().map(|(i, &y)| {
                Rectangle::new([(i as f64 * bw, 0.0), ((i as f64 + 1.0) * bw, y)], SIM_COLOR.mix(0.35).filled())
            }))
            .map_err(plot_err("histogram"))?
            .label(format!("simulated ({} replicates)", b.simulated_replicates))
            .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 16, y + 6)], SIM_COLOR.mix(0.35).filled()));
        let steps: Vec<(f64, f64)> = fo
            .iter()
            .enumerate()
            .flat_map(|(i, &y)| [(i as f64 * bw, y), ((i as f64 + 1.0) * bw, y)])
            .collect();
        chart
            .draw_series(LineSeries::new(steps, OBS_COLOR.stroke_width(3)))
            .map_err(plot_err("histogram"))?
            .label("observed")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], OBS_COLOR.stroke_width(3)));
        chart
            .configure_series_labels()
            .label_font((FAMILY, 16))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()
            .map_err(plot_err("histogram"))?;
        root.present().map_err(plot_err("histogram"))?;
    }
    encode_png(buf, W, H)
}

/// Alignment against stripe spacing, one series per stripe width, with the
/// 95 % intervals as error bars.
pub fn plan_png(p: &Plan) -> Result<Vec<u8>> {
    init_font();
    let mut widths: Vec<f64> = p.rows.iter().map(|r| r.width_um).collect();
    widths.sort_by(f64::total_cmp);
    widths.dedup();
    let xmax = p.rows.iter().map(|r| r.spacing_um).fold(0.0, f64::max) * 1.08;
    let ys: Vec<f64> = p.rows.iter().flat_map(|r| r.alignment_ci95.map(|c| c.to_vec()).unwrap_or_default()).collect();
    let ymin = ys.iter().copied().fold(0.0, f64::min) - 0.05;
    let ymax = ys.iter().copied().fold(0.0, f64::max).max(0.1) + 0.05;
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err("plan plot"))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("Alignment vs stripe spacing ({} replicates per point)", p.replicates), (FAMILY, 22))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..xmax.max(1.0), ymin..ymax)
            .map_err(plot_err("plan plot"))?;
        chart
            .configure_mesh()
            .x_desc("stripe spacing (centre to centre), um")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_desc("alignment <cos 2(theta - axis)>")
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 17))
            .draw()
            .map_err(plot_err("plan plot"))?;
        for (k, &w) in widths.iter().enumerate() {
            let color = Palette99::pick(k).to_rgba();
            let pts: Vec<(f64, f64, [f64; 2])> = p
                .rows
                .iter()
                .filter(|r| r.width_um == w)
                .filter_map(|r| Some((r.spacing_um, r.alignment_mean?, r.alignment_ci95?)))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.iter().map(|q| (q.0, q.1)), color.stroke_width(2)))
                .map_err(plot_err("plan plot"))?
                .label(format!("stripe width {w:.0} um"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
            chart
                .draw_series(pts.iter().map(|q| ErrorBar::new_vertical(q.0, q.2[0], q.1, q.2[1], color.filled(), 8)))
                .map_err(plot_err("plan plot"))?;
        }
        chart
            .configure_series_labels()
            .label_font((FAMILY, 16))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()
            .map_err(plot_err("plan plot"))?;
        root.present().map_err(plot_err("plan plot"))?;
    }
    encode_png(buf, W, H)
}

/// The calibration objective against L_c (log axis), one curve per anisotropy value.
pub fn calibration_png(c: &Calibration) -> Result<Vec<u8>> {
    init_font();
    let lo = c.grid.iter().map(|g| g.lc_um).fold(f64::INFINITY, f64::min);
    let hi = c.grid.iter().map(|g| g.lc_um).fold(0.0, f64::max);
    let finite: Vec<f64> = c.grid.iter().map(|g| g.objective).filter(|v| v.is_finite()).collect();
    let ymax = finite.iter().copied().fold(0.0, f64::max).max(1e-9) * 1.1;
    let mut ans: Vec<Option<f64>> = c.grid.iter().map(|g| g.anisotropy).collect();
    ans.dedup();
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err("calibration plot"))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("Calibration: L_c = {:.0} um", c.estimate.lc_um), (FAMILY, 22))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d((lo * 0.9..hi * 1.1).log_scale(), 0.0..ymax)
            .map_err(plot_err("calibration plot"))?;
        chart
            .configure_mesh()
            .x_desc("critical length L_c, um (log scale)")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_desc(if c.fit.len() > 1 { "objective (dimensionless)" } else { "Wasserstein distance, um" })
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 17))
            .draw()
            .map_err(plot_err("calibration plot"))?;
        for (k, an) in ans.iter().enumerate() {
            let color = Palette99::pick(k).to_rgba();
            let pts: Vec<(f64, f64)> = c
                .grid
                .iter()
                .filter(|g| g.anisotropy == *an && g.objective.is_finite())
                .map(|g| (g.lc_um, g.objective))
                .collect();
            let label = an.map(|a| format!("anisotropy {a:.2}")).unwrap_or_else(|| "objective".into());
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(plot_err("calibration plot"))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
                .map_err(plot_err("calibration plot"))?;
        }
        let e = &c.estimate;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(e.lc_ci95_um[0].max(lo * 0.9), 0.0), (e.lc_ci95_um[1].min(hi * 1.1), ymax)],
                BLACK.mix(0.08).filled(),
            )))
            .map_err(plot_err("calibration plot"))?
            .label("95% interval of L_c")
            .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 16, y + 6)], BLACK.mix(0.15).filled()));
        chart
            .configure_series_labels()
            .label_font((FAMILY, 16))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()
            .map_err(plot_err("calibration plot"))?;
        root.present().map_err(plot_err("calibration plot"))?;
    }
    encode_png(buf, W, H)
}

/// Clip a polygon to the rectangle [0, w] x [0, h] (Sutherland-Hodgman).
fn clip_to_field(poly: Vec<(f64, f64)>, w: f64, h: f64) -> Vec<(f64, f64)> {
    type Inside = fn(&(f64, f64), f64) -> f64;
    let edges: [(Inside, f64); 4] = [
        (|p, _| p.0, 0.0),
        (|p, w| w - p.0, w),
        (|p, _| p.1, 0.0),
        (|p, h| h - p.1, h),
    ];
    let mut out = poly;
    for (inside, lim) in edges {
        if out.is_empty() {
            break;
        }
        let input = std::mem::take(&mut out);
        for i in 0..input.len() {
            let (a, b) = (input[i], input[(i + 1) % input.len()]);
            let (da, db) = (inside(&a, lim), inside(&b, lim));
            if da >= 0.0 {
                out.push(a);
            }
            if (da >= 0.0) != (db >= 0.0) {
                let t = da / (da - db);
                out.push((a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1)));
            }
        }
    }
    out
}

/// The stripes of a culture as polygons clipped to its field, um.
pub fn stripe_polygons(c: &Culture) -> Vec<Vec<(f64, f64)>> {
    let Some(st) = c.stripes else { return Vec::new() };
    let [w, h] = c.size_um;
    let n = st.normal();
    let d = [n[1], -n[0]];
    let diag = (w * w + h * h).sqrt();
    let mut polys = Vec::new();
    let kmax = (2.0 * diag / st.period_um).ceil() as i64 + 1;
    for k in -kmax..=kmax {
        let s0 = st.phase_um + k as f64 * st.period_um;
        let s1 = s0 + st.width_um;
        let corner = |s: f64, t: f64| (s * n[0] + t * d[0], s * n[1] + t * d[1]);
        let poly = vec![corner(s0, -2.0 * diag), corner(s1, -2.0 * diag), corner(s1, 2.0 * diag), corner(s0, 2.0 * diag)];
        let clipped = clip_to_field(poly, w, h);
        if clipped.len() >= 3 {
            polys.push(clipped);
        }
    }
    polys
}

/// A simulated replicate drawn on its field with axes in um: stripes shaded,
/// neurites present at the end (connected in blue, still growing in grey;
/// degenerated ones were removed), somata in red.
pub fn network_png(net: &Network, replicate: usize) -> Result<Vec<u8>> {
    init_font();
    let rep = net
        .replicates
        .get(replicate)
        .ok_or_else(|| Error::Usage(format!("network has no replicate {replicate}")))?;
    let [fw, fh] = net.culture.size_um;
    let side = 820.0;
    let scale = side / fw.max(fh);
    let (pw, ph) = ((fw * scale) as u32 + 110, (fh * scale) as u32 + 100);
    let mut buf = vec![0u8; (pw * ph * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (pw, ph)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err("network render"))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "Simulated network, replicate {} (seed {}): {} synapses",
                    rep.replicate,
                    rep.seed,
                    rep.connections.len()
                ),
                (FAMILY, 18),
            )
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            // y grows downwards, as in the image.
            .build_cartesian_2d(0.0..fw, fh..0.0)
            .map_err(plot_err("network render"))?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("x, um")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.0}"))
            .y_desc("y, um")
            .label_style((FAMILY, 13))
            .axis_desc_style((FAMILY, 15))
            .draw()
            .map_err(plot_err("network render"))?;
        chart
            .draw_series(stripe_polygons(&net.culture).into_iter().map(|p| Polygon::new(p, RGBColor(150, 200, 235).mix(0.45).filled())))
            .map_err(plot_err("network render"))?;
        for wk in &rep.walkers {
            let color = match wk.fate {
                Fate::Connected => RGBColor(30, 70, 160).mix(0.85),
                Fate::Growing => RGBColor(120, 120, 120).mix(0.7),
                Fate::Degenerated => continue,
            };
            let pts: Vec<(f64, f64)> = wk.path_um.iter().map(|p| (p[0], p[1])).collect();
            chart.draw_series(LineSeries::new(pts, color.stroke_width(1))).map_err(plot_err("network render"))?;
        }
        chart
            .draw_series(net.culture.somata.iter().map(|s| {
                Circle::new((s.x_um, s.y_um), ((s.radius_um * scale).round() as i32).max(3), RGBColor(200, 30, 30).filled())
            }))
            .map_err(plot_err("network render"))?;
        root.present().map_err(plot_err("network render"))?;
    }
    encode_png(buf, pw, ph)
}

/// Escape text for HTML.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// A PNG as an `<img>` with a data URL.
pub fn img_tag(png: &[u8], alt: &str) -> String {
    format!(
        "<img alt=\"{}\" src=\"data:image/png;base64,{}\">",
        esc(alt),
        base64::engine::general_purpose::STANDARD.encode(png)
    )
}

/// What goes into `report.html`.
pub struct ReportInput<'a> {
    pub title: String,
    /// The source image path and the segmentation overlay, if the run came from an image.
    pub image: Option<String>,
    pub overlay_png: Option<&'a [u8]>,
    pub network: &'a Network,
    pub network_png: &'a [u8],
    pub comparison: &'a Comparison,
    pub histogram_png: &'a [u8],
}

fn stat_rows(c: &Comparison) -> String {
    let mut rows = Vec::new();
    let mut row = |name: &str, val: String| rows.push(format!("<tr><th>{}</th><td>{}</td></tr>", esc(name), esc(&val)));
    let p = crate::compare::fmt_p;
    match &c.histogram {
        Stat::Value(h) => {
            row("KS statistic / p", format!("{:.3} / {} ({})", h.ks_statistic, p(h.ks_p_value), h.ks_method));
            row("Wasserstein distance", format!("{:.1} um", h.wasserstein_um));
            row(
                "chi-square / dof / p",
                match (h.chi2, h.chi2_dof, h.chi2_p_value) {
                    (Some(x), Some(d), Some(q)) => format!("{x:.2} / {d} / {}", p(q)),
                    _ => "too few bins".into(),
                },
            );
            row("mean length observed / simulated", format!("{:.0} um / {:.0} um", h.observed_mean_um, h.simulated_mean_um));
        }
        Stat::Unavailable { unavailable } => row("connection lengths", format!("not computed: {unavailable}")),
    }
    match &c.alignment {
        Stat::Value(a) => row(
            "alignment observed / simulated",
            format!(
                "{:.3} / {:.3} (difference {:+.3}, 95% CI [{:+.3}, {:+.3}])",
                a.observed, a.simulated_mean, a.difference, a.ci95[0], a.ci95[1]
            ),
        ),
        Stat::Unavailable { unavailable } => row("alignment", format!("not computed: {unavailable}")),
    }
    match &c.degree {
        Stat::Value(d) => row(
            "connections per soma observed / simulated",
            format!("{:.2} / {:.2} (KS p {})", d.observed_mean, d.simulated_mean, p(d.ks_p_value)),
        ),
        Stat::Unavailable { unavailable } => row("degree", format!("not computed: {unavailable}")),
    }
    match &c.spectrum {
        Stat::Value(s) => row(
            "spectral distance",
            format!(
                "{:.3}{}",
                s.distance,
                s.simulated_spread.map(|x| format!(" (simulated replicates among themselves: {x:.3})")).unwrap_or_default()
            ),
        ),
        Stat::Unavailable { unavailable } => row("spectrum", format!("not computed: {unavailable}")),
    }
    rows.join("\n")
}

/// The self-contained report page.
pub fn report_html(r: &ReportInput) -> String {
    let c = r.comparison;
    let net = r.network;
    let cul = &net.culture;
    let stripes = cul
        .stripes
        .map(|s| format!("stripes every {:.0} um, {:.0} um wide, at {:.0} degrees", s.period_um, s.width_um, s.angle_deg))
        .unwrap_or_else(|| "plain surface (no stripes)".into());
    let reading: String = c.reading.iter().map(|s| format!("<li>{}</li>", esc(s))).collect::<Vec<_>>().join("\n");
    let notes: String = c.notes.iter().map(|s| format!("<li>{}</li>", esc(s))).collect::<Vec<_>>().join("\n");
    let overlay = match (r.overlay_png, &r.image) {
        (Some(png), img) => format!(
            "<figure>{}<figcaption>Segmentation of {}: detected somata and traced neurites.</figcaption></figure>",
            img_tag(png, "segmentation overlay"),
            esc(img.as_deref().unwrap_or("the image"))
        ),
        (None, _) => String::new(),
    };
    let params = serde_json::to_string_pretty(&net.params).unwrap_or_default();
    format!(
        r#"<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
body {{ font-family: "DejaVu Sans", Arial, sans-serif; max-width: 1000px; margin: 2em auto; padding: 0 1em; color: #222; }}
h1 {{ font-size: 1.6em; }} h2 {{ font-size: 1.25em; border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 1.8em; }}
figure {{ margin: 1em 0; }} figure img {{ max-width: 100%; border: 1px solid #ddd; }}
figcaption {{ font-size: .9em; color: #555; }}
table {{ border-collapse: collapse; }} th, td {{ text-align: left; padding: .3em .8em; border-bottom: 1px solid #eee; vertical-align: top; }}
pre {{ background: #f6f6f6; padding: .8em; overflow-x: auto; font-size: .85em; }}
.reading li {{ margin: .4em 0; }}
</style>
</head>
<body>
<h1>{title}</h1>
<p>Culture: {somata} somata on a {w:.0} x {h:.0} um field, {stripes}. Simulated with the Segev &amp; Ben-Jacob communicating-walkers model: {reps} replicates, seed {seed}, selfwire {version}.</p>
<h2>What the comparison says</h2>
<ul class="reading">
{reading}
</ul>
{notes_block}
<h2>The culture</h2>
{overlay}
<figure>{net_img}<figcaption>One simulated network grown from the detected somata and stripes (replicate 0). Blue: neurites that made a synapse; grey: still growing at the end; shaded: stripes.</figcaption></figure>
<h2>Connection lengths</h2>
<figure>{hist_img}<figcaption>Straight-line distance between connected somata, observed (line) against all simulated replicates (bars), each as a fraction of its connections; bins of {bin:.0} um.</figcaption></figure>
<h2>Statistics</h2>
<table>
{stats}
</table>
<h2>Parameters and seed</h2>
<p>Simulation seed {seed}; bootstrap seed {bseed}; replicate k uses random stream k. Re-running with the same inputs and seed gives the same numbers.</p>
<pre>{params}</pre>
</body>
</html>
"#,
        title = esc(&r.title),
        somata = cul.somata.len(),
        w = cul.size_um[0],
        h = cul.size_um[1],
        stripes = esc(&stripes),
        reps = net.replicates.len(),
        seed = net.seed,
        version = esc(crate::VERSION),
        reading = reading,
        notes_block = if notes.is_empty() { String::new() } else { format!("<p>Notes:</p><ul>{notes}</ul>") },
        overlay = overlay,
        net_img = img_tag(r.network_png, "simulated network"),
        hist_img = img_tag(r.histogram_png, "connection-length histograms"),
        bin = c.bins.bin_um,
        stats = stat_rows(c),
        bseed = c.seeds.bootstrap,
        params = esc(&params),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::culture::Stripes;

    #[test]
    fn stripes_clip_to_field_and_cover_the_right_fraction() {
        let mut c = Culture::new(200.0, 100.0);
        c.stripes = Some(Stripes { angle_deg: 30.0, period_um: 40.0, width_um: 10.0, phase_um: 3.0 });
        let polys = stripe_polygons(&c);
        let area: f64 = polys
            .iter()
            .map(|p| {
                (0..p.len()).map(|i| p[i].0 * p[(i + 1) % p.len()].1 - p[(i + 1) % p.len()].0 * p[i].1).sum::<f64>().abs() / 2.0
            })
            .sum();
        // A quarter of the field, up to edge effects of partial stripes.
        assert!((area / 20_000.0 - 0.25).abs() < 0.02, "{area}");
        for p in &polys {
            assert!(p.iter().all(|q| (-1e-9..=200.0 + 1e-9).contains(&q.0) && (-1e-9..=100.0 + 1e-9).contains(&q.1)));
        }
    }

    #[test]
    fn html_escapes() {
        assert_eq!(esc("<a & \"b\">"), "&lt;a &amp; &quot;b&quot;&gt;");
        let t = img_tag(&[1, 2, 3], "x");
        assert!(t.contains("data:image/png;base64,AQID"), "{t}");
    }
}
