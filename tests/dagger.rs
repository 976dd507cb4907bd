//! The re-planning expert and DAgger through the `mimic` binary: the expert's robustness against
//! the open-loop plan's, the labels of recorded and rolled-out states, and a DAgger run that adds
//! labelled rollouts and goes on where it stopped.

use std::path::Path;
use std::process::{Command, Output};

use mimic_core::policy::{Observation, Policy as _};
use mimic_data::LeRobotDataset;
use mimic_sim::aloha::AlohaTask;
use mimic_sim::replan::ReplanningExpert;

fn mimic(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(args)
        .env_remove("MIMIC_THIRD_PARTY")
        .env_remove("MIMIC_LOG")
        .env_remove("MIMIC_FAULT")
        .output()
        .expect("the mimic binary runs")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn ok(out: &Output) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{stderr}");
    stderr
}

/// Writes `dir/FILE`: run `name` under `dir/runs` on the dataset `demos`, then `rest` (the
/// dataset's other keys and the other sections).
fn config(dir: &Path, file: &str, name: &str, demos: &Path, rest: &str) -> std::path::PathBuf {
    let path = dir.join(file);
    let text = format!("[run]\nname = \"{name}\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{}\"\n{rest}", dir.join("runs").display(), demos.display());
    std::fs::write(&path, text).expect("config");
    path
}

/// Records `episodes` transfer-cube demonstrations of the top camera at 64x48 into `dir/cam`.
fn camera_demos(dir: &Path, episodes: &str) -> std::path::PathBuf {
    let demos = dir.join("cam");
    ok(&mimic(&["record", "--task", "transfer_cube", "--episodes", episodes, "--width", "64", "--height", "48", "--render-quality", "draft", "--out", s(&demos)]));
    demos
}

fn successes(args: &[&str]) -> Vec<bool> {
    let out = mimic(&[&["eval", "sim", "--json"][..], args].concat());
    ok(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    v["per_episode"].as_array().expect("episodes").iter().map(|e| e["success"] == true).collect()
}

/// Replays the re-planning expert over an episode's recorded observations: the labels it gives.
fn expert_labels(ds: &LeRobotDataset, task: AlohaTask, episode: usize) -> Vec<Vec<f32>> {
    let ep = &ds.episodes()[episode];
    let mut expert = ReplanningExpert::new(task);
    expert.reset();
    (ep.from..ep.to)
        .map(|row| {
            let obs = Observation {
                state: ds.frames().vector("observation.state", row).expect("state").to_vec(),
                velocity: None,
                environment_state: Some(ds.frames().vector("observation.environment_state", row).expect("objects").to_vec()),
                images: Default::default(),
            };
            expert.act(&obs).expect("the expert acts")
        })
        .collect()
}

fn actions(ds: &LeRobotDataset, episode: usize) -> Vec<Vec<f32>> {
    let ep = &ds.episodes()[episode];
    (ep.from..ep.to).map(|row| ds.frames().vector("action", row).expect("action").to_vec()).collect()
}

/// Moving the cube 3 cm at step 60 (before the grasp) defeats the plan made at reset, not the
/// experts that plan from the state (the re-planning one, and the hybrid one once it leaves the
/// plan).
#[test]
fn the_replanning_expert_grasps_a_cube_moved_after_the_plan() {
    let common = ["--task", "transfer_cube", "--episodes", "4", "--push", "0.03", "--push-step", "60"];
    let replanning = successes(&[&common[..], &["--policy", "replanning"]].concat());
    let scripted = successes(&[&common[..], &["--policy", "scripted"]].concat());
    assert!(replanning.iter().all(|&x| x), "the re-planning expert after a push: {replanning:?}");
    let hybrid = successes(&[&common[..], &["--policy", "hybrid"]].concat());
    assert!(hybrid.iter().all(|&x| x), "the hybrid expert re-plans after the push: {hybrid:?}");
    assert!(scripted.iter().filter(|&&x| x).count() < replanning.len(), "the push defeats the open-loop plan somewhere: {scripted:?}");
    let quiet = successes(&["--task", "insertion", "--episodes", "3", "--policy", "replanning"]);
    assert!(quiet.iter().all(|&x| x), "the re-planning expert inserts unperturbed: {quiet:?}");
}

/// DART with the re-planning expert: the arms are pushed about by the noise and every recorded
/// action is the expert's answer to the state actually reached.
#[test]
fn dart_with_the_replanning_expert_labels_the_states_reached() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("dart");
    ok(&mimic(&["record", "--task", "transfer_cube", "--episodes", "1", "--seed", "3", "--no-images", "--expert", "replanning", "--noise", "0.03", "--keep-failed", "--out", s(&out)]));
    let ds = LeRobotDataset::open(&out).expect("reads");
    assert_eq!(actions(&ds, 0), expert_labels(&ds, AlohaTask::TransferCube, 0), "each action is the expert's for its state");
    let bad = mimic(&["record", "--task", "transfer_cube", "--episodes", "1", "--no-images", "--expert", "oracle", "--out", s(&tmp.path().join("bad"))]);
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("unknown --expert `oracle`"));
    assert!(!tmp.path().join("bad").exists());
}

