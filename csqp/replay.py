"""Replay of a recorded closed loop: its measured states, one per MPC period, each solved from the
warm start the controller would have had (the previous plan shifted by one period).

Studies of one solver step (how far a budget is overrun, what another Hessian would do) need the
problems the closed loop really posed, in order; this rebuilds them from a `csqp simulate` log
without the simulator.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from csqp.mpc import goal_index, shift
from csqp.ocp import OCP, Params
from csqp.scenario import Scenario
from csqp.solver import Result, WarmStart


@dataclass(frozen=True)
class ReplayedStep:
    t: float
    x0: np.ndarray
    params: Params
    warm_start: WarmStart | None


def replay(log_path: str | Path, scenario: Scenario, ocp: OCP,
           solve: Callable[[ReplayedStep], Result]) -> Iterator[tuple[ReplayedStep, Result]]:
    """Each MPC step of the log with `solve`'s result for it; a result with a new plan becomes,
    shifted, the next step's warm start (as in the controller), any other keeps the last one."""
    log = np.load(log_path, allow_pickle=True)
    fraction = scenario.simulation.mpc_period / ocp.dt
    stride = round(scenario.simulation.mpc_period / scenario.simulation.sim_dt)
    warm: WarmStart | None = None
    for k in range(0, len(log["t"]), stride):
        t = float(log["t"][k])
        x0 = np.concatenate([log["q"][k], log["v"][k]])
        step = ReplayedStep(t, x0, ocp.params(scenario.goals[goal_index(scenario, t)].name), warm)
        result = solve(step)
        yield step, result
        if result.new_plan:
            xs, us = shift(result.xs, fraction), shift(result.us, fraction)
            xs[0] = x0
            warm = WarmStart(xs, us, result.duals)
