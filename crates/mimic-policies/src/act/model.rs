//! ACT: "Learning Fine-Grained Bimanual Manipulation with Low-Cost Hardware" (Zhao, Kumar,
//! Levine, Finn; RSS 2023, arXiv 2304.13705), as LeRobot 0.4.4 implements it, so LeRobot's
//! weights load unchanged (see [`super::lerobot`]).
//!
//! A conditional VAE: in training, a transformer encoder reads `[cls, state, a_1..a_k]` and gives
//! the latent's mean and log variance; a sample of it, the robot state, an optional environment
//! state and ResNet features of every camera go through a DETR-style transformer encoder, and
//! a decoder with `k` learned queries predicts the chunk of `k` actions. At inference the latent
//! is zero. Defaults follow LeRobot: one decoder layer (the original code built 7 but used only
//! the first one's output), post-norm, ReLU.
//!
//! Tensors are batch first (`[B, L, D]`); PyTorch's code is sequence first, which changes
//! nothing numerically.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Dropout, DropoutConfig, Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::gelu;
use burn::tensor::{Bool, Device, Distribution, Tensor, TensorData};

use super::backbone::{ResNet, frozen};
use super::config::{ActConfig, Activation};
use crate::fused::relu;

/// Multi-head attention with separate query, key and value projections (PyTorch's
/// `nn.MultiheadAttention` stores them fused as `in_proj_weight`, q then k then v).
#[derive(Module, Debug)]
pub struct Attention {
    /// Query projection.
    pub query: Linear,
    /// Key projection.
    pub key: Linear,
    /// Value projection.
    pub value: Linear,
    /// Output projection.
    pub out: Linear,
    /// Dropout on the attention weights.
    pub dropout: Dropout,
    /// Heads.
    pub n_heads: usize,
}

fn xavier_linear(d_in: usize, d_out: usize, device: &Device) -> Linear {
    LinearConfig::new(d_in, d_out).with_initializer(Initializer::XavierUniform { gain: 1.0 }).init(device)
}

impl Attention {
    fn new(d: usize, n_heads: usize, dropout: f64, device: &Device) -> Self {
        Self {
            query: xavier_linear(d, d, device),
            key: xavier_linear(d, d, device),
            value: xavier_linear(d, d, device),
            out: xavier_linear(d, d, device),
            dropout: DropoutConfig::new(dropout).init(),
            n_heads,
        }
    }

    /// Scaled dot-product attention; `key_pad` marks keys to ignore (true = padding).
    ///
    /// Shapes: query `[B, Lq, D]`, key and value `[B, Lk, D]`, key_pad `[B, Lk]` -> `[B, Lq, D]`.
    pub fn forward(&self, query: Tensor<3>, key: Tensor<3>, value: Tensor<3>, key_pad: Option<Tensor<2, Bool>>) -> Tensor<3> {
        let [b, lq, d] = query.dims();
        let lk = key.dims()[1];
        let h = self.n_heads;
        let q = crate::fused::linear(&self.query, query);
        let k = crate::fused::linear(&self.key, key);
        let v = crate::fused::linear(&self.value, value);
        let dropout = crate::nn::dropout_draw(&self.dropout, &[b, h, lq, lk], &q.device());
        let y = crate::attention::attention(q, k, v, h, self.score_scale(d), key_pad, dropout);
        crate::fused::linear(&self.out, y)
    }

    /// `x [B, L, D]` through the projection `proj`, split into heads: `[B, H, L, D/H]`.
    fn heads(&self, proj: &Linear, x: Tensor<3>) -> Tensor<4> {
        let [b, l, d] = x.dims();
        crate::fused::linear(proj, x).reshape([b, l, self.n_heads, d / self.n_heads]).swap_dims(1, 2)
    }

    /// The queries' scale, `1 / sqrt(D/H)`.
    fn score_scale(&self, d: usize) -> f64 {
        1.0 / ((d / self.n_heads) as f64).sqrt()
    }

    /// Self-attention whose queries and keys are the same for every batch element and whose
    /// values are one row repeated: what the first decoder layer sees, whose input is all
    /// zeros. The projections run once instead of once per element; only the dropout on the
    /// weights (in training) differs between elements. Equal to [`Self::forward`] with `qk`
    /// and `value_row` expanded to `[b, L, D]` (up to rounding).
    ///
    /// Shapes: qk `[1, L, D]`, value_row `[1, 1, D]` -> `[b, L, D]`.
    pub fn forward_batch_constant(&self, qk: Tensor<3>, value_row: Tensor<3>, b: usize) -> Tensor<3> {
        let [_, l, d] = qk.dims();
        let h = self.n_heads;
        let q = self.heads(&self.query, qk.clone()) * self.score_scale(d);
        let k = self.heads(&self.key, qk);
        let v = self.heads(&self.value, value_row); // [1, H, 1, D/H]
        let weights = crate::fused::softmax_last(q.matmul(k.swap_dims(2, 3))).expand([b, h, l, l]);
        // Every value row is `v`, so weights @ V is each weight row's sum times `v`.
        let mass = crate::nn::dropout(&self.dropout, weights).sum_dim(3); // [b, H, L, 1]
        let y = (mass * v).swap_dims(1, 2).reshape([b, l, d]);
        crate::fused::linear(&self.out, y)
    }
}

/// The position-wise feed-forward block `linear2(dropout(act(linear1(x))))`.
#[derive(Module, Debug)]
pub struct FeedForward {
    /// `D -> F`.
    pub linear1: Linear,
    /// `F -> D`.
    pub linear2: Linear,
    /// Dropout after the activation.
    pub dropout: Dropout,
    /// Use GELU instead of ReLU.
    pub gelu: bool,
}

impl FeedForward {
    fn new(c: &ActConfig, device: &Device) -> Self {
        Self {
            linear1: xavier_linear(c.dim_model, c.dim_feedforward, device),
            linear2: xavier_linear(c.dim_feedforward, c.dim_model, device),
            dropout: DropoutConfig::new(c.dropout).init(),
            gelu: c.activation == Activation::Gelu,
        }
    }

