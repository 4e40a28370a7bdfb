"""The command line reports expected failures in one line with a status code, never a traceback."""

from __future__ import annotations

import os
import subprocess
import sys


def test_a_missing_compiler_is_one_line(tmp_path):
    env = {**os.environ, "PATH": str(tmp_path), "CC": "", "CSQP_CACHE_DIR": str(tmp_path / "cache")}
    command = [sys.executable, "-m", "csqp.cli", "generate", "panda_sphere", "--pairs", "1", "-o", str(tmp_path / "out")]
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 3
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("csqp: cannot build the solver:")
    assert "no C compiler found" in result.stderr or "`make` was not found" in result.stderr
