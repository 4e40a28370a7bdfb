"""What the closed loop needs from the robot it controls: a `Plant`.

The controller (csqp.mpc) never sees a plant; the harness (csqp.harness) steps one. csqp.sim's
Pinocchio simulator is one implementation; a second simulator or a hardware bridge plugs in by
providing these members (`true_self_distances()`, the arm against itself, is optional).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Plant(Protocol):
    dt: float  # s between two calls of step (the plant's own rate, 1 kHz for csqp.sim)

    @property
    def t(self) -> float:
        """Current time in s."""

    @property
    def q(self) -> np.ndarray:
        """Measured joint positions."""

    @property
    def v(self) -> np.ndarray:
        """Measured joint velocities."""

    def step(self, tau: np.ndarray) -> None:
        """Apply the joint torques tau for dt."""

    def obstacle_poses(self) -> np.ndarray:
        """Measured obstacle poses (n_obstacles, 12) at t."""

    def true_distances(self) -> np.ndarray:
        """Ground-truth signed distances (n_capsules, n_obstacles) at t, for the log (the controller never reads them)."""
