"""Convex shape primitives: one class per kind, one registry (SHAPES) that every user dispatches on.

Each class is the one place of its kind: its data, how a scenario file spells it (`kind`, read),
its coal geometry, its entry in the coal external's C shape table, and how it is drawn (outline
for 3-D plots, meshcat_parts for the HTML animation). Distance back-ends that have a closed or
fixed-iteration form say which classes they serve (csqp.geometry); coal serves every kind.
Conventions follow the scenario file: capsules and cylinders extend along their local z axis,
`length` is the full segment length (coal stores half of it), box `size` holds full edge lengths.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Protocol

import numpy as np


class FieldReader(Protocol):
    """What a shape needs from the scenario loader to read its fields (csqp.scenario's node)."""

    def number(self, key: str, default: Any = ..., positive: bool = False, nonneg: bool = False) -> float: ...
    def vector(self, key: str, length: int | None = None, default: Any = ..., positive: bool = False) -> np.ndarray: ...
    def raw(self, key: str, default: Any = ...) -> Any: ...
    def error(self, key: str, reason: str) -> Exception: ...


@dataclass(frozen=True)
class CoalEntry:
    """A shape's row in the coal external's table: the C ShapeKind, three dimensions, mesh points."""

    kind: str
    dims: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vertices: np.ndarray | None = None


def transform(rotation: np.ndarray, translation) -> np.ndarray:
    """The 4x4 homogeneous matrix of (rotation, translation)."""
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = rotation, translation
    return matrix


_ANGLE = np.linspace(0, 2 * np.pi, 25)
_CIRCLE = np.column_stack([np.cos(_ANGLE), np.sin(_ANGLE), np.zeros_like(_ANGLE)])
_Y_TO_Z = transform(np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]), np.zeros(3))  # meshcat cylinders lie along y


def _ellipsoid_outline(radii) -> list[np.ndarray]:
    rings = [_CIRCLE[:, [0, 1, 2]], _CIRCLE[:, [0, 2, 1]], _CIRCLE[:, [2, 0, 1]]]
    rings += [np.column_stack([np.sqrt(1 - z * z) * _CIRCLE[:, :2], np.full(len(_ANGLE), z)]) for z in (-0.6, 0.6)]
    return [ring * np.asarray(radii, dtype=float) for ring in rings]


def _tube_outline(radius: float, length: float) -> list[np.ndarray]:
    half = 0.5 * length
    lines = [radius * _CIRCLE + [0, 0, z] for z in (-half, half)]
    return lines + [np.array([[x, y, -half], [x, y, half]]) * [radius, radius, 1] for x, y in ((1, 0), (-1, 0), (0, 1), (0, -1))]


@dataclass(frozen=True)
class Sphere:
    kind: ClassVar[str] = "sphere"
    radius: float

    @classmethod
    def read(cls, fields: FieldReader) -> Sphere:
        return cls(fields.number("radius", positive=True))

    def to_coal(self):
        import coal

        return coal.Sphere(self.radius)

    def coal_entry(self) -> CoalEntry:
        return CoalEntry("CSQP_SPHERE", (self.radius, 0.0, 0.0))

    @property
    def bounding_radius(self) -> float:
        """The radius of the smallest sphere about the centre that contains it."""
        return float(self.radius)

    def outline(self) -> list[np.ndarray]:
        """Polylines (n, 3) in the shape's frame that sketch it in a 3-D plot."""
        return _ellipsoid_outline(np.full(3, self.radius))

    def meshcat_parts(self) -> list[tuple[object, np.ndarray]]:
        """meshcat geometries and their local placements that draw the shape."""
        import meshcat.geometry as g

        return [(g.Sphere(self.radius), np.eye(4))]


@dataclass(frozen=True)
class Capsule:
    """Segment of `length` along local z, centred at the origin, swept by a ball of `radius`."""

    kind: ClassVar[str] = "capsule"
    radius: float
    length: float

    @classmethod
    def read(cls, fields: FieldReader) -> Capsule:
        return cls(fields.number("radius", positive=True), fields.number("length", nonneg=True))

    def to_coal(self):
        import coal

        return coal.Capsule(self.radius, self.length)

    def coal_entry(self) -> CoalEntry:
        return CoalEntry("CSQP_CAPSULE", (self.radius, self.length, 0.0))

    @property
    def bounding_radius(self) -> float:
        """The radius of the smallest sphere about the centre that contains it."""
        return float(self.radius + 0.5 * self.length)

    def outline(self) -> list[np.ndarray]:
        return _tube_outline(self.radius, self.length)

    def meshcat_parts(self) -> list[tuple[object, np.ndarray]]:
        import meshcat.geometry as g

        half = 0.5 * self.length
        return [
            (g.Cylinder(self.length, self.radius), _Y_TO_Z),
            (g.Sphere(self.radius), transform(np.eye(3), [0, 0, half])),
            (g.Sphere(self.radius), transform(np.eye(3), [0, 0, -half])),
        ]


