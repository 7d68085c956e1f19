"""Putting filmed tracks into the path's frame: the prism ratio, the rest frames and a
calibrated camera rotation."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from spfinger.kinematics import InputError, nominal_params, save_params
from spfinger.planners.paths import paper_path
from spfinger.sim.measure import Camera
from spfinger.workflows import camera_rotation, track_in_path_frame


def _camera(misalignment):
    return Camera(plane="flexion", px_per_mm=100.0, misalignment_deg=misalignment,
                  origin_px=[1900.0, 1100.0], pixel_sigma=0.0)


def test_calibrated_rotation_straightens_an_askew_camera():
    path = paper_path("square", "flexion")
    pts = path.point_at(np.linspace(0, path.length, 200))
    cam = _camera([1.0, 0.3, 0.2])
    px = cam.project(pts)
    # the image plane turned Rz·Ry·Rx (extrinsic x, y, z), as the model px = c + k·S·R·X
    R = Rotation.from_euler("xyz", [1.0, 0.3, 0.2], degrees=True).as_matrix()
    straight = track_in_path_frame(px, path, "flexion", 100.0, rotation=R)
    np.testing.assert_allclose(straight[:, 1:], pts[:, 1:], atol=1e-9)
    # the paper's method (no rotation) turns the track by the camera's 1° about x
    askew = track_in_path_frame(px, path, "flexion", 100.0)
    err = np.linalg.norm(askew[:, 1:] - pts[:, 1:], axis=1).max()
    assert 0.2 < err < 0.6


def test_alignment_on_the_mean_of_the_rest_frames():
    path = paper_path("square", "flexion")
    cam = _camera([0.0, 0.0, 0.0])
    rng = np.random.default_rng(1)
    rest = np.repeat(path.waypoints[:1], 20, axis=0)
    px = cam.project(np.vstack([rest, path.point_at(np.linspace(0, path.length, 50))]))
    px_noisy = px + np.vstack([rng.normal(0, 3.0, (20, 2)), np.zeros((50, 2))])
    one = track_in_path_frame(px_noisy, path, "flexion", 100.0)
    mean = track_in_path_frame(px_noisy, path, "flexion", 100.0, ref_frames=20)
    exact = track_in_path_frame(px, path, "flexion", 100.0)
    shift_one = np.linalg.norm(one[-1] - exact[-1])
    shift_mean = np.linalg.norm(mean[-1] - exact[-1])
    assert shift_mean < shift_one / 2
    np.testing.assert_allclose(shift_mean, np.linalg.norm(px_noisy[:20].mean(0) - px[0]) / 100)


def test_camera_rotation_errors(tmp_path):
    p = nominal_params()
    f = tmp_path / "nocam.json"
    save_params(p, f)
    with pytest.raises(InputError, match=r"nocam\.json.*cameras.*no calibrated flexion"):
        camera_rotation(str(f), "flexion")
    d = json.loads(f.read_text())
    d["cameras"] = {"flexion": {"px_per_mm": 40.0, "R": [[1, 0, 0], [0, 2, 0], [0, 0, 1]]}}
    g = tmp_path / "bad.json"
    g.write_text(json.dumps(d))
    with pytest.raises(InputError, match=r"cameras\.flexion\.R.*not a rotation"):
        camera_rotation(str(g), "flexion")
    d["cameras"]["flexion"]["R"] = np.eye(3).tolist()
    g.write_text(json.dumps(d))
    np.testing.assert_array_equal(camera_rotation(str(g), "flexion"), np.eye(3))
