"""The project's conventions, written once, and the conversions between them.

* Units: metres, radians, SI. Other tools' files (Nuklei: millimetres) are converted on reading.
* Quaternions: unit, scalar first ``(w, x, y, z)`` — the thesis', MuJoCo's and Nuklei's order.
  :func:`quat_to_scipy` / :func:`quat_from_scipy` convert to and from
  ``scipy.spatial.transform.Rotation`` (scalar last) explicitly.
* A pose ``x = (t, q)`` is a ``(7,)`` array ``[x y z qw qx qy qz]`` mapping frame-local points to
  the parent frame: ``p_parent = R(q) p_local + t``. Object pose: object frame → world. Grasp
  pose: hand frame → object frame.
* Hand frame (Barrett, GraspIt convention): origin at the centre of the palm face, approach +z.
* Rotation distance ``d(q, q') = 2 arccos |q·q'|`` (Eq. 2.1).
* Particle arrays: ``(n, 7)`` ``[x y z qw qx qy qz]`` for SE(3), ``(n, 6)`` ``[x y z nx ny nz]``
  for R³×S² (axial: ``n ≡ −n``); weights ``(n,)``; all ``float64``.
* Inputs: any array-like of real numbers (lists, any float or int dtype, any byte order or
  memory layout) is converted to ``float64``; complex numbers, strings and other objects are
  refused with ``TypeError`` (:func:`real_array`, :func:`real_scalar`) rather than cast — a
  complex array would lose its imaginary part, a string ``'0.01'`` would pass for a number.
"""
from __future__ import annotations

import numbers

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "IDENTITY_POSE",
    "as_pose",
    "compose_poses",
    "invert_pose",
    "matrix_from_pose",
    "matrix_from_quat",
    "pose_from_matrix",
    "quat_from_axis_angle",
    "quat_from_matrix",
    "quat_from_scipy",
    "quat_multiply",
    "quat_to_scipy",
    "real_array",
    "real_scalar",
    "rotation_distance",
    "transform_points",
]

IDENTITY_POSE = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
_UNIT_TOL = 1e-6


# dtype kinds that are not real numbers, and what to call them in a message.
_NOT_REAL = {"c": "complex numbers", "U": "strings", "S": "bytes", "V": "structured records",
             "M": "datetimes", "m": "timedeltas"}


def real_array(a: ArrayLike, name: str) -> NDArray[np.float64]:
    """``a`` as a ``float64`` array (no copy when it already is one); ``TypeError`` naming ``name``
    when it holds anything but real numbers (complex, strings, bytes, other objects, ragged
    nesting)."""
    if isinstance(a, (str, bytes)):
        raise TypeError(f"{name} must be an array of real numbers, got a {type(a).__name__}")
    try:
        raw = np.asarray(a)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{name} must be an array of real numbers: {e}") from None
    kind = raw.dtype.kind
    if kind in _NOT_REAL:
        raise TypeError(f"{name} must be an array of real numbers, got {_NOT_REAL[kind]} (dtype {raw.dtype})")
    if kind == "O":
        for x in raw.flat:
            if isinstance(x, bool) or not isinstance(x, (numbers.Real, np.bool_)):
                raise TypeError(f"{name} must be an array of real numbers, got an element {x!r} "
                                f"of type {type(x).__name__}")
    try:
        return np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as e:
        raise TypeError(f"{name} must be an array of real numbers: {e}") from None


def real_scalar(x: object, name: str) -> float:
    """``x`` as a ``float``; ``TypeError`` unless it is a real number (an int, a float, a NumPy
    real scalar or 0-d array) — not a bool, a string or a complex number."""
    if isinstance(x, np.ndarray) and x.ndim == 0 and x.dtype.kind in "iuf":
        x = x[()]
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(x).__name__} {x!r}"[:200])
    try:
        return float(x)
    except OverflowError:
        raise ValueError(f"{name} = {x} does not fit a float") from None


