"""Self-collision: which pairs are candidates, their distances and Jacobians, and a folding UR5 that
collides with itself without the constraint and keeps its margin (between nodes too) with it,
in the Python reference and in the generated C."""

from __future__ import annotations

import dataclasses
import json

import coal
import numpy as np
import pinocchio as pin
import pytest

from csqp.geometry.self_pairs import candidates, self_distance_functions, self_pairs
from csqp.ocp import OCP, OcpOptions
from csqp.robot import capsule_placements, load_robot
from csqp.scenario import load, parse, resolve
from csqp.solver import Status
from csqp.solver.sqp import SQPSolver, SqpOptions
from csqp.symbolic import SymbolicRobot

# the elbow folds the wrist onto the upper arm: from Q_START (clear) to the tool pose of Q_FOLD,
# where the wrist_1 capsule is 6 cm inside the upper arm's
Q_START = [0.0, -1.535, 2.321, -2.638, -0.224, 0.0]
Q_FOLD = [0.0, -1.535, 2.921, -2.638, -0.224, 0.0]
SELF_PAIRS = 6


@pytest.fixture(scope="module")
def ur5():
    scenario = load("ur5_shelf")
    return scenario, load_robot(scenario)


@pytest.fixture(scope="module")
def folding():
    """ur5_shelf reduced to the folding task: one far obstacle, one goal, six self pairs."""
    doc = json.loads(resolve("ur5_shelf").read_text())
    base = parse(doc, "ur5_shelf")
    robot = load_robot(base)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, np.array(Q_FOLD))
    pose = data.oMf[robot.ee_frame_id]
    doc["initial_state"]["q"] = Q_START
    doc["goals"] = [{"name": "fold", "frame": "tool0", "translation": pose.translation.tolist(), "rotation_matrix": pose.rotation.tolist()}]
    doc["simulation"]["goal_schedule"]["sequence"] = ["fold"]
    doc["open_loop"].update(start_goal="fold", target_goal="fold")
    doc["obstacles"] = [{"name": "far", "type": "sphere", "center": [-0.8, -0.8, 0.2], "radius": 0.05}]
    doc["collision_pairs"] = {"pairs": [["wrist_3_link_cap", "far"]], "default_K": 1}
    doc["variants"] = {"static": {}}
    doc["self_collision"] = {"pairs": SELF_PAIRS, "eps": 0.01}
    scenario = parse(doc, "folding_ur5")
    return scenario, load_robot(scenario)


def _coal_distance(robot, q, a: int, b: int) -> float:
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    placements = capsule_placements(robot, data)
    shapes = [robot.capsules[k].spec.shape.to_coal() for k in (a, b)]
    tfs = [coal.Transform3s(placements[k].rotation, placements[k].translation) for k in (a, b)]
    return coal.distance(shapes[0], tfs[0], shapes[1], tfs[1], coal.DistanceRequest(), coal.DistanceResult())


def test_candidates_leave_out_adjacent_rigid_and_srdf_disabled_pairs(ur5):
    scenario, robot = ur5
    names = [c.name for c in robot.capsules]
    ranked = candidates(robot, scenario)
    pairs = {frozenset((names[a], names[b])) for a, b, _ in ranked}
    assert frozenset(("upper_arm_link_cap", "forearm_link_cap")) not in pairs  # adjacent joints
    assert frozenset(("wrist_3_link_cap", "ee_link_cap")) not in pairs  # one joint
    assert frozenset(("wrist_1_link_cap", "wrist_3_link_cap")) not in pairs  # the SRDF disables it
    assert frozenset(("ee_link_cap", "forearm_link_cap")) in pairs  # far apart in the chain, not disabled
    distances = [d for _, _, d in ranked]
    assert distances == sorted(distances) and min(distances) >= scenario.self_collision.eps


def test_self_distances_and_jacobians_match_coal_and_finite_differences(folding):
    scenario, robot = folding
    pairs = self_pairs(robot, scenario)
    value, with_jacobian = self_distance_functions(SymbolicRobot(robot), pairs)
    rng = np.random.default_rng(2)
    for _ in range(10):
        q = robot.position_lower / 3 + rng.random(robot.nq) * (robot.position_upper - robot.position_lower) / 3
        d, D = (np.array(v) for v in with_jacobian(q))
        for k, pair in enumerate(pairs):
            assert d[k, 0] == pytest.approx(_coal_distance(robot, q, pair.capsule_a, pair.capsule_b), abs=1e-9)
        h = 1e-6
        fd = np.column_stack([(np.array(value(q + h * e)) - np.array(value(q - h * e))).ravel() / (2 * h) for e in np.eye(robot.nq)])
        assert np.abs(fd - D).max() < 1e-7


