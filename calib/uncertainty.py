"""Uncertainty: parameter covariance, fingertip uncertainty, and the Cramér–Rao floor.

- Covariance of the estimate: ``(JᵀJ)⁻¹`` of the whitened problem (priors included when the
  fit used them), scaled by the dof-corrected noise estimate ``s² = Σr²/(m − p)`` unless
  the datasets' σ is trusted (``use_given_sigma``); ``s`` is reported either way — near 1
  means σ and the model are right.
- Fingertip uncertainty at any motor triple: ``σ_X = √tr(J Σ Jᵀ)`` as a device sees it.
- The Cramér–Rao floor of held-out prediction: the posterior covariance of *every*
  parameter of the model (with their tolerance priors, and the measurement models) is the
  smallest covariance any estimator can reach with this data and that prior knowledge
  (Bayesian CRB); propagated to held-out poses it gives the RMS prediction error an
  efficient estimator would reach, and with the measurement noise added the held-out
  residual RMS it would show. The fit's own figures are printed next to it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from spfinger.calib.problem import Block, CalibrationProblem
from spfinger.kinematics.params import N_PARAMS

__all__ = ["Uncertainty", "crb_floor", "estimate_uncertainty", "fold_floors", "tip_sigma",
           "workspace_maps"]


@dataclass(frozen=True)
class Uncertainty:
    """Covariance of the estimate.

    Attributes
    ----------
    names : names of z's entries; cov : (n_z, n_z); std : (n_z,).
    noise_ratio : s/σ, the dof-corrected residual scale relative to the datasets' σ.
    dof : m − p.
    correlations : pairs with |ρ| > 0.9, ``{"a", "b", "rho"}``.
    """

    names: list[str]
    cov: np.ndarray
    std: np.ndarray
    noise_ratio: float
    dof: int
    correlations: list[dict]


def estimate_uncertainty(problem: CalibrationProblem, z: np.ndarray,
                         use_given_sigma: bool = True, corr_limit: float = 0.9
                         ) -> Uncertainty:
    r, J = problem.evaluate(z, jacobian=True)
    assert J is not None
    nd = problem.n_data
    rd = r[:nd]
    dof = max(nd - problem.n_z, 1)
    s2 = float(rd @ rd) / dof
    scale = 1.0 if use_given_sigma else s2
    # data information scaled by the noise estimate; prior rows stay as they are
    Jd, Jp = J[:nd], J[nd:]
    info = Jd.T @ Jd / scale + Jp.T @ Jp
    cov = np.linalg.pinv(info, rcond=1e-12)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    names = problem.names
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = cov / np.outer(std, std)
    pairs = []
    q = problem.free_idx.size
    for i in range(q):
        for j in range(i + 1, q):
            if abs(corr[i, j]) > corr_limit:
                pairs.append({"a": names[i], "b": names[j], "rho": float(corr[i, j])})
    pairs.sort(key=lambda d: -abs(d["rho"]))
    return Uncertainty(names, cov, std, math.sqrt(s2), dof, pairs)


def _held_out_jacobian(problem: CalibrationProblem, z: np.ndarray, block: Block,
                       motors: np.ndarray, side: np.ndarray | None) -> np.ndarray:
    """∂(the device's prediction)/∂z (n, dim, n_z) at held-out readings ``motors``,
    through the joint side as the fit's own predictions go (the readings less the Hall
    error and half the backlash on ``side``; default: the side the block's data were all
    approached from, when they share one). With one approach side the offsets and the
    backlash are each known only to their priors and their combination to the data: a
    prediction that left the backlash out would count the prior's width as uncertainty."""
    motors = np.asarray(motors, dtype=float)
    if side is None:
        own = block.dataset.extra.get("approach")
        if own is not None and len(own) and np.all(own == own[0]) and own[0] != 0:
            side = np.full(len(motors), float(own[0]))
    dim = block.dataset.points.shape[1]
    held = dataclasses.replace(block.dataset, motors=motors,
                               points=np.zeros((len(motors), dim)), sigma=None,
                               extra={} if side is None else {"approach": side},
                               rows=np.arange(1, len(motors) + 1))
    M, _ = problem.joint_side(z, held)
    # parameters outside the model's candidates are held fixed: no share in the variance,
    # and no tangents to pay for
    seeded = np.flatnonzero(problem.candidates[problem.free_idx])
    tip, d_tip_d_params, d_tip_d_motors = problem.finger_at(z).forward(
        M, param_cols=problem.free_idx[seeded], motor_jacobian=True)
    x = z[block.cols]
    dX, dx = block.model.jacobians(tip, x)
    Jh = np.zeros((len(motors), block.model.dim, problem.n_z))
    if seeded.size:
        Jh[:, :, seeded] = np.matmul(dX, d_tip_d_params)
    Jh[:, :, block.cols] = dx
    dm = np.matmul(dX, d_tip_d_motors)      # device units per motor unit
    if problem.backlash and side is not None:
        # M_joint = M − side·b/2: ∂/∂b_j = −side/2 · ∂/∂m_j
        Jh[:, :, problem.b_cols] = -0.5 * np.asarray(side, float)[:, None, None] * dm
    if problem.hall:
        # m1_joint = m1 − (a sin w + c cos w), w = 2π m1 / P
        w = 2.0 * np.pi * motors[:, 0] / float(problem.hall_period)
        basis = np.stack([np.sin(w), np.cos(w)], axis=1)
        Jh[:, :, problem.h_cols] = -dm[:, :, 0:1] * basis[:, None, :]
    return Jh


