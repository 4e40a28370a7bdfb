"""csqp campaign: deterministic scene generation, the Ray runner end to end (local Ray, 2 CPUs),
resume after an interruption, failed tasks as rows, the results store and the report."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from csqp.campaign.methods import method, methods
from csqp.campaign.report import histogram_quantile, write_report
from csqp.campaign.scenes import VARIANT, generate
from csqp.campaign.spec import SpecError, load_spec
from csqp.campaign.store import ResultsStore
from csqp.campaign.tasks import SOLVE_BINS_MS, solver_key
from csqp.motion import motion_center
from csqp.robot import load_robot
from csqp.scenario import load
from csqp.sim import Simulator


# one sphere per scene and no self-collision rows keep every generated solver small (K = 12): fast builds for CI
SMALL_SPEC = {"obstacles": {"count": [1, 1], "shapes": {"sphere": 1.0}}, "push": {"probability": 0.5}, "self_collision_pairs": 0}
SHORT = 0.6  # simulated seconds per task in the runner tests


def _spec_file(tmp_path: Path, spec: dict) -> Path:
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    return path


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    """Four small scenes, generated once for the runner tests."""
    root = tmp_path_factory.mktemp("campaign")
    generate(load_spec(_spec_file(root, SMALL_SPEC)), 4, 3, root / "c")
    return root / "c"


def _campaign_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "csqp.cli", "campaign", *args]


# -- generation ---------------------------------------------------------------------------------


def test_generation_is_byte_identical_per_seed_and_prefix_stable(tmp_path):
    spec = load_spec()
    generate(spec, 3, 11, tmp_path / "a")
    generate(spec, 3, 11, tmp_path / "b")
    generate(spec, 2, 11, tmp_path / "prefix")
    generate(spec, 2, 12, tmp_path / "other")
    for name in ("scene_0000.json", "scene_0001.json", "scene_0002.json"):
        assert (tmp_path / "a" / "scenes" / name).read_bytes() == (tmp_path / "b" / "scenes" / name).read_bytes()
    assert (tmp_path / "a" / "manifest.json").read_bytes() == (tmp_path / "b" / "manifest.json").read_bytes()
    for name in ("scene_0000.json", "scene_0001.json"):  # scene i does not depend on how many are drawn
        assert (tmp_path / "a" / "scenes" / name).read_bytes() == (tmp_path / "prefix" / "scenes" / name).read_bytes()
    assert (tmp_path / "a" / "scenes" / "scene_0000.json").read_bytes() != (tmp_path / "other" / "scenes" / "scene_0000.json").read_bytes()


def test_generated_scenes_load_and_their_start_and_goals_clear_the_margin(tmp_path):
    spec = load_spec()
    draws = generate(spec, 4, 5, tmp_path)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["draws"] == draws.draws == 4 + sum(manifest["rejected"].values())
    margin = spec["eps"] + spec["clearance"]
    for path in draws.scenes:
        scenario = load(path)
        assert VARIANT in scenario.variants
        assert scenario.default_K == len(scenario.robot_capsules) * len(scenario.obstacles)  # every pair constrained
        assert 1 <= len(scenario.obstacles) <= 3 and scenario.ocp.eps == spec["eps"]
        robot = load_robot(scenario)
        sim = Simulator(robot, scenario, VARIANT)  # an independent oracle: the plant's own coal distances
        assert sim.true_distances().min() >= margin
        assert scenario.self_collision.pairs == len(sim.self_pairs) > 0  # the arm is kept from every pair the plant checks
        assert scenario.self_collision.safety == "nodes"  # the default spec's real-time form
        for goal in scenario.goals:
            sim.reset(goal.q_ik, np.zeros(robot.nv))
            assert sim.true_distances().min() >= margin
            data = robot.model.createData()
            pin.framesForwardKinematics(robot.model, data, goal.q_ik)
            placement = data.oMf[robot.model.getFrameId(goal.frame)]
            assert np.linalg.norm(placement.translation - goal.translation) < 1e-5  # q_ik reaches the goal


def test_moving_obstacles_respect_the_speed_limit(tmp_path):
    spec = load_spec(_spec_file(tmp_path, {"obstacles": {"motions": {"sinusoid": 1.0, "crossing": 1.0}}}))
    draws = generate(spec, 3, 2, tmp_path / "c")
    for path in draws.scenes:
        scenario = load(path).with_variant(VARIANT)
        for obstacle in scenario.obstacles:
            t = np.arange(0.0, scenario.simulation.duration, 1e-3)
            centers = np.array([motion_center(obstacle.motion, obstacle.center, s) for s in t])
            speed = np.linalg.norm(np.diff(centers, axis=0), axis=1) / 1e-3
            assert speed.max() <= spec["obstacles"]["max_speed"] * 1.001


def test_spec_errors_name_the_key(tmp_path):
    with pytest.raises(SpecError, match="obstacles.colour: unknown key"):
        load_spec(_spec_file(tmp_path, {"obstacles": {"colour": "red"}}))
    with pytest.raises(SpecError, match=r"obstacles.sphere.radius: low 0.3 > high 0.1"):
        load_spec(_spec_file(tmp_path, {"obstacles": {"sphere": {"radius": [0.3, 0.1]}}}))
    with pytest.raises(SpecError, match=r"obstacles.shapes.cone: unknown option"):
        load_spec(_spec_file(tmp_path, {"obstacles": {"shapes": {"cone": 1.0}}}))
    with pytest.raises(SpecError, match="self_collision_pairs: expected"):
        load_spec(_spec_file(tmp_path, {"self_collision_pairs": -1}))
    with pytest.raises(SpecError, match="self_collision_safety: expected"):
        load_spec(_spec_file(tmp_path, {"self_collision_safety": "between"}))
    with pytest.raises(SpecError, match="no such spec file"):
        load_spec(tmp_path / "missing.json")


def test_impossible_specs_report_their_rejections_instead_of_clipping(tmp_path):
    spec = load_spec(_spec_file(tmp_path, {"clearance": 5.0, "max_draws_per_scene": 5}))
    with pytest.raises(ValueError, match=r"no accepted draw in 5 tries .*within_margin"):
        generate(spec, 1, 0, tmp_path / "c")


# -- methods, store, report helpers ---------------------------------------------------------------


def test_method_names():
    assert method("csqp-penalty-100").penalty == 100.0
    assert method("csqp").safety == "swept" and method("csqp-nodes").safety == "nodes"
    assert method("csqp-nodes-predicted").predictor == "velocity" and method("csqp-penalty-10").safety == "nodes"
    assert [m.name for m in methods("csqp, csqp-nodes,csqp")] == ["csqp", "csqp-nodes"]
    assert method("csqp-qn").hessian == "quasi-newton" and "--hessian quasi-newton" in method("csqp-qn").simulate_flags()
    assert method("csqp").hessian == "gauss-newton" and "--hessian" not in method("csqp").simulate_flags()
    with pytest.raises(ValueError, match="unknown campaign method 'csqp-fast'"):
        method("csqp-fast")
    with pytest.raises(ValueError, match="unknown campaign method"):
        method("csqp-penalty-0")


def test_latency_tasks_are_apart_and_replay_in_latency_mode(campaign):
    """--latency: its tasks have their own ids (so they neither skip nor overwrite the others), carry
    the flag into the closed loop, and the report's replay command runs in the same mode."""
    from csqp.campaign.report import replay_command
    from csqp.campaign.runner import plan_tasks
    from csqp.campaign.tasks import _request

    plain, _ = plan_tasks(campaign, methods("csqp"), [None], None, limit=1)
    honest, _ = plan_tasks(campaign, methods("csqp"), [None], None, limit=1, latency=True)
    assert honest[0].task_id == plain[0].task_id + "/latency" and honest[0].latency and not plain[0].latency
    assert _request(honest[0], method("csqp")).latency and not _request(plain[0], method("csqp")).latency
    assert _request(plain[0], method("csqp-qn")).hessian == "quasi-newton"  # a runtime setting: solver_key ignores it
    assert solver_key(plain[0]) == solver_key(dataclasses.replace(plain[0], method="csqp-qn"))
    assert "--latency" in replay_command(campaign, honest[0].header())
    assert "--latency" not in replay_command(campaign, plain[0].header())


