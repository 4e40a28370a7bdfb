"""The benchmark machinery on a tiny configuration (0.2 s simulated, K = 1).

Runs every method whose packages are present here; the anchors (crocoddyl, mim-solvers, colmpc)
only exist in .venv-anchor, so in csqp's own .venv they must be skipped with a reason, not fail.
"""

from __future__ import annotations

import json

import pytest

from csqp import bench
from csqp.baselines import missing_anchor_packages
from csqp.cli import build_parser


def test_cli_arguments_reach_the_config():
    args = build_parser().parse_args(["bench", "--pairs", "1,5", "--methods", "fddp-w10,mim-csqp", "--passes", "3"])
    config = bench.config_from_args(args, "csqp bench")
    assert config.pairs == (1, 5) and config.methods == ("fddp-w10", "mim-csqp") and config.passes == 3
    assert config.variants == ("static",)


def test_unknown_method_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="unknown method"):
        bench.run(bench.BenchConfig(methods=("nope",), pairs=(1,), out=tmp_path))


def test_tiny_benchmark(tmp_path):
    config = bench.BenchConfig(pairs=(1,), duration=0.2, python_duration=0.05, passes=2, out=tmp_path)
    output = bench.run(config, log=lambda text: None)
    available = [name for name, m in bench.METHODS.items() if not bench.unavailable(m)]
    assert set(output["skipped"]) == set(bench.METHODS) - set(available)
    if missing_anchor_packages():
        assert "mim-csqp" in output["skipped"] and ".venv-anchor" in output["skipped"]["mim-csqp"]
    assert output["refused"] == {}
    entries = output["results"]["static"]["1"]
    assert set(entries) == set(available)
    for name, entry in entries.items():
        expected_steps = 5 if bench.METHODS[name].reference_duration else 20
        assert entry["steps"] == expected_steps == len(entry["step_min_s"])
        assert entry["min_over_passes_ms"]["mean"] <= entry["first_pass_ms"]["mean"] + 1e-12
        assert entry["deterministic"], name
        assert entry["sqp_iterations_mean"] >= 0 and not entry["collided"]
        if bench.METHODS[name].needs == "anchors":
            assert entry["anchor_check"]["dynamics_max_abs_error"] < 1e-8
    if "mim-csqp" in entries:
        assert entries["mim-csqp"]["ratio_to_mim_csqp"] == pytest.approx(1.0)
    saved = json.loads((tmp_path / "bench.json").read_text())
    assert saved["results"] == output["results"]
    table = (tmp_path / "bench.md").read_text()
    assert all(f"| {name} |" in table for name in entries)
    assert (tmp_path / "bench.png").stat().st_size > 0
