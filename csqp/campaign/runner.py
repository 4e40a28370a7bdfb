"""`csqp campaign run`: every (scene, method, margin) task of a campaign directory, on Ray.

By default a local Ray is started for the run with `workers` CPUs (all cores); `address` joins an
existing cluster instead ("auto", or "HOST:PORT"). Each task takes one CPU. Finished tasks (any
status) are skipped when the same command runs again; rows are stored as they arrive. Scenes are
validated on the driver first: a malformed one gives error rows naming its file and field without
costing a worker. Each invocation appends its totals (wall time, worker utilisation, Ray start-up)
to `runs.jsonl`, the figures behind the campaign's scaling and overhead numbers.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from csqp.campaign.methods import CampaignMethod
from csqp.campaign.scenes import VARIANT
from csqp.campaign.store import ResultsStore
from csqp.campaign.tasks import Task, build, execute, solver_key, task_id
from csqp.scenario import ScenarioError, load

OBJECT_STORE_BYTES = 200 * 1024**2  # tasks and rows are small; keeps Ray within a container's /dev/shm
RUNS = "runs.jsonl"


def csqp_commit() -> str:
    """The checkout's commit (with '+dirty' for local changes), or the package version outside git."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, check=True).stdout.strip()
        return commit + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        from importlib import metadata

        return f"csqp {metadata.version('csqp')}"


def scene_files(directory: Path, limit: int | None = None) -> list[Path]:
    """The campaign's scene files in name order; the first `limit` of them if given."""
    scenes = sorted((Path(directory) / "scenes").glob("*.json")) + sorted((Path(directory) / "scenes").glob("*.yaml"))
    if not scenes:
        raise ValueError(f"{directory}: no scenes/*.json (make them with: csqp campaign generate -o {directory})")
    if limit is not None and limit < 1:
        raise ValueError("--scenes must be >= 1")
    return scenes[:limit]


def plan_tasks(directory: Path, methods: list[CampaignMethod], eps_values: list[float | None], duration: float | None,
               limit: int | None = None, latency: bool = False, faults: list[str] | None = None) -> tuple[list[Task], list[dict]]:  # fmt: skip
    """All tasks of the campaign (per scene, method, margin and fault: a kind drawn per scene or a
    full schedule, csqp.campaign.faults.scene_schedule), and error rows for the tasks of scenes
    that do not load."""
    from csqp.campaign.faults import scene_schedule
    from csqp.campaign.scenes import content_hash

    commit = csqp_commit()
    tasks, invalid = [], []
    for path in scene_files(directory, limit):
        sha, text = content_hash(path), path.read_text(errors="replace")
        problem = None
        try:
            scenario = load(path)
            if VARIANT not in scenario.variants:
                problem = f"{path}: variants: has no '{VARIANT}' variant (campaign scenes run in it)"
        except ScenarioError as error:
            problem = str(error)
        for chosen, eps, item in itertools.product(methods, eps_values, faults or [""]):
            schedule = scene_schedule(item, sha)
            task = Task(task_id(sha, chosen.name, eps, duration, latency, schedule), path.name, sha, text, chosen.name, eps, duration,
                        VARIANT, commit, latency, schedule)  # fmt: skip
            if problem is None:
                tasks.append(task)
            else:
                invalid.append({**task.header(), "status": "error", "error": f"ScenarioError: {problem}", "wall_s": 0.0})
    return tasks, invalid


@dataclass
class Tally:
    """Running totals shown on the progress line and returned at the end."""

    total: int
    skipped_finished: int
    done: int = 0
    failed: int = 0
    collisions: int = 0
    below_eps: int = 0
    worst: float = float("inf")
    busy_s: float = 0.0

    def add(self, row: dict) -> None:
        self.done += 1
        self.busy_s += float(row.get("wall_s") or 0.0)
        if row.get("status") == "error":
            self.failed += 1
        if row.get("status") == "ok":
            self.collisions += bool(row["collided"])
            self.below_eps += row["time_below_eps_ms"] > 0
            self.worst = min(self.worst, row["min_distance"])

    def line(self, running: int, elapsed: float) -> str:
        remaining = self.total - self.done
        eta = f"{elapsed / self.done * remaining:5.0f} s" if self.done else "    ?"
        worst = f"{100 * self.worst:.2f} cm" if self.worst < float("inf") else "-"
        return (f"\rtasks {self.done}/{self.total} done, {running} running, {self.failed} failed, ETA {eta} | "
                f"collisions {self.collisions}, below eps {self.below_eps}, worst min distance {worst}   ")  # fmt: skip


