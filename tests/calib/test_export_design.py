"""Export round trips (JSON, YAML, C compiled with gcc) and pose design."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from spfinger.calib.design import DOptimal, PathVariance, TaskPath, design_poses, information_logdet
from spfinger.calib.export import c_header, export_params
from spfinger.kinematics import FingerModel, load_params
from spfinger.kinematics.params import N_PARAMS, SCHEMA_TILTED, TILT_INDEX
from spfinger.sim.truth import draw_truth
from tests.conftest import box_samples, tilted

PARAMS = draw_truth(seed=33).replace(registration=None)   # a non-planar finger


TILTED = tilted(PARAMS)


@pytest.mark.parametrize("fmt,suffix", [("json", ".json"), ("yaml", ".yaml")])
@pytest.mark.parametrize("tilted", [False, True])
def test_export_load_identical_fk(tmp_path, fmt, suffix, tilted):
    f = tmp_path / f"p{suffix}"
    params = TILTED if tilted else PARAMS
    export_params(params, fmt, f)
    if tilted:
        assert load_params(f).to_dict()["schema"] == SCHEMA_TILTED
    a, b = FingerModel(params), FingerModel(load_params(f))
    M = box_samples(a, 100)
    np.testing.assert_array_equal(a.tip_from_motors(M), b.tip_from_motors(M))


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
@pytest.mark.parametrize("tilted", [False, True])
def test_c_header_against_python(tmp_path, tilted):
    params = TILTED if tilted else PARAMS
    h = tmp_path / "spfinger_params.h"
    export_params(params, "c", h)
    model = FingerModel(params)
    M = box_samples(model, 60, seed=4)
    main = tmp_path / "main.c"
    main.write_text(
        '#include <stdio.h>\n#include "spfinger_params.h"\n'
        "int main(void){ float m[3], X[3], J[9];\n"
        '  while (scanf("%f %f %f", &m[0], &m[1], &m[2]) == 3) {\n'
        "    int rc = spfinger_fk_jac_f(m, X, J);\n"
        '    printf("%d %.9g %.9g %.9g %.9g %.9g\\n", rc, X[0], X[1], X[2], J[0], J[4]); }\n'
        "  return 0; }\n")
    other = tmp_path / "other.c"   # a second translation unit: the header must link twice
    other.write_text('#include "spfinger_params.h"\n'
                     "float first(void){return spfinger_params[0];}\n")
    exe = tmp_path / "fk"
    subprocess.run(["gcc", "-O2", "-std=c99", "-Wall", "-Werror", "-Wno-unused-function",
                    "-Wno-unused-parameter", "-o", str(exe), str(main), str(other), "-lm"],
                   check=True, capture_output=True)
    out = subprocess.run([str(exe)], input="\n".join(" ".join(repr(float(v)) for v in m)
                                                     for m in M),
                         capture_output=True, text=True, check=True).stdout.split("\n")
    vals = np.array([[float(v) for v in line.split()] for line in out if line.strip()])
    assert np.all(vals[:, 0] == 0)
    # the inputs themselves are rounded to float on the way in: compare at those inputs
    Mf = M.astype(np.float32).astype(float)
    ev = model.evaluate(Mf, motor_jacobian=True)
    # float rounding: ~0.2e-4 mm drawn, ~2e-4 mm tilted (each turn about a tilted axis is
    # three matrix products more); the target for the controller is 1e-3 mm
    assert np.max(np.abs(vals[:, 1:4] - ev.tip)) <= (1e-3 if tilted else 1e-4)
    if tilted:   # and the tilts matter here: the drawn axes' FK is millimetres away
        drawn = FingerModel(params.with_vector(np.r_[params.to_vector()[:TILT_INDEX],
                                                     np.zeros(N_PARAMS - TILT_INDEX)]))
        assert np.max(np.abs(vals[:, 1:4] - drawn.tip_from_motors(Mf))) > 0.3
    np.testing.assert_allclose(vals[:, 4], ev.d_tip_d_motors[:, 0, 0], atol=1e-3)
    # a triple that cannot close reports it
    bad = subprocess.run([str(exe)], input="0 60 0", capture_output=True, text=True).stdout
    assert bad.split()[0] != "0"


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_c_header_carries_backlash_and_drives(tmp_path):
    extra = {"backlash": {"values": [0.0104, 0.02, 0.018]},
             "hall": {"period": 0.19635, "sin": 0.0016, "cos": 0.0002},
             "drives": {"tau_s": [0.06, 0.015, 0.016], "velocity_gain": [0.9, 0.99, 0.98],
                        "delay_periods": [0, 1, 0]}}
    h = tmp_path / "spfinger_params.h"
    export_params(PARAMS.replace(extra=extra), "c", h)
    main = tmp_path / "main.c"
    main.write_text('#include <stdio.h>\n#include "spfinger_params.h"\n'
                    "int main(void){ printf(\"%g %g %g %g %d\\n\", SPFINGER_M1_BACKLASH, "
                    "SPFINGER_M3_TAU_S, SPFINGER_M1_VELOCITY_GAIN, SPFINGER_M3_VELOCITY_GAIN, "
                    "SPFINGER_M2_DELAY_PERIODS); printf(\"%g\\n\", SPFINGER_M1_HALL_SIN); "
                    "return 0; }\n")
    exe = tmp_path / "k"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", "-Wno-unused-function",
                    "-Wno-unused-parameter", "-o", str(exe), str(main), "-lm"],
                   check=True, capture_output=True)
    vals = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
    np.testing.assert_allclose([float(v) for v in vals], [0.0104, 0.016, 0.9, 0.98, 1, 0.0016],
                               rtol=1e-6)
    assert "SPFINGER_HAS_DRIVES" not in c_header(PARAMS)


def test_pose_design_beats_random_and_stays_inside():
    d = design_poses(PARAMS, 25, candidates=1500, seed=1)
    lim = PARAMS.limits
    assert np.all((d.motors >= lim[:, 0]) & (d.motors <= lim[:, 1]))
    assert d.value > d.value_random + 5.0 and d.criterion == "D-optimal"
    again = design_poses(PARAMS, 25, candidates=1500, seed=1)
    np.testing.assert_array_equal(d.motors, again.motors)
    assert np.isfinite(information_logdet(np.zeros((1, 3, N_PARAMS + 6)), __import__(
        "spfinger.calib.priors", fromlist=["Priors"]).Priors.default()))


def test_path_variance_gain_is_the_exact_drop_and_the_design_targets_the_path():
    from spfinger.calib.design import _pose_jacobians, _prior_info
    from spfinger.calib.priors import Priors
    from spfinger.kinematics import FingerModel

    model = FingerModel(PARAMS)
    # a short flexion stroke (motors by IK of points along a line in the x = 0 plane)
    tips = np.stack([np.zeros(20), np.linspace(-65, -55, 20), np.full(20, 30.0)], 1)
    task = [TaskPath(model.motors_from_tip(tips), np.array([[0, 1.0, 0], [0, 0, 1.0]]))]
    crit = PathVariance(model, task)
    prior = _prior_info(Priors.default())
    rng = np.random.default_rng(0)
    lim = PARAMS.limits
    C = lim[:, 0] + (0.1 + 0.8 * rng.random((5, 3))) * (lim[:, 1] - lim[:, 0])
    Jc = _pose_jacobians(model, C, 0.1)
    info = prior + Jc[0].T @ Jc[0]
    g = crit.gains(info, Jc)
    for i in range(5):
        exact = crit.value(info + Jc[i].T @ Jc[i]) - crit.value(info)
        # (a candidate that adds next to nothing: its exact drop is a difference of two
        # values at rounding level, ~1e-11 of them)
        assert g[i] == pytest.approx(exact, rel=1e-6, abs=1e-11)
    # D-optimal gains are exact too (log det of the updated information)
    gd = DOptimal().gains(info, Jc)
    ld = np.linalg.slogdet(info)[1]
    # (slogdet of the ill-conditioned information itself carries ~1e-7 of rounding)
    assert gd[2] == pytest.approx(np.linalg.slogdet(info + Jc[2].T @ Jc[2])[1] - ld, rel=1e-6)
    # designed for the stroke, 12 poses predict it better than D-optimal and random ones
    pv = design_poses(PARAMS, 12, candidates=800, seed=2, criterion=crit)
    dopt = design_poses(PARAMS, 12, candidates=800, seed=2)
    J_pv, J_d = _pose_jacobians(model, pv.motors, 0.1), _pose_jacobians(model, dopt.motors, 0.1)
    var_pv = -crit.value(prior + np.einsum("nij,nik->jk", J_pv, J_pv))
    var_d = -crit.value(prior + np.einsum("nij,nik->jk", J_d, J_d))
    assert var_pv < 0.9 * var_d and pv.value > pv.value_random
    assert pv.criterion == "path variance"
    with pytest.raises(ValueError):
        PathVariance(model, [])
