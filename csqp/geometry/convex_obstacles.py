"""Signed distance from a robot sphere or capsule to a box, cylinder or ellipsoid, as CasADi SX.

A capsule is a segment swept by a ball, so its distance to a convex obstacle B is
min over the segment of sd_B(point) minus the radius, with sd_B the point's signed distance to B.
Along the segment, phi(s) = sd_B(start + s axis) is unimodal (convex for the exact sd of a convex
set), so its minimiser is the root of phi'(s) = grad sd_B . axis, which changes sign once on
[0, 1]: a fixed number of bracketing secant steps (Illinois, with bisections for the box and the
cylinder) finds it, and a clamp handles minima at the ends. Only the slope is evaluated on the
way. Every iteration is straight-line SX (fmin, fmax, copysign, if_else), so the expressions
generate to branch-free C and run in the SIMD lanes of the node functions like the
sphere/capsule closed forms, with no coal call (and no allocation) in the solver.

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

The value is exact (to the iterations' convergence, 1e-8 m) whenever the shapes are separated,
i.e. wherever a constraint d >= eps > 0 is active. When they penetrate it is negative, continuous
and never below coal's penetration depth (it measures the deepest segment point, not the
translation that separates the shapes): a correct sign and a usable gradient, not EPA's depth.
Inside a box or cylinder the deepest point sits on a kink of sd_B where two faces tie (phi' is a
step function there: the search finds it to 1e-4 m), and dd/dq is one face's one-sided
derivative (a subgradient).

The witness data are those of the closed forms: `point_a` (the segment point, moving with the
capsule) and the unit normal n from A to B (minus grad sd_B), so dd/dq = -n^T J(point_a) holds by
the envelope theorem, as for the sphere/capsule pairs.
"""

from __future__ import annotations

import casadi as ca

from csqp.shapes import Box, Capsule, Cylinder, Ellipsoid, Shape, Sphere

# (bracketing steps on phi'(s) over [0, 1], a bisection every n-th step or 0 for none), per kind:
# measured on 24000 random capsule poses per shape against 5x the steps, the value converges to
# 1e-8 m (box, cylinder; fewer steps leave 1e-6 m errors near the kinks: 16 cylinder steps on
# close poses, 20 box steps); for the ellipsoids (three shapes x sphere / capsule, 3000 poses each,
# against 60 segment / 20 Newton / 40 polish steps) 8 / 4 / 6 steps give 3.3e-10 m and normals to
# 4e-5 at 2.66k SX instructions per capsule pair, where 12 / 4 / 8 gave 2e-16 at 3.68k (7 segment
# steps: 4e-7 m; 5 polish steps: 2e-7 m). phi' of the box and the cylinder has kinks where
# the nearest feature changes (face, edge, rim), where Illinois alone slows down; the bisections
# bound those cases. Where phi is nearly flat (a segment parallel to a face) the minimiser is
# ill-conditioned and the normal only ~1e-3 accurate, which the value and dd/dq do not see (the
# gradient's error is of the order of phi' there).
SEGMENT_STEPS = {Box: (24, 3), Cylinder: (24, 3), Ellipsoid: (8, 0)}
ELLIPSOID_STEPS = 4  # Newton steps on H per segment step (warm-started; 3 misjudged phi' signs)
ELLIPSOID_POLISH = 6  # Newton steps at the final segment point
_TINY = 1e-15  # guards divisions by norms that vanish only on measure-zero sets


def obstacle_supported(shape_b: Shape) -> bool:
    """The obstacle kinds served here (the robot side being a sphere or a capsule)."""
    return type(shape_b) in _POINT_DISTANCES


def witness(shape_a: Sphere | Capsule, pos_a, rot_a, shape_b: Box | Cylinder | Ellipsoid, pos_b, rot_b):
    """(d, point_a, n): the signed distance, the closest point of A's core (world) and the unit
    normal from A to B, for a robot sphere/capsule A and an obstacle B."""
    obstacle = _point_distance(shape_b)
    local = rot_b.T @ (pos_a - pos_b)
    state = None
    if isinstance(shape_a, Capsule) and shape_a.length > 0:
        axis = shape_a.length * (rot_b.T @ rot_a[:, 2])
        start = local - 0.5 * axis
        s, state = _segment_minimiser(obstacle, start, axis, *SEGMENT_STEPS[type(shape_b)])
        local = start + s * axis
    value, gradient = obstacle.full(local, state)
    return value - shape_a.radius, pos_b + rot_b @ local, -(rot_b @ gradient)


