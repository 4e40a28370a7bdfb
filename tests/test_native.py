"""csqp.native: the generated C solver behind the Solver interface agrees with the Python reference.

Tolerances: both solvers stop at KKT <= 1e-6 and reach the same iterations, cost and active set.
Primal agreement is limited by conditioning, not by the method: the Gauss-Newton Hessian's
smallest eigenvalue in u is the control regularisation (0.001 * dt = 5e-5), so a stationarity
residual of 1e-8 leaves torques free at the 1e-4 level (observed: 1.5e-4 Nm, 1.3e-5 in x, cost 1e-11,
unchanged when both are tightened to 1e-8, where their iterations match step for step)."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from csqp.constraints import DEFAULT_SAFETY
from csqp.native import NativeError, NativeLibrary, NativeSolver
from csqp.ocp import OCP, OcpOptions
from csqp.solver import Status, WarmStart
from csqp.solver.sqp import SQPSolver, SqpOptions
from native_harness import NAME, built_copy

X_TOL, U_TOL = 5e-5, 5e-4


@pytest.fixture(scope="session")
def ocp(scenario, robot) -> OCP:
    """The OCP of the committed generated/panda_sphere_k5: the default safety form."""
    return OCP(scenario, robot, OcpOptions(K=5, safety=DEFAULT_SAFETY))


@pytest.fixture(scope="session")
def library(tmp_path_factory) -> NativeLibrary:
    directory = built_copy(tmp_path_factory.mktemp("native"))
    return NativeLibrary(directory / f"lib{NAME}.so", NAME)


@pytest.fixture(scope="session")
def native(library, ocp) -> NativeSolver:
    return NativeSolver(library, ocp, max_iter=200)


@pytest.fixture(scope="session")
def reference(ocp) -> SQPSolver:
    return SQPSolver(ocp, SqpOptions(max_iter=200))


@pytest.fixture(scope="session")
def x0(scenario) -> np.ndarray:
    return np.concatenate([scenario.goal("A").q_ik, np.zeros(7)])


def _rows(ocp: OCP, params, xs) -> np.ndarray:
    """Constraint rows of nodes 1..N along xs, one line per node."""
    p = params.matrix(ocp.layout, ocp.N)
    return np.array([np.array(ocp.constraint_values(x, p[t + 1])).ravel() for t, x in enumerate(xs[1:])])


def _active(ocp: OCP, params, result) -> set[tuple[int, int]]:
    """(node, row) with a collision row g <= 1e-6 at nodes 1..N."""
    g = _rows(ocp, params, result.xs)
    return {(int(t) + 1, int(k)) for t, k in np.argwhere(g <= 1e-6)}


def _assert_same(ocp, params, ours, theirs, same_iterations: bool = True):
    assert ours.status == theirs.status == Status.CONVERGED
    assert ours.kkt <= 1e-6
    if same_iterations:
        assert ours.iterations == theirs.iterations
    assert ours.cost == pytest.approx(theirs.cost, rel=1e-8)
    assert np.abs(ours.xs - theirs.xs).max() < X_TOL
    assert np.abs(ours.us - theirs.us).max() < U_TOL
    assert _active(ocp, params, ours) == _active(ocp, params, theirs)


def test_open_loop_parity(native, reference, ocp, x0):
    params = ocp.params("B")
    ours, theirs = native.solve(x0, params), reference.solve(x0, params)
    _assert_same(ocp, params, ours, theirs)
    assert len(_active(ocp, params, ours)) >= 3  # iterations: the reference's (_assert_same), no stored count
    assert ours.max_violation < 1e-6 and not ours.elastic
    assert set(ours.timings) == {"derivatives", "qp", "line_search", "total", "prepare"} and ours.timings["total"] > 0


def test_far_and_near_pairs_parity(native, reference, ocp, x0):
    """The Jacobian gate (far pairs' zero Jacobian rows: guarded blocks in C's lanes, if_else in the
    reference's CasADi) gives the same solutions: with the obstacle far from the arm every pair is
    gated at every running node, and with it on the path the pairs switch between the two."""
    assert ocp.jacobian_gated
    poses = ocp.obstacle_poses_at(0.0)
    for offset, expect_near in ((np.array([0.0, 0.0, 1.5]), False), (np.zeros(3), True)):
        moved = poses.copy()
        moved[:, :3] += offset
        params = ocp.params("B", obstacle_poses=moved)
        ours, theirs = native.solve(x0, params), reference.solve(x0, params)
        _assert_same(ocp, params, ours, theirs, same_iterations=False)
        g = _rows(ocp, params, ours.xs)[:-1]  # the running nodes
        nearest = g[:, : ocp.n_obstacle_rows].reshape(len(g), -1, ocp.K).min(axis=1)
        assert (nearest < ocp.options.jacobian_gate).any() == expect_near


def test_steps_never_enter_a_pair_the_qp_did_not_see(native, reference, ocp, robot, x0):
    """A gated pair's rows enter the QP with zero Jacobians, so the QP step can carry the arm
    into it; the line search refuses such trials (`OCP.far_rows`, C's unseen_row_violated), both
    solvers alike: every iterate keeps the unseen rows satisfied, and the next linearisation
    sees the pair. The problem: the goal is the start with the base joint turned 1.6 rad, and
    obstacle 0 is moved onto the hand's path at node 7 of the first step (taken in full with the
    obstacle out of the way), more than the gate from the arm at rest."""
    model, data = robot.model, robot.model.createData()
    turned = x0[: ocp.nq].copy()
    turned[0] += 1.6
    pin.framesForwardKinematics(model, data, turned)
    goal = data.oMf[robot.ee_frame_id]
    poses = ocp.obstacle_poses_at(0.0)
    poses[0, :3] += [0.0, 0.0, 1.5]
    away = replace(ocp.params("B", obstacle_poses=poses), goal_position=goal.translation.copy(), goal_rotation=goal.rotation.copy())
    full_step = reference.solve(x0, away, max_iter=1).xs
    pin.framesForwardKinematics(model, data, full_step[7, : ocp.nq])
    poses[0, :3] = data.oMf[robot.ee_frame_id].translation
    params = replace(away, obstacle_poses=poses)
    assert ocp.far_rows(_rows(ocp, params, reference.initial_guess(x0).xs).T)[: ocp.n_obstacle_rows, : ocp.N - 1].all()
    assert _rows(ocp, params, full_step)[: ocp.N - 1, : ocp.n_obstacle_rows].min() < -0.05  # the blind step: inside
    # the same first iterate, outside the pair (later ones differ by the QPs' accuracy, 1e-4 - 1e-3);
    # a fresh reference: OSQP warm-starts from its last QP, which other tests' solves leave behind
    fresh = SQPSolver(ocp, SqpOptions(max_iter=200))
    ours, theirs = native.solve(x0, params, max_iter=1), fresh.solve(x0, params, max_iter=1)
    assert np.abs(ours.xs - theirs.xs).max() < 1e-6
    for result in (ours, theirs):
        assert _rows(ocp, params, result.xs)[: ocp.N - 1, : ocp.n_obstacle_rows].min() > 0
    ours, theirs = native.solve(x0, params), reference.solve(x0, params)
    _assert_same(ocp, params, ours, theirs, same_iterations=False)


def test_model_table_states_the_ocp_gate(library, ocp):
    """The C runtime leaves a running node's pair out of the QP (data.rows) by the OCP's gate rule
    (all its rows at or above jacobian_gate, rows ordered (piece, variant, pair)): the generated
    model table must carry the OCP's gate, pair count and obstacle rows."""
    source = (library.path.parent / f"{NAME}.c").read_text()
    gate, pairs, rows = re.search(r"node_rows,\s*([^,]+), (\d+), (\d+),", source).groups()
    assert (float(gate), int(pairs), int(rows)) == (ocp.options.jacobian_gate, ocp.K, ocp.n_obstacle_rows)
    assert ocp.n_obstacle_rows % ocp.K == 0 and ocp.n_obstacle_rows <= ocp.ng


def test_iterates_match_step_by_step(native, ocp, x0):
    """After k iterations both hold the same iterate, up to the QP accuracy propagated: the
    reference's OSQP at 1e-9 (its default 1e-6 leaves 1e-3 in x on some paths after 4 steps)."""
    params = ocp.params("B")
    sharp = SQPSolver(ocp, SqpOptions(max_iter=200, qp_eps=1e-9))
    for k in (1, 5):
        ours, theirs = native.solve(x0, params, max_iter=k), sharp.solve(x0, params, max_iter=k)
        assert ours.status == theirs.status == Status.MAX_ITER and ours.iterations == k
        assert np.isnan(ours.kkt) and np.isnan(theirs.kkt)  # the last step is not re-linearised
        assert ours.cost == pytest.approx(theirs.cost, rel=1e-6)
        assert ours.max_violation == pytest.approx(theirs.max_violation, rel=1e-3, abs=1e-9)
        assert np.abs(ours.xs - theirs.xs).max() < 1e-4


def test_mpc_like_problems(native, reference, ocp, x0, rng):
    """A recorded-style sequence: shifted warm starts, perturbed states, a moved obstacle."""
    params = ocp.params("B")
    previous = native.solve(x0, params)
    poses = ocp.obstacle_poses_at(0.0)
    for step in range(3):
        x = previous.xs[1] + 1e-3 * rng.standard_normal(ocp.nx)
        moved = poses.copy()
        moved[:, :3] += 0.01 * (step + 1) * np.array([0.0, 1.0, 0.0])
        step_params = ocp.params("B", obstacle_poses=moved)
        guess = WarmStart(np.vstack([previous.xs[1:], previous.xs[-1:]]), np.vstack([previous.us[1:], previous.us[-1:]]))
        ours, theirs = native.solve(x, step_params, guess), reference.solve(x, step_params, guess)
        _assert_same(ocp, step_params, ours, theirs, same_iterations=False)
        assert abs(ours.iterations - theirs.iterations) <= 1
        previous = ours


def test_warm_start_with_duals_is_already_converged(native, ocp, x0):
    params = ocp.params("B")
    first = native.solve(x0, params)
    again = native.solve(x0, params, first.warm_start())
    assert again.status == Status.CONVERGED and again.iterations == 0


@pytest.mark.parametrize("max_iter", [1, 10])
def test_prepared_solve_equals_a_plain_one(library, ocp, x0, max_iter):
    """prepare() + solve() gives bit for bit the plain solve's result (two solvers with the same
    history: the QP warm start carries over between solves), with node 0 the only node left to
    evaluate; a changed parameter after prepare() is solved as usual."""
    plain_solver, prepared_solver = (NativeSolver(library, ocp, max_iter=200) for _ in range(2))
    params = ocp.params("B")
    guess = plain_solver.solve(x0, params).warm_start()
    assert np.array_equal(prepared_solver.solve(x0, params).us, guess.us)
    x = guess.xs[1] + 1e-3
    plain = plain_solver.solve(x, params, guess, max_iter=max_iter)
    prepared_solver.prepare(params, guess)
    prepared = prepared_solver.solve(x, params, WarmStart(guess.xs.copy(), guess.us.copy(), guess.duals.copy()), max_iter=max_iter)
    assert prepared.timings["prepare"] > 0 and plain.timings["prepare"] == 0
    for a, b in ((prepared.xs, plain.xs), (prepared.us, plain.us), (prepared.duals, plain.duals)):
        np.testing.assert_array_equal(a, b)
    assert (prepared.iterations, prepared.status, prepared.cost) == (plain.iterations, plain.status, plain.cost)
    prepared_solver.prepare(ocp.params("A"), guess)  # another goal than the solve's: discarded
    again, reference = (solver.solve(x, params, guess, max_iter=max_iter) for solver in (prepared_solver, plain_solver))
    assert again.timings["prepare"] == 0
    np.testing.assert_array_equal(again.us, reference.us)


def test_closed_loop_prepared_ahead_applies_the_same_torques(library, ocp, scenario, robot):
    """MpcController(prepare_ahead=True) runs the preparation between steps; every solve uses it
    (static scene) and the robot gets bit for bit the same torques."""
    from csqp.harness import run_closed_loop
    from csqp.mpc import MpcController

    class Recorder(NativeSolver):
        def solve(self, *args, **kwargs):
            result = super().solve(*args, **kwargs)
            self.prepare_times = getattr(self, "prepare_times", []) + [result.timings["prepare"]]
            return result

    logs, solvers = [], []
    for prepare_ahead in (False, True):
        solver = Recorder(library, ocp, max_iter=200, tolerance=scenario.solver.sqp_termination_tolerance)
        logs.append(run_closed_loop(scenario, robot, MpcController(ocp, solver, 1, prepare_ahead=prepare_ahead), duration=0.3))
        solvers.append(solver)
    np.testing.assert_array_equal(logs[0]["tau"], logs[1]["tau"])
    assert not any(solvers[0].prepare_times) and all(t > 0 for t in solvers[1].prepare_times[1:])  # the initial solve is cold


def test_rti_is_one_iteration(native, ocp, x0):
    params = ocp.params("B")
    result = native.solve(x0, params, max_iter=1)
    assert result.status == Status.MAX_ITER and result.iterations == 1
    assert np.all(np.isfinite(result.xs)) and np.all(np.isfinite(result.us))
    # not re-linearised, yet the reported constraints and cost belong to the returned iterate
    np.testing.assert_allclose(native.constraints(), _rows(ocp, params, result.xs), rtol=0, atol=1e-12)
    assert np.isnan(result.kkt) and result.cost == pytest.approx(native.solve(x0, params, result.warm_start(), max_iter=0).cost, rel=1e-12)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda x, ws: (x * np.nan, ws), "x0 contains NaN"),
        (lambda x, ws: (x[:5], ws), "x0 must have shape"),
        (lambda x, ws: (x, WarmStart(ws.xs[:3], ws.us)), "warm start must have"),
        (lambda x, ws: (x, WarmStart(ws.xs, np.full_like(ws.us, np.inf))), "warm start contains NaN"),
    ],
)
def test_bad_input_is_reported(native, ocp, x0, change, message):
    guess = WarmStart(np.tile(x0, (ocp.N + 1, 1)), np.zeros((ocp.N, ocp.nu)))
    x, warm = change(x0, guess)
    result = native.solve(x, ocp.params("B"), warm)
    assert result.status == Status.BAD_INPUT and message in result.message
    assert np.all(np.isfinite(result.xs)) and np.all(np.isfinite(result.us))


