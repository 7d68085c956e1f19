"""The parameter file's optional sections, each with one typed owner.

A parameter file may carry, beside the geometry, what a calibration or an identification
found about the finger: ``backlash`` (per motor), ``hall`` (the abduction motor's Hall
interpolation error), ``drives`` (the identified velocity loops) and ``cameras`` (the
calibrated camera models). Each section has a frozen dataclass here that parses and
validates the entry (:meth:`from_dict`, one-line :class:`ParameterError` naming the key)
and writes it back (:meth:`to_dict`). Every reader and writer in spfinger goes through
these: :func:`spfinger.kinematics.params.params_from_dict` validates them on load, so a
malformed section is refused when the file is read, not half-used later.

Unknown keys inside a section are kept (``info``) and written back unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np

from spfinger.kinematics.errors import ParameterError
from spfinger.kinematics.params import AXIS_JOINTS, is_real_number

__all__ = ["AXIS_JOINTS", "MAX_TILT", "SECTIONS", "Axes", "Backlash", "CameraModel", "Cameras",
           "DriveModel", "HallError", "Marker", "Section", "marker_as_tip", "parse_section",
           "section_of"]


def _triple(entry: Mapping[str, Any], key: str, where: str, *, lo: float | None = None,
            strict: bool = False, integer: bool = False) -> np.ndarray:
    """``entry[key]`` as three finite numbers (≥ lo, or > lo when ``strict``)."""
    v = entry.get(key)
    ok = isinstance(v, list | tuple) and len(v) == 3 and all(is_real_number(x) for x in v)
    if ok and lo is not None:
        ok = all((x > lo) if strict else (x >= lo) for x in v)
    if ok and integer:
        ok = all(float(x).is_integer() for x in v)
    if not ok:
        bound = "" if lo is None else f" {'>' if strict else '≥'} {lo:g}"
        kind = "whole numbers" if integer else "numbers"
        raise ParameterError(f"must be three {kind}{bound} (m1, m2, m3)",
                             column=f"{where}.{key}", value=v)
    return np.asarray(v, dtype=int if integer else float)


def _number(entry: Mapping[str, Any], key: str, where: str, *, positive: bool = False
            ) -> float:
    v = entry.get(key)
    if not is_real_number(v) or (positive and not v > 0):
        raise ParameterError(f"must be a {'positive ' if positive else ''}number",
                             column=f"{where}.{key}", value=v)
    return float(v)


def _mapping(entry: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(entry, Mapping):
        raise ParameterError("must be an object", column=where, value=entry)
    return entry


def _info(entry: Mapping[str, Any], known: set[str]) -> dict[str, Any]:
    return {k: v for k, v in entry.items() if k not in known}


class Section:
    """Base of the optional sections: ``key`` names the entry in the parameter file."""

    key: ClassVar[str]

    @classmethod
    def from_dict(cls, entry: Any) -> Section:  # pragma: no cover - abstract
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:  # pragma: no cover - abstract
        raise NotImplementedError


@dataclass(frozen=True)
class Backlash(Section):
    """Backlash per motor: the joint sits ``b/2`` behind the motor after a reversal.

    Attributes
    ----------
    values : (3,) rad, mm, mm, each ≥ 0.
    std : (3,) their standard deviations, or None.
    info : other keys of the entry (units, how it was identified), kept as they are.
    """

    key: ClassVar[str] = "backlash"
    values: np.ndarray
    std: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, entry: Any) -> Backlash:
        e = _mapping(entry, cls.key)
        values = _triple(e, "values", cls.key, lo=0.0)
        std = _triple(e, "std", cls.key, lo=0.0) if "std" in e else None
        return cls(values, std, _info(e, {"values", "std"}))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"values": [float(v) for v in self.values]}
        if self.std is not None:
            out["std"] = [float(v) for v in self.std]
        return {**out, "units": ["rad", "mm", "mm"], **_drop(self.info, {"units"})}


@dataclass(frozen=True)
class HallError(Section):
    """The abduction motor's Hall interpolation error, one harmonic:
    ``reading = x + sin·sin(2πx/period) + cos·cos(2πx/period)`` (rad at the output)."""

    key: ClassVar[str] = "hall"
    period: float
    sin: float
    cos: float
    std: tuple[float, float] | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, entry: Any) -> HallError:
        e = _mapping(entry, cls.key)
        period = _number(e, "period", cls.key, positive=True)
        a, c = _number(e, "sin", cls.key), _number(e, "cos", cls.key)
        std = None
        if "std" in e:
            s = e["std"]
            if not (isinstance(s, list | tuple) and len(s) == 2
                    and all(is_real_number(x) and x >= 0 for x in s)):
                raise ParameterError("must be two numbers ≥ 0 (sin, cos)",
                                     column="hall.std", value=s)
            std = (float(s[0]), float(s[1]))
        return cls(period, a, c, std, _info(e, {"period", "sin", "cos", "std"}))

    @property
    def coefficients(self) -> np.ndarray:
        """(sin, cos), rad."""
        return np.array([self.sin, self.cos])

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"axis": "m1", "period": self.period, "sin": self.sin,
                               "cos": self.cos}
        if self.std is not None:
            out["std"] = list(self.std)
        return {**out, "amplitude": math.hypot(self.sin, self.cos), "units": "rad",
                **_drop(self.info, {"axis", "amplitude", "units"})}


@dataclass(frozen=True)
class DriveModel(Section):
    """What each motor's velocity loop does with a command: a steady-state gain, a
    first-order lag and a delay of whole control periods, ``v̇ = (g·u(t − d·T) − v)/τ``.

    Attributes
    ----------
    tau_s : (3,) s, ≥ 0.
    velocity_gain : (3,), > 0.
    delay_periods : (3,) whole control periods, ≥ 0.
    info : other keys (uncertainties, fit RMS, where it was identified).
    """

    key: ClassVar[str] = "drives"
    tau_s: np.ndarray
    velocity_gain: np.ndarray
    delay_periods: np.ndarray = field(default_factory=lambda: np.zeros(3, int))
    info: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        e = {"tau_s": _as_list(self.tau_s), "velocity_gain": _as_list(self.velocity_gain),
             "delay_periods": _as_list(self.delay_periods)}
        object.__setattr__(self, "tau_s", _triple(e, "tau_s", self.key, lo=0.0))
        object.__setattr__(self, "velocity_gain",
                           _triple(e, "velocity_gain", self.key, lo=0.0, strict=True))
        object.__setattr__(self, "delay_periods",
                           _triple(e, "delay_periods", self.key, lo=0.0, integer=True))

    @classmethod
    def from_dict(cls, entry: Any) -> DriveModel:
        e = _mapping(entry, cls.key)
        for k in ("tau_s", "velocity_gain"):
            if k not in e:
                raise ParameterError("missing", column=f"{cls.key}.{k}")
        return cls(e["tau_s"], e["velocity_gain"], e.get("delay_periods", [0, 0, 0]),
                   _info(e, {"tau_s", "velocity_gain", "delay_periods"}))

    def to_dict(self) -> dict[str, Any]:
        return {"tau_s": [float(v) for v in self.tau_s],
                "velocity_gain": [float(v) for v in self.velocity_gain],
                "delay_periods": [int(v) for v in self.delay_periods],
                "model": "v' = (g*u(t - d*T) - v)/tau per motor (velocity mode)",
                **_drop(self.info, {"model"})}


@dataclass(frozen=True)
class CameraModel:
    """One calibrated camera: orthographic, ``px = origin + k·S·R·X``.

    Attributes
    ----------
    plane : ``flexion`` or ``abduction``.
    px_per_mm : k, > 0.
    R : (3, 3) rotation of the image plane.
    origin_px : (2,) the image of the base origin.
    """

    plane: str
    px_per_mm: float
    R: np.ndarray
    origin_px: np.ndarray
    info: dict[str, Any] = field(default_factory=dict, compare=False)

    @classmethod
    def from_dict(cls, plane: str, entry: Any) -> CameraModel:
        where = f"cameras.{plane}"
        e = _mapping(entry, where)
        k = _number(e, "px_per_mm", where, positive=True)
        try:
            R = np.asarray(e.get("R"), dtype=float)
            origin = np.asarray(e.get("origin_px", [0.0, 0.0]), dtype=float)
        except (TypeError, ValueError):
            raise ParameterError("R must be a 3x3 list and origin_px two numbers",
                                 column=where) from None
        if R.shape != (3, 3) or not np.all(np.isfinite(R)) \
                or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) \
                or not np.linalg.det(R) > 0:
            raise ParameterError("not a rotation matrix", column=f"{where}.R")
        if origin.shape != (2,) or not np.all(np.isfinite(origin)):
            raise ParameterError("must be two numbers (px)", column=f"{where}.origin_px")
        return cls(plane, k, R, origin, _info(e, {"plane", "px_per_mm", "R", "origin_px"}))

    def to_dict(self) -> dict[str, Any]:
        return {"plane": self.plane, "px_per_mm": self.px_per_mm, "R": self.R.tolist(),
                "origin_px": [float(v) for v in self.origin_px],
                "model": "px = origin + k * S * R * X (orthographic)",
                **_drop(self.info, {"model"})}


@dataclass(frozen=True)
class Cameras(Section):
    """The calibrated cameras, by plane."""

    key: ClassVar[str] = "cameras"
    by_plane: dict[str, CameraModel]

    @classmethod
    def from_dict(cls, entry: Any) -> Cameras:
        e = _mapping(entry, cls.key)
        bad = [p for p in e if p not in ("flexion", "abduction")]
        if bad:
            raise ParameterError("cameras are keyed by plane: flexion, abduction",
                                 column=f"cameras.{bad[0]}")
        return cls({p: CameraModel.from_dict(p, v) for p, v in e.items()})

    def to_dict(self) -> dict[str, Any]:
        return {p: c.to_dict() for p, c in self.by_plane.items()}

    def rotation(self, plane: str) -> np.ndarray:
        """R (3, 3) of the ``plane`` camera.

        Raises
        ------
        ParameterError
            When there is no calibrated camera of that plane.
        """
        if plane not in self.by_plane:
            raise ParameterError(f"no calibrated {plane} camera (calibrate with a {plane} "
                                 "camera set to get one)", column="cameras")
        return self.by_plane[plane].R


MAX_TILT = 0.2      # rad (11°): beyond that it is not a tolerance but another finger


@dataclass(frozen=True)
class Axes(Section):
    """Joint axes away from the drawing: per revolute joint (q1 about base y; q2, β, q3,
    q4 about x) two small angles ``(a, b)`` rad that turn the drawn axis ``e`` by
    ``t = |(a, b)|`` towards ``a·u + b·z`` (``u`` = y for the flexion joints, x for the
    abduction): ``n = cos t·e + sin t·(a u + b z)/t``. Joints left out are as drawn.

    The angles are the parameter vector's ``tilt_<joint>_a``/``_b`` entries, which the
    kinematic model honours; a file whose section tilts any axis is written with schema
    ``spfinger.params/2``, so readers that predate the section refuse it rather than drop
    the tilts."""

    key: ClassVar[str] = "axes"
    angles: np.ndarray                    # (5, 2) rad, AXIS_JOINTS order
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, entry: Any) -> Axes:
        e = _mapping(entry, cls.key)
        units = e.get("units", "rad")
        if units != "rad":
            raise ParameterError("axis angles are in rad", column="axes.units", value=units)
        angles = np.zeros((len(AXIS_JOINTS), 2))
        for k, joint in enumerate(AXIS_JOINTS):
            if joint not in e:
                continue
            v = e[joint]
            if not (isinstance(v, list | tuple) and len(v) == 2
                    and all(is_real_number(x) and abs(x) <= MAX_TILT for x in v)):
                raise ParameterError(f"must be two angles in rad, each within ±{MAX_TILT}",
                                     column=f"axes.{joint}", value=v)
            angles[k] = v
        return cls(angles, _info(e, {*AXIS_JOINTS, "units"}))

    @property
    def tilted(self) -> bool:
        """Whether any axis is off the drawing."""
        return bool(np.any(self.angles != 0.0))

    def tilt_of(self, joint: str) -> float:
        """How far (rad) ``joint``'s axis is turned from the drawing."""
        return float(np.hypot(*self.angles[AXIS_JOINTS.index(joint)]))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"units": "rad"}
        out.update({j: [float(a), float(b)] for j, (a, b) in zip(AXIS_JOINTS, self.angles,
                                                                   strict=True)})
        return {**out, **_drop(self.info, {*AXIS_JOINTS, "units"})}


