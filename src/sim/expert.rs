//! Scripted experts for the 40 tasks (issue 3 item 6): a task plan derived from the BDDL goal
//! atoms, each step a skill made of the motion primitives of [`super::primitives`], with
//! seeded noise so that demonstrations vary while the same seed gives the same demonstration.
//!
//! Plan ([`plan`]): for each goal atom, in this order:
//! 1. drawers that an `In` goal needs open and are not (`open the top drawer and put the bowl
//!    inside`) are opened;
//! 2. `Turnon`/`Turnoff` turn the stove knob (before pots go on the stove, which hides nothing
//!    but keeps the hand away from full burners);
//! 3. `On`/`In` move objects in goal order: pick and place when the object has a grasp (a
//!    thin side, a bowl's rim stave, a mug's or moka pot's handle), else a push (the plate);
//! 4. `Open`/`Close` of drawers and the microwave door, after the objects are in.
//!
//! Skills become primitives when they start ([`Skill::motions`]), from the world state at that
//! moment (object poses, joint values), so every skill sees what the previous ones did.
//! Grasp geometry comes from the stand-in models of `scene.rs` (part sizes, handle and stave
//! parts, drawer handles and joint axes, the microwave hinge); the release height from the
//! surface under the object's footprint at the target.
//!
//! Noise ([`NoiseConfig`]): per episode a speed factor; per skill small offsets of approach
//! heights and place points (within the target's slack); per step Gaussian action noise on the
//! translation. All draws come from one [`SplitMix64`] seeded by the task and the seed.

use super::bddl::{Atom, PredicateKind};
use super::predicates::{ArticulationModel, BodyState, Pose, Vec3, WorldState};
use super::primitives::{
    add, hand_pointing, hand_yaw, mat_vec, norm, step_motion, sub, yaw_for_finger_axis, Motion, MotionState, Observed, PathMotion, PrimitiveKind, StopWhen, Waypoint,
    CLOSE, FINGER_OPENING_PER_STEP, HOLD, OPEN,
};
use super::rng::{hash_name, SplitMix64};
use super::scene::{compose, joint_key, JointKind, JointSpec, Model, Primitive, Scene};
use super::suites::Task;
use std::collections::VecDeque;
use PrimitiveKind::*;

/// Widest thing the fingers can pinch (m): the 8 cm stroke less a margin.
pub const MAX_PINCH_WIDTH: f64 = 0.074;
/// Palm bottom above the TCP (m; `robot.rs`: palm box from 4.6 to 10.2 cm behind the TCP).
const PALM_ABOVE_TCP: f64 = 0.046;
/// The finger pads reach this far past the TCP (m).
const PADS_BELOW_TCP: f64 = 0.006;
/// Lowest TCP height above a surface the hand may grasp at (the pads stop just above it).
const MIN_GRASP_HEIGHT: f64 = 0.008;
/// Clearance kept over everything while carrying (m).
const CARRY_CLEARANCE: f64 = 0.04;
/// Objects are let go this far above their support (m).
const RELEASE_DROP: f64 = 0.008;

/// Errors from planning.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExpertError {
    #[error("task {task}: goal {atom}: {message}")]
    Plan { task: String, atom: String, message: String },
    #[error("task {task}: `{name}` is not in the world state")]
    Missing { task: String, name: String },
}

/// Seeded variation of the demonstrations.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct NoiseConfig {
    /// Per-episode speed factor, uniform in [min_speed, 1] (action units of 5 cm per step).
    pub min_speed: f64,
    /// Standard deviation of the Gaussian noise added to the translation action (action units).
    pub action_std: f64,
    /// Approach heights vary by up to this much (m).
    pub approach_jitter: f64,
    /// Place points vary by this fraction of the target's slack.
    pub place_jitter: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig { min_speed: 0.6, action_std: 0.03, approach_jitter: 0.02, place_jitter: 0.3 }
    }
}

impl NoiseConfig {
    /// No variation at all (for tests of the geometry).
    pub fn none() -> Self {
        NoiseConfig { min_speed: 1.0, action_std: 0.0, approach_jitter: 0.0, place_jitter: 0.0 }
    }
}

/// Where a picked object goes.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum PlaceTarget {
    /// On another body (`On A B`): centred on it.
    OnBody(String),
    /// On a region (`On A R`): on the surface inside it.
    OnRegion(String),
    /// In a region (`In A R`): inside a container's, drawer's or microwave's region.
    InRegion(String),
    /// On the workspace surface at this point (x, y): a staging spot, to move an object out of
    /// the way of a drawer that is about to be opened over it.
    Point([f64; 2]),
}

/// One step of a task plan.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum Skill {
    PickPlace { object: String, target: PlaceTarget },
    /// Slide the held object into the microwave's region through its front, ahead of the hand,
    /// let go, back off, then push it to the region's middle with the level fingertips (after
    /// a `PickPlace` into that region, which ends in front of the opening).
    Insert { object: String, region: String },
    /// Push a body too wide to grasp onto a region (`push the plate to the front of the stove`),
    /// or to a point on the way there ([`PlaceTarget::OnRegion`] or [`PlaceTarget::Point`]).
    PushTo { object: String, target: PlaceTarget },
    /// Pull the drawer carrying `region` fully out, or push it shut.
    OpenDrawer { region: String },
    CloseDrawer { region: String },
    /// Swing the microwave door shut, or open.
    CloseDoor { body: String },
    OpenDoor { body: String },
    /// Turn the stove knob on or off.
    TurnKnob { body: String, on: bool },
}

/// The geometry the skills need: the task's scene models and the workspace surface.
pub struct PlanContext<'a> {
    pub task: &'a Task,
    pub scene: &'a Scene,
}

impl PlanContext<'_> {
    fn model(&self, body: &str) -> Result<&Model, ExpertError> {
        self.scene.models.get(body).ok_or_else(|| ExpertError::Missing { task: self.task.name.clone(), name: body.to_owned() })
    }

    fn fail(&self, atom: &Atom, message: impl Into<String>) -> ExpertError {
        ExpertError::Plan { task: self.task.name.clone(), atom: atom.to_string(), message: message.into() }
    }

    /// The body and the model site behind a region name (`wooden_cabinet_1_top_region`).
    fn site_of(&self, region: &str) -> Option<(&str, &super::scene::SiteSpec)> {
        let r = self.task.region(region)?;
        let model = self.scene.models.get(&r.target)?;
        model.sites.iter().find(|s| s.name == r.name).map(|s| (r.target.as_str(), s))
    }

    /// Whether a drawer's handle is too low to pinch with the hand horizontal: its palm
    /// reaches 9 cm below the TCP, and fixtures stand on the workspace surface.
    fn drawer_handle_is_low(&self, region: &str) -> bool {
        let Some((body, site)) = self.site_of(region) else { return false };
        let handle = self.scene.models[body].links[site.link].parts.iter().find(|p| p.name == "handle");
        handle.is_some_and(|h| h.centre[2] < 0.095)
    }

    /// The joint moving a region's link (a drawer's slide), if any.
    fn region_joint(&self, region: &str) -> Option<(String, JointSpec)> {
        let (body, site) = self.site_of(region)?;
        let joint = self.scene.models[body].links[site.link].joint.clone()?;
        Some((joint_key(body, joint.name), joint))
    }
}

/// The task plan for the goal of `ctx.task`, seen from `world` (the initial state).
pub fn plan(ctx: &PlanContext, world: &WorldState) -> Result<Vec<Skill>, ExpertError> {
    plan_atoms(ctx, world, &ctx.task.goal)
}

/// The plan for the atoms `goal` of `ctx.task`'s goal (all of them, or the ones still unmet
/// when planning again), seen from `world`.
pub fn plan_atoms(ctx: &PlanContext, world: &WorldState, goal: &[Atom]) -> Result<Vec<Skill>, ExpertError> {
    let mut stages = Vec::new();
    let mut opens = Vec::new();
    let mut knobs = Vec::new();
    let mut moves = Vec::new();
    let mut joints = Vec::new();
    for atom in goal {
        let arg = |i: usize| atom.args.get(i).cloned().ok_or_else(|| ctx.fail(atom, format!("expected {} arguments", i + 1)));
        match atom.kind {
            PredicateKind::On | PredicateKind::In => {
                let (object, support) = (arg(0)?, arg(1)?);
                let target = if atom.kind == PredicateKind::In {
                    PlaceTarget::InRegion(support.clone())
                } else if world.sites.contains_key(&support) {
                    PlaceTarget::OnRegion(support.clone())
                } else if world.bodies.contains_key(&support) {
                    PlaceTarget::OnBody(support.clone())
                } else {
                    return Err(ctx.fail(atom, format!("`{support}` is neither a region nor a body of the world state")));
                };
                if let PlaceTarget::InRegion(region) = &target {
                    if let Some((key, joint)) = ctx.region_joint(region) {
                        let open = world.joints.get(&key).is_some_and(|&q| ArticulationModel::CabinetDrawers.is_open(q));
                        if !open && !opens.contains(&Skill::OpenDrawer { region: region.clone() }) {
                            opens.push(Skill::OpenDrawer { region: region.clone() });
                            if let Some(spot) = staging_spot(ctx, world, &key, joint.range[0], &object) {
                                stages.push(Skill::PickPlace { object: object.clone(), target: PlaceTarget::Point(spot) });
                            }
                        }
                    }
                }
                // Out of a drawer opened only part way, where the hand cannot reach the object
                // past the carcass: the drawer is pulled fully open first.
                if let Some(region) = blocked_in_drawer(ctx, world, &object) {
                    if !opens.contains(&Skill::OpenDrawer { region: region.clone() }) {
                        opens.push(Skill::OpenDrawer { region });
                    }
                }
                let model = ctx.model(&object)?;
                let body = world.bodies.get(&object).ok_or_else(|| ExpertError::Missing { task: ctx.task.name.clone(), name: object.clone() })?;
                if grasp_for(model, body, None).is_some() {
                    let insert = match &target {
                        PlaceTarget::InRegion(r) if is_microwave_region(ctx, r) => Some(Skill::Insert { object: object.clone(), region: r.clone() }),
                        _ => None,
                    };
                    moves.extend(clearing_move(ctx, world, &object));
                    moves.push(Skill::PickPlace { object, target });
                    moves.extend(insert);
                } else if let PlaceTarget::OnRegion(region) = target {
                    for via in push_detour(ctx, world, &object, &region)? {
                        moves.push(Skill::PushTo { object: object.clone(), target: PlaceTarget::Point(via) });
                    }
                    moves.push(Skill::PushTo { object, target: PlaceTarget::OnRegion(region) });
                } else {
                    return Err(ctx.fail(atom, format!("`{object}` has no grasp and only region targets can be pushed to")));
                }
            }
            PredicateKind::TurnOn | PredicateKind::TurnOff => knobs.push(Skill::TurnKnob { body: arg(0)?, on: atom.kind == PredicateKind::TurnOn }),
            PredicateKind::Open | PredicateKind::Close => {
                let name = arg(0)?;
                let open = atom.kind == PredicateKind::Open;
                let skill = if world.sites.contains_key(&name) {
                    if open { Skill::OpenDrawer { region: name } } else { Skill::CloseDrawer { region: name } }
                } else {
                    match world.articulations.get(&name).map(|a| a.model) {
                        Some(ArticulationModel::MicrowaveDoor) => if open { Skill::OpenDoor { body: name } } else { Skill::CloseDoor { body: name } },
                        _ => return Err(ctx.fail(atom, "expected a drawer region or the microwave")),
                    }
                };
                joints.push(skill);
            }
        }
    }
    Ok(stages.into_iter().chain(opens).chain(knobs).chain(moves).chain(joints).collect())
}

/// The drawer region holding `object` when that drawer is not fully open (joint above
/// [`FULLY_OPEN`]) and every grasp of the object is blocked (the carcass over the drawer's
/// back under the palm).
fn blocked_in_drawer(ctx: &PlanContext, world: &WorldState, object: &str) -> Option<String> {
    let model = ctx.model(object).ok()?;
    let thing = world.bodies.get(object)?;
    let (region, _) = drawer_holding(world, object)?;
    let (key, _) = ctx.region_joint(region)?;
    if world.joints.get(&key).is_none_or(|&q| q <= FULLY_OPEN) {
        return None;
    }
    (!some_grasp_clear(&part_boxes(ctx, world), model, thing, object)).then(|| region.clone())
}

/// The drawer region (a region moved by one joint) that `object` is In, if any.
fn drawer_holding<'w>(world: &'w WorldState, object: &str) -> Option<(&'w String, &'w super::predicates::SiteState)> {
    world.sites.iter().find(|(name, s)| s.joints.len() == 1 && world.holds(&Atom { kind: PredicateKind::In, args: vec![object.to_owned(), (*name).clone()], pos: Default::default() }).unwrap_or(false))
}

