"""csqp's OCP in acados (Gauss-Newton SQP or SQP_RTI, HPIPM), behind csqp's Solver interface.

The model is csqp's own: the discrete dynamics (`OCP.step`, semi-implicit Euler of ABA), the cost
residuals (`OCP.cost_residuals`, weights and dt already folded in, so acados' cost scaling is
set to 1 on every stage) as NONLINEAR_LS with W = I and y_ref = 0, and the collision rows of the
OCP's constraint model (`OCP.constraint_values`: node rows, or the swept rows of the default) as
`con_h_expr` with lower bound 0 on nodes 1..N; node 0 has none (x_0 is the measured state). The
per-node parameter vectors are csqp's (`Params.matrix`), so predicted obstacles, a per-node eps
and the goal reach acados unchanged. Only closed-form distance pairs can be exported (the coal
external has no acados counterpart here).

acados is not on PyPI: `scripts/setup_acados_env.sh` builds it from a source checkout and
installs `acados_template`; `ACADOS_SOURCE_DIR` must point at that checkout.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from csqp.baselines import AnchorCheckError
from csqp.ocp import OCP, Params
from csqp.solver import Result, Status, WarmStart
from csqp.solver.transcription import Transcription

UPPER_BOUND = 1e3  # m above the margin: large enough never to bind, small enough for HPIPM (1e9 hits its cap)


@dataclass(frozen=True)
class AcadosSettings:
    """What differs between acados configurations; the rest is the OCP's."""

    nlp_solver: str = "SQP"  # "SQP" or "SQP_RTI"
    cond_N: int | None = None  # partial condensing horizon; None: N (no condensing); set at run time
    hpipm_mode: str = "BALANCE"  # acados' default; the tuned methods use SPEED (scripts/bench_acados_tuning.py)
    qp_warm_start: int = 0  # 0 cold, 1 primal, 2 primal and dual
    qp_iter_max: int = 50
    compile_flags: str = "-O2 -march=native"  # model and solver C; acados' own default is "-O2"
    globalization: str = "FIXED_STEP"  # acados' default; "MERIT_BACKTRACKING" is its line search

    def build_label(self) -> str:
        """What the generated code depends on (the condensing horizon is changed without a rebuild)."""
        return json.dumps({k: v for k, v in asdict(self).items() if k != "cond_N"}, sort_keys=True)


UNTUNED = AcadosSettings(compile_flags="-O2")


def unavailable() -> str:
    """Why the acados baseline cannot run here ('' when it can)."""
    import importlib.util

    if importlib.util.find_spec("acados_template") is None:
        return "acados_template is not installed (scripts/setup_acados_env.sh ACADOS_SRC VENV)"
    source = os.environ.get("ACADOS_SOURCE_DIR", "")
    if not source or not (Path(source) / "lib" / "libacados.so").exists():
        return "ACADOS_SOURCE_DIR does not point at a built acados (lib/libacados.so)"
    return ""


def _status(code: int, rti: bool) -> Status:
    """acados' return code (acados/utils/types.h) as csqp's Status."""
    if code == 0:
        return Status.MAX_ITER if rti else Status.CONVERGED  # one RTI iteration is never checked
    if code in (2, 3):  # MAXITER, MINSTEP: the last iterate, a usable best effort
        return Status.MAX_ITER
    if code == 7:
        return Status.TIME_BUDGET
    return Status.QP_FAILED  # NAN_DETECTED, QP_FAILURE, UNBOUNDED


