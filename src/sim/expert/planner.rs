//! The task plan: goal atoms to skills, in the stage order of the module doc of
//! [`super`], with the moves that clear the way first: an object the opened drawer would block
//! is put down at a staging spot, a drawer opened only part way is pulled fully open, and a
//! movable neighbour under the palm of every grasp of an object is moved aside.

use super::articulated::FULLY_OPEN;
use super::context::PlanContext;
use super::geometry::{
    column_hits, highest_under, part_boxes, top_of, yaw_of, Grasp, PartBox, PALM_ABOVE_TCP, PALM_COLUMN_HALF,
};
use super::grasp::{all_grasps, grasp_candidates, grasp_clear, grasp_for, some_grasp_clear};
use super::place::drawer_holding;
use super::push::push_detour;
use super::{ExpertError, PlaceTarget, Skill};
use crate::sim::bddl::{Atom, PredicateKind};
use crate::sim::predicates::{ArticulationModel, BodyState, SiteState, WorldState};
use crate::sim::primitives::yaw_for_finger_axis;

/// The radii (m) of the rings searched for a free table spot, nearest first.
const FREE_SPOT_RADII: [f64; 5] = [0.10, 0.14, 0.18, 0.22, 0.25];
/// Directions tried on each ring of the free-spot search (a full turn in this many steps).
const FREE_SPOT_DIRECTIONS: usize = 16;
/// How far inside the table's edges a free spot must be (m).
const TABLE_EDGE_MARGIN: f64 = 0.12;
/// Gap (m) around an object's footprint at a free spot in which nothing may stand.
const FREE_SPOT_GAP: f64 = 0.02;
/// A neighbour moved out of the way is put down at least this far (m) outside every goal
/// region's footprint, where the goal's own objects go.
const GOAL_REGION_MARGIN: f64 = 0.03;
/// Where a neighbour let go from the hand may end up, each way of its spot (m): a spot counts
/// only if the way stays clear from all of those.
const CLEARING_SLACK: f64 = 0.02;

/// The task plan for the goal of `ctx.task`, seen from `world` (the initial state).
pub fn plan(ctx: &PlanContext, world: &WorldState) -> Result<Vec<Skill>, ExpertError> {
    plan_atoms(ctx, world, &ctx.task.goal)
}

/// The plan for the atoms `goal` of `ctx.task`'s goal (all of them, or the ones still unmet
/// when planning again), seen from `world`.
pub fn plan_atoms(ctx: &PlanContext, world: &WorldState, goal: &[Atom]) -> Result<Vec<Skill>, ExpertError> {
    let mut stages = Stages::default();
    for atom in goal {
        match atom.kind {
            PredicateKind::On | PredicateKind::In => plan_move(ctx, world, atom, &mut stages)?,
            PredicateKind::TurnOn | PredicateKind::TurnOff => {
                stages.knobs.push(Skill::TurnKnob { body: arg(ctx, atom, 0)?, on: atom.kind == PredicateKind::TurnOn })
            }
            PredicateKind::Open | PredicateKind::Close => stages.joints.push(joint_skill(ctx, world, atom)?),
        }
    }
    Ok(stages.into_plan())
}

/// A plan being made: one list of skills per stage, run in the order of the fields.
#[derive(Default)]
struct Stages {
    /// Objects put down out of the way of a drawer about to be opened over them.
    staging: Vec<Skill>,
    /// Drawers that an `In` goal needs open, or that block their content's grasps.
    opens: Vec<Skill>,
    /// Stove knobs turned on or off.
    knobs: Vec<Skill>,
    /// Objects picked and placed or pushed, in goal order (with the neighbours moved aside).
    moves: Vec<Skill>,
    /// Drawers and the microwave door opened or closed, after the objects are in.
    joints: Vec<Skill>,
}

impl Stages {
    /// Plans opening the drawer of `region` unless that is planned already; whether it was not.
    fn open_drawer(&mut self, region: &str) -> bool {
        let skill = Skill::OpenDrawer { region: region.to_owned() };
        let new = !self.opens.contains(&skill);
        if new {
            self.opens.push(skill);
        }
        new
    }

    fn into_plan(self) -> Vec<Skill> {
        self.staging.into_iter().chain(self.opens).chain(self.knobs).chain(self.moves).chain(self.joints).collect()
    }
}

/// Argument `i` of `atom`.
fn arg(ctx: &PlanContext, atom: &Atom, i: usize) -> Result<String, ExpertError> {
    atom.args.get(i).cloned().ok_or_else(|| ctx.fail(atom, format!("expected {} arguments", i + 1)))
}

