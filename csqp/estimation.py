"""Dead reckoning through state-measurement dropouts.

When the measured state is not finite (an encoder or bus fault), the last good state is carried
forward through the robot's dynamics under the torques the controller actually sent since then
(semi-implicit Euler on pinocchio's ABA at the plant's rate), and the MPC solves from that estimate
instead of refusing: the loop stays closed on the model rather than replaying an old plan open
loop. The estimate is trusted for `limit` seconds; after that (or before any good measurement)
there is none and the controller falls back as for a failed solve. Its error is the model's:
an unmodelled force (a push) during the dropout is seen only as the disturbance observer last
estimated it (csqp.disturbance: the controller hands over the torque sent plus that estimate).
In csqp's simulator the model is the plant's, so without disturbances the estimate is exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

DEAD_RECKONING_LIMIT = 0.5  # s: longest dropout bridged by the estimate (half the OCP's horizon)


@dataclass
class DeadReckoning:
    model: pin.Model
    dt: float  # s between the torques handed to `applied` (the plant's step)
    limit: float = DEAD_RECKONING_LIMIT
    _state: np.ndarray | None = field(default=None, repr=False)  # last good state, then integrated
    _pending: list[np.ndarray] = field(default_factory=list, repr=False)  # torques not yet integrated
    _age: int = field(default=0, repr=False)  # plant steps since the last good state

    def __post_init__(self) -> None:
        self._data = self.model.createData()

    def measured(self, x: np.ndarray) -> bool:
        """Take a measurement; a finite one restarts the estimate from it. Whether it was finite."""
        if not np.all(np.isfinite(x)):
            return False
        self._state, self._pending, self._age = np.array(x, dtype=float), [], 0
        return True

    def applied(self, tau: np.ndarray) -> None:
        """The torque sent to the plant for the next `dt` seconds."""
        if self._state is not None and self._age * self.dt <= self.limit:
            self._pending.append(np.array(tau, dtype=float))
            self._age += 1

    def estimate(self) -> np.ndarray | None:
        """The state now, carried from the last good measurement; None without one or past `limit`."""
        if self._state is None or self._age * self.dt > self.limit:
            return None
        nq = self.model.nq
        q, v = self._state[:nq], self._state[nq:]
        for tau in self._pending:
            v = v + self.dt * pin.aba(self.model, self._data, q, v, tau)
            q = pin.integrate(self.model, q, self.dt * v)
        self._pending = []
        self._state = np.concatenate([q, v])
        return self._state.copy() if np.all(np.isfinite(self._state)) else None
