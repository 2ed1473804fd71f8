#!/usr/bin/env python3
"""Regenerate the grasp-trial assets: Barrett hand MJCF and the four objects of Figure 5.6.

    python python/graspdens/assets/build_assets.py            # everything
    python python/graspdens/assets/build_assets.py mug teapot # some objects (the hand is always rewritten)

Objects are ~10 cm tall, object frame at the centre of the base, +z up (SPEC §6):
goblet, mug and wine glass are solids of revolution of closed (r, z) profiles (hollow, with
walls of 3–5 mm); the mug's handle is a swept tube fused to the body; the teapot is Newell's
Bézier patch set (``shared/data/teapot``): body, rim and lid are revolved from the patches'
profile curves with a flat bottom cap, handle and spout are tessellated patches capped at
their ends, all fused into one watertight solid (manifold3d booleans, a build-time tool only).
Each object gets ``visual.obj`` (watertight), ``collision.obj`` (convex parts, one ``o`` group
per part) and ``meta.json``. The goblet and the wine glass are decomposed by revolution
(:mod:`graspdens.grasp.revolution`: parts symmetric about the axis, 2–7 % over the solid's volume;
sectors per object in ``OBJECT_SECTORS``); the mug and the teapot by CoACD, which is
CPU-heavy: objects are decomposed one at a time.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "python"))

import trimesh  # noqa: E402

from graspdens.grasp.hand import hand_mjcf  # noqa: E402
from graspdens.grasp.objects import COACD_PARAMS, decompose, validate_solid, write_parts  # noqa: E402
from graspdens.grasp.revolution import (  # noqa: E402
    OBJECT_SECTORS, TOLERANCE, revolved_convex_parts)

TEAPOT = HERE.parent.parent / "shared" / "data" / "teapot" / "newell_teapot.txt"
SEGMENTS = 64   # facets around the axis of a solid of revolution
HEIGHT = 0.100  # m


# --------------------------------------------------------------------------------- geometry

def revolve(profile: np.ndarray, segments: int = SEGMENTS) -> trimesh.Trimesh:
    """Watertight solid of revolution about z of a closed (r, z) profile.

    ``profile`` runs from a point on the axis (r = 0) to another point on the axis, with
    r > 0 in between; the two axis points become poles.
    """
    prof = np.asarray(profile, dtype=float)
    assert prof[0, 0] == 0 and prof[-1, 0] == 0 and np.all(prof[1:-1, 0] > 0)
    ring = prof[1:-1]
    th = 2 * np.pi * np.arange(segments) / segments
    v = np.concatenate([
        [[0, 0, prof[0, 1]]],
        np.stack([ring[:, None, 0] * np.cos(th), ring[:, None, 0] * np.sin(th),
                  np.broadcast_to(ring[:, None, 1], (len(ring), segments))], -1).reshape(-1, 3),
        [[0, 0, prof[-1, 1]]],
    ])
    n, s = len(ring), segments
    top = len(v) - 1
    idx = lambda i, j: 1 + i * s + (j % s)  # noqa: E731
    faces = [[0, idx(0, j + 1), idx(0, j)] for j in range(s)]
    for i in range(n - 1):
        for j in range(s):
            a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j + 1), idx(i + 1, j)
            faces += [[a, b, c], [a, c, d]]
    faces += [[top, idx(n - 1, j), idx(n - 1, j + 1)] for j in range(s)]
    mesh = trimesh.Trimesh(v, np.asarray(faces), process=True)
    trimesh.repair.fix_normals(mesh)
    return mesh


def offset_inward(curve: np.ndarray, t: float) -> np.ndarray:
    """Offset an (r, z) polyline by ``t`` to its left (the cavity side of an outer wall
    running up and outwards), keeping the part with r > 0 and closing it onto the axis."""
    c = np.asarray(curve, float)
    tang = np.gradient(c, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    off = c + t * np.stack([-tang[:, 1], tang[:, 0]], 1)
    keep = np.nonzero(off[:, 0] > 1e-4)[0]
    k = keep[0]
    if k > 0:  # interpolate the crossing of the axis
        a, b = off[k - 1], off[k]
        u = a[0] / (a[0] - b[0])
        axis_z = a[1] + u * (b[1] - a[1])
    else:
        axis_z = off[0, 1]
    return np.vstack([[0.0, axis_z], off[k:]])


def stemware_profile(foot_r, foot_t, stem_r, stem_top, bowl, wall) -> np.ndarray:
    """Closed (r, z) profile of foot + stem + hollow bowl, from the axis back to the axis.
    ``bowl``: outer (r, z) polyline from the axis up to the rim."""
    bowl = np.asarray(bowl, float)
    inner = offset_inward(bowl, wall)
    # Outer bowl points outside the stem radius only; the stem joins the bowl there.
    ob = bowl[bowl[:, 0] > stem_r * 1.05]
    fillet = np.linspace(0, 1, 6)
    foot = [[0, 0], [foot_r - 0.001, 0], [foot_r, 0.001], [foot_r, foot_t - 0.001],
            [foot_r - 0.002, foot_t]]
    # Smooth foot-to-stem flare (quarter ellipse) and the stem itself.
    flare = [[stem_r + (foot_r - 0.004 - stem_r) * (1 - np.sin(a * np.pi / 2)),
              foot_t + 0.008 * (1 - np.cos(a * np.pi / 2))] for a in fillet[1:]]
    stem = [[stem_r, stem_top]]
    rim = [[bowl[-1, 0] - wall * 0.5, bowl[-1, 1] + wall * 0.3]]
    return np.vstack([foot, flare, stem, ob, rim, inner[::-1]])


def goblet_profile() -> np.ndarray:
    # Deep half-ellipsoid bowl, rim radius 42 mm at z = 100 mm, short stem.
    z0, rb = 0.042, 0.042
    u = np.linspace(0, 1, 40)
    z = z0 + (HEIGHT - 0.0009 - z0) * np.sin(u * np.pi / 2)
    r = rb * np.sqrt(np.clip(1 - ((HEIGHT - z) / (HEIGHT - z0)) ** 2, 0, 1))
    return stemware_profile(0.034, 0.005, 0.0055, z0 + 0.002, np.stack([r, z], 1), 0.003)


def wine_glass_profile() -> np.ndarray:
    # Tulip bowl from z = 50 mm: widest (31 mm) near z = 88 mm, closing to 28 mm at the rim.
    z0 = 0.050
    u = np.linspace(0, 1, 44)
    z = z0 + (HEIGHT - 0.0009 - z0) * u
    r = 0.031 * np.sin(np.pi * 0.62 * u) ** 0.7 / np.sin(np.pi * 0.62 * 0.806) ** 0.7
    return stemware_profile(0.030, 0.004, 0.0040, z0 + 0.001, np.stack([r, z], 1), 0.003)


#: Solids of revolution: their closed (r, z) profiles. Their collision parts come from
#: :func:`graspdens.grasp.revolution.revolved_convex_parts` (symmetric about the axis, no
#: bulge), not from CoACD.
REVOLUTION_PROFILES = {"goblet": goblet_profile, "wine_glass": wine_glass_profile}


def goblet() -> trimesh.Trimesh:
    return revolve(goblet_profile())


def wine_glass() -> trimesh.Trimesh:
    return revolve(wine_glass_profile())


def cubic(p0, p1, p2, p3, n):
    t = np.linspace(0, 1, n)[:, None]
    return ((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t ** 2 * p2
            + t ** 3 * p3)


def tube(path: np.ndarray, radius: float, sides: int = 24) -> trimesh.Trimesh:
    """Closed tube of circular section swept along a polyline lying in the x–z plane."""
    tang = np.gradient(path, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    yax = np.array([0.0, 1.0, 0.0])
    nrm = np.cross(tang, yax)
    a = 2 * np.pi * np.arange(sides) / sides
    rings = path[:, None, :] + radius * (np.cos(a)[None, :, None] * nrm[:, None, :]
                                         + np.sin(a)[None, :, None] * yax)
    v = np.vstack([rings.reshape(-1, 3), path[[0, -1]]])
    n, s = len(path), sides
    faces = []
    for i in range(n - 1):
        for j in range(s):
            a0, b0 = i * s + j, i * s + (j + 1) % s
            faces += [[a0, b0, b0 + s], [a0, b0 + s, a0 + s]]
    c0, c1 = len(v) - 2, len(v) - 1
    faces += [[c0, (j + 1) % s, j] for j in range(s)]
    faces += [[c1, (n - 1) * s + j, (n - 1) * s + (j + 1) % s] for j in range(s)]
    mesh = trimesh.Trimesh(v, np.asarray(faces), process=True)
    trimesh.repair.fix_normals(mesh)
    return mesh


def union(meshes) -> trimesh.Trimesh:
    out = trimesh.boolean.union(meshes, engine="manifold")
    out.merge_vertices()
    trimesh.repair.fix_normals(out)
    return out


def mug() -> trimesh.Trimesh:
    # Body: outer radius 38 mm, wall 5 mm, bottom 7 mm, 100 mm tall, rounded base edge.
    ro, ri, zb = 0.038, 0.033, 0.007
    base = [[0, 0], [ro - 0.003, 0]] + [
        [ro - 0.003 + 0.003 * np.sin(a), 0.003 - 0.003 * np.cos(a)]
        for a in np.linspace(0, np.pi / 2, 6)[1:]]
    rim = [[ro, HEIGHT - 0.0015], [ro - 0.001, HEIGHT], [ri + 0.001, HEIGHT], [ri, HEIGHT - 0.0015]]
    prof = np.vstack([base, [[ro, 0.010], [ro, 0.05]], rim, [[ri, zb], [0, zb]]])
    body = revolve(prof)
    # Handle: D-shaped tube (radius 5.5 mm) leaving the wall horizontally, reaching x = 71 mm.
    path = cubic(np.array([0.0355, 0, 0.080]), np.array([0.078, 0, 0.086]),
                 np.array([0.078, 0, 0.020]), np.array([0.0355, 0, 0.026]), 48)
    return union([body, tube(path, 0.0055)])


# ---------------------------------------------------------------------------------- teapot

def _bezier_basis(t):
    t = np.asarray(t)[:, None]
    return np.hstack([(1 - t) ** 3, 3 * (1 - t) ** 2 * t, 3 * (1 - t) * t ** 2, t ** 3])


def read_newell(path=TEAPOT):
    """Vertices (269, 3) and patches (28, 16) of Newell's teapot (y up, unit scale)."""
    lines = Path(path).read_text().splitlines()
    nv = int(lines[1].split()[0])
    verts = np.array([[float(x) for x in lines[2 + i].split()[1:4]] for i in range(nv)])
    patches = []
    for ln in lines[2 + nv:]:
        tok = ln.replace("-", " ").split()  # '-' only delimits a patch's first index
        if len(tok) >= 16:
            patches.append([int(x) - 1 for x in tok[:16]])
    return verts, np.asarray(patches)


