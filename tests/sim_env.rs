//! The environment API (`sim::env`) and the arm model (`sim::arm`): bad actions are errors,
//! the same seed and actions give bit-identical observations, `VecEnv` equals stepping each
//! environment alone, `done` comes at `max_steps`, the observation fields mean what LIBERO's
//! do, and the Panda IK reproduces its own forward kinematics. Ends with a throughput print.

use speci::sim::arm::{base_pose, forward, tcp_in_world, PandaIk, INIT_QPOS, JOINT_LIMITS};
use speci::sim::env::{agentview_camera, Env, EnvConfig, EnvError, RapierEnv, VecEnv};
use speci::sim::interface::{home_ee_pose, CameraSpec, FrameRenderer, Image};
use speci::sim::scene::VisualPrim;
use speci::sim::suites::{LiberoFiles, ProblemClass, SuiteId, Task};
use std::time::Instant;

fn task(suite: SuiteId, index: usize) -> Task {
    let files = LiberoFiles::locate().unwrap_or_else(|e| panic!("{e}\n(run `make setup`)"));
    files.load_task(suite, index).unwrap()
}

/// A stand-in renderer until `sim::render` lands: paints each primitive's centre, projected
/// through the pinhole camera, in its colour.
struct DotRenderer;

impl FrameRenderer for DotRenderer {
    fn render(&mut self, prims: &[VisualPrim], camera: &CameraSpec) -> Image {
        let mut image = Image::new(camera.height, camera.width);
        let f = camera.height as f64 / 2.0 / (camera.fovy_deg.to_radians() / 2.0).tan();
        for p in prims {
            let c = camera.pose.to_local(p.pose.pos);
            if c[2] >= -1e-6 {
                continue; // behind the camera (it looks along -z)
            }
            let u = (camera.width as f64 / 2.0 + f * c[0] / -c[2]).floor();
            let v = (camera.height as f64 / 2.0 - f * c[1] / -c[2]).floor();
            if u >= 0.0 && v >= 0.0 && (u as usize) < camera.width && (v as usize) < camera.height {
                let i = 3 * (v as usize * camera.width + u as usize);
                image.rgb[i..i + 3].copy_from_slice(&p.colour);
            }
        }
        image
    }
}

/// A fixed pseudo-random action sequence (SplitMix64), gripper toggling every 10 steps.
fn actions(n: usize, seed: u64) -> Vec<[f64; 7]> {
    let mut rng = speci::util::rng::SplitMix64::new(seed);
    let mut next = move || rng.next_f64() * 2.0 - 1.0;
    (0..n)
        .map(|k| {
            let mut a = [0.0; 7];
            for x in a.iter_mut().take(6) {
                *x = next();
            }
            a[2] = a[2].min(0.3) - 0.2; // drift down toward the objects
            a[6] = if (k / 10) % 2 == 0 { -1.0 } else { 1.0 };
            a
        })
        .collect()
}

#[test]
fn bad_actions_are_errors() {
    let mut env = RapierEnv::new(EnvConfig::default(), None);
    assert_eq!(env.step(&[0.0; 7]).unwrap_err(), EnvError::NotReset);
    env.reset(&task(SuiteId::LiberoGoal, 0), 0).unwrap();
    let e = env.step(&[0.0; 6]).unwrap_err();
    assert_eq!(e, EnvError::ActionLength { got: 6 });
    assert!(e.to_string().contains("expected 7"), "{e}");
    let e = env.step(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 1.0]).unwrap_err();
    assert!(matches!(e, EnvError::ActionNotFinite { index: 2, .. }), "{e}");
    let e = env.step(&[0.0, 0.0, 0.0, 0.0, 0.0, f64::INFINITY, 1.0]).unwrap_err();
    assert!(e.to_string().contains("action[5] is inf"), "{e}");
    // Out-of-range entries are clipped, like robosuite's controller input.
    let big = env.step(&[100.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]).unwrap();
    let home = home_ee_pose(&env.episode().unwrap().scene.workspace);
    // One full step (5 cm), not 100; the servoed palm trails its reference by its tracking
    // error (1.1 mm after this step, measured 2026-12-17; exact with the kinematic palm).
    assert!((big.obs.ee_states[0] - home.pos[0] - 0.05).abs() < 0.002, "{:?}", big.obs.ee_states);
}

#[test]
fn same_seed_and_actions_give_identical_observations() {
    let t = task(SuiteId::LiberoSpatial, 0);
    let config = EnvConfig { image_size: 32, ..EnvConfig::default() };
    let run = |seed: u64| {
        let mut env = RapierEnv::new(config, Some(Box::new(DotRenderer)));
        let mut obs = vec![env.reset(&t, seed).unwrap()];
        for a in actions(40, 7) {
            obs.push(env.step(&a).unwrap().obs);
        }
        (obs, env.world_state().unwrap())
    };
    let (a, wa) = run(5);
    let (b, wb) = run(5);
    assert_eq!(a, b, "observations differ between identical runs");
    assert_eq!(wa, wb);
    assert!(a[0].agentview_rgb.rgb.iter().any(|&x| x != 0), "the agent view shows something");
    let (c, _) = run(6);
    assert_ne!(a[0].agentview_rgb, c[0].agentview_rgb, "another seed, another layout");
}

