"""Receding-horizon control: warm-start shifting, goal schedule, fallbacks (the loop that steps a
plant is csqp.harness).

Every MPC period the controller takes the measured state and the obstacles' current poses,
shifts the previous plan by one period (linear interpolation between nodes, last node held),
solves, and returns the first torque. A failed solve never reaches the robot as NaN: it falls
back to the previous plan, tracked: its torque at its age plus a 1 kHz joint-space PD toward its
state, tau + M(q_plan) (TRACK_KP (q_plan - q) + TRACK_KD (v_plan - v)) (the plan's torques
replayed open loop drifted off it: 22 rad/s and into an obstacle after 1 s of time-budget exits
in a 20-self-pair scene); once that plan has run out, or the arm is more than TRACK_DEVIATION
from it (the plan no longer says where the arm is), to a brake: the gravity torque minus
M(q) v / BRAKE_TIME, which compensates gravity and takes the arm's velocity down by 1 - MPC
period / BRAKE_TIME per update (a bare gravity hold keeps whatever velocity the arm has: after a
stale plan the Panda coasted at up to 170 rad/s). A state measurement that is
not finite is replaced, while an estimator is given and its estimate recent, by the last good
state carried through the dynamics (csqp.estimation), and the MPC solves from that. With a
disturbance observer (csqp.disturbance), every torque sent has the estimated unmodelled joint
torque (a push) subtracted, so the plant moves as the plans assume.

Goal preview (`preview` > 0, with a second solver instance): the schedule says when the goal
changes, so during the `preview` seconds before a switch, after each step's torque is out, a few
iterations of the next goal's problem run from the state the current plan predicts for the
switch time. The switch step then starts from that (nearly converged) solution instead of the
old goal's plan, whose warm start made it the slowest step of a run (10 SQP iterations). The
preview's time is reported apart (`preview_time`): it is spent after the torque is sent.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from csqp.disturbance import DisturbanceObserver
from csqp.estimation import DeadReckoning
from csqp.ocp import OCP
from csqp.prediction import ObstaclePredictor, StaticPredictor
from csqp.scenario import Scenario
from csqp.solver import Result, Solver, Status, WarmStart

BRAKE_TIME = 0.2  # s: the fallback brake's time constant (velocity / BRAKE_TIME is its deceleration)
# the previous plan's tracking: critically damped at 20 rad/s, at the plant's rate (as a robot's
# joint impedance controller); beyond TRACK_DEVIATION rad (any joint) the brake takes over
TRACK_KP, TRACK_KD, TRACK_DEVIATION = 400.0, 40.0, 0.05
PREVIEW_PERIOD_FRACTION = 0.5  # a goal preview stops when solve + preview reach this share of the MPC period


def shift(values: np.ndarray, fraction: float) -> np.ndarray:
    """Trajectory sampled `fraction` of a node later: row k becomes values(k + fraction), last held."""
    position = np.arange(values.shape[0]) + fraction
    lower = np.minimum(np.floor(position).astype(int), values.shape[0] - 1)
    upper = np.minimum(lower + 1, values.shape[0] - 1)
    weight = (position - np.floor(position))[:, None]
    return (1 - weight) * values[lower] + weight * values[upper]


def goal_index(scenario: Scenario, t: float) -> int:
    """Index into scenario.goals of the goal active at time t (the schedule repeats)."""
    schedule = scenario.simulation
    name = schedule.goal_sequence[int(t // schedule.switch_period) % len(schedule.goal_sequence)]
    return [g.name for g in scenario.goals].index(name)


@dataclass(frozen=True)
class FeedbackLaw:
    """tau + gain (x - nominal(elapsed)), nominal from a plan's first interval (x0 -> x1)."""

    gain: np.ndarray
    x0: np.ndarray
    x1: np.ndarray


