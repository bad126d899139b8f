//! The Rapier world (`sim::physics`) and the floating gripper (`sim::robot`): every task's
//! initial layout settles in place, the gripper grasps and lifts a box, a cylinder and a bowl
//! by friction, pushes a plate, operates a drawer, the microwave door and the stove knob, and
//! the predicates read the physics state (`On`/`In` after placing objects by teleport).

use speci::sim::bddl::PredicateKind;
use speci::sim::env::{Env, EnvConfig, RapierEnv};
use speci::sim::interface::{MAX_DELTA_POS, MAX_DELTA_ROT};
use speci::sim::math::{mat_mul, rotation_exp, rotation_log, transpose};
use speci::sim::physics::{PhysicsConfig, SimWorld};
use speci::sim::predicates::{Pose, Vec3};
use speci::sim::robot::{Gripper, GripperConfig};
use speci::sim::scene::{model_for, Layout, PlacedBody, Scene};
use speci::sim::suites::{LiberoFiles, SuiteId, Task};

fn files() -> LiberoFiles {
    LiberoFiles::locate().unwrap_or_else(|e| panic!("{e}\n(run `make setup`)"))
}

fn task(suite: SuiteId, index: usize) -> Task {
    files().load_task(suite, index).unwrap_or_else(|e| panic!("{suite} {index}: {e}"))
}

/// Pointing straight down, fingers along world y (the home orientation).
fn down(pos: Vec3) -> Pose {
    Pose { pos, rot: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]] }
}

/// A world holding only `bodies` (name, category, pose) of `task`'s workspace, and the gripper.
struct Rig {
    scene: Scene,
    world: SimWorld,
    gripper: Gripper,
}

impl Rig {
    fn new(
        task: &Task,
        bodies: &[(&str, &str, Pose)],
        joints: &[(&str, f64)],
        start: Vec3,
        config: GripperConfig,
    ) -> Rig {
        let mut scene = Scene::for_task(task).unwrap();
        scene.models = bodies.iter().map(|(n, c, _)| (n.to_string(), model_for(c).unwrap())).collect();
        let layout = Layout {
            bodies: bodies
                .iter()
                .map(|(n, _, p)| (n.to_string(), PlacedBody { name: n.to_string(), pose: *p, support: String::new() }))
                .collect(),
            joints: joints.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        };
        let mut world = SimWorld::build(&scene, &layout, PhysicsConfig::default()).unwrap();
        let floor = scene.workspace.offset[2];
        let gripper = Gripper::new(&mut world, down(start), floor, config);
        Rig { scene, world, gripper }
    }

    fn surface(&self) -> f64 {
        self.scene.workspace.offset[2]
    }

    /// Position control toward `target` for `steps` control steps, with gripper `grip` and yaw
    /// rate `yaw` (action units).
    fn drive(&mut self, target: Vec3, grip: f64, yaw: f64, steps: usize) {
        for _ in 0..steps {
            let ee = self.gripper.ee_pose().pos;
            let d = [0, 1, 2].map(|i| ((target[i] - ee[i]) / MAX_DELTA_POS).clamp(-1.0, 1.0));
            self.gripper.control_step(&mut self.world, &[d[0], d[1], d[2], 0.0, 0.0, yaw, grip]);
        }
    }

    /// Turns the hand by the world-frame rotation vector `omega`, closing the loop on the
    /// measured orientation (each action's rotation is relative to the current pose, so what
    /// the torque-limited servoed palm lags behind in one step is asked for again in the next;
    /// at most `MAX_DELTA_ROT` per step), for at most 20 steps.
    fn turn(&mut self, omega: Vec3, grip: f64) {
        let target = mat_mul(&rotation_exp(omega), &self.gripper.ee_pose().rot);
        for _ in 0..20 {
            let error = rotation_log(&mat_mul(&target, &transpose(&self.gripper.ee_pose().rot)));
            if norm(error) < 1e-3 {
                break;
            }
            let a = error.map(|w| w / norm(error).max(MAX_DELTA_ROT));
            self.gripper.control_step(&mut self.world, &[0.0, 0.0, 0.0, a[0], a[1], a[2], grip]);
        }
    }

