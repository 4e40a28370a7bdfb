"""The closed loop: short runs with the reference solver, log consistency, shifting and fallbacks."""

import json

import coal
import numpy as np
import pinocchio as pin
import pytest

from csqp.closed_loop import SimulationRequest, simulate
from csqp.disturbance import DisturbanceObserver
from csqp.estimation import DeadReckoning
from csqp.harness import run_closed_loop
from csqp.sim import Simulator
from csqp.mpc import FeedbackLaw, MpcController, goal_index, shift
from csqp.ocp import OCP, OcpOptions
from csqp.report import load_log
from csqp.robot import capsule_placements
from csqp.solver import Result, Status
from csqp.solver.sqp import SQPSolver, SqpOptions


@pytest.fixture(scope="module")
def ocp_k2(scenario, robot):
    return OCP(scenario, robot, OcpOptions(K=2))


def test_shift_interpolates_and_holds_the_last_node():
    values = np.arange(5.0)[:, None] * np.array([[1.0, 10.0]])
    shifted = shift(values, 0.2)
    np.testing.assert_allclose(shifted[:, 0], [0.2, 1.2, 2.2, 3.2, 4.0])
    np.testing.assert_allclose(shift(values, 1.0)[:, 1], [10, 20, 30, 40, 40])


def test_goal_schedule_alternates(scenario):
    names = [scenario.goals[goal_index(scenario, t)].name for t in (0.0, 3.99, 4.0, 7.5, 8.0, 12.5)]
    assert names == ["A", "A", "B", "B", "A", "B"]


class _DelayedPlant:
    """Another Plant: the simulator whose joint measurements arrive one sample late."""

    def __init__(self, robot, scenario):
        self._sim = Simulator(robot, scenario)
        self.dt = self._sim.dt
        self._previous = (self._sim.q, self._sim.v)
        self.steps = 0

    t = property(lambda self: self._sim.t)
    q = property(lambda self: self._previous[0])
    v = property(lambda self: self._previous[1])

    def step(self, tau):
        self._previous = (self._sim.q, self._sim.v)
        self._sim.step(tau)
        self.steps += 1

    def obstacle_poses(self):
        return self._sim.obstacle_poses()

    def true_distances(self):
        return self._sim.true_distances()


def test_the_harness_steps_any_plant(scenario, robot, ocp_k2):
    plant = _DelayedPlant(robot, scenario)
    controller = MpcController(ocp_k2, SQPSolver(ocp_k2, SqpOptions(tolerance=1e-4)), max_iter=10)
    log = run_closed_loop(scenario, robot, controller, duration=0.05, plant=plant)
    assert plant.steps == 50 and log["t_mpc"].size == 5
    np.testing.assert_array_equal(log["q"][0], log["q"][1])  # the log holds what this plant measured (one sample late)
    assert np.abs(log["q"][-1] - log["q"][0]).max() > 1e-6 and np.all(np.isfinite(log["tau"]))


def _goal_distance(robot, scenario, q, goal: str) -> float:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return float(np.linalg.norm(data.oMf[robot.ee_frame_id].translation - scenario.goal(goal).translation))


def test_short_closed_loop_heads_for_the_goal_and_logs_consistently(scenario, robot, ocp_k2):
    """0.3 s, far from the first crossing (~4 s): what it can show is progress and a consistent
    log; safety needs a crossing (test_swept_rows_keep_the_true_arm_above_eps_through_a_crossing)."""
    solver = SQPSolver(ocp_k2, SqpOptions(tolerance=1e-4))
    controller = MpcController(ocp_k2, solver, max_iter=10)
    log = run_closed_loop(scenario, robot, controller, duration=0.3)
    assert log["t"].size == 300 and log["t_mpc"].size == 30
    assert np.all(np.isfinite(log["tau"])) and np.all(np.isfinite(log["q"]))
    assert set(log["status"]) <= {s.value for s in Status}
    start, end = (_goal_distance(robot, scenario, log["q"][k], "A") for k in (0, -1))
    assert end < 0.8 * start  # measured: 0.545 -> 0.321 m
    data = robot.model.createData()
    for k in (0, 150, 299):  # the logged true distances are coal's on the logged q
        pin.forwardKinematics(robot.model, data, log["q"][k])
        placement = capsule_placements(robot, data)[0]
        result = coal.DistanceResult()
        obstacle = scenario.obstacles[0]
        coal.distance(robot.capsules[0].spec.shape.to_coal(), coal.Transform3s(placement.rotation, placement.translation),
                      obstacle.shape.to_coal(), coal.Transform3s(np.eye(3), log["obstacle_poses"][k, 0, :3]),
                      coal.DistanceRequest(), result)  # fmt: skip
        assert abs(result.min_distance - log["true_distances"][k, 0, 0]) < 1e-9
    # torque is held between MPC updates
    assert np.array_equal(log["tau"][1], log["tau"][9]) and not np.array_equal(log["tau"][9], log["tau"][10])