@dataclass
class StepRecord:
    t: float
    solve_time: float
    status: str
    sqp_iterations: int
    qp_iterations: int
    kkt: float
    goal_index: int
    fallback: str  # "", "previous_plan" or "brake"
    latency: float = 0.0  # s from the measurement to the torque reaching the plant (harness latency mode)
    # what the plan promises for its first interval, min over pairs: the lower bound on d over
    # [t, t + dt] (swept rows) or d at t + dt (node rows); NaN without a plan or row values
    planned_clearance: float = math.nan
    preview_time: float = 0.0  # s spent after the torque on the next goal's problem (goal preview)


@dataclass
class MpcController:
    """Warm-started MPC over one OCP and one Solver back-end."""

    ocp: OCP
    solver: Solver
    max_iter: int
    time_budget: float | None = None
    eps: float | None = None
    feedback: bool = False  # apply the solver's local gain at every plant step between updates
    # after each solve, run the solver's preparation phase for the next step (solvers with prepare())
    prepare_ahead: bool = False
    plan: Result | None = None
    plan_age: int = 0  # MPC periods since `plan` was computed
    fallbacks: dict[str, int] = field(default_factory=lambda: {"previous_plan": 0, "brake": 0})
    saturated_samples: int = 0  # plant samples whose torque was clipped to the effort limits
    solver_errors: int = 0  # solves that raised (handled as failed solves)
    # solves whose node functions failed (a coal query without an answer at any tolerance), by
    # the solver's message (pair and node); and coal queries answered only at a looser tolerance
    evaluation_failures: dict[str, int] = field(default_factory=dict)
    distance_retries: int = 0
    ignored_measurements: int = 0  # non-finite obstacle measurements the predictor did not get
    gain: np.ndarray | None = None  # (nu, nx) feedback of the current plan, None when holding
    # obstacle poses over the horizon from the measured ones; default: held as measured
    predictor: ObstaclePredictor = field(default_factory=StaticPredictor)
    # goal preview (module docstring): seconds before a switch, its solver, SQP iterations per step
    preview: float = 0.0
    preview_solver: Solver | None = None
    preview_iterations: int = 3
    preview_plan: Result | None = None
    # a state measurement that is not finite: solve from the last good one carried through the
    # dynamics (csqp.estimation) while it is recent enough; without one, the fallbacks
    estimator: DeadReckoning | None = None
    dead_reckoned: int = 0  # MPC steps solved from the estimate
    # unmodelled joint torques (a push) estimated at the plant's rate and subtracted from every
    # torque sent (csqp.disturbance); None: torques go out as planned
    observer: DisturbanceObserver | None = None
    _observed_at: float = field(default=float("nan"), repr=False)
    _last_known: np.ndarray | None = field(default=None, repr=False)  # last finite state used (measured or estimated)
    _tracking: FeedbackLaw | None = field(default=None, repr=False)  # a previous-plan fallback's PD toward that plan

    def __post_init__(self) -> None:
        if self.feedback and not hasattr(self.solver, "feedback_gain"):
            raise ValueError(f"{type(self.solver).__name__} provides no feedback gains (use the native solver)")
        if self.prepare_ahead and not hasattr(self.solver, "prepare"):
            raise ValueError(f"{type(self.solver).__name__} has no preparation phase (use the native solver)")
        if self.preview > 0 and self.preview_solver is None:
            raise ValueError("a goal preview needs its own solver instance (preview_solver)")

    @property
    def period_fraction(self) -> float:
        return self.ocp.scenario.simulation.mpc_period / self.ocp.dt

    def _params(self, t: float):
        """The parameters of the OCP starting at t: node k's obstacles as predicted for t + k dt."""
        goal = self.ocp.scenario.goals[goal_index(self.ocp.scenario, t)]
        poses, velocities = self.predictor.predict(t + self.ocp.dt * np.arange(self.ocp.N + 1))
        return self.ocp.params(goal.name, obstacle_poses=poses, eps=self.eps, obstacle_velocities=velocities)

    def initial_solve(self, x0: np.ndarray, obstacle_poses: np.ndarray) -> Result | None:
        """One cold solve at t = 0 from the quasi-static guess (not part of the MPC statistics).
        None when the solver raised: the loop starts without a plan (its first step solves cold)."""
        max_iter = self.ocp.scenario.solver.initial_solve_max_iters
        self._observe(0.0, obstacle_poses)
        result = self._solve(x0, self.ocp.relax_first_interval(x0, self._params(0.0)), None, max_iter)
        if result is None:
            return None
        if result.status != Status.BAD_INPUT and np.all(np.isfinite(result.us)):
            self.plan, self.plan_age = result, 0
        self._prepare_next(0.0, x0)  # the first MPC step is at t = 0 too
        return result

    def _solve(self, x, params, warm: WarmStart | None, max_iter: int, time_budget: float | None = None) -> Result | None:
        """The solver's result, or None when it raised (counted): a raising solver (a bug, an
        injected fault) is a failed solve, never the end of the loop."""
        try:
            return self.solver.solve(x, params, warm, max_iter=max_iter, time_budget=time_budget)
        except Exception:
            self.solver_errors += 1
            return None

    def _observe(self, t: float, obstacle_poses: np.ndarray) -> None:
        """Hand a measurement to the predictor once per time (initial_solve and step share t = 0).
        A non-finite one (a perception dropout) is ignored and counted: the predictor goes on from
        the last good measurements."""
        if t != self._observed_at:
            self._observed_at = t
            if not np.all(np.isfinite(obstacle_poses)):
                self.ignored_measurements += 1
                return
            self.predictor.observe(t, obstacle_poses)

    def _warm_start(self, x: np.ndarray, t: float) -> WarmStart | None:
        """The previous plan shifted to t; at a goal switch, the preview of the new goal if any."""
        if self._switches_at(t) and self.preview_plan is not None:
            return self._from_preview(x)
        if self.plan is None:
            return None
        fraction = self.period_fraction * (self.plan_age + 1)
        xs, us = shift(self.plan.xs, fraction), shift(self.plan.us, fraction)
        xs[0] = x
        return WarmStart(xs, us, self.plan.duals)

    def _from_preview(self, x: np.ndarray) -> WarmStart:
        """The preview's solution started at x."""
        xs = self.preview_plan.xs.copy()
        xs[0] = x
        return WarmStart(xs, self.preview_plan.us.copy(), self.preview_plan.duals)

    def _switches_at(self, t: float) -> bool:
        """Whether the goal at t differs from the goal one MPC period earlier."""
        period = self.ocp.scenario.simulation.mpc_period
        return t >= period and goal_index(self.ocp.scenario, t) != goal_index(self.ocp.scenario, t - period)

    def _next_switch(self, t: float) -> float | None:
        """Time of the first goal switch after t within the preview window, None if there is none."""
        schedule = self.ocp.scenario.simulation
        switch = (math.floor(t / schedule.switch_period + 1e-9) + 1) * schedule.switch_period
        return switch if switch - t <= self.preview + 1e-9 and goal_index(self.ocp.scenario, switch) != goal_index(self.ocp.scenario, t) else None

    def _preview(self, t: float, solve_time: float) -> float:
        """A few iterations of the next goal's problem from the current plan's state at the switch
        (goal preview), within what the period leaves after this step's solve; returns the time spent."""
        switch = self._next_switch(t) if self.preview > 0 and self.plan is not None else None
        if switch is None:
            return 0.0
        budget = PREVIEW_PERIOD_FRACTION * self.ocp.scenario.simulation.mpc_period - solve_time
        if budget <= 0:
            return 0.0
        tic = time.perf_counter()
        nodes = (switch - t) / self.ocp.dt
        x_switch = shift(self.plan.xs, nodes)[0]
        if self.preview_plan is not None:
            warm = self._from_preview(x_switch)
        else:  # the plan held at its switch-time state: a rest start for the new goal
            warm = WarmStart(np.repeat(x_switch[None], self.ocp.N + 1, axis=0), np.repeat(shift(self.plan.us, nodes)[:1], self.ocp.N, axis=0), None)
        params = self.ocp.relax_first_interval(x_switch, self._params(switch))
        try:
            result = self.preview_solver.solve(x_switch, params, warm, max_iter=self.preview_iterations, time_budget=budget)
        except Exception:  # a failed preview only leaves the switch step its usual warm start
            result = None
        if result is not None and result.new_plan and np.all(np.isfinite(result.us)):
            self.preview_plan = result
        return time.perf_counter() - tic

    def _fallback(self, x: np.ndarray) -> tuple[np.ndarray, str]:
        """(torque, kind); sets the tracking law of a previous-plan fallback (`feedback_law`)."""
        horizon_periods = round(self.ocp.N / self.period_fraction)  # MPC periods one plan covers
        self._tracking = None
        if self.plan is not None and self.plan_age + 1 < horizon_periods:
            self.plan_age += 1
            age = self.period_fraction * self.plan_age
            nominal, nominal_next = shift(self.plan.xs, age)[0], shift(self.plan.xs, age + 1.0)[0]
            q_plan = nominal[: self.ocp.nq]
            if not np.all(np.isfinite(x)) or np.max(np.abs(x[: self.ocp.nq] - q_plan)) <= TRACK_DEVIATION:
                inertia = np.array(self.ocp.symbolic.crba(q_plan))
                self._tracking = FeedbackLaw(-np.hstack([TRACK_KP * inertia, TRACK_KD * inertia]), nominal, nominal_next)
                return shift(self.plan.us, age)[0], "previous_plan"
            self.plan = None  # off the plan: brake, and do not come back to it
        if not np.all(np.isfinite(x)):  # no state to brake on: hold gravity at the last known pose
            if self._last_known is None:
                return np.zeros(self.ocp.nu), "brake"
            x = np.concatenate([self._last_known[: self.ocp.nq], np.zeros(self.ocp.nx - self.ocp.nq)])
        q, v = x[: self.ocp.nq], x[self.ocp.nq :]
        inertia = np.array(self.ocp.symbolic.crba(q))
        return np.array(self.ocp.gravity(q)).ravel() - inertia @ v / BRAKE_TIME, "brake"

    def step(self, t: float, x: np.ndarray, obstacle_poses: np.ndarray) -> tuple[np.ndarray, StepRecord]:
        """Torque to apply from t until the next update, and what happened."""
        x = self._state_for(x)
        if np.all(np.isfinite(x)):
            self._last_known = x
        self._observe(t, obstacle_poses)
        params = self.ocp.relax_first_interval(x, self._params(t))
        warm = self._warm_start(x, t)
        tic = time.perf_counter()
        result = self._solve(x, params, warm, self.max_iter, self.time_budget)
        solve_time = time.perf_counter() - tic
        self._count_evaluation_trouble(result)
        fallback, planned = "", math.nan
        if result is not None and result.new_plan and np.all(np.isfinite(result.us)):
            self.plan, self.plan_age, self._tracking = result, 0, None
            tau = result.us[0].copy()
            planned = self._planned_clearance(params)
            self.gain = self._checked_gain() if self.feedback else None
        else:
            tau, fallback = self._fallback(x)
            self.fallbacks[fallback] += 1
            self.gain = None
        status, iterations, qp_iterations, kkt = ("solver_error", 0, 0, math.nan) if result is None else \
            (result.status.value, result.iterations, result.qp_iterations, result.kkt)  # fmt: skip
        record = StepRecord(t, solve_time, status, iterations, qp_iterations, kkt, goal_index(self.ocp.scenario, t), fallback,
                            planned_clearance=planned)  # fmt: skip
        if self._switches_at(t):
            self.preview_plan = None  # used by this step's warm start
        record.preview_time = self._preview(t, solve_time)
        self._prepare_next(t + self.ocp.scenario.simulation.mpc_period, x)
        return tau, record

    def _state_for(self, x: np.ndarray) -> np.ndarray:
        """The measured state, or while it is not finite the estimator's carried-forward one (if any)."""
        if self.estimator is None or self.estimator.measured(x):
            return x
        estimate = self.estimator.estimate()
        if estimate is None:
            return x
        self.dead_reckoned += 1
        return estimate

    def _count_evaluation_trouble(self, result: Result | None) -> None:
        if result is None:
            return
        self.distance_retries += result.distance_retries
        if result.status is Status.EVAL_FAILED:
            message = result.message or "a node function failed"
            self.evaluation_failures[message] = self.evaluation_failures.get(message, 0) + 1

    def _planned_clearance(self, params) -> float:
        """min over node 1's obstacle rows of row + eps_1 (solvers that expose their row values)."""
        values = getattr(self.solver, "constraints", None)
        if values is None or not self.ocp.n_obstacle_rows:
            return math.nan
        eps = np.asarray(params.eps, dtype=float)
        return float(np.min(values()[0][: self.ocp.n_obstacle_rows]) + (eps[1] if eps.ndim else eps))

    def _prepare_next(self, t_next: float, x: np.ndarray) -> None:
        """With prepare_ahead: the solver's preparation for the step at t_next, from the warm start
        and parameters as far as known now (obstacles as predicted now). If they hold, that step's
        solve only evaluates node 0 before its first QP; otherwise it is solved as usual."""
        if self.prepare_ahead and self.plan is not None and np.all(np.isfinite(x)):
            self.solver.prepare(self._params(t_next), self._warm_start(x, t_next))

    def _checked_gain(self) -> np.ndarray | None:
        gain = self.solver.feedback_gain()
        return gain if np.all(np.isfinite(gain)) else None

    def feedback_law(self) -> FeedbackLaw | None:
        """The 1 kHz correction that goes with the last torque: a previous-plan fallback's tracking
        PD, else the plan's solver gain (with `feedback`), else None (the brake, or no feedback).
        A torque carries it when it reaches the plant later (latency mode)."""
        if self._tracking is not None:
            return self._tracking
        if self.gain is None or self.plan is None:
            return None
        return FeedbackLaw(self.gain, self.plan.xs[0].copy(), self.plan.xs[1].copy())

    def torque(self, tau: np.ndarray, x: np.ndarray, elapsed: float, law: FeedbackLaw | None) -> np.ndarray:
        """The torque at `elapsed` s after the measurement its plan started from: tau + K (x -
        x_plan(elapsed)) with the plan's law (feedback_law() when it was computed), tau itself
        without one or when the measurement is not finite; clipped to the effort limits either way, as the robot's torque interface
        would (a plan from inside an obstacle can ask for 1e5 N m; clipped samples are counted).
        With an observer, minus its estimate of the unmodelled torque is added before the clip."""
        limit = self.ocp.robot.effort_limit
        if self.observer is not None:
            self.observer.measured(x)
        if law is not None:
            nq = self.ocp.nq
            acceleration = (law.x1[nq:] - law.x0[nq:]) / self.ocp.dt  # the plan's first interval, as the plant moves
            nominal = np.concatenate([law.x0[:nq] + elapsed * law.x0[nq:] + 0.5 * elapsed**2 * acceleration,
                                      law.x0[nq:] + elapsed * acceleration])  # fmt: skip
            corrected = tau + law.gain @ (x - nominal)
            if np.all(np.isfinite(corrected)):  # a NaN measurement keeps the plan's torque
                tau = corrected
        if self.observer is not None:
            tau = tau + self.observer.compensation()
        clipped = np.clip(tau, -limit, limit)
        if np.any(clipped != tau):
            self.saturated_samples += 1
        if self.observer is not None:
            self.observer.applied(clipped)
        if self.estimator is not None:  # the plant gets the torque sent plus the push, as far as it is known
            self.estimator.applied(clipped if self.observer is None else clipped + self.observer.estimate)
        return clipped
