"""Every notebook in ``notebooks/`` (jupytext ``py:percent``) runs top to bottom (issue 8).

Each ``notebooks/*.py`` is converted in memory with jupytext and executed with nbclient in a
kernel started from *this* interpreter (an explicit kernel spec pointing at
``sys.executable``, so a stray ``python3`` kernel elsewhere on the machine is never used),
with ``EABS_NB_SMALL=1`` (short horizons, few runs) and figures written to a temporary
directory. A notebook has a wall-clock budget of ``NOTEBOOK_TIMEOUT`` seconds in all (the
per-cell timeout is whatever remains of it). Outputs are never written back.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbclient = pytest.importorskip("nbclient")
nbformat = pytest.importorskip("nbformat")
pytest.importorskip("ipykernel")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9]*.py"))
#: Wall-clock budget per notebook (s): each notebook is sized to run in under 2 minutes on
#: 2 cores; the budget leaves room for a loaded machine.
NOTEBOOK_TIMEOUT = float(os.environ.get("EABS_NB_TIMEOUT", "300"))
KERNEL_NAME = "eabs-notebook-test"


def _kernel_manager(spec_dir: Path):
    """A kernel manager whose only kernel spec runs ipykernel on ``sys.executable``."""
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager

    kernel = spec_dir / KERNEL_NAME
    kernel.mkdir(parents=True, exist_ok=True)
    (kernel / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": f"eabs tests ({sys.executable})", "language": "python"}))
    ksm = KernelSpecManager(kernel_dirs=[str(spec_dir)], ensure_native_kernel=False)
    return KernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=ksm)


def test_notebooks_are_found():
    names = [nb.name for nb in NOTEBOOKS]
    assert names == ["01_model.py", "02_synthesis.py", "03_experiment.py", "04_montecarlo.py",
                     "05_tuning.py", "06_verification.py"], names


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[nb.stem for nb in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    nb = jupytext.read(path, fmt="py:percent")
    assert any(c.cell_type == "markdown" for c in nb.cells), "notebook has no explanation"
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert 'jax.config.update("jax_enable_x64", True)' in code, "float64 must be enabled"
    # The kernel must be this interpreter: checked inside the kernel before the notebook runs.
    nb.cells.insert(0, nbformat.v4.new_code_cell(
        "import os, sys\n"
        f"assert os.path.realpath(sys.executable) == os.path.realpath({sys.executable!r}), "
        "sys.executable"))
    out = tmp_path / "out"
    out.mkdir()
    monkeypatch.setenv("EABS_NB_SMALL", "1")
    monkeypatch.setenv("EABS_NB_OUT", str(out))
    monkeypatch.setenv("MPLBACKEND", "Agg")     # figures go to files only, no inline PNGs
    work = tmp_path / "cwd"                     # the kernel runs here, not in the repository
    work.mkdir()
    deadline = time.monotonic() + NOTEBOOK_TIMEOUT
    km = _kernel_manager(tmp_path / "kernels")
    client = nbclient.NotebookClient(
        nb, km=km, timeout_func=lambda cell: max(1, int(deadline - time.monotonic())),
        startup_timeout=120, allow_errors=False,
        resources={"metadata": {"path": str(work)}})
    start = time.monotonic()
    try:
        client.execute()
    finally:                                    # a km we pass in is not shut down by nbclient
        if km.has_kernel:
            km.shutdown_kernel(now=True)
    elapsed = time.monotonic() - start
    print(f"{path.name}: {elapsed:.1f} s")
    assert not any(work.iterdir()), f"notebook wrote into its working directory: {list(work.iterdir())}"
