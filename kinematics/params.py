"""Finger parameters: the geometry, motor calibration and limits, and the parameter file.

The parameter file is a contract (docs/architecture.md, "File contracts"): ``schema`` =
``spfinger.params/1``; ``geometry`` holds every vector as ``[x, y, z]`` in mm and ``l2..l5``
in mm; ``motors`` holds ``offset`` ``[o1, o2, o3]``, ``abduction_ratio``, ``limits``
``[[lo1, hi1], [lo2, hi2], [lo3, hi3]]`` (rad, mm, mm) and ``speed_limits`` (rad/s, mm/s,
mm/s); ``branches`` the assembly mode (the ± of each loop); ``registration`` (optional)
``{"R": 3x3, "t": [mm]}`` with ``p_meas = R p_base + t``. Unknown top-level keys are kept
as they are, so a file round-trips through spfinger without losing what others wrote.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from spfinger.kinematics.errors import InputError, ParameterError
from spfinger.kinematics.fileio import atomic_write_text, is_real_number

__all__ = [
    "AXIS_JOINTS",
    "AXIS_PARAM_NAMES",
    "LENGTH_NAMES",
    "MOTOR_PARAM_NAMES",
    "N_PARAMS",
    "PARAM_NAMES",
    "SCHEMA",
    "SCHEMA_TILTED",
    "TILT_INDEX",
    "VECTOR_NAMES",
    "FingerParams",
    "Registration",
    "dumps_params",
    "is_real_number",
    "load_params",
    "param_unit",
    "params_from_dict",
    "save_params",
]

SCHEMA = "spfinger.params/1"
#: the schema of a file whose ``axes`` section tilts a joint axis: a reader that does not
#: know the section must refuse such a file rather than drop the tilts
SCHEMA_TILTED = "spfinger.params/2"

#: Geometry vectors, in the order they appear in the parameter vector.
VECTOR_NAMES: tuple[str, ...] = ("P2", "P3", "OA", "AB", "AC", "OD", "DF", "DG", "DE", "GH", "GI")
#: Rod lengths l2..l5 (mm).
LENGTH_NAMES: tuple[str, ...] = ("l2", "l3", "l4", "l5")
#: Motor calibration entries of the parameter vector.
MOTOR_PARAM_NAMES: tuple[str, ...] = ("o1", "o2", "o3", "abduction_ratio")

#: The revolute joints whose axes may be tilted off the drawing (the parameter file's
#: ``axes`` section, :class:`~spfinger.kinematics.sections.Axes`), in its order.
AXIS_JOINTS: tuple[str, ...] = ("q1", "q2", "beta", "q3", "q4")
#: The axis tilts of the parameter vector: two small angles per joint (rad), zero for a
#: finger as drawn.
AXIS_PARAM_NAMES: tuple[str, ...] = tuple(f"tilt_{j}_{c}" for j in AXIS_JOINTS for c in "ab")

#: Names of the entries of the flat parameter vector ``p`` (51 entries): 33 vector
#: components, 4 rods, 3 zeros, the abduction ratio, 10 axis tilts.
PARAM_NAMES: tuple[str, ...] = (
    tuple(f"{v}{c}" for v in VECTOR_NAMES for c in "xyz") + LENGTH_NAMES + MOTOR_PARAM_NAMES
    + AXIS_PARAM_NAMES
)
N_PARAMS = len(PARAM_NAMES)
#: index of the first axis tilt in the parameter vector
TILT_INDEX = PARAM_NAMES.index(AXIS_PARAM_NAMES[0])

_UNITS = {"o1": "rad", "abduction_ratio": "1", **dict.fromkeys(AXIS_PARAM_NAMES, "rad")}


def param_unit(name: str) -> str:
    """Unit of parameter ``name`` (``mm``, ``rad`` or ``1``)."""
    return _UNITS.get(name, "mm")


@dataclass(frozen=True)
class Registration:
    """Rigid map from the finger base frame to a measurement frame: ``p = R b + t``.

    Parameters
    ----------
    R : numpy.ndarray, shape (3, 3)
        Rotation matrix (orthonormal, det +1).
    t : numpy.ndarray, shape (3,)
        Translation in mm.
    """

    R: np.ndarray
    t: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Base-frame points of shape (..., 3) mm to the measurement frame."""
        return np.asarray(points, dtype=float) @ self.R.T + self.t

    def inverse_apply(self, points: np.ndarray) -> np.ndarray:
        """Measurement-frame points of shape (..., 3) mm back to the base frame."""
        return (np.asarray(points, dtype=float) - self.t) @ self.R

    @staticmethod
    def identity() -> Registration:
        return Registration(np.eye(3), np.zeros(3))

    def to_dict(self) -> dict[str, Any]:
        return {"R": self.R.tolist(), "t": self.t.tolist()}


