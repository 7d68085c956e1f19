"""``spfinger simulate``: static calibration datasets from the simulated finger."""

from __future__ import annotations

import argparse
import hashlib
import math
from typing import Any

from spfinger.commands._args import (
    add_params_option,
    dwell_seconds,
    in_path,
    int_at_least,
    number_in,
    out_path,
    params_or_nominal,
    positive_float,
)

#: the fields of spfinger.sim.drive.DriveEffects (a test holds them equal): listed here so
#: that building the parser, and so `spfinger --help`, imports no numpy
EFFECT_NAMES = ("lag", "velocity_gain", "speed_limit", "quantisation", "hall_error",
                "backlash", "play")


def register(sub: Any) -> None:
    effects = ", ".join(EFFECT_NAMES)
    p = sub.add_parser(
        "simulate", help="make a calibration or trajectory dataset on the simulated finger",
        description="Drive the simulated finger to N poses, let it settle, read its encoders "
                    "and measure the fingertip: with a 3-D point device (--kind 3d, points in "
                    "mm in the device's frame) or the paper's camera in one plane (--kind "
                    "flexion|abduction, pixels plus a sidecar with the prism ratio). Writes "
                    "OUT (CSV) and its sidecar OUT.json. The true geometry is never written "
                    "next to the data: pass --truth-out to keep it.")
    p.add_argument("--kind", choices=("3d", "flexion", "abduction", "trajectory"),
                   default="3d", help="3d points (default), a static camera set in one "
                   "plane, or a filmed path run (trajectory: see --path/--plane/--planner)")
    p.add_argument("--poses", type=int_at_least(1, 100_000), default=60, metavar="N",
                   help="number of poses (default 60)")
    p.add_argument("--noise-mm", type=number_in(0.0, 10.0, "noise σ", "mm"), default=None,
                   help="measurement noise σ in mm (3d default 0.1; for the camera it is "
                        "converted to pixels with the true ratio)")
    p.add_argument("--noise-px", type=number_in(0.0, 1000.0, "noise σ", "px"), default=2.0,
                   help="camera localisation noise σ in px (default 2; the paper saw 1-3)")
    p.add_argument("--seed", type=int, default=0, help="seed of poses and noise (default 0)")
    p.add_argument("--sampling", choices=("random", "grid"), default="random",
                   help="3d sets: poses drawn uniformly in the motor box (random, default) "
                        "or on a regular grid of about --poses points (grid)")
    p.add_argument("--pose-list", type=in_path, metavar="POSES.csv",
                   help="CSV with columns m1,m2,m3 (rad, mm, mm): the poses to visit, e.g. "
                        "from 'design-poses' (default: drawn, see --sampling)")
    p.add_argument("--truth", type=in_path, metavar="TRUTH.json",
                   help="true geometry to use (a parameter file; its registration is the 3-D "
                        "device frame). Default: the default truth")
    p.add_argument("--truth-seed", type=int, default=None,
                   help="draw the true geometry with this seed (default: the simulated "
                        "finger's default truth, the one behind the shipped datasets)")
    p.add_argument("--truth-out", type=out_path, metavar="TRUTH.json",
                   help="write the true geometry used here, kept apart from the data "
                        "(default: not written)")
    p.add_argument("--repeats", type=int_at_least(1, 1000), default=1,
                   help="measurements per pose (default 1)")
    p.add_argument("--approach", choices=("direct", "below", "above", "both"),
                   default="direct", help="side from which each pose is approached, so "
                                          "backlash shows (default direct)")
    p.add_argument("--ideal", action="store_true",
                   help="switch off every non-ideal drive effect (with --noise-mm 0 a 3d set "
                        "then reproduces the truth's FK exactly)")
    p.add_argument("--without", default="", metavar="EFFECT[,EFFECT]",
                   help=f"switch off some drive effects: {effects} (default: none)")
    p.add_argument("--axis-tilt-deg", type=number_in(0.0, 10.0, "--axis-tilt-deg", "deg"),
                   default=0.0, metavar="DEG",
                   help="static sets: tilt the true finger's four flexion axes (q2, β, q3, "
                        "q4) by DEG each in random directions (seeded by --seed; the "
                        "directions are truth and are not written; default 0: as drawn)")
    t = p.add_argument_group("trajectory sets")
    t.add_argument("--path", choices=("square", "circle", "step"), default="square",
                   help="which of the paper's paths (default square)")
    t.add_argument("--plane", choices=("flexion", "abduction"), default="flexion",
                   help="the plane of the path and the camera (default flexion)")
    t.add_argument("--speed", type=positive_float("mm/s"), default=None,
                   help="fingertip speed in mm/s (default: the paper's, 5 for the flexion "
                        "step, else 10)")
    t.add_argument("--planner", choices=("paper", "follow"), default="paper",
                   help="paper: Algorithm 2 as in the paper (default); follow: path "
                        "following")
    add_params_option(t, "the controller's parameter file (default: the shipped nominal, "
                         "i.e. uncalibrated as in the paper)")
    t.add_argument("--trial", type=int_at_least(1), default=1,
                   help="trial number, recorded in the sidecar (default 1)")
    t.add_argument("--dwell", type=dwell_seconds, default=0.5, metavar="S",
                   help="rest S seconds at the start and the end, filmed (default 0.5; the "
                        "sidecar's rest_frames says how many frames)")
    t.add_argument("--video-k1", type=number_in(-1.0, 1.0, "--video-k1", ""), default=0.0,
                   help="radial lens distortion of the rendered video (default 0: an ideal "
                        "lens; e.g. -0.2 bends the frame's edges by several px)")
    t.add_argument("--checkerboard-video", type=out_path, metavar="CB.avi",
                   help="with --video: also a checkerboard video through the same lens "
                        "(8x6 inner corners, 10 mm squares), for 'spfinger lens'")
    t.add_argument("--video", type=out_path, metavar="VIDEO.avi",
                   help="also render the filmed run as a video of the fingertip prism "
                        "(lossless FFV1 AVI; the prism's centroid, or in the flexion view "
                        "the middle of its left edge, on the camera's noise-free pixel), "
                        "for 'spfinger track'")
    p.add_argument("--out", type=out_path, required=True, metavar="OUT.csv",
                   help="output dataset CSV (its sidecar OUT.json beside it)")
    p.set_defaults(func=run)


