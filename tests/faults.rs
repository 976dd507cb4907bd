//! Runs that survive faults, end to end through the `mimic` binary: resuming from the run
//! folder alone (and refusing config changes other than the run's length and cadence), one
//! process per run folder, SIGKILL and full disks during `train`, `record`, `dataset convert`
//! and `export` (the destination complete or absent, the next run proceeding), damaged
//! checkpoints, and `dataset verify` with a cut video.
//!
//! Faults at exact points of a write come from `MIMIC_FAULT` (see `mimic_core::fsutil`): `kill`
//! aborts the process there, `enospc` fails the write with "No space left on device".

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

#[path = "../crates/mimic-data/tests/common/mod.rs"]
mod common;
use common::{copy_dir, fixture};

fn command(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mimic"));
    c.args(args).env_remove("MIMIC_THIRD_PARTY").env_remove("MIMIC_LOG").env_remove("MIMIC_FAULT");
    c
}

fn mimic(args: &[&str]) -> Output {
    command(args).output().expect("the mimic binary runs")
}

fn mimic_with_fault(fault: &str, args: &[&str]) -> Output {
    command(args).env("MIMIC_FAULT", fault).output().expect("the mimic binary runs")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// A failure with an `error: ...` line and no panic; returns stderr.
fn clean_failure(out: &Output) -> String {
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "expected a failure, stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "no panic: {stderr}");
    assert!(stderr.lines().any(|l| l.starts_with("error: ")), "an `error:` line: {stderr}");
    stderr
}

/// A process that died at an injected `kill` (abort), not one that exited.
fn assert_killed(out: &Output) {
    use std::os::unix::process::ExitStatusExt;
    assert!(out.status.signal().is_some(), "expected death by a signal, got {:?}: {}", out.status, text(&out.stderr));
}

/// Names in `dir` (sorted).
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir).map(|d| d.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect()).unwrap_or_default();
    v.sort();
    v
}

/// Records 2-D particle demos into `dir/particle` (fast: no simulator, no video).
fn particle_demos(dir: &Path) -> PathBuf {
    let data = dir.join("particle");
    let rec = mimic(&["record", "--task", "particle", "--dims", "2", "--episodes", "12", "--out", s(&data)]);
    assert!(rec.status.success(), "{}", text(&rec.stderr));
    data
}

/// A small BC config on `data` writing runs under `dir/runs`.
fn bc_config(dir: &Path, data: &Path, name: &str, steps: u64, checkpoint_every: u64) -> String {
    let p = dir.join(format!("{name}.toml"));
    let body = format!(
        "[run]\nname = \"{name}\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{}\"\nheld_out_episodes = [10, 11]\n[policy]\ntype = \"bc\"\nhidden = [16]\n[train]\nsteps = {steps}\nbatch_size = 8\nlog_every = 1\ncheckpoint_every = {checkpoint_every}\neval_every = {checkpoint_every}\nkeep_last = 100\n",
        dir.join("runs").display(),
        data.display()
    );
    std::fs::write(&p, body).expect("write config");
    p.to_str().expect("utf-8").to_string()
}

/// The training-loss rows of a run's metrics: (step, loss).
fn losses(run: &Path) -> Vec<(u64, f64)> {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics.jsonl");
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| Some((v["step"].as_u64()?, v["loss"].as_f64()?)))
        .collect()
}

fn train_state_step(ckpt: &Path) -> u64 {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(ckpt.join("train_state.json")).expect("train_state.json")).expect("json");
    v["step"].as_u64().expect("step")
}

