"""Scenario files (JSON or YAML) validated into frozen dataclasses.

Every problem a file can have is reported as a `ScenarioError` naming the file, the field path and
the reason, so a typo (an unknown key, a half-length capsule, a NaN) never reaches the solver.
Keys named `description`, `note` or ending in `_note` are free text and accepted anywhere.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from csqp.robot_capsules import RobotCapsule, fitted_capsules
from csqp.robot_source import CATALOG, RobotSourceError, catalog_files
from csqp.shapes import SHAPES, Shape, matrix_to_rpy

BUNDLED = {name: f"{name}.json" for name in ("panda_sphere", "panda_sphere_fitted", "colmpc_scene1", "colmpc_scene2", "colmpc_scene3",
                                             "ur5_shelf", "xarm7_table")}  # fmt: skip
# What demo, simulate, solve and generate run without a scenario: the shared benchmark scenario
# with capsules that contain the URDF's collision meshes. Benchmarks and the tests use the shared
# scenario itself (BENCHMARK_SCENARIO, a byte-identical copy of ../shared/scenarios/panda_sphere.json).
DEFAULT_SCENARIO = "panda_sphere_fitted"
BENCHMARK_SCENARIO = "panda_sphere"


class ScenarioError(ValueError):
    """A scenario file is malformed; the message says where and why."""

    def __init__(self, source: str, field_path: str, reason: str):
        self.source, self.field_path, self.reason = source, field_path, reason
        super().__init__(f"{source}: field '{field_path}': {reason}")


# ----------------------------------------------------------------------------------------------
# dataclasses
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Motion:
    """How an obstacle's centre moves: `static`, `sinusoid` (c0 + a sin(2 pi t / T + phase) axis)
    or `waypoints` (piecewise-linear through `points` at `times`, held after the last)."""

    type: str = "static"
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    amplitude: float = 0.0
    period: float = 1.0
    phase: float = 0.0
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True)
class Obstacle:
    name: str
    shape: Shape
    center: np.ndarray
    rpy: np.ndarray
    motion: Motion


@dataclass(frozen=True)
class Goal:
    name: str
    frame: str
    translation: np.ndarray
    rotation: np.ndarray
    q_ik: np.ndarray | None


@dataclass(frozen=True)
class RobotSpec:
    """Where the robot comes from and what the scenario overrides; None = the model's value."""

    source: str  # "example-robot-data" (by name) or "urdf" (a file)
    name: str  # the catalog name, or the URDF file's stem
    urdf: Path
    srdf: Path | None
    locked_joints: dict[str, float]
    armature: np.ndarray | None
    end_effector_frame: str
    joint_limits_used_in_ocp: bool
    torque_limits_used_in_ocp: bool
    effort_limit: np.ndarray | None
    position_lower: np.ndarray | None
    position_upper: np.ndarray | None


@dataclass(frozen=True)
class SelfCollisionSpec:
    """Constraints between the arm's own capsules: the first `pairs` candidates (adjacent links,
    links on one joint, the SRDF's disabled pairs and `exclude` left out; closest first in the
    start, goal and neutral configurations), each kept `eps` apart, in the safety form `safety`
    (None: the obstacle rows' form; "nodes" is 16x fewer rows than "swept", without its bound
    between nodes)."""

    pairs: int = 0
    eps: float = 0.01
    exclude: tuple[tuple[str, str], ...] = ()
    safety: str | None = None


@dataclass(frozen=True)
class CostTerms:
    goal_weight: float
    state_weight: float
    state_diag_q: np.ndarray
    state_diag_v: np.ndarray
    control_weight: float = 0.0
    control_diag: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class OcpSpec:
    N: int
    dt: float
    running: CostTerms
    terminal: CostTerms
    eps: float
    penalty_weights: tuple[float, ...]


@dataclass(frozen=True)
class CsqpSettings:
    termination_tolerance: float
    max_qp_iters: int
    eps_abs: float
    eps_rel: float
    use_filter_line_search: bool


