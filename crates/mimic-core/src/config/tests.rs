use super::*;

const MINIMAL: &str = r#"
[run]
name = "t"

[dataset]
path = "datasets/x"

[policy]
type = "bc"
"#;

fn err(text: &str, overrides: &[&str]) -> ConfigError {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    parse(text, "exp.toml", &o).expect_err("config should be rejected")
}

fn ok(text: &str, overrides: &[&str]) -> Experiment {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    match parse(text, "exp.toml", &o) {
        Ok(e) => e,
        Err(e) => panic!("config should be accepted: {e}"),
    }
}

fn invalid_parts(e: ConfigError) -> (String, String, String) {
    match e {
        ConfigError::Invalid { origin, key, reason } => (origin, key, reason),
        other => panic!("expected an Invalid error, got {other}"),
    }
}

#[test]
fn minimal_config_gets_the_defaults() {
    let e = ok(MINIMAL, &[]);
    assert_eq!(e.run.name, "t");
    assert_eq!(e.run.seed, 0);
    assert_eq!(e.run.device, Device::Cpu);
    for (text, d) in [("cpu", Device::Cpu), ("cuda", Device::Cuda(0)), ("cuda:3", Device::Cuda(3)), ("wgpu", Device::Wgpu), ("vulkan", Device::Vulkan)] {
        assert_eq!(Device::parse(text), Ok(d));
        assert_eq!(Device::parse(&d.name()), Ok(d), "{text} round-trips");
    }
    assert_eq!(e.run_dir(), std::path::Path::new("checkpoints/t"));
    assert_eq!(e.dataset.split, EpisodeSplit::HeldOutFraction(0.1));
    assert_eq!(e.dataset.image_size, None);
    let PolicyConfig::Bc(bc) = &e.policy else { panic!("a bc policy") };
    assert_eq!(bc.hidden, vec![256, 256]);
    assert_eq!(bc.loss, RegressionLoss::Mse);
    assert_eq!(e.train.steps, 10_000);
    assert_eq!(e.train.batch_size, 64);
    assert_eq!(e.train.augment_shift, 0, "no image augmentation unless asked");
    assert_eq!(e.train.ema_decay, None, "no weight average unless asked");
    assert_eq!(e.train.schedule, Schedule::Constant);
    let Optimizer::AdamW(o) = &e.train.optimizer;
    assert_eq!(o.lr, 1e-4);
    assert_eq!(o.betas, (0.9, 0.999));
    assert_eq!(e.eval.episodes, 50);
}

#[test]
fn misspelled_key_is_named_with_its_path() {
    let text = format!("{MINIMAL}\n[train]\nstpes = 5\n");
    let (origin, key, reason) = invalid_parts(err(&text, &[]));
    assert_eq!(origin, "exp.toml");
    assert_eq!(key, "train.stpes");
    assert!(reason.starts_with("unknown key"), "{reason}");
    assert!(reason.contains("steps"), "the reason lists the known keys: {reason}");
}

#[test]
fn misspelled_key_inside_policy_and_nested_tables() {
    let text = MINIMAL.replace("type = \"bc\"", "type = \"bc\"\nhiden = [3]");
    let (_, key, _) = invalid_parts(err(&text, &[]));
    assert_eq!(key, "policy.hiden");

    let text = format!("{MINIMAL}\n[train.optimizer]\ntype = \"adamw\"\nlearning_rate = 0.1\n");
    let (_, key, _) = invalid_parts(err(&text, &[]));
    assert_eq!(key, "train.optimizer.learning_rate");

    let text = format!("{MINIMAL}\n[extra]\na = 1\n");
    let (_, key, _) = invalid_parts(err(&text, &[]));
    assert_eq!(key, "extra");
}

#[test]
fn wrong_type_names_the_key() {
    let text = format!("{MINIMAL}\n[train]\nsteps = \"many\"\n");
    let (_, key, reason) = invalid_parts(err(&text, &[]));
    assert_eq!(key, "train.steps");
    assert!(reason.contains("string"), "{reason}");
}

