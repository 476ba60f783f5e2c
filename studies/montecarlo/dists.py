"""TOML values -> :class:`eabs_jax.batch.Dist`, with messages naming the offending key.

Forms: a number (fixed), a string (fixed name, for named fields), a list (uniform choice),
or an inline table ``{dist = "uniform", low = .., high = ..}``,
``{dist = "normal", mean = .., std = .., low = .., high = ..}``,
``{dist = "choice", values = [..], weights = [..]}``, ``{dist = "fixed", value = ..}``.
"""
from __future__ import annotations

import math

from eabs_jax.batch import DIST_KINDS, Dist, check_dist, choice, fixed, normal, support, uniform

_KEYS = {"fixed": {"value"}, "uniform": {"low", "high"}, "normal": {"mean", "std", "low", "high"},
         "choice": {"values", "weights"}}


def check_keys(table: dict, known, where: str) -> None:
    """Refuse unknown keys (the typo guard of every table)."""
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; known: {sorted(known)}")


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}: expected a number, got {value!r}")
    return float(value)


def parse_dist(value, where: str, names: tuple[str, ...] | None = None) -> Dist:
    """Parse one distribution; ``names`` maps string values to codes (their index)."""
    code = lambda v: _code(v, names, where)
    if isinstance(value, dict):
        kind = value.get("dist")
        if kind not in DIST_KINDS:
            raise ValueError(f"{where}: 'dist' must be one of {DIST_KINDS}, got {kind!r}")
        check_keys(value, _KEYS[kind] | {"dist"}, where)
        get = lambda k, default=None: value.get(k, default)
        if kind == "fixed":
            if "value" not in value:
                raise ValueError(f"{where}: fixed needs 'value'")
            dist = fixed(code(value["value"]))
        elif kind == "uniform":
            if names is not None:
                raise ValueError(f"{where}: named values take 'choice', not 'uniform'")
            dist = uniform(_number(get("low"), f"{where}.low"),
                           _number(get("high"), f"{where}.high"))
        elif kind == "normal":
            if names is not None:
                raise ValueError(f"{where}: named values take 'choice', not 'normal'")
            dist = normal(_number(get("mean"), f"{where}.mean"),
                          _number(get("std"), f"{where}.std"),
                          _number(get("low", -math.inf), f"{where}.low"),
                          _number(get("high", math.inf), f"{where}.high"))
        else:
            values = get("values")
            if not isinstance(values, list) or not values:
                raise ValueError(f"{where}: choice needs a non-empty list 'values'")
            weights = get("weights")
            if weights is not None and (not isinstance(weights, list)
                                        or len(weights) != len(values)):
                raise ValueError(f"{where}: 'weights' must be a list as long as 'values'")
            dist = choice([code(v) for v in values],
                          None if weights is None else [_number(w, f"{where}.weights")
                                                        for w in weights])
            if weights is not None and not sum(weights) > 0:
                raise ValueError(f"{where}: choice weights sum to 0")
    elif isinstance(value, list):
        if not value:
            raise ValueError(f"{where}: empty choice list")
        dist = choice([code(v) for v in value])
    else:
        dist = fixed(code(value))
    return check_dist(dist, where)


def _code(value, names, where: str) -> float:
    if names is None:
        return _number(value, where)
    if value not in names:
        raise ValueError(f"{where}: unknown value {value!r}; choose from {list(names)}")
    return float(names.index(value))


def require_within(dist: Dist, where: str, low: float = -math.inf, high: float = math.inf,
                   low_open: bool = False, high_open: bool = False) -> None:
    """Refuse a distribution whose support leaves ``[low, high]`` (open ends if asked)."""
    lo, hi = support(dist)
    bad_low = lo <= low if low_open else lo < low
    bad_high = hi >= high if high_open else hi > high
    if bad_low or bad_high:
        lb, rb = ("(" if low_open else "["), (")" if high_open else "]")
        hint = " (give a normal 'low'/'high' truncation)" if dist.kind == "normal" else ""
        raise ValueError(f"{where}: values range over [{lo}, {hi}], must lie in "
                         f"{lb}{low}, {high}{rb}{hint}")


def dist_to_json(dist: Dist, names=None) -> dict:
    """Canonical JSON form (for meta.json and the study hash)."""
    out = dist._asdict()
    if names is not None and dist.kind in ("fixed", "choice"):
        out["names"] = [names[int(v)] for v in (dist.values or (dist.a,))]
    return {k: (str(v) if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in out.items()}
