"""Generate and compile a solver into a cache directory keyed by the content of the generated
files, the flags and the compiler (as csqp.cbuild does for CasADi libraries), then load it.

A solver with coal pairs is built with COAL_PREFIX = the cmeel prefix of the installed coal wheel
(codegen.coal_external.cmeel_prefix) and a C++ compiler; both are part of the cache key."""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from codegen.generate import generate_ocp, solver_name
from csqp.cbuild import BUILD_JOBS_VARIABLE, CompilerNotFoundError, compiler_identity, default_cache_dir, find_compiler, run_with_progress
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


def find_cxx_compiler() -> str:
    """The C++ compiler for the coal external: $CXX, then g++, c++, clang++."""
    for candidate in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if candidate and (path := shutil.which(candidate)):
            return path
    raise CompilerNotFoundError("no C++ compiler found (tried $CXX, g++, c++, clang++); coal pairs need one (Debian: apt install g++)")


def needs_coal(directory: Path) -> bool:
    """True for a generated directory whose build compiles the coal external (needs COAL_PREFIX)."""
    return (directory / "coal_shapes.h").is_file()


def coal_make_variables(directory: Path) -> list[str]:
    """CXX= and COAL_PREFIX= for a directory with coal pairs (the running coal's cmeel prefix), else []."""
    if not needs_coal(directory):
        return []
    from codegen.coal_external import cmeel_prefix

    return [f"CXX={find_cxx_compiler()}", f"COAL_PREFIX={cmeel_prefix()}"]


def _coal_identity() -> str:
    """The installed coal's version and its library's size/mtime: a coal upgrade rebuilds the solver."""
    import coal

    from codegen.coal_external import cmeel_prefix

    library = (cmeel_prefix() / "lib" / "libcoal.so").resolve()
    stat = library.stat()
    return f"coal {getattr(coal, '__version__', '?')} {library} {stat.st_size} {stat.st_mtime_ns}"


# -std=c99 switches GCC's fused multiply-add contraction off; -ffp-contract=fast switches it back
# on (1.1x on open-loop solves where the CPU has FMA: derivatives -17 %, QP -8 %).
PORTABLE_CFLAGS = "-O2 -ffp-contract=fast"
# Measured on the solver (x86-64 with AVX2): 1.25x faster open-loop solves than -O2; -O3 and
# 512-bit vectors are slower on these small kernels.
LOCAL_CFLAGS = "-O2 -ffp-contract=fast -march=native -mprefer-vector-width=256"


def make(directory: Path, target: str, cflags: str = PORTABLE_CFLAGS, progress: Callable[[str], None] | None = None) -> float:
    """Run the generated Makefile (with COAL_PREFIX when it has coal pairs); return the wall time."""
    cc = find_compiler()
    if shutil.which("make") is None:
        raise CompilerNotFoundError("`make` was not found on PATH: install it (Debian: apt install make) to build the generated solver")
    jobs = os.environ.get(BUILD_JOBS_VARIABLE) or str(os.cpu_count() or 1)
    command = ["make", "-C", str(directory), f"-j{jobs}", f"CC={cc}", f"CFLAGS={cflags}", *coal_make_variables(directory), target]
    return run_with_progress(command, f"make {target}", progress)


@functools.cache
def host_cflags() -> str:
    """LOCAL_CFLAGS when the compiler accepts them for this machine, else PORTABLE_CFLAGS: for
    libraries built and loaded on the same machine (csqp.native), never for shipped sources."""
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / "probe.c"
        source.write_text("int main(void) { return 0; }\n")
        command = [find_compiler(), *LOCAL_CFLAGS.split(), str(source), "-o", str(Path(tmp) / "probe")]
        accepted = subprocess.run(command, capture_output=True, check=False).returncode == 0
    return LOCAL_CFLAGS if accepted else PORTABLE_CFLAGS


def build(
    ocp: OCP,
    *,
    name: str | None = None,
    cflags: str | None = None,
    cache_dir: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> Built:
    """The generated directory with lib<name>.so built (host_cflags() unless cflags is given),
    reusing a cached build of identical sources."""
    cflags = host_cflags() if cflags is None else cflags
    cache = (cache_dir or default_cache_dir()) / "native"
    staging = cache / "staging" / f"gen-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    generated = generate_ocp(ocp, staging, name or solver_name(ocp), progress)
    extra = cflags + compiler_identity(find_compiler())
    if generated.coal:  # the coal prefix (and its libcoal) and the C++ compiler go into the library
        variables = coal_make_variables(staging)
        extra += "".join(variables) + compiler_identity(find_cxx_compiler()) + _coal_identity()
    key = _digest(staging, extra)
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

