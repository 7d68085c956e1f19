"""The shipped nominal finger is the design script's output and meets every target."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spfinger.kinematics import nominal_params
from spfinger.kinematics.design import DesignTargets, check_design, nominal_design


@pytest.fixture(scope="module")
def report():
    return check_design(nominal_params(), grid=25)


def test_shipped_file_is_the_design():
    shipped, built = nominal_params(), nominal_design()
    np.testing.assert_array_equal(shipped.to_vector(), built.to_vector())
    np.testing.assert_array_equal(shipped.limits, built.limits)
    np.testing.assert_array_equal(shipped.speed_limits, built.speed_limits)
    assert shipped.branches == built.branches


def test_every_target_met(report):
    t = DesignTargets()
    assert report.ok, report.failures
    assert all(e <= lim for e, lim in zip(report.envelope_mm, t.envelope_mm, strict=True))
    assert max(report.closure_margin) < t.max_closure_margin
    assert report.q_min_deg[1] <= 0.0 and report.q_max_deg[1] >= 90.0   # MCP 0..90
    assert report.q_min_deg[2] <= 0.0 and report.q_max_deg[2] >= 90.0   # PIP 0..90
    assert report.q_min_deg[0] <= -20.0 and report.q_max_deg[0] >= 20.0
    assert report.dip_monotone and report.dip_at_q3_deg["90"] >= 60.0
    assert max(report.strokes_mm) <= 20.0
    assert report.cond_J_max <= t.max_cond_J
    assert report.joint_targets_reached


def test_check_catches_a_bad_design():
    p = nominal_params()
    lim = p.limits.copy()
    lim[2, 1] += 30.0                # m3 far beyond where loop 2 can close
    lim[0] = [-math.radians(10), math.radians(10)]
    rep = check_design(p.replace(limits=lim), grid=11)
    text = " ".join(rep.failures)
    assert not rep.ok
    assert "loop" in text and "abduction" in text
