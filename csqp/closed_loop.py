"""The main job: build the OCP and a solver, run the closed loop, write log, summary and pictures."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from csqp import report
from csqp.constraints import DEFAULT_SAFETY
from csqp.disturbance import OBSERVER_LIMIT_FRACTION, DisturbanceObserver
from csqp.estimation import DeadReckoning
from csqp.faults import FaultyPlant, FaultySolver, parse_faults
from csqp.harness import run_closed_loop, stderr_progress
from csqp.mpc import MpcController
from csqp.ocp import OCP, OcpOptions
from csqp.prediction import DEFAULT_LOOKAHEAD, make_predictor
from csqp.robot import Robot, load_robot
from csqp.scenario import Scenario, load
from csqp.sim import Simulator
from csqp.solver import GAUSS_NEWTON, Solver
from csqp.solver.sqp import SQPSolver, SqpOptions

SOLVERS = ("native", "python")
LATENCY_BUDGET_FRACTION = 0.8  # latency mode's default solve budget, as a fraction of the MPC period
SolverFactory = Callable[[OCP, Scenario, Robot], Solver]


@dataclass(frozen=True)
class SimulationRequest:
    scenario: str
    variant: str = "static"
    solver: str = "native"
    K: int | None = None
    eps: float | None = None
    profile: str | None = None
    penalty: float | None = None
    duration: float | None = None
    time_budget: float | None = None
    out: Path = Path("out")
    animation: bool = True
    feedback: bool = False  # 1 kHz feedback with the solver's gain between MPC updates (native)
    prepare_ahead: bool = False  # run the solver's preparation phase between steps (native): solve time = latency
    safety: str = DEFAULT_SAFETY  # collision rows: csqp.constraints.SAFETY_FORMS
    safety_samples: int = 1
    self_pairs: int | None = None  # self-collision pairs; None: the scenario's self_collision.pairs
    predictor: str = "velocity"  # obstacle prediction over the horizon: csqp.prediction.PREDICTORS
    lookahead: float = DEFAULT_LOOKAHEAD  # s the velocity predictor extrapolates before holding
    latency: bool = False  # torques reach the plant after the measured solve time (csqp.harness)
    robust_margin: float = 0.0  # m the OCP adds to eps (pushes it does not model); the summary judges eps
    faults: str = ""  # injected faults, csqp.faults.parse_faults (e.g. "state_nan@4.1:0.05")
    preview: float = 0.0  # s before each goal switch over which the next goal's problem is prepared (csqp.mpc)
    observer: bool = True  # subtract the estimated unmodelled joint torque (a push) from every torque (csqp.disturbance)
    hessian: str = GAUSS_NEWTON  # the SQP's QP Hessian: csqp.solver.HESSIANS (csqp.solver.quasi_newton)


def make_solver(ocp: OCP, kind: str, tolerance: float, hessian: str = GAUSS_NEWTON) -> Solver:
    """The requested back-end; 'native' is the generated C solver, built (and cached) on demand."""
    if kind == "python":
        return SQPSolver(ocp, SqpOptions(tolerance=tolerance, compiled=ocp.symbolic_distances, hessian=hessian))
    if kind == "native":
        from csqp.native import native_solver

        return native_solver(ocp, tolerance=tolerance, hessian=hessian)
    raise ValueError(f"solver {kind!r} is not one of {SOLVERS}")


@dataclass
class ClosedLoop:
    """One finished closed loop: its summary and what the pictures are drawn from."""

    summary: dict
    log: dict
    scenario: Scenario  # with the run's variant applied
    robot: Robot
    pairs: list[tuple[int, int]]
    eps: float
    solver: Solver


@dataclass
class Setup:
    """The problem of a request and the solver that will run it (built, or found in the cache)."""

    scenario: Scenario
    robot: Robot
    ocp: OCP
    profile: str
    solver: Solver


def prepare(request: SimulationRequest, solver_factory: SolverFactory | None = None) -> Setup:
    """Load the scenario, build the OCP and its solver: everything of `run` before the loop."""
    scenario = load(request.scenario)
    if request.variant not in scenario.variants:
        raise ValueError(f"unknown variant {request.variant!r}; valid: {sorted(scenario.variants)}")
    robot = load_robot(scenario)
    profile = request.profile or scenario.solver.default_profile
    if profile not in scenario.solver.profiles:
        raise ValueError(f"unknown profile {profile!r}; valid: {sorted(scenario.solver.profiles)}")
    options = OcpOptions(K=request.K, penalty_weight=request.penalty, safety=request.safety, safety_samples=request.safety_samples,
                         self_pairs=request.self_pairs)
    ocp = OCP(scenario, robot, options)
    if solver_factory is None:
        solver = make_solver(ocp, request.solver, scenario.solver.sqp_termination_tolerance, request.hessian)
    else:
        solver = solver_factory(ocp, scenario, robot)
    return Setup(scenario, robot, ocp, profile, solver)


def run(request: SimulationRequest, progress=stderr_progress, solver_factory: SolverFactory | None = None) -> ClosedLoop:
    """Run one closed-loop simulation and summarize it; writes nothing. `solver_factory` replaces
    request.solver by another back-end (e.g. a crocoddyl baseline) in the same loop."""
    if not (math.isfinite(request.robust_margin) and request.robust_margin >= 0):
        raise ValueError(f"robust margin must be a finite number >= 0, got {request.robust_margin}")
    faults = parse_faults(request.faults)  # a bad spec fails before the build
    setup = prepare(request, solver_factory)
    scenario, robot, ocp, profile, solver = setup.scenario, setup.robot, setup.ocp, setup.profile, setup.solver
    eps = scenario.ocp.eps if request.eps is None else request.eps
    variant = scenario.with_variant(request.variant)
    budget = request.time_budget
    if request.latency and budget is None:  # a solve that outlasts the period would skip the next update
        budget = LATENCY_BUDGET_FRACTION * scenario.simulation.mpc_period
    preview_solver = None
    if request.preview > 0:
        if solver_factory is not None:
            raise ValueError("the goal preview runs csqp's own solvers only")
        preview_solver = make_solver(ocp, request.solver, scenario.solver.sqp_termination_tolerance, request.hessian)
    controller = MpcController(ocp, solver, scenario.solver.profiles[profile], budget, eps + request.robust_margin, request.feedback,
                               prepare_ahead=request.prepare_ahead, predictor=make_predictor(request.predictor, variant.obstacles, request.lookahead),
                               preview=request.preview, preview_solver=preview_solver,
                               estimator=DeadReckoning(robot.model, scenario.simulation.sim_dt),
                               observer=DisturbanceObserver(robot.model, scenario.simulation.sim_dt, OBSERVER_LIMIT_FRACTION * robot.effort_limit)
                               if request.observer else None)  # fmt: skip
    plant = Simulator(robot, scenario, request.variant)
    if faults:
        plant = FaultyPlant(plant, faults)
        controller.solver = FaultySolver(solver, faults, clock=lambda: plant.t)
    log = run_closed_loop(scenario, robot, controller, request.variant, request.duration, progress, plant, request.latency)
    pairs = scenario.collision_pairs(request.K)
    summary = report.summarize(log, variant, robot, pairs, eps)
    summary["configuration"] = {
        "scenario": scenario.name, "variant": request.variant, "solver": request.solver, "pairs": len(pairs),
        "eps": eps, "profile": profile, "penalty": request.penalty, "time_budget": budget, "latency": request.latency,
        "feedback": request.feedback, "prepare_ahead": request.prepare_ahead, "fallbacks": controller.fallbacks, "dead_reckoned": controller.dead_reckoned,
        "saturated_samples": controller.saturated_samples, "faults": request.faults,
        "solver_errors": controller.solver_errors, "ignored_measurements": controller.ignored_measurements,
        "evaluation_failures": controller.evaluation_failures, "distance_retries": controller.distance_retries,
        "safety": request.safety, "safety_samples": request.safety_samples, "predictor": request.predictor,
        "lookahead": request.lookahead, "robust_margin": request.robust_margin, "self_pairs": len(ocp.self_pairs),
        "preview": request.preview, "observer": request.observer, "hessian": request.hessian,
        "observer_rejected": controller.observer.rejected if controller.observer is not None else 0,
    }  # fmt: skip
    return ClosedLoop(summary, log, variant, robot, pairs, eps, solver)


def simulate(request: SimulationRequest, progress=stderr_progress) -> dict:
    """Run one closed-loop simulation; write log, summary (returned) and pictures into request.out."""
    result = run(request, progress)
    out = Path(request.out)
    out.mkdir(parents=True, exist_ok=True)
    report.save_log(out / "log.npz", result.log)
    (out / "summary.json").write_text(json.dumps(result.summary, indent=1, default=float))
    report.plot_all(result.log, result.scenario, result.robot, result.pairs, result.eps, out)
    if request.animation:
        report.write_animation(result.log, result.robot, result.scenario, out / "animation.html")
    return result.summary
