"""The optimal control problem of the paper as CasADi functions per node kind.

Decision variables: u_0..u_{N-1} and x_1..x_N (x_0 is the measured state, a parameter: node 0's
constraints cannot be acted upon, so they are not in the problem). Costs are squared residuals,
cost = 0.5 |r|^2, with the crocoddyl weights folded into r (sqrt(w * dt * diag) for running
terms), so the Gauss-Newton Hessian J^T J is PSD by construction.

Runtime parameters, one vector p per node (layout in `ParamLayout`): goal pose,
state-regularisation reference, margin eps, obstacle poses (12 each) and linear velocities (3
each) at the node's time, so obstacles predicted to move are placed per node. Changing any of them
needs no regeneration.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, replace
from functools import cached_property

import casadi as ca
import numpy as np

from csqp.constraints import CollisionConstraint, ConstraintStack, ParamSlices, SelfClearance, make_constraint
from csqp.geometry.pairs import (POSE_SIZE, Pair, collision_pairs, has_distance_bound, pair_distance_bounds_from_pairs,
                                 pair_distance_jacobians_from_pairs, pair_distances_from_pairs)  # fmt: skip
from csqp.geometry.self_pairs import SelfPair, self_pairs
from csqp.robot import Robot
from csqp.scenario import CostTerms, Scenario
from csqp.motion import obstacle_poses_at
from csqp.symbolic import SymbolicRobot, log6, log6_jacobian

FIRST_INTERVAL_ROOM = 5e-3  # m the plan may come closer than the measured state during a relaxed first interval


@dataclass(frozen=True)
class ParamLayout:
    """Offsets of the runtime parameters inside p."""

    nx: int
    n_obstacles: int

    @property
    def goal(self) -> slice:
        return slice(0, POSE_SIZE)

    @property
    def x_ref(self) -> slice:
        return slice(POSE_SIZE, POSE_SIZE + self.nx)

    @property
    def eps(self) -> int:
        return POSE_SIZE + self.nx

    @property
    def obstacles(self) -> slice:
        return slice(self.eps + 1, self.eps + 1 + POSE_SIZE * self.n_obstacles)

    @property
    def obstacle_velocities(self) -> slice:
        start = self.obstacles.stop
        return slice(start, start + 3 * self.n_obstacles)

    @property
    def size(self) -> int:
        return self.obstacle_velocities.stop


@dataclass
class Params:
    """Runtime parameters of one OCP instance (what changes between MPC steps).

    Obstacle poses are (n_obstacles, 12), the same at every node, or (N+1, n_obstacles, 12), one
    set per node (a prediction over the horizon); velocities likewise with 3 numbers (default 0).
    eps is one margin for all nodes or (N+1,) per node (see OCP.relax_first_interval).
    """

    goal_position: np.ndarray
    goal_rotation: np.ndarray
    x_ref: np.ndarray
    eps: float | np.ndarray
    obstacle_poses: np.ndarray
    obstacle_velocities: np.ndarray | None = None

    def matrix(self, layout: ParamLayout, N: int) -> np.ndarray:
        """(N+1, np): node t's parameter vector in row t."""
        P = np.empty((N + 1, layout.size))
        P[:, 0:3] = self.goal_position  # pose_vector's layout, written in place (this runs every MPC step)
        P[:, 3:12] = np.asarray(self.goal_rotation, dtype=float).reshape(3, 3).ravel(order="F")
        P[:, layout.x_ref] = self.x_ref
        eps = np.asarray(self.eps, dtype=float)
        if eps.shape not in ((), (N + 1,)):
            raise ValueError(f"eps must be a number or have shape ({N + 1},), got {eps.shape}")
        P[:, layout.eps] = eps
        P[:, layout.obstacles] = _per_node(self.obstacle_poses, "obstacle_poses", (layout.n_obstacles, POSE_SIZE), N)
        velocities = np.zeros((layout.n_obstacles, 3)) if self.obstacle_velocities is None else self.obstacle_velocities
        P[:, layout.obstacle_velocities] = _per_node(velocities, "obstacle_velocities", (layout.n_obstacles, 3), N)
        if not np.isfinite(P).all():
            raise ValueError("parameters contain NaN or inf")
        return P

    def vector(self, layout: ParamLayout) -> np.ndarray:
        """The one parameter vector of every node (parameters given per node have none)."""
        if self.per_node:
            raise ValueError("parameters given per node have no single vector; use matrix()")
        return self.matrix(layout, 0)[0]

    @property
    def per_node(self) -> bool:
        """Whether any obstacle entry or the margin differs between nodes (given per node)."""
        return np.ndim(self.eps) == 1 or any(v is not None and np.ndim(v) == 3 for v in (self.obstacle_poses, self.obstacle_velocities))


