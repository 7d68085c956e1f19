"""URDF and MJCF of a calibrated, tilted finger, loaded by the engines that use them:
MuJoCo solves the loops itself; yourdfpy computes the tree's FK."""

from __future__ import annotations

import math
import re
import subprocess
import sys

import mujoco
import numpy as np
import pytest
import yaml
import yourdfpy

from spfinger.calib.export import export_params, loops_path
from spfinger.calib.robot_files import mimic_coupling, mjcf_qpos
from spfinger.kinematics import FingerModel, save_params
from spfinger.kinematics.sections import Marker
from spfinger.kinematics.tree import joint_values_from_motors
from spfinger.sim.truth import draw_truth
from tests.conftest import box_samples, tilted


def _finger():
    """A drawn truth, every joint axis tilted 1°, with a marker 4 mm off the tip."""
    params = tilted(draw_truth(seed=33).replace(registration=None), 1.0, seed=3)
    return params.replace(extra={**params.extra, "marker": Marker(
        np.array([0.0, -4.0, -1.0]), 0.1).to_dict()})


PARAMS = _finger()
MODEL = FingerModel(PARAMS)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("robot")
    export_params(PARAMS, "urdf", d / "finger.urdf", source="cal.json")
    export_params(PARAMS, "urdf", d / "mimic.urdf", mimic=True)
    export_params(PARAMS, "mjcf", d / "finger.xml")
    return d


def _cfg(urdf, values, i):
    return {j: float(values[j][i]) * (1e-3 if j in ("m2", "m3") else 1.0)
            for j in urdf.actuated_joint_names}


def test_urdf_tree_fk_in_yourdfpy_is_spfingers_tip_and_marker(exported):
    urdf = yourdfpy.URDF.load(str(exported / "finger.urdf"), load_meshes=False)
    assert set(urdf.actuated_joint_names) == {"q1", "q2", "beta", "q3", "q4", "m2", "m3"}
    M = box_samples(MODEL, 60, seed=2)
    values = joint_values_from_motors(MODEL, M)
    tip = MODEL.tip_from_motors(M)
    marker = FingerModel(PARAMS.replace(vectors={
        **PARAMS.vectors, "GI": PARAMS.vectors["GI"] + [0.0, -4.0, -1.0]})).tip_from_motors(M)
    for i in range(len(M)):
        urdf.update_cfg(_cfg(urdf, values, i))
        got = urdf.get_transform("fingertip", "palm")[:3, 3] * 1e3
        assert np.linalg.norm(got - tip[i]) < 1e-6
        got = urdf.get_transform("marker", "palm")[:3, 3] * 1e3
        assert np.linalg.norm(got - marker[i]) < 1e-6


def test_loop_file_frame_pairs_hold_the_rod_lengths_in_yourdfpy(exported):
    urdf = yourdfpy.URDF.load(str(exported / "finger.urdf"), load_meshes=False)
    loops = yaml.safe_load(loops_path(exported / "finger.urdf").read_text())
    assert loops["schema"] == "spfinger.loops/1" and loops["urdf"] == "finger.urdf"
    assert [lp["name"] for lp in loops["loops"]] == ["l2", "l3", "l4", "l5"]
    M = box_samples(MODEL, 20, seed=5)
    values = joint_values_from_motors(MODEL, M)
    for i in range(len(M)):
        urdf.update_cfg(_cfg(urdf, values, i))
        for lp in loops["loops"]:
            a = urdf.get_transform(lp["frame_a"], "palm")[:3, 3]
            b = urdf.get_transform(lp["frame_b"], "palm")[:3, 3]
            assert abs(np.linalg.norm(a - b) - lp["length"]) < 1e-12
    # ... and they are constraints: a wrong q3 opens l4 (and only l4 and l5)
    urdf.update_cfg({**_cfg(urdf, values, 0), "q3": float(values["q3"][0]) + 0.02})
    gap = {lp["name"]: abs(np.linalg.norm(urdf.get_transform(lp["frame_a"], "palm")[:3, 3]
                                          - urdf.get_transform(lp["frame_b"], "palm")[:3, 3])
                           - lp["length"]) for lp in loops["loops"]}
    assert gap["l4"] > 1e-4 and gap["l5"] > 1e-5 and gap["l2"] < 1e-12


