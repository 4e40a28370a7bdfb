"""The libFuzzer harness of the generated C API (tests/c/api_libfuzzer.c): its corpus (seeds and
the regression inputs of fixed findings) and pseudo-random inputs replay clean under ASan + UBSan
with gcc and the replay driver, everywhere; where clang has libFuzzer, a bounded coverage-guided
run (a number of executions, never a wall time) finds nothing."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from native_harness import MALLOC_WRAP, REPO, SANITIZERS, built_copy, link

C_TESTS = REPO / "tests" / "c"
CORPUS = C_TESTS / "fuzz_corpus"


@pytest.fixture(scope="session")
def built(tmp_path_factory) -> Path:
    return built_copy(tmp_path_factory.mktemp("native"))


def _corpus() -> list[str]:
    return sorted(str(p) for p in CORPUS.iterdir() if p.is_file())


def _clean(result: subprocess.CompletedProcess) -> bool:
    return result.returncode == 0 and "runtime error" not in result.stderr and "ERROR: AddressSanitizer" not in result.stderr


def test_corpus_keeps_seeds_and_regression_inputs_small():
    names = [Path(p).name for p in _corpus()]
    assert any(n.startswith("seed-") for n in names) and any(n.startswith("regress-") for n in names)
    assert all(Path(p).stat().st_size <= 512 for p in _corpus())  # the long run's -max_len


def test_corpus_and_random_inputs_replay_clean_with_gcc(built):
    flags = [*SANITIZERS, MALLOC_WRAP, "-DCSQP_CLOCK_HOOK=fuzz_clock", "-Wall", "-Wextra", "-Werror"]  # the harness's clock
    program = link(built, "fuzz_driver", [str(C_TESTS / "api_libfuzzer.c"), str(C_TESTS / "fuzz_driver.c")], flags)
    corpus = _corpus()
    result = subprocess.run([str(program), "1", "150", *corpus], capture_output=True, text=True, timeout=900, check=False)
    assert _clean(result), result.stdout[-2000:] + result.stderr[-3000:]
    assert result.stdout.startswith(f"ok {len(corpus)} files, 150 random inputs")


def _libfuzzer_available(tmp_path: Path) -> bool:
    if shutil.which("clang") is None:
        return False
    probe = tmp_path / "probe.c"
    probe.write_text("#include <stddef.h>\n#include <stdint.h>\nint LLVMFuzzerTestOneInput(const uint8_t *d, size_t n) { (void)d; (void)n; return 0; }\n")
    result = subprocess.run(["clang", "-fsanitize=fuzzer", str(probe), "-o", str(tmp_path / "probe")], capture_output=True, check=False)
    return result.returncode == 0


def test_bounded_libfuzzer_run_finds_nothing(built, tmp_path):
    """scripts/fuzz_c_api.sh with -runs (the same build as the long run: the short-horizon solver it
    generates), the CasADi objects of the make build."""
    if not _libfuzzer_available(tmp_path):
        pytest.skip("clang with libFuzzer not installed (Debian: apt-get install clang)")
    command = ["bash", str(REPO / "scripts" / "fuzz_c_api.sh"), "-r", "400", "-o", str(tmp_path / "fuzz"), "-b", str(built), "--", "-seed=1"]
    environment = {**os.environ, "PYTHON": sys.executable}  # generates the short-horizon solver
    result = subprocess.run(command, capture_output=True, text=True, timeout=1800, check=False, env=environment)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "executions: 400" in result.stdout and "findings: 0" in result.stdout
    assert not any((tmp_path / "fuzz" / "findings").iterdir())
