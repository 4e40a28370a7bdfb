"""The robot's collision capsules from its URDF collision geometry, when a scenario gives none.

Per link that moves: a lone sphere, cylinder or capsule becomes a capsule directly (a cylinder's
capsule adds its end caps, so it contains it); anything else (meshes, boxes, several shapes on
one link) gets one fitted capsule enclosing all of the link's geometry (csqp.capsule_fit). Links
fixed to the world (the base, or links behind locked joints only) get none: their distance to an
obstacle does not depend on q. Capsules come distal first, the priority order in which a
scenario's first K pairs are taken. Fits are cached on disk by the hash of their points (the
fit is deterministic), because a mesh takes about a second.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from csqp.capsule_fit import FittedCapsule, fit_capsule, hull_points
from csqp.robot_source import load_files, lock
from csqp.shapes import Capsule, matrix_to_rpy

POLYGON_SIDES = 32  # circles are replaced by their circumscribed polygons (they contain them)
BALL_POINTS = 200  # and balls by polyhedra around them
FIT_VERSION = 1  # part of the cache key: bump when the fitter's result changes


@dataclass(frozen=True)
class RobotCapsule:
    """A capsule attached to a robot frame: placement in the frame (its segment along local z)."""

    name: str
    frame: str
    translation: np.ndarray
    rpy: np.ndarray
    radius: float
    length: float

    @property
    def shape(self) -> Capsule:
        return Capsule(self.radius, self.length)


@dataclass(frozen=True)
class CapsuleFit:
    """One capsule made from a link's collision geometry, with how it was made and how loose it is."""

    capsule: RobotCapsule
    source: str  # "sphere", "cylinder", "capsule" (converted) or "fit"
    excess_volume: float  # capsule volume / convex hull volume - 1 (0 for conversions)


def _circle(radius: float, z: float) -> np.ndarray:
    """Vertices of the regular polygon circumscribed about a circle of the z = const plane."""
    angles = np.arange(POLYGON_SIDES) * 2 * math.pi / POLYGON_SIDES
    r = radius / math.cos(math.pi / POLYGON_SIDES)
    return np.column_stack([r * np.cos(angles), r * np.sin(angles), np.full(POLYGON_SIDES, z)])


def _ball(radius: float, center_z: float = 0.0) -> np.ndarray:
    """Points whose convex hull contains the ball: a Fibonacci sphere scaled so that its hull's
    inradius (the distance from the centre to the nearest facet) is the radius."""
    from scipy.spatial import ConvexHull

    k = np.arange(BALL_POINTS) + 0.5
    z = 1 - 2 * k / BALL_POINTS
    angle = math.pi * (1 + math.sqrt(5)) * k
    points = np.column_stack([np.sqrt(1 - z**2) * np.cos(angle), np.sqrt(1 - z**2) * np.sin(angle), z])
    inradius = float(np.min(-ConvexHull(points).equations[:, 3]))
    return points * (radius / inradius) + np.array([0.0, 0.0, center_z])


def geometry_points(geometry) -> np.ndarray:
    """Points in the geometry's frame whose convex hull contains the geometry."""
    if isinstance(geometry, coal.Box):
        half = np.asarray(geometry.halfSide, dtype=float)
        return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    if isinstance(geometry, coal.Cylinder):
        return np.vstack([_circle(geometry.radius, -geometry.halfLength), _circle(geometry.radius, geometry.halfLength)])
    if isinstance(geometry, coal.Capsule):
        return np.vstack([_ball(geometry.radius, -geometry.halfLength), _ball(geometry.radius, geometry.halfLength)])
    if isinstance(geometry, coal.Sphere):
        return _ball(geometry.radius)
    if hasattr(geometry, "vertices"):  # BVH meshes and convex meshes, scaled at load time
        return np.asarray(geometry.vertices(), dtype=float).reshape(-1, 3)
    raise ValueError(f"collision geometry {type(geometry).__name__} cannot be enclosed in a capsule")


def _direct(geometry) -> tuple[str, float, float] | None:
    """(kind, radius, length) of a lone primitive that maps onto a capsule without fitting."""
    if isinstance(geometry, coal.Sphere):
        return "sphere", float(geometry.radius), 0.0
    if isinstance(geometry, (coal.Cylinder, coal.Capsule)):
        kind = "cylinder" if isinstance(geometry, coal.Cylinder) else "capsule"
        return kind, float(geometry.radius), 2.0 * float(geometry.halfLength)
    return None


