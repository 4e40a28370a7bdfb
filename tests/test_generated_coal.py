"""Generated C solvers with coal pairs: the node functions call the coal C++ external, the build
compiles and links it (COAL_PREFIX), and the native solver agrees with the Python reference.

The scenario is panda_sphere with the table sphere replaced by a box of about its size, given as a
convex mesh (its 8 corners: the one obstacle kind only coal serves), and only the two finger
capsules, so that K = 3 gives two coal pairs (fingers vs box) and one closed-form pair (left finger
vs a back sphere): both kinds in one node function, at a small build cost.
"""

from __future__ import annotations

import filecmp
import json
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import coal
import numpy as np
import pinocchio as pin
import pytest

from codegen.build import build
from codegen.coal_external import FUNCTION_NAME, GRADIENT_NAME, CoalExternals, build_coal_external, cmeel_prefix, signature_external
from codegen.functions import node_functions
from codegen.generate import generate_ocp
from csqp.geometry.coal_callback import distance_request
from csqp.native import NativeLibrary, NativeSolver
from csqp.ocp import OCP, OcpOptions
from csqp.robot import capsule_placements, load_robot
from csqp.scenario import load, resolve
from csqp.solver import Status
from csqp.solver.sqp import SQPSolver, SqpOptions

K = 3


