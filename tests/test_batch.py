"""Batch engine: sampling is a pure function of (seed, run index); rows are bitwise identical
whatever the chunk size and whatever the number of devices (meshes of 1 and 2 of the 2 host
devices of one subprocess), and whether the chunk program was traced or loaded from the
program cache; the cache's key moves with everything the program closes over."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import numpy as np

from eabs_jax.batch import (REPORTED_TRUE, ChannelSpace, ChunkRunner, SampleSpace, base_key,
                            chunk_size_for, choice, chunks, fixed, normal, sample_run, to_columns,
                            uniform)
from eabs_jax.batch.distributions import draw
from eabs_jax.closed_loop import LoopConfig

SCRIPT = textwrap.dedent("""
    import sys, numpy as np, jax
    from jax.sharding import Mesh
    jax.config.update("jax_enable_x64", True)
    from eabs_jax.batch import *
    from eabs_jax.closed_loop import LoopConfig, default_evaluation
    from eabs_jax.params import make_params
    from studies.bench.bench_gains import standin_gains
    kinds = choice([0, 1, 3, 4])
    space = SampleSpace(uniform(4500, 5500), uniform(55, 72), choice([0, 1, 2, 3]), REPORTED_TRUE,
                        (("scale", uniform(0.9, 1.1)), ("scale", fixed(1.0)),
                         ("scale", uniform(0.9, 1.1)), ("scale", fixed(1.0))), None, fixed(1.0),
                        fixed(1.0),
                        ChannelSpace(kinds, uniform(0.6, 0.8), fixed(np.inf), (uniform(4, 8),) * 7,
                                     fixed(1.0), fixed(0.0)),
                        ChannelSpace(kinds, uniform(0.6, 0.8), fixed(0.5), (uniform(-8, -4),) * 7,
                                     fixed(1.0), fixed(0.0)))
    # determinism does not depend on the gain values: the LQR stand-in of the benchmark
    gains = stack_gains([standin_gains(make_params(p)) for p in PRESET_NAMES])
    evaluation = default_evaluation(0.2, (1.0, 0.05), 0.4)
    config = LoopConfig(window_capacity=202)
    out = {}
    for devices, size in [(1, 2)]:
        mesh = Mesh(np.array(jax.local_devices()[:devices]), ("runs",))
        runner = ChunkRunner(space, make_params(), gains, config, 1e-3, 1200, size, mesh=mesh,
                             lane_width=2)
        parts = [to_columns(*runner.run(base_key(7), c, evaluation)[1:])
                 for c in chunks(np.arange(12), runner.chunk_size)]
        for k in parts[0]:
            out[f"{devices}x{size}:{k}"] = np.concatenate([p[k] for p in parts])
    # chunks of 16 on both devices through a program cache: traced and exported by a first
    # runner, loaded (not traced) by a second one; both run the exported program everywhere
    from eabs_jax.batch.program_cache import ProgramCache
    mesh = Mesh(np.array(jax.local_devices()), ("runs",))
    hows = []
    for name in ("exported", "loaded"):
        runner = ChunkRunner(space, make_params(), gains, config, 1e-3, 1200, 16, mesh=mesh,
                             lane_width=2, programs=ProgramCache(sys.argv[2]))
        hows.append(runner.compile(base_key(7), evaluation)["program"])
        for k, v in to_columns(*runner.run(base_key(7), np.arange(12), evaluation)[1:]).items():
            out[f"{name}:{k}"] = v
    out["hows"] = np.array(hows)
    out["devices"] = np.array(len(jax.local_devices()))
    np.savez(sys.argv[1], **{k: (v.astype(str) if v.dtype == object else v) for k, v in out.items()})
