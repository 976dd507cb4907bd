//! MPI jobs end to end: `mpirun -n 2 mimic ...` against one process. Data-parallel training
//! follows the one-process loss curve within 1e-5 (BC, and a camera ACT with dropout), a
//! sharded closed-loop evaluation gives the same per-episode results, a 2-rank recording writes
//! the same dataset byte for byte, a killed rank ends the job naming it with the last checkpoint
//! intact (and that checkpoint resumes in one process on the same curve), and errors name the
//! rank. Needs OpenMPI's `mpirun` (Debian's openmpi-bin, installed by scripts/bootstrap.sh).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn clean(c: &mut Command) -> &mut Command {
    c.env_remove("MIMIC_THIRD_PARTY").env_remove("MIMIC_LOG").env_remove("MIMIC_FAULT").env_remove("MIMIC_FAULT_RANK").env_remove("RAYON_NUM_THREADS")
}

/// One process, without any launcher.
fn mimic(args: &[&str]) -> Output {
    clean(&mut Command::new(env!("CARGO_BIN_EXE_mimic"))).args(args).output().expect("the mimic binary runs")
}

/// `mpirun -n RANKS mimic ARGS` with `env` passed to every rank; as root, OpenMPI needs its
/// two confirmations, and more ranks than cores need --oversubscribe.
fn mpirun(ranks: usize, env: &[(&str, &str)], args: &[&str]) -> Output {
    let mut c = Command::new("mpirun");
    clean(&mut c).env("OMPI_ALLOW_RUN_AS_ROOT", "1").env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1");
    c.args(["--oversubscribe", "-n", &ranks.to_string()]);
    for (k, v) in env {
        c.env(k, v).args(["-x", k]);
    }
    c.arg(env!("CARGO_BIN_EXE_mimic")).args(args);
    c.output().expect("mpirun runs (OpenMPI: scripts/bootstrap.sh installs openmpi-bin)")
}

fn ok(out: &Output, what: &str) -> String {
    assert!(out.status.success(), "{what}: {:?}\nstdout: {}\nstderr: {}", out.status, text(&out.stdout), text(&out.stderr));
    text(&out.stdout)
}

/// The training-loss rows of a run's metrics: (step, loss).
fn losses(run: &Path) -> Vec<(u64, f64)> {
    let body = std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics.jsonl");
    body.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| Some((v["step"].as_u64()?, v["loss"].as_f64()?)))
        .collect()
}

/// The largest relative difference between two loss curves of the same steps.
fn curve_gap(a: &[(u64, f64)], b: &[(u64, f64)]) -> f64 {
    assert_eq!(a.len(), b.len(), "the same number of logged steps");
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            assert_eq!(x.0, y.0, "the same steps");
            (x.1 - y.1).abs() / x.1.abs().max(1e-12)
        })
        .fold(0.0, f64::max)
}

fn particle_demos(dir: &Path) -> PathBuf {
    let data = dir.join("particle");
    ok(&mimic(&["record", "--task", "particle", "--dims", "2", "--episodes", "12", "--out", s(&data)]), "record particle");
    data
}

/// BC with dropout on the particle demos, a loss row every step.
fn bc_config(dir: &Path, data: &Path, steps: u64, checkpoint_every: u64) -> String {
    let p = dir.join("bc.toml");
    let body = format!(
        "[run]\nname = \"bc\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{}\"\nheld_out_episodes = [10, 11]\n[policy]\ntype = \"bc\"\nhidden = [32, 32]\ndropout = 0.1\n[train]\nsteps = {steps}\nbatch_size = 8\nlog_every = 1\ncheckpoint_every = {checkpoint_every}\neval_every = {checkpoint_every}\nkeep_last = 1000\n",
        dir.join("runs").display(),
        data.display()
    );
    std::fs::write(&p, body).expect("write config");
    s(&p).to_string()
}

