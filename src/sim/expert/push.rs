//! Pushing a body too wide to grasp (the plate) with the closed fingertips just above the
//! surface ([`Skill::PushTo`](super::Skill::PushTo)): the stroke, the hand's yaw that keeps
//! its 18 cm palm off what stands behind the body, and the detour planned when no yaw clears
//! the straight push.

use super::context::{wp, Draw, PlanContext};
use super::geometry::{highest_under, horizontal, palm_hits, part_boxes, PartBox, PADS_BELOW_TCP};
use super::{ExpertError, PlaceTarget};
use crate::sim::predicates::{BodyState, Pose, WorldState};
use crate::sim::primitives::{hand_yaw, yaw_for_finger_axis, Motion, Observed, PathMotion, PrimitiveKind::*, CLOSE};
use crate::sim::scene::compose;

/// How far behind the body's edge (its radius) the fingertips come down (m).
const START_BEHIND: f64 = 0.02;
/// How far short of the target, past the body's radius, the fingertips stop (m).
const STOP_SHORT: f64 = 0.01;
/// The hand's turns from across a push tried, in units of [`TURN_UNIT`] (across first, then
/// each way in growing steps, up to along the push).
const PUSH_TURNS: [f64; 10] = [0.0, 1.0, -1.0, 2.0, -2.0, 3.0, -3.0, 4.0, -4.0, 6.0];
/// A half turn divided by this is one step of [`PUSH_TURNS`] (15 degrees).
const TURN_UNIT: f64 = 12.0;
/// Height of the closed fingertips above the surface during a push (m).
const TIP_ABOVE_SURFACE: f64 = 0.006;
/// The push's target point varies within this fraction of the region's half size.
const TARGET_JITTER: f64 = 0.5;
/// Height above the push height (m) the hand comes in at and leaves to.
const HOVER: f64 = 0.1;
/// Descent onto the stroke's start, as a fraction of the skill's speed.
const DESCEND_SPEED: f64 = 0.7;
/// The stroke itself, as a fraction of the skill's speed (the hand drives a body ahead of it).
const STROKE_SPEED: f64 = 0.6;
/// The stroke's end tolerance (m) and its step budget: a pushed body slows the hand.
const STROKE_TOLERANCE: f64 = 0.004;
const STROKE_STEPS: usize = 80;
/// How far the hand backs off along the stroke before rising (m), off the pushed body.
const BACK_OFF: f64 = 0.03;
/// The rings (m) of via points a detour tries, nearest first.
const DETOUR_RADII: [f64; 4] = [0.05, 0.08, 0.11, 0.14];
/// Directions tried on each ring (a full turn in this many steps).
const DETOUR_DIRECTIONS: usize = 16;
/// How far inside the table's edges, past the body's radius, a via point must be (m).
const DETOUR_EDGE_MARGIN: f64 = 0.05;
/// Gap (m) around the body at a via point in which nothing may stand.
const DETOUR_GAP: f64 = 0.01;
/// How far off a via point the pushed body may end up (m; it drifts off the stroke's line):
/// the second stroke must have a clear yaw from all of those.
const DETOUR_SLACK: f64 = 0.015;

/// Where a push of a body of `radius` from `start` to `target` (its centre's) puts the TCP:
/// down behind it, and at the end of the stroke, just short of the target; and the push's
/// horizontal direction.
pub(super) struct PushStroke {
    pub from: [f64; 2],
    pub to: [f64; 2],
    pub direction: [f64; 2],
}

impl PushStroke {
    pub fn new(start: [f64; 2], target: [f64; 2], radius: f64) -> PushStroke {
        let d = horizontal([target[0] - start[0], target[1] - start[1], 0.0]);
        let (behind, short) = (radius + START_BEHIND, radius + STOP_SHORT);
        PushStroke {
            from: [start[0] - d[0] * behind, start[1] - d[1] * behind],
            to: [target[0] - d[0] * short, target[1] - d[1] * short],
            direction: d,
        }
    }

    /// The hand's yaw for this stroke at TCP height `z`, nearest `current`: the 18 cm palm
    /// lies along the finger axis, across the push; when that puts it into something standing
    /// behind the object (a cabinet's drawer handle: a force-limited hand stalls on it) the
    /// hand turns, up to along the push, where the palm passes over the object. `None` when
    /// no yaw clears both ends.
    pub fn clear_yaw(&self, parts: &[PartBox], object: &str, z: f64, current: f64) -> Option<f64> {
        let d = self.direction;
        let across = yaw_for_finger_axis([-d[1], d[0]], current);
        let clear =
            |yaw: f64| [self.from, self.to].iter().all(|xy| !palm_hits(parts, [xy[0], xy[1], z], yaw, &[object]));
        PUSH_TURNS.iter().map(|k| across + k * std::f64::consts::PI / TURN_UNIT).find(|&y| clear(y))
    }
}

/// The TCP height of a push: the closed fingertips just above the surface.
pub(super) fn push_height(ctx: &PlanContext) -> f64 {
    ctx.scene.workspace.offset[2] + PADS_BELOW_TCP + TIP_ABOVE_SURFACE
}

/// The radius of a pushed body's footprint: its longer half side.
pub(super) fn push_radius(thing: &BodyState) -> f64 {
    let h = thing.half_extents();
    h[0].max(h[1])
}