""")


def _run(tmp_path, devices):
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    path = tmp_path / "rows.npz"
    subprocess.run([sys.executable, "-c", SCRIPT, str(path), str(tmp_path / "programs")],
                   env=env, check=True, timeout=600)
    return dict(np.load(path))


def test_sampling_is_pure_in_index():
    space = SampleSpace(normal(5000, 300, 4000, 6000), uniform(50, 72), choice([0, 1, 2, 3, 4]),
                        REPORTED_TRUE, (("scale", uniform(0.9, 1.1)),) * 4, None, fixed(1.0),
                        fixed(1.0), *(ChannelSpace(choice([0, 1]), uniform(1, 2), fixed(np.inf),
                                                   (uniform(1, 2),) * 7, fixed(0.0), fixed(0.0)),)
                        * 2)
    batch = jax.vmap(lambda i: sample_run(space, base_key(5), i))(np.arange(50))
    single = sample_run(space, base_key(5), 37)
    for a, b in zip(jax.tree_util.tree_leaves(batch), jax.tree_util.tree_leaves(single)):
        assert np.array_equal(np.asarray(a)[37], np.asarray(b))
    mass = np.asarray(batch.mass)
    assert mass.min() >= 4000 and mass.max() <= 6000
    assert set(np.asarray(batch.runway).tolist()) <= {0, 1, 2, 3, 4}
    # Burckhardt is reported as dry; the rest as themselves
    assert np.all(np.asarray(batch.reported)[np.asarray(batch.runway) == 4] == 0)


def test_choice_weights_and_fixed():
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    draws = np.asarray(jax.vmap(lambda k: draw(choice([0, 1, 2], [1, 0, 3]), k))(keys))
    assert set(draws.tolist()) == {0.0, 2.0}
    assert abs((draws == 2).mean() - 0.75) < 0.03
    assert float(draw(fixed(3.5), keys[0])) == 3.5


def test_chunk_size_from_memory_budget():
    config = LoopConfig(window_capacity=502)
    size = chunk_size_for(64, config, unit=8, n_runs=10_000)
    assert size % 8 == 0 and size >= 8
    assert chunk_size_for(1e6, config, unit=8, n_runs=20) == 24  # no larger than needed
    assert chunk_size_for(1e-3, config, unit=8, n_runs=20) == 8   # at least one unit


def test_rows_identical_across_chunk_sizes_and_devices(tmp_path):
    rows = _run(tmp_path, 2)
    assert int(rows["devices"]) == 2
    column = lambda run, name: rows[f"{run}:{name}"]
    exact = lambda a, b: np.array_equal(a, b, equal_nan=a.dtype.kind in "fc")
    names = [k.split(":", 1)[1] for k in rows if k.startswith("1x2:")]
    for name in names:
        # chunks of 2 (1 device x 1 lane, 6 chunks, the directly traced program) and one
        # padded chunk of 16 (2 devices x 4 lanes of 2, 12 runs, the exported program, traced
        # in that process or loaded from the cache): the same rows bit for bit
        one = column("1x2", name)
        assert exact(one, column("exported", name)) and exact(one, column("loaded", name)), name
    assert np.isfinite(column("1x2", "peak_J1")).all()
    assert list(rows["hows"]) == ["exported", "loaded"]
    assert len(list((tmp_path / "programs").glob("*.bin"))) == 1


def test_device_map_splits_in_order_and_checks_sizes():
    import jax.numpy as jnp
    import pytest
    from jax.sharding import Mesh

    from eabs_jax.batch import DeviceMap, gather

    mesh = Mesh(np.array(jax.local_devices()[:1]), ("runs",))
    double = DeviceMap(lambda x, scale: {"y": x * scale, "i": jnp.arange(x.shape[0])}, mesh, 6)
    out = gather(double(np.arange(6.0), 2.0), 4)
    assert np.array_equal(out["y"], [0.0, 2.0, 4.0, 6.0]) and out["i"].shape == (4,)
    with pytest.raises(ValueError, match="batch of 6"):
        double(np.arange(5.0), 2.0)
    flat = np.array(jax.local_devices()[:1]).reshape(1, 1)
    with pytest.raises(ValueError, match="1-D"):
        DeviceMap(lambda x: x, Mesh(flat, ("a", "b")), 2)


def test_program_cache_key_follows_the_closure_and_bad_files_are_misses(tmp_path):
    """Every value the chunk program closes over moves the runner's closure fingerprint (so a
    changed study never loads another's program); an unreadable file is a miss, not an
    error."""
    from eabs_jax.batch import PRESET_NAMES, stack_gains
    from eabs_jax.batch.program_cache import ProgramCache
    from eabs_jax.params import make_params
    from studies.bench.bench_gains import standin_gains

    gains = stack_gains([standin_gains(make_params(p)) for p in PRESET_NAMES])
    kinds = choice([0, 1])
    channel = ChannelSpace(kinds, uniform(0.6, 0.8), fixed(np.inf), (uniform(4, 8),) * 7,
                           fixed(1.0), fixed(0.0))
    space = SampleSpace(uniform(4500, 5500), uniform(55, 72), choice([0, 1]), REPORTED_TRUE,
                        (("scale", fixed(1.0)),) * 4, None, fixed(1.0), fixed(1.0), channel,
                        channel)
    cache = ProgramCache(tmp_path)
    args = dict(space=space, base=make_params(), gains=gains, config=LoopConfig(
        window_capacity=202), dt=1e-3, n_steps=1200, chunk_size=4, lane_width=4)
    closure = lambda **kw: ChunkRunner(**{**args, **kw}, programs=cache)._devices._closure
    reference = closure()
    assert closure() == reference
    doubled = jax.tree_util.tree_map(lambda g: 2 * g, gains)
    assert closure(gains=doubled) == reference        # the gains are an argument, not baked in
    changed = [closure(dt=5e-4), closure(n_steps=1300), closure(lane_width=2),
               closure(config=LoopConfig(window_capacity=202, ftc=False)),
               closure(base=make_params(m=5200.0)), closure(reference_bandwidth=20.0),
               closure(space=space._replace(v0=uniform(55, 70))),
               closure(gains=stack_gains([standin_gains(make_params())] * 4))]  # one set read
    assert len({reference, *changed}) == len(changed) + 1
    (tmp_path / "k.bin").write_bytes(b"not a program")
    (tmp_path / "k.json").write_text('{"namedtuples": []}')
    assert cache.load("k") is None and cache.load("absent") is None


def test_lanes_end_once_their_runs_stop_and_rows_keep_the_whole_horizon():
    """The chunk program sorts runs into lanes by a guess of their braking time and skips a
    lane's segments once its runs have stopped (low touchdown speeds on four runways, so the
    1.2 s horizon sees runs stop early, late and not at all).  Rows do not depend on the chunk
    (one chunk of 12 with half a lane of padding, or chunks of 4: other lanes, other lane
    positions, other lanes skipped), bit for bit; against the run's whole-horizon
    ``simulate_jit`` in index order at the same lane width every alarm, count and status is
    the same and every value agrees to a few ulp (the segmented program fuses some
    multiply-adds differently)."""
    from eabs_jax.batch import PRESET_NAMES, run_params, run_scenario, stack_gains
    from eabs_jax.closed_loop import default_evaluation
    from eabs_jax.closed_loop.simulate import simulate_jit
    from eabs_jax.params import make_params
    from studies.bench.bench_gains import standin_gains

    kinds = choice([0, 1, 3])
    space = SampleSpace(uniform(4500, 5500), uniform(5.3, 14.0), choice([0, 1, 2, 3]),
                        REPORTED_TRUE, (("scale", uniform(0.9, 1.1)),) * 4, None, fixed(1.0),
                        fixed(1.0),
                        ChannelSpace(kinds, uniform(0.3, 0.5), fixed(np.inf),
                                     (uniform(4, 8),) * 7, fixed(1.0), fixed(0.0)),
                        ChannelSpace(kinds, uniform(0.3, 0.5), fixed(0.5),
                                     (uniform(-8, -4),) * 7, fixed(1.0), fixed(0.0)))
    gains = stack_gains([standin_gains(make_params(p)) for p in PRESET_NAMES])
    evaluation = default_evaluation(0.2, (1.0, 0.05), 0.2)
    config = LoopConfig(window_capacity=202)
    base, n_steps, lane = make_params(), 1200, 4
    indices = np.arange(3, 13)                     # 10 runs
    by_chunk = {}
    for size in (12, 4):
        runner = ChunkRunner(space, base, gains, config, 1e-3, n_steps, size, lane_width=lane)
        parts = [to_columns(*runner.run(base_key(3), c, evaluation)[1:])
                 for c in chunks(indices, size)]
        by_chunk[size] = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    rows = by_chunk[12]
    order = runner.lane_order(base_key(3), indices[:4], False)
    assert not np.array_equal(order, np.arange(4))                # the lanes are reordered

    def one(index):
        sample = sample_run(space, base_key(3), index)
        g = jax.tree_util.tree_map(lambda a: a[sample.reported], gains)
        return simulate_jit(run_params(base, sample), g, run_scenario(sample), sample.key,
                            evaluation, 1e-3, n_steps, config).metrics

    full = jax.jit(jax.vmap(one))
    padded = np.concatenate([indices, np.full(2, indices[-1])]).astype(np.uint32)
    metrics = [full(padded[i:i + lane]) for i in range(0, padded.size, lane)]
    metrics = jax.tree_util.tree_map(lambda *m: np.concatenate(m)[:indices.size], *metrics)
    samples = jax.vmap(lambda i: sample_run(space, base_key(3), i))(indices.astype(np.uint32))
    reference = to_columns(jax.tree_util.tree_map(np.asarray, samples), metrics)
    stopped = np.isfinite(rows["stopping_time"])
    assert 0 < stopped.sum() < indices.size                      # some stop, some do not
    assert len(np.unique(rows["stopping_time"][stopped])) > 1
    for name, column in reference.items():
        a, b, c = rows[name], by_chunk[4][name], column
        floating = a.dtype.kind == "f"
        assert np.array_equal(a, b, equal_nan=floating), name
        if floating:
            assert np.allclose(a, c, rtol=1e-12, atol=1e-14, equal_nan=True), (name, a - c)
        else:
            assert np.array_equal(a, c), name


def test_lane_slots_deal_the_lanes_to_the_devices_in_turn():
    """The lane order's j-th lane lands on device j mod D, in order within the device's block;
    a permutation of the chunk, the identity on one device."""
    from eabs_jax.batch.runner import lane_slots

    assert np.array_equal(lane_slots(8, 2, 1), np.arange(8))
    slots = lane_slots(24, 2, 3)                  # 3 devices x 4 lanes of 2
    assert sorted(slots) == list(range(24))
    lane_of_device = (slots // 2) // 4, (slots // 2) % 4      # (device, lane in its block)
    for j in range(12):                           # lane j of the order: positions 2j, 2j+1
        assert {int(lane_of_device[0][2 * j])} == {j % 3} and lane_of_device[1][2 * j] == j // 3
        assert slots[2 * j + 1] == slots[2 * j] + 1


def test_one_gain_set_for_every_runway_is_read_once_with_the_same_rows():
    """Four equal gain rows (one set for every runway, as the robust design has): the runner
    reads the one set for the whole lane (matrix products over the lane) instead of one per
    run; against the per-run gather every alarm, count and status is the same and every value
    agrees to a few ulp (the products are summed in another order).  Every run here reports
    dry, so stacks that differ only in the other presets' rows read the same gains."""
    from eabs_jax.batch import PRESET_NAMES, stack_gains
    from eabs_jax.closed_loop import default_evaluation
    from eabs_jax.params import make_params
    from studies.bench.bench_gains import standin_gains

    kinds = choice([0, 1, 3])
    channel = lambda low, high: ChannelSpace(kinds, uniform(0.2, 0.4), fixed(np.inf),
                                             (uniform(low, high),) * 7, fixed(1.0), fixed(0.0))
    space = SampleSpace(uniform(4500, 5500), uniform(55, 72), choice([0]), REPORTED_TRUE,
                        (("scale", uniform(0.8, 1.2)),) * 4, None, fixed(1.0), fixed(1.0),
                        channel(4, 8), channel(-8, -4))
    dry, wet = (standin_gains(make_params(p)) for p in ("dry", "wet"))
    evaluation = default_evaluation(0.2, (1.0, 0.05), 0.2)
    rows = {}
    for name, stack in (("shared", stack_gains([dry] * len(PRESET_NAMES))),
                        ("per run", stack_gains([dry] + [wet] * (len(PRESET_NAMES) - 1)))):
        runner = ChunkRunner(space, make_params(), stack, LoopConfig(window_capacity=202),
                             1e-3, 400, 8, lane_width=4)
        assert runner.shared_gains == (name == "shared")
        rows[name] = to_columns(*runner.run(base_key(4), np.arange(8), evaluation)[1:])
    assert np.isfinite(rows["shared"]["peak_J1"]).all()
    assert rows["shared"]["sensor_alarm"].any() and not rows["shared"]["sensor_alarm"].all()
    for column, values in rows["shared"].items():
        other = rows["per run"][column]
        if values.dtype.kind == "f":
            assert np.allclose(values, other, rtol=1e-12, atol=1e-14, equal_nan=True), column
        else:
            assert np.array_equal(values, other), column
