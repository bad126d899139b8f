//! Where a picked object goes down, for a pick and place (`pick_place.rs`) and for its end in
//! the microwave (`microwave.rs`) alike: the place point and the support under it
//! ([`place_point`]): on a body, in or on a region, beside the goal's other object bound for the
//! same region, as far out of an open drawer as clears what hangs over it (as far out as the
//! lift from one starts: [`drawer_holding`], [`drawer_shift`]); the heights every carry keeps
//! ([`CARRY_CLEARANCE`], [`RELEASE_DROP`]); and the plan both skills continue from
//! ([`PickPlan`]).

use super::context::{Draw, PlanContext};
use super::geometry::{bottom_of, extent_radius, highest_under, top_of, yaw_of, Grasp, PartBox};
use super::{ExpertError, PlaceTarget};
use crate::sim::bddl::{Atom, PredicateKind};
use crate::sim::predicates::{BodyState, Pose, SiteState, Vec3, WorldState, ON_OBJECT_XY_TOLERANCE};
use crate::sim::primitives::{mat_mul, mat_vec, transpose, Motion, PathMotion, PrimitiveKind::Carry, Waypoint};
use crate::sim::scene::compose;

/// Clearance kept over everything while carrying (m).
pub(super) const CARRY_CLEARANCE: f64 = 0.04;
/// Objects are let go this far above their support (m).
pub(super) const RELEASE_DROP: f64 = 0.008;
/// In a drawer, an object goes down (and rises from) as far out along the pull as the
/// region's half size leaves, less its radius and this margin (m) to the drawer's front wall.
const DRAWER_FRONT_MARGIN: f64 = 0.012;
/// On a body, the place point varies within this fraction of LIBERO's On tolerance
/// ([`ON_OBJECT_XY_TOLERANCE`]), keeping half of it for where the object lands.
const ON_BODY_JITTER: f64 = 0.5;
/// In or on a region, the place point varies within the region's half size less this
/// fraction of the object's radius (the object may overhang the region's edge by the rest).
const REGION_FOOTPRINT: f64 = 0.6;
/// Two objects into one region stand at least this fraction of its half size out from its
/// centre, one each side (two moka pots on a burner).
const SIDE_BY_SIDE_MIN: f64 = 0.35;
/// Gap between the footprints of two objects side by side in one region (m).
const SIDE_BY_SIDE_GAP: f64 = 0.01;
/// Jitter of a side-by-side place point along the axis they share (m).
const SIDE_BY_SIDE_JITTER: f64 = 0.01;
/// Into a region, parts whose top is up to this far (m) above the region's top still count as
/// under it.
const CEILING_SLACK: f64 = 0.005;
/// The support under a place point is the highest part under this fraction of the object's
/// half footprint (its edges may overhang a support's edge).
const SUPPORT_FOOTPRINT: f64 = 0.8;
/// Room kept between an object's back and what overhangs an open drawer (m).
const OVERHANG_CLEARANCE: f64 = 0.006;
/// Room kept between an object's front and the drawer's front wall (m).
const FRONT_WALL_CLEARANCE: f64 = 0.004;
/// An object in a drawer stays this far inside the region's front edge (m).
const REGION_EDGE_MARGIN: f64 = 0.005;
/// A part whose bottom is above the region's top less this (m) hangs over the drawer.
const OVERHANG_TOLERANCE: f64 = 0.002;
/// A wall whose near face stands more than this (m) in front of the region's centre is the
/// drawer's front wall.
const FRONT_WALL_MIN_OFFSET: f64 = 0.02;

/// One pick and place as planned: the object, how it is held, where it goes and how high it
/// is carried. Its lift and its lowering at the place are made in `pick_place.rs`, its end in
/// front of the microwave's opening in `microwave.rs`.
pub(super) struct PickPlan<'a> {
    pub object: &'a str,
    pub thing: &'a BodyState,
    pub grasp: Grasp,
    /// The hand's yaw while it holds the object.
    pub yaw: f64,
    /// The place point: the object's origin (x, y) and the support height under it.
    pub place: Vec3,
    /// The height of the object's origin while carried.
    pub carry_z: f64,
    /// The skill's speed.
    pub speed: f64,
}

