"""Tight enclosing capsules of point sets: the robot's collision model from its URDF geometry.

A capsule (segment of length L along a unit axis a, swept by a ball of radius r) contains a point
p exactly when the point's distance to the segment is <= r. For a fixed axis line and radius
r >= the largest distance rho_i of a point to the line, point i is inside when its coordinate
t_i along the axis lies in [lo - s_i, hi + s_i] with s_i = sqrt(r^2 - rho_i^2); so the shortest
segment is hi = max(t_i - s_i), lo = min(t_i + s_i), L = max(0, hi - lo), and the volume
pi r^2 L + 4/3 pi r^3 is a function of r alone, minimised by a scan refined around its best.
The axis line (direction and offset, four numbers) is then optimised by Nelder-Mead from each
principal axis of the points; containment holds by construction for every candidate, so the
optimiser only trades volume. Only the convex hull's vertices matter (a capsule is convex).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RADIUS_SCAN = 24  # radii tried between rho_max and RADIUS_SPAN * rho_max, then around the best
RADIUS_SPAN = 4.0
RADIUS_REFINEMENTS = 3
MARGIN = 1e-6  # m added to the radius: containment survives rounding


@dataclass(frozen=True)
class FittedCapsule:
    """A capsule in the points' frame: centre, unit axis, radius, segment length, and how much
    larger it is than the points' convex hull (volume ratio - 1)."""

    center: np.ndarray
    axis: np.ndarray
    radius: float
    length: float
    excess_volume: float

    @property
    def volume(self) -> float:
        return capsule_volume(self.radius, self.length)

    def rotation(self) -> np.ndarray:
        """A rotation whose z column is the axis (capsules are symmetric about it)."""
        z = self.axis / np.linalg.norm(self.axis)
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        return np.column_stack([x, np.cross(z, x), z])


def capsule_volume(radius: float, length: float) -> float:
    return math.pi * radius**2 * length + 4.0 / 3.0 * math.pi * radius**3


def distance_to_segment(points: np.ndarray, center: np.ndarray, axis: np.ndarray, length: float) -> np.ndarray:
    """Distance of each point to the capsule's core segment."""
    t = np.clip((points - center) @ axis, -length / 2, length / 2)
    return np.linalg.norm(points - center - t[:, None] * axis, axis=1)


def hull_points(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The convex hull's vertices and volume (the points themselves and 0 if they are flat)."""
    from scipy.spatial import ConvexHull, QhullError

    points = np.unique(np.asarray(points, dtype=float), axis=0)
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        return points, 0.0
    return points[hull.vertices], float(hull.volume)


def _segments(t: np.ndarray, rho: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shortest segment [lo, hi] along the axis covering every point, for each radius."""
    reach = np.sqrt(np.maximum(radii[:, None] ** 2 - rho[None, :] ** 2, 0.0))
    hi, lo = np.max(t - reach, axis=1), np.min(t + reach, axis=1)
    middle = (lo + hi) / 2
    return np.where(hi > lo, lo, middle), np.where(hi > lo, hi, middle)


def _best_radius(t: np.ndarray, rho: np.ndarray) -> tuple[float, float, float, float]:
    """(volume, radius, segment centre along the axis, length) of the smallest capsule on this
    axis line: a scan of radii, refined twice around its best value."""
    low, high = max(float(np.max(rho)), 1e-9), RADIUS_SPAN * max(float(np.max(rho)), 1e-9)
    for _ in range(RADIUS_REFINEMENTS):
        radii = np.linspace(low, high, RADIUS_SCAN)
        lo, hi = _segments(t, rho, radii)
        volumes = np.pi * radii**2 * (hi - lo) + 4.0 / 3.0 * np.pi * radii**3
        k = int(np.argmin(volumes))
        low, high = radii[max(k - 1, 0)], radii[min(k + 1, RADIUS_SCAN - 1)]
    return float(volumes[k]), float(radii[k]), float((lo[k] + hi[k]) / 2), float(hi[k] - lo[k])


def _axis_from(angles: np.ndarray) -> np.ndarray:
    theta, phi = angles
    return np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)])


def _line_frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def _evaluate(parameters: np.ndarray, points: np.ndarray, origin: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, float, float]:
    """Volume, centre, axis, radius and length of the best capsule on the line given by
    (theta, phi, offset_1, offset_2): direction in spherical angles, offset across it from `origin`."""
    axis = _axis_from(parameters[:2])
    e1, e2 = _line_frame(axis)
    base = origin + parameters[2] * e1 + parameters[3] * e2
    relative = points - base
    t = relative @ axis
    rho = np.linalg.norm(relative - t[:, None] * axis, axis=1)
    volume, radius, middle, length = _best_radius(t, rho)
    return volume, base + middle * axis, axis, radius, length


def fit_capsule(points: np.ndarray) -> FittedCapsule:
    """The smallest-volume capsule found that contains every point (and so their convex hull)."""
    from scipy.optimize import minimize  # imported here: at module import it cost every csqp command 0.6 s

    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 or not np.all(np.isfinite(points)):
        raise ValueError(f"expected finite points of shape (n, 3), got {points.shape}")
    vertices, hull_volume = hull_points(points)
    origin = vertices.mean(axis=0)
    _, _, principal = np.linalg.svd(vertices - origin, full_matrices=False) if len(vertices) > 1 else (None, None, np.eye(3))
    best = None
    for direction in principal:
        theta = math.acos(float(np.clip(direction[2], -1.0, 1.0)))
        start = np.array([theta, math.atan2(direction[1], direction[0]), 0.0, 0.0])
        result = minimize(
            lambda z: _evaluate(z, vertices, origin)[0], start, method="Nelder-Mead", options={"xatol": 1e-5, "fatol": 1e-10, "maxiter": 400}
        )
        candidate = _evaluate(result.x, vertices, origin)
        if best is None or candidate[0] < best[0]:
            best = candidate
    _, center, axis, radius, length = best
    radius += MARGIN
    excess = capsule_volume(radius, length) / hull_volume - 1.0 if hull_volume > 0 else math.inf
    return FittedCapsule(center, axis, radius, length, excess)