def _write(args: argparse.Namespace, kind: str, truth: Any,
           also: Any = None, **data: Any) -> None:
    """The dataset, its sidecar, (asked for) the truth and whatever ``also(out)`` stages,
    published together."""
    from spfinger.calib.datasets import sidecar_path, write_dataset
    from spfinger.kinematics import save_params
    from spfinger.kinematics.fileio import staged_outputs

    with staged_outputs() as out:
        if also is not None:
            also(out)
        write_dataset(out.file(args.out), kind, sidecar=out.file(sidecar_path(args.out)),
                      **data)
        if args.truth_out:
            save_params(truth, out.file(args.truth_out))


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from spfinger.kinematics import InputError
    from spfinger.kinematics.fileio import read_table
    from spfinger.kinematics.params import dumps_params
    from spfinger.sim.collect import collect_static, grid_poses, plane_poses, random_poses
    from spfinger.sim.drive import DriveEffects
    from spfinger.sim.finger import SimulatedFinger
    from spfinger.sim.measure import Camera, PointDevice
    from spfinger.sim.truth import resolve_truth
    if args.kind == "trajectory":
        if args.axis_tilt_deg:
            raise InputError("tilted axes are simulated for static sets only",
                             column="--axis-tilt-deg", value=args.axis_tilt_deg)
        return _run_trajectory(args)
    if args.poses < 1 or args.repeats < 1:
        raise InputError("--poses and --repeats must be at least 1")
    truth, truth_desc = resolve_truth(args.truth, args.truth_seed)
    effects = DriveEffects.ideal() if args.ideal else DriveEffects()
    names = [n.strip() for n in args.without.split(",") if n.strip()]
    unknown = [n for n in names if n not in DriveEffects.__dataclass_fields__]
    if unknown:
        raise InputError(f"unknown drive effect(s) {unknown}; known: "
                         f"{list(DriveEffects.__dataclass_fields__)}")
    effects = effects.without(*names)
    rng = np.random.default_rng(args.seed)
    lim = truth.limits
    if args.pose_list:
        cols = read_table(args.pose_list, ("m1", "m2", "m3"))
        targets = np.column_stack([cols["m1"], cols["m2"], cols["m3"]])
        out = (targets < lim[:, 0]) | (targets > lim[:, 1])
        if out.any():
            i, j = (int(v) for v in np.argwhere(out)[0])
            raise InputError("pose outside the motor limits", source=args.pose_list,
                             line=cols.line_of(i), column=f"m{j + 1}",
                             value=float(targets[i, j]))
    elif args.kind == "3d":
        targets = (grid_poses(lim, args.poses) if args.sampling == "grid"
                   else random_poses(lim, args.poses, rng))
    else:
        targets = plane_poses(lim, args.poses, args.kind, rng)
    tilts = None
    if args.axis_tilt_deg:
        from spfinger.sim.axes import AxisTilts

        if truth.axes_tilted:
            raise InputError("the truth file tilts its joint axes already (its axes "
                             "section)", column="--axis-tilt-deg", value=args.axis_tilt_deg)
        # a stream of its own: the poses and the noise stay those of the untilted set
        tilts = AxisTilts.draw(math.radians(args.axis_tilt_deg),
                               np.random.default_rng([args.seed, 16]))
        truth = tilts.on(truth)           # --truth-out then keeps them (schema /2)
    finger = SimulatedFinger(truth, effects=effects, seed=args.seed)
    samples = collect_static(finger, targets, repeats=args.repeats, approach=args.approach)
    extra = {"pose": samples.pose}
    if args.approach != "direct":
        extra["approach"] = samples.approach
    truth_hash = hashlib.sha256(dumps_params(truth).encode()).hexdigest()
    meta: dict[str, Any] = {
        "made_by": "spfinger simulate",
        "units": {"m1": "rad", "m2": "mm", "m3": "mm"},
        "poses": int(len(targets)), "repeats": args.repeats, "approach": args.approach,
        "seed": args.seed, "drive_effects": {k: bool(v) for k, v in vars(effects).items()},
        "truth_sha256": truth_hash,
    }
    if truth.axes_tilted:
        meta["axis_tilt_deg"] = args.axis_tilt_deg or "from the truth file"
    if args.kind == "3d":
        sigma = 0.1 if args.noise_mm is None else args.noise_mm
        device = PointDevice.of(truth, sigma)
        points = device.measure(samples.tips, rng)
        meta.update({"frame": "measurement (3-D device)", "points_unit": "mm"})
        if sigma > 0:  # a noise-free set states no σ (the contract wants σ > 0)
            meta["sigma_mm"] = sigma
        _write(args, "3d", truth, points=points, motors=samples.readings, meta=meta,
               extra=extra)
    else:
        cam = Camera.of(truth, args.kind, pixel_sigma=args.noise_px)
        if args.noise_mm is not None:
            cam.pixel_sigma = args.noise_mm * cam.px_per_mm
        if not cam.pixel_sigma > 0:
            raise InputError("a camera set needs pixel noise > 0 (its sidecar states σ)",
                             column="--noise-px" if args.noise_mm is None else "--noise-mm",
                             value=0.0)
        points = cam.measure(samples.tips, rng)
        meta.update(cam.metadata(rng))
        _write(args, "planar", truth, points=points, motors=samples.readings, meta=meta,
               extra=extra)
    print(f"wrote {len(points)} measurements of {len(targets)} poses to {args.out} "
          f"(truth: {truth_desc}{'; saved to ' + args.truth_out if args.truth_out else ''})")
    return 0


