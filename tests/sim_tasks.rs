//! The 40 tasks loaded from LIBERO's BDDL files (fetched by `make setup`), checked against
//! reference_spec.md section 8, and every goal decided by the predicates on constructed states.
//!
//! These tests fail, never skip, when the files are missing: `make test` runs set-up first.

use speci::sim::bddl::{Atom, PredicateKind, Problem};
use speci::sim::predicates::{Articulation, ArticulationModel, BodyState, Pose, SiteState, WorldState};
use speci::sim::suites::{EntityKind, LiberoFiles, ProblemClass, SuiteId, Task};
use std::collections::BTreeSet;

fn files() -> LiberoFiles {
    LiberoFiles::locate().unwrap_or_else(|e| panic!("{e}\n(these tests need LIBERO's task files: run `make setup`)"))
}

fn all_tasks() -> Vec<Task> {
    let files = files();
    SuiteId::ALL.into_iter().flat_map(|s| files.load_suite(s).unwrap_or_else(|e| panic!("loading {s}: {e}"))).collect()
}

/// reference_spec.md section 8: the model instruction of every task, in training order.
const SPEC_INSTRUCTIONS: [(&str, [&str; 10]); 4] = [
    (
        "libero_object",
        [
            "pick up the alphabet soup and place it in the basket",
            "pick up the cream cheese and place it in the basket",
            "pick up the salad dressing and place it in the basket",
            "pick up the bbq sauce and place it in the basket",
            "pick up the ketchup and place it in the basket",
            "pick up the tomato sauce and place it in the basket",
            "pick up the butter and place it in the basket",
            "pick up the milk and place it in the basket",
            "pick up the chocolate pudding and place it in the basket",
            "pick up the orange juice and place it in the basket",
        ],
    ),
    (
        "libero_goal",
        [
            "open the middle drawer of the cabinet",
            "put the bowl on the stove",
            "put the wine bottle on top of the cabinet",
            "open the top drawer and put the bowl inside",
            "put the bowl on top of the cabinet",
            "push the plate to the front of the stove",
            "put the cream cheese in the bowl",
            "turn on the stove",
            "put the bowl on the plate",
            "put the wine bottle on the rack",
        ],
    ),
    (
        "libero_spatial",
        [
            "pick up the black bowl between the plate and the ramekin and place it on the plate",
            "pick up the black bowl next to the ramekin and place it on the plate",
            "pick up the black bowl from table center and place it on the plate",
            "pick up the black bowl on the cookie box and place it on the plate",
            "pick up the black bowl in the top drawer of the wooden cabinet and place it on the plate",
            "pick up the black bowl on the ramekin and place it on the plate",
            "pick up the black bowl next to the cookie box and place it on the plate",
            "pick up the black bowl on the stove and place it on the plate",
            "pick up the black bowl next to the plate and place it on the plate",
            "pick up the black bowl on the wooden cabinet and place it on the plate",
        ],
    ),
    (
        "libero_10",
        [
            "put both the alphabet soup and the tomato sauce in the basket",
            "put both the cream cheese box and the butter in the basket",
            "turn on the stove and put the moka pot on it",
            "put the black bowl in the bottom drawer of the cabinet and close it",
            "put the white mug on the left plate and put the yellow and white mug on the right plate",
            "pick up the book and place it in the back compartment of the caddy",
            "put the white mug on the plate and put the chocolate pudding to the right of the plate",
            "put both the alphabet soup and the cream cheese box in the basket",
            "put both moka pots on the stove",
            "put the yellow and white mug in the microwave and close it",
        ],
    ),
];

