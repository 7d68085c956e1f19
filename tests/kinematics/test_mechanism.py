"""The finger described as data: the shipped description equals the loop-closure model;
a variant or a thumb is a new file, no code."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from spfinger.kinematics import FingerModel, ParameterError, nominal_params
from spfinger.kinematics.mechanism import load_mechanism, paper_finger_path
from spfinger.kinematics.params import PARAM_NAMES
from tests.conftest import box_samples, perturbed_params, tilted

HANDS = Path(__file__).parents[2] / "datasets" / "hand"
JOINT_COLUMNS = {"q1": 0, "q2": 1, "q3": 2, "q4": 3, "beta": 4}


@pytest.mark.parametrize("which", ["nominal", "perturbed"])
def test_the_shipped_description_is_the_model_over_10000_poses(which):
    params = nominal_params() if which == "nominal" else perturbed_params()
    model = FingerModel(params)
    bound = load_mechanism().build(params)
    assert bound.branches == tuple(model.branches)
    M = box_samples(model, 10_000, seed=3)
    np.testing.assert_allclose(bound.tip_from_motors(M), model.tip_from_motors(M), atol=1e-10)
    q = bound.joints_from_motors(M)
    ref = model.joints_from_motors(M)
    for name, col in JOINT_COLUMNS.items():
        np.testing.assert_allclose(q[name], ref[:, col], atol=1e-12)
    np.testing.assert_allclose(q["s2"], M[:, 1] - params.offsets[1])
    # the motion Jacobian by the description's own tangents, against the model's
    np.testing.assert_allclose(bound.jacobian_tip_motors(M), model.jacobian_tip_motors(M),
                               atol=1e-10)


def test_the_descriptions_parameter_jacobian_is_the_models_over_10000_poses():
    """∂X/∂p over all 51 entries (vectors, rods, zeros, ratio, axis tilts) of a finger with
    every axis tilted, from the description's tangents, against the model's own."""
    params = tilted(perturbed_params(), deg=2.0)
    model = FingerModel(params)
    M = box_samples(model, 10_000, seed=5)
    D = load_mechanism().build(params).jacobian_tip_params(M)
    assert D.shape == (len(M), 3, 51) and len(M) >= 10_000
    np.testing.assert_allclose(D, model.jacobian_tip_params(M), atol=1e-11)
    cols = [0, 40, 50]
    np.testing.assert_allclose(load_mechanism().build(params).jacobian_tip_params(M[:3], cols),
                               D[:3, :, cols], atol=1e-14)


@pytest.mark.parametrize("path", [
    paper_finger_path().replace("paper_finger", "thumb"),
    str(HANDS / "thumb_side.mechanism.json"),     # points that sum names and numbers
    str(HANDS / "two_dof.mechanism.json"),
])
def test_a_described_fingers_parameter_jacobian_is_its_fk_differenced(path):
    thumb = load_mechanism(path)
    params = tilted(perturbed_params())
    M = box_samples(FingerModel(params), 3, seed=7)[:3]
    n = len(thumb.motors)
    m = np.column_stack([[0.4, -0.2, 0.7], M])[:, 4 - n:] if n != 2 else M[:, 1:]
    v, h = params.to_vector(), 1e-6
    fd = np.stack([(thumb.build(params.with_vector(v + h * e)).tip_from_motors(m)
                    - thumb.build(params.with_vector(v - h * e)).tip_from_motors(m)) / (2 * h)
                   for e in np.eye(len(v))], axis=-1)
    D = thumb.build(params).jacobian_tip_params(m)
    np.testing.assert_allclose(D, fd, atol=2e-6)
    # the thumb's base rotation carries every column: not the finger's ∂X/∂p
    if n == 4:
        assert np.abs(D - FingerModel(params).jacobian_tip_params(M)).max() > 1.0
    else:       # without abduction: o1 and the ratio move nothing
        assert np.abs(D[:, :, [PARAM_NAMES.index("o1"), PARAM_NAMES.index("abduction_ratio")]]
                      ).max() == 0


def _write(tmp_path, d, name="m.json"):
    path = tmp_path / name
    path.write_text(json.dumps(d))
    return path


def test_a_finger_without_abduction_is_a_file(tmp_path):
    d = json.loads(open(paper_finger_path()).read())
    d["bodies"] = [b for b in d["bodies"] if b["name"] != "abduction"]
    for b in d["bodies"]:
        if b.get("parent") == "abduction":
            b["parent"] = "palm"
    d["motors"] = [m for m in d["motors"] if m["name"] != "m1"]
    params = perturbed_params()
    two = load_mechanism(_write(tmp_path, d)).build(params)
    assert two.n_motors == 2
    M = box_samples(FingerModel(params), 500, seed=1)
    M[:, 0] = params.offsets[0]            # the 3-DoF finger with its abduction at zero
    np.testing.assert_allclose(two.tip_from_motors(M[:, 1:]),
                               FingerModel(params).tip_from_motors(M), atol=1e-10)
    with pytest.raises(Exception, match=r"shape \(2,\)"):
        two.tip_from_motors(M)


def test_the_thumb_is_the_finger_on_a_turning_base():
    """Written from the description alone: the thumb's tip is the finger's, turned by q0
    about the palm's z (the base's origin at the palm's)."""
    thumb = load_mechanism(paper_finger_path().replace("paper_finger", "thumb"))
    params = perturbed_params()
    bound = thumb.build(params)
    assert bound.n_motors == 4
    rng = np.random.default_rng(4)
    M = box_samples(FingerModel(params), 300, seed=2)
    q0 = rng.uniform(-0.8, 0.8, len(M))
    tip = bound.tip_from_motors(np.column_stack([q0, M]))
    finger = FingerModel(params).tip_from_motors(M)
    c, s = np.cos(q0), np.sin(q0)
    turned = np.column_stack([c * finger[:, 0] - s * finger[:, 1],
                              s * finger[:, 0] + c * finger[:, 1], finger[:, 2]])
    np.testing.assert_allclose(tip, turned, atol=1e-10)
    # its Jacobian (4 motors) against central differences of its FK
    m = np.array([0.3, *M[20]])
    h = 1e-6
    fd = np.stack([(bound.tip_from_motors(m + h * e) - bound.tip_from_motors(m - h * e))
                   / (2 * h) for e in np.eye(4)], axis=1)
    np.testing.assert_allclose(bound.jacobian_tip_motors(m), fd, atol=1e-6)