def test_bad_parameters_and_arguments(native, ocp, x0):
    params = ocp.params("B")
    params.eps = math.nan
    assert native.solve(x0, params).status == Status.BAD_INPUT
    with pytest.raises(ValueError, match="time_budget"):
        native.solve(x0, ocp.params("B"), time_budget=0.0)
    with pytest.raises(ValueError, match="max_iter"):
        native.solve(x0, ocp.params("B"), max_iter=-1)


def test_time_budget_stops_the_solve(native, ocp, x0):
    result = native.solve(x0, ocp.params("B"), time_budget=1e-9)
    assert result.status == Status.TIME_BUDGET and result.iterations == 0


def test_library_reports_its_version_and_a_foreign_abi_is_refused(library, monkeypatch):
    version = library.version().decode()
    import csqp.native

    abi = csqp.native.ABI_VERSION
    assert version.startswith("csqp ") and f"ABI {abi}" in version and "panda_sphere_avoidance_v1" in version and "K 5" in version
    monkeypatch.setattr(csqp.native, "ABI_VERSION", 99)
    with pytest.raises(NativeError, match=f"ABI {abi} .* this csqp speaks 99: regenerate"):
        NativeLibrary(library.path, NAME)


def test_library_without_the_api_is_refused(library, tmp_path):
    """A library of another name, or one generated before an API addition, is a clear error."""
    with pytest.raises(NativeError, match="has no other_create.*regenerate"):
        NativeLibrary(library.path, "other")


