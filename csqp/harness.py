"""The closed loop: a controller (csqp.mpc) and a plant (csqp.plant) stepped on one clock, logged.

The plant runs at its own rate (1 kHz); the controller updates every MPC period and its torque is
held (or corrected by its feedback gain) in between. The log holds what the plant measured, never
what the controller believed (with injected faults, csqp.faults: the true state, not the faulty
measurement the controller got).

Latency mode (`latency=True`) times the loop as a robot would: the torque computed from the state
measured at t reaches the plant at the first plant step after t + the measured solve time (at
least one step later), the previous torque stays applied meanwhile, and while a solve is still
running past the next update time that update is skipped (counted in the log).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable

import numpy as np

from csqp.mpc import MpcController, StepRecord
from csqp.plant import Plant
from csqp.robot import Robot
from csqp.scenario import Scenario
from csqp.sim import Simulator


def _progress_bar(t: float, duration: float, records: list[StepRecord]) -> str:
    width = 30
    done = int(width * t / duration)
    mean_ms = 1e3 * np.mean([r.solve_time for r in records]) if records else 0.0
    return f"\r[{'#' * done}{' ' * (width - done)}] {t:5.2f}/{duration:.2f} s  solve mean {mean_ms:6.2f} ms"


def run_closed_loop(
    scenario: Scenario,
    robot: Robot,
    controller: MpcController,
    variant: str = "static",
    duration: float | None = None,
    progress: Callable[[str], None] | None = None,
    plant: Plant | None = None,
    latency: bool = False,
) -> dict:
    """Run the MPC on `plant` (default: csqp.sim's simulator of the scenario's variant); return the
    log fields of csqp.report.save_log."""
    plant = Simulator(robot, scenario, variant) if plant is None else plant
    duration = scenario.simulation.duration if duration is None else duration
    steps = int(round(duration / plant.dt))
    per_update = int(round(scenario.simulation.mpc_period / plant.dt))
    samples = {k: [] for k in ("t", "q", "v", "tau", "obstacle_poses", "true_distances")}
    records: list[StepRecord] = []
    x = np.concatenate([plant.q, plant.v])
    controller.initial_solve(x, plant.obstacle_poses())
    held, law = np.zeros(robot.nv), None  # the applied torque and the feedback law that came with it
    t_update, last_report = 0.0, -1.0
    # latency mode: (plant step it arrives at, torque, its feedback law, its measurement time)
    pending: tuple[int, np.ndarray, object, float] | None = None
    skipped = 0
    busy_until = 0  # latency mode: the plant step at which the controller's computing (solve + goal preview) ends
    faults: list[str] = []  # per MPC step: the injected faults active (csqp.faults), '' when none
    truth = getattr(plant, "truth", plant)  # a fault-injecting plant measures wrong; the log holds the truth
    self_distances = hasattr(truth, "true_self_distances")  # optional in the Plant protocol
    if self_distances:
        samples["true_self_distances"] = []
    for k in range(steps):
        x = np.concatenate([plant.q, plant.v])
        if pending is not None and k >= pending[0]:
            _, held, law, t_update = pending
            pending = None
        if k % per_update == 0:
            if pending is not None or k < busy_until:  # the solver is still busy with the previous update (or its preview)
                skipped += 1
            else:
                torque, record = controller.step(plant.t, x, plant.obstacle_poses())
                records.append(record)
                faults.append(plant.active_kinds() if hasattr(plant, "active_kinds") else "")
                if latency:
                    delay = max(1, math.ceil(record.solve_time / plant.dt - 1e-9))
                    record.latency = delay * plant.dt
                    pending = (k + delay, torque, controller.feedback_law(), plant.t)
                    busy_until = k + math.ceil((record.solve_time + record.preview_time) / plant.dt - 1e-9)
                else:
                    held, law, t_update = torque, controller.feedback_law(), plant.t
        tau = controller.torque(held, x, plant.t - t_update, law)
        samples["t"].append(plant.t)
        samples["q"].append(truth.q)
        samples["v"].append(truth.v)
        samples["tau"].append(tau)
        samples["obstacle_poses"].append(truth.obstacle_poses())
        samples["true_distances"].append(truth.true_distances())
        if self_distances:
            samples["true_self_distances"].append(truth.true_self_distances())
        plant.step(tau)
        if progress and (plant.t - last_report >= 0.25 or k == steps - 1):
            last_report = plant.t
            progress(_progress_bar(plant.t, duration, records))
    if progress:
        progress("\n")
    log = {key: np.asarray(value) for key, value in samples.items()}
    log.update(
        t_mpc=np.array([r.t for r in records]),
        solve_time=np.array([r.solve_time for r in records]),
        status=np.array([r.status for r in records]),
        sqp_iterations=np.array([r.sqp_iterations for r in records]),
        qp_iterations=np.array([r.qp_iterations for r in records]),
        kkt=np.array([r.kkt for r in records]),
        goal_index=np.array([r.goal_index for r in records]),
        fallback=np.array([r.fallback for r in records]),
        latency=np.array([r.latency for r in records]),
        faults=np.array(faults),
        planned_clearance=np.array([r.planned_clearance for r in records]),
        preview_time=np.array([r.preview_time for r in records]),
        skipped_updates=np.array(skipped),
    )
    return log


def stderr_progress(text: str) -> None:
    sys.stderr.write(text)
    sys.stderr.flush()
