# %% [markdown]
# # spfinger results as pandas DataFrames
#
# A notebook in the percent format (open it in Jupyter with jupytext, VS Code or Spyder,
# or run it as a script: `python docs/examples/dataframes.py`). It calibrates the shipped
# 3-D dataset, looks at the residuals and the parameters as frames, compares with the
# nominal finger, and runs a small repeatability study on the simulated finger to make
# the paper's Table I from one long-form frame. Numbers come from the simulator.

# %%
import pandas as pd

from spfinger.calib.compare import compare_params
from spfinger.calib.datasets import load_dataset
from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.datasets import shipped_dataset
from spfinger.kinematics import nominal_params
from spfinger.sim.truth import default_truth
from spfinger.studies import Backend, run_path_study
from spfinger.study_frames import study_frame, tables_from_frame

pd.set_option("display.width", 120)
nominal = nominal_params()
data = load_dataset(shipped_dataset("static_3d.csv"), limits=nominal.limits)
result = calibrate([data], nominal, CalibrationOptions(folds=0))

# %% [markdown]
# Per-pose residuals (mm): the worst poses first, outliers flagged.

# %%
residuals = result.to_frame()
print(residuals.sort_values("residual_mm", ascending=False)
      [["row", "m1", "m2", "m3", "residual_mm", "outlier"]].head())
print(residuals.groupby("outlier")["residual_mm"].describe())

# %% [markdown]
# The parameters: what the data determined (free), how far each moved against its
# tolerance.

# %%
table = result.params_table()
free = table[table["status"] == "free"]
print(free.assign(z=free["correction"] / free["prior_sigma"])
      .sort_values("z", key=abs, ascending=False)[["value", "sigma", "nominal", "z"]].head(8))

# %% [markdown]
# Nominal against calibrated: the parameters that changed most, in σ.

# %%
cmp = compare_params(nominal, result.params, samples=2000).to_frame()
print(cmp.dropna(subset=["z"]).sort_values("z", key=abs, ascending=False).head(5))
print("fingertip difference over the motor box:", cmp.attrs["tip"]["max_mm"], "mm max")

# %% [markdown]
# A small study on the simulated finger (one trial per planner) and Table I from it.

# %%
truth = default_truth()
studies = [run_path_study(p, "square", "flexion", trials=1, backend=Backend("sim"),
                          truth=truth, planner="paper", dwell_s=0.2)
           for p in (nominal, result.params)]
frame = study_frame(studies)
print(frame[frame["metric"] == "traj_max"])
print(tables_from_frame(frame, text=True)["I"].to_markdown())