def test_library_for_another_ocp_is_refused(library, scenario, robot):
    with pytest.raises(NativeError, match="generated for"):
        NativeSolver(library, OCP(scenario, robot, OcpOptions(K=1)))


def test_torque_limited_start_inside_the_margin_converges(scenario, robot, x0):
    """The case OSQP fails in the Python reference (tests/test_sqp.py, xfail): with torque limits
    the margin cannot be regained at node 1 for free; the interior-point QP still converges."""
    import dataclasses

    from csqp.native import native_solver
    from test_pairs import coal_pair_distances

    ocp = OCP(scenario, robot, OcpOptions(K=5, torque_limits=True))
    params = ocp.params("B")
    d0 = coal_pair_distances(robot, scenario, x0[: ocp.nq], params.obstacle_poses, 5).min()
    result = native_solver(ocp, progress=None).solve(x0, dataclasses.replace(params, eps=d0 + 0.01), max_iter=50)
    assert result.status == Status.CONVERGED and result.max_violation < 1e-6
    lower, upper = map(np.asarray, ocp.control_bounds())
    assert np.all(result.us >= lower - 1e-6) and np.all(result.us <= upper + 1e-6)


def test_feedback_gain_is_the_gauss_newton_qp_sensitivity(native, ocp, x0):
    """K of the C API against an independent first-order analysis of the Python transcription's QP
    at the solution (a dense KKT solve): x_0 moves the node-0 gap by A_0 dx and the u_0 gradient by
    S_0 dx = Ju' Jx dx. eps = -1 keeps every collision row inactive, so the active set is empty."""
    import dataclasses

    import casadi as ca

    from csqp.solver.transcription import Transcription

    params = dataclasses.replace(ocp.params("B"), eps=-1.0)
    result = native.solve(x0, params, max_iter=200)
    assert result.status == Status.CONVERGED
    K = native.feedback_gain()
    p = params.vector(ocp.layout)
    P, _, A, *_ = Transcription(ocp).subproblem(result.xs.T, result.us.T, p)
    n, m = Transcription(ocp).layout.n_primal, ocp.N * ocp.nx
    P = ca.DM(P).full()[:n, :n]
    P = P + np.triu(P, 1).T
    A = ca.DM(A).full()[:m, :n]
    kkt = np.block([[P, A.T], [A, np.zeros((m, m))]])
    _, A0, _, _, Jx, Ju, _, _ = ocp.running_node(result.xs[0], result.us[0], p)
    rhs = np.zeros((n + m, ocp.nx))
    rhs[: ocp.nu] = -ca.DM(Ju).full().T @ ca.DM(Jx).full()
    rhs[n : n + ocp.nx] = ca.DM(A0).full()
    expected = np.linalg.solve(kkt, rhs)[: ocp.nu]
    assert np.abs(K - expected).max() <= 1e-8 * np.abs(expected).max()


