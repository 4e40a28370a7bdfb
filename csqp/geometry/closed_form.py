"""Signed distances of the pairs served without coal, as CasADi expressions.

Sphere/capsule pairs have the closed form below; a robot sphere or capsule against a box, cylinder
or ellipsoid uses the fixed-iteration forms of `csqp.geometry.convex_obstacles`. Every pair gives
the same witness data (`witness`): the distance, the closest point of the robot shape's core and
the unit normal from the robot shape to the obstacle.

Sphere/capsule pairs:
Both shapes are balls swept along a core (a point, or a segment along the local z axis), so
their signed distance is the core-to-core distance minus the two radii. That is exact whether
the shapes are apart or penetrating, and it is the value coal's analytic routines return, so the
solver can differentiate the same number the simulator checks. Only fmin/fmax/if_else are used,
so the expressions generate to branch-free C, and every degenerate pose (parallel or crossing
axes, coincident centres) keeps a finite value and gradient.
"""

from __future__ import annotations

import casadi as ca

from csqp.geometry.convex_obstacles import obstacle_supported
from csqp.geometry.convex_obstacles import witness as obstacle_witness
from csqp.shapes import Capsule, Shape, Sphere

# The core distance is sqrt(|v|^2 + _EPS^2): its gradient stays finite where the cores touch
# (crossing axes, coincident centres). The value moves by at most _EPS, and by
# _EPS^2 / (2 |v|) < 1e-16 once the cores are more than 1e-4 apart.
_EPS = 1e-10
# Squared sine of the axis angle below which two segments count as parallel. There the
# line-line parameter is rounding noise with a huge derivative, so s = 0 is used instead: exact
# for parallel axes, off by at most sin(angle) * length (1e-10 * length) just under the threshold.
_PARALLEL_SIN2 = 1e-20


BALL_SWEPT = (Sphere, Capsule)  # the kinds that are a segment (or a point) swept by a ball: served here


def _ball_swept(shape: Shape) -> bool:
    return type(shape) in BALL_SWEPT


def supports(shape_a: Shape, shape_b: Shape) -> bool:
    """True for the pairs served here: sphere/capsule with sphere/capsule, and a sphere/capsule
    (the robot side, A) with a box, cylinder or ellipsoid."""
    return _ball_swept(shape_a) and (_ball_swept(shape_b) or obstacle_supported(shape_b))


def has_smooth_normal(shape_b: Shape) -> bool:
    """True where the normal is a plain expression whose pose derivative CasADi can take cheaply
    (sphere/capsule obstacles); the iterative forms' normal is only differentiable through their
    iterations."""
    return _ball_swept(shape_b)


def witness(shape_a: Shape, pos_a, rot_a, shape_b: Shape, pos_b, rot_b):
    """(d, point_a, n): signed distance, closest point of A's core (world) and unit normal A -> B.

    dd/dq = -n^T J(point_a) with point_a moving with A's body (paper eq. 5 with a fixed obstacle)."""
    if not supports(shape_a, shape_b):
        raise TypeError(f"no closed form for {type(shape_a).__name__}-{type(shape_b).__name__}")
    if not _ball_swept(shape_b):
        return obstacle_witness(shape_a, pos_a, rot_a, shape_b, pos_b, rot_b)
    point_a, point_b = core_points(shape_a, pos_a, rot_a, shape_b, pos_b, rot_b)
    d, normal = distance_and_normal(shape_a, point_a, shape_b, point_b)
    return d, point_a, normal


def closed_form_distance(
    shape_a: Shape, pos_a: ca.SX, rot_a: ca.SX, shape_b: Shape, pos_b: ca.SX, rot_b: ca.SX
) -> ca.SX:
    """Signed distance between two shapes whose world poses are given symbolically (pos: SX 3x1, rot: SX 3x3).

    Negative values mean penetration (never clipped): coal's depth for sphere/capsule pairs, a
    bound of it for the iterative forms (`csqp.geometry.convex_obstacles`).
    """
    return witness(shape_a, pos_a, rot_a, shape_b, pos_b, rot_b)[0]


