"""Closed-loop results: the log file, the summary numbers, the plots and an offline 3D animation.

Everything here reads a log and the scenario only (no solver import), so a run can be
re-summarised or re-plotted long after it finished, on a machine without the solver built.

Log layout (`log.npz`), sampled at sim_dt (1 kHz); row k holds the state at t[k], the torque
applied over [t[k], t[k] + sim_dt) and the obstacle poses / true distances at t[k]:
    t (T,), q (T, nq), v (T, nv), tau (T, nv), obstacle_poses (T, n_obs, 12),
    true_distances (T, n_capsules, n_obs), true_self_distances (T, n_self) when the plant gives them,
    mesh_distances (T / stride,) every MPC period once summarized (`mesh_clearance`)
and one row per MPC update:
    t_mpc (M,), solve_time (M,) in seconds, status (M,) strings, sqp_iterations (M,),
    qp_iterations (M,), kkt (M,), goal_index (M,) index into scenario.goals.
Extra keys are saved and loaded as they are.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pinocchio as pin

from csqp.mesh_clearance import mesh_distances
from csqp.robot import Robot, capsule_placements
from csqp.scenario import Scenario, SimulationSpec
from csqp.shapes import Shape, transform

SAMPLE_FIELDS = ("t", "q", "v", "tau", "obstacle_poses", "true_distances")
MPC_FIELDS = ("t_mpc", "solve_time", "status", "sqp_iterations", "qp_iterations", "kkt", "goal_index")

# ----------------------------------------------------------------------------------------------
# log file
# ----------------------------------------------------------------------------------------------


def save_log(path: str | Path, log: dict) -> None:
    """Write the log as a compressed npz after checking that every field is there and aligned."""
    missing = [key for key in SAMPLE_FIELDS + MPC_FIELDS if key not in log]
    if missing:
        raise ValueError(f"log is missing fields {missing}")
    arrays = {key: np.asarray(value) for key, value in log.items()}
    arrays["status"] = np.asarray([str(s) for s in log["status"]], dtype=str)
    for fields in (SAMPLE_FIELDS, MPC_FIELDS):
        lengths = {key: len(arrays[key]) for key in fields}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"log fields {list(fields)} must have the same length, got {lengths}")
    if arrays["obstacle_poses"].ndim != 3 or arrays["obstacle_poses"].shape[2] != 12:
        raise ValueError(f"obstacle_poses must have shape (T, n_obs, 12), got {arrays['obstacle_poses'].shape}")
    if arrays["true_distances"].ndim != 3:
        raise ValueError(f"true_distances must have shape (T, n_caps, n_obs), got {arrays['true_distances'].shape}")
    np.savez_compressed(path, **arrays)


def load_log(path: str | Path) -> dict[str, np.ndarray]:
    """Read a log written by `save_log` (no pickles)."""
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


# ----------------------------------------------------------------------------------------------
# derived quantities
# ----------------------------------------------------------------------------------------------


def goal_segments(simulation: SimulationSpec) -> list[tuple[str, float, float]]:
    """(goal name, t_start, t_end) of each segment: the sequence repeats every switch_period."""
    count = math.ceil(simulation.duration / simulation.switch_period - 1e-9)
    sequence, period = simulation.goal_sequence, simulation.switch_period
    return [
        (sequence[k % len(sequence)], k * period, min((k + 1) * period, simulation.duration)) for k in range(count)
    ]


def ee_poses(robot: Robot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """End-effector positions (T, 3) and rotations (T, 3, 3) for the logged configurations."""
    data = robot.model.createData()
    positions, rotations = np.zeros((len(q), 3)), np.zeros((len(q), 3, 3))
    for k, qk in enumerate(q):
        pin.forwardKinematics(robot.model, data, qk)
        placement = pin.updateFramePlacement(robot.model, data, robot.ee_frame_id)
        positions[k], rotations[k] = placement.translation, placement.rotation
    return positions, rotations


def time_to_reach(log: dict, scenario: Scenario, robot: Robot, tolerance: float | None = None) -> list[float | None]:
    """Per goal segment, seconds from its start until the hand is first within `tolerance` (default:
    the scenario's success tolerance) of that segment's goal; None if it never is."""
    tolerance = scenario.simulation.success_position_tol if tolerance is None else tolerance
    t = np.asarray(log["t"], dtype=float)
    positions, _ = ee_poses(robot, np.asarray(log["q"], dtype=float))
    times = []
    for name, start, end in goal_segments(scenario.simulation):
        close = (t >= start - 1e-9) & (t <= end + 1e-9) & (np.linalg.norm(positions - scenario.goal(name).translation, axis=1) < tolerance)
        first = np.flatnonzero(close)
        times.append(float(t[first[0]] - start) if first.size else None)
    return times


def _stats_ms(seconds: np.ndarray) -> dict[str, float] | None:
    if seconds.size == 0:
        return None
    ms = 1e3 * seconds.astype(float)
    return {
        "mean": float(ms.mean()),
        "p50": float(np.percentile(ms, 50)),
        "p95": float(np.percentile(ms, 95)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
    }


def _goal_row(scenario: Scenario, robot: Robot, t: np.ndarray, q, name: str, t_start: float, t_end: float) -> dict:
    """Goal error at the segment's last sample (t <= t_end: what that segment's control produced)."""
    goal, simulation = scenario.goal(name), scenario.simulation
    row = {"goal": name, "t_start": t_start, "t_end": t_end, "t_eval": None, "complete": False}
    inside = np.flatnonzero((t >= t_start - 1e-9) & (t <= t_end + 1e-9))
    if inside.size == 0:  # the run stopped before this segment
        return {**row, "position_error": None, "rotation_error": None, "reached": False}
    k = inside[-1]
    positions, rotations = ee_poses(robot, np.asarray(q[k : k + 1], dtype=float))
    position_error = float(np.linalg.norm(positions[0] - goal.translation))
    rotation_error = float(np.linalg.norm(pin.log3(goal.rotation.T @ rotations[0])))
    return {
        **row,
        "t_eval": float(t[k]),
        "complete": bool(t[k] >= t_end - 1.5 * simulation.sim_dt),
        "position_error": position_error,
        "rotation_error": rotation_error,
        "reached": bool(
            position_error < simulation.success_position_tol and rotation_error < simulation.success_rotation_tol
        ),
    }


def _first_interval(log: dict, true_min: np.ndarray, period: float) -> dict | None:
    """The plan against the plant: per MPC step, the clearance its first interval promises
    (StepRecord.planned_clearance) minus the true minimum over the period the plant then ran
    (constrained pairs); > 0 means the plant came closer than planned (model-plant mismatch)."""
    planned = np.asarray(log.get("planned_clearance", []), dtype=float)
    if not planned.size or not np.any(np.isfinite(planned)):
        return None
    t, t_mpc = np.asarray(log["t"], dtype=float), np.asarray(log["t_mpc"], dtype=float)
    start = np.searchsorted(t, t_mpc - 1e-9)
    stop = np.searchsorted(t, t_mpc + period - 1e-9)
    shortfall = np.array([p - true_min[a:b].min() if np.isfinite(p) and b > a else np.nan for p, a, b in zip(planned, start, stop)])
    valid = shortfall[np.isfinite(shortfall)]
    return {
        "steps": int(valid.size),
        "max_shortfall_m": float(valid.max()),
        "p99_shortfall_m": float(np.percentile(valid, 99)),
        "steps_short_by_1mm": int(np.count_nonzero(valid > 1e-3)),
    }


def _mesh_stride(scenario: Scenario) -> int:
    return max(1, round(scenario.simulation.mpc_period / scenario.simulation.sim_dt))


def mesh_clearance(log: dict, scenario: Scenario, robot: Robot) -> np.ndarray:
    """The URDF collision geometry's distance to the obstacles every MPC period (csqp.mesh_clearance),
    computed once and kept in the log (`mesh_distances`, saved with it) for the summary and plots."""
    if "mesh_distances" not in log:
        stride = _mesh_stride(scenario)
        log["mesh_distances"] = mesh_distances(robot, scenario, np.asarray(log["q"])[::stride], np.asarray(log["obstacle_poses"])[::stride])
    return np.asarray(log["mesh_distances"])


def summarize(log: dict, scenario: Scenario, robot: Robot, pairs: list[tuple[int, int]], eps: float) -> dict:
    """The numbers of `summary.json`: timing, solver status, clearance and goal accuracy.

    `pairs` are the (capsule, obstacle) indices the MPC constrained; clearance against eps is
    judged on them, collision (distance < 0) on every capsule x obstacle. Success follows the
    scenario's rule: every goal segment completed and reached, and no true distance below 0 (of a
    capsule or of the URDF's collision geometry to an obstacle, or between two of the arm's
    non-adjacent capsules).
    """
    t = np.asarray(log["t"], dtype=float)
    distances = np.asarray(log["true_distances"], dtype=float)
    dt = scenario.simulation.sim_dt  # the log's sample period
    capsule_names = [c.name for c in robot.capsules]
    obstacle_names = [o.name for o in scenario.obstacles]
    solve_time = np.asarray(log["solve_time"], dtype=float)
    budget = scenario.simulation.mpc_period

    selected = np.stack([distances[:, i, j] for i, j in pairs], axis=1)  # (T, K)
    pair_rows = [
        {
            "capsule": capsule_names[i],
            "obstacle": obstacle_names[j],
            "min_distance": float(selected[:, k].min()),
            "time_below_eps_ms": float(1e3 * dt * np.count_nonzero(selected[:, k] < eps)),
        }
        for k, (i, j) in enumerate(pairs)
    ]
    flat_min = np.unravel_index(np.argmin(distances), distances.shape)
    goal_rows = [_goal_row(scenario, robot, t, log["q"], *seg) for seg in goal_segments(scenario.simulation)]
    self_distances = np.asarray(log.get("true_self_distances", np.zeros((t.size, 0))), dtype=float)
    self_min = float(self_distances.min()) if self_distances.size else None
    mesh_min = float(mesh_clearance(log, scenario, robot).min())
    collided = bool(distances.min() < 0 or mesh_min < 0 or (self_min is not None and self_min < 0))
    return {
        "samples": int(t.size),
        "mpc_steps": int(solve_time.size),
        "t_final": float(t[-1]),
        "solve_time_ms": _stats_ms(solve_time),
        "budget_ms": 1e3 * budget,
        "steps_over_budget": int(np.count_nonzero(solve_time > budget)),
        # latency mode (csqp.harness): measurement -> torque at the plant, and updates skipped while a solve ran on
        "latency_ms": _stats_ms(np.asarray(log["latency"])) if np.any(np.asarray(log.get("latency", [])) > 0) else None,
        "skipped_updates": int(log.get("skipped_updates", 0)),
        # goal preview (csqp.mpc): time spent after the torque on the next goal, and the busiest period
        "preview_time_ms": _stats_ms(np.asarray(log["preview_time"])) if np.any(np.asarray(log.get("preview_time", [])) > 0) else None,
        "max_compute_per_period_ms": float(1e3 * np.max(solve_time + np.asarray(log.get("preview_time", np.zeros_like(solve_time))))) if solve_time.size else None,
        "first_interval": _first_interval(log, selected.min(axis=1), scenario.simulation.mpc_period),
        "status_counts": dict(Counter(str(s) for s in log["status"])),
        "sqp_iterations_mean": float(np.mean(log["sqp_iterations"])) if solve_time.size else None,
        "qp_iterations_mean": float(np.mean(log["qp_iterations"])) if solve_time.size else None,
        "eps": float(eps),
        "pairs": pair_rows,
        "min_distance_selected": float(selected.min()),
        "time_below_eps_ms": float(1e3 * dt * np.count_nonzero((selected < eps).any(axis=1))),
        "max_eps_violation": float(max(0.0, eps - selected.min())),
        "min_distance_all": float(distances.min()),
        "min_distance_all_pair": [capsule_names[flat_min[1]], obstacle_names[flat_min[2]]],
        "min_mesh_distance": mesh_min,  # collision meshes (as convex hulls) vs obstacles, every MPC period
        # the arm against itself, over every self-collision candidate pair (constrained or not)
        "min_self_distance": self_min,
        "self_eps": scenario.self_collision.eps,
        "collided": collided,
        "goals": goal_rows,
        "success": bool(not collided and all(r["complete"] and r["reached"] for r in goal_rows)),
    }


# ----------------------------------------------------------------------------------------------
# plots (matplotlib Figure objects rendered by Agg, no pyplot state)
# ----------------------------------------------------------------------------------------------


def _shade_segments(ax, scenario: Scenario) -> None:
    """Background band per goal segment, labelled with the goal, so every time plot shows the schedule."""
    palette = ("#e8f0ff", "#fff0e0", "#eaffea", "#f4e8ff")
    colors = {goal.name: palette[k % len(palette)] for k, goal in enumerate(scenario.goals)}
    for name, t_start, t_end in goal_segments(scenario.simulation):
        ax.axvspan(t_start, t_end, color=colors[name], zorder=0)
        label_at = 0.5 * (t_start + t_end)
        ax.text(label_at, 1.0, f"goal {name}", transform=ax.get_xaxis_transform(), ha="center", va="bottom")


def _plot_distances(log: dict, scenario: Scenario, robot: Robot, pairs, eps: float):
    from matplotlib.figure import Figure

    t, distances = log["t"], log["true_distances"]
    fig = Figure(figsize=(9, 4.5), layout="constrained")
    ax = fig.add_subplot()
    _shade_segments(ax, scenario)
    selected = np.stack([distances[:, i, j] for i, j in pairs], axis=1)
    for k, (i, j) in enumerate(pairs):
        ax.plot(t, selected[:, k], lw=1, label=f"{robot.capsules[i].name} / {scenario.obstacles[j].name}")
    ax.plot(t, selected.min(axis=1), color="k", lw=2, label="min over pairs")
    ax.plot(t[::_mesh_stride(scenario)], mesh_clearance(log, scenario, robot), color="k", lw=1.2, ls=":",
            label="URDF collision meshes (MPC rate)")
    ax.axhline(eps, color="r", ls="--", label=f"eps = {eps:g} m")
    ax.axhline(0.0, color="k", lw=0.8)
    top = min(float(selected.max()) + 0.01, max(0.3, 4 * eps))  # keep the region near eps readable
    ax.set_ylim(min(0.0, float(selected.min())) - 0.01, top)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("true signed distance [m]")
    if len(pairs) <= 12:
        fig.legend(fontsize=7, loc="outside right upper")
    return fig


def _plot_solve_time(log: dict, scenario: Scenario):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 4), layout="constrained")
    ax = fig.add_subplot()
    _shade_segments(ax, scenario)
    solve_ms = 1e3 * np.asarray(log["solve_time"], dtype=float)
    ax.plot(log["t_mpc"], solve_ms, ".", ms=3, label="solve time")
    budget = 1e3 * scenario.simulation.mpc_period
    ax.axhline(budget, color="r", ls="--", label=f"{budget:g} ms budget")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("solve time per MPC step [ms]")
    ax.set_ylim(0, max(1.2 * budget, 1.05 * float(solve_ms.max(initial=0.0))))
    ax.legend(loc="upper right")
    return fig


def _plot_goal_distance(log: dict, scenario: Scenario, positions: np.ndarray):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 4), layout="constrained")
    ax = fig.add_subplot()
    _shade_segments(ax, scenario)
    for goal in scenario.goals:
        ax.plot(log["t"], np.linalg.norm(positions - goal.translation, axis=1), label=f"to goal {goal.name}")
    tol = scenario.simulation.success_position_tol
    ax.axhline(tol, color="g", ls=":", label=f"success tol {tol:g} m")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("end-effector distance to goal [m]")
    ax.legend(loc="upper right")
    return fig


def _plot_ee_path(log: dict, scenario: Scenario, positions: np.ndarray, pairs):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 6), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    ax.plot(*positions.T, lw=1.5, label="end effector")
    ax.scatter(*positions[0], color="k", s=20, label="start")
    extent = [positions]
    for goal in scenario.goals:
        ax.scatter(*goal.translation, s=60, marker="*", label=f"goal {goal.name}")
        extent.append(goal.translation[None])
    for j in sorted({j for _, j in pairs}):  # the obstacles the MPC was told about, at their start pose
        obstacle, pose = scenario.obstacles[j], log["obstacle_poses"][0, j]
        for line in obstacle.shape.outline():
            world = line @ pose[3:].reshape(3, 3, order="F").T + pose[:3]
            ax.plot(*world.T, color="r", lw=0.5, alpha=0.6)
            extent.append(world)
        ax.plot(*log["obstacle_poses"][:, j, :3].T, "r--", lw=1, label=f"{obstacle.name} centre")
    points = np.concatenate(extent)
    middle, half = 0.5 * (points.max(0) + points.min(0)), 0.5 * (points.max(0) - points.min(0)).max() + 0.02
    ax.set(xlim=(middle[0] - half, middle[0] + half), ylim=(middle[1] - half, middle[1] + half))
    ax.set(zlim=(middle[2] - half, middle[2] + half), xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")
    ax.set_box_aspect((1, 1, 1))
    ax.legend(fontsize=7, loc="upper left")
    return fig


def plot_all(
    log: dict, scenario: Scenario, robot: Robot, pairs: list[tuple[int, int]], eps: float, out_dir: str | Path
) -> list[Path]:
    """Write distances.png, solve_time.png, goal_distance.png and ee_path.png into out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    positions, _ = ee_poses(robot, np.asarray(log["q"], dtype=float))
    figures = {
        "distances.png": _plot_distances(log, scenario, robot, pairs, eps),
        "solve_time.png": _plot_solve_time(log, scenario),
        "goal_distance.png": _plot_goal_distance(log, scenario, positions),
        "ee_path.png": _plot_ee_path(log, scenario, positions, pairs),
    }
    written = []
    for name, fig in figures.items():
        fig.savefig(out_dir / name, dpi=110)
        written.append(out_dir / name)
    return written