class _SolvesOnce:
    """Solves once (the initial solve), then answers every call with `then(warm_start)`, to
    exercise the fallbacks."""

    def __init__(self, inner, then):
        self.inner, self.then, self.calls = inner, then, 0

    def solve(self, x0, params, warm_start=None, max_iter=None, time_budget=None) -> Result:
        self.calls += 1
        if self.calls == 1:
            return self.inner.solve(x0, params, warm_start, max_iter=max_iter, time_budget=time_budget)
        return self.then(warm_start)


def _failed_with_nan(warm_start) -> Result:
    return Result(np.full((21, 14), np.nan), np.full((20, 7), np.nan), Status.QP_FAILED, 1, 0, np.inf, np.inf, np.inf)


def _out_of_time(warm_start) -> Result:
    """What the C solver returns when its budget runs out inside the first QP: the warm start,
    status time_budget, no iteration."""
    return Result(warm_start.xs.copy(), warm_start.us.copy(), Status.TIME_BUDGET, 0, 3, 1.0, 0.5, 0.0)


def test_failed_solves_fall_back_to_the_previous_plan_tracked_then_the_brake(scenario, robot, ocp_k2):
    """An arm that follows the previous plan keeps it for one horizon (1 s), each torque carrying
    the PD toward the plan's state at its age; then the brake (gravity, the arm on the plan's last
    state at rest here)."""
    from csqp.mpc import TRACK_KD, TRACK_KP

    controller = MpcController(ocp_k2, _SolvesOnce(SQPSolver(ocp_k2), _failed_with_nan), max_iter=3)
    x = np.concatenate([scenario.q0, np.zeros(7)])
    poses = ocp_k2.obstacle_poses_at(0.0)
    plan = controller.initial_solve(x, poses)
    kinds, torques = [], []
    data = robot.model.createData()
    for k in range(102):
        on_plan = shift(plan.xs, min(0.2 * (k + 1), 20.0))[0]  # where the arm is if it followed the plan
        tau, record = controller.step(0.01 * k, on_plan, poses)
        assert np.all(np.isfinite(tau))
        kinds.append(record.fallback)
        torques.append(tau)
        law = controller.feedback_law()
        if record.fallback == "previous_plan":  # a deviation dx from the plan is corrected by -M(q_plan) (Kp dq + Kd dv)
            dx = 1e-3 * np.arange(1, 15)
            inertia = pin.crba(robot.model, data, law.x0[:7])
            np.testing.assert_allclose(law.x0, on_plan, atol=1e-12)
            np.testing.assert_allclose(controller.torque(tau, on_plan + dx, 0.0, law) - controller.torque(tau, on_plan, 0.0, law),
                                       -inertia @ (TRACK_KP * dx[:7] + TRACK_KD * dx[7:]), atol=1e-8)  # fmt: skip
        else:
            assert law is None
    horizon_periods = 100  # N * dt / mpc_period: the previous plan lasts one horizon
    assert kinds == ["previous_plan"] * (horizon_periods - 1) + ["brake"] * 3
    np.testing.assert_allclose(torques[0], shift(plan.us, 0.2)[0])
    q_end, v_end = plan.xs[-1][:7], plan.xs[-1][7:]
    np.testing.assert_allclose(torques[-1], pin.computeGeneralizedGravity(robot.model, data, q_end) - pin.crba(robot.model, data, q_end) @ v_end / 0.2, atol=1e-8)
    assert controller.fallbacks == {"previous_plan": 99, "brake": 3}


