"""`csqp bench`: every solver through the same closed loop, side by side, in one invocation.

Each method is a csqp `Solver` inside the same `MpcController` and `harness.run_closed_loop` (same 1 kHz
simulator, goal schedule, warm-start shift and fallbacks), so only the solver differs. Runs are
interleaved (pass -> variant -> K -> method) so that machine noise hits every method alike, and
the per-step minimum over passes is reported next to the first pass: the closed loops are
deterministic, so step k is the same problem in every pass and its minimum is its least-disturbed
timing. Only the solve call is timed: the library call, as each solver measures it around its
own solve (crocoddyl/mim-solvers: `timings["solve"]`, the Python call of `solver.solve`; csqp:
`timings["total"]`, measured inside the C / Python SQP), not the Python parameter and warm-start
copies around it. The wall time of the whole `Solver.solve` call is recorded too ("call").
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from importlib import metadata
from pathlib import Path

import numpy as np

from csqp import report
from csqp.baselines import AnchorCheckError, missing_anchor_packages
from csqp.constraints import DEFAULT_SAFETY
from csqp.harness import run_closed_loop
from csqp.mpc import MpcController
from csqp.ocp import OCP, OcpOptions, Params
from csqp.robot import Robot, load_robot
from csqp.scenario import BENCHMARK_SCENARIO, Scenario, load
from csqp.solver import GAUSS_NEWTON, QUASI_NEWTON, Result, Solver, WarmStart

REFERENCE = "mim-csqp"  # the ratio column divides by this method's time
BREAKDOWN = ("derivatives", "qp", "line_search")  # parts of a solve that csqp and acados both time


@dataclass(frozen=True)
class Method:
    name: str
    profile: str  # scenario profile giving the SQP iterations per MPC step
    make: Callable[[OCP, Scenario, Robot, int], Solver]
    needs: str  # "", "native", "anchors" or "acados"
    reference_duration: bool = False  # slow Python reference: runs --python-duration only
    safety: str = DEFAULT_SAFETY  # collision rows of csqp's OCP (the crocoddyl baselines have node rows)


def _python(ocp: OCP, scenario: Scenario, robot: Robot, K: int) -> Solver:
    from csqp.closed_loop import make_solver  # the same entry point as `csqp simulate --solver python`

    return make_solver(ocp, "python", scenario.solver.sqp_termination_tolerance)


def _native(ocp: OCP, scenario: Scenario, robot: Robot, K: int, hessian: str = GAUSS_NEWTON) -> Solver:
    from csqp.closed_loop import make_solver  # the generated C through the project's one entry point

    return make_solver(ocp, "native", scenario.solver.sqp_termination_tolerance, hessian)


_native_quasi_newton = partial(_native, hessian=QUASI_NEWTON)


def _crocoddyl(penalty: float | None) -> Callable[[OCP, Scenario, Robot, int], Solver]:
    def make(ocp: OCP, scenario: Scenario, robot: Robot, K: int) -> Solver:
        from csqp.baselines.crocoddyl_ocp import CrocoddylSolver

        return CrocoddylSolver(scenario, robot, K, penalty_weight=penalty)

    return make


@dataclass(frozen=True)
class _Acados:
    """Makes acados on csqp's OCP. tuned: -O2 -march=native, HPIPM's SPEED mode and the condensing
    horizon `cond_N` (the run's sweep sets it); untuned: acados' defaults (-O2, BALANCE, no
    condensing). The solver is checked against csqp's before it is timed."""

    nlp_solver: str
    tuned: bool
    cond_N: int | None = None

    def __call__(self, ocp: OCP, scenario: Scenario, robot: Robot, K: int) -> Solver:
        from csqp.baselines.acados_ocp import UNTUNED, AcadosSettings, AcadosSolver, check_against_csqp

        settings = AcadosSettings(cond_N=self.cond_N, hpipm_mode="SPEED") if self.tuned else UNTUNED
        solver = AcadosSolver(ocp, replace(settings, nlp_solver=self.nlp_solver))
        solver.check = check_against_csqp(solver, _native(ocp, scenario, robot, K), ocp.params(scenario.goals[0].name))
        return solver


def _swept_condensing(method: "Method") -> bool:
    """A tuned acados method: its condensing horizon comes from the run's sweep."""
    return isinstance(method.make, _Acados) and method.make.tuned


def _with_condensing(method: "Method", cond_N: int) -> "Method":
    return replace(method, make=replace(method.make, cond_N=cond_N))


METHODS = {
    m.name: m
    for m in (
        Method("csqp-python", "converge", _python, "", reference_duration=True),
        Method("csqp-native-converge", "converge", _native, "native"),
        Method("csqp-native-rti", "rti", _native, "native"),
        Method("csqp-native-qn-converge", "converge", _native_quasi_newton, "native"),
        Method("csqp-native-nodes-qn-converge", "converge", _native_quasi_newton, "native", safety="nodes"),
        Method("csqp-native-nodes-converge", "converge", _native, "native", safety="nodes"),
        Method("csqp-native-nodes-rti", "rti", _native, "native", safety="nodes"),
        Method("mim-csqp", "converge", _crocoddyl(None), "anchors", safety="nodes"),
        Method("mim-csqp-rti", "rti", _crocoddyl(None), "anchors", safety="nodes"),
        Method("fddp-w10", "converge", _crocoddyl(10.0), "anchors", safety="nodes"),
        Method("fddp-w100", "converge", _crocoddyl(100.0), "anchors", safety="nodes"),
        Method("acados-converge", "converge", _Acados("SQP", True), "acados"),
        Method("acados-rti", "rti", _Acados("SQP_RTI", True), "acados"),
        Method("acados-nodes-converge", "converge", _Acados("SQP", True), "acados", safety="nodes"),
        Method("acados-nodes-rti", "rti", _Acados("SQP_RTI", True), "acados", safety="nodes"),
        Method("acados-nodes-converge-untuned", "converge", _Acados("SQP", False), "acados", safety="nodes"),
        Method("acados-nodes-rti-untuned", "rti", _Acados("SQP_RTI", False), "acados", safety="nodes"),
    )
}


@dataclass(frozen=True)
class BenchConfig:
    scenario: str = BENCHMARK_SCENARIO
    variants: tuple[str, ...] = ("static",)
    pairs: tuple[int, ...] = (1, 5, 12, 20, 40)
    methods: tuple[str, ...] = tuple(METHODS)
    duration: float | None = None  # simulated seconds; None: the scenario's
    python_duration: float = 1.0  # the Python reference is ~100x slower: fewer steps
    passes: int = 2
    condensing: tuple[int, ...] = (20, 10, 5, 2, 1)  # partial condensing horizons the acados sweep tries
    sweep_duration: float = 3.0  # simulated seconds of each sweep run
    out: Path = Path("out/bench")
    command: str = ""


def unavailable(method: Method) -> str:
    """Why `method` cannot run in this environment ('' when it can)."""
    if method.needs == "anchors":
        missing = missing_anchor_packages()
        if missing:
            return f"missing {', '.join(missing)} (anchors run in .venv-anchor: scripts/setup_anchor_env.sh)"
    if method.needs == "acados":
        from csqp.baselines.acados_ocp import unavailable as acados_unavailable

        return acados_unavailable()
    if method.needs == "native":
        try:
            from csqp.native import native_solver  # noqa: F401  (what closed_loop.make_solver calls)
        except Exception as error:  # not built / not yet written: skip, say why
            return f"csqp.native.native_solver does not import ({type(error).__name__}: {error})"
    return ""


class _Timed:
    """Records the solve time of every call (the first is the initial solve, not an MPC step).

    `times`: the library's own measurement of its solve (see the module docstring), falling back
    to the wall time of the call; `call_times`: the wall time of the whole `Solver.solve` call.
    """

    def __init__(self, solver: Solver):
        self.solver, self.times, self.call_times, self.parts = solver, [], [], []

    def solve(self, x0: np.ndarray, params: Params, warm_start: WarmStart | None = None,
              max_iter: int | None = None, time_budget: float | None = None) -> Result:  # fmt: skip
        tic = time.perf_counter()
        result = self.solver.solve(x0, params, warm_start, max_iter, time_budget)
        call = time.perf_counter() - tic
        self.times.append(result.timings.get("solve", result.timings.get("total", call)))
        self.call_times.append(call)
        self.parts.append({k: result.timings.get(k, math.nan) for k in BREAKDOWN})
        return result


def _stats_ms(seconds: np.ndarray) -> dict[str, float]:
    ms = 1e3 * np.asarray(seconds, dtype=float)
    return {"mean": float(ms.mean()), "p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max())}  # fmt: skip


@dataclass
class _Run:
    """One method at one (variant, K): per-pass step times, first-pass outcome."""

    times: list[np.ndarray] = field(default_factory=list)
    call_times: list[np.ndarray] = field(default_factory=list)
    iterations: list[np.ndarray] = field(default_factory=list)
    summary: dict | None = None
    extra: dict = field(default_factory=dict)


def _run_once(method: Method, ocp: OCP, scenario: Scenario, robot: Robot, variant: str, duration: float) -> tuple:
    timed = _Timed(method.make(ocp, scenario, robot, ocp.K))
    controller = MpcController(ocp, timed, scenario.solver.profiles[method.profile], None, scenario.ocp.eps)
    log = run_closed_loop(scenario, robot, controller, variant, duration)
    pairs = scenario.collision_pairs(ocp.K)
    summary = report.summarize(log, scenario.with_variant(variant), robot, pairs, scenario.ocp.eps)
    summary["fallbacks"] = dict(controller.fallbacks)
    check = getattr(timed.solver, "check", None)
    parts = {k: float(1e3 * np.mean([p[k] for p in timed.parts[1:]])) for k in BREAKDOWN}
    summary["breakdown_mean_ms"] = {k: v for k, v in parts.items() if math.isfinite(v)}
    return np.asarray(timed.times[1:]), np.asarray(timed.call_times[1:]), log, summary, check


def condensing_sweep(config: BenchConfig, scenario: Scenario, robot: Robot, log: Callable[[str], None]) -> dict:
    """The partial condensing horizon of the tuned acados methods: the fastest mean step (acados'
    time_tot) of acados-nodes-converge over a short closed loop of the first variant and K, per
    candidate horizon (clipped to N). Returns the sweep for the output file (its `chosen_cond_N`)."""
    method = METHODS["acados-nodes-converge"]
    variant, K = config.variants[0], config.pairs[0]
    ocp = OCP(scenario, robot, OcpOptions(K=K, safety=method.safety))
    candidates = sorted({min(c, ocp.N) for c in config.condensing}, reverse=True)
    steps: dict[int, list[np.ndarray]] = {c: [] for c in candidates}
    for _ in range(2):  # interleaved passes, per-step minimum: the machine's noise hits every candidate alike
        for cond_N in candidates:
            steps[cond_N].append(_run_once(_with_condensing(method, cond_N), ocp, scenario, robot, variant, config.sweep_duration)[0])
    means = {c: float(1e3 * np.min(np.stack(runs), axis=0).mean()) for c, runs in steps.items()}
    for cond_N, mean in means.items():
        log(f"acados condensing sweep: cond_N {cond_N:2d}  mean {mean:.3f} ms")
    best = min(means, key=means.get)
    return {"method": method.name, "variant": variant, "K": K, "duration_s": config.sweep_duration,
            "mean_ms": {str(c): m for c, m in means.items()}, "chosen_cond_N": best}  # fmt: skip


def _entry(run: _Run) -> dict:
    s = run.summary
    step_min = np.min(np.stack(run.times), axis=0)
    return {
        **run.extra,
        "steps": int(step_min.size),
        "first_pass_ms": _stats_ms(run.times[0]),
        "min_over_passes_ms": _stats_ms(step_min),
        "step_min_s": step_min.tolist(),
        "call_min_over_passes_ms": _stats_ms(np.min(np.stack(run.call_times), axis=0)),
        "deterministic": all(np.array_equal(run.iterations[0], it) for it in run.iterations),
        "breakdown_mean_ms": s["breakdown_mean_ms"],  # first pass: derivatives / QP / line search per step
        "sqp_iterations_mean": s["sqp_iterations_mean"],
        "qp_iterations_mean": s["qp_iterations_mean"],
        "status_counts": s["status_counts"],
        "fallbacks": s["fallbacks"],
        "min_true_distance_m": s["min_distance_all"],
        "min_distance_constrained_m": s["min_distance_selected"],
        "time_below_eps_ms": s["time_below_eps_ms"],
        "collided": s["collided"],
        "success": s["success"],
        "t_final": s["t_final"],
    }


def _ratios(results: dict) -> None:
    """Mean step time over the steps both ran, divided by the reference method's."""
    for per_K in results.values():
        for entries in per_K.values():
            reference = entries.get(REFERENCE, {}).get("step_min_s")
            for entry in entries.values():
                if reference and "step_min_s" in entry:
                    n = min(len(reference), len(entry["step_min_s"]))
                    entry["ratio_to_mim_csqp"] = float(np.mean(entry["step_min_s"][:n]) / np.mean(reference[:n]))


def environment() -> dict:
    """Machine and package versions, stored with the numbers."""
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor()) if Path("/proc/cpuinfo").exists() else ""  # fmt: skip
    versions = {}
    for package in ("pin", "coal", "crocoddyl", "mim-solvers", "colmpc", "casadi", "osqp", "numpy"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0],
            "executable": sys.executable, "packages": versions}  # fmt: skip