/// Whether some grasp of `body` has its palm column and its closing fingers' stroke clear.
fn some_grasp_clear(parts: &[PartBox], model: &Model, body: &BodyState, object: &str) -> bool {
    grasp_candidates(model, body).iter().any(|g| grasp_clear(parts, object, g))
}

/// Whether grasp `g` of `object` has its palm column and its closing fingers' stroke clear.
fn grasp_clear(parts: &[PartBox], object: &str, g: &Grasp) -> bool {
    palm_clear(parts, object, g) && fingers_clear(parts, object, g, [0.0; 3], true)
}

/// A drawer pulled out at least this far (m) counts as fully open (the pull stops here).
const FULLY_OPEN: f64 = -0.155;

/// Where to put `object` down before the drawer joint `key` is opened (to `open_q`, the
/// joint's pulled-out limit), when the opened drawer would block every grasp of it (the hand
/// descending to a bowl just in front of an open top drawer lands on the drawer and shoves it
/// shut): the nearest free table spot, toward the robot first, at which some grasp is clear
/// with the drawer open. `None` when no grasp is
/// blocked, or no spot within 25 cm helps.
fn staging_spot(ctx: &PlanContext, world: &WorldState, key: &str, open_q: f64, object: &str) -> Option<[f64; 2]> {
    let model = ctx.model(object).ok()?;
    let thing = world.bodies.get(object)?;
    let mut opened = world.clone();
    opened.joints.insert(key.to_owned(), open_q);
    let parts = part_boxes(ctx, &opened);
    let graspable = |b: &BodyState| some_grasp_clear(&parts, model, b, object);
    if graspable(thing) {
        return None;
    }
    free_spot(ctx, &parts, thing, object, |moved| graspable(moved))
}

/// The nearest free table spot for `object` (now `thing`), 10 to 25 cm away, toward the robot
/// (world -x) first, at least 12 cm inside the table's edges, nothing within 2 cm of its
/// footprint in `parts`, where `helps` accepts the object moved there.
fn free_spot(ctx: &PlanContext, parts: &[PartBox], thing: &BodyState, object: &str, helps: impl Fn(&BodyState) -> bool) -> Option<[f64; 2]> {
    let ws = &ctx.scene.workspace;
    let half = thing.half_extents();
    let mut directions: Vec<f64> = (0..16).map(|k| k as f64 * std::f64::consts::TAU / 16.0).collect();
    // Toward the robot (world -x) first.
    directions.sort_by(|a, b| a.cos().total_cmp(&b.cos()));
    for r in [0.10, 0.14, 0.18, 0.22, 0.25] {
        for &a in &directions {
            let xy = [thing.pose.pos[0] + r * a.cos(), thing.pose.pos[1] + r * a.sin()];
            let inside = (0..2).all(|i| (xy[i] - ws.offset[i]).abs() < ws.size[i] / 2.0 - 0.12);
            if !inside || highest_under(parts, xy, [half[0] + 0.02, half[1] + 0.02], yaw_of(&thing.pose), &[object], false).is_some() {
                continue;
            }
            let mut moved = thing.clone();
            moved.pose.pos[0] = xy[0];
            moved.pose.pos[1] = xy[1];
            if helps(&moved) {
                return Some(xy);
            }
        }
    }
    None
}

/// Every grasp [`pick_place`] may take of `body`: the candidates, then the shifted and the
/// turned ones.
fn all_grasps(model: &Model, body: &BodyState) -> Vec<Grasp> {
    let candidates = grasp_candidates(model, body);
    let more: Vec<Grasp> = candidates.iter().flat_map(|g| shifted_grasps(model, g).into_iter().chain(turned_grasps(model, body, g))).collect();
    candidates.into_iter().chain(more).collect()
}

/// When every grasp of `object` has its palm on a movable neighbour (the 18 cm palm, along the
/// finger axis across a 1.8 cm cream cheese box, lands on a milk carton standing beside its
/// long side: a force-limited hand stalls on the carton, a kinematic one shoves it), a pick
/// and place of that neighbour to the nearest free table spot from which it leaves some
/// grasp of `object` clear, and where it is graspable itself; outside every goal region.
fn clearing_move(ctx: &PlanContext, world: &WorldState, object: &str) -> Option<Skill> {
    let model = ctx.model(object).ok()?;
    let thing = world.bodies.get(object)?;
    let parts = part_boxes(ctx, world);
    let own_grasps = all_grasps(model, thing);
    let any_clear = |parts: &[PartBox]| own_grasps.iter().any(|g| grasp_clear(parts, object, g));
    if any_clear(&parts) {
        return None;
    }
    let g = grasp_candidates(model, thing).into_iter().next()?;
    let yaw = yaw_for_finger_axis(g.finger_axis, 0.0);
    let blocker = parts
        .iter()
        .filter(|p| p.body != object && p.dynamic && world.bodies.contains_key(&p.body) && ctx.scene.task.fixtures.iter().all(|f| f.name != p.body))
        .filter(|p| column_hits(&p.state, [g.point[0], g.point[1]], [0.03, 0.1], yaw) && top_of(&p.state) >= g.point[2] + PALM_ABOVE_TCP)
        .max_by(|a, b| top_of(&a.state).total_cmp(&top_of(&b.state)))?
        .body
        .clone();
    let (blocker_model, blocker_state) = (ctx.model(&blocker).ok()?, world.bodies.get(&blocker)?);
    if !some_grasp_clear(&parts, blocker_model, blocker_state, &blocker) {
        return None;
    }
    // The other objects the goal moves, each with every grasp it may be taken by.
    let movers: Vec<(&str, Vec<Grasp>)> = ctx.task.goal.iter().filter_map(|a| a.args.first()).filter(|n| n.as_str() != object && **n != blocker).filter_map(|n| Some((n.as_str(), all_grasps(ctx.model(n).ok()?, world.bodies.get(n)?)))).collect();
    let only_blocker = |ps: &[PartBox]| ps.iter().filter(|p| p.body == blocker).cloned().collect::<Vec<_>>();
    let alone_before = only_blocker(&parts);
    let goal_sites: Vec<&super::predicates::SiteState> = ctx.task.goal.iter().filter_map(|a| a.args.get(1).and_then(|r| world.sites.get(r))).collect();
    let helps = |moved: &BodyState| {
        let in_goal_site = goal_sites.iter().any(|s| {
            let local = s.pose.to_local(moved.pose.pos);
            local[0].abs() < s.half_size[0] + 0.03 && local[1].abs() < s.half_size[1] + 0.03
        });
        // With 2 cm of slack each way for where it ends up (it is let go from the hand).
        let clears_from = |dx: f64, dy: f64| {
            let mut after = world.clone();
            let mut there = moved.clone();
            there.pose.pos[0] += dx;
            there.pose.pos[1] += dy;
            after.bodies.insert(blocker.clone(), there);
            let parts = part_boxes(ctx, &after);
            // Nor may it come under the hand at any grasp of another object the goal moves where
            // it is not now (that object may be blocked at its other grasps by something the
            // hand only grazes: a basket's wall beside the butter).
            let alone_after = only_blocker(&parts);
            let others_stay_graspable = movers.iter().all(|(name, grasps)| grasps.iter().all(|g| !grasp_clear(&alone_before, name, g) || grasp_clear(&alone_after, name, g)));
            any_clear(&parts) && others_stay_graspable
        };
        let slack = [(0.0, 0.0), (0.02, 0.0), (-0.02, 0.0), (0.0, 0.02), (0.0, -0.02)];
        !in_goal_site && some_grasp_clear(&parts, blocker_model, moved, &blocker) && slack.iter().all(|&(dx, dy)| clears_from(dx, dy))
    };
    let spot = free_spot(ctx, &parts, blocker_state, &blocker, helps)?;
    Some(Skill::PickPlace { object: blocker, target: PlaceTarget::Point(spot) })
}

/// Whether the palm column over grasp `g` is clear of every part but `object`'s: fixtures
/// included, as a force-limited hand stalls on a wine rack beside a bowl.
fn palm_clear(parts: &[PartBox], object: &str, g: &Grasp) -> bool {
    let yaw = yaw_for_finger_axis(g.finger_axis, 0.0);
    highest_under(parts, [g.point[0], g.point[1]], [0.03, 0.1], yaw, &[object], false).is_none_or(|top| top < g.point[2] + PALM_ABOVE_TCP)
}

/// The lowest height (of the held object's origin) at which the palm of a hand at `hand_xy`
/// and `yaw`, holding `object` `grip_height` above its origin, stays 4 mm above whatever
/// movable thing lies under it (a basket's walls); minus infinity over nothing.
fn lowest_release_under_palm(parts: &[PartBox], object: &str, hand_xy: [f64; 2], yaw: f64, grip_height: f64) -> f64 {
    highest_under(parts, hand_xy, [0.02, 0.09], yaw, &[object], true).map_or(f64::NEG_INFINITY, |t| t + 0.004 - PALM_ABOVE_TCP - grip_height)
}

/// Whether the palm box (5 mm margin) of a hand with its TCP at `tcp` and yaw `yaw`, pointing
/// down, overlaps any part but those of `skip`.
fn palm_hits(parts: &[PartBox], tcp: Vec3, yaw: f64, skip: &[&str]) -> bool {
    let half = [0.025, 0.095, 0.033];
    let palm = BodyState::centred(Pose::with_yaw([tcp[0], tcp[1], tcp[2] + PALM_ABOVE_TCP + 0.028], yaw), half);
    parts.iter().any(|p| !skip.contains(&p.body.as_str()) && super::predicates::boxes_within(&palm, &p.state, 0.0))
}

/// Whether both open fingers of grasp `g`, moved by `shift`, land on nothing but `object`: a
/// bowl's outer finger on a drawer's front wall closes the drawer as it pinches, or shoves it
/// while the bowl is lowered in. With `sweep` (where the fingers close) the whole stroke must
/// be free too: a finger landing beyond a drawer wall presses the wall as it closes and stalls
/// before it reaches the bowl. Where the fingers only open (a release), a wall in the stroke
/// merely stops one finger.
fn fingers_clear(parts: &[PartBox], object: &str, g: &Grasp, shift: Vec3, sweep: bool) -> bool {
    let yaw = yaw_for_finger_axis(g.finger_axis, 0.0);
    let pad_bottom = g.point[2] + shift[2] - PADS_BELOW_TCP;
    // The pad's half size across and along the finger axis, and the outer reach of the open pad.
    let (across, thick, open_reach) = (0.01, 0.006, 0.04 + 0.006);
    let (centre, half_along) = if sweep { ((open_reach + thick) / 2.0, (open_reach + thick) / 2.0) } else { (open_reach, thick) };
    [1.0, -1.0].iter().all(|side| {
        let at = [g.point[0] + shift[0] + g.finger_axis[0] * side * centre, g.point[1] + shift[1] + g.finger_axis[1] * side * centre];
        highest_under(parts, at, [across, half_along], yaw, &[object], false).is_none_or(|top| top < pad_bottom)
    })
}

// ---------------------------------------------------------------------------------------------
// Part geometry

/// One part of a scene body at its current pose.
#[derive(Debug, Clone)]
struct PartBox {
    body: String,
    /// Whether the part can move (an object, or a fixture's articulated link).
    dynamic: bool,
    state: BodyState,
}

fn half_extents(p: &Primitive) -> Vec3 {
    match *p {
        Primitive::Box { half } => half,
        Primitive::Cylinder { radius, half_height } => [radius, radius, half_height],
    }
}

fn joint_transform(j: &JointSpec, q: f64) -> Pose {
    match j.kind {
        JointKind::Slide => Pose::at(j.axis.map(|a| a * q)),
        JointKind::Hinge => {
            let rot = super::primitives::rotation_exp(j.axis.map(|a| a * q));
            let ra = mat_vec(&rot, j.anchor);
            Pose { pos: [0, 1, 2].map(|i| j.anchor[i] - ra[i]), rot }
        }
    }
}

/// The world pose of link `link` of `body`.
fn link_pose(model: &Model, body: &str, link: usize, world: &WorldState) -> Option<Pose> {
    let base = world.bodies.get(body)?.pose;
    Some(match &model.links.get(link)?.joint {
        None => base,
        Some(j) => compose(&base, &joint_transform(j, world.joints.get(&joint_key(body, j.name)).copied().unwrap_or(0.0))),
    })
}

