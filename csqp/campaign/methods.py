"""The controllers a campaign compares, by name: each is one closed-loop configuration.

`csqp` is what `csqp simulate` runs by default; the others change one thing each. A name may
carry its setting (`csqp-penalty-100`, `mim-fddp-10`: the barrier weight).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from csqp.constraints import DEFAULT_SAFETY
from csqp.solver import GAUSS_NEWTON, QUASI_NEWTON

# what `csqp simulate` runs by default (swept rows), and the paper's CSQP setting beside it
DEFAULT_METHODS = ("csqp", "csqp-nodes")


@dataclass(frozen=True)
class CampaignMethod:
    name: str
    description: str
    solver: str = "native"  # "native", "python" or "anchors" (crocoddyl / mim-solvers)
    safety: str = DEFAULT_SAFETY
    predictor: str = "velocity"
    penalty: float | None = None
    observer: bool = True  # the disturbance observer (csqp.disturbance), as csqp simulate's default
    hessian: str = GAUSS_NEWTON  # the SQP's QP Hessian (a runtime setting: the same solver build)

    @property
    def needs_anchors(self) -> bool:
        return self.solver == "anchors"

    def simulate_flags(self) -> str:
        """The `csqp simulate` flags that reproduce this method (native and python methods)."""
        flags = [f"--solver {self.solver}", f"--safety {self.safety}", f"--predictor {self.predictor}"]
        if self.penalty is not None:
            flags.append(f"--penalty {self.penalty:g}")
        if not self.observer:
            flags.append("--no-observer")
        if self.hessian != GAUSS_NEWTON:
            flags.append(f"--hessian {self.hessian}")
        return " ".join(flags)


_FIXED = {
    m.name: m
    for m in (
        CampaignMethod("csqp", "csqp simulate's default: generated C, swept rows (d >= eps bounded between nodes), constant-velocity "
                               "prediction, disturbance observer"),
        CampaignMethod("csqp-qn", "csqp simulate's default with the quasi-Newton QP Hessian (Gauss-Newton plus a per-stage BFGS "
                                  "estimate of the constraints' curvature)", hessian=QUASI_NEWTON),
        CampaignMethod("csqp-no-observer", "csqp simulate's default without the disturbance observer (torques as planned)", observer=False),
        CampaignMethod("csqp-nodes", "generated C, hard rows at the nodes, obstacles held where measured, no observer (the paper's CSQP)",
                       safety="nodes", predictor="static", observer=False),
        CampaignMethod("csqp-nodes-predicted", "generated C, hard rows at the nodes, constant-velocity prediction", safety="nodes"),
        CampaignMethod("csqp-python", "the Python reference SQP, csqp simulate's default settings", solver="python"),
        CampaignMethod("mim-csqp", "mim-solvers CSQP on the crocoddyl OCP (anchor environment)", solver="anchors", safety="nodes",
                       predictor="static", observer=False),
    )
}
_PARAMETRIC = {
    "csqp-penalty": lambda w: CampaignMethod(f"csqp-penalty-{w:g}", f"generated C, barrier of weight {w:g} on the node rows instead of hard rows",
                                             safety="nodes", penalty=w, observer=False),
    "mim-fddp": lambda w: CampaignMethod(f"mim-fddp-{w:g}", f"crocoddyl FDDP with a barrier of weight {w:g} (anchor environment)",
                                         solver="anchors", safety="nodes", predictor="static", penalty=w, observer=False),
}  # fmt: skip


def method(name: str) -> CampaignMethod:
    """The method called `name`; ValueError listing the valid names otherwise."""
    if name in _FIXED:
        return _FIXED[name]
    match = re.fullmatch(r"(csqp-penalty|mim-fddp)-([0-9.]+(?:e[+-]?[0-9]+)?)", name)
    if match:
        weight = float(match.group(2))
        if weight > 0:
            return _PARAMETRIC[match.group(1)](weight)
    valid = sorted(_FIXED) + ["csqp-penalty-W", "mim-fddp-W"]
    raise ValueError(f"unknown campaign method {name!r}; valid: {', '.join(valid)} (W > 0 a barrier weight)")


def methods(names: str) -> list[CampaignMethod]:
    """Comma-separated method names, in order, without duplicates."""
    parsed = [method(n.strip()) for n in names.split(",") if n.strip()]
    if not parsed:
        raise ValueError("no campaign method given")
    return list({m.name: m for m in parsed}.values())
