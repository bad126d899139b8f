//! Pick and place ([`Skill::PickPlace`](super::Skill::PickPlace)): where the object goes down
//! (the place point and the support under it), which grasp holds it (the first of an ordered
//! list of choices that clears its neighbours, [`GRASP_ORDER`]), and the motions: reach,
//! descend, grasp, lift (sliding out of a drawer first), carry at a clearance over the scene,
//! lower, release, retreat. Into the microwave the skill ends instead with the object hanging
//! in front of the opening (`microwave.rs` takes it in).

use super::context::{wp, Draw, PlanContext};
use super::geometry::{
    bottom_of, extent_radius, fingers_clear, highest_under, horizontal, lowest_release_under_palm, palm_clear,
    part_boxes, scene_top, top_of, yaw_of, PartBox,
};
use super::grasp::{grasp_candidates, grasp_clear, preference, shifted_grasps, turned_grasps, Grasp, TOWARD_ROBOT};
use super::microwave::{hang_before_opening, microwave_path_top, MICROWAVE_CARRY_CLEARANCE};
use super::planner::drawer_holding;
use super::{ExpertError, PlaceTarget};
use crate::sim::predicates::{BodyState, Pose, SiteState, Vec3, WorldState, ON_OBJECT_XY_TOLERANCE};
use crate::sim::primitives::{
    hand_yaw, mat_mul, mat_vec, sub, transpose, yaw_for_finger_axis, Motion, Observed, PathMotion, PrimitiveKind::*,
    Waypoint, CLOSE, OPEN,
};
use crate::sim::scene::{compose, Model};

/// Clearance kept over everything while carrying (m).
pub(super) const CARRY_CLEARANCE: f64 = 0.04;
/// Objects are let go this far above their support (m).
pub(super) const RELEASE_DROP: f64 = 0.008;
/// Height above the grasp (m) the hand comes in at before it descends onto the object.
const HOVER_ABOVE_GRASP: f64 = 0.08;
/// The descent onto the grasp, as a fraction of the skill's speed.
const DESCEND_SPEED: f64 = 0.7;
/// Lowering onto the support, as a fraction of the skill's speed.
const LOWER_SPEED: f64 = 0.6;
/// The hand retreats to at least this far above its grip at the release (m), clear of the
/// object it let go.
const RETREAT_RISE: f64 = 0.08;
/// An object taller than this many times its longer half side (over twice its width: a
/// bottle, a carton) is tall: pinched near its top, it swings when a carry stops, so its
/// carries wait for it to hang still before lowering.
const TALL_ASPECT: f64 = 4.0;
/// In a drawer, an object goes down (and rises from) as far out along the pull as the
/// region's half size leaves, less its radius and this margin (m) to the drawer's front wall.
const DRAWER_FRONT_MARGIN: f64 = 0.012;
/// Height (m) above its resting height an object slides at, just off the drawer's floor, on
/// its way to the drawer's front before it rises.
const DRAWER_SLIDE_LIFT: f64 = 0.004;
/// Shortest slide to the drawer's front worth making before the lift (m).
const MIN_DRAWER_SLIDE: f64 = 0.005;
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

/// The ways pick and place tries to hold the object, in this order: the first grasp of the
/// first way that passes that way's test is taken.
const GRASP_ORDER: [GraspChoice; 5] =
    [GraspChoice::Clear, GraspChoice::Shifted, GraspChoice::Turned, GraspChoice::ClearAtPick, GraspChoice::Preferred];

/// One way of holding the object ([`GRASP_ORDER`]).
#[derive(Debug, Clone, Copy, PartialEq)]
enum GraspChoice {
    /// A candidate (the preferred first) whose palm and closing fingers are clear at the pick
    /// and whose open fingers land on nothing at the place.
    Clear,
    /// The same test, for the candidates moved along a box's long side.
    Shifted,
    /// The preferred candidate turned about an upright cylinder's axis: only where its palm
    /// lands on a neighbour at the pick, and only to a yaw at which the palm still lets the
    /// object down to its release height at the place (over a basket's walls or an object
    /// already in it, it is let go from too high and bounces out).
    Turned,
    /// Failing those, a candidate or shifted grasp whose palm and fingers are clear at the
    /// pick (a finger may land on a basket's wall at the release, which then only stops it
    /// opening fully).
    ClearAtPick,
    /// The preferred candidate, blocked or not.
    Preferred,
}

/// The grasps of one pick and place and what they are tested against.
struct GraspSearch<'a> {
    parts: &'a [PartBox],
    model: &'a Model,
    thing: &'a BodyState,
    object: &'a str,
    /// The object's grasp candidates, the preferred first.
    candidates: Vec<Grasp>,
    /// The place point ([`place_point`]).
    place: Vec3,
}