impl PickPlan<'_> {
    /// A carry of the object to `target`; with `settle`, it ends once the object hangs still.
    pub fn carry(&self, target: Waypoint, settle: bool) -> Motion {
        match Motion::carry(Carry, self.object, target, self.speed) {
            Motion::Path(p) => Motion::Path(PathMotion { settle, ..p }),
            grip => grip,
        }
    }
}

/// The place point for the object's origin (x, y) and the support height under it, and the
/// workspace surface's height.
pub(super) fn place_point(
    ctx: &PlanContext,
    world: &WorldState,
    parts: &[PartBox],
    draw: &mut Draw,
    object: &str,
    target: &PlaceTarget,
) -> Result<(Vec3, f64), ExpertError> {
    let thing = world.bodies.get(object).ok_or_else(|| ctx.missing(object))?;
    let half = thing.half_extents();
    let surface = ctx.scene.workspace.offset[2];
    let xy = match target {
        PlaceTarget::Point(xy) => *xy,
        PlaceTarget::OnBody(base) => {
            let b = world.bodies.get(base).ok_or_else(|| ctx.missing(base))?;
            let j = ON_OBJECT_XY_TOLERANCE * ON_BODY_JITTER;
            [b.pose.pos[0] + draw.within(j), b.pose.pos[1] + draw.within(j)]
        }
        PlaceTarget::OnRegion(region) | PlaceTarget::InRegion(region) => {
            region_place_xy(ctx, world, parts, draw, object, thing, region)?
        }
    };
    // Into a region: only what lies below the region's top can carry the object (a microwave's
    // roof and a cabinet's carcass above a drawer are over it, not under it).
    let ceiling = match target {
        PlaceTarget::InRegion(region) => world.sites.get(region).map(|s| s.pose.pos[2] + s.half_size[2]),
        _ => None,
    };
    let below: Vec<PartBox> =
        parts.iter().filter(|p| ceiling.is_none_or(|c| top_of(&p.state) <= c + CEILING_SLACK)).cloned().collect();
    let support = highest_under(
        &below,
        xy,
        [half[0] * SUPPORT_FOOTPRINT, half[1] * SUPPORT_FOOTPRINT],
        yaw_of(&thing.pose),
        &[object],
        false,
    )
    .unwrap_or(surface);
    Ok(([xy[0], xy[1], support], surface))
}

/// The place point (x, y) in or on `region`: in a drawer, as far out as it fits, clear of the
/// carcass; else a jittered point within the region's slack, or beside the goal's other object
/// bound for the same region.
fn region_place_xy(
    ctx: &PlanContext,
    world: &WorldState,
    parts: &[PartBox],
    draw: &mut Draw,
    object: &str,
    thing: &BodyState,
    region: &str,
) -> Result<[f64; 2], ExpertError> {
    let site = world.sites.get(region).ok_or_else(|| ctx.missing(region))?;
    let radius = extent_radius(thing);
    let mut local = [0.0, 0.0];
    if let Some((_, j)) = ctx.region_joint(region) {
        let out_dir = j.axis.map(|a| -a);
        let shift = drawer_shift(parts, site, thing, object);
        local = [out_dir[0] * shift.max(0.0), out_dir[1] * shift.max(0.0)];
    } else {
        for i in 0..2 {
            let slack = (site.half_size[i] - radius * REGION_FOOTPRINT).max(0.0);
            local[i] = draw.within(slack);
        }
        if let Some((axis, offset)) = side_by_side(ctx, world, site, region, object, thing) {
            local[axis] = offset + draw.within(SIDE_BY_SIDE_JITTER);
        }
    }
    let p = compose(&site.pose, &Pose::at([local[0], local[1], 0.0])).pos;
    Ok([p[0], p[1]])
}