#[test]
fn resume_reads_the_run_config_and_refuses_any_change_but_length_and_cadence() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = particle_demos(tmp.path());
    let cfg = bc_config(tmp.path(), &data, "r", 4, 2);
    let out = mimic(&["train", &cfg]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let run = tmp.path().join("runs/r");
    let saved = std::fs::read_to_string(run.join("config.toml")).expect("config.toml");

    // Another learning rate, through --set or through a changed CONFIG: refused, naming the key.
    let stderr = clean_failure(&mimic(&["train", "--resume", s(&run), "--set", "train.optimizer.lr=0.5"]));
    assert!(stderr.contains("train.optimizer.lr") && stderr.contains("0.5"), "{stderr}");
    let other = tmp.path().join("wide.toml").to_str().expect("utf-8").to_string();
    std::fs::write(&other, std::fs::read_to_string(&cfg).expect("cfg").replace("hidden = [16]", "hidden = [32]")).expect("write");
    let stderr = clean_failure(&mimic(&["train", &other, "--resume", s(&run)]));
    assert!(stderr.contains("policy.hidden") && stderr.contains("may change only train.steps"), "{stderr}");
    assert_eq!(std::fs::read_to_string(run.join("config.toml")).expect("config.toml"), saved, "a refused resume changes nothing");
    // A length below the step reached: refused.
    let stderr = clean_failure(&mimic(&["train", "--resume", s(&run), "--set", "train.steps=2"]));
    assert!(stderr.contains("at step 4") && stderr.contains("train.steps"), "{stderr}");

    // The run folder alone, longer: continues from its own config, records the change.
    let out = mimic(&["train", "--resume", s(&run), "--set", "train.steps=8"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let now = std::fs::read_to_string(run.join("config.toml")).expect("config.toml");
    assert!(now.contains("steps = 8") && !now.contains("steps = 4"), "the run's config says what it did: {now}");
    let rows = std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics");
    let resumed: Vec<serde_json::Value> = rows.lines().filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()).filter(|v| v["resumed"] == true).collect();
    assert_eq!(resumed.len(), 1, "{rows}");
    assert_eq!(resumed[0]["step"], 4);
    assert_eq!(resumed[0]["changed"]["train.steps"], serde_json::json!([4, 8]));
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("train_summary.json")).expect("summary")).expect("json");
    assert_eq!(summary["steps"], 8);
    assert_eq!(summary["resumed"]["from_step"], 4);
    assert_eq!(summary["resumed"]["changed"]["train.steps"], serde_json::json!([4, 8]));
    assert_eq!(train_state_step(&run.join("checkpoints/step_00000008")), 8);

    // With a constant learning rate, 4 + 4 resumed steps are the 8 steps of one run.
    let straight = bc_config(tmp.path(), &data, "straight", 8, 2);
    let out = mimic(&["train", &straight]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(losses(&run), losses(&tmp.path().join("runs/straight")), "the resumed curve is the uninterrupted one");
}

