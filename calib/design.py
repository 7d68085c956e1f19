"""Pose design: which poses to measure so that a calibration learns the most.

The design maximises a :class:`Criterion` of the posterior information
``Σ Jᵢᵀ Jᵢ + P⁻¹`` of the chosen poses, where ``Jᵢ`` is the whitened identification Jacobian
of pose i (every parameter the calibration fits: 41 as drawn, 51 with tilted axes; and the
device's registration) at the nominal finger and ``P`` the tolerance prior (the
registration gets a tiny ridge). Two criteria ship:

- :class:`DOptimal` (Bayesian D-optimality): ``log det`` of the information, the volume of
  the posterior's confidence ellipsoid — it shrinks every uncertain direction, weighted by
  how uncertain the drawing leaves it;
- :class:`PathVariance` (I-optimality on a task): minus the summed posterior variance of
  the fingertip's *displacement from each path's start* in the path's plane, over points
  along the paths to be run — what the paper's start-aligned metrics see. Directions that do
  not move the tip along those paths (or move every point of a path alike, which the start
  alignment removes) are worth nothing to it.

A new criterion is a small subclass: its value, and the gain of adding each candidate pose.
Selection is greedy over random candidates inside the motor box (each step adds the pose
with the largest gain, the posterior updated in closed form), followed by exchange passes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from spfinger.calib.priors import Priors
from spfinger.calib.problem import default_candidates
from spfinger.kinematics import FingerModel, FingerParams
from spfinger.kinematics.params import N_PARAMS
from spfinger.kinematics.threads import single_threaded_blas

__all__ = ["Criterion", "DOptimal", "PathVariance", "PoseDesign", "TaskPath", "design_poses",
           "information_logdet"]

N_REG = 6  # registration of the 3-D device: rotation (3), translation (3)


@dataclass(frozen=True)
class PoseDesign:
    motors: np.ndarray          # (n, 3)
    value: float                # criterion of the design
    value_random: float         # median criterion of random pose sets of the same size
    criterion: str


@dataclass(frozen=True)
class TaskPath:
    """Points along a path to be run: motor readings (m, 3) at the points, the first one
    the start the track is aligned on, and the plane's two in-plane axes (2, 3)."""

    motors: np.ndarray
    axes: np.ndarray


