"""Bodies rebuilt from surface-point visual models (graspdens.grasp.visual_body) against geometry
known exactly: spheres, facing plates, a ball whose mesh the trials can also run on."""
from __future__ import annotations

import math

import numpy as np
import pytest

import graspdens as gd
from graspdens.grasp import GraspSimulator, GraspObject
from graspdens.grasp.visual_body import VISUAL_BODY_DEFAULTS, body_from_visual_model


def _sphere_model(radius: float = 0.04, n: int = 2000, seed: int = 0) -> gd.R3S2Density:
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return gd.R3S2Density(np.hstack([radius * u, u]), position_bandwidth=0.003, orientation_bandwidth=0.3)


def _plates(gap: float, n_side: int = 30, half: float = 0.03) -> gd.R3S2Density:
    """Two square plates z = ±gap/2 facing each other (normals pointing into the gap)."""
    g = np.linspace(-half, half, n_side)
    xx, yy = np.meshgrid(g, g)
    xy = np.column_stack([xx.ravel(), yy.ravel()])
    lo = np.column_stack([xy, np.full(len(xy), -gap / 2), np.tile([0.0, 0.0, 1.0], (len(xy), 1))])
    hi = np.column_stack([xy, np.full(len(xy), gap / 2), np.tile([0.0, 0.0, -1.0], (len(xy), 1))])
    return gd.R3S2Density(np.vstack([lo, hi]), position_bandwidth=0.003, orientation_bandwidth=0.3)


def test_slabs_lie_between_the_surface_and_its_inward_offset():
    # On a sphere of radius r with outward normals, every slab vertex is a surface point (|v| = r)
    # or one moved `thickness` inward (|v| = r − t), and every patch is a solid.
    r, t = 0.04, 0.003
    body = body_from_visual_model(_sphere_model(r), patches=100, thickness=t)
    assert isinstance(body, GraspObject)
    assert 90 <= len(body.parts) <= 100  # only patches of fewer than 4 points may be left out
    for v, f in body.parts:
        norms = np.linalg.norm(v, axis=1)
        assert np.all((np.abs(norms - r) < 1e-12) | (np.abs(norms - (r - t)) < 1e-12))
        assert f.shape[1] == 3 and f.max() < len(v)
    # Torque reference: the shell's centroid (≈ the centre, s.e. r/√(3n) per axis) and its radius.
    assert np.linalg.norm(body.center) < 4 * r / math.sqrt(3 * 2000)
    assert abs(body.radius - r) <= np.linalg.norm(body.center) + 1e-12  # |p − c| within r ± |c|


def test_the_body_is_a_pure_function_of_the_model():
    model = _sphere_model()
    a, b = body_from_visual_model(model), body_from_visual_model(model)
    assert len(a.parts) == len(b.parts)
    for (va, fa), (vb, fb) in zip(a.parts, b.parts):
        np.testing.assert_array_equal(va, vb)
        np.testing.assert_array_equal(fa, fb)


def test_normals_keep_facing_sheets_apart():
    # Plates 8 mm apart, patches about 10 mm across: by position alone some patch takes points of
    # both plates and its slab fills the gap; weighing the opposite normals (2w = 20 mm) keeps
    # every slab on one plate.
    model, gap = _plates(0.008), 0.008

    def spanning(body):
        return sum(int(np.ptp(v[:, 2]) > gap / 2) for v, _ in body.parts)

    assert spanning(body_from_visual_model(model, patches=36, normal_weight=1e-6)) > 0
    assert spanning(body_from_visual_model(model, patches=36, normal_weight=VISUAL_BODY_DEFAULTS["normal_weight"])) == 0


def test_trials_on_a_rebuilt_ball_agree_with_trials_on_its_mesh():
    # A 4 cm ball: trials on the body rebuilt from its surface model against trials on the ball
    # itself (its own mesh, one convex part), same grasps. The rebuilt surface lies within the
    # model's sampling density of the true one, so the outcomes agree on nearly every grasp
    # (measured 0.99) and the success rates within what 400 paired draws resolve.
    import trimesh

    from graspdens.visual import mesh_surface_model

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64)
    ball = GraspObject("ball", v, f, ((v, f),), np.zeros(3), float(np.max(np.linalg.norm(v, axis=1))))
    body = body_from_visual_model(mesh_surface_model(mesh, seed=0, appearance=False))
    grasps = gd.grasp.initial_density(ball, seed=0).sample(400, seed=1)
    truth = np.array([r.success for r in GraspSimulator(ball).trials(grasps, workers=1, progress=False)])
    rebuilt = np.array([r.success for r in GraspSimulator(body).trials(grasps, workers=1, progress=False)])
    assert 0.05 < truth.mean() < 0.95  # the comparison is informative
    assert np.mean(truth == rebuilt) >= 0.9
    # Paired difference of two rates: its s.e. is at most √(disagreement / n).
    assert abs(truth.mean() - rebuilt.mean()) <= 4 * math.sqrt(np.mean(truth != rebuilt) / 400) + 1e-12


def test_bad_models_and_parameters_are_refused_by_name():
    model = _sphere_model(n=200)
    with pytest.raises(TypeError, match="model must be an R3S2Density"):
        body_from_visual_model(np.zeros((10, 6)))
    for bad in (0, -3, True, 2.5):
        with pytest.raises(ValueError, match="patches must be a positive int"):
            body_from_visual_model(model, patches=bad)
    for what in ("thickness", "normal_weight"):
        for bad in (0.0, -0.001, float("nan"), float("inf"), True, 5.0):
            with pytest.raises(ValueError, match=f"{what} must be a number"):
                body_from_visual_model(model, **{what: bad})
    with pytest.raises(ValueError, match="fewer than 4·patches = 800"):
        body_from_visual_model(model, patches=200)
    # Points on a line, normals all along one direction: no patch spans a volume.
    x = np.linspace(0, 0.1, 40)
    line = gd.R3S2Density(np.column_stack([x, 0 * x, 0 * x, 0 * x, 0 * x, 1 + 0 * x]), position_bandwidth=0.003,
                          orientation_bandwidth=0.3)
    with pytest.raises(ValueError, match="no patch of the model bounds a solid"):
        body_from_visual_model(line, patches=5)
