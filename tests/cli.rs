//! End-to-end tests of the `mimic` binary: the command list, config checking on every file in
//! `configs/`, the errors a user sees for bad configs, and `mimic doctor` (which needs
//! `scripts/bootstrap.sh` to have run, as `scripts/test.sh` does).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn mimic(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(args)
        .env_remove("MIMIC_THIRD_PARTY")
        .env_remove("MIMIC_LOG")
        .env_remove("MIMIC_KERNELS")
        .output()
        .expect("the mimic binary runs")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A progress line an evaluation or recording logs before it fails (see
/// `eval_sim_logs_progress_when_stderr_is_not_a_terminal`).
fn is_progress_line(line: &str) -> bool {
    (line.starts_with("evaluating ") || line.starts_with("recording ")) && line.contains(" episodes, ")
}

fn assert_clean_failure(out: &Output) -> String {
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "expected a failure, stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "a bad input must not panic: {stderr}");
    let rest: String = stderr.lines().skip_while(|l| is_progress_line(l)).collect::<Vec<_>>().join("\n");
    assert!(rest.starts_with("error: "), "errors go to stderr as `error: ...` (after any progress lines): {stderr}");
    stderr
}

#[test]
fn help_lists_the_commands() {
    let out = mimic(&["--help"]);
    assert!(out.status.success());
    let help = text(&out.stdout);
    for cmd in ["doctor", "config"] {
        assert!(help.contains(cmd), "--help lists `{cmd}`: {help}");
    }
    let out = mimic(&["no-such-command"]);
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("no-such-command"));
}

/// A benchmark's report names the glibc tunables it ran under (malloc's settings change the
/// figures), and null without any.
#[test]
fn benchmarks_report_the_glibc_tunables_they_ran_under() {
    let seen = |tunables: Option<&str>| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_mimic"));
        cmd.args(["--threads", "1", "bench", "bc", "--hidden", "16", "--batch", "4", "--steps", "3", "--calls", "1", "--json"]).env_remove("GLIBC_TUNABLES");
        if let Some(t) = tunables {
            cmd.env("GLIBC_TUNABLES", t);
        }
        let out = cmd.output().expect("the mimic binary runs");
        assert!(out.status.success(), "{}", text(&out.stderr));
        let r: serde_json::Value = serde_json::from_str(text(&out.stdout).trim()).expect("JSON");
        assert_eq!(r["hidden"], serde_json::json!([16]), "{r}");
        r["glibc_tunables"].clone()
    };
    assert_eq!(seen(None), serde_json::Value::Null);
    assert_eq!(seen(Some("glibc.malloc.hugetlb=0")), serde_json::json!("glibc.malloc.hugetlb=0"));
}

#[test]
fn version_names_the_commit_it_was_built_from() {
    let out = mimic(&["--version"]);
    assert!(out.status.success());
    let version = text(&out.stdout);
    let head = Command::new("git").arg("-C").arg(repo_root()).args(["rev-parse", "--short", "HEAD"]).output();
    match head {
        // In a checkout the build names HEAD (cargo runs the build script again after a commit).
        Ok(h) if h.status.success() => {
            let head = text(&h.stdout).trim().to_string();
            assert!(version.starts_with(&format!("mimic {} (commit {head}", env!("CARGO_PKG_VERSION"))), "{version}");
        }
        // Outside one (an unpacked archive) it names only the version.
        _ => assert_eq!(version.trim(), format!("mimic {}", env!("CARGO_PKG_VERSION"))),
    }
}

#[test]
fn every_config_in_configs_is_valid_and_resolves_stably() {
    let dir = repo_root().join("configs");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("configs/ exists")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "configs/ holds at least one config");
    let tmp = tempfile::tempdir().expect("tempdir");
    for file in files {
        let f = file.to_str().expect("utf-8 path");
        let out = mimic(&["config", "check", f]);
        assert!(out.status.success(), "{f}: {}", text(&out.stderr));
        let resolved = text(&out.stdout);
        resolved.parse::<toml::Table>().expect("the resolved config is TOML");
        // The resolved config is itself a valid config that resolves to the same text.
        let again = tmp.path().join(file.file_name().expect("file name"));
        std::fs::write(&again, &resolved).expect("write");
        let out2 = mimic(&["config", "check", again.to_str().expect("utf-8")]);
        assert!(out2.status.success(), "{}", text(&out2.stderr));
        assert_eq!(text(&out2.stdout), resolved, "{f}: resolving is idempotent");
    }
}

fn write_config(dir: &Path, name: &str, body: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, body).expect("write config");
    p.to_str().expect("utf-8").to_string()
}

const GOOD: &str = "[run]\nname = \"x\"\n[dataset]\npath = \"d\"\n[policy]\ntype = \"bc\"\n";

#[test]
fn a_misspelled_key_is_rejected_naming_the_file_and_key() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let f = write_config(tmp.path(), "typo.toml", &format!("{GOOD}[train]\nbatch_szie = 8\n"));
    let stderr = assert_clean_failure(&mimic(&["config", "check", &f]));
    assert!(stderr.contains(&f), "names the file: {stderr}");
    assert!(stderr.contains("train.batch_szie"), "names the key path: {stderr}");
    assert!(stderr.contains("unknown key"), "says why: {stderr}");
}

#[test]
fn wrong_types_invalid_values_and_bad_overrides_fail_cleanly() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let f = write_config(tmp.path(), "types.toml", &format!("{GOOD}[train]\nsteps = \"lots\"\n"));
    let stderr = assert_clean_failure(&mimic(&["config", "check", &f]));
    assert!(stderr.contains("train.steps") && stderr.contains(&f), "{stderr}");

    let f = write_config(tmp.path(), "good.toml", GOOD);
    let stderr = assert_clean_failure(&mimic(&["config", "check", &f, "--set", "train.steps=-4"]));
    assert!(stderr.contains("--set train.steps=-4") && stderr.contains("greater than 0"), "{stderr}");

    let stderr = assert_clean_failure(&mimic(&["config", "check", &f, "--set", "nonsense"]));
    assert!(stderr.contains("--set nonsense"), "{stderr}");

    let f = write_config(tmp.path(), "syntax.toml", "[run\n");
    let stderr = assert_clean_failure(&mimic(&["config", "check", &f]));
    assert!(stderr.contains(&f) && stderr.contains("not valid TOML"), "{stderr}");

    let missing = tmp.path().join("absent.toml");
    let stderr = assert_clean_failure(&mimic(&["config", "check", missing.to_str().expect("utf-8")]));
    assert!(stderr.contains("absent.toml") && stderr.contains("cannot read"), "{stderr}");
}

