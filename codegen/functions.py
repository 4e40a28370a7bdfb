"""The per-node CasADi Functions the C runtime calls, built from the OCP's node Functions.

The runtime needs, per node kind, the stage-wise QP blocks (Gauss-Newton: Q = Jx'Jx, S = Ju'Jx,
R = Ju'Ju, q = Jx'r, r = Ju'r) and, for the line search, the same merit terms without
derivatives. Forming J'J here lets CasADi exploit the Jacobians' sparsity in the generated code
instead of multiplying dense blocks in C. Every output is dense and column-major, the layout of
codegen/runtime/ocp_qp.h.
"""

from __future__ import annotations

import casadi as ca

from csqp.ocp import OCP


def _dense(expression: ca.SX) -> ca.SX:
    return ca.densify(expression)


# Common-subexpression elimination: about 20 % fewer instructions in the hot node function.
_OPTIONS = {"cse": True}


def node_functions(ocp: OCP, name: str) -> list[ca.Function]:
    """[run_qp, term_qp, run_merit, term_merit, gravity, ee], each named `<name>_<kind>`.

    run_qp   (x, u, p) -> f, A, B, Q, S, R, q, r, g, C, cost   (from ocp.running_node)
    term_qp  (x, p)    -> Q, q, g, C, cost                    (from ocp.terminal_node)
    run_merit (x, u, p) -> f, cost, g                          (no derivatives: line search)
    term_merit (x, p)   -> cost, g
    gravity  (q)       -> u = g(q)                             (quasi-static initial guess)
    ee       (q)       -> end-effector position                (diagnostics)
    cost = 0.5 |r|^2; g = d(q) - eps for the collision pairs.
    """
    if not ocp.symbolic_distances:
        coal = [f"{pair.name} ({pair.backend})" for pair in ocp.pairs if pair.backend != "closed_form"]
        raise NotImplementedError(
            f"code generation supports closed-form pairs only; these pairs need coal: {', '.join(coal)}"
            " (hooking codegen/coal_external into the generated solver is not done yet)"
        )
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
    distance = ocp.distances(x[: ocp.nq], p[ocp.layout.obstacles]) - p[ocp.layout.eps] if ocp.ng else ca.SX(0, 1)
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
