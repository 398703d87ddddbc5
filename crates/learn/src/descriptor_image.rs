//! Descriptor images as PNG, and the training curves as a `don-chart` figure.
//!
//! A D = 3 descriptor image is shown as RGB with each channel stretched
//! linearly from its minimum to its maximum over the image (over the mask's
//! pixels only for the masked variant, whose off-mask pixels are black).

use std::path::Path;

use anyhow::{Context, Result, bail};
use don_chart::{Axis, Figure, Legend, PALETTE, Panel, Series};
use tch::{Kind, Tensor};

use don_geometry::image::{Image, RgbImage};

/// `desc`: `[3, H, W]`. Per-channel min–max normalisation over the image, or
/// over the pixels of `mask` when one is given (then off-mask pixels are 0).
pub fn descriptor_rgb(desc: &Tensor, mask: Option<&Image<bool>>) -> Result<RgbImage> {
    let s = desc.size();
    if s.len() != 3 || s[0] != 3 {
        bail!("descriptor_rgb needs a [3, H, W] descriptor image, got {s:?}");
    }
    let (h, w) = (s[1] as u32, s[2] as u32);
    if let Some(m) = mask
        && (m.width, m.height) != (w, h)
    {
        bail!("mask is {}×{}, descriptors {w}×{h}", m.width, m.height);
    }
    let flat =
        desc.detach().to_device(tch::Device::Cpu).to_kind(Kind::Float).contiguous().view([-1]);
    let values: Vec<f32> = Vec::<f32>::try_from(&flat).context("copying descriptors")?;
    let n = w as usize * h as usize;
    let use_px = |i: usize| mask.is_none_or(|m| m.data[i]);
    let mut out = vec![[0u8; 3]; n];
    for c in 0..3 {
        let ch = &values[c * n..(c + 1) * n];
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for (i, &x) in ch.iter().enumerate() {
            if use_px(i) {
                lo = lo.min(x);
                hi = hi.max(x);
            }
        }
        let span = if hi > lo { hi - lo } else { 1.0 };
        for (i, &x) in ch.iter().enumerate() {
            if use_px(i) {
                out[i][c] = (((x - lo) / span) * 255.0).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    Ok(Image::from_vec(w, h, out)?)
}

/// Writes an 8-bit RGB PNG.
pub fn write_png(path: &Path, image: &RgbImage) -> Result<()> {
    don_chart::write_png(path, image.width, image.height, image.data.as_flattened())
}

/// Centered moving average over `window` values (non-finite values skipped).
pub fn smooth(values: &[f64], window: usize) -> Vec<f64> {
    let half = window / 2;
    (0..values.len())
        .map(|i| {
            let (a, b) = (i.saturating_sub(half), (i + half + 1).min(values.len()));
            let good: Vec<f64> = values[a..b].iter().copied().filter(|v| v.is_finite()).collect();
            if good.is_empty() { f64::NAN } else { good.iter().sum::<f64>() / good.len() as f64 }
        })
        .collect()
}

/// The training curves of a run, each smoothed over `window` steps, in
/// three panels with their own axes: the losses (log scale), the
/// hard-negative rate (a fraction) and the learning rate.
pub fn training_curves(records: &[crate::train::StepRecord], window: usize) -> Figure {
    let col = |f: fn(&crate::train::StepRecord) -> f64| -> Vec<(f64, f64)> {
        let v = smooth(&records.iter().map(f).collect::<Vec<_>>(), window.max(1));
        records.iter().zip(v).map(|(r, y)| (r.step as f64, y)).collect()
    };
    let last = records.last().map_or(1.0, |r| (r.step as f64).max(1.0));
    let step = || Axis::linear("step", (0.0, last));
    let (loss, m, nm) = (col(|r| r.loss), col(|r| r.match_loss), col(|r| r.non_match_loss));
    let losses = don_chart::log_range(loss.iter().chain(&m).chain(&nm).map(|p| p.1));
    let lr = col(|r| r.learning_rate);
    let lr_range = don_chart::padded_range(lr.iter().map(|p| p.1).chain([0.0]), 0.05);
    Figure::new(&format!("training curves (each smoothed over {} steps)", window.max(1)), 900, 900)
        .panel(
            Panel::new("losses", step(), Axis::log("loss (log scale)", losses))
                .with(Series::line("loss", PALETTE[6], loss))
                .with(Series::line("match loss", PALETTE[0], m))
                .with(Series::line("non-match loss", PALETTE[1], nm))
                .legend(Legend::UpperRight),
        )
        .panel(
            Panel::new(
                "hard negatives",
                step(),
                Axis::linear("rate (fraction of non-matches)", (0.0, 1.0)),
            )
            .with(Series::line("hard-negative rate", PALETTE[2], col(|r| r.hard_negative_rate)))
            .legend(Legend::UpperRight),
        )
        .panel(
            Panel::new("learning rate", step(), Axis::linear("learning rate (per step)", lr_range))
                .with(Series::line("learning rate", PALETTE[3], lr))
                .legend(Legend::UpperRight),
        )
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn descriptor_rgb_stretches_each_channel_and_masks() {
        // 1×3 image; channel 0 = [0, 1, 2], channel 1 = [5, 5, 5], channel 2 = [-1, 0, 3]
        let d =
            Tensor::from_slice(&[0f32, 1.0, 2.0, 5.0, 5.0, 5.0, -1.0, 0.0, 3.0]).view([3, 1, 3]);
        let im = descriptor_rgb(&d, None).unwrap();
        assert_eq!(im.data, vec![[0, 0, 0], [128, 0, 64], [255, 0, 255]]);
        let mask = Image::from_vec(3, 1, vec![false, true, true]).unwrap();
        let im = descriptor_rgb(&d, Some(&mask)).unwrap();
        // Over pixels 1, 2 only: ch0 [1, 2] → 0, 255; ch2 [0, 3] → 0, 255.
        assert_eq!(im.data, vec![[0, 0, 0], [0, 0, 0], [255, 0, 255]]);
        assert!(
            descriptor_rgb(&Tensor::zeros([2, 1, 3], (Kind::Float, Device::Cpu)), None).is_err()
        );
    }

    #[test]
    fn smoothing_skips_gaps_and_shrinks_at_the_ends() {
        assert_eq!(smooth(&[1.0, 2.0, 3.0, f64::NAN, 5.0], 3), vec![1.5, 2.0, 2.5, 4.0, 5.0]);
    }
}
