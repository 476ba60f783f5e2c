"""Verifier (issue 7): margins, Clopper-Pearson, requirements TOML, certificate agreement."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import beta

from eabs_jax.closed_loop import default_evaluation
from eabs_jax.verify import Bounds, clopper_pearson_upper
from eabs_jax.verify.requirements import detection_margin
from studies.verify.config import parse_requirements


def test_clopper_pearson():
    assert clopper_pearson_upper(0, 100) == pytest.approx(1 - 0.05 ** (1 / 100))
    assert clopper_pearson_upper(3, 50) == pytest.approx(beta.ppf(0.95, 4, 47))
    assert clopper_pearson_upper(5, 5) == 1.0


def test_requirements_toml_defaults_and_errors():
    cfg = parse_requirements({})
    assert cfg.bounds == Bounds() and cfg.enabled == ("R1", "R2", "R3", "R4", "R5", "R6", "R7")
    cfg = parse_requirements({"R5": {"lambda_lock": 0.2}, "R6": {"enabled": False}})
    assert cfg.bounds.lambda_lock == 0.2 and "R6" not in cfg.enabled
    for bad, word in (({"R5": {"lambda": 1}}, "R5"), ({"R9": {}}, "R9"),
                      ({"verify": {"detection": "x"}}, "detection"),
                      ({"R2": {"t_det": -1.0}}, "t_det")):
        with pytest.raises(ValueError, match=word):
            parse_requirements(bad)


class _Trace:
    """The StepSignals fields detection_margin reads."""

    def __init__(self, t, J):
        self.t, self.J, self.active = t, J, jnp.ones_like(t, bool)


def test_detection_margin_space_and_time():
    dt = 1e-3
    t = jnp.arange(0.0, 4.0, dt)
    ramp = jnp.clip((t - 2.0) / 0.5, 0.0, None)          # J/J_th crosses 1 at t = 2.5 s
    trace = _Trace(t, jnp.stack([ramp, jnp.zeros_like(t)], axis=1))
    ev = default_evaluation(0.5, (1.0, 1.0), 1.0)
    b = Bounds(t_det=0.8)
    space = detection_margin(trace, 2.0, 1.0, 0, ev, b, "space", False)
    assert float(space) == pytest.approx(0.8 / 0.5 - 1.0, abs=5e-3)
    hard = detection_margin(trace, 2.0, 1.0, 0, ev, b, "time", False)
    assert float(hard) == pytest.approx(0.8 - 0.5, abs=2e-3)
    soft = detection_margin(trace, 2.0, 1.0, 0, ev, b._replace(temperature=1e-3), "time", True)
    assert float(soft) == pytest.approx(float(hard), abs=5e-3)
    # never detected: negative in both modes, and the soft delay has a gradient in the onset
    never = detection_margin(trace, 2.0, 1.0, 1, ev, b, "space", False)
    assert float(never) == -1.0
    g = jax.grad(lambda th: detection_margin(trace, 2.0, th, 0, ev, b, "time", True))(1.0)
    assert np.isfinite(float(g)) and float(g) < 0   # a higher threshold detects later


def test_certificate_agrees_with_numpy_certificate_at_nominal():
    from eabs_jax.params import make_params
    from eabs_jax.verify.certificate import (batch_certificate, lmi_data_from_observer,
                                             scaling_of, vertex_max_eigs)
    from synthesis.scaling import scaled_model
    from synthesis.theorem1 import solve_theorem1
    from synthesis.theorem2 import solve_theorem2

    p = make_params()
    M = scaled_model(p, "paper")
    sc = scaling_of(M)
    for theorem, result in (("theorem1", solve_theorem1(M)),
                            ("theorem2", solve_theorem2(M, rho=1.0))):
        d = lmi_data_from_observer(M, result, theorem, 1.0)
        ours = np.asarray(vertex_max_eigs(d, p, sc, "paper"))[:, 0]
        ref = np.array([v.lmi_max_eig["LMI"] for v in result.certificate.vertices])
        np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-12)
    bc = batch_certificate([d], p, sc, "paper", {"m": np.array([5000.0, 5500.0]),
                                                 "c_b": np.array([2e7, 1e9])})
    assert bc.holds[0] and not bc.holds[1]    # a 50x stiffer actuator leaves the certificate
