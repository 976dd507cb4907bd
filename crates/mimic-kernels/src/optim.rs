//! AdamW (Loshchilov and Hutter, "Decoupled Weight Decay Regularization", ICLR 2019) as one
//! pass over each parameter's values, gradient and moments.
//!
//! burn's `AdamW` computes the same update as about fifteen separate tensor operations, each a
//! full pass over the parameter with a fresh allocation; on ACT's 18.8M parameters that was about
//! 110-170 ms of a training step. [`FusedAdamW`] does the same arithmetic in the same order on
//! the raw values, in place where nothing else holds them (a burn backend extension on flex), so
//! its results match burn's, and it keeps burn's state type ([`AdamWState`]): optimizer files
//! written by either load into the other.

use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Flex, backend_extension};
use burn::optim::{AdamWState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer};
use burn::tensor::{Device, Tensor};
use rayon::prelude::*;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};

/// AdamW with decoupled weight decay, no AMSGrad.
#[derive(Debug, Clone)]
pub struct FusedAdamW {
    /// Decay of the first moment.
    pub beta_1: f32,
    /// Decay of the second moment.
    pub beta_2: f32,
    /// Added to the root of the second moment.
    pub epsilon: f32,
    /// Weight decay, multiplied by the learning rate.
    pub weight_decay: f32,
    /// The factor every gradient is multiplied by first (clipping by the global norm).
    grad_scale: GradScale,
}

/// A factor the optimizer multiplies every gradient by as it reads it, shared between the
/// optimizer and the training loop: clipping by the global norm sets it each step instead of
/// rewriting every gradient in a pass of its own. 1 until set.
#[derive(Debug, Clone)]
pub struct GradScale(Arc<AtomicU32>);

impl GradScale {
    fn new() -> Self {
        Self(Arc::new(AtomicU32::new(1f32.to_bits())))
    }

    /// Sets the factor for the next steps.
    pub fn set(&self, factor: f32) {
        self.0.store(factor.to_bits(), Ordering::Relaxed);
    }

    /// The current factor.
    pub fn get(&self) -> f32 {
        f32::from_bits(self.0.load(Ordering::Relaxed))
    }
}

impl FusedAdamW {
    /// AdamW with these moments' decays, epsilon and weight decay; gradients unscaled.
    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32, weight_decay: f32) -> Self {
        Self { beta_1, beta_2, epsilon, weight_decay, grad_scale: GradScale::new() }
    }

    /// The handle that scales the gradients of this optimizer and of its clones.
    pub fn grad_scale(&self) -> GradScale {
        self.grad_scale.clone()
    }

    /// A module optimizer applying this to every parameter.
    pub fn init(self) -> ModuleOptimizer {
        ModuleOptimizer::from(self)
    }
}

/// Values per parallel piece: a parameter of fewer than two pieces is updated on the calling
/// thread.
const PIECE: usize = 1 << 14;

