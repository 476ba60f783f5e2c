"""The loss-history figure of ``eabs tune`` (``OUT/loss_history.png``): surrogate loss and exact
objective per iteration, and the exact and surrogate terms (false alarm, missed, isolation,
delay)."""
from __future__ import annotations


def plot_history(history, path) -> None:
    """Write the figure of ``history`` (the tuner's per-iteration records) to ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [h["iter"] for h in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.plot(it, [h["loss"] for h in history], "k-o", ms=3, label="surrogate loss")
    a.plot(it, [h["exact_loss"] for h in history], "r-s", ms=3, label="exact objective")
    a.set_xlabel("iteration"); a.set_ylabel("loss"); a.legend(); a.grid(alpha=0.3)
    for key, style in (("false_alarm", "C0"), ("missed", "C1"), ("isolation", "C2"),
                       ("delay", "C3")):
        b.plot(it, [h["exact"][key] for h in history], style + "-", label=f"exact {key}")
        b.plot(it, [h["surrogate"][key] for h in history], style + ":", label=f"surr. {key}")
    b.set_xlabel("iteration"); b.set_ylabel("rate / delay (s)"); b.grid(alpha=0.3)
    b.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
