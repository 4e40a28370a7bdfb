"""Signed distance via coal: Python Callback and C++ external agree with coal, with each other, with
finite differences (separated and penetrating), and the external works from plain generated C."""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import coal
import numpy as np
import pytest

from codegen.coal_external import FUNCTION_NAME, build_coal_external
from csqp.geometry.coal_callback import CoalDistance, distance_request
from csqp.shapes import Box, Capsule, ConvexMesh, Cylinder, Ellipsoid, Sphere

_MESH = ConvexMesh(np.random.default_rng(7).normal(size=(14, 3)) * np.array([0.12, 0.08, 0.1]))
PAIRS = {
    "capsule_sphere": (Capsule(0.06, 0.3), Sphere(0.1)),
    "capsule_box": (Capsule(0.06, 0.3), Box((0.2, 0.15, 0.1))),
    "capsule_ellipsoid": (Capsule(0.06, 0.3), Ellipsoid((0.12, 0.08, 0.1))),
    "capsule_mesh": (Capsule(0.06, 0.3), _MESH),
    "capsule_capsule": (Capsule(0.06, 0.3), Capsule(0.05, 0.25)),
    "cylinder_sphere": (Cylinder(0.07, 0.3), Sphere(0.1)),
}
NAMES = list(PAIRS)
CALLBACKS = {name: CoalDistance(*PAIRS[name], name) for name in NAMES}


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _rotation(w: np.ndarray) -> np.ndarray:
    """expm(skew(w)) by Rodrigues' formula."""
    theta = np.linalg.norm(w)
    k = _skew(w)
    if theta < 1e-12:
        return np.eye(3) + k
    return np.eye(3) + np.sin(theta) / theta * k + (1 - np.cos(theta)) / theta**2 * k @ k


