"""`csqp campaign report`: the campaign's results as tables and pictures.

Reads results.jsonl (and runs.jsonl) only. Per method and margin: collisions, scenes below eps,
worst minimum true distance, p99 over scenes of the time below eps, success rate, solve time
(mean and max exact; p99 from the rows' log-binned histograms, to within a bin, +-10 %); then
the ten worst scenes, each with the `csqp simulate` command that replays it with plots and an
animation, and every failed task with its error.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from csqp.campaign.methods import method
from csqp.campaign.runner import RUNS
from csqp.campaign.store import ResultsStore
from csqp.campaign.tasks import SOLVE_BINS_MS


def _group(rows: list[dict]) -> dict[tuple[str, str], list[dict]]:
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for row in rows:
        eps = row.get("eps")
        groups[(row["method"], "scene" if eps is None else f"{eps:g}")].append(row)
    return dict(sorted(groups.items()))


def histogram_quantile(counts: np.ndarray, q: float) -> float:
    """Quantile q of values binned on SOLVE_BINS_MS, interpolated log-linearly inside its bin."""
    total = counts.sum()
    if total == 0:
        return float("nan")
    cumulative = np.cumsum(counts) / total
    k = int(np.searchsorted(cumulative, q))
    below = cumulative[k - 1] if k else 0.0
    fraction = (q - below) / max(cumulative[k] - below, 1e-12)
    low, high = np.log(SOLVE_BINS_MS[k]), np.log(SOLVE_BINS_MS[k + 1])
    return float(np.exp(low + fraction * (high - low)))


def method_stats(rows: list[dict]) -> dict:
    """The table row of one (method, eps) group."""
    ok = [r for r in rows if r.get("status") == "ok"]
    stats = {"tasks": len(rows), "ok": len(ok), "errors": sum(r.get("status") == "error" for r in rows),
             "skipped": sum(r.get("status") == "skipped" for r in rows)}  # fmt: skip
    if not ok:
        return stats
    below = np.array([r["time_below_eps_ms"] for r in ok])
    steps = np.array([r["mpc_steps"] for r in ok], dtype=float)
    counts = np.sum([r["solve_histogram"] for r in ok], axis=0)
    stats.update(
        collisions=sum(bool(r["collided"]) for r in ok),
        below_eps=int(np.count_nonzero(below > 0)),
        worst_min_distance=min(r["min_distance"] for r in ok),
        median_min_distance=float(np.median([r["min_distance"] for r in ok])),
        below_eps_p99_ms=float(np.percentile(below, 99)),
        below_eps_max_ms=float(below.max()),
        success_rate=sum(bool(r["success"]) for r in ok) / len(ok),
        solve_mean_ms=float(np.sum([r["solve_ms"]["mean"] * n for r, n in zip(ok, steps)]) / steps.sum()),
        solve_p99_ms=histogram_quantile(counts, 0.99),
        solve_max_ms=max(r["solve_ms"]["max"] for r in ok),
        steps_over_budget=int(sum(r["steps_over_budget"] for r in ok)),
        steps=int(steps.sum()),
        fallbacks=int(sum(sum(r["fallbacks"].values()) for r in ok)),
    )
    return stats


def method_table(groups: dict[tuple[str, str], list[dict]]) -> list[str]:
    """The markdown table of method_stats, one line per (method, eps) group."""
    lines = ["| method | eps | scenes ok | collisions | scenes below eps | worst min distance | median min distance | below eps p99 / max [ms] "
             "| success | solve mean / p99 / max [ms] | steps over 10 ms | fallbacks | errors / skipped |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for (name, eps), group in groups.items():
        s = method_stats(group)
        if not s["ok"]:
            lines.append(f"| {name} | {eps} | 0 / {s['tasks']} | | | | | | | | | | {s['errors']} / {s['skipped']} |")
            continue
        lines.append(
            f"| {name} | {eps} | {s['ok']} / {s['tasks']} | {s['collisions']} | {s['below_eps']} | {_cm(s['worst_min_distance'])} | "
            f"{_cm(s['median_min_distance'])} | {s['below_eps_p99_ms']:.0f} / {s['below_eps_max_ms']:.0f} | {100 * s['success_rate']:.0f} % | "
            f"{s['solve_mean_ms']:.2f} / {s['solve_p99_ms']:.2f} / {s['solve_max_ms']:.2f} | {s['steps_over_budget']} of {s['steps']} | "
            f"{s['fallbacks']} | {s['errors']} / {s['skipped']} |"
        )
    return lines


def _cm(value: float) -> str:
    return f"{100 * value:.2f} cm"


def replay_command(directory: Path, row: dict) -> str:
    """The `csqp simulate` line that reruns one task alone, with its plots and animation."""
    chosen = method(row["method"])
    if chosen.needs_anchors:
        return f"(anchor method {chosen.name}: run `csqp bench` in the anchor environment)"
    flags = [chosen.simulate_flags()]
    if row.get("eps") is not None:
        flags.append(f"--eps {row['eps']:g}")
    if row.get("duration") is not None:
        flags.append(f"--duration {row['duration']:g}")
    if row.get("latency"):
        flags.append("--latency")
    stem = Path(row["scene"]).stem
    return (f"csqp simulate {directory / 'scenes' / row['scene']} --variant {row['variant']} {' '.join(flags)} "
            f"--out out/{directory.name}_{stem}_{chosen.name}")  # fmt: skip


def _label(name: str, eps: str) -> str:
    return name if eps == "scene" else f"{name} (eps {eps})"


def _ok_groups(groups: dict):
    """(label, rows with a result) per (method, eps) group that has any."""
    for (name, eps), rows in groups.items():
        ok = [r for r in rows if r.get("status") == "ok"]
        if ok:
            yield _label(name, eps), ok


def _save(figure, ax, path: Path, xlabel: str, ylabel: str, title: str) -> str:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    return path.name


def _plots(groups: dict, out: Path) -> list[str]:
    from matplotlib.figure import Figure  # rendered by Agg through savefig, no pyplot state

    names = []
    figure = Figure(figsize=(7, 4.2))
    ax = figure.subplots()
    eps_marks = set()
    for label, ok in _ok_groups(groups):
        values = np.sort([100 * r["min_distance"] for r in ok])
        ax.step(values, np.arange(1, values.size + 1) / values.size, where="post", label=label)
        eps_marks.update(r["eps_used"] for r in ok)
    for eps in sorted(eps_marks):
        ax.axvline(100 * eps, color="k", linestyle="--", linewidth=0.8)
    ax.axvline(0.0, color="r", linewidth=0.8)
    ax.grid(alpha=0.3)
    names.append(_save(figure, ax, out / "min_distance_cdf.png", "minimum true distance over the run [cm] (dashed: eps, red: contact)",
                       "fraction of scenes", "CDF of the minimum true distance per scene"))  # fmt: skip

    figure = Figure(figsize=(7, 4.2))
    ax = figure.subplots()
    series = {label: [r["time_below_eps_ms"] for r in ok] for label, ok in _ok_groups(groups)}
    top = max([max(v) for v in series.values()] + [1.0])
    ax.hist(list(series.values()), bins=np.linspace(0.0, top, 25), label=list(series), log=True)
    names.append(_save(figure, ax, out / "time_below_eps.png", "time below eps per scene [ms]", "scenes",
                       "Time below the margin (true distance, 1 kHz)"))  # fmt: skip

    figure = Figure(figsize=(7, 4.2))
    ax = figure.subplots()
    for label, ok in _ok_groups(groups):
        counts = np.sum([r["solve_histogram"] for r in ok], axis=0)
        ax.step(SOLVE_BINS_MS[1:], np.cumsum(counts) / counts.sum(), where="pre", label=label)
    ax.axvline(10.0, color="k", linestyle="--", linewidth=0.8)
    ax.set_xscale("log")
    ax.grid(alpha=0.3, which="both")
    names.append(_save(figure, ax, out / "solve_time_cdf.png", "solve time per MPC step [ms] (dashed: the 10 ms period)",
                       "fraction of steps", "Solve-time CDF over every step of every scene"))  # fmt: skip
    return names


def _runs_section(directory: Path) -> list[str]:
    path = directory / RUNS
    if not path.is_file():
        return []
    lines = ["", "## Runs", "", "| finished | cluster | CPUs | tasks | failed | wall [s] | solvers built | build phase [s] | task CPU-s | utilisation |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for line in path.read_text().splitlines():
        run = json.loads(line)
        build = run.get("build") or {}
        lines.append(f"| {run['finished_at']} | {run['address']} | {run['cpus']} | {run['tasks']} | {run['failed']} | {run['wall_s']:.0f} | "
                     f"{build.get('solvers', 0)} | {build.get('wall_s', 0.0):.0f} | {run['task_s']:.0f} | "
                     f"{100 * (run['utilisation'] or 0):.1f} % |")  # fmt: skip
    lines.append("")
    lines.append("Utilisation = CPU-seconds spent inside tasks (building solvers, closed loops) / (CPUs x wall time); "
                 "the rest is Ray start-up, scheduling and the idle tail while the last tasks finish.")  # fmt: skip
    return lines


def write_report(directory: Path, out: Path | None = None) -> Path:
    """Write report.md and the plots into `out` (default DIR/report); return report.md's path."""
    directory = Path(directory)
    store = ResultsStore(directory)
    rows = store.rows()
    if not rows:
        raise ValueError(f"{directory}: no results yet (csqp campaign run {directory})")
    out = out or directory / "report"
    out.mkdir(parents=True, exist_ok=True)
    groups = _group(rows)
    scenes = len({r["scene_sha256"] for r in rows})
    lines = [f"# Campaign {directory.name}: {scenes} scenes, {len(rows)} tasks", ""]
    manifest = directory / "manifest.json"
    if manifest.is_file():
        info = json.loads(manifest.read_text())
        rejected = ", ".join(f"{k} {v}" for k, v in info["rejected"].items()) or "none"
        lines += [f"Scenes: seed {info['seed']}, {info['n']} accepted of {info['draws']} draws (rejected: {rejected}).", ""]
    commits = sorted({r.get("csqp_commit", "?") for r in rows})
    lines += [f"csqp commit(s): {', '.join(commits)}. True distances: coal at 1 kHz on the robot's capsules, every capsule x obstacle "
              "pair (all pairs are constrained in campaign scenes).", ""]  # fmt: skip
    lines += method_table(groups)
    scene_sets = [{r["scene_sha256"] for r in group} for group in groups.values()]
    common = set.intersection(*scene_sets)
    if len(groups) > 1 and any(len(scenes) != len(common) for scenes in scene_sets) and common:
        paired = {key: [r for r in group if r["scene_sha256"] in common] for key, group in groups.items()}
        lines += ["", f"Paired, on the {len(common)} scenes every method ran:", ""] + method_table(paired)
    ok = [r for r in rows if r.get("status") == "ok"]
    worst = sorted(ok, key=lambda r: r["min_distance"])[:10]
    if worst:
        lines += ["", "## The 10 worst tasks (smallest minimum true distance)", "",
                  "| scene | method | eps | min distance (pair) | below eps [ms] | collided | replay |", "|---|---|---|---|---|---|---|"]  # fmt: skip
        for r in worst:
            pair = " / ".join(r.get("min_distance_pair") or [])
            lines.append(f"| {r['scene']} | {r['method']} | {r['eps_used']:g} | {_cm(r['min_distance'])} ({pair}) | "
                         f"{r['time_below_eps_ms']:.0f} | {'yes' if r['collided'] else 'no'} | `{replay_command(directory, r)}` |")  # fmt: skip
    failed = [r for r in rows if r.get("status") != "ok"]
    if failed:
        lines += ["", "## Tasks without a result", "", "| scene | method | status | error |", "|---|---|---|---|"]
        for r in failed:
            lines.append(f"| {r['scene']} | {r['method']} | {r['status']} | {str(r.get('error', '')).replace('|', '/')[:300]} |")
    if store.damaged_lines:
        lines += ["", f"({store.damaged_lines} damaged line(s) in results.jsonl were ignored: a crash while writing.)"]
    lines += _runs_section(directory)
    plots = _plots(groups, out) if ok else []
    lines += ["", "## Plots", ""] + [f"![{name}]({name})" for name in plots]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
