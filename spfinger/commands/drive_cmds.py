"""``spfinger identify-drives``: the drives' velocity loops, into a parameter file."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from spfinger.commands._args import (
    add_can_options,
    add_params_option,
    backend_from,
    out_path,
    positive_float,
)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "identify-drives", help="identify the drives' velocity loops (lag, gain, delay)",
        description="From the middle of the motor box, run each motor through velocity steps "
                    "(+v, rest, -v, rest) while the others hold, and fit each velocity loop "
                    "as a gain, a first-order lag and a delay of whole control periods to "
                    "its readings. Writes a copy of --params with the result under 'drives', "
                    "which path following then uses (its commands go through the model's "
                    "inverse). Runs on the simulated finger (sim), over CAN (can, simulated "
                    "drives on the virtual bus by default) or on real drives.")
    add_params_option(p, "parameter file to add the drive model to (its limits bound the "
                         "test)", required=True)
    p.add_argument("--fraction", type=positive_float("", 1.0), default=0.25,
                   help="step speed as a fraction (0-1] of each speed limit (default 0.25)")
    p.add_argument("--hold", type=positive_float("s", 5.0), default=0.4,
                   help="seconds per step, 0.05-5 (default 0.4)")
    add_can_options(p)
    p.add_argument("--out", type=out_path, required=True,
                   help="output parameter file (JSON)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from spfinger.calib.drives import AXES, identify_drives
    from spfinger.kinematics import InputError, load_params, save_params
    from spfinger.sim.truth import resolve_truth

    if not 0 < args.fraction <= 1:
        raise InputError("--fraction must be in (0, 1]", column="--fraction",
                         value=args.fraction)
    if not 0.05 <= args.hold <= 5:
        raise InputError("--hold must be 0.05-5 s", column="--hold", value=args.hold)
    params = load_params(args.params)
    truth = resolve_truth(args.truth)[0]
    backend = backend_from(args)
    with backend.open(truth, params) as (finger, _):
        print(f"identifying the drives on the {backend.describe()} backend", file=sys.stderr)
        ident = identify_drives(finger, params.limits, params.speed_limits,
                                fraction=args.fraction, hold_s=args.hold,
                                progress=lambda s: print(s, file=sys.stderr))
    source = f"spfinger identify-drives, {args.backend} backend" + (
        f" ({args.interface})" if args.backend == "can" else "")
    save_params(ident.applied_to(params, source), args.out)
    units = ("rad", "mm", "mm")
    print("motor   tau (ms)          velocity gain       delay   fit RMS")
    for a, u in zip(ident.axes, units, strict=True):
        print(f"{AXES[a.axis]:5s} {1000 * a.tau_s:7.2f} ± {1000 * a.tau_sigma_s:5.2f}   "
              f"{a.velocity_gain:.4f} ± {a.gain_sigma:.4f}   {a.delay_periods} T   "
              f"{a.rms:.2g} {u}")
    print(f"wrote {args.out}")
    return 0
