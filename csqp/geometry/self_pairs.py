"""Self-collision pairs: the arm's own capsules against each other, d(q) and its Jacobian.

Candidates are all capsule pairs except those that cannot or need not be checked: two capsules
on one joint (rigidly attached, constant distance), capsules on adjacent joints (parent and child
touch at the joint by design), link pairs the SRDF's `disable_collisions` lists, the scenario's
`self_collision.exclude`, and pairs closer than the self margin in a configuration the task
starts from or must reach (the start and the goals' IK solutions): there the capsule model
overlaps by construction (a short link between two fitted capsules) and a constraint could only
make the task infeasible. The rest are ranked by their smallest distance over those
configurations (closest first), and a scenario constrains the first `self_collision.pairs`.
The neutral configuration is not used: several arms' neutral pose is itself in self-contact
(the Panda's hand folds onto link 5 at q = 0). Both bodies move, so the Jacobian is the paper's
eq. 5 in full: dd/dq = n^T (J_B(p_B) - J_A(p_A)) at the two cores' closest points.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import coal
import numpy as np
import pinocchio as pin

from csqp.geometry.closed_form import core_points, distance_and_normal
from csqp.geometry.pairs import capsule_pose_expr, casadi_name
from csqp.robot import Robot, capsule_placements
from csqp.robot_source import disabled_link_pairs
from csqp.scenario import Scenario
from csqp.shapes import Capsule


@dataclass(frozen=True)
class SelfPair:
    """Two robot capsules (indices into robot.capsules) kept apart."""

    index: int
    capsule_a: int
    capsule_b: int
    name: str
    shape_a: Capsule
    shape_b: Capsule


def _adjacent(robot: Robot, joint_a: int, joint_b: int) -> bool:
    parents = robot.model.parents
    return joint_a == joint_b or parents[joint_a] == joint_b or parents[joint_b] == joint_a


def candidates(robot: Robot, scenario: Scenario) -> list[tuple[int, int, float]]:
    """(capsule a, capsule b, smallest distance over the task's configurations), closest first."""
    disabled = disabled_link_pairs(scenario.robot.srdf) | {frozenset(pair) for pair in scenario.self_collision.exclude}
    capsules = robot.capsules
    pairs = [
        (a, b)
        for a in range(len(capsules))
        for b in range(a + 1, len(capsules))
        if not _adjacent(robot, capsules[a].joint_id, capsules[b].joint_id)
        and frozenset((capsules[a].spec.frame, capsules[b].spec.frame)) not in disabled
        and capsules[a].joint_id > 0 and capsules[b].joint_id > 0
    ]
    configurations = [scenario.q0] + [g.q_ik for g in scenario.goals if g.q_ik is not None]
    shapes = [c.spec.shape.to_coal() for c in capsules]
    data, request = robot.model.createData(), coal.DistanceRequest()
    closest = {pair: np.inf for pair in pairs}
    for q in configurations:
        pin.forwardKinematics(robot.model, data, q)
        placements = [coal.Transform3s(M.rotation, M.translation) for M in capsule_placements(robot, data)]
        for a, b in pairs:
            d = coal.distance(shapes[a], placements[a], shapes[b], placements[b], request, coal.DistanceResult())
            closest[(a, b)] = min(closest[(a, b)], d)
    kept = [(a, b, closest[(a, b)]) for a, b in pairs if closest[(a, b)] >= scenario.self_collision.eps]
    return sorted(kept, key=lambda item: (item[2], item[0], item[1]))


def self_pairs(robot: Robot, scenario: Scenario, count: int | None = None) -> list[SelfPair]:
    """The first `count` (default: the scenario's) self-collision pairs."""
    count = scenario.self_collision.pairs if count is None else count
    ranked = candidates(robot, scenario) if count else []
    if count > len(ranked):
        raise ValueError(f"{count} self-collision pairs requested; the robot has {len(ranked)} candidates")
    capsules = robot.capsules
    return [
        SelfPair(k, a, b, casadi_name(f"self_{capsules[a].name}_{capsules[b].name}"), capsules[a].spec.shape, capsules[b].spec.shape)
        for k, (a, b, _) in enumerate(ranked[:count])
    ]


def _witness(symbolic, q, pair: SelfPair):
    """(d, core point of A, core point of B, unit normal A -> B) of one self pair at q."""
    pose_a, pose_b = capsule_pose_expr(symbolic, q, pair.capsule_a), capsule_pose_expr(symbolic, q, pair.capsule_b)
    point_a, point_b = core_points(pair.shape_a, *pose_a, pair.shape_b, *pose_b)
    d, normal = distance_and_normal(pair.shape_a, point_a, pair.shape_b, point_b)
    return d, point_a, point_b, normal


def self_distance_functions(symbolic, pairs: list[SelfPair]) -> tuple[ca.Function, ca.Function]:
    """SX Functions q -> d and q -> (d, dd/dq) of the self pairs."""
    q = ca.SX.sym("q", symbolic.nq)
    distances, rows = [], []
    for pair in pairs:
        d, point_a, point_b, normal = _witness(symbolic, q, pair)
        joint_a = symbolic.robot.capsules[pair.capsule_a].joint_id
        joint_b = symbolic.robot.capsules[pair.capsule_b].joint_id
        distances.append(d)
        rows.append(normal.T @ (symbolic.point_jacobian_expr(q, joint_b, point_b) - symbolic.point_jacobian_expr(q, joint_a, point_a)))
    d_all = ca.vertcat(*distances) if pairs else ca.SX(0, 1)
    J_all = ca.vertcat(*rows) if pairs else ca.SX(0, symbolic.nq)
    return (
        ca.Function("self_distances", [q], [d_all], ["q"], ["d"]),
        ca.Function("self_distance_jacobians", [q], [d_all, J_all], ["q"], ["d", "dd_dq"]),
    )


def self_normal_function(symbolic, pairs: list[SelfPair]) -> ca.Function:
    """SX Function q -> (n_1, dn_1/dq, n_2, dn_2/dq, ...): each pair's unit normal from A to B."""
    q = ca.SX.sym("q", symbolic.nq)
    outputs = []
    for pair in pairs:
        normal = _witness(symbolic, q, pair)[3]
        outputs += [normal, ca.jacobian(normal, q)]
    return ca.Function("self_normals", [q], outputs)
