"""Options of the runway-robust loop: the on-line friction estimate and the anti-lock guard.

The friction estimate (fuselage equation (1) with the measured ground speed) is checked
against the true friction of the runway; the learnt curve scale against the runway and a sensor fault;
the guard against the unguarded loop where that one locks the wheel.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from closed_loop_fixtures import gains
from eabs_jax.closed_loop import LoopConfig, default_evaluation, make_scenario, simulate
from eabs_jax.params import make_params
from eabs_jax.plant import wheel_slip
from eabs_jax.tyre import friction_coefficient

PARAMS = make_params()
EVAL = default_evaluation(thresholds=(np.inf, np.inf))
#: [J1_th, J2_th] the replayed study landings below were found with: the robustness study's
#: thresholds from 400 calibration landings (before 4,096, ``studies.landing.ROBUST_THRESHOLDS``),
#: so each replay flies the alarms and suspect levels of the run in which it locked.
FOUND_WITH_THRESHOLDS = (2.678, 0.0511)
#: s, the horizon of the replayed 8 s and 20 s landings (each locks by 12.4 s without its
#: remedy), and their trace stride (steps): one horizon and one stride, so that the replays of
#: the robust loop, whatever option they change (a traced level), share one compilation.
REPLAY_HORIZON = 13.0
REPLAY_RECORD_EVERY = 100


def _replay(study, gains, evaluation, run, **options):
    """Landing ``run`` of ``study`` (its sampled runway, mass, faults and noise key; the study
    file reports it dry, as ``gains`` assume) flown with the study's loop and ``options``
    replaced in it (a trace every ``REPLAY_RECORD_EVERY`` steps): ``(sample, simulate
    result)``."""
    from eabs_jax.batch import base_key
    from eabs_jax.batch.sampling import run_params, run_scenario, sample_run

    sample = sample_run(study.space, base_key(study.seed), run)
    return sample, simulate(run_params(study.base_params("dry"), sample), gains,
                            run_scenario(sample, study.reference_bandwidth), sample.key,
                            evaluation, dt=study.dt, t_final=REPLAY_HORIZON,
                            config=study.loop._replace(record_every=REPLAY_RECORD_EVERY,
                                                      **options))


def _run(params, **options):
    config = LoopConfig(record_every=10, **options)
    return simulate(params, gains(), make_scenario(target=0.1), jax.random.PRNGKey(0), EVAL,
                    dt=1e-3, t_final=6.0, config=config)


def _weaker_runway(scale):
    return PARAMS._replace(runway=PARAMS.runway._replace(D=PARAMS.runway.D * scale))


@pytest.mark.parametrize("scale", [0.9, 1.1])
def test_friction_estimate_follows_the_true_friction(scale):
    params = _weaker_runway(scale)
    r = _run(params, friction="estimated")
    t, x, mu_hat = (np.asarray(a) for a in (r.trace.t, r.trace.x, r.trace.mu_hat))
    mu_true = np.asarray(friction_coefficient(wheel_slip(x[:, 0], x[:, 1], params.R),
                                              params.runway))
    braking = (t > 1.5) & np.asarray(r.trace.active)
    error = mu_hat[braking] - mu_true[braking]
    assert braking.sum() > 300
    assert np.sqrt(np.mean(error**2)) < 0.02
    assert abs(np.mean(error)) < 0.005


def test_guard_keeps_the_wheel_rolling_where_the_unguarded_loop_locks(wide_gains):
    """A steeper runway (B x 1.2) and a 60 % loss of actuator effectiveness on 2.5-4 s: when
    the fault ends, the compensated current over-brakes past the peak and the unguarded
    robust loop locks the wheel; the guard releases the brake and the wheel keeps rolling."""
    from eabs_jax.batch.sampling import peak_slip
    from eabs_jax.faults import make_fault

    base = make_params(mu_U=1.3)
    params = base._replace(runway=base.runway._replace(B=base.runway.B * 1.2,
                                                       D=base.runway.D * 1.1))
    fault = make_fault("loss_of_effectiveness", onset=2.5, duration=1.5, magnitude=0.6,
                       channel="actuator")
    scenario = make_scenario(actuator=fault, target=0.8 * float(peak_slip(base.nominal)))
    runs = [simulate(params, wide_gains, scenario, jax.random.PRNGKey(0),
                     default_evaluation(thresholds=(np.inf, np.inf), start=2.0), dt=1e-3,
                     t_final=6.0, config=LoopConfig(record_every=10, friction="estimated",
                                                    guard=guard, guard_margin=0.05))
            for guard in (False, True)]
    unguarded, guarded = runs
    assert bool(unguarded.metrics.lockup)
    assert not bool(guarded.metrics.lockup)
    assert np.asarray(guarded.trace.guard).any()


@pytest.fixture(scope="module")
def wide_gains():
    """The robust design's gains (reported dry): Theorem 3 over the widened friction box
    mu_m in [mu_L, 1.3] and the study's mass box."""
    from studies.landing import robust_gains

    return robust_gains("dry")


