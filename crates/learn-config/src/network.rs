//! The network's shape and input normalisation (`don_learn::network` builds
//! it; its module doc says what each backbone is).

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

/// Mean of the authors' dataset, per RGB channel, for inputs in `[0, 1]`.
pub const AUTHORS_MEAN: [f64; 3] = [0.557, 0.374, 0.370];
/// Standard deviation of the authors' dataset, per RGB channel.
pub const AUTHORS_STD: [f64; 3] = [0.243, 0.299, 0.319];

/// Which backbone computes the features before the 1×1 head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Backbone {
    /// ResNet-34 (BasicBlock ×[3, 4, 6, 3]), the paper's network.
    Resnet34,
    /// ResNet-18 (BasicBlock ×[2, 2, 2, 2]): the lighter backbone, same names.
    Resnet18,
    /// A small FCN for tests and quick CPU runs: a 3×3 stem of `width`
    /// channels, three stride-2 3×3 conv+BN+ReLU stages (width, 2·width,
    /// 4·width), then two dilated (2, 4) 3×3 conv+BN+ReLU layers at 4·width.
    /// Output stride 8. Has no torchvision counterpart.
    SmallFcn { width: i64 },
    /// A small U-Net of ResNet basic blocks, for training from scratch on a
    /// CPU: a stride-2 3×3 stem of `width` channels, an encoder of one basic
    /// block per level at strides 2, 4, 8, 16 (width, 2·, 4·, 8·width), and
    /// a decoder that upsamples each level bilinearly, adds the encoder's
    /// features of the same stride (through a 1×1 projection) and refines
    /// with a 3×3 conv+BN+ReLU, back to stride 2. The deep levels give a
    /// receptive field larger than the object; the skips keep the detail
    /// that stride 8 plus bilinear upsampling blurs. Output stride 2.
    /// `context`: a context module at stride 16 (see [`ContextModule`]).
    UNet {
        width: i64,
        /// Left out of config.json when off, so models from before it read as they were written.
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        context: bool,
    },
}

impl Backbone {
    /// The network of a declared backbone; `width` is the first stage's
    /// channels of the small FCN and the U-Net (the ResNets' are fixed).
    pub fn declared(backbone: don_vocab::Backbone, width: i64) -> Backbone {
        match backbone {
            don_vocab::Backbone::Resnet34 => Backbone::Resnet34,
            don_vocab::Backbone::Resnet18 => Backbone::Resnet18,
            don_vocab::Backbone::Small => Backbone::SmallFcn { width },
            don_vocab::Backbone::Unet => Backbone::UNet { width, context: false },
            don_vocab::Backbone::UnetContext => Backbone::UNet { width, context: true },
        }
    }
}

/// Everything that fixes the network's shape and its input normalisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NetworkConfig {
    pub backbone: Backbone,
    /// Descriptor dimension D (the paper: 3).
    pub descriptor_dim: i64,
    /// 8, 16 or 32 for ResNets (8 = the paper's); SmallFcn is always 8,
    /// UNet always 2.
    pub output_stride: i64,
    /// Per-channel mean and std subtracted/divided from inputs in `[0, 1]`.
    pub mean: [f64; 3],
    pub std: [f64; 3],
    /// The backbone sees the image resized by this factor (bilinear; 0.5
    /// averages 2×2 blocks); the descriptors are upsampled back to the
    /// input's size, so callers never see the difference. 1: full size.
    /// (Left out of config.json at 1, so configurations from before it
    /// existed read and write the same.)
    #[serde(default = "full_scale", skip_serializing_if = "is_full_scale")]
    pub input_scale: f64,
}

fn full_scale() -> f64 {
    1.0
}

fn is_full_scale(s: &f64) -> bool {
    *s == 1.0
}

impl NetworkConfig {
    /// The paper's network with its D of 3.
    pub const PAPER: NetworkConfig = NetworkConfig::paper(3);

    /// The paper's network: ResNet-34, stride 8, the authors' normalisation.
    pub const fn paper(descriptor_dim: i64) -> Self {
        NetworkConfig {
            backbone: Backbone::Resnet34,
            descriptor_dim,
            output_stride: 8,
            mean: AUTHORS_MEAN,
            std: AUTHORS_STD,
            input_scale: 1.0,
        }
    }

    pub fn with_backbone(mut self, backbone: Backbone) -> Self {
        self.backbone = backbone;
        self
    }

    pub fn validate(&self) -> Result<()> {
        if self.descriptor_dim < 1 {
            bail!("descriptor_dim must be at least 1, got {}", self.descriptor_dim);
        }
        match self.backbone {
            Backbone::SmallFcn { width } => {
                if width < 1 {
                    bail!("SmallFcn width must be at least 1, got {width}");
                }
                if self.output_stride != 8 {
                    bail!("SmallFcn has output stride 8, got {}", self.output_stride);
                }
            }
            Backbone::UNet { width, .. } => {
                if width < 1 {
                    bail!("UNet width must be at least 1, got {width}");
                }
                if self.output_stride != 2 {
                    bail!("UNet has output stride 2, got {}", self.output_stride);
                }
            }
            Backbone::Resnet18 | Backbone::Resnet34 => {
                if ![8, 16, 32].contains(&self.output_stride) {
                    bail!("ResNet output_stride must be 8, 16 or 32, got {}", self.output_stride);
                }
            }
        }
        if !(self.input_scale > 0.0 && self.input_scale <= 1.0) {
            bail!("input_scale must be in (0, 1], got {}", self.input_scale);
        }
        if self.std.iter().any(|s| *s <= 0.0) {
            bail!("std must be positive, got {:?}", self.std);
        }
        Ok(())
    }
}
