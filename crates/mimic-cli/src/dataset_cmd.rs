//! `mimic dataset ...`: look inside LeRobot datasets.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Subcommand;
use serde_json::{Map, Value, json};

use mimic_data::LeRobotDataset;

#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Summarize a dataset: version, fps, episodes, frames, features, tasks, cameras and codecs.
    Info {
        /// Dataset root (the folder holding meta/info.json).
        dir: PathBuf,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Print one training sample as JSON (state, action chunk, pad mask, image summaries).
    Sample {
        /// Dataset root.
        dir: PathBuf,
        /// Global frame index.
        #[arg(long)]
        index: usize,
        /// Action chunk length: `action` becomes a list of K vectors.
        #[arg(long)]
        chunk: Option<usize>,
        /// Also report this pixel of every camera image (`y,x`; repeatable).
        #[arg(long = "pixel", value_name = "Y,X")]
        pixels: Vec<String>,
        /// JSON output (the only format; accepted for clarity in scripts).
        #[arg(long)]
        json: bool,
    },
    /// Check a dataset against its metadata: parquet rows, episode indices and timestamps,
    /// statistics' shapes, task indices, and that every episode's frames are in its video files
    /// (container metadata and packets; --decode decodes every frame). Exits non-zero naming
    /// each problem.
    Verify {
        /// Dataset root.
        dir: PathBuf,
        /// Also decode every frame of every video file (slow on large datasets).
        #[arg(long)]
        decode: bool,
        /// Print the report as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Convert a dataset (v2.0 / v2.1) to codebase v3.0. AV1 videos are kept as encoded (each
    /// file linked or copied in, its episodes pointing into it); other videos and PNG frames are
    /// encoded again.
    Convert {
        /// Source dataset root.
        src: PathBuf,
        /// Destination folder (must not exist, or be empty).
        dst: PathBuf,
        /// Decode and encode every video again, also those already in the writer's codec (for
        /// mimic's keyframe spacing, one keyframe every 2 frames, and one file per camera).
        #[arg(long)]
        reencode: bool,
    },
}

pub fn run(cmd: &DatasetCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        DatasetCommand::Info { dir, json } => info(dir, *json),
        DatasetCommand::Sample { dir, index, chunk, pixels, .. } => sample(dir, *index, *chunk, pixels),
        DatasetCommand::Verify { dir, decode, json } => verify(dir, *decode, *json),
        DatasetCommand::Convert { src, dst, reencode } => convert(src, dst, *reencode),
    }
}

