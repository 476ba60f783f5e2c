"""``eabs tune`` driver: calibrate, tune thresholds / t* by Adam through the simulation, and
compare initial vs tuned on held-out seeds with the EXACT metrics (issue 6)."""
from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from studies.tuning.config import TuneConfig

#: Exact metrics of the before/after table: (key, label, unit).
TABLE = (("false_alarm", "false-alarm rate", ""), ("missed", "missed-detection rate", ""),
         ("delay", "mean detection delay", "s"), ("isolation", "isolation-error rate", ""),
         ("fs_error", "fs rel. sq. error", ""), ("fa_error", "fa rel. sq. error", ""))


def _keys(seed: int, tag: int, n: int):
    return jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), tag), n)


def _certify_artifact(path, params, design) -> dict:
    """Reload the written artifact and re-run the independent Theorem 1 check
    (:mod:`synthesis.certificate` via ``certify_theorem1``) on the W1 read from the file; the
    other pieces report the certificate their synthesis computed (``passed`` of each)."""
    from synthesis import load_gains
    from synthesis.artifact import summarize_parts
    from synthesis.scaling import scaled_model
    from synthesis.theorem1 import certify_theorem1

    gains, meta = load_gains(path, params=params, factorization=design.factorization)
    t1 = design.parts["theorem1"]
    cert = certify_theorem1(scaled_model(params, design.factorization), np.asarray(gains.W1),
                            t1.P, t1.eps, t1.region, R=t1.R)
    parts = {k: bool(v.get("certified", False)) for k, v in summarize_parts(design).items()}
    return {"artifact": str(path), "content_hash": meta["content_hash"],
            "theorem1_recertified_from_file": bool(cert.passed),
            "theorem1_lmi_margin": float(cert.lmi_margin), "failures": list(cert.failures),
            "parts_certified": parts, "passed": bool(cert.passed) and all(parts.values())}


def _observer1_layer(config: TuneConfig, params, gains):
    """The Theorem 1 layer as the tuner's scalar synthesis (None when ``[lmi] tune`` is empty)."""
    lmi = config.lmi
    if not lmi.tune:
        return None
    from synthesis.differentiable import (LayerSpec, RegularisedObserverSDP, TunedObserver,
                                          default_theta)
    from synthesis.region import Region
    from synthesis.scaling import scaled_model

    sdp = RegularisedObserverSDP(scaled_model(params, "paper"),
                                 LayerSpec(theorem="theorem1", decay=lmi.decay))
    theta0 = default_theta(lmi.eps, Region(lmi.radius, lmi.decay))
    return TunedObserver(sdp, gains, lmi.tune, theta0)


def _write_gains(out, params, design, layer, theta, certificate_log):
    """Gains artifact of the tuned design (Observer 1 from the layer at ``theta`` when LMI
    scalars were tuned), re-certified from the file."""
    from synthesis import save_gains
    from synthesis.design import DesignResult

    if layer is None:
        extra = {"tuning": "thresholds and t* only; gains unchanged by tuning"}
    else:
        obs = layer.observer_result(theta)
        design = DesignResult(design.gains._replace(W1=jnp.asarray(obs.W)), design.factorization,
                              design.design, design.fa_update, {**design.parts, "theorem1": obs},
                              dict(design.times))
        extra = {"tuning": f"Observer 1 from the differentiable Theorem 1 layer, tuned scalars "
                           f"{list(layer.names)}", "lmi_scalars": {"eps": obs.eps,
                                                                    "radius": obs.region.radius}}
    save_gains(out / "gains.npz", design, params, extra=extra)
    certificate = _certify_artifact(out / "gains.npz", params, design)
    certificate_log(f"gains certificate: {'PASSED' if certificate['passed'] else 'FAILED'} "
                    f"(Theorem 1 re-certified from {out / 'gains.npz'}: "
                    f"{certificate['theorem1_recertified_from_file']}, margin "
                    f"{certificate['theorem1_lmi_margin']:.3g}, parts "
                    f"{certificate['parts_certified']})")
    return certificate


