"""The calibration as stages: load → choose → identify → validate → report → write.

Each stage is a function of its own module, callable and testable alone
(:func:`spfinger.calib.datasets.load_dataset`, :func:`spfinger.calib.identifiability.choose`,
:func:`spfinger.calib.solve.identify`, :mod:`spfinger.calib.validate`, :mod:`spfinger.calib.report`,
:func:`spfinger.calib.export.export_params`); :func:`calibrate` chains them with sane defaults.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from spfinger.calib.axes import (
    AxisDecision,
    check_axis_mode,
    select_axes,
    tilt_change,
    tilt_table,
)
from spfinger.calib.datasets import (
    LENGTH_UNIT_WORDS,
    LENGTH_UNITS,
    Dataset,
    check_length_unit,
    distance_ratio,
)
from spfinger.calib.errors import IdentifiabilityError
from spfinger.calib.identifiability import Identifiability, analyse, choose
from spfinger.calib.measurement import Rigid
from spfinger.calib.noise import NoiseModel, estimate_noise, outlier_text
from spfinger.calib.priors import PARAMETER_GROUPS, Priors, calibration_covariance
from spfinger.calib.problem import CalibrationProblem, default_candidates
from spfinger.calib.solve import (
    BOUND_SIGMAS,
    PRIOR_CONTRADICTED,
    Fit,
    StagedFit,
    identify_staged,
    log_evidence,
)
from spfinger.calib.uncertainty import (
    Uncertainty,
    crb_floor,
    estimate_uncertainty,
    workspace_maps,
)
from spfinger.calib.validate import cross_validate, fit_variants, score
from spfinger.kinematics import FingerModel, FingerParams, Registration
from spfinger.kinematics.compiled import batch_fk_compiles
from spfinger.kinematics.errors import InputError
from spfinger.kinematics.params import PARAM_NAMES, TILT_INDEX, dumps_params, param_unit
from spfinger.kinematics.sections import (
    Backlash,
    Cameras,
    HallError,
    Marker,
    marker_as_tip,
    section_of,
)
from spfinger.kinematics.threads import single_threaded_blas

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["REFIT_NOISE_LIMIT", "CalibrationOptions", "CalibrationResult", "calibrate"]

#: a refit of a named subset whose residuals exceed the device's noise by this factor
#: (s/σ) is contradicted by its data: it says so. A right refit is above 1 too: its
#: residuals carry the held parameters' own error (1.2–1.44 measured on simulated re-zeros
#: from 10 poses); a crank pin moved 0.5 mm as well gave 2.28, a rod 0.4 mm longer only
#: 1.75 (the refit absorbs much of what it was not asked to fit)
REFIT_NOISE_LIMIT = 2.0


@dataclass
class CalibrationOptions:
    """Options of :func:`calibrate` (the CLI's flags)."""

    loss: str = "linear"
    f_scale: float = 3.0
    use_prior: bool = True
    priors: Priors | None = None
    min_information: float = 1.0
    folds: int = 5
    validation: list[Dataset] = field(default_factory=list)
    use_given_sigma: bool = True
    #: leave out the points the outlier test rejects (False: fit every row)
    reject_outliers: bool = True
    #: accept poses that cover only part of the motor box (predictions outside extrapolate)
    allow_partial: bool = False
    #: a free set given by name (a refit of a few parameters: ``--only``) instead of the
    #: identifiable one; the pose-set checks then only ask that the data determine the
    #: device frames
    free: list[str] | None = None
    progress: Callable[[str], None] | None = None
    #: estimate the abduction motor's Hall interpolation error with this period (rad at
    #: the output; the drive units know it, ``spfinger.drivers.units.AxisUnits.hall_period``)
    hall_period: float | None = None
    #: the joint axes: "auto" (tilted only when the evidence favours it), "drawn", "fit"
    axes: str = "auto"
    #: the pin holes' stated direction tolerance, 1 σ per tilt angle (rad; None: the
    #: priors' own, :data:`spfinger.calib.priors.AXIS_TOLERANCE_RAD` by default)
    axis_tolerance: float | None = None
    #: a refit's readings model held as the calibration identified it (applied, not
    #: fitted): backlash (3,) and Hall error (period, (a, c)); see :func:`held_readings`
    known_backlash: np.ndarray | None = None
    known_hall: tuple[float, np.ndarray] | None = None
    #: a refit's 3-D device frame held as the calibration's registration (the tracker not
    #: moved since): :class:`spfinger.kinematics.Registration`
    known_frame: Registration | None = None


@dataclass
class CalibrationResult:
    """Everything a calibration produced."""

    params: FingerParams
    problem: CalibrationProblem
    identifiability: Identifiability
    fit: Fit
    uncertainty: Uncertainty
    summary: dict[str, Any]
    #: the datasets as given (outliers included; ``problem`` holds the inliers)
    datasets: list[Dataset] = field(default_factory=list)

    def to_frame(self) -> pd.DataFrame:
        """Per-pose residuals as a DataFrame (:func:`spfinger.calib.frames.residual_frame`)."""
        from spfinger.calib.frames import residual_frame

        return residual_frame(self)

    def params_table(self) -> pd.DataFrame:
        """The parameters: value, σ, nominal, prior, free/fixed
        (:func:`spfinger.calib.frames.params_frame`)."""
        from spfinger.calib.frames import params_frame

        return params_frame(self)


def _say(opts: CalibrationOptions, text: str) -> None:
    if opts.progress:
        opts.progress(text)


def _check_units(ds: Dataset, model: FingerModel) -> None:
    """The points' length unit, and when the points are fine but the finger's size is not,
    the sliders' unit (readings in cm or inches put the poses too close together)."""
    def tips(M: np.ndarray) -> np.ndarray:
        ev = model.evaluate(M, on_fail="mask")
        return np.where((ev.failed_loop > 0)[:, None], np.nan, ev.tip)

    try:
        check_length_unit(ds, tips(ds.motors))
    except InputError as exc:
        for flag in ("cm", "in"):
            k, unit = LENGTH_UNITS[flag], LENGTH_UNIT_WORDS[flag]
            M = ds.motors * np.array([1.0, k, k])
            ratio = distance_ratio(ds.points, tips(M))
            if ratio is not None and 0.8 <= ratio <= 1.25:
                raise InputError(f"the slider readings m2, m3 look like {unit} (×{k:g} "
                                 f"makes the poses match the points); give them in mm or "
                                 f"say so with --slider-unit {flag}",
                                 source=ds.source, column="m2") from None
        raise exc from None
    _check_angle_unit(ds, model, tips)


def _check_angle_unit(ds: Dataset, model: FingerModel, tips: Callable) -> None:
    """m1 in degrees that happen to lie inside the rad limits (a small abduction range):
    the fit would be poor; the points say which reading explains them."""
    from spfinger.calib.measurement import kabsch

    M = ds.motors.copy()
    M[:, 0] = np.radians(M[:, 0])
    if np.ptp(ds.motors[:, 0]) < 1e-9:
        return

    def misfit(X: np.ndarray) -> float:
        ok = np.all(np.isfinite(X), axis=1)
        if np.count_nonzero(ok) < 4:
            return math.inf
        R, t = kabsch(X[ok], ds.points[ok])
        return float(np.sqrt(np.mean(np.sum((X[ok] @ R.T + t - ds.points[ok]) ** 2, 1))))

    as_rad, as_deg = misfit(tips(ds.motors)), misfit(tips(M))
    if as_deg < 0.25 * as_rad and as_rad > 1.0:
        raise InputError(f"m1 looks like degrees: read as degrees the poses match the points "
                         f"{as_rad / as_deg:.0f}× better ({as_deg:.2f} mm RMS against "
                         f"{as_rad:.2f} mm); give m1 in rad or say so with --angle-unit deg",
                         source=ds.source, column="m1")


@single_threaded_blas()
def calibrate(datasets: list[Dataset], nominal: FingerParams,
              options: CalibrationOptions | None = None) -> CalibrationResult:
    """Calibrate the finger from datasets (any mix of 3-D and camera sets).

    The free set is the identifiable one: with priors (default) every direction the data
    see at all (the numerical rank, MAP keeps the weak ones near nominal); without, those
    whose information reaches ``min_information``. Validation datasets, when given, must be
    measured by the same devices as the datasets at the same index of their kind.
    """
    opts = options or CalibrationOptions()
    check_axis_mode(opts.axes)        # before any fitting (the axes stage checks again)
    priors = opts.priors or Priors.default()
    if opts.axis_tolerance is not None:
        priors = priors.with_axis_tolerance(opts.axis_tolerance)
    given = nominal
    marker = section_of(nominal, Marker)
    if marker is not None:
        # the data are the marker's: the fit's "fingertip" is the marker's point, its
        # prior the tip's tolerance and the marker's placement together
        _say(opts, "      the measured point is the marker "
                   f"({', '.join(f'{v:+.3g}' for v in marker.offset)} mm from the tip, "
                   f"± {marker.tolerance:g} mm): fitted as the point, the tip is it less "
                   "the offset")
        nominal = marker_as_tip(nominal)
        if priors.cov is None:
            # (a refit's priors come from a calibration's covariance, whose GI carries the
            # placement already: widened once, not twice)
            gi = [PARAM_NAMES.index(f"GI{c}") for c in "xyz"]
            priors = priors.with_sigma({i: math.hypot(float(priors.sigma[i]),
                                                      marker.tolerance) for i in gi})
    candidates = default_candidates(nominal)
    if opts.free is not None:
        # a refit that names tilts fits them (--only axes)
        candidates |= np.isin(np.array(PARAM_NAMES), opts.free)
    problem = CalibrationProblem(nominal, datasets, None, priors, opts.use_prior,
                                 hall_period=opts.hall_period, candidates=candidates,
                                 known_backlash=opts.known_backlash,
                                 known_hall=opts.known_hall, known_frame=opts.known_frame)
    for d in [*datasets, *opts.validation]:
        if d.kind == "3d":
            _check_units(d, problem.nominal_model)
    _say(opts, f"[1/6] choose: identifiability at {sum(len(d) for d in datasets)} poses")
    if batch_fk_compiles(problem.branches):
        _say(opts, "      compiling the fit's kinematics to C (once on this machine, a few "
                   "seconds)")
    forced = checked = None
    if opts.free is not None:
        forced = np.isin(np.array(PARAM_NAMES), opts.free)
    else:
        checked = choose(problem, min_information=opts.min_information,  # the pose-set
                         allow_partial=opts.allow_partial)                # checks, early

    _say(opts, "[2/6] noise: σ per dataset and outliers, with the fit")
    st = _noise_and_identify(problem, datasets, opts, forced, checked)
    drawn = (st.problem, st.fit)
    axes = (select_axes(st.problem, st.fit, mode=opts.axes, use_prior=opts.use_prior,
                        min_information=opts.min_information, loss=opts.loss,
                        f_scale=opts.f_scale, folds=opts.folds, progress=opts.progress)
            if opts.free is None else AxisDecision(
                opts.axes, bool(candidates[TILT_INDEX:].any()),
                note="--only: the parameters named"))
    _say(opts, "      axes: " + _axes_text(axes))
    if axes.staged is not None:
        # σ and the outliers were judged with the drawn axes' misfit: judge them again
        # with the tilts free (the tilted model's free set), and fit from there
        _say(opts, "[2/6] noise again, with the tilted axes")
        tilted = problem.with_candidates(axes.staged.problem.candidates)
        st = _noise_and_identify(tilted, datasets, opts, axes.staged.problem.free)
    noise, ident, problem, fit = st.noise, st.ident, st.problem, st.fit
    contradicted = st.contradicted
    # what the stages widened, read off the priors the final fit used
    widened = _widening(priors, problem.priors)
    prior_scale = max(widened.values(), default=1.0)
    notes = [_widened_text(contradicted, widened)] if contradicted else []
    for w in (*noise.warnings, *notes, *fit.warnings):
        _say(opts, f"      warning: {w}")
    unc = estimate_uncertainty(problem, fit.z, use_given_sigma=opts.use_given_sigma)
    if opts.free is not None and unc.noise_ratio > REFIT_NOISE_LIMIT:
        w = (f"the refit of {_short_list(opts.free)} leaves s/σ = {unc.noise_ratio:.2f}: "
             "the residuals are larger than the device's noise, so more than these "
             "parameters changed (or the device did); refit more of them or recalibrate")
        notes.append(w)
        _say(opts, f"      warning: {w}")
    _say(opts, "[4/6] validate: baselines and cross-validation")
    fit_opts = {"loss": opts.loss, "f_scale": opts.f_scale}
    variants = fit_variants(problem, fit.z)
    train = score(variants).stats()
    cv = axes.crossval or (cross_validate(problem, k=opts.folds, progress=opts.progress,
                                          start=fit.z, **fit_opts)
                           if opts.folds >= 2 else None)
    external = _external(problem, variants, opts.validation)
    _say(opts, "[5/6] uncertainty over the workspace")
    lim = nominal.limits
    rng = np.random.default_rng(0)
    Mw = lim[:, 0] + rng.random((2000, 3)) * (lim[:, 1] - lim[:, 0])
    # the map covers where the calibrated finger closes: a random sample near a lock of
    # the fitted geometry (not a measured pose) is counted and skipped, not fatal
    closes = problem.model_at(fit.z).evaluate(Mw, on_fail="mask").failed_loop == 0
    n_open = int(np.count_nonzero(~closes))
    Mw = Mw[closes]
    if n_open:
        _say(opts, f"      {n_open} of {closes.size} workspace samples do not close with the "
                   "calibrated geometry: left out of the map (see fit warnings)")
    sig_w, floors = workspace_maps(problem, fit.z, unc.cov, Mw)
    axes_summary = axes.to_dict()
    if problem.free[TILT_INDEX:].any():     # tilts fitted (this stage's, a refit's)
        axes_summary["tilts"] = tilt_table(problem, fit.z, unc.std)
    if axes.staged is not None:
        axes_summary["tip_change_mm"] = tilt_change(drawn[0], drawn[1].z, problem, fit.z,
                                                    Mw)
    floors_w = [f[0] for f in floors]
    coverage = _coverage(problem, Mw, sig_w, ident)
    if coverage["warning"]:
        notes.append(coverage["warning"])
        _say(opts, f"      warning: {coverage['warning']}")
    summary = {
        "datasets": [{"path": d.source, "kind": d.kind, "plane": d.plane, "points": len(d),
                      "sha256": d.sha256} for d in datasets],
        "identifiability": ident.to_dict(),
        "noise": noise.to_dict(),
        "free": [PARAM_NAMES[i] for i in problem.free_idx],
        "axes": axes_summary,
        "fit": {"evaluations": fit.nfev, "seconds": fit.seconds, "status": fit.message,
                "data_rms_sigma": fit.data_rms_sigma, "loss": opts.loss,
                "prior": opts.use_prior, "outliers": fit.outliers,
                "warnings": [*noise.warnings, *notes, *fit.warnings],
                "prior_scale": prior_scale, "prior_widened": widened,
                "prior_contradicted": list(contradicted),
                "noise_ratio": unc.noise_ratio, "dof": unc.dof},
        "train": train,
        "crossval": cv,
        "validation": external,
        "workspace": {"device": problem.blocks[0].dataset.source,
                      "tip_sigma_median_mm": float(np.median(sig_w)),
                      "tip_sigma_max_mm": float(np.max(sig_w)),
                      "samples": int(Mw.shape[0]), "unclosable_samples": n_open,
                      "floor_prediction_rms_mm": [float(f) for f in floors_w]},
        "coverage": {k: v for k, v in coverage.items() if k != "warning"},
        "correlations": unc.correlations,
        "corrections": _corrections(problem, fit.z, unc),
        "backlash": _backlash(problem, fit.z, unc),
        "hall": _hall(problem, fit.z, unc),
    }
    if marker is not None:
        summary["marker"] = _marker_summary(marker, summary)
        for w in summary["marker"]["warnings"]:
            _say(opts, f"      warning: {w}")
    _say(opts, "[6/6] write")
    params = _calibrated_params(problem, fit.z, unc, summary)
    if marker is not None:
        params = _tip_from_marker(params, marker)
        prov = {**params.extra["provenance"], "nominal_sha256": hashlib.sha256(
            dumps_params(given).encode()).hexdigest()}
        params = params.replace(extra={**params.extra, "provenance": prov})
    return CalibrationResult(params, problem, ident, fit, unc, summary, list(datasets))


def _marker_summary(marker: Marker, summary: dict[str, Any]) -> dict[str, Any]:
    """The tip's uncertainty with the marker's placement in it: the workspace σ (3-D RMS)
    of the measured point and the tolerance's √3·tol on top."""
    ws = summary["workspace"]
    add = 3.0 * marker.tolerance ** 2
    tip_med = math.sqrt(ws["tip_sigma_median_mm"] ** 2 + add)
    tip_max = math.sqrt(ws["tip_sigma_max_mm"] ** 2 + add)
    warnings = []
    if marker.tolerance > 2.0 * ws["tip_sigma_median_mm"]:
        warnings.append(
            f"the fingertip is known to ±{tip_med:.3g} mm (RMS), the measured marker to "
            f"±{ws['tip_sigma_median_mm']:.3g} mm: the marker's placement (±"
            f"{marker.tolerance:g} mm a coordinate) dominates; a probe touch of the tip or "
            "a camera view of it would pin the tip")
    return {"offset_mm": [float(v) for v in marker.offset],
            "tolerance_mm": marker.tolerance,
            "measured_point_sigma_median_mm": ws["tip_sigma_median_mm"],
            "tip_sigma_median_mm": tip_med, "tip_sigma_max_mm": tip_max,
            "warnings": warnings}


def _tip_from_marker(params: FingerParams, marker: Marker) -> FingerParams:
    """The calibrated marker point's parameters back to the tip's: GI less the offset,
    and the placement tolerance on GI's variance in the written covariance."""
    out = marker_as_tip(params, sign=-1.0)
    cov = out.extra.get("covariance")
    if cov is not None and marker.tolerance > 0:
        names = list(cov["names"])
        matrix = np.array(cov["matrix"], dtype=float)
        for c in "xyz":
            if f"GI{c}" in names:
                k = names.index(f"GI{c}")
                matrix[k, k] += marker.tolerance ** 2
        out = out.replace(extra={**out.extra, "covariance": {**cov,
                                                             "matrix": matrix.tolist()}})
    return out


@dataclass
class _Fitted:
    """The noise stage and the fit on its inliers."""

    noise: NoiseModel
    ident: Identifiability
    problem: CalibrationProblem
    fit: Fit
    contradicted: tuple[str, ...]


def _noise_and_identify(problem: CalibrationProblem, datasets: list[Dataset],
                        opts: CalibrationOptions, forced: np.ndarray | None,
                        checked: Identifiability | None = None) -> _Fitted:
    """Stages "noise" and "identify": σ and outliers with the fit, the pose-set checks on
    the rows kept, and the fit on them (``forced``: a free set given, else the
    identifiable one; ``checked``: the checks' result on every row, which stands when
    the noise stage kept them all at their stated σ)."""
    rows = _RowFitter(problem, opts, forced)
    noise = estimate_noise(datasets, rows.fit, reject_outliers=opts.reject_outliers,
                           progress=opts.progress)
    for s in noise.sigma:
        _say(opts, f"      {s['source']}: σ {', '.join(f'{v:.4g}' for v in s['sigma'])} "
                   f"({s['from']})")
    if noise.outliers:
        _say(opts, f"      {len(noise.outliers)} outlier(s) left out: " + ", ".join(
            outlier_text(o) for o in noise.outliers[:10])
            + (" …" if len(noise.outliers) > 10 else ""))
    _check_explained(noise)
    # the last round's problem: its priors as widened, its device frames for a warm start
    last, z_last = noise.fit
    # the pose-set checks on the rows kept; the free set is the last round's (chosen at
    # nominal, widened at the fitted finger)
    every = last.with_datasets(noise.datasets, free=np.ones_like(last.free))
    # the same rows at the same σ (the checks weigh the poses by σ: at an estimated one
    # a pose set can turn out degenerate that passed at the default)
    kept_all = all(a.sigma is not None and b.sigma is not None and len(a) == len(b)
                   and np.array_equal(a.sigma, b.sigma)
                   for a, b in zip(noise.datasets, datasets, strict=True))
    if forced is not None:
        ident = analyse(every, min_information=opts.min_information)
    elif checked is not None and kept_all:
        # the same poses passed the checks already (their reference counts are the cost)
        ident = dataclasses.replace(analyse(every, min_information=opts.min_information),
                                    partial=checked.partial)
    else:
        ident = choose(every, min_information=opts.min_information,
                       allow_partial=opts.allow_partial)
    problem = last.with_datasets(noise.datasets)
    k = len(problem.free_idx)
    _say(opts, f"      {k} parameters free ({ident.count} well determined, rank "
               f"{ident.rank}); {len(ident.null_directions)} null directions stay nominal")
    _say(opts, "[3/6] identify")
    staged = identify_staged(problem, z_last, loss=opts.loss, f_scale=opts.f_scale,
                             progress=opts.progress)
    fit = staged.fit
    _say(opts, f"      converged in {fit.nfev} evaluations, {fit.seconds:.2f} s; data RMS "
               f"{fit.data_rms_sigma:.3f} σ")
    # the rounds' priors were widened from the given ones; this fit started from those
    # (how far, the caller reads off staged.problem's priors)
    return _Fitted(noise, ident, staged.problem, fit, rows.contradicted or staged.contradicted)


#: a fit whose noise is this large against the spread of the points explains nothing
_MAX_NOISE_TO_SPREAD = 0.2


def _check_explained(noise: NoiseModel) -> None:
    """The fit must explain the data: residuals that are a sizeable part of the points'
    own spread mean motors paired with the wrong points, a wrong nominal or another finger
    (the units were checked on reading, against the nominal finger's reach). A stated σ
    smaller than the residuals is no such evidence: the noise stage puts a between-pose σ
    on top of it."""
    from spfinger.calib.errors import CalibrationError

    for ds, info in zip(noise.datasets, noise.sigma, strict=True):
        spread = float(np.sqrt(np.mean(np.sum((ds.points - ds.points.mean(0)) ** 2, 1))))
        s = float(np.sqrt(np.sum(np.square(info["sigma"]) * (
            1 if info["per_axis"] else ds.points.shape[1]))))
        if s > _MAX_NOISE_TO_SPREAD * spread:
            raise CalibrationError(
                f"the fit diverged on {info['source']}: the residuals ({s:.3g} RMS) are "
                f"{100 * s / spread:.0f} % of the points' own spread ({spread:.3g}) (motors "
                "paired with the wrong points — shifted rows, a clock offset —, a wrong "
                "nominal, or data from another finger?)")


def _free_set(ident: Identifiability, opts: CalibrationOptions) -> np.ndarray:
    """Free parameters: with priors every direction the data see (MAP keeps the weak ones
    near nominal), without only the well-determined ones."""
    free = np.zeros_like(ident.free)
    free[ident.order[: ident.rank if opts.use_prior else ident.count]] = True
    return free


def _coverage(problem: CalibrationProblem, Mw: np.ndarray, sig_w: np.ndarray,
              ident: Identifiability) -> dict[str, Any]:
    """Where the data are: the motor box the poses span, the share of the workspace
    outside it (where predictions extrapolate) and the fingertip σ in and out."""
    M = np.vstack([b.dataset.motors for b in problem.blocks])
    box = np.stack([M.min(0), M.max(0)], 1)
    lim = problem.nominal.limits
    span = np.maximum(lim[:, 1] - lim[:, 0], 1e-12)
    inside = np.all((Mw >= box[:, 0]) & (Mw <= box[:, 1]), axis=1)
    out: dict[str, Any] = {
        "data_box": box.tolist(),
        "box_fraction": float(np.prod((box[:, 1] - box[:, 0]) / span)),
        "workspace_outside": float(np.mean(~inside)) if inside.size else 0.0,
        "tip_sigma_median_inside_mm": float(np.median(sig_w[inside])) if inside.any()
        else None,
        "tip_sigma_median_outside_mm": float(np.median(sig_w[~inside])) if (~inside).any()
        else None,
        "partial": ident.partial, "warning": None}
    if ident.partial:
        ranges = ", ".join(f"m{j + 1} [{box[j, 0]:.3g}, {box[j, 1]:.3g}]" for j in range(3))
        held = ", ".join(ident.weak[:8]) or "see the null directions"
        out["warning"] = (
            f"partial range: the poses cover {ranges} ({100 * out['box_fraction']:.0f} % of "
            f"the motor box) and identify {ident.partial['identified']} parameters where as "
            f"many random poses identify {ident.partial['random_poses_identify']}; held by "
            f"the prior: {held}. Predictions outside that box ("
            f"{100 * out['workspace_outside']:.0f} % of the workspace) extrapolate: "
            f"fingertip σ median {out['tip_sigma_median_outside_mm'] or 0:.3f} mm there, "
            f"{out['tip_sigma_median_inside_mm'] or 0:.3f} mm inside")
    return out


class _RowFitter:
    """The fit the noise stage repeats on the rows it keeps: the free set chosen (at nominal,
    then again at the fitted finger), :func:`identify_staged` from there; later rounds start
    where the last one ended (and, after a round that found the nominal far off, also
    afresh, the better evidence kept). Remembers how the last round set the priors' width."""

    def __init__(self, problem: CalibrationProblem, opts: CalibrationOptions,
                 forced: np.ndarray | None) -> None:
        self.problem, self.opts, self.forced = problem, opts, forced
        self.scale: float = 1.0
        self.contradicted: tuple[str, ...] = ()

    def _staged(self, pb: CalibrationProblem, z0: np.ndarray | None, loss: str | None = None
                ) -> StagedFit:
        return identify_staged(pb, z0, loss=loss or self.opts.loss, f_scale=self.opts.f_scale,
                               max_rms_sigma=None, final=False)

    def fit(self, active: list[Dataset], previous: tuple[CalibrationProblem, np.ndarray] | None
            ) -> tuple[CalibrationProblem, np.ndarray]:
        opts = self.opts
        if previous is not None and opts.use_prior:
            # the free set (the numerical rank) does not move with σ: start where the last
            # round ended, with the priors as given (the evidence judges them again at
            # this σ: a first round's σ can make any width look right) — unless that start
            # lies beyond the given priors' bounds, where clipping it back could leave a
            # geometry that does not assemble: then a fresh start
            last, z_last = previous
            given = self.problem.priors
            if np.all(np.abs(z_last[: last.free_idx.size])
                      < 0.99 * BOUND_SIGMAS * given.sigma[last.free_idx]):
                far = self.scale > 1.0     # the last round found the nominal far off
                staged = self._staged(last.with_datasets(active, priors=given), z_last)
                self.scale, self.contradicted = staged.prior_scale, staged.contradicted
                if not far:
                    return staged.problem, staged.fit.z
                # from far away the warm start can hold a basin the first round's robust
                # fit chose on a σ it did not know yet: a fresh start on these rows decides
                warm = (staged.problem, staged.fit.z, self.scale, self.contradicted)
                fresh = self._fresh(active, previous)
                if (log_evidence(fresh[0], fresh[1], profile_noise=True)
                        >= log_evidence(warm[0], warm[1], profile_noise=True)):
                    return fresh
                self.scale, self.contradicted = warm[2], warm[3]
                return warm[0], warm[1]
        return self._fresh(active, previous)

    def _fresh(self, active: list[Dataset],
               previous: tuple[CalibrationProblem, np.ndarray] | None
               ) -> tuple[CalibrationProblem, np.ndarray]:
        """The round's fit from the nominal: the free set chosen there, staged from it."""
        opts = self.opts
        pb = self.problem.with_datasets(active)
        free = self.forced if self.forced is not None else _free_set(
            analyse(pb, min_information=opts.min_information), opts)
        # the first round fits every row, gross errors included, at a σ it does not know
        # yet: a robust loss keeps them from throwing the geometry off (the later rounds
        # fit the inliers with the loss asked for)
        first = ("soft_l1" if previous is None and opts.reject_outliers
                 and opts.loss == "linear" else None)
        staged = self._staged(pb.with_free(free), None, first)
        self.scale, self.contradicted = staged.prior_scale, staged.contradicted
        if self.forced is None:
            # the free set was chosen at nominal; far from it the data see other
            # directions: choose again at the fitted finger, refit with both sets free
            at_fit = staged.problem.with_free(np.ones_like(free))
            try:
                again = free | _free_set(analyse(
                    at_fit, staged.problem.z_in(at_fit, staged.fit.z),
                    min_information=opts.min_information), opts)
            except IdentifiabilityError:
                # a round's fit the outliers threw far off: no reliable second choice
                again = free
            if not np.array_equal(again, free):
                wider = staged.problem.with_free(again)
                staged = self._staged(wider, staged.problem.z_in(wider, staged.fit.z), first)
                self.scale *= staged.prior_scale
                self.contradicted = self.contradicted or staged.contradicted
        return staged.problem, staged.fit.z


def _axes_text(axes: AxisDecision) -> str:
    """The axes stage's decision, one line."""
    bf = "" if axes.log_bayes is None else (
        f" (ln Bayes factor {axes.log_bayes:+.1f}{', predicted' if axes.predicted else ''}"
        f" for {len(axes.identifiable)} tilt angles)")
    return ("tilted" if axes.tilted else "as drawn") + f": {axes.note}{bf}"


def _widening(given: Priors, used: Priors) -> dict[str, float]:
    """Per parameter group, how far the tolerances the fit used exceed the given ones
    (the groups widened only)."""
    f = np.divide(used.sigma, given.sigma, out=np.ones_like(used.sigma),
                  where=given.sigma > 0)
    out = {}
    for group, members in PARAMETER_GROUPS.items():
        k = max(float(f[PARAM_NAMES.index(n)]) for n in members)
        if k > 1.0 + 1e-9:
            out[group] = k
    return out


def _widened_text(names: tuple[str, ...], widened: dict[str, float]) -> str:
    head = (f"the estimate of {len(names)} parameter(s) lies more than "
            f"{PRIOR_CONTRADICTED:g} tolerances from nominal ({', '.join(names[:8])}"
            f"{' …' if len(names) > 8 else ''}): ")
    if widened:
        groups = ", ".join(f"{g} ×{k:g}" for g, k in widened.items())
        return head + (f"the tolerances were widened ({groups}), which the data "
                       "support better; the nominal is far from this finger")
    return head + "wider tolerances fit no better, so they were kept"


def _external(problem: CalibrationProblem, variants: dict, validation: list[Dataset]
              ) -> dict[str, Any] | None:
    if not validation:
        return None
    held: list[tuple[int, Dataset]] = []
    used: set[int] = set()
    for ds in validation:
        match = [i for i, b in enumerate(problem.blocks)
                 if b.dataset.kind == ds.kind and b.dataset.plane == ds.plane and i not in used]
        if not match:
            from spfinger.calib.errors import CalibrationError

            raise CalibrationError(f"{ds.source}: no calibration dataset was measured by the "
                                   f"same kind of device ({ds.kind}, {ds.plane})")
        used.add(match[0])
        held.append((match[0], ds))
    stats = score(variants, held).stats()
    var_p = var_h = 0.0
    n = 0
    for i, ds in held:
        fp, fh = crb_floor(problem, variants["calibrated"][1], problem.blocks[i], ds.motors,
                           ds.extra.get("approach"))
        var_p += fp**2 * len(ds)
        var_h += fh**2 * len(ds)
        n += len(ds)
    return {"datasets": [d.source for d in validation], "heldout": stats,
            "floor_prediction_rms": math.sqrt(var_p / n), "floor_heldout_rms":
                math.sqrt(var_h / n)}


def _backlash(problem: CalibrationProblem, z: np.ndarray, unc: Uncertainty
              ) -> dict[str, Any] | None:
    """Estimated backlash per motor, when the datasets carry approach sides."""
    if not problem.backlash:
        return None
    sl = problem.b_cols
    sides = {float(s) for b in problem.blocks for s in b.dataset.extra.get("approach", [])}
    return {"values": [float(v) for v in z[sl]], "std": [float(v) for v in unc.std[sl]],
            "units": ["rad", "mm", "mm"],
            "identified_from": "both approach sides" if {-1.0, 1.0} <= sides else
            "one approach side only: held by its prior, absorbed by the offsets"}


def _hall(problem: CalibrationProblem, z: np.ndarray, unc: Uncertainty
          ) -> dict[str, Any] | None:
    """Estimated Hall interpolation error of the abduction motor, when modelled."""
    if not problem.hall:
        return None
    a, c = (float(v) for v in z[problem.h_cols])
    sa, sc = (float(v) for v in unc.std[problem.h_cols])
    return {"axis": "m1", "period": float(problem.hall_period or 0.0), "sin": a, "cos": c,
            "std": [sa, sc], "amplitude": math.hypot(a, c), "units": "rad",
            "model": "reading = x + sin*sin(2*pi*x/period) + cos*cos(2*pi*x/period)"}


def _corrections(problem: CalibrationProblem, z: np.ndarray, unc: Uncertainty
                 ) -> list[dict[str, Any]]:
    out = []
    for j, i in enumerate(problem.free_idx):
        name = PARAM_NAMES[i]
        out.append({"name": name, "unit": param_unit(name),
                    "nominal": float(problem.p0[i]), "value": float(problem.p0[i] + z[j]),
                    "correction": float(z[j]), "std": float(unc.std[j]),
                    "prior_sigma": float(problem.priors.sigma[i])})
    return out


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("spfinger")
    except PackageNotFoundError:  # running from a source tree
        return "unknown"


def _short_list(names: list[str]) -> str:
    groups = [g for g, members in PARAMETER_GROUPS.items() if list(members) == list(names)]
    return groups[0] if groups else ", ".join(names[:6]) + (" …" if len(names) > 6 else "")


def _covariance_section(problem: CalibrationProblem, cov: np.ndarray) -> dict[str, Any]:
    """The covariance to write: the fit's for its free parameters; for the parameters it
    held at values a calibration estimated (a refit of a few), that calibration's, with no
    correlation to the refitted ones (the refit's σ do not include the held parameters'
    uncertainty)."""
    free = [PARAM_NAMES[i] for i in problem.free_idx]
    found = calibration_covariance(problem.nominal)
    held = [] if found is None else [n for n in found[0] if n not in free]
    names = [n for n in PARAM_NAMES if n in free or n in held]
    C = np.zeros((len(names), len(names)))
    pos = {n: k for k, n in enumerate(names)}
    fi = [pos[n] for n in free]
    C[np.ix_(fi, fi)] = cov
    if held:
        assert found is not None
        src = [found[0].index(n) for n in held]
        hi = [pos[n] for n in held]
        C[np.ix_(hi, hi)] = found[1][np.ix_(src, src)]
    return {"names": names, "units": [param_unit(n) for n in names], "matrix": C.tolist()}


def _calibrated_params(problem: CalibrationProblem, z: np.ndarray, unc: Uncertainty,
                       summary: dict[str, Any]) -> FingerParams:
    base = problem.params_at(z)
    registration = None
    cameras = {}
    for b in problem.blocks:
        d = b.model.to_dict(z[b.cols])
        if isinstance(b.model, Rigid) and registration is None:
            registration = Registration(np.array(d["R"]), np.array(d["t"]))
        elif not isinstance(b.model, Rigid):
            cameras[b.model.plane] = d  # type: ignore[attr-defined]
    q = problem.free_idx.size
    extra = {k: v for k, v in problem.nominal.extra.items()
             if k not in ("covariance", "calibration", "provenance", "cameras", "backlash",
                          "hall")}
    extra["name"] = "calibrated finger"
    if "axes" in base.extra:       # the fitted tilts (params_at wrote them)
        extra["axes"] = base.extra["axes"]
    extra["covariance"] = _covariance_section(problem, unc.cov[:q, :q])
    # each section through its owner, so what is written is what every reader accepts
    if cameras:
        extra["cameras"] = Cameras.from_dict(cameras).to_dict()
    if summary.get("backlash"):
        extra["backlash"] = Backlash.from_dict(summary["backlash"]).to_dict()
    elif problem.known_backlash is not None and "backlash" in problem.nominal.extra:
        extra["backlash"] = problem.nominal.extra["backlash"]      # held, as it was
    if summary.get("hall"):
        extra["hall"] = HallError.from_dict(summary["hall"]).to_dict()
    elif problem.known_hall is not None and "hall" in problem.nominal.extra:
        extra["hall"] = problem.nominal.extra["hall"]
    extra["calibration"] = {
        "free": summary["free"],
        "fixed_at_nominal": summary["identifiability"]["fixed_at_nominal"],
        "train": summary["train"], "crossval": summary["crossval"],
        "validation": summary["validation"], "noise_ratio": unc.noise_ratio,
        "data_box": summary["coverage"]["data_box"], "noise": summary["noise"]["datasets"],
    }
    extra["provenance"] = {
        "made_by": "spfinger calibrate", "version": _version(),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "datasets": summary["datasets"],
        "nominal_sha256": hashlib.sha256(dumps_params(problem.nominal).encode()).hexdigest(),
    }
    return base.replace(registration=registration or problem.nominal.registration,
                        extra=extra)
