"""The SQP subproblem as one CasADi Function: trajectory -> sparse QP in CSC with fixed sparsity.

Variables w = [u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N, s_1..s_N] (deltas), s the elastic slacks
of the collision rows (K per node; bounded to [0, 0] in hard mode, [0, inf) in elastic mode, so
both modes share one sparsity pattern). Rows: dynamics (equalities), collision rows
G_t dx_t + s_t >= -g_t, slack bounds, and state/control bounds when the OCP uses them.
The node Functions are mapped over the horizon, so the hot loop never crosses into Python per node.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import scipy.sparse as sp

from csqp.ocp import OCP


@dataclass(frozen=True)
class QPLayout:
    N: int
    nx: int
    nu: int
    K: int

    @property
    def n_primal(self) -> int:
        return self.N * (self.nx + self.nu)

    @property
    def n_slack(self) -> int:
        return self.N * self.K

    def u_index(self, t: int) -> slice:
        start = t * (self.nx + self.nu)
        return slice(start, start + self.nu)

    def x_index(self, t: int) -> slice:
        """dx_t for t = 1..N."""
        start = (t - 1) * (self.nx + self.nu) + self.nu
        return slice(start, start + self.nx)

    def stack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """The primal vector u_0 | x_1 u_1 | ... | x_N of the trajectory X (nx, N+1), U (nu, N)."""
        return np.hstack([U.T, X[:, 1:].T]).ravel()

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dxs (N, nx) for t = 1..N, dus (N, nu)) from the primal part of w."""
        primal = w[: self.n_primal].reshape(self.N, self.nx + self.nu)
        return primal[:, self.nu :], primal[:, : self.nu]


def _csc(matrix: ca.DM | ca.Sparsity) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    sparsity = matrix if isinstance(matrix, ca.Sparsity) else matrix.sparsity()
    return np.array(sparsity.row()), np.array(sparsity.colind()), sparsity.shape


