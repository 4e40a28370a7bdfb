"""Collision constraint models: one definition of the rows g(x, p) >= 0 and their x-Jacobian.

A model is written once over a `DistanceSource` (the K pair distances d(q, po) and dd/dq, on SX
or MX symbols) and is read by the Python reference (csqp.ocp) and by the C generator
(codegen.functions) alike, so a new constraint form is one class here plus its tests.

- `NodeClearance`: d(q_k) - eps at every node (the paper's and CSQP's form).
- `SweptClearance`: d >= eps on the whole planned interval before each node, not only at it.
  The planned path of the semi-implicit Euler model is q(t) = q_k - (t_k - t) v_k on
  [t_{k-1}, t_k] (constant joint velocity); obstacles translate at their predicted velocity w.
  The interval is cut into `samples` pieces of half-width h = dt / (2 samples); at each piece's
  centre c the row is d(q_c, o_c) - eps - T >= 0, T bounding how far d can fall within h of c:

  * closed-form pairs, directional bound: with n the witness normal at c, the separation along
    the fixed n (n.b(t) - max_i n.e_i(t) - radii, e_i the capsule segment's endpoints, b the
    obstacle's core) is a lower bound of d(t) for convex shapes and equals d(c) at c. Expanding
    e_i(t) to first order at c (exact velocity of the constant-velocity path) with a second-order
    remainder |dde| <= S^2 R (S: sum of |v_j| along the chain, R: its link lengths),
    T = max_i(n.e_i + |n.(de_i - w)| h) - max_i n.e_i + S^2 R h^2/2.
    Moving along an obstacle costs almost nothing; moving towards it costs its rate.
  * coal pairs, isotropic bound (no derivative of coal's normal): T = h (max_i |de_i| + |w|)
    + S^2 R h^2/2, since |d'| is at most the fastest point's speed plus the obstacle's.

  A row that holds keeps d >= eps at every point of its piece (while d > 0 there, as it is).
  With `bound=False` the rows are plain samples d(q_c, o_c) - eps: denser checks, no guarantee.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from csqp.geometry.pairs import POSE_SIZE, Pair, capsule_pose_expr, obstacle_pose_expr

# (q, obstacle poses, with_jacobian) -> (d (K), dd/dq (K x nq) or None), on SX or MX symbols
DistanceSource = Callable[[object, object, bool], tuple[object, object]]

# |z| <= sqrt(z^2 + s^2) and max(a, b) <= (a + b)/2 + sqrt((a - b)^2/4 + s^2): smooth upper bounds
# (the SQP's Newton steps need them smooth); each costs at most s h of margin.
SMOOTHING = 1e-2  # m/s, rad/s
SMOOTHING_LENGTH = 5e-4  # m, for maxima of lengths


def _smooth_abs(z):
    return ca.sqrt(z * z + SMOOTHING**2)


def _smooth_norm(v):
    return ca.sqrt(ca.sumsqr(v) + SMOOTHING**2)


def _smooth_max(a, b, s: float):
    """>= max(a, b), within s."""
    return 0.5 * (a + b) + ca.sqrt(0.25 * (a - b) ** 2 + s * s)


@dataclass(frozen=True)
class ParamSlices:
    """Where a constraint reads eps, obstacle poses and velocities in the node's parameter vector."""

    eps: int
    obstacles: slice
    obstacle_velocities: slice


class CollisionConstraint(ABC):
    """Rows g(x, p) >= 0 of one node from the K collision pairs."""

    name: str

    @abstractmethod
    def size(self, K: int) -> int:
        """Rows per node for K pairs."""

    @abstractmethod
    def value(self, x, p, source: DistanceSource):
        """g (size(K),) at the node's state x with its parameters p."""

    @abstractmethod
    def value_and_jacobian(self, x, p, source: DistanceSource):
        """(g, dg/dx) with dd/dq from the source (analytic or the coal external's gradient)."""


class NodeClearance(CollisionConstraint):
    """d(q_k) - eps >= 0 at the node only."""

    name = "nodes"

    def __init__(self, slices: ParamSlices, nq: int, nx: int):
        self.slices, self.nq, self.nx = slices, nq, nx

    def size(self, K: int) -> int:
        return K

    def value(self, x, p, source):
        d, _ = source(x[: self.nq], p[self.slices.obstacles], False)
        return d - p[self.slices.eps]

    def value_and_jacobian(self, x, p, source):
        d, D = source(x[: self.nq], p[self.slices.obstacles], True)
        return d - p[self.slices.eps], ca.horzcat(D, type(x)(D.shape[0], self.nx - self.nq))


