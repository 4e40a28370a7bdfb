"""Logs, summary numbers, plots and the offline animation, on small synthetic runs."""

from __future__ import annotations

import base64
import dataclasses
import json
import re

import numpy as np
import pinocchio as pin
import pytest
import umsgpack

from csqp import report
from csqp.sim import Simulator, obstacle_poses_at


@pytest.fixture(scope="module")
def short(scenario):
    """The scenario with its goal schedule shrunk 1000x: A on [0, 4) ms, B on [4, 8), A on [8, 12]."""
    simulation = dataclasses.replace(scenario.simulation, duration=0.012, switch_period=0.004)
    return dataclasses.replace(scenario, simulation=simulation)


def synthetic_log(scenario, robot) -> dict:
    """13 samples at 1 ms and 101 MPC steps with numbers that can be checked by hand."""
    A, B = scenario.goal("A").q_ik, scenario.goal("B").q_ik
    T, n_caps, n_obs = 13, len(robot.capsules), len(scenario.obstacles)
    q = np.array([A] * 5 + [B] * 4 + [A] * 3 + [B])  # the last segment ends at B instead of A
    distances = np.ones((T, n_caps, n_obs))
    distances[:, 0, 0] = [0.2, 0.1, 0.04, 0.03, 0.06, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2]
    distances[:, 1, 0] = [0.2, 0.2, 0.2, 0.045, 0.01, 0.049, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2]
    distances[6, 5, 2] = -0.01  # a pair the MPC did not constrain touches
    poses = np.broadcast_to(obstacle_poses_at(scenario.obstacles, 0.0), (T, n_obs, 12)).copy()
    return {
        "t": 1e-3 * np.arange(T),
        "q": q,
        "v": np.zeros((T, robot.nv)),
        "tau": np.zeros((T, robot.nv)),
        "obstacle_poses": poses,
        "true_distances": distances,
        "t_mpc": 1e-4 * np.arange(101),
        "solve_time": 1e-3 * np.arange(1, 102),  # 1 .. 101 ms
        "status": ["converged"] * 90 + ["max_iter"] * 11,
        "sqp_iterations": np.full(101, 2),
        "qp_iterations": np.full(101, 30),
        "kkt": np.full(101, 1e-5),
        "goal_index": np.zeros(101, dtype=int),
    }


PAIRS = [(0, 0), (1, 0)]
EPS = 0.05


def test_summary_numbers(short, robot):
    summary = report.summarize(synthetic_log(short, robot), short, robot, PAIRS, EPS)
    json.dumps(summary)  # plain Python types only, for summary.json
    assert summary["solve_time_ms"] == pytest.approx({"mean": 51, "p50": 51, "p95": 96, "p99": 100, "max": 101})
    assert summary["steps_over_budget"] == 91  # 11 .. 101 ms exceed 10 ms
    assert summary["status_counts"] == {"converged": 90, "max_iter": 11}
    left, right = summary["pairs"]
    assert (left["capsule"], left["obstacle"]) == ("leftfinger_cap", "sphere_table")
    assert left["min_distance"] == pytest.approx(0.03) and left["time_below_eps_ms"] == pytest.approx(2)
    assert right["min_distance"] == pytest.approx(0.01) and right["time_below_eps_ms"] == pytest.approx(3)
    assert summary["time_below_eps_ms"] == pytest.approx(4)  # samples 2, 3, 4, 5 have some pair < eps
    assert summary["min_distance_selected"] == pytest.approx(0.01)
    assert summary["max_eps_violation"] == pytest.approx(0.04)
    assert summary["min_distance_all"] == pytest.approx(-0.01)
    assert summary["min_distance_all_pair"] == ["link6_cap", "sphere_back_right"]
    assert summary["collided"] is True

    first, second, third = summary["goals"]
    assert [g["goal"] for g in summary["goals"]] == ["A", "B", "A"]
    assert [g["t_eval"] for g in summary["goals"]] == pytest.approx([0.004, 0.008, 0.012])
    assert all(g["complete"] for g in summary["goals"])
    for reached in (first, second):  # q_ik is an exact IK solution of the goal
        assert reached["reached"] and reached["position_error"] < 1e-3 and reached["rotation_error"] < 1e-3
    assert not third["reached"] and third["position_error"] == pytest.approx(0.7, abs=1e-3)  # |A - B| = 0.7 m
    assert summary["success"] is False


def test_success_needs_goals_and_no_contact(short, robot):
    log = synthetic_log(short, robot)
    log["q"][-1] = short.goal("A").q_ik
    log["true_distances"][6, 5, 2] = 0.3
    assert report.summarize(log, short, robot, PAIRS, EPS)["success"] is True
    log["true_distances"][6, 5, 2] = -1e-4
    assert report.summarize(log, short, robot, PAIRS, EPS)["success"] is False
    truncated = {key: value[:10] if key in report.SAMPLE_FIELDS else value for key, value in log.items()}
    truncated["true_distances"] = np.abs(truncated["true_distances"])
    summary = report.summarize(truncated, short, robot, PAIRS, EPS)  # stops at 9 ms, inside segment 3
    assert summary["goals"][2]["complete"] is False and summary["success"] is False


