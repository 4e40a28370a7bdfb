"""The batched ("lanes") node functions against CasADi's scalar C of the same Function, at every lane
width the preprocessor can pick (4 with AVX, 2 with SSE2, 1 without the vector extension)."""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from codegen.generate import _write_function
from codegen.lanes import lanes_name, lanes_source, write_lanes
from csqp.cbuild import find_compiler

WIDTHS = {"-mavx2 -mfma": 4, "": 2, "-DCSQP_SCALAR_LANES": 1}


def _have_avx2() -> bool:
    cpuinfo = Path("/proc/cpuinfo")
    return cpuinfo.exists() and " avx2" in cpuinfo.read_text()


def _build(function: ca.Function, directory: Path, flags: str, compiler: str | None = None, one_lane: bool = False) -> ctypes.CDLL:
    directory.mkdir(parents=True, exist_ok=True)
    _write_function(function, directory)
    write_lanes(function, directory, one_lane)
    library = directory / f"lib{function.name()}.so"
    compiler = compiler or find_compiler()
    quiet = ["-Wno-unknown-warning-option"] if "clang" in Path(compiler).name else ["-Wno-maybe-uninitialized"]
    common = [compiler, "-O2", "-ffp-contract=off", "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wno-unused-parameter",
              "-Wno-unused-variable", "-Wno-unused-but-set-variable", *quiet, "-fPIC"]  # fmt: skip
    # the scalar function is the oracle: compiled as the one-lane fallback sees it, whatever the lanes' flags
    scalar, lanes = directory / "scalar.o", directory / "lanes.o"
    for source, extra, target in ((f"{function.name()}.c", ["-DCSQP_SCALAR_LANES"], scalar), (f"{lanes_name(function)}.c", flags.split(), lanes)):
        subprocess.run([*common, *extra, "-c", str(directory / source), "-o", str(target)], check=True, capture_output=True, text=True)
    subprocess.run([*common, "-shared", "-o", str(library), str(scalar), str(lanes), "-lm"], check=True, capture_output=True, text=True)
    return ctypes.CDLL(str(library))


def _scalar(lib: ctypes.CDLL, function: ca.Function, inputs: list[np.ndarray]) -> list[np.ndarray]:
    outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
    arg = (ctypes.c_void_p * max(function.sz_arg(), 1))(*[x.ctypes.data for x in inputs])
    res = (ctypes.c_void_p * max(function.sz_res(), 1))(*[y.ctypes.data for y in outputs])
    iw = (ctypes.c_int * (function.sz_iw() + 1))()
    w = (ctypes.c_double * (function.sz_w() + 1))()
    assert getattr(lib, function.name())(arg, res, iw, w, 0) == 0
    return outputs


def _lanes(lib: ctypes.CDLL, function: ca.Function, lane_inputs: list[list[np.ndarray]]) -> list[list[np.ndarray]]:
    name = lanes_name(function)
    width = getattr(lib, f"{name}_width")()
    assert len(lane_inputs) == width
    lane_outputs = [[np.full(function.nnz_out(i), np.nan) for i in range(function.n_out())] for _ in range(width)]
    arg = (ctypes.c_void_p * (width * function.n_in()))(*[x.ctypes.data for lane in lane_inputs for x in lane])
    res = (ctypes.c_void_p * (width * function.n_out()))(*[y.ctypes.data for lane in lane_outputs for y in lane])
    assert getattr(lib, name)(arg, res) == 0
    return lane_outputs


def _check(function: ca.Function, tmp_path: Path, flags: str, draw, rtol: float, compiler: str | None = None,
           one_lane: bool = False) -> None:  # fmt: skip
    if "avx" in flags and not _have_avx2():
        pytest.skip("no AVX2 on this machine")
    lib = _build(function, tmp_path / (flags.strip("-").replace(" ", "_") or "sse2"), flags, compiler, one_lane)
    width = lib[f"{lanes_name(function)}_width"]()
    assert width == (1 if one_lane else WIDTHS[flags])
    for _ in range(5):
        lane_inputs = [draw() for _ in range(width)]
        got = _lanes(lib, function, lane_inputs)
        for inputs, outputs in zip(lane_inputs, got):
            for value, expected in zip(outputs, _scalar(lib, function, inputs)):
                np.testing.assert_allclose(value, expected, rtol=rtol, atol=rtol, equal_nan=True)


