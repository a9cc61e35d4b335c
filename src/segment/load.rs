//! Decoding micrographs into a normalised grayscale plane, with the header
//! checked against size limits before any pixel is decoded, and the pixel
//! size read from the file where it carries one (ImageJ, OME-XML, TIFF
//! resolution in centimetres).

use crate::error::{Error, Result};
use std::io::Cursor;
use std::sync::atomic::{AtomicU64, Ordering};
use std::path::Path;

/// Largest image edge accepted, pixels. Checked from the header. (OpenCV
/// indexes planes with 32-bit integers; this keeps every plane far below.)
pub const MAX_EDGE_PX: u32 = 16_384;
/// Default cap on the pixel count (256 Mpx, just under 16384 x 16384).
/// Overridable (`--max-pixels`); the memory limit usually binds first.
pub const MAX_PIXELS: u64 = 256 * 1024 * 1024;

/// Bytes per pixel the segmentation pipeline holds at its peak, besides the
/// file's own bytes: its working planes (grey, z-scores, flat field, ridge
/// responses at three scales, masks, labels, distance transform) and
/// OpenCV's copies. Measured with `/usr/bin/time -v selfwire segment` on
/// synthetic 16-bit phase images: peak RSS 75 MB at 1 Mpx, 253 MB at 4.2 Mpx
/// and 841 MB at 16.8 Mpx, i.e. about 30 MB plus 47-57 B/px; 56 leaves a
/// margin at the top of that range.
pub const PIPELINE_BYTES_PER_PX: u64 = 56;
/// Transient bytes per pixel and channel while decoding (integer samples
/// plus their float copy).
pub const DECODE_BYTES_PER_SAMPLE: u64 = 6;
/// Fixed cost of the process (code, OpenCV, allocator), bytes.
pub const BASE_BYTES: u64 = 64 * 1024 * 1024;

/// Resource limits of a segmentation, checked from the image header before
/// any pixel is decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest pixel count (width x height).
    pub max_pixels: u64,
    /// Largest estimated peak memory, bytes ([`memory_estimate`]).
    pub max_memory_bytes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { max_pixels: MAX_PIXELS, max_memory_bytes: crate::io::default_memory_limit() }
    }
}

// The limits are process-wide settings (like rayon's global pool): the CLI
// sets them once from its flags, and every decode in the process, whichever
// command reached it, is checked against them.
static MAX_PIXELS_SET: AtomicU64 = AtomicU64::new(0);
static MAX_MEMORY_SET: AtomicU64 = AtomicU64::new(0);

/// Set the limits every later [`decode`] checks.
pub fn set_limits(l: Limits) {
    MAX_PIXELS_SET.store(l.max_pixels, Ordering::Relaxed);
    MAX_MEMORY_SET.store(l.max_memory_bytes, Ordering::Relaxed);
}

/// The limits in force: those last set, else the defaults.
pub fn limits() -> Limits {
    let px = MAX_PIXELS_SET.load(Ordering::Relaxed);
    let mem = MAX_MEMORY_SET.load(Ordering::Relaxed);
    Limits {
        max_pixels: if px == 0 { MAX_PIXELS } else { px },
        max_memory_bytes: if mem == 0 { crate::io::default_memory_limit() } else { mem },
    }
}

/// Estimated peak memory, bytes, of segmenting a `w` x `h` image with
/// `channels` samples per pixel from a file of `file_bytes` bytes (which the
/// pipeline keeps for its checksum).
pub fn memory_estimate(w: u32, h: u32, channels: u32, file_bytes: u64) -> u64 {
    let px = w as u64 * h as u64;
    BASE_BYTES + file_bytes + px * (PIPELINE_BYTES_PER_PX + DECODE_BYTES_PER_SAMPLE * channels as u64)
}

/// `bytes` as GB with two decimals.
pub fn gb(bytes: u64) -> String {
    format!("{:.2} GB", bytes as f64 / 1e9)
}

/// How an RGB image is reduced to one plane.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Channel {
    /// Mean of the channels.
    Mean,
    R,
    G,
    B,
}

