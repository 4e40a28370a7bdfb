"""The bundled scenarios of arms other than the Panda: goals reachable, the generated solver of a
UR5 with self-collision rows builds, its example runs and agrees with the Python reference, and
its closed loop reaches every goal without touching the obstacles or itself."""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest

from csqp.ocp import OCP, OcpOptions
from csqp.robot import load_robot
from csqp.scenario import load
from csqp.solver import Status
from csqp.solver.sqp import SQPSolver, SqpOptions
from native_harness import run

ARM_SCENARIOS = ["ur5_shelf", "xarm7_table"]


@pytest.mark.parametrize("name", ARM_SCENARIOS)
def test_goals_are_reached_by_their_ik_configurations_and_the_start_is_clear(name):
    scenario = load(name)
    robot = load_robot(scenario)
    data = robot.model.createData()
    for goal in scenario.goals:
        pin.framesForwardKinematics(robot.model, data, goal.q_ik)
        pose = data.oMf[robot.ee_frame_id]
        assert np.abs(pose.translation - goal.translation).max() < 1e-5
        assert np.abs(pose.rotation - goal.rotation).max() < 1e-5
    from csqp.sim import Simulator

    sim = Simulator(robot, scenario)
    assert min(sim.true_distances()[i, j] for i, j in scenario.collision_pairs()) > scenario.ocp.eps
    assert sim.true_self_distances().min() > scenario.self_collision.eps


def test_generated_ur5_solver_example_matches_the_reference(tmp_path):
    from codegen.build import PORTABLE_CFLAGS, make
    from codegen.generate import generate

    scenario = load("ur5_shelf")
    generated = generate(scenario, 5, tmp_path / "ur5", safety="nodes")
    assert generated.name == "ur5_shelf_k5_s4_nodes"
    make(generated.directory, "all", PORTABLE_CFLAGS)
    output = run(["./example"], generated.directory).stdout
    iterations = int(re.search(r"iterations (\d+)", output).group(1))
    cost = float(re.search(r"cost (\S+)", output).group(1))
    ocp = OCP(scenario, load_robot(scenario), OcpOptions(K=5, safety="nodes"))
    start, target = scenario.goal(scenario.open_loop.start_goal), scenario.open_loop.target_goal
    reference = SQPSolver(ocp, SqpOptions(tolerance=1e-6, compiled=True)).solve(
        np.concatenate([start.q_ik, np.zeros(ocp.nq)]), ocp.params(target), None, max_iter=scenario.open_loop.max_iters
    )
    assert "status converged" in output and reference.status == Status.CONVERGED
    assert iterations == reference.iterations
    assert cost == pytest.approx(reference.cost, rel=1e-8)


def test_ur5_closed_loop_reaches_every_goal_clear_of_obstacles_and_itself(build_cache, monkeypatch):
    from csqp.closed_loop import SimulationRequest, run as run_loop

    monkeypatch.setenv("CSQP_CACHE_DIR", str(build_cache))
    summary = run_loop(SimulationRequest(scenario="ur5_shelf", animation=False), progress=None).summary
    assert summary["success"] and not summary["collided"]
    assert summary["time_below_eps_ms"] == 0.0
    assert summary["min_self_distance"] >= 0.01 - 1e-3
    assert all(goal["reached"] for goal in summary["goals"] if goal["complete"]) and len(summary["goals"]) == 3