#[test]
fn overrides_show_in_the_resolved_config() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let f = write_config(tmp.path(), "o.toml", GOOD);
    let out = mimic(&[
        "config", "check", &f, "--set", "train.steps=321", "--set", "dataset.image_size=[48, 64]",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let t: toml::Table = text(&out.stdout).parse().expect("TOML");
    assert_eq!(t["train"]["steps"].as_integer(), Some(321));
    let size: Vec<i64> = t["dataset"]["image_size"]
        .as_array()
        .expect("array")
        .iter()
        .map(|v| v.as_integer().expect("int"))
        .collect();
    assert_eq!(size, vec![48, 64]);
    // Defaults are written out in full.
    assert_eq!(t["train"]["optimizer"]["type"].as_str(), Some("adamw"));
    assert_eq!(t["run"]["device"].as_str(), Some("cpu"));
}

#[test]
fn doctor_passes_after_bootstrap() {
    let out = mimic(&["doctor", "--json"]);
    let stdout = text(&out.stdout);
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).expect("doctor --json prints JSON");
    let checks = report["checks"].as_array().expect("checks");
    let names: Vec<&str> = checks.iter().map(|c| c["name"].as_str().expect("name")).collect();
    assert_eq!(names, ["mujoco", "aloha-assets", "scene", "render", "ffmpeg", "lasa", "mpi", "kernels", "devices"]);
    for c in checks {
        assert_eq!(c["ok"], true, "doctor check failed (run scripts/bootstrap.sh first): {c}");
    }
    assert!(out.status.success(), "doctor exits 0 when every check passes");
    assert!(checks[0]["detail"].as_str().expect("detail").contains("3.17.0"));
    let mpi = checks[6]["detail"].as_str().expect("detail");
    assert!(mpi.contains("Open MPI") && mpi.contains("one process (not started by mpirun/srun)"), "{mpi}");
    assert_eq!(report["kernels"], "fast", "mimic's own kernels by default");
    // The default build opens the CPU and says why it cannot open the GPU backends.
    let devices = report["devices"].as_array().expect("devices");
    assert_eq!(devices[0], serde_json::json!({"device": "cpu", "ok": true}));
    assert!(devices[1..].iter().all(|d| d["ok"] == false && d["why"].as_str().is_some_and(|w| w.contains("built without"))), "{devices:?}");
}

#[test]
fn doctor_reports_missing_assets_with_a_fix_and_fails() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["doctor"])
        .env("MIMIC_THIRD_PARTY", tmp.path())
        .output()
        .expect("runs");
    assert!(!out.status.success(), "doctor fails without assets");
    let stdout = text(&out.stdout);
    assert!(stdout.contains("FAIL aloha-assets"), "{stdout}");
    assert!(stdout.contains("FAIL lasa"), "{stdout}");
    assert!(stdout.contains("fix: run scripts/bootstrap.sh"), "{stdout}");
    assert!(!text(&out.stderr).contains("panicked"), "{}", text(&out.stderr));
}

fn fixture(name: &str) -> PathBuf {
    repo_root().join("tests/fixtures/lerobot").join(name)
}

