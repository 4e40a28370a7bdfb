"""Scene generation: N scenario files drawn from a spec, deterministic per seed.

Scene i is drawn from its own generator, numpy.random.default_rng([seed, i]), so a scene does not
depend on how many others are drawn (the first 20 of a 100-scene campaign are the 20-scene
campaign). A draw is rejected, and counted by reason, when its goals are unreachable by IK, too
close together, or within eps + clearance of an obstacle at any time, when its start is within
that margin, or when an obstacle goes below the table; nothing is clipped into shape.
Each scene keeps the base scenario's robot, capsules, costs, solver settings and goal schedule;
it constrains every capsule against every obstacle (K = capsules x obstacles), the arm against
itself (the spec's `self_collision_pairs`, by default every pair the simulator checks), and runs
its obstacle motions and push in the variant `campaign`.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from csqp.geometry.self_pairs import candidates
from csqp.motion import motion_center
from csqp.robot import Robot, capsule_placements, load_robot
from csqp.scenario import Motion, Scenario, load, parse, resolve
from csqp.shapes import SHAPES, rpy_to_matrix, shape_fields

VARIANT = "campaign"  # the variant every scene is run in
DOWN = np.diag([1.0, -1.0, -1.0])  # hand pointing down, as in the base scenario's goals
CHECK_RATE = 20.0  # Hz: obstacle trajectories are checked against the start and goals this often
START_WINDOW = 0.5  # s: the start configuration must be clear for this long


@dataclass
class Draws:
    """What generation did: accepted scenes and rejected draws by reason."""

    scenes: list[Path] = field(default_factory=list)
    rejected: Counter = field(default_factory=Counter)

    @property
    def draws(self) -> int:
        return len(self.scenes) + sum(self.rejected.values())


class Rejected(ValueError):
    """One draw of a scene failed a check; `reason` is the counter key."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _uniform(rng: np.random.Generator, bounds) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _choice(rng: np.random.Generator, weights: dict[str, float]) -> str:
    names = sorted(weights)
    p = np.array([weights[n] for n in names], dtype=float)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def solve_ik(robot: Robot, frame: str, target: pin.SE3, q_start: np.ndarray, iterations: int = 300) -> np.ndarray | None:
    """Damped least squares on log6, within the joint limits; None if it does not reach 1e-6."""
    model, data = robot.model, robot.model.createData()
    frame_id = robot.frame_id(frame)
    q = q_start.copy()
    for _ in range(iterations):
        pin.framesForwardKinematics(model, data, q)
        error_pose = data.oMf[frame_id].actInv(target)
        error = pin.log6(error_pose).vector
        if np.linalg.norm(error) < 1e-6:
            return q
        J = -pin.Jlog6(error_pose.inverse()) @ pin.computeFrameJacobian(model, data, q, frame_id, pin.LOCAL)
        step = -J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), error)
        q = np.clip(pin.integrate(model, q, step), robot.position_lower, robot.position_upper)
    return None


class ClearanceCheck:
    """Min distance of every robot capsule to given obstacles (coal, fresh results) over time."""

    def __init__(self, robot: Robot):
        self.robot, self._data = robot, robot.model.createData()
        self._capsules = [c.spec.shape.to_coal() for c in robot.capsules]

    def minimum(self, q: np.ndarray, obstacles: list[tuple[object, np.ndarray, Motion, np.ndarray]], times: np.ndarray) -> float:
        pin.forwardKinematics(self.robot.model, self._data, q)
        capsule_tf = [coal.Transform3s(m.rotation, m.translation) for m in capsule_placements(self.robot, self._data)]
        request, best = coal.DistanceRequest(), math.inf
        for geometry, center, motion, rotation in obstacles:
            for t in times if motion.type != "static" else times[:1]:
                obstacle_tf = coal.Transform3s(rotation, motion_center(motion, center, float(t)))
                for shape, tf in zip(self._capsules, capsule_tf):
                    best = min(best, coal.distance(shape, tf, geometry, obstacle_tf, request, coal.DistanceResult()))
        return best


