//! Vectors and rotations of the simulator: the 3-vector and row-major 3x3 rotation types every
//! stage shares, and the few operations on them several stages need. It depends on no other
//! stage, so any stage may use it.

pub type Vec3 = [f64; 3];
/// Row-major rotation matrix, world-from-local.
pub type Mat3 = [[f64; 3]; 3];

pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn norm(a: Vec3) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// `a` scaled to unit length; `None` for a zero or non-finite vector.
pub fn normalise(a: Vec3) -> Option<Vec3> {
    let n = norm(a);
    (n.is_finite() && n > 0.0).then(|| scale(a, 1.0 / n))
}

/// Column `k` of `m` (the local axis `k` in world coordinates).
pub fn column(m: &Mat3, k: usize) -> Vec3 {
    [m[0][k], m[1][k], m[2][k]]
}

/// R^T v.
pub fn mat_t_vec(m: &Mat3, v: Vec3) -> Vec3 {
    [0, 1, 2].map(|k| m[0][k] * v[0] + m[1][k] * v[1] + m[2][k] * v[2])
}

pub fn mat_vec(m: &Mat3, v: Vec3) -> Vec3 {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

/// The product written out: this crate builds at opt-level 1, where an iterator sum per entry
/// cost a fifth of the arm's inverse kinematics (the same sums, in the same order).
#[inline]
pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let row = |i: usize| [0, 1, 2].map(|j| a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j]);
    [row(0), row(1), row(2)]
}

pub fn transpose(m: &Mat3) -> Mat3 {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| m[j][i]))
}

/// The rotation vector (axis times angle in [0, pi]) of a rotation matrix.
pub fn rotation_log(r: &Mat3) -> Vec3 {
    let cos = ((r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0);
    let angle = cos.acos();
    let vee = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
    if angle < 1e-9 {
        return [0.0; 3];
    }
    let s = angle.sin();
    if s > 1e-6 {
        return vee.map(|v| v * angle / (2.0 * s));
    }
    // Near pi: the axis from the diagonal (largest component first), sign from the vee part.
    let d = [r[0][0], r[1][1], r[2][2]];
    let i = (0..3).max_by(|&a, &b| d[a].total_cmp(&d[b])).unwrap_or(0);
    let mut axis = [0.0; 3];
    axis[i] = ((d[i] + 1.0) / 2.0).max(0.0).sqrt();
    for j in 0..3 {
        if j != i {
            axis[j] = (r[i][j] + r[j][i]) / (4.0 * axis[i]);
        }
    }
    axis.map(|a| a * angle)
}

/// Rodrigues' formula: the rotation of a rotation vector.
pub fn rotation_exp(w: Vec3) -> Mat3 {
    let angle = norm(w);
    if angle < 1e-12 {
        return IDENTITY;
    }
    let [x, y, z] = w.map(|v| v / angle);
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}
