"""Signed distance from a robot sphere or capsule to a box, cylinder or ellipsoid, as CasADi SX.

A capsule is a segment swept by a ball, so its distance to a convex obstacle B is
min over the segment of sd_B(point) minus the radius, with sd_B the point's signed distance to B.
Along the segment, phi(s) = sd_B(start + s axis) is unimodal (convex for the exact sd of a convex
set), so its minimiser is the root of phi'(s) = grad sd_B . axis, which changes sign once on
[0, 1]: a fixed number of bracketing secant steps (Illinois, with bisections for the box) finds it, and a clamp handles minima at the ends. Every iteration is straight-line SX (fmin, fmax,
if_else), so the expressions generate to branch-free C and run in the SIMD lanes of the node
functions like the sphere/capsule closed forms, with no coal call in the solver.

Point distances sd_B, in B's frame (y the point, h the half extents):
- box: the exact signed distance |max(|y| - h, 0)| + min(max_i (|y_i| - h_i), 0);
- cylinder: the same with a radial and an axial extent;
- ellipsoid, outside: the closest surface point x_i = a_i^2 y_i / (t + a_i^2), t the root of
  H(t) = (sum_i (a_i y_i / (t + a_i^2))^2)^(-1/2) = 1. H is concave and increasing (a power mean
  of the t + a_i^2), so Newton's method lands at or left of the root from anywhere and then climbs
  to it monotonically; it is exact for a sphere after one step. Warm-started along the segment's
  iterations, then polished at the minimiser.
- ellipsoid, inside: a_min (|y / a| - 1), of the right sign and zero on the surface, and never
  below the true (negative) distance (E contains the scaled-down copy through y grown by
  a_min (1 - |y / a|)).

The value is exact (to the iterations' convergence, ~1e-12 m) whenever the shapes are separated,
i.e. wherever a constraint d >= eps > 0 is active. When they penetrate it is negative, continuous
and never below coal's penetration depth (it measures the deepest segment point, not the
translation that separates the shapes): a correct sign and a usable gradient, not EPA's depth.
Inside a box or cylinder the deepest point sits on a kink of sd_B where two faces tie, and dd/dq
is one face's one-sided derivative (a subgradient).

The witness data are those of the closed forms: `point_a` (the segment point, moving with the
capsule) and the unit normal n from A to B (minus grad sd_B), so dd/dq = -n^T J(point_a) holds by
the envelope theorem, as for the sphere/capsule pairs.
"""

from __future__ import annotations

import casadi as ca

from csqp.shapes import Box, Capsule, Cylinder, Ellipsoid, Shape, Sphere

# (bracketing steps on phi'(s) over [0, 1], a bisection every n-th step or 0 for none), per kind:
# measured on 24000 random capsule poses per shape against 5x the steps, the value converges to
# 1e-8 m (box, cylinder) and 1e-15 m (ellipsoid). phi' of the box and the cylinder has kinks where
# the nearest feature changes (face, edge, rim), where Illinois alone slows down; the bisections
# bound those cases. Where phi is nearly flat (a segment parallel to a face) the minimiser is
# ill-conditioned and the normal only ~1e-3 accurate, which the value and dd/dq do not see (the
# gradient's error is of the order of phi' there).
SEGMENT_STEPS = {Box: (24, 3), Cylinder: (24, 3), Ellipsoid: (12, 0)}
ELLIPSOID_STEPS = 4  # Newton steps on H per segment step (warm-started; 3 misjudged phi' signs)
ELLIPSOID_POLISH = 8  # Newton steps at the final segment point
_TINY = 1e-15  # guards divisions by norms that vanish only on measure-zero sets


def obstacle_supported(shape_b: Shape) -> bool:
    """The obstacle kinds served here (the robot side being a sphere or a capsule)."""
    return isinstance(shape_b, (Box, Cylinder, Ellipsoid))


def witness(shape_a: Sphere | Capsule, pos_a, rot_a, shape_b: Box | Cylinder | Ellipsoid, pos_b, rot_b):
    """(d, point_a, n): the signed distance, the closest point of A's core (world) and the unit
    normal from A to B, for a robot sphere/capsule A and an obstacle B."""
    point_sd = _point_distance(shape_b)
    local = rot_b.T @ (pos_a - pos_b)
    state = None
    if isinstance(shape_a, Capsule) and shape_a.length > 0:
        axis = shape_a.length * (rot_b.T @ rot_a[:, 2])
        start = local - 0.5 * axis
        s, state = _segment_minimiser(point_sd, start, axis, *SEGMENT_STEPS[type(shape_b)])
        local = start + s * axis
    value, gradient, _ = point_sd(local, state, polish=True)
    return value - shape_a.radius, pos_b + rot_b @ local, -(rot_b @ gradient)


