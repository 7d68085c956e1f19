"""`spfinger track` + `score` on videos spfinger's renderer did not make
(:mod:`tests.calib.other_renderer`: a supersampled polygon, optics blur, a real H.264
encoder, vignetting, clutter, a light bar hiding the prism beside a dark decoy, a cast
shadow, a textured background, a dark link touching the prism). The path is followed
perfectly, so the truth's metrics are those of the true pixels, and the tracker, with no
frame options, must land within 0.05 mm of them or refuse with its reason — never a wrong
number with exit 0."""

from __future__ import annotations

import json

import pytest

from spfinger.cli import main
from tests.calib.other_renderer import FPS, PX_PER_MM, SPEED, Look, render

pytest.importorskip("cv2")

KEYS = ("traj_max_mm", "path_max_mm", "start_end_mm")


def _truth_metrics(truth: dict) -> dict:
    from spfinger.planners.paths import paper_path
    from spfinger.workflows import score_camera_track

    meta = {"px_per_mm": PX_PER_MM, "px_per_mm_sigma": 0.0, "pixel_sigma": 0.0, "fps": FPS}
    m, _ = score_camera_track(truth["left_px"], paper_path("square", "flexion"), "flexion",
                              SPEED, meta, truth["rest"], truth["moving"])
    return m.to_dict()


def _track(tmp_path, look: Look):
    video = tmp_path / ("v.mp4" if look.crf else "v.avi")
    truth = render(video, look)
    out = tmp_path / "t.csv"
    rc = main(["track", str(video), "--plane", "flexion", "--path", "square", "--speed",
               str(SPEED), "--out", str(out)])
    return rc, truth, out


@pytest.mark.parametrize("name,look", [
    ("a prism turning 60°", Look(turn_deg=60)),
    ("H.264 at crf 30", Look(crf=30)),
    ("vignetting and clutter", Look(vignette=0.4, clutter=6)),
    ("a light bar hiding the prism for 10 frames beside a dark decoy",
     Look(occlude=range(100, 110), occluder_grey=230, distractor_px=(330, 245))),
])
def test_a_video_of_another_renderer_scores_as_its_truth(tmp_path, name, look):
    if look.crf is not None:
        pytest.importorskip("imageio_ffmpeg")
    rc, truth, out = _track(tmp_path, look)
    assert rc == 0, name
    meta = json.loads(out.with_suffix(".json").read_text())
    r0, r1 = meta["rest_frames"]
    assert r0 == truth["rest"][0] and abs(r1 - truth["rest"][1]) <= 2, (name, r0, r1)
    assert meta["moving_frames"] == truth["moving"], name
    if look.occlude is not None:
        assert set(range(100, 110)) <= set(meta["lost_frames"])
    score = out.with_name("s.json")
    assert main(["score", str(out), "--out", str(score)]) == 0
    got, want = json.loads(score.read_text()), _truth_metrics(truth)
    for key in KEYS:
        assert abs(got[key] - want[key]) <= 0.05, (name, key, got[key], want[key])


@pytest.mark.parametrize("name,look,says", [
    ("a cast shadow", Look(shadow_px=(4, 4)), "not a clean dark square"),
    ("a textured background", Look(texture=12), "structure at its scale"),
    ("a dark link touching the prism", Look(link_px=12), "no dark square"),
])
def test_a_video_the_tracker_cannot_measure_is_refused_with_its_reason(tmp_path, capsys, name,
                                                                       look, says):
    rc, _, out = _track(tmp_path, look)
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc == 1 and says in line, (name, line)
    assert not out.exists()
