"""The loop-closure model for one pose at a time, in plain floats.

:class:`~spfinger.kinematics.model.FingerModel` is built for batches: on one pose its
hundreds of small array operations cost more than the arithmetic (IK of one point took
1.3–1.5 ms). The controller, the planners and a one-pose IK need single poses, so this
module writes the same maps out in ``math`` on Python floats: the same loops, branches and
conventions, taken from a FingerModel so both always describe one finger.

Vectors are tuples ``(x, y, z)`` inside; the public maps take and return numpy arrays of
shape (3,) or (5,) like the batched model. No tangents with respect to the parameters (a
fit needs batches; use the batched model there). A joint axis tilted off the drawing turns
by ``Q Rx(θ) Qᵀ`` with the batched model's axis frame ``Q``; each loop is solved in its
axis' frame, as there.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from spfinger.kinematics.errors import LoopClosureError, UnreachableError
from spfinger.kinematics.model import FingerModel
from spfinger.kinematics.params import AXIS_JOINTS, VECTOR_NAMES

__all__ = ["SinglePose"]

Vec = tuple[float, float, float]
_TWO_PI = 2.0 * math.pi


def _rx(c: float, s: float, v: Vec) -> Vec:
    return (v[0], c * v[1] - s * v[2], s * v[1] + c * v[2])


def _ry(c: float, s: float, v: Vec) -> Vec:
    return (c * v[0] + s * v[2], v[1], c * v[2] - s * v[0])


def _kx(v: Vec) -> Vec:
    return (0.0, -v[2], v[1])


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _scale(k: float, v: Vec) -> Vec:
    return (k * v[0], k * v[1], k * v[2])


Mat = tuple[Vec, Vec, Vec]


def _mul(Q: Mat, v: Vec) -> Vec:
    """``Q v`` for Q given by its rows."""
    return (_dot(Q[0], v), _dot(Q[1], v), _dot(Q[2], v))


def _tmul(Q: Mat, v: Vec) -> Vec:
    """``Qᵀ v``."""
    return (Q[0][0] * v[0] + Q[1][0] * v[1] + Q[2][0] * v[2],
            Q[0][1] * v[0] + Q[1][1] * v[1] + Q[2][1] * v[2],
            Q[0][2] * v[0] + Q[1][2] * v[1] + Q[2][2] * v[2])


def _sub(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _add(a: Vec, b: Vec) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _solve3(J: list[Vec], r: Vec) -> Vec | None:
    """``J x = r`` for a 3 × 3 matrix given by its columns; None when singular."""
    a, b, c = J
    # Cramer's rule: x_i = det(J with column i replaced by r) / det J
    bxc = (b[1] * c[2] - b[2] * c[1], b[2] * c[0] - b[0] * c[2], b[0] * c[1] - b[1] * c[0])
    det = _dot(a, bxc)
    scale = math.sqrt(_dot(a, a) * _dot(b, b) * _dot(c, c))
    if abs(det) <= 1e-12 * scale:
        return None
    rxc = (r[1] * c[2] - r[2] * c[1], r[2] * c[0] - r[0] * c[2], r[0] * c[1] - r[1] * c[0])
    bxr = (b[1] * r[2] - b[2] * r[1], b[2] * r[0] - b[0] * r[2], b[0] * r[1] - b[1] * r[0])
    return (_dot(r, bxc) / det, _dot(a, rxc) / det, _dot(a, bxr) / det)


def _loop(U: Vec, V: Vec, length: float, sign: int) -> tuple[float, float]:
    """θ with ``|U − Rx(θ)V| = l`` on branch ``sign``, and the closure ratio (NaN θ
    where ``|ratio| > 1``): the batched ``solve_loop`` for one pose."""
    A = U[2] * V[1] - U[1] * V[2]
    B = U[1] * V[1] + U[2] * V[2]
    C = U[0] * V[0] - 0.5 * (_dot(U, U) + _dot(V, V) - length * length)
    R = math.hypot(A, B)
    ratio = -C / R if R > 0.0 else math.inf
    if not abs(ratio) <= 1.0:
        return math.nan, ratio
    theta = math.atan2(A, B) + sign * math.acos(ratio)
    if theta > math.pi:
        theta -= _TWO_PI
    elif theta <= -math.pi:
        theta += _TWO_PI
    return theta, ratio


def _loop_rate(U: Vec, dU: Vec, V: Vec, theta: float) -> float:
    """dθ along a direction in which U moves by dU (V and l fixed): implicit function
    theorem on ``|U − Rx(θ)V|² = l²``."""
    c, s = math.cos(theta), math.sin(theta)
    W = _sub(U, _rx(c, s, V))
    return _dot(W, dU) / _dot(W, _rx(c, s, _kx(V)))


class SinglePose:
    """One-pose FK, M2Q, Q2M and IK of a finger in plain floats.

    Parameters
    ----------
    model : FingerModel
        The finger; its geometry, branches, slider sides and IK table are used as they
        are, so both give the same answers (to rounding; tested). The model builds its
        home pose with this class, so only its geometry may be read here at construction.
    """

    def __init__(self, model: FingerModel) -> None:
        self.model = model
        f = [float(x) for x in model.p]
        vec = {name: tuple(f[3 * i : 3 * i + 3]) for i, name in enumerate(VECTOR_NAMES)}
        (self._P2, self._P3, self._OA, self._AB, self._AC, self._OD, self._DF, self._DE,
         self._DG, self._GH, self._GI) = (vec[n] for n in (
            "P2", "P3", "OA", "AB", "AC", "OD", "DF", "DE", "DG", "GH", "GI"))
        self._l2, self._l3, self._l4, self._l5 = model.l2, model.l3, model.l4, model.l5
        self._o = tuple(float(x) for x in model.o)
        self._r = model.r
        self._b = model.branches
        self._OA_OD = _sub(self._OA, self._OD)
        # per rod (row 0: l2 at A, row 1: l3 at B), as (2, 1) columns that broadcast
        (self._Vx, self._Vy, self._Vz) = (np.array([[self._OA[i]], [self._AB[i]]])
                                          for i in range(3))
        self._Px, self._Py = (np.array([[self._P2[i]], [self._P3[i]]]) for i in range(2))
        self._rods_L2 = np.array([[self._l2 ** 2], [self._l3 ** 2]])
        self._rods_offset = np.array([[self._o[1] - self._P2[2]], [self._o[2] - self._P3[2]]])
        lim = model.params.limits
        self._lim = [(float(a) - 1e-9, float(b) + 1e-9) for a, b in lim]
        self._ik_table: tuple[list[float], list[float], float, float] | None = None
        #: each joint's axis frame Q (rows), None where the axis is as drawn
        self._Q: list[Mat | None] = [
            None if f is None else tuple(tuple(float(x) for x in row) for row in f.Q)
            for f in model._frames0]  # type: ignore[misc]
        #: each joint's axis (q1, q2, β, q3, q4)
        self._n = [tuple(float(x) for x in model.joint_axis(j)) for j in AXIS_JOINTS]
        self.tilted = model.tilted

    def _turn(self, j: int, c: float, s: float, v: Vec) -> Vec:
        """``v`` turned (cos c, sin s) about joint j's axis (AXIS_JOINTS index)."""
        rot = _ry if j == 0 else _rx
        Q = self._Q[j]
        if Q is None:
            return rot(c, s, v)
        return _mul(Q, rot(c, s, _tmul(Q, v)))

    def _in(self, j: int, v: Vec) -> Vec:
        """``v`` in joint j's axis frame."""
        Q = self._Q[j]
        return v if Q is None else _tmul(Q, v)

    def _table(self) -> tuple[list[float], list[float], float, float]:
        """The batched model's |p(q3)| table as lists (grid, −radius increasing, r min,
        r max), built on the first IK: M2Q and Q2M alone never pay for it."""
        if self._ik_table is None:
            grid, radius = self.model._distal_scan()
            self._ik_table = ([float(g) for g in grid], [-float(r) for r in radius],
                              float(radius[-1]), float(radius[0]))
        return self._ik_table

    @staticmethod
    def _gap(U: Vec, V: Vec, length: float) -> float:
        """mm by which ``|U − Rx(θ)V|`` misses l at its nearest (the batched model's gap)."""
        R = math.hypot(U[2] * V[1] - U[1] * V[2], U[1] * V[1] + U[2] * V[2])
        base = _dot(U, U) + _dot(V, V) - 2 * U[0] * V[0]
        dmax = math.sqrt(max(base + 2 * R, 0.0))
        return length - dmax if length > dmax else length - math.sqrt(max(base - 2 * R, 0.0))

    # -- forward ---------------------------------------------------------------------------
    def _distal(self, q3: float) -> tuple[float, Vec, Vec]:
        """q4, the tip p in the proximal frame and dp/dq3 (through q4), from q3."""
        c3, s3 = math.cos(q3), math.sin(q3)
        RDE = self._turn(3, c3, -s3, self._DE)
        U, GH = self._in(4, _sub(RDE, self._DG)), self._in(4, self._GH)
        q4, _ = _loop(U, GH, self._l5, self._b[3])
        if q4 != q4:
            raise LoopClosureError(4, None, np.array([q3]), self._gap(U, GH, self._l5),
                                   what="q3")
        c4, s4 = math.cos(q4), math.sin(q4)
        n3, n4 = self._n[3], self._n[4]
        k = _cross(n3, RDE)    # d/dq3 R(n3, -q3) DE = -n3 × R(n3, -q3) DE
        dq4 = _loop_rate(U, self._in(4, _scale(-1.0, k)), GH, q4)
        w2 = self._turn(4, c4, s4, self._GI)
        w = _add(w2, self._DG)
        Rw = self._turn(3, c3, s3, w)
        p = _add(Rw, self._OD)
        # dp/dq3 = n3 × R3 w + R3 (n4 × w2) dq4
        dp = _add(_cross(n3, Rw), _scale(dq4, self._turn(3, c3, s3, _cross(n4, w2))))
        return q4, p, dp

    def joints_from_motors(self, motors: object) -> np.ndarray:
        """M2Q: motors (3,) (rad, mm, mm) → joints ``(q1, q2, q3, q4, β)`` (5,) rad.

        Raises
        ------
        LoopClosureError
            Naming the loop that cannot close.
        """
        m1, m2, m3 = (float(x) for x in motors)  # type: ignore[attr-defined]
        q1 = self._r * (m1 - self._o[0])
        c1, s1 = math.cos(q1), math.sin(q1)
        P2, P3 = self._P2, self._P3
        U1 = self._in(1, self._turn(0, c1, -s1, (P2[0], P2[1], P2[2] + m2 - self._o[1])))
        OA = self._in(1, self._OA)
        q2, _ = _loop(U1, OA, self._l2, self._b[0])
        if q2 != q2:
            raise LoopClosureError(1, None, np.array([m1, m2, m3]),
                                   self._gap(U1, OA, self._l2))
        c2, s2 = math.cos(q2), math.sin(q2)
        T = self._turn(1, c2, -s2, self._turn(0, c1, -s1,
                                              (P3[0], P3[1], P3[2] + m3 - self._o[2])))
        U2, AB = self._in(2, _sub(T, self._OA)), self._in(2, self._AB)
        beta, _ = _loop(U2, AB, self._l3, self._b[1])
        if beta != beta:
            raise LoopClosureError(2, None, np.array([m1, m2, m3]),
                                   self._gap(U2, AB, self._l3))
        U3 = self._in(3, _add(self._turn(2, math.cos(beta), math.sin(beta), self._AC),
                              self._OA_OD))
        DF = self._in(3, self._DF)
        q3, _ = _loop(U3, DF, self._l4, self._b[2])
        if q3 != q3:
            raise LoopClosureError(3, None, np.array([m1, m2, m3]),
                                   self._gap(U3, DF, self._l4))
        q4, _, _ = self._distal(q3)
        return np.array([q1, q2, q3, q4, beta])

    def tip_from_motors(self, motors: object) -> np.ndarray:
        """FK: motors (3,) → fingertip (3,) mm, base frame."""
        q1, q2, q3, _, _ = self.joints_from_motors(motors).tolist()
        _, p, _ = self._distal(q3)
        return np.array(self._tip(q1, q2, p))

    def _tip(self, q1: float, q2: float, p: Vec) -> Vec:
        """A proximal-frame vector in the base frame: ``Ry(q1) Rx(q2) p``."""
        return self._turn(0, math.cos(q1), math.sin(q1),
                          self._turn(1, math.cos(q2), math.sin(q2), p))

    # -- inverse ---------------------------------------------------------------------------
    def motors_from_joints(self, joints: object) -> np.ndarray:
        """Q2M: ``(q1, q2, q3, q4, β)`` (5,) rad → motors (3,); uses q1, q2, β.

        Raises
        ------
        LoopClosureError
            When a slider rod cannot reach (loop 1 or 2).
        """
        q = [float(x) for x in joints]  # type: ignore[attr-defined]
        return np.array(self.motors_from_joint_angles(q[0], q[1], q[4]))

    def motors_from_joint_angles(self, q1: float, q2: float, beta: float) -> Vec:
        """Q2M on plain floats: ``(q1, q2, β)`` rad → ``(m1, m2, m3)`` as a tuple (the
        cheapest call, for loops that do their own arithmetic)."""
        A = self._tip(q1, q2, self._OA)
        B = _add(A, self._tip(q1, q2, self._turn(2, math.cos(beta), math.sin(beta), self._AB)))
        out = [self._o[0] + q1 / self._r]
        side2, side3, _ = self.model._inverse()
        for P, pt, length, side, col, loop in ((self._P2, A, self._l2, side2, 1, 1),
                                               (self._P3, B, self._l3, side3, 2, 2)):
            dx, dy = P[0] - pt[0], P[1] - pt[1]
            disc = length * length - dx * dx - dy * dy
            if disc < 0.0:
                raise LoopClosureError(loop, None, np.array([q1, q2, beta]),
                                       length - math.hypot(dx, dy), what="joints")
            out.append(self._o[col] + pt[2] - P[2] + side * math.sqrt(disc))
        return (out[0], out[1], out[2])

    def joints_from_tip(self, tip: object) -> np.ndarray:
        """X2Q: fingertip (3,) mm → joints (5,) rad, the batched model's method for one
        point (safeguarded Newton on ``|X| = |p(q3)|`` from its table, q2 and q1 in closed
        form, two Newton polishing steps).

        Raises
        ------
        UnreachableError
            Outside the workspace.
        """
        X = tuple(float(x) for x in tip)  # type: ignore[attr-defined]
        g, key, rmin, rmax = self._table()
        dist = math.sqrt(_dot(X, X))  # type: ignore[arg-type]
        if not (rmin - 1e-9 <= dist <= rmax + 1e-9):
            self.model.joints_from_tip(np.array(X))  # raises, worded as the batched model
        dist = min(max(dist, rmin), rmax)
        i = min(max(bisect.bisect_left(key, -dist), 1), len(g) - 1)
        lo, hi = g[i - 1], g[i]
        k0, k1 = key[i - 1], key[i]
        q3 = lo + (hi - lo) * ((-dist - k0) / (k1 - k0)) if k1 != k0 else lo
        for _ in range(60):
            _, p, dp = self._distal(q3)
            r = math.sqrt(_dot(p, p))
            f = r - dist
            if f > 0:       # |p| decreases with q3: q3 too small
                lo = max(lo, q3)
            else:
                hi = min(hi, q3)
            d = _dot(p, dp) / r
            step = q3 - f / d if d != 0.0 else math.nan
            new = step if lo < step < hi else 0.5 * (lo + hi)
            done = abs(new - q3) <= 1e-14 or hi - lo <= 1e-14
            q3 = new
            if done:
                break
        _, p, _ = self._distal(q3)
        q1, q2, reached = self._q1_q2(X, p)  # type: ignore[arg-type]
        if not reached:
            # the height is out of reach on this side: the batched model raises with its
            # wording, or (tilted) finds the point on the hyperextended side
            return self.model.joints_from_tip(np.array(X))
        n1, n2 = self._n[0], self._n[1]
        for _ in range(2):   # the closed form loses digits where an acos nears ±1
            _, p, dp = self._distal(q3)
            c1, s1, c2, s2 = math.cos(q1), math.sin(q1), math.cos(q2), math.sin(q2)
            w = self._turn(1, c2, s2, p)
            Xq = self._turn(0, c1, s1, w)
            cols = [_cross(n1, Xq), self._turn(0, c1, s1, _cross(n2, w)), self._tip(q1, q2, dp)]
            step3 = _solve3(cols, _sub(X, Xq))  # type: ignore[arg-type]
            if step3 is None:    # straight finger / tip on the abduction axis
                break
            q1, q2, q3 = q1 + step3[0], q2 + step3[1], q3 + step3[2]
        q4, p, _ = self._distal(q3)
        if self.tilted:
            miss = _sub(self._tip(q1, q2, p), X)  # type: ignore[arg-type]
            if not math.sqrt(_dot(miss, miss)) <= 1e-7:
                # the flexed side misses: the batched model tries the hyperextended one
                # (and raises where neither reaches)
                return self.model.joints_from_tip(np.array(X))
        F = _add(self._turn(3, math.cos(q3), math.sin(q3), self._DF), self._OD)
        beta, _ = _loop(self._in(2, _sub(F, self._OA)), self._in(2, self._AC), self._l4,
                        self.model._beta_branch)
        if beta != beta:
            raise UnreachableError(f"fingertip point {list(X)} mm: loop 3 cannot be run "
                                   "backwards there")
        return np.array([q1, q2, q3, q4, beta])

    def _q1_q2(self, X: Vec, p: Vec) -> tuple[float, float, bool]:
        """q1, q2 with ``X = R(n1, q1) R(n2, q2) p``: the batched model's closed form
        (:meth:`FingerModel._q1_q2`) for one point, and whether such turns exist."""
        n1, n2 = self._n[0], self._n[1]
        d = _dot(n1, n2)
        det = 1.0 - d * d
        a1, a2 = _dot(X, n1), _dot(p, n2)
        alpha, beta = (a1 - d * a2) / det, (a2 - d * a1) / det
        pp = _dot(p, p)
        g2 = (pp - alpha * alpha - beta * beta - 2.0 * d * alpha * beta) / det
        if not g2 >= -(1e-6 if self.tilted else 1e-12) * pp:   # as the batched model
            return 0.0, 0.0, False
        g = math.sqrt(max(g2, 0.0))
        cr = _cross(n1, n2)
        best = (math.inf, 0.0, 0.0)
        for sgn in (1.0, -1.0):
            c = _add(_add(_scale(alpha, n1), _scale(beta, n2)), _scale(sgn * g, cr))
            c2 = math.atan2(_dot(_cross(p, c), n2), _dot(p, c) - a2 * _dot(c, n2))
            c1 = math.atan2(_dot(_cross(c, X), n1), _dot(c, X) - _dot(c, n1) * a1)
            if abs(c1) < best[0]:
                best = (abs(c1), c1, c2)
        return best[1], best[2], True

    def motors_from_tip(self, tip: object, *, check_limits: bool = True) -> np.ndarray:
        """IK: fingertip (3,) mm → motors (3,), via X2Q and Q2M.

        Raises
        ------
        UnreachableError
            Outside the workspace, or (``check_limits``) outside the motor limits.
        """
        q1, q2, _, _, beta = self.joints_from_tip(tip).tolist()
        M = self.motors_from_joint_angles(q1, q2, beta)
        if check_limits:
            for v, (a, b) in zip(M, self._lim, strict=True):
                if not a <= v <= b:
                    raise UnreachableError(
                        f"fingertip point {np.asarray(tip).tolist()} needs motors "
                        f"{[round(x, 4) for x in M]} outside the motor limits "
                        f"{self.model.params.limits.tolist()}")
        return np.array(M)

    # -- straight lines in joint space (the joint planner's per-move work) -----------------
    # Both slider rods are handled in one pass: row 0 is rod l2 at A = Ry(q1)Rx(q2)OA, row 1
    # rod l3 at B = A + Ry(q1)Rx(q2 + β)AB (Rx(q2)Rx(β) = Rx(q2 + β)). Arrays of shape
    # (2, N) halve the numpy calls, which is what a path of ~100 points costs.
    def _line(self, q_cur: object, q_goal: object, s: np.ndarray
              ) -> tuple[np.ndarray, ...]:
        """Per rod, ``u = Rx(angle) V`` (its y, z) and ``w = Ry(q1) u`` (its x, z), (2, N)."""
        a, b = np.asarray(q_cur, dtype=float), np.asarray(q_goal, dtype=float)
        d = b - a
        q1 = a[0] + s * d[0]
        ang = (np.array([[a[1]], [a[1] + a[4]]])
               + np.array([[d[1]], [d[1] + d[4]]]) * s)      # q2 and q2 + β, (2, N)
        c, sn = np.cos(ang), np.sin(ang)
        c1, s1 = np.cos(q1), np.sin(q1)
        uy = c * self._Vy - sn * self._Vz
        uz = sn * self._Vy + c * self._Vz
        return d, q1, c1, s1, uy, uz, c1 * self._Vx + s1 * uz, c1 * uz - s1 * self._Vx

    def _roots(self, ex: np.ndarray, ey: np.ndarray) -> tuple[np.ndarray, ...]:
        """Lateral offsets of each rod's end from its slider axis and the signed root of
        Q2M, (2, N) each.

        Raises
        ------
        LoopClosureError
            At the first sample where a rod cannot reach.
        """
        dx, dy = self._Px - ex, self._Py - ey
        disc = self._rods_L2 - dx * dx - dy * dy
        if not disc.min() >= 0.0:
            rod, k = np.unravel_index(int(np.argmax(~(disc >= 0.0))), disc.shape)
            raise LoopClosureError(int(rod) + 1, int(k), f"sample {k} of the joint line",
                                   math.sqrt(self._rods_L2[rod, 0])
                                   - math.hypot(dx[rod, k], dy[rod, k]), what="at")
        side2, side3, _ = self.model._inverse()
        return dx, dy, np.array([[side2], [side3]]) * np.sqrt(disc)

    def _tilted_line(self, q_cur: object, q_goal: object, s: np.ndarray, rates: bool
                     ) -> tuple[np.ndarray, tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
        """q1 (N,), the rod ends (x, y, z rows of (2, N): A, B) along the joint line and,
        with ``rates``, their derivatives along s: the general form for tilted axes, where
        the turns of q2 and β no longer add up (they are about different axes)."""
        a, b = np.asarray(q_cur, dtype=float), np.asarray(q_goal, dtype=float)
        d = b - a
        q1, q2, beta = a[0] + s * d[0], a[1] + s * d[1], a[4] + s * d[4]
        m = self.model
        w = m._turn(1, q2, m.OA)                                 # OA in the J1 frame
        v = m._turn(1, q2, m._turn(2, beta, m.AB))               # AB in the J1 frame
        A, AB = m._turn(0, q1, w), m._turn(0, q1, v)
        ends = tuple(np.stack([A[:, i], A[:, i] + AB[:, i]]) for i in range(3))
        if not rates:
            return q1, ends, ()
        from spfinger.kinematics import _loops as L

        n1, n2, nb = (m.joint_axis(j) for j in ("q1", "q2", "beta"))
        dA = d[0] * L.cross(n1, A) + d[1] * m._turn(0, q1, L.cross(n2, w))
        dAB = (d[0] * L.cross(n1, AB) + d[1] * m._turn(0, q1, L.cross(n2, v))
               + d[4] * m._to_base(q1, q2, L.cross(nb, m._turn(2, beta, m.AB))))
        return q1, ends, tuple(np.stack([dA[:, i], dA[:, i] + dAB[:, i]]) for i in range(3))

    def motors_on_joint_line(self, q_cur: object, q_goal: object, n: int) -> np.ndarray:
        """Q2M at ``Q_cur + (k/n)(Q_goal − Q_cur)``, k = 0..n: the joint planner's path.

        Parameters
        ----------
        q_cur, q_goal : (5,) joints ``(q1, q2, q3, q4, β)`` rad (q1, q2 and β are used).
        n : number of steps.

        Returns
        -------
        numpy.ndarray, shape (n + 1, 3)
            Motors (rad, mm, mm).

        Raises
        ------
        LoopClosureError
            Where a slider rod cannot reach along the line.
        """
        s = np.arange(n + 1) / n
        if self.tilted:
            q1, (ex, ey, ez), _ = self._tilted_line(q_cur, q_goal, s, rates=False)
        else:
            _, q1, _, _, ey, _, ex, ez = self._line(q_cur, q_goal, s)
            for v in (ex, ey, ez):      # rod ends: A = w₀, B = w₀ + w₁ (in place)
                v[1] += v[0]
        _, _, root = self._roots(ex, ey)
        out = np.empty((n + 1, 3))
        out[:, 0] = self._o[0] + q1 / self._r
        out[:, 1:] = (ez + root + self._rods_offset).T
        return out

    def motor_rates_on_joint_line(self, q_cur: object, q_goal: object, samples: int
                                  ) -> np.ndarray:
        """``dM/ds`` along the joint line at ``s = k/samples``, k = 0..samples, in closed
        form (the derivative of Q2M).

        Returns
        -------
        numpy.ndarray, shape (samples + 1, 3)
            Motor units per unit of s.
        """
        s = np.arange(samples + 1) / samples
        if self.tilted:
            _, (ex, ey, ez), (dex, dey, dez) = self._tilted_line(q_cur, q_goal, s, rates=True)
            dx, dy, root = self._roots(ex, ey)
            out = np.empty((samples + 1, 3))
            out[:, 0] = (np.asarray(q_goal, float)[0] - np.asarray(q_cur, float)[0]) / self._r
            with np.errstate(divide="ignore"):   # a rod at full stretch: infinite rate
                out[:, 1:] = (dez + (dx * dex + dy * dey) / root).T
            return out
        d, _, c1, s1, uy, uz, ex, ez = self._line(q_cur, q_goal, s)
        # d/ds of w = Ry(q1) Rx(angle) V: q1' ŷ×w + angle' Ry(q1)(x̂×u), with
        # ŷ×w = (w_z, 0, −w_x) and x̂×u = (0, −u_z, u_y); summed over the rods for B
        rate = np.array([[d[1]], [d[1] + d[4]]])
        ty, tz = rate * uy, rate * uz
        ey = uy
        for v in (ty, tz, ex, ey, ez):      # rod ends: A = w₀, B = w₀ + w₁ (in place)
            v[1] += v[0]
        dx, dy, root = self._roots(ex, ey)
        dex = d[0] * ez + s1 * ty
        dez = c1 * ty - d[0] * ex
        out = np.empty((samples + 1, 3))
        out[:, 0] = d[0] / self._r
        with np.errstate(divide="ignore"):   # a rod at full stretch: infinite rate
            out[:, 1:] = (dez + (dx * dex - dy * tz) / root).T
        return out