def test_curve_scale_learns_the_runway_and_stops_learning_on_a_sensor_fault(wide_gains):
    from eabs_jax.faults import make_fault

    base = make_params(mu_U=1.3)
    params = base._replace(runway=base.runway._replace(D=base.runway.D * 0.8))
    evaluation = default_evaluation(thresholds=(1.5, np.inf), start=2.0)
    config = LoopConfig(record_every=10, friction="estimated")
    fault = make_fault("bias", onset=4.0, magnitude=6.0, channel="sensor")
    runs = {name: simulate(params, wide_gains, make_scenario(sensor=f, target=0.1),
                           jax.random.PRNGKey(1), evaluation, dt=1e-3, t_final=6.0,
                           config=config) for name, f in (("free", None), ("fault", fault))}
    free, faulty = runs["free"], runs["fault"]
    assert abs(float(free.final.friction.scale) - 0.8) < 0.02
    assert not bool(free.metrics.sensor_alarm) and not bool(free.metrics.lockup)
    assert bool(faulty.metrics.sensor_alarm)
    # learnt before the onset, frozen by the alarm: the fault is not read as runway
    assert abs(float(faulty.final.friction.scale) - float(free.final.friction.scale)) < 0.01


def test_momentum_wheel_speed_and_residual_ignore_the_runway_and_see_only_sensor_faults(
        wide_gains):
    """The wheel speed rebuilt from the aircraft's momentum (no wheel-speed sensor, no tyre
    curve) follows the true wheel speed on a runway 20 % weaker and 20 % steeper than reported,
    and a 6 rad/s wheel-speed bias does not move it; the momentum residual J1 stays at the
    noise level without a fault (the paper design's fault-free J1 on such runways reaches
    tens to hundreds) and crosses 2.5 with the bias, while J2 stays quiet.  The loop is the
    robust design of ``studies/examples/robust.toml``: after the J1 alarm the controller
    reads the momentum wheel speed and lambda* moves to ``fallback_target_scale`` x lambda*
    over ``FALLBACK_RAMP`` (1 s)."""
    from eabs_jax.faults import make_fault

    base = make_params(mu_U=1.3)
    params = base._replace(runway=base.runway._replace(B=base.runway.B * 1.2,
                                                       D=base.runway.D * 0.8))
    config = LoopConfig(record_every=10, friction="estimated", scheme="momentum",
                        ftc_sensor="momentum", guard=True, guard_slip="both",
                        guard_release="reference", guard_margin=0.05, brake_feedforward=True,
                        sensor_fallback=True, fallback_target_scale=0.5)
    bias = make_fault("bias", onset=4.0, magnitude=6.0, channel="sensor")
    evaluation = default_evaluation(thresholds=(2.5, np.inf), start=2.0)
    free, faulty = (simulate(params, wide_gains, make_scenario(sensor=f, target=0.1),
                             jax.random.PRNGKey(2), evaluation, dt=1e-3, t_final=6.0,
                             config=config) for f in (None, bias))
    for run in (free, faulty):
        t = np.asarray(run.trace.t)
        error = np.asarray(run.trace.w_momentum) - np.asarray(run.trace.x)[:, 1]
        # well inside the 10 rad/s that the momentum guard allows for (MOMENTUM_SLIP_TOLERANCE)
        assert np.sqrt(np.mean(error[t > 1.0] ** 2)) < 4.0
        assert np.sqrt(np.mean(error[t > 4.0] ** 2)) < 4.0
        assert not bool(run.metrics.lockup)
    J_free, J_fault = np.asarray(free.trace.J), np.asarray(faulty.trace.J)
    t = np.asarray(free.trace.t)
    assert J_free[t > 2.0, 0].max() < 2.0
    assert J_fault[(t > 4.5), 0].min() > 2.5
    alarm = t[np.argmax(J_fault[:, 0] > 2.5)]
    assert 4.0 < alarm < 4.5
    # J2 quiet until the alarm; the switch to the momentum wheel speed is a transient of the
    # actuator channel that stays below the robust study's J2 threshold (0.58)
    assert J_free[t > 2.0, 1].max() < 0.1
    assert J_fault[(t > 2.0) & (t < alarm), 1].max() < 0.1
    assert J_fault[t > 2.0, 1].max() < 0.5
    # the reference slip: lambda* until the alarm, half of it once the sensor is set aside
    x_r = np.asarray(faulty.trace.x_r)
    slip_ref = 1.0 - params.R * x_r[:, 1] / x_r[:, 0]
    np.testing.assert_allclose(slip_ref[(t > 1.0) & (t < alarm)], 0.1, rtol=1e-9)
    ramp = (t > alarm + 0.02) & (t < alarm + 0.98)
    assert np.all(np.diff(slip_ref[ramp]) < 0) and np.all(slip_ref[ramp] > 0.05)
    np.testing.assert_allclose(slip_ref[t > alarm + 1.02], 0.05, rtol=1e-9)
    np.testing.assert_allclose(1.0 - params.R * np.asarray(free.trace.x_r)[t > 1.0, 1]
                               / np.asarray(free.trace.x_r)[t > 1.0, 0], 0.1, rtol=1e-9)


