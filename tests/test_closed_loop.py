"""Closed loop: the paper's experiment, dt halving, jit/vmap/grad, input checks."""
import json
from pathlib import Path

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from closed_loop_fixtures import gains
from eabs_jax.closed_loop import (LoopConfig, default_evaluation, make_scenario, paper_scenarios,
                                  simulate, simulate_jit)
from eabs_jax.closed_loop.metrics import accumulators_init, finalize
from eabs_jax.closed_loop.simulate import (fault_spans, initial_loop_state, make_body, make_loop,
                                           scan_steps, window_block)
from eabs_jax.faults import make_fault
from eabs_jax.params import make_params
from studies.reproduce import ReproduceOptions, run_reproduction

PARAMS = make_params()
ROOT = Path(__file__).resolve().parents[1]


RECORD_EVERY = 10     # traces every 10 ms, as `eabs reproduce` records them: the module's
#                       reproduction and tests/test_cli_reproduce.py's share compiled programs


@pytest.fixture(scope="module")
def reproduced():
    """Default configuration: paper factorisation, Theorem 3, estimate scheme (14 s runs),
    every scenario with and without FTC on the same noise (summary and traces)."""
    options = ReproduceOptions(schemes=("estimate",), calibration_runs=4)
    return run_reproduction(PARAMS, gains(), options, record=RECORD_EVERY)


@pytest.fixture(scope="module")
def reproduction(reproduced):
    return reproduced["summary"]


def _ftc(summary, name):
    return summary["scenarios"][name]["estimate"]["ftc"]


def test_isolation_as_in_the_paper(reproduction):
    expected = {"fault_free": (False, False), "a_actuator": (False, True),
                "b_sensor": (True, False), "c_both": (True, True)}
    for name, (sensor, actuator) in expected.items():
        s = _ftc(reproduction, name)
        assert (s["sensor_alarm"], s["actuator_alarm"]) == (sensor, actuator), name
        if sensor:
            assert 0.0 <= s["sensor_detect_time"] <= 0.5, name
        if actuator:
            assert 0.0 <= s["actuator_detect_time"] <= 0.5, name
    assert reproduction["checks"]["estimate"]["isolation_as_paper"]


def test_fault_estimates_follow_the_faults(reproduction):
    a, b, c = (_ftc(reproduction, n) for n in ("a_actuator", "b_sensor", "c_both"))
    assert a["fa_rms_error"] < 0.2 and c["fa_rms_error"] < 0.2
    assert b["fs_rms_error"] < 0.2 and c["fs_rms_error"] < 0.2
    # one estimate moves by < 10% of the other fault's size when only the other is present
    assert a["peak_fs_hat"] < 0.1 * 8.0      # f_a = -8 A present, f_s absent (8 rad/s scale)
    assert b["peak_fa_hat"] < 0.1 * 8.0      # f_s = 8 rad/s present, f_a absent (8 A scale)


def _slip_swing(trace, t0, t1):
    """Peak-to-peak wheel slip over [t0, t1) while braking."""
    t, x = np.asarray(trace.t), np.asarray(trace.x)
    keep = (t >= t0) & (t < t1) & np.asarray(trace.active)
    slip = 1.0 - x[keep, 1] * PARAMS.R / x[keep, 0]
    return float(slip.max() - slip.min())


