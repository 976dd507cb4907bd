//! `mimic import lerobot-act`, `mimic export lerobot-act` ([`mimic::lerobot`]) and
//! `mimic predict`: LeRobot ACT checkpoints in and out, chunks out.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use burn::tensor::{Tensor, TensorData};
use clap::{Args, Subcommand};
use serde_json::json;

use mimic_policies::act::{ActInput, act_loss, load_checkpoint};
use mimic_policies::inference_device;
use mimic_policies::weights::{TensorFile, TensorMap, write_safetensors};

#[derive(Debug, Subcommand)]
pub enum ImportCommand {
    /// A LeRobot ACT `save_pretrained` folder (config.json, model.safetensors, processor stats)
    /// into a mimic checkpoint folder.
    LerobotAct {
        /// The LeRobot policy folder.
        dir: PathBuf,
        /// The checkpoint folder to write.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
pub enum ExportCommand {
    /// A mimic ACT checkpoint (imported, or a trained run) into a LeRobot `save_pretrained`
    /// folder that `ACTPolicy.from_pretrained` loads (config.json + model.safetensors), with
    /// LeRobot 0.4.4's normalization processors (`policy_preprocessor.json`,
    /// `policy_postprocessor.json` and their statistics) as `make_pre_post_processors` and
    /// `lerobot-eval` load them.
    LerobotAct {
        /// The checkpoint or run folder.
        checkpoint: PathBuf,
        /// The folder to write (must not exist or be empty).
        #[arg(long)]
        out: PathBuf,
        /// Leave out the pre-processor's resize of camera images to the training size (by
        /// default images of any size, e.g. gym-aloha's 480x640, are resized to it first).
        #[arg(long)]
        no_resize: bool,
    },
}

pub fn export(cmd: &ExportCommand) -> anyhow::Result<ExitCode> {
    let ExportCommand::LerobotAct { checkpoint, out, no_resize } = cmd;
    println!("{}", serde_json::to_string(&mimic::lerobot::export_lerobot_act(checkpoint, out, !no_resize)?)?);
    Ok(ExitCode::SUCCESS)
}

#[derive(Debug, Args)]
pub struct PredictArgs {
    /// Compute device: cpu, cuda, cuda:N, wgpu or vulkan (the GPU ones in builds with their
    /// cargo feature).
    #[arg(long, default_value = "cpu", value_parser = crate::devices::parse_arg)]
    device: mimic_core::config::Device,
    /// A mimic ACT checkpoint folder.
    #[arg(long)]
    checkpoint: PathBuf,
    /// SafeTensors with LeRobot batch keys, already normalized: `observation.state` [B, S], one
    /// `[B, 3, H, W]` per camera key of the config, `observation.environment_state` [B, E].
    #[arg(long)]
    inputs: PathBuf,
    /// Where to write `actions` [B, K, A] (normalized, latent zero).
    #[arg(long)]
    out: PathBuf,
    /// Also run the training forward with the latent noise in this tensor of --inputs ([B, latent];
    /// needs `action` and `action_is_pad`): writes `train_actions`, `mu`, `log_sigma_x2` and prints
    /// the loss.
    #[arg(long)]
    train_noise: Option<String>,
}

pub fn import(cmd: &ImportCommand) -> anyhow::Result<ExitCode> {
    let ImportCommand::LerobotAct { dir, out } = cmd;
    println!("{}", serde_json::to_string(&mimic::lerobot::import_lerobot_act(dir, out)?)?);
    Ok(ExitCode::SUCCESS)
}

fn tensor<const D: usize>(file: &TensorFile, key: &str) -> anyhow::Result<Tensor<D>> {
    let (data, shape) = file.get(key)?;
    let dims: [usize; D] = shape
        .clone()
        .try_into()
        .map_err(|_| anyhow::anyhow!("{}: `{key}` has shape {shape:?}, expected {D} dimensions", file.path().display()))?;
    Ok(Tensor::from_data(TensorData::new(data, dims), &inference_device()))
}

fn entry<const D: usize>(t: Tensor<D>) -> anyhow::Result<(Vec<usize>, Vec<f32>)> {
    let shape = t.dims().to_vec();
    let values = t.into_data().try_into_vec::<f32>().map_err(|e| anyhow::anyhow!("tensor data: {e:?}"))?;
    Ok((shape, values))
}

pub fn predict(args: &PredictArgs) -> anyhow::Result<ExitCode> {
    crate::devices::select(args.device)?;
    let device = inference_device();
    let (config, model, _) = load_checkpoint(&args.checkpoint, &device)?;
    let file = TensorFile::open(&args.inputs)?;
    let state = (config.state_dim > 0).then(|| tensor::<2>(&file, "observation.state")).transpose()?;
    let env_state = (config.env_state_dim > 0).then(|| tensor::<2>(&file, "observation.environment_state")).transpose()?;
    let images = config.cameras.iter().map(|k| tensor::<4>(&file, k)).collect::<anyhow::Result<Vec<_>>>()?;
    let input = ActInput { state, images, env_state };

    let mut out = TensorMap::new();
    out.insert("actions".into(), entry(model.forward(&input))?);
    let mut report = BTreeMap::new();
    if let Some(name) = &args.train_noise {
        let noise = tensor::<2>(&file, name)?;
        if noise.dims()[1] != config.latent_dim {
            bail!("{}: `{name}` has {} latent values, the model {}", args.inputs.display(), noise.dims()[1], config.latent_dim);
        }
        let actions = tensor::<3>(&file, "action")?;
        let is_pad = tensor::<2>(&file, "action_is_pad")?.greater_elem(0.5);
        let train = model.forward_train(&input, actions.clone(), is_pad.clone(), noise);
        let loss = act_loss(&train, actions, is_pad, config.kl_weight);
        report.insert("loss", loss.loss.into_scalar::<f32>());
        report.insert("l1_loss", loss.l1.into_scalar::<f32>());
        if let Some(kld) = loss.kld {
            report.insert("kld_loss", kld.into_scalar::<f32>());
        }
        out.insert("train_actions".into(), entry(train.actions)?);
        if let (Some(mu), Some(log_var)) = (train.mu, train.log_sigma_x2) {
            out.insert("mu".into(), entry(mu)?);
            out.insert("log_sigma_x2".into(), entry(log_var)?);
        }
    }
    write_safetensors(&args.out, &out, None).with_context(|| format!("writing {}", args.out.display()))?;
    println!("{}", json!({"out": args.out, "tensors": out.keys().collect::<Vec<_>>(), "losses": report}));
    Ok(ExitCode::SUCCESS)
}
