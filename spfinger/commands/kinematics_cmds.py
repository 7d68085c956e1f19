"""``spfinger params``, ``spfinger fk``, ``spfinger ik``: the model on files."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from spfinger.commands._args import add_params_option, in_path, int_at_least, out_path


def register(sub: Any) -> None:
    p = sub.add_parser("params", help="write or check parameter files",
                       description="Write the shipped nominal parameter file, or check a "
                                   "parameter file against the design targets.")
    psub = p.add_subparsers(dest="params_command", metavar="ACTION", required=True)
    nom = psub.add_parser("nominal", help="write the nominal parameter file",
                          description="Write the nominal finger's parameter file (the design "
                                      "of spfinger.kinematics.design; see docs/kinematics.md).")
    nom.add_argument("--out", type=out_path, required=True, help="output parameter file (JSON)")
    nom.set_defaults(func=run_params_nominal)
    chk = psub.add_parser("check", help="validate a parameter file and report its design "
                                        "figures",
                          description="Load a parameter file, build the model (every loop "
                                      "must close at the offsets) and measure closure margin, "
                                      "joint ranges, DIP coupling and conditioning over its "
                                      "motor box. Exit 1 if a design target is missed.")
    add_params_option(chk, "parameter file to check", required=True)
    chk.add_argument("--grid", type=int_at_least(3, 101), default=21,
                     help="samples per motor axis, 3-101 (default 21)")
    chk.set_defaults(func=run_params_check)

    fk = sub.add_parser("fk", help="forward kinematics of motor readings in a CSV",
                        description="Read m1,m2,m3 (rad, mm, mm) per row; write the input "
                                    "columns plus x,y,z (mm, base frame) and "
                                    "q1,q2,q3,q4,beta (rad). A row whose loops cannot close, "
                                    "or whose readings lie outside the motor limits, gets an "
                                    "'error' entry instead of numbers and the exit code is 3.")
    add_params_option(fk, "parameter file", required=True)
    fk.add_argument("--motors", type=in_path, required=True,
                    help="input CSV with columns m1,m2,m3 (rad, mm, mm)")
    fk.add_argument("--out", type=out_path, required=True, help="output CSV")
    fk.add_argument("--frame", choices=("base", "measurement"), default="base",
                    help="frame of x,y,z: the finger base (default) or the parameter file's "
                         "registration (measurement frame)")
    fk.add_argument("--no-limits", action="store_true",
                    help="compute rows outside the motor limits too (default: such rows fail)")
    # --check-limits: an earlier opt-in spelling of what is now the default
    fk.add_argument("--check-limits", action="store_true", help=argparse.SUPPRESS)
    fk.add_argument("--approach", choices=("below", "above", "none"), default=None,
                    help="how the motors approached each pose, for a file with backlash or "
                         "hall sections: below / above apply them (the Hall correction, the "
                         "joint b/2 behind the motor); none takes the readings as they are "
                         "(default: none, said on stderr when the file has such sections)")
    fk.set_defaults(func=run_fk)

    ik = sub.add_parser("ik", help="inverse kinematics of fingertip points in a CSV",
                        description="Read x,y,z (mm) per row; write the input columns plus "
                                    "m1,m2,m3 and q1,q2,q3,q4,beta. Unreachable points (outside "
                                    "the workspace or the motor limits) get an 'error' entry "
                                    "and the exit code is 3.")
    add_params_option(ik, "parameter file", required=True)
    ik.add_argument("--points", type=in_path, required=True,
                    help="input CSV with columns x,y,z (mm)")
    ik.add_argument("--out", type=out_path, required=True, help="output CSV")
    ik.add_argument("--frame", choices=("base", "measurement"), default="base",
                    help="frame of the input points: the finger base (default) or the "
                         "parameter file's registration (measurement frame)")
    ik.add_argument("--no-limits", action="store_true",
                    help="accept solutions outside the motor limits (default: such rows fail)")
    ik.add_argument("--approach", choices=("below", "above", "none"), default=None,
                    help="for a file with backlash or hall sections: the readings the "
                         "encoders will show after approaching from below / above (none: "
                         "the joint-side positions; default none, said on stderr)")
    ik.set_defaults(func=run_ik)


def _registration(params: Any, frame: str, source: str) -> Any:
    from spfinger.kinematics.errors import ParameterError

    if frame == "base":
        return None
    if params.registration is None:
        raise ParameterError("--frame measurement needs a 'registration' entry", source=source)
    return params.registration


def run_params_nominal(args: argparse.Namespace) -> int:
    from spfinger.kinematics import nominal_params, save_params

    save_params(nominal_params(), args.out)
    print(f"wrote {args.out}")
    return 0


def run_params_check(args: argparse.Namespace) -> int:
    from spfinger.kinematics import load_params
    from spfinger.kinematics.design import check_design

    params = load_params(args.params)
    rep = check_design(params, grid=args.grid)
    print(f"{args.params}: closes at the offsets; branches {list(params.branches or [])}")
    print(f"  envelope            {rep.envelope_mm[0]:.1f} x {rep.envelope_mm[1]:.1f} x "
          f"{rep.envelope_mm[2]:.1f} mm")
    print(f"  slider strokes      {rep.strokes_mm[0]:.2f}, {rep.strokes_mm[1]:.2f} mm")
    print("  closure margin      " + ", ".join(f"{m:.3f}" for m in rep.closure_margin))
    print("  joint ranges (deg)  " + ", ".join(
        f"q{i + 1} {lo:.1f}..{hi:.1f}" for i, (lo, hi) in
        enumerate(zip(rep.q_min_deg, rep.q_max_deg, strict=True))))
    print("  DIP at PIP 30/60/90 " + "/".join(f"{v:.1f}" for v in rep.dip_at_q3_deg.values()))
    print(f"  cond(J·diag(vmax))  {rep.cond_J_max:.2f}  (raw J {rep.cond_J_raw_max:.2f}); "
          f"cond(dq/dM) {rep.cond_dq_dM_max:.2f}")
    for f in rep.failures:
        print(f"  MISSED: {f}")
    return 0 if rep.ok else 1


def _model_and_frame(args: argparse.Namespace) -> tuple[Any, Any]:
    """The model of ``--params`` and the registration ``--frame`` asks for (or None)."""
    from spfinger.kinematics import FingerModel, load_params

    params = load_params(args.params)
    reg = _registration(params, args.frame, args.params)
    return FingerModel(params), reg


def run_fk(args: argparse.Namespace) -> int:
    import numpy as np

    from spfinger.kinematics.fileio import read_table
    from spfinger.kinematics.readings import joint_side_from_readings
    from spfinger.tables import tip_table_from_motors

    model, reg = _model_and_frame(args)
    cols = read_table(args.motors, ("m1", "m2", "m3"))
    M = np.column_stack([cols["m1"], cols["m2"], cols["m3"]])
    approach = _approach(model.params, args.approach, "readings taken as the joint side")
    joint = joint_side_from_readings(model.params, M, approach)
    table = tip_table_from_motors(model, M, reg, check_limits=not args.no_limits,
                                  joint_side=joint)
    table.write(args.out)
    return _summary(args.out, M.shape[0], table.failed)


def _approach(params: Any, given: str | None, what: str) -> str:
    """The approach to apply; a file with backlash or Hall sections and none given gets
    a note on stderr (the numbers would otherwise silently ignore them)."""
    from spfinger.kinematics.readings import reading_sections

    found = reading_sections(params)
    if given is None and found:
        print(f"spfinger: note: the file's {' and '.join(found)} "
              f"{'sections are' if len(found) > 1 else 'section is'} not applied ({what}); "
              "--approach below|above applies them", file=sys.stderr)
    return given or "none"


def run_ik(args: argparse.Namespace) -> int:
    import numpy as np

    from spfinger.kinematics.fileio import read_table
    from spfinger.tables import motor_table_from_tips

    model, reg = _model_and_frame(args)
    cols = read_table(args.points, ("x", "y", "z"))
    P = np.column_stack([cols["x"], cols["y"], cols["z"]])
    approach = _approach(model.params, args.approach, "motors given joint side")
    table = motor_table_from_tips(model, P, reg, check_limits=not args.no_limits,
                                  approach=approach)
    table.write(args.out)
    return _summary(args.out, P.shape[0], table.failed)


def _summary(out: str, n: int, n_bad: int) -> int:
    if n_bad:
        print(f"spfinger: {n_bad} of {n} rows failed; see the 'error' column of {out}",
              file=sys.stderr)
        return 3
    print(f"wrote {n} rows to {out}")
    return 0
