//! The transformers' element-wise and linear operations as single passes with their own backward:
//!
//! - [`softmax_last`], softmax over the last dimension, one pass per row, backward
//!   `dx = y * (dy - sum(dy * y))`. burn composes softmax from five tensor operations (max,
//!   subtract, exp, sum, divide), each a full pass with broadcasting, and differentiates each of
//!   them: forward and backward on ACT's attention weights (`[8, 8, 102, 102]` in the CVAE
//!   encoder) took 15.5 ms, this takes 4.
//! - [`dropout_mask`], multiplication by a dropout mask computed from a seed as it is applied,
//!   each element's draw a hash of its position and the seed (vectorized, split across the
//!   worker threads); the backward recomputes it, so no mask is stored or built as a tensor.
//! - [`layer_norm`], layer normalization over the last dimension, one pass per row forward and
//!   one backward (burn composes it from eight operations).
//! - [`group_norm`], group normalization of `[B, C, ..]` (each sample's group of channels
//!   normalized together, a scale and shift per channel), one pass per group forward and one
//!   backward (burn composes it from reshapes, means, a variance and broadcasts, each
//!   differentiated).
//! - [`linear`], `x @ w + b` over the rows of `x` with every product's rows split across the
//!   worker threads (see [`crate::conv`]'s products), forward and backward.
//!
//! Like [`crate::conv`], a burn backend extension for flex with a hand-written backward for
//! `Autodiff<Flex>`, f32 only.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Flex, backend_extension};
use burn::tensor::Tensor;
use rayon::prelude::*;

use crate::conv::{data, tensor, zeros};

/// The fused operations as backend operations (flex, with or without autodiff).
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// Softmax over the last dimension; the shape is kept.
    fn mimic_softmax(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// `x` times the dropout mask of drop probability `p` drawn from `seed` (kept values scaled by
    /// `1 / (1 - p)`), element `i` of `x` drawing as element `offset + i` of a larger tensor.
    fn mimic_dropout(x: FloatTensor<Self>, p: f64, seed: u64, offset: u64) -> FloatTensor<Self>;
    /// Layer norm over the last dimension: `(x - mean) / sqrt(var + eps) * gamma + beta`.
    fn mimic_layer_norm(x: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>, eps: f64) -> FloatTensor<Self>;
    /// Group norm of `x [B, C, ..]` over `groups` groups of channels: each sample's group
    /// normalized by its mean and biased variance, then `* gamma[c] + beta[c]`.
    fn mimic_group_norm(x: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>, groups: usize, eps: f64) -> FloatTensor<Self>;
    /// `x [rows, in] @ weight [in, out] + bias [out]`.
    fn mimic_linear(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self>;
    /// `max(x, 0)`, NaN kept.
    fn mimic_relu(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// A burn `LayerNorm` (built with epsilon `eps`) applied to `x [.., d]` through
/// [`FusedOps::mimic_layer_norm`].
pub fn layer_norm<const D: usize>(ln: &burn::nn::LayerNorm, x: Tensor<D>, eps: f64) -> Tensor<D> {
    let gamma = ln.gamma.val();
    let beta = match &ln.beta {
        Some(b) => b.val(),
        None => gamma.zeros_like(),
    };
    if !crate::fast_on(&x.device()) {
        return layer_norm_burn(x, gamma, beta, eps);
    }
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::mimic_layer_norm(x.into_dispatch(), gamma.into_dispatch(), beta.into_dispatch(), eps))
}

/// [`layer_norm`] in burn's own ops (any device): the biased variance over the last dimension,
/// as PyTorch's and burn's layer norms compute it.
pub fn layer_norm_burn<const D: usize>(x: Tensor<D>, gamma: Tensor<1>, beta: Tensor<1>, eps: f64) -> Tensor<D> {
    let d = x.dims()[D - 1];
    let mut shape = [1usize; D];
    shape[D - 1] = d;
    let mean = x.clone().mean_dim(D - 1);
    let centred = x - mean;
    let var = centred.clone().square().mean_dim(D - 1);
    centred / var.add_scalar(eps).sqrt() * gamma.reshape(shape) + beta.reshape(shape)
}

/// A burn `GroupNorm` (affine) applied to `x [B, C, ..]` through [`FusedOps::mimic_group_norm`];
/// burn's own on other devices.
pub fn group_norm<const D: usize>(gn: &burn::nn::GroupNorm, x: Tensor<D>) -> Tensor<D> {
    let (Some(gamma), Some(beta)) = (&gn.gamma, &gn.beta) else {
        return gn.forward(x);
    };
    if !crate::fast_on(&x.device()) {
        return gn.forward(x);
    }
    let op = <burn::backend::Dispatch as FusedOps>::mimic_group_norm;
    Tensor::from_dispatch(op(x.into_dispatch(), gamma.val().into_dispatch(), beta.val().into_dispatch(), gn.num_groups, gn.epsilon))
}

/// A burn `Linear` applied to `x [.., in]` -> `[.., out]` through [`FusedOps::mimic_linear`].
pub fn linear<const D: usize>(layer: &burn::nn::Linear, x: Tensor<D>) -> Tensor<D> {
    let dims = x.dims();
    let w = layer.weight.val();
    let [d_in, d_out] = w.dims();
    let rows = dims[..D - 1].iter().product::<usize>();
    let bias = match &layer.bias {
        Some(b) => b.val(),
        None => Tensor::zeros([d_out], &w.device()),
    };
    let x = x.reshape([rows, d_in]);
    let y = if crate::fast_on(&x.device()) { linear_2d(x, w, bias) } else { linear_burn(x, w, bias) };
    let mut out = dims;
    out[D - 1] = d_out;
    y.reshape(out)
}

/// `x [rows, in] @ weight [in, out] + bias [out]` through [`FusedOps::mimic_linear`].
fn linear_2d(x: Tensor<2>, w: Tensor<2>, bias: Tensor<1>) -> Tensor<2> {
    Tensor::<2>::from_dispatch(<burn::backend::Dispatch as FusedOps>::mimic_linear(x.into_dispatch(), w.into_dispatch(), bias.into_dispatch()))
}

/// `x [rows, in] @ weight [in, out] + bias [out]` in burn's own ops (any device).
pub fn linear_burn(x: Tensor<2>, weight: Tensor<2>, bias: Tensor<1>) -> Tensor<2> {
    let d_out = bias.dims()[0];
    x.matmul(weight) + bias.reshape([1, d_out])
}

/// `x` times a dropout mask for probability `p`: each element kept with probability `1 - p` and
/// scaled by `1 / (1 - p)`, else zero. The mask is a pure function of `seed` and the element's
/// position (the same seed, the same mask, whatever the thread count); the gradient is the mask.
pub fn dropout_mask<const D: usize>(x: Tensor<D>, p: f64, seed: u64) -> Tensor<D> {
    dropout_mask_at(x, p, seed, 0)
}

/// [`dropout_mask`] for `x` as the part of a larger tensor that starts at flat element `offset`:
/// its mask is that part of the larger tensor's mask (a rank's rows of a batch split across
/// processes draw what one process would draw for them).
pub fn dropout_mask_at<const D: usize>(x: Tensor<D>, p: f64, seed: u64, offset: u64) -> Tensor<D> {
    if !crate::fast_on(&x.device()) {
        return dropout_mask_burn(x, p, seed, offset);
    }
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::mimic_dropout(x.into_dispatch(), p, seed, offset))
}

/// [`dropout_mask_at`] in burn's own ops (any device): the same mask, computed on the host and
/// multiplied in (its gradient is the mask, as the fast path's).
pub fn dropout_mask_burn<const D: usize>(x: Tensor<D>, p: f64, seed: u64, offset: u64) -> Tensor<D> {
    let dims = x.dims();
    let n = dims.iter().product::<usize>();
    let mask = Tensor::<D>::from_data(burn::tensor::TensorData::new(mask_values(n, p, seed, offset), dims), &x.device());
    x * mask
}

/// `max(x, 0)` element-wise, NaN kept (as burn's and PyTorch's ReLU); the gradient passes where
/// the output is positive or NaN. In place when `x`'s storage is not shared.
pub fn relu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !crate::fast_on(&x.device()) {
        return burn::tensor::activation::relu(x);
    }
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::mimic_relu(x.into_dispatch()))
}

