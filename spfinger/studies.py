"""The paper's experiments as library functions: path runs, their outputs, the
repeatability study and its tables. The CLI's ``run-path``, ``repeatability`` and ``demo``
only parse arguments and call these.

Examples
--------
>>> from spfinger.kinematics import load_params
>>> from spfinger.studies import Backend, run_path_study, write_path_study
>>> params = load_params("calibrated.json")                           # doctest: +SKIP
>>> study = run_path_study(params, "square", "flexion", trials=3,
...                        backend=Backend("sim"))                   # doctest: +SKIP
>>> write_path_study(study, "out/run")                              # doctest: +SKIP
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from spfinger.kinematics import FingerModel, FingerParams
from spfinger.kinematics.errors import InputError
from spfinger.kinematics.fileio import atomic_open, atomic_write_text
from spfinger.kinematics.frames import PLANE_NAMES as _PLANES

if TYPE_CHECKING:
    from spfinger.drivers.config import DriveConfig

__all__ = [
    "PAPER_TABLES",
    "Backend",
    "PathStudy",
    "check_speed",
    "format_combined",
    "format_scores",
    "paper_task_paths",
    "paper_trial_counts",
    "plot_trials",
    "repeatability_study",
    "repeatability_tables",
    "run_path_study",
    "track_tables",
    "write_path_study",
    "write_trial_log",
]

#: The paper's Tables I–III: (path, plane) → (value, σ) in mm.
PAPER_TABLES = {
    "traj": {("square", "flexion"): (1.46, 0.24), ("circle", "flexion"): (1.75, 0.24),
             ("step", "flexion"): (0.58, 0.13), ("square", "abduction"): (6.44, 0.31),
             ("circle", "abduction"): (5.77, 0.20), ("step", "abduction"): (2.51, 0.13)},
    "path": {("square", "flexion"): (1.46, 0.24), ("circle", "flexion"): (1.75, 0.24),
             ("step", "flexion"): (0.58, 0.13), ("square", "abduction"): (2.74, 0.30),
             ("circle", "abduction"): (2.80, 0.36), ("step", "abduction"): (2.01, 0.07)},
    "start_end": {("square", "flexion"): (0.13, 0.01), ("circle", "flexion"): (0.18, 0.01),
                  ("square", "abduction"): (0.39, 0.01), ("circle", "abduction"): (0.18, 0.01)},
}

PATH_NAMES = ("square", "circle", "step")
PLANE_NAMES = _PLANES


@dataclass(frozen=True)
class Backend:
    """Which finger a study drives.

    Attributes
    ----------
    kind : {"can", "sim"}
        ``can``: the CAN driver (simulated drives on an in-process bus, ``synchronous``
        by default or python-can's ``virtual``, or real ones on any other interface);
        ``sim``: the bare simulator.
    interface, channel, bitrate : python-can's bus settings (bitrate in bit/s).
    bus_kwargs : further python-can bus arguments (``{"port": 43250}`` for
        ``udp_multicast``).
    drives : the drive configuration (node ids, units, control period, heartbeat;
        :func:`spfinger.drivers.config.load_drive_config`); None: the defaults.
    """

    kind: str = "can"
    interface: str = "synchronous"
    channel: str | None = None
    bitrate: int = 250_000
    bus_kwargs: dict[str, Any] = field(default_factory=dict)
    drives: DriveConfig | None = None

    def describe(self) -> str:
        return self.kind if self.kind == "sim" else f"{self.kind} ({self.interface})"

    def open(self, truth: FingerParams, params: FingerParams) -> Any:
        """:func:`spfinger.workflows.open_backend` on this backend, the driver enforcing
        the limits of ``params`` (the controller's parameter file) and keeping the braking
        distance of its drive model's lags, when it has one."""
        from spfinger.workflows import drive_lags, open_backend

        return open_backend(self.kind, truth, interface=self.interface,
                            channel=self.channel, bitrate=self.bitrate,
                            bus_kwargs=self.bus_kwargs, limits=params.limits,
                            speed_limits=params.speed_limits, lag_s=drive_lags(params),
                            drives=self.drives)


@dataclass
class PathStudy:
    """Trials of one paper path with one parameter file, scored.

    Attributes
    ----------
    path_name, plane, speed : the path (speed in mm/s).
    planner : ``paper`` or ``follow``.
    params_label : ``calibrated`` or ``nominal`` (what the controller ran with).
    scores : per trial, the metrics of :func:`spfinger.workflows.score_trial`.
    trials : the :class:`spfinger.workflows.Trial` of each run (logs, tracks).
    combined : the trials combined by inverse-variance weighting (measured; ``true`` and
        ``true_absolute`` in simulation).
    alignment : how the camera tracks were put into the path's frame.
    control_loop : over CAN, how the control loop ran in each trial
        (``{"per_trial": [...]}`` of :meth:`spfinger.drivers.finger.CANFinger.timing`:
        cycles, rate, jitter, overruns, paced or not); None on the bare simulator.
    """

    path_name: str
    plane: str
    speed: float
    planner: str
    params_label: str
    scores: list[dict[str, Any]]
    trials: list[Any]
    combined: dict[str, Any]
    alignment: dict[str, Any]
    control_loop: dict[str, Any] | None = None

    @property
    def path(self) -> Any:
        from spfinger.planners.paths import paper_path

        return paper_path(self.path_name, self.plane)

    def to_frame(self) -> Any:
        """Every trial's metrics and the combined ones as one long-form DataFrame
        (:func:`spfinger.study_frames.study_frame`)."""
        from spfinger.study_frames import study_frame

        return study_frame([self])


def check_speed(model: FingerModel, path: Any, speed: float) -> None:
    """Refuse a path speed the motors cannot follow with the model's speed limits.

    Parameters
    ----------
    model : the controller's model (its parameter file's speed limits count).
    path : the fingertip path (:func:`spfinger.planners.paths.paper_path`).
    speed : mm/s.

    Raises
    ------
    InputError
        When ``speed`` (mm/s) is not positive or exceeds the highest speed along the path
        (:func:`spfinger.planners.control.max_path_speed`), naming that limit.
    """
    from spfinger.planners.control import max_path_speed

    if not (np.isfinite(speed) and speed > 0):
        raise InputError("the path speed must be a positive number of mm/s",
                         column="--speed", value=speed)
    vmax = max_path_speed(model, path, model.params.speed_limits)
    if speed > vmax:
        raise InputError(f"the {path.plane} {path.name} can be followed at most at "
                         f"{vmax:.1f} mm/s with the parameter file's motor speed limits",
                         column="--speed", value=speed)


def _alignment(dwell_s: float, camera_calibration: str | None) -> dict[str, Any]:
    return {"start": f"mean of the frames at rest ({dwell_s:g} s dwell)" if dwell_s > 0
            else "first frame", "scale": "prism ratio",
            "camera_rotation_from": camera_calibration}


def run_path_study(params: FingerParams, path_name: str, plane: str, *, trials: int,
                   speed: float | None = None, planner: str = "follow",
                   backend: Backend | None = None, truth: FingerParams | None = None,
                   dwell_s: float = 0.5, camera_calibration: str | None = None,
                   seed: int = 0, progress: Callable[[str], None] | None = None,
                   on_trial: Callable[[int, Any], None] | None = None) -> PathStudy:
    """Run and score ``trials`` trials of a paper path with the controller using ``params``.

    Parameters
    ----------
    params : the controller's parameter file.
    path_name, plane : one of the paper's paths (square, circle, step; flexion, abduction).
    trials : number of runs (≥ 1).
    speed : mm/s (default: the paper's for that path).
    planner : ``follow`` (path following) or ``paper`` (Algorithm 2).
    backend : which finger (default: the CAN driver on simulated drives).
    truth : the simulated finger's true geometry (default: the default truth).
    dwell_s : rest at the start and the end (s); the alignment uses the frames at rest.
    camera_calibration : a parameter file from a static camera calibration of ``plane``:
        its image-plane rotation straightens the camera tracks.
    seed : seed of the camera noise.
    progress : called with a line when the trials start (inputs checked, the finger
        ready) and one per trial.
    on_trial : called as ``on_trial(k, trial)`` as each trial completes (k from 1; the
        :class:`spfinger.workflows.Trial`): to keep what was done when a later trial
        fails (:func:`write_trial_log`).

    Raises
    ------
    InputError
        On a bad path, plane, trial count or speed, before anything runs.
    """
    from spfinger.planners.control import Kinematics
    from spfinger.planners.paths import paper_path, paper_speed
    from spfinger.sim.measure import Camera
    from spfinger.sim.truth import default_truth
    from spfinger.workflows import (
        camera_rotation,
        combine_trials,
        run_trial,
        score_trial,
    )

    if path_name not in PATH_NAMES or plane not in PLANE_NAMES:
        raise InputError(f"no paper path {plane} {path_name} (paths {PATH_NAMES}, planes "
                         f"{PLANE_NAMES})")
    if trials < 1:
        raise InputError("at least one trial", column="--trials", value=trials)
    speed = paper_speed(plane, path_name) if speed is None else speed
    path = paper_path(path_name, plane)
    model = FingerModel(params)
    check_speed(model, path, speed)
    backend = backend or Backend()
    truth = truth or default_truth()
    rotation = camera_rotation(camera_calibration, plane) if camera_calibration else None
    kin = Kinematics(model)
    rng = np.random.default_rng(seed)
    scores, runs = [], []
    loops: list[dict[str, Any]] = []
    with backend.open(truth, params) as (finger, sim_finger):
        if progress is not None:
            progress(f"running {trials} trials of the {plane} {path_name} at {speed:g} "
                     f"mm/s, {planner} planner, {backend.describe()} backend")
        cam = None
        if sim_finger is not None:
            cam = Camera.for_paths(truth, plane, path.waypoints.mean(axis=0))
        for k in range(1, trials + 1):
            if sim_finger is not None:
                sim_finger.clear_history()
            first_cycle = len(getattr(finger, "cycle_times", ()))
            # the bare simulator or the simulated drives behind the bus (filmed), or
            # hardware (no camera: attach a track afterwards with `spfinger score`)
            trial = run_trial(finger, params, path, speed, mode=planner, camera=cam,
                              rng=rng, kin=kin, filmed=sim_finger, dwell_s=dwell_s)
            scores.append(score_trial(path, plane, speed, trial, rotation))
            runs.append(trial)
            if on_trial is not None:
                on_trial(k, trial)
            if hasattr(finger, "timing"):
                loops.append(finger.timing(first_cycle))
            if progress is not None:
                progress(f"  trial {k}: " + format_scores(scores[-1]))
        timing = {"per_trial": loops} if loops else None
    label = "calibrated" if "calibration" in params.extra else "nominal"
    combined = {"path": path_name, "plane": plane, "params": label, "planner": planner,
                **combine_trials(scores)}
    if any("true" in s for s in scores):
        combined["true"] = combine_trials(scores, "true")
        combined["true_absolute"] = combine_trials(scores, "true_absolute")
    return PathStudy(path_name, plane, speed, planner, label, scores, runs, combined,
                     _alignment(dwell_s, camera_calibration), timing)


_LOG_HEADER = "t,phase,m1,m2,m3,c1,c2,c3,x_model,y_model,z_model,x_ref,y_ref,z_ref,scale"


def write_trial_log(trial: Any, path: str | Path) -> None:
    """One trial's planner log (``t, phase, m1..m3, c1..c3``, the model's tip, the
    reference, the speed scale), atomically."""
    a = trial.log.arrays()
    lines = [_LOG_HEADER]
    for i in range(len(a["t"])):
        row = [a["t"][i], a["phase"][i], *a["encoders"][i], *a["commands"][i],
               *a["model_tip"][i], *a["reference"][i], a["scale"][i]]
        lines.append(",".join(repr(float(v)) for v in row))
    atomic_write_text(path, "\n".join(lines) + "\n")


def write_path_study(study: PathStudy, directory: str | Path, *, plot: bool = True
                     ) -> list[Path]:
    """Write a study's per-trial logs and tracks, ``metrics.json`` and the overlay plot.

    The directory is written file by file (each atomically); wrap the call in
    :func:`spfinger.kinematics.fileio.staged_outputs` to publish it all at once.

    Returns
    -------
    list of Path
        The files written.
    """
    from spfinger.calib.datasets import write_dataset
    from spfinger.workflows import trajectory_dataset

    out = Path(directory)
    files: list[Path] = []
    for k, trial in enumerate(study.trials, start=1):
        files.append(out / f"trial{k}_log.csv")
        write_trial_log(trial, files[-1])
        if trial.pixels is not None:
            pts, mot, extra, meta = trajectory_dataset(
                trial, study.path, study.plane, study.speed,
                {"planner": study.planner, "trial": k})
            files.append(out / f"trial{k}_track.csv")
            write_dataset(files[-1], "trajectory", points=pts, motors=mot, meta=meta,
                          extra=extra)
    trials_json = [{k: v for k, v in s.items() if k != "track"} for s in study.scores]
    files.append(out / "metrics.json")
    atomic_write_text(files[-1], json.dumps(
        {"trials": trials_json, "combined": {**study.combined, "alignment": study.alignment},
         "control_loop": study.control_loop}, indent=2) + "\n")
    if plot:
        files.append(out / "trials.png")
        plot_trials(files[-1], study.path, study.scores,
                    f"{study.plane} {study.path_name}, {study.planner} planner, "
                    f"{study.speed:g} mm/s (simulated finger)" if study.combined["trials"]
                    else f"{study.plane} {study.path_name}")
    return files


def format_scores(score: dict[str, Any]) -> str:
    """One trial's metrics in one line (mm)."""
    parts = []
    for which in ("measured", "true"):
        if which in score:
            m = score[which]
            se = "" if m["start_end_mm"] is None else f", start-end {m['start_end_mm']:.3f}"
            parts.append(f"{which}: traj {m['traj_max_mm']:.3f}, path {m['path_max_mm']:.3f}"
                         f"{se} mm")
    return "; ".join(parts) or "no camera"


def format_combined(c: dict[str, Any]) -> str:
    """Combined metrics in one line: value ± σ (inverse-variance weighting) and the trials'
    standard deviation, mm."""
    def v(key: str) -> str:
        x, s = c.get(f"{key}_mm"), c.get(f"{key}_sigma_mm")
        sd = c.get(f"{key}_spread_mm")
        return "-" if x is None else f"{x:.3f} ± σ {s:.3f}" + (
            "" if sd is None else f" (sd {sd:.3f})")

    txt = f"traj {v('traj_max')}, path {v('path_max')}, start-end {v('start_end')} mm"
    if "true" in c:
        t = c["true"]
        se = "-" if t["start_end_mm"] is None else f"{t['start_end_mm']:.3f}"
        txt += (f" (true tip: traj {t['traj_max_mm']:.3f}, path {t['path_max_mm']:.3f}, "
                f"start-end {se})")
    return txt


def plot_trials(file: str | Path, path: Any, scores: Sequence[dict[str, Any]],
                title: str) -> None:
    """The desired path and every trial's camera track in the path's plane (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spfinger.planners.paths import PLANES

    eu, ev, _ = PLANES[path.plane]
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    P = path.point_at(np.linspace(0, path.length, 400))
    ax.plot(P @ eu, P @ ev, "k-", lw=2, label="desired path")
    for k, s in enumerate(scores, start=1):
        if "track" in s:
            T = s["track"]
            ax.plot(T @ eu, T @ ev, "-", lw=0.8, label=f"trial {k} (camera)")
    ax.set_aspect("equal")
    ax.set_xlabel("u (mm)")
    ax.set_ylabel("v (mm)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_open(file, "wb") as fh:
        fig.savefig(fh, format="png", dpi=100)
    plt.close(fig)


def paper_trial_counts(trials: int | None = None) -> dict[tuple[str, str], int]:
    """Trials per (plane, path): the paper's five (three for the abduction circle), or
    ``trials`` for every path."""
    return {(plane, name): trials or (3 if (plane, name) == ("abduction", "circle") else 5)
            for plane in PLANE_NAMES for name in PATH_NAMES}


def repeatability_study(nominal: FingerParams, calibrated: FingerParams, *,
                        planners: Sequence[str] = ("paper", "follow"),
                        trials: int | None = None, backend: Backend | None = None,
                        truth: FingerParams | None = None, dwell_s: float = 0.5,
                        camera_calibration: str | None = None,
                        progress: Callable[[str], None] | None = None
                        ) -> list[dict[str, Any]]:
    """The paper's protocol for the nominal and the calibrated parameters.

    Six paths (:func:`paper_trial_counts` trials each; the flexion step at 5 mm/s, the rest
    at 10 mm/s), every planner of ``planners``. Returns one row per (path, plane, params,
    planner) with the combined metrics (measured, ``true``, ``true_absolute``).

    Raises
    ------
    InputError
        On an unknown planner or an unusable camera calibration, before anything runs.
    """
    from spfinger.workflows import camera_rotation

    bad = [p for p in planners if p not in ("paper", "follow")]
    if bad or not planners:
        raise InputError("planners are paper and/or follow", column="--planners",
                         value=",".join(planners))
    if camera_calibration:       # fail now, not after the flexion paths have run
        for plane in PLANE_NAMES:
            camera_rotation(camera_calibration, plane)
    rows = []
    for (plane, name), n in paper_trial_counts(trials).items():
        for label, params in (("nominal", nominal), ("calibrated", calibrated)):
            for planner in planners:
                if progress is not None:
                    progress(f"  {plane} {name}: {label}, {planner} ({n} trials)")
                st = run_path_study(params, name, plane, trials=n, planner=planner,
                                    backend=backend, truth=truth, dwell_s=dwell_s,
                                    camera_calibration=camera_calibration)
                row = {**st.combined, "params": label, "alignment": st.alignment}
                if name == "step":
                    row["start_end_mm"] = row["start_end_sigma_mm"] = None
                row.setdefault("true", {"traj_max_mm": None, "path_max_mm": None,
                                        "start_end_mm": None})
                row.setdefault("true_absolute", row["true"])
                rows.append(row)
    return rows


def repeatability_tables(rows: Sequence[dict[str, Any]], planners: Sequence[str]) -> str:
    """Tables I–III side by side with the paper's numbers (mm, ± σ)."""
    out = []
    for title, key, paper in (("Table I: max trajectory norm error", "traj_max", "traj"),
                              ("Table II: max path-following error", "path_max", "path"),
                              ("Table III: start-end norm", "start_end", "start_end")):
        out.append(title + " (mm; the paper's camera method ± σ, and the trials' s.d.; [a "
                   "perfect camera: the true tip, start aligned]; {absolute, not aligned})")
        head = f"  {'path':20s} {'paper':>13}"
        cols = [(p, pl) for p in ("nominal", "calibrated") for pl in planners]
        width = 39
        for p, pl in cols:
            head += f" | {p[:3] + '/' + pl:>{width}}"
        out.append(head)
        for plane in PLANE_NAMES:
            for name in PATH_NAMES:
                if key == "start_end" and name == "step":
                    continue
                pv = PAPER_TABLES[paper].get((name, plane))
                line = f"  {plane + ' ' + name:20s} " + (f"{pv[0]:5.2f} ± {pv[1]:4.2f}"
                                                         if pv else f"{'-':>13}")
                for p, pl in cols:
                    r = next((r for r in rows if (r["path"], r["plane"], r["params"],
                                                  r["planner"]) == (name, plane, p, pl)),
                             None)
                    if r is None:           # real tracks: not every path was filmed
                        line += f" | {'-':>{width}}"
                        continue
                    x, s = r[f"{key}_mm"], r[f"{key}_sigma_mm"]
                    sd = r.get(f"{key}_spread_mm")
                    t = r.get("true", {}).get(f"{key}_mm")
                    ta = r.get("true_absolute", {}).get(f"{key}_mm")
                    # start-end norms are hundredths of a mm: one more digit
                    d = 3 if key == "start_end" else 2
                    spread = f" sd {sd:4.{d}f}" if sd is not None else f"{'':>{d + 6}}"
                    if x is None:
                        line += f" | {'-':>{width}}"
                    elif t is None:
                        line += f" | {x:5.{d}f} ± {s:4.{d}f}{spread}{'':>16}"
                    else:
                        line += (f" | {x:5.{d}f} ± {s:4.{d}f}{spread} [{t:5.{d}f}] "
                                 f"{{{ta:5.{d}f}}}")
                out.append(line)
        out.append("")
    return "\n".join(out)


def track_tables(paths: Sequence[str], rotation_from: str | None = None
                 ) -> list[dict[str, Any]]:
    """Tables I–III rows from measured tracks (trajectory datasets, e.g. of ``spfinger
    track``): each scored as ``spfinger score`` scores it, then grouped by (path, plane,
    params, planner) from their sidecars (``params``: the label of the controller's
    parameter file, ``planner``) and combined as the simulator's repeatability combines
    its trials. Any number of trials per group.

    Raises
    ------
    InputError
        A track that is not a trajectory dataset, or whose path is not one of the paper's.
    """
    from spfinger.calib.datasets import load_dataset
    from spfinger.planners.paths import Polyline
    from spfinger.workflows import camera_rotation, combine_trials, score_camera_track

    groups: dict[tuple[str, str, str, str], list[dict[str, Any]]] = {}
    for src in paths:
        ds = load_dataset(src, kind="trajectory")
        meta = ds.meta
        name = str(meta["path"].get("name", ""))
        if name not in PATH_NAMES or meta["plane"] not in PLANE_NAMES:
            raise InputError(f"not one of the paper's paths ({name!r} in {meta['plane']!r})",
                             source=src, column="path")
        path = Polyline(meta["path"]["waypoints"], name, meta["plane"])
        rotation = camera_rotation(rotation_from, meta["plane"]) if rotation_from else None
        m, _ = score_camera_track(ds.points, path, meta["plane"],
                                  float(meta["path"]["speed_mm_s"]), meta,
                                  tuple(meta.get("rest_frames", (0, 0))),
                                  meta.get("moving_frames"), rotation)
        key = (name, meta["plane"], str(meta.get("params", "calibrated")),
               str(meta.get("planner", "follow")))
        groups.setdefault(key, []).append({"measured": m.to_dict()})
    rows = []
    for (name, plane, label, planner), scores in sorted(groups.items()):
        row = {"path": name, "plane": plane, "params": label, "planner": planner,
               **combine_trials(scores)}
        if name == "step":
            row["start_end_mm"] = row["start_end_sigma_mm"] = None
        rows.append(row)
    return rows


def paper_task_paths(params: Any, planes: list[str], points: int = 40) -> list[Any]:
    """The paper's six paths (those of ``planes``) as :class:`spfinger.calib.design.TaskPath`:
    ``points`` points along each, their motors from the IK of ``params``."""
    from spfinger.calib.design import TaskPath
    from spfinger.planners.paths import PLANES, paper_path

    model = FingerModel(params)
    out = []
    for plane in planes:
        eu, ev, _ = PLANES[plane]
        for name in ("square", "circle", "step"):
            path = paper_path(name, plane)
            tips = path.point_at(np.linspace(0.0, path.length, points))
            out.append(TaskPath(model.motors_from_tip(tips), np.stack([eu, ev])))
    return out