#[test]
fn unknown_policy_type_is_rejected() {
    let text = MINIMAL.replace("\"bc\"", "\"transformer9000\"");
    let (_, key, reason) = invalid_parts(err(&text, &[]));
    assert_eq!(key, "policy.type");
    assert!(reason.contains("transformer9000") && reason.contains("bc"), "{reason}");
}

#[test]
fn missing_sections_and_keys() {
    let text = MINIMAL.replace("[dataset]\npath = \"datasets/x\"\n", "");
    let (_, key, reason) = invalid_parts(err(&text, &[]));
    assert_eq!(key, "dataset");
    assert_eq!(reason, "required key is missing");

    let text = MINIMAL.replace("type = \"bc\"", "");
    let (_, key, reason) = invalid_parts(err(&text, &[]));
    assert_eq!(key, "policy");
    assert!(reason.contains("type"), "{reason}");
}

#[test]
fn invalid_values_are_explained() {
    let cases: &[(&str, &str, &str)] = &[
        ("train.steps=0", "train.steps", "greater than 0"),
        ("train.batch_size=-3", "train.batch_size", "greater than 0"),
        ("train.optimizer.lr=-1.0", "train.optimizer.lr", "greater than 0"),
        ("train.optimizer.betas=[0.9]", "train.optimizer.betas", "two numbers"),
        ("train.grad_clip_norm=nan", "train.grad_clip_norm", "finite"),
        ("dataset.held_out_fraction=1.5", "dataset.held_out_fraction", "[0, 1)"),
        ("dataset.image_size=[120]", "dataset.image_size", "[height, width]"),
        ("dataset.image_size=[0, 160]", "dataset.image_size", "1..=4096"),
        ("run.device=tpu", "run.device", "unknown device `tpu`, expected `cpu`, `cuda`, `cuda:N`, `wgpu` or `vulkan`"),
        ("run.device=\"cuda:x\"", "run.device", "unknown device `cuda:x`"),
        ("run.name=a/b", "run.name", "plain folder name"),
        ("policy.loss=huber", "policy.loss", "`mse`, `l1`"),
        ("policy.activation=tanh", "policy.activation", "`relu`"),
        ("policy.hidden=[64, 0]", "policy.hidden", "greater than 0"),
        ("eval.workers=0", "eval.workers", "greater than 0"),
        ("train.augment_shift=-1", "train.augment_shift", "must not be negative"),
        ("train.augment_shift=65", "train.augment_shift", "more than 64"),
        ("train.augment_shift=2", "train.augment_shift", "this bc policy reads none (policy.cameras is empty)"),
        ("train.ema_decay=1.0", "train.ema_decay", "not between 0 and 1"),
        ("train.ema_decay=0", "train.ema_decay", "not between 0 and 1"),
        ("train.ema_decay=-0.5", "train.ema_decay", "not between 0 and 1"),
    ];
    for (set, key, needle) in cases {
        let (origin, k, reason) = invalid_parts(err(MINIMAL, &[set]));
        assert_eq!(&k, key, "for --set {set}");
        assert_eq!(origin, format!("--set {set}"), "the override is named as the origin");
        assert!(reason.contains(needle), "--set {set}: {reason}");
    }
}

#[test]
fn optimizer_and_schedule_type_may_be_left_out() {
    let e = ok(MINIMAL, &["train.optimizer.lr=3e-4"]);
    let Optimizer::AdamW(o) = &e.train.optimizer;
    assert_eq!(o.lr, 3e-4);
    let text = format!("{MINIMAL}\n[train.schedule]\n");
    assert_eq!(ok(&text, &[]).train.schedule, Schedule::Constant);
    // A schedule key that belongs to another variant is still an unknown key.
    let (_, key, _) = invalid_parts(err(MINIMAL, &["train.schedule.warmup_steps=3"]));
    assert_eq!(key, "train.schedule.warmup_steps");
    let (_, key, reason) = invalid_parts(err(MINIMAL, &["train.optimizer.type=sgd"]));
    assert_eq!(key, "train.optimizer.type");
    assert!(reason.contains("adamw"), "{reason}");
}

