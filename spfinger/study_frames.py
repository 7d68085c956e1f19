"""The paper's repeatability studies as one long-form DataFrame, and Tables I–III from it.

One row per (path, plane, params, planner, trial, measure, metric): ``value`` and ``sigma``
in mm. ``trial`` is the trial's number (from 1) or ``"combined"`` (the trials combined by
inverse-variance weighting, as the paper's tables); ``measure`` is ``camera`` (the paper's
method), ``true`` (a perfect camera, start aligned; simulation only) or ``true_absolute``
(not aligned); ``metric`` is ``traj_max``, ``path_max`` or ``start_end``. A combined row also
carries ``spread`` (the trials' standard deviation). pandas is imported inside the functions.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

from spfinger.kinematics.errors import InputError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["METRICS", "TABLES", "study_frame", "tables_from_frame"]

METRICS = ("traj_max", "path_max", "start_end")
#: the paper's tables: number → (metric, title)
TABLES = {"I": ("traj_max", "max trajectory norm error (mm)"),
          "II": ("path_max", "max path-following error (mm)"),
          "III": ("start_end", "start-end norm (mm)")}
_MEASURES = (("measured", "camera"), ("true", "true"), ("true_absolute", "true_absolute"))


def _metric_rows(key: Mapping[str, Any], scores: Mapping[str, Any], trial: Any,
                 measure: str) -> list[dict[str, Any]]:
    out = []
    for metric in METRICS:
        value = scores.get(f"{metric}_mm")
        if value is None:
            continue
        row = {**key, "trial": trial, "measure": measure, "metric": metric,
               "value": float(value), "sigma": scores.get(f"{metric}_sigma_mm")}
        if trial == "combined":
            row["spread"] = scores.get(f"{metric}_spread_mm")
        out.append(row)
    return out


def study_frame(studies: Iterable[Any]) -> pd.DataFrame:
    """The long-form frame of path studies and/or repeatability rows.

    Parameters
    ----------
    studies : :class:`spfinger.studies.PathStudy` objects (every trial and the combined
        row) and/or the rows :func:`spfinger.studies.repeatability_study` returns (combined
        rows only).

    Returns
    -------
    pandas.DataFrame
        Columns ``path, plane, params, planner, trial, measure, metric, value, sigma,
        spread`` (mm).
    """
    import pandas as pd

    rows: list[dict[str, Any]] = []
    for st in studies:
        if hasattr(st, "scores"):
            key = {"path": st.path_name, "plane": st.plane, "params": st.params_label,
                   "planner": st.planner}
            for k, score in enumerate(st.scores, start=1):
                for name, measure in _MEASURES:
                    if name in score:
                        rows += _metric_rows(key, score[name], k, measure)
            combined = st.combined
        elif isinstance(st, Mapping) and {"path", "plane", "params", "planner"} <= set(st):
            key = {k: st[k] for k in ("path", "plane", "params", "planner")}
            combined = st
        else:
            raise InputError(f"not a path study or a repeatability row: {type(st).__name__}")
        rows += _metric_rows(key, combined, "combined", "camera")
        for name, measure in _MEASURES[1:]:
            if isinstance(combined.get(name), Mapping):
                rows += _metric_rows(key, combined[name], "combined", measure)
    columns = ["path", "plane", "params", "planner", "trial", "measure", "metric", "value",
               "sigma", "spread"]
    frame = pd.DataFrame(rows, columns=columns)
    frame["trial"] = frame["trial"].astype(object)
    return frame


def tables_from_frame(frame: pd.DataFrame, measure: str = "camera", *,
                      text: bool = False) -> dict[str, pd.DataFrame]:
    """Tables I–III from a :func:`study_frame`: the combined rows of one ``measure``.

    Parameters
    ----------
    frame : a study frame.
    measure : ``camera``, ``true`` or ``true_absolute``.
    text : a table to print: cells ``"x ± σ"``, rows ``"flexion square"``, columns
        ``"calibrated/paper"`` (for ``to_markdown``/``to_latex``), instead of numbers.

    Returns
    -------
    dict
        ``"I"``, ``"II"``, ``"III"`` → a frame indexed by (plane, path) with columns
        (params, planner, value|sigma) — or, with ``text``, the printable table; a table
        with no rows is left out.
    """
    need = {"measure", "trial", "metric", "plane", "path", "params", "planner", "value",
            "sigma"}
    if not need <= set(frame.columns):
        raise InputError(f"not a study frame: missing {sorted(need - set(frame.columns))}")
    combined = frame[(frame["measure"] == measure) & (frame["trial"] == "combined")]
    out = {}
    for number, (metric, title) in TABLES.items():
        part = combined[combined["metric"] == metric]
        if part.empty:
            continue
        wide = part.pivot_table(index=["plane", "path"], columns=["params", "planner"],
                                values=["value", "sigma"], aggfunc="first")
        wide = wide.reorder_levels([1, 2, 0], axis=1).sort_index(axis=1)
        if text:
            digits = 3 if metric == "start_end" else 2
            cells = {}
            for params, planner in dict.fromkeys((a, b) for a, b, _ in wide.columns):
                v, s = wide[(params, planner, "value")], wide[(params, planner, "sigma")]
                cells[f"{params}/{planner}"] = [
                    "-" if v_ != v_ else (f"{v_:.{digits}f}" if s_ != s_ else
                                          f"{v_:.{digits}f} ± {s_:.{digits}f}")
                    for v_, s_ in zip(v, s, strict=True)]
            import pandas as pd

            wide = pd.DataFrame(cells, index=[f"{a} {b}" for a, b in wide.index])
        wide.attrs["title"] = f"Table {number}: {title}, {measure}"
        out[number] = wide
    return out
