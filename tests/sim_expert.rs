//! The scripted experts (`sim::expert`, `sim::primitives`): the plan derived from each kind of
//! goal, checked on sampled layouts without physics (skills and their primitive sequences, the
//! grasp geometry), and, on the Rapier environment, a CI-sized sample of demonstrations
//! covering every primitive and suite, and their determinism.

use speci::sim::env::{EnvConfig, RapierEnv};
use speci::sim::expert::{grasp_for, plan, run_episode, ExpertConfig, NoiseConfig, PlaceTarget, PlanContext, Skill};
use speci::sim::interface::home_ee_pose;
use speci::sim::predicates::WorldState;
use speci::sim::primitives::{Motion, Observed, PrimitiveKind};
use speci::sim::scene::Scene;
use speci::sim::suites::{LiberoFiles, SuiteId, Task};
use speci::util::rng::SplitMix64;

fn files() -> LiberoFiles {
    LiberoFiles::locate().unwrap_or_else(|e| panic!("{e}\n(run `make setup`)"))
}

fn task(suite: SuiteId, index: usize) -> Task {
    files().load_task(suite, index).unwrap_or_else(|e| panic!("{suite} {index}: {e}"))
}

/// A task's scene and the world state of its seed-0 layout (no physics).
fn layout_state(task: &Task) -> (Scene, WorldState) {
    let scene = Scene::for_task(task).unwrap();
    let layout = scene.sample_layout(0).unwrap();
    let world = scene.world_state(&layout, 0.001);
    (scene, world)
}

/// The plan of a task and, for each skill, the primitive kinds its motions run (expanded from
/// the initial state, as the first skill would be).
fn plan_of(suite: SuiteId, index: usize) -> (Vec<Skill>, Vec<Vec<PrimitiveKind>>) {
    let t = task(suite, index);
    let (scene, world) = layout_state(&t);
    let ctx = PlanContext { task: &t, scene: &scene };
    let skills = plan(&ctx, &world).unwrap_or_else(|e| panic!("{suite} {index}: {e}"));
    let obs = Observed { ee: home_ee_pose(&scene.workspace), fingers: [0.04, 0.04], world: &world };
    let mut rng = SplitMix64::new(1);
    let mut kinds = Vec::new();
    for skill in &skills {
        let motions = skill
            .plan_motions(&ctx, &obs, &mut rng, NoiseConfig::default(), 0.8)
            .unwrap_or_else(|e| panic!("{suite} {index}: {e}"));
        let got: Vec<PrimitiveKind> = motions.iter().map(Motion::kind).collect();
        assert_eq!(got, skill.kinds(&ctx), "{suite} {index}: {skill:?}");
        kinds.push(got);
    }
    (skills, kinds)
}

use PrimitiveKind::*;
const PICK_PLACE: [PrimitiveKind; 8] = [Reach, Descend, Grasp, Lift, Carry, Lower, Release, Retreat];

fn s(x: &str) -> String {
    x.to_owned()
}

#[test]
fn in_a_container_is_a_pick_and_place() {
    let (skills, kinds) = plan_of(SuiteId::LiberoObject, 0);
    assert_eq!(
        skills,
        [Skill::PickPlace {
            object: s("alphabet_soup_1"),
            target: PlaceTarget::InRegion(s("basket_1_contain_region"))
        }]
    );
    assert_eq!(kinds, [PICK_PLACE.to_vec()]);
}

#[test]
fn on_a_body_and_on_a_region_are_picks_and_places() {
    let (skills, _) = plan_of(SuiteId::LiberoGoal, 6);
    assert_eq!(
        skills,
        [Skill::PickPlace { object: s("cream_cheese_1"), target: PlaceTarget::OnBody(s("akita_black_bowl_1")) }]
    );
    let (skills, kinds) = plan_of(SuiteId::LiberoGoal, 1);
    assert_eq!(
        skills,
        [Skill::PickPlace {
            object: s("akita_black_bowl_1"),
            target: PlaceTarget::OnRegion(s("flat_stove_1_cook_region"))
        }]
    );
    assert_eq!(kinds, [PICK_PLACE.to_vec()]);
}

#[test]
fn a_plate_too_wide_to_pinch_is_pushed() {
    let (skills, kinds) = plan_of(SuiteId::LiberoGoal, 5);
    assert_eq!(
        skills,
        [Skill::PushTo { object: s("plate_1"), target: PlaceTarget::OnRegion(s("main_table_stove_front_region")) }]
    );
    assert_eq!(kinds, [vec![Reach, Descend, Push, Retreat]]);
}

