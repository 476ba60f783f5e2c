"""Named scalar distributions for Monte-Carlo studies: ``fixed``, ``uniform``, ``normal``, ``choice``.

A :class:`Dist` is a static, hashable description (a NamedTuple of Python floats and tuples);
:func:`draw` turns it and a ``jax.random`` key into one float64 sample, jit- and vmap-safe.
``choice`` over names (runway presets, fault kinds) draws integer *codes* stored as floats;
the caller owns the code table.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

DIST_KINDS = ("fixed", "uniform", "normal", "choice")


class Dist(NamedTuple):
    """One scalar distribution (static).

    ``fixed``: ``a``.  ``uniform``: on ``[a, b)``.  ``normal``: mean ``a``, std ``b``,
    truncated to ``[low, high]`` (exact truncation, not clipping).  ``choice``: one of
    ``values`` with probabilities ``weights`` (normalised).
    """

    kind: str
    a: float = 0.0
    b: float = 0.0
    low: float = -math.inf
    high: float = math.inf
    values: tuple = ()
    weights: tuple = ()


def fixed(value: float) -> Dist:
    return Dist("fixed", float(value))


def uniform(low: float, high: float) -> Dist:
    return Dist("uniform", float(low), float(high))


def normal(mean: float, std: float, low: float = -math.inf, high: float = math.inf) -> Dist:
    return Dist("normal", float(mean), float(std), float(low), float(high))


def choice(values, weights=None) -> Dist:
    values = tuple(float(v) for v in values)
    weights = tuple(float(w) for w in (weights or [1.0] * len(values)))
    total = sum(weights)
    return Dist("choice", values=values, weights=tuple(w / total for w in weights))


def check_dist(dist: Dist, name: str) -> Dist:
    """Raise ``ValueError`` naming ``name`` for an empty or ill-formed distribution."""
    if dist.kind not in DIST_KINDS:
        raise ValueError(f"{name}: unknown distribution {dist.kind!r}; choose one of {DIST_KINDS}")
    if dist.kind == "uniform":
        if not (math.isfinite(dist.a) and math.isfinite(dist.b)):
            raise ValueError(f"{name}: uniform bounds must be finite, got [{dist.a}, {dist.b}]")
        if not dist.b > dist.a:
            raise ValueError(f"{name}: empty uniform range [{dist.a}, {dist.b}] (need high > low)")
    if dist.kind == "normal":
        if not (math.isfinite(dist.a) and math.isfinite(dist.b) and dist.b > 0):
            raise ValueError(f"{name}: normal needs a finite mean and std > 0, got "
                             f"mean={dist.a}, std={dist.b}")
        if not dist.high > dist.low:
            raise ValueError(f"{name}: empty truncation range [{dist.low}, {dist.high}]")
    if dist.kind == "choice":
        if not dist.values:
            raise ValueError(f"{name}: choice needs at least one value")
        if len(dist.weights) != len(dist.values) or any(
                not (math.isfinite(w) and w >= 0) for w in dist.weights):
            raise ValueError(f"{name}: choice weights must be one finite value >= 0 per value")
    if dist.kind == "fixed" and math.isnan(dist.a):
        raise ValueError(f"{name}: fixed value is NaN")
    return dist


def support(dist: Dist) -> tuple[float, float]:
    """Closed hull ``(lo, hi)`` of the values ``dist`` can produce."""
    if dist.kind == "fixed":
        return dist.a, dist.a
    if dist.kind == "uniform":
        return dist.a, dist.b
    if dist.kind == "normal":
        return dist.low, dist.high
    live = [v for v, w in zip(dist.values, dist.weights) if w > 0]
    return min(live), max(live)


def possible_values(dist: Dist) -> tuple[float, ...]:
    """Values a ``choice``/``fixed`` can take (with positive weight)."""
    if dist.kind == "fixed":
        return (dist.a,)
    if dist.kind == "choice":
        return tuple(v for v, w in zip(dist.values, dist.weights) if w > 0)
    raise ValueError("possible_values is defined for fixed and choice only")


def draw(dist: Dist, key):
    """One float64 sample of ``dist`` (a pure function of ``key``)."""
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    if dist.kind == "fixed":
        return jnp.asarray(dist.a, dtype)
    if dist.kind == "uniform":
        return jax.random.uniform(key, (), dtype, dist.a, dist.b)
    if dist.kind == "normal":
        if math.isinf(dist.low) and math.isinf(dist.high):
            z = jax.random.normal(key, (), dtype)
        else:
            z = jax.random.truncated_normal(key, (dist.low - dist.a) / dist.b,
                                            (dist.high - dist.a) / dist.b, (), dtype)
        return jnp.clip(dist.a + dist.b * z, dist.low, dist.high)
    cumulative = jnp.cumsum(jnp.asarray(dist.weights, dtype))
    u = jax.random.uniform(key, (), dtype) * cumulative[-1]
    index = jnp.minimum(jnp.searchsorted(cumulative, u, side="right"), len(dist.values) - 1)
    return jnp.asarray(dist.values, dtype)[index]