/// Softmax over the last dimension of `x`: `exp(x - max) / sum(exp(x - max))` per row (a row of
/// `-inf` gives NaN, as burn's does).
pub fn softmax_last<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !crate::fast_on(&x.device()) {
        return burn::tensor::activation::softmax(x, D - 1);
    }
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::mimic_softmax(x.into_dispatch()))
}

impl FusedOps for Flex {
    fn mimic_softmax(x: FlexTensor) -> FlexTensor {
        softmax_forward(&x)
    }

    fn mimic_dropout(x: FlexTensor, p: f64, seed: u64, offset: u64) -> FlexTensor {
        apply_mask(x, p, seed, offset)
    }

    fn mimic_linear(x: FlexTensor, weight: FlexTensor, bias: FlexTensor) -> FlexTensor {
        linear_forward(&x, &weight, &bias)
    }

    fn mimic_layer_norm(x: FlexTensor, gamma: FlexTensor, beta: FlexTensor, eps: f64) -> FlexTensor {
        layer_norm_forward(&x, &gamma, &beta, eps).0
    }

    fn mimic_relu(x: FlexTensor) -> FlexTensor {
        relu_forward(x)
    }

    fn mimic_group_norm(x: FlexTensor, gamma: FlexTensor, beta: FlexTensor, groups: usize, eps: f64) -> FlexTensor {
        group_norm_forward(&x, &gamma, &beta, groups, eps).0
    }
}

