//! The convolution op with Winograd's algorithm turned on everywhere it applies (by default it
//! runs on large maps only), in a process of its own so that switching the mode cannot reach the
//! other tests: forward and every gradient
//! against burn's own convolution, and bit-identical results on reruns and on any thread count.

use burn::tensor::module::conv2d as burn_conv2d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Distribution, Tensor};
use mimic_kernels::conv::{Winograd, conv2d, conv2d_scaled, set_winograd, winograd_choice};
use mimic_kernels::testing::{assert_near, values};

/// `(batch, C_in, H, W, C_out)`: one block of tiles and a second that ends inside a tile row
/// (odd height), ten blocks run in parallel, and a deep stage's small maps.
const CASES: [[usize; 5]; 3] = [[2, 16, 15, 20, 24], [4, 16, 30, 40, 16], [4, 32, 8, 10, 32]];

#[test]
fn matches_burn_conv2d_forward_and_gradients() {
    set_winograd(Winograd::On);
    for (case, &[b, ci, h, w, co]) in CASES.iter().enumerate() {
        assert_eq!(winograd_choice([b, ci, h, w], [co, ci, 3, 3], 1, 1), Some(false), "case {case}: Winograd applies; the default leaves maps this small to the direct products");
        let device = Device::flex().autodiff();
        device.seed(case as u64);
        let x = Tensor::<4>::random([b, ci, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
        let wt = Tensor::<4>::random([co, ci, 3, 3], Distribution::Normal(0.0, 0.2), &device).require_grad();
        let bias = Tensor::<1>::random([co], Distribution::Normal(0.0, 1.0), &device).require_grad();
        let scale = Tensor::<1>::random([co], Distribution::Uniform(0.5, 2.0), &device);
        let ours = conv2d_scaled(x.clone(), wt.clone(), scale.clone(), bias.clone(), 1, 1);
        let theirs = burn_conv2d(x.clone(), wt.clone(), None, ConvOptions::new([1, 1], [1, 1], [1, 1], 1)) * scale.reshape([1, co, 1, 1]) + bias.clone().reshape([1, co, 1, 1]);
        let upstream = Tensor::<4>::random(ours.dims(), Distribution::Normal(0.0, 1.0), &device);
        let ga = (ours.clone() * upstream.clone()).sum().backward();
        let gb = (theirs.clone() * upstream).sum().backward();
        assert_near(&values(ours), &values(theirs), &format!("case {case}: forward"));
        assert_near(&values(x.grad(&ga).expect("dx")), &values(x.grad(&gb).expect("dx")), &format!("case {case}: dx"));
        assert_near(&values(wt.grad(&ga).expect("dw")), &values(wt.grad(&gb).expect("dw")), &format!("case {case}: dw"));
        assert_near(&values(bias.grad(&ga).expect("db").reshape([1, co])), &values(bias.grad(&gb).expect("db").reshape([1, co])), &format!("case {case}: db"));
    }
}

#[test]
fn bit_identical_on_reruns_and_on_any_thread_count() {
    set_winograd(Winograd::On);
    for (case, &[b, ci, h, w, co]) in CASES.iter().enumerate() {
        let device = Device::flex().autodiff();
        device.seed(10 + case as u64);
        let x = Tensor::<4>::random([b, ci, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
        let wt = Tensor::<4>::random([co, ci, 3, 3], Distribution::Normal(0.0, 0.2), &device).require_grad();
        let bias = Tensor::<1>::zeros([co], &device).require_grad();
        let run = || {
            let y = conv2d(x.clone(), wt.clone(), bias.clone(), 1, 1);
            let g = (y.clone() * y.clone()).sum().backward();
            (values(y), values(x.grad(&g).expect("dx")), values(wt.grad(&g).expect("dw")))
        };
        let first = run();
        assert!(run() == first, "case {case}: a rerun differs");
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool");
            assert!(pool.install(run) == first, "case {case}: {threads} threads differ");
        }
    }
}

/// Which of ResNet18's convolutions the default picks Winograd's algorithm for: none at the
/// shipped configs' image sizes, every 3x3 stride-1 one at 480x640, never a strided or 1x1 one.
#[test]
fn the_default_uses_it_on_large_maps_only() {
    let stages = |h: usize, w: usize| -> Vec<Option<bool>> { (0..4).map(|s| winograd_choice([1, 64 << s, h / (4 << s), w / (4 << s)], [64 << s, 64 << s, 3, 3], 1, 1)).collect() };
    assert_eq!(stages(96, 128), [Some(false), None, None, None], "96x128: the deeper maps have too few tiles for one image");
    assert_eq!(stages(120, 160), [Some(false), Some(false), None, None]);
    assert_eq!(stages(240, 320), [Some(true), Some(true), Some(false), None]);
    assert_eq!(stages(480, 640), [Some(true); 4]);
    assert_eq!(winograd_choice([1, 64, 120, 160], [128, 64, 3, 3], 2, 1), None, "stride 2");
    assert_eq!(winograd_choice([1, 64, 120, 160], [128, 64, 1, 1], 1, 0), None, "1x1");
}
