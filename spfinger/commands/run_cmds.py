"""``spfinger run-path``, ``spfinger score``, ``spfinger repeatability``.

The experiments themselves live in :mod:`spfinger.studies`; these only parse arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from spfinger.commands._args import (
    add_can_options,
    add_params_option,
    backend_from,
    dwell_seconds,
    in_path,
    int_at_least,
    out_path,
    params_or_nominal,
    positive_float,
)


def _scoring_args(p: argparse.ArgumentParser) -> None:
    _camera_arg(p)
    p.add_argument("--dwell", type=dwell_seconds, default=0.5, metavar="S",
                   help="the finger rests S seconds (0-10) at the start and at the end "
                        "(default 0.5); the start alignment and the start-end norm use the "
                        "mean of the frames at rest. 0: the paper's single first and last "
                        "frames")


def _camera_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera-calibration", type=in_path, metavar="CAL.json",
                   help="a parameter file from 'calibrate' on a static camera set of the "
                        "path's plane: its calibrated image-plane rotation undoes a camera "
                        "mounted slightly askew (the pixel ratio still comes from the prism; "
                        "nothing is fitted to the path). Default: none")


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
    add_params_option(r, "the controller's parameter file (default: the shipped nominal)")
    r.add_argument("--path", choices=("square", "circle", "step"), default="square",
                   help="which of the paper's paths (default square)")
    r.add_argument("--plane", choices=("flexion", "abduction"), default="flexion",
                   help="the plane the path lies in (default flexion)")
    r.add_argument("--speed", type=positive_float("mm/s"),
                   help="fingertip speed in mm/s (default: the paper's, 5 for the flexion "
                        "step, else 10); refused above what the motors can follow")
    r.add_argument("--trials", type=int_at_least(1, 1000), default=5,
                   help="number of runs (default 5)")
    r.add_argument("--planner", choices=("paper", "follow"), default="follow",
                   help="follow: path following with the drive model (default); paper: the "
                        "paper's Algorithm 2")
    r.add_argument("--seed", type=int, default=0, help="seed of the camera noise (default 0)")
    r.add_argument("--no-plots", action="store_true",
                   help="skip trials.png (default: the plot is written)")
    add_can_options(r)
    _scoring_args(r)
    r.add_argument("--out", type=out_path, required=True, metavar="DIR",
                   help="output directory")
    r.set_defaults(func=run_path_cmd)

    s = sub.add_parser(
        "score", help="score a measured track (a trajectory dataset) with the paper's metrics",
        description="Read a trajectory dataset (frame,u,v + sidecar with the path, the "
                    "camera's prism ratio and σ, fps) from any tracker and print/write the "
                    "paper's metrics: trajectory and path-following max errors, start-end "
                    "norm, with propagated uncertainties.")
    s.add_argument("track", type=in_path, metavar="TRACK.csv",
                   help="trajectory dataset CSV (its sidecar TRACK.json beside it)")
    s.add_argument("--out", type=out_path, help="write the metrics here (JSON; default: "
                                                "print only)")
    _camera_arg(s)
    s.set_defaults(func=score_cmd)

    q = sub.add_parser(
        "repeatability", help="the paper's repeatability study, nominal vs calibrated",
        description="The paper's protocol: six paths, five trials each (three for the "
                    "abduction circle), the flexion step at 5 mm/s and the rest at 10 mm/s, "
                    "for the nominal and the calibrated parameters and both planners, over "
                    "simulated CAN. Prints Tables I-III beside the paper's numbers and writes "
                    "DIR/summary.json and DIR/tables.txt.")
    q.add_argument("--nominal", type=in_path, metavar="PARAMS.json",
                   help="the uncalibrated parameter file (default: the shipped nominal)")
    q.add_argument("--calibrated", type=in_path, required=True, metavar="PARAMS.json",
                   help="the calibrated parameter file")
    q.add_argument("--planners", default="paper,follow",
                   help="comma-separated planners to run: paper and/or follow (default "
                        "paper,follow)")
    q.add_argument("--trials", type=int_at_least(1, 1000), default=None,
                   help="trials of every path (default: the paper's, 5 and 3 for the "
                        "abduction circle)")
    add_can_options(q)
    _scoring_args(q)
    q.add_argument("--out", type=out_path, required=True, metavar="DIR",
                   help="output directory")
    q.set_defaults(func=repeatability_cmd)

    t = sub.add_parser(
        "tables", help="Tables I-III from measured tracks (any number of trials per path)",
        description="Score every track (trajectory datasets, e.g. from 'spfinger track') as "
                    "'spfinger score' does, group them by path, plane, parameter file and "
                    "planner (their sidecars' path, plane, 'params' and 'planner'; 'spfinger "
                    "track --params-label --planner' records the last two), combine the "
                    "trials of each group as the simulator's repeatability does, and print "
                    "Tables I-III beside the paper's numbers. Writes DIR/summary.json and "
                    "DIR/tables.txt.")
    t.add_argument("--tracks", nargs="+", required=True, metavar="GLOB",
                   help="track files or quoted globs ('runs/*/trial*.csv')")
    t.add_argument("--camera-calibration", type=in_path, metavar="CAM.json",
                   help="a camera calibration whose image-plane rotation straightens the "
                        "tracks")
    t.add_argument("--out", type=out_path, required=True, metavar="DIR",
                   help="output directory")
    t.set_defaults(func=tables_cmd)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run_path_cmd(args: argparse.Namespace) -> int:
    from spfinger.kinematics.fileio import atomic_write_text, staged_outputs
    from spfinger.sim.truth import resolve_truth
    from spfinger.studies import (
        format_combined,
        run_path_study,
        write_path_study,
        write_trial_log,
    )

    params = params_or_nominal(args.params)
    truth = resolve_truth(args.truth)[0]
    backend = backend_from(args)
    out_dir = Path(args.out)
    marker = out_dir / "INCOMPLETE.json"
    done: list[int] = []

    def keep(k: int, trial: Any) -> None:
        # each trial's log as it completes: an aborted run keeps what was done
        write_trial_log(trial, out_dir / f"trial{k}_log.csv")
        done.append(k)

    try:
        study = run_path_study(params, args.path, args.plane, trials=args.trials,
                               speed=args.speed, planner=args.planner, backend=backend,
                               truth=truth, dwell_s=args.dwell,
                               camera_calibration=args.camera_calibration, seed=args.seed,
                               progress=_stderr, on_trial=keep)
        with staged_outputs() as out:
            write_path_study(study, out.dir(args.out), plot=not args.no_plots)
    except BaseException as exc:
        if done:
            atomic_write_text(marker, json.dumps(
                {"incomplete": True, "trials_done": done, "trials_asked": args.trials,
                 "stopped_by": " ".join(str(exc).split()) or type(exc).__name__},
                indent=2) + "\n")
            args.kept = [f"{out_dir} ({len(done)} of {args.trials} trials' logs; "
                         f"{marker.name} says the run stopped)"]
        raise
    if marker.exists():
        marker.unlink()
    if study.combined["trials"] == 0:
        print(f"ran {len(study.scores)} trials at {study.speed:g} mm/s; no camera on this "
              "backend: film the runs with any tracker and score the tracks with 'spfinger "
              "score TRACK.csv'")
    else:
        print(f"combined over {len(study.scores)} trials at {study.speed:g} mm/s: "
              + format_combined(study.combined))
    print(f"wrote {Path(args.out) / 'metrics.json'}"
          + ("" if args.no_plots else f", {Path(args.out) / 'trials.png'}")
          + " and per-trial logs")
    return 0


def score_cmd(args: argparse.Namespace) -> int:
    from spfinger.calib.datasets import load_dataset
    from spfinger.kinematics.fileio import atomic_write_text
    from spfinger.planners.paths import Polyline
    from spfinger.studies import format_scores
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
    print(format_scores({"measured": d}))
    if args.out:
        atomic_write_text(args.out, json.dumps(d, indent=2) + "\n")
    return 0


def repeatability_cmd(args: argparse.Namespace) -> int:
    from spfinger.kinematics import load_params
    from spfinger.sim.truth import resolve_truth
    from spfinger.studies import repeatability_study, repeatability_tables

    nominal = params_or_nominal(args.nominal)
    calibrated = load_params(args.calibrated)
    truth = resolve_truth(args.truth)[0]
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    rows = repeatability_study(nominal, calibrated, planners=planners, trials=args.trials,
                               backend=backend_from(args), truth=truth, dwell_s=args.dwell,
                               camera_calibration=args.camera_calibration, progress=_stderr)
    text = repeatability_tables(rows, planners)
    _write_tables(args.out, rows, text)
    print(text)
    print(f"wrote {Path(args.out) / 'summary.json'} and {Path(args.out) / 'tables.txt'}")
    return 0


def _write_tables(directory: str, rows: list[dict[str, Any]], text: str) -> None:
    """``summary.json`` and ``tables.txt`` into ``directory``, published together."""
    from spfinger.kinematics.fileio import atomic_write_text, staged_outputs

    with staged_outputs() as out:
        d = out.dir(directory)
        atomic_write_text(d / "summary.json", json.dumps(rows, indent=2) + "\n")
        atomic_write_text(d / "tables.txt", text + "\n")


def _is_track(path: str) -> bool:
    """A trajectory dataset: its sidecar says so (a run's motor logs have none)."""
    from spfinger.calib.datasets import sidecar_path
    from spfinger.kinematics import InputError
    from spfinger.kinematics.fileio import read_json

    side = sidecar_path(path)
    if not side.exists():
        return False
    try:
        meta = read_json(side)
    except InputError:
        return False
    return isinstance(meta, dict) and meta.get("kind") == "trajectory"


def tables_cmd(args: argparse.Namespace) -> int:
    import glob

    from spfinger.kinematics import InputError
    from spfinger.studies import repeatability_tables, track_tables

    files: list[str] = []
    for pattern in args.tracks:
        found = sorted(glob.glob(pattern)) if glob.has_magic(pattern) else [pattern]
        if not found:
            raise InputError("no track matches", column="--tracks", value=pattern)
        files += [f for f in found if not f.endswith(".json")]
    tracks = [f for f in files if _is_track(f)]
    if not tracks:
        raise InputError(f"none of the {len(files)} files matched is a track (a trajectory "
                         "dataset of 'spfinger track', with its sidecar)", column="--tracks",
                         value=" ".join(args.tracks))
    if len(tracks) < len(files):
        skipped = sorted(set(files) - set(tracks))
        print(f"skipped {len(skipped)} files that are not tracks (e.g. {skipped[0]})",
              file=sys.stderr)
    files = tracks
    rows = track_tables(files, args.camera_calibration)
    planners = sorted({r["planner"] for r in rows})
    text = repeatability_tables(rows, planners)
    _write_tables(args.out, rows, text)
    print(text)
    print(f"{len(files)} tracks in {len(rows)} groups; wrote {Path(args.out) / 'summary.json'}"
          f" and {Path(args.out) / 'tables.txt'}")
    return 0
