//! Scripted experts: waypoint trajectories in the end-effector twin, replayed in joint space.
//!
//! As the reference `_scripted` datasets were made: the trajectory is planned from the object
//! poses at reset, run in the mocap twin (poses and grippers interpolated linearly between
//! waypoints, quaternions by plain lerp), and the twin's joint positions (grippers replaced by
//! the commanded gripper) become the joint-space actions.

use mimic_core::policy::{Action, Observation, Policy, PolicyError};

pub use crate::aloha::quat_mul;
use crate::aloha::{AlohaTask, EPISODE_STEPS, EeCommand, EndEffectorTwin, INIT_MOCAP, add, normalize_gripper};
use crate::scene::SimError;

/// Rotation of `degrees` about a unit `axis`.
pub fn quat_axis_angle(axis: [f64; 3], degrees: f64) -> [f64; 4] {
    let h = degrees.to_radians() / 2.0;
    [h.cos(), axis[0] * h.sin(), axis[1] * h.sin(), axis[2] * h.sin()]
}

/// One waypoint of one arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Control step.
    pub t: usize,
    /// The command reached at `t`.
    pub cmd: EeCommand,
}

fn wp(t: usize, xyz: [f64; 3], quat: [f64; 4], gripper: f64) -> Waypoint {
    Waypoint { t, cmd: EeCommand { xyz, quat, gripper } }
}

/// The command at step `t`, linear between the surrounding waypoints (held after the last).
pub fn interpolate(traj: &[Waypoint], t: usize) -> EeCommand {
    let next = traj.iter().position(|w| w.t > t);
    match next {
        None | Some(0) => traj.last().map(|w| w.cmd).unwrap_or(traj[0].cmd),
        Some(i) => {
            let (a, b) = (&traj[i - 1], &traj[i]);
            let f = (t - a.t) as f64 / (b.t - a.t) as f64;
            let lerp = |x: f64, y: f64| x + (y - x) * f;
            EeCommand {
                xyz: [0, 1, 2].map(|k| lerp(a.cmd.xyz[k], b.cmd.xyz[k])),
                quat: [0, 1, 2, 3].map(|k| lerp(a.cmd.quat[k], b.cmd.quat[k])),
                gripper: lerp(a.cmd.gripper, b.cmd.gripper),
            }
        }
    }
}

/// How far either side of the meeting point the insertion plan ends (the reference: 0.05).
pub const INSERTION_END_OFFSET: f64 = 0.045;

/// Left and right waypoint lists for the task, planned from the objects' poses.
pub fn plan(task: AlohaTask, objects: &[f64]) -> (Vec<Waypoint>, Vec<Waypoint>) {
    let id = [1.0, 0.0, 0.0, 0.0];
    let (l0, r0) = (INIT_MOCAP[0], INIT_MOCAP[1]);
    let y = [0.0, 1.0, 0.0];
    match task {
        AlohaTask::TransferCube => {
            let meet = [0.0, 0.5, 0.25];
            let cube = [objects[0], objects[1], objects[2]];
            let grasp = quat_mul(id, quat_axis_angle(y, -60.0));
            let meet_left = quat_axis_angle([1.0, 0.0, 0.0], 90.0);
            let left = vec![
                wp(0, l0, id, 0.0),
                wp(100, add(meet, [-0.1, 0.0, -0.02]), meet_left, 1.0),
                wp(260, add(meet, [0.02, 0.0, -0.02]), meet_left, 1.0),
                wp(310, add(meet, [0.02, 0.0, -0.02]), meet_left, 0.0),
                wp(360, add(meet, [-0.1, 0.0, -0.02]), id, 0.0),
                wp(400, add(meet, [-0.1, 0.0, -0.02]), id, 0.0),
            ];
            let right = vec![
                wp(0, r0, id, 0.0),
                wp(90, add(cube, [0.0, 0.0, 0.08]), grasp, 1.0),
                wp(130, add(cube, [0.0, 0.0, -0.015]), grasp, 1.0),
                wp(170, add(cube, [0.0, 0.0, -0.015]), grasp, 0.0),
                wp(200, add(meet, [0.05, 0.0, 0.0]), grasp, 0.0),
                wp(220, meet, grasp, 0.0),
                wp(310, meet, grasp, 1.0),
                wp(360, add(meet, [0.1, 0.0, 0.0]), grasp, 1.0),
                wp(400, add(meet, [0.1, 0.0, 0.0]), grasp, 1.0),
            ];
            (left, right)
        }
        AlohaTask::Insertion => {
            let meet = [0.0, 0.5, 0.15];
            // The reference ends 0.05 either side of `meet`. Replayed in joint space under
            // MuJoCo 3.x the arms stop 1-2 mm short of their targets, which leaves the peg
            // just outside the socket (0 of 10 insert); 5 mm further in brings it to the pin.
            let end = INSERTION_END_OFFSET;
            let lift = 0.00715;
            let peg = [objects[0], objects[1], objects[2]];
            let socket = [objects[7], objects[8], objects[9]];
            let right_q = quat_mul(id, quat_axis_angle(y, -60.0));
            let left_q = quat_mul(id, quat_axis_angle(y, 60.0));
            let left = vec![
                wp(0, l0, id, 0.0),
                wp(120, add(socket, [0.0, 0.0, 0.08]), left_q, 1.0),
                wp(170, add(socket, [0.0, 0.0, -0.03]), left_q, 1.0),
                wp(220, add(socket, [0.0, 0.0, -0.03]), left_q, 0.0),
                wp(285, add(meet, [-0.1, 0.0, 0.0]), left_q, 0.0),
                wp(340, add(meet, [-end, 0.0, 0.0]), left_q, 0.0),
                wp(400, add(meet, [-end, 0.0, 0.0]), left_q, 0.0),
            ];
            let right = vec![
                wp(0, r0, id, 0.0),
                wp(120, add(peg, [0.0, 0.0, 0.08]), right_q, 1.0),
                wp(170, add(peg, [0.0, 0.0, -0.03]), right_q, 1.0),
                wp(220, add(peg, [0.0, 0.0, -0.03]), right_q, 0.0),
                wp(285, add(meet, [0.1, 0.0, lift]), right_q, 0.0),
                wp(340, add(meet, [end, 0.0, lift]), right_q, 0.0),
                wp(400, add(meet, [end, 0.0, lift]), right_q, 0.0),
            ];
            (left, right)
        }
    }
}

