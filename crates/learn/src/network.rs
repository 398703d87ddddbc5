//! The Dense Object Net: a fully-convolutional network mapping an RGB image
//! `[N, 3, H, W]` (values in `[0, 1]`) to a descriptor image `[N, D, H, W]`.
//!
//! ResNet backbones follow torchvision's layout and parameter names exactly
//! (`conv1.weight`, `bn1.running_mean`, `layer1.0.conv1.weight`,
//! `layer2.0.downsample.0.weight`, …) so an ImageNet checkpoint exported from
//! torchvision to safetensors loads by name. Output stride 8 is reached as
//! torchvision's `replace_stride_with_dilation = [False, True, True]` does it:
//! layer3 and layer4 keep stride 1 and their 3×3 convolutions are dilated
//! (the first block of a dilated layer uses the dilation before that layer,
//! the remaining blocks the new one; the 1×1 downsample convolutions are not
//! dilated). The head is a 1×1 convolution to D channels named `head`
//! (torchvision's `fc` is the ImageNet classifier and is not used), followed
//! by bilinear upsampling to the input size with `align_corners = true` (as
//! the authors' `upsample_bilinear`). The output is not normalised.

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use tch::nn::{self, ModuleT};
use tch::{Device, Kind, Tensor};

pub use don_vocab::Precision;

pub use don_learn_config::network::{AUTHORS_MEAN, AUTHORS_STD, Backbone, NetworkConfig};

/// torchvision's convolution initialisation: Kaiming normal, fan-out, ReLU.
const CONV_INIT: nn::Init = nn::Init::Kaiming {
    dist: nn::init::NormalOrUniform::Normal,
    fan: nn::init::FanInOut::FanOut,
    non_linearity: nn::init::NonLinearity::ReLU,
};

fn conv(p: nn::Path, i: i64, o: i64, k: i64, stride: i64, dilation: i64, bias: bool) -> Conv {
    let padding = dilation * (k - 1) / 2;
    let layer = nn::conv2d(
        p,
        i,
        o,
        k,
        nn::ConvConfig {
            stride,
            padding,
            dilation,
            bias,
            ws_init: CONV_INIT,
            ..Default::default()
        },
    );
    Conv { layer, stride, padding, dilation }
}

/// A 2-D convolution that computes in its input's dtype (its float32
/// weights cast on the way, so their gradients stay float32: mixed
/// precision is decided once, by the dtype [`DenseObjectNet::forward_t`]
/// hands the backbone) and counts its FLOPs while a [`count_flops`] is open.
#[derive(Debug)]
struct Conv {
    layer: nn::Conv2D,
    stride: i64,
    padding: i64,
    dilation: i64,
}

impl Conv {
    fn forward(&self, xs: &Tensor) -> Tensor {
        let kind = xs.kind();
        let cast = |t: &Tensor| if t.kind() == kind { t.shallow_clone() } else { t.to_kind(kind) };
        let ws = cast(&self.layer.ws);
        let bs = self.layer.bs.as_ref().map(cast);
        let ys =
            xs.conv2d(&ws, bs.as_ref(), [self.stride; 2], [self.padding; 2], [self.dilation; 2], 1);
        FLOPS.with(|f| {
            if let Some(mut c) = f.get() {
                // 2 FLOPs per multiply-add: N·C_out·H_out·W_out outputs, each C_in·k·k of them.
                let (w, y) = (self.layer.ws.size(), ys.size());
                let forward =
                    2.0 * (y[0] * y[1] * y[2] * y[3]) as f64 * (w[1] * w[2] * w[3]) as f64;
                c.forward += forward;
                // Backward: the weight's gradient costs what the forward did, and
                // the input's gradient as much again, unless nothing upstream
                // needs it (the first layer's input is the image).
                c.backward += if xs.requires_grad() { 2.0 * forward } else { forward };
                f.set(Some(c));
            }
        });
        ys
    }
}

