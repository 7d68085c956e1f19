"""docs/hardware.md, run as written: every ``sh`` block in the page's order, in one shell,
against the simulated lab (drives, tracker and camera each in a process of its own on a
udp_multicast group and port of this test's own). The drive configuration is the one file
the page says differs between the lab and the real finger."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "hardware.md"


def _blocks() -> list[str]:
    return re.findall(r"```sh\n(.*?)```", PAGE.read_text(encoding="utf-8"), re.S)


def test_the_page_has_the_session_in_order():
    text = "\n".join(_blocks())
    order = ["sim-lab up", "can-check", "identify-drives", "design-poses",
             "sim-lab record tracker", "collect", "sim-lab stop tracker", "import",
             "calibrate", "sim-lab record camera", "run-path", "sim-lab stop camera",
             "track", "score", "tables", "sim-lab down"]
    at = [text.index(f"spfinger {c}") for c in order]
    assert at == sorted(at)
    # no adapter on any command line: the drive configuration's bus section holds it
    assert "--interface" not in text and "--channel" not in text


@pytest.mark.skipif(sys.platform != "linux", reason="udp_multicast and signals as on Linux")
def test_the_page_runs_as_written_against_the_simulated_lab(tmp_path, multicast):
    group, port = multicast
    (tmp_path / "drives.yaml").write_text(
        f"bus: {{interface: udp_multicast, channel: {group}, kwargs: {{port: {port}}}}}\n"
        "heartbeat_timeout_s: 0.3\nsync_watch: false\noverrun_budget: [60, 100]\n"
        "silent_periods: 10\n")
    script = "set -euo pipefail\n" + "\n".join(_blocks())
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}"
                                f"{os.environ.get('PATH', '')}", PYTHONUNBUFFERED="1")
    try:
        run = subprocess.run(["bash", "-c", script], cwd=tmp_path, capture_output=True,
                             text=True, env=env, timeout=1500)
    finally:
        # whatever failed, no simulated device outlives the test
        subprocess.run([sys.executable, "-m", "spfinger.cli", "sim-lab", "down"],
                       cwd=tmp_path, capture_output=True, env=env, timeout=120)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-4000:]
    # the numbers the session printed, for the log beside the demo's
    for pattern in (r"held-out.*", r"clock \(.*", r"measured: traj.*", r"wrote .*trial1_track.*"):
        for m in re.findall(pattern, out):
            print(m)
    cal = json.loads((tmp_path / "cal.json").read_text())
    assert cal["schema"].startswith("spfinger.params/")
    summary = json.loads((tmp_path / "tables" / "summary.json").read_text())
    row = next(r for r in summary if (r["path"], r["plane"]) == ("square", "flexion"))
    assert row["trials"] == 2 and row["params"] == "calibrated"
    # a session that went wrong (a wrong pairing, a failed fit, a track of something else)
    # scores several millimetres; how far under that a calibrated finger lands depends on
    # the host's load too (a late loop tracks worse: 0.53 mm quiet, 1.59 mm with six busy
    # processes beside it), so the bound is the broken session's, not the quiet one's
    assert row["traj_max_mm"] < 3.0, row
    assert row["traj_max_spread_mm"] is not None
    assert "skipped" in out and "not tracks" in out          # the runs' motor logs
