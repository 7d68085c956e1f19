"""A linkage described as data: bodies, joints, motors, loops and the fingertip.

A mechanism file (``schema: spfinger.mechanism/1``, JSON) states a finger the way the
project solves it, with no code:

- ``bodies``: a tree from the palm; each body's ``origin`` in its parent's frame and the
  ``joint`` that moves it (``hinge`` about ``axis``, or ``slide`` along it), its frame at
  joint value 0 the parent's frame moved to the origin;
- ``motors``: each drives one joint — ``rotary`` (``joint = ratio·(m − offset)``) or
  ``linear`` (a slider's travel ``m − offset``); a motor the parameter file does not know
  (not m1..m3) states its own ``limits`` [lo, hi] and ``speed_limit``;
- ``loops``, in the order they are solved: each a rod of ``length`` between a ``point`` on
  the body whose joint it ``solves`` and an ``other`` point on a body already placed;
  closed in closed form (``|U − R(θ) V| = l``), on the assembly branch reached from the
  straight finger at the motor offsets;
- ``fingertip``: a point on a body.

Geometry is named by the parameter file's entries (``"OA"``, a list of names and number
triples summed — ``["P2", [0, 0, 10]]`` —,
``"l2"``, ``"o1"``, ``"abduction_ratio"``) or given as numbers, so one description serves
the nominal and every calibrated finger; a joint named in the parameter file's ``axes``
section turns about its axis as tilted there. :func:`load_mechanism` reads and checks a
file; :meth:`Mechanism.build` binds it to a parameter set. The paper's finger ships as
``paper_finger.mechanism.json``; the tests prove it equal to :class:`FingerModel`.

This is the first seam of the description: FK and the joints. The one-pose floats, the
CasADi model and the generated C are still written for the paper's finger (see
docs/kinematics.md).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np

from spfinger.kinematics._loops import _skew
from spfinger.kinematics.errors import InputError, LoopClosureError, ParameterError
from spfinger.kinematics.fileio import read_json
from spfinger.kinematics.params import (
    AXIS_JOINTS,
    LENGTH_NAMES,
    N_PARAMS,
    PARAM_NAMES,
    VECTOR_NAMES,
    FingerParams,
)
from spfinger.kinematics.tree import rotation_about

__all__ = ["SCHEMA", "BoundMechanism", "Mechanism", "load_mechanism", "paper_finger_path"]

SCHEMA = "spfinger.mechanism/1"
_OFFSETS = {"o1": 0, "o2": 1, "o3": 2}


def paper_finger_path() -> str:
    """The shipped description of the paper's finger."""
    return str(resources.files("spfinger.kinematics") / "data" / "paper_finger.mechanism.json")


def _fail(source: str, key: str, value: Any, why: str) -> ParameterError:
    return ParameterError(why, source=source, column=key, value=value)


@dataclass(frozen=True)
class Mechanism:
    """A checked mechanism description (see the module docstring); geometry unbound."""

    name: str
    bodies: tuple[dict[str, Any], ...]
    motors: tuple[dict[str, Any], ...]
    loops: tuple[dict[str, Any], ...]
    fingertip: dict[str, Any]
    source: str = ""

    def build(self, params: FingerParams) -> BoundMechanism:
        """The mechanism with ``params``' geometry, zeros and axis tilts."""
        return BoundMechanism(self, params)


