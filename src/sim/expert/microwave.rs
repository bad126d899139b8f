//! Into the microwave: the end of a pick and place into its region, which brings the held
//! object in front of the opening with the hand on its outer side ([`hang_before_opening`]),
//! and [`Skill::Insert`](super::Skill::Insert), which slides it in, lets go and pushes it to
//! the region's middle.
//!
//! Held off-centre (a mug by its handle), the object is turned about the hand until the hand
//! is on the side facing out of the opening: the object then goes in ahead of the hand, which
//! never has to fit under the roof (a mug hanging from its handle and the palm over it are
//! 16.3 cm tall, the inside 15.6).

use super::context::{wp, Draw, PlanContext};
use super::geometry::{
    bottom_of, dot2, extent_radius, half_extents, highest_under, horizontal, lowest_over, palm_hits, part_boxes,
    scene_top, top_of, wrap_angle, Grasp, PartBox, PADS_BELOW_TCP,
};
use super::place::{place_point, PickPlan, CARRY_CLEARANCE, RELEASE_DROP};
use super::{ExpertError, PlaceTarget};
use crate::sim::predicates::{BodyState, SiteState, Vec3};
use crate::sim::primitives::{
    add, hand_pointing, hand_yaw, mat_vec, norm, sub, transpose, Motion, Observed, PathMotion, PrimitiveKind::*,
    Waypoint, CLOSE, OPEN,
};
use crate::sim::scene::Model;

/// Clearance kept over what lies between the object and the front of the opening while it is
/// carried there (m): the carry goes no higher than that needs, as every lift and lower risks
/// tipping an object held off-centre (a mug by its handle).
pub(super) const MICROWAVE_CARRY_CLEARANCE: f64 = 2.0 * CARRY_CLEARANCE;
/// How far out of the opening, from where it is let go, the held object hangs before it goes
/// in (m).
const MICROWAVE_ENTRY_OUT: f64 = 0.25;
/// Largest turn of the hand per step while it turns a held object about the vertical (rad):
/// a mug swings around its handle, 12 cm out.
const HELD_TURN_PER_STEP: f64 = std::f64::consts::PI / 64.0;
/// A hand closer than this (m, horizontally) to the held object's origin holds it centred:
/// it is not turned before going in.
const OFF_CENTRE: f64 = 0.02;
/// The turn's waypoint tolerance (m) and step budget per waypoint.
const TURN_TOLERANCE: f64 = 0.01;
const TURN_STEPS: usize = 8;
/// Points sampled on the line from the object to the front of the opening, for the highest
/// thing the carry passes over.
const PATH_SAMPLES: usize = 10;
/// Margin (m) around the object's radius over which the carry's path is checked.
const PATH_FOOTPRINT_GAP: f64 = 0.02;
/// Step (m) by which the drop point backs out of the region, from its far half on, while the
/// palm would be under the roof there.
const ENTRY_DEPTH_STEP: f64 = 0.005;
/// How far (m) out in front of the region's near face that search goes at most.
const ENTRY_SEARCH_OUT: f64 = 0.2;
/// Half size (m) of the column over the drop point in which the roof is looked for.
const ROOF_COLUMN_HALF: f64 = 0.02;
/// The roof is the lowest part bottom more than this (m) above the floor.
const ROOF_ABOVE_FLOOR: f64 = 0.02;
/// The object's bottom goes in at least this far (m) above the floor, to pass its front edge.
const FLOOR_CLEARANCE: f64 = 0.012;
/// The object's top goes in at least this far (m) under the roof.
const ROOF_CLEARANCE: f64 = 0.006;
/// Where there is room, the entry height is this much (m) above the lowest.
const ENTRY_ABOVE_LOWEST: f64 = 0.004;
/// The object's push target varies within this fraction of the region's half depth.
const TARGET_DEPTH_JITTER: f64 = 0.2;
/// The pushed object's outer end (a mug's handle) may stay this far (m) out of the region's
/// front face: 2.6 cm inside the closed door.
const OUTER_END_OUT: f64 = 0.01;
/// Fractions of the skill's speed: lowering to the entry height in front of the opening, the
/// slide in, the lower inside, backing off the handle, the descent behind the object and the
/// push.
const ENTRY_LOWER_SPEED: f64 = 0.3;
const SLIDE_IN_SPEED: f64 = 0.6;
const INSIDE_LOWER_SPEED: f64 = 0.5;
const OFF_HANDLE_SPEED: f64 = 0.6;
const PUSH_DESCEND_SPEED: f64 = 0.6;
const PUSH_SPEED: f64 = 0.4;
/// How far the hand backs out off the handle's end after letting go (m).
const OFF_HANDLE: f64 = 0.04;
/// The level fingertips come in this far (m) out behind the released hand's depth, this far
/// above the push height.
const PUSH_REACH_BACK: f64 = 0.14;
const PUSH_REACH_UP: f64 = 0.04;
/// They then descend to the push height this far (m) out behind it.
const PUSH_DESCEND_BACK: f64 = 0.05;
/// The push's end tolerance (m) and step budget.
const PUSH_TOLERANCE: f64 = 0.004;
const PUSH_STEPS: usize = 80;
/// After the push, the fingertips back out this far (m) along the line, then the hand goes
/// this far out of the released point's front, over the scene.
const PUSH_BACK_OUT: f64 = 0.12;
const RETREAT_OUT: f64 = 0.14;
/// The retreat's waypoint tolerance (m) and step budget.
const RETREAT_TOLERANCE: f64 = 0.006;
const RETREAT_STEPS: usize = 40;

