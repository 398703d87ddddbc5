//! Plain image buffers exchanged with samplers (row-major, top row first,
//! pixel centres at integer coordinates, flat index `v · width + u`).

use anyhow::{Result, bail};
use tch::{Device, Kind, Tensor};

/// 8-bit RGB, interleaved `[r, g, b]` per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self> {
        if data.len() != width * height * 3 {
            bail!(
                "RGB image {width}×{height} needs {} bytes, got {}",
                width * height * 3,
                data.len()
            );
        }
        Ok(RgbImage { width, height, data })
    }

    /// A scene's colour image as `don_dataset` reads it (a PNG's pixels), flattened: the one
    /// conversion from geometry's image type into the network's.
    pub fn from_pixels(img: don_geometry::image::RgbImage) -> Result<Self> {
        RgbImage::new(img.width as usize, img.height as usize, img.data.into_flattened())
    }

    pub fn filled(width: usize, height: usize, rgb: [u8; 3]) -> Self {
        RgbImage {
            width,
            height,
            data: rgb.iter().copied().cycle().take(width * height * 3).collect(),
        }
    }

    pub fn pixel(&self, u: usize, v: usize) -> [u8; 3] {
        let i = 3 * (v * self.width + u);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// `[3, H, W]` float in `[0, 1]` on `device`.
    pub fn to_tensor(&self, device: Device) -> Tensor {
        Tensor::from_slice(&self.data)
            .to_device(device)
            .view([self.height as i64, self.width as i64, 3])
            .permute([2, 0, 1])
            .to_kind(Kind::Float)
            / 255.0
    }
}

/// Binary object mask (true = object).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    pub width: usize,
    pub height: usize,
    pub data: Vec<bool>,
}

impl Mask {
    pub fn new(width: usize, height: usize, data: Vec<bool>) -> Result<Self> {
        if data.len() != width * height {
            bail!("mask {width}×{height} needs {} values, got {}", width * height, data.len());
        }
        Ok(Mask { width, height, data })
    }

    pub fn get(&self, u: usize, v: usize) -> bool {
        self.data[v * self.width + u]
    }

    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&m| m).count()
    }
}
