"""ctypes binding of a generated C solver (`csqp generate`) behind the common Solver interface.

`NativeSolver` loads a built lib<name>.so and needs no generator; `native_solver(ocp)` builds
one on demand (importing the generator lazily, and caching by content in the csqp cache). Inputs the C API
rejects (NaN, wrong shapes) come back as Status.BAD_INPUT with a message, as from the Python
reference; arguments outside the API's range raise ValueError; anything else raises NativeError.
"""

from __future__ import annotations

import ctypes
import math
import weakref
from collections.abc import Callable
from pathlib import Path

import numpy as np

from csqp.cbuild import print_progress
from csqp.ocp import OCP, Params
from csqp.solver import GAUSS_NEWTON, HESSIANS, Result, Status, WarmStart

_STATUS = {0: Status.CONVERGED, 1: Status.MAX_ITER, 2: Status.TIME_BUDGET, 3: Status.QP_FAILED, 4: Status.INFEASIBLE,
           5: Status.EVAL_FAILED}  # fmt: skip
ERR_NULL, ERR_NONFINITE, ERR_ARGUMENT, ERR_NO_X0, ERR_EVAL, ERR_NO_SOLVE, ERR_NUMERICAL = -1, -2, -3, -4, -5, -6, -7  # sqp.h
MAX_ITER_CAP = 1000
ABI_VERSION = 3  # the generated C API this binding speaks (codegen.generate.ABI_VERSION)


class NativeError(RuntimeError):
    """The C library reported an error that is not the caller's input."""


class _Stats(ctypes.Structure):
    _fields_ = [
        ("iterations", ctypes.c_int), ("qp_iterations", ctypes.c_int), ("elastic", ctypes.c_int),
        ("kkt", ctypes.c_double), ("cost", ctypes.c_double), ("max_violation", ctypes.c_double),
        ("max_slack", ctypes.c_double), ("t_total", ctypes.c_double), ("t_derivatives", ctypes.c_double),
        ("t_qp", ctypes.c_double), ("t_line_search", ctypes.c_double), ("t_prepare", ctypes.c_double),
        ("eval_failures", ctypes.c_int), ("distance_retries", ctypes.c_int), ("failed_node", ctypes.c_int),
        ("failed_pair", ctypes.c_int),
    ]  # fmt: skip


class _Options(ctypes.Structure):
    _fields_ = [(n, ctypes.c_double) for n in ("tolerance", "elastic_weight", "filter_margin", "min_step")]


_P = ctypes.c_void_p  # double arrays pass as addresses: array.ctypes.data is 5x cheaper than data_as
_SIGNATURES = {  # name: (restype, argtypes); handle arguments are c_void_p
    "create": (ctypes.c_void_p, []),
    "free": (None, [ctypes.c_void_p]),
    "dimensions": (ctypes.c_int, [ctypes.POINTER(ctypes.c_int)]),
    "get_options": (ctypes.c_int, [ctypes.c_void_p, ctypes.POINTER(_Options)]),
    "set_options": (ctypes.c_int, [ctypes.c_void_p, ctypes.POINTER(_Options)]),
    "set_x0": (ctypes.c_int, [ctypes.c_void_p, _P]),
    "set_params_horizon": (ctypes.c_int, [ctypes.c_void_p, _P]),
    "get_node_params": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_int, _P]),
    "set_warm_start": (ctypes.c_int, [ctypes.c_void_p, _P, _P, _P]),
    "reset_warm_start": (ctypes.c_int, [ctypes.c_void_p]),
    "shift_warm_start": (ctypes.c_int, [ctypes.c_void_p]),
    "solve": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_int, ctypes.c_double]),
    "set_hessian": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_int]),
    "get_hessian": (ctypes.c_int, [ctypes.c_void_p]),
    "prepare": (ctypes.c_int, [ctypes.c_void_p]),
    "get_xs": (ctypes.c_int, [ctypes.c_void_p, _P]),
    "get_us": (ctypes.c_int, [ctypes.c_void_p, _P]),
    "get_duals": (ctypes.c_int, [ctypes.c_void_p, _P]),
    "get_constraints": (ctypes.c_int, [ctypes.c_void_p, _P]),
    "get_stats": (ctypes.c_int, [ctypes.c_void_p, ctypes.POINTER(_Stats)]),
    "get_feedback_gain": (ctypes.c_int, [ctypes.c_void_p, _P]),
    "status_string": (ctypes.c_char_p, [ctypes.c_int]),
    "abi_version": (ctypes.c_int, []),
    "version": (ctypes.c_char_p, []),
}


