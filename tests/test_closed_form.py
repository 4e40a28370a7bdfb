"""Closed-form sphere/capsule distances against coal, finite differences and degenerate poses.

A pose pair is one row of 24 numbers: [p_a, vec(R_a), p_b, vec(R_b)], vec column-major as in CasADi,
so a whole batch is evaluated by one mapped Function call.
"""

import casadi as ca
import coal
import numpy as np
import pytest

from csqp.geometry.closed_form import closed_form_distance, supports
from csqp.shapes import Box, Capsule, ConvexMesh, Ellipsoid, Sphere

SPHERE_A, SPHERE_B = Sphere(0.07), Sphere(0.11)
CAPSULE_A, CAPSULE_B = Capsule(0.05, 0.4), Capsule(0.08, 0.25)
PAIRS = {
    "sphere-sphere": (SPHERE_A, SPHERE_B),
    "sphere-capsule": (SPHERE_A, CAPSULE_B),
    "capsule-sphere": (CAPSULE_A, SPHERE_B),
    "capsule-capsule": (CAPSULE_A, CAPSULE_B),
}
SAMPLES = 12_000
COAL_TOLERANCE = 1e-9


def _function(shape_a, shape_b, gradient: bool = False) -> ca.Function:
    x = ca.SX.sym("x", 24)
    pos_a, rot_a = x[0:3], ca.reshape(x[3:12], 3, 3)
    pos_b, rot_b = x[12:15], ca.reshape(x[15:24], 3, 3)
    distance = closed_form_distance(shape_a, pos_a, rot_a, shape_b, pos_b, rot_b)
    outputs = [distance, ca.gradient(distance, x)] if gradient else [distance]
    return ca.Function("distance", [x], outputs)


def _evaluate(function: ca.Function, rows: np.ndarray) -> list[np.ndarray]:
    """All rows in one call of the mapped Function; each output comes back with one row per sample."""
    outputs = function.map(rows.shape[0])(rows.T)
    outputs = outputs if isinstance(outputs, (list, tuple)) else [outputs]
    return [np.array(o).T.squeeze() for o in outputs]


def _rows(pos_a, rot_a, pos_b, rot_b) -> np.ndarray:
    vec = lambda rot: rot.transpose(0, 2, 1).reshape(len(rot), 9)  # noqa: E731 (column-major)
    return np.concatenate([pos_a, vec(rot_a), pos_b, vec(rot_b)], axis=1)


def _coal(shape_a, shape_b, rows: np.ndarray, request=None) -> tuple[np.ndarray, np.ndarray]:
    """coal distances and unit normals (from a to b) for every row (coal's default request unless given)."""
    geometry_a, geometry_b = shape_a.to_coal(), shape_b.to_coal()
    request = coal.DistanceRequest() if request is None else request
    distances, normals = np.empty(len(rows)), np.empty((len(rows), 3))
    for i, row in enumerate(rows):
        result = coal.DistanceResult()
        tf_a = coal.Transform3s(row[3:12].reshape(3, 3, order="F"), row[0:3])
        tf_b = coal.Transform3s(row[15:24].reshape(3, 3, order="F"), row[12:15])
        coal.distance(geometry_a, tf_a, geometry_b, tf_b, request, result)
        distances[i], normals[i] = result.min_distance, result.normal
    return distances, normals


def _rotations(rng, count: int) -> np.ndarray:
    q = rng.normal(size=(count, 4))
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def _tilted(rot: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """rot turned by `angles` about its local x axis, so the local z axis tilts by exactly that angle."""
    c, s = np.cos(angles), np.sin(angles)
    one, zero = np.ones_like(c), np.zeros_like(c)
    turn = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, c, -s], -1), np.stack([zero, s, c], -1)], 1)
    return rot @ turn


def _parallel(rot: np.ndarray) -> np.ndarray:
    """Same z axis as rot on even rows, reversed on odd rows."""
    return np.where(np.arange(len(rot))[:, None, None] % 2, rot, rot @ np.diag([1.0, -1.0, -1.0]))


def _half_length(shape) -> float:
    return shape.length / 2 if isinstance(shape, Capsule) else 0.0


