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
# # 3. The paper's experiment (section V), scenario by scenario
#
# Landing roll from `v(0) = 72 m/s`, `w(0) = 240 rad/s` on a dry runway (docs/method.md section 6), with the
# whole closed loop of the paper: the nonlinear plant, Observer 1 (14)-(15) and Observer 2
# (22) on *unmatched* premises (their own estimates and the reported runway), the
# fault-tolerant tracking controller (27)-(28) and the windowed residual evaluation (17):
#
# * **(a)** actuator fault only: a current deficit `f_a = -8 A` on 4-6 s;
# * **(b)** sensor fault only: an oscillating wheel-speed fault `f_s = 8 sin(2 pi 0.5 t)`
#   rad/s from 3 s to the end;
# * **(c)** both.
#
# The paper's claims: J1 fires only when a sensor fault is present and J2 only when an actuator
# fault is present (Fig. 5-6), the estimates follow the faults (Fig. 7-8), the speeds track
# under both faults (Fig. 9), and the membership mismatch stays small (Fig. 4).
#
# Thresholds are `sup` of J over fault-free runs with other noise seeds, times a margin of 1.5
# (`studies.reproduce.run_reproduction`, the engine of `eabs reproduce`). Each scenario runs
# with fault compensation (`ftc`) and without it (the same law with `fa_hat = 0` and the raw
# measurement). The horizon is the paper's 14 s. With `EABS_NB_SMALL=1`: 4 calibration runs
# and the `estimate` isolation scheme only (the configuration of the test suite's closed-loop
# reproduction, so from the suite this notebook loads its compiled programs from the
# compilation cache); otherwise 8 runs and both schemes.

# %%
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import Image, display

from eabs_jax import make_params
from eabs_jax.closed_loop import paper_scenarios
from eabs_jax.faults import fault_signal
from studies.notebook_io import output_dir, save, small_run
from synthesis import design_gains
from studies.reproduce import SCENARIO_FAULTS, ReproduceOptions, run_reproduction

_backend = plt.get_backend()
from studies.figures import SCENARIO_TITLES, reproduction_figures  # noqa: E402 (selects Agg)

plt.switch_backend(_backend)

SMALL = small_run()
OUT = output_dir("eabs_nb03_")
T_FINAL = 14.0
OPTIONS = ReproduceOptions(t_final=T_FINAL, calibration_runs=4 if SMALL else 8,
                           schemes=("estimate",) if SMALL else ("estimate", "paper"))


p = make_params()
print(f"SMALL={SMALL}, figures -> {OUT}\n{OPTIONS}")

# %% [markdown]
# ## The faults
#
# `paper_scenarios(horizon)` builds the three scenarios (plus the fault-free run) as traced
# `Scenario` pytrees: fault profiles from the fault library (`pulse`, `oscillation`), the slip
# target `lambda* = 0.1` and the noise levels.

# %%
scenarios = paper_scenarios(T_FINAL)
t = jnp.linspace(0.0, T_FINAL, 1601)
fig, axes = plt.subplots(1, 3, figsize=(12, 2.6), sharey=True)
for ax, (name, title) in zip(axes, SCENARIO_TITLES.items()):
    sc = scenarios[name]
    ax.plot(t, fault_signal(sc.sensor, t), label="f_s (rad/s)")
    ax.plot(t, fault_signal(sc.actuator, t), label="f_a (A)")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("t (s)")
axes[0].legend(fontsize=8)
save(fig, OUT / "faults.png")

# %% [markdown]
# ## Gains and the runs
#
# Gains from `design_gains` (paper factorisation, Theorem 3 two-step design; notebook 2).
# `run_reproduction` calibrates the thresholds per isolation scheme, then runs every scenario
# with and without FTC, recording every 10th step (as `eabs reproduce` does; enough for the
# 0.5 Hz slip oscillation).

# %%
gains = design_gains(p, OPTIONS.factorization, design=OPTIONS.design,
                     fa_update=OPTIONS.fa_update, polytope=None).gains
result = run_reproduction(p, gains, OPTIONS, record=10)
summary, traces = result["summary"], result["traces"]
for scheme, th in summary["thresholds"].items():
    print(f"scheme {scheme}: J1_th = {th['J1_th']:.4g}, J2_th = {th['J2_th']:.4g} "
          f"(sup of {len(th['fault_free_peaks'])} fault-free runs x {OPTIONS.margin})")

# %%
rows = []
for name, per_scheme in summary["scenarios"].items():
    for scheme, entry in per_scheme.items():
        for ftc, s in entry.items():
            rows.append({"scenario": name, "scheme": scheme, "ftc": ftc,
                         "J1 fired": s["sensor_alarm"], "J2 fired": s["actuator_alarm"],
                         "J1 delay (s)": s["sensor_detect_time"],
                         "J2 delay (s)": s["actuator_detect_time"],
                         "fs rel. RMS": s["fs_rms_error"], "fa rel. RMS": s["fa_rms_error"],
                         "max slip": s["max_slip_after_1s"], "lock-up": s["lockup"],
                         "stop (m)": s["stopping_distance"]})
table = pd.DataFrame(rows).set_index(["scenario", "scheme", "ftc"])
table

# %% [markdown]
# `paper_claims`: on the FTC runs of each scheme, J1 fires exactly in the scenarios with a
# sensor fault, J2 exactly in those with an actuator fault, each within 0.5 s of its onset.

