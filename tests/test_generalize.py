"""Estimators of Chapter 5 (graspdens.learning.generalize) against known answers.

The test object is a "blob": 80 oriented points at random in a 6 cm cube, its grasps one
approach per point. It has no symmetry, so a part cut from it has exactly one pose of maximal
overlap — the identity — which the cross-correlation must find.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import graspdens as gd
from graspdens.conventions import rotation_distance
from graspdens.grasp.density import approach_poses
from graspdens.learning.generalize import (
    LearnedObject, NoAlignmentError, Part, align_part, bhattacharyya, candidate_parts, generality,
    generalized_density, max_distance, part_pose_likelihood, pose_hypotheses, rank_parts,
    transfer_density,
)

IDENTITY = np.array([0, 0, 0, 1, 0, 0, 0.0])


def _blob(seed: int, name: str = "blob", n: int = 80) -> LearnedObject:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.03, 0.03, (n, 3))
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    visual = gd.R3S2Density(np.hstack([pts, nrm]), position_bandwidth=0.003, orientation_bandwidth=0.3)
    grasp = gd.SE3Density(approach_poses(pts, nrm, standoff=0.01, seed=seed), position_bandwidth=0.01,
                          orientation_bandwidth=0.3)
    return LearnedObject(name, visual, grasp)


@pytest.fixture(scope="module")
def blob() -> LearnedObject:
    return _blob(3)


# ----------------------------------------------------------------------------- Eq. 5.5

def _single(x: float) -> gd.SE3Density:
    return gd.SE3Density([[x, 0, 0, 1, 0, 0, 0]], position_bandwidth=0.01, orientation_bandwidth=0.3)


def test_bhattacharyya_of_a_density_with_itself_is_one(blob):
    est = bhattacharyya(blob.grasp, blob.grasp, n_samples=500, seed=1)
    # Every term is sqrt(h/h) = 1: exactly one, with no Monte Carlo spread.
    assert est.value == pytest.approx(1.0, abs=1e-9)
    assert est.stderr < 1e-9


def test_bhattacharyya_of_offset_gaussians_matches_the_closed_form():
    # Same orientation kernel; positions N(0, σ²I) and N(δ, σ²I): BC = exp(−δ²/(8σ²)).
    sigma, delta = 0.01, 0.02
    est = bhattacharyya(_single(0.0), _single(delta), n_samples=20_000, seed=2)
    exact = math.exp(-delta**2 / (8 * sigma**2))
    assert abs(est.value - exact) < 4 * est.stderr
    # The estimator's variance is (1 − BC²)/N at most (second moment ∫ g = 1).
    assert est.stderr < 1.05 * math.sqrt((1 - exact**2) / 20_000)


def test_bhattacharyya_of_disjoint_densities_is_zero():
    est = bhattacharyya(_single(0.0), _single(1.0), n_samples=1000, seed=3)
    assert est.value < 1e-12


def test_bhattacharyya_rejects_densities_of_different_spaces(blob):
    with pytest.raises(TypeError, match="same space"):
        bhattacharyya(blob.grasp, blob.visual)


# ----------------------------------------------------------------------------- Section 5.3.1

def test_candidate_parts_are_balls_around_a_grasp_particle(blob):
    parts = candidate_parts(blob, 20, seed=5)
    d = max_distance(blob.grasp.positions)
    grasp_pos = blob.grasp.positions
    for p in parts:
        assert p.source == "blob" and 0 <= p.radius <= d
        assert np.min(np.linalg.norm(grasp_pos - p.centre, axis=1)) == 0.0  # a is a particle's position
        inside_g = np.linalg.norm(grasp_pos - p.centre, axis=1) <= p.radius
        inside_v = np.linalg.norm(blob.visual.positions - p.centre, axis=1) <= p.radius
        assert len(p.grasp) == inside_g.sum() and len(p.visual) == inside_v.sum() >= 1
        np.testing.assert_allclose(p.grasp.weights, blob.grasp.weights[inside_g] / blob.grasp.weights[inside_g].sum())
        assert p.grasp.position_bandwidth == blob.grasp.position_bandwidth
    again = candidate_parts(blob, 20, seed=5)
    assert all(np.array_equal(a.visual.particles, b.visual.particles) for a, b in zip(parts, again))


def test_max_distance_matches_all_pairs():
    pts = np.random.default_rng(0).normal(size=(300, 3))
    brute = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1).max())
    assert max_distance(pts) == pytest.approx(brute, rel=1e-12)
    assert max_distance(np.zeros((100, 3))) == 0.0  # degenerate hull: all pairs


# ----------------------------------------------------------------------------- Eq. 5.2

def test_a_whole_object_overlaps_itself_most_at_the_identity(blob):
    # Cauchy–Schwarz: ∫ o(z) o(x∘z) dz ≤ ∫ o² = d_v(identity) for the whole object as its own part.
    whole = Part(blob.visual, blob.grasp, np.zeros(3), 1.0, "blob")
    poses = gd.sample_cross_correlation(blob.visual, blob.visual, 2000, seed=4)
    d = part_pose_likelihood(whole, blob.visual, np.vstack([IDENTITY, poses]), n_correlation=2000, seed=5)
    assert d[0] >= d[1:].max()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_part_cut_from_an_object_is_found_at_the_identity(blob, seed):
    part = candidate_parts(blob, 1, seed=seed, min_visual_particles=30)[0]
    best = align_part(part, blob.visual, seed=seed).best_pose
    # Within the visual kernel's reach: σ_t = 3 mm, σ_r = 0.3 rad.
    assert np.linalg.norm(best[:3]) < 0.005
    assert rotation_distance(best[3:], IDENTITY[3:]) < 0.15


def test_point_pair_hypotheses_of_a_part_in_its_own_object_hold_the_identity(blob):
    part = candidate_parts(blob, 1, seed=1, min_visual_particles=30)[0]
    hyp = pose_hypotheses(part, blob.visual, n_anchors=32, seed=0)
    assert hyp.shape[1] == 7 and 0 < len(hyp) <= 3 * 32
    near = (np.linalg.norm(hyp[:, :3], axis=1) < 0.005) & (rotation_distance(hyp[:, 3:], IDENTITY[3:]) < 0.15)
    assert near.mean() > 0.5  # every anchor lies on the part's own surface: most votes agree
    assert pose_hypotheses(part, blob.visual, n_anchors=0).shape == (0, 7)
    one = Part(gd.R3S2Density([[0, 0, 0, 0, 0, 1]], position_bandwidth=0.003, orientation_bandwidth=0.3), blob.grasp, np.zeros(3), 0.0, "blob")
    assert pose_hypotheses(one, blob.visual).shape == (0, 7)  # one particle cannot vote


@pytest.mark.parametrize("share", [0.5, 0.8])
def test_hypothesis_centred_kernels_keep_the_importance_weights_unbiased(blob, share):
    # As below, with c = 1 (∫ d_v = π/2), but round 1's kernels sit mostly on the point-pair
    # hypotheses, centres computed from the data: weights d̂_v / q₁ with q₁ the whole mixture.
    part = candidate_parts(blob, 1, seed=2, min_visual_particles=30)[0]
    al = align_part(part, blob.visual, c=1, refine_rounds=1, n_proposals=500, n_refine=3000,
                    refine_bandwidth=(0.02, 0.6), hypothesis_share=share, seed=4)
    w = np.exp(al.log_weights[500:])
    stderr = w.std(ddof=1) / math.sqrt(len(w))
    # The broad target (c = 1) is covered by the 1 − share of kernels on the proposals: the
    # spread grows with share (measured 3.6 % at 0.5, 5–6 % at 0.8 of π/2 for 3000 draws).
    assert stderr < 0.08 * math.pi / 2
    assert abs(w.mean() - math.pi / 2) < 4 * stderr


def test_importance_weights_recover_the_mass_of_the_correlation(blob):
    # With c = 1 the target is d_v itself, whose integral over SE(3) is π/2 (normalised o_v):
    # the refinement round's weights d̂_v / q₁ must average π/2 — a check of the proposal
    # densities' normalisation (the first round's weights are π/2 by construction).
    part = candidate_parts(blob, 1, seed=2, min_visual_particles=30)[0]
    al = align_part(part, blob.visual, c=1, refine_rounds=1, n_proposals=2000, n_refine=2000,
                    refine_bandwidth=(0.02, 0.6), seed=3)
    first = np.exp(al.log_weights[:2000])
    # ... except where the estimate d̂_v is 0 (no draw landed near the object): weight 0.
    hit = al.likelihood[:2000] > 0
    assert hit.mean() > 0.98
    np.testing.assert_allclose(first[hit], math.pi / 2, rtol=1e-9)
    w = np.exp(al.log_weights[2000:])
    stderr = w.std(ddof=1) / math.sqrt(len(w))
    assert stderr < 0.05 * math.pi / 2
    assert abs(w.mean() - math.pi / 2) < 4 * stderr


# ----------------------------------------------------------------------------- Eq. 5.4, 5.7

def test_h_with_large_c_is_the_part_moved_by_its_best_pose(blob):
    part = candidate_parts(blob, 1, seed=0, min_visual_particles=30)[0]
    al = align_part(part, blob.visual, c=500, seed=7)
    from graspdens.learning.transfer import alignment_mixture

    h = alignment_mixture([al], n_particles=2000, seed=8)
    assert al.ess < 1.5  # the weights sit on the best pose
    est = bhattacharyya(h, part.grasp.transformed(al.best_pose), n_samples=4000, seed=9)
    assert est.value > 0.98 - 4 * est.stderr


def test_h_is_a_normalised_grasp_density_with_the_parts_bandwidths(blob):
    part = candidate_parts(blob, 1, seed=1, min_visual_particles=30)[0]
    h = transfer_density(part, blob.visual, n_particles=500, seed=1)
    assert isinstance(h, gd.SE3Density) and len(h) == 500
    assert (h.position_bandwidth, h.orientation_bandwidth) == (part.grasp.position_bandwidth,
                                                               part.grasp.orientation_bandwidth)
    np.testing.assert_allclose(np.linalg.norm(h.particles[:, 3:], axis=1), 1.0, atol=1e-12)


def test_eq_5_7_with_one_part_is_eq_5_4(blob):
    part = candidate_parts(blob, 1, seed=4, min_visual_particles=20)[0]
    one = generalized_density([part], blob.visual, k=1, n=300, seed=11)
    h = transfer_density(part, blob.visual, n_particles=300, seed=11)
    np.testing.assert_array_equal(one.particles, h.particles)
    # k counts the best parts only: more candidates after the first change nothing.
    other = candidate_parts(blob, 1, seed=9)[0]
    np.testing.assert_array_equal(generalized_density([part, other], blob.visual, k=1, n=300, seed=11).particles,
                                  h.particles)


def test_eq_5_7_ranks_generality_results_best_first(blob):
    lib = [blob, _blob(4, "other")]
    parts = candidate_parts(blob, 3, seed=6, min_visual_particles=10)
    ranked = rank_parts(parts, lib, seed=0, n_proposals=300, n_refine=200, n_samples=300, n_particles=300)
    assert [g.value for g in ranked] == sorted((g.value for g in ranked), reverse=True)
    best = generalized_density(ranked[::-1], blob.visual, k=1, n=200, seed=1)
    expected = generalized_density([ranked[0].part], blob.visual, k=1, n=200, seed=1)
    np.testing.assert_array_equal(best.particles, expected.particles)


# ----------------------------------------------------------------------------- Eq. 5.6

def test_generality_averages_over_the_other_objects_only(blob):
    lib = [blob, _blob(4, "a"), _blob(5, "b")]
    part = candidate_parts(blob, 1, seed=3, min_visual_particles=10)[0]
    opts = dict(n_proposals=300, n_refine=200, n_samples=300, n_particles=300)
    g = generality(part, lib, seed=2, **opts)
    assert set(g.per_object) == {"a", "b"}
    scores = [s.score for s in g.per_object.values()]
    assert g.value == pytest.approx(np.mean([s.value for s in scores]))
    assert g.stderr == pytest.approx(math.sqrt(sum(s.stderr**2 for s in scores)) / 2)
    # A pair's score depends on its seed and the object's name, not on the library's order.
    g2 = generality(part, lib[::-1], seed=2, **opts)
    assert g2.value == g.value
    for s in scores:
        assert 0.0 <= s.value <= 1.0 + 4 * s.stderr


def test_generality_needs_another_object(blob):
    part = candidate_parts(blob, 1, seed=0)[0]
    with pytest.raises(ValueError, match="other"):
        generality(part, [blob])


# ----------------------------------------------------------------------------- input errors

def test_bad_inputs_are_refused_with_clear_messages(blob):
    part = candidate_parts(blob, 1, seed=0)[0]
    with pytest.raises(ValueError, match="c must be >= 1"):
        align_part(part, blob.visual, c=0.5)
    with pytest.raises(TypeError, match="Part"):
        align_part(blob, blob.visual)
    with pytest.raises(TypeError, match="R3S2Density"):
        align_part(part, blob.grasp)
    with pytest.raises(ValueError, match="empty"):
        generalized_density([], blob.visual)
    with pytest.raises(ValueError, match="k = 2"):
        generalized_density([part], blob.visual, k=2)
    with pytest.raises(ValueError, match="hypothesis_share"):
        align_part(part, blob.visual, hypothesis_share=1.0)
    with pytest.raises(ValueError, match="n_anchors"):
        align_part(part, blob.visual, n_anchors=-1)
    with pytest.raises(ValueError, match="n_proposals"):
        align_part(part, blob.visual, n_proposals=0)
    with pytest.raises(TypeError, match="visual must be an R3S2Density"):
        LearnedObject("x", blob.grasp, blob.grasp)
    with pytest.raises(ValueError, match="repeated"):
        generality(part, [blob, _blob(4, "a"), _blob(5, "a")])


def test_no_alignment_is_an_error_for_one_part_and_a_zero_score_in_generality(blob):
    # A part whose visual kernel is 1 m wide against a point object 0.1 mm wide: the part's draws
    # all fall beyond the object's kernel cutoff, so every d̂_v is exactly 0.
    vague = Part(gd.R3S2Density([[0, 0, 0, 0, 0, 1]], position_bandwidth=1.0, orientation_bandwidth=0.3),
                 blob.grasp, np.zeros(3), 0.0, "blob")
    point = LearnedObject("point", gd.R3S2Density([[0, 0, 0, 0, 0, 1]], position_bandwidth=1e-4,
                                                  orientation_bandwidth=0.3), blob.grasp)
    opts = dict(n_proposals=5, refine_rounds=0, n_correlation=5)
    with pytest.raises(NoAlignmentError, match="overlaps"):
        align_part(vague, point.visual, seed=0, **opts)
    g = generality(vague, [blob, point], **opts)
    assert g.per_object["point"].score.value == 0.0 and g.per_object["point"].ess == 0.0
