"""Stage "axes": are the joint axes as drawn, or do the data ask for tilted ones?

The ten axis tilts (:data:`~spfinger.kinematics.params.AXIS_PARAM_NAMES`) are candidates
a finger as drawn does not need: fitted on such a finger they only cost accuracy (a few
per cent of held-out error). So the calibration first fits the drawn axes, then asks the
data whether the tilted model is the better explanation, by the Laplace evidence of each
model under its priors (:func:`~spfinger.calib.solve.log_evidence`; the tilts' prior is
the stated hole tolerance), each with the noise scale its own residuals give (a σ
estimated with the drawn axes' misfit would otherwise hide what the tilts explain): the
Bayes factor weighs the better fit against the prior volume the extra parameters spend,
so a finger without misalignment keeps its drawn axes. When the tilts win, the noise
stage runs again with them, so σ and the outliers belong to the model kept.

Cheap first: a Gauss–Newton step of the tilted model from the drawn-axes fit predicts its
evidence; only when that prediction is not hopeless is the tilted model fitted and its
evidence taken at its own optimum. A Bayes factor that is inconclusive (the drawn fit can
absorb a tilt on its training poses and still predict the others worse) is settled by
cross-validating both models on the same folds. docs/calibration.md, "Joint axes", has
the rules and what they were measured on.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spfinger.calib.identifiability import analyse
from spfinger.calib.problem import CalibrationProblem, tilt_mask
from spfinger.calib.solve import Fit, StagedFit, identify_staged, log_evidence
from spfinger.calib.validate import cross_validate, heldout_norms
from spfinger.kinematics.errors import InputError
from spfinger.kinematics.params import (
    AXIS_JOINTS,
    AXIS_PARAM_NAMES,
    N_PARAMS,
    PARAM_NAMES,
    TILT_INDEX,
)

__all__ = ["AXIS_MODES", "MIN_LOG_BAYES", "AxisDecision", "check_axis_mode", "select_axes",
           "tilt_change", "tilt_mask", "tilt_table"]

#: ``--axes``: decide from the data, keep the drawing, or always fit the tilts
AXIS_MODES = ("auto", "drawn", "fit")
#: the log Bayes factor the tilted model must reach to be kept: "positive" evidence on
#: Kass & Raftery's scale (2 ln K > 2), so a coin-flip between the models keeps the drawing
MIN_LOG_BAYES = 1.0
#: a log Bayes factor within this much below zero is inconclusive: cross-validation of
#: both models decides
CV_BAND = 12.0
#: standard errors by which the held-out squared residuals must drop, and the share of the
#: held-out RMS the tilts must take off (see :func:`_paired_better`)
SIGNIFICANCE = 1.0
MIN_HELDOUT_GAIN = 0.03
#: the step's prediction may undershoot the fitted optimum (the model is nonlinear in the
#: tilts): fit whenever it is within this much of the drawn-axes evidence
_SCREEN_MARGIN = 3.0


@dataclass
class AxisDecision:
    """What the axes stage decided and why."""

    mode: str
    tilted: bool
    #: ln of the Bayes factor tilted : drawn (None when not compared)
    log_bayes: float | None = None
    #: whether ``log_bayes`` is the Gauss–Newton prediction (the tilted model not fitted)
    predicted: bool = False
    #: the tilts the data determine (names), in the tilted model's free set
    identifiable: list[str] = field(default_factory=list)
    note: str = ""
    #: the tilted model's problem and staged fit, when it was fitted
    staged: StagedFit | None = None
    #: the drawn-axes fit's cross-validation (``cross_validate``), when this stage ran it
    #: and kept the drawing: the validation stage's own, computed once
    crossval: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "tilted": self.tilted, "log_bayes_factor": self.log_bayes,
                "predicted": self.predicted, "identifiable": list(self.identifiable),
                "note": self.note}


def _tilted_problem(problem: CalibrationProblem, z: np.ndarray,
                    min_information: float) -> CalibrationProblem | None:
    """The problem with the tilts as candidates and the well-determined ones freed (None
    when the data determine none). Unlike the geometry's weak directions, which the prior
    holds while they are free, a tilt the data barely see would only add variance: the
    candidates enter when they reach ``min_information``."""
    cands = problem.candidates | tilt_mask()
    wide = problem.with_candidates(cands, free=np.ones(N_PARAMS, bool))
    zw = problem.z_in(wide, z)
    ident = analyse(wide, zw, min_information=min_information)
    seen = ident.order[: ident.count]
    tilts = np.zeros(N_PARAMS, bool)
    tilts[seen] = True
    tilts &= tilt_mask()
    if not tilts.any():
        return None
    return problem.with_candidates(cands, free=problem.free | tilts)


def _paired_better(tilted: np.ndarray, drawn: np.ndarray) -> tuple[bool, str]:
    """Whether the tilted model predicts the held-out points better than the drawn one:
    its held-out RMS lower by ``MIN_HELDOUT_GAIN`` and the drop of the squared residuals,
    point by point, beyond ``SIGNIFICANCE`` standard errors. (Tilts can absorb a little of
    the drives' unmodelled play and Hall error: on such data without any tilt they edged
    ahead by 1.6 % at 1.8 standard errors, yet predicted the true points 13 % worse.)"""
    d = tilted**2 - drawn**2
    mean, se = float(np.mean(d)), float(np.std(d, ddof=1) / math.sqrt(d.size))
    rms_t, rms_d = (float(np.sqrt(np.mean(v**2))) for v in (tilted, drawn))
    keep = mean + SIGNIFICANCE * se < 0.0 and rms_t < (1.0 - MIN_HELDOUT_GAIN) * rms_d
    return keep, (f"RMS {rms_t:.4g} mm with the tilts against {rms_d:.4g} without, "
                  f"{100 * (1 - rms_t / rms_d):+.1f} % (squared residual {mean:+.3g} ± "
                  f"{se:.2g} mm² a point): {'kept' if keep else 'not enough'}")


def check_axis_mode(mode: str) -> None:
    """Refuse an ``--axes`` mode other than :data:`AXIS_MODES` (InputError)."""
    if mode not in AXIS_MODES:
        raise InputError(f"must be one of {', '.join(AXIS_MODES)}", column="--axes",
                         value=mode)


def select_axes(problem: CalibrationProblem, fit: Fit, *, mode: str = "auto",
                use_prior: bool = True, min_information: float = 1.0,
                loss: str = "linear", f_scale: float = 3.0, folds: int = 5,
                progress: Callable[[str], None] | None = None) -> AxisDecision:
    """Decide between the drawn axes (``problem``, fitted as ``fit``) and tilted ones.

    Parameters
    ----------
    mode : "auto" (the evidence decides), "drawn" (keep them), "fit" (fit the tilts the
        data determine, whatever the evidence says).

    Returns
    -------
    AxisDecision
        With ``staged`` the tilted model's fit when the decision is "tilted".
    """
    check_axis_mode(mode)
    if mode == "drawn" or problem.candidates[TILT_INDEX:].all():
        why = ("--axes drawn" if mode == "drawn"
               else "the nominal's axes are tilted already: the tilts are fitted with the rest")
        return AxisDecision(mode, bool(problem.candidates[TILT_INDEX:].all()), note=why)
    if mode == "auto" and not use_prior:
        return AxisDecision(mode, False, note="without priors there is no evidence to weigh "
                            "the tilts by: the axes are held as drawn (--axes fit fits them)")
    tilted = _tilted_problem(problem, fit.z, min_information)
    if tilted is None:
        return AxisDecision(mode, False, note="the poses determine no axis tilt well")
    names = [PARAM_NAMES[i] for i in tilted.free_idx if i >= TILT_INDEX]
    z0 = problem.z_in(tilted, fit.z)
    e_drawn = log_evidence(problem, fit.z, profile_noise=True)
    if mode == "auto":
        predicted = log_evidence(tilted, z0, profile_noise=True, step=True) - e_drawn
        if predicted < -(CV_BAND + _SCREEN_MARGIN):
            return AxisDecision(mode, False, predicted, True, names,
                                "the tilts would not pay for themselves")
    if progress:
        progress(f"      axes: fitting {len(names)} tilt angles")
    staged = identify_staged(tilted, z0, loss=loss, f_scale=f_scale, progress=progress)
    log_bayes = log_evidence(staged.problem, staged.fit.z, profile_noise=True) - e_drawn
    keep = mode == "fit" or log_bayes >= MIN_LOG_BAYES
    note = ("--axes fit" if mode == "fit" else
            "the data favour tilted axes" if keep else "the tilts do not pay for themselves")
    if mode == "auto" and not keep and log_bayes > -CV_BAND and folds >= 2:
        # inconclusive: the drawn fit can absorb a tilt on the training poses (its data
        # RMS then looks fine) and still predict the others worse; held-out data decide
        if progress:
            progress("      axes: the evidence is inconclusive, cross-validating both")
        opts = {"loss": loss, "f_scale": f_scale}
        # the drawn model's in full: the validation stage reuses it if the drawing stays
        crossval = cross_validate(problem, k=folds, start=fit.z, with_norms=True, **opts)
        keep, text = _paired_better(
            heldout_norms(staged.problem, k=folds, start=staged.fit.z, **opts),
            crossval.pop("norms"))  # type: ignore[arg-type]
        note = f"the evidence is inconclusive; held out, {text}"
        if not keep:
            return AxisDecision(mode, False, log_bayes, False, names, note,
                                crossval=crossval)
    return AxisDecision(mode, keep, log_bayes, False, names, note,
                        staged if keep else None)


def tilt_table(problem: CalibrationProblem, z: np.ndarray, std: np.ndarray
               ) -> list[dict[str, Any]]:
    """Per joint whose axis the fit tilted: the two angles and the tilt (rad, deg) ± σ.

    ``std``: the 1-σ of z (the uncertainty stage's)."""
    out = []
    dp = problem.corrections(z)
    p = problem.p0 + dp
    sd = np.zeros(N_PARAMS)
    sd[problem.free_idx] = std[: problem.free_idx.size]
    for j, joint in enumerate(AXIS_JOINTS):
        i = TILT_INDEX + 2 * j
        if not (problem.free[i] or problem.free[i + 1]):
            continue
        a, b = float(p[i]), float(p[i + 1])
        t = math.hypot(a, b)
        # σ of |(a, b)| by first order (the larger σ where t is within noise of zero)
        st = (math.hypot(a * sd[i], b * sd[i + 1]) / t if t > 0
              else float(max(sd[i], sd[i + 1])))
        out.append({"joint": joint, "names": list(AXIS_PARAM_NAMES[2 * j: 2 * j + 2]),
                    "a": a, "b": b, "sigma_a": float(sd[i]), "sigma_b": float(sd[i + 1]),
                    "tilt_deg": math.degrees(t), "sigma_deg": math.degrees(st)})
    return out


def tilt_change(drawn: CalibrationProblem, z_drawn: np.ndarray, tilted: CalibrationProblem,
                z_tilted: np.ndarray, motors: np.ndarray) -> dict[str, float]:
    """How far (mm) the tilted fit's fingertip, as the first device sees it, lies from the
    drawn-axes fit's over ``motors``: the error the tilts explain (RMS, max)."""
    pts = []
    for pb, z in ((drawn, z_drawn), (tilted, z_tilted)):
        b = pb.blocks[0]
        ev = pb.model_at(z).evaluate(motors, on_fail="mask")
        ok = ev.failed_loop == 0
        pred = np.full((len(motors), b.model.dim), np.nan)
        pred[ok] = b.model.predict(ev.tip[ok], z[b.cols])
        pts.append(pred * b.model.mm_per_unit(z[b.cols]))
    d = np.linalg.norm(pts[1] - pts[0], axis=1)
    d = d[np.isfinite(d)]
    return {"rms": float(np.sqrt(np.mean(d**2))) if d.size else 0.0,
            "max": float(d.max()) if d.size else 0.0}
