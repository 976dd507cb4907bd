//! A LeRobot ACT policy folder as `mimic import lerobot-act` reads it: `config.json`,
//! `model.safetensors` (its header sizes every tensor) and the processor statistics
//! (`policy_preprocessor_step_normalizer_processor.safetensors`). The first byte picks the file
//! the rest replaces in a folder holding a tiny real export (no cameras, dim 16); the other two
//! files stay the template's. Loading must end in a clean error or a model, never a panic or an
//! allocation the input sizes (`scripts/check/fuzz.sh` runs it with a malloc limit).
//!
//! With `MIMIC_FUZZ_SEED_DIR` set, the first run writes the template's three files there as
//! seeds (with their selector bytes): `scripts/check/fuzz.sh` does that once before fuzzing.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use mimic_policies::act::ActConfig;
use mimic_policies::act::lerobot::{load_lerobot, save_lerobot, save_lerobot_processors};

#[path = "common.rs"]
mod common;

const FILES: [&str; 3] = ["config.json", "model.safetensors", "policy_preprocessor_step_normalizer_processor.safetensors"];

/// The template folder and each file's bytes.
fn template() -> &'static (PathBuf, Vec<Vec<u8>>) {
    static T: OnceLock<(PathBuf, Vec<Vec<u8>>)> = OnceLock::new();
    T.get_or_init(|| {
        let dir = common::scratch("lerobot_policy").join("policy");
        let c = ActConfig::new(4, 3)
            .with_env_state_dim(2)
            .with_chunk_size(4)
            .with_n_action_steps(4)
            .with_dim_model(16)
            .with_n_heads(2)
            .with_dim_feedforward(24)
            .with_n_encoder_layers(1)
            .with_n_decoder_layers(1)
            .with_n_vae_encoder_layers(1)
            .with_latent_dim(3);
        let device = mimic_policies::inference_device();
        save_lerobot(&dir, &c, &c.init(&device)).expect("the template export");
        let stats = [("observation.state", 4), ("observation.environment_state", 2), ("action", 3)]
            .into_iter()
            .map(|(k, n)| (k.to_string(), mimic_policies::act::FeatureStats { mean: vec![0.5; n], std: vec![2.0; n] }))
            .collect();
        save_lerobot_processors(&dir, &c, Some(&stats), false).expect("the template processors");
        let bytes: Vec<Vec<u8>> = FILES.iter().map(|f| std::fs::read(dir.join(f)).expect("template file")).collect();
        if let Ok(seeds) = std::env::var("MIMIC_FUZZ_SEED_DIR") {
            std::fs::create_dir_all(&seeds).expect("seed folder");
            for (i, (name, b)) in FILES.iter().zip(&bytes).enumerate() {
                let mut seed = vec![i as u8];
                seed.extend_from_slice(b);
                std::fs::write(PathBuf::from(&seeds).join(format!("template_{name}")), seed).expect("seed");
            }
        }
        (dir, bytes)
    })
}

fuzz_target!(|data: &[u8]| {
    let (dir, files) = template();
    let Some((&pick, bytes)) = data.split_first() else { return };
    let pick = usize::from(pick) % FILES.len();
    for (i, (name, original)) in FILES.iter().zip(files).enumerate() {
        std::fs::write(dir.join(name), if i == pick { bytes } else { original.as_slice() }).expect("write");
    }
    let _ = load_lerobot(dir, &mimic_policies::inference_device());
});
