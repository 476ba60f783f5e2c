"""Per-run parameters of a Monte-Carlo study as a pure function of (space, seed, run index).

Run ``i`` of a study with seed ``s`` uses ``run_key = fold_in(PRNGKey(s), i)``; every sampled
field draws from ``fold_in(run_key, tag(field))`` (a fixed CRC32 tag of the field name, so
adding a field never changes the others) and the simulation's noise key is
``fold_in(run_key, tag("simulation"))``.  Nothing depends on the chunk, device or process a
run lands on.  Calibration runs (fault-free, for thresholds) use the separate index space
``fold_in(fold_in(PRNGKey(s), CALIBRATION_STREAM), i)``.

Runway codes index :data:`RUNWAY_NAMES`; the reported (nominal) runway is a magic-formula
preset code (``burckhardt_dry`` is reported as ``dry``).  Sampled coefficients perturb the
*true* runway only.
"""
from __future__ import annotations

import functools
import zlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from eabs_jax.batch.distributions import Dist, draw, fixed
from eabs_jax.closed_loop.config import Scenario
from eabs_jax.faults import FAULT_KINDS, FaultProfile
from eabs_jax.gains import GainSet
from eabs_jax.params import Params
from eabs_jax.tyre import RUNWAY_PRESETS, TyreCurve, as_tyre_curve, peak_slip

RUNWAY_NAMES: tuple[str, ...] = ("dry", "wet", "snow", "ice", "burckhardt_dry")
PRESET_NAMES: tuple[str, ...] = ("dry", "wet", "snow", "ice")
FAULT_NAMES: tuple[str, ...] = tuple(sorted(FAULT_KINDS, key=FAULT_KINDS.get))
#: Reported = the sampled true preset (gains per preset, gathered per run).
REPORTED_TRUE = -1
#: Index of the calibration stream (main-run indices must stay below it).
CALIBRATION_STREAM = 2**32 - 1
MAX_RUNS = CALIBRATION_STREAM
COEFFICIENTS = ("B", "C", "D", "E")


class ChannelSpace(NamedTuple):
    """Fault distributions of one channel; ``magnitude[k]`` is used for fault kind code k."""

    kind: Dist             # choice over FAULT_KINDS codes
    onset: Dist
    duration: Dist
    magnitude: tuple       # one Dist per FAULT_KINDS code
    frequency: Dist
    edge: Dist


def no_faults() -> ChannelSpace:
    zero = fixed(0.0)
    return ChannelSpace(fixed(0.0), zero, fixed(np.inf), (zero,) * len(FAULT_NAMES), zero, zero)


class SampleSpace(NamedTuple):
    """Static description of everything sampled per run (hashable: a jit static value).

    ``coefficients``: for B, C, D, E a pair (mode, Dist) with mode ``"scale"`` (multiplies
    the true preset's coefficient) or ``"value"`` (replaces it).  ``target`` None means
    ``0.8 x`` the peak slip of the reported curve (docs/method.md section 4).
    """

    mass: Dist
    v0: Dist
    runway: Dist                 # choice over RUNWAY_NAMES codes
    reported: int                # PRESET_NAMES code or REPORTED_TRUE
    coefficients: tuple          # ((mode, Dist),) * 4 for B, C, D, E
    target: Dist | None
    noise_scale: Dist
    disturbance_scale: Dist
    sensor: ChannelSpace
    actuator: ChannelSpace


class RunSample(NamedTuple):
    """One run's sampled values (arrays; batched along a leading axis under vmap)."""

    run_index: jnp.ndarray
    runway: jnp.ndarray          # RUNWAY_NAMES code of the true curve
    reported: jnp.ndarray        # PRESET_NAMES code of the nominal curve
    curve: TyreCurve             # true curve after perturbation
    mass: jnp.ndarray
    v0: jnp.ndarray
    target: jnp.ndarray
    noise_scale: jnp.ndarray
    disturbance_scale: jnp.ndarray
    sensor: FaultProfile
    actuator: FaultProfile
    key: jnp.ndarray             # simulation key (not a column)


def tag(name: str) -> int:
    """Stable 31-bit tag of a field name (independent of Python's hash seed)."""
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def base_key(seed: int, calibration: bool = False):
    key = jax.random.PRNGKey(seed)
    return jax.random.fold_in(key, CALIBRATION_STREAM) if calibration else key