impl GraspSearch<'_> {
    /// The first grasp of [`GRASP_ORDER`] that passes its test.
    fn choose(&self) -> Option<Grasp> {
        GRASP_ORDER.iter().find_map(|&choice| self.grasps(choice).into_iter().find(|g| self.accepts(choice, g)))
    }

    /// The grasps of one way of holding the object, in the order they are tried.
    fn grasps(&self, choice: GraspChoice) -> Vec<Grasp> {
        match choice {
            GraspChoice::Clear => self.candidates.clone(),
            GraspChoice::Shifted => self.shifted(),
            GraspChoice::Turned => {
                let blocked = self.candidates.first().filter(|g| !palm_clear(self.parts, self.object, g));
                blocked.map_or_else(Vec::new, |g| turned_grasps(self.model, self.thing, g))
            }
            GraspChoice::ClearAtPick => self.candidates.iter().copied().chain(self.shifted()).collect(),
            GraspChoice::Preferred => self.candidates.first().copied().into_iter().collect(),
        }
    }

    fn shifted(&self) -> Vec<Grasp> {
        self.candidates.iter().flat_map(|g| shifted_grasps(self.model, g)).collect()
    }

    fn accepts(&self, choice: GraspChoice, g: &Grasp) -> bool {
        match choice {
            GraspChoice::Clear | GraspChoice::Shifted => self.clear_at_pick_and_place(g),
            GraspChoice::Turned => self.clear_at_pick_and_place(g) && self.lowers_fully(g),
            GraspChoice::ClearAtPick => grasp_clear(self.parts, self.object, g),
            GraspChoice::Preferred => true,
        }
    }

    /// Whether the palm and the closing fingers of `g` are clear at the pick, and the open
    /// fingers land on nothing else where the object is put down.
    fn clear_at_pick_and_place(&self, g: &Grasp) -> bool {
        let (place, origin) = (self.place, self.thing.pose.pos);
        let to_place = [place[0] - origin[0], place[1] - origin[1], place[2] + RELEASE_DROP - origin[2]];
        grasp_clear(self.parts, self.object, g) && fingers_clear(self.parts, self.object, g, to_place, false)
    }

    /// Whether the palm of a hand holding the object by `g` lets it down to its release height
    /// at the place.
    fn lowers_fully(&self, g: &Grasp) -> bool {
        let (place, origin) = (self.place, self.thing.pose.pos);
        let hand_xy = [place[0] + g.point[0] - origin[0], place[1] + g.point[1] - origin[1]];
        lowest_release_under_palm(
            self.parts,
            self.object,
            hand_xy,
            yaw_for_finger_axis(g.finger_axis, 0.0),
            g.point[2] - origin[2],
        ) <= place[2] + RELEASE_DROP
    }
}

/// One pick and place as planned: the object, how it is held, where it goes and how high it
/// is carried.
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

/// The motions of a pick and place of `object` to `target`, planned from the world of `obs`.
pub(super) fn pick_place(
    ctx: &PlanContext,
    obs: &Observed,
    draw: &mut Draw,
    object: &str,
    target: &PlaceTarget,
) -> Result<Vec<Motion>, ExpertError> {
    let world = obs.world;
    let thing = world.bodies.get(object).ok_or_else(|| ctx.missing(object))?;
    let model = ctx.model(object)?;
    let parts = part_boxes(ctx, world);
    let source_drawer =
        drawer_holding(world, object).and_then(|(name, site)| Some((site, drawer_out(ctx, world, name)?)));
    let candidates = ordered_candidates(ctx, world, model, thing, target, source_drawer);
    let (place, _) = place_point(ctx, world, &parts, draw, object, target)?;
    let search = GraspSearch { parts: &parts, model, thing, object, candidates, place };
    let grasp = search.choose().ok_or_else(|| ExpertError::Plan {
        task: ctx.task.name.clone(),
        atom: object.to_owned(),
        message: "no grasp".into(),
    })?;
    let yaw = yaw_for_finger_axis(grasp.finger_axis, hand_yaw(&obs.ee.rot));
    let surface = ctx.scene.workspace.offset[2];
    let hover = grasp.point[2] + HOVER_ABOVE_GRASP + draw.up();
    let mut carry_z = scene_top(&parts, object, surface) + CARRY_CLEARANCE + draw.up();
    let into_microwave = match target {
        PlaceTarget::InRegion(r) if ctx.is_microwave_region(r) => Some(&world.sites[r]),
        _ => None,
    };
    if let Some(site) = into_microwave {
        carry_z = carry_z.min(
            microwave_path_top(&parts, thing, object, &grasp, site, place, surface)
                + MICROWAVE_CARRY_CLEARANCE
                + draw.up(),
        );
    }
    let pick = PickPlan { object, thing, grasp, yaw, place, carry_z, speed: draw.speed };
    let lift = pick.lift_path(&parts, source_drawer);
    let mut motions = vec![
        Motion::to(Reach, wp([grasp.point[0], grasp.point[1], hover.max(obs.ee.pos[2])], yaw), OPEN, pick.speed),
        Motion::to(Descend, wp(grasp.point, yaw), OPEN, pick.speed * DESCEND_SPEED),
        Motion::grip(Grasp, CLOSE),
        Motion::carry_path(Lift, object, lift.clone(), pick.speed),
    ];
    match into_microwave {
        Some(site) => motions.extend(hang_before_opening(&pick, site, &lift)),
        None => motions.extend(pick.lower_and_release(&parts)),
    }
    Ok(motions)
}

