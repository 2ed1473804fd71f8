//! Unit quaternions `(w, x, y, z)`, scalar first (the thesis', MuJoCo's and Nuklei's order),
//! and the rigid motions of SE(3) they define.
//!
//! A pose `x = (t, q)` maps frame-local points to the parent frame: `p_parent = R(q) p_local + t`.

/// A quaternion `[w, x, y, z]`.
pub type Quat = [f64; 4];
/// A vector of R³.
pub type Vec3 = [f64; 3];

/// Tolerance on `| |q| − 1 |` below which a quaternion is accepted as unit and renormalised.
pub const UNIT_TOLERANCE: f64 = 1e-6;

#[inline]
pub fn dot3(a: &Vec3, b: &Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
pub fn dot4(a: &Quat, b: &Quat) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

#[inline]
pub fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
pub fn norm3(a: &Vec3) -> f64 {
    dot3(a, a).sqrt()
}

#[inline]
pub fn sub3(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
pub fn add3(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[inline]
pub fn scale3(a: &Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// Hamilton product `a ⊗ b` (rotation `b` first, then `a`).
#[inline]
pub fn qmul(a: &Quat, b: &Quat) -> Quat {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// Conjugate, the inverse of a unit quaternion.
#[inline]
pub fn qconj(q: &Quat) -> Quat {
    [q[0], -q[1], -q[2], -q[3]]
}

/// `R(q) v` without forming the matrix: `v + 2w (u × v) + 2 u × (u × v)`, `u = (x, y, z)`.
#[inline]
pub fn rotate(q: &Quat, v: &Vec3) -> Vec3 {
    let u = [q[1], q[2], q[3]];
    let t = scale3(&cross(&u, v), 2.0);
    add3(&add3(v, &scale3(&t, q[0])), &cross(&u, &t))
}

/// Rotation matrix of a unit quaternion, row-major.
pub fn to_matrix(q: &Quat) -> [[f64; 3]; 3] {
    let [w, x, y, z] = *q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Quaternion of a rotation of `angle` radians about the unit `axis`:
/// `(cos α/2, v sin α/2)` (thesis, Section 2.1).
pub fn from_axis_angle(axis: &Vec3, angle: f64) -> Quat {
    let (s, c) = (0.5 * angle).sin_cos();
    [c, axis[0] * s, axis[1] * s, axis[2] * s]
}

/// Shortest rotation taking unit vector `a` onto unit vector `b`; for `a = −b` a half-turn about
/// an axis perpendicular to `a`.
pub fn rotation_between(a: &Vec3, b: &Vec3) -> Quat {
    let c = dot3(a, b);
    if c < -1.0 + 1e-12 {
        let axis = normalize3(&any_perpendicular(a));
        return [0.0, axis[0], axis[1], axis[2]];
    }
    // q = (1 + a·b, a × b) normalised is the half-angle construction.
    let v = cross(a, b);
    normalize4(&[1.0 + c, v[0], v[1], v[2]])
}

/// A (non-normalised) vector perpendicular to `a`.
pub fn any_perpendicular(a: &Vec3) -> Vec3 {
    if a[0].abs() < 0.9 {
        cross(a, &[1.0, 0.0, 0.0])
    } else {
        cross(a, &[0.0, 1.0, 0.0])
    }
}

pub fn normalize3(a: &Vec3) -> Vec3 {
    scale3(a, 1.0 / norm3(a))
}

pub fn normalize4(q: &Quat) -> Quat {
    let n = dot4(q, q).sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// Rotation distance `d(q, q') = 2 arccos |q·q'|` in radians, in `[0, π]` (Eq. 2.1).
#[inline]
pub fn rotation_distance(a: &Quat, b: &Quat) -> f64 {
    2.0 * dot4(a, b).abs().min(1.0).acos()
}

/// A rigid motion of SE(3): `p ↦ R(q) p + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub t: Vec3,
    pub q: Quat,
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        t: [0.0; 3],
        q: [1.0, 0.0, 0.0, 0.0],
    };

    /// From `[x, y, z, qw, qx, qy, qz]` (the project's array layout).
    #[inline]
    pub fn from_slice(s: &[f64]) -> Pose {
        Pose {
            t: [s[0], s[1], s[2]],
            q: [s[3], s[4], s[5], s[6]],
        }
    }

    #[inline]
    pub fn to_array(&self) -> [f64; 7] {
        [
            self.t[0], self.t[1], self.t[2], self.q[0], self.q[1], self.q[2], self.q[3],
        ]
    }

    /// `R(q) p + t`.
    #[inline]
    pub fn apply(&self, p: &Vec3) -> Vec3 {
        add3(&rotate(&self.q, p), &self.t)
    }

    /// `self ∘ other`: apply `other` first, then `self`.
    #[inline]
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            t: self.apply(&other.t),
            q: qmul(&self.q, &other.q),
        }
    }

    /// The inverse motion: `p ↦ Rᵀ (p − t)`.
    #[inline]
    pub fn inverse(&self) -> Pose {
        let qi = qconj(&self.q);
        Pose {
            t: scale3(&rotate(&qi, &self.t), -1.0),
            q: qi,
        }
    }
}

/// Check that `q` is a unit quaternion within [`UNIT_TOLERANCE`] and return it renormalised;
/// `what` names the offending input in the error message.
pub fn checked_unit_quat(q: &Quat, what: &dyn Fn() -> String) -> crate::Result<Quat> {
    if q.iter().any(|c| !c.is_finite()) {
        return Err(crate::invalid!(
            "{} has a non-finite quaternion {:?}",
            what(),
            q
        ));
    }
    let n = dot4(q, q).sqrt();
    if (n - 1.0).abs() > UNIT_TOLERANCE {
        return Err(crate::invalid!(
            "{} has a non-unit quaternion (norm {n:.9}); quaternions are (w, x, y, z) and must have norm 1 (normalise them first)",
            what()
        ));
    }
    // Leave (numerically) unit input untouched so that save/load round-trips bit for bit.
    if (n - 1.0).abs() <= 4.0 * f64::EPSILON {
        return Ok(*q);
    }
    Ok([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
}

/// Check that `v` is a unit 3-vector within [`UNIT_TOLERANCE`] and return it renormalised.
pub fn checked_unit_vec(v: &Vec3, what: &dyn Fn() -> String) -> crate::Result<Vec3> {
    if v.iter().any(|c| !c.is_finite()) {
        return Err(crate::invalid!(
            "{} has a non-finite direction {:?}",
            what(),
            v
        ));
    }
    let n = norm3(v);
    if (n - 1.0).abs() > UNIT_TOLERANCE {
        return Err(crate::invalid!(
            "{} has a non-unit direction (norm {n:.9}); directions must have norm 1 (normalise them first)",
            what()
        ));
    }
    if (n - 1.0).abs() <= 4.0 * f64::EPSILON {
        return Ok(*v);
    }
    Ok(scale3(v, 1.0 / n))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }

    #[test]
    fn rotate_matches_matrix() {
        let q = normalize4(&[0.3, -0.5, 0.7, 0.2]);
        let v = [0.1, -2.0, 0.5];
        let m = to_matrix(&q);
        let mv = [
            m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
            m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
            m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
        ];
        assert!(close(&rotate(&q, &v), &mv, 1e-12));
    }

    #[test]
    fn quarter_turn_about_z() {
        let q = from_axis_angle(&[0.0, 0.0, 1.0], std::f64::consts::FRAC_PI_2);
        assert!(close(
            &rotate(&q, &[1.0, 0.0, 0.0]),
            &[0.0, 1.0, 0.0],
            1e-12
        ));
    }

    #[test]
    fn compose_then_inverse_is_identity() {
        let a = Pose {
            t: [0.1, 0.2, -0.3],
            q: normalize4(&[0.9, 0.1, -0.3, 0.2]),
        };
        let b = Pose {
            t: [-1.0, 0.5, 2.0],
            q: normalize4(&[0.2, 0.8, 0.1, -0.4]),
        };
        let p = [0.3, -0.7, 1.1];
        assert!(close(
            &a.compose(&b).apply(&p),
            &a.apply(&b.apply(&p)),
            1e-12
        ));
        let id = a.compose(&a.inverse());
        assert!(close(&id.t, &[0.0; 3], 1e-12));
        assert!(rotation_distance(&id.q, &[1.0, 0.0, 0.0, 0.0]) < 1e-7);
    }

    #[test]
    fn distance_is_rotation_angle_and_ignores_sign() {
        let q = from_axis_angle(&normalize3(&[1.0, 2.0, 3.0]), 0.7);
        let minus = [-q[0], -q[1], -q[2], -q[3]];
        assert!((rotation_distance(&[1.0, 0.0, 0.0, 0.0], &q) - 0.7).abs() < 1e-12);
        assert!((rotation_distance(&[1.0, 0.0, 0.0, 0.0], &minus) - 0.7).abs() < 1e-12);
    }

    #[test]
    fn rotation_between_maps_a_to_b() {
        for (a, b) in [
            ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            ([0.0, 0.0, 1.0], [0.0, 0.0, -1.0]),
        ] {
            let q = rotation_between(&a, &b);
            assert!(close(&rotate(&q, &a), &b, 1e-12));
        }
    }
}