#[test]
fn a_run_folder_in_use_is_refused_and_a_sigkilled_run_resumes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = particle_demos(tmp.path());
    let cfg = bc_config(tmp.path(), &data, "k", 1_000_000, 25);
    let run = tmp.path().join("runs/k");
    /// Kills the training process however the test ends, so a failed assertion leaves no
    /// million-step run behind.
    struct KillOnDrop(std::process::Child);
    impl Drop for KillOnDrop {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let mut guard = KillOnDrop(command(&["train", &cfg]).stderr(std::process::Stdio::null()).spawn().expect("spawn"));
    let child = &mut guard.0;
    // Wait for two checkpoints, so that the kill lands in the middle of training.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while names(&run.join("checkpoints")).iter().filter(|n| n.starts_with("step_")).count() < 2 {
        assert!(std::time::Instant::now() < deadline, "no checkpoints within 2 minutes");
        assert!(child.try_wait().expect("wait").is_none(), "training ended early");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    // While it trains: a second process on the folder is refused, a fresh run and a resume alike.
    let stderr = clean_failure(&mimic(&["train", "--resume", s(&run), "--set", "train.steps=10"]));
    assert!(stderr.contains("in use"), "{stderr}");
    let stderr = clean_failure(&mimic(&["train", &cfg]));
    assert!(stderr.contains("in use"), "{stderr}");
    child.kill().expect("SIGKILL");
    child.wait().expect("reaped");
    drop(guard);

    // Every checkpoint folder left is complete; partial ones are hidden and never picked.
    for n in names(&run.join("checkpoints")).iter().filter(|n| n.starts_with("step_")) {
        let ckpt = run.join("checkpoints").join(n);
        for f in ["model.safetensors", "optimizer.bin", "train_state.json", "config.toml", "stats.json"] {
            assert!(ckpt.join(f).is_file(), "{n}/{f} present");
        }
    }
    let last = names(&run.join("checkpoints")).into_iter().filter(|n| n.starts_with("step_")).max().expect("a checkpoint");
    let reached = train_state_step(&run.join("checkpoints").join(&last));
    // The lock died with the process: the run resumes (to a few steps more) and finishes.
    let target = (reached + 5).to_string();
    let out = mimic(&["train", "--resume", s(&run), "--set", &format!("train.steps={target}")]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let final_ckpt = run.join("checkpoints").join(format!("step_{:08}", reached + 5));
    assert_eq!(train_state_step(&final_ckpt), reached + 5);
}

#[test]
fn a_kill_or_a_full_disk_during_a_checkpoint_write_keeps_the_last_good_one() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = particle_demos(tmp.path());

    // Killed while writing the second checkpoint (step 4; no held-out evaluation before the end,
    // so no `best/` write counts before it).
    let no_eval = ["--set", "train.eval_every=1000"];
    let cfg = bc_config(tmp.path(), &data, "kc", 6, 2);
    let run = tmp.path().join("runs/kc");
    assert_killed(&mimic_with_fault("checkpoint.write:kill@2", &["train", &cfg, no_eval[0], no_eval[1]]));
    let steps: Vec<String> = names(&run.join("checkpoints")).into_iter().filter(|n| n.starts_with("step_")).collect();
    assert_eq!(steps, ["step_00000002"], "the half-written step 4 is not a checkpoint");
    // Resumed from step 2, it ends where an uninterrupted run ends, on the same curve.
    let out = mimic(&["train", "--resume", s(&run)]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(!names(&run.join("checkpoints")).iter().any(|n| n.contains("partial")), "{:?}", names(&run.join("checkpoints")));
    let straight = bc_config(tmp.path(), &data, "kc_straight", 6, 2);
    assert!(mimic(&["train", &straight, no_eval[0], no_eval[1]]).status.success());
    assert_eq!(losses(&run), losses(&tmp.path().join("runs/kc_straight")));

    // A full disk at the second checkpoint: a clear error naming the path, step 2 intact.
    let cfg = bc_config(tmp.path(), &data, "full", 6, 2);
    let run = tmp.path().join("runs/full");
    let stderr = clean_failure(&mimic_with_fault("checkpoint.write:enospc@2", &["train", &cfg, no_eval[0], no_eval[1]]));
    // The message says what was being written, the reason in words, what is intact and how to
    // go on; no temporary names, no Debug wrappers.
    for want in ["checkpoint step 4 of run", "no space left on device", "step 2 is intact", &format!("mimic train --resume {}", s(&run))] {
        assert!(stderr.contains(want), "`{want}` in: {stderr}");
    }
    // (The test's own folder is a `.tmpXXXX`: it is taken out before looking.)
    let said = stderr.replace(s(tmp.path()), "TMP");
    for bad in [".partial", ".tmp", "Io(", "os error"] {
        assert!(!said.contains(bad), "`{bad}` in: {stderr}");
    }
    assert_eq!(names(&run.join("checkpoints")), ["step_00000002"], "no partial folder left, the good one kept");
    let ev = mimic(&["eval", "offline", "--checkpoint", s(&run.join("checkpoints/step_00000002")), "--json"]);
    assert!(ev.status.success(), "the last good checkpoint loads: {}", text(&ev.stderr));
}

/// A worker process that dies (as a renderer crashing would take it down) fails the evaluation
/// or the recording with an error naming the worker: no panic, no video, no dataset left behind.
#[test]
fn a_worker_process_that_dies_fails_the_command_cleanly() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let small = ["--width", "64", "--height", "48", "--render-quality", "fast", "--workers", "2"];
    let video = tmp.path().join("eval.mp4");
    let mut eval = vec!["eval", "sim", "--task", "transfer_cube", "--episodes", "4", "--max-steps", "5", "--policy", "scripted", "--video", s(&video), "--video-episodes", "4"];
    eval.extend(small);
    let stderr = clean_failure(&mimic_with_fault("worker.episode:kill@2", &eval));
    assert!(stderr.contains("evaluation worker process") && stderr.contains("stopped"), "{stderr}");
    assert!(!video.exists(), "no video of a failed evaluation");
    let demos = tmp.path().join("demos");
    let mut rec = vec!["record", "--task", "transfer_cube", "--episodes", "4", "--out", s(&demos)];
    rec.extend(small);
    let stderr = clean_failure(&mimic_with_fault("worker.episode:kill@2", &rec));
    assert!(stderr.contains("recording worker process") && stderr.contains("stopped"), "{stderr}");
    assert!(!demos.exists(), "no half-written dataset");
    assert!(names(tmp.path()).is_empty(), "nothing left behind: {:?}", names(tmp.path()));
}