def guard_floors(config: TuneConfig, params, loop, n_steps: int, log=print):
    """``floors(window_s, gains) -> (2,)`` of the ``[guard]`` (None when it is off): the largest
    fault-free peak of ``guard.runs`` calibration runs (noise keys from ``guard.seed``, forward
    only) at that t* (capped at ``window_max``), times ``fa_guard``."""
    from eabs_jax.closed_loop import fault_free_peaks, make_scenario, thresholds_from_peaks
    from eabs_jax.evaluation import Evaluation

    g, s = config.guard, config.study
    if g.fa_guard is None:
        return None
    scenario, keys = make_scenario(noise_scale=s.noise_scale), _keys(g.seed, 2, g.runs)

    def floors(window, gains):
        ev = Evaluation(jnp.asarray(min(window, s.window_max)), jnp.full(2, jnp.inf),
                        jnp.asarray(s.start))
        peaks = fault_free_peaks(params, gains, scenario, keys, ev, s.dt, n_steps, loop)
        return thresholds_from_peaks(peaks, "sup", g.fa_guard)

    log(f"false-alarm guard: J_th >= max of {g.runs} fault-free calibration peaks (seed "
        f"{g.seed}) x {g.fa_guard}, recomputed at every iterate's t*")
    return floors


def run_tuning(config: TuneConfig, out: Path, log=print) -> dict:
    from eabs_jax.closed_loop import (LoopConfig, fault_free_peaks, make_scenario,
                                      thresholds_from_peaks)
    from eabs_jax.evaluation import Evaluation
    from eabs_jax.params import make_params
    from eabs_jax.tuning import TuneParams, sample_scenarios, stack_scenarios, tune_evaluation
    from eabs_jax.tuning.optimize import exact_objective, make_objective
    from synthesis import design_gains

    s, ini, opt = config.study, config.initial, config.optimizer
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    params = make_params()
    log("synthesising gains (paper factorisation, Theorem 1 + controller + Theorem 3) ...")
    design = design_gains(params, "paper", "theorem3")
    layer = _observer1_layer(config, params, design.gains)
    theta0 = None
    gains0 = design.gains
    if layer is not None:
        theta0 = layer.initial()
        why = layer.check(theta0)
        if why is not None:
            raise ValueError(f"[lmi] initial scalars eps = {config.lmi.eps}, radius = "
                             f"{config.lmi.radius}: {why}")
        gains0 = layer.gains(jnp.asarray(theta0))
        log(f"Observer 1 from the Theorem 1 layer at eps = {config.lmi.eps}, radius = "
            f"{config.lmi.radius}; tuning {list(layer.names)}")

    n_steps = int(round(s.t_final / s.dt))
    loop = LoopConfig(window_capacity=int(s.window_max / s.dt) + 2, checkpoint=s.checkpoint,
                      scheme=s.scheme)
    log(f"calibrating thresholds on {ini.calibration_runs} fault-free runs (sup x {ini.margin}) ...")
    peaks = fault_free_peaks(params, gains0, make_scenario(noise_scale=s.noise_scale),
                             _keys(s.train_seed, 1, ini.calibration_runs),
                             Evaluation(jnp.asarray(ini.window), jnp.full(2, jnp.inf),
                                        jnp.asarray(s.start)), s.dt, n_steps, loop)
    th0 = thresholds_from_peaks(peaks, "sup", ini.margin)
    log(f"initial thresholds {th0.tolist()}, t* = {ini.window} s")
    tp0 = TuneParams(jnp.log(jnp.asarray(th0)), jnp.log(jnp.asarray(ini.window)))

    def objective(seed, n):
        scen = stack_scenarios(sample_scenarios(seed, n, s.t_final, onset=s.onset,
                                                fs_range=s.fs_range, fa_range=s.fa_range,
                                                noise_scale=s.noise_scale))
        return make_objective(params, gains0, scen, _keys(seed, 0, n), s.dt, n_steps, loop,
                              s.start, s.window_max, config.loss, config.surrogate)

    train = objective(s.train_seed, s.n_train)
    floors = guard_floors(config, params, loop, n_steps, log)
    if floors is not None:
        floor0 = floors(ini.window, gains0)
        log(f"guard floor at t* = {ini.window} s: {floor0.tolist()}" + (
            "; the initial thresholds are below it: tuning starts from them projected up"
            if np.any(th0 < floor0) else ""))
    log(f"tuning: {s.n_train} training scenarios x {s.t_final} s, {opt.iterations} Adam "
        f"iterations (lr {opt.learning_rate}) ...")
    t0 = time.perf_counter()
    result = tune_evaluation(train, tp0, steps=opt.iterations, learning_rate=opt.learning_rate,
                             log=log, synthesis=layer, theta0=theta0,
                             max_shrink=config.lmi.max_shrink, floors=floors)
    tune_s = time.perf_counter() - t0
    best, history = result.params, result.history
    log(f"selected iteration {result.selected} (lowest exact objective on the TRAINING batch: "
        f"{history[result.selected]['exact_loss']:.4f}, initial {history[0]['exact_loss']:.4f})")
    tuned = {"thresholds": np.exp(np.asarray(best.log_thresholds)).tolist(),
             "window": float(min(np.exp(float(best.log_window)), s.window_max)),
             "selected_iteration": result.selected}
    initial = {"thresholds": th0.tolist(), "window": float(ini.window)}
    if floors is not None:
        tuned["floor"] = history[result.selected]["floor"]
        initial["floor"] = history[0]["floor"]     # at the initial t* (and initial gains)
    gains_t = gains0
    if layer is not None:
        tuned["scalars"] = history[result.selected]["scalars"]
        initial["scalars"] = history[0]["scalars"]
        gains_t = jax.tree.map(jnp.asarray, layer.gains(jnp.asarray(result.theta)))
    certificate = _write_gains(out, params, design, layer,
                               None if layer is None else result.theta, log)

    log(f"held-out evaluation: {s.n_test} scenarios (seed {s.test_seed}) ...")
    test_objective = objective(s.test_seed, s.n_test)
    test = jax.jit(lambda tp, g: test_objective(tp, gains=g))
    heldout = {}
    for name, tp, g in (("initial", tp0, gains0), ("tuned", best, gains_t)):
        loss, (soft, hard) = test(tp, g)
        heldout[name] = {"surrogate_loss": float(loss),
                         "exact_loss": exact_objective(hard, config.loss),
                         "exact": {k: float(v) for k, v in hard._asdict().items()},
                         "surrogate": {k: float(v) for k, v in soft._asdict().items()}}
    heldout["initial"].update(initial)
    heldout["tuned"].update(tuned)
    heldout["test_seed"], heldout["n_test"] = s.test_seed, s.n_test

    (out / "tuned.json").write_text(json.dumps(
        {**tuned, "initial": initial, "history": history, "config": config.as_dict(),
         "certificate": certificate, "tune_time_s": tune_s,
         "total_time_s": time.perf_counter() - t_start}, indent=2))
    (out / "heldout.json").write_text(json.dumps(heldout, indent=2))
    plot_history(history, out / "loss_history.png")
    log(table(heldout))
    return {"tuned": tuned, "initial": initial, "heldout": heldout, "certificate": certificate,
            "history": history}