def _ptr(array: np.ndarray | None) -> int | None:
    """Address of a C-contiguous float64 array that the caller keeps alive during the call."""
    return None if array is None else array.ctypes.data


def _same_guess(warm_start: WarmStart | None, prepared: WarmStart) -> bool:
    """warm_start is what prepare() set, up to xs[0] (the measured state replaces it)."""
    if warm_start is None or np.shape(warm_start.xs) != prepared.xs.shape or np.shape(warm_start.us) != prepared.us.shape:
        return False
    if prepared.duals is None:
        if warm_start.duals is not None:
            return False
    elif np.shape(warm_start.duals) != prepared.duals.shape or not np.array_equal(warm_start.duals, prepared.duals):
        return False
    return np.array_equal(warm_start.xs[1:], prepared.xs[1:]) and np.array_equal(warm_start.us, prepared.us)


def _doubles(values, shape: tuple[int, ...]) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(values, dtype=float).reshape(shape))


class NativeLibrary:
    """The C functions of one generated solver, prefixed by its name."""

    def __init__(self, path: Path | str, name: str):
        self.path, self.name = Path(path), name
        self._dll = ctypes.CDLL(str(self.path))
        for short, (restype, argtypes) in _SIGNATURES.items():
            try:
                function = getattr(self._dll, f"{name}_{short}")
            except AttributeError:
                raise NativeError(
                    f"{self.path} has no {name}_{short}: not a {name} solver, or generated by an older csqp; regenerate it "
                    f"(csqp generate)"
                ) from None
            function.restype, function.argtypes = restype, argtypes
            setattr(self, short, function)
        if self.abi_version() != ABI_VERSION:
            raise NativeError(
                f"{self.path} speaks C API ABI {self.abi_version()} ({self.version().decode()}), this csqp speaks {ABI_VERSION}: "
                f"regenerate it (csqp generate)"
            )

    def message(self, code: int) -> str:
        return self.status_string(code).decode()


