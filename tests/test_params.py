"""Parameters: units/sources table, defaults, validation errors that name the field."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eabs_jax.params import (PARAMETER_TABLE, Params, make_params, parameter_table_markdown,
                             screw_gain, validate_params)
from eabs_jax.tyre import MagicFormula, TyreCurve

CURVE_FIELDS = {"runway", "nominal"}


def test_every_field_has_unit_and_source():
    scalar_fields = [f for f in Params._fields if f not in CURVE_FIELDS]
    assert set(scalar_fields) == set(PARAMETER_TABLE)
    for name in scalar_fields:
        default, unit, source, text = PARAMETER_TABLE[name]
        assert isinstance(default, float) and math.isfinite(default), name
        assert unit.strip(), f"{name} has no unit"
        assert source in {"paper", "estimate", "design"}, f"{name}: source {source!r}"
        assert text.strip(), f"{name} has no description"
    table = parameter_table_markdown()
    for name in scalar_fields:
        assert f"`{name}`" in table


def test_defaults_match_table_and_spec():
    p = make_params()
    for name, (default, *_rest) in PARAMETER_TABLE.items():
        assert getattr(p, name) == default
    assert isinstance(p.runway, TyreCurve) and isinstance(p.nominal, MagicFormula)
    assert tuple(p.nominal) == (10.0, 1.9, 1.0, 0.97)
    # static main-gear share quoted in SPEC 1
    assert p.l2 / (p.l1 + p.l2) == pytest.approx(0.668, abs=1e-3)
    assert screw_gain(p) == pytest.approx(1.25e-3 / (2 * math.pi))


def test_presets_and_nominal():
    for runway in ("dry", "wet", "snow", "ice"):
        p = make_params(runway)
        assert tuple(p.nominal) == tuple(p.runway)[1:5]
    p = make_params("burckhardt_dry", nominal="dry")
    assert p.runway.kind == 1.0 and p.nominal.D == 1.0
    p = make_params("ice", nominal="dry")  # misreport case
    assert p.runway.D == 0.1 and p.nominal.D == 1.0


def test_params_is_a_pytree():
    p = make_params()
    leaves = jax.tree_util.tree_leaves(p)
    assert len(leaves) == len(PARAMETER_TABLE) + 8 + 4
    masses = jnp.array([4000.0, 5000.0])
    out = jax.vmap(lambda m: p._replace(m=m).m * 2.0)(masses)
    np.testing.assert_allclose(out, 2 * masses)


@pytest.mark.parametrize("field, value", [("m", -1.0), ("m", 0.0), ("J_w", 0.0), ("R", -0.3),
                                          ("c_b", -1.0), ("i_max", 0.0), ("v_L", 0.0)])
def test_non_positive_rejected(field, value):
    with pytest.raises(ValueError, match=f"'{field}'"):
        make_params(**{field: value})


@pytest.mark.parametrize("field", ["m", "k_b", "l_T", "T_i", "sigma_w"])
def test_nan_and_inf_rejected(field):
    with pytest.raises(ValueError, match=f"'{field}'.*not finite"):
        make_params(**{field: float("nan")})
    with pytest.raises(ValueError, match=f"'{field}'"):
        make_params(**{field: float("inf")})


def test_negative_noise_rejected():
    with pytest.raises(ValueError, match="'sigma_P'"):
        make_params(sigma_P=-1.0)


def test_inverted_premise_bounds_rejected():
    with pytest.raises(ValueError, match="v_L.*v_U"):
        make_params(v_L=80.0, v_U=75.0)
    with pytest.raises(ValueError, match="v_L.*v_U"):
        make_params(v_L=75.0, v_U=75.0)
    with pytest.raises(ValueError, match="mu_L"):
        make_params("ice", mu_L=0.2)  # mu_L above the ice peak D = 0.1


@pytest.mark.parametrize("v0", [80.0, 4.0])
def test_v0_outside_box_rejected_not_clipped(v0):
    with pytest.raises(ValueError, match="v0"):
        make_params(v0=v0)


def test_box_edges_accepted_exactly():
    assert make_params(v0=75.0).v0 == 75.0
    assert make_params(v0=5.0).v0 == 5.0


def test_unknown_and_non_numeric():
    with pytest.raises(ValueError, match="unknown parameter"):
        make_params(mass=5000.0)
    with pytest.raises(ValueError, match="'m'"):
        make_params(m="heavy")
    with pytest.raises(ValueError, match="runway"):
        make_params("mud")
    with pytest.raises(ValueError, match="nominal"):
        make_params("burckhardt_dry")
    with pytest.raises(ValueError, match="nominal"):
        make_params("dry", nominal="burckhardt_dry")


def test_validate_params_on_replaced_fields():
    p = make_params()
    validate_params(p)
    with pytest.raises(ValueError, match="'m'"):
        validate_params(p._replace(m=-5.0))
    with pytest.raises(ValueError, match="runway.D"):
        validate_params(p._replace(runway=p.runway._replace(D=float("nan"))))
    with pytest.raises(ValueError, match="nominal"):
        validate_params(p._replace(nominal=p.nominal._replace(B=-1.0)))
    # batched (vmap-style) parameters are validated element-wise
    validate_params(p._replace(m=np.array([4000.0, 6000.0])))
    with pytest.raises(ValueError, match="'m'"):
        validate_params(p._replace(m=np.array([4000.0, -1.0])))
