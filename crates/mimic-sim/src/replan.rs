//! The re-planning expert: a closed-loop scripted expert for both ALOHA tasks.
//!
//! The open-loop expert ([`crate::expert`]) plans once from the objects at reset and replays a
//! joint trajectory by time step, so it cannot say what to do in a state off its own path (a cube
//! pushed aside, an arm behind schedule, a learner's rollout). This one decides every step from
//! the state alone:
//!
//! - the end-effector twin is put in the observed state (arm joints, grippers, object poses:
//!   [`EndEffectorTwin::sync`]), which gives both grippers' current poses;
//! - each arm's phase (reach above the object, descend, close, carry, hand over or insert,
//!   release) advances when the observed poses say its goal is reached and falls back when the
//!   state contradicts it (the object is not in the closed gripper: reach for it again);
//! - each arm's target is the phase's goal, planned from the objects' current poses; the command
//!   is a point that moves towards it at the phase's speed on a leash from the arm's actual pose
//!   (an arm held back is never commanded far ahead of itself);
//! - the twin's welds pull the arms to the commands for a few control steps, and the joints
//!   reached are the action (the joint solution of the command), grippers replaced by the
//!   commanded opening (as the open-loop expert's are).
//!
//! Only the phases and the moving command points are kept between steps; a state far from the
//! last one (a reset, a jump) is handled as any other, from the observation.

use mimic_core::policy::{Action, Observation, Policy, PolicyError};

use crate::aloha::{AlohaTask, EeCommand, EndEffectorTwin, add, norm, quat_mul, quat_normalized, sub};
use crate::expert::{INSERTION_END_OFFSET, quat_axis_angle};

/// Distance from its goal at which a reach counts as done (m).
const REACHED: f64 = 0.01;
/// Speed of free moves (m per control step; the open-loop plans move 2-5 mm a step).
const FAST: f64 = 0.006;
/// Speed of the last approach to an object or a partner (m per step).
const SLOW: f64 = 0.003;
/// Speed of the insertion itself (m per step; the open-loop plan's 1 mm).
const INSERT: f64 = 0.001;
/// The farthest a command leads its arm, in steps of its speed: the joint servos close a gap
/// in about this many steps, so a command this far ahead moves the arm at the phase's speed.
const LEASH_STEPS: f64 = 10.0;
/// The share of the remaining error added to the command's bias each step at the goal.
const BIAS_GAIN: f64 = 0.05;
/// The largest bias (m).
const BIAS_MAX: f64 = 0.02;
/// Rotation per step (degrees).
const TURN: f64 = 2.0;
/// Steps to close a gripper on an object (the open-loop plans take 40-50).
const CLOSE_STEPS: usize = 45;
/// Control steps the twin runs towards the commands from the observed state: the joints it
/// reaches are the action (enough for the welds to settle, so the action is the joint solution
/// of the command, not a step towards it).
const SOLVE_STEPS: usize = 5;
/// Where the peg's centre sits from the socket's across the insertion (y, z; m): the middle of
/// the open-loop expert's successful insertions (y 0.0004-0.0011, z -0.0071 to -0.0008 over 9
/// episodes; its failures jam at z -0.006 to -0.007, the peg low).
const PEG_IN_SOCKET: [f64; 3] = [0.0, 0.0008, -0.002];
/// Steps a closed gripper is held still before the arm moves (the fingers lag their command).
const SETTLE_STEPS: usize = 10;
/// Distance between a gripper's pose and the object it holds beyond which it holds nothing (m).
const HOLDS: f64 = 0.05;

/// One arm's phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Move above the object, gripper open.
    Reach,
    /// Go down to grasp height.
    Descend,
    /// Close the gripper (ramped over [`CLOSE_STEPS`]).
    Close,
    /// Carry the object to the meeting area.
    Carry,
    /// Wait at the meeting area for the other arm.
    Hold,
    /// Transfer cube, left arm: move in to take the cube. Insertion: push the peg or socket in.
    Join,
    /// Transfer cube: the receiving arm closes on the cube.
    Take,
    /// Open (the giving arm) and move back.
    Release,
}

