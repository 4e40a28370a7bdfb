"""The OCP's node Functions and the assembled QP against finite differences, pinocchio and numpy.

Every reference here is computed outside csqp's symbolic code: pinocchio for dynamics, kinematics
and log6, coal for distances, numpy for the QP, so that a convention slip (weights, dt scaling,
block order, signs of the bounds) fails a test instead of silently changing the optimum.
"""

import dataclasses
import math

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from conftest import random_configurations
from csqp.motion import pose_vector
from csqp.ocp import OCP, OcpOptions
from csqp.solver.transcription import Transcription
from test_pairs import coal_pair_distances

FD_STEP = 1e-6


@pytest.fixture(scope="module")
def ocp(scenario, robot) -> OCP:
    """Every pair linearised: the derivative checks are of the rows, not of the gate (tested apart)."""
    return OCP(scenario, robot, OcpOptions(K=5, jacobian_gate=math.inf))


def _random_point(ocp: OCP, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, u, p) with a goal, reference and obstacle near the workspace so no term is trivially zero."""
    q = random_configurations(ocp.robot, rng, 1)[0]
    x = np.concatenate([q, rng.normal(scale=1.0, size=ocp.nq)])
    u = rng.normal(scale=10.0, size=ocp.nu)
    params = ocp.params("B")
    poses = params.obstacle_poses.copy()
    poses[0, :3] += rng.uniform(-0.1, 0.1, 3)
    params = dataclasses.replace(
        params,
        goal_position=params.goal_position + rng.uniform(-0.2, 0.2, 3),
        goal_rotation=params.goal_rotation @ pin.exp3(rng.normal(scale=0.5, size=3)),
        x_ref=params.x_ref + rng.normal(scale=0.3, size=ocp.nx),
        obstacle_poses=poses,
    )
    return x, u, params.vector(ocp.layout)


def _central_difference(function, point: np.ndarray) -> np.ndarray:
    columns = []
    for e in np.eye(point.size):
        columns.append((np.ravel(function(point + FD_STEP * e)) - np.ravel(function(point - FD_STEP * e))) / (2 * FD_STEP))
    return np.column_stack(columns)


def _close(analytic, numeric, tolerance: float = 1e-6) -> bool:
    analytic = np.array(analytic)
    return float(np.max(np.abs(analytic - numeric) / np.maximum(1.0, np.abs(analytic)), initial=0.0)) < tolerance


@pytest.mark.parametrize("penalty", [None, 10.0])
def test_node_derivatives_match_central_differences(scenario, robot, ocp, penalty):
    ocp = ocp if penalty is None else OCP(scenario, robot, OcpOptions(K=5, penalty_weight=penalty, jacobian_gate=math.inf))
    rng = np.random.default_rng(0)
    run, term = ocp.running_node, ocp.terminal_node
    for _ in range(5):
        x, u, p = _random_point(ocp, rng)
        out = run(x=x, u=u, p=p)
        assert _close(out["A"], _central_difference(lambda z: run(x=z, u=u, p=p)["f"], x))
        assert _close(out["B"], _central_difference(lambda z: run(x=x, u=z, p=p)["f"], u))
        assert _close(out["Jr_x"], _central_difference(lambda z: run(x=z, u=u, p=p)["r"], x))
        assert _close(out["Jr_u"], _central_difference(lambda z: run(x=x, u=z, p=p)["r"], u))
        assert _close(out["Jg_x"], _central_difference(lambda z: run(x=z, u=u, p=p)["g"], x))
        end = term(x=x, p=p)
        assert _close(end["Jr_x"], _central_difference(lambda z: term(x=z, p=p)["r"], x))
        assert _close(end["Jg_x"], _central_difference(lambda z: term(x=z, p=p)["g"], x))


@pytest.mark.parametrize("safety", ["nodes", "swept"])
def test_far_pairs_enter_the_qp_with_zero_jacobian_rows(scenario, robot, safety):
    """The Jacobian gate at running nodes: a pair whose rows all exceed jacobian_gate gets zero
    rows, every other row equals the ungated Jacobian, and the values are the same either way.
    The terminal node keeps every row (they bound a step when every running node's pairs are far)."""
    gate = 0.1
    gated, full = (OCP(scenario, robot, OcpOptions(K=5, safety=safety, jacobian_gate=g)) for g in (gate, math.inf))
    rng = np.random.default_rng(12)
    far_seen = near_seen = 0
    for _ in range(20):
        x, u, p = _random_point(gated, rng)
        out, reference = gated.running_node(x=x, u=u, p=p), full.running_node(x=x, u=u, p=p)
        g, G, G_full = np.array(out["g"]).ravel(), np.array(out["Jg_x"]), np.array(reference["Jg_x"])
        np.testing.assert_array_equal(g, np.array(reference["g"]).ravel())
        # the line search's record of what the QP did not see (OCP.far_rows), g at every node
        unseen = gated.far_rows(np.tile(g[:, None], (1, gated.N)))
        assert not unseen[:, -1].any() and not unseen[gated.n_obstacle_rows :].any()
        for pair in range(gated.K):
            rows = np.arange(pair, gated.n_obstacle_rows, gated.K)
            if g[rows].min() >= gate:
                far_seen += 1
                assert not G[rows].any() and unseen[rows, :-1].all()
            else:
                near_seen += 1
                np.testing.assert_array_equal(G[rows], G_full[rows])
                assert not unseen[rows].any()
        terminal, terminal_full = gated.terminal_node(x=x, p=p), full.terminal_node(x=x, p=p)
        np.testing.assert_array_equal(np.array(terminal["Jg_x"]), np.array(terminal_full["Jg_x"]))
        np.testing.assert_array_equal(np.array(terminal["g"]), np.array(terminal_full["g"]))
    assert far_seen and near_seen


def test_analytic_node_jacobians_equal_ad(ocp):
    """The analytic residual and constraint Jacobians (goal rows Jlog6 J_ee, distances n^T J) are
    CasADi's derivatives of the same expressions, to rounding."""
    rng = np.random.default_rng(4)
    x, u, p = (ca.SX.sym(n, k) for n, k in (("x", ocp.nx), ("u", ocp.nu), ("p", ocp.layout.size)))
    r, g = ocp.cost_residuals[0](x, u, p), ocp.distances(x[: ocp.nq], p[ocp.layout.obstacles])
    by_ad = ca.Function("ad", [x, u, p], [ca.jacobian(r, x), ca.jacobian(r, u), ca.jacobian(g, x)])
    for _ in range(10):
        point = _random_point(ocp, rng)
        out, ad = ocp.running_node(*point), by_ad(*point)
        for ours, theirs in zip((out[4], out[5], out[7]), ad):
            np.testing.assert_allclose(np.array(ours), np.array(theirs), rtol=0, atol=1e-12)


def test_dynamics_is_pinocchio_semi_implicit_euler(robot, ocp):
    rng = np.random.default_rng(1)
    data = robot.model.createData()
    for _ in range(20):
        x, u, p = _random_point(ocp, rng)
        q, v = x[: ocp.nq], x[ocp.nq :]
        v_next = v + ocp.dt * pin.aba(robot.model, data, q, v, u)
        expected = np.concatenate([q + ocp.dt * v_next, v_next])
        assert np.abs(np.array(ocp.running_node(x=x, u=u, p=p)["f"]).ravel() - expected).max() < 1e-10
        assert np.abs(np.array(ocp.step(x, u)).ravel() - expected).max() < 1e-10


def _crocoddyl_cost(ocp: OCP, x: np.ndarray, u: np.ndarray | None, p: np.ndarray) -> float:
    """w * 0.5 * sum diag r^2 per term, running terms times dt: the scenario file's convention."""
    robot, L = ocp.robot, ocp.layout
    terms = ocp.scenario.ocp.terminal if u is None else ocp.scenario.ocp.running
    q = x[: ocp.nq]
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    goal = pin.SE3(p[3:12].reshape(3, 3, order="F"), p[0:3])
    error = pin.log6(goal.inverse() * data.oMf[robot.ee_frame_id]).vector
    diag_x = np.concatenate([terms.state_diag_q, terms.state_diag_v])
    cost = terms.goal_weight * 0.5 * error @ error
    cost += terms.state_weight * 0.5 * np.sum(diag_x * (x - p[L.x_ref]) ** 2)
    if u is None:
        return cost
    gravity = pin.computeGeneralizedGravity(robot.model, data, q)
    cost += terms.control_weight * 0.5 * np.sum(terms.control_diag * (u - gravity) ** 2)
    return ocp.dt * cost


def test_residual_cost_is_the_crocoddyl_cost(ocp):
    rng = np.random.default_rng(2)
    run, term = ocp.cost_residuals
    for _ in range(20):
        x, u, p = _random_point(ocp, rng)
        r_run = np.array(run(x, u, p)).ravel()
        r_term = np.array(term(x, p)).ravel()
        assert 0.5 * r_run @ r_run == pytest.approx(_crocoddyl_cost(ocp, x, u, p), rel=1e-10)
        assert 0.5 * r_term @ r_term == pytest.approx(_crocoddyl_cost(ocp, x, None, p), rel=1e-10)


def test_penalty_mode_adds_the_barrier_residual(scenario, robot):
    """W/2 min(d - eps, 0)^2 per pair (times dt at running nodes), with d from coal; no hard rows."""
    weight, K = 10.0, 5
    hard = OCP(scenario, robot, OcpOptions(K=K))
    soft = OCP(scenario, robot, OcpOptions(K=K, penalty_weight=weight))
    assert soft.ng == 0
    q = scenario.goal("A").q_ik
    x, u = np.concatenate([q, np.zeros(7)]), np.zeros(7)
    params = soft.params("B")
    d = coal_pair_distances(robot, scenario, q, params.obstacle_poses, K)
    p = dataclasses.replace(params, eps=float(np.median(d))).vector(soft.layout)  # some pairs violate, some do not
    violation = np.minimum(d - np.median(d), 0.0)
    assert np.count_nonzero(violation) >= 2
    r_run, r_term = (np.array(f).ravel() for f in (soft.running_node(x, u, p)[3], soft.terminal_node(x, p)[0]))
    r_run_hard, r_term_hard = np.array(hard.running_node(x, u, p)[3]).ravel(), np.array(hard.terminal_node(x, p)[0]).ravel()
    assert np.abs(r_run[: r_run_hard.size] - r_run_hard).max() < 1e-12
    assert np.abs(r_run[r_run_hard.size :] - np.sqrt(weight * soft.dt) * violation).max() < 1e-9
    assert np.abs(r_term[r_term_hard.size :] - np.sqrt(weight) * violation).max() < 1e-9
    assert np.array(soft.running_node(x, u, p)[6]).size == 0


def _hand_built_qp(ocp: OCP, X: np.ndarray, U: np.ndarray, p: np.ndarray):
    """Dense (P upper triangle, q, A, l, u) from the node Functions, in Transcription's documented layout."""
    N, nx, nu, K = ocp.N, ocp.nx, ocp.nu, ocp.ng
    n_primal, n_slack = N * (nx + nu), N * K
    n = n_primal + n_slack

    def u_col(t):
        return t * (nx + nu)

    def x_col(t):  # t = 1..N
        return (t - 1) * (nx + nu) + nu

    H, grad = np.zeros((n, n)), np.zeros(n)
    dyn, dyn_rhs = np.zeros((N * nx, n)), np.zeros(N * nx)
    col, col_lb = np.zeros((n_slack, n)), np.zeros(n_slack)
    for t in range(N):
        f, A, B, r, Jx, Ju, g, Gx = (np.array(v) for v in ocp.running_node(X[:, t], U[:, t], p))
        r = r.ravel()
        cols = list(range(u_col(t), u_col(t) + nu))
        J = Ju
        if t > 0:
            cols = list(range(x_col(t), x_col(t) + nx)) + cols
            J = np.hstack([Jx, Ju])
        H[np.ix_(cols, cols)] += J.T @ J
        grad[cols] += J.T @ r
        rows = slice(t * nx, (t + 1) * nx)
        dyn[rows, u_col(t) : u_col(t) + nu] = -B
        if t > 0:
            dyn[rows, x_col(t) : x_col(t) + nx] = -A
        dyn[rows, x_col(t + 1) : x_col(t + 1) + nx] = np.eye(nx)
        dyn_rhs[rows] = f.ravel() - X[:, t + 1]
    for t in range(1, N + 1):
        if t < N:
            g, Gx = np.array(ocp.running_node(X[:, t], U[:, t], p)[6]).ravel(), np.array(ocp.running_node(X[:, t], U[:, t], p)[7])
        else:
            r, Jx, g, Gx = (np.array(v) for v in ocp.terminal_node(X[:, N], p))
            cols = list(range(x_col(N), x_col(N) + nx))
            H[np.ix_(cols, cols)] += Jx.T @ Jx
            grad[cols] += Jx.T @ r.ravel()
            g = g.ravel()
        rows = slice((t - 1) * K, t * K)
        col[rows, x_col(t) : x_col(t) + nx] = Gx
        col[rows, n_primal + (t - 1) * K : n_primal + t * K] = np.eye(K)
        col_lb[rows] = -g
    slack = np.hstack([np.zeros((n_slack, n_primal)), np.eye(n_slack)])
    A_rows, lower, upper = [dyn, col, slack], [dyn_rhs, col_lb, np.zeros(n_slack)], [dyn_rhs, np.full(n_slack, np.inf), np.zeros(n_slack)]
    if ocp.joint_limits or ocp.torque_limits:
        x_lb, x_ub = ocp.state_bounds()
        u_lb, u_ub = ocp.control_bounds()
        current = np.concatenate([np.concatenate([U[:, t], X[:, t + 1]]) for t in range(N)])
        A_rows.append(np.hstack([np.eye(n_primal), np.zeros((n_primal, n_slack))]))
        lower.append(np.tile(np.concatenate([u_lb, x_lb]), N) - current)
        upper.append(np.tile(np.concatenate([u_ub, x_ub]), N) - current)
    return np.triu(H), grad, np.vstack(A_rows), np.concatenate(lower), np.concatenate(upper)


@pytest.mark.parametrize("limits", [False, True])
def test_assembled_qp_matches_numpy(scenario, robot, limits):
    ocp = OCP(scenario, robot, OcpOptions(K=5, joint_limits=limits, torque_limits=limits))
    transcription = Transcription(ocp)
    rng = np.random.default_rng(4)
    x0 = np.concatenate([scenario.goal("A").q_ik, np.zeros(7)])
    X = x0[:, None] + rng.normal(scale=0.05, size=(ocp.nx, ocp.N + 1))
    U = rng.normal(scale=5.0, size=(ocp.nu, ocp.N))
    p = ocp.params("B").vector(ocp.layout)
    P_dm, q, A_dm, l, u, cost, gaps, g = transcription.subproblem(X, U, p)
    P = transcription.csc("P", np.array(P_dm.nonzeros())).toarray()
    A = transcription.csc("A", np.array(A_dm.nonzeros())).toarray()
    P_ref, q_ref, A_ref, l_ref, u_ref = _hand_built_qp(ocp, X, U, p)
    assert P.shape == P_ref.shape and A.shape == A_ref.shape
    scale = np.abs(P_ref).max()
    assert np.abs(P - P_ref).max() < 1e-10 * scale
    assert np.abs(np.array(q).ravel() - q_ref).max() < 1e-10 * np.abs(q_ref).max()
    assert np.abs(A - A_ref).max() < 1e-10 * np.abs(A_ref).max()
    for value, reference in ((np.array(l).ravel(), l_ref), (np.array(u).ravel(), u_ref)):
        assert np.array_equal(np.isinf(value), np.isinf(reference))
        finite = np.isfinite(reference)
        assert np.abs(value[finite] - reference[finite]).max() < 1e-10
    r_run, r_term = ocp.cost_residuals
    expected_cost = sum(0.5 * np.sum(np.array(r_run(X[:, t], U[:, t], p)) ** 2) for t in range(ocp.N))
    expected_cost += 0.5 * np.sum(np.array(r_term(X[:, -1], p)) ** 2)
    assert float(cost) == pytest.approx(expected_cost, rel=1e-12)


@pytest.mark.parametrize(
    "change",
    [
        {"obstacle_poses": np.zeros((3, 12))},
        {"x_ref": np.zeros(13)},
        {"goal_position": np.zeros(2)},
        {"goal_rotation": np.eye(2)},
        {"eps": float("nan")},
        {"goal_position": np.array([0.0, np.nan, 0.0])},
        {"x_ref": np.full(14, np.inf)},
    ],
)
def test_params_vector_rejects_bad_shapes_and_nan(ocp, change):
    params = dataclasses.replace(ocp.params("B"), **change)
    with pytest.raises(ValueError):
        params.vector(ocp.layout)


def test_params_vector_layout(ocp):
    params = ocp.params("B")
    p = params.vector(ocp.layout)
    assert p.shape == (ocp.layout.size,)
    assert np.array_equal(p[ocp.layout.goal], pose_vector(params.goal_position, params.goal_rotation))
    assert p[ocp.layout.eps] == params.eps
    assert np.array_equal(p[ocp.layout.obstacles], params.obstacle_poses.ravel())
