"""A per-stage BFGS estimate of the curvature the Gauss-Newton Hessian leaves out.

Gauss-Newton keeps only J'J of the cost residuals; the second derivatives of the residuals, of
the dynamics and of the collision rows (weighted by their multipliers) are missing, and where they
matter the SQP converges linearly: on colmpc's scenes, pressed between ellipsoids, half the MPC
steps stop at their iteration limit. The change of the Lagrangian's gradient between two iterates,
less what J'J explains, is that missing curvature along the step; a BFGS update per stage (the
OCP's Hessian is block diagonal in (x_t, u_t)) learns it, every block kept positive
semidefinite by skipping pairs without positive curvature (avoiding a convex obstacle
is a non-convex constraint, whose negative curvature the Riccati QP could not take). The estimate restarts at zero in every solve and enters
the QP from its `FIRST_QP`-th linearisation. The C runtime's `CSQP_HESSIAN_QUASI_NEWTON`
(codegen/runtime/sqp.c) computes the same; this is its specification.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from csqp.solver.transcription import QPLayout

# The first QP of a solve that gets the estimate (CSQP_QN_FROM): the first steps of a solve are
# often long (a new goal), where the curvature a secant sees misleads.
FIRST_QP = 3
# A pair (s, y) is used when s'y > ANGLE |s| |y| (CSQP_QN_ANGLE): negative curvature (a convex
# obstacle's side) and pairs nearly orthogonal to their step are skipped, which keeps the estimate
# positive semidefinite and bounded (Powell's damping instead grew it 5x per iteration on long solves).
ANGLE = 1e-8


def bfgs_update(B: np.ndarray, s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """B updated to take curvature y along s (then B s = y), or B itself when the pair has no
    positive curvature to learn; positive semidefinite if B is."""
    Bs = B @ s
    sBs, sy = float(s @ Bs), float(s @ y)
    if not sy > ANGLE * np.sqrt(float(s @ s) * float(y @ y)):
        return B
    update = np.outer(y, y) / sy
    if sBs > 0:
        update -= np.outer(Bs, Bs) / sBs
    return B + update


class StageCurvature:
    """The estimate of each stage block of the primal vector u_0 | x_1 u_1 | ... | x_N, and the QP
    Hessian with it in a fixed CSC pattern (every stage block dense) for OSQP."""

    def __init__(self, layout: QPLayout, gauss_newton_pattern: tuple[np.ndarray, np.ndarray, tuple[int, int]]):
        N, nx, nu, n = layout.N, layout.nx, layout.nu, layout.n_primal
        self.n_primal = n
        starts = [0] + [nu + (t - 1) * (nx + nu) for t in range(1, N)] + [n - nx]
        sizes = [nu] + [nx + nu] * (N - 1) + [nx]
        self.blocks = [slice(a, a + b) for a, b in zip(starts, sizes)]
        self.estimates = [np.zeros((b, b)) for b in sizes]
        rows, colind, shape = gauss_newton_pattern
        # the pattern: upper triangle of every stage block, no entries for the slacks
        block_start = np.zeros(shape[1], dtype=int)
        for block in self.blocks:
            block_start[block] = block.start
        counts = np.zeros(shape[1], dtype=int)
        counts[:n] = np.arange(n) - block_start[:n] + 1
        self.indptr = np.concatenate([[0], np.cumsum(counts)])
        self.indices = np.concatenate([np.arange(block_start[c], c + 1) for c in range(n)] + [np.zeros(0, dtype=int)])
        self.shape = shape
        columns = np.repeat(np.arange(shape[1]), np.diff(colind))
        self._gauss_newton_at = self.indptr[columns] + rows - block_start[columns]
        self._block_at = []
        for block, b in zip(self.blocks, sizes):
            i, j = np.triu_indices(b)
            self._block_at.append((self.indptr[block.start + j] + i, i, j))
        self._previous: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def pattern(self) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
        return self.indices, self.indptr, self.shape

    def reset(self) -> None:
        """The start of a solve: no estimate, no linearisation kept."""
        self.restart_estimate()
        self._previous = None

    def restart_estimate(self) -> None:
        """Gauss-Newton again (after a QP that failed with the estimate); the kept linearisation stays."""
        self.estimates = [np.zeros_like(B) for B in self.estimates]

    @property
    def learning(self) -> bool:
        """Whether a previous linearisation is kept for the next update."""
        return self._previous is not None

    def observe(self, point: np.ndarray, q: np.ndarray, A: sp.csc_matrix, y: np.ndarray, P: sp.csc_matrix, remember: bool) -> None:
        """At a new linearisation (primal `point`, cost gradient `q`, constraint Jacobian `A`,
        Gauss-Newton `P` as its upper triangle, multipliers `y`): update every block from the step
        since the kept linearisation, if any, with the change of q + A'y between the two points at
        these multipliers less P s; then keep this one if another linearisation will follow."""
        n = self.n_primal
        if self._previous is not None:
            old_point, old_q, old_A = self._previous
            step = point - old_point
            symmetric = (P + P.T - sp.diags(P.diagonal())).tocsr()[:n, :n]
            change = q[:n] - old_q[:n] + (A[:, :n] - old_A[:, :n]).T @ y - symmetric @ step
            for k, block in enumerate(self.blocks):
                self.estimates[k] = bfgs_update(self.estimates[k], step[block], change[block])
        self._previous = (point.copy(), q.copy(), A.copy()) if remember else None

    def values(self, gauss_newton: np.ndarray, with_estimate: bool) -> np.ndarray:
        """P's values in `pattern`: Gauss-Newton's, plus the estimate if asked."""
        out = np.zeros(self.indptr[-1])
        out[self._gauss_newton_at] = gauss_newton
        if with_estimate:
            for (at, i, j), B in zip(self._block_at, self.estimates):
                out[at] += B[i, j]
        return out
