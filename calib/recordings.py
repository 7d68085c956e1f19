"""Stage "collect", the device side: read a measuring device's recording and pair it with
the motor log of a ``spfinger collect`` run into a calibration dataset.

Formats (:func:`read_recording`):

- ``generic``: a CSV with a time column (``t`` or ``time``, s) and ``x,y,z``; an empty
  cell is a missing sample; an optional ``pose`` column pairs by pose id instead of time;
- ``motive``: an OptiTrack Motive CSV export (its metadata line with ``Length Units``, the
  Type/Name/ID and Position rows, ``Frame,Time (Seconds),X,Y,Z``; blank cells where the
  marker was occluded), one marker or rigid body chosen by name;
- ``c3d``: a C3D file (read with the ``c3d`` library): one point label, its rate and first
  frame, residual < 0 = missing;
- ``dlc``: a DeepLabCut CSV (header rows scorer, [individuals,] bodyparts, coords x, y,
  likelihood; one row per video frame): a camera's track in pixels, samples below a
  likelihood missing; the video's frame rate given. It pairs into a planar dataset;
- ``track``: a camera track of ``spfinger track`` run without a path (``frame,t,u,v``,
  empty where the prism was lost; the camera as measured in its sidecar): a planar
  dataset too.

The device's own frame and axis convention (Motive's Y up) need no handling: the
calibration fits the device's registration. Lengths are converted to mm.

Time alignment, two ways:

- :func:`align_by_motion`, when the log's motor trace (every cycle's readings) is there:
  the tip's speed predicted from the trace (the model's FK) cross-correlated with the
  device's, segment by segment, a line through the segments' lags: sub-frame (on the
  simulated finger, offsets within 1 ms and drift within 6 ppm at 120 Hz);
- :func:`align`, from the rests alone: the finger rests at every pose and the log says when
  (on the control loop's clock); a coarse offset from cross-correlating the device's motion
  with the log's moves, then, pose by pose, the moment the tip leaves its rest (fitted as a
  quadratic hinge at the departure) and a line through those moments (on the simulated
  finger: 1 ms on the bare simulator, ~10 ms over CAN, where the drives' first-order lags
  bend the departures).
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import struct
from dataclasses import dataclass

import numpy as np

from spfinger.calib.datasets import LENGTH_UNITS
from spfinger.kinematics.errors import InputError
from spfinger.kinematics.fileio import number_from_cell, read_table, read_text

__all__ = ["FORMATS", "Alignment", "MotorTrace", "Recording", "align", "align_by_motion",
           "pair", "read_motor_log", "read_motor_trace", "read_recording"]

FORMATS = ("generic", "motive", "c3d", "dlc", "track")
_MOTIVE_UNITS = {"millimeters": 1.0, "centimeters": 10.0, "meters": 1000.0}
LOG_COLUMNS = ("pose", "approach", "m1", "m2", "m3", "t_start", "t_end", "t_leave")


@dataclass(frozen=True)
class Recording:
    """A device's samples of the fingertip.

    Attributes
    ----------
    t : (n,) s on the device's clock. points : (n, 3) mm in the device's frame (or (n, 2)
    px for a camera's track: DeepLabCut), NaN rows
    where the point was not seen. source : the file. rate : Hz if the file states it.
    pose : (n,) pose ids when the device recorded them (pairing by pose id), else None.
    """

    t: np.ndarray
    points: np.ndarray
    source: str
    rate: float | None = None
    pose: np.ndarray | None = None


def _float_cell(cell: str, src: str, line: int, column: str) -> float:
    """A cell as the project's CSV reader reads it, but an empty one is a missing sample."""
    if not cell.strip():
        return math.nan
    try:
        return number_from_cell(cell)
    except ValueError as exc:
        raise InputError(str(exc), source=src, line=line, column=column, value=cell) from None


def _rows(path: str) -> list[list[str]]:
    return list(csv.reader(read_text(path).splitlines()))


def _read_generic(path: str, length_unit: str) -> Recording:
    rows = _rows(path)
    first = next((i for i, r in enumerate(rows) if any(c.strip() for c in r)), None)
    if first is None:
        raise InputError("file is empty (no header row)", source=path)
    names = [c.strip().lower() for c in rows[first]]
    tcol = next((c for c in ("t", "time") if c in names), None)
    for col in (tcol or "t", "x", "y", "z"):
        if col not in names:
            raise InputError(f"missing column (header has {rows[first]})", source=path,
                             line=first + 1, column=col)
    idx = [names.index(c) for c in (tcol, "x", "y", "z")]  # type: ignore[arg-type]
    pidx = names.index("pose") if "pose" in names else None
    t, pts, pose = [], [], []
    for k, row in enumerate(rows[first + 1:], start=first + 2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(names):
            raise InputError(f"row has {len(row)} values, the header {len(names)}",
                             source=path, line=k)
        tv = _float_cell(row[idx[0]], path, k, tcol)  # type: ignore[arg-type]
        if math.isnan(tv):
            raise InputError("empty cell", source=path, line=k, column=tcol)
        t.append(tv)
        pts.append([_float_cell(row[j], path, k, c) for j, c in zip(idx[1:], "xyz",
                                                                   strict=True)])
        if pidx is not None:
            pose.append(_float_cell(row[pidx], path, k, "pose"))
    if not t:
        raise InputError("file has a header but no data rows", source=path)
    return Recording(np.array(t), np.array(pts) * LENGTH_UNITS[length_unit], path,
                     pose=np.array(pose) if pidx is not None else None)


def _read_motive(path: str, marker: str | None) -> Recording:
    rows = _rows(path)
    if not rows or len(rows[0]) < 2 or rows[0][0].strip() != "Format Version":
        raise InputError("not a Motive CSV export (its first line starts with "
                         "'Format Version')", source=path, line=1)
    meta = dict(zip(rows[0][0::2], rows[0][1::2], strict=False))
    unit = meta.get("Length Units", "Millimeters").strip().lower()
    if unit not in _MOTIVE_UNITS:
        raise InputError("unknown Length Units (Millimeters, Centimeters or Meters)",
                         source=path, line=1, column="Length Units", value=unit)
    head = next((i for i, r in enumerate(rows) if len(r) > 1 and r[0].strip() == "Frame"
                 and r[1].strip().startswith("Time")), None)
    label = {r[1].strip(): (i, r) for i, r in enumerate(rows[:head] if head else [])
             if len(r) > 1 and not r[0].strip()}
    if head is None or not {"Type", "Name"} <= label.keys():
        raise InputError("Motive header rows not found (Type, Name, ... then "
                         "'Frame,Time (Seconds),X,Y,Z')", source=path)
    types, names = label["Type"][1], label["Name"][1]
    kinds = rows[head - 1]                 # Position / Rotation / Mean Marker Error ...
    axes = [c.strip() for c in rows[head]]
    found = sorted({names[j].strip() for j in range(2, len(names))
                    if types[j].strip() in ("Marker", "Rigid Body")
                    and j < len(kinds) and kinds[j].strip() == "Position"})
    if not found:
        raise InputError("no marker or rigid body position in the export", source=path,
                         line=head)
    if marker is None and len(found) > 1:
        raise InputError(f"several markers/rigid bodies ({', '.join(found)}): name one with "
                         "--marker", source=path, line=head)
    name = marker or found[0]
    if name not in found:
        raise InputError(f"no marker or rigid body {name!r} (there are {', '.join(found)})",
                         source=path, line=label["Name"][0] + 1, column="--marker")
    cols = {}
    for j in range(2, len(names)):
        if names[j].strip() == name and kinds[j].strip() == "Position" and axes[j] in "XYZ":
            cols.setdefault(axes[j], j)
    if sorted(cols) != ["X", "Y", "Z"]:
        raise InputError(f"{name!r} has no X, Y and Z position columns", source=path,
                         line=head + 1)
    t, pts = [], []
    for k, row in enumerate(rows[head + 1:], start=head + 2):
        if not any(c.strip() for c in row):
            continue
        if len(row) < len(axes):
            row = row + [""] * (len(axes) - len(row))    # Motive trims trailing blanks
        t.append(_float_cell(row[1], path, k, "Time (Seconds)"))
        pts.append([_float_cell(row[cols[a]], path, k, f"{name} {a}") for a in "XYZ"])
    if not t:
        raise InputError("the export has no frames", source=path)
    rate = None
    try:
        rate = float(meta.get("Export Frame Rate", ""))
    except ValueError:
        pass
    return Recording(np.array(t), np.array(pts) * _MOTIVE_UNITS[unit], path, rate)


def _sniff_text(path: str) -> str | None:
    """What a file that is not binary C3D looks like, for the error: ``motive`` (Motive's
    CSV export starts ``Format Version``), ``csv`` (any other text), or None (binary: a
    C3D header is not UTF-8)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
    except OSError:
        return None
    if len(head) > 1 and head[1] == 0x50:       # a C3D header's key byte
        return None
    try:
        text = head.decode("utf-8-sig")
    except UnicodeDecodeError:
        return None
    if text.startswith("Format Version"):
        return "motive"
    return "csv" if "\n" in text and text.replace("\n", "").replace("\t", "").isprintable() \
        else None


def _read_c3d(path: str, marker: str | None) -> Recording:
    import warnings

    import c3d

    looks = _sniff_text(path)
    if looks is not None:
        hint = "--from motive" if looks == "motive" else "--from generic or --from motive"
        raise InputError(f"not a C3D file: it is text, a{' Motive' if looks == 'motive' else ''}"
                         f" CSV export ({hint}?)", source=path, column="--from", value="c3d")
    try:
        with open(path, "rb") as fh, warnings.catch_warnings():
            warnings.simplefilter("ignore")          # "no analog data": not needed here
            reader = c3d.Reader(fh)
            labels = [s.strip() for s in reader.point_labels]
            if marker is None and len(labels) > 1:
                raise InputError(f"several points ({', '.join(labels)}): name one with "
                                 "--marker", source=path)
            name = marker or labels[0]
            if name not in labels:
                raise InputError(f"no point {name!r} (there are {', '.join(labels)})",
                                 source=path, column="--marker")
            j = labels.index(name)
            units = reader.get("POINT:UNITS")
            unit = units.string_value.strip().lower() if units is not None else "mm"
            rate, first = float(reader.point_rate), int(reader.first_frame)
            frames, pts = [], []
            for frame, points, _ in reader.read_frames():
                frames.append(frame)
                p = points[j]
                pts.append(p[:3] if p[3] >= 0 else [math.nan] * 3)
    except InputError:
        raise
    except (OSError, ValueError, KeyError, IndexError, struct.error, AssertionError) as exc:
        # (the c3d library checks a file's magic number by assert)
        raise InputError(f"not a readable C3D file ({exc})", source=path) from None
    if unit not in LENGTH_UNITS:
        raise InputError("unknown POINT:UNITS (mm, cm, m)", source=path, column="POINT:UNITS",
                         value=unit)
    if not frames:
        raise InputError("the C3D file has no frames", source=path)
    t = (np.array(frames, dtype=float) - first) / rate
    return Recording(t, np.array(pts, dtype=float) * LENGTH_UNITS[unit], path, rate)


def _read_camera_track(path: str) -> Recording:
    """A camera track of ``spfinger track`` (no path): ``frame,t,u,v``, empty = lost."""
    rows = _rows(path)
    if not rows or [c.strip() for c in rows[0][:4]] != ["frame", "t", "u", "v"]:
        raise InputError("not a camera track of 'spfinger track' (its header is "
                         "frame,t,u,v)", source=path, line=1)
    t, pts = [], []
    for k, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) < 4:
            raise InputError(f"row has {len(row)} values, the header 4", source=path, line=k)
        t.append(_float_cell(row[1], path, k, "t"))
        pts.append([_float_cell(row[2], path, k, "u"), _float_cell(row[3], path, k, "v")])
    if not t:
        raise InputError("the track has no frames", source=path)
    return Recording(np.array(t), np.array(pts), path)


def _read_dlc(path: str, marker: str | None, fps: float | None,
              min_likelihood: float) -> Recording:
    """A DeepLabCut CSV: header rows ``scorer``, (``individuals``), ``bodyparts``,
    ``coords`` (x, y, likelihood per body part), then one row per frame (its index first).
    Samples below ``min_likelihood`` count as missing."""
    rows = _rows(path)
    labels = {r[0].strip(): i for i, r in enumerate(rows[:6]) if r}
    if "scorer" not in labels or "bodyparts" not in labels or "coords" not in labels:
        raise InputError("not a DeepLabCut CSV (its header rows are scorer, bodyparts, "
                         "coords)", source=path, line=1)
    if fps is None:
        raise InputError("a DeepLabCut track has no clock: give the video's --fps",
                         column="--fps")
    parts, coords = rows[labels["bodyparts"]], rows[labels["coords"]]
    found = sorted({p.strip() for p in parts[1:]})
    if marker is None and len(found) > 1:
        raise InputError(f"several body parts ({', '.join(found)}): name one with --marker",
                         source=path, line=labels["bodyparts"] + 1)
    name = marker or found[0]
    cols = {coords[j].strip(): j for j in range(1, len(parts)) if parts[j].strip() == name}
    if name not in found or not {"x", "y", "likelihood"} <= cols.keys():
        raise InputError(f"no body part {name!r} with x, y and likelihood (there are "
                         f"{', '.join(found)})", source=path, column="--marker")
    start = labels["coords"] + 1
    frames, pts = [], []
    for k, row in enumerate(rows[start:], start=start + 1):
        if not any(c.strip() for c in row):
            continue
        frames.append(_float_cell(row[0], path, k, "frame"))
        x, y, p = (_float_cell(row[cols[c]], path, k, f"{name} {c}")
                   for c in ("x", "y", "likelihood"))
        pts.append([x, y] if p >= min_likelihood else [math.nan, math.nan])
    if not frames:
        raise InputError("the track has no frames", source=path)
    return Recording(np.array(frames) / fps, np.array(pts), path, fps)


def read_recording(path: str | os.PathLike[str], fmt: str, *, marker: str | None = None,
                   length_unit: str = "mm", fps: float | None = None,
                   min_likelihood: float = 0.9) -> Recording:
    """Read a device recording (see the module docstring for the formats).

    Parameters
    ----------
    fmt : one of :data:`FORMATS`.
    marker : the marker / rigid body / point label (Motive, C3D) when there are several.
    length_unit : the generic CSV's unit (mm, cm, m, in); Motive and C3D state theirs.
    fps : a DeepLabCut track's frame rate (it stores frame numbers only).
    min_likelihood : DeepLabCut samples below it are missing.

    Raises
    ------
    InputError
        One line naming the file (line, column, value where there is one).
    """
    src = os.fspath(path)
    if fmt not in FORMATS:
        raise InputError(f"unknown format {fmt!r} ({', '.join(FORMATS)})", column="--from",
                         value=fmt)
    if not os.path.isfile(src):
        raise InputError("no such file", source=src)
    if fmt == "generic":
        if length_unit not in LENGTH_UNITS:
            raise InputError(f"unknown length unit ({', '.join(LENGTH_UNITS)})",
                             column="--length-unit", value=length_unit)
        rec = _read_generic(src, length_unit)
    elif fmt == "motive":
        rec = _read_motive(src, marker)
    elif fmt == "dlc":
        rec = _read_dlc(src, marker, fps, min_likelihood)
    elif fmt == "track":
        rec = _read_camera_track(src)
    else:
        rec = _read_c3d(src, marker)
    if np.any(np.diff(rec.t) <= 0):
        k = int(np.argmax(np.diff(rec.t) <= 0)) + 1
        raise InputError(f"time does not increase at sample {k} ({rec.t[k]} s after "
                         f"{rec.t[k - 1]} s)", source=src)
    return rec


@dataclass(frozen=True)
class MotorLog:
    """The rest windows of a ``spfinger collect`` run (one row per recorded pose).

    Attributes: pose, approach (n,); motors (n, 3); t_start, t_end (n,) s on the control
    loop's clock, the window the readings were averaged over; t_leave (n,) s, when the
    move away from the pose was commanded (after a dwell past t_end); lines (n,) the log's
    line of each row; source; take (n,) the collect run each row came from (None in a log
    of an earlier release: one take).
    """

    pose: np.ndarray
    approach: np.ndarray
    motors: np.ndarray
    t_start: np.ndarray
    t_end: np.ndarray
    t_leave: np.ndarray
    lines: np.ndarray
    source: str
    take: np.ndarray | None = None

    def takes(self) -> list[int]:
        """The takes in the log (one per collect run: the first and each resume)."""
        return [0] if self.take is None else sorted({int(t) for t in self.take})

    def of_take(self, take: int) -> MotorLog:
        """The rows of one take.

        Raises
        ------
        InputError
            When the log has no such take.
        """
        if take not in self.takes():
            raise InputError(f"the log holds takes {', '.join(map(str, self.takes()))}",
                             source=self.source, column="--take", value=take)
        if self.take is None:
            return self
        keep = self.take == take
        return MotorLog(self.pose[keep], self.approach[keep], self.motors[keep],
                        self.t_start[keep], self.t_end[keep], self.t_leave[keep],
                        self.lines[keep], self.source, self.take[keep])


def read_motor_log(path: str | os.PathLike[str]) -> MotorLog:
    """Read a ``spfinger collect`` log (columns :data:`LOG_COLUMNS`, others ignored)."""
    cols = read_table(path, LOG_COLUMNS, ("take",))
    src = os.fspath(path)
    for early, late in (("t_start", "t_end"), ("t_end", "t_leave")):
        bad = np.flatnonzero(cols[late] < cols[early])
        if bad.size:
            raise InputError(f"{late} must not come before {early}", source=src,
                             line=cols.line_of(int(bad[0])), column=late,
                             value=float(cols[late][bad[0]]))
    return MotorLog(cols["pose"].astype(int), cols["approach"].astype(int),
                    np.column_stack([cols["m1"], cols["m2"], cols["m3"]]),
                    cols["t_start"], cols["t_end"], cols["t_leave"], cols.lines, src,
                    cols["take"].astype(int) if "take" in cols else None)


@dataclass(frozen=True)
class Alignment:
    """``t_device = offset + scale · t_log``.

    Attributes
    ----------
    offset : s. scale : 1 + drift. offset_sigma : s (standard error at the log's mid-run).
    drift_ppm : (scale − 1)·1e6. residual_s : RMS of the per-pose edge times about the
    line. poses : how many rest edges the line went through. t_mid : s, the log time at
    the middle of those edges, where ``offset_sigma`` applies.
    """

    offset: float
    scale: float
    offset_sigma: float
    residual_s: float
    poses: int
    t_mid: float = 0.0

    @property
    def drift_ppm(self) -> float:
        return (self.scale - 1.0) * 1e6

    def to_device(self, t: np.ndarray | float) -> np.ndarray:
        return self.offset + self.scale * np.asarray(t, dtype=float)


def _filled(rec: Recording) -> np.ndarray:
    """The points with missing samples filled from the last seen (for motion signals)."""
    p = rec.points.copy()
    ok = np.all(np.isfinite(p), axis=1)
    if not ok.any():
        raise InputError("the recording never sees the point", source=rec.source)
    idx = np.where(ok, np.arange(len(p)), 0)
    np.maximum.accumulate(idx, out=idx)
    p = p[idx]
    p[: int(np.argmax(ok))] = p[int(np.argmax(ok))]
    return p


def _coarse_offset(rec: Recording, log: MotorLog, step: float = 0.01) -> float:
    """The offset that puts every rest window of the log where the device saw the tip
    still: the offsets that keep the log's whole span inside the recording (a device
    records the run) are scanned every ``step`` s, each scored by the tip's spread within
    the log's windows summed over them (a window that falls on a move spreads by
    millimetres, one on a rest by the noise); the least spread wins. A recording shorter
    than the log is scanned over every offset that overlaps it by half."""
    p = _filled(rec)
    t = rec.t
    c1 = np.vstack([np.zeros((1, p.shape[1])), np.cumsum(p, axis=0)])
    c2 = np.vstack([np.zeros((1, p.shape[1])), np.cumsum(p * p, axis=0)])
    lo = t[0] - log.t_start[0]
    hi = t[-1] - log.t_end[-1]
    if hi < lo:          # (not the whole run recorded: offsets that keep half of it)
        half = 0.5 * (log.t_end[-1] - log.t_start[0])
        lo, hi = t[0] - log.t_start[0] - half, t[-1] - log.t_end[-1] + half
    offsets = np.arange(lo, hi + step / 2, step)
    a = np.searchsorted(t, log.t_start[None, :] + offsets[:, None])
    b = np.searchsorted(t, log.t_end[None, :] + offsets[:, None])
    n = (b - a)[..., None]
    s1 = c1[b] - c1[a]
    s2 = c2[b] - c2[a]
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.where(n > 1, s2 / np.maximum(n, 1) - (s1 / np.maximum(n, 1)) ** 2, np.nan)
    spread = np.sqrt(np.clip(var, 0.0, None)).sum(axis=2)       # (offsets, windows)
    # a window outside the recording counts as the worst one seen
    worst = np.nanmax(spread) if np.isfinite(spread).any() else 1.0
    score = np.where(np.isfinite(spread), spread, worst).sum(axis=1)
    return float(offsets[int(np.argmin(score))])


def _leave_times(rec: Recording, log: MotorLog, offset: float, scale: float
                 ) -> np.ndarray:
    """Device time at which the tip leaves the rest of each window (NaN where not found).

    Along the direction it leaves in, the tip's displacement from its rest point is noise
    until the move starts at t0 and grows like (t − t0)² at first (the drives accelerate).
    A crossing of five times the rest noise (for three samples running) brackets t0; the
    hinge ``c·max(t − t0, 0)²`` fitted to the samples up to the crossing then places it
    (a threshold alone would find the move late by the time it takes to cross).
    """
    out = np.full(len(log.t_end), np.nan)
    ok = np.all(np.isfinite(rec.points), axis=1)
    for i, (a, b, leave) in enumerate(zip(log.t_start, log.t_end, log.t_leave, strict=True)):
        ta, tb, tl = (offset + scale * v for v in (a, b, leave))
        inside = ok & (rec.t >= ta + 0.1 * (tb - ta)) & (rec.t <= tb)
        if np.count_nonzero(inside) < 5:
            continue
        rest = rec.points[inside].mean(axis=0)
        near = np.flatnonzero(ok & (rec.t > tb) & (rec.t < tl + 1.0))
        if near.size < 10:
            continue
        far = rec.points[near[-5:]].mean(axis=0) - rest
        if np.linalg.norm(far) < 0.05:          # it hardly moves: no edge to find
            continue
        u = far / np.linalg.norm(far)
        noise = float(np.std((rec.points[inside] - rest) @ u)) + 1e-6
        s = (rec.points[near] - rest) @ u
        above = s > 5 * noise
        k = next((j for j in range(len(s) - 2) if above[j] and above[j + 1] and above[j + 2]),
                 None)
        if k is None:
            continue
        t, y = rec.t[near[: k + 1]], s[: k + 1]
        best = (math.inf, math.nan)
        for t0 in np.linspace(t[-1] - 0.25, t[-1], 51):
            h = np.maximum(t - t0, 0.0) ** 2
            hh = float(h @ h)
            if hh == 0.0:
                continue
            c = max(float(h @ y) / hh, 0.0)
            r = float(np.sum((y - c * h) ** 2))
            if r < best[0]:
                best = (r, float(t0))
        out[i] = best[1]
    return out


def align(rec: Recording, log: MotorLog) -> Alignment:
    """The device clock against the log's (see the module docstring).

    Raises
    ------
    InputError
        When fewer than three rests can be found in the recording.
    """
    offset, scale = _coarse_offset(rec, log), 1.0
    for _ in range(3):
        edges = _leave_times(rec, log, offset, scale)
        good = np.isfinite(edges)
        for _trim in range(3):       # a robust line: drop edges far off it, refit
            if np.count_nonzero(good) < 3:
                raise InputError(f"only {int(np.count_nonzero(good))} rests of the "
                                 f"{len(edges)} in the log found in the recording: is it "
                                 "the same run?", source=rec.source)
            te, td = log.t_leave[good], edges[good]
            A = np.column_stack([np.ones_like(te), te])
            (offset, scale), *_ = np.linalg.lstsq(A, td, rcond=None)
            res = td - (offset + scale * te)
            s = float(np.sqrt(np.mean(res**2)))
            keep = np.abs(edges - (offset + scale * log.t_leave)) <= max(4 * s, 0.02)
            if np.array_equal(keep & good, good):
                break
            good &= keep
    te = log.t_leave[good]
    n = te.size
    resid = float(np.sqrt(np.sum(res**2) / max(n - 2, 1)))
    t_mid = float(te.mean())
    # standard error of the line at the mean time (offset there, drift taken out)
    sigma = resid / math.sqrt(n)
    return Alignment(float(offset), float(scale), sigma, resid, int(n), t_mid)


@dataclass(frozen=True)
class MotorTrace:
    """Every control cycle's readings of a collect run: t (n,) s, loop clock; motors (n, 3)."""

    t: np.ndarray
    motors: np.ndarray
    source: str


def read_motor_trace(path: str | os.PathLike[str]) -> MotorTrace:
    """Read ``LOG.trace.csv`` (``t,m1,m2,m3``), written by ``spfinger collect``."""
    cols = read_table(path, ("t", "m1", "m2", "m3"))
    return MotorTrace(cols["t"], np.column_stack([cols["m1"], cols["m2"], cols["m3"]]),
                      os.fspath(path))


def _speed(t: np.ndarray, p: np.ndarray, window_s: float) -> np.ndarray:
    """|dp/dt| (n,) of a track after a moving average over ``window_s``."""
    dt = float(np.median(np.diff(t)))
    w = max(int(round(window_s / dt)), 1) | 1   # odd: an even window shifts half a sample
    kernel = np.ones(w) / w
    smooth = np.stack([np.convolve(p[:, k], kernel, mode="same") for k in range(p.shape[1])],
                      axis=1)
    v = np.gradient(smooth, t, axis=0)
    s = np.linalg.norm(v, axis=1)
    s[: w] = s[-w:] = 0.0           # the moving average's ends are not the track's
    return s


def align_by_motion(rec: Recording, trace: MotorTrace, log: MotorLog, tips: np.ndarray,
                    segments: int = 4, search_s: float = 0.15) -> Alignment:
    """The device clock from the shape of the motion: the tip's speed the motor trace
    predicts (``tips`` (n, 3) mm: the model's FK of the trace; speed does not depend on the
    device's frame) cross-correlated with the device's, segment by segment of the run,
    around the offset the rests give; a line through the segments' offsets gives offset
    and drift. Sub-frame: the correlation peak is refined by a parabola.

    Raises
    ------
    InputError
        When the trace's clock is not increasing (a resumed run) or the motion is too
        little to correlate.
    """
    if np.any(np.diff(trace.t) <= 0):
        raise InputError("the motor trace's clock is not increasing (a resumed run?)",
                         source=trace.source)
    coarse = align(rec, log)
    filled = _filled(rec)
    s_dev = _speed(rec.t, filled, 0.05)
    s_log = _speed(trace.t, tips, 0.05)
    edges = np.linspace(trace.t[0], trace.t[-1], segments + 1)
    mids, lags = [], []
    step = 0.001
    cand = np.arange(-search_s, search_s + step / 2, step)
    for a, b in itertools.pairwise(edges):
        grid = np.arange(a + search_s, b - search_s, 1.0 / 200)
        if grid.size < 50:
            continue
        ref = np.interp(grid, trace.t, s_log)
        if ref.std() < 1e-6:
            continue
        ref = (ref - ref.mean()) / ref.std()
        score = np.empty(cand.size)
        for k, d in enumerate(cand):
            dev = np.interp(coarse.to_device(grid) + d, rec.t, s_dev)
            sd = dev.std()
            score[k] = -np.inf if sd == 0 else float(np.mean(ref * (dev - dev.mean())) / sd)
        j = int(np.argmax(score))
        if 0 < j < cand.size - 1:
            y0, y1, y2 = score[j - 1], score[j], score[j + 1]
            den = y0 - 2 * y1 + y2
            shift = 0.5 * (y0 - y2) / den if den < 0 else 0.0
        else:
            continue                    # at the edge of the search: no clear peak
        mids.append(0.5 * (a + b))
        lags.append(cand[j] + shift * step)
    if len(mids) < 2:
        raise InputError("too little motion in the recording to correlate with the motor "
                         "trace", source=rec.source)
    tm = np.array(mids)
    td = coarse.to_device(tm) + np.array(lags)
    A = np.column_stack([np.ones_like(tm), tm])
    (offset, scale), *_ = np.linalg.lstsq(A, td, rcond=None)
    res = td - (offset + scale * tm)
    resid = float(np.sqrt(np.sum(res**2) / max(len(tm) - 2, 1))) if len(tm) > 2 else 0.0
    return Alignment(float(offset), float(scale), resid / math.sqrt(len(tm)), resid,
                     len(tm), float(tm.mean()))


@dataclass(frozen=True)
class Paired:
    """The dataset rows :func:`pair` made, and what it left out and why."""

    motors: np.ndarray
    points: np.ndarray
    sigma: np.ndarray
    pose: np.ndarray
    approach: np.ndarray
    samples: np.ndarray
    spread: np.ndarray
    rejected: list[str]
    alignment: Alignment | None


def pair(rec: Recording, log: MotorLog, alignment: Alignment | None = None, *,
         margin: float = 0.1, min_samples: int = 5) -> Paired:
    """One dataset row per log window: the device's mean point over the window (shrunk by
    ``margin`` of its length at both ends), with σ = the spread / √samples.

    Without a pose column in the recording the windows are placed by ``alignment``
    (default: :func:`align`). A window is left out (and named in ``rejected``) when fewer
    than ``min_samples`` samples see the point, or when the point moved during it: a line
    fitted through its samples changes by more than five of its standard errors over the
    window (and 0.01 mm or px).
    """
    if rec.pose is None and alignment is None:
        alignment = align(rec, log)
    ok = np.all(np.isfinite(rec.points), axis=1)
    rows, rejected = [], []
    for i in range(len(log.pose)):
        if rec.pose is not None:
            inside = ok & (rec.pose == log.pose[i])
        else:
            assert alignment is not None
            a, b = alignment.to_device(log.t_start[i]), alignment.to_device(log.t_end[i])
            inside = ok & (rec.t >= a + margin * (b - a)) & (rec.t <= b - margin * (b - a))
        pts = rec.points[inside]
        where = f"{log.source} line {int(log.lines[i])} (pose {int(log.pose[i])})"
        if len(pts) < min_samples:
            rejected.append(f"{where}: {len(pts)} samples see the point")
            continue
        # moved: a straight line through the window's samples (per axis) changes by more
        # than five of its standard errors, the noise taken from the line's residuals
        k = np.arange(len(pts)) - (len(pts) - 1) / 2
        kk = float(k @ k)
        slope = (k @ (pts - pts.mean(axis=0))) / kk
        resid = pts - pts.mean(axis=0) - np.outer(k, slope)
        noise = np.sqrt((resid**2).sum(axis=0) / max(len(pts) - 2, 1))
        step = np.abs(slope) * (len(pts) - 1)
        se = noise * (len(pts) - 1) / math.sqrt(kk)
        if np.any(step > np.maximum(5 * se, 0.01)):
            rejected.append(f"{where}: the point moved {float(np.linalg.norm(step)):.3f} "
                            f"{'px' if pts.shape[1] == 2 else 'mm'} during the window")
            continue
        spread = float(np.sqrt(np.mean(pts.var(axis=0))))
        rows.append((log.motors[i], pts.mean(axis=0), spread / math.sqrt(len(pts)),
                     log.pose[i], log.approach[i], len(pts), spread))
    if not rows:
        raise InputError("no log window could be paired with the recording "
                         f"({rejected[0] if rejected else 'empty log'})", source=rec.source)
    M, X, s, p, ap, n, sp = (np.array(v) for v in zip(*rows, strict=True))
    return Paired(M, X, np.maximum(s, 1e-6), p, ap, n, sp, rejected, alignment)
