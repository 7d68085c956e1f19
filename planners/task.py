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
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from spfinger.kinematics.errors import InputError, SpfingerError
from spfinger.planners.control import Kinematics, StepResult, motor_velocities
from spfinger.planners.drive_model import (
    BacklashState,
    DriveInverse,
    DriveModel,
    backlash_of,
    drives_of,
    hall_of,
)
from spfinger.planners.estimator import AbductionEstimator
from spfinger.planners.interface import Finger
from spfinger.planners.joint import plan_min_duration, plan_paper
from spfinger.planners.paths import Path

__all__ = ["BacklashState", "DriveInverse", "DriveModel", "PaperPlanner", "PathFollower",
           "PlannerError", "TaskPlanner", "TrialLog", "backlash_of", "drives_of", "hall_of",
           "move_joint_space", "run_path", "run_planner"]

MAX_WAYPOINTS = 50
TOLERANCE_MM = 0.1
_DECEL_MM = 0.3     # an approach with a drive model slows to rest over this distance


class PlannerError(SpfingerError, RuntimeError):
    """The planner could not complete (timeout, unreachable start)."""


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
    q_goal = model.one_pose.joints_from_tip(target_tip)
    m_goal = model.one_pose.motors_from_joints(q_goal)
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


class TaskPlanner(ABC):
    """One task-space planner: how it reaches the start, what it commands each control
    period, and how it ends. :func:`run_path` supplies everything around it (the joint
    move, the dwells, logging, the timeout, stopping the motors on failure), so a new
    planner is a small subclass.

    Attributes
    ----------
    name : the mode's name (``paper``, ``follow``).
    backlash : the joints' backlash state, or None when the planner does not model it.
    """

    name = "task"
    backlash: BacklashState | None = None

    def __init__(self, finger: Finger, kin: Kinematics, path: Path, speed: float,
                 log: TrialLog) -> None:
        self.finger, self.kin, self.path, self.speed, self.log = finger, kin, path, speed, log
        self.lim, self.vmax = kin.params.limits, kin.params.speed_limits

    def reach_start(self, joint_method: str) -> None:
        """Bring the tip to the path's start (default: a joint-space move)."""
        move_joint_space(self.finger, self.kin, self.path.waypoints[0], method=joint_method,
                         log=self.log, backlash=self.backlash)

    @abstractmethod
    def step(self, m: np.ndarray, X: np.ndarray, J: np.ndarray, t: float
             ) -> tuple[StepResult, np.ndarray] | None:
        """The motor velocities for this period and the reference point, or None when the
        path is complete. ``m``: readings (3,); ``X``: the model tip; ``J``: ∂X/∂M there."""

    def sent(self, cmd: np.ndarray) -> None:  # noqa: B027 - an optional hook
        """Told what was finally commanded this period."""

    def finish(self) -> None:  # noqa: B027 - an optional hook
        """After the path, before the end dwell (default: nothing)."""


class PaperPlanner(TaskPlanner):
    """Algorithm 2 as the paper wrote it: steer at the desired speed along the unit vector
    to the next waypoint, ``Ṁ = J⁻¹ Ẋ`` scaled down uniformly to the speed limits; the next
    waypoint once every Cartesian error is ≤ 0.1 mm; at most 50 waypoints."""

    name = "paper"

    def __init__(self, finger: Finger, kin: Kinematics, path: Path, speed: float,
                 log: TrialLog) -> None:
        if len(path.waypoints) > MAX_WAYPOINTS:
            raise PlannerError(f"the paper's planner takes at most {MAX_WAYPOINTS} waypoints")
        super().__init__(finger, kin, path, speed, log)
        self.k_wp = 1

    def step(self, m: np.ndarray, X: np.ndarray, J: np.ndarray, t: float
             ) -> tuple[StepResult, np.ndarray] | None:
        wp = self.path.waypoints
        E = wp[self.k_wp] - X
        while np.all(np.abs(E) <= TOLERANCE_MM):
            self.k_wp += 1
            self.log.waypoints_reached = self.k_wp - 1
            if self.k_wp >= len(wp):
                return None
            E = wp[self.k_wp] - X
        xdot = E / np.linalg.norm(E) * self.speed
        return motor_velocities(J, xdot, m, self.lim, self.vmax), wp[self.k_wp]


