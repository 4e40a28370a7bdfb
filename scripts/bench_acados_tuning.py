"""Which HPIPM mode and QP warm start the tuned acados rows of `csqp bench` use.

Runs acados (node rows, SQP, converge profile) through the same closed loop as `csqp bench`, once
per configuration (HPIPM mode BALANCE / SPEED x QP warm start 0 / 1 / 2), in interleaved passes,
and reports the per-step minimum over passes (mean and p99 of acados' time_tot) with the mean
SQP / QP iterations and the minimum true distance. The partial condensing horizon is swept by
`csqp bench` itself. Needs the acados environment (scripts/setup_acados_env.sh, ACADOS_SOURCE_DIR).

    .venv-anchor/bin/python scripts/bench_acados_tuning.py --out benchmarks/acados/tuning.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from csqp import bench
from csqp.baselines.acados_ocp import AcadosSettings, AcadosSolver
from csqp.ocp import OCP, OcpOptions
from csqp.robot import load_robot
from csqp.scenario import BENCHMARK_SCENARIO, load

CONFIGURATIONS = {
    f"{mode.lower()}_warm{warm}": AcadosSettings(hpipm_mode=mode, qp_warm_start=warm)
    for mode in ("BALANCE", "SPEED")
    for warm in (0, 1, 2)
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default=BENCHMARK_SCENARIO)
    parser.add_argument("--variant", default="static")
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--duration", type=float, default=4.0, help="simulated s per run")
    parser.add_argument("--passes", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/acados/tuning.json"))
    args = parser.parse_args()
    scenario = load(args.scenario)
    robot = load_robot(scenario)
    ocp = OCP(scenario, robot, OcpOptions(K=args.pairs, safety="nodes"))
    steps: dict[str, list[np.ndarray]] = {name: [] for name in CONFIGURATIONS}
    outcome = {}
    for p in range(args.passes):
        for name, settings in CONFIGURATIONS.items():
            method = bench.Method(name, "converge", lambda o, s, r, K, settings=settings: AcadosSolver(o, settings), "acados", safety="nodes")
            times, _, _, summary, _ = bench._run_once(method, ocp, scenario, robot, args.variant, args.duration)
            steps[name].append(times)
            outcome[name] = {"sqp_iterations_mean": summary["sqp_iterations_mean"], "qp_iterations_mean": summary["qp_iterations_mean"],
                             "min_true_distance_m": summary["min_distance_all"]}  # fmt: skip
            print(f"pass {p + 1} {name:14s} mean {1e3 * times.mean():.3f} ms", file=sys.stderr, flush=True)
    rows = {}
    for name, runs in steps.items():
        ms = 1e3 * np.min(np.stack(runs), axis=0)
        rows[name] = {"mean_ms": float(ms.mean()), "p99_ms": float(np.percentile(ms, 99)), **outcome[name]}
        print(f"{name:14s} mean {rows[name]['mean_ms']:.3f}  p99 {rows[name]['p99_ms']:.3f} ms  "
              f"SQP {outcome[name]['sqp_iterations_mean']:.2f}  QP {outcome[name]['qp_iterations_mean']:.1f}")  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": " ".join(sys.argv), "variant": args.variant, "K": args.pairs,
                                    "duration_s": args.duration, "passes": args.passes, "environment": bench.environment(),
                                    "results": rows}, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
