"""One Solver interface for every back-end: the Python reference SQP, the generated C, baselines.

`solve(x0, params, warm_start) -> Result`; a Result never holds NaN: on bad input or failure it
carries the warm start (or a gravity hold) and a status saying why.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np

from csqp.ocp import Params


# The SQP's QP Hessian (csqp.solver.quasi_newton): Gauss-Newton, or Gauss-Newton plus a per-stage
# damped BFGS estimate of the curvature it leaves out; the C API's HESSIAN_* codes in this order.
GAUSS_NEWTON, QUASI_NEWTON = "gauss-newton", "quasi-newton"
HESSIANS = (GAUSS_NEWTON, QUASI_NEWTON)


class Status(str, Enum):
    CONVERGED = "converged"
    MAX_ITER = "max_iter"
    TIME_BUDGET = "time_budget"
    QP_FAILED = "qp_failed"
    INFEASIBLE = "infeasible"
    EVAL_FAILED = "eval_failed"  # a node function failed (e.g. coal found no answer); the last accepted iterate is returned
    BAD_INPUT = "bad_input"

    @property
    def usable(self) -> bool:
        """A plan the controller may apply (feasible or the best effort of a bounded solve)."""
        return self in (Status.CONVERGED, Status.MAX_ITER, Status.TIME_BUDGET)


@dataclass
class WarmStart:
    xs: np.ndarray  # (N+1, nx)
    us: np.ndarray  # (N, nu)
    duals: np.ndarray | None = None  # back-end specific multipliers, reused when shapes match


@dataclass
class Result:
    xs: np.ndarray
    us: np.ndarray
    status: Status
    iterations: int  # SQP steps taken (a QP stopped by the time budget is not one)
    qp_iterations: int
    kkt: float  # NaN when the solve stopped at max_iter or the budget right after a step (not re-linearised)
    cost: float
    max_violation: float  # max over nodes 1..N of max(0, eps - d) and of |gaps|
    elastic: bool = False  # the last QP needed L1 slacks (hard QP infeasible)
    max_slack: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    duals: np.ndarray | None = None
    message: str = ""
    eval_failures: int = 0  # failed node evaluations (rejected line-search trials, a failed linearisation)
    distance_retries: int = 0  # coal queries answered only at a looser tolerance (generated solvers)

    @property
    def new_plan(self) -> bool:
        """A usable result that is more than its warm start: a budget that ran out before the first
        step returns the warm start unchanged, which is not a plan computed for this state."""
        return self.status.usable and not (self.status is Status.TIME_BUDGET and self.iterations == 0)

    @property
    def u0(self) -> np.ndarray:
        return self.us[0]

    def warm_start(self) -> WarmStart:
        return WarmStart(self.xs.copy(), self.us.copy(), None if self.duals is None else self.duals.copy())


class Solver(Protocol):
    def solve(
        self,
        x0: np.ndarray,
        params: Params,
        warm_start: WarmStart | None = None,
        max_iter: int | None = None,
        time_budget: float | None = None,
    ) -> Result: ...
