#!/usr/bin/env python3
"""acados_template smoke test: pendulum on cart swing-up, N = 20, HPIPM (PARTIAL_CONDENSING_HPIPM),
one nonlinear path constraint 0 <= h(x) = 1 - p^2 <= 1e3 (|cart position| <= 1, active), Tf = 1.5 s,
SQP (full step) and SQP_RTI (iterated to convergence),
model + solver C code compiled with -O2 -march=native.

Run with the venv python; ACADOS_SOURCE_DIR must point at the acados install root (libs in lib/,
t_renderer in bin/). Exits non-zero on any failure.

    ACADOS_SOURCE_DIR=ACADOS_SRC .venv-acados/bin/python scripts/acados_smoke_test.py [workdir]
"""
import os
import sys
import time

import numpy as np
import casadi as ca

if "ACADOS_SOURCE_DIR" not in os.environ:
    sys.exit("set ACADOS_SOURCE_DIR to the acados root (the directory containing lib/ and bin/t_renderer)")

from acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver
from acados_template.utils import get_tera_exec_path

EXT_FLAGS = "-O2 -march=native"
UH = 1e3          # large but finite upper bound for h(x); 1e9 makes HPIPM hit its iteration cap
N = 20
TF = 1.5          # with |p| <= 1 the constraint is active; TF = 1.0 makes full-step SQP stall at max_iter


def pendulum_model() -> AcadosModel:
    M, m, l, g = 1.0, 0.1, 0.8, 9.81
    p, theta, v, omega = (ca.SX.sym(n) for n in ("p", "theta", "v", "omega"))
    F = ca.SX.sym("F")
    x = ca.vertcat(p, theta, v, omega)
    xdot = ca.SX.sym("xdot", 4)
    ct, st = ca.cos(theta), ca.sin(theta)
    den = M + m - m * ct * ct
    f_expl = ca.vertcat(
        v,
        omega,
        (-m * l * st * omega**2 + m * g * ct * st + F) / den,
        (-m * l * ct * st * omega**2 + F * ct + (M + m) * g * st) / (l * den),
    )
    model = AcadosModel()
    model.name = "smoke_pendulum"
    model.x, model.u, model.xdot = x, F, xdot
    model.f_expl_expr = f_expl
    model.f_impl_expr = xdot - f_expl
    model.con_h_expr = 1.0 - p**2          # nonlinear path constraint h(x) >= 0
    return model


def make_ocp(nlp_solver_type: str, export_dir: str) -> AcadosOcp:
    ocp = AcadosOcp()
    ocp.model = pendulum_model()
    nx, nu = 4, 1
    ocp.solver_options.N_horizon = N
    ocp.solver_options.tf = TF

    Q = 2 * np.diag([1e3, 1e3, 1e-2, 1e-2])
    R = 2 * np.diag([1e-2])
    ocp.cost.cost_type = "LINEAR_LS"
    ocp.cost.cost_type_e = "LINEAR_LS"
    ocp.cost.Vx = np.vstack([np.eye(nx), np.zeros((nu, nx))])
    ocp.cost.Vu = np.vstack([np.zeros((nx, nu)), np.eye(nu)])
    ocp.cost.Vx_e = np.eye(nx)
    ocp.cost.W = np.block([[Q, np.zeros((nx, nu))], [np.zeros((nu, nx)), R]])
    ocp.cost.W_e = Q
    ocp.cost.yref = np.zeros(nx + nu)
    ocp.cost.yref_e = np.zeros(nx)

    ocp.constraints.lbu = np.array([-80.0])
    ocp.constraints.ubu = np.array([80.0])
    ocp.constraints.idxbu = np.array([0])
    ocp.constraints.lh = np.array([0.0])
    ocp.constraints.uh = np.array([UH])
    ocp.constraints.x0 = np.array([0.0, np.pi, 0.0, 0.0])

    so = ocp.solver_options
    so.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    so.hessian_approx = "GAUSS_NEWTON"
    so.integrator_type = "ERK"
    so.sim_method_num_stages = 4
    so.sim_method_num_steps = 1
    so.nlp_solver_type = nlp_solver_type
    so.nlp_solver_max_iter = 100
    so.qp_solver_iter_max = 50

    # where the C code goes, and the C flags used for model functions AND the generated solver sources
    ocp.code_gen_options.code_export_directory = export_dir
    ocp.code_gen_options.ext_fun_compile_flags = EXT_FLAGS
    ocp.code_gen_options.json_file = os.path.join(export_dir, f"ocp_{nlp_solver_type.lower()}.json")
    return ocp


