"""Stage "noise": each dataset's σ and its outliers, from the data where the data do not say.

A tracker CSV seldom states its noise, and a stated σ is often a datasheet figure. Both
matter: σ weighs the data against the tolerance priors (MAP), decides which parameters
count as determined, and scales the covariance and the Cramér–Rao floor. So σ is estimated
jointly with the fit by variance-component estimation (Förstner's iteration, the REML
estimate of a linear model's variance components): for dataset k and axis d,

    σ̂²_kd = σ²_kd · Σ r_i² / Σ (1 − h_ii)       (rows i of k on axis d),

where r are the residuals whitened by the current σ and h_ii the leverages of the whitened
problem, priors included, so the redundancy counts what the fit and the priors absorb.
Fit, re-estimate, refit, to a fixed point. An axis gets its own σ only where the axes differ
beyond chance (Bartlett's test); otherwise one σ per dataset.

A stated σ the residuals find too small is taken as a floor, not replaced: a tracker's
window σ (the spread of a marker's samples while the finger rests) is each point's own
noise, and the error between poses (the marker seen from another side, the tracker's
re-projection) is a variance component on top, σ_i² = σ_stated,i² + σ_pose², σ_pose
estimated in the same iteration. A stated σ found too large is scaled down.

Outliers are found in the same loop (Baarda-style data snooping): a point whose whitened
residual, corrected for its redundancy, exceeds the χ²(dim) quantile at ``alpha`` leaves the
fit; every point (left-out ones too) is tested again at each round, so a point that was
only pulled off by others comes back. The first round uses a robust scale (the median
absolute residual), since gross errors would inflate a plain estimate.

The stage returns the datasets as the fit should see them: inliers only, with σ filled in.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spfinger.calib.datasets import Dataset
from spfinger.calib.problem import CalibrationProblem

__all__ = ["NoiseModel", "estimate_noise", "leverages", "outlier_text", "variance_components"]

#: σ assumed for the first round when a dataset states none (mm or px): large enough that
#: the first fit leans on the priors, not on noise it does not know
START_SIGMA = 0.01
#: a stated σ is kept unless the residuals put s/σ outside this band with χ² significance
STATED_BAND = (0.8, 1.25)
#: below this redundancy (equations less what the fit absorbs) a dataset's points cannot
#: be told from its fit: no outlier test (a refit from ten poses)
MIN_TEST_REDUNDANCY = 10.0
#: at most this share of a dataset is left out
MAX_OUTLIER_SHARE = 0.3
#: outlier test level, per dataset: the chance that any good point of it is left out
#: (Bonferroni: each point is tested at OUTLIER_ALPHA / n). Gross errors sit tens of σ out;
#: a stricter per-point level would cut good points from the tails of unmodelled effects
OUTLIER_ALPHA = 0.01

#: ``fit(datasets, previous) -> (problem, z)``: the calibration fit on these rows;
#: ``previous`` is the last round's (problem, z), a warm start (None in the first round)
FitFunction = Callable[[list[Dataset], "tuple[CalibrationProblem, np.ndarray] | None"],
                       tuple[CalibrationProblem, np.ndarray]]


@dataclass(frozen=True)
class NoiseModel:
    """Result of :func:`estimate_noise`.

    Attributes
    ----------
    datasets : the datasets to fit: inliers only, σ filled in (per point, or (n, dim) per
        axis where the axes differ).
    fit : (problem, z) of the last round: the fit on ``datasets``.
    sigma : per dataset ``{"source", "sigma" [per axis], "per_axis", "from", "stated",
        "ratio", "redundancy", "sigma_pose"}``: the σ used (mm or px, the median), where it
        came from ("stated", "estimated", "stated, with a between-pose σ estimated on
        top", or "estimated: the stated σ was contradicted"), the stated σ (median, or
        None), the residuals' s/σ_stated, the redundancy the estimate rests on, and the
        between-pose σ (per axis or one; None unless the stated σ was a floor).
    outliers : rows left out, ``{"dataset", "row", "line", "residual_mm", "test"}`` (row
        counts the data rows from 1; ``test`` is the point's statistic over its threshold).
    rounds : fit rounds run; converged : whether σ and the inlier set reached a fixed point.
    warnings : lines for the user.
    """

    datasets: list[Dataset]
    fit: tuple[CalibrationProblem, np.ndarray]
    sigma: list[dict]
    outliers: list[dict]
    rounds: int
    converged: bool
    warnings: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {"datasets": self.sigma, "outliers": self.outliers, "rounds": self.rounds,
                "converged": self.converged}


def leverages(problem: CalibrationProblem, z: np.ndarray,
              every: CalibrationProblem | None = None) -> np.ndarray:
    """``h_i = J_i (JᵀJ)⁻¹ J_iᵀ`` of each data row, J the whitened Jacobian of ``problem``
    at z (prior rows included in the fit, so h counts what the priors hold as well).

    For the rows of ``problem`` (default) h is the leverage: a fitted residual has variance
    σ²(1 − h). For the rows of ``every`` — the same devices and free set with more rows —
    a row ``problem`` leaves out has h as its prediction variance factor: σ²(1 + h).
    """
    _, J = problem.evaluate(z, jacobian=True)
    assert J is not None
    # thin SVD: memory linear in the rows (a dense scan has tens of thousands);
    # (JᵀJ)⁻¹ = V S⁻² Vᵀ on its range
    _, s, Vt = np.linalg.svd(J, full_matrices=False)
    keep = s > s[0] * max(J.shape) * np.finfo(float).eps if s.size else s > 0
    target = problem if every is None else every
    Je = J if every is None else every.evaluate(z, jacobian=True)[1]
    assert Je is not None
    A = Je[: target.n_data] @ (Vt[keep].T / s[keep])
    return np.sum(A**2, axis=1)


def variance_components(problem: CalibrationProblem, z: np.ndarray,
                        h: np.ndarray | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per block: (Σ r², Σ (1 − h)) per axis (dim,) of the whitened residuals at z;
    ``h`` the rows' leverages when already computed (:func:`leverages`)."""
    r, _ = problem.evaluate(z, jacobian=False)
    red = 1.0 - (leverages(problem, z) if h is None else h)
    out = []
    for b in problem.blocks:
        rb = r[b.rows].reshape(-1, b.model.dim)
        hb = red[b.rows].reshape(-1, b.model.dim)
        out.append((np.sum(rb**2, axis=0), np.sum(hb, axis=0)))
    return out


def _chi2_sf(x: float, k: float) -> float:
    """χ²(k) survival function (scipy.special: scipy.stats costs a third of a second to
    import, more than the whole calibration of a small set)."""
    from scipy.special import gammaincc

    return float(gammaincc(0.5 * k, 0.5 * x))


def _chi2_ppf(q: float, k: float) -> float:
    """χ²(k) quantile function."""
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(0.5 * k, q))


