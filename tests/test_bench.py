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
    """``eabs bench --quick`` end to end (sizes shrunk further; the reverse-mode section, whose
    compile is most of the bench's at this size, skipped: gradients through the loop are
    checked in ``tests/test_closed_loop.py`` and the tuning tests): writes bench.json, a PNG
    and its markdown tables."""
    from studies.cli import main

    tiny = dict(steps=20, batches=[4], numpy_steps=5, numpy_batches=[4], scipy_runs=1,
                scipy_steps=3, diffrax_batches=[4], grad_batch=2, grad_steps=16, devices=[],
                device_batch=4, device_steps=10, repeats=2, matmul_n=64, landing_steps=20,
                unrolls=[], latency_calls=3, gains="standin", lane=2, lanes_batch=4,
                lanes=[], grad_memory_batch=2, grad_memory_steps=0, grad_modes=[],
                variant_batches=[4])
    rc = main(["bench", "--quick", "--out", str(tmp_path), "--sizes", json.dumps(tiny)])
    assert rc == 0
    result = json.loads((tmp_path / "bench.json").read_text())
    assert (tmp_path / "bench.png").stat().st_size > 0
    for name in ("speedup_vs_numpy", "speedup_vs_scipy", "speedup_vs_diffrax",
                 "fraction_of_peak"):
        assert set(result["summary"][name]) >= {"min", "median", "max"}
    assert result["grad"] is None and result["summary"]["grad_over_forward"] is None
    assert result["machine"]["blas"]["corename"]
    # device scaling runs in subprocesses (the engine's per-device rows: tests/test_batch.py)
    assert result["devices"]["by_devices"] == {}
    # the lane layout (lanes of 2 at batch 4) ran beside the one-wide vmap (the unroll and
    # lane sweeps are skipped at this size)
    assert "4" in result["throughput"]["results"]["eabs_jax_one_vmap"]
    # the loop variants of the quick mode (continuous and digital), paired, in the table
    ratio = result["variants"]["ratios"]["digital_over_continuous"]["4"]
    assert set(ratio) >= {"min", "median", "max"} and ratio["min"] > 0
    # ... and the numpy peer of the continuous loop in the same repeats
    assert set(result["variants"]["results"]) == {"continuous", "digital", "numpy_continuous"}
    assert result["variants"]["ratios"]["continuous_over_numpy"]["4"]["min"] > 0
    from studies.bench.results import _variants, markdown

    assert any(line.startswith("| 4 | ") for line in _variants(result))
    tables = markdown(result)
    assert "Reverse mode: not measured" in tables and "| `speedup_vs_numpy` | 4 |" in tables


ROBUST_N = 600
#: Evaluation of the robust test: an early start (the search's dither and the curve scale's
#: full-rate learning before it) and low thresholds, so that J1 alarms inside the horizon.
ROBUST_EVAL = default_evaluation(window=0.05, thresholds=(0.5, 0.5), start=0.4)


def robust_scenario(kind):
    """A wet patch from 0.15 s (the curve scale learns it), then faults after the evaluation
    start: a sensor reading 30 rad/s slow and a 40 A current excess (``"both"``: J1 alarms, the
    fallback starts; the over-braked wheel sets off every release of the guard: controller and
    momentum slip, measured and momentum wheel deceleration), or a stuck sensor and a loss of
    effectiveness with smooth edges (``"other"``: the latch; ``"low_speed"``: the same from
    7 m/s, the low-speed schedules of the suspect sensor and the degraded target, the run
    stopping at v_L inside the horizon)."""
    if kind == "both":
        fs = make_fault("bias", onset=0.4, magnitude=-30.0, channel="sensor")
        fa = make_fault("pulse", onset=0.42, duration=0.1, magnitude=40.0, channel="actuator")
    else:
        fs = make_fault("stuck", onset=0.3, channel="sensor", edge=0.01)
        fa = make_fault("loss_of_effectiveness", onset=0.32, magnitude=0.5, channel="actuator",
                        edge=0.005)
    return make_scenario(sensor=fs, actuator=fa, target=0.1, friction_step_time=0.15,
                         friction_step_scale=0.85)


@pytest.fixture(scope="module")
def robust_setup():
    from eabs_jax.closed_loop import ROBUST_LOOP
    from eabs_jax.closed_loop.designs import design_params

    params = design_params("robust")
    # record_every only adds the trace the branch checks read (the numpy peer ignores it)
    return params, standin_gains(params), LoopConfig(**ROBUST_LOOP, window_capacity=60,
                                                     record_every=1)


