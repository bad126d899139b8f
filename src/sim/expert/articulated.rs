//! The skills on articulated fixtures: drawers pulled open by their handle (pinched top and
//! bottom with the hand horizontal, or from above where the handle is low) and pushed shut
//! with the level fingertips, the microwave door swung open or shut, the stove knob turned.
//! Each motion that moves a joint stops as soon as the joint is where the skill wants it.

use super::context::{wp, Draw, PlanContext};
use super::geometry::{half_extents, horizontal, link_pose};
use super::ExpertError;
use crate::sim::predicates::{Pose, Vec3, WorldState};
use crate::sim::primitives::{
    hand_pointing, hand_yaw, mat_vec, yaw_for_finger_axis, Motion, Observed, PathMotion, PrimitiveKind::*, StopWhen,
    Waypoint, CLOSE, FINGER_OPENING_PER_STEP, HOLD, OPEN,
};
use crate::sim::scene::{compose, joint_key, JointKind};

/// A drawer pulled out at least this far (m) counts as fully open (the pull stops here).
pub(super) const FULLY_OPEN: f64 = -0.155;
/// A drawer pushed in past this (m) counts as shut (the push stops here).
const DRAWER_SHUT: f64 = 0.004;
/// A pull aims this far (m) out from where the drawer is: past the joint's limit (-0.16) from
/// shut, so it ends at [`FULLY_OPEN`] rather than short of it.
const PULL_TRAVEL: f64 = 0.17;
/// Speed of a pull by the handle, as a fraction of the skill's: LIBERO's drawer damping (50 N
/// s/m, the MuJoCo backend's) resists 12 N at half speed, which slips the pads' pinch of the
/// 1.2 cm handle; at 0.3 (7.5 N) it holds.
const DRAWER_PULL_SPEED: f64 = 0.3;
/// How far each finger opens (m) before pinching a drawer handle from the front.
const DRAWER_PINCH_OPENING: f64 = 0.015;
/// Height above a handle or knob grip (m) the hand comes in at from above.
const HOVER_ABOVE_GRIP: f64 = 0.08;
/// Descents onto a handle or knob, as a fraction of the skill's speed.
const GRIP_DESCEND_SPEED: f64 = 0.6;
/// Slow phases on a drawer, as a fraction of the skill's speed: the pull of a low handle
/// pinched from above, the pinch's final approach and the push shut.
const DRAWER_SLOW_SPEED: f64 = 0.5;
/// Waypoint tolerance (m) and step budget of the moves along a drawer that stop on its joint.
const DRAWER_TOLERANCE: f64 = 0.004;
const DRAWER_STEPS: usize = 60;
/// From above, the TCP pinches a low handle this far (m) above its centre.
const LOW_GRIP_ABOVE: f64 = 0.006;
/// After a pull from above, the hand lets go and retreats this much further out and up (m).
const LOW_RETREAT_OUT: f64 = 0.03;
const LOW_RETREAT_UP: f64 = 0.1;
/// The horizontal pinch: the pad tips stop this far (m) short of the drawer's front.
const PINCH_SHORT_OF_FRONT: f64 = 0.003;
/// The horizontal pinch comes in this far out (m) and this far above the handle...
const PINCH_REACH_OUT: f64 = 0.14;
const PINCH_REACH_UP: f64 = 0.06;
/// ... and lines up level with it this far out (m) before it goes in.
const PINCH_LINE_UP_OUT: f64 = 0.08;
/// The pinch's final approach tolerance (m) and step budget per waypoint.
const PINCH_TOLERANCE: f64 = 0.003;
const PINCH_STEPS: usize = 40;
/// After the pinched pull, the hand backs straight out this much further (m), then goes this
/// much further out and this high (m) before it turns down.
const PINCH_BACK_OUT: f64 = 0.08;
const PINCH_RETREAT_OUT: f64 = 0.1;
const PINCH_RETREAT_UP: f64 = 0.12;
/// Waypoint tolerance (m) and step budget of the retreats made of several waypoints.
const RETREAT_TOLERANCE: f64 = 0.006;
const RETREAT_STEPS: usize = 40;
/// Pushing a drawer shut, the TCP stays this far (m) out of the handle's centre: the handle's
/// 8 mm half depth and the pads' 6 mm reach past the TCP.
const PUSH_TCP_OUT: f64 = 0.008 + 0.006;
/// The push comes in this far out (m) and this far above the handle, and descends level with
/// it this far out.
const PUSH_REACH_OUT: f64 = 0.12;
const PUSH_REACH_UP: f64 = 0.04;
const PUSH_DESCEND_OUT: f64 = 0.02;
/// The push aims this far (m) past shut.
const PUSH_PAST_SHUT: f64 = 0.03;
/// After the push, the hand backs out this far (m), then goes this far out and up.
const PUSH_BACK_OUT: f64 = 0.1;
const PUSH_RETREAT_OUT: f64 = 0.12;
const PUSH_RETREAT_UP: f64 = 0.1;
/// Waypoints of a door swing.
const SWING_WAYPOINTS: usize = 24;
/// Opening, the hand hooks behind the door handle's free edge and pulls along an arc this far
/// (m) outside it, through this angle (rad), and stops once the door is open past
/// [`DOOR_OPEN`].
const HOOK_OUTSIDE: f64 = 0.02;
const SWING_OPEN: f64 = 1.7;
const DOOR_OPEN: f64 = -1.45;
/// Where the hook comes down, off the handle (m, in the microwave's frame).
const HOOK_START: [f64; 2] = [0.03, -0.03];
/// Shutting, the hand sweeps along an arc this far (m) inside the handle's radius and this far
/// (m) outside the panel, from this angle (rad) behind the open door to this angle past shut,
/// and stops once the door is shut past [`DOOR_SHUT`].
const SWEEP_INSIDE: f64 = 0.03;
const SWEEP_OUTSIDE: f64 = 0.04;
const SWEEP_START_BEHIND: f64 = 0.3;
const SWEEP_PAST_SHUT: f64 = 0.05;
const DOOR_SHUT: f64 = -0.004;
/// Height above the swing (m) the hand comes in at and leaves to.
const DOOR_HOVER: f64 = 0.12;
/// Having shut the door, the hand first backs straight out from its face this far (m).
const OFF_DOOR_FACE: f64 = 0.06;
/// The door retreat's waypoint tolerance (m).
const DOOR_RETREAT_TOLERANCE: f64 = 0.01;
/// The door's descent and swing, as fractions of the skill's speed.
const DOOR_SLOW_SPEED: f64 = 0.7;
/// The swing's waypoint tolerance (m) and step budget per waypoint (many close waypoints).
const SWING_TOLERANCE: f64 = 0.015;
const SWING_STEPS: usize = 3;
/// The TCP pinches the knob's grip bar this far (m) below its centre.
const KNOB_GRIP_BELOW: f64 = 0.004;
/// How far the knob is turned (rad), in this many waypoints, with this tolerance (rad) and
/// step budget per waypoint.
const KNOB_TURN: f64 = 1.0;
const KNOB_WAYPOINTS: usize = 8;
const KNOB_TOLERANCE: f64 = 0.01;
const KNOB_STEPS: usize = 3;
/// The hand rises this far (m) above the knob after letting go.
const KNOB_RETREAT_UP: f64 = 0.1;