# ----------------------------------------------------------------------------------------------
# offline meshcat animation
# ----------------------------------------------------------------------------------------------


class StaticScene:
    """Stands in for meshcat's ViewerWindow without its zmq/websocket server.

    meshcat 0.3.2 builds static HTML inside the server process (`get_scene`): it keeps a tree of
    the last object/transform/properties/animation sent per path and inlines main.min.js. This
    class records the same tree in-process and renders the same page, so `Visualizer.static_html()`
    works with no server, no port and no browser, and the HTML opens offline.
    """

    def __init__(self):
        from meshcat.servers.tree import SceneTree

        self.tree = SceneTree()

    def send(self, command) -> None:
        import umsgpack
        from meshcat.servers.tree import find_node

        data = command.lower()
        node = find_node(self.tree, [p for p in data["path"].split("/") if p])
        packed = umsgpack.packb(data)
        if data["type"] == "set_object":
            node.object, node.properties = packed, []
        elif data["type"] == "set_transform":
            node.transform = packed
        elif data["type"] == "set_property":
            node.properties.append(packed)
        elif data["type"] == "set_animation":
            node.animation = packed
        else:
            raise ValueError(f"the static scene does not record {data['type']!r} commands")

    def get_scene(self) -> str:
        from meshcat.servers.tree import walk
        from meshcat.servers.zmqserver import VIEWER_ROOT, create_command

        commands = []
        for node in walk(self.tree):
            blobs = [node.object, *node.properties, node.transform, node.animation]
            commands.extend(create_command(blob) for blob in blobs if blob is not None)
        script = (Path(VIEWER_ROOT) / "main.min.js").read_text()
        return _HTML.format(mainminjs=script, commands="".join(commands))


