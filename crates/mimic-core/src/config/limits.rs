//! The largest sizes mimic builds a model with, whichever file they come from: an experiment
//! config (`config.toml`), a checkpoint's `policy.json` or `act.json`, or a LeRobot
//! `config.json`. A size read from a file is checked against these before anything it sizes is
//! allocated (and, where a weights file comes with it, against the shapes that file holds), so a
//! mistyped or hostile number is an error naming the file and key instead of an allocation the
//! process cannot survive. Each bound is far above what the models here are trained at (ACT's
//! default width 512, feed-forward 3200, 4 layers, chunks of 100, ALOHA's 14-value state).

/// Widest layer or feature vector: hidden widths, `dim_model`, `dim_feedforward`, latent size,
/// state, environment state and action sizes, image-trunk channels.
pub const MAX_WIDTH: usize = 65_536;

/// Most layers (or residual blocks, or backbone blocks per stage) of one stack.
pub const MAX_LAYERS: usize = 256;

/// Longest action chunk (actions per query).
pub const MAX_CHUNK_SIZE: usize = 16_384;

/// Most values in one action chunk (`chunk_size * action_dim`): the size of a chunked head's
/// output and of the action bounds and queues sized by it.
pub const MAX_CHUNK_VALUES: usize = 1 << 22;

/// Longest image side, in pixels (height or width; also the channel count).
pub const MAX_IMAGE_SIDE: usize = 8_192;

/// Most cameras one policy reads.
pub const MAX_CAMERAS: usize = 64;

/// Most components of a mixture of ProMPs (each holds a full weight covariance).
pub const MAX_PROMP_COMPONENTS: usize = 16;

/// Most mixture components of a mixture-density head.
pub const MAX_COMPONENTS: usize = 1_024;

/// Most candidate actions sampled per query or counter-examples per sample (IBC).
pub const MAX_SAMPLES: usize = 1 << 20;

/// Most basis functions per dimension of a movement primitive (DMP, ProMP).
pub const MAX_BASES: usize = 4_096;

/// Most weights (f32 values) a config may describe: 2^30, 4 GiB of parameters, about 20 times
/// ACT's default size. Counted as a lower bound (the weight matrices a config's sizes fix) with
/// checked arithmetic.
pub const MAX_PARAMETERS: u64 = 1 << 30;

/// `Err("{value} is above the largest supported {max}")` when `value > max`.
pub fn at_most(value: usize, max: usize) -> Result<usize, String> {
    if value > max { Err(format!("{value} is above the largest supported {max}")) } else { Ok(value) }
}

/// Weights of the linear layers of an MLP through `dims` (input, hidden..., output), `None` on
/// overflow.
pub fn mlp_weights(dims: &[usize]) -> Option<u64> {
    dims.windows(2).try_fold(0u64, |acc, w| acc.checked_add((w[0] as u64).checked_mul(w[1] as u64)?))
}

/// Weight matrices of ACT's transformer at width `d` and feed-forward width `ff`: 4 d^2 for each
/// self-attention, 4 d^2 more for each decoder layer's cross-attention, 2 d ff for each
/// feed-forward block (biases and norms not counted), `None` on overflow.
pub fn transformer_weights(d: usize, ff: usize, encoder_layers: usize, decoder_layers: usize, vae_layers: usize) -> Option<u64> {
    let (d, ff) = (d as u64, ff as u64);
    let attention = d.checked_mul(d)?.checked_mul(4)?;
    let feed_forward = d.checked_mul(ff)?.checked_mul(2)?;
    let encoder_layer = attention.checked_add(feed_forward)?;
    let decoder_layer = encoder_layer.checked_add(attention)?;
    let encoders = (encoder_layers as u64).checked_add(vae_layers as u64)?;
    encoder_layer.checked_mul(encoders)?.checked_add(decoder_layer.checked_mul(decoder_layers as u64)?)
}

/// `Err` naming the count when `weights` (`None`: past `u64`) is above [`MAX_PARAMETERS`].
pub fn parameters_at_most(weights: Option<u64>) -> Result<u64, String> {
    match weights {
        Some(n) if n <= MAX_PARAMETERS => Ok(n),
        Some(n) => Err(format!("these sizes make at least {n} weights, above the largest supported {MAX_PARAMETERS}")),
        None => Err(format!("these sizes make more weights than can be counted, above the largest supported {MAX_PARAMETERS}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_are_checked() {
        assert_eq!(mlp_weights(&[3, 4, 2]), Some(12 + 8));
        assert_eq!(mlp_weights(&[usize::MAX, usize::MAX]), None, "overflow is None, not a wrap");
        // ACT's defaults: 512 wide, 3200 feed-forward, 4 + 4 encoder layers, 1 decoder layer.
        let act = transformer_weights(512, 3200, 4, 1, 4).expect("fits");
        assert_eq!(act, 8 * (4 * 512 * 512 + 2 * 512 * 3200) + (8 * 512 * 512 + 2 * 512 * 3200));
        assert!(parameters_at_most(Some(act)).is_ok());
        let huge = transformer_weights(1 << 20, 1 << 22, 4, 1, 4);
        assert!(parameters_at_most(huge).unwrap_err().contains("above the largest supported"));
        assert_eq!(at_most(65_537, MAX_WIDTH).unwrap_err(), "65537 is above the largest supported 65536");
    }
}
