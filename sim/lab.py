"""The simulated lab: the devices a lab runs beside the drives, each in its own process.

``spfinger sim-drives --world WORLD.csv`` writes the true motor positions (joint side of
the transmissions) against wall-clock time as its drives move; a simulated tracker or
camera is a process of its own that records from the moment it starts until it is told
to stop, and then writes what a real device would have written for that span: a tracker
take (generic CSV, Motive CSV, C3D) on a clock of its own, or a video of the prism as the
paper's camera films one plane. The processes share nothing but the wall clock and the
world file, so a collect or a run in a third process meets them as it would meet a real
tracker and camera (``spfinger sim-lab`` starts and stops them).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from spfinger.kinematics.errors import InputError

__all__ = ["World", "WorldWriter", "read_world", "record_take", "record_video"]

_HEADER = "# spfinger world: true joint-side motor positions against wall-clock time"


class WorldWriter:
    """Appends ``t,y1,y2,y3`` (wall-clock s; rad, mm, mm) after every physics step, flushed
    every 0.1 s: a live log, written as it grows (the devices read what has been flushed).
    The truth it belongs to is named in its second line (``# truth: PATH`` or ``default``)."""

    def __init__(self, path: str | os.PathLike[str], truth_spec: str | None) -> None:
        self._fh = open(path, "w", encoding="utf-8")
        truth = os.path.abspath(truth_spec) if truth_spec else "default"
        self._fh.write(f"{_HEADER}\n# truth: {truth}\nt,y1,y2,y3\n")
        self._fh.flush()
        self._last_flush = time.monotonic()

    def step(self, finger: Any) -> None:
        a, b, c = finger.joint_side_motors()
        self._fh.write(f"{time.time():.6f},{a:.9g},{b:.9g},{c:.9g}\n")
        now = time.monotonic()
        if now - self._last_flush > 0.1:
            self._fh.flush()
            self._last_flush = now

    def close(self) -> None:
        self._fh.close()


@dataclass(frozen=True)
class World:
    """A world file read back: times (n,) wall-clock s, joint-side motors (n, 3), and the
    truth they belong to."""

    t: np.ndarray
    motors: np.ndarray
    truth: Any

    def tips_at(self, times: np.ndarray) -> np.ndarray:
        """True fingertip (k, 3), base frame, mm, at wall-clock ``times`` (interpolated
        between physics steps)."""
        from spfinger.sim.finger import SimulatedFinger

        Y = np.stack([np.interp(times, self.t, self.motors[:, j]) for j in range(3)], axis=1)
        return SimulatedFinger(self.truth).tips_model.tip_from_motors(Y)


def read_world(path: str | os.PathLike[str], until: float | None = None,
               wait_s: float = 5.0) -> World:
    """Read a world file (waiting up to ``wait_s`` for it to reach wall time ``until``: the
    drives flush it every 0.1 s).

    Raises
    ------
    InputError
        Not a world file, or no motion recorded.
    """
    from spfinger.sim.truth import resolve_truth

    src = os.fspath(path)
    deadline = time.monotonic() + wait_s
    while True:
        try:
            with open(src, encoding="utf-8") as fh:
                text = fh.read()
        except OSError as exc:
            raise InputError(f"cannot read the world file: {exc.strerror or exc}",
                             source=src) from None
        lines = text.split("\n")
        if not lines or lines[0] != _HEADER or not lines[1].startswith("# truth: "):
            raise InputError("not a world file of 'spfinger sim-drives --world'", source=src)
        rows = []
        for line in lines[3:]:
            parts = line.split(",")
            if len(parts) == 4:          # (the last line may be half flushed)
                try:
                    rows.append([float(p) for p in parts])
                except ValueError:
                    pass
        if rows and (until is None or rows[-1][0] >= until or time.monotonic() > deadline):
            break
        if time.monotonic() > deadline:
            raise InputError("the world file holds no motion yet (are the drives running "
                             "with --world?)", source=src)
        time.sleep(0.05)
    spec = lines[1][len("# truth: "):].strip()
    truth = resolve_truth(None if spec == "default" else spec)[0]
    arr = np.array(rows)
    return World(arr[:, 0], arr[:, 1:], truth)


def record_take(world: World, t0: float, t1: float, fmt: str, out: str, *,
                rate: float = 120.0, sigma_mm: float = 0.1, offset_s: float = 0.0,
                drift_ppm: float = 0.0, occlusion: float = 0.0, seed: int = 0) -> int:
    """A tracker's take of the fingertip marker from wall time ``t0`` to ``t1``, written as
    ``fmt`` (generic, motive, c3d); the device's clock is ``offset + (1 + drift)·(t − t0)``
    (it starts its own clock when its recording starts). Returns the frames written."""
    from spfinger.sim.measure import PointDevice
    from spfinger.sim.mocap import MocapRecording, write_c3d, write_generic_csv, write_motive_csv

    rng = np.random.default_rng(seed)
    scale = 1.0 + drift_ppm * 1e-6
    k = np.arange(0, int(np.floor((t1 - t0) * scale * rate)) + 1)
    t_dev = offset_s + k / rate
    wall = t0 + k / rate / scale
    pts = PointDevice.of(world.truth, sigma_mm).measure(world.tips_at(wall), rng)
    pts[rng.random(len(pts)) < occlusion] = np.nan
    rec = MocapRecording(t_dev, pts, rate)
    writers = {"generic": write_generic_csv, "motive": write_motive_csv, "c3d": write_c3d}
    if fmt not in writers:
        raise InputError("a tracker writes generic, motive or c3d", column="--format",
                         value=fmt)
    writers[fmt](out, rec)
    return len(k)


def record_video(world: World, t0: float, t1: float, plane: str, out: str, *,
                 fps: float = 30.0, seed: int = 0) -> tuple[int, float]:
    """A video of the prism filmed in ``plane`` from wall time ``t0`` to ``t1`` (the
    paper's camera: :class:`spfinger.sim.measure.Camera`, the prism rendered by
    :func:`spfinger.sim.video.film_tips`). Returns the frames and the prism's side, px."""
    from spfinger.sim.measure import Camera
    from spfinger.sim.video import film_tips

    cam = Camera.of(world.truth, plane, fps=fps)
    ts = t0 + np.arange(int(np.floor((t1 - t0) * fps)) + 1) / fps
    r = film_tips(out, world.truth, cam, world.tips_at(ts), seed=seed)
    return len(ts), r.side_px