fn part_boxes(ctx: &PlanContext, world: &WorldState) -> Vec<PartBox> {
    let mut out = Vec::new();
    for (name, model) in &ctx.scene.models {
        let is_object = ctx.task.objects.iter().any(|d| &d.name == name);
        for (i, link) in model.links.iter().enumerate() {
            let Some(lp) = link_pose(model, name, i, world) else { continue };
            for part in &link.parts {
                let pose = compose(&lp, &Pose::with_yaw(part.centre, part.yaw));
                out.push(PartBox { body: name.clone(), dynamic: is_object || link.joint.is_some(), state: BodyState::centred(pose, half_extents(&part.primitive)) });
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

fn top_of(b: &BodyState) -> f64 {
    b.world_centre()[2] + vertical_half(b)
}

fn bottom_of(b: &BodyState) -> f64 {
    b.world_centre()[2] - vertical_half(b)
}

/// The lowest part bottom above `above` over a column (a microwave's roof over its floor).
fn lowest_over(parts: &[PartBox], xy: [f64; 2], half: [f64; 2], skip: &[&str], above: f64) -> Option<f64> {
    parts
        .iter()
        .filter(|p| !skip.contains(&p.body.as_str()) && column_hits(&p.state, xy, half, 0.0))
        .map(|p| bottom_of(&p.state))
        .filter(|&b| b > above)
        .reduce(f64::min)
}

/// Whether a vertical column of half size `half` (x, y) at `xy`, yawed by `yaw`, overlaps the
/// footprint of `b`.
fn column_hits(b: &BodyState, xy: [f64; 2], half: [f64; 2], yaw: f64) -> bool {
    let c = b.world_centre();
    let column = BodyState::centred(Pose::with_yaw([xy[0], xy[1], c[2]], yaw), [half[0], half[1], 1e3]);
    super::predicates::boxes_within(&column, b, 0.0)
}

/// The highest part top under a column, skipping the bodies in `skip`.
fn highest_under(parts: &[PartBox], xy: [f64; 2], half: [f64; 2], yaw: f64, skip: &[&str], only_dynamic: bool) -> Option<f64> {
    parts
        .iter()
        .filter(|p| !skip.contains(&p.body.as_str()) && (!only_dynamic || p.dynamic))
        .filter(|p| column_hits(&p.state, xy, half, yaw))
        .map(|p| top_of(&p.state))
        .reduce(f64::max)
}

// ---------------------------------------------------------------------------------------------
// Grasps

/// Where and how to pinch an object: the TCP position, the horizontal direction the fingers
/// close along, and the TCP height above the object's bottom.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grasp {
    pub point: Vec3,
    pub finger_axis: [f64; 2],
}

fn horizontal(v: Vec3) -> [f64; 2] {
    let n = (v[0] * v[0] + v[1] * v[1]).sqrt().max(1e-12);
    [v[0] / n, v[1] / n]
}

/// The grasp of `model` at `body`'s pose. `prefer` is a horizontal direction: of several
/// candidate points (a bowl's staves), the one lying most that way from the centre is taken
/// (default: toward the robot, world -x).
pub fn grasp_for(model: &Model, body: &BodyState, prefer: Option<[f64; 2]>) -> Option<Grasp> {
    let prefer = prefer.unwrap_or([-1.0, 0.0]);
    grasp_candidates(model, body).into_iter().max_by(|a, b| preference(a, body, prefer).total_cmp(&preference(b, body, prefer)))
}

/// How far a grasp point lies in direction `prefer` from the body's origin.
fn preference(g: &Grasp, body: &BodyState, prefer: [f64; 2]) -> f64 {
    (g.point[0] - body.pose.pos[0]) * prefer[0] + (g.point[1] - body.pose.pos[1]) * prefer[1]
}

/// Every grasp of `model` at `body`'s pose: one per rim stave for a bowl, else one.
pub fn grasp_candidates(model: &Model, body: &BodyState) -> Vec<Grasp> {
    let Some(link) = model.links.first() else { return vec![] };
    let parts = &link.parts;
    let pose = &body.pose;
    let height = body.local_max[2] - body.local_min[2];
    // A bowl: pinch a rim stave across its thickness (radially).
    let staves: Vec<_> = parts.iter().filter(|p| p.name.starts_with("stave")).collect();
    if !staves.is_empty() {
        return staves
            .iter()
            .map(|st| {
                let at = compose(pose, &Pose::at([st.centre[0], st.centre[1], 0.0])).pos;
                Grasp { point: [at[0], at[1], pose.pos[2] + height - 0.016], finger_axis: horizontal(mat_vec(&pose.rot, st.centre)) }
            })
            .collect();
    }
    single_grasp(model, body).into_iter().collect()
}

/// `g` turned about the vertical in steps of pi/8, for an upright cylinder without a handle,
/// which can be pinched across its body at any yaw: the palm, 18 cm along the finger axis,
/// then misses a taller neighbour (a ketchup bottle beside the alphabet soup).
fn turned_grasps(model: &Model, body: &BodyState, g: &Grasp) -> Vec<Grasp> {
    let Some(link) = model.links.first() else { return vec![] };
    let cylinder = link.parts.iter().any(|p| p.name == "body" && matches!(p.primitive, Primitive::Cylinder { .. }));
    if !cylinder || link.parts.iter().any(|p| p.name == "handle") || body.pose.rot[2][2] < 0.99 {
        return vec![];
    }
    let a0 = g.finger_axis[1].atan2(g.finger_axis[0]);
    (1..8).map(|k| {
        let a = a0 + k as f64 * std::f64::consts::PI / 8.0;
        Grasp { finger_axis: [a.cos(), a.sin()], ..*g }
    }).collect()
}

/// `g` moved along a one-part box's long side, half and all the way to where the pads stay
/// 5 mm inside its ends: the 18 cm palm, lying along the finger axis, then clears a neighbour
/// standing off one end (a tomato sauce can beside the cream cheese). Boxes only: a cylinder
/// pinched off its axis is held by a narrower chord.
fn shifted_grasps(model: &Model, g: &Grasp) -> Vec<Grasp> {
    let Some([part]) = model.links.first().map(|l| l.parts.as_slice()) else { return vec![] };
    let Primitive::Box { half } = part.primitive else { return vec![] };
    let reach = half[0].max(half[1]) - 0.015;
    if part.name != "body" || reach < 0.01 {
        return vec![];
    }
    let along = [-g.finger_axis[1], g.finger_axis[0]];
    [-0.5, 0.5, -1.0, 1.0].map(|f| Grasp { point: [g.point[0] + along[0] * f * reach, g.point[1] + along[1] * f * reach, g.point[2]], ..*g }).to_vec()
}

/// The centre and half extents (link frame) of an object's body: its `body` part, or the
/// bounds of a mug's floor and wall staves.
fn body_extent(parts: &[super::scene::Part]) -> Option<(Vec3, Vec3)> {
    if let Some(p) = parts.iter().find(|p| p.name == "body") {
        return Some((p.centre, half_extents(&p.primitive)));
    }
    if !parts.iter().any(|p| super::scene::MUG_WALLS.contains(&p.name)) {
        return None;
    }
    let (lo, hi) = super::scene::parts_bounds(parts.iter().filter(|p| p.name == "floor" || super::scene::MUG_WALLS.contains(&p.name)));
    Some(([0, 1, 2].map(|i| (lo[i] + hi[i]) / 2.0), [0, 1, 2].map(|i| (hi[i] - lo[i]) / 2.0)))
}

fn single_grasp(model: &Model, body: &BodyState) -> Option<Grasp> {
    let parts = &model.links.first()?.parts;
    let pose = &body.pose;
    let height = body.local_max[2] - body.local_min[2];
    let (body_centre, half) = body_extent(parts)?;
    // A handle when the body itself is too wide: pinch the handle across its thin side, high
    // enough that the palm clears the body's top.
    if 2.0 * half[0].min(half[1]) > MAX_PINCH_WIDTH {
        let handle = parts.iter().find(|p| p.name == "handle")?;
        let hh = half_extents(&handle.primitive);
        if 2.0 * hh[0].min(hh[1]) > MAX_PINCH_WIDTH {
            return None;
        }
        let thin_local = if hh[0] < hh[1] { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
        let at = compose(pose, &Pose::at(handle.centre)).pos;
        let handle_top = handle.centre[2] + hh[2];
        let body_top = body_centre[2] + half[2];
        let z = (handle_top - 0.03).max(body_top - PALM_ABOVE_TCP + 0.002);
        return Some(Grasp { point: [at[0], at[1], pose.pos[2] + z], finger_axis: horizontal(mat_vec(&pose.rot, thin_local)) });
    }
    // A solid: across its narrower side, palm just above its top.
    let thin_local = if half[0] <= half[1] { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    let z = (height - PALM_ABOVE_TCP + 0.004).max(MIN_GRASP_HEIGHT.min(height / 2.0));
    let c = compose(pose, &Pose::at([body_centre[0], body_centre[1], 0.0])).pos;
    Some(Grasp { point: [c[0], c[1], pose.pos[2] + z], finger_axis: horizontal(mat_vec(&pose.rot, thin_local)) })
}

// ---------------------------------------------------------------------------------------------
// Skills to motions

/// Per-skill draws: speed and jitter.
struct Draw<'r> {
    rng: &'r mut SplitMix64,
    noise: NoiseConfig,
    speed: f64,
}

impl Draw<'_> {
    fn up(&mut self) -> f64 {
        self.rng.uniform(0.0, self.noise.approach_jitter)
    }

    /// A symmetric offset within `slack` scaled by the place jitter.
    fn within(&mut self, slack: f64) -> f64 {
        let s = (slack * self.noise.place_jitter).max(0.0);
        self.rng.uniform(-s, s)
    }
}

impl Skill {
    /// The primitive kinds this skill runs, in order (for plans and tests).
    pub fn kinds(&self, ctx: &PlanContext) -> Vec<PrimitiveKind> {
        match self {
            Skill::PickPlace { target, .. } => {
                if matches!(target, PlaceTarget::InRegion(r) if is_microwave_region(ctx, r)) {
                    vec![Reach, Descend, Grasp, Lift, Turn, Carry]
                } else {
                    vec![Reach, Descend, Grasp, Lift, Carry, Lower, Release, Retreat]
                }
            }
            Skill::Insert { .. } => vec![Lower, Carry, Lower, Release, Retreat, Reach, Descend, Push, Retreat],
            Skill::PushTo { .. } => vec![Reach, Descend, Push, Retreat],
            Skill::OpenDrawer { region } if ctx.drawer_handle_is_low(region) => vec![Reach, Descend, Grasp, Pull, Release, Retreat],
            Skill::OpenDrawer { .. } => vec![Grasp, Preshape, Reach, Descend, Grasp, Pull, Release, Retreat],
            Skill::CloseDrawer { .. } => vec![Reach, Descend, Push, Retreat],
            Skill::CloseDoor { .. } | Skill::OpenDoor { .. } => vec![Reach, Descend, Swing, Retreat],
            Skill::TurnKnob { .. } => vec![Reach, Descend, Grasp, Turn, Release, Retreat],
        }
    }

    /// This skill's motions when it starts from `obs`, with the noise draws of `rng`.
    pub fn plan_motions(&self, ctx: &PlanContext, obs: &Observed, rng: &mut SplitMix64, noise: NoiseConfig, speed: f64) -> Result<Vec<Motion>, ExpertError> {
        self.motions(ctx, obs, &mut Draw { rng, noise, speed })
    }

    fn motions(&self, ctx: &PlanContext, obs: &Observed, draw: &mut Draw) -> Result<Vec<Motion>, ExpertError> {
        match self {
            Skill::PickPlace { object, target } => pick_place(ctx, obs, draw, object, target),
            Skill::Insert { object, region } => insert(ctx, obs, draw, object, region),
            Skill::PushTo { object, target } => push_to(ctx, obs, draw, object, target),
            Skill::OpenDrawer { region } => drawer(ctx, obs, draw, region, true),
            Skill::CloseDrawer { region } => drawer(ctx, obs, draw, region, false),
            Skill::CloseDoor { body } => door(ctx, obs, draw, body, false),
            Skill::OpenDoor { body } => door(ctx, obs, draw, body, true),
            Skill::TurnKnob { body, on } => knob(ctx, obs, draw, body, *on),
        }
    }
}

fn is_microwave_region(ctx: &PlanContext, region: &str) -> bool {
    ctx.site_of(region).is_some_and(|(body, _)| ctx.scene.models[body].articulation == Some(ArticulationModel::MicrowaveDoor))
}

fn body<'w>(ctx: &PlanContext, world: &'w WorldState, name: &str) -> Result<&'w BodyState, ExpertError> {
    world.bodies.get(name).ok_or_else(|| ExpertError::Missing { task: ctx.task.name.clone(), name: name.to_owned() })
}

fn wp(pos: Vec3, yaw: f64) -> Waypoint {
    Waypoint::down(pos, yaw)
}

/// The highest top of anything but `skip` (the carried object), for carrying over it.
fn scene_top(parts: &[PartBox], skip: &str, surface: f64) -> f64 {
    parts.iter().filter(|p| p.body != skip).map(|p| top_of(&p.state)).fold(surface, f64::max)
}

/// The place point for the object's origin (x, y) and the support height under it.
fn place_point(ctx: &PlanContext, world: &WorldState, parts: &[PartBox], draw: &mut Draw, object: &str, target: &PlaceTarget) -> Result<(Vec3, f64), ExpertError> {
    let thing = body(ctx, world, object)?;
    let half = thing.half_extents();
    let radius = extent_radius(thing);
    let surface = ctx.scene.workspace.offset[2];
    let (xy, skip_parts): ([f64; 2], Vec<&str>) = match target {
        PlaceTarget::Point(xy) => (*xy, vec![object]),
        PlaceTarget::OnBody(base) => {
            let b = body(ctx, world, base)?;
            let j = super::predicates::ON_OBJECT_XY_TOLERANCE * 0.5;
            ([b.pose.pos[0] + draw.within(j), b.pose.pos[1] + draw.within(j)], vec![object])
        }
        PlaceTarget::OnRegion(region) | PlaceTarget::InRegion(region) => {
            let site = world.sites.get(region).ok_or_else(|| ExpertError::Missing { task: ctx.task.name.clone(), name: region.clone() })?;
            let mut local = [0.0, 0.0];
            if let Some((_, j)) = ctx.region_joint(region) {
                // A drawer: put the object as far out as it fits, clear of the carcass.
                let out_dir = j.axis.map(|a| -a);
                let shift = (site.half_size[1] - radius - 0.012).max(drawer_clearance_shift(parts, site, thing, object));
                local = [out_dir[0] * shift.max(0.0), out_dir[1] * shift.max(0.0)];
            } else {
                for i in 0..2 {
                    let slack = (site.half_size[i] - radius * 0.6).max(0.0);
                    local[i] = draw.within(slack);
                }
                // Two objects into one region: side by side along the region axis with the
                // most room once both footprints (handles included) fit, at least 0.35 of the
                // half size out from the centre (two moka pots on a burner: along x, as
                // their handles point along y).
                let other = ctx.task.goal.iter().find(|a| a.args.get(1) == Some(region) && a.args[0] != object).and_then(|a| world.bodies.get(&a.args[0]));
                if let Some(other) = other {
                    let extent = |b: &BodyState, axis: usize| {
                        let rel = super::primitives::mat_mul(&super::primitives::transpose(&site.pose.rot), &b.pose.rot);
                        let h = b.half_extents();
                        (0..3).map(|j| rel[axis][j].abs() * h[j]).sum::<f64>()
                    };
                    let offset = |axis: usize| (0.35 * site.half_size[axis]).max((extent(thing, axis) + extent(other, axis) + 0.01) / 2.0);
                    let room = |axis: usize| site.half_size[axis] - offset(axis);
                    let axis = if room(0) > room(1) { 0 } else { 1 };
                    if room(axis) > 0.0 {
                        let first = ctx.task.goal.iter().position(|a| a.args.first().map(String::as_str) == Some(object)).unwrap_or(0) == 0;
                        local[axis] = if first { -1.0 } else { 1.0 } * offset(axis) + draw.within(0.01);
                    }
                }
            }
            let p = compose(&site.pose, &Pose::at([local[0], local[1], 0.0])).pos;
            ([p[0], p[1]], vec![object])
        }
    };
    // Into a region: only what lies below the region's top can carry the object (a microwave's
    // roof and a cabinet's carcass above a drawer are over it, not under it).
    let ceiling = match target {
        PlaceTarget::InRegion(region) => world.sites.get(region).map(|s| s.pose.pos[2] + s.half_size[2]),
        _ => None,
    };
    let below: Vec<PartBox> = parts.iter().filter(|p| ceiling.is_none_or(|c| top_of(&p.state) <= c + 0.005)).cloned().collect();
    let support = highest_under(&below, xy, [half[0] * 0.8, half[1] * 0.8], yaw_of(&thing.pose), &skip_parts, false).unwrap_or(surface);
    Ok(([xy[0], xy[1], support], surface))
}

/// How far out of an open drawer's region centre (m, along the pull) an object must go down so
/// that its back clears what hangs over the drawer (the drawer above, its handle), 6 mm to
/// spare; at most as far as the drawer's front wall leaves it room (4 mm), and never past the
/// region's edge. A 10.7 cm bowl lowered at the centre of the open bottom drawer caught the
/// middle drawer's handle and landed on its side.
fn drawer_clearance_shift(parts: &[PartBox], site: &super::predicates::SiteState, thing: &BodyState, object: &str) -> f64 {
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
    let mut room = site.half_size[1] - 0.005;
    for p in nearby {
        let (c, r) = span(&p.state, out);
        if bottom_of(&p.state) > region_top - 0.002 {
            needed = needed.max(c + r + own + 0.006);
        } else if top_of(&p.state) > centre[2] && c > 0.0 && c - r > 0.02 {
            // A wall out in front of the centre, standing across the drawer: the front wall.
            room = room.min(c - r - own - 0.004);
        }
    }
    if needed == f64::NEG_INFINITY { 0.0 } else { needed.min(room) }
}

/// The horizontal radius an object needs (its footprint's half diagonal, at most 1.2 times
/// its longer half side: round things are not boxes).
fn extent_radius(thing: &BodyState) -> f64 {
    let half = thing.half_extents();
    half[0].hypot(half[1]).min(half[0].max(half[1]) * 1.2)
}

fn yaw_of(p: &Pose) -> f64 {
    p.rot[1][0].atan2(p.rot[0][0])
}

fn pick_place(ctx: &PlanContext, obs: &Observed, draw: &mut Draw, object: &str, target: &PlaceTarget) -> Result<Vec<Motion>, ExpertError> {
    let world = obs.world;
    let thing = body(ctx, world, object)?;
    let model = ctx.model(object)?;
    let parts = part_boxes(ctx, world);
    let into_drawer = match target {
        PlaceTarget::InRegion(r) => ctx.region_joint(r).map(|(_, j)| {
            let site = &world.sites[r];
            horizontal(mat_vec(&site.pose.rot, j.axis.map(|a| -a)))
        }),
        _ => None,
    };
    // Bowls in or going into a drawer are held by the stave facing out of the drawer.
    let source_drawer = drawer_holding(world, object);
    let from_drawer = source_drawer.and_then(|(name, _)| {
        let (_, j) = ctx.region_joint(name)?;
        Some(horizontal(mat_vec(&world.sites[name].pose.rot, j.axis.map(|a| -a))))
    });
    // Of the candidate grasps, the preferred one whose palm column is clear of movable parts
    // (an opened drawer next to a bowl would be pushed shut by the descending hand).
    let prefer = into_drawer.or(from_drawer).unwrap_or([-1.0, 0.0]);
    let mut candidates = grasp_candidates(model, thing);
    candidates.sort_by(|a, b| preference(b, thing, prefer).total_cmp(&preference(a, thing, prefer)));
    let (place, _) = place_point(ctx, world, &parts, draw, object, target)?;
    // The open fingers must not land on anything else either, where the object is picked
    // and where it is put down.
    let to_place = [place[0] - thing.pose.pos[0], place[1] - thing.pose.pos[1], place[2] + RELEASE_DROP - thing.pose.pos[2]];
    let clear = |g: &Grasp| grasp_clear(&parts, object, g) && fingers_clear(&parts, object, g, to_place, false);
    let shifted = || candidates.iter().flat_map(|g| shifted_grasps(model, g)).find(|g| clear(g));
    // Turned, only where the palm would land on a neighbour at the pick, and only to a yaw at
    // which the palm lets the object down to its release height at the place (over a basket's
    // walls or an object already in it, it is let go from too high and bounces out).
    let lowers_fully = |g: &Grasp| {
        let hand_xy = [place[0] + g.point[0] - thing.pose.pos[0], place[1] + g.point[1] - thing.pose.pos[1]];
        lowest_release_under_palm(&parts, object, hand_xy, yaw_for_finger_axis(g.finger_axis, 0.0), g.point[2] - thing.pose.pos[2]) <= place[2] + RELEASE_DROP
    };
    let turned = || candidates.first().filter(|g| !palm_clear(&parts, object, g)).and_then(|g| turned_grasps(model, thing, g).into_iter().find(|g| clear(g) && lowers_fully(g)));
    // Failing those, a grasp whose palm and fingers are clear at the pick (a finger may land on
    // a basket's wall at the release, which then only stops it opening fully).
    let clear_at_pick = || candidates.iter().copied().chain(candidates.iter().flat_map(|g| shifted_grasps(model, g))).find(|g| grasp_clear(&parts, object, g));
    let grasp = candidates.iter().find(|g| clear(g)).copied().or_else(shifted).or_else(turned).or_else(clear_at_pick).or(candidates.first().copied()).ok_or_else(|| ExpertError::Plan { task: ctx.task.name.clone(), atom: object.to_owned(), message: "no grasp".into() })?;
    let yaw = yaw_for_finger_axis(grasp.finger_axis, hand_yaw(&obs.ee.rot));
    let surface = ctx.scene.workspace.offset[2];
    let grip_height = grasp.point[2] - thing.pose.pos[2];
    let over = scene_top(&parts, object, surface);
    let speed = draw.speed;
    let hover = grasp.point[2] + 0.08 + draw.up();
    let mut carry_z = over + CARRY_CLEARANCE + draw.up();
    // Into the microwave, carried only as high as what lies between here and the front of the
    // opening needs (its roof is not in the way): it goes in low, and every lift and lower
    // risks tipping an object held off-centre (a mug by its handle).
    let into_microwave = matches!(target, PlaceTarget::InRegion(r) if is_microwave_region(ctx, r));
    if let (true, PlaceTarget::InRegion(r)) = (into_microwave, target) {
        let before = microwave_before(&world.sites[r], place);
        // The column the object turns through about the hand, and its footprint along the way.
        let hand_xy = [grasp.point[0], grasp.point[1]];
        let turn_reach = extent_radius(thing) + norm(sub([hand_xy[0], hand_xy[1], 0.0], [thing.pose.pos[0], thing.pose.pos[1], 0.0]));
        let turning = highest_under(&parts, hand_xy, [turn_reach, turn_reach], 0.0, &[object], false).unwrap_or(surface);
        let footprint = extent_radius(thing) + 0.02;
        let top = (0..=10).map(|k| {
            let t = k as f64 / 10.0;
            let xy = [thing.pose.pos[0] + (before[0] - thing.pose.pos[0]) * t, thing.pose.pos[1] + (before[1] - thing.pose.pos[1]) * t];
            highest_under(&parts, xy, [footprint, footprint], 0.0, &[object], false).unwrap_or(surface)
        }).fold(turning, f64::max);
        carry_z = carry_z.min(top + 2.0 * CARRY_CLEARANCE + draw.up());
    }
    let release_z = place[2] + RELEASE_DROP;
    // A tall object pinched near its top (a bottle, a carton) swings when a carry stops:
    // those carries wait for it to hang still before lowering.
    let extent = thing.half_extents();
    let tall = thing.local_max[2] - thing.local_min[2] > 4.0 * extent[0].max(extent[1]);
    let carry = |target: Waypoint, speed: f64, settle: bool| match Motion::carry(Carry, object, target, speed) {
        Motion::Path(p) => Motion::Path(PathMotion { settle, ..p }),
        grip => grip,
    };
    // Out of a drawer: the back of the drawer stays under the carcass even fully open, so the
    // object first slides (just off the floor) to the front of the drawer, then rises.
    let mut lift = vec![wp([thing.pose.pos[0], thing.pose.pos[1], carry_z], yaw)];
    if let (Some((_, site)), Some(out)) = (source_drawer, from_drawer) {
        let radius = extent_radius(thing);
        // Far enough out that it rises clear of what overhangs the drawer (the carcass top
        // over the top drawer caught a bowl's rim and tipped it out of the fingers).
        let shift = (site.half_size[1] - radius - 0.012).max(drawer_clearance_shift(&parts, site, thing, object));
        let ahead = (site.pose.pos[0] + out[0] * shift - thing.pose.pos[0]) * out[0] + (site.pose.pos[1] + out[1] * shift - thing.pose.pos[1]) * out[1];
        if ahead > 0.005 {
            let front = [thing.pose.pos[0] + out[0] * ahead, thing.pose.pos[1] + out[1] * ahead];
            lift = vec![wp([front[0], front[1], thing.pose.pos[2] + 0.004], yaw), wp([front[0], front[1], carry_z], yaw)];
        }
    }
    let mut motions = vec![
        Motion::to(Reach, wp([grasp.point[0], grasp.point[1], hover.max(obs.ee.pos[2])], yaw), OPEN, speed),
        Motion::to(Descend, wp(grasp.point, yaw), OPEN, speed * 0.7),
        Motion::grip(Grasp, CLOSE),
        Motion::carry_path(Lift, object, lift.clone(), speed),
    ];
    if let PlaceTarget::InRegion(r) = target {
        if is_microwave_region(ctx, r) {
            // Into the microwave: this skill ends with the object hanging still in front of it,
            // and [`Skill::Insert`] takes it in from there at a height fitted to how it hangs.
            // Held off-centre (a mug by its handle), it is first turned about the hand until
            // the hand is on the side facing out of the opening: the object then goes in ahead
            // of the hand, which never has to fit under the roof (a mug hanging from its
            // handle and the palm over it are 16.3 cm tall, the inside 15.6).
            let site = &world.sites[r];
            let front = microwave_front(site);
            let hand = [grasp.point[0] - thing.pose.pos[0], grasp.point[1] - thing.pose.pos[1]];
            let turn = if hand[0].hypot(hand[1]) > 0.02 { wrap_angle(front[1].atan2(front[0]) - hand[1].atan2(hand[0])) } else { 0.0 };
            let lifted = lift.last().map_or(grasp.point, |w| add(w.pos, sub(grasp.point, thing.pose.pos)));
            let n = ((turn.abs() / HELD_TURN_PER_STEP).ceil() as usize).max(1);
            let path = (1..=n).map(|k| wp(lifted, yaw + turn * k as f64 / n as f64)).collect();
            motions.push(Motion::Path(PathMotion { kind: Turn, path, object: None, gripper: CLOSE, tolerance: 0.01, speed, steps_per_waypoint: 8, settle: false, stop: None }));
            let before = microwave_before(site, place);
            motions.push(carry(wp([before[0], before[1], carry_z], yaw + turn), speed, true));
            return Ok(motions);
        }
    }
    // Lower until the object's bottom is just above the support; the palm stays above whatever
    // movable thing lies under it (a basket's walls).
    let offset = sub(grasp.point, thing.pose.pos);
    let hand_xy = [place[0] + offset[0], place[1] + offset[1]];
    let release = release_z.max(lowest_release_under_palm(&parts, object, hand_xy, yaw, grip_height));
    motions.extend([
        carry(wp([place[0], place[1], carry_z], yaw), speed, tall),
        Motion::carry(Lower, object, wp([place[0], place[1], release], yaw), speed * 0.6),
        Motion::grip(Release, OPEN),
        Motion::to(Retreat, wp([hand_xy[0], hand_xy[1], carry_z.max(release + grip_height + 0.08)], yaw), OPEN, speed),
    ]);
    Ok(motions)
}

/// How far out of the opening, from where it is let go, the held object hangs before it goes
/// in (m).
const MICROWAVE_ENTRY_OUT: f64 = 0.25;
/// Largest turn of the hand per step while it turns a held object about the vertical (rad):
/// a mug swings around its handle, 12 cm out.
const HELD_TURN_PER_STEP: f64 = std::f64::consts::PI / 64.0;

/// The horizontal direction out of the microwave's opening (its site's local -y).
fn microwave_front(site: &super::predicates::SiteState) -> [f64; 2] {
    horizontal(mat_vec(&site.pose.rot, [0.0, -1.0, 0.0]))
}

/// In front of the opening on the line into `place`, where a held object waits to go in.
fn microwave_before(site: &super::predicates::SiteState, place: Vec3) -> [f64; 2] {
    let front = microwave_front(site);
    [place[0] + front[0] * MICROWAVE_ENTRY_OUT, place[1] + front[1] * MICROWAVE_ENTRY_OUT]
}

/// `a` wrapped into (-pi, pi].
fn wrap_angle(a: f64) -> f64 {
    let t = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU);
    if t == 0.0 { std::f64::consts::PI } else { t - std::f64::consts::PI }
}

