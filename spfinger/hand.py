"""A hand described as data: several fingers (and a thumb) on one bus, mounted on a palm.

A hand file (``schema: spfinger.hand/1``, YAML or JSON)::

    schema: spfinger.hand/1
    bus: {bitrate: 1000000, period_s: 0.01, host_id: 127}
    fingers:
      index:
        mechanism: paper_finger          # a shipped description, or a file path
        params: index.json               # its parameter file (relative to the hand file;
                                         # "nominal": the shipped drawing)
        node_ids: [1, 2, 3]              # one per motor, in the mechanism's motor order
        mount: {xyz_mm: [-45, 0, 0], rpy_deg: [0, 0, 0]}  # finger base in the palm frame
        limits: {m1: [-0.35, 0.03]}      # optional: narrower than the parameter file's
      thumb:
        mechanism: thumb
        params: thumb.json
        node_ids: [13, 14, 15, 16]
        mount: {xyz_mm: [-75, -30, -40], rpy_deg: [0, -40, 0]}

:func:`load_hand` checks it (node ids unique on the bus and apart from the host, one per
motor, every parameter file a finger whose loops close, a mount that is a pose);
:func:`bus_plan` says whether one SYNC period carries every drive's PDOs and heartbeat at
the bitrate (:class:`spfinger.drivers.od.BusBudget`), and what would (a faster bitrate or a
longer period) when not; :meth:`Hand.tips_from_motors` gives every fingertip in the palm
frame. Calibrating a hand from one take: :mod:`spfinger.hand_calib`. Running a hand is not
built yet (see docs/hand.md).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spfinger.kinematics.errors import InputError

__all__ = ["SCHEMA", "BusPlan", "Clearance", "Finger", "Hand", "bus_plan", "clearances",
           "load_hand", "sim_fingers"]

SCHEMA = "spfinger.hand/1"
_TOP = {"schema", "bus", "fingers", "name"}
_FINGER = {"mechanism", "params", "node_ids", "mount", "limits"}
_BUS = {"bitrate", "period_s", "host_id"}
#: bitrates a CAN bus runs at, bit/s (CiA 301's table)
BITRATES = (125_000, 250_000, 500_000, 800_000, 1_000_000)


@dataclass(frozen=True)
class Finger:
    """One finger of a hand: its bound mechanism, node ids and mount (palm ← finger)."""

    name: str
    mechanism: Any          # spfinger.kinematics.mechanism.BoundMechanism
    node_ids: tuple[int, ...]
    R: np.ndarray
    t: np.ndarray

    def tip_from_motors(self, motors: object) -> np.ndarray:
        """The fingertip (3,) or (n, 3) mm in the palm frame."""
        tip = self.mechanism.tip_from_motors(motors)
        return tip @ self.R.T + self.t

    def swept_links(self, grid: int = 5, spacing: float = 2.0) -> np.ndarray:
        """Points (m, 3) mm, palm frame, along the links over a grid of the motor box:
        where this finger can be."""
        lim = self.mechanism.motor_limits
        axes = [np.linspace(lo, hi, grid) for lo, hi in lim]
        M = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(lim))
        return self.mechanism.link_points(M, spacing) @ self.R.T + self.t


@dataclass(frozen=True)
class Hand:
    """A checked hand file."""

    name: str
    fingers: tuple[Finger, ...]
    bitrate: int
    period_s: float
    host_id: int
    source: str = ""

    @property
    def drives(self) -> int:
        return sum(len(f.node_ids) for f in self.fingers)

    def finger(self, name: str) -> Finger:
        for f in self.fingers:
            if f.name == name:
                return f
        raise KeyError(name)

    def tips_from_motors(self, motors: dict[str, object]) -> dict[str, np.ndarray]:
        """Each named finger's tip (palm frame, mm) at its motor readings."""
        return {name: self.finger(name).tip_from_motors(m) for name, m in motors.items()}


def sim_fingers(hand: Hand) -> list[Any]:
    """The hand's fingers as the simulator takes them (:class:`spfinger.sim.hand.SimFinger`:
    description, nominal parameters, drawn mount), in the hand file's order."""
    from spfinger.sim.hand import SimFinger

    return [SimFinger(f.name, f.mechanism.mechanism, f.mechanism.params, f.R, f.t)
            for f in hand.fingers]


def _rotation_rpy(rpy_deg: list[float]) -> np.ndarray:
    r, p, y = (math.radians(float(v)) for v in rpy_deg)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), \
        math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _fail(src: str, key: str, value: Any, why: str) -> InputError:
    return InputError(why, source=src, column=key, value=value)


