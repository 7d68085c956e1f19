"""Forward and inverse kinematics of whole CSV tables (what ``spfinger fk`` and
``spfinger ik`` do), callable from Python.

A row that fails (a loop that cannot close, a point outside the workspace, motors outside
the limits) keeps its input values, gets empty result cells and a message in the ``error``
column, so one bad row never hides the others.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass

import numpy as np

from spfinger.kinematics import FingerModel, Registration
from spfinger.kinematics.fileio import atomic_open

__all__ = ["JOINT_COLUMNS", "ResultTable", "motor_table_from_tips", "tip_table_from_motors"]

JOINT_COLUMNS = ("q1", "q2", "q3", "q4", "beta")


@dataclass(frozen=True)
class ResultTable:
    """Rows of a kinematics table: ``header`` and ``rows`` (strings, round-trip floats);
    ``failed`` counts the rows with an ``error`` entry."""

    header: list[str]
    rows: list[list[str]]
    failed: int

    def write(self, path: str | os.PathLike[str]) -> None:
        """Write the table as CSV, atomically."""
        with atomic_open(path, "w") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(self.header)
            w.writerows(self.rows)


def _fmt(x: float) -> str:
    return repr(float(x))


def tip_table_from_motors(model: FingerModel, motors: np.ndarray,
                          registration: Registration | None = None,
                          check_limits: bool = True,
                          joint_side: np.ndarray | None = None) -> ResultTable:
    """FK of every row: m1,m2,m3 → x,y,z (mm) and q1..q4, β (rad).

    Parameters
    ----------
    model : the finger.
    motors : (n, 3) rad, mm, mm: the readings (written, and checked against the limits).
    registration : when given, x,y,z in the measurement frame (else the base frame).
    check_limits : readings outside the motor limits fail (True, default) or are computed.
    joint_side : (n, 3) the joint-side positions the FK is of (the readings with the
        file's backlash and Hall corrections applied:
        :func:`spfinger.kinematics.readings.joint_side_from_readings`); default the
        readings.
    """
    M = np.asarray(motors, dtype=float)
    ev = model.evaluate(M if joint_side is None else np.asarray(joint_side, float),
                        on_fail="mask")
    tip = ev.tip if registration is None else registration.apply(ev.tip)
    inside = model.within_limits(M)
    errors = []
    for i in range(M.shape[0]):
        if ev.failed_loop[i]:
            errors.append(f"loop {ev.failed_loop[i]} cannot close ({abs(ev.gap[i]):.4g} mm)")
        elif check_limits and not inside[i]:
            errors.append("outside the motor limits")
        else:
            errors.append("")
    return _result_table(["m1", "m2", "m3", "x", "y", "z"], M, tip, ev.joints, errors)


def motor_table_from_tips(model: FingerModel, points: np.ndarray,
                          registration: Registration | None = None,
                          check_limits: bool = True, approach: str = "none") -> ResultTable:
    """IK of every row: x,y,z (mm) → m1,m2,m3 and q1..q4, β.

    Parameters
    ----------
    model : the finger.
    points : (n, 3) mm, in the base frame, or in the measurement frame of ``registration``.
    check_limits : solutions outside the motor limits fail (True, default) or are kept.
    approach : "below" / "above": m1..m3 are the readings the encoders show after that
        approach (the file's backlash and Hall sections applied); "none": joint side.
    """
    from spfinger.kinematics.readings import readings_from_joint_side

    P = np.asarray(points, dtype=float)
    X = P if registration is None else registration.inverse_apply(P)
    Q = model.joints_from_tip(X, on_fail="mask")
    ok = np.all(np.isfinite(Q), axis=1)
    M = np.full((X.shape[0], 3), np.nan)
    if ok.any():
        M[ok] = model.motors_from_joints(Q[ok], on_fail="mask")
        good = ok & np.all(np.isfinite(M), axis=1)
        if good.any():
            M[good] = readings_from_joint_side(model.params, M[good], approach)
    ok_m = np.all(np.isfinite(M), axis=1)
    inside = np.zeros(X.shape[0], dtype=bool)
    inside[ok_m] = model.within_limits(M[ok_m])
    errors = []
    for i in range(X.shape[0]):
        if not ok[i] or not ok_m[i]:
            errors.append(f"outside the workspace (distance {np.linalg.norm(X[i]):.3f} mm "
                          "from MCP)")
        elif check_limits and not inside[i]:
            errors.append("needs motors outside the limits "
                          + " ".join(f"{v:.4g}" for v in M[i]))
        else:
            errors.append("")
    return _result_table(["x", "y", "z", "m1", "m2", "m3"], P, M, Q, errors)


def _result_table(columns: list[str], inputs: np.ndarray, outputs: np.ndarray,
                  joints: np.ndarray, errors: list[str]) -> ResultTable:
    """Rows of inputs, outputs (3 values) and joints (5), or of inputs and the row's error
    with the result cells left empty."""
    rows = []
    for x, y, q, err in zip(inputs, outputs, joints, errors, strict=True):
        base = [_fmt(v) for v in x]
        rows.append([*base, *[""] * 8, err] if err else
                    [*base, *(_fmt(v) for v in y), *(_fmt(v) for v in q), ""])
    return ResultTable([*columns, *JOINT_COLUMNS, "error"], rows,
                       sum(1 for e in errors if e))
