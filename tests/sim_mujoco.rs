//! MuJoCo cross-check backend (issue 3 item 9; `--features mujoco`, on in `make test`).
//!
//! - every one of the 40 tasks' MJCF exports compiles in MuJoCo 3.17.0, is deterministic text,
//!   and, compiled, reproduces the scene description: its keyframe equals the layout, its geoms
//!   are the scene's primitives at the layout's poses, and after settling for 0.5 s the
//!   `(:init ...)` predicates hold on MuJoCo's state;
//! - a box dropped from 10 cm comes to rest on the table top (analytic height, tolerance from
//!   MuJoCo's soft contact, see [`REST_TOLERANCE`]);
//! - a drawer pushed by the gripper slides along its joint and stops at its upper limit;
//! - a scripted grasp of a box lifts and holds it;
//! - same layout and actions give bit-identical states;
//! - the `Env` over MuJoCo (`MujocoEnv`): LIBERO's observation built like the Rapier env's
//!   (same first joint/ee/gripper states from the same home pose, both cameras rendered), the
//!   same action errors, `done` at the horizon, and same task, seed and actions give
//!   bit-identical observations, images included, alone or in a `VecEnv`;
//! - control steps per second on a real task scene are printed (not asserted: see style.md).
#![cfg(feature = "mujoco")]

use speci::sim::bddl::Problem;
use speci::sim::env::{Env, EnvConfig, EnvError, RapierEnv, VecEnv};
use speci::sim::interface::{home_ee_pose, ACTION_DIM, CONTROL_HZ, MAX_DELTA_POS, MAX_DELTA_ROT};
use speci::sim::mjcf::{self, gripper_prims, scene_mjcf, GRIPPER, TIMESTEP};
use speci::sim::mujoco_backend::{axis_angle_of, control_steps_per_second, MujocoEnv, MujocoWorld, SUBSTEPS};
use speci::sim::predicates::{Pose, Vec3};
use speci::sim::render::{RenderOptions, Renderer};
use speci::sim::scene::{compose, Layout, Primitive, Scene, VisualPrim};
use speci::sim::suites::{LiberoFiles, SuiteId, Task};
use std::path::PathBuf;

/// Resting objects sink into MuJoCo's soft contacts: with the default `solref` (0.02 s, damping
/// ratio 1) and `solimp` (0.9-0.95 over 1 mm) the steady-state penetration under gravity is
/// (1 - d) g / (d k), k = 1 / (0.95^2 0.02^2) = 2770 s^-2, i.e. 0.19-0.39 mm. 1 mm bounds it
/// with margin, and is far below a box's size (a wrong support would be off by centimetres).
const REST_TOLERANCE: f64 = 0.001;

fn all_tasks() -> Vec<Task> {
    let files = LiberoFiles::locate().unwrap_or_else(|e| panic!("{e}\n(run `make setup`)"));
    SuiteId::ALL.into_iter().flat_map(|s| files.load_suite(s).unwrap_or_else(|e| panic!("{s}: {e}"))).collect()
}

/// A task of our own: a plain table with the given `(:regions ...)`, fixtures, objects and
/// init, goal `(And goal)`.
fn custom_task(regions: &str, fixtures: &str, objects: &str, init: &str, goal: &str) -> Task {
    let text = format!(
        "(define (problem LIBERO_Tabletop_Manipulation) (:domain robosuite) (:language test)
          (:regions {regions}) (:fixtures main_table - table {fixtures}) (:objects {objects})
          (:init {init}) (:goal (And {goal})))"
    );
    let problem = Problem::parse(&text, "test.bddl").unwrap_or_else(|e| panic!("{e}"));
    Task::from_problem(SuiteId::LiberoGoal, 0, "test", problem, PathBuf::from("test.bddl"))
        .unwrap_or_else(|e| panic!("{e}"))
}