/// A drawer's handle: the drawer's joint key and value, the handle's world position and the
/// world direction that pulls the drawer out.
struct DrawerHandle {
    key: String,
    q: f64,
    at: Vec3,
    out: [f64; 2],
}

fn drawer_handle(ctx: &PlanContext, world: &WorldState, region: &str) -> Result<DrawerHandle, ExpertError> {
    let missing = || ctx.missing(region);
    let (body_name, site) = ctx.site_of(region).ok_or_else(missing)?;
    let model = &ctx.scene.models[body_name];
    let link = &model.links[site.link];
    let j = link.joint.as_ref().ok_or_else(missing)?;
    let handle = link.parts.iter().find(|p| p.name == "handle").ok_or_else(missing)?;
    let lp = link_pose(model, body_name, site.link, world).ok_or_else(missing)?;
    let at = compose(&lp, &Pose::at(handle.centre)).pos;
    let base = world.bodies.get(body_name).ok_or_else(missing)?.pose;
    let out = horizontal(mat_vec(&base.rot, j.axis.map(|a| -a)));
    let key = joint_key(body_name, j.name);
    let q = world.joints.get(&key).copied().unwrap_or(0.0);
    Ok(DrawerHandle { key, q, at, out })
}

impl DrawerHandle {
    /// `p` moved `d` out of the drawer and `dz` up.
    fn along(&self, p: Vec3, d: f64, dz: f64) -> Vec3 {
        [p[0] + self.out[0] * d, p[1] + self.out[1] * d, p[2] + dz]
    }
}

