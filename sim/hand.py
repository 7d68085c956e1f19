"""A simulated hand: hidden true geometry per finger and per mount, and a tracker take.

Each finger's truth is drawn as the simulated finger's is (:func:`~spfinger.sim.truth.
draw_truth` from that finger's nominal parameters), each mount is its drawn pose moved by
a mounting error, and the tracker sees the palm from a random pose. The tips come from
the simulator's own FK, not from the mechanism description the calibration uses: the
paper finger's loop-closure model (:class:`~spfinger.kinematics.FingerModel`), with the
abduction held at its zero for a finger without one, turned by the base hinge for a
thumb (that hinge's axis, origin, zero and ratio read from the description's data). A
mechanism of another shape is refused: the simulator has no FK for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from spfinger.kinematics import FingerModel, FingerParams
from spfinger.kinematics.errors import InputError
from spfinger.sim.truth import Tolerances, draw_truth

__all__ = ["HandTruth", "SimFinger", "SimulatedHand", "draw_hand_truth", "simulate_take"]

_LINKAGE = ("q1", "q2", "beta", "q3", "q4", "s2", "s3")


@dataclass(frozen=True)
class SimFinger:
    """A finger as the simulator needs it: its description's data, nominal and mount."""

    name: str
    mechanism: Any          # spfinger.kinematics.mechanism.Mechanism
    nominal: FingerParams
    R: np.ndarray
    t: np.ndarray


def _shape(mech: Any) -> tuple[bool, dict[str, Any] | None]:
    """(has abduction, the base hinge's body or None) of a description the simulator can
    move; refuses any other shape."""
    joints = {b["joint"]["name"]: b for b in mech.bodies if b.get("joint")}
    base = joints.get("q0")
    extra = set(joints) - set(_LINKAGE) - {"q0"}
    motors = [m["name"] for m in mech.motors]
    if extra or not {"q2", "beta", "q3", "q4", "s2", "s3"} <= set(joints) or (
            base is not None and base.get("parent") is not None
            and base["parent"] != mech.bodies[0]["name"]):
        raise InputError(f"the simulator has no FK for {mech.name or mech.source}: it moves "
                         "the paper's linkage, with or without abduction, on an optional "
                         "base hinge q0")
    has_abduction = "q1" in joints
    want = (["m0"] if base is not None else []) + (["m1"] if has_abduction else []) + \
        ["m2", "m3"]
    if motors != want:
        raise InputError(f"the simulator expects motors {want} for {mech.name}, got {motors}")
    return has_abduction, base


@dataclass(frozen=True)
class HandTruth:
    """The hidden hand: true parameters, mounts and the tracker's registration."""

    params: dict[str, FingerParams]
    mounts: dict[str, tuple[np.ndarray, np.ndarray]]
    R_reg: np.ndarray
    t_reg: np.ndarray
    fingers: dict[str, SimFinger]

    def to_dict(self) -> dict[str, Any]:
        """The hidden hand as JSON data: per finger its true parameter file's content and
        mount (palm ← finger), and the tracker's registration (tracker ← palm)."""
        return {"schema": "spfinger.hand-truth/1",
                "registration": {"R": self.R_reg.tolist(), "t": self.t_reg.tolist()},
                "fingers": {name: {"params": self.params[name].to_dict(),
                                   "mount": {"R": R.tolist(), "t": t.tolist()}}
                            for name, (R, t) in self.mounts.items()}}

    def _model(self, name: str, marker: np.ndarray | None = None) -> FingerModel:
        # one model per finger and marker (a frozen dataclass: the cache is a dict of its own)
        cache = self.__dict__.setdefault("_models", {})
        key = (name, None if marker is None else tuple(float(v) for v in marker))
        if key not in cache:
            p = self.params[name]
            if marker is not None:
                vectors = dict(p.vectors)
                vectors["GI"] = np.asarray(vectors["GI"], dtype=float) + marker
                p = p.replace(vectors=vectors)
            cache[key] = FingerModel(p)
        return cache[key]

    def tips(self, name: str, motors: np.ndarray, marker: np.ndarray | None = None
             ) -> np.ndarray:
        """True points (n, 3) mm in the tracker frame of finger ``name`` at readings (n, k):
        its fingertip, or a marker ``marker`` mm from it in the distal link's frame."""
        f = self.fingers[name]
        has_abduction, base = _shape(f.mechanism)
        M = np.atleast_2d(np.asarray(motors, dtype=float))
        truth = self.params[name]
        col = 1 if base is not None else 0
        if has_abduction:
            three = M[:, col:col + 3]
        else:
            three = np.column_stack([np.full(len(M), truth.offsets[0]), M[:, col:col + 2]])
        X = self._model(name, marker).tip_from_motors(three)
        if base is not None:
            X = _turned(X, base, _root_origin(f.mechanism, base), f.mechanism.motors[0],
                        M[:, 0])
        R, t = self.mounts[name]
        return (X @ R.T + t) @ self.R_reg.T + self.t_reg


