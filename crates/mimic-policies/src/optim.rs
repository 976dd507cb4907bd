//! AdamW (Loshchilov and Hutter, "Decoupled Weight Decay Regularization", ICLR 2019) as one
//! pass over each parameter's values, gradient and moments.
//!
//! burn's `AdamW` computes the same update as about fifteen separate tensor operations, each a
//! full pass over the parameter with a fresh allocation; on ACT's 18.8M parameters that was about
//! 120-170 ms of a training step. [`FusedAdamW`] does the same arithmetic in the same order on
//! the raw values, so its results match burn's, and it keeps burn's state type
//! ([`AdamWState`]): optimizer files written by either load into the other.

use burn::optim::{AdamWState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;

/// AdamW with decoupled weight decay, no AMSGrad.
#[derive(Debug, Clone, Copy)]
pub struct FusedAdamW {
    /// Decay of the first moment.
    pub beta_1: f32,
    /// Decay of the second moment.
    pub beta_2: f32,
    /// Added to the root of the second moment.
    pub epsilon: f32,
    /// Weight decay, multiplied by the learning rate.
    pub weight_decay: f32,
}

impl FusedAdamW {
    /// A module optimizer applying this to every parameter.
    pub fn init(self) -> ModuleOptimizer {
        ModuleOptimizer::from(self)
    }
}

/// Values per parallel piece: below this a parameter is updated on the calling thread.
const PIECE: usize = 1 << 16;

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("AdamW: f32 values")
}

impl Optimizer for FusedAdamW {
    type State<const D: usize> = AdamWState<D>;

    fn step<const D: usize>(&self, lr: LearningRate, tensor: Tensor<D>, grad: Tensor<D>, state: Option<Self::State<D>>) -> (Tensor<D>, Option<Self::State<D>>) {
        let device = tensor.device();
        let shape = tensor.shape();
        let mut w = values(tensor);
        let g = values(grad);
        let n = w.len();
        // A first step starts from zero moments: `beta * 0 + (1 - beta) * g` is exactly burn's
        // initial `(1 - beta) * g`.
        let (time, mut m, mut v) = match state {
            Some(s) => (s.momentum.time + 1, values(s.momentum.moment_1), values(s.momentum.moment_2)),
            None => (1, vec![0.0f32; n], vec![0.0f32; n]),
        };
        assert!(g.len() == n && m.len() == n && v.len() == n, "AdamW: parameter, gradient and moments differ in size");
        let (b1, b2, eps) = (self.beta_1, self.beta_2, self.epsilon);
        let (f1, f2) = (1.0 - b1, 1.0 - b2);
        let t = time as i32;
        let (c1, c2) = (1f32 - b1.powi(t), 1f32 - b2.powi(t));
        let decay_rate = lr * self.weight_decay as f64;
        let keep = (1.0 - decay_rate) as f32;
        let lr32 = lr as f32;
        // Without decay `keep` is 1 and `w * 1` is `w`: the same values as skipping it.
        let keep = if decay_rate == 0.0 { 1.0 } else { keep };
        // Indexed over equal lengths so the loop compiles to vector instructions.
        let update = |w: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]| {
            let n = w.len();
            let (m, v, g) = (&mut m[..n], &mut v[..n], &g[..n]);
            for i in 0..n {
                let gi = g[i];
                let mi = m[i] * b1 + gi * f1;
                let vi = v[i] * b2 + gi * gi * f2;
                m[i] = mi;
                v[i] = vi;
                let delta = (mi / c1) / ((vi / c2).sqrt() + eps);
                w[i] = w[i] * keep - delta * lr32;
            }
        };
        if n < 2 * PIECE {
            update(&mut w, &mut m, &mut v, &g);
        } else {
            w.par_chunks_mut(PIECE).zip(m.par_chunks_mut(PIECE)).zip(v.par_chunks_mut(PIECE)).zip(g.par_chunks(PIECE)).for_each(|(((w, m), v), g)| update(w, m, v, g));
        }
        let tensor = |x: Vec<f32>| Tensor::<D>::from_data(TensorData::new(x, shape.clone()), &device);
        let momentum = AdaptiveMomentumState { time, moment_1: tensor(m), moment_2: tensor(v), max_moment_2: None };
        (tensor(w), Some(AdamWState { momentum }))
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

    /// Five steps of ours and of burn's AdamW from the same start on the same gradients reach
    /// the same weights (to f32 rounding), for a parameter below and one above the parallel
    /// threshold; and ours resumes from burn's saved state.
    #[test]
    fn matches_burns_adamw_and_loads_its_state() {
        let device = crate::training_device();
        device.seed(3);
        for (d_in, d_out) in [(7, 5), (400, 400)] {
            let start = LinearConfig::new(d_in, d_out).init(&device);
            let x = Tensor::<2>::random([16, d_in], Distribution::Normal(0.0, 1.0), &device);
            let ours = FusedAdamW { beta_1: 0.9, beta_2: 0.999, epsilon: 1e-5, weight_decay: 0.01 };
            let mut optims = [ours.init(), AdamWConfig::new().with_epsilon(1e-5).with_weight_decay(0.01).init()];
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
            let mut resumed = ours.init().load(dir.path().join("optim")).expect("our AdamW loads burn's state");
            let grads = || GradientsParams::from_grads((models[1].forward(x.clone()).powi_scalar(2)).mean().backward(), &models[1]);
            let theirs = optims[1].step(1e-2, models[1].clone(), grads());
            let mine = resumed.step(1e-2, models[1].clone(), grads());
            let worst = weights(&mine).iter().zip(weights(&theirs)).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-6, "{d_in}x{d_out}: a resumed step differs by {worst}");
            assert!(Module::num_params(&mine) == d_in * d_out + d_out);
        }
    }
}
