"""Where a robot comes from: example-robot-data arms by name, or a user's URDF (+ SRDF).

One job: turn a robot source into a Pinocchio model and its collision geometry model. The URDF's
`continuous` joints become revolute joints limited to +-2 pi, because the OCP's state is
x = (q, v) with nq = nv (a continuous joint is (cos, sin) in Pinocchio); every other joint must
be revolute or prismatic. The example-robot-data files are located through the installed data
package's metadata, so `example-robot-data-loaders` (which pins an older data package) is not
needed.
"""

from __future__ import annotations

import importlib.metadata
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import pinocchio as pin

CONTINUOUS_LIMIT = 2.0 * math.pi  # rad: the range a continuous joint gets as a revolute one
SUPPORTED_JOINTS = ("JointModelR", "JointModelP", "JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned")


@dataclass(frozen=True)
class CatalogArm:
    """An arm shipped in example-robot-data: its files (relative to the data's `robots/`), and the
    end-effector frame and locked (gripper) joints a scenario gets unless it says otherwise."""

    urdf: str
    srdf: str | None
    end_effector_frame: str
    locked_joints: tuple[tuple[str, float], ...] = ()


# the arms csqp knows by name; any other URDF goes through `robot.urdf`
CATALOG: dict[str, CatalogArm] = {
    "panda": CatalogArm("panda_description/urdf/panda.urdf", "panda_description/srdf/panda.srdf", "panda_hand",
                       (("panda_finger_joint1", 0.04), ("panda_finger_joint2", 0.04))),
    "ur3": CatalogArm("ur_description/urdf/ur3_robot.urdf", None, "tool0"),
    "ur5": CatalogArm("ur_description/urdf/ur5_robot.urdf", "ur_description/srdf/ur5.srdf", "tool0"),
    "ur10": CatalogArm("ur_description/urdf/ur10_robot.urdf", None, "tool0"),
    "xarm7": CatalogArm("xarm_description/urdf/xarm7.urdf", "xarm_description/srdf/xarm7.srdf", "link_eef"),
    "kinova": CatalogArm("kinova_description/robots/kinova.urdf", "kinova_description/srdf/kinova.srdf", "j2s6s200_end_effector"),
    "z1": CatalogArm("z1_description/urdf/z1.urdf", "z1_description/srdf/z1.srdf", "gripperStator", (("jointGripper", 0.0),)),
    "so100": CatalogArm("so_arm_description/urdf/so100.urdf", None, "gripper", (("gripper", 0.0),)),
}


class RobotSourceError(ValueError):
    """The robot cannot be loaded; `field` names the scenario field at fault."""

    def __init__(self, field: str, reason: str):
        super().__init__(reason)
        self.field, self.reason = field, reason


@lru_cache(maxsize=1)
def example_robot_data_share() -> Path:
    """The `share` directory holding example-robot-data (the root of its package:// URIs)."""
    try:
        files = importlib.metadata.files("example-robot-data") or []
    except importlib.metadata.PackageNotFoundError:
        raise RuntimeError("example-robot-data is not installed (pip install example-robot-data)") from None
    marker = "example-robot-data/robots/panda_description/urdf/panda.urdf"
    for file in files:
        if str(file).endswith(marker):
            return Path(file.locate()).parents[4]
    raise RuntimeError(f"example-robot-data is installed but has no {marker}")


def catalog_files(name: str) -> tuple[Path, Path | None]:
    """URDF and SRDF paths of a catalog arm."""
    if name not in CATALOG:
        raise RobotSourceError("robot.example_robot_data_name", f"unknown arm {name!r}; known: {sorted(CATALOG)}")
    arm, robots = CATALOG[name], example_robot_data_share() / "example-robot-data" / "robots"
    return robots / arm.urdf, (robots / arm.srdf if arm.srdf else None)