class SweptClearance(CollisionConstraint):
    """d >= eps over the planned interval [t_{k-1}, t_k] of every node k >= 1 (module docstring)."""

    def __init__(self, symbolic, pairs: list[Pair], slices: ParamSlices, dt: float, samples: int = 1, bound: bool = True):
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        self.symbolic, self.pairs, self.slices = symbolic, pairs, slices
        self.dt, self.samples, self.bound = float(dt), int(samples), bound
        self.nq = symbolic.nq
        self.nx = 2 * self.nq
        self.n_obstacles = (slices.obstacles.stop - slices.obstacles.start) // POSE_SIZE
        self.name = f"{'swept' if bound else 'sampled'}{samples}"
        # the directional bound needs the witness normal as an expression: closed-form pairs only
        self.directional = all(pair.backend == "closed_form" for pair in pairs)
        if bound:
            _check_revolute(symbolic.model)
        self._tightening = self._tightening_functions() if bound else None

    def size(self, K: int) -> int:
        return self.samples * K

    def _offsets(self) -> list[float]:
        """tau of each piece's centre before t_k: dt (2j + 1) / (2 samples)."""
        return [self.dt * (2 * j + 1) / (2 * self.samples) for j in range(self.samples)]

    @property
    def half_width(self) -> float:
        return self.dt / (2 * self.samples)

    def _obstacles_at(self, p, tau: float):
        """Obstacle poses tau seconds before the node: positions moved back along the velocity."""
        po, w = p[self.slices.obstacles], p[self.slices.obstacle_velocities]
        parts = []
        for o in range(self.n_obstacles):
            parts += [po[POSE_SIZE * o : POSE_SIZE * o + 3] - tau * w[3 * o : 3 * o + 3], po[POSE_SIZE * o + 3 : POSE_SIZE * (o + 1)]]
        return ca.vertcat(*parts) if parts else po

    def _tightening_functions(self) -> tuple[ca.Function, ca.Function]:
        """SX (x, p) -> T per row (module docstring), and with its x-Jacobian."""
        # p is the whole node vector: the obstacle velocities are its last block
        x, p = ca.SX.sym("x", self.nx), ca.SX.sym("p", self.slices.obstacle_velocities.stop)
        q, v = x[: self.nq], x[self.nq :]
        rows = []
        for tau in self._offsets():
            q_c, po_c = q - tau * v, self._obstacles_at(p, tau)
            for pair in self.pairs:
                w = p[self.slices.obstacle_velocities][3 * pair.obstacle : 3 * pair.obstacle + 3]
                rows.append(self._directional(q_c, v, po_c, w, pair) if self.directional else self._isotropic(q_c, v, w, pair))
        t = ca.vertcat(*rows) if rows else ca.SX(0, 1)
        value = ca.Function("swept_tightening", [x, p], [t])
        jacobian = ca.Function("swept_tightening_jac", [x, p], [t, ca.jacobian(t, x)])
        return value, jacobian

    def _endpoint_motion(self, q, v, capsule: int) -> list[tuple]:
        """(e, e') of the capsule segment's endpoints at q moving with joint velocity v."""
        c = self.symbolic.robot.capsules[capsule]
        world = self.symbolic.joint_world_placements(q)[c.joint_id]
        out = []
        for local in self._endpoints_in_joint(capsule):
            point = world.p + world.R @ ca.DM(local)
            out.append((point, self.symbolic.point_jacobian_expr(q, c.joint_id, point) @ v))
        return out

    def _directional(self, q_c, v, po_c, w, pair: Pair):
        """max_i(n.e_i + |n.(de_i - w)| h) - max_i n.e_i + S^2 R h^2/2."""
        from csqp.geometry.closed_form import core_points, distance_and_normal

        position, rotation = capsule_pose_expr(self.symbolic, q_c, pair.capsule)
        point_a, point_b = core_points(pair.shape_a, position, rotation, pair.shape_b, *obstacle_pose_expr(po_c, pair.obstacle))
        _, normal = distance_and_normal(pair.shape_a, point_a, pair.shape_b, point_b)
        h = self.half_width
        reach, grown = [], []
        for e, de in self._endpoint_motion(q_c, v, pair.capsule):
            along = ca.dot(normal, e)
            reach.append(along)
            grown.append(along + _smooth_abs(ca.dot(normal, de - w)) * h)
        # an upper bound of the first max minus a lower one of the second (smooth max - s)
        spread = _smooth_max(*grown, SMOOTHING_LENGTH) - _smooth_max(*reach, SMOOTHING_LENGTH) + SMOOTHING_LENGTH
        return spread + self._derivative_bound(v, pair.capsule, 2) * h * h / 2

    def _isotropic(self, q_c, v, w, pair: Pair):
        """h (max_i |e_i'| + |w|) + S^2 R h^2 / 2."""
        h = self.half_width
        speeds = [_smooth_norm(de) for _, de in self._endpoint_motion(q_c, v, pair.capsule)]
        return h * (_smooth_max(*speeds, SMOOTHING) + _smooth_norm(w)) + self._derivative_bound(v, pair.capsule, 2) * h * h / 2

    def _endpoints_in_joint(self, capsule: int) -> list[np.ndarray]:
        c = self.symbolic.robot.capsules[capsule]
        half = 0.5 * c.spec.shape.length
        return [c.placement_in_joint.act(np.array([0.0, 0.0, s])) for s in (-half, half)]

    def _derivative_bound(self, v, capsule: int, order: int):
        """Bound on |d^k p / dt^k| of any segment point along q(t) = q + t v. p is a chain
        t_1 + R_1 (t_2 + R_2 (... + R_n p_tip)) of joint rotations R_j(q_j + t v_j); each
        derivative of a product of rotations costs at most a factor sum |v_j| (|a_j x .| <= 1),
        so |p^(k)| <= sum_l S_<l^k |t_l| + S^k |p_tip|, S_<l the sum of |v_j| before link l."""
        model = self.symbolic.model
        chain = []
        j = self.symbolic.robot.capsules[capsule].joint_id
        while j > 0:
            chain.append(j)
            j = model.parents[j]
        chain.reverse()
        tip = max(float(np.linalg.norm(point)) for point in self._endpoints_in_joint(capsule))
        total, before = 0, 0
        for k, joint in enumerate(chain):
            if k:  # the link into `joint` is moved by the joints before it
                total = total + before**order * float(np.linalg.norm(model.jointPlacements[joint].translation))
            before = before + _smooth_abs(v[model.joints[joint].idx_v])
        return total + before**order * tip

    def value(self, x, p, source):
        q, v = x[: self.nq], x[self.nq :]
        parts = [source(q - tau * v, self._obstacles_at(p, tau), False)[0] for tau in self._offsets()]
        g = ca.vertcat(*parts) - p[self.slices.eps]
        if self.bound:
            g = g - self._tightening[0](x, p)
        return g

    def value_and_jacobian(self, x, p, source):
        q, v = x[: self.nq], x[self.nq :]
        values, rows = [], []
        for tau in self._offsets():
            d, D = source(q - tau * v, self._obstacles_at(p, tau), True)
            values.append(d)
            rows.append(ca.horzcat(D, -tau * D))
        g, G = ca.vertcat(*values) - p[self.slices.eps], ca.vertcat(*rows)
        if self.bound:
            t, T = self._tightening[1](x, p)
            g, G = g - t, G - T
        return g, G


def _check_revolute(model) -> None:
    for joint in model.joints[1:]:
        if not joint.shortname().startswith(("JointModelR", "JointModelRevolute")):
            raise ValueError(f"the swept clearance bound assumes revolute joints; {joint.shortname()} is not")


SAFETY_FORMS = ("nodes", "swept", "sampled")


def make_constraint(form: str, samples: int, symbolic, pairs: list[Pair], slices: ParamSlices, dt: float) -> CollisionConstraint:
    """The constraint model of a safety form: 'nodes', 'swept' (guaranteed) or 'sampled'."""
    if form == "nodes":
        return NodeClearance(slices, symbolic.nq, 2 * symbolic.nq)
    if form in ("swept", "sampled"):
        return SweptClearance(symbolic, pairs, slices, dt, samples, bound=form == "swept")
    raise ValueError(f"unknown safety form {form!r}; valid: {SAFETY_FORMS}")
