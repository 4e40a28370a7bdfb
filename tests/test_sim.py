"""The plant: one Euler step, the push, obstacle motion, true distances, input validation."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

from csqp.robot import capsule_placements
from csqp.scenario import Motion
from csqp.motion import motion_center, obstacle_poses_at, pose_vector
from csqp.sim import Simulator


def compensation(robot, q, v):
    """Gravity + Coriolis torque: with it ABA gives zero acceleration (absent external forces)."""
    return pin.rnea(robot.model, robot.model.createData(), q, v, np.zeros(robot.nv))


def test_one_step_matches_semi_implicit_euler(robot, scenario):
    sim = Simulator(robot, scenario)
    q = scenario.q0 + np.array([0.1, -0.2, 0.3, 0.1, -0.1, 0.2, 0.05])
    v = np.array([0.3, -0.1, 0.2, 0.0, 0.5, -0.4, 0.1])
    tau = np.array([1.0, 20.0, -3.0, 5.0, 0.5, -0.2, 0.1])
    sim.reset(q, v)
    sim.step(tau)
    a = pin.aba(robot.model, robot.model.createData(), q, v, tau)
    v1 = v + sim.dt * a
    np.testing.assert_allclose(sim.v, v1, atol=1e-12)
    np.testing.assert_allclose(sim.q, q + sim.dt * v1, atol=1e-12)
    assert sim.t == pytest.approx(scenario.simulation.sim_dt)


def _run_compensated(robot, scenario, variant, t_end):
    """Run under gravity+Coriolis compensation; return (q_k, v_k) at every step and the push flags."""
    sim = Simulator(robot, scenario, variant)
    states, active = [], []
    while sim.t < t_end - 1e-9:
        q, v = sim.q, sim.v
        states.append((q, v))
        active.append(sim.external_wrench_active())
        sim.step(compensation(robot, q, v))
    states.append((sim.q, sim.v))
    return states, np.array(active)


def test_push_momentum_matches_jacobian_impulse(robot, scenario):
    force = scenario.variants["ee_push"].external_force
    t_end = force.t_start + force.duration + 0.01
    pushed, active = _run_compensated(robot, scenario, "ee_push", t_end)
    still, _ = _run_compensated(robot, scenario, "static", t_end)
    dt = scenario.simulation.sim_dt

    # the twin run without the push stays at rest; the push acts on exactly 100 steps from 4.15 s
    np.testing.assert_allclose(still[-1][1], 0.0, atol=1e-9)
    steps = np.flatnonzero(active)
    assert steps.size == round(force.duration / dt)
    assert steps[0] * dt == pytest.approx(force.t_start)

    model, data = robot.model, robot.model.createData()
    frame = robot.frame_id(force.frame)
    momentum, impulse = np.zeros(robot.nv), np.zeros(robot.nv)
    for k in steps:
        q, v = pushed[k]
        J = pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)[:3]
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        momentum += M @ (pushed[k + 1][1] - v)
        impulse += J.T @ force.force_world * dt
    # with exact compensation each step gives M(q_k) dv_k = J_k^T F dt, so the sums agree tightly
    np.testing.assert_allclose(momentum, impulse, atol=1e-8 * np.abs(impulse).max())

    # and the overall velocity change matches the impulse through the start configuration
    q_start = pushed[steps[0]][0]
    J0 = pin.computeFrameJacobian(model, data, q_start, frame, pin.LOCAL_WORLD_ALIGNED)[:3]
    M0 = pin.crba(model, data, q_start)
    M0 = np.triu(M0) + np.triu(M0, 1).T
    dv = pushed[steps[-1] + 1][1] - pushed[steps[0]][1]
    predicted = np.linalg.solve(M0, J0.T @ force.force_world * force.duration)
    np.testing.assert_allclose(dv, predicted, atol=0.05 * np.abs(predicted).max())
    # a downward push lowers the hand
    assert (J0 @ dv)[2] < 0


def test_motion_functions():
    c0 = np.array([0.5, 0.0, 0.045])
    assert np.array_equal(motion_center(Motion(), c0, 3.0), c0)
    sinus = Motion(type="sinusoid", axis=np.array([2.0, 0.0, 0.0]), amplitude=0.1, period=4.0, phase=0.0)
    np.testing.assert_allclose(motion_center(sinus, c0, 1.0), c0 + [0.1, 0, 0])
    np.testing.assert_allclose(motion_center(sinus, c0, 3.0), c0 - [0.1, 0, 0])
    shifted = Motion(type="sinusoid", axis=np.array([0.0, 0.0, 1.0]), amplitude=0.2, period=4.0, phase=np.pi / 2)
    np.testing.assert_allclose(motion_center(shifted, c0, 0.0), c0 + [0, 0, 0.2])
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 2.0, 0.0]])
    path = Motion(type="waypoints", times=np.array([1.0, 2.0, 4.0]), points=points)
    np.testing.assert_allclose(motion_center(path, c0, 0.0), points[0])  # held before the first
    np.testing.assert_allclose(motion_center(path, c0, 1.5), [0.5, 0.0, 0.0])
    np.testing.assert_allclose(motion_center(path, c0, 3.0), [1.0, 1.0, 0.0])
    np.testing.assert_allclose(motion_center(path, c0, 9.0), points[-1])  # held after the last
    R = pin.rpy.rpyToMatrix(0.1, 0.2, 0.3)
    np.testing.assert_array_equal(pose_vector([1, 2, 3], R)[3:].reshape(3, 3, order="F"), R)


def test_simulator_moves_obstacles(robot, scenario):
    sim = Simulator(robot, scenario, "moving_obstacle")
    moving = scenario.with_variant("moving_obstacle").obstacles
    for _ in range(1250):  # a quarter period of 5 s: the sphere is at its +x extreme
        sim.step(compensation(robot, sim.q, sim.v))
    poses = sim.obstacle_poses()
    np.testing.assert_allclose(poses, obstacle_poses_at(moving, 1.25), atol=1e-12)
    np.testing.assert_allclose(poses[0, :3], [0.6, 0.0, 0.045], atol=1e-12)


def _coal_distances_by_hand(robot, scenario, q, t):
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    request, out = coal.DistanceRequest(), np.zeros((len(robot.capsules), len(scenario.obstacles)))
    for i, (capsule, placement) in enumerate(zip(robot.capsules, capsule_placements(robot, data))):
        for j, pose in enumerate(obstacle_poses_at(scenario.obstacles, t)):
            tf_obstacle = coal.Transform3s(pose[3:].reshape(3, 3, order="F"), pose[:3])
            out[i, j] = coal.distance(
                coal.Capsule(capsule.spec.radius, capsule.spec.length),
                coal.Transform3s(placement.rotation, placement.translation),
                coal.Sphere(scenario.obstacles[j].shape.radius),
                tf_obstacle,
                request,
                coal.DistanceResult(),
            )
    return out


def test_true_distances_match_coal_by_hand(robot, scenario):
    sim = Simulator(robot, scenario)
    for goal in scenario.goals:  # at the goals the fingers are near the sphere
        sim.reset(goal.q_ik, np.zeros(robot.nv))
        np.testing.assert_allclose(sim.true_distances(), _coal_distances_by_hand(robot, scenario, goal.q_ik, 0.0))
    # a configuration with the hand inside the table sphere gives a negative distance
    inside = 0.5 * (scenario.goal("A").q_ik + scenario.goal("B").q_ik)
    sim.reset(inside, np.zeros(robot.nv))
    expected = _coal_distances_by_hand(robot, scenario, inside, 0.0)
    np.testing.assert_allclose(sim.true_distances(), expected)
    assert sim.true_distances()[:3, 0].min() < 0
    # after a step the distances follow the new q
    sim.step(compensation(robot, sim.q, np.ones(robot.nv)))
    np.testing.assert_allclose(sim.true_distances(), _coal_distances_by_hand(robot, scenario, sim.q, sim.t))


@pytest.mark.parametrize(
    "tau",
    [np.full(7, np.nan), np.array([0.0] * 6 + [np.inf]), np.zeros(6), np.zeros((7, 1)), "seven", None],
)
def test_bad_tau_raises(robot, scenario, tau):
    sim = Simulator(robot, scenario)
    with pytest.raises(ValueError, match="tau"):
        sim.step(tau)
    np.testing.assert_array_equal(sim.q, scenario.q0)
    assert sim.t == 0.0


def test_bad_reset_and_variant(robot, scenario):
    sim = Simulator(robot, scenario)
    with pytest.raises(ValueError, match="q"):
        sim.reset(np.zeros(6))
    with pytest.raises(ValueError, match="v"):
        sim.reset(scenario.q0, np.full(7, np.nan))
    with pytest.raises(KeyError, match="variant"):
        Simulator(robot, scenario, "no_such_variant")


def _fresh_coal_distances(robot, obstacles, q, poses) -> np.ndarray:
    """Every capsule-obstacle distance from a new coal request and result per query."""
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    out = np.zeros((len(robot.capsules), len(obstacles)))
    for i, (capsule, placement) in enumerate(zip(robot.capsules, capsule_placements(robot, data))):
        for j, (obstacle, pose) in enumerate(zip(obstacles, poses)):
            out[i, j] = coal.distance(
                capsule.spec.shape.to_coal(),
                coal.Transform3s(placement.rotation, placement.translation),
                obstacle.shape.to_coal(),
                coal.Transform3s(pose[3:].reshape(3, 3, order="F"), pose[:3]),
                coal.DistanceRequest(),
                coal.DistanceResult(),
            )
    return out


def test_gjk_pair_distances_are_fresh_at_every_sample(robot, scenario):
    """Regression: coal keeps the minimum over calls in a reused DistanceResult, so one
    penetrating GJK/EPA pair used to leak its distance into every later query."""
    import dataclasses

    from csqp.scenario import Obstacle
    from csqp.shapes import Box, Cylinder, Ellipsoid

    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, scenario.q0)
    hand = data.oMi[robot.capsules[-1].joint_id] * robot.capsules[-1].placement_in_joint
    sweep = Motion(type="sinusoid", axis=np.array([1.0, 0.0, 0.0]), amplitude=0.3, period=0.2)
    obstacles = (
        Obstacle("inside", Box((0.2, 0.2, 0.2)), hand.translation.copy(), np.zeros(3), Motion()),
        Obstacle("far", Box((0.2, 0.1, 0.3)), np.array([1.5, 0.0, 0.5]), np.zeros(3), Motion()),
        Obstacle("moving", Cylinder(0.05, 0.2), hand.translation + [0.0, 0.3, 0.0], np.array([0.3, 0.0, 0.0]), sweep),
        Obstacle("ellipsoid", Ellipsoid((0.1, 0.05, 0.08)), np.array([0.0, 0.7, 0.6]), np.zeros(3), Motion()),
    )
    scene = dataclasses.replace(scenario, obstacles=obstacles)
    sim = Simulator(robot, scene)
    assert sim.true_distances()[-1, 0] < 0  # the hand's capsule is inside the first box
    for k in range(60):
        expected = _fresh_coal_distances(robot, obstacles, sim.q, sim.obstacle_poses())
        np.testing.assert_allclose(sim.true_distances(), expected, atol=1e-9, err_msg=f"sample {k}")
        sim.step(compensation(robot, sim.q, sim.v) + 2.0 * np.sin(0.1 * k))
    assert sim.true_distances()[:, 1].min() > 0.5  # the far box stays far, whatever came before
