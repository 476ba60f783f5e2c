# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 4. A Monte-Carlo study and its Parquet results
#
# The paper shows three hand-picked runs. A Monte-Carlo study asks how often the isolation of
# (17) is right over a *distribution* of landings: masses, initial speeds, runway curves
# (true curve perturbed around the reported preset), fault kinds, onsets and magnitudes,
# noise and disturbance levels. The engine (`eabs_jax.batch`) draws run `i` from
# `fold_in(PRNGKey(seed), i)`, runs chunks of runs as `vmap`-ped closed loops (sharded over
# the local devices) and writes one Parquet part per chunk; the driver
# (`studies.montecarlo.run_study`, the engine of `eabs montecarlo`) calibrates the thresholds
# on fault-free runs of the same distribution first, then merges the parts into
# `runs.parquet` and writes `summary.json` (rates with Clopper-Pearson intervals), `meta.json`,
# `thresholds.json` and plots.
#
# Here a small study is written to a temporary directory: 16 runs of 3 s on a dry runway
# with `EABS_NB_SMALL=1`, otherwise 400 runs of 6 s on dry and wet runways. The horizons are
# shorter than a full stop, so `stopping_distance` is NaN (`status_name = not_stopped`).

# %%
import json
import tomllib

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import Image, display

from studies.montecarlo import RunOptions, parse_study, run_study
from studies.notebook_io import output_dir, small_run

SMALL = small_run()
OUT = output_dir("eabs_nb04_")
N_RUNS, T_FINAL, N_CAL = (16, 3.0, 8) if SMALL else (400, 6.0, 64)
RUNWAYS = '"dry"' if SMALL else '["dry", "wet"]'
STUDY_DIR = OUT / "mc_study"
print(f"SMALL={SMALL}, study -> {STUDY_DIR}")

# %% [markdown]
# ## The study file
#
# The same TOML as `eabs montecarlo --config` (every key is documented in
# `studies/examples/study.toml`). Gains are synthesised in-process here
# (`[gains] design = "theorem2"`, one design per reported preset); a real study would load
# certified files written by `eabs synth`. Faults start after the brake-application transient
# (`eval_start`) so that detection delays are measured from a settled loop.
#
# The true runway curve is the reported preset here. `studies/examples/study.toml` also
# perturbs the true curve around the reported one (`[runway] B_scale`, `D_scale`): that is a
# stress test of the method, not of the engine. The observers and the feed-forward use the
# reported curve, so a true peak friction `D` a few per cent below the reported one already
# raises the slip well above `lambda*` and J1 far above its fault-free level, and a larger
# deficit locks the wheel (docs/method.md section 4 calls this a known limit, to be measured).

# %%
STUDY_TOML = f"""
[study]
loop = "paper"    # the paper's loop and gains (the default, "robust": studies/examples/robust.toml)
name = "notebook: small dry study"
seed = 0
n = {N_RUNS}
t_final = {T_FINAL}
dt = 1e-3
window = 0.5
eval_start = 1.0
lane_width = 8
chunk_size = 16

[loop]
factorization = "paper"
scheme = "estimate"

[gains]
design = "theorem2"

[sample]
mass = {{ dist = "uniform", low = 4500.0, high = 5500.0 }}
v0 = {{ dist = "uniform", low = 55.0, high = 72.0 }}
target = 0.1
noise_scale = {{ dist = "uniform", low = 0.5, high = 1.5 }}
disturbance_scale = {{ dist = "normal", mean = 1.0, std = 0.2, low = 0.5, high = 1.5 }}

[runway]
true = {RUNWAYS}
reported = "true_preset"

[faults.sensor]
kind = {{ dist = "choice", values = ["none", "bias", "oscillation"], weights = [2, 1, 1] }}
onset = {{ dist = "uniform", low = 1.5, high = 2.0 }}
frequency = 0.5
magnitude = {{ dist = "uniform", low = 4.0, high = 10.0 }}

[faults.actuator]
kind = {{ dist = "choice", values = ["none", "pulse"], weights = [1, 1] }}
onset = {{ dist = "uniform", low = 1.5, high = 2.0 }}
duration = 1.0
magnitude = {{ dist = "uniform", low = -10.0, high = -4.0 }}

[thresholds]
mode = "sup"
margin = 1.5
calibration_runs = {N_CAL}
"""
study = parse_study(tomllib.loads(STUDY_TOML))
print(study.name, "| runs:", study.n, "| steps per run:", study.n_steps,
      "| reported presets:", study.reported_presets)