/// Round 0 trains on the demonstrations; round 1 rolls that policy out, labels the states with
/// the expert and trains on the union. A second command with one more round keeps round 0's
/// work and adds round 1.
#[test]
fn dagger_adds_labelled_rollouts_and_goes_on_where_it_stopped() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let demos = tmp.path().join("demos");
    ok(&mimic(&["record", "--task", "transfer_cube", "--episodes", "3", "--no-images", "--out", s(&demos)]));
    let cfg = config(
        tmp.path(),
        "bc.toml",
        "dg",
        &demos,
        "held_out_fraction = 0.3\n[policy]\ntype = \"bc\"\nhidden = [32]\n[train]\nsteps = 40\nbatch_size = 32\nlog_every = 20\ncheckpoint_every = 40\neval_every = 40\n[eval]\nepisodes = 2\n[dagger]\nepisodes = 2\nbeta = 0.0\n",
    );
    let run = tmp.path().join("runs/dg");
    ok(&mimic(&["dagger", s(&cfg), "--rounds", "0"]));
    let summary = run.join("round_00/train_summary.json");
    let first = std::fs::metadata(&summary).expect("round 0 trained").modified().expect("mtime");
    assert!(!run.join("data").exists(), "no rollouts in round 0");
    let out = mimic(&["dagger", s(&cfg), "--rounds", "1"]);
    ok(&out);
    assert_eq!(std::fs::metadata(&summary).expect("kept").modified().expect("mtime"), first, "round 0 is not trained again");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("round 0: beta 0.000, 3 episodes") && stdout.contains("round 1: beta 0.000, 5 episodes"), "{stdout}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("dagger.json")).expect("dagger.json")).expect("JSON");
    let rounds = report["rounds"].as_array().expect("rounds");
    assert_eq!(rounds.len(), 2);
    assert_eq!((rounds[1]["episodes"].as_u64(), rounds[1]["frames"].as_u64(), rounds[1]["rollouts"].as_u64()), (Some(5), Some(2000), Some(2)));
    assert!(run.join("round_01/train_summary.json").is_file() && run.join("round_01/eval_sim.json").is_file() && run.join("dagger.svg").is_file());
    let data = LeRobotDataset::open(&run.join("data/round_01")).expect("round 1's data");
    let demo = LeRobotDataset::open(&demos).expect("demos");
    for e in 0..3 {
        assert_eq!(actions(&data, e), actions(&demo, e), "demonstration {e} is carried over");
    }
    for e in 3..5 {
        // beta 0: the learner acted on every step; the labels are the expert's for the states
        // the learner reached.
        assert_eq!(actions(&data, e), expert_labels(&data, AlohaTask::TransferCube, e), "rollout {e} is labelled by the expert");
    }
    // Every round holds out round 0's demonstration, not a share of the newest rollouts.
    let held = |round: &str| {
        let p: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join(round).join("policy.json")).expect("policy.json")).expect("JSON");
        p["held_out_episodes"].clone()
    };
    assert_eq!(held("round_00"), serde_json::json!([2]), "a third of 3 demonstrations: the last");
    assert_eq!(held("round_01"), held("round_00"), "round 1 holds out the same demonstration");
}

/// DAgger records camera rollouts at the demonstrations' size: a config that trains at another
/// size is refused before any work, naming the key.
#[test]
fn dagger_refuses_a_camera_policy_trained_at_another_size() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let demos = camera_demos(tmp.path(), "1");
    let cfg = config(tmp.path(), "act.toml", "dg", &demos, "image_size = [32, 32]\n[policy]\ntype = \"act\"\nbackbone = \"small\"\n[train]\nsteps = 2\n");
    let out = mimic(&["dagger", s(&cfg)]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("dataset.image_size is 32x32") && stderr.contains("observation.images.top"), "{stderr}");
    assert!(!tmp.path().join("runs").exists(), "nothing written");
}