@dataclass(frozen=True)
class FingerParams:
    """Every number the kinematic model needs, plus limits and the assembly mode.

    Attributes
    ----------
    vectors : dict of str to numpy.ndarray, shape (3,)
        The geometry vectors of :data:`VECTOR_NAMES` in mm, each in its frame
        (docs/kinematics.md, "Conventions").
    lengths : dict of str to float
        Rod lengths ``l2..l5`` in mm.
    offsets : numpy.ndarray, shape (3,)
        Motor readings at the kinematic zero: o1 rad, o2 and o3 mm.
    abduction_ratio : float
        ``q1 = abduction_ratio * (m1 - o1)``.
    limits : numpy.ndarray, shape (3, 2)
        Allowed motor readings ``[[lo, hi], ...]`` (rad, mm, mm).
    speed_limits : numpy.ndarray, shape (3,)
        Maximum motor speeds (rad/s, mm/s, mm/s).
    branches : tuple of int or None
        Assembly mode, the sign (+1/-1) picked in each loop's ``atan2 ± acos`` solution.
        ``None`` means "derive it from the straight finger at the offsets".
    registration : Registration or None
        Base frame → measurement frame, when known.
    extra : dict
        Every other top-level key of the file (covariance, provenance, ...), kept verbatim.
    """

    vectors: Mapping[str, np.ndarray]
    lengths: Mapping[str, float]
    offsets: np.ndarray
    abduction_ratio: float = 1.0
    limits: np.ndarray = field(default_factory=lambda: np.array([[-np.inf, np.inf]] * 3))
    speed_limits: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    branches: tuple[int, int, int, int] | None = None
    registration: Registration | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    # -- the flat parameter vector -------------------------------------------------------
    def to_vector(self) -> np.ndarray:
        """The 51-entry parameter vector in :data:`PARAM_NAMES` order."""
        parts = [np.asarray(self.vectors[v], dtype=float) for v in VECTOR_NAMES]
        parts.append(np.array([self.lengths[n] for n in LENGTH_NAMES], dtype=float))
        parts.append(np.asarray(self.offsets, dtype=float))
        parts.append(np.array([self.abduction_ratio], dtype=float))
        parts.append(self.axis_angles.ravel())
        return np.concatenate(parts)

    def with_vector(self, p: np.ndarray) -> FingerParams:
        """A copy with geometry, motor calibration and axis tilts taken from vector ``p``
        (51,). The tilts go to the ``axes`` section; a file without one gets none while
        the tilts stay zero, so an untilted finger's file keeps its schema."""
        p = np.asarray(p, dtype=float)
        if p.shape != (N_PARAMS,):
            raise ParameterError(f"parameter vector must have shape ({N_PARAMS},), got {p.shape}")
        vectors = {v: p[3 * i : 3 * i + 3].copy() for i, v in enumerate(VECTOR_NAMES)}
        k = 3 * len(VECTOR_NAMES)
        lengths = {n: float(p[k + i]) for i, n in enumerate(LENGTH_NAMES)}
        k += len(LENGTH_NAMES)
        extra = self.extra
        tilts = p[TILT_INDEX:].reshape(len(AXIS_JOINTS), 2)
        if "axes" in extra or np.any(tilts != 0.0):
            from spfinger.kinematics.sections import Axes, parse_section

            info = parse_section(Axes, extra["axes"]).info if "axes" in extra else {}
            extra = {**extra, "axes": Axes(tilts.copy(), info).to_dict()}
        return replace(
            self,
            vectors=vectors,
            lengths=lengths,
            offsets=p[k : k + 3].copy(),
            abduction_ratio=float(p[k + 3]),
            extra=extra,
        )

    @property
    def axis_angles(self) -> np.ndarray:
        """The joint-axis tilts (5, 2) rad of the ``axes`` section, :data:`AXIS_JOINTS`
        order (zeros without one)."""
        if "axes" not in self.extra:
            return np.zeros((len(AXIS_JOINTS), 2))
        from spfinger.kinematics.sections import Axes, parse_section

        return parse_section(Axes, self.extra["axes"]).angles.copy()

    @property
    def axes_tilted(self) -> bool:
        """Whether the file's ``axes`` section turns any joint axis off the drawing."""
        return "axes" in self.extra and bool(np.any(self.axis_angles != 0.0))

    def replace(self, **changes: Any) -> FingerParams:
        """A copy with the given fields changed (``dataclasses.replace``)."""
        return replace(self, **changes)

    # -- the file ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The parameter-file form (JSON-ready)."""
        out: dict[str, Any] = {"schema": SCHEMA_TILTED if self.axes_tilted else SCHEMA}
        geometry: dict[str, Any] = {v: [float(x) for x in self.vectors[v]] for v in VECTOR_NAMES}
        geometry.update({n: float(self.lengths[n]) for n in LENGTH_NAMES})
        out["geometry"] = geometry
        out["motors"] = {
            "offset": [float(x) for x in self.offsets],
            "abduction_ratio": float(self.abduction_ratio),
            "limits": [[float(lo), float(hi)] for lo, hi in self.limits],
            "speed_limits": [float(x) for x in self.speed_limits],
            "units": {"m1": "rad", "m2": "mm", "m3": "mm"},
        }
        if self.branches is not None:
            out["branches"] = [int(b) for b in self.branches]
        if self.registration is not None:
            out["registration"] = self.registration.to_dict()
        for key, value in self.extra.items():
            if key not in out:
                out[key] = value
        return out