/// One milk carton (5.3 x 5.3 x 13.1 cm box) at the table centre.
fn milk_scene() -> (Scene, Layout) {
    let task = custom_task(
        "(milk_region (:target main_table) (:ranges ((-0.001 -0.001 0.001 0.001))))",
        "",
        "milk_1 - milk",
        "(On milk_1 main_table_milk_region)",
        "(On milk_1 main_table_milk_region)",
    );
    let scene = Scene::for_task(&task).unwrap();
    let layout = scene.sample_layout(0).unwrap();
    (scene, layout)
}

fn zero_action(gripper: f64) -> [f64; ACTION_DIM] {
    let mut a = [0.0; ACTION_DIM];
    a[6] = gripper;
    a
}

/// A scripted expert's action: move the end effector towards `target`, hold `rot`, gripper
/// command `gripper`.
fn servo(env: &MujocoWorld, target: Vec3, rot: &Pose, gripper: f64) -> [f64; ACTION_DIM] {
    let ee = env.ee_pose();
    let mut a = zero_action(gripper);
    for i in 0..3 {
        a[i] = ((target[i] - ee.pos[i]) / MAX_DELTA_POS).clamp(-1.0, 1.0);
    }
    // R_err = R_goal R^T as a rotation vector, in the world frame like the action.
    let r = &ee.rot;
    let g = &rot.rot;
    let mut err = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            err[i][j] = (0..3).map(|k| g[i][k] * r[j][k]).sum();
        }
    }
    let v = axis_angle_of(&err);
    for i in 0..3 {
        a[3 + i] = (v[i] / MAX_DELTA_ROT).clamp(-1.0, 1.0);
    }
    a
}

fn dist(a: Vec3, b: Vec3) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

fn same_pose(a: &Pose, b: &Pose, tol: f64) -> bool {
    dist(a.pos, b.pos) < tol && (0..3).all(|i| (0..3).all(|j| (a.rot[i][j] - b.rot[i][j]).abs() < tol))
}

/// Sizes agree to the export's 1e-9 rounding.
fn same_shape(a: &Primitive, b: &Primitive) -> bool {
    match (a, b) {
        (Primitive::Box { half: x }, Primitive::Box { half: y }) => dist(*x, *y) < 1e-8,
        (Primitive::Cylinder { radius: r, half_height: h }, Primitive::Cylinder { radius: s, half_height: k }) => {
            (r - s).abs() < 1e-8 && (h - k).abs() < 1e-8
        }
        _ => false,
    }
}

#[test]
fn control_step_is_25_physics_steps() {
    assert!((SUBSTEPS as f64 * TIMESTEP - 1.0 / CONTROL_HZ).abs() < 1e-12);
}