#[test]
fn a_wrong_type_inside_every_tagged_variant_names_the_exact_key() {
    for (sets, key) in [
        (&["policy.chunk_size=\"ten\""][..], "policy.chunk_size"),
        (&["train.optimizer.lr=abc"][..], "train.optimizer.lr"),
        (&["train.schedule.type=constant", "train.schedule.min_lr=0.1"][..], "train.schedule.min_lr"),
        (&["train.schedule.type=warmup_cosine", "train.schedule.warmup_steps=x"][..],
            "train.schedule.warmup_steps"),
    ] {
        let (origin, k, reason) = invalid_parts(err(MINIMAL, sets));
        assert_eq!(k, key, "{sets:?}: {reason}");
        assert_eq!(origin, format!("--set {}", sets[sets.len() - 1]), "{sets:?}");
    }
}

#[test]
fn split_rules() {
    let e = ok(MINIMAL, &["dataset.held_out_episodes=[8, 9]"]);
    assert_eq!(
        e.dataset.split,
        EpisodeSplit::Explicit { train: None, held_out: vec![8, 9] }
    );
    let e = ok(
        MINIMAL,
        &["dataset.held_out_episodes=[8, 9]", "dataset.train_episodes=[0, 1, 2]"],
    );
    assert_eq!(
        e.dataset.split,
        EpisodeSplit::Explicit { train: Some(vec![0, 1, 2]), held_out: vec![8, 9] }
    );
    let (_, key, reason) = invalid_parts(err(
        MINIMAL,
        &["dataset.held_out_episodes=[1, 2]", "dataset.train_episodes=[0, 1]"],
    ));
    assert_eq!(key, "dataset.train_episodes");
    assert!(reason.contains("episode 1"), "{reason}");
    let (_, key, _) = invalid_parts(err(
        MINIMAL,
        &["dataset.held_out_episodes=[1]", "dataset.held_out_fraction=0.2"],
    ));
    assert_eq!(key, "dataset.held_out_fraction");
    let (_, key, _) = invalid_parts(err(MINIMAL, &["dataset.train_episodes=[0]"]));
    assert_eq!(key, "dataset.train_episodes");
    let (_, key, reason) = invalid_parts(err(MINIMAL, &["dataset.held_out_episodes=[3, 3]"]));
    assert_eq!(key, "dataset.held_out_episodes");
    assert!(reason.contains("twice"), "{reason}");
}

#[test]
fn schedule_is_checked_and_computed() {
    let e = ok(
        MINIMAL,
        &[
            "train.steps=100",
            "train.schedule.type=warmup_cosine",
            "train.schedule.warmup_steps=10",
            "train.schedule.min_lr=1e-6",
        ],
    );
    let s = &e.train.schedule;
    assert_eq!(*s, Schedule::WarmupCosine { warmup_steps: 10, min_lr: 1e-6 });
    let lr = 1e-4;
    assert!((s.lr_at(lr, 0, 100) - 1e-5).abs() < 1e-12, "warmup starts at lr/warmup");
    assert!((s.lr_at(lr, 9, 100) - lr).abs() < 1e-12, "warmup ends at the peak");
    assert!((s.lr_at(lr, 10, 100) - lr).abs() < 1e-12, "cosine starts at the peak");
    let mid = s.lr_at(lr, 55, 100);
    assert!((mid - (1e-6 + 0.5 * (lr - 1e-6))).abs() < 1e-12, "half way is the midpoint: {mid}");
    assert!((s.lr_at(lr, 100, 100) - 1e-6).abs() < 1e-12, "ends at min_lr");

    let (_, key, _) = invalid_parts(err(
        MINIMAL,
        &["train.steps=10", "train.schedule.type=warmup_cosine", "train.schedule.warmup_steps=10"],
    ));
    assert_eq!(key, "train.schedule.warmup_steps");
    let (_, key, _) = invalid_parts(err(
        MINIMAL,
        &["train.schedule.type=warmup_cosine", "train.schedule.min_lr=1.0"],
    ));
    assert_eq!(key, "train.schedule.min_lr");
    assert_eq!(Schedule::Constant.lr_at(0.3, 7, 10), 0.3);
}

