"""``design_gains``: every gain the closed loop needs, from the theorems (Remark 6 workflow).

* ``theorem2``: Observer 1 from Theorem 1, Observer 2 from Theorem 2, K from Theorem 3 step 1;
* ``theorem3``: Observer 1 from Theorem 1, K from step 1, Observer 2 from Theorem 3 step 2
  (the observer designed together with the tracking error, K fixed);
* ``theorem4``: Observer 1 from Theorem 1, K and Observer 2 from the one-step Theorem 4 over
  its scalar grid.
Every piece is certified (independent numpy check) before a ``GainSet`` is built.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax.numpy as jnp

from eabs_jax.gains import GainSet
from eabs_jax.ts.premises import check_factorization
from synthesis.controller import design_controller
from synthesis.errors import SynthesisError
from synthesis.lmi_blocks import thm1_system
from synthesis.region import Region, observer_region_for
from synthesis.scaling import scaled_model
from synthesis.theorem1 import solve_theorem1
from synthesis.theorem2 import solve_theorem2

DESIGNS = ("theorem2", "theorem3", "theorem4")
FA_UPDATES = {"paper": 1.0, "integral": 0.0}
#: Default decay (1/s) of the [w, Pa, wm] closed loop: fast enough to track the clamp-force
#: reference, slow enough that the current stays off its limit (measured in the closed loop).
CONTROLLER_DECAY = 20.0
#: Default decay (1/s) of the observer error modes (fixed modes exempt) in the paper
#: factorisation: the fault estimates must settle well inside the 0.5 s detection budget and
#: a fault's edges must not leak into the other channel's estimate.  The slip factorisation
#: caps it at 0.8 x its slowest open-loop wheel pole (see ``observer_region_for``).
OBSERVER_DECAY = 40.0


def observer_region(M, decay: float | None = OBSERVER_DECAY) -> Region:
    """The default observer disk of :func:`observer_region_for` with the design decay rate."""
    base = observer_region_for(M, [thm1_system(M, q).A0 for q in range(M.n_rules)])
    if decay is None or M.factorization == "slip":
        return base
    return Region(base.radius, float(decay), base.exempt_fixed)


@dataclass
class DesignResult:
    """Gains plus the result of every theorem solved for them (with certificates and times)."""

    gains: GainSet
    factorization: str
    design: str
    fa_update: str
    parts: dict = field(default_factory=dict)   # name -> theorem result
    times: dict = field(default_factory=dict)   # name -> wall time of build + solve + check (s)


def design_gains(params, factorization: str = "paper", design: str = "theorem3",
                 fa_update: str = "paper", controller_decay: float = CONTROLLER_DECAY,
                 observer_decay: float | None = OBSERVER_DECAY, eps: float | None = None,
                 observer_radius: float | None = None, **options) -> DesignResult:
    """Synthesise and certify a complete ``GainSet`` (raises ``SynthesisError`` if impossible).

    ``eps`` fixes eps_1 / eps_2 of Theorems 1-2 (default: minimised); ``observer_radius``
    overrides the observer disk; ``options`` go to Theorem 4 (e.g. ``grid``).
    """
    check_factorization(factorization)
    if design not in DESIGNS:
        raise ValueError(f"unknown design {design!r}; choose one of {DESIGNS}")
    if fa_update not in FA_UPDATES:
        raise ValueError(f"unknown fa_update {fa_update!r}; choose one of {sorted(FA_UPDATES)}")
    rho = FA_UPDATES[fa_update]
    M = scaled_model(params, factorization)
    parts, times = {}, {}

    def timed(name, fn, *args, **kwargs):
        t0 = time.perf_counter()
        parts[name] = fn(*args, **kwargs)
        times[name] = time.perf_counter() - t0
        return parts[name]

    region = observer_region(M, observer_decay)
    if observer_radius is not None:
        region = Region(float(observer_radius), region.decay, region.exempt_fixed)
    obs1 = timed("theorem1", solve_theorem1, M, eps=eps, region=region)
    if design == "theorem4":
        from synthesis.theorem4 import solve_theorem4

        t4 = timed("theorem4", solve_theorem4, M, rho=rho, region_o=region, **options)
        K, W2, V2 = t4.K, t4.W, t4.V
    else:
        ctrl = timed("controller", design_controller, M, decay=controller_decay)
        K = ctrl.K
        if design == "theorem2":
            obs2 = timed("theorem2", solve_theorem2, M, rho=rho, eps=eps, region=region)
        else:
            from synthesis.theorem3 import solve_theorem3

            obs2 = timed("theorem3", solve_theorem3, M, K_si=K, rho=rho, region=region)
        W2, V2 = obs2.W, obs2.V
    gains = GainSet(jnp.asarray(M.S_si), jnp.asarray(M.Q_si), jnp.asarray(obs1.W),
                    jnp.asarray(W2), jnp.asarray(V2), jnp.asarray(K), float(rho))
    return DesignResult(gains, factorization, design, fa_update, parts, times)


__all__ = ["DESIGNS", "DesignResult", "FA_UPDATES", "SynthesisError", "design_gains"]