/// The expert's joint-space actions for an episode starting from `objects` (one per control
/// step, [`EPISODE_STEPS`] of them), from a run of the mocap twin.
pub fn scripted_actions(task: AlohaTask, objects: &[f64]) -> Result<Vec<Action>, SimError> {
    let mut twin = EndEffectorTwin::new(task)?;
    scripted_actions_with(&mut twin, task, objects)
}

/// As [`scripted_actions`], reusing a loaded twin.
pub fn scripted_actions_with(twin: &mut EndEffectorTwin, task: AlohaTask, objects: &[f64]) -> Result<Vec<Action>, SimError> {
    twin.reset(objects);
    let (left, right) = plan(task, objects);
    let mut actions = Vec::with_capacity(EPISODE_STEPS);
    for t in 0..EPISODE_STEPS {
        // The joint state before step t, grippers replaced by the commanded gripper.
        let (mut state, ctrl) = twin.state();
        state[6] = normalize_gripper(ctrl[0]) as f32;
        state[13] = normalize_gripper(ctrl[1]) as f32;
        actions.push(state);
        twin.step(&interpolate(&left, t), &interpolate(&right, t))?;
    }
    Ok(actions)
}

/// The objects of an episode's first observation and the open-loop plan made from them in `twin`
/// (loaded on first use): how the experts that replay the plan start an episode. `who` names the
/// expert in the errors.
pub(crate) fn plan_from_observation(
    twin: &mut Option<EndEffectorTwin>,
    task: AlohaTask,
    obs: &Observation,
    who: &str,
) -> Result<(Vec<f64>, Vec<Action>), PolicyError> {
    let env = obs.environment_state.as_ref().ok_or_else(|| PolicyError(format!("the {who} needs the environment state")))?;
    if env.len() != task.object_dof() {
        return Err(PolicyError(format!("environment state has {} values, {} has {}", env.len(), task.name(), task.object_dof())));
    }
    let objects: Vec<f64> = env.iter().map(|&x| f64::from(x)).collect();
    let failed = |e: SimError| PolicyError(format!("the {who}'s plan failed: {e}"));
    if twin.is_none() {
        *twin = Some(EndEffectorTwin::new(task).map_err(failed)?);
    }
    let twin = twin.as_mut().expect("just made");
    let plan = scripted_actions_with(twin, task, &objects).map_err(failed)?;
    Ok((objects, plan))
}

/// The scripted expert as a closed-loop policy: it plans from the environment state of the
/// first observation of an episode and then replays its joint trajectory.
#[derive(Debug)]
pub struct ScriptedPolicy {
    task: AlohaTask,
    twin: Option<EndEffectorTwin>,
    actions: Vec<Action>,
    t: usize,
}

impl ScriptedPolicy {
    /// An expert for `task`.
    pub fn new(task: AlohaTask) -> Self {
        Self { task, twin: None, actions: Vec::new(), t: 0 }
    }
}

impl Policy for ScriptedPolicy {
    fn name(&self) -> String {
        format!("scripted {}", self.task.name())
    }

    fn reset(&mut self) {
        self.actions.clear();
        self.t = 0;
    }

    fn act(&mut self, obs: &Observation) -> Result<Action, PolicyError> {
        if self.actions.is_empty() {
            self.actions = plan_from_observation(&mut self.twin, self.task, obs, "scripted expert")?.1;
        }
        let a = self.actions[self.t.min(self.actions.len() - 1)].clone();
        self.t += 1;
        Ok(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternions_compose_rotations() {
        let q = quat_mul(quat_axis_angle([0.0, 1.0, 0.0], 30.0), quat_axis_angle([0.0, 1.0, 0.0], 60.0));
        let r = quat_axis_angle([0.0, 1.0, 0.0], 90.0);
        for k in 0..4 {
            assert!((q[k] - r[k]).abs() < 1e-12);
        }
        assert_eq!(quat_mul([1.0, 0.0, 0.0, 0.0], r), r);
    }

    #[test]
    fn interpolation_is_linear_between_waypoints() {
        let a = wp(0, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], 0.0);
        let b = wp(10, [1.0, 2.0, 3.0], [0.0, 1.0, 0.0, 0.0], 1.0);
        let c = interpolate(&[a, b], 5);
        assert_eq!(c.xyz, [0.5, 1.0, 1.5]);
        assert_eq!(c.quat, [0.5, 0.5, 0.0, 0.0]);
        assert_eq!(c.gripper, 0.5);
        assert_eq!(interpolate(&[a, b], 0), a.cmd);
        assert_eq!(interpolate(&[a, b], 10), b.cmd);
        assert_eq!(interpolate(&[a, b], 50), b.cmd);
    }
}
