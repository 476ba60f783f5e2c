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
# # 2. LMI synthesis: Theorems 1-4, spectra and certificates
#
# Every gain of the closed loop comes from an LMI, solved with cvxpy + Clarabel in float64
# and then re-checked by an *independent* numpy certificate (P > 0, every vertex LMI's largest
# eigenvalue `<= -margin` in the unreduced form, Hurwitz vertex matrices inside the pole
# region, H-infinity level against a frequency sweep) before any gain can be used or saved:
#
# * **Theorem 1**, LMI (18): Observer 1 (14)-(15), gains `W_q` (sensor-fault isolation);
# * **Theorem 2**, LMI (25): Observer 2 (22), gains `W_q, V_q` (estimates `x`, `f_s`, `f_a`);
# * **Theorem 3**, LMI (30), two-step (Remark 6): the controller `K_q` first (state feedback
#   on `[w, Pa, wm]`, the speed is not reachable), then Observer 2 designed together with the
#   tracking error for that `K`;
# * **Theorem 4**, LMIs (31)-(32), one-step: `K_q, W_q, V_q` together for given scalars
#   `(gamma, theta_1, theta_2)` searched on a grid. It is solved in one step and certified in
#   the slip factorisation; in the paper factorisation the one-step solve fails numerically
#   (a measured limit, shown below) and `design_gains` certifies (31)-(32) at the Theorem 3
#   gains instead.
#
# `design_gains(params, factorization, design)` runs the Remark 6 workflow and returns a
# `DesignResult` whose `parts[name]` holds each theorem's result and certificate.

# %%
import jax

jax.config.update("jax_enable_x64", True)

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from eabs_jax import make_params
from eabs_jax.gains import descriptor_matrices
from eabs_jax.ts import ts_model
from studies.notebook_io import output_dir, save, small_run
from synthesis import SynthesisError, design_gains, load_gains, save_gains
from synthesis.artifact import summarize_parts
from synthesis.scaling import scaled_model
from synthesis.theorem4 import DEFAULT_GRID, solve_theorem4

SMALL = small_run()
OUT = output_dir("eabs_nb02_")
#: Theorem 4 scalar grid: one point when small, the default 2 x 3 x 2 grid otherwise.
T4_GRID = {"gamma": (1.0,), "theta1": (1e3,), "theta2": (1.0,)} if SMALL else DEFAULT_GRID


p = make_params()
print(f"SMALL={SMALL}, figures and gains -> {OUT}")

# %% [markdown]
# ## Scaling
#
# The solver never sees SI units: `scaled_model` scales the states (`Pa` in kN, `wm` in
# units of 10 rad/s, which balances the actuator block `A34 ~ -A43`), normalises the
# disturbance to unit level and builds the descriptor matrices `Tbar = [I 0]`, `Cbar = [C G]`
# and `S, Q` with `S Tbar + Q Cbar = I` (section III-A). Gains are handed back in SI.

# %%
M = scaled_model(p, "paper")
print("state scale diag(Tx) =", np.diag(M.scaling.Tx))
print("S Tbar + Q Cbar = I:", np.allclose(M.S_si @ M.Tbar + M.Q_si @ M.Cbar, np.eye(5)))
print("largest |A_q| entry, SI vs scaled:",
      f"{np.abs(np.asarray(ts_model(p, 'paper').A)).max():.3g} vs {np.abs(M.A).max():.3g}")

# %% [markdown]
# ## Theorems 1-3 with `design_gains`
#
# Three designs: `theorem2` (Observer 1 from Theorem 1, Observer 2 from Theorem 2, `K` from
# Theorem 3 step 1) and `theorem3` (Observer 2 from Theorem 3 step 2, with `K` fixed) in the
# paper's factorisation, and `theorem3` in the `slip` factorisation. A pole region is on by
# default for every LMI (Chilali-Gahinet): a disk `|lambda| <= r` (a gain bound; `r` sized from
# the open-loop vertex spectra and the 1 ms step) and a decay rate; the fixed observer mode of
# the `paper` factorisation (notebook 1) is exempt from it, because no gain can move it.

