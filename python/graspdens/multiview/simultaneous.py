"""Simultaneous point-to-plane registration of many views (the final refinement of :func:`learn_model`).

Refining one view at a time against the union of the others (leave-one-out ICP) lets the
views chase each other: each round moves every view towards where its neighbours *were*, and
with one fixed view among eight the common motions of the others are barely resisted, so the
poses random-walk away from the optimum (measured from the true poses of eight mug views: the
largest tilt error grew from 0.15° to 0.27° over six rounds). This module minimises the one
energy of all the views together instead (the simultaneous registration of Neugebauer 1997 and
Pulli 1999, here with every ordered pair of views):

    E = Σ_(i ≠ j) Σ_(p ∈ view i, paired with q ∈ view j) ((P_i p − P_j q) · R_j n_q)²

over the poses ``P_i`` (view → model), the first view held fixed (it fixes the frame). Pairs are
each moved point of view ``i`` and its nearest point of view ``j`` within ``max_distance``, with
normals within ``max_angle`` (so the two sides of a thin wall are not paired), re-found every
iteration. Linearised about the current poses with small motions ``(ω_i, t_i)`` applied about
the cloud's centroid ``c`` (``p ↦ c + exp(ω)(p − c) + t``; a rotation about the first sensor,
0.5–1 m away, would couple rotation and translation and condition the system badly), a residual
``r = (p − q) · n`` changes by

    dr = ((p − c) × n) · ω_i + n · t_i − ((p − c) × n) · ω_j − n · t_j

(to first order the motion of the target ``q`` and of its normal ``n`` both enter through
``j``, and their sum is exactly the negative of ``i``'s term). So each pair adds ``JᵀJ`` to the
blocks ``(i, i)`` and ``(j, j)``, ``−JᵀJ`` to ``(i, j)`` and ``(j, i)``, with ``J = [(p − c) × n, n]``,
and the 6(k − 1) × 6(k − 1) normal equation (48 unknowns for nine views) is solved at once.
A weak pull towards the starting poses (10⁻⁴ of the stiffest direction's curvature) keeps a
direction no pair constrains (a cylinder's turn about its own axis) where the assembly put it,
instead of letting noise decide it.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .measures import View

__all__ = ["register_simultaneously"]


def _pair_blocks(a: View, b: View, pa, pb, pb_inv, centre, max_distance, min_cos):
    """Normal-equation blocks of the pairs of ``a``'s points with ``b``'s surface:
    ``(JᵀJ, Jᵀr, count, Σ r²)`` with ``J`` the 6-vector of ``a``'s motion (``b``'s is ``−J``)."""
    rel = pb_inv @ pa                                 # a -> b's own frame, where b's tree lives
    local = a.fine @ rel[:3, :3].T + rel[:3, 3]
    dist, idx = b.fine_tree().query(local, distance_upper_bound=max_distance)
    ok = np.isfinite(dist)
    if not ok.any():
        return None
    n_a = a.fine_normals[ok] @ rel[:3, :3].T
    ok_idx = np.flatnonzero(ok)
    keep = np.einsum("ij,ij->i", n_a, b.fine_normals[idx[ok]]) >= min_cos
    if keep.sum() < 6:
        return None
    rows = ok_idx[keep]
    # Residuals and Jacobians in the model frame.
    p = a.fine[rows] @ pa[:3, :3].T + pa[:3, 3]
    q = b.fine[idx[rows]] @ pb[:3, :3].T + pb[:3, 3]
    n = b.fine_normals[idx[rows]] @ pb[:3, :3].T
    r = np.einsum("ij,ij->i", p - q, n)
    jac = np.hstack([np.cross(p - centre, n), n])
    return jac.T @ jac, jac.T @ r, len(r), float(r @ r)


def _motion(pose, start, centre):
    """``(ω, t)`` of the motion ``pose ∘ start⁻¹`` written as ``p ↦ c + exp(ω)(p − c) + t``."""
    m = pose @ np.linalg.inv(start)
    return np.concatenate([Rotation.from_matrix(m[:3, :3]).as_rotvec(),
                           m[:3, 3] - centre + m[:3, :3] @ centre])


def _anchored_step(h, g, offsets, radius, anchor):
    """Gauss–Newton step of the energy plus a weak pull towards the starting poses:

        min_y  ‖J S y + r‖² + w ‖o' + y‖²,   w = anchor · λ_max(S H S),

    in units of point motion: ``S`` scales each view's rotation by ``1 / radius`` (so ``y`` is
    metres of motion at the object's extent), ``o'`` are the motions made since the start
    (:func:`_motion`) in those units, and the step is ``x = S y``. Directions the pairs constrain
    (curvature ≫ ``w``) move as without the pull; a direction they barely constrain — a view of
    a cylinder turned about its axis, of a sphere about its centre — stays where the assembly
    put it, a placement chosen against free space (which this energy knows nothing of),
    instead of being walked away by noise and the switching of pairs."""
    scale = np.tile(np.r_[np.full(3, 1.0 / radius), np.ones(3)], len(g) // 6)
    hs = h * np.outer(scale, scale)
    # Never quite zero: a view that lost all its pairs (or a flat direction with anchor=0)
    # would make the system singular; 10⁻¹² holds it without moving anything else.
    w = max(anchor, 1e-12) * max(float(np.linalg.eigvalsh(hs)[-1]), 1e-300)
    y = np.linalg.solve(hs + w * np.eye(len(g)), -g * scale - w * offsets / scale)
    return y * scale


def register_simultaneously(views: list[View], voxel: float, *, distances=(1.0, 0.5),
                            iterations: int = 10, max_angle: float = np.radians(45.0),
                            tolerance: float = 1e-7, anchor: float = 1e-4) -> dict:
    """Refine the poses of ``views`` (``view.pose``, 4 × 4 view → model; the first is held
    fixed) by minimising the simultaneous point-to-plane energy (module docstring) on the
    views' half-voxel grids, in passes with pairs within each of ``distances`` (voxels), at most
    ``iterations`` Gauss–Newton steps per pass, until no point moves by more than ``tolerance``
    metres. Noise-free views converge in about five steps; on noisy ones the pairs keep
    switching and the steps never quite stop, but more of them change nothing consistently
    (eight Kinect views, seeds 1–2 of the wine glass and the goblet: the largest sensor-origin
    error 0.62 / 1.42 / 0.51 / 0.59 voxel after 10 steps per pass, 0.57 / 1.42 / 0.62 / 0.42
    after 100), so 10 it is. ``anchor``: the weight of
    the pull towards the starting poses, as a fraction of the stiffest direction's curvature
    (:func:`_anchored_step`). Sets ``view.pose``; returns ``{"iterations": [...per pass],
    "rms": metres}`` (``rms``: the point-to-plane RMS of the last step's pairs)."""
    if not all(isinstance(v, View) and v.pose is not None for v in views):
        raise TypeError("register_simultaneously: views must be prepared Views with a pose each")
    if not (np.isfinite(voxel) and voxel > 0):
        raise ValueError(f"register_simultaneously: voxel must be a positive number of metres, got {voxel!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or not 1 <= iterations <= 1000:
        raise ValueError(f"register_simultaneously: iterations must be an int in [1, 1000], got {iterations!r}")
    if not (np.isfinite(anchor) and anchor >= 0):
        raise ValueError(f"register_simultaneously: anchor must be a finite number >= 0, got {anchor!r}")
    if not distances or not all(np.isfinite(d) and d > 0 for d in distances):
        raise ValueError(f"register_simultaneously: distances must be positive numbers of voxels, got {distances!r}")
    k = len(views)
    poses = [np.array(v.pose, dtype=np.float64) for v in views]
    if k < 2:
        return {"iterations": [], "rms": 0.0}
    min_cos = float(np.cos(max_angle))
    centre = np.mean([v.fine.mean(axis=0) @ p[:3, :3].T + p[:3, 3] for v, p in zip(views, poses)], axis=0)
    # The clouds' radius about the centre: the lever that turns a rotation into point motion.
    radius = max(float(np.linalg.norm(v.fine @ p[:3, :3].T + p[:3, 3] - centre, axis=1).max())
                 for v, p in zip(views, poses))
    start = [p.copy() for p in poses]
    used, rms = [], float("nan")
    for dmax in distances:
        it = 0
        for it in range(1, iterations + 1):
            h = np.zeros((6 * k, 6 * k))
            g = np.zeros(6 * k)
            count, total = 0, 0.0
            inverses = [np.linalg.inv(p) for p in poses]
            for i in range(k):
                for j in range(k):
                    if i == j:
                        continue
                    blocks = _pair_blocks(views[i], views[j], poses[i], poses[j], inverses[j], centre,
                                          dmax * voxel, min_cos)
                    if blocks is None:
                        continue
                    jtj, jtr, c, rr = blocks
                    si, sj = slice(6 * i, 6 * i + 6), slice(6 * j, 6 * j + 6)
                    h[si, si] += jtj
                    h[sj, sj] += jtj
                    h[si, sj] -= jtj
                    h[sj, si] -= jtj
                    g[si] += jtr
                    g[sj] -= jtr
                    count += c
                    total += rr
            if count == 0:
                break
            rms = float(np.sqrt(total / count))
            free = slice(6, 6 * k)                                  # the first view is fixed
            offsets = np.concatenate([_motion(p, p0, centre) for p, p0 in zip(poses[1:], start[1:])])
            x = _anchored_step(h[free, free], g[free], offsets, radius, anchor).reshape(k - 1, 6)
            for i, motion in enumerate(x, start=1):
                step = np.eye(4)
                step[:3, :3] = Rotation.from_rotvec(motion[:3]).as_matrix()
                step[:3, 3] = centre - step[:3, :3] @ centre + motion[3:]
                poses[i] = step @ poses[i]
            if float(np.max(np.linalg.norm(x[:, 3:], axis=1) + np.linalg.norm(x[:, :3], axis=1) * radius)) < tolerance:
                break
        used.append(it)
    for v, p in zip(views, poses):
        v.pose = p
    return {"iterations": used, "rms": rms}