def test_guard_conditions_read_the_chosen_slip_and_widen_the_momentum_margin_at_low_speed():
    from eabs_jax.closed_loop.step import MOMENTUM_SLIP_TOLERANCE, guard_releases

    p = make_params()
    star, margin = 0.1, 0.05
    over = star + margin + 0.01
    tolerance = lambda v: p.R * MOMENTUM_SLIP_TOLERANCE / v  # noqa: E731
    for v, slips, expected in [
            (60.0, (over, 0.0), (True, False, True)),
            (60.0, (0.0, over + tolerance(60.0)), (False, True, True)),
            (60.0, (0.0, over), (False, False, False)),      # inside the momentum tolerance
            (10.0, (0.0, over + tolerance(60.0)), (False, False, False)),  # wider when slow
            (10.0, (0.0, over + tolerance(10.0)), (False, True, True))]:
        got = tuple(bool(guard_releases(slips[0], slips[1], v, star, margin, name, p))
                    for name in ("controller", "momentum", "both"))
        assert got == expected, (v, slips)


def test_every_numeric_option_is_a_traced_level_and_the_structure_keeps_the_rest():
    """``split_levels``: the float options of ``LoopConfig`` are exactly its levels (so a new
    numeric option is traced, not compiled per value), taken off the static structure, which
    keeps every mode, switch and size; ``where_level`` chooses in Python for constant levels."""
    from eabs_jax.closed_loop import ROBUST_LOOP
    from eabs_jax.closed_loop.config import LEVEL_FIELDS, split_levels
    from eabs_jax.estimation import where_level

    defaults = LoopConfig()._asdict()
    assert set(LEVEL_FIELDS) == {k for k, v in defaults.items() if type(v) is float}
    config = LoopConfig(**ROBUST_LOOP)
    structure, levels = split_levels(config)
    assert levels._asdict() == {k: float(getattr(config, k)) for k in LEVEL_FIELDS}
    assert all(getattr(structure, k) is None for k in LEVEL_FIELDS)
    assert all(getattr(structure, k) == v for k, v in config._asdict().items()
               if k not in LEVEL_FIELDS)
    # one structure for every level: the key of one compiled loop
    other = config._replace(sensor_suspect=0.0, guard_deceleration=0.0, target_scale=0.9)
    assert split_levels(other)[0] == structure and hash(split_levels(other)[0]) == hash(structure)
    assert split_levels(other)[1] != levels
    assert where_level(True, 1.5, 2.0) == 1.5 and type(where_level(False, 1.5, 2.0)) is float
    assert float(where_level(jnp.asarray(False), 1.5, 2.0)) == 2.0


