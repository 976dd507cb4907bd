//! A checkpoint's files as loading reads them. The first byte picks the file the rest becomes:
//! `model.safetensors` loaded into a BC model (burn's safetensors store), `stats.json` (the
//! normalizer), `policy.json` (the features), a safetensors file through our own reader
//! (`TensorFile`, which imports LeRobot weights), or `optimizer.bin` (AdamW's state, read on
//! resume). Each must fail cleanly, never panic.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use mimic_core::config::PolicyConfig;
use mimic_policies::bc::BcModel;
use mimic_policies::data::Features;

#[path = "common.rs"]
mod common;

/// The run the seed checkpoint comes from (`scripts/check/fuzz.sh`): BC, hidden [16], on 2-D particle
/// demos.
const CONFIG: &str = "[run]\nname = \"fuzz\"\n[dataset]\npath = \"d\"\n[policy]\ntype = \"bc\"\nhidden = [16]\n";

fn setup() -> &'static (PathBuf, mimic_core::config::BcPolicy, Features) {
    static S: OnceLock<(PathBuf, mimic_core::config::BcPolicy, Features)> = OnceLock::new();
    S.get_or_init(|| {
        let exp = mimic_core::config::parse(CONFIG, "fuzz.toml", &[]).expect("the target's config");
        let PolicyConfig::Bc(bc) = exp.policy else { panic!("a BC config") };
        let features = Features { state_dim: 4, env_dim: 4, action_dim: 2, chunk: 1, cameras: Vec::new(), image_size: None };
        (common::scratch("checkpoint"), bc, features)
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else { return };
    let (dir, bc, features) = setup();
    match pick % 5 {
        0 => {
            let p = dir.join("model.safetensors");
            std::fs::write(&p, bytes).expect("write");
            let model = BcModel::new(bc, features, &mimic_policies::inference_device());
            let _ = mimic_policies::trainer::load_weights(model, &p);
        }
        1 => {
            let p = dir.join("stats.json");
            std::fs::write(&p, bytes).expect("write");
            let _ = mimic_core::normalize::Normalizer::load(&p);
        }
        2 => {
            std::fs::write(dir.join("policy.json"), bytes).expect("write");
            let _ = mimic_policies::checkpoint::read_common(dir);
        }
        4 => {
            let p = dir.join("optimizer.bin");
            std::fs::write(&p, bytes).expect("write");
            let optim = mimic_policies::optim::FusedAdamW::new(0.9, 0.999, 1e-8, 0.01).init();
            // burn's reader panics on some damaged records; `load_optimizer` turns that into an
            // error (mimic_core::panic_guard, whose hook keeps the fuzzer's from aborting there).
            let _ = mimic_policies::trainer::load_optimizer(optim, &p);
        }
        _ => {
            if let Ok(f) = mimic_policies::weights::TensorFile::from_bytes(&dir.join("w.safetensors"), bytes) {
                let keys: Vec<String> = f.keys().into_iter().map(str::to_string).collect();
                for key in keys {
                    let _ = f.get(&key);
                }
            }
        }
    }
});
