//! The v3.0 writer: what it writes reads back with our reader, conversion from v2.1 keeps the
//! data, and failures leave nothing half-written.

use std::collections::BTreeMap;
use std::path::PathBuf;

use mimic_data::meta::Feature;
use mimic_data::{CodebaseVersion, DatasetWriter, Dtype, FrameData, LeRobotDataset, RgbImage, Stats};
use serde_json::Value;

mod common;
use common::fixture;

fn feature(key: &str, dtype: Dtype, shape: &[usize]) -> Feature {
    Feature { key: key.into(), dtype, shape: shape.to_vec(), names: Value::Null, info: None }
}

const H: u32 = 64;
const W: u32 = 96;

fn image(ep: usize, f: usize) -> RgbImage {
    let mut pixels = vec![0u8; (H * W * 3) as usize];
    for y in 0..H as usize {
        for x in 0..W as usize {
            let i = (y * W as usize + x) * 3;
            let inside = (x / 16 == (f + ep) % 6) && y < 32;
            let c = if inside { [220, 40, 40] } else { [90 + 10 * ep as u8, 110, 70] };
            pixels[i..i + 3].copy_from_slice(&c);
        }
    }
    RgbImage { width: W, height: H, pixels }
}

/// Frame `f` of episode `ep` (of `n` frames), with the camera drawn by [`image`].
fn frame(ep: usize, f: usize, n: usize, task: &str) -> FrameData {
    let mut vectors = BTreeMap::new();
    vectors.insert("observation.state".into(), (0..14).map(|j| (ep * 1000 + f * 14 + j) as f32 * 0.001).collect());
    vectors.insert("observation.environment_state".into(), (0..7).map(|j| (f + j) as f32).collect());
    vectors.insert("action".into(), (0..14).map(|j| -((f * 14 + j) as f32) * 0.01).collect());
    vectors.insert("next.done".into(), vec![if f + 1 == n { 1.0 } else { 0.0 }]);
    let images = [("observation.images.top".to_string(), image(ep, f))].into();
    FrameData { vectors, images, task: task.into() }
}

fn write_small(root: &std::path::Path, lengths: &[usize]) -> PathBuf {
    write_small_as(root, lengths, Dtype::Video)
}

/// Three episodes of the given lengths, the camera stored as `camera` (video or image).
fn write_small_as(root: &std::path::Path, lengths: &[usize], camera: Dtype) -> PathBuf {
    let features = vec![
        feature("observation.state", Dtype::Float32, &[14]),
        feature("observation.environment_state", Dtype::Float32, &[7]),
        feature("action", Dtype::Float32, &[14]),
        feature("next.done", Dtype::Bool, &[1]),
        feature("observation.images.top", camera, &[H as usize, W as usize, 3]),
    ];
    let mut w = DatasetWriter::create(root, 50, Some("aloha"), features).expect("create");
    for (ep, &n) in lengths.iter().enumerate() {
        for f in 0..n {
            w.add_frame(frame(ep, f, n, if ep % 2 == 0 { "pick" } else { "place" })).expect("frame");
        }
        w.save_episode().expect("save");
    }
    w.finish().expect("finish")
}