/// Every file under `dir`, relative path and bytes, sorted.
fn tree(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(dir).expect("read_dir").map(|e| e.expect("entry")) {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.push((p.strip_prefix(root).expect("under root").display().to_string(), std::fs::read(&p).expect("read")));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

#[test]
fn two_ranks_train_bc_on_the_one_process_curve_and_evaluate_the_same_episodes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = particle_demos(tmp.path());
    let cfg = bc_config(tmp.path(), &data, 200, 100);
    ok(&mimic(&["train", &cfg, "--set", "run.name=one"]), "1 process");
    let two = mpirun(2, &[], &["train", &cfg, "--set", "run.name=two"]);
    let stderr = text(&two.stderr);
    ok(&two, "2 ranks");
    assert!(stderr.contains("on 2 ranks"), "rank 0 says the job's size: {stderr}");
    assert_eq!(stderr.matches("training bc").count(), 1, "only rank 0 reports: {stderr}");
    let runs = tmp.path().join("runs");
    let (a, b) = (losses(&runs.join("one")), losses(&runs.join("two")));
    assert_eq!(a.len(), 200);
    let gap = curve_gap(&a, &b);
    assert!(gap < 1e-5, "2 ranks follow the 1-process loss curve: largest relative gap {gap:e}");
    assert!(a[0].1 != a[199].1, "the curve moves");
    // Rank 0 alone wrote the run: one set of checkpoints, the same as one process's.
    let names = |r: &str| std::fs::read_dir(runs.join(r).join("checkpoints")).expect("checkpoints").count();
    assert_eq!(names("two"), names("one"));

    // IBC: uniform and local counter-examples, Langevin-refined ones, the gradient penalty and
    // dropout, all drawn per row.
    let ibc = tmp.path().join("ibc.toml");
    std::fs::write(
        &ibc,
        format!(
            "[run]\nname = \"ibc\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{}\"\nheld_out_episodes = [10, 11]\n[policy]\ntype = \"ibc\"\nwidth = 32\nblocks = 1\ncounter_examples = 16\nlocal_fraction = 0.25\ntrain_langevin_steps = 2\ngradient_penalty = 1.0\ndropout = 0.1\n[train]\nsteps = 100\nbatch_size = 8\nlog_every = 1\ncheckpoint_every = 100\n",
            runs.display(),
            data.display()
        ),
    )
    .expect("write config");
    ok(&mimic(&["train", s(&ibc), "--set", "run.name=ibc_one"]), "IBC, 1 process");
    ok(&mpirun(2, &[], &["train", s(&ibc), "--set", "run.name=ibc_two"]), "IBC, 2 ranks");
    let gap = curve_gap(&losses(&runs.join("ibc_one")), &losses(&runs.join("ibc_two")));
    assert!(gap < 1e-5, "IBC on 2 ranks follows the 1-process curve: largest relative gap {gap:e}");

    // Closed loop: the episodes split across ranks, the same per-episode results.
    let run = runs.join("one");
    let eval = |out: Output| -> serde_json::Value { serde_json::from_str(ok(&out, "eval sim").trim()).expect("JSON report") };
    let args = ["eval", "sim", "--task", "particle", "--dims", "2", "--episodes", "7", "--seed", "3", "--checkpoint", s(&run), "--json"];
    let (one, two) = (eval(mimic(&args)), eval(mpirun(2, &[], &args)));
    assert_eq!(two["episodes"], 7);
    assert_eq!(one["per_episode"], two["per_episode"], "per-episode results do not depend on the job's size");
    for key in ["success_rate", "success_ci95", "mean_max_reward", "reached_stage", "errors"] {
        assert_eq!(one[key], two[key], "{key}");
    }
}

#[test]
fn two_ranks_record_the_same_dataset_and_train_a_camera_act_on_the_one_process_curve() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (one, two) = (tmp.path().join("tc1"), tmp.path().join("tc2"));
    let rec = |out: &Path| ["record", "--task", "transfer_cube", "--episodes", "2", "--width", "64", "--height", "48", "--render-quality", "fast", "--out", s(out)].map(String::from);
    let a1 = rec(&one);
    let a2 = rec(&two);
    ok(&mimic(&a1.iter().map(String::as_str).collect::<Vec<_>>()), "record, 1 process");
    ok(&mpirun(2, &[], &a2.iter().map(String::as_str).collect::<Vec<_>>()), "record, 2 ranks");
    let (t1, t2) = (tree(&one), tree(&two));
    assert!(t1.iter().any(|(p, _)| p.ends_with(".mp4")), "a camera dataset: {:?}", t1.iter().map(|t| &t.0).collect::<Vec<_>>());
    assert_eq!(t1.iter().map(|t| &t.0).collect::<Vec<_>>(), t2.iter().map(|t| &t.0).collect::<Vec<_>>(), "the same files");
    for ((p, x), (_, y)) in t1.iter().zip(&t2) {
        assert!(x == y, "{p} differs between the 1-process and the 2-rank recording");
    }

    let cfg = tmp.path().join("act.toml");
    std::fs::write(
        &cfg,
        format!(
            "[run]\nname = \"act\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{}\"\nheld_out_episodes = [1]\n[policy]\ntype = \"act\"\nchunk_size = 8\nn_action_steps = 4\nbackbone = \"small\"\ndim_model = 32\nn_heads = 4\ndim_feedforward = 64\nn_encoder_layers = 1\nn_vae_encoder_layers = 1\nlatent_dim = 4\ndropout = 0.1\n[train]\nsteps = 200\nbatch_size = 4\nlog_every = 1\ncheckpoint_every = 200\neval_every = 100\n",
            tmp.path().join("runs").display(),
            one.display()
        ),
    )
    .expect("write config");
    ok(&mimic(&["train", s(&cfg), "--set", "run.name=one"]), "ACT, 1 process");
    ok(&mpirun(2, &[], &["train", s(&cfg), "--set", "run.name=two"]), "ACT, 2 ranks");
    let runs = tmp.path().join("runs");
    let (a, b) = (losses(&runs.join("one")), losses(&runs.join("two")));
    assert_eq!(a.len(), 200);
    let gap = curve_gap(&a, &b);
    assert!(gap < 1e-5, "a camera ACT (dropout, CVAE noise) on 2 ranks follows the 1-process curve: largest relative gap {gap:e}");
    let parts = std::fs::read_to_string(runs.join("two").join("metrics.jsonl")).expect("metrics");
    assert!(parts.contains("\"kld\"") && parts.contains("\"held_out_loss\""), "the loss parts and rank 0's held-out loss are logged");
}