def _mount(src: str, key: str, m: Any) -> tuple[np.ndarray, np.ndarray]:
    if m is None:
        return np.eye(3), np.zeros(3)
    if not isinstance(m, dict) or set(m) - {"xyz_mm", "rpy_deg"}:
        raise _fail(src, key, m, "a mount is {xyz_mm: [x, y, z], rpy_deg: [roll, pitch, yaw]}")
    out = []
    for k in ("xyz_mm", "rpy_deg"):
        v = m.get(k, [0, 0, 0])
        if not (isinstance(v, list) and len(v) == 3 and all(
                isinstance(x, int | float) and math.isfinite(x) for x in v)):
            raise _fail(src, f"{key}.{k}", v, "must be three numbers")
        out.append(v)
    return _rotation_rpy(out[1]), np.asarray(out[0], dtype=float)


def _mechanism_path(name: str, base: Path) -> str:
    from importlib import resources

    shipped = resources.files("spfinger.kinematics") / "data" / f"{name}.mechanism.json"
    if "/" not in name and "." not in name and shipped.is_file():
        return str(shipped)
    return str((base / name) if not os.path.isabs(name) else Path(name))


def _narrowed(src: str, key: str, limits: Any, params: Any, mech: Any) -> Any:
    """``params`` with the hand's own motor limits (``{m1: [lo, hi]}``): the range this
    finger may use among its neighbours, inside its parameter file's."""
    names = {m["name"] for m in mech.motors}
    if not isinstance(limits, dict):
        raise _fail(src, key, limits, "a mapping of motor names to [lo, hi]")
    lim = np.array(params.limits, dtype=float)
    for name, v in limits.items():
        if name not in names or name not in ("m1", "m2", "m3"):
            raise _fail(src, f"{key}.{name}", v, "not a motor of the parameter file this "
                        f"finger has ({', '.join(sorted(names & {'m1', 'm2', 'm3'}))})")
        i = int(name[1]) - 1
        if not (isinstance(v, list) and len(v) == 2 and all(
                isinstance(x, int | float) and math.isfinite(x) for x in v) and v[0] < v[1]):
            raise _fail(src, f"{key}.{name}", v, "must be [lo, hi] with lo < hi")
        if v[0] < lim[i, 0] - 1e-12 or v[1] > lim[i, 1] + 1e-12:
            raise _fail(src, f"{key}.{name}", v, f"must lie inside the parameter file's "
                        f"[{lim[i, 0]:g}, {lim[i, 1]:g}]")
        lim[i] = v
    return params.replace(limits=lim)


def _params_path(name: str, base: Path) -> str:
    # "nominal": the shipped drawing, so an example hand needs no copies of it
    from spfinger.kinematics import nominal_params_path

    path = Path(name) if os.path.isabs(name) else base / name
    return nominal_params_path() if name == "nominal" and not path.exists() else str(path)


def load_hand(path: str | os.PathLike[str]) -> Hand:
    """Read and check a hand file.

    Raises
    ------
    InputError
        Naming the file, the key and the value: an unknown key, a node id used twice or
        equal to the host's, a finger with more or fewer node ids than motors, a parameter
        file whose loops do not close, a mount that is not a pose.
    """
    from spfinger.kinematics import load_params
    from spfinger.kinematics.fileio import read_yaml
    from spfinger.kinematics.mechanism import load_mechanism

    src = str(path)
    d = read_yaml(src)
    if not isinstance(d, dict) or d.get("schema") != SCHEMA:
        raise _fail(src, "schema", d.get("schema") if isinstance(d, dict) else d,
                    f"not a hand file (schema must be {SCHEMA})")
    unknown = set(d) - _TOP
    if unknown:
        raise _fail(src, sorted(unknown)[0], None,
                    f"unknown key (known: {', '.join(sorted(_TOP))})")
    bus = d.get("bus") or {}
    if not isinstance(bus, dict) or set(bus) - _BUS:
        raise _fail(src, "bus", bus, f"bus takes {', '.join(sorted(_BUS))}")
    bitrate = bus.get("bitrate", 1_000_000)
    if bitrate not in BITRATES:
        raise _fail(src, "bus.bitrate", bitrate, f"one of {', '.join(map(str, BITRATES))}")
    period = bus.get("period_s", 0.01)
    if not (isinstance(period, int | float) and 0.0005 <= period <= 1.0):
        raise _fail(src, "bus.period_s", period, "a period between 0.5 ms and 1 s")
    host = bus.get("host_id", 127)
    if not (isinstance(host, int) and 1 <= host <= 127):
        raise _fail(src, "bus.host_id", host, "a node id 1..127")
    fingers_d = d.get("fingers")
    if not isinstance(fingers_d, dict) or not fingers_d:
        raise _fail(src, "fingers", fingers_d, "a mapping of finger names to fingers")
    base = Path(src).parent
    used: dict[int, str] = {host: "the host"}
    fingers = []
    for name, f in fingers_d.items():
        key = f"fingers.{name}"
        if not isinstance(f, dict) or set(f) - _FINGER:
            raise _fail(src, key, f, f"a finger takes {', '.join(sorted(_FINGER))}")
        mech = load_mechanism(_mechanism_path(str(f.get("mechanism", "paper_finger")), base))
        if "params" not in f:
            raise _fail(src, f"{key}.params", None, "every finger needs its parameter file")
        params = load_params(_params_path(str(f["params"]), base))
        if "limits" in f:
            params = _narrowed(src, f"{key}.limits", f["limits"], params, mech)
        bound = mech.build(params)
        ids = f.get("node_ids")
        if not (isinstance(ids, list) and all(isinstance(i, int) for i in ids)):
            raise _fail(src, f"{key}.node_ids", ids, "a list of node ids")
        if len(ids) != bound.n_motors:
            what = mech.name or "its mechanism"
            raise _fail(src, f"{key}.node_ids", ids,
                        f"one per motor: {what} has {bound.n_motors}")
        for i in ids:
            if not 1 <= i <= 127:
                raise _fail(src, f"{key}.node_ids", i, "node ids are 1..127")
            if i in used:
                raise _fail(src, f"{key}.node_ids", i, f"already used by {used[i]}")
            used[i] = f"finger {name}"
        R, t = _mount(src, f"{key}.mount", f.get("mount"))
        fingers.append(Finger(str(name), bound, tuple(ids), R, t))
    return Hand(str(d.get("name", Path(src).stem)), tuple(fingers), int(bitrate),
                float(period), int(host), src)


