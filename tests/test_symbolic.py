"""The CasADi rigid-body algorithms against Pinocchio, and the compiled C against the SX."""

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from conftest import random_configurations
from csqp.cbuild import compile_functions
from csqp.symbolic import log3, log6, log6_jacobian

SAMPLES = 200


@pytest.fixture(scope="module")
def samples(robot):
    rng = np.random.default_rng(7)
    q = random_configurations(robot, rng, SAMPLES)
    v = rng.normal(scale=2.0, size=(SAMPLES, robot.nv))
    tau = rng.normal(scale=20.0, size=(SAMPLES, robot.nv))
    a = rng.normal(scale=5.0, size=(SAMPLES, robot.nv))
    return q, v, tau, a


def _batched(function: ca.Function, *columns):
    """Evaluate a Function on all samples at once (one map call, not one Python call per sample)."""
    outputs = function.map(columns[0].shape[0])(*[c.T for c in columns])
    outputs = outputs if isinstance(outputs, (list, tuple)) else [outputs]
    return [np.array(o) for o in outputs]


def _relative_error(value, reference) -> float:
    return float(np.max(np.abs(value - reference) / np.maximum(1.0, np.abs(reference))))


def test_every_frame_placement_matches_pinocchio(robot, symbolic, samples):
    q = samples[0]
    data = robot.model.createData()
    for frame in robot.model.frames:
        R, p = _batched(symbolic.frame_placement(frame.name), q)
        for k in range(0, SAMPLES, 10):
            pin.framesForwardKinematics(robot.model, data, q[k])
            reference = data.oMf[robot.model.getFrameId(frame.name)]
            assert np.abs(R[:, 3 * k : 3 * k + 3] - reference.rotation).max() < 1e-12, frame.name
            assert np.abs(p[:, k] - reference.translation).max() < 1e-12, frame.name


def test_rnea_gravity_aba_match_pinocchio(robot, symbolic, samples):
    q, v, tau, a = samples
    model, data = robot.model, robot.model.createData()
    (rnea,) = _batched(symbolic.rnea, q, v, a)
    (gravity,) = _batched(symbolic.gravity, q)
    (aba,) = _batched(symbolic.aba, q, v, tau)
    for k in range(SAMPLES):
        assert _relative_error(rnea[:, k], pin.rnea(model, data, q[k], v[k], a[k])) < 1e-9
        assert _relative_error(gravity[:, k], pin.computeGeneralizedGravity(model, data, q[k])) < 1e-9
        assert _relative_error(aba[:, k], pin.aba(model, data, q[k], v[k], tau[k])) < 1e-9


def test_crba_matches_pinocchio(robot, symbolic, samples):
    q = samples[0]
    data = robot.model.createData()
    (M,) = _batched(symbolic.crba, q)
    for k in range(0, SAMPLES, 5):
        reference = pin.crba(robot.model, data, q[k])
        reference = np.triu(reference) + np.triu(reference, 1).T
        assert _relative_error(M[:, 7 * k : 7 * k + 7], reference) < 1e-9


def test_world_frame_rnea_derivatives_match_pinocchio(robot, symbolic, samples):
    """tau, M, dtau/dq, dtau/dv of the one-pass analytic algorithm = computeRNEADerivatives / crba."""
    s = symbolic
    tau, M, dq, dv = s.rnea_derivatives_expr(s.q, s.v, s.a)
    function = ca.Function("rnea_derivatives", [s.q, s.v, s.a], [tau, M, dq, dv])
    q, v, _, a = samples
    tau, M, dq, dv = _batched(function, q, v, a)
    model, data = robot.model, robot.model.createData()
    n = robot.nv
    for k in range(0, SAMPLES, 2):
        block = slice(n * k, n * k + n)
        pin.computeRNEADerivatives(model, data, q[k], v[k], a[k])
        assert _relative_error(dq[:, block], data.dtau_dq) < 1e-9
        assert _relative_error(dv[:, block], data.dtau_dv) < 1e-9
        reference = np.triu(data.M) + np.triu(data.M, 1).T
        assert _relative_error(M[:, block], reference) < 1e-9
        assert _relative_error(tau[:, k], pin.rnea(model, data, q[k], v[k], a[k])) < 1e-9