def _floats(a: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = real_array(a, name)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _check_unit(q: NDArray[np.float64], name: str) -> None:
    n = np.linalg.norm(q, axis=-1)
    bad = np.abs(n - 1.0) > _UNIT_TOL
    if np.any(bad):
        where = int(np.flatnonzero(np.atleast_1d(bad))[0])
        raise ValueError(
            f"{name} has a non-unit quaternion (norm {np.atleast_1d(n)[where]:.9g} at index {where}); "
            "quaternions are (w, x, y, z) with norm 1"
        )


def as_pose(pose: ArrayLike, name: str = "pose") -> NDArray[np.float64]:
    """Validate a ``(7,)`` pose ``[x y z qw qx qy qz]`` (unit quaternion) and return it as float64."""
    p = _floats(pose, name)
    if p.shape != (7,):
        raise ValueError(f"{name} must have shape (7,) [x y z qw qx qy qz], got {p.shape}")
    _check_unit(p[3:], name)
    return p


def quat_multiply(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Hamilton product ``a ⊗ b`` of ``(..., 4)`` scalar-first quaternions (``b`` acts first)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def matrix_from_quat(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)`` ``(w, x, y, z)``."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_from_matrix(m: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternion ``(w, x, y, z)`` with ``w ≥ 0`` of rotation matrices ``(..., 3, 3)``."""
    from scipy.spatial.transform import Rotation

    m = np.asarray(m, dtype=np.float64)
    q = quat_from_scipy(Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat())
    q = np.where(q[:, :1] < 0, -q, q)
    return q.reshape(m.shape[:-2] + (4,))


def quat_to_scipy(q: ArrayLike) -> NDArray[np.float64]:
    """``(w, x, y, z)`` → scipy's ``(x, y, z, w)``."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_from_scipy(q: ArrayLike) -> NDArray[np.float64]:
    """scipy's ``(x, y, z, w)`` → ``(w, x, y, z)``."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def quat_from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> NDArray[np.float64]:
    """``(cos α/2, v sin α/2)`` for unit axes ``(..., 3)`` and angles (radians)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), axis * np.sin(half)], axis=-1)


def rotation_distance(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``2 arccos |a·b|`` in radians (Eq. 2.1), broadcasting over ``(..., 4)`` quaternions."""
    d = np.abs(np.sum(np.asarray(a, dtype=np.float64) * np.asarray(b, dtype=np.float64), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def transform_points(pose: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """``R(q) p + t`` for points ``(..., 3)``."""
    pose = as_pose(pose)
    return np.asarray(points, dtype=np.float64) @ matrix_from_quat(pose[3:]).T + pose[:3]


def compose_poses(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``a ∘ b`` (apply ``b`` first) for ``(..., 7)`` poses."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    t = np.einsum("...ij,...j->...i", matrix_from_quat(a[..., 3:]), b[..., :3]) + a[..., :3]
    return np.concatenate([t, quat_multiply(a[..., 3:], b[..., 3:])], axis=-1)


def invert_pose(p: ArrayLike) -> NDArray[np.float64]:
    """Inverse motion of ``(..., 7)`` poses: ``(−Rᵀt, q*)``."""
    p = np.asarray(p, dtype=np.float64)
    qi = p[..., 3:] * np.array([1.0, -1.0, -1.0, -1.0])
    t = -np.einsum("...ij,...j->...i", matrix_from_quat(qi), p[..., :3])
    return np.concatenate([t, qi], axis=-1)


def matrix_from_pose(p: ArrayLike) -> NDArray[np.float64]:
    """4 × 4 homogeneous matrix of a pose."""
    p = as_pose(p)
    m = np.eye(4)
    m[:3, :3] = matrix_from_quat(p[3:])
    m[:3, 3] = p[:3]
    return m


def pose_from_matrix(m: ArrayLike) -> NDArray[np.float64]:
    """Pose ``[x y z qw qx qy qz]`` (``qw ≥ 0``) of a 4 × 4 rigid transform."""
    m = _floats(m, "matrix")
    if m.shape != (4, 4):
        raise ValueError(f"matrix must have shape (4, 4), got {m.shape}")
    r = m[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise ValueError("matrix's upper-left 3 × 3 block is not a rotation")
    return np.concatenate([m[:3, 3], quat_from_matrix(r)])
