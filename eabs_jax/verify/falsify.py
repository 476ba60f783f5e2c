"""Falsification: sampling first, then projected gradient descent on a requirement's margin
(ascent on the negative robustness) w.r.t. the continuous scenario parameters, inside their
declared ranges (the supports of the study's distributions).

The search variables of a start run are the continuous fields of its ``RunSample`` whose
distribution has a support of positive width: mass, v0, target, noise and disturbance
scales, the true runway coefficients, and each present fault's onset, duration, magnitude
and frequency.  Discrete choices (runway preset, fault kinds) and the noise key stay those
of the start run.  The optimiser works on ``z in [0, 1]^d`` (value = lo + z (hi - lo)),
with Adam steps projected back onto the box.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from eabs_jax.batch.distributions import support
from eabs_jax.batch.sampling import COEFFICIENTS, FAULT_NAMES, RUNWAY_NAMES, RunSample, _tables
from eabs_jax.verify.requirements import NAMES


class SearchVar(NamedTuple):
    path: str      # e.g. "mass", "curve.D", "sensor.magnitude"
    low: float
    high: float


def search_box(space, sample: RunSample) -> list[SearchVar]:
    """Continuous variables of one (host, unbatched) sample with their ranges."""
    out = []
    for name in ("mass", "v0", "noise_scale", "disturbance_scale"):
        out.append(SearchVar(name, *support(getattr(space, name))))
    if space.target is not None:
        out.append(SearchVar("target", *support(space.target)))
    curves = _tables()[0]
    runway = int(sample.runway)
    for j, (coef, (mode, dist)) in enumerate(zip(COEFFICIENTS, space.coefficients)):
        lo, hi = support(dist)
        if mode == "scale":
            base = float(curves[runway][1 + j])
            lo, hi = sorted((lo * base, hi * base))
        out.append(SearchVar(f"curve.{coef}", lo, hi))
    for channel in ("sensor", "actuator"):
        profile = getattr(sample, channel)
        kind = int(profile.kind)
        if kind == 0:
            continue
        cs = getattr(space, channel)
        out.append(SearchVar(f"{channel}.onset", *support(cs.onset)))
        out.append(SearchVar(f"{channel}.duration", *support(cs.duration)))
        out.append(SearchVar(f"{channel}.magnitude", *support(cs.magnitude[kind])))
        if FAULT_NAMES[kind] == "oscillation":
            out.append(SearchVar(f"{channel}.frequency", *support(cs.frequency)))
    return [v for v in out if np.isfinite(v.low) and np.isfinite(v.high) and v.high > v.low]


def set_values(sample: RunSample, box: list[SearchVar], values) -> RunSample:
    """``sample`` with the box's fields replaced by ``values`` (differentiable)."""
    for i, var in enumerate(box):
        head, _, field = var.path.partition(".")
        if not field:
            sample = sample._replace(**{head: values[i]})
        else:
            part = getattr(sample, head)
            sample = sample._replace(**{head: part._replace(**{field: values[i]})})
    return sample


def to_unit(box, sample) -> np.ndarray:
    vals = []
    for var in box:
        head, _, field = var.path.partition(".")
        v = getattr(sample, head) if not field else getattr(getattr(sample, head), field)
        vals.append((float(v) - var.low) / (var.high - var.low))
    return np.clip(np.asarray(vals), 0.0, 1.0)


def from_unit(box, z):
    low = jnp.asarray([v.low for v in box])
    high = jnp.asarray([v.high for v in box])
    return low + jnp.clip(z, 0.0, 1.0) * (high - low)


class Descent(NamedTuple):
    requirement: str
    start_index: int
    box: list
    margins: np.ndarray      # (steps,) hard margin at each evaluated point
    best_margin: float
    best_values: np.ndarray  # physical values of the best point
    best_sample: RunSample   # host sample at the best point
    simulations: int


def gradient_falsify(outcome_of_sample, sample: RunSample, box: list[SearchVar],
                     requirement: str, steps: int = 8, learning_rate: float = 0.08,
                     start_index: int = -1, smooth_differs: bool = False) -> Descent:
    """Projected Adam descent on the margin of ``requirement`` from ``sample``.

    ``outcome_of_sample(sample, smooth) -> RunOutcome`` runs one sample (closed over the
    study's gains, evaluation and bounds).  Every step costs one simulation (forward and
    reverse pass; one more forward pass when ``smooth_differs``, i.e. R2 in time mode); the hard margin of every visited point is recorded, the best kept.
    """
    r = NAMES.index(requirement)
    sample_j = jax.tree_util.tree_map(jnp.asarray, sample)

    def objective(z):
        s = set_values(sample_j, box, from_unit(box, z))
        smooth = outcome_of_sample(s, True).margins.margin[r]
        return smooth, s

    grad_fn = jax.jit(jax.value_and_grad(objective, has_aux=True))
    hard_fn = jax.jit(lambda s: outcome_of_sample(s, False).margins.margin[r])
    opt = optax.adam(learning_rate)
    z = jnp.asarray(to_unit(box, sample))
    state = opt.init(z)
    seen, best = [], (np.inf, None, None)
    for _ in range(steps):
        (value, s), g = grad_fn(z)
        hard = float(hard_fn(s)) if smooth_differs else float(value)
        seen.append(hard)
        if np.isfinite(hard) and hard < best[0]:
            best = (hard, np.asarray(from_unit(box, z)), jax.tree_util.tree_map(np.asarray, s))
        g = jnp.nan_to_num(g)
        updates, state = opt.update(g, state, z)
        z = jnp.clip(optax.apply_updates(z, updates), 0.0, 1.0)
    if best[1] is None:
        best = (np.nan, np.asarray(from_unit(box, z)), sample)
    return Descent(requirement, start_index, box, np.asarray(seen), best[0], best[1], best[2],
                   steps)


def runway_name(sample) -> str:
    return RUNWAY_NAMES[int(sample.runway)]
