//! Softmax over the last dimension as one pass per row, with its own backward pass
//! (`dx = y * (dy - sum(dy * y))`). burn composes softmax from five tensor operations (max,
//! subtract, exp, sum, divide), each a full pass with broadcasting, and differentiates each of
//! them; on ACT's attention weights (`[8, 8, 102, 102]` in the CVAE encoder) that took 5.5 ms per
//! layer forward. Like [`crate::conv`], a burn backend extension for flex with a hand-written
//! backward for `Autodiff<Flex>`, f32 only.

use std::borrow::Cow;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Flex, backend_extension};
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

/// The fused operations as backend operations (flex, with or without autodiff).
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// Softmax over the last dimension; the shape is kept.
    fn mimic_softmax(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// Softmax over the last dimension of `x`: `exp(x - max) / sum(exp(x - max))` per row (a row of
/// `-inf` gives NaN, as burn's does).
pub fn softmax_last<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::mimic_softmax(x.into_dispatch()))
}

impl FusedOps for Flex {
    fn mimic_softmax(x: FlexTensor) -> FlexTensor {
        softmax_forward(&x)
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

fn data(t: &FlexTensor) -> Cow<'_, [f32]> {
    match t.layout().contiguous_offsets() {
        Some((start, end)) => Cow::Borrowed(&t.storage::<f32>()[start..end]),
        None => Cow::Owned(t.to_contiguous().into_data().try_to_vec::<f32>().expect("softmax: f32 tensor")),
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
    let mut y = vec![0.0f32; xd.len()];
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
    FlexTensor::from_data(TensorData::new(y, dims))
}

fn softmax_backward(y: &FlexTensor, dy: &FlexTensor) -> FlexTensor {
    let (dims, cols) = shape_of(y);
    let (yd, dyd) = (data(y), data(dy));
    assert_eq!(yd.len(), dyd.len(), "softmax backward: gradient and output differ in size");
    let mut dx = vec![0.0f32; yd.len()];
    let per = rows_per_piece(cols) * cols.max(1);
    dx.par_chunks_mut(per).zip(yd.par_chunks(per).zip(dyd.par_chunks(per))).for_each(|(dp, (yp, gp))| {
        for ((dr, yr), gr) in dp.chunks_mut(cols.max(1)).zip(yp.chunks(cols.max(1))).zip(gp.chunks(cols.max(1))) {
            let dot: f32 = yr.iter().zip(gr).map(|(a, b)| a * b).sum();
            for ((d, &yv), &gv) in dr.iter_mut().zip(yr).zip(gr) {
                *d = yv * (gv - dot);
            }
        }
    });
    FlexTensor::from_data(TensorData::new(dx, dims))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::activation::softmax;
    use burn::tensor::{Device, Distribution};

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().expect("f32")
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
            assert_close(&values(x.grad(&ga).expect("dx")), &values(x.grad(&gb).expect("dx")), "gradients");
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