def test_first_interval_compares_the_plan_with_what_the_plant_did():
    """Per MPC step: planned clearance minus the true minimum over the period that followed."""
    t = np.arange(0.0, 0.03, 0.001)  # 30 samples, 3 MPC steps of 10 ms
    true_min = np.full(t.size, 0.06)
    true_min[12] = 0.049  # the second period dips 1.1 cm under its plan of 6 cm
    log = {"t": t, "t_mpc": np.array([0.0, 0.01, 0.02]), "planned_clearance": np.array([0.05, 0.06, np.nan])}
    result = report._first_interval(log, true_min, 0.01)
    assert result["steps"] == 2 and result["steps_short_by_1mm"] == 1
    assert result["max_shortfall_m"] == pytest.approx(0.011)
    assert report._first_interval({**log, "planned_clearance": np.full(3, np.nan)}, true_min, 0.01) is None


def test_goal_segments(scenario):
    assert report.goal_segments(scenario.simulation) == [("A", 0.0, 4.0), ("B", 4.0, 8.0), ("A", 8.0, 12.0)]


def test_time_to_reach_is_the_first_sample_within_tolerance(scenario, robot):
    """A synthetic log: the hand jumps to goal A at 1.2 s, to B at 5.5 s, and never returns to A."""
    t = np.arange(0, 12000) * 1e-3
    q = np.tile(scenario.q0, (t.size, 1))
    q[(t >= 1.2) & (t < 4.0)] = scenario.goal("A").q_ik
    q[t >= 5.5] = scenario.goal("B").q_ik
    assert report.time_to_reach({"t": t, "q": q}, scenario, robot) == [pytest.approx(1.2), pytest.approx(1.5), None]


def test_log_roundtrip_and_checks(short, robot, tmp_path):
    log = synthetic_log(short, robot)
    report.save_log(tmp_path / "log.npz", log)
    loaded = report.load_log(tmp_path / "log.npz")
    assert set(loaded) == set(log)
    for key, value in log.items():
        np.testing.assert_array_equal(loaded[key], np.asarray(value))
    assert loaded["status"].dtype.kind == "U"
    with pytest.raises(ValueError, match="missing"):
        report.save_log(tmp_path / "bad.npz", {k: v for k, v in log.items() if k != "kkt"})
    with pytest.raises(ValueError, match="same length"):
        report.save_log(tmp_path / "bad.npz", {**log, "q": log["q"][:-1]})


def test_plots_written(short, robot, tmp_path):
    paths = report.plot_all(synthetic_log(short, robot), short, robot, PAIRS, EPS, tmp_path / "plots")
    assert sorted(p.name for p in paths) == ["distances.png", "ee_path.png", "goal_distance.png", "solve_time.png"]
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def _simulated_log(scenario, robot, seconds: float) -> dict:
    """A short moving-obstacle run under gravity compensation plus a joint-1 swing."""
    sim, data = Simulator(robot, scenario, "moving_obstacle"), robot.model.createData()
    rows = {key: [] for key in report.SAMPLE_FIELDS}
    for k in range(round(seconds / sim.dt) + 1):
        tau = pin.rnea(robot.model, data, sim.q, sim.v, np.zeros(robot.nv)) + np.r_[5.0, np.zeros(robot.nv - 1)]
        for key, value in zip(rows, (sim.t, sim.q, sim.v, tau, sim.obstacle_poses(), sim.true_distances())):
            rows[key].append(value)
        sim.step(tau)
    return {key: np.array(value) for key, value in rows.items()}


def _commands(html: str) -> list[dict]:
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [umsgpack.unpackb(base64.b64decode(blob)) for blob in blobs]


def test_animation_is_self_contained(scenario, robot, tmp_path):
    log = _simulated_log(scenario, robot, 1.0)
    path = report.write_animation(log, robot, scenario, tmp_path / "anim.html", fps=25)
    html = path.read_text()
    assert "new MeshCat.Viewer" in html and "<script src" not in html  # viewer code inlined
    commands = _commands(html)
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    assert {f"/meshcat/robot/{c.name}/part0" for c in robot.capsules} <= objects
    assert {f"/meshcat/obstacles/{o.name}/part0" for o in scenario.obstacles} <= objects
    (animation,) = [c for c in commands if c["type"] == "set_animation"]
    clips = {a["path"]: a["clip"] for a in animation["animations"]}
    assert {f"/meshcat/robot/{c.name}" for c in robot.capsules} <= set(clips)
    sphere = {t["name"]: t["keys"] for t in clips["/meshcat/obstacles/sphere_table"]["tracks"]}
    assert len(sphere[".position"]) == 26  # 0 .. 1 s at 25 fps
    for key in (0, 25):  # the frames replay the logged obstacle motion at real time
        assert sphere[".position"][key]["time"] == key  # meshcat keys count frames of the clip's fps
        np.testing.assert_allclose(sphere[".position"][key]["value"], log["obstacle_poses"][40 * key, 0, :3])
    hand = {t["name"]: t["keys"] for t in clips["/meshcat/robot/hand_cap"]["tracks"]}
    assert not np.allclose(hand[".position"][0]["value"], hand[".position"][-1]["value"])  # the arm moved
