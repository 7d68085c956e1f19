"""The simulated hand: its own FK against the descriptions the calibration uses."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from spfinger.hand import load_hand, sim_fingers
from spfinger.kinematics import InputError
from spfinger.kinematics.mechanism import Mechanism
from spfinger.sim.hand import SimFinger, draw_hand_truth, simulate_take

HANDS = Path(__file__).parents[2] / "datasets" / "hand"


@pytest.mark.parametrize("hand_file", ["hand.yaml", "variants.yaml"])
def test_the_simulators_tips_are_the_descriptions_at_the_truth(hand_file):
    """The simulator moves the paper's model (turned by a base hinge it reads as numbers);
    the calibration moves the description: at the hidden truth they must agree."""
    hand = load_hand(HANDS / hand_file)
    truth = draw_hand_truth(sim_fingers(hand), seed=5)
    take = simulate_take(truth, 200, sigma_mm=0.0, seed=2)
    for f in hand.fingers:
        M, P = take[f.name]
        assert M.shape == (200, f.mechanism.n_motors)
        lim = truth.params[f.name].limits
        R, t = truth.mounts[f.name]
        X = f.mechanism.mechanism.build(truth.params[f.name]).tip_from_motors(M)
        np.testing.assert_allclose((X @ R.T + t) @ truth.R_reg.T + truth.t_reg, P, atol=1e-9)
        # the truth is not the drawing, and the mount moved from the hand file's
        moved = truth.params[f.name].to_vector() - f.mechanism.params.to_vector()
        assert np.abs(moved).max() > 0.05
        assert 0 < np.linalg.norm(t - f.t) < 5.0
        if f.mechanism.n_motors == 3:   # the readings stay inside the (narrowed) limits
            assert (M >= lim[:, 0]).all() and (M <= lim[:, 1]).all()


def test_a_shape_the_simulator_has_no_fk_for_is_refused():
    hand = load_hand(HANDS / "hand.yaml")
    f = sim_fingers(hand)[0]
    bodies = copy.deepcopy(list(f.mechanism.bodies))
    bodies.append({"name": "nail", "parent": "distal", "origin": [0, 0, 0],
                   "joint": {"name": "q5", "type": "hinge", "axis": [1, 0, 0]}})
    odd = Mechanism("odd", tuple(bodies), f.mechanism.motors, f.mechanism.loops,
                    f.mechanism.fingertip)
    with pytest.raises(InputError, match="no FK for odd"):
        draw_hand_truth([SimFinger("odd", odd, f.nominal, f.R, f.t)])
