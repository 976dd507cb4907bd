//! Our own 2-D convolution for the image backbones: im2col + one matrix product per group of
//! images on the forward pass, and a backward pass that computes the weight gradient as
//! `dY @ cols^T` and the input gradient as `col2im(W^T @ dY)`, a frozen batch norm's scale applied
//! to the product's output ([`conv2d_scaled`]). Stride-1 convolutions over wide rows (a ResNet's
//! first two stages) skip the column matrix: they run as one product per kernel tap over the
//! zero-padded image read in place (see `shifted`).
//!
//! burn-flex's generic convolution converts every input to NHWC on one thread, multiplies in tiles
//! of 512 output pixels and, through burn's default backward, computes the weight gradient as a
//! convolution with the batch as channels and the output map as the kernel: a product with 9
//! columns for a 3x3 kernel. That made ACT's ResNet the larger part of a training step. This op
//! keeps the tensors NCHW, runs groups of images across the worker threads (or threads the
//! product itself when there are fewer groups than threads) and uses the same `gemm` crate for
//! the products.
//!
//! It is a burn backend extension with a hand-written backward for `Autodiff<Flex>`; models call
//! it through [`conv2d`], [`conv2d_scaled`] or [`conv2d_module`], which take and return ordinary
//! tensors. Only f32 is supported, the dtype every mimic model uses. The one unsafe call is
//! `gemm::gemm`, with its operands' bounds asserted before it.
#![allow(unsafe_code)]

use std::borrow::Cow;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Flex, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

/// The convolution as a backend operation (flex, with or without autodiff).
#[backend_extension(Flex, Autodiff)]
pub trait ConvOps: Backend {
    /// `x [B, C_in, H, W]`, `weight [C_out, C_in, kh, kw]`, `scale` and `bias [C_out]` -> `[B,
    /// C_out, H_out, W_out]`: the convolution's output channel `c` times `scale[c]` plus
    /// `bias[c]`, the same `stride` and zero `padding` on both axes. `scale` is a constant (a
    /// frozen batch norm's): it gets no gradient.
    fn mimic_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, scale: FloatTensor<Self>, bias: FloatTensor<Self>, stride: usize, padding: usize) -> FloatTensor<Self>;
}

/// A 2-D convolution with bias, the same stride and zero padding on both axes, no dilation or
/// groups.
///
/// Shapes: x `[B, C_in, H, W]`, weight `[C_out, C_in, kh, kw]`, bias `[C_out]` -> `[B, C_out,
/// (H + 2 padding - kh) / stride + 1, (W + 2 padding - kw) / stride + 1]`.
pub fn conv2d(x: Tensor<4>, weight: Tensor<4>, bias: Tensor<1>, stride: usize, padding: usize) -> Tensor<4> {
    let scale = bias.ones_like().detach();
    conv2d_scaled(x, weight, scale, bias, stride, padding)
}

/// [`conv2d`] with each output channel `c` multiplied by the constant `scale[c]` before the bias
/// is added: a convolution and the frozen batch norm after it in one pass, without scaling the
/// weight (which, at inference, would read and write every weight on every call).
pub fn conv2d_scaled(x: Tensor<4>, weight: Tensor<4>, scale: Tensor<1>, bias: Tensor<1>, stride: usize, padding: usize) -> Tensor<4> {
    if !crate::fast_on(&x.device()) {
        return conv2d_scaled_burn(x, weight, scale, bias, stride, padding);
    }
    Tensor::from_dispatch(<burn::backend::Dispatch as ConvOps>::mimic_conv2d(x.into_dispatch(), weight.into_dispatch(), scale.detach().into_dispatch(), bias.into_dispatch(), stride, padding))
}

/// [`conv2d_scaled`] in burn's own ops (any device): burn's convolution, then the constant
/// per-channel scale and the bias.
pub fn conv2d_scaled_burn(x: Tensor<4>, weight: Tensor<4>, scale: Tensor<1>, bias: Tensor<1>, stride: usize, padding: usize) -> Tensor<4> {
    let [c_out, ..] = weight.dims();
    let y = burn::tensor::module::conv2d(x, weight, None, burn::tensor::ops::ConvOptions::new([stride, stride], [padding, padding], [1, 1], 1));
    y * scale.detach().reshape([1, c_out, 1, 1]) + bias.reshape([1, c_out, 1, 1])
}

/// Runs a burn `Conv2d` module through [`conv2d`], optionally followed by a per-channel affine map
/// `y * scale + shift` (a frozen batch norm, `scale` constant) applied in the same pass. A module this op
/// does not cover (dilation, groups, unequal strides or padding) runs through burn's own
/// convolution and the affine map after it.
///
/// Shapes: x `[B, C_in, H, W]`, scale and shift `[C_out]` -> `[B, C_out, H_out, W_out]`.
pub fn conv2d_module(conv: &Conv2d, x: Tensor<4>, affine: Option<(Tensor<1>, Tensor<1>)>) -> Tensor<4> {
    let pad = match conv.padding {
        PaddingConfig2d::Explicit(t, l, b, r) if t == l && t == b && t == r => Some(t),
        PaddingConfig2d::Valid => Some(0),
        _ => None,
    };
    let plain = conv.dilation == [1, 1] && conv.groups == 1 && conv.stride[0] == conv.stride[1];
    let w = conv.weight.val();
    let [c_out, ..] = w.dims();
    match (pad, plain) {
        (Some(pad), true) => {
            let device = w.device();
            let bias = conv.bias.as_ref().map(|b| b.val());
            let (scale, bias) = match affine {
                Some((scale, shift)) => {
                    let bias = match bias {
                        Some(b) => b * scale.clone() + shift,
                        None => shift,
                    };
                    (scale, bias)
                }
                None => (Tensor::ones([c_out], &device), bias.unwrap_or_else(|| Tensor::zeros([c_out], &device))),
            };
            conv2d_scaled(x, w, scale, bias, conv.stride[0], pad)
        }
        _ => {
            let y = conv.forward(x);
            match affine {
                Some((scale, shift)) => y * scale.reshape([1, c_out, 1, 1]) + shift.reshape([1, c_out, 1, 1]),
                None => y,
            }
        }
    }
}

impl ConvOps for Flex {
    fn mimic_conv2d(x: FlexTensor, weight: FlexTensor, scale: FlexTensor, bias: FlexTensor, stride: usize, padding: usize) -> FlexTensor {
        forward(&x, &weight, &scale, &bias, stride, padding)
    }
}

