//! The convolutions of ACT's ResNet18 at 120x160, one at a time: a training pass (forward and
//! every gradient, batch 8; the stem without the input's gradient, as in training) and a
//! single-image forward, each the median of `REPS` runs, on a worker of the thread pool as the
//! trainer and the policy run them. `scripts/bench/conv_layers.sh` runs it beside PyTorch.
//!   cargo run --example conv_layers -- [LAYER] [REPS]
use std::time::Instant;

use burn::tensor::{Device, Distribution, Tensor};
use mimic_policies::conv::conv2d;

/// (name, C_in, C_out, kernel, stride, padding, H, W) of each distinct convolution.
const LAYERS: [(&str, usize, usize, usize, usize, usize, usize, usize); 11] = [
    ("stem", 3, 64, 7, 2, 3, 120, 160),
    ("l1", 64, 64, 3, 1, 1, 30, 40),
    ("l2a", 64, 128, 3, 2, 1, 30, 40),
    ("l2ds", 64, 128, 1, 2, 0, 30, 40),
    ("l2", 128, 128, 3, 1, 1, 15, 20),
    ("l3a", 128, 256, 3, 2, 1, 15, 20),
    ("l3ds", 128, 256, 1, 2, 0, 15, 20),
    ("l3", 256, 256, 3, 1, 1, 8, 10),
    ("l4a", 256, 512, 3, 2, 1, 8, 10),
    ("l4ds", 256, 512, 1, 2, 0, 8, 10),
    ("l4", 512, 512, 3, 1, 1, 4, 5),
];

fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() {
    let only = std::env::args().nth(1).filter(|a| a != "all");
    let reps: usize = std::env::args().nth(2).and_then(|v| v.parse().ok()).unwrap_or(7).max(1);
    let (train, plain) = (Device::flex().autodiff(), Device::flex());
    for (name, ci, co, k, s, p, h, w) in LAYERS {
        if only.as_deref().is_some_and(|o| o != name) {
            continue;
        }
        let x = Tensor::<4>::random([8, ci, h, w], Distribution::Normal(0.0, 1.0), &train);
        let x = if name == "stem" { x } else { x.require_grad() };
        let wt = Tensor::<4>::random([co, ci, k, k], Distribution::Normal(0.0, 1.0), &train).require_grad();
        let bias = Tensor::<1>::zeros([co], &train).require_grad();
        let x1 = Tensor::<4>::random([1, ci, h, w], Distribution::Normal(0.0, 1.0), &plain);
        let (w1, b1) = (Tensor::<4>::random([co, ci, k, k], Distribution::Normal(0.0, 1.0), &plain), Tensor::<1>::zeros([co], &plain));
        let step = || {
            let grads = conv2d(x.clone(), wt.clone(), bias.clone(), s, p).sum().backward();
            assert!(wt.grad(&grads).is_some());
        };
        let infer = || conv2d(x1.clone(), w1.clone(), b1.clone(), s, p).into_data();
        let (t_train, t_infer) = mimic_policies::on_pool(|| {
            for _ in 0..2 {
                step();
                infer();
            }
            let (mut a, mut b) = (Vec::new(), Vec::new());
            for _ in 0..reps {
                let t = Instant::now();
                step();
                a.push(t.elapsed().as_secs_f64());
                let t = Instant::now();
                (0..5).for_each(|_| drop(infer()));
                b.push(t.elapsed().as_secs_f64() / 5.0);
            }
            (median(a), median(b))
        });
        println!("{name:5} train {:7.2} ms  infer {:6.3} ms", 1e3 * t_train, 1e3 * t_infer);
    }
}
