//! Throughput measurements: each returns its numbers as JSON and as the lines `mimic bench`
//! prints.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, bail};
use serde_json::json;

use mimic_core::rng::SplitMix64;
use mimic_data::{LeRobotDataset, Loader, LoaderConfig};

/// A measurement: its numbers, and the same as lines of text.
#[derive(Debug, Clone)]
pub struct Measured {
    /// The numbers.
    pub report: serde_json::Value,
    /// The numbers as text, one line each.
    pub text: Vec<String>,
}

impl Measured {
    /// The same measurement with the glibc tunables it ran under (`glibc_tunables`: the
    /// process's `GLIBC_TUNABLES`, or null): malloc's settings change the figures, and one named
    /// there replaces those the `mimic` binary sets for itself. A text that is the report's JSON
    /// line is written again with it.
    pub fn with_glibc_tunables(mut self) -> Self {
        let printed = self.text.len() == 1 && self.text[0] == self.report.to_string();
        if let Some(fields) = self.report.as_object_mut() {
            let tunables = std::env::var_os("GLIBC_TUNABLES").map(|t| t.to_string_lossy().into_owned());
            fields.insert("glibc_tunables".into(), tunables.map_or(serde_json::Value::Null, serde_json::Value::String));
            if printed {
                self.text = vec![self.report.to_string()];
            }
        }
        self
    }
}

/// ACT training step (AdamW, global-norm clip 10, random normalized inputs) and
/// single-observation inference on a config like LeRobot's ACTConfig at image `size` (`HxW`).
pub fn act(size: &str, dim: usize, ff: usize, chunk: usize, batch: usize, steps: usize, calls: usize) -> anyhow::Result<Measured> {
    use burn::optim::GradientsParams;
    use burn::tensor::{Distribution, Tensor};
    use mimic_policies::act::{ActConfig, ActInput};
    use mimic_policies::trainer::{TrainableModel, global_norm_factor};
    let (h, w) = size.split_once('x').and_then(|(h, w)| Some((h.parse::<usize>().ok()?, w.parse::<usize>().ok()?))).context("--size takes HxW")?;
    let config = ActConfig::new(14, 14).with_image_shape([3, h, w]).with_dim_model(dim).with_dim_feedforward(ff).with_chunk_size(chunk).with_n_action_steps(chunk);
    config.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    let device = mimic_policies::training_device();
    device.seed(0);
    let mut model = mimic_policies::act::train::ActTrainer { model: config.init(&device), kl_weight: 10.0 };
    let params = burn::module::Module::num_params(&model);
    let adamw = mimic_policies::optim::FusedAdamW::new(0.9, 0.999, 1e-5, 1e-4);
    let grad_scale = adamw.grad_scale();
    let mut optim = adamw.init();
    let n = |shape: [usize; 2]| Tensor::<2>::random(shape, Distribution::Normal(0.0, 1.0), &device);
    let batch_t = mimic_policies::data::TensorBatch {
        obs: n([batch, 14]),
        actions: Tensor::random([batch, chunk, 14], Distribution::Normal(0.0, 1.0), &device),
        is_pad: Tensor::zeros([batch, chunk], &device),
        state: n([batch, 14]),
        env_state: None,
        images: vec![Tensor::random([batch, 3, h, w], Distribution::Uniform(0.0, 1.0), &device)],
        len: batch,
    };
    let mut rng = SplitMix64::new(3);
    let mut step = |model: mimic_policies::act::train::ActTrainer| -> anyhow::Result<mimic_policies::act::train::ActTrainer> {
        let terms = model.loss(&batch_t, &mut rng);
        terms
            .total
            .clone()
            .try_into_scalar::<f32>()
            .map_err(|e| mimic_policies::PoliciesError::device(&device, format!("in an ACT training step at {h}x{w}, batch {batch}"), e))?;
        let grads = GradientsParams::from_grads(terms.total.backward(), &model);
        grad_scale.set(global_norm_factor(&model, &grads, Some(10.0)).1);
        Ok(optim.step(1e-5, model, grads))
    };
    // The warm-up and the timed steps in one call on a pool worker, as the trainer and the
    // policy run them. The warm-up used to run on this thread and the timed steps on whichever
    // worker took them: each thread's malloc arena kept its own steps' memory, and the peak
    // depended on whether glibc could trim one of them (about 480 or 580 MB at 120x160).
    let (returned, elapsed) = mimic_policies::on_pool(move || -> anyhow::Result<_> {
        for _ in 0..2 {
            model = step(model)?;
        }
        let t = Instant::now();
        for _ in 0..steps {
            model = step(model)?;
        }
        Ok((model, t.elapsed()))
    })?;
    model = returned;
    let train_ms = 1e3 * elapsed.as_secs_f64() / steps.max(1) as f64;
    let plain = mimic_policies::inference_device();
    let valid = burn::module::Module::valid(&model.model);
    let input = ActInput {
        state: Some(Tensor::random([1, 14], Distribution::Normal(0.0, 1.0), &plain)),
        images: vec![Tensor::random([1, 3, h, w], Distribution::Uniform(0.0, 1.0), &plain)],
        env_state: None,
    };
    let _ = valid.forward(&input).into_data();
    let t = Instant::now();
    mimic_policies::on_pool(|| {
        for _ in 0..calls {
            let _ = valid.forward(&input).into_data();
        }
    });
    let infer_ms = 1e3 * t.elapsed().as_secs_f64() / calls.max(1) as f64;
    let report = json!({"params": params, "train_ms_per_step": train_ms, "inference_ms": infer_ms, "size": [h, w], "dim": dim, "ff": ff, "chunk": chunk, "batch": batch});
    Ok(Measured { text: vec![report.to_string()], report })
}

