"""The reference SQP on the scenario's open-loop problem, checked with coal, pinocchio and an independent NLP solver."""

import dataclasses

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from csqp.ocp import OCP, OcpOptions
from csqp.solver import Status
from csqp.solver.sqp import SQPSolver, SqpOptions
from test_pairs import coal_pair_distances

K = 5


@pytest.fixture(scope="module")
def ocp(scenario, robot) -> OCP:
    return OCP(scenario, robot, OcpOptions(K=K))


@pytest.fixture(scope="module")
def x0(scenario) -> np.ndarray:
    return np.concatenate([scenario.goal("A").q_ik, np.zeros(7)])


@pytest.fixture(scope="module")
def solution(ocp, x0):
    return SQPSolver(ocp, SqpOptions(max_iter=200)).solve(x0, ocp.params("B"))


def _node_distances(robot, scenario, ocp, xs) -> np.ndarray:
    poses = ocp.params("B").obstacle_poses
    return np.array([coal_pair_distances(robot, scenario, x[: ocp.nq], poses, K) for x in xs])


def test_open_loop_converges(solution):
    assert solution.status == Status.CONVERGED
    assert solution.kkt <= 1e-6
    assert not solution.elastic and solution.max_slack == 0.0


def test_open_loop_is_collision_free_and_the_constraint_is_active(robot, scenario, ocp, solution):
    eps = scenario.ocp.eps
    d = _node_distances(robot, scenario, ocp, solution.xs).min(axis=1)
    assert d.min() >= eps - 1e-6
    assert np.abs(d[1:] - eps).min() <= 1e-6  # rides on the margin over the sphere


def test_open_loop_terminal_error(robot, scenario, solution):
    """An upper bound only (the optimum trades the goal against the margin over the sphere: about
    1-2 cm at the horizon's end); a better solver passes, the cost's optimality is the NLP test's."""
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, solution.xs[-1, : robot.nq])
    error = np.linalg.norm(data.oMf[robot.ee_frame_id].translation - scenario.goal("B").translation)
    assert error <= 0.025


def test_independent_nlp_solver_reaches_the_same_cost(ocp, x0, solution):
    """CasADi's sqpmethod (qrqp QPs, Gauss-Newton Hessian, its own line search) on an NLP built from the node Functions."""
    p = ocp.params("B").vector(ocp.layout)
    r_run, r_term = ocp.cost_residuals
    N, nx, nu = ocp.N, ocp.nx, ocp.nu
    us = [ca.MX.sym(f"u{t}", nu) for t in range(N)]
    xs = [ca.DM(x0)] + [ca.MX.sym(f"x{t}", nx) for t in range(1, N + 1)]
    residuals, constraints, lower, upper = [], [], [], []
    for t in range(N):
        residuals.append(r_run(xs[t], us[t], p))
        constraints += [ocp.step(xs[t], us[t]) - xs[t + 1], ocp.distances(xs[t + 1][: ocp.nq], p[ocp.layout.obstacles]) - p[ocp.layout.eps]]
        lower += [np.zeros(nx), np.zeros(K)]
        upper += [np.zeros(nx), np.full(K, np.inf)]
    residuals.append(r_term(xs[N], p))
    w = ca.vertcat(*[v for t in range(N) for v in (us[t], xs[t + 1])])
    r, g = ca.vertcat(*residuals), ca.vertcat(*constraints)
    J = ca.jacobian(r, w)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
    gauss_newton = ca.Function("gn", [w, ca.MX.sym("p", 0), lam_f, lam_g], [lam_f * (J.T @ J)], ["x", "p", "lam:f", "lam:g"], ["hess:gamma:x:x"])
    options = {
        "hess_lag": gauss_newton, "qpsol": "qrqp", "max_iter": 200, "tol_pr": 1e-9, "tol_du": 1e-9,
        "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
        "print_time": False, "print_iteration": False, "print_header": False, "print_status": False,
    }  # fmt: skip
    nlp = ca.nlpsol("oracle", "sqpmethod", {"x": w, "f": 0.5 * ca.sumsqr(r), "g": g}, options)
    gravity = np.array(ocp.gravity(x0[: ocp.nq])).ravel()
    oracle = nlp(x0=np.tile(np.concatenate([gravity, x0]), N), lbg=np.concatenate(lower), ubg=np.concatenate(upper))
    assert nlp.stats()["success"]
    assert float(oracle["f"]) == pytest.approx(solution.cost, rel=1e-6)
    states = np.array(oracle["x"]).reshape(N, nu + nx)[:, nu:]
    assert np.abs(states - solution.xs[1:]).max() < 1e-4