/// The points to push `object` to first when no hand yaw clears the straight push onto
/// `region` (a plate 6 cm in front of the cabinet: behind it the palm lands on a drawer handle
/// at every yaw; a force-limited hand stalls there): the point 5 to 14 cm away with the
/// shortest two-leg path whose both strokes have a clear yaw (the second also with the body
/// 1.5 cm off the point), whose footprint is free and inside the table; then the second leg's
/// midpoint. Empty when the straight push is clear, or when no such point exists.
pub(super) fn push_detour(
    ctx: &PlanContext,
    world: &WorldState,
    object: &str,
    region: &str,
) -> Result<Vec<[f64; 2]>, ExpertError> {
    let thing = world.bodies.get(object).ok_or_else(|| ctx.missing(object))?;
    let site = world.sites.get(region).ok_or_else(|| ctx.missing(region))?;
    let parts = part_boxes(ctx, world);
    let (start, target, radius, z) = (
        [thing.pose.pos[0], thing.pose.pos[1]],
        [site.pose.pos[0], site.pose.pos[1]],
        push_radius(thing),
        push_height(ctx),
    );
    let clear = |a: [f64; 2], b: [f64; 2]| PushStroke::new(a, b, radius).clear_yaw(&parts, object, z, 0.0).is_some();
    if clear(start, target) {
        return Ok(Vec::new());
    }
    let ws = &ctx.scene.workspace;
    let length = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let s = DETOUR_SLACK;
    let slack = [[0.0, 0.0], [s, 0.0], [-s, 0.0], [0.0, s], [0.0, -s]];
    let mut best: Option<([f64; 2], f64)> = None;
    for r in DETOUR_RADII {
        for k in 0..DETOUR_DIRECTIONS {
            let a = k as f64 * std::f64::consts::TAU / DETOUR_DIRECTIONS as f64;
            let via = [start[0] + r * a.cos(), start[1] + r * a.sin()];
            let inside = (0..2).all(|i| (via[i] - ws.offset[i]).abs() < ws.size[i] / 2.0 - radius - DETOUR_EDGE_MARGIN);
            let free =
                highest_under(&parts, via, [radius + DETOUR_GAP, radius + DETOUR_GAP], 0.0, &[object], false).is_none();
            let total = r + length(via, target);
            if inside
                && free
                && best.is_none_or(|(_, t)| total < t)
                && clear(start, via)
                && slack.iter().all(|o| clear([via[0] + o[0], via[1] + o[1]], target))
            {
                best = Some((via, total));
            }
        }
    }
    // The long second leg in two strokes, re-aimed halfway: a disc pushed by the fingertips
    // drifts off the stroke's line.
    Ok(best.map(|(via, _)| vec![via, [(via[0] + target[0]) / 2.0, (via[1] + target[1]) / 2.0]]).unwrap_or_default())
}

/// The motions of a push of `object` onto a region (to a jittered point of it) or to a point.
pub(super) fn push_to(
    ctx: &PlanContext,
    obs: &Observed,
    draw: &mut Draw,
    object: &str,
    target: &PlaceTarget,
) -> Result<Vec<Motion>, ExpertError> {
    let world = obs.world;
    let thing = world.bodies.get(object).ok_or_else(|| ctx.missing(object))?;
    let target = match target {
        PlaceTarget::OnRegion(region) => {
            let site = world.sites.get(region).ok_or_else(|| ctx.missing(region))?;
            compose(
                &site.pose,
                &Pose::at([
                    draw.within(site.half_size[0] * TARGET_JITTER),
                    draw.within(site.half_size[1] * TARGET_JITTER),
                    0.0,
                ]),
            )
            .pos
        }
        PlaceTarget::Point(xy) => [xy[0], xy[1], 0.0],
        other => {
            return Err(ExpertError::Plan {
                task: ctx.task.name.clone(),
                atom: format!("PushTo {object}"),
                message: format!("a push goes to a region or a point, not {other:?}"),
            })
        }
    };
    let stroke = PushStroke::new([thing.pose.pos[0], thing.pose.pos[1]], [target[0], target[1]], push_radius(thing));
    let z = push_height(ctx);
    let parts = part_boxes(ctx, world);
    let current = hand_yaw(&obs.ee.rot);
    let yaw = stroke
        .clear_yaw(&parts, object, z, current)
        .unwrap_or_else(|| yaw_for_finger_axis([-stroke.direction[1], stroke.direction[0]], current));
    let (from, to, d) = (stroke.from, stroke.to, stroke.direction);
    let speed = draw.speed * STROKE_SPEED;
    Ok(vec![
        Motion::to(Reach, wp([from[0], from[1], z + HOVER + draw.up()], yaw), CLOSE, draw.speed),
        Motion::to(Descend, wp([from[0], from[1], z], yaw), CLOSE, draw.speed * DESCEND_SPEED),
        Motion::Path(PathMotion {
            kind: Push,
            path: vec![wp([to[0], to[1], z], yaw)],
            object: None,
            gripper: CLOSE,
            tolerance: STROKE_TOLERANCE,
            speed,
            steps_per_waypoint: STROKE_STEPS,
            settle: false,
            stop: None,
        }),
        Motion::to(Retreat, wp([to[0] - d[0] * BACK_OFF, to[1] - d[1] * BACK_OFF, z + HOVER], yaw), CLOSE, draw.speed),
    ])
}