fn dot2(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// How far the held object reaches from its origin toward the hand, horizontally (m): for a mug
/// held by its handle, the handle's outer end.
fn reach_toward(thing: &BodyState, model: &Model, dir: [f64; 2]) -> f64 {
    let Some(link) = model.links.first() else { return extent_radius(thing) };
    let local = mat_vec(&super::primitives::transpose(&thing.pose.rot), [dir[0], dir[1], 0.0]);
    let along = horizontal(local);
    link.parts.iter().map(|p| {
        let h = half_extents(&p.primitive);
        let c = p.centre[0] * along[0] + p.centre[1] * along[1];
        let (ca, sa) = (p.yaw.cos(), p.yaw.sin());
        let u = [ca * along[0] + sa * along[1], -sa * along[0] + ca * along[1]];
        c + h[0] * u[0].abs() + h[1] * u[1].abs()
    }).fold(0.0, f64::max)
}

/// The held object into the microwave (after [`Skill::PickPlace`] brought it in front, the hand
/// on its outer side): slide it in at a height its current tilt fits between floor and roof, as
/// deep as the palm stays out from under the roof, lower it and let go; then the hand, turned
/// level and pointing in (4 cm tall), pushes it with closed fingertips to the region's middle,
/// its outer end (a mug's handle) clear inside the door. The entry height allows for the tilt
/// the object hangs at (the hollow mug within a degree; the solid one drooped 15 to 80, its far
/// bottom edge then catching the floor's front edge, or its rim the roof).
fn insert(ctx: &PlanContext, obs: &Observed, draw: &mut Draw, object: &str, region: &str) -> Result<Vec<Motion>, ExpertError> {
    let world = obs.world;
    let thing = body(ctx, world, object)?;
    let model = ctx.model(object)?;
    let site = world.sites.get(region).ok_or_else(|| ExpertError::Missing { task: ctx.task.name.clone(), name: region.to_owned() })?;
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
    while depth > -site.half_size[1] - 0.2 && palm_hits(&parts, hand_at(depth), yaw, &[object]) {
        depth -= 0.005;
    }
    let drop = entry_line(depth);
    let roof = lowest_over(&parts, drop, [0.02, 0.02], &[object], floor + 0.02).unwrap_or(f64::INFINITY);
    let (lowest_entry, highest_entry) = (floor + 0.012 - low, roof - 0.006 - high);
    let entry_z = if lowest_entry <= highest_entry { lowest_entry + (0.004f64).min((highest_entry - lowest_entry) / 2.0) } else { (lowest_entry + highest_entry) / 2.0 };
    let before = entry_line(depth - MICROWAVE_ENTRY_OUT);
    let speed = draw.speed;
    let released = hand_at(depth);
    let out_by = |p: Vec3, d: f64, z: f64| [p[0] + front[0] * d, p[1] + front[1] * d, z];
    // The push: level fingertips at half the object's height, on the released hand's line,
    // until the object's origin is near the region's middle and its outer end at most 1 cm out
    // of the region's front face (2.6 cm inside the closed door).
    let height = thing.local_max[2] - thing.local_min[2];
    let push_z = floor + height / 2.0;
    let reach = reach_toward(thing, model, [hand[0], hand[1]]);
    let target_depth = draw.within(site.half_size[1] * 0.2).max(reach - site.half_size[1] - 0.01);
    let tip_depth = target_depth - reach - PADS_BELOW_TCP;
    let tip = |depth: f64, dz: f64| {
        let o = entry_line(depth);
        Waypoint::oriented([o[0] + hand[0] - into[0] * dot2(hand, into), o[1] + hand[1] - into[1] * dot2(hand, into), push_z + dz], hand_pointing(into, false))
    };
    let hand_depth = depth + dot2(hand, into);
    Ok(vec![
        Motion::carry(Lower, object, wp([before[0], before[1], entry_z], yaw), speed * 0.3),
        Motion::carry(Carry, object, wp([drop[0], drop[1], entry_z], yaw), speed * 0.6),
        Motion::carry(Lower, object, wp([drop[0], drop[1], release_z], yaw), speed * 0.5),
        Motion::grip(Release, OPEN),
        // Straight out off the handle's end, then level and in behind the object.
        Motion::to(Retreat, wp(out_by(released, 0.04, hand_z), yaw), OPEN, speed * 0.6),
        Motion::to(Reach, tip(hand_depth - 0.14, 0.04 + draw.up()), CLOSE, speed),
        Motion::to(Descend, tip(hand_depth - 0.05, 0.0), CLOSE, speed * 0.6),
        Motion::Path(PathMotion { kind: Push, path: vec![tip(tip_depth, 0.0)], object: None, gripper: CLOSE, tolerance: 0.004, speed: speed * 0.4, steps_per_waypoint: 80, settle: false, stop: None }),
        Motion::Path(PathMotion { kind: Retreat, path: vec![tip(tip_depth - 0.12, 0.0), wp(out_by(released, 0.14, scene_top(&parts, object, surface) + CARRY_CLEARANCE), yaw)], object: None, gripper: CLOSE, tolerance: 0.006, speed, steps_per_waypoint: 40, settle: false, stop: None }),
    ])
}

/// Where a push of a body of `radius` from `start` to `target` (its centre's) puts the TCP:
/// down behind it, and at the end of the stroke, just short of the target; and the push's
/// horizontal direction.
struct PushStroke {
    from: [f64; 2],
    to: [f64; 2],
    direction: [f64; 2],
}

impl PushStroke {
    fn new(start: [f64; 2], target: [f64; 2], radius: f64) -> PushStroke {
        let d = horizontal([target[0] - start[0], target[1] - start[1], 0.0]);
        let (behind, short) = (radius + 0.02, radius + 0.01);
        PushStroke { from: [start[0] - d[0] * behind, start[1] - d[1] * behind], to: [target[0] - d[0] * short, target[1] - d[1] * short], direction: d }
    }

    /// The hand's yaw for this stroke at TCP height `z`, nearest `current`: the 18 cm palm
    /// lies along the finger axis, across the push; when that puts it into something standing
    /// behind the object (a cabinet's drawer handle: a force-limited hand stalls on it) the
    /// hand turns, up to along the push, where the palm passes over the object. `None` when
    /// no yaw clears both ends.
    fn clear_yaw(&self, parts: &[PartBox], object: &str, z: f64, current: f64) -> Option<f64> {
        let d = self.direction;
        let across = yaw_for_finger_axis([-d[1], d[0]], current);
        let clear = |yaw: f64| [self.from, self.to].iter().all(|xy| !palm_hits(parts, [xy[0], xy[1], z], yaw, &[object]));
        PUSH_TURNS.iter().map(|k| across + k * std::f64::consts::PI / 12.0).find(|&y| clear(y))
    }
}

/// The hand's turns from across a push tried, in twelfths of a half turn.
const PUSH_TURNS: [f64; 10] = [0.0, 1.0, -1.0, 2.0, -2.0, 3.0, -3.0, 4.0, -4.0, 6.0];

/// The TCP height of a push: the closed fingertips just above the surface.
fn push_height(ctx: &PlanContext) -> f64 {
    ctx.scene.workspace.offset[2] + PADS_BELOW_TCP + 0.006
}

fn push_radius(thing: &BodyState) -> f64 {
    let h = thing.half_extents();
    h[0].max(h[1])
}

/// The points to push `object` to first when no hand yaw clears the straight push onto
/// `region` (a plate 6 cm in front of the cabinet: behind it the palm lands on a drawer handle
/// at every yaw; a force-limited hand stalls there): the point 5 to 14 cm away with the
/// shortest two-leg path whose both strokes have a clear yaw (the second also with the body
/// 1.5 cm off the point), whose footprint is free and inside the table; then the second leg's
/// midpoint. Empty when the straight push is clear, or when no such point exists.
fn push_detour(ctx: &PlanContext, world: &WorldState, object: &str, region: &str) -> Result<Vec<[f64; 2]>, ExpertError> {
    let thing = body(ctx, world, object)?;
    let site = world.sites.get(region).ok_or_else(|| ExpertError::Missing { task: ctx.task.name.clone(), name: region.to_owned() })?;
    let parts = part_boxes(ctx, world);
    let (start, target, radius, z) = ([thing.pose.pos[0], thing.pose.pos[1]], [site.pose.pos[0], site.pose.pos[1]], push_radius(thing), push_height(ctx));
    let clear = |a: [f64; 2], b: [f64; 2]| PushStroke::new(a, b, radius).clear_yaw(&parts, object, z, 0.0).is_some();
    if clear(start, target) {
        return Ok(Vec::new());
    }
    let ws = &ctx.scene.workspace;
    let length = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let slack = [[0.0, 0.0], [0.015, 0.0], [-0.015, 0.0], [0.0, 0.015], [0.0, -0.015]];
    let mut best: Option<([f64; 2], f64)> = None;
    for r in [0.05, 0.08, 0.11, 0.14] {
        for k in 0..16 {
            let a = k as f64 * std::f64::consts::TAU / 16.0;
            let via = [start[0] + r * a.cos(), start[1] + r * a.sin()];
            let inside = (0..2).all(|i| (via[i] - ws.offset[i]).abs() < ws.size[i] / 2.0 - radius - 0.05);
            let free = highest_under(&parts, via, [radius + 0.01, radius + 0.01], 0.0, &[object], false).is_none();
            let total = r + length(via, target);
            if inside && free && best.is_none_or(|(_, t)| total < t) && clear(start, via) && slack.iter().all(|o| clear([via[0] + o[0], via[1] + o[1]], target)) {
                best = Some((via, total));
            }
        }
    }
    // The long second leg in two strokes, re-aimed halfway: a disc pushed by the fingertips
    // drifts off the stroke's line.
    Ok(best.map(|(via, _)| vec![via, [(via[0] + target[0]) / 2.0, (via[1] + target[1]) / 2.0]]).unwrap_or_default())
}

fn push_to(ctx: &PlanContext, obs: &Observed, draw: &mut Draw, object: &str, target: &PlaceTarget) -> Result<Vec<Motion>, ExpertError> {
    let world = obs.world;
    let thing = body(ctx, world, object)?;
    let target = match target {
        PlaceTarget::OnRegion(region) => {
            let site = world.sites.get(region).ok_or_else(|| ExpertError::Missing { task: ctx.task.name.clone(), name: region.to_owned() })?;
            compose(&site.pose, &Pose::at([draw.within(site.half_size[0] * 0.5), draw.within(site.half_size[1] * 0.5), 0.0])).pos
        }
        PlaceTarget::Point(xy) => [xy[0], xy[1], 0.0],
        other => return Err(ExpertError::Plan { task: ctx.task.name.clone(), atom: format!("PushTo {object}"), message: format!("a push goes to a region or a point, not {other:?}") }),
    };
    let stroke = PushStroke::new([thing.pose.pos[0], thing.pose.pos[1]], [target[0], target[1]], push_radius(thing));
    let z = push_height(ctx);
    let parts = part_boxes(ctx, world);
    let current = hand_yaw(&obs.ee.rot);
    let yaw = stroke.clear_yaw(&parts, object, z, current).unwrap_or_else(|| yaw_for_finger_axis([-stroke.direction[1], stroke.direction[0]], current));
    let (from, to, d) = (stroke.from, stroke.to, stroke.direction);
    let speed = draw.speed * 0.6;
    Ok(vec![
        Motion::to(Reach, wp([from[0], from[1], z + 0.1 + draw.up()], yaw), CLOSE, draw.speed),
        Motion::to(Descend, wp([from[0], from[1], z], yaw), CLOSE, draw.speed * 0.7),
        Motion::Path(PathMotion { kind: Push, path: vec![wp([to[0], to[1], z], yaw)], object: None, gripper: CLOSE, tolerance: 0.004, speed, steps_per_waypoint: 80, settle: false, stop: None }),
        Motion::to(Retreat, wp([to[0] - d[0] * 0.03, to[1] - d[1] * 0.03, z + 0.1], yaw), CLOSE, draw.speed),
    ])
}

/// Speed of a pull by the handle, as a fraction of the skill's: LIBERO's drawer damping (50 N
/// s/m, the MuJoCo backend's) resists 12 N at half speed, which slips the pads' pinch of the
/// 1.2 cm handle; at 0.3 (7.5 N) it holds.
const DRAWER_PULL_SPEED: f64 = 0.3;

/// How far each finger opens (m) before pinching a drawer handle from the front.
const DRAWER_PINCH_OPENING: f64 = 0.015;

/// A drawer's handle (world position) and the world direction that pulls the drawer out.
fn drawer_handle(ctx: &PlanContext, world: &WorldState, region: &str) -> Result<(String, Vec3, [f64; 2], f64, String), ExpertError> {
    let missing = || ExpertError::Missing { task: ctx.task.name.clone(), name: region.to_owned() };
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
    Ok((key, at, out, q, body_name.to_owned()))
}

fn drawer(ctx: &PlanContext, obs: &Observed, draw: &mut Draw, region: &str, open: bool) -> Result<Vec<Motion>, ExpertError> {
    let (key, handle, out, q, _) = drawer_handle(ctx, obs.world, region)?;
    let yaw = yaw_for_finger_axis(out, hand_yaw(&obs.ee.rot));
    let speed = draw.speed;
    let grip = [handle[0], handle[1], handle[2] + 0.006];
    let along = |p: Vec3, d: f64, dz: f64| [p[0] + out[0] * d, p[1] + out[1] * d, p[2] + dz];
    if open && ctx.drawer_handle_is_low(region) {
        // From above (a bottom drawer's handle; the inner finger then goes into the drawer
        // front's gap, which works only as long as the contacts give way). Pull to the joint's
        // limit (-0.16) and a little past, stopping once fully open.
        let pull = q + 0.17;
        Ok(vec![
            Motion::to(Reach, wp(along(grip, 0.0, 0.08 + draw.up()), yaw), OPEN, speed),
            Motion::to(Descend, wp(grip, yaw), OPEN, speed * 0.6),
            Motion::grip(Grasp, CLOSE),
            Motion::Path(PathMotion { kind: Pull, path: vec![wp(along(grip, pull, 0.0), yaw)], object: None, gripper: CLOSE, tolerance: 0.004, speed: speed * 0.5, steps_per_waypoint: 60, settle: false, stop: Some(StopWhen::JointBelow(key, FULLY_OPEN)) }),
            Motion::grip(Release, OPEN),
            Motion::to(Retreat, wp(along(grip, pull + 0.03, 0.1), yaw), OPEN, speed),
        ])
    } else if open {
        // The hand horizontal, pointing into the cabinet, pinches the handle top and bottom:
        // from above, the inner finger would have to pass through the drawer above (or the
        // carcass top, which overhangs the top drawer's handle by 1.6 cm). The fingers open
        // 1.5 cm each, so the upper one stays under that overhang (2.6 cm above the handle)
        // while the pads close on the 1.2 cm handle. The pad tips stop 3 mm short of the front.
        let pinch = hand_pointing([-out[0], -out[1]], true);
        let pitched = |pos: Vec3| Waypoint::oriented(pos, pinch);
        let grip = along(handle, 0.003, 0.0);
        let pull = q + 0.17;
        let preshape = (DRAWER_PINCH_OPENING / FINGER_OPENING_PER_STEP).round() as usize;
        Ok(vec![
            Motion::grip(Grasp, CLOSE),
            Motion::preshape(preshape),
            Motion::to(Reach, pitched(along(grip, 0.14, 0.06 + draw.up())), HOLD, speed),
            Motion::Path(PathMotion { kind: Descend, path: vec![pitched(along(grip, 0.08, 0.0)), pitched(grip)], object: None, gripper: HOLD, tolerance: 0.003, speed: speed * 0.5, steps_per_waypoint: 40, settle: false, stop: None }),
            Motion::grip(Grasp, CLOSE),
            Motion::Path(PathMotion { kind: Pull, path: vec![pitched(along(grip, pull, 0.0))], object: None, gripper: CLOSE, tolerance: 0.004, speed: speed * DRAWER_PULL_SPEED, steps_per_waypoint: 60, settle: false, stop: Some(StopWhen::JointBelow(key, FULLY_OPEN)) }),
            Motion::grip(Release, OPEN),
            Motion::Path(PathMotion { kind: Retreat, path: vec![pitched(along(grip, pull + 0.08, 0.0)), wp(along(grip, pull + 0.1, 0.12), yaw)], object: None, gripper: OPEN, tolerance: 0.006, speed, steps_per_waypoint: 40, settle: false, stop: None }),
        ])
    } else {
        // Push the handle with the closed fingertips, the hand horizontal and its fingers
        // level, until closed (q > 0.004). Pointing down, the hand's palm (5.6 cm tall, 4.6 cm
        // above the fingertips) would run into the drawer above before this one is shut;
        // pointing in, it stays 4.6 cm out in front, 2 cm above and below the handle.
        let level = hand_pointing([-out[0], -out[1]], false);
        let push = |pos: Vec3| Waypoint::oriented(pos, level);
        let tcp = along(handle, 0.008 + 0.006, 0.0);
        Ok(vec![
            Motion::to(Reach, push(along(tcp, 0.12, 0.04 + draw.up())), CLOSE, speed),
            Motion::to(Descend, push(along(tcp, 0.02, 0.0)), CLOSE, speed * 0.6),
            Motion::Path(PathMotion { kind: Push, path: vec![push(along(tcp, q - 0.03, 0.0))], object: None, gripper: CLOSE, tolerance: 0.004, speed: speed * 0.5, steps_per_waypoint: 60, settle: false, stop: Some(StopWhen::JointAbove(key, 0.004)) }),
            Motion::Path(PathMotion { kind: Retreat, path: vec![push(along(tcp, 0.1, 0.0)), wp(along(tcp, 0.12, 0.1), yaw)], object: None, gripper: CLOSE, tolerance: 0.006, speed, steps_per_waypoint: 40, settle: false, stop: None }),
        ])
    }
}

/// The microwave door: hinge on the front-left edge, handle at the free edge (`scene.rs`).
fn door(ctx: &PlanContext, obs: &Observed, draw: &mut Draw, name: &str, open: bool) -> Result<Vec<Motion>, ExpertError> {
    let world = obs.world;
    let base = body(ctx, world, name)?.pose;
    let model = ctx.model(name)?;
    let missing = || ExpertError::Missing { task: ctx.task.name.clone(), name: format!("{name} door") };
    let link = model.links.iter().find(|l| l.joint.as_ref().is_some_and(|j| j.kind == JointKind::Hinge)).ok_or_else(missing)?;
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
    let n = 24;
    let (path, reach, stop) = if open {
        // Hook behind the handle's free edge and pull along an arc a little outside it.
        let rr = r + 0.02;
        let path: Vec<Waypoint> = (1..=n).map(|k| {
            let a = a0 + q - 1.7 * k as f64 / n as f64;
            wp(to_world([hinge[0] + rr * a.cos(), hinge[1] + rr * a.sin()], 0.0), yaw)
        }).collect();
        let start = to_world([grip[0] + 0.03, grip[1] - 0.03], 0.0);
        (path, start, StopWhen::JointBelow(key, -1.45))
    } else {
        // From outside the open panel, sweep it shut.
        let rr = r - 0.03;
        let point = |a: f64| {
            let n = [a.sin(), -a.cos()];
            [hinge[0] + rr * a.cos() + 0.04 * n[0], hinge[1] + rr * a.sin() + 0.04 * n[1]]
        };
        let a_start = a0 + q - 0.3;
        let path: Vec<Waypoint> = (0..=n).map(|k| wp(to_world(point(a_start + (a0 + 0.05 - a_start) * k as f64 / n as f64), 0.0), yaw)).collect();
        let start = path[0].pos;
        (path, start, StopWhen::JointAbove(key, -0.004))
    };
    let up = 0.12 + draw.up();
    let back = wp([obs.ee.pos[0], obs.ee.pos[1], reach[2] + up], yaw);
    // Having shut it, first straight out from the door's face: sliding along it, the palm
    // dragged the door 2 degrees back open by friction (measured with the kinematic palm; the
    // move costs the servoed one nothing).
    let retreat = if open {
        Motion::to(Retreat, back, CLOSE, speed)
    } else {
        let end = path.last().map_or(reach, |w| w.pos);
        let off = wp([end[0] + front[0] * 0.06, end[1] + front[1] * 0.06, end[2]], yaw);
        Motion::Path(PathMotion { kind: Retreat, path: vec![off, back], object: None, gripper: CLOSE, tolerance: 0.01, speed, steps_per_waypoint: 40, settle: false, stop: None })
    };
    Ok(vec![
        Motion::to(Reach, wp([reach[0], reach[1], reach[2] + up], yaw), CLOSE, speed),
        Motion::to(Descend, wp(reach, yaw), CLOSE, speed * 0.7),
        Motion::Path(PathMotion { kind: Swing, path, object: None, gripper: CLOSE, tolerance: 0.015, speed: speed * 0.7, steps_per_waypoint: 3, settle: false, stop: Some(stop) }),
        retreat,
    ])
}

fn knob(ctx: &PlanContext, obs: &Observed, draw: &mut Draw, name: &str, on: bool) -> Result<Vec<Motion>, ExpertError> {
    let world = obs.world;
    let model = ctx.model(name)?;
    let missing = || ExpertError::Missing { task: ctx.task.name.clone(), name: format!("{name} knob") };
    let (li, link) = model.links.iter().enumerate().find(|(_, l)| l.joint.is_some()).ok_or_else(missing)?;
    let bar = link.parts.iter().find(|p| p.name == "knob_grip").ok_or_else(missing)?;
    let lp = link_pose(model, name, li, world).ok_or_else(missing)?;
    let centre = compose(&lp, &Pose::at(bar.centre)).pos;
    let bh = half_extents(&bar.primitive);
    let thin = if bh[0] < bh[1] { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    let yaw = yaw_for_finger_axis(horizontal(mat_vec(&lp.rot, thin)), hand_yaw(&obs.ee.rot));
    let grip = [centre[0], centre[1], centre[2] - 0.004];
    // Positive q is "on" and a positive world-z twist turns it that way (upright stove).
    let turn = if on { 1.0 } else { -1.0 } * 1.0;
    let speed = draw.speed;
    let steps = 8;
    let path: Vec<Waypoint> = (1..=steps).map(|k| wp(grip, yaw + turn * k as f64 / steps as f64)).collect();
    Ok(vec![
        Motion::to(Reach, wp([grip[0], grip[1], grip[2] + 0.08 + draw.up()], yaw), OPEN, speed),
        Motion::to(Descend, wp(grip, yaw), OPEN, speed * 0.6),
        Motion::grip(Grasp, CLOSE),
        Motion::Path(PathMotion { kind: Turn, path, object: None, gripper: CLOSE, tolerance: 0.01, speed, steps_per_waypoint: 3, settle: false, stop: None }),
        Motion::grip(Release, OPEN),
        Motion::to(Retreat, wp([grip[0], grip[1], grip[2] + 0.1], yaw + turn), OPEN, speed),
    ])
}

// ---------------------------------------------------------------------------------------------
// The expert

/// Settings of an expert.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ExpertConfig {
    pub noise: NoiseConfig,
    /// Steps to wait for success after the plan is done before giving up.
    pub settle_steps: usize,
    /// Times a plan may be made again, from the state then, for the goal atoms that still do
    /// not hold (a drawer pull whose pinch slipped off the handle is tried once more).
    pub max_replans: usize,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig { noise: NoiseConfig::default(), settle_steps: 15, max_replans: 2 }
    }
}