def test_robust_loop_constant_is_the_committed_robust_study_loop():
    """``ROBUST_LOOP`` (what ``eabs bench`` and the GPU script time) is the ``[loop]`` of the
    committed robustness study, key for key, the rest at the defaults."""
    from pathlib import Path

    from eabs_jax.closed_loop import ROBUST_LOOP
    from studies.montecarlo.study import load_study

    root = Path(__file__).resolve().parents[1]
    for path in ("studies/examples/robust.toml", "studies/bench/gpu_study.toml",
                 "studies/bench/cpu_study.toml"):
        loop = load_study(root / path).loop
        expected = LoopConfig(**ROBUST_LOOP)._replace(window_capacity=loop.window_capacity)
        assert loop == expected, path


@pytest.mark.parametrize("step", [0.7, 1.3])
def test_robust_loop_tracks_a_30_percent_friction_step_without_a_sensor_alarm(wide_gains, step):
    """The robust loop (``ROBUST_LOOP``, thresholds of the committed robustness study) on a dry
    runway whose friction changes by 30 % at 4 s, down (a wet patch) and up: the curve scale
    moves to the new friction, J1 stays below its threshold (the change is not read as a
    wheel-speed sensor fault), J2 stays below half its threshold and the wheel keeps rolling.  Seed 3 has the
    largest J1 of seeds 0-5 (J1 peaks 0.94-1.65; 3.5 s after the step the scale has gone
    58-100 % of the way: while J1 is above a quarter of its threshold the scale does not learn,
    so that a sensor fault is not learnt as runway)."""
    from eabs_jax.batch.sampling import peak_slip
    from eabs_jax.closed_loop import ROBUST_LOOP

    params = make_params(mu_U=1.3)
    from studies.landing import ROBUST_THRESHOLDS

    thresholds = ROBUST_THRESHOLDS   # docs/results/robust/README.md, robust design
    scenario = make_scenario(target=0.8 * float(peak_slip(params.nominal)),
                             friction_step_time=4.0, friction_step_scale=step)
    run = simulate(params, wide_gains, scenario, jax.random.PRNGKey(3),
                   default_evaluation(thresholds=thresholds, start=2.0), dt=1e-3, t_final=8.0,
                   config=LoopConfig(record_every=10, **ROBUST_LOOP))
    t, J = np.asarray(run.trace.t), np.asarray(run.trace.J)
    scale, mu_peak = np.asarray(run.trace.friction_scale), np.asarray(run.trace.mu_peak)
    # the plant's curve changed at 4 s (the peak scales with it)
    np.testing.assert_allclose(mu_peak[t >= 4.0] / mu_peak[t < 4.0].max(), step, rtol=1e-12)
    np.testing.assert_allclose(mu_peak[t < 4.0], mu_peak[0], rtol=1e-12)
    # learnt before the change, then at least half of the way to it 3.5 s later
    assert abs(np.median(scale[(t > 3.0) & (t < 4.0)]) - 1.0) < 0.03
    assert abs(scale[t >= 7.5].mean() - step) < 0.5 * abs(1.0 - step)
    assert J[t >= 2.0, 0].max() < 0.65 * thresholds[0]
    assert J[t >= 2.0, 1].max() < 0.5 * thresholds[1]
    assert not bool(run.metrics.sensor_alarm) and not bool(run.metrics.actuator_alarm)
    assert not bool(run.metrics.lockup)


#: Largest relative error of the estimated curve at the operating slip from 0.5 s after brake
#: application (docs/results/friction/README.md): 5 % on every preset but ice, where the
#: ground-speed noise (sigma_v) bounds what 0.5 s of deceleration can tell (measured 6.7-8.4 %).
FRICTION_BOUND = {"dry": 0.05, "wet": 0.05, "snow": 0.05, "burckhardt_dry": 0.05, "ice": 0.09}


