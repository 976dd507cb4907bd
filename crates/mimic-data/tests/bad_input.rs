//! Corrupted copies of the LeRobot fixtures: each defect must give an error that names the file
//! and the problem, never a panic.

use std::path::Path;

use mimic_data::LeRobotDataset;

mod common;
use common::{copy_dir, fixture};

/// A writable copy of fixture `name`, changed by `damage`; returns the error opening and
/// sampling every row (with images) gives.
fn broken(name: &str, damage: impl FnOnce(&Path)) -> (tempfile::TempDir, String) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path().join(name);
    copy_dir(&fixture(name), &root);
    damage(&root);
    let result = std::panic::catch_unwind(|| -> Result<(), mimic_data::DataError> {
        let ds = LeRobotDataset::open(&root)?;
        for i in 0..ds.len() {
            ds.sample(i, 5, true)?;
        }
        Ok(())
    });
    let err = match result {
        Ok(Ok(())) => panic!("{name}: the damaged dataset was accepted"),
        Ok(Err(e)) => e.to_string(),
        Err(_) => panic!("{name}: reading the damaged dataset panicked"),
    };
    (tmp, err)
}

fn edit_info(root: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = root.join("meta/info.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).expect("read")).expect("json");
    f(&mut v);
    std::fs::write(&p, serde_json::to_string_pretty(&v).expect("ser")).expect("write");
}

fn truncate(path: &Path, keep: f64) {
    let bytes = std::fs::read(path).expect("read");
    std::fs::write(path, &bytes[..(bytes.len() as f64 * keep) as usize]).expect("write");
}

fn assert_names(err: &str, file: &str, needle: &str) {
    assert!(err.contains(file), "the error names {file}: {err}");
    assert!(err.contains(needle), "the error says `{needle}`: {err}");
}

#[test]
fn missing_info_json() {
    for name in ["tiny_v30_a", "tiny_v21_a"] {
        let (_t, e) = broken(name, |r| std::fs::remove_file(r.join("meta/info.json")).expect("rm"));
        assert_names(&e, "meta/info.json", "missing");
    }
}

#[test]
fn malformed_info_json() {
    let (_t, e) = broken("tiny_v30_a", |r| std::fs::write(r.join("meta/info.json"), "{\"codebase_version\": ").expect("w"));
    assert_names(&e, "meta/info.json", "not valid JSON");
    let (_t, e) = broken("tiny_v30_a", |r| edit_info(r, |v| v["fps"] = "fifty".into()));
    assert_names(&e, "meta/info.json", "`fps`");
    let (_t, e) = broken("tiny_v30_a", |r| {
        edit_info(r, |v| {
            v["features"].as_object_mut().expect("features").remove("index");
        })
    });
    assert_names(&e, "meta/info.json", "`index`");
}

#[test]
fn unknown_codebase_version() {
    let (_t, e) = broken("tiny_v30_a", |r| edit_info(r, |v| v["codebase_version"] = "v9.9".into()));
    assert_names(&e, "meta/info.json", "unsupported codebase_version `v9.9`");
}

#[test]
fn a_shape_that_disagrees_with_info_json() {
    for name in ["tiny_v30_a", "tiny_v21_a"] {
        let (_t, e) = broken(name, |r| edit_info(r, |v| v["features"]["action"]["shape"] = serde_json::json!([13])));
        assert_names(&e, ".parquet", "column `action` holds 14 values per row, info.json says 13");
    }
    let (_t, e) = broken("tiny_v30_a", |r| {
        edit_info(r, |v| v["features"]["observation.images.top"]["shape"] = serde_json::json!([48, 64, 3]))
    });
    assert_names(&e, "file-000.mp4", "info.json says observation.images.top is 64x48");
}

#[test]
fn a_column_named_in_info_json_but_absent() {
    let (_t, e) = broken("tiny_v30_a", |r| {
        edit_info(r, |v| {
            v["features"]["observation.environment_state"] =
                serde_json::json!({"dtype": "float32", "shape": [7], "names": null})
        })
    });
    assert_names(&e, "data/chunk-000/file-000.parquet", "missing column `observation.environment_state`");
}

#[test]
fn missing_files() {
    let (_t, e) = broken("tiny_v30_a", |r| std::fs::remove_file(r.join("data/chunk-000/file-000.parquet")).expect("rm"));
    assert_names(&e, "data/chunk-000/file-000.parquet", "missing");
    let (_t, e) = broken("tiny_v21_a", |r| {
        std::fs::remove_file(r.join("videos/chunk-000/observation.images.top/episode_000002.mp4")).expect("rm")
    });
    assert_names(&e, "episode_000002.mp4", "missing");
    let (_t, e) = broken("tiny_v21_a", |r| std::fs::remove_file(r.join("meta/episodes.jsonl")).expect("rm"));
    assert_names(&e, "meta/episodes.jsonl", "missing");
    let (_t, e) = broken("tiny_v30_a", |r| std::fs::remove_file(r.join("meta/tasks.parquet")).expect("rm"));
    assert_names(&e, "meta/tasks.parquet", "missing");
}

#[test]
fn truncated_parquet() {
    let (_t, e) = broken("tiny_v30_a", |r| truncate(&r.join("data/chunk-000/file-000.parquet"), 0.6));
    assert_names(&e, "data/chunk-000/file-000.parquet", "cannot read parquet");
    let (_t, e) = broken("tiny_v30_a", |r| truncate(&r.join("meta/episodes/chunk-000/file-000.parquet"), 0.5));
    assert_names(&e, "meta/episodes/chunk-000/file-000.parquet", "cannot read parquet");
}

#[test]
fn truncated_mp4() {
    let (_t, e) = broken("tiny_v30_a", |r| truncate(&r.join("videos/observation.images.top/chunk-000/file-000.mp4"), 0.5));
    assert!(e.contains("file-000.mp4"), "names the video: {e}");
    let (_t, e) = broken("tiny_v21_a", |r| {
        truncate(&r.join("videos/chunk-000/observation.images.top/episode_000001.mp4"), 0.3)
    });
    assert!(e.contains("episode_000001.mp4"), "names the video: {e}");
}

#[test]
fn a_timestamp_with_no_frame_within_tolerance() {
    // Episode 3 (43 frames) gets episode 0's 30-frame video: its last frames have no match.
    let (_t, e) = broken("tiny_v21_a", |r| {
        let v = r.join("videos/chunk-000/observation.images.top");
        std::fs::copy(v.join("episode_000000.mp4"), v.join("episode_000003.mp4")).expect("cp");
    });
    assert_names(&e, "episode_000003.mp4", "no frame within 0.0001 s of 0.6000 s");
}

#[test]
fn counts_that_disagree() {
    let (_t, e) = broken("tiny_v30_a", |r| edit_info(r, |v| v["total_frames"] = 150.into()));
    assert_names(&e, "meta/info.json", "total_frames is 150, the data files hold 142 rows");
    let (_t, e) = broken("tiny_v21_a", |r| edit_info(r, |v| v["total_episodes"] = 5.into()));
    assert_names(&e, "meta/info.json", "total_episodes is 5");
    let (_t, e) = broken("tiny_v21_a", |r| {
        let p = r.join("meta/episodes.jsonl");
        let text = std::fs::read_to_string(&p).expect("read").replace("\"length\": 38", "\"length\": 37");
        std::fs::write(&p, text).expect("write");
    });
    assert_names(&e, "episode_000003.parquet", "index 141 is outside 0..141");
}

/// H.264 and HEVC videos (re-encoded from the fixture's AV1 by the `ffmpeg` program) decode to
/// nearly the same frames at the same timestamps.
#[test]
fn h264_and_hevc_videos_decode() {
    let original = LeRobotDataset::open(&fixture("tiny_v21_a")).expect("fixture");
    for (codec, encoder) in [("h264", "libx264"), ("hevc", "libx265")] {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path().join("ds");
        copy_dir(&fixture("tiny_v21_a"), &root);
        let videos = root.join("videos/chunk-000/observation.images.top");
        for ep in 0..4 {
            let f = videos.join(format!("episode_{ep:06}.mp4"));
            let tmp_out = videos.join("re.mp4");
            let status = std::process::Command::new("ffmpeg")
                .args(["-v", "error", "-y", "-i"])
                .arg(&f)
                .args(["-c:v", encoder, "-pix_fmt", "yuv420p", "-g", "2", "-crf", "18"])
                .args(if encoder == "libx265" { &["-x265-params", "log-level=error"][..] } else { &[][..] })
                .arg(&tmp_out)
                .status()
                .expect("the ffmpeg program runs");
            assert!(status.success(), "ffmpeg {encoder}");
            std::fs::rename(&tmp_out, &f).expect("mv");
        }
        edit_info(&root, |v| v["features"]["observation.images.top"]["info"]["video.codec"] = codec.into());
        let ds = LeRobotDataset::open(&root).expect("opens");
        for row in [0usize, 40, 141] {
            let a = &ds.sample(row, 1, true).unwrap_or_else(|e| panic!("{codec} row {row}: {e}")).images["observation.images.top"];
            let b = &original.sample(row, 1, true).expect("sample").images["observation.images.top"];
            let err = a.pixels.iter().zip(&b.pixels).map(|(x, y)| f64::from(x.abs_diff(*y))).sum::<f64>() / a.pixels.len() as f64;
            assert!(err < 3.0, "{codec} row {row}: mean difference {err} levels");
        }
        let mut r = mimic_data::video::VideoReader::open(&videos.join("episode_000001.mp4")).expect("open");
        assert_eq!(r.codec(), codec);
        assert_eq!(r.frames_at(&[0.3], 1e-4).expect("decode").len(), 1);
    }
}

/// `verify` collects every problem with its file instead of stopping at the first, and passes
/// the untouched fixtures.
#[test]
fn verify_reports_each_problem_with_its_file() {
    for name in ["tiny_v30_a", "tiny_v21_a"] {
        let r = mimic_data::verify::verify(&fixture(name), true);
        assert!(r.ok(), "{name}: {:?}", r.problems);
        assert_eq!((r.episodes, r.frames, r.decoded_frames), (4, 142, Some(142)), "{name}");
    }
    // Two damaged v2.1 videos (one cut before its index, one swapped for a shorter episode's):
    // two problems, each naming its file, the second its episode.
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path().join("ds");
    copy_dir(&fixture("tiny_v21_a"), &root);
    let v = root.join("videos/chunk-000/observation.images.top");
    truncate(&v.join("episode_000001.mp4"), 0.3);
    std::fs::copy(v.join("episode_000000.mp4"), v.join("episode_000003.mp4")).expect("cp");
    let r = mimic_data::verify::verify(&root, false);
    let files: Vec<String> = r.problems.iter().map(|p| p.path.file_name().expect("name").to_string_lossy().into_owned()).collect();
    assert!(files.contains(&"episode_000001.mp4".to_string()) && files.contains(&"episode_000003.mp4".to_string()), "{:?}", r.problems);
    let ep3 = r.problems.iter().find(|p| p.path.ends_with("episode_000003.mp4")).expect("episode 3's problem");
    assert!(ep3.message.contains("episode 3"), "{ep3}");
    assert_eq!(r.problems.len(), 2, "{:?}", r.problems);
}

// Hostile metadata of the kind a dataset downloaded from a hub can carry: sizes that would size
// a buffer of hundreds of gigabytes, and paths that lead out of the dataset folder.

#[test]
fn an_absurd_shape_is_refused_before_it_sizes_anything() {
    for name in ["tiny_v30_a", "tiny_v21_a"] {
        let (_t, e) = broken(name, |r| edit_info(r, |v| v["features"]["observation.state"]["shape"] = serde_json::json!([1_000_000_000])));
        assert_names(&e, "meta/info.json", "features.observation.state.shape");
        assert!(e.contains("1000000000") && e.contains("65536"), "{e}");
        // A product that overflows usize.
        let (_t, e) = broken(name, |r| {
            edit_info(r, |v| v["features"]["action"]["shape"] = serde_json::json!([u64::MAX / 2, 4, 4]))
        });
        assert_names(&e, "meta/info.json", "features.action.shape");
        let (_t, e) = broken(name, |r| edit_info(r, |v| v["features"]["observation.images.top"]["shape"] = serde_json::json!([100000, 64, 3])));
        assert_names(&e, "meta/info.json", "8192");
        let (_t, e) = broken(name, |r| edit_info(r, |v| v["features"]["action"]["shape"] = serde_json::json!([0])));
        assert_names(&e, "meta/info.json", "a dimension of 0");
    }
}

#[test]
fn a_width_under_the_bound_is_checked_against_the_parquet_column() {
    // 60000 values per row is allowed by info.json's bound; the column holds 14.
    let (_t, e) = broken("tiny_v30_a", |r| edit_info(r, |v| v["features"]["observation.state"]["shape"] = serde_json::json!([60000])));
    assert_names(&e, "file-000.parquet", "info.json says 60000");
}

#[test]
fn counts_past_the_bound_or_the_data_are_refused() {
    let (_t, e) = broken("tiny_v30_a", |r| edit_info(r, |v| v["total_frames"] = serde_json::json!(1u64 << 40)));
    assert_names(&e, "meta/info.json", "`total_frames`");
    // An episode table that claims more rows than the data files hold.
    let (_t, e) = broken("tiny_v21_a", |r| {
        let p = r.join("meta/episodes.jsonl");
        let text = std::fs::read_to_string(&p).expect("read");
        std::fs::write(&p, text.replacen("\"length\": 30", "\"length\": 5000000000", 1)).expect("write");
    });
    assert_names(&e, "episodes.jsonl", "5000000000");
    let (_t, e) = broken("tiny_v21_a", |r| {
        let p = r.join("meta/episodes.jsonl");
        let text = std::fs::read_to_string(&p).expect("read");
        std::fs::write(&p, text.replacen("\"length\": 30", "\"length\": 300000000", 1)).expect("write");
    });
    assert_names(&e, "episodes.jsonl", "the data files hold");
    let (_t, e) = broken("tiny_v21_a", |r| {
        let p = r.join("meta/episodes.jsonl");
        let text = std::fs::read_to_string(&p).expect("read");
        std::fs::write(&p, text.replacen("\"length\": 30", &format!("\"length\": {}", u64::MAX), 1)).expect("write");
    });
    assert_names(&e, "episodes.jsonl", "largest supported");
}

/// A dataset whose own data is gone, next to a folder `outside/` holding a good copy of it.
fn with_outside_copy(name: &str, damage: impl FnOnce(&Path, &Path)) -> (tempfile::TempDir, String) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let outside = tmp.path().join("outside");
    copy_dir(&fixture(name), &outside);
    let (t, e) = broken(name, |r| damage(r, &outside));
    drop(tmp);
    (t, e)
}

