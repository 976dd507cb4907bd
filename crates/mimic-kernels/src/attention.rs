//! Multi-head scaled dot-product attention as one operation with its own backward.
//!
//! Composed from tensor operations, attention splits the projected queries, keys and values into
//! heads (`[B, L, D]` -> `[B, H, L, D/H]`, a copy each, as the batched product wants its
//! operands contiguous), scales the queries (a pass), multiplies, masks the padded keys (a pass),
//! takes the softmax, draws the dropout mask on the weights (a pass), multiplies again and merges
//! the heads back (a copy); the backward differentiates every one of those. Here each head of
//! each batch element is one task: its products read the head's columns of `[B, L, D]` in place
//! (gemm takes strides), the scale, the padding, the softmax and the dropout are one pass over
//! each row of its weights, and its output is written into its columns of `[B, Lq, D]`. The
//! backward recomputes the dropped weights from the kept softmax and the mask's seed.
//!
//! The dropout mask is the one [`crate::fused::dropout_mask_at`] draws over the weights
//! `[B, H, Lq, Lk]`, so the result is that of the composed operations (up to rounding: the scale
//! is applied to the scores, not to the queries). Every task's products run on one thread and
//! the tasks are independent, so the result does not depend on the thread count.
//!
//! The unsafe code: the tasks write their parts of shared output buffers through raw pointers
//! (gemm's destination is a pointer), each part written by one task and read only after all of
//! them have finished.
#![allow(unsafe_code)]

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Flex, backend_extension};
use burn::tensor::{Bool, Tensor};
use rayon::prelude::*;

use crate::conv::{SharedOut, THREADED_MIN_WORK, data, matmul_strided, tensor};
use crate::fused::{mask_constants, mask_factor};

/// The attention as a backend operation (flex, with or without autodiff).
#[backend_extension(Flex, Autodiff)]
pub trait AttentionOps: Backend {
    /// `softmax(q k^T * scale) v` for each of `heads` heads (the last dimension's consecutive
    /// parts of `D / heads` columns): q `[B, Lq, D]`, k and v `[B, Lk, D]` -> `[B, Lq, D]`.
    /// `pad` holds `B * Lk` flags, true for a key no query attends to (empty: none). With `p > 0`
    /// the weights are multiplied by the dropout mask of `seed` drawn over `[B, heads, Lq, Lk]`
    /// from flat element `offset` on.
    #[allow(clippy::too_many_arguments)]
    fn mimic_attention(q: FloatTensor<Self>, k: FloatTensor<Self>, v: FloatTensor<Self>, heads: usize, scale: f64, pad: Vec<bool>, p: f64, seed: u64, offset: u64) -> FloatTensor<Self>;
}

/// The dropout on the attention weights: drop probability, seed and flat offset of the mask (see
/// [`crate::fused::dropout_mask_at`]).
pub type WeightDropout = (f64, u64, u64);

/// Multi-head attention of projected queries `q [B, Lq, D]`, keys and values `k`, `v`
/// `[B, Lk, D]`: per head, `softmax(q k^T * scale)` with the keys `pad` marks (`[B, Lk]`, true:
/// padding) left out, the weights then dropped by `dropout`, times `v`; the heads' outputs side
/// by side `[B, Lq, D]`. Through [`AttentionOps::mimic_attention`] on flex, else
/// [`attention_burn`].
pub fn attention(q: Tensor<3>, k: Tensor<3>, v: Tensor<3>, heads: usize, scale: f64, pad: Option<Tensor<2, Bool>>, dropout: Option<WeightDropout>) -> Tensor<3> {
    if !crate::fast_on(&q.device()) {
        return attention_burn(q, k, v, heads, scale, pad, dropout);
    }
    let [b, _, _] = q.dims();
    let lk = k.dims()[1];
    let pad = match pad {
        Some(p) => {
            assert_eq!(p.dims(), [b, lk], "attention: the key padding's shape is not [batch, keys]");
            p.into_data().try_to_vec::<bool>().expect("a bool tensor's data")
        }
        None => Vec::new(),
    };
    let (p, seed, offset) = dropout.unwrap_or((0.0, 0, 0));
    Tensor::from_dispatch(<burn::backend::Dispatch as AttentionOps>::mimic_attention(q.into_dispatch(), k.into_dispatch(), v.into_dispatch(), heads, scale, pad, p, seed, offset))
}