impl<C: CheckpointStrategy> FusedOps for Autodiff<Flex, C> {
    fn mimic_softmax(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let (x, guard) = x.into_parts();
        let y = softmax_forward(&x);
        match SoftmaxBackward.prepare::<C>([guard]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish(y.clone(), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }

    fn mimic_dropout(x: FloatTensor<Self>, p: f64, seed: u64, offset: u64) -> FloatTensor<Self> {
        let (x, guard) = x.into_parts();
        let y = apply_mask(x, p, seed, offset);
        match DropoutBackward.prepare::<C>([guard]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((p, seed, offset), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }

    fn mimic_layer_norm(x: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>, eps: f64) -> FloatTensor<Self> {
        let (x, gx) = x.into_parts();
        let (gamma, gg) = gamma.into_parts();
        let (beta, gb) = beta.into_parts();
        let (y, xhat, rstd) = layer_norm_forward(&x, &gamma, &beta, eps);
        match LayerNormBackward.prepare::<C>([gx, gg, gb]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((xhat, rstd, gamma), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }

    fn mimic_relu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let (x, guard) = x.into_parts();
        let y = relu_forward(x);
        match ReluBackward.prepare::<C>([guard]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish(y.clone(), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }

    fn mimic_group_norm(x: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>, groups: usize, eps: f64) -> FloatTensor<Self> {
        let (x, gx) = x.into_parts();
        let (gamma, gg) = gamma.into_parts();
        let (beta, gb) = beta.into_parts();
        let (y, xhat, rstd) = group_norm_forward(&x, &gamma, &beta, groups, eps);
        match GroupNormBackward.prepare::<C>([gx, gg, gb]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((xhat, rstd, gamma, groups), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }

    fn mimic_linear(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        let (x, gx) = x.into_parts();
        let (weight, gw) = weight.into_parts();
        let (bias, gb) = bias.into_parts();
        let y = linear_forward(&x, &weight, &bias);
        match LinearBackward.prepare::<C>([gx, gw, gb]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((x, weight), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

#[derive(Debug)]
struct LayerNormBackward;

impl Backward<Flex, 3> for LayerNormBackward {
    /// The normalized input, each row's `1 / sqrt(var + eps)`, gamma.
    type State = (FlexTensor, Vec<f32>, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_g, node_b] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let (xhat, rstd, gamma) = ops.state;
        let (xh, gd, dyd) = (data(&xhat), data(&gamma), data(&dy));
        let d = gd.len().max(1);
        let (dims, _) = shape_of(&xhat);
        if let Some(node) = node_x {
            // dx = rstd * (dxhat - mean(dxhat) - xhat * mean(dxhat * xhat)), dxhat = dy * gamma
            let mut dx = zeros(xh.len());
            let per = rows_per_piece(d) * d;
            dx.par_chunks_mut(per).zip(xh.par_chunks(per).zip(dyd.par_chunks(per))).enumerate().for_each(|(p, (dp, (xp, gp)))| {
                for (r, ((dr, xr), yr)) in dp.chunks_mut(d).zip(xp.chunks(d)).zip(gp.chunks(d)).enumerate() {
                    let (mut s1, mut s2) = (0.0f32, 0.0f32);
                    for ((&x, &g), &gm) in xr.iter().zip(yr).zip(gd.iter()) {
                        let dxh = g * gm;
                        s1 += dxh;
                        s2 += dxh * x;
                    }
                    let (m1, m2) = (s1 / d as f32, s2 / d as f32);
                    let rs = rstd[p * per / d + r];
                    for (((o, &x), &g), &gm) in dr.iter_mut().zip(xr).zip(yr).zip(gd.iter()) {
                        *o = rs * (g * gm - m1 - x * m2);
                    }
                }
            });
            grads.register::<Flex>(node.id, tensor(dx, &dims));
        }
        if node_g.is_some() || node_b.is_some() {
            let mut dg = column_sums(d, 2, xh.len() / d, |r0, r1, acc| {
                let (dg, db) = acc.split_at_mut(d);
                for (xr, yr) in xh[r0 * d..r1 * d].chunks(d).zip(dyd[r0 * d..r1 * d].chunks(d)) {
                    for (((g, b), &x), &y) in dg.iter_mut().zip(db.iter_mut()).zip(xr).zip(yr) {
                        *g += y * x;
                        *b += y;
                    }
                }
            });
            let db = dg.split_off(d);
            if let Some(node) = node_g {
                grads.register::<Flex>(node.id, tensor(dg, &[d]));
            }
            if let Some(node) = node_b {
                grads.register::<Flex>(node.id, tensor(db, &[d]));
            }
        }
    }
}

/// Rows per block of [`column_sums`].
const SUM_ROWS: usize = 64;

/// `sets` sums of `d` values each over the rows of a `[rows, d]` pass: `add(r0, r1, acc)` adds
/// rows `r0..r1` into `acc` (`sets * d` zeros to start), for blocks of [`SUM_ROWS`] rows in
/// parallel; the blocks' sums are then added in block order, so the result is the same on any
/// thread count.
fn column_sums(d: usize, sets: usize, rows: usize, add: impl Fn(usize, usize, &mut [f32]) + Sync + Send) -> Vec<f32> {
    let blocks = rows.div_ceil(SUM_ROWS);
    let block = |b: usize| {
        let mut acc = vec![0.0f32; sets * d];
        add(b * SUM_ROWS, ((b + 1) * SUM_ROWS).min(rows), &mut acc);
        acc
    };
    let parts: Vec<Vec<f32>> = if rows * d >= 1 << 16 { (0..blocks).into_par_iter().map(block).collect() } else { (0..blocks).map(block).collect() };
    let mut total = vec![0.0f32; sets * d];
    for part in parts {
        total.iter_mut().zip(part).for_each(|(t, v)| *t += v);
    }
    total
}

/// The mean of `x` and `1 / sqrt(var + eps)` of its biased variance (two passes).
fn mean_rstd(x: &[f32], eps: f64) -> (f32, f32) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    (mean, 1.0 / (var + eps as f32).sqrt())
}

/// The layer norm's output, its normalized input and each row's `1 / sqrt(var + eps)`.
fn layer_norm_forward(x: &FlexTensor, gamma: &FlexTensor, beta: &FlexTensor, eps: f64) -> (FlexTensor, FlexTensor, Vec<f32>) {
    let (dims, cols) = shape_of(x);
    let (xd, gd, bd) = (data(x), data(gamma), data(beta));
    let d = cols.max(1);
    assert!(gd.len() == d && bd.len() == d && xd.len() % d == 0, "layer norm: gamma and beta must match the last dimension");
    let rows = xd.len() / d;
    let (mut y, mut xhat, mut rstd) = (zeros(xd.len()), zeros(xd.len()), vec![0.0f32; rows]);
    let per_rows = rows_per_piece(d);
    y.par_chunks_mut(per_rows * d).zip(xhat.par_chunks_mut(per_rows * d)).zip(rstd.par_chunks_mut(per_rows).zip(xd.par_chunks(per_rows * d))).for_each(|((yp, hp), (rp, xp))| {
        for (((yr, hr), r), xr) in yp.chunks_mut(d).zip(hp.chunks_mut(d)).zip(rp.iter_mut()).zip(xp.chunks(d)) {
            let (mean, rs) = mean_rstd(xr, eps);
            *r = rs;
            for ((((o, h), &v), &g), &b) in yr.iter_mut().zip(hr.iter_mut()).zip(xr).zip(gd.iter()).zip(bd.iter()) {
                *h = (v - mean) * rs;
                *o = *h * g + b;
            }
        }
    });
    (tensor(y, &dims), tensor(xhat, &dims), rstd)
}

/// The sizes of a group norm of `x [B, C, ..]`: channels, values per channel of one sample
/// (the product of the trailing dimensions), channels per group.
fn group_sizes(x: &FlexTensor, gamma_len: usize, groups: usize) -> (usize, usize, usize) {
    let dims = x.layout().shape();
    assert!(dims.len() >= 2, "group norm: the input needs a channel dimension");
    let c = dims[1];
    let plane = dims[2..].iter().product::<usize>();
    assert!(groups > 0 && c % groups == 0 && gamma_len == c, "group norm: {c} channels, {groups} groups, {gamma_len} scales");
    (c, plane, c / groups)
}

/// The group norm's output, its normalized input and each (sample, group)'s
/// `1 / sqrt(var + eps)`, one group of one sample per parallel task (a contiguous run of
/// `channels / groups * plane` values).
fn group_norm_forward(x: &FlexTensor, gamma: &FlexTensor, beta: &FlexTensor, groups: usize, eps: f64) -> (FlexTensor, FlexTensor, Vec<f32>) {
    let (dims, _) = shape_of(x);
    let (xd, gd, bd) = (data(x), data(gamma), data(beta));
    let (_, plane, cg) = group_sizes(x, gd.len(), groups);
    let (len, p) = ((cg * plane).max(1), plane.max(1));
    let slabs = xd.len() / len;
    let (mut y, mut xhat, mut rstd) = (zeros(xd.len()), zeros(xd.len()), vec![0.0f32; slabs]);
    y.par_chunks_mut(len).zip(xhat.par_chunks_mut(len)).zip(rstd.par_iter_mut().zip(xd.par_chunks(len))).enumerate().for_each(|(s, ((ys, hs), (r, xs)))| {
        let (mean, rs) = mean_rstd(xs, eps);
        *r = rs;
        let first = (s % groups) * cg;
        for (j, ((yc, hc), xc)) in ys.chunks_mut(p).zip(hs.chunks_mut(p)).zip(xs.chunks(p)).enumerate() {
            let (g, b) = (gd[first + j], bd[first + j]);
            for ((o, h), &v) in yc.iter_mut().zip(hc.iter_mut()).zip(xc) {
                *h = (v - mean) * rs;
                *o = *h * g + b;
            }
        }
    });
    (tensor(y, &dims), tensor(xhat, &dims), rstd)
}

#[derive(Debug)]
struct GroupNormBackward;

impl Backward<Flex, 3> for GroupNormBackward {
    /// The normalized input, each (sample, group)'s `1 / sqrt(var + eps)`, gamma, the groups.
    type State = (FlexTensor, Vec<f32>, FlexTensor, usize);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_g, node_b] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let (xhat, rstd, gamma, groups) = ops.state;
        let (xh, gd, dyd) = (data(&xhat), data(&gamma), data(&dy));
        let (c, plane, cg) = group_sizes(&xhat, gd.len(), groups);
        let (dims, _) = shape_of(&xhat);
        let len = (cg * plane).max(1);
        let p = plane.max(1);
        // Per (sample, group): dx = rstd * (dxhat - mean(dxhat) - xhat * mean(dxhat * xhat)),
        // dxhat = dy * gamma[c]; and the group's channels' sums of dy * xhat and dy.
        let sums: Vec<Vec<f32>> = xh
            .par_chunks(len)
            .zip(dyd.par_chunks(len))
            .enumerate()
            .map(|(s, (xs, gs))| {
                let first = (s % groups) * cg;
                let mut acc = vec![0.0f32; 2 * cg];
                let (mut s1, mut s2) = (0.0f32, 0.0f32);
                for (j, (xc, yc)) in xs.chunks(p).zip(gs.chunks(p)).enumerate() {
                    let gm = gd[first + j];
                    let (mut sx, mut sy) = (0.0f32, 0.0f32);
                    for (&x, &g) in xc.iter().zip(yc) {
                        sx += g * x;
                        sy += g;
                    }
                    acc[j] = sx;
                    acc[cg + j] = sy;
                    s1 += sy * gm;
                    s2 += sx * gm;
                }
                acc.push(s1 / len as f32);
                acc.push(s2 / len as f32);
                acc
            })
            .collect();
        if let Some(node) = node_x {
            let mut dx = zeros(xh.len());
            dx.par_chunks_mut(len).zip(xh.par_chunks(len).zip(dyd.par_chunks(len))).enumerate().for_each(|(s, (ds, (xs, gs)))| {
                let first = (s % groups) * cg;
                let (m1, m2, rs) = (sums[s][2 * cg], sums[s][2 * cg + 1], rstd[s]);
                for (j, ((dc, xc), yc)) in ds.chunks_mut(p).zip(xs.chunks(p)).zip(gs.chunks(p)).enumerate() {
                    let gm = gd[first + j];
                    for ((o, &x), &g) in dc.iter_mut().zip(xc).zip(yc) {
                        *o = rs * (g * gm - m1 - x * m2);
                    }
                }
            });
            grads.register::<Flex>(node.id, tensor(dx, &dims));
        }
        if node_g.is_some() || node_b.is_some() {
            // Summed over the samples in order: the same on any thread count.
            let (mut dg, mut db) = (vec![0.0f32; c], vec![0.0f32; c]);
            for (s, acc) in sums.iter().enumerate() {
                let first = (s % groups) * cg;
                for j in 0..cg {
                    dg[first + j] += acc[j];
                    db[first + j] += acc[cg + j];
                }
            }
            if let Some(node) = node_g {
                grads.register::<Flex>(node.id, tensor(dg, &[c]));
            }
            if let Some(node) = node_b {
                grads.register::<Flex>(node.id, tensor(db, &[c]));
            }
        }
    }
}

#[derive(Debug)]
struct LinearBackward;

impl Backward<Flex, 3> for LinearBackward {
    type State = (FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let (x, w) = ops.state;
        let (xd, wd, dyd) = (data(&x), data(&w), data(&dy));
        let (d_in, d_out) = (w.layout().shape()[0], w.layout().shape()[1]);
        let rows = xd.len() / d_in.max(1);
        if let Some(node) = node_x {
            // dx [rows, in] = dy [rows, out] @ w^T [out, in]
            let dx = crate::conv::matmul_new(rows, d_in, d_out, (&dyd, 1, d_out as isize), (&wd, d_out as isize, 1), true);
            grads.register::<Flex>(node.id, tensor(dx, &[rows, d_in]));
        }
        if let Some(node) = node_w {
            // dw [in, out] = x^T [in, rows] @ dy [rows, out]
            let dw = crate::conv::matmul_new(d_in, d_out, rows, (&xd, d_in as isize, 1), (&dyd, 1, d_out as isize), true);
            grads.register::<Flex>(node.id, tensor(dw, &[d_in, d_out]));
        }
        if let Some(node) = node_b {
            let db = column_sums(d_out, 1, rows, |r0, r1, db| {
                for row in dyd[r0 * d_out..r1 * d_out].chunks(d_out.max(1)) {
                    db.iter_mut().zip(row).for_each(|(d, v)| *d += v);
                }
            });
            grads.register::<Flex>(node.id, tensor(db, &[d_out]));
        }
    }
}

fn linear_forward(x: &FlexTensor, weight: &FlexTensor, bias: &FlexTensor) -> FlexTensor {
    let ws = weight.layout().shape();
    let (d_in, d_out) = (ws[0], ws[1]);
    let (xd, wd, bd) = (data(x), data(weight), data(bias));
    assert!(xd.len() % d_in.max(1) == 0 && bd.len() == d_out, "linear: x, weight and bias do not fit together");
    let rows = xd.len() / d_in.max(1);
    // The bias in every row: an output large enough for `zeros` to clear it on the workers is
    // filled there too, a smaller one copied row by row on this thread (no zeroing pass, no fork).
    let mut y;
    if rows * d_out >= crate::conv::PARALLEL_MIN {
        y = zeros(rows * d_out);
        y.par_chunks_mut(SUM_ROWS * d_out.max(1)).for_each(|rows| rows.chunks_mut(d_out.max(1)).for_each(|row| row.copy_from_slice(&bd)));
    } else {
        y = Vec::with_capacity(rows * d_out);
        (0..rows).for_each(|_| y.extend_from_slice(&bd));
    }
    crate::conv::matmul(&mut y, true, rows, d_out, d_in, (&xd, 1, d_in as isize), (&wd, 1, d_out as isize), true);
    tensor(y, &[rows, d_out])
}

#[derive(Debug)]
struct DropoutBackward;

impl Backward<Flex, 1> for DropoutBackward {
    type State = (f64, u64, u64);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        if let Some(node) = node {
            let (p, seed, offset) = ops.state;
            grads.register::<Flex>(node.id, apply_mask(dy, p, seed, offset));
        }
    }
}

/// The dropout mask's draw for element `i` under `key`: two rounds of a 32-bit
/// multiply-xorshift hash (an avalanche mixer) with the key's halves mixed in between, so every
/// element's draw is a function of its position and the seed alone, computed lane by lane.
#[inline(always)]
pub(crate) fn mask_draw(i: u32, key: (u32, u32)) -> u32 {
    let mix = |mut h: u32| {
        h ^= h >> 16;
        h = h.wrapping_mul(0x7FEB_352D);
        h ^= h >> 15;
        h = h.wrapping_mul(0x846C_A68B);
        h ^ (h >> 16)
    };
    mix(mix(i.wrapping_mul(0x9E37_79B9) ^ key.0) ^ key.1)
}

/// `x` times the mask of `(p, seed)`: element `i` is kept (and scaled by `1 / (1 - p)`) when the
/// top 24 bits of [`mask_draw`]`(i)` fall below `(1 - p) 2^24`, so the mask depends on the seed
/// and the position only, whatever the thread count. Mask values repeat every `2^32` elements.
/// The mask's constants for drop probability `p` and `seed`: the keep threshold on a 24-bit
/// draw, the scale of kept values and the hash key.
pub(crate) fn mask_constants(p: f64, seed: u64) -> (u32, f32, (u32, u32)) {
    let keep = 1.0 - p;
    let threshold = (keep * 16_777_216.0).round() as u32;
    let scale = (1.0 / keep) as f32;
    // The key: the seed through SplitMix64, so nearby seeds give unrelated keys.
    let k = mimic_core::rng::SplitMix64::new(seed).next_u64();
    (threshold, scale, (k as u32, (k >> 32) as u32))
}

/// The mask of elements `offset..offset + n` as values (`scale` or 0), as [`apply_mask`]
/// multiplies them in.
fn mask_values(n: usize, p: f64, seed: u64, offset: u64) -> Vec<f32> {
    let (threshold, scale, key) = mask_constants(p, seed);
    (0..n).map(|i| if (mask_draw(offset.wrapping_add(i as u64) as u32, key) >> 8) < threshold { scale } else { 0.0 }).collect()
}

/// The mask's factor for the element whose draw index is `i`: `scale` where its 24-bit draw
/// falls below `threshold`, else 0 (branch-free, so the loops using it vectorize).
#[inline(always)]
pub(crate) fn mask_factor(i: u32, threshold: u32, scale: f32, key: (u32, u32)) -> f32 {
    f32::from(u8::from((mask_draw(i, key) >> 8) < threshold)) * scale
}

fn apply_mask(x: FlexTensor, p: f64, seed: u64, offset: u64) -> FlexTensor {
    let (threshold, scale, key) = mask_constants(p, seed);
    map_in_place(
        x,
        // Branch-free, the constants captured by value: written with a branch and the constants
        // captured by reference, the loop compiled to scalar code, 5-6x slower (AVX-512).
        #[inline(always)]
        move |values, at| {
            // The draw's index is 32-bit: it wraps for tensors of more than 2^32 values.
            let base = (offset.wrapping_add(at as u64)) as u32;
            for (i, v) in values.iter_mut().enumerate() {
                *v *= mask_factor(base.wrapping_add(i as u32), threshold, scale, key);
            }
        },
    )
}

#[derive(Debug)]
struct ReluBackward;

impl Backward<Flex, 1> for ReluBackward {
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        if let Some(node) = node {
            let y = data(&ops.state);
            let dx = map_in_place(
                dy,
                #[inline(always)]
                |d, at| d.iter_mut().zip(&y[at..]).for_each(|(d, &y)| *d = if y.is_nan() || y > 0.0 { *d } else { 0.0 }),
            );
            grads.register::<Flex>(node.id, dx);
        }
    }
}

/// Values per parallel piece of an element-wise pass.
const MAP_PIECE: usize = 1 << 14;

/// `f(piece, offset)` over pieces of `x`'s values (the piece starting at value `offset`),
/// changing them in place: in `x`'s own storage when it is contiguous and not shared, else in a
/// contiguous copy. Pieces run in parallel on large tensors, each vectorized.
fn map_in_place(x: FlexTensor, f: impl Fn(&mut [f32], usize) + Sync + Send) -> FlexTensor {
    let n = x.layout().num_elements();
    let mut x = if x.is_unique() && matches!(x.layout().contiguous_offsets(), Some((0, end)) if end == n) {
        x
    } else {
        tensor(data(&x).into_owned(), &shape_of(&x).0)
    };
    let values = &mut x.storage_mut::<f32>()[..n];
    let run = |(i, piece): (usize, &mut [f32])| crate::simd::vectorized(#[inline(always)] || f(piece, i * MAP_PIECE));
    if n >= 4 * MAP_PIECE {
        values.par_chunks_mut(MAP_PIECE).enumerate().for_each(run);
    } else {
        values.chunks_mut(MAP_PIECE).enumerate().for_each(run);
    }
    x
}

/// ReLU, NaN kept: `x` if it is NaN or positive, else 0.
fn relu_forward(x: FlexTensor) -> FlexTensor {
    map_in_place(
        x,
        #[inline(always)]
        |v, _| v.iter_mut().for_each(|v| *v = if v.is_nan() || *v > 0.0 { *v } else { 0.0 }),
    )
}

#[derive(Debug)]
struct SoftmaxBackward;

impl Backward<Flex, 1> for SoftmaxBackward {
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        if let Some(node) = node {
            grads.register::<Flex>(node.id, softmax_backward(&ops.state, &dy));
        }
    }
}

/// Rows per parallel piece: enough values that a piece is worth a thread.
fn rows_per_piece(cols: usize) -> usize {
    (1usize << 15).div_ceil(cols.max(1)).max(1)
}

fn shape_of(t: &FlexTensor) -> (Vec<usize>, usize) {
    let dims: Vec<usize> = t.layout().shape().iter().copied().collect();
    let cols = dims.last().copied().unwrap_or(1);
    (dims, cols)
}

fn softmax_forward(x: &FlexTensor) -> FlexTensor {
    let (dims, cols) = shape_of(x);
    let xd = data(x);
    let mut y = zeros(xd.len());
    let per = rows_per_piece(cols) * cols.max(1);
    y.par_chunks_mut(per).zip(xd.par_chunks(per)).for_each(|(yp, xp)| {
        for (yr, xr) in yp.chunks_mut(cols.max(1)).zip(xp.chunks(cols.max(1))) {
            let max = xr.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut sum = 0.0f32;
            for (o, &v) in yr.iter_mut().zip(xr) {
                *o = (v - max).exp();
                sum += *o;
            }
            yr.iter_mut().for_each(|o| *o /= sum);
        }
    });
    tensor(y, &dims)
}

fn softmax_backward(y: &FlexTensor, dy: &FlexTensor) -> FlexTensor {
    let (dims, cols) = shape_of(y);
    let (yd, dyd) = (data(y), data(dy));
    assert_eq!(yd.len(), dyd.len(), "softmax backward: gradient and output differ in size");
    let mut dx = zeros(yd.len());
    let per = rows_per_piece(cols) * cols.max(1);
    dx.par_chunks_mut(per).zip(yd.par_chunks(per).zip(dyd.par_chunks(per))).for_each(|(dp, (yp, gp))| {
        for ((dr, yr), gr) in dp.chunks_mut(cols.max(1)).zip(yp.chunks(cols.max(1))).zip(gp.chunks(cols.max(1))) {
            let dot: f32 = yr.iter().zip(gr).map(|(a, b)| a * b).sum();
            for ((d, &yv), &gv) in dr.iter_mut().zip(yr).zip(gr) {
                *d = yv * (gv - dot);
            }
        }
    });
    tensor(dx, &dims)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_near, values};
    use burn::tensor::activation::softmax;
    use burn::tensor::{Device, Distribution, TensorData};

    /// Checks `ours` against `theirs`, both computed from the input `x`: the outputs, and `x`'s
    /// gradients for the upstream gradient `up`; returns both backward passes.
    fn forward_and_dx_near(ours: Tensor<3>, theirs: Tensor<3>, x: &Tensor<3>, up: Tensor<3>) -> (burn::tensor::Gradients, burn::tensor::Gradients) {
        let ga = (ours.clone() * up.clone()).sum().backward();
        let gb = (theirs.clone() * up).sum().backward();
        assert_near(&values(ours), &values(theirs), "forward");
        assert_near(&values(x.grad(&ga).expect("dx")), &values(x.grad(&gb).expect("dx")), "dx");
        (ga, gb)
    }

    /// A parameter's gradients in the two backward passes agree.
    fn param_grad_near<const D: usize>(p: &burn::module::Param<Tensor<D>>, ga: &burn::tensor::Gradients, gb: &burn::tensor::Gradients, what: &str) {
        assert_near(&values(p.grad(ga).expect("gradient")), &values(p.grad(gb).expect("gradient")), what);
    }

    fn assert_close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len());
        let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-6, "{what}: worst difference {worst}");
    }

    /// Values and gradients match burn's softmax, on a small tensor and one large enough to be
    /// split across threads, with masked (-inf) entries as attention's key padding makes them.
    #[test]
    fn matches_burns_softmax_and_its_gradient() {
        for shape in [[2, 3, 5], [4, 40, 300]] {
            let device = Device::flex().autodiff();
            device.seed(5);
            let base = Tensor::<3>::random(shape, Distribution::Normal(0.0, 3.0), &device);
            // Every fifth entry masked, never a row's first.
            let n: usize = shape.iter().product();
            let mask: Vec<bool> = (0..n).map(|i| i % shape[2] != 0 && i % 5 == 2).collect();
            let mask = Tensor::<3, burn::tensor::Bool>::from_data(TensorData::new(mask, shape), &device);
            let x = base.mask_fill(mask, f32::NEG_INFINITY).require_grad();
            let up = Tensor::<3>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let ours = softmax_last(x.clone());
            let theirs = softmax(x.clone(), 2);
            let ga = (ours.clone() * up.clone()).sum().backward();
            let gb = (theirs.clone() * up).sum().backward();
            assert_close(&values(ours.clone()), &values(theirs), "values");
            assert!(values(ours).iter().all(|v| v.is_finite()), "a masked entry gives 0, not NaN");
            // Relative to the largest gradient: the two sum `y * dy` over a row in different
            // orders, and the inputs differ from run to run (tests running beside this one draw
            // from the same device generator), so an absolute 1e-6 failed on one draw in CI.
            assert_near(&values(x.grad(&ga).expect("dx")), &values(x.grad(&gb).expect("dx")), "gradients");
        }
    }

    /// Our ReLU equals burn's, forward and gradient, on a tensor large enough to run in parallel
    /// pieces and on a small one; NaN passes (value and gradient); an input used again after the
    /// ReLU (its storage shared) is left as it was.
    #[test]
    fn relu_matches_burns_and_leaves_shared_inputs_alone() {
        let device = Device::flex().autodiff();
        device.seed(4);
        for shape in [[3, 7], [300, 1000]] {
            let x = Tensor::<2>::random(shape, Distribution::Normal(0.0, 1.0), &device).require_grad();
            let up = Tensor::<2>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let before = values(x.clone());
            let ours = relu(x.clone() * 1.0);
            let theirs = burn::tensor::activation::relu(x.clone() * 1.0);
            let ga = (ours.clone() * up.clone()).sum().backward();
            let gb = (theirs.clone() * up).sum().backward();
            assert!(values(ours) == values(theirs), "{shape:?}: values");
            assert!(values(x.grad(&ga).expect("dx")) == values(x.grad(&gb).expect("dx")), "{shape:?}: gradients");
            // `x` itself (shared: the test still holds it) through the ReLU, then read again.
            let _ = relu(x.clone());
            assert!(values(x) == before, "{shape:?}: the input changed");
        }
        let x = Tensor::<1>::from_data(TensorData::from([f32::NAN, -1.0, 0.0, 2.0]), &device).require_grad();
        let y = relu(x.clone());
        let g = values(x.grad(&(y.clone() * 3.0).sum().backward()).expect("dx"));
        let y = values(y);
        assert!(y[0].is_nan() && y[1..] == [0.0, 0.0, 2.0], "values {y:?}");
        assert!(g == [3.0, 0.0, 0.0, 3.0], "gradient {g:?}");
    }

    /// The mask depends on the seed and the element's position only: one worker thread and the
    /// whole pool draw the same one, across many pieces.
    #[test]
    fn dropout_mask_is_the_same_on_any_thread_count() {
        let device = Device::flex();
        let x = Tensor::<2>::ones([37, 1000], &device);
        let on_pool = values(dropout_mask(x.clone(), 0.3, 11));
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
        let on_one = one.install(|| values(dropout_mask(x, 0.3, 11)));
        assert!(on_pool == on_one, "the mask changed with the thread count");
        // Each piece keeps about 70%.
        for piece in on_pool.chunks(MAP_PIECE) {
            let kept = piece.iter().filter(|&&v| v != 0.0).count() as f64 / piece.len() as f64;
            assert!((kept - 0.7).abs() < 0.05, "a piece kept {kept}");
        }
        // Neighbours and seeds are independent: an element and the next one, and an element under
        // two seeds, are both kept with probability 0.7^2 = 0.49 (37000 pairs: sd 0.0026).
        let other = values(dropout_mask(Tensor::<2>::ones([37, 1000], &device), 0.3, 12));
        let both = |a: &[f32], b: &[f32]| a.iter().zip(b).filter(|&(&x, &y)| x != 0.0 && y != 0.0).count() as f64 / a.len().min(b.len()) as f64;
        let next = both(&on_pool, &on_pool[1..]);
        assert!((next - 0.49).abs() < 0.015, "an element and the next kept together {next}");
        let seeds = both(&on_pool, &other);
        assert!((seeds - 0.49).abs() < 0.015, "seeds 11 and 12 kept together {seeds}");
    }

    /// Our linear layer's output and its three gradients match burn's `Linear`, for a row count
    /// that splits across threads and one that does not, a weight gradient wide enough for the
    /// column split (its buffer written only by the product), and an output large enough for the
    /// parallel bias fill.
    #[test]
    fn linear_matches_burns_forward_and_gradients() {
        for (b, l, d_in, d_out) in [(2, 3, 5, 4), (8, 40, 64, 96), (4, 50, 8, 512), (8, 64, 32, 600)] {
            let device = Device::flex().autodiff();
            device.seed(9);
            let layer = burn::nn::LinearConfig::new(d_in, d_out).init(&device);
            let x = Tensor::<3>::random([b, l, d_in], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let up = Tensor::<3>::random([b, l, d_out], Distribution::Normal(0.0, 1.0), &device);
            let (ga, gb) = forward_and_dx_near(linear(&layer, x.clone()), layer.forward(x.clone()), &x, up);
            param_grad_near(&layer.weight, &ga, &gb, "dw");
            param_grad_near(layer.bias.as_ref().expect("bias"), &ga, &gb, "db");
        }
    }

    /// The layer norm's output and its three gradients match burn's `LayerNorm`, for a row count
    /// that splits across threads and one that does not.
    #[test]
    fn layer_norm_matches_burns_forward_and_gradients() {
        for (b, l, d) in [(2, 3, 5), (8, 60, 256)] {
            let device = Device::flex().autodiff();
            device.seed(4);
            let mut ln = burn::nn::LayerNormConfig::new(d).with_epsilon(1e-5).init(&device);
            ln.gamma = burn::module::Param::from_tensor(Tensor::random([d], Distribution::Normal(1.0, 0.3), &device));
            let x = (Tensor::<3>::random([b, l, d], Distribution::Normal(0.5, 2.0), &device)).require_grad();
            let up = Tensor::<3>::random([b, l, d], Distribution::Normal(0.0, 1.0), &device);
            let (ga, gb) = forward_and_dx_near(layer_norm(&ln, x.clone(), 1e-5), ln.forward(x.clone()), &x, up);
            param_grad_near(&ln.gamma, &ga, &gb, "dgamma");
            param_grad_near(ln.beta.as_ref().expect("beta"), &ga, &gb, "dbeta");
        }
    }

    /// The group norm's output and its three gradients match burn's `GroupNorm`, for one group,
    /// several, and a size that splits across threads.
    #[test]
    fn group_norm_matches_burns_forward_and_gradients() {
        for (shape, groups) in [([2, 6, 3, 5], 3), ([8, 16, 24, 32], 1), ([4, 32, 6, 8], 2)] {
            let device = Device::flex().autodiff();
            device.seed(5);
            let c = shape[1];
            let mut gn = burn::nn::GroupNormConfig::new(groups, c).init(&device);
            gn.gamma = Some(burn::module::Param::from_tensor(Tensor::random([c], Distribution::Normal(1.0, 0.3), &device)));
            gn.beta = Some(burn::module::Param::from_tensor(Tensor::random([c], Distribution::Normal(0.0, 0.3), &device)));
            let x = Tensor::<4>::random(shape, Distribution::Normal(0.5, 2.0), &device).require_grad();
            let up = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let ours = group_norm(&gn, x.clone());
            let theirs = gn.forward(x.clone());
            let ga = (ours.clone() * up.clone()).sum().backward();
            let gb = (theirs.clone() * up).sum().backward();
            assert_near(&values(ours), &values(theirs), "forward");
            assert_near(&values(x.grad(&ga).expect("dx")), &values(x.grad(&gb).expect("dx")), "dx");
            param_grad_near(gn.gamma.as_ref().expect("gamma"), &ga, &gb, "dgamma");
            param_grad_near(gn.beta.as_ref().expect("beta"), &ga, &gb, "dbeta");
        }
    }

    /// Without autodiff the same values come back.
    #[test]
    fn inference_device_gives_the_same_values() {
        let device = Device::flex();
        let x = Tensor::<2>::from_data(TensorData::from([[1.0f32, 2.0, 3.0], [0.0, 0.0, f32::NEG_INFINITY]]), &device);
        let y = values(softmax_last(x));
        let e = [1.0f32.exp(), 2.0f32.exp(), 3.0f32.exp()];
        let s: f32 = e.iter().sum();
        assert_close(&y, &[e[0] / s, e[1] / s, e[2] / s, 0.5, 0.5, 0.0], "values");
    }
}
