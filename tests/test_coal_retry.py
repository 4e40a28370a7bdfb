"""A coal query without an answer is retried at looser tolerances; one that never answers is a
status naming its pair and node, never an aborted solve (issue 18 part 3).

The fixture (tests/data/coal_strict_failure.json) places colmpc scene 2's ellipsoid where coal
finds no distance to link7's capsule at the strict tolerances but does one rung looser.
"""

from __future__ import annotations

import ctypes
import json
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest

import codegen.coal_external as coal_external
from csqp.geometry.coal_callback import TOLERANCE_LADDER, CoalDistance, distance_request
from csqp.native import native_solver
from csqp.ocp import OCP, OcpOptions
from csqp.robot import load_robot
from csqp.scenario import load
from csqp.solver import Status

DATA = Path(__file__).parent / "data"
SCENES = Path(__file__).parents[1] / "csqp" / "data" / "scenarios"
FIXTURE = json.loads((DATA / "coal_strict_failure.json").read_text())


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    """colmpc scene 2 with obstacle1 at the fixture's pose as its only obstacle and one pair."""
    raw = json.loads((SCENES / f"{FIXTURE['scenario']}.json").read_text())
    obstacle = next(o for o in raw["obstacles"] if o["name"] == FIXTURE["obstacle"])
    obstacle.pop("rpy")
    obstacle.update(center=FIXTURE["center"], rotation_matrix=FIXTURE["rotation_matrix"])
    raw["obstacles"] = [obstacle]
    raw["collision_pairs"] = {"pairs": [[FIXTURE["capsule"], FIXTURE["obstacle"]]], "default_K": 1, "max_K": 1}
    path = tmp_path_factory.mktemp("coal_retry") / "scene.json"
    path.write_text(json.dumps(raw))
    return path


@pytest.fixture(scope="module")
def poses(scene) -> tuple[np.ndarray, np.ndarray, object, object]:
    """(capsule pose, obstacle pose) as 12-vectors at q0, and the two shapes."""
    scenario = load(scene)
    robot = load_robot(scenario)
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, scenario.q0)
    capsule = next(c for c in robot.capsules if c.spec.name == FIXTURE["capsule"])
    placement = data.oMi[capsule.joint_id] * capsule.placement_in_joint
    pose_a = np.concatenate([placement.translation, placement.rotation.ravel(order="F")])
    pose_b = np.concatenate([FIXTURE["center"], np.array(FIXTURE["rotation_matrix"]).ravel(order="F")])
    return pose_a, pose_b, capsule.spec.shape, scenario.obstacles[0].shape


def _coal(shape_a, shape_b, pose_a, pose_b, gjk: float, epa: float) -> float:
    transforms = [coal.Transform3s(p[3:].reshape(3, 3, order="F"), p[:3]) for p in (pose_a, pose_b)]
    result = coal.DistanceResult()
    return coal.distance(shape_a.to_coal(), transforms[0], shape_b.to_coal(), transforms[1], distance_request(gjk, epa), result)


@pytest.fixture(scope="module")
def looser(poses) -> float:
    """The fixture's distance at the second rung; skips if this coal answers at the strict one."""
    pose_a, pose_b, shape_a, shape_b = poses
    if abs(_coal(shape_a, shape_b, pose_a, pose_b, *TOLERANCE_LADDER[0])) < 1e300:
        pytest.skip(f"coal {coal.__version__} answers the fixture at the strict tolerance: it needs a new failing pose")
    return _coal(shape_a, shape_b, pose_a, pose_b, *TOLERANCE_LADDER[1])


def test_the_python_callback_answers_at_the_next_tolerance(poses, looser):
    pose_a, pose_b, shape_a, shape_b = poses
    distance = CoalDistance(shape_a, shape_b, "fixture")
    d = float(distance(pose_a, pose_b))
    assert d == looser and -0.1 < d < 0  # the 7.8 cm penetration
    assert distance.retries == 1


def test_the_cpp_external_answers_at_the_next_tolerance_and_counts_it(poses, looser, tmp_path):
    pose_a, pose_b, shape_a, shape_b = poses
    library = coal_external.build_coal_external([(shape_a, shape_b)], tmp_path)
    d, gradient = coal_external.CoalExternals.load(library).gradient(0, pose_a, pose_b)
    assert float(d) == pytest.approx(looser, abs=1e-12)
    assert np.isfinite(np.array(gradient)).all()
    counts = [ctypes.c_int() for _ in range(3)]
    ctypes.CDLL(str(library)).csqp_coal_counters(*(ctypes.byref(c) for c in counts))
    assert [c.value for c in counts] == [1, 0, -1]  # one retry, no failure


def test_the_generated_solver_recovers_by_retrying(scene, looser, build_cache):
    scenario = load(scene)
    ocp = OCP(scenario, load_robot(scenario), OcpOptions(K=1, distance_backend="coal"))
    solver = native_solver(ocp, cache_dir=build_cache)
    x0 = np.concatenate([scenario.q0, np.zeros(ocp.nq)])
    result = solver.solve(x0, ocp.params(scenario.goals[0].name), max_iter=3)
    assert result.status is not Status.EVAL_FAILED and result.status.usable
    assert result.distance_retries >= ocp.N  # every node starts at q0: each query needs the retry
    assert np.isfinite(result.us).all()


def test_an_unrecoverable_query_names_its_pair_and_node(scene, looser, build_cache, monkeypatch):
    """With the strict rung alone, nothing answers: the solve stops at the warm start with a status."""
    monkeypatch.setattr(coal_external, "TOLERANCE_LADDER", TOLERANCE_LADDER[:1])
    scenario = load(scene)
    ocp = OCP(scenario, load_robot(scenario), OcpOptions(K=1, distance_backend="coal"))
    solver = native_solver(ocp, cache_dir=build_cache / "strict")
    x0 = np.concatenate([scenario.q0, np.zeros(ocp.nq)])
    result = solver.solve(x0, ocp.params(scenario.goals[0].name), max_iter=3)
    assert result.status is Status.EVAL_FAILED and result.iterations == 0
    assert result.message == f"coal found no distance for pair {ocp.pairs[0].name!r} at any tolerance at node 0"
    assert result.eval_failures == 1 and result.distance_retries == 0
    assert np.isfinite(result.xs).all() and np.isfinite(result.us).all()


def test_the_python_reference_names_the_pair(scene, looser, monkeypatch):
    import csqp.geometry.coal_callback as coal_callback
    from csqp.solver.sqp import SQPSolver

    monkeypatch.setattr(coal_callback, "TOLERANCE_LADDER", TOLERANCE_LADDER[:1])
    scenario = load(scene)
    ocp = OCP(scenario, load_robot(scenario), OcpOptions(K=1, distance_backend="coal"))
    x0 = np.concatenate([scenario.q0, np.zeros(ocp.nq)])
    result = SQPSolver(ocp).solve(x0, ocp.params(scenario.goals[0].name), max_iter=3)
    assert result.status is Status.EVAL_FAILED and result.eval_failures == 1
    assert ocp.pairs[0].name in result.message and "at every tolerance" in result.message