def run(config: BenchConfig, log: Callable[[str], None] = lambda text: print(text, file=sys.stderr)) -> dict:
    """Run the benchmark; write bench.json, bench.md and bench.png into config.out; return the JSON."""
    scenario = load(config.scenario)
    robot = load_robot(scenario)
    duration = config.duration or scenario.simulation.duration
    skipped = {}
    methods = []
    for name in config.methods:
        if name not in METHODS:
            raise ValueError(f"unknown method {name!r}; valid: {sorted(METHODS)}")
        reason = unavailable(METHODS[name])
        if reason:
            skipped[name] = reason
            log(f"skipping {name}: {reason}")
        else:
            methods.append(METHODS[name])
    sweep = None
    if any(_swept_condensing(m) for m in methods):
        sweep = condensing_sweep(config, scenario, robot, log)
        methods = [_with_condensing(m, sweep["chosen_cond_N"]) if _swept_condensing(m) else m for m in methods]
    ocps = {(K, m.safety): OCP(scenario, robot, OcpOptions(K=K, safety=m.safety)) for K in config.pairs for m in methods}
    runs: dict[tuple[str, int, str], _Run] = {}
    refused = {}
    for p in range(config.passes):
        for variant in config.variants:
            for K in config.pairs:
                for method in methods:
                    key = (variant, K, method.name)
                    if method.name in refused:
                        continue
                    length = min(duration, config.python_duration) if method.reference_duration else duration
                    tic = time.perf_counter()
                    try:
                        times, call_times, mpc_log, summary, check = _run_once(method, ocps[K, method.safety], scenario, robot, variant, length)
                    except AnchorCheckError as error:
                        refused[method.name] = str(error)
                        log(f"REFUSED {method.name}: {error}")
                        continue
                    entry = runs.setdefault(key, _Run())
                    entry.times.append(times)
                    entry.call_times.append(call_times)
                    entry.iterations.append(np.asarray(mpc_log["sqp_iterations"]))
                    if entry.summary is None:
                        entry.summary = summary
                        entry.extra = {"profile": method.profile, "duration_s": length,
                                       **({"anchor_check": check} if check else {})}  # fmt: skip
                    log(f"pass {p + 1}/{config.passes} {variant} K={K:2d} {method.name:22s} "
                        f"mean {1e3 * times.mean():7.2f} ms  p99 {1e3 * np.percentile(times, 99):7.2f} ms  "
                        f"success {summary['success']}  ({time.perf_counter() - tic:.0f} s wall)")  # fmt: skip
    results: dict = {}
    for (variant, K, name), entry in runs.items():
        if name not in refused:
            results.setdefault(variant, {}).setdefault(str(K), {})[name] = _entry(entry)
    _ratios(results)
    output = {
        "command": config.command,
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(config).items()},
        "scenario": scenario.name,
        "environment": environment(),
        "skipped": skipped,
        "refused": refused,
        **({"acados_condensing_sweep": sweep} if sweep else {}),
        "results": results,
    }
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(output, indent=1))
    (out / "bench.md").write_text(markdown(output))
    if results:
        plot(output, out / "bench.png")
        plot_timeline(output, out / "timeline.png")
    return output


