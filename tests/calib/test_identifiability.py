"""Identifiability from the data: gauges found, deterministic, and the bad-input errors."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.calib.errors import IdentifiabilityError, TooFewPosesError
from spfinger.calib.identifiability import analyse, choose
from spfinger.calib.problem import CalibrationProblem
from spfinger.kinematics import nominal_params
from spfinger.kinematics.params import PARAM_NAMES
from spfinger.sim.truth import draw_truth
from tests.calib.helpers import make_3d

NOM = nominal_params()
TRUTH = draw_truth(seed=32)


def test_gauges_are_found_from_the_data():
    ds, _ = make_3d(TRUTH, 60, 1)
    ident = analyse(CalibrationProblem(NOM, [ds]))
    free = {PARAM_NAMES[i] for i in np.flatnonzero(ident.free)}
    # P2z and o2 enter only as a sum, P3z and o3 likewise: never both identifiable
    assert not {"P2z", "o2"} <= free and not {"P3z", "o3"} <= free
    assert ident.rank < 41 and len(ident.null_directions) == 41 - ident.rank
    assert any("P2z" in d["combination"] or "o2" in d["combination"]
               for d in ident.null_directions)
    again = analyse(CalibrationProblem(NOM, [ds]))
    np.testing.assert_array_equal(ident.order, again.order)
    assert set(ident.observability) == {"O1", "O2", "O3", "O4", "O5"}


def test_too_few_poses_names_how_many():
    ds, _ = make_3d(TRUTH, 8, 2)
    with pytest.raises(TooFewPosesError) as exc:
        choose(CalibrationProblem(NOM, [ds]))
    assert exc.value.needed > 8
    assert f"at least {exc.value.needed} poses" in str(exc.value)


def test_degenerate_pose_set():
    ds, _ = make_3d(TRUTH, 60, 3)
    one = ds.subset(np.zeros(60, int))           # the same pose 60 times
    with pytest.raises(IdentifiabilityError, match="degenerate"):
        choose(CalibrationProblem(NOM, [one]))
    flat = ds.subset(np.arange(60))
    M = flat.motors.copy()
    M[:, 1:] = M[0, 1:]                          # only the abduction moves
    from dataclasses import replace

    with pytest.raises(IdentifiabilityError, match="degenerate"):
        choose(CalibrationProblem(NOM, [replace(flat, motors=M)]))