def _per_node(values, name: str, shape: tuple[int, int], N: int) -> np.ndarray:
    """values of `shape` (all nodes alike) or (N+1, *shape), as (N+1, prod(shape))."""
    array = np.asarray(values, dtype=float)
    if array.shape == shape:
        return np.broadcast_to(array.ravel(), (N + 1, array.size))
    if array.shape == (N + 1, *shape):
        return array.reshape(N + 1, -1)
    raise ValueError(f"{name} must have shape {shape} or {(N + 1, *shape)}, got {array.shape}")


@dataclass(frozen=True)
class OcpOptions:
    K: int | None = None
    distance_backend: str = "auto"
    penalty_weight: float | None = None  # None: hard constraints; W: quadratic barrier W/2 min(d - eps, 0)^2
    joint_limits: bool | None = None  # None: the scenario's flags
    torque_limits: bool | None = None
    safety: str = "nodes"  # collision rows: 'nodes' (the paper's), 'swept' (guaranteed between nodes) or 'sampled'
    safety_samples: int = 1  # pieces per interval of the swept / sampled forms
    self_pairs: int | None = None  # self-collision pairs; None: the scenario's self_collision.pairs
    # obstacle pairs whose rows all exceed this [m] at the linearisation point enter the QP with a
    # zero Jacobian (`OCP._gated`); math.inf: every pair always linearised. A step can move the
    # arm further than the gate (10-20 cm per node after a goal switch): the line search refuses
    # a trial that leaves such an unseen row below zero (`far_rows`), so the next linearisation
    # sees the pair. Without that rule this gate let campaign scene_0013 collide (0.30 m was its
    # workaround, 16 % more instructions per step at K = 40)
    jacobian_gate: float = 0.10


def _residual_weights(terms: CostTerms, scale: float, nq: int) -> tuple[float, np.ndarray, np.ndarray]:
    """sqrt of (weight * scale * diag) so that w/2 * sum diag r^2 * scale = 0.5 |sqrt(.) r|^2."""
    goal = np.sqrt(terms.goal_weight * scale)
    state = np.sqrt(terms.state_weight * scale * np.concatenate([terms.state_diag_q, terms.state_diag_v]))
    control = np.sqrt(terms.control_weight * scale * terms.control_diag) if terms.control_diag.size else np.zeros(nq)
    return goal, state, control


def _diagonal(weights: np.ndarray) -> ca.SX:
    """diag(weights) with zero weights as structural zeros."""
    return ca.SX(ca.diag(ca.sparsify(ca.DM(weights))))