def _fmt(value, spec: str = ".2f") -> str:
    return "-" if value is None else format(value, spec)


def markdown(output: dict) -> str:
    """The results table, with the command and the machine it came from."""
    env = output["environment"]
    lines = [
        f"# csqp bench: {output['scenario']}",
        "",
        f"Command: `{output['command']}`",
        "",
        f"Machine: {env['cpu']}, {env['cores']} cores, {env['platform']}, Python {env['python']}; "
        + ", ".join(f"{k} {v}" for k, v in env["packages"].items() if v),
        "",
        "Solve time per MPC step in ms: per-step minimum over passes (mean / p50 / p99 / max), and the",
        "first pass (mean / p99). Ratio: mean time over the common steps / mim-csqp's. SQP it: mean",
        "SQP iterations per step; QP it: mean QP iterations per step (mim-csqp reports only the last",
        "QP's ADMM iterations of a step; csqp sums over its SQP iterations). Min d: minimum true",
        "distance over all capsule-obstacle pairs (simulator, coal). Times are the library's solve call;",
        "call mean: the whole Python `Solver.solve` call (parameter and warm-start copies included).",
        "deriv / QP / LS: first-pass mean per step of the derivative evaluation, the QPs and the line search",
        "(csqp: its C timers; acados: time_lin, time_qp, time_glob).",
        "",
        "| variant | K | method | sim s | steps | mean | p50 | p99 | max | 1st mean | 1st p99 | call mean | deriv / QP / LS "
        "| ratio | SQP it | QP it | min d cm | below eps ms | collided | success |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---|---|",
    ]
    for variant, per_K in output["results"].items():
        for K, entries in per_K.items():
            for name, e in entries.items():
                m, f = e["min_over_passes_ms"], e["first_pass_ms"]
                lines.append(
                    f"| {variant} | {K} | {name} | {e['duration_s']:g} | {e['steps']} | {m['mean']:.2f} | {m['p50']:.2f} "
                    f"| {m['p99']:.2f} | {m['max']:.2f} | {f['mean']:.2f} | {f['p99']:.2f} | {e['call_min_over_passes_ms']['mean']:.2f} "
                    f"| {' / '.join(format(e.get('breakdown_mean_ms', {}).get(k, math.nan), '.2f') for k in BREAKDOWN) if e.get('breakdown_mean_ms') else '-'} "
                    f"| {_fmt(e.get('ratio_to_mim_csqp'))} "
                    f"| {_fmt(e['sqp_iterations_mean'], '.1f')} | {_fmt(e['qp_iterations_mean'], '.1f')} "
                    f"| {100 * e['min_true_distance_m']:.2f} | {e['time_below_eps_ms']:.0f} | {e['collided']} | {e['success']} |"
                )
    for title, items in (("Skipped", output["skipped"]), ("Refused (failed the pre-timing checks)", output["refused"])):
        if items:
            lines += ["", f"{title}:", ""] + [f"- {name}: {reason}" for name, reason in items.items()]
    return "\n".join(lines) + "\n"


