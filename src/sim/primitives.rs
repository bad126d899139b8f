//! Motion primitives of the scripted experts: small closed-loop controllers
//! that turn the observed end-effector pose, finger opening and object poses into LIBERO's 7-D
//! `OSC_POSE` action ([`super::interface`]).
//!
//! A primitive is either a [`PathMotion`] (follow waypoints with the end effector, or with a
//! held object's origin, at a fixed gripper command) or a [`GripMotion`] (hold still and close
//! or open the fingers until they stop). The skills of [`super::expert`] (pick and place, push,
//! drawer pull/push, door swing, knob turn) are sequences of these, in the spirit of the
//! waypoint experts robosuite and MimicGen script (`mimicgen/datagen/waypoint.py`): every step
//! re-measures the error, so contacts that nudge the hand or a slipping object are corrected.
//!
//! Control law: deadbeat proportional control (the kinematic hand of `robot.rs` moves exactly
//! by the commanded delta), with the translation norm capped at the motion's `speed` (action
//! units, 1 = [`MAX_DELTA_POS`] per step) and the rotation capped at [`MAX_DELTA_ROT`].

use super::interface::{MAX_DELTA_POS, MAX_DELTA_ROT};
use super::predicates::{Pose, WorldState};

/// The vector and rotation helpers, also under this module's name: the experts' skills
/// (expert.rs) import them from here.
pub use super::math::{add, mat_mul, mat_vec, norm, rotation_exp, rotation_log, sub, transpose};
use super::math::{Mat3, Vec3};

/// The hand orientation at yaw 0: pointing straight down, fingers sliding along world y
/// (`interface::home_ee_pose`).
pub const HAND_DOWN: Mat3 = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
/// Gripper action values (robosuite: -1 opens, +1 closes).
pub const OPEN: f64 = -1.0;
pub const CLOSE: f64 = 1.0;
/// A finger counts as still when it moved less than this in one control step (m).
const FINGER_STILL: f64 = 3e-4;
/// A held object counts as hanging still when its offset from the hand moved less than this
/// in one control step (m), and a settling carry waits at most this many steps for that.
const SETTLED_OFFSET: f64 = 0.0015;
pub const MAX_SETTLE_STEPS: usize = 10;
/// A full stroke takes 8 control steps (`robot.rs`): closing waits at least this long.
const GRIP_MIN_STEPS: usize = 6;
/// How far one control step of opening moves each finger (m): robosuite's command changes by
/// 0.01 per physics step, 25 per control step, over a command range of 2 for the 4 cm stroke.
pub const FINGER_OPENING_PER_STEP: f64 = 0.04 * 0.25 / 2.0;
/// Hold the gripper command where it is.
pub const HOLD: f64 = 0.0;

/// What a primitive is, for plans, logs and tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum PrimitiveKind {
    /// Move above the next contact point.
    Reach,
    /// Move down (or in) to the contact point.
    Descend,
    /// Set the fingers to a partial opening (fixed steps of the gripper's opening speed).
    Preshape,
    /// Close the fingers and wait until they stop.
    Grasp,
    /// Raise the held object to carrying height.
    Lift,
    /// Move the held object over its target.
    Carry,
    /// Lower the held object to its release height.
    Lower,
    /// Open the fingers and wait until they are open.
    Release,
    /// Move the hand away (up or out) from what it touched.
    Retreat,
    /// Pull a drawer out by its handle.
    Pull,
    /// Push an object or a drawer front with the closed fingers.
    Push,
    /// Swing a door along an arc about its hinge.
    Swing,
    /// Twist a knob about the vertical axis.
    Turn,
}

/// A target pose: a position and the hand's yaw about world z (0 = [`HAND_DOWN`]), or, for a
/// hand that does not point down (pinching a drawer handle from the front), a full rotation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Waypoint {
    pub pos: Vec3,
    pub yaw: f64,
    /// `Some`: the hand's rotation, and `yaw` is ignored.
    pub rot: Option<Mat3>,
}

