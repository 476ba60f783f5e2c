"""``eabs bench``: throughput of the closed loop against numpy, scipy and diffrax, the flop
limit, reverse-mode cost, device scaling and latency, all in one process on one machine
(device scaling in subprocesses).  Same closed loop, same RK4 step, same dt everywhere.

Throughput is closed-loop steps per second = batch * steps / wall time, compile time apart.
Each ratio is formed per repeat from measurements taken back to back (so a busy machine
affects both sides alike) and reported as min / median / max over the repeats.
"""
from __future__ import annotations

import ctypes
import datetime
import glob
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

QUICK = dict(steps=300, batches=[256], numpy_steps=30, numpy_batches=[256],
             scipy_runs=2, scipy_steps=20, diffrax_batches=[256], grad_batch=8, grad_steps=100,
             grad_memory_batch=64, grad_memory_steps=2000, devices=[1, 2], device_batch=256,
             device_steps=100, repeats=3, matmul_n=1024, landing_steps=2000, unrolls=[1],
             lane=None, lanes_batch=256, lanes=[64], latency_calls=200, gains="design",
             grad_modes=["none", "step", "segment"], variant_batches=[64],
             variants=["continuous", "digital"])
FULL = dict(steps=1000, batches=[1, 16, 256, 4096], numpy_steps=50,
            numpy_batches=[1, 16, 256, 4096], scipy_runs=3, scipy_steps=200,
            diffrax_batches=[1, 256, 4096], grad_batch=64, grad_steps=1000,
            grad_memory_batch=1024, grad_memory_steps=20000, devices=[1, 2, 4],
            device_batch=4096, device_steps=500, repeats=3, matmul_n=4096,
            landing_steps=14000, unrolls=[1, 2, 4, 8], lane=None, lanes_batch=4096,
            lanes=[16, 64, 256, 1024], latency_calls=2000, gains="design",
            grad_modes=["none", "step", "segment"], variant_batches=[1, 256, 4096],
            variants=None)
DT = 1e-3


def stats(values) -> dict:
    v = np.asarray(values, float)
    return {"min": float(np.min(v)), "median": float(np.median(v)), "max": float(np.max(v)),
            "n": int(v.size)}


def blas_info() -> dict:
    """Which OpenBLAS kernel numpy runs (numpy's bundled scipy-openblas, queried via ctypes)."""
    info = {"OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
            "OPENBLAS_L2_SIZE": os.environ.get("OPENBLAS_L2_SIZE")}
    import numpy

    libdir = Path(numpy.__file__).parent.parent / "numpy.libs"
    for path in glob.glob(str(libdir / "libscipy_openblas*.so")):
        lib = ctypes.CDLL(path)
        for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename",
                     "openblas_get_corename"):
            if hasattr(lib, name):
                fn = getattr(lib, name)
                fn.restype = ctypes.c_char_p
                info["corename"] = fn().decode()
                info["library"] = Path(path).name
                return info
    info["corename"] = "unknown"
    return info


def machine_info() -> dict:
    import jax

    model = platform.processor()
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = next(line.split(":", 1)[1].strip() for line in out.splitlines()
                     if line.startswith("Model name"))
    except (OSError, StopIteration):
        pass
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"cpu": model, "cores": os.cpu_count(), "date": datetime.date.today().isoformat(),
            "python": platform.python_version(), "jax": jax.__version__,
            "numpy": np.__version__, "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()], "loadavg_at_start": load,
            "blas": blas_info()}


def _timed(fn, *args):
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t0