/// [`attention`] in burn's own ops (any device): the heads split, the queries scaled, the padded
/// keys' scores set to `-inf`, softmax, the dropout mask multiplied in, the heads merged.
pub fn attention_burn(q: Tensor<3>, k: Tensor<3>, v: Tensor<3>, heads: usize, scale: f64, pad: Option<Tensor<2, Bool>>, dropout: Option<WeightDropout>) -> Tensor<3> {
    let [b, lq, d] = q.dims();
    let lk = k.dims()[1];
    let split = |x: Tensor<3>, l: usize| x.reshape([b, l, heads, d / heads]).swap_dims(1, 2);
    let mut scores = (split(q, lq) * scale).matmul(split(k, lk).swap_dims(2, 3)); // [B, H, Lq, Lk]
    if let Some(pad) = pad {
        scores = scores.mask_fill(pad.reshape([b, 1, 1, lk]).expand([b, heads, lq, lk]), f32::NEG_INFINITY);
    }
    let mut weights = crate::fused::softmax_last(scores);
    if let Some((p, seed, offset)) = dropout {
        weights = crate::fused::dropout_mask_at(weights, p, seed, offset);
    }
    weights.matmul(split(v, lk)).swap_dims(1, 2).reshape([b, lq, d])
}

/// The sizes of one attention: batch, queries, keys, width, heads.
#[derive(Debug, Clone, Copy)]
struct Dims {
    b: usize,
    lq: usize,
    lk: usize,
    d: usize,
    heads: usize,
}

impl Dims {
    fn of(q: &FlexTensor, k: &FlexTensor, v: &FlexTensor, heads: usize) -> Self {
        let (qs, ks, vs) = (q.layout().shape(), k.layout().shape(), v.layout().shape());
        assert!(qs.len() == 3 && ks.len() == 3 && vs.len() == 3, "attention: q, k and v must be [batch, tokens, width]");
        let dims = Self { b: qs[0], lq: qs[1], lk: ks[1], d: qs[2], heads };
        assert!(ks[0] == dims.b && vs[0] == dims.b && ks[2] == dims.d && vs[2] == dims.d && vs[1] == dims.lk, "attention: q {qs:?}, k {ks:?} and v {vs:?} do not fit together");
        assert!(heads > 0 && dims.d % heads == 0, "attention: {} columns do not split into {heads} heads", dims.d);
        dims
    }

    /// Columns per head.
    fn dh(&self) -> usize {
        self.d / self.heads
    }

    /// Weights per task (one head of one batch element).
    fn weights(&self) -> usize {
        self.lq * self.lk
    }

    /// Whether the tasks are worth splitting across the workers.
    fn threaded(&self) -> bool {
        self.b * self.heads * self.weights() * self.dh() >= THREADED_MIN_WORK
    }

    /// The offsets of task `t`'s first query and first key value in `[B, L, D]`.
    fn offsets(&self, t: usize) -> (usize, usize) {
        let (bi, hi) = (t / self.heads, t % self.heads);
        (bi * self.lq * self.d + hi * self.dh(), bi * self.lk * self.d + hi * self.dh())
    }
}

/// The dropout mask's constants and where task 0's weights start in it.
#[derive(Debug, Clone, Copy)]
struct Mask {
    threshold: u32,
    scale: f32,
    key: (u32, u32),
    offset: u64,
}

impl Mask {
    fn new(p: f64, seed: u64, offset: u64) -> Option<Self> {
        (p > 0.0).then(|| {
            let (threshold, scale, key) = mask_constants(p, seed);
            Self { threshold, scale, key, offset }
        })
    }

    /// The factor of element `at + i` of the mask, the one [`crate::fused::dropout_mask_at`]
    /// multiplies in (the same expression, the same bits).
    #[inline(always)]
    fn factor(&self, at: usize, i: usize) -> f32 {
        let base = self.offset.wrapping_add(at as u64) as u32;
        mask_factor(base.wrapping_add(i as u32), self.threshold, self.scale, self.key)
    }

    /// `values[i] *= mask[at + i]`.
    #[inline(always)]
    fn apply(&self, values: &mut [f32], at: usize) {
        let m = *self;
        values.iter_mut().enumerate().for_each(|(i, v)| *v *= m.factor(at, i));
    }

