"""One campaign task: a (scene, method, setting) closed loop turned into one results row.

A task carries the scene's text, not a path, so that a worker on another machine of a Ray cluster
needs no shared file system: the worker writes it under its own csqp cache (by content) and loads
it from there, so its solver is built once per worker and then found in the content cache.
A task never raises: an exception becomes the row's `error` (type, message and the last frames).
"""

from __future__ import annotations

import os
import platform
import socket
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from csqp.campaign.faults import fault_metrics
from csqp.campaign.methods import CampaignMethod, method
from csqp.cbuild import BUILD_JOBS_VARIABLE, default_cache_dir

SOLVE_BINS_MS = np.logspace(-2, 3, 61)  # 0.01 ms .. 1 s, 12 bins per decade: the solve-time histogram of a row


@dataclass(frozen=True)
class Task:
    task_id: str  # "<scene sha256[:16]>/<method>/eps=<eps>[/duration=<s>][/latency][/faults=<schedule>]"
    scene: str  # file name inside the campaign's scenes/
    scene_sha256: str
    scene_text: str
    method: str
    eps: float | None  # None: the scene's own margin
    duration: float | None  # None: the scene's own duration
    variant: str
    csqp_commit: str
    latency: bool = False  # csqp simulate --latency: each torque reaches the plant after its solve time
    faults: str = ""  # csqp simulate --faults schedule (csqp.campaign.faults.scene_schedule), '' for none

    def header(self) -> dict:
        """The fields that identify this task in its results row (everything but the scene text)."""
        return {k: v for k, v in asdict(self).items() if k != "scene_text"}


def task_id(scene_sha256: str, method_name: str, eps: float | None, duration: float | None, latency: bool = False,
            faults: str = "") -> str:  # fmt: skip
    parts = [scene_sha256, method_name, f"eps={'scene' if eps is None else f'{eps:g}'}"]
    if duration is not None:
        parts.append(f"duration={duration:g}")
    if latency:
        parts.append("latency")
    if faults:
        parts.append(f"faults={faults}")
    return "/".join(parts)


def _scene_file(task: Task) -> Path:
    """The scene written once per worker under the csqp cache, named as in the campaign."""
    directory = default_cache_dir() / "campaign" / "scenes" / task.scene_sha256
    path = directory / task.scene
    if not path.is_file():
        directory.mkdir(parents=True, exist_ok=True)
        partial = directory / f".{task.scene}.{os.getpid()}"
        partial.write_text(task.scene_text)
        partial.replace(path)
    return path


def _anchor_factory(chosen: CampaignMethod):
    from csqp.baselines.crocoddyl_ocp import CrocoddylSolver

    def make(ocp, scenario, robot):
        return CrocoddylSolver(scenario, robot, ocp.K, penalty_weight=chosen.penalty)

    return make


def _time_to_goals(result) -> list[dict]:
    from csqp.report import goal_segments, time_to_reach

    times = time_to_reach(result.log, result.scenario, result.robot)
    return [{"goal": name, "t_start": start, "time_to_reach": seconds}
            for (name, start, _), seconds in zip(goal_segments(result.scenario.simulation), times)]  # fmt: skip


def _row(task: Task, result, solver_id: str, seconds: float) -> dict:
    summary = result.summary
    distances = np.asarray(result.log["true_distances"], dtype=float)  # (T, capsules, obstacles)
    kinds = [type(o.shape).__name__.lower() for o in result.scenario.obstacles]
    by_kind = {kind: float(min(distances[:, :, j].min() for j, k in enumerate(kinds) if k == kind)) for kind in sorted(set(kinds))}
    by_capsule = {c.name: float(distances[:, i, :].min()) for i, c in enumerate(result.robot.capsules)}
    solve_ms = 1e3 * np.asarray(result.log["solve_time"], dtype=float)
    reached = {g["goal"] + f"@{g['t_start']:g}": g["reached"] for g in summary["goals"] if g["complete"]}
    return {
        "eps_used": summary["eps"],
        "min_distance": summary["min_distance_all"],
        "min_distance_pair": summary["min_distance_all_pair"],
        "min_distance_constrained": summary["min_distance_selected"],
        "min_distance_by_obstacle_kind": by_kind,
        "min_distance_by_capsule": by_capsule,
        "time_below_eps_ms": summary["time_below_eps_ms"],
        "max_eps_violation": summary["max_eps_violation"],
        "collided": summary["collided"],  # any of: capsules, collision meshes or the arm itself below 0
        "min_mesh_distance": summary["min_mesh_distance"],  # the URDF collision meshes' convex hulls
        "min_self_distance": summary["min_self_distance"],
        "success": summary["success"],
        "goals_reached": reached,
        "time_to_goals": _time_to_goals(result),
        "solve_ms": summary["solve_time_ms"],
        "solve_histogram": np.histogram(np.clip(solve_ms, SOLVE_BINS_MS[0], SOLVE_BINS_MS[-1]), SOLVE_BINS_MS)[0].tolist(),
        "steps_over_budget": summary["steps_over_budget"],
        "mpc_steps": summary["mpc_steps"],
        "status_counts": summary["status_counts"],
        "fallbacks": summary["configuration"]["fallbacks"],
        "dead_reckoned": summary["configuration"]["dead_reckoned"],
        "sqp_iterations_mean": summary["sqp_iterations_mean"],
        "solver_id": solver_id,
        "setup_s": seconds,
        **fault_metrics(result.log, result.scenario, result.robot),
    }


