"""Robot sphere/capsule against box, cylinder and ellipsoid obstacles without coal: values and
normals against coal, convergence against many more iterations, penetration's sign and bound,
and dd/dq on the Panda against central differences and the paper's witness formula."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

import csqp.geometry.convex_obstacles as convex
from csqp.geometry.coal_callback import distance_request
from csqp.geometry.closed_form import witness
from csqp.geometry.pairs import collision_pairs, pair_distance_jacobians_from_pairs, pair_distances_from_pairs
from csqp.motion import pose_vector
from csqp.robot import load_robot
from csqp.scenario import load, resolve
from csqp.shapes import Box, Capsule, Cylinder, Ellipsoid, Sphere, rpy_to_matrix
from csqp.symbolic import SymbolicRobot
from test_closed_form import _coal as closed_form_coal
from test_closed_form import _rotations, _rows
from test_constraints import _coal_distance, _random_state
from test_constraints import _rows as _swept_rows
from conftest import random_configurations

ROBOT_SHAPES = {"capsule": Capsule(0.05, 0.3), "sphere": Sphere(0.06)}
OBSTACLES = {
    "box": Box((0.3, 0.1, 0.2)),
    "slab": Box((1.0, 0.02, 0.5)),
    "cylinder": Cylinder(0.1, 0.4),
    "ellipsoid": Ellipsoid((0.15, 0.1, 0.075)),
    "flat_ellipsoid": Ellipsoid((0.02, 0.3, 0.3)),
    "long_ellipsoid": Ellipsoid((0.25, 0.1, 1.0)),
}
SAMPLES = 3000


def _coal(shape_a, shape_b, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """coal's distances and normals with the solver's tight GJK request."""
    return closed_form_coal(shape_a, shape_b, rows, distance_request())


def _witness_function(shape_a, shape_b) -> ca.Function:
    x = ca.SX.sym("x", 24)
    d, point_a, normal = witness(shape_a, x[0:3], ca.reshape(x[3:12], 3, 3), shape_b, x[12:15], ca.reshape(x[15:24], 3, 3))
    return ca.Function("witness", [x], [d, point_a, normal])


def _evaluate(function: ca.Function, rows: np.ndarray) -> list[np.ndarray]:
    return [np.array(o) for o in function.map(rows.shape[0])(rows.T)]


def _random_rows(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return _rows(rng.uniform(-0.5, 0.5, (SAMPLES, 3)), _rotations(rng, SAMPLES), np.zeros((SAMPLES, 3)), _rotations(rng, SAMPLES))


@pytest.fixture
def converged(monkeypatch):
    """The same forms with five times the iterations: the fixed counts must already be converged."""

    def build(shape_a, shape_b):
        with monkeypatch.context() as patch:
            patch.setattr(convex, "SEGMENT_STEPS", {kind: (5 * n, every) for kind, (n, every) in convex.SEGMENT_STEPS.items()})
            patch.setattr(convex, "ELLIPSOID_STEPS", 5 * convex.ELLIPSOID_STEPS)
            patch.setattr(convex, "ELLIPSOID_POLISH", 5 * convex.ELLIPSOID_POLISH)
            return _witness_function(shape_a, shape_b)

    return build


@pytest.mark.parametrize("robot_shape", ROBOT_SHAPES)
@pytest.mark.parametrize("obstacle", OBSTACLES)
def test_values_and_normals_match_coal_when_separated(robot_shape, obstacle, converged):
    shape_a, shape_b = ROBOT_SHAPES[robot_shape], OBSTACLES[obstacle]
    rows = _random_rows(len(robot_shape) * 31 + len(obstacle))
    d, point_a, normal = _evaluate(_witness_function(shape_a, shape_b), rows)
    d_ref, _, normal_ref = _evaluate(converged(shape_a, shape_b), rows)
    d_coal, normal_coal = _coal(shape_a, shape_b, rows)
    d, d_ref = d.ravel(), d_ref.ravel()
    separated = d_coal > 1e-3
    assert separated.sum() > SAMPLES / 4
    np.testing.assert_allclose(d[separated], d_ref[separated], rtol=0, atol=2e-8)  # converged
    # the normal is ill-conditioned where phi is flat along the segment (module docstring)
    np.testing.assert_allclose(normal[:, separated], normal_ref[:, separated], rtol=0, atol=1e-3)
    if isinstance(shape_b, Ellipsoid):
        # coal's GJK stops up to ~2e-6 below the true distance on curved shapes (checked against a
        # bisection of the closest-point equation); ours is the true value
        assert np.all(d[separated] >= d_coal[separated] - 1e-10)
        assert np.all(d[separated] <= d_coal[separated] + 5e-6)
    else:  # coal is exact on boxes and cylinders
        np.testing.assert_allclose(d[separated], d_coal[separated], rtol=0, atol=2e-8)
    assert np.median(np.abs(normal[:, separated].T - normal_coal[separated])) < 1e-6
    np.testing.assert_allclose(np.linalg.norm(normal[:, separated], axis=0), 1.0, atol=1e-12)


@pytest.mark.parametrize("obstacle", OBSTACLES)
def test_penetration_has_coals_sign_and_never_undercuts_its_depth(obstacle):
    shape_a, shape_b = ROBOT_SHAPES["capsule"], OBSTACLES[obstacle]
    rng = np.random.default_rng(7)
    rows = _rows(rng.uniform(-0.15, 0.15, (SAMPLES, 3)), _rotations(rng, SAMPLES), np.zeros((SAMPLES, 3)), _rotations(rng, SAMPLES))
    d = _evaluate(_witness_function(shape_a, shape_b), rows)[0].ravel()
    d_coal, _ = _coal(shape_a, shape_b, rows)
    assert np.isfinite(d).all()
    clear = np.abs(d_coal) > 1e-6
    assert (d_coal < 0).sum() > SAMPLES / 4
    np.testing.assert_array_equal(d[clear] < 0, d_coal[clear] < 0)
    # the deepest segment point's depth, not EPA's translation (EPA itself is ~1e-6 off here)
    assert np.all(d >= d_coal - 1e-5)


def _dense_point_sd(shape_b, points: np.ndarray) -> np.ndarray:
    """Exact signed distances of points (n, 3) in the obstacle's frame, for the box and the cylinder."""
    if isinstance(shape_b, Box):
        excess = np.abs(points) - 0.5 * np.asarray(shape_b.size)
    else:
        rho = np.hypot(points[:, 0], points[:, 1])
        excess = np.stack([rho - shape_b.radius, np.abs(points[:, 2]) - 0.5 * shape_b.length], axis=1)
    return np.linalg.norm(np.maximum(excess, 0), axis=1) + np.minimum(excess.max(axis=1), 0)


