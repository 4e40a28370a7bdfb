"""Repeatable instruction counts of the generated C solver in the bench's closed loop.

`record`: runs one `csqp bench` method's closed loop (static variant, K = 5 and the bench's scenario
by default: `record METHOD OUT [VARIANT] [K] [SCENARIO]`) and saves every C call of the solver
(x0, parameters, warm start, max_iter) with the library's path, in an .npz.
`replay`: loads only numpy + ctypes, replays the calls in order on a fresh solver; run it under
`valgrind --tool=callgrind --toggle-collect='*csqp_sqp_solve'` to count the solve's instructions
(the closed loop's Python and the simulator are outside the count; a replay of a recording made
with another build is not the same sequence of problems, so record each build's own).

    python scripts/callgrind_solver.py record csqp-native-converge /tmp/rec.npz
    valgrind --tool=callgrind --callgrind-out-file=/tmp/cg.out --collect-atstart=no \
        --toggle-collect='*csqp_sqp_solve' python scripts/callgrind_solver.py replay /tmp/rec.npz

valgrind 3.19 (Debian 12's) has no AVX-512: on a host that has it, the -march=native library stops with
"Illegal instruction". Rebuild the recorded library's directory without it (`make
CFLAGS="-O2 -ffp-contract=fast -march=x86-64-v3 -mprefer-vector-width=256" LIB`) and pass that
library: `replay REC [LIMIT] [LIBRARY]` (LIMIT 0: every solve; the replay reports a build whose
iterations differ).
"""

from __future__ import annotations

import ctypes
import sys

import numpy as np


def record(method_name: str, out: str, variant: str = "static", K: int | str = 5, scenario_name: str | None = None) -> None:
    from csqp import bench
    from csqp.harness import run_closed_loop
    from csqp.mpc import MpcController
    from csqp.native import NativeSolver
    from csqp.ocp import OCP, OcpOptions
    from csqp.robot import load_robot
    from csqp.scenario import BENCHMARK_SCENARIO, load

    method = bench.METHODS[method_name]
    scenario = load(scenario_name or BENCHMARK_SCENARIO)
    K = int(K)
    robot = load_robot(scenario)
    ocp = OCP(scenario, robot, OcpOptions(K=K, safety=method.safety))
    solver = method.make(ocp, scenario, robot, K)
    assert isinstance(solver, NativeSolver)
    calls = []
    original = NativeSolver.solve

    def solve(self, x0, params, warm_start=None, max_iter=None, time_budget=None):
        xs, us, duals = self._guess_arrays(warm_start) if warm_start is not None else (None, None, None)
        calls.append((np.array(x0, float), self._param_matrix(params).copy(), xs, us, duals,
                      self.max_iter if max_iter is None else int(max_iter)))  # fmt: skip
        result = original(self, x0, params, warm_start, max_iter, time_budget)
        calls[-1] = calls[-1] + (result.iterations, result.qp_iterations)
        return result

    NativeSolver.solve = solve
    controller = MpcController(ocp, solver, scenario.solver.profiles[method.profile], None, scenario.ocp.eps)
    run_closed_loop(scenario, robot, controller, variant)
    NativeSolver.solve = original
    from csqp.native import _Options

    options = _Options()
    solver.lib.get_options(solver._handle, ctypes.byref(options))
    arrays = {"library": str(solver.lib.path), "name": solver.lib.name, "count": len(calls),
              "options": np.array([getattr(options, name) for name, _ in options._fields_])}  # fmt: skip
    for i, (x0, p, xs, us, duals, max_iter, iters, qp_iters) in enumerate(calls):
        arrays[f"x0_{i}"], arrays[f"p_{i}"], arrays[f"it_{i}"] = x0, p, np.array([max_iter, iters, qp_iters])
        if xs is not None:
            arrays[f"xs_{i}"], arrays[f"us_{i}"] = xs, us
            if duals is not None:
                arrays[f"duals_{i}"] = duals
    np.savez(out, **arrays)
    sqp = np.array([c[6] for c in calls])
    qp = np.array([c[7] for c in calls])
    print(f"{method_name}: {len(calls)} solves, {sqp.sum()} SQP iterations, {qp.sum()} QP iterations -> {out}")


def _options_type():
    """csqp.native._Options, spelled out so that the replay needs no csqp import."""

    class Options(ctypes.Structure):
        _fields_ = [(n, ctypes.c_double) for n in ("tolerance", "elastic_weight", "filter_margin", "min_step")]

    return Options


def replay(path: str, limit: int | None = None, library: str | None = None) -> None:
    """Replays the recorded solves (the first `limit` only, if given: the difference of two counts
    leaves out the cold first solve), with the recorded library or another build of it."""
    data = np.load(path)
    lib = ctypes.CDLL(str(library or data["library"]))
    name = str(data["name"])
    f = {short: getattr(lib, f"{name}_{short}") for short in ("create", "set_x0", "set_params_horizon", "set_warm_start",
                                                             "reset_warm_start", "solve", "get_stats")}  # fmt: skip
    f["create"].restype = ctypes.c_void_p
    h = ctypes.c_void_p(f["create"]())
    options = _options_type()(*data["options"])
    getattr(lib, f"{name}_set_options")(h, ctypes.byref(options))
    f["solve"].argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double]
    ptr = lambda a: None if a is None else a.ctypes.data_as(ctypes.c_void_p)  # noqa: E731
    mismatches = 0
    stats = (ctypes.c_double * 16)()
    count = int(data["count"]) if limit is None or int(limit) <= 0 else int(limit)
    for i in range(count):
        x0, p, it = data[f"x0_{i}"], np.ascontiguousarray(data[f"p_{i}"]), data[f"it_{i}"]
        f["set_x0"](h, ptr(x0))
        f["set_params_horizon"](h, ptr(p))
        if f"xs_{i}" in data:
            duals = data[f"duals_{i}"] if f"duals_{i}" in data else None
            f["set_warm_start"](h, ptr(np.ascontiguousarray(data[f"xs_{i}"])), ptr(np.ascontiguousarray(data[f"us_{i}"])), ptr(duals))
        else:
            f["reset_warm_start"](h)
        f["solve"](h, int(it[0]), float("inf"))
        f["get_stats"](h, stats)
        iterations = ctypes.cast(stats, ctypes.POINTER(ctypes.c_int))
        mismatches += (iterations[0], iterations[1]) != (int(it[1]), int(it[2]))
    print(f"replayed {count} solves, {mismatches} with other iteration counts than recorded")


if __name__ == "__main__":
    if sys.argv[1] == "record":
        record(sys.argv[2], sys.argv[3], *sys.argv[4:])
    else:
        replay(sys.argv[2], *sys.argv[3:])
