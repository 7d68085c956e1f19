"""Calibrating several mechanisms from one session: each finger's geometry and palm mount,
and the one registration of the palm in the measuring device's frame.

The model of a point measured on finger f at motor readings m::

    y = R_reg (R_f X_f(m; p_f) + t_f) + t_reg

with ``X_f`` the finger's fingertip from its mechanism description
(:class:`~spfinger.kinematics.mechanism.BoundMechanism`), ``(R_f, t_f)`` its mount (palm ←
finger) and ``(R_reg, t_reg)`` the device ← palm registration shared by every finger. The
fit is a MAP least squares over the stacked, σ-weighted residuals of every finger with
Gaussian priors: each parameter at its nominal with its manufacturing tolerance
(:class:`~spfinger.calib.priors.Priors`), each mount at its CAD pose with the stated
mounting tolerance. The priors are what make the problem well posed without a per-mechanism
identifiability analysis — a combination the points cannot see (one common rigid motion of
all mounts against the registration; a palm-side pivot along its rod) stays where the
drawing puts it, and its posterior σ says so. With ``palm_frame=True`` the points are
already in the palm frame (a tracker's palm rigid body) and there is no registration.

Rotations are updated on the manifold, ``R ← R exp([δ]×)``; the mount prior is on
``log(R_cadᵀ R)``. A stated σ is a floor, not the truth (a tracker's window σ says nothing of
the error between poses): the noise σ of each finger's points is estimated from that
finger's residuals (its share of the degrees of freedom by the hat matrix), never below a
stated one, and the fit repeated, so the priors weigh against the data as they should.

Stages as functions (collect elsewhere → :func:`fit_hand` → :meth:`HandFit.predict` for
validation → :meth:`FittedFinger.calibrated_params` and :func:`mount_rpy` for export).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spfinger.calib.errors import CalibrationError
from spfinger.calib.measurement import kabsch, skew_rows, so3_exp, so3_log
from spfinger.calib.priors import Priors
from spfinger.kinematics.errors import InputError, LoopClosureError, ParameterError
from spfinger.kinematics.params import AXIS_PARAM_NAMES, PARAM_NAMES, FingerParams

__all__ = ["FingerSet", "FittedFinger", "HandFit", "fit_hand", "mount_rpy"]

_AXIS_IDX = {PARAM_NAMES.index(n) for n in AXIS_PARAM_NAMES}
#: how many mounting tolerances a fitted mount may lie from its drawn pose before the fit
#: is refused: beyond it the take is paired wrongly or the hand file's mount is wrong
MOUNT_LIMIT = 10.0


@dataclass(frozen=True)
class FingerSet:
    """One finger's measured points.

    Attributes
    ----------
    name : the finger's name in the hand.
    mechanism : its description (:class:`~spfinger.kinematics.mechanism.Mechanism`).
    nominal : its nominal parameters (the drawing).
    R, t : its mount as drawn (palm ← finger), (3, 3) and (3,) mm.
    motors : (n, k) readings, k the mechanism's motors in its file's order.
    points : (n, 3) mm, the measured points in the device frame (the palm frame when the
        fit is told so).
    sigma : the points' stated 1-σ noise per axis (mm): a floor under the σ estimated
        from the residuals; None: estimated alone.
    """

    name: str
    mechanism: Any
    nominal: FingerParams
    R: np.ndarray
    t: np.ndarray
    motors: np.ndarray
    points: np.ndarray
    sigma: float | None = None

    def __post_init__(self) -> None:
        M = np.asarray(self.motors, dtype=float)
        P = np.asarray(self.points, dtype=float)
        if M.ndim != 2 or P.shape != (len(M), 3):
            raise InputError(f"finger {self.name}: motors (n, k) and points (n, 3) must pair "
                             f"up, got {M.shape} and {P.shape}")
        if not (np.isfinite(M).all() and np.isfinite(P).all()):
            raise InputError(f"finger {self.name}: motors and points must be finite")
        object.__setattr__(self, "motors", M)
        object.__setattr__(self, "points", P)


@dataclass(frozen=True)
class FittedFinger:
    """One finger's calibration out of :func:`fit_hand`.

    Attributes
    ----------
    vector : (51,) the calibrated parameter vector (PARAM_NAMES order) of the measured
        point (with a marker: GI ends at the marker; :meth:`calibrated_params` gives the
        tip's).
    free : names of the parameters fitted (the rest held at nominal).
    sigma_p : (len(free),) their posterior 1-σ (parameter units).
    R, t : the fitted mount (palm ← finger).
    mount_sigma : (6,) posterior 1-σ of the mount: translation mm, rotation rad (about the
        finger's own axes).
    rms_mm : RMS residual norm of its points (mm).
    sigma_mm : the noise σ used: the larger of the stated one and the one its residuals
        show.
    sigma_estimated : whether ``sigma_mm`` is the residuals' (above any stated σ).
    n : points used.
    sigma_stated : the σ the points came with (None: none).
    """

    name: str
    nominal: FingerParams
    vector: np.ndarray
    free: tuple[str, ...]
    sigma_p: np.ndarray
    R: np.ndarray
    t: np.ndarray
    mount_sigma: np.ndarray
    rms_mm: float
    sigma_mm: float
    sigma_estimated: bool
    n: int
    sigma_stated: float | None = None

    def calibrated_params(self, extra: dict[str, Any] | None = None) -> FingerParams:
        """The calibrated parameter set (the nominal's limits, branches and sections;
        ``extra`` merged into its free-form entries); with a ``marker`` section the tip
        is the fitted marker point less its offset."""
        from spfinger.kinematics.sections import marker_as_tip

        p = marker_as_tip(self.nominal.with_vector(self.vector), sign=-1.0)
        return p.replace(registration=None, extra={**p.extra, **(extra or {})})

    def measured_params(self) -> FingerParams:
        """The calibrated parameters of the point the device sees (the marker's, when
        there is one)."""
        return self.nominal.with_vector(self.vector)


@dataclass(frozen=True)
class HandFit:
    """The calibrated hand: every finger, the registration and how the fit went."""

    fingers: tuple[FittedFinger, ...]
    R_reg: np.ndarray
    t_reg: np.ndarray
    reg_sigma: np.ndarray | None      # (6,) mm, rad; None in the palm frame
    iterations: int
    cost: float
    mechanisms: dict[str, Any] = field(default_factory=dict, repr=False)

    def finger(self, name: str) -> FittedFinger:
        for f in self.fingers:
            if f.name == name:
                return f
        raise KeyError(name)

    def predict(self, name: str, motors: object) -> np.ndarray:
        """Where the device sees finger ``name``'s point at readings (n, k): (n, 3) mm."""
        f = self.finger(name)
        tip = self.mechanisms[name].build(f.measured_params()).tip_from_motors(motors)
        return (np.atleast_2d(tip) @ f.R.T + f.t) @ self.R_reg.T + self.t_reg


def mount_rpy(R: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (deg) of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (the hand file's)."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return np.degrees([roll, pitch, yaw])


def _measured_point(s: FingerSet) -> FingerParams:
    """The parameters whose fingertip is what the device sees: the marker's point when the
    finger's parameter file has a ``marker`` section (its offset from the tip in the
    distal link's frame, where ``GI`` ends), else the fingertip itself."""
    from spfinger.kinematics.sections import Marker, marker_as_tip, section_of

    if section_of(s.nominal, Marker) is None:
        return s.nominal
    at = s.mechanism.fingertip.get("at")
    if at != "GI" and at != ["GI"]:
        raise InputError(f"finger {s.name}: a marker section moves GI, but this mechanism's "
                         f"fingertip is {at!r}")
    return marker_as_tip(s.nominal)


def _marker_priors(nominal: FingerParams, priors: Priors) -> Priors:
    from spfinger.kinematics.sections import Marker, section_of

    marker = section_of(nominal, Marker)
    if marker is None or marker.tolerance == 0:
        return priors
    gi = [PARAM_NAMES.index(f"GI{c}") for c in "xyz"]
    return priors.with_sigma({i: math.hypot(float(priors.sigma[i]), marker.tolerance)
                              for i in gi})


def _right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """J_r⁻¹(φ): d log(R0 exp([δ])) / dδ at R0 = exp([φ])."""
    th = float(np.linalg.norm(phi))
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if th < 1e-8:
        return np.eye(3) + 0.5 * K
    c = 1.0 / th**2 - (1 + math.cos(th)) / (2 * th * math.sin(th))
    return np.eye(3) + 0.5 * K + c * K @ K


class _Problem:
    """The stacked residuals and Jacobian of :func:`fit_hand` (state kept between steps)."""

    def __init__(self, sets: list[FingerSet], priors: Priors, mount_sigma: tuple[float, float]
                 | None, palm_frame: bool, axes: bool) -> None:
        self.sets, self.palm_frame = sets, palm_frame
        self.mount_sigma = mount_sigma
        # a finger whose measured point is a marker fits that point as its "fingertip"
        # (GI + offset), its prior the tip's tolerance and the marker's placement together
        self.fitted_nominal = [_measured_point(s) for s in sets]
        self.priors = [_marker_priors(s.nominal, priors) for s in sets]
        self.p0 = [p.to_vector() for p in self.fitted_nominal]
        self.free: list[np.ndarray] = []
        for nominal, s in zip(self.fitted_nominal, sets, strict=True):
            bound = s.mechanism.build(nominal)
            D = bound.jacobian_tip_params(s.motors)
            used = np.flatnonzero(np.abs(D).max(axis=(0, 1)) > 0)
            self.free.append(np.array([i for i in used if axes or i not in _AXIS_IDX], int))
        # columns: per finger its free parameters then its mount (6, when fitted); then the
        # registration (6) unless the points are in the palm frame
        self.cols: list[tuple[slice, slice | None]] = []
        c = 0
        for fr in self.free:
            pc = slice(c, c + len(fr))
            c += len(fr)
            mc = None
            if mount_sigma is not None:
                mc = slice(c, c + 6)
                c += 6
            self.cols.append((pc, mc))
        self.reg_cols = None if palm_frame else slice(c, c + 6)
        self.n_cols = c + (0 if palm_frame else 6)

    def residuals(self, state: dict[str, Any], sigmas: list[float], jacobian: bool = True
                  ) -> tuple[np.ndarray, np.ndarray | None, list[np.ndarray]]:
        """Whitened residuals (data then priors), their Jacobian and each finger's raw
        residuals (n, 3) mm."""
        rows, jrows, raw = [], [], []
        Rr, tr = state["R_reg"], state["t_reg"]
        for f, s in enumerate(self.sets):
            v = self.p0[f].copy()
            v[self.free[f]] = state["p"][f]
            bound = s.mechanism.build(self.fitted_nominal[f].with_vector(v))
            X = bound.tip_from_motors(s.motors)
            Rf, tf = state["R"][f], state["t"][f]
            Z = X @ Rf.T + tf
            Y = Z @ Rr.T + tr
            e = Y - s.points
            raw.append(e)
            w = 1.0 / sigmas[f]
            rows.append((e * w).ravel())
            if not jacobian:
                continue
            n = len(X)
            J = np.zeros((n, 3, self.n_cols))
            pc, mc = self.cols[f]
            D = bound.jacobian_tip_params(s.motors, self.free[f])        # (n, 3, P)
            J[:, :, pc] = np.einsum("ij,njk->nik", Rr @ Rf, D)
            if mc is not None:
                J[:, :, mc.start:mc.start + 3] = Rr
                J[:, :, mc.start + 3:mc.stop] = -np.einsum("ij,njk->nik", Rr @ Rf, skew_rows(X))
            if self.reg_cols is not None:
                rc = self.reg_cols
                J[:, :, rc.start:rc.start + 3] = np.eye(3)
                J[:, :, rc.start + 3:rc.stop] = -np.einsum("ij,njk->nik", Rr, skew_rows(Z))
            jrows.append(J.reshape(3 * n, -1) * w)
        # priors: parameters at nominal ± tolerance, mounts at CAD ± the mounting tolerance
        for f, s in enumerate(self.sets):
            fr = self.free[f]
            W = self.priors[f].sqrt_information(fr)
            rows.append(W @ (state["p"][f] - self.p0[f][fr]))
            if jacobian:
                J = np.zeros((len(fr), self.n_cols))
                J[:, self.cols[f][0]] = W
                jrows.append(J)
            mc = self.cols[f][1]
            if mc is not None:
                st, sr = self.mount_sigma  # type: ignore[misc]
                phi = so3_log(s.R.T @ state["R"][f])
                rows.append(np.concatenate([(state["t"][f] - s.t) / st, phi / sr]))
                if jacobian:
                    J = np.zeros((6, self.n_cols))
                    J[:3, mc.start:mc.start + 3] = np.eye(3) / st
                    J[3:, mc.start + 3:mc.stop] = _right_jacobian_inv(phi) / sr
                    jrows.append(J)
        r = np.concatenate(rows)
        return r, (np.vstack(jrows) if jacobian else None), raw

    def step(self, state: dict[str, Any], delta: np.ndarray) -> dict[str, Any]:
        new = {"p": [], "R": [], "t": [], "R_reg": state["R_reg"], "t_reg": state["t_reg"]}
        for f in range(len(self.sets)):
            pc, mc = self.cols[f]
            new["p"].append(state["p"][f] + delta[pc])
            if mc is None:
                new["R"].append(state["R"][f])
                new["t"].append(state["t"][f])
            else:
                d = delta[mc]
                new["t"].append(state["t"][f] + d[:3])
                new["R"].append(state["R"][f] @ so3_exp(d[3:]))
        if self.reg_cols is not None:
            d = delta[self.reg_cols]
            new["t_reg"] = state["t_reg"] + d[:3]
            new["R_reg"] = state["R_reg"] @ so3_exp(d[3:])
        return new

    def rows_of(self, f: int) -> slice:
        start = sum(3 * len(s.motors) for s in self.sets[:f])
        return slice(start, start + 3 * len(self.sets[f].motors))


def _start(problem: _Problem) -> dict[str, Any]:
    sets = problem.sets
    state: dict[str, Any] = {
        "p": [p0[fr].copy() for p0, fr in zip(problem.p0, problem.free, strict=True)],
        "R": [s.R.copy() for s in sets], "t": [s.t.copy() for s in sets],
        "R_reg": np.eye(3), "t_reg": np.zeros(3)}
    if not problem.palm_frame:
        # the registration from the drawn hand: Kabsch of the nominal palm-frame points to
        # the measured ones (every finger's at once)
        Z = np.vstack([s.mechanism.build(p).tip_from_motors(s.motors) @ s.R.T + s.t
                       for s, p in zip(sets, problem.fitted_nominal, strict=True)])
        P = np.vstack([s.points for s in sets])
        state["R_reg"], state["t_reg"] = kabsch(Z, P)
    return state


def _levenberg_marquardt(problem: _Problem, state: dict[str, Any], sigmas: list[float],
                         max_iter: int, say: Callable[[str], None]
                         ) -> tuple[dict[str, Any], np.ndarray, np.ndarray, int]:
    r, J, _ = problem.residuals(state, sigmas)
    assert J is not None
    cost = float(r @ r)
    lam = 1e-3
    it = 0
    for it in range(1, max_iter + 1):
        A = J.T @ J
        g = J.T @ r
        scale = np.sqrt(np.maximum(np.diag(A), 1e-30))
        accepted = False
        for _ in range(12):
            As = A / np.outer(scale, scale) + lam * np.eye(len(A))
            delta = -np.linalg.solve(As, g / scale) / scale
            trial = problem.step(state, delta)
            try:
                r2, J2, _ = problem.residuals(trial, sigmas)
            except (LoopClosureError, ParameterError):
                lam *= 10.0
                continue
            c2 = float(r2 @ r2)
            if c2 <= cost:
                accepted, state, r, J = True, trial, r2, J2
                assert J is not None
                done = cost - c2 <= 1e-10 * max(cost, 1.0)
                cost = c2
                lam = max(lam / 10.0, 1e-9)
                break
            lam *= 10.0
        if not accepted or done:
            break
        if it % 5 == 0:
            say(f"  iteration {it}: cost {cost:.1f}")
    return state, r, J, it


def fit_hand(sets: list[FingerSet], *, priors: Priors | None = None,
             mount_tolerance: tuple[float, float] | None = (1.0, math.radians(1.0)),
             palm_frame: bool = False, axes: bool = False, max_iter: int = 60,
             progress: Callable[[str], None] | None = None) -> HandFit:
    """Calibrate every finger of ``sets`` and the registration in one MAP fit.

    Parameters
    ----------
    sets : one :class:`FingerSet` per finger (distinct names), its points in one device
        frame.
    priors : the parameters' tolerances (default :meth:`Priors.default`, the printed
        finger's), the same for every finger.
    mount_tolerance : (mm, rad) 1-σ of each mount about its drawn pose; None: the mounts
        are held as drawn (one finger alone on a bench: its registration is the frame).
    palm_frame : the points are in the palm frame (no registration fitted). Needs
        ``mount_tolerance``.
    axes : fit the joint axes' tilts too (held as the nominal states them otherwise).
    max_iter : Levenberg–Marquardt iterations per noise round.
    progress : called with a line of text now and then.

    Raises
    ------
    InputError
        Two fingers with one name, a finger with fewer than 4 points, or nothing to fit.
    CalibrationError
        When the fit leaves a misfit no finger could have, or puts a mount more than
        :data:`MOUNT_LIMIT` tolerances from its drawing (wrong pairing, wrong mount).
    """
    say = progress or (lambda _text: None)
    names = [s.name for s in sets]
    if not sets or len(set(names)) != len(names):
        raise InputError(f"one set per finger, each its own name (got {names})")
    for s in sets:
        if len(s.motors) < 4:
            raise InputError(f"finger {s.name}: {len(s.motors)} points; a fit needs at least 4")
    if palm_frame and mount_tolerance is None:
        raise InputError("in the palm frame the mounts are what is fitted: give a mount "
                         "tolerance")
    problem = _Problem(sets, priors or Priors.default(), mount_tolerance, palm_frame, axes)
    state = _start(problem)
    floors = [s.sigma if s.sigma is not None else 0.0 for s in sets]
    sigmas = [s.sigma if s.sigma is not None else 0.1 for s in sets]
    estimated = [s.sigma is None for s in sets]
    total_it = 0
    r = J = None
    for round_ in range(3):
        state, r, J, it = _levenberg_marquardt(problem, state, sigmas, max_iter, say)
        total_it += it
        # each finger's σ from its residuals, its degrees of freedom by the hat matrix
        A_inv = np.linalg.pinv(J.T @ J)
        changed = False
        for f, s in enumerate(sets):
            rows = problem.rows_of(f)
            Jf = J[rows]
            used = float(np.einsum("ij,jk,ik->", Jf, A_inv, Jf))
            dof = max(3 * len(s.motors) - used, 1.0)
            seen = sigmas[f] * math.sqrt(float(r[rows] @ r[rows]) / dof)
            estimated[f] = seen > floors[f]
            new = max(seen, floors[f])
            changed |= abs(new / sigmas[f] - 1.0) > 0.02
            sigmas[f] = new
        say(f"noise round {round_ + 1}: σ " + ", ".join(
            f"{s.name} {sig:.3f} mm" for s, sig in zip(sets, sigmas, strict=True)))
        if not changed:
            break
    assert r is not None and J is not None
    _, _, raw = problem.residuals(state, sigmas, jacobian=False)
    worst = max(float(np.sqrt(np.mean(np.sum(e * e, 1)))) for e in raw)
    if worst > 20.0:
        raise CalibrationError(f"the fit leaves a {worst:.1f} mm RMS misfit: are the points "
                               "paired with the right finger's readings, in mm?")
    if mount_tolerance is not None:
        for f, s in enumerate(sets):
            moved = float(np.linalg.norm(state["t"][f] - s.t)) / mount_tolerance[0]
            turned = float(np.linalg.norm(so3_log(s.R.T @ state["R"][f]))) / mount_tolerance[1]
            if max(moved, turned) > MOUNT_LIMIT:
                raise CalibrationError(
                    f"finger {s.name}: its points put its mount {moved:.0f}× the mounting "
                    f"tolerance away (turned {turned:.0f}×): are its readings paired with "
                    "its own points, and is its mount in the hand file right?"
                    + (" Are the points really in the palm frame?" if palm_frame else ""))
    # the posterior at the σ the last noise round settled on (the fit's J was weighed with
    # the round before)
    r, J, _ = problem.residuals(state, sigmas)
    assert J is not None
    cov = np.linalg.pinv(J.T @ J)
    sd = np.sqrt(np.diag(cov))
    fitted = []
    for f, s in enumerate(sets):
        pc, mc = problem.cols[f]
        v = problem.p0[f].copy()
        v[problem.free[f]] = state["p"][f]
        e = raw[f]
        fitted.append(FittedFinger(
            s.name, s.nominal, v, tuple(PARAM_NAMES[i] for i in problem.free[f]), sd[pc],
            state["R"][f], state["t"][f], sd[mc] if mc is not None else np.zeros(6),
            float(np.sqrt(np.mean(np.sum(e * e, 1)))), float(sigmas[f]), estimated[f],
            len(s.motors), s.sigma))
    reg_sd = None if problem.reg_cols is None else sd[problem.reg_cols]
    return HandFit(tuple(fitted), state["R_reg"], state["t_reg"], reg_sd, total_it,
                   float(r @ r), {s.name: s.mechanism for s in sets})