/// The horizontal direction out of the microwave's opening (its site's local -y).
fn microwave_front(site: &SiteState) -> [f64; 2] {
    horizontal(mat_vec(&site.pose.rot, [0.0, -1.0, 0.0]))
}

/// In front of the opening on the line into `place`, where a held object waits to go in.
fn microwave_before(site: &SiteState, place: Vec3) -> [f64; 2] {
    let front = microwave_front(site);
    [place[0] + front[0] * MICROWAVE_ENTRY_OUT, place[1] + front[1] * MICROWAVE_ENTRY_OUT]
}

/// The highest top the object passes over on its way from where it stands to the front of
/// the opening of `site` (for the place point `place`), turning about the hand at `grasp` on
/// the way: the carry into the microwave goes only as high as that needs (its roof is not in
/// the way), as every lift and lower risks tipping an object held off-centre (a mug by its
/// handle).
pub(super) fn microwave_path_top(
    parts: &[PartBox],
    thing: &BodyState,
    object: &str,
    grasp: &Grasp,
    site: &SiteState,
    place: Vec3,
    surface: f64,
) -> f64 {
    let before = microwave_before(site, place);
    // The column the object turns through about the hand, and its footprint along the way.
    let hand_xy = [grasp.point[0], grasp.point[1]];
    let turn_reach =
        extent_radius(thing) + norm(sub([hand_xy[0], hand_xy[1], 0.0], [thing.pose.pos[0], thing.pose.pos[1], 0.0]));
    let turning = highest_under(parts, hand_xy, [turn_reach, turn_reach], 0.0, &[object], false).unwrap_or(surface);
    let footprint = extent_radius(thing) + PATH_FOOTPRINT_GAP;
    (0..=PATH_SAMPLES)
        .map(|k| {
            let t = k as f64 / PATH_SAMPLES as f64;
            let xy = [
                thing.pose.pos[0] + (before[0] - thing.pose.pos[0]) * t,
                thing.pose.pos[1] + (before[1] - thing.pose.pos[1]) * t,
            ];
            highest_under(parts, xy, [footprint, footprint], 0.0, &[object], false).unwrap_or(surface)
        })
        .fold(turning, f64::max)
}