def _round(values, digits: int = 6) -> list[float]:
    return [round(float(v), digits) + 0.0 for v in np.asarray(values, dtype=float).ravel()]


class SceneGenerator:
    """Draws scenes from a spec around a base scenario."""

    def __init__(self, spec: dict):
        self.spec = spec
        self.base_path = resolve(spec["base_scenario"])
        self.base_data = json.loads(self.base_path.read_text())
        self.base: Scenario = load(self.base_path)
        for key in ("urdf", "srdf"):  # scenes live elsewhere: a file the base names relative to itself, by its full path
            if self.base.robot.source == "urdf" and key in self.base_data["robot"]:
                self.base_data["robot"][key] = str(getattr(self.base.robot, key))
        self.robot = load_robot(self.base)
        self.check = ClearanceCheck(self.robot)
        simulation = self.base.simulation
        self.duration = simulation.duration
        self.switches = [k * simulation.switch_period for k in range(1, int(math.ceil(self.duration / simulation.switch_period)))]
        self.times = np.arange(0.0, self.duration + 1e-9, 1.0 / CHECK_RATE)

    # -- the parts of one draw -----------------------------------------------------------------

    def _goal(self, rng: np.random.Generator, name: str, q_start: np.ndarray) -> dict:
        box, spec = self.spec["goals"][name], self.spec["goals"]
        position = np.array([_uniform(rng, box[axis]) for axis in "xyz"])
        yaw = _uniform(rng, spec["yaw"])
        rotation = rpy_to_matrix([0.0, 0.0, yaw]) @ DOWN
        frame = self.base.goals[0].frame
        q = solve_ik(self.robot, frame, pin.SE3(rotation, position), q_start)
        if q is None:
            raise Rejected("goal_ik_failed")
        quaternion = pin.Quaternion(rotation).coeffs()  # x, y, z, w
        return {"name": name, "frame": frame, "translation": _round(position), "rotation_matrix": [_round(row, 12) for row in rotation],
                "quaternion_xyzw": _round(quaternion / np.linalg.norm(quaternion), 12), "q_ik": _round(q, 8)}  # fmt: skip

    def _shape(self, rng: np.random.Generator) -> dict:
        spec = self.spec["obstacles"]
        kind = _choice(rng, spec["shapes"])
        counts = shape_fields(SHAPES[kind])
        draws = {name: [round(_uniform(rng, span), 4) for _ in range(counts[name])] for name, span in spec[kind].items()}
        return {"type": kind, **{name: values if counts[name] > 1 else values[0] for name, values in draws.items()}}

    def _motion(self, rng: np.random.Generator, center: np.ndarray, path: np.ndarray) -> dict:
        spec = self.spec["obstacles"]
        kind = _choice(rng, spec["motions"])
        if kind == "static":
            return {"type": "static"}
        if kind == "sinusoid":
            direction = rng.normal(size=3)
            amplitude = _uniform(rng, spec["sinusoid"]["amplitude"])
            period = max(_uniform(rng, spec["sinusoid"]["period"]), 2 * math.pi * amplitude / max(spec["max_speed"], 1e-9))
            return {"type": "sinusoid", "axis": _round(direction / np.linalg.norm(direction)), "amplitude": round(amplitude, 4),
                    "period": round(period, 4), "phase": round(float(rng.uniform(0, 2 * math.pi)), 4)}  # fmt: skip
        crossing = spec["crossing"]
        switch = self.switches[int(rng.integers(len(self.switches)))] if self.switches else 0.0
        hand_direction = path if self.switches.index(switch) % 2 == 0 else -path  # A -> B at the 1st, 3rd, ... switch
        horizontal = np.array([hand_direction[0], hand_direction[1], 0.0])
        horizontal /= max(np.linalg.norm(horizontal), 1e-9)
        head_on = rng.uniform() < crossing["head_on"]
        direction = -horizontal if head_on else np.array([-horizontal[1], horizontal[0], 0.0]) * rng.choice([-1.0, 1.0])
        speed, half = _uniform(rng, crossing["speed"]), _uniform(rng, crossing["half_length"])
        speed = min(speed, spec["max_speed"])
        t_pass = switch + _uniform(rng, crossing["delay"])
        t0, t1 = max(t_pass - half / speed, 0.0), t_pass + half / speed
        start, end = center - direction * speed * (t_pass - t0), center + direction * half
        return {"type": "waypoints", "times": [round(t0, 4), round(t1, 4)], "points": [_round(start), _round(end)],
                "crossing_note": f"{'head-on' if head_on else 'sideways'} at {speed:.2f} m/s, passes the hand's path at t = {t_pass:.2f} s"}  # fmt: skip

    def _obstacle(self, rng: np.random.Generator, index: int, a: np.ndarray, b: np.ndarray) -> dict:
        placement = self.spec["obstacles"]["placement"]
        path = b - a
        lateral = np.array([-path[1], path[0], 0.0]) / max(np.linalg.norm(path[:2]), 1e-9)
        center = a + _uniform(rng, placement["along"]) * path
        center = center + _uniform(rng, placement["lateral"]) * lateral + np.array([0.0, 0.0, _uniform(rng, placement["vertical"])])
        shape = self._shape(rng)
        rpy = [0.0, 0.0, 0.0] if shape["type"] == "sphere" else _round(rng.uniform(-math.pi, math.pi, size=3), 4)
        center = np.array(_round(center, 4))
        obstacle = {"name": f"obstacle_{index}", **shape, "center": _round(center, 4), "rpy": rpy,
                    "motion": self._motion(rng, center, path / np.linalg.norm(path))}  # fmt: skip
        return obstacle

    def _push(self, rng: np.random.Generator) -> dict | None:
        spec = self.spec["push"]
        if not self.switches or rng.uniform() >= spec["probability"]:
            return None
        direction = rng.normal(size=3)
        force = _uniform(rng, spec["force"]) * direction / np.linalg.norm(direction)
        switch = self.switches[int(rng.integers(len(self.switches)))]
        return {"frame": self.base.robot.end_effector_frame, "force_world": _round(force, 4),
                "t_start": round(switch + _uniform(rng, spec["delay"]), 4), "duration": round(_uniform(rng, spec["duration"]), 4)}  # fmt: skip

    # -- checks ------------------------------------------------------------------------------

    def _checked(self, data: dict, source: str) -> Scenario:
        scenario = parse(data, source).with_variant(VARIANT)
        margin = self.spec["eps"] + self.spec["clearance"]
        obstacles = [(o.shape.to_coal(), o.center, o.motion, rpy_to_matrix(o.rpy)) for o in scenario.obstacles]
        for o in scenario.obstacles:
            if min(motion_center(o.motion, o.center, float(t))[2] for t in self.times) < self.spec["obstacles"]["placement"]["min_z"]:
                raise Rejected("obstacle_below_table")
        start_times = self.times[self.times <= START_WINDOW]
        if self.check.minimum(scenario.q0, obstacles, start_times) < margin:
            raise Rejected("start_within_margin")
        for goal in scenario.goals:
            if self.check.minimum(goal.q_ik, obstacles, self.times) < margin:
                raise Rejected("goal_within_margin")
        return scenario

    def _constrain_self_pairs(self, data: dict, scenario: Scenario) -> None:
        """Write the spec's self-collision pair count; "all" counts this scene's candidates, which
        depend on its goals (pairs overlapping at a goal's IK solution are not candidates)."""
        wanted = self.spec["self_collision_pairs"]
        if wanted == 0:
            return
        available = len(candidates(self.robot, scenario))
        count = available if wanted == "all" else min(int(wanted), available)
        data["self_collision"] = {**data.get("self_collision", {}), "pairs": count}
        if self.spec["self_collision_safety"] is not None:
            data["self_collision"]["safety"] = self.spec["self_collision_safety"]

    def draw(self, rng: np.random.Generator, name: str, source: str) -> dict:
        """One scene as a scenario document; raises Rejected."""
        goals_spec = self.spec["goals"]
        goal_a = self._goal(rng, "A", self.base.q0)
        goal_b = self._goal(rng, "B", self.base.q0)
        a, b = np.array(goal_a["translation"]), np.array(goal_b["translation"])
        if np.linalg.norm(b - a) < goals_spec["min_separation"]:
            raise Rejected("goals_too_close")
        count = int(rng.integers(self.spec["obstacles"]["count"][0], self.spec["obstacles"]["count"][1] + 1))
        obstacles = [self._obstacle(rng, k, a, b) for k in range(count)]
        push = self._push(rng)
        data = copy.deepcopy(self.base_data)
        n_capsules = len(data["robot_capsules"])
        data["name"] = name
        data["description"] = (f"csqp campaign scene drawn from {self.base_path.name}: {count} obstacle(s) "
                               f"({', '.join(o['type'] for o in obstacles)}) near the A-B path, "
                               f"{'a push' if push else 'no push'}; run it in the variant '{VARIANT}'.")  # fmt: skip
        data["obstacles"] = obstacles
        data.pop("obstacles_note", None)
        data["collision_pairs"] = {"rule": data["collision_pairs"]["rule"], "default_K": n_capsules * count, "max_K": n_capsules * count}
        data["goals"] = [goal_a, goal_b]
        data.pop("goals_note", None)
        data["ocp"]["collision_constraint"]["eps"] = self.spec["eps"]
        data["variants"] = {VARIANT: {"description": "the scene as drawn", **({"external_force": push} if push else {})}}
        scenario = self._checked(data, source)
        self._constrain_self_pairs(data, scenario)
        return data

    def scene(self, seed: int, index: int, path: Path) -> tuple[dict, Counter]:
        """Scene `index` of `seed` (and its rejected draws), or raise Rejected if none is accepted."""
        rng = np.random.default_rng([seed, index])
        rejected: Counter = Counter()
        for _ in range(self.spec["max_draws_per_scene"]):
            try:
                return self.draw(rng, path.stem, str(path)), rejected
            except Rejected as rejection:
                rejected[rejection.reason] += 1
        raise Rejected(f"no accepted draw in {self.spec['max_draws_per_scene']} tries ({dict(rejected)})")


