"""Windowed residual evaluation (17) and the isolation logic (docs/method.md section 3).

``J(r)(t) = (integral_{t - t*}^{t} r^T r dt)^(1/2)`` is computed inside the scan without
storing traces: a ring buffer of the integrand over the window (``window="ring"``) with a
running sum, or an exponential forgetting window (``window="exponential"``, ``I' = r^T r -
I / t*``, memory O(1), but it weighs the past by ``exp(-age / t*)`` instead of cutting it at
``t*``, so a constant residual gives the same J and a short burst decays more slowly).

The ring-buffer window is exact for ``t*`` a multiple of ``dt`` and interpolates linearly in
the oldest sample otherwise, which makes J differentiable in ``t*``.

Inside a loop the ring buffer is advanced in blocks (:class:`BlockWindow`): XLA copies a
loop-carried buffer that is read and updated in place in the same iteration (twice per step,
the whole ``(2, capacity)`` buffer), so the closed loop reads the samples a block of steps
needs once, keeps the block's own samples in a small buffer and writes them back once
(:func:`eabs_jax.closed_loop.simulate.scan_steps`).  Same arithmetic, same J bit for bit.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

SCHEMES = ("estimate", "paper", "momentum")
WINDOWS = ("ring", "exponential")
CHANNELS = ("sensor", "actuator")


class Evaluation(NamedTuple):
    """Traced evaluation settings (differentiable)."""

    window: float            # t* (s)
    thresholds: jnp.ndarray  # (2,) [J1_th, J2_th]
    start: float             # evaluation starts here (s): the brake-application transient is skipped


class BlockWindow(NamedTuple):
    """The ring window inside a block of ``L`` steps (the big buffer is read before the block
    and written after it, see :func:`eabs_jax.closed_loop.simulate.scan_steps`)."""

    block: jnp.ndarray     # (2, L) this block's slots (i = step k0 + i), old samples until written
    running: jnp.ndarray   # (2,) running sum, as in WindowState
    oldest: jnp.ndarray    # (2,) ring-buffer sample at step k - n, read before the block
    previous: jnp.ndarray  # (2,) ring-buffer sample in this step's slot, read before the block
    index: jnp.ndarray     # () position i of this step in the block


class WindowState(NamedTuple):
    """Running window integral for both channels."""

    buffer: jnp.ndarray   # (2, capacity) integrand r^T r of the last ``capacity`` steps
    running: jnp.ndarray  # (2,) sum of the last n = floor(t*/dt) integrand samples (ring) or I (exp)


def window_init(capacity: int) -> WindowState:
    return WindowState(jnp.zeros((2, capacity)), jnp.zeros(2))


def residual_energy(scheme: str, fs_hat, fa_hat, e_y1, e_y2, fs_momentum=0.0):
    """Integrand ``r^T r`` per channel: J1 (sensor) and J2 (actuator).

    ``estimate``: J1 on the sensor-fault estimate of Observer 2, J2 on its actuator-fault
    estimate.  ``paper``: J1 on e_y of Observer 1, J2 on e_y of Observer 2.  ``momentum``: J1
    on the momentum sensor-fault estimate ``fs_momentum``
    (:mod:`eabs_jax.estimation.momentum`), J2 on Observer 2's actuator-fault estimate.
    """
    if scheme == "estimate":
        return jnp.stack([jnp.sum(fs_hat**2), jnp.sum(fa_hat**2)])
    if scheme == "momentum":
        return jnp.stack([fs_momentum**2, jnp.sum(fa_hat**2)])
    return jnp.stack([jnp.sum(e_y1**2), jnp.sum(e_y2**2)])


def safe_sqrt(value):
    """``sqrt`` with a finite (zero) gradient at 0: J of an all-zero window is differentiable."""
    positive = value > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, value, 1.0)), 0.0)


def window_update(state: WindowState, energy, k, dt, window, kind: str, active=None):
    """Advance the window by one step (step index ``k``); returns (new state, J (2,)).

    ``active`` (optional boolean): when False the state is returned unchanged (J is still
    computed as if the step ran).  This equals ``where(active, new, old)`` on the whole state
    but only touches the one ring-buffer slot that is written, instead of selecting over the
    full ``(2, capacity)`` buffer every step.
    """
    if kind == "exponential":
        running = state.running * jnp.exp(-dt / window) + energy * dt
        kept = running if active is None else jnp.where(active, running, state.running)
        return WindowState(state.buffer, kept), safe_sqrt(running)
    n, frac = window_lag(window, dt)
    if isinstance(state, BlockWindow):
        return _block_window_update(state, energy, n, frac, dt, active)
    capacity = state.buffer.shape[1]
    oldest = state.buffer[:, (k - n) % capacity]          # r^2 of step k - n (0 if unwritten)
    running = state.running + energy - oldest             # sum over steps k-n+1 .. k
    slot = k % capacity
    if active is None:
        buffer = state.buffer.at[:, slot].set(energy)
        kept = running
    else:
        buffer = state.buffer.at[:, slot].set(jnp.where(active, energy, state.buffer[:, slot]))
        kept = jnp.where(active, running, state.running)
    integral = jnp.maximum(running + frac * oldest, 0.0) * dt
    return WindowState(buffer, kept), safe_sqrt(integral)


def window_lag(window, dt):
    """``n = floor(t*/dt)`` samples in the window and the fraction ``t*/dt - n`` of the oldest."""
    steps = window / dt
    n = jnp.floor(steps).astype(jnp.int32)
    return n, steps - n


def _block_window_update(state: BlockWindow, energy, n, frac, dt, active):
    """:func:`window_update` of the ring window inside a block: the sample of step ``k - n``
    comes from this block's own buffer when it was written in the block, else from the value
    read before the block.  The operations on ``running`` are those of the ring path."""
    back = state.index - n
    L = state.block.shape[1]
    in_block = jax.lax.dynamic_index_in_dim(state.block, jnp.clip(back, 0, L - 1), 1, False)
    oldest = jnp.where((back >= 0) & (n > 0), in_block, state.oldest)  # n = 0: own slot
    running = state.running + energy - oldest
    written = energy if active is None else jnp.where(active, energy, state.previous)
    block = jax.lax.dynamic_update_index_in_dim(state.block, written, state.index, 1)
    kept = running if active is None else jnp.where(active, running, state.running)
    integral = jnp.maximum(running + frac * oldest, 0.0) * dt
    return state._replace(block=block, running=kept), safe_sqrt(integral)


def window_capacity(window: float, dt: float) -> int:
    """Ring-buffer length needed for a window ``t*`` at step ``dt`` (one spare sample)."""
    return int(jnp.floor(window / dt)) + 2


def alarms(J, evaluation: Evaluation, t):
    """Decision of (17): fault present on channel i while ``J_i >= J_i,th`` (after ``start``)."""
    return (J >= evaluation.thresholds) & (t >= evaluation.start)


def isolate(sensor_alarm: bool, actuator_alarm: bool) -> str:
    """Isolation from which J fired: 'none', 'sensor', 'actuator' or 'both'."""
    return {(False, False): "none", (True, False): "sensor", (False, True): "actuator",
            (True, True): "both"}[(bool(sensor_alarm), bool(actuator_alarm))]
