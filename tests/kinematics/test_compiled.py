"""The compiled fast paths: one pose with the parameters folded in, and the batch with the
parameters as inputs."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.kinematics import LoopClosureError
from spfinger.kinematics.compiled import BatchFK, CompiledFK, CompilerUnavailable
from tests.conftest import box_samples


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    # a cache of this module's own, so the libraries are built here, not found
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SPFINGER_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def compiled(perturbed_model, cache):
    try:
        return CompiledFK(perturbed_model)
    except CompilerUnavailable as exc:  # pragma: no cover - machines without cc
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def batch(perturbed_model, cache):
    try:
        return BatchFK(perturbed_model.branches)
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


def test_batch_matches_numpy_with_every_parameter_jacobian(batch, perturbed_model):
    # the perturbed finger tilts every axis: the tilts' columns are exercised too
    M = box_samples(perturbed_model, 200, seed=5)
    ev = perturbed_model.evaluate(M, motor_jacobian=True, param_jacobian=True)
    X, J, D = batch.tips_and_jacobians(perturbed_model.p, M)
    np.testing.assert_allclose(X, ev.tip, atol=1e-10)
    np.testing.assert_allclose(J, ev.d_tip_d_motors, atol=1e-9)
    np.testing.assert_allclose(D, ev.d_tip_d_params, atol=1e-9)
    np.testing.assert_array_equal(batch.tips(perturbed_model.p, M), X)


def test_batch_takes_the_parameters_as_inputs(batch, perturbed_model, nominal_model):
    # one library for every geometry of an assembly mode: the nominal finger through the
    # perturbed finger's library (both have the same mode)
    assert nominal_model.branches == perturbed_model.branches
    M = box_samples(nominal_model, 50, seed=6)
    np.testing.assert_allclose(batch.tips(nominal_model.p, M), nominal_model.tip_from_motors(M),
                               atol=1e-10)


def test_batch_is_nan_exactly_where_a_loop_cannot_close(batch, perturbed_model):
    lim = perturbed_model.params.limits
    rng = np.random.default_rng(8)
    # a box three times the motor range: many poses lock one loop or another
    mid, half = lim.mean(axis=1), 1.5 * (lim[:, 1] - lim[:, 0])
    M = mid + rng.uniform(-1, 1, (400, 3)) * half
    failed = perturbed_model.evaluate(M, on_fail="mask").failed_loop > 0
    assert 20 < failed.sum() < 380
    X = batch.tips(perturbed_model.p, M)
    np.testing.assert_array_equal(np.isnan(X).any(axis=1), failed)
    assert np.isnan(X[failed]).all() and np.isfinite(X[~failed]).all()


def test_compiled_paths_can_be_turned_off(perturbed_model, monkeypatch):
    monkeypatch.setenv("SPFINGER_COMPILE", "0")
    with pytest.raises(CompilerUnavailable, match="SPFINGER_COMPILE"):
        BatchFK(perturbed_model.branches)
    with pytest.raises(CompilerUnavailable, match="SPFINGER_COMPILE"):
        CompiledFK(perturbed_model)


def test_a_first_use_that_will_compile_is_known_beforehand(perturbed_model, monkeypatch,
                                                           tmp_path):
    from spfinger.kinematics import compiled

    monkeypatch.setenv("SPFINGER_CACHE", str(tmp_path))
    monkeypatch.setattr(compiled, "_BATCH", {})
    branches = perturbed_model.branches
    try:
        compiled.c_compiler()
    except CompilerUnavailable as exc:  # pragma: no cover - machines without cc
        pytest.skip(str(exc))
    assert compiled.batch_fk_compiles(branches)          # an empty cache: it will
    compiled.batch_fk(branches)
    assert not compiled.batch_fk_compiles(branches)      # loaded in this process
    monkeypatch.setattr(compiled, "_BATCH", {})
    assert not compiled.batch_fk_compiles(branches)      # in the cache
    monkeypatch.setenv("SPFINGER_CACHE", str(tmp_path / "other"))
    monkeypatch.setenv("SPFINGER_COMPILE", "0")
    assert not compiled.batch_fk_compiles(branches)      # turned off: nothing compiles
