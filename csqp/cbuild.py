"""CasADi Functions -> generated C -> shared library -> `casadi.external`, cached by content hash.

Generated files for a 7-DoF arm's dynamics Jacobians are hundreds of kB and take seconds to
compile, so builds are cached under a directory keyed by the hash of the C source, the flags and
the compiler, and a compile in progress reports its elapsed time.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import casadi as ca

BUILD_JOBS_VARIABLE = "CSQP_BUILD_JOBS"  # make -j of generated solvers (default: all cores); campaigns set 1
OPTIMIZATION_FLAGS = {"O2": ["-O2"], "O3-native": ["-O3", "-march=native"]}


class CompilerNotFoundError(RuntimeError):
    """No C compiler: say which ones were tried and how to get one."""


class CompileError(RuntimeError):
    pass


def default_cache_dir() -> Path:
    return Path(os.environ.get("CSQP_CACHE_DIR", Path.home() / ".cache" / "csqp"))


def find_compiler(preferred: str | None = None) -> str:
    """The C compiler to use: `preferred`, else $CC, else the first of gcc, cc, clang on PATH. A
    compiler asked for by name that is not there is an error, not a silent fall-back to another."""
    requested = preferred or os.environ.get("CC")
    if requested:
        path = shutil.which(requested)
        if path:
            return path
        source = "requested" if preferred else "$CC"
        raise CompilerNotFoundError(f"the C compiler {requested!r} ({source}) was not found; install it, or unset CC to use gcc, cc or clang")
    for candidate in ("gcc", "cc", "clang"):
        path = shutil.which(candidate)
        if path:
            return path
    raise CompilerNotFoundError("no C compiler found (tried gcc, cc, clang); install gcc (Debian: apt install gcc) or set CC")


def compiler_identity(compiler: str) -> str:
    """The compiler's --version text: part of every build's cache key (a new compiler rebuilds)."""
    try:
        return subprocess.run([compiler, "--version"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return compiler


def print_progress(message: str) -> None:
    """The default progress sink of long builds: a line on stderr, flushed."""
    print(message, file=sys.stderr, flush=True)


def run_with_progress(command: Sequence[str], label: str, progress: Callable[[str], None] | None) -> float:
    """Run a (compiler) command, reporting elapsed seconds every 2 s; return the wall time."""
    start = time.perf_counter()
    done = threading.Event()

    def tick() -> None:
        while not done.wait(2.0):
            if progress:
                progress(f"  ... {label}: {time.perf_counter() - start:.0f} s")

    if progress:
        progress(f"compiling {label}")
    ticker = threading.Thread(target=tick, daemon=True)
    ticker.start()
    try:
        result = subprocess.run(list(command), capture_output=True, text=True, check=False)
    finally:
        done.set()
    elapsed = time.perf_counter() - start
    if result.returncode != 0:
        raise CompileError(f"{label} failed ({' '.join(command)}):\n{result.stderr[-4000:]}")
    if progress:
        progress(f"  {label}: done in {elapsed:.1f} s")
    return elapsed


def generate_c(functions: Sequence[ca.Function], name: str, directory: Path) -> Path:
    """Write `name.c` and `name.h` for the functions into `directory`; return the C path."""
    directory.mkdir(parents=True, exist_ok=True)
    generator = ca.CodeGenerator(f"{name}.c", {"with_header": True})
    for function in functions:
        generator.add(function)
    cwd = os.getcwd()
    try:  # CasADi writes into the current directory
        os.chdir(directory)
        generator.generate()
    finally:
        os.chdir(cwd)
    return directory / f"{name}.c"


class CompiledFunctions:
    """Functions loaded from a compiled library, with where and how long the build took."""

    def __init__(self, library: Path, names: Sequence[str], compile_seconds: float, cached: bool):
        self.library = library
        self.compile_seconds = compile_seconds
        self.cached = cached
        self.functions = {n: ca.external(n, str(library)) for n in names}

    def __getitem__(self, name: str) -> ca.Function:
        return self.functions[name]


def compile_functions(
    functions: Sequence[ca.Function],
    name: str,
    *,
    optimization: str = "O2",
    cache_dir: Path | None = None,
    compiler: str | None = None,
    progress: Callable[[str], None] | None = print_progress,
) -> CompiledFunctions:
    """Generate, compile (unless cached) and load `functions` as one shared library."""
    if optimization not in OPTIMIZATION_FLAGS:
        raise ValueError(f"optimization {optimization!r} is not one of {sorted(OPTIMIZATION_FLAGS)}")
    cc = find_compiler(compiler)
    cache = cache_dir or default_cache_dir()
    staging = cache / "staging" / f"{name}-{os.getpid()}"
    source = generate_c(functions, name, staging)
    flags = [*OPTIMIZATION_FLAGS[optimization], "-fPIC", "-shared"]
    digest = hashlib.sha256()
    for part in (source.read_bytes(), " ".join(flags).encode(), compiler_identity(cc).encode()):
        digest.update(part)
    build_dir = cache / f"{name}-{digest.hexdigest()[:16]}"
    library = build_dir / f"lib{name}.so"
    cached = library.is_file()
    seconds = 0.0
    if not cached:
        build_dir.mkdir(parents=True, exist_ok=True)
        shutil.copy(source, build_dir / source.name)
        shutil.copy(source.with_suffix(".h"), build_dir / f"{name}.h")
        partial = build_dir / f"lib{name}.so.partial"
        size_kb = source.stat().st_size / 1024
        seconds = run_with_progress(
            [cc, *flags, str(build_dir / source.name), "-o", str(partial), "-lm"], f"{name}.c ({size_kb:.0f} kB)", progress
        )
        partial.replace(library)  # atomic: a concurrent or interrupted build never leaves a broken .so
    shutil.rmtree(staging, ignore_errors=True)
    return CompiledFunctions(library, [f.name() for f in functions], seconds, cached)
