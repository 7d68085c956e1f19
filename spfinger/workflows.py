"""End-to-end workflows that wire the packages (no algorithm of their own lives here).

- :func:`run_trial`: one path run on a finger with a planner, filmed by the simulated
  camera when the finger is the simulator;
- :func:`track_in_path_frame`: a filmed track (pixels) put into the path's frame, the way
  the paper did it (start point aligned) — with the scale, orientation and tilt of the
  camera taken from a camera calibration when one is given, never fitted to the path;
- :func:`trajectory_dataset`: a trial as a ``trajectory`` dataset.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from kinematics import FingerModel, FingerParams
from planners.control import Kinematics
from planners.paths import PLANES, Path
from planners.task import TrialLog, run_path

__all__ = ["Trial", "combine_trials", "film", "open_backend", "run_trial", "score_trial",
           "track_in_path_frame", "trajectory_dataset"]


@dataclass
class Trial:
    """One filmed run.

    Attributes
    ----------
    log : the planner's log. frames_t : (F,) s, frame times from the start of the path.
    pixels : (F, 2) the camera's track (with localisation noise), or None.
    true_tips : (F, 3) base frame (simulation only). encoders : (F, 3) readings at frames.
    camera_meta : what the experimenter knows of the camera (prism ratio, σ, fps).
    """

    log: TrialLog
    frames_t: np.ndarray
    pixels: np.ndarray | None
    true_tips: np.ndarray | None
    encoders: np.ndarray
    camera_meta: dict[str, Any]


def film(finger: Any, camera: Any, t0: float, t1: float, rng: np.random.Generator
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames of the simulated camera between t0 and t1: times, pixels, true tips."""
    ts = t0 + np.arange(0.0, t1 - t0 + 1e-9, 1.0 / camera.fps)
    tips = finger.tips_at(ts)
    return ts, camera.measure(tips, rng), tips


def run_trial(finger: Any, params: FingerParams, path: Path, speed: float, *,
              mode: str = "follow", estimator: bool = False, camera: Any = None,
              rng: np.random.Generator | None = None, kin: Kinematics | None = None
              ) -> Trial:
    """Run ``path`` with the controller using ``params``; film it if ``camera`` is given
    (the simulated finger keeps the history a camera needs)."""
    kin = kin or Kinematics(FingerModel(params))
    log = run_path(finger, kin, path, speed, mode=mode, estimator=estimator)
    a = log.arrays()
    task = a["phase"] == 1
    if camera is not None:
        ts, px, tips = film(finger, camera, log.task_start, log.task_end,
                            rng or np.random.default_rng(0))
        meta = camera.metadata(rng or np.random.default_rng(0))
    else:
        ts = a["t"][task]
        px, tips, meta = None, None, {}
    enc = np.stack([np.interp(ts, a["t"], a["encoders"][:, k]) for k in range(3)], axis=1)
    return Trial(log, ts - log.task_start, px, tips, enc, meta)


def track_in_path_frame(pixels: np.ndarray, path: Path, plane: str, px_per_mm: float,
                        camera: dict[str, Any] | None = None) -> np.ndarray:
    """Put a filmed track (F, 2 px) into the path's frame (F, 3 mm).

    Without a camera calibration this is the paper's method: pixels scaled by the prism
    ratio along the plane's image axes (u along the first in-plane axis, v against the
    second), and the first frame put on the path's start — the printed jig the paper used
    to align the start. With ``camera`` (a calibrated camera from ``calibrate`` on a static
    camera set: ``px_per_mm`` and ``R``), the calibrated ratio and the image plane's
    rotation are used instead, so that the camera's own misalignment does not pass for a
    tracking error. Either way nothing is fitted to the path: a calibration error shows.
    """
    eu, ev, _ = PLANES[plane]
    S = np.stack([eu, -ev])
    if camera is not None:
        k = float(camera["px_per_mm"])
        R = np.asarray(camera["R"], dtype=float)
        # pixels → base frame up to a translation: px = c + k S R X, with X in the plane
        A = k * (S @ R)[:, [np.argmax(np.abs(eu)), np.argmax(np.abs(ev))]]
        uv = np.linalg.solve(A, (pixels - pixels[0]).T).T
    else:
        k = float(px_per_mm)
        uv = ((pixels - pixels[0]) @ np.diag([1.0, -1.0])) / k
    return path.waypoints[0] + uv[:, :1] * eu + uv[:, 1:2] * ev


def trajectory_dataset(trial: Trial, path: Path, plane: str, speed: float,
                       extra_meta: dict[str, Any]) -> tuple[np.ndarray, np.ndarray,
                                                            dict[str, np.ndarray],
                                                            dict[str, Any]]:
    """(points, motors, extra columns, sidecar) of a trial for ``write_dataset``."""
    meta = dict(trial.camera_meta)
    meta.update(extra_meta)
    meta["path"] = {"name": getattr(path, "name", "path"), "plane": plane,
                    "waypoints": path.waypoints.tolist(), "speed_mm_s": speed}
    frames = np.arange(len(trial.frames_t))
    return trial.pixels, trial.encoders, {"frame": frames, "t": trial.frames_t}, meta


