"""design_gains, Theorem 3 (two-step), the controller LMI, the artifact and `eabs synth`."""
import json

import numpy as np
import pytest

from closed_loop_fixtures import gains
from eabs_jax.params import make_params
from studies.cli import main
from synthesis import SynthesisError, design_gains, load_gains, save_gains
from synthesis.controller import CONTROLLED, design_controller
from synthesis.scaling import scaled_model
from synthesis.theorem3 import solve_theorem3

PARAMS = make_params()


@pytest.mark.parametrize("factorization", ["paper", "slip"])
def test_controller_is_certified_and_leaves_speed_alone(factorization):
    M = scaled_model(PARAMS, factorization)
    ctrl = design_controller(M, decay=20.0)
    assert ctrl.ok and ctrl.lmi_max_eig < 0
    np.testing.assert_array_equal(ctrl.K[:, :, 0], 0.0)          # speed is not reachable
    for q in range(8):
        X = M.A[q] + M.B @ np.einsum("ij,jk->ik", ctrl.K[q], np.linalg.inv(M.scaling.Tx))
        assert np.all(np.linalg.eigvals(X).real < 0)
        sub = np.linalg.eigvals(X[np.ix_(CONTROLLED, CONTROLLED)])
        assert np.all(sub.real <= -20.0 * (1 - 1e-4))             # the decay the LMI asks for


@pytest.mark.parametrize("factorization", ["paper", "slip"])
def test_theorem3_residual_and_spectra(factorization):
    M = scaled_model(PARAMS, factorization)
    K = design_controller(M, decay=20.0).K
    from synthesis.design import observer_region
    result = solve_theorem3(M, K, 1.0, region=observer_region(M))
    cert = result.certificate
    assert cert.passed and cert.lmi_margin > 0 and cert.min_eig_P > 0
    slowest = max(v.slowest.real for v in cert.vertices)
    if factorization == "paper":
        assert abs(slowest + PARAMS.B_w / PARAMS.J_w) < 1e-6      # the fixed mode is there
    else:
        assert slowest < 0


def test_default_gains_shapes_and_artifact_round_trip(tmp_path):
    result = design_gains(PARAMS, "paper", design="theorem3")
    path = tmp_path / "g.npz"
    meta = save_gains(path, result, PARAMS)
    loaded, meta2 = load_gains(path, params=PARAMS, factorization="paper")
    for name in ("S", "Q", "W1", "W2", "V2", "K"):
        np.testing.assert_array_equal(np.asarray(getattr(loaded, name)),
                                      np.asarray(getattr(result.gains, name)))
    assert meta2["content_hash"] == meta["content_hash"]
    assert all(p["certified"] and p["lmi_margin"] > 0 for p in meta["parts"].values())
    with pytest.raises(ValueError, match="factorisation"):
        load_gains(path, factorization="slip")
    with pytest.raises(ValueError, match="another parameter set"):
        load_gains(path, params=make_params(m=6000.0))


def test_tampered_gains_file_is_refused(tmp_path):
    path = tmp_path / "g.npz"
    save_gains(path, design_gains(PARAMS, "paper", design="theorem2"), PARAMS)
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: np.asarray(data[k]) for k in data.files}
    arrays["K"] = arrays["K"] * 1.01
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match="content-hash"):
        load_gains(path)


def test_infeasible_requests_fail_clearly_and_write_nothing(tmp_path, capsys):
    out = tmp_path / "bad.npz"
    assert main(["synth", "--theorem", "1", "--eps", "1e-3", "--out", str(out), "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["theorem"] == "Theorem 1" and "feedthrough floor" in report["reason"]
    assert main(["synth", "--theorem", "2", "--observer-radius", "0.1", "--out", str(out)]) == 1
    assert "excludes the fixed observer mode" in capsys.readouterr().out
    assert not out.exists()


def test_synth_cli_writes_a_certified_artifact(tmp_path, capsys):
    out = tmp_path / "g3.npz"
    assert main(["synth", "--theorem", "3", "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["status"] == "certified" and out.exists()
    assert all(p["lmi_margin"] > 0 for p in report["parts"].values())
    _, meta = load_gains(out, params=PARAMS, factorization="paper")
    assert meta["design"] == "theorem3"


@pytest.mark.slow
def test_theorem4_outcome_is_reported_with_the_grid():
    """Theorem 4 (one-step) as far as this release gets: the measured outcome is explicit."""
    M = scaled_model(PARAMS, "slip")
    from synthesis.theorem4 import solve_theorem4
    grid = {"gamma": (10.0,), "theta1": (0.1,), "theta2": (1.0,)}
    try:
        result = solve_theorem4(M, 1.0, grid=grid)
    except SynthesisError as err:
        assert err.theorem == "Theorem 4" and "grid" in err.reason
    else:
        assert result.lmi_margin > 0
