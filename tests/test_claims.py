"""README claims, each pinned by the comparison that makes it a claim (paper scheme vs
estimate scheme, integral vs printed f_a update, slip isolation, thresholds, CLIs, slip
certificates on every runway, checkpointed gradients, the verifier against numpy, the tuner's
selection)."""
import json
from functools import lru_cache
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from closed_loop_fixtures import design_result, gains
from eabs_jax.closed_loop import (LoopConfig, default_evaluation, paper_scenarios, simulate_jit,
                                  thresholds_from_peaks)
from eabs_jax.params import make_params
from studies.cli import main

PARAMS = make_params()
ROOT = Path(__file__).resolve().parents[1]
DT, T_SHORT = 1e-3, 5.0          # the paper's faults start at 3 s (f_s) and 4 s (f_a)
N_STEPS = int(round(T_SHORT / DT))
SCENARIOS = ("fault_free", "a_actuator", "b_sensor", "c_both")


@lru_cache(maxsize=None)
def _runs(factorization="paper", scheme="estimate", calibration=2):
    """Theorem 3 gains of the variant; thresholds ``sup x 1.5`` from ``calibration``
    fault-free runs, then the four paper scenarios on one noise key: scenario -> RunMetrics.
    One compiled program (thresholds and gains are arguments of ``simulate_jit``)."""
    g = gains(factorization, "theorem3")
    scen = paper_scenarios(T_SHORT)
    config = LoopConfig(factorization=factorization, scheme=scheme, window_capacity=502)
    run = lambda s, key, ev: simulate_jit(PARAMS, g, s, key, ev, DT, N_STEPS, config).metrics
    ev = default_evaluation(0.5, (np.inf, np.inf), 1.0)
    keys = jax.random.split(jax.random.PRNGKey(11), calibration)
    peaks = [[float(m.peak_J1), float(m.peak_J2)] for m in
             (run(scen["fault_free"], k, ev) for k in keys)]
    ev = ev._replace(thresholds=jnp.asarray(thresholds_from_peaks(peaks, "sup", 1.5)))
    return {n: run(scen[n], jax.random.PRNGKey(0), ev) for n in SCENARIOS}


def _pattern(runs):
    return {n: (bool(m.sensor_alarm), bool(m.actuator_alarm)) for n, m in runs.items()}


ISOLATED = {"fault_free": (False, False), "a_actuator": (False, True),
            "b_sensor": (True, False), "c_both": (True, True)}


def test_paper_scheme_misses_the_isolation_the_estimate_scheme_achieves():
    """J on the output residuals (``scheme = "paper"``): J1 fires on the actuator-only fault
    (Observer 1 treats f_a as a disturbance) and nothing fires on the sensor-only fault
    (Observer 2 reconstructs it); the estimate scheme on the same gains and noise isolates."""
    paper = _pattern(_runs(scheme="paper"))
    assert paper["a_actuator"] == (True, False), paper
    assert paper["b_sensor"] == (False, False), paper
    assert paper != ISOLATED
    assert _pattern(_runs()) == ISOLATED


def test_slip_factorisation_isolates_like_the_paper_factorisation():
    runs = _runs("slip")
    assert _pattern(runs) == ISOLATED
    for n, (sensor, actuator) in ISOLATED.items():
        for on, delay in ((sensor, runs[n].sensor_detect_delay),
                          (actuator, runs[n].actuator_detect_delay)):
            if on:
                assert 0.0 <= float(delay) <= 0.5, (n, float(delay))


# ----------------------------------------------------------------------------- thresholds
def test_thresholds_sup_and_quantile_from_peaks():
    rng = np.random.default_rng(0)
    peaks = rng.uniform(1.0, 2.0, size=(201, 2))
    np.testing.assert_array_equal(thresholds_from_peaks(peaks, "sup", 1.5),
                                  1.5 * peaks.max(axis=0))
    th = thresholds_from_peaks(peaks, "quantile", false_alarm_rate=0.05)
    above = np.mean(peaks > th, axis=0)          # that fraction of fault-free runs would alarm
    np.testing.assert_allclose(above, 0.05, atol=1.0 / 201)
    for bad, match in (((peaks, "sup", 0.9), "margin"), ((peaks[:, :1], "sup"), "shape"),
                       ((peaks, "quantile", 1.5, 1.0), "false_alarm_rate"),
                       ((peaks, "median"), "unknown threshold mode")):
        with pytest.raises(ValueError, match=match):
            thresholds_from_peaks(*bad)