def _cache_dir() -> Path:
    return Path(os.environ.get("CSQP_CACHE_DIR", Path.home() / ".cache" / "csqp")) / "capsule_fits"


_FITS_BY_POINTS: dict[str, FittedCapsule] = {}  # this process's fits, keyed by the raw points


def cached_fit(points: np.ndarray) -> FittedCapsule:
    """fit_capsule(points), read from / written to the on-disk cache keyed by the hull's bytes;
    within a process by the points' own bytes, which skips the hull (~15 ms a link) when the same
    robot is loaded again (campaigns, every scenario of one robot)."""
    points_key = hashlib.sha256(np.ascontiguousarray(points, dtype=float).tobytes()).hexdigest()
    if points_key not in _FITS_BY_POINTS:
        _FITS_BY_POINTS[points_key] = _disk_cached_fit(points)
    fit = _FITS_BY_POINTS[points_key]
    return dataclasses.replace(fit, center=fit.center.copy(), axis=fit.axis.copy())  # the cache's own stay untouched


def _disk_cached_fit(points: np.ndarray) -> FittedCapsule:
    vertices, _ = hull_points(points)
    key = hashlib.sha256(np.ascontiguousarray(np.round(vertices, 12)).tobytes() + f"v{FIT_VERSION}".encode()).hexdigest()[:32]
    path = _cache_dir() / f"{key}.json"
    try:
        data = json.loads(path.read_text())
        return FittedCapsule(np.array(data["center"]), np.array(data["axis"]), data["radius"], data["length"], data["excess_volume"])
    except (OSError, ValueError, KeyError):
        pass
    fit = fit_capsule(vertices)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        record = {"center": fit.center.tolist(), "axis": fit.axis.tolist(), "radius": fit.radius, "length": fit.length, "excess_volume": fit.excess_volume}
        path.write_text(json.dumps(record))
    except OSError:  # a read-only home only costs the refit next time
        pass
    return fit


def model_capsules(model: pin.Model, collision: pin.GeometryModel, moving_frames: set[str], progress=None) -> list[CapsuleFit]:
    """One capsule per moving link with collision geometry, in link frames, distal first.

    `model` is the model the geometry was built for (placements relative to its joints);
    `moving_frames` the link frames whose pose depends on the unlocked joints."""
    by_frame: dict[int, list] = {}
    for go in collision.geometryObjects:
        by_frame.setdefault(go.parentFrame, []).append(go)
    depth = {}
    for frame_id in by_frame:
        joint, n = model.frames[frame_id].parentJoint, 0
        while joint > 0:
            joint, n = model.parents[joint], n + 1
        depth[frame_id] = n
    out = []
    for frame_id in sorted(by_frame, key=lambda f: (-depth[f], f)):
        frame = model.frames[frame_id]
        if frame.name not in moving_frames:
            continue
        if progress:
            progress(frame.name)
        objects = by_frame[frame_id]
        in_frame = [frame.placement.actInv(go.placement) for go in objects]  # geometry pose in the link frame
        direct = _direct(objects[0].geometry) if len(objects) == 1 else None
        name = f"{frame.name}_cap"
        if direct is not None:
            kind, radius, length = direct
            placement = in_frame[0]
            capsule = RobotCapsule(name, frame.name, placement.translation.copy(), matrix_to_rpy(placement.rotation), radius, length)
            out.append(CapsuleFit(capsule, kind, 0.0))
            continue
        points = np.vstack([(m.rotation @ geometry_points(go.geometry).T).T + m.translation for m, go in zip(in_frame, objects)])
        fit = cached_fit(points)
        capsule = RobotCapsule(name, frame.name, fit.center, matrix_to_rpy(fit.rotation()), fit.radius, fit.length)
        out.append(CapsuleFit(capsule, "fit", fit.excess_volume))
    return out


def fitted_capsules(urdf: Path, srdf: Path | None, locked_joints: dict[str, float], progress=None) -> list[CapsuleFit]:
    """Capsules of every moving link of the robot with these joints locked (raises
    csqp.robot_source.RobotSourceError naming the field at fault)."""
    model, collision = lock(load_files(urdf, srdf), locked_joints)
    moving = {frame.name for frame in model.frames if frame.parentJoint > 0}
    return model_capsules(model, collision, moving, progress)
