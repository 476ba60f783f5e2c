"""``eabs tune`` driver: calibrate, tune thresholds / t* by Adam through the simulation, and
compare initial vs tuned on held-out seeds with the EXACT metrics."""
from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from studies.tuning.history_plot import plot_history
from studies.tuning.tuning_file import TuneConfig

#: Exact metrics of the before/after table: (key, label, unit).
TABLE = (("false_alarm", "false-alarm rate", ""), ("missed", "missed-detection rate", ""),
         ("delay", "mean detection delay", "s"), ("isolation", "isolation-error rate", ""),
         ("fs_error", "fs rel. sq. error", ""), ("fa_error", "fa rel. sq. error", ""))


#: The observer each ``[lmi] observer`` layer designs.
OBSERVERS = {"theorem1": "Observer 1 (Theorem 1)", "theorem2": "Observer 2 (Theorem 2)",
             "theorem4": "controller and Observer 2 (Theorem 4, one step)"}


def _keys(seed: int, tag: int, n: int):
    return jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), tag), n)


def _certify_artifact(path, params, design, observer: str = "theorem1", layer=None) -> dict:
    """Reload the written artifact and re-run the independent check of the ``observer`` whose
    gains tuning may have changed, on the gains read from the file (``certify_theorem1`` /
    ``certify_theorem2`` of :mod:`synthesis.certificate`; Theorem 4: (40)-(41) re-solved at the
    file's K, W2, V2 and certified, :func:`synthesis.theorem4_layer.certify_gains` with the
    ``layer``'s regions); the other pieces report the certificate their synthesis computed
    (``passed`` of each)."""
    from synthesis import load_gains
    from synthesis.artifact import summarize_parts
    from synthesis.scaling import scaled_model

    gains, meta = load_gains(path, params=params, factorization=design.factorization)
    part, M = design.parts[observer], scaled_model(params, design.factorization)
    if observer == "theorem4":
        from synthesis.theorem4_layer import certify_gains
        s = part.scalars
        margin, failures = certify_gains(layer.sdp, gains.K, gains.W2, gains.V2, s["gamma"],
                                         s["theta1"], s["theta2"])
        passed = not failures
    else:
        if observer == "theorem1":
            from synthesis.theorem1 import certify_theorem1
            cert = certify_theorem1(M, np.asarray(gains.W1), part.P, part.eps, part.region,
                                    R=part.R)
        else:
            from synthesis.theorem2 import certify_theorem2
            cert = certify_theorem2(M, np.asarray(gains.W2), np.asarray(gains.V2), part.P,
                                    part.eps, part.region, float(gains.rho), R=part.R)
        margin, failures, passed = float(cert.lmi_margin), list(cert.failures), cert.passed
    parts = {k: bool(v.get("certified", False)) for k, v in summarize_parts(design).items()}
    return {"artifact": str(path), "content_hash": meta["content_hash"],
            f"{observer}_recertified_from_file": bool(passed),
            f"{observer}_lmi_margin": float(margin), "failures": failures,
            "parts_certified": parts, "passed": bool(passed) and all(parts.values())}


def _observer_layer(config: TuneConfig, params, gains):
    """The ``[lmi] observer`` layer as the tuner's scalar synthesis (None when ``[lmi] tune``
    is empty)."""
    lmi = config.lmi
    if not lmi.tune:
        return None
    from synthesis.differentiable import (LayerSpec, RegularisedObserverSDP, TunedObserver,
                                          default_theta)
    from synthesis.region import Region
    from synthesis.scaling import scaled_model

    if lmi.observer == "theorem4":
        from synthesis.theorem4_layer import Theorem4SDP, Theorem4Spec, TunedTheorem4
        sdp4 = Theorem4SDP(scaled_model(params, "paper"), Theorem4Spec(rho=float(gains.rho)))
        return TunedTheorem4(sdp4, gains, lmi.tune,
                             np.log([lmi.gamma, lmi.theta1, lmi.theta2, lmi.eps4]))
    sdp = RegularisedObserverSDP(scaled_model(params, "paper"),
                                 LayerSpec(theorem=lmi.observer, decay=lmi.decay,
                                           rho=float(gains.rho)))
    theta0 = default_theta(lmi.eps, Region(lmi.radius, lmi.decay))
    return TunedObserver(sdp, gains, lmi.tune, theta0)