/// A grayscale image, row-major, values in [0, 1] (divided by the bit depth's maximum).
#[derive(Debug, Clone, PartialEq)]
pub struct Gray {
    pub w: usize,
    pub h: usize,
    pub data: Vec<f32>,
}

impl Gray {
    pub fn new(w: usize, h: usize) -> Self {
        Gray { w, h, data: vec![0.0; w * h] }
    }
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.w + x]
    }
}

/// A decoded image and what its file says about pixel size.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub image: Gray,
    /// Bits per sample of the file (8 or 16).
    pub bit_depth: u8,
    /// Pixel size from the file and its source tag, if any.
    pub pixel_size: Option<(f64, &'static str)>,
}

fn img_err(path: &Path, msg: impl Into<String>) -> Error {
    Error::Image { path: path.to_path_buf(), msg: msg.into() }
}

fn check_dims(path: &Path, w: u32, h: u32) -> Result<()> {
    if w == 0 || h == 0 {
        return Err(img_err(path, format!("zero-size image ({w} x {h} px)")));
    }
    let max_px = limits().max_pixels;
    if w > MAX_EDGE_PX || h > MAX_EDGE_PX || (w as u64) * (h as u64) > max_px {
        return Err(img_err(
            path,
            format!("image is {w} x {h} px; the limit is {MAX_EDGE_PX} px per edge and {max_px} px in all (--max-pixels)"),
        ));
    }
    Ok(())
}

/// Refuse an image whose segmentation would not fit the memory limit.
fn check_memory(path: &Path, w: u32, h: u32, channels: u32, file_bytes: usize) -> Result<()> {
    let need = memory_estimate(w, h, channels, file_bytes as u64);
    let limit = limits().max_memory_bytes;
    if need > limit {
        return Err(Error::Resource {
            what: format!("{}: segmenting a {w} x {h} px image", path.display()),
            needed: format!("~{} of memory", gb(need)),
            limit: gb(limit),
            hint: "raise it with --max-memory-gb, or crop or bin the image".into(),
        });
    }
    Ok(())
}

/// Decode `bytes` (the content of `path`). TIFF, PNG and JPEG are told apart
/// by their magic bytes, not by the file name.
pub fn decode(path: &Path, bytes: &[u8], channel: Channel, page: usize) -> Result<Loaded> {
    if bytes.is_empty() {
        return Err(img_err(path, "empty file"));
    }
    if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") || bytes.starts_with(b"II+\0") || bytes.starts_with(b"MM\0+") {
        decode_tiff(path, bytes, channel, page)
    } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") || bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        if page != 0 {
            return Err(img_err(path, format!("--page {page}: PNG and JPEG files have one page")));
        }
        decode_other(path, bytes, channel)
    } else {
        Err(img_err(path, "not a TIFF, PNG or JPEG image (unrecognised file signature)"))
    }
}

fn tiff_err(path: &Path, e: tiff::TiffError) -> Error {
    let m = crate::io::one_line(&e.to_string());
    img_err(path, format!("cannot decode TIFF: {m}"))
}

