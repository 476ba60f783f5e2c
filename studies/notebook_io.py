"""Run size, output directory and figure output shared by the notebooks in ``notebooks/``.

Not in :mod:`studies.figures`: that module selects the Agg backend when imported, which
would stop figures from showing inline in a notebook.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path


def small_run() -> bool:
    """``EABS_NB_SMALL=1`` (the test suite sets it): short horizons and few runs."""
    return os.environ.get("EABS_NB_SMALL", "") not in ("", "0")


def output_dir(prefix: str) -> Path:
    """``EABS_NB_OUT`` if set, else a new temporary directory named ``prefix...``; created."""
    out = Path(os.environ.get("EABS_NB_OUT") or tempfile.mkdtemp(prefix=prefix))
    out.mkdir(parents=True, exist_ok=True)
    return out


def save(fig, path: Path) -> None:
    """Write ``fig`` to ``path``; show it inline (close it under a non-interactive backend)."""
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=100)
    if plt.get_backend().lower() == "agg":
        plt.close(fig)
    else:
        plt.show()