# %% [markdown]
# ## Running it
#
# `run_study` is resumable (`RunOptions(resume=True)` recomputes only the runs whose chunk is
# not recorded in the manifest) and splits the run index space over processes
# (`process_index`, `process_count`); rows are a pure function of (study, seed, run index),
# whatever the chunk size or the number of processes.

# %%
report = run_study(study, RunOptions(out=STUDY_DIR, progress=False))
print(f"{report.runs_done} runs in {report.wall_s:.1f} s (chunks of {report.chunk_size}); "
      f"thresholds J1_th = {report.thresholds[0]:.4g}, J2_th = {report.thresholds[1]:.4g}")
print(sorted(p.name for p in STUDY_DIR.iterdir()))
print("parts:", sorted(str(p.relative_to(STUDY_DIR)) for p in (STUDY_DIR / "parts").rglob("*")
                       if p.is_file()))

# %% [markdown]
# ## Reading the results with pandas
#
# `runs.parquet` has one row per run: every sampled parameter (`mass`, `v0`, `runway_*`,
# `sensor_kind`, `sensor_onset`, ...), every `RunMetrics` field (`sensor_alarm`,
# `sensor_detect_delay`, `fs_rms_error`, `peak_J1`, `max_slip_after_1s`, `lockup`,
# `stopping_distance`, `status`, ...) and the derived isolation outcome: `truth` (which
# channels carry a fault) and `isolation` (which J fired), both in none/sensor/actuator/both.

# %%
df = pd.read_parquet(STUDY_DIR / "runs.parquet")
print(df.shape)
print(list(df.columns))
df[["run_index", "runway", "mass", "v0", "sensor_kind", "actuator_kind", "truth", "isolation",
    "sensor_detect_delay", "actuator_detect_delay", "max_slip_after_1s", "status_name"]].head(8)

# %% [markdown]
# The isolation confusion matrix (rows: truth, columns: which J fired) and the accuracy:

# %%
confusion = pd.crosstab(df["truth"], df["isolation"])
print(f"isolation accuracy: {df['isolation_correct'].mean():.3f} over {len(df)} runs")
confusion

# %% [markdown]
# Detection delays per fault kind (NaN: not detected), and false alarms on the channel without
# a fault:

# %%
delays = pd.concat([
    df[df["sensor_kind"] != "none"].groupby("sensor_kind")["sensor_detect_delay"].describe(),
    df[df["actuator_kind"] != "none"].groupby("actuator_kind")["actuator_detect_delay"].describe(),
])
delays

# %%
pd.DataFrame({
    "J1 false alarm (no sensor fault)": [df.loc[df["sensor_kind"] == "none", "sensor_alarm"].mean()],
    "J2 false alarm (no actuator fault)": [df.loc[df["actuator_kind"] == "none",
                                                  "actuator_alarm"].mean()],
    "lock-up rate": [df["lockup"].mean()],
})

# %% [markdown]
# ## `summary.json`
#
# The same numbers with 95 % intervals (Clopper-Pearson for rates, order statistics for
# quantiles), per runway too. With this few runs the intervals are wide: that is the point of
# reporting them.

# %%
summary = json.loads((STUDY_DIR / "summary.json").read_text())
for key in ("n_runs", "status_counts", "false_alarm_rate", "missed_detection_rate"):
    print(f"{key}: {summary[key]}")
print("isolation accuracy:", summary["isolation"]["accuracy"])
print("by runway:", {k: v["isolation_accuracy"] for k, v in summary["by_runway"].items()})

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
for kind, sub in df.groupby("truth"):
    ax.scatter(sub["peak_J1"], sub["peak_J2"], s=14, label=kind)
ax.axvline(report.thresholds[0], color="k", ls="--", lw=0.8)
ax.axhline(report.thresholds[1], color="k", ls="--", lw=0.8)
ax.set_xscale("log")
ax.set_yscale("log")
ax.set_xlabel("peak J1")
ax.set_ylabel("peak J2")
ax.legend(title="truth", fontsize=8)
fig.tight_layout()
fig.savefig(OUT / "peaks_by_truth.png", dpi=100)
if plt.get_backend().lower() == "agg":
    plt.close(fig)
else:
    plt.show()

# %% [markdown]
# The driver's own plots (also written by `eabs montecarlo`):

# %%
for name in summary["plots"]:
    display(Image(filename=str(STUDY_DIR / name)))
