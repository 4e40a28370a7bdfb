"""The disturbance observer (csqp.disturbance) against the simulator's own push."""

import numpy as np
import pinocchio as pin
import pytest

from csqp.disturbance import DisturbanceObserver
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


def test_compensation_keeps_the_pushed_arm_on_its_path(scenario, robot):
    """Gravity torque held under the push: the arm falls away; with the observer's compensation
    it stays within a tenth of that (what is left is the filter's lag)."""
    force, first, steps = _push(scenario)
    tau = _gravity(robot, scenario.q0)
    drift = {}
    for compensated in (False, True):
        sim, observer = Simulator(robot, scenario, "ee_push"), _observer(robot, scenario)
        sim.reset(scenario.q0, np.zeros(robot.nv))
        for _ in range(first + steps + 50):
            observer.measured(np.concatenate([sim.q, sim.v]))
            applied = tau + observer.compensation() if compensated else tau
            observer.applied(applied)
            sim.step(applied)
        drift[compensated] = np.linalg.norm(sim.q - scenario.q0)
    assert drift[False] > 1e-2
    assert drift[True] < 0.1 * drift[False]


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
    np.testing.assert_array_equal(observer.compensation(), -0.5 * robot.effort_limit)


def test_bad_settings_are_refused(scenario, robot):
    with pytest.raises(ValueError, match="dt"):
        DisturbanceObserver(robot.model, 0.0, robot.effort_limit)
    with pytest.raises(ValueError, match="time constant"):
        DisturbanceObserver(robot.model, 0.001, robot.effort_limit, time_constant=float("nan"))
