"""Gradients of the tuning loss agree with central finite differences (float64); the
surrogate tracks the exact metrics (no saturation); the tuner returns the iterate with the
lowest EXACT training objective; an infeasible LMI step is shrunk, never accepted."""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eabs_jax.tuning import (SurrogateConfig, TuneParams, exact_terms, project_thresholds,
                             surrogate_terms, tune_evaluation)
from eabs_jax.tuning.losses import annealed
from eabs_jax.tuning.optimize import _shrunk_step
from tuning_fixtures import TP0, gains, loss_fn, value_and_grads


def _fd(f, tp, leaf, index, h):
    def shifted(s):
        leaves = list(tp)
        leaves[leaf] = leaves[leaf].at[index].add(s) if leaves[leaf].ndim else leaves[leaf] + s
        return float(f(TuneParams(*leaves)))
    return (shifted(h) - shifted(-h)) / (2 * h)


def test_gradient_threshold_and_window_match_central_differences():
    loss, (g, _) = value_and_grads()(TP0, gains())
    assert np.isfinite(float(loss)) and float(loss) > 0
    f = lambda tp: loss_fn()(tp, gains())
    for leaf, index, grad in ((0, 0, g.log_thresholds[0]), (0, 1, g.log_thresholds[1]),
                              (1, (), g.log_window)):
        fd = _fd(f, TP0, leaf, index, 1e-5)
        assert abs(float(grad) - fd) <= 1e-4 * abs(fd) + 1e-10, (leaf, index, float(grad), fd)
        assert abs(fd) > 1e-6          # the check is not vacuous


def test_tuner_anneals_the_temperature_into_the_objective_and_selects_by_the_exact_one():
    """The surrogate temperature falls geometrically over the iterations (0.2 -> 0.05 in
    three) and each iteration's objective is evaluated at that iteration's temperature (the
    fake surrogate is the temperature times a quadratic, so its value tells which temperature
    it saw); the returned iterate is the one of lowest exact objective.  (The study objective
    itself runs through the tuner in ``tests/test_examples.py``, ``eabs tune``.)"""
    from eabs_jax.tuning import LossWeights, StudyTerms

    def terms(x):
        z = jnp.zeros(())
        return StudyTerms(x, z, z, z, z, z, z, z)

    def fake(tp, cfg=None):
        quadratic = jnp.sum((tp.log_thresholds - 2.0) ** 2)
        exact = (tp.log_thresholds[0] - 0.12) ** 2
        soft = cfg.temperature * quadratic
        return soft, (terms(soft), terms(jax.lax.stop_gradient(exact)))

    fake.weights = LossWeights()
    fake.surrogate = SurrogateConfig(temperature=0.2, max_temperature=0.02,
                                     temperature_final=0.05)
    res = tune_evaluation(fake, TuneParams(jnp.zeros(2), jnp.log(jnp.asarray(0.5))), steps=3,
                          learning_rate=0.1, log=None)
    hist = res.history
    assert set(hist[0]["exact"]) == set(hist[0]["surrogate"])
    assert [round(h["temperature"], 12) for h in hist] == [0.2, 0.1, 0.05]
    for h in hist:
        quadratic = float(np.sum((np.log(h["thresholds"]) - 2.0) ** 2))
        np.testing.assert_allclose(h["loss"], h["temperature"] * quadratic, rtol=1e-12)
    exact = [h["exact_loss"] for h in hist]
    assert res.selected == int(np.argmin(exact)) == 1      # neither the first nor the last
    assert np.allclose(np.exp(np.asarray(res.params.log_thresholds)),
                       hist[res.selected]["thresholds"])


class _Trace(NamedTuple):
    t: jnp.ndarray
    J: jnp.ndarray
    active: jnp.ndarray
    xcheck2: jnp.ndarray
    fa_hat: jnp.ndarray
    fs: jnp.ndarray
    fa: jnp.ndarray
    x: jnp.ndarray
    x_r: jnp.ndarray


class _Ev(NamedTuple):
    thresholds: jnp.ndarray
    start: jnp.ndarray


