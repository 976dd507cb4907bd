//! Helpers for the tests of the kernels and of the models built on them.

use burn::tensor::Tensor;

/// The values of an f32 tensor (panics on any other dtype, so no comparison passes on empty data).
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32")
}

/// Within 1e-5 of the reference's largest value (`1 + max |b|`): gradients that sum many
/// products carry their large entries' rounding into the small ones.
pub fn assert_near(a: &[f32], b: &[f32], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: sizes");
    let scale = 1.0 + b.iter().fold(0.0f32, |m, y| m.max(y.abs()));
    let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max) / scale;
    assert!(worst < 1e-5, "{what}: worst difference {worst} of the largest value");
}