def _every_operation() -> ca.Function:
    """One SX Function that uses every instruction the emitter translates."""
    x = ca.SX.sym("x", 4)
    a, b, c, d = x[0], x[1], x[2], x[3]
    exprs = [
        a + b, a - b, a * b, a / b, -a, a**2, 2 * a, 1 / a, ca.sqrt(ca.fabs(a)), ca.sin(a), ca.cos(a), ca.tan(a),
        ca.asin(ca.tanh(a)), ca.acos(ca.tanh(b)), ca.atan(a), ca.exp(ca.tanh(a)), ca.log(ca.fabs(b) + 1), ca.floor(a),
        ca.ceil(b), ca.atan2(a, b), ca.fabs(a) ** b, a**3, ca.fmin(a, b), ca.fmax(a, b), ca.fmin(b, a), ca.fmax(b, a), ca.copysign(a, b), ca.fmod(a, b),
        a < b, a <= b, a == c, a != b, ca.logic_not(a), ca.logic_and(a, d), ca.logic_or(c, d),
        ca.if_else(a < b, c, d), ca.if_else(a < b, c, d, True), ca.SX(np.inf), ca.SX(-np.inf),
    ]  # fmt: skip
    return ca.Function("every_op", [x], [ca.vertcat(*exprs)])


def _draw_every_operation_inputs(rng: np.random.Generator):
    specials = np.array([0.0, -0.0, 1.0, -1.0, 0.5, 3.0, np.nan, np.inf, -np.inf])  # NaN: fmin / fmax keep the other operand

    def draw() -> list[np.ndarray]:
        x = rng.normal(size=4) * 2
        if rng.random() < 0.5:  # ties, zeros and exact integers exercise the comparisons and logic
            x[rng.integers(4)] = rng.choice(specials)
            x[2] = x[0] if rng.random() < 0.5 else x[2]
        return [x]

    return draw


@pytest.mark.parametrize("flags", list(WIDTHS))
def test_every_operation_matches_the_scalar_function(tmp_path, flags):
    _check(_every_operation(), tmp_path, flags, _draw_every_operation_inputs(np.random.default_rng(7)), rtol=1e-15)


@pytest.mark.parametrize("flags", list(WIDTHS))
def test_every_operation_in_one_lane_matches_the_scalar_function(tmp_path, flags):
    """The one-lane form (the terminal node's) on every machine the lanes serve: 1-wide vectors."""
    _check(_every_operation(), tmp_path, flags, _draw_every_operation_inputs(np.random.default_rng(9)), rtol=1e-15,
           one_lane=True)  # fmt: skip


@pytest.mark.skipif(shutil.which("clang") is None, reason="clang is not installed")
@pytest.mark.parametrize("flags", list(WIDTHS))
def test_every_operation_with_clang(tmp_path, flags):
    """The emitted vector code is the GCC extension subset Clang accepts too."""
    _check(_every_operation(), tmp_path, flags, _draw_every_operation_inputs(np.random.default_rng(8)), rtol=1e-15,
           compiler=shutil.which("clang"))  # fmt: skip


def _draw_node_inputs(ocp, scenario, robot, rng: np.random.Generator):
    """(x, u, p) of a running node: joints anywhere in their range, random velocities and torques."""
    params = ocp.params(scenario.open_loop.target_goal).vector(ocp.layout)

    def draw() -> list[np.ndarray]:
        q = robot.position_lower + (robot.position_upper - robot.position_lower) * rng.random(robot.nq)
        return [np.concatenate([q, rng.normal(size=ocp.nx - ocp.nq)]), rng.normal(size=ocp.nu) * 5, params.copy()]

    return draw