fn verify(dir: &PathBuf, decode: bool, as_json: bool) -> anyhow::Result<ExitCode> {
    let start = std::time::Instant::now();
    let report = mimic_data::verify::verify(dir, decode);
    if as_json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{}: {} ({}, {}, {}{}) in {:.1} s",
            dir.display(),
            report.codebase_version.as_deref().unwrap_or("unreadable"),
            mimic_core::text::count(report.episodes, "episode"),
            mimic_core::text::count(report.frames, "frame"),
            mimic_core::text::count(report.video_files, "video file"),
            report.decoded_frames.map(|n| format!(", {n} frames decoded")).unwrap_or_default(),
            start.elapsed().as_secs_f64()
        );
        for p in &report.problems {
            println!("problem: {p}");
        }
        println!("{}", if report.ok() { "ok".to_string() } else { mimic_core::text::count(report.problems.len(), "problem") });
    }
    Ok(if report.ok() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

fn open(dir: &PathBuf) -> anyhow::Result<LeRobotDataset> {
    LeRobotDataset::open(dir).with_context(|| format!("cannot open dataset {}", dir.display()))
}

fn info(dir: &PathBuf, as_json: bool) -> anyhow::Result<ExitCode> {
    let ds = open(dir)?;
    let info = ds.info();
    let features: Vec<Value> = info
        .features
        .iter()
        .map(|f| json!({ "key": f.key, "dtype": f.dtype.as_str(), "shape": f.shape }))
        .collect();
    let mut cameras = Vec::new();
    for cam in info.cameras() {
        // The codec actually in the first episode's file, beside what info.json declares.
        let file_codec = ds
            .episodes()
            .first()
            .and_then(|e| e.videos.get(&cam.key))
            .and_then(|span| mimic_data::video::VideoReader::open(&ds.root().join(&span.file)).ok())
            .map(|r| r.codec().to_string());
        cameras.push(json!({
            "key": cam.key,
            "storage": cam.dtype.as_str(),
            "height": cam.shape[0],
            "width": cam.shape[1],
            "declared_codec": cam.video_codec(),
            "codec": file_codec,
        }));
    }
    let report = json!({
        "path": ds.root(),
        "codebase_version": info.version.as_str(),
        "robot_type": info.robot_type,
        "fps": info.fps,
        "episodes": ds.episodes().len(),
        "frames": ds.len(),
        "features": features,
        "tasks": ds.tasks(),
        "cameras": cameras,
        "episode_lengths": ds.episodes().iter().map(|e| e.length).collect::<Vec<_>>(),
    });
    if as_json {
        println!("{report}");
        return Ok(ExitCode::SUCCESS);
    }
    println!("{}", ds.root().display());
    println!("  codebase {}  robot {}  fps {}", info.version.as_str(), info.robot_type.as_deref().unwrap_or("-"), info.fps);
    let lengths: Vec<usize> = ds.episodes().iter().map(|e| e.length).collect();
    println!(
        "  {} episodes, {} frames (episode length {}..{})",
        lengths.len(),
        ds.len(),
        lengths.iter().min().unwrap_or(&0),
        lengths.iter().max().unwrap_or(&0)
    );
    println!("  features:");
    for f in &info.features {
        println!("    {:<32} {:<8} {:?}", f.key, f.dtype.as_str(), f.shape);
    }
    println!("  tasks:");
    for (i, t) in ds.tasks().iter().enumerate() {
        println!("    {i}: {t}");
    }
    if !cameras.is_empty() {
        println!("  cameras:");
        for c in &cameras {
            println!(
                "    {:<32} {}x{} {} codec {}",
                c["key"].as_str().unwrap_or(""),
                c["width"],
                c["height"],
                c["storage"].as_str().unwrap_or(""),
                c["codec"].as_str().or(c["declared_codec"].as_str()).unwrap_or("?")
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn parse_pixel(s: &str) -> anyhow::Result<(usize, usize)> {
    let (y, x) = s.split_once(',').with_context(|| format!("--pixel {s}: expected Y,X"))?;
    let y = y.trim().parse().with_context(|| format!("--pixel {s}: Y is not a row number"))?;
    let x = x.trim().parse().with_context(|| format!("--pixel {s}: X is not a column number"))?;
    Ok((y, x))
}

fn sample(dir: &PathBuf, index: usize, chunk: Option<usize>, pixels: &[String]) -> anyhow::Result<ExitCode> {
    let pixels: Vec<(usize, usize)> = pixels.iter().map(|p| parse_pixel(p)).collect::<anyhow::Result<_>>()?;
    if chunk == Some(0) {
        bail!("--chunk must be at least 1");
    }
    let ds = open(dir)?;
    let s = ds.sample(index, chunk.unwrap_or(1), true)?;
    let mut out = Map::new();
    out.insert("index".into(), json!(s.index));
    out.insert("episode_index".into(), json!(s.episode_index));
    out.insert("frame_index".into(), json!(s.frame_index));
    out.insert("timestamp".into(), json!(s.timestamp));
    out.insert("task".into(), json!(s.task));
    for (k, v) in &s.observation {
        out.insert(k.clone(), json!(v));
    }
    if !s.action.is_empty() {
        let action = match chunk {
            Some(_) => json!(s.action),
            None => json!(s.action[0]),
        };
        out.insert("action".into(), action);
        out.insert("action_is_pad".into(), json!(s.action_is_pad));
    }
    for (cam, img) in &s.images {
        out.insert(format!("{cam}.shape_chw"), json!([3, img.height, img.width]));
        out.insert(format!("{cam}.channel_mean"), json!(img.channel_means()));
        let mut px = Map::new();
        for &(y, x) in &pixels {
            let p = img.pixel(y, x).with_context(|| {
                format!("--pixel {y},{x} is outside the {}x{} image of {cam}", img.width, img.height)
            })?;
            px.insert(format!("{y},{x}"), json!(p.map(|c| f32::from(c) / 255.0)));
        }
        out.insert(format!("{cam}.pixels"), Value::Object(px));
    }
    println!("{}", Value::Object(out));
    Ok(ExitCode::SUCCESS)
}

fn convert(src: &PathBuf, dst: &PathBuf, reencode: bool) -> anyhow::Result<ExitCode> {
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} episodes, eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message("converting");
    let start = std::time::Instant::now();
    let out = mimic_data::convert::convert_to_v30(src, dst, reencode, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })
    .with_context(|| format!("cannot convert {} to {} (nothing was written there)", src.display(), dst.display()))?;
    bar.finish_and_clear();
    let ds = open(&out)?;
    let codec = ds.info().cameras().filter_map(|c| c.video_codec()).next().unwrap_or("none");
    eprintln!(
        "wrote {} (v3.0, {} episodes, {} frames, video {codec}) in {:.1} s",
        out.display(),
        ds.episodes().len(),
        ds.len(),
        start.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
