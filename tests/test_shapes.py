"""The shape registry: every kind is one class in csqp.shapes, read, built for coal, tabled for the
coal external and drawn from there, and no other module dispatches on the kinds."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import coal
import numpy as np
import pytest

from csqp.campaign.spec import SHAPES as CAMPAIGN_SHAPES
from csqp.scenario import ScenarioError, _Node
from csqp.shapes import SHAPES, ConvexMesh, shape_fields

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = {
    "sphere": {"radius": 0.1},
    "capsule": {"radius": 0.1, "length": 0.3},
    "cylinder": {"radius": 0.1, "length": 0.3},
    "box": {"size": [0.1, 0.2, 0.3]},
    "ellipsoid": {"radii": [0.1, 0.2, 0.3]},
    "convex_mesh": {"vertices": [[0, 0, 0], [0.1, 0, 0], [0, 0.2, 0], [0, 0, 0.3]]},
}


def _read(kind: str, fields: dict):
    node = _Node("test.json", "obstacles[0]", fields)
    shape = SHAPES[kind].read(node)
    node.done()  # every field the example gives was read
    return shape


@pytest.mark.parametrize("kind", sorted(SHAPES))
def test_every_kind_reads_builds_tables_and_draws(kind):
    assert set(EXAMPLES) == set(SHAPES), "a new kind needs an example here"
    shape = _read(kind, EXAMPLES[kind])
    assert type(shape).kind == kind
    geometry = shape.to_coal()
    result = coal.DistanceResult()
    far = coal.Transform3s(np.eye(3), np.array([2.0, 0.0, 0.0]))
    coal.distance(geometry, coal.Transform3s(), coal.Sphere(0.5), far, coal.DistanceRequest(), result)
    assert 1.0 < result.min_distance < 1.5  # at most 0.5 m of the shape reaches towards the ball
    points = np.concatenate(shape.outline())
    assert np.all(np.isfinite(points)) and np.abs(points).max() <= 0.3 + 1e-12
    assert shape.meshcat_parts()
    entry = shape.coal_entry()
    enum = re.search(r"enum ShapeKind \{([^}]*)\}", (ROOT / "codegen" / "coal_external" / "coal_distance_external.cpp").read_text())
    assert entry.kind in [name.strip() for name in enum.group(1).split(",")]


@pytest.mark.parametrize(
    "kind, fields, field, reason",
    [
        ("sphere", {"radius": 0.0}, "radius", "must be > 0"),
        ("capsule", {"radius": 0.1, "length": -1.0}, "length", ">= 0"),
        ("cylinder", {"radius": 0.1, "length": 0.0}, "length", "must be > 0"),
        ("box", {"size": [0.1, 0.2]}, "size", "expected 3 numbers"),
        ("ellipsoid", {"radii": [0.1, -0.2, 0.3]}, "radii", "> 0"),
        ("convex_mesh", {"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}, "vertices", "at least 4 points"),
        ("convex_mesh", {"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, float("inf")]]}, "vertices", "finite"),
        ("convex_mesh", {"vertices": [[0, 0, 0], [1, 0], [0, 1, 0], [0, 0, 1]]}, "vertices", "list of [x, y, z]"),
    ],
)
def test_bad_fields_name_the_field(kind, fields, field, reason):
    with pytest.raises(ScenarioError) as error:
        _read(kind, fields)
    assert error.value.field_path == f"obstacles[0].{field}" and reason in error.value.reason


def test_field_counts_come_from_the_classes():
    assert shape_fields(SHAPES["box"]) == {"size": 3} and shape_fields(SHAPES["capsule"]) == {"radius": 1, "length": 1}
    assert shape_fields(ConvexMesh) == {"vertices": 0}
    assert set(CAMPAIGN_SHAPES) <= set(SHAPES)


def test_no_module_outside_shapes_and_the_distance_backends_dispatches_on_a_kind():
    """isinstance / match on a shape class belongs in csqp.shapes (or in a distance back-end of
    csqp.geometry, for the kinds it has a form for); everyone else asks the shape."""
    kinds = {cls.__name__ for cls in SHAPES.values()}
    offenders = []
    for path in sorted((ROOT / "csqp").rglob("*.py")) + sorted((ROOT / "codegen").rglob("*.py")):
        relative = path.relative_to(ROOT)
        if relative.as_posix() == "csqp/shapes.py" or relative.parts[:2] == ("csqp", "geometry"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names: list[str] = []
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "isinstance":
                names = [n.id for n in ast.walk(node.args[1]) if isinstance(n, ast.Name)]
            elif isinstance(node, ast.MatchClass) and isinstance(node.cls, ast.Name):
                names = [node.cls.id]
            offenders += [f"{relative}:{node.lineno} {name}" for name in names if name in kinds]
    assert not offenders, offenders