@pytest.mark.parametrize("preset", list(FRICTION_BOUND))
def test_friction_estimate_at_the_operating_slip_within_half_a_second(preset):
    """The robust loop (its curve scale learnt from the ground-speed-only estimate at
    4.5 rad/s) on each preset with a true peak 20 % below the report: the estimated curve at
    the true slip, ``c MF_reported(lambda)``, is within ``FRICTION_BOUND`` of the friction the
    runway returns from 0.5 s after the brake is applied (t = 0) to the end of the run."""
    from eabs_jax.batch.sampling import peak_slip
    from eabs_jax.closed_loop import ROBUST_LOOP
    from eabs_jax.tyre import magic_formula
    from studies.landing import ROBUST_THRESHOLDS, robust_gains

    reported = "dry" if preset == "burckhardt_dry" else preset
    params = make_params(preset, nominal=reported, mu_U=1.3)
    curve = params.runway
    params = params._replace(runway=curve._replace(D=0.8 * curve.D, c1=0.8 * curve.c1,
                                                   c3=0.8 * curve.c3))
    config = LoopConfig(record_every=5, **ROBUST_LOOP)
    gains_reported = robust_gains(reported)
    run = simulate(params, gains_reported,
                   make_scenario(target=0.8 * float(peak_slip(params.nominal))),
                   jax.random.PRNGKey(0),
                   default_evaluation(thresholds=ROBUST_THRESHOLDS, start=2.0),
                   dt=1e-3, t_final=1.5, config=config)
    t, x = np.asarray(run.trace.t), np.asarray(run.trace.x)
    slip = np.asarray(wheel_slip(x[:, 0], x[:, 1], params.R))
    estimate = np.asarray(run.trace.friction_scale) * np.asarray(magic_formula(slip,
                                                                               params.nominal))
    braking = t >= 0.5
    mu_true = np.asarray(run.trace.mu_true)[braking]
    error = np.abs(estimate[braking] - mu_true) / mu_true
    assert np.asarray(run.trace.active).all()
    assert error.max() < FRICTION_BOUND[preset]
    # on the magic-formula presets the reported curve alone is 20 % off: the learnt scale
    # is what brings the estimate there (Burckhardt's curve has another shape)
    if preset != "burckhardt_dry":
        assert abs(float(run.final.friction.scale) - 0.8) < FRICTION_BOUND[preset]


def test_deceleration_guard_keeps_the_wheels_of_the_studys_lock_ups_rolling(wide_gains):
    """Three landings of the committed robustness study (``robust.toml``, seed 2) that locked
    without the deceleration release: 9385 (dry, sensor and actuator drift) and 8344
    (Burckhardt's surface, sensor drift and an actuator bias that ends after the sensor alarm),
    where in the degraded mode the slip guards read the lagging momentum wheel speed, and 9903
    (Burckhardt's surface, a stuck sensor and an actuator oscillation), where the stuck sensor
    hides the wheel and only the release on the momentum wheel speed's deceleration sees it.
    With the release (measured wheel speed, and the momentum one in the degraded mode) none
    locks (flown to the replays' 13 s, past the study's 8 s).  (Both loops fly without the
    curve scale's elasticity gate, as they did then: the gate alone keeps 9385 rolling
    too.)"""
    from pathlib import Path

    from eabs_jax.closed_loop import ROBUST_LOOP
    from studies.landing import ROBUST_EVAL_START
    from studies.montecarlo.study import load_study

    study = load_study(Path(__file__).resolve().parents[1] / "studies/examples/robust.toml")
    evaluation = default_evaluation(study.window, FOUND_WITH_THRESHOLDS, ROBUST_EVAL_START)
    for run in (9385, 8344, 9903):
        results = {}
        for decel in (0.0, ROBUST_LOOP["guard_deceleration"]):
            sample, results[decel] = _replay(
                study, wide_gains, evaluation, run, guard_deceleration=decel,
                sensor_suspect=ROBUST_LOOP["sensor_suspect"] if decel else 0.0,
                learn_elasticity=0.0)
            assert int(sample.reported) == 0              # reported dry: the wide_gains preset
        assert bool(results[0.0].metrics.lockup), run
        assert not bool(results[ROBUST_LOOP["guard_deceleration"]].metrics.lockup), run


