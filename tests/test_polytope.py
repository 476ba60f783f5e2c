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
    nominal = design_gains(p, "paper", "theorem3", polytope=None)
    left = batch_certificate(lmis_of(nominal, M), p, sc, "paper", masses, theta0)
    assert not left.per_lmi[:, 2].all()
    assert left.per_lmi[10, 2]          # it holds at its own design mass, 5000 kg


def test_theorem4_polytope_design_is_certified_at_every_corner_and_holds_inside_the_box():
    """Theorem 4 over the mass box: (31)-(32) posed at the 8 rule vertices of each of the 4
    corners with one gain per rule, solved in one step and certified at all 32 vertices; at a
    mass inside the box that no corner carries, (40)-(41) at those fixed gains are feasible and
    pass the independent certificate."""
    from eabs_jax.params import make_params
    from synthesis.design import design_gains
    from synthesis.lmi_blocks import thm4_data
    from synthesis.region import Region
    from synthesis.scaling import polytope_model, scale_controller, scale_observer
    from synthesis.theorem4 import TRACKED, certify_theorem4, solve_at_gains

    p = make_params(mu_U=1.3)
    one_point = {"gamma": (1.0,), "theta1": (300.0,), "theta2": (1.0,)}  # of POLYTOPE_GRID
    result = design_gains(p, "paper", "theorem4", polytope={"m": (LOW, HIGH)}, grid=one_point,
                          eps_grid=(1e9,))
    t4 = result.parts["theorem4"]
    assert t4.outcome == "solved" and t4.scalars["mode"] == "one-step", t4.grid
    assert t4.lmi_margin > 0 and len(t4.spectra["controller"]) == 32
    assert result.polytope == {"m": (LOW, HIGH)} and result.gains.K.shape == (8, 1, 4)
    # the certified spectra are those of the returned rule gains at every corner's vertices
    box = polytope_model(p, "paper", {"m": (LOW, HIGH)})
    K_box = scale_controller(box.scaling, np.asarray(result.gains.K))
    for q in range(box.n_rules):
        d = thm4_data(box, q, result.gains.rho, TRACKED)
        own = np.sort_complex(np.linalg.eigvals(d.A + d.B @ K_box[box.rule_of(q)]))
        np.testing.assert_allclose(own, np.sort_complex(t4.spectra["controller"][q]),
                                   rtol=1e-6, atol=1e-9)
    inside = polytope_model(p, "paper", {"m": (5730.0, 5730.0)})
    g = result.gains
    K_s = scale_controller(inside.scaling, np.asarray(g.K))
    Gamma = np.concatenate(scale_observer(inside.scaling, np.asarray(g.W2), np.asarray(g.V2)),
                           axis=1)
    data = [thm4_data(inside, q, g.rho, TRACKED) for q in range(inside.n_rules)]
    sol, info = solve_at_gains(data, K_s, Gamma, 1.0, 300.0, 1.0)
    assert sol is not None, info.status
    everywhere = Region(None, 0.0)      # the pole regions are not re-checked here
    margin, _, failures = certify_theorem4(inside, data, sol, 1.0, 300.0, 1.0, everywhere,
                                           everywhere)
    assert not failures and margin > 0, failures