#[test]
fn vec_env_matches_stepping_alone() {
    let tasks = [task(SuiteId::LiberoObject, 0), task(SuiteId::LiberoGoal, 7), task(SuiteId::Libero10, 3)];
    let seeds = [1, 2, 3];
    let make = || RapierEnv::new(EnvConfig::default(), None);
    let mut batch = VecEnv::new(tasks.iter().map(|_| make()).collect());
    let first = batch.reset(&tasks, &seeds).unwrap();
    let script: Vec<Vec<[f64; 7]>> = (0..3).map(|i| actions(15, i)).collect();
    let mut batched = vec![];
    for k in 0..15 {
        let step: Vec<[f64; 7]> = script.iter().map(|s| s[k]).collect();
        batched.push(batch.step(&step).unwrap().into_iter().map(|r| r.unwrap()).collect::<Vec<_>>());
    }
    for i in 0..3 {
        let mut env = make();
        assert_eq!(env.reset(&tasks[i], seeds[i]).unwrap(), *first[i].as_ref().unwrap());
        for k in 0..15 {
            assert_eq!(env.step(&script[i][k]).unwrap(), batched[k][i], "env {i} step {k}");
        }
    }
    let e = batch.step(&[[0.0; 7]]).unwrap_err();
    assert!(e.to_string().contains("actions has 1 entries for 3 environments"), "{e}");
}

#[test]
fn done_comes_at_max_steps_or_success() {
    let mut env = RapierEnv::new(EnvConfig { max_steps: 3, ..EnvConfig::default() }, None);
    env.reset(&task(SuiteId::LiberoGoal, 1), 0).unwrap();
    let noop = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];
    for k in 1..=3 {
        let r = env.step(&noop).unwrap();
        assert_eq!(r.info.step, k);
        assert!(!r.success);
        assert_eq!(r.done, k == 3);
        assert_eq!(r.info.timed_out, k == 3);
    }
}

#[test]
fn observation_fields_follow_libero() {
    let t = task(SuiteId::LiberoGoal, 0);
    let mut env = RapierEnv::new(EnvConfig::default(), None);
    let obs = env.reset(&t, 0).unwrap();
    let home = home_ee_pose(&env.episode().unwrap().scene.workspace);
    assert_eq!(&obs.ee_states[..3], &home.pos[..]);
    // Pointing down: a half turn about x, axis-angle (pi, 0, 0).
    assert!(
        (obs.ee_states[3] - std::f64::consts::PI).abs() < 1e-6 && obs.ee_states[4].abs() < 1e-6,
        "{:?}",
        obs.ee_states
    );
    assert!(
        (obs.gripper_states[0] - 0.04).abs() < 1e-3 && (obs.gripper_states[1] + 0.04).abs() < 1e-3,
        "{:?}",
        obs.gripper_states
    );
    assert_eq!(obs.agentview_rgb.rgb.len(), 0, "no renderer, no images");
    // Closing on nothing: 8 control steps take the fingers from open to shut.
    let mut last = obs;
    for _ in 0..10 {
        last = env.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]).unwrap().obs;
    }
    assert!(last.gripper_states[0] < 0.002 && last.gripper_states[1] > -0.002, "{:?}", last.gripper_states);
    // Small rotations keep the axis-angle continuous: near a half turn its components move
    // fast, but never flip between +pi and -pi (a jump of about 2 pi).
    let mut prev = last.ee_states;
    for k in 0..20 {
        let yaw = if k < 10 { 0.3 } else { -0.3 };
        let o = env.step(&[0.0, 0.0, 0.0, 0.1, 0.0, yaw, 1.0]).unwrap().obs;
        let jump: f64 = (3..6).map(|i| (o.ee_states[i] - prev[i]).abs()).sum();
        assert!(jump < 1.0, "axis-angle jumped by {jump} at step {k}: {prev:?} -> {:?}", o.ee_states);
        prev = o.ee_states;
    }
}

