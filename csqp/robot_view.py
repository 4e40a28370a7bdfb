"""`csqp robot show`: an arm's collision geometry and its capsules, printed and drawn.

The robot is named by an example-robot-data arm, a URDF path or a scenario (whose capsules are
then shown, given or fitted). Output: a table of the capsules (how each was made, how much larger
than the geometry it covers), a PNG and an offline meshcat HTML with the URDF's collision meshes
and the capsules over them, at the scenario's start (or the model's neutral configuration).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from csqp.robot import Robot, build_robot, capsule_placements, load_robot
from csqp.robot_capsules import CapsuleFit, fitted_capsules, geometry_points
from csqp.robot_source import CATALOG, load_files
from csqp.scenario import BUNDLED, load, robot_spec
from csqp.shapes import Capsule


@dataclass(frozen=True)
class RobotView:
    robot: Robot
    q: np.ndarray
    fits: list[CapsuleFit] | None  # None when the capsules come from a scenario file

    @cached_property
    def meshes(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(name, world vertices, triangles) of every collision object at q, built once for the
        drawings and the coverage check."""
        return _meshes(self.robot, self.q)


def resolve_view(source: str) -> RobotView:
    """The robot behind `source`: a catalog arm, a .urdf file or a scenario (name or file)."""
    if source in CATALOG or source.endswith(".urdf"):
        if source in CATALOG:
            data = {"example_robot_data_name": source}
        else:  # any frame serves as the end effector of a drawing: the URDF's last one
            last_frame = load_files(Path(source).resolve()).model.frames[-1].name
            data = {"source": "urdf", "urdf": source, "end_effector_frame": last_frame}
        spec = robot_spec(data, source)
        fits = fitted_capsules(spec.urdf, spec.srdf, spec.locked_joints, progress=lambda link: print(f"  fitting {link} ...", flush=True))
        capsules = tuple(f.capsule for f in fits)
        robot = build_robot(spec, capsules, source)
        q = np.clip(pin.neutral(robot.model), robot.position_lower, robot.position_upper)
        return RobotView(robot, q, fits)
    if source in BUNDLED or Path(source).is_file():
        scenario = load(source)
        return RobotView(load_robot(scenario), scenario.q0.copy(), None)
    raise ValueError(f"{source!r} is neither an arm ({sorted(CATALOG)}), a .urdf file nor a scenario")


def capsule_table(view: RobotView) -> str:
    rows = [f"{'capsule':28s} {'link':24s} {'from':8s} {'radius':>8s} {'length':>8s} {'excess':>8s}"]
    fits = {f.capsule.name: f for f in view.fits or []}
    for capsule in view.robot.capsules:
        fit = fits.get(capsule.name)
        source, excess = (fit.source, f"{fit.excess_volume * 100:7.0f}%" if fit.source == "fit" else "      0%") if fit else ("file", "       -")
        rows.append(f"{capsule.name:28s} {capsule.spec.frame:24s} {source:8s} {capsule.spec.radius:8.4f} {capsule.spec.length:8.4f} {excess}")
    return "\n".join(rows)


def _meshes(robot: Robot, q: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, world vertices, triangles) of every collision object at q (primitives as hulls)."""
    from scipy.spatial import ConvexHull

    model, collision = robot.model, robot.collision
    data, geometry_data = model.createData(), collision.createData()
    pin.forwardKinematics(model, data, q)
    pin.updateGeometryPlacements(model, data, collision, geometry_data)
    out = []
    for go, placement in zip(collision.geometryObjects, geometry_data.oMg):
        geometry = go.geometry
        if hasattr(geometry, "tri_indices") and geometry.num_tris > 0:
            points = np.asarray(geometry.vertices(), dtype=float)
            faces = np.array([[geometry.tri_indices(k)[i] for i in range(3)] for k in range(geometry.num_tris)])
        else:
            points = geometry_points(geometry)
            faces = ConvexHull(points).simplices
        out.append((go.name, (placement.rotation @ points.T).T + placement.translation, faces))
    return out


def _capsule_surface(radius: float, length: float, placement: pin.SE3, n: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A capsule's surface as a grid (for matplotlib's wireframe)."""
    u = np.linspace(0, 2 * np.pi, n)
    v = np.linspace(-np.pi / 2, np.pi / 2, n)
    uu, vv = np.meshgrid(u, v)
    z = radius * np.sin(vv) + np.sign(vv) * length / 2
    local = np.stack([radius * np.cos(vv) * np.cos(uu), radius * np.cos(vv) * np.sin(uu), z], axis=-1)
    world = local @ placement.rotation.T + placement.translation
    return world[..., 0], world[..., 1], world[..., 2]