#[derive(Debug, Clone, Copy)]
struct Arm {
    phase: Phase,
    /// Steps spent in the phase.
    steps: usize,
    /// The moving command point (None: start from the arm's pose).
    carrot: Option<([f64; 3], [f64; 4])>,
    /// What the command adds to the goal once the point has reached it: the integral of the
    /// arm's remaining error (the joint servos sag under gravity, by a centimetre in some poses).
    bias: [f64; 3],
}

impl Arm {
    fn new(phase: Phase) -> Self {
        Self { phase, steps: 0, carrot: None, bias: [0.0; 3] }
    }

    fn go(&mut self, phase: Phase) {
        if self.phase != phase {
            self.phase = phase;
            self.steps = 0;
            self.bias = [0.0; 3];
        }
    }
}

/// `a` moved towards `b` by at most `step`.
fn toward(a: [f64; 3], b: [f64; 3], step: f64) -> [f64; 3] {
    let d = sub(b, a);
    let n = norm(d);
    if n <= step {
        b
    } else {
        add(a, d.map(|x| x * step / n))
    }
}

/// `d` shortened to length `max` if it is longer.
fn clamp_norm(d: [f64; 3], max: f64) -> [f64; 3] {
    let n = norm(d);
    if n > max { d.map(|x| x * max / n) } else { d }
}

/// The angle between two orientations (degrees).
fn quat_angle(a: [f64; 4], b: [f64; 4]) -> f64 {
    let dot = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]).abs().min(1.0);
    2.0 * dot.acos().to_degrees()
}

/// `a` turned towards `b` by at most `degrees` (normalized lerp on the shorter arc).
fn turn_toward(a: [f64; 4], b: [f64; 4], degrees: f64) -> [f64; 4] {
    let angle = quat_angle(a, b);
    if angle <= degrees {
        return b;
    }
    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
    let b = if dot < 0.0 { b.map(|x| -x) } else { b };
    let f = degrees / angle;
    quat_normalized([0, 1, 2, 3].map(|k| a[k] + (b[k] - a[k]) * f))
}

/// What an arm aims at this step.
#[derive(Debug, Clone, Copy)]
struct Goal {
    xyz: [f64; 3],
    quat: [f64; 4],
    gripper: f64,
    speed: f64,
}

/// The closed-loop expert. See the module documentation.
#[derive(Debug)]
pub struct ReplanningExpert {
    task: AlohaTask,
    twin: Option<EndEffectorTwin>,
    arms: [Arm; 2],
    /// No step decided since the reset: the first one takes the arms' phases from the state.
    fresh: bool,
}

impl ReplanningExpert {
    /// An expert for `task`.
    pub fn new(task: AlohaTask) -> Self {
        Self { task, twin: None, arms: [Arm::new(Phase::Reach), Arm::new(Phase::Reach)], fresh: true }
    }