def test_feedback_gain_before_a_solve_is_an_error(library, ocp):
    with pytest.raises(NativeError, match="no QP solved yet"):
        NativeSolver(library, ocp).feedback_gain()


def _obstacle_at_clearance(ocp, robot, scenario, x0, clearance: float) -> np.ndarray:
    """Obstacle poses with the first pair's obstacle moved above the hand until the measured
    state's minimum distance (coal) is `clearance` (bisection)."""
    import pinocchio as pin

    from test_pairs import coal_pair_distances

    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, x0[: ocp.nq])
    hand = data.oMf[robot.ee_frame_id].translation
    poses = ocp.params("B").obstacle_poses.copy()
    low, high = 0.0, 1.0
    for _ in range(40):
        middle = 0.5 * (low + high)
        poses[ocp.pairs[0].obstacle, :3] = hand + middle * np.array([0.0, 0.0, 1.0])
        d = coal_pair_distances(robot, scenario, x0[: ocp.nq], poses, ocp.K).min()
        low, high = (middle, high) if d < clearance else (low, middle)
    return poses


def test_start_in_collision_is_a_status_with_finite_outputs(native, ocp, robot, scenario, x0):
    """An obstacle jumps onto the hand (deep penetration at the measured state, node 0): whatever
    the budget and with or without the first interval relaxed, the result is a status with finite
    outputs, and a short solve is a usable best effort."""
    poses = _obstacle_at_clearance(ocp, robot, scenario, x0, -0.1)
    params = ocp.params("B", obstacle_poses=poses)
    hurried = native.solve(x0, params, max_iter=10)
    assert hurried.status.usable and np.all(np.isfinite(hurried.xs)) and np.all(np.isfinite(hurried.us))
    for given in (params, ocp.relax_first_interval(x0, params)):
        result = native.solve(x0, given, max_iter=50)
        assert result.status in (Status.CONVERGED, Status.MAX_ITER, Status.INFEASIBLE) and np.all(np.isfinite(result.us))
    assert native.solve(x0, ocp.params("B"), max_iter=200).status == Status.CONVERGED


