"""Task-space planners on a finger: Algorithm 2 as written, and path following.

Both run on anything satisfying :class:`spfinger.planners.interface.Finger`, call the shared
:func:`spfinger.planners.control.motor_velocities` every control period, and stop the motors (and
re-raise) if anything fails mid-run.

- ``paper`` (Algorithm 2): steer at ``v_desired`` along the unit vector to the next waypoint,
  ``Ṁ = J⁻¹ Ẋ`` scaled down uniformly to the speed limits, next waypoint once every
  Cartesian error is ≤ 0.1 mm; at most 50 waypoints (the paper's Arduino).
- ``follow``: a reference point moves along the path at ``v_desired``; command feedforward
  ``v·t(s_ref)`` plus ``k_p·(X_ref − X)``; the one speed-limit factor that scales all
  motors also slows the reference; damped least squares near singularities; a joint-limit
  guard; done when the reference reaches the end and the tip has caught up. With the
  parameter file's calibrated backlash and identified drive model, commands go through the
  model's inverse (:class:`DriveInverse`) and dead bands are taken up at reversals.

Before either, a joint-space move (Algorithm 1, or its direct minimum duration) brings the
finger to the first waypoint; the finger then rests there for a dwell, and again at the end,
so that the start and end points can be measured at rest.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from spfinger.kinematics.errors import InputError, SpfingerError
from spfinger.kinematics.readings import hall_error
from spfinger.planners.control import Kinematics, StepResult, motor_velocities
from spfinger.planners.estimator import AbductionEstimator
from spfinger.planners.interface import Finger
from spfinger.planners.joint import plan_min_duration, plan_paper
from spfinger.planners.paths import Path

__all__ = ["BacklashState", "DriveInverse", "DriveModel", "PlannerError", "TrialLog",
           "backlash_of", "drives_of", "hall_of", "move_joint_space", "run_path"]

MAX_WAYPOINTS = 50
TOLERANCE_MM = 0.1
_DECEL_MM = 0.3     # an approach with a drive model slows to rest over this distance


class PlannerError(SpfingerError, RuntimeError):
    """The planner could not complete (timeout, unreachable start)."""


class BacklashState:
    """Joint-side motor positions from motor-side readings: the play operator.

    The joint stays put while the motor crosses its dead band ``b`` and is dragged ``b/2``
    behind it beyond: ``y ← m − b/2`` when ``m − y > b/2``, ``y ← m + b/2`` when
    ``m − y < −b/2`` (the calibration's convention: approached from below, the joint sits at
    ``reading − b/2``). Fed every reading; starts centred until the motor has moved.

    With ``hall`` (period, (a, c)) the abduction reading is first corrected for the Hall
    interpolation error the calibration identified: the motor sits at
    ``r − a·sin(2πr/P) − c·cos(2πr/P)``.
    """

    def __init__(self, backlash: np.ndarray,
                 hall: tuple[float, np.ndarray] | None = None) -> None:
        self.b = np.asarray(backlash, dtype=float)
        self.hall = hall
        self.y: np.ndarray | None = None

    def motor(self, m: np.ndarray) -> np.ndarray:
        """Motor positions (3,) from readings (3,): the Hall correction, when there is one."""
        m = np.asarray(m, dtype=float)
        if self.hall is None:
            return m
        period, coef = self.hall
        out = m.copy()
        out[0] -= hall_error(m[0], period, coef)
        return out

    def take_up(self, step: StepResult, m: np.ndarray, vmax: np.ndarray,
                crossing_s: np.ndarray, engage: float = 0.02,
                directions: np.ndarray | None = None) -> StepResult:
        """Add to each motor's command the velocity that crosses what is left of its dead
        band in the direction the joint is to move, within ``crossing_s`` (3,) s. With
        ``directions`` (3,) of ±1/0, only towards those (an approach never takes up against
        its own direction when it corrects a hair of overshoot).

        Only motors commanded faster than ``engage`` × their speed limit take part, so a
        motor the path barely uses (the abduction in the flexion plane) is not driven back
        and forth across its dead band by the noise of its command. Each command stays
        within its speed limit; the feedback sees the joint move again once engaged.
        """
        if self.y is None or not np.any(self.b > 0):
            return step
        u = step.velocities
        d = np.where(np.abs(u) > engage * vmax, np.sign(u), 0.0)
        if directions is not None:
            d = np.where(d == directions, d, 0.0)
        # motor-side position the joint needs for moving in direction d, minus where it is
        gap = d * 0.5 * self.b - (self.motor(m) - self.y)
        gap = np.where(d * gap > 0, gap, 0.0)
        v = np.clip(u + gap / crossing_s, -vmax, vmax)
        return StepResult(v, step.scale, step.sigma_min, step.damped, step.guarded)

    def joint(self, m: np.ndarray) -> np.ndarray:
        """Joint-side motor positions (3,) from readings (3,)."""
        m = self.motor(m)
        if self.y is None:
            self.y = m.copy()
        half = 0.5 * self.b
        self.y = np.where(m - self.y > half, m - half,
                          np.where(m - self.y < -half, m + half, self.y))
        return self.y.copy()


@dataclass(frozen=True)
class DriveModel:
    """What each motor's velocity loop does with a command: a steady-state gain, a
    first-order lag and a delay of whole control periods (``v̇ = (g·u(t − d·T) − v)/τ``), as
    identified by :func:`spfinger.calib.drives.identify_drives`.

    Path following sends its commands through the model's inverse
    (:class:`DriveInverse`), so a slow, weak drive (the Hall-only abduction motor) delivers
    on time what the path needs.
    """

    tau_s: np.ndarray                       # (3,) s
    velocity_gain: np.ndarray               # (3,)
    delay_periods: np.ndarray = field(default_factory=lambda: np.zeros(3, int))

    def __post_init__(self) -> None:
        tau = np.asarray(self.tau_s, dtype=float)
        g = np.asarray(self.velocity_gain, dtype=float)
        d = np.asarray(self.delay_periods)
        if tau.shape != (3,) or g.shape != (3,) or d.shape != (3,) or np.any(tau < 0) \
                or np.any(g <= 0) or np.any(d < 0) or np.any(d != np.round(d)):
            raise ValueError(f"a drive model needs three τ ≥ 0, three gains > 0 and three "
                             f"whole delays ≥ 0 (got {self.tau_s}, {self.velocity_gain}, "
                             f"{self.delay_periods})")
        object.__setattr__(self, "tau_s", tau)
        object.__setattr__(self, "velocity_gain", g)
        object.__setattr__(self, "delay_periods", d.astype(int))


def drives_of(params: object) -> DriveModel | None:
    """The identified drive model in a parameter file (None when it has none).

    Raises
    ------
    InputError
        When the file's ``drives`` entry is not a usable model.
    """
    entry = getattr(params, "extra", {}).get("drives")
    if entry is None:
        return None
    try:
        return DriveModel(np.asarray(entry["tau_s"], dtype=float),
                          np.asarray(entry["velocity_gain"], dtype=float),
                          np.asarray(entry.get("delay_periods", [0, 0, 0])))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"not a drive model ({exc})", column="drives") from None


def hall_of(params: object) -> tuple[float, np.ndarray] | None:
    """The calibrated Hall interpolation error of the abduction motor in a parameter file,
    (period, (a, c)), or None when it has none."""
    entry = getattr(params, "extra", {}).get("hall")
    if entry is None:
        return None
    try:
        period = float(entry["period"])
        coef = np.array([float(entry["sin"]), float(entry["cos"])])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"not a Hall error model ({exc})", column="hall") from None
    if not period > 0 or not np.all(np.isfinite(coef)):
        raise InputError("the Hall error needs a positive period and finite coefficients",
                         column="hall", value=entry)
    return period, coef


def backlash_of(params: object) -> np.ndarray:
    """The calibrated backlash in a parameter file (zeros when it has none)."""
    entry = getattr(params, "extra", {}).get("backlash")
    if isinstance(entry, dict) and len(entry.get("values", [])) == 3:
        return np.asarray(entry["values"], dtype=float)
    return np.zeros(3)


@dataclass
class TrialLog:
    """What one run recorded, one row per control period of the task-space phase.

    Attributes
    ----------
    t : (k,) s since the start of the run; phase : (k,) 0 joint move, 1 task space (the
    path), 2 the approach to the start along the path's last segment, 3 holding still at
    the start or the end (the dwell in which the start and end points are measured).
    encoders, commands : (k, 3) readings, and what was commanded (positions in phase 0,
    velocities otherwise).
    model_tip : (k, 3) FK of the (filtered) readings: where the controller believes the
    tip is. reference : (k, 3) the reference point (follow) or the active waypoint (paper).
    scale : (k,) speed-limit factor. task_start : time the task phase began (the end of the
    start dwell); task_end : the finger arrived at the end; rest_start / rest_end : the
    start dwell began / the end dwell ended (equal to task_start / task_end without a dwell).
    """

    t: list[float] = field(default_factory=list)
    phase: list[int] = field(default_factory=list)
    encoders: list[np.ndarray] = field(default_factory=list)
    commands: list[np.ndarray] = field(default_factory=list)
    model_tip: list[np.ndarray] = field(default_factory=list)
    reference: list[np.ndarray] = field(default_factory=list)
    scale: list[float] = field(default_factory=list)
    task_start: float = 0.0
    task_end: float = 0.0
    path_done: float = 0.0      # the path complete by Algorithm 2's 0.1 mm criterion
    rest_start: float = 0.0
    rest_end: float = 0.0
    waypoints_reached: int = 0

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k)) for k in
                ("t", "phase", "encoders", "commands", "model_tip", "reference", "scale")}


def _record(log: TrialLog, t: float, phase: int, m: np.ndarray, cmd: np.ndarray,
            tip: np.ndarray, ref: np.ndarray, scale: float) -> None:
    log.t.append(t)
    log.phase.append(phase)
    log.encoders.append(m)
    log.commands.append(cmd)
    log.model_tip.append(tip)
    log.reference.append(ref)
    log.scale.append(scale)


def move_joint_space(finger: Finger, kin: Kinematics, target_tip: np.ndarray, *,
                     method: str = "min", log: TrialLog | None = None, settle: float = 0.3,
                     backlash: BacklashState | None = None) -> None:
    """Bring the tip to ``target_tip`` with a joint-space plan streamed as positions."""
    model = kin.model
    m0 = finger.read_encoders()
    q_goal = model.joints_from_tip(target_tip)
    m_goal = model.motors_from_joints(q_goal)
    if not model.within_limits(m_goal)[0]:
        raise PlannerError(f"the path start {np.round(target_tip, 3).tolist()} needs motors "
                           f"outside the limits")
    plan = (plan_min_duration if method == "min" else plan_paper)(
        model, m0, q_goal, dt=finger.period)
    for m in list(plan.motors[1:]) + [plan.motors[-1]] * int(round(settle / finger.period)):
        finger.command_positions(m)
        t = finger.sync()
        if log is not None or backlash is not None:
            r = finger.read_encoders()
            if backlash is not None:
                backlash.joint(r)
            if log is not None:
                _record(log, t, 0, r, m, kin.tip(r), target_tip, 1.0)


def _approach(finger: Finger, kin: Kinematics, a: np.ndarray, b: np.ndarray, speed: float,
              kp: float, lim: np.ndarray, vmax: np.ndarray, log: TrialLog,
              tol: float = 0.01, backlash: BacklashState | None = None,
              drives: DriveModel | None = None) -> None:
    """A short straight move a → b in task space, ending settled within ``tol`` of b
    (logged as phase 2). It sets the joints' backlash for what follows. With a drive model
    the commands go through its inverse, and a dead band that the move before left the
    wrong way round is crossed at once, in each motor's direction of approach: otherwise
    the feedback winds up while the joint stands still, the now prompt drive overshoots b,
    and the way back leaves the backlash the wrong way round after all; for the same reason
    the reference then slows to rest over the last ``_DECEL_MM``."""
    inverse = DriveInverse(drives, finger.period) if drives is not None else None
    line = b - a
    length = float(np.linalg.norm(line))
    s = 0.0
    sense: np.ndarray | None = None
    for _ in range(int(10 * (length / speed + 2.0) / finger.period)):
        m = finger.read_encoders()
        X, J = kin.tip_and_jacobian(m if backlash is None else backlash.joint(m))
        ref = a + min(s, length) / length * line
        # with a drive model, slow to rest over the last _DECEL_MM: a prompt drive then stops
        # at b instead of coasting past it and creeping back through its dead band
        v = speed if inverse is None else \
            min(speed, speed * float(np.sqrt(max(length - s, 0.0) / _DECEL_MM)))
        ff = v * line / length if s < length else np.zeros(3)
        step = motor_velocities(J, ff + kp * (ref - X), m, lim, vmax)
        cmd = step.velocities
        if inverse is not None:
            if backlash is not None:
                if sense is None:
                    u = np.linalg.solve(J, line / length) * speed
                    sense = np.where(np.abs(u) > 0.02 * vmax, np.sign(u), 0.0)
                cmd = backlash.take_up(step, m, vmax, np.full(3, 3 * finger.period),
                                       directions=sense).velocities
            cmd = inverse.command(cmd, vmax)
            inverse.sent(cmd)
        s += step.scale * v * finger.period
        finger.command_velocities(cmd)
        t = finger.sync()
        _record(log, t, 2, m, cmd, X, ref, step.scale)
        if s >= length and np.linalg.norm(b - X) <= tol:
            return
    raise PlannerError("the approach to the path start did not settle")


def _hold(finger: Finger, kin: Kinematics, point: np.ndarray, seconds: float,
          log: TrialLog, backlash: BacklashState | None) -> None:
    """Hold still (zero velocity) for ``seconds``, logged as phase 3."""
    zero = np.zeros(3)
    for _ in range(int(round(seconds / finger.period))):
        m = finger.read_encoders()
        X, _ = kin.tip_and_jacobian(m if backlash is None else backlash.joint(m))
        finger.command_velocities(zero)
        t = finger.sync()
        _record(log, t, 3, m, zero, X, point, 1.0)


def _follow_step(path: Path, s: float, speed: float, corr: np.ndarray, m: np.ndarray,
                 J: np.ndarray, lim: np.ndarray, vmax: np.ndarray, damping: float,
                 sigma_threshold: float, lead: float) -> StepResult:
    """Path following's control step: feedforward along the path previewed by ``lead`` s,
    plus the (capped) correction, solved for the motors."""
    tan = path.tangent_at(np.array([min(s + speed * lead, path.length)]))[0]
    ff = speed * tan if s < path.length else np.zeros(3)
    return motor_velocities(J, ff + corr, m, lim, vmax, damping=damping,
                            sigma_threshold=sigma_threshold,
                            guard_margin=0.002 * (lim[:, 1] - lim[:, 0]))


class DriveInverse:
    """Commands that make the drives' velocity loops reach a target velocity at the end of
    the period the command takes effect in: the discrete inverse of the :class:`DriveModel`,
    ``u = (v* − α·v̂)/(g·(1 − α))`` with ``α = e^(−T/τ)``, where ``v̂`` is each motor's
    velocity when the command starts to act — predicted by the same model from the commands
    sent (the last ``d`` of which are still in flight). Clipped to the speed limits."""

    def __init__(self, model: DriveModel, period: float) -> None:
        tau = model.tau_s
        with np.errstate(divide="ignore"):
            self.alpha = np.where(tau > 0, np.exp(-period / np.where(tau > 0, tau, 1.0)), 0.0)
        self.g = model.velocity_gain
        self.delay = model.delay_periods
        self.v = np.zeros(3)                      # velocity now
        self.queue = np.zeros((int(self.delay.max()), 3))   # in flight, oldest first

    def _advance(self, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.g * u * (1.0 - self.alpha) + self.alpha * v

    def _at_effect(self) -> np.ndarray:
        """Velocity (3,) when a command sent now starts to act (after its delay)."""
        v = self.v.copy()
        n = self.queue.shape[0]
        for i in range(n):
            # motor k's command i of the queue acts before the new one iff i ≥ n − d_k
            acts = i >= n - self.delay
            v = np.where(acts, self._advance(v, self.queue[i]), v)
        return v

    def command(self, target: np.ndarray, vmax: np.ndarray) -> np.ndarray:
        """The command (3,) for ``target`` velocities at the end of the period in which it
        acts, within ``vmax``; call :meth:`sent` with what was finally sent."""
        u = (target - self.alpha * self._at_effect()) / (self.g * (1.0 - self.alpha))
        return np.clip(u, -vmax, vmax)

    def sent(self, u: np.ndarray) -> None:
        """Advance the model by one period after the command ``u`` was sent."""
        u = np.asarray(u, dtype=float)
        n = self.queue.shape[0]
        if n == 0:
            self.v = self._advance(self.v, u)
            return
        # what acts during this period: for motor k the command sent d_k periods ago
        acting = np.array([u[k] if self.delay[k] == 0 else self.queue[n - self.delay[k], k]
                           for k in range(3)])
        self.v = self._advance(self.v, acting)
        self.queue = np.vstack([self.queue[1:], u[None, :]])


def run_path(finger: Finger, kin: Kinematics, path: Path, speed: float, *,
             mode: str = "follow", estimator: bool = False, joint_method: str = "min",
             kp: float = 8.0, damping: float = 2.0, sigma_threshold: float = 5.0,
             finish_tolerance: float = 0.01, approach_mm: float = 1.0,
             lead_s: float = 0.02, backlash: np.ndarray | None = None,
             drives: DriveModel | bool | None = True, take_up_backlash: bool = True,
             dwell_s: float = 0.5, timeout: float | None = None,
             on_step: Callable[[TrialLog], None] | None = None) -> TrialLog:
    """Run ``path`` at ``speed`` mm/s; returns the log.

    Parameters
    ----------
    mode : {"follow", "paper"}
    estimator : filter the abduction reading with :class:`AbductionEstimator`.
    kp : follow mode's position gain, 1/s.
    finish_tolerance : follow mode holds the end until the tip is this close (mm).
    backlash : (3,) follow mode's backlash compensation (default: the controller's parameter
        file's calibrated ``backlash``, zeros when it has none).
    lead_s : follow mode's feedforward previews the path this long ahead (s), so that
        drives with a lagging velocity loop turn corners on time (about their time constant;
        the default suits the sliders' 15 ms). Used when there is no drive model.
    drives : follow mode's model of the drives (:class:`DriveModel`): commands go through
        its inverse (:class:`DriveInverse`), so each motor reaches the velocity the path
        needs by the end of the period despite its lag and gain. True (default): the
        parameter file's identified ``drives`` when it has them; None or False: no model
        (the ``lead_s`` preview instead, gains taken as 1).
    take_up_backlash : with a drive model, follow mode crosses a motor's dead band quickly
        when the path reverses it (:meth:`BacklashState.take_up`) instead of waiting for the
        feedback to push it through while the joint stands still.
    approach_mm : follow mode first reaches a point this far back along the path's first
        segment (closed path: its last segment) and arrives at the start along it, so every
        joint's backlash sits on the side the path needs — and, on a closed path, on the same
        side at the start as at the end (0: straight to the start).
    damping, sigma_threshold : damped least squares (follow mode), mm/s of the speed-scaled
        Jacobian (see :func:`spfinger.planners.control.motor_velocities`).
    dwell_s : hold still this long at the start before the path and at the end after it
        (both planners): a camera then sees the start and end points at rest for several
        frames, so they are measured by averaging rather than from one frame that carries
        the pixel noise and the joints' play (0: no dwell, the paper's single frames).
    timeout : s of task phase (default: 3 × the nominal duration + 5 s).

    Raises
    ------
    PlannerError
        Timeout, or a start outside the limits. Any exception stops the motors first.
    """
    if mode not in ("follow", "paper"):
        raise ValueError(f"unknown mode {mode!r} (follow or paper)")
    if dwell_s < 0:
        raise ValueError(f"dwell_s must be ≥ 0 (got {dwell_s})")
    wp = path.waypoints
    if mode == "paper" and len(wp) > MAX_WAYPOINTS:
        raise PlannerError(f"the paper's planner takes at most {MAX_WAYPOINTS} waypoints")
    params = kin.params
    vmax, lim = params.speed_limits, params.limits
    log = TrialLog()
    limit = timeout if timeout is not None else 3 * path.length / speed + 5.0
    bl = BacklashState(backlash_of(params) if backlash is None else backlash,
                       hall_of(params)) if mode == "follow" else None
    dm = drives_of(params) if drives is True else (drives or None)
    try:
        if mode == "follow" and approach_mm > 0:
            # arrive at the start moving the way the path will (open path: its first
            # segment) or the way it ends (closed path: its last segment, so that start and
            # end see the same backlash)
            d = (wp[-1] - wp[-2]) if path.closed else (wp[1] - wp[0])
            d = d / np.linalg.norm(d)
            pre = wp[0] - approach_mm * d
            move_joint_space(finger, kin, pre, method=joint_method, log=log, backlash=bl)
            _approach(finger, kin, pre, wp[0], speed, kp, lim, vmax, log, backlash=bl, drives=dm)
        else:
            move_joint_space(finger, kin, wp[0], method=joint_method, log=log, backlash=bl)
        est = AbductionEstimator(finger.period) if estimator else None
        inverse = DriveInverse(dm, finger.period) if dm is not None and mode == "follow" \
            else None
        log.rest_start = log.t[-1] if log.t else 0.0
        _hold(finger, kin, wp[0], dwell_s, log, bl)
        log.task_start = log.t[-1] if log.t else 0.0
        cmd = np.zeros(3)
        s_ref, k_wp = 0.0, 1
        t = log.task_start
        while True:
            m = finger.read_encoders()
            if est is not None:
                m = m.copy()
                m[0], _ = est.step(m[0], cmd[0])
            X, J = kin.tip_and_jacobian(m if bl is None else bl.joint(m))
            if mode == "paper":
                E = wp[k_wp] - X
                while np.all(np.abs(E) <= TOLERANCE_MM):
                    k_wp += 1
                    log.waypoints_reached = k_wp - 1
                    if k_wp >= len(wp):
                        break
                    E = wp[k_wp] - X
                if k_wp >= len(wp):
                    break
                xdot = E / np.linalg.norm(E) * speed
                step = motor_velocities(J, xdot, m, lim, vmax)
                ref = wp[k_wp]
            else:
                ref = path.point_at(np.array([s_ref]))[0]
                # the correction is capped: where the tip cannot follow (a limit, a
                # singularity) a growing error must not turn into a lunge
                corr = kp * (ref - X)
                nc = float(np.linalg.norm(corr))
                if nc > speed:
                    corr *= speed / nc
                solve = functools.partial(_follow_step, path, s_ref, speed, corr, m, J, lim,
                                          vmax, damping, sigma_threshold)
                # with a drive model the inverse below cancels the lag: the target is the
                # velocity when the command has acted; without, the preview makes up for it
                step = solve(lead_s if dm is None
                             else finger.period * (1 + int(dm.delay_periods.max())))
                if bl is not None and inverse is not None and take_up_backlash:
                    # (without a drive model the lag would turn the burst into a swing)
                    step = bl.take_up(step, m, vmax, np.full(3, 3 * finger.period))
                if inverse is not None:
                    step = StepResult(inverse.command(step.velocities, vmax), step.scale,
                                      step.sigma_min, step.damped, step.guarded)
                s_ref = min(path.length, s_ref + step.scale * speed * finger.period)
                if s_ref >= path.length and not log.path_done and \
                        np.all(np.abs(ref - X) <= TOLERANCE_MM):
                    log.path_done = t
                if s_ref >= path.length and np.linalg.norm(ref - X) <= finish_tolerance:
                    log.waypoints_reached = len(wp) - 1
                    break
            cmd = step.velocities
            if inverse is not None:
                inverse.sent(cmd)
            finger.command_velocities(cmd)
            t = finger.sync()
            _record(log, t, 1, m, cmd, X, ref, step.scale)
            if on_step is not None:
                on_step(log)
            if t - log.task_start > limit:
                raise PlannerError(f"{mode} planner did not finish {path.name} within "
                                   f"{limit:.1f} s")
        if not log.path_done:
            log.path_done = t
        if mode == "follow" and path.closed and approach_mm > 0:
            # unidirectional positioning: land on the end the way the start was reached
            # (back off along the last segment, come in again), so both see one backlash
            d = (wp[-1] - wp[-2]) / np.linalg.norm(wp[-1] - wp[-2])
            pre = wp[-1] - approach_mm * d
            _approach(finger, kin, wp[-1], pre, speed, kp, lim, vmax, log, backlash=bl, drives=dm)
            _approach(finger, kin, pre, wp[-1], speed, kp, lim, vmax, log, backlash=bl, drives=dm)
            t = log.t[-1]
        finger.command_velocities(np.zeros(3))
        finger.sync()
        log.task_end = t
        _hold(finger, kin, wp[-1], dwell_s, log, bl)
        log.rest_end = log.t[-1] if dwell_s > 0 else t
        return log
    except BaseException:
        finger.stop()
        raise
