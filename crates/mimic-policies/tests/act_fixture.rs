//! Golden test: the ACT port against LeRobot 0.4.4 itself.
//!
//! `tests/fixtures/act/act_tiny_a` was written by `tests/fixtures/tools/make_act_fixture.py` with the
//! real LeRobot code: a small ACT (dim 64, 4 heads, 2 encoder / 1 decoder / 2 VAE layers, latent
//! 8, chunk 10, ResNet18 on 3x48x64, dropout 0, frozen batch norms with random statistics) saved
//! with `save_pretrained`, inputs, and what LeRobot computed for them: the inference chunk
//! (latent 0), the training forward with the saved latent noise (actions, mu, log_sigma_x2) and
//! the loss.

use std::path::{Path, PathBuf};

use burn::tensor::{Bool, Tensor, TensorData};
use mimic_policies::act::{ActInput, act_loss, load_lerobot, save_lerobot};
use mimic_policies::inference_device;
use mimic_policies::weights::TensorFile;

fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/act/act_tiny_a")
}

fn t<const D: usize>(file: &TensorFile, key: &str) -> Tensor<D> {
    let (data, shape) = file.get(key).unwrap();
    let shape: [usize; D] = shape.try_into().unwrap();
    Tensor::from_data(TensorData::new(data, shape), &inference_device())
}

fn max_abs_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
    assert_eq!(a.dims(), b.dims());
    let a: Vec<f32> = a.into_data().try_into_vec::<f32>().unwrap();
    let b: Vec<f32> = b.into_data().try_into_vec::<f32>().unwrap();
    a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn expected(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).unwrap()).unwrap()
}

struct Inputs {
    input: ActInput,
    actions: Tensor<3>,
    is_pad: Tensor<2, Bool>,
    noise: Tensor<2>,
}

fn inputs(dir: &Path) -> Inputs {
    let file = TensorFile::open(&dir.join("inputs.safetensors")).unwrap();
    let is_pad: Tensor<2> = t(&file, "action_is_pad");
    Inputs {
        input: ActInput { state: Some(t(&file, "observation.state")), images: vec![t(&file, "observation.images.top")], env_state: None },
        actions: t(&file, "action"),
        is_pad: is_pad.greater_elem(0.5),
        noise: t(&file, "latent_noise"),
    }
}

#[test]
fn act_matches_lerobot() {
    let dir = fixture_dir();
    let policy = load_lerobot(&dir.join("policy"), &inference_device()).unwrap();
    assert!(policy.stats.is_none(), "the fixture has no normalization stats");
    let c = &policy.config;
    assert_eq!((c.dim_model, c.n_heads, c.chunk_size, c.latent_dim, c.state_dim, c.action_dim), (64, 4, 10, 8, 14, 14));
    let outputs = TensorFile::open(&dir.join("outputs.safetensors")).unwrap();
    let inp = inputs(&dir);

    let infer = policy.model.forward(&inp.input);
    let e_infer = max_abs_diff(infer, t(&outputs, "inference_actions"));

    let out = policy.model.forward_train(&inp.input, inp.actions.clone(), inp.is_pad.clone(), inp.noise.clone());
    let e_train = max_abs_diff(out.actions.clone(), t(&outputs, "train_actions"));
    let e_mu = max_abs_diff(out.mu.clone().unwrap(), t(&outputs, "mu"));
    let e_logvar = max_abs_diff(out.log_sigma_x2.clone().unwrap(), t(&outputs, "log_sigma_x2"));

    let exp = expected(&dir);
    let loss = act_loss(&out, inp.actions, inp.is_pad, exp["kl_weight"].as_f64().unwrap());
    let scalar = |x: Tensor<1>| x.into_scalar::<f32>() as f64;
    let e_loss = (scalar(loss.loss) - exp["loss"].as_f64().unwrap()).abs();
    let e_l1 = (scalar(loss.l1) - exp["l1_loss"].as_f64().unwrap()).abs();
    let e_kld = (scalar(loss.kld.unwrap()) - exp["kld_loss"].as_f64().unwrap()).abs();
    eprintln!(
        "max abs error: inference_actions {e_infer:e}, train_actions {e_train:e}, mu {e_mu:e}, log_sigma_x2 {e_logvar:e}, \
         loss {e_loss:e}, l1 {e_l1:e}, kld {e_kld:e}"
    );
    for (name, e) in [("inference_actions", e_infer), ("train_actions", e_train), ("mu", e_mu), ("log_sigma_x2", e_logvar)] {
        assert!(e < 1e-4, "{name}: max abs error {e}");
    }
    for (name, e) in [("loss", e_loss), ("l1_loss", e_l1), ("kld_loss", e_kld)] {
        assert!(e < 1e-4, "{name}: abs error {e}");
    }
}

