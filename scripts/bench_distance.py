#!/usr/bin/env python
"""Time per node of the K signed distances d(q, p) and their K x 7 Jacobian dd/dq, per back-end.

Back-ends (scenario pairs, K = 5, 12, 48 by default):
  closed_form   SX closed form composed with the SX kinematics, generated C (no dependency)
  coal_external SX kinematics (MX graph) calling the coal casadi.external per pair, generated C
                linked against libcsqp_coal_distance.so
  ocs2_frozen   OCS2-style: one coal query per pair (the external, value only, generated C) to find
                the witness points, then a generated SX function with the witness points frozen in
                the two shapes' frames: d = s |w_B(q) - w_A(q)|, same value and gradient at the query
  coal_callback the Python casadi.Callback path (CasADi VM), for reference only

The C back-ends are timed from a generated C harness: per round and per back-end, one batch of n
random joint configurations (total / n) and n individually timed calls (clock_gettime); rounds
interleave the back-ends so they share the machine's noise. The callback path is timed with a
CasADi `map` over fewer nodes (its per-node time is the batch total / n).

Usage: .venv/bin/python scripts/bench_distance.py [--K 5 12 48] [--n 2000] [--rounds 15] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from codegen.coal_external import FUNCTION_NAME, build_coal_external  # noqa: E402
from csqp.cbuild import find_compiler, generate_c  # noqa: E402
from csqp.geometry.closed_form import closed_form_distance  # noqa: E402
from csqp.geometry.coal_callback import distance_request  # noqa: E402
from csqp.geometry.pairs import POSE_SIZE, capsule_pose_expr, collision_pairs, obstacle_pose_expr, pair_distances  # noqa: E402
from csqp.motion import pose_vector  # noqa: E402
from csqp.robot import load_robot  # noqa: E402
from csqp.scenario import BENCHMARK_SCENARIO, load  # noqa: E402
from csqp.shapes import rpy_to_matrix  # noqa: E402
from csqp.symbolic import SymbolicRobot  # noqa: E402

C_BACKENDS = ("closed_form", "coal_external", "ocs2_frozen")


def capsule_pose_function(symbolic: SymbolicRobot) -> ca.Function:
    q = ca.SX.sym("q", symbolic.nq)
    outs = []
    for c in range(len(symbolic.robot.capsules)):
        position, rotation = capsule_pose_expr(symbolic, q, c)
        outs.append(ca.vertcat(position, ca.vec(rotation)))
    return ca.Function("capsule_poses", [q], outs)


def build_backends(symbolic, pairs, n_obstacles, external, poses_fn, K):
    """CasADi Functions for one K: closed form, coal external, OCS2 query + frozen function."""
    nq, npar = symbolic.nq, POSE_SIZE * n_obstacles
    # (a) closed form, SX throughout
    q, p = ca.SX.sym("q", nq), ca.SX.sym("p", npar)
    d = ca.vertcat(*[
        closed_form_distance(pr.shape_a, *capsule_pose_expr(symbolic, q, pr.capsule), pr.shape_b, *obstacle_pose_expr(p, pr.obstacle))
        for pr in pairs
    ])  # fmt: skip
    closed = ca.Function(f"cf_k{K}", [q, p], [d, ca.densify(ca.jacobian(d, q))], ["q", "p"], ["d", "J"])

    # (b) coal external inside generated code: SX kinematics called from an MX graph
    qm, pm = ca.MX.sym("q", nq), ca.MX.sym("p", npar)
    poses = poses_fn(qm)
    dm = ca.vertcat(*[external(float(pr.index), poses[pr.capsule], pm[POSE_SIZE * pr.obstacle : POSE_SIZE * (pr.obstacle + 1)]) for pr in pairs])
    coal_ext = ca.Function(f"ce_k{K}", [qm, pm], [dm, ca.densify(ca.jacobian(dm, qm))], ["q", "p"], ["d", "J"])
    query = ca.Function(f"cq_k{K}", [qm, pm], [dm], ["q", "p"], ["d"])  # OCS2 step 1: coal query only

    # (d) OCS2-style frozen witness points: L = (l_A, l_B) per pair in the shapes' frames, s = sign(d)
    L, s = ca.SX.sym("L", 6 * len(pairs)), ca.SX.sym("s", len(pairs))
    df = []
    for k, pr in enumerate(pairs):
        pa, Ra = capsule_pose_expr(symbolic, q, pr.capsule)
        pb, Rb = obstacle_pose_expr(p, pr.obstacle)
        gap = (pb + ca.mtimes(Rb, L[6 * k + 3 : 6 * k + 6])) - (pa + ca.mtimes(Ra, L[6 * k : 6 * k + 3]))
        df.append(s[k] * ca.norm_2(gap))
    df = ca.vertcat(*df)
    frozen = ca.Function(f"fz_k{K}", [q, p, L, s], [df, ca.densify(ca.jacobian(df, q))], ["q", "p", "L", "s"], ["d", "J"])
    return closed, coal_ext, query, frozen


def frozen_inputs(robot, scenario, pairs, poses_fn, q0, p0):
    """Witness points of coal's query at q0 in the two shapes' frames, and the signs of d."""
    import coal

    poses = [np.asarray(v).ravel() for v in poses_fn(q0)]
    L, s = [], []
    for pr in pairs:
        pa = poses[pr.capsule]
        pb = p0[POSE_SIZE * pr.obstacle : POSE_SIZE * (pr.obstacle + 1)]
        Ra, Rb = pa[3:].reshape(3, 3, order="F"), pb[3:].reshape(3, 3, order="F")
        result = coal.DistanceResult()
        coal.distance(pr.shape_a.to_coal(), coal.Transform3s(Ra, pa[:3]), pr.shape_b.to_coal(), coal.Transform3s(Rb, pb[:3]), distance_request(), result)
        L += [Ra.T @ (result.getNearestPoint1() - pa[:3]), Rb.T @ (result.getNearestPoint2() - pb[:3])]
        s.append(1.0 if result.min_distance >= 0 else -1.0)
    return np.concatenate(L), np.array(s)


HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "bench_fns.h"

typedef int (*eval_t)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);
typedef int (*work_t)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);
typedef struct { eval_t f[2]; work_t w[2]; int n; } Entry;

static double now_ns(void) {
  struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return 1e9 * t.tv_sec + t.tv_nsec;
}

#define NQ 7
#define MAX_ARG 4096
#define MAX_RES 4096
static casadi_int iw[1 << 16];
static casadi_real w[1 << 20];
static double d_buf[64], d_scratch[64], J_buf[64 * NQ];

static int run(const Entry* e, const double* q, const double* p, const double* L, const double* s) {
  /* generated code uses arg/res beyond n_in/n_out as scratch: they must hold sz_arg/sz_res */
  static const casadi_real* arg[MAX_ARG];
  static casadi_real* res[MAX_RES];
  int r = 0;
  if (e->n == 2) { /* OCS2: the coal query first */
    arg[0] = q, arg[1] = p, res[0] = d_scratch;
    r |= e->f[0](arg, res, iw, w, 0);
  }
  arg[0] = q, arg[1] = p, arg[2] = L, arg[3] = s, res[0] = d_buf, res[1] = J_buf;
  r |= e->f[e->n - 1](arg, res, iw, w, 0);
  return r;
}

@ENTRY_TABLE@

int main(int argc, char** argv) {
  /* argv: input file, output file, rounds, check file */
  FILE* in = fopen(argv[1], "rb");
  long long n; int rounds = atoi(argv[3]);
  if (!in || fread(&n, sizeof n, 1, in) != 1) return 2;
  double* Q = malloc(sizeof(double) * NQ * n);
  static double P[NP], L[6 * 48], S[48];
  if (fread(Q, sizeof(double), NQ * n, in) != (size_t)(NQ * n) || fread(P, sizeof(double), NP, in) != NP ||
      fread(L, sizeof(double), 6 * 48, in) != 6 * 48 || fread(S, sizeof(double), 48, in) != 48) return 2;
  fclose(in);
  for (int e = 0; e < N_ENTRIES; ++e)
    for (int k = 0; k < entries[e].n; ++k) {
      casadi_int a, r, i, ww; entries[e].w[k](&a, &r, &i, &ww);
      if (a > MAX_ARG || r > MAX_RES || i > (1 << 16) || ww > (1 << 20)) { fprintf(stderr, "work too large\n"); return 3; }
    }
  /* parity: outputs at the first 8 samples */
  FILE* chk = fopen(argv[4], "wb");
  for (int e = 0; e < N_ENTRIES; ++e)
    for (int j = 0; j < 8; ++j) {
      if (run(&entries[e], Q + NQ * j, P, L, S)) { fprintf(stderr, "entry %d failed\n", e); return 1; }
      fwrite(d_buf, sizeof(double), 64, chk); fwrite(J_buf, sizeof(double), 64 * NQ, chk);
    }
  fclose(chk);
  double* per_call = malloc(sizeof(double) * N_ENTRIES * rounds * n);
  double* batch = malloc(sizeof(double) * N_ENTRIES * rounds);
  int fail = 0;
  for (int e = 0; e < N_ENTRIES; ++e)  /* warm-up */
    for (long long j = 0; j < n; ++j) fail |= run(&entries[e], Q + NQ * j, P, L, S);
  for (int r = 0; r < rounds; ++r)
    for (int e = 0; e < N_ENTRIES; ++e) {
      double t0 = now_ns();
      for (long long j = 0; j < n; ++j) fail |= run(&entries[e], Q + NQ * j, P, L, S);
      batch[e * rounds + r] = (now_ns() - t0) / n;
      double* out = per_call + ((long long)e * rounds + r) * n;
      for (long long j = 0; j < n; ++j) {
        double t1 = now_ns();
        fail |= run(&entries[e], Q + NQ * j, P, L, S);
        out[j] = now_ns() - t1;
      }
    }
  FILE* o = fopen(argv[2], "wb");
  fwrite(batch, sizeof(double), N_ENTRIES * rounds, o);
  fwrite(per_call, sizeof(double), N_ENTRIES * rounds * n, o);
  fclose(o);
  return fail ? 1 : 0;
}
"""


