//! 2-D max pooling for the image backbones (the ResNet stem's 3x3/2), as a burn backend extension
//! with a hand-written backward for `Autodiff<Flex>`.
//!
//! burn-flex pools through its 3-D pooling with indices, also when no gradient is wanted; in
//! ACT's single-observation inference that took about 4% of the time. This op keeps no indices:
//! the backward pass finds each window's maximum again in the saved input (the maximum of each
//! row's part of the window, then of those rows) and adds the output's gradient to it. Windows
//! are scanned row by row and the first strictly larger value wins, with NaN winning over any
//! number, as PyTorch's CPU kernel does, so ties send the gradient where LeRobot sends it.
//! Padding never wins: it is outside the scan. Only f32.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Flex, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::pool::MaxPool2d;
use burn::tensor::Tensor;
use rayon::prelude::*;

use crate::conv::{data, tensor};

/// Max pooling as a backend operation (flex, with or without autodiff).
#[backend_extension(Flex, Autodiff)]
pub trait PoolOps: Backend {
    /// `x [B, C, H, W]` -> `[B, C, H_out, W_out]`: the maximum of each `kernel x kernel` window,
    /// windows `stride` apart, the input padded by `padding` on every side (padding never wins).
    fn mimic_max_pool2d(x: FloatTensor<Self>, kernel: usize, stride: usize, padding: usize) -> FloatTensor<Self>;
}

/// Square max pooling; `H_out = (H + 2 padding - kernel) / stride + 1` (floor), likewise `W_out`.
pub fn max_pool2d(x: Tensor<4>, kernel: usize, stride: usize, padding: usize) -> Tensor<4> {
    if !crate::fast_on(&x.device()) {
        return max_pool2d_burn(x, kernel, stride, padding);
    }
    Tensor::from_dispatch(<burn::backend::Dispatch as PoolOps>::mimic_max_pool2d(x.into_dispatch(), kernel, stride, padding))
}

/// [`max_pool2d`] in burn's own ops (any device).
pub fn max_pool2d_burn(x: Tensor<4>, kernel: usize, stride: usize, padding: usize) -> Tensor<4> {
    burn::nn::pool::MaxPool2dConfig::new([kernel, kernel]).with_strides([stride, stride]).with_padding(PaddingConfig2d::Explicit(padding, padding, padding, padding)).init().forward(x)
}

/// Runs a burn `MaxPool2d` module through [`max_pool2d`] when it is square with the same stride
/// and padding on both axes, no dilation and floor rounding (the ResNet stem's); through burn's
/// own pooling otherwise.
pub fn max_pool2d_module(pool: &MaxPool2d, x: Tensor<4>) -> Tensor<4> {
    let pad = match pool.padding {
        PaddingConfig2d::Explicit(t, l, b, r) if t == l && t == b && t == r => Some(t),
        PaddingConfig2d::Valid => Some(0),
        _ => None,
    };
    let [k, k2] = pool.kernel_size;
    match pad {
        Some(p) if k == k2 && pool.stride[0] == pool.stride[1] && pool.dilation == [1, 1] && !pool.ceil_mode && p <= k / 2 => max_pool2d(x, k, pool.stride[0], p),
        _ => pool.forward(x),
    }
}

impl PoolOps for Flex {
    fn mimic_max_pool2d(x: FlexTensor, kernel: usize, stride: usize, padding: usize) -> FlexTensor {
        forward(&x, kernel, stride, padding)
    }
}

