"""Test configuration: float64 everywhere (switched on here, never at library import)."""
import jax

jax.config.update("jax_enable_x64", True)

import atexit  # noqa: E402
import os  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402

#: Set in the worker processes of pytest-xdist (``-n 2`` in pyproject.toml): they inherit the
#: session folders below from the controller, which made them and removes them at its exit.
WORKER = "PYTEST_XDIST_WORKER" in os.environ


def _session_folder(variable: str, prefix: str, replace: bool) -> str:
    """A temporary folder for the whole test session in ``$variable`` (made here unless a
    worker inherited it, or ``replace`` is false and the variable is already set)."""
    if WORKER or (not replace and variable in os.environ):
        return os.environ[variable]
    os.environ[variable] = tempfile.mkdtemp(prefix=prefix)
    atexit.register(shutil.rmtree, os.environ[variable], True)
    return os.environ[variable]


# One gains cache per test session (studies/gains_cache.py): never the user's ~/.cache, and a
# fresh one each session so no test depends on an earlier session's artifacts.
_session_folder("EABS_CACHE_DIR", "eabs-gains-cache-", replace=True)

# One persistent XLA compilation cache per test session, shared by the workers, the CLI
# subprocesses and the notebook kernels: a program compiled once (the same closed loop under
# another wrapper, a notebook repeating a test's study) is loaded, not compiled again.  The
# cache returns the executable of an identical program, so results are unchanged.
_session_folder("JAX_COMPILATION_CACHE_DIR", "eabs-xla-cache-", replace=False)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)

#: Test files by their measured time (``pytest --durations=0`` summed per file, heaviest
#: first).  With ``--dist loadfile`` a file runs whole on one worker, so the heaviest files go
#: out first and the light ones fill in behind them (longest-processing-time scheduling); the
#: rest keep their collection order after these.
HEAVY_FIRST = ("test_examples.py", "test_notebooks.py", "test_robust_options.py",
               "test_closed_loop.py", "test_tuning_lmi.py", "test_batch.py", "test_bench.py",
               "test_claims.py", "test_montecarlo.py", "test_loop_regression.py",
               "test_polytope.py", "test_cli_reproduce.py", "test_derivation_oracle.py",
               "test_synthesis_design.py", "test_verify.py", "test_integrate.py",
               "test_cli_simulate.py", "test_result_integrity.py", "test_ts.py",
               "test_theorem4_layer.py", "test_slip_search.py", "test_tuning.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