def test_start_inside_the_margin_is_escaped_with_the_first_interval_relaxed(native, ocp, robot, scenario, x0):
    """The measured state 2 cm inside the margin (a push): swept rows of the first interval cannot
    hold as given (no convergence); with node 1's margin relaxed to the measured state, as the
    controller does, the solve converges and every node from 1 on is outside the margin (coal)."""
    from test_pairs import coal_pair_distances

    poses = _obstacle_at_clearance(ocp, robot, scenario, x0, scenario.ocp.eps - 0.02)
    params = ocp.params("B", obstacle_poses=poses)
    assert native.solve(x0, params, max_iter=50).status != Status.CONVERGED
    relaxed = ocp.relax_first_interval(x0, params)
    eps = relaxed.matrix(ocp.layout, ocp.N)[:, ocp.layout.eps]
    assert eps[1] == pytest.approx(scenario.ocp.eps - 0.02 - 5e-3, abs=1e-6) and np.all(eps[np.arange(ocp.N + 1) != 1] == params.eps)
    clear = ocp.params("B")
    assert ocp.relax_first_interval(x0, clear) is clear  # a clear start is left alone
    result = native.solve(x0, relaxed, max_iter=200)
    assert result.status == Status.CONVERGED
    node_distances = [coal_pair_distances(robot, scenario, x[: ocp.nq], poses, ocp.K).min() for x in result.xs[1:]]
    assert min(node_distances) >= params.eps - 1e-6


