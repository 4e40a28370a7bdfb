"""Rigid-body algorithms in CasADi SX, written from the pinocchio.Model data.

pin 4 ships no `pinocchio.casadi`, so frame placements, RNEA with its analytic derivatives (one
world-frame pass that also gives M and g(q)), ABA, the SE(3) log and the semi-implicit Euler step
are written here over (R, p) pairs and 6-vectors in Pinocchio's
[linear; angular] order. Every function is checked against Pinocchio in tests/test_symbolic.py.

The forward-dynamics Jacobian is assembled as M^-1 [-dRNEA/dq, -dRNEA/dv, I]: M, the bias and
the RNEA Jacobians from one world-frame pass with the analytic derivatives of Carpentier & Mansard
(as pinocchio's computeRNEADerivatives), M^-1 from a symbolic Cholesky factor;
scripts/bench_dynamics.py measures it against plain `jacobian(aba)`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import pinocchio as pin

from csqp.robot import Robot

SX = ca.SX

# ----------------------------------------------------------------------------------------------
# small spatial algebra on (R, p) and [linear; angular] 6-vectors
# ----------------------------------------------------------------------------------------------


def skew(w) -> SX:
    return ca.vertcat(
        ca.horzcat(0, -w[2], w[1]),
        ca.horzcat(w[2], 0, -w[0]),
        ca.horzcat(-w[1], w[0], 0),
    )


def _const(matrix: np.ndarray) -> SX:
    """A numeric matrix as SX with exact zeros dropped, so CasADi skips structural zeros."""
    return ca.sparsify(SX(ca.DM(np.asarray(matrix, dtype=float))))


@dataclass(frozen=True)
class Placement:
    """A rigid transform (R, p) acting as x -> R x + p."""

    R: SX
    p: SX

    @staticmethod
    def from_se3(m: pin.SE3) -> Placement:
        return Placement(_const(m.rotation), _const(m.translation.reshape(3, 1)))

    def __mul__(self, other: Placement) -> Placement:
        return Placement(self.R @ other.R, self.R @ other.p + self.p)

    def action(self) -> SX:
        """6x6 matrix mapping motions expressed in the child frame to the parent frame."""
        return ca.vertcat(ca.horzcat(self.R, skew(self.p) @ self.R), ca.horzcat(SX(3, 3), self.R))

    def inverse_action(self) -> SX:
        """6x6 matrix mapping motions from the parent frame to the child frame."""
        Rt = self.R.T
        return ca.vertcat(ca.horzcat(Rt, -Rt @ skew(self.p)), ca.horzcat(SX(3, 3), Rt))


def motion_cross(m: SX, n: SX) -> SX:
    """m x n for motions (spatial velocity cross product)."""
    v, w = m[:3], m[3:]
    return ca.vertcat(ca.cross(w, n[:3]) + ca.cross(v, n[3:]), ca.cross(w, n[3:]))


def force_cross(m: SX, f: SX) -> SX:
    """m x* f: a motion acting on a force (the dual cross product)."""
    v, w = m[:3], m[3:]
    return ca.vertcat(ca.cross(w, f[:3]), ca.cross(w, f[3:]) + ca.cross(v, f[:3]))


def spatial_inertia(inertia: pin.Inertia) -> SX:
    """6x6 spatial inertia in Pinocchio's [linear; angular] order, about the body frame origin."""
    return _const(inertia.matrix())


def _motion_cross_matrix(m: SX) -> SX:
    """crm(m): crm(m) n = m x n for motions."""
    v, w = m[:3], m[3:]
    return ca.vertcat(ca.horzcat(skew(w), skew(v)), ca.horzcat(SX(3, 3), skew(w)))


def _force_cross_matrix(m: SX) -> SX:
    """crf(m): crf(m) f = m x* f for forces, = -crm(m)'."""
    v, w = m[:3], m[3:]
    return ca.vertcat(ca.horzcat(skew(w), SX(3, 3)), ca.horzcat(skew(v), skew(w)))