/// The skills of an `On` or `In` atom: the drawers to open first, then a pick and place (after
/// moving a neighbour out of the way, and followed by the insert into the microwave), or for
/// a body without a grasp, a push onto the region (by way of a detour if the straight push is
/// blocked).
fn plan_move(ctx: &PlanContext, world: &WorldState, atom: &Atom, stages: &mut Stages) -> Result<(), ExpertError> {
    let (object, support) = (arg(ctx, atom, 0)?, arg(ctx, atom, 1)?);
    let target = place_target(ctx, world, atom, support)?;
    if let PlaceTarget::InRegion(region) = &target {
        open_target_drawer(ctx, world, region, &object, stages);
    }
    // Out of a drawer opened only part way, where the hand cannot reach the object past the
    // carcass: the drawer is pulled fully open first.
    if let Some(region) = blocked_in_drawer(ctx, world, &object) {
        stages.open_drawer(&region);
    }
    let model = ctx.model(&object)?;
    let body = world.bodies.get(&object).ok_or_else(|| ctx.missing(&object))?;
    if grasp_for(model, body, None).is_some() {
        let insert = match &target {
            PlaceTarget::InRegion(r) if ctx.is_microwave_region(r) => {
                Some(Skill::Insert { object: object.clone(), region: r.clone() })
            }
            _ => None,
        };
        stages.moves.extend(clearing_move(ctx, world, &object));
        stages.moves.push(Skill::PickPlace { object, target });
        stages.moves.extend(insert);
    } else if let PlaceTarget::OnRegion(region) = target {
        for via in push_detour(ctx, world, &object, &region)? {
            stages.moves.push(Skill::PushTo { object: object.clone(), target: PlaceTarget::Point(via) });
        }
        stages.moves.push(Skill::PushTo { object, target: PlaceTarget::OnRegion(region) });
    } else {
        return Err(ctx.fail(atom, format!("`{object}` has no grasp and only region targets can be pushed to")));
    }
    Ok(())
}

/// Where an `On` or `In` atom puts its object: in a region, on a region, or on a body.
fn place_target(
    ctx: &PlanContext,
    world: &WorldState,
    atom: &Atom,
    support: String,
) -> Result<PlaceTarget, ExpertError> {
    Ok(if atom.kind == PredicateKind::In {
        PlaceTarget::InRegion(support)
    } else if world.sites.contains_key(&support) {
        PlaceTarget::OnRegion(support)
    } else if world.bodies.contains_key(&support) {
        PlaceTarget::OnBody(support)
    } else {
        return Err(ctx.fail(atom, format!("`{support}` is neither a region nor a body of the world state")));
    })
}

/// Plans opening the drawer of `region` when it is shut, and before that, putting `object`
/// down at a staging spot if the open drawer would block every grasp of it.
fn open_target_drawer(ctx: &PlanContext, world: &WorldState, region: &str, object: &str, stages: &mut Stages) {
    let Some((key, joint)) = ctx.region_joint(region) else { return };
    let open = world.joints.get(&key).is_some_and(|&q| ArticulationModel::CabinetDrawers.is_open(q));
    if !open && stages.open_drawer(region) {
        if let Some(spot) = staging_spot(ctx, world, &key, joint.range[0], object) {
            stages.staging.push(Skill::PickPlace { object: object.to_owned(), target: PlaceTarget::Point(spot) });
        }
    }
}