    /// Shapes: `[B, L, D] -> [B, L, D]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let h = crate::fused::linear(&self.linear1, x);
        let h = if self.gelu { gelu(h) } else { relu(h) };
        crate::fused::linear(&self.linear2, crate::nn::dropout(&self.dropout, h))
    }
}

/// The epsilon of every layer norm (PyTorch's default, as LeRobot uses it).
const LN_EPS: f64 = 1e-5;

fn layer_norm(d: usize, device: &Device) -> LayerNorm {
    LayerNormConfig::new(d).with_epsilon(LN_EPS).init(device)
}

fn dropout(p: f64) -> Dropout {
    DropoutConfig::new(p).init()
}

/// A transformer encoder layer, DETR style: the position embedding is added to the queries and
/// keys (not the values) of its self-attention.
#[derive(Module, Debug)]
pub struct EncoderLayer {
    /// Self-attention.
    pub self_attn: Attention,
    /// Feed-forward block.
    pub ff: FeedForward,
    /// Norm of the attention sublayer.
    pub norm1: LayerNorm,
    /// Norm of the feed-forward sublayer.
    pub norm2: LayerNorm,
    /// Dropout on the attention output.
    pub dropout1: Dropout,
    /// Dropout on the feed-forward output.
    pub dropout2: Dropout,
    /// Normalize before each sublayer instead of after.
    pub pre_norm: bool,
}

impl EncoderLayer {
    fn new(c: &ActConfig, device: &Device) -> Self {
        Self {
            self_attn: Attention::new(c.dim_model, c.n_heads, c.dropout, device),
            ff: FeedForward::new(c, device),
            norm1: layer_norm(c.dim_model, device),
            norm2: layer_norm(c.dim_model, device),
            dropout1: dropout(c.dropout),
            dropout2: dropout(c.dropout),
            pre_norm: c.pre_norm,
        }
    }

    /// Shapes: x and pos `[B, L, D]`, key_pad `[B, L]` -> `[B, L, D]`.
    pub fn forward(&self, x: Tensor<3>, pos: Tensor<3>, key_pad: Option<Tensor<2, Bool>>) -> Tensor<3> {
        let rows = x.dims()[1];
        self.forward_rows(x, pos, key_pad, rows)
    }

    /// The layer's output for the first `rows` tokens only: every token is still a key and a
    /// value of the attention, but only the first `rows` are queries and go through the
    /// feed-forward block (the rest of the output would be thrown away: the CVAE encoder's last
    /// layer reads only its cls token).
    ///
    /// Shapes: x and pos `[B, L, D]`, key_pad `[B, L]` -> `[B, rows, D]`.
    pub fn forward_rows(&self, x: Tensor<3>, pos: Tensor<3>, key_pad: Option<Tensor<2, Bool>>, rows: usize) -> Tensor<3> {
        let all = x.dims()[1];
        let first = |t: Tensor<3>| if rows == all { t } else { t.narrow(1, 0, rows) };
        let skip = first(x.clone());
        let x = if self.pre_norm { crate::fused::layer_norm(&self.norm1, x, LN_EPS) } else { x };
        let qk = x.clone() + pos;
        let x = skip + crate::nn::dropout(&self.dropout1, self.self_attn.forward(first(qk.clone()), qk, x, key_pad));
        let (skip, x) = if self.pre_norm {
            (x.clone(), crate::fused::layer_norm(&self.norm2, x, LN_EPS))
        } else {
            let x = crate::fused::layer_norm(&self.norm1, x, LN_EPS);
            (x.clone(), x)
        };
        let x = skip + crate::nn::dropout(&self.dropout2, self.ff.forward(x));
        if self.pre_norm { x } else { crate::fused::layer_norm(&self.norm2, x, LN_EPS) }
    }
}

/// A stack of encoder layers; with pre-norm, a final layer norm.
#[derive(Module, Debug)]
pub struct Encoder {
    /// The layers.
    pub layers: Vec<EncoderLayer>,
    /// Final norm (pre-norm only).
    pub norm: Option<LayerNorm>,
}

impl Encoder {
    fn new(c: &ActConfig, n_layers: usize, device: &Device) -> Self {
        Self {
            layers: (0..n_layers).map(|_| EncoderLayer::new(c, device)).collect(),
            norm: c.pre_norm.then(|| layer_norm(c.dim_model, device)),
        }
    }

    /// Shapes: x and pos `[B, L, D]`, key_pad `[B, L]` -> `[B, L, D]`.
    pub fn forward(&self, x: Tensor<3>, pos: Tensor<3>, key_pad: Option<Tensor<2, Bool>>) -> Tensor<3> {
        let rows = x.dims()[1];
        self.forward_rows(x, pos, key_pad, rows)
    }

    /// The output of the first `rows` tokens only (the last layer computes no other; see
    /// [`EncoderLayer::forward_rows`]).
    ///
    /// Shapes: x and pos `[B, L, D]`, key_pad `[B, L]` -> `[B, rows, D]`.
    pub fn forward_rows(&self, mut x: Tensor<3>, pos: Tensor<3>, key_pad: Option<Tensor<2, Bool>>, rows: usize) -> Tensor<3> {
        let all = x.dims()[1];
        for (i, layer) in self.layers.iter().enumerate() {
            let keep = if i + 1 == self.layers.len() { rows } else { all };
            x = layer.forward_rows(x, pos.clone(), key_pad.clone(), keep);
        }
        if self.layers.is_empty() && rows < all {
            x = x.narrow(1, 0, rows);
        }
        match &self.norm {
            Some(norm) => crate::fused::layer_norm(norm, x, LN_EPS),
            None => x,
        }
    }
}

/// A transformer decoder layer, DETR style: self-attention over the queries, cross-attention to
/// the encoder output, feed-forward; positions added to queries and keys of both attentions.
#[derive(Module, Debug)]
pub struct DecoderLayer {
    /// Self-attention over the action queries.
    pub self_attn: Attention,
    /// Cross-attention to the encoder output (LeRobot: `multihead_attn`).
    pub cross_attn: Attention,
    /// Feed-forward block.
    pub ff: FeedForward,
    /// Norm of the self-attention sublayer.
    pub norm1: LayerNorm,
    /// Norm of the cross-attention sublayer.
    pub norm2: LayerNorm,
    /// Norm of the feed-forward sublayer.
    pub norm3: LayerNorm,
    /// Dropout on the self-attention output.
    pub dropout1: Dropout,
    /// Dropout on the cross-attention output.
    pub dropout2: Dropout,
    /// Dropout on the feed-forward output.
    pub dropout3: Dropout,
    /// Normalize before each sublayer instead of after.
    pub pre_norm: bool,
}

