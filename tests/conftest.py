"""Shared fixtures: the bundled scenario, the robot and its symbolic twin are built once per session."""

from pathlib import Path

import numpy as np
import pytest

from csqp import robot as robot_module
from csqp import scenario as scenario_module


@pytest.fixture(scope="session")
def scenario():
    """The shared benchmark scenario (hand-made capsules): every reference figure is on it."""
    return scenario_module.load(scenario_module.BENCHMARK_SCENARIO)


@pytest.fixture(scope="session")
def robot(scenario):
    return robot_module.load_robot(scenario)


@pytest.fixture(scope="session")
def symbolic(robot):
    from csqp.symbolic import SymbolicRobot

    return SymbolicRobot(robot)


@pytest.fixture(scope="session")
def build_cache(tmp_path_factory) -> Path:
    """One compile cache for the whole test session, so each library is compiled once."""
    return tmp_path_factory.mktemp("csqp_cache")


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def random_configurations(robot, rng, count: int) -> np.ndarray:
    """Configurations uniformly inside the joint limits."""
    lower, upper = robot.position_lower, robot.position_upper
    return lower + (upper - lower) * rng.random((count, robot.nq))