@pytest.mark.parametrize("edit, key", [
    (lambda d: d.pop("schema"), "schema"),
    (lambda d: d["bodies"][2].update(name="abduction"), "bodies[2].name"),
    (lambda d: d["bodies"][3].update(parent="distal"), "bodies[3].parent"),
    (lambda d: d["loops"].pop(), "loops"),
    (lambda d: d["loops"][0]["point"].update(body="crank"), "loops[0].point.body"),
    (lambda d: d["motors"][0].update(kind="hydraulic"), "motors[0].kind"),
    (lambda d: d["bodies"][4]["joint"].update(axis=[0, 0, 0]), "bodies[4].joint.axis"),
])
def test_a_bad_description_names_its_key(tmp_path, edit, key):
    d = json.loads(open(paper_finger_path()).read())
    edit(d)
    with pytest.raises(ParameterError) as exc:
        load_mechanism(_write(tmp_path, d))
    assert exc.value.column == key


def test_unknown_geometry_names_and_bad_values_are_refused(tmp_path):
    d = json.loads(open(paper_finger_path()).read())
    bad = copy.deepcopy(d)
    bad["loops"][2]["other"]["at"] = "AX"
    with pytest.raises(ParameterError, match="not a vector") as exc:
        load_mechanism(_write(tmp_path, bad)).build(nominal_params())
    assert exc.value.column == "loops[2].other.at"
    bad = copy.deepcopy(d)
    bad["loops"][1]["length"] = "l9"
    with pytest.raises(ParameterError, match="not a length"):
        load_mechanism(_write(tmp_path, bad)).build(nominal_params())
