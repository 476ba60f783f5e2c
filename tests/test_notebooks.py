"""Every notebook in ``notebooks/`` (jupytext ``py:percent``) runs top to bottom.

Each ``notebooks/*.py`` is converted in memory with jupytext and executed with nbclient in a
kernel started from *this* interpreter (an explicit kernel spec pointing at
``sys.executable``, so a stray ``python3`` kernel elsewhere on the machine is never used),
with ``EABS_NB_SMALL=1`` (short horizons, few runs) and figures written to a temporary
directory. A notebook has a wall-clock budget of ``NOTEBOOK_TIMEOUT`` seconds in all (the
per-cell timeout is whatever remains of it). Outputs are never written back.

The six notebooks share one kernel (started once per module): the imports (jax, cvxpy,
pandas, matplotlib, the project) are paid once, and a jitted function another notebook
already traced and compiled for the same shapes is reused. Each notebook still starts from
an empty namespace (``%reset -f`` before its first cell, and a check that the namespace is
empty), in its own empty working directory and with its own output directory, so a notebook
that relies on a name defined by another notebook fails as it would in a fresh kernel.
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


@pytest.fixture(scope="module")
def kernel(tmp_path_factory):
    """One kernel for the module's notebooks, started in an empty directory with
    ``EABS_NB_SMALL=1`` and the Agg backend (figures go to files only, no inline PNGs)."""
    root = tmp_path_factory.mktemp("nb-kernel")
    start_dir = root / "start"
    start_dir.mkdir()
    km = _kernel_manager(root / "kernels")
    km.start_kernel(cwd=str(start_dir),
                    env=dict(os.environ, EABS_NB_SMALL="1", MPLBACKEND="Agg"))
    try:
        yield km
    finally:                                    # a km we pass in is not shut down by nbclient
        if km.has_kernel:
            km.shutdown_kernel(now=True)
    assert not any(start_dir.iterdir()), f"a notebook wrote into {start_dir}"


def test_notebooks_are_found():
    names = [nb.name for nb in NOTEBOOKS]
    assert names == ["01_model.py", "02_synthesis.py", "03_experiment.py", "04_montecarlo.py",
                     "05_tuning.py", "06_verification.py"], names


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[nb.stem for nb in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, kernel):
    nb = jupytext.read(path, fmt="py:percent")
    assert any(c.cell_type == "markdown" for c in nb.cells), "notebook has no explanation"
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert 'jax.config.update("jax_enable_x64", True)' in code, "float64 must be enabled"
    out = tmp_path / "out"
    out.mkdir()
    work = tmp_path / "cwd"                     # the kernel runs here, not in the repository
    work.mkdir()
    # Before the notebook's first cell: an empty namespace, this notebook's working and output
    # directories, and a check (inside the kernel) that the kernel is this interpreter.
    nb.cells[:0] = [
        nbformat.v4.new_code_cell("%reset -f"),
        nbformat.v4.new_code_cell(
            "import os, sys\n"
            f"os.chdir({str(work)!r})\n"
            f"os.environ['EABS_NB_OUT'] = {str(out)!r}\n"
            "assert os.environ['EABS_NB_SMALL'] == '1' and os.environ['MPLBACKEND'] == 'Agg'\n"
            f"assert os.path.realpath(sys.executable) == os.path.realpath({sys.executable!r}), "
            "sys.executable\n"
            "assert not [k for k in globals() if not k.startswith('_') and k not in "
            "('In', 'Out', 'get_ipython', 'exit', 'quit', 'open', 'os', 'sys')], "
            "'namespace not empty'\n"
            "del os, sys")]
    deadline = time.monotonic() + NOTEBOOK_TIMEOUT
    client = nbclient.NotebookClient(
        nb, km=kernel, timeout_func=lambda cell: max(1, int(deadline - time.monotonic())),
        startup_timeout=120, allow_errors=False,
        resources={"metadata": {"path": str(work)}})
    start = time.monotonic()
    try:
        client.execute()
    except BaseException:
        # a failed or timed-out notebook may leave the kernel busy or its state altered: the
        # next notebook gets a fresh kernel (same interpreter, environment and start directory)
        kernel.restart_kernel(now=True)
        raise
    elapsed = time.monotonic() - start
    print(f"{path.name}: {elapsed:.1f} s")
    assert not any(work.iterdir()), f"notebook wrote into its working directory: {list(work.iterdir())}"
