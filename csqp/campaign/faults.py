"""Fault campaigns: every scene of a campaign run once per fault kind (`csqp campaign run --faults`),
and the table faults x response x measured outcome (`csqp campaign faults`).

Each kind's schedule is drawn per scene (DRAWS): a start in START_RANGE, after the first goal
switch (4 s in the bundled schedules) while the arm moves past the obstacles, the worst moment to
lose a sensor, and a duration and value from the kind's ranges; the draw is seeded by the scene's
hash and the kind, so a rerun or a resumed campaign gets the same schedules. A full spec
(`kind@start:duration=value`) instead applies that one schedule to every scene. "none" is the
same scene without a fault, the reference of the recovery time.

Recovery time (s, from the fault's end): the later of (a) the first MPC step from which
RECOVERY_STEPS consecutive solves are usable (converged, max_iter or time_budget) and need no
fallback, and (b) the first 10 Hz sample from which the hand's distance to its active goal stays
within TRACKING_TOLERANCE of the no-fault run's at the same time until the end of the run.
None when either never happens within the run.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from csqp.faults import parse_faults

START_RANGE = (4.05, 5.5)  # s


@dataclass(frozen=True)
class FaultDraw:
    """Ranges of a kind's schedule (uniform): its duration, and its value where the kind has one."""

    duration: tuple[float, float]
    value: tuple[float, float] | None = None

    def describe(self, kind: str) -> str:
        text = f"{kind}@[{START_RANGE[0]:g}, {START_RANGE[1]:g}]:[{self.duration[0]:g}, {self.duration[1]:g}]"
        return text + (f"=[{self.value[0]:g}, {self.value[1]:g}]" if self.value else "")

    def draw(self, kind: str, rng: np.random.Generator) -> str:
        text = f"{kind}@{rng.uniform(*START_RANGE):.3f}:{rng.uniform(*self.duration):.3f}"
        return text + (f"={rng.uniform(*self.value):.3g}" if self.value else "")


DRAWS: dict[str, FaultDraw] = {
    "state_nan": FaultDraw((0.05, 0.4)),
    "state_stale": FaultDraw((0.05, 0.4)),
    "state_delay": FaultDraw((0.5, 1.5), (0.01, 0.05)),  # delay [s]
    "obstacle_missing": FaultDraw((0.2, 1.0)),
    "obstacle_stale": FaultDraw((0.2, 1.0)),
    "obstacle_jump": FaultDraw((0.1, 0.3), (0.1, 0.3)),  # jump [m]
    "solve_error": FaultDraw((0.03, 0.2)),
    "stall": FaultDraw((0.05, 0.2), (0.015, 0.04)),  # extra solve time [s]
    "torque_limit": FaultDraw((0.2, 1.0), (0.3, 0.8)),  # fraction of the effort limit
}
KINDS = ["none", *DRAWS]


def scene_schedule(item: str, scene_sha256: str) -> str:
    """The `--faults` item for one scene: a kind name is drawn for it (seeded by the scene's hash
    and the kind), a full spec is taken as is, "none" is no fault."""
    if item in ("", "none"):
        return ""
    if item not in DRAWS:
        return item
    rng = np.random.default_rng([int(scene_sha256, 16), KINDS.index(item)])
    return DRAWS[item].draw(item, rng)


# the README's response per kind, and whether it leaves the controller a safe option (a plan made
# from correct measurements): there the campaign's target is 0 collisions
RESPONSES: dict[str, tuple[str, bool]] = {
    "none": ("-", True),
    "state_nan": ("dead reckoning (0.5 s), then previous plan (tracked), then the brake", True),
    "state_stale": ("solves from the stale state (undetected)", False),
    "state_delay": ("solves from the old state (undetected)", False),
    "obstacle_missing": ("measurement ignored: prediction from the last good poses", True),
    "obstacle_stale": ("as measured (undetected)", False),
    "obstacle_jump": ("as measured; a jump past the speed cap restarts the predictor", False),
    "solve_error": ("failed solve: previous plan (tracked), then the brake", True),
    "stall": ("late torques and skipped updates in latency mode (without it: wall time only)", False),
    "torque_limit": ("none: the plant saturates (undetected)", False),
}
RECOVERY_STEPS = 10
TRACKING_TOLERANCE = 0.01  # m
SAMPLE_PERIOD = 0.1  # s: the hand-error series kept in each row
USABLE = ("converged", "max_iter", "time_budget")