def test_ftc_keeps_the_distance_and_damps_the_slip_where_no_ftc_does_not(reproduced):
    """Both faults, the same noise: with FTC the stopping distance stays within 0.5 % of the
    fault-free one and the wheel never locks; without FTC (same law, f_a_hat = 0 and the raw
    measurement) the distance grows by more than 2 % and, while only the sensor fault acts
    (6.5-12 s), the slip swings at least twice as far."""
    summary, traces = reproduced["summary"], reproduced["traces"]
    both, free = _ftc(summary, "c_both"), _ftc(summary, "fault_free")
    raw = summary["scenarios"]["c_both"]["estimate"]["no_ftc"]
    assert not both["lockup"] and both["max_slip_after_1s"] < 0.3
    ftc_excess = both["stopping_distance"] / free["stopping_distance"] - 1.0
    raw_excess = raw["stopping_distance"] / free["stopping_distance"] - 1.0
    assert abs(ftc_excess) < 0.005, ftc_excess
    assert raw_excess > 0.02, raw_excess
    swing_ftc = _slip_swing(traces[("estimate", "c_both", True)], 6.5, 12.0)
    swing_raw = _slip_swing(traces[("estimate", "c_both", False)], 6.5, 12.0)
    assert swing_raw > 2.0 * swing_ftc, (swing_ftc, swing_raw)


def test_integral_fa_update_removes_the_fa_bias_of_the_printed_update(reproduced):
    """``fa_update = "integral"`` (rho = 0, its own Theorem 3 gains) on the actuator fault,
    same noise and configuration as the reproduction: f_a relative RMS error at least 5x
    smaller than with the printed ``+ fa_hat`` self-term (rho = 1)."""
    integral = gains("paper", "theorem3", "integral")
    assert integral.rho == 0.0
    options = reproduced["summary"]["options"]
    th = reproduced["summary"]["thresholds"]["estimate"]
    ev = default_evaluation(options["window"], (th["J1_th"], th["J2_th"]), options["eval_start"])
    config = LoopConfig(window_capacity=int(options["window"] / options["dt"]) + 2,
                        record_every=RECORD_EVERY)
    scenario = paper_scenarios(options["t_final"], target=options["target_slip"])["a_actuator"]
    key = jax.random.fold_in(jax.random.PRNGKey(options["seed"]), 0)
    m = simulate(PARAMS, integral, scenario, key, ev, options["dt"], options["t_final"],
                 config).metrics
    printed = _ftc(reproduced["summary"], "a_actuator")["fa_rms_error"]
    assert float(m.fa_rms_error) < 0.2 * printed, (float(m.fa_rms_error), printed)
    assert bool(m.actuator_alarm) and not bool(m.sensor_alarm)


def test_thresholds_are_sup_times_margin_of_the_fault_free_calibration(reproduction):
    th = reproduction["thresholds"]["estimate"]
    peaks = np.asarray(th["fault_free_peaks"])
    assert peaks.shape == (4, 2) and np.unique(peaks[:, 0]).size == 4   # 4 noise seeds
    np.testing.assert_allclose([th["J1_th"], th["J2_th"]], 1.5 * peaks.max(axis=0), rtol=1e-15)
    free = _ftc(reproduction, "fault_free")                               # another seed
    assert free["peak_J1"] < th["J1_th"] and free["peak_J2"] < th["J2_th"]


def test_fault_free_peaks_are_the_peaks_of_the_single_calibration_runs(reproduction):
    """``fault_free_peaks`` (vmapped over the calibration keys) equals one ``simulate`` of the
    fault-free scenario with the first calibration key, thresholds off."""
    options, th = reproduction["options"], reproduction["thresholds"]["estimate"]
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(options["seed"]), 1),
                            options["calibration_runs"])
    ev = default_evaluation(options["window"], (np.inf, np.inf), options["eval_start"])
    config = LoopConfig(window_capacity=int(options["window"] / options["dt"]) + 2,
                        record_every=RECORD_EVERY)
    scenario = paper_scenarios(options["t_final"], target=options["target_slip"])["fault_free"]
    m = simulate(PARAMS, gains(), scenario, keys[0], ev, options["dt"], options["t_final"],
                 config).metrics
    np.testing.assert_allclose([float(m.peak_J1), float(m.peak_J2)], th["fault_free_peaks"][0],
                               rtol=1e-9)


