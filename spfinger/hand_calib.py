"""Calibrating a hand from one session: read the take, fit, write the calibrated hand.

A hand take (CSV, ``spfinger.hand-take/1``) holds every finger's poses in one device frame,
one row per pose::

    finger,m0,m1,m2,m3,x,y,z[,sigma]
    index,,0.10,1.20,-0.40,12.1,-40.3,88.0
    thumb,0.30,0.05,0.80,0.20,-30.2,-61.0,55.7

``finger`` names a finger of the hand file; the motor columns are the motors of that
finger's mechanism by name (rad for rotary, mm for linear), blank for motors it does not
have; ``x, y, z`` the measured point (mm, device frame; the palm frame with
``palm_frame``); ``sigma`` (optional) the point's stated 1-σ per axis (mm). The fit is
:func:`spfinger.calib.hand_fit.fit_hand`; :func:`calibrate_hand` writes, all or nothing:

- ``<finger>.json`` per finger: its calibrated parameter file;
- ``hand.yaml``: the hand file with each finger's ``params`` the calibrated file and its
  ``mount`` the fitted one;
- ``hand_calibration.json``: the registration, each finger's residual, σ, mount shift from
  the drawing and posterior σ (and held-out errors with a validation take).
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spfinger.kinematics.errors import InputError
from spfinger.kinematics.fileio import number_from_cell, read_text, read_yaml

__all__ = ["TAKE_SCHEMA", "HandCalibration", "calibrate_hand", "read_take", "write_take"]

TAKE_SCHEMA = "spfinger.hand-take/1"
_POINT = ("x", "y", "z")


def _motor_names(finger: Any) -> list[str]:
    return [m["name"] for m in finger.mechanism.mechanism.motors]


def read_take(path: str | os.PathLike[str], hand: Any
              ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """A hand take per finger: readings (n, k), points (n, 3) mm, stated σ (n,) or None.

    Raises
    ------
    InputError
        Naming file, line, column and value: a missing column, a finger the hand does not
        have, a blank or non-numeric cell a finger needs, a finger with no rows.
    """
    src = str(path)
    lines = read_text(path).lstrip("\ufeff").splitlines()
    rows = [(i + 1, r) for i, r in enumerate(csv.reader(lines)) if any(c.strip() for c in r)]
    if not rows:
        raise InputError("file is empty (no header row)", source=src)
    header_line, header = rows[0]
    names = [h.strip() for h in header]
    motors_of = {f.name: _motor_names(f) for f in hand.fingers}
    needed = ["finger", *_POINT, *sorted({m for ms in motors_of.values() for m in ms})]
    for col in needed:
        if col not in names:
            raise InputError(f"missing column (header has {names})", source=src,
                             line=header_line, column=col)
    has_sigma = "sigma" in names
    out: dict[str, list[tuple[list[float], list[float], float]]] = {f: [] for f in motors_of}
    for line, row in rows[1:]:
        if len(row) != len(names):
            raise InputError(f"row has {len(row)} values, the header {len(names)}",
                             source=src, line=line)
        cells = dict(zip(names, row, strict=True))
        finger = cells["finger"].strip()
        if finger not in motors_of:
            raise InputError(f"not a finger of the hand ({', '.join(motors_of)})",
                             source=src, line=line, column="finger", value=finger)

        def num(col: str, line: int = line, cells: dict[str, str] = cells) -> float:
            try:
                return number_from_cell(cells[col])
            except ValueError as exc:
                raise InputError(str(exc), source=src, line=line, column=col,
                                 value=cells[col]) from None

        sigma = num("sigma") if has_sigma else math.nan
        if has_sigma and not sigma > 0:
            raise InputError("sigma must be positive", source=src, line=line, column="sigma",
                             value=cells["sigma"])
        out[finger].append(([num(m) for m in motors_of[finger]], [num(c) for c in _POINT],
                            sigma))
    result = {}
    for finger, got in out.items():
        if not got:
            raise InputError(f"no rows for finger {finger}", source=src, column="finger",
                             value=finger)
        M = np.array([g[0] for g in got])
        P = np.array([g[1] for g in got])
        s = np.array([g[2] for g in got]) if has_sigma else None
        result[finger] = (M, P, s)
    return result


def write_take(path: str | os.PathLike[str], hand: Any,
               take: dict[str, tuple[np.ndarray, np.ndarray]], *,
               sigma: dict[str, float] | None = None) -> None:
    """Write a hand take (readings and points per finger) as CSV, atomically."""
    from spfinger.kinematics.fileio import atomic_write_text

    motors = sorted({m for f in hand.fingers for m in _motor_names(f)})
    head = ["finger", *motors, *_POINT] + (["sigma"] if sigma else [])
    out = [",".join(head)]
    for f in hand.fingers:
        M, P = take[f.name]
        own = _motor_names(f)
        for m, p in zip(M, P, strict=True):
            cells = [f.name] + [repr(float(m[own.index(c)])) if c in own else ""
                                for c in motors] + [f"{v:.6f}" for v in p]
            if sigma:
                cells.append(repr(float(sigma[f.name])))
            out.append(",".join(cells))
    atomic_write_text(path, "\n".join(out) + "\n")


@dataclass(frozen=True)
class HandCalibration:
    """What :func:`calibrate_hand` did: the fit and the summary it wrote."""

    fit: Any                    # spfinger.calib.hand_fit.HandFit
    summary: dict[str, Any]


def _sets(hand: Any, take: dict[str, Any]) -> list[Any]:
    from spfinger.calib.hand_fit import FingerSet

    sets = []
    for f in hand.fingers:
        M, P, s = take[f.name]
        sigma = None
        if s is not None:
            if np.ptp(s) > 1e-12:
                raise InputError(f"finger {f.name}: one sigma per finger (its rows state "
                                 f"{s.min():g}..{s.max():g} mm)", column="sigma")
            sigma = float(s[0])
        sets.append(FingerSet(f.name, f.mechanism.mechanism, f.mechanism.params, f.R, f.t,
                              M, P, sigma))
    return sets


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e * e, 1))))


def calibrate_hand(hand_path: str | os.PathLike[str], take_path: str | os.PathLike[str],
                   out_dir: str | os.PathLike[str] | None = None, *,
                   validate: str | os.PathLike[str] | None = None, palm_frame: bool = False,
                   mount_tolerance: tuple[float, float] = (1.0, math.radians(1.0)),
                   axes: bool = False, progress: Any = None) -> HandCalibration:
    """Fit every finger's geometry and mount and the registration from one take; write the
    calibrated hand to ``out_dir`` (nothing written when None or on failure).

    Parameters
    ----------
    hand_path : the hand file (its parameter files are the nominal fingers).
    take_path : the hand take (see the module docstring).
    validate : a second take of the same session, never fitted: held-out errors per finger.
    palm_frame, mount_tolerance, axes : as :func:`spfinger.calib.hand_fit.fit_hand`
        (tolerance in mm and rad).
    """
    from spfinger.calib.hand_fit import fit_hand, mount_rpy
    from spfinger.calib.measurement import so3_log
    from spfinger.hand import load_hand
    from spfinger.kinematics.fileio import staged_outputs, writable_check
    from spfinger.kinematics.params import dumps_params

    if out_dir is not None:
        writable_check(out_dir)
    hand = load_hand(hand_path)
    take = read_take(take_path, hand)
    held = read_take(validate, hand) if validate is not None else None
    fit = fit_hand(_sets(hand, take), mount_tolerance=mount_tolerance, palm_frame=palm_frame,
                   axes=axes, progress=progress)
    fingers: dict[str, Any] = {}
    for f in hand.fingers:
        ff = fit.finger(f.name)
        entry = {
            "points": ff.n, "rms_mm": ff.rms_mm, "sigma_mm": ff.sigma_mm,
            "sigma_from": ("estimated from the residuals" + (" (above the stated σ)"
                                                             if ff.sigma_stated else "")
                           if ff.sigma_estimated else "stated (the residuals show no more)"),
            "free": len(ff.free),
            "mount": {"xyz_mm": ff.t.tolist(), "rpy_deg": mount_rpy(ff.R).tolist(),
                      "moved_mm": float(np.linalg.norm(ff.t - f.t)),
                      "turned_deg": math.degrees(float(np.linalg.norm(
                          so3_log(f.R.T @ ff.R)))),
                      "sigma_mm": ff.mount_sigma[:3].tolist(),
                      "sigma_deg": np.degrees(ff.mount_sigma[3:]).tolist()}}
        if held is not None:
            M, P, _ = held[f.name]
            entry["heldout_rms_mm"] = _rms(fit.predict(f.name, M) - P)
            entry["heldout_points"] = len(M)
        fingers[f.name] = entry
    summary: dict[str, Any] = {
        "schema": "spfinger.hand-calibration/1", "hand": str(hand_path), "take": str(take_path),
        "frame": "palm" if palm_frame else "device",
        "iterations": fit.iterations, "fingers": fingers}
    if fit.reg_sigma is not None:
        summary["registration"] = {"R": fit.R_reg.tolist(), "t": fit.t_reg.tolist(),
                                   "sigma_mm": fit.reg_sigma[:3].tolist(),
                                   "sigma_deg": np.degrees(fit.reg_sigma[3:]).tolist()}
    if out_dir is not None:
        out = Path(out_dir)
        raw = read_yaml(hand_path)
        base = Path(hand_path).parent
        with staged_outputs() as staged:
            for f in hand.fingers:
                ff = fit.finger(f.name)
                params = ff.calibrated_params({"calibration": {
                    "method": "spfinger calibrate-hand (MAP, every finger and the "
                              "registration in one fit)",
                    "take": str(take_path), "rms_mm": ff.rms_mm, "sigma_mm": ff.sigma_mm,
                    "free": list(ff.free),
                    "sigma": dict(zip(ff.free, ff.sigma_p.tolist(), strict=True))}})
                staged.file(out / f"{f.name}.json").write_text(dumps_params(params))
                node = raw["fingers"][f.name]
                node["params"] = f"{f.name}.json"
                mech = str(node.get("mechanism", "paper_finger"))
                if "/" in mech or "." in mech:
                    node["mechanism"] = os.path.relpath(
                        Path(mech if os.path.isabs(mech) else base / mech).resolve(),
                        out.resolve())
                node["mount"] = {"xyz_mm": [round(v, 5) for v in ff.t.tolist()],
                                 "rpy_deg": [round(v, 5) for v in mount_rpy(ff.R).tolist()]}
            import yaml

            staged.file(out / "hand.yaml").write_text(
                f"# written by spfinger calibrate-hand from {hand_path} and {take_path}\n"
                + yaml.safe_dump(raw, sort_keys=False, default_flow_style=None))
            staged.file(out / "hand_calibration.json").write_text(
                json.dumps(summary, indent=1) + "\n")
    return HandCalibration(fit, summary)