/// Eight batches of `batch` rows: observations of `obs` and actions of `act` values from `data`
/// (uniform in [-1, 1], already normalized), a zero state of `state` values.
fn synthetic_batches(data: &mut dyn FnMut(usize) -> Vec<f32>, batch: usize, state: usize, obs: usize, act: usize, device: &burn::tensor::Device) -> Vec<mimic_policies::data::TensorBatch> {
    use burn::tensor::{Tensor, TensorData};
    (0..8)
        .map(|_| mimic_policies::data::TensorBatch {
            state: Tensor::zeros([batch, state], device),
            env_state: None,
            images: Vec::new(),
            obs: Tensor::from_data(TensorData::new(data(batch * obs), [batch, obs]), device),
            actions: Tensor::from_data(TensorData::new(data(batch * act), [batch, 1, act]), device),
            is_pad: Tensor::zeros([batch, 1], device),
            len: batch,
        })
        .collect()
}

/// `warmup` then `steps` timed training steps of `model` as the trainer runs them, on a pool
/// worker: the loss on `batches` in turn, backward, global-norm clipping at 10 and the fused
/// AdamW (lr 1e-3, epsilon `eps`, weight decay 1e-4). The model, the last loss and the timed
/// seconds.
fn time_training<M: mimic_policies::trainer::TrainableModel>(mut model: M, batches: &[mimic_policies::data::TensorBatch], eps: f32, warmup: usize, steps: usize) -> (M, f32, f64) {
    use burn::optim::GradientsParams;
    let adamw = mimic_policies::optim::FusedAdamW::new(0.9, 0.999, eps, 1e-4);
    let grad_scale = adamw.grad_scale();
    let mut optim = adamw.init();
    let mut step_rng = SplitMix64::new(2);
    let mut timed = |n: usize, model: &mut M| -> f32 {
        let mut last = 0.0;
        for i in 0..n {
            let terms = model.loss(&batches[i % batches.len()], &mut step_rng);
            last = terms.total.clone().into_scalar::<f32>();
            let grads = GradientsParams::from_grads(terms.total.backward(), &*model);
            grad_scale.set(mimic_policies::trainer::global_norm_factor(&*model, &grads, Some(10.0)).1);
            *model = optim.step(1e-3, model.clone(), grads);
        }
        last
    };
    mimic_policies::on_pool(|| timed(warmup, &mut model));
    let t = Instant::now();
    let loss = mimic_policies::on_pool(|| timed(steps, &mut model));
    (model, loss, t.elapsed().as_secs_f64())
}

