"""The committed generated solver: up to date with the generator, builds outside the repository
with make and cmake (installable, find_package-able), example runs, sanitizer-clean, no heap
allocation inside solve, error codes on bad input through the C API."""

from __future__ import annotations

import filecmp
import fnmatch
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from native_harness import GENERATED, NAME, REPO, built_copy, link, run

HAVE_CMAKE = shutil.which("cmake") is not None


@pytest.fixture(scope="session")
def built(tmp_path_factory) -> Path:
    return built_copy(tmp_path_factory.mktemp("native"))


def _is_build_artefact(name: str) -> bool:
    """Objects and libraries an in-place `make` leaves beside the sources (the directory's .gitignore)."""
    patterns = (GENERATED / ".gitignore").read_text().split()
    return any(fnmatch.fnmatch(name, pattern) for pattern in patterns if not pattern.endswith("/"))


def test_committed_copy_is_what_the_generator_writes(tmp_path):
    from codegen.generate import generate

    generated = generate("panda_sphere", 5, tmp_path / NAME)
    built = {p.name for p in GENERATED.iterdir() if p.is_file() and _is_build_artefact(p.name)}
    committed = sorted(p.name for p in GENERATED.iterdir() if p.is_file() and p.name not in built)
    assert committed == generated.files, "file set differs: regenerate with `csqp generate panda_sphere --pairs 5`"
    stale = [f for f in generated.files if not filecmp.cmp(GENERATED / f, tmp_path / NAME / f, shallow=False)]
    assert not stale, f"generated/{NAME} is out of date ({stale}): run `csqp generate panda_sphere --pairs 5`"


def test_generation_is_deterministic(tmp_path):
    from codegen.generate import generate

    first = generate("panda_sphere", 1, tmp_path / "a", name="s")
    generate("panda_sphere", 1, tmp_path / "b", name="s")
    assert all(filecmp.cmp(tmp_path / "a" / f, tmp_path / "b" / f, shallow=False) for f in first.files)
    text = "".join((tmp_path / "a" / f).read_text() for f in first.files)
    assert str(tmp_path) not in text and str(REPO) not in text


def _example_numbers(output: str) -> dict[str, float]:
    return {
        "iterations": int(re.search(r"iterations (\d+)", output).group(1)),
        "kkt": float(re.search(r"kkt (\S+)", output).group(1)),
        "cost": float(re.search(r"cost (\S+)", output).group(1)),
        "error": float(re.search(r"terminal position error (\S+)", output).group(1)),
        "distance": float(re.search(r"min distance (\S+)", output).group(1)),
    }


def test_make_build_outside_the_repo_runs_the_example(built, scenario, robot):
    """The example's open-loop solve is the Python reference's: same iterations, cost, terminal
    error and closest node distance (each to the digits the example prints)."""
    import numpy as np
    import pinocchio as pin

    from csqp.constraints import DEFAULT_SAFETY
    from csqp.ocp import OCP, OcpOptions
    from csqp.solver import Status
    from csqp.solver.sqp import SQPSolver, SqpOptions

    assert REPO not in built.parents
    numbers = _example_numbers(run(["./example"], built).stdout)
    assert (built / f"lib{NAME}.so").is_file() and (built / f"lib{NAME}.a").is_file()
    ocp = OCP(scenario, robot, OcpOptions(K=5, safety=DEFAULT_SAFETY))
    start, target = scenario.goal(scenario.open_loop.start_goal), scenario.open_loop.target_goal
    params = ocp.params(target)
    reference = SQPSolver(ocp, SqpOptions(tolerance=1e-6, compiled=True)).solve(
        np.concatenate([start.q_ik, np.zeros(ocp.nq)]), params, None, max_iter=scenario.open_loop.max_iters
    )
    assert reference.status == Status.CONVERGED and numbers["kkt"] <= 1e-6
    assert numbers["iterations"] == reference.iterations
    assert numbers["cost"] == pytest.approx(reference.cost, rel=1e-8)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, reference.xs[-1, : robot.nq])
    error = np.linalg.norm(data.oMf[robot.ee_frame_id].translation - params.goal_position)
    assert numbers["error"] == pytest.approx(error, abs=1e-4)
    p = params.matrix(ocp.layout, ocp.N)
    g = np.concatenate([np.ravel(ocp.constraint_values(x, p[t + 1]))[: ocp.n_obstacle_rows] for t, x in enumerate(reference.xs[1:])])
    assert numbers["distance"] == pytest.approx(g.min() + params.eps, abs=1e-5)
    assert numbers["distance"] >= params.eps - 1e-6


