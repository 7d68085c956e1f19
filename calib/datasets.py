"""Calibration datasets: the file forms, one validating loader, and writers.

Forms (docs/architecture.md, "File contracts"; the sidecar is ``NAME.json`` beside ``NAME.csv``):

``3d``
    CSV ``m1,m2,m3,x,y,z`` (rad, mm, mm; fingertip mm in the measurement frame), optional
    ``sigma`` (mm), ``pose`` (repeat group) and ``approach`` (+1/-1/0). Sidecar optional.
``planar``
    CSV ``m1,m2,m3,u,v`` (u, v in pixels), optional ``pose``, ``approach``. Sidecar required:
    ``plane`` (flexion|abduction), ``px_per_mm`` and ``px_per_mm_sigma`` (the prism ratio),
    ``pixel_sigma``, ``fps``.
``trajectory``
    CSV ``frame,u,v`` (a tracked point per video frame), optional ``m1,m2,m3`` (encoders at
    the frame). Sidecar required: ``plane``, ``px_per_mm``, ``px_per_mm_sigma``,
    ``pixel_sigma``, ``fps``, ``path`` (``{"name", "waypoints" [[x,y,z] mm, base frame],
    "speed_mm_s"}``), optional ``trial``.

Every error names file, line (as an editor numbers it; the header is line 1), column and
value.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spfinger.kinematics.errors import InputError
from spfinger.kinematics.fileio import (
    atomic_open,
    atomic_write_text,
    read_json,
    read_table,
    read_text,
)
from spfinger.kinematics.frames import PLANE_NAMES
from spfinger.kinematics.params import is_real_number

__all__ = ["DATASET_SCHEMA", "Dataset", "check_length_unit", "load_dataset", "sidecar_path",
           "write_dataset"]

DATASET_SCHEMA = "spfinger.dataset/1"
KINDS = ("3d", "planar", "trajectory")
PLANES = PLANE_NAMES

_REQUIRED = {
    "3d": ("m1", "m2", "m3", "x", "y", "z"),
    "planar": ("m1", "m2", "m3", "u", "v"),
    "trajectory": ("frame", "u", "v"),
}
_OPTIONAL = {
    "3d": ("sigma", "pose", "approach"),
    "planar": ("pose", "approach"),
    "trajectory": ("m1", "m2", "m3", "t"),
}
_META_REQUIRED = {
    "planar": ("plane", "px_per_mm", "px_per_mm_sigma", "pixel_sigma", "fps"),
    "trajectory": ("plane", "px_per_mm", "px_per_mm_sigma", "pixel_sigma", "fps", "path"),
}

# plausibility bounds: far outside anything this finger can read or reach
_M1_MAX_RAD = math.pi
_SLIDER_MAX_MM = 100.0
_POINT_MAX_MM = 5000.0
_PIXEL_MAX = 100_000.0


@dataclass(frozen=True)
class Dataset:
    """A validated dataset.

    Attributes
    ----------
    kind : {"3d", "planar", "trajectory"}
    motors : (n, 3) readings (rad, mm, mm), or None for a trajectory without encoders.
    points : (n, 3) mm (3d) or (n, 2) px (planar, trajectory).
    sigma : (n,) per-point σ (mm for 3d, px otherwise), or None when unknown.
    meta : the sidecar (empty dict when there is none).
    source : the CSV path.
    extra : other optional columns that were present (``pose``, ``approach``, ``frame``).
    sha256 : hash of the CSV bytes (provenance).
    lines : (n,) int, the CSV line (editor numbering) of each row, for messages.
    rows : (n,) int, each row's number among the data rows of the original set (from 1):
        kept through :meth:`subset`, so a fold or the inliers still name the right row.
    """

    kind: str
    motors: np.ndarray | None
    points: np.ndarray
    sigma: np.ndarray | None
    meta: dict[str, Any]
    source: str
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    sha256: str = ""
    lines: np.ndarray | None = None
    rows: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def plane(self) -> str | None:
        return self.meta.get("plane")

    def subset(self, index: np.ndarray) -> Dataset:
        """The rows ``index`` (integer or boolean array) as a new dataset."""
        idx = np.asarray(index)
        return Dataset(self.kind, None if self.motors is None else self.motors[idx],
                       self.points[idx], None if self.sigma is None else self.sigma[idx],
                       self.meta, self.source, {k: v[idx] for k, v in self.extra.items()},
                       self.sha256, None if self.lines is None else self.lines[idx],
                       self.row_numbers()[idx])

    def row_numbers(self) -> np.ndarray:
        """(n,) each row's number in the original set, from 1."""
        return np.arange(1, len(self) + 1) if self.rows is None else self.rows

    def where(self, i: int) -> str:
        """Row i named for a message: the file's line when read from a file, else the
        data row."""
        if self.lines is not None:
            return f"line {int(self.lines[i])}"
        return f"row {int(self.row_numbers()[i])}"