/// reference_spec.md section 8: the complete goal of every task.
const SPEC_GOALS: [(&str, usize, &[&str]); 40] = [
    ("libero_object", 0, &["(In alphabet_soup_1 basket_1_contain_region)"]),
    ("libero_object", 1, &["(In cream_cheese_1 basket_1_contain_region)"]),
    ("libero_object", 2, &["(In salad_dressing_1 basket_1_contain_region)"]),
    ("libero_object", 3, &["(In bbq_sauce_1 basket_1_contain_region)"]),
    ("libero_object", 4, &["(In ketchup_1 basket_1_contain_region)"]),
    ("libero_object", 5, &["(In tomato_sauce_1 basket_1_contain_region)"]),
    ("libero_object", 6, &["(In butter_1 basket_1_contain_region)"]),
    ("libero_object", 7, &["(In milk_1 basket_1_contain_region)"]),
    ("libero_object", 8, &["(In chocolate_pudding_1 basket_1_contain_region)"]),
    ("libero_object", 9, &["(In orange_juice_1 basket_1_contain_region)"]),
    ("libero_goal", 0, &["(Open wooden_cabinet_1_middle_region)"]),
    ("libero_goal", 1, &["(On akita_black_bowl_1 flat_stove_1_cook_region)"]),
    ("libero_goal", 2, &["(On wine_bottle_1 wooden_cabinet_1_top_side)"]),
    ("libero_goal", 3, &["(In akita_black_bowl_1 wooden_cabinet_1_top_region)"]),
    ("libero_goal", 4, &["(On akita_black_bowl_1 wooden_cabinet_1_top_side)"]),
    ("libero_goal", 5, &["(On plate_1 main_table_stove_front_region)"]),
    ("libero_goal", 6, &["(On cream_cheese_1 akita_black_bowl_1)"]),
    ("libero_goal", 7, &["(Turnon flat_stove_1)"]),
    ("libero_goal", 8, &["(On akita_black_bowl_1 plate_1)"]),
    ("libero_goal", 9, &["(On wine_bottle_1 wine_rack_1_top_region)"]),
    ("libero_spatial", 0, &["(On akita_black_bowl_1 plate_1)"]),
    ("libero_spatial", 1, &["(On akita_black_bowl_1 plate_1)"]),
    ("libero_spatial", 2, &["(On akita_black_bowl_1 plate_1)"]),
    ("libero_spatial", 3, &["(On akita_black_bowl_1 plate_1)"]),
    ("libero_spatial", 4, &["(On akita_black_bowl_1 plate_1)"]),
    ("libero_spatial", 5, &["(On akita_black_bowl_1 plate_1)"]),
    ("libero_spatial", 6, &["(On akita_black_bowl_1 plate_1)"]),
    ("libero_spatial", 7, &["(On akita_black_bowl_1 plate_1)"]),
    ("libero_spatial", 8, &["(On akita_black_bowl_1 plate_1)"]),
    ("libero_spatial", 9, &["(On akita_black_bowl_1 plate_1)"]),
    ("libero_10", 0, &["(In alphabet_soup_1 basket_1_contain_region)", "(In tomato_sauce_1 basket_1_contain_region)"]),
    ("libero_10", 1, &["(In cream_cheese_1 basket_1_contain_region)", "(In butter_1 basket_1_contain_region)"]),
    ("libero_10", 2, &["(Turnon flat_stove_1)", "(On moka_pot_1 flat_stove_1_cook_region)"]),
    (
        "libero_10",
        3,
        &["(Close white_cabinet_1_bottom_region)", "(In akita_black_bowl_1 white_cabinet_1_bottom_region)"],
    ),
    ("libero_10", 4, &["(On porcelain_mug_1 plate_1)", "(On white_yellow_mug_1 plate_2)"]),
    ("libero_10", 5, &["(In black_book_1 desk_caddy_1_back_contain_region)"]),
    (
        "libero_10",
        6,
        &["(On porcelain_mug_1 plate_1)", "(On chocolate_pudding_1 living_room_table_plate_right_region)"],
    ),
    ("libero_10", 7, &["(In alphabet_soup_1 basket_1_contain_region)", "(In cream_cheese_1 basket_1_contain_region)"]),
    (
        "libero_10",
        8,
        &[
            "(On moka_pot_1 flat_stove_1_cook_region)",
            "(On moka_pot_2 flat_stove_1_cook_region)",
            "(Turnon flat_stove_1)",
        ],
    ),
    ("libero_10", 9, &["(In white_yellow_mug_1 microwave_1_heating_region)", "(Close microwave_1)"]),
];