    /// `dropped = weights * mask[at..]` and `grad *= mask[at..]`, each mask value drawn once.
    #[inline(always)]
    fn dropped_and_grad(&self, weights: &[f32], dropped: &mut [f32], grad: &mut [f32], at: usize) {
        let m = *self;
        for (i, ((d, g), &w)) in dropped.iter_mut().zip(grad.iter_mut()).zip(weights).enumerate() {
            let f = m.factor(at, i);
            *d = w * f;
            *g *= f;
        }
    }

    /// `dst = src * mask[at..]`.
    #[inline(always)]
    fn dropped(&self, src: &[f32], dst: &mut [f32], at: usize) {
        dst.copy_from_slice(src);
        self.apply(dst, at);
    }
}

thread_local! {
    /// Each worker's buffer for a task's intermediate weights. Its own, not the convolutions'
    /// scratch, whose pool hands out the buffer returned last and grows it when it is too small:
    /// a task's small buffer returned there could be grown to a column matrix's size beside the
    /// one already in the pool.
    static SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Runs `f` with two buffers of `n` values each from this thread's [`SCRATCH`] (their contents
/// are whatever the last task left: `f` must write every value it reads).
fn with_scratch<R>(n: usize, f: impl FnOnce(&mut [f32], &mut [f32]) -> R) -> R {
    let mut buf = SCRATCH.with(|s| std::mem::take(&mut *s.borrow_mut()));
    if buf.len() < 2 * n {
        buf.resize(2 * n, 0.0);
    }
    let (a, b) = buf[..2 * n].split_at_mut(n);
    let r = f(a, b);
    SCRATCH.with(|s| *s.borrow_mut() = buf);
    r
}

/// Runs `task(t)` for every task `t` (one head of one batch element), over the workers when the
/// work is large enough.
fn for_tasks(dims: &Dims, task: impl Fn(usize) + Sync + Send) {
    let tasks = dims.b * dims.heads;
    if dims.threaded() {
        (0..tasks).into_par_iter().for_each(task);
    } else {
        (0..tasks).for_each(task);
    }
}

/// `dst [m, n] = lhs @ rhs` on this thread, `dst`'s rows `dst_rs` apart.
///
/// # Safety
/// As [`matmul_strided`]: `dst` addresses `(m - 1) * dst_rs + n` values that no other task reads
/// or writes meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn product(dst: *mut f32, dst_rs: usize, m: usize, n: usize, k: usize, lhs: (&[f32], isize, isize), rhs: (&[f32], isize, isize)) {
    // SAFETY: the caller's promise.
    unsafe { matmul_strided(SharedOut(dst), dst_rs, false, m, n, k, lhs, rhs, false) }
}

/// A buffer of `n` values for the tasks to fill: every value is written before it is read.
struct Out(Vec<f32>);

impl Out {
    fn new(n: usize) -> Self {
        Self(Vec::with_capacity(n))
    }

    fn ptr(&mut self) -> SharedPtr {
        SharedPtr(self.0.as_mut_ptr())
    }

    /// The values, once every task has written its part.
    ///
    /// # Safety
    /// Every one of the `n` values has been written.
    unsafe fn done(mut self, n: usize) -> Vec<f32> {
        // SAFETY: the caller's promise; the capacity is `n`.
        unsafe { self.0.set_len(n) };
        self.0
    }
}

/// A pointer the tasks write disjoint parts through.
#[derive(Clone, Copy)]
struct SharedPtr(*mut f32);

// SAFETY: each task writes only its own head's columns of its own batch element's rows (disjoint
// from every other task's), and nothing reads the buffer until all tasks have finished.
unsafe impl Send for SharedPtr {}
unsafe impl Sync for SharedPtr {}

impl SharedPtr {
    fn at(self, offset: usize) -> *mut f32 {
        self.0.wrapping_add(offset)
    }
}

/// One row of scores in place: scaled, the padded keys' set to `-inf`, then the softmax
/// (`exp(x - max) / sum`, as [`crate::fused::softmax_last`]).
#[inline(always)]
fn softmax_row(row: &mut [f32], scale: f32, pad: Option<&[bool]>) {
    row.iter_mut().for_each(|v| *v *= scale);
    if let Some(pad) = pad {
        row.iter_mut().zip(pad).for_each(|(v, &p)| {
            if p {
                *v = f32::NEG_INFINITY;
            }
        });
    }
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0f32;
    for v in row.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    row.iter_mut().for_each(|v| *v /= sum);
}

