"""Scenario loading: the bundled file parses, and every kind of bad file is named precisely."""

import copy
import json

import numpy as np
import pinocchio as pin
import pytest

from csqp import robot as robot_module
from csqp import scenario as scenario_module
from csqp.scenario import ScenarioError
from csqp.shapes import Box, ConvexMesh, Ellipsoid, rpy_to_matrix


@pytest.fixture(scope="module")
def raw():
    return json.loads(scenario_module.resolve("panda_sphere").read_text())


def _write(tmp_path, data, name="s.json"):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def test_bundled_scenario_matches_the_shared_one(scenario):
    assert scenario.name == "panda_sphere_avoidance_v1"
    assert scenario.ocp.N == 20 and scenario.ocp.dt == 0.05 and scenario.ocp.eps == 0.05
    assert scenario.max_K == 48 and scenario.default_K == 5
    assert scenario.collision_pairs(5) == [(0, 0), (1, 0), (2, 0), (3, 0), (4, 0)]
    assert scenario.collision_pairs(13)[-1] == (0, 1)
    assert set(scenario.variants) == {"static", "moving_obstacle", "ee_push"}


def test_robot_model(robot, scenario):
    assert robot.model.nq == robot.model.nv == 7
    assert np.allclose(robot.model.armature, 0.1)
    assert [c.name for c in robot.capsules] == [c.name for c in scenario.robot_capsules]


def test_yaml_with_same_keys_loads(tmp_path, raw):
    import yaml
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    assert scenario_module.load(path).name == raw["name"]


def _mutated(raw, edit):
    data = copy.deepcopy(raw)
    edit(data)
    return data


