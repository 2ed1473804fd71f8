"""Coloured polyhedra, tabletop stereo scenes and their true 3-D edges (tests, benchmarks).

* :func:`colour_faces` paints each planar face of a mesh (coplanar triangles grouped by their
  normal) with a colour of a palette.
* :func:`true_edges` lists the 3-D line segments a camera can see as image edges in a scene
  of meshes: feature edges (dihedral angle above ``feature_angle``), boundary edges, and
  contour-generator edges (between a face turned towards the camera and one turned away —
  the silhouettes of curved objects' tessellations).
* :func:`tabletop_scene` places a target on a grey table among coloured primitives and
  returns the objects, the target pose and a stereo rig looking at the target.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..conventions import matrix_from_pose, pose_from_matrix
from .render import StereoRig, look_at

__all__ = ["PALETTE", "colour_faces", "distance_to_segments", "tabletop_scene", "true_edges"]

#: Distinct, saturated face colours (RGB 0–255), far apart under the default σ_c = 0.1.
PALETTE = np.array([[220, 40, 40], [40, 190, 60], [40, 70, 220], [230, 210, 40], [40, 200, 210],
                    [200, 50, 200], [240, 140, 30], [120, 60, 20]], dtype=np.uint8)


def colour_faces(mesh, colours=PALETTE, *, decimals: int = 4):
    """A copy of ``mesh`` whose planar faces carry ``colours`` (RGB uint8, cycled) in order of
    first appearance of each distinct face normal."""
    m = mesh.copy()
    keys = np.round(m.face_normals, decimals)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    rank = np.argsort(np.argsort(first))  # plane index by first appearance
    rgb = np.asarray(colours, dtype=np.uint8)[rank[inverse.ravel()] % len(colours)]
    m.visual.face_colors = np.hstack([rgb, np.full((len(rgb), 1), 255, np.uint8)])
    return m


def true_edges(objects, camera_centre, *, feature_angle: float = np.radians(30.0)) -> NDArray[np.float64]:
    """``(m, 2, 3)`` world segments: feature, boundary and contour edges of the posed meshes."""
    eye = np.asarray(camera_centre, dtype=np.float64)
    out = []
    for mesh, pose in objects:
        m = matrix_from_pose(pose)
        v = mesh.vertices @ m[:3, :3].T + m[:3, 3]
        n = mesh.face_normals @ m[:3, :3].T
        centre = v[mesh.faces].mean(axis=1)
        front = np.einsum("ij,ij->i", n, eye - centre) > 0
        adj, edges = mesh.face_adjacency, mesh.face_adjacency_edges
        sharp = mesh.face_adjacency_angles > feature_angle
        contour = front[adj[:, 0]] != front[adj[:, 1]]
        keep = edges[sharp | contour]
        # Boundary edges: those used by one face only.
        e = np.sort(mesh.edges, axis=1)
        uniq, count = np.unique(e, axis=0, return_counts=True)
        keep = np.vstack([keep, uniq[count == 1]])
        out.append(v[keep])
    return np.concatenate(out, axis=0) if out else np.zeros((0, 2, 3))


def distance_to_segments(points, segments, *, chunk: int = 256) -> NDArray[np.float64]:
    """Distance of each point ``(n, 3)`` to the nearest of ``segments`` ``(m, 2, 3)``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    a, b = segments[:, 0], segments[:, 1]
    ab = b - a
    ll = np.maximum((ab * ab).sum(axis=1), 1e-300)
    out = np.empty(len(p))
    for i in range(0, len(p), chunk):
        q = p[i:i + chunk, None, :]
        t = np.clip(((q - a) * ab).sum(-1) / ll, 0.0, 1.0)
        out[i:i + chunk] = np.linalg.norm(q - (a + t[..., None] * ab), axis=-1).min(axis=1)
    return out


def _primitive(rng, size):
    import trimesh

    if rng.random() < 0.5:
        return trimesh.creation.box(extents=size * rng.uniform(0.3, 1.0, 3))
    return trimesh.creation.cylinder(radius=size * rng.uniform(0.15, 0.35), height=size * rng.uniform(0.4, 1.0),
                                     sections=32)


def _rest_on_table(mesh, rng, xy):
    """Pose (4 × 4) of ``mesh`` turned about z at random, lowest point on z = 0, centred at xy."""
    a = rng.uniform(0, 2 * np.pi)
    m = np.eye(4)
    m[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    v = mesh.vertices @ m[:3, :3].T
    lo, hi = v.min(axis=0), v.max(axis=0)
    m[:3, 3] = [xy[0] - (lo[0] + hi[0]) / 2, xy[1] - (lo[1] + hi[1]) / 2, -lo[2]]
    return m


def tabletop_scene(target, *, seed: int = 0, n_clutter=(2, 4), distance=(0.45, 0.6),
                   elevation=(np.radians(30.0), np.radians(55.0)), width: int = 640, height: int = 480,
                   fovy: float = np.radians(45.0), baseline: float = 0.12):
    """``(objects, target pose (7,), rig)``: the (coloured) ``target`` on a grey table among
    2–4 single-coloured boxes and cylinders, and a stereo rig looking at it from a random
    azimuth, ``elevation`` and ``distance`` (metres). ``objects[0]`` is the target,
    ``objects[-1]`` the table (a 0.6 m square, 2 cm thick, top at z = 0)."""
    import trimesh

    rng = np.random.default_rng(seed)
    size = float(np.linalg.norm(target.extents))
    pose_t = _rest_on_table(target, rng, np.zeros(2))
    objects = [(target, pose_from_matrix(pose_t))]
    placed = [(np.zeros(2), size / 2)]
    for _ in range(int(rng.integers(n_clutter[0], n_clutter[1] + 1))):
        mesh = _primitive(rng, size * 0.8)
        r = float(np.linalg.norm(mesh.extents[:2])) / 2
        for _ in range(30):
            ang, dist = rng.uniform(0, 2 * np.pi), rng.uniform(size / 2 + r + 0.01, size / 2 + r + 0.12)
            xy = dist * np.array([np.cos(ang), np.sin(ang)])
            if all(np.linalg.norm(xy - c) > r + rc + 0.005 for c, rc in placed) and np.all(np.abs(xy) + r < 0.28):
                placed.append((xy, r))
                colour = np.append(rng.integers(30, 230, 3), 255).astype(np.uint8)
                mesh.visual.face_colors = np.tile(colour, (len(mesh.faces), 1))
                objects.append((mesh, pose_from_matrix(_rest_on_table(mesh, rng, xy))))
                break
    table = trimesh.creation.box(extents=[0.6, 0.6, 0.02])
    table.visual.face_colors = np.tile([128, 128, 128, 255], (len(table.faces), 1)).astype(np.uint8)
    objects.append((table, np.array([0, 0, -0.01, 1, 0, 0, 0.0])))
    az, el, d = rng.uniform(0, 2 * np.pi), rng.uniform(*elevation), rng.uniform(*distance)
    posed = target.vertices @ pose_t[:3, :3].T + pose_t[:3, 3]
    look = (posed.min(axis=0) + posed.max(axis=0)) / 2
    eye = look + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    # The rig's centre looks at the target: the left camera sits half a baseline to the left.
    cam = matrix_from_pose(look_at(eye, look))
    cam[:3, 3] -= 0.5 * baseline * cam[:3, 0]
    rig = StereoRig(width, height, fovy, baseline, pose_from_matrix(cam))
    return objects, pose_from_matrix(pose_t), rig
