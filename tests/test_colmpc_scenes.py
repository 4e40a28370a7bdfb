"""The shipped colmpc scenes are colmpc's: obstacles, start and target as colmpc builds them.

colmpc (agimus-project/colmpc, examples/scenes.yaml at commit 52d2964, read by its
param_parsers.ParamParser) builds each obstacle as coal.Ellipsoid(*dim) placed at
pin.SE3(pin.Quaternion(*orientation).normalized().toRotationMatrix(), translation): the four
numbers go to Eigen's (w, x, y, z) constructor, not csqp's (x, y, z, w). The numbers below are
transcribed from that file; the test rebuilds colmpc's objects the same way and compares them,
and their coal distances to probe capsules, with what csqp loads.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

from csqp.robot import load_robot
from csqp.scenario import load
from csqp.shapes import rpy_to_matrix

# scene -> (INITIAL_CONFIG, TARGET_POSE (orientation, translation), SAFETY_THRESHOLD, OBSTACLES)
COLMPC = {
    1: ([-0.06709294, 1.35980773, -0.81605989, 0.74243348, 0.42419277, 0.45547585, -0.00456262], ([0, 0, 1, 0], [0, 0.5, 1.2]), 0.0,
        [([0, 0.1, 1.2], [0, 0.707, 0.707, 0], [0.15, 0.1, 0.075])]),
    2: ([6.87676046e-02, 1.87133260, -9.23646871e-01, 6.62962572e-01, 5.02801754e-01, 1.696128891, 4.77514312e-01],
        ([0, 0, 1, 0], [0, 0.2, 0.9]), 0.001,
        [([0.0, 0.0, 0.9], [0.707, 0, 0.707, 0], [0.12, 0.06, 0.2]), ([0.0, 0.4, 0.9], [0.707, 0, 0.707, 0], [0.12, 0.06, 0.2]),
         ([-0.2, 0.2, 0.9], [0.5, 0.5, -0.5, 0.5], [0.12, 0.06, 0.2]), ([0.2, 0.2, 0.9], [0.5, 0.5, -0.5, 0.5], [0.12, 0.06, 0.2])]),
    3: ([-0.566, 0.8085, -1.0189, -0.4379, 0.7698, 1.092, -0.2002], ([0, 0, 1, 0], [0.1, -0.25, 1.34]), 0.0,
        [([0.1, 0.1, 1.2], [0.7071, 0.7071, 0, 0], [0.25, 0.1, 1.0])]),
}  # fmt: skip


def _colmpc_placement(translation, orientation) -> pin.SE3:
    return pin.SE3(pin.Quaternion(*orientation).normalized().toRotationMatrix(), np.array(translation, dtype=float))


@pytest.mark.parametrize("scene", sorted(COLMPC))
def test_scene_matches_colmpcs_model(scene):
    q0, (orientation, translation), threshold, obstacles = COLMPC[scene]
    scenario = load(f"colmpc_scene{scene}")
    np.testing.assert_allclose(scenario.q0, q0, rtol=0, atol=0)
    assert scenario.ocp.eps == threshold
    target = scenario.goal("A")
    expected = _colmpc_placement(translation, orientation)
    np.testing.assert_allclose(target.translation, expected.translation, atol=0)
    np.testing.assert_allclose(target.rotation, expected.rotation, atol=1e-9)
    assert target.frame == scenario.robot.end_effector_frame == "panda_leftfinger"  # colmpc's OCP frame
    assert len(scenario.obstacles) == len(obstacles)
    rng = np.random.default_rng(scene)
    probe = coal.Capsule(0.05, 0.2)
    for ours, (center, quaternion, dim) in zip(scenario.obstacles, obstacles):
        theirs = _colmpc_placement(center, quaternion)
        np.testing.assert_allclose(ours.shape.radii, dim, atol=0)
        np.testing.assert_allclose(ours.center, theirs.translation, atol=0)
        np.testing.assert_allclose(rpy_to_matrix(ours.rpy), theirs.rotation, atol=1e-9)
        ellipsoid = coal.Ellipsoid(*dim)
        for _ in range(20):  # probe capsules around the obstacle see the same distances
            pose = pin.SE3(pin.exp3(rng.normal(size=3)), theirs.translation + rng.uniform(-0.6, 0.6, 3))
            results = []
            for placement in (theirs, pin.SE3(rpy_to_matrix(ours.rpy), np.asarray(ours.center))):
                result = coal.DistanceResult()
                coal.distance(probe, coal.Transform3s(pose.rotation, pose.translation), ellipsoid,
                              coal.Transform3s(placement.rotation, placement.translation), coal.DistanceRequest(), result)  # fmt: skip
                results.append(result.min_distance)
            assert abs(results[0] - results[1]) < 1e-7


@pytest.mark.parametrize("scene", sorted(COLMPC))
def test_scene_starts_at_rest_at_goal_b_and_outside_the_obstacles(scene):
    from csqp.sim import Simulator

    scenario = load(f"colmpc_scene{scene}")
    robot = load_robot(scenario)
    np.testing.assert_array_equal(scenario.goal("B").q_ik, scenario.q0)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, scenario.q0)
    placement = data.oMf[robot.model.getFrameId("panda_leftfinger")]
    np.testing.assert_allclose(scenario.goal("B").translation, placement.translation, atol=1e-8)
    simulator = Simulator(robot, scenario, "static")
    simulator.reset(scenario.q0, np.zeros(robot.nv))
    distances = simulator.true_distances()
    assert np.min(distances) > 0