class NativeSolver:
    """A generated C solver behind the Solver interface: solve(x0, params, warm_start) -> Result."""

    def __init__(self, library: NativeLibrary, ocp: OCP, max_iter: int = 100, time_budget: float = math.inf, tolerance: float = 1e-6,
                 hessian: str = GAUSS_NEWTON):  # fmt: skip
        if hessian not in HESSIANS:
            raise ValueError(f"hessian must be one of {HESSIANS}, got {hessian!r}")
        self.lib, self.ocp, self.hessian = library, ocp, hessian
        self.max_iter, self.time_budget = max_iter, time_budget
        dims = (ctypes.c_int * 6)()
        library.dimensions(dims)
        expected = (ocp.N, ocp.nx, ocp.nu, ocp.ng, ocp.layout.size)
        if tuple(dims[:5]) != expected:
            raise NativeError(f"{library.path} was generated for (N, nx, nu, ng, np) = {tuple(dims[:5])}, the OCP has {expected}")
        self.n_duals = dims[5]
        handle = library.create()
        if not handle:
            raise MemoryError(f"{library.name}_create failed")
        self._handle = ctypes.c_void_p(handle)
        self._finalizer = weakref.finalize(self, library.free, self._handle)
        options = _Options()
        self._check(library.get_options(self._handle, ctypes.byref(options)))
        options.tolerance = tolerance
        self._check(library.set_options(self._handle, ctypes.byref(options)))
        self._check(library.set_hessian(self._handle, HESSIANS.index(hessian)))
        self._prepared: tuple[np.ndarray, WarmStart] | None = None  # what prepare() evaluated at

    def _check(self, code: int) -> int:
        if code == ERR_ARGUMENT:
            raise ValueError(f"{self.lib.name}: {self.lib.message(code)}")
        if code < 0:
            raise NativeError(f"{self.lib.name}: {self.lib.message(code)}")
        return code

    def _bad_input(self, warm_start: WarmStart | None, message: str) -> Result:
        """Like SQPSolver: the warm start if it is usable, else a gravity hold at the scenario's start."""
        o = self.ocp
        usable = warm_start is not None and not self._warm_start_shape_problem(warm_start)
        if usable and np.isfinite(warm_start.xs).all() and np.isfinite(warm_start.us).all():
            xs, us = warm_start.xs.copy(), warm_start.us.copy()
        else:
            x = np.concatenate([o.x_init()[: o.nq], np.zeros(o.nq)])
            gravity = np.array(o.gravity(x[: o.nq])).ravel()
            xs, us = np.tile(x, (o.N + 1, 1)), np.tile(gravity, (o.N, 1))
        return Result(xs, us, Status.BAD_INPUT, 0, 0, math.inf, math.inf, math.inf, message=message)

    def _warm_start_shape_problem(self, warm_start: WarmStart) -> str:
        """Shapes only: set_warm_start itself rejects NaN and inf (ERR_NONFINITE)."""
        o = self.ocp
        if np.shape(warm_start.xs) != (o.N + 1, o.nx) or np.shape(warm_start.us) != (o.N, o.nu):
            return f"warm start must have xs ({o.N + 1}, {o.nx}) and us ({o.N}, {o.nu})"
        return ""

    def _guess_arrays(self, warm_start: WarmStart) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(xs, us, duals) as contiguous doubles for set_warm_start; duals of another size are dropped."""
        o, duals = self.ocp, warm_start.duals
        duals = _doubles(duals, (self.n_duals,)) if duals is not None and np.shape(duals) == (self.n_duals,) else None
        return _doubles(warm_start.xs, (o.N + 1, o.nx)), _doubles(warm_start.us, (o.N, o.nu)), duals

    def solve(
        self,
        x0: np.ndarray,
        params: Params,
        warm_start: WarmStart | None = None,
        max_iter: int | None = None,
        time_budget: float | None = None,
    ) -> Result:
        o, lib, h = self.ocp, self.lib, self._handle
        max_iter = self.max_iter if max_iter is None else int(max_iter)
        budget = self.time_budget if time_budget is None else float(time_budget)
        if not 0 <= max_iter <= MAX_ITER_CAP or not budget > 0:
            raise ValueError(f"need 0 <= max_iter <= {MAX_ITER_CAP} and time_budget > 0, got {max_iter}, {budget}")
        try:
            p = self._param_matrix(params)
        except ValueError as error:
            return self._bad_input(warm_start, str(error))
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (o.nx,):
            return self._bad_input(warm_start, f"x0 must have shape ({o.nx},), got {x0.shape}")
        if warm_start is not None and (problem := self._warm_start_shape_problem(warm_start)):
            return self._bad_input(warm_start, problem)
        x0 = _doubles(x0, (o.nx,))
        prepared, self._prepared = self._prepared, None
        # what prepare() evaluated is kept as it is: setting it again would discard the preparation
        reuse = prepared is not None and np.array_equal(p, prepared[0]) and _same_guess(warm_start, prepared[1])
        inputs = [(lib.set_x0, x0, "x0")] + ([] if reuse else [(lib.set_params_horizon, p, "the parameters")])
        for setter, values, what in inputs:
            code = setter(h, _ptr(values))
            if code == ERR_NONFINITE:
                return self._bad_input(warm_start, f"{what} contains NaN or inf")
            self._check(code)
        if warm_start is None:  # never reused: prepare() always sets a warm start
            self._check(lib.reset_warm_start(h))
        elif not reuse:
            xs, us, duals = self._guess_arrays(warm_start)
            code = lib.set_warm_start(h, _ptr(xs), _ptr(us), _ptr(duals))
            if code == ERR_NONFINITE:
                return self._bad_input(warm_start, "warm start contains NaN or inf")
            self._check(code)
        status = self._check(lib.solve(h, max_iter, budget))
        return self._result(_STATUS[status])

    def _result(self, status: Status) -> Result:
        o, lib, h = self.ocp, self.lib, self._handle
        xs, us, duals = np.empty((o.N + 1, o.nx)), np.empty((o.N, o.nu)), np.empty(self.n_duals)
        for getter, array in ((lib.get_xs, xs), (lib.get_us, us), (lib.get_duals, duals)):
            self._check(getter(h, _ptr(array)))
        stats = _Stats()
        self._check(lib.get_stats(h, ctypes.byref(stats)))
        timings = {"derivatives": stats.t_derivatives, "qp": stats.t_qp, "line_search": stats.t_line_search, "total": stats.t_total,
                   "prepare": stats.t_prepare}  # fmt: skip
        return Result(
            xs=xs, us=us, status=status, iterations=stats.iterations, qp_iterations=stats.qp_iterations, kkt=stats.kkt,
            cost=stats.cost, max_violation=stats.max_violation, elastic=bool(stats.elastic), max_slack=stats.max_slack,
            timings=timings, duals=duals, message=self._failure_message(status, stats),
            eval_failures=stats.eval_failures, distance_retries=stats.distance_retries,
        )  # fmt: skip

    def _failure_message(self, status: Status, stats: _Stats) -> str:
        """For EVAL_FAILED: the node and coal pair (by name) of the evaluation that could not recover."""
        if status is not Status.EVAL_FAILED:
            return ""
        coal_pairs = self.ocp.coal_pairs
        pair = coal_pairs[stats.failed_pair].name if 0 <= stats.failed_pair < len(coal_pairs) else None
        where = f"node {stats.failed_node}" if stats.failed_node >= 0 else "an unknown node"
        cause = f"coal found no distance for pair {pair!r} at any tolerance" if pair else "a node function failed"
        return f"{cause} at {where}"

    def prepare(self, params: Params, warm_start: WarmStart) -> None:
        """Real-time-iteration preparation: evaluate nodes 1..N at (params, warm_start) before the
        next measured state is known. A following solve() with the same parameters and warm start
        (xs[0] aside, the measured state replaces it) then evaluates only node 0 before its first
        QP; anything else is solved as usual. Result.timings["prepare"] reports the time."""
        o, lib, h = self.ocp, self.lib, self._handle
        self._prepared = None
        if problem := self._warm_start_shape_problem(warm_start):
            raise ValueError(problem)
        p = self._param_matrix(params)
        xs, us, duals = self._guess_arrays(warm_start)
        for code in (lib.set_params_horizon(h, _ptr(p)), lib.set_warm_start(h, _ptr(xs), _ptr(us), _ptr(duals))):
            if code == ERR_NONFINITE:
                raise ValueError("prepare: parameters or warm start contain NaN or inf")
            self._check(code)
        code = lib.prepare(h)
        if code == ERR_EVAL:  # nothing prepared: the next solve evaluates every node and reports a failure as its status
            return
        self._check(code)
        self._prepared = (p, WarmStart(xs.copy(), us.copy(), None if duals is None else duals.copy()))

    def _param_matrix(self, params: Params) -> np.ndarray:
        """(N+1, np) node-major, as set_params_horizon reads it."""
        o = self.ocp
        return _doubles(params.matrix(o.layout, o.N), (o.N + 1, o.layout.size))

    def node_params(self) -> np.ndarray:
        """(N+1, np): the parameters the solver holds, node by node (read back from C)."""
        o = self.ocp
        out = np.empty((o.N + 1, o.layout.size))
        for t in range(o.N + 1):
            self._check(self.lib.get_node_params(self._handle, t, _ptr(out[t])))
        return out

    def feedback_gain(self) -> np.ndarray:
        """(nu, nx) K of the last solve: u0 + K (x - x0) is its first-order policy around x0."""
        K = np.empty((self.ocp.nu, self.ocp.nx))
        self._check(self.lib.get_feedback_gain(self._handle, _ptr(K)))
        return K

    def constraints(self) -> np.ndarray:
        """(N, ng): d - eps at nodes 1..N of the last solve's final iterate."""
        g = np.empty((self.ocp.N, self.ocp.ng))
        self._check(self.lib.get_constraints(self._handle, _ptr(g)))
        return g


_built: dict[tuple, tuple[Path, str]] = {}  # per process: (library, name) of each OCP form already built


def native_solver(
    ocp: OCP,
    tolerance: float = 1e-6,
    max_iter: int = 100,
    time_budget: float = math.inf,
    cache_dir: Path | None = None,
    progress: Callable[[str], None] | None = print_progress,
    hessian: str = GAUSS_NEWTON,
) -> NativeSolver:
    """The generated C solver of `ocp`, generated and compiled on first use (cached by content)."""
    key = (ocp.scenario.source, ocp.K, ocp.options, None if cache_dir is None else str(cache_dir))
    if key not in _built:
        from codegen.build import build  # the generator is only needed to build

        built = build(ocp, cache_dir=cache_dir, progress=progress)
        _built[key] = (built.library, built.name)
    library, name = _built[key]
    return NativeSolver(NativeLibrary(library, name), ocp, max_iter, time_budget, tolerance, hessian)
