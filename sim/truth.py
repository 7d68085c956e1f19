"""The simulated finger's true geometry: the nominal plus manufacturing errors.

The calibration never reads this; it lives in truth files kept apart from the datasets
(``datasets/truth/``). Errors are drawn from :class:`Tolerances`, seeded and reproducible.
A truth file is a parameter file (same contract) whose ``registration`` is the 3-D
measurement device's frame and whose ``sim`` entry holds the hidden camera parameters and
how it was drawn.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from spfinger.kinematics import (
    FingerModel,
    FingerParams,
    ParameterError,
    Registration,
    nominal_params,
)
from spfinger.kinematics.params import AXIS_JOINTS, LENGTH_NAMES, VECTOR_NAMES
from spfinger.kinematics.sections import MAX_TILT
from spfinger.sim.axes import AxisTilts

__all__ = ["DEFAULT_TRUTH_SEED", "Tolerances", "camera_truth", "default_truth", "draw_truth",
           "far_nominal", "resolve_truth"]

DEFAULT_TRUTH_SEED = 2026


@dataclass(frozen=True)
class Tolerances:
    """1-σ manufacturing and assembly errors (mm, rad).

    Defaults: FDM-printed links and press-fit pivots hold joint centres to a couple of
    tenths of a mm in the print plane and better across it (layer direction); rods are cut
    and fitted to ±0.1 mm; the palm-side rod ends sit in the palm print. Motor zeros are set
    by hand: the finger is held straight in a printed jig (the paper's "manually calibrated
    to the starting position") and the readings zeroed there, so the true offsets are the
    readings at the jig pose, which is straight to within the jig's angular error.
    """

    pivot_in_plane_mm: float = 0.15      # y, z of every finger-side vector
    pivot_out_of_plane_mm: float = 0.08  # x of every finger-side vector
    palm_mm: float = 0.20                # P2, P3 (all components)
    rod_mm: float = 0.10                 # l2..l5
    jig_abduction_deg: float = 0.5       # how straight the jig holds the finger, per joint
    jig_flexion_deg: float = 0.3
    abduction_ratio: float = 0.0         # 1:1 miter gears: the tooth ratio is exact
    registration_rot_deg: float = 25.0   # the 3-D device sees the finger from anywhere
    registration_offset_mm: float = 150.0
    #: pin-hole direction, 1 σ per tilt angle of every joint axis (the calibration's
    #: stated hole tolerance, ``spfinger.calib.priors.AXIS_TOLERANCE_RAD``, is 1°); 0: the
    #: axes as drawn, the default, so that the truths drawn before tilts existed stay
    axis_deg: float = 0.0


def draw_truth(nominal: FingerParams | None = None, tolerances: Tolerances | None = None,
               seed: int = DEFAULT_TRUTH_SEED) -> FingerParams:
    """Draw a true finger: nominal + errors, with a random 3-D device registration.

    The assembly mode is re-derived for the true geometry (from the straight finger at its
    true offsets), and the draw is repeated (continuing the same random stream) when it
    would not close at home or would come within 1 % of a loop's dead centre anywhere in the
    motor box.
    """
    nom = nominal or nominal_params()
    tol = tolerances or Tolerances()
    rng = np.random.default_rng(seed)
    # the axes from a stream of their own: the rest of a truth is the same with or without
    axes_rng = np.random.default_rng([seed, 16])
    for _attempt in range(20):
        vectors = {}
        for name in VECTOR_NAMES:
            v = np.array(nom.vectors[name], dtype=float)
            if name in ("P2", "P3"):
                v = v + rng.normal(0.0, tol.palm_mm, 3)
            else:
                v = v + rng.normal(0.0, [tol.pivot_out_of_plane_mm, tol.pivot_in_plane_mm,
                                         tol.pivot_in_plane_mm])
            vectors[name] = v
        lengths = {n: float(nom.lengths[n] + rng.normal(0.0, tol.rod_mm)) for n in LENGTH_NAMES}
        ratio = float(nom.abduction_ratio * (1.0 + rng.normal(0.0, tol.abduction_ratio)))
        jig = np.radians(rng.normal(0.0, [tol.jig_abduction_deg, tol.jig_flexion_deg,
                                          tol.jig_flexion_deg]))
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = math.radians(tol.registration_rot_deg) * rng.uniform(0.5, 1.0)
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
        t = rng.uniform(-1.0, 1.0, 3) * tol.registration_offset_mm
        cams = {plane: camera_truth(plane, rng) for plane in ("flexion", "abduction")}
        tilts = (AxisTilts(np.clip(axes_rng.normal(0.0, math.radians(tol.axis_deg),
                                                   (len(AXIS_JOINTS), 2)), -MAX_TILT, MAX_TILT))
                 if tol.axis_deg > 0 else None)
        try:
            # the geometry with its rods measured from zero-offset readings, then the
            # readings zeroed at the jig pose (about the axes as they are)
            raw = FingerModel(_with_tilts(nom.replace(
                vectors=vectors, lengths=lengths, offsets=np.zeros(3), abduction_ratio=ratio,
                branches=None), tilts))
            at_jig = raw.motors_from_joints(jig)
        except (ParameterError, ValueError):
            continue
        offsets = np.asarray(nom.offsets, dtype=float) - at_jig
        truth = _with_tilts(nom.replace(
            vectors=vectors, lengths=lengths, offsets=offsets, abduction_ratio=ratio,
            branches=None, registration=Registration(R, t),
            extra={"name": "simulated finger truth (hidden from calibration)",
                   "sim": {"seed": seed, "tolerances": asdict(tol),
                           "jig_pose_rad": jig.tolist(), "camera": cams}}), tilts)

        try:
            model = FingerModel(truth)
        except ParameterError:
            continue
        # a printed finger that jams inside its own motor box would have been reworked:
        # every loop must stay 1 % short of dead centre over the box
        lim = truth.limits
        grid = np.stack(np.meshgrid(*[np.linspace(a, b, 9) for a, b in lim], indexing="ij"),
                        -1).reshape(-1, 3)
        ev = model.evaluate(grid, on_fail="mask")
        if ev.failed_loop.any() or np.nanmax(ev.margin) > 0.99:
            continue
        return truth.replace(branches=model.branches)
    raise ParameterError(f"tolerances too large: no closing finger in 20 draws (seed {seed})")


def _with_tilts(params: FingerParams, tilts: AxisTilts | None) -> FingerParams:
    """``params`` carrying these axis tilts (None: as they are)."""
    return params if tilts is None else tilts.on(params)


def camera_truth(plane: str, rng: np.random.Generator) -> dict[str, Any]:
    """Hidden parameters of the paper's camera for one plane.

    The true pixel-to-mm ratio, a small misalignment of the image plane against the
    finger's plane, and the image position of the base origin.
    """
    # the base origin's image sits so that the whole workspace falls inside a 3840 × 2160
    # frame: the flexion view has the finger curling towards -u, the abduction view spans ±u
    u0 = (1100.0, 1300.0) if plane == "flexion" else (1800.0, 2000.0)
    return {
        "px_per_mm": float(rng.uniform(9.0, 11.0)),
        # the camera is aligned to the finger's plane by eye against the fixture: ±0.3°
        "misalignment_deg": [float(x) for x in rng.normal(0.0, 0.3, 3)],
        "origin_px": [float(rng.uniform(*u0)), float(rng.uniform(1000.0, 1100.0))],
    }


_DEFAULT: FingerParams | None = None


def default_truth() -> FingerParams:
    """The simulated finger's default truth: the one behind the shipped datasets."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = draw_truth(seed=DEFAULT_TRUTH_SEED)
    return _DEFAULT


def resolve_truth(path: str | None = None, seed: int | None = None
                  ) -> tuple[FingerParams, str]:
    """The true geometry a command asked for, and a description of it: a truth file, a
    draw with ``seed``, or (neither) the default truth behind the shipped datasets."""
    if path:
        from spfinger.kinematics import load_params

        return load_params(path), path
    if seed is None or seed == DEFAULT_TRUTH_SEED:
        return default_truth(), f"default truth (seed {DEFAULT_TRUTH_SEED})"
    return draw_truth(seed=seed), f"drawn with seed {seed}"


def far_nominal(seed: int, rod_mm: float = 2.0, zero_deg: float = 5.0,
                nominal: FingerParams | None = None) -> FingerParams:
    """A nominal drawing far from any drawn finger: every rod ±``rod_mm`` and every motor
    zero ±``zero_deg`` of its joint off (random signs), drawn until its loops close — a
    drawing that is wrong, not broken. For testing convergence from far away."""
    from spfinger.kinematics.params import PARAM_NAMES

    base = nominal or nominal_params()
    # motor units per degree of the joint each drives, near the straight finger
    per_deg = {"o1": math.radians(1.0), "o2": 0.14, "o3": 0.29}
    rng = np.random.default_rng(seed)
    for _ in range(200):
        v = base.to_vector().copy()
        for n in LENGTH_NAMES:
            v[PARAM_NAMES.index(n)] += rod_mm * rng.choice([-1, 1])
        for n, k in per_deg.items():
            v[PARAM_NAMES.index(n)] += zero_deg * k * rng.choice([-1, 1])
        p = base.with_vector(v)
        try:
            FingerModel(p)
        except ParameterError:
            continue
        return p
    raise ParameterError(f"no closable nominal {rod_mm} mm / {zero_deg}° off in 200 draws")
