"""The finger as a tree of bodies closed by rods: what robot-description formats need.

URDF, MJCF and ROS tools know a kinematic *tree* (bodies joined by hinges and sliders) and,
at best, extra constraints that close loops. The loop-closure model (:mod:`.model`) solves
the loops in closed form instead; this module states the same finger the other way round:

- the serial chain ``palm → abduction (q1) → proximal (q2) → middle (q3) → distal (q4)``,
  the bell crank (β) on the proximal link at A, and the two sliders (``m2``, ``m3``, their
  travel ``m − o`` along the palm's z) on the palm at ``P2``/``P3``;
- each hinge about its calibrated axis (:meth:`FingerModel.joint_axis`, tilted by the
  parameter file's ``axes`` section), in its parent's frame, through the body's origin;
  a body's frame at joint value 0 is its parent's frame moved to the body's origin (no
  rotation): the conventions of the kinematic model, so the tree's joint values are
  exactly the ``q1, q2, q3, q4, β`` that :meth:`FingerModel.evaluate` returns;
- four rods, each a distance ``l`` between a point on one body and a point on another;
- the fingertip (``GI`` on the distal link) and, with a ``marker`` section, the marker.

Everything is in mm and rad here; the writers (:mod:`spfinger.calib.robot_files`) convert.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from spfinger.kinematics._loops import _skew
from spfinger.kinematics.model import FingerModel, as_triples
from spfinger.kinematics.sections import Marker, section_of

__all__ = [
    "BODY_NAMES",
    "JOINT_NAMES",
    "Body",
    "FingerTree",
    "Rod",
    "joint_values_from_motors",
    "poses_from_joint_values",
    "rotation_about",
    "tree_from_model",
]

#: The bodies, parents before children.
BODY_NAMES: tuple[str, ...] = ("palm", "abduction", "proximal", "crank", "middle", "distal",
                               "slider2", "slider3")
#: The joints, in :data:`BODY_NAMES` order (the palm has none): the hinges' values are the
#: model's ``q1, q2, β, q3, q4`` (rad); the sliders' the travel ``m2 − o2``, ``m3 − o3`` (mm).
JOINT_NAMES: tuple[str, ...] = ("q1", "q2", "beta", "q3", "q4", "m2", "m3")


@dataclass(frozen=True)
class Body:
    """One body of the tree.

    Attributes
    ----------
    name, parent : the body's name and its parent's (``None`` for the palm).
    origin : (3,) mm, the body's origin in the parent's frame.
    joint : the joint that moves it relative to the parent (``None``: fixed).
    kind : ``"hinge"`` (turns about ``axis`` through the origin) or ``"slide"``.
    axis : (3,) unit vector in the parent's frame.
    """

    name: str
    parent: str | None
    origin: np.ndarray
    joint: str | None = None
    kind: Literal["hinge", "slide", "fixed"] = "fixed"
    axis: np.ndarray | None = None


@dataclass(frozen=True)
class Rod:
    """A rod with a ball at each end: ``|point_a on body_a − point_b on body_b| = length``.

    Points are in their body's frame (mm). ``body_a`` is where the rod is driven from (the
    slider, the crank, the proximal link), ``body_b`` the link it moves.
    """

    name: str
    length: float
    body_a: str
    point_a: np.ndarray
    body_b: str
    point_b: np.ndarray


@dataclass(frozen=True)
class FingerTree:
    """The finger's bodies, rods and named points (sites), mm.

    Attributes
    ----------
    bodies : parents before children (:data:`BODY_NAMES`).
    rods : the loops ``l2..l5`` in the model's loop order.
    sites : name → (body, point (3,) mm in the body's frame): ``fingertip`` always,
        ``marker`` with a marker section.
    limits : joint name → (lo, hi) the joint's range over the motor box (rad, mm), from
        the model over a grid of the box.
    offsets : (3,) the motor readings at joint zero (``o1, o2, o3``); ``abduction_ratio``
        ``r`` with ``q1 = r (m1 − o1)``.
    """

    bodies: tuple[Body, ...]
    rods: tuple[Rod, ...]
    sites: dict[str, tuple[str, np.ndarray]]
    limits: dict[str, tuple[float, float]]
    offsets: np.ndarray
    abduction_ratio: float

    def body(self, name: str) -> Body:
        """The body called ``name``."""
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)


def tree_from_model(model: FingerModel, *, grid: int = 9) -> FingerTree:
    """The tree of ``model``'s finger (mm, rad).

    Parameters
    ----------
    model : the finger (nominal or calibrated, axes tilted or not).
    grid : points per motor axis over the motor box for the joints' ranges.
    """
    p = model.params
    v = {k: np.asarray(x, dtype=float) for k, x in p.vectors.items()}
    z = np.zeros(3)
    ez = np.array([0.0, 0.0, 1.0])
    ax = model.joint_axis
    bodies = (
        Body("palm", None, z),
        Body("abduction", "palm", z, "q1", "hinge", ax("q1")),
        Body("proximal", "abduction", z, "q2", "hinge", ax("q2")),
        Body("crank", "proximal", v["OA"], "beta", "hinge", ax("beta")),
        Body("middle", "proximal", v["OD"], "q3", "hinge", ax("q3")),
        Body("distal", "middle", v["DG"], "q4", "hinge", ax("q4")),
        Body("slider2", "palm", v["P2"], "m2", "slide", ez),
        Body("slider3", "palm", v["P3"], "m3", "slide", ez),
    )
    lengths = p.lengths
    rods = (
        Rod("l2", float(lengths["l2"]), "slider2", z, "proximal", v["OA"]),
        Rod("l3", float(lengths["l3"]), "slider3", z, "crank", v["AB"]),
        Rod("l4", float(lengths["l4"]), "crank", v["AC"], "middle", v["DF"]),
        Rod("l5", float(lengths["l5"]), "proximal", v["OD"] + v["DE"], "distal", v["GH"]),
    )
    sites: dict[str, tuple[str, np.ndarray]] = {"fingertip": ("distal", v["GI"].copy())}
    marker = section_of(p, Marker)
    if marker is not None:
        sites["marker"] = ("distal", v["GI"] + marker.offset)
    return FingerTree(bodies, rods, sites, _joint_ranges(model, grid),
                      np.asarray(p.offsets, dtype=float).copy(), float(p.abduction_ratio))


def _joint_ranges(model: FingerModel, grid: int) -> dict[str, tuple[float, float]]:
    lim = np.asarray(model.params.limits, dtype=float)
    axes = [np.linspace(lo, hi, grid) for lo, hi in lim]
    M = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = joint_values_from_motors(model, M)
    return {name: (float(np.min(values[name])), float(np.max(values[name])))
            for name in JOINT_NAMES}


def joint_values_from_motors(model: FingerModel, motors: object) -> dict[str, np.ndarray]:
    """Every joint of the tree at motor readings ``motors`` (3,) or (n, 3).

    Returns
    -------
    dict
        :data:`JOINT_NAMES` → (n,) values (rad for the hinges, mm of slider travel); a
        reading for which a loop cannot close raises :class:`LoopClosureError`.
    """
    M, _ = as_triples(motors)
    q = model.evaluate(M).joints
    o = np.asarray(model.params.offsets, dtype=float)
    return {"q1": q[:, 0], "q2": q[:, 1], "beta": q[:, 4], "q3": q[:, 2], "q4": q[:, 3],
            "m2": M[:, 1] - o[1], "m3": M[:, 2] - o[2]}


def rotation_about(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: (n, 3, 3) turns by ``angle`` (n,) about the unit ``axis`` (3,)."""
    K = _skew(axis)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def poses_from_joint_values(tree: FingerTree, values: dict[str, np.ndarray]
                            ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each body's pose in the palm frame at the given joint values.

    Returns
    -------
    dict
        body name → (R (n, 3, 3), t (n, 3) mm) with ``p_palm = R p_body + t``.
    """
    n = len(next(iter(values.values())))
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for b in tree.bodies:
        if b.parent is None:
            poses[b.name] = (np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), np.zeros((n, 3)))
            continue
        Rp, tp = poses[b.parent]
        t = tp + Rp @ b.origin
        if b.kind == "hinge":
            assert b.axis is not None and b.joint is not None
            R = Rp @ rotation_about(b.axis, np.asarray(values[b.joint], dtype=float))
        else:
            R = Rp
            if b.kind == "slide":
                assert b.axis is not None and b.joint is not None
                t = t + np.einsum("nij,j->ni", Rp, b.axis) * np.asarray(
                    values[b.joint], dtype=float)[:, None]
        poses[b.name] = (R, t)
    return poses


def point_in_palm(poses: dict[str, tuple[np.ndarray, np.ndarray]], body: str,
                  point: np.ndarray) -> np.ndarray:
    """A point (3,) of ``body`` in the palm frame (n, 3) at ``poses``."""
    R, t = poses[body]
    return t + R @ point
