"""The Panda as a reduced Pinocchio model (fingers locked), with the scenario's capsules attached.

The URDF comes from the installed example-robot-data data package (located through its package
metadata), so we never depend on `example-robot-data-loaders`, which pins an older data package.
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from csqp.scenario import RobotCapsule, Scenario, ScenarioError
from csqp.shapes import rpy_to_matrix

PANDA_URDF_SUFFIX = "robots/panda_description/urdf/panda.urdf"


@lru_cache(maxsize=1)
def panda_urdf_path() -> Path:
    """Path of panda.urdf inside the installed example-robot-data distribution."""
    try:
        files = importlib.metadata.files("example-robot-data") or []
    except importlib.metadata.PackageNotFoundError:
        raise RuntimeError("example-robot-data is not installed (pip install example-robot-data)") from None
    for file in files:
        if str(file).endswith(PANDA_URDF_SUFFIX):
            return Path(file.locate())
    raise RuntimeError(f"example-robot-data is installed but has no {PANDA_URDF_SUFFIX}")


@dataclass(frozen=True)
class AttachedCapsule:
    """A scenario capsule resolved against the model: its frame's parent joint and placement."""

    spec: RobotCapsule
    frame_id: int
    joint_id: int
    placement_in_joint: pin.SE3  # capsule frame expressed in the parent joint frame

    @property
    def name(self) -> str:
        return self.spec.name


@dataclass(frozen=True)
class Robot:
    model: pin.Model
    capsules: tuple[AttachedCapsule, ...]
    ee_frame: str
    ee_frame_id: int
    position_lower: np.ndarray
    position_upper: np.ndarray
    velocity_limit: np.ndarray
    effort_limit: np.ndarray

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def nv(self) -> int:
        return self.model.nv

    def frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            raise KeyError(f"unknown frame {name!r}; e.g. {[f.name for f in self.model.frames][:6]} ...")
        return self.model.getFrameId(name)


def _reduced_model(scenario: Scenario) -> pin.Model:
    full = pin.buildModelFromUrdf(str(panda_urdf_path()))
    q_ref = pin.neutral(full)
    lock_ids = []
    for name, value in scenario.robot.locked_joints.items():
        if not full.existJointName(name):
            raise ScenarioError(scenario.source, f"robot.locked_joints.{name}", "unknown joint in the Panda URDF")
        joint_id = full.getJointId(name)
        q_ref[full.joints[joint_id].idx_q] = value
        lock_ids.append(joint_id)
    return pin.buildReducedModel(full, lock_ids, q_ref)


def load_panda(scenario: Scenario) -> Robot:
    """Reduced Panda model with the scenario's armature, limits, end effector and capsules."""
    model = _reduced_model(scenario)
    if model.nq != scenario.q0.size:
        raise ScenarioError(
            scenario.source, "initial_state.q", f"has {scenario.q0.size} entries, the reduced model has nq = {model.nq}"
        )
    model.armature = np.asarray(scenario.robot.armature, dtype=float).copy()
    model.lowerPositionLimit = scenario.robot.position_lower.copy()
    model.upperPositionLimit = scenario.robot.position_upper.copy()
    model.effortLimit = scenario.robot.effort_limit.copy()
    ee = scenario.robot.end_effector_frame
    if not model.existFrame(ee):
        raise ScenarioError(scenario.source, "robot.end_effector_frame", f"unknown frame {ee!r}")
    for i, goal in enumerate(scenario.goals):
        if not model.existFrame(goal.frame):
            raise ScenarioError(scenario.source, f"goals[{i}].frame", f"unknown frame {goal.frame!r}")
    for name, variant in scenario.variants.items():
        if variant.external_force and not model.existFrame(variant.external_force.frame):
            raise ScenarioError(
                scenario.source, f"variants.{name}.external_force.frame", f"unknown frame {variant.external_force.frame!r}"
            )
    capsules = []
    for i, spec in enumerate(scenario.robot_capsules):
        if not model.existFrame(spec.frame):
            raise ScenarioError(scenario.source, f"robot_capsules[{i}].frame", f"unknown frame {spec.frame!r}")
        frame_id = model.getFrameId(spec.frame)
        frame = model.frames[frame_id]
        in_frame = pin.SE3(rpy_to_matrix(spec.rpy), np.asarray(spec.translation, dtype=float))
        capsules.append(AttachedCapsule(spec, frame_id, frame.parentJoint, frame.placement * in_frame))
    return Robot(
        model=model,
        capsules=tuple(capsules),
        ee_frame=ee,
        ee_frame_id=model.getFrameId(ee),
        position_lower=model.lowerPositionLimit.copy(),
        position_upper=model.upperPositionLimit.copy(),
        velocity_limit=model.velocityLimit.copy(),
        effort_limit=model.effortLimit.copy(),
    )


def capsule_placements(robot: Robot, data: pin.Data) -> list[pin.SE3]:
    """World placements of the robot capsules, from `data.oMi` after forwardKinematics."""
    return [data.oMi[c.joint_id] * c.placement_in_joint for c in robot.capsules]
