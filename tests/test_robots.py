"""Any arm: every catalog robot loads, its CasADi dynamics match Pinocchio, its fitted capsules
contain every collision-mesh vertex; bad robot sources are clear errors."""

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from csqp.capsule_fit import capsule_volume, distance_to_segment, fit_capsule
from csqp.robot import build_robot, capsule_placements
from csqp.robot_capsules import fitted_capsules
from csqp.robot_capsules import geometry_points
from csqp.robot_source import CATALOG, RobotSourceError, catalog_files, load_files
from csqp.scenario import ScenarioError, robot_spec
from csqp.symbolic import SymbolicRobot

STATES = 100


def _arm(name: str):
    spec = robot_spec({"example_robot_data_name": name})
    fits = fitted_capsules(spec.urdf, spec.srdf, spec.locked_joints)
    capsules = tuple(f.capsule for f in fits)
    return build_robot(spec, capsules), fits


@pytest.fixture(scope="module", params=sorted(CATALOG))
def arm(request):
    return _arm(request.param)


def _states(robot, rng):
    q = robot.position_lower + (robot.position_upper - robot.position_lower) * rng.random((STATES, robot.nq))
    return q, rng.normal(scale=2.0, size=(STATES, robot.nv)), rng.normal(scale=10.0, size=(STATES, robot.nv))


def _relative(value, reference) -> float:
    return float(np.max(np.abs(np.asarray(value) - reference) / np.maximum(1.0, np.abs(reference))))


def test_symbolic_dynamics_and_kinematics_match_pinocchio(arm):
    robot, _ = arm
    symbolic = SymbolicRobot(robot)
    model, data = robot.model, robot.model.createData()
    q, v, tau = _states(robot, np.random.default_rng(3))
    aba = symbolic.aba_derivatives.map(STATES)(q.T, v.T, tau.T)
    s = symbolic
    rnea = ca.Function("rnea_derivatives", [s.q, s.v, s.a], list(s.rnea_derivatives_expr(s.q, s.v, s.a))).map(STATES)(q.T, v.T, tau.T)
    ee = symbolic.frame_placement(robot.ee_frame).map(STATES)(q.T)
    n = robot.nv
    for k in range(STATES):
        block = slice(n * k, n * k + n)
        pin.computeABADerivatives(model, data, q[k], v[k], tau[k])
        assert _relative(np.array(aba[0])[:, k], data.ddq) < 1e-9
        assert _relative(np.array(aba[1])[:, block], data.ddq_dq) < 1e-9
        assert _relative(np.array(aba[2])[:, block], data.ddq_dv) < 1e-9
        pin.computeRNEADerivatives(model, data, q[k], v[k], tau[k])
        assert _relative(np.array(rnea[0])[:, k], pin.rnea(model, data, q[k], v[k], tau[k])) < 1e-9
        assert _relative(np.array(rnea[2])[:, block], data.dtau_dq) < 1e-9
        assert _relative(np.array(rnea[3])[:, block], data.dtau_dv) < 1e-9
        pin.framesForwardKinematics(model, data, q[k])
        reference = data.oMf[robot.ee_frame_id]
        assert np.abs(np.array(ee[0])[:, 3 * k : 3 * k + 3] - reference.rotation).max() < 1e-12
        assert np.abs(np.array(ee[1])[:, k] - reference.translation).max() < 1e-12


def _exact_points(geometry) -> np.ndarray:
    """Points of the geometry itself (not the fitter's enclosing polygons): mesh vertices, box
    corners, and for round shapes dense samples of their rims / surface."""
    import coal

    angles = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    if isinstance(geometry, coal.Cylinder):
        rim = np.column_stack([geometry.radius * np.cos(angles), geometry.radius * np.sin(angles)])
        return np.vstack([np.column_stack([rim, np.full(len(rim), z)]) for z in (-geometry.halfLength, geometry.halfLength)])
    if isinstance(geometry, coal.Sphere):
        u = np.random.default_rng(0).normal(size=(2000, 3))
        return geometry.radius * u / np.linalg.norm(u, axis=1, keepdims=True)
    return geometry_points(geometry)  # vertices and box corners are exact


