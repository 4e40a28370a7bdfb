"""A quick self-check a user can run: symbolic and compiled dynamics against Pinocchio."""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from csqp import robot as robot_module
from csqp import scenario as scenario_module
from csqp.cbuild import compile_functions
from csqp.symbolic import SymbolicRobot


def validate_dynamics(scenario_path: str, samples: int = 200, seed: int = 0) -> dict[str, float]:
    """Max relative errors of the compiled ABA, its Jacobians and g(q) vs Pinocchio at random states."""
    scenario = scenario_module.load(scenario_path)
    robot = robot_module.load_robot(scenario)
    start = time.perf_counter()
    symbolic = SymbolicRobot(robot)
    functions = [symbolic.aba, symbolic.aba_derivatives, symbolic.gravity]
    compiled = compile_functions(functions, f"{scenario.name}_dynamics")
    build_seconds = time.perf_counter() - start
    rng = np.random.default_rng(seed)
    model, data = robot.model, robot.model.createData()
    errors = {"aba": 0.0, "aba_jacobians": 0.0, "gravity": 0.0}
    for _ in range(samples):
        q = robot.position_lower + (robot.position_upper - robot.position_lower) * rng.random(robot.nq)
        v, tau = rng.normal(size=robot.nv), rng.normal(scale=20, size=robot.nv)
        a, da_dq, da_dv, _ = (np.array(o) for o in compiled["aba_derivatives"](q, v, tau))
        pin.computeABADerivatives(model, data, q, v, tau)
        reference_a = pin.aba(model, data, q, v, tau)
        errors["aba"] = max(errors["aba"], _relative(a.ravel(), reference_a))
        errors["aba_jacobians"] = max(errors["aba_jacobians"], _relative(da_dq, data.ddq_dq), _relative(da_dv, data.ddq_dv))
        gravity = np.array(compiled["gravity"](q)).ravel()
        errors["gravity"] = max(errors["gravity"], _relative(gravity, pin.computeGeneralizedGravity(model, data, q)))
    return {
        **errors,
        "samples": samples,
        "build_seconds": build_seconds,
        "compile_seconds": compiled.compile_seconds,
        "cached": compiled.cached,
        "library": str(compiled.library),
    }


def _relative(value: np.ndarray, reference: np.ndarray) -> float:
    return float(np.max(np.abs(value - reference) / np.maximum(1.0, np.abs(reference))))
