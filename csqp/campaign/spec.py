"""The distributions a campaign's scenes are drawn from, with documented defaults.

A spec file (JSON or YAML) overrides any subset of `DEFAULT_SPEC`; keys it does not know are an
error naming the key, so a typo never silently falls back to a default. Ranges are [low, high]
drawn uniformly; choice tables map an option to its relative weight.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

from csqp.scenario import SAFETY_FORMS

SHAPES = ("sphere", "capsule", "box", "cylinder")
MOTIONS = ("static", "sinusoid", "crossing")

DEFAULT_SPEC: dict[str, Any] = {
    "base_scenario": "panda_sphere",  # robot, capsules, costs, solver, schedule come from it
    "eps": 0.05,  # the margin written into every scene (ocp.collision_constraint.eps)
    "clearance": 0.02,  # start and goal configurations keep d >= eps + clearance at all times
    "max_draws_per_scene": 500,
    # self-collision pairs each scene constrains (its self_collision.pairs): "all" = every candidate
    # the simulator checks (csqp.geometry.self_pairs.candidates), so a scene's goals cannot fold the
    # wrist into the forearm unseen; an integer: at most that many, closest first; 0: the base
    # scenario's setting (none for panda_sphere)
    "self_collision_pairs": "all",
    # their rows' form (self_collision.safety): node rows, one per pair and node, are real time
    # (on 10 scenes: 0 collisions, mean solve 0.96 ms); swept ones (None: the obstacle rows' form,
    # 16 rows per pair) cost 2.6x and ran out of the 8 ms budget after goal switches
    "self_collision_safety": "nodes",
    "goals": {
        "A": {"x": [0.35, 0.65], "y": [-0.45, -0.15], "z": [0.15, 0.45]},
        "B": {"x": [0.35, 0.65], "y": [0.15, 0.45], "z": [0.15, 0.45]},
        "yaw": [-0.6, 0.6],  # hand pointing down, turned about the world z axis
        "min_separation": 0.3,
    },
    "obstacles": {
        "count": [1, 3],  # integers, uniform
        # box and cylinder pairs go through coal, 10-70x slower than the closed forms (issue: any shape
        # in real time): weight 0 by default, one spec line turns them on
        "shapes": {"sphere": 0.5, "capsule": 0.5, "box": 0.0, "cylinder": 0.0},
        "sphere": {"radius": [0.05, 0.15]},
        "capsule": {"radius": [0.03, 0.08], "length": [0.1, 0.3]},
        "box": {"size": [0.08, 0.3]},  # each edge drawn independently
        "cylinder": {"radius": [0.04, 0.1], "length": [0.1, 0.3]},
        # centre = a point of the straight A-B segment (fraction along it), moved sideways
        # (horizontal, perpendicular to A-B) and vertically: on or beside the hand's path
        "placement": {"along": [0.25, 0.75], "lateral": [-0.12, 0.12], "vertical": [-0.15, 0.08], "min_z": 0.0},
        "motions": {"static": 0.5, "sinusoid": 0.25, "crossing": 0.25},
        "sinusoid": {"amplitude": [0.05, 0.15], "period": [2.0, 8.0]},
        # a crossing passes the placement point at a goal switch + delay, along A-B (head-on,
        # against the hand) or across it (sideways), holding still before and after
        "crossing": {"speed": [0.1, 0.5], "half_length": [0.2, 0.4], "delay": [0.1, 0.8], "head_on": 0.5},
        "max_speed": 0.5,  # m/s: sinusoid periods are lengthened to respect it
    },
    "push": {
        "probability": 0.3,
        "force": [10.0, 40.0],  # N, on panda_hand, random direction
        "duration": [0.05, 0.2],
        "delay": [0.05, 0.4],  # after a goal switch
    },
}


class SpecError(ValueError):
    """A campaign spec that cannot be used; the message names the file and the key."""


def _merge(base: dict, override: dict, path: str, source: str) -> dict:
    merged = copy.deepcopy(base)
    for key, value in override.items():
        where = f"{path}.{key}" if path else key
        if key not in base:
            raise SpecError(f"{source}: {where}: unknown key (valid: {sorted(base)})")
        if isinstance(base[key], dict) and key not in ("shapes", "motions"):
            if not isinstance(value, dict):
                raise SpecError(f"{source}: {where}: expected a mapping")
            merged[key] = _merge(base[key], value, where, source)
        else:
            merged[key] = value
    return merged


def _check_range(spec: dict, path: str, source: str, integer: bool = False) -> None:
    node: Any = spec
    for key in path.split("."):
        node = node[key]
    kind = int if integer else (int, float)
    if not (isinstance(node, list) and len(node) == 2 and all(isinstance(v, kind) and not isinstance(v, bool) for v in node)):
        raise SpecError(f"{source}: {path}: expected [low, high] numbers, got {node!r}")
    if node[0] > node[1]:
        raise SpecError(f"{source}: {path}: low {node[0]} > high {node[1]}")


def _check_weights(table: Any, valid: tuple[str, ...], path: str, source: str) -> None:
    if not isinstance(table, dict) or not table:
        raise SpecError(f"{source}: {path}: expected a mapping of option -> weight")
    for key, weight in table.items():
        if key not in valid:
            raise SpecError(f"{source}: {path}.{key}: unknown option (valid: {list(valid)})")
        if not isinstance(weight, (int, float)) or weight < 0:
            raise SpecError(f"{source}: {path}.{key}: weight must be a number >= 0")
    if sum(table.values()) <= 0:
        raise SpecError(f"{source}: {path}: weights sum to 0")


def validate(spec: dict, source: str = "<spec>") -> dict:
    """Check every range and table of a merged spec; return it."""
    for side in ("A", "B"):
        for axis in "xyz":
            _check_range(spec, f"goals.{side}.{axis}", source)
    _check_range(spec, "goals.yaw", source)
    _check_range(spec, "obstacles.count", source, integer=True)
    if spec["obstacles"]["count"][0] < 1:
        raise SpecError(f"{source}: obstacles.count: at least 1 obstacle")
    _check_weights(spec["obstacles"]["shapes"], SHAPES, "obstacles.shapes", source)
    _check_weights(spec["obstacles"]["motions"], MOTIONS, "obstacles.motions", source)
    for path in ("sphere.radius", "capsule.radius", "capsule.length", "box.size", "cylinder.radius", "cylinder.length",
                 "placement.along", "placement.lateral", "placement.vertical", "sinusoid.amplitude", "sinusoid.period",
                 "crossing.speed", "crossing.half_length", "crossing.delay"):  # fmt: skip
        _check_range(spec, f"obstacles.{path}", source)
    for path in ("force", "duration", "delay"):
        _check_range(spec, f"push.{path}", source)
    for path, value in (("eps", spec["eps"]), ("clearance", spec["clearance"]), ("obstacles.max_speed", spec["obstacles"]["max_speed"]),
                        ("push.probability", spec["push"]["probability"]), ("obstacles.crossing.head_on", spec["obstacles"]["crossing"]["head_on"])):  # fmt: skip
        if not isinstance(value, (int, float)) or value < 0:
            raise SpecError(f"{source}: {path}: expected a number >= 0, got {value!r}")
    if spec["push"]["probability"] > 1 or spec["obstacles"]["crossing"]["head_on"] > 1:
        raise SpecError(f"{source}: probabilities must be <= 1")
    pairs = spec["self_collision_pairs"]
    if pairs != "all" and (not isinstance(pairs, int) or isinstance(pairs, bool) or pairs < 0):
        raise SpecError(f"{source}: self_collision_pairs: expected \"all\" or an integer >= 0, got {pairs!r}")
    if spec["self_collision_safety"] not in (None, *SAFETY_FORMS):
        raise SpecError(f"{source}: self_collision_safety: expected null or one of {list(SAFETY_FORMS)}, got {spec['self_collision_safety']!r}")
    if not isinstance(spec["max_draws_per_scene"], int) or spec["max_draws_per_scene"] < 1:
        raise SpecError(f"{source}: max_draws_per_scene: expected an integer >= 1")
    return spec


def load_spec(path: str | Path | None = None) -> dict:
    """DEFAULT_SPEC, overridden by the file at `path` (JSON or YAML) if given, validated."""
    if path is None:
        return validate(copy.deepcopy(DEFAULT_SPEC), "<default spec>")
    file = Path(path)
    if not file.is_file():
        raise SpecError(f"{file}: no such spec file")
    try:
        if file.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(file.read_text())
        else:
            data = json.loads(file.read_text())
    except Exception as exc:  # parser errors of either format
        raise SpecError(f"{file}: cannot parse: {exc}") from None
    if not isinstance(data, dict):
        raise SpecError(f"{file}: expected a mapping at the top level")
    return validate(_merge(DEFAULT_SPEC, data, "", str(file)), str(file))
