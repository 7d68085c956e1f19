"""Joint axes that are not quite where the drawing puts them: the simulator's own FK.

A printed finger's pin holes are not exactly parallel: each revolute joint (the abduction
q1 about base y; the MCP flexion q2, the bell crank β, the PIP q3 and the DIP q4 about x)
turns about an axis tilted by a small angle. :class:`AxisTilts` holds two angles per joint;
:class:`TiltedFinger` is a forward model of such a finger written here, apart from
:mod:`spfinger.kinematics` (which assumes the nominal axes), so that data from a tilted
truth come from code the calibration never sees.

Each loop is a rod of fixed length between a point that is known and a point turning
about one joint's axis: a point turning about any axis runs on a circle, so the loop is
``A cos θ + B sin θ + C = 0`` and closes in closed form, tilted or not (rods are distance
constraints; their end joints are taken as spherical). The root is the one nearest the
untilted finger's angle, which picks the same assembly mode for small tilts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spfinger.kinematics import FingerModel, FingerParams, LoopClosureError
from spfinger.kinematics.sections import AXIS_JOINTS, Axes, section_of

__all__ = ["JOINTS", "AxisTilts", "TiltedFinger", "split_axes"]

#: the revolute joints, in the order of :attr:`AxisTilts.angles` (the parameter file's
#: ``axes`` section, :class:`spfinger.kinematics.sections.Axes`, uses the same)
JOINTS = AXIS_JOINTS
_X, _Y, _Z = np.eye(3)


@dataclass(frozen=True)
class AxisTilts:
    """Small tilts of the five joint axes.

    Attributes
    ----------
    angles : (5, 2) rad, per joint of :data:`JOINTS`, ``(a, b)``: the nominal axis ``e``
        (x for the flexion joints, y for the abduction) turned by ``|(a, b)|`` towards
        ``a·u + b·z`` (``u`` = y for the flexion joints, x for the abduction), i.e.
        ``cos t·e + sin t·(a u + b z)/t`` with ``t = |(a, b)|``: to first order ``a`` and
        ``b`` are the axis' small components along ``u`` and z. The convention of the
        parameter file's ``axes`` section.
    """

    angles: np.ndarray

    @staticmethod
    def none() -> AxisTilts:
        return AxisTilts(np.zeros((5, 2)))

    @staticmethod
    def of(params: FingerParams) -> AxisTilts | None:
        """The tilts a parameter file's ``axes`` section states (None: drawn axes)."""
        axes = section_of(params, Axes)
        return None if axes is None or not axes.tilted else AxisTilts(axes.angles.copy())

    def on(self, params: FingerParams) -> FingerParams:
        """``params`` carrying these tilts in its ``axes`` section (for a truth file)."""
        return params.replace(extra={**params.extra, "axes": Axes(self.angles).to_dict()})

    @staticmethod
    def draw(tilt_rad: float, rng: np.random.Generator,
             joints: tuple[str, ...] = ("q2", "beta", "q3", "q4")) -> AxisTilts:
        """Each of ``joints`` tilted by ``tilt_rad`` in a random direction."""
        a = np.zeros((5, 2))
        for j in joints:
            phi = rng.uniform(0.0, 2.0 * math.pi)
            a[JOINTS.index(j)] = tilt_rad * math.cos(phi), tilt_rad * math.sin(phi)
        return AxisTilts(a)

    def axis(self, joint: str) -> np.ndarray:
        """The unit axis (3,) of ``joint`` in its parent's frame."""
        a, b = self.angles[JOINTS.index(joint)]
        e, u = (_Y, _X) if joint == "q1" else (_X, _Y)
        t = math.hypot(a, b)
        if t == 0.0:
            return e.copy()
        return math.cos(t) * e + math.sin(t) * (a * u + b * _Z) / t

    def magnitude(self, joint: str) -> float:
        """The angle (rad) between ``joint``'s axis and its nominal one."""
        nominal = _Y if joint == "q1" else _X
        return math.acos(min(1.0, float(self.axis(joint) @ nominal)))