impl Waypoint {
    /// The hand pointing down at `yaw`.
    pub fn down(pos: Vec3, yaw: f64) -> Self {
        Waypoint { pos, yaw, rot: None }
    }

    /// The hand at `pos` with rotation `rot`.
    pub fn oriented(pos: Vec3, rot: Mat3) -> Self {
        Waypoint { pos, yaw: 0.0, rot: Some(rot) }
    }

    /// The hand's pose at `ee`, as a waypoint: pointing down at its yaw, as before oriented
    /// waypoints existed, unless it leans more than [`PITCHED`] from down.
    pub fn holding(ee: &Pose) -> Self {
        if hand_pitch(&ee.rot) < PITCHED {
            Waypoint::down(ee.pos, hand_yaw(&ee.rot))
        } else {
            Waypoint::oriented(ee.pos, ee.rot)
        }
    }

    fn rot(&self) -> Mat3 {
        self.rot.unwrap_or_else(|| hand_rot(self.yaw))
    }
}

/// Below this lean (rad) a hand counts as pointing down.
pub const PITCHED: f64 = 0.2;

/// When a path motion may stop before its last waypoint is reached.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum StopWhen {
    /// A joint (`<body>/<joint>`) has reached `value` from the side of its start.
    JointAbove(String, f64),
    JointBelow(String, f64),
}

/// Follow `path` with the end effector (or with `object`'s origin while it is held).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PathMotion {
    pub kind: PrimitiveKind,
    pub path: Vec<Waypoint>,
    /// `Some(name)`: the waypoints are for this held object's origin, not the hand.
    pub object: Option<String>,
    pub gripper: f64,
    /// A waypoint is reached within this distance (m).
    pub tolerance: f64,
    /// Largest translation per step, in action units (1 = 5 cm).
    pub speed: f64,
    /// Steps per waypoint before moving on regardless (contact may block the hand).
    pub steps_per_waypoint: usize,
    /// At the last waypoint, wait (at most [`MAX_SETTLE_STEPS`]) until the held object stops
    /// swinging before the motion ends.
    pub settle: bool,
    pub stop: Option<StopWhen>,
}

/// Hold the pose where the motion starts and open or close the fingers.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GripMotion {
    pub kind: PrimitiveKind,
    pub gripper: f64,
    pub max_steps: usize,
    /// End once the fingers have stopped (a grasp, a release); otherwise run all `max_steps`
    /// (a preshape to a partial opening).
    pub until_still: bool,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum Motion {
    Path(PathMotion),
    Grip(GripMotion),
}

impl Motion {
    pub fn kind(&self) -> PrimitiveKind {
        match self {
            Motion::Path(p) => p.kind,
            Motion::Grip(g) => g.kind,
        }
    }

    /// A straight move of the hand to one waypoint.
    pub fn to(kind: PrimitiveKind, target: Waypoint, gripper: f64, speed: f64) -> Motion {
        Motion::Path(PathMotion {
            kind,
            path: vec![target],
            object: None,
            gripper,
            tolerance: 0.004,
            speed,
            steps_per_waypoint: 60,
            settle: false,
            stop: None,
        })
    }

    /// A straight move of a held object's origin to one waypoint.
    pub fn carry(kind: PrimitiveKind, object: &str, target: Waypoint, speed: f64) -> Motion {
        Motion::carry_path(kind, object, vec![target], speed)
    }

    /// A carry through several waypoints of the held object's origin.
    pub fn carry_path(kind: PrimitiveKind, object: &str, path: Vec<Waypoint>, speed: f64) -> Motion {
        Motion::Path(PathMotion {
            kind,
            path,
            object: Some(object.to_owned()),
            gripper: CLOSE,
            tolerance: 0.005,
            speed,
            steps_per_waypoint: 60,
            settle: false,
            stop: None,
        })
    }

    pub fn grip(kind: PrimitiveKind, gripper: f64) -> Motion {
        Motion::Grip(GripMotion { kind, gripper, max_steps: 16, until_still: true })
    }