def build_ocp(ocp: OCP, settings: AcadosSettings, name: str):
    """The acados OCP description of `ocp` (not yet generated)."""
    from acados_template import AcadosModel, AcadosOcp

    if not ocp.hard:
        raise ValueError("the acados baseline solves the hard-constraint OCP only")
    if not ocp.symbolic_distances:
        raise ValueError("the acados baseline needs closed-form distance pairs (no coal external)")
    x, u, p = ca.SX.sym("x", ocp.nx), ca.SX.sym("u", ocp.nu), ca.SX.sym("p", ocp.layout.size)
    running, terminal = ocp.cost_residuals
    model = AcadosModel()
    model.name = name
    model.x, model.u, model.p = x, u, p
    model.disc_dyn_expr = ocp.step(x, u)
    model.cost_y_expr_0 = model.cost_y_expr = running(x, u, p)
    model.cost_y_expr_e = terminal(x, p)
    g = ocp.constraint_values(x, p)
    model.con_h_expr = model.con_h_expr_e = g

    description = AcadosOcp()
    description.model = model
    N = ocp.N
    description.solver_options.N_horizon = N
    description.solver_options.tf = N * ocp.dt
    ny, ny_e, ng = model.cost_y_expr.shape[0], model.cost_y_expr_e.shape[0], g.shape[0]
    cost = description.cost
    cost.cost_type_0 = cost.cost_type = cost.cost_type_e = "NONLINEAR_LS"
    cost.W_0 = cost.W = np.eye(ny)
    cost.W_e = np.eye(ny_e)
    cost.yref_0 = cost.yref = np.zeros(ny)
    cost.yref_e = np.zeros(ny_e)
    constraints = description.constraints
    constraints.x0 = ocp.x_init()
    constraints.lh = constraints.lh_e = np.zeros(ng)
    constraints.uh = constraints.uh_e = np.full(ng, UPPER_BOUND)
    lower, upper = ocp.state_bounds()
    if np.isfinite(lower).any() or np.isfinite(upper).any():
        raise ValueError("state bounds are not exported to acados (the scenario's OCP uses none)")
    if np.isfinite(ocp.control_bounds()[0]).any():
        raise ValueError("torque bounds are not exported to acados (the scenario's OCP uses none)")
    description.parameter_values = np.zeros(ocp.layout.size)

    options = description.solver_options
    options.integrator_type = "DISCRETE"
    options.hessian_approx = "GAUSS_NEWTON"
    options.nlp_solver_type = settings.nlp_solver
    options.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    options.qp_solver_cond_N = N
    options.hpipm_mode = settings.hpipm_mode
    options.qp_solver_warm_start = settings.qp_warm_start
    options.qp_solver_iter_max = settings.qp_iter_max
    options.globalization = settings.globalization
    options.cost_scaling = np.ones(N + 1)  # csqp's residuals already carry dt
    tolerance = ocp.scenario.solver.sqp_termination_tolerance
    options.nlp_solver_tol_stat = options.nlp_solver_tol_eq = tolerance
    options.nlp_solver_tol_ineq = options.nlp_solver_tol_comp = tolerance
    options.nlp_solver_max_iter = max(ocp.scenario.solver.initial_solve_max_iters, 1)
    options.print_level = 0
    description.code_gen_options.ext_fun_compile_flags = settings.compile_flags
    return description


def _code_dir(ocp: OCP, settings: AcadosSettings, cache: Path) -> tuple[str, Path]:
    """A directory per (OCP, settings): regenerating the same solver reuses its build."""
    key = json.dumps({"scenario": ocp.scenario.name, "K": ocp.K, "self": len(ocp.self_pairs), "options": repr(ocp.options),
                      "settings": settings.build_label(), "source": os.environ.get("ACADOS_SOURCE_DIR", "")}, sort_keys=True)  # fmt: skip
    digest = hashlib.sha256(key.encode()).hexdigest()[:10]
    name = f"csqp_{digest}"
    return name, cache / name


