//! Building blocks shared by the low-dimensional policies.

use burn::module::Module;
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig};
use burn::tensor::{Device, Tensor, activation};
use mimic_core::config::Activation;

/// A standard normal draw (Box-Muller) from our seeded generator.
pub fn standard_normal(rng: &mut mimic_core::rng::SplitMix64) -> f32 {
    let u1 = rng.next_f64().max(1e-12);
    let u2 = rng.next_f64();
    ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
}

/// Applies a hidden-layer nonlinearity (`0` relu, `1` gelu, `2` mish).
pub fn activate<const D: usize>(kind: usize, x: Tensor<D>) -> Tensor<D> {
    match kind {
        1 => activation::gelu(x),
        2 => activation::mish(x),
        _ => activation::relu(x),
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

/// A multilayer perceptron: hidden layers with activation and dropout, then a linear output.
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
            x = layer.forward(x);
            if i + 1 < n {
                x = self.dropout.forward(activate(self.activation, x));
            }
        }
        x
    }
}