@pytest.mark.parametrize("obstacle", ["box", "slab", "cylinder"])
def test_segment_minimum_matches_a_dense_search_also_when_penetrating(obstacle):
    """min over the segment of sd_B, against 4001 points per segment: exact when separated, and
    the deepest point inside the obstacle to 1e-4 m (there sd_B is a maximum of faces, phi' a
    step function, and the search's bisections bound its error)."""
    shape_a, shape_b = ROBOT_SHAPES["capsule"], OBSTACLES[obstacle]
    rng = np.random.default_rng(11)
    count = 400
    rows = _rows(rng.uniform(-0.3, 0.3, (count, 3)), _rotations(rng, count), np.zeros((count, 3)), np.tile(np.eye(3), (count, 1, 1)))
    d = _evaluate(_witness_function(shape_a, shape_b), rows)[0].ravel()
    s = np.linspace(0.0, 1.0, 4001)
    for row, value in zip(rows, d):
        axis = shape_a.length * row[3:12].reshape(3, 3, order="F")[:, 2]
        points = row[0:3] - 0.5 * axis + s[:, None] * axis
        dense = _dense_point_sd(shape_b, points).min() - shape_a.radius
        grid = 1e-4  # the grid's own error: slope <= 1 times half a grid step of the 0.3 m segment
        if dense > 0:
            assert dense - grid <= value <= dense + 1e-9, (row, value, dense)
        else:
            assert dense - grid <= value <= dense + 1e-4, (row, value, dense)


