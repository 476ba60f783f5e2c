"""Gains designed over a polytope of masses (``design_gains(..., polytope=...)``) hold on all of
it: the vertex argument's premise (``A`` affine in ``1/m`` and ``c_b``) and the batch verifier
on the fixed P, eps and gains at masses the LMIs never saw."""
import numpy as np
import pytest

LOW, HIGH = 4500.0, 6500.0


def test_state_matrices_are_affine_in_mass_inverse_mass_and_brake_stiffness():
    """Oracle for the polytope's corners (eq. (11)): ``A_q(m)`` lies in span{1, m, 1/m} (the
    wheel load ``n1 N1`` grows with ``m``, the aircraft's deceleration is force / ``m``), fitted
    from three masses it predicts a fourth exactly; not affine in ``1/m`` alone; linear in
    ``c_b``.  And the polytope's vertices are exactly those corners."""
    from eabs_jax.params import make_params
    from synthesis.scaling import polytope_vertices, scaled_model

    p = make_params(mu_U=1.3)
    A = lambda **kw: scaled_model(p._replace(**kw), "slip").A
    masses = (LOW, 5200.0, HIGH)
    Phi = np.array([[1.0, m, 1.0 / m] for m in masses])
    coef = np.linalg.solve(Phi, np.stack([A(m=m).ravel() for m in masses]))
    mid = 5910.0
    np.testing.assert_allclose(np.r_[1.0, mid, 1.0 / mid] @ coef, A(m=mid).ravel(), rtol=1e-11,
                               atol=1e-9)
    a = (1 / mid - 1 / HIGH) / (1 / LOW - 1 / HIGH)
    assert not np.allclose(A(m=mid), a * A(m=LOW) + (1 - a) * A(m=HIGH), rtol=1e-6)
    lo, hi, c = 1.5e7, 2.5e7, 1.8e7
    b = (c - hi) / (lo - hi)
    np.testing.assert_allclose(A(c_b=c), b * A(c_b=lo) + (1 - b) * A(c_b=hi), rtol=1e-12,
                               atol=1e-9)
    corners = polytope_vertices(p, "slip", {"m": (LOW, HIGH)})
    assert corners.shape == (32, 4, 4)
    np.testing.assert_allclose(corners[:8], A(m=LOW), rtol=1e-10, atol=1e-9)   # (m, 1/m) low
    np.testing.assert_allclose(corners[24:], A(m=HIGH), rtol=1e-10, atol=1e-9)
    fake = np.r_[1.0, LOW, 1.0 / HIGH] @ coef            # light wheel load, heavy inertia
    np.testing.assert_allclose(corners[8:16].ravel(), fake, rtol=1e-10, atol=1e-9)


def test_polytope_model_stacks_every_corners_vertices_with_one_gain_per_rule():
    from eabs_jax.params import make_params
    from synthesis.scaling import polytope_model

    p = make_params(mu_U=1.3)
    M = polytope_model(p, "paper", {"m": (LOW, HIGH), "c_b": (1.5e7, 2.5e7)})
    assert M.n_rules == 64 and M.n_gains == 8 and M.rule_of(17) == 1
    with pytest.raises(ValueError, match="unknown field 'J_w'"):
        polytope_model(p, "paper", {"J_w": (1.0, 2.0)})
    with pytest.raises(ValueError, match="0 < low <= high"):
        polytope_model(p, "paper", {"m": (HIGH, LOW)})


def lmis_of(result, M):
    from synthesis.vertex_data import controller_lmi, observer_lmi

    parts = result.parts
    return [observer_lmi(M, parts["theorem1"], "theorem1"),
            observer_lmi(M, parts["theorem3"], "theorem3", K_si=parts["controller"].K),
            controller_lmi(M, parts["controller"])]


def test_polytope_design_holds_at_every_mass_of_its_box_where_the_nominal_design_does_not():
    """The batch verifier (fixed P, eps, gains; vertex matrices recomputed per mass) finds the
    polytope design's three LMI families holding on a 41-point mass grid of the box, and the
    nominal-mass design of the same runway box leaving its controller certificate there."""
    from eabs_jax.params import make_params
    from eabs_jax.verify.batch_certificate import batch_certificate
    from synthesis.design import design_gains
    from synthesis.scaling import scaled_model
    from synthesis.vertex_data import scaling_of, theta_of_model

    p = make_params(mu_U=1.3)
    M = scaled_model(p, "paper")
    sc, theta0 = scaling_of(M), theta_of_model(M)
    masses = {"m": np.linspace(LOW, HIGH, 41)}
    robust = design_gains(p, "paper", "theorem3", polytope={"m": (LOW, HIGH)})
    assert robust.polytope == {"m": (LOW, HIGH)}
    assert robust.gains.K.shape == (8, 1, 4)
    held = batch_certificate(lmis_of(robust, M), p, sc, "paper", masses, theta0)
    assert held.per_lmi.all(), held.per_lmi.mean(0)
    nominal = design_gains(p, "paper", "theorem3")
    left = batch_certificate(lmis_of(nominal, M), p, sc, "paper", masses, theta0)
    assert not left.per_lmi[:, 2].all()
    assert left.per_lmi[10, 2]          # it holds at its own design mass, 5000 kg
