//! The image backbone: torchvision's ResNet (He et al. 2016, "Deep Residual Learning for Image
//! Recognition") with frozen batch norm, up to the last stage (`layer4`, stride 32), as DETR and
//! ACT use it. No pooling or classifier head. A trunk trained from scratch may instead carry a
//! trained group norm (Wu and He 2018) after every convolution, where the frozen batch norm is
//! the identity.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, PaddingConfig2d};
use burn::tensor::{Device, Tensor};

use super::config::ResNetConfig;
use crate::fused::relu;

/// Batch norm with fixed statistics and affine parameters (torchvision's `FrozenBatchNorm2d`):
/// `y = (x - running_mean) / sqrt(running_var + eps) * weight + bias`, none of them trained.
#[derive(Module, Debug)]
pub struct FrozenBatchNorm2d {
    /// Scale `[C]`.
    pub weight: Param<Tensor<1>>,
    /// Shift `[C]`.
    pub bias: Param<Tensor<1>>,
    /// Running mean `[C]`.
    pub running_mean: Param<Tensor<1>>,
    /// Running variance `[C]`.
    pub running_var: Param<Tensor<1>>,
    /// Added to the variance.
    pub eps: f64,
}

/// A frozen parameter: never given a gradient.
pub(crate) fn frozen<const D: usize>(t: Tensor<D>) -> Param<Tensor<D>> {
    Param::from_tensor(t).set_require_grad(false)
}

impl FrozenBatchNorm2d {
    /// The identity normalization (weight 1, bias 0, mean 0, var 1) for `channels`.
    pub fn new(channels: usize, eps: f64, device: &Device) -> Self {
        Self {
            weight: frozen(Tensor::ones([channels], device)),
            bias: frozen(Tensor::zeros([channels], device)),
            running_mean: frozen(Tensor::zeros([channels], device)),
            running_var: frozen(Tensor::ones([channels], device)),
            eps,
        }
    }

    /// The map as `x * scale + shift`, both `[C]`.
    pub fn scale_shift(&self) -> (Tensor<1>, Tensor<1>) {
        let scale = self.weight.val() * (self.running_var.val() + self.eps).sqrt().recip();
        let shift = self.bias.val() - self.running_mean.val() * scale.clone();
        (scale, shift)
    }
}

/// A convolution and the frozen batch norm after it, in one pass: the norm's scale applied to the
/// product's output and its shift as the bias (see [`crate::conv::conv2d_module`], which also
/// applies the norm to a convolution the op does not cover).
pub fn conv_bn(conv: &Conv2d, bn: &FrozenBatchNorm2d, x: Tensor<4>) -> Tensor<4> {
    crate::conv::conv2d_module(conv, x, Some(bn.scale_shift()))
}

/// A convolution and its normalization: the trained group norm where the trunk has one,
/// otherwise the frozen batch norm (see [`conv_bn`]).
fn conv_norm(conv: &Conv2d, bn: &FrozenBatchNorm2d, gn: Option<&GroupNorm>, x: Tensor<4>) -> Tensor<4> {
    match gn {
        Some(gn) => crate::fused::group_norm(gn, crate::conv::conv2d_module(conv, x, None)),
        None => conv_bn(conv, bn, x),
    }
}

/// The trained group norm of a `channels`-channel layer when the trunk has them (groups of
/// `group_channels`; one group when `channels` is not a multiple of it).
fn group_norm(channels: usize, group_channels: usize, eps: f64, device: &Device) -> Option<GroupNorm> {
    (group_channels > 0).then(|| {
        let groups = if channels % group_channels == 0 { channels / group_channels } else { 1 };
        GroupNormConfig::new(groups, channels).with_epsilon(eps).init(device)
    })
}

/// A 1x1 strided convolution and batch norm matching a block's input to its output.
#[derive(Module, Debug)]
pub struct Downsample {
    /// 1x1 convolution, no bias.
    pub conv: Conv2d,
    /// Its batch norm.
    pub bn: FrozenBatchNorm2d,
    /// The trained group norm used instead of `bn` in a group-norm trunk.
    pub gn: Option<GroupNorm>,
}