/// The forward pass: the output `[B, Lq, D]` and the softmax weights `[B, H, Lq, Lk]` (before the
/// dropout).
fn forward(q: &[f32], k: &[f32], v: &[f32], dims: Dims, scale: f32, pad: &[bool], mask: Option<Mask>) -> (Vec<f32>, Vec<f32>) {
    let Dims { b, lq, lk, d, heads } = dims;
    let dh = dims.dh();
    assert!(pad.is_empty() || pad.len() == b * lk, "attention: {} padding flags for {b} x {lk} keys", pad.len());
    let per = dims.weights();
    let n = b * heads * per;
    let mut weights = Out::new(n);
    let weights_ptr = weights.ptr();
    let mut y = Out::new(b * lq * d);
    let y_ptr = y.ptr();
    let (ld, di, dl) = (lk as isize, d as isize, 1isize);
    for_tasks(&dims, |t| {
        let (qo, ko) = dims.offsets(t);
        let w_ptr = weights_ptr.at(t * per);
        // SAFETY: this task alone writes its `per` weights and the output columns `qo..qo + dh`
        // of its `lq` rows; the product writes every weight before the slice below is made.
        unsafe { product(w_ptr, lk, lq, lk, dh, (&q[qo..], dl, di), (&k[ko..], di, dl)) };
        // SAFETY: the task's own weights, all written by the product above.
        let w = unsafe { std::slice::from_raw_parts_mut(w_ptr, per) };
        let pad = (!pad.is_empty()).then(|| &pad[(t / heads) * lk..(t / heads + 1) * lk]);
        crate::simd::vectorized(
            #[inline(always)]
            || w.chunks_mut(lk.max(1)).for_each(|row| softmax_row(row, scale, pad)),
        );
        let out = y_ptr.at(qo);
        match mask {
            Some(m) => with_scratch(per, |dropped, _| {
                crate::simd::vectorized(
                    #[inline(always)]
                    || m.dropped(w, dropped, t * per),
                );
                // SAFETY: as above.
                unsafe { product(out, d, lq, dh, lk, (dropped, dl, ld), (&v[ko..], dl, di)) }
            }),
            // SAFETY: as above.
            None => unsafe { product(out, d, lq, dh, lk, (w, dl, ld), (&v[ko..], dl, di)) },
        }
    });
    // SAFETY: every task wrote all of its weights and all of its output columns, and the tasks
    // cover every head of every batch element.
    unsafe { (y.done(b * lq * d), weights.done(n)) }
}