@dataclass
class FollowSettings:
    """Path following's gains and options (see :func:`run_path` for each)."""

    kp: float = 8.0
    damping: float = 2.0
    sigma_threshold: float = 5.0
    finish_tolerance: float = 0.01
    approach_mm: float = 1.0
    lead_s: float = 0.02
    backlash: np.ndarray | None = None
    drives: DriveModel | bool | None = True
    take_up_backlash: bool = True


class PathFollower(TaskPlanner):
    """A reference point moves along the path at the desired speed; the command is the
    feedforward ``v·t(s_ref)`` plus ``k_p·(X_ref − X)`` (capped), solved with damped least
    squares near singularities and a joint-limit guard; the one speed-limit factor that
    scales all motors also slows the reference. With the parameter file's backlash and drive
    model, commands go through the model's inverse and dead bands are taken up at
    reversals. Done when the reference reaches the end and the tip has caught up."""

    name = "follow"

    def __init__(self, finger: Finger, kin: Kinematics, path: Path, speed: float,
                 log: TrialLog, settings: FollowSettings | None = None) -> None:
        super().__init__(finger, kin, path, speed, log)
        self.cfg = cfg = settings or FollowSettings()
        params = kin.params
        self.backlash = BacklashState(backlash_of(params) if cfg.backlash is None
                                      else cfg.backlash, hall_of(params))
        self.drives = drives_of(params) if cfg.drives is True else (cfg.drives or None)
        self.inverse: DriveInverse | None = None
        self.s_ref = 0.0

    def _approach(self, a: np.ndarray, b: np.ndarray) -> None:
        _approach(self.finger, self.kin, a, b, self.speed, self.cfg.kp, self.lim, self.vmax,
                  self.log, backlash=self.backlash, drives=self.drives)

    def reach_start(self, joint_method: str) -> None:
        wp, cfg = self.path.waypoints, self.cfg
        if cfg.approach_mm > 0:
            # arrive at the start moving the way the path will (open path: its first
            # segment) or the way it ends (closed path: its last segment, so that start and
            # end see the same backlash)
            d = (wp[-1] - wp[-2]) if self.path.closed else (wp[1] - wp[0])
            d = d / np.linalg.norm(d)
            pre = wp[0] - cfg.approach_mm * d
            move_joint_space(self.finger, self.kin, pre, method=joint_method, log=self.log,
                             backlash=self.backlash)
            self._approach(pre, wp[0])
        else:
            super().reach_start(joint_method)
        if self.drives is not None:
            self.inverse = DriveInverse(self.drives, self.finger.period)

    def step(self, m: np.ndarray, X: np.ndarray, J: np.ndarray, t: float
             ) -> tuple[StepResult, np.ndarray] | None:
        path, cfg, speed, period = self.path, self.cfg, self.speed, self.finger.period
        ref = path.point_at(np.array([self.s_ref]))[0]
        # the correction is capped: where the tip cannot follow (a limit, a singularity) a
        # growing error must not turn into a lunge
        corr = cfg.kp * (ref - X)
        nc = float(np.linalg.norm(corr))
        if nc > speed:
            corr *= speed / nc
        solve = functools.partial(_follow_step, path, self.s_ref, speed, corr, m, J,
                                  self.lim, self.vmax, cfg.damping, cfg.sigma_threshold)
        # with a drive model the inverse below cancels the lag: the target is the velocity
        # when the command has acted; without, the preview makes up for it
        step = solve(cfg.lead_s if self.drives is None
                     else period * (1 + int(self.drives.delay_periods.max())))
        if self.inverse is not None and cfg.take_up_backlash:
            # (without a drive model the lag would turn the burst into a swing)
            step = self.backlash.take_up(step, m, self.vmax, np.full(3, 3 * period))
        if self.inverse is not None:
            step = StepResult(self.inverse.command(step.velocities, self.vmax), step.scale,
                              step.sigma_min, step.damped, step.guarded)
        self.s_ref = min(path.length, self.s_ref + step.scale * speed * period)
        log = self.log
        if self.s_ref >= path.length and not log.path_done and \
                np.all(np.abs(ref - X) <= TOLERANCE_MM):
            log.path_done = t
        if self.s_ref >= path.length and np.linalg.norm(ref - X) <= cfg.finish_tolerance:
            log.waypoints_reached = len(path.waypoints) - 1
            return None
        return step, ref

    def sent(self, cmd: np.ndarray) -> None:
        if self.inverse is not None:
            self.inverse.sent(cmd)

    def finish(self) -> None:
        wp = self.path.waypoints
        if self.path.closed and self.cfg.approach_mm > 0:
            # unidirectional positioning: land on the end the way the start was reached
            # (back off along the last segment, come in again), so both see one backlash
            d = (wp[-1] - wp[-2]) / np.linalg.norm(wp[-1] - wp[-2])
            pre = wp[-1] - self.cfg.approach_mm * d
            self._approach(wp[-1], pre)
            self._approach(pre, wp[-1])