def test_an_arm_off_the_previous_plan_brakes_instead_of_following_it(scenario, robot, ocp_k2):
    """The previous plan says nothing about an arm that is not on it: beyond TRACK_DEVIATION
    (here an arm held where it was while the plan moves on) the brake takes over for good."""
    from csqp.mpc import TRACK_DEVIATION

    controller = MpcController(ocp_k2, _SolvesOnce(SQPSolver(ocp_k2), _failed_with_nan), max_iter=3)
    x = np.concatenate([scenario.q0, np.zeros(7)])
    poses = ocp_k2.obstacle_poses_at(0.0)
    plan = controller.initial_solve(x, poses)
    kinds = [controller.step(0.01 * k, x, poses)[1].fallback for k in range(30)]
    first_brake = kinds.index("brake")
    assert 0 < first_brake and set(kinds[:first_brake]) == {"previous_plan"} and set(kinds[first_brake:]) == {"brake"}
    deviation = [np.max(np.abs(shift(plan.xs, 0.2 * (k + 1))[0][:7] - x[:7])) for k in range(30)]
    assert deviation[first_brake - 1] <= TRACK_DEVIATION < deviation[first_brake]


def test_the_brake_compensates_gravity_and_takes_the_velocity_down(scenario, robot, ocp_k2):
    """Once no plan is left: tau = g(q) - M(q) v / BRAKE_TIME (pinocchio's M and g the oracle),
    and on the plant the arm's speed falls instead of coasting as under a bare gravity hold."""
    from csqp.mpc import BRAKE_TIME

    controller = MpcController(ocp_k2, _SolvesOnce(SQPSolver(ocp_k2), _failed_with_nan), max_iter=3)
    sim = Simulator(robot, scenario)
    sim.reset(v=np.full(7, 1.5))
    data = robot.model.createData()
    speeds = []
    for _ in range(50):  # 0.5 s at the MPC period, torque held between updates as in the harness
        x = np.concatenate([sim.q, sim.v])
        tau, kind = controller._fallback(x)
        assert kind == "brake"
        expected = pin.computeGeneralizedGravity(robot.model, data, sim.q) - pin.crba(robot.model, data, sim.q) @ sim.v / BRAKE_TIME
        np.testing.assert_allclose(tau, expected, atol=1e-8)
        for _ in range(10):
            sim.step(tau)
        speeds.append(float(np.abs(sim.v).max()))
    assert speeds[-1] < 0.2 * 1.5 and all(b <= a + 1e-9 for a, b in zip(speeds[5:], speeds[6:]))


def test_a_budget_spent_before_the_first_step_is_not_a_new_plan(scenario, robot, ocp_k2):
    """Applying the returned warm start as a fresh plan would hold its last node's torque for
    ever (with a 2 ms budget at K = 40 the arm was driven open loop until the simulation
    diverged); the controller falls back instead: the previous plan, then the brake."""
    controller = MpcController(ocp_k2, _SolvesOnce(SQPSolver(ocp_k2), _out_of_time), max_iter=3, time_budget=1e-3)
    x = np.concatenate([scenario.q0, np.zeros(7)])
    poses = ocp_k2.obstacle_poses_at(0.0)
    plan = controller.initial_solve(x, poses)
    records = [controller.step(0.01 * k, shift(plan.xs, min(0.2 * (k + 1), 20.0))[0], poses)[1] for k in range(101)]  # the arm on the plan
    assert [r.status for r in records] == ["time_budget"] * 101
    assert [r.fallback for r in records] == ["previous_plan"] * 99 + ["brake"] * 2
    assert controller.plan is plan
    assert Result(plan.xs, plan.us, Status.TIME_BUDGET, 1, 3, 1.0, 0.5, 0.0).new_plan