#[test]
fn a_killed_rank_ends_the_job_naming_it_and_its_last_checkpoint_resumes_in_one_process() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = particle_demos(tmp.path());
    let cfg = bc_config(tmp.path(), &data, 200, 20);
    let out = mpirun(2, &[("MIMIC_FAULT", "train.step:kill@150"), ("MIMIC_FAULT_RANK", "1")], &["train", &cfg]);
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "the job fails when a rank dies: {stderr}");
    assert!(stderr.contains("rank 1"), "the launcher names the rank that died: {stderr}");
    let run = tmp.path().join("runs").join("bc");
    let ckpts = run.join("checkpoints");
    let mut kept: Vec<String> = std::fs::read_dir(&ckpts).expect("checkpoints").map(|e| e.expect("entry").file_name().to_string_lossy().into_owned()).collect();
    kept.sort();
    assert_eq!(kept.last().map(String::as_str), Some("step_00000140"), "the last checkpoint before the kill stays: {kept:?}");
    // The checkpoint does not depend on the job's size: one process continues it to the end,
    // on the curve of a run that was never interrupted.
    ok(&mimic(&["train", "--resume", s(&run)]), "resume in one process");
    ok(&mimic(&["train", &cfg, "--set", "run.name=straight"]), "uninterrupted");
    let (a, b) = (losses(&run), losses(&tmp.path().join("runs").join("straight")));
    let gap = curve_gap(&a, &b);
    assert!(gap < 1e-5, "killed at 150 on 2 ranks, resumed at 140 in one process: largest relative gap {gap:e}");
}