fn decode_tiff(path: &Path, bytes: &[u8], channel: Channel, page: usize) -> Result<Loaded> {
    use tiff::decoder::{Decoder, DecodingResult};
    use tiff::tags::Tag;
    let mut d = Decoder::new(Cursor::new(bytes)).map_err(|e| tiff_err(path, e))?;
    if page > 0 {
        d.seek_to_image(page).map_err(|_| img_err(path, format!("--page {page}: the file has fewer pages")))?;
    }
    let (w, h) = d.dimensions().map_err(|e| tiff_err(path, e))?;
    check_dims(path, w, h)?;
    if matches!(d.find_tag_unsigned::<u16>(Tag::PhotometricInterpretation), Ok(Some(3))) {
        return decode_palette_tiff(path, bytes, channel, page, d, w, h);
    }
    let ct = d.colortype().map_err(|e| tiff_err(path, e))?;
    let (bits, nch) = match ct {
        tiff::ColorType::Gray(b) => (b, 1usize),
        tiff::ColorType::GrayA(b) => (b, 2),
        tiff::ColorType::RGB(b) => (b, 3),
        tiff::ColorType::RGBA(b) => (b, 4),
        other => return Err(img_err(path, format!("unsupported TIFF colour type {other:?} (grayscale or RGB expected)"))),
    };
    check_memory(path, w, h, nch as u32, bytes.len())?;
    // The decoder's own buffer caps (256 MB by default, below a 16-bit RGB
    // image of 45 Mpx) follow the memory limit just checked.
    let cap = usize::try_from(limits().max_memory_bytes).unwrap_or(usize::MAX);
    let mut tl = tiff::decoder::Limits::default();
    tl.decoding_buffer_size = cap;
    tl.intermediate_buffer_size = cap;
    let mut d = d.with_limits(tl);
    if bits != 8 && bits != 16 {
        return Err(img_err(path, format!("unsupported bit depth {bits} (8 or 16 bits per sample expected)")));
    }
    let desc = d.get_tag_ascii_string(Tag::ImageDescription).ok();
    let pixel_size = tiff_pixel_size(&mut d, desc.as_deref());
    let min_is_white = matches!(d.find_tag_unsigned::<u16>(Tag::PhotometricInterpretation), Ok(Some(0)));
    let img = d.read_image().map_err(|e| tiff_err(path, e))?;
    let n = (w as usize) * (h as usize);
    let (raw, max): (Vec<f32>, f32) = match img {
        DecodingResult::U8(v) => (v.into_iter().map(f32::from).collect(), 255.0),
        DecodingResult::U16(v) => (v.into_iter().map(f32::from).collect(), 65535.0),
        _ => return Err(img_err(path, format!("unsupported sample format ({bits}-bit non-integer samples)"))),
    };
    if raw.len() < n * nch {
        return Err(img_err(path, "truncated TIFF: fewer samples than the header declares"));
    }
    let mut g = reduce(&raw, w as usize, h as usize, nch, channel, max);
    if min_is_white {
        g.data.iter_mut().for_each(|v| *v = 1.0 - *v);
    }
    Ok(Loaded { image: g, bit_depth: bits, pixel_size })
}