@dataclass(frozen=True)
class SolverSpec:
    csqp: CsqpSettings
    fddp_th_stop: float
    sqp_termination_tolerance: float
    sqp_use_filter_line_search: bool
    profiles: dict[str, int]
    default_profile: str
    initial_solve_max_iters: int


@dataclass(frozen=True)
class ExternalForce:
    frame: str
    force_world: np.ndarray
    t_start: float
    duration: float


@dataclass(frozen=True)
class Variant:
    name: str
    obstacle_motions: dict[str, Motion]
    external_force: ExternalForce | None


@dataclass(frozen=True)
class SimulationSpec:
    sim_dt: float
    mpc_period: float
    duration: float
    goal_sequence: tuple[str, ...]
    switch_period: float
    success_position_tol: float
    success_rotation_tol: float
    at_target_position_tol: float
    at_target_joint_speed_tol: float


@dataclass(frozen=True)
class OpenLoopSpec:
    start_goal: str
    target_goal: str
    max_iters: int


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str
    robot: RobotSpec
    robot_capsules: tuple[RobotCapsule, ...]
    obstacles: tuple[Obstacle, ...]
    default_K: int
    max_K: int
    q0: np.ndarray
    v0: np.ndarray
    goals: tuple[Goal, ...]
    ocp: OcpSpec
    solver: SolverSpec
    simulation: SimulationSpec
    variants: dict[str, Variant]
    open_loop: OpenLoopSpec
    # (capsule, obstacle) indices in priority order when the file lists its pairs; None: the rule
    pair_list: tuple[tuple[int, int], ...] | None = None
    self_collision: SelfCollisionSpec = SelfCollisionSpec()

    def goal(self, name: str) -> Goal:
        for goal in self.goals:
            if goal.name == name:
                return goal
        raise KeyError(f"scenario {self.name!r} has no goal {name!r} (has {[g.name for g in self.goals]})")

    def collision_pairs(self, K: int | None = None) -> list[tuple[int, int]]:
        """(capsule index, obstacle index) of the first K pairs: the file's explicit pair list, or
        the ordered-pair rule (for each obstacle, each capsule in priority order)."""
        K = self.default_K if K is None else K
        if self.pair_list is not None:
            pairs = list(self.pair_list)
        else:
            pairs = [(c, o) for o in range(len(self.obstacles)) for c in range(len(self.robot_capsules))]
        if not 1 <= K <= len(pairs):
            raise ValueError(f"K = {K} pairs requested; scenario {self.name!r} has 1..{len(pairs)}")
        return pairs[:K]

    def with_variant(self, name: str) -> Scenario:
        """The scenario with a variant's obstacle motions applied (the force stays in `variants`)."""
        if name not in self.variants:
            raise KeyError(f"unknown variant {name!r}; valid: {sorted(self.variants)}")
        motions = self.variants[name].obstacle_motions
        obstacles = tuple(
            Obstacle(o.name, o.shape, o.center, o.rpy, motions.get(o.name, o.motion)) for o in self.obstacles
        )
        return _replace(self, obstacles=obstacles)


def _replace(scenario: Scenario, **changes) -> Scenario:
    import dataclasses

    return dataclasses.replace(scenario, **changes)


# ----------------------------------------------------------------------------------------------
# validation helpers
# ----------------------------------------------------------------------------------------------


def _is_free_text(key: str) -> bool:
    return key in ("description", "note") or key.endswith("_note")


