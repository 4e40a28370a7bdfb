"""The benchmark machinery on a tiny configuration (0.2 s simulated, K = 1), and the anchors' OCP.

Runs every method whose packages are present here; the anchors (crocoddyl, mim-solvers, colmpc)
only exist in .venv-anchor, so in csqp's own .venv they must be skipped with a reason, not fail.
Where they are present: crocoddyl's OCP equals csqp's (cost, dynamics, constraints), mim-solvers
gets the scenario's CSQP settings, and a failed pre-timing check refuses the numbers.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from csqp import bench
from csqp.baselines import missing_anchor_packages
from csqp.cli import build_parser


def test_cli_arguments_reach_the_config():
    args = build_parser().parse_args(["bench", "--pairs", "1,5", "--methods", "fddp-w10,mim-csqp", "--passes", "3"])
    config = bench.config_from_args(args, "csqp bench")
    assert config.pairs == (1, 5) and config.methods == ("fddp-w10", "mim-csqp") and config.passes == 3
    assert config.variants == ("static",)


def test_unknown_method_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="unknown method"):
        bench.run(bench.BenchConfig(methods=("nope",), pairs=(1,), out=tmp_path))


def test_tiny_benchmark(tmp_path):
    config = bench.BenchConfig(pairs=(1,), duration=0.2, python_duration=0.05, passes=2, out=tmp_path)
    output = bench.run(config, log=lambda text: None)
    available = [name for name, m in bench.METHODS.items() if not bench.unavailable(m)]
    assert set(output["skipped"]) == set(bench.METHODS) - set(available)
    if missing_anchor_packages():
        assert "mim-csqp" in output["skipped"] and ".venv-anchor" in output["skipped"]["mim-csqp"]
    assert output["refused"] == {}
    entries = output["results"]["static"]["1"]
    assert set(entries) == set(available)
    for name, entry in entries.items():
        expected_steps = 5 if bench.METHODS[name].reference_duration else 20
        assert entry["steps"] == expected_steps == len(entry["step_min_s"])
        step_min_ms = 1e3 * np.asarray(entry["step_min_s"])  # the reported statistics are the per-step minima's
        assert entry["min_over_passes_ms"]["mean"] == pytest.approx(step_min_ms.mean(), rel=1e-9)
        assert entry["min_over_passes_ms"]["max"] == pytest.approx(step_min_ms.max(), rel=1e-9)
        assert entry["deterministic"], name
        assert sum(entry["status_counts"].values()) == entry["steps"] and not any(entry["fallbacks"].values()), name
        if name.endswith("-rti"):
            assert entry["sqp_iterations_mean"] == 1.0, name  # one SQP iteration per step, by definition
        else:
            assert 1.0 <= entry["sqp_iterations_mean"] <= 10.0, name  # every step iterates, within the profile's 10
        if bench.METHODS[name].needs == "anchors":
            assert entry["anchor_check"]["dynamics_max_abs_error"] < 1e-8
    if "mim-csqp" in entries:
        assert entries["mim-csqp"]["ratio_to_mim_csqp"] == pytest.approx(1.0)
    saved = json.loads((tmp_path / "bench.json").read_text())
    assert saved["results"] == output["results"]
    table = (tmp_path / "bench.md").read_text()
    assert all(f"| {name} |" in table for name in entries)
    assert (tmp_path / "bench.png").stat().st_size > 0 and (tmp_path / "timeline.png").stat().st_size > 0


# -- the anchors themselves (only where crocoddyl, mim-solvers and colmpc are installed) ---------------

anchors = pytest.mark.skipif(bool(missing_anchor_packages()), reason="anchors only in .venv-anchor (scripts/setup_anchor_env.sh)")


@pytest.fixture(scope="module")
def panda():
    from csqp.robot import load_robot
    from csqp.scenario import BENCHMARK_SCENARIO, load

    scenario = load(BENCHMARK_SCENARIO)
    return scenario, load_robot(scenario)


def _crossing(scenario, N, rng):
    """A trajectory from goal A's IK to goal B's, straight through the sphere in joint space."""
    qa, qb = (np.asarray(scenario.goal(name).q_ik, dtype=float) for name in ("A", "B"))
    xs = [np.concatenate([qa + s * (qb - qa), rng.normal(size=qa.size)]) for s in np.linspace(0, 1, N + 1)]
    return xs, [rng.normal(scale=5.0, size=qa.size) for _ in range(N)]


@anchors
@pytest.mark.parametrize("penalty", [None, 10.0, 100.0])
def test_crocoddyl_ocp_equals_csqp_ocp(panda, penalty):
    """Same cost, dynamics and constraints as csqp's OCP, node by node, barrier active."""
    from csqp.baselines.crocoddyl_ocp import CrocoddylSolver
    from csqp.ocp import OCP, OcpOptions

    scenario, robot = panda
    K, N = 5, scenario.ocp.N
    ocp = OCP(scenario, robot, OcpOptions(K=K, penalty_weight=penalty))
    solver = CrocoddylSolver(scenario, robot, K, penalty_weight=penalty)
    rng = np.random.default_rng(3)
    xs, us = _crossing(scenario, N, rng)
    params = ocp.params("B")
    params.x_ref = params.x_ref + 0.1 * rng.normal(size=params.x_ref.size)  # the reference is a parameter
    solver._update(xs[0], params)
    problem = solver.built.problem
    croc_cost = problem.calc(xs, us)
    p = params.vector(ocp.layout)
    running, terminal = ocp.cost_residuals
    residual_sq = [float(np.sum(running(xs[k], us[k], p).full() ** 2)) for k in range(N)]
    csqp_cost = 0.5 * (sum(residual_sq) + float(np.sum(terminal(xs[N], p).full() ** 2)))
    assert croc_cost == pytest.approx(csqp_cost, rel=1e-12)
    for k, data in enumerate(problem.runningDatas):
        assert np.allclose(data.xnext, ocp.step(xs[k], us[k]).full().ravel(), atol=1e-12)
    if penalty is None:
        assert problem.runningDatas[0].g.size == 0  # node 0 is the measured state: unconstrained
        for k in range(1, N):
            g = ocp.running_node(xs[k], us[k], p)[6].full().ravel() + params.eps
            assert np.allclose(problem.runningDatas[k].g, g, atol=1e-12)
        g = ocp.terminal_node(xs[N], p)[2].full().ravel() + params.eps
        assert np.allclose(problem.terminalData.g, g, atol=1e-12)
        assert min(float(np.min(d.g)) for d in problem.runningDatas[1:]) < params.eps  # constraints active
    else:
        hard = OCP(scenario, robot, OcpOptions(K=K))
        assert min(float(hard.running_node(x, us[0], p)[6].full().min()) for x in xs[1:]) < 0  # barrier active