/// A palette (indexed-colour) TIFF, as ImageJ writes 8-bit images with a
/// lookup table (LUT). The tiff crate (0.11) refuses to read palette pixels,
/// so the indices are read from a copy of the file whose photometric tag says
/// BlackIsZero, and the colour map is applied here:
/// - a LUT whose luminance rises with the index over the indices in use (a
///   grey, green or "fire" ramp: a display choice) keeps the indices as the
///   intensities, as ImageJ measures them;
/// - one whose luminance falls (an inverting LUT) gives the inverted
///   indices, as PhotometricInterpretation 0 (WhiteIsZero) does;
/// - any other (a colour-quantised picture, where the colours are the
///   content) is mapped to RGB and reduced like an RGB image (`--channel`).
fn decode_palette_tiff(
    path: &Path,
    bytes: &[u8],
    channel: Channel,
    page: usize,
    mut d: tiff::decoder::Decoder<Cursor<&[u8]>>,
    w: u32,
    h: u32,
) -> Result<Loaded> {
    use tiff::decoder::{Decoder, DecodingResult};
    use tiff::tags::Tag;
    let samples = d.find_tag_unsigned::<u16>(Tag::SamplesPerPixel).ok().flatten().unwrap_or(1);
    let bits = d.find_tag_unsigned::<u16>(Tag::BitsPerSample).ok().flatten().unwrap_or(1);
    if samples != 1 {
        return Err(img_err(path, format!("palette TIFF with {samples} samples per pixel (1 expected)")));
    }
    if bits != 8 && bits != 16 {
        return Err(img_err(path, format!("palette TIFF with {bits}-bit indices is not supported (8 or 16 bits expected)")));
    }
    let map = d.get_tag_u16_vec(Tag::ColorMap).map_err(|_| img_err(path, "palette TIFF without a readable ColorMap tag"))?;
    let entries = 1usize << bits;
    if map.len() != 3 * entries {
        return Err(img_err(path, format!("palette TIFF's ColorMap has {} values; {}-bit indices need 3 x {entries}", map.len(), bits)));
    }
    check_memory(path, w, h, 3, bytes.len())?;
    let desc = d.get_tag_ascii_string(Tag::ImageDescription).ok();
    let pixel_size = tiff_pixel_size(&mut d, desc.as_deref());
    let gray = black_is_zero_copy(bytes, page).ok_or_else(|| img_err(path, "cannot decode TIFF: malformed image directory"))?;
    let mut d = Decoder::new(Cursor::new(&gray[..])).map_err(|e| tiff_err(path, e))?;
    if page > 0 {
        d.seek_to_image(page).map_err(|e| tiff_err(path, e))?;
    }
    let cap = usize::try_from(limits().max_memory_bytes).unwrap_or(usize::MAX);
    let mut tl = tiff::decoder::Limits::default();
    tl.decoding_buffer_size = cap;
    tl.intermediate_buffer_size = cap;
    let mut d = d.with_limits(tl);
    let idx: Vec<u16> = match d.read_image().map_err(|e| tiff_err(path, e))? {
        DecodingResult::U8(v) => v.into_iter().map(u16::from).collect(),
        DecodingResult::U16(v) => v,
        _ => return Err(img_err(path, "palette TIFF with non-integer indices")),
    };
    let n = (w as usize) * (h as usize);
    if idx.len() < n {
        return Err(img_err(path, "truncated TIFF: fewer samples than the header declares"));
    }
    let idx = &idx[..n];
    let (r, g, b) = (&map[..entries], &map[entries..2 * entries], &map[2 * entries..]);
    let luma = |i: usize| 0.299 * r[i] as f64 + 0.587 * g[i] as f64 + 0.114 * b[i] as f64;
    let mut used = vec![false; entries];
    idx.iter().for_each(|&i| used[i as usize] = true);
    let used: Vec<usize> = (0..entries).filter(|&i| used[i]).collect();
    let (rising, falling) = used.windows(2).fold((true, true), |(up, down), p| (up && luma(p[1]) >= luma(p[0]), down && luma(p[1]) <= luma(p[0])));
    let max = (entries - 1) as f32;
    let image = if rising || falling {
        let mut gray = Gray::new(w as usize, h as usize);
        for (o, &i) in gray.data.iter_mut().zip(idx) {
            let v = f32::from(i) / max;
            *o = if rising { v } else { 1.0 - v };
        }
        gray
    } else {
        let raw: Vec<f32> = idx.iter().flat_map(|&i| [r[i as usize], g[i as usize], b[i as usize]].map(f32::from)).collect();
        reduce(&raw, w as usize, h as usize, 3, channel, 65535.0)
    };
    Ok(Loaded { image, bit_depth: bits as u8, pixel_size })
}

/// A copy of the TIFF `bytes` with page `page`'s PhotometricInterpretation
/// set to BlackIsZero (1), so that the tiff crate reads a palette image's
/// indices as grey samples; `None` when the directory cannot be walked.
fn black_is_zero_copy(bytes: &[u8], page: usize) -> Option<Vec<u8>> {
    let le = match bytes.get(..2)? {
        b"II" => true,
        b"MM" => false,
        _ => return None,
    };
    let get = |at: u64, len: usize| -> Option<u64> {
        let at = usize::try_from(at).ok()?;
        let b = bytes.get(at..at.checked_add(len)?)?;
        Some(if le { b.iter().rev().fold(0u64, |v, &x| v << 8 | x as u64) } else { b.iter().fold(0u64, |v, &x| v << 8 | x as u64) })
    };
    let big = get(2, 2)? == 43;
    let (count_len, entry_len, next_len) = if big { (8usize, 20u64, 8usize) } else { (2, 12, 4) };
    let mut ifd = if big { get(8, 8)? } else { get(4, 4)? };
    for _ in 0..page {
        let n = get(ifd, count_len)?;
        ifd = get(ifd.checked_add(count_len as u64)?.checked_add(n.checked_mul(entry_len)?)?, next_len)?;
    }
    let n = get(ifd, count_len)?;
    let first = ifd.checked_add(count_len as u64)?;
    for k in 0..n {
        let e = first.checked_add(k.checked_mul(entry_len)?)?;
        // Tag 262, type SHORT, one value: the value sits at the start of the
        // entry's value field (4 bytes in, past tag, type and count).
        if get(e, 2)? == 262 && get(e + 2, 2)? == 3 && get(e + 4, if big { 8 } else { 4 })? == 1 {
            let at = usize::try_from(e + if big { 12 } else { 8 }).ok()?;
            let mut out = bytes.to_vec();
            let one: [u8; 2] = if le { 1u16.to_le_bytes() } else { 1u16.to_be_bytes() };
            out.get_mut(at..at + 2)?.copy_from_slice(&one);
            return Some(out);
        }
    }
    None
}