def _bartlett_p(ssq: np.ndarray, dof: np.ndarray) -> float:
    """p-value of Bartlett's test that the axes share one variance."""
    k = ssq.size
    if k < 2 or np.any(dof < 2):
        return 1.0
    s2 = ssq / dof
    n = float(dof.sum())
    pooled = float(ssq.sum()) / n
    if pooled <= 0 or np.any(s2 <= 0):
        return 1.0
    stat = (n * math.log(pooled) - float(np.sum(dof * np.log(s2)))) / (
        1.0 + (float(np.sum(1.0 / dof)) - 1.0 / n) / (3.0 * (k - 1)))
    return _chi2_sf(stat, k - 1)


def _contradicts(ratio: float, redundancy: float) -> bool:
    """Whether s/σ = ratio over ``redundancy`` degrees of freedom says the stated σ is
    wrong: outside the band, and outside the χ² 99.9 % interval."""
    if STATED_BAND[0] <= ratio <= STATED_BAND[1] or redundancy < 1:
        return False
    lo, hi = (_chi2_ppf(q, redundancy) / redundancy for q in (5e-4, 1 - 5e-4))
    return not lo <= ratio**2 <= hi


def estimate_noise(datasets: list[Dataset], fit: FitFunction, *,
                   reject_outliers: bool = True, alpha: float = OUTLIER_ALPHA,
                   max_rounds: int = 12, tol: float = 0.01,
                   progress: Callable[[str], None] | None = None) -> NoiseModel:
    """Stage "noise": σ per dataset (and axis) and the outliers, jointly with the fit.

    Parameters
    ----------
    datasets : the calibration datasets; ``sigma`` None means "not stated".
    fit : ``fit(datasets, previous) -> (problem, z)``, the calibration fit on the given
        rows (the pipeline's choose + identify), warm-started from ``previous``.
    reject_outliers : leave out points the test rejects (default); False keeps every row.
    alpha : the test's level per dataset (chance of rejecting any good point of it).
    max_rounds, tol : stop when the σ change is below ``tol`` (relative) and the inlier set
        is unchanged, or after ``max_rounds`` rounds.
    """
    stated = [d.sigma is not None for d in datasets]
    estimating = [not s for s in stated]
    # σ of dataset k is base[k] · scale[k]: base the stated per-point σ (its relative
    # weights are kept) or ones, scale (dim,) the factor estimated per axis
    base: list[np.ndarray] = []
    scale: list[np.ndarray] = []
    for d in datasets:
        n, dim = d.points.shape
        b = np.ones(n) if d.sigma is None else np.asarray(d.sigma, float)
        base.append(np.broadcast_to(b.reshape(n, -1), (n, dim)).copy())
        scale.append(np.full(dim, 1.0 if stated[len(scale)] else START_SIGMA))
    # a stated σ the residuals find too small is a floor (a tracker's within-window noise):
    # σ² = σ_stated² + σ_pose², σ_pose (dim,) the between-pose error estimated on top
    floor = [False] * len(datasets)
    extra = [np.zeros(d.points.shape[1]) for d in datasets]
    inl = [np.ones(len(d), bool) for d in datasets]
    per_axis = [False] * len(datasets)
    ratio = [math.nan] * len(datasets)
    redundancy = [0.0] * len(datasets)
    warnings: list[str] = []
    converged = False
    rounds = 0
    problem = z = None
    def sigmas() -> list[np.ndarray]:
        return [np.sqrt((b * s[None, :]) ** 2 + e[None, :] ** 2)
                for b, s, e in zip(base, scale, extra, strict=True)]

    for rounds in range(1, max_rounds + 1):
        sig = sigmas()
        active = [dataclasses.replace(d, sigma=s).subset(m)
                  for d, s, m in zip(datasets, sig, inl, strict=True)]
        problem, z = fit(active, None if problem is None else (problem, z))
        every = problem.with_datasets([dataclasses.replace(d, sigma=s)
                                       for d, s in zip(datasets, sig, strict=True)])
        # one SVD for both: the fitted rows' leverages, the left-out ones' prediction factor
        h_all = leverages(problem, z, every)
        h_fit = np.concatenate([h_all[eb.rows].reshape(-1, eb.model.dim)[m].ravel()
                                for eb, m in zip(every.blocks, inl, strict=True)])
        comps = variance_components(problem, z, h_fit)
        change = 0.0
        new_inl = []
        for k, (b, (ssq, red)) in enumerate(zip(problem.blocks, comps, strict=True)):
            dim = b.model.dim
            old = scale[k]
            # a pose the trial finger cannot close is as unexplained as a gross error
            rk = np.nan_to_num(_whitened(problem, z, k, datasets[k]) / sig[k], nan=1e6)
            # a fitted point's residual has variance σ²(1 − h), a left-out one's, predicted
            # by the others' fit, σ²(1 + h): a good point left out by mistake comes back
            hk = h_all[every.blocks[k].rows].reshape(-1, dim)
            rho = np.where(inl[k][:, None], np.clip(1.0 - hk, 1e-3, None), 1.0 + hk)
            # the squared scale each axis (or all together) asks for, in absolute terms
            v_axis = scale[k] ** 2 * ssq / np.maximum(red, 1e-9)
            v_pool = float(np.sum(red * v_axis) / max(red.sum(), 1e-9))
            redundancy[k] = float(red.sum())
            if stated[k] and not estimating[k]:
                ratio[k] = math.sqrt(v_pool)
                if _contradicts(ratio[k], redundancy[k]):
                    estimating[k] = True
                    floor[k] = ratio[k] > 1.0
            if rounds == 1 and reject_outliers:
                # gross errors inflate Σr²: the first scale is the robust one, per axis
                t = np.abs(rk[inl[k]] / np.sqrt(rho[inl[k]]))
                v_test = scale[k] ** 2 * (1.4826 * np.median(t, axis=0)) ** 2
            else:
                v_test = v_axis if per_axis[k] else np.full(dim, v_pool)
            if estimating[k]:
                per_axis[k] = (dim > 1 and float(red.min()) >= 10
                               and _bartlett_p(v_axis * red, red) < 0.01)
                new = v_axis if per_axis[k] else np.full(dim, v_pool)
                if rounds == 1 and reject_outliers:
                    new = v_test
                if floor[k]:
                    # the variance the residuals ask for over the present one, per axis:
                    # the component on top takes the difference (the stated part stays)
                    f = new / scale[k] ** 2
                    cur = np.median(sig[k] ** 2, axis=0)
                    e_new = np.sqrt(np.maximum(extra[k] ** 2 + (f - 1.0) * cur, 0.0))
                    change = max(change, float(np.max(np.abs(e_new - extra[k]) / np.sqrt(cur))))
                    extra[k] = e_new
                else:
                    new = np.sqrt(new)
                    change = max(change, float(np.max(np.abs(new / scale[k] - 1.0))))
                    scale[k] = new
            if reject_outliers and redundancy[k] >= MIN_TEST_REDUNDANCY:
                # rk is whitened by this round's σ; v_test / old² is the noise in its units
                stat = np.sum(rk**2 / (rho * (v_test / old**2)[None, :]), axis=1)
                keep = stat <= _chi2_ppf(1.0 - alpha / len(rk), dim)
                cap = int(MAX_OUTLIER_SHARE * len(rk))
                if np.count_nonzero(~keep) > cap:
                    # more than that is not a few gross errors but a model that does not
                    # fit: leave out only the worst, and let the checks downstream judge
                    keep = np.ones_like(keep)
                    keep[np.argsort(stat)[len(rk) - cap:]] = False
                new_inl.append(keep)
            else:
                new_inl.append(inl[k])
        same = all(np.array_equal(a, b) for a, b in zip(inl, new_inl, strict=True))
        sig = sigmas()
        if progress:
            desc = ", ".join(_sigma_text(s, pa) for s, pa in zip(sig, per_axis, strict=True))
            progress(f"      noise round {rounds}: σ {desc}; "
                     f"{sum(int((~m).sum()) for m in new_inl)} outlier(s)")
        inl = new_inl
        if same and change < tol:
            converged = True
            break
    assert problem is not None and z is not None
    if not converged:
        warnings.append(f"the noise estimate did not settle in {max_rounds} rounds (σ or "
                        "the outlier set still changing): treat σ and the outlier list as "
                        "approximate")
    final = [dataclasses.replace(d, sigma=s if pa else s[:, 0]).subset(m)
             for d, s, m, pa in zip(datasets, sig, inl, per_axis, strict=True)]
    if not (same and change < 1e-9):
        problem, z = fit(final, (problem, z))
    report, outliers = [], []
    for k, d in enumerate(datasets):
        sk = np.median(sig[k], axis=0)
        pose = None
        if stated[k] and floor[k]:
            pose = extra[k] if per_axis[k] else extra[k][:1]
            source = "stated, with a between-pose σ estimated on top"
            warnings.append(
                f"{d.source}: the stated σ ({float(np.median(d.sigma)):.4g}) is smaller than "
                f"the residuals show (s/σ = {ratio[k]:.2f} over {redundancy[k]:.0f} degrees "
                "of freedom): taken as each point's own noise, with a between-pose error of "
                f"{_sigma_text(pose[None, :], per_axis[k])} estimated on top (σ² = "
                "σ_stated² + σ_pose²: the marker's view, the tracker's re-projection)")
        elif stated[k] and estimating[k]:
            source = "estimated: the stated σ was contradicted by the residuals"
            warnings.append(
                f"{d.source}: the stated σ ({float(np.median(d.sigma)):.4g}) is contradicted "
                f"by the residuals (s/σ = {ratio[k]:.2f} over {redundancy[k]:.0f} degrees of "
                f"freedom); the estimate {_sigma_text(sig[k], per_axis[k])} was used")
        else:
            source = d.meta.get("sigma_from", "stated") if stated[k] else "estimated"
        report.append({
            "source": d.source, "sigma": [float(v) for v in (sk if per_axis[k] else sk[:1])],
            "per_axis": per_axis[k], "from": source,
            "stated": None if d.sigma is None else float(np.median(d.sigma)),
            "ratio": None if not stated[k] else ratio[k], "redundancy": redundancy[k],
            "sigma_pose": None if pose is None else [float(v) for v in pose]})
        rk = _whitened(problem, z, k, d)
        mm = problem.blocks[k].model.mm_per_unit(z[problem.blocks[k].cols])
        for i in np.flatnonzero(~inl[k]):
            size = float(np.linalg.norm(rk[i]) * mm)
            outliers.append({"dataset": d.source, "row": int(d.row_numbers()[i]),
                             "line": None if d.lines is None else int(d.lines[i]),
                             # None: the fitted finger cannot close its loops there
                             "residual_mm": size if math.isfinite(size) else None})
    n_out = len(outliers)
    n_all = sum(len(d) for d in datasets)
    if n_out >= MAX_OUTLIER_SHARE * n_all - len(datasets):
        warnings.append(f"{n_out} of {n_all} points were left out as outliers (at most "
                        f"{100 * MAX_OUTLIER_SHARE:.0f} % are): the model or the pairing of "
                        "motors and points is likely wrong, not the points")
    return NoiseModel(final, (problem, z), report, outliers, rounds, converged,
                      tuple(warnings))


