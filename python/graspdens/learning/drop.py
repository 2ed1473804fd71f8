"""Dropping an object onto the table: MuJoCo dynamics until it rests (SPEC §10, robot scenario).

World frame: the table top is the plane ``z = 0`` (normal ``+z``). The object, a free rigid
body made of its convex parts (:attr:`GraspObject.parts`, uniform density), starts at rest
with its lowest point ``U(height)`` above the table and its frame's origin within ``scatter``
of the table centre in x and y; gravity pulls it down and it bounces, tips and rolls until it
settles.

Release orientation (:func:`release_quaternion`): a uniformly random yaw about the object's
own axis, then its axis (object +z) tilted away from world +z by an angle ``θ`` with
``cos θ ~ U[cos tilt, 1]`` towards a uniformly random azimuth — the object's axis is uniform on
the spherical cap of half-angle ``tilt``. The default, ``tilt`` = 20°, is *placed upright, a
little askew*: the thesis' robot experiment presents the objects standing on the table, and
from 20° every built-in object settles on its base (measured, ``docs/robot.md``).
``tilt = π`` makes the axis uniform on the sphere and, with the uniform yaw, the orientation
uniform on SO(3): the fully random drop, where 70–85 % of landings are on the side. This is a *separate* dynamics model from
the kinematic trial model of :mod:`graspdens.grasp.simulator`, which never runs dynamics.

Contact: sliding friction 0.5 (ceramic or glass on wood), torsional 0.005 m and rolling 0.002 m
friction (``condim`` 6) so that round objects lying on their side stop rolling within a second
or two instead of circling the table. The object is *at rest* once its linear speed stays
below 2 mm/s and its angular speed below 0.02 rad/s for 0.25 s; the simulation stops there or at
``max_time``. MuJoCo's soft contacts let a resting body sink by a fraction of a millimetre; the
returned pose is lifted by that amount so that the lowest vertex of the convex parts lies on
``z = 0`` exactly (``DropResult.sink`` reports the correction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..grasp.objects import GraspObject, load_object

__all__ = ["DropResult", "drop_object", "drop_model_xml", "release_quaternion", "DEFAULT_TILT", "is_upright"]

_TIMESTEP = 0.002          # s
_REST_LINEAR = 2e-3        # m/s
_REST_ANGULAR = 0.02       # rad/s
_REST_TIME = 0.25          # s below both speeds to call the object at rest
_DENSITY = 800.0           # kg/m³; the resting pose does not depend on it (uniform density)

#: Default largest release tilt (rad) of the object's axis from world +z: upright, a little askew.
DEFAULT_TILT = math.radians(20.0)


@dataclass(frozen=True)
class DropResult:
    """Where a dropped object came to rest.

    ``pose`` ``(7,)`` object → world (table top ``z = 0``); ``settled`` whether it met the rest
    criterion before ``max_time``; ``time`` simulated seconds; ``start`` the release pose;
    ``sink`` (m) how far MuJoCo's soft contact had let it sink (removed from ``pose``).
    """

    pose: np.ndarray
    settled: bool
    time: float
    start: np.ndarray
    sink: float
    seed: int


def drop_model_xml(obj: GraspObject) -> str:
    """MJCF: a floor plane at ``z = 0`` and the object as a free body of its convex parts."""
    assets, geoms = [], []
    for k, (v, _f) in enumerate(obj.parts):
        verts = " ".join(f"{c:.7g}" for c in np.asarray(v).ravel())
        assets.append(f'    <mesh name="part{k}" vertex="{verts}"/>')
        geoms.append(f'      <geom type="mesh" mesh="part{k}" density="{_DENSITY}"/>')
    return "\n".join([
        '<mujoco model="drop">',
        f'  <option timestep="{_TIMESTEP}" gravity="0 0 -9.81" integrator="implicitfast" '
        'cone="elliptic" impratio="2"/>',
        '  <default><geom condim="6" friction="0.5 0.005 0.002" solref="0.005 1"/></default>',
        '  <asset>', *assets, '  </asset>',
        '  <worldbody>',
        '    <geom name="table" type="plane" size="1 1 0.05"/>',
        '    <body name="object">',
        '      <freejoint name="object_root"/>',
        *geoms,
        '    </body>',
        '  </worldbody>',
        '</mujoco>',
    ])


def _quat_about(axis: np.ndarray, angle: float) -> np.ndarray:
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * np.asarray(axis, dtype=np.float64)])


def release_quaternion(rng: np.random.Generator, tilt: float = DEFAULT_TILT) -> np.ndarray:
    """Release orientation (object → world, sign fixed to qw ≥ 0): ``q = q_tilt ∘ q_yaw``.

    ``q_yaw`` turns by ``ψ ~ U[0, 2π)`` about the object's +z; ``q_tilt`` turns by ``θ`` about
    the horizontal axis ``(−sin φ, cos φ, 0)``, ``φ ~ U[0, 2π)``, with ``cos θ ~ U[cos tilt, 1]``,
    so the object's axis ``R(q)·e_z`` is uniform on the cap of half-angle ``tilt`` around world
    +z (Archimedes: area on a sphere is linear in ``cos θ``). With ``tilt = π`` the axis is
    uniform on S² and the yaw uniform about it: ``q`` is uniform on SO(3).
    """
    psi = rng.uniform(0.0, 2 * math.pi)
    phi = rng.uniform(0.0, 2 * math.pi)
    cos_t = rng.uniform(math.cos(tilt), 1.0)
    theta = math.acos(min(1.0, max(-1.0, cos_t)))
    from ..conventions import quat_multiply

    q = quat_multiply(_quat_about(np.array([-math.sin(phi), math.cos(phi), 0.0]), theta),
                      _quat_about(np.array([0.0, 0.0, 1.0]), psi))
    q = np.asarray(q, dtype=np.float64)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def is_upright(pose, tolerance: float = math.radians(5.0)) -> bool:
    """Whether the object's +z (its axis; base down for the built-in objects) is within
    ``tolerance`` (rad) of world +z at ``pose`` (object → world)."""
    from ..conventions import matrix_from_quat

    return bool(matrix_from_quat(np.asarray(pose, dtype=np.float64)[3:])[2, 2] >= math.cos(tolerance))


def _check_range(name: str, value, lo: float, hi: float) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a pair of numbers (m), got {value!r}") from None
    if not (lo <= a <= b <= hi):
        raise ValueError(f"{name} must satisfy {lo} <= low <= high <= {hi} m, got ({a}, {b})")
    return a, b


def drop_object(obj, seed: int, *, tilt: float = DEFAULT_TILT, height=(0.02, 0.05),
                scatter: float = 0.03, max_time: float = 6.0) -> DropResult:
    """Drop ``obj`` (built-in name, mesh path or :class:`GraspObject`) and let it settle.

    ``seed`` fixes the release pose (hence the result: MuJoCo's dynamics are deterministic);
    ``tilt`` (rad, within [0, π]) the largest angle of the object's axis from world +z at release
    (:func:`release_quaternion`; default 20°: released upright, a little askew; ``math.pi``:
    uniformly random orientation);
    ``height`` the range (m) of the lowest point's release height above the table; ``scatter``
    (m) the half-width of the square of release positions around the table centre;
    ``max_time`` the simulated seconds after which the pose is returned even if still moving.
    """
    import mujoco

    from ..conventions import matrix_from_quat

    o = load_object(obj)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    if isinstance(tilt, bool) or not isinstance(tilt, (int, float, np.floating)) \
            or not 0.0 <= float(tilt) <= math.pi:
        raise ValueError(f"tilt must be an angle within [0, π] rad, got {tilt!r}")
    h_lo, h_hi = _check_range("height", height, 0.0, 1.0)
    if not (isinstance(scatter, (int, float)) and 0.0 <= scatter <= 0.3):
        raise ValueError(f"scatter must be within [0, 0.3] m, got {scatter!r}")
    if not (isinstance(max_time, (int, float)) and 0.0 < max_time <= 60.0):
        raise ValueError(f"max_time must be within (0, 60] s, got {max_time!r}")

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xD50F]))
    verts = np.concatenate([np.asarray(v, dtype=np.float64) for v, _ in o.parts])
    quat = release_quaternion(rng, float(tilt))
    low = float((verts @ matrix_from_quat(quat).T)[:, 2].min())
    pos = np.array([rng.uniform(-scatter, scatter), rng.uniform(-scatter, scatter),
                    rng.uniform(h_lo, h_hi) - low])

    model = mujoco.MjModel.from_xml_string(drop_model_xml(o))
    data = mujoco.MjData(model)
    data.qpos[:3], data.qpos[3:7] = pos, quat
    start = data.qpos[:7].copy()
    still = 0
    need = int(math.ceil(_REST_TIME / _TIMESTEP))
    steps = int(math.ceil(max_time / _TIMESTEP))
    settled = False
    for _ in range(steps):
        mujoco.mj_step(model, data)
        v = data.qvel
        if np.linalg.norm(v[:3]) < _REST_LINEAR and np.linalg.norm(v[3:6]) < _REST_ANGULAR:
            still += 1
            if still >= need:
                settled = True
                break
        else:
            still = 0
    q = data.qpos[3:7] / np.linalg.norm(data.qpos[3:7])
    p = data.qpos[:3].copy()
    sink = -float((verts @ matrix_from_quat(q).T)[:, 2].min() + p[2])
    p[2] += sink
    return DropResult(np.concatenate([p, q]), settled, float(data.time), start, sink, int(seed))
