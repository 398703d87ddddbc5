//! Small typed images and 16-bit PNG I/O.
//!
//! Images are row-major, top row first: pixel (x, y) is `data[y·width + x]`.
//! Depth images hold metres along the optical axis as `f32`, with `0.0`
//! meaning "no value" (never NaN). On disk depth is 16-bit grey PNG
//! (big-endian samples, as the PNG standard says) in units of `depth_scale`
//! metres (0.001 for sensor depth, 0.0001 for `gt/`), 0 = missing.

use crate::error::{GeometryError, Result};
use std::fs::File;
use std::io::{BufReader, BufWriter, Cursor, Write};
use std::path::Path;

/// A row-major image with pixels of type `T`.
#[derive(Clone, Debug, PartialEq)]
pub struct Image<T> {
    pub width: u32,
    pub height: u32,
    pub data: Vec<T>,
}

/// Depth in metres along the optical axis; 0 = missing.
pub type DepthImage = Image<f32>;
/// Per-pixel object / component id; 0 = none.
pub type MaskImage = Image<u16>;
/// 8-bit colour: a scene's images, the sheets' tiles.
pub type RgbImage = Image<[u8; 3]>;

impl RgbImage {
    /// From interleaved `[r, g, b]` bytes (a renderer's, a chart's); their length must be
    /// `3·width·height`.
    pub fn from_rgb_bytes(width: u32, height: u32, rgb: &[u8]) -> Result<Self> {
        let data = rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        Image::from_vec(width, height, data)
    }

    /// The interleaved bytes.
    pub fn rgb_bytes(&self) -> &[u8] {
        self.data.as_flattened()
    }
}

impl<T: Copy> Image<T> {
    /// An image filled with `value`.
    pub fn filled(width: u32, height: u32, value: T) -> Self {
        Image { width, height, data: vec![value; width as usize * height as usize] }
    }

    /// Wraps a buffer; its length must be `width·height`.
    pub fn from_vec(width: u32, height: u32, data: Vec<T>) -> Result<Self> {
        if data.len() != width as usize * height as usize {
            return Err(GeometryError::SizeMismatch(format!(
                "buffer of {} pixels for a {width}×{height} image",
                data.len()
            )));
        }
        Ok(Image { width, height, data })
    }

    #[inline]
    pub fn get(&self, x: u32, y: u32) -> T {
        self.data[y as usize * self.width as usize + x as usize]
    }

    #[inline]
    pub fn set(&mut self, x: u32, y: u32, v: T) {
        let w = self.width as usize;
        self.data[y as usize * w + x as usize] = v;
    }

    pub fn row(&self, y: u32) -> &[T] {
        let w = self.width as usize;
        &self.data[y as usize * w..(y as usize + 1) * w]
    }

    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Applies `f` to every pixel.
    pub fn map<U: Copy>(&self, f: impl Fn(T) -> U) -> Image<U> {
        Image {
            width: self.width,
            height: self.height,
            data: self.data.iter().map(|&v| f(v)).collect(),
        }
    }
}

impl<T: Copy + Default> Image<T> {
    /// An image filled with `T::default()`.
    pub fn new(width: u32, height: u32) -> Self {
        Image::filled(width, height, T::default())
    }
}

/// Quantises metric depth to integer units of `scale` metres. Missing (≤ 0 or
/// non-finite) and unrepresentable (> 65535 units) values become 0.
pub fn depth_to_u16(depth: &DepthImage, scale: f64) -> Image<u16> {
    depth.map(|d| {
        if !(d > 0.0) || !d.is_finite() {
            return 0;
        }
        let v = (d as f64 / scale).round();
        if v > 65535.0 { 0 } else { v as u16 }
    })
}

/// Converts integer depth in units of `scale` metres to metres (0 stays 0).
pub fn depth_from_u16(img: &Image<u16>, scale: f64) -> DepthImage {
    img.map(|v| (v as f64 * scale) as f32)
}

/// Encodes a 16-bit grey PNG in memory.
pub fn encode_png_u16(img: &Image<u16>) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    write_png_u16_to(&mut buf, img)?;
    Ok(buf)
}