/// A scripted expert for one episode: the plan, the skill in progress and its motions.
pub struct Expert {
    task: Task,
    scene: Scene,
    config: ExpertConfig,
    rng: SplitMix64,
    speed: f64,
    skills: VecDeque<Skill>,
    motions: VecDeque<Motion>,
    state: MotionState,
    /// The skill and primitive running now (for failure reports).
    pub current: Option<(Skill, PrimitiveKind)>,
    idle_steps: usize,
    /// Plans made again so far.
    replans: usize,
}

impl Expert {
    /// Plans `task` from the initial `world` state; `seed` fixes every random draw.
    pub fn new(task: &Task, scene: &Scene, world: &WorldState, seed: u64, config: ExpertConfig) -> Result<Self, ExpertError> {
        let mut rng = SplitMix64::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ hash_name(&task.name) ^ 0xE4E7);
        let speed = rng.uniform(config.noise.min_speed, 1.0);
        let ctx = PlanContext { task, scene };
        let skills = plan(&ctx, world)?.into();
        Ok(Expert { task: task.clone(), scene: scene.clone(), config, rng, speed, skills, motions: VecDeque::new(), state: MotionState::default(), current: None, idle_steps: 0, replans: 0 })
    }

    /// The remaining skills (all of them before the first step).
    pub fn skills(&self) -> impl Iterator<Item = &Skill> {
        self.skills.iter()
    }

    /// Plans made again so far (for the goal atoms still unmet once a plan was done).
    pub fn replans(&self) -> usize {
        self.replans
    }

    /// The skill and primitive running now (`None` before the first step and once the plan is done).
    pub fn current(&self) -> Option<(&Skill, PrimitiveKind)> {
        self.current.as_ref().map(|(s, k)| (s, *k))
    }

    /// Plans again, from `world`, for the goal atoms that do not hold, if replans are left and
    /// some atom is unmet. A plan that cannot be made (an object knocked over has no grasp)
    /// ends the episode like a finished plan.
    fn replan(&mut self, world: &WorldState) -> bool {
        if self.replans >= self.config.max_replans {
            return false;
        }
        let unmet: Vec<Atom> = unmet_goal(&self.task, world).cloned().collect();
        if unmet.is_empty() {
            return false;
        }
        let ctx = PlanContext { task: &self.task, scene: &self.scene };
        let Ok(skills) = plan_atoms(&ctx, world, &unmet) else { return false };
        if skills.is_empty() {
            return false;
        }
        self.replans += 1;
        self.idle_steps = 0;
        self.skills = skills.into();
        true
    }

    /// The next action, or `None` once the plan is done and the settle time has passed.
    pub fn act(&mut self, obs: &Observed) -> Result<Option<[f64; 7]>, ExpertError> {
        loop {
            if let Some(motion) = self.motions.front() {
                if let Some(mut action) = step_motion(motion, &mut self.state, obs) {
                    for a in action.iter_mut().take(3) {
                        *a += self.config.noise.action_std * gaussian(&mut self.rng);
                    }
                    return Ok(Some(action));
                }
                self.motions.pop_front();
                self.state = MotionState::default();
                if let (Some(next), Some((skill, _))) = (self.motions.front(), self.current.take()) {
                    self.current = Some((skill, next.kind()));
                }
                continue;
            }
            let Some(skill) = self.skills.pop_front() else {
                self.idle_steps += 1;
                if self.idle_steps > self.config.settle_steps {
                    if self.replan(obs.world) {
                        continue;
                    }
                    return Ok(None);
                }
                return Ok(Some([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, OPEN]));
            };
            let ctx = PlanContext { task: &self.task, scene: &self.scene };
            let mut draw = Draw { rng: &mut self.rng, noise: self.config.noise, speed: self.speed };
            self.motions = skill.motions(&ctx, obs, &mut draw)?.into();
            self.current = self.motions.front().map(|m| (skill.clone(), m.kind()));
        }
    }
}