def _momentum_matrix(h: SX) -> SX:
    """The matrix of m -> m x* h (h a force or momentum)."""
    f, n = h[:3], h[3:]
    return ca.vertcat(ca.horzcat(SX(3, 3), -skew(f)), ca.horzcat(-skew(f), -skew(n)))


def _world_inertia(placement: Placement, inertia: pin.Inertia) -> SX:
    """6x6 spatial inertia of a body at `placement`, about the world origin in world axes, built
    from mass, world centre of mass and rotated central inertia (cheaper than X^-T Y X^-1)."""
    mass = float(inertia.mass)
    c = placement.R @ _const(inertia.lever.reshape(3, 1)) + placement.p
    central = placement.R @ _const(inertia.inertia) @ placement.R.T
    C = skew(c)
    return ca.vertcat(
        ca.horzcat(mass * SX.eye(3), -mass * C),
        ca.horzcat(mass * C, central - mass * (C @ C)),
    )


# ----------------------------------------------------------------------------------------------
# SO(3) / SE(3) logarithms
# ----------------------------------------------------------------------------------------------

_SMALL_ANGLE_SIN2 = 1e-8  # below this sin^2(theta) the Taylor branch is exact to machine precision
_NEAR_PI_COS = -0.99  # below this cos(theta) the axis comes from the symmetric part of R


def spd_inverse(M: SX) -> SX:
    """Inverse of a symmetric positive definite matrix via its Cholesky factor M = L L'."""
    n = M.shape[0]
    L = [[SX(0)] * n for _ in range(n)]
    for j in range(n):
        L[j][j] = ca.sqrt(M[j, j] - sum((L[j][k] ** 2 for k in range(j)), SX(0)))
        for i in range(j + 1, n):
            L[i][j] = (M[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), SX(0))) / L[j][j]
    Linv = [[SX(0)] * n for _ in range(n)]  # lower triangular L^-1, column by column
    for j in range(n):
        Linv[j][j] = 1 / L[j][j]
        for i in range(j + 1, n):
            Linv[i][j] = -sum((L[i][k] * Linv[k][j] for k in range(j, i)), SX(0)) / L[i][i]
    inverse = SX(n, n)
    for i in range(n):  # M^-1 = L^-T L^-1
        for j in range(i + 1):
            inverse[i, j] = inverse[j, i] = sum((Linv[k][i] * Linv[k][j] for k in range(i, n)), SX(0))
    return inverse


def log3_with_angle(R: SX) -> tuple[SX, SX]:
    """(w, theta) with exp(skew(w)) = R, theta = |w| in [0, pi].

    Three branches selected by if_else so value and AD derivative stay finite everywhere:
    Taylor series at the identity, the skew-part formula in between, and near pi the axis from
    the symmetric part (R + R^T)/2 - cos(theta) I = (1 - cos theta) a a^T.
    """
    s = 0.5 * ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])  # sin(theta) a
    cos_t = ca.fmin(ca.fmax(0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1), -1), 1)
    sin2 = ca.sumsqr(s)
    small = ca.logic_and(cos_t > 0, sin2 <= _SMALL_ANGLE_SIN2)
    sin_t = ca.sqrt(ca.if_else(small, 1.0, sin2) + 1e-300)  # guarded: sqrt'(0) would be inf at pi
    theta_regular = ca.atan2(sin_t, cos_t)

    w_small = s * (1 + sin2 / 6 + 3 * sin2**2 / 40)
    w_regular = theta_regular / sin_t * s

    one_minus_cos = 1 - cos_t
    B = 0.5 * (R + R.T) - cos_t * SX.eye(3)
    diag = [B[0, 0], B[1, 1], B[2, 2]]
    k0 = ca.logic_and(diag[0] >= diag[1], diag[0] >= diag[2])
    k1 = ca.logic_and(ca.logic_not(k0), diag[1] >= diag[2])
    column = ca.if_else(k0, B[:, 0], ca.if_else(k1, B[:, 1], B[:, 2]))
    pivot = ca.if_else(k0, diag[0], ca.if_else(k1, diag[1], diag[2]))
    s_pivot = ca.if_else(k0, s[0], ca.if_else(k1, s[1], s[2]))
    denominator = ca.sqrt(ca.fmax(pivot * one_minus_cos, 1e-300))
    axis = column / denominator * ca.if_else(s_pivot < 0, -1.0, 1.0)
    w_pi = theta_regular * axis

    near_pi = cos_t < _NEAR_PI_COS
    w = ca.if_else(small, w_small, ca.if_else(near_pi, w_pi, w_regular))
    theta = ca.if_else(small, ca.sqrt(sin2 + 1e-300), theta_regular)
    return w, theta