#[test]
fn every_task_exports_deterministically_and_compiles() {
    for task in all_tasks() {
        let label = format!("{} task {}", task.suite, task.index);
        let scene = Scene::for_task(&task).unwrap();
        let layout = scene.sample_layout(0).unwrap();
        let xml = scene_mjcf(&scene, &layout).unwrap();
        assert_eq!(xml, scene_mjcf(&scene, &layout).unwrap(), "{label}: export is not deterministic");
        assert!(xml.contains("<quality shadowsize=\"0\" offsamples=\"0\"/>"), "{label}");
        let mut env = MujocoWorld::new(&scene, &layout).unwrap_or_else(|e| panic!("{label}: {e}\n{xml}"));
        let model = env.model();
        assert!((model.opt().timestep - TIMESTEP).abs() < 1e-15, "{label}");
        // Bodies: world, palm, two fingers, one per model, one per joint.
        let links: usize = scene.models.values().map(|m| m.joints().count()).sum();
        assert_eq!(model.ffi().nbody as usize, 4 + scene.models.len() + links, "{label}");
        assert_eq!(model.ffi().nu, 2, "{label}");

        // The reset and the file's keyframe agree, and both match the layout.
        let by_reset = env.current_layout();
        env.reset_to_keyframe().unwrap();
        let by_key = env.current_layout();
        for (name, body) in &layout.bodies {
            for got in [&by_reset.bodies[name].pose, &by_key.bodies[name].pose] {
                assert!(same_pose(got, &body.pose, 1e-6), "{label}: {name} at {got:?}, layout {:?}", body.pose);
            }
        }
        for (key, q) in &layout.joints {
            assert!((by_reset.joints[key] - q).abs() < 1e-9 && (by_key.joints[key] - q).abs() < 1e-9, "{label}: {key}");
        }

        // MuJoCo's geoms are the scene's primitives where the layout puts them.
        let mut expected: Vec<VisualPrim> = scene.workspace.prims();
        expected.extend(scene.visual_prims(&layout));
        expected.extend(gripper_prims(&home_ee_pose(&scene.workspace), [GRIPPER.finger_travel; 2]));
        let got = env.visual_prims();
        assert_eq!(got.len(), expected.len(), "{label}: geom count");
        for e in &expected {
            let found = got.iter().any(|g| {
                g.body == e.body
                    && same_shape(&g.primitive, &e.primitive)
                    && g.colour == e.colour
                    && same_pose(&g.pose, &e.pose, 1e-6)
            });
            assert!(found, "{label}: no MuJoCo geom for {e:?}");
        }

        // Settled for 0.5 s, MuJoCo's state satisfies the init and not the goal.
        env.reset(&layout);
        for _ in 0..10 {
            env.step(&zero_action(-1.0)).unwrap();
        }
        let w = env.world_state();
        for atom in &task.init {
            assert!(w.holds(atom).unwrap(), "{label}: {atom} fails after settling; contacts {:?}", w.contacts);
        }
        assert!(!w.satisfies(&task.goal).unwrap(), "{label}: goal already holds");
        for (name, body) in &layout.bodies {
            let moved = dist(w.bodies[name].pose.pos, body.pose.pos);
            assert!(moved < 0.01, "{label}: {name} moved {moved:.4} m while settling");
        }
    }
}

#[test]
fn cameras_and_observation_follow_the_interface() {
    let (scene, layout) = milk_scene();
    let mut env = MujocoWorld::new(&scene, &layout).unwrap();
    let (agent, fovy) = mjcf::agentview_camera(scene.task.problem_class);
    let cam = env.camera(mjcf::AGENTVIEW_CAMERA, 128, 128).unwrap();
    assert!(same_pose(&cam.pose, &agent, 1e-6) && (cam.fovy_deg - fovy).abs() < 1e-9, "{cam:?}");
    env.step(&[0.3, -0.2, 0.1, 0.2, 0.1, -0.3, 1.0]).unwrap();
    let ee = env.ee_pose();
    let wrist = env.camera(mjcf::EYE_IN_HAND_CAMERA, 64, 64).unwrap();
    assert!(same_pose(&wrist.pose, &compose(&ee, &GRIPPER.eye_in_hand), 1e-6) && wrist.height == 64);
    assert!(env.camera("frontview", 8, 8).is_none());

    // The Env over the same world observes LIBERO's fields (no renderer: empty images).
    let mut env = MujocoEnv::new(&scene, &layout).unwrap();
    let obs = Env::reset(&mut env, &scene.task, 0).unwrap();
    assert_eq!((obs.agentview_rgb.height, obs.eye_in_hand_rgb.width), (0, 0));
    let home = home_ee_pose(&scene.workspace);
    assert!(dist([obs.ee_states[0], obs.ee_states[1], obs.ee_states[2]], home.pos) < 1e-9);
    // Home points straight down: half a turn about x.
    assert!(
        dist([obs.ee_states[3], obs.ee_states[4], obs.ee_states[5]], [std::f64::consts::PI, 0.0, 0.0]) < 1e-9,
        "{:?}",
        obs.ee_states
    );
    assert!(
        (obs.gripper_states[0] - GRIPPER.finger_travel).abs() < 1e-9
            && (obs.gripper_states[1] + GRIPPER.finger_travel).abs() < 1e-9
    );
    // A small turn either way about z keeps the axis-angle continuous (no sign flip).
    let mut last = obs.ee_states;
    for yaw in [0.2, -0.2, -0.2, 0.2] {
        let now = Env::step(&mut env, &[0.0, 0.0, 0.0, 0.0, 0.0, yaw, -1.0]).unwrap().obs.ee_states;
        assert!(dist([now[3], now[4], now[5]], [last[3], last[4], last[5]]) < 0.2, "{last:?} -> {now:?}");
        last = now;
    }
}