/// The middle drawer's handle is pinched top and bottom by the horizontal hand (closed, opened
/// part way, brought in from the front, closed on the handle), then pulled.
#[test]
fn open_a_drawer_pulls_its_handle() {
    let (skills, kinds) = plan_of(SuiteId::LiberoGoal, 0);
    assert_eq!(skills, [Skill::OpenDrawer { region: s("wooden_cabinet_1_middle_region") }]);
    assert_eq!(kinds, [vec![Grasp, Preshape, Reach, Descend, Grasp, Pull, Release, Retreat]]);
}

/// `open the top drawer and put the bowl inside`: the drawer is opened first; where the opened
/// drawer would block every grasp of the bowl (the hand would land on it and shove it shut),
/// the bowl is first moved aside to a free table spot, and that plan succeeds in physics.
#[test]
fn in_a_closed_drawer_opens_it_first_moving_a_blocked_bowl_aside() {
    let t = task(SuiteId::LiberoGoal, 3);
    let scene = Scene::for_task(&t).unwrap();
    let ctx = PlanContext { task: &t, scene: &scene };
    let open = Skill::OpenDrawer { region: s("wooden_cabinet_1_top_region") };
    let put = Skill::PickPlace {
        object: s("akita_black_bowl_1"),
        target: PlaceTarget::InRegion(s("wooden_cabinet_1_top_region")),
    };
    let (mut staged, mut direct) = (Vec::new(), Vec::new());
    for seed in 0..12 {
        let world = scene.world_state(&scene.sample_layout(seed).unwrap(), 0.001);
        let skills = plan(&ctx, &world).unwrap();
        match skills.as_slice() {
            [a, b] => {
                assert_eq!((a, b), (&open, &put), "seed {seed}");
                direct.push(seed);
            }
            [Skill::PickPlace { object, target: PlaceTarget::Point(xy) }, b, c] => {
                assert_eq!(object, "akita_black_bowl_1", "seed {seed}");
                assert_eq!((b, c), (&open, &put), "seed {seed}");
                let bowl = world.bodies[object].pose.pos;
                let moved = (xy[0] - bowl[0]).hypot(xy[1] - bowl[1]);
                assert!((0.09..=0.26).contains(&moved), "seed {seed}: staged {moved} m away");
                let ws = &scene.workspace;
                assert!(
                    (0..2).all(|i| (xy[i] - ws.offset[i]).abs() < ws.size[i] / 2.0 - 0.1),
                    "seed {seed}: {xy:?} off the table"
                );
                staged.push(seed);
            }
            other => panic!("seed {seed}: unexpected plan {other:?}"),
        }
    }
    assert!(
        !staged.is_empty() && !direct.is_empty(),
        "staged {staged:?}, direct {direct:?}: expected layouts of both kinds"
    );
    let mut env = RapierEnv::new(EnvConfig::default(), None);
    let demo = run_episode(&mut env, &t, staged[0], ExpertConfig::default(), |_, _, _| {}).unwrap();
    assert!(demo.success, "seed {}: {:?}", staged[0], demo.failure);
}

#[test]
fn close_comes_after_putting_things_in() {
    // The bottom drawer starts open (its init says so): no OpenDrawer.
    let (skills, kinds) = plan_of(SuiteId::Libero10, 3);
    assert_eq!(
        skills,
        [
            Skill::PickPlace {
                object: s("akita_black_bowl_1"),
                target: PlaceTarget::InRegion(s("white_cabinet_1_bottom_region"))
            },
            Skill::CloseDrawer { region: s("white_cabinet_1_bottom_region") },
        ]
    );
    assert_eq!(kinds[1], [Reach, Descend, Push, Retreat]);
    let (skills, kinds) = plan_of(SuiteId::Libero10, 9);
    assert_eq!(
        skills,
        [
            Skill::PickPlace {
                object: s("white_yellow_mug_1"),
                target: PlaceTarget::InRegion(s("microwave_1_heating_region"))
            },
            Skill::Insert { object: s("white_yellow_mug_1"), region: s("microwave_1_heating_region") },
            Skill::CloseDoor { body: s("microwave_1") },
        ]
    );
    // Into the microwave through its front: turned about the hand until the handle faces out
    // of the opening, carried in front of it; then, fitted to how the mug hangs, lowered to
    // the entry height, slid in ahead of the hand, lowered and let go; the hand backs off the
    // handle and, level and pointing in, pushes the mug to the region's middle.
    assert_eq!(kinds[0], [Reach, Descend, Grasp, Lift, Turn, Carry]);
    assert_eq!(kinds[1], [Lower, Carry, Lower, Release, Retreat, Reach, Descend, Push, Retreat]);
    assert_eq!(kinds[2], [Reach, Descend, Swing, Retreat]);
}