def test_store_ignores_a_line_cut_by_a_crash_and_keeps_the_last_row_per_task(tmp_path):
    store = ResultsStore(tmp_path)
    store.append({"task_id": "a", "status": "error"})
    with store.path.open("a") as handle:
        handle.write('{"task_id": "b", "stat')  # a crash mid-write
    store.append({"task_id": "a", "status": "ok"})
    store.append({"task_id": "c", "status": "ok"})
    rows = store.rows()
    assert [(r["task_id"], r["status"]) for r in rows] == [("a", "ok"), ("c", "ok")]
    assert store.damaged_lines == 1 and store.finished() == {"a", "c"}


def test_histogram_quantile_matches_numpy_within_a_bin():
    samples = np.random.default_rng(0).lognormal(mean=-0.5, sigma=1.0, size=20000)
    counts = np.histogram(samples, SOLVE_BINS_MS)[0]
    for q in (0.5, 0.9, 0.99):
        assert histogram_quantile(counts, q) == pytest.approx(np.quantile(samples, q), rel=0.1)


# -- the runner on a local Ray --------------------------------------------------------------------


def test_campaign_end_to_end_on_a_local_ray(campaign, tmp_path):
    from csqp.campaign.runner import run_campaign

    tally = run_campaign(campaign, methods("csqp,csqp-nodes"), duration=SHORT, workers=2)
    assert tally.done == 8 and tally.failed == 0
    rows = ResultsStore(campaign).rows()
    assert len(rows) == 8 and {r["status"] for r in rows} == {"ok"}
    for row in rows:
        assert row["mpc_steps"] == round(SHORT / 0.01) and row["solver_id"].startswith("scene_")
        assert set(row["min_distance_by_obstacle_kind"]) == {"sphere"} and len(row["min_distance_by_capsule"]) == 12
        assert row["min_distance"] == min(row["min_distance_by_capsule"].values())
        assert sum(row["solve_histogram"]) == row["mpc_steps"]
    # one generated solver per scene and safety form (csqp: swept rows, csqp-nodes: node rows)
    by_scene = {}
    for row in rows:
        by_scene.setdefault(row["scene"], set()).add(row["solver_id"])
    assert all(len(ids) == 2 for ids in by_scene.values())
    runs = [json.loads(line) for line in (campaign / "runs.jsonl").read_text().splitlines()]
    assert runs[-1]["cpus"] == 2 and runs[-1]["tasks"] == 8 and runs[-1]["build"]["solvers"] == 8
    again = run_campaign(campaign, methods("csqp,csqp-nodes"), duration=SHORT, workers=2)  # everything finished: nothing runs
    assert again.done == 0 and again.skipped_finished == 8
    report = write_report(campaign, tmp_path / "report")
    text = report.read_text()
    assert "| csqp | scene | 4 / 4 |" in text and "| csqp-nodes | scene | 4 / 4 |" in text
    assert f"csqp simulate {campaign / 'scenes'}" in text and "--variant campaign" in text
    for name in ("min_distance_cdf.png", "time_below_eps.png", "solve_time_cdf.png"):
        assert (tmp_path / "report" / name).stat().st_size > 1000