#[test]
fn bad_actions_are_rejected_with_a_clear_error() {
    let (scene, layout) = milk_scene();
    let mut env = MujocoWorld::new(&scene, &layout).unwrap();
    let msg = env.step(&[0.0; 6]).unwrap_err().to_string();
    assert!(msg.contains("expected 7 finite numbers"), "{msg}");
    let msg = env.step(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]).unwrap_err().to_string();
    assert!(msg.contains("NaN"), "{msg}");
}

/// The rest height of a box dropped from 10 cm above its layout pose, after 1.5 s, with the
/// largest tilt (|R - I|) and the remaining speed over the last control step.
fn drop_box_in_mujoco(scene: &Scene, layout: &Layout) -> (f64, f64, f64) {
    let mut dropped = layout.clone();
    dropped.bodies.get_mut("milk_1").unwrap().pose.pos[2] += 0.10;
    let mut env = MujocoWorld::new(scene, &dropped).unwrap();
    let mut last = 0.0;
    for _ in 0..30 {
        last = env.world_state().bodies["milk_1"].pose.pos[2];
        env.step(&zero_action(-1.0)).unwrap();
    }
    let pose = env.world_state().bodies["milk_1"].pose;
    let tilt = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .map(|(i, j)| (pose.rot[i][j] - if i == j { 1.0 } else { 0.0 }).abs())
        .fold(0.0, f64::max);
    (pose.pos[2], tilt, (pose.pos[2] - last).abs() * CONTROL_HZ)
}

#[test]
fn box_dropped_from_10_cm_rests_on_the_table() {
    let (scene, layout) = milk_scene();
    let table_top = scene.workspace.offset[2];
    // The carton's origin is the centre of its bottom face: it rests at the table's height.
    assert!((layout.bodies["milk_1"].pose.pos[2] - table_top).abs() < 1e-12);
    let (z, tilt, speed) = drop_box_in_mujoco(&scene, &layout);
    println!("MuJoCo: box rests at {z:.5} m, table top {table_top} m (sinks {:.2} mm), tilt {tilt:.1e}, speed {speed:.1e} m/s", (table_top - z) * 1e3);
    assert!((z - table_top).abs() < REST_TOLERANCE, "rest height {z}, expected {table_top}");
    assert!(tilt < 1e-3 && speed < 1e-3, "tilt {tilt}, speed {speed}");
}

/// A cabinet (yaw 0: drawers pull out towards -y) with its top drawer open.
fn cabinet_scene() -> (Scene, Layout) {
    let task = custom_task(
        "(cabinet_region (:target main_table) (:ranges ((0.1 0.05 0.1001 0.0501)))) (top_region (:target wooden_cabinet_1))",
        "wooden_cabinet_1 - wooden_cabinet",
        "",
        "(On wooden_cabinet_1 main_table_cabinet_region) (Open wooden_cabinet_1_top_region)",
        "(Close wooden_cabinet_1_top_region)",
    );
    let scene = Scene::for_task(&task).unwrap();
    let layout = scene.sample_layout(0).unwrap();
    (scene, layout)
}