#[test]
fn turn_on_comes_before_placing_on_the_stove() {
    let (skills, kinds) = plan_of(SuiteId::LiberoGoal, 7);
    assert_eq!(skills, [Skill::TurnKnob { body: s("flat_stove_1"), on: true }]);
    assert_eq!(kinds, [vec![Reach, Descend, Grasp, Turn, Release, Retreat]]);
    let (skills, _) = plan_of(SuiteId::Libero10, 8);
    assert_eq!(
        skills,
        [
            Skill::TurnKnob { body: s("flat_stove_1"), on: true },
            Skill::PickPlace { object: s("moka_pot_1"), target: PlaceTarget::OnRegion(s("flat_stove_1_cook_region")) },
            Skill::PickPlace { object: s("moka_pot_2"), target: PlaceTarget::OnRegion(s("flat_stove_1_cook_region")) },
        ]
    );
}

#[test]
fn two_goal_tasks_keep_goal_order() {
    let (skills, _) = plan_of(SuiteId::Libero10, 4);
    assert_eq!(
        skills,
        [
            Skill::PickPlace { object: s("porcelain_mug_1"), target: PlaceTarget::OnBody(s("plate_1")) },
            Skill::PickPlace { object: s("white_yellow_mug_1"), target: PlaceTarget::OnBody(s("plate_2")) },
        ]
    );
}

#[test]
fn every_task_has_a_plan() {
    for suite in SuiteId::ALL {
        for index in 0..10 {
            let (skills, _) = plan_of(suite, index);
            assert!(!skills.is_empty(), "{suite} {index}");
        }
    }
}

#[test]
fn grasps_fit_the_fingers() {
    // Every moved object of the 40 tasks has a grasp whose pinched width fits the stroke: the
    // solid's thin side, a bowl's stave, a mug's or moka pot's handle.
    for suite in SuiteId::ALL {
        for t in files().load_suite(suite).unwrap() {
            let (scene, world) = layout_state(&t);
            for atom in t.goal.iter().filter(|a| a.args.len() == 2) {
                let name = &atom.args[0];
                let Some(g) = grasp_for(&scene.models[name], &world.bodies[name], None) else {
                    assert_eq!(t.category(name), Some("plate"), "{suite} {}: {name} has no grasp", t.index);
                    continue;
                };
                let b = &world.bodies[name];
                assert!(
                    g.point[2] > b.pose.pos[2] && g.point[2] < b.pose.pos[2] + b.local_max[2],
                    "{name}: grasp height {:?}",
                    g.point
                );
                let n = g.finger_axis[0].hypot(g.finger_axis[1]);
                assert!((n - 1.0).abs() < 1e-9);
            }
        }
    }
}

/// A CI-sized sample on the Rapier environment: 9 tasks covering every suite and every
/// primitive (pick/place into a container, onto a body and a region, push, drawer pull and
/// push, knob turn, handle grasps, microwave door swing), one seed each. `speci experts --seeds 50` measures all 40.
#[test]
fn experts_solve_a_sample_of_tasks_in_physics() {
    let sample = [
        (SuiteId::LiberoObject, 1),
        (SuiteId::LiberoGoal, 0),
        (SuiteId::LiberoGoal, 5),
        (SuiteId::LiberoGoal, 6),
        (SuiteId::LiberoGoal, 7),
        (SuiteId::LiberoSpatial, 3),
        (SuiteId::Libero10, 3),
        (SuiteId::Libero10, 4),
        // The mug into the microwave (held by its handle, turned handle-out, slid in ahead of
        // the hand, pushed to the middle by the level fingertips) and the door swung shut.
        (SuiteId::Libero10, 9),
    ];
    let mut env = RapierEnv::new(EnvConfig::default(), None);
    let mut failed = Vec::new();
    for (suite, index) in sample {
        let t = task(suite, index);
        let demo = run_episode(&mut env, &t, 0, ExpertConfig::default(), |_, _, _| {})
            .unwrap_or_else(|e| panic!("{suite} {index}: {e}"));
        println!("{suite} {index}: success {} in {} steps", demo.success, demo.steps);
        if !demo.success {
            failed.push(format!("{suite} {index}: {:?}", demo.failure));
        }
    }
    assert!(failed.is_empty(), "failed: {failed:?}");
}