def check_flags(export_dir: str) -> None:
    with open(os.path.join(export_dir, "Makefile")) as f:
        cflags = [ln.strip() for ln in f if ln.startswith("CFLAGS")]
    print("  generated Makefile:", cflags[0])
    assert EXT_FLAGS in cflags[0], "ext_fun_compile_flags did not reach the Makefile"


def trajectories(solver):
    X = np.array([solver.get(i, "x") for i in range(N + 1)])
    U = np.array([solver.get(i, "u") for i in range(N)])
    return X, U


def report(tag, solver, status, X, U, extra=""):
    sqp_iter = solver.get_stats("sqp_iter")
    t_tot = solver.get_stats("time_tot")
    qp_iter = solver.get_stats("qp_iter")
    hmin = float(np.min(1.0 - X[:, 0] ** 2))
    print(f"  [{tag}] status={status} sqp_iter={sqp_iter} qp_iter(sum)={int(np.sum(qp_iter))} "
          f"time_tot={t_tot*1e3:.3f} ms  min h(x)={hmin:.3e}  max|p|={np.max(np.abs(X[:,0])):.4f} "
          f"theta_N={X[-1,1]:.2e} {extra}")
    return hmin


def main():
    root = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.getcwd(), "smoke_out"))
    os.makedirs(root, exist_ok=True)
    os.chdir(root)
    print("ACADOS_SOURCE_DIR =", os.environ["ACADOS_SOURCE_DIR"])
    print("renderer          =", get_tera_exec_path())
    ok = True
    results = {}

    # ---- SQP ----
    print("\n=== SQP ===")
    d = os.path.join(root, "c_generated_code_sqp")
    t0 = time.time()
    solver = AcadosOcpSolver(make_ocp("SQP", d), verbose=False)
    print(f"  generate + build: {time.time()-t0:.1f} s")
    check_flags(d)
    status = solver.solve()
    X, U = trajectories(solver)
    hmin = report("SQP", solver, status, X, U)
    ok &= status == 0 and hmin > -1e-6
    results["SQP"] = (X, U)
    # cold re-solve timing: reset(reset_x_to_x0_bar=True) restores the initial guess of the first solve
    # (generated code initialises x_k = x0 for all k, everything else 0; plain reset() sets x = 0 -> different, harder start)
    times, iters = [], []
    for _ in range(20):
        solver.reset(reset_x_to_x0_bar=True)
        st = solver.solve()
        ok &= st == 0
        times.append(solver.get_stats("time_tot"))
        iters.append(solver.get_stats("sqp_iter"))
    print(f"  [SQP] cold re-solve x20 (after reset): median time_tot={np.median(times)*1e3:.3f} ms, "
          f"min={np.min(times)*1e3:.3f} ms, sqp_iter={sorted(set(iters))}")

    # ---- SQP_RTI ----
    print("\n=== SQP_RTI ===")
    d = os.path.join(root, "c_generated_code_rti")
    t0 = time.time()
    solver = AcadosOcpSolver(make_ocp("SQP_RTI", d), verbose=False)
    print(f"  generate + build: {time.time()-t0:.1f} s")
    check_flags(d)
    times = []
    for k in range(60):          # RTI iterations on the same problem -> converge to the SQP solution
        status = solver.solve()
        times.append(solver.get_stats("time_tot"))
        if status != 0:
            break
        res = solver.get_residuals(recompute=True)   # RTI does not compute residuals by itself
        if k > 0 and np.max(res) < 1e-6:
            break
    X, U = trajectories(solver)
    hmin = report("SQP_RTI", solver, status, X, U,
                  extra=f"(after {k+1} RTI calls, median time_tot/call={np.median(times)*1e3:.3f} ms, residuals={np.max(res):.1e})")
    ok &= status == 0 and hmin > -1e-6
    dx = np.max(np.abs(X - results["SQP"][0]))
    print(f"  max |X_rti - X_sqp| = {dx:.2e}")
    ok &= dx < 1e-3

    print("\nSMOKE TEST", "PASSED" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