def _write_gains(out, params, design, layer, theta, certificate_log):
    """Gains artifact of the tuned design (the layer's observer at ``theta`` when LMI scalars
    were tuned), re-certified from the file."""
    from synthesis import save_gains
    from synthesis.design import DesignResult

    observer = "theorem1" if layer is None else layer.observer
    if layer is None:
        extra = {"tuning": "thresholds and t* only; gains unchanged by tuning"}
    elif observer == "theorem4":
        part = layer.theorem4_result(theta)
        gains = design.gains._replace(K=jnp.asarray(part.K), W2=jnp.asarray(part.W),
                                      V2=jnp.asarray(part.V))
        design = DesignResult(gains, design.factorization, design.design, design.fa_update,
                              {**design.parts, observer: part}, dict(design.times))
        extra = {"tuning": f"{OBSERVERS[observer]} from the differentiable layer, tuned scalars "
                           f"{list(layer.names)}",
                 "lmi_scalars": {k: part.scalars[k] for k in ("gamma", "theta1", "theta2")}
                 | {"eps4": part.eps}}
    else:
        obs = layer.observer_result(theta)
        gains = (design.gains._replace(W1=jnp.asarray(obs.W)) if observer == "theorem1" else
                 design.gains._replace(W2=jnp.asarray(obs.W), V2=jnp.asarray(obs.V)))
        design = DesignResult(gains, design.factorization, design.design, design.fa_update,
                              {**design.parts, observer: obs}, dict(design.times))
        extra = {"tuning": f"{OBSERVERS[observer]} from the differentiable layer, tuned scalars "
                           f"{list(layer.names)}", "lmi_scalars": {"eps": obs.eps,
                                                                    "radius": obs.region.radius}}
    save_gains(out / "gains.npz", design, params, extra=extra)
    certificate = _certify_artifact(out / "gains.npz", params, design, observer, layer)
    certificate_log(f"gains certificate: {'PASSED' if certificate['passed'] else 'FAILED'} "
                    f"({observer} re-certified from {out / 'gains.npz'}: "
                    f"{certificate[observer + '_recertified_from_file']}, margin "
                    f"{certificate[observer + '_lmi_margin']:.3g}, parts "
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


def _check_step(dt, gains, params) -> None:
    from eabs_jax.ts import ts_model
    from studies.validation import step_against_gains

    step_against_gains(dt, gains, ts_model(params, "paper"), "[study] dt")


def run_tuning(config: TuneConfig, out: Path, log=print) -> dict:
    from eabs_jax.closed_loop import (LoopConfig, fault_free_peaks, make_scenario,
                                      thresholds_from_peaks)
    from eabs_jax.evaluation import Evaluation
    from eabs_jax.params import make_params
    from eabs_jax.tuning import TuneParams, sample_scenarios, stack_scenarios, tune_evaluation
    from eabs_jax.tuning.optimize import exact_objective, make_objective
    from synthesis import design_gains

    if config.landings is not None:     # [montecarlo] study: its own landings
        from studies.tuning.study_landings import run_landing_tuning
        return run_landing_tuning(config, out, log)
    s, ini, opt = config.study, config.initial, config.optimizer
    out = Path(out)
    t_start = time.perf_counter()
    params = make_params()
    # Theorem 2 assumes observer and controller designed apart: its layer replaces Observer 2
    # of the Theorem 2 design; Observer 1 (Theorem 1) is the same in both designs
    # Theorem 4 designs controller and Observer 2 in one step: its layer replaces both
    tuned_design = config.lmi.observer if config.lmi.tune else None
    design_name = tuned_design if tuned_design in ("theorem2", "theorem4") else "theorem3"
    log(f"synthesising gains (paper factorisation, Theorem 1 + " + {
        "theorem2": "controller + Theorem 2", "theorem4": "Theorem 4 one step"}.get(
        design_name, "controller + Theorem 3") + ") ...")
    design = design_gains(params, "paper", design_name, polytope=None)
    layer = _observer_layer(config, params, design.gains)
    theta0 = None
    gains0 = design.gains
    if layer is not None:
        theta0 = layer.initial()
        at = ", ".join(f"{k} = {v:g}" for k, v in
                       zip(layer.scalars, np.exp(layer.theta_full0).tolist()))
        why = layer.check(theta0)
        if why is not None:
            raise ValueError(f"[lmi] initial scalars {at}: {why}")
        gains0 = layer.gains(jnp.asarray(theta0))
        log(f"{OBSERVERS[config.lmi.observer]} from its layer at {at}; tuning "
            f"{list(layer.names)}")

    _check_step(s.dt, gains0, params)
    out.mkdir(parents=True, exist_ok=True)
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
    runs = [("initial", tp0, gains0), ("tuned", best, gains_t)]
    if layer is not None:   # ablation: the tuned thresholds and t* with the initial gains
        runs.append(("tuned_evaluation_initial_gains", best, gains0))
    for name, tp, g in runs:
        loss, (soft, hard) = test(tp, g)
        heldout[name] = {"surrogate_loss": float(loss),
                         "exact_loss": exact_objective(hard, config.loss),
                         "exact": {k: float(v) for k, v in hard._asdict().items()},
                         "surrogate": {k: float(v) for k, v in soft._asdict().items()}}
    heldout["initial"].update(initial)
    heldout["tuned"].update(tuned)
    if layer is not None:
        heldout["tuned_evaluation_initial_gains"].update(
            {k: v for k, v in tuned.items() if k not in ("scalars", "floor")},
            scalars=initial["scalars"])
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


#: Held-out columns of the table: (key in heldout.json, header).
COLUMNS = (("initial", "initial"), ("tuned", "tuned"),
           ("tuned_evaluation_initial_gains", "initial gains"))


def table(heldout: dict) -> str:
    cols = [(k, h) for k, h in COLUMNS if k in heldout]
    runs = [heldout[k] for k, _ in cols]
    def cells(fmt, get):
        """One row's cells; '-' where a column lacks the entry (the ablation has no floor)."""
        out = []
        for r in runs:
            try:
                out.append(f"{fmt.format(get(r)):>14s}")
            except KeyError:
                out.append(f"{'-':>14s}")
        return " ".join(out)

    rows = [f"held-out ({heldout['n_test']} scenarios, seed {heldout['test_seed']}), exact metrics",
            f"{'':24s} " + " ".join(f"{h:>14s}" for _, h in cols)]
    if len(cols) == 3:      # the ablation: tuned J_th and t* with the initial gains
        rows.insert(1, f"{'':24s} {'':>14s} {'':>14s} {'tuned J_th, t*':>14s}")
    rows += [f"{'J1_th':24s} " + cells("{:.4g}", lambda r: r["thresholds"][0]),
             f"{'J2_th':24s} " + cells("{:.4g}", lambda r: r["thresholds"][1]),
             f"{'t* (s)':24s} " + cells("{:.4f}", lambda r: r["window"])]
    if "floor" in heldout["tuned"]:
        for k in (0, 1):
            rows.append(f"{f'guard floor J{k + 1}':24s} "
                        + cells("{:.4g}", lambda r: r["floor"][k]))
    for name in heldout["tuned"].get("scalars", {}):
        rows.append(f"{'LMI ' + name:24s} " + cells("{:.4g}", lambda r: r["scalars"][name]))
    for key, label, unit in TABLE:
        lab = f"{label} ({unit})" if unit else label
        rows.append(f"{lab:24s} " + cells("{:.4f}", lambda r: r["exact"][key]))
    rows.append(f"{'exact objective':24s} " + cells("{:.4f}", lambda r: r["exact_loss"]))
    rows.append(f"{'surrogate loss':24s} " + cells("{:.4f}", lambda r: r["surrogate_loss"]))
    return "\n".join(rows)
