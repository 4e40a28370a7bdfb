"""The quasi-Newton QP Hessian: the BFGS update, the QP pattern, and C against the Python reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp

from csqp.native import NativeSolver, native_solver
from csqp.ocp import OCP, OcpOptions
from csqp.robot import load_robot
from csqp.scenario import BENCHMARK_SCENARIO, load
from csqp.solver import GAUSS_NEWTON, QUASI_NEWTON, Status
from csqp.solver.quasi_newton import FIRST_QP, StageCurvature, bfgs_update
from csqp.solver.sqp import SQPSolver, SqpOptions


def test_bfgs_update_meets_the_secant_and_stays_positive_semidefinite():
    rng = np.random.default_rng(3)
    B = np.zeros((5, 5))
    curvature = rng.normal(size=(5, 5))
    curvature = curvature @ curvature.T + np.eye(5)  # a convex quadratic's Hessian
    for _ in range(8):
        s = rng.normal(size=5)
        B = bfgs_update(B, s, curvature @ s)
        assert np.allclose(B @ s, curvature @ s)  # the secant condition of the last pair
        assert np.linalg.eigvalsh(B).min() > -1e-9
    assert np.linalg.eigvalsh(B).max() <= np.linalg.eigvalsh(curvature).max() * (1 + 1e-9)  # bounded by the true curvature


def test_bfgs_update_skips_pairs_without_positive_curvature():
    B = np.diag([1.0, 2.0])
    s = np.array([1.0, 0.0])
    assert bfgs_update(B, s, np.array([-1.0, 0.5])) is B  # negative curvature: a convex obstacle's side
    assert bfgs_update(B, s, np.array([0.0, 3.0])) is B  # orthogonal to the step
    assert bfgs_update(B, np.zeros(2), np.ones(2)) is B  # no step
    assert bfgs_update(B, s, np.array([np.nan, 0.0])) is B


@pytest.fixture(scope="module")
def problem():
    """Every pair linearised (no Jacobian gate): a pair at the gate's threshold switches between
    gated and not on rounding, which the estimate's tail amplifies (with the 0.10 m gate C and
    Python reach the same point in 35 and 44 iterations); the gate's parity is test_native's."""
    scenario = load(BENCHMARK_SCENARIO)
    robot = load_robot(scenario)
    ocp = OCP(scenario, robot, OcpOptions(K=5, safety="nodes", jacobian_gate=math.inf))
    x0 = np.concatenate([scenario.goal("A").q_ik, np.zeros(7)])
    return scenario, ocp, x0, ocp.params("B")


def test_stage_pattern_holds_the_gauss_newton_hessian_and_dense_stage_blocks(problem):
    _, ocp, x0, params = problem
    reference = SQPSolver(ocp, SqpOptions(hessian=QUASI_NEWTON))
    guess = reference.initial_guess(x0)
    P = np.array(reference.transcription.subproblem(guess.xs.T, guess.us.T, params.matrix(ocp.layout, ocp.N).T)[0].nonzeros())
    curvature = reference.curvature
    indices, indptr, shape = curvature.pattern
    as_pattern = sp.csc_matrix((curvature.values(P, False), indices, indptr), shape=shape).toarray()
    assert np.array_equal(as_pattern, reference.transcription.csc("P", P).toarray())
    curvature.estimates = [np.full(B.shape, 1.0 + k) for k, B in enumerate(curvature.estimates)]
    added = sp.csc_matrix((curvature.values(P, True), indices, indptr), shape=shape).toarray() - as_pattern
    for k, block in enumerate(curvature.blocks):  # every stage's upper triangle, nothing across stages
        assert np.allclose(added[block, block], np.triu(np.full((block.stop - block.start,) * 2, 1.0 + k)), rtol=0, atol=1e-12)
    assert np.count_nonzero(np.abs(added) > 1e-12) == sum((b.stop - b.start) * (b.stop - b.start + 1) // 2 for b in curvature.blocks)
    assert isinstance(curvature, StageCurvature)


def test_reference_uses_the_estimate_from_the_third_qp_only(problem):
    """Before FIRST_QP the iterates are Gauss-Newton's; after it they differ, to the same solution."""
    _, ocp, x0, params = problem
    gauss_newton = SQPSolver(ocp, SqpOptions(max_iter=200))
    quasi_newton = SQPSolver(ocp, SqpOptions(max_iter=200, hessian=QUASI_NEWTON))
    for k in range(1, FIRST_QP):
        a, b = gauss_newton.solve(x0, params, max_iter=k), quasi_newton.solve(x0, params, max_iter=k)
        assert np.abs(a.xs - b.xs).max() < 1e-9
    a, b = gauss_newton.solve(x0, params, max_iter=FIRST_QP), quasi_newton.solve(x0, params, max_iter=FIRST_QP)
    assert np.abs(a.xs - b.xs).max() > 1e-6
    a, b = gauss_newton.solve(x0, params), quasi_newton.solve(x0, params)
    assert a.status == b.status == Status.CONVERGED
    assert b.cost == pytest.approx(a.cost, rel=1e-7) and np.abs(a.xs - b.xs).max() < 1e-3


@pytest.fixture(scope="module")
def native(problem) -> NativeSolver:
    _, ocp, _, _ = problem
    return native_solver(ocp, max_iter=200, hessian=QUASI_NEWTON, progress=None)


def test_generated_c_follows_the_reference(problem, native):
    """The same estimate in C: the same iterates, iteration count and solution as the reference."""
    _, ocp, x0, params = problem
    reference = SQPSolver(ocp, SqpOptions(max_iter=200, hessian=QUASI_NEWTON))
    for k in (FIRST_QP, FIRST_QP + 2):
        ours, theirs = native.solve(x0, params, max_iter=k), reference.solve(x0, params, max_iter=k)
        assert ours.cost == pytest.approx(theirs.cost, rel=1e-5)
        assert np.abs(ours.xs - theirs.xs).max() < 1e-3
    ours, theirs = native.solve(x0, params), reference.solve(x0, params)
    assert ours.status == theirs.status == Status.CONVERGED and ours.iterations == theirs.iterations
    assert ours.cost == pytest.approx(theirs.cost, rel=1e-8)
    assert np.abs(ours.xs - theirs.xs).max() < 1e-6


def test_hessian_modes_are_checked(problem, native):
    _, ocp, _, _ = problem
    assert native.lib.get_hessian(native._handle) == 1
    assert native.lib.set_hessian(native._handle, 2) < 0 and native.lib.get_hessian(native._handle) == 1
    with pytest.raises(ValueError, match="hessian"):
        NativeSolver(native.lib, ocp, hessian="newton")
    with pytest.raises(ValueError, match="hessian"):
        SqpOptions(hessian="newton")
    default = NativeSolver(native.lib, ocp)
    assert default.hessian == GAUSS_NEWTON == SqpOptions().hessian and native.lib.get_hessian(default._handle) == 0
