//! Rapier against MuJoCo (issue 3 items 9-10): the same scene, layout and scripted actions run
//! through the default Rapier physics (`physics.rs`, `robot.rs`) and the MuJoCo backend, and
//! the outcomes compared with stated tolerances:
//!
//! - a box dropped from 10 cm: rest heights (each near the analytic table height);
//! - an open-loop action sequence in free space: end-effector poses (both palms are the same
//!   force-limited servo);
//! - a drawer pushed shut by the fingertips: both stop at the joint's upper limit (Rapier's
//!   kinematic palm, the default until 2026-12-17, does not: it drags the drawer back out);
//! - a scripted grasp of a box: both lift it;
//! - the scripted expert (`sim::expert`, through the `Env` of each backend) on a sample of
//!   tasks at seed 0 (`EXPERT_SAMPLE`): both reach the goal.
//!
//! Needs both backends (feature `mujoco`, on in `make test`).
//!
//! Measured 2026-12-14 with Rapier's kinematic palm, then the default, against the physics
//! branch's working tree of 05:15 UTC: drop 0.89989 m (MuJoCo) vs 0.90000 m (Rapier), 0.11 mm
//! apart; free-space TCP difference at most 1.28 mm and 0.0071 rad over 40 steps; grasp lift
//! 0.1996 vs 0.1998 m; drawer pushed to its stop 0.0139 vs 0.0117 (limit 0.01), but once the
//! fingertips withdrew, Rapier's drawer followed them out to q = -0.026 (MuJoCo's stayed at
//! 0.0100). 2026-12-17, with today's default servoed palm and 4 extra solver iterations on the
//! drawer's island: free-space TCP difference 5.04 mm and 0.0015 rad; the drawer released at
//! 0.00982 (aim at the stop) and 0.00988 (3 cm past it).
#![cfg(feature = "mujoco")]

use speci::sim::bddl::Problem;
use speci::sim::interface::{home_ee_pose, CONTROL_HZ, MAX_DELTA_POS, MAX_DELTA_ROT};
use speci::sim::mujoco_backend::{axis_angle_of, MujocoEnv};
use speci::sim::physics::{PhysicsConfig, SimWorld};
use speci::sim::predicates::{Mat3, Pose, Vec3, WorldState};
use speci::sim::robot::{Gripper, GripperConfig};
use speci::sim::scene::{compose, Layout, Scene};
use speci::sim::suites::{SuiteId, Task};
use std::path::PathBuf;

/// What a scripted controller needs from a backend.
trait Backend {
    fn ee(&self) -> Pose;
    fn act(&mut self, action: &[f64; 7]);
    fn state(&self) -> WorldState;
}

impl Backend for MujocoEnv {
    fn ee(&self) -> Pose {
        self.world().ee_pose()
    }
    fn act(&mut self, action: &[f64; 7]) {
        self.world_mut().step(action).unwrap();
    }
    fn state(&self) -> WorldState {
        self.world().world_state()
    }
}

struct Rapier {
    scene: Scene,
    world: SimWorld,
    gripper: Gripper,
}

impl Rapier {
    fn new(scene: &Scene, layout: &Layout) -> Self {
        Self::with(scene, layout, PhysicsConfig::default(), GripperConfig::default())
    }

    fn with(scene: &Scene, layout: &Layout, physics: PhysicsConfig, gripper: GripperConfig) -> Self {
        let mut world = SimWorld::build(scene, layout, physics).unwrap();
        let gripper = Gripper::new(&mut world, home_ee_pose(&scene.workspace), scene.workspace.offset[2], gripper);
        Rapier { scene: scene.clone(), world, gripper }
    }
}

impl Backend for Rapier {
    fn ee(&self) -> Pose {
        self.gripper.ee_pose()
    }
    fn act(&mut self, action: &[f64; 7]) {
        self.gripper.control_step(&mut self.world, action);
    }
    fn state(&self) -> WorldState {
        self.world.world_state(&self.scene)
    }
}

fn custom_task(regions: &str, fixtures: &str, objects: &str, init: &str, goal: &str) -> Task {
    let text = format!(
        "(define (problem LIBERO_Tabletop_Manipulation) (:domain robosuite) (:language test)
          (:regions {regions}) (:fixtures main_table - table {fixtures}) (:objects {objects})
          (:init {init}) (:goal (And {goal})))"
    );
    let problem = Problem::parse(&text, "test.bddl").unwrap();
    Task::from_problem(SuiteId::LiberoGoal, 0, "test", problem, PathBuf::from("test.bddl")).unwrap()
}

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

fn dist(a: Vec3, b: Vec3) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

fn transpose(m: &Mat3) -> Mat3 {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| m[j][i]))
}

/// Angle (rad) between two rotations.
fn angle_between(a: &Mat3, b: &Mat3) -> f64 {
    let v = axis_angle_of(&mat_mul(a, &transpose(b)));
    dist(v, [0.0; 3])
}