def test_aba_derivatives_match_pinocchio(robot, symbolic, samples):
    q, v, tau, _ = samples
    data = robot.model.createData()
    a, da_dq, da_dv, da_dtau = _batched(symbolic.aba_derivatives, q, v, tau)
    n = robot.nv
    for k in range(SAMPLES):
        pin.computeABADerivatives(robot.model, data, q[k], v[k], tau[k])
        minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
        block = slice(n * k, n * k + n)
        assert _relative_error(da_dq[:, block], data.ddq_dq) < 1e-9
        assert _relative_error(da_dv[:, block], data.ddq_dv) < 1e-9
        assert _relative_error(da_dtau[:, block], minv) < 1e-9


def test_aba_jacobian_form_equals_plain_ad(symbolic, samples):
    """The M^-1 [-dRNEA/dq, -dRNEA/dv, I] form equals CasADi's jacobian(aba) (the slower option)."""
    s = symbolic
    plain = ca.Function("plain", [s.q, s.v, s.tau], [ca.jacobian(s.aba_expr(s.q, s.v, s.tau), ca.vertcat(s.q, s.v, s.tau))])
    q, v, tau, _ = samples
    for k in range(0, SAMPLES, 20):
        _, dq, dv, dtau = s.aba_derivatives(q[k], v[k], tau[k])
        assert np.abs(np.hstack([dq, dv, dtau]) - np.array(plain(q[k], v[k], tau[k]))).max() < 1e-9


def test_euler_step_and_its_jacobians(robot, symbolic, samples):
    q, v, tau, _ = samples
    dt = 0.05
    nx = 2 * robot.nq
    x = ca.SX.sym("x", nx)
    x_next, dx_dx, dx_du = symbolic.euler_step_jacobians_expr(x, symbolic.tau, dt)
    step = ca.Function("step", [x, symbolic.tau], [x_next, dx_dx, dx_du])
    data = robot.model.createData()
    for k in range(0, SAMPLES, 10):
        xk = np.concatenate([q[k], v[k]])
        value, fx, fu = (np.array(o) for o in step(xk, tau[k]))
        v_next = v[k] + dt * pin.aba(robot.model, data, q[k], v[k], tau[k])
        assert _relative_error(value.ravel(), np.concatenate([q[k] + dt * v_next, v_next])) < 1e-9
        h = 1e-6  # central differences: truncation ~h^2, rounding ~1e-16/h
        fd_x = np.column_stack(
            [(np.array(step(xk + h * e, tau[k])[0]) - np.array(step(xk - h * e, tau[k])[0])).ravel() / (2 * h) for e in np.eye(nx)]
        )
        fd_u = np.column_stack(
            [(np.array(step(xk, tau[k] + h * e)[0]) - np.array(step(xk, tau[k] - h * e)[0])).ravel() / (2 * h) for e in np.eye(7)]
        )
        assert _relative_error(fx, fd_x) < 1e-6
        assert _relative_error(fu, fd_u) < 1e-6


def _log_function():
    R, p = ca.SX.sym("R", 3, 3), ca.SX.sym("p", 3)
    w = log6(R, p)
    return ca.Function("log6", [R, p], [w, ca.jacobian(w, ca.vertcat(ca.vec(R), p))])


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-7, 1e-4, 0.01, 0.5, 1.5, 2.5, 3.0, 3.13, np.pi - 1e-6, np.pi - 1e-9])
def test_log6_matches_pinocchio_from_identity_to_pi(angle, rng):
    log = _log_function()
    for _ in range(20):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        M = pin.exp6(pin.Motion(rng.normal(size=3), angle * axis))
        value, jacobian = log(M.rotation, M.translation)
        assert np.abs(np.array(value).ravel() - pin.log6(M).vector).max() < 1e-9
        assert np.all(np.isfinite(np.array(jacobian)))