def test_per_node_obstacles_parity_and_readback(native, reference, ocp, x0):
    """Obstacles predicted over the horizon (the sphere moving 0.3 m/s towards the arm): the C
    solver holds exactly the per-node parameters given, and solves like the Python reference."""
    times = ocp.dt * np.arange(ocp.N + 1)
    poses = np.repeat(ocp.obstacle_poses_at(0.0)[None], ocp.N + 1, axis=0)
    velocity = np.zeros((ocp.layout.n_obstacles, 3))
    velocity[0] = [0.0, 0.0, 0.3]
    poses[:, :, :3] += times[:, None, None] * velocity[None]
    params = ocp.params("B", obstacle_poses=poses, obstacle_velocities=np.repeat(velocity[None], ocp.N + 1, axis=0))
    ours, theirs = native.solve(x0, params), reference.solve(x0, params)
    np.testing.assert_array_equal(native.node_params(), params.matrix(ocp.layout, ocp.N))
    assert ours.status == theirs.status == Status.CONVERGED
    assert ours.cost == pytest.approx(theirs.cost, rel=1e-8)
    assert np.abs(ours.xs - theirs.xs).max() < X_TOL
    static = native.solve(x0, ocp.params("B"))
    assert abs(static.cost - ours.cost) > 1e-6  # the per-node poses do reach the nodes


def test_per_node_params_reject_bad_shapes(native, ocp, x0):
    params = ocp.params("B", obstacle_poses=np.zeros((ocp.N, ocp.layout.n_obstacles, 12)))
    result = native.solve(x0, params)
    assert result.status == Status.BAD_INPUT and "obstacle_poses" in result.message
    assert np.isfinite(result.us).all()