    /// Opens closed fingers for exactly `steps` control steps: each opens each finger by
    /// [`FINGER_OPENING_PER_STEP`] (the paths after it hold that opening with gripper 0).
    pub fn preshape(steps: usize) -> Motion {
        Motion::Grip(GripMotion { kind: PrimitiveKind::Preshape, gripper: OPEN, max_steps: steps, until_still: false })
    }
}

/// What the controller observes each step.
#[derive(Debug, Clone, Copy)]
pub struct Observed<'a> {
    pub ee: Pose,
    /// Each finger's opening (m).
    pub fingers: [f64; 2],
    pub world: &'a WorldState,
}

/// The running state of one motion.
#[derive(Debug, Clone, Default)]
pub struct MotionState {
    steps: usize,
    waypoint: usize,
    waypoint_steps: usize,
    hold: Option<Waypoint>,
    /// The held object's origin relative to the hand, measured when a carry starts: a fixed
    /// offset, so a dropped object does not drag the hand after it.
    carry_offset: Option<Vec3>,
    last_fingers: Option<[f64; 2]>,
    still_steps: usize,
    /// The held object's offset at the previous step, and the steps spent waiting at the
    /// end of a settling carry for it to stop swinging.
    last_offset: Option<Vec3>,
    settle_steps: usize,
}

/// Steps over which a carry reaches its full speed.
const CARRY_RAMP_STEPS: f64 = 4.0;
/// Near a waypoint a carry moves this fraction of the remaining distance per step ...
const CARRY_APPROACH_GAIN: f64 = 0.5;
/// ... but at least this much (action units: 2.5 mm).
const CARRY_MIN_SPEED: f64 = 0.05;

/// One control step of `motion`: the action, or `None` when the motion is complete.
pub fn step_motion(motion: &Motion, state: &mut MotionState, obs: &Observed) -> Option<[f64; 7]> {
    state.steps += 1;
    match motion {
        Motion::Path(p) => step_path(p, state, obs),
        Motion::Grip(g) => step_grip(g, state, obs),
    }
}

fn step_path(p: &PathMotion, state: &mut MotionState, obs: &Observed) -> Option<[f64; 7]> {
    if let Some(stop) = &p.stop {
        let reached = match stop {
            StopWhen::JointAbove(key, v) => obs.world.joints.get(key).is_some_and(|q| q >= v),
            StopWhen::JointBelow(key, v) => obs.world.joints.get(key).is_some_and(|q| q <= v),
        };
        if reached {
            return None;
        }
    }
    loop {
        let target = *p.path.get(state.waypoint)?;
        // The point that must reach the waypoint: the hand, or the held object's origin.
        let offset = match p.object.as_ref().and_then(|o| obs.world.bodies.get(o)) {
            Some(body) => *state.carry_offset.get_or_insert(sub(body.pose.pos, obs.ee.pos)),
            None => [0.0; 3],
        };
        let hand_target = sub(target.pos, offset);
        let error = norm(sub(hand_target, obs.ee.pos));
        // Pointing down only the yaw counts (as before oriented waypoints existed); oriented,
        // the whole rotation.
        let rot_error = if target.rot.is_none() {
            yaw_distance(hand_yaw(&obs.ee.rot), target.yaw)
        } else {
            norm(rotation_log(&mat_mul(&target.rot(), &transpose(&obs.ee.rot))))
        };
        let timed_out = state.waypoint_steps >= p.steps_per_waypoint;
        let reached = error < p.tolerance && rot_error < 0.03;
        // A settling carry ends only once the held object hangs still: stopping over the
        // target swings a tall object held near its top (a wine bottle's origin 1.5 cm out),
        // and the next motion measures its offset afresh.
        if p.settle && state.waypoint + 1 == p.path.len() {
            if let Some(body) = p.object.as_ref().and_then(|o| obs.world.bodies.get(o)) {
                let now = sub(body.pose.pos, obs.ee.pos);
                let swinging = state.last_offset.is_none_or(|last| norm(sub(now, last)) > SETTLED_OFFSET);
                state.last_offset = Some(now);
                if reached && swinging && state.settle_steps < MAX_SETTLE_STEPS {
                    state.settle_steps += 1;
                    let hold = *state.hold.get_or_insert(Waypoint { pos: obs.ee.pos, ..target });
                    return Some(servo_to(&obs.ee, &hold, p.speed, p.gripper));
                }
            }
        }
        if reached || timed_out {
            state.waypoint += 1;
            state.waypoint_steps = 0;
            continue;
        }
        state.waypoint_steps += 1;
        // A held object speeds up over a few steps and slows into each waypoint: friction grasps
        // slip under the deadbeat servo's jumps (a mug held by its handle drooped 10 to 60
        // degrees, and 11 of 20 then failed to go into the microwave; 0 of 20 with the ramp).
        let speed = match p.object {
            Some(_) => p
                .speed
                .min(p.speed * state.steps as f64 / CARRY_RAMP_STEPS)
                .min((error / MAX_DELTA_POS * CARRY_APPROACH_GAIN).max(CARRY_MIN_SPEED)),
            None => p.speed,
        };
        return Some(servo_to(&obs.ee, &Waypoint { pos: hand_target, ..target }, speed, p.gripper));
    }
}