/// Reduce interleaved samples to one normalised plane. Alpha is ignored.
fn reduce(raw: &[f32], w: usize, h: usize, nch: usize, channel: Channel, max: f32) -> Gray {
    let mut g = Gray::new(w, h);
    let colour = nch >= 3;
    for (i, out) in g.data.iter_mut().enumerate() {
        let p = &raw[i * nch..i * nch + nch];
        let v = if !colour {
            p[0]
        } else {
            match channel {
                Channel::Mean => (p[0] + p[1] + p[2]) / 3.0,
                Channel::R => p[0],
                Channel::G => p[1],
                Channel::B => p[2],
            }
        };
        *out = v / max;
    }
    g
}

/// Pixel size from ImageJ description + resolution, OME-XML, or a
/// centimetre resolution unit. Inch resolutions are ignored on purpose: most
/// writers put a meaningless 72 dpi there.
fn tiff_pixel_size<R: std::io::Read + std::io::Seek>(
    d: &mut tiff::decoder::Decoder<R>,
    desc: Option<&str>,
) -> Option<(f64, &'static str)> {
    use tiff::tags::Tag;
    if let Some(desc) = desc {
        if let Some(v) = ome_physical_size_x(desc) {
            return Some((v, "tiff-ome"));
        }
    }
    let xres = match d.find_tag(Tag::XResolution) {
        Ok(Some(tiff::decoder::ifd::Value::Rational(n, den))) if n > 0 && den > 0 => Some(n as f64 / den as f64),
        _ => None,
    };
    if let (Some(desc), Some(px_per_unit)) = (desc, xres) {
        if desc.starts_with("ImageJ=") {
            let unit = desc.lines().find_map(|l| l.strip_prefix("unit=")).map(str::trim);
            if let Some(f) = unit.and_then(unit_to_um) {
                let v = f / px_per_unit;
                if v.is_finite() && v > 0.0 {
                    return Some((v, "tiff-imagej"));
                }
            }
        }
    }
    let unit = d.find_tag_unsigned::<u16>(Tag::ResolutionUnit).ok().flatten();
    if let (Some(3), Some(px_per_cm)) = (unit, xres) {
        // Any stated value is passed on, out of range or not: the pixel-size
        // resolution then says it is out of range instead of "no pixel size".
        let v = 1.0e4 / px_per_cm;
        if v.is_finite() && v > 0.0 {
            return Some((v, "tiff-resolution"));
        }
    }
    None
}

/// Micrometres per unit for ImageJ/OME unit names.
fn unit_to_um(u: &str) -> Option<f64> {
    let u = u.trim().trim_matches('"');
    match u {
        "micron" | "microns" | "um" | "µm" | "μm" | "\\u00B5m" | "micrometer" | "micrometre" => Some(1.0),
        "nm" | "nanometer" => Some(1.0e-3),
        "mm" | "millimeter" => Some(1.0e3),
        "cm" => Some(1.0e4),
        _ => None,
    }
}