/// The end of a pick and place into the microwave of `site`, after the lift `lift`: the
/// object, held off-centre, turned about the hand until the hand is on its side facing out of
/// the opening, then carried in front of the opening, where it is left hanging still;
/// [`insert`] takes it in from there at a height fitted to how it hangs.
pub(super) fn hang_before_opening(pick: &PickPlan, site: &SiteState, lift: &[Waypoint]) -> [Motion; 2] {
    let (grasp, thing, yaw, speed) = (pick.grasp, pick.thing, pick.yaw, pick.speed);
    let front = microwave_front(site);
    let hand = [grasp.point[0] - thing.pose.pos[0], grasp.point[1] - thing.pose.pos[1]];
    let turn = if hand[0].hypot(hand[1]) > OFF_CENTRE {
        wrap_angle(front[1].atan2(front[0]) - hand[1].atan2(hand[0]))
    } else {
        0.0
    };
    let lifted = lift.last().map_or(grasp.point, |w| add(w.pos, sub(grasp.point, thing.pose.pos)));
    let n = ((turn.abs() / HELD_TURN_PER_STEP).ceil() as usize).max(1);
    let path = (1..=n).map(|k| wp(lifted, yaw + turn * k as f64 / n as f64)).collect();
    let before = microwave_before(site, pick.place);
    [
        Motion::Path(PathMotion {
            kind: Turn,
            path,
            object: None,
            gripper: CLOSE,
            tolerance: TURN_TOLERANCE,
            speed,
            steps_per_waypoint: TURN_STEPS,
            settle: false,
            stop: None,
        }),
        pick.carry(wp([before[0], before[1], pick.carry_z], yaw + turn), true),
    ]
}

/// How far the held object reaches from its origin toward the hand, horizontally (m): for a mug
/// held by its handle, the handle's outer end.
fn reach_toward(thing: &BodyState, model: &Model, dir: [f64; 2]) -> f64 {
    let Some(link) = model.links.first() else { return extent_radius(thing) };
    let local = mat_vec(&transpose(&thing.pose.rot), [dir[0], dir[1], 0.0]);
    let along = horizontal(local);
    link.parts
        .iter()
        .map(|p| {
            let h = half_extents(&p.primitive);
            let c = p.centre[0] * along[0] + p.centre[1] * along[1];
            let (ca, sa) = (p.yaw.cos(), p.yaw.sin());
            let u = [ca * along[0] + sa * along[1], -sa * along[0] + ca * along[1]];
            c + h[0] * u[0].abs() + h[1] * u[1].abs()
        })
        .fold(0.0, f64::max)
}

