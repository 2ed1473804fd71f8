"""Peer pose-estimation methods for ``bench_pose.py``: the Open3D global-registration baseline.

RANSAC over FPFH correspondences, then point-to-plane ICP (Rusu et al. 2009; Zhou et al.,
Open3D 2018): the standard learning-free pipeline that a model-based pose estimator is
compared against. Needs ``open3d`` from PyPI (``pip install graspdens[bench]``); on Debian its
import needs the system library ``libusb-1.0-0``.

Every method takes the model (points in the object frame, metres, with outward normals), the
scene points (metres), the sensor position in the scene frame (to orient scene normals) and a
seed, and returns ``(pose, seconds)``: the 4 × 4 model → scene transform and the wall time of
the estimation proper (scene pre-processing included, model pre-processing too, since a
peer method gets no offline stage here).
"""

from __future__ import annotations

import time

import numpy as np


def _o3d():
    try:
        import open3d as o3d
    except ImportError as exc:  # pragma: no cover - depends on the machine
        raise ImportError(
            "the Open3D baseline needs `pip install open3d` (and, on Debian/Ubuntu, "
            f"`apt-get install libusb-1.0-0`): {exc}") from None
    # Its "too few correspondences" warnings would flood the benchmark log.
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


def open3d_ransac_icp(model_points: np.ndarray, model_normals: np.ndarray, scene_points: np.ndarray,
                      viewpoint: np.ndarray, *, diameter: float, seed: int = 0,
                      voxel_fraction: float = 0.03) -> tuple[np.ndarray, float]:
    """Global registration of the model into the scene: FPFH + RANSAC + point-to-plane ICP.

    The voxel size is ``voxel_fraction × diameter`` (6 mm for the bunny), with Open3D's
    tutorial ratios: normals within 2 voxels, FPFH within 5, RANSAC inlier distance 1.5,
    ICP correspondence distance 1 voxel on clouds down-sampled at half a voxel.
    """
    o3d = _o3d()
    reg = o3d.pipelines.registration
    o3d.utility.random.seed(int(seed))
    voxel = voxel_fraction * diameter
    t0 = time.perf_counter()

    model = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(model_points, float)))
    model.normals = o3d.utility.Vector3dVector(np.asarray(model_normals, float))
    scene = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(scene_points, float)))

    def features(pc, orient_to=None):
        down = pc.voxel_down_sample(voxel)
        if orient_to is not None:  # scene: normals from the points, signed towards the sensor
            down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
            down.orient_normals_towards_camera_location(np.asarray(orient_to, float))
        fpfh = reg.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel,
                                                                                   max_nn=100))
        return down, fpfh

    m_down, m_fpfh = features(model)
    s_down, s_fpfh = features(scene, orient_to=viewpoint)
    dist = 1.5 * voxel
    coarse = reg.registration_ransac_based_on_feature_matching(
        m_down, s_down, m_fpfh, s_fpfh, True, dist,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(100000, 0.999))

    fine_scene = scene.voxel_down_sample(voxel / 2)
    fine_scene.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    fine_scene.orient_normals_towards_camera_location(np.asarray(viewpoint, float))
    fine = reg.registration_icp(model.voxel_down_sample(voxel / 2), fine_scene, voxel,
                                coarse.transformation, reg.TransformationEstimationPointToPlane(),
                                reg.ICPConvergenceCriteria(max_iteration=50))
    return np.array(fine.transformation), time.perf_counter() - t0


#: name → method, in the order of the result table.
PEERS = {"open3d-fpfh-ransac-icp": open3d_ransac_icp}