/// Floating-point operations of the convolutions (every layer of these
/// networks that multiplies; batch norm, ReLU, additions and bilinear
/// resizing are a few operations per element and are left out).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Flops {
    pub forward: f64,
    /// The backward pass of the same forward, when it is trained.
    pub backward: f64,
}

thread_local! {
    static FLOPS: std::cell::Cell<Option<Flops>> = const { std::cell::Cell::new(None) };
}

/// Runs `f` and returns the FLOPs its convolutions did on this thread,
/// counted from each layer's weight and output shapes as they ran.
pub fn count_flops<T>(f: impl FnOnce() -> T) -> (T, Flops) {
    let outer = FLOPS.with(|c| c.replace(Some(Flops::default())));
    let out = f();
    let counted = FLOPS.with(|c| c.replace(outer)).unwrap_or_default();
    (out, counted)
}

/// The libtorch dtype of a [`Precision`]: what the backbone computes in.
/// Weights, their gradients, Adam's moments, the descriptors handed back
/// and the loss stay float32.
pub fn compute_kind(precision: Precision) -> Kind {
    match precision {
        Precision::Float32 => Kind::Float,
        Precision::Bf16 => Kind::BFloat16,
    }
}

fn bn(p: nn::Path, c: i64) -> nn::BatchNorm {
    nn::batch_norm2d(p, c, Default::default())
}

#[derive(Debug)]
struct BasicBlock {
    conv1: Conv,
    bn1: nn::BatchNorm,
    conv2: Conv,
    bn2: nn::BatchNorm,
    downsample: Option<(Conv, nn::BatchNorm)>,
}

impl BasicBlock {
    fn new(p: nn::Path, inplanes: i64, planes: i64, stride: i64, dilation: i64) -> Self {
        let downsample = (stride != 1 || inplanes != planes).then(|| {
            let d = p.sub("downsample");
            (conv(d.sub("0"), inplanes, planes, 1, stride, 1, false), bn(d.sub("1"), planes))
        });
        BasicBlock {
            conv1: conv(p.sub("conv1"), inplanes, planes, 3, stride, dilation, false),
            bn1: bn(p.sub("bn1"), planes),
            conv2: conv(p.sub("conv2"), planes, planes, 3, 1, dilation, false),
            bn2: bn(p.sub("bn2"), planes),
            downsample,
        }
    }
}

impl ModuleT for BasicBlock {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let ys = self.conv1.forward(xs).apply_t(&self.bn1, train).relu();
        let ys = self.conv2.forward(&ys).apply_t(&self.bn2, train);
        let identity = match &self.downsample {
            Some((c, b)) => c.forward(xs).apply_t(b, train),
            None => xs.shallow_clone(),
        };
        (ys + identity).relu()
    }
}

#[derive(Debug)]
struct ResNet {
    conv1: Conv,
    bn1: nn::BatchNorm,
    layers: Vec<Vec<BasicBlock>>,
}

impl ResNet {
    fn new(p: &nn::Path, blocks: [usize; 4], output_stride: i64) -> Self {
        // Which of layer2..layer4 replace their stride by a dilation.
        let dilate = match output_stride {
            8 => [false, true, true],
            16 => [false, false, true],
            _ => [false, false, false],
        };
        let mut inplanes = 64;
        let mut dilation = 1;
        let mut layers = Vec::new();
        for (li, (&n, planes)) in blocks.iter().zip([64i64, 128, 256, 512]).enumerate() {
            let lp = p.sub(format!("layer{}", li + 1));
            let mut stride = if li == 0 { 1 } else { 2 };
            let previous_dilation = dilation;
            if li > 0 && dilate[li - 1] {
                dilation *= stride;
                stride = 1;
            }
            let mut layer =
                vec![BasicBlock::new(lp.sub("0"), inplanes, planes, stride, previous_dilation)];
            inplanes = planes;
            for bi in 1..n {
                layer.push(BasicBlock::new(lp.sub(bi), inplanes, planes, 1, dilation));
            }
            layers.push(layer);
        }
        ResNet {
            conv1: conv(p.sub("conv1"), 3, 64, 7, 2, 1, false),
            bn1: bn(p.sub("bn1"), 64),
            layers,
        }
    }
}