@dataclass(frozen=True)
class Marker(Section):
    """The point a tracker measures, when it is not the fingertip: a marker (or the
    prism's centre) on the distal link, ``offset`` from the fingertip in the distal link's
    frame (the frame of ``GI``, turning with q4), as the CAD places it, with a 1-σ
    ``tolerance`` per coordinate (how well the marker sits where the CAD says).

    The planners and the exports drive the fingertip; a calibration fits the marker's
    point and gives the tip as that point less the offset, its uncertainty including the
    tolerance (marker data alone cannot tell where on the link the tip is).
    """

    key: ClassVar[str] = "marker"
    offset: np.ndarray
    tolerance: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, entry: Any) -> Marker:
        e = _mapping(entry, cls.key)
        v = e.get("offset_mm")
        if not (isinstance(v, list | tuple) and len(v) == 3
                and all(is_real_number(x) for x in v)):
            raise ParameterError("must be three numbers (x, y, z mm in the distal link's "
                                 "frame)", column="marker.offset_mm", value=v)
        offset = np.asarray(v, dtype=float)
        tol = _number(e, "tolerance_mm", cls.key) if "tolerance_mm" in e else 0.0
        if tol < 0:
            raise ParameterError("must be ≥ 0 (mm, 1 σ per coordinate)",
                                 column="marker.tolerance_mm", value=tol)
        return cls(offset, tol, _info(e, {"offset_mm", "tolerance_mm"}))

    def to_dict(self) -> dict[str, Any]:
        return {"offset_mm": [float(v) for v in self.offset],
                "tolerance_mm": float(self.tolerance), "frame": "distal link (GI's)",
                **_drop(self.info, {"frame"})}