/// The backward pass: the gradients of q, k and v (those `need` asks for; the others empty).
#[allow(clippy::too_many_arguments)]
fn backward(q: &[f32], k: &[f32], v: &[f32], weights: &[f32], dy: &[f32], dims: Dims, scale: f32, mask: Option<Mask>, need: [bool; 3]) -> [Vec<f32>; 3] {
    let Dims { b, lq, lk, d, .. } = dims;
    let dh = dims.dh();
    let per = dims.weights();
    let (ld, di, dl) = (lk as isize, d as isize, 1isize);
    let sizes = [b * lq * d, b * lk * d, b * lk * d];
    let mut outs = [0, 1, 2].map(|i| Out::new(if need[i] { sizes[i] } else { 0 }));
    let ptrs = [outs[0].ptr(), outs[1].ptr(), outs[2].ptr()];
    let run = |t: usize| {
        let (qo, ko) = dims.offsets(t);
        let w = &weights[t * per..(t + 1) * per];
        let need_ds = need[0] || need[1];
        // `g`: the weights' gradient, then the scores'; `dropped`: the weights after the dropout.
        with_scratch(per, |g, dropped| {
            if need_ds {
                // SAFETY: `g` is this task's scratch.
                unsafe { product(g.as_mut_ptr(), lk, lq, lk, dh, (&dy[qo..], dl, di), (&v[ko..], di, dl)) };
            }
            crate::simd::vectorized(
                #[inline(always)]
                || {
                    if let Some(m) = mask {
                        if need_ds {
                            m.dropped_and_grad(w, dropped, g, t * per);
                        } else {
                            m.dropped(w, dropped, t * per);
                        }
                    }
                    if need_ds {
                        for (gr, wr) in g.chunks_mut(lk.max(1)).zip(w.chunks(lk.max(1))) {
                            let dot: f32 = wr.iter().zip(gr.iter()).map(|(a, b)| a * b).sum();
                            gr.iter_mut().zip(wr).for_each(|(g, &w)| *g = w * (*g - dot) * scale);
                        }
                    }
                },
            );
            if need[0] {
                // dq = ds @ k
                // SAFETY: this task's own columns of its own rows of dq.
                unsafe { product(ptrs[0].at(qo), d, lq, dh, lk, (g, dl, ld), (&k[ko..], dl, di)) };
            }
            if need[1] {
                // dk = ds^T @ q
                // SAFETY: this task's own columns of its own rows of dk.
                unsafe { product(ptrs[1].at(ko), d, lk, dh, lq, (g, ld, dl), (&q[qo..], dl, di)) };
            }
            if need[2] {
                // dv = dropped^T @ dy
                let weights = if mask.is_some() { &*dropped } else { w };
                // SAFETY: this task's own columns of its own rows of dv.
                unsafe { product(ptrs[2].at(ko), d, lk, dh, lq, (weights, ld, dl), (&dy[qo..], dl, di)) };
            }
        });
    };
    for_tasks(&dims, run);
    let [oq, ok, ov] = outs;
    // SAFETY: for each gradient asked for, every task wrote its head's columns of its batch
    // element's rows, and the tasks cover them all.
    unsafe {
        [
            if need[0] { oq.done(b * lq * d) } else { Vec::new() },
            if need[1] { ok.done(b * lk * d) } else { Vec::new() },
            if need[2] { ov.done(b * lk * d) } else { Vec::new() },
        ]
    }
}

impl AttentionOps for Flex {
    fn mimic_attention(q: FlexTensor, k: FlexTensor, v: FlexTensor, heads: usize, scale: f64, pad: Vec<bool>, p: f64, seed: u64, offset: u64) -> FlexTensor {
        let dims = Dims::of(&q, &k, &v, heads);
        let (y, _) = forward(&data(&q), &data(&k), &data(&v), dims, scale as f32, &pad, Mask::new(p, seed, offset));
        tensor(y, &[dims.b, dims.lq, dims.d])
    }
}

