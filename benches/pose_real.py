"""Real-scan cases of the pose benchmark (``shared/data``): one model and one real scan each.

| case | model | scene | ground truth |
|---|---|---|---|
| ``real-bun0`` | Stanford bunny mesh | PCL's ``bun0.pcd`` range scan (397 points) | identity |
| ``real-bottle`` | Nuklei ``bottle.xyz`` (mm) | Nuklei ``tabletop.xyz`` (mm) | none |
| ``real-spray`` | Nuklei ``spray.ply`` (mm) | Nuklei ``spray_view.pcd`` (mm) | none |
| ``real-milk`` | PCL ``milk.pcd`` | PCL Kinect frame ``milk_cartoon_all_small_clorox.pcd`` | identity (*) |

(*) ``milk.pcd`` is a crop of that very frame: at the identity all its 13 704 points lie within
2 mm of a scene point (checked when the case is built), so the identity is the ground truth.

Without ground truth the benchmark reports the *inlier fraction* — the share of posed model
points within 1.5 voxels of a scene point — and writes a picture to judge by eye. Model
normals are the files' when present, else k-NN PCA (axial); the scene viewpoint is the sensor
origin for the sensor-frame clouds (all but bun0, seen from the +z side of the bunny frame).
"""

from __future__ import annotations

import numpy as np

from graspdens import io as gio
from graspdens import scenes, visual


def _model(points, normals=None):
    if normals is None:
        normals = visual.estimate_normals(points, k=16)
    return points, normals, visual.cloud_diameter(points)


def real_cases(data, bunny, bunny_model_pts, bunny_model_nrm):
    """Case dicts (as ``bench_pose.benchmark_cases``) plus ``model_pts``, ``model_nrm``,
    ``diameter`` and ``gt`` (4 × 4 or ``None``)."""
    cases = []

    def add(name, model, scene_points, viewpoint, gt):
        pts, nrm, diam = model
        cases.append({"setting": f"real-{name}", "index": 0, "points": scene_points,
                      "viewpoint": np.asarray(viewpoint, float), "gt": gt, "occlusion": None,
                      "n_target": None, "model_pts": pts, "model_nrm": nrm, "diameter": diam})

    scans, nuklei = data / "scans", data / "nuklei"
    if (scans / "bun0.pcd").exists():
        add("bun0", (bunny_model_pts, bunny_model_nrm, scenes.mesh_diameter(bunny)),
            gio.read_pcd(scans / "bun0.pcd").points, [0, 0, 1.0], np.eye(4))
    if (nuklei / "bottle.xyz").exists():
        add("bottle", _model(gio.read_xyz(nuklei / "bottle.xyz", units="mm").points),
            gio.read_xyz(nuklei / "tabletop.xyz", units="mm").points, [0, 0, 0], None)
    if (nuklei / "spray.ply").exists():
        add("spray", _model(gio.read_ply(nuklei / "spray.ply", units="mm").points),
            gio.read_pcd(nuklei / "spray_view.pcd", units="mm").points, [0, 0, 0], None)
    if (scans / "milk.pcd").exists():
        milk = gio.read_pcd(scans / "milk.pcd", units="m").points
        frame = gio.read_pcd(scans / "milk_cartoon_all_small_clorox.pcd", units="m").points
        gt = np.eye(4) if inlier_fraction(np.eye(4), milk, frame, 0.002) > 0.99 else None
        add("milk", _model(milk), frame, [0, 0, 0], gt)
    return cases


def inlier_fraction(pose, model_points, scene_points, radius):
    """Share of model points moved by ``pose`` (4 × 4) within ``radius`` metres of the scene."""
    from scipy.spatial import cKDTree

    moved = model_points @ pose[:3, :3].T + pose[:3, 3]
    d, _ = cKDTree(scene_points).query(moved, distance_upper_bound=radius)
    return float(np.isfinite(d).mean())
