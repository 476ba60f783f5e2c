"""design_gains, Theorem 3 (two-step), the controller LMI, the artifact and `eabs synth`."""
import json

import numpy as np
import pytest

from closed_loop_fixtures import design_result, gains
from eabs_jax.params import make_params
from studies.cli import main
from synthesis import load_gains, save_gains
from synthesis.controller import CONTROLLED, design_controller
from synthesis.scaling import scaled_model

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
def test_theorem3_is_certified_with_the_fixed_mode_only_in_the_paper_spectrum(factorization):
    """Theorem 3 step 2 as ``design_gains`` solves it (K from step 1 at decay 20, the joint
    region; the session's cached design): certificate passed, P > 0; the slowest vertex mode
    is the fixed -B_w/J_w in the paper factorisation, faster than it in the slip one."""
    result = design_result(factorization, "theorem3").parts["theorem3"]
    cert = result.certificate
    assert cert.passed and cert.lmi_margin > 0 and cert.min_eig_P > 0
    slowest = max(v.slowest.real for v in cert.vertices)
    if factorization == "paper":
        assert abs(slowest + PARAMS.B_w / PARAMS.J_w) < 1e-6      # the fixed mode is there
    else:
        assert slowest < -PARAMS.B_w / PARAMS.J_w


@pytest.fixture(scope="module")
def paper_design():
    """One certified paper-factorisation design shared by the artifact tests."""
    return design_result("paper", "theorem2")


def test_default_gains_shapes_and_artifact_round_trip(tmp_path, paper_design):
    result = paper_design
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


def test_tampered_gains_file_is_refused(tmp_path, paper_design):
    path = tmp_path / "g.npz"
    save_gains(path, paper_design, PARAMS)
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
    out = tmp_path / "g1.npz"
    assert main(["synth", "--theorem", "1", "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["status"] == "certified" and out.exists()
    assert all(p["lmi_margin"] > 0 for p in report["parts"].values())
    _, meta = load_gains(out, params=PARAMS, factorization="paper")
    assert meta["design"] == "theorem2"


@pytest.mark.slow
@pytest.mark.parametrize("factorization, theta1, eps4", [("slip", 1e3, 1e4),
                                                         ("paper", 1e2, 1e7)])
def test_theorem4_one_step_is_solved_and_certified(factorization, theta1, eps4):
    """One-step Theorem 4 (31)-(32) at one grid point, both factorisations: the independent
    certificate (Theta_1, Theta_2 <= -margin, P > 0, Hurwitz, pole regions) passes, the speed
    column of K is zero and the gain objective keeps K within 3x Theorem 3 step 1's."""
    from synthesis.controller import design_controller
    from synthesis.region import Region, default_controller_region, joint_region, observer_region
    from synthesis.theorem4 import ONE_STEP, grid_outcome, solve_theorem4

    M = scaled_model(PARAMS, factorization)
    grid = {"gamma": (1.0,), "theta1": (theta1,), "theta2": (1.0,)}
    region_c = Region(default_controller_region(M.A).radius, 20.0)
    result = solve_theorem4(M, 1.0, grid=grid, region_c=region_c, eps_grid=(eps4,))
    assert grid_outcome(result.grid) == "solved" and result.lmi_margin > 0
    assert result.scalars["mode"] == ONE_STEP and result.eps == pytest.approx(eps4)
    np.testing.assert_array_equal(result.K[:, :, 0], 0.0)        # speed is not reachable
    for q in range(8):
        K_s = result.K[q] @ np.linalg.inv(M.scaling.Tx)
        assert np.all(np.linalg.eigvals(M.A[q] + M.B @ K_s).real < 0)
    assert all(np.all(lam.real < 0) for lam in result.spectra["observer"])
    assert joint_region(M, observer_region(M)).decay <= observer_region(M).decay
    K3 = design_controller(M, decay=20.0).K
    assert np.max(np.abs(result.K)) < 3.0 * np.max(np.abs(K3))


def test_theorem4_conditions_hold_at_the_two_step_gains_paper():
    """Paper factorisation: (40)-(41), hence (31)-(32), are feasible at the Theorem 3 gains
    (theta_1 = 100), and the independent certificate passes there; at theta_1 = 30 the
    solver certifies infeasibility (for every eps_4).  Whether the eps_4-minimising solve or
    its feasibility fallback produced the point depends on the machine; the certificate does
    not."""
    from synthesis.region import observer_region
    from synthesis.region import joint_region
    from synthesis.region import default_controller_region
    from synthesis.scaling import scale_controller, scale_observer
    from synthesis.lmi_blocks import thm4_data
    from synthesis.theorem4 import TRACKED, certify_theorem4, solve_at_gains

    M = scaled_model(PARAMS, "paper")
    g = gains("paper", "theorem3")
    K_s = scale_controller(M.scaling, np.asarray(g.K))
    Gamma = np.concatenate(scale_observer(M.scaling, np.asarray(g.W2), np.asarray(g.V2)), axis=1)
    data = [thm4_data(M, q, 1.0, TRACKED) for q in range(8)]
    sol, info = solve_at_gains(data, K_s, Gamma, 1.0, 100.0, 1.0)
    assert sol is not None, info.attempts
    margin, _, failures = certify_theorem4(M, data, sol, 1.0, 100.0, 1.0,
                                           default_controller_region(M.A),
                                           joint_region(M, observer_region(M)))
    assert not failures and margin > 0
    np.testing.assert_array_equal(sol["K_s"], K_s)                 # the gains were not moved
    sol30, info30 = solve_at_gains(data, K_s, Gamma, 1.0, 30.0, 1.0)
    assert sol30 is None and info30.status == "infeasible", info30.attempts


def test_theorem4_grid_outcome_classification():
    from synthesis.theorem4 import AT_REFERENCE, grid_outcome

    rows = [{"certified": False, "status": "infeasible"}] * 2
    assert grid_outcome(rows) == "infeasible"
    assert grid_outcome(rows + [{"certified": False, "status": "solver_error"}]) == "unsolved"
    assert grid_outcome(rows + [{"certified": True, "status": "optimal_inaccurate"}]) == "solved"
    at_ref = {"mode": AT_REFERENCE, "certified": True, "status": "optimal"}
    assert grid_outcome(rows + [at_ref]) == "feasible_at_reference"
