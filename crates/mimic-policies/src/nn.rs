//! Building blocks shared by the low-dimensional policies.

use burn::module::Module;
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig};
use burn::tensor::{Device, Distribution, Tensor, activation};
use mimic_core::config::Activation;

/// Applies `d` as burn's `Dropout::forward` does (identity unless the layer trains on an autodiff
/// device; kept values scaled by `1 / (1 - p)`), with the mask of [`crate::fused::dropout_mask`]
/// for a seed from one draw of the device's generator. burn samples every mask element through its
/// ChaCha-backed distribution sampler, which took a quarter of a state-only ACT training step;
/// this keeps the masks seeded by the device seed (and so the loss curve deterministic) at a
/// fraction of the cost.
pub fn dropout<const D: usize>(d: &Dropout, x: Tensor<D>) -> Tensor<D> {
    match dropout_draw(d, &x.dims(), &x.device()) {
        Some((p, seed, offset)) => crate::fused::dropout_mask_at(x, p, seed, offset),
        None => x,
    }
}

/// The mask [`dropout`] would draw for an input of shape `dims` on `device`: its probability,
/// seed and offset (one draw of the device's generator), or None where the dropout is the
/// identity. For an operation that applies the mask itself, as the fused attention does to its
/// weights.
pub fn dropout_draw(d: &Dropout, dims: &[usize], device: &Device) -> Option<(f64, u64, u64)> {
    if !d.training.is_enabled() || d.prob == 0.0 || !device.is_autodiff() {
        return None;
    }
    let seed: Vec<f32> = Tensor::<1>::random([2], Distribution::Default, &crate::draw_device(device)).into_data().try_into_vec::<f32>().unwrap_or_default();
    let bits = |i: usize| u64::from(seed.get(i).map_or(0, |v| v.to_bits()));
    // Under a data-parallel batch shard, the mask of our rows is the whole batch's mask there
    // (every dropout input here is batch-first).
    Some((d.prob, bits(0) << 32 | bits(1), crate::shard::dropout_offset(dims)))
}

/// A standard normal draw (Box-Muller) from our seeded generator.
pub fn standard_normal(rng: &mut mimic_core::rng::SplitMix64) -> f32 {
    let u1 = rng.next_f64().max(1e-12);
    let u2 = rng.next_f64();
    ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
}

/// Applies a hidden-layer nonlinearity (`0` relu, `1` gelu, `2` mish); ReLU through
/// [`crate::fused::relu`] (in place, one pass backward).
pub fn activate<const D: usize>(kind: usize, x: Tensor<D>) -> Tensor<D> {
    match kind {
        1 => activation::gelu(x),
        2 => activation::mish(x),
        _ => crate::fused::relu(x),
    }
}

/// The code [`activate`] takes for a config activation.
pub fn activation_code(a: Activation) -> usize {
    match a {
        Activation::Relu => 0,
        Activation::Gelu => 1,
        Activation::Mish => 2,
    }
}

/// A multilayer perceptron: hidden layers with activation and dropout, then a linear output. The
/// layers run through [`crate::fused::linear`] (the product and bias in one op, each backward
/// product threaded by rows).
#[derive(Module, Debug)]
pub struct Mlp {
    /// Hidden layers then the output layer.
    pub layers: Vec<Linear>,
    /// Dropout after each hidden layer.
    pub dropout: Dropout,
    /// Activation code (see [`activate`]).
    pub activation: usize,
}

impl Mlp {
    /// `input -> hidden... -> output`; no hidden layer makes it linear.
    pub fn new(input: usize, hidden: &[usize], output: usize, activation: usize, dropout: f64, device: &Device) -> Self {
        let mut dims = vec![input];
        dims.extend_from_slice(hidden);
        dims.push(output);
        let layers = dims.windows(2).map(|w| LinearConfig::new(w[0], w[1]).init(device)).collect();
        Self { layers, dropout: DropoutConfig::new(dropout).init(), activation }
    }

    /// Shapes: `[B, input] -> [B, output]`.
    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let n = self.layers.len();
        for (i, layer) in self.layers.iter().enumerate() {
            x = crate::fused::linear(layer, x);
            if i + 1 < n {
                x = dropout(&self.dropout, activate(self.activation, x));
            }
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask(seed: u64, device: &Device) -> Vec<f32> {
        crate::fused::dropout_mask(Tensor::<2>::ones([64, 1000], device), 0.25, seed).into_data().try_into_vec::<f32>().expect("f32")
    }

    #[test]
    fn dropout_keeps_the_expected_fraction_scaled_and_follows_its_seed() {
        let device = crate::training_device();
        let a = mask(7, &device);
        let kept = a.iter().filter(|&&v| v != 0.0).count() as f64 / a.len() as f64;
        // 64000 Bernoulli(0.75) draws: the standard deviation of the fraction is 0.0017.
        assert!((kept - 0.75).abs() < 0.01, "kept {kept}");
        assert!(a.iter().all(|&v| v == 0.0 || (v - 1.0 / 0.75).abs() < 1e-6), "kept values are scaled by 1/(1-p)");
        // (Compared as booleans: a failing comparison of 64000 values would print them all.)
        assert!(a == mask(7, &device), "the same seed gives the same mask");
        assert!(a != mask(8, &device), "another seed gives another mask");
        // On the training device the seed comes from the device's generator (seeded per training
        // step; the trainer's same-seed-same-curve test covers it): masks differ between calls,
        // and the gradient is the mask.
        let d = DropoutConfig::new(0.25).init();
        let x = Tensor::<2>::ones([64, 1000], &device).require_grad();
        let y = dropout(&d, x.clone());
        let z = dropout(&d, x.clone());
        let g: Vec<f32> = x.grad(&y.clone().sum().backward()).expect("grad").into_data().try_into_vec::<f32>().expect("f32");
        let y: Vec<f32> = y.into_data().try_into_vec::<f32>().expect("f32");
        let z: Vec<f32> = z.into_data().try_into_vec::<f32>().expect("f32");
        assert!(g == y, "d(sum(mask * x))/dx is the mask");
        assert!(y != z, "two calls draw two masks");
        let kept = y.iter().filter(|&&v| v != 0.0).count() as f64 / y.len() as f64;
        assert!((kept - 0.75).abs() < 0.01, "kept {kept} through the device-seeded path");
    }

    #[test]
    fn dropout_is_the_identity_off_training() {
        let x = Tensor::<2>::ones([4, 5], &crate::inference_device());
        let y = dropout(&DropoutConfig::new(0.5).init(), x.clone());
        assert_eq!(y.into_data(), x.into_data(), "inference device");
        let device = crate::training_device();
        let x = Tensor::<2>::ones([4, 5], &device);
        let y = dropout(&DropoutConfig::new(0.0).init(), x.clone());
        assert_eq!(y.into_data(), x.into_data(), "p = 0");
    }
}