#[test]
fn written_dataset_reads_back() {
    let tmp = tempfile::tempdir().expect("tmp");
    let root = write_small(&tmp.path().join("ds"), &[12, 7, 9]);
    let ds = LeRobotDataset::open(&root).expect("reads back");
    assert_eq!(ds.info().version, CodebaseVersion::V30);
    assert_eq!(ds.len(), 28);
    assert_eq!(ds.episodes().iter().map(|e| e.length).collect::<Vec<_>>(), vec![12, 7, 9]);
    assert_eq!(ds.tasks(), &["pick".to_string(), "place".to_string()]);
    assert_eq!(ds.episodes()[1].tasks, vec!["place".to_string()]);
    let s = ds.sample(12 + 6, 4, true).expect("sample");
    assert_eq!((s.episode_index, s.frame_index, s.task.as_str()), (1, 6, "place"));
    assert_eq!(s.observation["observation.state"][3], (1000 + 6 * 14 + 3) as f32 * 0.001);
    assert_eq!(s.observation["next.done"], vec![1.0]);
    assert_eq!(s.action_is_pad, vec![false, true, true, true]);
    assert_eq!(s.action[0][2], -((6 * 14 + 2) as f32) * 0.01);
    // Every frame of every episode decodes close to what was written (lossy AV1/H.264).
    for ep in ds.episodes() {
        let rows: Vec<usize> = (ep.from..ep.to).collect();
        let frames = ds.decode_frames("observation.images.top", &rows).expect("decode");
        for (f, got) in frames.iter().enumerate() {
            let want = image(ep.index, f);
            let mean_err = got.pixels.iter().zip(&want.pixels).map(|(a, b)| f64::from(a.abs_diff(*b))).sum::<f64>()
                / want.pixels.len() as f64;
            assert!(mean_err < 6.0, "episode {} frame {f}: mean error {mean_err} levels", ep.index);
            assert_eq!(got.pixel(8, ((f + ep.index) % 6) * 16 + 8).map(|p| p[0] > 150), Some(true), "the square is where it was drawn");
        }
    }
    // Stats agree with a recompute from the data.
    let st = ds.stats().expect("stats.json");
    let (w, v) = &ds.frames().vectors["action"];
    let again = Stats::compute([("action", *w, v.as_slice())]);
    for (a, b) in st.features["action"].mean.iter().zip(&again.features["action"].mean) {
        assert!((a - b).abs() < 1e-9);
    }
    let img = &st.features["observation.images.top"];
    assert_eq!(img.mean.len(), 3);
    assert!(img.mean.iter().all(|m| (0.0..=1.0).contains(m)));
    // A keyframe at least every 2 frames, as LeRobot writes them, so random access is cheap.
    let mp4 = root.join("videos/observation.images.top/chunk-000/file-000.mp4");
    let probe = std::process::Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v", "-show_entries", "packet=flags", "-of", "csv"])
        .arg(&mp4)
        .output()
        .expect("ffprobe runs (scripts/bootstrap.sh installs ffmpeg)");
    let flags = String::from_utf8_lossy(&probe.stdout);
    let packets = flags.lines().count();
    let keys = flags.lines().filter(|l| l.contains('K')).count();
    assert_eq!(packets, 28, "one packet per frame");
    assert!(keys >= packets / 2, "{keys} keyframes in {packets} frames");
    let info = ds.info();
    let codec = info.feature("observation.images.top").and_then(|f| f.video_codec()).expect("codec");
    assert!(codec == "av1" || codec == "h264", "{codec}");
}

#[test]
fn refuses_to_overwrite_and_cleans_up_on_failure() {
    let tmp = tempfile::tempdir().expect("tmp");
    let existing = tmp.path().join("full");
    std::fs::create_dir_all(&existing).expect("mkdir");
    std::fs::write(existing.join("keep.txt"), "mine").expect("write");
    let err = DatasetWriter::create(&existing, 50, None, vec![feature("action", Dtype::Float32, &[2])]).expect_err("refuses");
    assert!(err.to_string().contains("not empty"), "{err}");
    assert_eq!(std::fs::read_to_string(existing.join("keep.txt")).expect("kept"), "mine");

    let dst = tmp.path().join("new");
    {
        let mut w = DatasetWriter::create(&dst, 50, None, vec![feature("action", Dtype::Float32, &[2])]).expect("create");
        let bad = FrameData { vectors: [("action".to_string(), vec![1.0, 2.0, 3.0])].into(), ..FrameData::default() };
        let e = w.add_frame(bad).expect_err("wrong width");
        assert!(e.to_string().contains("`action` has 3 values, declared 2"), "{e}");
        // Dropped unfinished: no dataset and no temporary folder remain.
    }
    assert!(!dst.exists());
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path()).expect("ls").map(|e| e.expect("e").file_name()).collect();
    assert_eq!(leftovers, vec![std::ffi::OsString::from("full")], "no partial folder is left");
}