def _patch_grid(ctrl, n):
    b = _bezier_basis(np.linspace(0, 1, n))
    return np.einsum("ui,vj,ijk->uvk", b, b, ctrl.reshape(4, 4, 3))


def _capped_patches(verts, patches, ids, n=16) -> trimesh.Trimesh:
    """Tessellate patches, weld their seams and close each boundary loop with a fan."""
    vs, fs, base = [], [], 0
    for i in ids:
        g = _patch_grid(verts[patches[i]], n).reshape(-1, 3)
        for a in range(n - 1):
            for b in range(n - 1):
                p, q, r, s = a * n + b, a * n + b + 1, (a + 1) * n + b + 1, (a + 1) * n + b
                fs += [[base + p, base + q, base + r], [base + p, base + r, base + s]]
        vs.append(g)
        base += len(g)
    mesh = trimesh.Trimesh(np.vstack(vs), np.asarray(fs), process=False)
    mesh.merge_vertices(digits_vertex=6)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    # Boundary loops -> fans to the loop centroid. A boundary edge (a, b) of a face has no
    # twin (b, a); following a -> b around the holes walks each loop once.
    directed = mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    twins = {tuple(e) for e in directed}
    nxt = {a: b for a, b in directed if (b, a) not in twins}
    v = list(mesh.vertices)
    faces = list(mesh.faces)
    while nxt:
        start, _ = nxt.popitem()
        nxt[start] = _
        loop, a = [], start
        while a in nxt:
            loop.append(a)
            a = nxt.pop(a)
        c = len(v)
        v.append(np.mean(mesh.vertices[loop], axis=0))
        # Fan with the loop's own orientation reversed, so the cap's edges twin the boundary.
        faces += [[c, loop[(k + 1) % len(loop)], loop[k]] for k in range(len(loop))]
    out = trimesh.Trimesh(np.asarray(v), np.asarray(faces), process=True)
    trimesh.repair.fix_normals(out)
    return out


