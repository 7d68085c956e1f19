"""``spfinger run-path``, ``spfinger score``, ``spfinger repeatability``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from spfinger.commands._args import dwell_seconds

#: The paper's Tables I–III: (path, plane) → (value, σ) in mm.
PAPER = {
    "traj": {("square", "flexion"): (1.46, 0.24), ("circle", "flexion"): (1.75, 0.24),
             ("step", "flexion"): (0.58, 0.13), ("square", "abduction"): (6.44, 0.31),
             ("circle", "abduction"): (5.77, 0.20), ("step", "abduction"): (2.51, 0.13)},
    "path": {("square", "flexion"): (1.46, 0.24), ("circle", "flexion"): (1.75, 0.24),
             ("step", "flexion"): (0.58, 0.13), ("square", "abduction"): (2.74, 0.30),
             ("circle", "abduction"): (2.80, 0.36), ("step", "abduction"): (2.01, 0.07)},
    "start_end": {("square", "flexion"): (0.13, 0.01), ("circle", "flexion"): (0.18, 0.01),
                  ("square", "abduction"): (0.39, 0.01), ("circle", "abduction"): (0.18, 0.01)},
}


def backend_args(p: argparse.ArgumentParser) -> None:
    """--backend/--interface/--channel/--bitrate/--truth: which finger to drive."""
    p.add_argument("--backend", choices=("sim", "can"), default="can",
                   help="can: the CAN driver (default; simulated drives on the virtual bus); "
                        "sim: the bare simulator")
    p.add_argument("--interface", default="virtual",
                   help="python-can interface for --backend can (virtual, udp_multicast, "
                        "pcan, socketcan, ...)")
    p.add_argument("--channel", default=None, help="python-can channel")
    p.add_argument("--bitrate", type=int, default=250_000)
    p.add_argument("--truth", help="the simulated finger's true geometry (default: the "
                                   "default truth, behind the shipped datasets)")


def _scoring_args(p: argparse.ArgumentParser) -> None:
    _camera_arg(p)
    p.add_argument("--dwell", type=dwell_seconds, default=0.5, metavar="S",
                   help="the finger rests S seconds at the start and at the end (default 0.5); "
                        "the start alignment and the start-end norm use the mean of the "
                        "frames at rest. 0: the paper's single first and last frames")


def _camera_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera-calibration", metavar="CAL.json",
                   help="a parameter file from 'calibrate' on a static camera set of the "
                        "path's plane: its calibrated image-plane rotation undoes a camera "
                        "mounted slightly askew (the pixel ratio still comes from the prism; "
                        "nothing is fitted to the path)")


def register(sub: Any) -> None:
    r = sub.add_parser(
        "run-path", help="run one of the paper's paths with a parameter file, and score it",
        description="Run N trials of a paper path (joint-space move to the start, then the "
                    "task-space path) with the controller using --params; on the simulated "
                    "finger a zoomed camera films each trial at 30 fps. The track is put into "
                    "the path's frame as the paper did (the start aligned with the path "
                    "start, the prism's pixel/mm ratio): no rotation or scale is fitted, so "
                    "a calibration error shows. The finger rests at the start and the end "
                    "(--dwell): the alignment and the start-end norm use the means of the "
                    "frames at rest. Writes DIR/metrics.json, per-trial CSV "
                    "logs and tracks, and a plot of the path with every trial overlaid.")
    r.add_argument("--params", help="controller parameter file (default: nominal)")
    r.add_argument("--path", choices=("square", "circle", "step"), default="square")
    r.add_argument("--plane", choices=("flexion", "abduction"), default="flexion")
    r.add_argument("--speed", type=float, help="mm/s (default: the paper's)")
    r.add_argument("--trials", type=int, default=5)
    r.add_argument("--planner", choices=("paper", "follow"), default="follow")
    r.add_argument("--seed", type=int, default=0)
    backend_args(r)
    _scoring_args(r)
    r.add_argument("--out", required=True, help="output directory")
    r.set_defaults(func=run_path_cmd)

    s = sub.add_parser(
        "score", help="score a measured track (a trajectory dataset) with the paper's metrics",
        description="Read a trajectory dataset (frame,u,v + sidecar with the path, the "
                    "camera's prism ratio and σ, fps) from any tracker and print/write the "
                    "paper's metrics: trajectory and path-following max errors, start-end "
                    "norm, with propagated uncertainties.")
    s.add_argument("track", help="trajectory dataset CSV")
    s.add_argument("--out", help="write the metrics here (JSON)")
    _camera_arg(s)
    s.set_defaults(func=score_cmd)

    q = sub.add_parser(
        "repeatability", help="the paper's repeatability study, nominal vs calibrated",
        description="The paper's protocol: six paths, five trials each (three for the "
                    "abduction circle), the flexion step at 5 mm/s and the rest at 10 mm/s, "
                    "for the nominal and the calibrated parameters and both planners, over "
                    "simulated CAN. Prints Tables I-III beside the paper's numbers and writes "
                    "DIR/summary.json.")
    q.add_argument("--nominal", help="nominal parameter file (default: shipped)")
    q.add_argument("--calibrated", required=True, help="calibrated parameter file")
    q.add_argument("--planners", default="paper,follow")
    q.add_argument("--trials", type=int, default=None, help="override the trial counts")
    backend_args(q)
    _scoring_args(q)
    q.add_argument("--out", required=True, help="output directory")
    q.set_defaults(func=repeatability_cmd)


def run_trials(params: Any, truth: Any, path_name: str, plane: str, speed: float,
               trials: int, planner: str, args: argparse.Namespace, seed: int = 0
               ) -> tuple[list[dict[str, Any]], list[Any]]:
    """Run and score ``trials`` trials; returns (scores, Trial objects)."""
    import numpy as np

    from spfinger.kinematics import FingerModel
    from spfinger.planners.control import Kinematics
    from spfinger.planners.paths import paper_path
    from spfinger.sim.measure import Camera
    from spfinger.workflows import camera_rotation, open_backend, run_trial, score_trial

    path = paper_path(path_name, plane)
    rotation = (camera_rotation(args.camera_calibration, plane)
                if getattr(args, "camera_calibration", None) else None)
    kin = Kinematics(FingerModel(params))
    rng = np.random.default_rng(seed)
    scores, runs = [], []
    with open_backend(args.backend, truth, interface=args.interface, channel=args.channel,
                      bitrate=args.bitrate) as (finger, sim_finger):
        cam = None
        if sim_finger is not None:
            cam = Camera.for_paths(truth, plane, path.waypoints.mean(axis=0))
        for _k in range(trials):
            if sim_finger is not None:
                sim_finger.clear_history()
            # the bare simulator or the simulated drives behind the bus (filmed), or
            # hardware (no camera: attach a track afterwards with `spfinger score`)
            trial = run_trial(finger, params, path, speed, mode=planner, camera=cam,
                              rng=rng, kin=kin, filmed=sim_finger, dwell_s=args.dwell)
            scores.append(score_trial(path, plane, speed, trial, rotation))
            runs.append(trial)
    return scores, runs


def run_path_cmd(args: argparse.Namespace) -> int:
    from spfinger.calib.datasets import write_dataset
    from spfinger.kinematics import load_params, nominal_params
    from spfinger.kinematics.fileio import atomic_write_text
    from spfinger.planners.paths import PAPER_SPEEDS, paper_path
    from spfinger.sim.truth import resolve_truth
    from spfinger.workflows import combine_trials, trajectory_dataset

    if args.trials < 1:
        from spfinger.kinematics import InputError

        raise InputError("--trials must be at least 1")
    params = load_params(args.params) if args.params else nominal_params()
    truth = resolve_truth(args.truth)[0]
    speed = args.speed or PAPER_SPEEDS.get((args.plane, args.path), 10.0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"running {args.trials} trials of the {args.plane} {args.path} at {speed:g} mm/s, "
          f"{args.planner} planner, {args.backend} backend", file=sys.stderr)
    scores, runs = run_trials(params, truth, args.path, args.plane, speed, args.trials,
                              args.planner, args, args.seed)
    path = paper_path(args.path, args.plane)
    for k, (trial, sc) in enumerate(zip(runs, scores, strict=True), start=1):
        a = trial.log.arrays()
        lines = ["t,phase,m1,m2,m3,c1,c2,c3,x_model,y_model,z_model,x_ref,y_ref,z_ref,scale"]
        for i in range(len(a["t"])):
            row = [a["t"][i], a["phase"][i], *a["encoders"][i], *a["commands"][i],
                   *a["model_tip"][i], *a["reference"][i], a["scale"][i]]
            lines.append(",".join(repr(float(v)) for v in row))
        atomic_write_text(out / f"trial{k}_log.csv", "\n".join(lines) + "\n")
        if trial.pixels is not None:
            pts, mot, extra, meta = trajectory_dataset(
                trial, path, args.plane, speed, {"planner": args.planner, "trial": k})
            write_dataset(out / f"trial{k}_track.csv", "trajectory", points=pts, motors=mot,
                          meta=meta, extra=extra)
        print(f"  trial {k}: " + _fmt_scores(sc), file=sys.stderr)
    combined = {"path": args.path, "plane": args.plane,
                "params": "calibrated" if args.params and "calibration" in params.extra
                else "nominal", "planner": args.planner, **combine_trials(scores),
                "alignment": _alignment(args)}
    if any("true" in s for s in scores):
        combined["true"] = combine_trials(scores, "true")
        combined["true_absolute"] = combine_trials(scores, "true_absolute")
    trials_json = [{k: v for k, v in s.items() if k != "track"} for s in scores]
    atomic_write_text(out / "metrics.json", json.dumps(
        {"trials": trials_json, "combined": combined}, indent=2) + "\n")
    _plot_trials(out / "trials.png", path, scores, f"{args.plane} {args.path}, "
                 f"{args.planner} planner, {speed:g} mm/s")
    if combined["trials"] == 0:
        print(f"ran {len(scores)} trials; no camera on this backend: film the runs with any "
              "tracker and score the tracks with 'spfinger score TRACK.csv'")
    else:
        print(f"combined over {len(scores)} trials: " + _fmt_row(combined))
    print(f"wrote {out / 'metrics.json'}, {out / 'trials.png'} and per-trial logs")
    return 0


def _fmt_scores(sc: dict[str, Any]) -> str:
    parts = []
    for which in ("measured", "true"):
        if which in sc:
            m = sc[which]
            se = "" if m["start_end_mm"] is None else f", start-end {m['start_end_mm']:.3f}"
            parts.append(f"{which}: traj {m['traj_max_mm']:.3f}, path {m['path_max_mm']:.3f}"
                         f"{se} mm")
    return "; ".join(parts)


def _fmt_row(c: dict[str, Any]) -> str:
    def v(key: str) -> str:
        x, s = c.get(f"{key}_mm"), c.get(f"{key}_sigma_mm")
        return "-" if x is None else f"{x:.3f} ± {s:.3f}"

    txt = f"traj {v('traj_max')}, path {v('path_max')}, start-end {v('start_end')} mm"
    if "true" in c:
        t = c["true"]
        se = "-" if t["start_end_mm"] is None else f"{t['start_end_mm']:.3f}"
        txt += (f" (true tip: traj {t['traj_max_mm']:.3f}, path {t['path_max_mm']:.3f}, "
                f"start-end {se})")
    return txt


def _plot_trials(file: Path, path: Any, scores: list[dict[str, Any]], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spfinger.kinematics.fileio import atomic_open
    from spfinger.planners.paths import PLANES

    eu, ev, _ = PLANES[path.plane]
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    import numpy as np

    P = path.point_at(np.linspace(0, path.length, 400))
    ax.plot(P @ eu, P @ ev, "k-", lw=2, label="desired path")
    for k, s in enumerate(scores, start=1):
        if "track" in s:
            T = s["track"]
            ax.plot(T @ eu, T @ ev, "-", lw=0.8, label=f"trial {k} (camera)")
    ax.set_aspect("equal")
    ax.set_xlabel("u (mm)")
    ax.set_ylabel("v (mm)")
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_open(file, "wb") as fh:
        fig.savefig(fh, format="png", dpi=100)
    plt.close(fig)


def _alignment(args: argparse.Namespace) -> dict[str, Any]:
    """How the camera tracks were put into the path's frame (recorded with the metrics)."""
    return {"start": f"mean of the frames at rest ({args.dwell:g} s dwell)" if args.dwell > 0
            else "first frame", "scale": "prism ratio",
            "camera_rotation_from": args.camera_calibration}


