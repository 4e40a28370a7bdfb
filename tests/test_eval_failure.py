"""A distance query without an answer is a solver status, never a crash (coal's GJK/EPA can fail).

The recorded case: a campaign scene (a tilted cylinder near the hand path) with swept rows; at MPC
step 519 a line-search trial asks coal for link7's capsule against the cylinder and coal returns
no answer (-DBL_MAX, NaN normal). The two recorded solves replay it on a fresh solver. Before
trials that fail were treated as rejected, the second solve aborted with "generated function
failed" and took the closed loop down with it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from csqp.mpc import MpcController
from csqp.native import native_solver
from csqp.ocp import OCP, OcpOptions, Params
from csqp.robot import load_robot
from csqp.scenario import load
from csqp.solver import Result, Status, WarmStart

DATA = Path(__file__).parent / "data"


def _recorded_calls(ocp: OCP) -> list[tuple[np.ndarray, Params, WarmStart]]:
    data = np.load(DATA / "coal_failure_calls.npz")
    calls = []
    for i in range(2):
        params = Params(data[f"{i}_goal_position"], data[f"{i}_goal_rotation"], data[f"{i}_x_ref"], float(data[f"{i}_eps"]),
                        data[f"{i}_obstacle_poses"], data[f"{i}_obstacle_velocities"])  # fmt: skip
        calls.append((data[f"{i}_x0"], params, WarmStart(data[f"{i}_xs"], data[f"{i}_us"], data[f"{i}_duals"])))
    return calls


@pytest.mark.skipif(__import__("importlib").util.find_spec("coal") is None, reason="needs coal")
def test_a_failed_coal_query_in_the_line_search_is_a_rejected_trial():
    scenario = load(DATA / "coal_failure_scene.json")
    # the cylinder would take the iterative closed form under "auto": force the coal path
    ocp = OCP(scenario, load_robot(scenario), OcpOptions(safety="swept", distance_backend="coal"))
    solver = native_solver(ocp, tolerance=scenario.solver.sqp_termination_tolerance)
    results = [solver.solve(x0, params, warm, max_iter=10) for x0, params, warm in _recorded_calls(ocp)]
    for result in results:
        assert result.status in (Status.CONVERGED, Status.MAX_ITER, Status.EVAL_FAILED)
        assert np.isfinite(result.xs).all() and np.isfinite(result.us).all()


class _FailingSolver:
    """A solver whose evaluation fails: the controller must fall back, never apply its output."""

    def solve(self, x0, params, warm_start=None, max_iter=None, time_budget=None) -> Result:
        xs, us = np.full((21, 14), np.nan), np.full((20, 7), np.nan)
        return Result(xs=xs, us=us, status=Status.EVAL_FAILED, iterations=0, qp_iterations=0, kkt=np.nan, cost=np.nan,
                      max_violation=np.nan)  # fmt: skip


def test_the_controller_falls_back_when_an_evaluation_fails(scenario, robot):
    ocp = OCP(scenario, robot)
    x0 = np.concatenate([scenario.q0, scenario.v0])
    controller = MpcController(ocp, _FailingSolver(), max_iter=10)
    held = np.tile(np.arange(1.0, 8.0), (ocp.N, 1))
    controller.plan = Result(xs=np.tile(x0, (ocp.N + 1, 1)), us=held, status=Status.CONVERGED, iterations=1, qp_iterations=1,
                             kkt=0.0, cost=0.0, max_violation=0.0)  # fmt: skip
    tau, record = controller.step(0.01, x0, ocp.obstacle_poses_at(0.01))
    assert record.status == "eval_failed" and record.fallback == "previous_plan"
    assert np.isfinite(tau).all() and not Status.EVAL_FAILED.usable


class _FailsOnce:
    """The native solver, except that its third solve reports an unrecoverable coal query."""

    def __init__(self, inner) -> None:
        self.inner, self.calls = inner, 0

    def solve(self, x0, params, warm_start=None, max_iter=None, time_budget=None) -> Result:
        self.calls += 1
        result = self.inner.solve(x0, params, warm_start, max_iter, time_budget)
        if self.calls == 3:
            return Result(xs=result.xs, us=result.us, status=Status.EVAL_FAILED, iterations=0, qp_iterations=0, kkt=np.nan,
                          cost=np.nan, max_violation=np.nan, message="coal found no distance for pair 'p' at any tolerance at node 4",
                          eval_failures=1, distance_retries=2)  # fmt: skip
        return result


def test_an_unrecoverable_evaluation_is_counted_and_printed_as_one_line(tmp_path, capsys):
    from csqp.cli import _print_summary
    from csqp.closed_loop import SimulationRequest, make_solver, run

    request = SimulationRequest("panda_sphere", duration=0.1, K=1, out=tmp_path, animation=False)
    loop = run(request, progress=lambda *a, **k: None,
               solver_factory=lambda ocp, scenario, robot: _FailsOnce(make_solver(ocp, "native", 1e-6)))  # fmt: skip
    configuration = loop.summary["configuration"]
    assert configuration["evaluation_failures"] == {"coal found no distance for pair 'p' at any tolerance at node 4": 1}
    assert configuration["distance_retries"] == 2 and configuration["fallbacks"]["previous_plan"] == 1
    _print_summary(loop.summary, tmp_path)
    lines = [line for line in capsys.readouterr().out.splitlines() if "evaluation failed" in line]
    assert lines == ["  evaluation failed in 1 solve(s), which fell back: coal found no distance for pair 'p' at any tolerance at node 4"]
