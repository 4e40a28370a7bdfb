"""How far past its budget a generated solve runs (the solver's own t_total, not the harness's).

Replays the measured states of a closed loop (a `csqp simulate` log.npz, every MPC period) through
the generated K-pair solver of panda_sphere with a fixed budget, warm-starting each solve from the
previous plan shifted by one period, and prints the statuses and the overshoot (t_total - budget) of
the solves the budget stopped: median / p99 / max. Preemption by other processes shows up in the
maximum; run it twice.

    scripts/run python scripts/bench_deadline.py out/panda_sphere_ee_push/log.npz --budget 0.0005
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from csqp.native import native_solver  # noqa: E402
from csqp.ocp import OCP, OcpOptions  # noqa: E402
from csqp.replay import replay  # noqa: E402
from csqp.robot import load_robot  # noqa: E402
from csqp.scenario import BENCHMARK_SCENARIO, load  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", help="log.npz of a closed loop")
    parser.add_argument("--budget", type=float, default=0.0005, help="s per solve")
    parser.add_argument("--pairs", type=int, default=5)
    args = parser.parse_args()
    scenario = load(BENCHMARK_SCENARIO)
    ocp = OCP(scenario, load_robot(scenario), OcpOptions(K=args.pairs))
    solver = native_solver(ocp)
    over, statuses = [], {}
    for _, result in replay(args.log, scenario, ocp, lambda step: solver.solve(
            step.x0, step.params, step.warm_start, max_iter=10, time_budget=args.budget)):
        statuses[result.status.value] = statuses.get(result.status.value, 0) + 1
        if result.status.value == "time_budget":
            over.append(result.timings["total"] - args.budget)
    over_ms = np.array(over) * 1e3
    print(f"K = {args.pairs}, budget {args.budget * 1e3:g} ms: statuses {statuses}")
    if over_ms.size:
        print(f"overshoot of the {over_ms.size} stopped solves [ms]: median {np.median(over_ms):.3f}  "
              f"p99 {np.percentile(over_ms, 99):.3f}  max {over_ms.max():.3f}")


if __name__ == "__main__":
    main()