    /// The action for the observed state.
    fn decide(&mut self, obs: &Observation) -> Result<Action, PolicyError> {
        let task = self.task;
        let env = obs
            .environment_state
            .as_ref()
            .ok_or_else(|| PolicyError("the re-planning expert needs the environment state".into()))?;
        if env.len() != task.object_dof() || obs.state.len() != 14 {
            return Err(PolicyError(format!(
                "the re-planning expert for {} needs 14 joint values and {} object values, got {} and {}",
                task.name(),
                task.object_dof(),
                obs.state.len(),
                env.len()
            )));
        }
        let objects: Vec<f64> = env.iter().map(|&x| f64::from(x)).collect();
        if self.twin.is_none() {
            self.twin = Some(EndEffectorTwin::new(task).map_err(|e| PolicyError(e.to_string()))?);
        }
        let twin = self.twin.as_mut().expect("just made");
        // At rest: the twin solves for the joints that put the grippers at the commands.
        twin.sync(&obs.state, &objects);
        let poses = [twin.ee_pose(0), twin.ee_pose(1)];
        let opening = [f64::from(obs.state[6]), f64::from(obs.state[13])];
        if std::mem::take(&mut self.fresh) {
            // Started in the middle of an episode (taking over from a learner): an arm that
            // already holds its object in a closed gripper carries it on, rather than opening
            // to reach for it again.
            let picks = match task {
                AlohaTask::TransferCube => [None, Some([objects[0], objects[1], objects[2]])],
                AlohaTask::Insertion => [Some([objects[7], objects[8], objects[9]]), Some([objects[0], objects[1], objects[2]])],
            };
            for a in 0..2 {
                if picks[a].is_some_and(|o| norm(sub(o, poses[a].0)) < HOLDS && opening[a] < 0.9) {
                    self.arms[a] = Arm::new(Phase::Carry);
                }
            }
        }
        let goals = match task {
            AlohaTask::TransferCube => transfer_cube(&mut self.arms, &poses, &objects, opening),
            AlohaTask::Insertion => insertion(&mut self.arms, &poses, &objects),
        };
        let mut cmds = [EeCommand { xyz: [0.0; 3], quat: [1.0, 0.0, 0.0, 0.0], gripper: 0.0 }; 2];
        for arm in 0..2 {
            let (p, q) = poses[arm];
            let g = goals[arm];
            // The command point moves towards the goal, but never more than the leash ahead of
            // where the arm actually is.
            let (cp, cq) = self.arms[arm].carrot.unwrap_or((p, q));
            let cp = toward(cp, g.xyz, g.speed);
            let cp = add(p, clamp_norm(sub(cp, p), LEASH_STEPS * g.speed));
            let cq = turn_toward(cq, g.quat, TURN);
            let cq = if quat_angle(cq, q) > 4.0 * TURN { turn_toward(q, cq, 4.0 * TURN) } else { cq };
            let a = &mut self.arms[arm];
            if norm(sub(cp, g.xyz)) < 1e-9 {
                a.bias = clamp_norm(add(a.bias, sub(g.xyz, p).map(|e| e * BIAS_GAIN)), BIAS_MAX);
            }
            a.carrot = Some((cp, cq));
            a.steps += 1;
            cmds[arm] = EeCommand { xyz: add(cp, a.bias), quat: cq, gripper: g.gripper };
        }
        for _ in 0..SOLVE_STEPS {
            twin.step(&cmds[0], &cmds[1]).map_err(|e| PolicyError(e.to_string()))?;
        }
        let (mut action, _) = twin.state();
        action[6] = cmds[0].gripper as f32;
        action[13] = cmds[1].gripper as f32;
        Ok(action)
    }
}

impl Policy for ReplanningExpert {
    fn name(&self) -> String {
        format!("re-planning {}", self.task.name())
    }

    fn reset(&mut self) {
        self.arms = [Arm::new(Phase::Reach), Arm::new(Phase::Reach)];
        self.fresh = true;
    }

    fn act(&mut self, obs: &Observation) -> Result<Action, PolicyError> {
        self.decide(obs)
    }
}

/// The plans' heights are those of the objects as placed at reset (z 0.05), before they settle
/// on the table: an object resting there is planned for at that height.
fn on_table(o: [f64; 3]) -> [f64; 3] {
    [o[0], o[1], o[2].max(0.05)]
}

/// The gripper opening while closing: 1 -> 0 over [`CLOSE_STEPS`].
fn closing(steps: usize) -> f64 {
    (1.0 - steps as f64 / CLOSE_STEPS as f64).max(0.0)
}