/// `PhysicalSizeX` (and its unit) of the first `Pixels` element of an OME-XML description.
pub fn ome_physical_size_x(desc: &str) -> Option<f64> {
    if !desc.contains("<OME") {
        return None;
    }
    let attr = |name: &str| -> Option<&str> {
        let key = format!("{name}=\"");
        let i = desc.find(&key)? + key.len();
        let j = desc[i..].find('"')? + i;
        Some(&desc[i..j])
    };
    let v: f64 = attr("PhysicalSizeX")?.parse().ok()?;
    let unit = attr("PhysicalSizeXUnit").unwrap_or("µm");
    let v = v * unit_to_um(unit)?;
    (v.is_finite() && v > 0.0).then_some(v)
}

fn decode_other(path: &Path, bytes: &[u8], channel: Channel) -> Result<Loaded> {
    use image::{DynamicImage, ImageFormat, ImageReader};
    // The format is fixed by the signature `decode` matched (not guessed
    // again), and errors name it: a JPEG saved as `.tif` then says JPEG.
    let (format, name) = if bytes.starts_with(b"\x89PNG") { (ImageFormat::Png, "PNG") } else { (ImageFormat::Jpeg, "JPEG") };
    let fail = |e: image::ImageError| img_err(path, format!("cannot decode {name}: {}", crate::io::one_line(&e.to_string())));
    let (w, h) = ImageReader::with_format(Cursor::new(bytes), format).into_dimensions().map_err(fail)?;
    if format == ImageFormat::Jpeg && !jpeg_has_end(bytes) {
        // The JPEG decoder fills a cut-off scan with grey and reports
        // success; a half-grey micrograph would segment into nonsense.
        return Err(img_err(path, "truncated JPEG: no end-of-image marker after the last scan"));
    }
    check_dims(path, w, h)?;
    // PNG allows 1, 2 and 4 bits per sample, which the decoder would expand
    // to 8 quietly; TIFFs of those depths are refused, and so are these, with
    // the same message (IHDR's bit depth is byte 24: signature 8, chunk
    // length 4, type 4, width 4, height 4).
    if format == ImageFormat::Png {
        if let Some(&bits) = bytes.get(24) {
            if bits < 8 {
                return Err(img_err(path, format!("unsupported bit depth {bits} (8 or 16 bits per sample expected)")));
            }
        }
    }
    // The channel count is known only after decoding; RGBA is the worst case.
    check_memory(path, w, h, 4, bytes.len())?;
    // The decoder's own allocation cap (512 MB by default) follows the
    // memory limit just checked.
    let mut il = image::Limits::default();
    il.max_alloc = Some(limits().max_memory_bytes);
    let mut reader = ImageReader::with_format(Cursor::new(bytes), format);
    reader.limits(il);
    let img = reader.decode().map_err(fail)?;
    let (w, h) = (w as usize, h as usize);
    let (raw, nch, max, bits): (Vec<f32>, usize, f32, u8) = match img {
        DynamicImage::ImageLuma8(b) => (b.into_raw().into_iter().map(f32::from).collect(), 1, 255.0, 8),
        DynamicImage::ImageLumaA8(b) => (b.into_raw().into_iter().map(f32::from).collect(), 2, 255.0, 8),
        DynamicImage::ImageRgb8(b) => (b.into_raw().into_iter().map(f32::from).collect(), 3, 255.0, 8),
        DynamicImage::ImageRgba8(b) => (b.into_raw().into_iter().map(f32::from).collect(), 4, 255.0, 8),
        DynamicImage::ImageLuma16(b) => (b.into_raw().into_iter().map(f32::from).collect(), 1, 65535.0, 16),
        DynamicImage::ImageLumaA16(b) => (b.into_raw().into_iter().map(f32::from).collect(), 2, 65535.0, 16),
        DynamicImage::ImageRgb16(b) => (b.into_raw().into_iter().map(f32::from).collect(), 3, 65535.0, 16),
        DynamicImage::ImageRgba16(b) => (b.into_raw().into_iter().map(f32::from).collect(), 4, 65535.0, 16),
        _ => return Err(img_err(path, "unsupported pixel format (8- or 16-bit grayscale or RGB expected)")),
    };
    if raw.len() < w * h * nch {
        return Err(img_err(path, "truncated image"));
    }
    Ok(Loaded { image: reduce(&raw, w, h, nch, channel, max), bit_depth: bits, pixel_size: None })
}

