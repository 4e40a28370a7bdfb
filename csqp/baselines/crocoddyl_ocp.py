"""The scenario's OCP in crocoddyl, solved by mim-solvers CSQP (colmpc hard constraints) or FDDP.

Same costs and weights as csqp.ocp, in crocoddyl's own conventions (the scenario file is written in
them): goal ResidualModelFramePlacement, state reg ResidualModelState with diagonal weights,
control reg ResidualModelControlGrav, running terms scaled by dt by IntegratedActionModelEuler.

Collision geometry: a pinocchio GeometryModel holding the scenario's capsules (coal.Capsule(radius,
length), full length) on their parent joints and the obstacles on the universe; an obstacle's
placement is rewritten from `Params.obstacle_poses` before every solve, so a moving obstacle is
seen at its current pose (colmpc reads the placements through the shared GeometryModel).

Node 0: csqp's OCP does not constrain x_0 (it is the measured state). Here too: the first running
model has no constraint manager, nodes 1..N-1 and the terminal node carry d - eps >= 0. (Stock
mim-solvers examples constrain node 0 as well; with x_0 inside the margin that stalls CSQP.)

The problem runs on one thread (crocoddyl's default is OpenMP over the nodes), like csqp.
Only the library's `solve` call is timed (Result.timings["solve"]); parameter updates are not.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import pinocchio as pin  # first: the anchors need pinocchio's bindings loaded before theirs
import coal
import crocoddyl
import numpy as np

from csqp.baselines import AnchorCheckError
from csqp.ocp import Params
from csqp.robot import Robot
from csqp.scenario import CostTerms, Scenario
from csqp.solver import Result, Status, WarmStart


@dataclass
class CrocoddylOcp:
    """A built shooting problem plus the handles that MPC updates need."""

    problem: crocoddyl.ShootingProblem
    goal_residuals: list  # ResidualModelFramePlacement of each distinct model
    state_residuals: list  # ResidualModelState of each distinct model (reference = Params.x_ref)
    geom_model: pin.GeometryModel
    obstacle_geom_ids: dict[int, int]  # scenario obstacle index -> geometry object id
    constrained_model: crocoddyl.DifferentialActionModelFreeFwdDynamics  # for the checks
    eps: float
    K: int


def build_geometry(robot: Robot, scenario: Scenario, K: int) -> tuple[pin.GeometryModel, dict[int, int]]:
    """Capsules on their joints, obstacles on the universe, and the first K pairs in scenario order."""
    geom = pin.GeometryModel()
    capsule_ids = []
    for capsule in robot.capsules:
        shape = coal.Capsule(capsule.spec.radius, capsule.spec.length)
        obj = pin.GeometryObject(capsule.name, capsule.joint_id, capsule.frame_id, capsule.placement_in_joint, shape)
        capsule_ids.append(geom.addGeometryObject(obj))
    obstacle_ids = {}
    for index, obstacle in enumerate(scenario.obstacles):
        placement = pin.SE3(pin.rpy.rpyToMatrix(obstacle.rpy), np.asarray(obstacle.center, dtype=float))
        obj = pin.GeometryObject(obstacle.name, 0, 0, placement, obstacle.shape.to_coal())
        obstacle_ids[index] = geom.addGeometryObject(obj)
    for c, o in scenario.collision_pairs(K):
        geom.addCollisionPair(pin.CollisionPair(capsule_ids[c], obstacle_ids[o]))
    return geom, obstacle_ids


def _costs(state, robot: Robot, scenario: Scenario, terms: CostTerms, terminal: bool):
    nu = state.nv
    costs = crocoddyl.CostModelSum(state, nu)
    goal = scenario.goals[0]
    goal_residual = crocoddyl.ResidualModelFramePlacement(
        state, robot.ee_frame_id, pin.SE3(goal.rotation, goal.translation), nu
    )
    costs.addCost("goal", crocoddyl.CostModelResidual(state, goal_residual), terms.goal_weight)
    x_ref = np.concatenate([scenario.q0, np.zeros(robot.nv)])
    state_activation = crocoddyl.ActivationModelWeightedQuad(np.concatenate([terms.state_diag_q, terms.state_diag_v]))
    state_residual = crocoddyl.ResidualModelState(state, x_ref, nu)
    state_cost = crocoddyl.CostModelResidual(state, state_activation, state_residual)
    costs.addCost("state_reg", state_cost, terms.state_weight)
    if not terminal:
        control_activation = crocoddyl.ActivationModelWeightedQuad(np.asarray(terms.control_diag, dtype=float))
        control_cost = crocoddyl.CostModelResidual(state, control_activation, crocoddyl.ResidualModelControlGrav(state, nu))
        costs.addCost("control_reg", control_cost, terms.control_weight)
    return costs, goal_residual, state_residual


def _collision_residuals(state, geom: pin.GeometryModel):
    import colmpc

    return [colmpc.ResidualDistanceCollision(state, state.nv, geom, k) for k in range(len(geom.collisionPairs))]


def build_problem(scenario: Scenario, robot: Robot, K: int, penalty_weight: float | None, eps: float) -> CrocoddylOcp:
    """Hard constraints (penalty_weight None, for CSQP) or the quadratic barrier W (for FDDP)."""
    state = crocoddyl.StateMultibody(robot.model)  # robot.model carries the armature; pin.aba uses it
    actuation = crocoddyl.ActuationModelFull(state)
    geom, obstacle_ids = build_geometry(robot, scenario, K)
    models, goals, state_refs = {}, [], []
    for kind in ("first", "running", "terminal"):
        terminal = kind == "terminal"
        terms = scenario.ocp.terminal if terminal else scenario.ocp.running
        costs, goal_residual, state_residual = _costs(state, robot, scenario, terms, terminal)
        goals.append(goal_residual)
        state_refs.append(state_residual)
        constraints = None
        if penalty_weight is not None:
            barrier = crocoddyl.ActivationModelQuadraticBarrier(crocoddyl.ActivationBounds(np.array([eps]), np.array([np.inf])))
            for k, residual in enumerate(_collision_residuals(state, geom)):
                costs.addCost(f"collision_{k:02d}", crocoddyl.CostModelResidual(state, barrier, residual), penalty_weight)
        elif kind != "first":
            constraints = crocoddyl.ConstraintModelManager(state, state.nv)
            for k, residual in enumerate(_collision_residuals(state, geom)):
                bounds = (np.array([eps]), np.array([np.inf]))
                constraints.addConstraint(f"collision_{k:02d}", crocoddyl.ConstraintModelResidual(state, residual, *bounds))
        if constraints is None:
            dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
        else:
            dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs, constraints)
        models[kind] = (dam, crocoddyl.IntegratedActionModelEuler(dam, 0.0 if terminal else scenario.ocp.dt))
    N = scenario.ocp.N
    running = [models["first"][1]] + [models["running"][1]] * (N - 1)
    x0 = np.concatenate([scenario.q0, scenario.v0])
    problem = crocoddyl.ShootingProblem(x0, running, models["terminal"][1])
    problem.nthreads = 1  # csqp is single-threaded, and OpenMP threads contend on a shared machine
    checked = models["running"][0] if penalty_weight is None else build_problem(scenario, robot, K, None, eps).constrained_model
    return CrocoddylOcp(problem, goals, state_refs, geom, obstacle_ids, checked, eps, K)


def check_against_pinocchio(built: CrocoddylOcp, robot: Robot, samples: int = 20, seed: int = 0) -> dict[str, float]:
    """Max |crocoddyl a - pin.aba| and max |colmpc d - coal d| at random states; raise if off.

    The PyPI crocoddyl 3.2.1 wheels against pin 4.1 silently give accelerations off by tens of
    rad/s^2; a colmpc built against another coal could disagree on distances. Either voids timings.
    """
    rng = np.random.default_rng(seed)
    model, dam = robot.model, built.constrained_model
    data, pin_data = dam.createData(), model.createData()
    geom_data = built.geom_model.createData()
    lower, upper = robot.position_lower, robot.position_upper
    worst_acc, worst_dist = 0.0, 0.0
    for _ in range(samples):
        q = rng.uniform(lower, upper)
        v, u = rng.normal(size=model.nv), rng.normal(scale=10.0, size=model.nv)
        dam.calc(data, np.concatenate([q, v]), u)
        worst_acc = max(worst_acc, float(np.abs(data.xout - pin.aba(model, pin_data, q, v, u)).max()))
        pin.updateGeometryPlacements(model, pin_data, built.geom_model, geom_data, q)
        for k, pair in enumerate(built.geom_model.collisionPairs):
            a, b = (built.geom_model.geometryObjects[i] for i in (pair.first, pair.second))
            result = coal.DistanceResult()
            d = coal.distance(a.geometry, geom_data.oMg[pair.first], b.geometry, geom_data.oMg[pair.second],
                              coal.DistanceRequest(), result)  # fmt: skip
            worst_dist = max(worst_dist, abs(float(data.g[k]) - d))  # g is ordered by name: zero-padded
    report = {"dynamics_max_abs_error": worst_acc, "distance_max_abs_error": worst_dist, "samples": samples}
    if not (worst_acc < 1e-8 and worst_dist < 1e-8):
        raise AnchorCheckError(f"anchor stack disagrees with pinocchio/coal: {report}")
    return report


def _held_poses(poses) -> np.ndarray | None:
    """(n_obstacles, 12) from poses given once, or per node but the same at every node (held
    obstacles, what crocoddyl's one placement per obstacle can represent); None otherwise."""
    poses = np.asarray(poses, dtype=float)
    if poses.ndim == 2:
        return poses
    return poses[0] if np.all(poses == poses[:1]) else None


class CrocoddylSolver:
    """mim-solvers CSQP (hard constraints) or crocoddyl FDDP (penalty) behind csqp's Solver interface."""

    def __init__(self, scenario: Scenario, robot: Robot, K: int, penalty_weight: float | None = None,
                 eps: float | None = None):  # fmt: skip
        self.scenario, self.robot = scenario, robot
        self.eps = scenario.ocp.eps if eps is None else eps
        self.built = build_problem(scenario, robot, K, penalty_weight, self.eps)
        self.check = check_against_pinocchio(self.built, robot)
        problem = self.built.problem
        if penalty_weight is None:
            import mim_solvers

            settings = scenario.solver.csqp
            self.solver = mim_solvers.SolverCSQP(problem)
            self.solver.termination_tolerance = settings.termination_tolerance
            self.solver.max_qp_iters = settings.max_qp_iters
            self.solver.eps_abs = settings.eps_abs
            self.solver.eps_rel = settings.eps_rel
            self.solver.use_filter_line_search = settings.use_filter_line_search
        else:
            self.solver = crocoddyl.SolverFDDP(problem)
            self.solver.th_stop = scenario.solver.fddp_th_stop
        self.hard = penalty_weight is None
        self._gravity_data = robot.model.createData()

    def _update(self, x0: np.ndarray, params: Params) -> None:
        goal = pin.SE3(np.asarray(params.goal_rotation, dtype=float), np.asarray(params.goal_position, dtype=float))
        for residual in self.built.goal_residuals:
            residual.reference = goal
        x_ref = np.asarray(params.x_ref, dtype=float)
        for residual in self.built.state_residuals:
            residual.reference = x_ref
        objects = self.built.geom_model.geometryObjects
        poses = _held_poses(params.obstacle_poses)
        for index, geom_id in self.built.obstacle_geom_ids.items():
            pose = poses[index]
            objects[geom_id].placement = pin.SE3(pose[3:12].reshape(3, 3, order="F"), pose[0:3])
        self.built.problem.x0 = x0

    def _guess(self, x0: np.ndarray, warm_start: WarmStart | None) -> tuple[list, list]:
        N = self.scenario.ocp.N
        if warm_start is None:
            xs = [x0.copy() for _ in range(N + 1)]
            return xs, list(self.built.problem.quasiStatic(xs[:-1]))
        xs = [row.copy() for row in warm_start.xs]
        xs[0] = x0.copy()
        return xs, [row.copy() for row in warm_start.us]

    def solve(self, x0: np.ndarray, params: Params, warm_start: WarmStart | None = None,
              max_iter: int | None = None, time_budget: float | None = None) -> Result:  # fmt: skip
        x0 = np.asarray(x0, dtype=float)
        if np.any(np.abs(np.asarray(params.eps, dtype=float) - self.eps) > 1e-12):
            return self._failed(x0, warm_start, Status.BAD_INPUT, f"built for eps {self.eps}, got {params.eps}")
        if _held_poses(params.obstacle_poses) is None:
            return self._failed(x0, warm_start, Status.BAD_INPUT, "the crocoddyl OCP holds one pose per obstacle for all nodes")
        if not np.all(np.isfinite(x0)):
            return self._failed(x0, warm_start, Status.BAD_INPUT, "x0 contains NaN or inf")
        self._update(x0, params)
        xs, us = self._guess(x0, warm_start)
        if time_budget is not None and self.hard:
            self.solver.max_solve_time = time_budget
        tic = time.perf_counter()
        converged = self.solver.solve(xs, us, 100 if max_iter is None else max_iter, False)
        elapsed = time.perf_counter() - tic
        X, U = np.array(self.solver.xs), np.array(self.solver.us)
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
            return self._failed(x0, warm_start, Status.QP_FAILED, "solver returned NaN")
        status = Status.CONVERGED if converged else Status.MAX_ITER
        if self.hard and getattr(self.solver, "max_solve_time_reached", False):
            status = Status.TIME_BUDGET
        gaps = float(self.solver.gap_norm) if self.hard else max(float(np.abs(f).max()) for f in self.solver.fs)
        violation = max(gaps, float(self.solver.constraint_norm)) if self.hard else gaps
        return Result(
            xs=X, us=U, status=status, iterations=int(self.solver.iter),
            qp_iterations=int(self.solver.qp_iters) if self.hard else 0,
            kkt=float(self.solver.KKT) if self.hard else float(self.solver.stop), cost=float(self.solver.cost),
            max_violation=violation, timings={"solve": elapsed},
        )  # fmt: skip

    def _failed(self, x0: np.ndarray, warm_start: WarmStart | None, status: Status, message: str) -> Result:
        if warm_start is not None:
            xs, us = warm_start.xs.copy(), warm_start.us.copy()
        else:
            q = self.scenario.q0
            xs = np.tile(np.concatenate([q, np.zeros_like(q)]), (self.scenario.ocp.N + 1, 1))
            us = np.tile(pin.computeGeneralizedGravity(self.robot.model, self._gravity_data, q), (self.scenario.ocp.N, 1))
        return Result(xs, us, status, 0, 0, math.inf, math.inf, math.inf, message=message)