def _root_origin(mech: Any, base: dict[str, Any]) -> np.ndarray:
    """Where the linkage's first body sits on the base (numbers in the description)."""
    for b in mech.bodies:
        if b.get("parent") == base["name"] and b["joint"]["type"] == "hinge":
            o = b.get("origin", [0, 0, 0])
            if not (isinstance(o, list) and len(o) == 3
                    and all(isinstance(v, int | float) for v in o)):
                raise InputError(f"the simulator needs the linkage's place on the base of "
                                 f"{mech.name} as three numbers, got {o!r}")
            return np.asarray(o, dtype=float)
    raise InputError(f"{mech.name}: no linkage on the base hinge")


def _turned(X: np.ndarray, base: dict[str, Any], root: np.ndarray, motor: dict[str, Any],
            m0: np.ndarray) -> np.ndarray:
    """The linkage's points X (n, 3), its frame at ``root`` on the base, carried by the base
    hinge at readings m0 (Rodrigues about the hinge's axis through its origin; numbers
    from the description)."""
    axis = np.asarray(base["joint"]["axis"], dtype=float)
    axis = axis / np.linalg.norm(axis)
    origin = np.asarray(base.get("origin", [0, 0, 0]), dtype=float)
    angle = float(motor.get("ratio", 1.0)) * (m0 - float(motor.get("offset", 0.0)))
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    # Rodrigues on row vectors: v cos + (k × v) sin + k (k·v)(1 − cos)
    X = X + root
    kxv = np.cross(axis, X)
    return origin + X * c + kxv * s + np.outer(X @ axis, axis) * (1 - c)


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def draw_hand_truth(fingers: list[SimFinger], seed: int = 2026, *, mount_mm: float = 0.5,
                    mount_deg: float = 0.5, tolerances: Tolerances | None = None
                    ) -> HandTruth:
    """Draw a hidden hand: each finger from its nominal (its own seed), each mount moved by
    ``mount_mm`` / ``mount_deg`` (1 σ per axis) from its drawn pose, the tracker anywhere
    within 25° and 150 mm."""
    rng = np.random.default_rng([seed, 30])
    params, mounts = {}, {}
    for k, f in enumerate(fingers):
        _shape(f.mechanism)
        params[f.name] = draw_truth(f.nominal, tolerances, seed=seed * 100 + k).replace(
            registration=None)
        w = rng.normal(0.0, math.radians(mount_deg), 3)
        mounts[f.name] = (f.R @ _rot(w, float(np.linalg.norm(w))) if np.any(w) else f.R,
                          f.t + rng.normal(0.0, mount_mm, 3))
    axis = rng.normal(size=3)
    R_reg = _rot(axis, math.radians(25.0) * rng.uniform(0.5, 1.0))
    t_reg = rng.uniform(-150.0, 150.0, 3)
    return HandTruth(params, mounts, R_reg, t_reg, {f.name: f for f in fingers})


def _limits(f: SimFinger, truth: FingerParams) -> np.ndarray:
    has_abduction, base = _shape(f.mechanism)
    rows = []
    if base is not None:
        lim = f.mechanism.motors[0].get("limits")
        if not (isinstance(lim, list) and len(lim) == 2):
            raise InputError(f"{f.name}: the base motor needs limits in the description")
        rows.append(lim)
    rows.extend(truth.limits[0 if has_abduction else 1:])
    return np.asarray(rows, dtype=float)


