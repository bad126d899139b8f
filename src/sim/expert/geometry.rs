//! The geometry the experts plan with: every part of the scene's bodies as a box at its current
//! pose ([`PartBox`]), columns over the workspace (what stands under a footprint, how high),
//! and what the hand's palm and open fingers at some pose (a [`Grasp`]) would land on.
//!
//! The hand's sizes are those of `robot.rs` (palm box from 4.6 to 10.2 cm behind the TCP,
//! 4 cm by 18 cm; finger pads 2 cm wide, 1.2 cm thick, reaching 6 mm past the TCP).

use super::context::PlanContext;
use crate::sim::predicates::{boxes_within, BodyState, Pose, Vec3, WorldState};
use crate::sim::primitives::{mat_vec, rotation_exp, yaw_for_finger_axis};
use crate::sim::scene::{compose, joint_key, JointKind, JointSpec, Model, Primitive};

/// Palm bottom above the TCP (m; `robot.rs`: palm box from 4.6 to 10.2 cm behind the TCP).
pub(super) const PALM_ABOVE_TCP: f64 = 0.046;
/// The finger pads reach this far past the TCP (m).
pub(super) const PADS_BELOW_TCP: f64 = 0.006;
/// Half height of the palm box (m; 5.6 cm tall).
const PALM_HALF_HEIGHT: f64 = 0.028;
/// Half extents of the palm box checked for collisions (m): `robot.rs`'s palm (2 x 9 x 2.8 cm)
/// with a 5 mm margin each way.
const PALM_BOX_HALF: Vec3 = [0.025, 0.095, 0.033];
/// Half size (m; across and along the finger axis) of the column over a grasp that the palm
/// needs clear: its 2 x 9 cm half footprint and 1 cm to spare.
pub(super) const PALM_COLUMN_HALF: [f64; 2] = [0.03, 0.1];
/// Half size (m) of the palm's own footprint, for how low it can let an object down over
/// something under it.
const PALM_FOOTPRINT_HALF: [f64; 2] = [0.02, 0.09];
/// Gap kept between the palm and what lies under it at a release (m).
const PALM_RELEASE_GAP: f64 = 0.004;
/// A finger pad's half width across the finger axis (m; `robot.rs`: 2 cm wide).
const PAD_HALF_WIDTH: f64 = 0.01;
/// A finger pad's half thickness along the finger axis (m; 1.2 cm thick).
const PAD_HALF_THICKNESS: f64 = 0.006;
/// Distance (m) along the finger axis from the TCP to an open pad's centre: its inner face at
/// the 4 cm opening of each finger, plus its half thickness.
const OPEN_PAD_CENTRE: f64 = 0.04 + 0.006;
/// Half height of a vertical column (m): taller than anything in a scene, so a column is every
/// height over its footprint.
const COLUMN_HALF_HEIGHT: f64 = 1e3;
/// An object's horizontal radius is at most this many times its longer half side (its
/// footprint's half diagonal overstates round things: a cylinder's is 1.41 times its radius).
const RADIUS_PER_HALF_SIDE: f64 = 1.2;

/// Where and how to pinch an object: the TCP position (world) and the horizontal direction the
/// fingers close along. `grasp.rs` says which grasps an object has; this file, what the hand
/// holding one would hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grasp {
    pub point: Vec3,
    pub finger_axis: [f64; 2],
}

/// One part of a scene body at its current pose.
#[derive(Debug, Clone)]
pub(super) struct PartBox {
    pub body: String,
    /// Whether the part can move (an object, or a fixture's articulated link).
    pub dynamic: bool,
    pub state: BodyState,
}

pub(super) fn half_extents(p: &Primitive) -> Vec3 {
    match *p {
        Primitive::Box { half } => half,
        Primitive::Cylinder { radius, half_height } => [radius, radius, half_height],
    }
}

fn joint_transform(j: &JointSpec, q: f64) -> Pose {
    match j.kind {
        JointKind::Slide => Pose::at(j.axis.map(|a| a * q)),
        JointKind::Hinge => {
            let rot = rotation_exp(j.axis.map(|a| a * q));
            let ra = mat_vec(&rot, j.anchor);
            Pose { pos: [0, 1, 2].map(|i| j.anchor[i] - ra[i]), rot }
        }
    }
}

