"""Open-loop solve time and iterations of the Python reference SQP for K = 1, 5, 12, 48 pairs.

The per-iteration split comes from Result.timings: 'derivatives' is one call of the CasADi
subproblem Function (node linearisations and the sparse QP assembly together, they are one
graph), 'qp' the OSQP solve(s), 'line_search' the merit evaluations. The first solve of each K
builds the CasADi graph and is reported separately; the others are timed.

    .venv/bin/python scripts/bench_sqp.py [--repeats 5] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from csqp import robot as robot_module
from csqp import scenario as scenario_module
from csqp.ocp import OCP, OcpOptions
from csqp.solver.sqp import SQPSolver, SqpOptions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--pairs", type=int, nargs="+", default=[1, 5, 12, 48])
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    scenario = scenario_module.load(scenario_module.BENCHMARK_SCENARIO)
    robot = robot_module.load_robot(scenario)
    spec = scenario.open_loop
    x0 = np.concatenate([scenario.goal(spec.start_goal).q_ik, np.zeros(robot.nq)])
    rows = []
    for K in args.pairs:
        ocp = OCP(scenario, robot, OcpOptions(K=K))
        solver = SQPSolver(ocp, SqpOptions(max_iter=spec.max_iters))
        params = ocp.params(spec.target_goal)
        tic = time.perf_counter()
        first = solver.solve(x0, params)
        first_s = time.perf_counter() - tic
        results = [solver.solve(x0, params) for _ in range(args.repeats)]
        totals = np.array([r.timings["total"] for r in results])
        best = results[int(np.argmin(totals))]
        per_iteration = {k: 1e3 * best.timings[k] / max(best.iterations, 1) for k in ("derivatives", "qp", "line_search")}
        rows.append({
            "K": K, "status": best.status.value, "iterations": best.iterations, "qp_iterations": best.qp_iterations,
            "kkt": best.kkt, "cost": best.cost, "first_solve_s": first_s, "solve_min_s": float(totals.min()),
            "solve_median_s": float(np.median(totals)), "per_iteration_ms": per_iteration,
            "same_as_first": bool(first.iterations == best.iterations),
        })  # fmt: skip
    print("| K  | status    | iters | QP iters | KKT     | first solve s | solve s (min / median) | per iter ms: deriv+assembly / QP / line search |")
    print("|----|-----------|-------|----------|---------|---------------|------------------------|------------------------------------------------|")
    for r in rows:
        s = r["per_iteration_ms"]
        print(
            f"| {r['K']:2d} | {r['status']:9s} | {r['iterations']:5d} | {r['qp_iterations']:8d} | {r['kkt']:.1e} | {r['first_solve_s']:13.3f} "
            f"| {r['solve_min_s']:.3f} / {r['solve_median_s']:.3f}          | {s['derivatives']:6.2f} / {s['qp']:6.2f} / {s['line_search']:6.2f}                   |"
        )
    if args.json:
        args.json.write_text(json.dumps({"repeats": args.repeats, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