# -- backends, trials, scoring ---------------------------------------------------------------
_channels = itertools.count()


@contextlib.contextmanager
def open_backend(backend: str, truth: FingerParams, *, interface: str = "virtual",
                 channel: str | None = None, bitrate: int = 250_000, period: float = 0.01
                 ) -> Iterator[tuple[Any, Any]]:
    """The finger to drive, and the simulated finger behind it (None on hardware).

    ``sim``: the bare simulator. ``can``: the real CAN driver; on the ``virtual`` interface
    the simulated MC3001 drives answer in-process, on any other interface real drives do
    (or simulated ones started with ``python -m sim.can_server``).
    """
    from sim.finger import SimulatedFinger

    if backend == "sim":
        f = SimulatedFinger(truth, period=period)
        yield f, f
        return
    if backend != "can":
        raise ValueError(f"unknown backend {backend!r} (sim or can)")
    from drivers.bus import open_bus
    from drivers.finger import CANFinger

    sim_finger = sim_drives = sim_bus = None
    if interface == "virtual":
        from sim.can_drives import SimulatedBusDrives

        channel = channel or f"spfinger-{next(_channels)}"
        sim_bus = open_bus("virtual", channel)
        sim_finger = SimulatedFinger(truth, period=period)
        sim_drives = SimulatedBusDrives(sim_bus, sim_finger)
    bus = open_bus(interface, channel, bitrate)
    cf = CANFinger(bus, truth.limits, truth.speed_limits, period=period, bitrate=bitrate)
    try:
        with cf:
            yield cf, sim_finger
    finally:
        bus.shutdown()
        if sim_drives is not None:
            sim_drives.close()
            sim_bus.shutdown()


def score_trial(path: Path, plane: str, speed: float, trial: Trial) -> dict[str, Any]:
    """The paper's metrics of a filmed trial: ``measured`` (the camera, start aligned, prism
    scale) and, in simulation, ``true`` (a perfect camera: the true tip in the path's plane,
    start aligned) and ``true_absolute`` (not aligned)."""
    from planners.metrics import point_sigma, score_track

    out: dict[str, Any] = {}
    meta = trial.camera_meta
    log = trial.log
    moving = int(np.searchsorted(trial.frames_t, log.path_done - log.task_start + 1e-9))
    if trial.pixels is not None:
        track = track_in_path_frame(trial.pixels, path, plane, meta["px_per_mm"])
        sig = point_sigma(track - track[0], meta["px_per_mm"], meta["px_per_mm_sigma"],
                          meta["pixel_sigma"])
        out["measured"] = score_track(path, track, speed, meta["fps"], sig, moving).to_dict()
        out["track"] = track
    if trial.true_tips is not None:
        # "true": the paper's definitions measured by a perfect camera — the true tip in the
        # path's plane (depth is not part of the planar metrics), first frame on the path
        # start as the paper's jig did; "true_absolute": the same without that alignment,
        # which also counts the base-frame offset a calibration against an unknown
        # registration cannot pin down
        eu, ev, c = PLANES[plane]
        rel = trial.true_tips - c
        in_plane = c + (rel @ eu)[:, None] * eu + (rel @ ev)[:, None] * ev
        fps = meta.get("fps", 30.0)
        aligned = in_plane - in_plane[0] + path.waypoints[0]
        out["true"] = score_track(path, aligned, speed, fps, moving_frames=moving).to_dict()
        out["true_absolute"] = score_track(path, in_plane, speed, fps,
                                           moving_frames=moving).to_dict()
    return out


def combine_trials(scores: list[dict[str, Any]], which: str = "measured") -> dict[str, Any]:
    """Trials combined by inverse-variance weighting (the paper's Tables I–III)."""
    from planners.metrics import combine

    rows = [s[which] for s in scores if which in s]
    out: dict[str, Any] = {"trials": len(rows)}
    if not rows:        # hardware without a camera: tracks are scored later (`score`)
        for key in ("traj_max", "path_max", "start_end"):
            out[f"{key}_mm"] = out[f"{key}_sigma_mm"] = None
        return out
    for key in ("traj_max", "path_max", "start_end"):
        vals = [r[f"{key}_mm"] for r in rows]
        if any(v is None for v in vals):
            out[f"{key}_mm"] = out[f"{key}_sigma_mm"] = None
            continue
        x, s = combine(np.array(vals), np.array([r[f"{key}_sigma_mm"] for r in rows]))
        out[f"{key}_mm"], out[f"{key}_sigma_mm"] = x, s
    return out