def table(heldout: dict) -> str:
    i, t = heldout["initial"], heldout["tuned"]
    rows = [f"held-out ({heldout['n_test']} scenarios, seed {heldout['test_seed']}), exact metrics",
            f"{'':24s} {'initial':>12s} {'tuned':>12s}",
            f"{'J1_th':24s} {i['thresholds'][0]:12.4g} {t['thresholds'][0]:12.4g}",
            f"{'J2_th':24s} {i['thresholds'][1]:12.4g} {t['thresholds'][1]:12.4g}",
            f"{'t* (s)':24s} {i['window']:12.4f} {t['window']:12.4f}"]
    if "floor" in t:
        for k in (0, 1):
            rows.append(f"{f'guard floor J{k + 1}':24s} {i['floor'][k]:12.4g} "
                        f"{t['floor'][k]:12.4g}")
    for name in t.get("scalars", {}):
        rows.append(f"{'LMI ' + name:24s} {i['scalars'][name]:12.4g} {t['scalars'][name]:12.4g}")
    for key, label, unit in TABLE:
        lab = f"{label} ({unit})" if unit else label
        rows.append(f"{lab:24s} {i['exact'][key]:12.4f} {t['exact'][key]:12.4f}")
    rows.append(f"{'exact objective':24s} {i['exact_loss']:12.4f} {t['exact_loss']:12.4f}")
    rows.append(f"{'surrogate loss':24s} {i['surrogate_loss']:12.4f} {t['surrogate_loss']:12.4f}")
    return "\n".join(rows)


def plot_history(history, path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [h["iter"] for h in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.plot(it, [h["loss"] for h in history], "k-o", ms=3, label="surrogate loss")
    a.plot(it, [h["exact_loss"] for h in history], "r-s", ms=3, label="exact objective")
    a.set_xlabel("iteration"); a.set_ylabel("loss"); a.legend(); a.grid(alpha=0.3)
    for key, style in (("false_alarm", "C0"), ("missed", "C1"), ("isolation", "C2"),
                       ("delay", "C3")):
        b.plot(it, [h["exact"][key] for h in history], style + "-", label=f"exact {key}")
        b.plot(it, [h["surrogate"][key] for h in history], style + ":", label=f"surr. {key}")
    b.set_xlabel("iteration"); b.set_ylabel("rate / delay (s)"); b.grid(alpha=0.3)
    b.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