def test_simulate_writes_log_summary_plots_and_animation(tmp_path):
    """The main job's path: the generated C solver (default), built on demand, in the closed loop."""
    request = SimulationRequest(scenario="panda_sphere", K=5, duration=0.2, out=tmp_path)
    assert request.solver == "native"
    summary = simulate(request, progress=None)
    for name in ("log.npz", "summary.json", "distances.png", "solve_time.png", "goal_distance.png", "ee_path.png", "animation.html"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert json.loads((tmp_path / "summary.json").read_text())["mpc_steps"] == 20 == summary["mpc_steps"]
    log = load_log(tmp_path / "log.npz")
    assert log["q"].shape == (200, 7) and log["true_distances"].shape == (200, 12, 4)
    assert summary["min_distance_all"] == log["true_distances"].min()  # the summary is the log's
    assert set(summary["status_counts"]) <= {"converged", "max_iter"}, summary["status_counts"]


def test_robust_margin_is_planned_and_the_scenarios_margin_judged(scenario):
    """--robust-margin M: the solver's nodes carry eps + M (node 1 may be relaxed), the summary
    judges against eps; a negative or non-finite margin is refused."""
    from csqp.closed_loop import run

    result = run(SimulationRequest(scenario="panda_sphere", K=5, duration=0.1, robust_margin=0.02, animation=False), progress=None)
    margins = result.solver.node_params()[2:, result.solver.ocp.layout.eps]
    np.testing.assert_allclose(margins, scenario.ocp.eps + 0.02)
    assert result.summary["eps"] == scenario.ocp.eps and result.summary["configuration"]["robust_margin"] == 0.02
    for bad in (-0.01, float("nan")):
        with pytest.raises(ValueError, match="robust margin"):
            run(SimulationRequest(scenario="panda_sphere", K=5, duration=0.1, robust_margin=bad), progress=None)


def test_simulate_rejects_unknown_variant_and_profile(tmp_path):
    with pytest.raises(ValueError, match="unknown variant"):
        simulate(SimulationRequest(scenario="panda_sphere", variant="windy", out=tmp_path), progress=None)
    with pytest.raises(ValueError, match="unknown profile"):
        simulate(SimulationRequest(scenario="panda_sphere", profile="fast", out=tmp_path), progress=None)


def test_feedback_needs_a_solver_with_gains(ocp_k2):
    with pytest.raises(ValueError, match="provides no feedback gains"):
        MpcController(ocp_k2, SQPSolver(ocp_k2), max_iter=10, feedback=True)


def test_prepare_ahead_needs_a_solver_with_a_preparation_phase(ocp_k2):
    with pytest.raises(ValueError, match="no preparation phase"):
        MpcController(ocp_k2, SQPSolver(ocp_k2), max_iter=1, prepare_ahead=True)


class _GainSolver:
    """A solver returning a fixed plan and gain, to check how the controller applies them."""

    def __init__(self, plan: Result, gain: np.ndarray):
        self.plan, self.gain = plan, gain

    def solve(self, x0, params, warm_start=None, max_iter=None, time_budget=None) -> Result:
        return self.plan

    def feedback_gain(self) -> np.ndarray:
        return self.gain


def test_feedback_corrects_the_deviation_from_the_plan_and_respects_the_limits(scenario, ocp_k2):
    rng = np.random.default_rng(3)
    x0 = np.concatenate([scenario.q0, rng.standard_normal(7)])
    xs = np.tile(x0, (21, 1))
    xs[1, 7:] += ocp_k2.dt * 2.0  # the plan accelerates every joint at 2 rad/s^2 over its first interval
    us = np.tile(np.array(ocp_k2.gravity(scenario.q0)).ravel(), (20, 1))
    gain = rng.standard_normal((7, 14))
    plan = Result(xs, us, Status.CONVERGED, 1, 1, 0.0, 0.0, 0.0)
    controller = MpcController(ocp_k2, _GainSolver(plan, gain), max_iter=1, feedback=True)
    tau, _ = controller.step(0.0, x0, np.zeros((4, 12)))
    elapsed = 0.004
    on_plan = np.concatenate([x0[:7] + elapsed * x0[7:] + 0.5 * elapsed**2 * 2.0, x0[7:] + elapsed * 2.0])
    np.testing.assert_allclose(controller.torque(tau, on_plan, elapsed, controller.feedback_law()), tau, atol=1e-12)
    dx = 1e-3 * rng.standard_normal(14)
    np.testing.assert_allclose(controller.torque(tau, on_plan + dx, elapsed, controller.feedback_law()), tau + gain @ dx, atol=1e-12)
    limit = ocp_k2.robot.effort_limit
    assert np.all(np.abs(controller.torque(tau, on_plan + 1e3, elapsed, controller.feedback_law())) <= limit)
    controller.solver = _SolvesOnce(controller.solver, _failed_with_nan)
    controller.solver.calls = 1  # the next solve fails: the fallback tracks the plan instead of applying its gain
    held, record = controller.step(0.01, x0, np.zeros((4, 12)))
    assert record.fallback == "previous_plan" and controller.gain is None
    law = controller.feedback_law()
    assert law is not None and not np.array_equal(law.gain, gain)
    np.testing.assert_allclose(law.x0, shift(xs, 0.2)[0], atol=1e-12)


def test_a_plan_beyond_the_effort_limits_is_applied_saturated_and_counted(scenario, ocp_k2):
    """From deep inside an obstacle a plan can ask for 1e5 N m (the simulator then diverged): the
    applied torque is clipped to the limits, as the robot's torque interface would, and counted."""
    x0 = np.concatenate([scenario.q0, np.zeros(7)])
    limit = ocp_k2.robot.effort_limit
    us = np.tile(1e5 * np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 0.0]), (20, 1))
    plan = Result(np.tile(x0, (21, 1)), us, Status.MAX_ITER, 10, 100, np.nan, 0.0, 1.0)
    controller = MpcController(ocp_k2, _GainSolver(plan, np.zeros((7, 14))), max_iter=1)
    tau, _ = controller.step(0.0, x0, np.zeros((4, 12)))
    applied = controller.torque(tau, x0, 0.001, controller.feedback_law())
    np.testing.assert_array_equal(applied, np.clip(us[0], -limit, limit))
    assert controller.saturated_samples == 1
    within = 0.5 * limit
    np.testing.assert_array_equal(controller.torque(within, x0, 0.002, None), within)
    assert controller.saturated_samples == 1
    law = FeedbackLaw(np.ones((7, 14)), x0, x0)  # a NaN measurement must not reach the torque
    np.testing.assert_array_equal(controller.torque(within, np.full(14, np.nan), 0.002, law), within)


