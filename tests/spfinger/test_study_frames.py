"""The studies as one long-form frame, and Tables I-III from it."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.kinematics import InputError
from spfinger.sim.truth import default_truth
from spfinger.studies import Backend, repeatability_tables, run_path_study
from spfinger.study_frames import study_frame, tables_from_frame


@pytest.fixture(scope="module")
def studies():
    truth = default_truth()
    return [run_path_study(truth, "square", "flexion", trials=2, backend=Backend("sim"),
                           truth=truth, planner=planner, dwell_s=0.2)
            for planner in ("paper", "follow")]


def test_study_frame_holds_every_trial_and_the_combined_rows(studies):
    frame = study_frame(studies)
    assert list(frame.columns) == ["path", "plane", "params", "planner", "trial", "measure",
                                   "metric", "value", "sigma", "spread"]
    st = studies[0]
    for k, score in enumerate(st.scores, start=1):
        for measure, key in (("camera", "measured"), ("true", "true")):
            row = frame[(frame["planner"] == "paper") & (frame["trial"] == k)
                        & (frame["measure"] == measure) & (frame["metric"] == "path_max")]
            assert row["value"].item() == pytest.approx(score[key]["path_max_mm"])
    comb = frame[(frame["planner"] == "paper") & (frame["trial"] == "combined")
                 & (frame["measure"] == "camera") & (frame["metric"] == "traj_max")]
    assert comb["value"].item() == pytest.approx(st.combined["traj_max_mm"])
    assert comb["sigma"].item() == pytest.approx(st.combined["traj_max_sigma_mm"])
    assert comb["spread"].item() == pytest.approx(st.combined["traj_max_spread_mm"])
    # 2 planners × (2 trials + combined) × 3 measures × 3 metrics
    assert len(frame) == 2 * 3 * 3 * 3
    assert st.to_frame().equals(frame[frame["planner"] == "paper"].reset_index(drop=True))


def test_tables_from_the_frame_match_the_text_tables(studies):
    frame = study_frame(studies)
    tables = tables_from_frame(frame)
    assert set(tables) == {"I", "II", "III"}
    t1 = tables["I"]
    for st in studies:
        v = t1.loc[("flexion", "square"), (st.params_label, st.planner, "value")]
        assert v == pytest.approx(st.combined["traj_max_mm"])
    # the text form: the same numbers as the CLI's tables print
    text = tables_from_frame(frame, text=True)
    cell = text["II"].loc["flexion square", "nominal/follow"]
    c = studies[1].combined
    assert cell == f"{c['path_max_mm']:.2f} ± {c['path_max_sigma_mm']:.2f}"
    assert cell.split(" ±")[0] in repeatability_tables([s.combined for s in studies],
                                                       ["paper", "follow"])
    md = text["I"].to_markdown()
    assert "flexion" in md and "±" in md
    assert "\\begin{tabular}" in text["III"].to_latex()
    true = tables_from_frame(frame, "true")["I"]
    assert np.isfinite(true.to_numpy(dtype=float)).all()


def test_repeatability_rows_and_bad_input(studies):
    rows = [{**s.combined, "alignment": s.alignment} for s in studies]
    frame = study_frame(rows)
    assert set(frame["trial"]) == {"combined"}
    assert set(frame["measure"]) == {"camera", "true", "true_absolute"}
    with pytest.raises(InputError, match="not a path study"):
        study_frame([{"path": "square"}])
    with pytest.raises(InputError, match="not a study frame"):
        tables_from_frame(frame.drop(columns=["metric"]))


def test_the_docs_notebook_example_runs(capsys):
    """docs/examples/dataframes.py, run as a script: it must keep working as the API grows."""
    import runpy
    from pathlib import Path

    example = Path(__file__).resolve().parents[2] / "docs" / "examples" / "dataframes.py"
    runpy.run_path(str(example), run_name="__main__")
    out = capsys.readouterr().out
    assert "| flexion square |" in out and "calibrated/paper" in out
