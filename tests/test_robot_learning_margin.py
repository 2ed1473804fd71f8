"""Learning for the robot with an ε margin (graspdens.learning.session.robot_simulator_options)."""

import math

import numpy as np
import pytest

from graspdens.grasp import GraspSimulator
from graspdens.learning.session import ROBOT_LEARNING_MARGIN, ROBOT_TABLE, robot_simulator_options

# Two side grasps of the wine glass' bowl from its margin-learned run (evaluation round): ε
# just above the execution threshold 0.05, below 0.05 + margin.
GRASPS = np.array([
    [0.0328602021, 0.0068695468, 0.0927023180, -0.5468772634, -0.1629061927, 0.8028624678, -0.1726229678],
    [0.0372618073, 0.0084347507, 0.0900840394, 0.5943022133, 0.1250451378, -0.7706487789, 0.1930519421],
])


def test_options_are_the_table_and_the_raised_threshold():
    opts = robot_simulator_options()
    assert opts["table"] == ROBOT_TABLE
    assert opts["threshold"] == pytest.approx(0.05 + ROBOT_LEARNING_MARGIN)
    assert robot_simulator_options(0.0)["threshold"] == 0.05
    assert robot_simulator_options(0.01, threshold=0.1)["threshold"] == pytest.approx(0.11)


@pytest.mark.parametrize("margin", [math.nan, -0.001, 0.5, True, "0.005"])
def test_bad_margins_are_refused_by_name(margin):
    with pytest.raises(ValueError, match="margin"):
        robot_simulator_options(margin)


def test_the_margin_changes_the_label_never_the_physics():
    strict = GraspSimulator("wine_glass", **robot_simulator_options())
    plain = GraspSimulator("wine_glass", table=ROBOT_TABLE)
    for g in GRASPS:
        a, b = strict.trial(g), plain.trial(g)
        assert a.epsilon == b.epsilon                         # same trial, bit for bit
        assert a.success == (a.epsilon > strict.threshold)
        assert b.success == (b.epsilon > 0.05)