def log3(R: SX) -> SX:
    return log3_with_angle(R)[0]


def log6(R: SX, p: SX) -> SX:
    """[v; w] with exp6([v; w]) = (R, p), Pinocchio's `log6` order (linear first)."""
    w, theta = log3_with_angle(R)
    theta2 = ca.sumsqr(w)
    small = theta2 < 1e-6
    t = ca.if_else(small, 1.0, theta)  # guarded angle for the regular formula
    alpha_regular = t * ca.sin(t) / (2 * (1 - ca.cos(t)))
    beta_regular = (1 - alpha_regular) / (t * t)
    alpha = ca.if_else(small, 1 - theta2 / 12 - theta2**2 / 720, alpha_regular)
    beta = ca.if_else(small, 1.0 / 12 + theta2 / 720, beta_regular)
    v = alpha * p - 0.5 * ca.cross(w, p) + beta * ca.dot(w, p) * w
    return ca.vertcat(v, w)


def log6_jacobian(R: SX, p: SX) -> SX:
    """Jlog6 (6 x 6): d log6(M exp6(delta)) / d delta at delta = 0, Pinocchio's `Jlog6`.

    Taken by AD of log6 along the first-order curve (R (I + [dw]), p + R dv), which has the
    derivative of M exp6(delta) at 0, so only log6 (not the kinematics) is differentiated.
    """
    delta = SX.sym("delta", 6)
    perturbed = log6(R @ (SX.eye(3) + skew(delta[3:])), p + R @ delta[:3])
    return ca.substitute(ca.jacobian(perturbed, delta), delta, SX.zeros(6))


# ----------------------------------------------------------------------------------------------
# joints
# ----------------------------------------------------------------------------------------------

_REVOLUTE_AXES = {"JointModelRX": (1, 0, 0), "JointModelRY": (0, 1, 0), "JointModelRZ": (0, 0, 1)}
_PRISMATIC_AXES = {"JointModelPX": (1, 0, 0), "JointModelPY": (0, 1, 0), "JointModelPZ": (0, 0, 1)}


@dataclass(frozen=True)
class JointKind:
    """A 1-DoF joint: motion subspace S (6-vector) and its placement as a function of q_i."""

    revolute: bool
    axis: np.ndarray

    @staticmethod
    def of(joint: pin.JointModel) -> JointKind:
        name = joint.shortname()
        if name in _REVOLUTE_AXES:
            return JointKind(True, np.array(_REVOLUTE_AXES[name], dtype=float))
        if name in _PRISMATIC_AXES:
            return JointKind(False, np.array(_PRISMATIC_AXES[name], dtype=float))
        if name == "JointModelRevoluteUnaligned":
            return JointKind(True, np.array(joint.axis, dtype=float).reshape(3))
        if name == "JointModelPrismaticUnaligned":
            return JointKind(False, np.array(joint.axis, dtype=float).reshape(3))
        raise NotImplementedError(f"joint type {name} is not supported by csqp.symbolic (1-DoF joints only)")

    @property
    def subspace(self) -> SX:
        zero = np.zeros(3)
        return _const(np.concatenate([zero, self.axis]) if self.revolute else np.concatenate([self.axis, zero]))

    def placement(self, qi: SX) -> Placement:
        if not self.revolute:
            return Placement(SX.eye(3), _const(self.axis.reshape(3, 1)) * qi)
        a = self.axis
        K = _const(np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]]))
        R = SX.eye(3) + ca.sin(qi) * K + (1 - ca.cos(qi)) * (K @ K)
        return Placement(R, SX(3, 1))