#[test]
fn overrides_replace_file_values_and_create_sections() {
    let text = format!("{MINIMAL}\n[train]\nsteps = 5\n");
    let e = ok(&text, &["train.steps=7", "run.name=other", "eval.episodes=3", "run.seed=42"]);
    assert_eq!(e.train.steps, 7);
    assert_eq!(e.run.name, "other");
    assert_eq!(e.eval.episodes, 3);
    assert_eq!(e.run.seed, 42);
    // A bare word is taken as a string, a quoted one too.
    let e = ok(MINIMAL, &["dataset.path=datasets/my data", "policy.loss=\"l1\""]);
    assert_eq!(e.dataset.path, std::path::Path::new("datasets/my data"));
    let PolicyConfig::Bc(bc) = &e.policy else { panic!("a bc policy") };
    assert_eq!(bc.loss, RegressionLoss::L1);
}

#[test]
fn malformed_overrides() {
    let text = format!("{MINIMAL}\n[train.optimizer]\ntype = \"adamw\"\n");
    for (arg, needle) in [
        ("train.steps", "section.key=value"),
        ("steps=3", "dotted path"),
        ("train..steps=3", "dotted path"),
        ("run.name.first=x", "is a value"),
        ("train.optimizer=3", "is a section"),
    ] {
        match err(&text, &[arg]) {
            ConfigError::Override { arg: a, reason } => {
                assert_eq!(a, arg);
                assert!(reason.contains(needle), "--set {arg}: {reason}");
            }
            other => panic!("--set {arg}: expected an override error, got {other}"),
        }
    }
    // An unknown key set from the command line is blamed on the override.
    let (origin, key, _) = invalid_parts(err(MINIMAL, &["train.stepz=3"]));
    assert_eq!(origin, "--set train.stepz=3");
    assert_eq!(key, "train.stepz");
}

#[test]
fn syntax_errors_name_the_file_and_line() {
    match err("[run\nname = 1", &[]) {
        ConfigError::Syntax { file, message } => {
            assert_eq!(file, "exp.toml");
            assert!(message.contains("line 1"), "{message}");
        }
        other => panic!("expected a syntax error, got {other}"),
    }
}

#[test]
fn resolved_toml_round_trips() {
    let e = ok(
        MINIMAL,
        &[
            "train.schedule.type=warmup_cosine",
            "train.schedule.warmup_steps=100",
            "train.grad_clip_norm=10.0",
            "dataset.image_size=[120, 160]",
            "dataset.held_out_episodes=[4]",
        ],
    );
    let text = e.to_toml();
    assert!(text.contains("warmup_cosine") && text.contains("grad_clip_norm = 10.0"), "{text}");
    let again = ok(&text, &[]);
    assert_eq!(again, e);
    assert_eq!(again.to_toml(), text);
}

#[test]
fn load_names_a_missing_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("nope.toml");
    let e = load(&path, &[]).expect_err("missing file");
    let msg = e.to_string();
    assert!(msg.contains("nope.toml") && msg.contains("cannot read"), "{msg}");
}

#[test]
fn promp_policy_variant() {
    let text = MINIMAL.replace("type = \"bc\"", "type = \"promp\"\nn_basis = 25");
    let e = ok(&text, &[]);
    let PolicyConfig::Promp(p) = &e.policy else { panic!("a promp policy") };
    assert_eq!((p.n_basis, p.object_context), (25, true));
    assert_eq!(e.policy.type_name(), "promp");
    let (_, key, _) = invalid_parts(err(&text, &["policy.n_basis=0"]));
    assert_eq!(key, "policy.n_basis");
    let (_, key, _) = invalid_parts(err(&text, &["policy.hidden=[3]"]));
    assert_eq!(key, "policy.hidden", "bc keys are unknown to promp");
}