def sidecar_path(csv_path: str | os.PathLike[str]) -> Path:
    """``D.csv`` → ``D.json``."""
    return Path(csv_path).with_suffix(".json")


def _read_sidecar(path: Path) -> dict[str, Any]:
    side = sidecar_path(path)
    if not side.exists():
        return {}
    meta = read_json(side)
    if not isinstance(meta, dict):
        raise InputError("sidecar must hold a JSON object", source=str(side))
    schema = meta.get("schema", DATASET_SCHEMA)
    if schema != DATASET_SCHEMA:
        newer = isinstance(schema, str) and schema.startswith("spfinger.dataset/")
        raise InputError("written by a newer spfinger (this one reads "
                         f"{DATASET_SCHEMA}): upgrade spfinger to read it" if newer else
                         f"not a dataset sidecar (expected schema {DATASET_SCHEMA!r})",
                         source=str(side), column="schema", value=schema)
    return meta


def _guess_kind(path: Path, meta: dict[str, Any]) -> str:
    if "kind" in meta:
        kind = meta["kind"]
        if kind not in KINDS:
            raise InputError(f"unknown dataset kind (expected one of {KINDS})",
                             source=str(sidecar_path(path)), column="kind", value=kind)
        return str(kind)
    text = read_text(path)
    first = next((ln for ln in text.split("\n") if ln.strip()), "")
    header = [h.strip() for h in first.replace(";", ",").replace("\t", ",").split(",")]
    if "frame" in header:
        return "trajectory"
    if "u" in header and "x" not in header:
        return "planar"
    return "3d"