def test_c_per_node_setters(library, ocp):
    """The C API's per-node and all-node obstacle setters write where they say, and reject a bad
    node, index or value without changing anything."""
    import ctypes

    dll, name, np_ = library._dll, library.name, ocp.layout.size
    P, I, H = ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p
    signatures = {"create": (H, []), "free": (None, [H]), "get_node_params": (I, [H, I, P]),
                  "set_obstacle_pose_node": (I, [H, I, I, P]), "set_obstacle_velocity": (I, [H, I, P])}  # fmt: skip
    for function, (restype, argtypes) in signatures.items():
        getattr(dll, f"{name}_{function}").restype = restype
        getattr(dll, f"{name}_{function}").argtypes = argtypes
    handle = getattr(dll, f"{name}_create")()
    try:
        def node(t):
            out = np.empty(np_)
            assert getattr(dll, f"{name}_get_node_params")(handle, t, out.ctypes.data) == 0
            return out

        before = [node(t) for t in range(ocp.N + 1)]
        pose = np.arange(12.0)
        assert getattr(dll, f"{name}_set_obstacle_pose_node")(handle, 3, 0, pose.ctypes.data) == 0
        np.testing.assert_array_equal(node(3)[ocp.layout.obstacles][:12], pose)
        np.testing.assert_array_equal(node(2), before[2])
        velocity = np.array([0.1, -0.2, 0.3])
        assert getattr(dll, f"{name}_set_obstacle_velocity")(handle, 0, velocity.ctypes.data) == 0
        assert all(np.array_equal(node(t)[ocp.layout.obstacle_velocities][:3], velocity) for t in range(ocp.N + 1))
        snapshot = [node(t) for t in range(ocp.N + 1)]
        bad = np.full(12, np.nan)
        assert getattr(dll, f"{name}_set_obstacle_pose_node")(handle, ocp.N + 1, 0, pose.ctypes.data) == -3
        assert getattr(dll, f"{name}_set_obstacle_pose_node")(handle, 0, ocp.layout.n_obstacles, pose.ctypes.data) == -3
        assert getattr(dll, f"{name}_set_obstacle_pose_node")(handle, 1, 0, bad.ctypes.data) == -2
        assert getattr(dll, f"{name}_get_node_params")(handle, -1, snapshot[0].ctypes.data) == -3
        assert all(np.array_equal(node(t), snapshot[t]) for t in range(ocp.N + 1))
    finally:
        getattr(dll, f"{name}_free")(handle)


def test_swept_rows_parity_with_moving_obstacles(scenario, robot, build_cache, x0):
    """The swept form (four rows per pair and interval) through the generated C and the Python
    reference: same solution with a predicted obstacle, and every row of it holds."""
    from csqp.native import native_solver

    ocp = OCP(scenario, robot, OcpOptions(K=5, safety="swept"))
    native = native_solver(ocp, max_iter=200, cache_dir=build_cache, progress=None)
    reference = SQPSolver(ocp, SqpOptions(max_iter=200))
    velocity = np.zeros((ocp.layout.n_obstacles, 3))
    velocity[0] = [0.0, 0.0, 0.3]
    times = ocp.dt * np.arange(ocp.N + 1)
    poses = np.repeat(ocp.obstacle_poses_at(0.0)[None], ocp.N + 1, axis=0)
    poses[:, :, :3] += times[:, None, None] * velocity[None]
    params = ocp.params("B", obstacle_poses=poses, obstacle_velocities=np.repeat(velocity[None], ocp.N + 1, axis=0))
    ours, theirs = native.solve(x0, params), reference.solve(x0, params)
    assert ours.status == theirs.status == Status.CONVERGED
    assert ours.cost == pytest.approx(theirs.cost, rel=1e-7)
    assert np.abs(ours.xs - theirs.xs).max() < X_TOL and np.abs(ours.us - theirs.us).max() < U_TOL
    matrix = params.matrix(ocp.layout, ocp.N)
    rows = np.array([np.array(ocp.constraint_values(ours.xs[k], matrix[k])).ravel() for k in range(1, ocp.N + 1)])
    assert rows.shape == (ocp.N, 4 * ocp.K) and rows.min() > -1e-6
    assert np.sort(rows.ravel())[3] < 1e-6  # the rows are active, not vacuous