_HTML = """<!DOCTYPE html>
<html>
<head><meta charset=utf-8><title>csqp closed loop</title></head>
<body>
<div id="meshcat-pane"></div>
<script>
{mainminjs}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
{commands}
</script>
<style>body {{margin: 0;}} #meshcat-pane {{width: 100vw; height: 100vh; overflow: hidden;}}</style>
</body>
</html>
"""


def add_shape(vis, shape: Shape, color: int, opacity: float) -> None:
    import meshcat.geometry as g

    for k, (geometry, placement) in enumerate(shape.meshcat_parts()):
        vis[f"part{k}"].set_object(geometry, g.MeshLambertMaterial(color=color, opacity=opacity))
        vis[f"part{k}"].set_transform(placement)


def _pose_matrix(pose: np.ndarray) -> np.ndarray:
    return transform(pose[3:].reshape(3, 3, order="F"), pose[:3])


def _node_transforms(robot: Robot, scenario: Scenario, data: pin.Data, q: np.ndarray, poses: np.ndarray) -> dict:
    """World transform of every moving scene node (capsules, obstacles) for one logged sample."""
    pin.forwardKinematics(robot.model, data, q)
    nodes = {f"robot/{c.name}": M.homogeneous for c, M in zip(robot.capsules, capsule_placements(robot, data))}
    nodes.update({f"obstacles/{o.name}": _pose_matrix(pose) for o, pose in zip(scenario.obstacles, poses)})
    return nodes