/// A camera policy: the rollouts are rendered at the demonstrations' size and written as video
/// beside the carried-over demonstrations, and the next round trains on them.
#[test]
fn dagger_rolls_out_a_camera_policy_and_records_its_frames() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let demos = camera_demos(tmp.path(), "2");
    let cfg = config(
        tmp.path(),
        "cam.toml",
        "dgc",
        &demos,
        "held_out_episodes = [0]\n[policy]\ntype = \"bc\"\nhidden = [16]\ncameras = [\"top\"]\n[train]\nsteps = 10\nbatch_size = 8\nlog_every = 5\ncheckpoint_every = 10\neval_every = 10\n[eval]\nepisodes = 1\n[dagger]\nrounds = 1\nepisodes = 1\nbeta = 0.0\nrender_quality = \"draft\"\n",
    );
    let out = mimic(&["dagger", s(&cfg)]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("round 1: beta 0.000, 3 episodes (1200 frames)"));
    let data = LeRobotDataset::open(&tmp.path().join("runs/dgc/data/round_01")).expect("round 1's data");
    let demo = LeRobotDataset::open(&demos).expect("demos");
    let cam = "observation.images.top";
    let first = |ds: &LeRobotDataset, e: usize| ds.decode_frames(cam, &[ds.episodes()[e].from]).expect("decodes").remove(0);
    let rollout = first(&data, 2);
    assert_eq!((rollout.width, rollout.height), (64, 48), "rendered at the demonstrations' size");
    let spread = rollout.pixels.iter().map(|&p| i32::from(p)).max().unwrap_or(0) - rollout.pixels.iter().map(|&p| i32::from(p)).min().unwrap_or(0);
    assert!(spread > 50, "a rendered scene, not a blank frame (pixel range {spread})");
    // The demonstrations' frames are carried over as encoded: their video file is in round 1's
    // data unchanged, and the rollout's frames are in a file after it.
    assert_eq!(first(&data, 0), first(&demo, 0), "a demonstration's frame decodes as it did");
    let mp4 = |root: &Path, n: usize| std::fs::read(root.join(format!("videos/{cam}/chunk-000/file-{n:03}.mp4"))).expect("mp4");
    assert_eq!(mp4(&tmp.path().join("runs/dgc/data/round_01"), 0), mp4(&demos, 0));
    assert_eq!(data.episodes()[2].videos[cam].file, Path::new(&format!("videos/{cam}/chunk-000/file-001.mp4")));
    assert!(tmp.path().join("runs/dgc/round_01/train_summary.json").is_file());
}

/// A labelling expert DAgger cannot use is refused before any work, naming the config file.
#[test]
fn dagger_refuses_an_unknown_or_open_loop_expert() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let cfg = config(tmp.path(), "bad.toml", "dg", &tmp.path().join("demos"), "[policy]\ntype = \"bc\"\n[dagger]\ntask = \"transfer_cube\"\nexpert = \"oracle\"\n");
    let out = mimic(&["dagger", s(&cfg)]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains(&format!("{}: unknown dagger expert `oracle`", cfg.display())), "{stderr}");
    let out = mimic(&["dagger", s(&cfg), "--expert", "scripted"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("dagger expert `scripted`: the open-loop plan cannot label"), "{stderr}");
    assert!(!tmp.path().join("runs").exists(), "nothing written");
}

/// Takeover rollouts: the learner drives alone to a step in FROM..=TO, the expert takes over,
/// and only the expert's part is kept, only where it succeeds; a takeover range the episode
/// cannot hold, or one given beside beta, is refused before any work.
#[test]
fn dagger_takeover_keeps_the_experts_successful_part_of_each_rollout() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let demos = tmp.path().join("demos");
    ok(&mimic(&["record", "--task", "transfer_cube", "--episodes", "3", "--no-images", "--out", s(&demos)]));
    let rest = "held_out_episodes = [2]\n[policy]\ntype = \"bc\"\nhidden = [32]\n[train]\nsteps = 20\nbatch_size = 32\nlog_every = 10\ncheckpoint_every = 20\neval_every = 20\n[eval]\nepisodes = 1\n[dagger]\nrounds = 1\nepisodes = 3\n";
    let cfg = config(tmp.path(), "bc.toml", "tk", &demos, rest);
    for (args, says) in [
        (&["--takeover", "300:200"][..], "takeover 300..=200"),
        (&["--takeover", "100:400"][..], "takeover 100..=400"),
        (&["--takeover", "60:90", "--beta", "0.5"][..], "beta and takeover are two kinds of rollout"),
        (&["--takeover", "60"][..], "give the takeover steps as FROM:TO"),
        (&["--takeover", "60:90", "--expert", "hybrid"][..], "takeover needs the replanning expert"),
    ] {
        let out = mimic(&[&["dagger", s(&cfg)][..], args].concat());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && stderr.contains(says), "{args:?}: {stderr}");
        assert!(!tmp.path().join("runs").exists(), "{args:?}: nothing written");
    }
    let out = mimic(&["dagger", s(&cfg), "--takeover", "60:90"]);
    ok(&out);
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(tmp.path().join("runs/tk/dagger.json")).expect("dagger.json")).expect("JSON");
    let round = &report["rounds"][1];
    assert_eq!((round["beta"].as_f64(), round["rollouts"].as_u64()), (Some(0.0), Some(3)));
    let data = LeRobotDataset::open(&tmp.path().join("runs/tk/data/round_01")).expect("round 1's data");
    let kept = data.episodes().len() - 3;
    assert_eq!(round["rollout_successes"].as_u64(), Some(kept as u64), "every kept takeover succeeded, and only those are kept");
    assert!(kept >= 1, "the re-planning expert brings some takeover to success");
    let demo = LeRobotDataset::open(&demos).expect("demos");
    for e in 3..3 + kept {
        let ep = &data.episodes()[e];
        let len = ep.to - ep.from;
        assert!((310..=340).contains(&len), "takeover {e}: {len} frames, the expert's part from a step in 60..=90");
        let start = data.frames().vector("observation.state", ep.from).expect("state");
        let demo_at = demo.frames().vector("observation.state", demo.episodes()[0].from + 400 - len).expect("state");
        assert_ne!(start, demo_at, "takeover {e} starts where the learner drove, not on a demonstration");
    }
}
