//! `joint_states` for the floating gripper: inverse kinematics of a 7-DoF
//! Franka Panda for the current end-effector pose, so the observation carries a meaningful
//! 7-D arm signal as LIBERO's `robot0_joint_pos` does.
//!
//! - Kinematics: Franka's published modified-DH parameters (Craig convention,
//!   `T_i = RotX(alpha) TransX(a) RotZ(q_i) TransZ(d)`), the flange 0.107 m past joint 7 and the
//!   hand's TCP a further 0.1034 m out, turned -pi/4 about z (`panda_hand_tcp`), whose frame is
//!   the gripper's end-effector frame in `robot.rs`. Joint limits are Franka's.
//! - Base: where LIBERO mounts the robot (`libero/libero/envs/robots/{mounted,on_the_ground}_panda.py`,
//!   `base_xpos_offset`, used by `bddl_base_domain.py::_load_model`): 0.16 m behind the table's
//!   back edge (0.25 m for the study table) or at (-0.6, 0, 0) on the floor; the mounted robot's
//!   link 0 stands 0.913 m up (robosuite's Panda `bottom_offset`), the on-the-ground one at the
//!   floor (or 0.42 m for the living-room table, LIBERO's offset). Identity orientation.
//! - Solver: damped least squares, `dq = J^T (J J^T + lambda^2 I)^-1 e`, plus a null-space pull
//!   `(I - J^+ J) k (q_init - q)` toward LIBERO's `init_qpos`, warm-started from the previous
//!   step's solution and clamped to the joint limits and to what Franka's joint velocity
//!   limits allow in one control step. Unreachable (or too fast) poses give the closest damped
//!   solution rather than an error; `StepInfo::ik_error` reports the gap.

use super::math::transpose;
use super::physics::inverse;
use super::predicates::{Mat3, Pose, Vec3};
use super::scene::compose;
use super::suites::ProblemClass;

/// Modified-DH rows (a_{i-1}, d_i, alpha_{i-1}) of joints 1-7 (Franka's documentation).
const DH: [(f64, f64, f64); 7] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.316, std::f64::consts::FRAC_PI_2),
    (0.0825, 0.0, std::f64::consts::FRAC_PI_2),
    (-0.0825, 0.384, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.0, std::f64::consts::FRAC_PI_2),
    (0.088, 0.0, std::f64::consts::FRAC_PI_2),
];
const FLANGE_D: f64 = 0.107;
const TCP_D: f64 = 0.1034;

/// Franka's joint limits (rad).
pub const JOINT_LIMITS: [[f64; 2]; 7] = [
    [-2.8973, 2.8973],
    [-1.7628, 1.7628],
    [-2.8973, 2.8973],
    [-3.0718, -0.0698],
    [-2.8973, 2.8973],
    [-0.0175, 3.7525],
    [-2.8973, 2.8973],
];

/// LIBERO's `init_qpos` for its Panda (`MountedPanda`, `OnTheGroundPanda`).
pub const INIT_QPOS: [f64; 7] = [0.0, -0.161037389, 0.0, -2.44459747, 0.0, 2.2267522, std::f64::consts::FRAC_PI_4];

/// Where LIBERO puts the robot's base for a problem class (world frame).
pub fn base_pose(class: ProblemClass) -> Pose {
    const MOUNT_HEIGHT: f64 = 0.913;
    let pos = match class {
        ProblemClass::Floor => [-0.6, 0.0, 0.0],
        ProblemClass::Tabletop | ProblemClass::KitchenTabletop => [-0.16 - 1.0 / 2.0, 0.0, MOUNT_HEIGHT],
        ProblemClass::StudyTabletop => [-0.25 - 1.0 / 2.0, 0.0, MOUNT_HEIGHT],
        ProblemClass::LivingRoomTabletop => [-0.16 - 0.70 / 2.0, 0.0, 0.42],
    };
    Pose::at(pos)
}