impl<C: CheckpointStrategy> ConvOps for Autodiff<Flex, C> {
    fn mimic_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, scale: FloatTensor<Self>, bias: FloatTensor<Self>, stride: usize, padding: usize) -> FloatTensor<Self> {
        // The scale is a constant: not a parent of the output in the graph.
        let scale = scale.into_primitive();
        let (x, gx) = x.into_parts();
        let (weight, gw) = weight.into_parts();
        let (bias, gb) = bias.into_parts();
        let out = forward(&x, &weight, &scale, &bias, stride, padding);
        match ConvBackward.prepare::<C>([gx, gw, gb]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((x, weight, scale, stride, padding), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}

#[derive(Debug)]
struct ConvBackward;

impl Backward<Flex, 3> for ConvBackward {
    type State = (FlexTensor, FlexTensor, FlexTensor, usize, usize);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let (x, w, scale, stride, padding) = ops.state;
        let g = backward(&x, &w, &scale, &dy, stride, padding, node_x.is_some(), node_w.is_some());
        if let (Some(node), Some(dx)) = (node_x, g.dx) {
            grads.register::<Flex>(node.id, dx);
        }
        if let (Some(node), Some(dw)) = (node_w, g.dw) {
            grads.register::<Flex>(node.id, dw);
        }
        if let Some(node) = node_b {
            grads.register::<Flex>(node.id, g.db);
        }
    }
}

mod winograd;

/// Where the 3x3 stride-1 convolutions use Winograd's algorithm ([`winograd`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Winograd {
    /// Where it applies and pays (the default): the maps too large for the direct products to
    /// stay in cache (see `winograd::pays`). At the 96x128 and 120x160 images of the shipped
    /// configs no convolution qualifies; at 480x640 every stage of a ResNet18 does.
    Auto,
    /// Wherever it applies (`MIMIC_WINOGRAD=1`).
    On,
    /// Nowhere: the direct products everywhere (`MIMIC_WINOGRAD=0`).
    Off,
}

/// 0: not yet read from the environment, then 1 + the [`Winograd`] mode.
static WINOGRAD: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

/// Whether this convolution runs through Winograd's algorithm, per the mode: `MIMIC_WINOGRAD`
/// (`0` off, `1` on, read once per process) or [`set_winograd`], else [`Winograd::Auto`].
fn winograd_on(g: &Geometry) -> bool {
    use std::sync::atomic::Ordering::Relaxed;
    let mut mode = WINOGRAD.load(Relaxed);
    if mode == 0 {
        mode = match std::env::var("MIMIC_WINOGRAD").as_deref() {
            Ok("0") => 3,
            Ok("1") => 2,
            _ => 1,
        };
        WINOGRAD.store(mode, Relaxed);
    }
    match mode {
        1 => winograd::applies(g) && winograd::pays(g),
        2 => winograd::applies(g),
        _ => false,
    }
}

/// Sets where Winograd's algorithm runs for this process: `mimic bench conv` times both paths in
/// one process with it. Set it before any convolution runs, not while one does: a forward pass
/// and its backward pass could otherwise take different paths (both correct, rounded
/// differently).
pub fn set_winograd(mode: Winograd) {
    let v = match mode {
        Winograd::Auto => 1,
        Winograd::On => 2,
        Winograd::Off => 3,
    };
    WINOGRAD.store(v, std::sync::atomic::Ordering::Relaxed);
}

/// For a convolution of `x [B, C_in, H, W]` with `weight [C_out, C_in, kh, kw]` at this stride
/// and padding: `None` where Winograd's algorithm does not apply, else whether
/// [`Winograd::Auto`] picks it.
pub fn winograd_choice(x: [usize; 4], weight: [usize; 4], stride: usize, padding: usize) -> Option<bool> {
    if !Geometry::fits(x[2], x[3], weight[2], weight[3], stride, padding) {
        return None;
    }
    let g = Geometry::from_dims(x, weight, stride, padding);
    winograd::applies(&g).then(|| winograd::pays(&g))
}

/// The geometry of one convolution.
#[derive(Debug, Clone, Copy)]
struct Geometry {
    batch: usize,
    c_in: usize,
    h: usize,
    w: usize,
    c_out: usize,
    kh: usize,
    kw: usize,
    stride: usize,
    pad: usize,
    ho: usize,
    wo: usize,
}

impl Geometry {
    fn new(x: &FlexTensor, w: &FlexTensor, stride: usize, pad: usize) -> Self {
        let xs = x.layout().shape();
        let ws = w.layout().shape();
        assert!(xs.num_dims() == 4 && ws.num_dims() == 4, "conv2d: x and weight must be 4-D");
        let (batch, c_in, h, wd) = (xs[0], xs[1], xs[2], xs[3]);
        let (c_out, kh, kw) = (ws[0], ws[2], ws[3]);
        assert_eq!(ws[1], c_in, "conv2d: the weight's input channels must match x's");
        assert!(Self::fits(h, wd, kh, kw, stride, pad), "conv2d: the kernel is larger than the padded input");
        Self::from_dims([batch, c_in, h, wd], [c_out, c_in, kh, kw], stride, pad)
    }

    /// Whether a `kh x kw` kernel at `stride` fits in an `h x w` input padded by `pad`.
    fn fits(h: usize, w: usize, kh: usize, kw: usize, stride: usize, pad: usize) -> bool {
        stride >= 1 && h + 2 * pad >= kh && w + 2 * pad >= kw
    }

    /// The geometry of `x [B, C_in, H, W]` and `weight [C_out, C_in, kh, kw]` (the kernel
    /// [`fits`](Self::fits)).
    fn from_dims([batch, c_in, h, w]: [usize; 4], [c_out, _, kh, kw]: [usize; 4], stride: usize, pad: usize) -> Self {
        Self { batch, c_in, h, w, c_out, kh, kw, stride, pad, ho: (h + 2 * pad - kh) / stride + 1, wo: (w + 2 * pad - kw) / stride + 1 }
    }

    /// Whether this convolution runs as [`shifted`] products instead of im2col: stride 1, and
    /// output rows wide enough that the padding columns the shifted products also compute (and
    /// drop) are at most a tenth of the work. In a ResNet at 120x160: the 3x3 convolutions of
    /// the first two stages.
    fn shifted(&self) -> bool {
        self.stride == 1 && self.kh * self.kw > 1 && 10 * (self.w + 2 * self.pad) <= 11 * self.wo
    }

    /// Rows of the column matrix: `C_in * kh * kw`.
    fn k(&self) -> usize {
        self.c_in * self.kh * self.kw
    }

    /// Output pixels per image.
    fn n(&self) -> usize {
        self.ho * self.wo
    }

    fn image(&self) -> usize {
        self.c_in * self.h * self.w
    }

    /// The output columns `lo..hi` whose input column `ox * stride + j - pad` lies inside the
    /// image.
    fn valid_cols(&self, j: usize) -> (usize, usize) {
        valid_outputs(self.w, self.wo, self.stride, self.pad, j)
    }