/// The update as a backend operation on plain flex tensors (the optimizer sees the parameters
/// without autodiff): the moments, and the parameter when no other tensor shares it, are
/// updated in place.
#[backend_extension(Flex)]
pub trait AdamWOps: Backend {
    /// One AdamW step: `hyper` is `[beta_1, beta_2, epsilon, 1 - lr * weight_decay, lr, 1 -
    /// beta_1^t, 1 - beta_2^t, gradient scale]`. Returns the parameter and the two moments.
    fn mimic_adamw(w: FloatTensor<Self>, g: FloatTensor<Self>, m: FloatTensor<Self>, v: FloatTensor<Self>, hyper: Vec<f32>) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
    /// The sum of the squares of all values, as a one-element tensor (summed in f64).
    fn mimic_sum_squares(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// `sum(x^2)` over all of a gradient's values in one pass (for clipping by the global norm).
pub fn sum_squares<const D: usize>(x: Tensor<D>) -> f64 {
    if !crate::fast_on(&x.device()) {
        return sum_squares_burn(x);
    }
    let s = Tensor::<1>::from_dispatch(<burn::backend::Dispatch as AdamWOps>::mimic_sum_squares(x.into_dispatch()));
    f64::from(s.into_scalar::<f32>())
}

/// [`sum_squares`] in burn's own ops (any device; summed in f32 there).
pub fn sum_squares_burn<const D: usize>(x: Tensor<D>) -> f64 {
    f64::from(x.square().sum().into_scalar::<f32>())
}

/// One AdamW step in burn's own ops (any device), the same arithmetic as the fast pass:
/// `hyper` as [`AdamWOps::mimic_adamw`] takes it. Returns the parameter and the two moments.
pub fn adamw_burn<const D: usize>(w: Tensor<D>, g: Tensor<D>, m: Tensor<D>, v: Tensor<D>, hyper: &[f32]) -> (Tensor<D>, Tensor<D>, Tensor<D>) {
    let &[b1, b2, eps, keep, lr, c1, c2, scale] = hyper else { panic!("adamw_burn: 8 hyper-parameters, got {}", hyper.len()) };
    let g = g.mul_scalar(scale);
    let m = m.mul_scalar(b1) + g.clone().mul_scalar(1.0 - b1);
    let v = v.mul_scalar(b2) + g.square().mul_scalar(1.0 - b2);
    let delta = m.clone().div_scalar(c1) / (v.clone().div_scalar(c2).sqrt().add_scalar(eps));
    (w.mul_scalar(keep) - delta.mul_scalar(lr), m, v)
}

/// One AdamW step over a piece of a parameter, in place. Indexed over equal lengths so the loop
/// compiles to vector instructions.
#[inline(always)]
fn adamw_update(w: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], hyper: [f32; 10]) {
    let [b1, b2, f1, f2, eps, keep, lr, c1, c2, scale] = hyper;
    let n = w.len();
    let (m, v, g) = (&mut m[..n], &mut v[..n], &g[..n]);
    for i in 0..n {
        // `g * 1` is `g`: unscaled gradients are read as they are.
        let gi = g[i] * scale;
        let mi = m[i] * b1 + gi * f1;
        let vi = v[i] * b2 + gi * gi * f2;
        m[i] = mi;
        v[i] = vi;
        let delta = (mi / c1) / ((vi / c2).sqrt() + eps);
        w[i] = w[i] * keep - delta * lr;
    }
}

/// A tensor to update in place: itself when contiguous from the start (its storage is copied on
/// write when shared), else a contiguous copy. Read-only inputs go through [`crate::conv::data`].
fn owned_contiguous(t: FlexTensor) -> FlexTensor {
    let n = t.layout().num_elements();
    match t.layout().contiguous_offsets() {
        Some((0, end)) if end == n => t,
        _ => FlexTensor::from_data(t.into_data()),
    }
}

impl AdamWOps for Flex {
    fn mimic_adamw(w: FlexTensor, g: FlexTensor, m: FlexTensor, v: FlexTensor, hyper: Vec<f32>) -> (FlexTensor, FlexTensor, FlexTensor) {
        let [b1, b2, eps, keep, lr, c1, c2, scale] = hyper[..] else { panic!("AdamW: eight hyperparameters") };
        let (f1, f2) = (1.0 - b1, 1.0 - b2);
        let (mut w, mut m, mut v) = (owned_contiguous(w), owned_contiguous(m), owned_contiguous(v));
        let gd = crate::conv::data(&g);
        let n = w.layout().num_elements();
        assert!(gd.len() == n && m.layout().num_elements() == n && v.layout().num_elements() == n, "AdamW: parameter, gradient and moments differ in size");
        let update = |w: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]| crate::simd::vectorized(#[inline(always)] || adamw_update(w, m, v, g, [b1, b2, f1, f2, eps, keep, lr, c1, c2, scale]));
        {
            let (ws, ms, vs) = (&mut w.storage_mut::<f32>()[..n], &mut m.storage_mut::<f32>()[..n], &mut v.storage_mut::<f32>()[..n]);
            if n < 2 * PIECE {
                update(ws, ms, vs, &gd[..n]);
            } else {
                ws.par_chunks_mut(PIECE).zip(ms.par_chunks_mut(PIECE)).zip(vs.par_chunks_mut(PIECE)).zip(gd[..n].par_chunks(PIECE)).for_each(|(((w, m), v), g)| update(w, m, v, g));
            }
        }
        (w, m, v)
    }