pub(super) fn drawer(
    ctx: &PlanContext,
    obs: &Observed,
    draw: &mut Draw,
    region: &str,
    open: bool,
) -> Result<Vec<Motion>, ExpertError> {
    let handle = drawer_handle(ctx, obs.world, region)?;
    let yaw = yaw_for_finger_axis(handle.out, hand_yaw(&obs.ee.rot));
    Ok(if open && ctx.drawer_handle_is_low(region) {
        open_from_above(&handle, draw, yaw)
    } else if open {
        open_pinched(&handle, draw, yaw)
    } else {
        push_shut(&handle, draw, yaw)
    })
}

/// From above (a bottom drawer's handle; the inner finger then goes into the drawer front's
/// gap, which works only as long as the contacts give way). Pull to the joint's limit and a
/// little past, stopping once fully open.
fn open_from_above(handle: &DrawerHandle, draw: &mut Draw, yaw: f64) -> Vec<Motion> {
    let speed = draw.speed;
    let grip = [handle.at[0], handle.at[1], handle.at[2] + LOW_GRIP_ABOVE];
    let pull = handle.q + PULL_TRAVEL;
    let stop = Some(StopWhen::JointBelow(handle.key.clone(), FULLY_OPEN));
    vec![
        Motion::to(Reach, wp(handle.along(grip, 0.0, HOVER_ABOVE_GRIP + draw.up()), yaw), OPEN, speed),
        Motion::to(Descend, wp(grip, yaw), OPEN, speed * GRIP_DESCEND_SPEED),
        Motion::grip(Grasp, CLOSE),
        Motion::Path(PathMotion {
            kind: Pull,
            path: vec![wp(handle.along(grip, pull, 0.0), yaw)],
            object: None,
            gripper: CLOSE,
            tolerance: DRAWER_TOLERANCE,
            speed: speed * DRAWER_SLOW_SPEED,
            steps_per_waypoint: DRAWER_STEPS,
            settle: false,
            stop,
        }),
        Motion::grip(Release, OPEN),
        Motion::to(Retreat, wp(handle.along(grip, pull + LOW_RETREAT_OUT, LOW_RETREAT_UP), yaw), OPEN, speed),
    ]
}