@dataclass(frozen=True)
class Cylinder:
    kind: ClassVar[str] = "cylinder"
    radius: float
    length: float

    @classmethod
    def read(cls, fields: FieldReader) -> Cylinder:
        return cls(fields.number("radius", positive=True), fields.number("length", positive=True))

    def to_coal(self):
        import coal

        return coal.Cylinder(self.radius, self.length)

    def coal_entry(self) -> CoalEntry:
        return CoalEntry("CSQP_CYLINDER", (self.radius, self.length, 0.0))

    @property
    def bounding_radius(self) -> float:
        """The radius of the smallest sphere about the centre that contains it."""
        return float(np.hypot(self.radius, 0.5 * self.length))

    def outline(self) -> list[np.ndarray]:
        return _tube_outline(self.radius, self.length)

    def meshcat_parts(self) -> list[tuple[object, np.ndarray]]:
        import meshcat.geometry as g

        return [(g.Cylinder(self.length, self.radius), _Y_TO_Z)]


@dataclass(frozen=True)
class Box:
    kind: ClassVar[str] = "box"
    size: tuple[float, float, float]

    @classmethod
    def read(cls, fields: FieldReader) -> Box:
        return cls(tuple(fields.vector("size", 3, positive=True)))

    def to_coal(self):
        import coal

        return coal.Box(*self.size)

    def coal_entry(self) -> CoalEntry:
        return CoalEntry("CSQP_BOX", tuple(self.size))

    @property
    def bounding_radius(self) -> float:
        """The radius of the smallest sphere about the centre that contains it."""
        return float(0.5 * np.linalg.norm(self.size))

    def outline(self) -> list[np.ndarray]:
        h = 0.5 * np.asarray(self.size, dtype=float)
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
        return [corners[[a, b]] for a in range(8) for b in range(a + 1, 8) if np.count_nonzero(corners[a] != corners[b]) == 1]

    def meshcat_parts(self) -> list[tuple[object, np.ndarray]]:
        import meshcat.geometry as g

        return [(g.Box(list(self.size)), np.eye(4))]


@dataclass(frozen=True)
class Ellipsoid:
    kind: ClassVar[str] = "ellipsoid"
    radii: tuple[float, float, float]

    @classmethod
    def read(cls, fields: FieldReader) -> Ellipsoid:
        return cls(tuple(fields.vector("radii", 3, positive=True)))

    def to_coal(self):
        import coal

        return coal.Ellipsoid(*self.radii)

    def coal_entry(self) -> CoalEntry:
        return CoalEntry("CSQP_ELLIPSOID", tuple(self.radii))

    @property
    def bounding_radius(self) -> float:
        """The radius of the smallest sphere about the centre that contains it."""
        return float(max(self.radii))

    def outline(self) -> list[np.ndarray]:
        return _ellipsoid_outline(self.radii)

    def meshcat_parts(self) -> list[tuple[object, np.ndarray]]:
        import meshcat.geometry as g

        return [(g.Ellipsoid(list(self.radii)), np.eye(4))]


@dataclass(frozen=True)
class ConvexMesh:
    """The convex hull of `vertices` (n, 3), n >= 4."""

    kind: ClassVar[str] = "convex_mesh"
    vertices: np.ndarray = field(repr=False)

    @classmethod
    def read(cls, fields: FieldReader) -> ConvexMesh:
        try:
            vertices = np.asarray(fields.raw("vertices"), dtype=float)
        except (TypeError, ValueError):
            raise fields.error("vertices", "expected a list of [x, y, z] points") from None
        if vertices.ndim != 2 or vertices.shape[1] != 3 or vertices.shape[0] < 4:
            raise fields.error("vertices", f"expected at least 4 points of 3 numbers, got shape {vertices.shape}")
        if not np.all(np.isfinite(vertices)):
            raise fields.error("vertices", "must be finite (found NaN or inf)")
        return cls(vertices)

    def to_coal(self, triangles: bool = False):
        """The hull as coal geometry; with `triangles` its faces too (for drawing)."""
        import coal

        points = coal.StdVec_Vec3s()
        for vertex in np.asarray(self.vertices, dtype=float):
            points.append(vertex)
        return coal.Convex.convexHull(points, triangles, None)

    def coal_entry(self) -> CoalEntry:
        return CoalEntry("CSQP_CONVEX", vertices=np.asarray(self.vertices, dtype=float).reshape(-1, 3))

    def outline(self) -> list[np.ndarray]:
        vertices = np.asarray(self.vertices, dtype=float)  # its points, closed
        return [np.vstack([vertices, vertices[:1]])]

    def meshcat_parts(self) -> list[tuple[object, np.ndarray]]:
        import meshcat.geometry as g

        hull = self.to_coal(triangles=True)
        faces = [[hull.polygons(k)[i] for i in range(3)] for k in range(hull.num_polygons)]
        return [(g.TriangularMeshGeometry(np.asarray(hull.points()), np.asarray(faces)), np.eye(4))]


Shape = Sphere | Capsule | Cylinder | Box | Ellipsoid | ConvexMesh
SHAPES: dict[str, type[Shape]] = {cls.kind: cls for cls in (Sphere, Capsule, Cylinder, Box, Ellipsoid, ConvexMesh)}


def shape_fields(kind: type[Shape]) -> dict[str, int]:
    """A kind's scenario fields and how many numbers each holds (3 for a vector; 0 for a point list)."""
    counts = {"float": 1, "tuple[float, float, float]": 3}
    return {f.name: counts.get(str(f.type), 0) for f in fields(kind)}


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