def load_dataset(path: str | os.PathLike[str], *, limits: np.ndarray | None = None,
                 kind: str | None = None, length_unit: str = "mm", angle_unit: str = "rad",
                 slider_unit: str = "mm") -> Dataset:
    """Load and validate a dataset of any form.

    Parameters
    ----------
    path : the CSV; its sidecar ``.json`` is read when present (required for camera forms).
    limits : (3, 2), optional
        Motor limits: a reading outside them is an error (naming row, column, value).
    kind : force a form instead of reading it from the sidecar/header.
    length_unit, angle_unit, slider_unit : the file's units of x, y, z (and σ), of m1, and
        of m2, m3 (keys of :data:`LENGTH_UNITS` and :data:`ANGLE_UNITS`); the dataset is
        converted to mm and rad on load, before any check.

    Raises
    ------
    InputError
        For the first problem found, naming file, row, column and value.
    """
    p = Path(path)
    src = str(p)
    if not p.exists():
        raise InputError("no such file", source=src)
    meta = _read_sidecar(p)
    kind = kind or _guess_kind(p, meta)
    side = str(sidecar_path(p))
    for key in _META_REQUIRED.get(kind, ()):
        if key not in meta:
            raise InputError(f"{kind} dataset needs sidecar key {key!r}", source=side,
                             column=key)
    if kind in _META_REQUIRED:
        if meta["plane"] not in PLANES:
            raise InputError(f"plane must be one of {PLANES}", source=side, column="plane",
                             value=meta["plane"])
        for key in ("px_per_mm", "px_per_mm_sigma", "pixel_sigma", "fps"):
            _positive_number(meta, key, side)
    for name, unit, table in (("length_unit", length_unit, LENGTH_UNITS),
                              ("slider_unit", slider_unit, LENGTH_UNITS),
                              ("angle_unit", angle_unit, ANGLE_UNITS)):
        if unit not in table:
            raise InputError(f"unknown unit (one of {', '.join(table)})",
                             column=f"--{name.replace('_', '-')}", value=unit)
    cols = read_table(p, _REQUIRED[kind], _OPTIONAL[kind])
    n = cols[_REQUIRED[kind][0]].size
    has_motors = all(c in cols for c in ("m1", "m2", "m3"))
    if kind == "trajectory" and any(c in cols for c in ("m1", "m2", "m3")) and not has_motors:
        raise InputError("m1, m2, m3 go together", source=src,
                         column=next(c for c in ("m1", "m2", "m3") if c not in cols))
    motors = np.column_stack([cols["m1"], cols["m2"], cols["m3"]]) if has_motors else None
    if motors is not None:
        motors = motors * np.array([ANGLE_UNITS[angle_unit], LENGTH_UNITS[slider_unit],
                                    LENGTH_UNITS[slider_unit]])
        _check_motors(motors, src, limits, cols.lines)
    mm = LENGTH_UNITS[length_unit] if kind == "3d" else 1.0
    if kind == "3d":
        points = np.column_stack([cols["x"], cols["y"], cols["z"]]) * mm
        _check_points(points, ("x", "y", "z"), _POINT_MAX_MM, "mm", src, cols.lines)
        if np.all(np.abs(points) < 1.0):
            raise InputError("every fingertip coordinate is below 1: x, y, z must be in mm "
                             "(looks like metres: --length-unit m)", source=src, column="x",
                             line=cols.line_of(0),
                             value=float(points[0, 0]))
    else:
        points = np.column_stack([cols["u"], cols["v"]])
        _check_points(points, ("u", "v"), _PIXEL_MAX, "px", src, cols.lines)
    sigma = None
    if "sigma" in cols:
        sigma = cols["sigma"] * mm
        bad = np.flatnonzero(sigma <= 0)
        if bad.size:
            raise InputError("sigma must be positive", source=src, line=cols.line_of(int(bad[0])),
                             column="sigma", value=float(sigma[bad[0]]))
    elif kind == "3d" and "sigma_mm" in meta:
        sigma = np.full(n, _positive_number(meta, "sigma_mm", side))
    elif kind != "3d":
        sigma = np.full(n, float(meta["pixel_sigma"]))
    extra = {k: cols[k] for k in ("pose", "approach", "frame", "t") if k in cols}
    if kind == "trajectory":
        _check_trajectory(meta, cols["frame"], src, side, cols.lines)
    else:
        table = np.column_stack([motors, points])
        _check_duplicates(table, src, cols.lines)
    digest = hashlib.sha256(p.read_bytes()).hexdigest()
    return Dataset(kind, motors, points, sigma, meta, src, extra, digest, cols.lines)


def _positive_number(meta: dict[str, Any], key: str, side: str) -> float:
    """``meta[key]`` as a float, which must be a finite positive number (not a string)."""
    v = meta[key]
    if not is_real_number(v) or not v > 0:
        raise InputError("must be a positive number", source=side, column=key, value=v)
    return float(v)


def _check_motors(M: np.ndarray, src: str, limits: np.ndarray | None,
                  lines: np.ndarray) -> None:
    big = np.flatnonzero(np.abs(M[:, 0]) > _M1_MAX_RAD)
    if big.size:
        i = int(big[0])
        raise InputError(f"m1 must be in rad; |m1| > π looks like degrees (= "
                         f"{math.radians(M[i, 0]):.4f} rad? say so with --angle-unit deg)",
                         source=src, line=int(lines[i]), column="m1", value=float(M[i, 0]))
    for j in (1, 2):
        big = np.flatnonzero(np.abs(M[:, j]) > _SLIDER_MAX_MM)
        if big.size:
            i = int(big[0])
            raise InputError(f"implausible slider reading (|m| > {_SLIDER_MAX_MM:g} mm): must "
                             "be in mm", source=src, line=int(lines[i]), column=f"m{j + 1}",
                             value=float(M[i, j]))
    if limits is not None:
        lim = np.asarray(limits, dtype=float)
        tol = 1e-6
        out = (M < lim[:, 0] - tol) | (M > lim[:, 1] + tol)
        if out.any():
            i, j = (int(v) for v in np.argwhere(out)[0])
            m1 = np.radians(M[:, 0])
            hint = ("; m1 looks like degrees (--angle-unit deg)" if j == 0 and np.all(
                (m1 >= lim[0, 0] - tol) & (m1 <= lim[0, 1] + tol)) else "")
            raise InputError(f"motor reading outside the limits [{lim[j, 0]:.6g}, "
                             f"{lim[j, 1]:.6g}]{hint}", source=src, line=int(lines[i]),
                             column=f"m{j + 1}", value=float(M[i, j]))