def _pose(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    return np.concatenate((p, R.ravel(order="F")))


def _perturbed(pose: np.ndarray, x: np.ndarray) -> np.ndarray:
    """pose(x): p = p0 + x[:3], R = expm(skew(x[3:])) R0, so every perturbed R stays a rotation."""
    return _pose(pose[:3] + x[:3], _rotation(x[3:]) @ pose[3:].reshape(3, 3, order="F"))


def _pose_tangent(pose: np.ndarray) -> np.ndarray:
    """d pose(x) / dx at x = 0 (12 x 6)."""
    T = np.zeros((12, 6))
    T[:3, :3] = np.eye(3)
    R0 = pose[3:].reshape(3, 3, order="F")
    for k in range(3):
        T[3:, 3 + k] = (_skew(np.eye(3)[k]) @ R0).ravel(order="F")
    return T


def _random_pose(rng: np.random.Generator, spread: float) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return _pose(rng.uniform(-spread, spread, 3), coal.Quaternion(*q).matrix())


def _configurations(name: str, penetrating: bool, count: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random pose pairs with clearly separated or clearly penetrating shapes (|d| > 5 mm)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        pose_a, pose_b = _random_pose(rng, 0.1), _random_pose(rng, 0.25)
        d = CALLBACKS[name](pose_a, pose_b)
        if (d < -5e-3) if penetrating else (d > 5e-3):
            out.append((pose_a, pose_b))
    return out


@pytest.fixture(scope="session")
def external(tmp_path_factory) -> tuple[Path, ca.Function]:
    library = build_coal_external([PAIRS[name] for name in NAMES], tmp_path_factory.mktemp("coal_external"))
    return library, ca.external(FUNCTION_NAME, str(library))


Distance = Callable[[object, object], object]  # (pose_a, pose_b) -> d, numeric or MX


def _distance(form: str, name: str, external) -> Distance:
    """The pair's distance through the Python Callback or through the loaded external."""
    if form == "callback":
        return CALLBACKS[name]
    index = NAMES.index(name)
    return lambda a, b: external[1](index, a, b)


def _jacobian_function(f: Distance) -> ca.Function:
    """J(pose_a, pose_b) = d d / d(pose_a, pose_b), obtained through casadi.jacobian."""
    a, b = ca.MX.sym("a", 12), ca.MX.sym("b", 12)
    return ca.Function("J", [a, b], [ca.densify(ca.jacobian(f(a, b), ca.vertcat(a, b)))])


@pytest.mark.parametrize("name", NAMES)
def test_callback_matches_coal(name: str) -> None:
    shape_a, shape_b = PAIRS[name]
    geom_a, geom_b = shape_a.to_coal(), shape_b.to_coal()
    rng = np.random.default_rng(1)
    for _ in range(20):
        pose_a, pose_b = _random_pose(rng, 0.1), _random_pose(rng, 0.3)
        tf = [coal.Transform3s(p[3:].reshape(3, 3, order="F"), p[:3]) for p in (pose_a, pose_b)]
        expected = coal.distance(geom_a, tf[0], geom_b, tf[1], distance_request(), coal.DistanceResult())
        assert float(CALLBACKS[name](pose_a, pose_b)) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("form", ["callback", "external"])
@pytest.mark.parametrize("penetrating", [False, True], ids=["separated", "penetrating"])
@pytest.mark.parametrize("name", NAMES)
def test_jacobian_matches_finite_differences(name: str, penetrating: bool, form: str, external) -> None:
    f = _distance(form, name, external)
    J = _jacobian_function(f)
    h = 1e-6
    # EPA's witness normal on a curved surface is a polytope face normal: ~sqrt(EPA tolerance) off.
    atol = 5e-4 if penetrating and name == "capsule_ellipsoid" else 2e-6
    for pose_a, pose_b in _configurations(name, penetrating, count=3, seed=11 + penetrating):
        jac = np.asarray(J(pose_a, pose_b)).ravel()
        for side in range(2):
            analytic = jac[12 * side : 12 * side + 12] @ _pose_tangent((pose_a, pose_b)[side])
            fd = np.zeros(6)
            for k in range(6):
                step = np.eye(6)[k] * h
                plus = [pose_a, pose_b]
                minus = [pose_a, pose_b]
                plus[side] = _perturbed(plus[side], step)
                minus[side] = _perturbed(minus[side], -step)
                fd[k] = (float(f(*plus)) - float(f(*minus))) / (2 * h)
            np.testing.assert_allclose(analytic, fd, atol=atol, err_msg=f"{name} side {'AB'[side]}")


def test_external_matches_callback(external) -> None:
    ext = external[1]
    assert ext.jacobian().name() == "jac_" + FUNCTION_NAME and ext.jacobian().is_a("External")
    rng = np.random.default_rng(3)
    for index, name in enumerate(NAMES):
        J_ext = _jacobian_function(_distance("external", name, external))
        J_cb = _jacobian_function(CALLBACKS[name])
        for _ in range(10):
            pose_a, pose_b = _random_pose(rng, 0.1), _random_pose(rng, 0.3)
            assert float(ext(index, pose_a, pose_b)) == pytest.approx(float(CALLBACKS[name](pose_a, pose_b)), abs=1e-12)
            np.testing.assert_allclose(J_ext(pose_a, pose_b), J_cb(pose_a, pose_b), atol=1e-10)


@pytest.mark.parametrize("form", ["callback", "external"])
def test_jacobian_of_one_pose_only(form: str, external) -> None:
    """CasADi leaves unneeded Jacobian blocks unallocated when only one pose is symbolic."""
    f = _distance(form, "capsule_box", external)
    pose_a, pose_b = _configurations("capsule_box", False, count=1, seed=5)[0]
    a = ca.MX.sym("a", 12)
    only_a = ca.Function("Ja", [a], [ca.jacobian(f(a, pose_b), a)])
    full = _jacobian_function(CALLBACKS["capsule_box"])
    np.testing.assert_allclose(only_a(pose_a), np.asarray(full(pose_a, pose_b))[:, :12], atol=1e-12)


def test_external_is_thread_safe(external) -> None:
    """The external keeps per-thread solver scratch: a thread-parallel map must equal a serial one."""
    ext = external[1]
    rng = np.random.default_rng(9)
    A = np.stack([_random_pose(rng, 0.1) for _ in range(400)], axis=1)
    B = np.stack([_random_pose(rng, 0.25) for _ in range(400)], axis=1)
    for index in range(len(NAMES)):
        serial = np.asarray(ext.map(400, "serial")(index, A, B))
        np.testing.assert_array_equal(np.asarray(ext.map(400, "thread", 4)(index, A, B)), serial)


def _raw_call(library: Path, symbol: str, index: float, pose_a: np.ndarray, pose_b: np.ndarray) -> int:
    """Call an external entry point directly to see its status code."""
    fn = getattr(ctypes.CDLL(str(library)), symbol)
    fn.restype = ctypes.c_int
    doubles = ctypes.POINTER(ctypes.c_double)
    args = [np.array([float(index)]), np.ascontiguousarray(pose_a), np.ascontiguousarray(pose_b), np.zeros(1)]
    outs = [np.zeros(1), np.zeros(12), np.zeros(12)]
    arg = (doubles * 4)(*[a.ctypes.data_as(doubles) for a in args])
    res = (doubles * 3)(*[r.ctypes.data_as(doubles) for r in outs])
    return fn(arg, res, None, None, 0)


def test_non_finite_pose_is_an_error(external) -> None:
    library, ext = external
    pose_a = _pose(np.zeros(3), np.eye(3))
    pose_b = _pose(np.array([0.5, 0.0, 0.0]), np.eye(3))
    bad = pose_b.copy()
    bad[4] = np.nan
    with pytest.raises(RuntimeError, match="capsule_box.*non-finite"):
        CALLBACKS["capsule_box"](pose_a, bad)
    with pytest.raises(RuntimeError, match="capsule_box.*non-finite"):
        _jacobian_function(CALLBACKS["capsule_box"])(pose_a, bad)
    for symbol in (FUNCTION_NAME, "jac_" + FUNCTION_NAME):
        assert _raw_call(library, symbol, 1, pose_a, pose_b) == 0
        assert _raw_call(library, symbol, 1, pose_a, bad) != 0
        assert _raw_call(library, symbol, 1, np.full(12, np.inf), pose_b) != 0
        assert _raw_call(library, symbol, len(NAMES), pose_a, pose_b) != 0  # no such pair
    with pytest.raises(RuntimeError):
        ext(1, pose_a, bad)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs a C compiler")
def test_generated_c_calls_external(external, tmp_path: Path) -> None:
    library, ext = external
    x = ca.MX.sym("x", 6)
    pose_a = _pose(np.array([0.0, 0.0, 0.1]), _rotation(np.array([0.3, -0.2, 0.1])))
    c, s = ca.cos(x[3:]), ca.sin(x[3:])
    R_b = ca.mtimes(  # Rz(x5) Ry(x4) Rx(x3)
        [
            ca.blockcat([[c[2], -s[2], 0], [s[2], c[2], 0], [0, 0, 1]]),
            ca.blockcat([[c[1], 0, s[1]], [0, 1, 0], [-s[1], 0, c[1]]]),
            ca.blockcat([[1, 0, 0], [0, c[0], -s[0]], [0, s[0], c[0]]]),
        ]
    )
    pose_b = ca.vertcat(x[:3], ca.vec(R_b))
    d = ext(NAMES.index("capsule_box"), pose_a, pose_b)
    example = ca.Function("coal_example", [x], [d, ca.densify(ca.jacobian(d, x))])
    generator = ca.CodeGenerator("coal_example.c", {"with_header": True})
    generator.add(example)
    generator.generate(str(tmp_path) + "/")
    main = Path(__file__).resolve().parents[1] / "codegen" / "coal_external" / "example_main.c"
    binary = tmp_path / "example"
    subprocess.run(
        ["gcc", "-O2", str(main), str(tmp_path / "coal_example.c"), f"-I{tmp_path}", "-o", str(binary),
         f"-L{library.parent}", f"-l{FUNCTION_NAME}", f"-Wl,-rpath,{library.parent}", "-lm"],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    x0 = np.array([0.2, 0.05, 0.15, 0.4, 0.0, -0.3])
    printed = subprocess.run([str(binary), *(repr(float(v)) for v in x0)], check=True, capture_output=True, text=True).stdout
    values = np.array([float(v) for v in printed.split()])
    d0, jac0 = example(x0)
    np.testing.assert_allclose(values, np.concatenate(([float(d0)], np.asarray(jac0).ravel())), rtol=0, atol=1e-12)
    assert abs(float(d0)) > 1e-3 and np.linalg.norm(values[1:]) > 0.1  # a meaningful configuration