@pytest.mark.skipif(not HAVE_CMAKE, reason="cmake not installed")
def test_cmake_build_install_and_find_package(tmp_path):
    source = tmp_path / "src"
    shutil.copytree(GENERATED, source)
    flags = ["-DCMAKE_BUILD_TYPE=None", "-DCMAKE_C_FLAGS=-O0"]  # the Makefile test covers -O2; keep this fast
    run(["cmake", "-S", str(source), "-B", str(tmp_path / "build"), *flags], tmp_path)
    run(["cmake", "--build", str(tmp_path / "build"), "-j2"], tmp_path)
    assert "status converged" in run([str(tmp_path / "build" / "example")], tmp_path).stdout
    if shutil.which("c++"):  # the C++ control-loop skeleton is a target (run at -O2 under TSan below; -O0 is too slow for its budget)
        assert (tmp_path / "build" / "controller_example").is_file()
    run(["cmake", "--install", str(tmp_path / "build"), "--prefix", str(tmp_path / "prefix")], tmp_path)
    consumer = tmp_path / "consumer"
    consumer.mkdir()
    (consumer / "CMakeLists.txt").write_text(
        f"cmake_minimum_required(VERSION 3.13)\nproject(consumer C)\nfind_package({NAME} REQUIRED)\n"
        f"add_executable(app app.c)\ntarget_link_libraries(app {NAME}::{NAME}_static)\n"
    )
    (consumer / "app.c").write_text(
        f'#include "{NAME}.h"\nint main(void) {{ {NAME}_solver *s = {NAME}_create(); int ok = s != 0; {NAME}_free(s); return !ok; }}\n'
    )
    run(["cmake", "-S", str(consumer), "-B", str(consumer / "build"), f"-DCMAKE_PREFIX_PATH={tmp_path / 'prefix'}"], tmp_path)
    run(["cmake", "--build", str(consumer / "build")], tmp_path)
    run([str(consumer / "build" / "app")], tmp_path)


def test_example_is_clean_under_asan_and_ubsan(built):
    flags = ["-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-Wall", "-Wextra", "-Werror"]
    program = link(built, "example_asan", [str(built / "example.c")], flags)
    result = run([str(program)], built)
    assert "status converged" in result.stdout and "runtime error" not in result.stderr