def test_an_interrupted_campaign_resumes_without_duplicates(campaign, tmp_path):
    directory = tmp_path / "resume"
    (directory / "scenes").mkdir(parents=True)
    for path in sorted((campaign / "scenes").glob("*.json")):
        (directory / "scenes" / path.name).write_bytes(path.read_bytes())  # solvers already in the cache
    command = _campaign_command("run", str(directory), "--methods", "csqp", "--workers", "1", "--duration", "6")  # long enough to interrupt
    # a child inherits an ignored SIGINT (something earlier in a full test session may set it, as a
    # background shell does): restore the default so that Python raises KeyboardInterrupt in it
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    results = directory / "results.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and process.poll() is None:
        if results.is_file() and len(results.read_text().splitlines()) >= 2:
            process.send_signal(signal.SIGINT)
            break
        time.sleep(0.05)
    process.communicate(timeout=120)
    assert process.returncode == 130, "interrupted run should exit 130"
    first = [json.loads(line) for line in results.read_text().splitlines()]
    assert 2 <= len(first) < 4
    finished = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert finished.returncode == 0, finished.stderr
    assert f"{len(first)} already finished" in finished.stdout
    ids = [json.loads(line)["task_id"] for line in results.read_text().splitlines()]
    assert len(ids) == 4 and len(set(ids)) == 4