#[test]
fn templates_that_lead_out_of_the_dataset_are_refused() {
    for (name, key) in [("tiny_v30_a", "data_path"), ("tiny_v30_a", "video_path"), ("tiny_v21_a", "data_path"), ("tiny_v21_a", "video_path")] {
        let (_t, e) = broken(name, |r| {
            edit_info(r, |v| {
                let t = v[key].as_str().expect("template").to_string();
                v[key] = format!("../outside/{t}").into();
            })
        });
        assert_names(&e, "meta/info.json", &format!("`{key}`"));
        assert!(e.contains("not a path inside the dataset"), "{e}");
        let (_t, e) = broken(name, |r| {
            edit_info(r, |v| {
                let t = v[key].as_str().expect("template").to_string();
                v[key] = format!("/tmp/{t}").into();
            })
        });
        assert_names(&e, "meta/info.json", &format!("`{key}`"));
    }
    // A camera key is a folder name of the video paths.
    let (_t, e) = broken("tiny_v30_a", |r| {
        edit_info(r, |v| {
            let f = v["features"].as_object_mut().expect("features");
            let cam = f.remove("observation.images.top").expect("camera");
            f.insert("../../escape".into(), cam);
        })
    });
    assert_names(&e, "meta/info.json", "path separator");
}

#[test]
fn a_symbolic_link_out_of_the_dataset_is_refused() {
    for name in ["tiny_v30_a", "tiny_v21_a"] {
        let (_t, e) = with_outside_copy(name, |r, outside| {
            std::fs::remove_dir_all(r.join("data")).expect("rm data");
            std::os::unix::fs::symlink(outside.join("data"), r.join("data")).expect("symlink");
        });
        assert!(e.contains("symbolic link leads outside the dataset folder"), "{e}");
        assert!(e.contains(".parquet"), "the error names the file: {e}");
    }
    let (_t, e) = with_outside_copy("tiny_v30_a", |r, outside| {
        std::fs::remove_dir_all(r.join("videos")).expect("rm videos");
        std::os::unix::fs::symlink(outside.join("videos"), r.join("videos")).expect("symlink");
    });
    assert!(e.contains("symbolic link leads outside the dataset folder") && e.contains(".mp4"), "{e}");
}
