"""The finger as a tree closed by rods: the same finger as the loop-closure model."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.kinematics import FingerModel
from spfinger.kinematics.sections import Marker
from spfinger.kinematics.tree import (
    BODY_NAMES,
    JOINT_NAMES,
    joint_values_from_motors,
    point_in_palm,
    poses_from_joint_values,
    tree_from_model,
)
from tests.conftest import box_samples, perturbed_params


def test_tree_fk_is_the_models_and_every_rod_holds_its_length(model):
    tree = tree_from_model(model)
    M = box_samples(model, 300, seed=4)
    poses = poses_from_joint_values(tree, joint_values_from_motors(model, M))
    tip = point_in_palm(poses, *tree.sites["fingertip"])
    assert np.abs(tip - model.tip_from_motors(M)).max() < 1e-10
    for rod in tree.rods:
        gap = np.linalg.norm(point_in_palm(poses, rod.body_a, rod.point_a)
                             - point_in_palm(poses, rod.body_b, rod.point_b), axis=1)
        assert np.abs(gap - rod.length).max() < 1e-10, rod.name


def test_a_wrong_joint_value_breaks_a_rod():
    """The rods are real constraints: move the crank off the model's β and loops 2 and 3
    open, the others stay closed."""
    model = FingerModel(perturbed_params())
    tree = tree_from_model(model)
    values = joint_values_from_motors(model, box_samples(model, 20, seed=1))
    values["beta"] = values["beta"] + 0.01
    poses = poses_from_joint_values(tree, values)
    gaps = {rod.name: np.abs(np.linalg.norm(point_in_palm(poses, rod.body_a, rod.point_a)
                                            - point_in_palm(poses, rod.body_b, rod.point_b),
                                            axis=1) - rod.length).max() for rod in tree.rods}
    assert gaps["l3"] > 1e-3 and gaps["l4"] > 1e-3
    assert gaps["l2"] < 1e-10 and gaps["l5"] < 1e-10


def test_tree_names_limits_and_marker():
    params = perturbed_params()
    params = params.replace(extra={**params.extra, "marker": Marker(
        np.array([0.0, -3.0, -2.0]), 0.1).to_dict()})
    model = FingerModel(params)
    tree = tree_from_model(model)
    assert tuple(b.name for b in tree.bodies) == BODY_NAMES
    assert set(tree.limits) == set(JOINT_NAMES)
    lo, hi = tree.limits["q2"]
    assert lo < 0.1 and hi > np.radians(80)       # the MCP's flexion range
    lo, hi = tree.limits["m2"]                     # slider travel m − o, mm
    lim, o = params.limits[1], params.offsets[1]
    assert lo == pytest.approx(lim[0] - o) and hi == pytest.approx(lim[1] - o)
    body, point = tree.sites["marker"]
    assert body == "distal"
    np.testing.assert_allclose(point, params.vectors["GI"] + [0.0, -3.0, -2.0])
    # the tilted axes are the model's
    np.testing.assert_allclose(tree.body("middle").axis, model.joint_axis("q3"))
    assert abs(tree.body("middle").axis[0] - 1.0) > 1e-6