def fault_names(text: str) -> list[str]:
    """`--faults` of campaign run: comma-separated kinds (KINDS, each drawn per scene) or "all";
    ValueError naming a bad one."""
    names = list(KINDS) if text.strip() == "all" else [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in KINDS]
    if unknown or not names:
        raise ValueError(f"--faults: unknown fault {unknown[0] if unknown else text!r} (valid: all, {', '.join(KINDS)})")
    return names


def fault_window(log: dict, mpc_period: float) -> tuple[float, float] | None:
    """[first, last + period] of the MPC steps with an injected fault active, None without one."""
    steps = np.flatnonzero(np.asarray(log["faults"]) != "")
    if steps.size == 0:
        return None
    t = np.asarray(log["t_mpc"], dtype=float)
    return float(t[steps[0]]), float(t[steps[-1]] + mpc_period)


def status_recovery(log: dict, end: float) -> float | None:
    """Seconds from `end` to the first MPC step that starts RECOVERY_STEPS usable steps without fallback."""
    t = np.asarray(log["t_mpc"], dtype=float)
    good = np.isin(np.asarray(log["status"]), USABLE) & (np.asarray(log["fallback"]) == "")
    for k in np.flatnonzero(t >= end - 1e-9):
        if k + RECOVERY_STEPS <= good.size and good[k : k + RECOVERY_STEPS].all():
            return max(0.0, float(t[k] - end))
    return None


def hand_error_series(log: dict, scenario, robot) -> list[float]:
    """Distance of the hand to its active goal every SAMPLE_PERIOD s (the recovery's tracking part)."""
    from csqp.mpc import goal_index
    from csqp.report import ee_poses

    t = np.asarray(log["t"], dtype=float)
    stride = max(1, round(SAMPLE_PERIOD / (t[1] - t[0]))) if t.size > 1 else 1
    picked = np.arange(0, t.size, stride)
    positions, _ = ee_poses(robot, np.asarray(log["q"], dtype=float)[picked])
    goals = np.array([scenario.goals[goal_index(scenario, float(s))].translation for s in t[picked]])
    return [float(e) for e in np.linalg.norm(positions - goals, axis=1)]


def fault_metrics(log: dict, scenario, robot) -> dict:
    """The row fields of a fault campaign: torque sanity, the fault's window and the recovery inputs."""
    tau = np.asarray(log["tau"], dtype=float)
    limit = np.asarray(robot.effort_limit, dtype=float)
    window = fault_window(log, scenario.simulation.mpc_period)
    return {
        "nan_torque_samples": int((~np.isfinite(tau)).any(axis=1).sum()),
        "max_torque_ratio": float(np.nanmax(np.abs(tau) / limit)) if tau.size else 0.0,
        "fault_window": list(window) if window else None,
        "status_recovery_s": status_recovery(log, window[1]) if window else None,
        "hand_error_series": hand_error_series(log, scenario, robot),
    }


def tracking_recovery(series: list[float], reference: list[float], end: float) -> float | None:
    """Seconds from `end` to the first sample from which the hand error stays within
    TRACKING_TOLERANCE of the reference run's until the end; None if it never does."""
    n = min(len(series), len(reference))
    worse = np.asarray(series[:n]) > np.asarray(reference[:n]) + TRACKING_TOLERANCE
    first = int(math.ceil(end / SAMPLE_PERIOD - 1e-9))
    if first >= n:
        return None
    bad_after = np.flatnonzero(worse[first:])
    if bad_after.size == 0:
        return 0.0
    k = first + int(bad_after[-1]) + 1
    return None if k >= n else k * SAMPLE_PERIOD - end


def recovery(row: dict, reference: dict | None) -> float | None:
    """The row's recovery time (module docstring); None without a fault, a reference or a recovery."""
    if not row.get("fault_window") or row.get("status_recovery_s") is None or reference is None:
        return None
    tracking = tracking_recovery(row["hand_error_series"], reference["hand_error_series"], row["fault_window"][1])
    return None if tracking is None else max(row["status_recovery_s"], tracking)


def fault_kind(schedule: str) -> str:
    """The kinds of a schedule joined by '+' ("none" for none): the table's rows."""
    return "+".join(sorted({f.kind for f in parse_faults(schedule)})) or "none"


def _reference_key(row: dict) -> tuple:
    return (row["scene_sha256"], row["method"], row.get("eps"), row.get("duration"), row.get("latency", False))