#[test]
fn all_40_instructions_match_the_spec() {
    let tasks = all_tasks();
    assert_eq!(tasks.len(), 40);
    for (suite, instructions) in SPEC_INSTRUCTIONS {
        let got: Vec<&str> = tasks.iter().filter(|t| t.suite.name() == suite).map(|t| t.instruction.as_str()).collect();
        assert_eq!(got, instructions, "{suite}");
    }
}

#[test]
fn all_40_goals_match_the_spec() {
    let tasks = all_tasks();
    for (suite, index, goal) in SPEC_GOALS {
        let task = tasks.iter().find(|t| t.suite.name() == suite && t.index == index).unwrap();
        let got: Vec<String> = task.goal.iter().map(Atom::to_string).collect();
        assert_eq!(got, goal, "{suite} task {index}");
    }
}

#[test]
fn tasks_have_the_spec_problem_classes_and_scene_contents() {
    let tasks = all_tasks();
    let task = |s: SuiteId, i: usize| tasks.iter().find(|t| t.suite == s && t.index == i).unwrap();
    for t in &tasks {
        let expected = match t.suite {
            SuiteId::LiberoObject => Some(ProblemClass::Floor),
            SuiteId::LiberoGoal | SuiteId::LiberoSpatial => Some(ProblemClass::Tabletop),
            SuiteId::Libero10 => None,
        };
        if let Some(class) = expected {
            assert_eq!(t.problem_class, class, "{} {}", t.suite, t.index);
        }
        assert_eq!(t.entity_kind(t.problem_class.workspace()), Some(EntityKind::Workspace), "{} {}", t.suite, t.index);
        assert!(
            t.placements().count() >= t.objects.len(),
            "{} {}: every object gets an initial placement",
            t.suite,
            t.index
        );
    }
    let goal0 = task(SuiteId::LiberoGoal, 0);
    let names = |d: &[speci::sim::bddl::Declared]| d.iter().map(|d| d.name.clone()).collect::<Vec<_>>();
    assert_eq!(names(&goal0.fixtures), ["main_table", "wooden_cabinet_1", "flat_stove_1", "wine_rack_1"]);
    assert_eq!(names(&goal0.objects), ["akita_black_bowl_1", "cream_cheese_1", "wine_bottle_1", "plate_1"]);
    assert_eq!(goal0.language, "Open the middle layer of the drawer");
    let spatial0 = task(SuiteId::LiberoSpatial, 0);
    assert_eq!(
        names(&spatial0.objects),
        ["akita_black_bowl_1", "akita_black_bowl_2", "cookies_1", "glazed_rim_porcelain_ramekin_1", "plate_1"]
    );
    assert_eq!(spatial0.category("akita_black_bowl_2"), Some("akita_black_bowl"));
    let long3 = task(SuiteId::Libero10, 3);
    assert_eq!(long3.problem_class, ProblemClass::KitchenTabletop);
    let init_open: Vec<String> = long3.initial_articulations().map(Atom::to_string).collect();
    assert_eq!(init_open, ["(Open white_cabinet_1_bottom_region)"]);
    assert_eq!(task(SuiteId::Libero10, 5).problem_class, ProblemClass::StudyTabletop);
    assert_eq!(task(SuiteId::Libero10, 0).problem_class, ProblemClass::LivingRoomTabletop);
    let object0 = task(SuiteId::LiberoObject, 0);
    assert_eq!(object0.objects.len(), 7, "target, basket and 5 distractors");
    let region = object0.region("floor_target_object_region").expect("the target's placement region");
    assert!(!region.ranges.is_empty(), "floor regions carry ranges");
}

