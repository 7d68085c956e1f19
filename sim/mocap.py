"""What a motion-capture system filming the simulated finger would write.

The fingertip marker seen by a tracker with a clock of its own: sampled at the device's
rate from the finger's history, in the device's frame (the truth's registration), with
noise and occlusions, on the device's clock ``t_dev = offset + (1 + drift) t``, and written
in the file forms real devices produce, so the import path is tested on them:

- a generic timestamped CSV (``t,x,y,z``);
- an OptiTrack Motive CSV export (its metadata line, the Type/Name/ID/Position header rows,
  ``Frame,Time (Seconds),X,Y,Z``, blank cells for an occluded marker; Y up, in the export's
  length unit);
- a C3D file written by the ``c3d`` library (frames from a start frame, a residual of −1
  for an occluded marker).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from spfinger.kinematics.fileio import atomic_open
from spfinger.sim.finger import SimulatedFinger

__all__ = ["MocapRecording", "record_mocap", "write_c3d", "write_generic_csv",
           "write_motive_csv"]

#: Motive's spelling of each length unit and its size in mm
MOTIVE_UNITS = {"Millimeters": 1.0, "Centimeters": 10.0, "Meters": 1000.0}


@dataclass(frozen=True)
class MocapRecording:
    """Samples of one marker on the device's clock.

    Attributes
    ----------
    t : (n,) s, device clock. points : (n, 3) mm, device frame, NaN rows where occluded.
    rate : Hz. first_frame : the device's frame number of the first sample.
    """

    t: np.ndarray
    points: np.ndarray
    rate: float
    first_frame: int = 0


#: wavelength of the view-dependent marker error over the tip's position, mm: poses a few
#: millimetres apart see the marker from another side
POSE_ERROR_WAVELENGTH_MM = 5.0


def record_mocap(finger: SimulatedFinger, *, rate: float = 120.0, sigma_mm: float = 0.1,
                 offset_s: float = 0.0, drift_ppm: float = 0.0, occlusion: float = 0.0,
                 seed: int = 0, first_frame: int = 0, pose_error_mm: float = 0.0
                 ) -> MocapRecording:
    """Film the fingertip over the finger's whole recorded history.

    Parameters
    ----------
    rate : device frame rate, Hz (of its own clock).
    sigma_mm : per-coordinate noise σ of each frame.
    pose_error_mm : per-coordinate RMS of an error that depends on the pose, not the frame
        (the marker's centroid as the cameras see it from the pose's side, the tracker's
        re-projection): a smooth random field over the tip's position
        (:data:`POSE_ERROR_WAVELENGTH_MM`), the same at every frame of a rest — what a
        window's spread cannot show.
    offset_s, drift_ppm : the device clock against the finger's: ``t_dev = offset + (1 +
        drift) t``.
    occlusion : probability that a frame misses the marker.
    """
    from spfinger.sim.measure import PointDevice

    rng = np.random.default_rng(seed)
    times, _ = finger.history()
    scale = 1.0 + drift_ppm * 1e-6
    t_dev0, t_dev1 = offset_s + scale * times[0], offset_s + scale * times[-1]
    t_dev = np.arange(np.ceil(t_dev0 * rate), np.floor(t_dev1 * rate) + 1) / rate
    tips = finger.tips_at((t_dev - offset_s) / scale)
    pts = PointDevice.of(finger.truth, sigma_mm).measure(tips, rng)
    if pose_error_mm > 0:
        pts = pts + _view_error(tips, pose_error_mm, np.random.default_rng([seed, 7]))
    pts[rng.random(len(pts)) < occlusion] = np.nan
    return MocapRecording(t_dev, pts, rate, first_frame)


def _view_error(tips: np.ndarray, rms_mm: float, rng: np.random.Generator,
                waves: int = 16) -> np.ndarray:
    """(n, 3) a smooth random error field at the tips (base frame, mm): a sum of plane
    waves of :data:`POSE_ERROR_WAVELENGTH_MM` in random directions and phases, each
    coordinate's RMS ``rms_mm``."""
    k = rng.normal(size=(waves, 3))
    k *= 2 * np.pi / POSE_ERROR_WAVELENGTH_MM / np.linalg.norm(k, axis=1)[:, None]
    phase = rng.uniform(0, 2 * np.pi, (waves, 3))
    amp = rms_mm * np.sqrt(2.0 / waves)
    return amp * np.cos((tips @ k.T)[:, :, None] + phase[None]).sum(axis=1)