    /// Row `r = (c kh + i) kw + j` of the batch's column matrix `[C_in kh kw, B H_out W_out]`:
    /// for every image, channel `c` of `x [B, C_in, H, W]` shifted by kernel tap `(i, j)`.
    fn fill_row(&self, x: &[f32], r: usize, row: &mut [f32]) {
        let (n, s, p, hw) = (self.n(), self.stride, self.pad, self.h * self.w);
        let (c, i, j) = (r / (self.kh * self.kw), r / self.kw % self.kh, r % self.kw);
        let (lo, hi) = self.valid_cols(j);
        for (b, image_row) in row.chunks_mut(n).enumerate() {
            let plane = &x[b * self.image() + c * hw..][..hw];
            for (oy, out) in image_row.chunks_mut(self.wo).enumerate() {
                let iy = (oy * s + i) as isize - p as isize;
                if iy < 0 || iy >= self.h as isize {
                    out.fill(0.0);
                    continue;
                }
                let src = &plane[iy as usize * self.w..][..self.w];
                out[..lo].fill(0.0);
                out[hi..].fill(0.0);
                if s == 1 {
                    let start = lo + j - p;
                    out[lo..hi].copy_from_slice(&src[start..start + (hi - lo)]);
                } else if hi > lo {
                    // Every `s`-th input from the first valid output's, as the first of each
                    // `s` values (a form the compiler turns into vector shuffles) and the last
                    // one alone, since the row may end before its group does.
                    let (start, len) = (lo * s + j - p, hi - lo);
                    let groups = src[start..start + (len - 1) * s].chunks_exact(s).map(|g| g[0]);
                    out[lo..hi - 1].iter_mut().zip(groups).for_each(|(o, v)| *o = v);
                    out[hi - 1] = src[start + (len - 1) * s];
                }
            }
        }
    }

    /// The batch's column matrix `[C_in kh kw, B H_out W_out]` written over `cols`, rows filled
    /// in parallel when `parallel`.
    fn im2col(&self, x: &[f32], cols: &mut [f32], parallel: bool) {
        let width = self.batch * self.n();
        chunks(&mut cols[..self.k() * width], width, parallel, |r, row| self.fill_row(x, r, row));
    }

    /// The input gradient `[B, C_in, H, W]` from the column matrix's gradient `[C_in kh kw, B
    /// H_out W_out]`, written over `dx`: every entry added back onto the pixel it was read from,
    /// one `(image, channel)` plane per task, in parallel when `parallel`.
    fn col2im(&self, dcols: &[f32], dx: &mut [f32], parallel: bool) {
        let (n, s, p, hw) = (self.n(), self.stride, self.pad, self.h * self.w);
        let width = self.batch * n;
        let taps = self.kh * self.kw;
        // Each plane gathers `taps` rows of the column gradient: the work is that, not its size.
        let parallel = parallel && taps * self.batch * self.c_in * hw >= PARALLEL_MIN;
        let dx = &mut dx[..self.batch * self.c_in * hw];
        let planes = |(plane_index, plane): (usize, &mut [f32])| {
            let (b, c) = (plane_index / self.c_in, plane_index % self.c_in);
            plane.fill(0.0);
            for t in 0..taps {
                let (i, j) = (t / self.kw, t % self.kw);
                let (lo, hi) = self.valid_cols(j);
                let row = &dcols[(c * taps + t) * width + b * n..][..n];
                for oy in 0..self.ho {
                    let iy = (oy * s + i) as isize - p as isize;
                    if iy < 0 || iy >= self.h as isize {
                        continue;
                    }
                    let src = &row[oy * self.wo..][..self.wo];
                    let dst = &mut plane[iy as usize * self.w..][..self.w];
                    if s == 1 {
                        let start = lo + j - p;
                        dst[start..start + (hi - lo)].iter_mut().zip(&src[lo..hi]).for_each(|(d, v)| *d += v);
                    } else if hi > lo {
                        // As in `fill_row`: the first of each `s` values, the last one alone.
                        let (start, len) = (lo * s + j - p, hi - lo);
                        dst[start..start + (len - 1) * s].chunks_exact_mut(s).zip(&src[lo..hi - 1]).for_each(|(d, v)| d[0] += v);
                        dst[start + (len - 1) * s] += src[hi - 1];
                    }
                }
            }
        };
        if parallel {
            dx.par_chunks_mut(hw.max(1)).enumerate().for_each(planes);
        } else {
            dx.chunks_mut(hw.max(1)).enumerate().for_each(planes);
        }
    }
}

/// The outputs `lo..hi` (of `out_len`, `stride` apart over an axis of `len` inputs padded by
/// `pad`) whose window offset `j` reads input `o * stride + j - pad` inside the axis. Shared by
/// the convolution's column passes and [`crate::pool`].
pub(crate) fn valid_outputs(len: usize, out_len: usize, stride: usize, pad: usize, j: usize) -> (usize, usize) {
    let lo = pad.saturating_sub(j).div_ceil(stride).min(out_len);
    let hi = if len + pad > j { ((len + pad - j - 1) / stride + 1).min(out_len) } else { 0 };
    (lo, hi.max(lo))
}

/// Below this many values a pass is not worth waking the other worker threads for.
pub(crate) const PARALLEL_MIN: usize = 1 << 18;

/// `f(i, chunk)` for the consecutive `len`-long chunks of `data`, in parallel when `parallel` and
/// `data` is large enough to be worth it.
fn chunks(data: &mut [f32], len: usize, parallel: bool, f: impl Fn(usize, &mut [f32]) + Sync + Send) {
    if parallel && data.len() >= PARALLEL_MIN {
        data.par_chunks_mut(len.max(1)).enumerate().for_each(|(i, c)| f(i, c));
    } else {
        data.chunks_mut(len.max(1)).enumerate().for_each(|(i, c)| f(i, c));
    }
}

/// `[a, b, inner]` -> `[b, a, inner]` written over `out`, each element at `[i, j, _]` mapped to
/// `v * scale + shift` with `(scale, shift) = affine(i, j)`, in parallel over the output's outer
/// index when `parallel`.
fn swap01(src: &[f32], out: &mut [f32], a: usize, b: usize, inner: usize, parallel: bool, affine: impl Fn(usize, usize) -> (f32, f32) + Sync) {
    chunks(&mut out[..a * b * inner], a * inner, parallel, |j, dst| {
        for (i, d) in dst.chunks_mut(inner.max(1)).enumerate() {
            let (scale, shift) = affine(i, j);
            d.iter_mut().zip(&src[(i * b + j) * inner..][..inner]).for_each(|(d, v)| *d = v * scale + shift);
        }
    });
}

/// The sum of `values`, over 16 lanes (a form the compiler vectorizes; a plain `sum` adds one
/// value at a time).
fn sum(values: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 16];
    let blocks = values.chunks_exact(16);
    let rest: f32 = blocks.remainder().iter().sum();
    for block in blocks {
        lanes.iter_mut().zip(block).for_each(|(l, v)| *l += v);
    }
    lanes.iter().sum::<f32>() + rest
}

thread_local! {
    /// Each thread's reusable work buffers (column matrices, products before reordering):
    /// allocating and zeroing them on every call cost more than some of the passes that use them.
    static SCRATCH: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Runs `f` with a buffer of at least `n` values from this thread's scratch (its contents are
/// whatever the last user left: `f` must write every value it reads).
pub(crate) fn with_scratch<R>(n: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    let mut buf = SCRATCH.with(|s| s.borrow_mut().pop()).unwrap_or_default();
    if buf.len() < n {
        buf.resize(n, 0.0);
    }
    let r = f(&mut buf[..n]);
    SCRATCH.with(|s| s.borrow_mut().push(buf));
    r
}

/// Contiguous f32 data of a tensor, borrowed when it already is (shared by the crate's own
/// operations: [`crate::fused`], [`crate::optim`]).
pub(crate) fn data(t: &FlexTensor) -> Cow<'_, [f32]> {
    match t.layout().contiguous_offsets() {
        Some((start, end)) => Cow::Borrowed(&t.storage::<f32>()[start..end]),
        None => Cow::Owned(t.to_contiguous().into_data().try_to_vec::<f32>().expect("mimic's own operations take f32 tensors")),
    }
}

