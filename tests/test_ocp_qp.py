"""Stage-wise QP solver (codegen/runtime/ocp_qp.c) against exact and OSQP references.

The solver is compiled into a shared library in a tmp dir and driven through
ctypes (tests/qp_harness/ocp_qp_py.py); memory checks run a small C driver.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from qp_harness import ocp_qp_py as H


@pytest.fixture(scope="module")
def lib(tmp_path_factory) -> ctypes.CDLL:
    return H.load_library(H.compile_library(tmp_path_factory.mktemp("ocpqp")))


@pytest.fixture(scope="module")
def selftest(tmp_path_factory) -> Path:
    return H.compile_selftest(tmp_path_factory.mktemp("ocpqp_selftest"))


def solve(lib: ctypes.CDLL, prob: H.Problem, **kw) -> H.Result:
    return H.Solver.for_problem(lib, prob).solve(prob, **kw)


def assert_kkt(prob: H.Problem, res: H.Result, tol: float = 1e-7) -> None:
    """Optimality of the returned primal-dual point, recomputed in numpy."""
    k = H.kkt_residual(prob, res.sol)
    assert k["stat"] < tol and k["dyn"] < tol and k["viol"] < tol and k["comp"] < tol, k
    assert k["lam_min"] >= 0.0


def assert_matches_osqp(prob: H.Problem, res: H.Result, tol: float = 1e-6) -> dict:
    ref = H.solve_osqp(prob)
    assert ref["status"] == "solved"
    assert abs(res.obj - ref["obj"]) <= tol * max(1.0, abs(ref["obj"]))
    assert np.abs(res.sol["u"] - ref["u"]).max() < tol
    assert np.abs(res.sol["x"] - ref["x"]).max() < tol
    return ref


@pytest.mark.parametrize("N,nx,nu", [(1, 3, 1), (5, 4, 2), (20, 14, 7)])
def test_unconstrained_lqr_is_exact(lib, rng, N, nx, nu):
    prob = H.random_problem(rng, N=N, nx=nx, nu=nu, ng=0)
    res = solve(lib, prob)
    assert res.status == H.SOLVED and res.iter == 1  # one Newton step solves an LQ problem
    u, x, pi = H.unconstrained_solution(prob)
    assert np.abs(res.sol["u"] - u).max() < 1e-8
    assert np.abs(res.sol["x"] - x).max() < 1e-8
    # the dense KKT solve uses the opposite sign for the dynamics multipliers
    assert np.abs(res.sol["pi"] + pi).max() < 1e-8


def test_semidefinite_state_cost_is_exact(lib, rng):
    """Rank-deficient Q (Gauss-Newton) with Q_t = 0 at some nodes."""
    prob = H.random_problem(rng, ng=0)
    prob.Q[3:8] = 0.0
    prob.S[3:8] = 0.0
    res = solve(lib, prob)
    assert res.status == H.SOLVED
    u, x, _ = H.unconstrained_solution(prob)
    assert np.abs(res.sol["u"] - u).max() < 1e-8


@pytest.mark.parametrize("ng,active", [(1, 0.5), (5, 0.3), (12, 0.2)])
def test_active_rows_match_osqp(lib, rng, ng, active):
    prob = H.random_problem(rng, ng=ng, active_fraction=active)
    res = solve(lib, prob)
    assert res.status == H.SOLVED
    assert (res.sol["lam_lg"] > 1e-6).sum() > 0  # the problem really has active rows
    assert_kkt(prob, res)
    # the default complementarity target 1e-8 lets weakly active rows (lam ~ 1e-2) sit up to 1e-6
    # from their bound; asked for 1e-10, the solution is OSQP's to 1e-6
    tight = solve(lib, prob, tol_comp=1e-10)
    assert tight.status == H.SOLVED
    assert_matches_osqp(prob, tight)


def test_upper_rows_and_box_bounds_match_osqp(lib, rng):
    prob = H.random_problem(rng, ng=5, ug=True, box=True)
    res = solve(lib, prob)
    assert res.status == H.SOLVED
    assert res.sol["lam_ubu"].max() > 1e-6 or res.sol["lam_lbu"].max() > 1e-6
    assert res.sol["lam_ubx"].max() > 1e-6
    assert_matches_osqp(prob, res)
    assert_kkt(prob, res)


def test_elastic_mode_matches_osqp(lib, rng):
    prob = H.random_problem(rng, ng=5, ug=True, box=True, elastic=True)
    prob.w = [np.full(c.shape[0], 2.0) for c in prob.C]  # cheap slacks: some become positive
    res = solve(lib, prob)
    assert res.status == H.SOLVED
    ref = assert_matches_osqp(prob, res)
    assert np.abs(res.sol["s"] - ref["s"]).max() < 1e-6
    assert_kkt(prob, res)


def contradictory_rows(rng) -> H.Problem:
    """c'x_5 >= 1 and -c'x_5 >= 0 cannot both hold."""
    prob = H.random_problem(rng, ng=3)
    c = rng.standard_normal(prob.nx)
    prob.C[5] = np.vstack([prob.C[5], c, -c])
    prob.lg[5] = np.concatenate([prob.lg[5], [1.0, 0.0]])
    return prob


def test_infeasible_rows_reported(lib, rng):
    prob = contradictory_rows(rng)
    res = solve(lib, prob)
    assert res.status == H.INFEASIBLE
    assert all(np.isfinite(v).all() for v in res.sol.values())


def test_unreachable_state_bound_reported(lib, rng):
    prob = H.random_problem(rng, ng=2, box=True)
    prob.lbx[1, 3] = 10.0  # x_1 = B u_0 + b_0 with |u_0| bounded cannot get there
    assert H.solve_osqp(prob)["status"] == "primal infeasible"
    res = solve(lib, prob)
    assert res.status == H.INFEASIBLE
    assert all(np.isfinite(v).all() for v in res.sol.values())


def test_lower_above_upper_is_infeasible_without_elastic(lib, rng):
    prob = H.random_problem(rng, ng=2, ug=True)
    prob.ug[4][1] = prob.lg[4][1] - 1.0
    assert solve(lib, prob).status == H.INFEASIBLE


def test_elastic_mode_makes_infeasible_rows_finite(lib, rng):
    prob = contradictory_rows(rng)
    prob.w = [np.full(c.shape[0], 10.0) for c in prob.C]
    res = solve(lib, prob)
    assert res.status == H.SOLVED
    offs = np.cumsum([0] + prob.ng)
    s5 = res.sol["s"][offs[5]:offs[6]]
    assert s5[-2:].sum() == pytest.approx(1.0, abs=1e-7)  # the cheapest repair
    assert (res.sol["s"] >= -1e-9).all()
    assert_matches_osqp(prob, res)
    assert_kkt(prob, res)


@pytest.mark.parametrize("field,index", [("A", (3, 1, 2)), ("Q", (4, 0, 0)), ("q", (2, 1)),
                                         ("b", (0, 0)), ("R", (1, 2, 2))])
def test_nan_data_is_an_input_error(lib, rng, field, index):
    prob = H.random_problem(rng, ng=2)
    getattr(prob, field)[index] = np.nan
    res = solve(lib, prob)
    assert res.status == H.ERR_INPUT


def test_nan_bounds_and_bad_bounds_are_input_errors(lib, rng):
    prob = H.random_problem(rng, ng=2, box=True)
    prob.lg[3][0] = np.nan
    assert solve(lib, prob).status == H.ERR_INPUT
    prob = H.random_problem(rng, ng=2, box=True)
    prob.lbu[2, 1] = prob.ubu[2, 1] + 1.0
    assert solve(lib, prob).status == H.ERR_INPUT
    prob = H.random_problem(rng, ng=2)
    prob.lg[1][0] = np.inf
    assert solve(lib, prob).status == H.ERR_INPUT


def test_invalid_dims_rejected(lib):
    for N, nx, nu, ng in [(0, 2, 1, [0]), (2, 2, 1, [1, 0, 0]), (2, 0, 1, [0, 0, 0])]:
        dims = H.Dims(N, nx, nu, (ctypes.c_int * len(ng))(*ng), 0)
        assert lib.csqp_qp_create(ctypes.byref(dims)) is None
        assert lib.csqp_qp_workspace_size(ctypes.byref(dims)) == 0


def test_infinite_bounds_disable_rows(lib, rng):
    prob = H.random_problem(rng, ng=4)
    free = replace(prob, C=[np.zeros((0, prob.nx))] * (prob.N + 1),
                   lg=[np.zeros(0)] * (prob.N + 1))
    prob.lg = [np.full(lg.shape, -np.inf) for lg in prob.lg]
    res, ref = solve(lib, prob), solve(lib, free)
    assert res.status == H.SOLVED
    assert np.abs(res.sol["u"] - ref.sol["u"]).max() < 1e-9
    assert (res.sol["lam_lg"] == 0.0).all()


def test_warm_start_saves_iterations(lib, rng):
    prob = H.random_problem(rng, ng=5, box=True)
    solver = H.Solver.for_problem(lib, prob)
    first = solver.solve(prob)
    # next SQP iteration: slightly different data, same active set
    nxt = replace(prob, q=prob.q + 1e-3 * rng.standard_normal(prob.q.shape))
    cold = solver.solve(nxt)
    warm = solver.solve(nxt, guess=first.sol)
    assert cold.status == warm.status == H.SOLVED
    assert warm.iter < cold.iter
    assert np.abs(warm.sol["u"] - cold.sol["u"]).max() < 1e-6


@pytest.mark.parametrize("screen", [0.0, 0.7, 1.2])
def test_screened_rows_solve_the_whole_qp(lib, rng, screen):
    """settings.screen: rows satisfied at z = 0 with that margin are left out and checked at the
    solution; violated ones join for another run. The result is the whole QP's (OSQP's), with
    zero multipliers on the rows that stayed out, and active rows left out at first are found.
    (These random QPs are a hard case: their solutions are far from z = 0.)"""
    prob = H.random_problem(rng, ng=12, active_fraction=0.2, box=True)
    full = solve(lib, prob, tol_comp=1e-10)
    res = solve(lib, prob, screen=screen, tol_comp=1e-10)
    assert full.status == res.status == H.SOLVED
    assert_kkt(prob, res)
    assert_matches_osqp(prob, res)
    lg, lam = np.concatenate(prob.lg), full.sol["lam_lg"]
    left_out = lg < -screen
    assert 0 < left_out.sum() < lg.size
    # an active row among those left out needs another run (the third, and a run after a failed
    # one, take every row); rows never used have lam = 0
    assert (res.rounds > 1) == bool((left_out & (lam > 1e-6)).any())
    assert res.rounds <= 4 and (res.rounds > 1 or res.rows < lg.size)
    assert (res.sol["lam_lg"] == 0.0).sum() >= lg.size - res.rows
    assert abs(res.obj - full.obj) <= 1e-8 * max(1.0, abs(full.obj))


def _stalling_warm_qp() -> tuple[H.Problem, dict[str, np.ndarray]]:
    """A hard QP of the swept-row closed loop (static variant, K = 5, the first QP of MPC step 407,
    dumped from the SQP with its warm start): two nearly parallel active rows pass their
    multiplier back and forth, and the complementarity stays at ~2e-6 in a 4-iteration cycle."""
    d = np.load(Path(__file__).parent / "data" / "stalling_warm_qp.npz")
    N, nx, nu, ng = int(d["N"]), int(d["nx"]), int(d["nu"]), d["ng"]
    blocks = lambda flat, n, rows, cols: flat.reshape(n, cols, rows).transpose(0, 2, 1)  # noqa: E731 (column-major)
    ends = np.concatenate([[0], np.cumsum(ng)])
    C = [d["C"][a * nx:b * nx].reshape(nx, b - a).T.copy() for a, b in zip(ends[:-1], ends[1:])]
    lg = [d["lg"][a:b].copy() for a, b in zip(ends[:-1], ends[1:])]
    live = np.flatnonzero(np.abs(np.vstack(C)).sum(axis=1) > 0)  # the gate's zero rows are not listed
    prob = H.Problem(blocks(d["A"], N, nx, nx), blocks(d["B"], N, nx, nu), d["b"].reshape(N, nx), blocks(d["Q"], N + 1, nx, nx),
                     blocks(d["S"], N, nu, nx), blocks(d["R"], N, nu, nu), d["q"].reshape(N + 1, nx), d["r"].reshape(N, nu),
                     C=C, lg=lg, rows=live)  # fmt: skip
    return prob, {"pi": d["pi"], "lam_lg": d["lam_lg"]}


def test_a_stalled_warm_start_stops_early_and_the_qp_is_still_solved(lib):
    """settings.stall_iter: the screened warm run above spends all its 50 iterations without it
    (then every row from the guess solves it); with it the stalled run stops after a few and the
    result is the same solution."""
    prob, guess = _stalling_warm_qp()
    solver = H.Solver.for_problem(lib, prob)
    sqp_settings = {"warm_thr": 1e-5, "screen": 0.05, "objective": 0}  # what the SQP's warm start uses
    slow = solver.solve(prob, guess=guess, stall_iter=0, **sqp_settings)
    fast = solver.solve(prob, guess=guess, stall_iter=6, **sqp_settings)
    assert slow.status == fast.status == H.SOLVED
    assert slow.iter >= 50 and fast.iter <= 25
    assert_kkt(prob, fast, tol=1e-6)
    assert np.abs(fast.sol["u"] - slow.sol["u"]).max() < 1e-6


def test_the_stall_exit_leaves_converging_runs_alone(lib, rng):
    for _ in range(6):
        prob = H.random_problem(rng, ng=8, active_fraction=0.4, box=True)
        solver = H.Solver.for_problem(lib, prob)
        plain, guarded = solver.solve(prob), solver.solve(prob, stall_iter=6)
        assert plain.status == guarded.status == H.SOLVED and plain.iter == guarded.iter
        nxt = replace(prob, q=prob.q + 1e-2 * rng.standard_normal(prob.q.shape))
        warm = [solver.solve(nxt, guess=plain.sol, warm_thr=1e-5, stall_iter=k) for k in (0, 6)]
        assert warm[0].status == warm[1].status == H.SOLVED and warm[0].iter == warm[1].iter
        np.testing.assert_array_equal(warm[0].sol["u"], warm[1].sol["u"])


@pytest.mark.parametrize("screen", [np.inf, 0.7])
def test_listed_rows_solve_the_qp_with_the_zero_rows_left_out(lib, rng, screen):
    """data.rows: the rows not listed are zero rows of C with lg <= 0 (a gated far pair). The QP
    over the listed rows is the whole QP: same solution as with every row, zero multipliers on
    the rest, and their lg is not read (NaN there changes nothing)."""
    prob = H.random_problem(rng, ng=12, active_fraction=0.2, box=True)
    splits = np.cumsum(prob.ng)[:-1]
    dead = rng.random(sum(prob.ng)) < 0.6
    C = np.concatenate(prob.C)
    C[dead] = 0.0
    lg = np.concatenate(prob.lg)
    lg[dead] = -0.2 - rng.random(dead.sum())
    prob = replace(prob, C=np.split(C, splits), lg=np.split(lg, splits))
    full = solve(lib, prob, screen=screen, tol_comp=1e-10)
    listed = replace(prob, rows=np.flatnonzero(~dead))
    for variant in (listed, replace(listed, lg=np.split(np.where(dead, np.nan, lg), splits))):
        res = solve(lib, variant, screen=screen, tol_comp=1e-10)
        assert full.status == res.status == H.SOLVED
        assert_kkt(prob, res)
        assert np.all(res.sol["lam_lg"][dead] == 0.0)
        assert res.rows <= (~dead).sum()
        for key in ("u", "x"):
            assert np.abs(res.sol[key] - full.sol[key]).max() < 1e-7


def test_a_bad_row_list_is_an_input_error(lib, rng):
    prob = H.random_problem(rng, ng=4, box=True)
    ngt = 4 * prob.N
    for rows in ([3, 2], [1, 1], [-1, 0], [0, ngt], list(range(ngt + 1))):
        assert solve(lib, replace(prob, rows=np.array(rows))).status == H.ERR_INPUT
    elastic = H.random_problem(rng, ng=4, elastic=True)
    assert solve(lib, replace(elastic, rows=np.arange(4 * elastic.N))).status == H.ERR_INPUT
    assert solve(lib, replace(prob, rows=np.arange(ngt))).status == H.SOLVED
    # a failed list leaves the workspace usable: the next solve without a list uses every row
    solver, whole = H.Solver.for_problem(lib, prob), solve(lib, prob)
    assert solver.solve(replace(prob, rows=np.array([0, 2, 1]))).status == H.ERR_INPUT
    again = solver.solve(prob)
    assert again.status == H.SOLVED and again.rows == whole.rows
    assert np.array_equal(again.sol["u"], whole.sol["u"])


def test_screening_is_off_with_upper_rows_or_slacks(lib, rng):
    for prob in (H.random_problem(rng, ng=5, ug=True), H.random_problem(rng, ng=5, elastic=True)):
        res = solve(lib, prob, screen=0.0)
        assert res.status == H.SOLVED and res.rows == 5 * prob.N and res.rounds == 1


def test_deadline_stops_the_iteration_with_the_last_iterate(lib, rng):
    """settings.clock / deadline: the clock is read before each iteration and inside it (during
    the factorisation and before the corrector). Whichever reading first finds the deadline
    passed, the solve stops with CSQP_QP_DEADLINE and returns the iterate of the last complete
    iteration, bit for bit the one a max_iter cap at that count returns; without a clock the same
    problem is solved, and a deadline beyond the solve changes nothing."""
    prob = H.random_problem(rng, ng=5, box=True)
    solver = H.Solver.for_problem(lib, prob)
    full = solver.solve(prob)
    assert full.status == H.SOLVED and full.iter > 3
    readings = [0]

    def tripping_clock(trip: int) -> H.CLOCK:
        def clock() -> float:
            readings[0] += 1
            return 1.0 if readings[0] >= trip else 0.0
        return H.CLOCK(clock)

    readings[0] = 0
    solver.solve(prob, deadline=2.0, clock=tripping_clock(10**9))
    calls = readings[0]
    assert calls > 2 * (full.iter + 1)  # more than one reading per iteration
    stopped_at = []
    for trip in range(1, calls + 1):
        readings[0] = 0
        stopped = solver.solve(prob, deadline=1.0, clock=tripping_clock(trip))
        assert stopped.status == H.DEADLINE and readings[0] == trip
        capped = solver.solve(prob, max_iter=stopped.iter)
        for key, value in stopped.sol.items():
            assert np.all(np.isfinite(value)) and np.array_equal(value, capped.sol[key]), (trip, key)
        stopped_at.append(stopped.iter)
    assert stopped_at == sorted(stopped_at) and stopped_at[-1] == full.iter - 1
    assert len(stopped_at) > len(set(stopped_at))  # readings inside an iteration
    late = solver.solve(prob, deadline=1e6, clock=tripping_clock(10**9))
    assert late.status == H.SOLVED and late.iter == full.iter and np.array_equal(late.sol["u"], full.sol["u"])


def test_history_and_stats(lib, rng):
    prob = H.random_problem(rng, ng=5)
    res = solve(lib, prob, hist_cap=100)
    assert res.hist.shape == (res.iter, H.HIST_COLS)
    assert res.hist[0, 0] > res.res_stat and res.res_stat <= 1e-8 and res.res_comp <= 1e-8
    assert ((res.hist[:, 3] > 0) & (res.hist[:, 3] <= 1)).all()  # step lengths
    capped = solve(lib, prob, max_iter=2)
    assert capped.status == H.MAX_ITER and capped.iter == 2


def test_user_memory_workspace(lib, rng):
    prob = H.random_problem(rng, ng=5, box=True)
    ng = np.array(prob.ng, dtype=np.int32)
    dims = H.Dims(prob.N, prob.nx, prob.nu, ng.ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
                  prob.flags)
    size = lib.csqp_qp_workspace_size(ctypes.byref(dims))
    lib.csqp_qp_init.restype = ctypes.c_void_p
    lib.csqp_qp_init.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.POINTER(H.Dims)]
    buf = np.zeros(size // 8 + 1)
    assert lib.csqp_qp_init(buf.ctypes.data, size - 8, ctypes.byref(dims)) is None
    ws = lib.csqp_qp_init(buf.ctypes.data, size, ctypes.byref(dims))
    assert ws
    solver = H.Solver.for_problem(lib, prob)
    ref = solver.solve(prob)
    solver.lib.csqp_qp_free(solver.ws)
    solver.ws = ws  # the caller-memory workspace; free() is a no-op for it
    res = solver.solve(prob)
    solver.ws = None
    assert res.status == H.SOLVED and np.array_equal(res.sol["u"], ref.sol["u"])


def test_native_build_agrees(tmp_path, rng):
    fast = H.load_library(H.compile_library(tmp_path, flags=["-O3", "-march=native"]))
    prob = H.random_problem(rng, ng=12, ug=True, box=True, elastic=True)
    res = solve(fast, prob)
    assert res.status == H.SOLVED
    assert_kkt(prob, res)


def run_selftest(cmd: list[str], tmp_path: Path, rng) -> subprocess.CompletedProcess:
    prob = H.random_problem(rng, ng=5, ug=True, box=True, elastic=True)
    path = tmp_path / "problem.bin"
    H.write_problem(prob, path)
    return subprocess.run([*cmd, str(path)], capture_output=True, text=True, timeout=120)


def test_no_heap_allocation_in_solve(selftest, tmp_path, rng):
    out = run_selftest([str(selftest)], tmp_path, rng)
    assert out.returncode == 0, out.stderr
    assert "mallocs_in_create=1" in out.stdout
    assert "mallocs_in_solve=0" in out.stdout
    assert out.stdout.count("status=0") == 2  # cold and warm-started solve


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_valgrind_memcheck_clean(selftest, tmp_path, rng):
    out = run_selftest(["valgrind", "--error-exitcode=9", "--leak-check=full",
                        "--errors-for-leak-kinds=definite", str(selftest)], tmp_path, rng)
    assert out.returncode == 0, out.stderr
    assert "ERROR SUMMARY: 0 errors" in out.stderr
    assert "mallocs_in_solve=0" in out.stdout


def test_sanitizers_clean(tmp_path, rng):
    exe = H.compile_selftest(tmp_path, flags=["-O1", "-g", "-fsanitize=address,undefined",
                                              "-fno-sanitize-recover=all",
                                              "-fno-omit-frame-pointer"])
    out = run_selftest([str(exe)], tmp_path, rng)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("status=0") == 2


def _shift_initial_state(prob: H.Problem, dx0: np.ndarray) -> H.Problem:
    """The same QP with x_0 moved by dx0 (x_0 is fixed at 0 in the data convention)."""
    b, r = prob.b.copy(), prob.r.copy()
    b[0] += prob.A[0] @ dx0
    r[0] += prob.S[0] @ dx0
    return replace(prob, b=b, r=r)


def _gain_by_differences(lib, prob: H.Problem, step: float) -> np.ndarray:
    u0 = solve(lib, prob).sol["u"][0]
    columns = []
    for j in range(prob.nx):
        dx0 = np.zeros(prob.nx)
        dx0[j] = step
        columns.append((solve(lib, _shift_initial_state(prob, dx0)).sol["u"][0] - u0) / step)
    return np.array(columns).T


def test_feedback_gain_of_an_lq_problem_is_exact(lib, rng):
    prob = H.random_problem(rng, N=6, nx=4, nu=2, ng=0)
    prob.S[0] = 0.1 * rng.standard_normal(prob.S[0].shape)  # a state-control cross term at node 0
    solver = H.Solver.for_problem(lib, prob)
    assert solver.solve(prob).status == H.SOLVED
    status, K = solver.feedback_gain(prob)
    assert status == 0
    np.testing.assert_allclose(K, _gain_by_differences(lib, prob, 1.0), atol=1e-8)


def test_feedback_gain_follows_the_active_set(lib, rng):
    """With active rows and bounds the gain is that of the active set: finite differences of the
    solution (small enough not to change the active set) agree to the IPM's tolerance."""
    prob = H.random_problem(rng, N=8, nx=6, nu=3, ng=3, box=True)
    solver = H.Solver.for_problem(lib, prob)
    assert solver.solve(prob).status == H.SOLVED
    status, K = solver.feedback_gain(prob)
    assert status == 0 and np.all(np.isfinite(K))
    K_fd = _gain_by_differences(lib, prob, 1e-5)
    assert np.abs(K - K_fd).max() <= 1e-3 * max(1.0, np.abs(K_fd).max())


def test_feedback_gain_before_any_solve_is_refused(lib, rng):
    prob = H.random_problem(rng, N=3, nx=4, nu=2, ng=1)
    status, K = H.Solver.for_problem(lib, prob).feedback_gain(prob)
    assert status == H.ERR_INPUT and not K.any()