def write_box_scenario(path: Path) -> Path:
    data = json.loads(resolve("panda_sphere").read_text())
    data["name"] = "panda_box_test"
    corners = [[sx * 0.15, sy * 0.15, sz * 0.175] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    data["obstacles"][0] = {"name": "box_table", "type": "convex_mesh", "center": [0.5, 0.0, 0.045], "vertices": corners, "motion": {"type": "static"}}
    motion = data["variants"]["moving_obstacle"]["obstacles_motion"]
    motion["box_table"] = motion.pop("sphere_table")
    data["robot_capsules"] = data["robot_capsules"][:2]  # the fingers
    data["collision_pairs"].update(default_K=K, max_K=2 * len(data["obstacles"]))
    path.write_text(json.dumps(data, indent=1))
    return path


@pytest.fixture(scope="module")
def box_scenario(tmp_path_factory):
    return load(write_box_scenario(tmp_path_factory.mktemp("scenario") / "panda_box.json"))


@pytest.fixture(scope="module")
def box_robot(box_scenario):
    return load_robot(box_scenario)


@pytest.fixture(scope="module")
def box_ocp(box_scenario, box_robot) -> OCP:
    ocp = OCP(box_scenario, box_robot, OcpOptions(K=K))
    assert [pair.backend for pair in ocp.pairs] == ["coal", "coal", "closed_form"]
    return ocp


@pytest.fixture(scope="module")
def real_external(box_ocp, tmp_path_factory) -> CoalExternals:
    pairs = [(pair.shape_a, pair.shape_b) for pair in box_ocp.coal_pairs]
    return CoalExternals.load(build_coal_external(pairs, tmp_path_factory.mktemp("coal_external")))


@pytest.fixture(scope="module")
def built(box_ocp, build_cache):
    return build(box_ocp, cache_dir=build_cache, progress=None)


@pytest.fixture(scope="module")
def native(built, box_ocp) -> NativeSolver:
    return NativeSolver(NativeLibrary(built.library, built.name), box_ocp, max_iter=200)


@pytest.fixture(scope="module")
def x0(box_scenario) -> np.ndarray:
    return np.concatenate([box_scenario.goal("A").q_ik, np.zeros(7)])


def _signature(function: ca.Function) -> list:
    return [
        [(function.name_in(i), function.sparsity_in(i).serialize()) for i in range(function.n_in())],
        [(function.name_out(i), function.sparsity_out(i).serialize()) for i in range(function.n_out())],
    ]


def test_signature_stub_matches_the_real_external(real_external):
    stub = signature_external()
    assert stub.distance.name() == real_external.distance.name() == FUNCTION_NAME
    assert _signature(stub.distance) == _signature(real_external.distance)
    assert stub.distance.jacobian().name() == real_external.distance.jacobian().name() == f"jac_{FUNCTION_NAME}"
    assert _signature(stub.distance.jacobian()) == _signature(real_external.distance.jacobian())
    assert stub.gradient.name() == real_external.gradient.name() == GRADIENT_NAME
    assert _signature(stub.gradient) == _signature(real_external.gradient)


def test_one_query_gradient_equals_the_jacobian(real_external, box_ocp, rng):
    """csqp_coal_distance_gradient returns the distance and the Jacobian's pose_a row in one query."""
    jacobian = real_external.distance.jacobian()
    for k in range(len(box_ocp.coal_pairs)):
        for _ in range(5):
            pose_a = np.concatenate([rng.uniform(-0.3, 0.3, 3), pin.exp3(rng.normal(size=3)).ravel(order="F")])
            pose_b = np.concatenate([rng.uniform(-0.3, 0.3, 3), pin.exp3(rng.normal(size=3)).ravel(order="F")])
            value, gradient = real_external.gradient(k, pose_a, pose_b)
            assert float(value) == float(real_external.distance(k, pose_a, pose_b))
            np.testing.assert_array_equal(np.array(gradient), np.array(jacobian(k, pose_a, pose_b, 0)[1]))


@pytest.mark.parametrize("penalty_weight", [None, 10.0], ids=["hard", "penalty"])
def test_node_functions_match_the_ocp(box_scenario, box_robot, real_external, penalty_weight, rng):
    """The MX compositions around the external equal the OCP's node Functions (coal Callback)."""
    ocp = OCP(box_scenario, box_robot, OcpOptions(K=K, penalty_weight=penalty_weight))
    run_qp, term_qp, run_merit, term_merit, _, _ = node_functions(ocp, "box", real_external)
    p = ocp.params("B").vector(ocp.layout)
    r_run, r_term = ocp.cost_residuals
    violated = 0
    q_a, q_b = box_scenario.goal("A").q_ik, box_scenario.goal("B").q_ik
    for k in range(6):  # halfway from A to B the fingers are inside the box
        q = 0.5 * (q_a + q_b) + 0.05 * k * rng.standard_normal(7) if k < 3 else q_a + 0.3 * rng.standard_normal(7)
        x = np.concatenate([q, rng.standard_normal(7)])
        u = rng.standard_normal(7)
        f, A, B, r, Jx, Ju, g, Gx = (np.array(v) for v in ocp.running_node(x, u, p))
        expected = [f, A, B, Jx.T @ Jx, Ju.T @ Jx, Ju.T @ Ju, Jx.T @ r, Ju.T @ r, g, Gx, 0.5 * np.sum(r**2)]
        for got, want in zip(run_qp(x, u, p), expected):
            np.testing.assert_allclose(np.array(got), want, rtol=0, atol=1e-12)
        r_T, Jx_T, g_T, Gx_T = (np.array(v) for v in ocp.terminal_node(x, p))
        for got, want in zip(term_qp(x, p), [Jx_T.T @ Jx_T, Jx_T.T @ r_T, g_T, Gx_T, 0.5 * np.sum(r_T**2)]):
            np.testing.assert_allclose(np.array(got), want, rtol=0, atol=1e-12)
        f_m, cost_m, g_m = run_merit(x, u, p)
        np.testing.assert_allclose(np.array(f_m), np.array(ocp.step(x, u)), rtol=0, atol=1e-12)
        assert float(cost_m) == pytest.approx(0.5 * np.sum(np.array(r_run(x, u, p)) ** 2), abs=1e-12)
        np.testing.assert_allclose(np.array(g_m), g, rtol=0, atol=1e-12)
        cost_t, g_t = term_merit(x, p)
        assert float(cost_t) == pytest.approx(0.5 * np.sum(np.array(r_term(x, p)) ** 2), abs=1e-12)
        np.testing.assert_allclose(np.array(g_t), g_T, rtol=0, atol=1e-12)
        d = np.array(ocp.distances(x[:7], p[ocp.layout.obstacles])).ravel() - p[ocp.layout.eps]
        violated += int(np.any(d[:2] < 0))
    assert violated > 0  # some samples exercise the penalty's active branch / negative constraints


def test_generated_directory_has_the_external_and_is_deterministic(box_ocp, tmp_path):
    first = generate_ocp(box_ocp, tmp_path / "a", "box")
    generate_ocp(box_ocp, tmp_path / "b", "box")
    assert first.coal and {"coal_distance_external.cpp", "coal_shapes.h"} <= set(first.files)
    assert all(filecmp.cmp(tmp_path / "a" / f, tmp_path / "b" / f, shallow=False) for f in first.files)
    text = "".join((tmp_path / "a" / f).read_text() for f in first.files)
    assert str(tmp_path) not in text and str(cmeel_prefix()) not in text  # COAL_PREFIX is a build input
    table = (tmp_path / "a" / "coal_shapes.h").read_text()
    assert table.count("{CSQP_CAPSULE, {0.013, 0.03, 0.0}") == table.count("{CSQP_CONVEX, {0.0, 0.0, 0.0}, csqp_mesh_") == 2  # the coal pairs only
    assert "csqp_coal_distance(" in (tmp_path / "a" / "box_run_merit.c").read_text()
    qp_source = (tmp_path / "a" / "box_run_qp.c").read_text()  # one query (value + gradient) per coal pair
    assert qp_source.count("csqp_coal_distance_gradient(") >= 1 and "jac_csqp_coal_distance(" not in qp_source
    refused = subprocess.run(["make", "-C", str(tmp_path / "a"), "-n"], capture_output=True, text=True)
    assert refused.returncode != 0 and "COAL_PREFIX is not set" in refused.stderr


def test_every_global_symbol_of_the_objects_carries_the_solvers_prefix(built):
    """The coal external's entry points are renamed like the runtime's: a second coal solver
    linked statically into the same program defines none of these names."""
    objects = sorted(str(path) for path in built.directory.glob("*.o"))
    assert any(path.endswith("coal_distance_external.o") for path in objects)
    listing = subprocess.run(["nm", "-g", "--defined-only", *objects], capture_output=True, text=True, check=True).stdout
    names = [line.split()[-1] for line in listing.splitlines() if len(line.split()) == 3 and line.split()[1] in "TDBR"]
    assert any(n == f"{built.name}_csqp_coal_distance_gradient" for n in names)
    assert [n for n in names if not n.startswith(f"{built.name}_")] == []


def test_built_library_links_libcoal_by_rpath(built):
    ldd = subprocess.run(["ldd", str(built.library)], capture_output=True, text=True, check=True).stdout
    assert "libcoal.so" in ldd and "not found" not in ldd
    exported = subprocess.run(["nm", "-D", "--defined-only", str(built.library)], capture_output=True, text=True, check=True).stdout
    assert f" {built.name}_solve" in exported and FUNCTION_NAME not in exported  # the external stays inside


def _node_distances_with_coal(ocp: OCP, params, xs: np.ndarray) -> np.ndarray:
    """(N, K) signed distances at nodes 1..N straight from coal.distance (pinocchio kinematics)."""
    robot, data = ocp.robot, ocp.robot.model.createData()
    poses = params.obstacle_poses
    out = np.empty((len(xs) - 1, ocp.K))
    for t, x in enumerate(xs[1:]):
        pin.forwardKinematics(robot.model, data, x[: ocp.nq])
        placements = capsule_placements(robot, data)
        for k, pair in enumerate(ocp.pairs):
            M = placements[pair.capsule]
            pose = poses[pair.obstacle]
            tf_b = coal.Transform3s(pose[3:].reshape(3, 3, order="F"), pose[:3])
            result = coal.DistanceResult()
            geometry_a, geometry_b = pair.shape_a.to_coal(), pair.shape_b.to_coal()
            out[t, k] = coal.distance(geometry_a, coal.Transform3s(M.rotation, M.translation), geometry_b, tf_b, distance_request(), result)
    return out


def test_open_loop_parity_with_the_python_reference(native, box_ocp, x0):
    params = box_ocp.params("B")
    reference = SQPSolver(box_ocp, SqpOptions(max_iter=200))
    ours, theirs = native.solve(x0, params), reference.solve(x0, params)
    assert ours.status == theirs.status == Status.CONVERGED
    assert ours.kkt <= 1e-6 and ours.iterations == theirs.iterations
    assert ours.cost == pytest.approx(theirs.cost, rel=1e-8)  # observed: 3e-14, x 2e-8, u 2e-7
    assert np.abs(ours.xs - theirs.xs).max() < 5e-5 and np.abs(ours.us - theirs.us).max() < 5e-4  # as tests/test_native.py
    d = _node_distances_with_coal(box_ocp, params, ours.xs)
    assert d.min() >= params.eps - 1e-6
    assert (d[:, :2] <= params.eps + 1e-6).any()  # a coal pair is active: the box matters
    np.testing.assert_allclose(native.constraints(), d - params.eps, rtol=0, atol=1e-9)


def test_native_solver_warm_start_and_rti(native, box_ocp, x0):
    params = box_ocp.params("B")
    first = native.solve(x0, params)
    assert native.solve(x0, params, first.warm_start()).iterations == 0
    rti = native.solve(x0, params, max_iter=1)
    assert rti.status == Status.MAX_ITER and np.all(np.isfinite(rti.xs))


@pytest.mark.skipif(shutil.which("cmake") is None, reason="cmake not installed")
def test_cmake_build_runs_the_example(built, tmp_path):
    source = tmp_path / "src"
    shutil.copytree(built.directory, source, ignore=shutil.ignore_patterns("*.o", "*.a", "*.so", "example"))
    flags = ["-DCMAKE_BUILD_TYPE=None", "-DCMAKE_C_FLAGS=-O0", "-DCMAKE_CXX_FLAGS=-O1", f"-DCOAL_PREFIX={cmeel_prefix()}"]
    for command in (["cmake", "-S", str(source), "-B", str(tmp_path / "build"), *flags], ["cmake", "--build", str(tmp_path / "build"), "-j2"]):
        done = subprocess.run(command, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    example = subprocess.run([str(tmp_path / "build" / "example")], capture_output=True, text=True, timeout=120)
    assert example.returncode == 0 and "status converged" in example.stdout