#: Regression fixture: ``docs/results/reproduce/summary.json`` (default options, 8 calibration
#: runs) against this module's reproduction (4 calibration runs, same run key): the metrics
#: that do not depend on the thresholds agree to REL, the alarm pattern exactly, detection times
#: within 10 ms.  REL allows for another CPU: XLA's CPU code differs in the last bits between
#: processor types (vector width, FMA contraction), and the noise-driven observers carry such a
#: difference forward to about 1e-3 of a peak statistic (fault-free peak_fa_hat: 1.5e-3 on an
#: AMD EPYC against the recording machine; 1e-6 or less on the same CPU type).
COMMITTED = ROOT / "docs/results/reproduce/summary.json"
REL = 5e-3
THRESHOLD_FREE = ("fs_rms_error", "fa_rms_error", "peak_fs_hat", "peak_fa_hat", "peak_J1",
                  "peak_J2", "max_slip_after_1s", "stopping_distance", "stopping_time")


def test_committed_reproduction_summary_is_reproduced(reproduction):
    committed = json.loads(COMMITTED.read_text())
    for name in ("fault_free", "a_actuator", "b_sensor", "c_both"):
        for ftc in ("ftc", "no_ftc"):
            ours = reproduction["scenarios"][name]["estimate"][ftc]
            ref = committed["scenarios"][name]["estimate"][ftc]
            for key in THRESHOLD_FREE:
                if ref[key] is None:
                    assert ours[key] is None, (name, ftc, key)
                else:
                    assert ours[key] == pytest.approx(ref[key], rel=REL), (name, ftc, key)
            for key in ("sensor_alarm", "actuator_alarm", "lockup"):
                assert ours[key] == ref[key], (name, ftc, key)
            for key in ("sensor_detect_time", "actuator_detect_time"):
                assert (ours[key] is None) == (ref[key] is None), (name, ftc, key)
                if ref[key] is not None:
                    assert abs(ours[key] - ref[key]) <= 0.01, (name, ftc, key)


@functools.lru_cache(maxsize=None)
def _short(dt, t_final=4.0, controller="continuous", precision="float64"):
    fa = make_fault("pulse", onset=2.0, duration=1.0, magnitude=-8.0, channel="actuator")
    fs = make_fault("oscillation", onset=1.5, magnitude=8.0, frequency=0.5)
    scenario = make_scenario(sensor=fs, actuator=fa, noise_scale=0.0, disturbance_scale=0.0)
    ev = default_evaluation(0.5, (0.5, 0.5), start=1.0)
    return simulate(PARAMS, gains(), scenario, jax.random.PRNGKey(1), ev, dt, t_final,
                    LoopConfig(window_capacity=int(0.5 / dt) + 2, controller=controller,
                               precision=precision))


def test_halving_dt_changes_metrics_by_less_than_one_percent():
    """Documented check (README): noise off so both runs see the same signals."""
    coarse, fine = _short(1e-3).metrics, _short(5e-4).metrics
    for name in ("fs_rms_error", "fa_rms_error", "peak_J1", "peak_J2", "max_slip_after_1s",
                 "peak_fs_hat", "peak_fa_hat"):
        a, b = float(getattr(coarse, name)), float(getattr(fine, name))
        assert abs(a - b) <= 0.01 * abs(b), (name, a, b)
    for name in ("sensor_detect_delay", "actuator_detect_delay"):
        a, b = float(getattr(coarse, name)), float(getattr(fine, name))
        assert abs(a - b) <= max(0.01 * abs(b), 2e-3), (name, a, b)   # within a coarse step