def test_suspect_sensor_release_keeps_a_stuck_sensors_hidden_wheel_rolling(wide_gains):
    """Landing 6642 of the committed robustness study (Burckhardt's surface, the wheel-speed
    sensor stuck at 5.92 s, no actuator fault) locked in a 10,000-landing run whose calibration
    gave J1_th 3.17: the stuck reading hides the wheel running into lock 0.6 s later, just
    before the alarm.  With the deceleration release also on the momentum wheel speed while J1
    is above half its threshold (``sensor_suspect``) the wheel keeps rolling."""
    from pathlib import Path

    from eabs_jax.closed_loop import ROBUST_LOOP
    from studies.landing import ROBUST_EVAL_START
    from studies.montecarlo.study import load_study

    study = load_study(Path(__file__).resolve().parents[1] / "studies/examples/robust.toml")
    evaluation = default_evaluation(study.window, (3.173, 1.145), ROBUST_EVAL_START)
    from eabs_jax.faults import FAULT_KINDS

    from eabs_jax.closed_loop.simulate import _simulate_levels

    locked = {}
    programs = _simulate_levels._cache_size()
    for suspect in (0.0, ROBUST_LOOP["sensor_suspect"]):
        sample, result = _replay(study, wide_gains, evaluation, 6642, sensor_suspect=suspect)
        assert int(sample.reported) == 0 and int(sample.sensor.kind) == FAULT_KINDS["stuck"]
        assert bool(result.metrics.sensor_alarm)
        locked[suspect] = bool(result.metrics.lockup)
    assert locked == {0.0: True, ROBUST_LOOP["sensor_suspect"]: False}
    # the suspect fraction is a traced level: both replays ran one compiled loop (none when
    # another replay of this module compiled it first)
    assert _simulate_levels._cache_size() - programs <= 1


def test_low_speed_suspect_keeps_the_wheels_of_sensors_stuck_before_their_alarm_rolling(
        wide_gains):
    """Two landings of the 20 s speed study (``studies/bench/cpu_study.toml``, seed 2, both on
    Burckhardt's surface) whose wheel-speed sensor sticks at 14-20 m/s: the wheel runs into lock
    0.3 s later, before J1's alarm, while J1 is still below half its threshold.  With the
    suspect fraction falling from 0.5 to 0.3 x 0.5 of the threshold between 20 and 10 m/s
    (``sensor_suspect_low_speed``) the deceleration release reads the momentum wheel speed in
    time and both keep rolling."""
    from pathlib import Path

    from eabs_jax.closed_loop import ROBUST_LOOP
    from eabs_jax.faults import FAULT_KINDS
    from studies.landing import ROBUST_EVAL_START
    from studies.montecarlo.study import load_study

    study = load_study(Path(__file__).resolve().parents[1] / "studies/bench/cpu_study.toml")
    assert study.loop.sensor_suspect_low_speed == ROBUST_LOOP["sensor_suspect_low_speed"]
    evaluation = default_evaluation(study.window, FOUND_WITH_THRESHOLDS, ROBUST_EVAL_START)
    low = ROBUST_LOOP["sensor_suspect_low_speed"]
    locked = {}
    for run in (16592, 39870):
        for fraction in (0.0, low):
            sample, result = _replay(study, wide_gains, evaluation, run,
                                     sensor_suspect_low_speed=fraction)
            assert int(sample.runway) == 4 and int(sample.sensor.kind) == FAULT_KINDS["stuck"]
            locked[run, fraction] = bool(result.metrics.lockup)
    assert locked == {(16592, 0.0): True, (16592, low): False,
                      (39870, 0.0): True, (39870, low): False}


