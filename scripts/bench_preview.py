"""Goal preview on and off, side by side in one run (csqp simulate --preview S), generated C solver.

For each variant: the switch steps' SQP / QP iterations and solve time, the largest solve time,
the busiest period (solve + preview), the preview's own cost, and what the loop achieved (min
true distance, ms below eps, goals reached, final position errors). Writes
benchmarks/preview/preview.json and preview.md.

    scripts/run python scripts/bench_preview.py [--scenario panda_sphere] [--preview 0.3]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from csqp.closed_loop import SimulationRequest, run  # noqa: E402


def row(scenario: str, variant: str, preview: float) -> dict:
    result = run(SimulationRequest(scenario=scenario, variant=variant, animation=False, preview=preview), progress=None)
    log, s = result.log, result.summary
    t = np.asarray(log["t_mpc"])
    period = result.scenario.simulation.switch_period
    switches = [k for k in range(len(t)) if t[k] > 0 and abs(t[k] / period - round(t[k] / period)) < 1e-9]
    return {
        "variant": variant, "preview_s": preview,
        "switch_steps": [{"t": float(t[k]), "sqp": int(log["sqp_iterations"][k]), "qp": int(log["qp_iterations"][k]),
                          "solve_ms": float(1e3 * log["solve_time"][k])} for k in switches],
        "solve_max_ms": s["solve_time_ms"]["max"], "solve_mean_ms": s["solve_time_ms"]["mean"], "solve_p99_ms": s["solve_time_ms"]["p99"],
        "busiest_period_ms": s["max_compute_per_period_ms"], "preview_ms": s["preview_time_ms"],
        "min_true_distance": s["min_distance_selected"], "ms_below_eps": s["time_below_eps_ms"],
        "goals_reached": sum(g["reached"] for g in s["goals"] if g["complete"]),
        "position_errors_cm": [round(100 * g["position_error"], 3) for g in s["goals"] if g["complete"]],
    }  # fmt: skip


def markdown(rows: list[dict]) -> str:
    lines = ["| variant | preview | switch steps: SQP / QP it., solve [ms] | solve mean / p99 / max [ms] | busiest period [ms] | "
             "min true d [cm] | below eps [ms] | goals (errors cm) |", "|---|---|---|---|---:|---:|---:|---|"]  # fmt: skip
    for r in rows:
        switches = "; ".join(f"{s['sqp']} / {s['qp']}, {s['solve_ms']:.2f}" for s in r["switch_steps"])
        lines.append(f"| {r['variant']} | {r['preview_s']:g} s | {switches} | {r['solve_mean_ms']:.2f} / {r['solve_p99_ms']:.2f} / "
                     f"{r['solve_max_ms']:.2f} | {r['busiest_period_ms']:.2f} | {100 * r['min_true_distance']:.2f} | {r['ms_below_eps']:.0f} | "
                     f"{r['goals_reached']} ({', '.join(f'{e:.2f}' for e in r['position_errors_cm'])}) |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="panda_sphere")
    parser.add_argument("--variants", default="static,moving_obstacle,ee_push")
    parser.add_argument("--preview", type=float, default=0.3)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "preview"))
    args = parser.parse_args()
    rows = []
    for variant in args.variants.split(","):
        for preview in (0.0, args.preview):  # side by side, alternating
            print(f"{variant} preview {preview:g} s ...", flush=True)
            rows.append(row(args.scenario, variant, preview))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "preview.json").write_text(json.dumps(rows, indent=1))
    (out / "preview.md").write_text(markdown(rows))
    print(markdown(rows))


if __name__ == "__main__":
    main()
