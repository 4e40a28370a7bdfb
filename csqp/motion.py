"""Obstacle motion laws and the 12-number pose layout shared by the OCP, the MPC and the simulator."""

from __future__ import annotations

import math

import numpy as np

from csqp.scenario import Motion, Obstacle
from csqp.shapes import rpy_to_matrix

POSE_SIZE = 12  # position (3) + rotation matrix, column-major (9)


def motion_center(motion: Motion, center: np.ndarray, t: float) -> np.ndarray:
    """Obstacle centre at time t for a scenario `Motion` starting from `center`."""
    if motion.type == "static":
        return np.asarray(center, dtype=float).copy()
    if motion.type == "sinusoid":
        axis = np.asarray(motion.axis, dtype=float)
        offset = motion.amplitude * math.sin(2.0 * math.pi * t / motion.period + motion.phase)
        return np.asarray(center, dtype=float) + offset * axis / np.linalg.norm(axis)
    if motion.type == "waypoints":
        return np.array([np.interp(t, motion.times, motion.points[:, k]) for k in range(3)])
    raise ValueError(f"unknown motion type {motion.type!r}")


def pose_vector(position, rotation) -> np.ndarray:
    """Pack a pose into the 12-number layout: position, then rotation column-major."""
    return np.concatenate([np.asarray(position, float).reshape(3), np.asarray(rotation, float).reshape(3, 3).ravel(order="F")])


def obstacle_poses_at(obstacles: tuple[Obstacle, ...], t: float) -> np.ndarray:
    """World poses (n_obstacles, 12) of the obstacles at time t (they translate, never rotate)."""
    return np.stack([pose_vector(motion_center(o.motion, o.center, t), rpy_to_matrix(o.rpy)) for o in obstacles])
