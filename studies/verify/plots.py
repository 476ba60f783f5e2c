"""Margin histograms and counterexample trace figures."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from eabs_jax.verify.requirements import NAMES, UNITS  # noqa: E402


def margin_histograms(margins, applicable, enabled, out: Path) -> list[str]:
    names = [n for n in NAMES if n in enabled]
    fig, axes = plt.subplots(1, len(names), figsize=(2.6 * len(names), 2.6), squeeze=False)
    for ax, name in zip(axes[0], names):
        r = NAMES.index(name)
        m = margins[applicable[:, r], r]
        m = m[np.isfinite(m)]
        if m.size:
            ax.hist(m, bins=20, color="tab:blue")
        ax.axvline(0.0, color="tab:red", lw=1)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel(UNITS[name], fontsize=7)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    path = out / "margins.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path.name]


def trace_png(rep, path: Path, R: float, eval_start: float) -> Path:
    tr = rep.trace
    t = tr.t
    on = tr.active
    fig, ax = plt.subplots(4, 1, figsize=(7, 8), sharex=True)
    ax[0].plot(t, tr.x[:, 0], label="v")
    ax[0].plot(t, tr.x[:, 1] * R, label="w R")
    ax[0].set_ylabel("m/s")
    ax[0].legend(fontsize=7)
    slip = 1 - tr.x[:, 1] * R / np.maximum(tr.x[:, 0], 1e-3)
    ax[1].plot(t[on], slip[on])
    ax[1].set_ylabel("slip")
    for c, lab in ((0, "J1"), (1, "J2")):
        ax[2].plot(t, tr.J[:, c], label=lab)
        ax[2].axhline(rep.thresholds[c], ls="--", color=f"C{c}", lw=0.8)
    ax[2].axvline(eval_start, color="grey", lw=0.5)
    ax[2].set_ylabel("J")
    ax[2].legend(fontsize=7)
    ax[3].plot(t, tr.fs, label="f_s", color="C0")
    ax[3].plot(t, tr.xcheck2[:, 4], "--", label="f_s hat", color="C0")
    ax[3].plot(t, tr.fa, label="f_a", color="C1")
    ax[3].plot(t, tr.fa_hat[:, 0], "--", label="f_a hat", color="C1")
    ax[3].legend(fontsize=7)
    ax[3].set_xlabel("t (s)")
    fig.suptitle(f"{rep.requirement}: margin {rep.margin:.4g}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