/// `n` zeros, written by the worker threads when `n` is large. `vec![0.0; n]` asks the allocator
/// for zeroed memory, and for a block it reuses the allocator clears it on the calling thread:
/// a serial pass over the output of every large operation.
pub(crate) fn zeros(n: usize) -> Vec<f32> {
    if n < PARALLEL_MIN {
        return vec![0.0; n];
    }
    let mut v = Vec::with_capacity(n);
    (0..n).into_par_iter().map(|_| 0.0f32).collect_into_vec(&mut v);
    v
}

/// A contiguous f32 tensor of `shape` holding `values`.
pub(crate) fn tensor(values: Vec<f32>, shape: &[usize]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape.to_vec()))
}

/// The destination of a product, whose row or column blocks several tasks write at once.
pub(crate) struct SharedOut(pub(crate) *mut f32);

// SAFETY: the pointer is only used by `matmul`'s splits, whose tasks write disjoint rows or
// columns of a buffer that outlives them.
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}

impl SharedOut {
    /// The address `c` values on (column `c` of the first row).
    fn at(&self, c: usize) -> *mut f32 {
        self.0.wrapping_add(c)
    }
}

/// Multiply-adds below which [`matmul`] does not thread a product: about 10 us of one core's
/// work, the order of a fork and join on the pool.
pub(crate) const THREADED_MIN_WORK: usize = 1 << 18;

/// Row-major `dst [m, n] (+)= lhs @ rhs`, where `lhs` is `[m, k]` and `rhs` `[k, n]`, each given
/// with its (column, row) strides. With `threads`, the rows are split across the worker pool,
/// each part one single-threaded product: gemm's own threading left the second core idle on
/// products of these sizes (an `816x256 @ 256x1024` ran as fast on one thread as on two).
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul(dst: &mut [f32], accumulate: bool, m: usize, n: usize, k: usize, lhs: (&[f32], isize, isize), rhs: (&[f32], isize, isize), threads: bool) {
    assert!(m == 0 || dst.len() >= m * n);
    // SAFETY: `dst` is borrowed mutably, so it aliases neither operand, and holds the `m` rows.
    unsafe { matmul_strided(SharedOut(dst.as_mut_ptr()), n, accumulate, m, n, k, lhs, rhs, threads) }
}

/// `lhs @ rhs` (`[m, n]`, row-major) in a new buffer that the product writes once: no pass that
/// zeroes it first (the allocator clears a reused block on the calling thread).
pub(crate) fn matmul_new(m: usize, n: usize, k: usize, lhs: (&[f32], isize, isize), rhs: (&[f32], isize, isize), threads: bool) -> Vec<f32> {
    let len = m * n;
    let mut dst = Vec::with_capacity(len);
    // SAFETY: gemm without `read_dst` writes every one of the `m * n` values before it reads any
    // (a sum over `k = 0` included: it writes zeros), so all of them are set when the length is.
    unsafe {
        matmul_strided(SharedOut(dst.as_mut_ptr()), n, false, m, n, k, lhs, rhs, threads);
        dst.set_len(len);
    }
    dst
}

/// [`matmul`] into a destination whose rows lie `dst_rs >= n` values apart.
///
/// # Safety
/// `dst` addresses `(m - 1) * dst_rs + n` values that nothing else reads or writes while this
/// runs; without `accumulate` they may be uninitialized (they are written before they are read).
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn matmul_strided(dst: SharedOut, dst_rs: usize, accumulate: bool, m: usize, n: usize, k: usize, lhs: (&[f32], isize, isize), rhs: (&[f32], isize, isize), threads: bool) {
    assert!(dst_rs >= n);
    let last = |cs: isize, rs: isize, rows: usize, cols: usize| (rows.max(1) - 1) as isize * rs + (cols.max(1) - 1) as isize * cs;
    assert!(m == 0 || n == 0 || k == 0 || (last(lhs.1, lhs.2, m, k) < lhs.0.len() as isize && last(rhs.1, rhs.2, k, n) < rhs.0.len() as isize));
    // A product too small to pay for a fork and join runs on this thread (a single
    // observation's layers: forking cost more than the product).
    let threads = threads && m * n * k >= THREADED_MIN_WORK;
    let parts = if threads { rayon::current_num_threads() } else { 1 };
    if parts > 1 && n >= 2 * m && n >= 128 * parts {
        // A wide product (the shallow layers of a single image): columns split across the
        // workers, so each packs only its part of the right-hand side.
        let cols = n.div_ceil(parts).next_multiple_of(16);
        let out = &dst;
        (0..n.div_ceil(cols)).into_par_iter().for_each(|i| {
            let c0 = i * cols;
            let nc = cols.min(n - c0);
            // SAFETY: the asserts above keep every element the strides address inside the
            // operands, and `dst` holds the `m` rows `dst_rs` apart (the caller's promise); each
            // task writes only the columns `c0..c0 + nc` of `dst`, so no two tasks write the same
            // element, and nothing reads `dst` until all of them have finished.
            unsafe {
                gemm::gemm(m, nc, k, out.at(c0), 1, dst_rs as isize, accumulate, lhs.0.as_ptr(), lhs.1, lhs.2, rhs.0.as_ptr().offset(c0 as isize * rhs.1), rhs.1, rhs.2, 1.0f32, 1.0f32, false, false, false, gemm::Parallelism::None);
            }
        });
        return;
    }
    if parts > 1 && m >= 32 * parts {
        // Rows split across the workers, each product on one thread.
        let rows = m.div_ceil(parts).next_multiple_of(16);
        let out = &dst;
        (0..m.div_ceil(rows)).into_par_iter().for_each(|i| {
            let r0 = i * rows;
            let lhs_part = &lhs.0[(r0 as isize * lhs.2) as usize..];
            // SAFETY: each task gets rows `r0..` of its own, inside the caller's `m` rows.
            unsafe { matmul_strided(SharedOut(out.at(r0 * dst_rs)), dst_rs, accumulate, rows.min(m - r0), n, k, (lhs_part, lhs.1, lhs.2), rhs, false) }
        });
        return;
    }
    let parallelism = if threads { gemm::Parallelism::Rayon(0) } else { gemm::Parallelism::None };
    // SAFETY: the asserts above keep every element the strides address inside the operands, and
    // the caller's promise covers `dst`, which aliases neither operand.
    unsafe {
        gemm::gemm(m, n, k, dst.0, 1, dst_rs as isize, accumulate, lhs.0.as_ptr(), lhs.1, lhs.2, rhs.0.as_ptr(), rhs.1, rhs.2, 1.0f32, 1.0f32, false, false, false, parallelism);
    }
}

