"""Joint-space planner: Algorithm 1 of the paper, and its minimum duration computed directly.

Both interpolate linearly in joint space, ``Q_k = Q_cur + (k/n)(Q_goal − Q_cur)``,
``k = 0..n``, and command ``M_k = Q2M(Q_k)`` every ``dt``. Q is the paper's 5-vector
``(q1, q2, q3, q4, β)``; Q2M uses q1, q2 and β (exact everywhere, see kinematics).

- :func:`plan_paper`: the paper's search — start at ``t = max_i |ΔM_i| / v_max,i`` and grow
  ``t`` by ``δ = 0.25 s`` until no step exceeds a motor's speed limit.
- :func:`plan_min_duration`: the "ongoing work" of the paper. The motor path
  ``M(s) = Q2M(Q_cur + s ΔQ)`` is smooth, and by the mean-value theorem every step satisfies
  ``|ΔM_k,i| ≤ max_s |M_i'(s)| / n``; so ``n* = ⌈max_{s,i} |M_i'(s)| / (v_max,i · dt)⌉``
  steps are feasible. ``M'`` is the derivative of Q2M in closed form on a dense sample (its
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
from spfinger.kinematics.single import SinglePose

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


def _max_rate(one: SinglePose, q_cur: np.ndarray, q_goal: np.ndarray,
              vmax: np.ndarray, samples: int = 64) -> tuple[float, float, int]:
    """max over s ∈ [0, 1] and motors of |dM_i/ds| / v_max,i, where in s, and which motor.

    ``dM/ds`` is the closed-form derivative of Q2M along the joint line on a sample of s;
    the peak is refined by a parabola through its sample and the two beside it.
    """
    rates = np.abs(one.motor_rates_on_joint_line(q_cur, q_goal, samples)) / vmax
    k, i = divmod(int(np.argmax(rates)), 3)
    if 0 < k < samples:
        y0, y1, y2 = rates[k - 1, i], rates[k, i], rates[k + 1, i]
        den = y0 - 2 * y1 + y2
        if den < 0:
            return (float(y1 - 0.125 * (y2 - y0) ** 2 / den),
                    (k + 0.5 * (y0 - y2) / den) / samples, i)
    return float(rates[k, i]), k / samples, i


def plan_min_duration(model: FingerModel, m_cur: np.ndarray, q_goal: np.ndarray, *,
                      dt: float = DT) -> JointPlan:
    """The minimum feasible duration, computed directly (see the module docstring).

    The per-move work runs on the model's one-pose maps (:attr:`FingerModel.one_pose`):
    M2Q of the start in plain floats, the rate bound and the motor path in one numpy pass
    each. That one step fewer fails is shown by a step that exceeds, found with four
    one-pose Q2M calls where the motion is fastest; only if none does there is the whole
    path at n − 1 computed and checked.
    """
    vmax = model.params.speed_limits
    one = model.one_pose
    q_cur = one.joints_from_motors(m_cur)
    q_goal = np.asarray(q_goal, dtype=float)
    rate, s_peak, motor = _max_rate(one, q_cur, q_goal, vmax)
    n = max(1, math.ceil(rate / dt - 1e-9))
    checks = 1
    M = one.motors_on_joint_line(q_cur, q_goal, n)
    while not steps_feasible(M, vmax, dt):        # sampling missed a peak: rare
        n += 1
        M = one.motors_on_joint_line(q_cur, q_goal, n)
        checks += 1
    while n > 1 and not _step_exceeds(one, q_cur, q_goal, n - 1, s_peak, motor,
                                      float(vmax[motor] * dt)):
        M_less = one.motors_on_joint_line(q_cur, q_goal, n - 1)
        checks += 1
        if not steps_feasible(M_less, vmax, dt):
            break
        n, M = n - 1, M_less
    return JointPlan(M, n * dt, dt, checks)


def _step_exceeds(one: SinglePose, q_cur: np.ndarray, q_goal: np.ndarray, n: int,
                  s_peak: float, motor: int, limit: float) -> bool:
    """Whether the n-step path has a step of ``motor`` longer than ``limit``, looking only
    at the three steps of its grid around ``s_peak``, where the motion is fastest.

    True is a proof (a step that exceeds, computed exactly); False only means none was
    found there.
    """
    a = q_cur.tolist()
    d = (q_goal - q_cur).tolist()
    k0 = min(max(int(s_peak * n) - 1, 0), max(n - 3, 0))
    prev = None
    for k in range(k0, min(k0 + 4, n + 1)):
        f = k / n
        m = one.motors_from_joint_angles(a[0] + f * d[0], a[1] + f * d[1], a[4] + f * d[4])
        if prev is not None and abs(m[motor] - prev) > limit * (1 + 1e-12):
            return True
        prev = m[motor]
    return False