def score_cmd(args: argparse.Namespace) -> int:
    from spfinger.calib.datasets import load_dataset
    from spfinger.kinematics.fileio import atomic_write_text
    from spfinger.planners.paths import Polyline
    from spfinger.workflows import camera_rotation, score_camera_track

    ds = load_dataset(args.track, kind="trajectory")
    meta = ds.meta
    path = Polyline(meta["path"]["waypoints"], meta["path"].get("name", "path"), meta["plane"])
    rest = tuple(meta.get("rest_frames", (0, 0)))
    rotation = (camera_rotation(args.camera_calibration, meta["plane"])
                if args.camera_calibration else None)
    m, _ = score_camera_track(ds.points, path, meta["plane"], float(meta["path"]["speed_mm_s"]),
                              meta, rest, meta.get("moving_frames"), rotation)
    d = m.to_dict()
    print(_fmt_scores({"measured": d}))
    if args.out:
        atomic_write_text(args.out, json.dumps(d, indent=2) + "\n")
    return 0


def repeatability_cmd(args: argparse.Namespace) -> int:
    from spfinger.kinematics import load_params, nominal_params
    from spfinger.kinematics.fileio import atomic_write_text
    from spfinger.planners.paths import PAPER_SPEEDS
    from spfinger.sim.truth import resolve_truth
    from spfinger.workflows import camera_rotation, combine_trials

    nominal = load_params(args.nominal) if args.nominal else nominal_params()
    calibrated = load_params(args.calibrated)
    truth = resolve_truth(args.truth)[0]
    if args.camera_calibration:       # fail now, not after the flexion paths have run
        for plane in ("flexion", "abduction"):
            camera_rotation(args.camera_calibration, plane)
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for plane in ("flexion", "abduction"):
        for name in ("square", "circle", "step"):
            n = args.trials or (3 if (plane, name) == ("abduction", "circle") else 5)
            speed = PAPER_SPEEDS.get((plane, name), 10.0)
            for label, params in (("nominal", nominal), ("calibrated", calibrated)):
                for planner in planners:
                    print(f"  {plane} {name}: {label}, {planner} ({n} trials)",
                          file=sys.stderr, flush=True)
                    scores, _ = run_trials(params, truth, name, plane, speed, n, planner,
                                           args)
                    row = {"path": name, "plane": plane, "params": label, "planner": planner,
                           **combine_trials(scores), "alignment": _alignment(args)}
                    if name == "step":
                        row["start_end_mm"] = row["start_end_sigma_mm"] = None
                    row["true"] = combine_trials(scores, "true")
                    row["true_absolute"] = combine_trials(scores, "true_absolute")
                    rows.append(row)
    atomic_write_text(out / "summary.json", json.dumps(rows, indent=2) + "\n")
    text = tables(rows, planners)
    atomic_write_text(out / "tables.txt", text + "\n")
    print(text)
    print(f"wrote {out / 'summary.json'} and {out / 'tables.txt'}")
    return 0


