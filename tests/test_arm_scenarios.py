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
    assert summary["min_mesh_distance"] >= summary["min_distance_all"] - 1e-9  # the fitted capsules contain the meshes
    assert all(goal["reached"] for goal in summary["goals"] if goal["complete"]) and len(summary["goals"]) == 3


def test_mesh_clearance_bounds_the_meshes_and_is_bounded_by_fitted_capsules():
    """The hull distances are lower bounds of coal's own mesh (BVH) distances, and with fitted
    capsules (which contain the meshes) never below the capsules' distance."""
    import coal

    from csqp.mesh_clearance import mesh_distances
    from csqp.motion import obstacle_poses_at
    from csqp.sim import Simulator

    scenario = load("ur5_shelf")
    robot = load_robot(scenario)
    rng = np.random.default_rng(8)
    q = scenario.q0 + rng.normal(scale=0.4, size=(40, robot.nq))
    poses = np.repeat(obstacle_poses_at(scenario.obstacles, 0.0)[None], len(q), axis=0)
    hull = mesh_distances(robot, scenario, q, poses)
    sim = Simulator(robot, scenario)
    data, geometry_data = robot.model.createData(), robot.collision.createData()
    obstacles = [o.shape.to_coal() for o in scenario.obstacles]
    for k, qk in enumerate(q):
        sim.reset(qk, np.zeros(robot.nv))
        assert hull[k] >= sim.true_distances().min() - 1e-9
        pin.forwardKinematics(robot.model, data, qk)
        pin.updateGeometryPlacements(robot.model, data, robot.collision, geometry_data)
        exact = min(
            coal.distance(go.geometry, coal.Transform3s(M.rotation, M.translation), shape,
                          coal.Transform3s(p[3:].reshape(3, 3, order="F"), p[:3]), coal.DistanceRequest(), coal.DistanceResult())
            for go, M in zip(robot.collision.geometryObjects, geometry_data.oMg) if robot.model.frames[go.parentFrame].parentJoint > 0
            for shape, p in zip(obstacles, poses[k])
        )  # fmt: skip
        assert hull[k] <= exact + 1e-6
