"""Clearance of the robot's URDF collision geometry (not its capsules) to the obstacles.

The controller and the simulator's 1 kHz distances use the capsules; this is the independent
check against the geometry the URDF gives: every collision object of a moving link (meshes as
their convex hulls, so the value is a lower bound of the mesh's own distance, exact for convex
meshes and primitives) against every obstacle, with coal, on logged samples. Fitted capsules
contain the meshes, so there it can only be larger than the capsules' figure; hand-made capsules
(the Panda's) may leave parts of the real robot outside, and this is where it shows.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from csqp.robot import Robot
from csqp.scenario import Scenario
from csqp.shapes import ConvexMesh


def _hulls(robot: Robot) -> list[tuple[int, object]]:
    """(geometry index, coal geometry) of every moving link's collision object, meshes as hulls."""
    out = []
    for index, go in enumerate(robot.collision.geometryObjects):
        if robot.model.frames[go.parentFrame].parentJoint == 0:
            continue
        geometry = go.geometry
        if hasattr(geometry, "buildConvexHull") and not isinstance(geometry, coal.ConvexBase):
            geometry = ConvexMesh(np.asarray(geometry.vertices(), dtype=float)).to_coal()
        out.append((index, geometry))
    return out


def mesh_distances(robot: Robot, scenario: Scenario, q: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(samples,) smallest distance of the moving links' collision geometry to any obstacle, for
    configurations q (samples, nq) and obstacle poses (samples, n_obstacles, 12)."""
    model, collision = robot.model, robot.collision
    data, geometry_data = model.createData(), collision.createData()
    obstacles = [o.shape.to_coal() for o in scenario.obstacles]
    request, hulls = coal.DistanceRequest(), _hulls(robot)
    out = np.empty(len(q))
    for k, (qk, pose) in enumerate(zip(q, poses)):
        pin.forwardKinematics(model, data, qk)
        pin.updateGeometryPlacements(model, data, collision, geometry_data)
        obstacle_tf = [coal.Transform3s(p[3:].reshape(3, 3, order="F"), p[:3]) for p in pose]
        best = np.inf
        for index, geometry in hulls:
            M = geometry_data.oMg[index]
            tf = coal.Transform3s(M.rotation, M.translation)
            for shape, otf in zip(obstacles, obstacle_tf):
                best = min(best, coal.distance(geometry, tf, shape, otf, request, coal.DistanceResult()))
        out[k] = best
    return out
