"""The scenario's open-loop problem: x0 = goal A's q_ik at rest, goal B, quasi-static start."""

from __future__ import annotations

import time

import numpy as np

from csqp.constraints import DEFAULT_SAFETY
from csqp.ocp import OCP, OcpOptions
from csqp.report import ee_poses
from csqp.robot import load_robot
from csqp.scenario import load


def solve_open_loop(scenario_path: str, K: int | None = None, eps: float | None = None, solver: str = "python",
                    safety: str = DEFAULT_SAFETY, safety_samples: int = 1, self_pairs: int | None = None) -> dict:
    """Solve once to the tolerance 1e-6; return the JSON-ready report of `csqp solve --json`."""
    from csqp.closed_loop import make_solver

    scenario = load(scenario_path)
    robot = load_robot(scenario)
    ocp = OCP(scenario, robot, OcpOptions(K=K, safety=safety, safety_samples=safety_samples, self_pairs=self_pairs))
    start, target = scenario.goal(scenario.open_loop.start_goal), scenario.goal(scenario.open_loop.target_goal)
    if start.q_ik is None:
        raise ValueError(f"goal {start.name} has no q_ik: the open-loop problem starts from it")
    x0 = np.concatenate([start.q_ik, np.zeros(robot.nv)])
    params = ocp.params(target.name, eps=eps)
    backend = make_solver(ocp, solver, tolerance=1e-6)
    tic = time.perf_counter()
    result = backend.solve(x0, params, None, max_iter=scenario.open_loop.max_iters)
    elapsed = time.perf_counter() - tic
    obstacles = np.tile(params.vector(ocp.layout)[ocp.layout.obstacles][:, None], (1, ocp.N + 1))
    distances = np.array(ocp.distances.map(ocp.N + 1)(result.xs[:, : ocp.nq].T, obstacles)) if ocp.K else np.zeros((0, ocp.N + 1))
    positions, _ = ee_poses(robot, result.xs[-1:, : ocp.nq])
    return {
        "xs": result.xs.tolist(),
        "us": result.us.tolist(),
        "status": result.status.value,
        "iterations": result.iterations,
        "qp_iterations": result.qp_iterations,
        "kkt": result.kkt,
        "cost": result.cost,
        "solve_time_s": elapsed,
        "min_node_distance": float(distances[:, 1:].min()) if ocp.K else None,
        "node_distances": distances.tolist(),
        "terminal_position_error": float(np.linalg.norm(positions[0] - target.translation)),
        "eps": params.eps,
        "pairs": [pair.name for pair in ocp.pairs],
        "timings": result.timings,
    }
