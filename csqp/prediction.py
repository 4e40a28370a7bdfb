"""Obstacle prediction over the horizon: measured poses in, per-node poses and velocities out.

The controller sees what a perception stack gives, the obstacles' measured poses at its own
update times, never the simulator's motion law:

- `ConstantVelocityPredictor` (default): a least-squares line through the last `window`
  measured positions gives each obstacle's velocity; node k's pose is the last measurement moved
  along it to t + k dt, for at most `lookahead` seconds, then held (velocity 0 from there on, so
  the prediction stays piecewise linear, as the swept rows assume). Extrapolating a line over the
  whole 1 s horizon ran oscillating obstacles into the arm at rest in a 100-scene campaign
  (infeasible QPs, fallbacks). One measurement gives velocity 0; a jump faster than `max_speed`
  (a teleport, a re-identified object) restarts the history at the new pose.
- `StaticPredictor`: the measured pose held over the horizon (the paper's assumption).
- `OraclePredictor`: the scenario's motion law itself, for comparison only (a robot has none).

Orientation is held at its last measurement (the scenario's obstacles translate).
"""

from __future__ import annotations

from collections import deque
from typing import Protocol

import numpy as np

from csqp.motion import obstacle_poses_at
from csqp.scenario import Obstacle

PREDICTORS = ("velocity", "static", "oracle")


class ObstaclePredictor(Protocol):
    def observe(self, t: float, poses: np.ndarray) -> None:
        """Record the poses (n, 12) measured at time t."""

    def predict(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(poses (len(times), n, 12), velocities (len(times), n, 3)) at the given times."""


def _checked_poses(poses: np.ndarray, n: int | None) -> np.ndarray:
    array = np.asarray(poses, dtype=float)
    if array.ndim != 2 or array.shape[1] != 12 or (n is not None and array.shape[0] != n):
        raise ValueError(f"obstacle poses must have shape ({n if n is not None else 'n'}, 12), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError("obstacle poses contain NaN or inf")
    return array.copy()


class StaticPredictor:
    """The last measured pose at every node, velocity zero."""

    def __init__(self) -> None:
        self._last: np.ndarray | None = None

    def observe(self, t: float, poses: np.ndarray) -> None:
        self._last = _checked_poses(poses, None if self._last is None else self._last.shape[0])

    def predict(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._last is None:
            raise RuntimeError("predict before any observation")
        n = self._last.shape[0]
        return np.broadcast_to(self._last, (len(times), n, 12)).copy(), np.zeros((len(times), n, 3))


DEFAULT_LOOKAHEAD = 0.25  # s: how far the measured velocity is extrapolated


class ConstantVelocityPredictor:
    """Velocity from a least-squares line through the last `window` measured positions."""

    def __init__(self, window: int = 3, max_speed: float = 5.0, lookahead: float = DEFAULT_LOOKAHEAD) -> None:
        if window < 2:
            raise ValueError(f"window must be >= 2 measurements, got {window}")
        if not lookahead >= 0:
            raise ValueError(f"lookahead must be >= 0 s, got {lookahead}")
        self.window, self.max_speed, self.lookahead = window, max_speed, lookahead
        self._history: deque[tuple[float, np.ndarray]] = deque(maxlen=window)

    def observe(self, t: float, poses: np.ndarray) -> None:
        n = self._history[-1][1].shape[0] if self._history else None
        poses = _checked_poses(poses, n)
        if not np.isfinite(t):
            raise ValueError(f"measurement time must be finite, got {t}")
        if self._history:
            t_last, last = self._history[-1]
            if t <= t_last:
                raise ValueError(f"measurement times must increase: {t} after {t_last}")
            jump = np.linalg.norm(poses[:, :3] - last[:, :3], axis=1).max(initial=0.0) / (t - t_last)
            if jump > self.max_speed:
                self._history.clear()
        self._history.append((float(t), poses))

    def velocities(self) -> np.ndarray:
        """(n, 3) least-squares slope of the positions over the window (0 with one measurement)."""
        if not self._history:
            raise RuntimeError("velocities before any observation")
        times = np.array([t for t, _ in self._history])
        positions = np.stack([poses[:, :3] for _, poses in self._history])  # (m, n, 3)
        if len(times) < 2:
            return np.zeros(positions.shape[1:])
        dt = times - times.mean()
        # relative to the last position: bitwise zero for an obstacle that did not move
        return np.tensordot(dt, positions - positions[-1], axes=(0, 0)) / dt.dot(dt)

    def predict(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        velocity = self.velocities()  # raises before any observation
        t_last, last = self._history[-1]
        ahead = np.asarray(times, dtype=float) - t_last
        poses = np.broadcast_to(last, (len(ahead), *last.shape)).copy()
        poses[:, :, :3] += np.minimum(ahead, self.lookahead)[:, None, None] * velocity[None]
        moving = ahead <= self.lookahead + 1e-9  # the interval ending here is (part of) the extrapolated line
        velocities = np.where(moving[:, None, None], velocity[None], 0.0)
        return poses, velocities


class OraclePredictor:
    """The scenario's own motion law (simulation only: named so that no result is mistaken for
    one a robot could reproduce). Velocities by central differences of the law."""

    def __init__(self, obstacles: tuple[Obstacle, ...], step: float = 1e-4) -> None:
        self.obstacles, self.step = obstacles, step

    def observe(self, t: float, poses: np.ndarray) -> None:
        _checked_poses(poses, len(self.obstacles))

    def predict(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        poses = np.stack([obstacle_poses_at(self.obstacles, t) for t in times])
        ahead = np.stack([obstacle_poses_at(self.obstacles, t + self.step)[:, :3] for t in times])
        behind = np.stack([obstacle_poses_at(self.obstacles, t - self.step)[:, :3] for t in times])
        return poses, (ahead - behind) / (2 * self.step)


def make_predictor(kind: str, obstacles: tuple[Obstacle, ...], lookahead: float = DEFAULT_LOOKAHEAD) -> ObstaclePredictor:
    if kind == "velocity":
        return ConstantVelocityPredictor(lookahead=lookahead)
    if kind == "static":
        return StaticPredictor()
    if kind == "oracle":
        return OraclePredictor(obstacles)
    raise ValueError(f"unknown predictor {kind!r}; valid: {PREDICTORS}")
