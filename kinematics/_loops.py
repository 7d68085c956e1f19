"""Batched primitives of the loop-closure model, carrying forward-mode tangents.

Values are arrays of shape (n, 3) (vectors) or (n,) (angles). A tangent is the derivative
of a value with respect to k seed directions: shape (n, 3, k) for a vector, (n, k) for an
angle, or ``None`` when it is identically zero. Constant parameter vectors have tangents of
shape (1, 3, k) that broadcast over the batch.

Every loop is written as ``|U - Rx(θ) V| = l`` in a frame where the unknown rotation is
about x. Its solution and its derivative (implicit function theorem) are in
:func:`solve_loop`; the derivation is in ``docs/kinematics.md``. A joint whose axis is
tilted off the drawing turns by ``R(n, θ) = Q Rx(θ) Qᵀ`` (:class:`AxisFrame`, ``Q x = n``):
its loop is the same loop with U and V expressed in the axis' frame, so it stays in
closed form.
"""

from __future__ import annotations

import numpy as np

__all__ = ["AxisFrame", "add", "cross", "kx", "ky", "rot_x", "rot_y", "rotate_about", "solve_loop"]

Tangent = np.ndarray | None


def _cs(c: np.ndarray, v: np.ndarray) -> np.ndarray:
    # cos/sin of shape (n,) must line up with the batch axis of a (n, 3, k) tangent
    return c[:, None] if v.ndim == 3 else c


