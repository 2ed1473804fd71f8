//! Unit quaternions `(w, x, y, z)`, scalar first (the thesis', MuJoCo's and Nuklei's order),
//! and the rigid motions of SE(3) they define.
//!
//! A pose `x = (t, q)` maps frame-local points to the parent frame: `p_parent = R(q) p_local + t`.
//!
//! The algebra is nalgebra's ([`UnitQuaternion`], [`Isometry3`], [`Vector3`], [`Matrix3`]);
//! this module converts between them and the project's plain layouts — `[w, x, y, z]` arrays,
//! `[x, y, z]` arrays, `[x y z qw qx qy qz]` rows — which the particle columns, the Python
//! bindings and the file formats use. (nalgebra stores a quaternion's coordinates as
//! `[x, y, z, w]`; only [`to_unit_quaternion`] and [`from_unit_quaternion`] know that.) The
//! array functions below are thin wrappers kept for the callers written against them; each
//! compiles to the same few multiplications as the hand-written code it replaced.

pub use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

/// A quaternion `[w, x, y, z]`.
pub type Quat = [f64; 4];
/// A vector of R³.
pub type Vec3 = [f64; 3];

/// `[w, x, y, z]` as nalgebra's unit quaternion, trusting that it has norm 1.
#[inline(always)]
pub fn to_unit_quaternion(q: &Quat) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// nalgebra's quaternion as `[w, x, y, z]`.
#[inline(always)]
pub fn from_unit_quaternion(q: &UnitQuaternion<f64>) -> Quat {
    [q.w, q.i, q.j, q.k]
}

#[inline(always)]
fn vector(a: &Vec3) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

#[inline(always)]
fn array(v: &Vector3<f64>) -> Vec3 {
    [v.x, v.y, v.z]
}

/// Tolerance on `| |q| − 1 |` below which a quaternion is accepted as unit and renormalised.
pub const UNIT_TOLERANCE: f64 = 1e-6;

#[inline]
pub fn dot3(a: &Vec3, b: &Vec3) -> f64 {
    vector(a).dot(&vector(b))
}

#[inline]
pub fn dot4(a: &Quat, b: &Quat) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

#[inline]
pub fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    array(&vector(a).cross(&vector(b)))
}

#[inline]
pub fn norm3(a: &Vec3) -> f64 {
    vector(a).norm()
}

#[inline]
pub fn sub3(a: &Vec3, b: &Vec3) -> Vec3 {
    array(&(vector(a) - vector(b)))
}

#[inline]
pub fn add3(a: &Vec3, b: &Vec3) -> Vec3 {
    array(&(vector(a) + vector(b)))
}

#[inline]
pub fn scale3(a: &Vec3, s: f64) -> Vec3 {
    array(&(vector(a) * s))
}

/// Hamilton product `a ⊗ b` (rotation `b` first, then `a`). Not renormalised: the product of
/// two unit quaternions is unit up to rounding.
#[inline]
pub fn qmul(a: &Quat, b: &Quat) -> Quat {
    from_unit_quaternion(&(to_unit_quaternion(a) * to_unit_quaternion(b)))
}

/// Conjugate, the inverse of a unit quaternion.
#[inline]
pub fn qconj(q: &Quat) -> Quat {
    from_unit_quaternion(&to_unit_quaternion(q).conjugate())
}

/// `R(q) v` without forming the matrix (nalgebra: `v + w t + u × t`, `t = 2 u × v`,
/// `u = (x, y, z)`).
#[inline]
pub fn rotate(q: &Quat, v: &Vec3) -> Vec3 {
    array(&(to_unit_quaternion(q) * vector(v)))
}

/// Rotation matrix of a unit quaternion.
pub fn matrix(q: &Quat) -> Matrix3<f64> {
    to_unit_quaternion(q).to_rotation_matrix().into_inner()
}

/// Rotation matrix of a unit quaternion, row-major.
pub fn to_matrix(q: &Quat) -> [[f64; 3]; 3] {
    let m = matrix(q);
    [0, 1, 2].map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)]])
}

/// Quaternion of a rotation of `angle` radians about the unit `axis`:
/// `(cos α/2, v sin α/2)` (thesis, Section 2.1).
pub fn from_axis_angle(axis: &Vec3, angle: f64) -> Quat {
    let axis = Unit::new_unchecked(vector(axis));
    from_unit_quaternion(&UnitQuaternion::from_axis_angle(&axis, angle))
}

/// Shortest rotation taking unit vector `a` onto unit vector `b`; for `a = −b` a half-turn about
/// an axis perpendicular to `a`. (Not nalgebra's `rotation_between`, which goes through an
/// arccosine and answers `None` for opposite vectors.)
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

    /// The same motion as nalgebra's isometry.
    #[inline]
    pub fn to_isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(vector(&self.t)), to_unit_quaternion(&self.q))
    }

    /// From nalgebra's isometry.
    #[inline]
    pub fn from_isometry(x: &Isometry3<f64>) -> Pose {
        Pose {
            t: array(&x.translation.vector),
            q: from_unit_quaternion(&x.rotation),
        }
    }

    /// `R(q) p + t`.
    #[inline]
    pub fn apply(&self, p: &Vec3) -> Vec3 {
        array(&self.to_isometry().transform_point(&Point3::from(vector(p))).coords)
    }

    /// `self ∘ other`: apply `other` first, then `self`.
    #[inline]
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose::from_isometry(&(self.to_isometry() * other.to_isometry()))
    }

    /// The inverse motion: `p ↦ Rᵀ (p − t)`.
    #[inline]
    pub fn inverse(&self) -> Pose {
        Pose::from_isometry(&self.to_isometry().inverse())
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

    /// The wrappers agree with the formulas they replaced (Hamilton product written out,
    /// `v + 2w (u × v) + 2 u × (u × v)`).
    #[test]
    fn wrappers_match_the_written_out_formulas() {
        let a = normalize4(&[0.3, -0.5, 0.7, 0.2]);
        let b = normalize4(&[-0.1, 0.4, 0.2, 0.9]);
        let hamilton = [
            a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
            a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
            a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
            a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
        ];
        assert!(close(&qmul(&a, &b), &hamilton, 1e-15));
        let v = [0.1, -2.0, 0.5];
        let u = [a[1], a[2], a[3]];
        let uv = cross(&u, &v);
        let uuv = cross(&u, &uv);
        let want = [0, 1, 2].map(|k| v[k] + 2.0 * a[0] * uv[k] + 2.0 * uuv[k]);
        assert!(close(&rotate(&a, &v), &want, 1e-14));
        let x = Pose { t: [0.1, 0.2, -0.3], q: a };
        assert!(close(&x.apply(&v), &add3(&rotate(&a, &v), &x.t), 1e-15));
        assert_eq!(Pose::from_isometry(&x.to_isometry()), x);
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
