"""The per-node CasADi Functions the C runtime calls, built from the OCP's node Functions.

The runtime needs, per node kind, the stage-wise QP blocks (Gauss-Newton: Q = Jx'Jx, S = Ju'Jx,
R = Ju'Ju, q = Jx'r, r = Ju'r) and, for the line search, the same merit terms without
derivatives. Forming J'J here lets CasADi exploit the Jacobians' sparsity in the generated code
instead of multiplying dense blocks in C. Every output is dense and column-major, the layout of
codegen/runtime/ocp_qp.h.

When every collision pair has a closed form, each node function is one SX graph (pure C). Pairs
that need coal (box, ellipsoid, convex mesh, ...) cannot live in an SX graph: their distance is a
call of the C++ external `csqp_coal_distance` (codegen/coal_external) on the two 12-number poses,
and, in a QP function, value and gradient are one call of `csqp_coal_distance_gradient`. Those
node functions are MX compositions of SX parts (dynamics, cost residuals and their Gauss-Newton
blocks; capsule poses and their Jacobians in q; the closed-form pairs) with the external calls;
the chain rule dd/dq = dd/dpose_capsule dpose_capsule/dq is spelled out (the obstacle pose is a
parameter), so each coal pair costs one distance query per node function.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from csqp.geometry.pairs import POSE_SIZE, capsule_pose_expr, obstacle_pose_expr
from csqp.ocp import OCP

if TYPE_CHECKING:  # the external's module imports coal; generation of closed-form scenes never needs it
    from codegen.coal_external import CoalExternals


def _dense(expression: ca.SX) -> ca.SX:
    return ca.densify(expression)


# Common-subexpression elimination: about 20 % fewer instructions in the hot node function.
_OPTIONS = {"cse": True}


def node_functions(ocp: OCP, name: str, coal_external: CoalExternals | None = None) -> list[ca.Function]:
    """[run_qp, term_qp, run_merit, term_merit, gravity, ee], each named `<name>_<kind>`.

    run_qp   (x, u, p) -> f, A, B, Q, S, R, q, r, g, C, cost   (from ocp.running_node)
    term_qp  (x, p)    -> Q, q, g, C, cost                    (from ocp.terminal_node)
    run_merit (x, u, p) -> f, cost, g                          (no derivatives: line search)
    term_merit (x, p)   -> cost, g
    gravity  (q)       -> u = g(q)                             (quasi-static initial guess)
    ee       (q)       -> end-effector position                (diagnostics)
    cost = 0.5 |r|^2; g = d(q) - eps for the collision pairs.
    coal_external: the coal external's entry points the coal pairs call (default: the signature
    stub, enough for code generation; pass CoalExternals.load(built library) to evaluate the
    Functions in Python).
    """
    if not ocp.symbolic_distances:
        return _coal_node_functions(ocp, name, coal_external)
    x = ca.SX.sym("x", ocp.nx)
    u = ca.SX.sym("u", ocp.nu)
    p = ca.SX.sym("p", ocp.layout.size)

    f, A, B, r, Jx, Ju, g, Gx = ocp.running_node(x, u, p)
    run_qp = ca.Function(
        f"{name}_run_qp",
        [x, u, p],
        [_dense(e) for e in (f, A, B, Jx.T @ Jx, Ju.T @ Jx, Ju.T @ Ju, Jx.T @ r, Ju.T @ r, g, Gx, 0.5 * ca.sumsqr(r))],
        ["x", "u", "p"],
        ["f", "A", "B", "Q", "S", "R", "q", "r", "g", "C", "cost"],
        _OPTIONS,
    )
    r_T, Jx_T, g_T, Gx_T = ocp.terminal_node(x, p)
    term_qp = ca.Function(
        f"{name}_term_qp",
        [x, p],
        [_dense(e) for e in (Jx_T.T @ Jx_T, Jx_T.T @ r_T, g_T, Gx_T, 0.5 * ca.sumsqr(r_T))],
        ["x", "p"],
        ["Q", "q", "g", "C", "cost"],
        _OPTIONS,
    )

    r_run, r_term = ocp.cost_residuals
    distance = ocp.constraint_values(x, p) if ocp.ng else ca.SX(0, 1)
    run_merit = ca.Function(
        f"{name}_run_merit",
        [x, u, p],
        [_dense(e) for e in (ocp.step(x, u), 0.5 * ca.sumsqr(r_run(x, u, p)), distance)],
        ["x", "u", "p"],
        ["f", "cost", "g"],
        _OPTIONS,
    )
    term_merit = ca.Function(
        f"{name}_term_merit", [x, p], [_dense(0.5 * ca.sumsqr(r_term(x, p))), _dense(distance)], ["x", "p"], ["cost", "g"], _OPTIONS
    )
    q = ca.SX.sym("q", ocp.nq)
    gravity = ca.Function(f"{name}_gravity", [q], [_dense(ocp.gravity(q))], ["q"], ["u"], _OPTIONS)
    ee = ocp.symbolic.frame_world_placement(q, ocp.robot.ee_frame_id).p
    ee_position = ca.Function(f"{name}_ee", [q], [_dense(ee)], ["q"], ["position"], _OPTIONS)
    return [run_qp, term_qp, run_merit, term_merit, gravity, ee_position]


# -- pairs through the coal external ----------------------------------------------------------------


def _geometry(ocp: OCP, name: str) -> tuple[ca.Function, ca.Function]:
    """SX Functions (q, obstacle poses) -> the closed-form pairs' d and capsule poses, with and without q-Jacobians.

    value:    (q, po) -> d_closed (Kc), poses (12 per capsule of a coal pair)
    jacobian: (q, po) -> d_closed, D_closed (Kc x nq), poses, P (12 per capsule x nq)
    """
    from csqp.geometry.closed_form import closed_form_distance

    q = ca.SX.sym("q", ocp.nq)
    po = ca.SX.sym("po", POSE_SIZE * ocp.layout.n_obstacles)
    closed = [
        closed_form_distance(pair.shape_a, *capsule_pose_expr(ocp.symbolic, q, pair.capsule), pair.shape_b, *obstacle_pose_expr(po, pair.obstacle))
        for pair in ocp.pairs
        if pair.backend == "closed_form"
    ]
    poses = []
    for capsule in sorted({pair.capsule for pair in ocp.coal_pairs}):
        position, rotation = capsule_pose_expr(ocp.symbolic, q, capsule)
        poses.append(ca.vertcat(position, ca.vec(rotation)))
    d, pose = ca.vertcat(*closed) if closed else ca.SX(0, 1), ca.vertcat(*poses)
    value = ca.Function(f"{name}_geometry", [q, po], [_dense(d), _dense(pose)], ["q", "po"], ["d", "poses"], _OPTIONS)
    jacobian = ca.Function(
        f"{name}_geometry_jac",
        [q, po],
        [_dense(e) for e in (d, ca.jacobian(d, q), pose, ca.jacobian(pose, q))],
        ["q", "po"],
        ["d", "D", "poses", "P"],
        _OPTIONS,
    )
    return value, jacobian


def _distances(ocp: OCP, geometry: ca.Function, external: CoalExternals, q: ca.MX, po: ca.MX, with_jacobian: bool):
    """d (K) of all pairs in pair order and, with_jacobian, dd/dq (K x nq), as MX of (q, po)."""
    outputs = geometry(q, po)
    d_closed, D_closed = outputs[0], outputs[1] if with_jacobian else None
    poses, P = outputs[-2:] if with_jacobian else (outputs[1], None)
    slot = {capsule: k for k, capsule in enumerate(sorted({pair.capsule for pair in ocp.coal_pairs}))}
    d, D, n_closed, n_coal = [], [], 0, 0
    for pair in ocp.pairs:
        if pair.backend == "closed_form":
            d.append(d_closed[n_closed])
            if with_jacobian:
                D.append(D_closed[n_closed, :])
            n_closed += 1
            continue
        rows = slice(POSE_SIZE * slot[pair.capsule], POSE_SIZE * (slot[pair.capsule] + 1))
        pose_a, pose_b = poses[rows], po[POSE_SIZE * pair.obstacle : POSE_SIZE * (pair.obstacle + 1)]
        if with_jacobian:
            value, dd_dpose_a = external.gradient(n_coal, pose_a, pose_b)  # one coal query; 1 x 12
            d.append(value)
            D.append(ca.mtimes(dd_dpose_a, P[rows, :]))
        else:
            d.append(external.distance(n_coal, pose_a, pose_b))
        n_coal += 1
    return ca.vertcat(*d), ca.vertcat(*D) if with_jacobian else None


def _coal_node_functions(ocp: OCP, name: str, external: CoalExternals | None) -> list[ca.Function]:
    """node_functions for OCPs with coal pairs: MX compositions of SX parts and the coal external."""
    from codegen.coal_external import signature_external

    external = external or signature_external()
    x, u, p = ca.SX.sym("x", ocp.nx), ca.SX.sym("u", ocp.nu), ca.SX.sym("p", ocp.layout.size)
    run_jacobians, term_jacobians = ocp.residual_jacobians
    (f, A), B = ocp.dynamics_jacobians(x, u)
    r, Jx, Ju = run_jacobians(x, u, p)
    run_base = ca.Function(
        f"{name}_run_base",
        [x, u, p],
        [_dense(e) for e in (f, A, B, Jx.T @ Jx, Ju.T @ Jx, Ju.T @ Ju, Jx.T @ r, Ju.T @ r, 0.5 * ca.sumsqr(r))],
        _OPTIONS,
    )
    r_T, Jx_T = term_jacobians(x, p)
    term_base = ca.Function(f"{name}_term_base", [x, p], [_dense(e) for e in (Jx_T.T @ Jx_T, Jx_T.T @ r_T, 0.5 * ca.sumsqr(r_T))], _OPTIONS)
    run_merit_base = ca.Function(f"{name}_run_merit_base", [x, u, p], [_dense(ocp.step(x, u)), _dense(0.5 * ca.sumsqr(r))], _OPTIONS)
    term_merit_base = ca.Function(f"{name}_term_merit_base", [x, p], [_dense(0.5 * ca.sumsqr(r_T))], _OPTIONS)
    geometry, geometry_jac = _geometry(ocp, name)

    X, U, P = ca.MX.sym("x", ocp.nx), ca.MX.sym("u", ocp.nu), ca.MX.sym("p", ocp.layout.size)

    def source(q, po, with_jacobian: bool):
        return _distances(ocp, geometry_jac if with_jacobian else geometry, external, q, po, with_jacobian)

    def constraint_terms(with_jacobian: bool, scale: float):
        """(g, C) of the hard form, or (penalty cost, Q and q increments) of the penalty form."""
        if with_jacobian:
            g, C = ocp.constraint.value_and_jacobian(X, P, source)
        else:
            g, C = ocp.constraint.value(X, P, source), None
        if ocp.hard:
            return g, C, None
        # sqrt(W scale) min(g, 0), as OCP._penalty_residual; its x-Jacobian is C on the active rows.
        weight = float(np.sqrt(ocp.options.penalty_weight * scale))
        residual = weight * ca.fmin(g, 0)
        J = ca.repmat(ca.if_else(g < 0, weight, 0), 1, ocp.nx) * C if with_jacobian else None
        return residual, J, 0.5 * ca.sumsqr(residual)

    def empty():
        return ca.MX(0, 1), ca.MX(0, ocp.nx)

    f_, A_, B_, Q, S, R, qv, rv, cost = run_base(X, U, P)
    g, C, penalty = constraint_terms(True, ocp.dt)
    if not ocp.hard:
        Q, qv, cost = Q + C.T @ C, qv + C.T @ g, cost + penalty
        g, C = empty()
    run_qp = ca.Function(
        f"{name}_run_qp",
        [X, U, P],
        [_dense(e) for e in (f_, A_, B_, Q, S, R, qv, rv, g, C, cost)],
        ["x", "u", "p"],
        ["f", "A", "B", "Q", "S", "R", "q", "r", "g", "C", "cost"],
    )
    Q, qv, cost = term_base(X, P)
    g, C, penalty = constraint_terms(True, 1.0)
    if not ocp.hard:
        Q, qv, cost = Q + C.T @ C, qv + C.T @ g, cost + penalty
        g, C = empty()
    term_qp = ca.Function(f"{name}_term_qp", [X, P], [_dense(e) for e in (Q, qv, g, C, cost)], ["x", "p"], ["Q", "q", "g", "C", "cost"])
    f_, cost = run_merit_base(X, U, P)
    g, _, penalty = constraint_terms(False, ocp.dt)
    if not ocp.hard:
        cost, g = cost + penalty, ca.MX(0, 1)
    run_merit = ca.Function(f"{name}_run_merit", [X, U, P], [_dense(e) for e in (f_, cost, g)], ["x", "u", "p"], ["f", "cost", "g"])
    cost = term_merit_base(X, P)
    g, _, penalty = constraint_terms(False, 1.0)
    if not ocp.hard:
        cost, g = cost + penalty, ca.MX(0, 1)
    term_merit = ca.Function(f"{name}_term_merit", [X, P], [_dense(cost), _dense(g)], ["x", "p"], ["cost", "g"])

    qs = ca.SX.sym("q", ocp.nq)
    gravity = ca.Function(f"{name}_gravity", [qs], [_dense(ocp.gravity(qs))], ["q"], ["u"], _OPTIONS)
    ee = ocp.symbolic.frame_world_placement(qs, ocp.robot.ee_frame_id).p
    ee_position = ca.Function(f"{name}_ee", [qs], [_dense(ee)], ["q"], ["position"], _OPTIONS)
    return [run_qp, term_qp, run_merit, term_merit, gravity, ee_position]