/// The world pose of link `link` of `body`.
pub(super) fn link_pose(model: &Model, body: &str, link: usize, world: &WorldState) -> Option<Pose> {
    let base = world.bodies.get(body)?.pose;
    Some(match &model.links.get(link)?.joint {
        None => base,
        Some(j) => {
            compose(&base, &joint_transform(j, world.joints.get(&joint_key(body, j.name)).copied().unwrap_or(0.0)))
        }
    })
}

/// Every part of every body of the scene at its pose in `world`.
pub(super) fn part_boxes(ctx: &PlanContext, world: &WorldState) -> Vec<PartBox> {
    let mut out = Vec::new();
    for (name, model) in &ctx.scene.models {
        let is_object = ctx.task.objects.iter().any(|d| &d.name == name);
        for (i, link) in model.links.iter().enumerate() {
            let Some(lp) = link_pose(model, name, i, world) else { continue };
            for part in &link.parts {
                let pose = compose(&lp, &Pose::with_yaw(part.centre, part.yaw));
                out.push(PartBox {
                    body: name.clone(),
                    dynamic: is_object || link.joint.is_some(),
                    state: BodyState::centred(pose, half_extents(&part.primitive)),
                });
            }
        }
    }
    out
}

/// Half of a (possibly tilted) part's vertical extent.
fn vertical_half(b: &BodyState) -> f64 {
    let h = b.half_extents();
    (0..3).map(|j| h[j] * b.pose.rot[2][j].abs()).sum()
}

pub(super) fn top_of(b: &BodyState) -> f64 {
    b.world_centre()[2] + vertical_half(b)
}

pub(super) fn bottom_of(b: &BodyState) -> f64 {
    b.world_centre()[2] - vertical_half(b)
}

/// The lowest part bottom above `above` over a column (a microwave's roof over its floor).
pub(super) fn lowest_over(parts: &[PartBox], xy: [f64; 2], half: [f64; 2], skip: &[&str], above: f64) -> Option<f64> {
    parts
        .iter()
        .filter(|p| !skip.contains(&p.body.as_str()) && column_hits(&p.state, xy, half, 0.0))
        .map(|p| bottom_of(&p.state))
        .filter(|&b| b > above)
        .reduce(f64::min)
}

/// Whether a vertical column of half size `half` (x, y) at `xy`, yawed by `yaw`, overlaps the
/// footprint of `b`.
pub(super) fn column_hits(b: &BodyState, xy: [f64; 2], half: [f64; 2], yaw: f64) -> bool {
    let c = b.world_centre();
    let column = BodyState::centred(Pose::with_yaw([xy[0], xy[1], c[2]], yaw), [half[0], half[1], COLUMN_HALF_HEIGHT]);
    boxes_within(&column, b, 0.0)
}

/// The highest part top under a column, skipping the bodies in `skip`.
pub(super) fn highest_under(
    parts: &[PartBox],
    xy: [f64; 2],
    half: [f64; 2],
    yaw: f64,
    skip: &[&str],
    only_dynamic: bool,
) -> Option<f64> {
    parts
        .iter()
        .filter(|p| !skip.contains(&p.body.as_str()) && (!only_dynamic || p.dynamic))
        .filter(|p| column_hits(&p.state, xy, half, yaw))
        .map(|p| top_of(&p.state))
        .reduce(f64::max)
}

/// The highest top of anything but `skip` (the carried object), for carrying over it.
pub(super) fn scene_top(parts: &[PartBox], skip: &str, surface: f64) -> f64 {
    parts.iter().filter(|p| p.body != skip).map(|p| top_of(&p.state)).fold(surface, f64::max)
}

/// The horizontal radius an object needs (its footprint's half diagonal, at most
/// [`RADIUS_PER_HALF_SIDE`] times its longer half side: round things are not boxes).
pub(super) fn extent_radius(thing: &BodyState) -> f64 {
    let half = thing.half_extents();
    half[0].hypot(half[1]).min(half[0].max(half[1]) * RADIUS_PER_HALF_SIDE)
}

pub(super) fn yaw_of(p: &Pose) -> f64 {
    p.rot[1][0].atan2(p.rot[0][0])
}