@pytest.mark.parametrize("form", ["nodes", "swept"])
def test_self_rows_jacobian_matches_finite_differences(folding, form):
    scenario, robot = folding
    rows = OCP(scenario, robot, OcpOptions(safety=form)).constraint.self_rows
    rng = np.random.default_rng(4)
    for _ in range(4):
        x = np.concatenate([robot.position_lower / 3 + rng.random(6) * (robot.position_upper - robot.position_lower) / 3, rng.normal(size=6)])
        g, G = (np.array(v) for v in rows.value_and_jacobian(x, None, None))
        assert g.shape == (rows.size(1), 1)
        h = 1e-6
        fd = np.column_stack([(np.array(rows.value(x + h * e, None, None)) - np.array(rows.value(x - h * e, None, None))).ravel() / (2 * h)
                              for e in np.eye(12)])  # fmt: skip
        assert np.abs(fd - G).max() < 1e-7


def test_the_self_rows_can_take_their_own_safety_form(folding):
    """self_collision.safety: node rows for the arm itself (1 per pair) beside swept obstacle rows;
    a form that does not exist is the loader's error, naming the field."""
    from csqp.scenario import ScenarioError

    scenario, robot = folding
    swept = OCP(scenario, robot, OcpOptions(safety="swept"))
    mixed = OCP(dataclasses.replace(scenario, self_collision=dataclasses.replace(scenario.self_collision, safety="nodes")), robot,
                OcpOptions(safety="swept"))  # fmt: skip
    assert swept.constraint.self_rows.size(1) == 16 * SELF_PAIRS and mixed.constraint.self_rows.size(1) == SELF_PAIRS
    assert mixed.n_obstacle_rows == swept.n_obstacle_rows  # the obstacle rows keep the OCP's form
    base = json.loads(resolve("ur5_shelf").read_text())
    base["self_collision"] = {"pairs": 2, "safety": "between"}
    with pytest.raises(ScenarioError, match="self_collision.safety"):
        parse(base, "bad_self_safety")


def _min_self_distance(robot, scenario, xs: np.ndarray, dt: float, per_interval: int) -> float:
    """Smallest coal distance of the constrained self pairs along the planned path, sampled
    `per_interval` times per interval on the integrator's own path q(t) = q_k - (t_k - t) v_k."""
    pairs = self_pairs(robot, scenario)
    best = np.inf
    for k in range(1, len(xs)):
        q, v = xs[k, : robot.nq], xs[k, robot.nq :]
        for tau in np.linspace(0.0, dt, per_interval, endpoint=per_interval == 1):
            for pair in pairs:
                best = min(best, _coal_distance(robot, q - tau * v, pair.capsule_a, pair.capsule_b))
    return best


def _solve(ocp: OCP, tolerance: float):
    solver = SQPSolver(ocp, SqpOptions(tolerance=tolerance, compiled=True))
    x0 = np.concatenate([ocp.scenario.q0, np.zeros(ocp.nq)])
    return solver.solve(x0, ocp.params("fold"), None, max_iter=100)


@pytest.fixture(scope="module")
def swept_ocp(folding):
    scenario, robot = folding
    return OCP(scenario, robot, OcpOptions(safety="swept"))


def test_the_fold_collides_without_self_rows_and_keeps_its_margin_with_them(folding, swept_ocp):
    scenario, robot = folding
    eps = scenario.self_collision.eps
    free = _solve(OCP(scenario, robot, OcpOptions(safety="nodes", self_pairs=0)), 1e-6)
    assert free.status == Status.CONVERGED
    assert _min_self_distance(robot, scenario, free.xs, scenario.ocp.dt, 1) < -0.03  # into itself at the nodes
    nodes = _solve(OCP(scenario, robot, OcpOptions(safety="nodes")), 1e-6)
    assert nodes.status == Status.CONVERGED
    assert _min_self_distance(robot, scenario, nodes.xs, scenario.ocp.dt, 1) >= eps - 1e-6
    swept = _solve(swept_ocp, 1e-4)  # the closed loop's tolerance
    assert swept.status == Status.CONVERGED
    assert _min_self_distance(robot, scenario, swept.xs, scenario.ocp.dt, 50) >= eps - 1e-6  # between nodes too


def test_generated_c_with_self_rows_matches_the_reference(swept_ocp, build_cache):
    from csqp.native import native_solver

    native = native_solver(swept_ocp, tolerance=1e-4, cache_dir=build_cache, progress=None)
    ours, theirs = native.solve(np.concatenate([swept_ocp.scenario.q0, np.zeros(6)]), swept_ocp.params("fold")), _solve(swept_ocp, 1e-4)
    assert ours.status == theirs.status == Status.CONVERGED
    assert ours.iterations == theirs.iterations
    assert ours.cost == pytest.approx(theirs.cost, rel=1e-6)
    assert np.abs(ours.xs - theirs.xs).max() < 1e-4


def test_the_simulator_measures_every_candidate_pair(folding):
    from csqp.sim import Simulator

    scenario, robot = folding
    sim = Simulator(robot, scenario)
    sim.reset(np.array(Q_FOLD), np.zeros(6))
    measured = sim.true_self_distances()
    assert len(measured) == len(candidates(robot, scenario)) == len(sim.self_pairs)
    for (a, b), d in zip(sim.self_pairs, measured):
        assert d == pytest.approx(_coal_distance(robot, np.array(Q_FOLD), a, b), abs=1e-9)
    assert measured.min() < -0.03
