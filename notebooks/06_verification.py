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
# # 6. Verification, falsification and a counterexample
#
# The batch verifier (`eabs_jax.verify`, `studies.verify`, the engine of `eabs verify`) states
# the paper's claims as requirements R1-R7 on signals, each with a **signed robustness
# margin** computed in JAX from one closed-loop run (margin > 0: holds by that much;
# margin <= 0: violated; NaN on an applicable requirement counts as a violation):
#
# * it computes the margins of every run of a study (plus each run's fault-free twin) and
#   bounds each violation probability (one-sided Clopper-Pearson);
# * it searches for worse cases: random samples versus projected gradient descent on a margin
#   w.r.t. the continuous scenario parameters (the margins are differentiable);
# * every violation becomes a **counterexample** TOML that replays with the validating
#   `simulate()` and reproduces the margin;
# * the LMI certificate of notebook 2 is re-checked for *perturbed* parameters with the
#   synthesised `P`, `eps` and gains held fixed.
#
# With `EABS_NB_SMALL=1`: 4 runs of 4 s from low speed (so that the runs stop), one gradient
# start of 2 steps; otherwise 32 runs and 2 starts x 4 steps. (4 runs is one lane of the
# study's `lane_width = 4`, the width the 2 random falsification runs are padded to: the study
# runs and the random runs are then one compiled batch.)

# %%
import json
import os
import tomllib
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import Image, display

from eabs_jax import make_params
from eabs_jax.verify import DESCRIPTIONS, NAMES, UNITS, Bounds
from eabs_jax.verify.batch_certificate import batch_certificate, boundary_1d
from synthesis.vertex_data import observer_lmi, scaling_of, theta_of_model
from studies.montecarlo.study import load_study
from studies.notebook_io import output_dir, small_run
from studies.verify.requirements_file import parse_requirements
from studies.verify.counterexample import replay
from synthesis.region import observer_region
from synthesis.scaling import scaled_model
from synthesis.theorem1 import solve_theorem1
from synthesis.theorem2 import solve_theorem2

_backend = plt.get_backend()
from studies.verify.run import run_verify  # noqa: E402 (its plots select Agg)

plt.switch_backend(_backend)

SMALL = small_run()
OUT = output_dir("eabs_nb06_")
N_RUNS, STARTS, STEPS, N_CERT = (4, 1, 2, 2000) if SMALL else (32, 2, 4, 100_000)
#: Compiled JAX computations intermittently never complete on the CPU backend of jax 0.10 on
#: the 2-core development machine (every worker thread idle, the caller waiting in
#: `block_until_ready`; seen with and without async dispatch and multi-threaded Eigen, also
#: outside the certificate code); so the certificate section runs only at full size or with
#: EABS_NB_CERT=1.
RUN_CERT = (not SMALL) or os.environ.get("EABS_NB_CERT", "") == "1"
print(f"SMALL={SMALL}, outputs -> {OUT}")

# %% [markdown]
# ## The requirements
#
# Defaults of `Bounds` (each can be set in a requirements TOML,
# `studies/examples/requirements.toml`). R2 is the paper's detection claim (within 0.5 s),
# R3 its isolation claim (Fig. 5-6), R4 "the estimates follow the faults" (Fig. 7-8).

# %%
bounds = Bounds()
pd.DataFrame({"meaning": DESCRIPTIONS, "margin unit": UNITS}).loc[list(NAMES)]

# %%
pd.Series(bounds._asdict(), name="default bound")

# %% [markdown]
# ## A study and a requirements file
#
# The study is an ordinary Monte-Carlo TOML (notebook 4): here short stops from 15-20 m/s
# (the twin runs must stop within the horizon for R6), faults on both channels, the reported
# runway equal to the true one. The requirements file enables everything and asks for
# gradient falsification of R4 (the estimation-error requirement).

# %%
study_path = OUT / "verify_study.toml"
study_path.write_text(f"""
[study]
loop = "paper"    # the paper's loop and gains (the default is the runway-robust design)
name = "notebook: verification"
seed = 0
n = {N_RUNS}
t_final = 4.0
dt = 1e-3
window = 0.5
eval_start = 1.0
lane_width = 4

[loop]
factorization = "paper"
scheme = "estimate"

[gains]
design = "theorem2"

[sample]
mass = {{ dist = "uniform", low = 4500.0, high = 5500.0 }}
v0 = {{ dist = "uniform", low = 15.0, high = 20.0 }}
target = 0.1
noise_scale = {{ dist = "uniform", low = 0.5, high = 1.5 }}

[runway]
true = "dry"
reported = "dry"

[faults.sensor]
kind = ["none", "bias", "oscillation"]
onset = {{ dist = "uniform", low = 1.2, high = 1.6 }}
frequency = {{ dist = "uniform", low = 0.5, high = 1.0 }}
[faults.sensor.magnitude]
bias = {{ dist = "uniform", low = 4.0, high = 10.0 }}
oscillation = {{ dist = "uniform", low = 4.0, high = 10.0 }}

[faults.actuator]
kind = ["none", "pulse"]
onset = {{ dist = "uniform", low = 1.2, high = 1.6 }}
duration = {{ dist = "uniform", low = 0.8, high = 1.2 }}
[faults.actuator.magnitude]
pulse = {{ dist = "uniform", low = -10.0, high = -4.0 }}

[thresholds]
mode = "sup"
margin = 1.5
calibration_runs = 8
""")
requirements = parse_requirements(tomllib.loads(f"""
[verify]
falsify = ["R4"]
starts = {STARTS}
steps = {STEPS}
counterexamples = 1
lane_width = 4
"""))
study = load_study(study_path)
print(study.name, "| runs:", study.n, "| enabled:", requirements.enabled)