impl DecoderLayer {
    fn new(c: &ActConfig, device: &Device) -> Self {
        Self {
            self_attn: Attention::new(c.dim_model, c.n_heads, c.dropout, device),
            cross_attn: Attention::new(c.dim_model, c.n_heads, c.dropout, device),
            ff: FeedForward::new(c, device),
            norm1: layer_norm(c.dim_model, device),
            norm2: layer_norm(c.dim_model, device),
            norm3: layer_norm(c.dim_model, device),
            dropout1: dropout(c.dropout),
            dropout2: dropout(c.dropout),
            dropout3: dropout(c.dropout),
            pre_norm: c.pre_norm,
        }
    }

    /// Shapes: x and pos `[B, K, D]`, memory and memory_pos `[B, L, D]` -> `[B, K, D]`.
    pub fn forward(&self, x: Tensor<3>, pos: Tensor<3>, memory: Tensor<3>, memory_pos: Tensor<3>) -> Tensor<3> {
        let skip = x.clone();
        let x = if self.pre_norm { crate::fused::layer_norm(&self.norm1, x, LN_EPS) } else { x };
        let qk = x.clone() + pos.clone();
        let x = skip + crate::nn::dropout(&self.dropout1, self.self_attn.forward(qk.clone(), qk, x, None));
        self.after_self_attention(x, pos, memory, memory_pos)
    }

    /// [`Self::forward`] of an all-zero `x` (the first layer's input): the self-attention's
    /// queries, keys and values are then the same for every element and are computed once
    /// ([`Attention::forward_batch_constant`]).
    ///
    /// Shapes: pos `[1, K, D]`, memory and memory_pos `[B, L, D]` -> `[B, K, D]`.
    pub fn forward_zeros(&self, pos: Tensor<3>, memory: Tensor<3>, memory_pos: Tensor<3>) -> Tensor<3> {
        let [b, _, _] = memory.dims();
        let [_, k, d] = pos.dims();
        let zero = Tensor::zeros([1, 1, d], &pos.device());
        let x = if self.pre_norm { crate::fused::layer_norm(&self.norm1, zero, LN_EPS) } else { zero };
        let qk = pos.clone() + x.clone().expand([1, k, d]);
        let x = crate::nn::dropout(&self.dropout1, self.self_attn.forward_batch_constant(qk, x, b));
        self.after_self_attention(x, pos.expand([b, k, d]), memory, memory_pos)
    }

    /// The layer from the self-attention's residual sum `x` on: cross-attention and
    /// feed-forward.
    fn after_self_attention(&self, x: Tensor<3>, pos: Tensor<3>, memory: Tensor<3>, memory_pos: Tensor<3>) -> Tensor<3> {
        let (skip, x) = if self.pre_norm {
            (x.clone(), crate::fused::layer_norm(&self.norm2, x, LN_EPS))
        } else {
            let x = crate::fused::layer_norm(&self.norm1, x, LN_EPS);
            (x.clone(), x)
        };
        let attended = self.cross_attn.forward(x + pos, memory.clone() + memory_pos, memory, None);
        let x = skip + crate::nn::dropout(&self.dropout2, attended);
        let (skip, x) = if self.pre_norm {
            (x.clone(), crate::fused::layer_norm(&self.norm3, x, LN_EPS))
        } else {
            let x = crate::fused::layer_norm(&self.norm2, x, LN_EPS);
            (x.clone(), x)
        };
        let x = skip + crate::nn::dropout(&self.dropout3, self.ff.forward(x));
        if self.pre_norm { x } else { crate::fused::layer_norm(&self.norm3, x, LN_EPS) }
    }
}

/// A stack of decoder layers and a final layer norm.
#[derive(Module, Debug)]
pub struct Decoder {
    /// The layers.
    pub layers: Vec<DecoderLayer>,
    /// Final norm (always present, as in LeRobot).
    pub norm: LayerNorm,
}

impl Decoder {
    /// Shapes: x and pos `[B, K, D]`, memory and memory_pos `[B, L, D]` -> `[B, K, D]`.
    pub fn forward(&self, mut x: Tensor<3>, pos: Tensor<3>, memory: Tensor<3>, memory_pos: Tensor<3>) -> Tensor<3> {
        for layer in &self.layers {
            x = layer.forward(x, pos.clone(), memory.clone(), memory_pos.clone());
        }
        crate::fused::layer_norm(&self.norm, x, LN_EPS)
    }

    /// [`Self::forward`] of an all-zero input (ACT's: the queries carry only their positions),
    /// the first layer through [`DecoderLayer::forward_zeros`].
    ///
    /// Shapes: pos `[1, K, D]`, memory and memory_pos `[B, L, D]` -> `[B, K, D]`.
    pub fn forward_zeros(&self, pos: Tensor<3>, memory: Tensor<3>, memory_pos: Tensor<3>) -> Tensor<3> {
        let [b, _, _] = memory.dims();
        let [_, k, d] = pos.dims();
        let Some((first, rest)) = self.layers.split_first() else {
            return crate::fused::layer_norm(&self.norm, Tensor::zeros([b, k, d], &pos.device()), LN_EPS);
        };
        let mut x = first.forward_zeros(pos.clone(), memory.clone(), memory_pos.clone());
        let pos = pos.expand([b, k, d]);
        for layer in rest {
            x = layer.forward(x, pos.clone(), memory.clone(), memory_pos.clone());
        }
        crate::fused::layer_norm(&self.norm, x, LN_EPS)
    }
}

