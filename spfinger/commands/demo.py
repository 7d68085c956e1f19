"""``spfinger demo``: the main job on the shipped data and the simulated finger."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser(
        "demo", help="run the main job end to end on the shipped data",
        description="The README's main job: check the nominal finger, exercise its model "
                    "(FK, IK, Jacobians) over the motor box and write the results to --out.")
    p.add_argument("--out", default="out/demo", help="output directory (default out/demo)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from kinematics import FingerModel, nominal_params, save_params
    from kinematics.design import check_design

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    params = nominal_params()
    save_params(params, out / "nominal.json")
    print(f"[1/2] nominal finger written to {out / 'nominal.json'}; checking design targets")
    rep = check_design(params, grid=21)
    print(f"      closure margin ≤ {max(rep.closure_margin):.3f}, "
          f"cond(J·diag(vmax)) ≤ {rep.cond_J_max:.2f}, "
          f"targets {'met' if rep.ok else 'MISSED: ' + '; '.join(rep.failures)}")
    model = FingerModel(params)
    lim = params.limits
    rng = np.random.default_rng(0)
    M = lim[:, 0] + rng.random((100_000, 3)) * (lim[:, 1] - lim[:, 0])
    print("[2/2] FK → IK → FK round trip over 100 000 random motor triples")
    X = model.tip_from_motors(M)
    X2 = model.tip_from_motors(model.motors_from_tip(X, check_limits=False))
    err = np.linalg.norm(X2 - X, axis=1)
    print(f"      max round-trip error {err.max():.2e} mm; "
          f"done in {time.perf_counter() - t0:.1f} s")
    return 0 if rep.ok else 1
