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
# # 5. Gradient-based tuning through the simulation
#
# The whole closed loop is written in `jax.numpy` over `lax.scan`, so any smooth function of a
# batch of runs can be differentiated with respect to the traced inputs: here the detection
# thresholds `J1_th, J2_th` and the window `t*` of the evaluation function (17),
# `J(r)(t) = (int_{t-t*}^t r^T r)^(1/2)` (the ring-buffer window interpolates its oldest
# sample, which makes J differentiable in `t*`).
#
# Alarms (`J >= J_th`) are step functions, so the study loss uses a smooth surrogate
# (`eabs_jax.tuning.losses`): with `z = (J - J_th)/J_th` and a soft running maximum
# `M(t) = tau log sum_{s <= t} exp(z(s)/tau)` over a region, "the region has alarmed by t" is
# `sigmoid(M(t)/T)`. The false-alarm probability is its end value on the fault-free part, the
# isolation error its end value while only the *other* fault is present, the missed detection
# `1 -` its end value over the own fault, and the delay the time integral of `1 - sigmoid(M/T)`
# there. Each term depends on the peak of J only (a survival model `1 - exp(-int h dt)` adds up
# small per-step probabilities over thousands of steps and saturates), and tends to the exact
# indicator as `T, tau -> 0`; the exact terms are reported beside it at every iteration, and
# the tuner returns the iterate with the lowest exact objective on the training batch.
#
# With `EABS_NB_SMALL=1`: 4 runs of 1.8 s and 4 Adam steps; otherwise 16 runs of 3 s and
# 25 steps.

# %%
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from eabs_jax import make_params
from eabs_jax.closed_loop import LoopConfig
from eabs_jax.tuning import (LossWeights, SurrogateConfig, TuneParams, sample_scenarios,
                             stack_scenarios, tune_evaluation)
from eabs_jax.tuning.optimize import make_objective
from studies.notebook_io import output_dir, small_run
from synthesis import design_gains

SMALL = small_run()
OUT = output_dir("eabs_nb05_")
N_RUNS, N_STEPS, STEPS = (4, 1800, 4) if SMALL else (16, 3000, 25)
DT, START, WINDOW_MAX = 1e-3, 0.5, 0.4     # s: step, evaluation start, largest t*
print(f"SMALL={SMALL}: {N_RUNS} runs of {N_STEPS * DT:g} s, {STEPS} Adam steps; figures -> {OUT}")

# %% [markdown]
# ## The batch
#
# `sample_scenarios` cycles fault-free / sensor bias / actuator pulse / both, with random
# onsets, signs and sizes (seeded); each run has its own noise key. The batch is fixed during
# the optimisation (common random numbers), so the loss is a deterministic function of the
# tuning variables.

# %%
p = make_params()
gains = design_gains(p, "paper", design="theorem2", polytope=None).gains
scenarios = stack_scenarios(sample_scenarios(0, N_RUNS, N_STEPS * DT, onset=(0.9, 1.1)))
keys = jax.random.split(jax.random.PRNGKey(3), N_RUNS)
config = LoopConfig(window_capacity=int(WINDOW_MAX / DT) + 2)
pd.DataFrame({"sensor kind": np.asarray(scenarios.sensor.kind),
              "sensor onset": np.asarray(scenarios.sensor.onset),
              "sensor magnitude": np.asarray(scenarios.sensor.magnitude),
              "actuator kind": np.asarray(scenarios.actuator.kind),
              "actuator onset": np.asarray(scenarios.actuator.onset),
              "actuator magnitude": np.asarray(scenarios.actuator.magnitude)})

# %% [markdown]
# ## The objective
#
# `make_objective` returns `objective(tp) -> (loss, (surrogate terms, exact terms))` for
# `tp = TuneParams(log [J1_th, J2_th], log t*)` (log space keeps the thresholds and the window
# positive). Weights: false alarms, isolation errors and missed detections count 1 each, the
# delay 1 per second. The start point: thresholds of 1.0 and 0.8 and a 0.25 s window. With a
# temperature of 0.2 the surrogate already penalises J coming within ~20 % of a threshold, so
# its false-alarm and isolation terms are positive where the exact ones are still 0; the
# temperature is annealed geometrically to 0.05 over the iterations.

# %%
weights = LossWeights()
surrogate = SurrogateConfig(temperature=0.2, max_temperature=0.02, temperature_final=0.05)
objective = make_objective(p, gains, scenarios, keys, DT, N_STEPS, config, START, WINDOW_MAX,
                           weights, surrogate)
tp0 = TuneParams(jnp.log(jnp.array([1.0, 0.8])), jnp.log(jnp.asarray(0.25)))

