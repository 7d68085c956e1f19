"""``spfinger collect`` and ``spfinger import``: from the finger and a measuring device to a
calibration dataset."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from spfinger.commands._args import (
    add_can_options,
    add_params_option,
    backend_from,
    in_path,
    int_at_least,
    number_in,
    out_path,
    params_or_nominal,
    positive_float,
)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "collect", help="drive the finger through poses and log its rest windows",
        description="Visit every pose of --poses (m1,m2,m3: the output of design-poses, or "
                    "any list), approached from the stated side; hold each until the "
                    "readings are still, then for a recording window and a short dwell. "
                    "The log (one row per pose: mean readings, the window on the control "
                    "loop's clock, the host's monotonic clock) is what 'spfinger import' "
                    "pairs a device recording with. The log is rewritten after every pose; "
                    "--resume carries on after an interruption. Any failure stops the "
                    "motors. On the simulated finger, --sim-device also writes what a "
                    "tracker filming the run would have recorded.")
    p.add_argument("--poses", type=in_path, required=True, metavar="POSES.csv",
                   help="motor targets, columns m1,m2,m3")
    add_params_option(p, "parameter file whose limits bound the poses (default: the "
                         "shipped nominal)")
    p.add_argument("--approach", choices=("direct", "below", "above", "both"),
                   default="below", help="side every axis arrives from (default below; "
                                         "both: each pose from both sides)")
    p.add_argument("--repeats", type=int_at_least(1, 100), default=1,
                   help="visits of each pose, 1-100 (default 1)")
    p.add_argument("--window", type=positive_float("s", 10.0), default=0.5,
                   help="recording window at each pose, s (default 0.5)")
    p.add_argument("--dwell", type=number_in(0.0, 10.0, "--dwell", "s"), default=0.3,
                   help="held on after the window before moving, s (default 0.3)")
    p.add_argument("--trigger", default="none",
                   help="none (a device that records all the time; default), prompt "
                        "(wait for Enter at each pose), or command:CMD (run CMD at each "
                        "pose; {pose}, {repeat}, {approach} are filled in)")
    p.add_argument("--resume", action="store_true",
                   help="keep the poses already in --out and visit the rest")
    add_can_options(p)
    p.add_argument("--sim-device", metavar="FORMAT:PATH",
                   help="simulated finger only: also write a tracker's recording of the "
                        "run, FORMAT generic, motive or c3d")
    p.add_argument("--sim-device-offset", type=number_in(-1e4, 1e4, "--sim-device-offset",
                                                         "s"), default=0.0,
                   help="the simulated tracker's clock offset, s (default 0)")
    p.add_argument("--sim-device-drift-ppm", type=number_in(-1e4, 1e4,
                                                            "--sim-device-drift-ppm", "ppm"),
                   default=0.0, help="the simulated tracker's clock drift, ppm (default 0)")
    p.add_argument("--out", type=out_path, required=True, metavar="LOG.csv",
                   help="the motor log")
    p.set_defaults(func=run_collect)

    p = sub.add_parser(
        "import", help="pair a device recording with a collect log into a dataset",
        description="Read a measuring device's recording (generic t,x,y,z CSV; OptiTrack "
                    "Motive CSV export; C3D), find its clock against the collect log's "
                    "(offset and drift, with their uncertainty: by cross-correlating the "
                    "tip's motion with the log's motor trace LOG.trace.csv, else by the "
                    "rests at every pose), "
                    "and write a 3-D calibration dataset: per pose the log's readings and "
                    "the device's mean point over the window, σ from the point's spread "
                    "there. Poses where the point moved or was not seen are left out and "
                    "named. A recording with a pose column is paired by pose id instead.")
    p.add_argument("recording", type=in_path, help="the device's file")
    p.add_argument("--from", dest="fmt",
                   choices=("generic", "motive", "c3d", "dlc", "track"), required=True,
                   help="the recording's format (dlc: a DeepLabCut CSV of a camera's video; "
                        "track: 'spfinger track' of a video without --path; both make a "
                        "planar dataset)")
    p.add_argument("--motor-log", type=in_path, required=True, metavar="LOG.csv",
                   help="the log of 'spfinger collect'")
    p.add_argument("--marker", help="marker / rigid body / point label, when the file has "
                                    "several")
    p.add_argument("--take", type=int_at_least(0), default=None,
                   help="the take of the log this recording is of, for a log of a resumed "
                        "collect (0 the first run, 1 the first resume, ...; default: the "
                        "log's only take)")
    p.add_argument("--length-unit", choices=("mm", "cm", "m", "in"), default="mm",
                   help="unit of a generic CSV's x,y,z (default mm; Motive and C3D state "
                        "theirs)")
    cam = p.add_argument_group("camera tracks (--from dlc)")
    cam.add_argument("--fps", type=positive_float("Hz", 10000.0), default=None,
                     help="the video's frame rate (a DeepLabCut CSV has frame numbers only)")
    cam.add_argument("--min-likelihood", type=number_in(0.0, 1.0, "--min-likelihood", ""),
                     default=0.9, help="DeepLabCut samples below it are missing (default "
                                       "0.9)")
    cam.add_argument("--plane", choices=("flexion", "abduction"), default=None,
                     help="the camera's plane")
    cam.add_argument("--px-per-mm", type=positive_float("px/mm", 1e5), default=None,
                     help="the camera's ratio (from the prism, e.g. 'spfinger track')")
    cam.add_argument("--px-per-mm-sigma", type=positive_float("px/mm", 1e5), default=None,
                     help="the σ of that ratio, px/mm")
    add_params_option(p, "the finger whose FK turns the log's motor trace into the tip's "
                         "speed for the clock (default: the shipped nominal; any close "
                         "geometry does)")
    p.add_argument("--out", type=out_path, required=True, metavar="DATASET.csv",
                   help="the calibration dataset (3-D)")
    p.set_defaults(func=run_import)

    p = sub.add_parser(
        "track", help="track the fingertip prism through a video into a trajectory dataset",
        description="The paper's measurement on a video file: the dark prism found on the "
                    "light background (from --seed-px on the first frame, else the darkest "
                    "blob), then frame to frame; the fingertip is its sub-pixel centroid "
                    "(abduction) or the middle of its left edge (flexion); the pixel/mm "
                    "ratio from the prism's side measured on every frame, with its σ; a "
                    "localisation σ per frame; frames where the prism is lost are marked "
                    "(and filled in between for the metrics). Writes a trajectory dataset "
                    "that 'spfinger score' takes.")
    p.add_argument("video", type=in_path, help="the video (any container OpenCV reads)")
    p.add_argument("--plane", choices=("flexion", "abduction"), required=True,
                   help="the view (sets the tracked point and the path's plane)")
    p.add_argument("--path", choices=("square", "circle", "step"), default=None,
                   help="the paper's path the finger ran: writes a trajectory dataset for "
                        "'score' and 'tables' (without it: a camera track of a collect "
                        "run's video, t,u,v, for 'import --from track')")
    p.add_argument("--speed", type=positive_float("mm/s"), default=None,
                   help="its speed, mm/s (default: the paper's)")
    p.add_argument("--point", choices=("centroid", "left_edge"), default=None,
                   help="tracked point (default: left_edge in the flexion view, centroid "
                        "in the abduction view, as the paper)")
    p.add_argument("--seed-px", default=None, metavar="X,Y",
                   help="the prism's pixel on the first frame (default: found)")
    p.add_argument("--prism-mm", type=positive_float("mm", 100.0), default=3.0,
                   help="the prism's side, mm (default 3)")
    p.add_argument("--px-per-mm", type=positive_float("px/mm", 1e5), default=None,
                   help="the camera's ratio measured otherwise (a ruler or a checkerboard "
                        "in the finger's plane), in place of the prism's: the prism's side "
                        "on a gamma-encoded video of a blurred edge is ~1 %% off")
    p.add_argument("--px-per-mm-sigma", type=positive_float("px/mm", 1e5), default=None,
                   help="the σ of --px-per-mm (default 0.3 %% of it)")
    p.add_argument("--lens", type=in_path, metavar="LENS.json",
                   help="a lens model ('spfinger lens'): the tracked pixels are undistorted "
                        "with it")
    p.add_argument("--rest-frames", default=None, metavar="R0,R1",
                   help="frames at rest before and after the motion (default: found from "
                        "the track)")
    p.add_argument("--params-label", default="calibrated",
                   help="which parameter file the controller used, as 'spfinger tables' "
                        "groups the tracks (default calibrated; e.g. nominal)")
    p.add_argument("--planner", choices=("paper", "follow"), default="follow",
                   help="the planner of the run, for 'spfinger tables' (default follow)")
    p.add_argument("--trial", type=int_at_least(1), default=1,
                   help="which trial of the path, when the video holds several (default "
                        "1; without --rest-frames the trials are found as the motions "
                        "between rests that look like the path)")
    p.add_argument("--moving-frames", type=int_at_least(2), default=None,
                   help="frames from the start of the motion until the path was complete "
                        "(default: the path's length over its speed at the video's rate, "
                        "which a planner that slows down exceeds: take it from the run)")
    p.add_argument("--out", type=out_path, required=True, metavar="TRACK.csv",
                   help="the trajectory dataset (sidecar TRACK.json beside it)")
    p.set_defaults(func=run_track)

    p = sub.add_parser(
        "lens", help="fit the camera's lens model from a checkerboard video",
        description="Film a printed checkerboard at varied tilts and positions with the "
                    "camera as it films the finger (same zoom, same focus); the inner "
                    "corners are found on every frame where the whole board shows, and "
                    "OpenCV's camera calibration fits the intrinsics and the distortion. "
                    "'spfinger track --lens' then undistorts the tracked pixels.")
    p.add_argument("video", type=in_path, help="the checkerboard video")
    p.add_argument("--pattern", required=True, metavar="COLSxROWS",
                   help="inner corners of the board, e.g. 8x6")
    p.add_argument("--square-mm", type=positive_float("mm", 1000.0), required=True,
                   help="the side of one square, mm")
    p.add_argument("--every", type=int_at_least(1, 1000), default=1,
                   help="use every n-th frame (default 1)")
    p.add_argument("--out", type=out_path, required=True, metavar="LENS.json",
                   help="the lens model")
    p.set_defaults(func=run_lens)


def run_collect(args: argparse.Namespace) -> int:
    from spfinger.collect import CollectOptions, collect, read_poses, trigger_from
    from spfinger.kinematics import InputError
    from spfinger.sim.truth import resolve_truth

    params = params_or_nominal(args.params)
    poses = read_poses(args.poses, params.limits)
    trigger = trigger_from(args.trigger)
    device = None
    if args.sim_device:
        fmt, sep, path = args.sim_device.partition(":")
        if not sep or fmt not in ("generic", "motive", "c3d") or not path:
            raise InputError("--sim-device is FORMAT:PATH, FORMAT generic, motive or c3d",
                             column="--sim-device", value=args.sim_device)
        device = (fmt, out_path(path))
    options = CollectOptions(approach=args.approach, repeats=args.repeats,
                             window_s=args.window, dwell_s=args.dwell)
    truth = resolve_truth(args.truth)[0]
    backend = backend_from(args)
    with backend.open(truth, params) as (finger, sim_finger):
        if device is not None and sim_finger is None:
            raise InputError("--sim-device needs a simulated finger (this backend drives "
                             "real drives)", column="--sim-device")
        print(f"collecting {len(poses)} poses on the {backend.describe()} backend",
              file=sys.stderr)
        before = _stat(args.out)
        try:
            rows = collect(finger, poses, args.out, options=options, limits=params.limits,
                           trigger=trigger, resume=args.resume,
                           progress=lambda s: print(s, file=sys.stderr, flush=True))
        except BaseException:
            if _stat(args.out) != before:        # this run wrote to the log
                args.kept = _kept_log(args.out)
            raise
        if device is not None:
            _write_sim_device(sim_finger, device, args)
    print(f"wrote {args.out} ({len(rows)} poses)")
    return 0


def _stat(path: str) -> tuple[int, int] | None:
    import os

    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return st.st_mtime_ns, st.st_size


def _kept_log(path: str) -> list[str]:
    """The log (and its trace) a stopped collect leaves, for the error line: the poses
    it holds are what --resume carries on from."""
    import csv
    import os

    from spfinger.collect import trace_path

    if not os.path.exists(path):
        return []
    with open(path, encoding="utf-8", newline="") as fh:
        n = sum(1 for _ in csv.DictReader(fh))
    kept = [f"{path} ({n} poses recorded: --resume carries on)"]
    if os.path.exists(trace_path(path)):
        kept.append(trace_path(path))
    return kept


def _write_sim_device(sim_finger: Any, device: tuple[str, str], args: argparse.Namespace
                      ) -> None:
    from spfinger.sim.mocap import record_mocap, write_c3d, write_generic_csv, write_motive_csv

    rec = record_mocap(sim_finger, offset_s=args.sim_device_offset,
                       drift_ppm=args.sim_device_drift_ppm)
    fmt, path = device
    {"generic": write_generic_csv, "motive": write_motive_csv, "c3d": write_c3d}[fmt](
        path, rec)
    print(f"wrote {path} (simulated {fmt} recording, {len(rec.t)} frames at "
          f"{rec.rate:g} Hz)", file=sys.stderr)


def run_import(args: argparse.Namespace) -> int:
    import numpy as np

    from spfinger.calib.datasets import sidecar_path, write_dataset
    from spfinger.calib.recordings import pair, read_motor_log, read_recording
    from spfinger.kinematics import InputError
    from spfinger.kinematics.fileio import read_json, staged_outputs

    planar = args.fmt in ("dlc", "track")
    camera: dict[str, Any] = {}
    if args.fmt == "track":       # the camera as the tracker measured it
        camera = {k: v for k, v in read_json(sidecar_path(args.recording)).items()
                  if k in ("plane", "px_per_mm", "px_per_mm_sigma", "fps")}
    for opt in ("plane", "px_per_mm", "px_per_mm_sigma", "fps"):
        if getattr(args, opt) is not None:
            camera[opt] = getattr(args, opt)
    if planar:
        for opt in ("plane", "px_per_mm", "px_per_mm_sigma", "fps"):
            if camera.get(opt) is None:
                raise InputError("a camera track makes a planar dataset: give --plane, "
                                 "--px-per-mm, --px-per-mm-sigma and --fps",
                                 column="--" + opt.replace("_", "-"))
    rec = read_recording(args.recording, args.fmt, marker=args.marker,
                         length_unit=args.length_unit, fps=camera.get("fps"),
                         min_likelihood=args.min_likelihood)
    log = read_motor_log(args.motor_log)
    takes = log.takes()
    if args.take is None and len(takes) > 1:
        raise InputError(f"the log holds {len(takes)} takes (a resumed collect: takes "
                         f"{', '.join(map(str, takes))}), each on a clock of its own: import "
                         "each take's recording with --take K", source=args.motor_log,
                         column="--take")
    take = takes[0] if args.take is None else args.take
    log = log.of_take(take)
    alignment, how = _clock(rec, log, args, take)
    paired = pair(rec, log, alignment)
    a = paired.alignment
    if a is not None:
        print(f"clock ({how}): device = {a.offset:+.4f} s + (1 {a.drift_ppm:+.1f} ppm) × log "
              f"(offset ± {1e3 * a.offset_sigma:.2f} ms at the run's middle; scatter "
              f"{1e3 * a.residual_s:.2f} ms over {a.poses} "
              f"{'segments' if how == 'motion' else 'poses'})", file=sys.stderr)
    else:
        print("paired by pose id", file=sys.stderr)
    for line in paired.rejected:
        print(f"left out: {line}", file=sys.stderr)
    meta: dict[str, Any] = {
        "made_by": "spfinger import", "units": {"m1": "rad", "m2": "mm", "m3": "mm"},
        "recording": str(args.recording), "format": args.fmt,
        "motor_log": str(args.motor_log), "take": take,
        "sigma_from": "the point's spread over each window / sqrt(samples)"}
    if planar:
        meta.update(camera, pixel_sigma=float(np.median(paired.sigma)))
    else:
        meta.update(frame="measurement (3-D device)", points_unit="mm")
    if a is not None:
        meta["clock"] = {"method": how, "offset_s": a.offset, "drift_ppm": a.drift_ppm,
                         "offset_sigma_s": a.offset_sigma, "scatter_s": a.residual_s,
                         "points": a.poses}
    with staged_outputs() as out:
        write_dataset(out.file(args.out), "planar" if planar else "3d",
                      points=paired.points, motors=paired.motors,
                      sigma=None if planar else paired.sigma, meta=meta,
                      extra={"pose": paired.pose, "approach": paired.approach},
                      sidecar=out.file(sidecar_path(args.out)))
    print(f"wrote {args.out} ({len(paired.points)} poses, {len(paired.rejected)} left out)")
    return 0


def _clock(rec: Any, log: Any, args: argparse.Namespace, take: int = 0) -> tuple[Any, str]:
    """The device clock: from the motion against the log's motor trace when there is
    one (sub-frame), else from the rests; None when the recording has pose ids."""
    import os

    from spfinger.calib.recordings import align, align_by_motion, read_motor_trace
    from spfinger.collect import trace_path
    from spfinger.kinematics import FingerModel, InputError

    if rec.pose is not None:
        return None, "pose ids"
    trace = trace_path(args.motor_log, take)
    if os.path.exists(trace):
        try:
            tr = read_motor_trace(trace)
            tips = FingerModel(params_or_nominal(args.params)).tip_from_motors(tr.motors)
            return align_by_motion(rec, tr, log, tips), "motion"
        except InputError as exc:
            print(f"note: {exc}; the clock from the rests instead", file=sys.stderr)
    return align(rec, log), "rests"


def _pair(text: str | None, column: str, kind: type) -> tuple[Any, Any] | None:
    from spfinger.kinematics import InputError

    if text is None:
        return None
    parts = text.split(",")
    try:
        a, b = (kind(p) for p in parts)
    except ValueError:
        raise InputError(f"{column} takes two numbers A,B", column=column,
                         value=text) from None
    return a, b


def run_track(args: argparse.Namespace) -> int:
    import numpy as np

    from spfinger.calib.datasets import sidecar_path, write_dataset
    from spfinger.calib.tracking import (
        despiked,
        moving_frames,
        noise_px,
        rest_frames,
        track_video,
    )
    from spfinger.kinematics.fileio import staged_outputs
    from spfinger.planners.paths import paper_path, paper_speed
    from spfinger.planners.task import TOLERANCE_MM

    point = args.point or ("left_edge" if args.plane == "flexion" else "centroid")
    seed = _pair(args.seed_px, "--seed-px", float)
    tr = track_video(args.video, point=point, seed_px=seed,
                     progress=lambda s: print(s, file=sys.stderr, flush=True))
    if args.lens:
        import dataclasses

        from spfinger.calib.lens import load_lens

        # the points and the prism's side as an ideal lens would show them (the side
        # stretched by the undistortion's local scale where the prism is)
        lens = load_lens(args.lens)
        seen = np.column_stack([tr.u, tr.v])
        und = lens.undistort_px(seen)
        tr = dataclasses.replace(tr, u=und[:, 0], v=und[:, 1],
                                 side_px=tr.side_px * lens.local_scale(seen))
    camera = _camera_meta(args, tr, point)
    if args.path is None:
        return _write_camera_track(args, tr, camera)
    path = paper_path(args.path, args.plane)
    speed = args.speed or paper_speed(args.plane, args.path)
    k, sk = camera["px_per_mm"], camera["px_per_mm_sigma"]
    given = _pair(args.rest_frames, "--rest-frames", int)
    if given is None:
        # the trial's own rests around its path (a video of a run also holds the move to
        # the path's start, and one of several trials each path between two rests)
        tr = _trial_of(tr, path, speed, k, args)
    tr = despiked(tr)
    camera.update(jumps=tr.jumps, lost_frames=[int(f) for f in tr.frame[tr.lost]],
                  pixel_sigma=max(camera["pixel_sigma"], noise_px(tr)))
    ok = ~tr.lost
    u = np.interp(tr.frame, tr.frame[ok], tr.u[ok])
    v = np.interp(tr.frame, tr.frame[ok], tr.v[ok])
    rest = given or rest_frames(tr, step_px=speed * k / tr.fps)
    # the motion from its first frame until the path was complete (a planner that slows
    # down takes longer than the path's length over its speed)
    moving = args.moving_frames or moving_frames(tr, rest, path_length_px=path.length * k,
                                                 tolerance_px=TOLERANCE_MM * k)
    _check_motion_is_the_path(tr, rest, moving, path, k, speed, args)
    meta: dict[str, Any] = {
        **camera,
        "projection": "orthographic; u grows along the plane's first axis, v against its "
                      "second (image rows grow downwards)",
        "path": {"name": args.path, "plane": args.plane,
                 "waypoints": path.waypoints.tolist(), "speed_mm_s": speed},
        "rest_frames": [int(r) for r in rest],
        "moving_frames": moving,
        "params": args.params_label, "planner": args.planner}
    with staged_outputs() as out:
        write_dataset(out.file(args.out), "trajectory", points=np.column_stack([u, v]),
                      meta=meta, extra={"frame": tr.frame, "t": tr.frame / tr.fps,
                                        "lost": tr.lost.astype(int)},
                      sidecar=out.file(sidecar_path(args.out)))
    found = "" if given else " (found)"
    print(f"wrote {args.out} ({len(tr.frame)} frames, {int(tr.lost.sum())} lost, "
          f"{tr.jumps} jumps, {tr.dropped} dropped; {k:.3f} ± {sk:.3f} px/mm "
          f"{meta['px_per_mm_from']}; localisation σ {meta['pixel_sigma']:.3f} px; rest "
          f"frames {rest[0]}, {rest[1]}{found}, moving frames {moving}"
          f"{'' if args.moving_frames else found})")
    return 0


def run_lens(args: argparse.Namespace) -> int:
    from spfinger.calib.lens import lens_from_checkerboard_video
    from spfinger.kinematics import InputError

    try:
        cols, rows = (int(v) for v in args.pattern.lower().split("x"))
    except ValueError:
        raise InputError("--pattern is COLSxROWS, e.g. 8x6", column="--pattern",
                         value=args.pattern) from None
    lens = lens_from_checkerboard_video(args.video, (cols, rows), args.square_mm,
                                        every=args.every,
                                        progress=lambda s: print(s, file=sys.stderr))
    lens.save(args.out)
    print(f"wrote {args.out}: {lens.views} views, corner RMS {lens.rms_px:.3f} px; focal "
          f"{lens.K[0, 0]:.1f} px, principal point ({lens.K[0, 2]:.1f}, {lens.K[1, 2]:.1f}), "
          f"distortion {', '.join(f'{d:.4g}' for d in lens.dist)}")
    return 0


def _camera_meta(args: argparse.Namespace, tr: Any, point: str) -> dict[str, Any]:
    """What a tracked video says about its camera, for either kind of output: the ratio
    from the prism and its σ, the median localisation σ, the rate, the lost frames."""
    import numpy as np

    from spfinger.calib.tracking import noise_px
    from spfinger.kinematics import InputError

    gap = tr.outline_ratio() - 1.0
    if abs(gap) > _OUTLINE_GAP:
        # the ratio and the point come from the grey-weighted face: something grey beside
        # it (a cast shadow, glare, a translucent part) weighs in and scales the track
        raise InputError(
            f"the prism is not a clean dark square on its background: its grey-weighted "
            f"side is {100 * gap:+.1f} % off its outline's (a cast shadow or glare beside "
            "it?): light it evenly from the camera's side, or film it against a plain "
            "background", source=str(args.video))
    texture = float(np.median(tr.texture[~tr.lost])) if tr.texture is not None else 0.0
    if texture > _TEXTURE_LIMIT:
        # what the background does under the prism's grey edge is not known: a pattern
        # there moves the weighted centre by up to a pixel, unseen by the track's noise
        raise InputError(
            f"the background around the prism has structure at its scale ({100 * texture:.1f}"
            " % of the contrast beyond the pixel noise: texture, print, a pattern): it would "
            "move the tracked point by up to a pixel; film the prism against a plain "
            "background", source=str(args.video))
    k, sk = tr.px_per_mm(args.prism_mm)
    if args.px_per_mm is not None:
        k = args.px_per_mm
        sk = args.px_per_mm_sigma if args.px_per_mm_sigma is not None else 0.003 * k
    elif args.px_per_mm_sigma is not None:
        raise InputError("--px-per-mm-sigma is the σ of --px-per-mm: give both",
                         column="--px-per-mm-sigma", value=args.px_per_mm_sigma)
    # the σ each frame's image noise implies, or the scatter the track itself shows
    # (a codec, shake, texture and the finger's dither at rest), whichever is larger: a
    # lossy codec smooths the image noise away, not the error
    model = float(np.median(tr.sigma_px[~tr.lost]))
    return {"made_by": "spfinger track", "video": str(args.video), "plane": args.plane,
            "px_per_mm": k, "px_per_mm_sigma": sk,
            "px_per_mm_from": "from the prism" if args.px_per_mm is None else "as given",
            "pixel_sigma": max(model, noise_px(tr), _SIGMA_FLOOR_PX),
            "pixel_sigma_image": model, "fps": tr.fps, "jumps": tr.jumps,
            "dropped_frames": tr.dropped,
            "prism_mm": args.prism_mm, "point": point,
            "lost_frames": [int(f) for f in tr.frame[tr.lost]],
            "lens": str(args.lens) if args.lens else None}


#: how far the grey-weighted side of the prism may lie from its outline's, the blur's
#: rounded corners allowed for (clean faces of rendered, H.264-encoded, vignetted,
#: textured or gamma-encoded videos: within 0.45 %; a cast shadow beside the prism at 35 %
#: depth: 1.9 %, and the ratio 3.9 % off)
_OUTLINE_GAP = 0.01


#: the most background structure around the prism accepted, over the contrast (plain
#: backgrounds, H.264 crf 23–30, vignetting: at most 0.6 %; a background textured at 7 %
#: of the contrast: 4.4 %, and the point 1.2 px off)
_TEXTURE_LIMIT = 0.02


#: the smallest localisation σ a track reports, px (sub-pixel centroids of real videos are
#: not better than a few hundredths)
_SIGMA_FLOOR_PX = 0.02


def _trial_of(tr: Any, path: Any, speed: float, k: float, args: argparse.Namespace) -> Any:
    """The part of the track around the trial's path: of the motions between rests, those
    that last at least half the path's time and span it within a factor 1.6 are trials;
    ``--trial`` picks one (default the first), from the end of the motion before it to the
    start of the motion after it."""
    import numpy as np

    from spfinger.calib.tracking import cropped, motions
    from spfinger.kinematics import InputError
    from spfinger.planners.paths import PLANES

    segs = motions(tr, step_px=speed * k / tr.fps)
    eu, ev, _ = PLANES[path.plane]
    want = float(np.linalg.norm([np.ptp(path.waypoints @ eu), np.ptp(path.waypoints @ ev)]))
    ok = ~tr.lost
    trials = []
    for a, b in segs:
        sel = ok.copy()
        sel[:a] = sel[b + 1:] = False
        if np.count_nonzero(sel) < 2:
            continue
        span = float(np.hypot(np.ptp(tr.u[sel]), np.ptp(tr.v[sel]))) / k
        if (b - a + 1) / tr.fps >= 0.5 * path.length / speed and \
                1 / 1.6 <= span / want <= 1.6:
            trials.append((a, b))
    if not trials:
        raise InputError(f"no motion in the video looks like the {path.plane} {path.name} "
                         f"at {speed:g} mm/s ({len(segs)} motions between rests, none "
                         "lasting half its time and spanning its size): the wrong --path, "
                         "--plane or --speed, or a video that stops before the path ends?",
                         source=args.video)
    if args.trial > len(trials):
        raise InputError(f"the video holds {len(trials)} trials of the {path.name}",
                         source=args.video, column="--trial", value=args.trial)
    if len(trials) > 1:
        print(f"{len(trials)} trials of the {path.name} in the video: tracking trial "
              f"{args.trial} (--trial picks another)", file=sys.stderr)
    a, b = trials[args.trial - 1]
    i = segs.index((a, b))
    first = segs[i - 1][1] + 1 if i > 0 else 0
    last = segs[i + 1][0] - 1 if i + 1 < len(segs) else len(tr.frame) - 1
    return cropped(tr, first, last)


def _check_motion_is_the_path(tr: Any, rest: tuple[int, int], moving: int, path: Any,
                              k: float, speed: float, args: argparse.Namespace) -> None:
    """The track must look like the path it is said to be: its motion's extent within a
    factor 1.6 of the path's, and its duration at least half the path's at its speed (a
    wrong --path, a wrong --plane's point, a wrong --prism-mm, or a video cut short)."""
    import numpy as np

    from spfinger.kinematics import InputError
    from spfinger.planners.paths import PLANES

    ok = ~tr.lost
    at = np.arange(len(tr.frame))
    sel = ok & (at >= rest[0]) & (at < rest[0] + moving)
    if np.count_nonzero(sel) < 2:
        raise InputError("the prism was not seen during the motion", source=args.video)
    seen = np.array([np.ptp(tr.u[sel]), np.ptp(tr.v[sel])]) / k
    eu, ev, _ = PLANES[path.plane]
    wp = path.waypoints
    want = np.array([np.ptp(wp @ eu), np.ptp(wp @ ev)])
    ratio = float(np.linalg.norm(seen) / np.linalg.norm(want))
    if not 1 / 1.6 <= ratio <= 1.6:
        raise InputError(
            f"the motion spans {seen[0]:.1f} × {seen[1]:.1f} mm where the {path.plane} "
            f"{path.name} spans {want[0]:.1f} × {want[1]:.1f} mm: the wrong --path or "
            f"--plane, or a prism not {args.prism_mm:g} mm (--prism-mm)?", source=args.video)
    duration = moving / tr.fps
    if duration < 0.5 * path.length / speed:
        raise InputError(
            f"the motion lasts {duration:.2f} s where the {path.name} takes "
            f"{path.length / speed:.2f} s at {speed:g} mm/s: a video cut short, the wrong "
            "--speed or --path, or frames given wrongly (--rest-frames, --moving-frames)?",
            source=args.video)


def _write_camera_track(args: argparse.Namespace, tr: Any, meta: dict[str, Any]) -> int:
    """A video of a collect run tracked: ``t,u,v`` per frame (empty where the prism was
    lost) and a sidecar with the camera as measured, for ``import --from track``."""
    import json

    from spfinger.calib.datasets import sidecar_path
    from spfinger.kinematics.fileio import atomic_write_text, staged_outputs

    lines = ["frame,t,u,v"] + [
        f"{f},{f / tr.fps:.6f}," + ("," if lost else f"{u:.4f},{v:.4f}")
        for f, u, v, lost in zip(tr.frame, tr.u, tr.v, tr.lost, strict=True)]
    with staged_outputs() as out:
        atomic_write_text(out.file(args.out), "\n".join(lines) + "\n")
        atomic_write_text(out.file(sidecar_path(args.out)), json.dumps(meta, indent=2) + "\n")
    print(f"wrote {args.out} (a camera track: {len(tr.frame)} frames, {int(tr.lost.sum())} "
          f"lost; {meta['px_per_mm']:.3f} ± {meta['px_per_mm_sigma']:.3f} px/mm "
          f"{meta['px_per_mm_from']})")
    return 0
