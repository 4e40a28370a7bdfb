"""The reference SQP: Gauss-Newton QPs solved by OSQP, a filter line search, a KKT stopping test.

Readable and tested; it is the specification the generated C runtime must reproduce. Each
iteration: one call to the CasADi subproblem Function (all nodes at once), a KKT test at the
current point with the last QP's multipliers, one QP (re-solved in elastic mode with L1 slacks on
the collision rows when the hard QP is infeasible), then a backtracking filter line search on
(cost, infeasibility).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from csqp.ocp import OCP, Params
from csqp.solver import GAUSS_NEWTON, HESSIANS, QUASI_NEWTON, Result, Status, WarmStart
from csqp.solver.quasi_newton import FIRST_QP, StageCurvature
from csqp.solver.transcription import Transcription


@dataclass(frozen=True)
class SqpOptions:
    max_iter: int = 100
    tolerance: float = 1e-6  # KKT residual (inf-norm of stationarity, gaps, violation, complementarity)
    time_budget: float = math.inf  # seconds of wall clock
    elastic_weight: float = 1e4  # L1 price of a metre of margin violation when the hard QP is infeasible
    filter_margin: float = 1e-5
    min_step: float = 2.0**-10
    qp_eps: float = 1e-6  # ADMM accuracy; polishing then solves the identified active set exactly
    qp_max_iter: int = 20000
    qp_adaptive_rho_interval: int = 25  # fixed, not time-based, so runs are reproducible
    compiled: bool = False  # compile the subproblem Function to C (closed-form distances only)
    hessian: str = GAUSS_NEWTON  # or QUASI_NEWTON: plus csqp.solver.quasi_newton's estimate

    def __post_init__(self):
        if self.max_iter < 1 or self.tolerance <= 0 or self.time_budget <= 0 or self.elastic_weight <= 0:
            raise ValueError(f"invalid SqpOptions: {self}")
        if self.hessian not in HESSIANS:
            raise ValueError(f"hessian must be one of {HESSIANS}, got {self.hessian!r}")


NO_TIME_LIMIT = 1e10  # s: OSQP's own "no limit" (it refuses 0 once set up)


def _remaining(start: float, budget: float) -> float:
    """Seconds of the budget left (a positive floor: OSQP refuses a time limit of 0)."""
    return max(budget - (time.perf_counter() - start), 1e-9)


class _Filter:
    """Pairs (cost, infeasibility) of accepted iterates; a trial must improve on every one of them."""

    def __init__(self, margin: float):
        self.margin, self.entries = margin, []

    def acceptable(self, cost: float, infeasibility: float) -> bool:
        return all(
            cost < c - self.margin * h or infeasibility < (1 - self.margin) * h for c, h in self.entries
        )

    def add(self, cost: float, infeasibility: float) -> None:
        self.entries = [(c, h) for c, h in self.entries if c < cost or h < infeasibility] + [(cost, infeasibility)]


class OsqpBackend:
    """OSQP on the fixed-sparsity CSC QP; only values change between solves."""

    def __init__(self, transcription: Transcription, options: SqpOptions, P_pattern=None):
        """P_pattern: (indices, indptr, shape) of P's values if not the transcription's."""
        self.t, self.options, self.P_pattern = transcription, options, P_pattern
        self.solver: osqp.OSQP | None = None

    def _P(self, values: np.ndarray) -> sp.csc_matrix:
        if self.P_pattern is None:
            return self.t.csc("P", values)
        indices, indptr, shape = self.P_pattern
        return sp.csc_matrix((values, indices, indptr), shape=shape)

    def solve(self, P: np.ndarray, q: np.ndarray, A: np.ndarray, l: np.ndarray, u: np.ndarray, y0: np.ndarray | None,
              time_limit: float = math.inf):
        """(ok, infeasible, timed_out, x, y, iterations); time_limit in s (OSQP's own clock), as the C
        runtime's QP deadline."""
        if self.solver is None:
            self.solver = osqp.OSQP()
            self.solver.setup(
                P=self._P(P), q=q, A=self.t.csc("A", A), l=l, u=u, verbose=False,
                eps_abs=self.options.qp_eps, eps_rel=self.options.qp_eps, polishing=True, warm_starting=True,
                max_iter=self.options.qp_max_iter, adaptive_rho_interval=self.options.qp_adaptive_rho_interval,
            )  # fmt: skip
        else:
            self.solver.update(q=q, l=l, u=u, Px=P, Ax=A)
        self.solver.update_settings(time_limit=min(time_limit, NO_TIME_LIMIT))
        if y0 is not None:
            self.solver.warm_start(x=np.zeros(q.size), y=y0)
        result = self.solver.solve(raise_error=False)  # a failed QP is a status here, not an exception
        status = result.info.status_val
        polished = result.info.status_polish == 1  # polishing solves the identified active set exactly
        solved = polished or status in (int(osqp.SolverStatus.OSQP_SOLVED), int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE))
        infeasible = status in (
            int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE),
            int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE),
        )
        timed_out = status == int(osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED)
        ok = solved and np.all(np.isfinite(result.x)) and np.all(np.isfinite(result.y))
        return ok, infeasible, timed_out, result.x, result.y, int(result.info.iter)


