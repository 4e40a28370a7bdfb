"""Collision constraint models: one definition of the rows g(x, p) >= 0 and their x-Jacobian.

A model is written once over a `DistanceSource` (the K pair distances d(q, po) and dd/dq, on SX
or MX symbols) and is read by the Python reference (csqp.ocp) and by the C generator
(codegen.functions) alike, so a new constraint form is one class here plus its tests.

- `NodeClearance`: d(q_k) - eps at every node (the paper's and CSQP's form).
- `SweptClearance`: d >= eps on the whole planned interval before each node, not only at it.
  The planned path of the semi-implicit Euler model is q(t) = q_k - (t_k - t) v_k on
  [t_{k-1}, t_k] (constant joint velocity); obstacles translate at their predicted velocity w.
  The interval is cut into `samples` pieces of half-width h = dt / (2 samples); at each piece's
  centre c the rows are d(q_c, o_c) - eps - T >= 0, T bounding how far d can fall within h of c:

  * sphere/capsule obstacles, directional bound: with n the witness normal at c, the separation along
    the fixed n (n.b(t) - max_i n.e_i(t) - radii, e_i the capsule segment's endpoints, b the
    obstacle's core) is a lower bound of d(t) for convex shapes and equals d(c) at c. Expanding
    e_i(t) to first order at c (exact velocity of the constant-velocity path) with a second-order
    remainder |e''| <= P(v) (a quadratic in v from the link lengths, zero at rest), d falls by at
    most max_i |n.(e_i' - w)| h + P h^2/2. The maximum of absolute values is split into one row
    per endpoint and sign, T = sigma n.(e_i' - w) h + P h^2/2: four smooth rows per pair with no
    kink and almost no curvature, so that the Gauss-Newton SQP converges on them as on node rows.
    Moving along an obstacle costs almost nothing; moving towards it costs its rate.
  * any other obstacle (box, cylinder, ellipsoid, mesh), isotropic bound (no derivative of coal's
    or the iterative forms' normal): one row per endpoint,
    T = h (|e_i'| + |w|) + P h^2/2, since |d'| is at most the fastest point's speed plus the obstacle's.

  Rows are ordered (piece, variant, pair). A row set that holds keeps d >= eps at every point of
  its piece (while d > 0 there, as it is). With `bound=False` the rows are plain samples
  d(q_c, o_c) - eps, one per pair and piece: denser checks, no guarantee.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from csqp.geometry.closed_form import has_smooth_normal, witness
from csqp.geometry.pairs import POSE_SIZE, Pair, capsule_pose_expr, obstacle_pose_expr
from csqp.scenario import SAFETY_FORMS

# (q, obstacle poses, with_jacobian) -> (d (K), dd/dq (K x nq) or None), on SX or MX symbols
DistanceSource = Callable[[object, object, bool], tuple[object, object]]

# |z| <= sqrt(|z|^2 + s^2): a smooth upper bound of a speed (the SQP's Newton steps need it
# smooth), at most s h of margin; used by the isotropic (coal) bound only.
SMOOTHING = 1e-2  # m/s


def _smooth_norm(v):
    return ca.sqrt(ca.sumsqr(v) + SMOOTHING**2)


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
        # the directional bound differentiates the witness normal: sphere/capsule obstacles only
        self.directional = all(pair.backend == "closed_form" and has_smooth_normal(pair.shape_b) for pair in pairs)
        if bound:
            _check_revolute(symbolic.model)
        self._tightening = self._tightening_functions() if bound else None

    @property
    def rows_per_pair(self) -> int:
        """Rows of one pair and piece: one per (segment endpoint, direction of its normal rate) for
        the directional bound, one per endpoint for the isotropic one, one plain sample unbounded."""
        if not self.bound:
            return 1
        return 4 if self.directional else 2

    def size(self, K: int) -> int:
        return self.samples * self.rows_per_pair * K

    def _offsets(self) -> list[float]:
        return piece_centres(self.dt, self.samples)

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
        """SX (x, p) -> T per row, rows ordered (piece, variant, pair), and with its x-Jacobian.

        Each row is sign * rate + curvature (directional) or speed + curvature (isotropic). The
        Jacobian is written out (`_rates`): automatic differentiation of the rates through the
        forward kinematics made the node function three times larger."""
        # p is the whole node vector: the obstacle velocities are its last block
        x, p = ca.SX.sym("x", self.nx), ca.SX.sym("p", self.slices.obstacle_velocities.stop)
        q, v = x[: self.nq], x[self.nq :]
        h = self.half_width
        values, jacobians = [], []
        for tau in self._offsets():
            q_c, po_c = q - tau * v, self._obstacles_at(p, tau)
            terms = []
            for pair in self.pairs:
                w = p[self.slices.obstacle_velocities][3 * pair.obstacle : 3 * pair.obstacle + 3]
                rates = self._rates(q_c, v, po_c, w, pair, tau)
                curvature, d_curvature = second_derivative_bound(self.symbolic, v, pair.capsule)
                terms.append((rates, curvature * h * h / 2, ca.horzcat(ca.SX(1, self.nq), d_curvature * h * h / 2)))
            for variant in range(self.rows_per_pair):
                endpoint, sign = divmod(variant, 2) if self.directional else (variant, 0)
                factor = -1.0 if sign else 1.0
                for rates, curvature, d_curvature in terms:
                    rate, d_rate = rates[endpoint]
                    values.append(factor * rate + curvature)
                    jacobians.append(factor * d_rate + d_curvature)
        t = ca.vertcat(*values) if values else ca.SX(0, 1)
        T = ca.vertcat(*jacobians) if jacobians else ca.SX(0, self.nx)
        value = ca.Function("swept_tightening", [x, p], [t])
        jacobian = ca.Function("swept_tightening_jac", [x, p], [t, T])
        return value, jacobian

    def _rates(self, q_c, v, po_c, w, pair: Pair, tau: float) -> list[tuple]:
        """[(rate, d rate / dx (1 x nx)) per segment endpoint]: rate = h n.(e' - w) (directional) or
        h (|e'| + |w|) (isotropic), at the piece centre q_c = q - tau v (`endpoint_motion`).

        The normal moves with the capsule's pose (p, R): dn/dq_k = dn/dp (a_k x (p - o_k)) +
        dn/dR (a_k x R). Then d rate/dq = d rate/dq_c and d rate/dv = -tau d rate/dq_c + h n.c
        (the velocity's own contribution)."""
        h = self.half_width
        motions = endpoint_motion(self.symbolic, pair.capsule, q_c, v)
        if not self.directional:
            return [(h * rate + h * _smooth_norm(w), h * d_rate) for rate, d_rate in endpoint_speeds(motions, self.nq, tau)]
        normal, d_normal = self._normal_and_pose_derivative(q_c, po_c, pair, motions[0].axes, motions[0].origins)
        out = []
        for m in motions:
            rate = h * ca.dot(normal, m.velocity - w)
            by_q = [h * (ca.dot(d_normal[k], m.velocity - w) + ca.dot(normal, m.d_velocity[k])) for k in range(len(m.columns))]
            by_v = [h * ca.dot(normal, m.lever[k]) for k in range(len(m.columns))]
            out.append((rate, _row(by_q, by_v, m.columns, self.nq, tau)))
        return out

    def _normal_and_pose_derivative(self, q_c, po_c, pair: Pair, axes, origins) -> tuple[object, list]:
        """The witness normal at q_c and dn/dq_k for each chain joint, through the capsule's pose."""
        position, rotation = capsule_pose_expr(self.symbolic, q_c, pair.capsule)
        p_s, r_s = ca.SX.sym("p", 3), ca.SX.sym("R", 3, 3)
        obstacle = [ca.SX.sym("po", 3), ca.SX.sym("Ro", 3, 3)]
        _, _, n_s = witness(pair.shape_a, p_s, r_s, pair.shape_b, *obstacle)
        at_pose = ca.Function("normal", [p_s, r_s, *obstacle], [n_s, ca.jacobian(n_s, p_s), ca.jacobian(n_s, ca.vec(r_s))])
        normal, by_position, by_rotation = at_pose(position, rotation, *obstacle_pose_expr(po_c, pair.obstacle))
        d_normal = []
        for axis, origin in zip(axes, origins):
            turned = ca.horzcat(*[ca.cross(axis, rotation[:, i]) for i in range(3)])
            d_normal.append(by_position @ ca.cross(axis, position - origin) + by_rotation @ ca.vec(turned))
        return normal, d_normal

    def _plain_rows(self, x, p, source, with_jacobian: bool):
        """d(q_c, o_c) per piece, repeated for each row variant, and its x-Jacobian."""
        q, v = x[: self.nq], x[self.nq :]
        values, jacobians = [], []
        for tau in self._offsets():
            d, D = source(q - tau * v, self._obstacles_at(p, tau), with_jacobian)
            values += [d] * self.rows_per_pair
            if with_jacobian:
                jacobians += [ca.horzcat(D, -tau * D)] * self.rows_per_pair
        return ca.vertcat(*values), ca.vertcat(*jacobians) if with_jacobian else None

    def value(self, x, p, source):
        g = self._plain_rows(x, p, source, False)[0] - p[self.slices.eps]
        if self.bound:
            g = g - self._tightening[0](x, p)
        return g

    def value_and_jacobian(self, x, p, source):
        g, G = self._plain_rows(x, p, source, True)
        g = g - p[self.slices.eps]
        if self.bound:
            t, T = self._tightening[1](x, p)
            g, G = g - t, G - T
        return g, G


@dataclass
class EndpointMotion:
    """One capsule segment endpoint e moving with the constant-velocity path through q_c:
    e' = sum_k c_k v_k over the chain joints k (world axes a_k, origins o_k, c_k = a_k x (e - o_k)),
    and de'/dq_k = a_k x sum_{j>k} c_j v_j + (sum_{j<=k} a_j v_j) x c_k (joints after k move e
    and the later axes rigidly)."""

    velocity: object
    d_velocity: list
    lever: list  # c_k = de/dq_k
    columns: list[int]  # v indices of the chain joints
    axes: list
    origins: list


def piece_centres(dt: float, samples: int) -> list[float]:
    """tau of each piece's centre before t_k: dt (2j + 1) / (2 samples)."""
    return [dt * (2 * j + 1) / (2 * samples) for j in range(samples)]


def chain(symbolic, capsule: int) -> list[int]:
    """Joint ids from the base to the capsule's joint."""
    out, j = [], symbolic.robot.capsules[capsule].joint_id
    while j > 0:
        out.append(j)
        j = symbolic.model.parents[j]
    return out[::-1]


def endpoints_in_joint(symbolic, capsule: int) -> list[np.ndarray]:
    c = symbolic.robot.capsules[capsule]
    half = 0.5 * c.spec.shape.length
    return [c.placement_in_joint.act(np.array([0.0, 0.0, s])) for s in (-half, half)]


def endpoint_motion(symbolic, capsule: int, q_c, v) -> list[EndpointMotion]:
    """EndpointMotion of both endpoints of a capsule's segment at q_c with joint velocity v."""
    model = symbolic.model
    joints = chain(symbolic, capsule)
    world = symbolic.joint_world_placements(q_c)
    axes = [world[j].R @ symbolic.kinds[j - 1].subspace[3:] for j in joints]
    origins = [world[j].p for j in joints]
    columns = [model.joints[j].idx_v for j in joints]
    speeds = [v[i] for i in columns]
    spin = []  # sum_{j<=k} a_j v_j
    for axis, speed in zip(axes, speeds):
        spin.append(axis * speed if not spin else spin[-1] + axis * speed)
    body = world[symbolic.robot.capsules[capsule].joint_id]
    out = []
    for local in endpoints_in_joint(symbolic, capsule):
        e = body.p + body.R @ ca.DM(local)
        lever = [ca.cross(axis, e - origin) for axis, origin in zip(axes, origins)]
        later = [None] * len(lever)  # sum_{j>k} c_j v_j
        acc = ca.SX.zeros(3, 1)
        for k in range(len(lever) - 1, -1, -1):
            later[k] = acc
            acc = acc + lever[k] * speeds[k]
        d_velocity = [ca.cross(axes[k], later[k]) + ca.cross(spin[k], lever[k]) for k in range(len(lever))]
        out.append(EndpointMotion(acc, d_velocity, lever, columns, axes, origins))
    return out


def _row(by_q: list, by_v: list, columns: list[int], nq: int, tau: float):
    """1 x nx row from derivatives by q_c and by v at the chain columns (q_c = q - tau v)."""
    row = ca.SX(1, 2 * nq)
    for k, column in enumerate(columns):
        row[0, column] = by_q[k]
        row[0, nq + column] = by_v[k] - tau * by_q[k]
    return row


def endpoint_speeds(motions: list[EndpointMotion], nq: int, tau: float) -> list[tuple]:
    """[(smooth |e'|, its x-derivative)] per endpoint, at q_c = q - tau v."""
    out = []
    for m in motions:
        speed = _smooth_norm(m.velocity)
        by_q = [ca.dot(m.velocity, d) / speed for d in m.d_velocity]
        by_v = [ca.dot(m.velocity, c) / speed for c in m.lever]
        out.append((speed, _row(by_q, by_v, m.columns, nq, tau)))
    return out


def second_derivative_bound(symbolic, v, capsule: int) -> tuple[object, object]:
    """A smooth bound on |p''| for any segment point along q(t) = q + t v, and its v-gradient.

    With joint axes a_j, d^2 p / dq_a dq_b = a_a x (a_b x (p - o_b)) for a before b in the chain,
    of norm at most rho_b, the chain length from joint b to the farthest endpoint. So
    |p''| <= sum_ab rho_max(a,b) |v_a| |v_b| <= sum_a v_a^2 sum_b rho_max(a,b) (as
    |v_a| |v_b| <= (v_a^2 + v_b^2) / 2): a quadratic with constant Hessian, zero at rest."""
    model = symbolic.model
    joints = chain(symbolic, capsule)
    tip = max(float(np.linalg.norm(point)) for point in endpoints_in_joint(symbolic, capsule))
    links = [float(np.linalg.norm(model.jointPlacements[joint].translation)) for joint in joints]
    rho = [sum(links[a + 1 :]) + tip for a in range(len(joints))]
    weights = [sum(rho[max(a, b)] for b in range(len(joints))) for a in range(len(joints))]
    gradient = ca.SX(1, symbolic.nq)
    bound = 0
    for weight, joint in zip(weights, joints):
        speed = v[model.joints[joint].idx_v]
        bound = bound + weight * speed**2
        gradient[0, model.joints[joint].idx_v] = 2 * weight * speed
    return bound, gradient


def _check_revolute(model) -> None:
    for joint in model.joints[1:]:
        if not joint.shortname().startswith(("JointModelR", "JointModelRevolute")):
            raise ValueError(f"the swept clearance bound assumes revolute joints; {joint.shortname()} is not")


class SelfClearance(CollisionConstraint):
    """d_ab >= eps_self between pairs of the arm's own capsules, in the safety form of the obstacle
    rows: at the node ('nodes'), over the planned interval ('swept'), or plain samples ('sampled').

    Swept, directional bound with both bodies moving: with n the witness normal at the piece
    centre c, the separation along the fixed n, min_j n.b_j(t) - max_i n.a_i(t) - radii (a_i, b_j
    the two segments' endpoints), is a lower bound of d(t) for convex shapes and equals d(c) at c.
    To first order it falls by at most h (max_i |n.a_i'| + max_j |n.b_j'|), with the second-order
    remainder (P_A + P_B) h^2/2. Each max of absolute values is split into its four (endpoint,
    sign) cases, so a pair gives 16 smooth rows per piece, each linear in v at fixed q (the
    isotropic form |a'| + |b'| made the Gauss-Newton SQP crawl: 79 iterations to 1e-4 on a folding
    UR5, against 8 for node rows). The normal's q-derivative is CasADi's, through both capsule
    poses. The rows read no parameters: the margin is fixed when the solver is generated."""

    def __init__(self, symbolic, pairs, form: str, samples: int, dt: float, eps: float):
        from csqp.geometry.self_pairs import self_distance_functions, self_normal_function

        self.symbolic, self.pairs, self.form = symbolic, pairs, form
        self.samples = 1 if form == "nodes" else int(samples)
        self.dt, self.eps, self.nq = float(dt), float(eps), symbolic.nq
        self.name = f"self_{form}"
        self._jacobians = self_distance_functions(symbolic, pairs)[1]
        if form == "swept":
            _check_revolute(symbolic.model)
            self._normals = self_normal_function(symbolic, pairs)
        self._rows = self._row_functions()

    @property
    def rows_per_pair(self) -> int:
        return 16 if self.form == "swept" else 1

    def size(self, K: int) -> int:
        return self.samples * self.rows_per_pair * len(self.pairs)

    def _offsets(self) -> list[float]:
        return [0.0] if self.form == "nodes" else piece_centres(self.dt, self.samples)

    def _side_rates(self, motions: list[EndpointMotion], normal, d_normal, tau: float, h: float) -> list[tuple]:
        """[(sign h n.e', its x-derivative)] for each (endpoint, sign) of one capsule: the normal
        moves with every joint (both bodies'), the endpoint with its own chain."""
        out = []
        for m in motions:
            rate = h * ca.dot(normal, m.velocity)
            by_q, by_v = h * (m.velocity.T @ d_normal), ca.SX(1, self.nq)
            for k, column in enumerate(m.columns):
                by_q[0, column] += h * ca.dot(normal, m.d_velocity[k])
                by_v[0, column] = h * ca.dot(normal, m.lever[k])
            row = ca.horzcat(by_q, by_v - tau * by_q)
            out += [(rate, row), (-rate, -row)]
        return out

    def _row_functions(self) -> tuple[ca.Function, ca.Function]:
        """SX x -> g and x -> (g, dg/dx), rows ordered (piece, bound variant, pair)."""
        x = ca.SX.sym("x", 2 * self.nq)
        q, v = x[: self.nq], x[self.nq :]
        h = self.dt / (2 * self.samples)
        values, jacobians = [], []
        for tau in self._offsets():
            q_c = q - tau * v
            d, D = self._jacobians(q_c)
            plain = ca.horzcat(D, -tau * D)
            if self.form != "swept":
                values.append(d - self.eps)
                jacobians.append(plain)
                continue
            normals = self._normals(q_c)
            capsules = {c for pair in self.pairs for c in (pair.capsule_a, pair.capsule_b)}
            motions = {c: endpoint_motion(self.symbolic, c, q_c, v) for c in capsules}
            curves = {c: second_derivative_bound(self.symbolic, v, c) for c in capsules}
            bounds = []
            for k, pair in enumerate(self.pairs):
                normal, d_normal = normals[2 * k], normals[2 * k + 1]
                rates_a = self._side_rates(motions[pair.capsule_a], -normal, -d_normal, tau, h)
                rates_b = self._side_rates(motions[pair.capsule_b], normal, d_normal, tau, h)
                (curve_a, grad_a), (curve_b, grad_b) = curves[pair.capsule_a], curves[pair.capsule_b]
                curvature = (curve_a + curve_b) * h * h / 2
                d_curvature = ca.horzcat(ca.SX(1, self.nq), (grad_a + grad_b) * h * h / 2)
                bounds.append([(ra + rb + curvature, da + db + d_curvature) for ra, da in rates_a for rb, db in rates_b])
            for variant in range(self.rows_per_pair):
                for k, pair_bounds in enumerate(bounds):
                    t, T = pair_bounds[variant]
                    values.append(d[k] - self.eps - t)
                    jacobians.append(plain[k, :] - T)
        g = ca.vertcat(*values) if values else ca.SX(0, 1)
        G = ca.vertcat(*jacobians) if jacobians else ca.SX(0, 2 * self.nq)
        return ca.Function("self_rows", [x], [g]), ca.Function("self_rows_jac", [x], [g, G])

    def value(self, x, p, source):
        return self._rows[0](x)

    def value_and_jacobian(self, x, p, source):
        return self._rows[1](x)


class ConstraintStack(CollisionConstraint):
    """The obstacle rows followed by the self-collision rows of one node."""

    def __init__(self, obstacle: CollisionConstraint, self_rows: SelfClearance):
        self.obstacle, self.self_rows = obstacle, self_rows
        self.name = obstacle.name

    @property
    def rows_per_pair(self) -> int:
        return self.obstacle.rows_per_pair

    def size(self, K: int) -> int:
        return self.obstacle.size(K) + self.self_rows.size(K)

    def value(self, x, p, source):
        return ca.vertcat(self.obstacle.value(x, p, source), self.self_rows.value(x, p, source))

    def value_and_jacobian(self, x, p, source):
        g, G = self.obstacle.value_and_jacobian(x, p, source)
        g_s, G_s = self.self_rows.value_and_jacobian(x, p, source)
        return ca.vertcat(g, g_s), ca.vertcat(G, G_s)


# what csqp simulate / demo / generate / campaign run unless told otherwise; OcpOptions keeps the
# paper's node rows (the form crocoddyl, mim-solvers and the penalty comparisons share)
DEFAULT_SAFETY = "swept"


def make_constraint(form: str, samples: int, symbolic, pairs: list[Pair], slices: ParamSlices, dt: float) -> CollisionConstraint:
    """The constraint model of a safety form: 'nodes', 'swept' (guaranteed) or 'sampled'."""
    if form == "nodes":
        return NodeClearance(slices, symbolic.nq, 2 * symbolic.nq)
    if form in ("swept", "sampled"):
        return SweptClearance(symbolic, pairs, slices, dt, samples, bound=form == "swept")
    raise ValueError(f"unknown safety form {form!r}; valid: {SAFETY_FORMS}")