class _Node:
    """A dict being read: each key taken is ticked off, leftovers are reported as unknown."""

    def __init__(self, source: str, path: str, data: Any):
        if not isinstance(data, dict):
            raise ScenarioError(source, path or "<root>", f"expected an object, got {type(data).__name__}")
        self.source, self.path, self.data = source, path, data
        self.taken: set[str] = set()

    def _sub(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, reason: str) -> ScenarioError:
        return ScenarioError(self.source, self._sub(key), reason)

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ...) -> Any:
        self.taken.add(key)
        if key not in self.data:
            if default is ...:
                raise self.error(key, "missing required field")
            return default
        return self.data[key]

    def node(self, key: str, default: Any = ...) -> _Node:
        return _Node(self.source, self._sub(key), self.raw(key, {} if default is ... else default))

    def number(self, key: str, default: Any = ..., positive: bool = False, nonneg: bool = False) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {value}")
        if positive and value <= 0:
            raise self.error(key, f"must be > 0, got {value}")
        if nonneg and value < 0:
            raise self.error(key, f"must be >= 0, got {value}")
        return float(value)

    def integer(self, key: str, default: Any = ..., minimum: int | None = None) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected an integer, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be >= {minimum}, got {value}")
        return value

    def boolean(self, key: str, default: Any = ...) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, f"expected true/false, got {value!r}")
        return value

    def text(self, key: str, default: Any = ..., choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise self.error(key, f"expected a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.error(key, f"{value!r} is not one of {list(choices)}")
        return value

    def describes(self, key: str, implemented: str) -> None:
        """A field that names a method (optional): it must name the one csqp implements, since
        nothing reads it to pick another (an "rk4" integrator would be silently ignored)."""
        value = self.text(key, implemented)
        if not value.startswith(implemented):
            raise self.error(key, f"csqp implements only {implemented!r} here; the text must start with it, got {value!r}")

    def vector(self, key: str, length: int | None = None, default: Any = ..., positive: bool = False) -> np.ndarray:
        value = self.raw(key, default)
        if not isinstance(value, (list, tuple)) or any(
            isinstance(v, bool) or not isinstance(v, (int, float)) for v in value
        ):
            raise self.error(key, f"expected a list of numbers, got {value!r}")
        array = np.asarray(value, dtype=float)
        if length is not None and array.size != length:
            raise self.error(key, f"expected {length} numbers, got {array.size}")
        if not np.all(np.isfinite(array)):
            raise self.error(key, "must be finite (found NaN or inf)")
        if positive and np.any(array <= 0):
            raise self.error(key, f"all entries must be > 0, got {value}")
        array.setflags(write=False)
        return array

    def matrix(self, key: str, rows: int, cols: int) -> np.ndarray:
        value = self.raw(key)
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise self.error(key, f"expected a {rows}x{cols} matrix of numbers") from None
        if array.shape != (rows, cols):
            raise self.error(key, f"expected a {rows}x{cols} matrix, got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise self.error(key, "must be finite (found NaN or inf)")
        return array

    def items(self, key: str, default: Any = ...) -> list[_Node]:
        value = self.raw(key, default)
        if not isinstance(value, list):
            raise self.error(key, f"expected a list, got {type(value).__name__}")
        return [_Node(self.source, f"{self._sub(key)}[{i}]", item) for i, item in enumerate(value)]

    def done(self) -> None:
        unknown = [k for k in self.data if k not in self.taken and not _is_free_text(k)]
        if unknown:
            raise self.error(unknown[0], "unknown key")


# ----------------------------------------------------------------------------------------------
# readers, one per section
# ----------------------------------------------------------------------------------------------


# The method-naming fields of a scenario and the start of what csqp implements for each: the
# cost residuals, the form of the node rows (swept rows are chosen by OcpOptions.safety, not by
# the file), the penalty alternative, the semi-implicit Euler integrators, the quasi-static
# initial guess, the zero-order hold (feedback is an option), the shifted warm start, and
# obstacles measured at each update (csqp.prediction). Prose fields (description, notes, the
# pair rule, the baseline's other settings) stay free text.
IMPLEMENTED = {
    "goal_residual": "log6(T_goal^-1 * T_ee(q))",
    "state_reference": "x_init = (q_init, 0)",
    "control_residual": "u - g(q)",
    "initial_guess": "xs = x0 repeated, us = gravity torque",
    "integrator": "semi-implicit Euler",
    "constraint_form": "d_ij(q_t) - eps >= 0",
    "constraint_jacobian": "n^T (J_A(p_A) - J_B(p_B))",
    "penalty_form": "sum over pairs of w_pen * 0.5 * min(d_ij - eps, 0)^2",
    "simulation_integrator": "semi-implicit Euler on pinocchio.aba",
    "simulation_control": "zero-order hold of u_0",
    "simulation_warm_start": "previous solution shifted",
    "simulation_obstacle_knowledge": "the MPC sees the obstacle's current pose at each update",
}

ROBOT_SOURCES = ("example-robot-data", "urdf")


def robot_spec(data: dict, source: str = "<robot>", base_dir: str | Path | None = None) -> RobotSpec:
    """A scenario's `robot` section on its own (e.g. {"example_robot_data_name": "ur5"}), validated."""
    return _read_robot(_Node(source, "robot", data), None, Path(base_dir) if base_dir is not None else Path.cwd())


def _read_robot(node: _Node, nq: int | None, base_dir: Path) -> RobotSpec:
    source = node.text("source", "example-robot-data", choices=ROBOT_SOURCES)
    if source == "example-robot-data":
        name = node.text("example_robot_data_name", choices=tuple(sorted(CATALOG)))
        legacy = f"example-robot-data robots/{CATALOG[name].urdf}"
        if node.has("urdf") and node.text("urdf") != legacy:  # a second, different source would be ignored
            raise node.error("urdf", f"with source example-robot-data the URDF is the catalog's ({legacy!r}); use source 'urdf' for a file")
        try:
            urdf, srdf = catalog_files(name)
        except RuntimeError as error:  # example-robot-data missing
            raise node.error("example_robot_data_name", str(error)) from None
        if node.has("srdf"):
            srdf = (base_dir / node.text("srdf")).resolve()
    else:
        if node.has("example_robot_data_name"):
            raise node.error("example_robot_data_name", "is for source example-robot-data; this robot comes from robot.urdf")
        urdf = (base_dir / node.text("urdf")).resolve()
        srdf = (base_dir / node.text("srdf")).resolve() if node.has("srdf") else None
        name = urdf.stem
    for key, path in (("urdf", urdf), ("srdf", srdf)):
        if path is not None and not path.is_file():
            raise node.error(key, f"no such file: {path}")
    locked_node = node.node("locked_joints", dict(CATALOG[name].locked_joints) if source == "example-robot-data" else {})
    locked = {joint: locked_node.number(joint) for joint in list(locked_node.data) if not _is_free_text(joint)}
    locked_node.done()

    def optional(key: str, positive: bool = False) -> np.ndarray | None:
        return node.vector(key, nq, positive=positive) if node.has(key) else None

    spec = RobotSpec(
        source=source,
        name=name,
        urdf=urdf,
        srdf=srdf,
        locked_joints=locked,
        armature=optional("armature"),
        end_effector_frame=node.text("end_effector_frame", CATALOG[name].end_effector_frame if source == "example-robot-data" else ...),
        joint_limits_used_in_ocp=node.boolean("joint_limits_used_in_ocp", False),
        torque_limits_used_in_ocp=node.boolean("torque_limits_used_in_ocp", False),
        effort_limit=optional("effort_limit_reference", positive=True),
        position_lower=optional("position_lower"),
        position_upper=optional("position_upper"),
    )
    if spec.armature is not None and np.any(spec.armature < 0):
        raise node.error("armature", "must be >= 0")
    if spec.position_lower is not None and spec.position_upper is not None and np.any(spec.position_lower >= spec.position_upper):
        raise node.error("position_lower", "must be below position_upper")
    node.done()
    return spec


def _read_capsule(node: _Node) -> RobotCapsule:
    capsule = RobotCapsule(
        name=node.text("name"),
        frame=node.text("frame"),
        translation=node.vector("translation", 3),
        rpy=node.vector("rpy", 3, default=[0.0, 0.0, 0.0]),
        radius=node.number("radius", positive=True),
        length=node.number("length", nonneg=True),
    )
    node.done()
    return capsule


_MOTION_TYPES = ("static", "sinusoid", "waypoints")
SAFETY_FORMS = ("nodes", "swept", "sampled")  # the collision rows' forms (csqp.constraints builds them)


def _read_motion(node: _Node) -> Motion:
    kind = node.text("type", choices=_MOTION_TYPES)
    if kind == "static":
        motion = Motion()
    elif kind == "sinusoid":
        axis = node.vector("axis", 3)
        if np.linalg.norm(axis) == 0:
            raise node.error("axis", "must be a non-zero vector")
        motion = Motion(
            type=kind,
            axis=axis,
            amplitude=node.number("amplitude"),
            period=node.number("period", positive=True),
            phase=node.number("phase", 0.0),
        )
    else:
        times = node.vector("times")
        points = node.matrix("points", times.size, 3)
        if times.size == 0 or np.any(np.diff(times) <= 0):
            raise node.error("times", "must be a non-empty, strictly increasing list")
        motion = Motion(type=kind, times=times, points=points)
    node.done()
    return motion


def _read_obstacle(node: _Node) -> Obstacle:
    name = node.text("name")
    shape = SHAPES[node.text("type", choices=tuple(SHAPES))].read(node)
    obstacle = Obstacle(
        name=name,
        shape=shape,
        center=node.vector("center", 3),
        rpy=_read_orientation(node),
        motion=_read_motion(node.node("motion", {"type": "static"})),
    )
    node.done()
    return obstacle


def _read_self_collision(node: _Node) -> SelfCollisionSpec:
    raw = node.raw("exclude", [])
    if not isinstance(raw, list) or any(not isinstance(i, list) or len(i) != 2 or not all(isinstance(n, str) for n in i) for i in raw):
        raise node.error("exclude", "expected a list of [link, link] name pairs")
    exclude = [(a, b) for a, b in raw]
    safety = node.raw("safety", None)
    if safety is not None and safety not in SAFETY_FORMS:
        raise node.error("safety", f"expected one of {list(SAFETY_FORMS)}, got {safety!r}")
    spec = SelfCollisionSpec(pairs=node.integer("pairs", 0, minimum=0), eps=node.number("eps", 0.01, nonneg=True), exclude=tuple(exclude),
                             safety=safety)  # fmt: skip
    node.done()
    return spec


def _read_pair_list(node: _Node, capsules: list[str], obstacles: list[str]) -> tuple[tuple[int, int], ...]:
    """`pairs`: [[capsule name, obstacle name], ...] in priority order (the first K are used)."""
    raw = node.raw("pairs")
    if not isinstance(raw, list) or not raw:
        raise node.error("pairs", "expected a non-empty list of [capsule, obstacle] name pairs")
    out = []
    for i, item in enumerate(raw):
        if not (isinstance(item, list) and len(item) == 2 and all(isinstance(n, str) for n in item)):
            raise node.error(f"pairs[{i}]", f"expected [capsule name, obstacle name], got {item!r}")
        if item[0] not in capsules:
            raise node.error(f"pairs[{i}]", f"unknown robot capsule {item[0]!r}; valid: {capsules}")
        if item[1] not in obstacles:
            raise node.error(f"pairs[{i}]", f"unknown obstacle {item[1]!r}; valid: {obstacles}")
        pair = (capsules.index(item[0]), obstacles.index(item[1]))
        if pair in out:
            raise node.error(f"pairs[{i}]", f"{item!r} is listed twice")
        out.append(pair)
    return tuple(out)


def _read_orientation(node: _Node) -> np.ndarray:
    """The obstacle's orientation as rpy, from at most one of `rpy`, `quaternion_xyzw` or
    `rotation_matrix` (identity without any)."""
    given = [key for key in ("rpy", "quaternion_xyzw", "rotation_matrix") if node.has(key)]
    if len(given) > 1:
        raise node.error(given[1], f"give one orientation, not {' and '.join(given)}")
    if not given or given[0] == "rpy":
        return node.vector("rpy", 3, default=[0.0, 0.0, 0.0])
    if given[0] == "quaternion_xyzw":
        x, y, z, w = node.vector("quaternion_xyzw", 4)
        norm = math.sqrt(x * x + y * y + z * z + w * w)
        if abs(norm - 1.0) > 1e-6:
            raise node.error("quaternion_xyzw", f"must have unit norm, got {norm}")
        x, y, z, w = x / norm, y / norm, z / norm, w / norm
        rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                             [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                             [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])  # fmt: skip
    else:
        rotation = node.matrix("rotation_matrix", 3, 3)
        if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-6 or np.linalg.det(rotation) < 0:
            raise node.error("rotation_matrix", "is not a rotation (R^T R != I or det < 0)")
    rpy = matrix_to_rpy(rotation)
    rpy.setflags(write=False)
    return rpy


def _read_goal(node: _Node, nq: int, ee_frame: str) -> Goal:
    rotation = node.matrix("rotation_matrix", 3, 3)
    if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-6 or np.linalg.det(rotation) < 0:
        raise node.error("rotation_matrix", "is not a rotation (R^T R != I or det < 0)")
    if node.has("quaternion_xyzw"):
        quat = node.vector("quaternion_xyzw", 4)
        if abs(np.linalg.norm(quat) - 1.0) > 1e-6:
            raise node.error("quaternion_xyzw", "must have unit norm")
    goal = Goal(
        name=node.text("name"),
        frame=node.text("frame", choices=(ee_frame,)),  # the OCP's goal cost is on the end effector
        translation=node.vector("translation", 3),
        rotation=rotation,
        q_ik=node.vector("q_ik", nq) if node.has("q_ik") else None,
    )
    node.done()
    return goal


def _read_cost(node: _Node, nq: int, terminal: bool) -> CostTerms:
    goal = node.node("goal_placement")
    goal_weight = goal.number("weight", nonneg=True)
    goal.describes("residual", IMPLEMENTED["goal_residual"])
    goal.text("activation", "quadratic", choices=("quadratic",))
    goal.done()
    state = node.node("state_reg")
    state_weight = state.number("weight", nonneg=True)
    state.describes("reference", IMPLEMENTED["state_reference"])
    diag_q = state.vector("diag_q", nq)
    diag_v = state.vector("diag_v", nq)
    state.done()
    control_weight, control_diag = 0.0, np.zeros(nq)
    if not terminal:
        control = node.node("control_reg")
        control_weight = control.number("weight", nonneg=True)
        control.describes("residual", IMPLEMENTED["control_residual"])
        control_diag = control.vector("diag", nq)
        control.done()
    for key, diag in (("state_reg.diag_q", diag_q), ("state_reg.diag_v", diag_v), ("control_reg.diag", control_diag)):
        if np.any(diag < 0):
            raise node.error(key, "weights must be >= 0")
    node.done()
    return CostTerms(goal_weight, state_weight, diag_q, diag_v, control_weight, control_diag)


def _read_ocp(node: _Node, nq: int) -> OcpSpec:
    N = node.integer("N", minimum=1)
    dt = node.number("dt", positive=True)
    node.describes("integrator", IMPLEMENTED["integrator"])
    running = _read_cost(node.node("running_cost"), nq, terminal=False)
    terminal = _read_cost(node.node("terminal_cost"), nq, terminal=True)
    constraint = node.node("collision_constraint")
    constraint.describes("form", IMPLEMENTED["constraint_form"])
    constraint.describes("jacobian", IMPLEMENTED["constraint_jacobian"])
    eps = constraint.number("eps", nonneg=True)
    constraint.done()
    penalty = node.node("penalty_alternative", {})
    penalty.describes("form", IMPLEMENTED["penalty_form"])
    weights = tuple(penalty.vector("weights", default=[10.0, 100.0], positive=True))
    penalty.done()
    node.done()
    return OcpSpec(N, dt, running, terminal, eps, weights)


def _read_solver(node: _Node) -> SolverSpec:
    csqp_node = node.node("csqp")
    csqp_settings = CsqpSettings(
        termination_tolerance=csqp_node.number("termination_tolerance", positive=True),
        max_qp_iters=csqp_node.integer("max_qp_iters", minimum=1),
        eps_abs=csqp_node.number("eps_abs", nonneg=True),
        eps_rel=csqp_node.number("eps_rel", nonneg=True),
        use_filter_line_search=csqp_node.boolean("use_filter_line_search", True),
    )
    csqp_node.text("others", "")
    csqp_node.done()
    fddp = node.node("fddp", {})
    th_stop = fddp.number("th_stop", 1e-8, positive=True)
    fddp.done()
    sqp = node.node("sqp", {})
    sqp_tol = sqp.number("termination_tolerance", 1e-4, positive=True)
    sqp_filter = sqp.boolean("use_filter_line_search", True)
    sqp.done()
    profiles_node = node.node("profiles")
    profiles = {}
    for name in list(profiles_node.data):
        if _is_free_text(name):
            continue
        profile = profiles_node.node(name)
        profiles[name] = profile.integer("max_sqp_iters_per_mpc_step", minimum=1)
        profile.done()
    profiles_node.done()
    default_profile = node.text("default_profile", choices=tuple(profiles))
    initial = node.node("initial_solve", {})
    initial_iters = initial.integer("max_iters", 100, minimum=1)
    initial.describes("init", IMPLEMENTED["initial_guess"])
    initial.done()
    node.done()
    return SolverSpec(csqp_settings, th_stop, sqp_tol, sqp_filter, profiles, default_profile, initial_iters)


def _read_simulation(node: _Node, goal_names: set[str]) -> SimulationSpec:
    for key in ("integrator", "control", "warm_start", "obstacle_knowledge"):
        node.describes(key, IMPLEMENTED[f"simulation_{key}"])
    schedule = node.node("goal_schedule")
    sequence = schedule.raw("sequence")
    if not isinstance(sequence, list) or not sequence or any(not isinstance(s, str) or s not in goal_names for s in sequence):
        raise schedule.error("sequence", f"must be a non-empty list of goal names from {sorted(goal_names)}")
    switch_period = schedule.number("switch_period", positive=True)
    schedule.done()
    success = node.node("success")
    at_target = node.node("at_target_classification", {})
    spec = SimulationSpec(
        sim_dt=node.number("sim_dt", positive=True),
        mpc_period=node.number("mpc_period", positive=True),
        duration=node.number("duration", positive=True),
        goal_sequence=tuple(sequence),
        switch_period=switch_period,
        success_position_tol=success.number("position_tol", positive=True),
        success_rotation_tol=success.number("rotation_tol", positive=True),
        at_target_position_tol=at_target.number("position_tol", 0.02, positive=True),
        at_target_joint_speed_tol=at_target.number("joint_speed_tol", 0.05, positive=True),
    )
    success.done()
    at_target.done()
    ratio = spec.mpc_period / spec.sim_dt
    if abs(ratio - round(ratio)) > 1e-9:
        raise node.error("mpc_period", "must be a whole multiple of sim_dt")
    node.done()
    return spec


def _read_variant(name: str, node: _Node, obstacle_names: set[str]) -> Variant:
    motions_node = node.node("obstacles_motion", {})
    motions = {}
    for obstacle in list(motions_node.data):
        if obstacle not in obstacle_names:
            raise motions_node.error(obstacle, f"unknown obstacle; valid: {sorted(obstacle_names)}")
        motions[obstacle] = _read_motion(motions_node.node(obstacle))
    motions_node.done()
    force = None
    if node.has("external_force"):
        f = node.node("external_force")
        force = ExternalForce(
            frame=f.text("frame"),
            force_world=f.vector("force_world", 3),
            t_start=f.number("t_start", nonneg=True),
            duration=f.number("duration", nonneg=True),  # 0: an explicit "no push"
        )
        f.done()
    node.done()
    return Variant(name, motions, force)


def _fitted_capsules(spec: RobotSpec, source: str) -> tuple[RobotCapsule, ...]:
    """Capsules fitted to the robot's collision geometry (a scenario without `robot_capsules`)."""
    try:
        fits = fitted_capsules(spec.urdf, spec.srdf, spec.locked_joints)
    except RobotSourceError as error:
        raise ScenarioError(source, error.field, error.reason) from None
    return tuple(f.capsule for f in fits)


def _parse(data: Any, source: str, base_dir: Path) -> Scenario:
    root = _Node(source, "", data)
    root.raw("conventions", {})
    initial = root.node("initial_state")
    q0 = initial.vector("q")
    nq = q0.size
    v0 = initial.vector("v", nq)
    initial.done()
    robot = _read_robot(root.node("robot"), nq, base_dir)
    if root.has("robot_capsules"):
        capsules = tuple(_read_capsule(n) for n in root.items("robot_capsules"))
    else:
        capsules = _fitted_capsules(robot, source)
    obstacles = tuple(_read_obstacle(n) for n in root.items("obstacles"))
    for key, names in (("robot_capsules", [c.name for c in capsules]), ("obstacles", [o.name for o in obstacles])):
        if not names:
            raise root.error(key, "must not be empty")
        if len(set(names)) != len(names):
            raise root.error(key, f"names must be unique, got {names}")
    pairs = root.node("collision_pairs")
    pairs.text("rule", "")
    explicit = _read_pair_list(pairs, [c.name for c in capsules], [o.name for o in obstacles]) if pairs.has("pairs") else None
    max_K = len(explicit) if explicit is not None else len(capsules) * len(obstacles)
    default_K = pairs.integer("default_K", minimum=1)
    declared_max = pairs.integer("max_K", max_K, minimum=1)
    if declared_max != max_K:
        raise pairs.error("max_K", f"is {declared_max} but {'the pair list has' if explicit else 'capsules x obstacles ='} {max_K}")
    if default_K > max_K:
        raise pairs.error("default_K", f"must be <= {max_K}")
    pairs.done()
    self_collision = _read_self_collision(root.node("self_collision", {}))
    goals = tuple(_read_goal(n, nq, robot.end_effector_frame) for n in root.items("goals"))
    goal_names = {g.name for g in goals}
    if len(goal_names) != len(goals) or not goals:
        raise root.error("goals", "must be a non-empty list with unique names")
    ocp = _read_ocp(root.node("ocp"), nq)
    solver = _read_solver(root.node("solver"))
    simulation = _read_simulation(root.node("simulation"), goal_names)
    variants_node = root.node("variants", {})
    variants = {"static": Variant("static", {}, None)}
    for name in list(variants_node.data):
        variants[name] = _read_variant(name, variants_node.node(name), {o.name for o in obstacles})
    variants_node.done()
    open_loop_node = root.node("open_loop")
    open_loop = OpenLoopSpec(
        start_goal=open_loop_node.text("start_goal", choices=tuple(goal_names)),
        target_goal=open_loop_node.text("target_goal", choices=tuple(goal_names)),
        max_iters=open_loop_node.integer("max_iters", 200, minimum=1),
    )
    open_loop_node.done()
    scenario = Scenario(
        name=root.text("name"),
        source=source,
        robot=robot,
        robot_capsules=capsules,
        obstacles=obstacles,
        default_K=default_K,
        max_K=max_K,
        pair_list=explicit,
        self_collision=self_collision,
        q0=q0,
        v0=v0,
        goals=goals,
        ocp=ocp,
        solver=solver,
        simulation=simulation,
        variants=variants,
        open_loop=open_loop,
    )
    root.done()
    return scenario


def parse(data: Any, source: str = "<memory>", base_dir: str | Path | None = None) -> Scenario:
    """Validate a scenario document already in memory (e.g. a generated scene); errors name `source`.
    Relative robot files resolve against `base_dir` (default: the current directory)."""
    return _parse(data, source, Path(base_dir) if base_dir is not None else Path.cwd())


def resolve(path_or_name: str | Path) -> Path:
    """A bundled scenario name (e.g. 'panda_sphere') or a path to a JSON/YAML file."""
    if str(path_or_name) in BUNDLED:
        return Path(str(resources.files("csqp") / "data" / "scenarios" / BUNDLED[str(path_or_name)]))
    return Path(path_or_name)


def load(path: str | Path = DEFAULT_SCENARIO) -> Scenario:
    """Load and validate a scenario file; raise ScenarioError naming the file, field and reason."""
    file = resolve(path)
    source = str(file)
    if not file.is_file():
        raise ScenarioError(source, "<file>", f"no such file (bundled scenarios: {sorted(BUNDLED)})")
    text = file.read_text()
    try:
        if file.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as exc:  # parser errors of either format
        raise ScenarioError(source, "<file>", f"cannot parse: {exc}") from None
    return _parse(data, source, file.parent)