/// Whether a JPEG stream has an end-of-image marker (FF D9) after the start
/// of its last scan (FF DA). Inside entropy-coded data a literal FF is
/// always followed by 00 or a restart marker, so FF D9 there is the real end.
fn jpeg_has_end(bytes: &[u8]) -> bool {
    let last_scan = bytes.windows(2).rposition(|m| m == [0xFF, 0xDA]);
    match last_scan {
        Some(i) => bytes[i..].windows(2).any(|m| m == [0xFF, 0xD9]),
        None => false,
    }
}

/// Encode a 16-bit grayscale TIFF with ImageJ calibration (used by `synth`).
pub fn encode_tiff16(w: u32, h: u32, data: &[u16], um_per_px: f64) -> Result<Vec<u8>> {
    use tiff::encoder::{colortype, Rational, TiffEncoder};
    use tiff::tags::{ResolutionUnit, Tag};
    let err = |e: tiff::TiffError| Error::Usage(format!("cannot encode TIFF: {e}"));
    let mut buf = Cursor::new(Vec::new());
    {
        let mut enc = TiffEncoder::new(&mut buf).map_err(err)?;
        let mut im = enc.new_image::<colortype::Gray16>(w, h).map_err(err)?;
        let desc = format!("ImageJ=1.54f\nunit=micron\nspacing={um_per_px}\n");
        im.encoder().write_tag(Tag::ImageDescription, desc.as_str()).map_err(err)?;
        // Pixels per micrometre as a rational with a fixed denominator keeps
        // the calibration exact to 1e-6 relative.
        let den = 1_000_000u32;
        let n = ((1.0 / um_per_px) * den as f64).round().max(1.0) as u32;
        im.resolution(ResolutionUnit::None, Rational { n, d: den });
        im.write_data(data).map_err(err)?;
    }
    Ok(buf.into_inner())
}

