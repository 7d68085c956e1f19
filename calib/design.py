"""Pose design: which poses to measure so that a calibration learns the most.

Criterion: Bayesian D-optimality — maximise ``log det(Σ Jᵢᵀ Jᵢ + P⁻¹)`` over the chosen
poses, where ``Jᵢ`` is the whitened identification Jacobian of pose i (all 41 parameters
and the device's registration) at the nominal finger and ``P`` the tolerance prior (the
registration gets a tiny ridge). It is the volume of the posterior's confidence ellipsoid,
so it rewards poses that shrink every uncertain direction, weighted by how uncertain the
drawing leaves it. Selection is greedy over random candidates inside the motor box (each
step adds the pose with the largest gain ``log det(I + Jc Σ Jcᵀ)``, Σ the current posterior
covariance, updated in closed form), followed by exchange passes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from calib.priors import Priors
from kinematics import FingerModel, FingerParams
from kinematics.params import N_PARAMS

__all__ = ["PoseDesign", "design_poses", "information_logdet"]


@dataclass(frozen=True)
class PoseDesign:
    motors: np.ndarray          # (n, 3)
    logdet: float               # criterion of the design
    logdet_random: float        # median criterion of random pose sets of the same size


def _pose_jacobians(model: FingerModel, motors: np.ndarray, sigma_mm: float) -> np.ndarray:
    """Whitened Jacobians (n, 3, 41 + 6) of a 3-D device at identity registration."""
    ev = model.evaluate(motors, param_jacobian=True)
    X = ev.tip
    n = len(motors)
    J = np.zeros((n, 3, N_PARAMS + 6))
    J[:, :, :N_PARAMS] = ev.d_tip_d_params
    # d(R X + t)/dω at R = I is -[X]×, d/dt = I
    J[:, 0, N_PARAMS + 1], J[:, 0, N_PARAMS + 2] = X[:, 2], -X[:, 1]
    J[:, 1, N_PARAMS + 0], J[:, 1, N_PARAMS + 2] = -X[:, 2], X[:, 0]
    J[:, 2, N_PARAMS + 0], J[:, 2, N_PARAMS + 1] = X[:, 1], -X[:, 0]
    J[:, :, N_PARAMS + 3:] = np.eye(3)
    return J / sigma_mm


def _prior_info(priors: Priors) -> np.ndarray:
    return np.diag(np.concatenate([1.0 / priors.sigma**2, np.full(6, 1e-6)]))


def information_logdet(J: np.ndarray, priors: Priors) -> float:
    """The criterion of a pose set given its whitened Jacobians (n, 3, 47)."""
    info = _prior_info(priors) + np.einsum("nij,nik->jk", J, J)
    return float(np.linalg.slogdet(info)[1])


def design_poses(params: FingerParams, n: int, *, sigma_mm: float = 0.1,
                 candidates: int = 3000, exchange_passes: int = 2, seed: int = 0,
                 priors: Priors | None = None) -> PoseDesign:
    """Choose ``n`` poses inside the motor box (see the module docstring)."""
    if n < 1:
        raise ValueError("n must be at least 1")
    priors = priors or Priors.default()
    model = FingerModel(params)
    rng = np.random.default_rng(seed)
    lim = params.limits
    span = lim[:, 1] - lim[:, 0]
    C = lim[:, 0] + 0.01 * span + rng.random((candidates, 3)) * 0.98 * span
    Jc = _pose_jacobians(model, C, sigma_mm)
    flat = Jc.reshape(-1, Jc.shape[2])
    prior = _prior_info(priors)

    def gains(info: np.ndarray) -> np.ndarray:
        # gain of each candidate: log det(I + J Σ Jᵀ), Σ = info⁻¹; through the Cholesky
        # factor of the information (stable where Σ spans 1e-4..1e6)
        L = np.linalg.cholesky(info)
        A = scipy.linalg.solve_triangular(L, flat.T, lower=True)     # L⁻¹ Jᵀ
        B = A.T.reshape(Jc.shape)                                     # (n, 3, k)
        S = np.einsum("nik,njk->nij", B, B) + np.eye(3)
        return np.linalg.slogdet(S)[1]

    chosen: list[int] = []
    info = prior.copy()
    for _ in range(n):
        g = gains(info)
        g[chosen] = -np.inf
        i = int(np.argmax(g))
        chosen.append(i)
        info = info + Jc[i].T @ Jc[i]
    for _ in range(exchange_passes):
        improved = False
        for slot in range(n):
            rest = chosen[:slot] + chosen[slot + 1:]
            info_rest = prior + np.einsum("nij,nik->jk", Jc[rest], Jc[rest])
            g = gains(info_rest)
            g[rest] = -np.inf
            best = int(np.argmax(g))
            if best != chosen[slot] and g[best] > g[chosen[slot]] + 1e-9:
                chosen[slot] = best
                improved = True
        if not improved:
            break
    logdet = information_logdet(Jc[chosen], priors)
    rand = [information_logdet(Jc[rng.choice(candidates, n, replace=False)], priors)
            for _ in range(20)]
    return PoseDesign(C[chosen], logdet, float(np.median(rand)))
