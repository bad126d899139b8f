//! Scene descriptions of the 40 tasks: every object and fixture has a stand-in, categories
//! have distinct colours, and for 50 seeds per task the sampled layout is deterministic, keeps
//! workspace placements inside their BDDL regions, has no interpenetrating bodies, satisfies
//! every `(:init ...)` predicate and does not already satisfy the goal.

use speci::sim::predicates::boxes_within;
use speci::sim::scene::{model_for, Scene, PENETRATION_TOLERANCE};
use speci::sim::suites::{LiberoFiles, SuiteId, Task};
use std::collections::BTreeSet;

const SEEDS: u64 = 50;
/// Parts closer than this touch (contacts for the predicates).
const CONTACT_TOLERANCE: f64 = 0.001;

fn all_tasks() -> Vec<Task> {
    let files = LiberoFiles::locate().unwrap_or_else(|e| panic!("{e}\n(run `make setup`)"));
    SuiteId::ALL.into_iter().flat_map(|s| files.load_suite(s).unwrap_or_else(|e| panic!("{s}: {e}"))).collect()
}

fn label(t: &Task) -> String {
    format!("{} task {}", t.suite, t.index)
}

#[test]
fn every_category_has_a_model_and_its_own_colour() {
    let tasks = all_tasks();
    let categories: BTreeSet<String> = tasks
        .iter()
        .flat_map(|t| t.objects.iter().chain(&t.fixtures).filter(move |d| d.name != t.problem_class.workspace()))
        .map(|d| d.category.clone())
        .collect();
    assert_eq!(categories.len(), 28, "{categories:?}");
    let colours: Vec<(String, [u8; 3])> = categories
        .iter()
        .map(|c| {
            let m = model_for(c).unwrap_or_else(|| panic!("no model for {c}"));
            let (lo, hi) = m.bounds();
            assert!(lo[2].abs() < 1e-9 && hi[2] > 0.0, "{c}: origin on the bottom face");
            assert!((0..2).all(|i| lo[i] < 0.0 && hi[i] > 0.0), "{c}: origin inside the footprint");
            (c.clone(), m.links[0].parts[0].colour)
        })
        .collect();
    for (i, (a, ca)) in colours.iter().enumerate() {
        for (b, cb) in &colours[i + 1..] {
            let d: i32 = (0..3).map(|k| (ca[k] as i32 - cb[k] as i32).abs()).sum();
            assert!(d >= 30, "{a} and {b} look alike: {ca:?} vs {cb:?}");
        }
    }
}

#[test]
fn sizes_follow_libero_assets() {
    let size = |c: &str| {
        let (lo, hi) = model_for(c).unwrap().bounds();
        [0, 1, 2].map(|i| hi[i] - lo[i])
    };
    let close = |a: f64, b: f64| (a - b).abs() < 0.01;
    let bowl = size("akita_black_bowl");
    assert!(close(bowl[0], 0.107) && close(bowl[2], 0.05), "{bowl:?}");
    let cabinet = size("wooden_cabinet");
    assert!(close(cabinet[0], 0.255) && close(cabinet[2], 0.223), "{cabinet:?}");
    let basket = size("basket");
    assert!(close(basket[0], 0.17) && close(basket[2], 0.141), "{basket:?}");
    let plate = size("plate");
    assert!(close(plate[0], 0.138), "{plate:?}");
}

#[test]
fn layouts_are_valid_for_50_seeds_per_task() {
    for task in all_tasks() {
        let scene = Scene::for_task(&task).unwrap_or_else(|e| panic!("{e}"));
        let mut distinct = BTreeSet::new();
        for seed in 0..SEEDS {
            let layout = scene.sample_layout(seed).unwrap_or_else(|e| panic!("{} seed {seed}: {e}", label(&task)));
            assert_eq!(layout, scene.sample_layout(seed).unwrap(), "{} seed {seed}: not deterministic", label(&task));
            distinct.insert(format!("{:?}", layout.bodies.values().map(|b| b.pose.pos).collect::<Vec<_>>()));
            check_layout(&scene, &layout, &format!("{} seed {seed}", label(&task)));
        }
        assert_eq!(distinct.len() as u64, SEEDS, "{}: seeds should give different layouts", label(&task));
    }
}