def plot(output: dict, path: Path) -> None:
    """Mean and p99 (per-step minimum over passes) vs number of pairs: one column per variant, one
    colour per method in every panel, so methods compare within a panel and variants across."""
    from matplotlib.figure import Figure

    variants = list(output["results"])
    names = sorted({name for per_K in output["results"].values() for entries in per_K.values() for name in entries})
    colours = {name: f"C{k % 10}" for k, name in enumerate(names)}
    fig = Figure(figsize=(4.2 * len(variants) + 2.6, 7.0), layout="constrained")
    axes = fig.subplots(2, len(variants), squeeze=False, sharey="row")
    for column, variant in enumerate(variants):
        per_K = output["results"][variant]
        for name in names:
            Ks = sorted(int(K) for K, entries in per_K.items() if name in entries)
            if not Ks:
                continue
            label = name
            durations = {per_K[str(K)][name]["duration_s"] for K in Ks}
            if METHODS.get(name) and METHODS[name].reference_duration and len(durations) == 1:
                label += f" (first {durations.pop():g} s only)"
            for row, stat in enumerate(("mean", "p99")):
                values = [per_K[str(K)][name]["min_over_passes_ms"][stat] for K in Ks]
                axes[row, column].plot(Ks, values, marker="o", color=colours[name], label=label if column == row == 0 else None)
        for row, stat in enumerate(("mean", "p99")):
            ax = axes[row, column]
            ax.set_yscale("log")
            ax.axhline(10.0, color="grey", linestyle=":", linewidth=1)
            ax.grid(True, which="both", alpha=0.3)
            ax.set_title(f"{variant}: {stat}", fontsize=10)
            ax.set_xlabel("collision pairs K")
            if column == 0:
                ax.set_ylabel(f"{stat} solve time per MPC step [ms]")
    fig.legend(loc="outside right center", fontsize=8)
    fig.suptitle(f"{output['scenario']}: per-step minimum over passes (dotted: 10 ms MPC period)")
    fig.savefig(path, dpi=110)


