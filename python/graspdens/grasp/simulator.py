"""Kinematic grasp trials in MuJoCo: the thesis' GraspIt! protocol (Section 5.4.2, SPEC §6).

A trial at grasp pose ``x`` (hand frame → object frame, ``[x y z qw qx qy qz]``, m):

1. the fully open hand is placed at ``x``; if it intersects the object → ``"initial collision"``;
2. the hand moves up to ``approach`` (5 mm) along its +z, stopping at contact;
3. the fingers close with Barrett breakaway: while a finger's proximal and distal links are free
   the flexion θ advances and the distal angle follows at θ/3; a proximal contact stops the
   proximal link, the distal link keeps closing (at θ/3 of the continuing flexion); a distal
   contact (or the joint limit) stops the finger;
4. the contacts (pairs closer than ``touch``) give Ferrari–Canny ε in the object frame with
   friction 0.3 on the links and 0.2 on the palm; success iff ε > ``threshold`` (0.05).

No dynamics: every step sets ``qpos`` and runs ``mj_kinematics`` + ``mj_collision`` (the part
of ``mj_fwdPosition`` that collision needs). Motion is *conservative advancement*: hand geoms
carry a contact margin ``lookahead``, so MuJoCo reports each nearby (link, convex part) pair with
its separation ``d``; a link whose points move at most ``v`` metres per radian (or per metre of
approach) can advance by ``(d − touch/2)/v`` without ever penetrating. Far from the object a
finger sweeps ``lookahead/v`` per query; near it the steps shrink geometrically until the gap
is below ``touch`` (0.5 mm), which is the contact tolerance (GraspIt's contact threshold).

With a ``table`` (:mod:`graspdens.grasp.table`: the half-space ``z ≤ 0`` of a frame given in the
object frame) the hand also collides with it: a hand penetrating it at the start pose fails with
``"initial collision"``, and the approach and the closing stop links at the table exactly as at
the object (the table's gaps enter the same conservative steps). Table contacts stop motion but
never enter ε: only hand–object contacts are wrenches on the object.

Bounds on the settings (so that every trial is a bounded amount of work, issue 11): the
approach at most :data:`MAX_APPROACH` (each approach step advances at least ``touch/2``, and
the approach, like the closing, is also capped at ``max_queries`` queries); ``touch`` at least
:data:`MIN_TOUCH`; ``lookahead`` at most :data:`MAX_LOOKAHEAD` (MuJoCo's collision buffers grow
with the margin); friction coefficients at most :data:`MAX_FRICTION`; ``edges`` at most
:data:`MAX_EDGES`; ``max_queries`` at most :data:`MAX_QUERIES`.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from .hand import BARRETT, FINGERS, LINKS, BarrettGeometry, hand_body_xml
from .objects import BUILTIN_OBJECTS, GraspObject, load_object
from .quality import ferrari_canny
from .table import TABLE_GEOM, table_geom_xml, validate_table

__all__ = ["GraspSimulator", "TrialResult", "Contacts", "REASONS", "validate_poses",
           "MAX_APPROACH", "MAX_LOOKAHEAD", "MIN_TOUCH", "MAX_FRICTION", "MAX_EDGES", "MAX_QUERIES"]

REASONS = ("initial collision", "no contact", "not force-closure", "success")
#: Order of ``TrialResult.joints``.
JOINT_NAMES = ("spread", "f1_prox", "f1_dist", "f2_prox", "f2_dist", "f3_prox", "f3_dist")

#: Largest ``approach`` (m): 20 times the protocol's 5 mm, far beyond any use of the protocol.
MAX_APPROACH = 0.1
#: Largest ``lookahead`` (m): a margin larger than the hand makes every pair a "near" pair.
MAX_LOOKAHEAD = 0.05
#: Smallest ``touch`` (m): 1 µm; below it the geometric step shrinking needs unbounded queries.
MIN_TOUCH = 1e-6
#: Largest friction coefficient: real materials stay below ~2; far larger values only break
#: the friction-cone arithmetic of Ferrari–Canny.
MAX_FRICTION = 10.0
#: Most friction-cone edges per contact (the hull's cost grows with the edge count).
MAX_EDGES = 64
#: Largest ``max_queries`` (per approach and per closing).
MAX_QUERIES = 100_000
#: Geom label of the table in ``GraspSimulator._link_of_geom`` (the object's parts are −1).
_TABLE_LABEL = -2


@dataclass(frozen=True)
class Contacts:
    """Hand–object contacts in the object frame.

    ``positions`` (n, 3) m; ``normals`` (n, 3) unit, pointing from the contact into the object;
    ``links`` (n,) int index into ``LINKS`` (0 palm, 1 f1_prox, 2 f1_dist, ...);
    ``distances`` (n,) m, the pair's separation (≤ touch; negative = slight overlap).
    """

    positions: np.ndarray
    normals: np.ndarray
    links: np.ndarray
    distances: np.ndarray

    def __len__(self) -> int:
        return len(self.links)

    @property
    def link_names(self) -> list[str]:
        return [LINKS[i] for i in self.links]

    def __repr__(self) -> str:
        return f"Contacts(n={len(self)}, links={sorted(set(self.link_names))})"


@dataclass(frozen=True)
class TrialResult:
    """Outcome of one grasp trial.

    ``epsilon`` is Ferrari–Canny ε (0.0 when no grasp was evaluated: initial collision or no
    contact); ``reason`` one of :data:`REASONS`; ``joints`` the final (7,) joint angles in rad,
    ordered as :data:`JOINT_NAMES` (zero = fully open, distal angles beyond their 40° offset);
    ``pose`` the final hand pose after the approach; ``approach`` the distance moved (m).
    """

    success: bool
    epsilon: float
    reason: str
    contacts: Contacts
    joints: np.ndarray
    pose: np.ndarray
    approach: float = 0.0

    def __repr__(self) -> str:
        return (f"TrialResult(success={self.success}, epsilon={self.epsilon:.4g}, "
                f"reason={self.reason!r}, contacts={self.contacts!r}, "
                f"approach={self.approach * 1e3:.2f} mm)")


def validate_poses(poses, *, tol: float = 1e-6) -> np.ndarray:
    """Check grasp poses ``(7,)`` or ``(n, 7)`` ``[x y z qw qx qy qz]``; returns ``(n, 7)``.

    Quaternions must be unit to within ``tol`` (they are then renormalised exactly).
    """
    try:
        p = np.array(poses, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError("pose must be a numeric array [x y z qw qx qy qz]") from exc
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 7:
        raise ValueError(f"pose must have shape (7,) or (n, 7) [x y z qw qx qy qz], got {np.shape(poses)}")
    if not np.all(np.isfinite(p)):
        bad = int(np.nonzero(~np.all(np.isfinite(p), axis=1))[0][0])
        raise ValueError(f"pose {bad} contains NaN or infinite values")
    qn = np.linalg.norm(p[:, 3:], axis=1)
    off = np.abs(qn - 1.0) > tol
    if np.any(off):
        i = int(np.nonzero(off)[0][0])
        raise ValueError(f"pose {i}: quaternion (qw, qx, qy, qz) must be unit, has norm {qn[i]:.9g}")
    p[:, 3:] /= qn[:, None]
    return p


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def model_xml(obj: GraspObject, geometry: BarrettGeometry = BARRETT, *, lookahead: float = 0.008,
              visual: bool = False, table: np.ndarray | None = None) -> str:
    """MJCF of the object (fixed, its frame = world), the optional table and the floating hand.

    Object convex parts and the table collide (``conaffinity`` 1) with hand geoms only. With
    ``visual`` the visual mesh is added as a non-colliding geom (for rendering). ``table``: a
    validated table pose (table frame → object frame), see :mod:`graspdens.grasp.table`.
    """
    assets, geoms = [], []
    for k, (v, _f) in enumerate(obj.parts):
        # Vertices suffice: MuJoCo collides a mesh geom as the convex hull of its vertices.
        verts = " ".join(f"{c:.7g}" for c in np.asarray(v).ravel())
        assets.append(f'    <mesh name="part{k}" vertex="{verts}"/>')
        geoms.append(f'    <geom name="part{k}" type="mesh" mesh="part{k}" contype="0" '
                     f'conaffinity="1" group="3" rgba="0.8 0.5 0.3 0.5"/>')
    if visual:
        v = " ".join(f"{c:.7g}" for c in obj.vertices.ravel())
        f = " ".join(str(int(i)) for i in obj.faces.ravel())
        assets.append(f'    <mesh name="visual" vertex="{v}" face="{f}"/>')
        geoms.append('    <geom name="visual" type="mesh" mesh="visual" contype="0" conaffinity="0" '
                     'group="1" rgba="0.85 0.82 0.75 1"/>')
        assets.append('    <texture name="sky" type="skybox" builtin="gradient" rgb1="1 1 1" '
                      'rgb2="0.75 0.8 0.88" width="64" height="64"/>')
    if table is not None:
        geoms.append(table_geom_xml(table))
    return "\n".join([
        '<mujoco model="grasp_trial">',
        '  <compiler angle="radian" autolimits="true"/>',
        # No dynamics is ever run; the options only keep the compiled model lean.
        '  <option gravity="0 0 0"/>',
        '  <size memory="4M"/>',
        '  <visual><global offwidth="1280" offheight="960"/>'
        '<headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/></visual>',
        '  <asset>', *assets, '  </asset>',
        '  <worldbody>',
        '    <light pos="0.3 -0.3 0.6" dir="-0.4 0.4 -0.8" diffuse="0.8 0.8 0.8"/>',
        '    <light pos="-0.3 0.3 0.6" dir="0.4 -0.4 -0.8" diffuse="0.4 0.4 0.4"/>',
        *geoms,
        hand_body_xml(geometry, margin=lookahead),
        '  </worldbody>',
        '</mujoco>',
    ])


@dataclass
class TrialStats:
    """Cumulative time (s) and MuJoCo queries per phase, for benchmarks."""

    trials: int = 0
    queries: int = 0
    capped: int = 0      # closings stopped by ``max_queries``
    seconds: dict = field(default_factory=lambda: dict(collision=0.0, approach=0.0,
                                                       closing=0.0, quality=0.0))

    def reset(self) -> None:
        self.trials = 0
        self.queries = 0
        self.capped = 0
        for k in self.seconds:
            self.seconds[k] = 0.0


class GraspSimulator:
    """Grasp trials of a Barrett hand on one object (SPEC §6 protocol, see module doc).

    Parameters
    ----------
    obj : "goblet", "mug", "teapot", "wine_glass", a mesh path, or a :class:`GraspObject`.
    spread : finger 1–2 spread (rad, 0 = both opposing finger 3), fixed during a trial.
    friction, palm_friction : Coulomb coefficients of links and palm on the object.
    threshold : success iff ε > threshold.
    approach : maximum forward motion along +z before closing (m).
    touch : contact tolerance (m): pairs closer than this are contacts; motion stops there.
    lookahead : contact margin (m) used to step safely; larger = fewer, costlier queries.
    edges : friction-cone edges per contact.
    max_queries : safety cap on collision queries per approach and per closing (a finger
        grazing the object at just above ``touch`` would otherwise crawl); reaching it stops
        all fingers.
    table : ``None`` (no table) or the pose ``(7,)`` of the table frame in the object frame;
        the table is that frame's half-space ``z ≤ 0`` (see :mod:`graspdens.grasp.table`).

    Ranges: ``0 ≤ approach ≤ MAX_APPROACH``, ``MIN_TOUCH ≤ touch < lookahead ≤ MAX_LOOKAHEAD``,
    ``0 ≤ friction, palm_friction ≤ MAX_FRICTION``, ``3 ≤ edges ≤ MAX_EDGES``,
    ``1 ≤ max_queries ≤ MAX_QUERIES`` (module constants; module doc for why).
    """

    def __init__(self, obj, *, spread: float = 0.0, friction: float = 0.3,
                 palm_friction: float = 0.2, threshold: float = 0.05, approach: float = 0.005,
                 touch: float = 5e-4, lookahead: float = 0.008, edges: int = 8,
                 max_queries: int = 400, geometry: BarrettGeometry = BARRETT, table=None):
        _refuse_directory(obj)
        self.object = load_object(obj)
        table = validate_table(table)
        g = geometry
        for name, val in (("spread", spread), ("friction", friction),
                          ("palm_friction", palm_friction), ("threshold", threshold),
                          ("approach", approach), ("touch", touch), ("lookahead", lookahead)):
            if not isinstance(val, (int, float, np.floating, np.integer)) or not math.isfinite(val):
                raise ValueError(f"{name} must be a finite number, got {val!r}")
        if not g.spread_range[0] <= spread <= g.spread_range[1]:
            raise ValueError(f"spread must be within [0, π] rad, got {spread}")
        for name, val in (("friction", friction), ("palm_friction", palm_friction)):
            if not 0 <= val <= MAX_FRICTION:
                raise ValueError(f"{name} must be within [0, {MAX_FRICTION:g}], got {val}")
        if not 0 <= approach <= MAX_APPROACH:
            raise ValueError(f"approach must be within [0, {MAX_APPROACH:g}] m, got {approach}")
        if isinstance(edges, bool) or not isinstance(edges, (int, np.integer)) \
                or not 3 <= edges <= MAX_EDGES:
            raise ValueError(f"edges must be an int within [3, {MAX_EDGES}], got {edges!r}")
        if isinstance(max_queries, bool) or not isinstance(max_queries, (int, np.integer)) \
                or not 1 <= max_queries <= MAX_QUERIES:
            raise ValueError(f"max_queries must be an int within [1, {MAX_QUERIES}], "
                             f"got {max_queries!r}")
        if not MIN_TOUCH <= touch < lookahead <= MAX_LOOKAHEAD:
            raise ValueError(f"need {MIN_TOUCH:g} <= touch < lookahead <= {MAX_LOOKAHEAD:g} m, "
                             f"got touch={touch}, lookahead={lookahead}")
        self._config = dict(spread=float(spread), friction=float(friction),
                            palm_friction=float(palm_friction), threshold=float(threshold),
                            approach=float(approach), touch=float(touch),
                            lookahead=float(lookahead), edges=int(edges),
                            max_queries=int(max_queries), geometry=geometry, table=table)
        self.spread = float(spread)
        self.friction = float(friction)
        self.palm_friction = float(palm_friction)
        self.threshold = float(threshold)
        self.approach = float(approach)
        self.touch = float(touch)
        self.lookahead = float(lookahead)
        self.edges = int(edges)
        self.max_queries = int(max_queries)
        self.geometry = g
        self.table = table
        self.stats = TrialStats()

        self.model = mujoco.MjModel.from_xml_string(model_xml(self.object, g, lookahead=lookahead,
                                                              table=table))
        self.data = mujoco.MjData(self.model)
        m = self.model
        jadr = lambda n: int(m.joint(n).qposadr[0])  # noqa: E731
        self._spread_adr = [jadr("f1_spread"), jadr("f2_spread")]
        self._prox_adr = np.array([jadr(f"f{k}_prox") for k in FINGERS])
        self._dist_adr = np.array([jadr(f"f{k}_dist") for k in FINGERS])
        # geom id -> link index (0 palm, 1 + 2(k-1) proximal, 2 + 2(k-1) distal), -1 object.
        self._link_of_geom = np.full(m.ngeom, -1, dtype=np.int64)
        for i, name in enumerate(LINKS):
            self._link_of_geom[m.geom(name).id] = i
        if table is not None:
            self._link_of_geom[m.geom(TABLE_GEOM).id] = _TABLE_LABEL
        # Speed bounds (m per rad of the driving joint) of each link's points, see module doc.
        rp, rd = g.proximal_reach(), g.distal_reach()
        self._v_prox = rp                                    # proximal link, per rad of θ
        self._v_dist_coupled = g.proximal_length + rd * (1 + g.distal_ratio)  # distal, per rad θ
        self._v_dist_alone = rd                              # distal, per rad of its own angle
        self._theta_max = g.proximal_range[1]
        self._phi_max = g.distal_range[1]

    # ------------------------------------------------------------------ MuJoCo queries
    def _query(self) -> np.ndarray:
        """Per-link minimum separation (m, +inf if beyond ``lookahead``) at the current qpos."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        self.stats.queries += 1
        gaps = np.full(len(LINKS), np.inf)
        n = d.ncon
        if n:
            con = d.contact
            links = self._link_of_geom[con.geom[:n]].max(axis=1)
            np.minimum.at(gaps, links, con.dist[:n])
        return gaps

    def _contacts(self) -> Contacts:
        """Hand–object contacts (pairs within ``touch``) at the last query, object frame =
        world. Hand–table pairs are left out: the table is not part of the grasped object."""
        d = self.data
        n = d.ncon
        if n == 0:
            return _EMPTY
        con = d.contact
        dist = np.array(con.dist[:n])
        lg_all = self._link_of_geom[con.geom[:n]]
        keep = (dist <= self.touch) & (lg_all.min(axis=1) == -1)
        lg = lg_all[keep]
        # MuJoCo's normal points from geom1 to geom2; we want hand -> object (into the object).
        sign = np.where(lg[:, 0] >= 0, 1.0, -1.0)
        normals = con.frame[:n, :3][keep] * sign[:, None]
        return Contacts(np.array(con.pos[:n][keep]), normals, lg.max(axis=1), dist[keep])

    def _set_pose(self, pos: np.ndarray, quat: np.ndarray) -> None:
        self.data.qpos[0:3] = pos
        self.data.qpos[3:7] = quat

    # ------------------------------------------------------------------ protocol
    def trial(self, pose) -> TrialResult:
        """Run one trial at ``pose`` (7,) ``[x y z qw qx qy qz]`` (hand → object frame, m)."""
        p = validate_poses(pose)
        if len(p) != 1:
            raise ValueError(f"trial() takes one pose (7,), got {len(p)}; use trials()")
        return self._trial(p[0])

    def trials(self, poses, *, workers: int | None = None, executor: str = "process",
               progress: bool = True, chunksize: int | None = None, out=None) -> list:
        """Run trials for ``poses`` (n, 7); results in input order, identical for any executor.

        ``executor``: ``"process"`` (our own worker processes, ``workers`` defaults to the CPU
        count; ``workers=1`` runs in this process), or ``"ray"`` (actors on the Ray cluster
        ``ray.init`` connects to; ``workers`` = number of actors). With ``out`` (a directory)
        every chunk of results is written there as it finishes and the same call again resumes,
        running only the missing trials (:mod:`graspdens.grasp.checkpoint`).
        """
        poses = validate_poses(poses)
        if out is not None:
            from .checkpoint import run_trials_checkpointed
            return run_trials_checkpointed(self, poses, out, workers=workers, executor=executor,
                                           progress=progress, chunksize=chunksize)
        from .parallel import run_trials
        return run_trials(self, poses, workers=workers, executor=executor,
                          progress=progress, chunksize=chunksize)

    def initial_collision(self, poses) -> np.ndarray:
        """Which start poses ``(n, 7)`` (or one ``(7,)``) make the open hand penetrate the object
        or the table: ``(n,)`` bool. Step 1 of the protocol alone (one collision query per pose,
        tens of microseconds), for feasibility filters that must screen many candidates."""
        p = validate_poses(poses)
        return np.array([bool(np.min(self._place(x)) < 0.0) for x in p], dtype=bool)

    def _place(self, pose: np.ndarray) -> np.ndarray:
        """Put the fully open hand at ``pose``; return the link–object gaps (m)."""
        d = self.data
        d.qpos[:] = 0.0
        d.qpos[self._spread_adr] = self.spread
        self._set_pose(pose[:3], pose[3:])
        return self._query()

    def _trial(self, pose: np.ndarray) -> TrialResult:
        st = self.stats
        st.trials += 1
        d = self.data
        t0 = time.perf_counter()
        pos0, quat = pose[:3], pose[3:]
        approach_dir = _quat_to_mat(quat)[:, 2]
        gaps = self._place(pose)
        t1 = time.perf_counter()
        st.seconds["collision"] += t1 - t0
        if np.min(gaps) < 0.0:
            return self._result(False, 0.0, REASONS[0], _EMPTY, pose, 0.0)

        # --- approach: every hand point moves 1 m per m along +z.
        s = 0.0
        half = 0.5 * self.touch
        # Each step advances at least touch/2 (gap > touch), so at most 2·approach/touch steps;
        # the query cap bounds it independently of the settings.
        for _ in range(self.max_queries):
            if s >= self.approach:
                break
            gap = float(np.min(gaps))
            if gap <= self.touch:
                break
            s = min(self.approach, s + (min(gap, self.lookahead) - half))
            self._set_pose(pos0 + s * approach_dir, quat)
            gaps = self._query()
        t2 = time.perf_counter()
        st.seconds["approach"] += t2 - t1

        # --- closing with breakaway, all fingers advancing in parallel.
        theta = np.zeros(3)           # flexion DOF (drives the distal at theta/3)
        prox = np.zeros(3)            # proximal angle (theta until the proximal touches)
        phase = np.zeros(3, dtype=np.int8)   # 0 coupled, 1 distal only, 2 stopped
        ratio = self.geometry.distal_ratio
        look = self.lookahead
        budget = self.max_queries
        while True:
            for i in range(3):
                if phase[i] == 2:
                    continue
                gp, gd = gaps[1 + 2 * i], gaps[2 + 2 * i]
                if gd <= self.touch:
                    phase[i] = 2
                    continue
                if phase[i] == 0 and gp <= self.touch:
                    phase[i] = 1
                if phase[i] == 0:
                    step = min((min(gp, look) - half) / self._v_prox,
                               (min(gd, look) - half) / self._v_dist_coupled)
                    theta[i] = min(theta[i] + step, self._theta_max)
                    prox[i] = theta[i]
                    if theta[i] >= self._theta_max:
                        phase[i] = 2
                else:
                    # distal alone: its angle theta*ratio advances, speed bound per rad of it
                    phi = min(theta[i] * ratio + (min(gd, look) - half) / self._v_dist_alone,
                              self._phi_max)
                    theta[i] = phi / ratio
                    if phi >= self._phi_max:
                        phase[i] = 2
            d.qpos[self._prox_adr] = prox
            d.qpos[self._dist_adr] = theta * ratio
            budget -= 1
            gaps = self._query()
            # A finger that just hit its limit is checked once more (loop re-entry) only if
            # others still move; its final contacts are read from the last query anyway.
            if np.all(phase == 2):
                break
            if budget <= 0:
                st.capped += 1
                break
        t3 = time.perf_counter()
        st.seconds["closing"] += t3 - t2

        contacts = self._contacts()
        final_pose = np.concatenate([pos0 + s * approach_dir, quat])
        if len(contacts) == 0:
            res = self._result(False, 0.0, REASONS[1], contacts, final_pose, s)
        else:
            mu = np.where(contacts.links == 0, self.palm_friction, self.friction)
            eps = ferrari_canny(contacts.positions, contacts.normals, friction=mu,
                                center=self.object.center, radius=self.object.radius,
                                edges=self.edges)
            ok = eps > self.threshold
            res = self._result(ok, eps, REASONS[3] if ok else REASONS[2], contacts, final_pose, s)
        st.seconds["quality"] += time.perf_counter() - t3
        return res

    def _result(self, success, eps, reason, contacts, pose, s) -> TrialResult:
        q = self.data.qpos
        joints = np.array([q[self._spread_adr[0]], q[self._prox_adr[0]], q[self._dist_adr[0]],
                           q[self._prox_adr[1]], q[self._dist_adr[1]],
                           q[self._prox_adr[2]], q[self._dist_adr[2]]])
        return TrialResult(bool(success), float(eps), reason, contacts, joints,
                           np.array(pose, dtype=np.float64), float(s))

    # ------------------------------------------------------------------ pickling
    def __reduce__(self):
        # Workers rebuild the MuJoCo model from the same inputs instead of pickling it.
        return (_rebuild, (self.object, self._config))


def _rebuild(obj, config):
    return GraspSimulator(obj, **config)


def _refuse_directory(obj) -> None:
    """A directory given as the object gets a clear error (not "mesh file not found")."""
    if isinstance(obj, str) and obj in BUILTIN_OBJECTS:
        return
    if isinstance(obj, (str, os.PathLike)) and Path(obj).is_dir():
        raise ValueError(f"{os.fspath(obj)!r} is a directory, expected a mesh file "
                         f"(.obj .stl .ply .off .glb .gltf) or a built-in name "
                         f"({', '.join(BUILTIN_OBJECTS)})")


_EMPTY = Contacts(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0))
