"""Comparison baselines built on crocoddyl: mim-solvers CSQP + colmpc, and FDDP with a penalty.

They need the anchor stack (pin 4.0.0, crocoddyl 3.2.1, mim-solvers 0.3.0, colmpc 0.4.0 built from
source), which lives in `.venv-anchor` (scripts/setup_anchor_env.sh), not in csqp's own `.venv`.
`missing_anchor_packages()` lets callers skip the baselines cleanly where the stack is absent.
"""

from __future__ import annotations

import importlib.util

ANCHOR_PACKAGES = ("crocoddyl", "mim_solvers", "colmpc")


class AnchorCheckError(RuntimeError):
    """The anchor stack disagrees with pinocchio/coal: its timings must not be reported."""


def missing_anchor_packages(needed: tuple[str, ...] = ANCHOR_PACKAGES) -> list[str]:
    """Names among `needed` that cannot be imported here (found without importing them)."""
    return [name for name in needed if importlib.util.find_spec(name) is None]