/// The CVAE encoder: `[cls, state, a_1..a_k]` -> latent mean and log variance.
#[derive(Module, Debug)]
pub struct VaeEncoder {
    /// The learned cls token `[1, D]` (LeRobot: `vae_encoder_cls_embed`).
    pub cls_embed: Param<Tensor<2>>,
    /// State -> token (absent without robot state).
    pub state_proj: Option<Linear>,
    /// Action -> token.
    pub action_proj: Linear,
    /// cls output -> `[mu, log_sigma_x2]`, `2 * latent_dim`.
    pub latent_out_proj: Linear,
    /// Fixed sinusoidal positions `[tokens, D]` (a buffer; never trained).
    pub pos_enc: Param<Tensor<2>>,
    /// The transformer encoder.
    pub encoder: Encoder,
}

impl VaeEncoder {
    /// Shapes: state `[B, S]`, actions `[B, K, A]`, action_is_pad `[B, K]` -> (mu, log_sigma_x2),
    /// each `[B, latent]`.
    pub fn forward(&self, state: Option<Tensor<2>>, actions: Tensor<3>, action_is_pad: Tensor<2, Bool>) -> (Tensor<2>, Tensor<2>) {
        let [b, k, _] = actions.dims();
        let cls = self.cls_embed.val();
        let d = cls.dims()[1];
        let device = actions.device();
        let mut tokens = vec![cls.unsqueeze_dim::<3>(0).expand([b, 1, d])];
        let mut n_unpadded = 1;
        if let (Some(proj), Some(state)) = (&self.state_proj, state) {
            tokens.push(proj.forward(state).unsqueeze_dim(1));
            n_unpadded += 1;
        }
        tokens.push(self.action_proj.forward(actions));
        let x = Tensor::cat(tokens, 1);
        let l = n_unpadded + k;
        let pos = self.pos_enc.val().unsqueeze_dim::<3>(0).expand([b, l, d]);
        let never_pad = Tensor::<2, Bool>::from_data(TensorData::new(vec![false; b * n_unpadded], [b, n_unpadded]), &device);
        let key_pad = Tensor::cat(vec![never_pad, action_is_pad], 1);
        let cls_out = self.encoder.forward_rows(x, pos, Some(key_pad), 1).squeeze_dim::<2>(1);
        let params = self.latent_out_proj.forward(cls_out);
        let latent = params.dims()[1] / 2;
        (params.clone().narrow(1, 0, latent), params.narrow(1, latent, latent))
    }
}

/// The ACT model (LeRobot's `ACT` module).
#[derive(Module, Debug)]
pub struct Act {
    /// The CVAE encoder (absent with `use_vae = false`).
    pub vae: Option<VaeEncoder>,
    /// Image backbone shared by every camera (absent without cameras).
    pub backbone: Option<ResNet>,
    /// 1x1 convolution of backbone features to `dim_model`.
    pub img_input_proj: Option<Conv2d>,
    /// State -> encoder token.
    pub state_proj: Option<Linear>,
    /// Environment state -> encoder token.
    pub env_state_proj: Option<Linear>,
    /// Latent -> encoder token.
    pub latent_proj: Linear,
    /// Learned positions of the 1-D tokens `[n_1d, D]` (latent, state, env state).
    pub encoder_1d_pos: Param<Tensor<2>>,
    /// The transformer encoder.
    pub encoder: Encoder,
    /// The transformer decoder.
    pub decoder: Decoder,
    /// Learned action queries' positions `[K, D]`.
    pub decoder_pos: Param<Tensor<2>>,
    /// Decoder output -> action.
    pub action_head: Linear,
    /// Size of the latent.
    pub latent_dim: usize,
}

/// The inputs of one forward pass, all normalized.
#[derive(Debug, Clone)]
pub struct ActInput {
    /// Robot state `[B, S]` (None when the config has no state).
    pub state: Option<Tensor<2>>,
    /// One image batch per camera, `[B, 3, H, W]`, ImageNet-normalized, in config order.
    pub images: Vec<Tensor<4>>,
    /// Environment state `[B, E]`, if the config has one.
    pub env_state: Option<Tensor<2>>,
}

/// What the training forward returns.
#[derive(Debug, Clone)]
pub struct ActTrainOutput {
    /// Predicted chunk `[B, K, A]`.
    pub actions: Tensor<3>,
    /// Latent mean `[B, latent]` (None without the VAE).
    pub mu: Option<Tensor<2>>,
    /// Latent log variance `[B, latent]` (None without the VAE).
    pub log_sigma_x2: Option<Tensor<2>>,
}

/// The ACT loss and its parts, each a one-element tensor.
#[derive(Debug, Clone)]
pub struct ActLoss {
    /// `l1 + kl_weight * kld`.
    pub loss: Tensor<1>,
    /// Masked L1 (mean over all elements, padded ones counting as 0; LeRobot 0.4.4).
    pub l1: Tensor<1>,
    /// KL divergence to N(0, I), summed over the latent, averaged over the batch.
    pub kld: Option<Tensor<1>>,
}

/// The fixed sinusoid table of the VAE encoder, `[n, d]` row-major: position `p`, channel `c`
/// holds `sin` (even `c`) or `cos` (odd `c`) of `p / 10000^(2 floor(c/2) / d)` (computed in f64,
/// as LeRobot does with numpy).
pub fn sinusoid_table_1d(n: usize, d: usize) -> Vec<f32> {
    let mut t = Vec::with_capacity(n * d);
    for p in 0..n {
        for c in 0..d {
            let angle = p as f64 / 10000f64.powf((2 * (c / 2)) as f64 / d as f64);
            t.push(if c % 2 == 0 { angle.sin() } else { angle.cos() } as f32);
        }
    }
    t
}

/// DETR's 2-D sine position embedding of an `h x w` feature map, `[h * w, d_model]` row-major,
/// tokens in row-major (y, x) order. The first `d_model / 2` channels encode y, the rest x; for
/// either, positions `1..=n` are scaled to `(0, 2 pi]` (`p / (n + 1e-6) * 2 pi`) and channel `c`
/// holds `sin` (even) or `cos` (odd) of `pos / 10000^(2 floor(c/2) / (d_model/2))`, in f32 as in
/// LeRobot's `ACTSinusoidalPositionEmbedding2d`.
pub fn sine_embedding_2d(h: usize, w: usize, d_model: usize) -> Vec<f32> {
    let half = d_model / 2;
    let two_pi = 2.0 * std::f32::consts::PI;
    let inv_freq: Vec<f32> = (0..half).map(|c| 10000f32.powf((2 * (c / 2)) as f32 / half as f32)).collect();
    let embed = |pos: f32, c: usize| {
        let v = pos / inv_freq[c];
        if c.is_multiple_of(2) { v.sin() } else { v.cos() }
    };
    let mut t = Vec::with_capacity(h * w * d_model);
    for y in 0..h {
        let py = (y + 1) as f32 / (h as f32 + 1e-6) * two_pi;
        for x in 0..w {
            let px = (x + 1) as f32 / (w as f32 + 1e-6) * two_pi;
            t.extend((0..half).map(|c| embed(py, c)));
            t.extend((0..half).map(|c| embed(px, c)));
        }
    }
    t
}