#[test]
fn panda_ik_reproduces_forward_kinematics() {
    // LIBERO's init_qpos holds the hand pointing down in front of the base.
    let home = forward(&INIT_QPOS);
    println!("TCP at init_qpos, base frame: {:?}, approach axis {:?}", home.pos, home.axis(2));
    assert!(home.axis(2)[2] < -0.99, "init_qpos points the hand down");
    assert!(home.pos[0] > 0.3 && home.pos[0] < 0.7, "{:?}", home.pos);
    // Perturbed joint targets: the IK warm-started at init_qpos reaches their TCP poses.
    for k in 0..10 {
        let q: [f64; 7] = std::array::from_fn(|i| {
            let [lo, hi] = JOINT_LIMITS[i];
            (INIT_QPOS[i] + 0.3 * ((k * 7 + i) as f64 * 1.37).sin()).clamp(lo + 0.05, hi - 0.05)
        });
        let base = base_pose(ProblemClass::Tabletop);
        let target = tcp_in_world(&base, &q);
        let mut ik = PandaIk::new(base);
        // Several calls: each moves the joints at most one control step's travel.
        let (mut sol, mut err) = ik.solve(&target);
        for _ in 0..10 {
            (sol, err) = ik.solve(&target);
        }
        let reached = tcp_in_world(&base, &sol);
        let rot_err: f64 =
            (0..3).map(|i| (0..3).map(|j| (reached.rot[i][j] - target.rot[i][j]).abs()).sum::<f64>()).sum();
        assert!(err < 1e-4 && rot_err < 1e-3, "case {k}: position error {err}, rotation error {rot_err}");
        for i in 0..7 {
            assert!(sol[i] >= JOINT_LIMITS[i][0] && sol[i] <= JOINT_LIMITS[i][1]);
        }
    }
}

#[test]
fn joint_states_track_the_end_effector() {
    for (suite, index) in
        [(SuiteId::LiberoObject, 0), (SuiteId::LiberoGoal, 0), (SuiteId::Libero10, 0), (SuiteId::Libero10, 5)]
    {
        let t = task(suite, index);
        let mut env = RapierEnv::new(EnvConfig::default(), None);
        let obs = env.reset(&t, 0).unwrap();
        let base = base_pose(t.problem_class);
        let mut worst: f64 = 0.0;
        let mut prev = obs.joint_states;
        let mut step_change: f64 = 0.0;
        for mut a in actions(30, index as u64) {
            // Pick-and-place-like motions a real arm follows: up to 2.5 cm per axis and step,
            // the hand kept pointing down and turned about the vertical by up to 0.1 rad.
            // (Random tilts of 0.5 rad per step near the floor take the floor-class Panda out
            // of reach; `StepInfo::ik_error` reports such gaps.)
            for x in &mut a[..3] {
                *x *= 0.5;
            }
            a[3] = 0.0;
            a[4] = 0.0;
            a[5] *= 0.2;
            let r = env.step(&a).unwrap();
            let fk = tcp_in_world(&base, &r.obs.joint_states);
            let e: f64 = (0..3).map(|i| (fk.pos[i] - r.obs.ee_states[i]).powi(2)).sum::<f64>().sqrt();
            worst = worst.max(e);

            step_change = step_change.max((0..7).map(|i| (r.obs.joint_states[i] - prev[i]).abs()).fold(0.0, f64::max));
            prev = r.obs.joint_states;
        }
        println!(
            "{suite} {index}: IK position error <= {:.2e} m, largest joint change per step {step_change:.3} rad",
            worst
        );
        // Franka's joint velocity limits let the arm lag the floating hand, which may move
        // 0.9 m/s in any direction, by up to ~1.5 cm in poses close to the base (measured:
        // 3e-5 m on the main table, 3.6 mm on the floor, 14 mm at the living-room table).
        assert!(worst < 0.02, "{suite} {index}: IK off by {worst} m");
        assert!(step_change <= 2.61 * 0.05 + 1e-9, "{suite} {index}: joint_states jump by {step_change} rad");
    }
}

#[test]
fn agentview_looks_at_the_workspace() {
    for class in
        [ProblemClass::Floor, ProblemClass::Tabletop, ProblemClass::LivingRoomTabletop, ProblemClass::StudyTabletop]
    {
        let cam = agentview_camera(class, 128);
        let look = cam.pose.axis(2).map(|x| -x);
        assert!(look[0] < -0.3 && look[2] < -0.3, "{class:?}: looks along {look:?}");
        // The image's up (camera +y) points up in the world.
        assert!(cam.pose.axis(1)[2] > 0.3, "{class:?}");
    }
}

#[test]
fn throughput_physics_only() {
    let t = task(SuiteId::LiberoSpatial, 0);
    let mut env = RapierEnv::new(EnvConfig::default(), None);
    env.reset(&t, 0).unwrap();
    let script = actions(100, 1);
    let start = Instant::now();
    for a in &script {
        env.step(a).unwrap();
    }
    let s = start.elapsed().as_secs_f64();
    println!(
        "throughput: {:.0} control steps/s ({:.0} physics steps/s), physics only, libero_spatial 0, wall clock",
        100.0 / s,
        2500.0 / s
    );
}
