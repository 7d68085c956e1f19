"""Studies on the two backends: the CAN driver over the synchronous bus runs the same
physics as the bare simulator, so a study's tables agree (the CAN path quantises its
commands to counts, which is all that may differ)."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.drivers.units import FINGER_UNITS
from spfinger.sim.truth import default_truth
from spfinger.studies import Backend, run_path_study


@pytest.mark.parametrize("plane, path", [("flexion", "circle"), ("abduction", "step")])
def test_can_study_matches_the_bare_simulator(plane, path):
    truth = default_truth()
    bare = run_path_study(truth, path, plane, trials=1, backend=Backend("sim"), truth=truth)
    can = run_path_study(truth, path, plane, trials=1, backend=Backend("can"), truth=truth)
    a, c = bare.trials[0].log.arrays(), can.trials[0].log.arrays()
    # the same cycles on the same clock (the driver's start cycle is the bare one's too)
    assert len(a["t"]) == len(c["t"])
    np.testing.assert_allclose(a["t"], c["t"], atol=1e-9)
    # readings within a count or two: the same Hall noise, drawn once a period however
    # often either side reads, and commands that differ by their rounding to counts
    counts = np.abs(a["encoders"] - c["encoders"]) / [u.resolution for u in FINGER_UNITS]
    assert counts.max() <= 2.0 + 1e-6
    # the paper's metrics of the true fingertip (what Tables I-III hold)
    for key in ("traj_max_mm", "path_max_mm", "start_end_mm"):
        b, k = bare.scores[0]["true"][key], can.scores[0]["true"][key]
        assert (b is None) == (k is None)
        if b is not None:
            assert k == pytest.approx(b, abs=0.01), key
