"""Convex shape primitives shared by the scenario loader, the geometry back-ends and the simulator.

Pure data: each shape knows its dimensions and how to become a coal geometry. Conventions follow
the scenario file: capsules and cylinders extend along their local z axis, `length` is the full
segment length (coal stores half of it), box `size` holds full edge lengths.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Sphere:
    radius: float

    def to_coal(self):
        import coal

        return coal.Sphere(self.radius)


@dataclass(frozen=True)
class Capsule:
    """Segment of `length` along local z, centred at the origin, swept by a ball of `radius`."""

    radius: float
    length: float

    def to_coal(self):
        import coal

        return coal.Capsule(self.radius, self.length)


@dataclass(frozen=True)
class Cylinder:
    radius: float
    length: float

    def to_coal(self):
        import coal

        return coal.Cylinder(self.radius, self.length)


@dataclass(frozen=True)
class Box:
    size: tuple[float, float, float]

    def to_coal(self):
        import coal

        return coal.Box(*self.size)


@dataclass(frozen=True)
class Ellipsoid:
    radii: tuple[float, float, float]

    def to_coal(self):
        import coal

        return coal.Ellipsoid(*self.radii)


@dataclass(frozen=True)
class ConvexMesh:
    vertices: np.ndarray = field(repr=False)

    def to_coal(self):
        import coal

        points = coal.StdVec_Vec3s()
        for vertex in np.asarray(self.vertices, dtype=float):
            points.append(vertex)
        return coal.Convex.convexHull(points, False, None)


Shape = Sphere | Capsule | Cylinder | Box | Ellipsoid | ConvexMesh


def rpy_to_matrix(rpy) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), the scenario (and pinocchio.rpy) convention."""
    roll, pitch, yaw = (float(a) for a in rpy)
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def matrix_to_rpy(rotation) -> np.ndarray:
    """(roll, pitch, yaw) with rpy_to_matrix(rpy) == rotation (pitch in [-pi/2, pi/2])."""
    r = np.asarray(rotation, dtype=float)
    pitch = np.arctan2(-r[2, 0], np.hypot(r[0, 0], r[1, 0]))
    if np.hypot(r[0, 0], r[1, 0]) < 1e-12:  # gimbal lock: yaw is free, put it all in roll
        return np.array([np.arctan2(-r[1, 2], r[1, 1]), pitch, 0.0])
    return np.array([np.arctan2(r[2, 1], r[2, 2]), pitch, np.arctan2(r[1, 0], r[0, 0])])
