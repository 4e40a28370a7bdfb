"""Rejecting unmodelled joint torques (a push) with a disturbance observer at the plant's rate.

The OCP's model knows no external force, so under a push every plan is made for an arm that will
not be pushed, and the arm drifts toward whatever the push points at until the push ends (30 N
on the hand for 100 ms: 8 mm under eps with swept rows). The observer measures the push instead:
between two state measurements dt apart under a known torque, the rigid-body residual

    tau_ext = M(q) (v_k - v_(k-1)) / dt + h(q, v) - tau    (pinocchio's RNEA, armature included)

is the joint torque nothing in the model explains (what a Franka reports as tau_ext_hat). It is
low-pass filtered (time constant `time_constant`) and the controller sends tau - gain tau_ext:
with gain 1 the plant would move as the plans assume, but a late state measurement would then
feed the compensation back on itself (OBSERVER_GAIN); half the push is cancelled, the plans'
swept margin absorbs the rest. In csqp's simulator the model is the plant's: without a push the
residual is zero to rounding, and the loop is unchanged.

A measurement the residual cannot come from is not a push: a non-finite state, a state identical
to the previous one (a frozen sensor), or a residual beyond `limit` (a delayed or jumping state)
leaves the estimate as it was. The compensation is bounded by `limit` too, and the sum clipped to
the effort limits by the controller.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

OBSERVER_TIME_CONSTANT = 0.005  # s: the estimate's first-order filter (5 plant steps at 1 kHz)
OBSERVER_LIMIT_FRACTION = 0.5  # of the effort limits: a larger residual is a bad measurement
# the share of the estimate subtracted: a state measured late by d steps makes the observer see
# its own compensation of d steps ago as a push, a loop of gain G / (1 - G) that grows without
# bound for G = 1 (measured: a 50 ms state delay drove the torques to the effort limits) and stays
# bounded for G <= 1/2, at any delay
OBSERVER_GAIN = 0.5


@dataclass
class DisturbanceObserver:
    model: pin.Model
    dt: float  # s between two measurements handed to `measured` (the plant's step)
    limit: np.ndarray  # N m per joint: the largest residual taken for a push, and the largest compensation
    time_constant: float = OBSERVER_TIME_CONSTANT
    gain: float = OBSERVER_GAIN
    estimate: np.ndarray = field(init=False)  # N m: the filtered external joint torque
    rejected: int = 0  # measurements left out (frozen, not finite, or a residual beyond the limit)
    _state: np.ndarray | None = field(default=None, repr=False)  # the last measurement
    _torque: np.ndarray | None = field(default=None, repr=False)  # the torque applied since it

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0 and np.isfinite(self.time_constant) and self.time_constant >= 0):
            raise ValueError(f"observer dt must be > 0 and time constant >= 0, got {self.dt}, {self.time_constant}")
        if not 0.0 <= self.gain <= 1.0:
            raise ValueError(f"observer gain must be in [0, 1], got {self.gain}")
        self.limit = np.broadcast_to(np.asarray(self.limit, dtype=float), (self.model.nv,)).copy()
        self.estimate = np.zeros(self.model.nv)
        self._data = self.model.createData()

    def measured(self, x: np.ndarray) -> np.ndarray:
        """Take the state measured now (dt after the previous one); the estimate after it."""
        x = np.asarray(x, dtype=float)
        previous, torque = self._state, self._torque
        self._state, self._torque = (x.copy() if np.all(np.isfinite(x)) else None), None
        if previous is None or torque is None:
            return self.estimate
        if self._state is None or np.array_equal(x, previous):
            self.rejected += 1
            return self.estimate
        nq = self.model.nq
        q, v = previous[:nq], previous[nq:]
        acceleration = (x[nq:] - v) / self.dt
        residual = pin.rnea(self.model, self._data, q, v, acceleration) - torque
        if not (np.all(np.isfinite(residual)) and np.all(np.abs(residual) <= self.limit)):
            self.rejected += 1
            return self.estimate
        self.estimate = self.estimate + self.dt / (self.time_constant + self.dt) * (residual - self.estimate)
        return self.estimate

    def applied(self, tau: np.ndarray) -> None:
        """The torque the plant gets from the last measurement to the next one."""
        self._torque = np.array(tau, dtype=float)

    def compensation(self) -> np.ndarray:
        """The torque to add: minus `gain` times the estimate, within the limit."""
        return -self.gain * np.clip(self.estimate, -self.limit, self.limit)
