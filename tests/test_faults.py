"""Injected faults (csqp.faults): the schedule parses or names the bad item, and the closed loop
survives each fault with its documented response, finite torques within the effort limits and
every fault in the log."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from csqp.closed_loop import SimulationRequest, run
from csqp.estimation import DEAD_RECKONING_LIMIT, DeadReckoning
from csqp.faults import Fault, parse_faults
from csqp.robot import load_robot
from csqp.scenario import load
from csqp.sim import Simulator


def test_schedule_parses_defaults_and_values():
    faults = parse_faults("state_nan@4.1:0.05, obstacle_jump@5=0.2,stall@6")
    assert faults[0] == Fault("state_nan", 4.1, 0.05)
    assert faults[1].value == 0.2 and faults[1].duration == 0.01
    assert faults[2].value == 0.03
    assert parse_faults("torque_limit@2:0.5")[0] == Fault("torque_limit", 2.0, 0.5, 0.5)
    assert parse_faults("") == []
    assert faults[0].active(4.1) and faults[0].active(4.149) and not faults[0].active(4.15)


@pytest.mark.parametrize("spec, message", [("quake@1", "unknown kind"), ("state_nan@x", "could not convert"),
                                           ("state_nan@1:-2", "duration > 0"), ("stall@1=nan", "finite"),
                                           ("state_nan@nan", "start must be"), ("torque_limit@1=1.5", "fraction"),
                                           ("torque_limit@1=0", "fraction")])  # fmt: skip
def test_bad_schedules_name_the_item(spec, message):
    with pytest.raises(ValueError, match=message) as error:
        parse_faults(spec)
    assert repr(spec.split(",")[0]) in str(error.value)


def _run(faults: str, duration: float = 1.4, **options):
    request = SimulationRequest("panda_sphere", duration=duration, faults=faults, animation=False, **options)
    result = run(request, progress=None)
    log, configuration = result.log, result.summary["configuration"]
    limit = result.robot.effort_limit
    assert np.isfinite(log["tau"]).all() and np.all(np.abs(log["tau"]) <= limit + 1e-12)
    assert np.isfinite(log["q"]).all()  # the log holds the true state, not the faulty measurement
    return log, configuration


def _steps(log, kind: str) -> np.ndarray:
    return np.array([kind in f for f in log["faults"]])


def test_measurement_faults_are_bridged_and_logged():
    log, configuration = _run("state_nan@0.5:0.05,obstacle_missing@0.8:0.1", feedback=True)
    nan_steps = _steps(log, "state_nan")
    # the lost state is carried through the dynamics: the MPC keeps solving from the estimate
    assert nan_steps.sum() == 5 and configuration["dead_reckoned"] == 5
    assert np.all(np.isin(log["status"][nan_steps], ["converged", "max_iter"]))
    assert _steps(log, "obstacle_missing").sum() == 10 and configuration["ignored_measurements"] == 10
    assert np.all(log["fallback"] == "")  # the predictor carried on; the estimate stood in for the state


def test_a_dropout_longer_than_the_estimates_limit_falls_back():
    log, configuration = _run("state_nan@0.3:0.7")
    nan_steps = np.flatnonzero(_steps(log, "state_nan"))
    bridged = round(DEAD_RECKONING_LIMIT / 0.01)  # MPC steps of 10 ms within the limit
    assert nan_steps.size == 70 and configuration["dead_reckoned"] == bridged
    assert np.all(log["fallback"][nan_steps[:bridged]] == "")
    assert np.all(log["status"][nan_steps[bridged:]] == "bad_input")
    assert np.all(log["fallback"][nan_steps[bridged:]] == "previous_plan")


def test_a_dropout_outlasting_the_previous_plan_brakes_on_the_last_known_pose():
    """Past the estimate's limit and the previous plan (1 s), the brake has no measured state: it
    holds gravity at the last known pose instead of braking on NaN (which gave NaN torques)."""
    log, _ = _run("state_nan@0.2:1.7", duration=2.0)
    nan_steps = _steps(log, "state_nan")
    assert np.any(log["fallback"][nan_steps] == "brake")


def test_dead_reckoning_reproduces_the_simulator_without_disturbance(rng):
    scenario = load("panda_sphere")
    robot = load_robot(scenario)
    plant = Simulator(robot, scenario, "static")
    estimator = DeadReckoning(robot.model, plant.dt)
    assert estimator.estimate() is None  # no good measurement yet
    assert estimator.measured(np.concatenate([plant.q, plant.v]))
    assert not estimator.measured(np.full(2 * robot.nv, np.nan))  # a bad one keeps the last good one
    gravity = np.array([float(v) for v in pin.computeGeneralizedGravity(robot.model, robot.model.createData(), plant.q)])
    for k in range(300):
        tau = gravity + rng.normal(scale=2.0, size=robot.nv)
        estimator.applied(tau)
        plant.step(tau)
        if k % 97 == 0:
            np.testing.assert_allclose(estimator.estimate(), np.concatenate([plant.q, plant.v]), rtol=0, atol=1e-9)
    for _ in range(round(DEAD_RECKONING_LIMIT / plant.dt)):
        estimator.applied(gravity)
    assert estimator.estimate() is None  # past the limit


def test_a_raising_solver_is_a_failed_solve():
    log, configuration = _run("solve_error@0.6:0.03")
    errors = _steps(log, "solve_error")
    assert errors.sum() == 3 and configuration["solver_errors"] == 3
    assert np.all(log["status"][errors] == "solver_error") and np.all(log["fallback"][errors] == "previous_plan")


def test_a_long_solver_outage_keeps_the_arm_on_its_last_plan(monkeypatch):
    """0.9 s without a solve while the arm moves: the previous plan, tracked by the 1 kHz PD, holds
    the arm within TRACK_DEVIATION of it for the whole outage; its torques replayed open loop
    (gains 0) drift past that within 0.2 s, where the brake takes over."""
    import csqp.mpc

    log, _ = _run("solve_error@0.1:0.9", duration=1.2)
    outage = _steps(log, "solve_error")
    assert outage.sum() == 90 and np.all(log["fallback"][outage] == "previous_plan")
    assert log["true_distances"].min() >= 0.05
    monkeypatch.setattr(csqp.mpc, "TRACK_KP", 0.0)
    monkeypatch.setattr(csqp.mpc, "TRACK_KD", 0.0)
    log, _ = _run("solve_error@0.1:0.9", duration=1.2)
    kinds = log["fallback"][_steps(log, "solve_error")]
    assert 0 < list(kinds).index("brake") < 30 and set(kinds[list(kinds).index("brake"):]) == {"brake"}


def test_stale_and_jumping_measurements_are_used_as_measured():
    log, _ = _run("state_stale@0.5:0.05,obstacle_stale@0.7:0.05,obstacle_jump@0.9:0.05=0.3")
    for kind, steps in (("state_stale", 5), ("obstacle_stale", 5), ("obstacle_jump", 5)):
        assert _steps(log, kind).sum() == steps
    assert np.all(log["fallback"] == "")  # nothing tells the controller these are wrong


def test_a_stalled_solver_skips_updates_in_latency_mode():
    log, _ = _run("stall@0.5:0.03=0.025", latency=True)
    stalled = _steps(log, "stall")
    assert stalled.sum() >= 1
    assert int(log["skipped_updates"]) >= 2  # each 25 ms stall outlasts two more 10 ms updates
    assert np.all(log["latency"][stalled] >= 0.025 - 1e-9) and not math.isnan(float(log["latency"][stalled][0]))


def test_a_solver_error_in_the_initial_solve_starts_the_loop_without_a_plan():
    log, configuration = _run("solve_error@0:0.005")
    assert configuration["solver_errors"] == 2  # the initial solve and the first step (both at t = 0)
    assert log["status"][0] == "solver_error" and log["fallback"][0] == "brake"
    assert np.all(log["fallback"][1:] == "")


def test_a_delayed_state_measurement_is_the_true_state_of_delay_seconds_ago():
    from csqp.faults import FaultyPlant
    from csqp.robot import load_robot
    from csqp.scenario import load
    from csqp.sim import Simulator

    scenario = load("panda_sphere")
    robot = load_robot(scenario)
    plant = FaultyPlant(Simulator(robot, scenario), parse_faults("state_delay@0.05:0.05=0.02"))
    truth, torque = [], np.array(robot.model.effortLimit) * 0.05
    for _ in range(100):
        truth.append(np.concatenate([plant.truth.q, plant.truth.v]))
        measured = np.concatenate([plant.q, plant.v])
        k = len(truth) - 1
        expected = truth[k - 20] if 50 <= k < 100 else truth[k]
        np.testing.assert_array_equal(measured, expected)
        plant.step(torque)
    log, _ = _run("state_delay@0.5:0.1=0.03")
    assert _steps(log, "state_delay").sum() == 10 and np.all(log["fallback"] == "")


def test_a_torque_limit_saturates_the_plant_not_the_log():
    """The plant applies at most value x the effort limit while the fault lasts; the controller does
    not know, so the logged (commanded) torques may exceed the weak limit but not the model's."""
    from csqp.faults import FaultyPlant

    class Recorder:
        t, dt, q, v = 0.0, 0.01, np.zeros(2), np.zeros(2)
        model = type("Model", (), {"effortLimit": np.array([10.0, 4.0])})()
        applied: list = []

        def step(self, tau):
            self.applied.append(np.array(tau))
            self.t += self.dt

    plant = FaultyPlant(Recorder(), parse_faults("torque_limit@0.01:0.01=0.25"))
    for _ in range(3):
        plant.step(np.array([9.0, -3.0]))
    np.testing.assert_array_equal(plant.plant.applied, [[9.0, -3.0], [2.5, -1.0], [9.0, -3.0]])
    log, _ = _run("torque_limit@0.5:0.3=0.2")
    weak = _steps(log, "torque_limit")
    assert weak.sum() == 30 and np.all(log["fallback"][weak] == "")
