"""Any arm as a reduced Pinocchio model (locked joints removed), with the scenario's capsules attached.

`load_robot` reads the robot source (csqp.robot_source), locks the scenario's joints, applies its
armature and limits or the model's own where it gives none, and attaches the scenario's capsules
(given in the file, or fitted to the URDF's collision geometry when it was read:
csqp.robot_capsules).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from csqp.robot_source import RobotSourceError, load_files, lock
from csqp.scenario import RobotCapsule, RobotSpec, Scenario, ScenarioError
from csqp.shapes import rpy_to_matrix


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
    name: str
    model: pin.Model
    collision: pin.GeometryModel  # the URDF's collision geometry on the reduced model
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
        frame = find_frame(self.model, name)
        if frame is None:
            raise KeyError(f"unknown frame {name!r}; e.g. {[f.name for f in self.model.frames][:6]} ...")
        return frame


def find_frame(model: pin.Model, name: str) -> int | None:
    """Id of the frame called `name`; a link's body frame when a joint frame has the same name
    (URDFs may name a fixed joint like its child link), None when there is none."""
    matches = [i for i, frame in enumerate(model.frames) if frame.name == name]
    bodies = [i for i in matches if model.frames[i].type == pin.FrameType.BODY]
    return (bodies or matches or [None])[-1]


def _locked(spec: RobotSpec, source: str) -> tuple[pin.Model, pin.GeometryModel]:
    try:
        return lock(load_files(spec.urdf, spec.srdf), spec.locked_joints)
    except RobotSourceError as error:
        raise ScenarioError(source, error.field, error.reason) from None


def _model_default(value: np.ndarray | None, model_value: np.ndarray, field: str, source: str, positive: bool = False) -> np.ndarray:
    """The scenario's vector, or the model's when the scenario gives none (checked usable)."""
    if value is not None:
        return np.asarray(value, dtype=float).copy()
    out = np.asarray(model_value, dtype=float).copy()
    if not np.all(np.isfinite(out)) or (positive and np.any(out <= 0)):
        raise ScenarioError(source, field, f"the URDF gives no usable value ({out.tolist()}); set it in the scenario")
    return out


def build_robot(spec: RobotSpec, capsules: tuple[RobotCapsule, ...], source: str = "<robot>") -> Robot:
    """Reduced model with the spec's (or the URDF's) armature, limits and end effector, and the
    capsules attached to their frames; errors name `source` and the field."""
    model, collision = _locked(spec, source)
    nq = model.nq
    for key, value in (("armature", spec.armature), ("effort_limit_reference", spec.effort_limit),
                       ("position_lower", spec.position_lower), ("position_upper", spec.position_upper)):  # fmt: skip
        if value is not None and value.size != nq:
            raise ScenarioError(source, f"robot.{key}", f"has {value.size} entries, the reduced model has nq = {nq}")
    model.armature = _model_default(spec.armature, model.armature, "robot.armature", source)
    model.lowerPositionLimit = _model_default(spec.position_lower, model.lowerPositionLimit, "robot.position_lower", source)
    model.upperPositionLimit = _model_default(spec.position_upper, model.upperPositionLimit, "robot.position_upper", source)
    model.effortLimit = _model_default(spec.effort_limit, model.effortLimit, "robot.effort_limit_reference", source, positive=True)
    if np.any(model.lowerPositionLimit >= model.upperPositionLimit):
        raise ScenarioError(source, "robot.position_lower", "must be below position_upper (with the URDF's limits where the scenario gives none)")
    ee = spec.end_effector_frame
    if find_frame(model, ee) is None:
        raise ScenarioError(source, "robot.end_effector_frame", f"unknown frame {ee!r}")
    attached = []
    for i, capsule in enumerate(capsules):
        frame_id = find_frame(model, capsule.frame)
        if frame_id is None:
            raise ScenarioError(source, f"robot_capsules[{i}].frame", f"unknown frame {capsule.frame!r}")
        frame = model.frames[frame_id]
        in_frame = pin.SE3(rpy_to_matrix(capsule.rpy), np.asarray(capsule.translation, dtype=float))
        attached.append(AttachedCapsule(capsule, frame_id, frame.parentJoint, frame.placement * in_frame))
    return Robot(
        name=spec.name,
        model=model,
        collision=collision,
        capsules=tuple(attached),
        ee_frame=ee,
        ee_frame_id=find_frame(model, ee),
        position_lower=model.lowerPositionLimit.copy(),
        position_upper=model.upperPositionLimit.copy(),
        velocity_limit=model.velocityLimit.copy(),
        effort_limit=model.effortLimit.copy(),
    )


def load_robot(scenario: Scenario) -> Robot:
    """The scenario's robot, checked against the rest of the scenario (state size, frames)."""
    robot = build_robot(scenario.robot, scenario.robot_capsules, scenario.source)
    model = robot.model
    if model.nq != scenario.q0.size:
        joints = list(model.names)[1:]
        raise ScenarioError(scenario.source, "initial_state.q", f"has {scenario.q0.size} entries, the reduced model has nq = {model.nq} ({joints})")
    for i, goal in enumerate(scenario.goals):
        if find_frame(model, goal.frame) is None:
            raise ScenarioError(scenario.source, f"goals[{i}].frame", f"unknown frame {goal.frame!r}")
    for name, variant in scenario.variants.items():
        if variant.external_force and find_frame(model, variant.external_force.frame) is None:
            raise ScenarioError(
                scenario.source, f"variants.{name}.external_force.frame", f"unknown frame {variant.external_force.frame!r}"
            )
    return robot


def capsule_placements(robot: Robot, data: pin.Data) -> list[pin.SE3]:
    """World placements of the robot capsules, from `data.oMi` after forwardKinematics."""
    return [data.oMi[c.joint_id] * c.placement_in_joint for c in robot.capsules]