/// Move the TCP towards `target` and its rotation towards `rot`, gripper command `grip`.
fn drive(b: &mut dyn Backend, target: Vec3, rot: &Mat3, grip: f64, steps: usize) {
    for _ in 0..steps {
        let ee = b.ee();
        let mut a = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, grip];
        for i in 0..3 {
            a[i] = ((target[i] - ee.pos[i]) / MAX_DELTA_POS).clamp(-1.0, 1.0);
        }
        let v = axis_angle_of(&mat_mul(rot, &transpose(&ee.rot)));
        for i in 0..3 {
            a[3 + i] = (v[i] / MAX_DELTA_ROT).clamp(-1.0, 1.0);
        }
        b.act(&a);
    }
}

/// Rest height of the carton dropped from 10 cm, after 1.5 s.
fn drop_rest(b: &mut dyn Backend) -> f64 {
    for _ in 0..(1.5 * CONTROL_HZ) as usize {
        b.act(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]);
    }
    b.state().bodies["milk_1"].pose.pos[2]
}

#[test]
fn dropped_box_rests_at_the_same_height() {
    let (scene, mut layout) = milk_scene();
    let table = scene.workspace.offset[2];
    layout.bodies.get_mut("milk_1").unwrap().pose.pos[2] += 0.10;
    let zm = drop_rest(&mut MujocoEnv::new(&scene, &layout).unwrap());
    let zr = drop_rest(&mut Rapier::new(&scene, &layout));
    println!("drop: MuJoCo {zm:.5}, Rapier {zr:.5}, table {table} (difference {:.2} mm)", (zm - zr).abs() * 1e3);
    // Each backend rests within 1 mm of the table (MuJoCo's soft-contact sinking is
    // 0.2-0.4 mm, Rapier's contact skin is below a millimetre), so they agree within 2 mm.
    assert!((zm - table).abs() < 0.001 && (zr - table).abs() < 0.001, "MuJoCo {zm}, Rapier {zr}");
    assert!((zm - zr).abs() < 0.002);
}

#[test]
fn free_space_actions_move_both_grippers_alike() {
    let (scene, layout) = milk_scene();
    let mut m = MujocoEnv::new(&scene, &layout).unwrap();
    let mut r = Rapier::new(&scene, &layout);
    let mut worst = (0.0_f64, 0.0_f64);
    for k in 0..40 {
        let t = k as f64 * 0.25;
        let a = [
            0.6 * t.sin(),
            0.5 * t.cos(),
            0.3 * (0.5 * t).sin(),
            0.2 * t.cos(),
            -0.15 * t.sin(),
            0.3 * (0.7 * t).sin(),
            -1.0,
        ];
        m.act(&a);
        r.act(&a);
        let (em, er) = (m.ee(), r.ee());
        worst = (worst.0.max(dist(em.pos, er.pos)), worst.1.max(angle_between(&em.rot, &er.rot)));
    }
    println!("free space: largest TCP difference {:.2} mm, {:.4} rad over 40 steps", worst.0 * 1e3, worst.1);
    // Each palm trails its reference by its servo's tracking error (a few mm at 1 m/s): the
    // same PD gains and limits, but Rapier applies them as forces between solver steps and
    // MuJoCo as an actuator inside its integrator (measured 2026-12-17: 5.04 mm, 0.0015 rad;
    // with Rapier's exact kinematic palm 1.28 mm, 0.0071 rad). While tracking, goals are
    // relative to the reference, so the lag does not accumulate.
    assert!(worst.0 < 0.01 && worst.1 < 0.05, "{worst:?}");
}

/// Pushes the top drawer shut with the closed fingertips, aiming the TCP `overdrive` past the
/// closed front (the pads reach 6 mm past the TCP), then withdraws 5 cm; the drawer's joint
/// value after the push and after the withdrawal.
fn push_drawer(b: &mut dyn Backend, scene: &Scene, layout: &Layout, overdrive: f64) -> (f64, f64) {
    let key = "wooden_cabinet_1/top_level";
    let q0 = layout.joints[key];
    let upper = scene.models["wooden_cabinet_1"].joints().next().unwrap().range[1];
    let cabinet = layout.bodies["wooden_cabinet_1"].pose;
    let at = |local: Vec3| compose(&cabinet, &Pose::at(local)).pos;
    let home = home_ee_pose(&scene.workspace);
    let (s, c) = std::f64::consts::FRAC_PI_2.sin_cos();
    let poke = mat_mul(&[[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]], &home.rot);
    let approach = at([0.0033, -0.093 + q0 - 0.08, 0.166]);
    drive(b, [approach[0], approach[1], approach[2] + 0.2], &home.rot, 1.0, 30);
    drive(b, [approach[0], approach[1], approach[2] + 0.2], &poke, 1.0, 20);
    drive(b, approach, &poke, 1.0, 30);
    drive(b, at([0.0033, -0.0762 + upper + overdrive, 0.166]), &poke, 1.0, 40);
    let pushed = b.state().joints[key];
    drive(b, at([0.0033, -0.0762 + upper - 0.05, 0.166]), &poke, 1.0, 20);
    (pushed, b.state().joints[key])
}

