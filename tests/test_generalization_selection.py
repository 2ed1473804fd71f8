"""Part-selection criteria (graspdens.learning.selection) against geometry known exactly: planes
of surface points and grasps approaching them straight down."""
from __future__ import annotations

import math

import numpy as np
import pytest

import graspdens as gd
from graspdens.conventions import compose_poses, quat_from_axis_angle
from graspdens.learning.generalize import LearnedObject, Part, generalized_density
from graspdens.learning.selection import (SELECTIONS, executed_transfer, library_trials, refined_generality,
                                          selection_value, visual_fit, visual_rehearsal)
from graspdens.learning.settle import settled_density
from graspdens.learning.transfer import PartAlignment

DOWN = quat_from_axis_angle([1.0, 0.0, 0.0], math.pi)  # hand approach (+z) along the world's −z
IDENTITY = np.array([0, 0, 0, 1, 0, 0, 0], dtype=float)
#: Small samples for the alignment and its refinement (the defaults take seconds per pair).
FAST = {"align": {"n_proposals": 150, "n_refine": 60, "refine_rounds": 1, "n_correlation": 60},
        "refine": {"top": 8, "n_correlation": 60}}


def _plane(z0: float = 0.0, half: float = 0.045, step: float = 0.005) -> gd.R3S2Density:
    g = np.arange(-half, half + 1e-12, step)
    xx, yy = np.meshgrid(g, g)
    pts = np.column_stack([xx.ravel(), yy.ravel(), np.full(xx.size, z0)])
    return gd.R3S2Density(np.hstack([pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1))]), position_bandwidth=0.003,
                          orientation_bandwidth=0.3)


