"""Scenario -> a self-contained directory with a C solver: generated node functions, the C
runtime, the public header, build files, an example and a README.

Output is deterministic (no timestamps, absolute paths or random names), so the committed
generated/ copy can be checked against the generator byte for byte.

Pairs that need coal add the C++ external (codegen/coal_external) and its shape table to the
directory, and the build files compile and link it given COAL_PREFIX (no machine-specific default
is written); closed-form-only solvers are unchanged and stay pure C.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from codegen.coal_external import SOURCE as COAL_SOURCE
from codegen.coal_external import write_shape_table
from codegen.functions import node_functions
from codegen.lanes import lanes_name, write_lanes
from csqp.constraints import DEFAULT_SAFETY
from csqp.geometry.coal_callback import TOLERANCE_LADDER
from csqp.ocp import OCP, OcpOptions
from csqp.robot import load_robot
from csqp.scenario import Scenario, load, resolve

RUNTIME_DIR = Path(__file__).parent / "runtime"
TEMPLATE_DIR = Path(__file__).parent / "templates"
# the generated C API's ABI: bump when a public function's signature or a struct's layout changes
# (csqp.native.ABI_VERSION must follow; a test ties them)
ABI_VERSION = 2
RUNTIME_FILES = ("sqp.c", "sqp.h", "ocp_qp.c", "ocp_qp.h", "dense.c", "dense.h")
Progress = Callable[[str], None]


@dataclass
class Generated:
    directory: Path
    name: str
    files: list[str]
    seconds: float
    coal: bool = False  # the build needs COAL_PREFIX (coal_distance_external.cpp is in files)


def default_name(scenario_arg: str | Path, K: int) -> str:
    return f"{_identifier(Path(str(scenario_arg)).stem)}_k{K}"


def _identifier(text: str) -> str:
    name = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9_]", "_", text)).strip("_").lower()
    return name if name[:1].isalpha() else f"s_{name}"


def _numbers(values, per_line: int = 4) -> str:
    """repr() round-trips doubles exactly, so the C constants equal the Python ones."""
    items = [repr(float(v)) if np.isfinite(v) else ("INFINITY" if v > 0 else "-INFINITY") for v in values]
    return ",\n".join("    " + ", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line))


def _render(template: str, values: dict[str, str]) -> str:
    text = (TEMPLATE_DIR / template).read_text()
    for key, value in values.items():
        text = text.replace(f"@{key}@", value)
    left = re.findall(r"@[A-Z_0-9]+@", text)
    if left:
        raise KeyError(f"template {template} has unfilled placeholders {sorted(set(left))}")
    return text


def _coal_values(ocp: OCP, values: dict[str, str]) -> dict[str, str]:
    """Template values for the build files and README: coal parts, or what the templates held before."""
    coal = ocp.coal_pairs
    if not coal:
        return {
            "PAIRS_NOTE": f"{ocp.K} closed-form collision pairs", "BUILD_SECTION": _render("README_build.md.in", values),
            "COAL_FILES": "", "LDLIBS": "-lm", "COAL_OBJECTS": "", "COAL_MAKE_NOTE": "", "COAL_MAKE": "",
            "CMAKE_LANGUAGES": "", "CMAKE_COAL_NOTE": "", "CMAKE_COAL": "", "CMAKE_COAL_LIBS": "", "CMAKE_COAL_TARGET": "",
            "DISTANCE_COUNTERS": "NULL", "COAL_COUNTERS_DECLARATION": "",
        }  # fmt: skip
    count = f"{len(coal)} of the {ocp.K}" if len(coal) < ocp.K else f"All {ocp.K}"
    values = {**values, "N_COAL": count, "COAL_PAIRS": ", ".join(pair.name for pair in coal)}
    return {
        "PAIRS_NOTE": f"{ocp.K} collision pairs ({len(coal)} through coal)",
        "BUILD_SECTION": _render("README_build_coal.md.in", values),
        "COAL_FILES": "- `coal_distance_external.cpp`, `coal_shapes.h`: coal signed distance and gradient of the coal pairs\n"
        "  (a CasADi external; the shape table lists them in the order the node functions index them).\n",
        "LDLIBS": "-L$(COAL_PREFIX)/lib -Wl,-rpath,$(COAL_PREFIX)/lib -lcoal -lstdc++ -lm",
        "COAL_OBJECTS": " coal_distance_external.o",
        "COAL_MAKE_NOTE": _render("Makefile_coal_vars.in", values),
        "COAL_MAKE": _render("Makefile_coal_rules.in", values),
        "CMAKE_LANGUAGES": " CXX",
        "CMAKE_COAL_NOTE": "# The coal pairs need -DCOAL_PREFIX=<prefix with include/coal, include/eigen3, lib/libcoal.so>.\n",
        "CMAKE_COAL": _render("CMakeLists_coal.in", values),
        "CMAKE_COAL_LIBS": " ${COAL_LIBRARY} stdc++",
        "CMAKE_COAL_TARGET": "  set_target_properties(${target} PROPERTIES INSTALL_RPATH ${COAL_PREFIX}/lib)\n",
        "DISTANCE_COUNTERS": "csqp_coal_counters",
        "COAL_COUNTERS_DECLARATION": "/* coal_distance_external.cpp: retries and failures of its queries, per thread */\n"
        "void csqp_coal_counters(int *retries, int *failures, int *last_failed_pair);\n",
    }


def _write_function(function: ca.Function, directory: Path) -> None:
    generator = ca.CodeGenerator(f"{function.name()}.c", {"with_header": True, "casadi_int": "int"})
    generator.add(function)
    cwd = os.getcwd()
    try:  # CasADi writes into the current directory
        os.chdir(directory)
        generator.generate()
    finally:
        os.chdir(cwd)


def _bounds(ocp: OCP) -> tuple[str, dict[str, str]]:
    """C arrays of the state/control bounds the OCP uses, and the model-table entries."""
    lines, entries = [], {}
    for key, (lower, upper), used in (
        ("X", ocp.state_bounds(), ocp.joint_limits),
        ("U", ocp.control_bounds(), ocp.torque_limits),
    ):
        if not used:
            entries[f"{key}_LB"] = entries[f"{key}_UB"] = "NULL"
            continue
        for side, values in (("lb", lower), ("ub", upper)):
            lines.append(f"static const double {key.lower()}_{side}[{values.size}] = {{\n{_numbers(values)}\n}};\n")
            entries[f"{key}_{side.upper()}"] = f"{key.lower()}_{side}"
    return "\n" + "\n".join(lines) if lines else "", entries


def generate(
    scenario: Scenario | str | Path,
    K: int | None,
    out_dir: Path | str | None,
    name: str | None = None,
    progress: Progress | None = None,
    safety: str = DEFAULT_SAFETY,
    safety_samples: int = 1,
    self_pairs: int | None = None,
) -> Generated:
    """Write the solver for `scenario` with K pairs (None: its default) into out_dir (None: generated/NAME);
    `safety` selects the collision rows (csqp.constraints), named in NAME unless they are the default (csqp.constraints.DEFAULT_SAFETY, one piece)."""
    say = progress or (lambda message: None)
    scenario_arg = scenario if not isinstance(scenario, Scenario) else scenario.source
    scenario = scenario if isinstance(scenario, Scenario) else load(resolve(scenario))
    say(f"building the OCP of {scenario.name}")
    ocp = OCP(scenario, load_robot(scenario), OcpOptions(K=K, safety=safety, safety_samples=safety_samples, self_pairs=self_pairs))
    default_form = safety == DEFAULT_SAFETY and safety_samples == 1
    name = name or default_name(scenario_arg, ocp.K) + _self_suffix(ocp) + ("" if default_form else f"_{ocp.constraint.name}")
    return generate_ocp(ocp, Path("generated") / name if out_dir is None else out_dir, name, progress)


def _safety_note(ocp: OCP) -> str:
    """What the collision rows of this solver guarantee, for its README."""
    note = _obstacle_safety_note(ocp)
    if ocp.self_pairs:
        note += (f"; then {ocp.ng - ocp.n_obstacle_rows} self-collision rows ({len(ocp.self_pairs)} pairs of the arm's own "
                 f"capsules kept {ocp.scenario.self_collision.eps} m apart, same form; csqp.constraints.SelfClearance)")
    return note


def _obstacle_safety_note(ocp: OCP) -> str:
    if ocp.options.safety == "nodes":
        return "hard constraints d - eps >= 0 at nodes 1..N"
    if ocp.options.safety == "sampled":
        return f"hard constraints d - eps >= 0 at {ocp.options.safety_samples} samples inside each interval (no bound between them)"
    return (f"hard swept rows, {ocp.constraint.rows_per_pair} per pair and interval: d >= eps on the whole planned path "
            "[t_(k-1), t_k] before each node k, not only at the nodes (csqp.constraints.SweptClearance). When the "
            "measured state is already inside the margin, node 1's rows cannot hold: lower node 1's eps to the measured "
            "clearance minus 5 mm with set_node_params, as csqp's controller does (csqp.ocp.OCP.relax_first_interval)")


def _version_string(ocp: OCP) -> str:
    """One line for NAME_version(): deterministic (no dates, no paths), so regenerating is byte-identical."""
    from importlib import metadata

    scenario = ocp.scenario
    try:
        digest = hashlib.sha256(Path(str(scenario.source)).read_bytes()).hexdigest()[:16]
    except OSError:  # a scenario parsed from memory has no file
        digest = "none"
    try:
        version = metadata.version("csqp")
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        version = "unknown"
    text = (f"csqp {version}, ABI {ABI_VERSION}, scenario {scenario.name} (sha256 {digest}), K {ocp.K}, "
            f"safety {ocp.options.safety}{'' if ocp.hard else ', penalty'}")  # fmt: skip
    return "".join(c if c.isprintable() and c not in '"\\' else "?" for c in text)  # a C string literal as is


def solver_name(ocp: OCP) -> str:
    """`<scenario file stem>_k<K>`, with `_s<pairs>` for self-collision pairs and `_pen` for the penalty formulation."""
    return default_name(ocp.scenario.source, ocp.K) + _self_suffix(ocp) + ("" if ocp.hard else "_pen")


def _self_suffix(ocp: OCP) -> str:
    return f"_s{len(ocp.self_pairs)}" if ocp.self_pairs else ""


def generate_ocp(ocp: OCP, out_dir: Path | str, name: str, progress: Progress | None = None) -> Generated:
    """Write the solver of an OCP (hard or penalty form) into out_dir."""
    start = time.perf_counter()
    say = progress or (lambda message: None)
    scenario = ocp.scenario
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name):
        raise ValueError(f"solver name {name!r} is not a C identifier")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    functions = node_functions(ocp, name)
    batched = [function for function in functions if function.name() in (f"{name}_run_qp", f"{name}_run_merit")]
    files: list[str] = []
    for function in functions:
        say(f"generating {function.name()}.c ({function.n_instructions()} instructions)")
        _write_function(function, out)
        files += [f"{function.name()}.c", f"{function.name()}.h"]
        if function in batched:
            files += write_lanes(function, out)
    for file in RUNTIME_FILES:
        shutil.copyfile(RUNTIME_DIR / file, out / file)
    files += list(RUNTIME_FILES)
    coal = ocp.coal_pairs
    if coal:  # entry i of the shape table is the i-th coal pair, as the node functions index them
        shutil.copyfile(COAL_SOURCE, out / COAL_SOURCE.name)
        write_shape_table([(pair.shape_a, pair.shape_b) for pair in coal], out / "coal_shapes.h")
        files += [COAL_SOURCE.name, "coal_shapes.h"]

    start_goal = scenario.goal(scenario.open_loop.start_goal)
    params = ocp.params(scenario.open_loop.target_goal)
    bounds, bound_entries = _bounds(ocp)
    n_duals = ocp.N * (ocp.nx + ocp.ng) + (ocp.N * ocp.nu if ocp.torque_limits else 0) + (ocp.N * ocp.nx if ocp.joint_limits else 0)
    box_note = (" | nu_u (N*NU)" if ocp.torque_limits else "") + (" | nu_x (N*NX)" if ocp.joint_limits else "")
    headers = [f.name() for f in functions] + [lanes_name(f) for f in batched]
    generated_sources = [f"{header}.c" for header in headers]
    values = {
        "NAME": name, "UPPER": name.upper(), "SCENARIO": scenario.name, "ROBOT": ocp.robot.name, "SCENARIO_ARG": Path(str(scenario.source)).stem,
        "SAFETY_ARGS": f"--safety {ocp.options.safety}" + (f" --safety-samples {ocp.options.safety_samples}" if ocp.options.safety_samples != 1 else "") + (f" --self-pairs {ocp.options.self_pairs}" if ocp.options.self_pairs is not None else ""),
        "SAFETY_NOTE": _safety_note(ocp),
        "ABI_VERSION": str(ABI_VERSION), "VERSION_STRING": _version_string(ocp),
        "K": str(ocp.K), "N": str(ocp.N), "NX": str(ocp.nx), "NU": str(ocp.nu), "NQ": str(ocp.nq), "NG": str(ocp.ng), "NG_OBSTACLE": str(ocp.n_obstacle_rows),
        "NP": str(ocp.layout.size), "N_OBSTACLES": str(ocp.layout.n_obstacles), "N_DUALS": str(n_duals),
        "DUALS_BOX_NOTE": box_note, "DT": repr(float(ocp.dt)), "P_EPS": str(ocp.layout.eps),
        "P_OBSTACLES": str(ocp.layout.obstacles.start), "P_OBSTACLE_VELOCITIES": str(ocp.layout.obstacle_velocities.start),
        "P_DEFAULT": _numbers(params.matrix(ocp.layout, ocp.N)[0]),
        "X0": _numbers(np.concatenate([start_goal.q_ik if start_goal.q_ik is not None else scenario.q0, np.zeros(ocp.nq)])),
        "START_GOAL": start_goal.name, "TARGET_GOAL": scenario.open_loop.target_goal,
        "MAX_ITER": str(scenario.open_loop.max_iters), "BOUNDS": bounds, "GENERATED_SOURCES": " ".join(generated_sources),
        "FUNCTION_INCLUDES": "".join(f'#include "{header}.h"\n' for header in headers),
        "COAL_RETRIES": ", then ".join(f"GJK {gjk:.0e} / EPA {epa:.0e}".replace("e-0", "e-") for gjk, epa in TOLERANCE_LADDER[1:]),
        **bound_entries,
    }  # fmt: skip
    values.update(_coal_values(ocp, values))
    outputs = {
        f"{name}.h": "solver.h.in", f"{name}.c": "solver.c.in", "example.c": "example.c.in",
        "Makefile": "Makefile.in", "CMakeLists.txt": "CMakeLists.txt.in", f"{name}Config.cmake": "Config.cmake.in",
        "README.md": "README.md.in",
    }  # fmt: skip
    for file, template in outputs.items():
        (out / file).write_text(_render(template, values))
    (out / ".gitignore").write_text(f"build/\n*.o\nlib{name}.a\nlib{name}.so\nexample\n")
    files += [*outputs, ".gitignore"]
    seconds = time.perf_counter() - start
    say(f"wrote {len(files)} files to {out} in {seconds:.1f} s")
    return Generated(out, name, sorted(files), seconds, bool(coal))
