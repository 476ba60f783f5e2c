"""Fault library: each kind's signal, windows, smooth edges, validation."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eabs_jax.faults import FAULT_KINDS, fault_signal, fault_window, latch, make_fault


def test_each_kind_matches_its_formula():
    t = jnp.array([0.5, 1.5, 2.5, 3.5])
    kw = dict(onset=1.0, duration=2.0, magnitude=3.0, frequency=0.5)
    inside = np.array([0.0, 1.0, 1.0, 0.0])
    since = np.asarray(t) - 1.0
    expected = {
        "none": np.zeros(4),
        "bias": 3.0 * inside,
        "pulse": 3.0 * inside,
        "drift": 3.0 * since * inside,
        "oscillation": 3.0 * np.sin(2 * np.pi * 0.5 * since) * inside,
    }
    for kind, want in expected.items():
        got = fault_signal(make_fault(kind, channel="actuator", **kw), t)
        np.testing.assert_allclose(got, want, atol=1e-12, err_msg=kind)
    loe = make_fault("loss_of_effectiveness", onset=1.0, duration=2.0, magnitude=0.25,
                     channel="actuator")
    np.testing.assert_allclose(fault_signal(loe, t, command=8.0), -2.0 * inside)


def test_stuck_sensor_holds_the_onset_value():
    profile = make_fault("stuck", onset=1.0)
    latched = 0.0
    for t, w in [(0.0, 10.0), (0.5, 9.0), (1.0, 8.0), (1.5, 7.0), (2.0, 6.0)]:
        latched = latch(profile, t, w, latched)
        reading = w + fault_signal(profile, t, true_value=w, latched=latched)
    assert float(latched) == 8.0 and float(reading) == 8.0


def test_smooth_edges_are_differentiable_in_onset():
    def energy(onset):
        profile = make_fault("bias", onset=1.0, duration=1.0, magnitude=2.0, edge=0.05,
                             channel="actuator")._replace(onset=onset)
        t = jnp.linspace(0.0, 3.0, 3001)
        return jnp.sum(fault_signal(profile, t) * t) * 1e-3
    grad = jax.grad(energy)(1.0)
    fd = (energy(1.0 + 1e-5) - energy(1.0 - 1e-5)) / 2e-5
    assert np.isfinite(grad) and abs(grad - fd) < 1e-6 * max(1.0, abs(fd))
    # shifting a 2-amplitude, 1 s pulse later by d raises sum f t dt by ~2 d
    assert abs(grad - 2.0) < 0.05


def test_window_hard_edges():
    profile = make_fault("bias", onset=1.0, duration=0.5, magnitude=1.0, channel="actuator")
    np.testing.assert_array_equal(fault_window(profile, jnp.array([0.99, 1.0, 1.49, 1.5])),
                                  [0, 1, 1, 0])


@pytest.mark.parametrize("kwargs, match", [
    (dict(kind="spike"), "unknown fault kind"),
    (dict(kind="bias", magnitude=np.nan), "magnitude"),
    (dict(kind="bias", onset=20.0, horizon=14.0), "horizon"),
    (dict(kind="bias", duration=0.0), "duration"),
    (dict(kind="loss_of_effectiveness", channel="sensor"), "actuator channel only"),
    (dict(kind="stuck", channel="actuator"), "sensor channel only"),
    (dict(kind="loss_of_effectiveness", magnitude=2.0, channel="actuator"), r"\[0, 1\]"),
])
def test_bad_faults_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_fault(**kwargs)


def test_kind_codes_are_unique():
    assert len(set(FAULT_KINDS.values())) == len(FAULT_KINDS)
