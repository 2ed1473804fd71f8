"""Edges from stereo (graspdens.stereo): a rendered cube with six face colours has known edges,
positions and side colours; pose estimation on its stereo edges with colour finds its pose."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

import graspdens as gd
from graspdens import io
from graspdens.conventions import matrix_from_pose, pose_from_matrix, rotation_distance
from graspdens.stereo import (StereoRig, detect_edges, look_at, one_sided, pair_edges, render_stereo_pair,
                              write_segments)
from graspdens.stereo.synthetic import PALETTE, colour_faces, distance_to_segments, true_edges

SIDE = 0.1
BASELINE = 0.12


def _rig(eye, size=(480, 360)):
    return StereoRig(size[0], size[1], np.radians(45.0), BASELINE, look_at(eye, [0.0, 0.0, 0.0]))


@pytest.fixture(scope="module")
def cube():
    return colour_faces(trimesh.creation.box(extents=[SIDE] * 3))


@pytest.fixture(scope="module")
def cube_views(cube):
    """Stereo edges of the cube from two opposite diagonals (9 edges each, 12 in all), in the
    cube frame. Along a diagonal the vertical edges image vertically and the others at ±30°
    from the rows, so none lies along the epipolar lines."""
    out = []
    for eye in ([0.3, 0.3, 0.3], [-0.3, -0.3, -0.3]):
        rig = _rig(eye)
        pair = render_stereo_pair([(cube, [0, 0, 0, 1, 0, 0, 0])], rig)
        segs = pair_edges(pair)
        out.append((pair, segs, segs.transformed(matrix_from_pose(rig.pose))))
    return out


def _edges_of_cube(cube):
    """The 12 edges (a, b) and, for each, the colours of its two faces."""
    v = cube.vertices
    colours = cube.visual.face_colors[:, :3].astype(float) / 255
    edges = []
    for (i, j) in cube.face_adjacency_edges[cube.face_adjacency_angles > 1.0]:
        faces = cube.face_adjacency[(cube.face_adjacency_edges == [i, j]).all(1)
                                    | (cube.face_adjacency_edges == [j, i]).all(1)][0]
        edges.append((v[i], v[j], colours[faces[0]], colours[faces[1]]))
    return edges


def _segment_to_line(seg, a, b):
    d = (b - a) / np.linalg.norm(b - a)
    dist = [np.linalg.norm(np.cross(p - a, d)) for p in seg]
    s = [(p - a) @ d for p in seg]
    return max(dist), s, abs(d @ (seg[1] - seg[0])) / np.linalg.norm(seg[1] - seg[0])


def test_render_matches_the_pinhole_model(cube):
    rig = _rig([0.3, 0.3, 0.3])
    pair = render_stereo_pair([(cube, [0, 0, 0, 1, 0, 0, 0])], rig)
    left, right = rig.camera_matrices()
    # The cube's nearest corner (+,+,+) projects where the pinhole model says, at its depth.
    corner = np.array([SIDE / 2] * 3)
    c = np.linalg.inv(left) @ np.append(corner, 1)
    uv, inside = rig.intrinsics.project(c[None, :3])
    assert inside[0]
    u, v = np.rint(uv[0]).astype(int)
    assert pair.depth_left[v, u] == pytest.approx(c[2], abs=2e-3)
    # Rectified: the right camera is the left one moved by the baseline along its x axis.
    np.testing.assert_allclose(right[:3, 3] - left[:3, 3], BASELINE * left[:3, 0], atol=1e-12)
    np.testing.assert_allclose(right[:3, :3], left[:3, :3])
    # With ambient light only every face shows its own colour.
    assert {tuple(p) for p in PALETTE[:6]} & {tuple(p) for p in pair.left.reshape(-1, 3)}


def test_cube_stereo_gives_its_12_edges_in_place(cube, cube_views):
    segs = np.concatenate([w.segments for _, _, w in cube_views])
    assert len(segs) >= 30
    edges = _edges_of_cube(cube)
    assert len(edges) == 12
    d = distance_to_segments(segs.reshape(-1, 3), np.array([[a, b] for a, b, _, _ in edges])).reshape(-1, 2)
    # Depth error σ_Z = Z² σ_d / (f b) ≈ 0.27 mm per 0.1 px of disparity error at Z = 0.43 m.
    assert np.mean(d.max(axis=1) < 2e-3) >= 0.9
    for a, b, _, _ in edges:
        covered = np.zeros(20, dtype=bool)
        for seg in segs:
            dist, s, cos = _segment_to_line(seg, a, b)
            if dist < 2e-3 and cos > np.cos(np.radians(10)):
                lo, hi = sorted(np.clip(np.array(s) / SIDE, 0, 1))
                covered[int(lo * 20):int(np.ceil(hi * 20))] = True
        assert covered.mean() > 0.5, f"edge {a} – {b} covered {covered.mean():.0%}"


def test_cube_edges_carry_their_face_colours(cube, cube_views):
    edges = _edges_of_cube(cube)
    lines = np.array([[a, b] for a, b, _, _ in edges])
    checked = 0
    for _, _, w in cube_views:
        mid = w.segments.mean(axis=1)
        for seg_mid, col in zip(mid, w.colours):
            d = [distance_to_segments(seg_mid[None], lines[i:i + 1])[0] for i in range(12)]
            k = int(np.argmin(d))
            if d[k] > 2e-3:
                continue
            faces = [edges[k][2], edges[k][3]]
            background = np.zeros(3)
            sides = [col[:3], col[3:]]
            # Each side is one of the edge's two faces or (on the silhouette) the black background,
            # and at least one side is a face.
            near = [min(np.abs(s - f).max() for f in faces + [background]) for s in sides]
            assert max(near) < 0.08, (sides, faces)
            assert min(min(np.abs(s - f).max() for f in faces) for s in sides) < 0.08
            checked += 1
    assert checked >= 30


def test_segment_files_round_trip(cube_views, tmp_path):
    _, segs, _ = cube_views[0]
    path = write_segments(tmp_path / "cube.seg", segs.segments, segs.colours)
    back, colours = io.read_segments(path, return_colors=True)
    np.testing.assert_allclose(back, segs.segments, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(colours, segs.colours, atol=1e-8)
    plain = write_segments(tmp_path / "plain.seg", segs.segments)
    assert io.read_segments(plain, return_colors=True)[1] is None


def test_pose_on_stereo_edges_with_colour(cube, cube_views):
    """The cube's 24 rotations look alike without colour; its face colours single out one.

    The reference search (no geometric hypotheses): the fast preset's point-pair votes are blind
    to colour and, for geometry this symmetric, may offer only other rotations (docs/views.md)."""
    pair, segs, _ = cube_views[0]
    spacing = SIDE * np.sqrt(3) / 40
    model = one_sided(gd.visual.edge_model(cube, spacing=spacing))
    scene = one_sided(gd.visual.segment_model(segs.segments, spacing=spacing, appearance=segs.colours))
    truth = pose_from_matrix(np.linalg.inv(matrix_from_pose(pair.rig.pose)))  # cube -> left camera
    est = gd.estimate_pose(model, scene, seed=0, method="reference", chains=8, steps=3000)
    assert np.linalg.norm(est.pose[:3] - truth[:3]) < 5e-3
    assert np.degrees(rotation_distance(est.pose[3:], truth[3:])) < 5.0
    # Colour is what decides: colour-blind, a quarter turn about a face normal scores the same.
    quarter = np.concatenate([truth[:3], gd.conventions.quat_multiply(truth[3:], [np.sqrt(0.5), np.sqrt(0.5), 0, 0])])
    blind = gd.pose_scores(model.with_appearance(None), scene.with_appearance(None), np.stack([truth, quarter]),
                           saturation=0.5)
    coloured = gd.pose_scores(model, scene, np.stack([truth, quarter]), saturation=0.5)
    # The turn keeps the colour of the face it turns about (one of the three seen): about half
    # of the one-sided support remains.
    assert coloured[1] < 0.65 * coloured[0]
    assert blind[1] > 0.9 * blind[0]


def test_one_sided_splits_each_particle_by_side(cube):
    m = gd.visual.edge_model(cube)
    s = one_sided(m)
    assert len(s) == 2 * len(m)
    np.testing.assert_allclose(s.weights.sum(), m.weights.sum())
    np.testing.assert_array_equal(s.appearance[: len(m), :3], s.appearance[: len(m), 3:])
    np.testing.assert_array_equal(s.appearance[: len(m), :3], m.appearance[:, :3])
    with pytest.raises(ValueError, match="colours"):
        one_sided(m.with_appearance(None))


def test_edges_of_a_step_are_subpixel_and_oriented():
    """A vertical step between two colours at u = 20.3 (area-weighted pixel 20)."""
    img = np.zeros((40, 48, 3))
    img[:, :, 0] = 0.9
    img[:, 21:] = [0.1, 0.2, 0.8]
    img[:, 20] = 0.7 * img[:, 19] + 0.3 * img[:, 21]  # the step crosses pixel 20 at 30 %
    e = detect_edges(img)
    rows = (e.pixel[:, 1] > 5) & (e.pixel[:, 1] < 34)
    assert rows.sum() >= 25
    # Pixel centres at integers: pixel 20 spans [19.5, 20.5] and is 70 % red → the step is at 20.2.
    np.testing.assert_allclose(e.position[rows, 0], 20.2, atol=0.15)
    np.testing.assert_allclose(np.abs(e.tangent[rows, 1]), 1.0, atol=1e-6)
    # Dark → bright normal; the bright (red, luma 0.27 vs 0.23) side is colour_plus.
    np.testing.assert_allclose(e.colour_plus[rows].mean(axis=0), [0.9, 0, 0], atol=0.02)
    np.testing.assert_allclose(e.colour_minus[rows].mean(axis=0), [0.1, 0.2, 0.8], atol=0.02)


def test_true_edges_of_a_box_are_its_12_edges(cube):
    e = true_edges([(cube, [0, 0, 0, 1, 0, 0, 0])], [1.0, 0.7, 0.4])
    lengths = np.linalg.norm(e[:, 1] - e[:, 0], axis=1)
    # The faces' diagonals are flat (0°) and the camera sees no contour inside a convex box.
    assert len(e) == 12 and np.allclose(lengths, SIDE)


@pytest.mark.parametrize("kwargs, error", [
    (dict(width=4, height=4, fovy=1.0, baseline=0.1), ValueError),
    (dict(width=64, height=48, fovy=4.0, baseline=0.1), ValueError),
    (dict(width=64, height=48, fovy=1.0, baseline=0.0), ValueError),
])
def test_bad_rigs_are_refused(kwargs, error):
    with pytest.raises(error):
        StereoRig(pose=np.array([0, 0, 0, 1, 0, 0, 0.0]), **kwargs)


def test_bad_images_are_refused():
    with pytest.raises(ValueError, match="shape"):
        detect_edges(np.zeros((20, 20)))
    with pytest.raises(ValueError, match="range|finite"):
        detect_edges(np.full((20, 20, 3), 2.0))
    with pytest.raises(ValueError, match="differ"):
        from graspdens.stereo import reconstruct_edges

        reconstruct_edges(np.zeros((20, 20, 3)), np.zeros((20, 24, 3)), focal=100, cx=10, cy=10, baseline=0.1)
