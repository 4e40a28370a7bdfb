"""Signed distance between two convex shapes as a CasADi Callback, backed by coal.

Used where the collision constraints are evaluated from Python (prototyping, the simulator, tests);
generated solvers use the C++ external in `codegen/coal_external` instead. Both share the pose
convention and the analytic Jacobian below.

Pose: 12 numbers, position (3) then the rotation matrix in column-major order (9).
Jacobian (n = unit normal from A to B, w = witness points in world, l = R^T (w - p)):
    dd/dp_a = -n,  dd/dvec(R_a) = -vec(n l_a^T),  dd/dp_b = +n,  dd/dvec(R_b) = +vec(n l_b^T).
"""

from __future__ import annotations

import math

import casadi
import numpy as np

from csqp.shapes import Shape

# GJK's tolerance bounds the distance error; the witness normal (hence the Jacobian) is only about
# its square root accurate on curved shapes, so it is much tighter than coal's 1e-6 default. EPA
# fails outright (coal then reports -DBL_MAX) on some ellipsoid penetrations below ~1e-8, so EPA
# stays near its default. The C++ external is built with the same values.
GJK_TOLERANCE = 1e-12
EPA_TOLERANCE = 1e-7
# Even so coal finds no answer for about 1 query in 50,000-200,000 (capsule vs ellipsoid, measured;
# e.g. an EPA that does not converge at 1e-7 on a 7.8 cm penetration, answered at 1e-6). A query
# without an answer is retried at each looser (GJK, EPA) pair in turn before it counts as failed:
# a slightly less accurate distance beats a rejected line-search trial or a failed solve.
TOLERANCE_LADDER: tuple[tuple[float, float], ...] = ((GJK_TOLERANCE, EPA_TOLERANCE), (1e-9, 1e-6), (1e-6, 1e-5))
# coal's witness data must satisfy w_b - w_a = d n; beyond this (m) the result is not trusted.
CONSISTENCY_TOLERANCE = 1e-6


class DistanceError(RuntimeError):
    """coal gave no usable signed distance (non-finite input or result) for a shape pair."""


def distance_request(gjk_tolerance: float = GJK_TOLERANCE, epa_tolerance: float = EPA_TOLERANCE):
    """The coal request of every evaluation (the first rung of TOLERANCE_LADDER by default), so
    tests can reproduce values exactly."""
    import coal

    request = coal.DistanceRequest()
    request.enable_signed_distance = True
    request.gjk_tolerance = gjk_tolerance
    request.epa_tolerance = epa_tolerance
    # A reused solver must not warm-start from the previous call: results stay history-independent.
    request.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
    return request


def usable(result, d: float) -> bool:
    """Whether coal's answer is one: w_b - w_a = d n with a unit n. This also rejects its "no
    answer" (+-DBL_MAX distance, NaN witness points), as every comparison with NaN is false."""
    if not abs(d) < 1e300:  # -DBL_MAX (or NaN): its witness points would overflow the products below
        return False
    normal = result.normal
    gap = result.getNearestPoint2() - result.getNearestPoint1()
    return bool(abs(normal.dot(normal) - 1.0) < 1e-6 and abs(normal.dot(gap) - d) < CONSISTENCY_TOLERANCE)


