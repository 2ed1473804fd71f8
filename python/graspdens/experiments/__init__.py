"""Experiments of the thesis, each one command that writes a resumable output directory.

* :func:`run_generalization` — Chapter 5, Section 5.4.2 (i–vi): vision-based and
  generalisation-based initial densities of the four objects, leave-one-out
  (``graspdens experiment generalization --out DIR``; docs/generalization.md);
  :func:`snapped_density` settles transferred grasps on a surface (``--snap``, beyond the thesis).
"""
from .generalization import (DEFAULT_OBJECTS, DEFAULT_PARTS, GeneralizationConfig, GeneralizationResult,
                             run_generalization)
from .snap import snap_to_surface, snapped_density

__all__ = ["DEFAULT_OBJECTS", "DEFAULT_PARTS", "GeneralizationConfig", "GeneralizationResult",
           "run_generalization", "snap_to_surface", "snapped_density"]