BAD_FILES = [
    ("unknown key", lambda d: d["ocp"].update(horizon=3), "ocp.horizon", "unknown key"),
    ("wrong length", lambda d: d["initial_state"].update(v=[0.0] * 6), "initial_state.v", "expected 7 numbers"),
    ("radius", lambda d: d["robot_capsules"][2].update(radius=0.0), "robot_capsules[2].radius", "must be > 0"),
    ("nan", lambda d: d["goals"][0].update(translation=[0.5, float("nan"), 0.2]), "goals[0].translation", "finite"),
    ("nan scalar", lambda d: d["ocp"].update(dt=float("nan")), "ocp.dt", "finite"),
    ("type", lambda d: d["obstacles"][0].update(type="torus"), "obstacles[0].type", "not one of"),
    ("missing", lambda d: d["ocp"].pop("N"), "ocp.N", "missing"),
    ("motion", lambda d: d["obstacles"][0].update(motion={"type": "sinusoid", "axis": [0, 0, 0], "amplitude": 1, "period": 1}),
     "obstacles[0].motion.axis", "non-zero"),
    ("variant obstacle", lambda d: d["variants"]["moving_obstacle"]["obstacles_motion"].update(ghost={"type": "static"}),
     "variants.moving_obstacle.obstacles_motion.ghost", "unknown obstacle"),
    ("rotation", lambda d: d["goals"][1].update(rotation_matrix=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]), "goals[1].rotation_matrix", "not a rotation"),
    ("schedule", lambda d: d["simulation"]["goal_schedule"].update(sequence=["A", "C"]), "simulation.goal_schedule.sequence", "goal names"),
    ("urdf", lambda d: d["robot"].update(urdf="ur5.urdf"), "robot.urdf", "the catalog's"),
    ("arm", lambda d: d["robot"].update(example_robot_data_name="ur42"), "robot.example_robot_data_name", "not one of"),
    ("urdf file", lambda d: d["robot"].update(source="urdf", urdf="missing.urdf", example_robot_data_name=None) or d["robot"].pop("example_robot_data_name"), "robot.urdf", "no such file"),
    ("push window", lambda d: d["variants"]["ee_push"]["external_force"].update(duration=-0.1), "variants.ee_push.external_force.duration", ">= 0"),
    ("goal frame", lambda d: d["goals"][0].update(frame="panda_link7"), "goals[0].frame", "not one of ['panda_hand']"),
    ("two orientations", lambda d: d["obstacles"][0].update(rpy=[0, 0, 0], quaternion_xyzw=[0, 0, 0, 1]), "obstacles[0].quaternion_xyzw", "give one"),
    ("quaternion norm", lambda d: d["obstacles"][0].update(quaternion_xyzw=[0, 0, 0, 2]), "obstacles[0].quaternion_xyzw", "unit norm"),
    ("obstacle rotation", lambda d: d["obstacles"][0].update(rotation_matrix=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "obstacles[0].rotation_matrix", "not a rotation"),
    ("pair capsule", lambda d: d["collision_pairs"].update(pairs=[["hand_cap", "sphere_table"], ["elbow", "sphere_table"]]), "collision_pairs.pairs[1]", "unknown robot capsule"),
    ("pair twice", lambda d: d["collision_pairs"].update(pairs=[["hand_cap", "sphere_table"], ["hand_cap", "sphere_table"]], default_K=1, max_K=2), "collision_pairs.pairs[1]", "listed twice"),
    ("pair count", lambda d: d["collision_pairs"].update(pairs=[["hand_cap", "sphere_table"]], default_K=1), "collision_pairs.max_K", "the pair list has 1"),
    # fields that name a method must name the one csqp implements (nothing reads them to choose another)
    ("rk4", lambda d: d["ocp"].update(integrator="rk4"), "ocp.integrator", "semi-implicit Euler"),
    ("plant rk4", lambda d: d["simulation"].update(integrator="rk4 on pinocchio.aba"), "simulation.integrator", "semi-implicit Euler"),
    ("constraint form", lambda d: d["ocp"]["collision_constraint"].update(form="d_dot + xi (d - d_s) >= 0"), "ocp.collision_constraint.form", "d_ij(q_t) - eps >= 0"),
    ("penalty form", lambda d: d["ocp"]["penalty_alternative"].update(form="log barrier"), "ocp.penalty_alternative.form", "min(d_ij - eps, 0)^2"),
    ("control residual", lambda d: d["ocp"]["running_cost"]["control_reg"].update(residual="u"), "ocp.running_cost.control_reg.residual", "u - g(q)"),
    ("warm start", lambda d: d["simulation"].update(warm_start="cold"), "simulation.warm_start", "previous solution shifted"),
    ("description type", lambda d: d["ocp"].update(integrator=4), "ocp.integrator", "expected a string"),
    # one case per remaining kind of raise site
    ("horizon", lambda d: d["ocp"].update(N=0), "ocp.N", "must be >= 1"),
    ("integer", lambda d: d["ocp"].update(N=2.5), "ocp.N", "expected an integer"),
    ("boolean", lambda d: d["robot"].update(joint_limits_used_in_ocp="yes"), "robot.joint_limits_used_in_ocp", "true/false"),
    ("armature", lambda d: d["robot"].update(armature=[-0.1] * 7), "robot.armature", "must be >= 0"),
    ("limits", lambda d: d["robot"].update(position_lower=[1.0] * 7, position_upper=[0.0] * 7), "robot.position_lower", "below position_upper"),
    ("cost weights", lambda d: d["ocp"]["running_cost"]["state_reg"].update(diag_q=[-1.0] * 7), "ocp.running_cost.state_reg.diag_q", "weights must be >= 0"),
    ("mpc period", lambda d: d["simulation"].update(mpc_period=0.0105), "simulation.mpc_period", "whole multiple of sim_dt"),
    ("waypoints", lambda d: d["obstacles"][0].update(motion={"type": "waypoints", "times": [1.0, 0.5], "points": [[0, 0, 0], [1, 0, 0]]}),
     "obstacles[0].motion.times", "strictly increasing"),
    ("points", lambda d: d["obstacles"][0].update(motion={"type": "waypoints", "times": [0.0, 1.0], "points": [[0, 0, 0]]}),
     "obstacles[0].motion.points", "2x3 matrix"),
    ("goals", lambda d: d.update(goals=[]), "goals", "non-empty list"),
    ("obstacle names", lambda d: d["obstacles"].append(dict(d["obstacles"][0])), "obstacles", "names must be unique"),
    ("default K", lambda d: d["collision_pairs"].update(default_K=49), "collision_pairs.default_K", "must be <= 48"),
    ("self exclude", lambda d: d.update(self_collision={"exclude": [["panda_link1"]]}), "self_collision.exclude", "[link, link]"),
    ("pairs list", lambda d: d["collision_pairs"].update(pairs=[]), "collision_pairs.pairs", "non-empty list"),
    ("pair obstacle", lambda d: d["collision_pairs"].update(pairs=[["hand_cap", "wall"]]), "collision_pairs.pairs[0]", "unknown obstacle"),
    ("list type", lambda d: d.update(obstacles={"a": 1}), "obstacles", "expected a list"),
    ("object type", lambda d: d.update(ocp=[1]), "ocp", "expected an object"),
    ("string type", lambda d: d["obstacles"][0].update(name=3), "obstacles[0].name", "expected a string"),
]