class AcadosSolver:
    """An acados solver of csqp's OCP; `solve` follows csqp's Solver protocol.

    timings: "solve" is acados' own `time_tot` (inside its C solve), "call" the wall time of the
    whole method (parameters, warm start, solve and read-back through acados' ctypes binding), the
    boundary `csqp bench` also puts around csqp's solver."""

    def __init__(self, ocp: OCP, settings: AcadosSettings = AcadosSettings(), cache: Path | None = None):
        from acados_template import AcadosOcpSolver

        reason = unavailable()
        if reason:
            raise RuntimeError(reason)
        self.ocp, self.settings = ocp, settings
        cache = Path(cache or Path(os.environ.get("CSQP_CACHE_DIR", Path.home() / ".cache" / "csqp")) / "acados")
        name, directory = _code_dir(ocp, settings, cache)
        description = build_ocp(ocp, settings, name)
        code = directory / "c_generated_code"
        description.code_export_directory = str(code)
        built = any(code.glob("libacados_ocp_solver_*.so"))
        tic = time.perf_counter()
        if not built:
            print(f"generating and compiling the acados solver {name} (a few minutes; cached in {directory})", flush=True)
        description.code_gen_options.json_file = f"{name}.json"
        # acados regenerates anyway when the cached code does not fit the description (its reuse check)
        self.solver = AcadosOcpSolver(description, build=not built, generate=not built, verbose=False)
        if settings.cond_N is not None and settings.cond_N != ocp.N:
            self.solver.update_qp_solver_cond_N(settings.cond_N)
        self.build_seconds = time.perf_counter() - tic
        self.rti = settings.nlp_solver == "SQP_RTI"
        self.n_pi, self.n_lam = self.solver.get_dim_flat("pi"), self.solver.get_dim_flat("lam")
        self.check: dict | None = None

    def _guess(self, x0: np.ndarray, warm_start: WarmStart | None) -> tuple[np.ndarray, np.ndarray]:
        N = self.ocp.N
        if warm_start is None:
            gravity = np.asarray(self.ocp.gravity(x0[: self.ocp.nq])).ravel()  # the quasi-static guess, as csqp's
            return np.tile(x0, (N + 1, 1)), np.tile(gravity, (N, 1))
        xs = np.array(warm_start.xs, dtype=float)
        xs[0] = x0
        return xs, np.array(warm_start.us, dtype=float)

    def solve(self, x0: np.ndarray, params: Params, warm_start: WarmStart | None = None,
              max_iter: int | None = None, time_budget: float | None = None) -> Result:  # fmt: skip
        tic = time.perf_counter()
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (self.ocp.nx,) or not np.isfinite(x0).all():
            return self._failed(x0, warm_start, Status.BAD_INPUT, "x0 has the wrong size or contains NaN / inf")
        try:
            P = params.matrix(self.ocp.layout, self.ocp.N)
        except ValueError as error:
            return self._failed(x0, warm_start, Status.BAD_INPUT, str(error))
        solver = self.solver
        xs, us = self._guess(x0, warm_start)
        solver.set_flat("p", P.ravel())
        solver.set_flat("x", xs.ravel())
        solver.set_flat("u", us.ravel())
        duals = None if warm_start is None else warm_start.duals
        if duals is not None and duals.size == self.n_pi + self.n_lam:
            solver.set_flat("pi", duals[: self.n_pi])
            solver.set_flat("lam", duals[self.n_pi :])
        solver.set(0, "lbx", x0)
        solver.set(0, "ubx", x0)
        if not self.rti:
            solver.options_set("max_iter", int(100 if max_iter is None else max_iter))
        if time_budget is not None and math.isfinite(time_budget):
            solver.options_set("timeout_max_time", float(time_budget))
        code = solver.solve()
        status = _status(code, self.rti)
        X, U = solver.get_flat("x").reshape(self.ocp.N + 1, -1), solver.get_flat("u").reshape(self.ocp.N, -1)
        if not status.usable or not (np.isfinite(X).all() and np.isfinite(U).all()):
            solver.reset()
            failed = self._failed(x0, warm_start, Status.QP_FAILED if status.usable else status, f"acados status {code}")
            failed.timings = {"solve": float(solver.get_stats("time_tot")), "call": time.perf_counter() - tic}
            return failed
        residuals = solver.get_residuals()
        result = Result(
            xs=X, us=U, status=status, iterations=int(solver.get_stats("sqp_iter")),
            qp_iterations=int(np.sum(solver.get_stats("qp_iter"))), kkt=float(residuals[0]), cost=float(solver.get_cost()),
            max_violation=float(max(residuals[1], residuals[2])),
            duals=np.concatenate([solver.get_flat("pi"), solver.get_flat("lam")]),
        )  # fmt: skip
        result.timings = {"solve": float(solver.get_stats("time_tot")), "derivatives": float(solver.get_stats("time_lin")),
                          "qp": float(solver.get_stats("time_qp")), "line_search": float(solver.get_stats("time_glob")),
                          "call": time.perf_counter() - tic}  # fmt: skip
        return result

    def _failed(self, x0: np.ndarray, warm_start: WarmStart | None, status: Status, message: str) -> Result:
        if warm_start is not None:
            xs, us = np.array(warm_start.xs, dtype=float), np.array(warm_start.us, dtype=float)
        else:
            finite = np.where(np.isfinite(x0), x0, 0.0) if x0.shape == (self.ocp.nx,) else self.ocp.x_init()
            xs, us = self._guess(finite, None)
        return Result(xs, us, status, 0, 0, math.inf, math.inf, math.inf, message=message)


