"""Stage "identify": the nonlinear least-squares fit.

scipy ``least_squares`` (trust-region reflective) with the exact Jacobian of
:class:`~spfinger.calib.problem.CalibrationProblem` (forward-mode tangents through the loops — no
finite differences), an optional robust loss with an outlier report, MAP priors, and bounds
of a few tolerances around nominal on every free parameter. After the fit, the calibrated
finger must close every loop at every dataset pose and over its whole motor box.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from spfinger.calib.errors import CalibrationError
from spfinger.calib.problem import CalibrationProblem
from spfinger.kinematics.params import TILT_INDEX
from spfinger.kinematics.sections import MAX_TILT

__all__ = ["Fit", "StagedFit", "check_closable", "identify", "identify_staged", "log_evidence"]

#: Bounds on each free parameter, in tolerances around nominal.
BOUND_SIGMAS = 10.0
#: a prior the estimate sits this many of its σ from is contradicted by the data
PRIOR_CONTRADICTED = 3.0
#: each widening multiplies the prior σ by this, at most MAX_WIDENINGS times
WIDEN_FACTOR = 4.0
MAX_WIDENINGS = 3
#: the zeros' search range of the first stage: a hand-zeroed jig can be a few degrees off
ZERO_SEARCH_SIGMA = {"o1": math.radians(3.0), "o2": 1.0, "o3": 2.0}


@dataclass(frozen=True)
class Fit:
    """Result of :func:`identify`.

    Attributes
    ----------
    z : estimated unknowns (free parameter corrections, then measurement models).
    cost : final ½·Σ r² (robust loss applied).
    data_rms_sigma : RMS of the whitened data residuals (≈ 1 when σ is right).
    nfev, njev : evaluations; status, message : from scipy; seconds : wall time.
    outliers : list of ``{"dataset", "row", "line", "residual_sigma"}`` beyond 3σ (per
        point; ``row`` counts the data rows, ``line`` is the file's line as an editor shows
        it, None for data not read from a file).
    warnings : lines for the user (e.g. motor-box corners where the fitted loops lock).
    """

    z: np.ndarray
    cost: float
    data_rms_sigma: float
    nfev: int
    njev: int
    status: int
    message: str
    seconds: float
    outliers: list[dict]
    warnings: tuple[str, ...] = ()


def identify(problem: CalibrationProblem, z0: np.ndarray | None = None, *,
             loss: str = "linear", f_scale: float = 3.0, max_nfev: int = 100,
             jacobian: str = "exact", max_rms_sigma: float | None = 10.0,
             progress: Callable[[str], None] | None = None, partial: bool = False,
             box_warning: bool = True, tol: float = 1e-10) -> Fit:
    """Fit the free parameters and the measurement models.

    Parameters
    ----------
    loss : {"linear", "soft_l1", "huber", "cauchy"}
        scipy's robust losses; ``f_scale`` is in σ units (residuals are whitened).
    jacobian : {"exact", "2-point"}
        "2-point" is the finite-difference baseline of the benchmark.
    max_rms_sigma : float or None
        A calibrated fit whose data residual RMS stays above this many σ has failed (the
        wrong units, the wrong nominal, or data from another finger); None disables the
        check (baselines such as registration-only are expected to fit badly).
    progress : callable, optional
        Receives a line now and then while the fit runs.
    partial : bool
        An intermediate stage of :func:`identify_staged`, continued from its result: return
        the fit where ``max_nfev`` stopped it (``status`` 0) and do not require every
        measured pose to close, instead of raising.
    box_warning : bool
        Look over a grid of the motor box for poses the fitted finger cannot close (a
        warning); off for fits nobody reads the warnings of (cross-validation folds).
    tol : float
        scipy's ``ftol``, ``xtol`` and ``gtol``. A fold of cross-validation, started at the
        fit on all the data, needs far less than the final fit: its held-out residuals
        change in the fifth decimal of a mm between 1e-6 and 1e-10.

    Raises
    ------
    CalibrationError
        If the solver fails, the cost rises from its start, the residual stays above
        ``max_rms_sigma``, or the result leaves a loop unclosable at a measured pose
        (motor-box points where it would lock come back in ``Fit.warnings``).
    """
    z0 = problem.initial() if z0 is None else np.asarray(z0, dtype=float)
    q = problem.free_idx.size
    s = problem.priors.sigma[problem.free_idx]
    lo = np.full(problem.n_z, -np.inf)
    hi = np.full(problem.n_z, np.inf)
    lo[:q], hi[:q] = -BOUND_SIGMAS * s, BOUND_SIGMAS * s
    # an axis tilt also stays where the parameter file can state it (±MAX_TILT)
    tilts = np.flatnonzero(problem.free_idx >= TILT_INDEX)
    if tilts.size:
        p0 = problem.p0[problem.free_idx[tilts]]
        lo[tilts] = np.maximum(lo[tilts], -MAX_TILT - p0)
        hi[tilts] = np.minimum(hi[tilts], MAX_TILT - p0)
    z0 = z0.copy()
    z0[:q] = np.clip(z0[:q], 0.999 * lo[:q], 0.999 * hi[:q])
    cache: dict[str, object] = {}
    # the residuals at the start and at the last few points the solver tried, by z
    residuals: dict[bytes, np.ndarray] = {}
    t0 = time.perf_counter()
    calls = [0]

    def both(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = z.tobytes()
        if cache.get("key") != key:
            r, J = problem.evaluate(z, jacobian=(jacobian == "exact"))
            cache.update(key=key, r=r, J=J)
            if len(residuals) > 4:      # drop the oldest but the start
                del residuals[next(k for k in residuals if k != start_key)]
            residuals[key] = r
            calls[0] += 1
            if progress and calls[0] % 5 == 1:
                rd = r[: problem.n_data]
                progress(f"  evaluation {calls[0]:3d}: data RMS "
                         f"{math.sqrt(np.mean(rd ** 2)):.3f} σ")
        return cache["r"], cache["J"]  # type: ignore[return-value]

    nb = problem.b_cols.stop - problem.b_cols.start
    # backlash cannot be negative
    lo[problem.b_cols] = 0.0
    z0[problem.b_cols] = np.maximum(z0[problem.b_cols], 1e-9)
    nh = problem.h_cols.stop - problem.h_cols.start
    x_scale = np.concatenate([s, np.full(nb, 0.01), np.full(nh, 0.001),
                              np.concatenate([_meas_scale(b) for b in problem.blocks])])
    start_key = z0.tobytes()
    res = least_squares(
        lambda z: both(z)[0], z0,
        jac=(lambda z: both(z)[1]) if jacobian == "exact" else "2-point",
        method="trf", loss=loss, f_scale=f_scale, bounds=(lo, hi), x_scale=x_scale,
        max_nfev=max_nfev, xtol=tol, ftol=tol, gtol=tol)
    try:
        problem.model_at(res.x)
    except CalibrationError:
        # the solver stopped on a geometry that cannot be assembled (a loop locks at the
        # offsets): no result; an intermediate stage goes on from where it started
        if not partial:
            raise
        res.x = z0
    def residual(z: np.ndarray) -> np.ndarray:
        # the solver evaluated its start and (nearly always) its end already
        seen = residuals.get(z.tobytes())
        return seen if seen is not None else problem.evaluate(z, jacobian=False)[0]

    r, r_start = residual(res.x), residual(z0)
    rd = r[: problem.n_data]
    rms = float(math.sqrt(np.mean(rd**2)))
    if res.status < 0 or not np.isfinite(rms) or (res.status == 0 and not partial):
        raise CalibrationError(f"the fit did not converge: {res.message}")
    if robust_cost(r, loss, f_scale) > robust_cost(r_start, loss, f_scale) * (1 + 1e-9):
        # the loss the fit minimised: under a robust loss the plain Σr² may rise
        raise CalibrationError("the fit diverged: its cost rose from the start")
    if max_rms_sigma is not None and rms > max_rms_sigma:
        raise CalibrationError(f"the fit diverged: data residual RMS {rms:.1f} σ after "
                               f"{res.nfev} evaluations (wrong units, wrong nominal, or data "
                               "from another finger?)")
    # an intermediate stage may stop where a measured pose does not close yet
    warnings = () if partial else check_closable(problem, res.x, box=box_warning)
    warnings += _at_bounds(problem, res.x, lo, hi)
    outliers = _outliers(problem, rd)
    return Fit(res.x, float(res.cost), rms, int(res.nfev), int(res.njev or 0),
               int(res.status), str(res.message), time.perf_counter() - t0, outliers,
               warnings)


@dataclass(frozen=True)
class StagedFit:
    """Result of :func:`identify_staged`: the fit, the problem it solved (its priors
    widened when the data contradicted them) and the largest factor a group's tolerances
    were widened by (1: as given; the problem's priors say which groups)."""

    problem: CalibrationProblem
    fit: Fit
    prior_scale: float = 1.0
    #: parameters whose estimate contradicted the given prior (> PRIOR_CONTRADICTED σ)
    contradicted: tuple[str, ...] = ()


def identify_staged(problem: CalibrationProblem, z0: np.ndarray | None = None, *,
                    loss: str = "linear", f_scale: float = 3.0,
                    max_rms_sigma: float | None = 10.0,
                    progress: Callable[[str], None] | None = None,
                    final: bool = True) -> StagedFit:
    """:func:`identify` made to hold from a nominal far from the finger.

    1. Unless a warm start ``z0`` is given: the zero offsets and the registration alone
       first, over a few degrees (a jig zeroed by hand, a device anywhere), from the closed
       form; the loops that close at nominal carry this stage.
    2. Every free parameter from there.
    3. When the result puts a parameter more than ``PRIOR_CONTRADICTED`` of its prior σ
       from nominal, the tolerances were the user's guess and the data say otherwise: the
       tolerances of the groups (:data:`~spfinger.calib.priors.PARAMETER_GROUPS`: rods,
       offsets, palm, joints, ...) holding such a parameter are widened ×``WIDEN_FACTOR``,
       one group at a time, most contradicted first, each kept while the Laplace evidence
       of the fit rises, at most ``MAX_WIDENINGS`` times a group. Per group, because a
       drawing with every rod off must free the rods without loosening the palm and joint
       coordinates that merely compensated them (widening all together stopped where
       their Occam factor outweighed the rods', leaving the rods pulled towards the
       drawing). A finger that matches its tolerances keeps them: the evidence falls.

    ``final=False`` makes the result an intermediate one (a round of the noise stage): a
    measured pose may be left unclosed, for the caller to judge.
    """
    from spfinger.kinematics.params import N_PARAMS, PARAM_NAMES

    if z0 is None:
        zeros = np.isin(np.arange(N_PARAMS),
                        [PARAM_NAMES.index(n) for n in ZERO_SEARCH_SIGMA])
        ps = problem.priors.sigma
        first = problem.with_datasets(
            [b.dataset for b in problem.blocks], free=zeros,
            priors=problem.priors.with_sigma({
                PARAM_NAMES.index(n): max(float(ps[PARAM_NAMES.index(n)]), v)
                for n, v in ZERO_SEARCH_SIGMA.items()}))
        za = identify(first, loss=loss, f_scale=f_scale, max_rms_sigma=None, partial=True).z
        dp = np.zeros(N_PARAMS)
        dp[first.free_idx] = za[: first.free_idx.size]
        z0 = problem.initial(dp)
    fit = _fit_past_locks(problem, z0, loss=loss, f_scale=f_scale, progress=progress)
    q = problem.free_idx.size
    s = problem.priors.sigma[problem.free_idx]
    excess = np.abs(fit.z[:q]) / s
    far = np.flatnonzero(excess > PRIOR_CONTRADICTED)
    best = StagedFit(problem, fit, 1.0,
                     tuple(PARAM_NAMES[problem.free_idx[j]] for j in far))
    if far.size and problem.use_prior:
        best = _widen_by_group(best, excess, loss=loss, f_scale=f_scale, progress=progress)
    # the last word: every measured pose closes, the motor box is checked, bounds reported
    best = dataclasses.replace(best, fit=identify(best.problem, best.fit.z, loss=loss,
                                                  f_scale=f_scale, max_rms_sigma=None,
                                                  partial=not final))
    rms = best.fit.data_rms_sigma
    if max_rms_sigma is not None and rms > max_rms_sigma:
        raise CalibrationError(f"the fit diverged: data residual RMS {rms:.1f} σ after "
                               f"{best.fit.nfev} evaluations (wrong units, wrong nominal, or "
                               "data from another finger?)")
    return best


def _widen_by_group(best: StagedFit, excess: np.ndarray, **options: Any) -> StagedFit:
    """Step 3 of :func:`identify_staged`: the contradicted groups' tolerances widened one
    group at a time while the evidence rises. ``excess``: each free parameter's distance
    from nominal in its prior σ."""
    from spfinger.calib.priors import PARAMETER_GROUPS
    from spfinger.kinematics.params import PARAM_NAMES

    problem = best.problem
    names = [PARAM_NAMES[i] for i in problem.free_idx]
    worst: dict[str, float] = {}
    for name, x in zip(names, excess, strict=True):
        group = next((g for g, members in PARAMETER_GROUPS.items() if name in members), name)
        if x > PRIOR_CONTRADICTED:
            worst[group] = max(worst.get(group, 0.0), float(x))
    order = sorted(worst, key=lambda g: -worst[g])
    factor = dict.fromkeys(order, 1.0)
    best_e = log_evidence(problem, best.fit.z)
    datasets = [b.dataset for b in problem.blocks]
    changed = True
    while changed:
        changed = False
        for group in order:
            if factor[group] >= WIDEN_FACTOR**MAX_WIDENINGS:
                continue
            members = PARAMETER_GROUPS.get(group, (group,))
            idx = [PARAM_NAMES.index(n) for n in members]
            wide = problem.with_datasets(
                datasets, priors=best.problem.priors.scaled_at(idx, WIDEN_FACTOR))
            try:
                fw = _fit_past_locks(wide, best.fit.z, **options)
            except CalibrationError:
                continue
            e = log_evidence(wide, fw.z)
            if e > best_e:
                factor[group] *= WIDEN_FACTOR
                best, best_e = dataclasses.replace(
                    best, problem=wide, fit=fw, prior_scale=max(factor.values())), e
                changed = True
    return best


#: a measured pose whose loop margin the fit drives past this is at a lock of the trial
#: geometry (it was measured on a finger where it closes): a wall for the solver
LOCK_MARGIN = 0.995


def _fit_past_locks(problem: CalibrationProblem, z0: np.ndarray, *, max_rounds: int = 4,
                    **options: Any) -> Fit:
    """:func:`identify` (as a partial stage), continued past the locks of intermediate
    geometries.

    From far away the path to the optimum can lead through geometries where a measured
    pose sits at a loop's dead centre: its Jacobian blows up there and the trust region
    crawls along that wall. Such poses are left out while the others carry the fit past
    it, then every pose is fitted again from there.
    """
    keep = [np.ones(len(b.dataset), bool) for b in problem.blocks]
    z = z0
    for _ in range(max_rounds):
        every = all(k.all() for k in keep)
        sub = problem if every else problem.with_datasets(
            [b.dataset.subset(k) for b, k in zip(problem.blocks, keep, strict=True)])
        fit = identify(sub, z, max_rms_sigma=None, partial=True, **options)
        z = fit.z
        locked = _near_lock(problem, z)
        if sum(int(lk.sum()) for lk in locked) > 0.25 * sum(lk.size for lk in locked):
            # not a wall some poses hit: a geometry far from every pose; dropping them
            # would leave nothing to fit
            return identify(problem, z, max_rms_sigma=None, partial=True, **options)
        if every and fit.status > 0 and not any(lk.any() for lk in locked):
            return fit
        keep = [~lk for lk in locked] if any(lk.any() for lk in locked) else \
            [np.ones_like(k) for k in keep]
    # what is left: the caller's final fit decides (a wider prior may get past it)
    return identify(problem, z, max_rms_sigma=None, partial=True, **options)


def _near_lock(problem: CalibrationProblem, z: np.ndarray) -> list[np.ndarray]:
    """Per block, the poses at (or past) a loop lock of the geometry at z."""
    try:
        model = problem.model_at(z)
    except CalibrationError:
        return [np.zeros(len(b.dataset), bool) for b in problem.blocks]
    out = []
    for b in problem.blocks:
        M, _ = problem.joint_side(z, b.dataset)
        ev = model.evaluate(M, on_fail="mask")
        with np.errstate(invalid="ignore"):
            out.append((ev.failed_loop > 0) | (np.nanmax(ev.margin, axis=1) > LOCK_MARGIN))
    return out


def log_evidence(problem: CalibrationProblem, z: np.ndarray, *, profile_noise: bool = False,
                 step: bool = False) -> float:
    """Laplace approximation of the log marginal likelihood of the data under the
    problem's priors, at its MAP estimate z (constants dropped): what decides between two
    prior widths, the fit against the prior's own cost.

    ``profile_noise``: each dataset's σ (per axis) scaled by the factor its residuals give
    (its maximum-likelihood value) and that scale's normalisation counted: what compares two
    *models* fairly, since a σ estimated with one model's misfit would hide what the other
    explains. ``step``: the evidence one Gauss–Newton step from z would reach (the
    residual linearised there), for a model not fitted yet.
    """
    r, J = problem.evaluate(z, jacobian=True)
    assert J is not None
    if step:
        r = r + J @ np.linalg.lstsq(J, -r, rcond=None)[0]
    penalty = 0.0
    if profile_noise:
        r, J = r.copy(), J.copy()
        for b in problem.blocks:
            # per axis, as the noise stage estimates σ (a misfit out of the flexion plane
            # lands in σ_x alone)
            for axis in range(b.model.dim):
                rows = slice(b.rows.start + axis, b.rows.stop, b.model.dim)
                n = r[rows].size
                scale = math.sqrt(max(float(r[rows] @ r[rows]) / n, 1e-24))
                r[rows] /= scale
                J[rows] /= scale
                penalty += n * math.log(scale)
    _, logdet = np.linalg.slogdet(J.T @ J)
    # the prior's normalisation: log det of its square-root information
    _, logw = np.linalg.slogdet(problem.priors.sqrt_information(problem.free_idx))
    return float(-0.5 * (r @ r) - 0.5 * logdet + logw - penalty)


def robust_cost(r: np.ndarray, loss: str = "linear", f_scale: float = 1.0) -> float:
    """½·Σ f²·ρ((r/f)²): the cost scipy's ``least_squares`` minimises with that loss."""
    zz = (np.asarray(r, float) / f_scale) ** 2
    if loss == "linear":
        rho = zz
    elif loss == "soft_l1":
        rho = 2.0 * (np.sqrt(1.0 + zz) - 1.0)
    elif loss == "huber":
        rho = np.where(zz <= 1.0, zz, 2.0 * np.sqrt(zz) - 1.0)
    elif loss == "cauchy":
        rho = np.log1p(zz)
    else:
        raise ValueError(f"unknown loss {loss!r}")
    return float(0.5 * f_scale**2 * np.sum(rho))


def _meas_scale(block: object) -> np.ndarray:
    # typical sizes of the measurement-model unknowns: 0.01 rad of rotation, 1 mm (or px)
    n = block.model.n_params  # type: ignore[attr-defined]
    return np.full(n, 0.01) if n != 6 else np.array([0.01, 0.01, 0.01, 1.0, 1.0, 1.0])


def check_closable(problem: CalibrationProblem, z: np.ndarray, grid: int = 9,
                   box: bool = True) -> tuple[str, ...]:
    """The finger at z must close every loop at every measured pose (else CalibrationError:
    the data came from there). With ``box``, poses of a grid over the motor box where it
    would not are returned as a warning: the limits reach further than this finger can (or
    the fit is uncertain there), and should be narrowed."""
    model = problem.model_at(z)
    for b in problem.blocks:
        M, _ = problem.joint_side(z, b.dataset)
        ev = model.evaluate(M, on_fail="mask")
        if ev.failed_loop.any():
            i = int(np.argmax(ev.failed_loop > 0))
            # the file's own line (a cross-validation fold is a subset of the rows)
            raise CalibrationError(
                f"the fit leaves loop {ev.failed_loop[i]} unclosable at {b.dataset.where(i)} of "
                f"{b.dataset.source} (motors {np.round(M[i], 4).tolist()})")
    if not box:
        return ()
    lim = problem.nominal.limits
    axes = [np.linspace(a, b, grid) for a, b in lim]
    box = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    ev = model.evaluate(box, on_fail="mask")
    bad = ev.failed_loop > 0
    if not bad.any():
        return ()
    i = int(np.argmax(bad))
    return (f"the calibrated loops lock at {int(bad.sum())} of {len(box)} motor-box grid "
            f"points (first: loop {ev.failed_loop[i]} at {np.round(box[i], 3).tolist()}): "
            "narrow the motor limits there",)


def _at_bounds(problem: CalibrationProblem, z: np.ndarray, lo: np.ndarray, hi: np.ndarray
               ) -> tuple[str, ...]:
    """Parameters the fit left on their bounds: there the data wanted more than the bounds
    (``BOUND_SIGMAS`` prior σ) allow, so the result is not the data's optimum."""
    from spfinger.kinematics.params import PARAM_NAMES, param_unit

    q = problem.free_idx.size
    span = hi[:q] - lo[:q]
    hit = np.flatnonzero((z[:q] <= lo[:q] + 1e-3 * span) | (z[:q] >= hi[:q] - 1e-3 * span))
    if not hit.size:
        return ()
    names = []
    for j in hit:
        name = PARAM_NAMES[problem.free_idx[j]]
        names.append(f"{name} ({z[j]:+.3g} {param_unit(name)})")
    return (f"{len(hit)} parameter(s) ended on their bounds (±{BOUND_SIGMAS:g} prior σ from "
            f"nominal): {', '.join(names)}; the nominal is far from this finger or the "
            "tolerances too tight (--priors): the result there is not what the data say",)


def _outliers(problem: CalibrationProblem, rd: np.ndarray, limit: float = 3.0) -> list[dict]:
    out = []
    for b in problem.blocks:
        r = rd[b.rows].reshape(-1, b.model.dim)
        per_point = np.sqrt(np.mean(r**2, axis=1))
        for i in np.flatnonzero(per_point > limit):
            lines = b.dataset.lines
            out.append({"dataset": b.dataset.source, "row": int(b.dataset.row_numbers()[i]),
                        "line": None if lines is None else int(lines[i]),
                        "residual_sigma": float(per_point[i])})
    return out
