//! `mimic serve`: a policy answering observations with actions, one JSON object per line on
//! stdin/stdout, so Python evaluators (gym-aloha) can drive mimic's policies.
//!
//! Requests: `{"type": "reset"}` -> `{"ok": true}`;
//! `{"type": "act", "agent_pos": [14 floats], "environment_state": [floats]?,
//!   "images": {"top": {"height": H, "width": W, "rgb_base64": "..."}}?}` -> `{"action": [14 floats]}`;
//! `{"type": "info"}` -> `{"policy": ..., "task": ...}`. A malformed request gets
//! `{"error": "..."}` and the server keeps serving; end of input stops it.

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use base64::Engine;
use clap::Args;
use serde_json::{Value, json};

use mimic_core::policy::{CameraImage, Observation, Policy};
use mimic_sim::aloha::AlohaTask;
use mimic_sim::expert::ScriptedPolicy;

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Compute device: cpu, cuda, cuda:N, wgpu or vulkan (the GPU ones in builds with their
    /// cargo feature).
    #[arg(long, default_value = "cpu", value_parser = crate::devices::parse_arg)]
    device: mimic_core::config::Device,
    /// transfer_cube or insertion.
    #[arg(long)]
    task: String,
    /// `scripted`: the task's scripted expert.
    #[arg(long, conflicts_with = "checkpoint")]
    policy: Option<String>,
    /// A trained checkpoint folder.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Override how the policy acts, e.g. `--set policy.n_action_steps=10` (repeatable).
    #[arg(long = "set", value_name = "policy.KEY=VALUE", requires = "checkpoint")]
    set: Vec<String>,
}

fn floats(v: &Value, key: &str) -> Result<Option<Vec<f32>>, String> {
    match v.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Array(a)) => a
            .iter()
            .map(|x| x.as_f64().map(|f| f as f32).ok_or_else(|| format!("`{key}` holds a non-number")))
            .collect::<Result<Vec<_>, _>>()
            .map(Some),
        Some(_) => Err(format!("`{key}` must be a list of numbers")),
    }
}

fn observation(req: &Value) -> Result<Observation, String> {
    let state = floats(req, "agent_pos")?.ok_or("`agent_pos` is required")?;
    if state.len() != 14 {
        return Err(format!("`agent_pos` has {} values, ALOHA has 14", state.len()));
    }
    let mut obs = Observation {
        state,
        velocity: floats(req, "agent_vel")?,
        environment_state: floats(req, "environment_state")?,
        ..Observation::default()
    };
    if let Some(images) = req.get("images").and_then(Value::as_object) {
        for (name, img) in images {
            let h = img.get("height").and_then(Value::as_u64).ok_or(format!("image `{name}` lacks `height`"))? as u32;
            let w = img.get("width").and_then(Value::as_u64).ok_or(format!("image `{name}` lacks `width`"))? as u32;
            let b64 = img.get("rgb_base64").and_then(Value::as_str).ok_or(format!("image `{name}` lacks `rgb_base64`"))?;
            let pixels = base64::engine::general_purpose::STANDARD
                .decode(b64)
                .map_err(|e| format!("image `{name}`: bad base64: {e}"))?;
            if pixels.len() != (h * w * 3) as usize {
                return Err(format!("image `{name}` has {} bytes, {h}x{w}x3 needs {}", pixels.len(), h * w * 3));
            }
            obs.images.insert(name.clone(), CameraImage { height: h, width: w, pixels });
        }
    }
    Ok(obs)
}

pub fn run(args: &ServeArgs) -> anyhow::Result<ExitCode> {
    crate::devices::select(args.device)?;
    let task = AlohaTask::parse(&args.task).with_context(|| format!("unknown task `{}`", args.task))?;
    let mut policy: Box<dyn Policy> = match (&args.checkpoint, args.policy.as_deref()) {
        (Some(dir), _) => mimic::load_policy(dir, &args.set)?,
        (None, Some("scripted")) => Box::new(ScriptedPolicy::new(task)),
        (None, Some(other)) => bail!("unknown --policy `{other}` (known: scripted)"),
        (None, None) => bail!("give --policy scripted or --checkpoint DIR"),
    };
    let stdin = std::io::stdin();
    let mut out = std::io::stdout().lock();
    for line in stdin.lock().lines() {
        let line = line.context("cannot read stdin")?;
        if line.trim().is_empty() {
            continue;
        }
        let reply = match serde_json::from_str::<Value>(&line) {
            Err(e) => json!({ "error": format!("not JSON: {e}") }),
            Ok(req) => match req.get("type").and_then(Value::as_str) {
                Some("reset") => {
                    policy.reset();
                    json!({ "ok": true })
                }
                Some("info") => json!({ "policy": policy.name(), "task": task.name() }),
                Some("act") => match observation(&req) {
                    Ok(obs) => match policy.act(&obs) {
                        Ok(a) => json!({ "action": a }),
                        Err(e) => json!({ "error": e.to_string() }),
                    },
                    Err(e) => json!({ "error": e }),
                },
                other => json!({ "error": format!("unknown request type {other:?} (reset, act, info)") }),
            },
        };
        writeln!(out, "{reply}").context("cannot write stdout")?;
        out.flush().context("cannot write stdout")?;
    }
    Ok(ExitCode::SUCCESS)
}
