"""Constants that cross the C / Python boundary have one meaning: the C runtime's header, the
generated public header and the ctypes binding agree (codes, status names, the stats layout), and
no module imports another package's private names."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from csqp import native
from csqp.solver import Status

ROOT = Path(__file__).resolve().parents[1]
RUNTIME_HEADER = (ROOT / "codegen" / "runtime" / "sqp.h").read_text()
PUBLIC_HEADER = (ROOT / "codegen" / "templates" / "solver.h.in").read_text()


def _codes(text: str, prefix: str) -> dict[str, int]:
    return {name: int(value) for name, value in re.findall(rf"#define {re.escape(prefix)}(\w+) (-?\d+)\b", text)}


def _struct_fields(text: str, name: str) -> list[str]:
    body = re.search(r"typedef struct \{([^{}]*)\}\s*" + re.escape(name) + ";", text).group(1)
    body = re.sub(r"/\*.*?\*/", "", body, flags=re.S)
    fields = []
    for declaration in body.split(";"):
        words = declaration.replace(",", " ").split()
        fields += [w for w in words[1:]] if words else []
    return fields


def test_status_and_error_codes_agree_everywhere():
    runtime = _codes(RUNTIME_HEADER, "CSQP_")
    public = _codes(PUBLIC_HEADER, "@UPPER@_")
    statuses = {name: code for name, code in runtime.items() if name in Status.__members__}
    assert set(Status.__members__) - set(statuses) == {"BAD_INPUT"}  # the binding's own: input refused before the call
    errors = {name: code for name, code in runtime.items() if name.startswith("ERR_")}
    assert {k: public[k] for k in statuses} == statuses and {k: public[k] for k in errors} == errors
    assert {code: Status[name] for name, code in statuses.items()} == native._STATUS  # every status, same meaning
    assert {name: getattr(native, name) for name in errors} == errors


def test_the_binding_speaks_the_generators_abi():
    from codegen.generate import ABI_VERSION

    assert native.ABI_VERSION == ABI_VERSION


def test_stats_layout_agrees_everywhere():
    runtime = _struct_fields(RUNTIME_HEADER, "csqp_sqp_stats")
    public = _struct_fields(PUBLIC_HEADER, "@NAME@_stats")
    binding = [name for name, _ in native._Stats._fields_]
    assert runtime == public == binding


PACKAGES = ("csqp", "codegen")
# what csqp may take from the generator: its entry points, imported where used (csqp.native builds
# a missing library on demand, csqp.cli's `generate`), so importing csqp never loads codegen
CODEGEN_ENTRY_POINTS = {"codegen.build": {"build", "make", "PORTABLE_CFLAGS"}, "codegen.generate": {"generate"}}


def _sources() -> list[tuple[str, ast.Module]]:
    paths = [p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))]
    return [(path.relative_to(ROOT).as_posix(), ast.parse(path.read_text())) for path in paths]


def _ours(module: str | None) -> bool:
    return bool(module) and module.split(".")[0] in PACKAGES


def test_no_private_name_crosses_a_module_boundary():
    """Neither `from m import _x` nor `m._x` on an imported csqp / codegen module."""
    offenders = []
    for path, tree in _sources():
        modules = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and _ours(node.module):
                offenders += [f"{path}: from {node.module} import {a.name}" for a in node.names if a.name.startswith("_")]
                modules |= {a.asname or a.name for a in node.names}  # may be a module (from csqp import native)
            elif isinstance(node, ast.Import):
                modules |= {a.asname or a.name.split(".")[0] for a in node.names if _ours(a.name)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules:
                if node.attr.startswith("_") and not node.attr.startswith("__"):
                    offenders.append(f"{path}:{node.lineno}: {node.value.id}.{node.attr}")
    assert not offenders, offenders


def test_csqp_reaches_the_generator_only_through_its_entry_points():
    offenders = []
    for path, tree in _sources():
        if not path.startswith("csqp/"):
            continue
        top_level = {id(node) for node in tree.body}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "codegen" for a in node.names):
                offenders.append(f"{path}:{node.lineno}: import codegen (take an entry point by name)")
            elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "codegen":
                allowed = CODEGEN_ENTRY_POINTS.get(node.module, set())
                offenders += [f"{path}:{node.lineno}: {node.module}.{a.name}" for a in node.names if a.name not in allowed]
                if id(node) in top_level:
                    offenders.append(f"{path}:{node.lineno}: module-level import of {node.module}")
    assert not offenders, offenders


def test_the_parameter_layout_and_pose_width_agree_with_the_c_side(scenario, robot):
    """The templates and the runtime write the goal and x_ref offsets and the pose width as
    literals; they must be csqp.motion's POSE_SIZE and csqp.ocp's layout."""
    from csqp.motion import POSE_SIZE
    from csqp.ocp import OCP, OcpOptions

    layout = OCP(scenario, robot, OcpOptions(K=1)).layout
    header = dict(re.findall(r"#define @UPPER@_(P_GOAL|P_X_REF) (\d+)", PUBLIC_HEADER))
    assert (int(header["P_GOAL"]), int(header["P_X_REF"])) == (layout.goal.start, layout.x_ref.start) == (0, POSE_SIZE)
    model = re.search(r"static const csqp_model model = \{[^,]*,[^,]*,[^,]*,[^,]*,[^,]*,[^,]*,\s*(\d+), (\d+), @P_EPS@",
                      (ROOT / "codegen" / "templates" / "solver.c.in").read_text())
    assert (int(model.group(1)), int(model.group(2))) == (layout.goal.start, layout.x_ref.start)
    runtime = (ROOT / "codegen" / "runtime" / "sqp.c").read_text()
    widths = re.findall(r"set_block\([^;]*pose, (\d+)\);", runtime)
    assert widths and {int(w) for w in widths} == {POSE_SIZE}
    offsets = re.findall(r"p_obstacles \+ (\d+) \* index", runtime)
    assert offsets and {int(o) for o in offsets} == {POSE_SIZE}