def distance_jacobian(
    pose_a: np.ndarray, pose_b: np.ndarray, w_a: np.ndarray, w_b: np.ndarray, normal: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Gradients of the signed distance w.r.t. the two 12-vector poses, from coal's witness data."""
    l_a = pose_a[3:].reshape(3, 3, order="F").T @ (w_a - pose_a[:3])
    l_b = pose_b[3:].reshape(3, 3, order="F").T @ (w_b - pose_b[:3])
    jac_a = np.concatenate((-normal, -np.outer(normal, l_a).ravel(order="F")))
    jac_b = np.concatenate((normal, np.outer(normal, l_b).ravel(order="F")))
    return jac_a, jac_b


def first_answer(compute, tf_a, tf_b, requests, result) -> tuple[float, int]:
    """(d, index) from the first of `requests` that coal answers for one pair (a coal
    ComputeDistance) at (tf_a, tf_b); `result` then holds its witness data. DistanceError says why
    each failed."""
    failures = []
    for index, request in enumerate(requests):
        result.clear()  # coal only keeps a result if it beats the stored minimum
        try:
            d = compute(tf_a, tf_b, request, result)
        except Exception as exc:  # coal reports internal inconsistencies as C++ exceptions
            failures.append(f"coal raised {exc}")
            continue
        if usable(result, d):
            return d, index
        failures.append(f"no answer (d={d:.3g})")
    tolerances = ", ".join(f"GJK {r.gjk_tolerance:g} / EPA {r.epa_tolerance:g}" for r in requests)
    raise DistanceError(f"{'; '.join(dict.fromkeys(failures))} at every tolerance ({tolerances})")


class _CoalPair:
    """coal geometries, request and result for one pair, shared by the value and Jacobian callbacks."""

    def __init__(self, shape_a: Shape, shape_b: Shape, name: str) -> None:
        import coal

        self.label = f"{name!r} ({shape_a} vs {shape_b})"
        # ComputeDistance keeps raw pointers: the geometries must live as long as it does.
        self._geometries = (shape_a.to_coal(), shape_b.to_coal())
        self._compute = coal.ComputeDistance(*self._geometries)
        self._requests = [distance_request(gjk, epa) for gjk, epa in TOLERANCE_LADDER]
        self._result = coal.DistanceResult()
        self.retries = 0  # queries answered only at a looser rung of TOLERANCE_LADDER
        self._tf_a = coal.Transform3s()  # reused: setting is cheaper than constructing
        self._tf_b = coal.Transform3s()

    def distance(self, pose_a: np.ndarray, pose_b: np.ndarray) -> float:
        """Signed distance; raises DistanceError rather than ever returning NaN."""
        # Dot products catch NaN/inf anywhere in either pose (and absurdly large entries); `.dot` is
        # several times cheaper than `@` on such tiny arrays.
        if not math.isfinite(pose_a.dot(pose_a) + pose_b.dot(pose_b)):
            raise DistanceError(f"coal distance {self.label}: non-finite pose input")
        self._tf_a.setTranslation(pose_a[:3])
        self._tf_a.setRotation(pose_a[3:].reshape(3, 3, order="F"))
        self._tf_b.setTranslation(pose_b[:3])
        self._tf_b.setRotation(pose_b[3:].reshape(3, 3, order="F"))
        try:
            d, rung = first_answer(self._compute, self._tf_a, self._tf_b, self._requests, self._result)
        except DistanceError as error:
            raise DistanceError(f"coal distance {self.label}: {error}") from None
        self.retries += rung > 0
        return d

    def jacobian(self, pose_a: np.ndarray, pose_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gradients w.r.t. both poses from the witness points and normal of a fresh, checked query."""
        self.distance(pose_a, pose_b)
        res = self._result
        return distance_jacobian(pose_a, pose_b, res.getNearestPoint1(), res.getNearestPoint2(), res.normal)


_POSE = casadi.Sparsity.dense(12, 1)
_SCALAR = casadi.Sparsity.dense(1, 1)
_ROW = casadi.Sparsity.dense(1, 12)


class _CoalDistanceJacobian(casadi.Callback):
    """(pose_a, pose_b, out_d) -> (jac_d_pose_a, jac_d_pose_b), the layout CasADi asks of get_jacobian."""

    def __init__(self, pair: _CoalPair, name: str, opts: dict) -> None:
        casadi.Callback.__init__(self)
        self._pair = pair
        self.construct(name, opts)

    def get_n_in(self) -> int:
        return 3

    def get_n_out(self) -> int:
        return 2

    def get_sparsity_in(self, i: int) -> casadi.Sparsity:
        return _POSE if i < 2 else casadi.Sparsity(1, 1)  # the nominal output is not needed

    def get_sparsity_out(self, i: int) -> casadi.Sparsity:
        return _ROW

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg, res) -> int:
        pose_a = np.frombuffer(arg[0], dtype=np.float64)
        pose_b = np.frombuffer(arg[1], dtype=np.float64)
        jac_a, jac_b = self._pair.jacobian(pose_a, pose_b)
        for buffer, value in zip(res, (jac_a, jac_b)):
            if buffer is not None:  # CasADi passes None for an output it does not need (e.g. d/dp_b in d/dq)
                np.frombuffer(buffer, dtype=np.float64)[:] = value
        return 0


class CoalDistance(casadi.Callback):
    """(pose_a[12], pose_b[12]) -> signed distance d (negative in penetration) for one shape pair.

    Keep this object alive as long as any expression built on it is used: CasADi only holds a
    weak link to Python callbacks.
    """

    def __init__(self, shape_a: Shape, shape_b: Shape, name: str, opts: dict | None = None) -> None:
        casadi.Callback.__init__(self)
        self._pair = _CoalPair(shape_a, shape_b, name)
        # Every Jacobian callback handed to CasADi is kept: CasADi does not own Python callbacks and
        # may ask again (its cache holds weak references), while older expressions still use the first.
        self._jacobians: list[_CoalDistanceJacobian] = []
        self.construct(name, opts or {})

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ("pose_a", "pose_b")[i]

    def get_name_out(self, i: int) -> str:
        return "d"

    def get_sparsity_in(self, i: int) -> casadi.Sparsity:
        return _POSE

    def get_sparsity_out(self, i: int) -> casadi.Sparsity:
        return _SCALAR

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg, res) -> int:
        d = self._pair.distance(np.frombuffer(arg[0], dtype=np.float64), np.frombuffer(arg[1], dtype=np.float64))
        if res[0] is not None:  # None when the caller needs none of this call's outputs
            np.frombuffer(res[0], dtype=np.float64)[0] = d
        return 0

    @property
    def retries(self) -> int:
        """Queries so far that coal answered only at a looser rung of TOLERANCE_LADDER."""
        return self._pair.retries

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name: str, inames: list[str], onames: list[str], opts: dict) -> casadi.Function:
        self._jacobians.append(_CoalDistanceJacobian(self._pair, name, opts))
        return self._jacobians[-1]


def coal_distance_function(shape_a: Shape, shape_b: Shape, name: str) -> CoalDistance:
    """A ready-to-call distance Function for one pair; the caller must keep the returned object."""
    return CoalDistance(shape_a, shape_b, name)