/// A standard normal draw (Box-Muller).
fn gaussian(rng: &mut SplitMix64) -> f64 {
    let u = rng.next_f64().max(1e-300);
    let v = rng.next_f64();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// The end-effector pose of LIBERO's `ee_states` (position, axis-angle).
pub fn ee_pose_of(ee_states: &[f64; 6]) -> Pose {
    Pose { pos: [ee_states[0], ee_states[1], ee_states[2]], rot: super::primitives::rotation_exp([ee_states[3], ee_states[4], ee_states[5]]) }
}

// ---------------------------------------------------------------------------------------------
// Rollouts on an environment

/// Errors from running an expert in an environment.
#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    #[error(transparent)]
    Env(#[from] super::env::EnvError),
    #[error(transparent)]
    Expert(#[from] ExpertError),
}

/// One expert episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Demo {
    pub actions: Vec<[f64; 7]>,
    pub success: bool,
    /// Control steps taken.
    pub steps: usize,
    /// Where an unsuccessful episode ended: the skill and primitive running (or "plan done").
    pub failure: Option<String>,
    /// Plans made again for unmet goal atoms (0: the first plan did it).
    pub replans: usize,
}

/// Runs the expert for `task` and `seed` in `env` (either backend) until success, the env's
/// horizon, or the end of the plan; `on_step` sees each observation, the action taken and the
/// step's result (the dataset writer records from it).
pub fn run_episode<E: super::env::Env + ?Sized>(
    env: &mut E,
    task: &Task,
    seed: u64,
    config: ExpertConfig,
    on_step: impl FnMut(&super::interface::Observation, &[f64; 7], &super::env::StepResult),
) -> Result<Demo, RolloutError> {
    rollout(env, task, seed, config, on_step, None)
}

/// The episode loop of [`run_episode`] and [`trace_episode`]; with `trace`, a [`trace_line`]
/// goes there whenever the running primitive changes, and at the end.
fn rollout<E: super::env::Env + ?Sized>(
    env: &mut E,
    task: &Task,
    seed: u64,
    config: ExpertConfig,
    mut on_step: impl FnMut(&super::interface::Observation, &[f64; 7], &super::env::StepResult),
    mut trace: Option<&mut dyn std::io::Write>,
) -> Result<Demo, RolloutError> {
    let mut obs = env.reset(task, seed)?;
    let scene = env.scene()?.clone();
    let mut expert = Expert::new(task, &scene, &env.world_state()?, seed, config)?;
    let mut actions = Vec::new();
    let mut last_running = String::new();
    loop {
        let world = env.world_state()?;
        let ee = ee_pose_of(&obs.ee_states);
        let fingers = [obs.gripper_states[0].abs(), obs.gripper_states[1].abs()];
        let action = expert.act(&Observed { ee, fingers, world: &world })?;
        if let Some(out) = trace.as_mut() {
            let running = expert.current().map_or_else(|| "plan done".to_owned(), |(s, k)| format!("{} {k:?}", skill_label(s)));
            if running != last_running || action.is_none() {
                let _ = writeln!(out, "{}", trace_line(task, &world, actions.len(), &running, &ee));
                last_running = running;
            }
        }
        let Some(action) = action else {
            return Ok(Demo { steps: actions.len(), actions, success: false, failure: Some(format!("plan done, goal not reached: {}", unmet_atoms(task, &world))), replans: expert.replans() });
        };
        let result = env.step(&action)?;
        on_step(&obs, &action, &result);
        actions.push(action);
        if result.done {
            if let Some(out) = trace.as_mut() {
                let end = trace_line(task, &env.world_state()?, actions.len(), "episode ended", &ee_pose_of(&result.obs.ee_states));
                let _ = writeln!(out, "{end}\n  -> {}", if result.success { "success" } else { "failure" });
            }
            let failure = (!result.success).then(|| {
                let running = expert.current().map_or_else(|| "plan done".to_owned(), |(s, k)| format!("{s:?} at {k:?}"));
                format!("timed out: {running}")
            });
            return Ok(Demo { steps: actions.len(), actions, success: result.success, failure, replans: expert.replans() });
        }
        obs = result.obs;
    }
}

/// " touching a, b" for the bodies in contact with `body`, or nothing.
fn touching(world: &WorldState, body: &str) -> String {
    let others: Vec<&str> = world.contacts.iter().filter_map(|(a, b)| if a == body { Some(b.as_str()) } else if b == body { Some(a.as_str()) } else { None }).collect();
    if others.is_empty() {
        String::new()
    } else {
        format!(" touching {}", others.join(", "))
    }
}

/// One line of an episode trace: the step, the running skill and primitive, the hand, each goal
/// atom (holds or not), the goal bodies' positions (in a goal region's frame where the atom names
/// one) and the joints the goal reads (`speci experts --trace`).
pub fn trace_line(task: &Task, world: &WorldState, step: usize, running: &str, ee: &Pose) -> String {
    let mut line = format!("step {step:4} {running:<40} ee [{:.3} {:.3} {:.3}]", ee.pos[0], ee.pos[1], ee.pos[2]);
    // What the hand touches: a blocked servoed palm shows here as contacts that should not be.
    line += &touching(world, super::robot::GRIPPER_BODY);
    for atom in &task.goal {
        let holds = world.holds(atom).unwrap_or(false);
        line += &format!("\n    {} {atom}", if holds { "ok " } else { "not" });
        let Some(what) = atom.args.first() else { continue };
        if let Some(b) = world.bodies.get(what) {
            let p = b.pose.pos;
            // Tilt: the angle between the body's up axis and the vertical (a mug hanging from
            // its handle droops; a bowl caught on a drawer wall tips).
            let tilt = b.pose.rot[2][2].clamp(-1.0, 1.0).acos().to_degrees();
            line += &format!(" | {what} at [{:.3} {:.3} {:.3}] tilt {tilt:.1} deg", p[0], p[1], p[2]);
            line += &touching(world, what);
            if let Some(site) = atom.args.get(1).and_then(|r| world.sites.get(r)) {
                let l = site.pose.to_local(p);
                let h = site.half_size;
                line += &format!(", in region frame [{:.3} {:.3} {:.3}] of half size [{:.3} {:.3} {:.3}]", l[0], l[1], l[2], h[0], h[1], h[2]);
            }
        }
        for site in atom.args.iter().filter_map(|a| world.sites.get(a)) {
            for j in &site.joints {
                line += &format!(" | {j} = {:.4}", world.joints.get(j).copied().unwrap_or(f64::NAN));
            }
        }
        if let Some(art) = world.articulations.get(what) {
            for j in &art.joints {
                line += &format!(" | {j} = {:.4}", world.joints.get(j).copied().unwrap_or(f64::NAN));
            }
        }
    }
    line
}

/// Runs one expert episode like [`run_episode`], printing a [`trace_line`] to `out` whenever
/// the running primitive changes and at the end (`speci experts --trace`). Write errors on the
/// trace are ignored: it is a view for people and never changes the episode.
pub fn trace_episode<E: super::env::Env + ?Sized>(env: &mut E, task: &Task, seed: u64, config: ExpertConfig, out: &mut impl std::io::Write) -> Result<Demo, RolloutError> {
    rollout(env, task, seed, config, |_, _, _| {}, Some(out))
}

/// A skill in a few words (`PickPlace akita_black_bowl_1`).
fn skill_label(skill: &Skill) -> String {
    match skill {
        Skill::PickPlace { object, .. } => format!("PickPlace {object}"),
        Skill::Insert { object, .. } => format!("Insert {object}"),
        Skill::PushTo { object, .. } => format!("PushTo {object}"),
        Skill::OpenDrawer { region } => format!("OpenDrawer {region}"),
        Skill::CloseDrawer { region } => format!("CloseDrawer {region}"),
        Skill::CloseDoor { body } => format!("CloseDoor {body}"),
        Skill::OpenDoor { body } => format!("OpenDoor {body}"),
        Skill::TurnKnob { body, on } => format!("TurnKnob {body} {}", if *on { "on" } else { "off" }),
    }
}

/// The goal atoms of `task` that do not hold in `world`.
fn unmet_goal<'t>(task: &'t Task, world: &'t WorldState) -> impl Iterator<Item = &'t Atom> {
    task.goal.iter().filter(|a| !world.holds(a).unwrap_or(false))
}

/// The goal atoms that do not hold in `world`, for failure reports (`(In bowl drawer_region)`).
fn unmet_atoms(task: &Task, world: &WorldState) -> String {
    let unmet: Vec<String> = unmet_goal(task, world).map(Atom::to_string).collect();
    if unmet.is_empty() { "every atom holds at the last step".to_owned() } else { unmet.join(" ") }
}

/// One row of the expert table: a task's successes over its seeds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TaskSuccess {
    pub suite: String,
    pub index: usize,
    pub task: String,
    pub episodes: usize,
    pub successes: usize,
    /// Successful episodes that needed a plan made again (a second try at a skill).
    pub replanned: usize,
    /// Mean episode length (control steps) over all episodes.
    pub mean_steps: f64,
    /// `seed: where it ended` for each failed episode.
    pub failures: Vec<String>,
}

