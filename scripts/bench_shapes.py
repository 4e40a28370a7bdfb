#!/usr/bin/env python
"""Generated-solver cost with box, cylinder and ellipsoid obstacles against the same scene with spheres.

Shapes (`--shapes`, each optionally `@coal` to force coal's external): `scene` is the scenario as
it is; `sphere` turns every obstacle into its enclosing sphere (spheres stay); `box`, `cylinder`,
`ellipsoid` replace each sphere by that shape inscribed in it (a cube, a cylinder and an ellipsoid
touching the sphere from inside). So the `sphere` row is the enclosing-sphere scene of every other
row, for the default scene (spheres) as for colmpc's (ellipsoids). Every shape runs the same closed loop (same variant,
K, safety form, profile, 1 kHz simulator) through the generated C solver, with the iterative
SX distance forms (`closed_form`) and with coal through its external (`coal`). Runs interleave
(pass -> shape) and step times are minima over passes. Reported per shape: solve time per MPC
step, time per SQP iteration (the solver's own timer, total / iterations, per step), the split
into derivatives / QP / line search, iterations, and the true minimum distance (coal, 1 kHz).

    .venv/bin/python scripts/bench_shapes.py [--variant static] [--pairs 5] [--passes 2] [--out benchmarks/shapes]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from csqp import report  # noqa: E402
from csqp.bench import environment  # noqa: E402
from csqp.closed_loop import make_solver  # noqa: E402
from csqp.constraints import DEFAULT_SAFETY  # noqa: E402
from csqp.harness import run_closed_loop  # noqa: E402
from csqp.mpc import MpcController  # noqa: E402
from csqp.ocp import OCP, OcpOptions  # noqa: E402
from csqp.robot import load_robot  # noqa: E402
from csqp.scenario import BENCHMARK_SCENARIO, load, resolve  # noqa: E402
from csqp.shapes import SHAPES, shape_fields  # noqa: E402


def enclosing_sphere(obstacle: dict) -> dict:
    """The smallest sphere about the obstacle's centre that contains it (`Shape.bounding_radius`)."""
    if obstacle["type"] == "sphere":
        return obstacle
    kind = SHAPES.get(obstacle["type"])
    if not hasattr(kind, "bounding_radius"):
        raise ValueError(f"no enclosing sphere for a {obstacle['type']}")
    shape = kind(**{name: (tuple(obstacle[name]) if size == 3 else obstacle[name]) for name, size in shape_fields(kind).items()})
    keep = {k: v for k, v in obstacle.items() if k in ("name", "center", "motion")}
    return {**keep, "type": "sphere", "radius": shape.bounding_radius}


def inscribed(obstacle: dict, kind: str) -> dict:
    """The sphere obstacle replaced by a `kind` that the sphere encloses (touching it)."""
    if obstacle["type"] != "sphere":
        return obstacle
    r = float(obstacle["radius"])
    out = {k: v for k, v in obstacle.items() if k != "radius"}
    if kind == "box":  # a cube whose corners touch the sphere
        out.update(type="box", size=[2 * r / math.sqrt(3)] * 3)
    elif kind == "cylinder":  # radius = half length: the rims touch the sphere
        out.update(type="cylinder", radius=r / math.sqrt(2), length=2 * r / math.sqrt(2))
    elif kind == "ellipsoid":
        out.update(type="ellipsoid", radii=[r, 0.75 * r, 0.5 * r])
    else:
        raise ValueError(kind)
    out.setdefault("rpy", [0.3, 0.2, 0.1])
    return out


def shape_scenario(base: Path, kind: str, directory: Path) -> Path:
    data = json.loads(base.read_text())
    data["name"] = f"{data['name']}_{kind}"
    if kind == "sphere":
        data["obstacles"] = [enclosing_sphere(o) for o in data["obstacles"]]
    elif kind != "scene":
        data["obstacles"] = [inscribed(o, kind) for o in data["obstacles"]]
    path = directory / f"{data['name']}.json"
    path.write_text(json.dumps(data, indent=1))
    return path


class Recorder:
    """Wraps a solver; keeps the solver's own timings and iterations of every call."""

    def __init__(self, solver):
        self.solver, self.rows = solver, []

    def solve(self, x0, params, warm_start=None, max_iter=None, time_budget=None):
        result = self.solver.solve(x0, params, warm_start, max_iter, time_budget)
        t = result.timings
        self.rows.append([t.get("total", np.nan), t.get("derivatives", np.nan), t.get("qp", np.nan), t.get("line_search", np.nan),
                          result.iterations, result.qp_iterations])  # fmt: skip
        return result


def stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"min": float(v.min()), "median": float(np.median(v)), "mean": float(v.mean()), "p99": float(np.percentile(v, 99)), "max": float(v.max())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenario", nargs="?", default=BENCHMARK_SCENARIO)
    parser.add_argument("--variant", default="static")
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--safety", default=DEFAULT_SAFETY)
    parser.add_argument("--profile", default="converge")
    parser.add_argument("--duration", type=float, default=None)
    parser.add_argument("--passes", type=int, default=2)
    parser.add_argument("--shapes", default="sphere,box,cylinder,ellipsoid,box@coal,ellipsoid@coal")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "shapes")
    args = parser.parse_args()

    work = Path(tempfile.mkdtemp(prefix="bench_shapes_"))
    base = resolve(args.scenario)
    cases = []
    for label in args.shapes.split(","):
        kind, _, backend = label.partition("@")
        scenario = load(shape_scenario(base, kind, work))
        robot = load_robot(scenario)
        ocp = OCP(scenario, robot, OcpOptions(K=args.pairs, safety=args.safety, distance_backend=backend or "auto"))
        print(f"[{label}] building the generated solver ({', '.join(sorted({p.backend for p in ocp.pairs}))} pairs)", file=sys.stderr)
        tic = time.perf_counter()
        solver = make_solver(ocp, "native", scenario.solver.sqp_termination_tolerance)
        cases.append({"label": label, "scenario": scenario, "robot": robot, "ocp": ocp, "solver": solver, "build_s": time.perf_counter() - tic, "passes": []})

    for p in range(args.passes):
        for case in cases:
            scenario, ocp = case["scenario"], case["ocp"]
            recorder = Recorder(case["solver"])
            controller = MpcController(ocp, recorder, scenario.solver.profiles[args.profile], None, scenario.ocp.eps)
            tic = time.perf_counter()
            log = run_closed_loop(scenario, case["robot"], controller, args.variant, args.duration)
            rows = np.asarray(recorder.rows[1:])  # the first call is the initial solve
            case["passes"].append(rows)
            if p == 0:
                case["summary"] = report.summarize(log, scenario.with_variant(args.variant), case["robot"], scenario.collision_pairs(ocp.K), scenario.ocp.eps)
            print(f"pass {p} {case['label']}: {len(rows)} steps in {time.perf_counter() - tic:.1f} s, "
                  f"mean solve {1e3 * rows[:, 0].mean():.2f} ms", file=sys.stderr)  # fmt: skip

    results = []
    reference = None
    for case in cases:
        n = min(len(r) for r in case["passes"])
        stacked = np.stack([r[:n] for r in case["passes"]])
        best = stacked[np.argmin(stacked[:, :, 0], axis=0), np.arange(n)]  # each step's least-disturbed pass
        iterations = np.maximum(best[:, 4], 1)
        per_iteration = best[:, 0] / iterations
        entry = {
            "shape": case["label"],
            "backends": sorted({p.backend for p in case["ocp"].pairs}),
            "steps": n,
            "solve_ms": stats(1e3 * best[:, 0]),
            "per_sqp_iteration_ms": stats(1e3 * per_iteration),
            "derivatives_per_iteration_ms": float(1e3 * np.mean(best[:, 1] / iterations)),
            "qp_per_iteration_ms": float(1e3 * np.mean(best[:, 2] / iterations)),
            "line_search_per_iteration_ms": float(1e3 * np.mean(best[:, 3] / iterations)),
            "sqp_iterations_mean": float(best[:, 4].mean()),
            "qp_iterations_mean": float(best[:, 5].mean()),
            "steps_over_10ms": int((best[:, 0] > 0.010).sum()),
            "min_true_distance_m": case["summary"]["min_distance_all"],
            "time_below_eps_ms": case["summary"]["time_below_eps_ms"],
            "collided": case["summary"]["collided"],
            "build_s": case["build_s"],
        }
        if case["label"] == "sphere":
            reference = entry
        results.append(entry)
    for entry in results:
        if reference is not None:
            entry["per_iteration_ratio_to_sphere"] = entry["per_sqp_iteration_ms"]["mean"] / reference["per_sqp_iteration_ms"]["mean"]
            entry["solve_ratio_to_sphere"] = entry["solve_ms"]["mean"] / reference["solve_ms"]["mean"]

    args.out.mkdir(parents=True, exist_ok=True)
    command = " ".join(["scripts/bench_shapes.py", *sys.argv[1:]])
    record = {"command": command, "scenario": args.scenario, "variant": args.variant, "K": args.pairs, "safety": args.safety,
              "profile": args.profile, "passes": args.passes, "environment": environment(), "results": results}  # fmt: skip
    (args.out / "shapes.json").write_text(json.dumps(record, indent=1) + "\n")
    lines = [
        f"# Obstacle shapes: `{command}`", "",
        f"{args.scenario}, variant {args.variant}, K = {args.pairs}, {args.safety} rows, profile {args.profile}; "
        f"step times are minima over {args.passes} interleaved passes (the solver's own timer).", "",
        "| shape | pairs | solve mean / p99 / max [ms] | per SQP iteration mean / p99 [ms] | derivatives / QP / line search per iteration [ms] | SQP / QP it. | > 10 ms | per it. / solve vs sphere | min distance [cm] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for e in results:
        s, it = e["solve_ms"], e["per_sqp_iteration_ms"]
        lines.append(
            f"| {e['shape']} | {'+'.join(e['backends'])} | {s['mean']:.2f} / {s['p99']:.2f} / {s['max']:.2f} | {it['mean']:.3f} / {it['p99']:.3f} | "
            f"{e['derivatives_per_iteration_ms']:.3f} / {e['qp_per_iteration_ms']:.3f} / {e['line_search_per_iteration_ms']:.3f} | "
            f"{e['sqp_iterations_mean']:.2f} / {e['qp_iterations_mean']:.1f} | {e['steps_over_10ms']} | "
            f"{e.get('per_iteration_ratio_to_sphere', float('nan')):.2f} / {e.get('solve_ratio_to_sphere', float('nan')):.2f} | {100 * e['min_true_distance_m']:.2f} |"
        )  # fmt: skip
    (args.out / "shapes.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
