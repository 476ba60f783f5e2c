"""``design_gains``: every gain the closed loop needs, from the theorems (Remark 6 workflow).

* ``theorem2``: Observer 1 from Theorem 1, Observer 2 from Theorem 2, K from Theorem 3 step 1;
* ``theorem3``: Observer 1 from Theorem 1, K from step 1, Observer 2 from Theorem 3 step 2
  (the observer designed together with the tracking error, K fixed);
* ``theorem4``: Observer 1 from Theorem 1, K and Observer 2 from the one-step Theorem 4 over
  its scalar and eps_4 grid (controller region as Theorem 3 step 1's); where no one-step point certifies, the ``theorem3`` gains if Theorem 4's
  conditions (31)-(32) are certified at them (``parts["theorem4"].outcome`` says which).
Every piece is certified (independent numpy check) before a ``GainSet`` is built.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax.numpy as jnp

from eabs_jax.closed_loop import DEFAULT_LOOP, design_polytope
from eabs_jax.gains import GainSet
from eabs_jax.ts.premises import check_factorization
from synthesis.controller import design_controller
from synthesis.errors import SynthesisError
from synthesis.region import (OBSERVER_DECAY, Region, default_controller_region, joint_region,
                              observer_region)
from synthesis.scaling import polytope_model
from synthesis.theorem1 import solve_theorem1
from synthesis.theorem2 import solve_theorem2
from synthesis.theorem3 import solve_theorem3
from synthesis.theorem4 import solve_theorem4

DESIGNS = ("theorem2", "theorem3", "theorem4")
FA_UPDATES = {"paper": 1.0, "integral": 0.0}
#: Default decay (1/s) of the [w, Pa, wm] closed loop: fast enough to track the clamp-force
#: reference, slow enough that the current stays off its limit (measured in the closed loop).
CONTROLLER_DECAY = 20.0
def observer_regions(M, region: Region) -> list:
    """Regions for Theorems 1-2, tried in order: ``region``, then (slip, if different) the
    :func:`joint_region` that certifies on every runway preset."""
    safe = joint_region(M, region)
    return [region] if safe == region else [region, safe]


def first_certified(solver, M, regions, **kwargs):
    """Solve in the first region whose certificate passes (Clarabel only, no SCS retry, for
    all but the last region; the last one raises on failure as usual)."""
    for region in regions[:-1]:
        try:
            result = solver(M, region=region, check=False, fallback=False, **kwargs)
        except SynthesisError:
            continue
        if result.certificate.passed:
            return result
    return solver(M, region=regions[-1], **kwargs)


@dataclass
class DesignResult:
    """Gains plus the result of every theorem solved for them (with certificates and times)."""

    gains: GainSet
    factorization: str
    design: str
    fa_update: str
    parts: dict = field(default_factory=dict)   # name -> theorem result
    times: dict = field(default_factory=dict)   # name -> wall time of build + solve + check (s)
    polytope: dict = field(default_factory=dict)  # field -> (low, high) the gains hold over


def design_gains(params, factorization: str = "paper", design: str = "theorem3",
                 fa_update: str = "paper", controller_decay: float = CONTROLLER_DECAY,
                 observer_decay: float | None = OBSERVER_DECAY, eps: float | None = None,
                 observer_radius: float | None = None,
                 polytope: dict | str | None = DEFAULT_LOOP, **options) -> DesignResult:
    """Synthesise and certify a complete ``GainSet`` (raises ``SynthesisError`` if impossible).

    ``eps`` fixes eps_1 / eps_2 of Theorems 1-2 (default: minimised); ``observer_radius``
    overrides the observer disk; ``options`` go to Theorem 4 (e.g. ``grid``).
    ``polytope`` (``{"m": (low, high), "c_b": (low, high)}``, Theorems 2-4): one gain set and
    one Lyapunov matrix per LMI for every corner of that box
    (:func:`synthesis.scaling.polytope_model`), so every certificate holds on the whole box.
    A loop name of :data:`eabs_jax.closed_loop.LOOP_DESIGNS` takes that design's box
    (:func:`eabs_jax.closed_loop.design_polytope`, widened to hold ``params.m``): the default
    ``"robust"`` certifies over the robust design's masses, 4500-6500 kg; ``"paper"`` or None:
    the theorems at ``params`` alone, as the paper states them.  The robust design's friction
    premise box comes with its parameters (``eabs_jax.closed_loop.design_params``).
    """
    check_factorization(factorization)
    if isinstance(polytope, str):
        polytope = design_polytope(polytope, params.m)
    if design not in DESIGNS:
        raise ValueError(f"unknown design {design!r}; choose one of {DESIGNS}")
    if fa_update not in FA_UPDATES:
        raise ValueError(f"unknown fa_update {fa_update!r}; choose one of {sorted(FA_UPDATES)}")
    rho = FA_UPDATES[fa_update]
    M = polytope_model(params, factorization, polytope)
    parts, times = {}, {}

    def timed(name, fn, *args, **kwargs):
        t0 = time.perf_counter()
        parts[name] = fn(*args, **kwargs)
        times[name] = time.perf_counter() - t0
        return parts[name]

    region = observer_region(M, observer_decay)
    if observer_radius is not None:
        region = Region(float(observer_radius), region.decay, region.exempt_fixed)
    obs1 = timed("theorem1", first_certified, solve_theorem1, M, observer_regions(M, region),
                 eps=eps)
    if design == "theorem4":

        def two_step():
            """Reference for Theorem 4: the Theorem 3 gains (computed only if needed)."""
            K_ref = timed("controller", design_controller, M, decay=controller_decay).K
            obs = timed("theorem3", solve_theorem3, M, K_si=K_ref, rho=rho,
                        region=joint_region(M, region))
            return K_ref, obs.W, obs.V

        base_c = default_controller_region(M.A)
        t4 = timed("theorem4", solve_theorem4, M, rho=rho, region_o=joint_region(M, region),
                   region_c=Region(base_c.radius, controller_decay), reference=two_step,
                   **options)
        K, W2, V2 = t4.K, t4.W, t4.V
    else:
        ctrl = timed("controller", design_controller, M, decay=controller_decay)
        K = ctrl.K
        if design == "theorem2":
            obs2 = timed("theorem2", first_certified, solve_theorem2, M,
                         observer_regions(M, region), rho=rho, eps=eps)
        else:
            obs2 = timed("theorem3", solve_theorem3, M, K_si=K, rho=rho,
                         region=joint_region(M, region))
        W2, V2 = obs2.W, obs2.V
    gains = GainSet(jnp.asarray(M.S_si), jnp.asarray(M.Q_si), jnp.asarray(obs1.W),
                    jnp.asarray(W2), jnp.asarray(V2), jnp.asarray(K), float(rho))
    return DesignResult(gains, factorization, design, fa_update, parts, times,
                        dict(polytope or {}))


__all__ = ["DESIGNS", "DesignResult", "FA_UPDATES", "SynthesisError", "design_gains"]