# %% [markdown]
# ## A seeded defect
#
# To see a counterexample on purpose, the run below divides the calibrated detection
# thresholds by 4 (`threshold_scale = 0.25`, what `eabs verify --threshold-scale 0.25`
# does): a threshold that low must produce false alarms in fault-free runs (R1) and alarms on
# the wrong channel (R3). The verifier reports each requirement's violations, worst margin and
# the Clopper-Pearson bound on its violation probability, writes the worst violations as
# counterexamples and replays each one with `simulate()`.

# %%
report = run_verify(study, str(study_path), requirements, OUT / "verify_defect",
                    threshold_scale=0.25, progress=True)
verdict = pd.DataFrame(report["requirements"]).T[
    ["applicable", "violations", "worst_margin", "unit", "violation_upper_bound", "holds"]]
verdict

# %% [markdown]
# Falsification of R4, with the same number of extra simulations for each method: the worst
# margin over the study's runs, after as many random samples, and after projected Adam steps
# from the worst runs (a gradient step costs one simulation, forward and reverse).

# %%
pd.DataFrame(report["falsification"]).T[["initial_worst", "budget", "random_worst",
                                         "gradient_worst", "gradient_seconds"]]

# %% [markdown]
# ## The counterexample
#
# A counterexample file holds everything one run needs: the study file (gains, loop options,
# horizon), every sampled value as an exact float repr, the noise key, the thresholds, the
# seeded defect and the margin found. `replay` re-simulates it with the validating
# `eabs_jax.closed_loop.simulate` (the faulty run and its fault-free twin) and recomputes the
# margins.

# %%
ce = next(c for c in report["counterexamples"] if c["requirement"] == "R1")
print(Path(ce["file"]).read_text())

# %%
rep = replay(ce["file"])
print(f"{rep.requirement}: stored margin {rep.stored_margin:.12g}, replayed {rep.margin:.12g}, "
      f"agrees: {rep.agrees}")
print(pd.Series(rep.margins, index=NAMES, name="all margins of the replayed run"))
# the key output: the seeded defect is found (R1 violated) and its counterexample replays
assert not report["requirements"]["R1"]["holds"]
assert rep.requirement == "R1" and rep.agrees and rep.margin <= 0
display(Image(filename=ce["png"]))

# %%
if not SMALL:
    # the same study without the defect: the verdict of the design as synthesised
    nominal = run_verify(study, str(study_path), requirements, OUT / "verify_nominal",
                         progress=False)
    display(pd.DataFrame(nominal["requirements"]).T[
        ["applicable", "violations", "worst_margin", "violation_upper_bound", "holds"]])

# %% [markdown]
# ## Certificate robustness
#
# The LMI certificates of Theorems 1 and 2 (notebook 2) hold for the parameters they were
# synthesised for. `eabs_jax.verify.batch_certificate` rebuilds the vertex matrices in JAX for
# *perturbed* parameters, keeps `P`, `eps` and the gains fixed, and re-evaluates the unreduced
# bounded-real LMIs (and the pole disk) at every vertex, `vmap`-ped over parameter samples.
# A one-parameter sweep finds where the certificate is lost (here the clamp stiffness `c_b`),
# and a random batch checks joint perturbations.
#
# (Skipped with `EABS_NB_SMALL=1` unless `EABS_NB_CERT=1`: see `RUN_CERT` at the top.)

# %%
if RUN_CERT:
    p = make_params()
    M = scaled_model(p, "paper")
    region = observer_region(M)
    lmis = [observer_lmi(M, solve_theorem1(M, region=region), "theorem1"),
            observer_lmi(M, solve_theorem2(M, rho=1.0, region=region), "theorem2")]
    sc, theta0 = scaling_of(M), theta_of_model(M)
    sweep = boundary_1d(lmis, p, sc, "paper", theta0, "c_b", np.geomspace(5e6, 5e8, 41))
    print(f"c_b nominal {sweep['nominal']:.3g} N/m; certificate lost below "
          f"{sweep['lower_boundary']} and above {sweep['upper_boundary']} N/m")
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.semilogx(sweep["grid"], sweep["max_eig"], "o-", ms=3)
    ax.axhline(0.0, color="r", lw=0.8)
    ax.axvline(sweep["nominal"], color="k", ls="--", lw=0.8)
    ax.set_xlabel("c_b (N/m)")
    ax.set_ylabel("largest LMI eigenvalue")
    fig.tight_layout()
    fig.savefig(OUT / "certificate_c_b.png", dpi=100)
    if plt.get_backend().lower() == "agg":
        plt.close(fig)
    else:
        plt.show()


# %%
if RUN_CERT:
    rng = np.random.default_rng(0)
    values = {name: float(getattr(p, name)) * rng.uniform(0.8, 1.2, N_CERT)
              for name in ("m", "J_w", "k_b", "c_b")}
    values["nominal.D"] = float(p.nominal.D) * rng.uniform(0.8, 1.2, N_CERT)
    bc = batch_certificate(lmis, p, sc, "paper", values, theta0)
    print(f"{N_CERT} samples (m, J_w, k_b, c_b, D within +-20 %): certificate holds on "
          f"{int(bc.holds.sum())} (Cholesky verdict); "
          f"{bc.seconds:.2f} s after {bc.compile_seconds:.1f} s of compilation")
