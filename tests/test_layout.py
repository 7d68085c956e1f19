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


#: package → the spfinger packages its modules may import at run time
ALLOWED = {
    "kinematics": {"kinematics"},
    "calib": {"kinematics", "calib"},
    "planners": {"kinematics", "planners"},
    # the errors and the file reading (one-line messages for a bad drive configuration),
    # nothing of the kinematics
    "drivers": {"drivers", "kinematics.errors", "kinematics.fileio"},
    "sim": {"kinematics", "drivers", "sim"},
}


def _runtime_imports(path: Path) -> list[tuple[int, str]]:
    """spfinger modules imported by ``path``, outside ``if TYPE_CHECKING:`` blocks."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for b in node.body for n in ast.walk(b)}
    out = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        out += [(node.lineno, n[len("spfinger."):]) for n in names
                if n.startswith("spfinger.")]
    return out


def test_dependencies_point_one_way():
    bad = []
    for pkg, allowed in ALLOWED.items():
        for f in (ROOT / pkg).rglob("*.py"):
            for line, mod in _runtime_imports(f):
                if not any(mod == a or mod.startswith(a + ".") for a in allowed):
                    bad.append(f"{f.relative_to(ROOT)}:{line} imports spfinger.{mod}")
    assert bad == []


#: what a pointer at the developers' notes outside the repository looks like; spelled in
#: pieces so that this file, which is checked too, does not contain them
NOTES_POINTERS = ("DESIGN" + ".md", ".." + "/shared", "shared" + "/seed")


def test_docs_and_code_stand_alone():
    """Nothing in the product points at the developers' notes outside the repository."""
    hits = []
    for f in [*ROOT.glob("*.md"), *(ROOT / "docs").rglob("*.md"),
              *[f for d in SOURCES for f in (ROOT / d).rglob("*.py")]]:
        text = f.read_text(encoding="utf-8")
        hits += [f"{f.relative_to(ROOT)}: {n}" for n in NOTES_POINTERS if n in text]
    assert hits == []