/// Aiming exactly at the closed position and 3 cm past it (a policy overshooting), MuJoCo's
/// and `rapier`'s released drawers must both rest within 0.5 mm of the stop.
fn drawer_rests_at_the_stop(rapier: impl Fn(&Scene, &Layout) -> Rapier) {
    let (scene, layout) = cabinet_scene();
    let upper = scene.models["wooden_cabinet_1"].joints().next().unwrap().range[1];
    for overdrive in [0.0, 0.03] {
        let (pm, qm) = push_drawer(&mut MujocoEnv::new(&scene, &layout).unwrap(), &scene, &layout, overdrive);
        let (pr, qr) = push_drawer(&mut rapier(&scene, &layout), &scene, &layout, overdrive);
        println!("drawer (aim {overdrive} m past the stop): pushed MuJoCo {pm:.5}, Rapier {pr:.5}; released MuJoCo {qm:.5}, Rapier {qr:.5}; limit {upper}");
        assert!(
            (qm - upper).abs() < 0.0005 && (qr - upper).abs() < 0.0005,
            "overdrive {overdrive}: MuJoCo {qm}, Rapier {qr}"
        );
    }
}

/// The default Rapier configuration, the same physics on both sides: Rapier's servoed palm is
/// the MuJoCo backend's force- and torque-limited servo, and 4 extra solver iterations on the
/// drawer's island let the contact and the stop converge (measured 2026-12-17: released at
/// 0.00982 and 0.00988; with Rapier's plain 4 iterations 0.00916, the drawer leaving the stop
/// with its chatter's velocity).
#[test]
fn pushed_drawer_stops_at_the_limit_in_both() {
    drawer_rests_at_the_stop(Rapier::new);
}

#[test]
fn scripted_grasp_lifts_the_box_in_both() {
    let (scene, layout) = milk_scene();
    let home = home_ee_pose(&scene.workspace);
    let milk = layout.bodies["milk_1"].pose.pos;
    let grip = [milk[0], milk[1], milk[2] + 0.091];
    let lift = |b: &mut dyn Backend| {
        drive(b, [grip[0], grip[1], grip[2] + 0.12], &home.rot, -1.0, 30);
        drive(b, grip, &home.rot, -1.0, 30);
        drive(b, grip, &home.rot, 1.0, 15);
        drive(b, [grip[0], grip[1], grip[2] + 0.2], &home.rot, 1.0, 40);
        b.state().bodies["milk_1"].pose.pos[2] - milk[2]
    };
    let hm = lift(&mut MujocoEnv::new(&scene, &layout).unwrap());
    let hr = lift(&mut Rapier::new(&scene, &layout));
    println!("grasp: lifted MuJoCo {hm:.4} m, Rapier {hr:.4} m");
    assert!(hm > 0.18 && hr > 0.18 && (hm - hr).abs() < 0.02, "MuJoCo {hm}, Rapier {hr}");
}

/// Nine tasks from the four suites, each with a Rapier expert at >= 98% over 50 seeds
/// (reports/experts), covering the skills between them: pick and place into the basket
/// (object 0, 5), on the stove (goal 1) and onto a plate (spatial 0), a plate push (goal 5), a
/// knob turn (goal 7; libero_10 2, which then puts the moka pot on the stove), a mug by its
/// handle (libero_10 6) and a bowl into an open bottom drawer that is then pushed shut with
/// the fingertips (libero_10 3).
const EXPERT_SAMPLE: [(SuiteId, usize); 9] = [
    (SuiteId::LiberoObject, 0),
    (SuiteId::LiberoObject, 5),
    (SuiteId::LiberoGoal, 1),
    (SuiteId::LiberoGoal, 5),
    (SuiteId::LiberoGoal, 7),
    (SuiteId::LiberoSpatial, 0),
    (SuiteId::Libero10, 2),
    (SuiteId::Libero10, 6),
    (SuiteId::Libero10, 3),
];

#[test]
fn scripted_expert_succeeds_in_both_backends() {
    use speci::sim::env::{Env, EnvConfig, RapierEnv};
    use speci::sim::expert::{run_episode, ExpertConfig};
    let files = speci::sim::suites::LiberoFiles::locate().unwrap();
    let mut failures = vec![];
    for (suite, index) in EXPERT_SAMPLE {
        let task = files.load_task(suite, index).unwrap();
        let mut rapier = RapierEnv::new(EnvConfig::default(), None);
        let mut mujoco = MujocoEnv::for_task(&task, 0).unwrap();
        let envs: [(&str, &mut dyn Env); 2] = [("Rapier", &mut rapier), ("MuJoCo", &mut mujoco)];
        for (backend, env) in envs {
            let demo = run_episode(env, &task, 0, ExpertConfig::default(), |_, _, _| {}).unwrap();
            println!(
                "{suite} {index} {backend}: success {} in {} steps {}",
                demo.success,
                demo.steps,
                demo.failure.as_deref().unwrap_or("")
            );
            if !demo.success {
                failures.push(format!("{suite} {index} {backend}: {:?}", demo.failure));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
