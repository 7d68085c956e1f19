"""``spfinger demo``: the main job on the shipped data and the simulated finger."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from spfinger.commands._args import out_path


def register(sub: Any) -> None:
    p = sub.add_parser(
        "demo", help="run the main job end to end on the shipped data",
        description="The README's main job: check the nominal finger, calibrate it from the "
                    "shipped 3-D dataset (validated on the shipped held-out set), export the "
                    "calibrated parameters as JSON and as a C header, identify the drives' "
                    "velocity loops over simulated CAN, calibrate the cameras "
                    "from the shipped static camera sets, run the flexion square "
                    "over simulated CAN with the nominal and the calibrated parameters, and "
                    "print the before/after tables. Everything goes to --out.")
    p.add_argument("--out", type=out_path, default="out/demo", metavar="DIR",
                   help="output directory (default out/demo)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from spfinger.calib.datasets import load_dataset
    from spfinger.calib.drives import AXES, identify_drives
    from spfinger.calib.export import export_params
    from spfinger.calib.pipeline import CalibrationOptions, calibrate
    from spfinger.calib.report import summary_table, write_report
    from spfinger.commands._args import hall_period
    from spfinger.datasets import shipped_dir
    from spfinger.kinematics import nominal_params, save_params
    from spfinger.kinematics.design import check_design
    from spfinger.kinematics.fileio import staged_outputs
    from spfinger.sim.truth import default_truth
    from spfinger.studies import Backend, run_path_study, write_path_study
    from spfinger.workflows import open_backend

    final = Path(args.out)
    t0 = time.perf_counter()
    with staged_outputs() as staged:
        # everything is built in a temporary folder beside --out and published at the end:
        # an interrupted demo leaves nothing behind
        out = staged.dir(final)
        params = nominal_params()
        save_params(params, out / "nominal.json")
        print(f"[1/6] nominal finger → {final / 'nominal.json'}; design targets: ", end="")
        rep = check_design(params, grid=15)
        print("met" if rep.ok else "MISSED: " + "; ".join(rep.failures))
        data = shipped_dir()
        print(f"[2/6] calibrating from {data / 'static_3d.csv'} (60 poses, 3-D device), "
              f"held-out check on {data / 'static_3d_validation.csv'}")
        ds = load_dataset(data / "static_3d.csv", limits=params.limits)
        val = load_dataset(data / "static_3d_validation.csv", limits=params.limits)
        result = calibrate([ds], params, CalibrationOptions(
            validation=[val], folds=5, hall_period=hall_period("auto"),
            progress=lambda s: print("      " + s.strip(), file=sys.stderr, flush=True)))
        files = write_report(result, out / "report")
        print("[3/6] identifying the drives' velocity loops over simulated CAN (velocity "
              "steps, one motor at a time)")
        with open_backend("can", default_truth()) as (finger, _):
            drives = identify_drives(finger, params.limits, params.speed_limits)
        for a in drives.axes:
            print(f"      {AXES[a.axis]}: lag {1000 * a.tau_s:.1f} ms, velocity gain "
                  f"{a.velocity_gain:.3f}, delay {a.delay_periods} periods")
        calibrated = drives.applied_to(result.params,
                                       "spfinger demo: identify-drives over simulated CAN")
        export_params(calibrated, "json", out / "calibrated.json")
        export_params(calibrated, "c", out / "spfinger_params.h")
        print("[4/6] calibrated parameters (geometry, backlash, drives) → "
              f"{final / 'calibrated.json'}, C header → {final / 'spfinger_params.h'}")
        # the cameras get their own calibration from the static camera sets: their
        # image-plane rotations straighten the filmed tracks. It is kept apart from the
        # controller's 3-D calibration so that an error of the controller's zeros is not
        # mirrored in the camera (the abduction camera's rotation and the abduction zero
        # are the same motion)
        cams = [load_dataset(data / f"{p}_static.csv", limits=params.limits)
                for p in ("flexion", "abduction")]
        cam_result = calibrate(cams, params, CalibrationOptions(folds=0))
        export_params(cam_result.params, "json", out / "cameras.json")
        print(f"[5/6] cameras calibrated from the static camera sets → "
              f"{final / 'cameras.json'} (used only to straighten the filmed tracks)")
        print("[6/6] the flexion square at 10 mm/s over simulated CAN (MC3001 drives on the "
              "virtual bus), 3 trials each, path-following planner")
        runs = {}
        for label, pset in (("nominal", params), ("calibrated", calibrated)):
            study = run_path_study(pset, "square", "flexion", trials=3, planner="follow",
                                   backend=Backend("can"),
                                   camera_calibration=str(out / "cameras.json"))
            study.alignment["camera_rotation_from"] = str(final / "cameras.json")
            write_path_study(study, out / f"run_{label}")
            runs[label] = study.combined
    print()
    print(summary_table(result.summary))
    print()
    print("  flexion square, 3 trials     trajectory max   path max   start-end  (mm; the "
          "simulated finger)")
    for label, c in runs.items():
        t = c["true"]
        print(f"  {label:11s} camera      {c['traj_max_mm']:7.3f} ± σ "
              f"{c['traj_max_sigma_mm']:.2f} {c['path_max_mm']:7.3f}   "
              f"{c['start_end_mm']:7.3f}")
        print(f"  {'':11s} true tip    {t['traj_max_mm']:7.3f}            "
              f"{t['path_max_mm']:7.3f}   {t['start_end_mm']:7.3f}   (a perfect camera, the "
              "paper's alignment)")
    print()
    print(f"plots: {', '.join(str(final / 'report' / f.name) for f in files if f.suffix == '.png')}"
          f", {final / 'run_nominal' / 'trials.png'}, {final / 'run_calibrated' / 'trials.png'}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0 if rep.ok else 1
