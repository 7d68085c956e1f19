"""Two parameter files side by side: what changed, in σ, and what it does to the fingertip.

Used after a re-zero or a recalibration (drift: did the finger change, or only the noise?)
and to compare a calibration against the nominal. A parameter's change is given in units
of the combined standard deviation of the two files (their covariances, where they carry
one): changes of a few σ are the finger, changes well inside 1σ the noise. The fingertip
difference is the norm of FK(A) − FK(B) in the base frame over random motor triples in A's
box (where both close).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from spfinger.calib.priors import calibration_covariance
from spfinger.kinematics import FingerModel, FingerParams
from spfinger.kinematics.fileio import atomic_open
from spfinger.kinematics.model import drawn_axis
from spfinger.kinematics.params import AXIS_JOINTS, PARAM_NAMES, param_unit

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["Comparison", "compare_params", "compare_table", "plot_difference"]


@dataclass(frozen=True)
class Comparison:
    """Result of :func:`compare_params`.

    Attributes
    ----------
    params : per parameter ``{"name", "unit", "a", "b", "change", "sigma" (combined, or
        None where neither file has a covariance for it), "z" (change / sigma, or None)}``.
    tip : ``{"rms_mm", "max_mm", "p95_mm", "worst_motors", "samples", "unclosable"}``.
    axes : per joint whose axis A or B tilts ``{"joint", "a_deg", "b_deg" (each one's tilt
        from the drawing), "between_deg" (the angle between the two axes)}``.
    """

    params: list[dict[str, Any]]
    tip: dict[str, Any]
    axes: list[dict[str, Any]] = field(default_factory=list)

    def to_frame(self) -> pd.DataFrame:
        """The parameters as a DataFrame (:func:`spfinger.calib.frames.compare_frame`)."""
        from spfinger.calib.frames import compare_frame

        return compare_frame(self)


def _std(params: FingerParams) -> dict[str, float]:
    found = calibration_covariance(params)
    if found is None:
        return {}
    names, C = found
    return {n: math.sqrt(max(float(C[i, i]), 0.0)) for i, n in enumerate(names)}


def _axis_rows(a: FingerModel, b: FingerModel) -> list[dict[str, Any]]:
    """Per joint whose axis A or B tilts: each one's tilt from the drawing and the angle
    between the two axes (deg)."""
    out = []
    for j in AXIS_JOINTS:
        na, nb = a.joint_axis(j), b.joint_axis(j)
        drawn = drawn_axis(j)
        ta, tb = (math.degrees(math.acos(min(1.0, float(n @ drawn)))) for n in (na, nb))
        if ta or tb:
            out.append({"joint": j, "a_deg": ta, "b_deg": tb,
                        "between_deg": math.degrees(math.acos(min(1.0, float(na @ nb))))})
    return out


def compare_params(a: FingerParams, b: FingerParams, *, samples: int = 5000,
                   seed: int = 0) -> Comparison:
    """Compare parameter files A and B (see the module docstring)."""
    va, vb = a.to_vector(), b.to_vector()
    sa, sb = _std(a), _std(b)
    rows = []
    for i, name in enumerate(PARAM_NAMES):
        d = float(vb[i] - va[i])
        parts = [s[name] for s in (sa, sb) if name in s]
        sig = math.sqrt(sum(p * p for p in parts)) if parts else None
        rows.append({"name": name, "unit": param_unit(name), "a": float(va[i]),
                     "b": float(vb[i]), "change": d, "sigma": sig,
                     "z": d / sig if sig else None})
    lim = a.limits
    rng = np.random.default_rng(seed)
    M = lim[:, 0] + rng.random((samples, 3)) * (lim[:, 1] - lim[:, 0])
    ea = FingerModel(a).evaluate(M, on_fail="mask")
    eb = FingerModel(b).evaluate(M, on_fail="mask")
    ok = (ea.failed_loop == 0) & (eb.failed_loop == 0)
    d = np.linalg.norm(ea.tip[ok] - eb.tip[ok], axis=1)
    tip: dict[str, Any] = {"samples": int(samples), "unclosable": int(np.count_nonzero(~ok))}
    if d.size:
        worst = int(np.argmax(d))
        tip.update(rms_mm=float(np.sqrt(np.mean(d**2))), max_mm=float(d.max()),
                   p95_mm=float(np.percentile(d, 95)),
                   worst_motors=M[ok][worst].tolist())
    return Comparison(rows, tip, _axis_rows(FingerModel(a), FingerModel(b)))


def compare_table(cmp: Comparison, name_a: str = "A", name_b: str = "B",
                  every: bool = False) -> str:
    """The comparison as a table for the terminal."""
    lines = [f"A = {name_a}", f"B = {name_b}",
             f"{'parameter':20s} {'A':>12s} {'B':>12s} {'B − A':>11s} {'σ':>9s} "
             f"{'(B−A)/σ':>8s}"]
    shown = 0
    for r in cmp.params:
        if not every and abs(r["change"]) <= 1e-9:
            continue
        shown += 1
        sig = "-" if r["sigma"] is None else f"{r['sigma']:.3g}"
        z = "-" if r["z"] is None else f"{r['z']:+.2f}"
        label = f"{r['name']} ({r['unit']})"
        lines.append(f"{label:20s} {r['a']:12.6g} "
                     f"{r['b']:12.6g} {r['change']:+11.4g} {sig:>9s} {z:>8s}")
    if not shown:
        lines.append("  (no parameter differs)")
    big = [r for r in cmp.params if r["z"] is not None and abs(r["z"]) > 3]
    if big:
        lines.append(f"changed beyond 3σ: {', '.join(r['name'] for r in big)}")
    t = cmp.tip
    if cmp.axes:
        lines.append("joint axes (tilt from the drawing A → B, and between them): " + ", ".join(
            f"{r['joint']} {r['a_deg']:.2f}° → {r['b_deg']:.2f}° ({r['between_deg']:.2f}°)"
            for r in cmp.axes))
    if "rms_mm" in t:
        lines.append(f"fingertip difference over {t['samples']} motor triples: RMS "
                     f"{t['rms_mm']:.4f} mm, 95 % {t['p95_mm']:.4f} mm, max {t['max_mm']:.4f} "
                     f"mm at motors {np.round(t['worst_motors'], 4).tolist()}"
                     + (f" ({t['unclosable']} triples left out: a loop does not close in A "
                        "or B)" if t["unclosable"] else ""))
    else:
        lines.append("fingertip difference: no motor triple closes in both")
    return "\n".join(lines)


def plot_difference(a: FingerParams, b: FingerParams, out: str | os.PathLike[str],
                    n: int = 60) -> None:
    """A PNG of |FK(A) − FK(B)| over the flexion plane (m1 at A's zero), base frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lim = a.limits
    m2, m3 = np.meshgrid(np.linspace(*lim[1], n), np.linspace(*lim[2], n), indexing="ij")
    M = np.stack([np.full(m2.size, a.offsets[0]), m2.ravel(), m3.ravel()], 1)
    ea = FingerModel(a).evaluate(M, on_fail="mask")
    eb = FingerModel(b).evaluate(M, on_fail="mask")
    ok = (ea.failed_loop == 0) & (eb.failed_loop == 0)
    d = np.linalg.norm(ea.tip[ok] - eb.tip[ok], axis=1)
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    sc = ax.scatter(ea.tip[ok, 1], ea.tip[ok, 2], c=d, s=8, cmap="magma")
    fig.colorbar(sc, ax=ax, label="|fingertip A − B| (mm)")
    ax.set_xlabel("y (mm, base, as A puts it)")
    ax.set_ylabel("z (mm, base)")
    ax.set_aspect("equal")
    ax.set_title("Fingertip difference, flexion plane")
    fig.tight_layout()
    with atomic_open(out, "wb") as fh:
        fig.savefig(fh, format="png", dpi=100)
    plt.close(fig)
