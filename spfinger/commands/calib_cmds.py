"""``spfinger calibrate``, ``spfinger export``, ``spfinger design-poses``."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from spfinger.commands._args import (
    add_params_option,
    hall_period,
    in_path,
    int_at_least,
    out_path,
    params_or_nominal,
    positive_float,
)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate", help="identify link lengths and zero offsets from measured fingertips",
        description="Fit the loop-closure model to one or more datasets (3-D points in mm, "
                    "or camera pixels with a sidecar): the identifiable parameters are chosen "
                    "from the data (rank-revealing QR), estimated with the measurement "
                    "registration by least squares with the exact Jacobian, and validated "
                    "(baselines, k-fold cross-validation, the Cramér–Rao floor). Writes the "
                    "calibrated parameter file (with registration, covariance and provenance) "
                    "and, with --report, a report directory with JSON and plots.")
    p.add_argument("data", nargs="+", type=in_path, metavar="DATA.csv",
                   help="dataset CSV(s); sidecars are read beside them")
    add_params_option(p, "the parameter file to start from and to refine (default: the "
                         "shipped nominal)", old=("--nominal",))
    p.add_argument("--out", type=out_path, required=True,
                   help="calibrated parameter file to write (JSON)")
    p.add_argument("--report", type=out_path, metavar="DIR",
                   help="directory for report.json, summary.txt and plots (default: none)")
    p.add_argument("--validate", nargs="*", type=in_path, default=[], metavar="VAL.csv",
                   help="held-out datasets measured by the same devices, never fitted "
                        "(default: none)")
    p.add_argument("--loss", choices=("linear", "soft_l1", "huber", "cauchy"),
                   default="linear", help="robust loss (default linear = plain least squares)")
    p.add_argument("--f-scale", type=positive_float("σ"), default=3.0,
                   help="robust loss scale, in units of the measurement σ (default 3)")
    p.add_argument("--no-prior", action="store_true",
                   help="plain least squares on the well-determined set, no tolerance priors")
    p.add_argument("--priors", type=in_path, metavar="PRIORS.json",
                   help="JSON {parameter: sigma (mm, rad)} overriding the default tolerances "
                        "(default: the manufacturing tolerances in docs/calibration.md)")
    p.add_argument("--min-information", type=positive_float(), default=1.0,
                   help="information (in units of the prior's) a parameter needs to count as "
                        "well determined (default 1)")
    p.add_argument("--folds", type=_folds, default=5,
                   help="cross-validation folds: 0 (none) or 2-50 (default 5)")
    p.add_argument("--hall-period", type=hall_period, default="auto", metavar="RAD|auto|off",
                   help="also estimate the abduction motor's Hall interpolation error, one "
                        "harmonic of this period (rad at the output); auto (default): the "
                        "period the drive units give (spfinger.drivers.units), off: not modelled")
    p.add_argument("--keep-outliers", action="store_true",
                   help="fit every row (default: points the outlier test rejects are left "
                        "out and listed)")
    p.add_argument("--allow-partial", action="store_true",
                   help="accept poses that cover only part of the motor box (a finger that "
                        "cannot reach the rest): report what the data could not determine "
                        "and where predictions extrapolate (default: refused)")
    p.add_argument("--from", dest="from_cal", type=in_path, metavar="CAL.json",
                   help="refit a calibrated finger: start from CAL.json and use its "
                        "covariance as the prior of every parameter it calibrated; with "
                        "--only, fit exactly the parameters named (at ten times their "
                        "default tolerance) and hold everything else — the other "
                        "parameters, the backlash and the Hall error — as CAL.json has it")
    p.add_argument("--only", metavar="NAMES",
                   help="refit only these parameters, comma-separated names or groups "
                        "(offsets, rods, palm, joints, ratio, axes), e.g. after re-zeroing the "
                        "motors: --from CAL.json --only offsets (default: the identifiable "
                        "set)")
    p.add_argument("--hold-frame", action="store_true",
                   help="with --from and --only: the tracker has not moved since the "
                        "calibration, so hold its registration too (the poses then go to the "
                        "parameters refitted alone, not to six frame unknowns)")
    p.add_argument("--axes", choices=("auto", "drawn", "fit"), default="auto",
                   help="the joint axes: auto (default) fits tilted axes and keeps them only "
                        "when the evidence favours them over the drawing; drawn: as drawn; "
                        "fit: the tilts the data determine, always")
    p.add_argument("--axis-tolerance-deg", type=positive_float("°"), default=None,
                   metavar="DEG",
                   help="stated tolerance of the pin holes' direction, 1 σ per tilt angle "
                        "(default 1°; a --priors file may set each tilt_* itself)")
    p.add_argument("--marker", type=_marker_offset, metavar="X,Y,Z",
                   help="the tracked point is a marker this far from the fingertip (mm, in "
                        "the distal link's frame, GI's; from CAD): it is fitted, and the "
                        "tip written is it less the offset (default: the parameter file's "
                        "marker section, else the tip itself is tracked)")
    p.add_argument("--marker-tolerance", type=positive_float("mm", 50.0), default=0.1,
                   metavar="MM",
                   help="how well the marker sits at --marker, 1 σ per coordinate (default "
                        "0.1 mm); it enters the tip's uncertainty")
    p.add_argument("--length-unit", choices=("mm", "cm", "m", "in"), default="mm",
                   help="unit of the datasets' x, y, z and sigma (default mm)")
    p.add_argument("--angle-unit", choices=("rad", "deg"), default="rad",
                   help="unit of the datasets' m1 (default rad)")
    p.add_argument("--slider-unit", choices=("mm", "cm", "in"), default="mm",
                   help="unit of the datasets' m2, m3 (default mm)")
    p.add_argument("--no-plots", action="store_true",
                   help="--report without the PNG plots (default: plots written)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress lines on stderr (default: progress shown)")
    p.set_defaults(func=run_calibrate)

    c = sub.add_parser(
        "compare", help="compare two parameter files: parameters and fingertip",
        description="Print each parameter's change from A to B, in mm/rad and in units of "
                    "the combined σ of the two calibrations (from their covariances, where "
                    "they carry one), and the fingertip difference over the motor box "
                    "(max and RMS, base frame); --plot draws it over the flexion plane.")
    c.add_argument("a", type=in_path, metavar="A.json", help="first parameter file")
    c.add_argument("b", type=in_path, metavar="B.json", help="second parameter file")
    c.add_argument("--samples", type=int_at_least(10, 1_000_000), default=5000,
                   help="random motor triples over the box for the fingertip figures "
                        "(default 5000)")
    c.add_argument("--all", action="store_true",
                   help="list every parameter, not only those that changed by more than "
                        "1e-9 (default: changed ones)")
    c.add_argument("--plot", type=out_path, metavar="FILE.png",
                   help="write the fingertip difference over the flexion plane (default: "
                        "none)")
    c.set_defaults(func=run_compare)

    e = sub.add_parser(
        "export", help="write a parameter file as JSON, YAML, C, URDF or MJCF",
        description="Export a (calibrated) parameter file: json or yaml for Python users; c "
                    "for the finger's microcontroller — a header with the constants and "
                    "CasADi-generated single-precision FK and Jacobian; urdf — the serial "
                    "tree with every joint about its calibrated axis, plus a loop file "
                    "<name>.loops.yaml beside it (the rods as distance constraints between "
                    "frame pairs of the URDF); mjcf — a MuJoCo model whose <connect> "
                    "constraints close the loops and whose actuators take the motor "
                    "readings; ros2 — a folder with ros2_canopen's bus.yml (from --drives), the "
                    "EDS, the URDF with a ros2_control system, and the controllers' YAML. "
                    "URDF, MJCF and ROS are in metres and radians.")
    add_params_option(e, "parameter file to export", required=True)
    e.add_argument("--format", choices=("json", "yaml", "c", "urdf", "mjcf", "ros2"),
                   required=True,
                   help="json or yaml (a parameter file), c (a header for the controller), "
                        "urdf (+ loop file), mjcf, ros2 (a folder)")
    e.add_argument("--out", type=out_path, required=True,
                   help="output file (ros2: output folder)")
    e.add_argument("--drives", type=in_path, metavar="DRIVES.yaml",
                   help="ros2: the drive configuration (node ids, units, bus; default: the "
                        "shipped defaults)")
    e.add_argument("--can-interface", default="can0",
                   help="ros2: the SocketCAN interface ros2_control opens (default can0)")
    e.add_argument("--mimic", action="store_true",
                   help="urdf: couple q4 to q3 by <mimic> (the best linear fit, for tools "
                        "that know no loops); its worst error is printed and in the file")
    e.set_defaults(func=run_export)

    d = sub.add_parser(
        "design-poses", help="choose the poses to measure for a calibration",
        description="Pick N poses inside the motor box for a 3-D device with noise σ, by "
                    "greedy selection over random candidates with exchange passes, against "
                    "the tolerance prior. --criterion d-optimal maximises log det of the "
                    "posterior information of every parameter and the registration; "
                    "--criterion paths minimises the posterior variance of what the paper's "
                    "start-aligned metrics see: the fingertip's in-plane displacement from "
                    "each path's start along the paper's six paths. Writes m1,m2,m3 (usable "
                    "with 'spfinger simulate --pose-list').")
    add_params_option(d, "parameter file of the finger to design for (default: the shipped "
                         "nominal)")
    d.add_argument("--poses", type=int_at_least(1, 100_000), required=True, metavar="N",
                   help="number of poses to choose")
    d.add_argument("-n", type=int_at_least(1, 100_000), dest="poses", help=argparse.SUPPRESS)
    d.add_argument("--criterion", choices=("d-optimal", "paths"), default="d-optimal",
                   help="what the design optimises (default d-optimal)")
    d.add_argument("--planes", default="flexion,abduction",
                   help="--criterion paths: the planes whose paths count, comma-separated "
                        "(default flexion,abduction)")
    d.add_argument("--sigma-mm", type=positive_float("mm"), default=0.1,
                   help="device noise σ in mm (default 0.1)")
    d.add_argument("--candidates", type=int_at_least(10, 1_000_000), default=3000,
                   help="random candidate poses to choose from (default 3000)")
    d.add_argument("--from", dest="from_cal", type=in_path, metavar="CAL.json",
                   help="design for a refit of this calibrated finger (its covariance is "
                        "the prior; use with --only, e.g. --only offsets after a re-zero)")
    d.add_argument("--only", metavar="NAMES",
                   help="with --from: the parameters the refit frees, as in 'calibrate "
                        "--only' (default: none, the calibration's covariance alone)")
    d.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    d.add_argument("--out", type=out_path, required=True, help="output CSV (m1,m2,m3)")
    d.set_defaults(func=run_design)


def _folds(text: str) -> int:
    v = int_at_least(0, 50)(text)
    if v == 1:
        raise argparse.ArgumentTypeError("one fold leaves nothing to hold out: 0 or 2-50")
    return v


def _refuse_validation_in_training(training: list[str], validation: list[str]) -> None:
    """A validation set that is one of the training files (or the same data under another
    name) validates nothing: its held-out figures would be training residuals."""
    import filecmp
    import os

    from spfinger.kinematics.errors import InputError

    for v in validation:
        for t in training:
            if os.path.realpath(v) == os.path.realpath(t) or filecmp.cmp(v, t,
                                                                        shallow=False):
                raise InputError(f"is the training dataset {t}: a validation set must be "
                                 "data the fit never saw", source=v, column="--validate")


def _marker_offset(text: str) -> Any:
    import numpy as np

    parts = text.split(",")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"must be X,Y,Z in mm (got {text})")
    return np.array(values)


def run_calibrate(args: argparse.Namespace) -> int:
    import numpy as np

    from spfinger.calib.datasets import load_dataset
    from spfinger.calib.export import export_params
    from spfinger.calib.pipeline import CalibrationOptions, calibrate
    from spfinger.calib.priors import (
        Priors,
        held_readings,
        parameter_names,
        refit_free,
        with_calibration_sigma,
    )
    from spfinger.calib.report import summary_table, write_report
    from spfinger.kinematics.errors import InputError
    from spfinger.kinematics.fileio import staged_outputs

    if args.from_cal and args.params:
        raise InputError("--from is the parameter file to start from: give it or --params, "
                         "not both", column="--from")
    nominal = params_or_nominal(args.from_cal or args.params)
    if args.marker is not None:
        from spfinger.kinematics.sections import Marker

        nominal = nominal.replace(extra={**nominal.extra, "marker": Marker(
            args.marker, args.marker_tolerance, {"source": "calibrate --marker"}).to_dict()})
    units = {"length_unit": args.length_unit, "angle_unit": args.angle_unit,
             "slider_unit": args.slider_unit}
    _refuse_validation_in_training(args.data, args.validate)
    data = [load_dataset(p, limits=nominal.limits, **units) for p in args.data]
    val = [load_dataset(p, limits=nominal.limits, **units) for p in args.validate]
    priors = Priors.load(args.priors) if args.priors else None
    only = parameter_names(args.only) if args.only else None
    free = only
    known_backlash = known_hall = known_frame = None
    hall = args.hall_period
    if args.hold_frame and not (args.from_cal and only):
        raise InputError("--hold-frame is for a refit: --from CAL.json --only NAMES",
                         column="--hold-frame")
    if args.from_cal:
        priors = Priors.from_calibration(nominal, only or [], priors)
        data = [with_calibration_sigma(nominal, d) for d in data]
        if only is None:
            free = refit_free(nominal, [])
        else:
            # the named subset and nothing else: the readings model is held too (a file
            # without a backlash has none: held at zero, not estimated from the new poses)
            known_backlash, known_hall = held_readings(nominal)
            if known_backlash is None:
                known_backlash = np.zeros(3)
            if args.hold_frame:
                if nominal.registration is None:
                    raise InputError("--hold-frame: CAL.json has no registration to hold",
                                     column="--hold-frame", value=args.from_cal)
                known_frame = nominal.registration
            auto = hall_period("auto")
            if known_hall is not None and args.hall_period not in (None, auto):
                raise InputError("a refit with --only holds the calibration's Hall error; "
                                 "--hall-period would estimate it again: give one of them",
                                 column="--hall-period", value=args.hall_period)
            # held as the file has it: not modelled when it has none (unless asked for)
            hall = None if known_hall is not None or args.hall_period == auto \
                else args.hall_period
    opts = CalibrationOptions(
        loss=args.loss, f_scale=args.f_scale, use_prior=not args.no_prior, priors=priors,
        min_information=args.min_information, folds=args.folds, validation=val,
        hall_period=hall,
        reject_outliers=not args.keep_outliers,
        allow_partial=args.allow_partial, free=free, axes=args.axes,
        known_backlash=known_backlash, known_hall=known_hall, known_frame=known_frame,
        axis_tolerance=None if args.axis_tolerance_deg is None
        else math.radians(args.axis_tolerance_deg),
        progress=None if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True)))
    result = calibrate(data, nominal, opts)
    with staged_outputs() as out:
        if args.report:
            files = write_report(result, out.dir(args.report), plots=not args.no_plots)
            names = [str(Path(args.report) / f.name) for f in files]
        export_params(result.params, "json", out.file(args.out))
    if args.report:
        print(f"report: {', '.join(names)}", file=sys.stderr)
    print(summary_table(result.summary))
    print(f"wrote {args.out}")
    return 0


def run_compare(args: argparse.Namespace) -> int:
    from spfinger.calib.compare import compare_params, compare_table, plot_difference
    from spfinger.kinematics import load_params
    from spfinger.kinematics.fileio import staged_outputs

    a, b = load_params(args.a), load_params(args.b)
    cmp = compare_params(a, b, samples=args.samples)
    print(compare_table(cmp, args.a, args.b, every=args.all))
    if args.plot:
        with staged_outputs() as out:
            plot_difference(a, b, out.file(args.plot))
        print(f"wrote {args.plot}")
    return 0


def run_export(args: argparse.Namespace) -> int:
    from spfinger.calib.export import export_params
    from spfinger.kinematics import FingerModel, load_params
    from spfinger.kinematics.errors import InputError

    params = load_params(args.params)
    model = FingerModel(params)  # refuse to export a finger whose loops do not close
    if args.format == "ros2":
        from spfinger.drivers.config import load_drive_config
        from spfinger.ros2 import write_ros2

        written = write_ros2(params, load_drive_config(args.drives), args.out,
                             source=os.path.basename(args.params),
                             can_interface=args.can_interface)
        print(f"wrote {args.out}/: {', '.join(p.name for p in written)} (ros2; nothing was "
              "run in ROS — see docs/exports.md)")
        return 0
    if args.drives:
        raise InputError("--drives is for --format ros2", column="--drives",
                         value=args.drives)
    written = export_params(params, args.format, args.out, source=os.path.basename(
        args.params), mimic=args.mimic)
    print(f"wrote {', '.join(str(p) for p in written)} ({args.format})")
    if args.format == "urdf":
        from spfinger.calib.robot_files import mimic_coupling

        c = mimic_coupling(model)
        use = "used as <mimic>" if args.mimic else "not used (q4 is a joint of its own)"
        print(f"DIP coupling q4 ≈ {c.multiplier:.6g}·q3 + {c.offset:.6g} rad: worst "
              f"{math.degrees(c.worst_joint_error):.3g}° in q4, {c.worst_tip_error:.3g} mm "
              f"at the fingertip over the motor box; {use}")
    return 0


def run_design(args: argparse.Namespace) -> int:
    import numpy as np

    from spfinger.calib.design import DOptimal, PathVariance, design_poses
    from spfinger.calib.priors import Priors, parameter_names
    from spfinger.kinematics import FingerModel
    from spfinger.kinematics.errors import InputError
    from spfinger.kinematics.fileio import atomic_open

    if args.from_cal and args.params:
        raise InputError("--from is the finger to design for: give it or --params, not both",
                         column="--from")
    if args.only and not args.from_cal:
        raise InputError("--only needs --from CAL.json (the calibration it refits)",
                         column="--only")
    params = params_or_nominal(args.from_cal or args.params)
    priors = None
    if args.from_cal:
        priors = Priors.from_calibration(
            params, parameter_names(args.only) if args.only else [])
    if args.criterion == "paths":
        planes = [p.strip() for p in args.planes.split(",") if p.strip()]
        bad = [p for p in planes if p not in ("flexion", "abduction")]
        if bad or not planes:
            raise InputError("--planes takes flexion and/or abduction", column="--planes",
                             value=args.planes)
        from spfinger.studies import paper_task_paths

        criterion = PathVariance(FingerModel(params), paper_task_paths(params, planes))
    else:
        criterion = DOptimal()
    d = design_poses(params, args.poses, sigma_mm=args.sigma_mm, candidates=args.candidates,
                     seed=args.seed, criterion=criterion, priors=priors)
    with atomic_open(args.out, "w") as fh:
        fh.write("m1,m2,m3\n")
        for m in d.motors:
            fh.write(",".join(repr(float(v)) for v in m) + "\n")
    if args.criterion == "paths":
        ratio = math.sqrt(d.value / d.value_random)
        print(f"wrote {args.poses} poses to {args.out}: predicted RMS displacement error along "
              f"the paths {math.sqrt(-d.value / criterion.points) * 1000:.1f} µm vs "
              f"{math.sqrt(-d.value_random / criterion.points) * 1000:.1f} µm for random "
              f"poses (×{ratio:.2f})")
    else:
        gain = (d.value - d.value_random) / (len(params.to_vector()) + 6)
        print(f"wrote {args.poses} poses to {args.out}: log det(information) {d.value:.1f} vs "
              f"{d.value_random:.1f} for random poses (per-direction uncertainty "
              f"×{np.exp(-gain / 2):.2f} on the geometric mean)")
    if args.from_cal and "backlash" in params.extra:
        # a refit holds the calibration's backlash: from one side its error folds into the
        # zeros, from both it cancels (measured: docs/calibration.md, re-zero rows)
        print("the calibration has a backlash: collect these poses from both sides "
              "(collect --approach both)")
    return 0