@pytest.mark.parametrize("label, edit, field, reason", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_files_name_file_field_and_reason(tmp_path, raw, label, edit, field, reason):
    path = _write(tmp_path, _mutated(raw, edit))
    with pytest.raises(ScenarioError) as error:
        scenario_module.load(path)
    assert error.value.field_path == field
    assert reason in error.value.reason
    assert str(path) in str(error.value)


def test_unknown_frame_is_reported_at_robot_load(tmp_path, raw):
    path = _write(tmp_path, _mutated(raw, lambda d: d["robot_capsules"][4].update(frame="panda_link99")))
    scenario = scenario_module.load(path)
    with pytest.raises(ScenarioError, match=r"robot_capsules\[4\].frame.*panda_link99"):
        robot_module.load_robot(scenario)


def test_unparseable_and_missing_files(tmp_path):
    broken = tmp_path / "broken.json"
    broken.write_text("{ not json")
    with pytest.raises(ScenarioError, match="cannot parse"):
        scenario_module.load(broken)
    with pytest.raises(ScenarioError, match="no such file"):
        scenario_module.load(tmp_path / "absent.json")
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    with pytest.raises(ScenarioError, match="expected an object"):
        scenario_module.load(listed)


def test_every_obstacle_type_is_accepted(tmp_path, raw):
    def add(d):
        d["obstacles"] += [
            {"name": "box", "type": "box", "center": [1, 1, 1], "size": [0.1, 0.2, 0.3], "rpy": [0.1, 0, 0]},
            {"name": "ell", "type": "ellipsoid", "center": [1, 1, 1], "radii": [0.1, 0.2, 0.3]},
            {"name": "cyl", "type": "cylinder", "center": [1, 1, 1], "radius": 0.1, "length": 0.3},
            {"name": "cap", "type": "capsule", "center": [1, 1, 1], "radius": 0.1, "length": 0.3},
            {"name": "mesh", "type": "convex_mesh", "center": [1, 1, 1], "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
             "motion": {"type": "waypoints", "times": [0, 1], "points": [[1, 1, 1], [1, 2, 1]]}},
        ]
        d["collision_pairs"]["max_K"] = 12 * 9

    scenario = scenario_module.load(_write(tmp_path, _mutated(raw, add)))
    shapes = [o.shape for o in scenario.obstacles]
    assert isinstance(shapes[4], Box) and isinstance(shapes[5], Ellipsoid) and isinstance(shapes[8], ConvexMesh)
    assert scenario.obstacles[8].motion.type == "waypoints"


def test_obstacle_orientation_as_quaternion_or_matrix(tmp_path, raw):
    rotation = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # pitch -pi/2: gimbal lock
    rng = np.random.default_rng(0)
    quaternion = rng.normal(size=4)
    quaternion /= np.linalg.norm(quaternion)
    x, y, z, w = quaternion
    from_quaternion = pin.Quaternion(w, x, y, z).toRotationMatrix()  # an independent oracle
    for key, value, expected in (("rotation_matrix", rotation.tolist(), rotation), ("quaternion_xyzw", quaternion.tolist(), from_quaternion)):
        data = copy.deepcopy(raw)
        data["obstacles"][0].pop("rpy", None)
        data["obstacles"][0][key] = value
        loaded = scenario_module.load(_write(tmp_path, data))
        np.testing.assert_allclose(rpy_to_matrix(loaded.obstacles[0].rpy), expected, atol=1e-12)


def test_explicit_pair_list_sets_the_pairs_and_their_order(tmp_path, raw):
    data = copy.deepcopy(raw)
    data["collision_pairs"].update(pairs=[["hand_cap", "sphere_overhead"], ["leftfinger_cap", "sphere_table"]], default_K=2, max_K=2)
    scenario = scenario_module.load(_write(tmp_path, data))
    names = [c.name for c in scenario.robot_capsules]
    assert scenario.collision_pairs() == [(names.index("hand_cap"), 3), (names.index("leftfinger_cap"), 0)]
    assert scenario.collision_pairs(1) == [(names.index("hand_cap"), 3)]
    with pytest.raises(ValueError, match="1..2"):
        scenario.collision_pairs(3)


def test_variant_applies_motion(scenario):
    moving = scenario.with_variant("moving_obstacle")
    assert moving.obstacles[0].motion.type == "sinusoid"
    assert scenario.obstacles[0].motion.type == "static"
    with pytest.raises(KeyError, match="unknown variant"):
        scenario.with_variant("windy")
    with pytest.raises(ValueError, match="1..48"):
        scenario.collision_pairs(49)


def test_a_zero_push_is_an_explicit_no_push(tmp_path, raw):
    from csqp.robot import load_robot
    from csqp.sim import Simulator

    raw["variants"]["ee_push"]["external_force"].update(force_world=[0.0, 0.0, 0.0], duration=0.0)
    path = tmp_path / "no_push.json"
    path.write_text(json.dumps(raw))
    scenario = scenario_module.load(path)
    assert scenario.variants["ee_push"].external_force.duration == 0.0
    sim = Simulator(load_robot(scenario), scenario, "ee_push")
    for _ in range(4300):  # through the window's start at 4.15 s
        assert not sim.external_wrench_active()
        sim.step(np.zeros(7))


def test_the_default_scenario_is_the_shared_one_with_fitted_capsules():
    """panda_sphere_fitted (scripts/make_panda_fitted.py) differs from the shared benchmark
    scenario only in its capsules, pair rule and words: the two cannot drift apart."""
    shared = json.loads(scenario_module.resolve(scenario_module.BENCHMARK_SCENARIO).read_text())
    default = json.loads(scenario_module.resolve(scenario_module.DEFAULT_SCENARIO).read_text())
    own = {"name", "description", "robot_capsules", "robot_capsules_note", "collision_pairs"}
    assert {k: v for k, v in default.items() if k not in own} == {k: v for k, v in shared.items() if k not in own}
    assert [c["frame"] for c in default["robot_capsules"]][:5] == ["panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger",
                                                                   "panda_link6"]  # fmt: skip
    assert scenario_module.load().collision_pairs(5) == [(c, 0) for c in range(5)]
