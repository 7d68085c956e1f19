"""Shared fixtures: the nominal finger and a perturbed, fully 3-D one."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.kinematics import FingerModel, nominal_params
from spfinger.kinematics.params import N_PARAMS, PARAM_NAMES, TILT_INDEX


def perturbed_params(seed: int = 7, scale_mm: float = 0.3, tilt_rad: float = 0.01):
    """The nominal finger with every geometry entry (x components too) moved by up to
    ``scale_mm``, offsets shifted, the abduction ratio changed and every joint axis tilted
    by up to ``tilt_rad`` per angle: no planar symmetry left."""
    p0 = nominal_params()
    rng = np.random.default_rng(seed)
    v = p0.to_vector().copy()
    dv = rng.uniform(-scale_mm, scale_mm, N_PARAMS)
    dv[PARAM_NAMES.index("o1")] = rng.uniform(-0.02, 0.02)      # rad
    dv[PARAM_NAMES.index("abduction_ratio")] = rng.uniform(-0.02, 0.02)
    dv[TILT_INDEX:] = rng.uniform(-tilt_rad, tilt_rad, N_PARAMS - TILT_INDEX)
    return p0.with_vector(v + dv).replace(branches=None)


def tilted(params, deg: float = 1.0, seed: int = 3):
    """``params`` with every joint axis tilted by ``deg`` in a random direction."""
    v = params.to_vector()
    phi = np.random.default_rng(seed).uniform(0, 2 * np.pi, 5)
    v[TILT_INDEX:] = np.radians(deg) * np.column_stack([np.cos(phi), np.sin(phi)]).ravel()
    return params.with_vector(v)


@pytest.fixture(scope="session")
def nominal_model() -> FingerModel:
    return FingerModel(nominal_params())


@pytest.fixture(scope="session")
def perturbed_model() -> FingerModel:
    return FingerModel(perturbed_params())


@pytest.fixture(scope="session", params=["nominal", "perturbed"])
def model(request, nominal_model, perturbed_model) -> FingerModel:
    return nominal_model if request.param == "nominal" else perturbed_model


def box_samples(model: FingerModel, n: int, seed: int = 0) -> np.ndarray:
    """n motor triples uniformly inside the model's limits, corners included."""
    rng = np.random.default_rng(seed)
    lim = model.params.limits
    M = lim[:, 0] + rng.random((n, 3)) * (lim[:, 1] - lim[:, 0])
    corners = np.stack(np.meshgrid(*lim, indexing="ij"), -1).reshape(-1, 3)
    return np.vstack([corners, M])


@pytest.fixture
def multicast() -> tuple[str, int]:
    """A udp_multicast group and port of this test's own.

    python-can's udp_multicast binds one UDP port for every group, so two runs on one host
    that share a port hear each other whatever their groups: each test takes a port the
    kernel has just handed out (free now) and a random group.
    """
    import os
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port = s.getsockname()[1]
    rnd = np.random.default_rng([os.getpid(), port])
    group = "239." + ".".join(str(int(v)) for v in rnd.integers(1, 255, 3))
    return group, port


@pytest.fixture
def multicast_pair() -> tuple[tuple[str, int], tuple[str, int]]:
    """Two udp_multicast (group, port) of this test's own, on different ports: the two
    sides of a bridge (``spfinger can-bridge``)."""
    import os
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s1, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s2:
        s1.bind(("", 0))
        s2.bind(("", 0))
        ports = s1.getsockname()[1], s2.getsockname()[1]
    rnd = np.random.default_rng([os.getpid(), *ports])
    groups = ["239." + ".".join(str(int(v)) for v in rnd.integers(1, 255, 3))
              for _ in ports]
    return (groups[0], ports[0]), (groups[1], ports[1])


@pytest.fixture
def patient_drives(tmp_path) -> str:
    """A drive configuration whose heartbeat watch waits 0.3 s instead of 60 ms, without
    the SYNC watch (20 periods, 0.2 s) and with an overrun budget of 60 late cycles in 100
    (a host running six busy processes beside the test is late on a tenth) and a drive
    silent for 10 periods before it counts as gone (simulated drives stall together for
    tens of ms on a loaded host): for tests about
    something else that run the controller on a loaded machine (a stalled heartbeat thread
    or loop would stop the drives, safely, and fail the test). The fail-safe tests keep the
    defaults."""
    path = tmp_path / "patient_drives.yaml"
    path.write_text("heartbeat_timeout_s: 0.3\nsync_watch: false\n"
                    "overrun_budget: [60, 100]\nsilent_periods: 10\n")
    return str(path)