/// The grasp both tasks start with, for an arm at `p` in phase Reach, Descend or Close: above
/// `object` (planned at its placed height, [`on_table`]), down to `depth` below that centre (back
/// up if the object moved away underneath), then the gripper closed; after the close it carries
/// on if it `holds` the object, else it reaches again. `None` in the later phases.
fn pick(arm: &mut Arm, p: [f64; 3], object: [f64; 3], depth: f64, quat: [f64; 4], holds: bool) -> Option<Goal> {
    let o = on_table(object);
    let above = add(o, [0.0, 0.0, 0.08]);
    let at = add(o, [0.0, 0.0, -depth]);
    Some(match arm.phase {
        Phase::Reach => {
            if norm(sub(p, above)) < REACHED {
                arm.go(Phase::Descend);
            }
            Goal { xyz: above, quat, gripper: 1.0, speed: FAST }
        }
        Phase::Descend => {
            let dxy = ((p[0] - o[0]).powi(2) + (p[1] - o[1]).powi(2)).sqrt();
            if dxy > 0.02 {
                arm.go(Phase::Reach);
            } else if norm(sub(p, at)) < REACHED {
                arm.go(Phase::Close);
            }
            Goal { xyz: at, quat, gripper: 1.0, speed: SLOW }
        }
        Phase::Close => {
            if arm.steps >= CLOSE_STEPS + SETTLE_STEPS {
                arm.go(if holds { Phase::Carry } else { Phase::Reach });
            }
            Goal { xyz: at, quat, gripper: closing(arm.steps), speed: SLOW }
        }
        _ => return None,
    })
}

/// Transfer cube: the right arm picks the cube and brings it to the meeting point, the left arm
/// takes it there, the right lets go.
fn transfer_cube(arms: &mut [Arm; 2], poses: &[([f64; 3], [f64; 4]); 2], objects: &[f64], opening: [f64; 2]) -> [Goal; 2] {
    let id = [1.0, 0.0, 0.0, 0.0];
    let meet = [0.0, 0.5, 0.25];
    let cube = [objects[0], objects[1], objects[2]];
    let grasp = quat_mul(id, quat_axis_angle([0.0, 1.0, 0.0], -60.0));
    let meet_left = quat_axis_angle([1.0, 0.0, 0.0], 90.0);
    let (pl, pr) = (poses[0].0, poses[1].0);
    let right_holds = norm(sub(cube, pr)) < HOLDS && opening[1] < 0.9;
    let left_holds = norm(sub(cube, pl)) < HOLDS && opening[0] < 0.9;
    let [left, right] = arms;

    // The right arm.
    let cube_lost = !right_holds && !left_holds;
    if matches!(right.phase, Phase::Carry | Phase::Hold) && cube_lost {
        right.go(Phase::Reach);
        left.go(Phase::Reach);
    }
    let r = match pick(right, pr, cube, 0.015, grasp, right_holds) {
        Some(goal) => goal,
        None => match right.phase {
            Phase::Carry => {
                let stage = add(meet, [0.05, 0.0, 0.0]);
                let aim = if pr[2] < meet[2] - 0.03 { [pr[0], pr[1], meet[2]] } else { stage };
                if norm(sub(pr, stage)) < 2.0 * REACHED {
                    right.go(Phase::Hold);
                }
                Goal { xyz: aim, quat: grasp, gripper: 0.0, speed: FAST }
            }
            Phase::Hold => {
                if left.phase == Phase::Take && left.steps >= CLOSE_STEPS + SETTLE_STEPS && left_holds {
                    right.go(Phase::Release);
                }
                Goal { xyz: meet, quat: grasp, gripper: 0.0, speed: SLOW }
            }
            _ => {
                let open = (right.steps as f64 / 30.0).min(1.0);
                let back = if right.steps > 30 { add(meet, [0.1, 0.0, 0.0]) } else { meet };
                Goal { xyz: back, quat: grasp, gripper: open, speed: FAST }
            }
        },
    };

    // The left arm.
    let wait = add(meet, [-0.1, 0.0, -0.02]);
    let take = add(pr, [0.02, 0.0, -0.02]);
    let l = match left.phase {
        Phase::Reach | Phase::Descend | Phase::Close | Phase::Carry | Phase::Hold => {
            if right.phase == Phase::Hold && norm(sub(pl, wait)) < 3.0 * REACHED {
                left.go(Phase::Join);
            }
            Goal { xyz: wait, quat: meet_left, gripper: 1.0, speed: FAST }
        }
        Phase::Join => {
            if norm(sub(pl, take)) < 1.5 * REACHED {
                left.go(Phase::Take);
            }
            Goal { xyz: take, quat: meet_left, gripper: 1.0, speed: FAST }
        }
        Phase::Take => Goal { xyz: take, quat: meet_left, gripper: closing(left.steps), speed: SLOW },
        Phase::Release => Goal { xyz: wait, quat: id, gripper: 0.0, speed: FAST },
    };
    if right.phase == Phase::Release && right.steps > 30 {
        left.go(Phase::Release);
    }
    [l, r]
}