fn step_grip(g: &GripMotion, state: &mut MotionState, obs: &Observed) -> Option<[f64; 7]> {
    let hold = *state.hold.get_or_insert(Waypoint::holding(&obs.ee));
    let moved = state
        .last_fingers
        .map_or(f64::INFINITY, |last| (0..2).map(|i| (obs.fingers[i] - last[i]).abs()).fold(0.0, f64::max));
    state.last_fingers = Some(obs.fingers);
    state.still_steps = if moved < FINGER_STILL { state.still_steps + 1 } else { 0 };
    let settled = g.until_still && state.steps > GRIP_MIN_STEPS && state.still_steps >= 2;
    if settled || state.steps > g.max_steps {
        return None;
    }
    Some(servo_to(&obs.ee, &hold, 1.0, g.gripper))
}

/// The deadbeat action toward `pos` and hand yaw `yaw`, translation capped at `speed`.
pub fn servo(ee: &Pose, pos: Vec3, yaw: f64, speed: f64, gripper: f64) -> [f64; 7] {
    servo_to(ee, &Waypoint::down(pos, yaw), speed, gripper)
}

/// The deadbeat action toward waypoint `to`, translation capped at `speed`.
pub fn servo_to(ee: &Pose, to: &Waypoint, speed: f64, gripper: f64) -> [f64; 7] {
    let mut d = sub(to.pos, ee.pos).map(|x| x / MAX_DELTA_POS);
    let n = norm(d);
    if n > speed {
        d = d.map(|x| x * speed / n);
    }
    let err = mat_mul(&to.rot(), &transpose(&ee.rot));
    let mut w = rotation_log(&err).map(|x| x / MAX_DELTA_ROT);
    let wn = norm(w);
    if wn > 1.0 {
        w = w.map(|x| x / wn);
    }
    [d[0], d[1], d[2], w[0], w[1], w[2], gripper]
}

// ---------------------------------------------------------------------------------------------
// Hand orientation