#[test]
fn converting_v21_to_v30_keeps_the_data() {
    let tmp = tempfile::tempdir().expect("tmp");
    let src = LeRobotDataset::open(&fixture("tiny_v21_a")).expect("src");
    let reference = LeRobotDataset::open(&fixture("tiny_v30_a")).expect("reference");
    let cam = "observation.images.top";
    for reencode in [false, true] {
        let dst = tmp.path().join(format!("converted_{reencode}"));
        let mut calls = Vec::new();
        mimic_data::convert::convert_to_v30(&fixture("tiny_v21_a"), &dst, reencode, |d, t| calls.push((d, t))).expect("convert");
        assert_eq!(calls.last(), Some(&(4, 4)));
        let out = LeRobotDataset::open(&dst).expect("reads");
        assert_eq!(out.info().version, CodebaseVersion::V30);
        assert_eq!(out.frames(), reference.frames(), "every low-dimensional value is carried over exactly");
        assert_eq!(out.tasks(), reference.tasks());
        assert!(mimic_data::verify::verify(&dst, true).ok(), "reencode {reencode}: the converted dataset verifies");
        let mut files: Vec<_> = out.episodes().iter().map(|ep| ep.videos[cam].file.clone()).collect();
        files.dedup();
        if reencode {
            assert_eq!(files.len(), 1, "encoded again: one file for the camera");
        } else {
            // The fixture's AV1 files are kept byte for byte, one v3.0 file per v2.1 episode.
            assert_eq!(files.len(), 4, "{files:?}");
            for (ep, file) in src.episodes().iter().zip(&files) {
                let theirs = std::fs::read(src.root().join(&ep.videos[cam].file)).expect("source video");
                assert_eq!(std::fs::read(dst.join(file)).expect("kept video"), theirs, "episode {}: {} is not the source's file", ep.index, file.display());
            }
        }
        for row in [0usize, 45, 141] {
            let a = &src.sample(row, 1, true).expect("src sample").images[cam];
            let b = &out.sample(row, 1, true).expect("out sample").images[cam];
            let err = a.pixels.iter().zip(&b.pixels).map(|(x, y)| f64::from(x.abs_diff(*y))).sum::<f64>() / a.pixels.len() as f64;
            if reencode {
                assert!(err < 4.0, "row {row}: re-encoding changed the frame by {err} levels on average");
            } else {
                assert_eq!(a.pixels, b.pixels, "row {row}: a kept video decodes to the same frame");
            }
        }
    }
}

#[test]
fn png_cameras_write_and_read_back_exactly() {
    let tmp = tempfile::tempdir().expect("tmp");
    // 217 rows: the data parquet is written in row groups of 100, the frames spilled to a
    // scratch file until then (gone from the dataset).
    let root = write_small_as(&tmp.path().join("ds"), &[120, 7, 90], Dtype::Image);
    assert!(!root.join("videos").exists(), "PNG cameras write no video files");
    assert!(!root.join(".frames").exists(), "the scratch frames are removed");
    let data = std::fs::File::open(root.join("data/chunk-000/file-000.parquet")).expect("data");
    let groups = parquet::file::reader::FileReader::metadata(&parquet::file::reader::SerializedFileReader::new(data).expect("parquet")).num_row_groups();
    assert_eq!(groups, 3);
    let info: Value = serde_json::from_str(&std::fs::read_to_string(root.join("meta/info.json")).expect("info")).expect("json");
    let cam = &info["features"]["observation.images.top"];
    assert_eq!((cam["dtype"].as_str(), &cam["shape"]), (Some("image"), &serde_json::json!([H, W, 3])));
    assert!(info["video_path"].is_null() && cam.get("info").is_none(), "{info}");
    let ds = LeRobotDataset::open(&root).expect("reads back");
    assert_eq!(ds.info().feature("observation.images.top").expect("cam").dtype, Dtype::Image);
    for ep in ds.episodes() {
        let rows: Vec<usize> = (ep.from..ep.to).collect();
        let frames = ds.decode_frames("observation.images.top", &rows).expect("decode");
        assert_eq!(frames.len(), ep.length);
        for (f, got) in frames.iter().enumerate() {
            assert_eq!(*got, image(ep.index, f), "episode {} frame {f}: PNG is lossless", ep.index);
        }
    }
    // The camera's stats are the exact pixel statistics, as for a video camera.
    let stats: Value = serde_json::from_str(&std::fs::read_to_string(root.join("meta/stats.json")).expect("stats")).expect("json");
    let n: usize = 120 + 7 + 90;
    let green_mean = 110.0 / 255.0 * (1.0 - (16.0 * 32.0) / f64::from(H * W)) + 40.0 / 255.0 * (16.0 * 32.0) / f64::from(H * W);
    let got = stats["observation.images.top"]["mean"][1][0][0].as_f64().expect("mean");
    assert!((got - green_mean).abs() < 1e-9, "green mean {got}, want {green_mean}");
    assert_eq!(stats["observation.images.top"]["count"], serde_json::json!([n]));
    let report = mimic_data::verify::verify(&root, true);
    assert!(report.ok(), "{:?}", report.problems);
}