impl ModuleT for ResNet {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let mut ys = self.conv1.forward(xs).apply_t(&self.bn1, train).relu();
        ys = ys.max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        for layer in &self.layers {
            for block in layer {
                ys = block.forward_t(&ys, train);
            }
        }
        ys
    }
}

#[derive(Debug)]
struct SmallFcn {
    layers: Vec<(Conv, nn::BatchNorm)>,
}

impl SmallFcn {
    fn new(p: &nn::Path, width: i64) -> Self {
        // (in, out, stride, dilation)
        let spec = [
            (3, width, 1, 1),
            (width, width, 2, 1),
            (width, 2 * width, 2, 1),
            (2 * width, 4 * width, 2, 1),
            (4 * width, 4 * width, 1, 2),
            (4 * width, 4 * width, 1, 4),
        ];
        let layers = spec
            .iter()
            .enumerate()
            .map(|(i, &(c_in, c_out, s, d))| {
                let lp = p.sub("layers").sub(i);
                (conv(lp.sub("conv"), c_in, c_out, 3, s, d, false), bn(lp.sub("bn"), c_out))
            })
            .collect();
        SmallFcn { layers }
    }
}

impl ModuleT for SmallFcn {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let mut ys = xs.shallow_clone();
        for (c, b) in &self.layers {
            ys = c.forward(&ys).apply_t(b, train).relu();
        }
        ys
    }
}

#[derive(Debug)]
struct UNet {
    stem: (Conv, nn::BatchNorm),
    /// Strides 2, 4, 8, 16.
    encoder: Vec<BasicBlock>,
    context: Option<ContextModule>,
    /// For strides 8, 4, 2: the 1×1 projection of the coarser level to this
    /// level's channels, and the 3×3 refinement after adding the skip.
    decoder: Vec<(Conv, Conv, nn::BatchNorm)>,
}

impl UNet {
    fn new(p: &nn::Path, width: i64, context: bool) -> Self {
        let channels = [width, 2 * width, 4 * width, 8 * width];
        let stem = (
            conv(p.sub("stem").sub("conv"), 3, width, 3, 2, 1, false),
            bn(p.sub("stem").sub("bn"), width),
        );
        let mut inplanes = width;
        let encoder = channels
            .iter()
            .enumerate()
            .map(|(i, &c)| {
                let block = BasicBlock::new(
                    p.sub("encoder").sub(i),
                    inplanes,
                    c,
                    if i == 0 { 1 } else { 2 },
                    1,
                );
                inplanes = c;
                block
            })
            .collect();
        let decoder = (0..3)
            .rev()
            .map(|i| {
                let dp = p.sub("decoder").sub(i);
                (
                    conv(dp.sub("project"), channels[i + 1], channels[i], 1, 1, 1, false),
                    conv(dp.sub("refine"), channels[i], channels[i], 3, 1, 1, false),
                    bn(dp.sub("bn"), channels[i]),
                )
            })
            .collect();
        let context =
            context.then(|| ContextModule::new(&p.sub("context"), channels[3], 2 * width));
        UNet { stem, encoder, context, decoder }
    }
}

impl ModuleT for UNet {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let mut ys = self.stem.0.forward(xs).apply_t(&self.stem.1, train).relu();
        let mut skips = Vec::with_capacity(self.encoder.len());
        for block in &self.encoder {
            ys = block.forward_t(&ys, train);
            skips.push(ys.shallow_clone());
        }
        let mut ys = skips.pop().expect("four levels");
        if let Some(context) = &self.context {
            ys = context.forward_t(&ys, train);
        }
        for (project, refine, norm) in &self.decoder {
            let skip = skips.pop().expect("one skip per decoder level");
            let size = skip.size();
            let up =
                project.forward(&ys).upsample_bilinear2d([size[2], size[3]], false, None, None);
            ys = refine.forward(&(up + skip)).apply_t(norm, train).relu();
        }
        ys
    }
}

