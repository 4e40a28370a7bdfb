"""`csqp` command line: one subcommand per user task."""

from __future__ import annotations

import argparse
import sys

from csqp.scenario import DEFAULT_SCENARIO, ScenarioError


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="csqp", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    validate = commands.add_parser("validate", help="check the symbolic/compiled dynamics against Pinocchio")
    validate.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO)
    validate.add_argument("--samples", type=int, default=200)
    validate.set_defaults(run=_validate)

    demo = commands.add_parser("demo", help="the main job on the default scenario")
    demo.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO)
    demo.add_argument("--samples", type=int, default=200)
    demo.set_defaults(run=_validate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ScenarioError as error:
        print(f"csqp: bad scenario: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("csqp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