fn write_png_u16_to<W: Write>(w: W, img: &Image<u16>) -> Result<()> {
    if img.data.len() != img.width as usize * img.height as usize {
        return Err(GeometryError::SizeMismatch("image buffer does not match its size".into()));
    }
    let mut enc = png::Encoder::new(w, img.width, img.height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    enc.set_compression(png::Compression::Fast);
    let mut writer = enc.write_header().map_err(|e| GeometryError::PngEncode(e.to_string()))?;
    let mut bytes = Vec::with_capacity(img.data.len() * 2);
    for v in &img.data {
        bytes.extend_from_slice(&v.to_be_bytes());
    }
    writer.write_image_data(&bytes).map_err(|e| GeometryError::PngEncode(e.to_string()))?;
    writer.finish().map_err(|e| GeometryError::PngEncode(e.to_string()))?;
    Ok(())
}

/// Decodes a grey PNG (16-bit, or 8-bit widened to u16) from memory.
pub fn decode_png_u16(bytes: &[u8]) -> Result<Image<u16>> {
    read_png_u16_from(Cursor::new(bytes))
}

fn read_png_u16_from<R: std::io::BufRead + std::io::Seek>(r: R) -> Result<Image<u16>> {
    let dec = png::Decoder::new(r);
    let mut reader = dec.read_info().map_err(|e| GeometryError::PngDecode(e.to_string()))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| GeometryError::PngDecode("image too large".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader.next_frame(&mut buf).map_err(|e| GeometryError::PngDecode(e.to_string()))?;
    if info.color_type != png::ColorType::Grayscale {
        return Err(GeometryError::PngDecode(format!(
            "expected grey PNG, got {:?}",
            info.color_type
        )));
    }
    let (w, h) = (info.width, info.height);
    let n = w as usize * h as usize;
    let data: Vec<u16> = match info.bit_depth {
        png::BitDepth::Sixteen => (0..h as usize)
            .flat_map(|y| {
                let row = &buf[y * info.line_size..y * info.line_size + 2 * w as usize];
                row.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]]))
            })
            .collect(),
        png::BitDepth::Eight => (0..h as usize)
            .flat_map(|y| {
                buf[y * info.line_size..y * info.line_size + w as usize].iter().map(|&b| b as u16)
            })
            .collect(),
        d => return Err(GeometryError::PngDecode(format!("unsupported bit depth {d:?}"))),
    };
    debug_assert_eq!(data.len(), n);
    Image::from_vec(w, h, data)
}

/// Writes a 16-bit grey PNG (masks, raw integer depth).
pub fn write_png_u16(path: impl AsRef<Path>, img: &Image<u16>) -> Result<()> {
    let f = File::create(path.as_ref())?;
    write_png_u16_to(BufWriter::new(f), img)
}

/// Reads a grey PNG (16-bit, or 8-bit widened) as u16.
pub fn read_png_u16(path: impl AsRef<Path>) -> Result<Image<u16>> {
    let f = File::open(path.as_ref())?;
    read_png_u16_from(BufReader::new(f))
}

/// Reads a 16-bit depth PNG in units of `scale` metres into metres.
pub fn read_depth_png(path: impl AsRef<Path>, scale: f64) -> Result<DepthImage> {
    Ok(depth_from_u16(&read_png_u16(path)?, scale))
}

/// Writes metric depth as a 16-bit PNG in units of `scale` metres (see [`depth_to_u16`]).
pub fn write_depth_png(path: impl AsRef<Path>, depth: &DepthImage, scale: f64) -> Result<()> {
    write_png_u16(path, &depth_to_u16(depth, scale))
}

/// Writes an id mask as a 16-bit grey PNG.
pub fn write_mask_png(path: impl AsRef<Path>, mask: &MaskImage) -> Result<()> {
    write_png_u16(path, mask)
}

/// Reads an id mask (16-bit or 8-bit grey PNG).
pub fn read_mask_png(path: impl AsRef<Path>) -> Result<MaskImage> {
    read_png_u16(path)
}
