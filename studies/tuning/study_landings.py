"""Threshold tuning on a Monte-Carlo study's own landings (``[montecarlo] study`` of a tuning
file): the training batch, the false-alarm guard and the held-out comparison all draw from the
study's distribution (runways, masses, speeds, faults) and fly the study's loop and gains.

* Training: runs ``0 .. n_train - 1`` of the study's sampler at ``train_seed``, recorded every
  step; the loss is the surrogate of :mod:`eabs_jax.tuning.losses` on their J traces.  The
  study's loop reads the thresholds too (degraded mode after a J1 alarm, the suspect-sensor
  release, the curve scale's learning gate); those are hard comparisons, so the thresholds
  enter the loop through ``stop_gradient`` (their derivative there is zero almost everywhere)
  and every iteration flies the batch again at the current thresholds.  t* stays the study's
  ``window`` (a reverse pass through 8 s of the loop would hold the ring buffer of every
  step).
* Guard: per channel the largest J peak of ``[guard] runs`` calibration landings where that
  channel is healthy, drawn and flown as the study calibrates (its ``calibrate_on``, the
  calibration stream of ``[guard] seed``, infinite thresholds), times ``fa_guard``; with
  ``[guard] rule = "study"`` the study's own ``[thresholds]`` rule on those landings instead
  of their largest peak; every iterate is projected onto it.
* Held-out: the study itself, ``n_test`` landings at ``test_seed``, once at the initial and
  once at the tuned thresholds, summarised by the Monte-Carlo driver (binomial intervals).
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from eabs_jax.batch import base_key, run_gains, run_params, run_scenario, sample_run
from eabs_jax.closed_loop import simulate_jit
from eabs_jax.evaluation import Evaluation
from eabs_jax.faults import fault_span
from eabs_jax.tuning.losses import exact_terms, study_loss, surrogate_terms
from eabs_jax.tuning.optimize import TuneParams


def landing_traces(study, gains_stack, n: int):
    """``traces(key0, thresholds) -> (trace, onsets, ends)``: runs ``0 .. n - 1`` of the
    study's sampler from ``key0`` (:func:`eabs_jax.batch.base_key`), flown as the study flies
    them at fixed ``thresholds`` and recorded every step; ``onsets``/``ends`` (n, 2): the fault
    spans [sensor, actuator] (inf: none)."""
    base, space = study.base_params("dry"), study.space
    config = study.loop._replace(record_every=1)
    dt, n_steps, horizon = study.dt, study.n_steps, study.n_steps * study.dt
    window, start = jnp.asarray(study.window, float), jnp.asarray(study.eval_start, float)

    def landing(index, key0, thresholds):
        sample = sample_run(space, key0, index, False)
        result = simulate_jit(run_params(base, sample), run_gains(gains_stack, sample),
                              run_scenario(sample, study.reference_bandwidth), sample.key,
                              Evaluation(window, thresholds, start), dt, n_steps, config)
        (s_on, s_end), (a_on, a_end) = (fault_span(sample.sensor, horizon),
                                        fault_span(sample.actuator, horizon))
        return result.trace, jnp.stack([s_on, a_on]), jnp.stack([s_end, a_end])

    indices = jnp.arange(n)
    return lambda key0, thresholds: jax.vmap(landing, in_axes=(0, None, None))(
        indices, key0, thresholds)


def training_objective(study, gains_stack, n: int, seed: int, weights, surrogate):
    """``objective(tp, gains=None, cfg=surrogate) -> (loss, (soft, hard))`` over the study's
    runs ``0 .. n - 1`` at ``seed`` (the interface of
    :func:`eabs_jax.tuning.optimize.make_objective`; ``gains`` is unused: the study's gain
    stack is fixed)."""
    base = study.base_params("dry")
    traces, key0 = landing_traces(study, gains_stack, n), base_key(seed)
    window, start = jnp.asarray(study.window, float), jnp.asarray(study.eval_start, float)

    def objective(tp: TuneParams, gains=None, cfg=surrogate):
        thresholds = jnp.exp(tp.log_thresholds)
        trace, onsets, ends = traces(key0, jax.lax.stop_gradient(thresholds))
        ev = Evaluation(window, thresholds, start)
        soft = surrogate_terms(trace, ev, onsets, ends, study.dt, base.R, base.v0, cfg)
        hard = exact_terms(trace, ev, onsets, ends, study.dt, base.R, base.v0)
        return study_loss(soft, weights), (soft, hard)

    objective.weights, objective.surrogate, objective.gains = weights, surrogate, None
    return objective


def guard_floor(study, runner, runs: int, seed: int, fa_guard: float,
                rule: str = "sup") -> np.ndarray:
    """Per channel, x ``fa_guard``: ``rule = "sup"``, the largest peak over ``runs``
    calibration landings of the study's distribution where that channel is healthy, drawn as
    the study calibrates (its ``[thresholds] calibrate_on``, the calibration stream of
    ``seed``, infinite thresholds); ``rule = "study"``, the study's own ``[thresholds]`` rule
    and passes calibrated on those landings."""
    from studies.montecarlo.driver import calibrate, calibration_peaks

    if rule == "study":
        return np.asarray(calibrate(study, runner, seed, runs)[0]) * fa_guard
    peaks, healthy = calibration_peaks(study, runner, seed, runs)
    floor = []
    for channel, name in enumerate(("sensor", "actuator")):
        column = peaks[healthy[:, channel], channel]
        if column.size == 0 or not np.all(np.isfinite(column)):
            raise ValueError(f"[guard] runs = {runs}: {column.size} landings with a healthy "
                             f"{name} channel, {int((~np.isfinite(column)).sum())} of them with "
                             "a non-finite J peak: no floor (raise [guard] runs)")
        floor.append(column.max() * fa_guard)
    return np.asarray(floor)


def heldout_study(study, thresholds, n: int, seed: int, out: Path) -> dict:
    """The study's ``n`` landings at ``seed`` flown at fixed ``thresholds`` (the Monte-Carlo
    driver, written to ``out``); returns the summary's rates with their 95 % intervals."""
    from studies.montecarlo.driver import RunOptions, run_study
    from studies.montecarlo.study import ThresholdSpec

    run = dataclasses.replace(study, n=n, seed=seed, thresholds=ThresholdSpec(
        values=tuple(float(t) for t in thresholds)))
    run_study(run, RunOptions(out=Path(out), progress=False))
    summary = json.loads((Path(out) / "summary.json").read_text())
    channels = summary["channels"]
    return {"thresholds": [float(t) for t in thresholds], "runs": n, "seed": seed,
            "out": str(out),
            "false_alarm_sensor": channels["sensor"]["false_alarm_rate"],
            "false_alarm_actuator": channels["actuator"]["false_alarm_rate"],
            "missed_sensor": channels["sensor"]["missed_detection_rate"],
            "missed_actuator": channels["actuator"]["missed_detection_rate"],
            "missed": summary["missed_detection_rate"],
            "false_alarm": summary["false_alarm_rate"],
            "isolation": summary["isolation"]["accuracy"],
            "lockup": summary["lockup_rate"]}


