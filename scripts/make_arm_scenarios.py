"""Write the bundled scenarios of arms other than the Panda (csqp/data/scenarios/<name>.json).

Each scene is described here by its robot, start configuration, obstacles and goal positions;
costs, solver settings and the simulation protocol are the Panda scenario's (vectors resized to
the arm's nq). Goal configurations are solved by damped least squares from the start, so every
goal is reachable by construction; capsules are left out of the file and fitted to the URDF's
collision geometry at load. Run after changing a scene, and commit the JSON:

    .venv/bin/python scripts/make_arm_scenarios.py
"""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from csqp.campaign.scenes import solve_ik  # noqa: E402
from csqp.robot import build_robot  # noqa: E402
from csqp.scenario import resolve, robot_spec  # noqa: E402

DOWN = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]  # tool z pointing down

SCENES = {
    "ur5_shelf": {
        "description": (
            "UR5 (6 DoF) alternates between two tool0 goals on either side of a sphere, under a shelf "
            "board that closes the way over it. The straight segment between the goals passes through "
            "the sphere; the shelf keeps the wrist from lifting far above it."
        ),
        "robot": {"source": "example-robot-data", "example_robot_data_name": "ur5", "armature": 0.1},
        "q0": [0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
        "goals": {"A": [0.45, -0.25, 0.25], "B": [0.45, 0.25, 0.25]},
        "obstacles": [
            {"name": "sphere", "type": "sphere", "center": [0.45, 0.0, 0.2], "radius": 0.08},
            {"name": "shelf", "type": "box", "center": [0.5, 0.0, 0.72], "size": [0.5, 1.0, 0.03]},
        ],
        "moving": "sphere",
        "pairs": [[c, "sphere"] for c in ("wrist_3_link_cap", "ee_link_cap", "wrist_2_link_cap", "wrist_1_link_cap", "forearm_link_cap")]
        + [[c, "shelf"] for c in ("wrist_3_link_cap", "wrist_2_link_cap", "wrist_1_link_cap", "forearm_link_cap", "upper_arm_link_cap")],
        "default_K": 10,
    },
    "xarm7_table": {
        "description": (
            "xArm7 (7 DoF, with an SRDF) alternates between two link_eef goals on either side of a "
            "cylinder standing on a table top (a box). The straight segment between the goals passes "
            "through the cylinder."
        ),
        "robot": {"source": "example-robot-data", "example_robot_data_name": "xarm7", "armature": 0.1},
        "q0": [0.0, -0.3, 0.0, 0.6, 0.0, 0.9, 0.0],
        "goals": {"A": [0.45, -0.25, 0.22], "B": [0.45, 0.25, 0.22]},
        "obstacles": [
            {"name": "post", "type": "cylinder", "center": [0.47, 0.0, 0.12], "radius": 0.05, "length": 0.24},
            {"name": "table", "type": "box", "center": [0.55, 0.0, -0.02], "size": [0.6, 1.2, 0.04]},
        ],
        "moving": "post",
        "pairs": [[c, "post"] for c in ("link7_cap", "link6_cap", "link5_cap", "link4_cap", "link3_cap")]
        + [[c, "table"] for c in ("link7_cap", "link6_cap", "link5_cap")],
        "default_K": 8,
    },
}


def _resized(values: list[float], nq: int) -> list[float]:
    """A Panda per-joint vector cut or padded (with its last entry) to nq joints."""
    return list(values[:nq]) + [values[-1]] * max(0, nq - len(values))


def _cost(section: dict, nq: int) -> dict:
    out = copy.deepcopy(section)
    for key in ("diag_q", "diag_v"):
        out["state_reg"][key] = _resized(section["state_reg"][key], nq)
    if "control_reg" in out:
        out["control_reg"]["diag"] = _resized(section["control_reg"]["diag"], nq)
    return out


def scene_document(name: str, scene: dict, template: dict) -> dict:
    robot_section = dict(scene["robot"])
    spec = robot_spec({k: v for k, v in robot_section.items() if k != "armature"})
    robot = build_robot(spec, ())
    nq = robot.nq
    robot_section["armature"] = [scene["robot"]["armature"]] * nq
    q0 = np.array(scene["q0"], dtype=float)
    goals = []
    for goal_name, position in scene["goals"].items():
        q = solve_ik(robot, robot.ee_frame, pin.SE3(np.array(DOWN), np.array(position, dtype=float)), q0)
        if q is None:
            raise SystemExit(f"{name}: goal {goal_name} at {position} is not reachable from q0")
        goals.append({"name": goal_name, "frame": robot.ee_frame, "translation": position, "rotation_matrix": DOWN,
                      "q_ik": [round(float(v), 6) for v in q]})  # fmt: skip
    doc = copy.deepcopy(template)
    doc["name"] = name
    doc["description"] = scene["description"]
    doc["robot"] = robot_section
    doc.pop("robot_capsules", None)
    doc.pop("robot_capsules_note", None)
    doc["obstacles"] = [dict(o, motion={"type": "static"}) for o in scene["obstacles"]]
    doc["obstacles_note"] = "obstacle shapes and poses in the robot base frame"
    doc["collision_pairs"] = {
        "rule": "the listed (capsule, obstacle) pairs in priority order; K pairs = the first K. Capsule names are the fitted ones: <link>_cap",
        "pairs": scene["pairs"],
        "default_K": scene["default_K"],
    }
    doc["self_collision"] = {
        "pairs": 4,
        "eps": 0.01,
        "note": "the four closest non-adjacent capsule pairs (csqp.geometry.self_pairs) kept 1 cm apart, in the run's safety form",
    }
    doc["initial_state"] = {"q": scene["q0"], "v": [0.0] * nq}
    doc["goals"] = goals
    doc.pop("goals_note", None)
    ocp = doc["ocp"]
    ocp["running_cost"] = _cost(ocp["running_cost"], nq)
    ocp["terminal_cost"] = _cost(ocp["terminal_cost"], nq)
    doc["variants"] = {
        "static": {},
        "moving_obstacle": {
            "description": f"the {scene['moving']} slides back and forth along world x",
            "obstacles_motion": {scene["moving"]: {"type": "sinusoid", "axis": [1.0, 0.0, 0.0], "amplitude": 0.08, "period": 5.0, "phase": 0.0}},
        },
        "ee_push": {
            "description": "30 N down on the end effector for 100 ms, 0.15 s after the first switch",
            "external_force": {"frame": robot.ee_frame, "force_world": [0.0, 0.0, -30.0], "t_start": 4.15, "duration": 0.1},
        },
    }
    doc["open_loop"] = dict(template["open_loop"], description="one OCP solved to convergence from goal A at rest to goal B")
    return doc


def main() -> None:
    template = json.loads(resolve("panda_sphere").read_text())
    out_dir = ROOT / "csqp" / "data" / "scenarios"
    for name, scene in SCENES.items():
        path = out_dir / f"{name}.json"
        path.write_text(json.dumps(scene_document(name, scene, template), indent=2) + "\n")
        print(f"wrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