@pytest.mark.parametrize("preset", ["dry", "wet", "snow"])
def test_curve_is_flat_where_the_elasticity_of_the_reported_curve_is_small(preset):
    """``curve_is_flat`` against a central finite difference of ``ln mu`` in ``ln lambda`` (an
    independent oracle of the elasticity) on a slip grid from 0 to past the peak; slips at or
    below zero (a sensor reading the wheel faster than the aircraft) are never flat."""
    from eabs_jax.estimation import curve_is_flat
    from eabs_jax.tyre import RUNWAY_PRESETS, magic_formula

    curve = RUNWAY_PRESETS[preset]
    slips = np.linspace(0.005, 0.6, 400)
    h = 1e-6
    elasticity = (np.log(np.asarray(magic_formula(slips * np.exp(h), curve)))
                  - np.log(np.asarray(magic_formula(slips * np.exp(-h), curve)))) / (2 * h)
    for bound in (0.3, 0.1):     # wet's curve falls past its peak steeper than 0.1
        flat = np.asarray(curve_is_flat(jnp.asarray(slips), curve, bound))
        clear = np.abs(np.abs(elasticity) - bound) > 1e-4
        np.testing.assert_array_equal(flat[clear], (np.abs(elasticity) < bound)[clear])
        assert flat.any() and (~flat).any()
    assert not np.asarray(curve_is_flat(jnp.asarray([-0.2, -1e-3, 0.0]), curve, 0.3)).any()


def test_elasticity_gate_keeps_a_faulty_sensors_slip_out_of_the_curve_scale(wide_gains):
    """Two landings of the 20 s speed study (``studies/bench/cpu_study.toml``, seed 2, both on
    Burckhardt's surface) that locked with the loop of 2026-12-24 before its elasticity gate:
    74738 (the sensor stuck at 5.2 s, an actuator pulse from 5.45 to 7.88 s; the wheel locks at
    8 m/s when the pulse ends) and 68800 (a sensor drift from 5.96 s with a 46 % loss of
    actuator effectiveness; locks at 5.2 m/s in the degraded mode).  In both, before J1 rose
    past its learning gate, the curve scale learnt the faulty sensor's too small slip, on the
    steep part of the curve where the weakened brake held the wheel, as a runway 12-21 %
    grippier, and the degraded mode's clamp-force target stayed that much too high.  With the
    scale learning only where the reported curve's elasticity is below 0.3
    (``learn_elasticity``) the scale stays within 2 % of its brake-application value and both
    wheels keep rolling."""
    from pathlib import Path

    from eabs_jax.closed_loop import ROBUST_LOOP
    from studies.landing import ROBUST_EVAL_START
    from studies.montecarlo.study import load_study

    study = load_study(Path(__file__).resolve().parents[1] / "studies/bench/cpu_study.toml")
    assert study.loop.learn_elasticity == ROBUST_LOOP["learn_elasticity"]
    evaluation = default_evaluation(study.window, FOUND_WITH_THRESHOLDS, ROBUST_EVAL_START)
    locked, scale_rise = {}, {}
    for run in (74738, 68800):                 # lock at 7.96 s and 12.36 s
        for bound in (0.0, ROBUST_LOOP["learn_elasticity"]):
            sample, result = _replay(study, wide_gains, evaluation, run,
                                     learn_elasticity=bound)
            assert int(sample.runway) == 4 and bool(result.metrics.sensor_alarm)
            locked[run, bound] = bool(result.metrics.lockup)
            t, scale = np.asarray(result.trace.t), np.asarray(result.trace.friction_scale)
            scale_rise[run, bound] = scale.max() / scale[(t > 1.5) & (t < 2.0)].mean() - 1.0
    bound = ROBUST_LOOP["learn_elasticity"]
    assert locked == {(74738, 0.0): True, (74738, bound): False,
                      (68800, 0.0): True, (68800, bound): False}
    assert min(scale_rise[run, 0.0] for run in (74738, 68800)) > 0.1
    assert max(scale_rise[run, bound] for run in (74738, 68800)) < 0.02