def test_log6_at_exactly_pi_is_a_valid_logarithm(rng):
    log = _log_function()
    for axis in [np.eye(3)[0], np.eye(3)[1], np.eye(3)[2], rng.normal(size=3)]:
        axis = axis / np.linalg.norm(axis)
        M = pin.SE3(pin.exp3(np.pi * axis), rng.normal(size=3))
        value, jacobian = log(M.rotation, M.translation)
        value = np.array(value).ravel()
        assert abs(np.linalg.norm(value[3:]) - np.pi) < 1e-9
        assert np.abs(pin.exp6(pin.Motion(value)).homogeneous - M.homogeneous).max() < 1e-9
        assert np.all(np.isfinite(np.array(jacobian)))


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-4, 0.5, 2.0, 3.0])
def test_log6_jacobian_matches_pinocchio(angle, rng):
    R, p = ca.SX.sym("R", 3, 3), ca.SX.sym("p", 3)
    jlog = ca.Function("jlog6", [R, p], [log6_jacobian(R, p)])
    for _ in range(10):
        axis = rng.normal(size=3)
        M = pin.exp6(pin.Motion(rng.normal(size=3), angle * axis / np.linalg.norm(axis)))
        assert np.abs(np.array(jlog(M.rotation, M.translation)) - pin.Jlog6(M)).max() < 1e-7


def test_frame_jacobians_match_pinocchio_local(robot, symbolic, samples):
    q_sym = ca.SX.sym("q", robot.nq)
    data = robot.model.createData()
    for frame_id in (robot.ee_frame_id, robot.model.getFrameId("panda_link4")):
        jacobian = ca.Function("J", [q_sym], [symbolic.frame_jacobian_expr(q_sym, frame_id)])
        for q in samples[0][::20]:
            pin.computeJointJacobians(robot.model, data, q)
            pin.updateFramePlacements(robot.model, data)
            reference = pin.getFrameJacobian(robot.model, data, frame_id, pin.LOCAL)
            assert np.abs(np.array(jacobian(q)) - reference).max() < 1e-12


def test_log3_derivative_matches_finite_differences(rng):
    w_sym = ca.SX.sym("w", 3)
    R = ca.SX.eye(3)  # R(w) = exp(skew(w)) by Rodrigues, so log3(R(w)) = w for |w| < pi
    theta = ca.sqrt(ca.sumsqr(w_sym))
    K = ca.skew(w_sym / theta)
    R = R + ca.sin(theta) * K + (1 - ca.cos(theta)) * K @ K
    roundtrip = ca.Function("rt", [w_sym], [ca.jacobian(log3(R), w_sym)])
    for _ in range(20):
        w = rng.normal(size=3)
        w *= rng.uniform(0.01, 3.0) / np.linalg.norm(w)
        assert np.abs(np.array(roundtrip(w)) - np.eye(3)).max() < 1e-8


def test_compiled_c_equals_sx(symbolic, samples, build_cache):
    functions = [symbolic.aba, symbolic.aba_derivatives, symbolic.rnea, symbolic.gravity]
    compiled = compile_functions(functions, "test_dynamics", cache_dir=build_cache, progress=None)
    q, v, tau, a = samples
    for function in functions:
        inputs = {"aba": (q, v, tau), "aba_derivatives": (q, v, tau), "rnea": (q, v, a), "gravity": (q,)}[function.name()]
        for reference, generated in zip(_batched(function, *inputs), _batched(compiled[function.name()], *inputs)):
            assert np.abs(reference - generated).max() <= 1e-12 * max(1.0, np.abs(reference).max())
    again = compile_functions(functions, "test_dynamics", cache_dir=build_cache, progress=None)
    assert again.cached and again.library == compiled.library


def test_missing_compiler_is_a_clear_error(symbolic, build_cache, monkeypatch):
    from csqp import cbuild

    monkeypatch.setattr(cbuild.shutil, "which", lambda name: None)
    with pytest.raises(cbuild.CompilerNotFoundError, match="no C compiler found"):
        compile_functions([symbolic.gravity], "no_compiler", cache_dir=build_cache, progress=None)


def test_unknown_frame_and_bad_sizes(symbolic):
    with pytest.raises(KeyError, match="unknown frame"):
        symbolic.frame_placement("panda_link42")
    with pytest.raises(ValueError, match="q must have 7 entries"):
        symbolic.check_state(np.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        symbolic.check_state(np.zeros(7), np.full(7, np.nan))
    with pytest.raises(RuntimeError):
        symbolic.aba(np.zeros(6), np.zeros(7), np.zeros(7))