// The batch is cut into groups of images whose columns sit side by side in one product: wide
// enough (about `GROUP_WIDTH` output pixels) that the deep layers' few pixels per image still make
// a product worth packing the weight for, small enough that the column matrix stays in cache.
// With a group per worker thread the groups run in parallel, each product on one thread;
// otherwise the groups run in turn and gemm threads each product (splitting the output, not the
// sum). Either way every value is summed in the same order, whatever the thread count.

const GROUP_WIDTH: usize = 1024;

/// Images per group and whether the products themselves are threaded.
fn grouping(g: &Geometry) -> (usize, bool) {
    let per = GROUP_WIDTH.div_ceil(g.n().max(1)).clamp(1, g.batch.max(1));
    let groups = g.batch.div_ceil(per);
    (per, groups < rayon::current_num_threads())
}

fn forward(x: &FlexTensor, weight: &FlexTensor, scale: &FlexTensor, bias: &FlexTensor, stride: usize, pad: usize) -> FlexTensor {
    let g = Geometry::new(x, weight, stride, pad);
    let (xd, wd, sd, bd) = (data(x), data(weight), data(scale), data(bias));
    assert!(bd.len() == g.c_out && sd.len() == g.c_out, "conv2d: scale and bias must have one value per output channel");
    if winograd_on(&g) {
        return tensor(winograd::forward(&g, &xd, &wd, &sd, &bd), &[g.batch, g.c_out, g.ho, g.wo]);
    }
    if g.shifted() {
        return shifted::forward(&g, &xd, &wd, &sd, &bd);
    }
    let (k, img, per_out) = (g.k(), g.image(), g.c_out * g.n());
    let (per, threaded) = grouping(&g);
    let mut out = zeros(g.batch * per_out);
    let run = |(i, chunk): (usize, &mut [f32])| {
        let sub = Geometry { batch: chunk.len() / per_out.max(1), ..g };
        let width = sub.batch * g.n();
        with_scratch(k * width, |cols| {
            sub.im2col(&xd[i * per * img..][..sub.batch * img], cols, threaded);
            with_scratch(g.c_out * width, |y_t| {
                matmul(y_t, false, g.c_out, width, k, (&wd, 1, k as isize), (cols, 1, width as isize), threaded);
                swap01(y_t, chunk, g.c_out, sub.batch, g.n(), threaded, |c, _| (sd[c], bd[c]));
            });
        });
    };
    if threaded {
        out.chunks_mut((per * per_out).max(1)).enumerate().for_each(run);
    } else {
        out.par_chunks_mut((per * per_out).max(1)).enumerate().for_each(run);
    }
    tensor(out, &[g.batch, g.c_out, g.ho, g.wo])
}

/// A stride-1 convolution without a column matrix. Each image is zero-padded once into rows of
/// `W_p = W + 2 pad` values (`x_p [C_in, H_p W_p + kw - 1]`). Kernel tap `(i, j)` then reads the
/// same matrix shifted by `i W_p + j` values, so the output in padded rows, `y_p [C_out, H_out
/// W_p]`, is the sum over taps of `W_ij [C_out, C_in] @ x_p[:, shift..]`: `kh kw` products that
/// read the padded image in place. The last `W_p - W_out` values of every output row mix two
/// image rows and are dropped. The backward pass runs the same products transposed: `dW_ij =
/// dy_p @ x_p[:, shift..]^T` and `dx_p[:, shift..] += W_ij^T @ dy_p`, with the dropped columns of
/// `dy_p` set to zero. Against im2col this writes and reads no column matrix (`kh kw` times the
/// input) and no column gradient, and gemm runs these shapes faster.
mod shifted {
    use super::*;

    /// Sizes of the padded layout.
    struct Padded {
        /// Padded row length `W + 2 pad`.
        wp: usize,
        /// Values per padded channel, with room for the last tap's shift.
        plane: usize,
        /// Output values per channel in padded rows: `H_out W_p`.
        len: usize,
        taps: usize,
    }

    impl Padded {
        fn new(g: &Geometry) -> Self {
            let wp = g.w + 2 * g.pad;
            Self { wp, plane: (g.h + 2 * g.pad) * wp + g.kw - 1, len: g.ho * wp, taps: g.kh * g.kw }
        }

        /// Where tap `t` starts reading in a padded plane.
        fn shift(&self, g: &Geometry, t: usize) -> usize {
            t / g.kw * self.wp + t % g.kw
        }

        /// Image `x [C_in, H, W]` zero-padded into `xp [C_in, plane]`.
        fn pad(&self, g: &Geometry, x: &[f32], xp: &mut [f32]) {
            for (c, dst) in xp.chunks_mut(self.plane).enumerate() {
                dst.fill(0.0);
                for (y, row) in x[c * g.h * g.w..][..g.h * g.w].chunks(g.w).enumerate() {
                    dst[(y + g.pad) * self.wp + g.pad..][..g.w].copy_from_slice(row);
                }
            }
        }
    }

    /// Images per task and whether the products are threaded: one image per product, the
    /// images in parallel when there are at least as many as worker threads.
    fn threaded(g: &Geometry) -> bool {
        g.batch < rayon::current_num_threads()
    }

    pub(super) fn forward(g: &Geometry, x: &[f32], w: &[f32], scale: &[f32], bias: &[f32]) -> FlexTensor {
        let pd = Padded::new(g);
        let (k, img, per_out, threaded) = (g.k(), g.image(), g.c_out * g.n(), threaded(g));
        let mut out = zeros(g.batch * per_out);
        let run = |(b, chunk): (usize, &mut [f32])| {
            with_scratch(g.c_in * pd.plane, |xp| {
                pd.pad(g, &x[b * img..][..img], xp);
                with_scratch(g.c_out * pd.len, |yp| {
                    // Output channels `c0..` of the image: every tap's product, then the output
                    // rows without their dropped columns.
                    let part = |c0: usize, yp: &mut [f32], out: &mut [f32]| {
                        let rows = out.len() / g.n().max(1);
                        for t in 0..pd.taps {
                            let shifted = &xp[pd.shift(g, t)..];
                            matmul(yp, t > 0, rows, pd.len, g.c_in, (&w[c0 * k + t..], pd.taps as isize, k as isize), (shifted, 1, pd.plane as isize), false);
                        }
                        for (c, (dst, src)) in out.chunks_mut(g.n().max(1)).zip(yp.chunks(pd.len)).enumerate() {
                            let (s, b0) = (scale[c0 + c], bias[c0 + c]);
                            for (row, src) in dst.chunks_mut(g.wo).zip(src.chunks(pd.wp)) {
                                row.iter_mut().zip(src).for_each(|(o, v)| *o = v * s + b0);
                            }
                        }
                    };
                    if threaded {
                        // One image: its output channels split across the workers, one fork for
                        // all the taps.
                        let rows = g.c_out.div_ceil(rayon::current_num_threads()).next_multiple_of(8);
                        yp.par_chunks_mut(rows * pd.len).zip(chunk.par_chunks_mut(rows * g.n())).enumerate().for_each(|(i, (yp, out))| part(i * rows, yp, out));
                    } else {
                        part(0, yp, chunk);
                    }
                });
            });
        };
        if threaded {
            out.chunks_mut(per_out.max(1)).enumerate().for_each(run);
        } else {
            out.par_chunks_mut(per_out.max(1)).enumerate().for_each(run);
        }
        tensor(out, &[g.batch, g.c_out, g.ho, g.wo])
    }

