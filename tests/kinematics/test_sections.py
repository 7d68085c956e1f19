"""The parameter file's optional sections: one owner each, round trip, one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spfinger.kinematics import load_params, nominal_params, save_params
from spfinger.kinematics.errors import ParameterError
from spfinger.kinematics.sections import (
    SECTIONS,
    Backlash,
    Cameras,
    DriveModel,
    HallError,
    section_of,
)

GOOD = {
    "backlash": {"values": [0.002, 0.03, 0.04], "std": [1e-4, 1e-3, 1e-3],
                 "identified_from": "both approach sides"},
    "hall": {"period": 0.19634954084936207, "sin": 0.001, "cos": -0.0005, "std": [1e-5, 1e-5]},
    "drives": {"tau_s": [0.06, 0.015, 0.015], "velocity_gain": [0.9, 0.99, 0.99],
               "delay_periods": [1, 0, 0], "identified_from": "test"},
    "cameras": {"flexion": {"px_per_mm": 40.0, "R": np.eye(3).tolist(),
                            "origin_px": [320.0, 240.0]}},
}


@pytest.mark.parametrize("key", sorted(GOOD))
def test_round_trip_keeps_every_key(key):
    cls = SECTIONS[key]
    once = cls.from_dict(GOOD[key]).to_dict()
    assert cls.from_dict(once).to_dict() == once
    for k in GOOD[key]:
        assert k in once or key == "cameras"


BAD = [
    ("backlash", {"values": [0.1, 0.2]}, "backlash.values"),
    ("backlash", {"values": [0.1, "x", 0.2]}, "backlash.values"),
    ("backlash", {"values": [0.1, -0.2, 0.2]}, "backlash.values"),
    ("backlash", [0.1, 0.2, 0.3], "backlash"),
    ("hall", {"period": 0, "sin": 0, "cos": 0}, "hall.period"),
    ("hall", {"period": 0.2, "sin": "a", "cos": 0}, "hall.sin"),
    ("drives", {"tau_s": [0.1, 0.1, 0.1], "velocity_gain": [1, 0, 1]}, "drives.velocity_gain"),
    ("drives", {"tau_s": [0.1, 0.1, 0.1], "velocity_gain": [1, 1, 1],
                "delay_periods": [0.5, 0, 0]}, "drives.delay_periods"),
    ("cameras", {"sagittal": {}}, "cameras.sagittal"),
    ("cameras", {"flexion": {"px_per_mm": 40, "R": [[1, 0], [0, 1]]}}, "cameras.flexion"),
]


@pytest.mark.parametrize("key,entry,needle", BAD)
def test_malformed_section_refused_on_load(tmp_path, key, entry, needle):
    f = tmp_path / "p.json"
    save_params(nominal_params(), f)
    d = json.loads(f.read_text())
    d[key] = entry
    f.write_text(json.dumps(d))
    with pytest.raises(ParameterError) as exc:
        load_params(f)
    msg = str(exc.value)
    assert "p.json" in msg and needle in msg and "\n" not in msg


def test_files_without_sections_mean_what_they_meant():
    p = nominal_params()
    for cls in (Backlash, HallError, DriveModel, Cameras):
        assert section_of(p, cls) is None


def test_a_calibrated_file_is_read_back_by_every_owner(tmp_path):
    """What the calibration writes, the owners accept (one serialiser, one parser)."""
    from spfinger.calib.datasets import load_dataset
    from spfinger.calib.pipeline import CalibrationOptions, calibrate
    from spfinger.datasets import shipped_dataset

    p0 = nominal_params()
    ds = load_dataset(shipped_dataset("static_3d.csv"), limits=p0.limits)
    cam = load_dataset(shipped_dataset("flexion_static.csv"), limits=p0.limits)
    result = calibrate([ds, cam], p0, CalibrationOptions(folds=0, hall_period=0.19634954))
    f = tmp_path / "cal.json"
    save_params(result.params, f)
    back = load_params(f)
    assert isinstance(section_of(back, Backlash), Backlash)
    assert isinstance(section_of(back, HallError), HallError)
    cams = section_of(back, Cameras)
    assert isinstance(cams, Cameras) and cams.rotation("flexion").shape == (3, 3)


def test_axes_section_round_trip_schema_and_the_parameter_vector(tmp_path):
    from spfinger.kinematics import FingerModel
    from spfinger.kinematics.params import SCHEMA, SCHEMA_TILTED
    from spfinger.kinematics.sections import Axes, section_of

    p = nominal_params()
    # a file without the section means what it always meant
    save_params(p, tmp_path / "plain.json")
    assert json.loads((tmp_path / "plain.json").read_text())["schema"] == SCHEMA
    zero = p.replace(extra={**p.extra, "axes": {"q3": [0.0, 0.0]}})
    FingerModel(zero)                                   # all drawn: accepted, schema /1
    assert zero.to_dict()["schema"] == SCHEMA
    tilted = p.replace(extra={**p.extra, "axes": {"units": "rad", "q2": [0.01, -0.005],
                                                  "beta": [0.0, 0.02]}})
    save_params(tilted, tmp_path / "t.json")
    d = json.loads((tmp_path / "t.json").read_text())
    assert d["schema"] == SCHEMA_TILTED             # older readers refuse, not drop, it
    back = section_of(load_params(tmp_path / "t.json"), Axes)
    assert back is not None and back.tilted
    np.testing.assert_array_equal(back.angles[1], [0.01, -0.005])
    np.testing.assert_array_equal(back.angles[0], [0.0, 0.0])          # q1 left out
    assert back.tilt_of("beta") == pytest.approx(0.02)
    # the tilts are the parameter vector's last ten entries, and come back from it
    from spfinger.kinematics.params import PARAM_NAMES, TILT_INDEX

    v = load_params(tmp_path / "t.json").to_vector()
    assert v[PARAM_NAMES.index("tilt_q2_a")] == 0.01
    assert v[PARAM_NAMES.index("tilt_beta_b")] == 0.02
    assert np.count_nonzero(v[TILT_INDEX:]) == 3
    v[PARAM_NAMES.index("tilt_q4_b")] = -0.003
    moved = tilted.with_vector(v)
    assert section_of(moved, Axes).angles[4, 1] == -0.003
    assert FingerModel(moved).tilted
    # an untilted vector on a file without the section adds none (schema /1 stays)
    assert "axes" not in p.with_vector(p.to_vector()).extra


@pytest.mark.parametrize("entry, needle", [
    ({"q2": [0.5, 0.0]}, "axes.q2"),
    ({"q2": [0.01]}, "axes.q2"),
    ({"q2": ["a", 0.0]}, "axes.q2"),
    ({"units": "deg", "q2": [1.0, 0.0]}, "axes.units"),
])
def test_a_bad_axes_section_is_refused_on_load(tmp_path, entry, needle):
    p = nominal_params()
    d = p.to_dict()
    d["axes"] = entry
    f = tmp_path / "p.json"
    f.write_text(json.dumps(d))
    with pytest.raises(ParameterError, match=needle.replace(".", r"\.")):
        load_params(f)