/// ResNet's BasicBlock: two 3x3 convolutions with a residual connection.
#[derive(Module, Debug)]
pub struct BasicBlock {
    /// First 3x3 convolution (carries the stride).
    pub conv1: Conv2d,
    /// Its batch norm.
    pub bn1: FrozenBatchNorm2d,
    /// Second 3x3 convolution.
    pub conv2: Conv2d,
    /// Its batch norm.
    pub bn2: FrozenBatchNorm2d,
    /// Projection of the shortcut where the shape changes.
    pub downsample: Option<Downsample>,
    /// The trained group norms used instead of `bn1` and `bn2` in a group-norm trunk.
    pub gn1: Option<GroupNorm>,
    /// See `gn1`.
    pub gn2: Option<GroupNorm>,
}

fn conv(c_in: usize, c_out: usize, kernel: usize, stride: usize, pad: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([c_in, c_out], [kernel, kernel])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .with_bias(false)
        .init(device)
}

impl BasicBlock {
    fn new(c_in: usize, c_out: usize, stride: usize, eps: f64, group_channels: usize, device: &Device) -> Self {
        let downsample = (stride != 1 || c_in != c_out).then(|| Downsample {
            conv: conv(c_in, c_out, 1, stride, 0, device),
            bn: FrozenBatchNorm2d::new(c_out, eps, device),
            gn: group_norm(c_out, group_channels, eps, device),
        });
        Self {
            conv1: conv(c_in, c_out, 3, stride, 1, device),
            bn1: FrozenBatchNorm2d::new(c_out, eps, device),
            conv2: conv(c_out, c_out, 3, 1, 1, device),
            bn2: FrozenBatchNorm2d::new(c_out, eps, device),
            downsample,
            gn1: group_norm(c_out, group_channels, eps, device),
            gn2: group_norm(c_out, group_channels, eps, device),
        }
    }

    /// Shapes: `[B, C_in, H, W] -> [B, C_out, H / stride, W / stride]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let shortcut = match &self.downsample {
            Some(d) => conv_norm(&d.conv, &d.bn, d.gn.as_ref(), x.clone()),
            None => x.clone(),
        };
        let y = relu(conv_norm(&self.conv1, &self.bn1, self.gn1.as_ref(), x));
        let y = conv_norm(&self.conv2, &self.bn2, self.gn2.as_ref(), y);
        relu(y + shortcut)
    }
}

/// One resolution of the ResNet: a sequence of blocks (torchvision's `layerN`).
#[derive(Module, Debug)]
pub struct Stage {
    /// Its blocks; the first one carries the stride.
    pub blocks: Vec<BasicBlock>,
}

/// The ResNet trunk: stem (7x7/2 conv, batch norm, ReLU, 3x3/2 max pool) and four stages.
#[derive(Module, Debug)]
pub struct ResNet {
    /// 7x7 stride-2 stem convolution, no bias.
    pub conv1: Conv2d,
    /// Its batch norm.
    pub bn1: FrozenBatchNorm2d,
    /// The trained group norm used instead of `bn1` in a group-norm trunk.
    pub gn1: Option<GroupNorm>,
    /// 3x3 stride-2 max pool, padding 1.
    pub maxpool: MaxPool2d,
    /// `layer1..layer4`.
    pub stages: Vec<Stage>,
}

impl ResNetConfig {
    /// A trunk with identity batch norms and burn's default convolution initialization.
    pub fn init(&self, device: &Device) -> ResNet {
        let mut c_in = self.stem_channels;
        let stages = (0..4)
            .map(|s| {
                let c_out = self.stage_channels[s];
                let stride = if s == 0 { 1 } else { 2 };
                let blocks = (0..self.blocks[s])
                    .map(|b| {
                        let (c, s) = if b == 0 { (c_in, stride) } else { (c_out, 1) };
                        BasicBlock::new(c, c_out, s, self.bn_eps, self.group_norm_channels, device)
                    })
                    .collect();
                c_in = c_out;
                Stage { blocks }
            })
            .collect();
        ResNet {
            conv1: conv(3, self.stem_channels, 7, 2, 3, device),
            bn1: FrozenBatchNorm2d::new(self.stem_channels, self.bn_eps, device),
            gn1: group_norm(self.stem_channels, self.group_norm_channels, self.bn_eps, device),
            maxpool: MaxPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(),
            stages,
        }
    }
}

impl ResNet {
    /// Shapes: images `[B, 3, H, W]` -> features `[B, C, ceil(H/32), ceil(W/32)]` (C = 512 for
    /// ResNet18).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = relu(conv_norm(&self.conv1, &self.bn1, self.gn1.as_ref(), x));
        let mut x = crate::pool::max_pool2d_module(&self.maxpool, x);
        for stage in &self.stages {
            for block in &stage.blocks {
                x = block.forward(x);
            }
        }
        x
    }
}
