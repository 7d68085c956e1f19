"""Measurement models: how a base-frame fingertip becomes what a device reports.

Each model has a few parameters estimated jointly with the finger's, a closed-form initial
value from the nominal FK (Kabsch for the rigid device, Umeyama for the camera), and exact
Jacobians. A new device is a small subclass of :class:`MeasurementModel`.

Rotations are ``R = exp([ω]×)·R0``: R0 from the closed-form start, ω the estimated rotation
vector (small), differentiated exactly through the left Jacobian of SO(3).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from spfinger.kinematics.frames import plane_axes

__all__ = ["Camera", "KnownRigid", "MeasurementModel", "Rigid", "kabsch", "skew_rows", "so3_exp",
           "so3_log", "umeyama_2d"]


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of rotation vector ``w`` (Rodrigues)."""
    th = float(np.linalg.norm(w))
    K = _skew(w)
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / th**2 * K @ K


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of the rotation matrix ``R`` (angle below π)."""
    c = max(-1.0, min(1.0, 0.5 * (float(np.trace(R)) - 1.0)))
    th = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-8:
        return 0.5 * v
    return th / (2.0 * math.sin(th)) * v


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    K = _skew(w)
    if th < 1e-8:
        return np.eye(3) + 0.5 * K
    return (np.eye(3) + (1 - math.cos(th)) / th**2 * K
            + (th - math.sin(th)) / th**3 * K @ K)


def skew_rows(X: np.ndarray) -> np.ndarray:
    """[x]× of each row of X (n, 3) → (n, 3, 3)."""
    S = np.zeros((X.shape[0], 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -X[:, 2], X[:, 1]
    S[:, 1, 0], S[:, 1, 2] = X[:, 2], -X[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -X[:, 1], X[:, 0]
    return S


def _rot_jacobian(RX: np.ndarray, w: np.ndarray) -> np.ndarray:
    """∂(exp([ω])·R0·X)/∂ω for RX = exp([ω]) R0 X of shape (n, 3) → (n, 3, 3)."""
    return -skew_rows(RX) @ _left_jacobian(w)


def kabsch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid ``R, t`` minimising ``Σ |R a + t − b|²`` (points (n, 3), n ≥ 3)."""
    ca, cb = A.mean(0), B.mean(0)
    H = (A - ca).T @ (B - cb)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca


def umeyama_2d(A: np.ndarray, B: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Similarity ``B ≈ k·R(φ)·A + c`` in the plane: returns ``φ, k, c``."""
    ca, cb = A.mean(0), B.mean(0)
    a, b = A - ca, B - cb
    # complex-number form of the 2-D Procrustes problem
    za = a[:, 0] + 1j * a[:, 1]
    zb = b[:, 0] + 1j * b[:, 1]
    s = np.vdot(za, zb)            # Σ conj(za)·zb
    phi = float(np.angle(s))
    k = float(abs(s) / np.vdot(za, za).real)
    R = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    return phi, k, cb - k * R @ ca


class MeasurementModel(ABC):
    """A device observing the fingertip.

    Attributes
    ----------
    dim : values per measured point (3 for a 3-D device, 2 for a camera).
    param_names : names of this model's parameters (its part of the fit vector).
    unit : unit of the measured values ("mm" or "px").
    """

    dim: int
    param_names: tuple[str, ...]
    unit: str

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    @abstractmethod
    def initial(self, X: np.ndarray, meas: np.ndarray) -> np.ndarray:
        """Closed-form start from base-frame tips (n, 3) and measurements (n, dim); sets the
        model's reference and returns its parameter vector."""

    @abstractmethod
    def predict(self, X: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Measurements (n, dim) of base-frame tips (n, 3)."""

    @abstractmethod
    def jacobians(self, X: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``∂pred/∂X`` (n, dim, 3) and ``∂pred/∂x`` (n, dim, n_params)."""

    def prior(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Whitened prior residuals (k,) and their Jacobian (k, n_params); none by default."""
        return np.zeros(0), np.zeros((0, self.n_params))

    @property
    def has_prior(self) -> np.ndarray:
        """Which parameters a prior holds (those need not be observable from the data)."""
        return np.zeros(self.n_params, bool)

    def mm_per_unit(self, x: np.ndarray) -> float:
        """Scale turning a measurement-unit residual into mm."""
        return 1.0

    @abstractmethod
    def to_dict(self, x: np.ndarray) -> dict[str, Any]:
        """The estimated model for the parameter file."""


class Rigid(MeasurementModel):
    """A 3-D device in its own frame: ``p = R·X + t`` (mm)."""

    dim = 3
    param_names = ("reg_wx", "reg_wy", "reg_wz", "reg_tx", "reg_ty", "reg_tz")
    unit = "mm"

    def __init__(self) -> None:
        self.R0 = np.eye(3)

    def rotation(self, x: np.ndarray) -> np.ndarray:
        return so3_exp(x[:3]) @ self.R0

    def initial(self, X: np.ndarray, meas: np.ndarray) -> np.ndarray:
        self.R0, t = kabsch(X, meas)
        return np.concatenate([np.zeros(3), t])

    def predict(self, X: np.ndarray, x: np.ndarray) -> np.ndarray:
        return X @ self.rotation(x).T + x[3:]

    def jacobians(self, X: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R = self.rotation(x)
        n = X.shape[0]
        dX = np.broadcast_to(R, (n, 3, 3))
        dx = np.concatenate([_rot_jacobian(X @ R.T, x[:3]),
                             np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2)
        return dX, dx

    def to_dict(self, x: np.ndarray) -> dict[str, Any]:
        return {"R": self.rotation(x).tolist(), "t": [float(v) for v in x[3:]]}


class KnownRigid(Rigid):
    """A 3-D device whose frame is known, ``p = R·X + t`` with R, t given: a refit with
    the tracker where it was at the calibration (its registration held, nothing estimated:
    ten poses then go to the parameters refitted, not to six frame unknowns)."""

    param_names = ()

    def __init__(self, R: np.ndarray, t: np.ndarray) -> None:
        self.R0 = np.asarray(R, dtype=float).copy()
        self.t0 = np.asarray(t, dtype=float).copy()

    def rotation(self, x: np.ndarray) -> np.ndarray:
        return self.R0

    def initial(self, X: np.ndarray, meas: np.ndarray) -> np.ndarray:
        return np.zeros(0)

    def predict(self, X: np.ndarray, x: np.ndarray) -> np.ndarray:
        return X @ self.R0.T + self.t0

    def jacobians(self, X: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = X.shape[0]
        return np.broadcast_to(self.R0, (n, 3, 3)), np.zeros((n, 3, 0))

    def to_dict(self, x: np.ndarray) -> dict[str, Any]:
        return {"R": self.R0.tolist(), "t": [float(v) for v in self.t0]}


class Camera(MeasurementModel):
    """The paper's camera: orthographic, ``px = c + k·S·R·X``.

    S picks the plane's image axes (u along the first, v against the second, rows growing
    downwards); R is a small 3-D rotation (misalignment of the image plane, in-plane angle
    included); k is the pixel-to-mm ratio, with the prism measurement ``k̂ ± σ_k`` as its
    prior; c the image of the base origin. The two tilts of the image plane carry a prior
    of ``tilt_sigma`` (a camera set up parallel to the plane by eye): from points in the
    plane they are unobservable and stay at 0; where the data leave the plane (the
    abduction view sees the finger's depth vary) they are estimated.
    """

    tilt_sigma = math.radians(2.0)

    dim = 2
    param_names = ("cam_wx", "cam_wy", "cam_wz", "cam_k", "cam_cu", "cam_cv")
    unit = "px"

    def __init__(self, plane: str, k_hat: float, k_sigma: float) -> None:
        eu, ev = plane_axes(plane)
        self.plane = plane
        self.S = np.stack([eu, -ev])
        self.normal = np.cross(eu, ev)
        self._tilt_axes = [i for i in range(3) if abs(self.normal[i]) < 0.5]
        self.k_hat, self.k_sigma = float(k_hat), float(k_sigma)
        self.R0 = np.eye(3)
        self.param_names = tuple(f"{plane}_{n}" for n in Camera.param_names)

    def rotation(self, x: np.ndarray) -> np.ndarray:
        return so3_exp(x[:3]) @ self.R0

    def initial(self, X: np.ndarray, meas: np.ndarray) -> np.ndarray:
        best = None
        for sign in (1.0, -1.0):  # the image flip decides the sense of the in-plane angle
            phi, k, c = umeyama_2d(X @ self.S.T, meas)
            self.R0 = so3_exp(sign * phi * self.normal)
            x = np.array([0.0, 0.0, 0.0, k, c[0], c[1]])
            err = float(np.sum((self.predict(X, x) - meas) ** 2))
            if best is None or err < best[0]:
                best = (err, self.R0, x)
        assert best is not None
        self.R0 = best[1]
        return best[2]

    def predict(self, X: np.ndarray, x: np.ndarray) -> np.ndarray:
        return x[3] * (X @ self.rotation(x).T) @ self.S.T + x[4:6]

    def jacobians(self, X: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R = self.rotation(x)
        n = X.shape[0]
        RX = X @ R.T
        dX = np.broadcast_to(x[3] * self.S @ R, (n, 2, 3))
        dw = x[3] * np.einsum("ij,njk->nik", self.S, _rot_jacobian(RX, x[:3]))
        dk = (RX @ self.S.T)[:, :, None]
        dc = np.broadcast_to(np.eye(2), (n, 2, 2))
        return dX, np.concatenate([dw, dk, dc], axis=2)

    def prior(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        J = np.zeros((3, 6))
        J[0, 3] = 1.0 / self.k_sigma
        r = [(x[3] - self.k_hat) / self.k_sigma]
        for row, a in enumerate(self._tilt_axes, start=1):
            J[row, a] = 1.0 / self.tilt_sigma
            r.append(x[a] / self.tilt_sigma)
        return np.array(r), J

    @property
    def has_prior(self) -> np.ndarray:
        m = np.zeros(6, bool)
        m[3] = True
        m[self._tilt_axes] = True
        return m

    def mm_per_unit(self, x: np.ndarray) -> float:
        return 1.0 / float(x[3])

    def to_dict(self, x: np.ndarray) -> dict[str, Any]:
        return {"plane": self.plane, "px_per_mm": float(x[3]), "R": self.rotation(x).tolist(),
                "origin_px": [float(x[4]), float(x[5])],
                "model": "px = origin + k * S * R * X (orthographic)"}