def test_c_embedding_calls_write_and_return_what_they_say(library, ocp, x0):
    """The README's embedding snippet through the C API itself: set_goal / set_x_ref write every
    node's goal and reference, the solve then equals NativeSolver's on the same parameters,
    get_u0 is the plan's first torque, and shift_warm_start moves the plan one node ahead with the
    last node held."""
    import ctypes
    import dataclasses

    dll, name, N, nx, nu = library._dll, library.name, ocp.N, ocp.nx, ocp.nu
    P, I, H = ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p
    signatures = {"create": (H, []), "free": (None, [H]), "set_x0": (I, [H, P]), "set_goal": (I, [H, P]), "set_x_ref": (I, [H, P]),
                  "get_node_params": (I, [H, I, P]), "solve": (I, [H, I, ctypes.c_double]), "get_u0": (I, [H, P]),
                  "get_xs": (I, [H, P]), "get_us": (I, [H, P]), "shift_warm_start": (I, [H])}  # fmt: skip
    c = {}
    for function, (restype, argtypes) in signatures.items():
        c[function] = getattr(dll, f"{name}_{function}")
        c[function].restype, c[function].argtypes = restype, argtypes
    params = ocp.params("A")  # the library's default goal is B
    params = dataclasses.replace(params, x_ref=params.x_ref + 0.01 * np.arange(nx))
    wanted = params.vector(ocp.layout)
    handle = c["create"]()
    try:
        goal, x_ref = np.ascontiguousarray(wanted[ocp.layout.goal]), np.ascontiguousarray(wanted[ocp.layout.x_ref])
        assert c["set_x0"](handle, x0.ctypes.data) == 0 and c["set_goal"](handle, goal.ctypes.data) == 0
        assert c["set_x_ref"](handle, x_ref.ctypes.data) == 0
        for t in range(N + 1):
            node = np.empty(ocp.layout.size)
            assert c["get_node_params"](handle, t, node.ctypes.data) == 0
            np.testing.assert_array_equal(node, wanted)
        assert c["solve"](handle, 200, math.inf) == 0
        xs, us, u0 = np.empty((N + 1, nx)), np.empty((N, nu)), np.empty(nu)
        for getter, array in (("get_xs", xs), ("get_us", us), ("get_u0", u0)):
            assert c[getter](handle, array.ctypes.data) == 0
        np.testing.assert_array_equal(u0, us[0])
        expected = NativeSolver(library, ocp, max_iter=200).solve(x0, params)
        np.testing.assert_allclose(us, expected.us, rtol=0, atol=1e-12)
        np.testing.assert_allclose(xs, expected.xs, rtol=0, atol=1e-12)
        assert c["shift_warm_start"](handle) == 0
        shifted_xs, shifted_us = np.empty_like(xs), np.empty_like(us)
        assert c["get_xs"](handle, shifted_xs.ctypes.data) == 0 and c["get_us"](handle, shifted_us.ctypes.data) == 0
        np.testing.assert_array_equal(shifted_xs, np.vstack([xs[1:], xs[-1:]]))
        np.testing.assert_array_equal(shifted_us, np.vstack([us[1:], us[-1:]]))
        assert c["get_u0"](handle, u0.ctypes.data) == 0
        np.testing.assert_array_equal(u0, us[1])
    finally:
        c["free"](handle)


def test_a_far_rows_warm_start_multiplier_does_not_hold_up_convergence(native, reference, ocp, x0):
    """The KKT test runs over the rows the QP sees: a far row's Jacobian is zeroed, so its
    multiplier has no stationarity term, and a multiplier left there by a warm start is not the
    QP's. A converged plan with such a multiplier added (1, against g ~ 1 m) is still converged at
    its first test, in both solvers; over every row its complementarity would be ~1."""
    poses = ocp.obstacle_poses_at(0.0)
    poses[:, :3] += [0.0, 0.0, 1.5]  # every pair far from the arm at every running node
    params = ocp.params("B", obstacle_poses=poses)
    for solver in (native, reference):
        converged = solver.solve(x0, params)
        assert converged.status == Status.CONVERGED
        assert ocp.far_rows(_rows(ocp, params, converged.xs).T)[: ocp.n_obstacle_rows, : ocp.N - 1].all()
        duals = converged.duals.copy()
        duals[ocp.N * ocp.nx + 3 * ocp.constraint_values.numel_out(0) + 2] = 1.0  # node 4, pair 2
        again = solver.solve(x0, params, warm_start=WarmStart(converged.xs, converged.us, duals))
        assert again.status == Status.CONVERGED and again.iterations == 0
        assert again.kkt == pytest.approx(converged.kkt, abs=1e-9)