def _start_ray(workers: int | None, address: str | None) -> float:
    import ray

    started = time.perf_counter()
    if address:
        ray.init(address=address, log_to_driver=False, logging_level=logging.ERROR)
    else:
        ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                 logging_level=logging.ERROR, object_store_memory=OBJECT_STORE_BYTES)  # fmt: skip
    return time.perf_counter() - started


def run_campaign(
    directory: Path,
    methods: list[CampaignMethod],
    eps_values: list[float | None] | None = None,
    duration: float | None = None,
    workers: int | None = None,
    address: str | None = None,
    progress: Callable[[str], None] | None = None,
    scenes: int | None = None,
    latency: bool = False,
    faults: list[str] | None = None,
) -> Tally:
    """Run the campaign's unfinished tasks (of its first `scenes` scenes if given, once per fault
    schedule of `faults`: csqp simulate --faults specs, '' for none); return this invocation's tally."""
    directory = Path(directory)
    if workers is not None and workers < 1:
        raise ValueError("--workers must be >= 1")
    store = ResultsStore(directory)
    tasks, invalid = plan_tasks(directory, methods, eps_values or [None], duration, scenes, latency, faults)
    finished = store.finished()
    todo = [t for t in tasks if t.task_id not in finished]
    planned = {t.task_id for t in tasks} | {r["task_id"] for r in invalid}
    tally = Tally(total=len(planned - finished), skipped_finished=len(planned & finished))
    for row in invalid:
        if row["task_id"] not in finished:
            store.append(row)
            tally.add(row)
            if progress:
                progress(f"\n{row['error']}\n")
    if not todo:
        return tally
    import ray

    ray_start_s = _start_ray(workers, address)
    capacity = int(ray.cluster_resources().get("CPU", 1))
    started, build_phase = time.perf_counter(), None
    try:
        build_phase = _build_phase(todo, progress)
        remote = ray.remote(num_cpus=1, max_retries=0)(execute)
        loop_started = time.perf_counter()
        pending = {remote.remote(task): task for task in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                task = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except Exception as error:  # noqa: BLE001 - a crashed worker is a row too
                    row = {**task.header(), "status": "error",
                           "error": f"{type(error).__name__}: {error}".splitlines()[0], "wall_s": 0.0}  # fmt: skip
                store.append(row)
                tally.add(row)
            if progress:
                progress(tally.line(min(len(pending), capacity), time.perf_counter() - loop_started))
    finally:
        _record_run(directory, tally, time.perf_counter() - started, capacity, ray_start_s, address, build_phase)
        ray.shutdown()  # a Ctrl-C lands here too: running tasks end with the local Ray, rows so far are stored
    if progress:
        progress("\n")
    return tally


def _build_phase(todo: list[Task], progress: Callable[[str], None] | None) -> dict:
    """One build task per distinct solver, all finished before the first closed loop starts."""
    import ray

    first: dict[tuple, Task] = {}
    for task in todo:
        first.setdefault(solver_key(task), task)
    remote = ray.remote(num_cpus=1, max_retries=0)(build)
    started = time.perf_counter()
    pending, task_s, done = [remote.remote(task) for task in first.values()], 0.0, 0
    while pending:
        ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
        for ref in ready:
            try:
                task_s += float(ray.get(ref)["wall_s"])
            except Exception:  # noqa: BLE001 - the closed-loop task of that solver records the failure
                pass
            done += 1
        if progress:
            progress(f"\rsolvers {done}/{len(first)} built or found in the cache ({time.perf_counter() - started:.0f} s)   ")
    if progress and first:
        progress("\n")
    return {"solvers": len(first), "wall_s": time.perf_counter() - started, "task_s": task_s}


def _record_run(directory: Path, tally: Tally, elapsed: float, capacity: int, ray_start_s: float, address: str | None,
                build: dict | None) -> None:  # fmt: skip
    """Append this invocation's totals to runs.jsonl. Utilisation = CPU-seconds inside tasks (build
    and closed-loop phases) / (CPUs x wall time); the rest is scheduling, start-up and idle tails."""
    build = build or {"solvers": 0, "wall_s": 0.0, "task_s": 0.0}
    task_s = tally.busy_s + build["task_s"]
    record = {
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"), "address": address or "local", "cpus": capacity,
        "tasks": tally.done, "failed": tally.failed, "wall_s": elapsed, "task_s": task_s, "ray_start_s": ray_start_s,
        "build": build, "utilisation": task_s / (capacity * elapsed) if elapsed > 0 else None,
    }  # fmt: skip
    with (directory / RUNS).open("a") as handle:
        handle.write(json.dumps(record) + "\n")
