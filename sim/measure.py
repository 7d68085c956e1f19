"""Measurement models: a 3-D point device and the paper's camera.

- :class:`PointDevice`: a mocap/digitiser-like device reporting fingertip points in its own
  frame (the truth's ``registration``, unknown to the calibration) with isotropic noise.
- :class:`Camera`: the paper's method — one plane in view at 30 fps, orthographic (paths near
  the image centre, lens distortion neglected), a pixel-to-mm ratio *measured* from a
  3 × 3 × 1 mm prism (so it carries its own error), 1–3 px localisation noise and a small
  misalignment of the image plane. It reports pixels; the sidecar carries the measured ratio
  and its uncertainty, propagated as the paper does (Bevington).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spfinger.kinematics import FingerParams
from spfinger.kinematics.frames import PLANE_AXES

__all__ = ["PLANE_AXES", "Camera", "PointDevice"]

# image axes of each plane: u along the first, v along the second (flipped in pixels:
# image rows grow downwards); the flexion camera looks along x, the abduction one along y


@dataclass
class PointDevice:
    """3-D fingertip points: ``p = R·x + t + N(0, σ² I)`` in the device frame.

    Parameters
    ----------
    registration : R (3, 3), t (3,) from the truth file.
    sigma_mm : noise σ per coordinate, mm.
    """

    R: np.ndarray
    t: np.ndarray
    sigma_mm: float = 0.1

    @staticmethod
    def of(truth: FingerParams, sigma_mm: float = 0.1) -> PointDevice:
        reg = truth.registration
        if reg is None:
            return PointDevice(np.eye(3), np.zeros(3), sigma_mm)
        return PointDevice(reg.R, reg.t, sigma_mm)

    def measure(self, tips: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Base-frame tips (n, 3) mm → measured points (n, 3) mm in the device frame."""
        tips = np.atleast_2d(tips)
        noise = rng.normal(0.0, self.sigma_mm, tips.shape) if self.sigma_mm > 0 else 0.0
        return tips @ self.R.T + self.t + noise


def _rot_xyz(deg: list[float]) -> np.ndarray:
    a, b, c = (math.radians(x) for x in deg)
    Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    Ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    Rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


@dataclass
class Camera:
    """The paper's camera on one plane.

    Parameters
    ----------
    plane : {"flexion", "abduction"}
    px_per_mm : true pixel-to-mm ratio (hidden).
    misalignment_deg : small rotation of the image plane against the finger plane (hidden).
    origin_px : image position (u, v) of the base origin (hidden).
    pixel_sigma : localisation noise σ, px (the paper: typically 1–3 px).
    fps : frame rate.
    prism_mm : nominal prism side used for the ratio.
    caliper_sigma_mm : σ of the prism size (caliper specification).
    edge_sigma_px : σ of the manual pixel measurement of the prism side (the paper's 2–5 px
        grey blur around the black prism).
    """

    plane: str
    px_per_mm: float
    misalignment_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    origin_px: list[float] = field(default_factory=lambda: [600.0, 900.0])
    pixel_sigma: float = 2.0
    fps: float = 30.0
    prism_mm: float = 3.0
    caliper_sigma_mm: float = 0.01
    edge_sigma_px: float = 1.0

    @staticmethod
    def of(truth: FingerParams, plane: str, **kwargs: Any) -> Camera:
        """The truth file's hidden camera for ``plane`` (defaults when it has none)."""
        cams = truth.extra.get("sim", {}).get("camera", {})
        c = cams.get(plane, {"px_per_mm": 10.0})
        return Camera(plane=plane, px_per_mm=c["px_per_mm"],
                      misalignment_deg=list(c.get("misalignment_deg", [0.0, 0.0, 0.0])),
                      origin_px=list(c.get("origin_px", [600.0, 900.0])), **kwargs)

    @staticmethod
    def for_paths(truth: FingerParams, plane: str, centre: np.ndarray,
                  zoom: float = 10.0, **kwargs: Any) -> Camera:
        """The paper's path camera: the same mount zoomed ``zoom``× onto a path around
        ``centre`` (base frame, mm) — about 100 px/mm, so the 3 mm prism spans ~300 px. The
        prism edge is read with the paper's 2–5 px grey blur (σ 3 px by default)."""
        base = Camera.of(truth, plane)
        kwargs.setdefault("edge_sigma_px", 3.0)
        cam = Camera(plane=plane, px_per_mm=base.px_per_mm * zoom,
                     misalignment_deg=base.misalignment_deg, origin_px=[0.0, 0.0], **kwargs)
        # put the path's centre at the middle of a 3840 x 2160 frame
        c = cam.project(np.asarray(centre, dtype=float)[None, :])[0]
        cam.origin_px = [1920.0 - c[0], 1080.0 - c[1]]
        return cam

    def project(self, tips: np.ndarray) -> np.ndarray:
        """Noise-free pixels (n, 2) of base-frame tips (n, 3) mm (orthographic)."""
        eu, ev = PLANE_AXES[self.plane]
        P = np.atleast_2d(tips) @ _rot_xyz(self.misalignment_deg).T
        u = self.origin_px[0] + self.px_per_mm * (P @ eu)
        v = self.origin_px[1] - self.px_per_mm * (P @ ev)
        return np.stack([u, v], axis=1)

    def measure(self, tips: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Pixels (n, 2) with localisation noise."""
        px = self.project(tips)
        if self.pixel_sigma > 0:
            px = px + rng.normal(0.0, self.pixel_sigma, px.shape)
        return px

    def measure_ratio(self, rng: np.random.Generator) -> tuple[float, float]:
        """The experimenter's ratio from the prism, and its propagated σ (px/mm).

        The prism's true side differs from its nominal by the caliper error; its length in
        pixels is read by hand with ``edge_sigma_px``. ``k̂ = L_px / s_nominal`` and
        ``σ_k / k = √((σ_L / L)² + (σ_s / s)²)``.
        """
        side = self.prism_mm + rng.normal(0.0, self.caliper_sigma_mm)
        length_px = self.px_per_mm * side + rng.normal(0.0, self.edge_sigma_px)
        k = length_px / self.prism_mm
        rel = math.hypot(self.edge_sigma_px / length_px, self.caliper_sigma_mm / self.prism_mm)
        return float(k), float(k * rel)

    def metadata(self, rng: np.random.Generator) -> dict[str, Any]:
        """What a user of the real camera would know: the sidecar of a camera dataset."""
        k, sk = self.measure_ratio(rng)
        return {
            "plane": self.plane,
            "px_per_mm": k,
            "px_per_mm_sigma": sk,
            "pixel_sigma": self.pixel_sigma,
            "fps": self.fps,
            "prism_mm": self.prism_mm,
            "projection": "orthographic; u grows along the plane's first axis, v against its "
                          "second (image rows grow downwards)",
            "plane_axes": {"u": PLANE_AXES[self.plane][0].tolist(),
                           "v": PLANE_AXES[self.plane][1].tolist()},
        }