def _segment_minimiser(obstacle, origin, axis, steps: int, bisect_every: int):
    """(s*, state): argmin over s in [0, 1] of sd_B(origin + s axis), the sign change of phi'(s),
    and the point distance's warm state there. Only the slope phi' is evaluated on the way."""
    start_slope, state = obstacle.slope(origin, axis, None)
    end_slope, _ = obstacle.slope(origin + axis, axis, None)
    f_lo, f_hi = start_slope, end_slope
    lo, hi = ca.SX(0), ca.SX(1)
    kept = ca.SX(0)  # +1: hi was kept by the last step, -1: lo was kept (Illinois halving)
    for step in range(steps):
        if bisect_every and step % bisect_every == bisect_every - 1:
            s = 0.5 * (lo + hi)
        else:
            gap = f_hi - f_lo
            s = ca.if_else(gap > _TINY, (lo * f_hi - hi * f_lo) / ca.fmax(gap, _TINY), 0.5 * (lo + hi))
            s = ca.fmin(ca.fmax(s, lo), hi)
        f, state = obstacle.slope(origin + s * axis, axis, state)
        right = f > 0  # the minimiser is left of s
        f_lo_new = ca.if_else(right, ca.if_else(kept < 0, 0.5 * f_lo, f_lo), f)
        f_hi_new = ca.if_else(right, f, ca.if_else(kept > 0, 0.5 * f_hi, f_hi))
        kept = ca.if_else(right, -1, 1)
        lo, hi = ca.if_else(right, lo, s), ca.if_else(right, s, hi)
        f_lo, f_hi = f_lo_new, f_hi_new
    interior = ca.fmin(ca.fmax((lo * f_hi - hi * f_lo) / ca.fmax(f_hi - f_lo, _TINY), lo), hi)
    return ca.if_else(start_slope >= 0, 0, ca.if_else(end_slope <= 0, 1, interior)), state


class _Box:
    """sd(y) = |y - clamp(y)| outside, max_i (|y_i| - h_i) inside (exact)."""

    def __init__(self, shape: Box):
        self.half = [0.5 * float(e) for e in shape.size]

    def _parts(self, y):
        excess = [ca.fabs(y[i]) - self.half[i] for i in range(3)]
        offset = [y[i] - ca.fmin(ca.fmax(y[i], -self.half[i]), self.half[i]) for i in range(3)]
        largest = ca.fmax(excess[0], ca.fmax(excess[1], excess[2]))
        return excess, offset, largest

    @staticmethod
    def _face(excess, largest, candidates):
        """The candidate of the face with the largest excess (the nearest face from inside)."""
        return ca.if_else(excess[0] >= largest, candidates[0], ca.if_else(excess[1] >= largest, candidates[1], candidates[2]))

    def slope(self, y, u, state):
        excess, offset, largest = self._parts(y)
        norm = ca.sqrt(ca.fmax(offset[0] * offset[0] + offset[1] * offset[1] + offset[2] * offset[2], _TINY * _TINY))
        outside = (offset[0] * u[0] + offset[1] * u[1] + offset[2] * u[2]) / norm
        inside = self._face(excess, largest, [u[i] * ca.copysign(1, y[i]) for i in range(3)])
        return ca.if_else(largest > 0, outside, inside), state

    def full(self, y, state):
        excess, offset, largest = self._parts(y)
        offset = ca.vertcat(*offset)
        norm = ca.sqrt(ca.fmax(ca.dot(offset, offset), _TINY * _TINY))
        signs = [ca.copysign(1, y[i]) for i in range(3)]  # inside: the nearest face's outward axis
        inside = ca.vertcat(*[self._face(excess, largest, [signs[i] if k == i else 0 for k in range(3)]) for i in range(3)])
        outside = largest > 0
        return ca.if_else(outside, norm, largest), ca.if_else(outside, offset / norm, inside)


class _Cylinder:
    """Radial and axial extents: the box's rule on (rho - R, |z| - h), exact."""

    def __init__(self, shape: Cylinder):
        self.radius, self.half_length = float(shape.radius), 0.5 * float(shape.length)

    def _parts(self, y):
        rho = ca.sqrt(y[0] * y[0] + y[1] * y[1] + _TINY * _TINY)
        radial, axial = rho - self.radius, ca.fabs(y[2]) - self.half_length
        off_r, off_z = ca.fmax(radial, 0), ca.fmax(axial, 0)
        norm = ca.sqrt(ca.fmax(off_r * off_r + off_z * off_z, _TINY * _TINY))
        return rho, radial, axial, off_r, off_z, norm

    def slope(self, y, u, state):
        rho, radial, axial, off_r, off_z, norm = self._parts(y)
        radial_slope = (y[0] * u[0] + y[1] * u[1]) / rho
        axial_slope = u[2] * ca.copysign(1, y[2])
        outside = (off_r * radial_slope + off_z * axial_slope) / norm
        inside = ca.if_else(radial >= axial, radial_slope, axial_slope)
        return ca.if_else(ca.fmax(radial, axial) > 0, outside, inside), state

    def full(self, y, state):
        rho, radial, axial, off_r, off_z, norm = self._parts(y)
        radial_dir = ca.vertcat(y[0] / rho, y[1] / rho, 0)
        axial_dir = ca.vertcat(0, 0, ca.copysign(1, y[2]))
        largest = ca.fmax(radial, axial)
        outside = largest > 0
        gradient = ca.if_else(outside, (off_r * radial_dir + off_z * axial_dir) / norm, ca.if_else(radial >= axial, radial_dir, axial_dir))
        return ca.if_else(outside, norm, largest), gradient