impl<C: CheckpointStrategy> PoolOps for Autodiff<Flex, C> {
    fn mimic_max_pool2d(x: FloatTensor<Self>, kernel: usize, stride: usize, padding: usize) -> FloatTensor<Self> {
        let (x, gx) = x.into_parts();
        let out = forward(&x, kernel, stride, padding);
        match PoolBackward.prepare::<C>([gx]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((x, kernel, stride, padding), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}

#[derive(Debug)]
struct PoolBackward;

impl Backward<Flex, 1> for PoolBackward {
    type State = (FlexTensor, usize, usize, usize);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        if let Some(node) = node_x {
            let (x, kernel, stride, padding) = ops.state;
            grads.register::<Flex>(node.id, backward(&x, &dy, kernel, stride, padding));
        }
    }
}

/// The geometry of one pooling.
#[derive(Debug, Clone, Copy)]
struct Window {
    planes: usize,
    h: usize,
    w: usize,
    k: usize,
    s: usize,
    p: usize,
    ho: usize,
    wo: usize,
}

impl Window {
    fn new(x: &FlexTensor, k: usize, s: usize, p: usize) -> Self {
        let shape = x.layout().shape();
        assert!(shape.num_dims() == 4, "max_pool2d: x must be 4-D");
        let (h, w) = (shape[2], shape[3]);
        assert!(k >= 1 && s >= 1 && h + 2 * p >= k && w + 2 * p >= k && p < k, "max_pool2d: the window must fit the padded input and padding be smaller than the window");
        Self { planes: shape[0] * shape[1], h, w, k, s, p, ho: (h + 2 * p - k) / s + 1, wo: (w + 2 * p - k) / s + 1 }
    }

    /// The input range `lo..hi` of window `o` along an axis of `len` values.
    fn range(&self, o: usize, len: usize) -> (usize, usize) {
        let start = (o * self.s) as isize - self.p as isize;
        (start.max(0) as usize, ((start + self.k as isize) as usize).min(len))
    }

    /// For each window column `j` that some outputs `lo..lo + len` read inside the row: `(lo,
    /// len, start)`, output `lo + i` reading the row's value `start + i s`.
    fn column_taps(&self) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
        (0..self.k).filter_map(move |j| {
            let (lo, hi) = crate::conv::valid_outputs(self.w, self.wo, self.s, self.p, j);
            (hi > lo).then(|| (lo, hi - lo, lo * self.s + j - self.p))
        })
    }

    /// The maximum over each window's columns in every input row, and the column it is at:
    /// `best` and `col` hold `wo` values per row of `plane`. Within a row the columns run in
    /// order and the first strictly larger value (or NaN) wins, so with [`Window::argmax_rows`]
    /// after it every window's winner is the one a row-by-row scan of the window finds. Each tap
    /// runs over the whole row at once (vectorized).
    #[inline(always)]
    fn argmax_columns(&self, plane: &[f32], best: &mut [f32], col: &mut [u32], phases: &mut [f32]) {
        let s = self.s;
        // Each row split into its `s` phases (values `r, r + s, r + 2s, ..`), so that a tap's
        // values are consecutive and its loop vectorizes; read strided, it ran one value at a time.
        let per = self.w.div_ceil(s);
        best.fill(f32::NEG_INFINITY);
        for (y, (b_row, a_row)) in best.chunks_mut(self.wo.max(1)).zip(col.chunks_mut(self.wo.max(1))).enumerate() {
            for (ox, a) in a_row.iter_mut().enumerate() {
                *a = self.range(ox, self.w).0 as u32;
            }
            let src = &plane[y * self.w..][..self.w];
            for (i, &v) in src.iter().enumerate() {
                phases[(i % s) * per + i / s] = v;
            }
            for (lo, len, start) in self.column_taps() {
                let hi = lo + len;
                let (b, a) = (&mut b_row[lo..hi], &mut a_row[lo..hi]);
                let values = &phases[(start % s) * per + start / s..][..len];
                for (i, ((b, a), &v)) in b.iter_mut().zip(a.iter_mut()).zip(values).enumerate() {
                    challenge(b, a, v, (start + i * s) as u32);
                }
            }
        }
    }

    /// The index into the plane of the maximum of each window in output row `oy`, into `at`
    /// (`wo` values), from [`Window::argmax_columns`]'s per-row maxima: the window's rows in
    /// order, the first strictly larger (or NaN) winning; `best` is scratch. Padding never wins.
    #[inline(always)]
    fn argmax_rows(&self, row_best: &[f32], row_col: &[u32], oy: usize, best: &mut [f32], at: &mut [u32]) {
        let (y0, y1) = self.range(oy, self.h);
        best.fill(f32::NEG_INFINITY);
        for (ox, a) in at.iter_mut().enumerate() {
            *a = (y0 * self.w + self.range(ox, self.w).0) as u32;
        }
        for y in y0..y1 {
            let (rb, rc) = (&row_best[y * self.wo..][..self.wo], &row_col[y * self.wo..][..self.wo]);
            let base = (y * self.w) as u32;
            for (((b, a), &v), &c) in best.iter_mut().zip(at.iter_mut()).zip(rb).zip(rc) {
                challenge(b, a, v, base + c);
            }
        }
    }

    /// The pooled plane: the maximum over each window's columns for every input row, then over
    /// the window's rows, each pass a run over whole rows (vectorized). NaN wins, as in
    /// [`Window::argmax_rows`], and the values equal those at its indices.
    fn pool(&self, plane: &[f32], rows: &mut [f32], out: &mut [f32]) {
        let s = self.s;
        rows.fill(f32::NEG_INFINITY);
        for (y, r) in rows.chunks_mut(self.wo).enumerate() {
            let src = &plane[y * self.w..][..self.w];
            for (lo, len, start) in self.column_taps() {
                // Every `s`-th value from the first output's: the first of each group of `s`
                // (vectorized), the last alone, since the row may end before its group does.
                let hi = lo + len;
                let groups = src[start..start + (len - 1) * s].chunks_exact(s).map(|g| g[0]);
                r[lo..hi - 1].iter_mut().zip(groups).for_each(|(o, x)| *o = max(*o, x));
                r[hi - 1] = max(r[hi - 1], src[start + (len - 1) * s]);
            }
        }
        out.fill(f32::NEG_INFINITY);
        for (oy, o) in out.chunks_mut(self.wo).enumerate() {
            let (y0, y1) = self.range(oy, self.h);
            for r in rows.chunks(self.wo).take(y1).skip(y0) {
                o.iter_mut().zip(r).for_each(|(o, &x)| *o = max(*o, x));
            }
        }
    }
}

/// `v` (at `idx`) replaces the running maximum `best` (at `at`) when strictly larger or NaN.
#[inline(always)]
fn challenge(best: &mut f32, at: &mut u32, v: f32, idx: u32) {
    // Selected by bit masks, not branches: on random values a branch here was mispredicted about
    // every other time (the backward pass took 7x its forward's time).
    let wins = u32::from((v > *best) | v.is_nan()).wrapping_neg();
    *best = f32::from_bits((v.to_bits() & wins) | (best.to_bits() & !wins));
    *at = (idx & wins) | (*at & !wins);
}

/// The larger of `a` and `b`, NaN if either is.
fn max(a: f32, b: f32) -> f32 {
    if b > a || b.is_nan() { b } else { a }
}

/// Below this many output values a pass runs on one thread.
const PARALLEL_MIN: usize = 1 << 15;

fn forward(x: &FlexTensor, k: usize, s: usize, p: usize) -> FlexTensor {
    let g = Window::new(x, k, s, p);
    let xd = data(x);
    let shape = x.layout().shape();
    let per = g.ho * g.wo;
    let mut out = crate::conv::zeros(g.planes * per);
    let pool = |(i, o): (usize, &mut [f32])| {
        let mut rows = vec![0.0f32; g.h * g.wo];
        g.pool(&xd[i * g.h * g.w..][..g.h * g.w], &mut rows, o);
    };
    if out.len() >= PARALLEL_MIN {
        out.par_chunks_mut(per.max(1)).enumerate().for_each(pool);
    } else {
        out.chunks_mut(per.max(1)).enumerate().for_each(pool);
    }
    tensor(out, &[shape[0], shape[1], g.ho, g.wo])
}

/// The input gradient: each output's gradient added to its window's maximum.
fn backward(x: &FlexTensor, dy: &FlexTensor, k: usize, s: usize, p: usize) -> FlexTensor {
    let g = Window::new(x, k, s, p);
    let (xd, dyd) = (data(x), data(dy));
    let shape = x.layout().shape();
    let hw = g.h * g.w;
    assert!(u32::try_from(hw).is_ok(), "max_pool2d: a plane of {hw} values is too large");
    let mut dx = crate::conv::zeros(g.planes * hw);
    let scatter = |(i, d): (usize, &mut [f32])| {
        let plane = &xd[i * hw..][..hw];
        let grads = &dyd[i * g.ho * g.wo..][..g.ho * g.wo];
        let (mut best, mut at) = (vec![0.0f32; g.wo], vec![0u32; g.wo]);
        let (mut row_best, mut row_col) = (vec![0.0f32; g.h * g.wo], vec![0u32; g.h * g.wo]);
        let mut phases = vec![0.0f32; g.w.div_ceil(g.s) * g.s];
        crate::simd::vectorized(#[inline(always)] || {
            g.argmax_columns(plane, &mut row_best, &mut row_col, &mut phases);
            for (oy, row) in grads.chunks(g.wo.max(1)).enumerate() {
                g.argmax_rows(&row_best, &row_col, oy, &mut best, &mut at);
                for (&a, &v) in at.iter().zip(row) {
                    d[a as usize] += v;
                }
            }
        });
    };
    if dyd.len() >= PARALLEL_MIN {
        dx.par_chunks_mut(hw.max(1)).enumerate().for_each(scatter);
    } else {
        dx.chunks_mut(hw.max(1)).enumerate().for_each(scatter);
    }
    tensor(dx, &[shape[0], shape[1], g.h, g.w])
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::pool::MaxPool2dConfig;
    use burn::tensor::{Device, Distribution, TensorData};