def write_png(view: RobotView, path: Path) -> Path:
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    robot, data = view.robot, view.robot.model.createData()
    pin.forwardKinematics(robot.model, data, view.q)
    figure = Figure(figsize=(8, 8))
    ax = figure.add_subplot(projection="3d")
    everything = []
    for _, points, faces in view.meshes:
        ax.add_collection3d(Poly3DCollection(points[faces], facecolor=(0.55, 0.55, 0.6, 0.35), edgecolor="none"))
        everything.append(points)
    for capsule, placement in zip(robot.capsules, capsule_placements(robot, data)):
        x, y, z = _capsule_surface(capsule.spec.radius, capsule.spec.length, placement)
        ax.plot_wireframe(x, y, z, color="#D08000", linewidth=0.4)
        everything.append(np.column_stack([x.ravel(), y.ravel(), z.ravel()]))
    cloud = np.vstack(everything)
    center, half = (cloud.max(0) + cloud.min(0)) / 2, (cloud.max(0) - cloud.min(0)).max() / 2
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), center):
        setter(c - half, c + half)
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title(f"{robot.name}: collision geometry (grey) and {len(robot.capsules)} capsules (orange)")
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    return path


def write_html(view: RobotView, path: Path) -> Path:
    import meshcat
    import meshcat.geometry as g

    from csqp.report import StaticScene, add_shape
    from csqp.shapes import transform

    robot, data = view.robot, view.robot.model.createData()
    pin.forwardKinematics(robot.model, data, view.q)
    vis = meshcat.Visualizer(window=StaticScene())
    for name, points, faces in view.meshes:
        vis[f"meshes/{name}"].set_object(g.TriangularMeshGeometry(points, faces), g.MeshLambertMaterial(color=0x8C8C99))
    for capsule, placement in zip(robot.capsules, capsule_placements(robot, data)):
        add_shape(vis[f"capsules/{capsule.name}"], Capsule(capsule.spec.radius, capsule.spec.length), 0xD08000, 0.4)
        vis[f"capsules/{capsule.name}"].set_transform(transform(placement.rotation, placement.translation))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(vis.static_html())
    return path


def coverage_gap(view: RobotView) -> float:
    """Largest distance (m) by which a collision vertex of a moving link lies outside every
    capsule at the drawn configuration (<= 0: the capsules cover the geometry). The union counts:
    hand-made capsules may cover parts of two links. Links fixed to the world are skipped."""
    from csqp.capsule_fit import distance_to_segment

    robot = view.robot
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, view.q)
    capsules = list(zip((c.spec for c in robot.capsules), capsule_placements(robot, data)))
    worst = -np.inf
    for go, (_, points, _) in zip(robot.collision.geometryObjects, view.meshes):
        if robot.model.frames[go.parentFrame].parentJoint == 0 or isinstance(go.geometry, (coal.Sphere, coal.Cylinder, coal.Capsule)):
            continue  # fixed to the world; or a round primitive, drawn as an enclosing polygon
        gaps = [distance_to_segment(points, M.translation, M.rotation[:, 2], spec.length) - spec.radius for spec, M in capsules]
        worst = max(worst, float(np.min(gaps, axis=0).max()))
    return worst
