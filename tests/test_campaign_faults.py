"""Fault campaigns (csqp.campaign.faults): fault names and task ids, the recovery-time definition
on synthetic logs, and a 2-scene fault campaign on a local Ray through to its table."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from csqp.campaign.faults import (DRAWS, KINDS, SAMPLE_PERIOD, START_RANGE, fault_kind, fault_names, fault_table, markdown,
                                  scene_schedule, status_recovery, tracking_recovery, write_fault_table)  # fmt: skip
from csqp.faults import parse_faults
from csqp.campaign.methods import methods

# as tests/test_campaign.py's fixture (same seed: its first scenes, so the solvers are cached once)
SMALL_SPEC = {"obstacles": {"count": [1, 1], "shapes": {"sphere": 1.0}}, "push": {"probability": 0.5}, "self_collision_pairs": 0}  # small, fast-building solvers


def test_fault_names_cover_every_kind_and_name_a_bad_one():
    from csqp.faults import KINDS as FAULT_KINDS

    assert fault_names("all") == KINDS and set(KINDS) == {"none", *FAULT_KINDS}
    assert fault_names("none, state_nan") == ["none", "state_nan"]
    with pytest.raises(ValueError, match="unknown fault 'quake'"):
        fault_names("state_nan,quake")
    assert fault_kind("") == "none" and fault_kind("stall@1,state_nan@2") == "stall+state_nan"


def test_a_bad_fault_name_is_a_one_line_cli_error(tmp_path):
    import subprocess
    import sys

    command = [sys.executable, "-m", "csqp.cli", "campaign", "run", str(tmp_path), "--faults", "none,quake"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 2 and result.stderr.strip().splitlines() == [
        f"csqp: --faults: unknown fault 'quake' (valid: all, {', '.join(KINDS)})"]


def _log(status: list[str], fallback: list[str]) -> dict:
    return {"t_mpc": 0.01 * np.arange(len(status)), "status": np.array(status), "fallback": np.array(fallback)}


def test_status_recovery_waits_for_ten_clean_steps_after_the_fault():
    status = ["converged"] * 5 + ["bad_input"] * 3 + ["max_iter"] * 2 + ["qp_failed"] + ["converged"] * 12
    fallback = [""] * 5 + ["previous_plan"] * 3 + [""] * 15
    recovered = status_recovery(_log(status, fallback), end=0.08)
    assert recovered == pytest.approx(0.03)  # steps 8, 9 good, 10 failed: from step 11 on
    assert status_recovery(_log(status[:15], fallback[:15]), end=0.08) is None  # not 10 clean steps before the end


def test_tracking_recovery_is_the_last_time_outside_the_reference_envelope():
    reference = [0.3, 0.2, 0.1, 0.05, 0.02, 0.01, 0.01, 0.01]
    series = [0.3, 0.2, 0.15, 0.12, 0.04, 0.01, 0.015, 0.01]  # above reference + 1 cm at samples 2, 3, 4
    assert tracking_recovery(series, reference, end=0.15) == pytest.approx(5 * SAMPLE_PERIOD - 0.15)
    assert tracking_recovery(reference, reference, end=0.15) == 0.0
    assert tracking_recovery(series[:5], reference[:5], end=0.15) is None  # still outside at the end


def test_fault_tasks_have_their_own_ids_and_carry_the_schedule(tmp_path):
    from csqp.campaign.runner import plan_tasks
    from csqp.campaign.scenes import generate
    from csqp.campaign.spec import load_spec
    from csqp.campaign.tasks import _request

    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(SMALL_SPEC))
    generate(load_spec(spec), 1, 3, tmp_path / "c")
    fixed = "state_nan@4.2:0.2"
    tasks, _ = plan_tasks(tmp_path / "c", methods("csqp"), [None], None, faults=["none", fixed, "state_nan"])
    drawn = scene_schedule("state_nan", tasks[0].scene_sha256)
    assert [t.faults for t in tasks] == ["", fixed, drawn] and drawn != fixed
    assert tasks[1].task_id == tasks[0].task_id + f"/faults={fixed}"
    assert _request(tasks[2], methods("csqp")[0]).faults == drawn
    again, _ = plan_tasks(tmp_path / "c", methods("csqp"), [None], None, faults=["state_nan"])
    assert again[0].task_id == tasks[2].task_id  # the same draw on a rerun: resumable


def test_schedules_are_drawn_per_scene_within_each_kinds_ranges():
    scenes = [hashlib.sha256(str(i).encode()).hexdigest() for i in range(40)]
    for kind, draw in DRAWS.items():
        faults = [parse_faults(scene_schedule(kind, sha))[0] for sha in scenes]
        assert all(f.kind == kind and START_RANGE[0] <= f.start <= START_RANGE[1] for f in faults)
        assert all(draw.duration[0] <= f.duration <= draw.duration[1] + 1e-3 for f in faults)
        if draw.value:
            assert all(draw.value[0] - 1e-3 <= f.value <= draw.value[1] + 1e-3 for f in faults)
        assert len({(f.start, f.duration) for f in faults}) == len(scenes)  # a different schedule per scene
    assert scene_schedule("state_nan", scenes[0]) != scene_schedule("state_stale", scenes[0]).replace("state_stale", "state_nan")


@pytest.fixture(scope="module")
def fault_campaign(tmp_path_factory) -> Path:
    from csqp.campaign.runner import run_campaign
    from csqp.campaign.scenes import generate
    from csqp.campaign.spec import load_spec

    root = tmp_path_factory.mktemp("faults")
    (root / "spec.json").write_text(json.dumps(SMALL_SPEC))
    generate(load_spec(root / "spec.json"), 2, 3, root / "c")
    faults = ["", "state_nan@0.3:0.1", "torque_limit@0.3:0.2=0.3"]
    tally = run_campaign(root / "c", methods("csqp"), duration=0.9, workers=1, faults=faults)
    assert tally.done == 6 and tally.failed == 0
    return root / "c"


def test_a_two_scene_fault_campaign_measures_every_run(fault_campaign, tmp_path):
    from csqp.campaign.store import ResultsStore

    rows = ResultsStore(fault_campaign).rows()
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows)
    for row in rows:
        assert row["nan_torque_samples"] == 0 and 0 < row["max_torque_ratio"] <= 1 + 1e-12
        assert len(row["hand_error_series"]) == 9
        assert (row["fault_window"] is None) == (row["faults"] == "")
    state_nan = [r for r in rows if r["faults"].startswith("state_nan")]
    assert all(r["fault_window"] == pytest.approx([0.3, 0.4]) and r["dead_reckoned"] == 10 and
               not any(r["fallbacks"].values()) for r in state_nan)  # bridged by the estimate
    table = fault_table(rows)
    assert [e["fault"] for e in table] == ["none", "state_nan", "torque_limit"]
    assert all(e["runs"] == 2 and e["nan_torque_runs"] == 0 for e in table)
    assert table[1]["safe_response"] and not table[2]["safe_response"]
    text = write_fault_table(fault_campaign, tmp_path)
    assert text == (tmp_path / "faults.md").read_text() == markdown(table)
    assert json.loads((tmp_path / "faults.json").read_text()) == json.loads(json.dumps(table))
    assert "| state_nan | `state_nan@0.3:0.1` |" in text