/// The rotation by `angle` about world x.
fn about_x(angle: f64) -> [[f64; 3]; 3] {
    let (s, c) = angle.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

#[test]
fn pushed_drawer_slides_along_its_joint_and_stops_at_the_limit() {
    let (scene, layout) = cabinet_scene();
    let key = "wooden_cabinet_1/top_level";
    let q0 = layout.joints[key];
    assert!(q0 < -0.14, "the drawer starts open: {q0}");
    let upper = scene.models["wooden_cabinet_1"].joints().next().unwrap().range[1];
    let mut env = MujocoWorld::new(&scene, &layout).unwrap();
    let cabinet = layout.bodies["wooden_cabinet_1"].pose;
    let at = |local: Vec3| compose(&cabinet, &Pose::at(local)).pos;
    // Poke the drawer's front wall (outer face at y = -0.0762 + q in the cabinet frame, from
    // z 0.1536 to 0.2136) just below the handle (z 0.1796-0.1916, protruding to y = -0.093 + q)
    // with the closed fingertips, the gripper turned to point along +y so the palm stays
    // behind. Closed, the pads span 12 mm either side of the TCP along z. The drawer's
    // region is centred at z 0.1856.
    let region_z = 0.1856;
    let poke_z = 0.166;
    let approach = at([0.0033, -0.093 + q0 - 0.08, poke_z]);
    let home = home_ee_pose(&scene.workspace);
    let poke = Pose { pos: approach, rot: mat_mul(&about_x(std::f64::consts::FRAC_PI_2), &home.rot) };
    let above = [approach[0], approach[1], approach[2] + 0.2];
    let run = |env: &mut MujocoWorld, target: Vec3, rot: &Pose, steps: usize| {
        for _ in 0..steps {
            let a = servo(env, target, rot, 1.0);
            env.step(&a).unwrap();
        }
    };
    run(&mut env, above, &home, 30);
    run(&mut env, above, &poke, 20);
    run(&mut env, approach, &poke, 30);
    let ee = env.ee_pose();
    assert!(same_pose(&ee, &poke, 0.01), "gripper did not reach the approach pose: {ee:?}");
    // Push along the drawer's closing direction (+y of the cabinet) for 2 s, aiming 3 cm past
    // the closed position so the palm servo pushes with its full force at the stop.
    let goal = at([0.0033, -0.0762 + upper + 0.03, poke_z]);
    let mut q_prev = env.world_state().joints[key];
    let mut peak = f64::NEG_INFINITY;
    let mut pushing = vec![];
    let mut at_stop = false;
    for _ in 0..40 {
        let a = servo(&env, goal, &poke, 1.0);
        env.step(&a).unwrap();
        let q = env.world_state().joints[key];
        // Until it first reaches the stop (where it may rebound a little), it only closes.
        at_stop |= q > upper - 0.001;
        if !at_stop {
            assert!(q >= q_prev - 1e-4, "the drawer moved backwards while pushed: {q_prev} -> {q}");
        }
        peak = peak.max(q);
        q_prev = q;
        pushing.push(q);
    }
    // At rest against the stop, the limit (MuJoCo's default solreflimit 0.02 s, solimp
    // d = 0.95) yields under the push F by F (1 - d) d tc^2 / m, m the drawer's mass.
    let model = env.model();
    let drawer = model.name_to_id(mujoco_rs::prelude::MjtObjBase::mjOBJ_BODY, "wooden_cabinet_1/drawer_top").unwrap();
    let mass = model.body_mass()[drawer];
    let yield_bound = GRIPPER.palm_force * 0.05 * 0.95 * 0.02 * 0.02 / mass;
    let settled = &pushing[pushing.len() - 10..];
    println!(
        "drawer: q {q0:.4} -> {:.5} while pushed with {} N (limit {upper}, peak {peak:.5}, bound {yield_bound:.5})",
        settled[9], GRIPPER.palm_force
    );
    for &q in settled {
        assert!(
            q > upper - 0.0005 && q < upper + yield_bound + 0.0005,
            "pushed drawer at {q}, limit {upper}, yield bound {yield_bound}"
        );
    }
    // Released, it stays at the stop (within 0.5 mm) and the goal `Close` holds.
    let back = at([0.0033, -0.0762 + upper - 0.05, poke_z]);
    run(&mut env, back, &poke, 20);
    let w = env.world_state();
    let q = w.joints[key];
    assert!((q - upper).abs() < 0.0005, "released drawer at {q}, limit {upper}");
    assert!(w.satisfies(&scene.task.goal).unwrap(), "the drawer is not Close at q = {q}");
    // The drawer's region moved along the joint only: same x and height in the cabinet frame.
    let local = cabinet.to_local(w.sites["wooden_cabinet_1_top_region"].pose.pos);
    assert!(
        (local[0] - 0.0033).abs() < 1e-6 && (local[2] - region_z).abs() < 1e-6 && (local[1] - 0.0113 - q).abs() < 1e-6,
        "{local:?}"
    );
}

#[test]
fn scripted_grasp_lifts_the_box() {
    let (scene, layout) = milk_scene();
    let mut env = MujocoWorld::new(&scene, &layout).unwrap();
    let home = home_ee_pose(&scene.workspace);
    let milk = layout.bodies["milk_1"].pose.pos;
    // The TCP 4 cm below the carton's top (13.1 cm): the pads (4.8 cm) hold its upper part
    // and the palm, 4.6 cm above the TCP, clears the top.
    let grip_depth = 0.131 - 0.04;
    let grip = [milk[0], milk[1], milk[2] + grip_depth];
    let above = [grip[0], grip[1], grip[2] + 0.12];
    let run = |env: &mut MujocoWorld, target: Vec3, gripper: f64, steps: usize| {
        for _ in 0..steps {
            let a = servo(env, target, &home, gripper);
            env.step(&a).unwrap();
        }
    };
    run(&mut env, above, -1.0, 30);
    run(&mut env, grip, -1.0, 30);
    assert!(dist(env.ee_pose().pos, grip) < 0.005, "did not reach the grasp pose: {:?}", env.ee_pose().pos);
    run(&mut env, grip, 1.0, 15);
    let q = env.finger_q();
    // Closed on the 5.3 cm carton: each finger stopped at about half its width.
    assert!(q.iter().all(|&v| (v - 0.0265).abs() < 0.003), "fingers at {q:?}");
    let lifted = [grip[0], grip[1], grip[2] + 0.20];
    run(&mut env, lifted, 1.0, 40);
    let before_hold = env.world_state().bodies["milk_1"].pose.pos;
    run(&mut env, lifted, 1.0, 40);
    let w = env.world_state();
    let box_pos = w.bodies["milk_1"].pose.pos;
    let ee = env.ee_pose().pos;
    println!(
        "grasp: box lifted {:.4} m, offset to the grasp point {:.4} m, drift over 2 s hold {:.2} mm",
        box_pos[2] - milk[2],
        dist([ee[0], ee[1], ee[2] - grip_depth], box_pos),
        dist(box_pos, before_hold) * 1e3
    );
    assert!(box_pos[2] - milk[2] > 0.18, "the box rose only {:.3} m", box_pos[2] - milk[2]);
    assert!(dist([ee[0], ee[1], ee[2] - grip_depth], box_pos) < 0.02, "the box slipped in the fingers");
    assert!(dist(box_pos, before_hold) < 0.003, "the box drifts while held");
    assert!(w.in_contact("gripper", "milk_1") && !w.in_contact("main_table", "milk_1"));
}

#[test]
fn same_layout_and_actions_give_identical_states() {
    let files = LiberoFiles::locate().unwrap();
    let task = files.load_task(SuiteId::LiberoGoal, 1).unwrap();
    let scene = Scene::for_task(&task).unwrap();
    let layout = scene.sample_layout(3).unwrap();
    let run = || {
        let mut env = MujocoWorld::new(&scene, &layout).unwrap();
        for k in 0..20 {
            let t = k as f64 * 0.3;
            env.step(&[t.sin(), t.cos(), -0.5, 0.1 * t.sin(), 0.0, 0.2, if k < 10 { -1.0 } else { 1.0 }]).unwrap();
        }
        (env.current_layout(), env.ee_pose(), env.finger_q())
    };
    let (a, b) = (run(), run());
    assert!(a == b, "two runs differ");
}

/// This thread's CPU time (s), from Linux's `/proc/thread-self/schedstat` (ns on CPU), so the
/// rate is per core even while other builds load the machine; `None` elsewhere.
fn thread_cpu_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(text.split_whitespace().next()?.parse::<f64>().ok()? * 1e-9)
}

