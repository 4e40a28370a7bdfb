"""Write the default scenario csqp/data/scenarios/panda_sphere_fitted.json: the shared benchmark
scenario (panda_sphere) with its hand-made capsules replaced by capsules fitted to the URDF's
collision meshes (csqp.robot_capsules.fitted_capsules: one minimum-volume enclosing capsule per
moving link, so every mesh vertex is inside its link's capsule; tests/test_robots.py checks it).

The hand-made set of panda_sphere leaves the real hand 1.81 cm outside its capsule; every
figure measured on the shared scenario keeps it. Run after changing the fitter or panda_sphere,
and commit the JSON:

    .venv/bin/python scripts/make_panda_fitted.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from csqp.robot_capsules import fitted_capsules  # noqa: E402
from csqp.scenario import resolve, robot_spec  # noqa: E402

NAME = "panda_sphere_fitted"


def _rounded(values) -> list[float]:
    return [round(float(v), 6) for v in values]


def scenario_document() -> dict:
    doc = json.loads(resolve("panda_sphere").read_text())
    spec = robot_spec(doc["robot"], "panda_sphere")
    fits = fitted_capsules(spec.urdf, spec.srdf, spec.locked_joints, progress=lambda text: print(text, flush=True))
    # 0.1 mm more radius than the fit: the file's 6 decimals must not move a vertex out
    capsules = [{"name": f.capsule.name, "frame": f.capsule.frame, "translation": _rounded(f.capsule.translation),
                 "rpy": _rounded(f.capsule.rpy), "radius": round(f.capsule.radius + 1e-4, 6), "length": round(f.capsule.length, 6)}
                for f in fits]  # fmt: skip
    doc["name"] = NAME
    doc["description"] = (
        "The shared benchmark scenario panda_sphere with conservative capsules: each moving link's capsule is fitted "
        "to its URDF collision mesh (every vertex inside), instead of panda_sphere's hand-made set, which the real hand "
        "sticks out of by up to 1.81 cm. " + doc["description"]
    )
    doc["robot_capsules_note"] = (
        "Written by scripts/make_panda_fitted.py: the minimum-volume capsule enclosing each moving link's collision "
        "geometry in example-robot-data's panda URDF (fingers locked open), radius + 0.1 mm; in pair priority order, "
        "from the end effector down."
    )
    doc["robot_capsules"] = capsules
    doc["collision_pairs"] = {
        "rule": "ordered list = for each obstacle in order, for each robot capsule in the order of robot_capsules: "
        "(capsule, obstacle). A run with K pairs uses the first K entries. K = 5: link7, the hand, both fingers and "
        "link6 against the table sphere.",
        "default_K": 5,
        "max_K": len(capsules) * len(doc["obstacles"]),
    }
    return doc


def main() -> None:
    path = ROOT / "csqp" / "data" / "scenarios" / f"{NAME}.json"
    path.write_text(json.dumps(scenario_document(), indent=1) + "\n")
    print(f"wrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