def _solver_id(solver) -> str:
    """What solved: the generated library's content-keyed build directory, or the back-end's class."""
    library = getattr(getattr(solver, "lib", None), "path", None)
    return library.parent.name if library is not None else type(solver).__name__


def _request(task: Task, chosen: CampaignMethod):
    from csqp.closed_loop import SimulationRequest

    return SimulationRequest(
        scenario=str(_scene_file(task)), variant=task.variant, solver="native" if chosen.needs_anchors else chosen.solver,
        eps=task.eps, penalty=None if chosen.needs_anchors else chosen.penalty, duration=task.duration, animation=False,
        safety=chosen.safety, predictor=chosen.predictor, latency=task.latency, faults=task.faults, observer=chosen.observer,
        hessian=chosen.hessian,
    )  # fmt: skip


def solver_key(task: Task) -> tuple:
    """Tasks with equal keys run the same generated solver (the margin and predictor are runtime inputs)."""
    chosen = method(task.method)
    return (task.scene_sha256, chosen.solver, chosen.safety, chosen.penalty)


def build(task: Task) -> dict:
    """Build (or find in the cache) the solver of a task, one make job per task: the build phase
    runs before any closed loop so that compilers never compete with timed solves."""
    from csqp.closed_loop import prepare

    started = time.perf_counter()
    os.environ[BUILD_JOBS_VARIABLE] = "1"  # this task holds one CPU
    try:
        chosen = method(task.method)
        if chosen.needs_anchors:
            return {"task_id": task.task_id, "status": "skipped", "wall_s": 0.0}
        setup = prepare(_request(task, chosen))
        return {"task_id": task.task_id, "status": "ok", "solver_id": _solver_id(setup.solver), "wall_s": time.perf_counter() - started}
    except Exception as error:  # noqa: BLE001 - the task itself will fail and record the error as its row
        return {"task_id": task.task_id, "status": "error", "error": f"{type(error).__name__}: {error}", "wall_s": time.perf_counter() - started}


def execute(task: Task) -> dict:
    """Run one task; always return its row (status ok, error or skipped)."""
    from csqp.baselines import missing_anchor_packages
    from csqp.closed_loop import run

    started = time.perf_counter()
    os.environ[BUILD_JOBS_VARIABLE] = "1"  # a cache miss here (another machine of a cluster) builds on this task's CPU only
    row = {**task.header(), "host": socket.gethostname(), "pid": os.getpid(),
           "python": platform.python_version()}  # fmt: skip
    try:
        chosen = method(task.method)
        if chosen.needs_anchors and (missing := missing_anchor_packages()):
            return {**row, "status": "skipped", "error": f"{chosen.name} needs {', '.join(missing)} in this interpreter: run the campaign "
                    "from the anchor environment (scripts/setup_anchor_env.sh)", "wall_s": time.perf_counter() - started}  # fmt: skip
        setup: dict[str, float] = {}

        def timed_progress(text: str) -> None:  # the first progress call marks the end of solver setup
            setup.setdefault("s", time.perf_counter() - started)

        factory = _anchor_factory(chosen) if chosen.needs_anchors else None
        result = run(_request(task, chosen), progress=timed_progress, solver_factory=factory)
        row.update(_row(task, result, _solver_id(result.solver), setup.get("s", float("nan"))))
        row["status"], row["error"] = "ok", None
    except Exception as error:  # noqa: BLE001 - a task reports every failure as its row
        frames = traceback.format_exception(type(error), error, error.__traceback__)
        row.update(status="error", error=f"{type(error).__name__}: {error}", traceback="".join(frames[-3:]))
    row["wall_s"] = time.perf_counter() - started
    return row
