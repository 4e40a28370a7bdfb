"""Loader fuzzing: mutated valid scenarios give a Scenario or a ScenarioError naming the field.

hypothesis mutates the bundled scenarios (a value replaced by another type, an extreme or
non-finite number, a huge or empty array, a unicode string; a key deleted or added), then the file
goes through `csqp.scenario.load` as a user's would. Any other exception is a loader bug: a
TypeError deep in numpy, a KeyError, an IndexError. The robot is loaded too when the scenario
passes, since its fields (frames, capsules, limits) are only checked against the model there.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from csqp.robot import load_robot
from csqp.scenario import ScenarioError, load, resolve

BASE_TEXTS = {name: resolve(name).read_text() for name in ("panda_sphere", "colmpc_scene2")}

NASTY_NUMBERS = st.sampled_from([0, -0.0, -1, 1e300, -1e300, 5e-324, math.nan, math.inf, -math.inf, 2**63, True, 0.5])
JSON_VALUES = st.recursive(
    st.none() | st.booleans() | NASTY_NUMBERS | st.floats(allow_nan=True) | st.integers() | st.text(max_size=8),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=6), children, max_size=3),
    max_leaves=8,
)
# a fresh object per draw (st.just would hand out one shared object, which a mutation then edits)
REPLACEMENTS = JSON_VALUES | st.builds(lambda: [0.0] * 10_000) | st.builds(list) | st.builds(dict) | st.just("Ωmega ☃ \u0000 name")


def _paths(root) -> list[tuple]:
    """The path of every node below the root of a JSON tree, containers included (iterative: a
    recursive generator pays the tree's depth at every node)."""
    paths, stack = [], [((), root)]
    while stack:
        prefix, node = stack.pop()
        if prefix:
            paths.append(prefix)
        if isinstance(node, dict):
            stack.extend(((*prefix, key), value) for key, value in node.items())
        elif isinstance(node, list) and len(node) <= 50:  # not into the huge arrays a mutation put in
            stack.extend(((*prefix, index), value) for index, value in enumerate(node))
    return paths


BASE_PATHS = {name: _paths(json.loads(text)) for name, text in BASE_TEXTS.items()}


@st.composite
def mutated_scenarios(draw):
    base = draw(st.sampled_from(sorted(BASE_TEXTS)))
    data = json.loads(BASE_TEXTS[base])  # a fresh copy, fast
    for mutation in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(BASE_PATHS[base] if mutation == 0 else _paths(data)))
        parent = data
        for key in path[:-1]:
            parent = parent[key]
        action = draw(st.sampled_from(["replace", "delete", "add"]))
        value = draw(REPLACEMENTS)
        if action == "replace":
            parent[path[-1]] = value
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=8))] = value
        else:
            parent.append(value)
    return data


# one file for all examples, in memory where the machine has it (a disk's open + write is ~100x dearer
# than the loader itself); removed at exit
_SHM = Path("/dev/shm")
_DIRECTORY = tempfile.TemporaryDirectory(prefix="csqp-loader-fuzz-", dir=_SHM if _SHM.is_dir() and os.access(_SHM, os.W_OK) else None)


def _load(data) -> None:
    path = Path(_DIRECTORY.name) / "mutant.json"
    path.write_text(json.dumps(data, allow_nan=True))
    try:
        scenario = load(path)
        load_robot(scenario)
    except ScenarioError as error:
        assert "field '" in str(error), str(error)


# CI: 10,000 fixed examples (about 40 s); a longer, random search: CSQP_FUZZ_EXAMPLES=100000 CSQP_FUZZ_RANDOM=1
@settings(max_examples=int(os.environ.get("CSQP_FUZZ_EXAMPLES", "10000")), deadline=None,
          suppress_health_check=[HealthCheck.too_slow], derandomize="CSQP_FUZZ_RANDOM" not in os.environ)  # fmt: skip
@given(mutated_scenarios())
def test_mutated_scenarios_raise_only_scenario_errors(data):
    _load(data)


@pytest.mark.parametrize("text", ["", "[]", "null", "{", '{"name": 1e999}', "\u00ff\u00fe"])
def test_unparsable_or_non_object_files_are_scenario_errors(text, tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ScenarioError):
        load(path)