class OCP:
    """The OCP of one scenario: sizes, parameter layout, and node Functions with their derivatives."""

    def __init__(self, scenario: Scenario, robot: Robot, options: OcpOptions = OcpOptions()):
        self.scenario, self.robot, self.options = scenario, robot, options
        self.symbolic = SymbolicRobot(robot)
        self.nq = robot.nq
        self.nx, self.nu = 2 * robot.nq, robot.nv
        self.N, self.dt = scenario.ocp.N, scenario.ocp.dt
        self.pairs: list[Pair] = collision_pairs(robot, scenario, options.K, options.distance_backend)
        self.K = len(self.pairs)
        self.hard = options.penalty_weight is None
        self.layout = ParamLayout(self.nx, len(scenario.obstacles))
        slices = ParamSlices(self.layout.eps, self.layout.obstacles, self.layout.obstacle_velocities)
        obstacle_rows = make_constraint(options.safety, options.safety_samples, self.symbolic, self.pairs, slices, self.dt)
        self.self_pairs: list[SelfPair] = self_pairs(robot, scenario, options.self_pairs)
        self.constraint: CollisionConstraint = obstacle_rows
        if self.self_pairs:
            form = scenario.self_collision.safety or options.safety
            rows = SelfClearance(self.symbolic, self.self_pairs, form, options.safety_samples, self.dt, scenario.self_collision.eps)
            self.constraint = ConstraintStack(obstacle_rows, rows)
        # the obstacle rows come first in g; the self-collision rows (which read no eps parameter) after
        self.n_obstacle_rows = obstacle_rows.size(self.K) if self.hard else 0
        self.ng = self.constraint.size(self.K) if self.hard else 0
        self.joint_limits = scenario.robot.joint_limits_used_in_ocp if options.joint_limits is None else options.joint_limits
        self.torque_limits = scenario.robot.torque_limits_used_in_ocp if options.torque_limits is None else options.torque_limits
        self._x = ca.SX.sym("x", self.nx)
        self._u = ca.SX.sym("u", self.nu)
        self._p = ca.SX.sym("p", self.layout.size)

    # -- building blocks ----------------------------------------------------------------------------
    @cached_property
    def distances(self) -> ca.Function:
        return pair_distances_from_pairs(self.symbolic, self.pairs, self.layout.n_obstacles)

    @cached_property
    def distance_jacobians(self) -> ca.Function:
        """(q, p_obstacles) -> (d, dd/dq) in the paper's analytic form; closed-form pairs only."""
        return pair_distance_jacobians_from_pairs(self.symbolic, self.pairs, self.layout.n_obstacles)

    @cached_property
    def distance_bounds(self) -> ca.Function:
        """(q, p_obstacles) -> per pair a cheap lower bound of d (`OCP._bounded`)."""
        return pair_distance_bounds_from_pairs(self.symbolic, self.pairs, self.layout.n_obstacles)

    @property
    def coal_pairs(self) -> list[Pair]:
        """The pairs served by coal, in pair order: entry i of a generated solver's coal shape table
        (and the failed_pair its stats report) is the i-th."""
        return [pair for pair in self.pairs if pair.backend != "closed_form"]

    @property
    def symbolic_distances(self) -> bool:
        """True when every pair is closed form, so the node functions are pure SX (and pure C)."""
        return all(pair.backend == "closed_form" for pair in self.pairs)

    def _goal_error(self, q, p):
        """(R, p) of T_goal^-1 T_ee(q)."""
        ee = self.symbolic.frame_world_placement(q, self.robot.ee_frame_id)
        goal_p, goal_R = p[0:3], ca.reshape(p[3:12], 3, 3)
        return goal_R.T @ ee.R, goal_R.T @ (ee.p - goal_p)

    def _goal_residual(self, q, p):
        return log6(*self._goal_error(q, p))

    def _goal_residual_jacobian(self, q, p):
        """d log6(T_goal^-1 T_ee(q)) / dq = Jlog6 J_ee,LOCAL(q): about half the instructions of AD
        through the kinematics (tests/test_ocp.py compares the two)."""
        return log6_jacobian(*self._goal_error(q, p)) @ self.symbolic.frame_jacobian_expr(q, self.robot.ee_frame_id)

    def _residual_jacobians(self, x, u, p, terminal: bool):
        """(r, dr/dx, dr/du) of _residual, every block analytic: the goal rows, the diagonal state
        rows, and the control rows u - g(q) with dg/dq from the world-frame RNEA pass at v = a = 0
        (which shares its kinematics with the dynamics derivatives)."""
        r = self._residual(x, u, p, terminal)
        terms = self.scenario.ocp.terminal if terminal else self.scenario.ocp.running
        w_goal, w_state, w_control = _residual_weights(terms, 1.0 if terminal else self.dt, self.nq)
        q, nv = x[: self.nq], self.nx - self.nq
        rows = [ca.horzcat(w_goal * self._goal_residual_jacobian(q, p), ca.SX(6, nv)), _diagonal(w_state)]
        if terminal:
            return r, ca.vertcat(*rows), None
        dg_dq = self.symbolic.gravity_expr(q)[1]
        rows.append(ca.horzcat(-_diagonal(w_control) @ dg_dq, ca.SX(self.nq, nv)))
        Ju = ca.vertcat(ca.SX(6 + self.nx, self.nu), _diagonal(w_control))
        return r, ca.vertcat(*rows), Ju

    def _residual(self, x, u, p, terminal: bool):
        terms = self.scenario.ocp.terminal if terminal else self.scenario.ocp.running
        scale = 1.0 if terminal else self.dt
        w_goal, w_state, w_control = _residual_weights(terms, scale, self.nq)
        q = x[: self.nq]
        parts = [w_goal * self._goal_residual(q, p), w_state * (x - p[self.layout.x_ref])]
        if not terminal:
            parts.append(w_control * (u - self.symbolic.gravity_expr(q)[0]))
        return ca.vertcat(*parts)

    def distance_source(self, q, obstacle_poses, with_jacobian: bool):
        """The pairs' (d, dd/dq) at any q: the analytic Jacobian for closed-form pairs; through the
        coal callback (MX) only the value, which the caller differentiates with CasADi."""
        if with_jacobian:
            return self.distance_jacobians(q, obstacle_poses)
        return self.distances(q, obstacle_poses), None

    def _distance_expr(self, x, p):
        """The constraint model's rows g (>= 0 wanted) as an expression of the node's symbols."""
        return self._bounded(self.constraint.value(x, p, self.distance_source), x, p)[0]

    def _constraint_rows(self, x, p, gated: bool):
        """(g, dg/dx) of the hard constraints: the analytic Jacobian for closed-form pairs (gated:
        far pairs' rows zero, `_gated`, and their values from a bound where it suffices,
        `_bounded`); CasADi's chain rule through the coal callback otherwise (also n^T (J_wB -
        J_wA), from coal's witnesses). The terminal node is not gated: its rows, linearised for
        every pair, are what bounds a QP step when every pair is far at every running node (a goal
        switch with the obstacles out of the way); gated there too, such a step went through the
        obstacles and into the arm itself (campaign scene_0057, 2026-12-25)."""
        if not self.hard:
            return type(x)(0, 1), type(x)(0, self.nx)
        if not self.symbolic_distances:
            g = self._distance_expr(x, p)
            return g, ca.jacobian(g, x)
        g, G = self.constraint.value_and_jacobian(x, p, self.distance_source)
        if not gated:
            return g, G
        g, apart = self._bounded(g, x, p)
        return g, self._gated(g, G, apart)

    @property
    def bounded_pairs(self) -> list[int]:
        """The pairs whose rows take their bound's values while those reach the gate (`_bounded`)."""
        return [i for i, pair in enumerate(self.pairs) if has_distance_bound(pair)] if self.jacobian_gated else []

    def _bounded(self, g, x, p) -> tuple[object, dict[int, object]]:
        """(g, {pair: apart}): each `bounded_pairs` pair's rows replaced by the same rows with the
        bounding sphere's distance (`distance_bounds`) where all of those reach the gate ("apart").

        The bound is at most d, so there the exact rows reach the gate too: the pair is far either
        way (`_gated`, the runtime's live rows), its rows hold, and the line search, the
        violation and the QP are those of the exact rows. Only the far pair's row values differ
        (lower, still >= the gate). What it saves: the generated lanes skip the pair's iterative
        distance form wherever no node of a batch needs it (codegen.lanes: a gate inside the
        arithmetic), in the node functions and the line search's alike."""
        if not self.bounded_pairs:
            return g, {}
        g_bound = self.constraint.value(x, p, lambda q, poses, _: (self.distance_bounds(q, poses), None))
        gate = self.options.jacobian_gate
        rows = [g[i] for i in range(g.shape[0])]
        apart = {}
        for pair in self.bounded_pairs:
            own = list(range(pair, self.n_obstacle_rows, self.K))  # rows ordered (piece, variant, pair)
            apart[pair] = ca.mmin(g_bound[own]) >= gate
            for i in own:
                rows[i] = ca.if_else(apart[pair], g_bound[i], g[i])
        return ca.vertcat(*rows), apart

    @property
    def jacobian_gated(self) -> bool:
        """Whether the nodes gate far pairs' Jacobian rows (closed-form hard rows only)."""
        return math.isfinite(self.options.jacobian_gate) and self.K > 0 and self.hard and self.symbolic_distances

    def _gated(self, g, G, apart: dict[int, object]):
        """G with the rows of every obstacle pair far from the arm set to zero.

        A pair is far at a node when all its rows exceed `jacobian_gate`: its linearised rows
        g + 0 dx >= 0 then hold for any step, as the QP's screening would have kept them out of
        the factorisation anyway. Its values stay exact (the line search and the next
        linearisation see them), so a step that brings it within the gate linearises it again,
        and at a converged point every row holds. What it saves: the generated lanes skip every
        instruction that only feeds a far pair's Jacobian (codegen.lanes), most of the
        derivatives when many pairs are far (large K); running nodes only (`_constraint_rows`).
        `apart`: the pairs `_bounded` found far from their bound."""
        if not self.jacobian_gated:
            return G
        gate = self.options.jacobian_gate
        rows = [G[i, :] for i in range(G.shape[0])]
        for pair in range(self.K):
            own = range(pair, self.n_obstacle_rows, self.K)  # rows ordered (piece, variant, pair)
            near = ca.mmin(g[list(own)]) < gate
            if pair in apart:  # never near where its bound's rows reach the gate: said so for codegen.lanes
                near = ca.logic_and(ca.logic_not(apart[pair]), near)
            for i in own:
                rows[i] = ca.if_else(near, rows[i], 0)
        return ca.vertcat(*rows)

    def far_rows(self, g: np.ndarray) -> np.ndarray:
        """Which rows the QP linearised at g does not see: (ng, N) booleans, g's layout (column
        t - 1 is node t), True for each row of a pair `_gated` zeroed at a running node (every row
        at or above the gate; NaN counts as near, as in the C runtime's live-row test); the
        terminal node's are all seen."""
        far = np.zeros(g.shape, dtype=bool)
        if not self.jacobian_gated:
            return far
        running = g[: self.n_obstacle_rows, : self.N - 1]
        by_pair = running.reshape(-1, self.K, running.shape[1])  # rows ordered (piece, variant, pair)
        far_pairs = (by_pair >= self.options.jacobian_gate).all(axis=0)  # (K, N - 1)
        far[: self.n_obstacle_rows, : self.N - 1] = np.tile(far_pairs, (by_pair.shape[0], 1))
        return far

    @cached_property
    def constraint_values(self) -> ca.Function:
        """(x, p) -> g of one node, without derivatives (the line search's rows)."""
        x, _, p = self._symbols()
        g = self._distance_expr(x, p) if self.hard else type(x)(0, 1)
        return ca.Function("constraint_values", [x, p], [g], ["x", "p"], ["g"])

    def _penalty_residual(self, x, p, scale: float):
        """sqrt(W scale) min(d - eps, 0): the paper's quadratic barrier as a residual."""
        return np.sqrt(self.options.penalty_weight * scale) * ca.fmin(self._distance_expr(x, p), 0)

    # -- node Functions -------------------------------------------------------------------------------
    def _symbols(self):
        if self.symbolic_distances:
            return self._x, self._u, self._p
        return ca.MX.sym("x", self.nx), ca.MX.sym("u", self.nu), ca.MX.sym("p", self.layout.size)

    @cached_property
    def running_node(self) -> ca.Function:
        """(x, u, p) -> f, A, B, r, Jr_x, Jr_u, g, Jg_x at one running node."""
        x, u, p = self._symbols()
        f_x, f_u = self.dynamics_jacobians(x, u)
        residual, Jr_x, Jr_u = self.residual_jacobians[0](x, u, p)
        if not self.hard:
            penalty = self._penalty_residual(x, p, self.dt)
            residual, Jr_x = ca.vertcat(residual, penalty), ca.vertcat(Jr_x, ca.jacobian(penalty, x))
            Jr_u = ca.vertcat(Jr_u, type(x)(penalty.shape[0], self.nu))
        g, Jg_x = self._constraint_rows(x, p, gated=True)
        return ca.Function(
            "running_node",
            [x, u, p],
            [f_x[0], f_x[1], f_u, residual, Jr_x, Jr_u, g, Jg_x],
            ["x", "u", "p"],
            ["f", "A", "B", "r", "Jr_x", "Jr_u", "g", "Jg_x"],
        )

    @cached_property
    def terminal_node(self) -> ca.Function:
        """(x, p) -> r, Jr_x, g, Jg_x at the terminal node."""
        x, _, p = self._symbols()
        residual, Jr_x = self.residual_jacobians[1](x, p)
        if not self.hard:
            penalty = self._penalty_residual(x, p, 1.0)
            residual, Jr_x = ca.vertcat(residual, penalty), ca.vertcat(Jr_x, ca.jacobian(penalty, x))
        g, Jg_x = self._constraint_rows(x, p, gated=False)
        return ca.Function("terminal_node", [x, p], [residual, Jr_x, g, Jg_x], ["x", "p"], ["r", "Jr_x", "g", "Jg_x"])

    @cached_property
    def _step_sx(self) -> ca.Function:
        x_next, A, B = self.symbolic.euler_step_jacobians_expr(self._x, self._u, self.dt)
        return ca.Function("euler_step_jac", [self._x, self._u], [x_next, A, B])

    @cached_property
    def _residual_sx(self) -> tuple[ca.Function, ca.Function]:
        x, u, p = self._x, self._u, self._p
        return (
            ca.Function("running_residual", [x, u, p], [self._residual(x, u, p, False)]),
            ca.Function("terminal_residual", [x, p], [self._residual(x, None, p, True)]),
        )

    @cached_property
    def residual_jacobians(self) -> tuple[ca.Function, ca.Function]:
        """(running (x,u,p) -> r, dr/dx, dr/du; terminal (x,p) -> r, dr/dx) as SX Functions, without
        the penalty term; the goal rows' Jacobian is the analytic Jlog6 J_ee."""
        x, u, p = self._x, self._u, self._p
        r, Jx, Ju = self._residual_jacobians(x, u, p, False)
        r_T, Jx_T, _ = self._residual_jacobians(x, None, p, True)
        return (
            ca.Function("running_residual_jacobians", [x, u, p], [r, Jx, Ju]),
            ca.Function("terminal_residual_jacobians", [x, p], [r_T, Jx_T]),
        )

    def dynamics_jacobians(self, x, u):
        """((x_next, A), B) on SX or MX symbols; the Jacobians use the M^-1 form of ABA derivatives."""
        x_next, A, B = self._step_sx(x, u)
        return (x_next, A), B

    def _residual_call(self, x, u, p, terminal: bool):
        running, terminal_fn = self._residual_sx
        return terminal_fn(x, p) if terminal else running(x, u, p)

    @cached_property
    def step(self) -> ca.Function:
        """(x, u) -> x_next: the discrete dynamics alone, for rollouts."""
        return ca.Function("step", [self._x, self._u], [self.symbolic.euler_step_expr(self._x, self._u, self.dt)])

    @cached_property
    def cost_residuals(self) -> tuple[ca.Function, ca.Function]:
        """(running (x,u,p) -> r, terminal (x,p) -> r) including the penalty term in penalty mode."""
        x, u, p = self._symbols()
        r_run = self._residual_call(x, u, p, False)
        r_term = self._residual_call(x, None, p, True)
        if not self.hard:
            r_run = ca.vertcat(r_run, self._penalty_residual(x, p, self.dt))
            r_term = ca.vertcat(r_term, self._penalty_residual(x, p, 1.0))
        return ca.Function("running_cost_residual", [x, u, p], [r_run]), ca.Function("terminal_cost_residual", [x, p], [r_term])

    @cached_property
    def gravity(self) -> ca.Function:
        return self.symbolic.gravity

    # -- parameters -----------------------------------------------------------------------------------
    def x_init(self) -> np.ndarray:
        return np.concatenate([self.scenario.q0, np.zeros(self.nq)])

    def obstacle_poses_at(self, t: float = 0.0) -> np.ndarray:
        """Obstacle poses (n, 12) at time t from the scenario's motions."""
        return obstacle_poses_at(self.scenario.obstacles, t)

    def params(
        self,
        goal_name: str,
        obstacle_poses: np.ndarray | None = None,
        eps: float | None = None,
        obstacle_velocities: np.ndarray | None = None,
    ) -> Params:
        """Parameters for a goal; obstacle poses / velocities (n, 12) / (n, 3), or per node."""
        goal = self.scenario.goal(goal_name)
        return Params(
            goal_position=goal.translation,
            goal_rotation=goal.rotation,
            x_ref=self.x_init(),
            eps=self.scenario.ocp.eps if eps is None else eps,
            obstacle_poses=self.obstacle_poses_at(0.0) if obstacle_poses is None else obstacle_poses,
            obstacle_velocities=obstacle_velocities,
        )

    def relax_first_interval(self, x0: np.ndarray, params: Params) -> Params:
        """params, with node 1's margin lowered when the measured state x0 is inside it.

        Swept (and sampled) rows of node 1 bound d over [t_0, t_1], which starts at x0: after a push
        or an obstacle's jump they cannot hold whatever the plan, and every QP would be infeasible
        (elastic, no convergence). Node 1's rows evaluated with the arm at rest at q_0 say how far
        inside it is; node 1's eps is lowered by that plus FIRST_INTERVAL_ROOM (room to move while
        escaping), so the plan may not get closer than FIRST_INTERVAL_ROOM to where it is during the
        first interval, and node 2's rows (which hold at t_1) still ask for the full margin from t_1
        on. Node rows need none of this (node 1 is reached after moving): params unchanged, as when
        the start is clear."""
        if not self.hard or not self.ng or self.options.safety == "nodes":
            return params
        matrix = params.matrix(self.layout, self.N)
        rest = np.concatenate([np.asarray(x0, dtype=float)[: self.nq], np.zeros(self.nx - self.nq)])
        worst = float(np.min(np.array(self.constraint_values(rest, matrix[1]))[: self.n_obstacle_rows]))
        if not worst < 0:  # clear (or NaN: the solver reports bad input itself)
            return params
        eps = matrix[:, self.layout.eps].copy()
        eps[1] -= FIRST_INTERVAL_ROOM - worst
        return replace(params, eps=eps)

    # -- bounds -----------------------------------------------------------------------------------------
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        inf = np.full(self.nx, np.inf)
        if not self.joint_limits:
            return -inf, inf
        lower, upper = -inf.copy(), inf.copy()
        lower[: self.nq], upper[: self.nq] = self.robot.position_lower, self.robot.position_upper
        lower[self.nq :], upper[self.nq :] = -self.robot.velocity_limit, self.robot.velocity_limit
        return lower, upper

    def control_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.torque_limits:
            return np.full(self.nu, -np.inf), np.full(self.nu, np.inf)
        return -self.robot.effort_limit, self.robot.effort_limit