def _solve_to_convergence(solver: AcadosSolver, x0: np.ndarray, params: Params, iterations: int) -> tuple[Result, bool]:
    """SQP: one solve. SQP_RTI: one iteration per call, repeated from its own result until the
    iterate stops moving (its fixed point is the SQP solution)."""
    result = solver.solve(x0, params, None, max_iter=iterations)
    if not solver.rti:
        return result, result.status == Status.CONVERGED
    for _ in range(iterations):
        previous = result
        result = solver.solve(x0, params, previous.warm_start())
        if not result.status.usable:
            return result, False
        if max(np.abs(result.us - previous.us).max(), np.abs(result.xs - previous.xs).max()) < 1e-9:
            return result, True
    return result, False


def check_against_csqp(solver: AcadosSolver, reference, params: Params, samples: int = 5, seed: int = 0,
                       tolerance: float = 1e-6) -> dict:  # fmt: skip
    """Compare acados' OCP with csqp's; raise AnchorCheckError if they differ.

    At random trajectories (states around x_init, torques around gravity): acados' cost of the
    iterate against csqp's. Then one open-loop solve of both from the scenario's start, run to
    convergence: acados' solution must satisfy csqp's dynamics and constraint rows, and equal
    csqp's solution (`reference`, a csqp Solver) in states, torques and cost."""
    ocp = solver.ocp
    rng = np.random.default_rng(seed)
    P = params.matrix(ocp.layout, ocp.N)
    merit = Transcription(ocp).merit_terms  # csqp's cost, dynamics gaps and rows of a trajectory

    def terms(xs: np.ndarray, us: np.ndarray) -> tuple[float, float, float]:
        """(cost, max |gap|, min row) of csqp's OCP along (xs, us)."""
        cost, gaps, g = (np.asarray(v) for v in merit(xs.T, us.T, P.T))
        return cost.item(), float(np.abs(gaps).max()), float(g.min()) if g.size else 0.0

    acados = solver.solver
    acados.set_flat("p", P.ravel())
    gravity = np.asarray(ocp.gravity(ocp.scenario.q0)).ravel()
    worst_cost = 0.0
    for _ in range(samples):
        xs = ocp.x_init() + rng.normal(scale=0.2, size=(ocp.N + 1, ocp.nx))
        us = gravity + rng.normal(scale=5.0, size=(ocp.N, ocp.nu))
        acados.set_flat("x", xs.ravel())
        acados.set_flat("u", us.ravel())
        mine = terms(xs, us)[0]
        worst_cost = max(worst_cost, abs(float(acados.get_cost()) - mine) / max(1.0, abs(mine)))
    x0 = np.concatenate([ocp.scenario.q0, ocp.scenario.v0])
    iterations = ocp.scenario.solver.initial_solve_max_iters
    theirs, converged = _solve_to_convergence(solver, x0, params, iterations)
    ours = reference.solve(x0, params, None, max_iter=iterations)
    cost_theirs, gaps, rows = terms(theirs.xs, theirs.us)
    report = {
        "cost_max_rel_error": worst_cost, "samples": samples,
        "open_loop": {"acados_status": theirs.status.value, "acados_converged": converged, "csqp_status": ours.status.value,
                      "acados_iterations": theirs.iterations, "csqp_iterations": ours.iterations,
                      "max_gap": gaps, "min_constraint_row": rows,
                      "max_state_difference": float(np.abs(theirs.xs - ours.xs).max()),
                      "max_torque_difference": float(np.abs(theirs.us - ours.us).max()),
                      "cost_acados": cost_theirs, "cost_csqp": terms(ours.xs, ours.us)[0]},
    }  # fmt: skip
    open_loop = report["open_loop"]
    tolerance_sqp = ocp.scenario.solver.sqp_termination_tolerance  # both stop at this KKT residual
    agree = (
        worst_cost < tolerance
        and converged and ours.status == Status.CONVERGED
        and gaps < tolerance_sqp and rows > -tolerance_sqp
        and open_loop["max_state_difference"] < 1e-3 and open_loop["max_torque_difference"] < 0.05
        and abs(open_loop["cost_acados"] - open_loop["cost_csqp"]) <= 1e-3 * max(1.0, open_loop["cost_csqp"])
    )  # fmt: skip
    if not agree:
        raise AnchorCheckError(f"acados' OCP disagrees with csqp's: {report}")
    return report