def _segment_minimiser(point_sd, origin, axis, steps: int, bisect_every: int):
    """(s*, state): argmin over s in [0, 1] of sd_B(origin + s axis), the sign change of phi'(s),
    and the point distance's warm state there."""
    _, g0, t_state = point_sd(origin, None)
    _, g1, _ = point_sd(origin + axis, None)
    f_lo, f_hi = ca.dot(g0, axis), ca.dot(g1, axis)
    lo, hi = ca.SX(0), ca.SX(1)
    kept = ca.SX(0)  # +1: hi was kept by the last step, -1: lo was kept (Illinois halving)
    for step in range(steps):
        if bisect_every and step % bisect_every == bisect_every - 1:
            s = 0.5 * (lo + hi)
        else:
            gap = f_hi - f_lo
            s = ca.if_else(gap > _TINY, (lo * f_hi - hi * f_lo) / ca.fmax(gap, _TINY), 0.5 * (lo + hi))
            s = ca.fmin(ca.fmax(s, lo), hi)
        _, g, t_state = point_sd(origin + s * axis, t_state)
        f = ca.dot(g, axis)
        right = f > 0  # the minimiser is left of s
        f_lo_new = ca.if_else(right, ca.if_else(kept < 0, 0.5 * f_lo, f_lo), f)
        f_hi_new = ca.if_else(right, f, ca.if_else(kept > 0, 0.5 * f_hi, f_hi))
        kept = ca.if_else(right, -1, 1)
        lo, hi = ca.if_else(right, lo, s), ca.if_else(right, s, hi)
        f_lo, f_hi = f_lo_new, f_hi_new
    interior = ca.fmin(ca.fmax((lo * f_hi - hi * f_lo) / ca.fmax(f_hi - f_lo, _TINY), lo), hi)
    start_slope, end_slope = ca.dot(g0, axis), ca.dot(g1, axis)
    return ca.if_else(start_slope >= 0, 0, ca.if_else(end_slope <= 0, 1, interior)), t_state


def _point_distance(shape_b: Shape):
    """sd(y, state, polish) -> (value, unit gradient, state) in B's frame; state is the
    ellipsoid's Newton variable carried between calls (None elsewhere)."""
    if isinstance(shape_b, Box):
        half = [0.5 * float(e) for e in shape_b.size]
        return lambda y, state, polish=False: (*_box(y, half), None)
    if isinstance(shape_b, Cylinder):
        return lambda y, state, polish=False: (*_cylinder(y, float(shape_b.radius), 0.5 * float(shape_b.length)), None)
    if isinstance(shape_b, Ellipsoid):
        radii = [float(r) for r in shape_b.radii]
        return lambda y, state, polish=False: _ellipsoid(y, radii, state, ELLIPSOID_POLISH if polish else ELLIPSOID_STEPS)
    raise TypeError(f"no iterative distance for {type(shape_b).__name__}")


def _sign(x):
    return ca.if_else(x < 0, -1, 1)


def _outside_inside(excess: list, unit_dirs: list):
    """Combine per-extent excesses e_i (>0 outside along direction i) into sd and its gradient:
    outside |max(e, 0)| along the clamped offsets, inside the largest (least negative) e_i."""
    clipped = [ca.fmax(e, 0) for e in excess]
    outside_norm = ca.sqrt(sum(c * c for c in clipped))
    largest = excess[0]
    for e in excess[1:]:
        largest = ca.fmax(largest, e)
    grad_out = sum((c * u for c, u in zip(clipped, unit_dirs)), ca.SX.zeros(3, 1)) / ca.fmax(outside_norm, _TINY)
    grad_in = unit_dirs[-1]
    for e, u in zip(reversed(excess[:-1]), reversed(unit_dirs[:-1])):
        grad_in = ca.if_else(e >= largest, u, grad_in)
    outside = largest > 0
    return ca.if_else(outside, outside_norm, largest), ca.if_else(outside, grad_out, grad_in)


def _box(y, half: list[float]):
    excess = [ca.fabs(y[i]) - half[i] for i in range(3)]
    dirs = [_sign(y[i]) * ca.DM.eye(3)[:, i] for i in range(3)]
    return _outside_inside(excess, [ca.SX(d) for d in dirs])


def _cylinder(y, radius: float, half_length: float):
    rho = ca.sqrt(y[0] * y[0] + y[1] * y[1] + _TINY * _TINY)
    radial = ca.vertcat(y[0] / rho, y[1] / rho, 0)
    axial = ca.vertcat(0, 0, _sign(y[2]))
    return _outside_inside([rho - radius, ca.fabs(y[2]) - half_length], [radial, axial])


def _ellipsoid(y, radii: list[float], t, steps: int):
    """Closest-point Newton on H(t) = 1 outside, the scaled-norm bound inside (module docstring)."""
    a2 = [r * r for r in radii]
    z = [ca.fabs(y[i]) for i in range(3)]
    scaled = ca.sqrt(sum((z[i] / radii[i]) ** 2 for i in range(3)))
    # root >= a_k |y_k| - a_k^2 for each k (one term of the sum alone reaches 1 there), and > 0 outside
    lower = ca.fmax(0, ca.fmax(radii[0] * z[0] - a2[0], ca.fmax(radii[1] * z[1] - a2[1], radii[2] * z[2] - a2[2])))
    t = lower if t is None else ca.fmax(t, lower)
    for _ in range(steps):
        inv = [1 / (t + a2[i]) for i in range(3)]
        terms = [(radii[i] * z[i] * inv[i]) ** 2 for i in range(3)]
        total = ca.fmax(terms[0] + terms[1] + terms[2], _TINY)
        slope_sum = terms[0] * inv[0] + terms[1] * inv[1] + terms[2] * inv[2]
        h = 1 / ca.sqrt(total)
        t = ca.fmax(t - (h - 1) / ca.fmax(h * slope_sum / total, _TINY), lower)
    closest = ca.vertcat(*[a2[i] * y[i] / (t + a2[i]) for i in range(3)])
    offset = y - closest
    distance = ca.sqrt(ca.dot(offset, offset))
    grad_out = offset / ca.fmax(distance, _TINY)
    a_min = min(radii)
    inward = ca.vertcat(*[y[i] / a2[i] for i in range(3)])
    grad_in = a_min * inward / ca.fmax(scaled, _TINY)  # the bound's own gradient, of norm <= 1
    outside = scaled > 1
    value = ca.if_else(outside, distance, a_min * (scaled - 1))
    return value, ca.if_else(outside, grad_out, grad_in), t