/// Control steps per wall second and per CPU second of `steps` control steps.
fn measure(task: &Task, steps: usize) -> (f64, Option<f64>) {
    let scene = Scene::for_task(task).unwrap();
    let layout = scene.sample_layout(0).unwrap();
    let cpu0 = thread_cpu_seconds();
    let wall = control_steps_per_second(&scene, &layout, steps, 7).unwrap();
    // The CPU time includes the model's compilation; it is small next to the steps measured.
    let cpu = cpu0.zip(thread_cpu_seconds()).map(|(a, b)| steps as f64 / (b - a));
    (wall, cpu)
}

fn per_cpu(rate: Option<f64>) -> String {
    rate.map_or("n/a".into(), |r| format!("{r:.0}"))
}

#[test]
fn prints_control_steps_per_second_on_a_real_task() {
    let files = LiberoFiles::locate().unwrap();
    let task = files.load_task(SuiteId::Libero10, 0).unwrap();
    let (wall, cpu) = measure(&task, 100);
    println!(
        "MuJoCo {}: {wall:.0} control steps/s wall, {} per CPU-second ({SUBSTEPS} physics steps each), no cameras",
        task.name,
        per_cpu(cpu)
    );
    assert!(wall.is_finite() && wall > 0.0);
}

/// `cargo test --test sim_mujoco -- --ignored --nocapture`: the rate on the first task of
/// every suite, 1000 control steps each (about 15 s).
#[test]
#[ignore = "speed survey, prints numbers only"]
fn speed_survey_first_task_of_every_suite() {
    let files = LiberoFiles::locate().unwrap();
    for suite in SuiteId::ALL {
        let task = files.load_task(suite, 0).unwrap();
        let (wall, cpu) = measure(&task, 1000);
        println!("{suite} task 0 ({}): {wall:.0} control steps/s wall, {} per CPU-second", task.name, per_cpu(cpu));
    }
}

