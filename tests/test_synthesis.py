"""Synthesis: Theorems 1-2 LMIs, block derivations, certificates, messages."""
import numpy as np
import pytest

from eabs_jax.params import make_params
from synthesis.errors import SynthesisError
from synthesis.lmi_blocks import (brl_reduced, brl_unreduced, thm1_system, thm2_system,
                                  thm3_system, thm4_data, thm4_lmi1, thm4_lmi2, thm4_theta1,
                                  thm4_theta2)
from synthesis.region import Region, fixed_subspace
from synthesis.scaling import scaled_model
from synthesis.theorem1 import solve_theorem1
from synthesis.theorem2 import solve_theorem2


@pytest.fixture(scope="module")
def models():
    p = make_params()
    return {f: scaled_model(p, f) for f in ("paper", "slip")}


def _spd(rng, n):
    a = rng.standard_normal((n, n))
    return a @ a.T + n * np.eye(n)


@pytest.mark.parametrize("kind", ["thm1", "thm2", "thm3"])
def test_reduced_equals_unreduced(models, kind):
    """(18)/(25)/(30) with Gbar = P Gamma equal the bounded-real inequality they come from."""
    rng = np.random.default_rng(0)
    M = models["paper"]
    s = {"thm1": lambda: thm1_system(M, 3), "thm2": lambda: thm2_system(M, 3, 1.0),
         "thm3": lambda: thm3_system(M, 3, rng.standard_normal((1, 4)), 1.0)}[kind]()
    n, n_y = s.A0.shape[0], s.Cm.shape[0]
    n_top = 4 if kind == "thm3" else 0
    P = _spd(rng, n)
    if n_top:
        P[:n_top, n_top:] = P[n_top:, :n_top] = 0
    Gamma = np.vstack([np.zeros((n_top, n_y)), rng.standard_normal((n - n_top, n_y))])
    np.testing.assert_allclose(brl_reduced(P, P @ Gamma, s, 2.3), brl_unreduced(P, Gamma, s, 2.3),
                               atol=1e-9)


def test_theorem4_blocks_match_theta(models):
    """Schur complements of (31)/(32) equal U Theta_1 U and Theta_2 of (40)-(41)."""
    rng = np.random.default_rng(1)
    d = thm4_data(models["slip"], 5, 1.0)
    Pb1, P2, P3 = _spd(rng, 4), _spd(rng, 6), np.array([[1.7]])
    Kb, Gamma = rng.standard_normal((1, 4)), rng.standard_normal((6, 4))
    g, t1, t2, e1, e2 = 0.7, 0.3, 2.0, 5.0, 4.0
    L1 = thm4_lmi1(d, Pb1, Kb, P3, g, t1, t2, e1)
    k = d.C_eta.shape[0]
    A, B, C = L1[:-k, :-k], L1[:-k, -k:], L1[-k:, -k:]
    schur1 = A - B @ np.linalg.solve(C, B.T)
    P1 = np.linalg.inv(Pb1)
    n_br = d.Ebr.shape[1]
    U = np.diag(np.ones(4 + 4 + 1 + n_br))
    U[:4, :4], U[4:8, 4:8] = Pb1, Pb1
    theta1 = thm4_theta1(d, P1, Kb @ P1, P3, g, t1, t2, e1)
    np.testing.assert_allclose(schur1, U.T @ theta1 @ U, atol=1e-8)
    L2 = thm4_lmi2(d, P2, P2 @ Gamma, P3, Pb1, g, t1, t2, e1, e2)
    A, B, C = L2[:-4, :-4], L2[:-4, -4:], L2[-4:, -4:]
    schur2 = A - B @ np.linalg.solve(C, B.T)
    np.testing.assert_allclose(schur2, thm4_theta2(d, P2, Gamma, P3, P1, g, t1, t2, e1, e2),
                               atol=1e-8)