/// Insertion: each arm picks its object (left the socket, right the peg), both lift them to
/// either side of the meeting point, and once both are there they push the peg in.
fn insertion(arms: &mut [Arm; 2], poses: &[([f64; 3], [f64; 4]); 2], objects: &[f64]) -> [Goal; 2] {
    let id = [1.0, 0.0, 0.0, 0.0];
    let y = [0.0, 1.0, 0.0];
    let meet = [0.0, 0.5, 0.15];
    let lift = 0.00715;
    let end = INSERTION_END_OFFSET;
    let peg = [objects[0], objects[1], objects[2]];
    let socket = [objects[7], objects[8], objects[9]];
    let quats = [quat_mul(id, quat_axis_angle(y, 60.0)), quat_mul(id, quat_axis_angle(y, -60.0))];
    let object = [socket, peg];
    let stage = [add(meet, [-0.1, 0.0, 0.0]), add(meet, [0.1, 0.0, lift])];
    let inserted = [add(meet, [-end, 0.0, 0.0]), add(meet, [end, 0.0, lift])];
    let holds = [0, 1].map(|a| norm(sub(object[a], poses[a].0)) < HOLDS);
    let staged = [0, 1].map(|a| matches!(arms[a].phase, Phase::Hold | Phase::Join));
    let mut goals = [Goal { xyz: [0.0; 3], quat: id, gripper: 1.0, speed: FAST }; 2];
    for a in 0..2 {
        let p = poses[a].0;
        let arm = &mut arms[a];
        if matches!(arm.phase, Phase::Carry | Phase::Hold | Phase::Join) && !holds[a] {
            arm.go(Phase::Reach);
        }
        if let Some(goal) = pick(arm, p, object[a], 0.03, quats[a], holds[a]) {
            goals[a] = goal;
            continue;
        }
        goals[a] = match arm.phase {
            Phase::Carry => {
                if norm(sub(p, stage[a])) < REACHED {
                    arm.go(Phase::Hold);
                }
                Goal { xyz: stage[a], quat: quats[a], gripper: 0.0, speed: FAST }
            }
            Phase::Hold => {
                if staged[1 - a] {
                    arm.go(Phase::Join);
                }
                Goal { xyz: stage[a], quat: quats[a], gripper: 0.0, speed: SLOW }
            }
            _ => Goal { xyz: inserted[a], quat: quats[a], gripper: 0.0, speed: INSERT },
        };
    }
    // Once both are lifted, the right arm lines the peg up with the socket's hole from where the
    // two really are (the peg sits a little differently in the fingers each time; a peg a few
    // millimetres low jams on the socket's rim).
    if staged[0] && staged[1] {
        let rel = sub(peg, socket);
        let p = poses[1].0;
        goals[1].xyz[1] = p[1] + (PEG_IN_SOCKET[1] - rel[1]);
        goals[1].xyz[2] = p[2] + (PEG_IN_SOCKET[2] - rel[2]);
    }
    goals
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_move_at_bounded_speed_and_turn() {
        assert_eq!(toward([0.0; 3], [1.0, 0.0, 0.0], 0.1), [0.1, 0.0, 0.0]);
        assert_eq!(toward([0.0; 3], [0.05, 0.0, 0.0], 0.1), [0.05, 0.0, 0.0]);
        let a = [1.0, 0.0, 0.0, 0.0];
        let b = quat_axis_angle([0.0, 1.0, 0.0], 60.0);
        assert!((quat_angle(a, b) - 60.0).abs() < 1e-9);
        let c = turn_toward(a, b, 2.0);
        assert!(quat_angle(a, c) > 1.5 && quat_angle(a, c) < 2.5, "{}", quat_angle(a, c));
        assert_eq!(turn_toward(c, b, 90.0), b);
        assert_eq!(closing(0), 1.0);
        assert_eq!(closing(CLOSE_STEPS), 0.0);
    }
}