fn renderer() -> Option<Box<dyn speci::sim::interface::FrameRenderer>> {
    Some(Box::new(Renderer::new(RenderOptions::default()).unwrap()))
}

/// A few control steps of every kind of motion (all axes, the gripper closing then opening).
fn wiggle(k: usize) -> [f64; ACTION_DIM] {
    let t = k as f64 * 0.3;
    [0.6 * t.sin(), 0.5 * t.cos(), -0.4, 0.1 * t.sin(), -0.1 * t.cos(), 0.2, if k < 6 { 1.0 } else { -1.0 }]
}

#[test]
fn env_observes_like_the_rapier_env_and_checks_actions_the_same_way() {
    let task = LiberoFiles::locate().unwrap().load_task(SuiteId::LiberoObject, 0).unwrap();
    let config = EnvConfig { image_size: 32, max_steps: 4, ..EnvConfig::default() };
    let mut m = MujocoEnv::for_task(&task, 1).unwrap().with_renderer(config, renderer());
    let mut r = RapierEnv::new(config, renderer());
    let (om, or) = (m.reset(&task, 1).unwrap(), r.reset(&task, 1).unwrap());
    // Same home pose, same IK, same conventions: the proprioception agrees to rounding.
    let close = |a: &[f64], b: &[f64], tol: f64| a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol);
    assert!(close(&om.ee_states, &or.ee_states, 1e-9), "{:?} vs {:?}", om.ee_states, or.ee_states);
    assert!(close(&om.joint_states, &or.joint_states, 1e-6), "{:?} vs {:?}", om.joint_states, or.joint_states);
    assert!(close(&om.gripper_states, &or.gripper_states, 1e-6), "{:?} vs {:?}", om.gripper_states, or.gripper_states);
    // Both cameras are drawn, and see the same scene: most pixels agree.
    for (a, b) in [(&om.agentview_rgb, &or.agentview_rgb), (&om.eye_in_hand_rgb, &or.eye_in_hand_rgb)] {
        assert_eq!((a.height, a.width, b.height, b.width), (32, 32, 32, 32));
        let same = a
            .rgb
            .chunks(3)
            .zip(b.rgb.chunks(3))
            .filter(|(p, q)| p.iter().zip(q.iter()).all(|(x, y)| x.abs_diff(*y) <= 8))
            .count();
        assert!(same as f64 > 0.9 * 32.0 * 32.0, "only {same} of 1024 pixels agree");
    }
    assert!(om.agentview_rgb.rgb.iter().any(|&v| v != om.agentview_rgb.rgb[0]), "a blank agentview image");
    // The same errors as the Rapier env, before anything moves.
    assert_eq!(m.step(&[0.0; 6]).unwrap_err(), EnvError::ActionLength { got: 6 });
    assert!(matches!(
        m.step(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]),
        Err(EnvError::ActionNotFinite { index: 2, .. })
    ));
    assert!(matches!(
        m.step(&[0.0, 0.0, 0.0, f64::INFINITY, 0.0, 0.0, 0.0]),
        Err(EnvError::ActionNotFinite { index: 3, .. })
    ));
    assert_eq!(m.episode_steps(), 0);
    // `done` (timed out, not successful) at the horizon, as in Rapier.
    for k in 0..4 {
        let (a, b) = (m.step(&wiggle(k)).unwrap(), r.step(&wiggle(k)).unwrap());
        assert_eq!(
            (a.done, a.success, a.info.step, a.info.timed_out),
            (b.done, b.success, b.info.step, b.info.timed_out),
            "step {k}"
        );
        assert!(a.info.ik_error < 0.01 && a.info.attached.is_none(), "{:?}", a.info);
    }
    // The attach-on-grasp rule is Rapier's only.
    let mut attach = EnvConfig::default();
    attach.gripper.attach_on_grasp = true;
    let mut m = MujocoEnv::for_task(&task, 1).unwrap().with_renderer(attach, None);
    assert!(matches!(m.reset(&task, 1), Err(EnvError::Unsupported { .. })));
}