@pytest.mark.parametrize("flags", list(WIDTHS))
def test_merit_node_function_matches_the_scalar_function(tmp_path, flags, scenario, robot):
    from codegen.functions import node_functions
    from csqp.ocp import OCP, OcpOptions

    ocp = OCP(scenario, robot, OcpOptions(K=5))
    run_merit = node_functions(ocp, "lanes_test")[2]
    _check(run_merit, tmp_path, flags, _draw_node_inputs(ocp, scenario, robot, np.random.default_rng(3)), rtol=1e-12)


def test_a_function_without_vector_form_evaluates_one_node_per_call(tmp_path):
    x = ca.MX.sym("x", 3)
    function = ca.Function("mx_fn", [x], [ca.sin(x) * ca.sumsqr(x)])
    lib = _build(function, tmp_path, "")
    assert lib[f"{lanes_name(function)}_width"]() == 1
    x0 = np.array([0.3, -1.0, 2.0])
    np.testing.assert_allclose(_lanes(lib, function, [[x0]])[0][0], np.sin(x0) * (x0 @ x0), rtol=1e-15)


def test_an_instruction_without_vector_form_falls_back_to_one_node_per_call(tmp_path):
    x = ca.SX.sym("x", 2)
    function = ca.Function("erf_fn", [x], [ca.erf(x[0]) * x[1]])  # erf has no lane translation
    lib = _build(function, tmp_path, "")
    assert lib[f"{lanes_name(function)}_width"]() == 1
    x0 = np.array([0.4, -2.0])
    np.testing.assert_allclose(_lanes(lib, function, [[x0]])[0][0], _scalar(lib, function, [x0])[0], rtol=1e-15)


def _guarded() -> ca.Function:
    """Two outputs gated by their own conditions beside always-needed ones: the shape of a node
    function whose far pairs' Jacobian rows are if_else(near, row, 0)."""
    x = ca.SX.sym("x", 4)
    near_a, near_b = x[0] < 0, x[1] < 0
    # long enough to be guarded (codegen.lanes._MIN_GUARDED instructions per group)
    shared = sum(ca.sin(k * x[2]) * ca.cos(x[3] / k) for k in range(1, 10))  # feeds both rows: guarded by either
    row_a = ca.if_else(near_a, sum(ca.exp(shared / k) * x[2] + ca.sqrt(ca.fabs(x[3] + k)) for k in range(1, 8)), 0)
    row_b = ca.if_else(near_b, sum(shared * x[3] / (k + x[2] ** 2) for k in range(1, 8)), 0)
    value = x[0] + x[1] * shared  # always needed, and it reads the guarded rows' operand
    clamp = ca.if_else(x[2] < 0, ca.exp(shared), 0) + value  # an if_else read by more than outputs: not a guard
    return ca.Function("guarded", [x], [ca.vertcat(row_a, row_b, clamp, value)])


def test_guarded_instructions_run_only_when_a_lane_needs_them(tmp_path):
    """The emitted code skips the blocks whose conditions no lane meets, and its values equal the
    scalar function's for every mix of near and far lanes (all far, all near, mixed)."""
    function = _guarded()
    source = lanes_source(function)[1]
    assert source.count("lane_any(") == 3  # the helper and the two rows' guards
    for flags in WIDTHS:
        width = WIDTHS[flags]
        patterns = iter([[1.0] * width, [-1.0] * width, [(-1.0) ** lane for lane in range(width)], [1.0, *[-1.0] * (width - 1)], [np.nan] * width])
        rng = np.random.default_rng(11)
        signs: list[float] = []

        def draw() -> list[np.ndarray]:
            nonlocal signs
            if not signs:
                signs = list(next(patterns))
            sign = signs.pop()
            return [np.array([sign * (0.5 + rng.random()), -sign * (0.5 + rng.random()), rng.normal(), rng.normal()])]

        _check(function, tmp_path, flags, draw, rtol=1e-15)


def _bounded() -> ca.Function:
    """A row taken from a cheap bound where that reaches the gate, else from a long exact form, and
    its Jacobian gated on the row: the shape of a far box / cylinder / ellipsoid pair
    (csqp.ocp.OCP._bounded). The Jacobian's guard is computed from the guarded exact value."""
    x = ca.SX.sym("x", 3)
    bound = x[0] - 1.0
    exact = x[0] + sum(ca.sin(k * x[1]) ** 2 * ca.cos(x[2] / k) ** 2 for k in range(1, 60)) / 100  # >= bound
    apart = bound >= 0.1
    row = ca.if_else(apart, bound, exact)
    near = ca.logic_and(ca.logic_not(apart), row < 0.1)
    jacobian = ca.if_else(near, ca.jacobian(exact, x), 0)
    return ca.Function("bounded", [x], [row, jacobian])