impl<C: CheckpointStrategy> AttentionOps for Autodiff<Flex, C> {
    fn mimic_attention(q: FloatTensor<Self>, k: FloatTensor<Self>, v: FloatTensor<Self>, heads: usize, scale: f64, pad: Vec<bool>, p: f64, seed: u64, offset: u64) -> FloatTensor<Self> {
        let (q, gq) = q.into_parts();
        let (k, gk) = k.into_parts();
        let (v, gv) = v.into_parts();
        let dims = Dims::of(&q, &k, &v, heads);
        let mask = Mask::new(p, seed, offset);
        let (y, weights) = forward(&data(&q), &data(&k), &data(&v), dims, scale as f32, &pad, mask);
        let y = tensor(y, &[dims.b, dims.lq, dims.d]);
        match AttentionBackward.prepare::<C>([gq, gk, gv]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish(AttentionState { q, k, v, weights, dims, scale: scale as f32, mask }, y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

#[derive(Debug)]
struct AttentionBackward;

/// What the backward needs: the inputs, the softmax weights before the dropout, the sizes, the
/// scale and the mask.
#[derive(Debug, Clone)]
struct AttentionState {
    q: FlexTensor,
    k: FlexTensor,
    v: FlexTensor,
    weights: Vec<f32>,
    dims: Dims,
    scale: f32,
    mask: Option<Mask>,
}

impl Backward<Flex, 3> for AttentionBackward {
    type State = AttentionState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_q, node_k, node_v] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let s = ops.state;
        let need = [node_q.is_some(), node_k.is_some(), node_v.is_some()];
        let [dq, dk, dv] = backward(&data(&s.q), &data(&s.k), &data(&s.v), &s.weights, &data(&dy), s.dims, s.scale, s.mask, need);
        let Dims { b, lq, lk, d, .. } = s.dims;
        if let Some(node) = node_q {
            grads.register::<Flex>(node.id, tensor(dq, &[b, lq, d]));
        }
        if let Some(node) = node_k {
            grads.register::<Flex>(node.id, tensor(dk, &[b, lk, d]));
        }
        if let Some(node) = node_v {
            grads.register::<Flex>(node.id, tensor(dv, &[b, lk, d]));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_near, values};
    use burn::tensor::{Device, Distribution, TensorData};

    /// Outputs and the gradients of q, k and v match the composed operations, with and without
    /// padding and dropout, on shapes that run on one thread and across the workers, for
    /// self-attention (`Lq = Lk`), cross-attention and a single query row.
    #[test]
    fn matches_the_composed_operations_forward_and_backward() {
        for (b, lq, lk, d, heads) in [(2, 5, 5, 8, 2), (3, 7, 4, 12, 3), (8, 102, 102, 64, 8), (8, 1, 102, 64, 8), (2, 100, 22, 32, 4)] {
            for (padded, dropout) in [(false, None), (true, None), (true, Some((0.1, 77u64, 5u64)))] {
                let device = Device::flex().autodiff();
                device.seed(11);
                let n = |l: usize| Tensor::<3>::random([b, l, d], Distribution::Normal(0.0, 1.0), &device).require_grad();
                let (q, k, v) = (n(lq), n(lk), n(lk));
                // Every third key of every element but the first key padded.
                let pad = padded.then(|| Tensor::<2, Bool>::from_data(TensorData::new((0..b * lk).map(|i| i % lk != 0 && i % 3 == 1).collect::<Vec<_>>(), [b, lk]), &device));
                let up = Tensor::<3>::random([b, lq, d], Distribution::Normal(0.0, 1.0), &device);
                let scale = 1.0 / ((d / heads) as f64).sqrt();
                let ours = attention(q.clone(), k.clone(), v.clone(), heads, scale, pad.clone(), dropout);
                let theirs = attention_burn(q.clone(), k.clone(), v.clone(), heads, scale, pad, dropout);
                let what = format!("b {b} lq {lq} lk {lk} d {d} heads {heads} padded {padded} dropout {dropout:?}");
                assert_near(&values(ours.clone()), &values(theirs.clone()), &format!("{what}: output"));
                let ga = (ours * up.clone()).sum().backward();
                let gb = (theirs * up).sum().backward();
                for (name, x) in [("dq", &q), ("dk", &k), ("dv", &v)] {
                    assert_near(&values(x.grad(&ga).expect("gradient")), &values(x.grad(&gb).expect("gradient")), &format!("{what}: {name}"));
                }
            }
        }
    }

    /// A padded key gets no weight: changing its value and key changes nothing in the output.
    #[test]
    fn padded_keys_are_ignored() {
        let device = Device::flex();
        let (b, l, d) = (2, 6, 8);
        let n = |seed: u64| {
            device.seed(seed);
            Tensor::<3>::random([b, l, d], Distribution::Normal(0.0, 1.0), &device)
        };
        let (q, k, v) = (n(1), n(2), n(3));
        let pad = Tensor::<2, Bool>::from_data(TensorData::new((0..b * l).map(|i| i % l == 4).collect::<Vec<_>>(), [b, l]), &device);
        let y = values(attention(q.clone(), k.clone(), v.clone(), 2, 0.5, Some(pad.clone()), None));
        let changed = |t: Tensor<3>| t.slice_assign([0..b, 4..5, 0..d], Tensor::full([b, 1, d], 100.0, &device));
        let y2 = values(attention(q, changed(k), changed(v), 2, 0.5, Some(pad), None));
        assert_near(&y, &y2, "output with the padded key changed");
    }

    /// The dropout follows its seed: the same seed gives the same output, another seed another.
    #[test]
    fn dropout_follows_its_seed() {
        let device = Device::flex();
        device.seed(4);
        let n = || Tensor::<3>::random([2, 9, 8], Distribution::Normal(0.0, 1.0), &device);
        let (q, k, v) = (n(), n(), n());
        let run = |seed: u64| values(attention(q.clone(), k.clone(), v.clone(), 2, 0.5, None, Some((0.3, seed, 0))));
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }
}
