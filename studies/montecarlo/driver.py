"""Run a study: gains -> thresholds (calibration) -> chunks -> Parquet parts -> merge ->
``runs.parquet``, ``summary.json``, ``meta.json``, ``thresholds.json`` and PNG plots.

One process or many: process ``p`` of ``P`` takes the contiguous slice
``[n p / P, n (p+1) / P)`` of the run index space and writes its own part directory; the
merge (run by a single process, or ``--merge`` afterwards) checks that no run is missing
or duplicated.  Rows are a pure function of (study, seed, run index).

Every part carries the study fingerprint (:mod:`studies.montecarlo.fingerprint`);
``--resume`` and ``--merge`` refuse a directory or a part of a study with any other
fingerprint, naming the differing field.  A writer holds an exclusive lock on its part.
"""
from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from eabs_jax.batch import (ChunkRunner, base_key, chunk_size_for, local_mesh, to_columns)
from eabs_jax.closed_loop import default_evaluation, thresholds_from_peaks
from studies.montecarlo import storage
from studies.montecarlo.fingerprint import (config_differences, describe, differences,
                                            git_revision, package_version, read_thresholds_file,
                                            study_fingerprint)
from studies.montecarlo.study_gains import study_gains
from studies.montecarlo.study import Study


class RunOptions(NamedTuple):
    out: Path
    resume: bool = False
    memory_mb: float | None = None
    chunk_size: int | None = None
    process_index: int = 0
    process_count: int = 1
    progress: bool = True
    merge: bool = True  # merge + summary + plots when this process finishes (single process)


class RunReport(NamedTuple):
    out: Path
    runs_done: int        # runs computed by this call
    wall_s: float
    chunk_size: int
    thresholds: tuple
    merged: bool