/// BC MLP training speed (AdamW, global-norm clipping, MSE, synthetic batches) and the latency
/// of the policy's act() on one observation.
pub fn bc(obs: usize, act: usize, hidden: &str, batch: usize, steps: usize, calls: usize) -> anyhow::Result<Measured> {
    use mimic_core::normalize::{FeatureNorm, Normalizer};
    use mimic_core::policy::{Observation, Policy};
    let hidden: Vec<usize> = hidden.split(',').filter(|s| !s.is_empty()).map(|s| s.trim().parse()).collect::<Result<_, _>>().context("--hidden takes widths like 256,256")?;
    let toml = format!("[run]\nname = \"bench\"\n[dataset]\npath = \"-\"\n[policy]\ntype = \"bc\"\nhidden = {hidden:?}\n");
    let exp = mimic_core::config::parse(&toml, "bench", &[])?;
    let mimic_core::config::PolicyConfig::Bc(cfg) = &exp.policy else { bail!("bc") };
    let f = mimic_policies::data::Features { state_dim: obs, env_dim: 0, action_dim: act, chunk: 1, cameras: Vec::new(), image_size: None };
    let device = mimic_policies::training_device();
    device.seed(0);
    let model = mimic_policies::bc::BcModel::new(cfg, &f, &device);
    let mut rng = SplitMix64::new(1);
    let mut data = |n: usize| (0..n).map(|_| rng.next_f64() as f32 * 2.0 - 1.0).collect::<Vec<f32>>();
    let batches = synthetic_batches(&mut data, batch, obs, obs, act, &device);
    let (model, loss, train_s) = time_training(model, &batches, 1e-5, 20, steps);
    let mut norm = Normalizer::default();
    norm.features.insert("observation.state".into(), FeatureNorm::from_rows(obs, &data(64 * obs)));
    norm.features.insert("action".into(), FeatureNorm::from_rows(act, &data(64 * act)));
    let mut policy = mimic_policies::bc::BcPolicy::new(&model, cfg, norm, f);
    let o = Observation { state: data(obs), ..Default::default() };
    for _ in 0..50 {
        policy.reset();
        policy.act(&o).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let mut lat: Vec<f64> = Vec::with_capacity(calls);
    for _ in 0..calls {
        policy.reset();
        let t = Instant::now();
        policy.act(&o).map_err(|e| anyhow::anyhow!("{e}"))?;
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    lat.sort_by(f64::total_cmp);
    let r = json!({
        "steps_per_s": steps as f64 / train_s,
        "ms_per_step": 1e3 * train_s / steps as f64,
        "final_loss": loss,
        "act_median_us": lat[lat.len() / 2],
        "act_p99_us": lat[(lat.len() * 99 / 100).min(lat.len() - 1)],
        "obs": obs, "act": act, "hidden": hidden, "batch": batch,
    });
    let text = format!("BC MLP {obs}-{hidden:?}-{act}, batch {batch}: {:.1} training steps/s ({:.2} ms/step); act() median {:.0} us, p99 {:.0} us", r["steps_per_s"].as_f64().unwrap_or(0.0), r["ms_per_step"].as_f64().unwrap_or(0.0), r["act_median_us"].as_f64().unwrap_or(0.0), r["act_p99_us"].as_f64().unwrap_or(0.0));
    Ok(Measured { report: r, text: vec![text] })
}

/// The model and batch of [`ibc`].
#[derive(Debug, Clone, Copy)]
pub struct IbcShape {
    /// Observation width (half state, half environment state).
    pub obs: usize,
    /// Action width.
    pub act: usize,
    /// Energy MLP width.
    pub width: usize,
    /// Residual blocks.
    pub blocks: usize,
    /// Uniform counter-examples per sample.
    pub counter_examples: usize,
    /// Samples per step.
    pub batch: usize,
}

/// IBC training speed (InfoNCE against uniform counter-examples, AdamW, global-norm clip 10,
/// synthetic batches), and the latency of derivative-free and Langevin inference.
pub fn ibc(shape: IbcShape, steps: usize, calls: usize) -> anyhow::Result<Measured> {
    use mimic_core::normalize::{FeatureNorm, Normalizer};
    use mimic_core::policy::{Observation, Policy};
    let IbcShape { obs, act, width, blocks, counter_examples, batch } = shape;
    if obs < 2 || obs % 2 != 0 {
        bail!("--obs must be even and at least 2 (half state, half environment state)");
    }
    let config = |inference: &str| -> anyhow::Result<mimic_core::config::IbcPolicy> {
        let toml = format!(
            "[run]\nname = \"bench\"\n[dataset]\npath = \"-\"\n[policy]\ntype = \"ibc\"\nwidth = {width}\nblocks = {blocks}\nuse_environment_state = true\ncounter_examples = {counter_examples}\ninference = \"{inference}\"\ndfo_samples = 1024\nlangevin_samples = 128\n"
        );
        match mimic_core::config::parse(&toml, "bench", &[])?.policy {
            mimic_core::config::PolicyConfig::Ibc(c) => Ok(c),
            _ => bail!("not an IBC config"),
        }
    };
    let (dfo_cfg, langevin_cfg) = (config("dfo")?, config("langevin")?);
    let half = obs / 2;
    let f = mimic_policies::data::Features { state_dim: half, env_dim: half, action_dim: act, chunk: 1, cameras: Vec::new(), image_size: None };
    let device = mimic_policies::training_device();
    device.seed(0);
    let (low, high) = (vec![-1.05f32; act], vec![1.05f32; act]);
    let model = mimic_policies::ibc::model::EnergyModel::new(&dfo_cfg, &f, low, high, &device);
    let mut rng = SplitMix64::new(1);
    let mut data = |n: usize| (0..n).map(|_| rng.next_f64() as f32 * 2.0 - 1.0).collect::<Vec<f32>>();
    let batches = synthetic_batches(&mut data, batch, half, obs, act, &device);
    let (model, loss, train_s) = time_training(model, &batches, 1e-8, 3, steps);
    let mut norm = Normalizer::default();
    norm.features.insert("observation.state".into(), FeatureNorm::from_rows(half, &data(64 * half)));
    norm.features.insert("observation.environment_state".into(), FeatureNorm::from_rows(half, &data(64 * half)));
    norm.features.insert("action".into(), FeatureNorm::from_rows(act, &data(64 * act)));
    let o = Observation { state: data(half), environment_state: Some(data(half)), ..Default::default() };
    let latency = |cfg: &mimic_core::config::IbcPolicy| -> anyhow::Result<f64> {
        let mut policy = mimic_policies::ibc::IbcPolicy::new(&model, cfg, norm.clone(), f.clone(), 3);
        for _ in 0..3 {
            policy.act(&o).map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        let mut lat: Vec<f64> = (0..calls.max(1))
            .map(|_| {
                let t = Instant::now();
                policy.act(&o).map(|_| t.elapsed().as_secs_f64() * 1e3).map_err(|e| anyhow::anyhow!("{e}"))
            })
            .collect::<anyhow::Result<_>>()?;
        lat.sort_by(f64::total_cmp);
        Ok(lat[lat.len() / 2])
    };
    let (dfo_ms, langevin_ms) = (latency(&dfo_cfg)?, latency(&langevin_cfg)?);
    let r = json!({
        "steps_per_s": steps as f64 / train_s,
        "ms_per_step": 1e3 * train_s / steps as f64,
        "final_loss": loss,
        "dfo_median_ms": dfo_ms,
        "langevin_median_ms": langevin_ms,
        "obs": obs, "act": act, "width": width, "blocks": blocks, "counter_examples": counter_examples, "batch": batch,
    });
    let text = format!(
            "IBC energy MLP {obs}+{act} -> {width} x {blocks} blocks, {counter_examples} counter-examples, batch {batch}: {:.1} training steps/s ({:.1} ms/step); act() median: DFO {dfo_ms:.1} ms, Langevin {langevin_ms:.1} ms",
            steps as f64 / train_s,
            1e3 * train_s / steps as f64
        );
    Ok(Measured { report: r, text: vec![text] })
}

/// The machine's matrix-product peak as this build reaches it: square f32 products `[n, n] x
/// [n, n]` on the inference device for each `n` of `sizes`, each timed `rounds` times (after one
/// untimed call) on a pool worker as training runs them; the best round's GFLOP/s per size
/// (2 n^3 floating-point operations a product) and the best of all as `peak_gflops`.
pub fn gemm(sizes: &[usize], rounds: usize) -> anyhow::Result<Measured> {
    use burn::tensor::{Distribution, Tensor};
    anyhow::ensure!(!sizes.is_empty() && sizes.iter().all(|&n| (16..=8192).contains(&n)), "--size takes products of 16 to 8192 rows");
    anyhow::ensure!(rounds >= 1, "--rounds must be at least 1");
    let device = mimic_policies::inference_device();
    let mut rows = Vec::new();
    let mut text = Vec::new();
    let mut peak = 0.0f64;
    for &n in sizes {
        let a = Tensor::<2>::random([n, n], Distribution::Normal(0.0, 1.0), &device);
        let b = Tensor::<2>::random([n, n], Distribution::Normal(0.0, 1.0), &device);
        // Enough products a round for ~0.1 s at 50 GFLOP/s, at least one.
        let reps = (5e9 / (2.0 * (n as f64).powi(3))).ceil().max(1.0) as usize;
        let secs = mimic_policies::on_pool(|| {
            drop(a.clone().matmul(b.clone()).into_data());
            (0..rounds)
                .map(|_| {
                    let t = Instant::now();
                    for _ in 0..reps {
                        drop(a.clone().matmul(b.clone()).into_data());
                    }
                    t.elapsed().as_secs_f64() / reps as f64
                })
                .collect::<Vec<f64>>()
        });
        let best = secs.iter().copied().fold(f64::INFINITY, f64::min);
        let gflops = 2.0 * (n as f64).powi(3) / best / 1e9;
        peak = peak.max(gflops);
        text.push(format!("f32 matrix product {n}x{n}x{n}: {gflops:.1} GFLOP/s (best of {rounds} rounds of {reps}, {:.2} ms each)", 1e3 * best));
        rows.push(json!({"n": n, "gflops": gflops, "ms": 1e3 * best, "reps": reps}));
    }
    text.push(format!("peak: {peak:.1} GFLOP/s on {} threads", rayon::current_num_threads()));
    let report = json!({"sizes": rows, "peak_gflops": peak, "threads": rayon::current_num_threads(), "rounds": rounds});
    Ok(Measured { report, text })
}

/// ResNet18's 3x3 stride-1 convolutions (stages of 64, 128, 256 and 512
/// channels at 1/4, 1/8, 1/16 and 1/32 of the image), Winograd against the direct products.
pub fn conv(size: &str, batch: usize, rounds: usize) -> anyhow::Result<Measured> {
    use burn::tensor::{Distribution, Tensor};
    let (h, w) = size.split_once('x').and_then(|(h, w)| Some((h.parse::<usize>().ok()?, w.parse::<usize>().ok()?))).context("--size takes HxW")?;
    anyhow::ensure!(h >= 32 && w >= 32 && batch >= 1 && rounds >= 1, "--size must be at least 32x32, --batch and --rounds at least 1");
    let plain = mimic_policies::inference_device();
    let train = mimic_policies::training_device();
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut text = vec![format!("ResNet18 3x3 stride-1 convolutions at {h}x{w}, batch {batch}: median ms of {rounds} alternating rounds, direct products -> Winograd (speed-up)")];
    let mut totals = [[0.0f64; 2]; 3];
    for (stage, c) in [64usize, 128, 256, 512].into_iter().enumerate() {
        let div = 4 << stage;
        let (fh, fw) = (h.div_ceil(div), w.div_ceil(div));
        let weight = Tensor::<4>::random([c, c, 3, 3], Distribution::Normal(0.0, 0.05), &plain);
        let bias = Tensor::<1>::zeros([c], &plain);
        let one = Tensor::<4>::random([1, c, fh, fw], Distribution::Normal(0.0, 1.0), &plain);
        let many = Tensor::<4>::random([batch, c, fh, fw], Distribution::Normal(0.0, 1.0), &plain);
        let wt = Tensor::<4>::from_data(weight.to_data(), &train).require_grad();
        let xt = Tensor::<4>::from_data(many.to_data(), &train).require_grad();
        let bt = Tensor::<1>::zeros([c], &train).require_grad();
        // Each case's milliseconds per call, direct then Winograd.
        let time = |case: usize, on: bool| -> f64 {
            mimic_kernels::conv::set_winograd(if on { mimic_kernels::conv::Winograd::On } else { mimic_kernels::conv::Winograd::Off });
            let reps = if case == 0 { 20 } else { 3 };
            mimic_policies::on_pool(|| {
                let run = || match case {
                    0 => drop(mimic_kernels::conv::conv2d(one.clone(), weight.clone(), bias.clone(), 1, 1).into_data()),
                    1 => drop(mimic_kernels::conv::conv2d(many.clone(), weight.clone(), bias.clone(), 1, 1).into_data()),
                    _ => {
                        let y = mimic_kernels::conv::conv2d(xt.clone(), wt.clone(), bt.clone(), 1, 1);
                        let g = y.sum().backward();
                        drop(wt.grad(&g).map(|t| t.into_data()));
                        drop(xt.grad(&g).map(|t| t.into_data()));
                    }
                };
                run();
                let t = Instant::now();
                for _ in 0..reps {
                    run();
                }
                1e3 * t.elapsed().as_secs_f64() / reps as f64
            })
        };
        let mut line = format!("stage {} ({c} channels, {fh}x{fw}):", stage + 1);
        for (case, what) in ["1 image forward", "batch forward", "batch forward+backward"].into_iter().enumerate() {
            let (mut direct, mut fast) = (Vec::new(), Vec::new());
            for _ in 0..rounds {
                direct.push(time(case, false));
                fast.push(time(case, true));
            }
            let (d, f) = (median(direct), median(fast));
            totals[case][0] += d;
            totals[case][1] += f;
            let choice = mimic_kernels::conv::winograd_choice([if case == 0 { 1 } else { batch }, c, fh, fw], [c, c, 3, 3], 1, 1);
            let note = match choice {
                None => ", direct: too few tiles",
                Some(true) => ", default: Winograd",
                Some(false) => ", default: direct",
            };
            line += &format!(" {what} {d:.2} -> {f:.2} ({:.2}x{note})", d / f);
        }
        text.push(line);
    }
    mimic_kernels::conv::set_winograd(mimic_kernels::conv::Winograd::Auto);
    text.push(format!(
        "one convolution per stage: 1 image forward {:.2} -> {:.2} ms ({:.2}x), batch forward {:.2} -> {:.2} ms ({:.2}x), batch forward+backward {:.2} -> {:.2} ms ({:.2}x)",
        totals[0][0], totals[0][1], totals[0][0] / totals[0][1], totals[1][0], totals[1][1], totals[1][0] / totals[1][1], totals[2][0], totals[2][1], totals[2][0] / totals[2][1]
    ));
    let report = json!({"size": [h, w], "batch": batch, "rounds": rounds, "direct_ms": totals.map(|t| t[0]), "winograd_ms": totals.map(|t| t[1])});
    Ok(Measured { report, text })
}

/// Loader throughput of [`data`].
#[derive(Debug, Clone)]
pub struct DataSpec {
    /// Dataset root.
    pub dir: PathBuf,
    /// Write a synthetic 480x640 AV1 dataset at `dir` first if it does not exist.
    pub synthesize: bool,
    /// Episodes of the synthetic dataset.
    pub episodes: usize,
    /// Frames per synthetic episode.
    pub length: usize,
    /// Samples to load.
    pub samples: usize,
    /// Samples per batch.
    pub batch: usize,
    /// Action chunk length.
    pub chunk: usize,
    /// Resize frames to `HEIGHTxWIDTH`.
    pub size: Option<String>,
    /// Decoding threads.
    pub workers: usize,
}

/// Loader throughput: random samples with an action chunk, camera frames decoded and resized.
pub fn data(spec: &DataSpec, progress: &dyn crate::Progress) -> anyhow::Result<Measured> {
    let DataSpec { dir, synthesize, episodes, length, samples, batch, chunk, size, workers } = spec;
    if *synthesize && !dir.join("meta/info.json").exists() {
        let t = Instant::now();
        mimic_data::synth::write_synthetic(dir, *episodes, *length, 480, 640, 50)
            .with_context(|| format!("cannot write the synthetic dataset {}", dir.display()))?;
        progress.message(&format!("wrote a synthetic {episodes}x{length}-frame 480x640 dataset in {:.1} s", t.elapsed().as_secs_f64()));
    }
    let image_size = match size {
        None => None,
        Some(s) => {
            let (h, w) = s.split_once('x').with_context(|| format!("--size {s}: expected HEIGHTxWIDTH"))?;
            Some((h.parse::<u32>().context("--size height")?, w.parse::<u32>().context("--size width")?))
        }
    };
    let ds = Arc::new(LeRobotDataset::open(dir).with_context(|| format!("cannot open {}", dir.display()))?);
    if ds.is_empty() {
        bail!("{}: the dataset has no frames", dir.display());
    }
    // The same kind of access LeRobot's sampler makes: uniformly random rows.
    let mut rng = SplitMix64::new(0);
    let rows: Vec<usize> = (0..*samples).map(|_| rng.below(ds.len() as u64) as usize).collect();
    let cfg = LoaderConfig {
        batch_size: *batch,
        chunk: *chunk,
        image_size,
        images: true,
        shuffle: false,
        seed: 0,
        workers: *workers,
        prefetch: 2,
        drop_last: false,
    };
    let cameras = ds.info().cameras().count().max(1);
    let t = Instant::now();
    let mut n = 0;
    for b in Loader::epoch(ds.clone(), &rows, 0, &cfg) {
        n += b?.len();
    }
    let secs = t.elapsed().as_secs_f64();
    let report = json!({
        "dataset": dir,
        "samples": n,
        "batch": batch,
        "chunk": chunk,
        "workers": workers,
        "image_size": image_size.map(|(h, w)| [h, w]),
        "seconds": secs,
        "samples_per_s": n as f64 / secs,
        "frames_per_s": (n * cameras) as f64 / secs,
    });
    let text = format!(
            "mimic loader: {n} samples in {secs:.2} s = {:.1} samples/s ({:.1} frames/s), {workers} workers, batch {batch}, chunk {chunk}",
            n as f64 / secs,
            (n * cameras) as f64 / secs
        );
    Ok(Measured { report, text: vec![text] })
}

/// Simulation speed: control steps per second without rendering, and rendered frames per second
/// of the top camera at each `WIDTHxHEIGHT` of `sizes`, at both render qualities.
pub fn sim(task: &str, steps: usize, frames: usize, sizes: &[String]) -> anyhow::Result<Measured> {
    use mimic_sim::RenderQuality;
    use mimic_sim::aloha::{AlohaEnv, AlohaTask};
    let task = AlohaTask::parse(task).with_context(|| format!("unknown task `{task}`"))?;
    let objects = task.sample_objects(0);
    let actions = mimic_sim::expert::scripted_actions(task, &objects)?;
    let mut env = AlohaEnv::new(task, &[], 64, 48)?;
    env.reset_with_objects(&objects)?;
    let t = Instant::now();
    for i in 0..steps {
        if i > 0 && i % actions.len() == 0 {
            env.reset_with_objects(&objects)?;
        }
        env.step(&actions[i % actions.len()])?;
    }
    let step_s = steps as f64 / t.elapsed().as_secs_f64();
    let mut renders = Vec::new();
    let mut fast = Vec::new();
    let mut draft = Vec::new();
    for s in sizes {
        let (w, h) = s.split_once('x').with_context(|| format!("--render {s}: expected WIDTHxHEIGHT"))?;
        let (w, h): (u32, u32) = (w.parse().context("--render width")?, h.parse().context("--render height")?);
        for (quality, out) in [(RenderQuality::Reference, &mut renders), (RenderQuality::Fast, &mut fast), (RenderQuality::Draft, &mut draft)] {
            let mut env = AlohaEnv::with_quality(task, &["top"], w, h, quality)?;
            env.reset_with_objects(&objects)?;
            // Each step renders once: time steps with rendering minus the physics alone.
            let t = Instant::now();
            for i in 0..frames {
                env.step(&actions[i % actions.len()])?;
            }
            let per_step = t.elapsed().as_secs_f64() / frames as f64;
            let render_fps = 1.0 / (per_step - 1.0 / step_s).max(1e-9);
            out.push(json!({ "width": w, "height": h, "steps_per_s_with_render": 1.0 / per_step, "render_fps": render_fps }));
        }
    }
    let report = json!({ "task": task.name(), "steps_per_s": step_s, "render": renders, "render_fast": fast, "render_draft": draft });
    let mut text = vec![format!("mimic sim {}: {step_s:.0} control steps/s without rendering (10 physics substeps each)", task.name())];
        for (quality, list) in [("reference", &renders), ("fast", &fast), ("draft", &draft)] {
            for r in list {
                text.push(format!(
                    "  top camera {}x{} ({quality} quality): {:.1} frames/s rendered, {:.1} steps/s with rendering",
                    r["width"],
                    r["height"],
                    r["render_fps"].as_f64().unwrap_or(0.0),
                    r["steps_per_s_with_render"].as_f64().unwrap_or(0.0)
                ));
            }
        }
    Ok(Measured { report, text })
}