#[test]
fn record_and_convert_leave_their_destination_complete_or_absent() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out_dir = tmp.path().join("demos");
    let rec = ["record", "--task", "particle", "--dims", "2", "--episodes", "3", "--out", s(&out_dir)];
    // Killed while writing the dataset's files: no destination; the next recording proceeds and
    // clears what the killed one left.
    assert_killed(&mimic_with_fault("dataset.write:kill@2", &rec));
    assert!(!out_dir.exists(), "no half-written dataset");
    assert!(names(tmp.path()).iter().any(|n| n.starts_with(".demos.partial-")), "the killed writer's partial folder: {:?}", names(tmp.path()));
    let out = mimic(&rec);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(names(tmp.path()), ["demos"], "complete, and the stale partial folder removed");
    let v = mimic(&["dataset", "verify", s(&out_dir)]);
    assert!(v.status.success(), "{}", text(&v.stdout));

    // A full disk: a clear error naming the file, nothing written.
    let full = tmp.path().join("full");
    let stderr = clean_failure(&mimic_with_fault("dataset.write:enospc", &["record", "--task", "particle", "--dims", "2", "--episodes", "2", "--out", s(&full)]));
    for want in [&format!("cannot write the dataset {}", s(&full)), "no space left on device", "nothing was written there"] {
        assert!(stderr.contains(want), "`{want}` in: {stderr}");
    }
    assert!(!stderr.contains(".partial") && !stderr.contains("os error"), "no temporary names: {stderr}");
    assert!(!full.exists());
    assert_eq!(names(tmp.path()), ["demos"], "the partial folder removed");

    // Converting, killed before the rename and then at a write: no destination either time.
    let dst = tmp.path().join("v30");
    let src = fixture("tiny_v21_a");
    for fault in ["dataset.rename:kill", "dataset.write:kill@3"] {
        assert_killed(&mimic_with_fault(fault, &["dataset", "convert", s(&src), s(&dst)]));
        assert!(!dst.exists(), "{fault}: no half-converted dataset");
    }
    let out = mimic(&["dataset", "convert", s(&src), s(&dst)]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(!names(tmp.path()).iter().any(|n| n.contains("partial")), "{:?}", names(tmp.path()));
    let v = mimic(&["dataset", "verify", s(&dst), "--decode"]);
    assert!(v.status.success(), "{}", text(&v.stdout));
}