# %%
print(summary["checks"])
# the key output: the estimate scheme isolates as in the paper, alarm by alarm
assert summary["checks"]["estimate"]["isolation_as_paper"]
for name, faults in SCENARIO_FAULTS.items():
    s = summary["scenarios"][name]["estimate"]["ftc"]
    assert (s["sensor_alarm"], s["actuator_alarm"]) == ("sensor" in faults,
                                                        "actuator" in faults), name


# %% [markdown]
# ## Scenario by scenario
#
# For one scenario (FTC on, `estimate` scheme): the evaluation functions J1, J2 of (17) with
# their thresholds (Fig. 5-6), the fault estimates of Observer 2 against the true faults
# (Fig. 7-8), and the speeds `v`, `w R` with the reference `w_r R` (Fig. 9).

# %%
def show_scenario(name, scheme="estimate"):
    th = summary["thresholds"][scheme]
    tr, raw = traces[(scheme, name, True)], traces[(scheme, name, False)]
    on = np.asarray(tr.active, bool)
    fig, axes = plt.subplots(2, 2, figsize=(11, 5.5), sharex=True)
    for c, key in ((0, "J1_th"), (1, "J2_th")):
        axes[0, 0].plot(tr.t, tr.J[:, c], f"C{c}", label=f"J{c + 1}")
        axes[0, 0].axhline(th[key], color=f"C{c}", ls="--", lw=0.8)
    axes[0, 0].set_yscale("log")
    axes[0, 0].set_ylabel("J (dashed: thresholds)")
    axes[0, 0].legend(fontsize=8)
    axes[0, 1].plot(tr.t, tr.fs, "k", lw=1.2, label="f_s")
    axes[0, 1].plot(tr.t, tr.xcheck2[:, 4], "C0--", label="f_s hat")
    axes[0, 1].plot(tr.t, tr.fa, "grey", lw=1.2, label="f_a")
    axes[0, 1].plot(tr.t, tr.fa_hat[:, 0], "C1--", label="f_a hat")
    axes[0, 1].legend(fontsize=8, ncol=2)
    axes[0, 1].set_ylabel("faults (rad/s, A)")
    for trace, style, label in ((tr, "-", "FTC"), (raw, ":", "no FTC")):
        act = np.asarray(trace.active, bool)
        axes[1, 0].plot(trace.t[act], trace.x[act, 0], "C0" + style, label=f"v ({label})")
        axes[1, 0].plot(trace.t[act], trace.x[act, 1] * p.R, "C1" + style,
                        label=f"w R ({label})")
        slip = 1.0 - trace.x[act, 1] * p.R / trace.x[act, 0]
        axes[1, 1].plot(trace.t[act], slip, "C2" + style, label=label)
    axes[1, 0].plot(tr.t[on], tr.x_r[on, 1] * p.R, "k--", lw=0.7, label="w_r R")
    axes[1, 0].set_ylabel("m/s")
    axes[1, 0].legend(fontsize=7, ncol=2)
    axes[1, 1].set_ylabel("slip")
    axes[1, 1].legend(fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(f"{SCENARIO_TITLES[name]}, scheme {scheme}, FTC")
    fig.tight_layout()
    save(fig, OUT / f"scenario_{name}.png")
    s = summary["scenarios"][name][scheme]["ftc"]
    expected = SCENARIO_FAULTS[name]
    print(f"{name}: faults {expected or 'none'}; J1 fired {s['sensor_alarm']} "
          f"(delay {s['sensor_detect_time']}), J2 fired {s['actuator_alarm']} "
          f"(delay {s['actuator_detect_time']}); max slip {s['max_slip_after_1s']:.3f}")


# %% [markdown]
# ### (a) Actuator fault only
#
# The current deficit on 4-6 s must show in `fa_hat` and fire J2, and leave J1 below its
# threshold. With the printed `rho = 1` (`d fa_hat = V e_y + fa_hat`), `f_a` enters the
# error dynamics (23) as a disturbance, so a constant fault leaves an estimation bias
# (docs/method.md section 3); how large it is with these gains is the `fa rel. RMS` column above.

# %%
show_scenario("a_actuator")

# %% [markdown]
# ### (b) Sensor fault only
#
# The wheel-speed sensor fault is reconstructed algebraically through `Q y` (the descriptor
# state `[x; f_s]`), so `f_s hat` follows the oscillation and J1 fires; the controller uses
# Observer 2's `x hat`, never the faulty measurement, so the slip is held with FTC.

# %%
show_scenario("b_sensor")

# %% [markdown]
# ### (c) Both faults

# %%
show_scenario("c_both")

# %% [markdown]
# ## The paper's figure layout
#
# `studies.figures.reproduction_figures` writes the PNGs of `eabs reproduce` (Fig. 4-9 of the
# paper: memberships of plant, Observer 1 and Observer 2/controller and their mismatch; J1,
# J2; the estimates; the speeds with and without FTC).

# %%
written = reproduction_figures(traces, summary, OUT, p.R)
print(written)
for name in ("fig4_memberships.png", "fig5_J1_estimate_ftc.png", "fig6_J2_estimate_ftc.png",
             "fig9_speeds.png"):
    display(Image(filename=str(OUT / name)))