impl ActConfig {
    /// A freshly initialized model: Xavier-uniform transformer weights (as LeRobot), burn's
    /// default convolution init and identity batch norms in the backbone (a pretrained backbone
    /// comes from an import).
    ///
    /// # Panics
    /// If the config does not [`validate`](ActConfig::validate).
    pub fn init(&self, device: &Device) -> Act {
        if let Err(e) = self.validate() {
            panic!("invalid ACT config: {e}");
        }
        let d = self.dim_model;
        let normal = |shape: [usize; 2]| Param::from_tensor(Tensor::random(shape, Distribution::Normal(0.0, 1.0), device));
        let state_proj = |dev: &Device| (self.state_dim > 0).then(|| LinearConfig::new(self.state_dim, d).init(dev));
        let vae = self.use_vae.then(|| {
            let n = self.n_vae_tokens();
            VaeEncoder {
                cls_embed: normal([1, d]),
                state_proj: state_proj(device),
                action_proj: LinearConfig::new(self.action_dim, d).init(device),
                latent_out_proj: LinearConfig::new(d, 2 * self.latent_dim).init(device),
                pos_enc: frozen(Tensor::from_data(TensorData::new(sinusoid_table_1d(n, d), [n, d]), device)),
                encoder: Encoder::new(self, self.n_vae_encoder_layers, device),
            }
        });
        let has_cameras = !self.cameras.is_empty();
        Act {
            vae,
            backbone: has_cameras.then(|| self.backbone.init(device)),
            img_input_proj: has_cameras.then(|| Conv2dConfig::new([self.backbone.out_channels(), d], [1, 1]).init(device)),
            state_proj: state_proj(device),
            env_state_proj: (self.env_state_dim > 0).then(|| LinearConfig::new(self.env_state_dim, d).init(device)),
            latent_proj: LinearConfig::new(self.latent_dim, d).init(device),
            encoder_1d_pos: normal([self.n_1d_tokens(), d]),
            encoder: Encoder::new(self, self.n_encoder_layers, device),
            decoder: Decoder {
                layers: (0..self.n_decoder_layers).map(|_| DecoderLayer::new(self, device)).collect(),
                norm: layer_norm(d, device),
            },
            decoder_pos: normal([self.chunk_size, d]),
            action_head: LinearConfig::new(d, self.action_dim).init(device),
            latent_dim: self.latent_dim,
        }
    }
}

impl Act {
    /// Inference: the latent is zero.
    ///
    /// Shapes: state `[B, S]`, images `[B, 3, H, W]` per camera, env state `[B, E]` -> actions
    /// `[B, K, A]`.
    pub fn forward(&self, input: &ActInput) -> Tensor<3> {
        let (b, device) = batch_size_and_device(input);
        let latent = Tensor::zeros([b, self.latent_dim], &device);
        self.decode(input, latent)
    }

    /// Training: the latent is `mu + exp(log_sigma_x2 / 2) * eps` from the CVAE encoder over the
    /// target chunk (zero without the VAE).
    ///
    /// Shapes: input as [`Self::forward`], actions `[B, K, A]`, action_is_pad `[B, K]`, eps
    /// `[B, latent]` (standard normal noise) -> actions `[B, K, A]`, mu and log_sigma_x2
    /// `[B, latent]`.
    pub fn forward_train(&self, input: &ActInput, actions: Tensor<3>, action_is_pad: Tensor<2, Bool>, eps: Tensor<2>) -> ActTrainOutput {
        match &self.vae {
            Some(vae) => {
                let (mu, log_sigma_x2) = vae.forward(input.state.clone(), actions, action_is_pad);
                let latent = mu.clone() + (log_sigma_x2.clone() * 0.5).exp() * eps;
                ActTrainOutput { actions: self.decode(input, latent), mu: Some(mu), log_sigma_x2: Some(log_sigma_x2) }
            }
            None => {
                let latent = eps.zeros_like();
                ActTrainOutput { actions: self.decode(input, latent), mu: None, log_sigma_x2: None }
            }
        }
    }

    /// The transformer encoder and decoder given the latent.
    ///
    /// Shapes: input as [`Self::forward`], latent `[B, latent]` -> actions `[B, K, A]`.
    pub fn decode(&self, input: &ActInput, latent: Tensor<2>) -> Tensor<3> {
        let [b, _] = latent.dims();
        let device = latent.device();
        let mut tokens = vec![self.latent_proj.forward(latent).unsqueeze_dim::<3>(1)];
        if let (Some(proj), Some(state)) = (&self.state_proj, &input.state) {
            tokens.push(proj.forward(state.clone()).unsqueeze_dim(1));
        }
        if let (Some(proj), Some(env)) = (&self.env_state_proj, &input.env_state) {
            tokens.push(proj.forward(env.clone()).unsqueeze_dim(1));
        }
        let mut pos = vec![self.encoder_1d_pos.val()];
        let d = pos[0].dims()[1];
        if let (Some(backbone), Some(proj)) = (&self.backbone, &self.img_input_proj) {
            for image in &input.images {
                let features = crate::conv::conv2d_module(proj, backbone.forward(image.clone()), None); // [B, D, h, w]
                let [_, _, h, w] = features.dims();
                tokens.push(features.reshape([b, d, h * w]).swap_dims(1, 2));
                pos.push(Tensor::from_data(TensorData::new(sine_embedding_2d(h, w, d), [h * w, d]), &device));
            }
        }
        let x = Tensor::cat(tokens, 1);
        let l = x.dims()[1];
        let pos = Tensor::cat(pos, 0).unsqueeze_dim::<3>(0).expand([b, l, d]);
        let memory = self.encoder.forward(x, pos.clone(), None);
        let out = self.decoder.forward_zeros(self.decoder_pos.val().unsqueeze_dim::<3>(0), memory, pos);
        self.action_head.forward(out)
    }
}

