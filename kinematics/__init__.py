"""spfinger.kinematics: the parametric loop-closure model of the finger.

The bottom of spfinger's dependency graph: numpy only at import time (CasADi is imported
lazily by :mod:`spfinger.kinematics.symbolic` and :mod:`spfinger.kinematics.compiled`).

>>> from spfinger.kinematics import FingerModel, nominal_params
>>> model = FingerModel(nominal_params())
>>> model.tip_from_motors([0.0, 0.0, 0.0]).round(6)  # straight finger, mm
array([ 0.,  0., 93.])
"""

from __future__ import annotations

from importlib import resources

from spfinger.kinematics.errors import (
    InputError,
    LimitError,
    LoopClosureError,
    ParameterError,
    SpfingerError,
    UnreachableError,
)
from spfinger.kinematics.model import Evaluation, FingerModel
from spfinger.kinematics.params import (
    PARAM_NAMES,
    FingerParams,
    Registration,
    load_params,
    params_from_dict,
    save_params,
)

__all__ = [
    "PARAM_NAMES",
    "Evaluation",
    "FingerModel",
    "FingerParams",
    "InputError",
    "LimitError",
    "LoopClosureError",
    "ParameterError",
    "Registration",
    "SpfingerError",
    "UnreachableError",
    "load_params",
    "nominal_params",
    "nominal_params_path",
    "params_from_dict",
    "save_params",
]


def nominal_params_path() -> str:
    """Path of the shipped nominal parameter file."""
    return str(resources.files("spfinger.kinematics") / "data" / "nominal.json")


def nominal_params() -> FingerParams:
    """The shipped nominal finger (see :mod:`spfinger.kinematics.design`)."""
    return load_params(nominal_params_path())