/// The hand horizontal, pointing into the cabinet, pinches the handle top and bottom: from
/// above, the inner finger would have to pass through the drawer above (or the carcass top,
/// which overhangs the top drawer's handle by 1.6 cm). The fingers open 1.5 cm each, so the
/// upper one stays under that overhang (2.6 cm above the handle) while the pads close on the
/// 1.2 cm handle. The pad tips stop 3 mm short of the front.
fn open_pinched(handle: &DrawerHandle, draw: &mut Draw, yaw: f64) -> Vec<Motion> {
    let speed = draw.speed;
    let out = handle.out;
    let pinch = hand_pointing([-out[0], -out[1]], true);
    let pitched = |pos: Vec3| Waypoint::oriented(pos, pinch);
    let grip = handle.along(handle.at, PINCH_SHORT_OF_FRONT, 0.0);
    let pull = handle.q + PULL_TRAVEL;
    let preshape = (DRAWER_PINCH_OPENING / FINGER_OPENING_PER_STEP).round() as usize;
    let stop = Some(StopWhen::JointBelow(handle.key.clone(), FULLY_OPEN));
    vec![
        Motion::grip(Grasp, CLOSE),
        Motion::preshape(preshape),
        Motion::to(Reach, pitched(handle.along(grip, PINCH_REACH_OUT, PINCH_REACH_UP + draw.up())), HOLD, speed),
        Motion::Path(PathMotion {
            kind: Descend,
            path: vec![pitched(handle.along(grip, PINCH_LINE_UP_OUT, 0.0)), pitched(grip)],
            object: None,
            gripper: HOLD,
            tolerance: PINCH_TOLERANCE,
            speed: speed * DRAWER_SLOW_SPEED,
            steps_per_waypoint: PINCH_STEPS,
            settle: false,
            stop: None,
        }),
        Motion::grip(Grasp, CLOSE),
        Motion::Path(PathMotion {
            kind: Pull,
            path: vec![pitched(handle.along(grip, pull, 0.0))],
            object: None,
            gripper: CLOSE,
            tolerance: DRAWER_TOLERANCE,
            speed: speed * DRAWER_PULL_SPEED,
            steps_per_waypoint: DRAWER_STEPS,
            settle: false,
            stop,
        }),
        Motion::grip(Release, OPEN),
        Motion::Path(PathMotion {
            kind: Retreat,
            path: vec![
                pitched(handle.along(grip, pull + PINCH_BACK_OUT, 0.0)),
                wp(handle.along(grip, pull + PINCH_RETREAT_OUT, PINCH_RETREAT_UP), yaw),
            ],
            object: None,
            gripper: OPEN,
            tolerance: RETREAT_TOLERANCE,
            speed,
            steps_per_waypoint: RETREAT_STEPS,
            settle: false,
            stop: None,
        }),
    ]
}

/// Push the handle with the closed fingertips, the hand horizontal and its fingers level,
/// until shut. Pointing down, the hand's palm (5.6 cm tall, 4.6 cm above the fingertips) would
/// run into the drawer above before this one is shut; pointing in, it stays 4.6 cm out in
/// front, 2 cm above and below the handle.
fn push_shut(handle: &DrawerHandle, draw: &mut Draw, yaw: f64) -> Vec<Motion> {
    let speed = draw.speed;
    let out = handle.out;
    let level = hand_pointing([-out[0], -out[1]], false);
    let push = |pos: Vec3| Waypoint::oriented(pos, level);
    let tcp = handle.along(handle.at, PUSH_TCP_OUT, 0.0);
    let stop = Some(StopWhen::JointAbove(handle.key.clone(), DRAWER_SHUT));
    vec![
        Motion::to(Reach, push(handle.along(tcp, PUSH_REACH_OUT, PUSH_REACH_UP + draw.up())), CLOSE, speed),
        Motion::to(Descend, push(handle.along(tcp, PUSH_DESCEND_OUT, 0.0)), CLOSE, speed * GRIP_DESCEND_SPEED),
        Motion::Path(PathMotion {
            kind: Push,
            path: vec![push(handle.along(tcp, handle.q - PUSH_PAST_SHUT, 0.0))],
            object: None,
            gripper: CLOSE,
            tolerance: DRAWER_TOLERANCE,
            speed: speed * DRAWER_SLOW_SPEED,
            steps_per_waypoint: DRAWER_STEPS,
            settle: false,
            stop,
        }),
        Motion::Path(PathMotion {
            kind: Retreat,
            path: vec![
                push(handle.along(tcp, PUSH_BACK_OUT, 0.0)),
                wp(handle.along(tcp, PUSH_RETREAT_OUT, PUSH_RETREAT_UP), yaw),
            ],
            object: None,
            gripper: CLOSE,
            tolerance: RETREAT_TOLERANCE,
            speed,
            steps_per_waypoint: RETREAT_STEPS,
            settle: false,
            stop: None,
        }),
    ]
}

