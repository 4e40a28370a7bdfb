"""Generate and compile a solver into a cache directory keyed by the content of the generated
files, the flags and the compiler (as csqp.cbuild does for CasADi libraries), then load it."""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from codegen.generate import generate_ocp, solver_name
from csqp.cbuild import CompilerNotFoundError, _compiler_identity, default_cache_dir, find_compiler, run_with_progress
from csqp.ocp import OCP


@dataclass
class Built:
    directory: Path
    name: str
    library: Path
    generate_seconds: float
    compile_seconds: float
    cached: bool


def _digest(directory: Path, extra: str) -> str:
    digest = hashlib.sha256(extra.encode())
    for path in sorted(directory.iterdir()):
        if path.is_file():
            digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


def make(directory: Path, target: str, cflags: str = "-O2", progress: Callable[[str], None] | None = None) -> float:
    """Run the generated Makefile; return the wall time."""
    cc = find_compiler()
    if shutil.which("make") is None:
        raise CompilerNotFoundError("`make` was not found on PATH: install it (Debian: apt install make) to build the generated solver")
    jobs = str(os.cpu_count() or 1)
    command = ["make", "-C", str(directory), f"-j{jobs}", f"CC={cc}", f"CFLAGS={cflags}", target]
    return run_with_progress(command, f"make {target}", progress)


def build(
    ocp: OCP,
    *,
    name: str | None = None,
    cflags: str = "-O2",
    cache_dir: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> Built:
    """The generated directory with lib<name>.so built, reusing a cached build of identical sources."""
    cache = (cache_dir or default_cache_dir()) / "native"
    staging = cache / "staging" / f"gen-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    generated = generate_ocp(ocp, staging, name or solver_name(ocp), progress)
    key = _digest(staging, cflags + _compiler_identity(find_compiler()))
    directory = cache / f"{generated.name}-{key}"
    library = directory / f"lib{generated.name}.so"
    cached = library.is_file()
    seconds = 0.0
    if not cached:
        partial = cache / f"{generated.name}-{key}.partial-{os.getpid()}"
        shutil.rmtree(partial, ignore_errors=True)
        staging.rename(partial)
        seconds = make(partial, f"lib{generated.name}.so", cflags, progress)
        shutil.rmtree(directory, ignore_errors=True)
        partial.rename(directory)  # a concurrent or interrupted build never leaves a half-built directory
    shutil.rmtree(staging, ignore_errors=True)
    return Built(directory, generated.name, library, generated.seconds, seconds, cached)

