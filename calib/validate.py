"""Stage "validate": nominal vs registration-only vs calibrated, training and held-out.

- nominal: the nominal finger with the closed-form registration (Kabsch / Umeyama with the
  camera's scale);
- registration-only: the nominal finger with the measurement models fitted by least squares;
- calibrated: the full fit.

Held-out figures come from k-fold cross-validation (poses measured repeatedly stay in one
fold), and from external validation datasets measured by the same devices when given.
All errors are in mm: the norm of the residual (3-D, or in the camera plane).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from spfinger.calib.datasets import Dataset
from spfinger.calib.problem import CalibrationProblem
from spfinger.calib.solve import identify
from spfinger.calib.uncertainty import crb_floor, fold_floors

__all__ = ["Scores", "cross_validate", "fit_variants", "heldout_norms", "score", "summarise"]

VARIANTS = ("nominal", "registration_only", "calibrated")
#: solver tolerance of the fold fits (see :func:`spfinger.calib.solve.identify`)
FOLD_TOL = 1e-6


@dataclass(frozen=True)
class Scores:
    """Residual norms (mm) per variant, for each block of a problem."""

    norms: dict[str, list[np.ndarray]]

    def stats(self) -> dict[str, dict[str, float]]:
        return {v: summarise(np.concatenate(n)) for v, n in self.norms.items()}


def summarise(norms: np.ndarray) -> dict[str, float]:
    """RMS and max of residual norms; NaN norms (poses the model cannot close) are counted
    apart as ``unclosable``."""
    ok = np.isfinite(norms)
    out = {"rms": math.nan, "max": math.nan, "n": int(np.count_nonzero(ok))}
    if ok.any():
        out.update(rms=float(np.sqrt(np.mean(norms[ok] ** 2))), max=float(np.max(norms[ok])))
    if not ok.all():
        out["unclosable"] = int(np.count_nonzero(~ok))
    return out


Variant = tuple[CalibrationProblem, np.ndarray]


def fit_variants(problem: CalibrationProblem, z_cal: np.ndarray | None = None,
                 **fit_options: object) -> dict[str, Variant]:
    """Each variant as (problem, z) on ``problem``'s data. Nominal and registration-only
    live in a copy of the problem with no free parameter (their measurement models keep
    their own closed-form references); the calibrated fit is redone unless ``z_cal``
    (a z of ``problem``) is given."""
    none_free = problem.with_free(np.zeros_like(problem.free))
    z_nom = none_free.initial()
    # a baseline: a nominal far from the finger may not close every measured pose, which
    # the scores count apart (``unclosable``) instead of failing the calibration
    z_reg = identify(none_free, z_nom, max_rms_sigma=None, box_warning=False,
                     tol=FOLD_TOL, partial=True).z
    if z_cal is None:
        z_cal = identify(problem, **fit_options).z  # type: ignore[arg-type]
    return {"nominal": (none_free, z_nom), "registration_only": (none_free, z_reg),
            "calibrated": (problem, z_cal)}


def score(variants: dict[str, Variant],
          held_out: list[tuple[int, Dataset]] | None = None) -> Scores:
    """Residual norms (mm) of each variant, on its training data or on held-out datasets
    ``[(block index, dataset measured by that block's device), ...]``."""
    norms: dict[str, list[np.ndarray]] = {v: [] for v in variants}
    for v, (pb, z) in variants.items():
        items = held_out if held_out is not None else [
            (i, b.dataset) for i, b in enumerate(pb.blocks)]
        for i, ds in items:
            M, _ = pb.joint_side(z, ds)        # backlash by approach side, when estimated
            r = pb.residuals_mm(z, pb.blocks[i], M, ds.points)
            norms[v].append(np.linalg.norm(r, axis=1))
    return Scores(norms)


def _folds(ds: Dataset, k: int, rng: np.random.Generator) -> np.ndarray:
    """Fold index of each row; rows of one repeated pose share a fold."""
    groups = ds.extra.get("pose")
    if groups is None:
        groups = np.arange(len(ds))
    uniq = np.unique(groups)
    fold_of = dict(zip(uniq.tolist(), rng.permutation(len(uniq)) % k, strict=True))
    return np.array([fold_of[g] for g in groups.tolist()])


@dataclass
class _Fold:
    """One fold: the training problem, the start of its fit (None: from nominal), the
    held-out sets ``[(block index, dataset)]`` and, per block, the held-out mask."""

    sub: CalibrationProblem
    z0: np.ndarray | None
    held: list[tuple[int, Dataset]]
    masks: list[np.ndarray]


def _folds_of(problem: CalibrationProblem, k: int, seed: int,
              start: np.ndarray | None, progress: Callable[[str], None] | None
              ) -> Iterator[_Fold]:
    """The folds. They depend on ``seed`` and the datasets alone, so two models of the
    same data are held out on the same points. ``start``: the z each fold's own fit
    starts from (None: from nominal, and for one-step folds, which need none)."""
    rng = np.random.default_rng(seed)
    folds = [_folds(b.dataset, k, rng) for b in problem.blocks]
    for f in range(k):
        if progress:
            progress(f"  cross-validation fold {f + 1}/{k}")
        masks = [fo == f for fo in folds]
        train = [b.dataset.subset(~m) for b, m in zip(problem.blocks, masks, strict=True)]
        test = [b.dataset.subset(m) for b, m in zip(problem.blocks, masks, strict=True)]
        sub = problem.with_datasets(train)
        z0 = None if start is None else sub.initial(problem.corrections(start))
        yield _Fold(sub, z0, [(i, ds) for i, ds in enumerate(test) if len(ds)], masks)


class _OneStep:
    """Fold fits as one Gauss–Newton step from the fit on all the data, on the rows the
    fold keeps, from one Jacobian for every fold (approximate cross-validation): leaving
    a fifth of the points out moves the optimum by a fraction of its σ, where the model is
    linear to a few per cent of that; the held-out residuals are then evaluated exactly."""

    def __init__(self, problem: CalibrationProblem, z: np.ndarray) -> None:
        self.problem, self.z = problem, z
        r, J = problem.evaluate(z, jacobian=True)
        assert J is not None
        self.r, self.J = r, J

    def at(self, masks: list[np.ndarray]) -> np.ndarray:
        """z of the fit without the points ``masks`` holds out."""
        keep = self.problem.rows_without(masks, self.r.size)
        step = np.linalg.lstsq(self.J[keep], -self.r[keep], rcond=None)[0]
        return self.z + step


def _fold_fit(fold: _Fold, fit_options: dict[str, object]) -> np.ndarray:
    """The calibrated fit of a fold's training rows, from its start (else from nominal)."""
    if fold.z0 is None:
        return identify(fold.sub, **fit_options).z  # type: ignore[arg-type]
    return identify(fold.sub, fold.z0, box_warning=False, tol=FOLD_TOL,  # type: ignore[arg-type]
                    **fit_options).z


def one_step_applies(start: np.ndarray | None, fit_options: dict[str, object]) -> bool:
    """Whether the one-step fold fits stand for the fold fits: from a fit on all the data,
    with plain least squares (a robust loss reweights rows, which one linear step misses)."""
    return start is not None and fit_options.get("loss", "linear") == "linear"


def cross_validate(problem: CalibrationProblem, k: int = 5, seed: int = 0,
                   progress: Callable[[str], None] | None = None,
                   start: np.ndarray | None = None, with_norms: bool = False,
                   one_step: bool | None = None,
                   **fit_options: object) -> dict[str, object]:
    """k-fold cross-validation of all three variants, with the Cramér–Rao floor of the
    held-out predictions fold by fold.

    ``start``: a z of ``problem`` (the fit on all the data) each fold's fit starts from,
    instead of the nominal: the same optimum, a fraction of the evaluations.
    ``one_step``: fold fits (and floors) as one Gauss–Newton step from ``start`` with one
    Jacobian for all folds (:class:`_OneStep`); default: where
    :func:`one_step_applies`. ``with_norms``: also the calibrated fit's held-out norms
    point by point (``norms``, as :func:`heldout_norms` gives them).

    Returns
    -------
    dict with ``heldout`` (variant → rms/max/n, mm), ``floor_prediction_rms`` and
    ``floor_heldout_rms`` (mm), ``k``.
    """
    if one_step is None:
        one_step = one_step_applies(start, fit_options)
    norms: dict[str, list[np.ndarray]] = {v: [] for v in VARIANTS}
    var_pred, var_held, count = 0.0, 0.0, 0
    folds = list(_folds_of(problem, k, seed, None if one_step else start, progress))
    if one_step:
        assert start is not None
        cal = _OneStep(problem, start)
        none_free = problem.with_free(np.zeros_like(problem.free))
        reg = _OneStep(none_free, identify(none_free, none_free.initial(),
                                           max_rms_sigma=None, box_warning=False,
                                           tol=FOLD_TOL, partial=True).z)
        floors = fold_floors(problem, start, [fo.masks for fo in folds])
    for f, fo in enumerate(folds):
        if one_step:
            nominal = fo.sub.with_free(np.zeros_like(fo.sub.free))
            variants = {"nominal": (nominal, nominal.initial()),
                        "registration_only": (none_free, reg.at(fo.masks)),
                        "calibrated": (problem, cal.at(fo.masks))}
            fold_floor = floors[f]
        else:
            variants = fit_variants(fo.sub, _fold_fit(fo, fit_options), **fit_options)
            fold_floor = [(i, *crb_floor(fo.sub, variants["calibrated"][1], fo.sub.blocks[i],
                                         ds.motors, ds.extra.get("approach")))
                          for i, ds in fo.held]
        for v, n in score(variants, fo.held).norms.items():
            norms[v] += n
        sizes = {i: len(ds) for i, ds in fo.held}
        for i, fp, fh in fold_floor:
            var_pred += fp**2 * sizes[i]
            var_held += fh**2 * sizes[i]
            count += sizes[i]
    out: dict[str, object] = {
        "k": k, "heldout": {v: summarise(np.concatenate(n)) for v, n in norms.items()},
        "floor_prediction_rms": math.sqrt(var_pred / max(count, 1)),
        "floor_heldout_rms": math.sqrt(var_held / max(count, 1))}
    if with_norms:
        out["norms"] = np.concatenate(norms["calibrated"])
    return out


def heldout_norms(problem: CalibrationProblem, k: int = 5, seed: int = 0,
                  start: np.ndarray | None = None, **fit_options: object) -> np.ndarray:
    """The calibrated fit's held-out residual norms (mm), one per point, from the same
    folds :func:`cross_validate` uses (no baselines, no floors): what comparing two models
    of the same data point by point needs."""
    out: list[np.ndarray] = []
    step = _OneStep(problem, start) if one_step_applies(start, fit_options) else None
    for fo in _folds_of(problem, k, seed, None if step else start, None):
        variant = ((problem, step.at(fo.masks)) if step is not None
                   else (fo.sub, _fold_fit(fo, fit_options)))
        out += score({"calibrated": variant}, fo.held).norms["calibrated"]
    return np.concatenate(out)