def _family_colour(name: str) -> str:
    """One colour per solver and row form, so that converge and RTI panels read alike."""
    for prefix, colour in (("csqp-native-nodes", "tab:cyan"), ("csqp-native", "tab:blue"), ("csqp-python", "tab:gray"),
                           ("acados-nodes", "tab:red"), ("acados", "tab:orange"), ("mim-csqp", "tab:green"),
                           ("fddp", "tab:purple")):  # fmt: skip
        if name.startswith(prefix):
            return colour
    return "black"


def plot_timeline(output: dict, path: Path) -> None:
    """Solve time of every MPC step over the closed loop (per-step minimum over passes), every
    method on one axis: one row per variant at the smallest K of the run, converge and RTI
    profiles in two columns (untuned acados dotted)."""
    from matplotlib.figure import Figure

    variants = list(output["results"])
    fig = Figure(figsize=(14, 3.4 * len(variants)), layout="constrained")
    axes = fig.subplots(len(variants), 2, squeeze=False, sharey=True)
    for row, variant in enumerate(variants):
        per_K = output["results"][variant]
        K = min(per_K, key=int)
        for column, profile in enumerate(("converge", "rti")):
            ax = axes[row, column]
            for name, entry in sorted(per_K[K].items()):
                if entry.get("profile") != profile:
                    continue
                ms = 1e3 * np.asarray(entry["step_min_s"])
                period = entry["duration_s"] / max(len(ms), 1)
                style = ":" if name.endswith("-untuned") else "-"
                ax.plot(period * (1 + np.arange(ms.size)), ms, style, linewidth=0.7, color=_family_colour(name), label=name)
            ax.axhline(10.0, color="grey", linestyle=":", linewidth=1)
            ax.set_yscale("log")
            ax.set_xlabel("simulated time [s]")
            ax.set_ylabel("solve time per step [ms]")
            ax.set_title(f"{variant}, K = {K}, {profile} (dotted grey: the 10 ms period)", fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7, loc="upper right")
    fig.savefig(path, dpi=110)


def config_from_args(args, command: str) -> BenchConfig:
    """BenchConfig from the `csqp bench` arguments (comma-separated lists)."""
    split = lambda text: tuple(item for item in text.split(",") if item)  # noqa: E731
    return BenchConfig(
        scenario=args.scenario, variants=split(args.variants), pairs=tuple(int(k) for k in split(args.pairs)),
        methods=tuple(METHODS) if args.methods == "all" else split(args.methods), duration=args.duration,
        python_duration=args.python_duration, passes=args.passes, out=Path(args.out), command=command,
        condensing=tuple(int(c) for c in split(args.condensing)), sweep_duration=args.sweep_duration,
    )  # fmt: skip
