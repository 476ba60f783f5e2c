"""T-S model (SPEC 2): memberships, vertices, exactness of the blend, fixed observer mode."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eabs_jax.gains import output_equivalence
from eabs_jax.params import make_params
from eabs_jax.plant import gear_loads, plant_rhs
from eabs_jax.ts import (FACTORIZATIONS, blend, inside_box, membership_weights, premise_box,
                         premises, saturate_premises, state_matrix, ts_model, ts_rhs,
                         vertex_premises)
from studies.model_check import (blend_errors, fixed_observer_modes, sample_box_states,
                                 unobservable_modes)

PARAM_SETS = [("dry", 5000.0), ("wet", 5000.0), ("snow", 5000.0), ("ice", 5000.0),
              ("dry", 4000.0), ("dry", 6500.0), ("ice", 3500.0)]
N_SAMPLES = 1200


def _blend_rhs(p, factorization):
    """sum_p alpha_p(theta) A_p x + B u with the membership weights (not state_matrix)."""
    model = ts_model(p, factorization)

    def rhs(x, u):
        theta = premises(x[0], x[1], p, p.nominal, factorization)
        return blend(membership_weights(theta, model.box), model.A) @ x + model.B[:, 0] * u

    return jax.jit(jax.vmap(rhs))


@pytest.mark.parametrize("factorization", FACTORIZATIONS)
def test_memberships_sum_to_one_and_in_unit_interval(factorization):
    p = make_params()
    box = premise_box(p, factorization)
    rng = np.random.default_rng(0)
    theta = box.lower + (box.upper - box.lower) * rng.uniform(size=(500, 3))
    alpha = jax.vmap(lambda th: membership_weights(th, box))(jnp.asarray(theta))
    assert alpha.shape == (500, 8)
    np.testing.assert_allclose(alpha.sum(axis=1), 1.0, rtol=0, atol=1e-14)
    assert float(alpha.min()) >= 0.0 and float(alpha.max()) <= 1.0
    # at the vertices the memberships are one-hot, in the rule order p = 4 b1 + 2 b2 + b3
    verts = vertex_premises(box)
    one_hot = jax.vmap(lambda th: membership_weights(th, box))(verts)
    np.testing.assert_allclose(one_hot, np.eye(8), atol=1e-14)
    assert np.all(np.asarray(verts[0]) == np.asarray(box.lower))
    assert np.all(np.asarray(verts[7]) == np.asarray(box.upper))
    np.testing.assert_array_equal(verts[1], [box.lower[0], box.lower[1], box.upper[2]])
    np.testing.assert_array_equal(verts[4], [box.upper[0], box.lower[1], box.lower[2]])


@pytest.mark.parametrize("factorization", FACTORIZATIONS)
def test_vertex_matrices_are_state_matrix_at_vertex_premises(factorization):
    p = make_params("wet")
    model = ts_model(p, factorization)
    assert model.A.shape == (8, 4, 4) and model.B.shape == (4, 1)
    for q, theta in enumerate(vertex_premises(model.box)):
        np.testing.assert_allclose(model.A[q], state_matrix(theta, p, factorization),
                                   rtol=1e-14, atol=0)
    np.testing.assert_array_equal(model.B[:, 0], [0, 0, 0, p.K_T / p.J_m])
    np.testing.assert_array_equal(model.C, np.eye(4))
    np.testing.assert_array_equal(model.G[:, 0], [0, 1, 0, 0])


def test_box_bounds():
    p = make_params("snow")
    paper = premise_box(p, "paper")
    np.testing.assert_allclose(paper.lower, [p.v_L, 1 / p.v_U, p.mu_L])
    np.testing.assert_allclose(paper.upper, [p.v_U, 1 / p.v_L, p.nominal.D])
    slip = premise_box(p, "slip")
    B, C, D, _ = p.nominal
    assert float(slip.upper[2]) == pytest.approx(B * C * D)
    assert 0 < float(slip.lower[2]) < float(slip.upper[2])
    theta = jnp.array([100.0, 0.5, -1.0])
    sat = saturate_premises(theta, paper)
    np.testing.assert_allclose(sat, [p.v_U, 1 / p.v_L, p.mu_L])
    assert bool(inside_box(sat, paper)) and not bool(inside_box(theta, paper))
    with pytest.raises(ValueError, match="factorization"):
        ts_model(p, "linear")


@pytest.mark.parametrize("runway, mass", PARAM_SETS)
@pytest.mark.parametrize("factorization", FACTORIZATIONS)
def test_blend_equals_nonlinear_plant(runway, mass, factorization):
    """Exact T-S model: <= 1e-10 relative error on >= 1000 random in-box states.

    Relative per row to the size of that row's terms (sum_j |A_ij x_j| + |B_i u|), so a row
    that cancels to ~0 does not divide round-off by ~0; the norm-relative error is checked too.
    """
    p = make_params(runway, m=mass)
    seed = PARAM_SETS.index((runway, mass))
    x, u = sample_box_states(p, factorization, N_SAMPLES, seed=seed)
    assert x.shape == (N_SAMPLES, 4)
    assert np.all(x[:, 1] > 0) and np.all(x[:, 2] > 0)
    box = premise_box(p, factorization)
    theta = jax.vmap(lambda xk: premises(xk[0], xk[1], p, p.nominal, factorization))(x)
    assert bool(jnp.all(inside_box(theta, box, rtol=0.0)))
    f_ts = np.asarray(_blend_rhs(p, factorization)(jnp.asarray(x), jnp.asarray(u)))
    f = np.asarray(jax.vmap(lambda xk, uk: plant_rhs(0.0, xk, uk, p))(x, u))
    A_theta = np.asarray(jax.vmap(lambda th: state_matrix(th, p, factorization))(theta))
    scale = np.einsum("nij,nj->ni", np.abs(A_theta), np.abs(x))
    scale[:, 3] += abs(p.K_T / p.J_m) * np.abs(u)
    rel = np.abs(f_ts - f) / scale
    assert rel.max() <= 1e-10, rel.max()
    # norm-relative (states scaled to comparable size) as a second reading
    sx = np.array([10.0, 100.0, 1e4, 100.0])
    norm_rel = np.linalg.norm((f_ts - f) / sx, axis=1) / np.linalg.norm(f / sx, axis=1)
    assert norm_rel.max() <= 1e-10
    # the model_check helper reports the same thing
    rel_mc, _ = blend_errors(p, factorization, x, u)
    assert rel_mc.max() <= 1e-10
    # and the closed form equals the blend (multi-affinity)
    f_closed = np.asarray(jax.vmap(lambda th, xk, uk: ts_rhs(th, xk, uk, p, factorization))(
        theta, x, u))
    assert (np.abs(f_closed - f_ts) / scale).max() <= 1e-10


def test_lift_off_input_makes_the_model_the_plant_with_the_pad_off_the_disc():
    """With the stack retracted past the contact point (Pa < 0) the plant's contact force is
    max(Pa, 0); the linear model plus the lift-off input (what ``observer_contact`` adds to
    both observers, with S = I) equals the plant again, and without it it does not."""
    from eabs_jax.observers import lift_off_drift

    p = make_params("wet")
    x, u = sample_box_states(p, "paper", 400, seed=3)
    x[::2, 2] *= -1.0                                     # half of them with the pad lifted
    theta = jax.vmap(lambda xk: premises(xk[0], xk[1], p, p.nominal, "paper"))(x)
    A = jax.vmap(lambda th: state_matrix(th, p, "paper"))(theta)
    model = np.asarray(jax.vmap(lambda th, xk, uk: ts_rhs(th, xk, uk, p, "paper"))(theta, x, u))
    lift = np.asarray(jax.vmap(lambda a, pa: lift_off_drift(a, pa, jnp.eye(4)))(A, x[:, 2]))
    plant = np.asarray(jax.vmap(lambda xk, uk: plant_rhs(0.0, xk, uk, p))(x, u))
    scale = np.abs(plant).max(axis=0)
    np.testing.assert_allclose((model + lift) / scale, plant / scale, rtol=0, atol=1e-10)
    assert np.all(lift[1::2] == 0.0)                     # pad pressing: nothing added
    lifted_error = np.abs(model - plant)[::2] / scale
    assert lifted_error[:, [1, 3]].min() > 1e-4           # the linear model alone is off


@pytest.mark.parametrize("factorization", FACTORIZATIONS)
def test_blend_not_exact_with_load_transfer(factorization):
    """With friction load transfer N1 depends on mu_m: error nonzero but bounded.

    Bound: the rows' errors are the friction terms' (mu - mu_n) dN1 and mu dN1, each at most
    |dN1| / N1 relative to the row's terms; |dN1| / N1 is largest at mu = D (evaluated here).
    """
    p = make_params("dry")
    x, u = sample_box_states(p, factorization, 1000, seed=3)
    rel, _ = blend_errors(p, factorization, x, u, load_transfer=True)
    v = jnp.linspace(p.v_L, p.v_U, 200)
    main = gear_loads(v, p.nominal.D, p)[0]
    main_lt = gear_loads(v, p.nominal.D, p, load_transfer=True)[0]
    bound = float(jnp.max(jnp.abs(main - main_lt) / main))
    assert 0.15 < bound < 0.3  # ~21 % of the main-gear load at mu = 1 on dry
    assert rel.max() > 1e-3
    assert rel.max() <= bound * (1 + 1e-9)


def _descriptor(model):
    C, G = np.asarray(model.C), np.asarray(model.G)
    S, _ = output_equivalence(C, G)
    Cbar = np.hstack([C, G])
    Abars = [np.hstack([A, np.zeros((4, 1))]) for A in np.asarray(model.A)]
    return S, Cbar, Abars


@pytest.mark.parametrize("B_w, J_w", [(0.5, 2.0), (1.0, 2.0), (0.5, 1.0)])
def test_fixed_observer_mode_paper(B_w, J_w):
    """paper factorisation: -B_w/J_w at every vertex, eigenvector [-G; 1], immovable by W."""
    p = make_params(B_w=B_w, J_w=J_w)
    model = ts_model(p, "paper")
    expected = -B_w / J_w
    for values, basis in fixed_observer_modes(model):
        assert values.size == 1
        assert float(np.real(values[0])) == pytest.approx(expected, rel=1e-10)
        assert abs(float(np.imag(values[0]))) == 0.0
        vec = basis[:, 0] / basis[-1, 0]
        np.testing.assert_allclose(vec, [0.0, -1.0, 0.0, 0.0, 1.0], atol=1e-12)
    S, Cbar, Abars = _descriptor(model)
    rng = np.random.default_rng(0)
    k = np.array([0.0, -1.0, 0.0, 0.0, 1.0])
    for Abar in Abars:
        N = S @ Abar
        np.testing.assert_allclose(N @ k, expected * k, atol=1e-12)
        for _ in range(3):
            W = rng.normal(scale=50.0, size=(5, 4))
            eig = np.linalg.eigvals(N - W @ Cbar)
            assert np.min(np.abs(eig - expected)) < 1e-8


def test_no_fixed_observer_mode_slip():
    """slip factorisation: w enters the v-row, the pair (S Abar_q, Cbar) is observable."""
    p = make_params()
    model = ts_model(p, "slip")
    for values, basis in fixed_observer_modes(model):
        assert values.size == 0 and basis.shape == (5, 0)
    S, Cbar, Abars = _descriptor(model)
    k = np.array([0.0, -1.0, 0.0, 0.0, 1.0])
    for Abar in Abars:
        N = S @ Abar
        image = N @ k
        resid = image - k * (k @ image) / (k @ k)
        assert np.linalg.norm(resid) > 1e-4 * np.linalg.norm(image)  # [-G; 1] not invariant


def test_unobservable_modes_helper():
    A = np.diag([-1.0, -2.0, -3.0])
    C = np.array([[1.0, 0.0, 0.0]])
    values, basis = unobservable_modes(A, C)
    np.testing.assert_allclose(np.sort(np.real(values)), [-3.0, -2.0])
    assert basis.shape == (3, 2)
    A2 = np.array([[0.0, 1.0], [-2.0, -3.0]])
    values, basis = unobservable_modes(A2, np.array([[1.0, 0.0]]))
    assert values.size == 0