def _synthetic(n=48, steps=1200, dt=1e-3, seed=0):
    """Runs whose sensor-channel J is noise peaking at 0.6-1.1 x the threshold before the onset and a
    ramp of random slope after it (some cross, some do not); the actuator channel stays low."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * dt
    onset = 0.8
    J = np.zeros((n, steps, 2))
    peak = rng.uniform(0.6, 1.1, n)
    J[:, :, 0] = peak[:, None] * (0.95 + 0.05 * np.sin(37 * t + rng.uniform(0, 6, (n, 1))))
    slope = rng.uniform(0.0, 2.5, n)
    after = t >= onset
    J[:, after, 0] = 0.5 + slope[:, None] * (t[after] - onset)
    J[:, :, 1] = 0.1
    z = lambda *s: jnp.zeros(s)
    tr = _Trace(jnp.broadcast_to(jnp.asarray(t), (n, steps)), jnp.asarray(J),
                jnp.ones((n, steps), bool), z(n, steps, 5), z(n, steps, 1), z(n, steps),
                z(n, steps), jnp.ones((n, steps, 4)), jnp.ones((n, steps, 4)))
    onsets = jnp.asarray(np.stack([np.full(n, onset), np.full(n, np.inf)], -1))
    ends = jnp.asarray(np.stack([np.full(n, steps * dt), np.full(n, np.inf)], -1))
    return tr, _Ev(jnp.ones(2), jnp.asarray(0.5)), onsets, ends, dt


def test_surrogate_tracks_the_exact_terms_without_saturating():
    """1.2 s runs at 1 kHz: a survival model would add up ~300 near-threshold samples and
    saturate; the peak-based surrogate stays near the exact rates, and tends to them."""
    tr, ev, on, end, dt = _synthetic()
    hard = exact_terms(tr, ev, on, end, dt, 0.5, 72.0)
    assert 0.05 < float(hard.false_alarm) < 0.5 and 0.05 < float(hard.missed) < 0.9
    gaps = []
    soft_of = jax.jit(lambda cfg: surrogate_terms(tr, ev, on, end, dt, 0.5, 72.0, cfg))
    for T in (0.05, 0.01, 0.002):
        soft = soft_of(SurrogateConfig(temperature=T, max_temperature=T / 10))
        gaps.append(max(abs(float(getattr(soft, k)) - float(getattr(hard, k)))
                        / (1.0 if k != "delay" else float(hard.delay))
                        for k in ("false_alarm", "missed", "delay")))
    assert gaps[0] < 0.2 and gaps[-1] < 0.03 and gaps[-1] < gaps[0], gaps


def test_annealing_schedule_is_geometric_and_optional():
    cfg = SurrogateConfig(temperature=0.1, temperature_final=0.01)
    assert np.allclose([annealed(cfg, k, 3).temperature for k in range(3)], [0.1, 0.1**1.5, 0.01])
    assert annealed(SurrogateConfig(), 5, 10) == SurrogateConfig()


class _Box:
    """A fake synthesis feasible for theta <= 1 only."""

    names = ("eps",)

    def check(self, theta):
        return None if float(theta[0]) <= 1.0 else f"infeasible at {float(theta[0])}"


def test_infeasible_lmi_step_is_halved_until_feasible_and_never_accepted():
    theta, rejected = _shrunk_step(_Box(), np.array([0.5]), np.array([2.0]), 6, None)
    assert float(theta[0]) == 1.0 and [r["scale"] for r in rejected] == [1.0, 0.5]
    theta, rejected = _shrunk_step(_Box(), np.array([1.0]), np.array([3.0]), 2, None)
    assert float(theta[0]) == 1.0 and len(rejected) == 3      # every shrink failed: unchanged


def _downhill_objective():
    """A cheap objective whose gradient always pushes both thresholds and t* down (loss = sum
    of the logs), so a floor is active at every step; ``.weights`` / ``.surrogate`` as the
    tuner expects."""
    from eabs_jax.tuning import LossWeights, StudyTerms

    def objective(tp, cfg=None):
        loss = jnp.sum(tp.log_thresholds) + tp.log_window
        terms = StudyTerms(*([loss] * len(StudyTerms._fields)))
        return loss, (terms, terms)

    objective.weights, objective.surrogate = LossWeights(), SurrogateConfig()
    return objective


def test_fa_guard_projection_keeps_every_iterate_on_its_t_star_floor():
    """The floor depends on t* (here 1 + t*, 0.5 + t*): every iterate, the start included, sits
    on or above the floor of its own t*, and the floor is recorded."""
    floors = lambda window, gains: np.array([1.0 + window, 0.5 + window])
    tp0 = TuneParams(jnp.log(jnp.array([0.8, 3.0])), jnp.log(jnp.asarray(0.4)))
    res = tune_evaluation(_downhill_objective(), tp0, steps=6, learning_rate=0.3, log=None,
                          floors=floors)
    for h in res.history:
        assert np.all(np.asarray(h["thresholds"]) >= floors(h["window"], None) * (1 - 1e-12))
        assert np.allclose(h["floor"], floors(h["window"], None))
    assert np.isclose(res.history[0]["thresholds"][0], 1.4)            # start projected up
    assert np.isclose(res.history[-1]["thresholds"][0], 1.0 + res.history[-1]["window"])
    assert res.history[-1]["window"] < 0.4                            # t* moved, floor followed


def test_invalid_floor_is_refused():
    tp = TuneParams(jnp.zeros(2), jnp.zeros(()))
    for bad in ([0.0, 1.0], [np.nan, 1.0], [1.0]):
        with pytest.raises(ValueError, match="threshold floor"):
            project_thresholds(tp, bad)


def test_window_is_projected_into_its_bounds_not_capped_silently():
    """t* leaves [2 dt, window_max] only by an explicit projection of log t*, recorded in the
    history (the evaluation no longer caps it behind the optimizer's back)."""
    from eabs_jax.tuning.optimize import project_window

    for log_w, expected in ((np.log(5.0), 1.0), (np.log(1e-4), 2e-3), (np.log(0.3), 0.3)):
        tp = project_window(TuneParams(jnp.zeros(2), jnp.asarray(log_w)), (2e-3, 1.0))
        assert np.isclose(float(jnp.exp(tp.log_window)), expected)
    with pytest.raises(ValueError, match="window bounds"):
        project_window(TuneParams(jnp.zeros(2), jnp.zeros(())), (1.0, 0.5))
