"""Fault injection for the closed loop: what a real robot feeds a controller on a bad day.

A schedule (`parse_faults("state_nan@4.1:0.05,obstacle_jump@5=0.3")`, `csqp simulate --faults`)
wraps the plant's measurements and the solver; the plant's true motion and the logged true
distances are never touched. Kinds (`kind@start[:duration][=value]`, times in s):

| kind | what the controller sees during [start, start + duration) | response (csqp.mpc) |
|---|---|---|
| state_nan | the measured q, v are NaN | dead reckoning (csqp.estimation) for up to 0.5 s, then the solver refuses (bad_input): previous plan, then a gravity hold at the last known pose; feedback keeps the plan's torque |
| state_stale | q, v frozen at their value at `start` | solves from the stale state (nothing tells it); the log shows the cost |
| state_delay | q, v as they were `value` s earlier (default 0.02) | solves from the old state (nothing tells it), as from a late sensor |
| obstacle_missing | obstacle poses are NaN | measurement ignored: the predictor extrapolates from the last good ones |
| obstacle_stale | obstacle poses frozen at `start` | as measured (stale): prediction holds still |
| obstacle_jump | obstacle poses offset by `value` m along x (default 0.3) | as measured: a jump faster than the predictor's speed cap restarts its history |
| solve_error | the solver raises at each call | previous plan tracked by a 1 kHz PD (csqp.mpc), then the brake (status solver_error); at t = 0 no plan |
| stall | each solve takes `value` s longer (default 0.03) | latency mode: late torques and skipped updates |
| torque_limit | nothing: the plant saturates at `value` x the effort limit (default 0.5) | none (the log keeps the commanded torques) |

Duration defaults to one MPC period (0.01 s). Every fault's active steps are in the log.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

KINDS = ("state_nan", "state_stale", "state_delay", "obstacle_missing", "obstacle_stale", "obstacle_jump", "solve_error", "stall",
         "torque_limit")
DEFAULT_VALUES = {"obstacle_jump": 0.3, "stall": 0.03, "state_delay": 0.02, "torque_limit": 0.5}
DEFAULT_DURATION = 0.01


@dataclass(frozen=True)
class Fault:
    kind: str
    start: float
    duration: float = DEFAULT_DURATION
    value: float = math.nan

    def active(self, t: float) -> bool:
        return self.start <= t < self.start + self.duration - 1e-12


def parse_faults(spec: str) -> list[Fault]:
    """`kind@start[:duration][=value]`, comma-separated; ValueError naming the bad item."""
    faults = []
    for item in (part.strip() for part in spec.split(",") if part.strip()):
        try:
            kind, _, rest = item.partition("@")
            if kind not in KINDS:
                raise ValueError(f"unknown kind {kind!r}; valid: {', '.join(KINDS)}")
            timing, _, value = rest.partition("=")
            start, _, duration = timing.partition(":")
            fault = Fault(kind, float(start), float(duration) if duration else DEFAULT_DURATION,
                          float(value) if value else DEFAULT_VALUES.get(kind, math.nan))  # fmt: skip
            if not (math.isfinite(fault.start) and fault.start >= 0 and math.isfinite(fault.duration) and fault.duration > 0):
                raise ValueError("start must be >= 0 and duration > 0")
            if kind in DEFAULT_VALUES and not math.isfinite(fault.value):
                raise ValueError("value must be finite")
            if kind == "state_delay" and fault.value <= 0:
                raise ValueError("the delay must be > 0 s")
            if kind == "torque_limit" and not 0 < fault.value <= 1:
                raise ValueError("the torque limit is a fraction of the effort limit in (0, 1]")
        except ValueError as error:
            raise ValueError(f"fault {item!r}: {error} (format kind@start[:duration][=value])") from None
        faults.append(fault)
    return faults


class FaultyPlant:
    """A plant whose measurements (state, obstacle poses) and actuators (torque_limit) follow the
    fault schedule."""

    def __init__(self, plant, faults: list[Fault]):
        self.plant, self.faults, self.dt = plant, faults, plant.dt
        self.truth = plant  # what the harness logs
        self._frozen: dict[Fault, np.ndarray] = {}
        # true states of the last `delay` seconds, newest last, for state_delay
        delays = [f.value for f in faults if f.kind == "state_delay"]
        self._history: deque[np.ndarray] = deque(maxlen=round(max(delays) / plant.dt) + 1 if delays else 1)
        self._record()

    def _active(self, kind: str) -> list[Fault]:
        return [f for f in self.faults if f.kind == kind and f.active(self.plant.t)]

    def _held(self, fault: Fault, value: np.ndarray) -> np.ndarray:
        return self._frozen.setdefault(fault, value.copy())

    @property
    def t(self) -> float:
        return self.plant.t

    def _record(self) -> None:
        self._history.append(np.concatenate([self.plant.q, self.plant.v]))

    def _state(self) -> np.ndarray:
        x = np.concatenate([self.plant.q, self.plant.v])
        if self._active("state_nan"):
            return np.full_like(x, np.nan)
        for fault in self._active("state_stale"):
            return self._held(fault, x)
        for fault in self._active("state_delay"):  # the oldest kept sample before the run's start
            return self._history[max(0, len(self._history) - 1 - round(fault.value / self.dt))].copy()
        return x

    @property
    def q(self) -> np.ndarray:
        return self._state()[: self.plant.q.size]

    @property
    def v(self) -> np.ndarray:
        return self._state()[self.plant.q.size :]

    def step(self, tau: np.ndarray) -> None:
        for fault in self._active("torque_limit"):  # weak motors: the controller's torque, saturated
            limit = fault.value * np.asarray(self.plant.model.effortLimit, dtype=float)
            tau = np.clip(tau, -limit, limit)
        self.plant.step(tau)
        self._record()

    def obstacle_poses(self) -> np.ndarray:
        poses = self.plant.obstacle_poses()
        if self._active("obstacle_missing"):
            return np.full_like(poses, np.nan)
        for fault in self._active("obstacle_stale"):
            return self._held(fault, poses)
        for fault in self._active("obstacle_jump"):
            poses = poses.copy()
            poses[:, 0] += fault.value
        return poses

    def true_distances(self) -> np.ndarray:
        return self.plant.true_distances()

    def active_kinds(self) -> str:
        """The faults active now, for the log ('' when none)."""
        return "+".join(f.kind for f in self.faults if f.active(self.plant.t))


class FaultySolver:
    """A solver that raises (solve_error) or stalls (stall) while such a fault is active."""

    def __init__(self, solver, faults: list[Fault], clock):
        self.solver, self.faults, self.clock = solver, faults, clock

    def __getattr__(self, name: str):  # constraints(), feedback_gain(), prepare(): the wrapped solver's
        return getattr(self.solver, name)

    def solve(self, *args, **kwargs):
        t = self.clock()
        if any(f.kind == "solve_error" and f.active(t) for f in self.faults):
            raise RuntimeError(f"injected solver error at t = {t:.3f} s")
        for fault in (f for f in self.faults if f.kind == "stall" and f.active(t)):
            time.sleep(fault.value)
        return self.solver.solve(*args, **kwargs)