def marker_as_tip(params: Any, sign: float = 1.0) -> Any:
    """The parameters whose fingertip is the measured marker (``GI + offset``; with
    ``sign=-1`` the way back, a marker point's parameters to the tip's); unchanged without
    a ``marker`` section."""
    marker = section_of(params, Marker)
    if marker is None:
        return params
    vectors = dict(params.vectors)
    vectors["GI"] = np.asarray(vectors["GI"], dtype=float) + sign * marker.offset
    return params.replace(vectors=vectors)


def _as_list(v: Any) -> Any:
    return v.tolist() if isinstance(v, np.ndarray) else v


def _drop(d: Mapping[str, Any], keys: set[str]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if k not in keys}


#: The sections a parameter file may carry, by key.
SECTIONS: dict[str, type[Section]] = {c.key: c for c in (Backlash, HallError, DriveModel,
                                                         Cameras, Axes, Marker)}


S = TypeVar("S", bound=Section)


def parse_section(cls: type[S], entry: Any, source: str | None = None) -> S:
    """``entry`` parsed by ``cls``; a malformed one raises :class:`ParameterError` naming
    the key, and the file when ``source`` is given."""
    try:
        return cls.from_dict(entry)  # type: ignore[return-value]
    except ParameterError as exc:
        if source is None:
            raise
        raise ParameterError(exc.message, source=source, column=exc.column,
                             value=exc.value) from None


def section_of(params: Any, cls: type[S], *, source: str | None = None) -> S | None:
    """The parsed ``cls`` section of a parameter set (None when the file has none).

    Raises
    ------
    ParameterError
        When the entry is malformed (naming the key, and ``source`` when given).
    """
    entry = getattr(params, "extra", {}).get(cls.key)
    return None if entry is None else parse_section(cls, entry, source)