def simulate_take(truth: HandTruth, poses: int = 60, *, sigma_mm: float = 0.1,
                  seed: int = 1, margin: float = 0.05,
                  markers: dict[str, np.ndarray] | None = None
                  ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """One tracker take of every finger: ``poses`` random readings in each finger's motor
    box (``margin`` of each range kept clear of the limits) and the marker seen with
    ``sigma_mm`` noise per axis: on the fingertip, or where ``markers`` puts it (finger →
    its true offset from the tip, mm, distal link's frame).

    Returns
    -------
    dict
        finger name → (readings (n, k), measured points (n, 3) mm, tracker frame).
    """
    rng = np.random.default_rng([seed, 31])
    out = {}
    for name, f in truth.fingers.items():
        lim = _limits(f, truth.params[name])
        span = lim[:, 1] - lim[:, 0]
        lo, hi = lim[:, 0] + margin * span, lim[:, 1] - margin * span
        M = lo + rng.uniform(size=(poses, len(lim))) * (hi - lo)
        P = truth.tips(name, M, None if markers is None else markers.get(name))
        out[name] = (M, P + rng.normal(0.0, sigma_mm, P.shape))
    return out


class SimulatedHand:
    """Every finger's simulated drives, stepped together: what the simulated CAN drives of
    a hand move (:class:`spfinger.sim.can_drives.SimulatedBusDrives` takes it as it takes
    one finger: ``axes``, ``sync``, ``period``).

    Each finger is a :class:`~spfinger.sim.finger.SimulatedFinger` of its true parameters
    (its motor box, drive physics and the paper's error sources); a base motor (a thumb's
    m0) is one more axis with the abduction's dynamics, its travel the description's
    ``limits`` and its speed its ``speed_limit``. A finger without abduction keeps that
    axis at its zero, not on the bus.

    Parameters
    ----------
    truth : the hidden hand.
    effects : drive imperfections (default: all of the simulated finger's).
    period : control period, s.
    seed : seeds every finger's play and Hall noise (each its own stream).
    """

    def __init__(self, truth: HandTruth, *, effects: Any = None, period: float = 0.01,
                 seed: int = 0) -> None:
        import random

        from spfinger.drivers.units import FINGER_UNITS
        from spfinger.sim.drive import AxisDrive, DriveEffects, default_dynamics
        from spfinger.sim.finger import SimulatedFinger

        self.truth = truth
        self._period = float(period)
        self._n_sub = max(1, int(round(period / 0.001)))
        self._h = self._period / self._n_sub
        effects = effects if effects is not None else DriveEffects()
        self.fingers: dict[str, Any] = {}
        self.base: dict[str, Any] = {}
        self.axes: list[Any] = []
        self.slices: dict[str, slice] = {}
        for k, (name, f) in enumerate(truth.fingers.items()):
            has_abduction, base = _shape(f.mechanism)
            sim = SimulatedFinger(truth.params[name], effects=effects, period=period,
                                  seed=seed * 100 + k)
            start = len(self.axes)
            if base is not None:
                m0 = f.mechanism.motors[0]
                lim = _limits(f, truth.params[name])[0]
                speed = m0.get("speed_limit")
                if not (isinstance(speed, int | float) and speed > 0):
                    raise InputError(f"{name}: the base motor needs a speed_limit in the "
                                     "description")
                dyn = default_dynamics([lim, [0, 1], [0, 1]], [speed, 1, 1])[0]
                self.base[name] = AxisDrive(dyn, FINGER_UNITS[0], effects,
                                            float(m0.get("offset", 0.0)),
                                            random.Random(seed * 100 + k + 50))
                self.axes.append(self.base[name])
            self.axes.extend(sim.axes if has_abduction else sim.axes[1:])
            self.fingers[name] = sim
            self.slices[name] = slice(start, len(self.axes))

    @property
    def period(self) -> float:
        return self._period

    def sync(self) -> float:
        for sim in self.fingers.values():
            sim.sync()
        for ax in self.base.values():
            for _ in range(self._n_sub):
                ax.step(self._h)
            ax.sample_reading()
        return next(iter(self.fingers.values())).t

    def stop(self) -> None:
        for ax in self.axes:
            ax.quick_stop()

    def joint_side(self, name: str) -> np.ndarray:
        """Finger ``name``'s motors on the joint side of its transmissions now (k,)."""
        return np.array([ax.y for ax in self.axes[self.slices[name]]])

    def tip(self, name: str) -> np.ndarray:
        """Finger ``name``'s true tip now (3,) mm, tracker frame."""
        return self.truth.tips(name, self.joint_side(name)[None, :])[0]