    fn pos(&self, body: &str) -> Vec3 {
        self.world.body_pose(self.world.base_handle(body).unwrap()).pos
    }

    fn joint(&self, key: &str) -> f64 {
        self.world.joint_position(key).unwrap()
    }

    /// Approach from 10 cm above, descend, close, lift by `lift`, hold 3 s (a carry's length).
    /// Returns the body's rise and its drift relative to the gripper (in the hand's frame: the
    /// servoed palm tilts a little under an off-centre load, which is no slip) during the hold.
    ///
    /// The drift is Rapier's creep, not friction giving way (20 N per pad hold a 1 N can many
    /// times over): the solver's 4 substeps do not converge the closed palm-finger-object loop.
    /// Measured 2026-12-17 over successive 1 s windows with the default servoed palm: the bowl
    /// creeps 1.3-1.8 mm/s, the can 3.4, 3.0, then 0.2 mm/s, the box < 0.1 mm/s (kinematic
    /// palm: bowl 1.2 mm/s, can and box < 0.1). Extra solver iterations on the fingers stop it
    /// (8: bowl 0.3 mm/s) but halve `speci bench sim`'s rate (1 already costs a fifth), so they
    /// are not taken; the bound is on what a 3 s carry may lose.
    fn grasp_and_lift(&mut self, body: &str, at: Vec3, lift: f64) -> (f64, f64) {
        let z0 = self.pos(body)[2];
        self.drive([at[0], at[1], at[2] + 0.10], -1.0, 0.0, 12);
        self.drive(at, -1.0, 0.0, 12);
        self.drive(at, 1.0, 0.0, 10);
        let up = [at[0], at[1], at[2] + lift];
        self.drive(up, 1.0, 0.0, 20);
        let rel = |r: &Rig| {
            let (p, e) = (r.pos(body), r.gripper.ee_pose());
            let d = [0, 1, 2].map(|i| p[i] - e.pos[i]);
            [0, 1, 2].map(|j| (0..3).map(|i| e.rot[i][j] * d[i]).sum::<f64>())
        };
        let before = rel(self);
        self.drive(up, 1.0, 0.0, 60);
        let after = rel(self);
        let drift = (0..3).map(|i| (after[i] - before[i]).powi(2)).sum::<f64>().sqrt();
        (self.pos(body)[2] - z0, drift)
    }
}

fn norm(v: Vec3) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[test]
fn every_task_settles_where_it_was_placed() {
    let mut env = RapierEnv::new(EnvConfig::default(), None);
    let mut worst = (0.0, String::new());
    for suite in SuiteId::ALL {
        for t in files().load_suite(suite).unwrap() {
            env.reset(&t, 0).unwrap();
            let before = env.episode().unwrap().world.layout();
            for _ in 0..20 {
                env.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]).unwrap();
            }
            let after = env.episode().unwrap().world.layout();
            let mut task_worst = (0.0, String::new());
            for (name, b) in &before.bodies {
                let d = norm(sub(after.bodies[name].pose.pos, b.pose.pos));
                if d > task_worst.0 {
                    task_worst = (d, name.clone());
                }
            }
            for (key, q) in &before.joints {
                let d = (after.joints[key] - q).abs();
                assert!(d < 0.005, "{suite} {}: joint {key} moved {d:.4} while settling", t.index);
            }
            println!("settle {suite} {:>2}: largest drift {:.2} mm ({})", t.index, task_worst.0 * 1e3, task_worst.1);
            assert!(
                task_worst.0 < 0.01,
                "{suite} {}: {} moved {:.1} mm in 1 s of no-op",
                t.index,
                task_worst.1,
                task_worst.0 * 1e3
            );
            // The init predicates still hold on the settled physics state.
            let state = env.world_state().unwrap();
            for atom in &t.init {
                assert!(state.holds(atom).unwrap(), "{suite} {}: init {atom} fails after settling", t.index);
            }
            if task_worst.0 > worst.0 {
                worst = (task_worst.0, format!("{suite} {} {}", t.index, task_worst.1));
            }
        }
    }
    println!("largest drift over the 40 tasks: {:.2} mm ({})", worst.0 * 1e3, worst.1);
}