def _tip_and_param_jacobian(model: FingerModel, motors: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Fingertips (n, 3) and ∂X/∂p (n, 3, 51) with zero columns for the parameters a
    calibration of this finger would not fit (the axis tilts of a finger as drawn: a
    design must not spend poses on them)."""
    cols = np.flatnonzero(default_candidates(model.params))
    ev = model.evaluate(np.asarray(motors, dtype=float), param_jacobian=cols)
    G = np.zeros((len(ev.tip), 3, N_PARAMS))
    G[:, :, cols] = ev.d_tip_d_params
    return ev.tip, G


def _pose_jacobians(model: FingerModel, motors: np.ndarray, sigma_mm: float) -> np.ndarray:
    """Whitened Jacobians (n, 3, 51 + 6) of a 3-D device at identity registration (see
    :func:`_tip_and_param_jacobian` for the parameters' columns)."""
    X, G = _tip_and_param_jacobian(model, motors)
    n = len(motors)
    J = np.zeros((n, 3, N_PARAMS + N_REG))
    J[:, :, :N_PARAMS] = G
    # d(R X + t)/dω at R = I is -[X]×, d/dt = I
    J[:, 0, N_PARAMS + 1], J[:, 0, N_PARAMS + 2] = X[:, 2], -X[:, 1]
    J[:, 1, N_PARAMS + 0], J[:, 1, N_PARAMS + 2] = -X[:, 2], X[:, 0]
    J[:, 2, N_PARAMS + 0], J[:, 2, N_PARAMS + 1] = X[:, 1], -X[:, 0]
    J[:, :, N_PARAMS + 3:] = np.eye(3)
    return J / sigma_mm


def _prior_info(priors: Priors) -> np.ndarray:
    info = np.diag(np.concatenate([np.zeros_like(priors.sigma), np.full(N_REG, 1e-6)]))
    k = priors.sigma.size
    info[:k, :k] = priors.information()   # a refit's prior is a calibration's covariance
    return info


def _information(prior: np.ndarray, J: np.ndarray) -> np.ndarray:
    """Posterior information of poses with whitened Jacobians J (n, 3, k)."""
    return prior + np.einsum("nij,nik->jk", J, J)


def information_logdet(J: np.ndarray, priors: Priors) -> float:
    """The D-criterion of a pose set given its whitened Jacobians (n, 3, 57)."""
    return DOptimal().value(_information(_prior_info(priors), J))


class Criterion:
    """What a pose design maximises, as a function of the posterior information."""

    name = "criterion"

    def value(self, info: np.ndarray) -> float:
        raise NotImplementedError

    def gains(self, info: np.ndarray, Jc: np.ndarray) -> np.ndarray:
        """Increase of :meth:`value` (n,) when each candidate (n, 3, k) is added alone."""
        raise NotImplementedError


class DOptimal(Criterion):
    """``log det`` of the posterior information."""

    name = "D-optimal"

    def value(self, info: np.ndarray) -> float:
        return float(np.linalg.slogdet(info)[1])

    def gains(self, info: np.ndarray, Jc: np.ndarray) -> np.ndarray:
        # log det(I + J Σ Jᵀ), Σ = info⁻¹, through the Cholesky factor of the information
        # (stable where Σ spans 1e-4..1e6)
        L = np.linalg.cholesky(info)
        A = scipy.linalg.solve_triangular(L, Jc.reshape(-1, Jc.shape[2]).T, lower=True)
        B = A.T.reshape(Jc.shape)                                     # (n, 3, k)
        S = np.einsum("nik,njk->nij", B, B) + np.eye(3)
        return np.linalg.slogdet(S)[1]


class PathVariance(Criterion):
    """Minus the summed posterior variance (mm²) of the in-plane tip displacement from each
    path's start, over the points of ``paths`` (see the module docstring)."""

    name = "path variance"

    def __init__(self, model: FingerModel, paths: Sequence[TaskPath]) -> None:
        if not paths:
            raise ValueError("PathVariance needs at least one path")
        k = N_PARAMS + N_REG
        self.M = np.zeros((k, k))
        self.points = 0
        for p in paths:
            G = _tip_and_param_jacobian(model, p.motors)[1]               # (m, 3, 51)
            D = np.einsum("ai,mip->map", np.asarray(p.axes, dtype=float), G - G[:1])
            Dk = np.zeros((D.shape[0], D.shape[1], k))
            Dk[:, :, :N_PARAMS] = D
            self.M += np.einsum("mai,maj->ij", Dk, Dk)
            self.points += D.shape[0]

    def value(self, info: np.ndarray) -> float:
        cov = scipy.linalg.cho_solve(scipy.linalg.cho_factor(info), np.eye(info.shape[0]))
        return -float(np.sum(self.M * cov))

    def gains(self, info: np.ndarray, Jc: np.ndarray) -> np.ndarray:
        # adding J: Σ' = Σ − Σ Jᵀ S⁻¹ J Σ with S = I + J Σ Jᵀ, so the variance falls by
        # tr(M Σ Jᵀ S⁻¹ J Σ) = tr(S⁻¹ (J Σ) M (J Σ)ᵀ)
        cov = scipy.linalg.cho_solve(scipy.linalg.cho_factor(info), np.eye(info.shape[0]))
        B = Jc @ cov                                                    # J Σ
        S = np.einsum("nik,njk->nij", B, Jc) + np.eye(3)
        T = np.einsum("nil,njl->nij", B @ self.M, B)
        return np.einsum("nii->n", np.linalg.solve(S, T))


@single_threaded_blas()
def design_poses(params: FingerParams, n: int, *, sigma_mm: float = 0.1,
                 candidates: int = 3000, exchange_passes: int = 2, seed: int = 0,
                 priors: Priors | None = None, criterion: Criterion | None = None
                 ) -> PoseDesign:
    """Choose ``n`` poses inside the motor box maximising ``criterion`` (default
    :class:`DOptimal`; see the module docstring)."""
    if n < 1:
        raise ValueError("n must be at least 1")
    priors = priors or Priors.default()
    crit = criterion or DOptimal()
    model = FingerModel(params)
    rng = np.random.default_rng(seed)
    lim = params.limits
    span = lim[:, 1] - lim[:, 0]
    C = lim[:, 0] + 0.01 * span + rng.random((candidates, 3)) * 0.98 * span
    Jc = _pose_jacobians(model, C, sigma_mm)
    prior = _prior_info(priors)

    chosen: list[int] = []
    info = prior.copy()
    for _ in range(n):
        g = crit.gains(info, Jc)
        g[chosen] = -np.inf
        i = int(np.argmax(g))
        chosen.append(i)
        info = info + Jc[i].T @ Jc[i]
    for _ in range(exchange_passes):
        improved = False
        for slot in range(n):
            rest = chosen[:slot] + chosen[slot + 1:]
            info_rest = _information(prior, Jc[rest])
            g = crit.gains(info_rest, Jc)
            g[rest] = -np.inf
            best = int(np.argmax(g))
            if best != chosen[slot] and g[best] > g[chosen[slot]] + 1e-9:
                chosen[slot] = best
                improved = True
        if not improved:
            break

    def value_of(idx: Sequence[int]) -> float:
        return crit.value(_information(prior, Jc[idx]))

    rand = [value_of(list(rng.choice(candidates, n, replace=False))) for _ in range(20)]
    return PoseDesign(C[chosen], value_of(chosen), float(np.median(rand)), crit.name)
