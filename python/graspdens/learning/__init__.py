"""Learning to grasp by exploration (thesis Chapter 4, SPEC §5 and §10).

    import graspdens as gd
    from graspdens import learning
    res = learning.learn("mug", trials=10_000, rounds=5, out="out/learn/mug")   # resumable
    res.density                           # SE3Density, hand → object, ∝ P(success | pose)
    index, pose, success, epsilon, rnd = learning.load_trials("out/learn/mug")

* Initial densities: :func:`object_initial_density` / :func:`vision_density` (surface-point
  visual models), :func:`edge_density` (edge models), :func:`demonstration_density`, and for
  an object on a table :func:`object_tabletop_density` / :func:`tabletop_density` (the
  surface points under the reaching constraints).
* Exploration: :func:`explore` (any initial density, any trial runner), :func:`learn` (MuJoCo);
  balance-heuristic importance weights (:mod:`.weights`), bandwidths chosen from the trials
  (:mod:`.bandwidth`), run directories that resume (:mod:`.store`).
* Generalisation (Chapter 5): :func:`candidate_parts`, :func:`rank_parts` (Bhattacharyya
  generality), :func:`generalized_density` (Eq. 5.7) — docs/generalization.md.
* The robot scenario: :class:`RobotScenario` (drop, scan, pose estimate, reach model, the most
  likely achievable grasp, execution with the table), :class:`ReachModel`, :func:`drop_object`.
"""
from .bandwidth import BandwidthChoice, select_bandwidths, select_bandwidths_by_success
from .drop import DropResult, drop_object
from .explore import ExplorationResult, RoundSummary, explore
from .generality import bhattacharyya, rank_parts
from .generalize import generalized_density
from .initial import object_initial_density, orient_outward, vision_density
from .initial_demos import demonstration_density
from .initial_edges import edge_density, object_edge_density
from .initial_tabletop import object_tabletop_density, tabletop_density
from .parts import LearnedObject, Part, candidate_parts
from .reach import REJECTIONS, ReachModel, feasible_grasps
from .robot import NO_FEASIBLE_GRASP, GraspChoice, RobotAttempt, RobotScenario, choose_grasp
from .robot_session import SessionResult, load_session, robot_session
from .runners import FunctionRunner, SimulatorRunner
from .session import ROBOT_APPROACH_TILT, ROBOT_LEARNING_MARGIN, ROBOT_TABLE, learn, robot_simulator_options
from .store import RunConfigError, Trials, load_trials
from .weights import balance_log_weights, log_mixture, success_integral, truncate_log_weights

__all__ = [
    "BandwidthChoice", "DropResult", "ExplorationResult", "FunctionRunner", "GraspChoice",
    "NO_FEASIBLE_GRASP", "REJECTIONS", "ReachModel", "RobotAttempt", "RobotScenario", "RoundSummary",
    "RunConfigError", "SimulatorRunner", "Trials", "balance_log_weights", "choose_grasp",
    "demonstration_density", "drop_object", "edge_density", "explore", "feasible_grasps", "learn",
    "load_trials", "log_mixture", "object_edge_density", "object_initial_density", "orient_outward",
    "select_bandwidths", "select_bandwidths_by_success", "success_integral", "truncate_log_weights",
    "vision_density", "LearnedObject", "Part", "candidate_parts", "bhattacharyya",
    "rank_parts", "generalized_density", "SessionResult", "load_session", "robot_session",
    "object_tabletop_density", "tabletop_density", "ROBOT_TABLE", "ROBOT_APPROACH_TILT",
    "ROBOT_LEARNING_MARGIN", "robot_simulator_options",
]
