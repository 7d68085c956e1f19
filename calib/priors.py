"""Prior knowledge of the parameters: the manufacturing and assembly tolerances.

Used three ways: to scale the identification Jacobian (a parameter's column is multiplied
by its tolerance, so "identifiable" means "the data know it better than the drawing does"),
as optional Gaussian priors in the fit (MAP: weakly observable parameters stay near
nominal), and for the Bayesian Cramér–Rao floor. The defaults are the tolerances of a
3-D printed finger like the paper's (FDM links and press-fit pivots, cut rods, encoders
zeroed by hand in a printed jig: the same figures ``docs/sim.md`` lists for the simulated
finger, which calib does not import); pass your own with a JSON file ``{name: sigma}``.
A prior that is too tight biases the fit; one that is too loose only costs a little accuracy
on the weakly observable directions and makes the printed Cramér–Rao floor conservative.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from spfinger.kinematics.errors import InputError
from spfinger.kinematics.fileio import read_json
from spfinger.kinematics.params import (
    AXIS_PARAM_NAMES,
    LENGTH_NAMES,
    PARAM_NAMES,
    VECTOR_NAMES,
    is_real_number,
)

if TYPE_CHECKING:
    from spfinger.calib.datasets import Dataset
    from spfinger.kinematics import FingerParams

__all__ = ["PARAMETER_GROUPS", "Priors", "calibration_covariance", "held_readings",
           "parameter_names", "refit_free", "with_calibration_sigma"]

#: names ``--only`` takes for groups of parameters
PARAMETER_GROUPS = {
    "offsets": ("o1", "o2", "o3"),
    "rods": LENGTH_NAMES,
    "palm": tuple(v + c for v in ("P2", "P3") for c in "xyz"),
    "joints": tuple(v + c for v in VECTOR_NAMES if v not in ("P2", "P3") for c in "xyz"),
    "ratio": ("abduction_ratio",),
    "axes": AXIS_PARAM_NAMES,
}

#: the stated tolerance of a pin hole's direction, per tilt angle (1 σ, rad): FDM-printed
#: holes reamed for a press-fit pin, whose axis lands within a degree or so of the drawing
AXIS_TOLERANCE_RAD = math.radians(1.0)


def parameter_names(text: str) -> list[str]:
    """Comma-separated parameter names and group names (:data:`PARAMETER_GROUPS`) as the
    parameter names they stand for, in PARAM_NAMES order.

    Raises
    ------
    InputError
        For a name that is neither.
    """
    chosen: set[str] = set()
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        if item in PARAMETER_GROUPS:
            chosen.update(PARAMETER_GROUPS[item])
        elif item in PARAM_NAMES:
            chosen.add(item)
        else:
            raise InputError(f"not a parameter or group (groups: "
                             f"{', '.join(PARAMETER_GROUPS)}; names as in the parameter "
                             "file)", column="--only", value=item)
    if not chosen:
        raise InputError("no parameter named", column="--only", value=text)
    return [n for n in PARAM_NAMES if n in chosen]


@dataclass(frozen=True)
class Priors:
    """1-σ tolerances of each parameter around its nominal value.

    Attributes
    ----------
    sigma : (51,) in the parameter's unit (mm, rad, 1), in PARAM_NAMES order.
    cov : (51, 51) or None: a full prior covariance (a previous calibration's, for a
        refit), whose diagonal is ``sigma²``; None: independent tolerances.
    """

    sigma: np.ndarray
    cov: np.ndarray | None = None

    def scaled_at(self, idx: np.ndarray, k: float) -> Priors:
        """The tolerances of the parameters ``idx`` ×k, the rest as they are (a full
        covariance's rows and columns of ``idx`` scaled alike: correlations kept)."""
        f = np.ones_like(self.sigma)
        f[np.asarray(idx, dtype=int)] = k
        return Priors(self.sigma * f, None if self.cov is None else self.cov * np.outer(f, f))

    def with_sigma(self, sigma: dict[int, float]) -> Priors:
        """These parameters (index → σ) independent of the rest with the given σ."""
        s = self.sigma.copy()
        cov = None if self.cov is None else self.cov.copy()
        for i, v in sigma.items():
            s[i] = v
            if cov is not None:
                cov[i, :] = cov[:, i] = 0.0
                cov[i, i] = v * v
        return Priors(s, cov)

    def sqrt_information(self, idx: np.ndarray) -> np.ndarray:
        """W (k, k) with WᵀW the prior information of the parameters ``idx`` (their
        marginal prior): the whitening of the MAP prior rows ``W·δp``."""
        idx = np.asarray(idx, dtype=int)
        if self.cov is None:
            return np.diag(1.0 / self.sigma[idx])
        L = np.linalg.cholesky(self.cov[np.ix_(idx, idx)])
        return np.linalg.inv(L)

    def information(self) -> np.ndarray:
        """(51, 51) prior information of every parameter."""
        if self.cov is None:
            return np.diag(1.0 / self.sigma**2)
        return np.linalg.inv(self.cov)

    #: how much wider than its tolerance a refitted parameter's prior is: a re-zero moves
    #: the zeros by whatever the jig gives, the data decide them
    REFIT_WIDTH = 10.0

    @staticmethod
    def from_calibration(params: object, free: list[str],
                         base: Priors | None = None) -> Priors:
        """Priors for a refit of a calibrated finger: its parameters at their calibrated
        values with the covariance it carries, except ``free`` (names), which get ``base``'s
        tolerances (default :meth:`default`) ×``REFIT_WIDTH``, independent of the rest.
        Parameters the calibration held at nominal keep ``base``'s tolerance.

        Raises
        ------
        InputError
            When the file carries no covariance (not written by ``spfinger calibrate``).
        """
        base = base or Priors.default()
        found = calibration_covariance(params)
        if found is None:
            raise InputError("the parameter file carries no covariance: --from needs a file "
                             "written by 'spfinger calibrate'", column="--from")
        names, C = found
        cov = np.diag(base.sigma**2)
        idx = [PARAM_NAMES.index(n) for n in names]
        cov[np.ix_(idx, idx)] = 0.5 * (C + C.T)
        sigma = np.sqrt(np.diag(cov))
        out = Priors(sigma, cov)
        return out.with_sigma({
            PARAM_NAMES.index(n): Priors.REFIT_WIDTH * float(base.sigma[PARAM_NAMES.index(n)])
            for n in free})

    @staticmethod
    def default() -> Priors:
        s: dict[str, float] = {}
        for v in VECTOR_NAMES:
            for c in "xyz":
                if v in ("P2", "P3"):
                    s[v + c] = 0.20               # palm rod ends: print + assembly
                else:                             # finger-side joint centres:
                    s[v + c] = 0.08 if c == "x" else 0.15  # across / in the print plane
        s.update({n: 0.10 for n in LENGTH_NAMES})           # rods, cut and fitted
        s["o1"] = math.radians(0.5)               # jig, abduction
        s["o2"] = s["o3"] = 0.25                  # jig + the palm-side z errors it absorbs
        s["abduction_ratio"] = 0.002              # 1:1 miter gears: near exact
        s.update(dict.fromkeys(AXIS_PARAM_NAMES, AXIS_TOLERANCE_RAD))   # pin holes
        return Priors(np.array([s[n] for n in PARAM_NAMES]))

    def with_axis_tolerance(self, sigma_rad: float) -> Priors:
        """These priors with every axis tilt's tolerance set to ``sigma_rad`` (the stated
        hole tolerance)."""
        return self.with_sigma({PARAM_NAMES.index(n): sigma_rad for n in AXIS_PARAM_NAMES})

    @staticmethod
    def load(path: str | os.PathLike[str]) -> Priors:
        """Defaults overridden by a JSON object ``{parameter name: sigma}``."""
        src = str(path)
        d = read_json(path)
        if not isinstance(d, dict):
            raise InputError("priors must be a JSON object {name: sigma}", source=src)
        s = Priors.default().sigma.copy()
        for k, v in d.items():
            if k not in PARAM_NAMES:
                raise InputError("unknown parameter name", source=src, column=k)
            if not is_real_number(v) or not v > 0:
                raise InputError("sigma must be a positive number", source=src, column=k,
                                 value=v)
            s[PARAM_NAMES.index(k)] = float(v)
        return Priors(s)


def calibration_covariance(params: object) -> tuple[list[str], np.ndarray] | None:
    """The covariance a calibrated parameter file carries (its ``covariance`` section):
    the parameter names it covers and their (k, k) block; None when the file has none."""
    cv = (getattr(params, "extra", {}) or {}).get("covariance")
    if not isinstance(cv, dict) or "names" not in cv or "matrix" not in cv:
        return None
    C = np.asarray(cv["matrix"], dtype=float)
    names = list(cv["names"])
    if C.ndim != 2 or C.shape[0] < len(names) or C.shape[1] < len(names):
        return None
    keep = [i for i, n in enumerate(names) if n in PARAM_NAMES]
    return [names[i] for i in keep], C[np.ix_(keep, keep)]


def refit_free(params: object, only: list[str]) -> list[str]:
    """The free set of a refit of a calibrated finger (``--from CAL.json --only ...``):
    every parameter the calibration estimated (its covariance's names), and ``only``."""
    found = calibration_covariance(params)
    calibrated = found[0] if found else []
    return [n for n in PARAM_NAMES if n in calibrated or n in only]


def held_readings(params: object) -> tuple[np.ndarray | None,
                                            tuple[float, np.ndarray] | None]:
    """The readings model a calibrated file carries, to hold in a refit (``--only``: the
    backlash and the Hall error are applied as identified, not fitted again): its
    ``backlash`` values (3,) and its ``hall`` (period, (sin, cos)), each None when the
    file has none."""
    from spfinger.kinematics.sections import Backlash, HallError, section_of

    bl = section_of(params, Backlash)
    hall = section_of(params, HallError)
    return (None if bl is None else bl.values.copy(),
            None if hall is None else (float(hall.period), np.array([hall.sin, hall.cos])))


def with_calibration_sigma(params: FingerParams, dataset: Dataset) -> Dataset:
    """A 3-D dataset that states no σ, given the σ the calibration in ``params`` used for
    its one 3-D device (a refit after a re-zero measures with the same device: its noise
    is known far better from the calibration's hundreds of residuals than from a few
    poses). Unchanged when the dataset has a σ, is a camera set, or the calibration had
    more than one device (which one is this?). The noise stage still checks the σ against
    the residuals and says where it came from."""
    if dataset.sigma is not None or dataset.kind != "3d":
        return dataset
    noise = (params.extra.get("calibration") or {}).get("noise") or []
    if len(noise) != 1 or not isinstance(noise[0], dict):
        return dataset
    sigma = noise[0].get("sigma")
    if not (isinstance(sigma, list) and len(sigma) in (1, 3)
            and all(is_real_number(v) and v > 0 for v in sigma)):
        return dataset
    s = np.tile(np.asarray(sigma, float), (len(dataset), 3 // len(sigma)))
    meta = {**dataset.meta, "sigma_from": "the calibration refitted"}
    return dataclasses.replace(dataset, sigma=s if len(sigma) == 3 else s[:, 0], meta=meta)