#[test]
fn differences_name_each_changed_key() {
    let a = ok(MINIMAL, &[]);
    assert!(differences(&a, &ok(MINIMAL, &[])).is_empty(), "a config equals itself");
    let b = ok(MINIMAL, &["train.optimizer.lr=0.5", "train.steps=77"]);
    let d = differences(&a, &b);
    let keys: Vec<&str> = d.iter().map(|d| d.key.as_str()).collect();
    assert_eq!(keys, ["train.optimizer.lr", "train.steps"]);
    assert_eq!(d[1].after, Some(toml::Value::Integer(77)));
    assert!(d[0].to_string().starts_with("train.optimizer.lr ("), "{}", d[0]);
    // A default written out explicitly is no difference.
    let explicit = format!("{MINIMAL}\n[train]\nsteps = {}\n", a.train.steps);
    assert!(differences(&a, &ok(&explicit, &[])).is_empty());
}

/// Every size that allocates has a stated bound (`limits`), checked before any model exists.
#[test]
fn model_sizes_have_bounds() {
    let cases: &[(&str, &str, &str)] = &[
        ("policy.hidden=[64, 1048576]", "policy.hidden", "layer 1: 1048576 is above the largest supported 65536"),
        ("policy.hidden=[65536, 65536, 65536]", "policy.hidden", "above the largest supported 1073741824"),
        ("policy.chunk_size=100000", "policy.chunk_size", "100000 is above the largest supported 16384"),
    ];
    for (set, key, needle) in cases {
        let (_, k, reason) = invalid_parts(err(MINIMAL, &[set]));
        assert_eq!(&k, key, "for --set {set}");
        assert!(reason.contains(needle), "--set {set}: {reason}");
    }
    let act = MINIMAL.replace("type = \"bc\"", "type = \"act\"\ncameras = [\"top\"]");
    for (set, key, needle) in [
        ("policy.dim_model=1048576", "policy.dim_model", "1048576 is above the largest supported 65536"),
        ("policy.n_encoder_layers=100000", "policy.n_encoder_layers", "above the largest supported 256"),
        ("policy.dim_feedforward=65536", "policy.dim_model", "weights, above the largest supported"),
    ] {
        let text = if set.contains("dim_feedforward") { format!("{act}\ndim_model = 65536\nn_heads = 8\n") } else { act.clone() };
        let (_, k, reason) = invalid_parts(err(&text, &[set]));
        assert_eq!(k, key, "for --set {set}: {reason}");
        assert!(reason.contains(needle), "--set {set}: {reason}");
    }
    let ibc = MINIMAL.replace("type = \"bc\"", "type = \"ibc\"");
    let (_, k, reason) = invalid_parts(err(&ibc, &["policy.width=70000"]));
    assert_eq!((k.as_str(), reason.as_str()), ("policy.width", "70000 is above the largest supported 65536"));
}

#[test]
fn act_backbone_norm_is_checked_and_resolved() {
    let act = "[run]\nname = \"t\"\n\n[dataset]\npath = \"datasets/x\"\n\n[policy]\ntype = \"act\"\n";
    let default = ok(act, &[]);
    match &default.policy {
        PolicyConfig::Act(p) => assert_eq!(p.backbone_norm, "frozen_batch_norm"),
        other => panic!("expected ACT, got {other:?}"),
    }
    assert!(!default.to_toml().contains("backbone_norm"), "the default is not written out");
    let group = ok(act, &["policy.backbone_norm=group_norm"]);
    match &group.policy {
        PolicyConfig::Act(p) => assert_eq!(p.backbone_norm, "group_norm"),
        other => panic!("expected ACT, got {other:?}"),
    }
    let text = group.to_toml();
    assert!(text.contains("backbone_norm = \"group_norm\""), "{text}");
    assert_eq!(ok(&text, &[]), group, "the resolved config reads back the same");
    let (_, key, reason) = invalid_parts(err(act, &["policy.backbone_norm=batch_norm"]));
    assert_eq!(key, "policy.backbone_norm");
    assert!(reason.contains("unknown value `batch_norm`") && reason.contains("`group_norm`"), "{reason}");
}