/// The held object into the microwave (after [`hang_before_opening`] brought it in front, the
/// hand on its outer side): slide it in at a height its current tilt fits between floor and
/// roof, as deep as the palm stays out from under the roof, lower it and let go; then the
/// hand, turned level and pointing in (4 cm tall), pushes it with closed fingertips to the
/// region's middle, its outer end (a mug's handle) clear inside the door. The entry height
/// allows for the tilt the object hangs at (the hollow mug within a degree; the solid one
/// drooped 15 to 80, its far bottom edge then catching the floor's front edge, or its rim the
/// roof).
pub(super) fn insert(
    ctx: &PlanContext,
    obs: &Observed,
    draw: &mut Draw,
    object: &str,
    region: &str,
) -> Result<Vec<Motion>, ExpertError> {
    let world = obs.world;
    let thing = world.bodies.get(object).ok_or_else(|| ctx.missing(object))?;
    let model = ctx.model(object)?;
    let site = world.sites.get(region).ok_or_else(|| ctx.missing(region))?;
    let parts = part_boxes(ctx, world);
    let (place, surface) = place_point(ctx, world, &parts, draw, object, &PlaceTarget::InRegion(region.to_owned()))?;
    let origin = thing.pose.pos;
    let hand = [obs.ee.pos[0] - origin[0], obs.ee.pos[1] - origin[1]];
    let grip_height = obs.ee.pos[2] - origin[2];
    let front = microwave_front(site);
    let into = [-front[0], -front[1]];
    let (low, high) = (bottom_of(thing) - origin[2], top_of(thing) - origin[2]);
    let floor = place[2];
    let release_z = floor + RELEASE_DROP - low;
    let hand_z = release_z + grip_height;
    let yaw = hand_yaw(&obs.ee.rot);
    // The origin's line into the region, through the place point; depth 0 level with the
    // region's centre.
    let entry_line = |depth: f64| {
        let d = dot2([place[0] - site.pose.pos[0], place[1] - site.pose.pos[1]], into);
        [place[0] + into[0] * (depth - d), place[1] + into[1] * (depth - d)]
    };
    let hand_at = |depth: f64| {
        let o = entry_line(depth);
        [o[0] + hand[0], o[1] + hand[1], hand_z]
    };
    let mut depth = site.half_size[1];
    while depth > -site.half_size[1] - ENTRY_SEARCH_OUT && palm_hits(&parts, hand_at(depth), yaw, &[object]) {
        depth -= ENTRY_DEPTH_STEP;
    }
    let drop = entry_line(depth);
    let roof = lowest_over(&parts, drop, [ROOF_COLUMN_HALF, ROOF_COLUMN_HALF], &[object], floor + ROOF_ABOVE_FLOOR)
        .unwrap_or(f64::INFINITY);
    let (lowest_entry, highest_entry) = (floor + FLOOR_CLEARANCE - low, roof - ROOF_CLEARANCE - high);
    let entry_z = if lowest_entry <= highest_entry {
        lowest_entry + ENTRY_ABOVE_LOWEST.min((highest_entry - lowest_entry) / 2.0)
    } else {
        (lowest_entry + highest_entry) / 2.0
    };
    let before = entry_line(depth - MICROWAVE_ENTRY_OUT);
    let speed = draw.speed;
    let released = hand_at(depth);
    let out_by = |p: Vec3, d: f64, z: f64| [p[0] + front[0] * d, p[1] + front[1] * d, z];
    // The push: level fingertips at half the object's height, on the released hand's line,
    // until the object's origin is near the region's middle and its outer end at most
    // OUTER_END_OUT out of the region's front face.
    let height = thing.local_max[2] - thing.local_min[2];
    let push_z = floor + height / 2.0;
    let reach = reach_toward(thing, model, [hand[0], hand[1]]);
    let target_depth =
        draw.within(site.half_size[1] * TARGET_DEPTH_JITTER).max(reach - site.half_size[1] - OUTER_END_OUT);
    let tip_depth = target_depth - reach - PADS_BELOW_TCP;
    let tip = |depth: f64, dz: f64| {
        let o = entry_line(depth);
        Waypoint::oriented(
            [o[0] + hand[0] - into[0] * dot2(hand, into), o[1] + hand[1] - into[1] * dot2(hand, into), push_z + dz],
            hand_pointing(into, false),
        )
    };
    let hand_depth = depth + dot2(hand, into);
    let retreat = vec![
        tip(tip_depth - PUSH_BACK_OUT, 0.0),
        wp(out_by(released, RETREAT_OUT, scene_top(&parts, object, surface) + CARRY_CLEARANCE), yaw),
    ];
    Ok(vec![
        Motion::carry(Lower, object, wp([before[0], before[1], entry_z], yaw), speed * ENTRY_LOWER_SPEED),
        Motion::carry(Carry, object, wp([drop[0], drop[1], entry_z], yaw), speed * SLIDE_IN_SPEED),
        Motion::carry(Lower, object, wp([drop[0], drop[1], release_z], yaw), speed * INSIDE_LOWER_SPEED),
        Motion::grip(Release, OPEN),
        // Straight out off the handle's end, then level and in behind the object.
        Motion::to(Retreat, wp(out_by(released, OFF_HANDLE, hand_z), yaw), OPEN, speed * OFF_HANDLE_SPEED),
        Motion::to(Reach, tip(hand_depth - PUSH_REACH_BACK, PUSH_REACH_UP + draw.up()), CLOSE, speed),
        Motion::to(Descend, tip(hand_depth - PUSH_DESCEND_BACK, 0.0), CLOSE, speed * PUSH_DESCEND_SPEED),
        Motion::Path(PathMotion {
            kind: Push,
            path: vec![tip(tip_depth, 0.0)],
            object: None,
            gripper: CLOSE,
            tolerance: PUSH_TOLERANCE,
            speed: speed * PUSH_SPEED,
            steps_per_waypoint: PUSH_STEPS,
            settle: false,
            stop: None,
        }),
        Motion::Path(PathMotion {
            kind: Retreat,
            path: retreat,
            object: None,
            gripper: CLOSE,
            tolerance: RETREAT_TOLERANCE,
            speed,
            steps_per_waypoint: RETREAT_STEPS,
            settle: false,
            stop: None,
        }),
    ])
}