def write_animation(log: dict, robot: Robot, scenario: Scenario, out_path: str | Path, fps: int = 25) -> Path:
    """Self-contained meshcat HTML replaying the run at real time: capsules, obstacles, goals.

    The log is subsampled to `fps`; the active goal's marker is drawn full size, the other half size.
    """
    import meshcat
    import meshcat.geometry as g
    from meshcat.animation import Animation

    vis = meshcat.Visualizer(window=StaticScene())
    vis["table"].set_object(g.Box([1.6, 1.6, 0.01]), g.MeshLambertMaterial(color=0xBBBBBB, opacity=0.5))
    vis["table"].set_transform(transform(np.eye(3), [0.3, 0.0, -0.005]))
    for k, capsule in enumerate(robot.capsules):
        add_shape(vis[f"robot/{capsule.name}"], capsule.spec.shape, 0xE69F00 if k % 2 else 0xD08000, 0.9)
    for obstacle in scenario.obstacles:
        add_shape(vis[f"obstacles/{obstacle.name}"], obstacle.shape, 0xCC3333, 0.6)
    for k, goal in enumerate(scenario.goals):
        color = (0x2266DD, 0x22AA44, 0x8844CC)[k % 3]
        vis[f"goals/{goal.name}/marker"].set_object(g.Sphere(0.015), g.MeshLambertMaterial(color=color))
        vis[f"goals/{goal.name}/axes"].set_object(g.triad(0.08))
        vis[f"goals/{goal.name}"].set_transform(transform(goal.rotation, goal.translation))

    t, q, poses = np.asarray(log["t"], dtype=float), np.asarray(log["q"], dtype=float), log["obstacle_poses"]
    samples = np.minimum(np.searchsorted(t, np.arange(t[0], t[-1] + 1e-9, 1.0 / fps) - 1e-9), len(t) - 1)
    segments, data = goal_segments(scenario.simulation), robot.model.createData()
    animation = Animation(default_framerate=fps)
    for frame, k in enumerate(samples):
        nodes = _node_transforms(robot, scenario, data, q[k], poses[k])
        active = next((name for name, t0, t1 in segments if t0 <= t[k] < t1), segments[-1][0])
        with animation.at_frame(vis, frame) as view:
            for path, matrix in nodes.items():
                view[path].set_transform(matrix)
            for goal in scenario.goals:
                scale = 1.0 if goal.name == active else 0.5
                view[f"goals/{goal.name}/marker"].set_property("scale", "vector3", [scale] * 3)
    for path, matrix in _node_transforms(robot, scenario, data, q[samples[0]], poses[samples[0]]).items():
        vis[path].set_transform(matrix)  # the still scene shown before play starts
    vis.set_animation(animation, play=True, repetitions=1)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(vis.static_html())
    return out_path