impl TaskSuccess {
    pub fn rate(&self) -> f64 {
        if self.episodes == 0 { 0.0 } else { self.successes as f64 / self.episodes as f64 }
    }
}

/// The table as CSV (one row per task, failures `;`-separated).
pub fn table_csv(rows: &[TaskSuccess]) -> String {
    let mut out = String::from("suite,index,task,successes,episodes,success_rate,replanned,mean_steps,failures\n");
    for r in rows {
        let failures = r.failures.join("; ").replace('"', "'");
        out += &format!("{},{},{},{},{},{:.4},{},{:.1},\"{}\"\n", r.suite, r.index, r.task, r.successes, r.episodes, r.rate(), r.replanned, r.mean_steps, failures);
    }
    out
}

/// The table as Markdown, with a total line and the command that made it.
pub fn table_markdown(rows: &[TaskSuccess], command: &str) -> String {
    let mut out = format!("# Scripted expert success\n\n`{command}`\n\nSuccess counts every episode that reached the goal; \"replanned\" counts those of them that got there only after a plan was made again for the goal atoms still unmet (a second try).\n\n| suite | # | task | success | replanned | mean steps |\n|---|---:|---|---:|---:|---:|\n");
    for r in rows {
        out += &format!("| {} | {} | {} | {}/{} | {} | {:.1} |\n", r.suite, r.index, r.task, r.successes, r.episodes, r.replanned, r.mean_steps);
    }
    let (s, n): (usize, usize) = rows.iter().fold((0, 0), |(s, n), r| (s + r.successes, n + r.episodes));
    let replanned: usize = rows.iter().map(|r| r.replanned).sum();
    let below = rows.iter().filter(|r| r.rate() < 0.98).count();
    out += &format!("\nTotal: {s}/{n} ({:.1}%), {replanned} of them replanned; tasks below 98%: {below} of {}.\n", 100.0 * s as f64 / n.max(1) as f64, rows.len());
    let failed: Vec<&TaskSuccess> = rows.iter().filter(|r| !r.failures.is_empty()).collect();
    if !failed.is_empty() {
        out += "\n## Failed episodes\n\n";
        for r in failed {
            out += &format!("- {} {} ({}): {}\n", r.suite, r.index, r.task, r.failures.join("; "));
        }
    }
    out
}