@anchors
def test_mim_csqp_settings_follow_the_scenario(panda):
    import dataclasses

    from csqp.baselines.crocoddyl_ocp import CrocoddylSolver
    from csqp.scenario import CsqpSettings

    scenario, robot = panda
    wanted = CsqpSettings(termination_tolerance=3e-4, max_qp_iters=77, eps_abs=2e-5, eps_rel=3e-5, use_filter_line_search=False)
    assert wanted != scenario.solver.csqp  # other values than the file's, so that they must travel
    scenario = dataclasses.replace(scenario, solver=dataclasses.replace(scenario.solver, csqp=wanted))
    solver = CrocoddylSolver(scenario, robot, 5).solver
    assert solver.termination_tolerance == wanted.termination_tolerance and solver.max_qp_iters == wanted.max_qp_iters
    assert (solver.eps_abs, solver.eps_rel) == (wanted.eps_abs, wanted.eps_rel)
    assert solver.use_filter_line_search is wanted.use_filter_line_search


@anchors
def test_obstacle_poses_reach_colmpc(panda):
    """colmpc reads the obstacle placements through the shared GeometryModel: a moved obstacle is seen."""
    from csqp.baselines.crocoddyl_ocp import CrocoddylSolver
    from csqp.ocp import OCP, OcpOptions

    scenario, robot = panda
    ocp, solver = OCP(scenario, robot, OcpOptions(K=5)), CrocoddylSolver(scenario, robot, 5)
    N = scenario.ocp.N
    x = np.concatenate([scenario.q0, np.zeros(robot.nv)])
    params = ocp.params("A")
    solver._update(x, params)
    solver.built.problem.calc([x] * (N + 1), [np.zeros(robot.nv)] * N)
    before = np.array(solver.built.problem.terminalData.g)
    params.obstacle_poses = params.obstacle_poses.copy()
    params.obstacle_poses[0, 2] += 0.1  # sphere 10 cm up, towards the hand
    solver._update(x, params)
    solver.built.problem.calc([x] * (N + 1), [np.zeros(robot.nv)] * N)
    g = ocp.terminal_node(x, params.vector(ocp.layout))[2].full().ravel() + params.eps
    assert np.all(np.array(solver.built.problem.terminalData.g) < before - 0.05)
    assert np.allclose(solver.built.problem.terminalData.g, g, atol=1e-12)


@anchors
def test_held_obstacles_given_per_node_are_accepted_and_moving_ones_refused(panda):
    """The controller's predictors give poses per node: held ones (the same at every node) are what
    crocoddyl's one shared placement can represent; a predicted motion is refused with a status."""
    from csqp.baselines.crocoddyl_ocp import CrocoddylSolver
    from csqp.ocp import OCP, OcpOptions
    from csqp.solver import Status

    scenario, robot = panda
    ocp, solver = OCP(scenario, robot, OcpOptions(K=5)), CrocoddylSolver(scenario, robot, 5)
    x = np.concatenate([scenario.goal("A").q_ik, np.zeros(robot.nv)])
    held = np.repeat(ocp.obstacle_poses_at(0.0)[None], ocp.N + 1, axis=0)
    once = solver.solve(x, ocp.params("B"), max_iter=20)
    per_node = solver.solve(x, ocp.params("B", obstacle_poses=held), max_iter=20)
    assert per_node.status == once.status != Status.BAD_INPUT and np.allclose(per_node.us, once.us, atol=1e-3)
    moving = held.copy()
    moving[:, 0, 2] += 0.01 * np.arange(ocp.N + 1)
    assert solver.solve(x, ocp.params("B", obstacle_poses=moving)).status == Status.BAD_INPUT


@anchors
def test_wrong_dynamics_are_refused(tmp_path, monkeypatch):
    """If crocoddyl disagreed with pin.aba (e.g. the wheels against pin 4.1), no numbers are reported."""
    import pinocchio as pin

    aba = pin.aba
    monkeypatch.setattr(pin, "aba", lambda *args: aba(*args) + 1e-3)
    config = bench.BenchConfig(pairs=(1,), methods=("fddp-w10", "mim-csqp"), duration=0.05, passes=1, out=tmp_path)
    output = bench.run(config, log=lambda text: None)
    assert set(output["refused"]) == {"fddp-w10", "mim-csqp"} and "dynamics" in output["refused"]["mim-csqp"]
    assert output["results"] == {}
    assert "Refused" in (tmp_path / "bench.md").read_text()
