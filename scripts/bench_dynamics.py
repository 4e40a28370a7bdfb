"""Generated ABA and ABA+Jacobians timed from C, next to pinocchio's aba / computeABADerivatives.

The generated functions are called from a small C harness (one clock_gettime pair per call, its
own cost measured and reported), because a Python call costs ~40 us and would hide a ~1 us
function. Pinocchio is timed from a Python loop in the same run: those numbers include the
binding overhead, reported separately (a trivial pinocchio call) rather than subtracted.

    .venv/bin/python scripts/bench_dynamics.py [--samples 10000] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from csqp import robot as robot_module
from csqp import scenario as scenario_module
from csqp.cbuild import find_compiler, generate_c
from csqp.symbolic import SymbolicRobot

HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "bench.h"

static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec * 1e9 + t.tv_nsec; }

/* argv: samples; stdin: samples x 21 doubles (q, v, tau); stdout: per-call ns, one line per function */
#define BENCH(F) do { \
    casadi_int sz_arg, sz_res, sz_iw, sz_w; F##_work(&sz_arg, &sz_res, &sz_iw, &sz_w); \
    const double **arg = malloc(sz_arg * sizeof *arg); double **res = malloc(sz_res * sizeof *res); \
    casadi_int *iw = malloc((sz_iw + 1) * sizeof *iw); double *w = malloc((sz_w + 1) * sizeof *w); \
    double out[4 * 49]; \
    for (int o = 0; o < sz_res; ++o) res[o] = out + 49 * (o < 4 ? o : 3); \
    printf(#F); \
    for (int k = 0; k < n; ++k) { \
        arg[0] = x + 21 * k; arg[1] = x + 21 * k + 7; arg[2] = x + 21 * k + 14; \
        double t0 = now(); F(arg, res, iw, w, 0); double t1 = now(); \
        sink += out[0]; printf(" %.1f", t1 - t0); } \
    printf("\n"); free(arg); free(res); free(iw); free(w); } while (0)

int main(int argc, char **argv) {
    int n = atoi(argv[1]);
    double *x = malloc(21 * n * sizeof *x), sink = 0;
    for (int i = 0; i < 21 * n; ++i) if (scanf("%lf", x + i) != 1) return 1;
    printf("clock");
    for (int k = 0; k < n; ++k) { double t0 = now(); double t1 = now(); printf(" %.1f", t1 - t0); }
    printf("\n");
    BENCH(aba); BENCH(aba_derivatives); BENCH(aba_jacobian_ad);
    fprintf(stderr, "%g\n", sink);
    return 0;
}
"""


def stats(ns: np.ndarray) -> dict[str, float]:
    """min / median / p99 in microseconds."""
    return {"min_us": float(ns.min() / 1e3), "median_us": float(np.median(ns) / 1e3), "p99_us": float(np.percentile(ns, 99) / 1e3)}


def time_python(call, samples) -> np.ndarray:
    out = np.empty(len(samples))
    clock = time.perf_counter_ns
    for k, args in enumerate(samples):
        t0 = clock()
        call(*args)
        out[k] = clock() - t0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10000)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--optimization", default="-O2", help="compiler flags, e.g. '-O3 -march=native'")
    args = parser.parse_args()

    scenario = scenario_module.load(scenario_module.BENCHMARK_SCENARIO)
    robot = robot_module.load_robot(scenario)
    sym = SymbolicRobot(robot)
    q, v, tau = sym.q, sym.v, sym.tau
    a = sym.aba_expr(q, v, tau)
    ad_form = ca.Function("aba_jacobian_ad", [q, v, tau], [a, ca.jacobian(a, q), ca.jacobian(a, v), ca.jacobian(a, tau)])
    functions = [sym.aba, sym.aba_derivatives, ad_form]
    nodes = {f.name(): int(f.n_nodes()) for f in functions}

    rng = np.random.default_rng(0)
    n = args.samples
    lower, upper = robot.position_lower, robot.position_upper
    Q = lower + (upper - lower) * rng.random((n, 7))
    V = rng.normal(scale=2.0, size=(n, 7))
    T = rng.normal(scale=20.0, size=(n, 7))

    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        tic = time.perf_counter()
        source = generate_c(functions, "bench", directory)
        codegen_s = time.perf_counter() - tic
        (directory / "main.c").write_text(HARNESS)
        flags = args.optimization.split()
        tic = time.perf_counter()
        subprocess.run([find_compiler(), *flags, str(source), str(directory / "main.c"), "-I", str(directory), "-o", str(directory / "bench"), "-lm"], check=True)
        compile_s = time.perf_counter() - tic
        stdin = "\n".join(" ".join(f"{value:.17g}" for value in row) for row in np.hstack([Q, V, T]))
        output = subprocess.run([str(directory / "bench"), str(n)], input=stdin, capture_output=True, text=True, check=True).stdout
    c_times = {line.split()[0]: np.array(line.split()[1:], dtype=float) for line in output.splitlines()}

    model, data = robot.model, robot.model.createData()
    samples = list(zip(Q, V, T))
    pin_aba = time_python(lambda *x: pin.aba(model, data, *x), samples)
    pin_derivatives = time_python(lambda *x: pin.computeABADerivatives(model, data, *x), samples)
    overhead = time_python(lambda q, v, t: pin.integrate(model, q, v), samples)  # a binding call doing ~no work

    rows = {
        "generated aba (C)": stats(c_times["aba"]),
        "generated aba + Jacobians, M^-1 form (C)": stats(c_times["aba_derivatives"]),
        "generated aba + Jacobians, jacobian(aba) (C)": stats(c_times["aba_jacobian_ad"]),
        "C clock_gettime pair (included above)": stats(c_times["clock"]),
        "pinocchio aba (Python loop)": stats(pin_aba),
        "pinocchio computeABADerivatives (Python loop)": stats(pin_derivatives),
        "Python loop + binding overhead (pin.integrate)": stats(overhead),
    }
    print(f"{n} samples, compiler flags {args.optimization}; codegen {codegen_s:.2f} s, compile {compile_s:.2f} s")
    print(f"SX nodes: aba {nodes['aba']}, M^-1 form {nodes['aba_derivatives']}, jacobian(aba) {nodes['aba_jacobian_ad']}")
    print(f"| {'what':48s} | min us | median us | p99 us |\n|{'-' * 50}|--------|-----------|--------|")
    for name, s in rows.items():
        print(f"| {name:48s} | {s['min_us']:6.2f} | {s['median_us']:9.2f} | {s['p99_us']:6.2f} |")
    if args.json:
        report = {"samples": n, "flags": args.optimization, "codegen_s": codegen_s, "compile_s": compile_s, "sx_nodes": nodes, "timings": rows}
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