#[test]
fn errors_in_a_job_name_the_rank_and_end_every_rank() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = particle_demos(tmp.path());
    let cfg = bc_config(tmp.path(), &tmp.path().join("no-such-dataset"), 5, 5);
    let out = mpirun(2, &[], &["train", &cfg]);
    let stderr = text(&out.stderr);
    assert!(!out.status.success());
    // Each rank fails on its own; the first to abort ends the other, which may not get to say it.
    let named = stderr.lines().any(|l| (l.starts_with("rank 0 of 2: error: ") || l.starts_with("rank 1 of 2: error: ")) && l.contains("cannot open the dataset") && l.contains("no-such-dataset"));
    assert!(named, "an error line names its rank: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    // A global batch smaller than the job: refused before step 1, naming both numbers.
    let cfg = bc_config(tmp.path(), &data, 5, 5);
    let out = mpirun(3, &[], &["train", &cfg, "--set", "train.batch_size=2"]);
    let stderr = text(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("train.batch_size is 2 rows per step, fewer than the job's 3 ranks"), "{stderr}");
    assert!(!tmp.path().join("runs").join("bc").join("checkpoints").exists(), "no step ran");
}

/// `mimic dagger` on 2 ranks: rank 0 writes each round's data, the ranks train and evaluate it
/// together. Round 0 follows one process's curve; the rollouts of round 1 come from a policy that
/// differs from one process's in the last bits (a sum over ranks), and a closed loop makes such
/// differences visible, so round 1's data is checked for its shape and its carried-over demos.
#[test]
fn dagger_on_two_ranks_trains_together_and_writes_one_dataset() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let demos = tmp.path().join("demos");
    ok(&mimic(&["record", "--task", "transfer_cube", "--episodes", "3", "--no-images", "--out", demos.to_str().expect("utf-8")]), "record");
    let cfg = tmp.path().join("bc.toml");
    std::fs::write(
        &cfg,
        format!(
            "[run]\nname = \"dg\"\noutput_dir = \"{}\"\n[dataset]\npath = \"{}\"\nheld_out_episodes = [0]\n[policy]\ntype = \"bc\"\nhidden = [16]\n[train]\nsteps = 20\nbatch_size = 16\nlog_every = 5\ncheckpoint_every = 20\neval_every = 20\n[eval]\nepisodes = 2\n[dagger]\nrounds = 1\nepisodes = 2\nbeta = 0.5\n",
            tmp.path().join("runs").display(),
            demos.display()
        ),
    )
    .expect("config");
    let c = cfg.to_str().expect("utf-8");
    ok(&mimic(&["dagger", c, "--set", "run.name=one"]), "one process");
    let stdout = ok(&mpirun(2, &[], &["dagger", c, "--set", "run.name=two"]), "two ranks");
    assert_eq!(stdout.matches("round 1: beta 0.500, 5 episodes (2000 frames)").count(), 1, "rank 0 alone reports: {stdout}");
    let (one, two) = (tmp.path().join("runs/one"), tmp.path().join("runs/two"));
    let gap = curve_gap(&losses(&one.join("round_00")), &losses(&two.join("round_00")));
    assert!(gap < 1e-5, "round 0 on 2 ranks follows 1 process (largest relative gap {gap:e})");
    let actions = |root: &Path| {
        let ds = mimic_data::LeRobotDataset::open(&root.join("data/round_01")).expect("round 1's data");
        assert_eq!(ds.episodes().len(), 5, "{}: 3 demos and 2 rollouts", root.display());
        (0..ds.len()).map(|r| ds.frames().vector("action", r).expect("row").to_vec()).collect::<Vec<_>>()
    };
    let (a, b) = (actions(&one), actions(&two));
    assert!(a[..1200] == b[..1200], "the demonstrations are carried over the same way");
    assert!(two.join("round_01/train_summary.json").is_file() && two.join("round_01/eval_sim.json").is_file() && two.join("dagger.svg").is_file());
}
