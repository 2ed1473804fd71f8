"""Hierarchical visual models and their inference by belief propagation (thesis Chapter 3,
SPEC §11): :func:`learn_hierarchy` builds a tree of parts from a flat model,
:func:`estimate_pose_hierarchical` (also reached through :func:`graspdens.estimate_pose`)
finds the object and the pose and visibility of each part. See ``docs/hierarchy.md``."""
from __future__ import annotations

from .inference import HierarchicalPoseEstimate, PartBelief, estimate_pose_hierarchical
from .io import load_hierarchy, save_hierarchy
from .model import HierarchicalModel, Part, learn_hierarchy

__all__ = ["HierarchicalModel", "HierarchicalPoseEstimate", "Part", "PartBelief", "estimate_pose_hierarchical",
           "learn_hierarchy", "load_hierarchy", "save_hierarchy"]