    /// The input gradient `[B, C_in, H, W]` (when `want_dx`) and the weight gradient `[C_out,
    /// C_in, kh, kw]` (when `want_dw`).
    pub(super) fn backward(g: &Geometry, x: &[f32], w: &[f32], scale: &[f32], dy: &[f32], want_dx: bool, want_dw: bool) -> (Option<Vec<f32>>, Option<Vec<f32>>) {
        let pd = Padded::new(g);
        let (k, img, per_out, threaded) = (g.k(), g.image(), g.c_out * g.n(), threaded(g));
        let per_tap = g.c_out * g.c_in;
        let mut dx = zeros(if want_dx { g.batch * img } else { 0 });
        let run = |b: usize, dx_part: Option<&mut [f32]>| -> Vec<f32> {
            with_scratch(g.c_out * pd.len, |dyp| {
                // dY of the image, scaled, in padded rows, the dropped columns zero.
                chunks(dyp, pd.len, threaded, |c, dst| {
                    let s = scale[c];
                    for (row, src) in dst.chunks_mut(pd.wp).zip(dy[b * per_out + c * g.n()..][..g.n()].chunks(g.wo)) {
                        row[..g.wo].iter_mut().zip(src).for_each(|(o, v)| *o = v * s);
                        row[g.wo..].fill(0.0);
                    }
                });
                // [taps, C_out, C_in]
                let mut dw_taps = vec![0.0f32; if want_dw { pd.taps * per_tap } else { 0 }];
                if want_dw {
                    with_scratch(g.c_in * pd.plane, |xp| {
                        pd.pad(g, &x[b * img..][..img], xp);
                        for (t, dst) in dw_taps.chunks_mut(per_tap).enumerate() {
                            let shifted = &xp[pd.shift(g, t)..];
                            // dW_t [C_out, C_in] = dy_p [C_out, len] @ x_p[:, shift..]^T [len, C_in]
                            matmul(dst, false, g.c_out, g.c_in, pd.len, (dyp, 1, pd.len as isize), (shifted, pd.plane as isize, 1), threaded);
                        }
                    });
                }
                if let Some(part) = dx_part {
                    with_scratch(g.c_in * pd.plane, |dxp| {
                        dxp.fill(0.0);
                        for t in 0..pd.taps {
                            // dx_p[:, shift..] [C_in, len] += W_t^T [C_in, C_out] @ dy_p [C_out, len]
                            let dst = &mut dxp[pd.shift(g, t)..];
                            assert!(g.c_in == 0 || dst.len() >= (g.c_in - 1) * pd.plane + pd.len);
                            // SAFETY: `dst` is borrowed mutably and holds the `c_in` rows `plane` apart.
                            unsafe { matmul_strided(SharedOut(dst.as_mut_ptr()), pd.plane, true, g.c_in, pd.len, g.c_out, (&w[t..], k as isize, pd.taps as isize), (dyp, 1, pd.len as isize), threaded) }
                        }
                        chunks(part, g.h * g.w, threaded, |c, dst| {
                            for (y, row) in dst.chunks_mut(g.w).enumerate() {
                                row.copy_from_slice(&dxp[c * pd.plane + (y + g.pad) * pd.wp + g.pad..][..g.w]);
                            }
                        });
                    });
                }
                dw_taps
            })
        };
        let total = per_part(&mut dx, want_dx, img, g.batch, threaded, run);
        let dw = want_dw.then(|| {
            // [taps, C_out, C_in] -> [C_out, C_in, taps]
            let mut dw = vec![0.0f32; total.len()];
            for (t, tap) in total.chunks(per_tap).enumerate() {
                for (i, v) in tap.iter().enumerate() {
                    dw[i * pd.taps + t] = *v;
                }
            }
            dw
        });
        (want_dx.then_some(dx), dw)
    }
}

/// The backward passes' driver: `run(i, dx_part)` for each of `count` parts (groups of images),
/// with part `i`'s `part_len`-long chunk of `dx` when `want_dx`, the parts in parallel unless
/// `threaded` (their products are threaded then), and the weight-gradient parts they return
/// summed in order, so the sum is the same whatever the thread count.
fn per_part(dx: &mut [f32], want_dx: bool, part_len: usize, count: usize, threaded: bool, run: impl Fn(usize, Option<&mut [f32]>) -> Vec<f32> + Sync + Send) -> Vec<f32> {
    let dx_parts: Vec<Option<&mut [f32]>> = if want_dx { dx.chunks_mut(part_len.max(1)).map(Some).collect() } else { (0..count).map(|_| None).collect() };
    let partial: Vec<Vec<f32>> = if threaded { dx_parts.into_iter().enumerate().map(|(i, d)| run(i, d)).collect() } else { dx_parts.into_par_iter().enumerate().map(|(i, d)| run(i, d)).collect() };
    let mut parts = partial.into_iter();
    let mut total = parts.next().unwrap_or_default();
    for part in parts {
        total.iter_mut().zip(&part).for_each(|(t, v)| *t += v);
    }
    total
}

struct Grads {
    dx: Option<FlexTensor>,
    dw: Option<FlexTensor>,
    db: FlexTensor,
}

