"""The datasets shipped with spfinger (simulated finger, default truth; see README.md here).

They install inside the package, so ``spfinger demo`` and the docs' examples work from any
folder after a plain ``pip install``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["shipped_dataset", "shipped_dir"]


def shipped_dir() -> Path:
    """The folder holding the shipped datasets (a real directory: the wheel is not zipped)."""
    return Path(str(resources.files(__name__)))


def shipped_dataset(name: str) -> Path:
    """Path of one shipped file, e.g. ``shipped_dataset("static_3d.csv")``.

    Raises
    ------
    spfinger.kinematics.errors.InputError
        When no shipped file has that name (the message lists the ones there are).
    """
    path = shipped_dir() / name
    if not path.is_file():
        from spfinger.kinematics.errors import InputError

        names = sorted(p.name for p in shipped_dir().glob("*.csv"))
        raise InputError(f"no shipped dataset {name!r} (shipped: {', '.join(names)})",
                         source=str(shipped_dir()))
    return path