/// Decode an instance-label image (8/16-bit grayscale PNG or TIFF; each
/// non-zero value one instance) into labels and width.
pub fn decode_labels(path: &Path, bytes: &[u8]) -> Result<(Vec<u32>, usize)> {
    let img = image::load_from_memory(bytes)
        .map_err(|e| img_err(path, format!("cannot decode label image: {}", crate::io::one_line(&e.to_string()))))?;
    let (w, h) = (img.width(), img.height());
    check_dims(path, w, h)?;
    let l = img.into_luma16();
    Ok((l.into_raw().into_iter().map(u32::from).collect(), w as usize))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ome_size_and_units() {
        let d = r#"<?xml version="1.0"?><OME><Image><Pixels PhysicalSizeX="0.65" PhysicalSizeXUnit="µm"/></Image></OME>"#;
        assert_eq!(ome_physical_size_x(d), Some(0.65));
        let d = r#"<OME><Pixels PhysicalSizeX="650" PhysicalSizeXUnit="nm"/></OME>"#;
        assert!((ome_physical_size_x(d).unwrap() - 0.65).abs() < 1e-12);
        assert_eq!(ome_physical_size_x("ImageJ=1.5\nunit=micron"), None);
    }

    #[test]
    fn tiff_roundtrip_keeps_calibration() {
        let data: Vec<u16> = (0..12u16).map(|v| v * 1000).collect();
        let bytes = encode_tiff16(4, 3, &data, 0.65).unwrap();
        let l = decode(Path::new("t.tif"), &bytes, Channel::Mean, 0).unwrap();
        assert_eq!((l.image.w, l.image.h, l.bit_depth), (4, 3, 16));
        let (px, src) = l.pixel_size.unwrap();
        assert!((px - 0.65).abs() < 1e-5, "{px}");
        assert_eq!(src, "tiff-imagej");
        assert!((l.image.at(3, 2) - 11000.0 / 65535.0).abs() < 1e-6);
    }

    /// The photometric patch finds tag 262 in classic TIFFs of both byte
    /// orders and in BigTIFF, on the page asked for, and gives up on a
    /// directory that runs past the file.
    #[test]
    fn black_is_zero_copy_patches_the_photometric_tag() {
        // Classic: header (8), then IFDs of [other tag, 262] with a next pointer.
        let classic = |le: bool| {
            let (u16b, u32b): (fn(u16) -> [u8; 2], fn(u32) -> [u8; 4]) =
                if le { (u16::to_le_bytes, u32::to_le_bytes) } else { (u16::to_be_bytes, u32::to_be_bytes) };
            let mut b = if le { b"II".to_vec() } else { b"MM".to_vec() };
            b.extend_from_slice(&u16b(42));
            b.extend_from_slice(&u32b(8));
            for page in 0..2u32 {
                let next = if page == 0 { 8 + 30 } else { 0 };
                b.extend_from_slice(&u16b(2));
                for (tag, v) in [(256u16, 7u16), (262, 3)] {
                    b.extend_from_slice(&u16b(tag));
                    b.extend_from_slice(&u16b(3));
                    b.extend_from_slice(&u32b(1));
                    b.extend_from_slice(&u16b(v));
                    b.extend_from_slice(&[0, 0]);
                }
                b.extend_from_slice(&u32b(next));
            }
            b
        };
        for le in [true, false] {
            let b = classic(le);
            for page in 0..2usize {
                let out = black_is_zero_copy(&b, page).unwrap();
                let at = 8 + 30 * page + 2 + 12 + 8;
                let v = if le { u16::from_le_bytes([out[at], out[at + 1]]) } else { u16::from_be_bytes([out[at], out[at + 1]]) };
                assert_eq!(v, 1, "page {page}, little-endian {le}");
                let changed = b.iter().zip(&out).filter(|(x, y)| x != y).count();
                assert_eq!(changed, 1);
            }
            assert!(black_is_zero_copy(&b, 2).is_none());
            assert!(black_is_zero_copy(&b[..30], 0).is_none());
        }
        // BigTIFF: header 16 bytes, 8-byte counts, 20-byte entries.
        let mut b = b"II".to_vec();
        b.extend_from_slice(&43u16.to_le_bytes());
        b.extend_from_slice(&8u16.to_le_bytes());
        b.extend_from_slice(&0u16.to_le_bytes());
        b.extend_from_slice(&16u64.to_le_bytes());
        b.extend_from_slice(&1u64.to_le_bytes());
        b.extend_from_slice(&262u16.to_le_bytes());
        b.extend_from_slice(&3u16.to_le_bytes());
        b.extend_from_slice(&1u64.to_le_bytes());
        b.extend_from_slice(&3u64.to_le_bytes());
        b.extend_from_slice(&0u64.to_le_bytes());
        let out = black_is_zero_copy(&b, 0).unwrap();
        assert_eq!(u16::from_le_bytes([out[16 + 8 + 12], out[16 + 8 + 13]]), 1);
    }

    #[test]
    fn garbage_and_truncation_are_errors() {
        let e = decode(Path::new("a.tif"), b"hello world", Channel::Mean, 0).unwrap_err().to_string();
        assert!(e.contains("a.tif") && e.contains("not a TIFF"), "{e}");
        let data = vec![7u16; 64 * 64];
        let bytes = encode_tiff16(64, 64, &data, 1.0).unwrap();
        let e = decode(Path::new("t.tif"), &bytes[..bytes.len() / 2], Channel::Mean, 0);
        assert!(e.is_err());
        let img = image::DynamicImage::ImageLuma8(image::GrayImage::from_fn(64, 64, |x, y| image::Luma([(x * 4 + y) as u8])));
        let mut jpg = Cursor::new(Vec::new());
        img.write_to(&mut jpg, image::ImageFormat::Jpeg).unwrap();
        let jpg = jpg.into_inner();
        assert!(decode(Path::new("j.jpg"), &jpg, Channel::Mean, 0).is_ok());
        let e = decode(Path::new("j.jpg"), &jpg[..jpg.len() - 40], Channel::Mean, 0).unwrap_err().to_string();
        assert!(e.contains("truncated JPEG"), "{e}");
    }
}
