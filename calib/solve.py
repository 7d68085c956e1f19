"""Stage "identify": the nonlinear least-squares fit.

scipy ``least_squares`` (trust-region reflective) with the exact Jacobian of
:class:`~spfinger.calib.problem.CalibrationProblem` (forward-mode tangents through the loops — no
finite differences), an optional robust loss with an outlier report, MAP priors, and bounds
of a few tolerances around nominal on every free parameter. After the fit, the calibrated
finger must close every loop at every dataset pose and over its whole motor box.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from spfinger.calib.errors import CalibrationError
from spfinger.calib.problem import CalibrationProblem

__all__ = ["Fit", "check_closable", "identify"]

#: Bounds on each free parameter, in tolerances around nominal.
BOUND_SIGMAS = 10.0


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
             progress: Callable[[str], None] | None = None) -> Fit:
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
    z0 = z0.copy()
    z0[:q] = np.clip(z0[:q], 0.999 * lo[:q], 0.999 * hi[:q])
    cache: dict[str, object] = {}
    t0 = time.perf_counter()
    calls = [0]

    def both(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = z.tobytes()
        if cache.get("key") != key:
            r, J = problem.evaluate(z, jacobian=(jacobian == "exact"))
            cache.update(key=key, r=r, J=J)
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
    res = least_squares(
        lambda z: both(z)[0], z0,
        jac=(lambda z: both(z)[1]) if jacobian == "exact" else "2-point",
        method="trf", loss=loss, f_scale=f_scale, bounds=(lo, hi), x_scale=x_scale,
        max_nfev=max_nfev, xtol=1e-10, ftol=1e-10, gtol=1e-10)
    r, _ = problem.evaluate(res.x, jacobian=False)
    r_start, _ = problem.evaluate(z0, jacobian=False)
    rd = r[: problem.n_data]
    rms = float(math.sqrt(np.mean(rd**2)))
    if res.status <= 0 or not np.isfinite(rms):
        raise CalibrationError(f"the fit did not converge: {res.message}")
    if float(r @ r) > float(r_start @ r_start) * (1 + 1e-9):
        raise CalibrationError("the fit diverged: its cost rose from the start")
    if max_rms_sigma is not None and rms > max_rms_sigma:
        raise CalibrationError(f"the fit diverged: data residual RMS {rms:.1f} σ after "
                               f"{res.nfev} evaluations (wrong units, wrong nominal, or data "
                               "from another finger?)")
    warnings = check_closable(problem, res.x) + _at_bounds(problem, res.x, lo, hi)
    outliers = _outliers(problem, rd)
    return Fit(res.x, float(res.cost), rms, int(res.nfev), int(res.njev or 0),
               int(res.status), str(res.message), time.perf_counter() - t0, outliers,
               warnings)


def _meas_scale(block: object) -> np.ndarray:
    # typical sizes of the measurement-model unknowns: 0.01 rad of rotation, 1 mm (or px)
    n = block.model.n_params  # type: ignore[attr-defined]
    return np.full(n, 0.01) if n != 6 else np.array([0.01, 0.01, 0.01, 1.0, 1.0, 1.0])


def check_closable(problem: CalibrationProblem, z: np.ndarray, grid: int = 9
                   ) -> tuple[str, ...]:
    """The finger at z must close every loop at every measured pose (else CalibrationError:
    the data came from there). Over a grid of the motor box, poses where it would not are
    returned as a warning: the limits reach further than this finger can (or the fit is
    uncertain there), and should be narrowed."""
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