def _pose_batches(rng, shape_a, shape_b) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Rows per regime, and the tilt angle of each 'near-parallel' row."""
    n = SAMPLES // 8
    box = lambda count: rng.uniform(-0.35, 0.35, (count, 3))  # noqa: E731
    rot_a, rot_b, pos_a = _rotations(rng, n), _rotations(rng, n), box(n)
    near = lambda scale: pos_a + rng.uniform(-scale, scale, (n, 3))  # noqa: E731
    s = rng.uniform(-_half_length(shape_a), _half_length(shape_a), (n, 1))
    t = rng.uniform(-_half_length(shape_b), _half_length(shape_b), (n, 1))
    crossing = pos_a + s * rot_a[:, :, 2] - t * rot_b[:, :, 2]  # a point of each axis coincides
    angles = 10.0 ** rng.uniform(-12, -4, n)
    general = _rows(box(3 * n), _rotations(rng, 3 * n), box(3 * n), _rotations(rng, 3 * n))
    batches = {
        "general": general,
        "touching": _touching(shape_a, shape_b, general[:n]),
        "deep": _rows(pos_a, rot_a, near(0.05), rot_b),
        "coincident centres": _rows(pos_a, rot_a, pos_a, rot_b),
        "parallel": _rows(pos_a, rot_a, near(0.3), _parallel(rot_a)),
        "intersecting axes": _rows(pos_a, rot_a, crossing, rot_b),
        "near-parallel": _rows(pos_a, rot_a, near(0.3), _tilted(rot_a, angles)),
    }
    return batches, angles


def _touching(shape_a, shape_b, rows: np.ndarray) -> np.ndarray:
    """The same rows with b moved along coal's normal by minus the distance, so the shapes just touch."""
    distances, normals = _coal(shape_a, shape_b, rows)
    touching = rows.copy()
    touching[:, 12:15] -= distances[:, None] * normals
    return touching


@pytest.mark.parametrize("pair", PAIRS)
def test_matches_coal(pair):
    shape_a, shape_b = PAIRS[pair]
    batches, angles = _pose_batches(np.random.default_rng(sum(map(ord, pair))), shape_a, shape_b)
    assert sum(map(len, batches.values())) >= 10_000

    function, penetrating = _function(shape_a, shape_b), []
    for regime, rows in batches.items():
        (closed,) = _evaluate(function, rows)
        reference, _ = _coal(shape_a, shape_b, rows)
        tolerance = COAL_TOLERANCE
        if regime == "near-parallel" and pair == "capsule-capsule":
            # coal's capsule-capsule (Ericson's algorithm) declares the axes parallel when
            # a e - b^2 = |d_a|^2 |d_b|^2 sin^2 <= 100 machine eps (absolute, in m^4) and then takes
            # s = 0, which is off by up to sin(angle) * length: here for angles below ~1e-6 rad.
            # Only there is the tolerance widened, by that bound.
            tolerance = COAL_TOLERANCE + angles * (CAPSULE_A.length + CAPSULE_B.length)
        excess = np.abs(closed - reference) - tolerance
        assert excess.max() <= 0, (regime, np.abs(closed - reference).max(), rows[np.argmax(excess)])
        if regime == "touching":
            assert np.abs(closed).max() <= COAL_TOLERANCE
        penetrating.append(reference < 0)
    assert 0.1 < np.mean(np.concatenate(penetrating)) < 0.9, "the samples should mix separated and penetrating"


@pytest.mark.parametrize("pair", PAIRS)
def test_gradient_matches_finite_differences(pair):
    shape_a, shape_b = PAIRS[pair]
    rng = np.random.default_rng(len(pair))
    n, step = 300, 1e-6
    rows = _rows(rng.uniform(-0.35, 0.35, (n, 3)), _rotations(rng, n), rng.uniform(-0.35, 0.35, (n, 3)), _rotations(rng, n))
    value, gradient = _evaluate(_function(shape_a, shape_b, gradient=True), rows)
    rows, gradient = rows[value > 1e-3], gradient[value > 1e-3]
    assert len(rows) > n // 2

    steps = step * np.eye(24)
    plus = (rows[:, None, :] + steps).reshape(-1, 24)
    minus = (rows[:, None, :] - steps).reshape(-1, 24)
    (values,) = _evaluate(_function(shape_a, shape_b), np.concatenate([plus, minus]))
    finite_difference = (values[: len(plus)] - values[len(plus) :]).reshape(-1, 24) / (2 * step)
    assert np.abs(gradient - finite_difference).max() < 1e-8


