"""Whole-command latencies of the CLI against bare-import baselines, in one run.

Each command runs as a fresh process (what a user waits for), ``--repeats`` times
(default 5), interleaved with its baseline so that both see the same load; the medians and
their ratio are printed. Baselines: ``python -c "import numpy, scipy.optimize"`` (what any
SciPy-based calibration pays before it starts) and ``python -c "pass"`` (the interpreter).
spfinger's modules are compiled to bytecode first, as pip does when it installs a wheel
(numpy's and scipy's are, by their install): a checkout run with ``PYTHONDONTWRITEBYTECODE``
set would otherwise compile every spfinger module from source on every run.

    python benchmarks/bench_cli.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import describe

from spfinger.datasets import shipped_dataset

PY = sys.executable


def _spfinger(*args: str) -> list[str]:
    return [PY, "-m", "spfinger.cli", *args]


def _time(cmd: list[str], cwd: Path) -> float:
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if proc.returncode not in (0, 3):
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-300:]}")
    return dt


def _compile_bytecode() -> None:
    import compileall
    import importlib

    for name in ("spfinger", "spfinger.commands", "spfinger.kinematics", "spfinger.calib",
                 "spfinger.planners", "spfinger.drivers", "spfinger.sim"):
        for folder in importlib.import_module(name).__path__:
            compileall.compile_dir(folder, maxlevels=0, quiet=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="runs of each command (default 5)")
    args = ap.parse_args()
    _compile_bytecode()
    work = Path(tempfile.mkdtemp(prefix="bench-cli-"))
    (work / "m.csv").write_text("m1,m2,m3\n0.1,-5,-3\n-0.2,-10,-6\n")
    subprocess.run(_spfinger("params", "nominal", "--out", "p.json"), cwd=work, check=True,
                   capture_output=True)
    s3d = str(shipped_dataset("static_3d.csv"))
    baselines = {"python -c pass": [PY, "-c", "pass"],
                 "import numpy, scipy.optimize": [PY, "-c", "import numpy, scipy.optimize"]}
    commands = {
        "spfinger --help": _spfinger("--help"),
        "spfinger fk (2 rows)": _spfinger("fk", "--params", "p.json", "--motors", "m.csv",
                                          "--out", "fk.csv"),
        "spfinger calibrate static_3d.csv": _spfinger("calibrate", s3d, "--out", "c.json",
                                                      "--quiet"),
        "spfinger calibrate --folds 0": _spfinger("calibrate", s3d, "--out", "c0.json",
                                                  "--quiet", "--folds", "0"),
        "spfinger run-path step, 1 trial, sim": _spfinger(
            "run-path", "--path", "step", "--trials", "1", "--backend", "sim", "--dwell", "0",
            "--no-plots", "--out", "run"),
    }
    times: dict[str, list[float]] = {k: [] for k in (*baselines, *commands)}
    for _ in range(args.repeats):
        for name, cmd in (*baselines.items(), *commands.items()):
            times[name].append(_time(cmd, work))
    med = {k: statistics.median(v) for k, v in times.items()}
    ref = med["import numpy, scipy.optimize"]
    print(f"{'command':40s} {'median':>9s} {'min':>8s} {'max':>8s}  × numpy+scipy import")
    for name, v in times.items():
        print(f"{name:40s} {med[name]:8.3f}s {min(v):7.3f}s {max(v):7.3f}s  "
              f"{med[name] / ref:6.2f}")


if __name__ == "__main__":
    print(describe("start"), flush=True)
    main()
    print(describe("end"))
