"""Collision pairs of a scenario composed with the symbolic kinematics: d(q, p) and its Jacobian.

p holds, for each obstacle in scenario order, its world position (3) followed by its rotation
matrix in column-major order (9), so a moving obstacle is a parameter change, not a rebuild.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import casadi as ca

from csqp.motion import POSE_SIZE  # re-exported: the pose layout has one definition
from csqp.robot import Robot
from csqp.scenario import Scenario
from csqp.shapes import Shape
from csqp.symbolic import SymbolicRobot

BACKENDS = ("auto", "closed_form", "coal")


@dataclass(frozen=True)
class Pair:
    """One (robot capsule, obstacle) pair and the distance back-end that serves it."""

    index: int
    capsule: int
    obstacle: int
    name: str
    shape_a: Shape
    shape_b: Shape
    backend: str


def casadi_name(text: str) -> str:
    """A CasADi-valid Function name: a letter first, then letters, digits and single underscores."""
    name = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9]", "_", text)).strip("_")
    return name if name[:1].isalpha() else f"f_{name}"


def collision_pairs(robot: Robot, scenario: Scenario, K: int | None = None, backend: str = "auto") -> list[Pair]:
    """The first K pairs with their back-end: closed form where it exists (for 'auto'), else coal."""
    from csqp.geometry.closed_form import supports

    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r} is not one of {BACKENDS}")
    pairs = []
    for index, (c, o) in enumerate(scenario.collision_pairs(K)):
        shape_a, shape_b = robot.capsules[c].spec.shape, scenario.obstacles[o].shape
        name = casadi_name(f"{robot.capsules[c].name}_{scenario.obstacles[o].name}")
        closed = supports(shape_a, shape_b)
        if backend == "closed_form" and not closed:
            raise ValueError(f"pair {name}: no closed form for {type(shape_b).__name__}; use backend 'coal' or 'auto'")
        chosen = "closed_form" if closed and backend != "coal" else "coal"
        pairs.append(Pair(index, c, o, name, shape_a, shape_b, chosen))
    return pairs


def capsule_pose_expr(symbolic: SymbolicRobot, q, capsule_index: int) -> tuple[ca.SX, ca.SX]:
    capsule = symbolic.robot.capsules[capsule_index]
    placement = symbolic.placement_in_joint(q, capsule.joint_id, capsule.placement_in_joint)
    return placement.p, placement.R


def obstacle_pose_expr(p, obstacle_index: int):
    offset = POSE_SIZE * obstacle_index
    return p[offset : offset + 3], ca.reshape(p[offset + 3 : offset + POSE_SIZE], 3, 3)


def pair_distances_from_pairs(symbolic: SymbolicRobot, pairs: list[Pair], n_obstacles: int, name: str = "pair_distances") -> ca.Function:
    """Function (q, p) -> d for the given pairs; SX when all are closed form, MX around coal otherwise."""
    from csqp.geometry.closed_form import closed_form_distance

    nq = symbolic.nq
    if all(pair.backend == "closed_form" for pair in pairs):
        q, p = ca.SX.sym("q", nq), ca.SX.sym("p", POSE_SIZE * n_obstacles)
        d = [
            closed_form_distance(pair.shape_a, *capsule_pose_expr(symbolic, q, pair.capsule), pair.shape_b, *obstacle_pose_expr(p, pair.obstacle))
            for pair in pairs
        ]
        return ca.Function(name, [q, p], [ca.vertcat(*d)], ["q", "p"], ["d"])

    from csqp.geometry.coal_callback import coal_distance_function

    q_sx = ca.SX.sym("q", nq)
    capsule_indices = sorted({pair.capsule for pair in pairs})
    poses = []
    for c in capsule_indices:
        position, rotation = capsule_pose_expr(symbolic, q_sx, c)
        poses.append(ca.vertcat(position, ca.vec(rotation)))
    capsule_poses = ca.Function("capsule_poses", [q_sx], poses)
    q, p = ca.MX.sym("q", nq), ca.MX.sym("p", POSE_SIZE * n_obstacles)
    pose_of = dict(zip(capsule_indices, capsule_poses(q) if len(poses) > 1 else [capsule_poses(q)]))
    d, keep_alive = [], []
    for pair in pairs:
        offset = POSE_SIZE * pair.obstacle
        obstacle_pose = p[offset : offset + POSE_SIZE]
        if pair.backend == "coal":
            callback = coal_distance_function(pair.shape_a, pair.shape_b, pair.name)
            keep_alive.append(callback)
            d.append(callback(pose_of[pair.capsule], obstacle_pose))
        else:
            a, b = ca.SX.sym("a", POSE_SIZE), ca.SX.sym("b", POSE_SIZE)
            expr = closed_form_distance(pair.shape_a, a[:3], ca.reshape(a[3:], 3, 3), pair.shape_b, b[:3], ca.reshape(b[3:], 3, 3))
            d.append(ca.Function(f"closed_{pair.name}", [a, b], [expr])(pose_of[pair.capsule], obstacle_pose))
    function = ca.Function(name, [q, p], [ca.vertcat(*d)], ["q", "p"], ["d"])
    function.callbacks = keep_alive  # the Function does not own Python callbacks: keep them alive with it
    return function


def has_distance_bound(pair: Pair) -> bool:
    """Whether the pair's closed form is an iterative one (box, cylinder, ellipsoid obstacle), for
    which the distance to the obstacle's bounding sphere is a much cheaper lower bound."""
    from csqp.geometry.convex_obstacles import obstacle_supported

    return pair.backend == "closed_form" and obstacle_supported(pair.shape_b)