# ----------------------------------------------------------------------------- CLIs
@pytest.fixture
def cached_design(monkeypatch):
    """``eabs synth`` on the session's cached designs (the CLI's own logic runs unchanged)."""
    import synthesis

    def cached(params, factorization="paper", design="theorem3", fa_update="paper", **kw):
        if kw.get("eps") is None and kw.get("observer_radius") is None and params == PARAMS:
            return design_result(factorization, design, fa_update)
        return synthesis.design.design_gains(params, factorization, design, fa_update, **kw)

    monkeypatch.setattr(synthesis, "design_gains", cached)


@pytest.mark.parametrize("argv, design, outcome", [
    (["--theorem", "3"], "theorem3", None),
    (["--theorem", "3", "--factorization", "slip"], "theorem3", None),
    (["--theorem", "4"], "theorem4", "solved"),
])
def test_synth_cli_theorems_3_and_4_write_certified_artifacts(tmp_path, capsys, cached_design,
                                                              argv, design, outcome):
    from synthesis import load_gains

    out = tmp_path / "g.npz"
    assert main(["synth", *argv, "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["status"] == "certified" and report["design"] == design
    assert report.get("outcome") == outcome
    fact = "slip" if "slip" in argv else "paper"
    _, meta = load_gains(out, params=PARAMS, factorization=fact)
    assert meta["design"] == design
    if outcome:
        assert report["mode"] == "one-step"
        assert main(["synth", *argv]) == 0
        assert "SOLVED (one-step design certified); mode one-step" in capsys.readouterr().out


def test_verify_cli_exit_codes_follow_the_verdicts(tmp_path, capsys, monkeypatch):
    """``eabs verify`` exits 0 when every requirement holds, 1 when one is violated, 2 on bad
    input.  The study and requirements files are the real examples, loaded by the CLI, and the
    verdict table is the CLI's; the batch run is replaced by the real ``verdicts`` on given
    margins and the HTML page by a stub (the run itself is pinned by
    ``test_verify.py::test_seeded_defect_threshold_too_low_is_found_and_replayed``)."""
    import studies.report_html as report_html
    import studies.verify.run as verify_run
    from studies.verify.run import NAMES, verdicts

    margins = {"holds": np.full((4, len(NAMES)), 0.2), "violated": np.full((4, len(NAMES)), 0.2)}
    margins["violated"][2, 0] = -0.1                       # one run violates R1

    def fake_run(study, path, req, out, threshold_scale, gains_scale, progress):
        m = margins["violated" if threshold_scale < 1 else "holds"]
        verdict = verdicts(m, np.ones_like(m, bool), NAMES, 0.95)
        return {"all_hold": all(v["holds"] for v in verdict.values()), "requirements": verdict,
                "plots": [], "counterexamples": []}

    def stub_page(out, report, study):
        page = Path(out) / "report.html"
        page.parent.mkdir(parents=True, exist_ok=True)
        page.write_text("stub")
        return page

    monkeypatch.setattr(verify_run, "run_verify", fake_run)
    monkeypatch.setattr(report_html, "verify_report", stub_page)
    examples = ROOT / "studies/verify/examples"
    args = ["verify", "--requirements", str(examples / "requirements_small.toml"), "--config",
            str(examples / "small_study.toml"), "--out", str(tmp_path), "--quiet"]

    def r1_line():
        return next(line for line in capsys.readouterr().out.split("\n")
                    if line.startswith("R1 "))

    assert main(args) == 0
    assert "holds on all 4" in r1_line()
    assert main(args + ["--threshold-scale", "0.01"]) == 1
    assert "VIOLATED" in r1_line()
    assert main(args + ["--threshold-scale", "-1"]) == 2
    assert "--threshold-scale" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[R9]\nenabled = true\n")
    assert main(["verify", "--requirements", str(bad), *args[3:]]) == 2


# ----------------------------------------------------------------------------- synthesis
@pytest.mark.parametrize("runway", ["dry", "wet", "snow", "ice"])
def test_slip_factorisation_certifies_on_every_runway_preset(runway):
    """``design_gains(make_params(runway), "slip")``: Theorem 1 and the Theorem 3 observer
    pass their independent certificates with the preset as the reported runway."""
    if runway == "dry":
        result = design_result("slip", "theorem3")
    else:
        from synthesis.design import design_gains
        result = design_gains(make_params(runway), "slip", design="theorem3", polytope=None)
    for part in ("theorem1", "theorem3"):
        cert = result.parts[part].certificate
        assert cert.passed and cert.lmi_margin > 0, (runway, part, cert.failures)


# ----------------------------------------------------------------------------- verifier
def test_batch_certificate_equals_numpy_certificate_at_perturbed_parameters():
    """Per sample (mass, peak friction D of the reported curve, actuator stiffness c_b moved
    together), the verifier's largest vertex-LMI eigenvalue from its affine recomputation
    equals the one of ``synthesis.lmi_blocks`` rebuilt in numpy at those parameters (Theorem 1
    projected, Theorem 3 observer, Theorem 3 controller LMI)."""
    from eabs_jax.verify.batch_certificate import batch_certificate, perturbed
    from synthesis.vertex_data import controller_lmi, observer_lmi, scaling_of, theta_of_model
    from synthesis.lmi_blocks import brl_unreduced, project, thm1_system
    from synthesis.scaling import scale_controller, scale_observer, scaled_model
    from synthesis.theorem3 import thm3_systems

    res = design_result("paper", "theorem3")
    M = scaled_model(PARAMS, "paper")
    t1, t3, ctrl = res.parts["theorem1"], res.parts["theorem3"], res.parts["controller"]
    K = np.asarray(res.gains.K)
    lmis = [observer_lmi(M, t1, "theorem1", check_region=False),
            observer_lmi(M, t3, "theorem3", 1.0, K_si=K, check_region=False),
            controller_lmi(M, ctrl)]
    values = {"m": np.array([4500.0, 5000.0, 5600.0]),
              "nominal.D": np.array([0.95, 0.8, 1.05]) * float(PARAMS.nominal.D),
              "c_b": np.array([1.2, 0.7, 3.0]) * float(PARAMS.c_b)}
    bc = batch_certificate(lmis, PARAMS, scaling_of(M), "paper", values, theta_of_model(M),
                           eigenvalues=True)
    W1_s = scale_observer(M.scaling, t1.W)
    Gam3 = np.concatenate(scale_observer(M.scaling, t3.W, t3.V), axis=1)
    Gam3 = np.concatenate([np.zeros((8, 3, 4)), Gam3], axis=1)
    for i in range(3):
        p = perturbed(PARAMS, {k: v[i] for k, v in values.items()})
        Mi = scaled_model(p, "paper")
        R = t1.R
        ref1 = max(np.linalg.eigvalsh(brl_unreduced(t1.P, R.T @ W1_s[q], project(
            thm1_system(Mi, q), R), t1.eps)).max() for q in range(8))
        ref3 = max(np.linalg.eigvalsh(brl_unreduced(t3.P, Gam3[q], s, t3.eps)).max()
                   for q, s in enumerate(thm3_systems(Mi, K, 1.0)))
        K_s = scale_controller(Mi.scaling, K)
        refc = max(np.linalg.eigvalsh(he((Mi.A[q] + Mi.B @ K_s[q]) @ ctrl.Y)).max()
                   for q in range(8))
        ref = np.array([ref1, ref3, refc])
        np.testing.assert_allclose(bc.max_eig[i], ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max(),
                                   err_msg=f"sample {i}")
        np.testing.assert_array_equal(bc.per_lmi[i], ref <= -1e-7)
    assert not np.allclose(bc.max_eig[0], bc.max_eig[2])        # the samples moved the LMIs


def he(X):
    return X + X.T


# ----------------------------------------------------------------------------- tuner
def test_tuner_returns_the_iterate_of_lowest_exact_objective_not_the_last():
    """A fake objective: the surrogate pulls log J1_th from 0 towards 2, the exact objective is
    lowest at log J1_th = 0.9, passed half-way; the tuner returns that iterate (its parameters,
    not the last ones), and with a flat exact objective the earliest."""
    from eabs_jax.tuning.losses import LossWeights, StudyTerms, SurrogateConfig
    from eabs_jax.tuning.optimize import TuneParams, tune_evaluation

    def terms(x):
        z = jnp.zeros(())
        return StudyTerms(x, z, z, z, z, z, z, z)

    def make(flat):
        def objective(tp, cfg=None):
            soft = jnp.sum((tp.log_thresholds - 2.0) ** 2)
            exact = jnp.zeros(()) if flat else (tp.log_thresholds[0] - 0.9) ** 2
            return soft, (terms(soft), terms(jax.lax.stop_gradient(exact)))
        objective.weights = LossWeights()
        objective.surrogate = SurrogateConfig()
        return objective

    tp0 = TuneParams(jnp.zeros(2), jnp.log(jnp.asarray(0.5)))
    res = tune_evaluation(make(False), tp0, steps=16, learning_rate=0.1, log=None)
    exact = [(np.log(h["thresholds"][0]) - 0.9) ** 2 for h in res.history]
    assert res.selected == int(np.argmin(exact)) and 0 < res.selected < 15
    np.testing.assert_allclose(np.exp(np.asarray(res.params.log_thresholds)),
                               res.history[res.selected]["thresholds"], rtol=1e-12)
    assert res.history[-1]["exact_loss"] > res.history[res.selected]["exact_loss"]
    flat = tune_evaluation(make(True), tp0, steps=4, learning_rate=0.1, log=None)
    assert flat.selected == 0