#: Rows of the held-out table: (key of :func:`heldout_study`, label).
HELDOUT_ROWS = (("false_alarm_sensor", "false alarms, sensor channel"),
                ("false_alarm_actuator", "false alarms, actuator channel"),
                ("missed_sensor", "missed, sensor faults"),
                ("missed_actuator", "missed, actuator faults"),
                ("missed", "missed detections (any)"), ("isolation", "isolation accuracy"),
                ("lockup", "lock-up"))


def heldout_table(heldout: dict) -> str:
    """The before/after table of the held-out landings (rate, k/n and 95 % interval)."""
    cell = lambda r: ("- (0/0)" if r["rate"] is None else
                      f"{r['rate']:.4f} ({r['k']}/{r['n']}; {r['ci'][0]:.4f}-{r['ci'][1]:.4f})")
    cols = ("initial", "tuned")
    rows = [f"held-out: {heldout['initial']['runs']} landings of the study (seed "
            f"{heldout['initial']['seed']})",
            f"{'':32s} " + " ".join(f"{c:>36s}" for c in cols),
            f"{'J1_th / J2_th':32s} " + " ".join(
                f"{heldout[c]['thresholds'][0]:>17.4g} / {heldout[c]['thresholds'][1]:<16.4g}"
                for c in cols)]
    rows += [f"{label:32s} " + " ".join(f"{cell(heldout[c][key]):>36s}" for c in cols)
             for key, label in HELDOUT_ROWS]
    return "\n".join(rows)