@functools.lru_cache(maxsize=None)
def _tables():
    """Host tables: true curves, nominal presets, reported-of-true codes, auto targets."""
    with jax.ensure_compile_time_eval():
        auto_target = np.array([0.8 * peak_slip(RUNWAY_PRESETS[n]) for n in PRESET_NAMES])
    curves = np.array([np.asarray(as_tyre_curve(name), float) for name in RUNWAY_NAMES])
    nominal = np.array([np.asarray(RUNWAY_PRESETS[name], float) for name in PRESET_NAMES])
    reported_of_true = np.array([PRESET_NAMES.index(n) if n in PRESET_NAMES else 0
                                 for n in RUNWAY_NAMES])
    return curves, nominal, reported_of_true, auto_target


def _channel(space: ChannelSpace, key, prefix: str, fault_free) -> FaultProfile:
    pick = lambda name, dist: draw(dist, jax.random.fold_in(key, tag(f"{prefix}.{name}")))
    kind = jnp.where(fault_free, 0, pick("kind", space.kind).astype(jnp.int32))
    magnitudes = jnp.stack([pick(f"magnitude.{FAULT_NAMES[k]}", d)
                            for k, d in enumerate(space.magnitude)])
    return FaultProfile(kind, pick("onset", space.onset), pick("duration", space.duration),
                        magnitudes[kind], pick("frequency", space.frequency),
                        pick("edge", space.edge))


def sample_run(space: SampleSpace, key0, index, fault_free=False) -> RunSample:
    """Sample run ``index`` from ``key0`` (:func:`base_key`); ``fault_free`` forces no faults."""
    curves, nominal, reported_of_true, auto_target = (jnp.asarray(t) for t in _tables())
    run_key = jax.random.fold_in(key0, index)
    pick = lambda name, dist: draw(dist, jax.random.fold_in(run_key, tag(name)))
    runway = pick("runway", space.runway).astype(jnp.int32)
    reported = (reported_of_true[runway] if space.reported == REPORTED_TRUE
                else jnp.asarray(space.reported, jnp.int32))
    leaves = curves[runway]
    for j, (name, (mode, dist)) in enumerate(zip(COEFFICIENTS, space.coefficients)):
        value = pick(f"runway.{name}", dist)
        leaves = leaves.at[1 + j].set(leaves[1 + j] * value if mode == "scale" else value)
    target = auto_target[reported] if space.target is None else pick("target", space.target)
    return RunSample(
        run_index=jnp.asarray(index, jnp.int64 if jax.config.jax_enable_x64 else jnp.int32),
        runway=runway, reported=reported, curve=TyreCurve(*leaves),
        mass=pick("mass", space.mass), v0=pick("v0", space.v0), target=target,
        noise_scale=pick("noise_scale", space.noise_scale),
        disturbance_scale=pick("disturbance_scale", space.disturbance_scale),
        sensor=_channel(space.sensor, run_key, "sensor", fault_free),
        actuator=_channel(space.actuator, run_key, "actuator", fault_free),
        key=jax.random.fold_in(run_key, tag("simulation")))


def run_params(base: Params, sample: RunSample) -> Params:
    """Per-run ``Params``: sampled mass, v0 (free rolling: ``w0 = v0 / R``), true and
    reported runway; everything else from ``base``."""
    nominal = jnp.asarray([np.asarray(RUNWAY_PRESETS[n], float) for n in PRESET_NAMES])
    return base._replace(m=sample.mass, v0=sample.v0, w0=sample.v0 / base.R,
                         runway=sample.curve,
                         nominal=type(base.nominal)(*nominal[sample.reported]))


def run_gains(gains_stack: GainSet, sample: RunSample, shared: bool = False) -> GainSet:
    """A run's gain set: the row of its reported preset in ``gains_stack`` (leading axis: the
    presets of :data:`PRESET_NAMES`), or with ``shared`` (every row equal, see
    :func:`rows_equal`) row 0 for every run, so that a ``vmap`` over runs keeps the gains
    unbatched."""
    if shared:
        return jax.tree_util.tree_map(lambda g: g[0], gains_stack)
    return jax.tree_util.tree_map(lambda g: g[sample.reported], gains_stack)


def rows_equal(gains_stack: GainSet) -> bool:
    """Whether every row of a stacked gain set equals the first, exactly (host check)."""
    return all(bool(np.all(np.asarray(leaf) == np.asarray(leaf)[:1]))
               for leaf in jax.tree_util.tree_leaves(gains_stack))


def run_scenario(sample: RunSample, reference_bandwidth: float = 30.0) -> Scenario:
    return Scenario(sample.sensor, sample.actuator, sample.target, sample.noise_scale,
                    sample.disturbance_scale, jnp.asarray(reference_bandwidth, float))
