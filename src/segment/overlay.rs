//! The overlay: the image (contrast-stretched) with soma outlines in yellow,
//! the skeleton coloured by orientation (hue = twice the axial angle), stripe
//! edges in cyan and connections as red lines between soma centres. PNG.

use super::load::Gray;
use super::Segmentation;
use crate::error::{Error, Result};

fn hue(deg: f64) -> [u8; 3] {
    // Axial angle in [0, 180) maps once around the colour wheel.
    let h = (deg.rem_euclid(180.0) / 30.0) as f64;
    let x = 1.0 - ((h % 2.0) - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

/// Render the overlay as RGB bytes.
pub fn render(img: &Gray, s: &Segmentation) -> Vec<u8> {
    let (w, h) = (s.w, s.h);
    let (lo, hi) = {
        let stride = (img.data.len() / 100_000).max(1);
        let mut v: Vec<f32> = img.data.iter().step_by(stride).copied().collect();
        v.sort_by(f32::total_cmp);
        (v[v.len() / 100], v[(v.len() * 99) / 100])
    };
    let span = (hi - lo).max(1e-6);
    let mut rgb = vec![0u8; w * h * 3];
    for i in 0..w * h {
        let g = (((img.data[i] - lo) / span).clamp(0.0, 1.0) * 200.0) as u8;
        rgb[3 * i..3 * i + 3].copy_from_slice(&[g, g, g]);
    }
    let put = |x: i64, y: i64, c: [u8; 3], rgb: &mut Vec<u8>| {
        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
            let i = 3 * (y as usize * w + x as usize);
            rgb[i..i + 3].copy_from_slice(&c);
        }
    };
    if let Some(st) = s.culture.stripes {
        for y in 0..h {
            for x in 1..w {
                let a = st.contains((x as f64 - 0.5) * s.um_per_px, (y as f64 + 0.5) * s.um_per_px);
                let b = st.contains((x as f64 + 0.5) * s.um_per_px, (y as f64 + 0.5) * s.um_per_px);
                let c = st.contains((x as f64 + 0.5) * s.um_per_px, (y as f64 - 0.5) * s.um_per_px);
                if a != b || (y > 0 && c != b) {
                    put(x as i64, y as i64, [0, 200, 220], &mut rgb);
                }
            }
        }
    }
    for e in &s.graph.edges {
        for (a, b) in super::graph::chords(&e.pts, 6) {
            let ang = ((b[1] - a[1]) as f64).atan2((b[0] - a[0]) as f64).to_degrees();
            let c = hue(ang);
            line(a[0] as f64, a[1] as f64, b[0] as f64, b[1] as f64, &mut |x, y| put(x, y, c, &mut rgb));
        }
    }
    let l = &s.soma_labels;
    for y in 0..h {
        for x in 0..w {
            let v = l[y * w + x];
            if v == 0 {
                continue;
            }
            let edge = x == 0 || y == 0 || x + 1 == w || y + 1 == h || l[y * w + x - 1] != v || l[y * w + x + 1] != v || l[(y - 1) * w + x] != v || l[(y + 1) * w + x] != v;
            if edge {
                put(x as i64, y as i64, [255, 230, 0], &mut rgb);
            }
        }
    }
    if let Some(obs) = &s.culture.observed {
        for c in &obs.connections {
            let (a, b) = (&s.culture.somata[c.a as usize], &s.culture.somata[c.b as usize]);
            let k = 1.0 / s.um_per_px;
            line(a.x_um * k, a.y_um * k, b.x_um * k, b.y_um * k, &mut |x, y| put(x, y, [255, 40, 40], &mut rgb));
        }
    }
    rgb
}

fn line(x0: f64, y0: f64, x1: f64, y1: f64, f: &mut dyn FnMut(i64, i64)) {
    let n = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as usize;
    for k in 0..=n {
        let t = k as f64 / n as f64;
        f((x0 + t * (x1 - x0)).floor() as i64, (y0 + t * (y1 - y0)).floor() as i64);
    }
}

/// Encode the overlay as PNG bytes.
pub fn png(img: &Gray, s: &Segmentation, path: &std::path::Path) -> Result<Vec<u8>> {
    let rgb = render(img, s);
    let mut out = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut out);
    image::ImageEncoder::write_image(enc, &rgb, s.w as u32, s.h as u32, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::Image { path: path.to_path_buf(), msg: format!("cannot encode PNG: {e}") })?;
    Ok(out)
}