def run_landing_tuning(config, out: Path, log=print) -> dict:
    """``eabs tune`` with ``[montecarlo] study``: initial thresholds from the study's
    calibration, Adam on log J_th over the training landings (projected onto the guard floor),
    and the held-out study at the initial and the tuned thresholds."""
    import time

    from eabs_jax.tuning import tune_evaluation
    from studies.montecarlo.driver import RunOptions, make_runner, thresholds_for
    from studies.montecarlo.study_gains import study_gains
    from studies.tuning.history_plot import plot_history

    study, s, g, opt = config.landings, config.study, config.guard, config.optimizer
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    log(f"study {config.montecarlo.study} ({study.name}): gains (synthesis or cache) ...")
    gains = study_gains(study)
    runner = make_runner(study, gains, RunOptions(out=out))
    initial = thresholds_for(study, runner, out, progress=False)
    th0 = np.array([initial["J1_th"], initial["J2_th"]])
    log(f"initial thresholds (the study's [thresholds], {initial['source']}): {th0.tolist()}; "
        f"t* = {study.window} s (not tuned)")
    floors = None
    if g.fa_guard is not None:
        floor = guard_floor(study, runner, g.runs, g.seed, g.fa_guard, g.rule)
        floors = lambda window, gains: floor
        rule = ("the largest peak of the healthy channel" if g.rule == "sup" else
                "the study's [thresholds] rule")
        log(f"false-alarm guard: J_th >= {rule} over {g.runs} calibration landings (seed "
            f"{g.seed}, {study.thresholds.calibrate_on}) x {g.fa_guard} = {floor.tolist()}")
    objective = training_objective(study, gains.stack, s.n_train, s.train_seed, config.loss,
                                   config.surrogate)
    objective.window_bounds = (study.window, study.window)
    tp0 = TuneParams(jnp.log(jnp.asarray(th0)), jnp.log(jnp.asarray(study.window)))
    log(f"tuning: {s.n_train} training landings (seed {s.train_seed}) x {study.t_final} s, "
        f"{opt.iterations} Adam iterations (lr {opt.learning_rate}) ...")
    t0 = time.perf_counter()
    result = tune_evaluation(objective, tp0, steps=opt.iterations,
                             learning_rate=opt.learning_rate, log=log, floors=floors)
    tune_s = time.perf_counter() - t0
    tuned_th = np.exp(np.asarray(result.params.log_thresholds))
    history = result.history
    log(f"selected iteration {result.selected} (lowest exact objective on the TRAINING batch: "
        f"{history[result.selected]['exact_loss']:.4f}, initial {history[0]['exact_loss']:.4f})"
        f"; thresholds {tuned_th.tolist()}")
    log(f"held-out: {s.n_test} landings of the study (seed {s.test_seed}) at the initial and at "
        "the tuned thresholds ...")
    heldout = {name: heldout_study(study, th, s.n_test, s.test_seed, out / f"heldout_{name}")
               for name, th in (("initial", th0), ("tuned", tuned_th))}
    tuned = {"thresholds": tuned_th.tolist(), "window": float(study.window),
             "selected_iteration": result.selected,
             **({} if floors is None else {"floor": floor.tolist()})}
    (out / "tuned.json").write_text(json.dumps(
        {**tuned, "initial": {"thresholds": th0.tolist(), "source": initial["source"]},
         "history": history, "config": config.as_dict(), "tune_time_s": tune_s,
         "total_time_s": time.perf_counter() - t_start}, indent=2))
    (out / "heldout.json").write_text(json.dumps(heldout, indent=2))
    plot_history(history, out / "loss_history.png")
    log(heldout_table(heldout))
    return {"tuned": tuned, "heldout": heldout, "history": history}