class Setup:
    """Parameters, gains, a scenario with both faults inside the horizon, the evaluation."""

    def __init__(self, gains_source: str = "design", gains_file=None):
        from eabs_jax.closed_loop import LoopConfig, default_evaluation, make_scenario
        from eabs_jax.faults import make_fault
        from eabs_jax.params import make_params
        from studies.bench.bench_gains import bench_gains, load_gains

        self.params = make_params()
        if gains_file is not None:
            self.gains, self.gains_source = load_gains(gains_file), f"file {gains_file}"
        else:
            self.gains, self.gains_source = bench_gains(self.params, gains_source)
        fs = make_fault("oscillation", onset=0.05, magnitude=8.0, frequency=0.5,
                        channel="sensor")
        fa = make_fault("pulse", onset=0.1, duration=0.1, magnitude=-8.0, channel="actuator")
        self.scenario = make_scenario(sensor=fs, actuator=fa, target=0.1)
        self.evaluation = default_evaluation(thresholds=(0.5, 0.5), start=0.02)
        self.config = LoopConfig()

    def keys(self, batch):
        import jax

        return jax.random.split(jax.random.PRNGKey(0), batch)

    def one_run(self, n_steps, step=None, config=None):
        """One closed-loop run of ``n_steps`` as a function of its PRNG key, (final x,
        metrics): the public ``simulate_jit`` (``step=None``), else ``run_loop`` with the
        one-step function ``step`` (a peer's integrator).  ``config`` overrides the setup's
        ``LoopConfig`` (unroll, checkpointing)."""
        from eabs_jax.closed_loop.simulate import run_loop, simulate_jit

        s = self
        config = s.config if config is None else config

        def one(key):
            if step is None:
                r = simulate_jit(s.params, s.gains, s.scenario, key, s.evaluation, DT, n_steps,
                                 config)
            else:
                r = run_loop(s.params, s.gains, s.scenario, key, s.evaluation, DT, n_steps,
                             config, step=step)
            return r.final.x, r.metrics
        return one

    def jax_fn(self, n_steps, step=None, config=None, lane=None):
        """jit of the closed loop over a batch of keys, returning final state and metrics.

        ``lane=None``: one ``vmap`` over the whole batch.  ``lane=L``: ``lax.map`` over lanes
        of ``L`` runs, each lane a ``vmap``: the layout of the batch engine
        (:class:`eabs_jax.batch.ChunkRunner`, whose fixed lane width makes rows independent of
        the chunk size); ``eabs bench`` measures what it costs against the wide ``vmap``.
        """
        import jax

        one = self.one_run(n_steps, step, config)
        return jax.jit(in_lanes(jax.vmap(one), lane))

    def numpy_loop(self, config=None):
        """The hand-written numpy peer of the paper's loop (``config``: the setup's)."""
        from studies.bench.numpy_loop import NumpyClosedLoop

        return NumpyClosedLoop(self.params, self.gains, self.scenario, self.evaluation, DT,
                               self.config if config is None else config)

    def numpy_robust_loop(self, config):
        """The hand-written numpy peer of the runway-robust loop ``config``."""
        from studies.bench.numpy_robust_loop import NumpyRobustLoop

        return NumpyRobustLoop(self.params, self.gains, self.scenario, self.evaluation, DT,
                               config)


