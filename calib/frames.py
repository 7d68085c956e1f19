"""pandas DataFrames of a calibration: per-pose residuals, the parameter table, a comparison.

pandas is imported inside each function (``calibrate``'s start-up does not pay for it).
The frames carry the same numbers as ``report.json``; they are for looking at, filtering
and plotting in a notebook, and for ``to_markdown``/``to_latex``/``to_csv``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from spfinger.kinematics.params import PARAM_NAMES, param_unit

if TYPE_CHECKING:
    import pandas as pd

    from spfinger.calib.compare import Comparison

__all__ = ["compare_frame", "params_frame", "residual_frame"]


def residual_frame(result: Any) -> pd.DataFrame:
    """One row per pose of every dataset the calibration was given (outliers included).

    Columns: ``dataset`` (file name), ``kind``, ``row`` (data row, from 1), ``line`` (the
    CSV line, or NaN), ``m1, m2, m3`` (readings: rad, mm, mm), ``measured_*`` and
    ``predicted_*`` (``x, y, z`` mm for 3-D data, ``u, v`` px for a camera), ``residual_*``
    (predicted − measured, **mm**), ``residual_mm`` (its norm), ``outlier`` (left out of
    the fit). NaN predictions where the calibrated finger cannot close a loop.
    """
    import pandas as pd

    pb, z = result.problem, result.fit.z
    left = {(o["dataset"], int(o["row"])) for o in result.summary["noise"]["outliers"]}
    frames = []
    for k, ds in enumerate(result.datasets or [b.dataset for b in pb.blocks]):
        block = pb.blocks[k]
        M, _ = pb.joint_side(z, ds)
        r = pb.residuals_mm(z, block, M, ds.points)
        scale = block.model.mm_per_unit(z[block.cols])
        predicted = ds.points + r / scale
        axes = ("x", "y", "z") if block.model.dim == 3 else ("u", "v")
        rows = ds.row_numbers()
        cols: dict[str, Any] = {
            "dataset": Path(ds.source).name, "kind": ds.kind, "row": rows.astype(int),
            "line": (np.full(len(ds), np.nan) if ds.lines is None
                     else ds.lines.astype(float)),
            "m1": ds.motors[:, 0], "m2": ds.motors[:, 1], "m3": ds.motors[:, 2],
        }
        for i, a in enumerate(axes):
            cols[f"measured_{a}"] = ds.points[:, i]
        for i, a in enumerate(axes):
            cols[f"predicted_{a}"] = predicted[:, i]
        for i, a in enumerate(axes):
            cols[f"residual_{a}"] = r[:, i]
        cols["residual_mm"] = np.linalg.norm(r, axis=1)
        cols["outlier"] = [(ds.source, int(n)) in left for n in rows]
        frames.append(pd.DataFrame(cols))
    return pd.concat(frames, ignore_index=True)


def params_frame(result: Any) -> pd.DataFrame:
    """The parameter table, indexed by name (:data:`PARAM_NAMES` order).

    Columns: ``unit``, ``value`` (the calibrated file's), ``sigma`` (posterior 1-σ; 0 for
    a fixed parameter), ``nominal`` (before the fit), ``prior_sigma`` (the tolerance it was
    given), ``status`` (``free``: identified from the data; ``fixed``: held at its nominal,
    unidentifiable or not asked for), ``correction`` (value − nominal).
    """
    import pandas as pd

    value = result.params.to_vector()
    fitted = {d["name"]: d for d in result.summary["corrections"]}
    prior = result.problem.priors.sigma
    rows = []
    for i, name in enumerate(PARAM_NAMES):
        d = fitted.get(name)
        corr = 0.0 if d is None else float(d["correction"])
        rows.append({"name": name, "unit": param_unit(name), "value": float(value[i]),
                     "sigma": 0.0 if d is None else float(d["std"]),
                     "nominal": float(value[i]) - corr, "prior_sigma": float(prior[i]),
                     "status": "fixed" if d is None else "free", "correction": corr})
    return pd.DataFrame(rows).set_index("name")


def compare_frame(cmp: Comparison) -> pd.DataFrame:
    """:func:`spfinger.calib.compare.compare_params` as a frame indexed by parameter name:
    ``unit, a, b, change, sigma, z`` (sigma and z NaN where neither file has a covariance);
    the fingertip difference over the motor box is in ``frame.attrs["tip"]`` and the axes'
    tilts in ``frame.attrs["axes"]``."""
    import pandas as pd

    frame = pd.DataFrame([{k: (np.nan if v is None else v) for k, v in row.items()}
                          for row in cmp.params]).set_index("name")
    frame.attrs["tip"] = dict(cmp.tip)
    frame.attrs["axes"] = [dict(a) for a in cmp.axes]
    return frame