def _check_points(P: np.ndarray, names: tuple[str, ...], bound: float, unit: str,
                  src: str, lines: np.ndarray) -> None:
    big = np.argwhere(np.abs(P) > bound)
    if big.size:
        i, j = (int(v) for v in big[0])
        raise InputError(f"implausible value (|value| > {bound:g} {unit})", source=src,
                         line=int(lines[i]), column=names[j], value=float(P[i, j]))


def _check_duplicates(table: np.ndarray, src: str, lines: np.ndarray) -> None:
    seen: dict[bytes, int] = {}
    for i, row in enumerate(table):
        key = row.tobytes()
        if key in seen:
            raise InputError(f"row duplicates line {int(lines[seen[key]])} exactly (motors and "
                             "measurement): a copied row, not a repeated pose",
                             source=src, line=int(lines[i]))
        seen[key] = i


def _check_trajectory(meta: dict[str, Any], frames: np.ndarray, src: str, side: str,
                      lines: np.ndarray) -> None:
    if np.any(frames != np.round(frames)) or np.any(frames < 0):
        i = int(np.flatnonzero((frames != np.round(frames)) | (frames < 0))[0])
        raise InputError("frame must be a non-negative whole number", source=src,
                         line=int(lines[i]), column="frame", value=float(frames[i]))
    d = np.diff(frames)
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0]) + 1
        raise InputError("frames must increase (a duplicate or out-of-order frame)",
                         source=src, line=int(lines[i]), column="frame", value=float(frames[i]))
    path = meta["path"]
    if not isinstance(path, dict) or "waypoints" not in path or "speed_mm_s" not in path:
        raise InputError("path needs 'waypoints' and 'speed_mm_s'", source=side,
                         column="path")
    try:
        wp = np.asarray(path["waypoints"], dtype=float)
    except (TypeError, ValueError):
        raise InputError("waypoints must be numbers", source=side,
                         column="path.waypoints") from None
    if wp.ndim != 2 or wp.shape[1] != 3 or wp.shape[0] < 2 or not np.all(np.isfinite(wp)):
        raise InputError("waypoints must be a list of at least two [x, y, z] (mm)",
                         source=side, column="path.waypoints")
    n = frames.size
    rest = meta.get("rest_frames", [0, 0])
    if not (isinstance(rest, list | tuple) and len(rest) == 2
            and all(isinstance(r, int) and not isinstance(r, bool) and r >= 0 for r in rest)):
        raise InputError("rest_frames must be [frames at rest before the motion, after it] "
                         "(two whole numbers ≥ 0)", source=side, column="rest_frames",
                         value=rest)
    if rest[0] + rest[1] > n - 2:
        raise InputError(f"rest_frames {list(rest)} leave fewer than two frames of motion "
                         f"in {n} frames", source=side, column="rest_frames", value=rest)
    moving = meta.get("moving_frames")
    if moving is not None and not (isinstance(moving, int) and not isinstance(moving, bool)
                                   and 2 <= moving <= n - rest[0] - rest[1]):
        raise InputError(f"moving_frames must be a whole number from 2 to the {n - sum(rest)} "
                         "frames of motion", source=side, column="moving_frames",
                         value=moving)


#: length units a tracker may export in, as the options name them (``--length-unit``,
#: ``--slider-unit``), in mm per unit
LENGTH_UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
#: the same units as a message spells them
LENGTH_UNIT_WORDS = {"mm": "millimetres", "cm": "centimetres", "m": "metres", "in": "inches"}
#: ``--angle-unit``: rad per unit
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}