# ----------------------------------------------------------------------------------------------
# the robot
# ----------------------------------------------------------------------------------------------


def _check_vector(name: str, value, size: int) -> None:
    """Numeric arguments to the callable helpers are checked so wrong sizes fail clearly."""
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.size != size:
        raise ValueError(f"{name} must have {size} entries, got {array.size}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or inf: {array}")


class SymbolicRobot:
    """CasADi Functions of the robot's kinematics and dynamics (fixed-base chains of 1-DoF joints)."""

    def __init__(self, robot: Robot):
        self.robot = robot
        model = robot.model
        self.model = model
        self.nq, self.nv = model.nq, model.nv
        if self.nq != self.nv:
            raise NotImplementedError("csqp.symbolic supports 1-DoF joints only (nq == nv)")
        self.kinds = [JointKind.of(model.joints[i]) for i in range(1, model.njoints)]
        self.joint_placements = [Placement.from_se3(model.jointPlacements[i]) for i in range(model.njoints)]
        self.inertias = [spatial_inertia(model.inertias[i]) for i in range(model.njoints)]
        self.parents = list(model.parents)
        self.armature = np.asarray(model.armature, dtype=float)
        gravity = np.concatenate([model.gravity.linear, model.gravity.angular])
        self.base_acceleration = _const(-gravity.reshape(6, 1))  # a_0 = -g: gravity as a fictitious lift
        self.q = SX.sym("q", self.nq)
        self.v = SX.sym("v", self.nv)
        self.tau = SX.sym("tau", self.nv)
        self.a = SX.sym("a", self.nv)

    # -- kinematics -----------------------------------------------------------------------------
    def parent_from_joint(self, q: SX) -> list[Placement]:
        """liMi: placement of joint i in its parent's frame (index 0 unused)."""
        out = [Placement(SX.eye(3), SX(3, 1))]
        for i, kind in enumerate(self.kinds, start=1):
            out.append(self.joint_placements[i] * kind.placement(q[self.model.joints[i].idx_q]))
        return out

    def joint_world_placements(self, q: SX) -> list[Placement]:
        local = self.parent_from_joint(q)
        world = [local[0]]
        for i in range(1, self.model.njoints):
            world.append(world[self.parents[i]] * local[i])
        return world

    def frame_world_placement(self, q: SX, frame_id: int) -> Placement:
        frame = self.model.frames[frame_id]
        return self.joint_world_placements(q)[frame.parentJoint] * Placement.from_se3(frame.placement)

    def frame_placement(self, name: str) -> ca.Function:
        """Function q -> (R, p) of the named frame in the world."""
        placement = self.frame_world_placement(self.q, self.robot.frame_id(name))
        return ca.Function(f"placement_{name}", [self.q], [placement.R, placement.p], ["q"], ["R", "p"])

    def placement_in_joint(self, q: SX, joint_id: int, in_joint: pin.SE3) -> Placement:
        """World placement of a body-fixed frame given by its placement in a joint frame."""
        return self.joint_world_placements(q)[joint_id] * Placement.from_se3(in_joint)

    def world_jacobian_expr(self, q: SX, joint_id: int, point: SX) -> SX:
        """6 x nv: [velocity of `point`; angular velocity] of joint `joint_id`'s body per unit joint
        velocity, in world axes (Pinocchio's LOCAL_WORLD_ALIGNED Jacobian moved to the point)."""
        world = self.joint_world_placements(q)
        jacobian = SX(6, self.nv)
        j = joint_id
        while j > 0:
            subspace, placement = self.kinds[j - 1].subspace, world[j]
            omega = placement.R @ subspace[3:]
            velocity = placement.R @ subspace[:3] + ca.cross(omega, point - placement.p)
            jacobian[:, self.model.joints[j].idx_v] = ca.vertcat(velocity, omega)
            j = self.parents[j]
        return jacobian

    def point_jacobian_expr(self, q: SX, joint_id: int, point: SX) -> SX:
        """3 x nv: velocity of the world point `point` moving with joint `joint_id`'s body."""
        return self.world_jacobian_expr(q, joint_id, point)[:3, :]

    def frame_jacobian_expr(self, q: SX, frame_id: int) -> SX:
        """6 x nv Jacobian of a frame in its own axes (Pinocchio's LOCAL)."""
        placement = self.frame_world_placement(q, frame_id)
        jacobian = self.world_jacobian_expr(q, self.model.frames[frame_id].parentJoint, placement.p)
        return ca.vertcat(placement.R.T @ jacobian[:3, :], placement.R.T @ jacobian[3:, :])

    # -- dynamics -------------------------------------------------------------------------------
    def aba_expr(self, q: SX, v: SX, tau: SX) -> SX:
        """Articulated-body algorithm (Featherstone) with armature added to each joint's D_i."""
        n = self.model.njoints
        local = self.parent_from_joint(q)
        X = [None] + [local[i].inverse_action() for i in range(1, n)]
        vel = [SX(6, 1)] * n
        bias_acc = [SX(6, 1)] * n
        IA = list(self.inertias)
        pA = [SX(6, 1)] * n
        for i, kind in enumerate(self.kinds, start=1):
            S, lam, idx = kind.subspace, self.parents[i], self.model.joints[i].idx_v
            vJ = S * v[idx]
            vel[i] = X[i] @ vel[lam] + vJ
            bias_acc[i] = motion_cross(vel[i], vJ)
            pA[i] = force_cross(vel[i], self.inertias[i] @ vel[i])
        U, D, u = [None] * n, [None] * n, [None] * n
        for i in range(n - 1, 0, -1):
            S, lam, idx = self.kinds[i - 1].subspace, self.parents[i], self.model.joints[i].idx_v
            U[i] = IA[i] @ S
            D[i] = ca.dot(S, U[i]) + self.armature[idx]
            u[i] = tau[idx] - ca.dot(S, pA[i])
            if lam > 0:
                Ia = IA[i] - (U[i] @ U[i].T) / D[i]
                pa = pA[i] + Ia @ bias_acc[i] + U[i] * (u[i] / D[i])
                IA[lam] = IA[lam] + X[i].T @ Ia @ X[i]
                pA[lam] = pA[lam] + X[i].T @ pa
        acc = [self.base_acceleration] + [None] * (n - 1)
        qdd = [None] * self.nv
        for i, kind in enumerate(self.kinds, start=1):
            S, lam, idx = kind.subspace, self.parents[i], self.model.joints[i].idx_v
            a_prime = X[i] @ acc[lam] + bias_acc[i]
            qdd[idx] = (u[i] - ca.dot(U[i], a_prime)) / D[i]
            acc[i] = a_prime + S * qdd[idx]
        return ca.vertcat(*qdd)

    def rnea_derivatives_expr(self, q: SX, v: SX, a: SX) -> tuple[SX, SX, SX, SX]:
        """(tau, M, dtau/dq, dtau/dv) of RNEA in one world-frame forward / backward pass.

        The analytic derivatives of Carpentier & Mansard (RSS 2018), as pinocchio's
        computeRNEADerivatives: in world axes the joint columns J_j do not move with q_j's
        descendants, so d/dq_j of a body's velocity, acceleration and force are cross products
        with J_j, and each entry of the Jacobians is one dot product of a joint column with a
        composite (subtree) quantity. M is a by-product (composite inertias times J). About a
        third of the instructions of reverse-mode AD through RNEA plus CRBA.
        """
        n, nv = self.model.njoints, self.nv
        world = self.joint_world_placements(q)
        idx = [None] + [self.model.joints[i].idx_v for i in range(1, n)]
        subtree = [[j for j in range(i, n) if self._is_ancestor(i, j)] for i in range(n)]
        J, ov, oa = [None] * n, [SX(6, 1)] * n, [self.base_acceleration] + [None] * (n - 1)
        dVdq, dAdq, dAdv = [None] * n, [None] * n, [None] * n
        Y, dY, f = [SX(6, 6)] * n, [SX(6, 6)] * n, [SX(6, 1)] * n
        for i in range(1, n):
            lam, k = self.parents[i], idx[i]
            J[i] = world[i].action() @ self.kinds[i - 1].subspace
            ov[i] = ov[lam] + J[i] * v[k]
            dJ = motion_cross(ov[i], J[i])
            oa[i] = oa[lam] + J[i] * a[k] + dJ * v[k]  # with -gravity carried from the base
            dVdq[i] = motion_cross(ov[lam], J[i])
            dAdq[i] = motion_cross(oa[lam], J[i]) + motion_cross(ov[lam], dVdq[i])
            dAdv[i] = dJ + dVdq[i]
            Y[i] = _world_inertia(world[i], self.model.inertias[i])
            h = Y[i] @ ov[i]
            f[i] = Y[i] @ oa[i] + force_cross(ov[i], h)
            # d(Y v)/dq-type variation of the inertia moving with ov, plus the momentum cross term
            dY[i] = _force_cross_matrix(ov[i]) @ Y[i] - Y[i] @ _motion_cross_matrix(ov[i]) + _momentum_matrix(h)
        tau, M = [None] * nv, SX(nv, nv)
        dq, dv = SX(nv, nv), SX(nv, nv)
        dFda, dFdq, dFdv, dYtJ = [None] * n, [None] * n, [None] * n, [None] * n
        for i in range(n - 1, 0, -1):  # Y, dY, f are the subtree (composite) sums from here on
            lam, k = self.parents[i], idx[i]
            tau[k] = ca.dot(J[i], f[i]) + self.armature[k] * a[k]
            dFda[i] = Y[i] @ J[i]
            dFdq[i] = dY[i] @ dVdq[i] + Y[i] @ dAdq[i]
            dFdv[i] = dY[i] @ J[i] + Y[i] @ dAdv[i]
            dYtJ[i] = dY[i].T @ J[i]
            for j in subtree[i]:
                kj = idx[j]
                M[k, kj] = M[kj, k] = ca.dot(J[i], dFda[j]) + (self.armature[k] if j == i else 0)
                dq[k, kj] = ca.dot(J[i], dFdq[j])
                dv[k, kj] = ca.dot(J[i], dFdv[j])
                if j != i:
                    dq[kj, k] = ca.dot(dFda[j], dAdq[i]) + ca.dot(dYtJ[j], dVdq[i])
                    dv[kj, k] = ca.dot(dFda[j], dAdv[i]) + ca.dot(dYtJ[j], J[i])
            dFdq[i] = dFdq[i] + force_cross(J[i], f[i])  # seen by the ancestors' rows
            if lam > 0:
                Y[lam], dY[lam], f[lam] = Y[lam] + Y[i], dY[lam] + dY[i], f[lam] + f[i]
        return ca.vertcat(*tau), M, dq, dv

    def gravity_expr(self, q: SX) -> tuple[SX, SX]:
        """(g(q), dg/dq): the world-frame pass at v = a = 0, sharing its kinematics with the
        dynamics derivatives of the same node."""
        zero = SX.zeros(self.nv)
        tau, _, dtau_dq, _ = self.rnea_derivatives_expr(q, zero, zero)
        return tau, dtau_dq

    def _is_ancestor(self, i: int, j: int) -> bool:
        while j > i:
            j = self.parents[j]
        return j == i

    def aba_derivatives_expr(self, q: SX, v: SX, tau: SX) -> tuple[SX, SX, SX, SX]:
        """(a, da/dq, da/dv, da/dtau) of the forward dynamics, with da/d(q, v) = -M^-1 dRNEA/d(q, v).

        One world-frame pass (rnea_derivatives_expr) gives M, the bias h = RNEA(q, v, 0) (the
        pass at a = 0) and the RNEA Jacobians at a = M^-1 (tau - h), the ABA accelerations (to
        rounding, checked against pinocchio.aba); M^-1 comes from its symbolic Cholesky factor.
        40 % fewer instructions than CRBA plus reverse-mode AD through RNEA.
        """
        rnea, M, drnea_dq, drnea_dv = self.rnea_derivatives_expr(q, v, self.a)
        minv = spd_inverse(M)
        a = minv @ (tau - ca.substitute(rnea, self.a, SX.zeros(self.nv)))
        drnea = ca.substitute(ca.horzcat(drnea_dq, drnea_dv), self.a, a)
        return a, -minv @ drnea[:, : self.nq], -minv @ drnea[:, self.nq :], minv

    # -- Functions (built on first use) ------------------------------------------------------------
    @cached_property
    def rnea(self) -> ca.Function:
        tau = self.rnea_derivatives_expr(self.q, self.v, self.a)[0]
        return ca.Function("rnea", [self.q, self.v, self.a], [tau], ["q", "v", "a"], ["tau"])

    @cached_property
    def gravity(self) -> ca.Function:
        return ca.Function("gravity", [self.q], [self.gravity_expr(self.q)[0]], ["q"], ["g"])

    @cached_property
    def crba(self) -> ca.Function:
        """Joint-space inertia M(q) with armature (the composite inertias of the world-frame pass)."""
        zero = SX.zeros(self.nv)
        return ca.Function("crba", [self.q], [self.rnea_derivatives_expr(self.q, zero, zero)[1]], ["q"], ["M"])

    @cached_property
    def aba(self) -> ca.Function:
        return ca.Function("aba", [self.q, self.v, self.tau], [self.aba_expr(self.q, self.v, self.tau)], ["q", "v", "tau"], ["a"])

    @cached_property
    def aba_derivatives(self) -> ca.Function:
        a, da_dq, da_dv, da_dtau = self.aba_derivatives_expr(self.q, self.v, self.tau)
        return ca.Function(
            "aba_derivatives",
            [self.q, self.v, self.tau],
            [a, da_dq, da_dv, da_dtau],
            ["q", "v", "tau"],
            ["a", "da_dq", "da_dv", "da_dtau"],
        )

    def euler_step_expr(self, x: SX, u: SX, dt: float) -> SX:
        """Semi-implicit Euler: v' = v + dt a(q, v, u); q' = q + dt v'."""
        q, v = x[: self.nq], x[self.nq :]
        v_next = v + dt * self.aba_expr(q, v, u)
        return ca.vertcat(q + dt * v_next, v_next)

    def euler_step(self, dt: float) -> ca.Function:
        x = SX.sym("x", self.nq + self.nv)
        return ca.Function("euler_step", [x, self.tau], [self.euler_step_expr(x, self.tau, dt)], ["x", "u"], ["x_next"])

    def euler_step_jacobians_expr(self, x: SX, u: SX, dt: float) -> tuple[SX, SX, SX]:
        """(x', dx'/dx, dx'/du) built from the M^-1 form of the ABA derivatives."""
        nq = self.nq
        q, v = x[:nq], x[nq:]
        a, da_dq, da_dv, da_du = self.aba_derivatives_expr(q, v, u)
        v_next = v + dt * a
        eye = SX.eye(nq)
        dvn_dx = ca.horzcat(dt * da_dq, eye + dt * da_dv)
        dvn_du = dt * da_du
        dqn_dx = ca.horzcat(eye, SX(nq, nq)) + dt * dvn_dx
        return ca.vertcat(q + dt * v_next, v_next), ca.vertcat(dqn_dx, dvn_dx), ca.vertcat(dt * dvn_du, dvn_du)

    # -- validated numeric helpers ---------------------------------------------------------------
    def check_state(self, q, v=None) -> None:
        _check_vector("q", q, self.nq)
        if v is not None:
            _check_vector("v", v, self.nv)