/// A dataset at `root`: every episode of `src`, then new episodes of the given lengths (drawn
/// as the episodes that follow `src`'s).
fn append_small(src: &std::path::Path, root: &std::path::Path, lengths: &[usize]) -> PathBuf {
    let src = LeRobotDataset::open(src).expect("open the source");
    let features: Vec<Feature> = src.info().features.iter().filter(|f| !mimic_data::meta::DEFAULT_COLUMNS.contains(&f.key.as_str())).map(|f| Feature { info: None, ..f.clone() }).collect();
    let mut w = DatasetWriter::create(root, 50, Some("aloha"), features).expect("create");
    let mut calls = Vec::new();
    w.append_dataset(&src, |done, total| calls.push((done, total))).expect("append");
    assert_eq!(calls.last(), Some(&(src.episodes().len(), src.episodes().len())), "progress per episode");
    let base = src.episodes().len();
    for (k, &n) in lengths.iter().enumerate() {
        for f in 0..n {
            w.add_frame(frame(base + k, f, n, "insert")).expect("frame");
        }
        w.save_episode().expect("save");
    }
    w.finish().expect("finish")
}

#[test]
fn appending_a_dataset_keeps_its_encoded_frames() {
    let tmp = tempfile::tempdir().expect("tmp");
    let cam = "observation.images.top";
    let first = write_small(&tmp.path().join("a"), &[12, 7, 9]);
    let second = append_small(&first, &tmp.path().join("b"), &[5, 6]);
    let third = append_small(&second, &tmp.path().join("c"), &[4]);
    let file = |root: &std::path::Path, n: usize| root.join(format!("videos/{cam}/chunk-000/file-{n:03}.mp4"));
    let bytes = |p: PathBuf| std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    // The earlier files are in the new datasets byte for byte; each append adds one file.
    assert_eq!(bytes(file(&first, 0)), bytes(file(&second, 0)));
    assert_eq!(bytes(file(&first, 0)), bytes(file(&third, 0)));
    assert_eq!(bytes(file(&second, 1)), bytes(file(&third, 1)));
    assert!(file(&third, 2).exists() && !file(&third, 3).exists());
    let a = LeRobotDataset::open(&first).expect("a");
    let c = LeRobotDataset::open(&third).expect("c");
    assert_eq!(c.episodes().iter().map(|e| e.length).collect::<Vec<_>>(), vec![12, 7, 9, 5, 6, 4]);
    assert_eq!(c.tasks(), &["pick".to_string(), "place".to_string(), "insert".to_string()]);
    assert_eq!(c.episodes()[1].tasks, vec!["place".to_string()]);
    let spans: Vec<(PathBuf, f64)> = c.episodes().iter().map(|e| (e.videos[cam].file.clone(), e.videos[cam].from_timestamp)).collect();
    let rel = |n: usize| PathBuf::from(format!("videos/{cam}/chunk-000/file-{n:03}.mp4"));
    let want = [(rel(0), 0.0), (rel(0), 0.24), (rel(0), 0.38), (rel(1), 0.0), (rel(1), 0.1), (rel(2), 0.0)];
    for (got, want) in spans.iter().zip(&want) {
        assert_eq!(got.0, want.0);
        assert!((got.1 - want.1).abs() < 1e-9, "{spans:?}");
    }
    // The kept episodes decode to exactly the frames they decode to in the first dataset, and
    // their rows are the same.
    for ep in a.episodes() {
        let rows: Vec<usize> = (ep.from..ep.to).collect();
        assert_eq!(c.decode_frames(cam, &rows).expect("c"), a.decode_frames(cam, &rows).expect("a"), "episode {}", ep.index);
        for &row in &rows {
            for key in ["observation.state", "action", "next.done"] {
                assert_eq!(c.frames().vector(key, row), a.frames().vector(key, row), "{key} at row {row}");
            }
        }
    }
    // The new episodes decode close to what was drawn.
    for ep in &c.episodes()[3..] {
        let rows: Vec<usize> = (ep.from..ep.to).collect();
        for (f, got) in c.decode_frames(cam, &rows).expect("decode").iter().enumerate() {
            let want = image(ep.index, f);
            let err = got.pixels.iter().zip(&want.pixels).map(|(a, b)| f64::from(a.abs_diff(*b))).sum::<f64>() / want.pixels.len() as f64;
            assert!(err < 6.0, "episode {} frame {f}: mean error {err} levels", ep.index);
        }
    }
    // The camera's stats: the kept frames as they decode, the new ones as they were given.
    let new = &c.episodes()[5];
    let mut frames = c.decode_frames(cam, &(0..new.from).collect::<Vec<_>>()).expect("kept");
    frames.extend((0..new.length).map(|f| image(new.index, f)));
    let green: f64 = frames.iter().flat_map(|f| f.pixels.chunks_exact(3).map(|p| f64::from(p[1]))).sum::<f64>() / (frames.len() * (H * W) as usize) as f64 / 255.0;
    let stats: Value = serde_json::from_str(&std::fs::read_to_string(third.join("meta/stats.json")).expect("stats")).expect("json");
    let got = stats[cam]["mean"][1][0][0].as_f64().expect("mean");
    assert!((got - green).abs() < 1e-9, "green mean {got}, from the frames {green}");
    assert_eq!(stats[cam]["count"], serde_json::json!([43]));
    let report = mimic_data::verify::verify(&third, true);
    assert!(report.ok(), "{:?}", report.problems);
    assert_eq!(report.video_files, 3);

    // Refused: an append after the writer's own episodes, and another dataset's features;
    // neither leaves a dataset behind.
    let features = || vec![feature("action", Dtype::Float32, &[14]), feature(cam, Dtype::Video, &[H as usize, W as usize, 3])];
    let late = tmp.path().join("late");
    let mut w = DatasetWriter::create(&late, 50, None, features()).expect("create");
    let vectors = [("action".to_string(), vec![0.0; 14])].into();
    w.add_frame(FrameData { vectors, images: [(cam.to_string(), image(0, 0))].into(), task: "t".into() }).expect("frame");
    w.save_episode().expect("save");
    let err = w.append_dataset(&a, |_, _| {}).expect_err("after an episode").to_string();
    assert!(err.contains("before any episode"), "{err}");
    drop(w);
    let other = tmp.path().join("other");
    let mut w = DatasetWriter::create(&other, 50, None, vec![feature("action", Dtype::Float32, &[6])]).expect("create");
    let err = w.append_dataset(&a, |_, _| {}).expect_err("another shape").to_string();
    assert!(err.contains("info.json") && err.contains("`action`"), "{err}");
    drop(w);
    assert!(!late.exists() && !other.exists());
}
