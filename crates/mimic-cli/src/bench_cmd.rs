//! `mimic bench ...`: throughput measurements ([`mimic::bench`]) that print numbers.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Subcommand;

use mimic::bench::{DataSpec, IbcShape, Measured};

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// ACT training step (AdamW, global-norm clip 10, batch of random normalized inputs) and
    /// single-observation inference, on a config like LeRobot's ACTConfig.
    Act {
        /// Image `HxW` of the one camera.
        #[arg(long, default_value = "120x160")]
        size: String,
        /// Transformer width.
        #[arg(long, default_value_t = 256)]
        dim: usize,
        /// Feed-forward width.
        #[arg(long, default_value_t = 1024)]
        ff: usize,
        /// Chunk length.
        #[arg(long, default_value_t = 100)]
        chunk: usize,
        /// Samples per step.
        #[arg(long, default_value_t = 8)]
        batch: usize,
        /// Timed steps (after 2 warm-up steps).
        #[arg(long, default_value_t = 5)]
        steps: usize,
        /// Timed inference calls.
        #[arg(long, default_value_t = 10)]
        calls: usize,
        /// Compute device: cpu, cuda, cuda:N, wgpu or vulkan (the GPU ones in builds with their
        /// cargo feature).
        #[arg(long, default_value = "cpu", value_parser = crate::devices::parse_arg)]
        device: mimic_core::config::Device,
    },
    /// The 3x3 stride-1 convolutions of a ResNet18 backbone at an image size, each timed through
    /// Winograd's algorithm and through the direct products in the same process (alternating
    /// rounds, medians): forward on one image and on the batch, forward and backward on the
    /// batch, each marked with the path the default picks.
    Conv {
        /// Image `HxW` the backbone sees.
        #[arg(long, default_value = "120x160")]
        size: String,
        /// Images per training batch.
        #[arg(long, default_value_t = 8)]
        batch: usize,
        /// Alternating rounds per path.
        #[arg(long, default_value_t = 5)]
        rounds: usize,
    },
    /// The machine's matrix-product peak as this build reaches it: square f32 products on the
    /// CPU, best GFLOP/s of several rounds per size (the yardstick for the other benchmarks'
    /// achieved GFLOP/s).
    Gemm {
        /// Product sizes n (an n x n by n x n product each), comma-separated.
        #[arg(long, default_value = "256,512,1024")]
        size: String,
        /// Timed rounds per size.
        #[arg(long, default_value_t = 5)]
        rounds: usize,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// IBC training speed at `configs/ibc_particle.toml`'s shape (InfoNCE against uniform
    /// counter-examples, AdamW, global-norm clip 10, synthetic batches), and the latency of
    /// derivative-free (1024 samples, 3 iterations) and Langevin (50 steps, 128 samples)
    /// inference on one observation.
    Ibc {
        /// Observation width (the 2-D particle task's state and goals: 8).
        #[arg(long, default_value_t = 8)]
        obs: usize,
        /// Action width.
        #[arg(long, default_value_t = 2)]
        act: usize,
        /// Energy MLP width.
        #[arg(long, default_value_t = 128)]
        width: usize,
        /// Residual blocks.
        #[arg(long, default_value_t = 2)]
        blocks: usize,
        /// Uniform counter-examples per sample.
        #[arg(long, default_value_t = 256)]
        counter_examples: usize,
        /// Samples per step.
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Timed training steps (after 3 warm-up steps).
        #[arg(long, default_value_t = 30)]
        steps: usize,
        /// Timed inference calls of each kind.
        #[arg(long, default_value_t = 20)]
        calls: usize,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// BC MLP training speed (AdamW, global-norm clipping, MSE, synthetic batches) and the
    /// per-call latency of the policy's act() on one observation.
    Bc {
        /// Observation width.
        #[arg(long, default_value_t = 21)]
        obs: usize,
        /// Action width.
        #[arg(long, default_value_t = 14)]
        act: usize,
        /// Hidden widths, comma-separated.
        #[arg(long, default_value = "256,256")]
        hidden: String,
        /// Samples per step.
        #[arg(long, default_value_t = 256)]
        batch: usize,
        /// Timed training steps (after 20 warm-up steps).
        #[arg(long, default_value_t = 300)]
        steps: usize,
        /// Timed act() calls.
        #[arg(long, default_value_t = 2000)]
        calls: usize,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Simulation speed: control steps per second without rendering, and rendered frames per
    /// second of the top camera at the given sizes.
    Sim {
        /// transfer_cube or insertion.
        #[arg(long, default_value = "transfer_cube")]
        task: String,
        /// Control steps to time (the scripted expert's actions, episodes back to back).
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        /// Frames to render per size.
        #[arg(long, default_value_t = 100)]
        frames: usize,
        /// Render sizes WIDTHxHEIGHT (repeatable).
        #[arg(long = "render", default_values_t = vec!["640x480".to_string(), "160x120".to_string()])]
        sizes: Vec<String>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Loader throughput: random samples with an action chunk, camera frames decoded and resized.
    Data {
        /// Dataset root.
        dir: PathBuf,
        /// Write a synthetic 480x640 AV1 dataset at DIR first if it does not exist.
        #[arg(long)]
        synthesize: bool,
        /// Episodes of the synthetic dataset.
        #[arg(long, default_value_t = 4)]
        episodes: usize,
        /// Frames per synthetic episode.
        #[arg(long, default_value_t = 200)]
        length: usize,
        /// Samples to load.
        #[arg(long, default_value_t = 400)]
        samples: usize,
        /// Samples per batch.
        #[arg(long, default_value_t = 8)]
        batch: usize,
        /// Action chunk length.
        #[arg(long, default_value_t = 100)]
        chunk: usize,
        /// Resize frames to HEIGHTxWIDTH (e.g. 240x320); default keeps the size.
        #[arg(long)]
        size: Option<String>,
        /// Decoding threads.
        #[arg(long, default_value_t = 2)]
        workers: usize,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: &BenchCommand) -> anyhow::Result<ExitCode> {
    let (m, json): (Measured, bool) = match cmd {
        BenchCommand::Sim { task, steps, frames, sizes, json } => (mimic::bench::sim(task, *steps, *frames, sizes)?, *json),
        BenchCommand::Bc { obs, act, hidden, batch, steps, calls, json } => (mimic::bench::bc(*obs, *act, hidden, *batch, *steps, *calls)?, *json),
        BenchCommand::Ibc { obs, act, width, blocks, counter_examples, batch, steps, calls, json } => {
            let shape = IbcShape { obs: *obs, act: *act, width: *width, blocks: *blocks, counter_examples: *counter_examples, batch: *batch };
            (mimic::bench::ibc(shape, *steps, *calls)?, *json)
        }
        BenchCommand::Gemm { size, rounds, json } => {
            let sizes: Vec<usize> = size.split(',').map(|s| s.trim().parse()).collect::<Result<_, _>>().map_err(|_| anyhow::anyhow!("--size takes sizes like 256,512,1024 (got {size:?})"))?;
            (mimic::bench::gemm(&sizes, *rounds)?, *json)
        }
        BenchCommand::Conv { size, batch, rounds } => (mimic::bench::conv(size, *batch, *rounds)?, false),
        BenchCommand::Act { size, dim, ff, chunk, batch, steps, calls, device } => {
            crate::devices::select(*device)?;
            (mimic::bench::act(size, *dim, *ff, *chunk, *batch, *steps, *calls)?, false)
        }
        BenchCommand::Data { dir, synthesize, episodes, length, samples, batch, chunk, size, workers, json } => {
            let spec = DataSpec { dir: dir.clone(), synthesize: *synthesize, episodes: *episodes, length: *length, samples: *samples, batch: *batch, chunk: *chunk, size: size.clone(), workers: *workers };
            (mimic::bench::data(&spec, &crate::console::Console::default())?, *json)
        }
    };
    let m = m.with_glibc_tunables();
    if json {
        println!("{}", m.report);
    } else {
        for line in &m.text {
            println!("{line}");
        }
    }
    Ok(ExitCode::SUCCESS)
}
