"""The control step both task-space planners share.

``motor_velocities`` turns a desired fingertip velocity into motor velocities: solve
``J Ṁ = Ẋ`` (exactly, as the paper does, or by damped least squares near singularities),
guard the joint limits (a motor at its limit may only move back inside), and scale every
motor by one factor so none exceeds its speed limit — the direction of the fingertip
velocity is kept. FK and J come from a :class:`Kinematics` object: the compiled one-pose
path when a C compiler is there (a few µs), else the numpy model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spfinger.kinematics import FingerModel
from spfinger.planners.paths import Path

__all__ = ["Kinematics", "StepResult", "motor_velocities"]


class Kinematics:
    """FK + J of one pose, as fast as this machine allows."""

    def __init__(self, model: FingerModel, compiled: bool = True) -> None:
        self.model = model
        self.params = model.params
        self._fast = None
        if compiled:
            from spfinger.kinematics.compiled import CompiledFK, CompilerUnavailable

            try:
                self._fast = CompiledFK(model)
            except CompilerUnavailable:
                self._fast = None

    def tip_and_jacobian(self, motors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._fast is not None:
            return self._fast.tip_and_jacobian(motors)
        ev = self.model.evaluate(motors, motor_jacobian=True)
        return ev.tip[0], ev.d_tip_d_motors[0]

    def tip(self, motors: np.ndarray) -> np.ndarray:
        return self.tip_and_jacobian(motors)[0]


@dataclass(frozen=True)
class StepResult:
    """One control step: the motor velocities to command and what limited them.

    Attributes
    ----------
    velocities : (3,) rad/s, mm/s, mm/s.
    scale : the common factor (≤ 1) applied so no motor exceeds its speed limit.
    sigma_min : smallest singular value of the speed-scaled J (mm/s at full motor speed).
    damped : whether damped least squares was used.
    guarded : which motors the joint-limit guard stopped.
    """

    velocities: np.ndarray
    scale: float
    sigma_min: float
    damped: bool
    guarded: np.ndarray


def motor_velocities(J: np.ndarray, xdot: np.ndarray, motors: np.ndarray,
                     limits: np.ndarray, vmax: np.ndarray, *, damping: float = 0.0,
                     sigma_threshold: float = 0.0, guard_margin: np.ndarray | None = None
                     ) -> StepResult:
    """Motor velocities for fingertip velocity ``xdot`` (mm/s) at ``motors``.

    Parameters
    ----------
    J : (3, 3) ∂X/∂M at ``motors``.
    limits : (3, 2) motor limits; vmax : (3,) speed limits.
    damping : λ of damped least squares, in mm/s of the speed-scaled Jacobian; used only
        when its σmin falls below ``sigma_threshold`` (0: never — the paper's J⁻¹).
    guard_margin : (3,) distance to a limit (rad, mm, mm) inside which a motor may not move
        further out (default 0: only at the limit itself).
    """
    # work with the speed-scaled Jacobian: unit-consistent, and its σ are mm/s at full speed
    Js = J * vmax
    sv = np.linalg.svd(Js, compute_uv=False)
    smin = float(sv[-1])
    damped = damping > 0 and smin < sigma_threshold
    if damped:
        # λ fades in as σmin drops below the threshold (Nakamura & Hanafusa)
        lam2 = damping**2 * (1.0 - (smin / sigma_threshold) ** 2)
        u = Js.T @ np.linalg.solve(Js @ Js.T + lam2 * np.eye(3), xdot)
    else:
        u = np.linalg.solve(Js, xdot)
    mdot = u * vmax
    margin = np.zeros(3) if guard_margin is None else guard_margin
    out_lo = (motors <= limits[:, 0] + margin) & (mdot < 0)
    out_hi = (motors >= limits[:, 1] - margin) & (mdot > 0)
    guarded = out_lo | out_hi
    mdot = np.where(guarded, 0.0, mdot)
    ratio = np.max(np.abs(mdot) / vmax)
    scale = 1.0 if ratio <= 1.0 else 1.0 / float(ratio)
    return StepResult(mdot * scale, scale, smin, bool(damped), guarded)


def max_path_speed(model: FingerModel, path: Path, speed_limits: np.ndarray,
                   samples: int = 200) -> float:
    """The highest constant fingertip speed (mm/s) along ``path`` that no motor exceeds
    its speed limit for, by the model's Jacobian at ``samples`` points along the path.

    Parameters
    ----------
    model : the controller's model (its IK places the samples).
    path : the fingertip path (mm, base frame).
    speed_limits : (3,) rad/s, mm/s, mm/s.

    Returns
    -------
    float
        mm/s; ``inf`` when no motor moves along the path.

    Raises
    ------
    spfinger.kinematics.errors.UnreachableError
        When a point of the path is outside the workspace.
    """
    s = np.linspace(0.0, path.length, samples)
    motors = model.motors_from_tip(path.point_at(s), check_limits=False)
    J = model.jacobian_tip_motors(motors)
    dm_ds = np.linalg.solve(J, path.tangent_at(s)[..., None])[..., 0]   # per mm of arc
    per_speed = np.max(np.abs(dm_ds) / np.asarray(speed_limits, dtype=float), axis=1)
    worst = float(np.max(per_speed))
    return float("inf") if worst == 0 else 1.0 / worst
