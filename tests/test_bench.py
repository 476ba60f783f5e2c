"""Correctness of the benchmark's peers against the closed loop users run.

No timing assertions: the benchmark measures, these tests only check that every entry computes
the same closed loop.  The numpy peer (written by hand, dense matrices, no JAX) is the
independent oracle of the production step; scipy and diffrax integrate the same right-hand
side with other integrators (the checkpointing modes of ``simulate_jit`` are pinned in
``tests/test_closed_loop.py``).
"""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eabs_jax.closed_loop import LoopConfig, default_evaluation, make_scenario
from eabs_jax.closed_loop.simulate import run_loop, simulate_jit
from eabs_jax.evaluation import window_init, window_update
from eabs_jax.faults import make_fault
from eabs_jax.params import make_params
from eabs_jax.ts import premise_box, state_matrix, state_matrix_times
from studies.bench.bench_gains import standin_gains
from studies.bench.numpy_loop import NumpyClosedLoop

DT = 1e-3
N = 250


@pytest.fixture(scope="module")
def params():
    return make_params()


@pytest.fixture(scope="module")
def gains(params):
    return standin_gains(params)


@pytest.fixture(scope="module")
def gains_slip(params):
    return standin_gains(params, "slip")


def scenario(kind="both"):
    if kind == "both":
        fs = make_fault("oscillation", onset=0.05, magnitude=8.0, frequency=2.0, channel="sensor")
        fa = make_fault("pulse", onset=0.08, duration=0.1, magnitude=-8.0, channel="actuator")
    else:  # stuck sensor + loss of effectiveness with smooth edges
        fs = make_fault("stuck", onset=0.06, channel="sensor", edge=0.01)
        fa = make_fault("loss_of_effectiveness", onset=0.05, magnitude=0.3, channel="actuator",
                        edge=0.005)
    return make_scenario(sensor=fs, actuator=fa, target=0.1)


EVAL = default_evaluation(window=0.05, thresholds=(0.5, 0.5), start=0.02)
CONFIGS = [
    ("paper", LoopConfig(window_capacity=60), "both"),
    ("slip", LoopConfig(factorization="slip", scheme="paper", ftc=False, window_capacity=60),
     "both"),
    ("paper", LoopConfig(window="exponential", load_transfer=True, window_capacity=60), "other"),
]


def _keys(b=2):
    return jax.random.split(jax.random.PRNGKey(3), b)


def _draws(keys, n):
    per_key = lambda key: jax.vmap(  # noqa: E731
        lambda k: jax.random.normal(jax.random.fold_in(key, k), (5,)))(jnp.arange(n))
    return np.asarray(jax.vmap(per_key)(keys))


def _gains_for(fact, gains, gains_slip):
    return gains_slip if fact == "slip" else gains


def _close(a, b, rtol=1e-9, atol=1e-9):
    np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=rtol, atol=atol,
                               equal_nan=True)


@pytest.mark.parametrize("fact,config,kind", CONFIGS)
def test_numpy_loop_matches_eabs_jax(params, gains, gains_slip, fact, config, kind):
    g = _gains_for(fact, gains, gains_slip)
    sc = scenario(kind)
    keys = _keys()
    draws = _draws(keys, N)
    res = NumpyClosedLoop(params, g, sc, EVAL, DT, config).run(2, N, draws=lambda k: draws[:, k])
    sim = jax.vmap(lambda k: simulate_jit(params, g, sc, k, EVAL, DT, N, config))(keys)
    _close(res.x, sim.final.x, rtol=1e-9, atol=1e-8)
    _close(res.z1, sim.final.z1, rtol=1e-9, atol=1e-7)
    _close(res.z2, sim.final.z2, rtol=1e-9, atol=1e-7)
    _close(res.fa_hat, sim.final.fa_hat, rtol=1e-9, atol=1e-9)
    _close(res.running, sim.final.window.running, rtol=1e-8, atol=1e-9)
    for name, value in res.metrics.items():
        _close(value, getattr(sim.metrics, name), rtol=1e-7, atol=1e-9)


def test_diffrax_peer_matches_eabs_jax(params, gains):
    pytest.importorskip("diffrax")
    from studies.bench.peers import diffrax_step

    sc, config = scenario(), LoopConfig(window_capacity=60)
    keys = _keys()
    step = diffrax_step()
    dfx = jax.vmap(lambda k: run_loop(params, gains, sc, k, EVAL, DT, N, config, step=step))(keys)
    jx = jax.vmap(lambda k: simulate_jit(params, gains, sc, k, EVAL, DT, N, config))(keys)
    for a, b in zip(jax.tree_util.tree_leaves(dfx.final), jax.tree_util.tree_leaves(jx.final)):
        _close(a, b, rtol=1e-9, atol=1e-7)
    _close(dfx.metrics.peak_J1, jx.metrics.peak_J1, rtol=1e-8)