def test_the_observer_s_estimate_is_subtracted_before_the_clip_and_reaches_dead_reckoning(scenario, robot, ocp_k2):
    x0 = np.concatenate([scenario.q0, np.zeros(7)])
    limit = ocp_k2.robot.effort_limit
    observer = DisturbanceObserver(robot.model, 0.001, 0.5 * limit)
    estimator = DeadReckoning(robot.model, 0.001)
    controller = MpcController(ocp_k2, _GainSolver(Result(np.tile(x0, (21, 1)), np.zeros((20, 7)), Status.CONVERGED, 1, 1, 0.0, 0.0, 0.0),
                                                   np.zeros((7, 14))), max_iter=1, observer=observer, estimator=estimator)  # fmt: skip
    estimator.measured(x0)
    push = np.array([3.0, -2.0, 1.0, 0.5, -0.5, 0.2, 40.0])  # the last one beyond the observer's limit (6 N m)
    observer.estimate = push.copy()
    tau = 0.5 * limit
    applied = controller.torque(tau, x0, 0.0, None)  # the first measurement: no residual yet, the estimate stays
    np.testing.assert_allclose(applied, np.clip(tau - observer.gain * np.clip(push, -0.5 * limit, 0.5 * limit), -limit, limit))
    carried = estimator.estimate()  # dead reckoning integrates what was sent plus the push
    np.testing.assert_allclose(carried[7:], 0.001 * pin.aba(robot.model, robot.model.createData(), scenario.q0, np.zeros(7), applied + push))


def test_simulate_with_feedback_logs_torques_that_vary_between_updates(tmp_path):
    request = SimulationRequest(scenario="panda_sphere", K=5, duration=0.1, out=tmp_path, animation=False, feedback=True)
    summary = simulate(request, progress=None)
    assert summary["configuration"]["feedback"]
    tau = load_log(tmp_path / "log.npz")["tau"]
    assert np.all(np.isfinite(tau))
    assert np.abs(np.diff(tau[1:10], axis=0)).max() > 0  # corrected at 1 kHz, not held for 10 ms


@pytest.mark.parametrize("variant", ["static", "moving_obstacle"])
def test_swept_rows_keep_the_true_arm_above_eps_through_a_crossing(scenario, robot, build_cache, variant):
    """Through the crossing after the first goal switch (t = 4-5.5 s) the node-only loop dips
    below eps between nodes; swept rows with predicted obstacles keep the true (coal, 1 kHz)
    distance at eps - 1 mm or more. Generated C solver."""
    from csqp.native import native_solver
    from csqp.prediction import ConstantVelocityPredictor

    eps = scenario.ocp.eps
    minima = {}
    for safety in ("nodes", "swept"):
        ocp = OCP(scenario, robot, OcpOptions(K=5, safety=safety))
        solver = native_solver(ocp, tolerance=scenario.solver.sqp_termination_tolerance, cache_dir=build_cache, progress=None)
        controller = MpcController(ocp, solver, max_iter=10, predictor=ConstantVelocityPredictor())
        log = run_closed_loop(scenario, robot, controller, variant, duration=5.5)
        crossing = log["t"] >= 4.0
        minima[safety] = log["true_distances"][crossing].min()
        assert not np.any(log["fallback"] != "")
    assert minima["nodes"] < eps - 1e-3 < minima["swept"], minima