/// Writes `text` to `path` atomically (a temporary file in the same folder, then a rename).
pub fn write_atomic(path: &std::path::Path, text: &str) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::bddl::Problem;
    use crate::sim::suites::{LiberoFiles, SuiteId, Task};

    /// A can, a box and a mug on an empty table, and their poses.
    fn three_objects() -> (Scene, WorldState) {
        let text = "(define (problem LIBERO_Tabletop_Manipulation) (:domain robosuite) (:language test)
          (:regions (a (:target main_table) (:ranges ((-0.2 -0.2 -0.19 -0.19)))) (b (:target main_table) (:ranges ((0.0 0.0 0.01 0.01))))
                    (c (:target main_table) (:ranges ((0.2 0.2 0.21 0.21)))))
          (:fixtures main_table - table) (:objects alphabet_soup_1 - alphabet_soup cream_cheese_1 - cream_cheese white_yellow_mug_1 - white_yellow_mug)
          (:init (On alphabet_soup_1 main_table_a) (On cream_cheese_1 main_table_b) (On white_yellow_mug_1 main_table_c))
          (:goal (And (On alphabet_soup_1 main_table_a))))";
        let problem = Problem::parse(text, "test.bddl").unwrap();
        let task = Task::from_problem(SuiteId::LiberoGoal, 0, "test", problem, std::path::PathBuf::from("test.bddl")).unwrap();
        let scene = Scene::for_task(&task).unwrap();
        let world = scene.world_state(&scene.sample_layout(0).unwrap(), 0.001);
        (scene, world)
    }

    #[test]
    fn only_an_upright_can_is_turned_and_only_a_box_is_shifted() {
        let (scene, world) = three_objects();
        let grasps = |name: &str| {
            let (model, body) = (&scene.models[name], &world.bodies[name]);
            let first = single_grasp(model, body).unwrap();
            (first, turned_grasps(model, body, &first), shifted_grasps(model, &first))
        };
        let (can, turned, shifted) = grasps("alphabet_soup_1");
        assert_eq!(turned.len(), 7);
        assert!(shifted.is_empty());
        let a0 = can.finger_axis[1].atan2(can.finger_axis[0]);
        for (k, g) in turned.iter().enumerate() {
            assert_eq!(g.point, can.point);
            let a = g.finger_axis[1].atan2(g.finger_axis[0]);
            assert!(crate::sim::primitives::yaw_distance(a, a0 + (k + 1) as f64 * std::f64::consts::PI / 8.0) < 1e-12, "{k}: {a} from {a0}");
        }
        let (cheese, turned, shifted) = grasps("cream_cheese_1");
        assert!(turned.is_empty());
        assert_eq!(shifted.len(), 4);
        let centre = world.bodies["cream_cheese_1"].pose.pos;
        for g in &shifted {
            assert_eq!((g.finger_axis, g.point[2]), (cheese.finger_axis, cheese.point[2]));
            let d = [g.point[0] - centre[0], g.point[1] - centre[1]];
            // Along the long side (across the finger axis), the pads 5 mm inside its ends.
            assert!((d[0] * g.finger_axis[0] + d[1] * g.finger_axis[1]).abs() < 1e-9);
            assert!(d[0].hypot(d[1]) <= 0.081 / 2.0 - 0.015 + 1e-9, "{d:?}");
        }
        let (_, turned, shifted) = grasps("white_yellow_mug_1");
        assert!(turned.is_empty() && shifted.is_empty(), "a mug is held by its handle");
    }

    /// `push the plate to the front of the stove` with the plate 6 cm in front of the cabinet
    /// (seed 14's layout): no hand yaw clears the straight push (its start puts the palm on a
    /// drawer handle), so the plan pushes it away from the cabinet first, then on to the
    /// region in two strokes, each with a clear yaw.
    #[test]
    fn a_plate_against_the_cabinet_is_pushed_away_from_it_first() {
        let task = LiberoFiles::locate().unwrap().load_task(SuiteId::LiberoGoal, 5).unwrap();
        let scene = Scene::for_task(&task).unwrap();
        let ctx = PlanContext { task: &task, scene: &scene };
        let world_of = |seed: u64| scene.world_state(&scene.sample_layout(seed).unwrap(), 0.001);
        let region = "main_table_stove_front_region";
        let target = PlaceTarget::OnRegion(region.to_owned());
        assert_eq!(plan(&ctx, &world_of(0)).unwrap(), [Skill::PushTo { object: "plate_1".into(), target: target.clone() }], "seed 0: the straight push is clear");
        let world = world_of(14);
        let (plate, site) = (&world.bodies["plate_1"], &world.sites[region]);
        let parts = part_boxes(&ctx, &world);
        let (radius, z) = (push_radius(plate), push_height(&ctx));
        let xy = |p: Vec3| [p[0], p[1]];
        assert_eq!(PushStroke::new(xy(plate.pose.pos), xy(site.pose.pos), radius).clear_yaw(&parts, "plate_1", z, 0.0), None);
        let skills = plan(&ctx, &world).unwrap();
        let points: Vec<[f64; 2]> = skills.iter().filter_map(|k| match k {
            Skill::PushTo { target: PlaceTarget::Point(p), .. } => Some(*p),
            _ => None,
        }).collect();
        assert_eq!(points.len(), 2, "{skills:?}");
        assert_eq!(skills.last(), Some(&Skill::PushTo { object: "plate_1".into(), target }));
        let legs = [xy(plate.pose.pos), points[0], points[1], xy(site.pose.pos)];
        for leg in legs.windows(2) {
            assert!(PushStroke::new(leg[0], leg[1], radius).clear_yaw(&parts, "plate_1", z, 0.0).is_some(), "{leg:?}");
        }
        // Away from the cabinet.
        let cabinet = xy(world.bodies["wooden_cabinet_1"].pose.pos);
        let distance = |p: [f64; 2]| (p[0] - cabinet[0]).hypot(p[1] - cabinet[1]);
        assert!(distance(points[0]) > distance(legs[0]) + 0.03, "{legs:?}, cabinet at {cabinet:?}");
    }

    /// A cream cheese box and a milk carton on an empty table; the goal moves the cheese.
    fn cheese_and_carton() -> (Task, Scene, WorldState) {
        let text = "(define (problem LIBERO_Tabletop_Manipulation) (:domain robosuite) (:language test)
          (:regions (a (:target main_table) (:ranges ((-0.2 -0.2 -0.19 -0.19)))) (b (:target main_table) (:ranges ((0.0 0.0 0.01 0.01)))))
          (:fixtures main_table - table) (:objects cream_cheese_1 - cream_cheese milk_1 - milk)
          (:init (On cream_cheese_1 main_table_b) (On milk_1 main_table_a))
          (:goal (And (On cream_cheese_1 main_table_a))))";
        let problem = Problem::parse(text, "test.bddl").unwrap();
        let task = Task::from_problem(SuiteId::LiberoGoal, 0, "test", problem, std::path::PathBuf::from("test.bddl")).unwrap();
        let scene = Scene::for_task(&task).unwrap();
        let world = scene.world_state(&scene.sample_layout(0).unwrap(), 0.001);
        (task, scene, world)
    }

    #[test]
    fn a_carton_under_the_palm_is_moved_out_of_the_way_first() {
        let (task, scene, mut world) = cheese_and_carton();
        let ctx = PlanContext { task: &task, scene: &scene };
        assert_eq!(clearing_move(&ctx, &world, "cream_cheese_1"), None, "the carton stands 28 cm away");
        // The carton beside the box's long side, 1 cm off it: under the 18 cm palm, which lies
        // along the finger axis (across the box's 4.3 cm side).
        let cheese = world.bodies["cream_cheese_1"].clone();
        let g = single_grasp(&scene.models["cream_cheese_1"], &cheese).unwrap();
        let gap = 0.043 / 2.0 + 0.053 / 2.0 + 0.01;
        let milk = world.bodies.get_mut("milk_1").unwrap();
        milk.pose.pos[0] = cheese.pose.pos[0] + g.finger_axis[0] * gap;
        milk.pose.pos[1] = cheese.pose.pos[1] + g.finger_axis[1] * gap;
        assert!(!palm_clear(&part_boxes(&ctx, &world), "cream_cheese_1", &g));
        let Some(Skill::PickPlace { object, target: PlaceTarget::Point(spot) }) = clearing_move(&ctx, &world, "cream_cheese_1") else { panic!("expected a pick and place of the carton") };
        assert_eq!(object, "milk_1");
        let mut after = world.clone();
        after.bodies.get_mut("milk_1").unwrap().pose.pos[..2].copy_from_slice(&spot);
        let parts = part_boxes(&ctx, &after);
        assert!(all_grasps(&scene.models["cream_cheese_1"], &cheese).iter().any(|g| grasp_clear(&parts, "cream_cheese_1", g)));
        assert!(some_grasp_clear(&parts, &scene.models["milk_1"], &after.bodies["milk_1"], "milk_1"));
        // And the plan puts that move before the cheese's own.
        let plan = plan(&ctx, &world).unwrap();
        assert_eq!(plan.len(), 2);
        assert!(matches!(&plan[0], Skill::PickPlace { object, .. } if object == "milk_1"));
    }
}