def pair_distance_bounds_from_pairs(symbolic: SymbolicRobot, pairs: list[Pair], n_obstacles: int, name: str = "pair_distance_bounds") -> ca.Function:
    """SX Function (q, p) -> per pair a lower bound of d wherever it is positive: the distance to
    the sphere about the obstacle's centre that contains it (`has_distance_bound` pairs; the
    distance itself for the others, closed-form pairs only). The obstacle lies inside that
    sphere, so a capsule apart from the sphere is at least as far from the obstacle."""
    from csqp.geometry.closed_form import closed_form_distance
    from csqp.shapes import Sphere

    q, p = ca.SX.sym("q", symbolic.nq), ca.SX.sym("p", POSE_SIZE * n_obstacles)
    bounds = []
    for pair in pairs:
        shape_b = Sphere(pair.shape_b.bounding_radius) if has_distance_bound(pair) else pair.shape_b
        bounds.append(closed_form_distance(pair.shape_a, *capsule_pose_expr(symbolic, q, pair.capsule), shape_b, *obstacle_pose_expr(p, pair.obstacle)))
    return ca.Function(name, [q, p], [ca.vertcat(*bounds) if bounds else ca.SX(0, 1)], ["q", "p"], ["d"])


def pair_distance_jacobians_from_pairs(
    symbolic: SymbolicRobot, pairs: list[Pair], n_obstacles: int, name: str = "pair_distance_jacobians"
) -> ca.Function:
    """SX Function (q, p) -> (d, dd/dq) for closed-form pairs, the Jacobian in the paper's analytic
    form dd/dq = n^T (J_wB - J_wA) (eq. 5): the obstacle's point is fixed (J_wB = 0) and the capsule's
    moves with its body. The core closest points stand in for the witness points (they differ along
    n, which n^T (omega x .) does not see), and the clamped segment parameters drop out because the
    points minimise the distance. About a third of the instructions of differentiating the closed
    form, the same values to rounding (tests/test_pairs.py)."""
    from csqp.geometry.closed_form import witness

    if any(pair.backend != "closed_form" for pair in pairs):
        raise ValueError("analytic distance Jacobians are built for closed-form pairs only")
    q, p = ca.SX.sym("q", symbolic.nq), ca.SX.sym("p", POSE_SIZE * n_obstacles)
    distances, rows = [], []
    for pair in pairs:
        position, rotation = capsule_pose_expr(symbolic, q, pair.capsule)
        d, point_a, normal = witness(pair.shape_a, position, rotation, pair.shape_b, *obstacle_pose_expr(p, pair.obstacle))
        joint = symbolic.robot.capsules[pair.capsule].joint_id
        distances.append(d)
        rows.append(-normal.T @ symbolic.point_jacobian_expr(q, joint, point_a))
    K = len(pairs)
    d_all = ca.vertcat(*distances) if K else ca.SX(0, 1)
    J_all = ca.vertcat(*rows) if K else ca.SX(0, symbolic.nq)
    return ca.Function(name, [q, p], [d_all, J_all], ["q", "p"], ["d", "dd_dq"])


def pair_distances(robot: Robot, scenario: Scenario, K: int | None = None, backend: str = "closed_form") -> ca.Function:
    """CasADi Function (q, p) -> the K signed distances of the scenario's first K pairs, in pair order."""
    symbolic = SymbolicRobot(robot)
    return pair_distances_from_pairs(symbolic, collision_pairs(robot, scenario, K, backend), len(scenario.obstacles))