@pytest.mark.parametrize("kind", ["both", "other", "low_speed"])
def test_numpy_robust_loop_matches_eabs_jax(robust_setup, kind):
    """The hand-written numpy robust loop against ``simulate_jit`` of the runway-robust loop
    (``LoopConfig(**ROBUST_LOOP)``): final states (plant, observers, friction and momentum
    estimates, search, filters) and every metric; and the trace shows that the robust branches
    ran."""
    from eabs_jax.closed_loop.step import SEARCH_TAPER
    from eabs_jax.estimation.slip_search import DITHER_FREQUENCY, DITHER_SLIP_CAP
    from studies.bench.numpy_robust_loop import NumpyRobustLoop

    params, g, config = robust_setup
    if kind == "low_speed":   # the same gains: the premise box is unchanged
        params = params._replace(v0=7.0, w0=7.0 / params.R)
    sc = robust_scenario(kind)
    keys = _keys()
    draws = _draws(keys, ROBUST_N)
    res = NumpyRobustLoop(params, g, sc, ROBUST_EVAL, DT, config).run(
        2, ROBUST_N, draws=lambda k: draws[:, k])
    sim = jax.vmap(lambda k: simulate_jit(params, g, sc, k, ROBUST_EVAL, DT, ROBUST_N,
                                          config))(keys)
    f = sim.final
    _close(res.x, f.x, rtol=1e-9, atol=1e-8)
    _close(res.z1, f.z1, rtol=1e-9, atol=1e-8)
    _close(res.z2, f.z2, rtol=1e-9, atol=1e-8)
    _close(res.fa_hat, f.fa_hat, rtol=1e-9, atol=1e-10)
    _close(res.ref, np.stack([f.ref.Pa_r, f.ref.dPa_r], 1), rtol=1e-9, atol=1e-8)
    _close(res.running, f.window.running, rtol=1e-9, atol=1e-8)
    _close(res.J, f.J, rtol=1e-9, atol=1e-10)
    _close(res.friction, np.stack(jax.tree_util.tree_leaves(f.friction), 1), rtol=1e-9,
           atol=1e-10)
    _close(res.momentum, np.stack(jax.tree_util.tree_leaves(f.momentum), 1), rtol=1e-9,
           atol=1e-10)
    _close(res.search, np.concatenate([np.reshape(a, (2, -1)) for a in
                                       jax.tree_util.tree_leaves(f.search)], 1),
           rtol=1e-9, atol=1e-10)
    for name in ("fallback", "guard_hold", "wheel_lowpass", "momentum_lowpass", "latched"):
        _close(getattr(res, name), getattr(f, name), rtol=1e-12, atol=1e-10)
    assert set(res.metrics) == set(sim.metrics._fields)
    for name, value in res.metrics.items():
        _close(value, getattr(sim.metrics, name), rtol=1e-7, atol=1e-9)

    # the branches ran: the guard released, the curve scale learnt the wet patch, the search
    # dithered lambda* before the evaluation start
    tr, t = sim.trace, np.asarray(sim.trace.t[0])
    assert np.all(np.asarray(tr.guard).sum(1) > 0)
    assert np.all(np.abs(res.friction[:, 4] - 1.0) > 0.02)
    x_r = np.asarray(tr.x_r)
    slip_star = 1.0 - x_r[..., 1] * params.R / x_r[..., 0]
    before = t < float(ROBUST_EVAL.start) - SEARCH_TAPER
    dither = DITHER_SLIP_CAP * np.sin(2.0 * np.pi * DITHER_FREQUENCY * t[before])
    assert np.max(np.abs(dither)) > 0.9 * DITHER_SLIP_CAP
    assert np.max(np.abs(slip_star[:, before] - sc.target - dither)) < 1e-3
    if kind == "low_speed":
        # every run stopped at v_L inside the horizon, its states frozen there
        assert np.all(res.metrics["status"] == 0) and np.all(res.x[:, 0] <= params.v_L)
        assert np.all(np.isfinite(res.metrics["stopping_distance"]))
        return
    # J1 alarmed: the sensor fallback started; the search adapted lambda*
    assert np.all(res.metrics["sensor_alarm"]) and np.all(res.fallback > 0)
    assert np.all(res.search[:, 7] != 0.0)
    if kind == "both":
        # the guard released after the brake application too
        assert np.all(np.asarray(tr.guard)[:, t >= float(ROBUST_EVAL.start)].sum(1) > 0)
    else:
        # the stuck sensor held its value from the onset on
        assert np.all(res.latched != np.asarray(f.x[:, 1]))


def test_numpy_robust_loop_refuses_other_options(params, gains):
    from eabs_jax.closed_loop import ROBUST_LOOP
    from studies.bench.numpy_robust_loop import NumpyRobustLoop

    for option, value in (("guard_margin", 0.1), ("controller", "digital"),
                          ("precision", "float32"), ("scheme", "estimate"),
                          ("fallback_force_margin", 0.1), ("window", "exponential")):
        config = LoopConfig(**{**ROBUST_LOOP, option: value})
        with pytest.raises(ValueError, match=option):
            NumpyRobustLoop(params, gains, scenario(), EVAL, DT, config)
    with pytest.raises(ValueError, match="numpy robust loop: scheme="):
        NumpyRobustLoop(params, gains, scenario(), EVAL, DT, LoopConfig())   # the paper's