/// The gripper grasps `category` at TCP height `grip_z` above the table, offset `dy` in y
/// from the body's origin, and lifts it 15 cm; it must rise with the gripper and not slip.
fn check_grasp(category: &str, dy: f64, grip_z: f64, attach: bool) -> (f64, f64) {
    let t = task(SuiteId::LiberoGoal, 0);
    let surface = Scene::for_task(&t).unwrap().workspace.offset[2];
    let at = [0.0, 0.0, surface];
    let config = GripperConfig { attach_on_grasp: attach, ..GripperConfig::default() };
    let mut rig = Rig::new(&t, &[("thing_1", category, Pose::at(at))], &[], [0.0, dy, surface + 0.25], config);
    let (rise, drift) = rig.grasp_and_lift("thing_1", [0.0, dy, rig.surface() + grip_z], 0.15);
    println!("grasp {category}: rise {:.1} mm, slip while holding {:.2} mm", rise * 1e3, drift * 1e3);
    (rise, drift)
}

#[test]
fn grasps_a_box_by_friction() {
    let (rise, drift) = check_grasp("bbq_sauce", 0.0, 0.05, false);
    assert!(rise > 0.13 && drift < 0.01, "rise {rise}, drift {drift}");
}

#[test]
fn grasps_a_cylinder_by_friction() {
    let (rise, drift) = check_grasp("alphabet_soup", 0.0, 0.035, false);
    assert!(rise > 0.13 && drift < 0.01, "rise {rise}, drift {drift}");
}

#[test]
fn grasps_a_bowl_by_its_rim_by_friction() {
    // The +y stave of the octagonal wall: apothem 0.0535 cos(pi/8) less half the 6 mm wall.
    let stave = 0.0535 * (std::f64::consts::PI / 8.0).cos() - 0.003;
    let (rise, drift) = check_grasp("akita_black_bowl", stave, 0.034, false);
    assert!(rise > 0.13 && drift < 0.01, "rise {rise}, drift {drift}");
}

#[test]
fn pushes_a_plate_flat_along_the_table() {
    // The plate stand-in is a solid 13.8 cm disc: wider than the 8 cm stroke and with no rim
    // to pinch, so LIBERO's plate task (libero_goal 5) pushes it.
    let t = task(SuiteId::LiberoGoal, 5);
    let surface = Scene::for_task(&t).unwrap().workspace.offset[2];
    let mut rig = Rig::new(
        &t,
        &[("plate_1", "plate", Pose::at([0.0, 0.0, surface]))],
        &[],
        [-0.12, 0.0, surface + 0.1],
        GripperConfig::default(),
    );
    rig.drive([-0.12, 0.0, surface + 0.02], 1.0, 0.0, 15);
    rig.drive([0.05, 0.0, surface + 0.02], 1.0, 0.0, 25);
    let p = rig.pos("plate_1");
    let pose = rig.world.body_pose(rig.world.base_handle("plate_1").unwrap());
    println!("plate pushed to x = {:.3}, tilt z-axis z = {:.4}", p[0], pose.rot[2][2]);
    assert!(p[0] > 0.05 && p[1].abs() < 0.02, "plate at {p:?}");
    assert!(pose.rot[2][2] > 0.999 && (p[2] - surface).abs() < 0.002, "plate not flat: {pose:?}");
}

