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
from typing import TYPE_CHECKING, Any

import numpy as np

from spfinger.kinematics import FingerModel, FingerParams
from spfinger.planners.control import Kinematics
from spfinger.planners.paths import PLANES, Path
from spfinger.planners.task import TrialLog, run_path

if TYPE_CHECKING:
    from spfinger.drivers.config import DriveConfig

__all__ = ["Trial", "camera_rotation", "combine_trials", "film", "open_backend", "run_trial",
           "score_camera_track", "score_trial", "track_in_path_frame", "trajectory_dataset"]


@dataclass
class Trial:
    """One filmed run.

    Attributes
    ----------
    log : the planner's log. frames_t : (F,) s, frame times from the start of the path
    (negative in the start dwell). pixels : (F, 2) the camera's track (with localisation
    noise), or None. true_tips : (F, 3) base frame (simulation only). encoders : (F, 3)
    readings at frames. camera_meta : what the experimenter knows of the camera (prism
    ratio, σ, fps). rest_frames : (frames at rest before the motion, frames at rest after it).
    """

    log: TrialLog
    frames_t: np.ndarray
    pixels: np.ndarray | None
    true_tips: np.ndarray | None
    encoders: np.ndarray
    camera_meta: dict[str, Any]
    rest_frames: tuple[int, int] = (0, 0)

    @property
    def moving_frames(self) -> int:
        """Frames from the start of the motion until the path was complete."""
        log = self.log
        done = log.path_done - log.task_start + 1e-9
        return int(np.count_nonzero((self.frames_t >= -1e-9) & (self.frames_t <= done)))