class SQPSolver:
    """Reference SQP behind the common Solver interface."""

    def __init__(self, ocp: OCP, options: SqpOptions = SqpOptions(), transcription: Transcription | None = None):
        self.ocp, self.options = ocp, options
        self.transcription = transcription or Transcription(ocp, compiled=options.compiled)
        self.layout = self.transcription.layout
        self.curvature = StageCurvature(self.layout, self.transcription.sparsity["P"]) if options.hessian == QUASI_NEWTON else None
        self.qp = OsqpBackend(self.transcription, options, None if self.curvature is None else self.curvature.pattern)
        self._collision_rows = slice(ocp.N * ocp.nx, ocp.N * ocp.nx + self.layout.n_slack)
        self._slack_rows = slice(self._collision_rows.stop, self._collision_rows.stop + self.layout.n_slack)  # bound rows follow

    # -- helpers -------------------------------------------------------------------------------
    def initial_guess(self, x0: np.ndarray) -> WarmStart:
        """x0 repeated and u = g(q0): crocoddyl's quasiStatic start."""
        gravity = np.array(self.ocp.gravity(x0[: self.ocp.nq])).ravel()
        return WarmStart(np.tile(x0, (self.ocp.N + 1, 1)), np.tile(gravity, (self.ocp.N, 1)))

    def _check_inputs(self, x0, warm_start: WarmStart | None) -> str:
        o = self.ocp
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (o.nx,):
            return f"x0 must have shape ({o.nx},), got {x0.shape}"
        if not np.all(np.isfinite(x0)):
            return "x0 contains NaN or inf"
        if warm_start is not None:
            if warm_start.xs.shape != (o.N + 1, o.nx) or warm_start.us.shape != (o.N, o.nu):
                return f"warm start must have xs ({o.N + 1}, {o.nx}) and us ({o.N}, {o.nu})"
            if not (np.all(np.isfinite(warm_start.xs)) and np.all(np.isfinite(warm_start.us))):
                return "warm start contains NaN or inf"
        return ""

    def _bad_input(self, x0, warm_start: WarmStart | None, message: str) -> Result:
        o = self.ocp
        if warm_start is not None and self._check_inputs(np.asarray(warm_start.xs[0]), warm_start) == "":
            xs, us = warm_start.xs.copy(), warm_start.us.copy()
        else:
            q = o.x_init()[: o.nq]
            guess = self.initial_guess(np.concatenate([q, np.zeros(o.nq)]))
            xs, us = guess.xs, guess.us
        return Result(xs, us, Status.BAD_INPUT, 0, 0, math.inf, math.inf, math.inf, message=message)

    def _violation(self, gaps: np.ndarray, g: np.ndarray) -> tuple[float, float]:
        """(L1 infeasibility for the filter, inf-norm for reporting)."""
        negative = np.minimum(g, 0.0)
        return float(np.abs(gaps).sum() + np.abs(negative).sum()), float(max(np.abs(gaps).max(initial=0), -negative.min(initial=0)))

    def _kkt(self, q: np.ndarray, A: sp.csc_matrix, y: np.ndarray, gaps: np.ndarray, g: np.ndarray, unseen: np.ndarray) -> float:
        """Over the rows the QP sees (not `unseen`, `OCP.far_rows(g)`): a far row's Jacobian is zeroed
        (no stationarity term) and its multiplier, if any, is a warm start's, not the QP's (as the
        C runtime's live rows)."""
        n = self.layout.n_primal
        stationarity = np.abs(q[:n] + A[:, :n].T @ y).max()
        seen = ~unseen.T.ravel()
        complementarity = np.abs(y[self._collision_rows][seen] * g.T.ravel()[seen]).max(initial=0.0)
        return float(max(stationarity, self._violation(gaps, g)[1], complementarity))

    # -- the SQP --------------------------------------------------------------------------------
    def solve(
        self,
        x0: np.ndarray,
        params: Params,
        warm_start: WarmStart | None = None,
        max_iter: int | None = None,
        time_budget: float | None = None,
    ) -> Result:
        start = time.perf_counter()
        o, L, opts = self.ocp, self.layout, self.options
        try:
            p = params.matrix(o.layout, o.N).T  # (np, N+1): node t's parameters in column t
        except ValueError as error:
            return self._bad_input(x0, warm_start, str(error))
        message = self._check_inputs(x0, warm_start)
        if message:
            return self._bad_input(x0, warm_start, message)
        x0 = np.asarray(x0, dtype=float)
        guess = warm_start or self.initial_guess(x0)
        X, U = guess.xs.T.copy(), guess.us.T.copy()
        X[:, 0] = x0
        max_iter = opts.max_iter if max_iter is None else max_iter
        budget = opts.time_budget if time_budget is None else time_budget
        n_rows = self.transcription.sparsity["A"][2][0]
        y = guess.duals if guess.duals is not None and guess.duals.shape == (n_rows,) else np.zeros(n_rows)
        timings = {"derivatives": 0.0, "qp": 0.0, "line_search": 0.0}
        accepted = _Filter(opts.filter_margin)
        status, iterations, qp_iterations, elastic, max_slack = Status.MAX_ITER, 0, 0, False, 0.0
        kkt = math.inf
        cost, gaps, g = math.nan, np.zeros(0), np.zeros(0)
        failures: list[str] = []  # why each failed evaluation of this solve failed (it names the pair)
        if self.curvature is not None:
            self.curvature.reset()  # each solve starts from Gauss-Newton
        while True:
            tic = time.perf_counter()
            try:
                P_dm, q, A_dm, l, u, cost, gaps, g = self.transcription.subproblem(X, U, p)
            except RuntimeError as error:  # a distance without an answer (coal): this iterate cannot be linearised
                failures.append(_distance_failure(error))
                status = Status.EVAL_FAILED
                break
            P_values, A_values = np.array(P_dm.nonzeros()), np.array(A_dm.nonzeros())
            q, l, u, gaps, g = (np.array(v) for v in (q, l, u, gaps, g))
            q, l, u, cost = q.ravel(), l.ravel(), u.ravel(), float(cost)
            infeasibility, _ = self._violation(gaps, g)
            if not (math.isfinite(cost) and math.isfinite(infeasibility)):
                # NaN, or values that overflowed (a finite but absurd x0 such as 1e300); a row at
                # +inf (an obstacle at 1e300) is satisfied. The C solver's rule.
                status = Status.EVAL_FAILED
                break
            timings["derivatives"] += time.perf_counter() - tic
            A_matrix = self.transcription.csc("A", A_values)
            unseen = self.ocp.far_rows(g)  # the rows this linearisation's QP leaves out
            kkt = self._kkt(q, A_matrix, y, gaps, g, unseen)
            if not accepted.entries:
                accepted.add(cost, infeasibility)
            if kkt <= opts.tolerance:
                status = Status.CONVERGED
                break
            if iterations >= max_iter:
                status = Status.MAX_ITER
                break
            if time.perf_counter() - start >= budget:
                status = Status.TIME_BUDGET
                break
            iterations += 1
            tic = time.perf_counter()
            P_gauss_newton, P_hard, applied = P_values, P_values, False  # in the QP's pattern
            if self.curvature is not None:
                applied = self.curvature.learning and iterations >= FIRST_QP
                self.curvature.observe(L.stack(X, U), q, A_matrix, y, self.transcription.csc("P", P_values), iterations < max_iter)
                P_gauss_newton = self.curvature.values(P_values, False)
                P_hard = self.curvature.values(P_values, True) if applied else P_gauss_newton
            ok, infeasible, timed_out, w, y_qp, n_qp = self.qp.solve(P_hard, q, A_values, l, u, y, _remaining(start, budget))
            qp_iterations += n_qp
            if not ok and not timed_out and applied:
                # as the C runtime: a QP that fails with the estimate gets Gauss-Newton's, and the estimate restarts
                self.curvature.restart_estimate()
                ok, infeasible, timed_out, w, y_qp, n_qp = self.qp.solve(P_gauss_newton, q, A_values, l, u, y, _remaining(start, budget))
                qp_iterations += n_qp
            elastic = False
            if not ok and not timed_out and L.n_slack:  # ADMM often hits max_iter instead of certifying infeasibility
                u_elastic, q_elastic = u.copy(), q.copy()
                u_elastic[self._slack_rows] = np.inf
                q_elastic[L.n_primal :] = opts.elastic_weight
                ok, _, timed_out, w, y_qp, n_qp = self.qp.solve(P_gauss_newton, q_elastic, A_values, l, u_elastic, None, _remaining(start, budget))
                qp_iterations += n_qp
                elastic = ok
            timings["qp"] += time.perf_counter() - tic
            if timed_out:  # as the C runtime: no step (not an iteration), the iterate of this linearisation is returned
                status, elastic = Status.TIME_BUDGET, False
                iterations -= 1
                break
            if not ok:
                status = Status.INFEASIBLE if infeasible else Status.QP_FAILED
                break
            max_slack = float(w[L.n_primal :].max(initial=0.0)) if elastic else 0.0
            tic = time.perf_counter()
            step = self._line_search(X, U, p, w, y, y_qp, accepted, failures, unseen)
            timings["line_search"] += time.perf_counter() - tic
            if step is None:
                status = Status.EVAL_FAILED
                break
            X, U, y, (cost, gaps, g) = step
            if iterations >= max_iter or time.perf_counter() - start >= budget:
                # The iteration limit or the budget is spent: return the step without
                # re-linearising (one derivative evaluation less per RTI step, none past the
                # deadline); cost and violation are the line search's.
                status, kkt = (Status.MAX_ITER if iterations >= max_iter else Status.TIME_BUDGET), math.nan
                break
        if status != Status.CONVERGED and elastic and max_slack > opts.tolerance:
            status = Status.INFEASIBLE
        failed_at_start = status is Status.EVAL_FAILED and iterations == 0
        violation = math.nan if failed_at_start else self._violation(gaps, g)[1]
        timings["total"] = time.perf_counter() - start
        return Result(
            xs=X.T.copy(), us=U.T.copy(), status=status, iterations=iterations, qp_iterations=qp_iterations, kkt=kkt,
            cost=cost, max_violation=violation, elastic=elastic, max_slack=max_slack, timings=timings, duals=y.copy(),
            message=failures[-1] if status is Status.EVAL_FAILED and failures else "", eval_failures=len(failures),
        )  # fmt: skip

    def _line_search(self, X, U, p, w, y, y_qp, accepted: _Filter, failures: list[str], unseen: np.ndarray):
        """Backtrack along the QP step until the filter accepts; the last trial is taken anyway.
        A trial whose evaluation fails is rejected (why, appended to `failures`); None if even the
        shortest one fails. A trial that leaves a row the QP did not see (`unseen`: a far pair's,
        `OCP.far_rows`) below zero is rejected too, whatever the filter says: the step was taken
        blind to that pair, and a shorter one lets the next linearisation see it."""
        dX, dU = self.layout.split(w)
        alpha = 1.0
        while True:
            X_trial = X.copy()
            X_trial[:, 1:] += alpha * dX.T
            U_trial = U + alpha * dU.T
            try:
                cost, gaps, g = (np.array(v) for v in self.transcription.merit_terms(X_trial, U_trial, p))
            except RuntimeError as error:  # as the C runtime: a failed evaluation is a rejected trial
                failures.append(_distance_failure(error))
                if alpha <= self.options.min_step:
                    return None
                alpha *= 0.5
                continue
            cost = float(cost.item())
            infeasibility, _ = self._violation(gaps, g)
            if (accepted.acceptable(float(cost), infeasibility) and not (g[unseen] < 0).any()) or alpha <= self.options.min_step:
                accepted.add(float(cost), infeasibility)
                return X_trial, U_trial, (1 - alpha) * y + alpha * y_qp, (cost, gaps, g)
            alpha *= 0.5


def _distance_failure(error: RuntimeError) -> str:
    """The DistanceError line inside CasADi's wrapping of a failed callback (it names the pair)."""
    lines = [line.strip() for line in str(error).splitlines() if "coal distance" in line]
    return lines[-1][lines[-1].index("coal distance") :] if lines else str(error).splitlines()[-1] if str(error) else "evaluation failed"