def tables(rows: list[dict[str, Any]], planners: list[str]) -> str:
    """Tables I–III side by side with the paper's numbers (mm, ± σ)."""
    out = []
    for title, key, paper in (("Table I: max trajectory norm error", "traj_max", "traj"),
                              ("Table II: max path-following error", "path_max", "path"),
                              ("Table III: start-end norm", "start_end", "start_end")):
        out.append(title + " (mm; the paper's camera method ± σ; [a perfect camera: the true "
                   "tip, start aligned]; {absolute, not aligned})")
        head = f"  {'path':20s} {'paper':>13}"
        cols = [(p, pl) for p in ("nominal", "calibrated") for pl in planners]
        for p, pl in cols:
            head += f" | {p[:3] + '/' + pl:>30}"
        out.append(head)
        for plane in ("flexion", "abduction"):
            for name in ("square", "circle", "step"):
                if key == "start_end" and name == "step":
                    continue
                pv = PAPER[paper].get((name, plane))
                line = f"  {plane + ' ' + name:20s} " + (f"{pv[0]:5.2f} ± {pv[1]:4.2f}"
                                                         if pv else f"{'-':>13}")
                for p, pl in cols:
                    r = next(r for r in rows if (r["path"], r["plane"], r["params"],
                                                 r["planner"]) == (name, plane, p, pl))
                    x, s = r[f"{key}_mm"], r[f"{key}_sigma_mm"]
                    t, ta = r["true"][f"{key}_mm"], r["true_absolute"][f"{key}_mm"]
                    # start-end norms are hundredths of a mm: one more digit
                    d = 3 if key == "start_end" else 2
                    line += (f" | {x:5.{d}f} ± {s:4.{d}f} [{t:5.{d}f}] {{{ta:5.{d}f}}}"
                             if x is not None else f" | {'-':>30}")
                out.append(line)
        out.append("")
    return "\n".join(out)