# %%
designs = {
    ("paper", "theorem2"): design_gains(p, "paper", design="theorem2", polytope=None),
    ("paper", "theorem3"): design_gains(p, "paper", design="theorem3", polytope=None),
    ("slip", "theorem3"): design_gains(p, "slip", design="theorem3", polytope=None),
}
if not SMALL:
    designs[("paper", "theorem3 integral")] = design_gains(p, "paper", design="theorem3",
                                                           fa_update="integral", polytope=None)
rows = []
for (fac, design), result in designs.items():
    for part, entry in summarize_parts(result).items():
        rows.append({"factorization": fac, "design": design, "part": part,
                     "certified": entry["certified"], "LMI margin": entry["lmi_margin"],
                     "min eig P": entry.get("min_eig_P"), "eps": entry.get("eps"),
                     "H-inf level sqrt(eps)": entry.get("hinf_bound"),
                     "H-inf peak (sweep)": entry.get("hinf_peak"),
                     "time (s)": entry["time_s"], "region": entry["region"]})
summary = pd.DataFrame(rows).set_index(["factorization", "design", "part"])
summary

# %% [markdown]
# ## A certificate, vertex by vertex
#
# `result.parts["theorem1"].certificate` is recomputed from the *SI gains* (rescaled), never
# from the solver's auxiliary variables: per vertex the largest eigenvalue of the unreduced LMI
# (the bounded-real inequality it came from), the slowest and fastest error eigenvalues, and
# the H-infinity peak of the vertex error system (which must stay below `sqrt(eps)`).

# %%
result = designs[("paper", "theorem3")]
cert = result.parts["theorem3"].certificate
print(f"{cert.theorem}: passed={cert.passed}, min eig P={cert.min_eig_P:.3g}, "
      f"LMI margin={cert.lmi_margin:.3g}, H-inf level={cert.hinf_bound:.4g}, "
      f"peak={cert.hinf_peak:.4g}, failures={cert.failures}")
# the key output: certified with a positive margin, every vertex peak below the level
assert cert.passed and cert.lmi_margin > 0 and cert.min_eig_P > 0, cert.failures
assert all(r.hinf_peak <= cert.hinf_bound for r in cert.vertices)
pd.DataFrame([{"vertex": q + 1, **{f"LMI {k}": v for k, v in r.lmi_max_eig.items()},
               "max Re": r.max_real, "slowest": np.round(r.slowest, 4),
               "fastest": np.round(r.fastest, 1), "H-inf peak": r.hinf_peak,
               "in region": r.in_region} for q, r in enumerate(cert.vertices)]).set_index("vertex")

# %% [markdown]
# ## Spectra of the error dynamics
#
# From the SI gains, per vertex `q` (premises matched):
#
# * Observer 1, eq. (16): `N_q = S Abar_q - W1_q Cbar`;
# * Observer 2, eq. (23)-(24): `[[S Abar_q - W2_q Cbar, S B H], [-V_q Cbar, rho I]]`;
# * controller: `A_q + B K_q` (the speed mode stays where it is; `K` has a zero speed column).
#
# In the `paper` factorisation both observers keep the fixed mode `-B_w/J_w = -0.25 1/s`
# (the red line); the `slip` factorisation moves everything.

# %%
def error_spectra(params, factorization, gains):
    model = ts_model(params, factorization)
    A, B, C, G, H = (np.asarray(m) for m in (model.A, model.B, model.C, model.G, model.H))
    _, Cbar = descriptor_matrices(C, G)
    S = np.asarray(gains.S)
    out = {"observer 1": [], "observer 2": [], "controller": []}
    for q in range(A.shape[0]):
        Abar = np.hstack([A[q], np.zeros((4, G.shape[1]))])
        N1 = S @ Abar - np.asarray(gains.W1[q]) @ Cbar
        top = np.hstack([S @ Abar - np.asarray(gains.W2[q]) @ Cbar, S @ B @ H])
        bottom = np.hstack([-np.asarray(gains.V2[q]) @ Cbar, gains.rho * np.eye(H.shape[1])])
        out["observer 1"].append(np.linalg.eigvals(N1))
        out["observer 2"].append(np.linalg.eigvals(np.vstack([top, bottom])))
        out["controller"].append(np.linalg.eigvals(A[q] + B @ np.asarray(gains.K[q])))
    return {k: np.stack(v) for k, v in out.items()}