#[test]
fn registry_order_matches_libero_suite_task_map() {
    let path = files().root.join("benchmark").join("libero_suite_task_map.py");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e} (run `make setup`)", path.display()));
    for suite in SuiteId::ALL {
        let start = text
            .find(&format!("\"{}\": [", suite.name()))
            .unwrap_or_else(|| panic!("{suite} not in {}", path.display()));
        let block = &text[start..start + text[start..].find(']').unwrap()];
        let names: Vec<&str> = block.split('"').skip(3).step_by(2).collect();
        assert_eq!(names, suite.task_names(), "{suite}");
    }
}

#[test]
fn every_libero_bddl_file_parses() {
    // All 130 files of the package (libero_90 too): the parser must take everything LIBERO takes.
    let root = files().root.join("bddl_files");
    let mut count = 0;
    for suite in std::fs::read_dir(&root).unwrap() {
        for entry in std::fs::read_dir(suite.unwrap().path()).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "bddl") {
                Problem::from_file(&path).unwrap_or_else(|e| panic!("{e}"));
                count += 1;
            }
        }
    }
    assert_eq!(count, 130);
}

#[test]
fn goal_predicates_used_by_the_40_tasks() {
    let used: BTreeSet<PredicateKind> = all_tasks().iter().flat_map(|t| t.goal.iter().map(|a| a.kind)).collect();
    assert_eq!(
        used,
        BTreeSet::from([
            PredicateKind::On,
            PredicateKind::In,
            PredicateKind::Open,
            PredicateKind::Close,
            PredicateKind::TurnOn
        ])
    );
}

// ---------------------------------------------------------------------------------------------
// Goals on constructed states

const TABLE_TOP: f64 = 0.9;

/// A world with every object and fixture of `task` on a grid, every region as a box (table
/// regions from their BDDL ranges, others on top of their target), drawers and doors closed
/// and knobs off. Region joints: one slide per cabinet `*_region`; microwaves and stoves carry
/// one joint on the body.
fn world_for(task: &Task) -> WorldState {
    let mut w = WorldState::default();
    let workspace = task.problem_class.workspace();
    for (i, d) in task.objects.iter().chain(&task.fixtures).filter(|d| d.name != workspace).enumerate() {
        let half =
            if task.entity_kind(&d.name) == Some(EntityKind::Fixture) { [0.2, 0.2, 0.2] } else { [0.03, 0.03, 0.04] };
        let pos = [3.0 + 0.6 * i as f64, 2.0, TABLE_TOP + half[2]];
        w.bodies.insert(d.name.clone(), BodyState::centred(Pose::at(pos), half));
        if let Some(model) = ArticulationModel::for_category(&d.category) {
            let joints =
                if model == ArticulationModel::CabinetDrawers { vec![] } else { vec![format!("{}_joint", d.name)] };
            w.articulations.insert(d.name.clone(), Articulation { model, joints });
        }
    }
    for r in &task.regions {
        let full = r.full_name();
        if r.target == workspace {
            let c = r.ranges[0].center();
            let h = r.ranges[0].half_size();
            let pose = Pose::at([c[0], c[1], TABLE_TOP - 0.005]);
            w.sites.insert(full, SiteState { pose, half_size: [h[0], h[1], 0.007], parent: None, joints: vec![] });
            continue;
        }
        let Some(target) = w.bodies.get(&r.target).cloned() else { continue };
        let mut joints = vec![];
        if let Some(art) = w.articulations.get_mut(&r.target) {
            if art.model == ArticulationModel::CabinetDrawers && r.name.ends_with("_region") {
                joints.push(format!("{full}_slide"));
                art.joints.push(format!("{full}_slide"));
            }
        }
        let top = [target.pose.pos[0], target.pose.pos[1], target.pose.pos[2] + target.local_max[2]];
        w.sites.insert(
            full,
            SiteState { pose: Pose::at(top), half_size: [0.1, 0.1, 0.02], parent: Some(r.target.clone()), joints },
        );
    }
    for art in w.articulations.values() {
        let rest =
            if art.model == ArticulationModel::StoveKnob { PredicateKind::TurnOff } else { PredicateKind::Close };
        for j in &art.joints {
            w.joints.insert(j.clone(), art.model.typical(rest).unwrap());
        }
    }
    w
}

