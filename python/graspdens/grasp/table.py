"""The support table of a grasp trial: a half-space given by its frame in the object frame.

A table pose ``T`` ``(7,)`` ``[x y z qw qx qy qz]`` maps the *table frame* to the object frame;
the table is the half-space ``z ≤ 0`` of the table frame, its top the plane ``z = 0`` with
normal ``+z``. In the robot scenario (SPEC §10) the table frame is the world frame, so
``T = inv(object → world pose)``.

MuJoCo's ``plane`` geom is exactly such a half-space for collision (infinite, solid below its
surface): a hand geom below it has a negative signed distance, one above it within the contact
margin a positive one, so the simulator's conservative advancement treats it like a convex part
of the object. Its ``size`` only matters for rendering.
"""

from __future__ import annotations

import numpy as np

__all__ = ["validate_table", "table_geom_xml", "TABLE_GEOM", "height_above_table"]

#: Name of the table's geom in the trial model.
TABLE_GEOM = "table"
#: Half-size (m) of the drawn table square; collision is with the whole infinite plane.
_DRAWN_HALF_SIZE = 0.4
#: Largest distance (m) of the table frame's origin from the object frame's: beyond it the
#: table is out of the hand's reach anyway, and huge offsets lose MuJoCo's float precision.
_MAX_OFFSET = 100.0


def validate_table(table, *, tol: float = 1e-6) -> np.ndarray | None:
    """Check a table pose ``(7,)`` (table frame → object frame); ``None`` passes through.

    The quaternion must be unit to within ``tol`` (it is then renormalised exactly).
    """
    if table is None:
        return None
    try:
        t = np.array(table, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError("table must be a pose [x y z qw qx qy qz] (table frame -> object frame) "
                        "or None") from exc
    if t.shape != (7,):
        raise ValueError(f"table must be a pose of shape (7,) [x y z qw qx qy qz], got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("table pose contains NaN or infinite values")
    if np.max(np.abs(t[:3])) > _MAX_OFFSET:
        raise ValueError(f"table pose: position {t[:3].tolist()} is more than {_MAX_OFFSET:g} m "
                         "from the object; the table must support the object")
    n = float(np.linalg.norm(t[3:]))
    if abs(n - 1.0) > tol:
        raise ValueError(f"table pose: quaternion (qw, qx, qy, qz) must be unit, has norm {n:.9g}")
    t[3:] /= n
    return t


def table_geom_xml(table: np.ndarray, *, indent: str = "    ") -> str:
    """MJCF of the table: a static plane colliding with hand geoms only (``conaffinity`` 1,
    ``contype`` 0, like the object's convex parts)."""
    pos = " ".join(f"{c:.12g}" for c in table[:3])
    quat = " ".join(f"{c:.12g}" for c in table[3:])
    return (f'{indent}<geom name="{TABLE_GEOM}" type="plane" pos="{pos}" quat="{quat}" '
            f'size="{_DRAWN_HALF_SIZE} {_DRAWN_HALF_SIZE} 0.05" contype="0" conaffinity="1" '
            f'group="2" rgba="0.55 0.45 0.35 0.6"/>')


def height_above_table(table: np.ndarray, points) -> np.ndarray:
    """Signed height (m) of object-frame ``points`` (n, 3) above the table plane: ``n·(p − o)``
    with ``o``, ``n`` the table frame's origin and +z axis in the object frame."""
    from ..conventions import matrix_from_quat

    normal = matrix_from_quat(table[3:])[:, 2]
    return (np.asarray(points, dtype=np.float64) - table[:3]) @ normal