def test_theorem4_speed_eliminated_blocks_match_theta(models):
    """(31)/(32) as solved (speed tracking error eliminated, e_x weight diag(y_v, P_d1)):
    congruence + Schur complement give back the unreduced Theta_1, Theta_2 on random data."""
    from synthesis.theorem4 import lmi1_reduced, lmi2_reduced, theta1_reduced, theta2_reduced

    rng = np.random.default_rng(2)
    d = thm4_data(models["paper"], 6, 1.0)
    Pb, P2, P3 = _spd(rng, 3), _spd(rng, 6), np.array([[0.9]])
    Kb, Gamma = rng.standard_normal((1, 3)), rng.standard_normal((6, 4))
    g, t1, t2, e1, e2, y_v = 3.0, 40.0, 0.5, 7.0, 11.0, 2.5
    P1 = np.linalg.inv(Pb)
    L1 = lmi1_reduced(d, Pb, Kb, y_v, P3, g, t1, t2, e1)
    A, B, C = L1[:-3, :-3], L1[:-3, -3:], L1[-3:, -3:]
    U = np.eye(A.shape[0])
    U[:3, :3], U[4:7, 4:7] = Pb, Pb                  # diag(Pb, diag(1, Pb), I, I)
    theta1 = theta1_reduced(d, P1, Kb @ P1, y_v, P3, g, t1, t2, e1)
    np.testing.assert_allclose(A - B @ np.linalg.solve(C, B.T), U.T @ theta1 @ U, atol=1e-8)
    L2 = lmi2_reduced(d, P2, P2 @ Gamma, P3, Pb, y_v, g, t1, t2, e1, e2)
    A, B, C = L2[:-3, :-3], L2[:-3, -3:], L2[-3:, -3:]
    np.testing.assert_allclose(A - B @ np.linalg.solve(C, B.T),
                               theta2_reduced(d, P2, Gamma, P3, P1, y_v, g, t1, t2, e1, e2),
                               atol=1e-8)


def test_theorem4_blocks_are_the_same_in_jax(models):
    """The differentiable layer builds (31)/(32) from the same functions with JAX arrays: the
    JAX and numpy matrices agree on random data."""
    import jax.numpy as jnp
    from synthesis.theorem4 import lmi1_reduced, lmi2_reduced

    rng = np.random.default_rng(3)
    d = thm4_data(models["paper"], 2, 1.0)
    Pb, P2, P3 = _spd(rng, 3), _spd(rng, 6), np.array([[0.7]])
    Kb, Gb = rng.standard_normal((1, 3)), rng.standard_normal((6, 4))
    args = dict(gamma=2.0, th1=30.0, th2=0.5, y_v=1.5, e1=4.0, e2=9.0)
    for backend in (np.asarray, jnp.asarray):
        b = {k: backend(v) for k, v in dict(Pb=Pb, P2=P2, P3=P3, Kb=Kb, Gb=Gb,
                                           y_v=np.float64(args["y_v"]),
                                           e1=np.float64(args["e1"]),
                                           e2=np.float64(args["e2"])).items()}
        L1 = lmi1_reduced(d, b["Pb"], b["Kb"], b["y_v"], b["P3"], args["gamma"], args["th1"],
                          args["th2"], b["e1"])
        L2 = lmi2_reduced(d, b["P2"], b["Gb"], b["P3"], b["Pb"], b["y_v"], args["gamma"],
                          args["th1"], args["th2"], b["e1"], b["e2"])
        if backend is np.asarray:
            ref = (np.asarray(L1), np.asarray(L2))
        else:
            np.testing.assert_allclose(np.asarray(L1), ref[0], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(np.asarray(L2), ref[1], rtol=1e-12, atol=1e-12)


def test_fixed_mode_paper_only(models):
    M = models["paper"]
    sy = [thm1_system(M, q) for q in range(8)]
    V0, lam = fixed_subspace([s.A0 for s in sy], sy[0].Cm)
    assert V0.shape[1] == 1
    v = V0[:, 0] / V0[4, 0]
    np.testing.assert_allclose(v, [0, -1, 0, 0, 1], atol=1e-12)   # [-G; 1]
    p = make_params()
    np.testing.assert_allclose(np.real(lam), -p.B_w / p.J_w)
    Ms = models["slip"]
    sy = [thm1_system(Ms, q) for q in range(8)]
    assert fixed_subspace([s.A0 for s in sy], sy[0].Cm)[0].shape[1] == 0


@pytest.mark.parametrize("factorization", ["paper", "slip"])
@pytest.mark.parametrize("solver", [solve_theorem1, solve_theorem2])
def test_observers_feasible_and_certified(models, factorization, solver):
    r = solver(models[factorization])
    c = r.certificate
    assert c.passed and c.lmi_margin > 0 and c.min_eig_P > 0
    assert c.hinf_peak <= c.hinf_bound
    slowest = max(v.slowest.real for v in c.vertices)
    assert slowest < 0
    p = make_params()
    if factorization == "paper":
        assert np.isclose(slowest, -p.B_w / p.J_w, rtol=1e-6)   # the fixed mode
    else:                                                       # >= 10x the fixed mode
        assert slowest <= -10.0 * p.B_w / p.J_w


def test_eps_below_floor_is_refused(models):
    with pytest.raises(SynthesisError, match="Theorem 1.*feedthrough floor"):
        solve_theorem1(models["paper"], eps=1e-4)


def test_region_excluding_fixed_mode_is_refused(models):
    with pytest.raises(SynthesisError, match="Theorem 2.*fixed observer mode"):
        solve_theorem2(models["paper"], region=Region(800.0, 1.0, exempt_fixed=False))
