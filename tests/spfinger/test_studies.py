"""Studies on the two backends: the CAN driver over the synchronous bus runs the same
physics on the same numbers as the bare simulator (the same start cycle, the Hall noise
drawn once a period however often either side reads, commands in whole counts on both),
so a study's readings and tables agree exactly."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.sim.truth import default_truth
from spfinger.studies import Backend, run_path_study


@pytest.mark.parametrize("plane, path, planner", [("flexion", "circle", "follow"),
                                                   ("abduction", "step", "paper")])
def test_can_study_matches_the_bare_simulator(plane, path, planner):
    truth = default_truth()
    bare, can = (run_path_study(truth, path, plane, trials=1, backend=Backend(kind),
                                truth=truth, planner=planner) for kind in ("sim", "can"))
    a, c = bare.trials[0].log.arrays(), can.trials[0].log.arrays()
    # the same cycles on the same clock, the same readings to the last count
    np.testing.assert_allclose(a["t"], c["t"], atol=1e-9)
    np.testing.assert_array_equal(a["encoders"], c["encoders"])
    # the paper's metrics of the true fingertip (what Tables I-III hold)
    for key in ("traj_max_mm", "path_max_mm", "start_end_mm"):
        b, k = bare.scores[0]["true"][key], can.scores[0]["true"][key]
        assert (b is None) == (k is None)
        if b is not None:
            assert k == pytest.approx(b, abs=1e-9), key
