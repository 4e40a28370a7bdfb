"""The plant: the arm integrated at 1 kHz, the scenario's obstacles moving, the true distances.

The simulator is deliberately independent of the OCP code: it integrates `pinocchio.aba` with the
scenario's semi-implicit Euler scheme, applies the variant's unmodelled external force, and
measures every capsule-obstacle signed distance (and every self-collision candidate's) with coal
directly, so the MPC is judged against ground truth rather than against its own model of the
geometry.
"""

from __future__ import annotations

import math

import coal
import numpy as np
import pinocchio as pin

from csqp.geometry.coal_callback import TOLERANCE_LADDER, distance_request, first_answer
from csqp.robot import Robot
from csqp.motion import motion_center, obstacle_poses_at
from csqp.scenario import Scenario


class Simulator:
    """Semi-implicit Euler on ABA: v += dt * aba(q, v, tau, f_ext); q += dt * v.

    Invariant: after `reset` and after every `step`, `self._data.oMi` holds the kinematics of
    the current q and `self._distances` the true distances of the current state at time `t`.
    """

    def __init__(self, robot: Robot, scenario: Scenario, variant: str = "static"):
        self.robot = robot
        self.scenario = scenario.with_variant(variant)
        self.variant = variant
        self.model = robot.model
        self._data = self.model.createData()
        self.dt = scenario.simulation.sim_dt
        self._obstacles = self.scenario.obstacles
        self._moving = [k for k, o in enumerate(self._obstacles) if o.motion.type != "static"]

        force = scenario.variants[variant].external_force
        self._force = None
        if force is not None:  # active on whole steps k*dt in [t_start, t_start + duration)
            frame_id = robot.frame_id(force.frame)
            frame = self.model.frames[frame_id]
            first = math.ceil(force.t_start / self.dt - 1e-9)
            self._force = (frame.parentJoint, frame.placement, np.asarray(force.force_world, dtype=float))
            self._force_steps = (first, first + round(force.duration / self.dt))
        self._fext = pin.StdVec_Force()
        for _ in range(self.model.njoints):
            self._fext.append(pin.Force.Zero())

        # coal objects built once; only their transforms change per step. The geometries are
        # kept on self because ComputeDistance holds bare pointers to them.
        self._capsule_tf = [coal.Transform3s() for _ in robot.capsules]
        self._obstacle_tf = [coal.Transform3s() for _ in self._obstacles]
        self._geometries = (
            [c.spec.shape.to_coal() for c in robot.capsules],
            [o.shape.to_coal() for o in self._obstacles],
        )
        self._pairs = [
            (i, j, coal.ComputeDistance(cg, og))
            for i, cg in enumerate(self._geometries[0])
            for j, og in enumerate(self._geometries[1])
        ]
        # the arm against itself: every self-collision candidate (csqp.geometry.self_pairs), constrained or not
        from csqp.geometry.self_pairs import candidates

        self.self_pairs = [(a, b) for a, b, _ in candidates(robot, self.scenario)]
        self._self_pairs = [(a, b, coal.ComputeDistance(self._geometries[0][a], self._geometries[0][b])) for a, b in self.self_pairs]
        self._self_distances = np.zeros(len(self._self_pairs))
        # coal's default request, then the solver's tolerance ladder for a query it does not answer
        self._requests = [coal.DistanceRequest(), *(distance_request(gjk, epa) for gjk, epa in TOLERANCE_LADDER)]
        # One result, cleared before every query (first_answer does): coal keeps the minimum over
        # calls, so a result reused without clear() would report the closest pair seen so far for
        # every later pair.
        self._result = coal.DistanceResult()
        self._distances = np.zeros((len(robot.capsules), len(self._obstacles)))
        self.reset(scenario.q0, scenario.v0)

    # -- state -------------------------------------------------------------------------------

    @property
    def t(self) -> float:
        return self._k * self.dt

    @property
    def q(self) -> np.ndarray:
        return self._q.copy()

    @property
    def v(self) -> np.ndarray:
        return self._v.copy()

    def reset(self, q: np.ndarray | None = None, v: np.ndarray | None = None) -> None:
        """Restart at t = 0 from (q, v); defaults are the scenario's initial state."""
        self._q = self._checked("q", self.scenario.q0 if q is None else q, self.model.nq)
        self._v = self._checked("v", self.scenario.v0 if v is None else v, self.model.nv)
        self._k = 0
        self._update_obstacles(force=True)
        self._update_distances()

    def step(self, tau: np.ndarray) -> None:
        """Advance one sim_dt under joint torques tau (held constant over the step)."""
        tau = self._checked("tau", tau, self.model.nv)
        active = self.external_wrench_active()
        if active:
            joint_id, placement, force = self._force
            position = (self._data.oMi[joint_id] * placement).translation
            self._fext[joint_id] = self._data.oMi[joint_id].actInv(pin.Force(force, np.cross(position, force)))
        a = pin.aba(self.model, self._data, self._q, self._v, tau, self._fext)
        if active:
            self._fext[joint_id] = pin.Force.Zero()
        v = self._v + self.dt * a
        q = pin.integrate(self.model, self._q, self.dt * v)
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(q))):
            raise FloatingPointError(f"state became non-finite at t = {self.t:.3f} s (tau = {tau})")
        self._q, self._v = q, v
        self._k += 1
        self._update_obstacles()
        self._update_distances()

    def external_wrench_active(self) -> bool:
        """Whether the variant's external force acts during the step starting at the current t."""
        return self._force is not None and self._force_steps[0] <= self._k < self._force_steps[1]

    def obstacle_poses(self) -> np.ndarray:
        """Obstacle world poses (n_obstacles, 12) at the current time."""
        return self._poses.copy()

    def true_distances(self) -> np.ndarray:
        """Signed distance (n_capsules, n_obstacles) of every capsule to every obstacle, from coal."""
        return self._distances.copy()

    def true_self_distances(self) -> np.ndarray:
        """Signed distance of each self-collision candidate pair (`self_pairs`), from coal."""
        return self._self_distances.copy()

    # -- internals ---------------------------------------------------------------------------

    @staticmethod
    def _checked(name: str, value, size: int) -> np.ndarray:
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be {size} numbers, got {value!r}") from None
        if array.shape != (size,):
            raise ValueError(f"{name} must have shape ({size},), got {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{name} must be finite, got {array}")
        return array.copy()

    def _update_obstacles(self, force: bool = False) -> None:
        """Refresh poses and coal transforms; after the first call only the moving ones."""
        if force:
            self._poses = obstacle_poses_at(self._obstacles, self.t)
            moved = range(len(self._obstacles))
        else:
            moved = self._moving
            for k in moved:
                obstacle = self._obstacles[k]
                self._poses[k, :3] = motion_center(obstacle.motion, obstacle.center, self.t)
        for k in moved:
            self._obstacle_tf[k].setTransform(self._poses[k, 3:].reshape(3, 3, order="F"), self._poses[k, :3])

    def _update_distances(self) -> None:
        pin.forwardKinematics(self.model, self._data, self._q)
        for tf, capsule in zip(self._capsule_tf, self.robot.capsules):
            placement = self._data.oMi[capsule.joint_id] * capsule.placement_in_joint
            tf.setTransform(placement.rotation, placement.translation)
        capsule_tf, obstacle_tf = self._capsule_tf, self._obstacle_tf
        for i, j, compute in self._pairs:
            self._distances[i, j] = self._true_distance(compute, capsule_tf[i], obstacle_tf[j])
        for k, (a, b, compute) in enumerate(self._self_pairs):
            self._self_distances[k] = self._true_distance(compute, capsule_tf[a], capsule_tf[b])

    def _true_distance(self, compute, tf_a, tf_b) -> float:
        """coal's answer with its default request; a query without an answer (+-DBL_MAX) goes down
        the solver's tolerance ladder (a DistanceError names the pair's failures if none answers)."""
        self._result.clear()
        try:
            d = compute(tf_a, tf_b, self._requests[0], self._result)
        except Exception:  # coal's internal inconsistencies: the ladder below reports them
            d = math.nan
        if abs(d) < 1e300:  # the only value only the simulator needs: the witness data is not read
            return d
        return first_answer(compute, tf_a, tf_b, self._requests, self._result)[0]