/// Two objects into one region: side by side along the region axis with the most room once
/// both footprints (handles included) fit, at least [`SIDE_BY_SIDE_MIN`] of the half size out
/// from the centre (two moka pots on a burner: along x, as their handles point along y), the
/// goal's first object on the negative side. The axis and the signed offset along it, if the
/// goal puts another object in `region` and both fit.
fn side_by_side(
    ctx: &PlanContext,
    world: &WorldState,
    site: &SiteState,
    region: &str,
    object: &str,
    thing: &BodyState,
) -> Option<(usize, f64)> {
    let other = ctx
        .task
        .goal
        .iter()
        .find(|a| a.args.get(1).map(String::as_str) == Some(region) && a.args[0] != object)
        .and_then(|a| world.bodies.get(&a.args[0]))?;
    let extent = |b: &BodyState, axis: usize| {
        let rel = mat_mul(&transpose(&site.pose.rot), &b.pose.rot);
        let h = b.half_extents();
        (0..3).map(|j| rel[axis][j].abs() * h[j]).sum::<f64>()
    };
    let offset = |axis: usize| {
        (SIDE_BY_SIDE_MIN * site.half_size[axis])
            .max((extent(thing, axis) + extent(other, axis) + SIDE_BY_SIDE_GAP) / 2.0)
    };
    let room = |axis: usize| site.half_size[axis] - offset(axis);
    let axis = if room(0) > room(1) { 0 } else { 1 };
    let first = ctx.task.goal.iter().position(|a| a.args.first().map(String::as_str) == Some(object)).unwrap_or(0) == 0;
    (room(axis) > 0.0).then(|| (axis, if first { -1.0 } else { 1.0 } * offset(axis)))
}

/// The drawer region (a region moved by one joint) that `object` is In, if any.
pub(super) fn drawer_holding<'w>(world: &'w WorldState, object: &str) -> Option<(&'w String, &'w SiteState)> {
    world.sites.iter().find(|(name, s)| {
        s.joints.len() == 1
            && world
                .holds(&Atom {
                    kind: PredicateKind::In,
                    args: vec![object.to_owned(), (*name).clone()],
                    pos: Default::default(),
                })
                .unwrap_or(false)
    })
}

/// How far out of an open drawer's region centre (m, along the pull) an object goes down or
/// rises: as far as the region leaves room for it ([`DRAWER_FRONT_MARGIN`]), or further if
/// that is what it takes to clear what hangs over the drawer ([`drawer_clearance_shift`]).
pub(super) fn drawer_shift(parts: &[PartBox], site: &SiteState, thing: &BodyState, object: &str) -> f64 {
    (site.half_size[1] - extent_radius(thing) - DRAWER_FRONT_MARGIN)
        .max(drawer_clearance_shift(parts, site, thing, object))
}

/// How far out of an open drawer's region centre (m, along the pull) an object must go down so
/// that its back clears what hangs over the drawer (the drawer above, its handle), 6 mm to
/// spare; at most as far as the drawer's front wall leaves it room (4 mm), and never past the
/// region's edge. A 10.7 cm bowl lowered at the centre of the open bottom drawer caught the
/// middle drawer's handle and landed on its side.
fn drawer_clearance_shift(parts: &[PartBox], site: &SiteState, thing: &BodyState, object: &str) -> f64 {
    let out = mat_vec(&site.pose.rot, [0.0, -1.0, 0.0]);
    let across = mat_vec(&site.pose.rot, [1.0, 0.0, 0.0]);
    let centre = site.pose.pos;
    let region_top = centre[2] + site.half_size[2];
    let rel = |p: Vec3, dir: Vec3| (0..3).map(|i| (p[i] - centre[i]) * dir[i]).sum::<f64>();
    // A part's centre and half extent along a horizontal direction, relative to the region.
    let span = |b: &BodyState, dir: Vec3| {
        let h = b.half_extents();
        let reach: f64 = (0..3).map(|j| h[j] * (0..3).map(|i| b.pose.rot[i][j] * dir[i]).sum::<f64>().abs()).sum();
        (rel(b.world_centre(), dir), reach)
    };
    let (_, own) = span(thing, out);
    let (_, own_across) = span(thing, across);
    let beside = |b: &BodyState| {
        let (c, r) = span(b, across);
        (c.abs() - r) < site.half_size[0].max(own_across)
    };
    let nearby = parts.iter().filter(|p| p.body != object && beside(&p.state));
    let mut needed = f64::NEG_INFINITY;
    let mut room = site.half_size[1] - REGION_EDGE_MARGIN;
    for p in nearby {
        let (c, r) = span(&p.state, out);
        if bottom_of(&p.state) > region_top - OVERHANG_TOLERANCE {
            needed = needed.max(c + r + own + OVERHANG_CLEARANCE);
        } else if top_of(&p.state) > centre[2] && c > 0.0 && c - r > FRONT_WALL_MIN_OFFSET {
            // A wall out in front of the centre, standing across the drawer: the front wall.
            room = room.min(c - r - own - FRONT_WALL_CLEARANCE);
        }
    }
    if needed == f64::NEG_INFINITY {
        0.0
    } else {
        needed.min(room)
    }
}
