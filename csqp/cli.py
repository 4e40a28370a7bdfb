"""`csqp` command line: one subcommand per user task."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from csqp.campaign.methods import DEFAULT_METHODS
from csqp.cbuild import CompileError, CompilerNotFoundError
from csqp.constraints import DEFAULT_SAFETY, SAFETY_FORMS
from csqp.prediction import DEFAULT_LOOKAHEAD, PREDICTORS
from csqp.scenario import BENCHMARK_SCENARIO, DEFAULT_SCENARIO, ScenarioError
from csqp.solver import GAUSS_NEWTON, HESSIANS


def _validate(args: argparse.Namespace) -> int:
    from csqp.validate import validate_dynamics

    report = validate_dynamics(args.scenario, samples=args.samples)
    print(f"dynamics of {args.scenario}: compiled C vs Pinocchio at {report['samples']} random states")
    for key in ("aba", "aba_jacobians", "gravity"):
        print(f"  max relative error {key:14s} {report[key]:.2e}")
    state = "cached" if report["cached"] else f"compiled in {report['compile_seconds']:.1f} s"
    print(f"  library {report['library']} ({state}; build {report['build_seconds']:.1f} s)")
    ok = max(report[k] for k in ("aba", "aba_jacobians", "gravity")) < 1e-9
    print("  OK" if ok else "  MISMATCH")
    return 0 if ok else 1


def _print_summary(summary: dict, out: Path) -> None:
    timing = summary["solve_time_ms"] or {}
    print(f"closed loop: {summary['t_final']:.2f} s simulated, {summary['mpc_steps']} MPC steps")
    latency = " (feedback latency: the preparation between steps is not included)" if summary["configuration"].get("prepare_ahead") else ""
    print(f"  solve time ms: mean {timing.get('mean', float('nan')):.2f}  p50 {timing.get('p50', float('nan')):.2f}  "
          f"p99 {timing.get('p99', float('nan')):.2f}  max {timing.get('max', float('nan')):.2f}{latency}")
    print(f"  statuses: {summary['status_counts']}  fallbacks: {summary['configuration']['fallbacks']}  "
          f"torque clipped to the effort limits: {summary['configuration']['saturated_samples']} samples")
    for message, count in summary["configuration"].get("evaluation_failures", {}).items():
        print(f"  evaluation failed in {count} solve(s), which fell back: {message}")
    if summary["configuration"].get("faults"):
        c = summary["configuration"]
        print(f"  injected faults {c['faults']}: solver errors {c['solver_errors']}, "
              f"obstacle measurements ignored {c['ignored_measurements']}, steps solved from a dead-reckoned state "
              f"{c['dead_reckoned']}")
    if summary.get("first_interval"):
        plan = summary["first_interval"]
        if plan["max_shortfall_m"] <= 0:
            print(f"  plan vs plant: the true distance never came under what the plan's first interval promised ({plan['steps']} steps)")
        else:
            print(f"  plan vs plant: the true distance came {plan['max_shortfall_m'] * 100:.2f} cm (max) under what the plan's first "
                  f"interval promised; {plan['steps_short_by_1mm']} of {plan['steps']} steps by more than 1 mm")
    if summary.get("preview_time_ms"):
        preview = summary["preview_time_ms"]
        print(f"  goal preview: {preview['mean']:.2f} ms mean / {preview['max']:.2f} ms max after the torque; busiest period "
              f"{summary['max_compute_per_period_ms']:.2f} ms of solve + preview")
    if summary.get("latency_ms"):
        delay = summary["latency_ms"]
        print(f"  latency mode: torque reaches the plant {delay['mean']:.2f} ms (mean) / {delay['max']:.2f} ms (max) after the "
              f"measurement; {summary['skipped_updates']} updates skipped while a solve ran on")
    print(f"  min true distance: constrained pairs {summary['min_distance_selected'] * 100:.2f} cm (eps "
          f"{summary['eps'] * 100:.1f} cm, {summary['time_below_eps_ms']:.0f} ms below), all capsules "
          f"{summary['min_distance_all'] * 100:.2f} cm, URDF collision meshes {summary['min_mesh_distance'] * 100:.2f} cm (at the MPC "
          f"rate); collided: {summary['collided']}")
    if summary.get("min_self_distance") is not None:
        print(f"  arm against itself: min true distance {summary['min_self_distance'] * 100:.2f} cm over its non-adjacent "
              f"capsule pairs ({summary['configuration'].get('self_pairs', 0)} constrained to {summary['self_eps'] * 100:.1f} cm)")
    for goal in (g for g in summary["goals"] if g["complete"]):
        print(f"  goal {goal['goal']} at {goal['t_end']:.1f} s: position error {goal['position_error'] * 100:.2f} cm, "
              f"rotation error {goal['rotation_error']:.3f} rad, reached: {goal['reached']}")
    print(f"  success: {summary['success']}")
    animation = ", animation.html (open it in a browser)" if (out / "animation.html").exists() else ""
    print(f"results in {out}/: summary.json, log.npz, distances.png, solve_time.png, goal_distance.png, ee_path.png{animation}")


def _simulate(args: argparse.Namespace) -> int:
    from csqp.closed_loop import SimulationRequest, simulate

    out = Path(args.out or f"out/{Path(str(args.scenario)).stem}_{args.variant}")
    request = SimulationRequest(
        scenario=args.scenario, variant=args.variant, solver=args.solver, K=args.pairs, eps=args.eps,
        profile=args.profile, penalty=args.penalty, duration=args.duration, time_budget=args.budget, out=out,
        animation=not args.no_animation, feedback=args.feedback, prepare_ahead=args.prepare_ahead,
        safety=args.safety, safety_samples=args.safety_samples, predictor=args.predictor, lookahead=args.lookahead,
        latency=args.latency, robust_margin=args.robust_margin, faults=args.faults, self_pairs=args.self_pairs,
        preview=args.preview, observer=args.observer, hessian=args.hessian,
    )  # fmt: skip
    _print_summary(simulate(request), out)
    return 0


def _solve(args: argparse.Namespace) -> int:
    from csqp.open_loop import solve_open_loop

    report = solve_open_loop(args.scenario, K=args.pairs, eps=args.eps, solver=args.solver, safety=args.safety,
                             safety_samples=args.safety_samples, self_pairs=args.self_pairs)
    for key in ("status", "iterations", "qp_iterations", "kkt", "cost", "solve_time_s", "min_node_distance",
                "terminal_position_error"):  # fmt: skip
        print(f"  {key:24s} {report[key]}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    return 0 if report["status"] in ("converged", "max_iter") else 1


def _bench(args: argparse.Namespace) -> int:
    from csqp.bench import config_from_args, run

    run(config_from_args(args, " ".join(["csqp"] + sys.argv[1:])))
    return 0


def _generate(args: argparse.Namespace) -> int:
    from codegen.build import PORTABLE_CFLAGS, make
    from codegen.generate import generate

    def say(message: str) -> None:
        print(message, flush=True)

    generated = generate(args.scenario, args.pairs, args.out, args.name, progress=say, safety=args.safety,
                         safety_samples=args.safety_samples, self_pairs=args.self_pairs)
    print(f"generation: {generated.seconds:.1f} s")
    if not args.no_build:
        cflags = args.cflags or PORTABLE_CFLAGS
        seconds = make(generated.directory, "all", cflags, progress=say)
        print(f"compilation: {seconds:.1f} s (make -j, CFLAGS={cflags}); try {generated.directory}/example")
    return 0


def _campaign_generate(args: argparse.Namespace) -> int:
    from csqp.campaign.scenes import generate
    from csqp.campaign.spec import load_spec

    out = Path(args.out)
    draws = generate(load_spec(args.spec), args.n, args.seed, out, progress=lambda text: print(text, end="", file=sys.stderr, flush=True))
    rejected = ", ".join(f"{reason} {count}" for reason, count in sorted(draws.rejected.items())) or "none"
    print(f"wrote {len(draws.scenes)} scenes to {out}/scenes ({draws.draws} draws; rejected: {rejected}); manifest {out}/manifest.json")
    return 0


def _campaign_run(args: argparse.Namespace) -> int:
    from csqp.campaign.methods import methods
    from csqp.campaign.runner import run_campaign

    eps = [float(v) for v in args.eps.split(",")] if args.eps else None
    faults = None
    if args.faults:
        from csqp.campaign.faults import fault_names

        faults = fault_names(args.faults)  # each kind drawn per scene (csqp.campaign.faults.DRAWS)
    tally = run_campaign(Path(args.directory), methods(args.methods), eps, args.duration, args.workers, args.address,
                         progress=lambda text: print(text, end="", file=sys.stderr, flush=True), scenes=args.scenes,
                         latency=args.latency, faults=faults)  # fmt: skip
    print(f"{tally.done} tasks run ({tally.failed} failed), {tally.skipped_finished} already finished; results in "
          f"{args.directory}/results.jsonl; next: csqp campaign report {args.directory}")  # fmt: skip
    return 1 if tally.failed else 0


def _campaign_faults(args: argparse.Namespace) -> int:
    from csqp.campaign.faults import write_fault_table

    out = Path(args.out) if args.out else Path(args.directory) / "report"
    print(write_fault_table(Path(args.directory), out), end="")
    print(f"wrote {out / 'faults.md'} and {out / 'faults.json'}")
    return 0


def _campaign_report(args: argparse.Namespace) -> int:
    from csqp.campaign.report import write_report

    path = write_report(Path(args.directory), Path(args.out) if args.out else None)
    print(path.read_text())
    print(f"report in {path} (plots beside it)")
    return 0


def _add_campaign_commands(commands) -> None:
    campaign = commands.add_parser("campaign", help="randomized safety campaigns: generate scenes, run them on Ray, report")
    sub = campaign.add_subparsers(dest="campaign_command", required=True)
    generate = sub.add_parser("generate", help="draw N scenario files from a spec, deterministic per seed")
    generate.add_argument("--n", type=int, default=20, help="number of scenes")
    generate.add_argument("--seed", type=int, default=0)
    generate.add_argument("--spec", default=None, help="JSON/YAML overriding csqp.campaign.spec.DEFAULT_SPEC")
    generate.add_argument("-o", "--out", required=True, help="campaign directory (scenes/ and manifest.json)")
    generate.set_defaults(run=_campaign_generate)
    run = sub.add_parser("run", help="run every unfinished (scene, method, eps) task on Ray")
    run.add_argument("directory")
    run.add_argument("--methods", default=",".join(DEFAULT_METHODS), help="comma-separated, see csqp.campaign.methods")
    run.add_argument("--eps", default=None, help="comma-separated margins in m (default: each scene's own)")
    run.add_argument("--duration", type=float, default=None, help="simulated s per scene (default: the scene's)")
    run.add_argument("--scenes", type=int, default=None, help="only the first N scenes (in file name order)")
    run.add_argument("--workers", type=int, default=None, help="CPUs of the local Ray (default: all cores)")
    run.add_argument("--address", default=None, help="join a running Ray cluster: auto or HOST:PORT")
    run.add_argument("--latency", action="store_true",
                     help="closed loops in csqp simulate's latency-aware mode (tasks apart from those without)")
    run.add_argument("--faults", default=None,
                     help="run every scene once per fault: comma-separated kinds (none, state_nan, ..., torque_limit; "
                          "each scene's schedule drawn from csqp.campaign.faults.DRAWS) or all")  # fmt: skip
    run.set_defaults(run=_campaign_run)
    faults = sub.add_parser("faults", help="table faults x response x measured outcome of a fault campaign")
    faults.add_argument("directory")
    faults.add_argument("--out", default=None, help="directory of faults.md and faults.json (default DIR/report)")
    faults.set_defaults(run=_campaign_faults)
    report = sub.add_parser("report", help="tables and plots of a campaign's results")
    report.add_argument("directory")
    report.add_argument("--out", default=None, help="report directory (default DIR/report)")
    report.set_defaults(run=_campaign_report)


def _robot_show(args: argparse.Namespace) -> int:
    from csqp.robot_view import capsule_table, coverage_gap, resolve_view, write_html, write_png

    view = resolve_view(args.robot)
    robot = view.robot
    print(f"{robot.name}: nq = {robot.nq}, joints {list(robot.model.names)[1:]}, end effector {robot.ee_frame}")
    print(f"  effort limits {robot.effort_limit.tolist()}\n  position limits {robot.position_lower.round(3).tolist()} .. "
          f"{robot.position_upper.round(3).tolist()}")
    print(capsule_table(view))
    gap = coverage_gap(view)
    verdict = "every collision vertex is inside the capsules" if gap <= 1e-9 else f"collision geometry sticks out by {gap * 100:.2f} cm"
    print(f"  at the configuration drawn: {verdict}")
    out = Path(args.out or f"out/robot_{Path(args.robot).stem}")
    print(f"drawings: {write_png(view, out / 'capsules.png')}, {write_html(view, out / 'capsules.html')}")
    return 0


def _add_robot_commands(commands) -> None:
    robot = commands.add_parser("robot", help="an arm's model and collision capsules")
    sub = robot.add_subparsers(dest="robot_command", required=True)
    show = sub.add_parser("show", help="print and draw the capsules (fitted to the URDF collision geometry unless a scenario gives them)")
    show.add_argument("robot", help="an example-robot-data arm (panda, ur5, xarm7, ...), a .urdf file or a scenario")
    show.add_argument("--out", default=None, help="directory of the PNG and HTML (default out/robot_<name>)")
    show.set_defaults(run=_robot_show)


def _add_safety_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--safety", default=DEFAULT_SAFETY, choices=SAFETY_FORMS,
                        help="collision rows: swept (default: d >= eps guaranteed on the planned path between nodes), "
                             "nodes (at the nodes only: the paper, CSQP) or sampled (denser samples, no bound)")
    parser.add_argument("--safety-samples", type=int, default=1, help="pieces per interval of the swept / sampled forms")
    parser.add_argument("--self-pairs", type=int, default=None,
                        help="self-collision pairs between the arm's own capsules (default: the scenario's self_collision.pairs)")


def _add_simulate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO)
    parser.add_argument("--variant", default="static", help="static, moving_obstacle or ee_push (scenario variants)")
    parser.add_argument("--solver", default="native", choices=("native", "python"),
                        help="generated C (default, built and cached on first use) or the Python reference")
    parser.add_argument("--pairs", type=int, default=None, help="number of collision pairs K (scenario default)")
    parser.add_argument("--eps", type=float, default=None, help="safety margin in m (scenario default)")
    parser.add_argument("--robust-margin", type=float, default=0.0,
                        help="m added to eps in the OCP only, for unmodelled pushes (safety is still judged against eps)")
    parser.add_argument("--faults", default="",
                        help="injected faults kind@start[:duration][=value],... (csqp.faults: state_nan, state_stale, state_delay, "
                             "obstacle_missing, obstacle_stale, obstacle_jump, solve_error, stall, torque_limit)")
    parser.add_argument("--profile", default=None, help="converge (up to 10 SQP iterations) or rti (1)")
    parser.add_argument("--penalty", type=float, default=None, help="replace the hard constraint by a barrier of weight W")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (scenario default 12)")
    parser.add_argument("--budget", type=float, default=None, help="wall-clock budget per MPC solve in s")
    parser.add_argument("--out", default=None, help="output directory (default out/<scenario>_<variant>)")
    parser.add_argument("--no-animation", action="store_true")
    parser.add_argument("--feedback", action="store_true",
                        help="between MPC updates, correct the torque at 1 kHz with the solver's gain (native)")
    parser.add_argument("--observer", action=argparse.BooleanOptionalAction, default=True,
                        help="estimate the unmodelled joint torque (a push) at 1 kHz from the measured motion and "
                             "subtract it from every torque sent (csqp.disturbance; default on, --no-observer: torques as planned)")
    _add_safety_arguments(parser)
    parser.add_argument("--hessian", default=GAUSS_NEWTON, choices=HESSIANS,
                        help="the SQP's QP Hessian: gauss-newton (default) or quasi-newton (plus a per-stage BFGS estimate "
                             "of the curvature Gauss-Newton leaves out: fewer iterations where the SQP converges slowly)")
    parser.add_argument("--predictor", default="velocity", choices=PREDICTORS,
                        help="obstacle poses over the horizon: constant velocity fitted to the measured poses "
                             "(default), held as measured (static), or the scenario's own law (oracle, comparison only)")
    parser.add_argument("--lookahead", type=float, default=DEFAULT_LOOKAHEAD,
                        help=f"s over which the velocity predictor extrapolates, then holds (default {DEFAULT_LOOKAHEAD})")
    parser.add_argument("--latency", action="store_true",
                        help="honest timing: each torque reaches the plant after its measured solve time (the previous one "
                             "stays applied); default budget 0.8 x the MPC period")
    parser.add_argument("--preview", type=float, default=0.0,
                        help="s before each goal switch over which the next goal's problem is prepared, after each "
                             "step's torque (a second solver instance); the switch step starts from it")
    parser.add_argument("--prepare-ahead", action="store_true",
                        help="evaluate the next step's nodes 1..N between MPC updates (native): the solve "
                             "times are then the feedback latency, the preparation is not in them")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="csqp", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    validate = commands.add_parser("validate", help="check the symbolic/compiled dynamics against Pinocchio")
    validate.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO)
    validate.add_argument("--samples", type=int, default=200)
    validate.set_defaults(run=_validate)

    simulate = commands.add_parser("simulate", help="closed-loop MPC in the simulated arm, with plots and animation")
    _add_simulate_arguments(simulate)
    simulate.set_defaults(run=_simulate)

    demo = commands.add_parser("demo", help="the main job: closed loop on the default scenario (static variant)")
    _add_simulate_arguments(demo)
    demo.set_defaults(run=_simulate)

    solve = commands.add_parser("solve", help="solve the scenario's open-loop problem once")
    solve.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO)
    solve.add_argument("--pairs", type=int, default=None)
    solve.add_argument("--eps", type=float, default=None)
    solve.add_argument("--solver", default="python", choices=("native", "python"))
    solve.add_argument("--open-loop", action="store_true", help="the scenario's open-loop problem (the only mode)")
    solve.add_argument("--json", default=None, help="write the solution and statistics as JSON")
    _add_safety_arguments(solve)
    solve.set_defaults(run=_solve)

    generate = commands.add_parser("generate", help="write (and build) the C solver of a scenario")
    generate.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO)
    generate.add_argument("--pairs", type=int, default=None, help="number of collision pairs K (scenario default)")
    generate.add_argument("-o", "--out", default=None, help="output directory (default generated/NAME)")
    generate.add_argument("--name", default=None, help="C prefix and library name (default <scenario>_k<K>)")
    generate.add_argument("--no-build", action="store_true", help="only write the sources")
    _add_safety_arguments(generate)
    generate.add_argument("--cflags", default=None,
                          help='build flags (default "-O2 -ffp-contract=fast"); adding "-march=native -mprefer-vector-width=256" is '
                               "1.25x faster on AVX2 machines (not portable)")
    generate.set_defaults(run=_generate)

    bench = commands.add_parser("bench", help="all solvers side by side in the same closed loop (JSON, table, plot)")
    bench.add_argument("scenario", nargs="?", default=BENCHMARK_SCENARIO)
    for flag, default, text in (("--variants", "static", "comma-separated variants"), ("--pairs", "1,5,12,20,40", "K values"),
                                ("--methods", "all", "comma-separated, see csqp.bench.METHODS"), ("--out", "out/bench", "")):
        bench.add_argument(flag, default=default, help=text)  # fmt: skip
    bench.add_argument("--duration", type=float, default=None, help="simulated s (scenario default)")
    bench.add_argument("--python-duration", type=float, default=1.0, help="simulated s for the Python reference")
    bench.add_argument("--passes", type=int, default=2)
    bench.add_argument("--condensing", default="20,10,5,2,1", help="acados: partial condensing horizons of the sweep")
    bench.add_argument("--sweep-duration", type=float, default=3.0, help="acados: simulated s of each sweep run")
    bench.set_defaults(run=_bench)
    _add_campaign_commands(commands)
    _add_robot_commands(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ScenarioError as error:
        print(f"csqp: bad scenario: {error}", file=sys.stderr)
        return 2
    except (ValueError, KeyError) as error:
        print(f"csqp: {error}", file=sys.stderr)
        return 2
    except (CompilerNotFoundError, CompileError) as error:  # the environment, not the input: one line, no traceback
        print(f"csqp: cannot build the solver: {error}", file=sys.stderr)
        return 3
    except OSError as error:  # a path given that cannot be read or written
        print(f"csqp: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("csqp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
