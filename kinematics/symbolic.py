"""The same loop-closure model in CasADi, with the parameters as symbols.

It serves three purposes: an independent check of the numpy model and of its hand-derived
Jacobians (here they come from algorithmic differentiation), the source of generated C code
for the finger's microcontroller, and a compiled fast path for one-pose FK + J.

CasADi is imported lazily, inside the functions: ``import kinematics`` stays fast.
"""

from __future__ import annotations

from math import factorial
from typing import Any

from spfinger.kinematics.params import N_PARAMS, PARAM_NAMES, TILT_INDEX, VECTOR_NAMES

__all__ = ["fk_expressions", "fk_function", "fk_jacobian_function"]


def _vec(ca: Any, p: Any, name: str) -> Any:
    i = 3 * VECTOR_NAMES.index(name)
    return p[i : i + 3]


def _rx(ca: Any, a: Any, v: Any) -> Any:
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(v[0], c * v[1] - s * v[2], s * v[1] + c * v[2])


def _ry(ca: Any, a: Any, v: Any) -> Any:
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2])


#: terms of the series of sin t/t and (1 − cos t)/t² in t²: exact to rounding for the
#: tilts a parameter file allows (t ≤ 0.29 rad) and smooth through t = 0, where the
#: closed forms divide by zero
_TERMS = 7


def _axis_frame(ca: Any, a: Any, b: Any, abduction: bool) -> Any:
    """``Q = exp([ω]×)`` (3×3) of a joint axis tilted by (a, b): the numpy model's
    :class:`~spfinger.kinematics._loops.AxisFrame` (ω = (b, 0, −a) for the abduction,
    (0, −b, a) for a flexion joint)."""
    w = ca.vertcat(b, 0, -a) if abduction else ca.vertcat(0, -b, a)
    t2 = a * a + b * b
    sinc = sum((-1) ** k * t2**k / factorial(2 * k + 1) for k in range(_TERMS))
    cosc = sum((-1) ** k * t2**k / factorial(2 * k + 2) for k in range(_TERMS))
    W = ca.skew(w)
    return ca.DM.eye(3) + sinc * W + cosc * ca.mtimes(W, W)


def _solve(ca: Any, U: Any, V: Any, length: Any, sign: int) -> Any:
    """θ with ``|U - Rx(θ)V| = l`` on branch ``sign`` (see ``spfinger.kinematics._loops``)."""
    A = U[2] * V[1] - U[1] * V[2]
    B = U[1] * V[1] + U[2] * V[2]
    C = U[0] * V[0] - 0.5 * (ca.dot(U, U) + ca.dot(V, V) - length * length)
    theta = ca.atan2(A, B) + sign * ca.acos(-C / ca.sqrt(A * A + B * B))
    return ca.atan2(ca.sin(theta), ca.cos(theta))  # wrap to (-π, π] as numpy does


def fk_expressions(m: Any, p: Any, branches: tuple[int, int, int, int]) -> tuple[Any, Any]:
    """Fingertip X (3×1) and joints Q = (q1, q2, q3, q4, β) (5×1) as CasADi expressions.

    Parameters
    ----------
    m : casadi SX/MX, 3×1
        Motor readings (rad, mm, mm).
    p : casadi SX/MX (51×1) or DM
        Parameter vector in :data:`~spfinger.kinematics.params.PARAM_NAMES` order.
    branches : tuple of four ±1
        Assembly mode.
    """
    import casadi as ca

    g = {name: _vec(ca, p, name) for name in VECTOR_NAMES}
    ln = {n: p[PARAM_NAMES.index(n)] for n in ("l2", "l3", "l4", "l5")}
    io = PARAM_NAMES.index("o1")
    o = p[io : io + 3]
    r = p[PARAM_NAMES.index("abduction_ratio")]
    z = ca.vertcat(0, 0, 1)
    # the joint axes q1, q2, β, q3, q4: a turn about one is Q R(θ) Qᵀ, a loop about one
    # is the drawn-axis loop with both vectors in its frame
    Q = [_axis_frame(ca, p[TILT_INDEX + 2 * j], p[TILT_INDEX + 2 * j + 1], j == 0)
         for j in range(5)]

    def turn(j: int, angle: Any, v: Any) -> Any:
        rot = _ry if j == 0 else _rx
        return ca.mtimes(Q[j], rot(ca, angle, ca.mtimes(Q[j].T, v)))

    def solve(j: int, U: Any, V: Any, length: Any, sign: int) -> Any:
        return _solve(ca, ca.mtimes(Q[j].T, U), ca.mtimes(Q[j].T, V), length, sign)

    q1 = r * (m[0] - o[0])
    S2 = g["P2"] + (m[1] - o[1]) * z
    S3 = g["P3"] + (m[2] - o[2]) * z
    q2 = solve(1, turn(0, -q1, S2), g["OA"], ln["l2"], branches[0])
    U2 = turn(1, -q2, turn(0, -q1, S3)) - g["OA"]
    beta = solve(2, U2, g["AB"], ln["l3"], branches[1])
    U3 = g["OA"] + turn(2, beta, g["AC"]) - g["OD"]
    q3 = solve(3, U3, g["DF"], ln["l4"], branches[2])
    U4 = turn(3, -q3, g["DE"]) - g["DG"]
    q4 = solve(4, U4, g["GH"], ln["l5"], branches[3])
    tip_p = g["OD"] + turn(3, q3, g["DG"] + turn(4, q4, g["GI"]))
    X = turn(0, q1, turn(1, q2, tip_p))
    return X, ca.vertcat(q1, q2, q3, q4, beta)


def fk_function(branches: tuple[int, int, int, int], name: str = "spfinger_fk") -> Any:
    """CasADi Function ``(m[3], p[51]) → (X[3], Q[5], J[3×3], dXdp[3×51])``.

    J and dX/dp come from CasADi's algorithmic differentiation.
    """
    import casadi as ca

    m = ca.SX.sym("m", 3)
    p = ca.SX.sym("p", N_PARAMS)
    X, Q = fk_expressions(m, p, branches)
    return ca.Function(name, [m, p], [X, Q, ca.jacobian(X, m), ca.jacobian(X, p)],
                       ["m", "p"], ["X", "Q", "J", "dXdp"])


def fk_jacobian_function(p_value: Any, branches: tuple[int, int, int, int],
                         name: str = "spfinger_fk_jac") -> Any:
    """CasADi Function ``m[3] → (X[3], J[3×3])`` with the parameters folded in as constants.

    This is the one-pose hot path of a controller: CasADi simplifies the expression graph
    once the parameters are numbers, and the result is what the C export compiles.
    """
    import casadi as ca

    m = ca.SX.sym("m", 3)
    X, _ = fk_expressions(m, ca.DM(p_value), branches)
    return ca.Function(name, [m], [X, ca.jacobian(X, m)], ["m"], ["X", "J"])