/// Why: a point in the middle of the caterpillar looks like every other
/// segment; only where it sits between the head and the tail tells it apart,
/// and the U-Net's deepest level (theoretical receptive field about 95 px of
/// its input, effectively much less) does not see both ends. Three 3×3
/// conv+BN+ReLU at dilations 1, 2 and 4 on the stride-16 map (about 320 px
/// more receptive field), between 1×1 projections down to `inner` channels
/// and back, added to the level's features: a few percent more compute.
#[derive(Debug)]
struct ContextModule {
    reduce: Conv,
    layers: Vec<(Conv, nn::BatchNorm)>,
    expand: Conv,
    expand_bn: nn::BatchNorm,
}

impl ContextModule {
    const DILATIONS: [i64; 3] = [1, 2, 4];

    fn new(p: &nn::Path, channels: i64, inner: i64) -> Self {
        let layers = Self::DILATIONS
            .iter()
            .enumerate()
            .map(|(i, &d)| {
                (
                    conv(p.sub("layers").sub(i).sub("conv"), inner, inner, 3, 1, d, false),
                    bn(p.sub("layers").sub(i).sub("bn"), inner),
                )
            })
            .collect();
        ContextModule {
            reduce: conv(p.sub("reduce"), channels, inner, 1, 1, 1, false),
            layers,
            expand: conv(p.sub("expand"), inner, channels, 1, 1, 1, false),
            expand_bn: bn(p.sub("expand_bn"), channels),
        }
    }
}

impl ModuleT for ContextModule {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let mut ys = self.reduce.forward(xs);
        for (c, b) in &self.layers {
            ys = c.forward(&ys).apply_t(b, train).relu();
        }
        (xs + self.expand.forward(&ys).apply_t(&self.expand_bn, train)).relu()
    }
}

#[derive(Debug)]
enum Features {
    ResNet(Box<ResNet>),
    Small(SmallFcn),
    UNet(Box<UNet>),
}

/// What [`DenseObjectNet::load_pretrained`] did, by torchvision name.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PretrainedReport {
    /// Network tensors whose values came from the file.
    pub loaded: Vec<String>,
    /// Network tensors the file lacks (kept at their random initialisation).
    pub missing: Vec<String>,
    /// File tensors with the right name but another shape (not loaded).
    pub shape_mismatch: Vec<String>,
    /// File tensors the network has no use for (e.g. `fc.weight`,
    /// `*.num_batches_tracked`).
    pub unused: Vec<String>,
}

/// The network and the variable store that owns its parameters.
pub struct DenseObjectNet {
    vs: nn::VarStore,
    config: NetworkConfig,
    features: Features,
    head: Conv,
    precision: Precision,
    channels_last: bool,
    mean: Tensor,
    std: Tensor,
}

impl std::fmt::Debug for DenseObjectNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DenseObjectNet").field("config", &self.config).finish_non_exhaustive()
    }
}

impl DenseObjectNet {
    /// Builds a randomly initialised network on `device` (initialisation
    /// draws from libtorch's global generator: call `tch::manual_seed` first
    /// for a reproducible start).
    pub fn new(config: &NetworkConfig, device: Device) -> Result<Self> {
        config.validate()?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let (features, channels) = match config.backbone {
            Backbone::Resnet34 => (
                Features::ResNet(Box::new(ResNet::new(&root, [3, 4, 6, 3], config.output_stride))),
                512,
            ),
            Backbone::Resnet18 => (
                Features::ResNet(Box::new(ResNet::new(&root, [2, 2, 2, 2], config.output_stride))),
                512,
            ),
            Backbone::SmallFcn { width } => {
                (Features::Small(SmallFcn::new(&root, width)), 4 * width)
            }
            Backbone::UNet { width, context } => {
                (Features::UNet(Box::new(UNet::new(&root, width, context))), width)
            }
        };
        let head = Conv {
            layer: nn::conv2d(
                root.sub("head"),
                channels,
                config.descriptor_dim,
                1,
                Default::default(),
            ),
            stride: 1,
            padding: 0,
            dilation: 1,
        };
        let mean = Tensor::from_slice(&config.mean)
            .to_kind(Kind::Float)
            .view([1, 3, 1, 1])
            .to_device(device);
        let std = Tensor::from_slice(&config.std)
            .to_kind(Kind::Float)
            .view([1, 3, 1, 1])
            .to_device(device);
        Ok(DenseObjectNet {
            vs,
            config: config.clone(),
            features,
            head,
            precision: Precision::Float32,
            channels_last: false,
            mean,
            std,
        })
    }

