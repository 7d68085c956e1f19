"""The least-squares problem: whitened residuals and their exact Jacobian.

Unknowns ``z = [δp_free, x_1, …, x_D]``: corrections to the free entries of the 41-entry
parameter vector (the identifiable set chosen by :mod:`calib.identifiability`) and the
parameters of each dataset's measurement model. Residuals: every measured coordinate,
``(predicted − measured)/σ``; then, with priors on, ``δp_free/σ_prior`` (MAP) and each
measurement model's own priors (the camera's prism ratio).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.datasets import Dataset
from calib.errors import CalibrationError
from calib.measurement import Camera, MeasurementModel, Rigid
from calib.priors import Priors
from kinematics import FingerModel, FingerParams, ParameterError
from kinematics.params import N_PARAMS, PARAM_NAMES

__all__ = ["Block", "CalibrationProblem", "measurement_model_for"]

#: Residual (in σ) given to a measurement whose loops cannot close at a trial step, so the
#: trust-region solver rejects the step instead of seeing NaN.
_OPEN_LOOP_PENALTY = 1e3


def measurement_model_for(ds: Dataset) -> MeasurementModel:
    """The measurement model a dataset's form implies."""
    if ds.kind == "3d":
        return Rigid()
    if ds.motors is None:
        raise CalibrationError(f"{ds.source}: a trajectory without encoder readings "
                               "(m1,m2,m3) cannot be used for calibration")
    return Camera(ds.meta["plane"], ds.meta["px_per_mm"], ds.meta["px_per_mm_sigma"])


@dataclass(eq=False)
class Block:
    """One dataset in the problem."""

    dataset: Dataset
    model: MeasurementModel
    sigma: np.ndarray           # (n,) per-point σ in the measurement's unit
    rows: slice                 # its residual rows
    cols: slice                 # its measurement-model columns of z