def _run_trajectory(args: argparse.Namespace) -> int:
    import numpy as np

    from spfinger.kinematics import FingerModel, InputError
    from spfinger.planners.control import Kinematics
    from spfinger.planners.paths import paper_path, paper_speed
    from spfinger.sim.drive import DriveEffects
    from spfinger.sim.finger import SimulatedFinger
    from spfinger.sim.measure import Camera
    from spfinger.sim.truth import resolve_truth
    from spfinger.studies import check_speed
    from spfinger.workflows import run_trial, trajectory_dataset

    for flag, value in (("--checkerboard-video", args.checkerboard_video),
                        ("--video-k1", args.video_k1)):
        if value and not args.video:
            raise InputError("goes with --video (the lens of the filmed trajectory)",
                             column=flag, value=value)
    truth, truth_desc = resolve_truth(args.truth, args.truth_seed)
    if truth.axes_tilted:
        raise InputError("tilted axes are simulated for static sets only",
                         source=args.truth, column="axes")
    params = params_or_nominal(args.params)
    path = paper_path(args.path, args.plane)
    speed = args.speed or paper_speed(args.plane, args.path)
    model = FingerModel(params)
    check_speed(model, path, speed)
    rng = np.random.default_rng(args.seed)
    finger = SimulatedFinger(truth, effects=DriveEffects.ideal() if args.ideal
                             else DriveEffects(), seed=args.seed)
    cam = Camera.of(truth, args.plane, pixel_sigma=args.noise_px)
    trial = run_trial(finger, params, path, speed, mode=args.planner, camera=cam, rng=rng,
                      kin=Kinematics(model), dwell_s=args.dwell)
    points, motors, extra, meta = trajectory_dataset(
        trial, path, args.plane, speed,
        {"made_by": "spfinger simulate --kind trajectory", "planner": args.planner,
         "trial": args.trial, "controller_params": args.params or "nominal",
         # the label 'spfinger tables' groups by, as the repeatability study labels them
         "params": "calibrated" if "calibration" in params.extra else "nominal",
         "seed": args.seed})
    also = None
    if args.video:
        also = _video_writer(args, truth, cam, trial, meta)
    _write(args, "trajectory", truth, also=also, points=points, motors=motors, meta=meta,
           extra=extra)
    if args.video:
        print(f"wrote {args.video} ({len(points)} frames, prism side "
              f"{meta['video']['side_px']:.2f} px)")
    print(f"wrote {len(points)} frames of the {args.plane} {args.path} ({args.planner} "
          f"planner, {speed:g} mm/s) to {args.out} (truth: {truth_desc})")
    return 0


def _video_writer(args: argparse.Namespace, truth: Any, cam: Any, trial: Any,
                  meta: dict[str, Any]) -> Any:
    """A stager that renders the trial's video, and notes in ``meta`` what it rendered
    (the crop origin in the camera's pixels, the prism's side, the tracked point)."""
    from spfinger.sim.video import film_tips

    def stage(out: Any) -> None:
        from spfinger.sim.video import render_checkerboard_video

        r = film_tips(out.file(args.video), truth, cam, trial.true_tips, seed=args.seed,
                      lens_k1=args.video_k1)
        meta["video"] = {"file": str(args.video), "origin_px": r.origin_px.tolist(),
                         "side_px": r.side_px, "lens_k1": args.video_k1,
                         "point": "left_edge" if args.plane == "flexion" else "centroid"}
        if args.checkerboard_video:
            from spfinger.sim.video import LensDistortion

            lens = r.lens or LensDistortion.radial(r.size, 0.0)
            render_checkerboard_video(out.file(args.checkerboard_video), lens, r.size,
                                      seed=args.seed)
    return stage