def test_digital_controller_converges_to_the_continuous_loop():
    """The sampled-data loop (observers and filters discrete at the sample period) at 1 ms
    against the continuous loop at 0.5 ms: same alarms, delays within a sample, estimation
    J and estimate peaks within 2 %, relative estimation errors within 0.5 % points; and its difference from the continuous loop at the same
    step is a discretisation error that is small but not zero (the option takes effect)."""
    digital, fine = _short(1e-3, controller="digital").metrics, _short(5e-4).metrics
    coarse = _short(1e-3).metrics
    for name in ("peak_J1", "peak_J2", "max_slip_after_1s", "peak_fs_hat", "peak_fa_hat"):
        a, b = float(getattr(digital, name)), float(getattr(fine, name))
        assert abs(a - b) <= 0.02 * abs(b), (name, a, b)
    for name in ("fs_rms_error", "fa_rms_error"):   # relative errors of ~0.1-1 %
        a, b = float(getattr(digital, name)), float(getattr(fine, name))
        assert abs(a - b) <= 0.005, (name, a, b)
    assert float(digital.peak_J2) != float(coarse.peak_J2)
    for name in ("sensor_alarm", "actuator_alarm", "lockup"):
        assert bool(getattr(digital, name)) == bool(getattr(fine, name)), name
    for name in ("sensor_detect_delay", "actuator_detect_delay"):
        a, b = float(getattr(digital, name)), float(getattr(fine, name))
        assert abs(a - b) <= 2e-3, (name, a, b)


def test_float32_loop_agrees_with_float64():
    """The same run in float32: results come back as float64, alarms and delays identical,
    J and estimate peaks within 0.1 %; it is a float32 run (the values are not bitwise the
    float64 ones)."""
    single, double = _short(1e-3, precision="float32").metrics, _short(1e-3).metrics
    assert single.peak_J1.dtype == jnp.float64
    for name in ("peak_J1", "peak_J2", "max_slip_after_1s", "peak_fs_hat", "peak_fa_hat",
                 "stopping_time"):
        a, b = float(getattr(single, name)), float(getattr(double, name))
        assert abs(a - b) <= 1e-3 * abs(b) or (np.isnan(a) and np.isnan(b)), (name, a, b)
    assert float(single.peak_J1) != float(double.peak_J1)
    for name in ("sensor_alarm", "actuator_alarm", "lockup", "sensor_detect_delay",
                 "actuator_detect_delay"):
        a, b = float(getattr(single, name)), float(getattr(double, name))
        assert abs(a - b) <= 1e-6 or (np.isnan(a) and np.isnan(b)), (name, a, b)


def test_vmap_over_keys_matches_single_runs():
    scenario = make_scenario()
    ev = default_evaluation()
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    run = lambda k: simulate_jit(PARAMS, gains(), scenario, k, ev, 1e-3, 1500, LoopConfig())
    batched = jax.vmap(run)(keys).metrics
    single = run(keys[1]).metrics
    np.testing.assert_allclose(batched.peak_J1[1], single.peak_J1, rtol=1e-10)
    assert np.unique(np.asarray(batched.peak_J1)).size == 3     # different noise, different J


def test_checkpointed_gradients_through_the_loop_match_finite_differences():
    """Reverse mode through the loop with ``LoopConfig(checkpoint=True)`` (rematerialised scan
    body) against central differences; ``checkpoint="segment"`` (checkpointed segments of about
    sqrt(n) steps) gives the same gradient to 1e-10.  Reverse mode without checkpointing is
    checked against central differences through the loop in tests/test_tuning_lmi.py (the
    Theorem 1 layer's eps through the simulation)."""
    scenario = make_scenario()
    ev = default_evaluation(start=0.5)
    def loss(target, checkpoint):
        sc = scenario._replace(target=target, noise_scale=0.0, disturbance_scale=0.0)
        return simulate_jit(PARAMS, gains(), sc, jax.random.PRNGKey(0), ev, 1e-3, 1500,
                            LoopConfig(checkpoint=checkpoint)).final.x[0]
    g = jax.grad(lambda t: loss(t, True))(0.1)
    fd = (loss(0.1 + 1e-5, "none") - loss(0.1 - 1e-5, "none")) / 2e-5
    assert np.isfinite(g) and abs(g - fd) <= 1e-4 * abs(fd)
    assert g < 0    # more slip target, more braking, lower speed
    g_segments = jax.grad(lambda t: loss(t, "segment"))(0.1)
    assert abs(float(g_segments) - float(g)) <= 1e-10 * abs(float(g))