fn batch_size_and_device(input: &ActInput) -> (usize, Device) {
    if let Some(s) = &input.state {
        (s.dims()[0], s.device())
    } else if let Some(i) = input.images.first() {
        (i.dims()[0], i.device())
    } else if let Some(e) = &input.env_state {
        (e.dims()[0], e.device())
    } else {
        panic!("ACT input has no state, image or environment state")
    }
}

/// LeRobot 0.4.4's ACT loss: `l1 + kl_weight * kld`, with
/// `l1 = mean over (B, K, A) of |a - a_hat| * (1 - is_pad)` and
/// `kld = mean over B of sum over latent of -0.5 (1 + log_var - mu^2 - exp(log_var))`.
///
/// Shapes: output as [`Act::forward_train`], target `[B, K, A]`, action_is_pad `[B, K]` -> `[1]`s.
pub fn act_loss(output: &ActTrainOutput, target: Tensor<3>, action_is_pad: Tensor<2, Bool>, kl_weight: f64) -> ActLoss {
    let dims = target.dims();
    let valid = action_is_pad.bool_not().float().unsqueeze_dim::<3>(2).expand(dims);
    let l1 = ((target - output.actions.clone()).abs() * valid).mean();
    let kld = match (&output.mu, &output.log_sigma_x2) {
        (Some(mu), Some(log_var)) => {
            let per = (log_var.clone() + 1.0 - mu.clone().powi_scalar(2) - log_var.clone().exp()) * -0.5;
            Some(per.sum_dim(1).mean())
        }
        _ => None,
    };
    let loss = match &kld {
        Some(kld) => l1.clone() + kld.clone() * kl_weight,
        None => l1.clone(),
    };
    ActLoss { loss, l1, kld }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::act::ResNetConfig;
    use mimic_kernels::testing::{assert_near, values as to_vec};
    use crate::{inference_device, training_device};

    /// A model small enough to train in a unit test.
    fn tiny(dropout: f64) -> ActConfig {
        ActConfig::new(3, 2)
            .with_chunk_size(5)
            .with_n_action_steps(5)
            .with_dim_model(16)
            .with_n_heads(2)
            .with_dim_feedforward(32)
            .with_n_encoder_layers(1)
            .with_n_vae_encoder_layers(1)
            .with_latent_dim(4)
            .with_dropout(dropout)
            .with_image_shape([3, 32, 32])
            .with_backbone(ResNetConfig::new().with_stem_channels(8).with_stage_channels([8, 8, 16, 16]).with_blocks([1, 1, 1, 1]))
    }

    fn random<const D: usize>(shape: [usize; D], device: &Device) -> Tensor<D> {
        Tensor::random(shape, Distribution::Normal(0.0, 1.0), device)
    }

    fn input(c: &ActConfig, b: usize, device: &Device) -> ActInput {
        ActInput {
            state: Some(random([b, c.state_dim], device)),
            images: c.cameras.iter().map(|_| random([b, 3, 32, 32], device)).collect(),
            env_state: (c.env_state_dim > 0).then(|| random([b, c.env_state_dim], device)),
        }
    }

    fn pad_mask(b: usize, k: usize, first_pad: usize, device: &Device) -> Tensor<2, Bool> {
        let v: Vec<bool> = (0..b * k).map(|i| i % k >= first_pad).collect();
        Tensor::from_data(TensorData::new(v, [b, k]), device)
    }


    #[test]
    fn sine_embedding_2d_separates_rows_and_columns() {
        let (h, w, d) = (3, 4, 8);
        let e = sine_embedding_2d(h, w, d);
        assert_eq!(e.len(), h * w * d);
        let at = |y: usize, x: usize, c: usize| e[(y * w + x) * d + c];
        for y in 0..h {
            for x in 0..w {
                for c in 0..d / 2 {
                    assert_eq!(at(y, x, c), at(y, 0, c), "the first half depends on y only");
                    assert_eq!(at(y, x, c + d / 2), at(0, x, c + d / 2), "the second half on x only");
                }
            }
        }
        // Channel 0 is sin(2 pi (y+1) / h): the last row wraps to ~0; channel 1 is its cosine.
        assert!(at(h - 1, 0, 0).abs() < 1e-5 && (at(h - 1, 0, 1) - 1.0).abs() < 1e-5);
        assert!((at(0, 0, 0) - (2.0 * std::f32::consts::PI / 3.0).sin()).abs() < 1e-5);
    }

    #[test]
    fn sinusoid_table_1d_values() {
        let t = sinusoid_table_1d(3, 4);
        assert_eq!(&t[0..4], &[0.0, 1.0, 0.0, 1.0]);
        assert!((t[4] - 1f32.sin()).abs() < 1e-7 && (t[5] - 1f32.cos()).abs() < 1e-7);
        assert!((t[6] - 0.01f32.sin()).abs() < 1e-7 && (t[7] - 0.01f32.cos()).abs() < 1e-7);
    }

    #[test]
    fn shapes_with_two_cameras_and_env_state() {
        let device = inference_device();
        let c = tiny(0.0).with_env_state_dim(6).with_cameras(vec!["observation.images.a".into(), "observation.images.b".into()]);
        let model = c.init(&device);
        let inp = input(&c, 3, &device);
        assert_eq!(model.forward(&inp).dims(), [3, 5, 2]);
        let out = model.forward_train(&inp, random([3, 5, 2], &device), pad_mask(3, 5, 3, &device), random([3, 4], &device));
        assert_eq!(out.actions.dims(), [3, 5, 2]);
        assert_eq!(out.mu.map(|m| m.dims()), Some([3, 4]));
    }

    /// Padded actions are masked out of the CVAE encoder: changing them changes nothing.
    #[test]
    fn padded_actions_do_not_reach_the_latent() {
        let device = inference_device();
        let c = tiny(0.0);
        let model = c.init(&device);
        let inp = input(&c, 2, &device);
        let actions = random([2, 5, 2], &device);
        let mask = pad_mask(2, 5, 3, &device);
        let noise = random([2, 4], &device);
        // Shift the padded steps by 1 (moderate, so no attention weight saturates to 0).
        let changed = actions.clone() + mask.clone().float().unsqueeze_dim::<3>(2).expand([2, 5, 2]);
        let a = model.forward_train(&inp, actions.clone(), mask.clone(), noise.clone());
        let b = model.forward_train(&inp, changed.clone(), mask, noise.clone());
        let diff = to_vec(a.mu.clone().expect("vae") - b.mu.expect("vae")).into_iter().fold(0.0f32, |m, x| m.max(x.abs()));
        assert!(diff < 1e-5, "mu changed by {diff}");
        // Unmasked, the same change does reach it.
        let c2 = model.forward_train(&inp, changed, pad_mask(2, 5, 5, &device), noise);
        let diff = to_vec(a.mu.expect("vae") - c2.mu.expect("vae")).into_iter().fold(0.0f32, |m, x| m.max(x.abs()));
        assert!(diff > 1e-3, "unmasked change moved mu by only {diff}");
    }

    #[test]
    fn loss_formula_on_known_values() {
        let device = inference_device();
        let actions = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0], [1, 2, 2]), &device);
        let target = Tensor::<3>::from_data(TensorData::new(vec![0.0f32, 0.0, 0.0, 0.0], [1, 2, 2]), &device);
        let mu = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 2]), &device);
        let log_var = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 1.0], [1, 2]), &device);
        let out = ActTrainOutput { actions, mu: Some(mu), log_sigma_x2: Some(log_var) };
        let pad = Tensor::<2, Bool>::from_data(TensorData::new(vec![false, true], [1, 2]), &device);
        let loss = act_loss(&out, target, pad, 10.0);
        let l1 = loss.l1.into_scalar::<f32>();
        assert!((l1 - 3.0 / 4.0).abs() < 1e-6, "(1 + 2) / 4 elements, padded ones count as 0: {l1}");
        let kld = loss.kld.expect("vae").into_scalar::<f32>();
        let want = 0.5 * 1.0 + -0.5 * (1.0 + 1.0 - 1f32.exp());
        assert!((kld - want).abs() < 1e-6, "{kld} vs {want}");
        assert!((loss.loss.into_scalar::<f32>() - (l1 + 10.0 * kld)).abs() < 1e-5);
    }

    /// On the training device the model is differentiable end to end, the frozen batch norms get
    /// no gradient, dropout is active, and a few Adam steps fit a fixed batch.
    #[test]
    fn trains_on_the_autodiff_device() {
        use burn::optim::{AdamConfig, GradientsParams};
        let device = training_device();
        device.seed(7);
        let c = tiny(0.1);
        let mut model = c.init(&device);
        let inp = input(&c, 4, &device);
        let target = random([4, 5, 2], &device);
        let mask = pad_mask(4, 5, 4, &device);
        let noise = random([4, 4], &device);

        let a = model.forward_train(&inp, target.clone(), mask.clone(), noise.clone());
        let b = model.forward_train(&inp, target.clone(), mask.clone(), noise.clone());
        assert_ne!(to_vec(a.actions.clone()), to_vec(b.actions), "dropout draws differ");
        let plain = model.valid();
        let inp_plain = ActInput {
            state: inp.state.clone().map(|s| s.inner()),
            images: inp.images.iter().map(|i| i.clone().inner()).collect(),
            env_state: None,
        };
        assert_eq!(to_vec(plain.forward(&inp_plain)), to_vec(plain.forward(&inp_plain)), "no dropout in validation");

        let loss = act_loss(&a, target.clone(), mask.clone(), c.kl_weight);
        let grads = loss.loss.backward();
        assert!(model.action_head.weight.grad(&grads).is_some());
        let backbone = model.backbone.as_ref().expect("camera");
        assert!(backbone.conv1.weight.grad(&grads).is_some(), "the backbone convolutions train");
        assert!(backbone.bn1.running_mean.grad(&grads).is_none(), "frozen batch norm");
        assert!(backbone.bn1.weight.grad(&grads).is_none(), "frozen batch norm");
        let vae = model.vae.as_ref().expect("vae");
        assert!(vae.cls_embed.grad(&grads).is_some());
        assert!(vae.pos_enc.grad(&grads).is_none(), "fixed sinusoid table");

        let mut optim = AdamConfig::new().init();
        let first = loss.loss.into_scalar::<f32>();
        let mut last = first;
        for _ in 0..30 {
            let out = model.forward_train(&inp, target.clone(), mask.clone(), noise.clone());
            let loss = act_loss(&out, target.clone(), mask.clone(), c.kl_weight);
            last = loss.loss.clone().into_scalar::<f32>();
            let grads = GradientsParams::from_grads(loss.loss.backward(), &model);
            model = optim.step(1e-3, model, grads);
        }
        assert!(last < 0.7 * first, "loss {first} -> {last}");
    }

    /// The two shortcuts (the decoder's first layer from a zero input, the CVAE encoder's last
    /// layer for the cls token only) give the full computation's values and gradients, post-
    /// and pre-norm.
    #[test]
    fn shortcuts_match_the_full_computation() {
        let device = training_device();
        for pre_norm in [false, true] {
            let c = tiny(0.0).with_pre_norm(pre_norm).with_n_encoder_layers(2);
            let (b, k, l, d) = (3, c.chunk_size, 7, c.dim_model);
            let decoder = Decoder { layers: vec![DecoderLayer::new(&c, &device), DecoderLayer::new(&c, &device)], norm: layer_norm(d, &device) };
            let pos = random([1, k, d], &device);
            let memory = random([b, l, d], &device).require_grad();
            let memory_pos = random([b, l, d], &device);
            let up = random([b, k, d], &device);
            let full = decoder.forward(Tensor::zeros([b, k, d], &device), pos.clone().expand([b, k, d]), memory.clone(), memory_pos.clone());
            let short = decoder.forward_zeros(pos, memory.clone(), memory_pos.clone());
            assert_near(&to_vec(full.clone()), &to_vec(short.clone()), &format!("decoder values (pre_norm {pre_norm})"));
            let (ga, gb) = ((full * up.clone()).sum().backward(), (short * up).sum().backward());
            let first = &decoder.layers[0];
            for (what, p) in [("query", &first.self_attn.query.weight), ("key", &first.self_attn.key.weight), ("out", &first.self_attn.out.weight)] {
                assert_near(&to_vec(p.grad(&ga).expect("grad")), &to_vec(p.grad(&gb).expect("grad")), &format!("decoder {what} gradient (pre_norm {pre_norm})"));
            }
            let bias = |g| first.self_attn.value.bias.as_ref().expect("bias").grad(g).expect("grad");
            assert_near(&to_vec(bias(&ga)), &to_vec(bias(&gb)), "value bias gradient");
            assert_near(&to_vec(memory.grad(&ga).expect("dm")), &to_vec(memory.grad(&gb).expect("dm")), "memory gradient");

            let encoder = Encoder::new(&c, 2, &device);
            let x = random([b, l, d], &device).require_grad();
            let xpos = random([b, l, d], &device);
            let pad = pad_mask(b, l, 5, &device);
            let up = random([b, 1, d], &device);
            let full = encoder.forward(x.clone(), xpos.clone(), Some(pad.clone())).narrow(1, 0, 1);
            let short = encoder.forward_rows(x.clone(), xpos, Some(pad), 1);
            assert_eq!(short.dims(), [b, 1, d]);
            assert_near(&to_vec(full.clone()), &to_vec(short.clone()), &format!("encoder values (pre_norm {pre_norm})"));
            let (ga, gb) = ((full * up.clone()).sum().backward(), (short * up).sum().backward());
            assert_near(&to_vec(x.grad(&ga).expect("dx")), &to_vec(x.grad(&gb).expect("dx")), "encoder input gradient");
            let w = &encoder.layers[1].ff.linear1.weight;
            assert_near(&to_vec(w.grad(&ga).expect("grad")), &to_vec(w.grad(&gb).expect("grad")), "last layer's weights");
        }
    }

    /// A group-norm trunk trains its norms, normalizes away the image's scale (the frozen-norm
    /// trunk, without biases, scales with it), and its checkpoint round-trips; a frozen-norm
    /// trunk's checkpoint holds no group-norm tensors.
    #[test]
    fn group_norm_trunk_trains_normalizes_and_round_trips() {
        let device = training_device();
        device.seed(3);
        let frozen = tiny(0.0);
        let c = tiny(0.0).with_backbone(frozen.backbone.clone().with_group_norm_channels(4));
        let model = c.init(&device);
        let trunk = model.backbone.as_ref().expect("camera");
        assert!(trunk.gn1.is_some() && trunk.stages.iter().all(|s| s.blocks.iter().all(|b| b.gn1.is_some() && b.gn2.is_some())));
        let image = Tensor::<4>::random([2, 3, 32, 32], Distribution::Uniform(0.0, 1.0), &device);
        let scaled = image.clone() * 10.0;
        let features = |trunk: &super::ResNet, x: Tensor<4>| to_vec(trunk.forward(x));
        let (a, b) = (features(trunk, image.clone()), features(trunk, scaled.clone()));
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        let largest = a.iter().map(|x| x.abs()).fold(0.0f32, f32::max);
        assert!(largest > 0.1 && worst < 1e-3 * largest, "group norm removes the scale: {worst} of {largest}");
        let plain = frozen.init(&device);
        let plain = plain.backbone.as_ref().expect("camera");
        let (a, b) = (features(plain, image), features(plain, scaled));
        let ratio = b.iter().sum::<f32>() / a.iter().sum::<f32>();
        assert!((ratio - 10.0).abs() < 1e-2, "the frozen-norm trunk is homogeneous: {ratio}");

        let inp = input(&c, 4, &device);
        let target = random([4, 5, 2], &device);
        let mask = pad_mask(4, 5, 4, &device);
        let out = model.forward_train(&inp, target.clone(), mask.clone(), random([4, 4], &device));
        let grads = act_loss(&out, target, mask, c.kl_weight).loss.backward();
        let trunk = model.backbone.as_ref().expect("camera");
        let gn = trunk.stages[1].blocks[0].gn2.as_ref().expect("group norm");
        assert!(gn.gamma.as_ref().expect("affine").grad(&grads).is_some(), "the group norms train");
        assert!(trunk.stages[1].blocks[0].downsample.as_ref().and_then(|d| d.gn.as_ref()).is_some());

        store_round_trip(&c, &model, "gn", &device);
        let names = |m: &Act| crate::weights::lazy_shapes(m).into_iter().map(|(n, _)| n).collect::<Vec<_>>();
        assert!(names(&model).iter().any(|n| n == "backbone.stages.0.blocks.0.gn1.gamma"), "{:?}", names(&model));
        assert!(!names(&frozen.init(&device)).iter().any(|n| n.contains(".gn")), "frozen-norm checkpoints keep their names");
    }

    /// Saves `model` through burn's SafeTensors store (the trainer's checkpoint format) and loads
    /// it into a fresh model of `c`, which answers differently before and the same after.
    fn store_round_trip(c: &ActConfig, model: &Act, tag: &str, device: &Device) {
        use burn::store::{ModuleSnapshot, SafetensorsStore};
        let dir = std::env::temp_dir().join(format!("mimic-act-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("model.safetensors");
        model.save_into(&mut SafetensorsStore::from_file(&path)).expect("save");
        let mut other = c.init(device);
        let inp = input(c, 2, device);
        assert_ne!(to_vec(model.forward(&inp)), to_vec(other.forward(&inp)));
        other.load_from(&mut SafetensorsStore::from_file(&path)).expect("load");
        assert_eq!(to_vec(model.forward(&inp)), to_vec(other.forward(&inp)));
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    /// burn's own SafeTensors store (the trainer's checkpoint format) round-trips the model.
    #[test]
    fn burn_store_round_trip() {
        let device = inference_device();
        let c = tiny(0.1);
        store_round_trip(&c, &c.init(&device), "store", &device);
    }
}