def read_marker(out: Path) -> dict | None:
    """``DIR/study.json`` (None when absent); a corrupt one is refused, naming the file."""
    marker = Path(out) / "study.json"
    if not marker.exists():
        return None
    try:
        old = json.loads(marker.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{marker} is unreadable ({err}); use a new --out") from None
    if not isinstance(old, dict):
        raise ValueError(f"{marker} is not a JSON object; use a new --out")
    return old


def check_same_study(out: Path, study: Study, fingerprint: dict) -> dict | None:
    """Refuse a directory whose ``study.json`` holds another fingerprint (naming the fields)."""
    old = read_marker(out)
    if old is None:
        return None
    fields = differences(old.get("fingerprint"), fingerprint)
    if fields:
        keys = config_differences(old.get("identity"), _identity(study))
        detail = f" (config keys: {', '.join(keys)})" if "config" in fields and keys else ""
        raise ValueError(f"{out} holds results of another study: "
                         f"{describe(fields, old.get('fingerprint'), fingerprint)}{detail}; "
                         "results of different studies are never mixed: use a new --out")
    return old


def _identity(study: Study) -> dict:
    return json.loads(json.dumps(study.identity(), sort_keys=True, default=str))


def refuse_mixing(study: Study, options: RunOptions, fingerprint: dict) -> dict | None:
    """Read-only checks of an existing ``--out``: another study, a corrupt manifest, a
    foreign part, or runs of this study without ``--resume`` are refused."""
    out = options.out
    old = check_same_study(out, study, fingerprint)
    if old is not None and storage.completed_chunks(out, fingerprint) and not options.resume:
        raise ValueError(f"{out} already holds runs of this study; pass --resume to "
                         "continue it, or use a new --out")
    return old


def check_out_dir(study: Study, options: RunOptions, fingerprint: dict) -> None:
    """Refuse to mix studies in one directory; refuse silent overwrite without --resume."""
    out = options.out
    old = refuse_mixing(study, options, fingerprint)
    out.mkdir(parents=True, exist_ok=True)
    marker = {"fingerprint": fingerprint, "identity": _identity(study), "n": study.n,
              "seed": study.seed, "lane_width": study.lane_width}
    if old != marker:
        storage.write_json_atomic(marker, out / "study.json")


def make_runner(study: Study, gains, options: RunOptions) -> ChunkRunner:
    mesh = local_mesh()
    unit = mesh.devices.size * study.lane_width
    per_process = -(-study.n // options.process_count)
    size = options.chunk_size or study.chunk_size or chunk_size_for(
        options.memory_mb or study.memory_mb, study.loop, unit, per_process)
    from studies.compilation_cache import program_cache

    return ChunkRunner(study.space, study.base_params("dry"), gains.stack, study.loop,
                       study.dt, study.n_steps, size, mesh, study.lane_width,
                       study.reference_bandwidth, programs=program_cache())


def compile_loop(study: Study, runner: ChunkRunner, progress: bool) -> dict:
    """Compile the study's chunk program once (calibration and runs share it) and print the
    time it took: tracing and lowering (or a load of the traced program from the program
    cache), then XLA (or a load from the persistent compilation cache, when one is set)."""
    from studies.progress import note, stage

    cache = jax.config.jax_compilation_cache_dir
    evaluation = default_evaluation(study.window, (np.inf, np.inf), study.eval_start)
    with stage("compiling the loop", enabled=progress):
        timing = runner.compile(base_key(study.seed), evaluation)
    if timing:
        programs = runner.programs
        timing = {**timing, "cache": cache,
                  "programs": None if programs is None else str(programs.directory)}
        where = {"exported": "exported to", "loaded": "loaded from"}.get(timing["program"])
        program = f"; traced program {where} {programs.directory}" if where else ""
        note(f"loop compiled: tracing {timing['trace_s']:.1f} s, XLA compile "
             f"{timing['compile_s']:.1f} s ("
             + (f"persistent cache {cache}" if cache else "no persistent cache") + program
             + ")", progress)
    return timing


def thresholds_for(study: Study, runner: ChunkRunner, out: Path, progress: bool,
                   fingerprint: dict | None = None) -> dict:
    """Given, read from ``[thresholds] file`` / an earlier ``DIR/thresholds.json`` of the same
    study (same fingerprint), or calibrated on runs of the same distribution (written back):
    fault-free runs, or (``calibrate_on = "healthy_channel"``) runs with the study's faults,
    J1's peaks from the runs without a sensor fault and J2's from those without an actuator
    fault."""
    spec = study.thresholds
    if spec.values is not None:
        return {"J1_th": spec.values[0], "J2_th": spec.values[1], "source": "config"}
    if spec.file is not None:
        values = read_thresholds_file(spec.file)
        saved = json.loads(Path(spec.file).read_text())
        return {**saved, "J1_th": values[0], "J2_th": values[1], "source": str(spec.file)}
    identity = {k: v for k, v in (fingerprint or {}).items() if k != "thresholds"}
    key = {"study": study.fingerprint(exclude=("n",)), "fingerprint": identity,
           "mode": spec.mode, "margin": spec.margin, "false_alarm_rate": spec.false_alarm_rate,
           "calibration_runs": spec.calibration_runs,
           **({} if spec.calibrate_on == "fault_free" else {"calibrate_on": spec.calibrate_on}),
           **({} if spec.passes == 1 else {"passes": spec.passes})}
    path = out / "thresholds.json"
    if path.exists():
        try:
            saved = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            saved = {}  # a torn or foreign file: calibrate again and rewrite it
        if isinstance(saved, dict) and saved.get("key") == json.loads(json.dumps(key)):
            return {**saved, "source": "reused"}
    values, counts, quantiles, history, peaks = calibrate(study, runner, study.seed,
                                                          spec.calibration_runs, progress)
    finite = np.isfinite(peaks)
    saved = {"J1_th": float(values[0]), "J2_th": float(values[1]), "key": key,
             "calibration_runs": int(peaks.shape[0]),
             "excluded_nonfinite": int((~np.all(finite, axis=1)).sum()),
             "healthy_runs": counts, "peak_quantiles": quantiles,
             **({} if spec.passes == 1 else {"passes": history})}
    storage.write_json_atomic(saved, path)
    return {**saved, "source": "calibrated"}


def calibrate(study: Study, runner: ChunkRunner, seed: int, runs: int, progress: bool = False
              ) -> tuple:
    """``(thresholds, healthy-run counts, peak quantiles, thresholds per pass, last peaks)``:
    the study's ``[thresholds]`` rule on ``runs`` calibration landings of the calibration stream
    of ``seed``, ``passes`` times (the first at infinite thresholds, each further one at the
    thresholds of the pass before)."""
    spec = study.thresholds
    values, history = (np.inf, np.inf), []
    for _ in range(spec.passes):
        peaks, healthy = calibration_peaks(study, runner, seed, runs, progress,
                                           thresholds=values)
        values, counts, quantiles = thresholds_of_peaks(peaks, healthy, spec)
        history.append([float(v) for v in values])
    return values, counts, quantiles, history, peaks


def thresholds_of_peaks(peaks: np.ndarray, healthy: np.ndarray, spec) -> tuple:
    """``(thresholds, healthy-run counts, peak quantiles)`` of one calibration pass: each
    channel's threshold from the peaks of the runs where that channel is healthy, by that
    channel's rule (``spec.channel``)."""
    finite = np.isfinite(peaks)
    values, counts, quantiles = [], [], {}
    for channel in range(2):
        use = healthy[:, channel] & finite[:, channel]
        if not use.any():
            raise ValueError(f"no calibration run with a healthy {('sensor', 'actuator')[channel]}"
                             " channel and a finite J: no thresholds (raise "
                             "[thresholds].calibration_runs)")
        column = peaks[use, channel]
        both = np.stack([column, column], axis=1)
        values.append(float(thresholds_from_peaks(both, *spec.channel(channel))[0]))
        counts.append(int(use.sum()))
        for q in (50, 90, 99, 100):
            quantiles.setdefault(f"q{q}", []).append(float(np.quantile(column, q / 100)))
    return tuple(values), counts, quantiles


def calibration_peaks(study: Study, runner: ChunkRunner, seed: int, runs: int,
                      progress: bool = False, thresholds=(np.inf, np.inf)
                      ) -> tuple[np.ndarray, np.ndarray]:
    """J1 / J2 peaks (runs, 2) of ``runs`` calibration landings (the calibration stream of
    ``seed``, flown with ``thresholds``, infinite by default) and which channel of each is
    healthy (runs, 2): fault-free landings, or with ``[thresholds] calibrate_on =
    "healthy_channel"`` the study's faults."""
    evaluation = default_evaluation(study.window, tuple(float(t) for t in thresholds),
                                    study.eval_start)
    fault_free = study.thresholds.calibrate_on == "fault_free"
    peaks, healthy = [], []
    indices = np.arange(runs)
    bar = _bar(progress, indices.size, "calibration")
    for part in storage.contiguous_runs(indices, runner.chunk_size):
        result = runner.run(base_key(seed, calibration=True), part, evaluation,
                            fault_free=fault_free)
        peaks.append(np.stack([result.metrics.peak_J1, result.metrics.peak_J2], axis=1))
        healthy.append(np.stack([np.asarray(result.samples.sensor.kind) == 0,
                                 np.asarray(result.samples.actuator.kind) == 0], axis=1))
        bar.update(part.size)
    bar.close()
    return np.concatenate(peaks), np.concatenate(healthy)


def run_study(study: Study, options: RunOptions) -> RunReport:
    """Run this process's slice of the study (resuming completed chunks) and, for a single
    process, merge and summarise."""
    from studies.validation import output_dir

    out = Path(options.out)
    options = options._replace(out=out)
    output_dir(out)
    from studies.progress import stage

    with stage("gains (synthesis or cache)", enabled=options.progress):
        gains = study_gains(study)                   # file checks, dt against the gains
    fingerprint = study_fingerprint(study, gains.hash)
    refuse_mixing(study, options, fingerprint)       # before anything is written
    out.mkdir(parents=True, exist_ok=True)
    directory = storage.part_dir(out, options.process_index, options.process_count)
    lock = storage.acquire_lock(out, directory.name)
    try:
        check_out_dir(study, options, fingerprint)
        storage.repair_part_dir(directory)
        runner = make_runner(study, gains, options)
        compile_timing = compile_loop(study, runner, options.progress)
        start_time = time.time()
        th = thresholds_for(study, runner, out, options.progress, fingerprint)
        evaluation = default_evaluation(study.window, (th["J1_th"], th["J2_th"]),
                                        study.eval_start)
        todo = storage.pending_runs(study.n, options.process_index, options.process_count,
                                    storage.completed_chunks(out, fingerprint))
        bar = _bar(options.progress, todo.size, f"runs (chunks of {runner.chunk_size})")
        key0 = base_key(study.seed)
        for part in storage.contiguous_runs(todo, runner.chunk_size):
            result = runner.run(key0, part, evaluation)
            storage.write_chunk(directory, to_columns(result.samples, result.metrics),
                                fingerprint)
            bar.update(part.size)
        bar.close()
        wall = time.time() - start_time
        merged = False
        if options.merge and options.process_count == 1:
            finalize(study, out, gains, th, runner, wall, options, fingerprint, compile_timing)
            merged = True
    finally:
        lock.release()
    return RunReport(out, int(todo.size), wall, runner.chunk_size,
                     (th["J1_th"], th["J2_th"]), merged)


def finalize(study: Study, out: Path, gains, thresholds: dict, runner=None, wall=None,
             options: RunOptions | None = None, fingerprint: dict | None = None,
             compile_timing: dict | None = None) -> dict:
    """Merge the parts into ``runs.parquet``; write ``summary.json``, ``meta.json``, plots."""
    from studies.montecarlo.plots import study_plots
    from studies.montecarlo.summary import summarize

    fingerprint = fingerprint or study_fingerprint(study, gains.hash)
    table = storage.merge_parts(out, study.n, fingerprint)
    table = table.replace_schema_metadata({storage.FINGERPRINT_KEY: json.dumps(fingerprint)})
    storage.write_table_atomic(table, out / "runs.parquet")
    cols = table.to_pydict()
    summary = summarize(cols)
    summary["thresholds"] = [thresholds["J1_th"], thresholds["J2_th"]]
    summary["plots"] = study_plots(cols, summary, summary["thresholds"], out)
    storage.write_json_atomic(summary, out / "summary.json")
    info = meta(study, gains, thresholds, runner, wall, options)
    info["engine"]["compile_last_call"] = compile_timing
    storage.write_json_atomic({**info, "fingerprint": fingerprint}, out / "meta.json")
    return summary


def meta(study: Study, gains, thresholds, runner, wall, options) -> dict:
    import pyarrow

    versions = {"python": platform.python_version(), "jax": jax.__version__,
                "jaxlib": getattr(__import__("jaxlib"), "__version__", None),
                "numpy": np.__version__, "pyarrow": pyarrow.__version__}
    versions["eabs-jax"] = package_version()
    return {
        "study": study.source, "name": study.name, "identity": study.identity(),
        "fingerprint": study.fingerprint(), "seed": study.seed, "n": study.n,
        "seeds": {"runs": f"fold_in(PRNGKey({study.seed}), run_index)",
                  "calibration": f"fold_in(fold_in(PRNGKey({study.seed}), 2**32-1), i)"},
        "versions": versions, "git": git_revision(),
        "gains": {"hash": gains.hash, "sources": gains.sources},
        "thresholds": thresholds,
        "engine": {"devices": [str(d) for d in jax.local_devices()],
                   "process_count": options.process_count if options else 1,
                   "chunk_size": runner.chunk_size if runner else None,
                   "lane_width": study.lane_width, "wall_s_last_call": wall},
        "command": sys.argv,
    }


def _bar(enabled: bool, total: int, desc: str):
    """A counted progress stage (``studies.progress``: tqdm in a terminal, lines elsewhere)."""
    from studies.progress import Stage

    return Stage(desc, total, "run", enabled)


def merge_study(study: Study, out: Path) -> dict:
    """Merge the parts of a multi-process run (all processes finished) and summarise."""
    from studies.validation import output_dir

    out = Path(out)
    output_dir(out)
    gains = study_gains(study)
    fingerprint = study_fingerprint(study, gains.hash)
    if read_marker(out) is None:
        raise ValueError(f"{out} holds no parts of this study (study.json missing)")
    check_same_study(out, study, fingerprint)
    spec = study.thresholds
    if spec.values is not None:
        th = {"J1_th": spec.values[0], "J2_th": spec.values[1], "source": "config"}
    else:
        path = Path(spec.file) if spec.file else out / "thresholds.json"
        if not path.exists():
            raise ValueError(f"thresholds file {path} missing: the runs did not calibrate")
        values = read_thresholds_file(path, "thresholds file")
        th = {**json.loads(path.read_text()), "J1_th": values[0], "J2_th": values[1]}
    locks = []
    try:  # no writer may be busy on any part while they are merged
        for name in ["merge"] + sorted(p.name for p in (out / storage.PARTS).glob("proc-*")
                                       if p.is_dir()):
            locks.append(storage.acquire_lock(out, name))
        return finalize(study, out, gains, th, fingerprint=fingerprint)
    finally:
        for lock in locks:
            lock.release()
