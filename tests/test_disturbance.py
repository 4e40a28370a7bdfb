"""The disturbance observer (csqp.disturbance) against the simulator's own push."""

import numpy as np
import pinocchio as pin
import pytest

from csqp.disturbance import OBSERVER_GAIN, DisturbanceObserver
from csqp.sim import Simulator


def _push(scenario):
    force = scenario.variants["ee_push"].external_force
    return force, round(force.t_start / scenario.simulation.sim_dt), round(force.duration / scenario.simulation.sim_dt)


def _push_torque(robot, force, q) -> np.ndarray:
    """J^T f: the joint torque of the scenario's world force at its frame's origin."""
    model, data = robot.model, robot.model.createData()
    frame = robot.frame_id(force.frame)
    jacobian = pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)
    return jacobian[:3].T @ np.asarray(force.force_world, dtype=float)


def _observer(robot, scenario) -> DisturbanceObserver:
    return DisturbanceObserver(robot.model, scenario.simulation.sim_dt, 0.5 * robot.effort_limit)


def _gravity(robot, q) -> np.ndarray:
    return pin.computeGeneralizedGravity(robot.model, robot.model.createData(), q)


def test_the_estimate_is_the_push_and_zero_without_one(scenario, robot):
    force, first, steps = _push(scenario)
    sim, observer = Simulator(robot, scenario, "ee_push"), _observer(robot, scenario)
    sim.reset(scenario.q0, np.zeros(robot.nv))
    tau = _gravity(robot, scenario.q0)
    settled = first + int(0.03 / sim.dt)  # six filter time constants into the push
    for k in range(first + steps + 30):
        estimate = observer.measured(np.concatenate([sim.q, sim.v]))
        if k == first - 1:
            assert np.abs(estimate).max() < 1e-9
        if k == settled:
            expected = _push_torque(robot, force, sim.q)
            np.testing.assert_allclose(estimate, expected, atol=0.01 * np.abs(expected).max())
        observer.applied(tau)
        sim.step(tau)
    assert np.abs(observer.estimate).max() < 0.01 * np.abs(expected).max()  # 30 ms after the push
    assert observer.rejected == 0


def test_compensation_cancels_its_share_of_the_push(scenario, robot):
    """Gravity torque held under the push: the arm falls away; with the full compensation (gain 1)
    it stays within a tenth of that (what is left is the filter's lag), with the default half
    gain it falls about half as far."""
    force, first, steps = _push(scenario)
    tau = _gravity(robot, scenario.q0)
    drift = {}
    for gain in (0.0, 1.0, OBSERVER_GAIN):
        sim = Simulator(robot, scenario, "ee_push")
        observer = DisturbanceObserver(robot.model, sim.dt, 0.5 * robot.effort_limit, gain=gain)
        sim.reset(scenario.q0, np.zeros(robot.nv))
        for _ in range(first + steps + 50):
            observer.measured(np.concatenate([sim.q, sim.v]))
            applied = tau + observer.compensation()
            observer.applied(applied)
            sim.step(applied)
        drift[gain] = np.linalg.norm(sim.q - scenario.q0)
    assert drift[0.0] > 1e-2
    assert drift[1.0] < 0.1 * drift[0.0]
    assert 0.35 * drift[0.0] < drift[OBSERVER_GAIN] < 0.65 * drift[0.0]


def test_a_late_state_does_not_drive_the_compensation_up(scenario, robot):
    """A state measured 20 ms late (an undetected sensor delay) under torques that change: the
    observer sees its own earlier compensation as a push. With the full gain the loop grows to
    its bound; with the default gain it stays at the size of the torque changes themselves."""
    delay, dt = 20, scenario.simulation.sim_dt
    tau0 = _gravity(robot, scenario.q0)
    peak = {}
    for gain in (1.0, OBSERVER_GAIN):
        sim = Simulator(robot, scenario, "static")
        sim.reset(scenario.q0, np.zeros(robot.nv))
        observer = DisturbanceObserver(robot.model, dt, 0.5 * robot.effort_limit, gain=gain)
        history, biggest = [], 0.0
        for k in range(600):
            history.append(np.concatenate([sim.q, sim.v]))
            observer.measured(history[max(0, k - delay)])
            planned = tau0 + 2.0 * np.sin(2 * np.pi * 2.0 * k * dt)  # a plan's torques, 2 N m at 2 Hz
            applied = np.clip(planned + observer.compensation(), -robot.effort_limit, robot.effort_limit)
            observer.applied(applied)
            sim.step(applied)
            biggest = max(biggest, float(np.max(np.abs(observer.compensation()) / robot.effort_limit)))
        peak[gain] = biggest
    assert peak[1.0] > 0.3  # near its bound (half the effort limit)
    assert peak[OBSERVER_GAIN] < 0.1


@pytest.mark.parametrize("bad", ["nan", "frozen", "jump"])
def test_a_measurement_no_push_explains_leaves_the_estimate(scenario, robot, bad):
    observer = _observer(robot, scenario)
    x = np.concatenate([scenario.q0, np.zeros(robot.nv)])
    tau = _gravity(robot, scenario.q0) + 1.0  # 1 N m per joint more than gravity: the arm accelerates
    observer.measured(x)
    observer.applied(tau)
    observer.estimate = np.full(robot.nv, 0.25)
    measurement = {"nan": np.full_like(x, np.nan), "frozen": x.copy(), "jump": x + np.r_[np.zeros(robot.nv), np.ones(robot.nv)]}[bad]
    np.testing.assert_array_equal(observer.measured(measurement), np.full(robot.nv, 0.25))
    assert observer.rejected == 1


def test_the_compensation_is_bounded_by_the_limit(scenario, robot):
    observer = _observer(robot, scenario)
    observer.estimate = 10 * robot.effort_limit
    np.testing.assert_allclose(observer.compensation(), -OBSERVER_GAIN * 0.5 * robot.effort_limit)


def test_bad_settings_are_refused(scenario, robot):
    with pytest.raises(ValueError, match="dt"):
        DisturbanceObserver(robot.model, 0.0, robot.effort_limit)
    with pytest.raises(ValueError, match="time constant"):
        DisturbanceObserver(robot.model, 0.001, robot.effort_limit, time_constant=float("nan"))
    for gain in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="gain"):
            DisturbanceObserver(robot.model, 0.001, robot.effort_limit, gain=gain)