def _profile_curve(verts, patch, n=24):
    """(r, y) curve of a surface-of-revolution patch along its angle-0 edge (column 3)."""
    ctrl = verts[patch].reshape(4, 4, 3)[:, 3, :]
    pts = _bezier_basis(np.linspace(0, 1, n)) @ ctrl
    return np.stack([np.hypot(pts[:, 0], pts[:, 2]), pts[:, 1]], 1)


def teapot() -> trimesh.Trimesh:
    verts, patches = read_newell()
    # Patch groups (bounding boxes): rim 0-3, body 4-11, handle 12-15, spout 16-19, lid 20-27.
    # Profile from the bottom centre: flat cap, lower body (11), upper body (7), rim lip (3),
    # a step in to the lid's edge, lid (27) and knob (23), each patch curve run bottom-up.
    curves = [_profile_curve(verts, patches[i])[::-1] for i in (11, 7, 3, 27, 23)]
    prof = [np.array([[0.0, 0.0]])]
    for c in curves:
        prof.append(c if not len(prof[-1]) or not np.allclose(prof[-1][-1], c[0]) else c[1:])
    prof = np.vstack(prof)
    prof = prof[np.concatenate([[True], np.any(np.abs(np.diff(prof, axis=0)) > 1e-9, axis=1)])]
    prof[-1, 0] = 0.0
    body = revolve(prof)  # revolved about z: already z-up
    # Newell's frame is y-up: rotate handle and spout +90° about x (y -> z, z -> -y).
    rot = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
    handle = _capped_patches(verts, patches, range(12, 16)).apply_transform(rot)
    spout = _capped_patches(verts, patches, range(16, 20)).apply_transform(rot)
    pot = union([body, handle, spout])
    pot.apply_scale(HEIGHT / np.ptp(pot.vertices[:, 2]))
    pot.apply_translation([0, 0, -pot.vertices[:, 2].min()])
    return pot