def _assert_capsules_contain_every_collision_vertex(robot) -> None:
    """Checked in the world at random configurations through Pinocchio's own geometry placements
    (not the fitter's frame arithmetic): every vertex of every moving link's collision geometry
    lies within the robot's capsule on that link."""
    model, collision = robot.model, robot.collision
    data, geometry_data = model.createData(), collision.createData()
    capsule_of = {capsule.spec.frame: index for index, capsule in enumerate(robot.capsules)}
    covered = 0
    for q in _states(robot, np.random.default_rng(5))[0][:5]:
        pin.forwardKinematics(model, data, q)
        pin.updateGeometryPlacements(model, data, collision, geometry_data)
        placements = capsule_placements(robot, data)
        for go, placement in zip(collision.geometryObjects, geometry_data.oMg):
            frame = model.frames[go.parentFrame]
            if frame.parentJoint == 0:
                continue  # fixed to the world: no capsule, by design
            index = capsule_of[frame.name]
            world = (placement.rotation @ _exact_points(go.geometry).T).T + placement.translation
            capsule = placements[index]
            spec = robot.capsules[index].spec
            gap = distance_to_segment(world, capsule.translation, capsule.rotation[:, 2], spec.length) - spec.radius
            assert gap.max() <= 1e-9, (go.name, gap.max())
            covered += len(world)
    assert covered > 0


def test_fitted_capsules_contain_every_collision_vertex(arm):
    _assert_capsules_contain_every_collision_vertex(arm[0])


def test_the_default_scenarios_panda_capsules_contain_every_collision_vertex():
    """The bundled default (panda_sphere_fitted, written by scripts/make_panda_fitted.py) is as
    conservative as the fitter, with the file's rounded numbers."""
    from csqp.robot import load_robot
    from csqp.scenario import DEFAULT_SCENARIO, load

    assert DEFAULT_SCENARIO == "panda_sphere_fitted"
    _assert_capsules_contain_every_collision_vertex(load_robot(load(DEFAULT_SCENARIO)))