    fn mimic_sum_squares(x: FlexTensor) -> FlexTensor {
        let xs = crate::conv::data(&x);
        // Eight running sums, so the additions (each waiting on the last) overlap and vectorize.
        let part = |c: &[f32]| {
            crate::simd::vectorized(#[inline(always)] || {
                let mut acc = [0.0f64; 8];
                let mut lanes = c.chunks_exact(8);
                for ch in &mut lanes {
                    for (a, &v) in acc.iter_mut().zip(ch) {
                        *a += f64::from(v * v);
                    }
                }
                acc.iter().sum::<f64>() + lanes.remainder().iter().map(|&v| f64::from(v * v)).sum::<f64>()
            })
        };
        let total: f64 = if xs.len() < 2 * PIECE { part(&xs) } else { xs.par_chunks(PIECE).map(part).collect::<Vec<f64>>().iter().sum() };
        crate::conv::tensor(vec![total as f32], &[1])
    }
}

impl Optimizer for FusedAdamW {
    type State<const D: usize> = AdamWState<D>;

    fn step<const D: usize>(&self, lr: LearningRate, tensor: Tensor<D>, grad: Tensor<D>, state: Option<Self::State<D>>) -> (Tensor<D>, Option<Self::State<D>>) {
        // A first step starts from zero moments: `beta * 0 + (1 - beta) * g` is exactly burn's
        // initial `(1 - beta) * g`.
        let (time, m, v) = match state {
            Some(s) => (s.momentum.time + 1, s.momentum.moment_1, s.momentum.moment_2),
            None => (1, tensor.zeros_like(), tensor.zeros_like()),
        };
        let (b1, b2) = (self.beta_1, self.beta_2);
        let t = time as i32;
        let decay_rate = lr * self.weight_decay as f64;
        // Without decay the factor is 1 and `w * 1` is `w`: the same values as skipping it.
        let keep = if decay_rate == 0.0 { 1.0 } else { (1.0 - decay_rate) as f32 };
        let hyper = vec![b1, b2, self.epsilon, keep, lr as f32, 1f32 - b1.powi(t), 1f32 - b2.powi(t), self.grad_scale.get()];
        if !crate::fast_on(&tensor.device()) {
            let (w, m, v) = adamw_burn(tensor, grad, m, v, &hyper);
            let momentum = AdaptiveMomentumState { time, moment_1: m, moment_2: v, max_moment_2: None };
            return (w, Some(AdamWState { momentum }));
        }
        let (w, m, v) = <burn::backend::Dispatch as AdamWOps>::mimic_adamw(tensor.into_dispatch(), grad.into_dispatch(), m.into_dispatch(), v.into_dispatch(), hyper);
        let momentum = AdaptiveMomentumState { time, moment_1: Tensor::from_dispatch(m), moment_2: Tensor::from_dispatch(v), max_moment_2: None };
        (Tensor::from_dispatch(w), Some(AdamWState { momentum }))
    }