def _prepare_urdf(urdf_text: str) -> tuple[str, dict[str, str]]:
    """The URDF as csqp loads it, and the joints it renamed.

    Every `continuous` joint becomes a revolute one limited to +-2 pi (its effort and velocity
    limits kept). A joint named like a link is renamed `<name>_joint`: Pinocchio's model
    reduction cannot tell the two frames apart. Returns {original name: new name}."""
    root = ET.fromstring(urdf_text)
    links = {link.get("name") for link in root.iter("link")}
    renamed, changed = {}, False
    for joint in root.iter("joint"):
        name = joint.get("name", "")
        if name in links:
            renamed[name] = f"{name}_joint"
            joint.set("name", renamed[name])
            changed = True
        if joint.get("type") != "continuous":
            continue
        changed = True
        joint.set("type", "revolute")
        limit = joint.find("limit")
        if limit is None:
            limit = ET.SubElement(joint, "limit", {"effort": "0", "velocity": "0"})
        limit.set("lower", repr(-CONTINUOUS_LIMIT))
        limit.set("upper", repr(CONTINUOUS_LIMIT))
    for mimic in root.iter("mimic"):
        if mimic.get("joint") in renamed:
            mimic.set("joint", renamed[mimic.get("joint")])
    return (ET.tostring(root, encoding="unicode") if changed else urdf_text), renamed


@dataclass(frozen=True)
class LoadedRobot:
    """The full (unreduced) model and its collision geometry, as the files give them."""

    model: pin.Model
    collision: pin.GeometryModel
    urdf: Path
    srdf: Path | None
    renamed_joints: dict[str, str]  # URDF joint name -> model joint name, where they differ

    def joint_name(self, urdf_name: str) -> str:
        return self.renamed_joints.get(urdf_name, urdf_name)


def package_dirs(urdf: Path) -> list[str]:
    """Where package:// URIs resolve: example-robot-data's share, and the URDF's ancestors."""
    dirs = [str(example_robot_data_share())]
    dirs += [str(parent) for parent in list(urdf.resolve().parents)[:4]]
    return dirs


@lru_cache(maxsize=16)
def load_files(urdf: Path, srdf: Path | None = None) -> LoadedRobot:
    """Model and collision geometry of a URDF; errors name `robot.urdf` / `robot.srdf`."""
    if not urdf.is_file():
        raise RobotSourceError("robot.urdf", f"no such file: {urdf}")
    if srdf is not None and not srdf.is_file():
        raise RobotSourceError("robot.srdf", f"no such file: {srdf}")
    try:
        text, renamed = _prepare_urdf(urdf.read_text())
        model = pin.buildModelFromXML(text)
    except (ET.ParseError, RuntimeError, ValueError) as error:
        raise RobotSourceError("robot.urdf", f"{urdf} does not parse: {str(error).strip().splitlines()[0]}") from None
    for joint_id in range(1, model.njoints):
        kind = model.joints[joint_id].shortname()
        if not kind.startswith(SUPPORTED_JOINTS) or model.joints[joint_id].nq != model.joints[joint_id].nv:
            raise RobotSourceError(
                "robot.urdf", f"joint {model.names[joint_id]!r} is {kind}; only revolute, continuous and prismatic joints are supported"
            )
    try:
        collision = pin.buildGeomFromUrdfString(model, text, pin.COLLISION, package_dirs=package_dirs(urdf))
    except (RuntimeError, ValueError) as error:
        raise RobotSourceError("robot.urdf", f"collision geometry of {urdf} does not load: {str(error).strip()}") from None
    return LoadedRobot(model, collision, urdf, srdf, renamed)


def disabled_link_pairs(srdf: Path | None) -> set[frozenset[str]]:
    """Link pairs the SRDF's `disable_collisions` entries exclude from self-collision checks."""
    if srdf is None:
        return set()
    try:
        root = ET.parse(srdf).getroot()
    except ET.ParseError as error:
        raise RobotSourceError("robot.srdf", f"{srdf} does not parse: {error}") from None
    return {frozenset((e.get("link1", ""), e.get("link2", ""))) for e in root.iter("disable_collisions")}


def lock(loaded: LoadedRobot, locked_joints: dict[str, float]) -> tuple[pin.Model, pin.GeometryModel]:
    """The model and collision geometry with the locked joints removed at their given values."""
    full = loaded.model
    q_ref = pin.neutral(full)
    lock_ids = []
    for name, value in locked_joints.items():
        if not full.existJointName(loaded.joint_name(name)):
            raise RobotSourceError(f"robot.locked_joints.{name}", f"unknown joint; the URDF has {list(full.names)[1:]}")
        joint_id = full.getJointId(loaded.joint_name(name))
        q_ref[full.joints[joint_id].idx_q] = value
        lock_ids.append(joint_id)
    if not lock_ids:
        return full.copy(), loaded.collision.copy()
    return pin.buildReducedModel(full, loaded.collision, lock_ids, q_ref)