/// The grasp candidates of `thing`, the preferred first: a bowl going into a drawer, or in one
/// (`source_drawer`: its region and the direction out of it), is held by the stave facing out
/// of the drawer; anything else by the grasp lying most toward the robot.
fn ordered_candidates(
    ctx: &PlanContext,
    world: &WorldState,
    model: &Model,
    thing: &BodyState,
    target: &PlaceTarget,
    source_drawer: Option<(&SiteState, [f64; 2])>,
) -> Vec<Grasp> {
    let into_drawer = match target {
        PlaceTarget::InRegion(r) => drawer_out(ctx, world, r),
        _ => None,
    };
    let prefer = into_drawer.or(source_drawer.map(|(_, out)| out)).unwrap_or(TOWARD_ROBOT);
    let mut candidates = grasp_candidates(model, thing);
    candidates.sort_by(|a, b| preference(b, thing, prefer).total_cmp(&preference(a, thing, prefer)));
    candidates
}

/// The horizontal direction that pulls the drawer of `region` out, if `region` is a drawer's.
fn drawer_out(ctx: &PlanContext, world: &WorldState, region: &str) -> Option<[f64; 2]> {
    let (_, j) = ctx.region_joint(region)?;
    Some(horizontal(mat_vec(&world.sites[region].pose.rot, j.axis.map(|a| -a))))
}

impl PickPlan<'_> {
    /// The lift: straight up to the carry height; out of a drawer, first a slide (just off the
    /// floor) to the front of the drawer, as the back of the drawer stays under the carcass
    /// even fully open.
    fn lift_path(&self, parts: &[PartBox], out_of_drawer: Option<(&SiteState, [f64; 2])>) -> Vec<Waypoint> {
        let (pos, yaw, carry_z) = (self.thing.pose.pos, self.yaw, self.carry_z);
        let up = vec![wp([pos[0], pos[1], carry_z], yaw)];
        let Some((site, out)) = out_of_drawer else { return up };
        // Far enough out that it rises clear of what overhangs the drawer (the carcass top
        // over the top drawer caught a bowl's rim and tipped it out of the fingers).
        let shift = drawer_shift(parts, site, self.thing, self.object);
        let ahead = (site.pose.pos[0] + out[0] * shift - pos[0]) * out[0]
            + (site.pose.pos[1] + out[1] * shift - pos[1]) * out[1];
        if ahead > MIN_DRAWER_SLIDE {
            let front = [pos[0] + out[0] * ahead, pos[1] + out[1] * ahead];
            return vec![
                wp([front[0], front[1], pos[2] + DRAWER_SLIDE_LIFT], yaw),
                wp([front[0], front[1], carry_z], yaw),
            ];
        }
        up
    }

    /// A carry of the object to `target`; with `settle`, it ends once the object hangs still.
    pub fn carry(&self, target: Waypoint, settle: bool) -> Motion {
        match Motion::carry(Carry, self.object, target, self.speed) {
            Motion::Path(p) => Motion::Path(PathMotion { settle, ..p }),
            grip => grip,
        }
    }

    /// Carry over the place point, lower until the object's bottom is just above the support
    /// (the palm staying above whatever movable thing lies under it: a basket's walls), let
    /// go and retreat.
    fn lower_and_release(&self, parts: &[PartBox]) -> [Motion; 4] {
        let (place, yaw, carry_z, thing) = (self.place, self.yaw, self.carry_z, self.thing);
        let grip_height = self.grasp.point[2] - thing.pose.pos[2];
        let release_z = place[2] + RELEASE_DROP;
        let extent = thing.half_extents();
        let tall = thing.local_max[2] - thing.local_min[2] > TALL_ASPECT * extent[0].max(extent[1]);
        let offset = sub(self.grasp.point, thing.pose.pos);
        let hand_xy = [place[0] + offset[0], place[1] + offset[1]];
        let release = release_z.max(lowest_release_under_palm(parts, self.object, hand_xy, yaw, grip_height));
        [
            self.carry(wp([place[0], place[1], carry_z], yaw), tall),
            Motion::carry(Lower, self.object, wp([place[0], place[1], release], yaw), self.speed * LOWER_SPEED),
            Motion::grip(Release, OPEN),
            Motion::to(
                Retreat,
                wp([hand_xy[0], hand_xy[1], carry_z.max(release + grip_height + RETREAT_RISE)], yaw),
                OPEN,
                self.speed,
            ),
        ]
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

/// How far out of an open drawer's region centre (m, along the pull) an object goes down or
/// rises: as far as the region leaves room for it ([`DRAWER_FRONT_MARGIN`]), or further if
/// that is what it takes to clear what hangs over the drawer ([`drawer_clearance_shift`]).
fn drawer_shift(parts: &[PartBox], site: &SiteState, thing: &BodyState, object: &str) -> f64 {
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
