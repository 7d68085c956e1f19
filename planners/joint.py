"""Joint-space planner: Algorithm 1 of the paper, and its minimum duration computed directly.

Both interpolate linearly in joint space, ``Q_k = Q_cur + (k/n)(Q_goal − Q_cur)``,
``k = 0..n``, and command ``M_k = Q2M(Q_k)`` every ``dt``. Q is the paper's 5-vector
``(q1, q2, q3, q4, β)``; Q2M uses q1, q2 and β (exact everywhere, see kinematics).

- :func:`plan_paper`: the paper's search — start at ``t = max_i |ΔM_i| / v_max,i`` and grow
  ``t`` by ``δ = 0.25 s`` until no step exceeds a motor's speed limit.
- :func:`plan_min_duration`: the "ongoing work" of the paper. The motor path
  ``M(s) = Q2M(Q_cur + s ΔQ)`` is smooth, and by the mean-value theorem every step satisfies
  ``|ΔM_k,i| ≤ max_s |M_i'(s)| / n``; so ``n* = ⌈max_{s,i} |M_i'(s)| / (v_max,i · dt)⌉``
  steps are feasible. ``M'`` comes from the model's joint Jacobian on a dense sample (its
  peak refined by a parabola), then the exact
  step check of the paper decides: n* is lowered while n* − 1 still passes and raised in the
  rare case sampling missed a peak, so the result is feasible and no feasible n is smaller
  by one — minimal to within one control step, without the search.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spfinger.kinematics import FingerModel

__all__ = ["JointPlan", "plan_min_duration", "plan_paper", "steps_feasible"]

DT = 0.01
DELTA = 0.25


@dataclass(frozen=True)
class JointPlan:
    """A motor-space trajectory: ``motors[k]`` is commanded at ``k·dt``.

    Attributes
    ----------
    motors : (n + 1, 3); duration : n·dt s; dt : s; iterations : duration guesses tried.
    """

    motors: np.ndarray
    duration: float
    dt: float
    iterations: int


def _motor_path(model: FingerModel, q_cur: np.ndarray, q_goal: np.ndarray, n: int
                ) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n + 1)[:, None]
    return model.motors_from_joints(q_cur + s * (q_goal - q_cur))


def steps_feasible(motors: np.ndarray, vmax: np.ndarray, dt: float, tol: float = 1e-12
                   ) -> bool:
    """The paper's check: no step exceeds any motor's speed limit."""
    speed = np.abs(np.diff(motors, axis=0)) / dt
    return bool(np.all(speed <= vmax * (1 + tol)))


def plan_paper(model: FingerModel, m_cur: np.ndarray, q_goal: np.ndarray, *,
               dt: float = DT, delta: float = DELTA, max_iterations: int = 10_000
               ) -> JointPlan:
    """Algorithm 1 as written."""
    vmax = model.params.speed_limits
    q_cur = model.joints_from_motors(m_cur)
    q_goal = np.asarray(q_goal, dtype=float)
    m_goal = model.motors_from_joints(q_goal)
    t = float(np.max(np.abs(m_goal - m_cur) / vmax))
    for it in range(1, max_iterations + 1):
        n = max(1, math.ceil(t / dt - 1e-9))
        M = _motor_path(model, q_cur, q_goal, n)
        if steps_feasible(M, vmax, dt):
            return JointPlan(M, n * dt, dt, it)
        t += delta
    raise RuntimeError("joint-space planner found no feasible duration")


def _max_rate(model: FingerModel, q_cur: np.ndarray, q_goal: np.ndarray,
              vmax: np.ndarray, samples: int = 64) -> float:
    """max over s ∈ [0, 1] and motors of |dM_i/ds| / v_max,i.

    ``dM/ds = (∂(q1, q2, β)/∂M)⁻¹ · Δ(q1, q2, β)``: the joint Jacobian of the model,
    inverted, in one batched pass over the samples; the peak is refined by a parabola
    through its sample and the two beside it.
    """
    s = np.linspace(0.0, 1.0, samples + 1)
    dq = q_goal - q_cur
    M = model.motors_from_joints(q_cur + s[:, None] * dq)
    dQdM = model.evaluate(M, motor_jacobian=True).d_joints_d_motors[:, [0, 1, 4], :]
    dMds = np.linalg.solve(dQdM, np.broadcast_to(dq[[0, 1, 4]], (s.size, 3))[:, :, None])
    r = np.max(np.abs(dMds[:, :, 0]) / vmax, axis=1)
    k = int(np.argmax(r))
    if 0 < k < samples:
        y0, y1, y2 = r[k - 1], r[k], r[k + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            return float(y1 - 0.125 * (y2 - y0) ** 2 / den)
    return float(r[k])


def plan_min_duration(model: FingerModel, m_cur: np.ndarray, q_goal: np.ndarray, *,
                      dt: float = DT) -> JointPlan:
    """The minimum feasible duration, computed directly (see the module docstring)."""
    vmax = model.params.speed_limits
    q_cur = model.joints_from_motors(m_cur)
    q_goal = np.asarray(q_goal, dtype=float)
    n = max(1, math.ceil(_max_rate(model, q_cur, q_goal, vmax) / dt - 1e-9))
    checks = 0
    M = _motor_path(model, q_cur, q_goal, n)
    checks += 1
    while not steps_feasible(M, vmax, dt):        # sampling missed a peak: rare
        n += 1
        M = _motor_path(model, q_cur, q_goal, n)
        checks += 1
    while n > 1:
        M_less = _motor_path(model, q_cur, q_goal, n - 1)
        checks += 1
        if not steps_feasible(M_less, vmax, dt):
            break
        n, M = n - 1, M_less
    return JointPlan(M, n * dt, dt, checks)
