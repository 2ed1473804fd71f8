"""Edge models from line-segment files: reader and segment sampling."""
from __future__ import annotations

import numpy as np
import pytest

import graspdens as gd


def test_segment_file_round_trip_and_units(tmp_path):
    seg = np.array([[[0, 0, 0], [100, 0, 0]], [[0, 0, 0], [0, 50, 0]]], dtype=float)  # mm
    f = tmp_path / "edges.txt"
    f.write_text("# x1 y1 z1 x2 y2 z2\n" + "\n".join(" ".join(map(str, s.ravel())) for s in seg) + "\n")
    got = gd.io.read_segments(f, units="mm")
    np.testing.assert_allclose(got, seg / 1000)
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3 4 5\n")
    with pytest.raises(ValueError, match="6 \\(x1 y1 z1 x2 y2 z2\\)"):
        gd.io.read_segments(bad)
    with pytest.raises(FileNotFoundError):
        gd.io.read_segments(tmp_path / "missing.txt")


def test_segment_model_samples_length_uniformly_along_tangents():
    # An L of a 10 cm and a 5 cm edge sampled every 5 mm: 20 + 10 particles, directions along
    # the axes, weights proportional to the length each particle stands for (equal here).
    seg = np.array([[[0, 0, 0], [0.1, 0, 0]], [[0, 0, 0], [0, 0.05, 0]]])
    d = gd.visual.segment_model(seg, spacing=0.005)
    assert len(d) == 30
    dirs = np.abs(d.orientations)
    on_x = dirs[:, 0] > 0.999
    assert on_x.sum() == 20 and (dirs[~on_x, 1] > 0.999).all()
    np.testing.assert_allclose(d.weights, 1 / 30)
    np.testing.assert_allclose(np.sort(d.positions[on_x, 0]), 0.0025 + 0.005 * np.arange(20))
    # The density is largest on the segments and follows their direction.
    on = d.evaluate([[0.05, 0, 0, 1, 0, 0]])[0]
    across = d.evaluate([[0.05, 0, 0, 0, 0, 1]])[0]
    off = d.evaluate([[0.05, 0.03, 0, 1, 0, 0]])[0]
    assert on > 100 * across and on > 100 * off


def test_segment_model_bad_input():
    with pytest.raises(ValueError, match=r"shape \(k, 2, 3\)"):
        gd.visual.segment_model(np.zeros((3, 6)))
    with pytest.raises(ValueError, match="zero length"):
        gd.visual.segment_model(np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match="NaN"):
        gd.visual.segment_model(np.full((1, 2, 3), np.nan))