def _rows(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``stack([x, y, z], axis=1)`` for y, z of one shape (N[, k]) and x broadcasting to it.

    Written out because np.stack and np.broadcast_to cost more than the arithmetic on the
    batches a fit evaluates (they were a quarter of a calibration's profile).
    """
    out = np.empty((y.shape[0], 3, *y.shape[1:]))
    out[:, 0] = x
    out[:, 1] = y
    out[:, 2] = z
    return out


def rot_x(c: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``Rx(θ) v`` for ``c = cos θ``, ``s = sin θ``; ``v`` of shape (n|1, 3[, k])."""
    cc, ss = _cs(c, v), _cs(s, v)
    v1, v2 = v[:, 1], v[:, 2]
    return _rows(v[:, 0], cc * v1 - ss * v2, ss * v1 + cc * v2)


def rot_y(c: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``Ry(θ) v`` for ``c = cos θ``, ``s = sin θ``; ``v`` of shape (n|1, 3[, k])."""
    cc, ss = _cs(c, v), _cs(s, v)
    v0, v2 = v[:, 0], v[:, 2]
    x = cc * v0 + ss * v2
    out = np.empty((x.shape[0], 3, *x.shape[1:]))
    out[:, 0] = x
    out[:, 1] = v[:, 1]
    out[:, 2] = cc * v2 - ss * v0
    return out


def kx(v: np.ndarray) -> np.ndarray:
    """``d/dθ Rx(θ) v`` at θ = 0, i.e. ``x̂ × v`` = (0, -v_z, v_y)."""
    out = np.empty(v.shape)
    out[:, 0] = 0.0
    out[:, 1] = -v[:, 2]
    out[:, 2] = v[:, 1]
    return out


def ky(v: np.ndarray) -> np.ndarray:
    """``d/dθ Ry(θ) v`` at θ = 0, i.e. ``ŷ × v`` = (v_z, 0, -v_x)."""
    out = np.empty(v.shape)
    out[:, 0] = v[:, 2]
    out[:, 1] = 0.0
    out[:, 2] = -v[:, 0]
    return out


def add(*tangents: Tangent) -> Tangent:
    """Sum of tangents, skipping ``None`` (zero); ``None`` if all are zero."""
    out = None
    for t in tangents:
        if t is not None:
            out = t if out is None else out + t
    return out


def outer(v: np.ndarray, dtheta: Tangent) -> Tangent:
    """Tangent of a vector ``v(θ)`` whose θ-derivative is ``v``: (n, 3) × (n, k)."""
    if dtheta is None:
        return None
    return v[:, :, None] * dtheta[:, None, :]


def rotate_x(c: np.ndarray, s: np.ndarray, v: np.ndarray, dv: Tangent,
             dtheta: Tangent, sign: float = 1.0) -> tuple[np.ndarray, Tangent]:
    """``Rx(sign·θ) v`` and its tangent.

    Rx and its generator commute, so ``d(Rx v) = Rx (dv + sign · kx(v) dθ)``.
    ``c``, ``s`` are cos θ and sin θ (θ itself, not sign·θ).
    """
    ss = sign * s
    out = rot_x(c, ss, v)
    inner = add(dv, None if dtheta is None else sign * outer(kx(v), dtheta))
    return out, (None if inner is None else rot_x(c, ss, inner))


def rotate_y(c: np.ndarray, s: np.ndarray, v: np.ndarray, dv: Tangent,
             dtheta: Tangent, sign: float = 1.0) -> tuple[np.ndarray, Tangent]:
    """``Ry(sign·θ) v`` and its tangent (see :func:`rotate_x`)."""
    ss = sign * s
    out = rot_y(c, ss, v)
    inner = add(dv, None if dtheta is None else sign * outer(ky(v), dtheta))
    return out, (None if inner is None else rot_y(c, ss, inner))


def _dot(a: np.ndarray, da: Tangent) -> Tangent:
    """``a · da`` for a (n, 3) value and a (n|1, 3, k) tangent → (n, k)."""
    if da is None:
        return None
    return a[:, 0, None] * da[:, 0] + a[:, 1, None] * da[:, 1] + a[:, 2, None] * da[:, 2]


class LoopSolution:
    """Result of :func:`solve_loop` for a batch.

    Attributes
    ----------
    theta : (n,) rad, NaN where the loop does not close.
    dtheta : (n, k) or None.
    ratio : (n,) the acos argument ``-C/√(A²+B²)``; the loop closes iff ``|ratio| ≤ 1``
        and ``|ratio|`` is the closure margin (1 = dead centre).
    gap : (n,) mm; 0 where the loop closes, else the rod length minus the nearest
        reachable distance.
    """

    __slots__ = ("dtheta", "gap", "ratio", "theta")

    def __init__(self, theta: np.ndarray, dtheta: Tangent, ratio: np.ndarray,
                 gap: np.ndarray) -> None:
        self.theta = theta
        self.dtheta = dtheta
        self.ratio = ratio
        self.gap = gap


def _sqnorm(v: np.ndarray) -> np.ndarray:
    return v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2]


def loop_coefficients(U: np.ndarray, V: np.ndarray, length: float | np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``A, B, C`` with ``|U - Rx(θ)V|² = l²``  ⇔  ``A sinθ + B cosθ + C = 0``.

    ``V`` may be a single row (1, 3) broadcasting over the batch of ``U`` (n, 3).
    """
    A = U[:, 2] * V[:, 1] - U[:, 1] * V[:, 2]
    B = U[:, 1] * V[:, 1] + U[:, 2] * V[:, 2]
    C = U[:, 0] * V[:, 0] - 0.5 * (_sqnorm(U) + (_sqnorm(V) - length * length))
    return A, B, C


def _component(t: Tangent, i: int, n: int, k: int) -> np.ndarray:
    """Component i (n, k) of a vector tangent (zero for None)."""
    if t is None:
        return np.zeros((n, k))
    return np.broadcast_to(t[:, i, :], (n, k))


def solve_loop(U: np.ndarray, dU: Tangent, V: np.ndarray, dV: Tangent,
               length: float, dlength: np.ndarray | None, sign: int,
               clamp: bool = False) -> LoopSolution:
    """Solve ``|U - Rx(θ) V| = l`` for θ on branch ``sign`` and differentiate it.

    Parameters
    ----------
    U : (n, 3) mm.
    V : (n, 3) or (1, 3) mm (a constant row broadcasts).
    dU, dV : tangents of U, V or None.
    length : rod length l, mm.
    dlength : (k,) tangent of l or None.
    sign : +1 or -1, the branch ``θ = atan2(A, B) ± acos(-C / √(A²+B²))``.
    clamp : bool
        Where the loop does not close, return the nearest configuration instead of NaN:
        the dead centre ``θ = atan2(A, B)`` (or + π) where the rod's ends come closest to
        (or go furthest from) their distance, with its tangent. Continuous across the
        closing boundary, so a solver can step past geometries where a pose locks; the
        ``gap`` still says how far the loop is from closing.

    Returns
    -------
    LoopSolution
        θ wrapped to (-π, π], NaN where the loop does not close (unless ``clamp``).
        Its tangent, by the implicit function theorem on ``f = |W|² - l²``, ``W = U - Rx(θ)V``:
        ``dθ = (W·dU - (Rx(θ)ᵀW)·dV - l dl) / (W · Rx(θ) kx(V))``.
    """
    A, B, C = loop_coefficients(U, V, length)
    R = np.hypot(A, B)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = -C / R
        theta = np.arctan2(A, B) + sign * np.arccos(
            np.clip(ratio, -1.0, 1.0) if clamp else ratio)  # NaN where |ratio| > 1
    # atan2 ∈ (-π, π] and acos ∈ [0, π]: one shift of 2π at most wraps into (-π, π]
    theta -= 2 * np.pi * (theta > np.pi)
    theta += 2 * np.pi * (theta <= -np.pi)
    gap = np.zeros_like(theta)
    bad = ~(np.abs(ratio) <= 1.0)
    if bad.any():
        # distance |U - Rx V| ranges over sqrt(|U|²+|V|²-2UxVx ∓ 2R): the gap is how far l
        # lies outside that range (positive: rod too long)
        Vb = np.broadcast_to(V, U.shape)
        base = _sqnorm(U) + _sqnorm(Vb) - 2 * U[:, 0] * Vb[:, 0]
        dmin = np.sqrt(np.maximum(base - 2 * R, 0.0))
        dmax = np.sqrt(np.maximum(base + 2 * R, 0.0))
        gap = np.where(bad, np.where(length > dmax, length - dmax, length - dmin), 0.0)
    dtheta = None
    if dU is not None or dV is not None or dlength is not None:
        c, s = np.cos(theta), np.sin(theta)
        RV = rot_x(c, s, V)
        W = U - RV
        KV = rot_x(c, s, kx(V))
        denom = W[:, 0] * KV[:, 0] + W[:, 1] * KV[:, 1] + W[:, 2] * KV[:, 2]
        RtW = rot_x(c, -s, W)
        num = add(_dot(W, dU), None if dV is None else -_dot(RtW, dV),
                  None if dlength is None else -length * dlength[None, :])
        with np.errstate(divide="ignore", invalid="ignore"):
            dtheta = num / denom[:, None]
        if clamp and bad.any():
            # θ = atan2(A, B) + const there: dθ = (B dA − A dB) / (A² + B²)
            n, k = dtheta.shape
            Uy, Uz, Vy, Vz = U[:, 1:2], U[:, 2:3], V[:, 1:2], V[:, 2:3]
            dUy, dUz = _component(dU, 1, n, k), _component(dU, 2, n, k)
            dVy, dVz = _component(dV, 1, n, k), _component(dV, 2, n, k)
            dA = dUz * Vy + Uz * dVy - dUy * Vz - Uy * dVz
            dB = dUy * Vy + Uy * dVy + dUz * Vz + Uz * dVz
            dc = (B[:, None] * dA - A[:, None] * dB) / (R * R)[:, None]
            dtheta = np.where(bad[:, None], dc, dtheta)
    return LoopSolution(theta, dtheta, ratio, gap)


def cross(g: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``g × v`` for a constant g (3,) and v (n, 3)."""
    out = np.empty(v.shape)
    out[:, 0] = g[1] * v[:, 2] - g[2] * v[:, 1]
    out[:, 1] = g[2] * v[:, 0] - g[0] * v[:, 2]
    out[:, 2] = g[0] * v[:, 1] - g[1] * v[:, 0]
    return out


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _series(t2: float) -> tuple[float, float, float, float]:
    """``sin t/t, (1−cos t)/t², (t−sin t)/t³`` and cos t from t² (exact at t = 0)."""
    if t2 < 1e-8:
        return (1.0 - t2 / 6.0, 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0, 1.0 - t2 / 2.0)
    t = np.sqrt(t2)
    s, c = np.sin(t), np.cos(t)
    return s / t, (1.0 - c) / t2, (t - s) / (t2 * t), c


class AxisFrame:
    """The frame of a joint axis tilted off the drawing, with its tangents.

    The axis' tilt ``(a, b)`` (the parameter file's ``axes`` convention) is the rotation
    vector ω of ``Q = exp([ω]×)`` that takes the drawn axis to the tilted one: for a
    flexion joint (drawn axis x) ``ω = (0, −b, a)``, so ``Q x = cos t·x + sin t·(a y + b z)/t``;
    for the abduction (drawn axis y) ``ω = (b, 0, −a)``, ``Q y = cos t·y + sin t·(a x + b z)/t``.
    A turn about the tilted axis is ``Q R(θ) Qᵀ`` with R the drawn-axis rotation.
    Derivatives: ``dQ = [J_l(ω) dω]× Q`` with J_l the left Jacobian of SO(3).

    Parameters
    ----------
    angles : (2,) rad, ``(a, b)``.
    abduction : the abduction joint (drawn axis y) rather than a flexion joint (x).
    seeds : the tangents (k,) of a and b (None: not seeded).
    """

    __slots__ = ("Q", "g", "identity", "seeds")

    def __init__(self, angles: np.ndarray, abduction: bool = False,
                 seeds: tuple[np.ndarray | None, np.ndarray | None] = (None, None)) -> None:
        a, b = float(angles[0]), float(angles[1])
        if abduction:
            w, dwa, dwb = np.array([b, 0.0, -a]), np.array([0.0, 0.0, -1.0]), _EX
        else:
            w, dwa, dwb = np.array([0.0, -b, a]), _EZ, np.array([0.0, -1.0, 0.0])
        sinc, cosc, sinc3, _ = _series(a * a + b * b)
        W = _skew(w)
        W2 = W @ W
        self.Q = np.eye(3) + sinc * W + cosc * W2
        Jl = np.eye(3) + cosc * W + sinc3 * W2
        #: the axis' moves per unit of a and b: ``dQ = [g]× Q`` along each
        self.g = (Jl @ dwa, Jl @ dwb)
        self.seeds = seeds
        #: an axis as drawn whose tilts are seeded (a Jacobian at the drawing): only the
        #: tangents' seed terms, no products with Q = I
        self.identity = a == 0.0 and b == 0.0

    def axis(self, abduction: bool = False) -> np.ndarray:
        """The tilted axis (3,)."""
        return self.Q[:, 1 if abduction else 0].copy()

    def into(self, v: np.ndarray, dv: Tangent) -> tuple[np.ndarray, Tangent]:
        """``Qᵀ v`` (the vector in the axis' frame) and its tangent."""
        if self.identity:
            out, d = v, dv
        else:
            out = v @ self.Q
            d = None if dv is None else np.matmul(self.Q.T, dv)
        for g, seed in zip(self.g, self.seeds, strict=True):
            if seed is not None:
                # d(Qᵀ) v = −Qᵀ (g × v)
                gv = cross(g, v) if self.identity else cross(g, v) @ self.Q
                d = add(d, -gv[:, :, None] * seed[None, None, :])
        return out, d

    def out(self, w: np.ndarray, dw: Tangent) -> tuple[np.ndarray, Tangent]:
        """``Q w`` (back in the parent's frame) and its tangent."""
        if self.identity:
            v, d = w, dw
        else:
            v = w @ self.Q.T
            d = None if dw is None else np.matmul(self.Q, dw)
        for g, seed in zip(self.g, self.seeds, strict=True):
            if seed is not None:
                d = add(d, cross(g, v)[:, :, None] * seed[None, None, :])
        return v, d


_EX, _EZ = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])


def rotate_about(frame: AxisFrame | None, c: np.ndarray, s: np.ndarray, v: np.ndarray,
                 dv: Tangent, dtheta: Tangent, sign: float = 1.0, about_y: bool = False
                 ) -> tuple[np.ndarray, Tangent]:
    """A turn by ``sign·θ`` about a joint's axis (x, or y with ``about_y``), tilted by
    ``frame`` (None: as drawn), and its tangent."""
    turn = rotate_y if about_y else rotate_x
    if frame is None:
        return turn(c, s, v, dv, dtheta, sign)
    w, dw = frame.into(v, dv)
    w, dw = turn(c, s, w, dw, dtheta, sign)
    return frame.out(w, dw)


def in_frame(frame: AxisFrame | None, v: np.ndarray, dv: Tangent
             ) -> tuple[np.ndarray, Tangent]:
    """``v`` in a joint axis' frame (itself for a drawn axis)."""
    return (v, dv) if frame is None else frame.into(v, dv)