#[test]
fn env_same_task_seed_and_actions_give_bit_identical_observations() {
    let files = LiberoFiles::locate().unwrap();
    let task = files.load_task(SuiteId::LiberoGoal, 1).unwrap();
    let other = files.load_task(SuiteId::LiberoSpatial, 0).unwrap();
    let config = EnvConfig { image_size: 24, ..EnvConfig::default() };
    let episode = |env: &mut MujocoEnv, seed: u64| {
        let mut obs = vec![env.reset(&task, seed).unwrap()];
        for k in 0..12 {
            obs.push(env.step(&wiggle(k)).unwrap().obs);
        }
        obs
    };
    let mut env = MujocoEnv::for_task(&other, 0).unwrap().with_renderer(config, renderer());
    let a = episode(&mut env, 3);
    // Another episode in between (another task) leaves nothing behind.
    env.reset(&other, 5).unwrap();
    env.step(&wiggle(0)).unwrap();
    let b = episode(&mut env, 3);
    assert!(a == b, "the same env gives different observations for the same seed and actions");
    let mut fresh = MujocoEnv::for_task(&other, 0).unwrap().with_renderer(config, renderer());
    assert!(a == episode(&mut fresh, 3), "a new env differs");
    assert!(a != episode(&mut fresh, 4), "another seed gives the same episode");
    // In lockstep, each member of a VecEnv gives what it gives alone.
    let mut batch = VecEnv::new(
        (0..2).map(|_| MujocoEnv::for_task(&other, 0).unwrap().with_renderer(config, renderer())).collect(),
    );
    let first = batch.reset(&[task.clone(), task.clone()], &[3, 4]).unwrap();
    assert!(first[0].as_ref().unwrap() == &a[0]);
    for k in 0..12 {
        let results = batch.step(&[wiggle(k), wiggle(k)]).unwrap();
        assert!(results[0].as_ref().unwrap().obs == a[k + 1], "VecEnv member 0 differs at step {k}");
    }
}