def _finite_array(value: Any, shape: tuple[int, ...], key: str, source: str | None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError("not a number array", source=source, column=key, value=value) from None
    if arr.shape != shape:
        raise ParameterError(
            f"expected shape {list(shape)}, got {list(arr.shape)}",
            source=source,
            column=key,
            value=value,
        )
    if not np.all(np.isfinite(arr)):
        raise ParameterError("must be finite (no NaN/inf)", source=source, column=key, value=value)
    return arr


def _section(d: Mapping[str, Any], key: str, source: str | None) -> Mapping[str, Any]:
    if key not in d:
        raise ParameterError("missing key", source=source, column=key)
    sec = d[key]
    if not isinstance(sec, Mapping):
        raise ParameterError("must be an object", source=source, column=key, value=sec)
    return sec


def params_from_dict(d: Mapping[str, Any], source: str | None = None) -> FingerParams:
    """Validate a parameter-file dictionary and return :class:`FingerParams`.

    Raises
    ------
    ParameterError
        Naming the file (``source``), the key and the bad value.
    """
    if not isinstance(d, Mapping):
        raise ParameterError("parameter file must hold a JSON object", source=source)
    schema = d.get("schema")
    version = _schema_version(schema, "spfinger.params/")
    if version is not None and version > 2:
        raise ParameterError("written by a newer spfinger (this one reads spfinger.params/1 "
                             "and /2): upgrade spfinger to read it", source=source,
                             column="schema", value=schema)
    if schema not in (SCHEMA, SCHEMA_TILTED):
        raise ParameterError(f"unsupported schema, expected {SCHEMA!r} (or "
                             f"{SCHEMA_TILTED!r} with tilted joint axes)", source=source,
                             column="schema", value=schema)
    geo = _section(d, "geometry", source)
    _refuse_unknown(geo, (*VECTOR_NAMES, *LENGTH_NAMES), "geometry", source)
    vectors = {}
    for v in VECTOR_NAMES:
        if v not in geo:
            raise ParameterError("missing key", source=source, column=f"geometry.{v}")
        vectors[v] = _finite_array(geo[v], (3,), f"geometry.{v}", source)
    lengths = {}
    for n in LENGTH_NAMES:
        if n not in geo:
            raise ParameterError("missing key", source=source, column=f"geometry.{n}")
        val = float(_finite_array(geo[n], (), f"geometry.{n}", source))
        if val <= 0:
            raise ParameterError("rod length must be positive", source=source,
                                 column=f"geometry.{n}", value=geo[n])
        lengths[n] = val
    mot = _section(d, "motors", source)
    _refuse_unknown(mot, ("offset", "abduction_ratio", "limits", "speed_limits", "units"),
                    "motors", source)
    if "units" in mot and mot["units"] != {"m1": "rad", "m2": "mm", "m3": "mm"}:
        raise ParameterError("motor readings are m1 in rad, m2 and m3 in mm (convert the "
                             "file's offsets and limits)", source=source,
                             column="motors.units", value=mot["units"])
    if "offset" not in mot:
        raise ParameterError("missing key", source=source, column="motors.offset")
    offsets = _finite_array(mot["offset"], (3,), "motors.offset", source)
    ratio = float(_finite_array(mot.get("abduction_ratio", 1.0), (), "motors.abduction_ratio",
                                source))
    if ratio == 0:
        raise ParameterError("must be non-zero", source=source, column="motors.abduction_ratio",
                             value=ratio)
    limits = np.array([[-np.inf, np.inf]] * 3)
    if "limits" in mot:
        limits = _finite_array(mot["limits"], (3, 2), "motors.limits", source)
        if np.any(limits[:, 0] >= limits[:, 1]):
            raise ParameterError("each limit needs lo < hi", source=source,
                                 column="motors.limits", value=mot["limits"])
        _plausible_limits(limits, source)
    speed = np.full(3, np.inf)
    if "speed_limits" in mot:
        speed = _finite_array(mot["speed_limits"], (3,), "motors.speed_limits", source)
        if np.any(speed <= 0):
            raise ParameterError("speed limits must be positive", source=source,
                                 column="motors.speed_limits", value=mot["speed_limits"])
    branches = None
    if d.get("branches") is not None:
        b = d["branches"]
        if (not isinstance(b, list) or len(b) != 4
                or any(x not in (1, -1) or isinstance(x, bool) for x in b)):
            raise ParameterError("branches must be a list of four +1/-1", source=source,
                                 column="branches", value=b)
        branches = tuple(int(x) for x in b)
    registration = None
    if d.get("registration") is not None:
        reg = _section(d, "registration", source)
        R = _finite_array(reg.get("R"), (3, 3), "registration.R", source)
        t = _finite_array(reg.get("t"), (3,), "registration.t", source)
        if (not np.allclose(R.T @ R, np.eye(3), atol=1e-6)
                or not math.isclose(np.linalg.det(R), 1.0, abs_tol=1e-6)):
            raise ParameterError("registration.R must be a rotation matrix", source=source,
                                 column="registration.R", value=reg.get("R"))
        registration = Registration(R, t)
    known = {"schema", "geometry", "motors", "branches", "registration"}
    extra = {k: v for k, v in d.items() if k not in known}
    _check_sections(extra, source)
    return FingerParams(vectors=vectors, lengths=lengths, offsets=offsets,
                        abduction_ratio=ratio, limits=limits, speed_limits=speed,
                        branches=branches, registration=registration, extra=extra)


def _schema_version(schema: Any, prefix: str) -> int | None:
    """The number after ``prefix`` in a schema string (None when it has no such form)."""
    if isinstance(schema, str) and schema.startswith(prefix) and \
            schema[len(prefix):].isdigit():
        return int(schema[len(prefix):])
    return None


def _refuse_unknown(section: Mapping[str, Any], known: tuple[str, ...], name: str,
                    source: str | None) -> None:
    """A key the reader does not know is most likely a typo, whose value would otherwise
    be dropped silently (and the default used in its place)."""
    unknown = [k for k in section if k not in known]
    if unknown:
        import difflib

        # keys compared without case and with the look-alikes l/I/1 and O/0 folded
        fold = str.maketrans("l1o", "ii0")

        def norm(k: str) -> str:
            return k.lower().translate(fold)

        folded = {norm(k): k for k in known}
        close = difflib.get_close_matches(norm(str(unknown[0])), list(folded), n=1,
                                          cutoff=0.5)
        hint = f" (did you mean {folded[close[0]]!r}?)" if close else ""
        raise ParameterError(f"unknown key{hint}; {name} holds {', '.join(known)}",
                             source=source, column=f"{name}.{unknown[0]}")


#: readings beyond these cannot be the finger's: m1 in rad (a quarter turn of
#: abduction), the sliders in mm (a lead screw of the finger's size)
_PLAUSIBLE_LIMITS = (math.pi / 2, 200.0, 200.0)


def _plausible_limits(limits: np.ndarray, source: str | None) -> None:
    """Limits in the wrong unit become the drives' software limits: refuse them."""
    for j, bound in enumerate(_PLAUSIBLE_LIMITS):
        worst = float(np.abs(limits[j]).max())
        if worst > bound:
            if j == 0:
                why = (f"m1 is in rad and ±{bound:.3g} rad is a quarter turn: degrees? "
                       f"({worst:g}° = {math.radians(worst):.4g} rad)")
            else:
                why = f"m{j + 1} is in mm and a slider travels far less than {bound:g} mm"
            raise ParameterError(f"implausible motor limit: {why}", source=source,
                                 column=f"motors.limits[{j}]", value=limits[j].tolist())


def _check_sections(extra: Mapping[str, Any], source: str | None) -> None:
    """Refuse a malformed optional section now, not when a reader first needs it."""
    from spfinger.kinematics.sections import SECTIONS, parse_section

    for key, cls in SECTIONS.items():
        if key in extra:
            parse_section(cls, extra[key], source)


def load_params(path: str | os.PathLike[str]) -> FingerParams:
    """Read and validate a parameter file (JSON; ``.yaml``/``.yml`` read as YAML).

    Raises
    ------
    ParameterError
        On an unreadable file, bad JSON/YAML, or any malformed entry, naming file and key.
    """
    from spfinger.kinematics.fileio import read_json, read_yaml

    src = str(path)
    try:
        d = read_yaml(path) if src.endswith((".yaml", ".yml")) else read_json(path)
    except ParameterError:
        raise
    except InputError as exc:  # unreadable or not text: say it is the parameter file
        raise ParameterError(exc.message, source=src, line=exc.line,
                             column=exc.column) from None
    return params_from_dict(d, source=src)


def dumps_params(params: FingerParams) -> str:
    """The JSON text of a parameter file: indented, with short number lists on one line."""
    return _dumps(params.to_dict(), 0) + "\n"


def _dumps(obj: Any, level: int) -> str:
    pad, inner = "  " * level, "  " * (level + 1)
    if isinstance(obj, Mapping):
        if not obj:
            return "{}"
        items = [f"{inner}{json.dumps(str(k))}: {_dumps(v, level + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(obj, (list, tuple)):
        flat = json.dumps(obj)
        if len(flat) <= 88 and all(not isinstance(x, (Mapping, list, tuple)) or
                                   all(not isinstance(y, (Mapping, list, tuple)) for y in x)
                                   for x in obj):
            return flat
        return "[\n" + ",\n".join(inner + _dumps(x, level + 1) for x in obj) + "\n" + pad + "]"
    return json.dumps(obj)


def save_params(params: FingerParams, path: str | os.PathLike[str]) -> None:
    """Write ``params`` as a JSON parameter file, atomically."""
    atomic_write_text(path, dumps_params(params))
