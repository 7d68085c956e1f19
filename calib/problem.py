"""The least-squares problem: whitened residuals and their exact Jacobian.

Unknowns ``z = [δp_free, x_1, …, x_D]``: corrections to the free entries of the 51-entry
parameter vector (the identifiable set chosen by :mod:`spfinger.calib.identifiability`) and the
parameters of each dataset's measurement model. Residuals: every measured coordinate,
``(predicted − measured)/σ``; then, with priors on, ``δp_free/σ_prior`` (MAP) and each
measurement model's own priors (the camera's prism ratio).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np

from spfinger.calib.datasets import Dataset
from spfinger.calib.errors import CalibrationError
from spfinger.calib.measurement import Camera, KnownRigid, MeasurementModel, Rigid
from spfinger.calib.priors import Priors
from spfinger.kinematics import FingerModel, FingerParams, ParameterError
from spfinger.kinematics.compiled import BatchFK, CompilerUnavailable, batch_fk
from spfinger.kinematics.model import EvalOnFail
from spfinger.kinematics.params import N_PARAMS, PARAM_NAMES, TILT_INDEX
from spfinger.kinematics.readings import hall_error

__all__ = ["BACKLASH_NAMES", "HALL_NAMES", "Block", "CalibrationProblem", "TrialFinger",
           "default_candidates", "measurement_model_for", "tilt_mask"]

#: Backlash unknowns and their prior: printed 1:1 miter gears about half a degree, lead
#: screws a few hundredths of a mm.
BACKLASH_NAMES = ("backlash_m1", "backlash_m2", "backlash_m3")
BACKLASH_PRIOR_MEAN = np.array([0.0, 0.0, 0.0])
BACKLASH_PRIOR_SIGMA = np.array([0.02, 0.05, 0.05])

#: The abduction motor's Hall interpolation error, one harmonic of known period P:
#: reading = x + a·sin(2πx/P) + c·cos(2πx/P); a few mrad at most through the gearhead.
HALL_NAMES = ("hall_sin_m1", "hall_cos_m1")
HALL_PRIOR_SIGMA = 0.003


_O_INDEX = PARAM_NAMES.index("o1")

#: Residual (in σ) given to a measurement whose loops cannot close at a trial step even at
#: the dead centre (a degenerate geometry), so the solver rejects the step, not sees NaN.
_OPEN_LOOP_PENALTY = 1e3


def measurement_model_for(ds: Dataset, known_frame: Any = None) -> MeasurementModel:
    """The measurement model a dataset's form implies (``known_frame``: a 3-D device's
    registration, held rather than estimated)."""
    if ds.kind == "3d":
        return Rigid() if known_frame is None else KnownRigid(known_frame.R, known_frame.t)
    if ds.motors is None:
        raise CalibrationError(f"{ds.source}: a trajectory without encoder readings "
                               "(m1,m2,m3) cannot be used for calibration")
    return Camera(ds.meta["plane"], ds.meta["px_per_mm"], ds.meta["px_per_mm_sigma"])


@dataclass(eq=False)
class Block:
    """One dataset in the problem."""

    dataset: Dataset
    model: MeasurementModel
    sigma: np.ndarray           # (n, dim) per-point, per-axis σ in the measurement's unit
    rows: slice                 # its residual rows
    cols: slice                 # its measurement-model columns of z


class CalibrationProblem:
    """Residuals and Jacobian of a calibration.

    Parameters
    ----------
    nominal : FingerParams
        Start and prior mean; its assembly mode is kept throughout.
    datasets : list of Dataset
    free : (51,) bool, optional
        Which parameters are estimated (default: the candidates).
    priors : Priors, optional
        Tolerances (default :meth:`Priors.default`).
    use_prior : bool
        Add the MAP prior residuals on the free parameters.
    default_sigma : float
        σ of a dataset that carries none (mm or px).
    backlash : bool or None
        Estimate each motor's backlash b (rad, mm, mm): a pose approached from below
        (``approach`` +1) has its joint at ``reading − b/2``, from above at ``reading + b/2``.
        Default: when any dataset has an ``approach`` column. With every pose approached from
        one side, b and the offsets trade off exactly; the prior then holds b.
    hall_period : float or None
        Estimate the abduction motor's Hall interpolation error, one harmonic of this period
        (rad at the output; see :func:`spfinger.kinematics.readings.hall_error`). None: not
        modelled.
    known_backlash : (3,) or None
        A backlash that is known (a refit of a calibration that identified it): applied to
        the readings by approach side like an estimated one, but not fitted (``backlash``
        is then False: nothing to estimate).
    known_hall : (period, (a, c)) or None
        A Hall error that is known, applied and not fitted (``hall_period`` must be None).
    known_frame : Registration or None
        The 3-D device's frame, held (:class:`KnownRigid`): a refit with the tracker where
        it was at the calibration.
    candidates : (51,) bool, optional
        The parameters of the model this problem fits; the rest are held at the nominal's
        values: their Jacobian columns are zero even where they are free (the
        identifiability analysis then never frees them, and they have no share in a
        covariance). Default (:func:`default_candidates`): every parameter but the axis
        tilts, unless the nominal already tilts an axis.
    """

    def __init__(self, nominal: FingerParams, datasets: list[Dataset],
                 free: np.ndarray | None = None, priors: Priors | None = None,
                 use_prior: bool = True, default_sigma: float = 1.0,
                 backlash: bool | None = None, hall_period: float | None = None,
                 candidates: np.ndarray | None = None,
                 known_backlash: np.ndarray | None = None,
                 known_hall: tuple[float, np.ndarray] | None = None,
                 known_frame: Any = None) -> None:
        if not datasets:
            raise CalibrationError("no dataset to calibrate from")
        self.nominal = nominal
        self.nominal_model = FingerModel(nominal)
        self.branches = self.nominal_model.branches
        #: the compiled batch FK of this assembly mode, None without one, False: not tried
        self._batch_fk: BatchFK | bool | None = False
        self.p0 = nominal.to_vector()
        self.candidates = (default_candidates(nominal) if candidates is None
                           else np.asarray(candidates, bool).copy())
        self.candidate_idx = np.flatnonzero(self.candidates)
        self.free = self.candidates.copy() if free is None else np.asarray(free, bool)
        self.free_idx = np.flatnonzero(self.free)
        self.priors = priors or Priors.default()
        self._prior_w = self.priors.sqrt_information(self.free_idx)
        self.use_prior = use_prior
        self.default_sigma = default_sigma
        self.blocks: list[Block] = []
        self.known_backlash = (None if known_backlash is None
                               else np.asarray(known_backlash, dtype=float).copy())
        self.known_hall = known_hall
        self.known_frame = known_frame
        if known_hall is not None and hall_period is not None:
            raise CalibrationError("a Hall error is either known or estimated, not both")
        if backlash is None:
            backlash = (self.known_backlash is None
                        and any("approach" in d.extra for d in datasets))
        elif backlash and self.known_backlash is not None:
            raise CalibrationError("a backlash is either known or estimated, not both")
        self.backlash = bool(backlash)
        self.b_cols = slice(self.free_idx.size, self.free_idx.size + 3 * self.backlash)
        if hall_period is not None and not hall_period > 0:
            raise CalibrationError(f"the Hall period must be positive (got {hall_period})")
        self.hall_period = hall_period
        self.hall = hall_period is not None
        self.h_cols = slice(self.b_cols.stop, self.b_cols.stop + 2 * self.hall)
        row, col = 0, self.h_cols.stop
        for ds in datasets:
            mm = measurement_model_for(ds, known_frame)
            n = len(ds)
            if n == 0:
                raise CalibrationError(f"{ds.source}: no rows left to fit")
            sigma = np.asarray(ds.sigma if ds.sigma is not None else np.full(n, default_sigma),
                               float)
            # a σ per point applies to every axis; a σ per point and axis as it is
            sigma = np.broadcast_to(sigma.reshape(n, -1), (n, mm.dim)).copy()
            self.blocks.append(Block(ds, mm, sigma,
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
        out += list(BACKLASH_NAMES[: 3 * self.backlash])
        out += list(HALL_NAMES[: 2 * self.hall])
        for b in self.blocks:
            out += list(b.model.param_names)
        return out

    def with_free(self, free: np.ndarray) -> CalibrationProblem:
        """The same problem with another free set (see :meth:`with_datasets`)."""
        return self.with_datasets([b.dataset for b in self.blocks], free=free)

    def with_datasets(self, datasets: list[Dataset], *, free: np.ndarray | None = None,
                      priors: Priors | None = None, candidates: np.ndarray | None = None
                      ) -> CalibrationProblem:
        """The same problem (nominal, priors, options) on other datasets measured by the
        same devices — a subset of the rows, or the rows with another σ. The measurement
        models are copies of this problem's, references included, so a z of this problem
        means the same finger and device frames in the new one."""
        out = CalibrationProblem(self.nominal, datasets, self.free if free is None else free,
                                 priors or self.priors, self.use_prior,
                                 default_sigma=self.default_sigma, backlash=self.backlash,
                                 hall_period=self.hall_period,
                                 candidates=self.candidates if candidates is None
                                 else candidates, known_backlash=self.known_backlash,
                                 known_hall=self.known_hall, known_frame=self.known_frame)
        if len(datasets) == len(self.blocks):
            for new, old in zip(out.blocks, self.blocks, strict=True):
                new.model = copy.deepcopy(old.model)
        return out

    def with_candidates(self, candidates: np.ndarray, free: np.ndarray | None = None
                        ) -> CalibrationProblem:
        """The same problem fitting another model (another candidate set), its free set
        ``free`` (default: the candidates)."""
        return self.with_datasets([b.dataset for b in self.blocks],
                                  free=candidates if free is None else free,
                                  candidates=candidates)

    def corrections(self, z: np.ndarray) -> np.ndarray:
        """The (51,) parameter corrections of z (zero where not free)."""
        dp = np.zeros(N_PARAMS)
        dp[self.free_idx] = z[: self.free_idx.size]
        return dp

    def z_in(self, other: CalibrationProblem, z: np.ndarray) -> np.ndarray:
        """z of this problem as a z of ``other``, the same problem with another free set
        (from :meth:`with_free`): corrections of parameters ``other`` does not free are
        dropped, the rest (backlash, Hall, devices) carried over."""
        out = np.empty(other.n_z)
        out[: other.free_idx.size] = self.corrections(z)[other.free_idx]
        out[other.free_idx.size:] = z[self.free_idx.size:]
        return out

    def params_at(self, z: np.ndarray) -> FingerParams:
        p = self.p0.copy()
        p[self.free_idx] += z[: self.free_idx.size]
        return self.nominal.with_vector(p).replace(branches=self.branches)

    def model_at(self, z: np.ndarray) -> FingerModel:
        try:
            return FingerModel(self.params_at(z))
        except ParameterError as exc:
            raise CalibrationError(f"the fit left the loops unclosable: {exc}") from None

    def finger_at(self, z: np.ndarray) -> TrialFinger:
        """The finger at z for forward passes (see :class:`TrialFinger`).

        Raises
        ------
        CalibrationError
            If its loops cannot close at the motor offsets.
        """
        return TrialFinger(self, z)

    def initial(self, corrections: np.ndarray | None = None) -> np.ndarray:
        """z at the nominal finger (or at nominal + ``corrections``, a (51,) vector: a warm
        start from another fit) with closed-form measurement-model starts from that
        finger's tips. Poses whose loops do not close there are left out of the closed
        form (a nominal far from the finger may not reach every measured pose)."""
        z = np.zeros(self.n_z)
        model = self.nominal_model
        if corrections is not None:
            dp = np.asarray(corrections, float)
            z[: self.free_idx.size] = dp[self.free_idx]
            try:
                model = FingerModel(self.nominal.with_vector(self.p0 + dp)
                                    .replace(branches=self.branches))
            except ParameterError:
                z[: self.free_idx.size] = 0.0
        z[self.b_cols] = BACKLASH_PRIOR_MEAN[: 3 * self.backlash]
        for b in self.blocks:
            ev = model.evaluate(b.dataset.motors, on_fail="mask")
            ok = ev.failed_loop == 0
            if np.count_nonzero(ok) < 3:
                raise CalibrationError(
                    f"{b.dataset.source}: the starting finger closes its loops at "
                    f"{np.count_nonzero(ok)} of {len(ok)} poses; is the parameter file this "
                    "finger's?")
            z[b.cols] = b.model.initial(ev.tip[ok], b.dataset.points[ok])
        return z

    # -- evaluation ------------------------------------------------------------------------
    def evaluate(self, z: np.ndarray, jacobian: bool = True, all_params: bool = False
                 ) -> tuple[np.ndarray, np.ndarray | None]:
        """Whitened residual vector and (optionally) its Jacobian at z.

        With ``all_params`` the Jacobian has a column for each of the 51 parameters (not
        only the free ones; zero for those outside the candidates) followed by the
        measurement-model columns, and no prior rows for them: what the identifiability
        analysis and the Cramér–Rao floor need.
        """
        q = N_PARAMS if all_params else self.free_idx.size
        pcols = np.arange(N_PARAMS) if all_params else self.free_idx
        # only the candidates' tangents are seeded; the others' columns stay zero
        seeded = self.candidates[pcols]
        pcols, jcols = pcols[seeded], np.flatnonzero(seeded)
        n_cols = q + (self.n_z - self.free_idx.size)
        try:
            finger: TrialFinger | None = self.finger_at(z)
        except CalibrationError:
            # a trial step where a loop cannot close even at the offsets: every data row
            # gets the penalty, and the prior rows below are still there, so the residual
            # keeps its length whatever the step (a robust loss needs that)
            finger = None
        r_parts, J_parts = [], []
        for b in self.blocks:
            ds, mm = b.dataset, b.model
            if finger is None:
                r_parts.append(np.full(len(ds) * mm.dim, _OPEN_LOOP_PENALTY))
                if jacobian:
                    J_parts.append(np.zeros((len(ds) * mm.dim, n_cols)))
                continue
            x = z[b.cols]
            M, side = self.joint_side(z, ds)
            # a pose a trial geometry cannot close sits at its loop's dead centre: the
            # residual stays continuous, so the solver can step past the lock (the
            # result must close every pose: check_closable)
            tip, d_tip_d_params, d_tip_d_motors = finger.forward(
                M, param_cols=pcols if jacobian else None,
                motor_jacobian=jacobian and (side is not None or self.hall), on_fail="clamp")
            bad = ~np.all(np.isfinite(tip), axis=1)   # degenerate: no dead centre
            X = np.where(bad[:, None], 0.0, tip)
            w = 1.0 / b.sigma
            r = (mm.predict(X, x) - ds.points) * w
            r[bad] = _OPEN_LOOP_PENALTY
            r_parts.append(r.ravel())
            if jacobian:
                dX, dx = mm.jacobians(X, x)
                # summed in matmul's order instead, one far-nominal fit of the accuracy
                # bench (seed 100) once fell into another basin (0.98× → 37×): the noise
                # stage now refits such rounds afresh; einsum's is the order the published
                # figures were measured with
                Jp = (np.zeros((len(ds), mm.dim, 0)) if d_tip_d_params is None
                      else np.einsum("nij,njk->nik", dX, d_tip_d_params))
                Jb = np.zeros((len(ds), mm.dim, n_cols))
                Jb[:, :, jcols] = Jp * w[:, :, None]
                if side is not None or self.hall:
                    Jm = np.einsum("nij,njk->nik", dX, d_tip_d_motors)
                if side is not None:
                    # joint = reading − side·b/2: ∂pred/∂b_k = ∂pred/∂X · J[:, k] · (−side/2)
                    Jb[:, :, q : q + 3] = Jm * (-0.5 * side)[:, None, None] * w[:, :, None]
                if self.hall:
                    # m1 = reading − a·sin − c·cos: ∂pred/∂(a, c) = ∂pred/∂m1 · (−sin, −cos)
                    wr = 2.0 * np.pi * ds.motors[:, 0] / self.hall_period
                    h0 = q + 3 * self.backlash
                    for j, f in enumerate((np.sin(wr), np.cos(wr))):
                        Jb[:, :, h0 + j] = Jm[:, :, 0] * (-f)[:, None] * w
                c0 = q + (b.cols.start - self.free_idx.size)
                Jb[:, :, c0 : c0 + mm.n_params] = dx * w[:, :, None]
                Jb[bad] = 0.0
                J_parts.append(Jb.reshape(len(ds) * mm.dim, n_cols))
        # priors: on the free parameters (MAP), and each measurement model's own
        if self.use_prior and not all_params:
            W = self._prior_w
            r_parts.append(W @ z[: q])
            if jacobian:
                Jpr = np.zeros((q, n_cols))
                Jpr[:, :q] = W
                J_parts.append(Jpr)
        if self.backlash:
            sb = BACKLASH_PRIOR_SIGMA
            r_parts.append((z[self.b_cols] - BACKLASH_PRIOR_MEAN) / sb)
            if jacobian:
                Jbp = np.zeros((3, n_cols))
                Jbp[np.arange(3), q + np.arange(3)] = 1.0 / sb
                J_parts.append(Jbp)
        if self.hall:
            r_parts.append(z[self.h_cols] / HALL_PRIOR_SIGMA)
            if jacobian:
                Jhp = np.zeros((2, n_cols))
                h0 = q + 3 * self.backlash
                Jhp[np.arange(2), h0 + np.arange(2)] = 1.0 / HALL_PRIOR_SIGMA
                J_parts.append(Jhp)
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

    def _batch(self) -> BatchFK | None:
        # the compiled path is an accelerator: without a compiler the numpy model serves
        if self._batch_fk is False:
            try:
                self._batch_fk = batch_fk(self.branches)
            except CompilerUnavailable:
                self._batch_fk = None
        return self._batch_fk  # type: ignore[return-value]

    def backlash_at(self, z: np.ndarray) -> np.ndarray:
        """Estimated backlash (3,) rad, mm, mm (zeros when not estimated)."""
        return z[self.b_cols] if self.backlash else np.zeros(3)

    def hall_at(self, z: np.ndarray) -> np.ndarray:
        """Estimated Hall error coefficients (a, c) rad (zeros when not estimated)."""
        return z[self.h_cols] if self.hall else np.zeros(2)

    def rows_without(self, held_out: list[np.ndarray], n_rows: int) -> np.ndarray:
        """Mask (n_rows,) of the rows of a residual vector or Jacobian of this problem
        (its data rows first, then whatever prior rows it has) that remain when the points
        ``held_out`` (per block, a mask (n,)) are left out."""
        keep = np.ones(n_rows, bool)
        for b, m in zip(self.blocks, held_out, strict=True):
            keep[b.rows] = ~np.repeat(m, b.model.dim)
        return keep

    def joint_side(self, z: np.ndarray, ds: Dataset) -> tuple[np.ndarray, np.ndarray | None]:
        """Joint-side motor positions of a dataset's poses (the readings less the Hall
        error, less half the backlash on the side approached from), and the sides where
        the backlash is estimated (None where it is not, or known: no column to fit)."""
        M = ds.motors
        if self.hall or self.known_hall is not None:
            period, coef = ((float(self.hall_period), self.hall_at(z)) if self.hall
                            else self.known_hall)  # type: ignore[misc]
            M = M.copy()
            M[:, 0] -= hall_error(ds.motors[:, 0], float(period), np.asarray(coef))
        side = ds.extra.get("approach")
        if side is None:
            return M, None
        if self.backlash:
            return M - side[:, None] * 0.5 * self.backlash_at(z)[None, :], side
        if self.known_backlash is not None:
            return M - side[:, None] * 0.5 * self.known_backlash[None, :], None
        return M, None

    def residuals_mm(self, z: np.ndarray, block: Block, motors: np.ndarray | None = None,
                     points: np.ndarray | None = None) -> np.ndarray:
        """Unweighted residual vectors (n, dim) in mm of a block at z (or of other
        motors/points measured by the same device); NaN rows where the loops of the
        finger at z do not close."""
        finger = self.finger_at(z)
        if motors is None:
            M, _ = self.joint_side(z, block.dataset)
        else:
            M = motors
        P = block.dataset.points if points is None else points
        x = z[block.cols]
        tip = finger.forward(M, on_fail="mask")[0]
        bad = ~np.all(np.isfinite(tip), axis=1)
        pred = block.model.predict(np.where(bad[:, None], 0.0, tip), x)
        pred[bad] = np.nan
        return (pred - P) * block.model.mm_per_unit(x)


class TrialFinger:
    """The finger at one z of a problem, for its forward passes.

    A fit evaluates hundreds of trial geometries: the compiled batch FK
    (:func:`~spfinger.kinematics.compiled.batch_fk`) takes the parameter vector as it is,
    so where there is one the numpy model is built only when a pass needs it (a pose a
    loop cannot close: the model names the loop, or holds the pose at its dead centre).

    Raises
    ------
    CalibrationError
        If the loops cannot close at the motor offsets (the numpy model's message).
    """

    def __init__(self, problem: CalibrationProblem, z: np.ndarray) -> None:
        self._problem, self._z = problem, z
        #: the 51-entry parameter vector at z
        self.p = problem.p0.copy()
        self.p[problem.free_idx] += z[: problem.free_idx.size]
        self._fast = problem._batch()
        self._model: FingerModel | None = None
        home = self.p[_O_INDEX : _O_INDEX + 3]
        if self._fast is None or not np.all(np.isfinite(self._fast.tips(self.p, home))):
            self._model = problem.model_at(z)

    @property
    def model(self) -> FingerModel:
        """The numpy model of this finger (built on first use)."""
        if self._model is None:
            self._model = self._problem.model_at(self._z)
        return self._model

    def forward(self, motors: np.ndarray, *, param_cols: np.ndarray | None = None,
                motor_jacobian: bool = False, on_fail: EvalOnFail = "raise"
                ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Fingertips and Jacobians at motor positions (n, 3).

        Parameters
        ----------
        param_cols : int array, optional
            The parameters (indices into the 51) whose ``∂X/∂p`` columns to return.
        motor_jacobian : bool
            Also return ``∂X/∂M``.
        on_fail : {"raise", "mask", "clamp"}
            As :meth:`FingerModel.evaluate`.

        Returns
        -------
        tip : (n, 3) mm (NaN rows where ``"mask"`` left a pose out).
        d_tip_d_params : (n, 3, len(param_cols)) or None.
        d_tip_d_motors : (n, 3, 3) or None.
        """
        fast = self._fast
        if fast is not None:
            if param_cols is None and not motor_jacobian:
                tip = fast.tips(self.p, motors)
                if on_fail == "mask" or np.isfinite(tip).all():
                    return tip, None, None
            else:
                tip, dm, dp = fast.tips_and_jacobians(self.p, motors)
                if np.isfinite(tip).all():
                    return (tip, None if param_cols is None else dp[:, :, param_cols],
                            dm if motor_jacobian else None)
        # seed the asked parameters' tangents alone: a fit of a few pays for those
        ev = self.model.evaluate(motors, param_jacobian=False if param_cols is None
                                 else param_cols, motor_jacobian=motor_jacobian,
                                 on_fail=on_fail)
        return ev.tip, ev.d_tip_d_params, ev.d_tip_d_motors


def default_candidates(nominal: FingerParams) -> np.ndarray:
    """The parameters a calibration fits by default (51,) bool: all but the axis tilts,
    which a finger as drawn does not need; all of them when the nominal already tilts an
    axis (a refit of a calibration that found tilts)."""
    return np.ones(N_PARAMS, bool) if nominal.axes_tilted else ~tilt_mask()


def tilt_mask() -> np.ndarray:
    """(51,) bool: the axis tilts of the parameter vector."""
    out = np.zeros(N_PARAMS, bool)
    out[TILT_INDEX:] = True
    return out