class Transcription:
    """QP data of the SQP subproblem and the merit terms, as (optionally compiled) CasADi Functions."""

    def __init__(self, ocp: OCP, compiled: bool = False, cache_dir=None, progress=None):
        self.ocp = ocp
        self.layout = QPLayout(ocp.N, ocp.nx, ocp.nu, ocp.ng)
        self.compiled = compiled and ocp.symbolic_distances
        self._cache_dir, self._progress = cache_dir, progress

    # -- the CasADi graph ------------------------------------------------------------------------
    def _symbols(self):
        o = self.ocp
        return ca.MX.sym("X", o.nx, o.N + 1), ca.MX.sym("U", o.nu, o.N), ca.MX.sym("p", o.layout.size, o.N + 1)

    def _qp_expressions(self):
        o, L = self.ocp, self.layout
        N, nx, nu, K = o.N, o.nx, o.nu, L.K
        X, U, p = self._symbols()
        run = o.running_node.map(N)(X[:, :N], U, p[:, :N])
        f, A, B, r, Jx, Ju, g, Gx = run
        r_T, Jx_T, g_T, Gx_T = o.terminal_node(X[:, N], p[:, N])
        A_blocks, B_blocks = ca.horzsplit(A, nx), ca.horzsplit(B, nu)
        Jx_blocks, Ju_blocks = ca.horzsplit(Jx, nx), ca.horzsplit(Ju, nu)

        hessian_blocks, gradient = [], []
        for t in range(N):
            if t == 0:  # x_0 is fixed: only u_0 is a variable at node 0
                J, res = Ju_blocks[0], r[:, 0]
            else:
                J, res = ca.horzcat(Jx_blocks[t], Ju_blocks[t]), r[:, t]
            hessian_blocks.append(ca.triu(J.T @ J))
            gradient.append(J.T @ res)
        hessian_blocks.append(ca.triu(Jx_T.T @ Jx_T))
        gradient.append(Jx_T.T @ r_T)
        n_slack = L.n_slack
        P = ca.diagcat(*hessian_blocks, ca.MX(n_slack, n_slack))
        q_primal = ca.vertcat(*gradient, ca.MX.zeros(L.n_slack))

        # Row blocks. Column blocks per node: u_0 | x_1 u_1 | ... | x_{N-1} u_{N-1} | x_N | slacks.
        col_sizes = [nu] + [nx + nu] * (N - 1) + [nx]
        dynamics_rows = []
        for t in range(N):
            blocks = [ca.MX(nx, c) for c in col_sizes]
            if t == 0:
                blocks[0] = -B_blocks[0]
            else:
                blocks[t] = ca.horzcat(-A_blocks[t], -B_blocks[t])
            eye = ca.MX.eye(nx)
            blocks[t + 1] = ca.horzcat(eye, ca.MX(nx, nu)) if t + 1 < N else eye
            dynamics_rows.append(ca.horzcat(*blocks, ca.MX(nx, n_slack)))
        gaps = f - X[:, 1:]
        rows, lower, upper = dynamics_rows, [ca.vec(gaps)], [ca.vec(gaps)]

        g_all = ca.horzcat(g[:, 1:], g_T) if K else ca.MX(0, N)
        if K:
            G_blocks = ca.horzsplit(Gx, nx)[1:] + [Gx_T]
            for t in range(1, N + 1):
                blocks = [ca.MX(K, c) for c in col_sizes]
                blocks[t] = ca.horzcat(G_blocks[t - 1], ca.MX(K, nu)) if t < N else G_blocks[t - 1]
                slack = [ca.MX(K, K) for _ in range(N)]
                slack[t - 1] = ca.MX.eye(K)
                rows.append(ca.horzcat(*blocks, *slack))
            rows.append(ca.horzcat(ca.MX(n_slack, L.n_primal), ca.MX.eye(n_slack)))
            lower += [-ca.vec(g_all), ca.MX.zeros(n_slack)]
            upper += [ca.MX.inf(n_slack), ca.MX.zeros(n_slack)]  # slack upper bound: set per mode at solve
        x_lb, x_ub = o.state_bounds()
        u_lb, u_ub = o.control_bounds()
        if o.joint_limits or o.torque_limits:
            rows.append(ca.horzcat(ca.MX.eye(L.n_primal), ca.MX(L.n_primal, n_slack)))
            z_lb = np.tile(np.concatenate([u_lb, x_lb]), N)
            z_ub = np.tile(np.concatenate([u_ub, x_ub]), N)
            stacked = ca.vertcat(*[ca.vertcat(U[:, t], X[:, t + 1]) for t in range(N)])
            lower.append(z_lb - stacked)
            upper.append(z_ub - stacked)
        Acon = ca.vertcat(*rows)
        l_vec, u_vec = ca.vertcat(*lower), ca.vertcat(*upper)

        costs = 0.5 * ca.sumsqr(r) + 0.5 * ca.sumsqr(r_T)
        return (X, U, p), dict(P=P, q=q_primal, A=Acon, l=l_vec, u=u_vec, cost=costs, gaps=gaps, g=g_all)

    @cached_property
    def _functions(self) -> tuple[ca.Function, ca.Function]:
        (X, U, p), e = self._qp_expressions()
        qp = ca.Function("sqp_subproblem", [X, U, p], [e["P"], e["q"], e["A"], e["l"], e["u"], e["cost"], e["gaps"], e["g"]],
                         ["X", "U", "p"], ["P", "q", "A", "l", "u", "cost", "gaps", "g"])
        X2, U2, p2 = self._symbols()
        o = self.ocp
        r_run, r_term = o.cost_residuals
        f = o.step.map(o.N)(X2[:, : o.N], U2)
        r = r_run.map(o.N)(X2[:, : o.N], U2, p2[:, : o.N])
        cost = 0.5 * ca.sumsqr(r) + 0.5 * ca.sumsqr(r_term(X2[:, o.N], p2[:, o.N]))
        distances = o.constraint_values.map(o.N)(X2[:, 1:], p2[:, 1:]) if o.ng else ca.MX(0, o.N)
        merit = ca.Function("merit_terms", [X2, U2, p2], [cost, f - X2[:, 1:], distances], ["X", "U", "p"], ["cost", "gaps", "g"])
        if not self.compiled:
            return qp, merit
        from csqp.cbuild import compile_functions

        name = f"sqp_{o.scenario.name}_K{o.K}_{'hard' if o.hard else 'pen'}"
        built = compile_functions([qp, merit], name, cache_dir=self._cache_dir, progress=self._progress)
        return built["sqp_subproblem"], built["merit_terms"]

    @property
    def subproblem(self) -> ca.Function:
        return self._functions[0]

    @property
    def merit_terms(self) -> ca.Function:
        return self._functions[1]

    @cached_property
    def sparsity(self) -> dict[str, tuple[np.ndarray, np.ndarray, tuple[int, int]]]:
        """CSC index arrays of P and A (fixed for the problem's lifetime)."""
        function = self.subproblem
        return {"P": _csc(function.sparsity_out("P")), "A": _csc(function.sparsity_out("A"))}

    def csc(self, name: str, values: np.ndarray) -> sp.csc_matrix:
        rows, colind, shape = self.sparsity[name]
        return sp.csc_matrix((values, rows, colind), shape=shape)
