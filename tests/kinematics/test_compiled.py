"""The compiled one-pose fast path."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.kinematics import LoopClosureError
from spfinger.kinematics.compiled import CompiledFK, CompilerUnavailable
from tests.conftest import box_samples


@pytest.fixture(scope="module")
def compiled(perturbed_model, tmp_path_factory):
    import os

    os.environ["SPFINGER_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    try:
        return CompiledFK(perturbed_model)
    except CompilerUnavailable as exc:  # pragma: no cover - machines without cc
        pytest.skip(str(exc))


def test_compiled_matches_numpy(compiled, perturbed_model):
    for m in box_samples(perturbed_model, 50, seed=13):
        X, J = compiled.tip_and_jacobian(m)
        ev = perturbed_model.evaluate(m, motor_jacobian=True)
        np.testing.assert_allclose(X, ev.tip[0], atol=1e-10)
        np.testing.assert_allclose(J, ev.d_tip_d_motors[0], atol=1e-9)


def test_compiled_raises_on_open_loop(compiled):
    with pytest.raises(LoopClosureError, match="loop 1"):
        compiled.tip_and_jacobian([0.0, 40.0, 0.0])