class CalibrationProblem:
    """Residuals and Jacobian of a calibration.

    Parameters
    ----------
    nominal : FingerParams
        Start and prior mean; its assembly mode is kept throughout.
    datasets : list of Dataset
    free : (41,) bool, optional
        Which parameters are estimated (default: all).
    priors : Priors, optional
        Tolerances (default :meth:`Priors.default`).
    use_prior : bool
        Add the MAP prior residuals on the free parameters.
    default_sigma : float
        σ of a dataset that carries none (mm or px).
    """

    def __init__(self, nominal: FingerParams, datasets: list[Dataset],
                 free: np.ndarray | None = None, priors: Priors | None = None,
                 use_prior: bool = True, default_sigma: float = 1.0) -> None:
        if not datasets:
            raise CalibrationError("no dataset to calibrate from")
        self.nominal = nominal
        self.nominal_model = FingerModel(nominal)
        self.branches = self.nominal_model.branches
        self.p0 = nominal.to_vector()
        self.free = np.ones(N_PARAMS, bool) if free is None else np.asarray(free, bool)
        self.free_idx = np.flatnonzero(self.free)
        self.priors = priors or Priors.default()
        self.use_prior = use_prior
        self.blocks: list[Block] = []
        row, col = 0, self.free_idx.size
        for ds in datasets:
            mm = measurement_model_for(ds)
            n = len(ds)
            sigma = ds.sigma if ds.sigma is not None else np.full(n, default_sigma)
            self.blocks.append(Block(ds, mm, np.asarray(sigma, float),
                                     slice(row, row + n * mm.dim),
                                     slice(col, col + mm.n_params)))
            row += n * mm.dim
            col += mm.n_params
        self.n_data = row
        self.n_z = col

    # -- layout ----------------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        """Names of the entries of z."""
        out = [PARAM_NAMES[i] for i in self.free_idx]
        for b in self.blocks:
            out += list(b.model.param_names)
        return out

    def with_free(self, free: np.ndarray) -> CalibrationProblem:
        """The same problem with another free set (measurement models are rebuilt)."""
        return CalibrationProblem(self.nominal, [b.dataset for b in self.blocks], free,
                                  self.priors, self.use_prior)

    def params_at(self, z: np.ndarray) -> FingerParams:
        p = self.p0.copy()
        p[self.free_idx] += z[: self.free_idx.size]
        return self.nominal.with_vector(p).replace(branches=self.branches)

    def model_at(self, z: np.ndarray) -> FingerModel:
        try:
            return FingerModel(self.params_at(z))
        except ParameterError as exc:
            raise CalibrationError(f"the fit left the loops unclosable: {exc}") from None

    def initial(self) -> np.ndarray:
        """z at the nominal finger with closed-form measurement-model starts."""
        z = np.zeros(self.n_z)
        for b in self.blocks:
            X = self.nominal_model.tip_from_motors(b.dataset.motors)
            z[b.cols] = b.model.initial(X, b.dataset.points)
        return z

    # -- evaluation ------------------------------------------------------------------------
    def evaluate(self, z: np.ndarray, jacobian: bool = True, all_params: bool = False
                 ) -> tuple[np.ndarray, np.ndarray | None]:
        """Whitened residual vector and (optionally) its Jacobian at z.

        With ``all_params`` the Jacobian has a column for each of the 41 parameters (not
        only the free ones) followed by the measurement-model columns, and no prior rows
        for them: what the identifiability analysis and the Cramér–Rao floor need.
        """
        try:
            model = FingerModel(self.params_at(z))
        except ParameterError:
            r = np.full(self.n_data, _OPEN_LOOP_PENALTY)
            return r, (np.zeros((r.size, self.n_z)) if jacobian else None)
        q = N_PARAMS if all_params else self.free_idx.size
        pcols = np.arange(N_PARAMS) if all_params else self.free_idx
        n_cols = q + (self.n_z - self.free_idx.size)
        r_parts, J_parts = [], []
        for b in self.blocks:
            ds, mm = b.dataset, b.model
            x = z[b.cols]
            ev = model.evaluate(ds.motors, param_jacobian=jacobian, on_fail="mask")
            bad = ev.failed_loop > 0
            X = np.where(bad[:, None], 0.0, ev.tip)
            w = 1.0 / b.sigma[:, None]
            r = (mm.predict(X, x) - ds.points) * w
            r[bad] = _OPEN_LOOP_PENALTY
            r_parts.append(r.ravel())
            if jacobian:
                dX, dx = mm.jacobians(X, x)
                Jp = np.einsum("nij,njk->nik", dX, ev.d_tip_d_params[:, :, pcols])
                Jb = np.zeros((len(ds), mm.dim, n_cols))
                Jb[:, :, :q] = Jp * w[:, :, None]
                c0 = q + (b.cols.start - self.free_idx.size)
                Jb[:, :, c0 : c0 + mm.n_params] = dx * w[:, :, None]
                Jb[bad] = 0.0
                J_parts.append(Jb.reshape(-1, n_cols))
        # priors: on the free parameters (MAP), and each measurement model's own
        if self.use_prior and not all_params:
            s = self.priors.sigma[self.free_idx]
            r_parts.append(z[: q] / s)
            if jacobian:
                Jpr = np.zeros((q, n_cols))
                Jpr[np.arange(q), np.arange(q)] = 1.0 / s
                J_parts.append(Jpr)
        for b in self.blocks:
            rp, Jpm = b.model.prior(z[b.cols])
            if rp.size:
                r_parts.append(rp)
                if jacobian:
                    Jm = np.zeros((rp.size, n_cols))
                    c0 = q + (b.cols.start - self.free_idx.size)
                    Jm[:, c0 : c0 + b.model.n_params] = Jpm
                    J_parts.append(Jm)
        r = np.concatenate(r_parts)
        return r, (np.vstack(J_parts) if jacobian else None)

    def residuals_mm(self, z: np.ndarray, block: Block, motors: np.ndarray | None = None,
                     points: np.ndarray | None = None) -> np.ndarray:
        """Unweighted residual vectors (n, dim) in mm of a block at z (or of other
        motors/points measured by the same device)."""
        model = self.model_at(z)
        M = block.dataset.motors if motors is None else motors
        P = block.dataset.points if points is None else points
        x = z[block.cols]
        pred = block.model.predict(model.tip_from_motors(M), x)
        return (pred - P) * block.model.mm_per_unit(x)