spectra = {key: error_spectra(p, key[0], r.gains) for key, r in designs.items()}
keys = [("paper", "theorem3"), ("slip", "theorem3")]
fig, axes = plt.subplots(len(keys), 3, figsize=(12, 3.2 * len(keys)), squeeze=False)
for row, key in zip(axes, keys):
    for ax, (name, eig) in zip(row, spectra[key].items()):
        for q in range(eig.shape[0]):
            ax.scatter(eig[q].real, eig[q].imag, s=10)
        ax.axvline(-p.B_w / p.J_w, color="r", lw=0.6)
        ax.set_xscale("symlog", linthresh=1e-1)
        ax.set_title(f"{name}: {key[0]}, {key[1]}", fontsize=9)
        ax.set_xlabel("Re (1/s)")
fig.tight_layout()
save(fig, OUT / "error_spectra.png")
for key, sp in spectra.items():
    print(key, {name: f"slowest Re {eig.real.max():.4f}, fastest |lambda| {np.abs(eig).max():.4g}"
                for name, eig in sp.items()})

# %% [markdown]
# ## Requests that cannot be met fail with the reason
#
# `SynthesisError` (a `ValueError`) always names the theorem and the reason: here an
# `eps_1` below the feedthrough floor of Theorem 1 (the noise feedthrough `D` alone has a
# larger H-infinity gain), and an observer disk too small to contain the fixed mode.

# %%
for label, kwargs in (("eps_1 = 1e-3", {"eps": 1e-3}),
                      ("observer disk r = 0.1 1/s", {"observer_radius": 0.1})):
    try:
        design_gains(p, "paper", design="theorem2", polytope=None, **kwargs)
    except SynthesisError as err:
        print(f"{label}: {err.theorem}: {err.reason}\n")

# %% [markdown]
# ## Theorem 4 (one step)
#
# Theorem 4 (docs/method.md section 5, with the paper's typos fixed: the duplicated `Phi^1_12`/`Phi^1_14`,
# `Phi^2_33 = -theta_1 Pbar_d1`, the Schur form of `Phi^1_55`) is posed on the
# speed-eliminated tracking error with a block-diagonal controller Lyapunov matrix and the
# scalars `(gamma, theta_1, theta_2)` on a grid; every grid point reports its solver status,
# and the certificate re-checks the unreduced `Theta_1, Theta_2` of (40)-(41). The Schur
# complement of (31) needs `theta_1 ~ |B K|^2 / decay ~ 1e3`. The slip factorisation solves
# in one step; the paper factorisation's one-step solve fails numerically at every grid point
# (`design_gains(..., design="theorem4")` then certifies (31)-(32) at the Theorem 3 gains).

# %%
t4 = {}
for fac in ("paper", "slip"):
    try:
        res = solve_theorem4(scaled_model(p, fac), rho=1.0, grid=T4_GRID)
    except SynthesisError as err:
        t4[fac] = "failed"
        print(f"{fac}: {err.theorem}: {err.reason}\n")
    else:
        t4[fac] = "certified"
        print(f"{fac}: certified at {res.scalars}, eps_4 = {res.eps:.4g}, "
              f"LMI margin {res.lmi_margin:.3g}")
t4

# %% [markdown]
# ## Saving and loading gains
#
# `save_gains` writes one `.npz` (no pickles) with every gain, `S`, `Q`, the certificate
# figures, the parameters and a content hash; `load_gains` refuses a tampered file, another
# parameter set or another factorisation. `eabs synth` does the same from the command line.

# %%
path = OUT / "gains_paper_theorem3.npz"
meta = save_gains(path, result, p)
gains, meta2 = load_gains(path, params=p, factorization="paper")
print("written", path.name, "content hash", meta2["content_hash"][:16], "...")
print("parts:", {k: v["certified"] for k, v in meta2["parts"].items()})
try:
    load_gains(path, params=make_params(m=6000.0))
except ValueError as err:
    print("refused:", err)
