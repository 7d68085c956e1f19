"""The controller runtime of the C export: the finger's constants for
``calib/c/spfinger_runtime.h`` (M2Q, Q2M, X2Q/IK, Algorithms 1 and 2, the Hall and backlash
corrections in single precision), taken from one :class:`FingerModel` so the C describes
the same finger, branches and IK table as the Python one-pose maps.
"""

from __future__ import annotations

from importlib import resources

import numpy as np

from spfinger.kinematics import FingerModel
from spfinger.kinematics.params import AXIS_JOINTS, VECTOR_NAMES
from spfinger.kinematics.sections import Backlash, HallError, section_of

__all__ = ["IK_TABLE_POINTS", "RATE_SAMPLES", "runtime_text"]

#: points of the microcontroller's |p(q3)| table (the IK's seed; Newton does the rest)
IK_TABLE_POINTS = 65
#: samples of a joint line for Algorithm 1's rate bound
RATE_SAMPLES = 64


def _f(x: float) -> str:
    return f"{float(x)!r}f"


def _arr(values: object) -> str:
    return "{" + ", ".join(_f(v) for v in np.ravel(values)) + "}"


def ik_table(model: FingerModel, points: int = IK_TABLE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """The IK's seed table on the microcontroller: q3 on an even grid over the model's own
    table's range and ``|p(q3)|`` there (decreasing)."""
    grid, _ = model._distal_scan()
    g = np.linspace(float(grid[0]), float(grid[-1]), points)
    _, p, _ = model.distal_from_q3(g)
    return g, np.linalg.norm(p, axis=1)


def runtime_text(model: FingerModel) -> str:
    """The constants and the runtime's C, to append to the export's header."""
    params = model.params
    vec = {n: np.asarray(params.vectors[n], dtype=float) for n in VECTOR_NAMES}
    frames = model._frames0
    Q = [np.eye(3) if f is None else f.Q for f in frames]
    tilted = [0 if f is None else 1 for f in frames]
    axes = [model.joint_axis(j) for j in AXIS_JOINTS]
    side2, side3, _ = model._inverse()
    grid, radius = ik_table(model)
    bl = section_of(params, Backlash)
    backlash = np.zeros(3) if bl is None else bl.values
    lines = ["", "/* ---- the controller runtime's constants (mm, rad) ---- */"]
    lines += [f"static const float SPF_{n}[3] = {_arr(vec[n])};" for n in VECTOR_NAMES]
    lines += [f"#define SPF_L{k} {_f(params.lengths[f'l{k}'])}" for k in (2, 3, 4, 5)]
    lines += [
        f"static const float SPF_O[3] = {_arr(params.offsets)};",
        f"#define SPF_R {_f(params.abduction_ratio)}",
        "/* each joint's axis frame Q by rows (q1, q2, beta, q3, q4); identity as drawn */",
        "static const float SPF_Q[5][3][3] = {"
        + ", ".join("{" + ", ".join(_arr(row) for row in q) + "}" for q in Q) + "};",
        f"static const unsigned char SPF_TILTED[5] = {{{', '.join(map(str, tilted))}}};",
        "static const float SPF_N[5][3] = {" + ", ".join(_arr(a) for a in axes) + "};",
        f"static const int SPF_BRANCH[4] = {{{', '.join(str(int(b)) for b in model.branches)}}};",
        f"#define SPF_BETA_BRANCH {int(model._beta_branch)}",
        f"static const float SPF_SIDE[2] = {{{_f(side2)}, {_f(side3)}}};",
        "static const float SPF_LIM[3][2] = {"
        + ", ".join(_arr(row) for row in params.limits) + "};",
        f"static const float SPF_VMAX[3] = {_arr(params.speed_limits)};",
        f"#define SPF_IK_N {grid.size}",
        f"static const float SPF_IK_GRID[SPF_IK_N] = {_arr(grid)};",
        f"static const float SPF_IK_RADIUS[SPF_IK_N] = {_arr(radius)};",
        f"#define SPF_IK_RMIN {_f(radius[-1])}",
        f"#define SPF_IK_RMAX {_f(radius[0])}",
        f"static const float SPF_BACKLASH[3] = {_arr(backlash)};",
        "#define SPF_MAX_WAYPOINTS 50",
        "#define SPF_TOLERANCE_MM 0.1f",
        f"#define SPF_RATE_SAMPLES {RATE_SAMPLES}",
    ]
    if section_of(params, HallError) is None:
        lines.append("#define SPFINGER_HAS_HALL 0")
    template = (resources.files("spfinger.calib") / "c" / "spfinger_runtime.h").read_text()
    return "\n".join(lines) + "\n\n" + template
