"""PNG figures of the reproduction, laid out like the paper's Fig. 4-9."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

SCENARIO_TITLES = {"a_actuator": "(a) actuator fault only", "b_sensor": "(b) sensor fault only",
                   "c_both": "(c) both faults"}


def _active(trace):
    return np.asarray(trace.active, bool)


def membership_figure(trace, path: Path, title: str) -> None:
    """Fig. 4: memberships of plant, Observer 1 and Observer 2/controller, and the mismatch."""
    t = trace.t
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for ax, alpha, label in zip(axes[:3], (trace.alpha_plant, trace.alpha_obs1, trace.alpha_ctrl),
                                ("plant", "observer 1", "observer 2 / controller")):
        for q in range(alpha.shape[1]):
            ax.plot(t, alpha[:, q], lw=1, label=f"rule {q + 1}")
        ax.set_ylabel(f"alpha ({label})")
    axes[0].legend(ncol=4, fontsize=7)
    axes[3].plot(t, np.max(np.abs(trace.alpha_obs1 - trace.alpha_plant), axis=1), label="observer 1")
    axes[3].plot(t, np.max(np.abs(trace.alpha_ctrl - trace.alpha_plant), axis=1), label="controller")
    axes[3].set_ylabel("max |alpha_hat - alpha|")
    axes[3].set_xlabel("t (s)")
    axes[3].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _scenario_panels(traces: dict, path: Path, title: str, draw) -> None:
    """Three stacked panels, one per fault scenario; ``draw(ax, trace)`` fills each."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for ax, (name, label) in zip(axes, SCENARIO_TITLES.items()):
        draw(ax, traces[name])
        ax.set_title(label, fontsize=9)
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def evaluation_figure(traces: dict, channel: int, threshold: float, path: Path, title: str) -> None:
    """Fig. 5 (J1, channel 0) / Fig. 6 (J2, channel 1) for the three scenarios."""
    def draw(ax, trace):
        ax.plot(trace.t, trace.J[:, channel], label=f"J{channel + 1}")
        ax.axhline(threshold, color="r", ls="--", label="threshold")
        ax.set_ylabel(f"J{channel + 1}")

    _scenario_panels(traces, path, title, draw)


def estimate_figure(traces: dict, which: str, path: Path, title: str) -> None:
    """Fig. 7 (f_s) / Fig. 8 (f_a): actual vs estimated fault, three scenarios."""
    def draw(ax, trace):
        actual = trace.fs if which == "fs" else trace.fa
        estimate = trace.xcheck2[:, 4] if which == "fs" else trace.fa_hat[:, 0]
        ax.plot(trace.t, actual, "k", lw=1.5, label="actual")
        ax.plot(trace.t, estimate, "C1--", lw=1, label="estimated")
        ax.set_ylabel("f_s (rad/s)" if which == "fs" else "f_a (A)")

    _scenario_panels(traces, path, title, draw)


def speed_figure(trace_ftc, trace_raw, R: float, path: Path, title: str) -> None:
    """Fig. 9: aircraft speed and wheel speed (w R), with and without FTC, plus slip."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for trace, style, label in ((trace_ftc, "-", "FTC"), (trace_raw, ":", "no FTC")):
        on = _active(trace)
        axes[0].plot(trace.t[on], trace.x[on, 0], "C0" + style, label=f"v ({label})")
        axes[0].plot(trace.t[on], trace.x[on, 1] * R, "C1" + style, label=f"w R ({label})")
        slip = 1.0 - trace.x[on, 1] * R / trace.x[on, 0]
        axes[1].plot(trace.t[on], slip, "C2" + style, label=f"slip ({label})")
    axes[0].plot(trace_ftc.t, trace_ftc.x_r[:, 1] * R, "k--", lw=0.8, label="w_r R")
    axes[0].set_ylabel("m/s")
    axes[0].legend(fontsize=8)
    axes[1].set_ylabel("slip")
    axes[1].set_xlabel("t (s)")
    axes[1].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def reproduction_figures(traces: dict, summary: dict, out: Path, R: float) -> list[str]:
    """All reproduction PNGs; returns the file names written."""
    written = []
    for scheme, th in summary["thresholds"].items():
        ftc = {name: traces[(scheme, name, True)] for name in SCENARIO_TITLES}
        raw = {name: traces[(scheme, name, False)] for name in SCENARIO_TITLES}
        for label, runs in (("ftc", ftc), ("no_ftc", raw)):
            jobs = [
                (f"fig5_J1_{scheme}_{label}.png", lambda p, r=runs: evaluation_figure(
                    r, 0, th["J1_th"], p, f"J1, scheme {scheme}, {label}")),
                (f"fig6_J2_{scheme}_{label}.png", lambda p, r=runs: evaluation_figure(
                    r, 1, th["J2_th"], p, f"J2, scheme {scheme}, {label}")),
            ]
            if scheme == "estimate":
                jobs += [
                    (f"fig7_fs_{label}.png", lambda p, r=runs: estimate_figure(
                        r, "fs", p, f"sensor fault f_s, {label}")),
                    (f"fig8_fa_{label}.png", lambda p, r=runs: estimate_figure(
                        r, "fa", p, f"actuator fault f_a, {label}")),
                ]
            for name, job in jobs:
                job(out / name)
                written.append(name)
        if scheme == "estimate":
            membership_figure(ftc["c_both"], out / "fig4_memberships.png",
                              "memberships, scenario (c), FTC")
            speed_figure(ftc["c_both"], raw["c_both"], R, out / "fig9_speeds.png",
                         "speeds under both faults, scenario (c)")
            written += ["fig4_memberships.png", "fig9_speeds.png"]
    return written