def film(finger: Any, camera: Any, t0: float, t1: float, rng: np.random.Generator,
         anchor: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames of the simulated camera between t0 and t1 (one frame exactly at ``anchor``,
    default t0): times, pixels, true tips."""
    anchor = t0 if anchor is None else anchor
    dt = 1.0 / camera.fps
    k = np.arange(np.ceil((t0 - anchor) / dt - 1e-9), np.floor((t1 - anchor) / dt + 1e-9) + 1)
    ts = anchor + k * dt
    tips = finger.tips_at(ts)
    return ts, camera.measure(tips, rng), tips


def run_trial(finger: Any, params: FingerParams, path: Path, speed: float, *,
              mode: str = "follow", estimator: bool = False, camera: Any = None,
              rng: np.random.Generator | None = None, kin: Kinematics | None = None,
              filmed: Any = None, dwell_s: float = 0.5) -> Trial:
    """Run ``path`` with the controller using ``params``; film it if ``camera`` is given.

    ``filmed`` is the simulated finger the camera looks at (default ``finger`` itself; over
    CAN, the simulated finger behind the drives). Filming covers the dwells at the start
    and the end as well as the motion.
    """
    kin = kin or Kinematics(FingerModel(params))
    rng = rng or np.random.default_rng(0)
    filmed = finger if filmed is None else filmed
    t_sim0 = filmed.t if camera is not None else 0.0
    log = run_path(finger, kin, path, speed, mode=mode, estimator=estimator, dwell_s=dwell_s)
    a = log.arrays()
    # the driven finger counts its own cycles (over CAN it is not the simulator): map its
    # clock onto the simulated finger's, which is the truth
    offset = t_sim0 - (log.t[0] - finger.period) if camera is not None and log.t else 0.0
    if camera is not None:
        ts, px, tips = film(filmed, camera, log.rest_start + offset, log.rest_end + offset,
                            rng, anchor=log.task_start + offset)
        ts = ts - offset
        meta = camera.metadata(rng)
    else:
        ts = a["t"][a["phase"] == 1]
        px, tips, meta = None, None, {}
    enc = np.stack([np.interp(ts, a["t"], a["encoders"][:, k]) for k in range(3)], axis=1)
    rel = ts - log.task_start
    rest = (int(np.count_nonzero(rel < -1e-9)),
            int(np.count_nonzero(rel > log.task_end - log.task_start + 1e-9)))
    return Trial(log, rel, px, tips, enc, meta, rest)


def track_in_path_frame(pixels: np.ndarray, path: Path, plane: str, px_per_mm: float,
                        rotation: np.ndarray | None = None, ref_frames: int = 1
                        ) -> np.ndarray:
    """Put a filmed track (F, 2 px) into the path's frame (F, 3 mm).

    The paper's method: pixels scaled by the prism ratio ``px_per_mm`` along the plane's
    image axes (u along the first in-plane axis, v against the second), and the start put
    on the path's start — the printed jig the paper used to align the start (with
    ``ref_frames`` > 1, the mean of that many first frames: the finger resting at the
    start). ``rotation`` (3, 3) is the image plane's orientation from a camera calibration
    (:func:`camera_rotation`; the model ``px = c + k·S·R·X``): with it, a camera mounted a
    little askew no longer turns the track, so that its misalignment does not pass for a
    tracking error. Nothing is fitted to the path either way: a calibration error shows.
    """
    eu, ev, _ = PLANES[plane]
    pixels = np.asarray(pixels, dtype=float)
    ref = pixels[: max(1, int(ref_frames))].mean(axis=0)
    k = float(px_per_mm)
    if rotation is not None:
        R = np.asarray(rotation, dtype=float)
        S = np.stack([eu, -ev])
        # pixels → base frame up to a translation: px = c + k S R X, with X in the plane
        A = k * (S @ R)[:, [np.argmax(np.abs(eu)), np.argmax(np.abs(ev))]]
        uv = np.linalg.solve(A, (pixels - ref).T).T
    else:
        uv = ((pixels - ref) @ np.diag([1.0, -1.0])) / k
    return path.waypoints[0] + uv[:, :1] * eu + uv[:, 1:2] * ev


def camera_rotation(params_file: str, plane: str) -> np.ndarray:
    """The image-plane rotation R (3, 3) of the ``plane`` camera in a calibrated parameter
    file (``calibrate`` on a static camera set of that plane writes it under ``cameras``).

    The path camera is the same mount zoomed in, so it shares R but not the pixel ratio
    (that still comes from the prism)."""
    from spfinger.kinematics import load_params
    from spfinger.kinematics.errors import ParameterError
    from spfinger.kinematics.sections import Cameras, section_of

    # load_params has validated the section; a file without one has no camera of any plane
    cams = section_of(load_params(params_file), Cameras) or Cameras({})
    try:
        return cams.rotation(plane)
    except ParameterError as exc:
        raise ParameterError(exc.message, source=str(params_file), column=exc.column) from None


def trajectory_dataset(trial: Trial, path: Path, plane: str, speed: float,
                       extra_meta: dict[str, Any]) -> tuple[np.ndarray, np.ndarray,
                                                            dict[str, np.ndarray],
                                                            dict[str, Any]]:
    """(points, motors, extra columns, sidecar) of a trial for ``write_dataset``."""
    meta = dict(trial.camera_meta)
    meta.update(extra_meta)
    meta["path"] = {"name": getattr(path, "name", "path"), "plane": plane,
                    "waypoints": path.waypoints.tolist(), "speed_mm_s": speed}
    meta["rest_frames"] = [int(r) for r in trial.rest_frames]
    meta["moving_frames"] = trial.moving_frames
    frames = np.arange(len(trial.frames_t))
    return trial.pixels, trial.encoders, {"frame": frames, "t": trial.frames_t}, meta


# -- backends, trials, scoring ---------------------------------------------------------------
_channels = itertools.count()


@contextlib.contextmanager
def open_backend(backend: str, truth: FingerParams, *, interface: str = "synchronous",
                 channel: str | None = None, bitrate: int = 250_000, period: float = 0.01,
                 bus_kwargs: dict[str, Any] | None = None,
                 limits: np.ndarray | None = None, speed_limits: np.ndarray | None = None,
                 realtime: bool | None = None, lag_s: Any = None,
                 drives: DriveConfig | None = None
                 ) -> Iterator[tuple[Any, Any]]:
    """The finger to drive, and the simulated finger behind it (None on hardware).

    ``sim``: the bare simulator. ``can``: the real CAN driver; on the in-process interfaces
    (``synchronous``: each frame delivered on the sender's thread, the default; ``virtual``:
    python-can's, a thread hand-off per frame as with a real adapter) the simulated MC3001
    drives answer in this process, on any other interface real drives do (or simulated
    ones started with ``spfinger sim-drives``). ``bus_kwargs`` go to
    python-can's bus (``port`` for ``udp_multicast``).

    ``limits`` / ``speed_limits``: what the CAN driver enforces — the controller's parameter
    file in use (default: the truth's, for a bare drive test). ``lag_s``: the drives' lags
    the driver keeps the braking distance for (default the driver's own, above the
    simulated ones; :func:`drive_lags` reads them from a parameter file's drive model).
    ``realtime``: pace the control loop to wall-clock periods; default on for every
    interface but the in-process ones, whose simulated drives run on simulated time (there
    a study runs faster than real time, with the same frames). ``drives``: the drive
    configuration (:class:`spfinger.drivers.config.DriveConfig`: node ids, units, host
    heartbeat, and its control period, which then replaces ``period``); None: defaults.
    """
    from spfinger.drivers.config import DriveConfig
    from spfinger.sim.finger import SimulatedFinger

    drives = drives if drives is not None else DriveConfig(bitrate=bitrate, period_s=period)
    period = drives.period_s
    if backend == "sim":
        f = SimulatedFinger(truth, period=period)
        # one cycle at rest first, as the CAN driver's start takes to learn the positions:
        # the two backends then run the same physics from the same instant
        f.command_velocities((0.0, 0.0, 0.0))
        f.sync()
        yield f, f
        return
    if backend != "can":
        from spfinger.kinematics.errors import InputError

        raise InputError(f"unknown backend {backend!r} (sim or can)")
    from spfinger.drivers.bus import IN_PROCESS, open_bus
    from spfinger.drivers.finger import CANFinger

    sim_finger = sim_drives = sim_bus = None
    in_process = interface in IN_PROCESS
    if in_process:
        from spfinger.sim.can_drives import SimulatedBusDrives

        channel = channel or f"spfinger-{next(_channels)}"
        sim_bus = open_bus(interface, channel)
        sim_finger = SimulatedFinger(truth, period=period)
        sim_drives = SimulatedBusDrives(sim_bus, sim_finger, node_ids=drives.node_ids)
    bus = open_bus(interface, channel, drives.bitrate, **(bus_kwargs or {}))
    paced = not in_process if realtime is None else realtime
    # the drives quick-stop 60 ms after the host's heartbeat stops; in-process simulated
    # drives step only on SYNC (a dead host cannot leave them moving), so there the watch
    # is armed with a second's patience that a loaded machine never trips by accident,
    # and the heartbeat every 0.25 s (its thread takes the GIL from the study each time)
    extra = {} if lag_s is None else {"lag_s": lag_s}
    cf = CANFinger(bus, truth.limits if limits is None else limits,
                   truth.speed_limits if speed_limits is None else speed_limits,
                   node_ids=drives.node_ids, units=drives.units, period=period,
                   bitrate=drives.bitrate, realtime=paced, **extra, host_id=drives.host_id,
                   eds=drives.eds, sync_watch=drives.sync_watch,
                   overrun_budget=drives.overrun_budget,
                   quick_stop_option=drives.quick_stop_option,
                   silent_periods=drives.silent_periods,
                   stopping=[a.stopping for a in drives.axes],
                   heartbeat_s=0.25 if in_process else drives.heartbeat_s,
                   heartbeat_timeout_s=1.0 if in_process else drives.heartbeat_timeout_s)
    try:
        with cf:
            yield cf, sim_finger
    finally:
        bus.shutdown()
        if sim_drives is not None:
            sim_drives.close()
            sim_bus.shutdown()


def drive_lags(params: FingerParams, period: float = 0.01) -> np.ndarray | None:
    """The braking lag (3,) s of each drive from a parameter file's drive model
    (``identify-drives``): its time constant plus its delay, with a quarter more for the
    fit's uncertainty; None without a drive model."""
    from spfinger.kinematics.sections import DriveModel, section_of

    model = section_of(params, DriveModel)
    if model is None:
        return None
    return 1.25 * (np.asarray(model.tau_s, dtype=float)
                   + period * np.asarray(model.delay_periods, dtype=float))


def score_camera_track(pixels: np.ndarray, path: Path, plane: str, speed: float,
                       meta: dict[str, Any], rest: tuple[int, int] = (0, 0),
                       moving: int | None = None, rotation: np.ndarray | None = None
                       ) -> tuple[Any, np.ndarray]:
    """The paper's metrics (:class:`spfinger.planners.metrics.TrialMetrics`) of a camera track
    (F, 2 px) with its sidecar ``meta`` (prism ratio and σ, pixel σ, fps), and the track in
    the path's frame (F, 3 mm). ``rest`` / ``moving``: see
    :func:`spfinger.planners.metrics.score_track`; ``rotation``: see :func:`track_in_path_frame`."""
    from spfinger.planners.metrics import point_sigma, rest_points, score_track, start_end_sigma

    k, sk, spx = meta["px_per_mm"], meta["px_per_mm_sigma"], meta["pixel_sigma"]
    track = track_in_path_frame(pixels, path, plane, k, rotation, ref_frames=rest[0])
    sig = point_sigma(track - path.waypoints[0], k, sk, spx, ref_frames=rest[0])
    a, b = rest_points(track, rest)
    se_sig = start_end_sigma(float(np.linalg.norm(b - a)), k, sk, spx, rest)
    return score_track(path, track, speed, float(meta["fps"]), sig, moving, rest=rest,
                       start_end_sigma_mm=se_sig), track


def score_trial(path: Path, plane: str, speed: float, trial: Trial,
                rotation: np.ndarray | None = None) -> dict[str, Any]:
    """The paper's metrics of a filmed trial: ``measured`` (the camera, start aligned, prism
    scale) and, in simulation, ``true`` (a perfect camera: the true tip in the path's plane,
    start aligned) and ``true_absolute`` (not aligned). The start is aligned, and the start
    and end points are taken, on the means of the frames at rest (``trial.rest_frames``);
    ``rotation`` is the camera's calibrated image-plane rotation (:func:`track_in_path_frame`)."""
    from spfinger.planners.metrics import rest_points, score_track

    out: dict[str, Any] = {}
    meta = trial.camera_meta
    rest = trial.rest_frames
    moving = trial.moving_frames
    if trial.pixels is not None:
        m, track = score_camera_track(trial.pixels, path, plane, speed, meta, rest, moving,
                                      rotation)
        out["measured"] = m.to_dict()
        out["track"] = track
    if trial.true_tips is not None:
        # "true": the paper's definitions measured by a perfect camera — the true tip in the
        # path's plane (depth is not part of the planar metrics), the start on the path
        # start as the paper's jig did; "true_absolute": the same without that alignment,
        # which also counts the base-frame offset a calibration against an unknown
        # registration cannot pin down
        eu, ev, c = PLANES[plane]
        rel = trial.true_tips - c
        in_plane = c + (rel @ eu)[:, None] * eu + (rel @ ev)[:, None] * ev
        fps = meta.get("fps", 30.0)
        aligned = in_plane - rest_points(in_plane, rest)[0] + path.waypoints[0]
        out["true"] = score_track(path, aligned, speed, fps, moving_frames=moving,
                                  rest=rest).to_dict()
        out["true_absolute"] = score_track(path, in_plane, speed, fps, moving_frames=moving,
                                           rest=rest).to_dict()
    return out


def combine_trials(scores: list[dict[str, Any]], which: str = "measured") -> dict[str, Any]:
    """Trials combined by inverse-variance weighting (the paper's Tables I–III), with the
    trials' standard deviation beside (``*_spread_mm``; None for a single trial)."""
    from spfinger.planners.metrics import combine

    rows = [s[which] for s in scores if which in s]
    out: dict[str, Any] = {"trials": len(rows)}
    if not rows:        # hardware without a camera: tracks are scored later (`score`)
        for key in ("traj_max", "path_max", "start_end"):
            out[f"{key}_mm"] = out[f"{key}_sigma_mm"] = None
        return out
    for key in ("traj_max", "path_max", "start_end"):
        vals = [r[f"{key}_mm"] for r in rows]
        if any(v is None for v in vals):
            out[f"{key}_mm"] = out[f"{key}_sigma_mm"] = out[f"{key}_spread_mm"] = None
            continue
        x, s = combine(np.array(vals), np.array([r[f"{key}_sigma_mm"] for r in rows]))
        out[f"{key}_mm"], out[f"{key}_sigma_mm"] = x, s
        # the trials' own scatter (sample standard deviation), beside the propagated σ:
        # a trial that scored far off shows here, not in the inverse-variance σ
        out[f"{key}_spread_mm"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else None
    return out