def outlier_text(o: dict, with_file: bool = True) -> str:
    """A left-out row of :attr:`NoiseModel.outliers` as a user reads it: its file (by
    name), its line (or data row), and its residual or that it does not close."""
    where = f"line {o['line']}" if o.get("line") is not None else f"row {o['row']}"
    size = "does not close" if o["residual_mm"] is None else f"{o['residual_mm']:.2f} mm"
    return (f"{Path(o['dataset']).name} " if with_file else "") + f"{where} ({size})"


def _whitened(problem: CalibrationProblem, z: np.ndarray, k: int, ds: Dataset
              ) -> np.ndarray:
    """Residuals (n, dim) in the measurement's unit of every row of ``ds`` (fitted or
    left out) as block k's device sees them at z."""
    b = problem.blocks[k]
    M, _ = problem.joint_side(z, ds)
    return problem.residuals_mm(z, b, M, ds.points) / b.model.mm_per_unit(z[b.cols])


def _sigma_text(s: np.ndarray, per_axis: bool) -> str:
    """σ (n, dim) as a user reads it: the median, per axis or one number."""
    med = np.median(s, axis=0)
    if per_axis:
        return "(" + ", ".join(f"{v:.4g}" for v in med) + ")"
    return f"{float(med[0]):.4g}"