#: radius of a printed link (mm): two links closer than twice this collide
LINK_RADIUS_MM = 9.0


@dataclass(frozen=True)
class Clearance:
    """How close two fingers' swept links come (any pose of one against any of the other).

    Attributes
    ----------
    a, b : the fingers' names.
    distance_mm : least distance between their link centre lines over the motor boxes.
    clear : ``distance_mm`` exceeds twice :data:`LINK_RADIUS_MM` (capsules apart).
    """

    a: str
    b: str
    distance_mm: float
    clear: bool


def clearances(hand: Hand, *, radius_mm: float = LINK_RADIUS_MM, grid: int = 5
               ) -> list[Clearance]:
    """The swept-capsule check between every two fingers: the least distance between the
    points along each finger's links over a grid of its motor box (both moving
    independently: the worst case of any two poses), against two link radii. Conservative
    (two neighbours abducting towards each other count, though a planner could keep them
    apart) and coarse (poses between grid points and the links' real shapes are not
    modelled)."""
    from scipy.spatial import cKDTree

    swept = {f.name: f.swept_links(grid) for f in hand.fingers}
    out = []
    for i, fa in enumerate(hand.fingers):
        for fb in hand.fingers[i + 1:]:
            d, _ = cKDTree(swept[fb.name]).query(swept[fa.name], k=1)
            dist = float(np.min(d))
            out.append(Clearance(fa.name, fb.name, dist, dist > 2 * radius_mm))
    return out


@dataclass(frozen=True)
class BusPlan:
    """Whether one bus carries the hand at its period, and what would.

    Attributes
    ----------
    drives, bitrate, period_s : the hand's.
    load : fraction of the bus one cycle uses at the period.
    ok : the load is within the budget's limit.
    min_period_s : the shortest period the bitrate allows.
    fits_at : the slowest standard bitrate that carries the hand at the period, or None.
    """

    drives: int
    bitrate: int
    period_s: float
    load: float
    ok: bool
    min_period_s: float
    fits_at: int | None

    def text(self) -> str:
        head = (f"{self.drives} drives, {self.bitrate / 1000:g} kbit/s, "
                f"{self.period_s * 1000:g} ms: bus load {100 * self.load:.0f} %")
        if self.ok:
            return head + " — fits"
        fix = [f"a period of {math.ceil(self.min_period_s * 1e4) / 10:g} ms or more"]
        if self.fits_at is not None:
            fix.insert(0, f"{self.fits_at / 1000:g} kbit/s")
        return head + " — does not fit: use " + " or ".join(fix)


def bus_plan(hand: Hand) -> BusPlan:
    """The bus schedule of ``hand``: one SYNC, every drive's RPDO, TPDO and heartbeat each
    period (the paced driver's), against the bitrate."""
    from spfinger.drivers.od import BusBudget

    b = BusBudget(hand.bitrate, drives=hand.drives)
    load = b.load(hand.period_s)
    fits = next((r for r in BITRATES
                 if BusBudget(r, drives=hand.drives).load(hand.period_s) <= b.max_load), None)
    return BusPlan(hand.drives, hand.bitrate, hand.period_s, load, load <= b.max_load + 1e-12,
                   b.min_period(), fits)