def test_c_api_error_codes_and_no_allocation_in_solve(built):
    wraps = ["-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc", "-O2", "-Wall", "-Wextra"]
    program = link(built, "api_checks", [str(REPO / "tests" / "c" / "api_checks.c")], wraps)
    result = subprocess.run([str(program)], capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "FAIL" not in result.stdout and "allocations during solves: 0" in result.stdout


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_api_call_sequences_are_clean_under_sanitizers(built, seed):
    """tests/c/api_fuzz.c: 3000 random calls with nasty doubles, bad indices and NULLs under
    ASan + UBSan; documented codes only, finite outputs after usable statuses, no allocation."""
    flags = ["-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer",
             "-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc", "-Wall", "-Wextra", "-Werror"]  # fmt: skip
    program = link(built, "api_fuzz", [str(REPO / "tests" / "c" / "api_fuzz.c")], flags)
    result = subprocess.run([str(program), str(seed), "3000"], capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 0 and "runtime error" not in result.stderr, result.stdout[-2000:] + result.stderr[-3000:]
    assert result.stdout.startswith("ok 3000 calls")


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_example_is_clean_under_valgrind(built):
    result = subprocess.run(["valgrind", "--error-exitcode=9", "--leak-check=full", "./example"], cwd=built,
                            capture_output=True, text=True, timeout=300, check=False)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert "All heap blocks were freed" in result.stderr


def test_coal_pairs_generate_calls_to_the_coal_external(scenario, robot, tmp_path):
    """Pairs served by coal are generated (tests/test_generated_coal.py builds and solves such a solver)."""
    from codegen.functions import node_functions
    from codegen.generate import generate_ocp
    from csqp.ocp import OCP, OcpOptions

    ocp = OCP(scenario, robot, OcpOptions(K=2, distance_backend="coal"))
    assert all(f.is_a("MXFunction") for f in node_functions(ocp, "s")[:4])
    generated = generate_ocp(ocp, tmp_path, "s")
    assert generated.coal and {"coal_distance_external.cpp", "coal_shapes.h"} <= set(generated.files)
    assert (tmp_path / "coal_shapes.h").read_text().count("CSQP_SPHERE") == 2
    assert "COAL_PREFIX" in (tmp_path / "Makefile").read_text() and "COAL_PREFIX" in (tmp_path / "CMakeLists.txt").read_text()
    qp_source = (tmp_path / "s_run_qp.c").read_text()
    assert "csqp_coal_distance_gradient(" in qp_source and "jac_csqp_coal_distance(" not in qp_source


def test_missing_make_is_a_clear_error(tmp_path, monkeypatch):
    from codegen import build

    monkeypatch.setattr(build.shutil, "which", lambda name: None if name == "make" else "/usr/bin/" + name)
    with pytest.raises(build.CompilerNotFoundError, match="`make` was not found"):
        build.make(tmp_path, "all", progress=None)


def test_host_flags_fall_back_to_portable_ones(monkeypatch):
    from codegen import build

    class Refused:
        returncode = 1

    monkeypatch.setattr(build.subprocess, "run", lambda *args, **kwargs: Refused())
    assert build.host_cflags.__wrapped__() == build.PORTABLE_CFLAGS


def test_two_generated_solvers_link_into_one_program_and_solve(tmp_path):
    """Each solver's runtime carries its prefix (csqp_prefix.h): two solvers of different K link
    statically into one C program, no symbol clashes or is shared, and each solves its own OCP."""
    from codegen.generate import generate

    names = {"one": 1, "two": 2}
    for name, K in names.items():
        generate("panda_sphere", K, tmp_path / name, name=name)
        run(["make", "-j2", f"lib{name}.a"], tmp_path / name)
        symbols = run(["nm", "-g", "--defined-only", f"lib{name}.a"], tmp_path / name).stdout.split()
        assert [s for s in symbols if s.startswith("csqp_")] == []
    calls = "".join(
        f"    {{ {n}_solver *s = {n}_create(); {n}_stats st; int dims[6]; {n}_dimensions(dims);\n"
        f"      {n}_set_x0(s, x0); int status = {n}_solve(s, 20, 1e9); {n}_get_stats(s, &st);\n"
        f'      printf("{n} ng %d status %d kkt %.3g\\n", dims[3], status, st.kkt); {n}_free(s); }}\n'
        for n in names
    )
    (tmp_path / "main.c").write_text(
        '#include <stdio.h>\n#include "one.h"\n#include "two.h"\n'
        "int main(void) {\n    const double x0[14] = {0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.785};\n" + calls + "    return 0;\n}\n"
    )
    run(["gcc", "-std=c99", "-O1", "-I", "one", "-I", "two", "main.c", "one/libone.a", "two/libtwo.a", "-lm", "-o", "both"], tmp_path)
    lines = run(["./both"], tmp_path).stdout.splitlines()
    ng = [int(line.split()[2]) for line in lines]
    assert ng[1] == 2 * ng[0] > 0  # each program sees its own model table
    assert all(line.split()[4] in ("0", "1") for line in lines), lines  # converged or max_iter


def test_a_clock_hook_replaces_the_posix_clock(built, tmp_path):
    """-DCSQP_CLOCK_HOOK=f: budgets and timings read the embedding program's clock (here one that
    advances 1 s per reading), not clock_gettime."""
    source = tmp_path / "hook.c"
    source.write_text(
        f'#include <stdio.h>\n#include "{NAME}.h"\nstatic int readings;\n'
        "double fake_clock(void) { return (double)readings++; }\n"
        f"int main(void) {{\n    {NAME}_solver *s = {NAME}_create(); {NAME}_stats st;\n"
        "    const double x0[14] = {0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.785};\n"
        f"    {NAME}_set_x0(s, x0); int status = {NAME}_solve(s, 10, 2.5); {NAME}_get_stats(s, &st);\n"
        '    printf("%d %d %g %d\\n", status, st.iterations, st.t_total, readings);\n'
        f"    {NAME}_free(s); return 0;\n}}\n"
    )
    program = link(built, "clock_hook", [str(source)], ["-O1", "-DCSQP_CLOCK_HOOK=fake_clock"])
    status, iterations, total, readings = run([str(program)], built).stdout.split()
    assert int(status) == 2 and int(iterations) <= 1  # TIME_BUDGET after at most one step: 1 "s" per reading
    assert float(total) == int(float(total)) >= 3 and int(readings) >= 4


@pytest.mark.skipif(shutil.which("g++") is None, reason="needs g++")
def test_the_cpp_controller_skeleton_is_race_free_under_thread_sanitizer(built):
    """controller_example.cpp: 1 kHz loop and 100 Hz solver thread share only the triple buffers."""
    program = built / "controller_tsan"
    run(["g++", "-std=c++17", "-O1", "-g", "-fsanitize=thread", "-I", str(built), str(built / "controller_example.cpp"),
         str(built / f"lib{NAME}.a"), "-lm", "-pthread", "-o", str(program)], built)  # fmt: skip
    result = subprocess.run([str(program), "1"], cwd=built, capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0 and "ThreadSanitizer" not in result.stderr, result.stdout + result.stderr[-3000:]
    # how many cycles fit in the 1 s is the machine's load (995 in a CI run beside two fuzzing jobs)
    assert re.match(r"ok: [1-9]\d* control cycles", result.stdout), result.stdout
