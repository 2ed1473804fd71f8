"""Stereo edges near the epipolar direction (graspdens.stereo): straightened runs, matching on
run lines for edges 2-20° from the rows, and edges along the rows lifted through their corners."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspdens.conventions import matrix_from_pose
from graspdens.stereo import StereoRig, detect_edges, look_at, pair_edges, render_stereo_pair
from graspdens.stereo.edges import straightened
from graspdens.stereo.flat import flat_runs, join_flat_runs
from graspdens.stereo.synthetic import colour_faces, distance_to_segments

SIDE = 0.1
HALF = SIDE / 2


def _shallow_step(angle_deg: float, shape=(60, 160), sub: int = 8):
    """A red/blue step along ``v = 30 + tan(angle) (u − 80)``, each pixel the area mean of
    ``sub × sub`` samples (pixel ``(i, j)`` spans ``[j − ½, j + ½] × [i − ½, i + ½]``)."""
    h, w = shape
    s = (np.arange(sub) + 0.5) / sub - 0.5
    u = np.arange(w)[None, :, None, None] + s[None, None, None, :]
    v = np.arange(h)[:, None, None, None] + s[None, None, :, None]
    below = (v > 30 + np.tan(np.radians(angle_deg)) * (u - 80)).mean(axis=(2, 3))
    img = np.empty((h, w, 3))
    img[:] = [0.9, 0.1, 0.1]
    img += below[..., None] * (np.array([0.1, 0.2, 0.8]) - img)
    return img


def test_straightened_runs_follow_a_shallow_step():
    """On a step 6° from the rows, the straightened lines are closer to the true line than the
    pixels' own positions and tangents (errors in pixels and degrees, median over the run)."""
    angle = 6.0
    e = detect_edges(_shallow_step(angle))
    inner = (e.pixel[:, 0] > 20) & (e.pixel[:, 0] < 140)
    assert inner.sum() >= 100
    s = straightened(e)
    truth = np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))])
    normal = np.array([-truth[1], truth[0]])

    def errors(m):
        off = np.abs((m.position[inner] - [80.0, 30.0]) @ normal)
        turn = np.degrees(np.arccos(np.clip(np.abs(m.tangent[inner] @ truth), 0, 1)))
        return np.median(off), np.median(turn)

    (off0, turn0), (off1, turn1) = errors(e), errors(s)
    assert off1 < 0.05 and turn1 < 0.3
    assert off1 <= off0 and turn1 <= turn0
    # The normal keeps its dark → bright sign and stays perpendicular to the tangent.
    assert np.all((s.normal * e.normal).sum(axis=1) > 0)
    np.testing.assert_allclose((s.normal * s.tangent).sum(axis=1), 0.0, atol=1e-12)


@pytest.fixture(scope="module")
def cube():
    return colour_faces(trimesh.creation.box(extents=[SIDE] * 3))


def _view(cube, yaw_deg: float):
    """The cube turned by ``yaw`` about z, seen from +x and above with a 6 cm baseline (both
    cameras between the planes y = ±5 cm, so neither sees a side face): its edges along y
    image within a few degrees of the rows (at 0°: along them)."""
    a = np.radians(yaw_deg)
    objects = [(cube, [0, 0, 0, np.cos(a / 2), 0, 0, np.sin(a / 2)])]
    rig = StereoRig(480, 360, np.radians(45.0), 0.06, look_at([0.4, 0.0, 0.25], [0.0, 0.0, 0.0]))
    return objects, rig, render_stereo_pair(objects, rig)


def _near(segments, a, b, tol=2e-3):
    """Which segments have both end points within ``tol`` of the segment ``a b``."""
    if len(segments) == 0:
        return np.zeros(0, dtype=bool)
    line = np.array([[a, b]], dtype=np.float64)
    return distance_to_segments(segments.reshape(-1, 3), line).reshape(-1, 2).max(axis=1) < tol


def test_edges_a_few_degrees_from_the_rows_are_matched_on_their_lines(cube):
    objects, rig, pair = _view(cube, 6.0)
    cam = matrix_from_pose(rig.pose)
    m = matrix_from_pose(objects[0][1])
    # The front face's top and bottom edges, along the cube's y axis.
    edges = [(m[:3, :3] @ [HALF, -HALF, z] + m[:3, 3], m[:3, :3] @ [HALF, HALF, z] + m[:3, 3]) for z in (HALF, -HALF)]
    new = pair_edges(pair, flat_join=None).transformed(cam).segments
    old = pair_edges(pair, flat_join=None, matching=dict(min_line_slant=np.radians(20.0))).transformed(cam).segments
    for a, b in edges:
        assert _near(old, a, b).sum() == 0  # skipped below 20° from the rows
        assert _near(new, a, b).sum() >= 3
    corners = np.array([[sx, sy, sz] for sx in (-HALF, HALF) for sy in (-HALF, HALF) for sz in (-HALF, HALF)])
    box_edges = np.array([[c, d] for c in corners for d in corners
                          if np.isclose(np.abs(c - d).sum(), SIDE)]) @ m[:3, :3].T + m[:3, 3]
    within = distance_to_segments(new.reshape(-1, 3), box_edges).reshape(-1, 2).max(axis=1) < 2e-3
    assert within.mean() >= 0.95


def test_edges_along_the_rows_are_lifted_through_their_corners(cube):
    objects, rig, pair = _view(cube, 0.0)
    cam = matrix_from_pose(rig.pose)
    base = pair_edges(pair, flat_join=None)
    full = pair_edges(pair)
    assert len(full) > len(base)
    np.testing.assert_array_equal(full.segments[: len(base)], base.segments)
    lifted = full.transformed(cam).segments[len(base):]
    colours = full.colours[len(base):]
    # The front face's bottom edge (y from -5 to 5 cm at x = 5, z = -5 cm): front colour | background.
    hit = _near(lifted, [HALF, -HALF, -HALF], [HALF, HALF, -HALF])
    assert hit.sum() == 1
    front = cube.visual.face_colors[np.argmax(cube.face_normals[:, 0]), :3] / 255.0
    np.testing.assert_allclose(colours[hit][0], np.concatenate([front, [0, 0, 0]]), atol=0.05)
    d = lifted[hit][0, 1] - lifted[hit][0, 0]
    assert abs(d[1]) / np.linalg.norm(d) > 0.999


def test_flat_runs_of_a_step_along_the_rows():
    e = detect_edges(_shallow_step(0.0))
    ends, colours, pixels = flat_runs(e, max_slant=np.radians(2.0))
    assert len(ends) == 1 and pixels[0] >= 140
    np.testing.assert_allclose(ends[0, :, 1], 30.0, atol=0.05)
    # Nothing reconstructed to join: no segment.
    seg, col, run = join_flat_runs(ends, colours, np.zeros((0, 2, 3)), np.zeros((0, 6)), focal=400, cx=80, cy=30)
    assert seg.shape == (0, 2, 3) and col.shape == (0, 6) and len(run) == 0


def test_bad_settings_are_refused():
    img = np.zeros((20, 20, 3))
    from graspdens.stereo import reconstruct_edges

    with pytest.raises(ValueError, match="flat_join"):
        reconstruct_edges(img, img, focal=100, cx=10, cy=10, baseline=0.1, flat_join=-1.0)
    with pytest.raises(ValueError, match="min_line_slant"):
        reconstruct_edges(img, img, focal=100, cx=10, cy=10, baseline=0.1,
                          matching=dict(min_line_slant=np.radians(30.0)))
    e = detect_edges(_shallow_step(6.0))
    with pytest.raises(ValueError, match="radius"):
        straightened(e, radius=0.0)