@pytest.mark.parametrize("build, match", [
    (lambda: make_fault("spike"), "unknown fault kind"),
    (lambda: make_fault("bias", magnitude=np.nan, channel="actuator"), "magnitude"),
    (lambda: simulate(PARAMS, gains(), make_scenario(actuator=make_fault(
        "bias", onset=30.0, magnitude=-1.0, channel="actuator")), t_final=14.0), "horizon"),
    (lambda: simulate(PARAMS, gains(), make_scenario(), dt=-1e-3), "dt"),
    (lambda: simulate(PARAMS, gains(), make_scenario(), config=LoopConfig(scheme="magic")),
     "scheme"),
    (lambda: simulate(PARAMS, gains(), make_scenario(),
                      gains_meta={"factorization": "slip"}), "factorisation"),
    (lambda: simulate(PARAMS, gains(), make_scenario(),
                      gains_meta={"factorization": "paper", "params_hash": "0" * 64}),
     "another parameter set"),
    (lambda: simulate(PARAMS, gains()._replace(K=jnp.zeros((8, 1, 3))), make_scenario()),
     "gains.K"),
    (lambda: make_scenario(friction_step_time=np.nan), "friction_step_time"),
    (lambda: make_scenario(friction_step_time=-1.0), "friction_step_time"),
    (lambda: make_scenario(friction_step_time=4.0, friction_step_scale=0.0),
     "friction_step_scale"),
    (lambda: make_scenario(friction_step_scale=np.inf), "friction_step_scale"),
    (lambda: simulate(PARAMS, gains(), make_scenario(),
                      config=LoopConfig(scale_friction="ground_speed")), "scale_friction"),
    (lambda: simulate(PARAMS, gains(), make_scenario(),
                      config=LoopConfig(friction="estimated", scale_friction="gps")),
     "scale_friction"),
])
def test_bad_scenario_input_is_refused(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_block_window_scan_equals_per_step_scan_bit_for_bit():
    """``scan_steps`` (ring buffer read/written once per block) gives exactly the per-step
    scan: traces, metrics and final state, through faults and the stop at v_L (inactive
    steps), with t* off the dt grid (interpolated oldest sample), for t* = 20.5 ms (n = 20,
    shorter than the 60-step block) and 250.5 ms (n = 250, longer), batched in one compile."""
    params = make_params(v0=7.0)                          # stops at v_L = 5 m/s within 1.2 s
    scenario = make_scenario(
        sensor=make_fault("oscillation", onset=0.1, magnitude=3.0, frequency=2.0,
                          channel="sensor"),
        actuator=make_fault("bias", onset=0.2, magnitude=-2.0, channel="actuator"))
    config = LoopConfig(window_capacity=260, record_every=1)
    n_steps = 1200
    assert window_block(n_steps) == 60
    g = gains()

    def run(key, window, block):
        ev = default_evaluation(window=window, thresholds=(0.5, 0.5), start=0.05)
        loop = make_loop(params, g, scenario, ev, 1e-3, config)
        spans = fault_spans(scenario, n_steps * loop.dt)
        init = (initial_loop_state(params, g, loop.model, config.window_capacity),
                accumulators_init())
        body = make_body(loop, key, spans, record=True)
        (final, acc), trace = scan_steps(body, init, jnp.arange(n_steps), loop, block)
        return final, finalize(acc, final.x[0] > params.v_L, spans, loop.dt), trace

    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    windows = jnp.asarray([0.0205, 0.2505])
    per_step = jax.jit(jax.vmap(lambda k, w: run(k, w, 1)))(keys, windows)
    blocked = jax.jit(jax.vmap(lambda k, w: run(k, w, 60)))(keys, windows)
    assert not bool(jnp.all(per_step[2].active))          # the stop happened in the horizon
    assert float(jnp.max(per_step[2].J)) > 0
    for a, b in zip(jax.tree_util.tree_leaves(per_step), jax.tree_util.tree_leaves(blocked)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