def test_a_guard_computed_from_guarded_values_still_guards(tmp_path):
    """The exact form runs only where a lane is not apart, the Jacobian only where one is near, and
    every value equals the scalar function's: lanes apart, near, far by the exact row, mixed."""
    function = _bounded()
    source = lanes_source(function)[1]
    assert source.count("lane_any(w") >= 2  # the exact form's guard and the Jacobian's
    cases = iter([1.5, 0.05, 0.9, -2.0, 1.2, 0.0, np.nan, 3.0] * 8)  # apart, near, far by exact, ...
    rng = np.random.default_rng(4)
    for flags in WIDTHS:
        _check(function, tmp_path, flags, lambda: [np.array([next(cases), rng.normal(), rng.normal()])], rtol=1e-15)


@pytest.mark.parametrize("flags", list(WIDTHS))
def test_running_node_function_with_far_pairs_matches_the_scalar_function(tmp_path, flags, scenario, robot):
    """run_qp with swept rows: far pairs' Jacobian rows are guarded (codegen.lanes) and zero."""
    from codegen.functions import node_functions
    from csqp.ocp import OCP, OcpOptions

    ocp = OCP(scenario, robot, OcpOptions(K=5, safety="swept"))
    run_qp = node_functions(ocp, "lanes_qp_test")[0]
    assert "lane_any(" in lanes_source(run_qp)[1]
    _check(run_qp, tmp_path, flags, _draw_node_inputs(ocp, scenario, robot, np.random.default_rng(5)), rtol=1e-12)


@pytest.mark.parametrize("flags", list(WIDTHS))
def test_node_functions_with_bounded_pairs_match_the_scalar_function(tmp_path_factory, flags):
    """run_qp and run_merit with box, cylinder and ellipsoid pairs (swept rows): each pair's exact
    form is guarded by its bounding sphere's rows (csqp.ocp.OCP._bounded), its Jacobian by its
    rows, and every value is the scalar function's at joints anywhere in their range."""
    from codegen.functions import node_functions
    from csqp.ocp import OCP, OcpOptions
    from csqp.robot import load_robot
    from test_convex_obstacles import _obstacle_scenario

    scenario = _obstacle_scenario(tmp_path_factory.mktemp("bounded_scene"), capsules=3)
    robot = load_robot(scenario)
    ocp = OCP(scenario, robot, OcpOptions(K=9, safety="swept"))
    assert ocp.bounded_pairs == list(range(9))
    run_qp, _, run_merit = node_functions(ocp, "lanes_bounded_test")[:3]
    assert lanes_source(run_merit)[1].count("lane_any(w") >= 9  # one exact form per pair at least
    draw = _draw_node_inputs(ocp, scenario, robot, np.random.default_rng(7))
    for function in (run_qp, run_merit):
        _check(function, tmp_path_factory.mktemp(function.name()), flags, draw, rtol=1e-12)


@pytest.mark.parametrize("flags", list(WIDTHS))
def test_terminal_node_function_matches_the_scalar_function(tmp_path, flags, scenario, robot):
    """term_qp with swept rows in one lane (the generated terminal node): not gated (no guarded
    blocks), every value the scalar function's, at random joint positions."""
    from codegen.functions import node_functions
    from csqp.ocp import OCP, OcpOptions

    ocp = OCP(scenario, robot, OcpOptions(K=5, safety="swept"))
    term_qp = node_functions(ocp, "lanes_term_test")[1]
    assert "lane_any(" not in lanes_source(term_qp, one_lane=True)[1]
    draw_node = _draw_node_inputs(ocp, scenario, robot, np.random.default_rng(6))
    _check(term_qp, tmp_path, flags, lambda: [draw_node()[i] for i in (0, 2)], rtol=1e-12, one_lane=True)
