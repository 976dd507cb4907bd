//! The application library used as a library: specs built in code (and from JSON, as Python
//! builds them), a config given as a table, progress collected, errors naming the key.

use mimic::progress::Collect;
use mimic::{ConfigSource, Ctx, RecordSpec, TaskSpec, TrainSpec};

fn particle_demos(dir: &std::path::Path, ctx: &Ctx<'_>) -> std::path::PathBuf {
    let spec = RecordSpec { task: TaskSpec { task: "particle".into(), ..TaskSpec::default() }, episodes: 6, seed: 3, out: dir.join("demos"), ..RecordSpec::default() };
    let report = mimic::record(&spec, ctx).expect("record");
    assert_eq!((report.episodes, report.kept), (6, 6), "the particle expert succeeds: {report:?}");
    assert!(report.frames > 0);
    report.dataset.expect("rank 0 writes the dataset")
}

fn bc_table(runs: &std::path::Path, data: &std::path::Path, policy_extra: &str) -> toml::Table {
    format!(
        "[run]\nname = \"bc\"\nseed = 1\noutput_dir = \"{}\"\n[dataset]\npath = \"{}\"\nheld_out_fraction = 0.2\n[policy]\ntype = \"bc\"\nhidden = [16]\n{policy_extra}\n[train]\nsteps = 5\nbatch_size = 8\nlog_every = 5\ncheckpoint_every = 5\neval_every = 5\n",
        runs.display(),
        data.display()
    )
    .parse()
    .expect("TOML")
}

#[test]
fn record_then_train_from_a_table_with_progress_collected() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let said = Collect::default();
    let ctx = Ctx::new(&said);
    let data = particle_demos(tmp.path(), &ctx);
    let runs = tmp.path().join("runs");
    let spec = TrainSpec { config: Some(ConfigSource::Table(bc_table(&runs, &data, ""))), ..TrainSpec::default() };
    let report = mimic::train(&spec, &ctx).expect("train");
    assert_eq!(report.run_dir, runs.join("bc"));
    assert!(!report.interrupted);
    assert_eq!(report.summary["steps"], 5, "{}", report.summary);
    assert!(report.run_dir.join("train_summary.json").is_file());
    let lines = said.0.lock().expect("lock").clone();
    assert!(lines.iter().any(|l| l.starts_with("expert success: 6/6")), "{lines:?}");
    assert!(lines.iter().any(|l| l.starts_with("training bc on ") && l.contains("5 steps of 8")), "{lines:?}");
    // The trained policy loads through the one loader of every checkpoint kind.
    let mut policy = mimic::load_policy(&report.run_dir, &[]).expect("load");
    let obs = mimic_core::policy::Observation { state: vec![0.1; 4], environment_state: Some(vec![0.5; 4]), ..Default::default() };
    let action = policy.act(&obs).expect("act");
    assert!(action.len() == 2 && action.iter().all(|a| a.is_finite()), "{action:?}");
}

#[test]
fn a_bad_key_in_a_table_names_the_key_and_writes_nothing() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let ctx = Ctx::new(&mimic::Silent);
    let data = particle_demos(tmp.path(), &ctx);
    let runs = tmp.path().join("runs");
    let spec = TrainSpec { config: Some(ConfigSource::Table(bc_table(&runs, &data, "hiden = [8]"))), ..TrainSpec::default() };
    let err = mimic::error_chain(&mimic::train(&spec, &ctx).expect_err("an unknown key"));
    assert!(err.contains("the config table") && err.contains("policy.hiden") && err.contains("unknown key"), "{err}");
    assert!(!runs.exists(), "nothing written");
}

#[test]
fn specs_read_from_json_as_python_writes_them_with_the_commands_defaults() {
    let spec: RecordSpec = serde_json::from_str(r#"{"task": "insertion", "out": "x"}"#).expect("JSON");
    assert_eq!(spec.task.task, "insertion");
    assert_eq!((spec.episodes, spec.width, spec.height, spec.workers), (50, 640, 480, 1));
    assert_eq!(spec.cameras, vec!["top".to_string()]);
    let err = serde_json::from_str::<RecordSpec>(r#"{"task": "insertion", "episode": 3}"#).expect_err("unknown field").to_string();
    assert!(err.contains("episode"), "{err}");
    let t: TrainSpec = serde_json::from_str(r#"{"config": {"run": {"name": "r"}}, "overrides": ["train.steps=3"]}"#).expect("JSON");
    assert!(matches!(t.config, Some(ConfigSource::Table(_))));
    let t: TrainSpec = serde_json::from_str(r#"{"config": "configs/bc_transfer_cube.toml"}"#).expect("JSON");
    assert!(matches!(t.config, Some(ConfigSource::Path(_))));
    let e: mimic::EvalSimSpec = serde_json::from_str(r#"{"task": "particle", "policy": "scripted"}"#).expect("JSON");
    assert_eq!((e.episodes, e.workers, e.device.as_str(), e.video_episodes), (50, 1, "cpu", 2));
}