# %% [markdown]
# ## The gradient is the gradient
#
# Reverse mode through `simulate_jit` (its `lax.scan`) against a central finite difference of
# the same loss, for `log J1_th` (float64, step 1e-5):

# %%
loss_fn = jax.jit(lambda tp: objective(tp)[0])
grad_fn = jax.jit(jax.grad(lambda tp: objective(tp)[0]))
g = grad_fn(tp0)
h = 1e-5
shift = jnp.array([h, 0.0])
fd = (loss_fn(tp0._replace(log_thresholds=tp0.log_thresholds + shift))
      - loss_fn(tp0._replace(log_thresholds=tp0.log_thresholds - shift))) / (2 * h)
print(f"d loss / d log J1_th: reverse mode {float(g.log_thresholds[0]):.8g}, "
      f"central difference {float(fd):.8g}")
print(f"d loss / d log J2_th = {float(g.log_thresholds[1]):.6g}, "
      f"d loss / d log t* = {float(g.log_window):.6g}")

# %% [markdown]
# ## Adam on the thresholds and the window
#
# `tune_evaluation` runs `optax.adam` on `tp` and returns the iterate with the lowest exact
# objective on this (training) batch; every row of the history has the surrogate and the exact
# terms.

# %%
result = tune_evaluation(objective, tp0, steps=STEPS, learning_rate=0.1, log=print)
best, history = result.params, result.history

# %%
hist = pd.DataFrame([{"iter": r["iter"], "loss": r["loss"], "J1_th": r["thresholds"][0],
                      "J2_th": r["thresholds"][1], "t*": r["window"],
                      **{f"exact {k}": v for k, v in r["exact"].items()
                         if k in ("false_alarm", "isolation", "missed", "delay")}}
                     for r in history]).set_index("iter")
hist

# %%
fig, axes = plt.subplots(1, 3, figsize=(12, 3))
axes[0].plot(hist.index, hist["loss"], "o-")
axes[0].set_ylabel("surrogate loss")
axes[1].plot(hist.index, hist["J1_th"], "o-", label="J1_th")
axes[1].plot(hist.index, hist["J2_th"], "o-", label="J2_th")
axes[1].plot(hist.index, hist["t*"], "o-", label="t* (s)")
axes[1].legend(fontsize=8)
for k in ("false_alarm", "isolation", "missed", "delay"):
    axes[2].plot(hist.index, hist[f"exact {k}"], "o-", label=k)
axes[2].legend(fontsize=8)
axes[2].set_ylabel("exact terms")
for ax in axes:
    ax.set_xlabel("Adam iteration")
fig.tight_layout()
fig.savefig(OUT / "tuning_history.png", dpi=100)
if plt.get_backend().lower() == "agg":
    plt.close(fig)
else:
    plt.show()

# %%
start, final = history[0], history[result.selected]
print(f"start: thresholds {np.round(start['thresholds'], 4)}, t* {start['window']:.3f} s, "
      f"loss {start['loss']:.4f}")
print(f"selected (iteration {result.selected}, lowest exact objective): thresholds "
      f"{np.round(np.exp(np.asarray(best.log_thresholds)), 4)}, "
      f"t* {float(np.exp(best.log_window)):.3f} s, loss {final['loss']:.4f}, exact "
      f"{final['exact_loss']:.4f} (start {start['exact_loss']:.4f})")
pd.DataFrame({"start (surrogate)": start["surrogate"], "start (exact)": start["exact"],
              "selected (surrogate)": final["surrogate"], "selected (exact)": final["exact"]})

# %% [markdown]
# The exact terms are what a Monte-Carlo study (notebook 4) would measure; the surrogate is
# only the means of getting a gradient. On a batch this small the exact rates move in steps of
# 1/N: tune on a large batch and check the tuned thresholds on a *fresh* study (new seed)
# before trusting them, since thresholds tuned on one batch are fitted to its noise.

# %% [markdown]
# ## Guarding the false-alarm rate
#
# A weight on false alarms trades them against misses, and a small training batch does not see
# the tail of the fault-free peaks: thresholds tuned down to catch small faults then alarm on a
# fresh seed (`studies/tuning/RESULTS.md`, Run C). `eabs tune` therefore takes the false-alarm
# rate as a constraint: with `[guard] fa_guard = 1.05`, a fault-free calibration set of its own
# seed (`runs`, forward only) gives per-channel floors `max(peak) x fa_guard` at the current
# t*, and `tune_evaluation(..., floors=floors)` projects every iterate onto `J_th >= floor`
# (`project_thresholds`, in log space) after each Adam step, recomputing the floor whenever t*
# moves (Run E).
