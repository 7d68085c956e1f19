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

import math
import os
from dataclasses import dataclass

import numpy as np

from spfinger.kinematics.errors import InputError
from spfinger.kinematics.fileio import read_json
from spfinger.kinematics.params import LENGTH_NAMES, PARAM_NAMES, VECTOR_NAMES, is_real_number

__all__ = ["Priors"]


@dataclass(frozen=True)
class Priors:
    """1-σ tolerances of each parameter around its nominal value.

    Attributes
    ----------
    sigma : (41,) in the parameter's unit (mm, rad, 1), in PARAM_NAMES order.
    """

    sigma: np.ndarray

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
        return Priors(np.array([s[n] for n in PARAM_NAMES]))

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