PLANNERS: dict[str, type[TaskPlanner]] = {"paper": PaperPlanner, "follow": PathFollower}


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


def run_path(finger: Finger, kin: Kinematics, path: Path, speed: float, *,
             mode: str = "follow", estimator: bool = False, joint_method: str = "min",
             kp: float = 8.0, damping: float = 2.0, sigma_threshold: float = 5.0,
             finish_tolerance: float = 0.01, approach_mm: float = 1.0,
             lead_s: float = 0.02, backlash: np.ndarray | None = None,
             drives: DriveModel | bool | None = True, take_up_backlash: bool = True,
             dwell_s: float = 0.5, timeout: float | None = None,
             on_step: Callable[[TrialLog], None] | None = None) -> TrialLog:
    """Run ``path`` at ``speed`` mm/s; returns the log.

    A joint-space move (Algorithm 1, or its direct minimum duration) brings the finger to
    the start, it rests there ``dwell_s``, the planner of ``mode`` runs the path
    (:class:`PaperPlanner`, :class:`PathFollower`), and it rests ``dwell_s`` at the end.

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
    if mode not in PLANNERS:
        raise InputError(f"unknown planner {mode!r} ({' or '.join(PLANNERS)})")
    if not dwell_s >= 0:
        raise InputError(f"the dwell must be ≥ 0 s (got {dwell_s})")
    if not (np.isfinite(speed) and speed > 0):
        raise InputError(f"the path speed must be a positive number of mm/s (got {speed})")
    log = TrialLog()
    if mode == "follow":
        planner: TaskPlanner = PathFollower(finger, kin, path, speed, log, FollowSettings(
            kp, damping, sigma_threshold, finish_tolerance, approach_mm, lead_s, backlash,
            drives, take_up_backlash))
    else:
        planner = PaperPlanner(finger, kin, path, speed, log)
    return run_planner(planner, estimator=estimator, joint_method=joint_method, dwell_s=dwell_s,
                    timeout=timeout, on_step=on_step)


def run_planner(planner: TaskPlanner, *, estimator: bool = False, joint_method: str = "min",
                dwell_s: float = 0.5, timeout: float | None = None,
                on_step: Callable[[TrialLog], None] | None = None) -> TrialLog:
    """Run any :class:`TaskPlanner`: the start, the dwells, the control loop, logging and
    the timeout around it (see :func:`run_path` for the arguments); the motors stop if
    anything fails. Returns the planner's log."""
    finger, kin, path, log = planner.finger, planner.kin, planner.path, planner.log
    wp = path.waypoints
    limit = timeout if timeout is not None else 3 * path.length / planner.speed + 5.0
    try:
        planner.reach_start(joint_method)
        bl = planner.backlash
        est = AbductionEstimator(finger.period) if estimator else None
        log.rest_start = log.t[-1] if log.t else 0.0
        _hold(finger, kin, wp[0], dwell_s, log, bl)
        log.task_start = log.t[-1] if log.t else 0.0
        cmd = np.zeros(3)
        t = log.task_start
        while True:
            m = finger.read_encoders()
            if est is not None:
                m = m.copy()
                m[0], _ = est.step(m[0], cmd[0])
            X, J = kin.tip_and_jacobian(m if bl is None else bl.joint(m))
            out = planner.step(m, X, J, t)
            if out is None:
                break
            step, ref = out
            cmd = step.velocities
            planner.sent(cmd)
            finger.command_velocities(cmd)
            t = finger.sync()
            _record(log, t, 1, m, cmd, X, ref, step.scale)
            if on_step is not None:
                on_step(log)
            if t - log.task_start > limit:
                raise PlannerError(f"{planner.name} planner did not finish {path.name} "
                                   f"within {limit:.1f} s")
        if not log.path_done:
            log.path_done = t
        planner.finish()
        t = log.t[-1] if log.t else t
        finger.command_velocities(np.zeros(3))
        finger.sync()
        log.task_end = t
        _hold(finger, kin, wp[-1], dwell_s, log, bl)
        log.rest_end = log.t[-1] if dwell_s > 0 else t
        return log
    except BaseException:
        finger.stop()
        raise