/// Import, export, import again: the same tensors and the same outputs.
#[test]
fn lerobot_export_round_trips() {
    let dir = fixture_dir();
    let device = inference_device();
    let first = load_lerobot(&dir.join("policy"), &device).unwrap();
    let tmp = std::env::temp_dir().join(format!("mimic-act-roundtrip-{}", std::process::id()));
    save_lerobot(&tmp, &first.config, &first.model).unwrap();
    let second = load_lerobot(&tmp, &device).unwrap();
    assert_eq!(first.config, second.config);

    let original = TensorFile::open(&dir.join("policy/model.safetensors")).unwrap();
    let exported = TensorFile::open(&tmp.join("model.safetensors")).unwrap();
    assert_eq!(original.keys(), exported.keys(), "the export has exactly LeRobot's keys");
    for key in original.keys() {
        assert_eq!(original.get(key).unwrap(), exported.get(key).unwrap(), "{key}");
    }

    let inp = inputs(&dir);
    let a = first.model.forward(&inp.input);
    let b = second.model.forward(&inp.input);
    assert_eq!(max_abs_diff(a, b), 0.0);
    std::fs::remove_dir_all(&tmp).unwrap();
}

/// The VAE encoder's position table is a buffer in LeRobot's weights; a model trained from
/// scratch computes it, and it must be the same table.
#[test]
fn computed_vae_position_table_is_lerobots() {
    let weights = TensorFile::open(&fixture_dir().join("policy/model.safetensors")).unwrap();
    let (buffer, shape) = weights.get("model.vae_encoder_pos_enc").unwrap();
    assert_eq!(shape, vec![1, 12, 64]);
    let ours = mimic_policies::act::model::sinusoid_table_1d(12, 64);
    let err = buffer.iter().zip(&ours).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(err < 1e-6, "max abs error {err}");
}

fn copy_policy_without(dst: &Path, drop_key: Option<&str>, reshape: Option<(&str, Vec<usize>)>) {
    let src = fixture_dir().join("policy");
    std::fs::create_dir_all(dst).unwrap();
    std::fs::copy(src.join("config.json"), dst.join("config.json")).unwrap();
    let file = TensorFile::open(&src.join("model.safetensors")).unwrap();
    let mut tensors = mimic_policies::weights::TensorMap::new();
    for key in file.keys() {
        if Some(key) == drop_key {
            continue;
        }
        let (data, shape) = file.get(key).unwrap();
        tensors.insert(key.to_string(), (shape, data));
    }
    if let Some((key, shape)) = reshape {
        let (_, data) = tensors.remove(key).unwrap();
        let n: usize = shape.iter().product();
        tensors.insert(key.to_string(), (shape, data[..n].to_vec()));
    }
    mimic_policies::weights::write_safetensors(&dst.join("model.safetensors"), &tensors, None).unwrap();
}

#[test]
fn bad_checkpoints_are_errors_naming_file_and_key() {
    let device = inference_device();
    let base = std::env::temp_dir().join(format!("mimic-act-bad-{}", std::process::id()));

    let missing_dir = base.join("nothing");
    let err = load_lerobot(&missing_dir, &device).unwrap_err().to_string();
    assert!(err.contains("nothing/config.json"), "{err}");

    let dir = base.join("missing-key");
    copy_policy_without(&dir, Some("model.decoder.layers.0.multihead_attn.in_proj_weight"), None);
    let err = load_lerobot(&dir, &device).unwrap_err().to_string();
    assert!(err.contains("missing-key/model.safetensors") && err.contains("model.decoder.layers.0.multihead_attn.in_proj_weight"), "{err}");

    let dir = base.join("bad-shape");
    copy_policy_without(&dir, None, Some(("model.action_head.weight", vec![13, 64])));
    let err = load_lerobot(&dir, &device).unwrap_err().to_string();
    assert!(err.contains("bad-shape/model.safetensors") && err.contains("model.action_head.weight") && err.contains("[13, 64]"), "{err}");

    let dir = base.join("bad-config");
    copy_policy_without(&dir, None, None);
    let text = std::fs::read_to_string(dir.join("config.json")).unwrap().replace("\"dim_model\": 64", "\"dim_model\": \"big\"");
    std::fs::write(dir.join("config.json"), text).unwrap();
    let err = load_lerobot(&dir, &device).unwrap_err().to_string();
    assert!(err.contains("bad-config/config.json") && err.contains("dim_model"), "{err}");

    std::fs::remove_dir_all(&base).unwrap();
}
