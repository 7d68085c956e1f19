"""Fingertip paths: a small base class and the paper's square, circle and step.

A path is a curve in the base frame parametrised by arc length. :class:`Polyline` is the
one the paper's planner needs (it steers from waypoint to waypoint); a new kind of path is
a small subclass implementing ``length``, ``point_at`` and ``tangent_at``.

Placement (``docs/planners.md``): the paper gives no sizes or positions, so the paths sit
where the finger is well conditioned and far from its structural singularities — q3 ≥ 30°,
the tip ≥ 40 mm off the abduction axis, every point inside the motor limits with margin:
- flexion plane (x = 0): centred at y = −60, z = 30 mm;
- abduction plane (y = −50 mm, a plane of constant fingertip height over the palm): centred
  at x = 0, z = 50 mm, so the 20 mm square spans about ±12° of abduction.
Sizes: the square has 20 mm sides and the circle a 20 mm diameter (drawn as a 48-gon: 49
waypoints, inside the paper's 50-waypoint Arduino limit); the step path climbs five 2 mm
steps (10 × 10 mm), small and sharply turning as in the paper.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from spfinger.kinematics.frames import PLANE_AXES

__all__ = ["PAPER_SPEED", "PAPER_SPEEDS", "PLANES", "Path", "Polyline", "circle", "paper_path",
           "paper_speed", "square", "step"]

#: In-plane axes (u, v) (:data:`spfinger.kinematics.frames.PLANE_AXES`) and a point of
#: each plane where the paper's paths lie, base frame.
PLANES = {
    "flexion": (*PLANE_AXES["flexion"], np.array([0.0, -60.0, 30.0])),
    "abduction": (*PLANE_AXES["abduction"], np.array([0.0, -50.0, 50.0])),
}
#: The paper's speeds: the flexion step at 5 mm/s (listed here), everything else at
#: :data:`PAPER_SPEED` (use :func:`paper_speed`).
PAPER_SPEEDS = {("flexion", "step"): 5.0}
PAPER_SPEED = 10.0


def paper_speed(plane: str, name: str) -> float:
    """The speed (mm/s) the paper ran ``name`` at in ``plane``."""
    return PAPER_SPEEDS.get((plane, name), PAPER_SPEED)


class Path(ABC):
    """A fingertip path in the base frame, by arc length s ∈ [0, length] (mm)."""

    closed: bool = False

    @property
    @abstractmethod
    def length(self) -> float: ...

    @abstractmethod
    def point_at(self, s: np.ndarray) -> np.ndarray:
        """Points (n, 3) at arc lengths s (n,), clamped to the ends."""

    @abstractmethod
    def tangent_at(self, s: np.ndarray) -> np.ndarray:
        """Unit tangents (n, 3) at arc lengths s (n,)."""

    @property
    @abstractmethod
    def waypoints(self) -> np.ndarray:
        """The points a waypoint planner steers through, (k, 3)."""


class Polyline(Path):
    """Straight segments through waypoints (k, 3)."""

    def __init__(self, waypoints: np.ndarray, name: str = "polyline",
                 plane: str | None = None) -> None:
        wp = np.asarray(waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 3 or len(wp) < 2:
            raise ValueError("a polyline needs at least two [x, y, z] waypoints")
        self._wp = wp
        seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
        if np.any(seg <= 0):
            raise ValueError("consecutive waypoints must differ")
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.name = name
        self.plane = plane
        self.closed = bool(np.allclose(wp[0], wp[-1]))

    @property
    def length(self) -> float:
        return float(self._cum[-1])

    @property
    def waypoints(self) -> np.ndarray:
        return self._wp

    def _segment(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        i = np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self._wp) - 2)
        return s, i

    def point_at(self, s: np.ndarray) -> np.ndarray:
        s, i = self._segment(s)
        a, b = self._wp[i], self._wp[i + 1]
        f = (s - self._cum[i]) / (self._cum[i + 1] - self._cum[i])
        return a + f[:, None] * (b - a)

    def tangent_at(self, s: np.ndarray) -> np.ndarray:
        _, i = self._segment(s)
        d = self._wp[i + 1] - self._wp[i]
        return d / np.linalg.norm(d, axis=1, keepdims=True)


def _in_plane(plane: str, uv: np.ndarray) -> np.ndarray:
    eu, ev, c = PLANES[plane]
    return c + uv[:, :1] * eu + uv[:, 1:2] * ev


def square(plane: str, side: float = 20.0) -> Polyline:
    """A closed square, counter-clockwise in the plane's (u, v), starting at its lower
    left corner."""
    h = side / 2
    uv = np.array([[-h, -h], [h, -h], [h, h], [-h, h], [-h, -h]])
    return Polyline(_in_plane(plane, uv), "square", plane)


def circle(plane: str, diameter: float = 20.0, segments: int = 48) -> Polyline:
    """A closed circle drawn with ``segments`` straight lines, starting at its bottom."""
    a = -math.pi / 2 + np.linspace(0.0, 2 * math.pi, segments + 1)
    uv = 0.5 * diameter * np.stack([np.cos(a), np.sin(a)], axis=1)
    uv[-1] = uv[0]
    return Polyline(_in_plane(plane, uv), "circle", plane)


def step(plane: str, steps: int = 5, rise: float = 2.0) -> Polyline:
    """An open staircase of ``steps`` steps, ``rise`` mm across and up each."""
    pts = [[0.0, 0.0]]
    for _ in range(steps):
        u, v = pts[-1]
        pts += [[u + rise, v], [u + rise, v + rise]]
    uv = np.array(pts) - [steps * rise / 2, steps * rise / 2]
    return Polyline(_in_plane(plane, uv), "step", plane)


def paper_path(name: str, plane: str) -> Polyline:
    """The paper's path ``name`` (square, circle, step) in ``plane``."""
    makers = {"square": square, "circle": circle, "step": step}
    if name not in makers:
        raise ValueError(f"unknown path {name!r} ({', '.join(makers)})")
    if plane not in PLANES:
        raise ValueError(f"unknown plane {plane!r} ({', '.join(PLANES)})")
    return makers[name](plane)