def core_points(
    shape_a: Shape, pos_a: ca.SX, rot_a: ca.SX, shape_b: Shape, pos_b: ca.SX, rot_b: ca.SX
) -> tuple[ca.SX, ca.SX]:
    """The closest points of the two cores (centre or axis segment); the witness points are these
    moved by each radius along the normal."""
    if not (_ball_swept(shape_a) and _ball_swept(shape_b)):
        raise TypeError(f"no core points for {type(shape_a).__name__}-{type(shape_b).__name__}")
    start_a, axis_a = _core(shape_a, pos_a, rot_a)
    start_b, axis_b = _core(shape_b, pos_b, rot_b)
    if axis_a is None and axis_b is None:
        return start_a, start_b
    if axis_a is None:
        return start_a, _closest_on_segment(start_a, start_b, axis_b)
    if axis_b is None:
        return _closest_on_segment(start_b, start_a, axis_a), start_b
    return _segment_segment(start_a, axis_a, start_b, axis_b)


def distance_and_normal(shape_a: Shape, point_a: ca.SX, shape_b: Shape, point_b: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(d, n) from the core closest points: d = |gap| - radii, n the unit normal from A to B."""
    gap = point_b - point_a
    norm = ca.sqrt(ca.dot(gap, gap) + _EPS**2)
    return norm - shape_a.radius - shape_b.radius, gap / norm


def _core(shape: Sphere | Capsule, pos: ca.SX, rot: ca.SX) -> tuple[ca.SX, ca.SX | None]:
    """(start, axis) of the core segment, axis None for a point (a sphere or a zero-length capsule).

    Zero length is known when the expression is built, so it never reaches a division.
    """
    if isinstance(shape, Sphere) or shape.length == 0:
        return pos, None
    axis = shape.length * rot[:, 2]
    return pos - 0.5 * axis, axis


def _clamp01(x: ca.SX) -> ca.SX:
    return ca.fmin(ca.fmax(x, 0), 1)


def _closest_on_segment(point: ca.SX, start: ca.SX, axis: ca.SX) -> ca.SX:
    """The point of the segment start + t axis, t in [0, 1], closest to `point`."""
    t = _clamp01(ca.dot(point - start, axis) / ca.dot(axis, axis))
    return start + t * axis


def _segment_segment(start_1: ca.SX, axis_1: ca.SX, start_2: ca.SX, axis_2: ca.SX) -> tuple[ca.SX, ca.SX]:
    """The closest points of two segments (Ericson, Real-Time Collision Detection 5.1.9).

    Branch-free form of Ericson's case split: clamp the line-line parameter s, take the best t
    for that s, then the best s for that t (the minimiser over s for a fixed t is unique, so this
    re-clamp gives Ericson's result). Every parameter is then either saturated or a 1-D
    minimiser, so the gradient is the distance's own wherever the closest points are unique.
    The line-line parameter uses (d1 x d2).(d2 x r) = bf - ce over |d1 x d2|^2 = ae - b^2: the
    cross products keep their relative accuracy for nearly parallel axes, where ae - b^2 cancels.
    """
    r = start_1 - start_2
    a = ca.dot(axis_1, axis_1)
    e = ca.dot(axis_2, axis_2)
    b = ca.dot(axis_1, axis_2)
    c = ca.dot(axis_1, r)
    f = ca.dot(axis_2, r)
    normal = ca.cross(axis_1, axis_2)
    sin2_scaled = ca.dot(normal, normal)
    floor = _PARALLEL_SIN2 * a * e
    s_line = ca.dot(normal, ca.cross(axis_2, r)) / ca.fmax(sin2_scaled, floor)
    s = _clamp01(ca.if_else(sin2_scaled <= floor, 0, s_line))
    t = _clamp01((b * s + f) / e)
    s = _clamp01((b * t - c) / a)
    return start_1 + s * axis_1, start_2 + t * axis_2