#[allow(clippy::too_many_arguments)]
fn backward(x: &FlexTensor, weight: &FlexTensor, scale: &FlexTensor, dy: &FlexTensor, stride: usize, pad: usize, want_dx: bool, want_dw: bool) -> Grads {
    let g = Geometry::new(x, weight, stride, pad);
    let (xd, wd, sd, dyd) = (data(x), data(weight), data(scale), data(dy));
    let (k, img, per_out, n) = (g.k(), g.image(), g.c_out * g.n(), g.n());
    // The bias gradient: each (image, channel) plane's sum (in parallel), added up per channel
    // in image order.
    let plane_sums: Vec<f32> = if dyd.len() >= PARALLEL_MIN { dyd.par_chunks(n.max(1)).map(sum).collect() } else { dyd.chunks(n.max(1)).map(sum).collect() };
    let mut db = vec![0.0f32; g.c_out];
    for image in plane_sums.chunks(g.c_out.max(1)) {
        db.iter_mut().zip(image).for_each(|(d, v)| *d += v);
    }
    // The input gradient through Winograd's algorithm where the forward pass ran through it; the
    // weight gradient stays a direct product below.
    let winograd_dx = (want_dx && winograd_on(&g)).then(|| tensor(winograd::input_grad(&g, &wd, &sd, &dyd), &[g.batch, g.c_in, g.h, g.w]));
    let want_dx = want_dx && winograd_dx.is_none();
    if !want_dx && !want_dw {
        return Grads { dx: winograd_dx, dw: None, db: tensor(db, &[g.c_out]) };
    }
    if g.shifted() {
        let (dx, dw) = shifted::backward(&g, &xd, &wd, &sd, &dyd, want_dx, want_dw);
        return Grads { dx: dx.map(|v| tensor(v, &[g.batch, g.c_in, g.h, g.w])).or(winograd_dx), dw: dw.map(|v| tensor(v, &[g.c_out, g.c_in, g.kh, g.kw])), db: tensor(db, &[g.c_out]) };
    }
    let (per, threaded) = grouping(&g);
    let groups = g.batch.div_ceil(per);
    let mut dx = zeros(if want_dx { g.batch * img } else { 0 });
    let run = |i: usize, dx_part: Option<&mut [f32]>| -> Vec<f32> {
        let first = i * per;
        let sub = Geometry { batch: per.min(g.batch - first), ..g };
        let width = sub.batch * n;
        with_scratch(g.c_out * width, |dy_t| {
            // dY of the group, scaled, as [C_out, group pixels]: the gradient of the product's output.
            swap01(&dyd[first * per_out..][..sub.batch * per_out], dy_t, sub.batch, g.c_out, n, threaded, |_, c| (sd[c], 0.0));
            let mut dw = vec![0.0f32; if want_dw { g.c_out * k } else { 0 }];
            if want_dw {
                with_scratch(k * width, |cols| {
                    sub.im2col(&xd[first * img..][..sub.batch * img], cols, threaded);
                    // dW [C_out, K] = dY [C_out, W] @ cols^T [W, K]
                    matmul(&mut dw, false, g.c_out, k, width, (dy_t, 1, width as isize), (cols, width as isize, 1), threaded);
                });
            }
            if let Some(part) = dx_part {
                with_scratch(k * width, |dcols| {
                    // dcols [K, W] = W^T [K, C_out] @ dY [C_out, W]
                    matmul(dcols, false, k, width, g.c_out, (&wd, k as isize, 1), (dy_t, 1, width as isize), threaded);
                    sub.col2im(dcols, part, threaded);
                });
            }
            dw
        })
    };
    let total = per_part(&mut dx, want_dx, per * img, groups, threaded, run);
    let dw = want_dw.then(|| tensor(total, &[g.c_out, g.c_in, g.kh, g.kw]));
    Grads { dx: want_dx.then(|| tensor(dx, &[g.batch, g.c_in, g.h, g.w])).or(winograd_dx), dw, db: tensor(db, &[g.c_out]) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::module::conv2d as burn_conv2d;
    use burn::tensor::ops::ConvOptions;
    use burn::tensor::{Device, Distribution};

    /// Relative to the tensor's largest value: a weight gradient sums thousands of products, and
    /// its small entries carry the rounding of the large ones.
    fn close(a: Tensor<4>, b: Tensor<4>, what: &str) {
        crate::testing::assert_near(&crate::testing::values(a), &crate::testing::values(b), what);
    }

    /// Our forward and all three gradients against burn's own convolution followed by the
    /// per-channel scale and bias, for the shapes a
    /// ResNet has: the 7x7/2 stem, 3x3/1 and 3x3/2 convolutions and the 1x1/2 and 1x1/1 ones,
    /// odd sizes included, one group of images per product, one image per product with the
    /// groups in parallel (1600 pixels per image) and a single image large enough for the
    /// column passes to run in parallel (the seventh case). The stride-1 cases with wide rows
    /// (the sixth, seventh and the last two: a 5x5 kernel with padding 2, a 3x3 without padding)
    /// run as shifted products, the images in parallel or one image's products threaded.
    /// Winograd's algorithm through the same comparison: `tests/winograd.rs`.
    #[test]
    fn matches_burn_conv2d_forward_and_gradients() {
        let cases = [(2, 3, 13, 17, 8, 7, 2, 3), (3, 5, 9, 11, 6, 3, 1, 1), (1, 4, 10, 7, 5, 3, 2, 1), (3, 6, 9, 8, 4, 1, 2, 0), (2, 6, 5, 6, 7, 1, 1, 0), (3, 2, 40, 40, 3, 3, 1, 1), (1, 16, 64, 64, 8, 3, 1, 1), (2, 3, 7, 40, 4, 5, 1, 2), (1, 4, 6, 33, 5, 3, 1, 0)];
        let shifted = |&(b, ci, h, w, co, k, s, p): &(usize, usize, usize, usize, usize, usize, usize, usize)| {
            let x = tensor(vec![0.0; b * ci * h * w], &[b, ci, h, w]);
            let wt = tensor(vec![0.0; co * ci * k * k], &[co, ci, k, k]);
            Geometry::new(&x, &wt, s, p).shifted()
        };
        assert_eq!(cases.iter().map(shifted).collect::<Vec<_>>(), [false, false, false, false, false, true, true, true, true]);
        for (case, &(b, ci, h, w, co, k, s, p)) in cases.iter().enumerate() {
            for device in [Device::flex(), Device::flex().autodiff()] {
                device.seed(case as u64);
                let grad = |t: Tensor<4>| if device.is_autodiff() { t.require_grad() } else { t };
                let x = grad(Tensor::<4>::random([b, ci, h, w], Distribution::Normal(0.0, 1.0), &device));
                let wt = grad(Tensor::<4>::random([co, ci, k, k], Distribution::Normal(0.0, 1.0), &device));
                let bias = Tensor::<1>::random([co], Distribution::Normal(0.0, 1.0), &device);
                let bias = if device.is_autodiff() { bias.require_grad() } else { bias };
                let scale = Tensor::<1>::random([co], Distribution::Uniform(0.5, 2.0), &device);
                let ours = conv2d_scaled(x.clone(), wt.clone(), scale.clone(), bias.clone(), s, p);
                let theirs = burn_conv2d(x.clone(), wt.clone(), None, ConvOptions::new([s, s], [p, p], [1, 1], 1)) * scale.reshape([1, co, 1, 1]) + bias.clone().reshape([1, co, 1, 1]);
                assert_eq!(ours.dims(), theirs.dims(), "case {case}: output shape");
                if !device.is_autodiff() {
                    close(ours, theirs, &format!("case {case}: forward"));
                    continue;
                }
                let upstream = Tensor::<4>::random(ours.dims(), Distribution::Normal(0.0, 1.0), &device);
                let ga = (ours.clone() * upstream.clone()).sum().backward();
                let gb = (theirs.clone() * upstream).sum().backward();
                close(ours, theirs, &format!("case {case}: forward on autodiff"));
                close(x.grad(&ga).expect("dx"), x.grad(&gb).expect("dx"), &format!("case {case}: dx"));
                close(wt.grad(&ga).expect("dw"), wt.grad(&gb).expect("dw"), &format!("case {case}: dw"));
                let (db_a, db_b) = (bias.grad(&ga).expect("db"), bias.grad(&gb).expect("db"));
                close(db_a.reshape([1, 1, 1, co]), db_b.reshape([1, 1, 1, co]), &format!("case {case}: db"));
            }
        }
    }

    /// The same inputs give bit-identical outputs and gradients, through both the threaded
    /// products (a small batch) and the groups in parallel (a large one): training's same seed,
    /// same curve depends on it.
    #[test]
    fn repeated_runs_are_bit_identical() {
        for (b, h, stride) in [(1, 24, 2), (4, 40, 2), (1, 40, 1), (4, 40, 1)] {
            let device = Device::flex().autodiff();
            device.seed(7);
            let x = Tensor::<4>::random([b, 8, h, h], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let wt = Tensor::<4>::random([16, 8, 3, 3], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let bias = Tensor::<1>::zeros([16], &device).require_grad();
            let run = || {
                let y = conv2d(x.clone(), wt.clone(), bias.clone(), stride, 1);
                let g = (y.clone() * y.clone()).sum().backward();
                let v = |t: Tensor<4>| t.into_data().try_to_vec::<f32>().expect("f32");
                (v(y), v(x.grad(&g).expect("dx")), v(wt.grad(&g).expect("dw")))
            };
            let first = run();
            for _ in 0..3 {
                assert!(run() == first, "batch {b}: a rerun differs");
            }
        }
    }

    /// A direct 3x3, stride-1, padding-1 convolution in f64: the reference both paths are
    /// measured against.
    fn direct_f64(x: &[f32], w: &[f32], [b, ci, h, wd, co]: [usize; 5]) -> Vec<f64> {
        let mut y = vec![0.0f64; b * co * h * wd];
        for (n, k, oy, ox) in grid(b, co, h, wd) {
            let mut acc = 0.0f64;
            for c in 0..ci {
                for i in 0..3 {
                    for j in 0..3 {
                        let (iy, ix) = (oy as isize + i as isize - 1, ox as isize + j as isize - 1);
                        if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < wd {
                            acc += x[((n * ci + c) * h + iy as usize) * wd + ix as usize] as f64 * w[((k * ci + c) * 3 + i) * 3 + j] as f64;
                        }
                    }
                }
            }
            y[((n * co + k) * h + oy) * wd + ox] = acc;
        }
        y
    }

    fn grid(a: usize, b: usize, c: usize, d: usize) -> impl Iterator<Item = (usize, usize, usize, usize)> {
        (0..a).flat_map(move |i| (0..b).flat_map(move |j| (0..c).flat_map(move |k| (0..d).map(move |l| (i, j, k, l)))))
    }

    /// The worst difference from the f64 reference, relative to the reference's largest value.
    fn relative_error(a: &[f32], reference: &[f64]) -> f64 {
        let scale = reference.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        a.iter().zip(reference).map(|(x, y)| (*x as f64 - y).abs()).fold(0.0f64, f64::max) / scale
    }

    /// Winograd's algorithm, forward and input gradient, against a direct convolution in f64 and
    /// beside the direct f32 products: odd and even map sizes, one block of tiles, a block that
    /// ends inside a tile row, and enough blocks to run in parallel. Its error stays within a
    /// small multiple of the direct products' (measured: about 2x) and below 1e-6 of the largest
    /// output.
    #[test]
    fn winograd_matches_a_direct_convolution() {
        for (case, &[b, ci, h, wd, co]) in [[1usize, 16, 15, 20, 24], [2, 24, 9, 13, 16], [4, 16, 30, 40, 32], [4, 64, 8, 10, 64]].iter().enumerate() {
            let device = Device::flex();
            device.seed(40 + case as u64);
            let x = Tensor::<4>::random([b, ci, h, wd], Distribution::Normal(0.0, 1.0), &device);
            let w = Tensor::<4>::random([co, ci, 3, 3], Distribution::Normal(0.0, 0.1), &device);
            let (xv, wv) = (crate::testing::values(x.clone()), crate::testing::values(w.clone()));
            let g = Geometry::new(&tensor(xv.clone(), &[b, ci, h, wd]), &tensor(wv.clone(), &[co, ci, 3, 3]), 1, 1);
            assert!(winograd::applies(&g), "case {case}: Winograd applies");
            let (ones, zero) = (vec![1.0f32; co], vec![0.0f32; co]);
            let reference = direct_f64(&xv, &wv, [b, ci, h, wd, co]);
            let fast = winograd::forward(&g, &xv, &wv, &ones, &zero);
            let direct = if g.shifted() { super::shifted::forward(&g, &xv, &wv, &ones, &zero).into_data().try_to_vec::<f32>().expect("f32") } else { crate::testing::values(conv2d_scaled_burn(x.clone(), w.clone(), Tensor::ones([co], &device), Tensor::zeros([co], &device), 1, 1)) };
            let (e_fast, e_direct) = (relative_error(&fast, &reference), relative_error(&direct, &reference));
            assert!(e_fast < 1e-6 && e_fast < 4.0 * e_direct + 1e-7, "case {case}: forward error {e_fast:e} (direct {e_direct:e})");
            // The input gradient of dy is the convolution of dy with the kernels rotated and
            // transposed, times the output channels' scale.
            let dy = crate::testing::values(Tensor::<4>::random([b, co, h, wd], Distribution::Normal(0.0, 1.0), &device));
            let scale: Vec<f32> = (0..co).map(|c| 0.5 + c as f32 / co as f32).collect();
            let dy_scaled: Vec<f32> = dy.chunks(h * wd).enumerate().flat_map(|(i, p)| p.iter().map(|v| v * scale[i % co]).collect::<Vec<_>>()).collect();
            let mut w_t = vec![0.0f32; wv.len()];
            for (k, c, t) in (0..co).flat_map(|k| (0..ci).flat_map(move |c| (0..9).map(move |t| (k, c, t)))) {
                w_t[(c * co + k) * 9 + 8 - t] = wv[(k * ci + c) * 9 + t];
            }
            let reference = direct_f64(&dy_scaled, &w_t, [b, co, h, wd, ci]);
            let dx = winograd::input_grad(&g, &wv, &scale, &dy);
            let e_dx = relative_error(&dx, &reference);
            assert!(e_dx < 1e-6, "case {case}: input gradient error {e_dx:e}");
            eprintln!("case {case} {:?}: forward error {e_fast:.2e} (direct products {e_direct:.2e}), input gradient {e_dx:.2e}, of the largest value", [b, ci, h, wd, co]);
        }
    }

    /// An input that needs no gradient (the images) gets none, and the weight's still flows.
    #[test]
    fn gradient_only_where_required() {
        let device = Device::flex().autodiff();
        let x = Tensor::<4>::ones([2, 2, 5, 5], &device);
        let wt = Tensor::<4>::ones([3, 2, 3, 3], &device).require_grad();
        let bias = Tensor::<1>::zeros([3], &device);
        let grads = conv2d(x.clone(), wt.clone(), bias, 1, 1).sum().backward();
        assert!(x.grad(&grads).is_none());
        let dw: Vec<f32> = wt.grad(&grads).expect("dw").into_data().try_to_vec().expect("f32");
        // The centre tap sees all 25 pixels of both images, a corner tap 16.
        assert_eq!(dw[4], 50.0);
        assert_eq!(dw[0], 32.0);
    }
}