#[test]
fn dataset_sample_prints_what_lerobot_returned() {
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("tiny_v30_a.expected.json")).expect("expected")).expect("json");
    let s = &expected["samples"][4];
    let idx = s["index"].as_u64().expect("index").to_string();
    let dir = fixture("tiny_v30_a");
    let out = mimic(&[
        "dataset", "sample", dir.to_str().expect("utf-8"), "--index", &idx, "--chunk", "10", "--pixel", "88,10", "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let got: serde_json::Value = serde_json::from_str(text(&out.stdout).trim()).expect("JSON");
    for key in ["index", "episode_index", "frame_index", "task", "action_is_pad"] {
        assert_eq!(got[key], s[key], "{key}");
    }
    assert_eq!(got["action"].as_array().expect("chunk").len(), 10);
    let a = got["observation.state"].as_array().expect("state");
    let b = s["observation.state"].as_array().expect("state");
    for (x, y) in a.iter().zip(b) {
        assert!((x.as_f64().expect("f") - y.as_f64().expect("f")).abs() < 1e-6);
    }
    assert_eq!(got["observation.images.top.shape_chw"], s["image_shape_chw"]);
    let px = &got["observation.images.top.pixels"]["88,10"];
    for (x, y) in px.as_array().expect("px").iter().zip(s["image_pixels"]["88,10"].as_array().expect("px")) {
        assert!((x.as_f64().expect("f") - y.as_f64().expect("f")).abs() <= 0.03);
    }
}

#[test]
fn dataset_info_and_bad_datasets() {
    let dir = fixture("tiny_v21_a");
    let out = mimic(&["dataset", "info", dir.to_str().expect("utf-8"), "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let info: serde_json::Value = serde_json::from_str(text(&out.stdout).trim()).expect("JSON");
    assert_eq!(info["codebase_version"], "v2.1");
    assert_eq!(info["episodes"], 4);
    assert_eq!(info["frames"], 142);
    assert_eq!(info["cameras"][0]["codec"], "av1");
    assert_eq!(info["tasks"].as_array().expect("tasks").len(), 2);

    let tmp = tempfile::tempdir().expect("tempdir");
    let stderr = assert_clean_failure(&mimic(&["dataset", "info", tmp.path().to_str().expect("utf-8")]));
    assert!(stderr.contains("meta/info.json") && stderr.contains("missing"), "{stderr}");
    let stderr = assert_clean_failure(&mimic(&["dataset", "sample", dir.to_str().expect("utf-8"), "--index", "999", "--json"]));
    assert!(stderr.contains("index 999 is past the last frame"), "{stderr}");
}

#[test]
fn dataset_convert_writes_v30_and_refuses_to_overwrite() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dst = tmp.path().join("out");
    let src = fixture("tiny_v21_a");
    let args = ["dataset", "convert", src.to_str().expect("utf-8"), dst.to_str().expect("utf-8")];
    let out = mimic(&args);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let info = std::fs::read_to_string(dst.join("meta/info.json")).expect("info.json written");
    assert!(info.contains("\"v3.0\""));
    let stderr = assert_clean_failure(&mimic(&args));
    assert!(stderr.contains("refusing to overwrite"), "{stderr}");
    assert_eq!(std::fs::read_to_string(dst.join("meta/info.json")).expect("kept"), info, "nothing was lost");
}

#[test]
fn recorded_episodes_replay_to_the_same_states() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("demo");
    let run = mimic(&[
        "record", "--task", "transfer_cube", "--episodes", "2", "--seed", "7", "--no-images", "--out", out.to_str().expect("utf-8"),
    ]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    assert!(text(&run.stderr).contains("expert success: 2/2"), "{}", text(&run.stderr));
    let ds = mimic_data::LeRobotDataset::open(&out).expect("our reader reads the recording");
    assert_eq!(ds.episodes().len(), 2);
    assert_eq!(ds.len(), 800);
    assert!(ds.info().feature("observation.environment_state").is_some());
    let task = mimic_sim::aloha::AlohaTask::TransferCube;
    let mut env = mimic_sim::aloha::AlohaEnv::new(task, &[], 64, 48).expect("env");
    for (ep, seed) in [(0usize, 7u64), (1, 8)] {
        let e = &ds.episodes()[ep];
        let mut obs = env.reset(seed).expect("reset");
        for row in e.from..e.to {
            let state = ds.frames().vector("observation.state", row).expect("state");
            assert_eq!(obs.state.as_slice(), state, "episode {ep} row {row}: the replay diverged");
            let action = ds.frames().vector("action", row).expect("action").to_vec();
            obs = env.step(&action).expect("step").obs;
        }
    }
    // The recording's task and done flags.
    assert_eq!(ds.tasks(), &[task.instruction().to_string()]);
    assert_eq!(ds.frames().vector("next.done", 399), Some(&[1.0f32][..]));
    assert_eq!(ds.frames().vector("next.done", 398), Some(&[0.0f32][..]));
}

/// DART: the executed actions are perturbed, the recorded ones are the expert's clean plan; the
/// states show the perturbations, the same for the same seed.
#[test]
fn record_with_noise_keeps_the_clean_actions_and_perturbed_states() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let rec = |name: &str, extra: &[&str]| {
        let out = tmp.path().join(name);
        let run = mimic(&[&["record", "--task", "transfer_cube", "--episodes", "1", "--seed", "7", "--no-images", "--out", out.to_str().expect("utf-8")][..], extra].concat());
        assert!(run.status.success(), "{}", text(&run.stderr));
        mimic_data::LeRobotDataset::open(&out).expect("reads")
    };
    let (clean, noisy, again) = (rec("clean", &[]), rec("noisy", &["--noise", "0.02", "--keep-failed"]), rec("again", &["--noise", "0.02", "--keep-failed"]));
    let col = |ds: &mimic_data::LeRobotDataset, key: &str| (0..ds.len()).map(|r| ds.frames().vector(key, r).expect("row").to_vec()).collect::<Vec<_>>();
    let task = mimic_sim::aloha::AlohaTask::TransferCube;
    let plan = mimic_sim::expert::scripted_actions(task, &task.sample_objects(7)).expect("plan");
    assert_eq!(col(&noisy, "action"), plan, "the recorded actions are the expert's clean ones");
    assert_eq!(col(&clean, "action"), plan);
    let (sc, sn) = (col(&clean, "observation.state"), col(&noisy, "observation.state"));
    assert_eq!(sc[0], sn[0], "the same start");
    let worst = sc.iter().zip(&sn).flat_map(|(a, b)| a.iter().zip(b).enumerate().filter(|(j, _)| *j != 6 && *j != 13).map(|(_, (x, y))| (x - y).abs())).fold(0.0f32, f32::max);
    assert!(worst > 0.01, "the noise moved the arms (largest state difference {worst})");
    assert_eq!(col(&again, "observation.state"), sn, "the noise is drawn from the episode's seed");
    let stderr = assert_clean_failure(&mimic(&["record", "--task", "transfer_cube", "--episodes", "1", "--no-images", "--noise=-1", "--out", tmp.path().join("bad").to_str().expect("utf-8")]));
    assert!(stderr.contains("--noise -1") && !tmp.path().join("bad").exists(), "{stderr}");
}

/// `mimic bench ibc` times real InfoNCE steps: a barely trained energy model scores the
/// demonstrated action about as likely as each of its 64 counter-examples, a loss near ln 65.
#[test]
fn bench_ibc_times_infonce_steps_and_both_inferences() {
    let out = mimic(&["--threads", "1", "bench", "ibc", "--steps", "2", "--calls", "1", "--counter-examples", "64", "--batch", "8", "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let r: serde_json::Value = serde_json::from_str(text(&out.stdout).trim()).expect("JSON");
    let loss = r["final_loss"].as_f64().expect("loss");
    assert!((loss - 65f64.ln()).abs() < 0.5, "InfoNCE over 65 candidates: {r}");
    for key in ["steps_per_s", "dfo_median_ms", "langevin_median_ms"] {
        assert!(r[key].as_f64().is_some_and(|v| v.is_finite() && v > 0.0), "{key}: {r}");
    }
}

/// `mimic bench conv` times each of ResNet18's stages both ways and says where Winograd's
/// algorithm does not apply (a 2x2 map at 64x64 is one tile); a bad size is a clear error.
#[test]
fn bench_conv_times_both_paths_per_stage() {
    let out = mimic(&["--threads", "1", "bench", "conv", "--size", "64x64", "--batch", "2", "--rounds", "1"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    let stages: Vec<&str> = stdout.lines().filter(|l| l.starts_with("stage ")).collect();
    assert_eq!(stages.len(), 4, "{stdout}");
    assert!(stages[0].starts_with("stage 1 (64 channels, 16x16):") && !stages[0].contains("too few tiles"), "{stdout}");
    assert!(stages[3].starts_with("stage 4 (512 channels, 2x2):") && stages[3].matches("direct: too few tiles").count() == 3, "{stdout}");
    assert!(stdout.lines().any(|l| l.starts_with("one convolution per stage: 1 image forward")), "{stdout}");
    let out = mimic(&["bench", "conv", "--size", "64"]);
    assert!(!out.status.success() && text(&out.stderr).contains("--size takes HxW"), "{}", text(&out.stderr));
}

/// `--video` with two worker processes writes the video one worker writes: the first episodes'
/// frames come back from whichever process ran them.
#[test]
fn eval_sim_video_is_the_same_with_two_worker_processes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = |workers: &str| {
        let video = tmp.path().join(format!("eval_{workers}.mp4"));
        let out = mimic(&[
            "eval", "sim", "--task", "transfer_cube", "--episodes", "3", "--max-steps", "5", "--policy", "scripted", "--video", video.to_str().expect("utf-8"),
            "--video-episodes", "2", "--width", "64", "--height", "48", "--render-quality", "fast", "--workers", workers, "--json",
        ]);
        let stderr = text(&out.stderr);
        assert!(out.status.success(), "{stderr}");
        assert!(stderr.contains("(2 episodes)"), "two episodes in the video: {stderr}");
        let rep: serde_json::Value = serde_json::from_str(text(&out.stdout).trim()).expect("report");
        (rep["per_episode"].clone(), std::fs::read(&video).expect("the video is written"))
    };
    let (one, two) = (run("1"), run("2"));
    assert_eq!(one.0.as_array().map(Vec::len), Some(3));
    assert_eq!(one.0, two.0, "the same episodes");
    assert!(!one.1.is_empty() && one.1 == two.1, "the same video bytes ({} and {} bytes)", one.1.len(), two.1.len());
}

/// `record --workers 2` simulates and renders in two processes and writes the dataset one worker
/// writes, byte for byte.
#[test]
fn record_with_two_worker_processes_writes_the_same_dataset() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let record = |name: &str, workers: &str, frames: &str| {
        let out = tmp.path().join(name);
        let rec = mimic(&[
            "record", "--task", "transfer_cube", "--episodes", "3", "--seed", "11", "--width", "64", "--height", "48", "--render-quality", "fast", "--workers",
            workers, "--frames", frames, "--out", out.to_str().expect("utf-8"),
        ]);
        assert!(rec.status.success(), "{}", text(&rec.stderr));
        out
    };
    let (one, two) = (record("one", "1", "video"), record("two", "2", "video"));
    let files = |root: &Path| {
        let mut found = Vec::new();
        let mut dirs = vec![root.to_path_buf()];
        while let Some(d) = dirs.pop() {
            for e in std::fs::read_dir(&d).expect("read_dir") {
                let p = e.expect("entry").path();
                if p.is_dir() {
                    dirs.push(p);
                } else {
                    found.push((p.strip_prefix(root).expect("inside").to_path_buf(), std::fs::read(&p).expect("read")));
                }
            }
        }
        found.sort();
        found
    };
    let (a, b) = (files(&one), files(&two));
    assert!(a.iter().any(|(p, _)| p.extension().is_some_and(|x| x == "mp4")), "the recording has videos: {:?}", a.iter().map(|f| &f.0).collect::<Vec<_>>());
    assert_eq!(a.iter().map(|f| &f.0).collect::<Vec<_>>(), b.iter().map(|f| &f.0).collect::<Vec<_>>());
    for ((p, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{} differs between one and two workers", p.display());
    }
    assert_eq!(mimic_data::LeRobotDataset::open(&two).expect("readable").episodes().len(), 3);
    // `--frames png`: the same episodes with the camera as PNG images in the parquet files (no
    // video file), the frames those the video holds up to its lossy coding.
    let png = record("png", "2", "png");
    assert!(!png.join("videos").exists(), "PNG frames write no videos");
    let (v, p) = (mimic_data::LeRobotDataset::open(&one).expect("video"), mimic_data::LeRobotDataset::open(&png).expect("png"));
    let cam = "observation.images.top";
    assert_eq!(p.info().feature(cam).expect("camera").dtype, mimic_data::Dtype::Image);
    assert_eq!(v.frames().vector("action", 250), p.frames().vector("action", 250));
    assert_eq!(v.len(), p.len());
    let rows: Vec<usize> = (0..v.len()).step_by(97).collect();
    for (a, b) in v.decode_frames(cam, &rows).expect("decode").iter().zip(p.decode_frames(cam, &rows).expect("decode")) {
        let diff = a.pixels.iter().zip(&b.pixels).map(|(x, y)| f64::from(x.abs_diff(*y))).sum::<f64>() / a.pixels.len() as f64;
        assert!(diff < 6.0, "the PNG frame differs from the video's by {diff} levels on average");
    }
}

/// With stderr not a terminal (here a pipe), where the progress bar hides itself, an evaluation
/// logs a line at every tenth of its episodes.
#[test]
fn eval_sim_logs_progress_when_stderr_is_not_a_terminal() {
    let out = mimic(&["eval", "sim", "--task", "particle", "--dims", "2", "--episodes", "20", "--policy", "scripted", "--workers", "2"]);
    let stderr = text(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("evaluating particle_2d: ")).collect();
    assert_eq!(lines.len(), 10, "one line per tenth: {stderr}");
    for (i, line) in lines.iter().enumerate() {
        assert!(line.starts_with(&format!("evaluating particle_2d: {}/20 episodes, ", 2 * (i + 1))), "in order: {stderr}");
    }
}

#[test]
fn eval_sim_reports_scripted_success() {
    let out = mimic(&["eval", "sim", "--task", "transfer_cube", "--episodes", "2", "--policy", "scripted", "--workers", "2", "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let r: serde_json::Value = serde_json::from_str(text(&out.stdout).trim()).expect("JSON report");
    assert_eq!(r["episodes"], 2);
    assert_eq!(r["success_rate"], 1.0);
    let ci = r["success_ci95"].as_array().expect("ci");
    assert!(ci[0].as_f64().expect("lo") > 0.3 && ci[1].as_f64().expect("hi") == 1.0, "{ci:?}");
    let seeds: Vec<u64> = r["per_episode"].as_array().expect("eps").iter().map(|e| e["seed"].as_u64().expect("seed")).collect();
    assert!(seeds.iter().all(|&s| s >= mimic_sim::eval::EVAL_SEED_OFFSET), "evaluation seeds are disjoint from recording seeds");
    let stderr = assert_clean_failure(&mimic(&["eval", "sim", "--task", "stacking", "--policy", "scripted"]));
    assert!(stderr.contains("unknown task `stacking`"), "{stderr}");
}

#[test]
fn serve_answers_json_lines_and_survives_bad_requests() {
    use std::io::Write;
    let mut child = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["serve", "--task", "transfer_cube", "--policy", "scripted"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawns");
    let task = mimic_sim::aloha::AlohaTask::TransferCube;
    let mut env = mimic_sim::aloha::AlohaEnv::new(task, &[], 64, 48).expect("env");
    let obs = env.reset(3).expect("reset");
    let act = serde_json::json!({ "type": "act", "agent_pos": obs.state, "environment_state": obs.environment_state });
    {
        let stdin = child.stdin.as_mut().expect("stdin");
        writeln!(stdin, "{{\"type\": \"reset\"}}").expect("write");
        writeln!(stdin, "not json").expect("write");
        writeln!(stdin, "{{\"type\": \"act\", \"agent_pos\": [1, 2]}}").expect("write");
        writeln!(stdin, "{act}").expect("write");
    }
    drop(child.stdin.take());
    let out = child.wait_with_output().expect("exits");
    assert!(out.status.success(), "{}", text(&out.stderr));
    let lines: Vec<serde_json::Value> =
        text(&out.stdout).lines().map(|l| serde_json::from_str(l).expect("a JSON line")).collect();
    assert_eq!(lines.len(), 4);
    assert_eq!(lines[0]["ok"], true);
    assert!(lines[1]["error"].as_str().expect("error").contains("not JSON"));
    assert!(lines[2]["error"].as_str().expect("error").contains("has 2 values"));
    let action: Vec<f32> = lines[3]["action"].as_array().expect("action").iter().map(|v| v.as_f64().expect("f") as f32).collect();
    // The expert's first action is the start pose it plans from.
    let expected = mimic_sim::expert::scripted_actions(task, &task.sample_objects(3)).expect("plan");
    assert_eq!(action.len(), 14);
    for (a, b) in action.iter().zip(&expected[0]) {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }
}

#[test]
fn train_a_promp_checkpoint_and_evaluate_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("demos");
    let run = mimic(&["record", "--task", "transfer_cube", "--episodes", "8", "--no-images", "--out", data.to_str().expect("utf-8")]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    let cfg = write_config(
        tmp.path(),
        "promp.toml",
        &format!(
            "[run]\nname = \"p\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{}\"\nheld_out_episodes = [7]\n[policy]\ntype = \"promp\"\nn_basis = 20\n",
            tmp.path().join("runs").display(),
            data.display()
        ),
    );
    let out = mimic(&["train", &cfg]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let ckpt = tmp.path().join("runs/p");
    for f in ["config.toml", "model.json", "metrics.json"] {
        assert!(ckpt.join(f).is_file(), "{f} written");
    }
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ckpt.join("metrics.json")).expect("metrics")).expect("JSON");
    assert_eq!(metrics["held_out_episodes"], serde_json::json!([7]));
    let held = metrics["held_out_action_rmse"].as_f64().expect("rmse");
    assert!(held < 0.1, "held-out action RMSE {held}");
    // Training again into the same run folder is refused, and the checkpoint is kept.
    let stderr = assert_clean_failure(&mimic(&["train", &cfg]));
    assert!(stderr.contains("not empty"), "{stderr}");
    assert!(ckpt.join("model.json").is_file());
    let ev = mimic(&["eval", "sim", "--task", "transfer_cube", "--episodes", "3", "--checkpoint", ckpt.to_str().expect("utf-8"), "--json"]);
    assert!(ev.status.success(), "{}", text(&ev.stderr));
    let r: serde_json::Value = serde_json::from_str(text(&ev.stdout).trim()).expect("report");
    assert_eq!(r["episodes"], 3);
    assert_eq!(r["errors"], 0);
    assert!(r["policy"].as_str().expect("name").starts_with("promp"));
    assert!(r["per_episode"].as_array().expect("episodes").iter().all(|e| e.get("mode").is_none()), "one ProMP chooses no component: {r}");
    // A mixture names the component each episode's plan came from.
    let mix = mimic(&["train", &cfg, "--set", "run.name=p2", "--set", "policy.components=2"]);
    assert!(mix.status.success(), "{}", text(&mix.stderr));
    let ev = mimic(&["eval", "sim", "--task", "transfer_cube", "--episodes", "2", "--max-steps", "5", "--checkpoint", tmp.path().join("runs/p2").to_str().expect("utf-8"), "--json"]);
    assert!(ev.status.success(), "{}", text(&ev.stderr));
    let m: serde_json::Value = serde_json::from_str(text(&ev.stdout).trim()).expect("report");
    assert!(m["policy"].as_str().expect("name").contains("2 components"), "{m}");
    assert!(m["per_episode"].as_array().expect("episodes").iter().all(|e| e["mode"].as_u64().is_some_and(|k| k < 2)), "{m}");
    // The ProMP's feedback controller acts on the same checkpoint; a mixture or a bad value is
    // refused by name.
    let p = ckpt.to_str().expect("utf-8");
    let fb = mimic(&["eval", "sim", "--task", "transfer_cube", "--episodes", "2", "--max-steps", "30", "--checkpoint", p, "--json", "--set", "policy.control=stochastic_feedback", "--set", "policy.feedback_horizon=5"]);
    assert!(fb.status.success(), "{}", text(&fb.stderr));
    let f: serde_json::Value = serde_json::from_str(text(&fb.stdout).trim()).expect("report");
    assert!(f["policy"].as_str().expect("name").contains("stochastic feedback on 12 joints"), "{f}");
    assert_eq!(f["errors"], 0, "{f}");
    let stderr = assert_clean_failure(&mimic(&["eval", "sim", "--task", "transfer_cube", "--episodes", "1", "--checkpoint", p, "--set", "policy.control=pid"]));
    assert!(stderr.contains("policy.control") && stderr.contains("stochastic_feedback"), "{stderr}");
    let stderr = assert_clean_failure(&mimic(&["eval", "sim", "--task", "transfer_cube", "--episodes", "1", "--checkpoint", tmp.path().join("runs/p2").to_str().expect("utf-8"), "--set", "policy.control=stochastic_feedback"]));
    assert!(stderr.contains("components = 1"), "{stderr}");
    // A closed-form fit has nothing to resume.
    let stderr = assert_clean_failure(&mimic(&["train", &cfg, "--resume", ckpt.to_str().expect("utf-8")]));
    assert!(stderr.contains("--resume applies to the neural policies"), "{stderr}");
}

#[test]
fn train_bc_and_ibc_on_particle_demos_then_evaluate_offline_and_in_closed_loop() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("particle");
    let d = data.to_str().expect("utf-8");
    let rec = mimic(&["record", "--task", "particle", "--dims", "2", "--episodes", "20", "--out", d]);
    assert!(rec.status.success(), "{}", text(&rec.stderr));
    let runs = tmp.path().join("runs");
    for (name, policy) in [
        ("bc", "type = \"bc\"\nhidden = [32]"),
        ("mdn", "type = \"bc\"\nhidden = [32]\nhead = \"mixture\"\nchunk_size = 3"),
        ("ibc", "type = \"ibc\"\nwidth = 32\ncounter_examples = 16\ndfo_samples = 64"),
    ] {
        let cfg = write_config(
            tmp.path(),
            &format!("{name}.toml"),
            &format!(
                "[run]\nname = \"{name}\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{d}\"\nheld_out_episodes = [18, 19]\n[policy]\n{policy}\n[train]\nsteps = 6\nbatch_size = 16\nlog_every = 2\ncheckpoint_every = 3\neval_every = 3\n",
                runs.display()
            ),
        );
        let out = mimic(&["train", &cfg]);
        assert!(out.status.success(), "{name}: {}", text(&out.stderr));
        let run = runs.join(name);
        for f in ["config.toml", "stats.json", "policy.json", "metrics.jsonl", "loss.svg", "train_summary.json", "best/model.safetensors", "checkpoints/step_00000006/optimizer.bin"] {
            assert!(run.join(f).is_file(), "{name}: {f} written");
        }
        let rows = std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics");
        assert_eq!(rows.lines().filter(|l| l.contains("\"loss\"")).count(), 3, "{name}: a row every 2 steps: {rows}");
        assert!(rows.contains("held_out_loss"), "{name}: {rows}");
        let r = run.to_str().expect("utf-8");
        let ev = mimic(&["eval", "sim", "--task", "particle", "--dims", "2", "--episodes", "1", "--checkpoint", r, "--json"]);
        assert!(ev.status.success(), "{name}: {}", text(&ev.stderr));
        let rep: serde_json::Value = serde_json::from_str(text(&ev.stdout).trim()).expect("report");
        assert_eq!((rep["episodes"].as_u64(), rep["errors"].as_u64()), (Some(1), Some(0)), "{name}: {rep}");
        let off = mimic(&["eval", "offline", "--checkpoint", r, "--json"]);
        assert!(off.status.success(), "{name}: {}", text(&off.stderr));
        let rep: serde_json::Value = serde_json::from_str(text(&off.stdout).trim()).expect("report");
        assert_eq!(rep["held_out_episodes"], serde_json::json!([18, 19]));
        assert_eq!(rep["per_joint_mse"].as_array().map(Vec::len), Some(2));
        assert_eq!(rep["mse_by_horizon"].as_array().map(Vec::len), Some(if name == "mdn" { 3 } else { 1 }));
        assert!(run.join("offline_eval.svg").is_file());
        // `--set policy.*` changes how a trained policy acts, not what it learned.
        if name == "ibc" {
            let few = mimic(&["eval", "offline", "--checkpoint", r, "--json", "--set", "policy.dfo_samples=4", "--set", "policy.dfo_iterations=1"]);
            assert!(few.status.success(), "{}", text(&few.stderr));
            let few: serde_json::Value = serde_json::from_str(text(&few.stdout).trim()).expect("report");
            assert_ne!(few["per_joint_mse"], rep["per_joint_mse"], "4 samples and 1 iteration act differently from 64 and 3");
        }
        if name == "mdn" {
            let ev = mimic(&["eval", "sim", "--task", "particle", "--dims", "2", "--episodes", "1", "--checkpoint", r, "--json", "--set", "policy.n_action_steps=1"]);
            assert!(ev.status.success(), "{}", text(&ev.stderr));
            let stderr = assert_clean_failure(&mimic(&["eval", "sim", "--task", "particle", "--dims", "2", "--episodes", "1", "--checkpoint", r, "--set", "policy.n_action_steps=4"]));
            assert!(stderr.contains("policy.n_action_steps") && stderr.contains("--set"), "{stderr}");
        }
        let stderr = assert_clean_failure(&mimic(&["eval", "offline", "--checkpoint", r, "--set", "train.steps=3"]));
        assert!(stderr.contains("policy.*"), "{stderr}");
        // The run folder is not overwritten; a finished run resumes to no further steps.
        let stderr = assert_clean_failure(&mimic(&["train", &cfg]));
        assert!(stderr.contains("not empty"), "{stderr}");
        let again = mimic(&["train", &cfg, "--resume", r]);
        assert!(again.status.success(), "{name}: {}", text(&again.stderr));
        assert_eq!(std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics"), rows, "{name}: nothing re-run");
    }
    // A wrong dimension is a clean error, not a panic.
    let stderr = assert_clean_failure(&mimic(&["eval", "sim", "--task", "particle", "--dims", "3", "--episodes", "1", "--checkpoint", runs.join("bc").to_str().expect("utf-8")]));
    assert!(stderr.contains("state") || stderr.contains("values"), "{stderr}");
}

#[test]
fn train_act_and_image_bc_from_recorded_camera_demos_and_evaluate_them() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("tc");
    let d = data.to_str().expect("utf-8");
    let bad = mimic(&["record", "--task", "transfer_cube", "--episodes", "1", "--render-quality", "shiny", "--out", d]);
    assert!(!bad.status.success() && text(&bad.stderr).contains("unknown --render-quality `shiny`"), "{}", text(&bad.stderr));
    assert!(!data.exists(), "nothing is written on a bad argument");
    let rec = mimic(&[
        "record", "--task", "transfer_cube", "--episodes", "2", "--width", "64", "--height", "48", "--render-quality", "fast", "--out", d,
    ]);
    assert!(rec.status.success(), "{}", text(&rec.stderr));
    let runs = tmp.path().join("runs");
    let cfg = write_config(
        tmp.path(),
        "act.toml",
        &format!(
            "[run]\nname = \"act\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{d}\"\nheld_out_episodes = [1]\n[policy]\ntype = \"act\"\nchunk_size = 8\nn_action_steps = 4\nbackbone = \"small\"\ndim_model = 32\nn_heads = 4\ndim_feedforward = 64\nn_encoder_layers = 1\nn_vae_encoder_layers = 1\nlatent_dim = 4\n[train]\nsteps = 3\nbatch_size = 4\nlog_every = 1\ncheckpoint_every = 3\neval_every = 3\n[[train.lr_groups]]\npath_contains = \"backbone\"\nlr = 1e-5\n",
            runs.display()
        ),
    );
    let out = mimic(&["train", &cfg]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let run = runs.join("act");
    let rows = std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics");
    assert!(rows.contains("\"kld\"") && rows.contains("\"l1\""), "ACT logs its loss parts: {rows}");
    let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("policy.json")).expect("meta")).expect("JSON");
    assert_eq!(meta["features"]["cameras"], serde_json::json!(["observation.images.top"]));
    assert_eq!(meta["features"]["image_size"], serde_json::json!([48, 64]));
    // Random shifts of the camera images: the same seed trains on other pixels (another first
    // loss), the run's config keeps the setting, and a policy without cameras refuses it.
    let shifted = mimic(&["train", &cfg, "--set", "train.augment_shift=3", "--set", "run.name=act_shift"]);
    assert!(shifted.status.success(), "{}", text(&shifted.stderr));
    let first_loss = |run: &std::path::Path| -> f64 {
        let rows = std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics");
        let row: serde_json::Value = serde_json::from_str(rows.lines().next().expect("a row")).expect("JSON");
        row["loss"].as_f64().expect("loss")
    };
    assert_ne!(first_loss(&run), first_loss(&runs.join("act_shift")), "shifted images give another loss");
    assert!(std::fs::read_to_string(runs.join("act_shift").join("config.toml")).expect("config").contains("augment_shift = 3"));
    assert!(!std::fs::read_to_string(run.join("config.toml")).expect("config").contains("augment_shift"), "off, the setting is not written");
    let state_bc = write_config(
        tmp.path(),
        "bc_state.toml",
        &format!("[run]\nname = \"bc_state\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{d}\"\nheld_out_episodes = [1]\n[policy]\ntype = \"bc\"\nhidden = [16]\n[train]\nsteps = 2\nbatch_size = 4\naugment_shift = 2\n", runs.display()),
    );
    let stderr = assert_clean_failure(&mimic(&["train", &state_bc]));
    assert!(stderr.contains("train.augment_shift = 2") && stderr.contains("reads none"), "{stderr}");
    let r = run.to_str().expect("utf-8");
    // LeRobot has no `small` trunk: the export is refused before anything is written, naming the
    // run, with no partial folder left beside the destination.
    let exported = tmp.path().join("exports").join("act");
    let stderr = assert_clean_failure(&mimic(&["export", "lerobot-act", r, "--out", exported.to_str().expect("utf-8")]));
    assert!(stderr.contains(&format!("{r}: cannot export to LeRobot: LeRobot builds only torchvision ResNets")) && stderr.contains("nothing was written"), "{stderr}");
    assert!(!stderr.contains(".partial"), "no temporary names: {stderr}");
    assert!(!exported.exists() && std::fs::read_dir(tmp.path().join("exports")).map_or(true, |mut d| d.next().is_none()), "nothing written");
    let ev = mimic(&["eval", "sim", "--task", "transfer_cube", "--episodes", "1", "--max-steps", "6", "--render-quality", "fast", "--checkpoint", r, "--json"]);
    assert!(ev.status.success(), "{}", text(&ev.stderr));
    let rep: serde_json::Value = serde_json::from_str(text(&ev.stdout).trim()).expect("report");
    assert_eq!((rep["errors"].as_u64(), rep["per_episode"][0]["steps"].as_u64()), (Some(0), Some(6)), "{rep}");
    // Two workers are two processes, each with its own renderer: the same episodes, step for
    // step, as one worker.
    let per_episode = |workers: &str| {
        let ev = mimic(&[
            "eval", "sim", "--task", "transfer_cube", "--episodes", "3", "--max-steps", "6", "--render-quality", "fast", "--checkpoint", r, "--workers", workers,
            "--json",
        ]);
        assert!(ev.status.success(), "{}", text(&ev.stderr));
        let rep: serde_json::Value = serde_json::from_str(text(&ev.stdout).trim()).expect("report");
        (rep["policy"].clone(), rep["per_episode"].clone())
    };
    let (one, two) = (per_episode("1"), per_episode("2"));
    assert_eq!(one.1.as_array().map(Vec::len), Some(3), "{one:?}");
    assert_eq!(one, two, "--workers 2 changed the evaluation");
    let off = mimic(&["eval", "offline", "--checkpoint", r, "--json"]);
    assert!(off.status.success(), "{}", text(&off.stderr));
    let rep: serde_json::Value = serde_json::from_str(text(&off.stdout).trim()).expect("report");
    assert_eq!(rep["mse_by_horizon"].as_array().map(Vec::len), Some(8));
    assert!(rep["gripper_l1"].as_f64().is_some());

    // BC through the CNN trunk and through a ResNet18 trunk on the same camera demos.
    for trunk in ["cnn", "resnet18"] {
        let name = format!("bc_{trunk}");
        let bc = write_config(
            tmp.path(),
            &format!("{name}.toml"),
            &format!(
                "[run]\nname = \"{name}\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{d}\"\nheld_out_episodes = [1]\n[policy]\ntype = \"bc\"\nhidden = [16]\ncameras = [\"top\"]\ntrunk = \"{trunk}\"\n[train]\nsteps = 2\nbatch_size = 4\nlog_every = 1\ncheckpoint_every = 2\neval_every = 2\n",
                runs.display()
            ),
        );
        let out = mimic(&["train", &bc]);
        assert!(out.status.success(), "{}", text(&out.stderr));
        let r = runs.join(&name);
        let ev = mimic(&[
            "eval", "sim", "--task", "transfer_cube", "--episodes", "1", "--max-steps", "3", "--render-quality", "fast", "--checkpoint",
            r.to_str().expect("utf-8"), "--json",
        ]);
        assert!(ev.status.success(), "{}", text(&ev.stderr));
        let rep: serde_json::Value = serde_json::from_str(text(&ev.stdout).trim()).expect("report");
        let want = format!("bc-{trunk}-mlp");
        assert_eq!((rep["policy"].as_str(), rep["errors"].as_u64()), (Some(want.as_str()), Some(0)), "{rep}");
    }
}

/// `eval sim --all-checkpoints` evaluates each kept checkpoint of a run on the same episodes (the
/// same results as evaluating that checkpoint alone), then `best/`, and writes the success curve.
#[test]
fn eval_sim_all_checkpoints_writes_the_success_curve_beside_the_loss() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("particle");
    let d = data.to_str().expect("utf-8");
    let rec = mimic(&["record", "--task", "particle", "--dims", "2", "--episodes", "12", "--out", d]);
    assert!(rec.status.success(), "{}", text(&rec.stderr));
    let runs = tmp.path().join("runs");
    let cfg = write_config(
        tmp.path(),
        "bc.toml",
        &format!(
            "[run]\nname = \"bc\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{d}\"\nheld_out_episodes = [10, 11]\n[policy]\ntype = \"bc\"\nhidden = [32]\n[train]\nsteps = 300\nbatch_size = 16\nlog_every = 10\ncheckpoint_every = 100\neval_every = 100\nkeep_last = 10\n",
            runs.display()
        ),
    );
    let out = mimic(&["train", &cfg]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let run = runs.join("bc");
    let r = run.to_str().expect("utf-8");
    let common = ["eval", "sim", "--task", "particle", "--dims", "2", "--episodes", "4", "--seed", "7", "--json"];
    let all = mimic(&[&common[..], &["--checkpoint", r, "--all-checkpoints"]].concat());
    assert!(all.status.success(), "{}", text(&all.stderr));
    let curve: serde_json::Value = serde_json::from_str(text(&all.stdout).trim()).expect("JSON");
    let rows = curve["checkpoints"].as_array().expect("checkpoints");
    let names: Vec<&str> = rows.iter().map(|r| r["checkpoint"].as_str().expect("name")).collect();
    assert_eq!(names, ["step_00000100", "step_00000200", "step_00000300", "best"]);
    assert_eq!(rows.iter().map(|r| r["step"].as_u64()).collect::<Vec<_>>()[..3], [Some(100), Some(200), Some(300)]);
    assert_eq!(rows[3]["best"], true);
    // The most successful step checkpoint, the latest of equals, never best/.
    let top = rows[..3].iter().map(|r| r["success_rate"].as_f64().expect("rate")).fold(f64::MIN, f64::max);
    let latest_top = rows[..3].iter().rev().find(|r| r["success_rate"].as_f64() == Some(top)).expect("a top row");
    let most = &curve["most_successful"];
    assert_eq!((&most["checkpoint"], &most["step"], &most["success_rate"]), (&latest_top["checkpoint"], &latest_top["step"], &latest_top["success_rate"]), "{curve}");
    assert_eq!(most["path"].as_str().map(PathBuf::from), Some(run.join("checkpoints").join(latest_top["checkpoint"].as_str().expect("name"))));
    for row in rows {
        let dir = if row["best"] == true { run.join("best") } else { run.join("checkpoints").join(row["checkpoint"].as_str().expect("name")) };
        let one = mimic(&[&common[..], &["--checkpoint", dir.to_str().expect("utf-8")]].concat());
        assert!(one.status.success(), "{}", text(&one.stderr));
        let rep: serde_json::Value = serde_json::from_str(text(&one.stdout).trim()).expect("report");
        for key in ["success_rate", "success_ci95", "mean_max_reward", "reached_stage", "errors"] {
            assert_eq!(row[key], rep[key], "{}: {key} as evaluated alone", row["checkpoint"]);
        }
    }
    let saved: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("success_curve.json")).expect("success_curve.json")).expect("JSON");
    assert_eq!(saved, curve, "the printed curve is the saved one");
    let svg = std::fs::read_to_string(run.join("success_curve.svg")).expect("svg");
    assert!(svg.contains("success rate") && svg.contains("held-out loss") && svg.matches("<polyline").count() >= 5, "{svg}");
    let none = mimic(&["eval", "sim", "--task", "particle", "--dims", "2", "--checkpoint", d, "--all-checkpoints"]);
    let stderr = assert_clean_failure(&none);
    assert!(stderr.contains("no checkpoints/step_*/ or best/ to evaluate"), "{stderr}");
}

#[test]
fn primitives_obstacle_shows_the_single_promp_through_the_obstacle_and_the_mixture_around_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let plot = tmp.path().join("obstacle.svg");
    let out = mimic(&["primitives", "obstacle", "--samples", "200", "--plot", plot.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(r["demos_hitting"], 0, "the demos go round the obstacle");
    assert_eq!(r["single"]["mean_hits"], true, "one ProMP averages the two ways: {r}");
    assert_eq!(r["mixture"]["mean_hits"], serde_json::json!([false, false]), "{r}");
    assert!(r["single"]["sample_hits"].as_u64().expect("count") > 20, "{r}");
    assert_eq!(r["mixture"]["sample_hits"], 0, "{r}");
    let svg = std::fs::read_to_string(&plot).expect("the plot");
    assert!(svg.starts_with("<svg") && svg.matches("<polyline").count() == 20 + 1 + 2, "20 demos, one mean, two components");
    let bad = mimic(&["primitives", "obstacle", "--demos", "1", "--components", "2"]);
    let stderr = assert_clean_failure(&bad);
    assert!(stderr.contains("2 components from 1 demos"), "{stderr}");
}
