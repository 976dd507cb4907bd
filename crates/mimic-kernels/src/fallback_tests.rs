//! Every operation's burn-op path against its fast path, on flex itself: the forward values and
//! the gradients of every differentiable input, within 1e-4 of the reference's largest value.

use burn::module::Module;
use burn::nn::{LayerNormConfig, LinearConfig};
use burn::tensor::{Device, Distribution, Tensor, TensorData};

use crate::testing::values;

/// These tests compare against the fast path: it must be the one the wrappers take.
fn fast_path_in_use() {
    assert_eq!(crate::selected(), crate::Kernels::Fast, "run these tests without MIMIC_KERNELS=burn: they compare the burn path against the fast one");
}

/// Within 1e-4 of `1 + max |b|`.
fn close(a: &[f32], b: &[f32], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: sizes");
    assert!(!a.is_empty(), "{what}: something to compare");
    let scale = 1.0 + b.iter().fold(0.0f32, |m, y| m.max(y.abs()));
    let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max) / scale;
    assert!(worst < 1e-4, "{what}: worst difference {worst:e} of the largest value");
}

fn device(seed: u64) -> Device {
    fast_path_in_use();
    let d = Device::flex().autodiff();
    d.seed(seed);
    d
}

fn random<const D: usize>(shape: [usize; D], d: &Device) -> Tensor<D> {
    Tensor::random(shape, Distribution::Normal(0.0, 1.0), d).require_grad()
}

fn grad<const D: usize>(t: &Tensor<D>, g: &burn::tensor::Gradients) -> Vec<f32> {
    values(t.grad(g).expect("a gradient"))
}

/// `sum(y * u)` for a fixed random `u`: every output element weighted differently, so the
/// gradients are the general ones, not only the column sums.
fn weighted<const D: usize>(y: Tensor<D>, u: &Tensor<D>) -> Tensor<1> {
    (y * u.clone()).sum()
}

#[test]
fn convolution_forward_and_gradients() {
    // The stem (7x7/2), a stride-1 3x3 over wide rows (the shifted products), a strided 3x3 and
    // a 1x1/2 downsample.
    for (case, &(b, ci, h, w, co, k, s, p)) in [(2, 3, 20, 24, 8, 7, 2, 3), (2, 4, 9, 40, 6, 3, 1, 1), (3, 5, 11, 9, 4, 3, 2, 1), (2, 6, 8, 8, 5, 1, 2, 0)].iter().enumerate() {
        let d = device(case as u64);
        let (x, wt, bias) = (random([b, ci, h, w], &d), random([co, ci, k, k], &d), random([co], &d));
        let scale = Tensor::<1>::random([co], Distribution::Uniform(0.5, 2.0), &d);
        let fast = crate::conv::conv2d_scaled(x.clone(), wt.clone(), scale.clone(), bias.clone(), s, p);
        let slow = crate::conv::conv2d_scaled_burn(x.clone(), wt.clone(), scale, bias.clone(), s, p);
        assert_eq!(fast.dims(), slow.dims());
        close(&values(fast.clone()), &values(slow.clone()), &format!("conv case {case}: forward"));
        let u = Tensor::random(fast.dims(), Distribution::Normal(0.0, 1.0), &d);
        let (gf, gs) = (weighted(fast, &u).backward(), weighted(slow, &u).backward());
        for (name, t) in [("input", &x), ("weight", &wt)] {
            close(&grad(t, &gf), &grad(t, &gs), &format!("conv case {case}: {name} gradient"));
        }
        close(&grad(&bias, &gf), &grad(&bias, &gs), &format!("conv case {case}: bias gradient"));
    }
}

#[test]
fn max_pooling_forward_and_gradient() {
    let d = device(1);
    let x = random([2, 3, 15, 12], &d);
    let (fast, slow) = (crate::pool::max_pool2d(x.clone(), 3, 2, 1), crate::pool::max_pool2d_burn(x.clone(), 3, 2, 1));
    close(&values(fast.clone()), &values(slow.clone()), "pool forward");
    let u = Tensor::random(fast.dims(), Distribution::Normal(0.0, 1.0), &d);
    close(&grad(&x, &weighted(fast, &u).backward()), &grad(&x, &weighted(slow, &u).backward()), "pool input gradient");
}

#[test]
fn layer_norm_forward_and_gradients() {
    let d = device(2);
    let ln = LayerNormConfig::new(32).with_epsilon(1e-5).init(&d);
    // Non-trivial affine parameters.
    let ln = ln.map(&mut RandomizeParams(d.clone()));
    let x = random([4, 7, 32], &d);
    let gamma = ln.gamma.val();
    let beta = ln.beta.as_ref().expect("beta").val();
    let fast = crate::fused::layer_norm(&ln, x.clone(), 1e-5);
    let slow = crate::fused::layer_norm_burn(x.clone(), gamma.clone(), beta.clone(), 1e-5);
    close(&values(fast.clone()), &values(slow.clone()), "layer norm forward");
    let u = Tensor::random(fast.dims(), Distribution::Normal(0.0, 1.0), &d);
    let (gf, gs) = (weighted(fast, &u).backward(), weighted(slow, &u).backward());
    close(&grad(&x, &gf), &grad(&x, &gs), "layer norm input gradient");
    close(&grad(&gamma, &gf), &grad(&gamma, &gs), "layer norm gamma gradient");
    close(&grad(&beta, &gf), &grad(&beta, &gs), "layer norm beta gradient");
}