class _Ellipsoid:
    """Closest-point Newton on H(t) = 1 outside, the scaled-norm bound inside (module docstring)."""

    def __init__(self, shape: Ellipsoid):
        self.radii = [float(r) for r in shape.radii]
        self.a2 = [r * r for r in self.radii]

    def _closest(self, y, t, steps: int):
        """(closest surface point, t) after `steps` Newton steps on H from max(t, lower bound).

        With T = sum_i (a_i z_i / (t + a_i^2))^2 and S = sum_i (...)^2 / (t + a_i^2), H = T^(-1/2)
        and the Newton step on H - 1 is (1 - sqrt(T)) T / S: one division for the three
        reciprocals (through their product), one for the step, one square root."""
        radii, a2 = self.radii, self.a2
        z = [ca.fabs(y[i]) for i in range(3)]
        # root >= a_k |y_k| - a_k^2 for each k (that term alone reaches 1 there), and > 0 outside
        lower = ca.fmax(0, ca.fmax(radii[0] * z[0] - a2[0], ca.fmax(radii[1] * z[1] - a2[1], radii[2] * z[2] - a2[2])))
        t = lower if t is None else ca.fmax(t, lower)
        az = [radii[i] * z[i] for i in range(3)]
        for _ in range(steps):
            d = [t + a2[i] for i in range(3)]
            pair = d[1] * d[2]
            reciprocal = 1 / (d[0] * pair)
            inv = [pair * reciprocal, d[0] * d[2] * reciprocal, d[0] * d[1] * reciprocal]
            terms = [(az[i] * inv[i]) ** 2 for i in range(3)]
            total = terms[0] + terms[1] + terms[2]
            weighted = terms[0] * inv[0] + terms[1] * inv[1] + terms[2] * inv[2]
            t = ca.fmax(t - (1 - ca.sqrt(total)) * total / ca.fmax(weighted, _TINY), lower)
        return ca.vertcat(*[a2[i] * y[i] / (t + a2[i]) for i in range(3)]), t

    def _inside(self, y):
        """(a_min (|y/a| - 1), its gradient) and whether y is outside."""
        scaled = ca.sqrt(sum((y[i] / self.radii[i]) ** 2 for i in range(3)))
        a_min = min(self.radii)
        gradient = a_min * ca.vertcat(*[y[i] / self.a2[i] for i in range(3)]) / ca.fmax(scaled, _TINY)  # norm <= 1
        return a_min * (scaled - 1), gradient, scaled > 1

    def slope(self, y, u, state):
        closest, state = self._closest(y, state, ELLIPSOID_STEPS)
        offset = y - closest
        outside_slope = ca.dot(offset, u) / ca.sqrt(ca.fmax(ca.dot(offset, offset), _TINY * _TINY))
        _, inside_gradient, outside = self._inside(y)
        return ca.if_else(outside, outside_slope, ca.dot(inside_gradient, u)), state

    def full(self, y, state):
        closest, _ = self._closest(y, state, ELLIPSOID_POLISH)
        offset = y - closest
        distance = ca.sqrt(ca.fmax(ca.dot(offset, offset), _TINY * _TINY))
        inside_value, inside_gradient, outside = self._inside(y)
        return ca.if_else(outside, distance, inside_value), ca.if_else(outside, offset / distance, inside_gradient)


_POINT_DISTANCES = {Box: _Box, Cylinder: _Cylinder, Ellipsoid: _Ellipsoid}  # the obstacle kinds served here


def _point_distance(shape_b: Shape):
    """The obstacle's point distance: slope(y, u, state) -> (grad sd . u, state) for the segment
    search, full(y, state) -> (sd, grad sd) at its end; state is the ellipsoid's warm Newton
    variable (None elsewhere)."""
    model = _POINT_DISTANCES.get(type(shape_b))
    if model is None:
        raise TypeError(f"no iterative distance for {type(shape_b).__name__}")
    return model(shape_b)
