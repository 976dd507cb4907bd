//! The scripted experts succeed in closed loop, and episodes are deterministic.

use mimic_core::policy::Policy;
use mimic_sim::aloha::{AlohaEnv, AlohaTask};
use mimic_sim::eval::{EvalConfig, evaluate};
use mimic_sim::expert::{ScriptedPolicy, scripted_actions};

fn run(task: AlohaTask, episodes: usize) -> mimic_sim::eval::EvalReport {
    let cfg = EvalConfig { episodes, workers: 2, ..EvalConfig::new(task) };
    evaluate(&cfg, || Ok(Box::new(ScriptedPolicy::new(task)) as Box<dyn Policy>), |_, _| {}).expect("evaluates")
}

#[test]
fn scripted_transfer_cube_succeeds() {
    let r = run(AlohaTask::TransferCube, 6);
    eprintln!("transfer cube: {:?}", r.per_episode.iter().map(|e| e.max_reward).collect::<Vec<_>>());
    assert_eq!(r.errors, 0);
    assert_eq!(r.success_rate, 1.0, "success {}", r.success_rate);
    assert!(r.reached_stage[0] >= r.reached_stage[3]);
}

/// The insertion plan ends 5 mm deeper than the reference's (`INSERTION_END_OFFSET`): replayed
/// in joint space under MuJoCo 3.x the reference's plan leaves the peg just outside the socket.
#[test]
fn scripted_insertion_succeeds() {
    let task = AlohaTask::Insertion;
    let r = run(task, 6);
    eprintln!("insertion: {:?}", r.per_episode.iter().map(|e| e.max_reward).collect::<Vec<_>>());
    assert_eq!(r.errors, 0);
    assert_eq!(r.reached_stage[1], 1.0, "every episode lifts peg and socket");
    assert!(r.success_rate >= 5.0 / 6.0, "success {}", r.success_rate);
    // The plan itself succeeds in the twin.
    let mut twin = mimic_sim::aloha::EndEffectorTwin::new(task).expect("twin");
    for i in 0..3 {
        let objects = task.sample_objects(mimic_sim::eval::eval_seed(0, i));
        twin.reset(&objects);
        let (l, rt) = mimic_sim::expert::plan(task, &objects);
        let mut best = 0;
        for t in 0..400 {
            twin.step(&mimic_sim::expert::interpolate(&l, t), &mimic_sim::expert::interpolate(&rt, t)).expect("step");
            best = best.max(twin.reward());
        }
        assert_eq!(best, 4, "episode {i}: the twin inserts the peg");
    }
}

#[test]
fn replaying_actions_from_the_same_seed_reproduces_the_states() {
    let task = AlohaTask::TransferCube;
    let objects = task.sample_objects(17);
    assert_eq!(objects, task.sample_objects(17), "a seed fixes the object pose");
    assert_ne!(objects, task.sample_objects(18));
    let actions = scripted_actions(task, &objects).expect("plans");
    let roll = || {
        let mut env = AlohaEnv::new(task, &[], 64, 48).expect("env");
        let mut states = vec![env.reset(17).expect("reset").state];
        for a in &actions[..120] {
            states.push(env.step(a).expect("step").obs.state);
        }
        states
    };
    assert_eq!(roll(), roll());
}

/// A policy that fails in its first episode (an error, then NaN actions) and acts like the expert after.
struct Flaky {
    inner: ScriptedPolicy,
    calls: usize,
    episodes: usize,
}

impl Policy for Flaky {
    fn name(&self) -> String {
        "flaky".into()
    }
    fn reset(&mut self) {
        self.episodes += 1;
        self.inner.reset();
    }
    fn act(&mut self, obs: &mimic_core::policy::Observation) -> Result<Vec<f32>, mimic_core::policy::PolicyError> {
        self.calls += 1;
        match self.episodes {
            1 if self.calls == 3 => Err(mimic_core::policy::PolicyError("boom".into())),
            2 => Ok(vec![f32::NAN; 14]),
            _ => self.inner.act(obs),
        }
    }
}

#[test]
fn a_failing_episode_is_reported_and_the_evaluation_goes_on() {
    let task = AlohaTask::TransferCube;
    let cfg = EvalConfig { episodes: 3, workers: 1, ..EvalConfig::new(task) };
    let r = evaluate(&cfg, || Ok(Box::new(Flaky { inner: ScriptedPolicy::new(task), calls: 0, episodes: 0 }) as Box<dyn Policy>), |_, _| {})
        .expect("evaluates");
    assert_eq!(r.episodes, 3);
    assert_eq!(r.errors, 2);
    let e0 = r.per_episode[0].error.as_deref().expect("episode 0 failed");
    assert!(e0.contains("policy error: boom"), "{e0}");
    assert_eq!(r.per_episode[0].steps, 2);
    let e1 = r.per_episode[1].error.as_deref().expect("episode 1 failed");
    assert!(e1.contains("invalid action"), "{e1}");
    assert!(r.per_episode[2].success && r.per_episode[2].error.is_none());
    assert!((r.success_rate - 1.0 / 3.0).abs() < 1e-12);
}

/// The hybrid expert gives the open-loop plan's actions while the episode stays on the plan (all
/// of an unperturbed episode), and re-plans from the step a push moves the cube off it.
#[test]
fn the_hybrid_expert_acts_as_the_plan_until_the_state_leaves_it() {
    use mimic_sim::hybrid::HybridExpert;
    let task = AlohaTask::TransferCube;
    let mut env = AlohaEnv::new(task, &[], 0, 0).expect("env");
    let mut scripted = ScriptedPolicy::new(task);
    let mut hybrid = HybridExpert::new(task);
    for push in [false, true] {
        scripted.reset();
        hybrid.reset();
        let mut obs = env.reset(5).expect("reset");
        let mut success = false;
        for t in 0..400 {
            let action = hybrid.act(&obs).expect("the hybrid expert acts");
            let planned = scripted.act(&obs).expect("the plan acts");
            if hybrid.left_plan_at().is_none() {
                assert_eq!(action, planned, "on the plan at step {t}");
            }
            if push && t == 60 {
                assert_ne!(action, planned, "re-planned for the pushed cube");
            }
            let step = env.step(&action).expect("step");
            obs = step.obs;
            if push && t + 1 == 60 {
                obs = env.move_object([0.03, 0.0]).expect("moves").expect("the cube rests on the table at step 60");
            }
            if step.terminated {
                success = true;
                break;
            }
        }
        assert!(success, "the hybrid expert succeeds (pushed: {push})");
        assert_eq!(hybrid.left_plan_at(), push.then_some(60), "it leaves the plan exactly when the cube is pushed");
        assert_eq!(hybrid.off_plan_steps() > 0, push);
    }
}