    pub fn config(&self) -> &NetworkConfig {
        &self.config
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// The dtype the backbone and head compute in from now on.
    pub fn set_precision(&mut self, precision: Precision) {
        self.precision = precision;
    }

    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Whether activations are laid out channels-last (NHWC) from now on;
    /// the same numbers up to rounding, often faster on a CPU.
    pub fn set_channels_last(&mut self, channels_last: bool) {
        self.channels_last = channels_last;
    }

    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    pub fn var_store_mut(&mut self) -> &mut nn::VarStore {
        &mut self.vs
    }

    /// `images`: `[N, 3, H, W]` float RGB in `[0, 1]`, any H and W.
    /// Returns `[N, D, H, W]` descriptors (batch-norm in training mode when
    /// `train`, running statistics otherwise).
    pub fn forward_t(&self, images: &Tensor, train: bool) -> Tensor {
        let (h, w) = (images.size()[2], images.size()[3]);
        let mut xs = (images - &self.mean) / &self.std;
        if self.config.input_scale != 1.0 {
            let scaled = |n: i64| ((n as f64 * self.config.input_scale).round() as i64).max(1);
            xs = xs.upsample_bilinear2d([scaled(h), scaled(w)], false, None, None);
        }
        if self.precision != Precision::Float32 {
            xs = xs.to_kind(compute_kind(self.precision));
        }
        if self.channels_last {
            // NHWC strides, which every later layer keeps: oneDNN's
            // convolutions then skip reordering each input and output.
            xs = xs.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2]);
        }
        let feats = match &self.features {
            Features::ResNet(r) => r.forward_t(&xs, train),
            Features::Small(s) => s.forward_t(&xs, train),
            Features::UNet(u) => u.forward_t(&xs, train),
        };
        let mut descriptors = self.head.forward(&feats);
        if descriptors.kind() != Kind::Float {
            descriptors = descriptors.to_kind(Kind::Float);
        }
        descriptors.upsample_bilinear2d([h, w], true, None, None)
    }

    /// Saves every variable (parameters and batch-norm statistics) to a
    /// `.safetensors` file (other extensions: libtorch's format).
    pub fn save(&self, path: &Path) -> Result<()> {
        self.vs.save(path).with_context(|| format!("saving weights to {}", path.display()))
    }

    /// Loads every variable from a file written by [`Self::save`] for the
    /// same configuration; fails if one is missing.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        self.vs.load(path).with_context(|| format!("loading weights from {}", path.display()))
    }

    /// Loads ImageNet-pretrained backbone weights from a local safetensors
    /// file with torchvision's names. Tensors are matched by name and shape;
    /// everything else keeps its initialisation and is listed in the report.
    pub fn load_pretrained(&mut self, path: &Path) -> Result<PretrainedReport> {
        let file: HashMap<String, Tensor> = Tensor::read_safetensors(path)
            .with_context(|| format!("reading pretrained weights {}", path.display()))?
            .into_iter()
            .collect();
        let vars = self.vs.variables();
        let mut report = PretrainedReport::default();
        tch::no_grad(|| -> Result<()> {
            for (name, mut var) in vars.iter().map(|(n, v)| (n.clone(), v.shallow_clone())) {
                match file.get(&name) {
                    None => report.missing.push(name),
                    Some(src) if src.size() != var.size() => report.shape_mismatch.push(name),
                    Some(src) => {
                        var.f_copy_(&src.to_kind(var.kind()).to_device(var.device()))
                            .with_context(|| format!("copying {name}"))?;
                        report.loaded.push(name);
                    }
                }
            }
            Ok(())
        })?;
        let known: BTreeSet<&String> = vars.keys().collect();
        report.unused = file.keys().filter(|k| !known.contains(k)).cloned().collect();
        report.loaded.sort();
        report.missing.sort();
        report.shape_mismatch.sort();
        report.unused.sort();
        Ok(report)
    }

    /// Number of scalar parameters (trainable variables only).
    pub fn num_parameters(&self) -> i64 {
        self.vs.trainable_variables().iter().map(|t| t.numel() as i64).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flops_are_counted_from_each_layers_shapes() {
        let _torch = crate::test_threads();
        let cfg = NetworkConfig::paper(3).with_backbone(Backbone::SmallFcn { width: 2 });
        let net = DenseObjectNet::new(&cfg, Device::Cpu).unwrap();
        let image = Tensor::rand([1, 3, 16, 16], (Kind::Float, Device::Cpu));
        let (_, f) = count_flops(|| net.forward_t(&image, true));
        // By hand, 2·C_out·H_out·W_out·C_in·9 per 3×3 layer (padding keeps
        // the size, stride 2 halves it), then the 1×1 head to 3 channels.
        let layers = [
            2.0 * (2.0 * 256.0) * (3.0 * 9.0), // 3 → 2, 16×16
            2.0 * (2.0 * 64.0) * (2.0 * 9.0),  // 2 → 2, stride 2: 8×8
            2.0 * (4.0 * 16.0) * (2.0 * 9.0),  // 2 → 4: 4×4
            2.0 * (8.0 * 4.0) * (4.0 * 9.0),   // 4 → 8: 2×2
            2.0 * (8.0 * 4.0) * (8.0 * 9.0),   // dilation 2
            2.0 * (8.0 * 4.0) * (8.0 * 9.0),   // dilation 4
            2.0 * (3.0 * 4.0) * 8.0,           // head
        ];
        let forward: f64 = layers.iter().sum();
        assert_eq!(f.forward, forward);
        // The image needs no gradient: the first layer's backward is its weight's only.
        assert_eq!(f.backward, 2.0 * (forward - layers[0]) + layers[0]);
        // Nothing is counted outside a count.
        let (_, again) = count_flops(|| ());
        assert_eq!(again, Flops::default());
    }

    #[test]
    fn bf16_and_channels_last_compute_the_same_descriptors_within_rounding() {
        let _torch = crate::test_threads();
        tch::manual_seed(5);
        let cfg = NetworkConfig::paper(3).with_backbone(Backbone::UNet { width: 8, context: true });
        let mut cfg = cfg;
        cfg.output_stride = 2;
        let mut net = DenseObjectNet::new(&cfg, Device::Cpu).unwrap();
        let image = Tensor::rand([2, 3, 48, 64], (Kind::Float, Device::Cpu));
        let reference = net.forward_t(&image, false);
        let scale = reference.abs().mean(Kind::Float).double_value(&[]);
        net.set_channels_last(true);
        let nhwc = net.forward_t(&image, false);
        assert!((&nhwc - &reference).abs().max().double_value(&[]) < 1e-4 * scale.max(1.0));
        net.set_channels_last(false);
        net.set_precision(Precision::Bf16);
        let bf16_eval = net.forward_t(&image, false);
        assert_eq!(bf16_eval.kind(), Kind::Float, "descriptors come back float32");
        // bfloat16 keeps 8 bits of mantissa (a relative step of 2^-8): through
        // some twenty layers, errors of a few parts in a thousand (measured 0.4%).
        let rel = (&bf16_eval - &reference).abs().mean(Kind::Float).double_value(&[]) / scale;
        assert!(rel < 0.02, "bf16 descriptors differ by {rel} of their size");
        let bf16 = net.forward_t(&image, true);
        // Gradients reach the float32 master weights.
        bf16.square().sum(Kind::Float).backward();
        for (name, t) in net.var_store().variables() {
            if t.requires_grad() {
                assert_eq!(t.kind(), Kind::Float, "{name}");
                assert!(
                    t.grad().defined() && t.grad().kind() == Kind::Float,
                    "{name}: no float32 gradient"
                );
            }
        }
    }

    fn small(d: i64) -> NetworkConfig {
        NetworkConfig::paper(d).with_backbone(Backbone::SmallFcn { width: 4 })
    }

    #[test]
    fn output_shape_matches_input_for_any_resolution() {
        let _torch = crate::test_threads();
        tch::manual_seed(0);
        let net = DenseObjectNet::new(&small(3), Device::Cpu).unwrap();
        for (h, w) in [(32, 32), (48, 64), (37, 51)] {
            let x = Tensor::rand([2, 3, h, w], (Kind::Float, Device::Cpu));
            let y = net.forward_t(&x, false);
            assert_eq!(y.size(), vec![2, 3, h, w]);
        }
    }

    /// Hand-computed receptive fields: the plain U-Net's deepest cell sees about 95 px of its
    /// input, so the far corner of a 128×128 image cannot feel a change at (0, 0); the context
    /// module adds 2·16·(1 + 2 + 4) = 224 px, so with it the far corner does.
    #[test]
    fn context_module_lets_the_far_corner_see_the_near_one() {
        let _torch = crate::test_threads();
        for (context, reaches) in [(false, false), (true, true)] {
            tch::manual_seed(0);
            let net = DenseObjectNet::new(
                &NetworkConfig {
                    output_stride: 2,
                    ..NetworkConfig::paper(3).with_backbone(Backbone::UNet { width: 4, context })
                },
                Device::Cpu,
            )
            .unwrap();
            let x = Tensor::rand([1, 3, 128, 128], (Kind::Float, Device::Cpu));
            let poked = x.copy();
            let _ = poked.narrow(2, 0, 2).narrow(3, 0, 2).fill_(5.0);
            let far = |t: &Tensor| net.forward_t(t, false).narrow(2, 120, 8).narrow(3, 120, 8);
            let change = (far(&x) - far(&poked)).abs().max().double_value(&[]);
            assert_eq!(
                change > 1e-6,
                reaches,
                "context {context}: the far corner changed by {change}"
            );
        }
    }

    #[test]
    fn old_unet_configs_read_without_a_context_module() {
        let old: Backbone = serde_json::from_str(r#"{"kind":"u_net","width":32}"#).unwrap();
        assert_eq!(old, Backbone::UNet { width: 32, context: false });
        assert_eq!(serde_json::to_string(&old).unwrap(), r#"{"kind":"u_net","width":32}"#);
    }

    #[test]
    fn resnet_names_follow_torchvision_and_stride_is_8() {
        let _torch = crate::test_threads();
        tch::manual_seed(0);
        let net = DenseObjectNet::new(
            &NetworkConfig::paper(3).with_backbone(Backbone::Resnet18),
            Device::Cpu,
        )
        .unwrap();
        let vars = net.var_store().variables();
        for name in [
            "conv1.weight",
            "bn1.weight",
            "bn1.bias",
            "bn1.running_mean",
            "bn1.running_var",
            "layer1.0.conv1.weight",
            "layer1.1.bn2.running_var",
            "layer2.0.downsample.0.weight",
            "layer2.0.downsample.1.running_mean",
            "layer4.1.conv2.weight",
            "head.weight",
            "head.bias",
        ] {
            assert!(vars.contains_key(name), "missing {name}");
        }
        assert_eq!(vars["layer3.0.conv1.weight"].size(), vec![256, 128, 3, 3]);
        // ResNet-18: 11.18M backbone parameters (torchvision, without fc) + head.
        assert_eq!(net.num_parameters(), 11_176_512 + 512 * 3 + 3);
        // Stride-8 feature map: 64×48 input gives 8×6 features.
        let feats = match &net.features {
            Features::ResNet(r) => {
                r.forward_t(&Tensor::zeros([1, 3, 48, 64], (Kind::Float, Device::Cpu)), false)
            }
            _ => unreachable!(),
        };
        assert_eq!(feats.size(), vec![1, 512, 6, 8]);
        // ResNet-34: torchvision's 21 797 672 parameters less fc (513 000).
        let r34 = DenseObjectNet::new(&NetworkConfig::paper(3), Device::Cpu).unwrap();
        assert_eq!(r34.num_parameters(), 21_284_672 + 512 * 3 + 3);
        assert!(r34.var_store().variables().contains_key("layer3.5.conv2.weight"));
    }

    #[test]
    fn save_then_load_into_fresh_network_gives_equal_outputs() {
        let _torch = crate::test_threads();
        let dir = std::env::temp_dir().join(format!("don-learn-net-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("w.safetensors");
        tch::manual_seed(1);
        let a = DenseObjectNet::new(&small(3), Device::Cpu).unwrap();
        // Give the batch-norm statistics non-default values.
        let x = Tensor::rand([2, 3, 32, 40], (Kind::Float, Device::Cpu));
        let _ = tch::no_grad(|| a.forward_t(&x, true));
        a.save(&path).unwrap();
        tch::manual_seed(2);
        let mut b = DenseObjectNet::new(&small(3), Device::Cpu).unwrap();
        let ya = a.forward_t(&x, false);
        assert!(ya.not_equal_tensor(&b.forward_t(&x, false)).any().int64_value(&[]) == 1);
        b.load(&path).unwrap();
        assert!(ya.equal(&b.forward_t(&x, false)));
        // The same file read as "pretrained" loads every tensor.
        let mut c = DenseObjectNet::new(&small(3), Device::Cpu).unwrap();
        let report = c.load_pretrained(&path).unwrap();
        assert!(
            report.missing.is_empty()
                && report.unused.is_empty()
                && report.shape_mismatch.is_empty()
        );
        assert_eq!(report.loaded.len(), c.var_store().variables().len());
        assert!(ya.equal(&c.forward_t(&x, false)));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn pretrained_file_with_torchvision_extras_reports_them() {
        let _torch = crate::test_threads();
        let dir = std::env::temp_dir().join(format!("don-learn-pre-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("imagenet.safetensors");
        tch::manual_seed(3);
        let src = DenseObjectNet::new(
            &NetworkConfig::paper(3).with_backbone(Backbone::Resnet18),
            Device::Cpu,
        )
        .unwrap();
        // A torchvision-like file: backbone tensors, fc classifier, a counter,
        // no head.
        let mut named: Vec<(String, Tensor)> = src
            .var_store()
            .variables()
            .into_iter()
            .filter(|(n, _)| !n.starts_with("head."))
            .collect();
        named.push(("fc.weight".into(), Tensor::zeros([1000, 512], (Kind::Float, Device::Cpu))));
        named.push(("fc.bias".into(), Tensor::zeros([1000], (Kind::Float, Device::Cpu))));
        named.push(("bn1.num_batches_tracked".into(), Tensor::from(0i64)));
        Tensor::write_safetensors(&named, &path).unwrap();
        let mut dst = DenseObjectNet::new(
            &NetworkConfig::paper(3).with_backbone(Backbone::Resnet18),
            Device::Cpu,
        )
        .unwrap();
        let report = dst.load_pretrained(&path).unwrap();
        assert_eq!(report.missing, vec!["head.bias".to_string(), "head.weight".to_string()]);
        assert_eq!(
            report.unused,
            vec!["bn1.num_batches_tracked".to_string(), "fc.bias".into(), "fc.weight".into()]
        );
        assert!(report.shape_mismatch.is_empty());
        assert_eq!(report.loaded.len(), named.len() - 3);
        let v = dst.var_store().variables();
        assert!(
            v["layer3.1.conv2.weight"].equal(&src.var_store().variables()["layer3.1.conv2.weight"])
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