def fault_table(rows: Iterable[dict]) -> list[dict]:
    """One entry per fault kind (and latency mode) over the campaign's ok rows; the recovery
    reference of a row is the fault-free row of its scene, method, margin, duration and mode."""
    rows = [r for r in rows if r.get("status") == "ok" and "nan_torque_samples" in r]
    reference = {_reference_key(r): r for r in rows if r.get("faults", "") == ""}
    groups: dict[tuple[str, bool], list[dict]] = {}
    for row in rows:
        groups.setdefault((fault_kind(row.get("faults", "")), bool(row.get("latency"))), []).append(row)
    order = list(KINDS)
    table = []
    for (name, latency), chosen in sorted(groups.items(), key=lambda g: (g[0][1], order.index(g[0][0]) if g[0][0] in order else len(order))):
        times = [recovery(r, reference.get(_reference_key(r))) for r in chosen]
        recovered = [t for t in times if t is not None]
        response, safe = RESPONSES.get(name, ("combined faults", False))
        table.append({
            "fault": name, "latency": latency, "schedule": _schedules(name, [r.get("faults", "") for r in chosen]),
            "response": response, "safe_response": safe,
            "runs": len(chosen), "nan_torque_runs": sum(r["nan_torque_samples"] > 0 for r in chosen),
            "max_torque_ratio": max(r["max_torque_ratio"] for r in chosen),
            "collisions": sum(bool(r["collided"]) for r in chosen),
            "runs_below_eps": sum(r["time_below_eps_ms"] > 0 for r in chosen),
            "max_time_below_eps_ms": max(r["time_below_eps_ms"] for r in chosen),
            "min_true_distance": min(r["min_distance"] for r in chosen),
            "median_min_true_distance": float(np.median([r["min_distance"] for r in chosen])),
            "recovery_median_s": float(np.median(recovered)) if recovered else None,
            "recovery_max_s": max(recovered) if recovered else None,
            "not_recovered": 0 if name == "none" else len(times) - len(recovered),
        })  # fmt: skip
    return table


def _schedules(kind: str, schedules: list[str]) -> str:
    """The schedules of a row: up to three as they are, more as the draw's ranges."""
    distinct = sorted({s or "-" for s in schedules})
    if len(distinct) <= 3 or kind not in DRAWS:
        return ", ".join(distinct)
    return f"{len(distinct)} drawn: {DRAWS[kind].describe(kind)}"


def _s(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def markdown(table: list[dict]) -> str:
    """The table as markdown, with the definitions the numbers need."""
    lines = ["| fault | schedule | response | safe | runs | NaN torque runs | max \\|tau\\|/effort | collisions | runs below eps (max ms) | "
             "min true distance (cm) | median min distance (cm) | recovery median / max (s) | not recovered |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for e in table:
        lines.append(f"| {e['fault']}{' (latency)' if e['latency'] else ''} | `{e['schedule']}` | {e['response']} | {'yes' if e['safe_response'] else 'no'} | {e['runs']} | "
                     f"{e['nan_torque_runs']} | {e['max_torque_ratio']:.3f} | {e['collisions']} | {e['runs_below_eps']} ({e['max_time_below_eps_ms']:g}) | "
                     f"{100 * e['min_true_distance']:.2f} | {100 * e['median_min_true_distance']:.2f} | "
                     f"{_s(e['recovery_median_s'])} / {_s(e['recovery_max_s'])} | {e['not_recovered']} |")  # fmt: skip
    lines += ["", f"Recovery: from the fault's end, the later of {RECOVERY_STEPS} consecutive usable solves without fallback "
              f"and the hand's goal error back within {100 * TRACKING_TOLERANCE:g} cm of the no-fault run's (10 Hz samples) "
              "for the rest of the run. Safe: the response keeps a plan made from correct measurements (target: 0 collisions)."]  # fmt: skip
    return "\n".join(lines) + "\n"


def write_fault_table(directory: Path, out: Path) -> str:
    """faults.md and faults.json of a campaign's results into `out`; returns the markdown."""
    from csqp.campaign.store import ResultsStore

    table = fault_table(ResultsStore(Path(directory)).rows())
    if not table:
        raise ValueError(f"{directory}: no fault campaign rows (csqp campaign run {directory} --faults all)")
    out.mkdir(parents=True, exist_ok=True)
    text = markdown(table)
    (out / "faults.md").write_text(text)
    (out / "faults.json").write_text(json.dumps(table, indent=1))
    return text
