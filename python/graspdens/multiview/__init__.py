"""Object models from unregistered views (SPEC §11): :func:`learn_model` aligns each new partial
view with the model grown so far (pose estimation, then ICP) and fuses it by a voxel merge.
Synthetic views of meshes for tests and benchmarks: :mod:`graspdens.multiview.synthetic`."""
from __future__ import annotations

from .fusion import LearnedModel, ViewFit, learn_model

__all__ = ["LearnedModel", "ViewFit", "learn_model"]
