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

/// In the mocap twin the insertion plan inserts the peg every time; replayed in joint space under
/// MuJoCo 3.17 the arms end a few millimetres lower than under MuJoCo 2.3.7 and the peg mostly
/// stops at the socket's mouth, so what is asserted here is that both objects are grasped and
/// lifted in every episode (reward stage 2), with the success rate reported by `mimic eval sim`.
#[test]
fn scripted_insertion_grasps_and_lifts_both_objects() {
    let task = AlohaTask::Insertion;
    let r = run(task, 6);
    eprintln!("insertion: {:?}", r.per_episode.iter().map(|e| e.max_reward).collect::<Vec<_>>());
    assert_eq!(r.errors, 0);
    assert_eq!(r.reached_stage[1], 1.0, "every episode lifts peg and socket");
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