def _check(d: Any, source: str) -> Mechanism:
    if not isinstance(d, dict) or d.get("schema") != SCHEMA:
        raise _fail(source, "schema", d.get("schema") if isinstance(d, dict) else None,
                    f"not a mechanism file (schema must be {SCHEMA})")
    bodies = d.get("bodies")
    if not isinstance(bodies, list) or not bodies:
        raise _fail(source, "bodies", bodies, "must be a list of bodies")
    names: list[str] = []
    joints: dict[str, str] = {}
    for k, b in enumerate(bodies):
        where = f"bodies[{k}]"
        if not isinstance(b, dict) or not isinstance(b.get("name"), str):
            raise _fail(source, where, b, "a body needs a name")
        if b["name"] in names:
            raise _fail(source, f"{where}.name", b["name"], "two bodies have this name")
        parent = b.get("parent")
        if k == 0:
            if parent is not None:
                raise _fail(source, f"{where}.parent", parent, "the first body is the palm "
                            "(no parent)")
        elif parent not in names:
            raise _fail(source, f"{where}.parent", parent, "parents come before children")
        j = b.get("joint")
        if k and not (isinstance(j, dict) and isinstance(j.get("name"), str)
                      and j.get("type", "hinge") in ("hinge", "slide")):
            raise _fail(source, f"{where}.joint", j, "a joint needs a name and a type "
                        "(hinge or slide)")
        if j is not None:
            axis = np.asarray(j.get("axis"), dtype=float)
            if axis.shape != (3,) or not np.isfinite(axis).all() or np.linalg.norm(axis) == 0:
                raise _fail(source, f"{where}.joint.axis", j.get("axis"),
                            "must be three numbers, not all zero")
            if j["name"] in joints:
                raise _fail(source, f"{where}.joint.name", j["name"], "two joints have this "
                            "name")
            joints[j["name"]] = b["name"]
        names.append(b["name"])
    motors = d.get("motors", [])
    driven = set()
    for k, m in enumerate(motors):
        if not isinstance(m, dict) or m.get("joint") not in joints:
            raise _fail(source, f"motors[{k}].joint", m.get("joint") if isinstance(m, dict)
                        else m, "must name a joint of the bodies")
        if m.get("kind") not in ("rotary", "linear"):
            raise _fail(source, f"motors[{k}].kind", m.get("kind"), "rotary or linear")
        driven.add(m["joint"])
    solved = set()
    for k, lp in enumerate(d.get("loops", [])):
        if not isinstance(lp, dict) or lp.get("solves") not in joints:
            raise _fail(source, f"loops[{k}].solves", lp.get("solves") if isinstance(lp, dict)
                        else lp, "must name a joint of the bodies")
        if lp["solves"] in driven or lp["solves"] in solved:
            raise _fail(source, f"loops[{k}].solves", lp["solves"], "already driven or solved")
        for key in ("point", "other"):
            p = lp.get(key)
            if not (isinstance(p, dict) and p.get("body") in names and "at" in p):
                raise _fail(source, f"loops[{k}].{key}", p, "needs a body and a point (at)")
        if lp["point"]["body"] != joints[lp["solves"]]:
            raise _fail(source, f"loops[{k}].point.body", lp["point"]["body"],
                        f"must be the body the joint {lp['solves']} turns")
        solved.add(lp["solves"])
    free = set(joints) - driven - solved
    if free:
        raise _fail(source, "loops", sorted(free), "joints neither driven nor solved")
    tip = d.get("fingertip")
    if not (isinstance(tip, dict) and tip.get("body") in names and "at" in tip):
        raise _fail(source, "fingertip", tip, "needs a body and a point (at)")
    return Mechanism(str(d.get("name", "")), tuple(bodies), tuple(motors),
                     tuple(d.get("loops", [])), tip, source)


def load_mechanism(path: str | os.PathLike[str] | None = None) -> Mechanism:
    """Read and check a mechanism file (default: the shipped paper finger).

    Raises
    ------
    ParameterError
        Naming the file, the key and the value that is wrong.
    """
    path = str(path) if path is not None else paper_finger_path()
    return _check(read_json(path), path)


