"""Why a converge-profile step after a goal switch takes 5-10 SQP iterations, and what Hessian would cut it.

Replays a `csqp simulate` log through the generated solver up to the given MPC step(s), then
iterates that step's problem from its warm start with full steps and prints the KKT residual
(the solver's test: stationarity with the last multipliers, gaps and violation, complementarity)
after each iteration, for:
  gn          the solver's Gauss-Newton QP, solved to 1e-10 by OSQP (the generated solver's iterates);
  TERMS       Newton steps on the Gauss-Newton QP's active set (a KKT solve with those rows as
              equalities) with exact second-order terms of the Lagrangian added to the Hessian:
              `cost` (residual curvature sum r_i grad^2 r_i), `con` (collision rows,
              sum lam_j grad^2 g_j), `dyn` (dynamics, sum pi_t grad^2 f_t), joined by '+'.
An idealised study (fixed active set, no line search, no convexification), not a solver.

    scripts/run python scripts/hessian_study.py out/panda_sphere_ee_push/log.npz 4.01 \
        --modes gn,cost,con,cost+con,cost+con+dyn
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from csqp.native import native_solver  # noqa: E402
from csqp.ocp import OCP, OcpOptions  # noqa: E402
from csqp.replay import ReplayedStep, replay  # noqa: E402
from csqp.robot import load_robot  # noqa: E402
from csqp.scenario import BENCHMARK_SCENARIO, load  # noqa: E402
from csqp.solver.transcription import Transcription  # noqa: E402


class LagrangianCurvature:
    """Exact second-order terms of the OCP's Lagrangian in the QP's primal order u0 | x1 u1 | ... | xN."""

    def __init__(self, ocp: OCP):
        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        u = [ca.MX.sym(f"u{t}", nu) for t in range(N)]
        x = [ca.MX.sym(f"x{t}", nx) for t in range(1, N + 1)]
        x0, p = ca.MX.sym("x0", nx), ca.MX.sym("p", ocp.layout.size, N + 1)
        w = ca.vertcat(u[0], *[ca.vertcat(x[t - 1], u[t]) for t in range(1, N)], x[N - 1])
        X, U = ca.horzcat(x0, *x), ca.horzcat(*u)
        r_run, r_term = ocp.cost_residuals
        r = ca.vertcat(ca.vec(r_run.map(N)(X[:, :N], U, p[:, :N])), r_term(X[:, N], p[:, N]))
        J = ca.jacobian(r, w)
        pi, lam = ca.MX.sym("pi", nx, N), ca.MX.sym("lam", max(ocp.ng, 1), N)
        dynamics = ca.dot(ca.vec(pi), ca.vec(X[:, 1:] - ocp.step.map(N)(X[:, :N], U)))
        rows = ca.dot(ca.vec(lam), ca.vec(ocp.constraint_values.map(N)(X[:, 1:], p[:, 1:]))) if ocp.ng else 0
        args = [w, x0, p, pi, lam]
        self.terms = {
            "cost": ca.Function("cost", args, [ca.hessian(0.5 * ca.sumsqr(r), w)[0] - J.T @ J]),
            "dyn": ca.Function("dyn", args, [ca.hessian(dynamics, w)[0]]),
            "con": ca.Function("con", args, [ca.hessian(rows, w)[0] if ocp.ng else ca.MX(w.numel(), w.numel())]),
        }

    def __call__(self, names: list[str], w, x0, p, pi, lam) -> np.ndarray:
        return sum(np.array(self.terms[name](w, x0, p, pi, lam)) for name in names)


def iterate(tr: Transcription, step: ReplayedStep, mode: str, curvature: LagrangianCurvature, iterations: int) -> list[float]:
    """KKT residual after each full step of `mode` from the step's warm start."""
    ocp = tr.ocp
    L, N, nx, ng = tr.layout, ocp.N, ocp.nx, ocp.ng
    n = L.n_primal
    p = step.params.matrix(ocp.layout, N).T
    X, U = step.warm_start.xs.T.copy(), step.warm_start.us.T.copy()
    X[:, 0] = step.x0
    collision = np.arange(N * nx, N * nx + N * ng)
    y, history = None, []
    for it in range(iterations + 1):
        P, q, A, lo, up, _, gaps, g = tr.subproblem(X, U, p)
        P, A = sp.csc_matrix(P.sparse()).toarray(), sp.csc_matrix(A.sparse())
        q, lo, up, gaps, g = (np.array(v).ravel() for v in (q, lo, up, gaps, np.array(g).T))
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(g))):
            return history + [float("nan")]
        if y is not None:
            history.append(max(np.abs(q[:n] + A[:, :n].T @ y).max(), np.abs(gaps).max(),
                               max(0.0, -g.min(initial=0.0)), np.abs(y[collision] * g).max(initial=0.0)))
        if it == iterations:
            break
        H = np.triu(P) + np.triu(P, 1).T
        if mode == "gn" or y is None:  # the first step is always the Gauss-Newton QP's (its active set)
            solver = osqp.OSQP()
            solver.setup(P=sp.csc_matrix(np.triu(H)), q=q, A=A, l=lo, u=up, eps_abs=1e-10, eps_rel=1e-10,
                         polishing=True, max_iter=200000, verbose=False)
            result = solver.solve()
            z, y = result.x, result.y
        else:
            w = np.concatenate([U[:, 0]] + [np.concatenate([X[:, t], U[:, t]]) for t in range(1, N)] + [X[:, N]])
            H[:n, :n] += curvature(mode.split("+"), w, step.x0, p, y[: N * nx].reshape(N, nx).T,
                                   y[collision].reshape(N, ng).T if ng else np.zeros((1, N)))
            active = (np.abs(y) > 1e-9) | np.isclose(lo, up)
            bound = np.where(np.isclose(lo, up) | (y < 0), lo, up)[active]
            Aa = A.toarray()[active]
            H[n:, n:] += np.eye(H.shape[0] - n)  # slack columns, fixed by their rows
            kkt = np.block([[H, Aa.T], [Aa, np.zeros((Aa.shape[0], Aa.shape[0]))]])
            try:
                solution = np.linalg.lstsq(kkt, np.concatenate([-q, bound]), rcond=None)[0]
            except np.linalg.LinAlgError:  # full Newton steps far from the solution can blow up
                return history + [float("nan")]
            z, y = solution[: H.shape[0]], np.zeros_like(y)
            y[active] = solution[H.shape[0]:]
        dx, du = L.split(z)
        X, U = X.copy(), U + du.T
        X[:, 1:] += dx.T
    return history


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", help="log.npz of a closed loop")
    parser.add_argument("times", type=float, nargs="+", help="MPC steps to study (s)")
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--safety", default="nodes", choices=("nodes", "swept"))
    parser.add_argument("--modes", default="gn,cost,con,cost+con,cost+con+dyn")
    parser.add_argument("--iterations", type=int, default=8)
    args = parser.parse_args()
    scenario = load(BENCHMARK_SCENARIO)
    ocp = OCP(scenario, load_robot(scenario), OcpOptions(K=args.pairs, safety=args.safety))
    tolerance = scenario.solver.sqp_termination_tolerance  # the closed loop's, with its converge profile
    solver = native_solver(ocp, tolerance=tolerance, max_iter=scenario.solver.profiles["converge"])
    curvature, transcription = LagrangianCurvature(ocp), Transcription(ocp)
    for step, result in replay(args.log, scenario, ocp, lambda s: solver.solve(s.x0, s.params, s.warm_start)):
        if not any(abs(step.t - t) < 1e-6 for t in args.times):
            continue
        print(f"t = {step.t:.2f} s: the C solver took {result.iterations} iterations ({result.status.value});"
              f" KKT after each full step (tolerance {tolerance:g}):")
        for mode in args.modes.split(","):
            history = iterate(transcription, step, mode, curvature, args.iterations)
            first = next((k + 1 for k, v in enumerate(history) if v <= tolerance), None)
            print(f"  {mode:14s} {' '.join(f'{v:.1e}' for v in history)}   <= tol after {first or '>' + str(args.iterations)}")
        if step.t >= max(args.times) - 1e-6:
            break


if __name__ == "__main__":
    main()