def in_lanes(batched, lane):
    """``batched`` (a function over a leading batch axis) run as ``lax.map`` over lanes of
    ``lane`` rows; ``lane=None`` or a batch no wider than one lane calls it directly."""
    import jax

    def run(keys):
        B = keys.shape[0]
        if lane is None or B <= lane:
            return batched(keys)
        if B % lane:
            raise ValueError(f"batch {B} is not a multiple of the lane width {lane}")
        out = jax.lax.map(batched, keys.reshape((B // lane, lane) + keys.shape[1:]))
        return jax.tree_util.tree_map(lambda a: a.reshape((B,) + a.shape[2:]), out)

    return run


def compile_and_time(fn, args, repeats):
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    _timed(compiled, *args)  # warm-up
    return compiled, compile_s, [_timed(compiled, *args) for _ in range(repeats)]


def bench_throughput(s: Setup, cfg: dict, log) -> dict:
    """eabs_jax (the public simulate_jit), numpy, scipy and diffrax; ratios paired per
    repeat."""
    from studies.bench.peers import diffrax_step, scipy_run

    R, n = cfg["repeats"], cfg["steps"]
    res = {"eabs_jax": {}, "eabs_jax_one_vmap": {}, "numpy_vectorized": {}, "scipy_per_run": {},
           "diffrax": {}}
    L = cfg["lane"]
    ratios = {"speedup_vs_numpy": {}, "speedup_vs_scipy": {}, "speedup_vs_diffrax": {},
              "lanes_over_one_vmap": {}}
    numpy_loop = s.numpy_loop()
    # scipy: a few single runs, steps/s extrapolates linearly in batch (one run at a time)
    scipy_rates = []
    nfev = 0
    for r in range(cfg["scipy_runs"]):
        t0 = time.perf_counter()
        _, nfev = scipy_run(numpy_loop, cfg["scipy_steps"], seed=r)
        scipy_rates.append(cfg["scipy_steps"] / (time.perf_counter() - t0))
    res["scipy_per_run"] = {"steps_per_s": scipy_rates, "steps": cfg["scipy_steps"],
                            "rhs_evaluations_per_step": nfev / cfg["scipy_steps"],
                            "note": "one run at a time; batch B takes B times as long"}
    log(f"scipy_per_run: {np.median(scipy_rates):.0f} steps/s")
    dstep = diffrax_step()
    for B in cfg["batches"]:
        keys = s.keys(B)
        # eabs_jax and diffrax in the same batch layout (``lane``: one vmap over the batch
        # when None, else lanes of L runs as the batch engine runs them)
        fn_pub = s.jax_fn(n, lane=L)
        c_pub, comp_pub, _ = compile_and_time(fn_pub, (keys,), 0)
        c_vm = (compile_and_time(s.jax_fn(n), (keys,), 0)[0]
                if L is not None and B > L else None)
        c_dfx = None
        if B in cfg["diffrax_batches"]:
            c_dfx, comp_dfx, _ = compile_and_time(s.jax_fn(n, step=dstep, lane=L), (keys,), 0)
        t_pub, t_vm, t_dfx, t_np = [], [], [], []
        for r in range(R):
            t_pub.append(_timed(c_pub, keys))
            if c_vm is not None:
                t_vm.append(_timed(c_vm, keys))
            if c_dfx is not None:
                t_dfx.append(_timed(c_dfx, keys))
            if B in cfg["numpy_batches"]:
                t0 = time.perf_counter()
                numpy_loop.run(B, cfg["numpy_steps"], seed=r)
                t_np.append(time.perf_counter() - t0)
        thr = lambda ts, steps: [B * steps / t for t in ts]  # noqa: E731
        res["eabs_jax"][B] = {"steps_per_s": thr(t_pub, n), "compile_s": comp_pub}
        if t_vm:
            res["eabs_jax_one_vmap"][B] = {"steps_per_s": thr(t_vm, n)}
            ratios["lanes_over_one_vmap"][B] = stats(np.array(t_vm) / np.array(t_pub))
        if t_dfx:
            res["diffrax"][B] = {"steps_per_s": thr(t_dfx, n), "compile_s": comp_dfx}
            ratios["speedup_vs_diffrax"][B] = stats(np.array(t_dfx) / np.array(t_pub))
        if t_np:
            np_thr = thr(t_np, cfg["numpy_steps"])
            res["numpy_vectorized"][B] = {"steps_per_s": np_thr, "steps": cfg["numpy_steps"]}
            ratios["speedup_vs_numpy"][B] = stats(np.array(thr(t_pub, n)) / np.array(np_thr))
        ratios["speedup_vs_scipy"][B] = stats(
            np.array(thr(t_pub, n)) / np.median(scipy_rates))
        log(f"B={B}: eabs_jax {np.median(thr(t_pub, n)):.0f} steps/s, numpy "
            f"{np.median(thr(t_np, cfg['numpy_steps'])) if t_np else float('nan'):.0f}, diffrax "
            f"{np.median(thr(t_dfx, n)) if t_dfx else float('nan'):.0f}")
    return {"results": res, "ratios": ratios, "steps": n, "dt": DT, "lane": L}


def loop_variants() -> dict:
    """The loop configurations ``eabs bench`` compares: the paper's continuous-time loop, its
    digital (sampled-data) and float32 forms, and the runway-robust loop in the same three."""
    from eabs_jax.closed_loop import ROBUST_LOOP, LoopConfig

    return {"continuous": LoopConfig(), "digital": LoopConfig(controller="digital"),
            "float32": LoopConfig(precision="float32"),
            "robust": LoopConfig(**ROBUST_LOOP),
            "robust_digital": LoopConfig(**ROBUST_LOOP, controller="digital"),
            "robust_float32": LoopConfig(**ROBUST_LOOP, precision="float32")}


def bench_variants(s: Setup, cfg: dict, log) -> dict:
    """Throughput of :func:`loop_variants` at ``variant_batches`` (lanes of ``cfg["lane"]``),
    the variants timed in turn within each repeat; the ratios (steps/s of the first over the
    second of each pair) are paired per repeat.  The hand-written numpy peers of the
    ``continuous`` and the ``robust`` variant (:mod:`studies.bench.numpy_loop`,
    :mod:`studies.bench.numpy_robust_loop`; ``numpy_steps`` steps, at the ``numpy_batches``,
    none when the key is absent) are timed in the same repeats: ``continuous_over_numpy`` and
    ``robust_over_numpy``."""
    R, n = cfg["repeats"], cfg["steps"]
    variants = loop_variants()
    if cfg["variants"] is not None:           # a subset (the quick mode: two compilations)
        variants = {name: variants[name] for name in cfg["variants"]}
    res = {name: {} for name in variants}
    peers = {"continuous": lambda: s.numpy_loop(variants["continuous"]),
             "robust": lambda: s.numpy_robust_loop(variants["robust"])}
    peers = {name: make() for name, make in peers.items()
             if name in variants and cfg.get("numpy_batches")}
    res.update({f"numpy_{name}": {} for name in peers})
    pairs = {"digital_over_continuous": ("digital", "continuous"),
             "float32_over_float64": ("float32", "continuous"),
             "robust_digital_over_robust": ("robust_digital", "robust"),
             "robust_float32_over_float64": ("robust_float32", "robust"),
             "robust_over_continuous": ("robust", "continuous")}
    pairs = {name: pair for name, pair in pairs.items() if set(pair) <= set(variants)}
    ratios = {name: {} for name in pairs}
    ratios.update({f"{name}_over_numpy": {} for name in peers})
    for B in cfg["variant_batches"]:
        keys = s.keys(B)
        compiled = {}
        for name, config in variants.items():
            fn = s.jax_fn(n, config=config, lane=cfg["lane"])
            compiled[name], comp, _ = compile_and_time(fn, (keys,), 0)
            res[name][B] = {"compile_s": comp, "steps_per_s": []}
        times = {name: [] for name in variants}
        timed_peers = peers if B in cfg.get("numpy_batches", ()) else {}
        t_np = {name: [] for name in timed_peers}
        for r in range(R):
            for name in variants:
                times[name].append(_timed(compiled[name], keys))
            for name, peer in timed_peers.items():
                t0 = time.perf_counter()
                peer.run(B, cfg["numpy_steps"], seed=r)
                t_np[name].append(time.perf_counter() - t0)
        for name in variants:
            res[name][B]["steps_per_s"] = [B * n / t for t in times[name]]
        for ratio, (fast, slow) in pairs.items():
            ratios[ratio][B] = stats(np.array(times[slow]) / np.array(times[fast]))
        for name in timed_peers:
            np_thr = [B * cfg["numpy_steps"] / t for t in t_np[name]]
            res[f"numpy_{name}"][B] = {"steps_per_s": np_thr, "steps": cfg["numpy_steps"]}
            ratios[f"{name}_over_numpy"][B] = stats(
                np.array(res[name][B]["steps_per_s"]) / np.array(np_thr))
        log(f"variants B={B}: " + ", ".join(
            f"{name} {np.median(res[name][B]['steps_per_s']):.3g}"
            for name in [*variants, *(f"numpy_{p}" for p in timed_peers)]) + " steps/s")
    return {"results": res, "ratios": ratios, "steps": n,
            "configs": {name: dict(c._asdict()) for name, c in variants.items()}}


def bench_unroll(s: Setup, cfg: dict, log) -> dict:
    B = 256
    keys = s.keys(B)
    out = {}
    for u in cfg["unrolls"]:
        c, comp, ts = compile_and_time(s.jax_fn(cfg["steps"], config=s.config._replace(unroll=u)),
                                       (keys,), cfg["repeats"])
        out[u] = {"steps_per_s": [B * cfg["steps"] / t for t in ts], "compile_s": comp}
        log(f"unroll={u} (B={B}): {np.median(out[u]['steps_per_s']):.0f} steps/s")
    return {"batch": B, "by_unroll": out}


def bench_lanes(s: Setup, cfg: dict, log) -> dict:
    """Throughput at one large batch against the lane width (``None`` = one wide vmap)."""
    B = cfg["lanes_batch"]
    keys = s.keys(B)
    out = {}
    for lane in cfg["lanes"]:
        c, comp, ts = compile_and_time(s.jax_fn(cfg["steps"], lane=lane),
                                       (keys,), cfg["repeats"])
        out[str(lane)] = {"steps_per_s": [B * cfg["steps"] / t for t in ts], "compile_s": comp}
        log(f"lane={lane} (B={B}): {np.median(out[str(lane)]['steps_per_s']):.0f} steps/s")
    return {"batch": B, "by_lane": out}


def peak_flops(n: int, repeats: int) -> dict:
    """Peak of this machine: a large float64 matmul, numpy (OpenBLAS) and XLA."""
    import jax
    import jax.numpy as jnp

    a = np.random.default_rng(0).standard_normal((n, n))
    b = np.random.default_rng(1).standard_normal((n, n))
    a @ b
    np_rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        np_rates.append(2 * n**3 / (time.perf_counter() - t0))
    ja, jb = jnp.asarray(a), jnp.asarray(b)
    mm = jax.jit(jnp.matmul)
    _timed(mm, ja, jb)
    jx_rates = [2 * n**3 / _timed(mm, ja, jb) for _ in range(repeats)]
    return {"n": n, "numpy_flop_s": np_rates, "xla_flop_s": jx_rates,
            "peak_flop_s": float(max(max(np_rates), max(jx_rates)))}


def step_cost(s: Setup) -> dict:
    """XLA cost analysis of one jitted closed-loop step (step + alarms + metrics), batch 1."""
    import jax
    import jax.numpy as jnp

    from eabs_jax.closed_loop.metrics import accumulate, accumulators_init
    from eabs_jax.closed_loop.simulate import initial_loop_state
    from eabs_jax.closed_loop.simulate import make_loop
    from eabs_jax.closed_loop.step import loop_step
    from eabs_jax.evaluation import alarms
    from eabs_jax.faults import fault_span

    loop = make_loop(s.params, s.gains, s.scenario, s.evaluation, DT, s.config)
    spans = (fault_span(s.scenario.sensor, 1.0), fault_span(s.scenario.actuator, 1.0))
    state = initial_loop_state(s.params, s.gains, loop.model, s.config.window_capacity)
    acc = accumulators_init()
    key = jax.random.PRNGKey(0)

    def f(state, acc, k):
        new, sig = loop_step(state, k, key, loop)
        fired = alarms(sig.J, s.evaluation, sig.t)
        return new, accumulate(acc, sig, fired, spans, s.evaluation, loop.dt, s.params.R)

    ca = jax.jit(f).lower(state, acc, jnp.asarray(3)).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    out = {"step": {"flops": float(ca.get("flops", np.nan)),
                    "transcendentals": float(ca.get("transcendentals", np.nan)),
                    "bytes_accessed": float(ca.get("bytes accessed", np.nan))}}
    out["jitted_step"] = jax.jit(
        lambda st, k: loop_step(st, k, key, loop)[0]), state
    return out


def bench_limit(s: Setup, cfg: dict, thr: dict, log) -> tuple[dict, tuple]:
    cost = step_cost(s)
    jitted = cost.pop("jitted_step")
    peak = peak_flops(cfg["matmul_n"], cfg["repeats"])
    best_B = max(thr["results"]["eabs_jax"], key=lambda b: np.median(
        thr["results"]["eabs_jax"][b]["steps_per_s"]))
    rates = np.array(thr["results"]["eabs_jax"][best_B]["steps_per_s"])
    achieved = rates * cost["step"]["flops"]
    out = {"flops_per_step": cost["step"]["flops"],
           "transcendentals_per_step": cost["step"]["transcendentals"],
           "cost_analysis": cost, "at_batch": best_B,
           "achieved_flop_s": stats(achieved), "peak": peak,
           "fraction_of_peak": stats(achieved / peak["peak_flop_s"]),
           "method": "XLA cost_analysis of one jitted step (loop_step + alarms + metrics) at "
                     "batch 1; peak = best float64 matmul (numpy/OpenBLAS or XLA) this run"}
    log(f"flops/step {out['flops_per_step']:.0f}, achieved "
        f"{out['achieved_flop_s']['median'] / 1e9:.3f} GFLOP/s of peak "
        f"{peak['peak_flop_s'] / 1e9:.1f} GFLOP/s")
    return out, jitted


def bench_grad(s: Setup, cfg: dict, log) -> dict:
    """Gradient of a batch loss through the whole horizon w.r.t. the gains, vs the forward."""
    import jax
    import jax.numpy as jnp

    from eabs_jax.closed_loop.simulate import segment_length, simulate_jit

    B, n, R = cfg["grad_batch"], cfg["grad_steps"], cfg["repeats"]
    keys = s.keys(B)
    segment = segment_length(n)

    def loss(gains, checkpoint):
        config = s.config._replace(checkpoint=checkpoint)

        def one(key):
            r = simulate_jit(s.params, gains, s.scenario, key, s.evaluation, DT, n, config)
            final, m = r.final, r.metrics
            return final.x[0] + 1e-3 * final.x[1] + jnp.sum(final.window.running) + m.peak_J1
        return jnp.mean(jax.vmap(one)(keys))

    def mem(compiled):
        try:
            ma = compiled.memory_analysis()
            return {"temp_bytes": int(ma.temp_size_in_bytes),
                    "argument_bytes": int(ma.argument_size_in_bytes),
                    "output_bytes": int(ma.output_size_in_bytes)}
        except Exception as err:  # noqa: BLE001 - backend without memory analysis
            return {"error": repr(err)}

    fwd = jax.jit(lambda g: loss(g, "none"))
    cf, comp_f, tf = compile_and_time(fwd, (s.gains,), R)
    out = {"batch": B, "steps": n, "segment": segment, "forward": {"s": tf, "compile_s": comp_f, "memory": mem(cf)},
           "loss": "mean over the batch of v_final + 1e-3 w_final + window sums + peak J1; "
                   "gradient w.r.t. every gain (S, Q, W1, W2, V2, K, rho)"}
    for ck in cfg["grad_modes"]:
        if ck not in ("none", "step", "segment"):
            raise ValueError(f"unknown grad mode {ck!r}; choose from none, step, segment")
        g = jax.jit(jax.grad(lambda gg, ck=ck: loss(gg, ck)))
        cg, comp_g, tg = compile_and_time(g, (s.gains,), R)
        tfwd = [_timed(cf, s.gains) for _ in range(R)]
        out[f"grad_checkpoint_{ck}"] = {
            "s": tg, "compile_s": comp_g, "memory": mem(cg),
            "grad_over_forward": stats(np.array(tg) / np.array(tfwd))}
        fm, gm = out["forward"]["memory"], out[f"grad_checkpoint_{ck}"]["memory"]
        if "temp_bytes" in fm and "temp_bytes" in gm:
            out[f"grad_checkpoint_{ck}"]["peak_temp_over_forward"] = (
                gm["temp_bytes"] / max(fm["temp_bytes"], 1))
        log(f"grad ({ck}): {np.median(np.array(tg) / np.array(tfwd)):.2f}x forward, temp "
            f"{gm.get('temp_bytes', 0) / 2**20:.1f} MiB (forward {fm.get('temp_bytes', 0) / 2**20:.1f})")
    # grad_memory_steps = 0 skips the full-horizon compile (the smoke test)
    out["full_horizon_memory"] = (grad_memory(s, cfg["grad_memory_batch"],
                                              cfg["grad_memory_steps"], mem, log)
                                  if cfg["grad_memory_steps"] else None)
    return out


def grad_memory(s: Setup, batch: int, n_steps: int, mem, log) -> dict:
    """Peak memory of a full-horizon batch gradient, from XLA's memory analysis of the compiled
    program (compiled, not run): segment checkpointing (about sqrt(n) steps per segment)."""
    import jax
    import jax.numpy as jnp

    from eabs_jax.closed_loop.simulate import segment_length, simulate_jit

    keys = s.keys(batch)
    segment = segment_length(n_steps)
    config = s.config._replace(checkpoint="segment")

    def loss(gains):
        def one(key):
            r = simulate_jit(s.params, gains, s.scenario, key, s.evaluation, DT, n_steps, config)
            return r.final.x[0] + r.metrics.peak_J1
        return jnp.mean(jax.vmap(one)(keys))

    t0 = time.perf_counter()
    compiled = jax.jit(jax.grad(loss)).lower(s.gains).compile()
    out = {"batch": batch, "steps": n_steps, "horizon_s": n_steps * DT, "segment": segment,
           "compile_s": time.perf_counter() - t0, "memory": mem(compiled),
           "note": "memory_analysis of the compiled gradient (not executed)"}
    total = sum(v for k, v in out["memory"].items() if k.endswith("_bytes"))
    out["total_gib"] = total / 2**30
    log(f"full-horizon gradient, {batch} runs x {n_steps} steps (segment checkpointing): "
        f"{out['total_gib']:.2f} GiB")
    return out


def bench_devices(s: Setup, cfg: dict, out_dir: Path, log) -> dict:
    """Throughput against the local device count: subprocesses with forced CPU devices
    (the parent's gains are handed over in a file, so every process runs the same loop)."""
    from studies.bench.bench_gains import save_gains

    gains_file = out_dir / "bench_gains.npz"
    save_gains(s.gains, gains_file)
    out = {}
    for nd in cfg["devices"]:
        env = dict(os.environ)
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                            f" --xla_force_host_platform_device_count={nd}").strip()
        cmd = [sys.executable, "-m", "studies.bench.devices", "--batch",
               str(cfg["device_batch"]), "--steps", str(cfg["device_steps"]), "--repeats",
               str(cfg["repeats"]), "--gains", str(gains_file), "--lane", str(cfg["lane"] or 0)]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env,
                              cwd=str(Path(__file__).resolve().parents[2]))
        if proc.returncode != 0:
            out[nd] = {"error": proc.stderr[-2000:]}
            continue
        out[nd] = json.loads(proc.stdout.strip().splitlines()[-1])
        log(f"devices={nd}: {np.median(out[nd]['steps_per_s']):.0f} steps/s")
    base = out.get(1, {}).get("steps_per_s")
    for nd, r in out.items():
        if base and "steps_per_s" in r:
            r["speedup_vs_1_device"] = stats(np.array(r["steps_per_s"]) / np.median(base))
    return {"batch": cfg["device_batch"], "steps": cfg["device_steps"], "by_devices": out,
            "note": "forced host devices share this machine's cores"}


def bench_latency(s: Setup, cfg: dict, jitted, log) -> dict:
    import jax
    import jax.numpy as jnp

    fn, state = jitted
    k = jnp.asarray(1)
    jax.block_until_ready(fn(state, k))
    per_call = []
    for _ in range(cfg["repeats"]):
        t0 = time.perf_counter()
        for _ in range(cfg["latency_calls"]):
            jax.block_until_ready(fn(state, k))
        per_call.append((time.perf_counter() - t0) / cfg["latency_calls"])
    n = cfg["landing_steps"]
    fn1 = s.jax_fn(n)
    keys = s.keys(1)
    _, comp, ts = compile_and_time(fn1, (keys,), cfg["repeats"])
    out = {"step_call_us": stats(np.array(per_call) * 1e6),
           "step_call_note": "one jitted closed-loop step called from Python at batch 1 "
                             "(measurement, observer + controller update, RK4 of plant and "
                             "observers, window), dispatch included",
           "landing_steps": n, "landing_compile_s": comp,
           "in_scan_step_us": stats(np.array(ts) / n * 1e6),
           "simulated_s_per_wall_s": stats(n * DT / np.array(ts))}
    log(f"latency: {out['step_call_us']['median']:.1f} us/call, "
        f"{out['simulated_s_per_wall_s']['median']:.0f} simulated s per wall s")
    return out


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    ax = axes[0]
    res = result["throughput"]["results"]
    for name, style in (("eabs_jax", "o-"), ("diffrax", "s-"), ("numpy_vectorized", "^-")):
        pts = sorted((int(b), np.median(v["steps_per_s"])) for b, v in res[name].items())
        if pts:
            ax.plot(*zip(*pts), style, label=name)
    sc = np.median(res["scipy_per_run"]["steps_per_s"])
    ax.axhline(sc, color="k", ls=":", label="scipy_per_run (any batch)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("batch size")
    ax.set_ylabel("closed-loop steps / s")
    ax.legend(fontsize=8)
    ax.set_title("throughput against batch size")
    ax = axes[1]
    dev = result["devices"]["by_devices"]
    pts = sorted((int(d), np.median(v["steps_per_s"])) for d, v in dev.items()
                 if "steps_per_s" in v)
    if pts:
        ax.plot(*zip(*pts), "o-")
    ax.set_xlabel("forced CPU devices")
    ax.set_ylabel("closed-loop steps / s")
    ax.set_title(f"device scaling (batch {result['devices']['batch']})")
    fig.suptitle(f"{result['machine']['cpu']}, {result['machine']['cores']} cores, "
                 f"{result['machine']['date']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_bench(quick: bool, out: Path, log=print, overrides: dict | None = None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    cfg = dict(QUICK if quick else FULL)
    unknown = set(overrides or {}) - set(cfg)
    if unknown:
        raise ValueError(f"unknown bench size keys {sorted(unknown)}")
    cfg.update(overrides or {})
    t_start = time.perf_counter()
    s = Setup(cfg["gains"])
    result = {"mode": "quick" if quick else "full", "settings": cfg, "dt": DT,
              "machine": machine_info(), "gains": s.gains_source,
              "scenario": "oscillating wheel-speed sensor fault from 0.05 s, actuator pulse "
                          "0.1-0.2 s, slip target 0.1, default noise; paper factorisation, "
                          "estimate scheme, ftc, ring window"}
    log(f"machine: {result['machine']['cpu']}, BLAS {result['machine']['blas']['corename']}")
    result["throughput"] = bench_throughput(s, cfg, log)
    result["variants"] = bench_variants(s, cfg, log)
    result["unroll"] = bench_unroll(s, cfg, log)
    result["lanes"] = bench_lanes(s, cfg, log)
    result["limit"], jitted = bench_limit(s, cfg, result["throughput"], log)
    # grad_modes = [] skips the reverse-mode section (its compile; the smoke test)
    result["grad"] = bench_grad(s, cfg, log) if cfg["grad_modes"] else None
    result["devices"] = bench_devices(s, cfg, out, log)
    result["latency"] = bench_latency(s, cfg, jitted, log)
    result["summary"] = summary(result)
    result["wall_s"] = time.perf_counter() - t_start
    (out / "bench.json").write_text(json.dumps(result, indent=2, default=_json_default))
    plot(result, out / "bench.png")
    log(f"wrote {out / 'bench.json'} and {out / 'bench.png'} in {result['wall_s']:.0f} s")
    return result


def summary(result: dict) -> dict:
    """The headline ratios (each min/median/max over repeats)."""
    r = result["throughput"]["ratios"]
    robust = result["variants"]["ratios"].get("robust_over_numpy", {})
    biggest = lambda d: d[max(d, key=int)] if d else None  # noqa: E731
    grad = result["grad"] or {}
    return {
        "robust_over_numpy": biggest(robust),
        "robust_over_numpy_batch": max(robust, key=int, default=None),
        "speedup_vs_numpy": biggest(r["speedup_vs_numpy"]),
        "speedup_vs_numpy_batch": max(r["speedup_vs_numpy"], key=int, default=None),
        "speedup_vs_scipy": biggest(r["speedup_vs_scipy"]),
        "speedup_vs_scipy_batch": max(r["speedup_vs_scipy"], key=int),
        "speedup_vs_diffrax": biggest(r["speedup_vs_diffrax"]),
        "speedup_vs_diffrax_batch": max(r["speedup_vs_diffrax"], key=int, default=None),
        "lanes_over_one_vmap": biggest(r["lanes_over_one_vmap"]),
        "fraction_of_peak": result["limit"]["fraction_of_peak"],
        "grad_over_forward": grad.get("grad_checkpoint_none", {}).get("grad_over_forward"),
        "grad_over_forward_checkpointed": grad.get("grad_checkpoint_step", {}).get(
            "grad_over_forward"),
    }


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