def test_start_inside_the_margin_returns_an_improving_finite_plan(robot, scenario, ocp, x0):
    """x0 = A at rest with eps 1 cm above its smallest distance: every node of the initial guess violates by 1 cm."""
    params = ocp.params("B")
    d0 = coal_pair_distances(robot, scenario, x0[: ocp.nq], params.obstacle_poses, K).min()
    params = dataclasses.replace(params, eps=d0 + 0.01)
    solver = SQPSolver(ocp, SqpOptions(max_iter=200))
    result = solver.solve(x0, params)
    assert isinstance(result.status, Status) and result.status.usable
    assert np.all(np.isfinite(result.xs)) and np.all(np.isfinite(result.us))
    assert isinstance(result.elastic, bool) and np.isfinite(result.max_slack) and result.max_slack >= 0.0
    assert result.elastic or result.max_slack == 0.0
    d = _node_distances(robot, scenario, ocp, result.xs[1:]).min(axis=1)
    assert (params.eps - d).max() < 0.01 * 1e-3  # violation goes from 1 cm to (almost) nothing
    assert result.max_violation < 1e-5


@pytest.mark.xfail(strict=True, reason="OSQP does not solve the torque-limited QP within the 4000 ADMM iterations set here (qrqp solves it): QP_FAILED")
def test_start_inside_the_margin_with_torque_limits(robot, scenario, x0):
    """With torque limits the margin cannot be regained at node 1 for free: the solver must still improve."""
    ocp = OCP(scenario, robot, OcpOptions(K=K, torque_limits=True))
    params = ocp.params("B")
    d0 = coal_pair_distances(robot, scenario, x0[: ocp.nq], params.obstacle_poses, K).min()
    result = SQPSolver(ocp, SqpOptions(max_iter=50, qp_max_iter=4000)).solve(x0, dataclasses.replace(params, eps=d0 + 0.01))
    assert np.all(np.isfinite(result.xs)) and np.all(np.isfinite(result.us))
    assert result.status.usable and result.max_violation < 0.01


@pytest.mark.parametrize("bad_x0", [np.full(14, np.nan), np.zeros(13), np.zeros((2, 14))])
def test_bad_x0_is_a_status_with_finite_outputs(ocp, bad_x0):
    result = SQPSolver(ocp).solve(bad_x0, ocp.params("B"))
    assert result.status == Status.BAD_INPUT
    assert result.xs.shape == (ocp.N + 1, ocp.nx) and result.us.shape == (ocp.N, ocp.nu)
    assert np.all(np.isfinite(result.xs)) and np.all(np.isfinite(result.us))
    assert result.message


def test_coal_backend_gives_the_closed_form_solution(scenario, robot, x0, solution):
    ocp = OCP(scenario, robot, OcpOptions(K=K, distance_backend="coal"))
    assert not ocp.symbolic_distances
    result = SQPSolver(ocp, SqpOptions(max_iter=200)).solve(x0, ocp.params("B"))
    assert result.status == Status.CONVERGED and result.iterations == solution.iterations
    assert result.cost == pytest.approx(solution.cost, rel=1e-9)
    assert np.abs(result.xs - solution.xs).max() < 1e-6
    assert np.abs(result.us - solution.us).max() < 1e-6 * max(1.0, np.abs(solution.us).max())