def test_fit_recovers_a_sampled_capsule_and_is_deterministic():
    rng = np.random.default_rng(0)
    axis = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    normal = np.cross(axis, [0.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal)
    points = []
    for s in np.linspace(-0.15, 0.15, 31):
        for angle in np.linspace(0, 2 * np.pi, 24, endpoint=False):
            around = np.cos(angle) * normal + np.sin(angle) * np.cross(axis, normal)
            points.append(s * axis + 0.05 * around)
    for _ in range(400):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        points.append(np.sign(u @ axis) * 0.15 * axis + 0.05 * u)
    points = np.array(points) + [0.1, 0.2, 0.3]
    fit = fit_capsule(points)
    assert fit.volume == pytest.approx(capsule_volume(0.05, 0.3), rel=0.01)
    assert abs(fit.axis @ axis) > 0.999
    assert (distance_to_segment(points, fit.center, fit.axis, fit.length) - fit.radius).max() <= 0
    again = fit_capsule(points)
    assert again.radius == fit.radius and np.array_equal(again.center, fit.center)


def test_cached_fits_equal_a_fresh_fit_and_are_the_callers_own(tmp_path, monkeypatch):
    """The in-process and on-disk caches give fit_capsule's answer on the hull; a caller that edits
    its fit leaves the next caller's intact."""
    from csqp.robot_capsules import cached_fit

    monkeypatch.setenv("CSQP_CACHE_DIR", str(tmp_path))
    points = np.random.default_rng(3).normal(size=(300, 3)) * [0.05, 0.05, 0.2]
    fresh = fit_capsule(points)
    first = cached_fit(points)
    first.center[:] = np.nan
    second = cached_fit(points)
    assert second.radius == pytest.approx(fresh.radius, abs=1e-12) and second.length == pytest.approx(fresh.length, abs=1e-12)
    np.testing.assert_allclose(second.center, fresh.center, atol=1e-12)
    assert list(tmp_path.rglob("*.json"))  # written through to the disk cache


def test_primitives_convert_directly_and_polygons_contain_them():
    import coal

    cylinder = geometry_points(coal.Cylinder(0.1, 0.4))
    assert np.linalg.norm(cylinder[:, :2], axis=1).min() > 0.1  # circumscribed, not inscribed
    robot, fits = _arm("z1")  # the z1's links are URDF cylinders
    assert {"cylinder", "fit"} <= {fit.source for fit in fits}
    assert all(fit.excess_volume == 0.0 for fit in fits if fit.source == "cylinder")


def test_continuous_joints_become_revolute_and_clashing_joint_names_are_renamed():
    kinova, _ = _arm("kinova")  # three continuous joints in its URDF
    assert kinova.nq == kinova.nv == 6
    assert np.allclose(kinova.position_upper[[0, 3, 5]], 2 * np.pi)
    so100 = robot_spec({"example_robot_data_name": "so100"})  # its joint 'gripper' is also a link name
    assert so100.locked_joints == {"gripper": 0.0}
    assert build_robot(so100, ()).nq == 5


def _write(tmp_path, name: str, text: str):
    path = tmp_path / name
    path.write_text(text)
    return path


FLOATING = """<robot name="flier"><link name="base"/><link name="body"><inertial><mass value="1"/>
<inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="free" type="floating"><parent link="base"/><child link="body"/></joint></robot>"""


@pytest.mark.parametrize(
    "data, field, reason",
    [
        ({"example_robot_data_name": "ur42"}, "robot.example_robot_data_name", "not one of"),
        ({"source": "urdf", "urdf": "missing.urdf"}, "robot.urdf", "no such file"),
        ({"source": "urdf", "urdf": "broken.urdf", "end_effector_frame": "a"}, "robot.urdf", "does not parse"),
        ({"source": "urdf", "urdf": "floating.urdf", "end_effector_frame": "body"}, "robot.urdf", "only revolute, continuous and prismatic"),
        ({"source": "urdf", "urdf": "floating.urdf", "example_robot_data_name": "ur5"}, "robot.example_robot_data_name", "source example-robot-data"),
        ({"example_robot_data_name": "ur5", "locked_joints": {"elbow": 0.0}}, "robot.locked_joints.elbow", "unknown joint"),
        ({"example_robot_data_name": "ur5", "end_effector_frame": "hand"}, "robot.end_effector_frame", "unknown frame"),
        ({"example_robot_data_name": "ur5", "armature": [0.1] * 7}, "robot.armature", "nq = 6"),
    ],
)
def test_bad_robot_sources_name_the_field(tmp_path, data, field, reason):
    _write(tmp_path, "broken.urdf", "<robot name='x'><link name='a'>")
    _write(tmp_path, "floating.urdf", FLOATING)
    with pytest.raises(ScenarioError) as error:
        build_robot(robot_spec(data, "s.json", tmp_path), (), "s.json")
    assert error.value.field_path == field
    assert reason in error.value.reason


def test_a_user_urdf_loads_relative_to_the_scenario(tmp_path):
    """A URDF by path (the UR5's, copied next to the scenario) gives the catalog arm's model."""
    source, _ = catalog_files("ur5")
    copy = _write(tmp_path, "my_ur5.urdf", source.read_text())
    spec = robot_spec({"source": "urdf", "urdf": copy.name, "end_effector_frame": "tool0"}, "s.json", tmp_path)
    assert spec.urdf == copy.resolve() and spec.name == "my_ur5"
    robot = build_robot(spec, ())
    assert robot.nq == 6 and len(robot.collision.geometryObjects) == 8
    with pytest.raises(RobotSourceError):
        load_files(tmp_path / "nothing.urdf")