def test_urdf_mimic_coupling_error_is_what_the_file_says(exported):
    text = (exported / "mimic.urdf").read_text()
    mimic = re.search(r'<mimic joint="q3" multiplier="([^"]+)" offset="([^"]+)"/>', text)
    assert mimic is not None
    urdf = yourdfpy.URDF.load(str(exported / "mimic.urdf"), load_meshes=False)
    assert "q4" not in urdf.actuated_joint_names
    stated = re.search(r"([0-9.]+) mm at the fingertip", text)
    assert stated is not None
    M = box_samples(MODEL, 300, seed=7)
    values = joint_values_from_motors(MODEL, M)
    tip = MODEL.tip_from_motors(M)
    worst = 0.0
    for i in range(len(M)):
        urdf.update_cfg(_cfg(urdf, values, i))
        worst = max(worst, float(np.linalg.norm(
            urdf.get_transform("fingertip", "palm")[:3, 3] * 1e3 - tip[i])))
    c = mimic_coupling(MODEL)
    # the stated worst (over an 11³ grid) bounds the random poses' and is met closely
    assert worst <= c.worst_tip_error * 1.02
    assert worst >= 0.5 * c.worst_tip_error
    assert float(stated.group(1)) == pytest.approx(c.worst_tip_error, rel=1e-3)
    # the coupling is the minimax line: nudging it makes the worst joint error larger
    q3 = np.linspace(*sorted(map(float, (values["q3"].min(), values["q3"].max()))), 400)
    q4 = MODEL.distal_from_q3(q3)[0]
    best = np.abs(c.multiplier * q3 + c.offset - q4).max()
    for da, db in ((0.01, 0.0), (-0.01, 0.0), (0.0, 0.01), (0.0, -0.01)):
        assert np.abs((c.multiplier + da) * q3 + c.offset + db - q4).max() > best


def _settle(model, data, motors, steps=4000):
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.ctrl[:] = [motors[0], motors[1] * 1e-3, motors[2] * 1e-3]
    for _ in range(steps):
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)


def test_mujoco_closes_the_loops_and_its_fingertip_is_spfingers(exported):
    """Held at motor poses across the box from home, MuJoCo's own solver closes the four
    rods; its fingertip and marker sites equal spfinger's FK (goal 1e-3 mm)."""
    m = mujoco.MjModel.from_xml_path(str(exported / "finger.xml"))
    d = mujoco.MjData(m)
    assert m.neq == 4 and m.nu == 3
    # home keyframe: already closed and at spfinger's home tip
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.site("fingertip").xpos * 1e3, MODEL.home_tip, atol=1e-9)
    M = box_samples(MODEL, 12, seed=11)
    marker_model = FingerModel(PARAMS.replace(vectors={
        **PARAMS.vectors, "GI": PARAMS.vectors["GI"] + [0.0, -4.0, -1.0]}))
    for motors in M:
        _settle(m, d, motors)
        tip = d.site("fingertip").xpos * 1e3
        assert np.linalg.norm(tip - MODEL.tip_from_motors(motors)) < 1e-3
        assert np.linalg.norm(d.site("marker").xpos * 1e3
                              - marker_model.tip_from_motors(motors)) < 1e-3
        # the connect constraints are met, not just the tip
        for rod in ("l2", "l3", "l4", "l5"):
            assert np.linalg.norm(d.site(f"{rod}_a").xpos - d.site(f"{rod}_b").xpos) < 1e-9
        # the actuators hold the motors at the readings asked for
        assert d.joint("q1").qpos[0] == pytest.approx(
            PARAMS.abduction_ratio * (motors[0] - PARAMS.offsets[0]), abs=1e-9)
        assert d.joint("m2").qpos[0] * 1e3 == pytest.approx(
            motors[1] - PARAMS.offsets[1], abs=1e-6)


def test_mjcf_qpos_is_a_closed_configuration(exported):
    m = mujoco.MjModel.from_xml_path(str(exported / "finger.xml"))
    d = mujoco.MjData(m)
    for motors in box_samples(MODEL, 10, seed=3):
        d.qpos[:] = mjcf_qpos(MODEL, motors)
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(d.site("fingertip").xpos * 1e3,
                                   MODEL.tip_from_motors(motors), atol=1e-9)
        for rod in ("l2", "l3", "l4", "l5"):
            assert np.linalg.norm(d.site(f"{rod}_a").xpos - d.site(f"{rod}_b").xpos) < 1e-12


def test_mjcf_nominal_finger_and_without_marker(tmp_path):
    from spfinger.kinematics import nominal_params

    export_params(nominal_params(), "mjcf", tmp_path / "n.xml")
    m = mujoco.MjModel.from_xml_path(str(tmp_path / "n.xml"))
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "marker") == -1
    d = mujoco.MjData(m)
    model = FingerModel(nominal_params())
    motors = np.array([math.radians(10), -9.0, -5.0])
    _settle(m, d, motors)
    assert np.linalg.norm(d.site("fingertip").xpos * 1e3 - model.tip_from_motors(motors)) < 1e-3


def test_cli_export_urdf_writes_both_files_and_states_the_coupling(tmp_path):
    src = tmp_path / "cal.json"
    save_params(PARAMS, src)
    out = tmp_path / "robot" / "finger.urdf"
    run = subprocess.run([sys.executable, "-m", "spfinger", "export", "--params", str(src),
                          "--format", "urdf", "--out", str(out)],
                         capture_output=True, text=True, check=True)
    assert out.exists() and loops_path(out).exists()
    assert "fingertip over the motor box; not used" in run.stdout
    assert "cal.json" in out.read_text()
    bad = subprocess.run([sys.executable, "-m", "spfinger", "export", "--params", str(src),
                          "--format", "mjcf", "--mimic", "--out", str(tmp_path / "m.xml")],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "--mimic is a URDF option" in bad.stderr
    assert not (tmp_path / "m.xml").exists()