def stats_us(values_ns) -> dict:
    v = np.asarray(values_ns, dtype=float) / 1e3
    return {"min": float(v.min()), "median": float(np.median(v)), "p99": float(np.percentile(v, 99)), "mean": float(v.mean())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--K", type=int, nargs="+", default=[5, 12, 48])
    parser.add_argument("--n", type=int, default=2000, help="random configurations per batch")
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--n-callback", type=int, default=200)
    parser.add_argument("--rounds-callback", type=int, default=7)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "distance.json")
    parser.add_argument("--work-dir", type=Path, default=None, help="keep the generated C and binaries here")
    args = parser.parse_args()

    scenario = load(BENCHMARK_SCENARIO)
    robot = load_robot(scenario)
    symbolic = SymbolicRobot(robot)
    n_obstacles = len(scenario.obstacles)
    all_pairs = collision_pairs(robot, scenario, max(args.K), "auto")
    p0 = np.concatenate([pose_vector(o.center, rpy_to_matrix(o.rpy)) for o in scenario.obstacles])
    rng = np.random.default_rng(args.seed)
    lo, hi = robot.position_lower, robot.position_upper
    Q = rng.uniform(lo, hi, size=(args.n, robot.nq))

    work = args.work_dir or Path(tempfile.mkdtemp(prefix="bench_distance_"))
    work.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    library = build_coal_external([(pr.shape_a, pr.shape_b) for pr in all_pairs], work / "coal_external")
    external = ca.external(FUNCTION_NAME, str(library))
    print(f"coal external built in {time.perf_counter() - t:.1f} s: {library}", file=sys.stderr)
    poses_fn = capsule_pose_function(symbolic)

    functions, entries, labels, reference = [], [], [], {}
    L0, s0 = frozen_inputs(robot, scenario, all_pairs, poses_fn, Q[0], p0)
    for K in args.K:
        pairs = all_pairs[:K]
        closed, coal_ext, query, frozen = build_backends(symbolic, pairs, n_obstacles, external, poses_fn, K)
        functions += [closed, coal_ext, query, frozen]
        entries += [[closed.name()], [coal_ext.name()], [query.name(), frozen.name()]]
        labels += [(K, b) for b in C_BACKENDS]
        reference[K] = (closed, coal_ext, frozen, pairs)

    t = time.perf_counter()
    source = generate_c(functions, "bench_fns", work)
    table = ",\n".join(
        "  {{" + ", ".join(names) + "}, {" + ", ".join(f"{n}_work" for n in names) + f"}}, {len(names)}}}" for names in entries
    )
    harness = HARNESS.replace("@ENTRY_TABLE@", f"#define NP {POSE_SIZE * n_obstacles}\n#define N_ENTRIES {len(entries)}\nstatic const Entry entries[] = {{\n{table}\n}};")
    (work / "harness.c").write_text(harness)
    binary = work / "harness"
    command = [find_compiler(), "-O2", str(work / "harness.c"), str(source), f"-I{work}", "-o", str(binary),
               f"-L{library.parent}", f"-l{FUNCTION_NAME}", f"-Wl,-rpath,{library.parent}", "-lm"]  # fmt: skip
    subprocess.run(command, check=True)
    kb = source.stat().st_size / 1024
    print(f"generated + compiled bench_fns.c ({kb:.0f} kB) and harness in {time.perf_counter() - t:.1f} s", file=sys.stderr)

    with open(work / "input.bin", "wb") as f:
        np.array([args.n], dtype=np.int64).tofile(f)
        Q.astype(np.float64).tofile(f)
        p0.tofile(f)
        np.concatenate([L0, np.zeros(6 * 48 - L0.size)]).tofile(f)
        np.concatenate([s0, np.ones(48 - s0.size)]).tofile(f)
    t = time.perf_counter()
    subprocess.run([str(binary), str(work / "input.bin"), str(work / "times.bin"), str(args.rounds), str(work / "check.bin")], check=True)
    print(f"C harness ran in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    E, R, n = len(entries), args.rounds, args.n
    raw = np.fromfile(work / "times.bin")
    batch, per_call = raw[: E * R].reshape(E, R), raw[E * R :].reshape(E, R, n)
    check = np.fromfile(work / "check.bin").reshape(E, 8, 64 + 64 * 7)

    # Parity of the C outputs with the CasADi VM (closed form SX, external via the MX graph)
    parity = {}
    for e, (K, backend) in enumerate(labels):
        closed, coal_ext, frozen, pairs = reference[K]
        errs = []
        for j in range(8):
            d_c = check[e, j, :K]
            J_c = check[e, j, 64 : 64 + 7 * K].reshape(7, K).T  # CasADi writes column-major
            if backend == "ocs2_frozen":
                if j:  # frozen points are only valid at the query configuration Q[0]
                    continue
                d_r, J_r = closed(Q[0], p0)  # same value and gradient as the exact distance there
            else:
                d_r, J_r = closed(Q[j], p0)  # cross-back-end: coal vs closed form
            errs.append(max(np.abs(d_c - np.asarray(d_r).ravel()).max(), np.abs(J_c - np.asarray(J_r)).max()))
        parity[f"{backend}_K{K}"] = float(max(errs))

    # (c) the Python callback path, CasADi VM, batched with map
    callback_times = {}
    for K in args.K:
        fn = pair_distances(robot, scenario, K, "coal")
        q, p = ca.MX.sym("q", robot.nq), ca.MX.sym("p", POSE_SIZE * n_obstacles)
        d = fn(q, p)
        F = ca.Function(f"cb_k{K}", [q, p], [d, ca.densify(ca.jacobian(d, q))])
        F.callbacks = fn.callbacks
        mapped = F.map(args.n_callback)
        Qm, Pm = ca.DM(Q[: args.n_callback].T), ca.DM(np.tile(p0[:, None], (1, args.n_callback)))
        d_cb, J_cb = F(Q[0], p0)
        d_r, J_r = reference[K][0](Q[0], p0)
        parity[f"coal_callback_K{K}"] = float(max(np.abs(np.asarray(d_cb - d_r)).max(), np.abs(np.asarray(J_cb - J_r)).max()))
        mapped(Qm, Pm)  # warm-up
        samples = []
        for _ in range(args.rounds_callback):
            t0 = time.perf_counter_ns()
            mapped(Qm, Pm)
            samples.append((time.perf_counter_ns() - t0) / args.n_callback)
        callback_times[K] = samples

    results = []
    for e, (K, backend) in enumerate(labels):
        results.append({"K": K, "backend": backend, "per_call_us": stats_us(per_call[e]), "batch_per_node_us": stats_us(batch[e]),
                        "parity_max_abs_err": parity[f"{backend}_K{K}"]})  # fmt: skip
    for K in args.K:
        results.append({"K": K, "backend": "coal_callback", "per_call_us": None, "batch_per_node_us": stats_us(callback_times[K]),
                        "parity_max_abs_err": parity[f"coal_callback_K{K}"]})  # fmt: skip
    results.sort(key=lambda r: (r["K"], ("closed_form", "coal_external", "ocs2_frozen", "coal_callback").index(r["backend"])))

    print(f"\nper node: d (K) + dd/dq (K x 7); {n} random q x {R} rounds (C), callback {args.n_callback} x {args.rounds_callback} (map)")
    header = f"{'K':>3} {'backend':<14} {'call min':>9} {'median':>9} {'p99':>9} | {'batch min':>9} {'median':>9} {'p99':>9}  {'parity':>8}"
    print(header + "\n" + "-" * len(header))
    for r in results:
        c = r["per_call_us"]
        call = f"{c['min']:9.2f} {c['median']:9.2f} {c['p99']:9.2f}" if c else f"{'-':>9} {'-':>9} {'-':>9}"
        b = r["batch_per_node_us"]
        print(f"{r['K']:>3} {r['backend']:<14} {call} | {b['min']:9.2f} {b['median']:9.2f} {b['p99']:9.2f}  {r['parity_max_abs_err']:8.1e}")
    print("times in microseconds; parity = max |C or callback - closed form VM| over d and dd/dq")

    pair_kinds = sorted({f"{type(pr.shape_a).__name__}-{type(pr.shape_b).__name__}" for pr in all_pairs})
    report = {
        "description": "time per node of the K signed distances and their K x 7 Jacobian w.r.t. q",
        "scenario": scenario_name(scenario),
        "pair_kinds": pair_kinds,
        "units": "microseconds",
        "method": {
            "C back-ends": f"generated C harness, -O2, {n} uniform random q in joint limits, {R} interleaved rounds; "
            "per_call_us = statistics over all individually timed calls (clock_gettime, ~20-30 ns overhead included), "
            "batch_per_node_us = statistics over rounds of (batch time / n)",
            "coal_callback": f"CasADi VM, F.map({args.n_callback}) of the Python Callback Function, {args.rounds_callback} rounds; "
            "statistics over rounds of (batch time / n)",
            "ocs2_frozen": "coal query per pair (value-only external through the generated kinematics) followed by the generated "
            "frozen-witness-point function; the transfer of witness points into link frames (a few flops per pair) is not timed",
        },
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(), "note": "2 cores shared with other work"},
        "results": results,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


def scenario_name(scenario) -> str:
    return getattr(scenario, "name", "panda_sphere")


if __name__ == "__main__":
    sys.exit(main())
