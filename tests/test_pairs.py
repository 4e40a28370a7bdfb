"""Pair distances composed with the kinematics: closed form vs coal, gradients vs FD and vs the paper's formula.

The reference side uses only pinocchio and coal (never csqp's symbolic kinematics), so a wrong
placement, pair order or parameter layout in `csqp.geometry.pairs` shows up here.
"""

import coal
import numpy as np
import pinocchio as pin
import pytest

from conftest import random_configurations
from csqp.geometry.coal_callback import distance_request
from csqp.geometry.pairs import collision_pairs, pair_distance_jacobians_from_pairs, pair_distances
from csqp.motion import pose_vector
from csqp.robot import capsule_placements
from csqp.shapes import rpy_to_matrix
from csqp.symbolic import SymbolicRobot


def coal_pair_results(robot, scenario, q: np.ndarray, obstacle_poses: np.ndarray, K: int):
    """(capsule index, capsule placement, coal result) per pair, computed with pinocchio FK and coal only."""
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    placements = capsule_placements(robot, data)
    out = []
    for c, o in scenario.collision_pairs(K):
        pose = obstacle_poses[o]
        obstacle = pin.SE3(pose[3:].reshape(3, 3, order="F"), pose[:3])
        result = coal.DistanceResult()
        coal.distance(
            robot.capsules[c].spec.shape.to_coal(), coal.Transform3s(placements[c].rotation, placements[c].translation),
            scenario.obstacles[o].shape.to_coal(), coal.Transform3s(obstacle.rotation, obstacle.translation), distance_request(), result,
        )  # fmt: skip
        out.append((c, placements[c], result))
    return data, out


def coal_pair_distances(robot, scenario, q: np.ndarray, obstacle_poses: np.ndarray, K: int) -> np.ndarray:
    """The K signed distances at q, independent of csqp's distance code."""
    return np.array([r.min_distance for _, _, r in coal_pair_results(robot, scenario, q, obstacle_poses, K)[1]])


def _static_poses(scenario) -> np.ndarray:
    return np.stack([pose_vector(o.center, rpy_to_matrix(o.rpy)) for o in scenario.obstacles])


def _random_poses(scenario, rng) -> np.ndarray:
    """Obstacles moved within 0.3 m of their centres and arbitrarily rotated (spheres, but p still carries R)."""
    poses = []
    for o in scenario.obstacles:
        rotation = pin.exp3(rng.normal(size=3))
        poses.append(pose_vector(o.center + rng.uniform(-0.3, 0.3, 3), rotation))
    return np.stack(poses)


@pytest.mark.parametrize("K, random_obstacles", [(12, False), (48, True)])
def test_closed_form_and_coal_backends_agree_with_coal(robot, scenario, K, random_obstacles):
    rng = np.random.default_rng(K)
    closed = pair_distances(robot, scenario, K, "closed_form")
    via_coal = pair_distances(robot, scenario, K, "coal")
    for q in random_configurations(robot, rng, 40):
        poses = _random_poses(scenario, rng) if random_obstacles else _static_poses(scenario)
        p = poses.ravel()
        reference = coal_pair_distances(robot, scenario, q, poses, K)
        d_closed = np.array(closed(q, p)).ravel()
        d_coal = np.array(via_coal(q, p)).ravel()
        assert d_closed.shape == (K,)
        assert np.abs(d_closed - reference).max() < 1e-9
        assert np.abs(d_coal - reference).max() < 1e-9


def _analytic_jacobian(robot, scenario, K: int):
    """(q, p) -> dd/dq from the closed-form pairs' analytic Jacobian (what the OCP uses)."""
    function = pair_distance_jacobians_from_pairs(SymbolicRobot(robot), collision_pairs(robot, scenario, K, "closed_form"), len(scenario.obstacles))
    return lambda q, p: function(q, p)[1]


def _jacobian(robot, scenario, K: int, backend: str, d=None):
    """dd/dq of `d` (keep it alive: coal Functions hold their callbacks), or the analytic one."""
    if backend == "analytic":
        return _analytic_jacobian(robot, scenario, K)
    return d.factory("d_jacobian", ["q", "p"], ["jac:d:q"])


@pytest.mark.parametrize("backend", ["closed_form", "coal", "analytic"])
def test_distance_gradient_matches_central_differences(robot, scenario, backend):
    K, h = 12, 1e-6
    rng = np.random.default_rng(3)
    d = pair_distances(robot, scenario, K, "coal" if backend == "coal" else "closed_form")
    jac = _jacobian(robot, scenario, K, backend, d)
    p = _static_poses(scenario).ravel()
    for q in random_configurations(robot, rng, 10):
        analytic = np.array(jac(q, p)).reshape(K, robot.nq)
        numeric = np.column_stack(
            [(np.array(d(q + h * e, p)) - np.array(d(q - h * e, p))).ravel() / (2 * h) for e in np.eye(robot.nq)]
        )
        assert np.abs(analytic - numeric).max() < 1e-6


@pytest.mark.parametrize("backend", ["closed_form", "analytic"])
def test_distance_gradient_matches_paper_formula(robot, scenario, backend):
    """dd/dq = n^T (J_wB - J_wA): the static obstacle has J_wB = 0; J_wA is the capsule's joint Jacobian moved to w_A."""
    K = 12
    rng = np.random.default_rng(11)
    poses = _static_poses(scenario)
    d = pair_distances(robot, scenario, K, "closed_form")
    jac = _jacobian(robot, scenario, K, backend, d)
    for q in random_configurations(robot, rng, 20):
        data, results = coal_pair_results(robot, scenario, q, poses, K)
        pin.computeJointJacobians(robot.model, data, q)
        analytic = np.array(jac(q, poses.ravel())).reshape(K, robot.nq)
        for k, (c, _, result) in enumerate(results):
            joint = robot.capsules[c].joint_id
            J = pin.getJointJacobian(robot.model, data, joint, pin.LOCAL_WORLD_ALIGNED)  # at the joint origin
            arm = result.getNearestPoint1() - data.oMi[joint].translation
            J_witness = J[:3] - pin.skew(arm) @ J[3:]  # v(w) = v(o) + omega x (w - o)
            paper = result.normal @ (np.zeros((3, robot.nq)) - J_witness)
            assert np.abs(analytic[k] - paper).max() < 1e-8, k


def test_analytic_jacobian_equals_differentiating_the_closed_form(robot, scenario):
    """Same distances and, at random poses (obstacles moved and rotated, K = 48), the same Jacobian as
    CasADi's derivative of the closed form: the envelope argument holds for every pair type used."""
    K = 48
    rng = np.random.default_rng(5)
    symbolic = SymbolicRobot(robot)
    analytic = pair_distance_jacobians_from_pairs(symbolic, collision_pairs(robot, scenario, K, "closed_form"), len(scenario.obstacles))
    d = pair_distances(robot, scenario, K, "closed_form")
    jac = d.factory("d_jacobian", ["q", "p"], ["jac:d:q"])
    for q in random_configurations(robot, rng, 20):
        p = _random_poses(scenario, rng).ravel()
        value, gradient = (np.array(v) for v in analytic(q, p))
        np.testing.assert_allclose(value, np.array(d(q, p)), rtol=0, atol=1e-14)
        np.testing.assert_allclose(gradient, np.array(jac(q, p)), rtol=0, atol=1e-12)