    /// Forward and input gradient against burn's pooling (random values: no ties), for the
    /// ResNet stem's 3x3/2 with padding 1 on even and odd sizes, a 2x2/2 without padding and a
    /// batch large enough to pool in parallel.
    #[test]
    fn matches_burn_max_pool2d_forward_and_gradient() {
        for (case, &(b, c, h, w, k, s, p)) in [(2, 3, 12, 16, 3, 2, 1), (1, 2, 9, 7, 3, 2, 1), (2, 2, 8, 6, 2, 2, 0), (1, 4, 5, 5, 3, 1, 1), (4, 16, 30, 40, 3, 2, 1)].iter().enumerate() {
            let device = Device::flex().autodiff();
            device.seed(case as u64);
            let x = Tensor::<4>::random([b, c, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let ours = max_pool2d(x.clone(), k, s, p);
            let theirs = MaxPool2dConfig::new([k, k]).with_strides([s, s]).with_padding(PaddingConfig2d::Explicit(p, p, p, p)).init().forward(x.clone());
            assert_eq!(ours.dims(), theirs.dims(), "case {case}: shape");
            let upstream = Tensor::<4>::random(ours.dims(), Distribution::Normal(0.0, 1.0), &device);
            let ga = (ours.clone() * upstream.clone()).sum().backward();
            let gb = (theirs.clone() * upstream).sum().backward();
            let v = |t: Tensor<4>| t.into_data().try_to_vec::<f32>().expect("f32");
            assert_eq!(v(ours), v(theirs), "case {case}: forward");
            assert_eq!(v(x.grad(&ga).expect("dx")), v(x.grad(&gb).expect("dx")), "case {case}: dx");
        }
    }

    /// Ties and NaN follow PyTorch's rule: the first of equal maxima in row order takes the
    /// gradient, a NaN wins its window, and an all-negative window at the border ignores the
    /// padding.
    #[test]
    fn ties_and_nan_follow_pytorch() {
        let device = Device::flex().autodiff();
        // One 3x4 plane [1 1 -3 -2; 5 5 -1 -4; 5 5 7 NaN], two 2x2/2 windows over its first two
        // rows (the third is in no window).
        let x = Tensor::<4>::from_data(TensorData::new(vec![1.0, 1.0, -3.0, -2.0, 5.0, 5.0, -1.0, -4.0, 5.0, 5.0, 7.0, f32::NAN], [1, 1, 3, 4]), &device).require_grad();
        let y = max_pool2d(x.clone(), 2, 2, 0);
        let out: Vec<f32> = y.clone().into_data().try_to_vec().expect("f32");
        assert_eq!(out, [5.0, -1.0]);
        let dx: Vec<f32> = x.grad(&y.sum().backward()).expect("dx").into_data().try_to_vec().expect("f32");
        assert_eq!(dx, [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        // 3x3/2 with padding 1 over all-negative values: the padding never wins.
        let x = Tensor::<4>::from_data(TensorData::new(vec![-4.0, -3.0, -2.0, -1.0], [1, 1, 2, 2]), &device.clone()).require_grad();
        let out: Vec<f32> = max_pool2d(x, 3, 2, 1).into_data().try_to_vec().expect("f32");
        assert_eq!(out, [-1.0]);
        // A NaN wins its window.
        let x = Tensor::<4>::from_data(TensorData::new(vec![1.0, f32::NAN, 3.0, 2.0], [1, 1, 2, 2]), &device);
        let out: Vec<f32> = max_pool2d(x, 2, 2, 0).into_data().try_to_vec().expect("f32");
        assert!(out[0].is_nan());
    }
}