#[test]
fn drawer_opens_and_closes_by_its_handle() {
    let t = task(SuiteId::LiberoGoal, 0);
    let surface = Scene::for_task(&t).unwrap().workspace.offset[2];
    let cab = "wooden_cabinet_1";
    let key = "wooden_cabinet_1/middle_level";
    let mut rig = Rig::new(
        &t,
        &[(cab, "wooden_cabinet", Pose::at([0.0, 0.0, surface]))],
        &[("wooden_cabinet_1/top_level", 0.0025), (key, 0.0025), ("wooden_cabinet_1/bottom_level", 0.0025)],
        [0.0, -0.2, surface + 0.3],
        GripperConfig::default(),
    );
    assert!((rig.joint(key) - 0.0025).abs() < 1e-4);
    // The handle: 8 cm wide, 1.6 cm deep, 1.2 cm tall at y = -0.085, z = 0.1169, 3 mm in
    // front of the drawer's face. The hand turns horizontal (approach +y, fingers vertical)
    // and pinches it top and bottom, so opening the fingers does not push the drawer back.
    let handle = [0.0033, -0.085, surface + 0.1169];
    let state = |r: &Rig| r.world.world_state(&r.scene);
    let goal_open = speci::sim::bddl::Atom {
        kind: PredicateKind::Open,
        args: vec!["wooden_cabinet_1_middle_region".into()],
        pos: Default::default(),
    };
    let goal_close = speci::sim::bddl::Atom {
        kind: PredicateKind::Close,
        args: vec!["wooden_cabinet_1_middle_region".into()],
        pos: Default::default(),
    };
    assert!(state(&rig).holds(&goal_close).unwrap());
    let front = [handle[0], handle[1] - 0.08, handle[2]];
    // Turned far enough out that the 18 cm palm, along world y while pointing down, clears
    // the cabinet (a force-limited palm would stall on it).
    let turn_at = [handle[0], handle[1] - 0.18, handle[2]];
    rig.drive(turn_at, -1.0, 0.0, 12);
    rig.turn([std::f64::consts::FRAC_PI_2, 0.0, 0.0], -1.0);
    let ee = rig.gripper.ee_pose();
    assert!(ee.axis(2)[1] > 0.999 && ee.axis(1)[2].abs() > 0.999, "hand not horizontal: {ee:?}");
    rig.drive(front, -1.0, 0.0, 6);
    rig.drive(handle, -1.0, 0.0, 10);
    rig.drive(handle, 1.0, 0.0, 10);
    let out = [handle[0], handle[1] - 0.155, handle[2]];
    rig.drive(out, 1.0, 0.0, 25);
    let opened = rig.joint(key);
    rig.drive(out, -1.0, 0.0, 10);
    let after_release = rig.joint(key);
    println!("drawer pulled to q = {opened:.4}, {after_release:.4} after release");
    assert!(state(&rig).holds(&goal_open).unwrap(), "q = {after_release}");
    assert!((after_release - opened).abs() < 0.002, "the drawer moved on release: {opened} -> {after_release}");
    for other in ["wooden_cabinet_1/top_level", "wooden_cabinet_1/bottom_level"] {
        assert!(rig.joint(other) > 0.0, "{other} moved: {}", rig.joint(other));
    }
    // Back off, close the fingers and push the handle home with the fingertips (6 mm past
    // the TCP), to 5 mm past the closed position (the joint's stop is at +0.01).
    rig.drive([out[0], out[1] - 0.03, out[2]], -1.0, 0.0, 5);
    rig.drive([out[0], out[1] - 0.03, out[2]], 1.0, 0.0, 8);
    rig.drive([handle[0], handle[1] - 0.008 - 0.006 + 0.005, handle[2]], 1.0, 0.0, 25);
    println!("drawer pushed back to q = {:.4}", rig.joint(key));
    assert!(state(&rig).holds(&goal_close).unwrap(), "q = {}", rig.joint(key));
}