def _rows(path: str | os.PathLike[str], lines: list[str]) -> None:
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def _cell(v: float, scale: float = 1.0) -> str:
    return "" if not np.isfinite(v) else f"{v / scale:.6f}"


def write_generic_csv(path: str | os.PathLike[str], rec: MocapRecording) -> None:
    """``t,x,y,z`` (s, mm), an empty cell where the marker was occluded."""
    lines = ["t,x,y,z"] + [f"{t:.6f}," + ",".join(_cell(v) for v in p)
                           for t, p in zip(rec.t, rec.points, strict=True)]
    _rows(path, lines)


def write_motive_csv(path: str | os.PathLike[str], rec: MocapRecording, *,
                     marker: str = "tip", units: str = "Millimeters",
                     rigid_body: bool = False) -> None:
    """A Motive CSV export of one marker (or a rigid body's position, with its rotation
    columns before it). Motive's time column counts from the first exported frame."""
    scale = MOTIVE_UNITS[units]
    kind = "Rigid Body" if rigid_body else "Marker"
    cols = (["Rotation"] * 4 if rigid_body else []) + ["Position"] * 3
    axes = (["X", "Y", "Z", "W"] if rigid_body else []) + ["X", "Y", "Z"]
    n = len(rec.t)
    meta = ("Format Version,1.23,Take Name,spfinger collect,Take Notes,,Capture Frame Rate,"
            f"{rec.rate:.6f},Export Frame Rate,{rec.rate:.6f},Capture Start Time,"
            f"2026-12-15 10.00.00.000 AM,Capture Start Frame,{rec.first_frame},Total Frames "
            f"in Take,{n},Total Exported Frames,{n},Rotation Type,Quaternion,Length Units,"
            f"{units},Coordinate Space,Global")
    header = [meta, "",
              ",Type," + ",".join([kind] * len(cols)),
              ",Name," + ",".join([marker] * len(cols)),
              ",ID," + ",".join(["1"] * len(cols)),
              ",," + ",".join(cols),
              "Frame,Time (Seconds)," + ",".join(axes)]
    body = []
    for k, (t, p) in enumerate(zip(rec.t, rec.points, strict=True)):
        rot = ["0.000000", "0.000000", "0.000000", "1.000000"] if rigid_body else []
        if rigid_body and not np.all(np.isfinite(p)):
            rot = ["", "", "", ""]
        body.append(f"{rec.first_frame + k},{t - rec.t[0]:.6f},"
                    + ",".join(rot + [_cell(v, scale) for v in p]))
    _rows(path, header + body)


def write_c3d(path: str | os.PathLike[str], rec: MocapRecording, *, label: str = "tip"
              ) -> None:
    """A C3D file of one marker, written by the ``c3d`` library (mm, the device's rate,
    its first frame; residual −1 where occluded)."""
    import warnings

    import c3d

    writer = c3d.Writer(point_rate=float(rec.rate), point_units="mm  ")
    frames = []
    for p in rec.points:
        row = np.zeros((1, 5), dtype=np.float32)
        if np.all(np.isfinite(p)):
            row[0, :3] = p
        else:
            row[0, 3] = -1.0
        frames.append((row, np.zeros((0, 0), dtype=np.float32)))
    writer.add_frames(frames)
    writer.set_point_labels([label])
    writer.set_start_frame(max(int(rec.first_frame), 1))   # C3D counts frames from 1
    with atomic_open(path, "wb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")      # "no analog data": a marker-only file
        writer.write(fh)