def test_degraded_mode_keeps_the_blind_wheels_of_the_full_stop_study_rolling(wide_gains):
    """Two landings of the 20 s speed study (``studies/bench/cpu_study.toml``, seed 2) that
    locked in the degraded mode with the degraded target 0.8 x lambda*, the wheel-speed sensor
    stuck and set aside, at 5-7 m/s: 7560 (an actuator bias ends at 8.32 s while its estimate
    still cancels it, and the clamp force overshoots its reference) and 3452 (a re-application
    at 5.5 m/s).  The release on the measured clamp force above its reference
    (``fallback_force_margin = 0.05``) keeps the first rolling, not the second; the robust
    loop's degraded target, 0.8 x lambda* above 20 m/s falling to 0.6 x lambda* at 10 m/s
    (``fallback_low_speed_scale``), keeps both rolling.  (The two 0.8 designs fly as they did
    then, the curve scale learnt at every slip: with the elasticity gate 3452 rolls at 0.8.)"""
    from pathlib import Path

    from eabs_jax.closed_loop import ROBUST_LOOP
    from eabs_jax.faults import FAULT_KINDS
    from studies.landing import ROBUST_EVAL_START
    from studies.montecarlo.study import load_study

    study = load_study(Path(__file__).resolve().parents[1] / "studies/bench/cpu_study.toml")
    evaluation = default_evaluation(study.window, FOUND_WITH_THRESHOLDS, ROBUST_EVAL_START)
    constant = dict(fallback_low_speed_scale=0.0,       # the same target at every speed,
                    learn_elasticity=0.0)               # and the scale learnt at every slip
    designs = {"target 0.8": dict(fallback_target_scale=0.8, **constant),
               "target 0.8, force release": dict(fallback_target_scale=0.8,
                                                 fallback_force_margin=0.05, **constant),
               "robust loop": {k: ROBUST_LOOP[k] for k in ("fallback_target_scale",
                                                           "fallback_low_speed_scale")}}
    locked = {}
    for run in (7560, 3452):
        for name, options in designs.items():
            sample, result = _replay(study, wide_gains, evaluation, run, **options)
            assert int(sample.reported) == 0 and int(sample.sensor.kind) == FAULT_KINDS["stuck"]
            assert bool(result.metrics.sensor_alarm), (run, name)
            locked[run, name] = bool(result.metrics.lockup)
    assert locked == {(7560, "target 0.8"): True, (7560, "target 0.8, force release"): False,
                      (7560, "robust loop"): False, (3452, "target 0.8"): True,
                      (3452, "target 0.8, force release"): True, (3452, "robust loop"): False}


def test_release_force_keeps_the_pad_on_the_disc_while_the_guard_releases():
    """``guard_release_force``: the releases of the robust loop on ice reported as dry track
    3 kN instead of zero clamp force.  Tracking zero overshoots it and lifts the pad off (the
    default loop: Pa about -3.8 kN in this landing, where the plant's contact force is
    max(Pa, 0) and the observers' model stays linear); with the release force the clamp force
    stays on the disc through every release."""
    from eabs_jax.closed_loop import design_loop, design_params
    from studies.landing import robust_gains

    params = design_params("robust", "ice", "dry", v0=40.0, w0=40.0 / PARAMS.R)
    run = simulate(params, robust_gains("dry"), make_scenario(target=0.1), jax.random.PRNGKey(0),
                   default_evaluation(0.5, (np.inf, np.inf), 2.0), t_final=1.5,
                   config=design_loop("robust", record_every=1, guard_release_force=3000.0))
    guard, Pa = np.asarray(run.trace.guard), np.asarray(run.trace.x[:, 2])
    assert guard.sum() > 100 and not bool(run.metrics.lockup)    # the guard does release
    assert Pa.min() > -50.0, Pa.min()


def test_observer_contact_keeps_the_actuator_estimate_quiet_while_the_pad_is_off_the_disc():
    """``observer_contact``: the same landing (ice reported as dry, releases to zero clamp
    force) lifts the pad off by more than 3 kN, and with the contact in the observers' model
    the actuator-fault estimate stays at its noise level (the linear model's is about -2.7 A
    in this landing, J2 0.70 against 0.014 here)."""
    from eabs_jax.closed_loop import design_loop, design_params
    from studies.landing import robust_gains

    params = design_params("robust", "ice", "dry", v0=40.0, w0=40.0 / PARAMS.R)
    run = simulate(params, robust_gains("dry"), make_scenario(target=0.1), jax.random.PRNGKey(0),
                   default_evaluation(0.5, (np.inf, np.inf), 2.0), t_final=1.5,
                   config=design_loop("robust", record_every=1, observer_contact=True))
    Pa, fa_hat = np.asarray(run.trace.x[:, 2]), np.asarray(run.trace.fa_hat)
    assert Pa.min() < -3000.0                        # the release lifts the pad off
    assert np.abs(fa_hat).max() < 0.1, np.abs(fa_hat).max()
    assert float(np.asarray(run.trace.J)[500:, 1].max()) < 0.05