def _turn(n: np.ndarray, theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(n, θ) v`` for a batch: θ (m,), v (m, 3) or (3,) → (m, 3)."""
    v = np.broadcast_to(v, (theta.size, 3))
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    return v * c + np.cross(n, v) * s + np.outer(v @ n, n) * (1.0 - c)


def _loop(U: np.ndarray, V: np.ndarray, n: np.ndarray, length: float,
          near: np.ndarray, loop: int) -> np.ndarray:
    """θ (m,) with ``|U − R(n, θ) V| = length``, the root nearest ``near``."""
    Vb = np.broadcast_to(V, U.shape)
    un, vn = U @ n, Vb @ n
    A = np.einsum("ij,ij->i", U, Vb) - un * vn
    B = np.einsum("ij,ij->i", U, np.cross(n, Vb))
    K = 0.5 * (np.einsum("ij,ij->i", U, U) + np.einsum("ij,ij->i", Vb, Vb) - length**2)
    C = un * vn - K
    rho = np.hypot(A, B)
    ratio = -C / rho
    bad = ~(np.abs(ratio) <= 1.0)
    if bad.any():
        i = int(np.argmax(bad))
        gap = float(abs(abs(C[i]) - rho[i]) / max(rho[i], 1e-12))
        raise LoopClosureError(loop, i, None, gap, failed=bad)
    phi, d = np.arctan2(B, A), np.arccos(ratio)
    roots = np.stack([phi + d, phi - d], axis=1)
    # the root nearest the untilted angle, on the same turn
    diff = np.angle(np.exp(1j * (roots - near[:, None])))
    k = np.argmin(np.abs(diff), axis=1)
    return near + diff[np.arange(len(k)), k]


def split_axes(truth: FingerParams) -> tuple[FingerParams, AxisTilts | None]:
    """A truth without its ``axes`` section (what the kinematic model can take), and the
    tilts the section stated (None when it tilts nothing)."""
    tilts = AxisTilts.of(truth)
    if "axes" not in truth.extra:
        return truth, tilts
    return truth.replace(extra={k: v for k, v in truth.extra.items() if k != "axes"}), tilts


class TiltedFinger:
    """The finger's forward kinematics with tilted joint axes (batched numpy).

    Parameters
    ----------
    params : the finger's geometry, as in a parameter file.
    tilts : its joint axes.
    """

    def __init__(self, params: FingerParams, tilts: AxisTilts) -> None:
        params = split_axes(params)[0]
        self.params = params
        self.tilts = tilts
        self._untilted = FingerModel(params)
        self.n = {j: tilts.axis(j) for j in JOINTS}
        v = params.vectors
        self.P2, self.P3, self.OA, self.AB, self.AC, self.OD, self.DF, self.DG, self.DE, \
            self.GH, self.GI = (np.asarray(v[k], float) for k in
                                ("P2", "P3", "OA", "AB", "AC", "OD", "DF", "DG", "DE", "GH",
                                 "GI"))
        self.l2, self.l3, self.l4, self.l5 = (float(params.lengths[k])
                                              for k in ("l2", "l3", "l4", "l5"))
        self.o = np.asarray(params.offsets, float)
        self.r = float(params.abduction_ratio)

    def _slider_ends(self, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The two rods' slider ends (n, 3) in the base frame: P2, P3 moved along z."""
        S2 = np.repeat(self.P2[None, :], len(M), 0)
        S2[:, 2] += M[:, 1] - self.o[1]
        S3 = np.repeat(self.P3[None, :], len(M), 0)
        S3[:, 2] += M[:, 2] - self.o[2]
        return S2, S3

    def joints_from_motors(self, motors: np.ndarray) -> np.ndarray:
        """Joints (n, 5) ``q1, q2, q3, q4, β`` rad from motors (n, 3)."""
        M = np.atleast_2d(np.asarray(motors, float))
        near = self._untilted.joints_from_motors(M).reshape(-1, 5)
        n = self.n
        q1 = self.r * (M[:, 0] - self.o[0])
        S2, S3 = self._slider_ends(M)
        # loop 1, in the frame that abducts with q1: the slider end to A on the proximal
        U1 = _turn(n["q1"], -q1, S2)
        q2 = _loop(U1, self.OA, n["q2"], self.l2, near[:, 1], 1)
        # loop 2, in the proximal frame: the slider end to B on the bell crank
        T = _turn(n["q2"], -q2, _turn(n["q1"], -q1, S3))
        beta = _loop(T - self.OA, self.AB, n["beta"], self.l3, near[:, 4], 2)
        # loop 3: C on the bell crank to F on the middle phalanx (turning about D)
        U3 = self.OA + _turn(n["beta"], beta, self.AC) - self.OD
        q3 = _loop(U3, self.DF, n["q3"], self.l4, near[:, 2], 3)
        # loop 4, in the middle frame: E on the proximal to H on the distal (about G)
        U4 = _turn(n["q3"], -q3, self.DE) - self.DG
        q4 = _loop(U4, self.GH, n["q4"], self.l5, near[:, 3], 4)
        return np.stack([q1, q2, q3, q4, beta], axis=1)

    def tip_from_motors(self, motors: np.ndarray) -> np.ndarray:
        """Fingertip (n, 3) mm in the base frame from motors (n, 3); (3,) from (3,)."""
        if np.ndim(motors) == 1:
            return self.tip_from_motors(np.asarray(motors, float)[None, :])[0]
        Q = self.joints_from_motors(motors)
        q1, q2, q3, q4 = Q[:, 0], Q[:, 1], Q[:, 2], Q[:, 3]
        n = self.n
        p = self.OD + _turn(n["q3"], q3, self.DG + _turn(n["q4"], q4, self.GI))
        return _turn(n["q1"], q1, _turn(n["q2"], q2, p))

    def loop_lengths(self, motors: np.ndarray) -> np.ndarray:
        """The four rod lengths (n, 4) mm the solved joints give (a check: the loops'
        own lengths where every loop closed)."""
        M = np.atleast_2d(np.asarray(motors, float))
        Q = self.joints_from_motors(M)
        q1, q2, q3, q4, beta = Q.T
        n = self.n
        S2, S3 = self._slider_ends(M)
        # every point in the base frame, built up the chain
        def base(v_prox: np.ndarray) -> np.ndarray:
            return _turn(n["q1"], q1, _turn(n["q2"], q2, v_prox))
        A = base(np.broadcast_to(self.OA, (len(M), 3)))
        B = base(self.OA + _turn(n["beta"], beta, self.AB))
        C = base(self.OA + _turn(n["beta"], beta, self.AC))
        F = base(self.OD + _turn(n["q3"], q3, self.DF))
        E = base(np.broadcast_to(self.OD + self.DE, (len(M), 3)))
        H = base(self.OD + _turn(n["q3"], q3, self.DG + _turn(n["q4"], q4, self.GH)))
        return np.stack([np.linalg.norm(S2 - A, axis=1), np.linalg.norm(S3 - B, axis=1),
                         np.linalg.norm(C - F, axis=1), np.linalg.norm(E - H, axis=1)], 1)
