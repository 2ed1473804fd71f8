"""graspdens — learning to grasp from experience (after R. Detry's thesis, 2010).

Densities on SE(3) and R³×S² with a Rust core; visual models and pose estimation; grasp
densities learned from MuJoCo grasp trials. Conventions: :mod:`graspdens.conventions`.

>>> import numpy as np, graspdens as gd
>>> d = gd.SE3Density(np.array([[0, 0, 0, 1, 0, 0, 0.]]), position_bandwidth=0.01, orientation_bandwidth=0.3)
>>> float(d.evaluate([0, 0, 0, 1, 0, 0, 0])[0]) > 0.99
True
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from . import _core
from .conventions import IDENTITY_POSE
from .correlation import cross_correlation, sample_cross_correlation
from .density import R3S2Density, SE3Density, load_density
from .pose import PoseEstimate, Recognition, estimate_pose, pose_scores, recognize

__version__: str = _core.__version__

__all__ = [
    "IDENTITY_POSE",
    "PoseEstimate",
    "R3S2Density",
    "Recognition",
    "SE3Density",
    "cross_correlation",
    "estimate_pose",
    "pose_scores",
    "recognize",
    "load_density",
    "num_threads",
    "sample_cross_correlation",
    "set_num_threads",
    "conventions",
    "grasp",
    "io",
    "learning",
    "scenes",
    "visual",
]

# Subpackages with heavy dependencies (MuJoCo, trimesh) load on first use.
_LAZY = {"grasp", "io", "scenes", "visual", "plot", "demo", "learning"}

if TYPE_CHECKING:
    from . import grasp, io, learning, scenes, visual  # noqa: F401


def set_num_threads(n: int) -> None:
    """Use ``n`` worker threads in the Rust core (0: one per core). Results never depend on it."""
    if isinstance(n, bool) or not isinstance(n, int):
        raise TypeError(f"n must be an int, got {type(n).__name__}")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    _core.set_num_threads(n)


def num_threads() -> int:
    """Number of worker threads of the Rust core."""
    return _core.num_threads()


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module = importlib.import_module(f".{name}", __name__)
        globals()[name] = module
        return module
    raise AttributeError(f"module 'graspdens' has no attribute {name!r}")