class _Clock:
    """csqp.mpc's clock in the latency tests: only the slow solvers move it, so latency mode sees
    exactly their delays however loaded the machine is (a real sleep of 3.5 ms measured over 10 ms
    under a CI run beside two fuzzing jobs)."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch) -> _Clock:
    fake = _Clock()
    monkeypatch.setattr("csqp.mpc.time", fake)
    return fake


class _SlowSolver:
    """A usable plan after a fixed delay on `clock`; u0 is the call count, so the log shows when each arrives."""

    def __init__(self, ocp, seconds: float, clock: _Clock | None = None):
        self.ocp, self.seconds, self.clock, self.calls = ocp, seconds, clock, 0

    def solve(self, x0, params, warm_start=None, max_iter=None, time_budget=None):
        if self.clock is not None:
            self.clock.now += self.seconds
        self.calls += 1
        us = np.full((self.ocp.N, self.ocp.nu), float(self.calls))
        return Result(xs=np.tile(x0, (self.ocp.N + 1, 1)), us=us, status=Status.CONVERGED, iterations=1, qp_iterations=1,
                      kkt=0.0, cost=0.0, max_violation=0.0)  # fmt: skip


@pytest.mark.parametrize("latency", [False, True])
def test_latency_mode_applies_each_torque_after_its_solve_time(scenario, robot, ocp_k2, latency, clock):
    solver = _SlowSolver(ocp_k2, 0.0035, clock)
    controller = MpcController(ocp_k2, solver, max_iter=10)
    controller.plan = solver.solve(np.concatenate([scenario.q0, scenario.v0]), None)  # initial_solve's role
    controller.initial_solve = lambda x, poses: None
    log = run_closed_loop(scenario, robot, controller, duration=0.1, latency=latency)
    first = log["tau"][:, 0]
    changes = np.flatnonzero(np.diff(first)) + 1  # samples where a new torque took effect
    updates = np.arange(0, 100, 10)
    if latency:  # 3.5 ms of solve: 4 samples late, before the next update
        np.testing.assert_array_equal(changes, updates + 4)
        assert np.allclose(log["latency"], 0.004) and int(log["skipped_updates"]) == 0
    else:
        assert set(changes) <= set(updates)
        assert np.all(log["latency"] == 0)


def test_latency_mode_with_feedback_applies_each_gain_with_its_torque(scenario, robot, ocp_k2):
    """Latency + 1 kHz feedback: a plan's gain and nominal reach the plant with its torque, after
    the solve time, and correct it from then on, measured from the plan's own start; before that,
    the previous torque with the previous law (here: none) stays."""
    rng = np.random.default_rng(5)
    x0 = np.concatenate([scenario.q0, scenario.v0])
    plan = Result(np.tile(x0, (21, 1)), np.tile(np.array(ocp_k2.gravity(scenario.q0)).ravel(), (20, 1)), Status.CONVERGED,
                  1, 1, 0.0, 0.0, 0.0)  # fmt: skip
    gain = 1e-3 * rng.standard_normal((7, 14))

    class _SlowGainSolver(_GainSolver):
        def solve(self, *args, **kwargs):
            import time

            time.sleep(0.0035)
            return self.plan

    controller = MpcController(ocp_k2, _SlowGainSolver(plan, gain), max_iter=1, feedback=True)
    log = run_closed_loop(scenario, robot, controller, duration=0.03, latency=True)
    tau, q, v = log["tau"], log["q"], log["v"]
    arrived = np.flatnonzero(np.any(tau != 0, axis=1))[0]  # the first torque reached the plant
    assert 4 <= arrived < 10 and np.all(tau[:arrived] == 0)
    for k in (arrived, arrived + 3, 15):  # corrected by its own plan's law, elapsed from t = 0 / 0.01
        t_plan = 0.0 if k < 10 + arrived else 0.01
        law = controller.feedback_law()
        x = np.concatenate([q[k], v[k]])
        elapsed = log["t"][k] - t_plan
        nominal = np.concatenate([law.x0[:7] + elapsed * law.x0[7:], law.x0[7:]])  # the plan is at rest
        np.testing.assert_allclose(tau[k], plan.us[0] + gain @ (x - nominal), atol=1e-9)


def test_latency_mode_skips_updates_while_a_solve_runs_on(scenario, robot, ocp_k2, clock):
    solver = _SlowSolver(ocp_k2, 0.015, clock)  # 1.5 periods
    controller = MpcController(ocp_k2, solver, max_iter=10)
    controller.plan = solver.solve(np.concatenate([scenario.q0, scenario.v0]), None)
    controller.initial_solve = lambda x, poses: None
    log = run_closed_loop(scenario, robot, controller, duration=0.1, latency=True)
    assert int(log["skipped_updates"]) == 5 and log["t_mpc"].size + int(log["skipped_updates"]) == 10
    assert np.all(np.isfinite(log["tau"]))


def test_goal_preview_makes_the_switch_step_start_converged(scenario, robot, build_cache):
    """With a 0.3 s goal preview the step at the first switch (t = 4 s) needs at most 2 SQP
    iterations (10, the cap, without it), and the loop around it does the same job: the goal is
    reached as well and the crossing keeps the same clearance to 1 mm. Generated C solver."""
    from csqp.native import native_solver
    from csqp.prediction import ConstantVelocityPredictor

    ocp = OCP(scenario, robot, OcpOptions(K=5, safety="swept"))
    runs = {}
    for preview in (0.0, 0.3):
        make = lambda: native_solver(ocp, tolerance=scenario.solver.sqp_termination_tolerance, cache_dir=build_cache, progress=None)  # noqa: E731
        controller = MpcController(ocp, make(), max_iter=10, predictor=ConstantVelocityPredictor(), preview=preview,
                                   preview_solver=make() if preview else None)  # fmt: skip
        log = run_closed_loop(scenario, robot, controller, duration=5.5)
        switch = int(np.flatnonzero(np.isclose(log["t_mpc"], 4.0))[0])
        runs[preview] = (log, int(log["sqp_iterations"][switch]))
        if preview:
            window = (log["t_mpc"] >= 3.7) & (log["t_mpc"] < 4.0)
            # never outside the window; inside it a preview runs when this step's solve left time in
            # the period (a loaded machine can skip a few)
            assert np.all(log["preview_time"][~window] == 0) and np.mean(log["preview_time"][window] > 0) >= 0.5
    assert runs[0.0][1] >= 5 and runs[0.3][1] <= 2, (runs[0.0][1], runs[0.3][1])
    crossing = [log["true_distances"][log["t"] >= 4.0].min() for log, _ in runs.values()]
    assert abs(crossing[0] - crossing[1]) < 1e-3
    final = [np.linalg.norm(_ee(robot, log["q"][-1]) - scenario.goal("B").translation) for log, _ in runs.values()]
    assert max(final) < 0.02


def _ee(robot, q):
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return data.oMf[robot.ee_frame_id].translation


def test_goal_preview_needs_its_own_solver(ocp_k2):
    with pytest.raises(ValueError, match="its own solver instance"):
        MpcController(ocp_k2, _SlowSolver(ocp_k2, 0.0), max_iter=1, preview=0.3)


def test_latency_mode_counts_the_preview_as_busy_time(scenario, robot, clock):
    """A preview that runs past the next update skips it, as a long solve does (goals switching
    every 0.1 s, a preview taking 1.5 periods)."""
    import dataclasses

    fast = dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, switch_period=0.1))
    ocp = OCP(fast, robot, OcpOptions(K=1))
    solver, preview = _SlowSolver(ocp, 0.0), _SlowSolver(ocp, 0.015, clock)
    controller = MpcController(ocp, solver, max_iter=10, preview=0.02, preview_solver=preview)
    controller.plan = solver.solve(np.concatenate([fast.q0, fast.v0]), None)
    controller.initial_solve = lambda x, poses: None
    log = run_closed_loop(fast, robot, controller, duration=0.25, latency=True)
    # previews at 0.08, 0.18 (two periods before each switch) skip the updates at 0.09 and 0.19
    assert preview.calls == 2 and int(log["skipped_updates"]) == 2
    assert not np.any(np.isclose(log["t_mpc"][:, None], [0.09, 0.19]))
    assert log["t_mpc"].size + int(log["skipped_updates"]) == 25