/// The microwave door: hinge on the front-left edge, handle at the free edge (`scene.rs`).
pub(super) fn door(
    ctx: &PlanContext,
    obs: &Observed,
    draw: &mut Draw,
    name: &str,
    open: bool,
) -> Result<Vec<Motion>, ExpertError> {
    let world = obs.world;
    let base = world.bodies.get(name).ok_or_else(|| ctx.missing(name))?.pose;
    let model = ctx.model(name)?;
    let missing = || ctx.missing(&format!("{name} door"));
    let link = model
        .links
        .iter()
        .find(|l| l.joint.as_ref().is_some_and(|j| j.kind == JointKind::Hinge))
        .ok_or_else(missing)?;
    let j = link.joint.as_ref().ok_or_else(missing)?;
    let handle = link.parts.iter().find(|p| p.name == "door_handle").ok_or_else(missing)?;
    let key = joint_key(name, j.name);
    let q = world.joints.get(&key).copied().unwrap_or(0.0);
    let hinge = [j.anchor[0], j.anchor[1]];
    let grip = [handle.centre[0], handle.centre[1]];
    let r = (grip[0] - hinge[0]).hypot(grip[1] - hinge[1]);
    let a0 = (grip[1] - hinge[1]).atan2(grip[0] - hinge[0]);
    let z = handle.centre[2];
    let to_world = |p: [f64; 2], dz: f64| compose(&base, &Pose::at([p[0], p[1], z + dz])).pos;
    let current = hand_yaw(&obs.ee.rot);
    // Shutting it, the 18 cm palm lies along the closed door's normal (the finger axis): the
    // sweep, 4 cm outside the panel, pushes it with the palm's end whatever yaw the hand
    // came with (across, the palm's 2.5 cm half width would not reach the panel).
    let front = horizontal(mat_vec(&base.rot, [0.0, -1.0, 0.0]));
    let yaw = if open { current } else { yaw_for_finger_axis(front, current) };
    let speed = draw.speed;
    let n = SWING_WAYPOINTS;
    let (path, reach, stop) = if open {
        // Hook behind the handle's free edge and pull along an arc a little outside it.
        let rr = r + HOOK_OUTSIDE;
        let path: Vec<Waypoint> = (1..=n)
            .map(|k| {
                let a = a0 + q - SWING_OPEN * k as f64 / n as f64;
                wp(to_world([hinge[0] + rr * a.cos(), hinge[1] + rr * a.sin()], 0.0), yaw)
            })
            .collect();
        let start = to_world([grip[0] + HOOK_START[0], grip[1] + HOOK_START[1]], 0.0);
        (path, start, StopWhen::JointBelow(key, DOOR_OPEN))
    } else {
        // From outside the open panel, sweep it shut.
        let rr = r - SWEEP_INSIDE;
        let point = |a: f64| {
            let n = [a.sin(), -a.cos()];
            [hinge[0] + rr * a.cos() + SWEEP_OUTSIDE * n[0], hinge[1] + rr * a.sin() + SWEEP_OUTSIDE * n[1]]
        };
        let a_start = a0 + q - SWEEP_START_BEHIND;
        let path: Vec<Waypoint> = (0..=n)
            .map(|k| wp(to_world(point(a_start + (a0 + SWEEP_PAST_SHUT - a_start) * k as f64 / n as f64), 0.0), yaw))
            .collect();
        let start = path[0].pos;
        (path, start, StopWhen::JointAbove(key, DOOR_SHUT))
    };
    let up = DOOR_HOVER + draw.up();
    let back = wp([obs.ee.pos[0], obs.ee.pos[1], reach[2] + up], yaw);
    // Having shut it, first straight out from the door's face: sliding along it, the palm
    // dragged the door 2 degrees back open by friction (measured with the kinematic palm; the
    // move costs the servoed one nothing).
    let retreat = if open {
        Motion::to(Retreat, back, CLOSE, speed)
    } else {
        let end = path.last().map_or(reach, |w| w.pos);
        let off = wp([end[0] + front[0] * OFF_DOOR_FACE, end[1] + front[1] * OFF_DOOR_FACE, end[2]], yaw);
        Motion::Path(PathMotion {
            kind: Retreat,
            path: vec![off, back],
            object: None,
            gripper: CLOSE,
            tolerance: DOOR_RETREAT_TOLERANCE,
            speed,
            steps_per_waypoint: RETREAT_STEPS,
            settle: false,
            stop: None,
        })
    };
    Ok(vec![
        Motion::to(Reach, wp([reach[0], reach[1], reach[2] + up], yaw), CLOSE, speed),
        Motion::to(Descend, wp(reach, yaw), CLOSE, speed * DOOR_SLOW_SPEED),
        Motion::Path(PathMotion {
            kind: Swing,
            path,
            object: None,
            gripper: CLOSE,
            tolerance: SWING_TOLERANCE,
            speed: speed * DOOR_SLOW_SPEED,
            steps_per_waypoint: SWING_STEPS,
            settle: false,
            stop: Some(stop),
        }),
        retreat,
    ])
}