def test_degenerate_poses_stay_finite():
    """Segment through the centre, along an axis, parallel to a face, the point at the centre."""
    eye = np.eye(3).ravel(order="F")
    for shape_b in OBSTACLES.values():
        f = _witness_function(ROBOT_SHAPES["capsule"], shape_b)
        g = _witness_function(ROBOT_SHAPES["sphere"], shape_b)
        for position in ([0, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0, 0, 0.6], [0.5, 0.5, 0.5]):
            row = np.concatenate([position, eye, np.zeros(3), eye])
            for function in (f, g):
                assert all(np.isfinite(np.array(v)).all() for v in function(row)), (shape_b, position)


def _obstacle_scenario(tmp_path, capsules: int | None = None):
    """panda_sphere with its table sphere a box, and a cylinder and an ellipsoid near the path
    (optionally only the first `capsules` robot capsules)."""
    data = json.loads(resolve("panda_sphere").read_text())
    data["name"] = "panda_primitives_test"
    if capsules is not None:
        data["robot_capsules"] = data["robot_capsules"][:capsules]
    data["obstacles"] = [
        {"name": "box", "type": "box", "center": [0.5, 0.0, 0.1], "size": [0.3, 0.3, 0.2], "rpy": [0.1, 0.2, 0.3]},
        {"name": "cylinder", "type": "cylinder", "center": [0.4, 0.3, 0.5], "radius": 0.05, "length": 0.4, "rpy": [0.5, 0, 0]},
        {"name": "ellipsoid", "type": "ellipsoid", "center": [0.3, -0.3, 0.6], "radii": [0.1, 0.05, 0.15], "rpy": [0, 0.4, 0.2]},
    ]
    data["variants"] = {}
    pairs = 3 * len(data["robot_capsules"])
    data["collision_pairs"].update(default_K=pairs, max_K=pairs)
    path = tmp_path / f"primitives_{capsules}.json"
    path.write_text(json.dumps(data, indent=1))
    return load(path)


@pytest.fixture(scope="module")
def primitives(tmp_path_factory):
    return _obstacle_scenario(tmp_path_factory.mktemp("primitives"))


def test_panda_jacobian_matches_central_differences_and_coal(primitives):
    scenario = primitives
    robot = load_robot(scenario)
    symbolic = SymbolicRobot(robot)
    pairs = collision_pairs(robot, scenario, None, "auto")
    assert {pair.backend for pair in pairs} == {"closed_form"}
    n_obstacles = len(scenario.obstacles)
    jacobians = pair_distance_jacobians_from_pairs(symbolic, pairs, n_obstacles)
    distances = pair_distances_from_pairs(symbolic, pairs, n_obstacles)
    coal_distances = pair_distances_from_pairs(symbolic, collision_pairs(robot, scenario, None, "coal"), n_obstacles)
    p = np.concatenate([pose_vector(o.center, rpy_to_matrix(o.rpy)) for o in scenario.obstacles])
    rng = np.random.default_rng(2)
    h = 1e-6
    for q in random_configurations(robot, rng, 12):
        d, D = (np.array(v) for v in jacobians(q, p))
        np.testing.assert_allclose(d, np.array(distances(q, p)), rtol=0, atol=1e-14)
        d_coal = np.array(coal_distances(q, p)).ravel()
        separated = d_coal > 1e-3
        np.testing.assert_allclose(d.ravel()[separated], d_coal[separated], rtol=0, atol=5e-6)
        numeric = np.column_stack([(np.array(distances(q + h * e, p)) - np.array(distances(q - h * e, p))).ravel() / (2 * h) for e in np.eye(robot.nq)])
        # separated pairs: the distance is C1 there. Inside a box or cylinder the segment's deepest
        # point sits on a kink of sd_B (two faces tie), and dd/dq is one face's one-sided derivative
        np.testing.assert_allclose(D[separated], numeric[separated], rtol=0, atol=1e-6)
        assert np.isfinite(D).all()