#[test]
fn microwave_door_opens_and_closes() {
    let t = task(SuiteId::Libero10, 9);
    let surface = Scene::for_task(&t).unwrap().workspace.offset[2];
    let mw = "microwave_1";
    let key = "microwave_1/microjoint";
    let mut rig = Rig::new(
        &t,
        &[(mw, "microwave", Pose::at([0.0, 0.0, surface]))],
        &[(key, -0.0025)],
        [0.2, -0.3, surface + 0.3],
        GripperConfig::default(),
    );
    let open = speci::sim::bddl::Atom { kind: PredicateKind::Open, args: vec![mw.into()], pos: Default::default() };
    let close = speci::sim::bddl::Atom { kind: PredicateKind::Close, args: vec![mw.into()], pos: Default::default() };
    assert!(rig.world.world_state(&rig.scene).holds(&close).unwrap());
    // Hook the closed fingers behind the handle's free edge (x = 0.158, y = -0.121) and swing
    // it about the hinge (x = -0.1725, y = -0.088) toward negative angles.
    let hinge: [f64; 2] = [-0.1725, -0.088];
    let grip = [0.15, -0.121];
    let r = ((grip[0] - hinge[0]).powi(2) + (grip[1] - hinge[1]).powi(2)).sqrt();
    let a0 = (grip[1] - hinge[1]).atan2(grip[0] - hinge[0]);
    let z = surface + 0.094;
    rig.drive([grip[0] + 0.03, grip[1] - 0.03, z + 0.1], 1.0, 0.0, 12);
    rig.drive([grip[0] + 0.03, grip[1] - 0.03, z], 1.0, 0.0, 10);
    // Pull along the arc, a little outside the handle's radius so the fingers stay behind it.
    for k in 1..=30 {
        let a = a0 - 1.6 * k as f64 / 30.0;
        let rr = r + 0.02;
        let target = [hinge[0] + rr * a.cos(), hinge[1] + rr * a.sin(), z];
        rig.drive(target, 1.0, 0.0, 1);
    }
    rig.drive(rig.gripper.ee_pose().pos, 1.0, 0.0, 5);
    let opened = rig.joint(key);
    println!("microwave door pulled to q = {opened:.3}");
    assert!(rig.world.world_state(&rig.scene).holds(&open).unwrap(), "q = {opened}");
    // Back off, come down on the door's outer side and sweep it shut along its arc; the
    // closed fingers (1.2 cm either side of the TCP) end on the closed door's face (y = -0.112).
    let p = rig.gripper.ee_pose().pos;
    rig.drive([p[0], p[1], z + 0.15], 1.0, 0.0, 6);
    let outer =
        |a: f64, rr: f64| [hinge[0] + rr * a.cos() + 0.04 * a.sin(), hinge[1] + rr * a.sin() - 0.04 * a.cos(), z];
    let start = outer(a0 + opened - 0.1, r - 0.03);
    rig.drive([start[0], start[1], z + 0.15], 1.0, 0.0, 10);
    rig.drive(start, 1.0, 0.0, 8);
    for k in 0..=20 {
        let a = a0 + opened * (1.0 - k as f64 / 20.0);
        rig.drive(outer(a, r - 0.03), 1.0, 0.0, 2);
    }
    rig.drive([0.1, -0.112 - 0.012, z], 1.0, 0.0, 10);
    let closed = rig.joint(key);
    println!("microwave door pushed back to q = {closed:.4}");
    assert!(rig.world.world_state(&rig.scene).holds(&close).unwrap(), "q = {closed}");
}