def _plane_object(name: str, z0: float = 0.0, seed: int = 0) -> LearnedObject:
    """A plane with grasps straight down onto it, palms 2 mm above, random spins (1 cm / 0.3 rad)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.04, 0.04, size=(80, 2))
    g = np.array([compose_poses(np.r_[p, z0 + 0.002, DOWN], np.r_[0, 0, 0, quat_from_axis_angle([0, 0, 1], a)])
                  for p, a in zip(xy, rng.uniform(0, 2 * math.pi, 80))])
    return LearnedObject(name, _plane(z0), gd.SE3Density(g, position_bandwidth=0.01, orientation_bandwidth=0.3))


def _whole(obj: LearnedObject) -> Part:
    return Part(obj.visual, obj.grasp, np.zeros(3), 1.0, obj.name)


def _alignment(part: Part, poses, likelihood, c: float = 1.0) -> PartAlignment:
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    return PartAlignment(part, poses, np.asarray(likelihood, dtype=float), np.zeros(len(poses)), c)


# ----------------------------------------------------------------------------- executed transfer

def test_executed_transfer_is_stage_v_of_the_experiment():
    # Eq. 5.7 with the upright refinement, the execution kernels, then the settle: one function.
    obj = _plane_object("a")
    part, model = _whole(obj), _plane(0.003)
    got = executed_transfer([part], model, bandwidths=(0.001, 0.01), n=300, seed=5, settle_seed=6, options=FAST)
    ref = generalized_density([part], model, n=300, seed=5, refine={"upright": True, **FAST["refine"]},
                              **FAST["align"])
    ref = settled_density(ref.with_bandwidths(position_bandwidth=0.001, orientation_bandwidth=0.01), model, seed=6)
    np.testing.assert_array_equal(got.particles, ref.particles)
    assert (got.position_bandwidth, got.orientation_bandwidth) == (0.001, 0.01)
    # Settled onto the raised plane: every palm 1–4 mm above z = 3 mm.
    assert np.all((got.positions[:, 2] >= 0.004 - 1e-9) & (got.positions[:, 2] <= 0.007 + 1e-9))


def test_executed_transfer_rejects_bad_input():
    part = _whole(_plane_object("a"))
    with pytest.raises(ValueError, match="empty"):
        executed_transfer([], _plane())
    with pytest.raises(TypeError, match="Part or all PartAlignment"):
        executed_transfer([part, "x"], _plane())
    with pytest.raises(ValueError, match="'align' and/or 'refine'"):
        executed_transfer([part], _plane(), options={"top": 3})


# ----------------------------------------------------------------------------- visual fit

def test_visual_fit_is_the_covered_weight_averaged_over_the_poses():
    obj = _plane_object("a")
    part = _whole(obj)
    # At the identity every point lies on the model; 5 mm up none is within 2 mm.
    on = visual_fit(_alignment(part, IDENTITY, [1.0]), obj.visual)
    assert on.coverage == pytest.approx(1.0) and on.best_coverage == pytest.approx(1.0)
    assert on.residual == pytest.approx(0.0, abs=1e-12)
    up = np.r_[0, 0, 0.005, 1, 0, 0, 0]
    off = visual_fit(_alignment(part, up, [1.0]), obj.visual)
    assert off.coverage == 0.0 and math.isnan(off.residual)
    # Tilted by 45° about x through the origin: the points on the axis are near the plane but
    # their normals are 45° off (> 30°), so nothing is covered.
    tilt = np.r_[0, 0, 0, quat_from_axis_angle([1, 0, 0], math.pi / 4)]
    assert visual_fit(_alignment(part, tilt, [1.0]), obj.visual).coverage == 0.0
    # Two poses weighted 1 : 0.5 (c = 1, flat proposal): coverage 1/1.5; the heaviest pose is covered.
    mix = visual_fit(_alignment(part, [IDENTITY, up], [1.0, 0.5]), obj.visual)
    assert mix.coverage == pytest.approx(1 / 1.5) and mix.best_coverage == pytest.approx(1.0)
    # 1 mm up: all covered, residual exactly 1 mm (point-to-plane).
    near = visual_fit(_alignment(part, np.r_[0, 0, 0.001, 1, 0, 0, 0], [1.0]), obj.visual)
    assert near.coverage == pytest.approx(1.0) and near.residual == pytest.approx(0.001, rel=1e-9)


def test_visual_fit_rejects_bad_input():
    obj = _plane_object("a")
    al = _alignment(_whole(obj), IDENTITY, [1.0])
    with pytest.raises(TypeError, match="PartAlignment"):
        visual_fit(_whole(obj), obj.visual)
    for kwargs, match in (({"tol": 0.0}, "tol"), ({"max_angle": float("nan")}, "max_angle"), ({"top": 0}, "top")):
        with pytest.raises(ValueError, match=match):
            visual_fit(al, obj.visual, **kwargs)
    # Nothing aligned (every weight zero): no coverage, not an error.
    assert visual_fit(_alignment(_whole(obj), IDENTITY, [0.0]), obj.visual).coverage == 0.0


# ----------------------------------------------------------------------------- library criteria

def _library():
    a, b = _plane_object("a", seed=1), _plane_object("b", seed=1)  # the same plane and grasps, two names
    return a, b, _whole(a)


def test_library_trials_simulate_the_transferred_grasps_on_each_other_object():
    a, b, part = _library()
    c = _plane_object("c", seed=3)
    calls = []

    def simulate(name, poses):
        calls.append(name)
        # "Success" = palm within 3 mm of the plane: the settled grasps are 1–4 mm above it.
        return poses[:, 2] <= 0.003

    als = {"b": _alignment(part, IDENTITY, [1.0]), "c": None}
    out = library_trials(part, [a, b, c], simulate, bandwidths=(1e-4, 1e-3), n_trials=200, seed=0, n=300,
                         alignments=als)
    assert [o.name for o in out] == ["b", "c"] and calls == ["b"]  # never the source; c aligned nowhere
    assert (out[0].trials, out[1].trials, out[1].successes) == (200, 0, 0)
    # Stand-offs are U[1, 4] mm, so P(≤ 3 mm) = 2/3: within 4 binomial standard errors.
    assert out[0].rate == pytest.approx(2 / 3, abs=4 * math.sqrt(2 / 9 / 200))
    again = library_trials(part, [a, b, c], simulate, bandwidths=(1e-4, 1e-3), n_trials=200, seed=0, n=300,
                           alignments=als)
    assert again == out  # seeded
    with pytest.raises(ValueError, match="shape"):
        library_trials(part, [a, b], lambda n, p: np.ones(3, bool), bandwidths=(1e-4, 1e-3), n_trials=5,
                       alignments=als)
    with pytest.raises(ValueError, match="no object other"):
        library_trials(part, [a], simulate, bandwidths=(1e-4, 1e-3))


def test_refined_generality_is_high_at_the_right_pose_and_zero_far_away():
    a, b, part = _library()
    right = refined_generality(part, [a, b], n=400, n_samples=400, alignments={"b": _alignment(part, IDENTITY, [1.0])})
    far = refined_generality(part, [a, b], n=400, n_samples=400,
                             alignments={"b": _alignment(part, np.r_[0.5, 0, 0, 1, 0, 0, 0], [1.0])})
    nothing = refined_generality(part, [a, b], alignments={"b": None})
    # h = b's own grasps, settled: moved ≤ 2 mm along z, against 1 cm / 0.3 rad kernels, so the
    # coefficient is near 1 (≥ exp(-(2 mm)²/(8 σ²)) ≈ 0.995 for the positions; MC error ≈ 0.02).
    assert right.value > 0.9
    assert right.stderr < 0.05
    assert far.value < 1e-3 and nothing.value == 0.0


def test_visual_rehearsal_simulates_the_executed_transfer_on_the_visual_model():
    # The grasps rehearsed are draws of the density stage v would execute from this part alone:
    # recomputed here independently (executed_transfer, then the same draw seed), the simulator
    # sees exactly those poses, and the outcome counts its successes.
    obj = _plane_object("a")
    part, model = _whole(obj), _plane(0.003)
    from graspdens.learning.selection import refined_alignment_of

    al = refined_alignment_of(part, model, seed=5, options=FAST)
    seen = []

    def simulate(poses):
        seen.append(np.array(poses))
        return poses[:, 0] > 0.0  # succeed on the +x half of the plane

    out = visual_rehearsal(al, model, simulate, bandwidths=(0.001, 0.01), n_trials=120, seed=5, settle_seed=6,
                           draw_seed=9, n=300)
    h = executed_transfer([al], model, bandwidths=(0.001, 0.01), n=300, seed=5, settle_seed=6)
    expected = h.sample(120, seed=9)
    np.testing.assert_array_equal(seen[0], expected)
    assert (out.name, out.trials, out.successes) == ("visual body", 120, int(np.sum(expected[:, 0] > 0.0)))
    assert 0 < out.successes < out.trials  # the grasps fall on both halves: the count is informative
    with pytest.raises(ValueError, match=r"simulate returned shape \(3,\), expected \(120,\)"):
        visual_rehearsal(al, model, lambda p: np.ones(3, bool), bandwidths=(0.001, 0.01), n_trials=120, n=300)
    with pytest.raises(TypeError, match="alignment must be a PartAlignment"):
        visual_rehearsal(part, model, simulate, bandwidths=(0.001, 0.01))
    with pytest.raises(ValueError, match="n_trials"):
        visual_rehearsal(al, model, simulate, bandwidths=(0.001, 0.01), n_trials=0)


# ----------------------------------------------------------------------------- selection value

def test_selection_value_reads_each_criterion():
    rec = {"index": 0, "generality": 0.2, "visual_particles": 40,
           "selection": {"refined_generality": 0.1, "fit": {"coverage": 0.5},
                         "library_trials": {"b": {"trials": 100, "successes": 30},
                                            "c": {"trials": 100, "successes": 10}},
                         "rehearsal": {"trials": 50, "successes": 12}}}
    assert [selection_value(rec, s) for s in SELECTIONS] == pytest.approx([0.2, 0.1, 0.2, 0.5, 0.1,
                                                                           0.5 * np.sqrt(40), 0.24])
    # A part that aligned nowhere on the novel object rehearsed nothing: rate 0.
    assert selection_value({**rec, "selection": {"rehearsal": {"trials": 0, "successes": 0}}}, "rehearsed") == 0.0
    with pytest.raises(ValueError, match="selection must be one of"):
        selection_value(rec, "best")
    with pytest.raises(ValueError, match="no selection scores"):
        selection_value({"index": 3, "generality": 0.1}, "trials")
    # Each criterion reads only its own components.
    fit_only = {"index": 1, "visual_particles": 30, "selection": {"fit": {"coverage": 0.4}}}
    assert selection_value(fit_only, "fit") == 0.4
    with pytest.raises(ValueError, match="no 'library_trials' score"):
        selection_value(fit_only, "trials_fit")
    with pytest.raises(ValueError, match="no 'rehearsal' score"):
        selection_value(fit_only, "rehearsed")
    # A part of fewer than FIT_MIN_POINTS visual particles: its coverage does not count.
    assert selection_value({**fit_only, "visual_particles": 29}, "fit") == 0.0
    assert selection_value({**rec, "visual_particles": 6}, "trials_fit") == 0.0
    assert selection_value({**fit_only, "visual_particles": 29}, "covered") == 0.0
    # Covered surface: a 32-point part covering 90 % ranks below a 400-point part covering 30 %.
    small = {**fit_only, "visual_particles": 32, "selection": {"fit": {"coverage": 0.9}}}
    large = {**fit_only, "visual_particles": 400, "selection": {"fit": {"coverage": 0.3}}}
    assert selection_value(small, "fit") > selection_value(large, "fit")
    assert selection_value(small, "covered") < selection_value(large, "covered")