/// The stove knob: pinch its grip bar across its thin side from above and twist.
pub(super) fn knob(
    ctx: &PlanContext,
    obs: &Observed,
    draw: &mut Draw,
    name: &str,
    on: bool,
) -> Result<Vec<Motion>, ExpertError> {
    let world = obs.world;
    let model = ctx.model(name)?;
    let missing = || ctx.missing(&format!("{name} knob"));
    let (li, link) = model.links.iter().enumerate().find(|(_, l)| l.joint.is_some()).ok_or_else(missing)?;
    let bar = link.parts.iter().find(|p| p.name == "knob_grip").ok_or_else(missing)?;
    let lp = link_pose(model, name, li, world).ok_or_else(missing)?;
    let centre = compose(&lp, &Pose::at(bar.centre)).pos;
    let bh = half_extents(&bar.primitive);
    let thin = if bh[0] < bh[1] { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    let yaw = yaw_for_finger_axis(horizontal(mat_vec(&lp.rot, thin)), hand_yaw(&obs.ee.rot));
    let grip = [centre[0], centre[1], centre[2] - KNOB_GRIP_BELOW];
    // Positive q is "on" and a positive world-z twist turns it that way (upright stove).
    let turn = if on { 1.0 } else { -1.0 } * KNOB_TURN;
    let speed = draw.speed;
    let steps = KNOB_WAYPOINTS;
    let path: Vec<Waypoint> = (1..=steps).map(|k| wp(grip, yaw + turn * k as f64 / steps as f64)).collect();
    Ok(vec![
        Motion::to(Reach, wp([grip[0], grip[1], grip[2] + HOVER_ABOVE_GRIP + draw.up()], yaw), OPEN, speed),
        Motion::to(Descend, wp(grip, yaw), OPEN, speed * GRIP_DESCEND_SPEED),
        Motion::grip(Grasp, CLOSE),
        Motion::Path(PathMotion {
            kind: Turn,
            path,
            object: None,
            gripper: CLOSE,
            tolerance: KNOB_TOLERANCE,
            speed,
            steps_per_waypoint: KNOB_STEPS,
            settle: false,
            stop: None,
        }),
        Motion::grip(Release, OPEN),
        Motion::to(Retreat, wp([grip[0], grip[1], grip[2] + KNOB_RETREAT_UP], yaw + turn), OPEN, speed),
    ])
}
