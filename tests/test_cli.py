"""The command line reports expected failures in one line with a status code, never a traceback."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


def test_a_missing_compiler_is_one_line(tmp_path):
    env = {**os.environ, "PATH": str(tmp_path), "CC": "", "CSQP_CACHE_DIR": str(tmp_path / "cache")}
    command = [sys.executable, "-m", "csqp.cli", "generate", "panda_sphere", "--pairs", "1", "-o", str(tmp_path / "out")]
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 3
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("csqp: cannot build the solver:")
    assert "no C compiler found" in result.stderr or "`make` was not found" in result.stderr


def test_a_compiler_asked_for_and_missing_is_one_line_not_a_fall_back(tmp_path):
    """CC names a compiler that is not there: an error naming it, not a silent build with gcc."""
    env = {**os.environ, "CC": "/nonexistent/cc", "CSQP_CACHE_DIR": str(tmp_path / "cache")}
    result = _csqp("generate", "panda_sphere", "--pairs", "1", "-o", str(tmp_path / "out"), env=env)
    assert result.returncode == 3 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines() == [
        "csqp: cannot build the solver: the C compiler '/nonexistent/cc' ($CC) was not found; install it, or unset CC to use gcc, cc or clang"
    ]
    assert not (tmp_path / "out" / "libpanda_sphere_k1.so").exists()


def test_an_unwritable_output_is_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = _csqp("generate", "panda_sphere", "--pairs", "1", "--no-build", "-o", str(blocker / "out"))
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and str(blocker) in result.stderr


def _csqp(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "csqp.cli", *args], capture_output=True, text=True, timeout=600, **kwargs)


def test_solve_writes_a_solution_that_the_simulator_finds_clear(tmp_path):
    import json

    import numpy as np

    from csqp.robot import load_robot
    from csqp.scenario import load
    from csqp.sim import Simulator

    result = _csqp("solve", "--json", str(tmp_path / "solution.json"))
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "solution.json").read_text())
    assert report["status"] == "converged" and "converged" in result.stdout
    scenario = load("panda_sphere")
    robot = load_robot(scenario)
    sim = Simulator(robot, scenario)  # the plant's own coal distances, independent of the OCP code
    pairs = scenario.collision_pairs()
    for x in np.asarray(report["xs"])[1:]:
        sim.reset(x[: robot.nq], np.zeros(robot.nv))
        distances = sim.true_distances()
        assert min(distances[i, j] for i, j in pairs) >= report["eps"] - 1e-6


def test_validate_reports_agreement_with_pinocchio():
    result = _csqp("validate", "--samples", "5")
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1].strip() == "OK"


def test_bad_arguments_are_one_line_errors():
    result = _csqp("simulate", "--variant", "wobble", "--duration", "0.1", "--no-animation")
    assert result.returncode == 2 and "unknown variant 'wobble'" in result.stderr and "Traceback" not in result.stderr
    result = _csqp("solve", "no_such_scenario.json")
    assert result.returncode == 2 and "bad scenario" in result.stderr and "Traceback" not in result.stderr


def test_robot_show_prints_and_draws_the_fitted_capsules(tmp_path):
    result = _csqp("robot", "show", "ur5", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "forearm_link_cap" in result.stdout and "every collision vertex is inside the capsules" in result.stdout
    assert (tmp_path / "capsules.png").stat().st_size > 10_000
    from pathlib import Path

    from meshcat.servers.zmqserver import VIEWER_ROOT

    viewer = (Path(VIEWER_ROOT) / "main.min.js").stat().st_size  # the page without a scene
    assert (tmp_path / "capsules.html").stat().st_size > viewer + 100_000  # the meshes and capsules
    unknown = _csqp("robot", "show", "ur42")
    assert unknown.returncode == 2 and "Traceback" not in unknown.stderr and "neither an arm" in unknown.stderr


def test_the_disturbance_observer_is_on_by_default_and_campaign_flags_reproduce_it():
    from csqp.campaign.methods import method
    from csqp.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["simulate"]).observer and parser.parse_args(["demo"]).observer
    assert not parser.parse_args(["simulate", "--no-observer"]).observer
    assert method("csqp").observer and "--no-observer" not in method("csqp").simulate_flags()
    for name in ("csqp-no-observer", "csqp-nodes"):  # the paper's CSQP sends its plans' torques
        assert "--no-observer" in method(name).simulate_flags()


def test_the_hessian_flag_reaches_the_solver(monkeypatch, tmp_path):
    """--hessian picks the QP Hessian of the closed loop's solver (Gauss-Newton by default)."""
    from csqp import closed_loop
    from csqp.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["simulate"]).hessian == "gauss-newton"
    assert parser.parse_args(["demo", "--hessian", "quasi-newton"]).hessian == "quasi-newton"
    with pytest.raises(SystemExit):
        parser.parse_args(["simulate", "--hessian", "newton"])
    made = []
    monkeypatch.setattr(closed_loop, "make_solver", lambda ocp, kind, tolerance, hessian: made.append(hessian) or object())
    closed_loop.prepare(closed_loop.SimulationRequest("panda_sphere", hessian="quasi-newton", out=tmp_path))
    assert made == ["quasi-newton"]
