"""Shared, cached gains for closed-loop tests (synthesised once per session and variant)."""
from functools import lru_cache

from eabs_jax.params import make_params


@lru_cache(maxsize=None)
def design_result(factorization="paper", design="theorem3", fa_update="paper"):
    """The full ``DesignResult`` (gains plus every theorem's P, eps and certificate)."""
    from synthesis.design import design_gains

    return design_gains(make_params(), factorization, design=design, fa_update=fa_update,
                        polytope=None)


def gains(factorization="paper", design="theorem3", fa_update="paper"):
    return design_result(factorization, design, fa_update).gains