pub fn rot_z(yaw: f64) -> Mat3 {
    let (s, c) = yaw.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// The hand pointing down, turned by `yaw` about world z.
pub fn hand_rot(yaw: f64) -> Mat3 {
    mat_mul(&rot_z(yaw), &HAND_DOWN)
}

/// The hand pointing horizontally along `dir` (unit, horizontal), its fingers sliding
/// vertically (`fingers_vertical`) or horizontally across `dir`.
pub fn hand_pointing(dir: [f64; 2], fingers_vertical: bool) -> Mat3 {
    let z = [dir[0], dir[1], 0.0];
    let y = if fingers_vertical { [0.0, 0.0, -1.0] } else { [dir[1], -dir[0], 0.0] };
    // x = y cross z: a right-handed frame (columns are the TCP axes in the world).
    let x = [y[1] * z[2] - y[2] * z[1], y[2] * z[0] - y[0] * z[2], y[0] * z[1] - y[1] * z[0]];
    [0, 1, 2].map(|i| [x[i], y[i], z[i]])
}

/// How far (rad) a hand leans from pointing straight down.
pub fn hand_pitch(rot: &Mat3) -> f64 {
    (-rot[2][2]).clamp(-1.0, 1.0).acos()
}

/// The yaw of a (roughly downward) hand: the heading of its finger axis (local y) relative to
/// [`HAND_DOWN`]'s, whose local y is world -y.
pub fn hand_yaw(rot: &Mat3) -> f64 {
    let y = [rot[0][1], rot[1][1]];
    y[0].atan2(-y[1])
}

/// The hand yaw that slides the fingers along the horizontal direction `dir` (either sense),
/// the one of the two closest to `current`.
pub fn yaw_for_finger_axis(dir: [f64; 2], current: f64) -> f64 {
    let base = dir[0].atan2(-dir[1]);
    let mut best = base;
    for k in -2..=2 {
        let cand = base + k as f64 * std::f64::consts::PI;
        if (cand - current).abs() < (best - current).abs() {
            best = cand;
        }
    }
    best
}

/// |a - b| for angles, wrapped into [0, pi].
pub fn yaw_distance(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hand_pointing_sideways_is_a_rotation_and_is_held_as_it_is() {
        for a in [-2.5_f64, -0.4, 0.0, 1.1, 3.0] {
            let dir = [a.cos(), a.sin()];
            for vertical in [true, false] {
                let r = hand_pointing(dir, vertical);
                let rt = mat_mul(&r, &transpose(&r));
                let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
                    - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
                    + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
                assert!(
                    (0..3).all(|i| (0..3).all(|j| (rt[i][j] - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12))
                        && (det - 1.0).abs() < 1e-12
                );
                assert!((r[0][2] - dir[0]).abs() < 1e-12 && (r[1][2] - dir[1]).abs() < 1e-12, "points along dir");
                assert_eq!(r[2][1].abs() == 1.0, vertical, "finger axis");
                let w = Waypoint::holding(&Pose { pos: [0.1, 0.2, 0.3], rot: r });
                assert_eq!(w.rot, Some(r));
            }
        }
        // Barely leaning from down: held as pointing down at its yaw.
        let tilt = [[1.0, 0.0, 0.0], [0.0, 0.1_f64.cos(), -0.1_f64.sin()], [0.0, 0.1_f64.sin(), 0.1_f64.cos()]];
        let rot = mat_mul(&tilt, &hand_rot(0.7));
        let w = Waypoint::holding(&Pose { pos: [0.0; 3], rot });
        assert!(w.rot.is_none() && w.yaw == hand_yaw(&rot) && (w.yaw - 0.7).abs() < 0.01, "{w:?}");
    }

    #[test]
    fn hand_yaw_round_trips_and_finger_axis_is_aligned() {
        for yaw in [-1.2, -0.3, 0.0, 0.7, 1.5] {
            let r = hand_rot(yaw);
            assert!((hand_yaw(&r) - yaw).abs() < 1e-12, "{yaw}");
            let axis = [r[0][1], r[1][1]];
            let y = yaw_for_finger_axis(axis, yaw + 0.1);
            assert!((y - yaw).abs() < 1e-9, "{yaw} -> {y}");
        }
        // The opposite sense of the same axis gives a yaw that differs by pi, then the nearest.
        assert!((yaw_for_finger_axis([0.0, 1.0], 0.0)).abs() < 1e-12);
        assert!((yaw_for_finger_axis([1.0, 0.0], 0.2) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn rotation_log_inverts_exp() {
        for w in [[0.1, -0.2, 0.3], [0.0, 0.0, 3.0], [1.0, 2.0, -0.5], [0.0, 3.1, 0.0]] {
            let back = rotation_log(&rotation_exp(w));
            assert!(norm(sub(back, w)) < 1e-6, "{w:?} -> {back:?}");
        }
    }

    #[test]
    fn a_preshape_opens_for_exactly_its_steps_and_holds_a_leaning_hand() {
        let world = WorldState::default();
        let pointing = hand_pointing([0.0, 1.0], true);
        let ee = Pose { pos: [0.1, 0.0, 0.2], rot: pointing };
        let mut state = MotionState::default();
        let motion = Motion::preshape(3);
        let mut actions = vec![];
        // The fingers do not move: a grasp would end after 2 still steps, a preshape does not.
        while let Some(a) = step_motion(&motion, &mut state, &Observed { ee, fingers: [0.01; 2], world: &world }) {
            actions.push(a);
        }
        assert_eq!(actions.len(), 3);
        for a in actions {
            assert_eq!(a[6], OPEN);
            assert!(a[..6].iter().all(|x| x.abs() < 1e-12), "holds the leaning hand where it is: {a:?}");
        }
    }

    #[test]
    fn carries_ramp_up_and_slow_into_the_waypoint() {
        // The hand at the origin holds a box 5 cm below it; the carry goes 30 cm along x.
        let mut world = WorldState::default();
        world
            .bodies
            .insert("box".into(), super::super::predicates::BodyState::centred(Pose::at([0.0, 0.0, -0.05]), [0.02; 3]));
        let carry = Motion::carry(PrimitiveKind::Carry, "box", Waypoint::down([0.3, 0.0, -0.05], 0.0), 1.0);
        let mut state = MotionState::default();
        let mut ee = Pose { pos: [0.0; 3], rot: HAND_DOWN };
        let mut speeds = vec![];
        for _ in 0..4 {
            let obs = Observed { ee, fingers: [0.0; 2], world: &world };
            let a = step_motion(&carry, &mut state, &obs).unwrap();
            speeds.push(a[0]);
            ee.pos[0] += a[0] * MAX_DELTA_POS;
        }
        assert_eq!(speeds, [0.25, 0.5, 0.75, 1.0], "speeds up over CARRY_RAMP_STEPS");
        // 2 cm short of the waypoint it moves half of what is left (0.2 action units per 1 cm).
        ee.pos[0] = 0.28;
        let a = step_motion(&carry, &mut state, &Observed { ee, fingers: [0.0; 2], world: &world }).unwrap();
        assert!((a[0] - 0.2).abs() < 1e-9, "{a:?}");
        // A hand move (no object) keeps the deadbeat servo.
        let reach = Motion::to(PrimitiveKind::Reach, Waypoint::down([0.3, 0.0, 0.0], 0.0), OPEN, 1.0);
        let a = step_motion(
            &reach,
            &mut MotionState::default(),
            &Observed { ee: Pose { pos: [0.0; 3], rot: HAND_DOWN }, fingers: [0.0; 2], world: &world },
        )
        .unwrap();
        assert_eq!(a[0], 1.0);
    }

    #[test]
    fn servo_caps_speed_and_points_at_the_target() {
        let ee = Pose { pos: [0.0; 3], rot: HAND_DOWN };
        let a = servo(&ee, [0.3, 0.0, 0.0], 0.0, 0.5, CLOSE);
        assert!((a[0] - 0.5).abs() < 1e-12 && a[1] == 0.0 && a[2] == 0.0 && a[6] == CLOSE);
        assert_eq!(a[3..6], [0.0; 3]);
        // Close targets are reached in one step (deadbeat): 1 cm = 0.2 action units.
        let a = servo(&ee, [0.0, 0.01, 0.0], 0.0, 1.0, OPEN);
        assert!((a[1] - 0.2).abs() < 1e-12);
        // A yaw target rotates about world z, capped at 1 (0.5 rad per step).
        let a = servo(&ee, [0.0; 3], 1.0, 1.0, OPEN);
        assert!(a[3].abs() < 1e-12 && a[4].abs() < 1e-12 && (a[5] - 1.0).abs() < 1e-9, "{a:?}");
    }
}