def test_scipy_per_run_matches_fixed_step(params, gains):
    from studies.bench.peers import scipy_run

    sc, config = scenario(), LoopConfig(window_capacity=60)
    keys = _keys(1)
    n = 60
    draws = _draws(keys, n)
    state, n_eval = scipy_run(NumpyClosedLoop(params, gains, sc, EVAL, DT, config), n,
                              draws=lambda k: draws[:, k], rtol=1e-9)
    final = simulate_jit(params, gains, sc, keys[0], EVAL, DT, n, config).final
    assert n_eval >= 6 * n
    # adaptive RK45 at rtol 1e-9 vs fixed-step RK4 at 1 ms: the same trajectory to ~1e-6
    _close(state["x"], final.x, rtol=1e-5, atol=1e-4)
    _close(state["z2"], final.z2, rtol=1e-5, atol=1e-3)


def test_state_matrix_times_equals_the_dense_product_on_the_structural_pattern(params):
    """``state_matrix_times`` (what the observers and the controller use) multiplies exactly the
    structural non-zeros of ``A(theta)``: every other entry is zero in both factorisations, and
    the sparse product equals ``A @ x`` for in-box premises."""
    pattern = np.zeros((4, 4), bool)
    pattern[0, :2] = pattern[1, :3] = True
    pattern[2, 3] = pattern[3, 2:] = True
    rng = np.random.default_rng(0)
    for fact in ("paper", "slip"):
        box = premise_box(params, fact)
        lo, hi = np.asarray(box.lower), np.asarray(box.upper)
        for _ in range(5):
            A = np.asarray(state_matrix(jnp.asarray(lo + rng.random(3) * (hi - lo)), params, fact))
            assert np.all(A[~pattern] == 0.0)
            x = rng.standard_normal(4) * np.array([50.0, 150.0, 2e4, 300.0])
            np.testing.assert_allclose(np.asarray(state_matrix_times(jnp.asarray(A), x)), A @ x,
                                       rtol=1e-13, atol=1e-9)
    full = rng.standard_normal((4, 4))          # an entry off the pattern is not multiplied
    assert not np.allclose(np.asarray(state_matrix_times(jnp.asarray(full), np.ones(4))),
                           full @ np.ones(4))


def test_window_update_active_mask_equals_full_select():
    state = window_init(7)._replace(buffer=jnp.arange(14.0).reshape(2, 7),
                                    running=jnp.array([3.0, 4.0]))
    energy = jnp.array([0.5, 2.0])
    for active in (True, False):
        for kind in ("ring", "exponential"):
            new, J = window_update(state, energy, 9, 1e-3, 4e-3, kind)
            masked, J_m = window_update(state, energy, 9, 1e-3, 4e-3, kind,
                                        active=jnp.asarray(active))
            expect = jax.tree_util.tree_map(lambda n, o: jnp.where(active, n, o), new, state)
            for a, b in zip(jax.tree_util.tree_leaves(masked), jax.tree_util.tree_leaves(expect)):
                np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(J, J_m)


def test_eabs_bench_quick_runs(tmp_path):
    """``eabs bench --quick`` end to end (sizes shrunk further): writes bench.json and a PNG."""
    from studies.cli import main

    tiny = dict(steps=20, batches=[4], numpy_steps=5, numpy_batches=[4], scipy_runs=1,
                scipy_steps=3, diffrax_batches=[4], grad_batch=2, grad_steps=16, devices=[],
                device_batch=4, device_steps=10, repeats=2, matmul_n=64, landing_steps=20,
                unrolls=[], latency_calls=3, gains="standin", lane=2, lanes_batch=4,
                lanes=[], grad_memory_batch=2, grad_memory_steps=0, grad_modes=["none"],
                variant_batches=[4])
    rc = main(["bench", "--quick", "--out", str(tmp_path), "--sizes", json.dumps(tiny)])
    assert rc == 0
    result = json.loads((tmp_path / "bench.json").read_text())
    assert (tmp_path / "bench.png").stat().st_size > 0
    for name in ("speedup_vs_numpy", "speedup_vs_scipy", "speedup_vs_diffrax",
                 "fraction_of_peak", "grad_over_forward"):
        assert set(result["summary"][name]) >= {"min", "median", "max"}
    assert result["machine"]["blas"]["corename"]
    # device scaling runs in subprocesses (the engine's per-device rows: tests/test_batch.py)
    assert result["devices"]["by_devices"] == {}
    # the lane layout (lanes of 2 at batch 4) ran beside the one-wide vmap (the unroll and
    # lane sweeps and the full-horizon gradient are skipped at this size)
    assert "4" in result["throughput"]["results"]["eabs_jax_one_vmap"]
    assert result["grad"]["full_horizon_memory"] is None   # skipped at this size
    # the loop variants of the quick mode (continuous and digital), paired, in the table
    ratio = result["variants"]["ratios"]["digital_over_continuous"]["4"]
    assert set(ratio) >= {"min", "median", "max"} and ratio["min"] > 0
    assert set(result["variants"]["results"]) == {"continuous", "digital"}
    from studies.bench.results import _variants

    assert any(line.startswith("| 4 | ") for line in _variants(result))
