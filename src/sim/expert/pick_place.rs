//! Pick and place ([`Skill::PickPlace`](super::Skill::PickPlace)): which grasp holds the object
//! (the first of an ordered list of choices that clears its neighbours, [`GRASP_ORDER`]), and the
//! motions: reach, descend, grasp, lift (sliding out of a drawer first), carry at a clearance
//! over the scene, lower, release, retreat. Where the object goes down is `place.rs`'s. Into the
//! microwave the skill ends instead with the object hanging in front of the opening
//! (`microwave.rs` takes it in).

use super::context::{wp, Draw, PlanContext};
use super::geometry::{
    fingers_clear, horizontal, lowest_release_under_palm, palm_clear, part_boxes, scene_top, Grasp, PartBox,
};
use super::grasp::{grasp_candidates, grasp_clear, preference, shifted_grasps, turned_grasps, TOWARD_ROBOT};
use super::microwave::{hang_before_opening, microwave_path_top, MICROWAVE_CARRY_CLEARANCE};
use super::place::{drawer_holding, drawer_shift, place_point, PickPlan, CARRY_CLEARANCE, RELEASE_DROP};
use super::{ExpertError, PlaceTarget};
use crate::sim::predicates::{BodyState, SiteState, Vec3, WorldState};
use crate::sim::primitives::{
    hand_yaw, mat_vec, sub, yaw_for_finger_axis, Motion, Observed, PrimitiveKind::*, Waypoint, CLOSE, OPEN,
};
use crate::sim::scene::Model;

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
/// Height (m) above its resting height an object slides at, just off the drawer's floor, on
/// its way to the drawer's front before it rises.
const DRAWER_SLIDE_LIFT: f64 = 0.004;
/// Shortest slide to the drawer's front worth making before the lift (m).
const MIN_DRAWER_SLIDE: f64 = 0.005;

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