def distance_ratio(points: np.ndarray, tips_mm: np.ndarray) -> float | None:
    """Median distance between ``points`` over that between ``tips_mm`` (same rows; NaN
    rows skipped), over up to 300 rows: a rigid registration leaves it at 1. None when
    fewer than four rows are usable."""
    ok = np.all(np.isfinite(tips_mm), axis=1)
    if np.count_nonzero(ok) < 4:
        return None
    rng = np.random.default_rng(0)
    idx = np.flatnonzero(ok)
    idx = idx if idx.size <= 300 else rng.choice(idx, 300, replace=False)
    i, j = np.triu_indices(idx.size, 1)
    d_meas = np.linalg.norm(points[idx[i]] - points[idx[j]], axis=1)
    d_model = np.linalg.norm(tips_mm[idx[i]] - tips_mm[idx[j]], axis=1)
    if not np.median(d_model) > 0:
        return None
    return float(np.median(d_meas) / np.median(d_model))


def check_length_unit(ds: Dataset, tips_mm: np.ndarray) -> None:
    """Refuse 3-D points in another unit than mm, whatever the tracker's frame origin.

    A registration is rigid: it moves and turns the points but keeps their distances. So
    the median distance between measured points, against the median distance between the
    same poses' fingertips by the nominal model (``tips_mm``, (n, 3), NaN where a loop did
    not close), is the unit's factor: about 1 for mm, 0.001 for metres, 0.1 for cm.

    Raises
    ------
    InputError
        When the ratio is far from 1, naming the likely unit.
    """
    if ds.kind != "3d" or len(ds) < 4:
        return
    ratio = distance_ratio(ds.points, tips_mm)
    if ratio is None or 0.5 <= ratio <= 2.0:
        return
    unit = min(LENGTH_UNITS, key=lambda u: abs(math.log(ratio * LENGTH_UNITS[u])))
    likely = (f"x, y, z look like {LENGTH_UNIT_WORDS[unit]} (×{LENGTH_UNITS[unit]:g} gives mm; say "
              f"so with --length-unit {unit})"
              if abs(math.log(ratio * LENGTH_UNITS[unit])) < math.log(1.5) and unit != "mm"
              else "the points do not match the finger's size: wrong units, or the motors "
                   "of another finger?")
    raise InputError(f"the measured points lie {ratio:.3g}× as far apart as the nominal "
                     f"finger puts the same poses: {likely}", source=ds.source, column="x")


def write_dataset(path: str | os.PathLike[str], kind: str, *, points: np.ndarray,
                  motors: np.ndarray | None = None, meta: dict[str, Any] | None = None,
                  extra: dict[str, np.ndarray] | None = None,
                  sigma: np.ndarray | None = None,
                  sidecar: str | os.PathLike[str] | None = None) -> None:
    """Write a dataset CSV (and its sidecar when ``meta`` is given), both atomically.

    ``sidecar`` is where the sidecar goes (default: :func:`sidecar_path` of ``path``; a
    command staging its outputs under temporary names passes the staged name).

    Columns are written in the order of the form's definition; ``extra`` columns (pose,
    approach, frame, t) are written when given. Floats use ``repr`` (round-trip exact).
    """
    if kind not in KINDS:
        raise InputError(f"unknown dataset kind {kind!r}")
    cols: list[tuple[str, np.ndarray]] = []
    extra = dict(extra or {})
    if kind == "trajectory":
        cols.append(("frame", np.asarray(extra.pop("frame"), dtype=int)))
    if motors is not None:
        cols += [(f"m{k + 1}", motors[:, k]) for k in range(3)]
    names = ("x", "y", "z") if kind == "3d" else ("u", "v")
    cols += [(c, points[:, k]) for k, c in enumerate(names)]
    if sigma is not None:
        cols.append(("sigma", np.asarray(sigma)))
    for k, v in extra.items():
        cols.append((k, np.asarray(v)))
    n = points.shape[0]
    with atomic_open(path, "w") as fh:
        fh.write(",".join(c for c, _ in cols) + "\n")
        for i in range(n):
            fh.write(",".join(_cell(v[i]) for _, v in cols) + "\n")
    if meta is not None:
        full = {"schema": DATASET_SCHEMA, "kind": kind, **meta}
        atomic_write_text(sidecar if sidecar is not None else sidecar_path(path),
                          json.dumps(full, indent=2) + "\n")


def _cell(v: Any) -> str:
    if isinstance(v, (np.integer, int)):
        return str(int(v))
    return repr(float(v))
