"""The repository installs one import name: no code here imports the bare folder names."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BARE = {"kinematics", "calib", "planners", "drivers", "sim", "datasets"}
SOURCES = ["kinematics", "calib", "planners", "drivers", "sim", "spfinger", "datasets",
           "tests", "benchmarks", "docs"]


def _bare_imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names
                  if n.split(".")[0] in BARE]
    return found


def test_no_module_imports_a_bare_folder_name():
    files = [f for d in SOURCES for f in (ROOT / d).rglob("*.py")]
    assert len(files) > 50
    bad = [hit for f in files for hit in _bare_imports(f)]
    assert bad == []


def test_the_installed_package_maps_every_folder():
    import spfinger.calib
    import spfinger.datasets
    import spfinger.kinematics
    import spfinger.sim

    assert Path(spfinger.kinematics.__file__).parent.name == "kinematics"
    assert Path(spfinger.calib.__file__).parent.name == "calib"
    assert Path(spfinger.sim.__file__).parent.name == "sim"
    assert (spfinger.datasets.shipped_dir() / "static_3d.csv").is_file()
    assert (spfinger.datasets.shipped_dir() / "truth" / "default_truth.json").is_file()
