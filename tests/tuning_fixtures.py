"""Shared, cached tuning objective for tests/test_tuning*.py: one small batch, compiled once
(reverse mode through ``lax.scan`` is the expensive compile), differentiable in the
evaluation (thresholds, t*) and in the gains (so the LMI-scalar test chains through it)."""
from functools import lru_cache

import jax
import jax.numpy as jnp

from closed_loop_fixtures import gains
from eabs_jax.closed_loop import LoopConfig
from eabs_jax.params import make_params
from eabs_jax.tuning import (LossWeights, SurrogateConfig, TuneParams, sample_scenarios,
                             stack_scenarios)
from eabs_jax.tuning.optimize import make_objective

PARAMS = make_params()
DT, N_STEPS, START, WMAX, N_RUNS = 1e-3, 1500, 0.5, 0.3, 3
# The ``paper`` scheme (J1 on Observer 1's output residual, J2 on Observer 2's), so the
# Theorem 1 gains, hence its LMI scalars, reach J.  Thresholds near the fault-free J (~5.7).
# t* off the dt grid: J is piecewise linear in t* with kinks at multiples of dt (the ring
# buffer interpolates the oldest sample), so a central difference at a grid point averages the
# one-sided slopes.
TP0 = TuneParams(jnp.log(jnp.array([6.0, 6.0])), jnp.log(jnp.asarray(0.2005)))


@lru_cache(maxsize=None)
def objective():
    scen = stack_scenarios(sample_scenarios(0, N_RUNS, N_STEPS * DT, onset=(0.9, 1.1)))
    keys = jax.random.split(jax.random.PRNGKey(3), N_RUNS)
    cfg = LoopConfig(window_capacity=int(WMAX / DT) + 2, scheme="paper")
    return make_objective(PARAMS, gains(), scen, keys, DT, N_STEPS, cfg, START, WMAX,
                          LossWeights(), SurrogateConfig(temperature=0.2, max_temperature=0.02))


@lru_cache(maxsize=None)
def loss_fn():
    """Jitted ``(tp, gains) -> loss``."""
    obj = objective()          # built outside the trace (its arrays must stay concrete)
    return jax.jit(lambda tp, g: obj(tp, gains=g)[0])


@lru_cache(maxsize=None)
def value_and_grads():
    """Jitted ``(tp, gains) -> (loss, (d/d tp, d/d gains))``."""
    obj = objective()
    return jax.jit(jax.value_and_grad(lambda tp, g: obj(tp, gains=g)[0], argnums=(0, 1)))
