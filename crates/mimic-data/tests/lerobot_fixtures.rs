//! Golden tests against datasets written by the real LeRobot (0.3.3 wrote `tiny_v21_a` as
//! codebase v2.1, 0.4.4 wrote `tiny_v30_a` as v3.0, from the same seed) and what LeRobot 0.4.4's
//! own reader returned for them (`tiny_v30_a.expected.json`). Made by
//! `tests/fixtures/tools/make_lerobot_fixtures.py`.

use std::path::PathBuf;

use mimic_data::{CodebaseVersion, LeRobotDataset, Stats};
use serde_json::Value;

mod common;

fn fixtures() -> PathBuf {
    common::fixture("")
}

fn expected() -> Value {
    let p = fixtures().join("tiny_v30_a.expected.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).expect("expected JSON parses")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

/// Frame `n` of `video` decoded by the `ffmpeg` program (Debian's, an independent decoder path),
/// as RGB24 bytes.
fn ffmpeg_cli_frame(video: &std::path::Path, n: usize) -> Vec<u8> {
    let out = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-i"])
        .arg(video)
        .args(["-vf", &format!("select=eq(n\\,{n})"), "-vframes", "1", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .output()
        .expect("the ffmpeg program runs (scripts/bootstrap.sh installs it)");
    assert!(out.status.success(), "ffmpeg: {}", String::from_utf8_lossy(&out.stderr));
    out.stdout
}

fn check_against_expected(name: &str, version: CodebaseVersion, pixel_tol: f64) {
    let exp = expected();
    let ds = LeRobotDataset::open(&fixtures().join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(ds.info().version, version);
    assert_eq!(ds.info().fps as u64, exp["fps"].as_u64().expect("fps"));
    assert_eq!(ds.len() as u64, exp["total_frames"].as_u64().expect("frames"));
    let lengths: Vec<u64> = ds.episodes().iter().map(|e| e.length as u64).collect();
    let exp_lengths: Vec<u64> =
        exp["episode_lengths"].as_array().expect("lengths").iter().map(|v| v.as_u64().expect("int")).collect();
    assert_eq!(lengths, exp_lengths);
    let k = exp["chunk_size"].as_u64().expect("chunk") as usize;

    let samples = exp["samples"].as_array().expect("samples");
    assert!(samples.len() >= 8, "the fixture checks several rows");
    for s in samples {
        let idx = s["index"].as_u64().expect("index") as usize;
        let got = ds.sample(idx, k, true).unwrap_or_else(|e| panic!("{name} row {idx}: {e}"));
        let ctx = format!("{name} row {idx}");
        assert_eq!(got.index, idx);
        assert_eq!(got.episode_index as u64, s["episode_index"].as_u64().expect("ep"), "{ctx}");
        assert_eq!(got.frame_index as u64, s["frame_index"].as_u64().expect("frame"), "{ctx}");
        assert_eq!(f64::from(got.timestamp), s["timestamp"].as_f64().expect("ts"), "{ctx}");
        assert_eq!(got.task, s["task"].as_str().expect("task"), "{ctx}");

        let state = &got.observation["observation.state"];
        for (a, b) in state.iter().zip(floats(&s["observation.state"])) {
            assert!((f64::from(*a) - b).abs() <= 1e-6, "{ctx}: state {a} vs {b}");
        }
        assert_eq!(state.len(), 14);
        let exp_action = s["action"].as_array().expect("action");
        assert_eq!(got.action.len(), exp_action.len(), "{ctx}: chunk length");
        for (row, erow) in got.action.iter().zip(exp_action) {
            for (a, b) in row.iter().zip(floats(erow)) {
                assert!((f64::from(*a) - b).abs() <= 1e-6, "{ctx}: action {a} vs {b}");
            }
        }
        let pad: Vec<bool> =
            s["action_is_pad"].as_array().expect("pad").iter().map(|v| v.as_bool().expect("bool")).collect();
        assert_eq!(got.action_is_pad, pad, "{ctx}: pad mask");

        let img = &got.images["observation.images.top"];
        let shape: Vec<u64> = s["image_shape_chw"].as_array().expect("shape").iter().map(|v| v.as_u64().expect("int")).collect();
        assert_eq!(vec![3, u64::from(img.height), u64::from(img.width)], shape, "{ctx}");
        let chw = img.to_chw_f32();
        assert_eq!(chw.len(), 3 * img.height as usize * img.width as usize);
        let means = img.channel_means();
        for (c, (a, b)) in means.iter().zip(floats(&s["image_channel_mean"])).enumerate() {
            assert!((a - b).abs() <= 0.01, "{ctx}: channel {c} mean {a} vs {b}");
        }
        // The whole frame agrees with an independent decode of the same file.
        let ep = ds.episode_of(idx).expect("episode");
        let span = &ep.videos["observation.images.top"];
        let n = ((span.from_timestamp + f64::from(got.timestamp)) * 50.0).round() as usize;
        let cli = ffmpeg_cli_frame(&ds.root().join(&span.file), n);
        assert_eq!(cli.len(), img.pixels.len(), "{ctx}: frame size");
        let worst = cli.iter().zip(&img.pixels).map(|(a, b)| a.abs_diff(*b)).max().unwrap_or(0);
        assert!(worst <= 2, "{ctx}: differs from the ffmpeg program's decode by {worst} levels");
        for (yx, rgb) in s["image_pixels"].as_object().expect("pixels") {
            let (y, x) = yx.split_once(',').expect("y,x");
            let (y, x): (usize, usize) = (y.parse().expect("y"), x.parse().expect("x"));
            let px = img.pixel(y, x).expect("pixel inside");
            let hw = img.height as usize * img.width as usize;
            for (c, b) in floats(rgb).into_iter().enumerate() {
                let a = f64::from(px[c]) / 255.0;
                assert!((f64::from(chw[c * hw + y * img.width as usize + x]) - a).abs() < 1e-7);
                if (a - b).abs() > pixel_tol {
                    // Allowed only where the file itself holds another value: the v2.1 file was
                    // encoded separately, and LeRobot's expectations were read from the v3.0 one.
                    let reference = f64::from(cli[(y * img.width as usize + x) * 3 + c]) / 255.0;
                    assert!(
                        version != CodebaseVersion::V30 && (a - reference).abs() < 0.5 / 255.0,
                        "{ctx}: pixel {yx} channel {c}: {a} vs LeRobot's {b} (file holds {reference})"
                    );
                    eprintln!("{ctx}: pixel {yx} channel {c}: {a:.4} vs LeRobot's v3.0 {b:.4}; the v2.1 file holds {reference:.4}");
                }
            }
        }
    }

    // Normalization statistics: from meta/stats.json, and recomputed from the data.
    let exp_mean = floats(&exp["stats_action_mean"]);
    let exp_std = floats(&exp["stats_action_std"]);
    let file = ds.stats().expect("stats.json present");
    let (w, v) = &ds.frames().vectors["action"];
    let recomputed = Stats::compute([("action", *w, v.as_slice())]);
    for st in [&file.features["action"], &recomputed.features["action"]] {
        for (a, b) in st.mean.iter().zip(&exp_mean) {
            assert!((a - b).abs() <= 1e-6, "{name}: action mean {a} vs {b}");
        }
        for (a, b) in st.std.iter().zip(&exp_std) {
            assert!((a - b).abs() <= 1e-5, "{name}: action std {a} vs {b}");
        }
    }
}

#[test]
fn v30_fixture_matches_lerobot_reader() {
    check_against_expected("tiny_v30_a", CodebaseVersion::V30, 0.03);
}

#[test]
fn v21_fixture_matches_lerobot_reader() {
    check_against_expected("tiny_v21_a", CodebaseVersion::V21, 0.06);
}

#[test]
fn both_versions_hold_the_same_low_dimensional_data() {
    let a = LeRobotDataset::open(&fixtures().join("tiny_v21_a")).expect("v2.1 opens");
    let b = LeRobotDataset::open(&fixtures().join("tiny_v30_a")).expect("v3.0 opens");
    assert_eq!(a.frames(), b.frames());
    assert_eq!(a.tasks(), b.tasks());
    let ta: Vec<_> = a.episodes().iter().map(|e| (e.index, e.from, e.to, e.tasks.clone())).collect();
    let tb: Vec<_> = b.episodes().iter().map(|e| (e.index, e.from, e.to, e.tasks.clone())).collect();
    assert_eq!(ta, tb);
}