#[test]
fn export_is_whole_or_absent_and_damaged_checkpoints_are_clear_errors() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let ckpt = tmp.path().join("act");
    let out = mimic(&["import", "lerobot-act", s(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/act/act_tiny_a/policy")), "--out", s(&ckpt)]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let exported = tmp.path().join("exported");
    for fault in ["write_file:kill", "write_dir.rename:kill"] {
        assert_killed(&mimic_with_fault(fault, &["export", "lerobot-act", s(&ckpt), "--out", s(&exported)]));
        assert!(!exported.exists(), "{fault}: no half-written export");
    }
    let out = mimic(&["export", "lerobot-act", s(&ckpt), "--out", s(&exported)]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(
        names(&exported),
        [
            "config.json",
            "model.safetensors",
            "policy_postprocessor.json",
            "policy_postprocessor_step_unnormalizer_processor.safetensors",
            "policy_preprocessor.json",
            "policy_preprocessor_step_normalizer_processor.safetensors"
        ]
    );
    assert!(!names(tmp.path()).iter().any(|n| n.contains("partial")), "{:?}", names(tmp.path()));

    // Damaged weights of the ACT checkpoint: export and predict fail naming the file.
    let bad = tmp.path().join("act_bad");
    copy_dir(&ckpt, &bad);
    let weights = bad.join("model.safetensors");
    let bytes = std::fs::read(&weights).expect("read");
    for (what, damaged) in [("truncated", bytes[..bytes.len() / 3].to_vec()), ("garbled", { let mut b = bytes.clone(); b[..64].fill(b'#'); b }), ("empty", Vec::new())] {
        std::fs::write(&weights, &damaged).expect("write");
        let stderr = clean_failure(&mimic(&["export", "lerobot-act", s(&bad), "--out", s(&tmp.path().join(format!("x_{what}")))]));
        assert!(stderr.contains("model.safetensors"), "{what}: {stderr}");
        assert!(!tmp.path().join(format!("x_{what}")).exists());
    }

    // A trained BC run: damaged weights, statistics or config are errors on load for eval,
    // serve and resume, naming the file.
    let data = particle_demos(tmp.path());
    let cfg = bc_config(tmp.path(), &data, "b", 2, 2);
    assert!(mimic(&["train", &cfg]).status.success());
    let run = tmp.path().join("runs/b");
    let good = tmp.path().join("b_good");
    copy_dir(&run, &good);
    let damages: [(&str, &str, fn(&[u8]) -> Vec<u8>); 6] = [
        ("model.safetensors", "truncated", |b| b[..b.len() / 2].to_vec()),
        ("model.safetensors", "garbled", |b| { let mut b = b.to_vec(); let n = b.len().min(40); b[8..n].fill(b'{'); b }),
        ("stats.json", "truncated", |b| b[..b.len() / 2].to_vec()),
        ("stats.json", "garbled", |_| b"{\"action\": {\"mean\": [1, 2], \"std\": \"x\"}}".to_vec()),
        ("config.toml", "truncated", |b| b[..b.len() / 2].to_vec()),
        ("optimizer.bin", "truncated", |b| b[..b.len() / 2].to_vec()),
    ];
    for (file, how, damage) in damages {
        let _ = std::fs::remove_dir_all(&run);
        copy_dir(&good, &run);
        for dir in [run.clone(), run.join("checkpoints/step_00000002"), run.join("best")] {
            let p = dir.join(file);
            if p.is_file() {
                let b = std::fs::read(&p).expect("read");
                std::fs::write(&p, damage(&b)).expect("write");
            }
        }
        let what = format!("{how} {file}");
        let mut runs: Vec<Vec<String>> = vec![vec!["train".into(), "--resume".into(), s(&run).into(), "--set".into(), "train.steps=4".into()]];
        if file != "optimizer.bin" {
            runs.push(vec!["eval".into(), "offline".into(), "--checkpoint".into(), s(&run).into()]);
            runs.push(vec!["eval".into(), "sim".into(), "--task".into(), "particle".into(), "--dims".into(), "2".into(), "--episodes".into(), "1".into(), "--checkpoint".into(), s(&run).into()]);
            // serve loads the policy before it reads a request (the task only names the scene).
            runs.push(vec!["serve".into(), "--task".into(), "transfer_cube".into(), "--checkpoint".into(), s(&run).into()]);
        }
        for args in runs {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            let out = command(&args).stdin(std::process::Stdio::null()).output().expect("runs");
            let stderr = clean_failure(&out);
            assert!(stderr.contains(file), "{what}: `mimic {}` names the file: {stderr}", args[..2].join(" "));
        }
    }
}

#[test]
fn dataset_verify_names_a_cut_video_and_train_stops_before_step_one() {
    let tmp = tempfile::tempdir().expect("tempdir");
    for name in ["tiny_v30_a", "tiny_v21_a"] {
        let v = mimic(&["dataset", "verify", s(&fixture(name)), "--decode", "--json"]);
        assert!(v.status.success(), "{name}: {}", text(&v.stdout));
        let r: serde_json::Value = serde_json::from_str(text(&v.stdout).trim()).expect("json");
        assert_eq!((r["episodes"].as_u64(), r["frames"].as_u64(), r["decoded_frames"].as_u64()), (Some(4), Some(142), Some(142)), "{name}: {r}");
        assert_eq!(r["problems"], serde_json::json!([]));
    }
    // The v3.0 fixture's mp4 has its index first: cut at 80%, it still opens and its early frames
    // decode, but the last episode's frames are gone.
    let root = tmp.path().join("cut");
    copy_dir(&fixture("tiny_v30_a"), &root);
    let mp4 = root.join("videos/observation.images.top/chunk-000/file-000.mp4");
    let bytes = std::fs::read(&mp4).expect("read");
    std::fs::write(&mp4, &bytes[..bytes.len() * 8 / 10]).expect("cut");
    let info = mimic(&["dataset", "info", s(&root)]);
    assert!(info.status.success(), "`dataset info` reads only metadata: {}", text(&info.stderr));
    let v = mimic(&["dataset", "verify", s(&root), "--json"]);
    assert!(!v.status.success());
    let r: serde_json::Value = serde_json::from_str(text(&v.stdout).trim()).expect("json");
    let problems = r["problems"].as_array().expect("problems");
    assert!(!problems.is_empty() && problems.iter().all(|p| p["path"].as_str().is_some_and(|p| p.ends_with("file-000.mp4"))), "{r}");
    assert!(problems.iter().any(|p| p["message"].as_str().is_some_and(|m| m.contains("episode 3") && m.contains("truncated"))), "{r}");
    let text_out = mimic(&["dataset", "verify", s(&root)]);
    assert!(!text_out.status.success());
    assert!(text(&text_out.stdout).contains("problem: ") && text(&text_out.stdout).contains("file-000.mp4"), "{}", text(&text_out.stdout));

    // Training on it stops before step 1, naming the file; nothing is written.
    let cfg = tmp.path().join("cam.toml");
    std::fs::write(
        &cfg,
        format!(
            "[run]\nname = \"cam\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{}\"\nheld_out_episodes = [3]\n[policy]\ntype = \"bc\"\nhidden = [16]\ncameras = [\"top\"]\n[train]\nsteps = 2\nbatch_size = 2\n",
            tmp.path().join("runs").display(),
            root.display()
        ),
    )
    .expect("write");
    let stderr = clean_failure(&mimic(&["train", s(&cfg)]));
    assert!(stderr.contains("file-000.mp4") && stderr.contains("truncated") && stderr.contains("dataset verify"), "{stderr}");
    assert!(!tmp.path().join("runs/cam").exists(), "no run folder for a run that never started");

    // A stats shape that disagrees with its feature.
    let root = tmp.path().join("stats");
    copy_dir(&fixture("tiny_v30_a"), &root);
    let p = root.join("meta/stats.json");
    let mut stats: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).expect("read")).expect("json");
    for k in ["mean", "std", "min", "max"] {
        stats["action"][k] = serde_json::json!([0.0, 1.0]);
    }
    std::fs::write(&p, stats.to_string()).expect("write");
    let v = mimic(&["dataset", "verify", s(&root)]);
    assert!(!v.status.success());
    assert!(text(&v.stdout).contains("`action`.mean has 2 values; the feature has 14"), "{}", text(&v.stdout));
}

#[test]
fn small_things_help_names_act_and_a_missing_config_says_its_cause_once() {
    let help = mimic(&["--help"]);
    assert!(text(&help.stdout).contains("(bc, ibc, act, promp, dmp)"), "{}", text(&help.stdout));
    let stderr = clean_failure(&mimic(&["train", "/nonexistent/exp.toml"]));
    assert_eq!(stderr.matches("os error 2").count(), 1, "{stderr}");
    assert!(stderr.contains("/nonexistent/exp.toml"), "{stderr}");
    let stderr = clean_failure(&mimic(&["train", "--resume", "/nonexistent/run"]));
    assert!(stderr.contains("/nonexistent/run") && stderr.contains("no config.toml"), "{stderr}");
}

#[test]
fn a_full_disk_under_the_tensorboard_log_is_a_warning_not_a_failed_run() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = particle_demos(tmp.path());
    let cfg = bc_config(tmp.path(), &data, "tb", 4, 2);
    let out = mimic_with_fault("tensorboard.write:enospc@3", &["train", &cfg]);
    let stderr = text(&out.stderr);
    assert!(out.status.success(), "the run goes on: {stderr}");
    assert!(stderr.contains("TensorBoard log off") && stderr.contains("no space left on device"), "one warning: {stderr}");
    assert_eq!(stderr.matches("TensorBoard log off").count(), 1, "{stderr}");
    let run = tmp.path().join("runs/tb");
    assert!(run.join("checkpoints/step_00000004").is_dir(), "the run finished");
    let rows = std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics");
    assert!(rows.lines().count() >= 4, "metrics.jsonl is complete: {rows}");
}
