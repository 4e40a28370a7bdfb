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


def test_no_private_name_crosses_a_module_boundary():
    offenders = []
    for path in sorted((ROOT / "csqp").rglob("*.py")) + sorted((ROOT / "codegen").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in ("csqp", "codegen"):
                offenders += [f"{path.relative_to(ROOT)}: from {node.module} import {a.name}" for a in node.names if a.name.startswith("_")]
    assert not offenders, offenders