@pytest.fixture(scope="module")
def distal(tmp_path_factory):
    """The three obstacles against the fingers and the hand: 9 pairs, every obstacle kind."""
    return _obstacle_scenario(tmp_path_factory.mktemp("distal"), capsules=3)


def test_swept_rows_bound_the_interval_for_every_obstacle_kind(distal):
    """Swept rows (the isotropic bound, two per pair) with eps at the tightest row's slack: coal's
    distance stays >= eps at 60 points of the planned interval (q linear in t, obstacles
    translating at their velocity)."""
    from csqp.ocp import OCP, OcpOptions

    robot = load_robot(distal)
    ocp = OCP(distal, robot, OcpOptions(K=9, safety="swept"))
    assert not ocp.constraint.directional and ocp.ng == 2 * 9
    rows = _swept_rows(ocp)
    pairs = distal.collision_pairs(9)
    rng = np.random.default_rng(9)
    kinds = set()
    for _ in range(16):
        x = _random_state(distal, rng, 1.5)
        params = ocp.params("B", obstacle_velocities=0.4 * rng.standard_normal((3, 3)))
        params.eps = 0.0
        g = np.array(rows(x, params.vector(ocp.layout))[0]).ravel()
        for k, (c, o) in enumerate(pairs):
            slack = g[k::9].min()
            if slack <= 0.01:
                continue
            for tau in np.linspace(0.0, ocp.dt, 60):
                moved = params.obstacle_poses[o].copy()
                moved[:3] -= tau * params.obstacle_velocities[o]
                d = _coal_distance(robot, distal, (c, o), x[:7] - tau * x[7:], moved, distance_request())
                assert d >= slack - 1e-6, (k, tau, d, slack)
            kinds.add(type(distal.obstacles[o].shape).__name__)
    assert kinds == {"Box", "Cylinder", "Ellipsoid"}


@pytest.mark.parametrize("safety", ["nodes", "swept"])
def test_far_pairs_take_their_bounding_sphere_rows_and_nothing_else_changes(primitives, safety):
    """A box / cylinder / ellipsoid pair whose rows from the obstacle's bounding sphere all reach the
    Jacobian gate takes those rows (lower than the exact ones, still at or above the gate) and a
    zero Jacobian; every other pair keeps its exact rows and gated Jacobian. So the far set, the
    violation and the QP are those of the exact rows, at running nodes and in the line search's
    rows alike; the terminal node linearises every pair exactly."""
    from csqp.ocp import OCP, OcpOptions

    robot = load_robot(primitives)
    ocp = OCP(primitives, robot, OcpOptions(K=3 * len(primitives.robot_capsules), safety=safety))
    assert ocp.bounded_pairs == list(range(ocp.K))
    gate = ocp.options.jacobian_gate
    p = ocp.params("B").vector(ocp.layout)
    rng = np.random.default_rng(8)
    seen = {"bound": 0, "far": 0, "near": 0}
    for q in random_configurations(robot, rng, 12):
        x = np.concatenate([q, rng.normal(scale=0.5, size=robot.nq)])
        exact, exact_jacobian = (np.array(v) for v in ocp.constraint.value_and_jacobian(ca.DM(x), ca.DM(p), ocp.distance_source))
        terminal = ocp.terminal_node(x=x, p=p)  # every pair linearised, exactly
        np.testing.assert_array_equal(np.array(terminal["g"]), exact)
        np.testing.assert_array_equal(np.array(terminal["Jg_x"]), exact_jacobian)
        node = ocp.running_node(x=x, u=np.zeros(ocp.nu), p=p)
        g, G = np.array(node["g"]).ravel(), np.array(node["Jg_x"])
        np.testing.assert_array_equal(g, np.array(ocp.constraint_values(x, p)).ravel())
        every_node = (1, ocp.N)
        np.testing.assert_array_equal(ocp.far_rows(np.tile(g[:, None], every_node)), ocp.far_rows(np.tile(exact, every_node)))
        for pair in range(ocp.K):
            rows = np.arange(pair, ocp.n_obstacle_rows, ocp.K)
            if exact[rows].min() < gate:
                seen["near"] += 1
                np.testing.assert_array_equal(g[rows], exact[rows].ravel())
                np.testing.assert_array_equal(G[rows], exact_jacobian[rows])
                continue
            assert not G[rows].any()
            if (g[rows] == exact[rows].ravel()).all():
                seen["far"] += 1
            else:
                seen["bound"] += 1
                assert g[rows].min() >= gate and (g[rows] <= exact[rows].ravel() + 1e-12).all()
    assert all(seen.values()), seen


