"""``spfinger datasets``: where the shipped datasets are."""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser(
        "datasets", help="list the shipped datasets and where they are installed",
        description="Print the folder of the datasets shipped inside the package and one line "
                    "per dataset (form, rows, what it is), so the commands in the docs can be "
                    "run from any folder after a plain pip install.")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from spfinger.calib.datasets import load_dataset
    from spfinger.datasets import shipped_dir

    folder = shipped_dir()
    print(f"shipped datasets (simulated finger, default truth) in {folder}:")
    for f in sorted(folder.glob("*.csv")):
        ds = load_dataset(f)
        what = ds.meta.get("plane") or ds.meta.get("frame", "")
        print(f"  {f.name:34s} {ds.kind:10s} {len(ds):4d} rows  {what}")
    return 0