fn check_layout(scene: &Scene, layout: &speci::sim::scene::Layout, label: &str) {
    let task = &scene.task;
    // Workspace placements land inside one of their region's rectangles.
    for atom in task.placements() {
        let Some(region) = task.region(&atom.args[1]).filter(|r| r.target == scene.workspace.name) else { continue };
        let p = layout.bodies[&atom.args[0]].pose.pos;
        let (x, y) = (p[0] - scene.workspace.offset[0], p[1] - scene.workspace.offset[1]);
        let inside = region
            .ranges
            .iter()
            .any(|r| r.x_min - 1e-9 <= x && x <= r.x_max + 1e-9 && r.y_min - 1e-9 <= y && y <= r.y_max + 1e-9);
        assert!(inside, "{label}: {atom} placed at ({x}, {y})");
        assert!((p[2] - scene.workspace.offset[2]).abs() < 1e-9, "{label}: {atom} not on the surface");
    }
    // No two bodies interpenetrate, and nothing sinks below the workspace surface.
    let parts = scene.part_boxes(layout);
    for (i, (a, pa, ba)) in parts.iter().enumerate() {
        let h = ba.half_extents();
        let bottom = ba.world_centre()[2] - (0..3).map(|j| h[j] * ba.pose.rot[2][j].abs()).sum::<f64>();
        assert!(bottom >= scene.workspace.offset[2] - PENETRATION_TOLERANCE, "{label}: {a}.{pa} below the surface");
        for (b, pb, bb) in &parts[i + 1..] {
            if a != b {
                assert!(!boxes_within(ba, bb, -PENETRATION_TOLERANCE), "{label}: {a}.{pa} interpenetrates {b}.{pb}");
            }
        }
    }
    // The initial state is what the BDDL file says, and the task is not solved yet.
    let world = scene.world_state(layout, CONTACT_TOLERANCE);
    for atom in &task.init {
        assert!(world.holds(atom).unwrap_or_else(|e| panic!("{label}: {e}")), "{label}: init {atom} does not hold");
    }
    assert!(!world.satisfies(&task.goal).unwrap(), "{label}: goal already satisfied");
}

#[test]
fn init_articulations_are_drawn_from_libero_ranges() {
    let tasks = all_tasks();
    let long3 = tasks.iter().find(|t| t.suite == SuiteId::Libero10 && t.index == 3).unwrap();
    let scene = Scene::for_task(long3).unwrap();
    for seed in 0..10 {
        let layout = scene.sample_layout(seed).unwrap();
        let bottom = layout.joints["white_cabinet_1/bottom_level"];
        assert!((-0.16..=-0.14).contains(&bottom), "seed {seed}: bottom drawer at {bottom}");
        let top = layout.joints["white_cabinet_1/top_level"];
        assert!(top > 0.0 && top <= 0.005, "seed {seed}: other drawers rest closed, got {top}");
    }
}

#[test]
fn goal_regions_sit_at_yaw_zero_or_pi() {
    // predicates.rs tests region boxes in their own frame, which agrees with LIBERO's
    // `|R size|` / `R (p - c)` formulas only at yaw 0 and pi: check that is all the goals meet.
    for task in all_tasks() {
        let scene = Scene::for_task(&task).unwrap();
        for seed in 0..5 {
            let layout = scene.sample_layout(seed).unwrap();
            let world = scene.world_state(&layout, CONTACT_TOLERANCE);
            for arg in task.goal.iter().flat_map(|a| &a.args) {
                let Some(site) = world.sites.get(arg) else { continue };
                let yaw = site.pose.rot[1][0].atan2(site.pose.rot[0][0]);
                let axis_aligned = yaw.sin().abs() < 1e-9;
                assert!(axis_aligned, "{} seed {seed}: {arg} at yaw {yaw}", label(&task));
            }
        }
    }
}
