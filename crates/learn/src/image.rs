//! The network's input from geometry's image type (row-major, top row
//! first, pixel centres at integer coordinates, flat index `v · width + u`).

use don_geometry::image::RgbImage;
use tch::{Device, Kind, Tensor};

/// `[3, H, W]` float in `[0, 1]` on `device`; here, not in don-geometry, because only don-learn
/// links libtorch.
pub fn to_tensor(image: &RgbImage, device: Device) -> Tensor {
    Tensor::from_slice(image.data.as_flattened())
        .to_device(device)
        .view([image.height as i64, image.width as i64, 3])
        .permute([2, 0, 1])
        .to_kind(Kind::Float)
        / 255.0
}