def scene_text(data: dict) -> str:
    """The file's bytes: sorted keys are not used (the base's order reads better), floats rounded."""
    return json.dumps(data, indent=1) + "\n"


def content_hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def generate(spec: dict, n: int, seed: int, out: Path, progress: Callable[[str], None] | None = None) -> Draws:
    """Write scenes/scene_XXXX.json and manifest.json (spec, seed, draws and rejections) into `out`."""
    generator = SceneGenerator(spec)
    scenes = out / "scenes"
    scenes.mkdir(parents=True, exist_ok=True)
    result = Draws()
    for index in range(n):
        path = scenes / f"scene_{index:04d}.json"
        data, rejected = generator.scene(seed, index, path)
        path.write_text(scene_text(data))
        result.scenes.append(path)
        result.rejected.update(rejected)
        if progress:
            progress(f"\rscenes {index + 1}/{n}  draws {result.draws}  rejected {sum(result.rejected.values())}")
    if progress:
        progress("\n")
    manifest = {
        "seed": seed, "n": n, "spec": spec, "variant": VARIANT, "draws": result.draws,
        "rejected": dict(sorted(result.rejected.items())),
        "scenes": [{"file": f"scenes/{p.name}", "sha256": content_hash(p)} for p in result.scenes],
    }  # fmt: skip
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return result
