"""The parameter file contract and its validation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spfinger.kinematics import (
    FingerModel,
    ParameterError,
    load_params,
    nominal_params,
    save_params,
)
from spfinger.kinematics.params import N_PARAMS, PARAM_NAMES, SCHEMA, params_from_dict


def test_round_trip_keeps_everything(tmp_path):
    p = nominal_params()
    d = p.to_dict()
    d["covariance"] = {"names": ["l2"], "matrix": [[0.01]]}
    d["registration"] = {"R": np.eye(3).tolist(), "t": [1.0, 2.0, 3.0]}
    src = tmp_path / "a.json"
    src.write_text(json.dumps(d))
    p2 = load_params(src)
    save_params(p2, tmp_path / "b.json")
    d2 = json.loads((tmp_path / "b.json").read_text())
    assert d2["covariance"] == d["covariance"]
    assert d2["schema"] == SCHEMA
    np.testing.assert_array_equal(load_params(tmp_path / "b.json").to_vector(), p.to_vector())
    np.testing.assert_array_equal(p2.registration.t, [1.0, 2.0, 3.0])


def test_vector_layout():
    p = nominal_params()
    v = p.to_vector()
    assert v.shape == (N_PARAMS,) == (len(PARAM_NAMES),)
    assert v[PARAM_NAMES.index("OAy")] == p.vectors["OA"][1]
    assert v[PARAM_NAMES.index("l4")] == p.lengths["l4"]
    v2 = v.copy()
    v2[PARAM_NAMES.index("o2")] = 0.5
    assert p.with_vector(v2).offsets[1] == 0.5
    with pytest.raises(ParameterError, match="shape"):
        p.with_vector(v[:-1])


def _bad(d, mutate):
    d = json.loads(json.dumps(d))
    mutate(d)
    return d


BAD_CASES = [
    ("missing vector", lambda d: d["geometry"].pop("OA"), "geometry.OA"),
    ("missing length", lambda d: d["geometry"].pop("l3"), "geometry.l3"),
    ("wrong shape", lambda d: d["geometry"].__setitem__("DF", [1.0, 2.0]), "shape"),
    ("NaN", lambda d: d["geometry"].__setitem__("GI", [0.0, float("nan"), 23.0]), "finite"),
    ("text value", lambda d: d["geometry"].__setitem__("l2", "long"), "geometry.l2"),
    ("negative rod", lambda d: d["geometry"].__setitem__("l5", -3.0), "positive"),
    ("missing motors", lambda d: d.pop("motors"), "motors"),
    ("bad limits", lambda d: d["motors"].__setitem__("limits", [[1, 0], [0, 1], [0, 1]]),
     "lo < hi"),
    ("bad schema", lambda d: d.__setitem__("schema", "other/9"), "schema"),
    ("bad branches", lambda d: d.__setitem__("branches", [1, 0, 1, 1]), "branches"),
    ("not a rotation", lambda d: d.__setitem__("registration", {"R": [[2, 0, 0], [0, 1, 0],
                                                                     [0, 0, 1]], "t": [0, 0, 0]}),
     "rotation"),
]


@pytest.mark.parametrize("name,mutate,needle", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_parameter_files(tmp_path, name, mutate, needle):
    d = _bad(nominal_params().to_dict(), mutate)
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(d))
    with pytest.raises(ParameterError) as exc:
        load_params(f)
    msg = str(exc.value)
    assert needle in msg and str(f) in msg and "\n" not in msg


def test_unreadable_and_malformed_json(tmp_path):
    with pytest.raises(ParameterError, match="cannot read"):
        load_params(tmp_path / "none.json")
    f = tmp_path / "x.json"
    f.write_text("{ not json")
    with pytest.raises(ParameterError, match="not valid JSON"):
        load_params(f)


def test_non_closing_geometry_is_a_parameter_error():
    d = nominal_params().to_dict()
    d["geometry"]["l3"] = 40.0      # rod far longer than anything the crank can reach
    with pytest.raises(ParameterError, match="does not close"):
        FingerModel(params_from_dict(d))


def test_yaml_is_read(tmp_path):
    import yaml

    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(nominal_params().to_dict()))
    np.testing.assert_array_equal(load_params(f).to_vector(), nominal_params().to_vector())


def test_saved_files_have_normal_permissions(tmp_path):
    import os
    import stat

    save_params(nominal_params(), tmp_path / "p.json")
    mode = stat.S_IMODE(os.stat(tmp_path / "p.json").st_mode)
    mask = os.umask(0)
    os.umask(mask)
    assert mode == 0o666 & ~mask