fn rot_x(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

fn rot_z(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// Frames of joints 1..7 and the TCP in the base frame.
fn frames(q: &[f64; 7]) -> ([Pose; 7], Pose) {
    let mut t = Pose::at([0.0; 3]);
    let mut out = [t; 7];
    for (i, &(a, d, alpha)) in DH.iter().enumerate() {
        t = compose(&t, &dh_transform(a, d, alpha, q[i]));
        out[i] = t;
    }
    let flange = compose(&t, &Pose::at([0.0, 0.0, FLANGE_D]));
    let tcp = compose(&flange, &Pose { pos: [0.0, 0.0, TCP_D], rot: rot_z(-std::f64::consts::FRAC_PI_4) });
    (out, tcp)
}

/// `RotX(alpha) TransX(a) RotZ(q) TransZ(d)`.
fn dh_transform(a: f64, d: f64, alpha: f64, q: f64) -> Pose {
    let rx = Pose { pos: [0.0; 3], rot: rot_x(alpha) };
    let tx = Pose::at([a, 0.0, 0.0]);
    let rz = Pose { pos: [0.0; 3], rot: rot_z(q) };
    let tz = Pose::at([0.0, 0.0, d]);
    compose(&compose(&compose(&rx, &tx), &rz), &tz)
}

/// Forward kinematics: the TCP pose in the base frame.
pub fn forward(q: &[f64; 7]) -> Pose {
    frames(q).1
}

/// Rotation vector of `r` (axis times angle in [0, pi]).
pub fn rotation_log(r: &Mat3) -> Vec3 {
    let [mut w, mut x, mut y, mut z] = super::physics::quat_of(r);
    if w < 0.0 {
        (w, x, y, z) = (-w, -x, -y, -z);
    }
    let s = (x * x + y * y + z * z).sqrt();
    if s < 1e-12 {
        return [0.0; 3];
    }
    let angle = 2.0 * s.atan2(w);
    [x, y, z].map(|v| v / s * angle)
}

/// The 6x7 geometric Jacobian (linear rows first) of the TCP in the base frame.
fn jacobian(q: &[f64; 7]) -> ([[f64; 7]; 6], Pose) {
    let (joints, tcp) = frames(q);
    let mut j = [[0.0; 7]; 6];
    for (i, f) in joints.iter().enumerate() {
        let z = f.axis(2);
        let r = [0, 1, 2].map(|k| tcp.pos[k] - f.pos[k]);
        let v = [z[1] * r[2] - z[2] * r[1], z[2] * r[0] - z[0] * r[2], z[0] * r[1] - z[1] * r[0]];
        for k in 0..3 {
            j[k][i] = v[k];
            j[k + 3][i] = z[k];
        }
    }
    (j, tcp)
}

/// Solves `a x = b` for a symmetric positive definite 6x6 `a` (Gaussian elimination with
/// partial pivoting).
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> [f64; 6] {
    for col in 0..6 {
        let pivot = (col..6).max_by(|&i, &k| a[i][col].abs().total_cmp(&a[k][col].abs())).unwrap_or(col);
        a.swap(col, pivot);
        b.swap(col, pivot);
        let p = a[col][col];
        for row in col + 1..6 {
            let f = a[row][col] / p;
            for k in col..6 {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 6];
    for row in (0..6).rev() {
        let s: f64 = (row + 1..6).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    x
}

/// Franka's joint velocity limits (rad/s): one call of [`PandaIk::solve`] moves each joint
/// at most this times [`CONTROL_DT`] from the previous solution, as the real arm could in
/// one control step, so `joint_states` never jumps between redundant branches; a pose the arm
/// cannot follow that fast is caught up in the next steps.
pub const JOINT_VELOCITY_LIMITS: [f64; 7] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
/// Length of one control step (s).
pub const CONTROL_DT: f64 = 1.0 / super::interface::CONTROL_HZ;

/// Largest joint change of one solver iteration (rad).
const MAX_STEP: f64 = 0.2;
/// The solver stops once an iteration moves no joint by more than this (rad).
const STALLED_STEP: f64 = 1e-10;

/// Damped-least-squares IK of a 7-DoF Panda, warm-started from its last solution.
#[derive(Debug, Clone)]
pub struct PandaIk {
    pub base: Pose,
    q: [f64; 7],
    /// Damping lambda of the least-squares step.
    pub damping: f64,
    /// Gain of the null-space pull toward [`INIT_QPOS`].
    pub null_gain: f64,
    pub max_iterations: usize,
}

impl PandaIk {
    pub fn new(base: Pose) -> Self {
        PandaIk { base, q: INIT_QPOS, damping: 0.01, null_gain: 0.1, max_iterations: 50 }
    }

    /// Restarts the warm start from [`INIT_QPOS`].
    pub fn reset(&mut self) {
        self.q = INIT_QPOS;
    }

    /// The last solution.
    pub fn joints(&self) -> [f64; 7] {
        self.q
    }

    /// Joint angles whose TCP reaches `ee` (world frame), or comes as close as the damped
    /// solver gets within one control step's joint travel ([`JOINT_VELOCITY_LIMITS`]).
    /// Returns the solution and the remaining position error (m).
    pub fn solve(&mut self, ee: &Pose) -> ([f64; 7], f64) {
        self.solve_within(ee, CONTROL_DT)
    }

    /// Like [`Self::solve`] without the joint-velocity bound: for the first observation of an
    /// episode, where the arm is placed rather than moved.
    pub fn place(&mut self, ee: &Pose) -> ([f64; 7], f64) {
        self.solve_within(ee, f64::INFINITY)
    }

    fn solve_within(&mut self, ee: &Pose, dt: f64) -> ([f64; 7], f64) {
        let target = compose(&inverse(&self.base), ee);
        let start = self.q;
        let mut q = self.q;
        let mut err_pos = f64::INFINITY;
        for _ in 0..self.max_iterations {
            let (j, tcp) = jacobian(&q);
            let dp = [0, 1, 2].map(|k| target.pos[k] - tcp.pos[k]);
            let dr = rotation_log(
                &compose(&Pose { pos: [0.0; 3], rot: target.rot }, &Pose { pos: [0.0; 3], rot: transpose(&tcp.rot) })
                    .rot,
            );
            err_pos = (dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2]).sqrt();
            let err_rot = (dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2]).sqrt();
            if err_pos < 1e-6 && err_rot < 1e-5 {
                break;
            }
            let e = [dp[0], dp[1], dp[2], dr[0], dr[1], dr[2]];
            let mut dq = self.step(&j, &e, &q);
            // Small steps keep the linearisation valid far from the solution.
            let largest = dq.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            if largest > MAX_STEP {
                dq = dq.map(|x| x * MAX_STEP / largest);
            }
            let mut moved = 0.0f64;
            for i in 0..7 {
                let reach = JOINT_VELOCITY_LIMITS[i] * dt;
                let lo = JOINT_LIMITS[i][0].max(start[i] - reach);
                let hi = JOINT_LIMITS[i][1].min(start[i] + reach);
                let next = (q[i] + dq[i]).clamp(lo, hi);
                moved = moved.max((next - q[i]).abs());
                q[i] = next;
            }
            // Stuck at the joint-velocity bounds (a target farther than one step's travel) or
            // at the damped solution: the remaining iterations would not move it.
            if moved < STALLED_STEP {
                break;
            }
        }
        self.q = q;
        (q, err_pos)
    }

    /// One damped step with the null-space pull.
    fn step(&self, j: &[[f64; 7]; 6], e: &[f64; 6], q: &[f64; 7]) -> [f64; 7] {
        let lambda2 = self.damping * self.damping;
        let mut jjt = [[0.0; 6]; 6];
        for r in 0..6 {
            for c in 0..6 {
                jjt[r][c] = (0..7).map(|k| j[r][k] * j[c][k]).sum::<f64>() + if r == c { lambda2 } else { 0.0 };
            }
        }
        let y = solve6(jjt, *e);
        let mut dq = [0.0; 7];
        for k in 0..7 {
            dq[k] = (0..6).map(|r| j[r][k] * y[r]).sum();
        }
        // Null-space pull: z - J^+ J z with z = k (q_init - q).
        let z: [f64; 7] = std::array::from_fn(|k| self.null_gain * (INIT_QPOS[k] - q[k]));
        let jz: [f64; 6] = std::array::from_fn(|r| (0..7).map(|k| j[r][k] * z[k]).sum());
        let w = solve6(jjt, jz);
        for k in 0..7 {
            dq[k] += z[k] - (0..6).map(|r| j[r][k] * w[r]).sum::<f64>();
        }
        dq
    }
}

/// The world pose of the TCP for joint angles `q` on a base at `base`.
pub fn tcp_in_world(base: &Pose, q: &[f64; 7]) -> Pose {
    compose(base, &forward(q))
}
