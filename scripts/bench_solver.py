#!/usr/bin/env python
"""Benchmark of the generated C solver (not a test): generation and compile times, and per-solve
times measured inside the solver (clock_gettime around csqp_sqp_solve, reported in its stats, so
no Python overhead) for the open-loop problem and for the closed-loop sequence of the MPC on the
simulated plant (at the scenario's termination tolerance), converge (10 SQP iterations) and RTI
(1) profiles, each also with the preparation phase run between steps (`_prepared`: the solve
time is then the feedback latency, `prepare_ms` the work moved ahead), for several K.
The Python reference runs the same problems (fewer of them) for the ratio. Writes JSON + a table.

    .venv/bin/python scripts/bench_solver.py [--pairs 1,5,12] [--repeats 50] [--duration 3] [--out out/bench_solver.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from codegen.build import build  # noqa: E402
from csqp.harness import run_closed_loop  # noqa: E402
from csqp.mpc import MpcController  # noqa: E402
from csqp.native import NativeLibrary, NativeSolver  # noqa: E402
from csqp.ocp import OCP, OcpOptions  # noqa: E402
from csqp.robot import load_robot  # noqa: E402
from csqp.scenario import load  # noqa: E402
from csqp.solver import Result, Solver  # noqa: E402
from csqp.solver.sqp import SQPSolver, SqpOptions  # noqa: E402

PROFILES = {"converge": 10, "rti": 1}


@dataclass
class Recorder:
    """A Solver that remembers the in-solver time and iterations of every solve."""

    inner: Solver
    times: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    prepare_times: list[float] = field(default_factory=list)

    def solve(self, x0, params, warm_start=None, max_iter=None, time_budget=None) -> Result:
        result = self.inner.solve(x0, params, warm_start, max_iter=max_iter, time_budget=time_budget)
        self.times.append(result.timings.get("total", float("nan")))
        self.iterations.append(result.iterations)
        self.prepare_times.append(result.timings.get("prepare", 0.0))
        return result

    def prepare(self, params, warm_start) -> None:
        self.inner.prepare(params, warm_start)


def summary(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {
        "n": int(ms.size), "mean_ms": float(ms.mean()), "min_ms": float(ms.min()), "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
    }  # fmt: skip


def closed_loop(scenario, robot, ocp, solver: Solver, max_iter: int, duration: float, prepare_ahead: bool = False) -> Recorder:
    recorder = Recorder(solver)
    controller = MpcController(ocp, recorder, max_iter, prepare_ahead=prepare_ahead)
    run_closed_loop(scenario, robot, controller, "static", duration)
    # drop the initial cold solve
    recorder.times, recorder.iterations, recorder.prepare_times = recorder.times[1:], recorder.iterations[1:], recorder.prepare_times[1:]
    return recorder


def bench_K(scenario, robot, K: int, args, cache: Path) -> dict:
    ocp = OCP(scenario, robot, OcpOptions(K=K))
    built = build(ocp, cache_dir=cache, progress=lambda m: print(f"  [K={K}] {m}", file=sys.stderr, flush=True) if "..." not in m else None)
    native = NativeSolver(NativeLibrary(built.library, built.name), ocp, max_iter=200, tolerance=1e-6)
    reference = SQPSolver(ocp, SqpOptions(max_iter=200, compiled=True))
    # the closed loop runs at the scenario's termination tolerance, as the side-by-side benchmark
    mpc_tolerance = scenario.solver.sqp_termination_tolerance
    mpc_native = NativeSolver(NativeLibrary(built.library, built.name), ocp, max_iter=200, tolerance=mpc_tolerance)
    mpc_reference = SQPSolver(ocp, SqpOptions(max_iter=200, compiled=True, tolerance=mpc_tolerance))
    x0 = np.concatenate([scenario.goal(scenario.open_loop.start_goal).q_ik, np.zeros(ocp.nq)])
    params = ocp.params(scenario.open_loop.target_goal)

    open_loop = [native.solve(x0, params) for _ in range(args.repeats)]
    reference.solve(x0, params)  # first call compiles/loads the reference's CasADi library
    ref_open = [reference.solve(x0, params) for _ in range(args.reference_repeats)]
    row = {
        "K": ocp.K, "generate_s": built.generate_seconds, "compile_s": built.compile_seconds,
        "open_loop": {**summary([r.timings["total"] for r in open_loop]), "iterations": open_loop[-1].iterations,
                      "status": open_loop[-1].status.value, "kkt": open_loop[-1].kkt, "cost": open_loop[-1].cost,
                      "phases_ms": {k: v * 1e3 for k, v in min(open_loop, key=lambda r: r.timings["total"]).timings.items()}},
        "open_loop_python": {**summary([r.timings["total"] for r in ref_open]), "iterations": ref_open[-1].iterations,
                             "cost": ref_open[-1].cost},
    }  # fmt: skip
    row["open_loop"]["ratio_python_over_native"] = row["open_loop_python"]["mean_ms"] / row["open_loop"]["mean_ms"]
    for profile, max_iter in PROFILES.items():
        recorded = closed_loop(scenario, robot, ocp, mpc_native, max_iter, args.duration)
        row[f"closed_loop_{profile}"] = {**summary(recorded.times), "mean_iterations": float(np.mean(recorded.iterations))}
        # the same loop with the preparation phase run between steps: the solve is what remains
        # once the state is measured (feedback latency); prepare_ms is the work moved ahead
        prepared = closed_loop(scenario, robot, ocp, mpc_native, max_iter, args.duration, prepare_ahead=True)
        row[f"closed_loop_{profile}_prepared"] = {
            **summary(prepared.times), "mean_iterations": float(np.mean(prepared.iterations)),
            "prepare_ms": summary(prepared.prepare_times), "prepared_fraction": float(np.mean(np.asarray(prepared.prepare_times) > 0)),
        }  # fmt: skip
        if args.python_duration > 0:
            ref = closed_loop(scenario, robot, ocp, mpc_reference, max_iter, args.python_duration)
            row[f"closed_loop_{profile}_python"] = summary(ref.times)
            row[f"closed_loop_{profile}"]["ratio_python_over_native"] = float(np.mean(ref.times) / np.mean(recorded.times[: len(ref.times)]))
    return row


def table(rows: list[dict]) -> str:
    lines = ["| K | gen s | compile s | case | mean ms | min | median | p99 | max | iters | x Python |", "|" + "---|" * 11]
    for row in rows:
        for case in ("open_loop", "closed_loop_converge", "closed_loop_converge_prepared", "closed_loop_rti", "closed_loop_rti_prepared"):
            r = row[case]
            iters = r.get("iterations", r.get("mean_iterations", float("nan")))
            ratio = r.get("ratio_python_over_native", float("nan"))
            lines.append(
                f"| {row['K']} | {row['generate_s']:.1f} | {row['compile_s']:.1f} | {case} | {r['mean_ms']:.3f} | {r['min_ms']:.3f} "
                f"| {r['median_ms']:.3f} | {r['p99_ms']:.3f} | {r['max_ms']:.3f} | {iters:.1f} | {ratio:.0f} |"
            )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="panda_sphere")
    parser.add_argument("--pairs", default="1,5,12", help="comma-separated K values")
    parser.add_argument("--repeats", type=int, default=50, help="open-loop cold solves per K")
    parser.add_argument("--reference-repeats", type=int, default=3)
    parser.add_argument("--duration", type=float, default=3.0, help="simulated s of closed loop per profile (100 Hz MPC)")
    parser.add_argument("--python-duration", type=float, default=0.3, help="simulated s for the Python reference (0: skip)")
    parser.add_argument("--cache", default=None, help="build cache (default: a fresh temporary one, so compile times are real)")
    parser.add_argument("--out", default="out/bench_solver.json")
    args = parser.parse_args()
    scenario = load(args.scenario)
    robot = load_robot(scenario)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(args.cache) if args.cache else Path(tmp)
        rows = [bench_K(scenario, robot, int(K), args, cache) for K in args.pairs.split(",")]
    report = {"scenario": scenario.name, "args": vars(args), "wall_s": time.perf_counter() - start, "results": rows}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    print(table(rows))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