#[test]
fn same_seed_same_demo_other_seed_other_demo() {
    let t = task(SuiteId::LiberoGoal, 8);
    let mut env = RapierEnv::new(EnvConfig::default(), None);
    let mut observed = Vec::new();
    let a = run_episode(&mut env, &t, 3, ExpertConfig::default(), |obs, _, _| observed.push(obs.ee_states)).unwrap();
    let mut again = Vec::new();
    let b = run_episode(&mut env, &t, 3, ExpertConfig::default(), |obs, _, _| again.push(obs.ee_states)).unwrap();
    assert_eq!(a, b, "same seed, same actions and outcome");
    assert_eq!(observed, again, "same seed, bit-identical observations");
    let c = run_episode(&mut env, &t, 4, ExpertConfig::default(), |_, _, _| {}).unwrap();
    assert_ne!(a.actions, c.actions, "another seed varies the demonstration");
    // Noise varies the demonstration, not the outcome.
    assert!(a.success && c.success, "{:?} {:?}", a.failure, c.failure);
}

#[test]
fn noise_free_demos_repeat_and_stay_in_the_action_box() {
    // Without noise the controller adds no variation of its own: two runs agree, and every
    // action lies in [-1, 1] (the speed caps, not the env's clipping, bound them).
    let t = task(SuiteId::LiberoObject, 0);
    let config = ExpertConfig { noise: NoiseConfig::none(), ..ExpertConfig::default() };
    let mut env = RapierEnv::new(EnvConfig::default(), None);
    let a = run_episode(&mut env, &t, 0, config, |_, _, _| {}).unwrap();
    let b = run_episode(&mut env, &t, 0, config, |_, _, _| {}).unwrap();
    assert_eq!(a, b);
    assert!(a.success, "{:?}", a.failure);
    assert!(
        a.actions.iter().all(|x| x.iter().all(|v| v.abs() <= 1.0 + 1e-12)),
        "actions stay in [-1, 1] without noise"
    );
}

/// Drives an expert against a world that never changes (no physics) until it gives up; the
/// number of plans it made again.
fn replans_on_a_frozen_world(t: &Task, world: &WorldState, scene: &Scene, max_replans: usize) -> (usize, Vec<Skill>) {
    use speci::sim::expert::Expert;
    let config = ExpertConfig { max_replans, ..ExpertConfig::default() };
    let mut expert = Expert::new(t, scene, world, 0, config).unwrap();
    let first: Vec<Skill> = expert.skills().cloned().collect();
    let obs = Observed { ee: home_ee_pose(&scene.workspace), fingers: [0.04, 0.04], world };
    let mut steps = 0;
    while expert.act(&obs).unwrap().is_some() {
        steps += 1;
        assert!(steps < 100_000, "the expert never gives up");
    }
    (expert.replans(), first)
}

#[test]
fn an_unmet_goal_is_planned_again_up_to_the_limit() {
    // Open the middle drawer: on a frozen world the pull never opens it, so after each plan
    // the atom is still unmet and the expert plans again, `max_replans` times, then stops.
    let t = task(SuiteId::LiberoGoal, 0);
    let (scene, world) = layout_state(&t);
    for max in [0, 1, 2] {
        let (replans, first) = replans_on_a_frozen_world(&t, &world, &scene, max);
        assert_eq!(first, [Skill::OpenDrawer { region: s("wooden_cabinet_1_middle_region") }]);
        assert_eq!(replans, max);
    }
    // Only the unmet atoms are planned again: with the drawer already open there is nothing
    // to do, and no plan is made again (here the goal holds from the start).
    let mut open = world.clone();
    let key = open.joints.keys().find(|k| k.ends_with("middle_level")).unwrap().clone();
    open.joints.insert(key, -0.16);
    let (replans, _) = replans_on_a_frozen_world(&t, &open, &scene, 2);
    assert_eq!(replans, 0);
}