/// The unit horizontal direction of `v`.
pub(super) fn horizontal(v: Vec3) -> [f64; 2] {
    let n = (v[0] * v[0] + v[1] * v[1]).sqrt().max(1e-12);
    [v[0] / n, v[1] / n]
}

/// `a` wrapped into (-pi, pi].
pub(super) fn wrap_angle(a: f64) -> f64 {
    let t = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU);
    if t == 0.0 {
        std::f64::consts::PI
    } else {
        t - std::f64::consts::PI
    }
}

pub(super) fn dot2(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

// ---------------------------------------------------------------------------------------------
// What the hand would hit

/// Whether the palm column over grasp `g` is clear of every part but `object`'s: fixtures
/// included, as a force-limited hand stalls on a wine rack beside a bowl.
pub(super) fn palm_clear(parts: &[PartBox], object: &str, g: &Grasp) -> bool {
    let yaw = yaw_for_finger_axis(g.finger_axis, 0.0);
    highest_under(parts, [g.point[0], g.point[1]], PALM_COLUMN_HALF, yaw, &[object], false)
        .is_none_or(|top| top < g.point[2] + PALM_ABOVE_TCP)
}

/// The lowest height (of the held object's origin) at which the palm of a hand at `hand_xy`
/// and `yaw`, holding `object` `grip_height` above its origin, stays [`PALM_RELEASE_GAP`]
/// above whatever movable thing lies under it (a basket's walls); minus infinity over nothing.
pub(super) fn lowest_release_under_palm(
    parts: &[PartBox],
    object: &str,
    hand_xy: [f64; 2],
    yaw: f64,
    grip_height: f64,
) -> f64 {
    highest_under(parts, hand_xy, PALM_FOOTPRINT_HALF, yaw, &[object], true)
        .map_or(f64::NEG_INFINITY, |t| t + PALM_RELEASE_GAP - PALM_ABOVE_TCP - grip_height)
}

/// Whether the palm box (5 mm margin) of a hand with its TCP at `tcp` and yaw `yaw`, pointing
/// down, overlaps any part but those of `skip`.
pub(super) fn palm_hits(parts: &[PartBox], tcp: Vec3, yaw: f64, skip: &[&str]) -> bool {
    let palm = BodyState::centred(
        Pose::with_yaw([tcp[0], tcp[1], tcp[2] + PALM_ABOVE_TCP + PALM_HALF_HEIGHT], yaw),
        PALM_BOX_HALF,
    );
    parts.iter().any(|p| !skip.contains(&p.body.as_str()) && boxes_within(&palm, &p.state, 0.0))
}

/// Whether both open fingers of grasp `g`, moved by `shift`, land on nothing but `object`: a
/// bowl's outer finger on a drawer's front wall closes the drawer as it pinches, or shoves it
/// while the bowl is lowered in. With `sweep` (where the fingers close) the whole stroke must
/// be free too: a finger landing beyond a drawer wall presses the wall as it closes and stalls
/// before it reaches the bowl. Where the fingers only open (a release), a wall in the stroke
/// merely stops one finger.
pub(super) fn fingers_clear(parts: &[PartBox], object: &str, g: &Grasp, shift: Vec3, sweep: bool) -> bool {
    let yaw = yaw_for_finger_axis(g.finger_axis, 0.0);
    let pad_bottom = g.point[2] + shift[2] - PADS_BELOW_TCP;
    // The pad's footprint: its centre's distance from the TCP and its half size along the
    // finger axis (the whole stroke, or the open pad alone).
    let (centre, half_along) = if sweep {
        ((OPEN_PAD_CENTRE + PAD_HALF_THICKNESS) / 2.0, (OPEN_PAD_CENTRE + PAD_HALF_THICKNESS) / 2.0)
    } else {
        (OPEN_PAD_CENTRE, PAD_HALF_THICKNESS)
    };
    [1.0, -1.0].iter().all(|side| {
        let at = [
            g.point[0] + shift[0] + g.finger_axis[0] * side * centre,
            g.point[1] + shift[1] + g.finger_axis[1] * side * centre,
        ];
        highest_under(parts, at, [PAD_HALF_WIDTH, half_along], yaw, &[object], false).is_none_or(|top| top < pad_bottom)
    })
}