def test_failing_and_malformed_scenes_are_rows_with_their_error(campaign, tmp_path):
    from csqp.campaign.runner import run_campaign

    directory = tmp_path / "bad"
    (directory / "scenes").mkdir(parents=True)
    good = json.loads((campaign / "scenes" / "scene_0000.json").read_text())
    raising = json.loads(json.dumps(good))
    raising["robot_capsules"][0]["frame"] = "no_such_frame"  # valid schema; the worker's robot model rejects it
    (directory / "scenes" / "raises.json").write_text(json.dumps(raising))
    malformed = json.loads(json.dumps(good))
    malformed["obstacles"][0]["radius"] = -0.1
    (directory / "scenes" / "malformed.json").write_text(json.dumps(malformed))
    tally = run_campaign(directory, methods("csqp"), duration=SHORT, workers=2)
    assert tally.done == 2 and tally.failed == 2
    rows = {r["scene"]: r for r in ResultsStore(directory).rows()}
    assert rows["raises.json"]["status"] == "error" and "no_such_frame" in rows["raises.json"]["error"]
    assert rows["malformed.json"]["status"] == "error"
    assert "malformed.json" in rows["malformed.json"]["error"] and "obstacles[0].radius" in rows["malformed.json"]["error"]
    assert "Tasks without a result" in write_report(directory).read_text()


def test_cli_errors_are_one_line(tmp_path):
    result = subprocess.run(_campaign_command("run", str(tmp_path / "nowhere")), capture_output=True, text=True)
    assert result.returncode == 2 and "no scenes/*.json" in result.stderr and "Traceback" not in result.stderr
    result = subprocess.run(_campaign_command("run", str(tmp_path), "--methods", "csqp-fast"), capture_output=True, text=True)
    assert result.returncode == 2 and "unknown campaign method" in result.stderr
    result = subprocess.run(_campaign_command("generate", "--n", "1", "--spec", str(tmp_path / "x.json"), "-o", str(tmp_path)),
                            capture_output=True, text=True)  # fmt: skip
    assert result.returncode == 2 and "no such spec file" in result.stderr


def _row(scene: str, method_name: str, min_distance: float) -> dict:
    histogram = [0] * (len(SOLVE_BINS_MS) - 1)
    histogram[20] = 10
    return {"task_id": f"{scene}/{method_name}", "scene": f"{scene}.json", "scene_sha256": scene, "method": method_name, "eps": None,
            "duration": None, "variant": VARIANT, "csqp_commit": "test", "status": "ok", "min_distance": min_distance,
            "min_distance_pair": ["hand_cap", "obstacle_0"], "eps_used": 0.05, "time_below_eps_ms": 10.0 * (min_distance < 0.05),
            "collided": min_distance < 0, "success": True, "mpc_steps": 10, "solve_ms": {"mean": 0.5, "max": 1.0},
            "solve_histogram": histogram, "steps_over_budget": 0, "fallbacks": {"previous_plan": 0}}  # fmt: skip


def test_report_pairs_methods_that_ran_on_different_scene_sets(tmp_path):
    store = ResultsStore(tmp_path)
    for row in (_row("s1", "csqp", 0.04), _row("s2", "csqp", 0.045), _row("s1", "csqp-nodes", 0.051)):
        store.append(row)
    text = write_report(tmp_path).read_text()
    assert "| csqp | scene | 2 / 2 | 0 | 2 | 4.00 cm |" in text
    paired = text.split("Paired, on the 1 scenes every method ran:")[1]
    assert "| csqp | scene | 1 / 1 | 0 | 1 | 4.00 cm |" in paired and "| csqp-nodes | scene | 1 / 1 | 0 | 0 | 5.10 cm |" in paired


def test_scenes_of_a_base_with_its_own_urdf_load_from_their_directory(tmp_path):
    """A base scenario naming its URDF relative to itself: the scenes, written elsewhere, still find it."""
    from csqp.robot_source import catalog_files
    from csqp.scenario import resolve

    base_dir = tmp_path / "base"
    base_dir.mkdir()
    urdf, _ = catalog_files("panda")
    (base_dir / "arm.urdf").write_text(urdf.read_text())
    data = json.loads(resolve("panda_sphere").read_text())
    data["robot"].update(source="urdf", urdf="arm.urdf")
    del data["robot"]["example_robot_data_name"]
    (base_dir / "base.json").write_text(json.dumps(data))
    spec = load_spec()
    spec["base_scenario"] = str(base_dir / "base.json")
    generate(spec, 1, 3, tmp_path / "campaign")
    scene = load(tmp_path / "campaign" / "scenes" / "scene_0000.json")
    assert scene.robot.urdf == (base_dir / "arm.urdf").resolve() and load_robot(scene).nq == 7