fn joints_of(w: &WorldState, name: &str) -> (ArticulationModel, Vec<String>) {
    match w.sites.get(name) {
        Some(site) => (w.articulations[site.parent.as_ref().unwrap()].model, site.joints.clone()),
        None => (w.articulations[name].model, w.articulations[name].joints.clone()),
    }
}

/// Edits `w` so that `atom` holds.
fn make_true(w: &mut WorldState, atom: &Atom) {
    let what = atom.args[0].clone();
    match atom.kind {
        PredicateKind::On | PredicateKind::In => {
            let support = &atom.args[1];
            let half = w.bodies[&what].half_extents();
            let (pos, parent) = if let Some(site) = w.sites.get(support) {
                let lift = if atom.kind == PredicateKind::On { site.half_size[2] + 0.05 } else { 0.0 };
                ([site.pose.pos[0], site.pose.pos[1], site.pose.pos[2] + lift], site.parent.clone())
            } else {
                let base = &w.bodies[support];
                (
                    [base.pose.pos[0], base.pose.pos[1], base.pose.pos[2] + base.local_max[2] + half[2]],
                    Some(support.clone()),
                )
            };
            w.bodies.get_mut(&what).unwrap().pose.pos = pos;
            if let Some(p) = parent {
                w.set_contact(&p, &what, true);
            }
        }
        kind => {
            let (model, joints) = joints_of(w, &what);
            for j in joints {
                w.joints.insert(j, model.typical(kind).unwrap());
            }
        }
    }
}

/// Edits `w` so that `atom` no longer holds.
fn make_false(w: &mut WorldState, atom: &Atom) {
    let opposite = match atom.kind {
        PredicateKind::On | PredicateKind::In => {
            w.bodies.get_mut(&atom.args[0]).unwrap().pose.pos[0] += 1.0;
            return;
        }
        PredicateKind::Open => PredicateKind::Close,
        PredicateKind::Close => PredicateKind::Open,
        PredicateKind::TurnOn => PredicateKind::TurnOff,
        PredicateKind::TurnOff => PredicateKind::TurnOn,
    };
    make_true(w, &Atom { kind: opposite, ..atom.clone() });
}

#[test]
fn every_goal_holds_on_a_constructed_state_and_fails_when_perturbed() {
    for task in all_tasks() {
        let label = format!("{} task {} ({})", task.suite, task.index, task.instruction);
        let mut w = world_for(&task);
        assert!(
            !w.satisfies(&task.goal).unwrap_or_else(|e| panic!("{label}: {e}")),
            "{label}: satisfied before acting"
        );
        for atom in &task.goal {
            make_true(&mut w, atom);
        }
        assert!(w.satisfies(&task.goal).unwrap(), "{label}: constructed state does not satisfy the goal");
        for atom in &task.goal {
            let mut broken = w.clone();
            make_false(&mut broken, atom);
            assert!(!broken.holds(atom).unwrap(), "{label}: {atom} still holds after perturbing it");
            assert!(!broken.satisfies(&task.goal).unwrap(), "{label}: goal holds without {atom}");
        }
    }
}

#[test]
fn on_region_goals_fail_without_contact_with_the_regions_owner() {
    let tasks = all_tasks();
    let goal1 = tasks.iter().find(|t| t.suite == SuiteId::LiberoGoal && t.index == 1).unwrap();
    let mut w = world_for(goal1);
    make_true(&mut w, &goal1.goal[0]);
    assert!(w.satisfies(&goal1.goal).unwrap());
    w.set_contact("flat_stove_1", "akita_black_bowl_1", false);
    assert!(!w.satisfies(&goal1.goal).unwrap(), "hovering over the stove is not On");
}