/// Replaces every parameter by normal values (on the same device, still trainable).
struct RandomizeParams(Device);

impl burn::module::ModuleMapper for RandomizeParams {
    fn map_float<const D: usize>(&mut self, param: burn::module::Param<Tensor<D>>) -> burn::module::Param<Tensor<D>> {
        let dims = param.val().dims();
        param.map(|_| Tensor::random(dims, Distribution::Normal(0.5, 1.0), &self.0).require_grad())
    }
}

#[test]
fn linear_forward_and_gradients() {
    let d = device(3);
    let layer = LinearConfig::new(16, 24).init(&d);
    let x = random([3, 5, 16], &d);
    let w = layer.weight.val();
    let b = layer.bias.as_ref().expect("bias").val();
    let fast = crate::fused::linear(&layer, x.clone());
    let slow = crate::fused::linear_burn(x.clone().reshape([15, 16]), w.clone(), b.clone()).reshape([3, 5, 24]);
    close(&values(fast.clone()), &values(slow.clone()), "linear forward");
    let u = Tensor::random(fast.dims(), Distribution::Normal(0.0, 1.0), &d);
    let (gf, gs) = (weighted(fast, &u).backward(), weighted(slow, &u).backward());
    close(&grad(&x, &gf), &grad(&x, &gs), "linear input gradient");
    close(&grad(&w, &gf), &grad(&w, &gs), "linear weight gradient");
    close(&grad(&b, &gf), &grad(&b, &gs), "linear bias gradient");
}

#[test]
fn dropout_relu_and_softmax_forward_and_gradients() {
    let d = device(4);
    let x = random([6, 5, 70], &d);
    let u = Tensor::random([6, 5, 70], Distribution::Normal(0.0, 1.0), &d);
    type Pair = (&'static str, fn(Tensor<3>) -> Tensor<3>, fn(Tensor<3>) -> Tensor<3>);
    let pairs: [Pair; 4] = [
        ("dropout", |t| crate::fused::dropout_mask_at(t, 0.3, 99, 0), |t| crate::fused::dropout_mask_burn(t, 0.3, 99, 0)),
        ("dropout at an offset", |t| crate::fused::dropout_mask_at(t, 0.3, 99, 1234), |t| crate::fused::dropout_mask_burn(t, 0.3, 99, 1234)),
        ("relu", crate::fused::relu, burn::tensor::activation::relu),
        ("softmax", crate::fused::softmax_last, |t| burn::tensor::activation::softmax(t, 2)),
    ];
    for (name, fast, slow) in pairs {
        // ReLU may work in place: each path gets its own copy of the input's values.
        let (a, b) = (fast(x.clone() * 1.0), slow(x.clone() * 1.0));
        close(&values(a.clone()), &values(b.clone()), &format!("{name} forward"));
        close(&grad(&x, &weighted(a, &u).backward()), &grad(&x, &weighted(b, &u).backward()), &format!("{name} gradient"));
    }
    // The dropout masks are the same bits, not only close.
    let ones = Tensor::<2>::ones([9, 100], &Device::flex());
    assert_eq!(values(crate::fused::dropout_mask_at(ones.clone(), 0.4, 5, 77)), values(crate::fused::dropout_mask_burn(ones, 0.4, 5, 77)));
}

#[test]
fn adamw_steps_and_the_sum_of_squares() {
    fast_path_in_use();
    let d = Device::flex();
    d.seed(5);
    let shape = [300, 70];
    let w0 = Tensor::<2>::random(shape, Distribution::Normal(0.0, 1.0), &d);
    let (mut fast, mut slow) = ((w0.clone(), w0.zeros_like(), w0.zeros_like()), (w0.clone(), w0.zeros_like(), w0.zeros_like()));
    for t in 1..=3 {
        let g = Tensor::<2>::random(shape, Distribution::Normal(0.0, 1.0), &d);
        let (b1, b2) = (0.9f32, 0.999f32);
        let hyper = vec![b1, b2, 1e-8, 1.0 - 1e-3 * 0.01, 1e-3, 1.0 - b1.powi(t), 1.0 - b2.powi(t), 0.5];
        let (w, m, v) = <burn::backend::Dispatch as crate::optim::AdamWOps>::mimic_adamw(fast.0.into_dispatch(), g.clone().into_dispatch(), fast.1.into_dispatch(), fast.2.into_dispatch(), hyper.clone());
        fast = (Tensor::from_dispatch(w), Tensor::from_dispatch(m), Tensor::from_dispatch(v));
        slow = crate::optim::adamw_burn(slow.0, g, slow.1, slow.2, &hyper);
    }
    close(&values(fast.0.clone()), &values(slow.0), "AdamW parameter");
    close(&values(fast.1), &values(slow.1), "AdamW first moment");
    close(&values(fast.2), &values(slow.2), "AdamW second moment");
    let x = Tensor::<2>::from_data(TensorData::new((0..21_000).map(|i| ((i % 97) as f32 - 48.0) * 0.01).collect::<Vec<f32>>(), [300, 70]), &d);
    let (a, b) = (crate::optim::sum_squares(x.clone()), crate::optim::sum_squares_burn(x));
    assert!((a - b).abs() <= 1e-4 * a.abs(), "sum of squares {a} vs {b}");
}