/// The skill of an `Open` or `Close` atom: of a drawer region, or of the microwave's door.
fn joint_skill(ctx: &PlanContext, world: &WorldState, atom: &Atom) -> Result<Skill, ExpertError> {
    let name = arg(ctx, atom, 0)?;
    let open = atom.kind == PredicateKind::Open;
    Ok(if world.sites.contains_key(&name) {
        if open {
            Skill::OpenDrawer { region: name }
        } else {
            Skill::CloseDrawer { region: name }
        }
    } else {
        match world.articulations.get(&name).map(|a| a.model) {
            Some(ArticulationModel::MicrowaveDoor) => {
                if open {
                    Skill::OpenDoor { body: name }
                } else {
                    Skill::CloseDoor { body: name }
                }
            }
            _ => return Err(ctx.fail(atom, "expected a drawer region or the microwave")),
        }
    })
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

/// Where to put `object` down before the drawer joint `key` is opened (to `open_q`, the
/// joint's pulled-out limit), when the opened drawer would block every grasp of it (the hand
/// descending to a bowl just in front of an open top drawer lands on the drawer and shoves it
/// shut): the nearest free table spot, toward the robot first, at which some grasp is clear
/// with the drawer open. `None` when no grasp is blocked, or no spot within 25 cm helps.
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

/// The nearest free table spot for `object` (now `thing`) on the rings of [`FREE_SPOT_RADII`],
/// toward the robot (world -x) first, [`TABLE_EDGE_MARGIN`] inside the table's edges, nothing
/// within [`FREE_SPOT_GAP`] of its footprint in `parts`, where `helps` accepts the object
/// moved there.
fn free_spot(
    ctx: &PlanContext,
    parts: &[PartBox],
    thing: &BodyState,
    object: &str,
    helps: impl Fn(&BodyState) -> bool,
) -> Option<[f64; 2]> {
    let ws = &ctx.scene.workspace;
    let half = thing.half_extents();
    let mut directions: Vec<f64> =
        (0..FREE_SPOT_DIRECTIONS).map(|k| k as f64 * std::f64::consts::TAU / FREE_SPOT_DIRECTIONS as f64).collect();
    // Toward the robot (world -x) first.
    directions.sort_by(|a, b| a.cos().total_cmp(&b.cos()));
    for r in FREE_SPOT_RADII {
        for &a in &directions {
            let xy = [thing.pose.pos[0] + r * a.cos(), thing.pose.pos[1] + r * a.sin()];
            let inside = (0..2).all(|i| (xy[i] - ws.offset[i]).abs() < ws.size[i] / 2.0 - TABLE_EDGE_MARGIN);
            if !inside
                || highest_under(
                    parts,
                    xy,
                    [half[0] + FREE_SPOT_GAP, half[1] + FREE_SPOT_GAP],
                    yaw_of(&thing.pose),
                    &[object],
                    false,
                )
                .is_some()
            {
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

/// When every grasp of `object` has its palm on a movable neighbour (the 18 cm palm, along the
/// finger axis across a 1.8 cm cream cheese box, lands on a milk carton standing beside its
/// long side: a force-limited hand stalls on the carton, a kinematic one shoves it), a pick
/// and place of that neighbour to the nearest free table spot from which it leaves some
/// grasp of `object` clear, and where it is graspable itself; outside every goal region.
pub(super) fn clearing_move(ctx: &PlanContext, world: &WorldState, object: &str) -> Option<Skill> {
    let model = ctx.model(object).ok()?;
    let thing = world.bodies.get(object)?;
    let parts = part_boxes(ctx, world);
    let own_grasps = all_grasps(model, thing);
    let any_clear = |parts: &[PartBox]| own_grasps.iter().any(|g| grasp_clear(parts, object, g));
    if any_clear(&parts) {
        return None;
    }
    let blocker = palm_blocker(ctx, world, &parts, grasp_candidates(model, thing).into_iter().next()?, object)?;
    let (blocker_model, blocker_state) = (ctx.model(&blocker).ok()?, world.bodies.get(&blocker)?);
    if !some_grasp_clear(&parts, blocker_model, blocker_state, &blocker) {
        return None;
    }
    // The other objects the goal moves, each with every grasp it may be taken by.
    let movers: Vec<(&str, Vec<Grasp>)> = ctx
        .task
        .goal
        .iter()
        .filter_map(|a| a.args.first())
        .filter(|n| n.as_str() != object && **n != blocker)
        .filter_map(|n| Some((n.as_str(), all_grasps(ctx.model(n).ok()?, world.bodies.get(n)?))))
        .collect();
    let only_blocker = |ps: &[PartBox]| ps.iter().filter(|p| p.body == blocker).cloned().collect::<Vec<_>>();
    let alone_before = only_blocker(&parts);
    let goal_sites: Vec<&SiteState> =
        ctx.task.goal.iter().filter_map(|a| a.args.get(1).and_then(|r| world.sites.get(r))).collect();
    let helps = |moved: &BodyState| {
        // Where it ends up, within the slack of a let-go.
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
            let others_stay_graspable = movers.iter().all(|(name, grasps)| {
                grasps.iter().all(|g| !grasp_clear(&alone_before, name, g) || grasp_clear(&alone_after, name, g))
            });
            any_clear(&parts) && others_stay_graspable
        };
        let s = CLEARING_SLACK;
        let slack = [(0.0, 0.0), (s, 0.0), (-s, 0.0), (0.0, s), (0.0, -s)];
        !near_goal_region(&goal_sites, moved)
            && some_grasp_clear(&parts, blocker_model, moved, &blocker)
            && slack.iter().all(|&(dx, dy)| clears_from(dx, dy))
    };
    let spot = free_spot(ctx, &parts, blocker_state, &blocker, helps)?;
    Some(Skill::PickPlace { object: blocker, target: PlaceTarget::Point(spot) })
}

/// The tallest movable object (not a fixture) but `object` in the palm column of grasp `g`
/// reaching above the palm's bottom there.
fn palm_blocker(ctx: &PlanContext, world: &WorldState, parts: &[PartBox], g: Grasp, object: &str) -> Option<String> {
    let yaw = yaw_for_finger_axis(g.finger_axis, 0.0);
    let movable = |p: &&PartBox| {
        p.body != object
            && p.dynamic
            && world.bodies.contains_key(&p.body)
            && ctx.scene.task.fixtures.iter().all(|f| f.name != p.body)
    };
    let blocking = parts
        .iter()
        .filter(movable)
        .filter(|p| {
            column_hits(&p.state, [g.point[0], g.point[1]], PALM_COLUMN_HALF, yaw)
                && top_of(&p.state) >= g.point[2] + PALM_ABOVE_TCP
        })
        .max_by(|a, b| top_of(&a.state).total_cmp(&top_of(&b.state)))?;
    Some(blocking.body.clone())
}

/// Whether `moved` stands within [`GOAL_REGION_MARGIN`] of any of the goal's regions.
fn near_goal_region(goal_sites: &[&SiteState], moved: &BodyState) -> bool {
    goal_sites.iter().any(|s| {
        let local = s.pose.to_local(moved.pose.pos);
        local[0].abs() < s.half_size[0] + GOAL_REGION_MARGIN && local[1].abs() < s.half_size[1] + GOAL_REGION_MARGIN
    })
}

#[cfg(test)]
mod tests {
    use super::super::geometry::palm_clear;
    use super::super::grasp::single_grasp;
    use super::super::push::{push_height, push_radius, PushStroke};
    use super::*;
    use crate::sim::bddl::Problem;
    use crate::sim::predicates::Vec3;
    use crate::sim::scene::Scene;
    use crate::sim::suites::{LiberoFiles, SuiteId, Task};

    /// A cream cheese box and a milk carton on an empty table; the goal moves the cheese.
    fn cheese_and_carton() -> (Task, Scene, WorldState) {
        let text = "(define (problem LIBERO_Tabletop_Manipulation) (:domain robosuite) (:language test)
          (:regions (a (:target main_table) (:ranges ((-0.2 -0.2 -0.19 -0.19)))) (b (:target main_table) (:ranges ((0.0 0.0 0.01 0.01)))))
          (:fixtures main_table - table) (:objects cream_cheese_1 - cream_cheese milk_1 - milk)
          (:init (On cream_cheese_1 main_table_b) (On milk_1 main_table_a))
          (:goal (And (On cream_cheese_1 main_table_a))))";
        let problem = Problem::parse(text, "test.bddl").unwrap();
        let task =
            Task::from_problem(SuiteId::LiberoGoal, 0, "test", problem, std::path::PathBuf::from("test.bddl")).unwrap();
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
        let Some(Skill::PickPlace { object, target: PlaceTarget::Point(spot) }) =
            clearing_move(&ctx, &world, "cream_cheese_1")
        else {
            panic!("expected a pick and place of the carton")
        };
        assert_eq!(object, "milk_1");
        let mut after = world.clone();
        after.bodies.get_mut("milk_1").unwrap().pose.pos[..2].copy_from_slice(&spot);
        let parts = part_boxes(&ctx, &after);
        assert!(all_grasps(&scene.models["cream_cheese_1"], &cheese).iter().any(|g| grasp_clear(
            &parts,
            "cream_cheese_1",
            g
        )));
        assert!(some_grasp_clear(&parts, &scene.models["milk_1"], &after.bodies["milk_1"], "milk_1"));
        // And the plan puts that move before the cheese's own.
        let plan = plan(&ctx, &world).unwrap();
        assert_eq!(plan.len(), 2);
        assert!(matches!(&plan[0], Skill::PickPlace { object, .. } if object == "milk_1"));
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
        assert_eq!(
            plan(&ctx, &world_of(0)).unwrap(),
            [Skill::PushTo { object: "plate_1".into(), target: target.clone() }],
            "seed 0: the straight push is clear"
        );
        let world = world_of(14);
        let (plate, site) = (&world.bodies["plate_1"], &world.sites[region]);
        let parts = part_boxes(&ctx, &world);
        let (radius, z) = (push_radius(plate), push_height(&ctx));
        let xy = |p: Vec3| [p[0], p[1]];
        assert_eq!(
            PushStroke::new(xy(plate.pose.pos), xy(site.pose.pos), radius).clear_yaw(&parts, "plate_1", z, 0.0),
            None
        );
        let skills = plan(&ctx, &world).unwrap();
        let points: Vec<[f64; 2]> = skills
            .iter()
            .filter_map(|k| match k {
                Skill::PushTo { target: PlaceTarget::Point(p), .. } => Some(*p),
                _ => None,
            })
            .collect();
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
}
