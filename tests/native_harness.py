"""Builds the committed generated/panda_sphere_k5 once per test session, in a copy outside the repo.

The same build serves the binding's parity tests (lib*.so) and the C-level tests (objects reused
for the sanitizer and malloc-counting links), so the generated code is compiled only once.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NAME = "panda_sphere_k5"
GENERATED = REPO / "generated" / NAME
RUNTIME_SOURCES = [f"{NAME}.c", "sqp.c", "ocp_qp.c", "dense.c"]
_built: dict[str, Path] = {}


def run(command: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    result = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False)
    assert result.returncode == 0, f"{' '.join(command)} failed ({result.returncode}):\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result


def built_copy(root: Path) -> Path:
    """generated/NAME copied under root and built with its Makefile (make -j all)."""
    if "dir" not in _built:
        directory = root / NAME
        shutil.copytree(GENERATED, directory)
        run(["make", f"-j{os.cpu_count() or 1}", "all"], directory)
        _built["dir"] = directory
    return _built["dir"]


def generated_objects(directory: Path) -> list[str]:
    """The CasADi function objects of a built copy (everything but the runtime)."""
    runtime = {Path(s).with_suffix(".o").name for s in RUNTIME_SOURCES}
    return sorted(str(p) for p in directory.glob(f"{NAME}_*.o") if p.name not in runtime)


SANITIZERS = ["-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"]
MALLOC_WRAP = "-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc"


def link(built: Path, output: str, sources: list[str], flags: list[str]) -> Path:
    """A program from instrumented runtime sources plus the -O2 generated objects of the make build."""
    command = ["gcc", "-std=c99", "-g", "-I", str(built), *flags, "-o", str(built / output), *sources,
               *[str(built / s) for s in RUNTIME_SOURCES], *generated_objects(built), "-lm"]  # fmt: skip
    run(command, built)
    return built / output
