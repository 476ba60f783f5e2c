"""Issue 6: gradients of the tuning loss agree with central finite differences (float64)."""
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from eabs_jax.closed_loop import LoopConfig
from eabs_jax.params import make_params
from eabs_jax.tuning import (LossWeights, SurrogateConfig, TuneParams, sample_scenarios,
                             stack_scenarios, tune_evaluation)
from eabs_jax.tuning.optimize import make_objective

PARAMS = make_params()
DT, N_STEPS, START, WMAX = 1e-3, 1800, 0.5, 0.4


@lru_cache(maxsize=None)
def objective():
    from synthesis import design_gains

    gains = design_gains(PARAMS, "paper", design="theorem2").gains
    scen = stack_scenarios(sample_scenarios(0, 4, N_STEPS * DT, onset=(0.9, 1.1)))
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    cfg = LoopConfig(window_capacity=int(WMAX / DT) + 2)
    return make_objective(PARAMS, gains, scen, keys, DT, N_STEPS, cfg, START, WMAX,
                          LossWeights(), SurrogateConfig(temperature=0.2, hazard_time=0.05))


# t* off the dt grid: J is piecewise linear in t* with kinks at multiples of dt (the ring
# buffer interpolates the oldest sample), so a central difference at a grid point averages the
# one-sided slopes.
TP0 = TuneParams(jnp.log(jnp.array([1.0, 0.8])), jnp.log(jnp.asarray(0.2505)))


def _fd(f, tp, leaf, index, h):
    def shifted(s):
        leaves = list(tp)
        leaves[leaf] = leaves[leaf].at[index].add(s) if leaves[leaf].ndim else leaves[leaf] + s
        return float(f(TuneParams(*leaves))[0])
    return (shifted(h) - shifted(-h)) / (2 * h)


def test_gradient_threshold_and_window_match_central_differences():
    f = jax.jit(objective())
    (loss, (soft, hard)), g = jax.jit(jax.value_and_grad(objective(), has_aux=True))(TP0)
    assert np.isfinite(float(loss)) and float(loss) > 0
    for leaf, index, grad in ((0, 0, g.log_thresholds[0]), (0, 1, g.log_thresholds[1]),
                              (1, (), g.log_window)):
        fd = _fd(f, TP0, leaf, index, 1e-5)
        assert abs(float(grad) - fd) <= 1e-4 * abs(fd) + 1e-10, (leaf, index, float(grad), fd)
        assert abs(fd) > 1e-6          # the check is not vacuous


def test_exact_terms_are_reported_and_adam_lowers_the_surrogate():
    best, hist = tune_evaluation(objective(), TP0, steps=4, learning_rate=0.1, log=None)
    assert set(hist[0]["exact"]) == set(hist[0]["surrogate"])
    assert min(h["loss"] for h in hist) < hist[0]["loss"]
