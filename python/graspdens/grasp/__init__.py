"""Simulated grasp trials (SPEC §6): Barrett hand in MuJoCo, four objects, Ferrari–Canny ε.

    from graspdens import grasp
    sim = grasp.GraspSimulator("mug")
    r = sim.trial([-0.0080132, 0.0554366, 0.0588, -0.3387837, -0.2440575, -0.6636535, 0.6206655])
    r.success, r.epsilon, r.reason, r.contacts, r.joints
    results = sim.trials(poses, workers=2)                       # process pool, input order

Grasp densities (SPEC §5): ``initial_density`` from an object's surface, ``demonstration_density``
from teacher poses, ``empirical_density`` from trial outcomes by importance sampling.
``body_from_visual_model`` rebuilds a body to run trials on from a surface-point visual model
(an object seen, not meshed).
"""

import os as _os
import sys as _sys

# MuJoCo picks its OpenGL backend when first imported. On a headless Linux machine the default
# (GLFW) cannot open a context, EGL can: choose it unless the user already chose.
if ("mujoco" not in _sys.modules and "MUJOCO_GL" not in _os.environ
        and _sys.platform.startswith("linux") and not _os.environ.get("DISPLAY")):
    _os.environ["MUJOCO_GL"] = "egl"

from .density import approach_poses, demonstration_density, empirical_density, initial_density
from .objects import BUILTIN_OBJECTS, GraspObject, assets_dir, load_object
from .quality import contact_wrenches, ferrari_canny
from .simulator import REASONS, Contacts, GraspSimulator, TrialResult
from .visual_body import body_from_visual_model

__all__ = [
    "ferrari_canny", "contact_wrenches", "GraspSimulator", "TrialResult", "Contacts", "REASONS",
    "GraspObject", "load_object", "assets_dir", "BUILTIN_OBJECTS",
    "approach_poses", "initial_density", "demonstration_density", "empirical_density",
    "body_from_visual_model",
]
