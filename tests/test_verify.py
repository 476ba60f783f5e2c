"""Verifier: margins, Clopper-Pearson, requirements TOML, certificate agreement."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import beta

from eabs_jax.closed_loop import default_evaluation
from eabs_jax.verify import Bounds, clopper_pearson_upper
from eabs_jax.verify.requirements import detection_margin
from studies.verify.requirements_file import parse_requirements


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
    """The affine JAX vertex systems reproduce ``synthesis.certificate`` at the nominal
    parameters (Theorems 1 and 2), and the Cholesky verdict of the batch check follows them."""
    from eabs_jax.params import make_params
    from eabs_jax.verify.batch_certificate import batch_certificate, vertex_max_eigs
    from synthesis.vertex_data import observer_lmi, scaling_of, theta_of_model
    from synthesis.scaling import scaled_model
    from synthesis.theorem1 import solve_theorem1
    from synthesis.theorem2 import solve_theorem2

    p = make_params()
    M = scaled_model(p, "paper")
    sc, theta0 = scaling_of(M), theta_of_model(M)
    for theorem, result in (("theorem1", solve_theorem1(M)),
                            ("theorem2", solve_theorem2(M, rho=1.0))):
        d = observer_lmi(M, result, theorem, 1.0, check_region=False)
        ours = np.asarray(jax.jit(lambda q: vertex_max_eigs(d, q, sc, "paper", theta0))(p))[:, 0]
        ref = np.array([v.lmi_max_eig["LMI"] for v in result.certificate.vertices])
        np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-12)
    bc = batch_certificate([d], p, sc, "paper", {"m": np.array([5000.0, 5500.0]),
                                                 "c_b": np.array([2e7, 1e9])}, theta0,
                           eigenvalues=True)
    assert bc.holds[0] and not bc.holds[1]    # a 50x stiffer actuator leaves the certificate
    np.testing.assert_array_equal(bc.holds, bc.max_eig[:, 0] <= -1e-7)


DEFECT_STUDY = """
[study]
loop = "paper"
name = "test: seeded defect"
seed = 1
n = 2
t_final = 1.5
dt = 1e-3
window = 0.2
eval_start = 0.5
lane_width = 2

[gains]
design = "theorem3"

[sample]
mass = { dist = "uniform", low = 4500.0, high = 5500.0 }
v0 = { dist = "uniform", low = 15.0, high = 20.0 }

[runway]
true = "dry"
reported = "dry"

[faults.sensor]
kind = "bias"
onset = 0.8
magnitude = 8.0

[faults.actuator]
kind = "none"

[thresholds]
values = [1.0, 1.0]
"""


def test_seeded_defect_threshold_too_low_is_found_and_replayed(tmp_path):
    """A seeded defect is found: with the detection thresholds divided by 100 the
    verifier's verdict names R1 (false alarms in the fault-free twins), and the counterexample
    it writes replays with the validating ``simulate()`` to the same margin.

    The same functions as ``eabs verify`` (``verdicts``, ``write_counterexample``, ``replay``)
    on the engine's un-vmapped ``sample_outcome``, so the replay reuses its compilations."""
    import tomllib

    from closed_loop_fixtures import gains
    from eabs_jax.batch.sampling import base_key, sample_run
    from eabs_jax.batch.runner import stack_gains
    from eabs_jax.verify.engine import sample_outcome
    from studies.montecarlo.study import load_study
    from studies.verify.counterexample import replay, write_counterexample
    from studies.verify.run import verdicts

    path = tmp_path / "study.toml"
    path.write_text(DEFECT_STUDY)
    study = load_study(path)
    stack = stack_gains([gains()] * 4)             # the session's cached Theorem 3 gains
    scale = 0.01                                   # the seeded defect
    thresholds = np.asarray(study.thresholds.values) * scale
    evaluation = default_evaluation(study.window, thresholds, study.eval_start)
    sample = jax.tree_util.tree_map(np.asarray, sample_run(study.space, base_key(study.seed), 0))
    out = sample_outcome(sample, study.base_params("dry"), stack, evaluation, Bounds(), study.dt,
                         study.n_steps, study.loop)
    margins = np.asarray(out.margins.margin)[None]
    verdict = verdicts(margins, np.asarray(out.margins.applicable)[None], ("R1", "R5"), 0.95)
    assert not verdict["R1"]["holds"] and verdict["R1"]["violations"] == 1
    assert verdict["R5"]["holds"]                  # a threshold does not move the wheel slip
    ce = write_counterexample(tmp_path / "R1_0.toml", study_path=str(path), requirement="R1",
                              margin=margins[0, 0], sample=sample, thresholds=thresholds,
                              bounds=Bounds(), detection="space",
                              defect={"threshold_scale": scale}, origin="test")
    assert tomllib.loads(ce.read_text())["counterexample"]["threshold_scale"] == scale
    rep = replay(ce)
    assert rep.agrees and rep.margin == pytest.approx(margins[0, 0], rel=1e-9) and rep.margin < 0
    # the defect is the cause: with the thresholds as given the same run has no false alarm
    peak_ratio = 1.0 - rep.margin                  # max_t J / (scale J_th)
    assert 1.0 - scale * peak_ratio > 0


def test_gradient_falsifier_beats_its_random_starts_on_a_monotone_margin():
    """Projected descent in normalised coordinates walks to the box corner where a margin
    that decreases in both variables is worst; the random starting points do not get there."""
    from types import SimpleNamespace
    from typing import NamedTuple

    from eabs_jax.verify.falsify import SearchVar, gradient_falsify

    class Point(NamedTuple):
        mass: float
        v0: float

    box = [SearchVar("mass", 4500.0, 5500.0), SearchVar("v0", 40.0, 48.0)]

    def outcome(s, smooth):     # R4-shaped margin, worst (= 0) at the corner (5500, 48)
        m = 2.0 - s.mass / 5500.0 - s.v0 / 48.0
        return SimpleNamespace(margins=SimpleNamespace(margin=jnp.full(7, m)))

    rng = np.random.default_rng(0)
    starts = [Point(*(v.low + rng.uniform() * (v.high - v.low) for v in box)) for _ in range(4)]
    start_margins = [float(outcome(s, False).margins.margin[3]) for s in starts]
    worst = starts[int(np.argmin(start_margins))]
    d = gradient_falsify(outcome, worst, box, "R4", steps=16, learning_rate=0.1)
    assert d.best_margin < min(start_margins)
    assert d.best_margin == pytest.approx(0.0, abs=1e-3)      # reached the corner
    assert np.all(d.best_values <= [v.high for v in box])      # and stayed in the box