def _axis_frame(n: np.ndarray) -> np.ndarray:
    """A rotation Q (3, 3) with Q e_x = n: a turn about n is ``Q Rx(θ) Qᵀ``."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    return np.column_stack([n, u, np.cross(n, u)])


@dataclass(frozen=True)
class _Body:
    name: str
    parent: str | None
    origin: np.ndarray          # (3,) mm in the parent's frame
    d_origin: np.ndarray        # (3, 51) its moves per parameter
    joint: str | None
    kind: str | None            # "hinge", "slide" or None (the palm)
    axis: np.ndarray | None     # (3,) unit, in the parent's frame
    d_axis: np.ndarray | None   # (3, 51): the axis frame turns by [g]× per parameter (tilts)


class BoundMechanism:
    """A mechanism with one parameter set's geometry: FK, the joints and both Jacobians,
    batched.

    Parameters
    ----------
    mechanism : the description.
    params : geometry (named vectors and lengths), zeros, ratio, axis tilts, branches.

    Notes
    -----
    Every constant of the description (a body's origin, a loop's points and rod length, a
    motor's zero and ratio, a joint's axis) is stored with its derivative over the
    parameter vector (:data:`~spfinger.kinematics.params.PARAM_NAMES`), so the one tree walk
    that gives the motion Jacobian gives ``∂X/∂p`` too; a number written in the file has a
    zero derivative (it is not a parameter).
    """

    def __init__(self, mechanism: Mechanism, params: FingerParams) -> None:
        self.mechanism, self.params = mechanism, params
        src = mechanism.source
        tilts = params.axis_angles
        self._bodies: list[_Body] = []
        for k, b in enumerate(mechanism.bodies):
            j = b.get("joint")
            axis = g = None
            if j is not None:
                axis = np.asarray(j["axis"], dtype=float)
                axis /= np.linalg.norm(axis)
                g = np.zeros((3, N_PARAMS))
                if j["name"] in AXIS_JOINTS and j.get("type", "hinge") == "hinge":
                    axis, g = self._tilted(axis, j["name"], tilts)
            origin, d_origin = self._point(b.get("origin", [0, 0, 0]), f"bodies[{k}].origin",
                                           src)
            self._bodies.append(_Body(b["name"], b.get("parent"), origin, d_origin,
                                      None if j is None else j["name"],
                                      None if j is None else j.get("type", "hinge"), axis, g))
        self._by_name = {b.name: i for i, b in enumerate(self._bodies)}
        self._motors = []
        for k, m in enumerate(mechanism.motors):
            off = self._scalar(m.get("offset", 0.0), f"motors[{k}].offset", src)
            ratio = self._scalar(m.get("ratio", 1.0), f"motors[{k}].ratio", src)
            self._motors.append((m["joint"], m["kind"], off, ratio))
        self._loops = []
        for k, lp in enumerate(mechanism.loops):
            self._loops.append((
                lp["solves"], lp["point"]["body"],
                self._point(lp["point"]["at"], f"loops[{k}].point.at", src),
                lp["other"]["body"], self._point(lp["other"]["at"], f"loops[{k}].other.at", src),
                self._scalar(lp["length"], f"loops[{k}].length", src)))
        tip = mechanism.fingertip
        self._tip = (tip["body"], self._point(tip["at"], "fingertip.at", src))
        self.branches = (tuple(int(b) for b in params.branches)
                         if params.branches is not None and len(params.branches) ==
                         len(self._loops) else self._derive_branches())

    # -- geometry by name, each with its derivative over the parameter vector ---------------
    def _point(self, value: Any, key: str, src: str) -> tuple[np.ndarray, np.ndarray]:
        vec = self.params.vectors
        if isinstance(value, str):
            value = [value]
        d = np.zeros((3, N_PARAMS))
        if isinstance(value, list) and value and any(isinstance(v, str) for v in value):
            total = np.zeros(3)
            for v in value:
                if isinstance(v, str):
                    if v not in vec:
                        raise _fail(src, key, v, "not a vector of the parameter file")
                    total = total + np.asarray(vec[v], dtype=float)
                    if v in VECTOR_NAMES:
                        i = PARAM_NAMES.index(f"{v}x")
                        d[:, i:i + 3] += np.eye(3)
                else:
                    total = total + self._numbers(v, key, src)
            return total, d
        return self._numbers(value, key, src), d

    @staticmethod
    def _numbers(value: Any, key: str, src: str) -> np.ndarray:
        ok = (isinstance(value, list) and len(value) == 3
              and all(isinstance(x, int | float) and not isinstance(x, bool) for x in value))
        arr = np.asarray(value, dtype=float) if ok else np.full(3, np.nan)
        if not np.isfinite(arr).all():
            raise _fail(src, key, value, "a point is a vector name, three numbers, or a list "
                        "of these summed")
        return arr

    def _scalar(self, value: Any, key: str, src: str) -> tuple[float, np.ndarray]:
        p = self.params
        d = np.zeros(N_PARAMS)
        if isinstance(value, str):
            if value in p.lengths:
                if value in LENGTH_NAMES:
                    d[PARAM_NAMES.index(value)] = 1.0
                return float(p.lengths[value]), d
            if value in _OFFSETS or value == "abduction_ratio":
                d[PARAM_NAMES.index(value)] = 1.0
                return (float(p.abduction_ratio) if value == "abduction_ratio"
                        else float(p.offsets[_OFFSETS[value]])), d
            raise _fail(src, key, value, "not a length, zero or ratio of the parameter file")
        if isinstance(value, int | float) and np.isfinite(value):
            return float(value), d
        raise _fail(src, key, value, "a number or a parameter-file name")

    @staticmethod
    def _tilted(drawn: np.ndarray, joint: str, tilts: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
        """The axis as tilted by the parameter file and its frame's turn per tilt."""
        from spfinger.kinematics._loops import AxisFrame

        abduction = bool(abs(drawn[1]) == 1.0)
        frame = AxisFrame(tilts[AXIS_JOINTS.index(joint)], abduction)
        g = np.zeros((3, N_PARAMS))
        i = PARAM_NAMES.index(f"tilt_{joint}_a")
        g[:, i], g[:, i + 1] = frame.g
        axis = frame.axis(abduction) if np.any(tilts[AXIS_JOINTS.index(joint)]) else drawn
        return axis, g

    # -- solving ------------------------------------------------------------------------------
    def _poses(self, values: dict[str, np.ndarray], n: int,
               dv: dict[str, np.ndarray] | None = None, cols: np.ndarray | None = None
               ) -> dict[str, tuple[np.ndarray, ...]]:
        """Each placed body's pose ``(R (n, 3, 3), t (n, 3))`` in the palm frame; with
        ``dv`` (joint → (n, K) tangents) also ``(dR (n, 3, 3, K), dt (n, 3, K))``, the K
        columns the motors then the parameters ``cols``. A body is placed once its joint is
        known (in ``dv`` when given)."""
        known = values if dv is None else dv
        poses: dict[str, tuple[np.ndarray, ...]] = {}
        for b in self._bodies:
            if b.parent is None:
                pose: tuple[np.ndarray, ...] = (np.broadcast_to(np.eye(3), (n, 3, 3)),
                                                np.zeros((n, 3)))
                if dv is not None:
                    k = self._width(cols)
                    pose += (np.zeros((n, 3, 3, k)), np.zeros((n, 3, k)))
                poses[b.name] = pose
                continue
            if b.parent not in poses or (b.joint is not None and b.joint not in known):
                continue
            assert b.joint is not None and b.axis is not None and b.d_axis is not None
            Rp, tp, *tangent = poses[b.parent]
            t = tp + Rp @ b.origin
            R = Rp
            q = values[b.joint]
            if b.kind == "hinge":
                Rj = rotation_about(b.axis, q)
                R = Rp @ Rj
            elif b.kind == "slide":
                t = t + (Rp @ b.axis) * q[:, None]
            if dv is None:
                poses[b.name] = (R, t)
                continue
            dRp, dtp = tangent
            dq = dv[b.joint]
            dt = (dtp + np.einsum("nijk,j->nik", dRp, b.origin)
                  + np.einsum("nij,jk->nik", Rp, self._cols(b.d_origin, cols)))
            dR = dRp
            g = self._cols(b.d_axis, cols)
            if b.kind == "hinge":
                # d(Rp Rj) = dRp Rj + Rp dRj, dRj = Rj [n]× dq + [g]× Rj − Rj [g]×
                dRj = (Rj @ _skew(b.axis))[:, :, :, None] * dq[:, None, None, :]
                if g.any():
                    G = np.stack([_skew(g[:, c]) for c in range(g.shape[1])], axis=-1)
                    dRj = (dRj + np.einsum("ijk,njl->nilk", G, Rj)
                           - np.einsum("nij,jlk->nilk", Rj, G))
                dR = (np.einsum("nijk,njl->nilk", dRp, Rj)
                      + np.einsum("nij,njlk->nilk", Rp, dRj))
            elif b.kind == "slide":
                dn = np.cross(g.T, b.axis).T            # (3, K): the axis turned by g
                dt = (dt + np.einsum("nijk,j->nik", dRp, b.axis) * q[:, None, None]
                      + (Rp @ b.axis)[:, :, None] * dq[:, None, :]
                      + np.einsum("nij,jk->nik", Rp, dn) * q[:, None, None])
            poses[b.name] = (R, t, dR, dt)
        return poses

    def _width(self, cols: np.ndarray | None) -> int:
        return self.n_motors + (0 if cols is None else len(cols))

    def _cols(self, d: np.ndarray, cols: np.ndarray | None) -> np.ndarray:
        """A constant's derivative (…, 51) as tangent columns: zero for the motors, then the
        parameters ``cols``."""
        lead = np.zeros((*d.shape[:-1], self.n_motors))
        return lead if cols is None else np.concatenate([lead, d[..., cols]], axis=-1)

    def _solve(self, M: np.ndarray, branches: tuple[int, ...], *, raise_on_fail: bool = True
               ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        n = M.shape[0]
        values: dict[str, np.ndarray] = {}
        for k, (joint, kind, (off, _), (ratio, _)) in enumerate(self._motors):
            d = M[:, k] - off
            values[joint] = ratio * d if kind == "rotary" else d
        failed = np.zeros(n, dtype=int)
        for i, (joint, body, (V, _), other, (P, _), (length, _)) in enumerate(self._loops):
            poses = self._poses(values, n)
            b = self._bodies[self._by_name[body]]
            assert b.parent is not None and b.axis is not None
            Rp, tp = poses[b.parent]
            Ro, to = poses[other]
            p_other = to + Ro @ P
            # the other point in the turning joint's parent frame, from the joint's origin,
            # then in the axis' frame (the axis along x)
            U = np.einsum("nji,nj->ni", Rp, p_other - tp) - b.origin
            Q = _axis_frame(b.axis)
            U, Vq = U @ Q, V @ Q
            A = U[:, 2] * Vq[1] - U[:, 1] * Vq[2]
            B = U[:, 1] * Vq[1] + U[:, 2] * Vq[2]
            C = U[:, 0] * Vq[0] - 0.5 * (np.sum(U * U, 1) + Vq @ Vq - length * length)
            ratio = -C / np.hypot(A, B)
            bad = ~(np.abs(ratio) <= 1.0)
            if bad.any():
                if raise_on_fail:
                    r = int(np.argmax(bad))
                    raise LoopClosureError(i + 1, r if n > 1 else None, M[r], float("nan"),
                                           failed=bad)
                failed[bad & (failed == 0)] = i + 1
            theta = np.arctan2(A, B) + branches[i] * np.arccos(np.clip(ratio, -1.0, 1.0))
            theta = np.where(theta > np.pi, theta - 2 * np.pi,
                             np.where(theta <= -np.pi, theta + 2 * np.pi, theta))
            values[joint] = np.where(bad, np.nan, theta)
        return values, failed

    def _derive_branches(self) -> tuple[int, ...]:
        # home: every motor at its zero (a loop's sign is the one nearest the straight
        # finger there, as FingerModel chooses)
        home = self.motor_zeros[None, :]
        chosen: list[int] = []
        for i in range(len(self._loops)):
            best: tuple[float, int] | None = None
            for sign in (1, -1):
                trial = (*chosen, sign, *([1] * (len(self._loops) - i - 1)))
                values, failed = self._solve(home, trial, raise_on_fail=False)
                if failed[0] and failed[0] <= i + 1:
                    raise ParameterError(f"the mechanism does not close at the motor offsets: "
                                         f"loop {failed[0]}", source=self.mechanism.source)
                angle = abs(float(values[self._loops[i][0]][0]))
                if best is None or angle < best[0]:
                    best = (angle, sign)
            assert best is not None
            chosen.append(best[1])
        return tuple(chosen)

    @property
    def n_motors(self) -> int:
        return len(self._motors)

    @property
    def motor_limits(self) -> np.ndarray:
        """(k, 2) each motor's allowed readings: the parameter file's ``limits`` for
        m1..m3, the mechanism file's own ``limits`` for any other motor."""
        out = []
        for k, m in enumerate(self.mechanism.motors):
            if m["name"] in ("m1", "m2", "m3"):
                out.append(self.params.limits[int(m["name"][1]) - 1])
            elif isinstance(m.get("limits"), list) and len(m["limits"]) == 2:
                out.append(np.asarray(m["limits"], dtype=float))
            else:
                raise _fail(self.mechanism.source, f"motors[{k}].limits", m.get("limits"),
                            "a motor the parameter file does not know needs [lo, hi]")
        return np.array(out, dtype=float)

    @property
    def motor_speed_limits(self) -> np.ndarray:
        """(k,) each motor's speed limit (rad/s or mm/s): the parameter file's for m1..m3,
        the mechanism file's own ``speed_limit`` for any other motor."""
        out = []
        for k, m in enumerate(self.mechanism.motors):
            if m["name"] in ("m1", "m2", "m3"):
                out.append(float(self.params.speed_limits[int(m["name"][1]) - 1]))
            elif isinstance(m.get("speed_limit"), int | float) and m["speed_limit"] > 0:
                out.append(float(m["speed_limit"]))
            else:
                raise _fail(self.mechanism.source, f"motors[{k}].speed_limit",
                            m.get("speed_limit"), "a motor the parameter file does not know "
                            "needs a positive speed_limit")
        return np.array(out)

    @property
    def motor_zeros(self) -> np.ndarray:
        """(k,) each motor's reading at its joint's zero (its offset)."""
        return np.array([off for _, _, (off, _), _ in self._motors])

    def _as_motors(self, values: object) -> tuple[np.ndarray, bool]:
        arr = np.asarray(values, dtype=float)
        single = arr.ndim == 1
        arr = np.atleast_2d(arr)
        k = self.n_motors
        if arr.ndim != 2 or arr.shape[1] != k:
            raise InputError(f"motors must have shape ({k},) or (n, {k}) for "
                             f"{self.mechanism.name or 'this mechanism'}, got {np.shape(values)}")
        if not np.isfinite(arr).all():
            i, j = np.argwhere(~np.isfinite(arr))[0]
            raise InputError(f"motors must be finite (pose {int(i)})", column=f"motors[{j}]",
                             value=float(arr[i, j]))
        return arr, single

    def link_points(self, motors: object, spacing: float = 2.0) -> np.ndarray:
        """Points along the finger's links (mm, palm frame) at motor readings (n, k): each
        moving body's segment from its parent's origin to its own, and the last body's to
        the fingertip, sampled every ``spacing`` mm — the swept links a neighbour must
        clear. Returns (m, 3)."""
        M, _ = self._as_motors(motors)
        values, _ = self._solve(M, self.branches)
        poses = self._poses(values, M.shape[0])
        ends = []
        for b in self._bodies[1:]:
            if b.kind == "slide" or b.parent is None:   # a slider stays in the palm
                continue
            ends.append((poses[b.parent][1], poses[b.name][1]))
        body, (at, _) = self._tip
        R, t = poses[body]
        ends.append((t, t + R @ at))
        out = []
        for a, b in ends:
            length = float(np.max(np.linalg.norm(b - a, axis=1)))
            k = max(2, int(np.ceil(length / spacing)) + 1)
            f = np.linspace(0.0, 1.0, k)[None, :, None]
            out.append((a[:, None, :] + f * (b - a)[:, None, :]).reshape(-1, 3))
        return np.concatenate(out)

    def _tangents(self, M: np.ndarray, cols: np.ndarray | None) -> np.ndarray:
        """``∂X/∂(M, p[cols])`` (n, 3, k + len(cols)): forward-mode tangents through the tree
        and each loop's implicit derivative. A loop keeps ``|U − Rot(n, θ) V| = l`` (U the
        other point from the joint's origin in its parent's frame), so with
        ``W = U − Rot V``: ``dθ = (W·dU − W·Rot dV − W·dRot|ₙ V − l dl) / W·(n × Rot V)``,
        ``dRot|ₙ = [g]× Rot − Rot [g]×`` for an axis frame turned by g (a tilt)."""
        n = M.shape[0]
        values, _ = self._solve(M, self.branches)
        width = self._width(cols)
        dv: dict[str, np.ndarray] = {}
        for i, (joint, kind, (off, d_off), (ratio, d_ratio)) in enumerate(self._motors):
            d = np.zeros((n, width))
            d[:, i] = ratio if kind == "rotary" else 1.0
            # the zero and the ratio are parameters too: q = ratio (m − off)
            d_p = -self._cols(d_off, cols)[None, :] * (ratio if kind == "rotary" else 1.0)
            if kind == "rotary":
                d_p = d_p + (M[:, i] - off)[:, None] * self._cols(d_ratio, cols)[None, :]
            dv[joint] = d + d_p
        for joint, body, (V, dV), other, (P, dP), (length, d_length) in self._loops:
            poses = self._poses(values, n, dv, cols)
            b = self._bodies[self._by_name[body]]
            assert b.parent is not None and b.axis is not None and b.d_axis is not None
            Rp, tp, dRp, dtp = poses[b.parent]
            Ro, to, dRo, dto = poses[other]
            rel = to + Ro @ P - tp
            drel = (dto + np.einsum("nijk,j->nik", dRo, P)
                    + np.einsum("nij,jk->nik", Ro, self._cols(dP, cols)) - dtp)
            U = np.einsum("nji,nj->ni", Rp, rel) - b.origin
            dU = (np.einsum("njik,nj->nik", dRp, rel) + np.einsum("nji,njk->nik", Rp, drel)
                  - self._cols(b.d_origin, cols)[None])
            Rot = rotation_about(b.axis, values[joint])
            RV = Rot @ V
            W = U - RV
            rhs = (np.einsum("ni,nik->nk", W, dU)
                   - np.einsum("ni,nij,jk->nk", W, Rot, self._cols(dV, cols))
                   - length * self._cols(d_length, cols)[None, :])
            g = self._cols(b.d_axis, cols)
            if g.any():
                # dRot V = g × (Rot V) − Rot (g × V), per column
                gRV = np.cross(g.T[None, :, :], RV[:, None, :])           # (n, K, 3)
                RgV = np.einsum("nij,kj->nki", Rot, np.cross(g.T, V))    # (n, K, 3)
                rhs = rhs - np.einsum("ni,nki->nk", W, gRV - RgV)
            dv[joint] = rhs / np.einsum("ni,ni->n", W, np.cross(b.axis, RV))[:, None]
        R, _, dR, dt = self._poses(values, n, dv, cols)[self._tip[0]]
        at, d_at = self._tip[1]
        return (dt + np.einsum("nijk,j->nik", dR, at)
                + np.einsum("nij,jk->nik", R, self._cols(d_at, cols)))

    def jacobian_tip_motors(self, motors: object) -> np.ndarray:
        """J = ∂X/∂M (3, k) or (n, 3, k), mm per motor unit (see :meth:`_tangents`)."""
        M, single = self._as_motors(motors)
        J = self._tangents(M, None)
        return J[0] if single else J

    def jacobian_tip_params(self, motors: object, columns: object = None) -> np.ndarray:
        """``∂X/∂p`` (3, m) or (n, 3, m) over the parameter vector
        (:data:`~spfinger.kinematics.params.PARAM_NAMES`, all 51 entries or the indices
        ``columns``), in mm per parameter unit; a parameter the description does not use
        has a zero column."""
        M, single = self._as_motors(motors)
        cols = (np.arange(N_PARAMS) if columns is None
                else np.asarray(columns, dtype=int).reshape(-1))
        D = self._tangents(M, cols)[:, :, self.n_motors:]
        return D[0] if single else D

    def joints_from_motors(self, motors: object) -> dict[str, np.ndarray]:
        """Every joint (name → (n,) rad or mm) at motor readings (k,) or (n, k), k the
        mechanism's motors in the file's order.

        Raises
        ------
        LoopClosureError
            Naming the loop (in the file's order, from 1) that cannot close.
        """
        M, _ = self._as_motors(motors)
        return self._solve(M, self.branches)[0]

    def tip_from_motors(self, motors: object) -> np.ndarray:
        """The fingertip (3,) or (n, 3) mm in the palm frame."""
        M, single = self._as_motors(motors)
        values, _ = self._solve(M, self.branches)
        R, t = self._poses(values, M.shape[0])[self._tip[0]]
        tip = t + R @ self._tip[1][0]
        return tip[0] if single else tip