#[test]
fn stove_knob_turns_on_by_twisting_its_grip() {
    let t = task(SuiteId::LiberoGoal, 7);
    let surface = Scene::for_task(&t).unwrap().workspace.offset[2];
    let key = "flat_stove_1/button";
    let mut rig = Rig::new(
        &t,
        &[("flat_stove_1", "flat_stove", Pose::at([0.0, 0.0, surface]))],
        &[(key, -0.0025)],
        [0.0, 0.0, surface + 0.2],
        GripperConfig::default(),
    );
    let on = speci::sim::bddl::Atom {
        kind: PredicateKind::TurnOn,
        args: vec!["flat_stove_1".into()],
        pos: Default::default(),
    };
    let off = speci::sim::bddl::Atom {
        kind: PredicateKind::TurnOff,
        args: vec!["flat_stove_1".into()],
        pos: Default::default(),
    };
    assert!(rig.world.world_state(&rig.scene).holds(&off).unwrap());
    // The grip bar (1.2 cm x 6 cm x 1.6 cm) runs along y; turn the hand 90 degrees so the
    // fingers close across it, pinch, and twist by +1 rad (positive = on).
    let grip_z = surface + 0.038 - 0.004;
    rig.drive([0.0, 0.0, grip_z + 0.08], -1.0, 0.0, 8);
    for _ in 0..4 {
        let p = rig.gripper.ee_pose().pos;
        rig.gripper.control_step(
            &mut rig.world,
            &[
                0.0,
                0.0,
                ((grip_z + 0.08 - p[2]) / MAX_DELTA_POS).clamp(-1.0, 1.0),
                0.0,
                0.0,
                std::f64::consts::FRAC_PI_2 / 4.0 / 0.5,
                -1.0,
            ],
        );
    }
    rig.drive([0.0, 0.0, grip_z], -1.0, 0.0, 10);
    rig.drive([0.0, 0.0, grip_z], 1.0, 0.0, 10);
    for _ in 0..4 {
        rig.drive([0.0, 0.0, grip_z], 1.0, 0.5, 1);
    }
    rig.drive([0.0, 0.0, grip_z], -1.0, 0.0, 8);
    let q = rig.joint(key);
    println!("stove knob turned to q = {q:.3}");
    assert!(rig.world.world_state(&rig.scene).holds(&on).unwrap(), "q = {q}");
}

#[test]
fn predicates_read_the_physics_state_after_teleports() {
    // libero_object 0: soup In the basket; libero_goal 8: bowl On the plate.
    let mut env = RapierEnv::new(EnvConfig::default(), None);
    let t = task(SuiteId::LiberoObject, 0);
    env.reset(&t, 3).unwrap();
    assert!(!env.success().unwrap());
    let basket = env.world_state().unwrap().bodies["basket_1"].pose;
    let inside = Pose { pos: [basket.pos[0], basket.pos[1], basket.pos[2] + 0.02], rot: basket.rot };
    assert!(env.teleport("alphabet_soup_1", inside).unwrap());
    for _ in 0..10 {
        env.step(&[0.0; 6].iter().copied().chain([-1.0]).collect::<Vec<_>>()).unwrap();
    }
    assert!(env.success().unwrap(), "soup teleported into the basket is In its contain_region");

    let t = task(SuiteId::LiberoGoal, 8);
    env.reset(&t, 3).unwrap();
    assert!(!env.success().unwrap());
    let plate = env.world_state().unwrap().bodies["plate_1"].pose;
    let above = Pose::at([plate.pos[0], plate.pos[1], plate.pos[2] + 0.019 + 0.005]);
    env.teleport("akita_black_bowl_1", above).unwrap();
    let mut result = None;
    for _ in 0..10 {
        result = Some(env.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]).unwrap());
    }
    let result = result.unwrap();
    assert!(result.success && result.done, "bowl dropped on the plate is On it");
    let state = env.world_state().unwrap();
    assert!(state.in_contact("akita_black_bowl_1", "plate_1"));
    assert!(!state.in_contact("akita_black_bowl_1", "main_table") || state.in_contact("akita_black_bowl_1", "plate_1"));
}

#[test]
fn attach_on_grasp_holds_what_friction_holds() {
    let (rise, drift) = check_grasp("alphabet_soup", 0.0, 0.035, true);
    assert!(rise > 0.13 && drift < 0.002, "rise {rise}, drift {drift}");
}