@pytest.mark.parametrize("angle", [0.0, 1e-13, 1e-10, 1e-8, 1e-6])
def test_gradient_stays_exact_at_and_near_parallel_axes(angle):
    """The envelope gradient: unit translation gradient, opposite for a and b, rotation part <= L / 2."""
    rng = np.random.default_rng(11)
    n = 2000
    rot_a, pos_a = _rotations(rng, n), rng.uniform(-0.35, 0.35, (n, 3))
    rows = _rows(pos_a, rot_a, pos_a + rng.uniform(-0.3, 0.3, (n, 3)), _tilted(_parallel(rot_a), np.full(n, angle)))
    value, gradient = _evaluate(_function(CAPSULE_A, CAPSULE_B, gradient=True), rows)
    gradient = gradient[value > 1e-3]
    assert np.abs(np.linalg.norm(gradient[:, 12:15], axis=1) - 1).max() < 1e-12
    assert np.abs(gradient[:, 0:3] + gradient[:, 12:15]).max() < 1e-12
    assert np.abs(gradient[:, [*range(3, 12), *range(15, 24)]]).max() <= CAPSULE_A.length / 2 + 1e-12


DEGENERATE = {
    # name: (shape a, shape b, p_b, R_b, exact distance), shape a sits at the origin with R = I
    "parallel side by side": (CAPSULE_A, CAPSULE_B, [0.3, 0.0, 0.05], np.eye(3), 0.3 - 0.13),
    "antiparallel end to end": (CAPSULE_A, CAPSULE_B, [0.0, 0.0, 0.5], np.diag([1.0, -1.0, -1.0]), 0.175 - 0.13),
    "parallel coincident": (CAPSULE_A, CAPSULE_B, [0.0, 0.0, 0.0], np.eye(3), -0.13),
    "crossing axes": (CAPSULE_A, CAPSULE_B, [0.0, 0.0, 0.1], np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), -0.13),
    "sphere on capsule axis": (SPHERE_A, CAPSULE_B, [0.0, 0.0, 0.1], np.eye(3), -0.15),
    "capsule axis through sphere": (CAPSULE_A, SPHERE_B, [0.0, 0.0, -0.1], np.eye(3), -0.16),
    "coincident spheres": (SPHERE_A, SPHERE_B, [0.0, 0.0, 0.0], np.eye(3), -0.18),
    "zero-length capsule on axis": (Capsule(0.05, 0.0), CAPSULE_B, [0.0, 0.0, 0.1], np.eye(3), -0.13),
    "two zero-length capsules apart": (Capsule(0.05, 0.0), Capsule(0.08, 0.0), [0.3, 0.0, 0.0], np.eye(3), 0.17),
}


@pytest.mark.parametrize("case", DEGENERATE)
def test_degenerate_poses_have_finite_value_and_gradient(case):
    shape_a, shape_b, pos_b, rot_b, exact = DEGENERATE[case]
    row = _rows(np.zeros((1, 3)), np.eye(3)[None], np.array([pos_b]), np.asarray(rot_b)[None])
    value, gradient = (np.atleast_1d(o) for o in _evaluate(_function(shape_a, shape_b, gradient=True), row))
    assert np.isfinite(gradient).all()
    assert np.abs(gradient).max() <= 1 + 1e-9  # a distance moves at most 1:1 with the poses
    assert value[0] == pytest.approx(exact, abs=1e-9)
    assert value[0] == pytest.approx(_coal(shape_a, shape_b, row)[0][0], abs=1e-9)


def test_zero_length_capsules_match_coal():
    rng = np.random.default_rng(3)
    point_capsule, n = Capsule(0.05, 0.0), 2000
    rows = _rows(rng.uniform(-0.3, 0.3, (n, 3)), _rotations(rng, n), rng.uniform(-0.3, 0.3, (n, 3)), _rotations(rng, n))
    for shape_b in (SPHERE_B, CAPSULE_B, point_capsule):
        (closed,) = _evaluate(_function(point_capsule, shape_b), rows)
        assert np.abs(closed - _coal(point_capsule, shape_b, rows)[0]).max() <= COAL_TOLERANCE


def test_supports_ball_swept_robot_shapes_and_primitive_obstacles():
    assert all(supports(a, b) for a, b in PAIRS.values())
    assert supports(CAPSULE_A, Box((0.1, 0.1, 0.1))) and supports(SPHERE_A, Ellipsoid((0.1, 0.2, 0.3)))
    assert not supports(Box((0.1, 0.1, 0.1)), SPHERE_A)  # the robot side must be a sphere or capsule
    mesh = ConvexMesh(np.eye(3))
    assert not supports(CAPSULE_A, mesh)
    with pytest.raises(TypeError):
        closed_form_distance(SPHERE_A, ca.SX.zeros(3), ca.SX.eye(3), mesh, ca.SX.zeros(3), ca.SX.eye(3))
