"""Safety forms side by side: node-only (the paper / CSQP), sampled and swept rows, each with the
obstacle predictor, on the public variants. One run, one machine, generated C solver.

Reports per run the true minimum distance (coal, 1 kHz), the time below eps and below eps - 1 mm,
collisions, the time to reach each goal, and the solve time per MPC step (mean / p99 / max, as
the harness sees it); writes docs/results/safety/safety.json and safety.md. Every run is in the
latency-aware mode (`csqp simulate --latency`: each torque reaches the plant after its measured
solve time, budget 0.8 x the MPC period) unless --no-latency.

    scripts/run python scripts/bench_safety.py [--variants static,moving_obstacle,ee_push] [--no-latency]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from csqp.closed_loop import SimulationRequest, simulate
from csqp.report import load_log, time_to_reach
from csqp.robot import load_robot
from csqp.scenario import load

FORMS = {  # label: (safety, samples, predictor, robust margin [m], disturbance observer)
    "nodes, held obstacles (the paper, CSQP)": ("nodes", 1, "static", 0.0, False),
    "nodes, predicted": ("nodes", 1, "velocity", 0.0, False),
    "sampled x2, predicted": ("sampled", 2, "velocity", 0.0, False),
    "swept, predicted": ("swept", 1, "velocity", 0.0, False),
    "swept, predicted, robust margin 1 cm": ("swept", 1, "velocity", 0.01, False),
    "swept, predicted, observer (default)": ("swept", 1, "velocity", 0.0, True),
}


def run_one(scenario: str, variant: str, label: str, out: Path, latency: bool) -> dict:
    safety, samples, predictor, margin, observer = FORMS[label]
    directory = out / f"{safety}{samples}_{predictor}_{margin:g}{'_observer' if observer else ''}_{variant}"
    request = SimulationRequest(scenario=scenario, variant=variant, safety=safety, safety_samples=samples, predictor=predictor,
                                out=directory, animation=False, latency=latency, robust_margin=margin, observer=observer)  # fmt: skip
    summary = simulate(request, progress=None)
    log = load_log(directory / "log.npz")
    sc = load(scenario)
    eps = summary["eps"]
    d = log["true_distances"].min(axis=(1, 2))
    ms = 1e3 * sc.simulation.sim_dt
    timing = summary["solve_time_ms"]
    return {
        "form": label, "variant": variant, "min_true_distance": float(d.min()),
        "ms_below_eps": float(ms * np.sum(d < eps)), "ms_below_eps_minus_1mm": float(ms * np.sum(d < eps - 1e-3)),
        "collided": bool(summary["collided"]), "success": bool(summary["success"]),
        "time_to_reach_s": time_to_reach(log, sc.with_variant(variant), load_robot(sc), sc.simulation.success_position_tol),
        "solve_mean_ms": timing["mean"], "solve_p99_ms": timing["p99"], "solve_max_ms": timing["max"],
        "statuses": summary["status_counts"], "latency": latency, "latency_ms": summary.get("latency_ms"),
        "skipped_updates": summary.get("skipped_updates", 0), "first_interval": summary.get("first_interval"),
    }  # fmt: skip


def table(rows: list[dict]) -> str:
    lines = ["| variant | form | min true d [cm] | below eps [ms] | below eps-1mm [ms] | collided | reach [s] | solve mean / p99 / max [ms] |",
             "|---|---|---:|---:|---:|---|---|---|"]  # fmt: skip
    for r in rows:
        reach = ", ".join("-" if v is None else f"{v:.2f}" for v in r["time_to_reach_s"])
        lines.append(f"| {r['variant']} | {r['form']} | {100 * r['min_true_distance']:.2f} | {r['ms_below_eps']:.0f} | "
                     f"{r['ms_below_eps_minus_1mm']:.0f} | {'yes' if r['collided'] else 'no'} | {reach} | "
                     f"{r['solve_mean_ms']:.2f} / {r['solve_p99_ms']:.2f} / {r['solve_max_ms']:.2f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="panda_sphere")
    parser.add_argument("--variants", default="static,moving_obstacle,ee_push")
    parser.add_argument("--out", type=Path, default=Path("docs/results/safety"))
    parser.add_argument("--no-latency", action="store_true", help="apply each torque at once (no solve delay)")
    args = parser.parse_args()
    rows = []
    for variant in args.variants.split(","):
        for label in FORMS:
            print(f"{variant}: {label} ...", flush=True)
            rows.append(run_one(args.scenario, variant, label, Path("out/safety"), not args.no_latency))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "safety.json").write_text(json.dumps(rows, indent=1))
    (args.out / "safety.md").write_text(table(rows))
    print(table(rows))


if __name__ == "__main__":
    main()
