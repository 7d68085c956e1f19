"""Instructions a CAN control cycle costs, counted by valgrind (deterministic, unlike time).

Wall-clock ratios on a shared 2-core machine move by ±0.1–0.2 from run to run; an
instruction count does not. This runs the in-process CAN backend (the driver, the
synchronous bus, three simulated drives) under callgrind for 0 and for N cycles of
``command_velocities`` + ``sync`` with the physics stubbed out, counts the main thread's
instructions (background threads apart, one BLAS thread), and prints the difference per
cycle. ``--mode position`` commands positions instead. Needs valgrind; takes about a
minute.

    python benchmarks/bench_can_instructions.py [--cycles 2000] [--mode velocity]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from _machine import describe


def child(cycles: int, mode: str) -> None:
    """The measured process: ``cycles`` CAN cycles after 20 to settle."""
    from spfinger.sim import can_drives
    from spfinger.sim.truth import default_truth
    from spfinger.workflows import open_backend

    made = []
    build = can_drives.SimulatedBusDrives.__init__

    def recording(self, *args, **kwargs):
        build(self, *args, **kwargs)
        made.append(self)

    can_drives.SimulatedBusDrives.__init__ = recording
    with open_backend("can", default_truth()) as (finger, _):
        made[0].finger.sync = lambda: None          # the CAN path alone, not the physics
        for _ in range(20):
            finger.command_velocities([0.0, 0.0, 0.0])
            finger.sync()
        if mode == "velocity":
            for _ in range(cycles):
                finger.command_velocities([0.0, 0.0, 0.0])
                finger.sync()
        else:
            held = finger.read_encoders().tolist()
            for _ in range(cycles):
                finger.command_positions(held)
                finger.sync()


def main_thread_instructions(cycles: int, mode: str, work: Path) -> int:
    out = work / f"callgrind-{cycles}.out"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    subprocess.run(["valgrind", "--tool=callgrind", "--separate-threads=yes",
                    f"--callgrind-out-file={out}", sys.executable, __file__, "--child",
                    str(cycles), "--mode", mode],
                   check=True, env=env, capture_output=True)
    text = Path(f"{out}-01").read_text()      # thread 1: the main thread
    match = re.search(r"^(?:summary|totals): (\d+)", text, re.MULTILINE)
    if match is None:
        raise SystemExit(f"no instruction total in {out}-01")
    return int(match.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2000, help="cycles counted (default 2000)")
    ap.add_argument("--mode", choices=("velocity", "position"), default="velocity")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        child(args.child, args.mode)
        return
    if shutil.which("valgrind") is None:
        raise SystemExit("bench_can_instructions: valgrind not found (it counts the "
                         "instructions)")
    print(describe("start"), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        base = main_thread_instructions(0, args.mode, Path(tmp))
        counted = main_thread_instructions(args.cycles, args.mode, Path(tmp))
    print(f"CAN cycle ({args.mode} commands, physics stubbed), main thread: "
          f"{(counted - base) / args.cycles / 1e3:.1f}k instructions a cycle "
          f"({args.cycles} cycles less none)")
    print(describe("end"))


if __name__ == "__main__":
    main()
