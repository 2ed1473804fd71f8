"""Edges from a stereo pair (thesis Chapter 3's sparse-stereo input).

* :mod:`.render` — rectified stereo pairs of coloured meshes rendered offscreen with MuJoCo;
* :mod:`.edges` — image edges with sub-pixel position, 2-D orientation and side colours, and
  their runs straightened into local lines;
* :mod:`.reconstruct` — matching along rectified rows, triangulation, 3-D edge segments with
  the colours on both sides, written as files :func:`graspdens.io.read_segments` reads;
* :mod:`.flat` — edges along the rows (no disparity) lifted through the corners they run between;
* :mod:`.colour` — one-sided colour edges, so that silhouettes count in coloured pose scores;
* :mod:`.synthetic` — coloured polyhedra, tabletop scenes and their true edges.

Pose estimation on stereo edges::

    segs = pair_edges(pair)                                   # left camera frame
    scene = one_sided(gd.visual.segment_model(segs.segments, spacing=v, appearance=segs.colours))
    model = one_sided(gd.visual.edge_model(mesh, spacing=v))  # mesh with face colours
    est = gd.estimate_pose(model, scene)
"""
from __future__ import annotations

from .colour import one_sided
from .edges import EdgeMap, detect_edges
from .reconstruct import EdgeSegments, match_edges, pair_edges, reconstruct_edges, write_segments
from .render import StereoPair, StereoRig, look_at, render_stereo_pair

__all__ = ["EdgeMap", "EdgeSegments", "StereoPair", "StereoRig", "detect_edges", "look_at", "match_edges",
           "one_sided", "pair_edges", "reconstruct_edges", "render_stereo_pair", "write_segments"]