    fn to_device<const D: usize>(mut state: Self::State<D>, device: &Device) -> Self::State<D> {
        state.momentum = state.momentum.to_device(device);
        state
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Module;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::{AdamWConfig, GradientsParams};
    use burn::tensor::Distribution;

    fn weights(l: &Linear) -> Vec<f32> {
        let mut v = l.weight.val().into_data().try_to_vec::<f32>().expect("f32");
        v.extend(l.bias.as_ref().expect("bias").val().into_data().try_to_vec::<f32>().expect("f32"));
        v
    }

    /// A gradient scale of `c` steps exactly as gradients multiplied by `c` beforehand.
    #[test]
    fn grad_scale_equals_scaling_the_gradients() {
        let device = Device::flex().autodiff();
        device.seed(6);
        let start = LinearConfig::new(300, 500).init(&device);
        let x = Tensor::<2>::random([16, 300], Distribution::Normal(0.0, 1.0), &device);
        let grads = |m: &Linear| GradientsParams::from_grads((m.forward(x.clone()).powi_scalar(2)).mean().backward(), m);
        let scaled = FusedAdamW::new(0.9, 0.999, 1e-5, 0.01);
        scaled.grad_scale().set(0.25);
        let (mut a, mut b) = (scaled.init(), FusedAdamW::new(0.9, 0.999, 1e-5, 0.01).init());
        let (mut ma, mut mb) = (start.clone(), start);
        for _ in 0..3 {
            let ga = grads(&ma);
            let mut gb = grads(&mb);
            // The same gradients multiplied by 0.25 before the step.
            let (w_id, b_id) = (mb.weight.id, mb.bias.as_ref().expect("bias").id);
            let dw = gb.remove::<2>(w_id).expect("weight gradient");
            gb.register(w_id, dw.mul_scalar(0.25));
            let db = gb.remove::<1>(b_id).expect("bias gradient");
            gb.register(b_id, db.mul_scalar(0.25));
            ma = a.step(1e-2, ma, ga);
            mb = b.step(1e-2, mb, gb);
        }
        assert!(weights(&ma) == weights(&mb), "the scaled steps differ");
    }

    /// Five steps of ours and of burn's AdamW from the same start on the same gradients reach
    /// the same weights (to f32 rounding), for a parameter below and one above the parallel
    /// threshold; and ours resumes from burn's saved state.
    #[test]
    fn matches_burns_adamw_and_loads_its_state() {
        let device = Device::flex().autodiff();
        device.seed(3);
        for (d_in, d_out) in [(7, 5), (400, 400)] {
            let start = LinearConfig::new(d_in, d_out).init(&device);
            let x = Tensor::<2>::random([16, d_in], Distribution::Normal(0.0, 1.0), &device);
            let ours = FusedAdamW::new(0.9, 0.999, 1e-5, 0.01);
            let mut optims = [ours.clone().init(), AdamWConfig::new().with_epsilon(1e-5).with_weight_decay(0.01).init()];
            let mut models = [start.clone(), start.clone()];
            for _ in 0..5 {
                for (model, optim) in models.iter_mut().zip(optims.iter_mut()) {
                    let loss = (model.forward(x.clone()).powi_scalar(2)).mean();
                    let grads = GradientsParams::from_grads(loss.backward(), &*model);
                    *model = optim.step(1e-2, model.clone(), grads);
                }
            }
            let (a, b) = (weights(&models[0]), weights(&models[1]));
            let moved = a.iter().zip(weights(&start)).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(moved > 1e-3, "the weights moved ({moved})");
            let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-6, "{d_in}x{d_out}: ours and burn's differ by {worst}");

            // burn's saved moments drive our next step as they drive its own.
            let dir = tempfile::tempdir().expect("tempdir");
            optims[1].save(dir.path().join("optim")).expect("save");
            let mut resumed = ours.clone().init().load(dir.path().join("optim")).expect("our AdamW loads burn's state");
            let grads = || GradientsParams::from_grads((models[1].forward(x.clone()).powi_scalar(2)).mean().backward(), &models[1]);
            let theirs = optims[1].step(1e-2, models[1].clone(), grads());
            let mine = resumed.step(1e-2, models[1].clone(), grads());
            let worst = weights(&mine).iter().zip(weights(&theirs)).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-6, "{d_in}x{d_out}: a resumed step differs by {worst}");
            assert!(Module::num_params(&mine) == d_in * d_out + d_out);
        }
    }
}
