"""Hard constraint vs quadratic-barrier penalty (W = 10, 100) at eps = 0.005 and 0.05: paper Fig. 4/5.

Runs the closed loop for each configuration on the bundled scenario, then draws the minimum true
distance over the constrained pairs (Fig. 4 analogue) and the end-effector distance to the active
goal (Fig. 5 analogue), and writes a table (markdown + JSON).

    scripts/run python scripts/reproduce_paper.py --out out/paper [--duration 12] [--solver python]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from csqp.closed_loop import SimulationRequest, simulate  # noqa: E402
from csqp.mpc import goal_index  # noqa: E402
from csqp.report import ee_poses, load_log, time_to_reach  # noqa: E402
from csqp.robot import load_robot  # noqa: E402
from csqp.scenario import load  # noqa: E402

CONFIGURATIONS = [(eps, penalty) for eps in (0.005, 0.05) for penalty in (None, 10.0, 100.0)]


def label(eps: float, penalty: float | None) -> str:
    return f"{'hard' if penalty is None else f'penalty W={penalty:g}'}, eps={eps:g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="panda_sphere")
    parser.add_argument("--out", type=Path, default=Path("out/paper"))
    parser.add_argument("--duration", type=float, default=None)
    parser.add_argument("--solver", default="python", choices=("python", "native"))
    args = parser.parse_args()
    scenario = load(args.scenario)
    robot = load_robot(scenario)
    rows, logs = [], {}
    for eps, penalty in CONFIGURATIONS:
        name = label(eps, penalty)
        print(f"== {name}", flush=True)
        out = args.out / f"eps{eps:g}_{'hard' if penalty is None else f'W{penalty:g}'}"
        request = SimulationRequest(scenario=args.scenario, solver=args.solver, eps=eps, penalty=penalty,
                                    duration=args.duration, out=out, animation=False)  # fmt: skip
        summary = simulate(request)
        logs[name] = load_log(out / "log.npz")
        pairs = scenario.collision_pairs()
        rows.append({
            "configuration": name, "eps": eps, "penalty": penalty,
            "min_distance_cm": 100 * summary["min_distance_selected"],
            "collided": summary["collided"], "time_below_eps_ms": summary["time_below_eps_ms"],
            "time_to_reach_s": time_to_reach(logs[name], scenario, robot, scenario.simulation.success_position_tol),
            "solve_time_mean_ms": summary["solve_time_ms"]["mean"], "success": summary["success"], "pairs": len(pairs),
        })  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "paper_table.json").write_text(json.dumps(rows, indent=1))
    lines = ["| configuration | min distance [cm] | collided | below eps [ms] | time to reach goals [s] | mean solve [ms] |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        reach = ", ".join("-" if v is None else f"{v:.2f}" for v in r["time_to_reach_s"])
        lines.append(f"| {r['configuration']} | {r['min_distance_cm']:.2f} | {r['collided']} | {r['time_below_eps_ms']:.0f} | "
                     f"{reach} | {r['solve_time_mean_ms']:.2f} |")  # fmt: skip
    (args.out / "paper_table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    _figures(logs, scenario, robot, args.out)


def _figures(logs: dict, scenario, robot, out: Path) -> None:
    pairs = scenario.collision_pairs()
    fig = Figure(figsize=(10, 7))
    axes = fig.subplots(2, 1, sharex=True)
    for ax, eps in zip(axes, (0.005, 0.05)):
        for name, log in logs.items():
            if f"eps={eps:g}" not in name:
                continue
            selected = np.min([log["true_distances"][:, i, j] for i, j in pairs], axis=0)
            ax.plot(log["t"], selected, label=name.split(",")[0])
        ax.axhline(eps, color="r", ls="--", label=f"eps = {eps:g} m")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_ylabel("min true distance [m]")
        ax.set_ylim(-0.1, 0.3)
        ax.legend(loc="upper right", fontsize=8)
        ax.set_title(f"hard constraint vs penalty, eps = {eps:g} m (paper Fig. 4)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(out / "fig4_min_distance.png", dpi=110)

    fig = Figure(figsize=(10, 4))
    ax = fig.subplots()
    for name, log in logs.items():
        positions, _ = ee_poses(robot, log["q"][::10])
        goals = np.array([scenario.goals[goal_index(scenario, tk)].translation for tk in log["t"][::10]])
        ax.plot(log["t"][::10], np.linalg.norm(positions - goals, axis=1), label=name)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("end effector to active goal [m]")
    ax.set_title("distance to the goal (paper Fig. 5)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig5_goal_distance.png", dpi=110)


if __name__ == "__main__":
    main()
