"""Identifiability from the data: which parameters the poses can determine.

The identification Jacobian at the dataset's poses is whitened by the measurement σ,
projected off the measurement-model directions (a registration can absorb those), and each
parameter's column is scaled by its tolerance. In these units a parameter's information
from the data equals its prior information at 1. A rank-revealing QR with column pivoting
then orders the parameters by how much *new* information each adds; the identifiable
(base) set is the leading run whose ``|R_ii|`` reaches ``min_information`` (default 1:
the data know it better than the drawing does). Deterministic: no random step, no
hand-written list. The rest stay at nominal and are reported by name, with the null-space
directions behind them (e.g. the gauge ``P2z`` ↔ ``o2``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from spfinger.calib.errors import IdentifiabilityError, TooFewPosesError
from spfinger.calib.problem import CalibrationProblem
from spfinger.kinematics.params import N_PARAMS, PARAM_NAMES

__all__ = ["Identifiability", "analyse", "choose"]

#: Extra equations beyond the unknowns below which a noise estimate is meaningless.
MIN_REDUNDANCY = 10


@dataclass(frozen=True)
class Identifiability:
    """Result of the identifiability analysis.

    Attributes
    ----------
    free : (51,) bool, the identifiable set.
    order : parameter indices in pivot order, with ``information`` (|R_ii|) alongside.
    rank : numerical rank of the scaled, projected Jacobian.
    null_directions : list of dicts ``{"sigma", "combination"}``: directions the data cannot
        see at all (gauges), named by their main parameters.
    weak : names of parameters visible to the data but below ``min_information``.
    condition : condition number of the identifiable columns.
    observability : O1..O5 (Sun & Hollerbach) of the identifiable columns.
    n_measurement_params : registration/camera unknowns estimated with them.
    partial : None, or for a pose set accepted as covering part of the motor box,
        ``{"identified", "random_poses_identify"}``.
    """

    free: np.ndarray
    order: np.ndarray
    information: np.ndarray
    rank: int
    null_directions: list[dict]
    weak: list[str]
    condition: float
    observability: dict[str, float]
    n_measurement_params: int
    n_equations: int
    min_information: float = 1.0
    identified: list[str] = field(default_factory=list)
    partial: dict | None = None

    @property
    def count(self) -> int:
        return int(self.free.sum())

    def to_dict(self) -> dict:
        return {
            "identified": self.identified, "count": self.count, "rank": self.rank,
            "fixed_at_nominal": [PARAM_NAMES[i] for i in range(N_PARAMS) if not self.free[i]],
            "weak": self.weak, "null_directions": self.null_directions,
            "condition_number": self.condition, "observability": self.observability,
            "pivot_order": [{"name": PARAM_NAMES[int(i)], "information": float(v)}
                            for i, v in zip(self.order, self.information, strict=True)],
            "min_information": self.min_information,
            "measurement_params": self.n_measurement_params,
            "equations": self.n_equations,
            "partial": self.partial,
        }


def _name_direction(v: np.ndarray, top: int = 4) -> str:
    idx = np.argsort(-np.abs(v))[:top]
    lead = v[idx[0]]
    parts = []
    for i in idx:
        c = v[i] / lead
        if abs(c) < 0.1:
            break
        parts.append(f"{c:+.2f}·{PARAM_NAMES[i]}")
    return " ".join(parts)


def analyse(problem: CalibrationProblem, z: np.ndarray | None = None,
            min_information: float = 1.0) -> Identifiability:
    """Identifiability of every parameter at z (default: the closed-form start).

    Raises
    ------
    IdentifiabilityError
        When the poses do not even determine the measurement models (registration).
    """
    full = problem.with_free(np.ones(N_PARAMS, bool))
    z = full.initial() if z is None else z
    _, J = full.evaluate(z, jacobian=True, all_params=True)
    assert J is not None
    Jd = J[: full.n_data]
    Jp, Jm = Jd[:, :N_PARAMS], Jd[:, N_PARAMS:]
    # the measurement models must be determined by the poses, except what a prior holds
    held = np.concatenate([np.ones(3 * full.backlash + 2 * full.hall, bool)]
                          + [b.model.has_prior for b in full.blocks])
    names = full.names[N_PARAMS:]
    Jfree = Jm[:, ~held]
    _, Rm = np.linalg.qr(Jfree / np.maximum(np.linalg.norm(Jfree, axis=0), 1e-300))
    dm = np.abs(np.diag(Rm))
    if dm.size and dm.min() < 1e-8:
        bad = [n for n, h in zip(names, held, strict=True) if not h][int(np.argmin(dm))]
        raise IdentifiabilityError(
            f"degenerate pose set: the poses do not determine the measurement frame "
            f"(direction {bad} unobservable); spread the poses over the motor box")
    # project the data off what the measurement models can absorb (their priors included)
    _, Jfull = full.evaluate(z, jacobian=True)
    assert Jfull is not None
    prior_rows = Jfull[full.n_data:, N_PARAMS:][:, :]
    prior_rows = prior_rows[np.any(prior_rows != 0, axis=1)]
    Jm_aug = np.vstack([Jm, prior_rows])
    Jp_aug = np.vstack([Jp, np.zeros((prior_rows.shape[0], N_PARAMS))])
    Qm, _ = np.linalg.qr(Jm_aug)
    Jp_perp = Jp_aug - Qm @ (Qm.T @ Jp_aug)
    Js = Jp_perp * problem.priors.sigma[None, :]
    _, R, perm = scipy.linalg.qr(Js, mode="economic", pivoting=True)
    info = np.abs(np.diag(R))
    info = np.concatenate([info, np.zeros(N_PARAMS - info.size)])
    tol_rank = max(Js.shape) * np.finfo(float).eps * (info[0] if info.size else 0.0) * 1e3
    rank = int(np.sum(info > tol_rank))
    k = 0
    while k < rank and info[k] >= min_information:
        k += 1
    free = np.zeros(N_PARAMS, bool)
    free[perm[:k]] = True
    weak = [PARAM_NAMES[i] for i in perm[k:rank]]
    # null directions of the scaled Jacobian, named (in physical units)
    # thin unless there are fewer rows than parameters: the full U of a dense scan would
    # be rows × rows (1.4 GB at 3000 poses) for nothing; Vt is the same either way
    _, s, Vt = np.linalg.svd(Js, full_matrices=Js.shape[0] < N_PARAMS)
    s_full = np.concatenate([s, np.zeros(N_PARAMS - s.size)])
    nulls = []
    outside = ~problem.candidates
    for j in range(N_PARAMS):
        if s_full[j] <= tol_rank:
            if np.sum(Vt[j, outside] ** 2) > 1.0 - 1e-9:
                continue        # a parameter the model holds fixed, not a null direction
            v = Vt[j] * problem.priors.sigma       # back to physical units
            nulls.append({"sigma": float(s_full[j]), "combination": _name_direction(v)})
    sel = Js[:, free]
    if sel.shape[1]:
        sv = np.linalg.svd(sel, compute_uv=False)
        L, n = sv.size, max(1, sum(len(b.dataset) for b in problem.blocks))
        obs = {
            "O1": float(np.exp(np.mean(np.log(sv))) / math.sqrt(n)),
            "O2": float(sv[-1] / sv[0]),
            "O3": float(sv[-1]),
            "O4": float(sv[-1] ** 2 / sv[0]),
            "O5": float(1.0 / np.sum(1.0 / sv)),
        }
        cond = float(sv[0] / sv[-1])
        del L
    else:
        obs = {f"O{i}": 0.0 for i in range(1, 6)}
        cond = math.inf
    return Identifiability(
        free=free, order=perm, information=info[: perm.size], rank=rank,
        null_directions=nulls, weak=weak, condition=cond, observability=obs,
        n_measurement_params=Jm.shape[1], n_equations=full.n_data,
        min_information=min_information,
        identified=[PARAM_NAMES[i] for i in perm[:k]])


def reference_count(problem: CalibrationProblem, n_poses: int, seed: int = 0,
                    min_information: float = 1.0) -> int:
    """Identifiable count a random pose set of ``n_poses`` over the motor box gives with
    the same devices and noise: the yardstick for "degenerate"."""
    from spfinger.calib.datasets import Dataset

    rng = np.random.default_rng(seed)
    lim = problem.nominal.limits
    fake = []
    for b in problem.blocks:
        # draw until n_poses close: a box larger than the linkage can close (generous
        # limits) still gets a reference of the same size, from where the finger can go
        M = np.empty((0, 3))
        for _ in range(20):
            C = lim[:, 0] + rng.random((n_poses, 3)) * (lim[:, 1] - lim[:, 0])
            if b.dataset.kind != "3d" and b.dataset.plane == "flexion":
                C[:, 0] = np.median(b.dataset.motors[:, 0])
            ok = problem.nominal_model.evaluate(C, on_fail="mask").failed_loop == 0
            M = np.vstack([M, C[ok]])
            if len(M) >= n_poses:
                break
        M = M[:n_poses]
        X = problem.nominal_model.tip_from_motors(M)
        # the device's closed-form frame from the poses the nominal closes (a nominal far
        # from the finger may not reach every measured pose)
        ev = problem.nominal_model.evaluate(b.dataset.motors, on_fail="mask")
        ok = ev.failed_loop == 0
        x0 = b.model.initial(ev.tip[ok], b.dataset.points[ok])
        pts = b.model.predict(X, x0)
        ds = b.dataset
        fake.append(Dataset(ds.kind, M, pts, np.full(len(M), float(np.median(b.sigma))),
                            ds.meta, "reference", {}, ""))
    ref = CalibrationProblem(problem.nominal, fake, None, problem.priors, problem.use_prior,
                             backlash=False, candidates=problem.candidates)
    return analyse(ref, min_information=min_information).count


def choose(problem: CalibrationProblem, min_information: float = 1.0,
           reference_poses: int = 300, allow_partial: bool = False) -> Identifiability:
    """Stage "choose": the identifiable set, with the checks a user needs.

    ``allow_partial``: a pose set that covers only part of the motor box (a finger that
    cannot reach the rest) is accepted; the result's ``partial`` says what as many random
    poses would have identified, and the parameters the data leave to the prior are in
    ``weak`` and the null directions as always.

    Raises
    ------
    TooFewPosesError
        Fewer poses than the unknowns of the identifiable set (as a large random pose set
        would give it) plus a redundancy of ten equations; names how many are needed.
    IdentifiabilityError
        A degenerate pose set: it identifies under 60 % of what as many random poses would.
    """
    n_poses = sum(len(b.dataset) for b in problem.blocks)
    dim = max(b.model.dim for b in problem.blocks)
    n_meas = sum(b.model.n_params for b in problem.blocks)
    generic = reference_count(problem, reference_poses, min_information=min_information)
    needed_eq = generic + n_meas + MIN_REDUNDANCY
    have_eq = problem.n_data
    if have_eq < needed_eq:
        needed = math.ceil(needed_eq / dim)
        raise TooFewPosesError(
            f"{n_poses} poses give {have_eq} equations for {generic} identifiable parameters "
            f"+ {n_meas} measurement unknowns (+{MIN_REDUNDANCY} for a noise estimate): at "
            f"least {needed} poses are needed", needed=needed)
    ident = analyse(problem, min_information=min_information)
    same = reference_count(problem, max(n_poses // len(problem.blocks), 1),
                           min_information=min_information)
    if ident.count < 0.6 * same and allow_partial:
        return dataclasses.replace(ident, partial={"identified": ident.count,
                                                   "random_poses_identify": same})
    if ident.count < 0.6 * same:
        raise IdentifiabilityError(
            f"degenerate pose set: it identifies {ident.count} parameters where {n_poses} "
            f"random poses over the motor box identify {same}; unobservable here: "
            f"{', '.join(ident.weak[:8]) or 'see the null directions'} (a finger that "
            "reaches only part of its box: --allow-partial)")
    return ident
