"""Collision constraint models: Jacobians by finite differences, and the swept form's guarantee
checked against coal on densely sampled planned intervals (the oracle is independent of the bound)."""

from __future__ import annotations

import casadi as ca
import coal
import numpy as np
import pinocchio as pin
import pytest

from csqp.ocp import OCP, OcpOptions
from csqp.robot import capsule_placements


@pytest.fixture(scope="module")
def swept(scenario, robot) -> OCP:
    return OCP(scenario, robot, OcpOptions(K=5, safety="swept", safety_samples=1))


def _rows(ocp: OCP):
    x, p = ca.SX.sym("x", ocp.nx), ca.SX.sym("p", ocp.layout.size)
    g, G = ocp.constraint.value_and_jacobian(x, p, ocp.distance_source)  # the rows themselves, not the Jacobian gate
    return ca.Function("rows", [x, p], [g, G])


def _random_state(scenario, rng, speed: float) -> np.ndarray:
    q = 0.5 * (scenario.goal("A").q_ik + scenario.goal("B").q_ik) + 0.3 * rng.standard_normal(7)
    return np.concatenate([q, speed * rng.standard_normal(7)])


def _moving_params(ocp: OCP, rng):
    velocities = 0.4 * rng.standard_normal((ocp.layout.n_obstacles, 3))
    return ocp.params("B", obstacle_velocities=velocities)


@pytest.mark.parametrize("form, samples", [("swept", 1), ("swept", 3), ("sampled", 2), ("nodes", 1)])
def test_row_jacobians_match_finite_differences(scenario, robot, rng, form, samples):
    ocp = OCP(scenario, robot, OcpOptions(K=5, safety=form, safety_samples=samples))
    rows = _rows(ocp)
    assert rows.size1_out(0) == samples * 5 * {"swept": 4, "sampled": 1, "nodes": 1}[form]
    for _ in range(3):
        x, p = _random_state(scenario, rng, 1.0), _moving_params(ocp, rng).vector(ocp.layout)
        g, G = (np.array(v) for v in rows(x, p))
        fd = np.zeros_like(G)
        for i in range(ocp.nx):
            step = np.zeros(ocp.nx)
            step[i] = 1e-6
            fd[:, i] = (np.array(rows(x + step, p)[0]) - np.array(rows(x - step, p)[0])).ravel() / 2e-6
        np.testing.assert_allclose(G, fd, atol=1e-6 * max(1.0, np.abs(G).max()))


def _coal_distance(robot, scenario, pair, q, obstacle_pose, request=None) -> float:
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    capsule, obstacle = pair
    placement = capsule_placements(robot, data)[capsule]
    return coal.distance(
        robot.capsules[capsule].spec.shape.to_coal(),
        coal.Transform3s(placement.rotation, placement.translation),
        scenario.obstacles[obstacle].shape.to_coal(),
        coal.Transform3s(obstacle_pose[3:].reshape(3, 3, order="F"), obstacle_pose[:3]),
        coal.DistanceRequest() if request is None else request,
        coal.DistanceResult(),
    )


@pytest.mark.parametrize("samples", [1, 2])
def test_swept_rows_bound_the_whole_interval(scenario, robot, rng, samples):
    """For random fast states and moving obstacles: with eps set so that the tightest row holds with
    equality, the distance stays >= eps at 60 points of the planned interval (q linear in t, the
    obstacle moving at its velocity), measured with coal."""
    ocp = OCP(scenario, robot, OcpOptions(K=5, safety="swept", safety_samples=samples))
    rows = _rows(ocp)
    pairs = scenario.collision_pairs(5)
    checked = 0
    for _ in range(12):
        x, params = _random_state(scenario, rng, 1.5), _moving_params(ocp, rng)
        params.eps = 0.0
        g = np.array(rows(x, params.vector(ocp.layout))[0]).ravel()
        for k, pair in enumerate(pairs):
            slack = g[k :: 5].min()  # rows of this pair over the pieces; eps := slack makes one tight
            if slack <= 0.01:
                continue  # the bound holds while d > 0; near-contact states say nothing
            pose = params.obstacle_poses[pair[1]]
            velocity = params.obstacle_velocities[pair[1]]
            for tau in np.linspace(0.0, ocp.dt, 60):
                moved = pose.copy()
                moved[:3] -= tau * velocity
                d = _coal_distance(robot, scenario, pair, x[:7] - tau * x[7:], moved)
                assert d >= slack - 1e-9, f"pair {pair}: d = {d} < {slack} at tau = {tau}"
            checked += 1
    assert checked >= 20


def test_swept_bound_is_not_vacuous(scenario, robot, rng, swept):
    """The tightening (swept rows minus the plain midpoint samples) is exactly zero at rest with
    still obstacles, and when moving it is positive on each pair's worst row, and a few cm at most
    at 1 rad/s per joint; the two sign rows of an endpoint differ by twice its normal rate."""
    rows, samples = _rows(swept), _rows(OCP(scenario, robot, OcpOptions(K=5, safety="sampled", safety_samples=1)))
    p = swept.params("B").vector(swept.layout)
    x = _random_state(scenario, rng, 1.0)
    rest = np.r_[x[:7], np.zeros(7)]

    def tightening(state):  # (variant, pair)
        plain = np.array(samples(state, p)[0]).ravel()
        return np.tile(plain, 4).reshape(4, 5) - np.array(rows(state, p)[0]).reshape(4, 5)

    np.testing.assert_allclose(tightening(rest), 0.0, atol=1e-12)
    moving = tightening(x)
    assert np.all(moving.max(axis=0) > 1e-4) and moving.max() < 0.05
    # rows (endpoint, sign): +rate and -rate around the same curvature term
    curvature = 0.5 * (moving[0] + moving[1])
    assert np.all(curvature > 0) and np.allclose(0.5 * (moving[2] + moving[3]), curvature)


def test_unknown_form_and_bad_samples(scenario, robot):
    with pytest.raises(ValueError, match="safety form"):
        OCP(scenario, robot, OcpOptions(K=5, safety="everywhere"))
    with pytest.raises(ValueError, match="samples"):
        OCP(scenario, robot, OcpOptions(K=5, safety="swept", safety_samples=0))


def test_isotropic_tightening_jacobian_matches_finite_differences(rng):
    """Obstacles other than spheres and capsules (here a cylinder) get the isotropic bound, one row per endpoint; its written-out
    Jacobian against central differences."""
    from pathlib import Path

    from csqp.robot import load_robot
    from csqp.scenario import load

    scenario = load(Path(__file__).parent / "data" / "coal_failure_scene.json")
    ocp = OCP(scenario, load_robot(scenario), OcpOptions(safety="swept"))
    constraint = ocp.constraint
    assert not constraint.directional and constraint.rows_per_pair == 2 and ocp.ng == 2 * ocp.K
    tightening = constraint._tightening[1]
    for _ in range(3):
        x, p = _random_state(scenario, rng, 1.0), _moving_params(ocp, rng).vector(ocp.layout)
        t, T = (np.array(v) for v in tightening(x, p))
        assert np.all(t > 0)
        fd = np.zeros_like(T)
        for i in range(ocp.nx):
            step = np.zeros(ocp.nx)
            step[i] = 1e-6
            fd[:, i] = (np.array(tightening(x + step, p)[0]) - np.array(tightening(x - step, p)[0])).ravel() / 2e-6
        np.testing.assert_allclose(T, fd, atol=1e-6 * max(1.0, np.abs(T).max()))
