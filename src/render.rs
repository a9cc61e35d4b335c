//! Drawing a simulated network: a PNG (white field, neurites coloured by
//! their soma, somata as discs, barriers grey, stripes pale) and SWC text.

use crate::error::{Error, Result};
use crate::network::{Fate, Network};
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_circle_mut, draw_filled_rect_mut, draw_line_segment_mut};
use imageproc::rect::Rect;
use std::path::Path;

fn palette(k: usize) -> Rgb<u8> {
    // Golden-angle hues, so neighbouring ids differ.
    let h = (k as f64 * 137.508) % 360.0;
    let (s, v) = (0.75, 0.8);
    let c = v * s;
    let x = c * (1.0 - ((h / 60.0) % 2.0 - 1.0).abs());
    let (r, g, b) = match (h / 60.0) as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    Rgb([((r + m) * 255.0) as u8, ((g + m) * 255.0) as u8, ((b + m) * 255.0) as u8])
}

/// Render replicate `rep` of `net` as an RGB image `max_px` pixels on its longer side.
pub fn network_image(net: &Network, rep: usize, max_px: u32) -> Result<RgbImage> {
    let [w, h] = net.culture.size_um;
    let scale = max_px as f64 / w.max(h);
    let (iw, ih) = (((w * scale).ceil() as u32).max(1), ((h * scale).ceil() as u32).max(1));
    let mut img = RgbImage::from_pixel(iw, ih, Rgb([255, 255, 255]));
    if let Some(st) = net.culture.stripes {
        for y in 0..ih {
            for x in 0..iw {
                if st.contains((x as f64 + 0.5) / scale, (y as f64 + 0.5) / scale) {
                    img.put_pixel(x, y, Rgb([226, 236, 250]));
                }
            }
        }
    }
    for b in &net.culture.barriers {
        for y in 0..ih {
            for x in 0..iw {
                if b.contains((x as f64 + 0.5) / scale, (y as f64 + 0.5) / scale) {
                    img.put_pixel(x, y, Rgb([150, 150, 150]));
                }
            }
        }
    }
    let r = net
        .replicates
        .get(rep)
        .ok_or_else(|| Error::Usage(format!("network has no replicate {rep}")))?;
    let index = |id: u32| net.culture.somata.iter().position(|s| s.id == id).unwrap_or(0);
    for wk in &r.walkers {
        let col = if wk.fate == Fate::Degenerated { Rgb([200, 200, 200]) } else { palette(index(wk.soma)) };
        for s in wk.path_um.windows(2) {
            let a = ((s[0][0] * scale) as f32, (s[0][1] * scale) as f32);
            let b = ((s[1][0] * scale) as f32, (s[1][1] * scale) as f32);
            draw_line_segment_mut(&mut img, a, b, col);
        }
        if wk.fate == Fate::Growing {
            if let Some(tip) = wk.path_um.last() {
                draw_filled_rect_mut(&mut img, Rect::at((tip[0] * scale) as i32 - 1, (tip[1] * scale) as i32 - 1).of_size(3, 3), Rgb([0, 0, 0]));
            }
        }
    }
    for (k, s) in net.culture.somata.iter().enumerate() {
        let rad = ((s.radius_um * scale).round() as i32).max(2);
        let c = (s.x_um * scale) as i32;
        let d = (s.y_um * scale) as i32;
        draw_filled_circle_mut(&mut img, (c, d), rad + 1, Rgb([0, 0, 0]));
        let fill = if s.kind == crate::culture::SomaKind::Variance { Rgb([255, 255, 255]) } else { palette(k) };
        draw_filled_circle_mut(&mut img, (c, d), rad, fill);
    }
    Ok(img)
}

/// Render and write a PNG atomically.
pub fn network_png(net: &Network, rep: usize, path: &Path, max_px: u32) -> Result<()> {
    let img = network_image(net, rep, max_px)?;
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| Error::Image { path: path.to_path_buf(), msg: e.to_string() })?;
    crate::io::write_atomic(path, &bytes)
}

/// Replicate `rep`'s somata and surviving neurites as SWC (um; soma nodes
/// type 1, neurite nodes type 3; each neurite hangs from its soma's node).
pub fn network_swc(net: &Network, rep: usize) -> String {
    let mut out = String::from("# selfwire simulated network (um)\n# id type x y z radius parent\n");
    let mut node = 0usize;
    let mut soma_node = std::collections::BTreeMap::new();
    for s in &net.culture.somata {
        node += 1;
        soma_node.insert(s.id, node);
        out.push_str(&format!("{node} 1 {:.2} {:.2} 0 {:.2} -1\n", s.x_um, s.y_um, s.radius_um));
    }
    if let Some(r) = net.replicates.get(rep) {
        for w in r.walkers.iter().filter(|w| w.fate != Fate::Degenerated) {
            let mut parent = soma_node.get(&w.soma).copied().unwrap_or(0);
            for p in w.path_um.iter().skip(1) {
                node += 1;
                out.push_str(&format!("{node} 3 {:.2} {:.2} 0 0.5 {parent}\n", p[0], p[1]));
                parent = node;
            }
        }
    }
    out
}
