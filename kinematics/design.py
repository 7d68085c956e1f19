"""The nominal finger: how it is built, and the check of every design target.

The paper gives no dimensions, so spfinger designs a nominal geometry that fits it
(docs/kinematics.md, "The nominal finger"). :func:`nominal_design` constructs it
deterministically and :func:`check_design` measures it against :class:`DesignTargets`; the
shipped file
``kinematics/data/nominal.json`` is ``nominal_design()`` written out, and a test holds the
two together. Run ``python -m spfinger.kinematics.design --out FILE`` to regenerate it.

Construction (the reasoning is in ``docs/kinematics.md``):

1. The planar linkage of the feasibility study (docs/kinematics.md), which closes every loop over
   its motor box with margin ≤ 0.92, is the flexion-plane layout.
2. The joint centres stay in the mid-plane (x = 0). Rods l2 and l3 overlap in z (−4…8 mm)
   and must pass each other, but that is done with cranked rods or offset clevises: only
   centre-to-centre distances enter the kinematics. Moving the centres of rod l2 off the
   plane by d instead couples abduction into q2 (A_z gains −d·sin q1): at d = 2 mm that is
   ±3.4° of q2 at full abduction, a wider m2 box and loop 2's margin up from 0.92 to 0.95
   (``ROD_X_OFFSET_MM`` keeps the option, measured in ``docs/kinematics.md``).
3. Rod lengths are the home distances, so the kinematic zero is the straight finger at the
   motor offsets (all q = 0).
4. The motor box is derived from the joint targets through Q2M, not chosen by hand:
   m2 spans q2 = 0…90°, m3 spans q3 = 0…90° at every q2 in 0…90° and every q1 in the
   abduction range (m3 must stretch further because q2 couples into β), each with a small
   overtravel.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from spfinger.kinematics.model import FingerModel
from spfinger.kinematics.params import FingerParams, save_params

__all__ = ["DesignReport", "DesignTargets", "check_design", "nominal_design"]

_PLANAR = {
    "OD": [0.0, 0.0, 45.0], "DG": [0.0, 0.0, 25.0], "GI": [0.0, 0.0, 23.0],
    "OA": [0.0, -9.47, 8.20], "P2": [0.0, 4.50, -55.0], "AB": [0.0, 11.99, 3.64],
    "P3": [0.0, 1.33, -4.30], "AC": [0.0, 3.64, 16.91], "DF": [0.0, -3.44, 14.52],
    "DE": [0.0, -9.48, 2.84], "GH": [0.0, 0.36, -8.73],
}
ROD_X_OFFSET_MM = 0.0
ABDUCTION_RANGE_DEG = 20.0
OVERTRAVEL_DEG = 0.5
#: Assumed motor speed limits (rad/s, mm/s, mm/s). The paper gives none; these are modest
#: figures for a Faulhaber 1226 BLDC through 1:1 miter gears (abduction) and 0824 BLDC
#: motors on 08L-SL lead screws (sliders), well above what 10 mm/s fingertip paths need.
#: They also set the units of the speed-scaled Jacobian the design is judged by: at
#: 1 rad/s : 10 mm/s a full-speed abduction moves the tip about as fast as a full-speed slider.
SPEED_LIMITS = (1.0, 10.0, 10.0)


@dataclass(frozen=True)
class DesignTargets:
    """What the nominal finger must meet (docs/kinematics.md, "The nominal finger")."""

    envelope_mm: tuple[float, float, float] = (23.0, 20.0, 95.0)
    material_mm: float = 3.0          # link material around each joint centre (x and y)
    tip_pad_mm: float = 2.0           # fingertip pad beyond I along z
    q2_range_deg: tuple[float, float] = (0.0, 90.0)
    q3_range_deg: tuple[float, float] = (0.0, 90.0)
    abduction_deg: float = 20.0
    dip_at_full_pip_deg: float = 60.0
    max_stroke_mm: float = 20.0
    max_closure_margin: float = 0.95
    max_cond_J: float = 12.0          # of the speed-scaled J = ∂X/∂M · diag(v_max)
    cond_region_q3_min_deg: float = 20.0
    cond_region_off_axis_mm: float = 15.0


@dataclass(frozen=True)
class DesignReport:
    """Measured figures of a design (see :func:`check_design`)."""

    envelope_mm: tuple[float, float, float]
    strokes_mm: tuple[float, float]
    closure_margin: tuple[float, float, float, float]
    q_min_deg: tuple[float, float, float, float]
    q_max_deg: tuple[float, float, float, float]
    joint_targets_reached: bool
    dip_at_q3_deg: dict[str, float]
    dip_monotone: bool
    cond_J_max: float
    cond_J_raw_max: float
    cond_dq_dM_max: float
    failures: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.failures

    def to_dict(self) -> dict:
        d = asdict(self)
        d["ok"] = self.ok
        return d


def _home_lengths(v: dict[str, np.ndarray]) -> dict[str, float]:
    A = v["OA"]
    return {
        "l2": float(np.linalg.norm(v["P2"] - A)),
        "l3": float(np.linalg.norm(v["P3"] - (A + v["AB"]))),
        "l4": float(np.linalg.norm(v["OD"] + v["DF"] - (A + v["AC"]))),
        "l5": float(np.linalg.norm(v["OD"] + v["DG"] + v["GH"] - (v["OD"] + v["DE"]))),
    }


def _joint_targets(abduction_deg: float, q2_deg: tuple[float, float],
                   q3_deg: tuple[float, float], n: int = 13) -> np.ndarray:
    """Grid of (q1, q2, q3) whose motors the box must contain: q3 at both ends of its
    range for every q1, q2 of theirs."""
    q1 = np.radians(np.linspace(-abduction_deg, abduction_deg, 5))
    q2 = np.radians(np.linspace(*q2_deg, n))
    q3 = np.radians(np.array(q3_deg))
    g = np.stack(np.meshgrid(q1, q2, q3, indexing="ij"), axis=-1)
    return g.reshape(-1, 3)


def nominal_design() -> FingerParams:
    """Construct the nominal parameter set (deterministic; see the module docstring)."""
    v = {k: np.array(x, dtype=float) for k, x in _PLANAR.items()}
    d = ROD_X_OFFSET_MM
    v["P2"][0] = v["OA"][0] = d            # rod l2 at x = +d, both ends
    v["AB"][0] = 0.0 - v["OA"][0]          # rod l3 stays in the mid-plane (B_x = 0) ...
    v["AC"][0] = 0.0 - v["OA"][0]          # ... and so does the coupler l4 (C_x = 0)
    lengths = _home_lengths(v)
    unlimited = FingerParams(vectors=v, lengths=lengths, offsets=np.zeros(3))
    model = FingerModel(unlimited)
    tgt = DesignTargets()
    lo_q, hi_q = tgt.q2_range_deg, tgt.q3_range_deg
    over = OVERTRAVEL_DEG
    M = model.motors_from_joints(_joint_targets(
        ABDUCTION_RANGE_DEG, (lo_q[0] - over, lo_q[1] + over),
        (hi_q[0] - over, hi_q[1] + over)))
    # m2 follows q2 only; m3 must cover q3's range at every (q1, q2)
    limits = np.array([
        [-math.radians(ABDUCTION_RANGE_DEG), math.radians(ABDUCTION_RANGE_DEG)],
        [M[:, 1].min(), M[:, 1].max()],
        [M[:, 2].min(), M[:, 2].max()],
    ])
    limits[1:] = np.round(limits[1:], 2)
    return FingerParams(
        vectors=v, lengths=lengths, offsets=np.zeros(3), abduction_ratio=1.0,
        limits=limits, speed_limits=np.array(SPEED_LIMITS), branches=model.branches,
        extra={
            "name": "spfinger nominal finger",
            "units": {"length": "mm", "angle": "rad"},
            "provenance": {"made_by": "spfinger.kinematics.design.nominal_design",
                           "basis": "the feasibility layout of docs/kinematics.md; motor box "
                                    "derived from the joint targets"},
            "speed_limits_source": "assumed (paper gives none); see kinematics/design.py",
        },
    )


def _box_grid(limits: np.ndarray, n: int) -> np.ndarray:
    axes = [np.linspace(lo, hi, n) for lo, hi in limits]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def check_design(params: FingerParams, targets: DesignTargets | None = None,
                 grid: int = 25) -> DesignReport:
    """Measure a design against the targets over a dense grid of its motor box.

    Parameters
    ----------
    params : FingerParams
        Must have finite motor limits.
    targets : DesignTargets, optional
    grid : int
        Samples per motor axis (the box is sampled on ``grid³`` points, corners included).

    Returns
    -------
    DesignReport
        With ``failures`` listing every target missed (empty when all are met).
    """
    t = targets or DesignTargets()
    model = FingerModel(params)
    fails: list[str] = []
    # envelope: joint centres at the straight pose, plus link material and the tip pad
    v = params.vectors
    pts = np.array([np.zeros(3), v["OA"], v["OA"] + v["AB"], v["OA"] + v["AC"], v["OD"],
                    v["OD"] + v["DE"], v["OD"] + v["DF"], v["OD"] + v["DG"],
                    v["OD"] + v["DG"] + v["GH"], model.home_tip])
    ext = pts.max(0) - pts.min(0)
    env = (float(ext[0] + 2 * t.material_mm), float(ext[1] + 2 * t.material_mm),
           float(pts[:, 2].max() + t.tip_pad_mm))
    for name, val, lim in zip("xyz", env, t.envelope_mm, strict=True):
        if val > lim + 1e-9:
            fails.append(f"envelope {name} {val:.2f} mm > {lim} mm")
    lim = params.limits
    strokes = (float(lim[1, 1] - lim[1, 0]), float(lim[2, 1] - lim[2, 0]))
    if max(strokes) > t.max_stroke_mm:
        fails.append(f"slider stroke {max(strokes):.2f} mm > {t.max_stroke_mm} mm")
    if lim[0, 1] * params.abduction_ratio < math.radians(t.abduction_deg) - 1e-9 or \
            lim[0, 0] * params.abduction_ratio > -math.radians(t.abduction_deg) + 1e-9:
        fails.append(f"abduction range below ±{t.abduction_deg}°")
    M = _box_grid(lim, grid)
    ev = model.evaluate(M, motor_jacobian=True, on_fail="mask")
    if ev.failed_loop.any():
        i = int(np.argmax(ev.failed_loop > 0))
        fails.append(f"loop {ev.failed_loop[i]} does not close at motors {M[i].round(3)}")
    margin = tuple(float(x) for x in np.nanmax(ev.margin, axis=0))
    if max(margin) > t.max_closure_margin:
        fails.append(f"closure margin {max(margin):.3f} > {t.max_closure_margin}")
    qd = np.degrees(ev.joints[:, :4])
    # joint targets: the box holds the motors of every target joint combination
    need = _joint_targets(t.abduction_deg, t.q2_range_deg, t.q3_range_deg)
    Mt = model.motors_from_joints(need, on_fail="mask")
    reached = bool(np.all(np.isfinite(Mt)) and model.within_limits(Mt, tol=1e-6).all())
    if not reached:
        fails.append("motor box does not reach every q2/q3 target at every abduction")
    # DIP coupling: q4(q3) monotone, and large enough at full PIP flexion
    q3s = np.radians(np.linspace(0.0, t.q3_range_deg[1], 91))
    q4 = np.degrees(model.distal_from_q3(q3s)[0])
    dip = {f"{a}": float(np.interp(a, np.degrees(q3s), q4)) for a in (30, 60, 90)}
    mono = bool(np.all(np.diff(q4) > 0))
    if not mono:
        fails.append("DIP angle q4 is not monotone in q3")
    if dip["90"] < t.dip_at_full_pip_deg:
        fails.append(f"DIP at full PIP {dip['90']:.1f}° < {t.dip_at_full_pip_deg}°")
    # conditioning away from the structural singularities
    X = ev.tip
    region = (ev.joints[:, 2] >= math.radians(t.cond_region_q3_min_deg)) & (
        np.hypot(X[:, 0], X[:, 2]) >= t.cond_region_off_axis_mm)
    if not region.any():
        fails.append("no motor triple lies in the conditioning region")
        region[:] = True
    vmax = params.speed_limits if np.all(np.isfinite(params.speed_limits)) else np.ones(3)

    def worst_cond(A: np.ndarray) -> float:
        sv = np.linalg.svd(A, compute_uv=False)
        return float(np.max(sv[:, 0] / sv[:, -1]))

    cond_J = worst_cond(ev.d_tip_d_motors[region] * vmax)
    cond_J_raw = worst_cond(ev.d_tip_d_motors[region])
    if cond_J > t.max_cond_J:
        fails.append(f"cond(J·diag(v_max)) {cond_J:.2f} > {t.max_cond_J} in the working "
                     "region")
    cond_q = worst_cond(ev.d_joints_d_motors[region, :3, :] * vmax)
    return DesignReport(
        envelope_mm=env, strokes_mm=strokes, closure_margin=margin,  # type: ignore[arg-type]
        q_min_deg=tuple(float(x) for x in qd.min(0)),  # type: ignore[arg-type]
        q_max_deg=tuple(float(x) for x in qd.max(0)),  # type: ignore[arg-type]
        joint_targets_reached=reached, dip_at_q3_deg=dip, dip_monotone=mono,
        cond_J_max=cond_J, cond_J_raw_max=cond_J_raw, cond_dq_dM_max=cond_q, failures=tuple(fails))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m spfinger.kinematics.design",
                                 description="Build the nominal finger and check its targets.")
    ap.add_argument("--out", help="write the nominal parameter file here")
    ap.add_argument("--grid", type=int, default=25, help="samples per motor axis in the check")
    args = ap.parse_args(argv)
    params = nominal_design()
    report = check_design(params, grid=args.grid)
    print(json.dumps(report.to_dict(), indent=2))
    if args.out:
        save_params(params, args.out)
    return 0 if report.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
