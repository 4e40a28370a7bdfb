"""Obstacle predictors: what the controller places at each node from measured poses only."""

from __future__ import annotations

import math

import numpy as np
import pytest

from csqp.motion import obstacle_poses_at
from csqp.prediction import ConstantVelocityPredictor, OraclePredictor, StaticPredictor, make_predictor
from csqp.scenario import Motion, Obstacle
from csqp.shapes import Sphere

WAYPOINTS = Motion(type="waypoints", times=np.array([0.0, 1.0, 2.0]), points=np.array([[0.5, -0.3, 0.2], [0.5, 0.2, 0.2], [0.1, 0.2, 0.4]]))
OBSTACLES = (Obstacle("crossing", Sphere(0.05), np.array([0.5, -0.3, 0.2]), np.zeros(3), WAYPOINTS),)


def _observe(predictor, times):
    for t in times:
        predictor.observe(t, obstacle_poses_at(OBSTACLES, t))


def test_constant_velocity_is_exact_on_a_straight_leg():
    """Measured on the first leg (0.5 m/s along y), the prediction over a 1 s horizon inside the
    leg equals the motion itself (a first-order estimator is exact on first-order motion)."""
    predictor = ConstantVelocityPredictor(window=3, lookahead=math.inf)
    _observe(predictor, [0.30, 0.31, 0.32])
    times = 0.32 + 0.05 * np.arange(11)
    poses, velocities = predictor.predict(times)
    expected = np.stack([obstacle_poses_at(OBSTACLES, t) for t in times])
    np.testing.assert_allclose(poses, expected, atol=1e-12)
    np.testing.assert_allclose(velocities[:, 0], np.tile([0.0, 0.5, 0.0], (11, 1)), atol=1e-12)


def test_the_line_is_extrapolated_for_the_lookahead_then_held():
    predictor = ConstantVelocityPredictor(window=3, lookahead=0.2)
    _observe(predictor, [0.30, 0.31, 0.32])
    times = 0.32 + 0.05 * np.arange(11)
    poses, velocities = predictor.predict(times)
    moving = np.arange(11) <= 4  # nodes 0..4 lie within 0.2 s
    expected = np.stack([obstacle_poses_at(OBSTACLES, min(t, 0.52)) for t in times])
    np.testing.assert_allclose(poses, expected, atol=1e-12)
    np.testing.assert_allclose(velocities[moving, 0], np.tile([0.0, 0.5, 0.0], (5, 1)), atol=1e-12)
    assert np.all(velocities[~moving] == 0.0)
    with pytest.raises(ValueError, match="lookahead"):
        ConstantVelocityPredictor(lookahead=-1.0)


def test_constant_velocity_lags_a_corner_by_its_window():
    predictor = ConstantVelocityPredictor(window=3)
    _observe(predictor, [0.98, 0.99, 1.00, 1.01, 1.02])  # the corner at t = 1 s is inside the window
    velocity = predictor.velocities()[0]
    assert velocity[1] < 0.5 and velocity[0] < 0  # a blend of the two legs, not either one


def test_static_obstacle_has_exactly_zero_velocity():
    predictor = ConstantVelocityPredictor()
    pose = obstacle_poses_at(OBSTACLES, 5.0)  # held after the last waypoint
    for t in (5.0, 5.01, 5.02, 5.03):
        predictor.observe(t, pose)
    poses, velocities = predictor.predict(5.03 + 0.05 * np.arange(21))
    assert np.all(velocities == 0.0) and np.all(poses == pose)  # bitwise: the preparation phase relies on it


def test_single_measurement_and_teleport_give_zero_velocity():
    predictor = ConstantVelocityPredictor(max_speed=5.0)
    predictor.observe(0.0, obstacle_poses_at(OBSTACLES, 0.0))
    assert np.all(predictor.velocities() == 0.0)
    jumped = obstacle_poses_at(OBSTACLES, 0.0)
    jumped[0, :3] += 1.0  # 1 m in 10 ms: a teleport, not a motion
    predictor.observe(0.01, jumped)
    assert np.all(predictor.velocities() == 0.0)
    poses, _ = predictor.predict(np.array([0.01, 0.5]))
    np.testing.assert_array_equal(poses[1], jumped)


@pytest.mark.parametrize("bad", [np.full((1, 12), np.nan), np.zeros((2, 12)), np.zeros(12)])
def test_bad_measurements_raise(bad):
    predictor = ConstantVelocityPredictor()
    predictor.observe(0.0, obstacle_poses_at(OBSTACLES, 0.0))
    with pytest.raises(ValueError):
        predictor.observe(0.01, bad)
    with pytest.raises(ValueError, match="increase"):
        predictor.observe(0.0, obstacle_poses_at(OBSTACLES, 0.0))


def test_static_and_oracle_predictors():
    held = StaticPredictor()
    held.observe(0.3, obstacle_poses_at(OBSTACLES, 0.3))
    poses, velocities = held.predict(np.array([0.3, 0.8]))
    np.testing.assert_array_equal(poses[1], obstacle_poses_at(OBSTACLES, 0.3)) and np.testing.assert_array_equal(velocities, 0.0)
    oracle = OraclePredictor(OBSTACLES)
    poses, velocities = oracle.predict(np.array([1.5]))
    np.testing.assert_allclose(poses[0], obstacle_poses_at(OBSTACLES, 1.5))
    np.testing.assert_allclose(velocities[0, 0], [-0.4, 0.0, 0.2], atol=1e-9)
    with pytest.raises(ValueError, match="predictor"):
        make_predictor("crystal_ball", OBSTACLES)
    with pytest.raises(RuntimeError):
        ConstantVelocityPredictor().predict(np.array([0.0]))
