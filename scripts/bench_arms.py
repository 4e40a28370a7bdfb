"""Every bundled arm in the same closed loop, one run, one machine, generated C solver.

For each scenario and variant: the true minimum distance to the obstacles and of the arm to itself
(coal, 1 kHz), time below eps, collisions, goals reached, and the solve time per MPC step
(mean / p99 / max as the harness sees it, ctypes call included) with the scenario's K obstacle
pairs and self pairs; plus each arm's capsules (count, how they were made, mean excess volume
over the convex hull of the geometry they cover). Writes benchmarks/arms/arms.json and arms.md.

    scripts/run python scripts/bench_arms.py [--scenarios panda_sphere,ur5_shelf,xarm7_table] [--variants static,...]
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
from csqp.robot_capsules import fitted_capsules  # noqa: E402
from csqp.robot_source import CATALOG  # noqa: E402
from csqp.scenario import load, robot_spec  # noqa: E402


def closed_loop_row(scenario: str, variant: str) -> dict:
    result = run(SimulationRequest(scenario=scenario, variant=variant, animation=False), progress=None)
    s, timing = result.summary, result.summary["solve_time_ms"]
    return {
        "scenario": scenario, "variant": variant, "robot": result.robot.name, "nq": result.robot.nq,
        "K": s["configuration"]["pairs"], "self_pairs": s["configuration"]["self_pairs"],
        "min_true_distance": s["min_distance_selected"], "ms_below_eps": s["time_below_eps_ms"],
        "min_self_distance": s["min_self_distance"], "collided": s["collided"], "success": s["success"],
        "goals_reached": sum(g["reached"] for g in s["goals"] if g["complete"]),
        "goals": sum(g["complete"] for g in s["goals"]),
        "solve_mean_ms": timing["mean"], "solve_p99_ms": timing["p99"], "solve_max_ms": timing["max"],
        "statuses": s["status_counts"],
    }  # fmt: skip


def capsule_row(arm: str) -> dict:
    spec = robot_spec({"example_robot_data_name": arm})
    fits = fitted_capsules(spec.urdf, spec.srdf, spec.locked_joints)
    fitted = [f.excess_volume for f in fits if f.source == "fit"]
    return {
        "arm": arm, "capsules": len(fits), "converted": sum(f.source != "fit" for f in fits), "fitted": len(fitted),
        "mean_excess_volume": float(np.mean(fitted)) if fitted else 0.0, "max_excess_volume": float(max(fitted, default=0.0)),
    }  # fmt: skip


def markdown(loops: list[dict], capsules: list[dict]) -> str:
    lines = ["| scenario | variant | nq | K + self | min true d [cm] | below eps [ms] | min self d [cm] | collided | goals | "
             "solve mean / p99 / max [ms] |", "|---|---|---:|---|---:|---:|---:|---|---|---|"]  # fmt: skip
    for r in loops:
        self_d = f"{100 * r['min_self_distance']:.2f}" if r["min_self_distance"] is not None else "-"
        lines.append(f"| {r['scenario']} | {r['variant']} | {r['nq']} | {r['K']} + {r['self_pairs']} | {100 * r['min_true_distance']:.2f} | "
                     f"{r['ms_below_eps']:.0f} | {self_d} | {'yes' if r['collided'] else 'no'} | {r['goals_reached']} / {r['goals']} | "
                     f"{r['solve_mean_ms']:.2f} / {r['solve_p99_ms']:.2f} / {r['solve_max_ms']:.2f} |")  # fmt: skip
    lines += ["", "| arm | capsules | converted primitives | fitted | excess volume mean / max |", "|---|---:|---:|---:|---|"]
    for r in capsules:
        lines.append(f"| {r['arm']} | {r['capsules']} | {r['converted']} | {r['fitted']} | "
                     f"{100 * r['mean_excess_volume']:.0f} % / {100 * r['max_excess_volume']:.0f} % |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", default="panda_sphere,ur5_shelf,xarm7_table")
    parser.add_argument("--variants", default="static,moving_obstacle,ee_push")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "arms"))
    args = parser.parse_args()
    loops = []
    for scenario in args.scenarios.split(","):
        for variant in args.variants.split(","):
            if variant in load(scenario).variants:
                print(f"{scenario} / {variant} ...", flush=True)
                loops.append(closed_loop_row(scenario, variant))
    capsules = [capsule_row(arm) for arm in sorted(CATALOG)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "arms.json").write_text(json.dumps({"closed_loop": loops, "capsules": capsules}, indent=1))
    (out / "arms.md").write_text(markdown(loops, capsules))
    print(markdown(loops, capsules))


if __name__ == "__main__":
    main()
