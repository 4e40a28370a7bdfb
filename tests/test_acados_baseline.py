"""The acados baseline (csqp.baselines.acados_ocp): what runs without acados, and, where acados is
built (scripts/setup_acados_env.sh, ACADOS_SOURCE_DIR set), that its OCP is csqp's.

Without acados the solver tests are skipped with the reason; csqp's own .venv and CI have no
acados (it is not on PyPI), the benchmark environment does.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from csqp.baselines import AnchorCheckError
from csqp.baselines import acados_ocp
from csqp.baselines.acados_ocp import AcadosSettings, UNTUNED, _status
from csqp.solver import Status


def test_acados_codes_map_to_csqp_statuses():
    assert _status(0, rti=False) == Status.CONVERGED
    assert _status(0, rti=True) == Status.MAX_ITER  # one RTI iteration is not a converged solve
    assert _status(2, rti=False) == _status(3, rti=False) == Status.MAX_ITER
    assert _status(7, rti=False) == Status.TIME_BUDGET
    assert all(not _status(code, rti=False).usable for code in (1, 4, 6))


def test_the_condensing_horizon_needs_no_rebuild():
    assert AcadosSettings(cond_N=5).build_label() == AcadosSettings(cond_N=20).build_label()
    assert AcadosSettings().build_label() != UNTUNED.build_label()


def test_unavailable_says_what_is_missing(monkeypatch, tmp_path):
    monkeypatch.setenv("ACADOS_SOURCE_DIR", str(tmp_path))
    reason = acados_ocp.unavailable()
    assert "acados_template" in reason or "ACADOS_SOURCE_DIR" in reason


requires_acados = pytest.mark.skipif(bool(acados_ocp.unavailable()), reason=acados_ocp.unavailable() or "acados present")


@pytest.fixture(scope="module")
def built(scenario, robot):
    from csqp.closed_loop import make_solver
    from csqp.ocp import OCP, OcpOptions

    ocp = OCP(scenario, robot, OcpOptions(K=2, safety="nodes"))
    return ocp, acados_ocp.AcadosSolver(ocp, AcadosSettings()), make_solver(ocp, "native", 1e-4)


@requires_acados
def test_acados_solves_csqps_ocp(built):
    ocp, solver, reference = built
    report = acados_ocp.check_against_csqp(solver, reference, ocp.params(ocp.scenario.goals[0].name))
    assert report["cost_max_rel_error"] < 1e-6 and report["open_loop"]["max_state_difference"] < 1e-3


@requires_acados
def test_a_different_problem_is_refused(built):
    """The check compares with the reference's own solution: another margin must fail it."""
    ocp, solver, reference = built
    params = ocp.params(ocp.scenario.goals[0].name)

    class OtherMargin:
        def solve(self, x0, p, warm_start=None, max_iter=None, time_budget=None):
            return reference.solve(x0, replace(p, eps=0.3), warm_start, max_iter, time_budget)

    with pytest.raises(AnchorCheckError, match="disagrees"):
        acados_ocp.check_against_csqp(solver, OtherMargin(), params)


@requires_acados
def test_per_node_obstacles_reach_acados(built):
    """An obstacle predicted to move over the horizon: acados' plan keeps csqp's per-node rows."""
    ocp, solver, _ = built
    params = ocp.params(ocp.scenario.goals[0].name)
    poses = np.repeat(ocp.obstacle_poses_at(0.0)[None], ocp.N + 1, axis=0)
    poses[:, :, 2] -= np.linspace(0.0, 0.08, ocp.N + 1)[:, None]  # sinking towards the table
    moving = replace(params, obstacle_poses=poses)
    x0 = ocp.x_init()
    result = solver.solve(x0, moving, None, max_iter=100)
    assert result.status == Status.CONVERGED
    P = moving.matrix(ocp.layout, ocp.N)
    rows = [float(np.min(np.asarray(ocp.constraint_values(result.xs[t], P[t])))) for t in range(1, ocp.N + 1)]
    assert min(rows) > -1e-4


@requires_acados
def test_bad_input_is_a_status_not_nan(built):
    ocp, solver, _ = built
    params = ocp.params(ocp.scenario.goals[0].name)
    x0 = ocp.x_init()
    x0[3] = np.nan
    result = solver.solve(x0, params)
    assert result.status == Status.BAD_INPUT and np.isfinite(result.xs).all() and np.isfinite(result.us).all()