def test_generated_solver_matches_the_python_reference_with_every_obstacle_kind(distal, build_cache):
    """The iterative forms through the generated C (SIMD lanes, selects, vector sqrt) against the
    CasADi-evaluated Python reference: the same converged open-loop solve with node rows, a pair on
    the margin; and the swept rows' values in C equal the reference's at the C solver's iterate
    (the exact forms' wherever a pair is near)."""
    from csqp.native import native_solver
    from csqp.ocp import OCP, OcpOptions
    from csqp.solver import Status
    from csqp.solver.sqp import SQPSolver, SqpOptions

    robot = load_robot(distal)
    x0 = np.concatenate([distal.goal("A").q_ik, np.zeros(7)])
    ocp = OCP(distal, robot, OcpOptions(K=9, safety="nodes"))
    params = ocp.params("B")
    ours = native_solver(ocp, max_iter=200, cache_dir=build_cache).solve(x0, params)
    theirs = SQPSolver(ocp, SqpOptions(max_iter=200)).solve(x0, params)
    assert ours.status == theirs.status == Status.CONVERGED and ours.iterations == theirs.iterations
    assert ours.cost == pytest.approx(theirs.cost, rel=1e-8)  # observed: 4e-14, xs 4e-11, us 4e-10
    assert np.abs(ours.xs - theirs.xs).max() < 1e-8 and np.abs(ours.us - theirs.us).max() < 1e-7
    obstacles = params.vector(ocp.layout)[ocp.layout.obstacles]
    d = np.array([np.array(ocp.distances(x[:7], obstacles)).ravel() for x in ours.xs[1:]])
    assert d.min() >= params.eps - 1e-6 and (d <= params.eps + 1e-6).any()  # a pair rides the margin

    swept = OCP(distal, robot, OcpOptions(K=9, safety="swept"))
    solver = native_solver(swept, max_iter=3, cache_dir=build_cache)
    result = solver.solve(x0, swept.params("B"))
    p = swept.params("B").vector(swept.layout)
    rows = np.asarray(solver.constraints()).ravel()
    reference = np.concatenate([np.array(swept.constraint_values(x, p)).ravel() for x in result.xs[1:]])
    np.testing.assert_allclose(rows, reference, rtol=0, atol=1e-9)
    # the exact forms wherever a pair is near (far pairs may report their bounding sphere's rows)
    exact = np.concatenate([np.array(_swept_rows(swept)(x, p)[0]).ravel() for x in result.xs[1:]])
    near = exact < swept.options.jacobian_gate
    assert near.any() and (~near).any()
    np.testing.assert_allclose(rows[near], exact[near], rtol=0, atol=1e-9)