# ----------------------------------------------------------------------------------- driver

BUILDERS = {"goblet": goblet, "mug": mug, "teapot": teapot, "wine_glass": wine_glass}


def _obj_text(mesh: trimesh.Trimesh) -> str:
    lines = ["# graspdens visual mesh (watertight), metres, object frame: base centre, +z up"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    return "\n".join(lines) + "\n"


def build_object(name: str, out: Path) -> dict:
    t0 = time.time()
    mesh = validate_solid(BUILDERS[name](), name)
    out.mkdir(parents=True, exist_ok=True)
    (out / "visual.obj").write_text(_obj_text(mesh))
    if name in REVOLUTION_PROFILES:
        sectors, arc_samples = OBJECT_SECTORS[name]
        parts = revolved_convex_parts(REVOLUTION_PROFILES[name](), sectors=sectors,
                                      arc_samples=arc_samples, tolerance=TOLERANCE)
        decomposition = {"method": "revolution", "sectors": sectors, "arc_samples": arc_samples,
                         "tolerance_m": TOLERANCE}
    else:
        parts = decompose(mesh)
        decomposition = {"method": "coacd", **COACD_PARAMS}
    write_parts(out / "collision.obj", parts)
    hull_vol = sum(trimesh.Trimesh(v, f).convex_hull.volume for v, f in parts)
    meta = {
        "name": name, "height_m": float(np.ptp(mesh.vertices[:, 2])),
        "extents_m": [float(e) for e in mesh.extents], "volume_m3": float(mesh.volume),
        "center_of_mass_m": [float(c) for c in mesh.center_mass],
        "faces": int(len(mesh.faces)), "convex_parts": len(parts),
        "parts_volume_m3": float(hull_vol), "decomposition": decomposition,
        "build_seconds": round(time.time() - t0, 1),
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta


def main(argv) -> int:
    names = argv or list(BUILDERS)
    unknown = [n for n in names if n not in BUILDERS]
    if unknown:
        print(f"unknown object(s): {unknown}; choose from {list(BUILDERS)}", file=sys.stderr)
        return 2
    (HERE / "barrett_hand.xml").write_text(hand_mjcf())
    for name in names:
        meta = build_object(name, HERE / "objects" / name)
        print(f"{name:11s} h={meta['height_m'] * 100:.1f} cm  parts={meta['convex_parts']:2d}  "
              f"vol={meta['volume_m3'] * 1e6:.1f} cm3  hulls={meta['parts_volume_m3'] * 1e6:.1f} cm3  "
              f"{meta['build_seconds']} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