def tip_sigma(problem: CalibrationProblem, z: np.ndarray, cov: np.ndarray, block: Block,
              motors: np.ndarray, side: np.ndarray | None = None) -> np.ndarray:
    """σ (n,) mm of the fingertip predicted at ``motors`` as ``block``'s device sees it.

    In the device's frame, with the measurement model's covariance included: in the base
    frame alone the figure would be inflated by directions the registration absorbs (a
    base rotation about y trades against o1), which no measurement can see. ``side``: the
    approach sides of those poses (see :func:`_held_out_jacobian`).
    """
    Jh = _held_out_jacobian(problem, z, block, motors, side)
    return _sigma_from(Jh, cov, block, z)


def _quadratic(Jh: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``Σ_ij Jh[n, a, i] cov[i, j] Jh[n, a, j]`` summed over the axes a, (n,): a matrix
    product and a sum (einsum with three operands took 15× as long on the workspace map)."""
    return np.sum((Jh @ cov) * Jh, axis=(1, 2))


def _sigma_from(Jh: np.ndarray, cov: np.ndarray, block: Block, z: np.ndarray) -> np.ndarray:
    var = _quadratic(Jh, cov)
    return np.sqrt(np.clip(var, 0.0, None)) * block.model.mm_per_unit(z[block.cols])


def _full_jacobian(problem: CalibrationProblem, z: np.ndarray
                   ) -> tuple[CalibrationProblem, np.ndarray, np.ndarray]:
    """The problem with every parameter free, ``z`` in its layout, and its whitened
    Jacobian there (every parameter's column, no parameter prior rows)."""
    full = problem.with_free(np.ones(N_PARAMS, bool))
    zf = np.zeros(full.n_z)
    zf[:N_PARAMS] = problem.params_at(z).to_vector() - problem.p0
    zf[N_PARAMS:] = z[problem.free_idx.size:]
    _, J = full.evaluate(zf, jacobian=True, all_params=True)
    assert J is not None
    return full, zf, J


def _covariance_of(full: CalibrationProblem, J: np.ndarray) -> np.ndarray:
    """The Cramér–Rao bound of the rows J (the tolerance prior added)."""
    info = J.T @ J
    info[:N_PARAMS, :N_PARAMS] += full.priors.information()
    return np.linalg.pinv(info, rcond=1e-14)


def _full_covariance(problem: CalibrationProblem, z: np.ndarray
                     ) -> tuple[CalibrationProblem, np.ndarray, np.ndarray]:
    """The problem with every parameter free, ``z`` in its layout, and the covariance an
    efficient estimator would reach there (the Cramér–Rao bound, priors included)."""
    full, zf, J = _full_jacobian(problem, z)
    return full, zf, _covariance_of(full, J)


def fold_floors(problem: CalibrationProblem, z: np.ndarray,
                held_out: list[list[np.ndarray]]) -> list[list[tuple[int, float, float]]]:
    """:func:`crb_floor` of cross-validation folds, from one Jacobian at z.

    ``held_out``: per fold, per block, the mask (n,) of the points held out. Each fold's
    floor is that of a fit on the other points: the information of their rows alone, at
    the fit on all of them (a fold's fit lies a fraction of its σ away; the floors move by
    less than their own rounding in the figures printed).

    Returns
    -------
    Per fold, per block with held-out points: (block index, prediction_rms, heldout_rms) mm.
    """
    full, zf, J = _full_jacobian(problem, z)
    Jh = [_held_out_jacobian(full, zf, fb, b.dataset.motors, b.dataset.extra.get("approach"))
          for b, fb in zip(problem.blocks, full.blocks, strict=True)]
    out = []
    for masks in held_out:
        cov = _covariance_of(full, J[problem.rows_without(masks, J.shape[0])])
        out.append([(i, *_floor_from(Jh[i][m], cov, full.blocks[i], b, zf))
                    for i, (b, m) in enumerate(zip(problem.blocks, masks, strict=True))
                    if m.any()])
    return out


def _floor_from(Jh: np.ndarray, cov: np.ndarray, fb: Block, block: Block,
                zf: np.ndarray) -> tuple[float, float]:
    var = _quadratic(Jh, cov)
    mm = fb.model.mm_per_unit(zf[fb.cols])
    pred = math.sqrt(float(np.mean(var))) * mm
    noise2 = float(np.sum(np.median(block.sigma, axis=0) ** 2)) * mm**2  # over the axes
    return pred, math.sqrt(pred**2 + noise2)


def workspace_maps(problem: CalibrationProblem, z: np.ndarray, cov: np.ndarray,
                   motors: np.ndarray) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """:func:`tip_sigma` of the first block's device and :func:`crb_floor` of every block
    at the same ``motors``, from one held-out Jacobian per block (the fitted finger's
    Jacobian is the columns of the all-free one: the same model, the same values).

    Returns
    -------
    sigma : (n,) mm. floors : per block (prediction_rms, heldout_rms) mm.
    """
    full, zf, cov_f = _full_covariance(problem, z)
    q = problem.free_idx.size
    cols = np.concatenate([problem.free_idx, N_PARAMS + np.arange(problem.n_z - q)])
    sigma = np.zeros(len(motors))
    floors = []
    for i, (block, fb) in enumerate(zip(problem.blocks, full.blocks, strict=True)):
        Jh = _held_out_jacobian(full, zf, fb, motors, None)
        floors.append(_floor_from(Jh, cov_f, fb, block, zf))
        if i == 0:
            sigma = _sigma_from(Jh[:, :, cols], cov, block, z)
    return sigma, floors


def crb_floor(problem: CalibrationProblem, z: np.ndarray, block: Block,
              motors: np.ndarray, side: np.ndarray | None = None) -> tuple[float, float]:
    """Cramér–Rao floor at held-out ``motors`` measured by ``block``'s device.

    ``side``: the held-out poses' approach sides (+1 below, −1 above; see
    :func:`_held_out_jacobian` for the default and why it matters).

    Returns
    -------
    prediction_rms : mm, the RMS over the poses of the predicted point's error an efficient
        estimator would reach (its 3-D or in-plane norm).
    heldout_rms : mm, the same plus the device noise: what a held-out residual RMS (norm)
        would be for such an estimator.
    """
    full, zf, cov = _full_covariance(problem, z)
    # held-out Jacobian of the device's prediction w.r.t. all unknowns
    fb = full.blocks[next(i for i, b in enumerate(problem.blocks) if b is block)]
    Jh = _held_out_jacobian(full, zf, fb, motors, side)
    return _floor_from(Jh, cov, fb, block, zf)
