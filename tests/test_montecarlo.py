"""Monte-Carlo studies end to end: config validation, CLI outputs, summary recomputed from the
rows, resume after a kill, two processes + merge, all bitwise equal to one uninterrupted run.

Small N and a 2 s horizon; subprocesses share a persistent compilation cache.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from eabs_jax.batch import PRESET_NAMES
from studies.cli import main
from studies.montecarlo.study import load_study, parse_study

STUDY = """
[study]
loop = "paper"
name = "test"
seed = 3
n = 40
t_final = 2.0
dt = 1e-3
window = 0.2
eval_start = 0.5
chunk_size = 8
lane_width = 8

[gains]
files = {{ dry = "{d}/dry.npz", wet = "{d}/wet.npz", snow = "{d}/snow.npz", ice = "{d}/ice.npz" }}

[sample]
mass = {{ dist = "uniform", low = 4500.0, high = 5500.0 }}
v0 = {{ dist = "uniform", low = 50.0, high = 72.0 }}

[runway]
true = ["dry", "wet", "snow", "ice"]
reported = "true_preset"
B_scale = {{ dist = "uniform", low = 0.9, high = 1.1 }}

[faults.sensor]
kind = {{ dist = "choice", values = ["none", "bias", "oscillation", "stuck"], weights = [2, 1, 1, 1] }}
onset = {{ dist = "uniform", low = 0.8, high = 1.0 }}
frequency = 1.0
magnitude = {{ dist = "uniform", low = 5.0, high = 10.0 }}

[faults.actuator]
kind = {{ dist = "choice", values = ["none", "pulse", "loss_of_effectiveness"], weights = [2, 1, 1] }}
onset = {{ dist = "uniform", low = 0.8, high = 1.0 }}
duration = 0.8
[faults.actuator.magnitude]
pulse = {{ dist = "uniform", low = -10.0, high = -6.0 }}
loss_of_effectiveness = {{ dist = "uniform", low = 0.4, high = 0.7 }}

[thresholds]
mode = "sup"
margin = 1.5
calibration_runs = 8
"""


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """Gains files for the four presets and the study file."""
    from synthesis import design_gains, save_gains

    root = tmp_path_factory.mktemp("mc")
    gains_dir = root / "gains"
    gains_dir.mkdir()
    import tomllib

    study = parse_study(tomllib.loads(_toml(gains_dir)))
    for preset in PRESET_NAMES:
        params = study.base_params(preset)
        result = design_gains(params, "paper", design="theorem2", fa_update="paper",
                              polytope=None)
        save_gains(gains_dir / f"{preset}.npz", result, params)
    (root / "study.toml").write_text(_toml(gains_dir))
    return root


def _toml(gains_dir) -> str:
    return STUDY.format(d=gains_dir)


def _env(root):
    """The CLI subprocesses inherit the session's persistent compilation cache (conftest.py),
    so they load the programs the in-process reference run compiled instead of compiling
    them again (the cache returns the executable of an identical program)."""
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    return env


def _cli(root, *args, **popen):
    cmd = [sys.executable, "-m", "studies.cli", "montecarlo", "--config",
           str(root / "study.toml"), "--no-progress", *args]
    return subprocess.Popen(cmd, env=_env(root), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **popen)


@pytest.fixture(scope="module")
def reference(setup):
    """One uninterrupted in-process run: DIR/ref."""
    out = setup / "ref"
    assert main(["montecarlo", "--config", str(setup / "study.toml"), "--out", str(out),
                 "--no-progress"]) == 0
    return out


def _rows(path):
    return pq.read_table(path).to_pandas()


def _assert_same_rows(a, b):
    assert list(a.columns) == list(b.columns)
    assert len(a) == len(b)
    for column in a.columns:
        x, y = a[column].to_numpy(), b[column].to_numpy()
        if x.dtype == object:
            assert (x == y).all(), column
        else:
            assert np.array_equal(x, y, equal_nan=True), column  # bitwise (NaN == NaN)


def test_outputs(reference):
    for name in ("runs.parquet", "summary.json", "meta.json", "thresholds.json",
                 "delay_histogram.png", "confusion_matrix.png", "stopping_distance.png",
                 "j_distributions.png"):
        assert (reference / name).exists(), name
    rows = _rows(reference / "runs.parquet")
    assert rows.run_index.tolist() == list(range(40))
    assert {"mass", "v0", "runway", "sensor_kind", "actuator_magnitude", "status",
            "isolation", "truth", "stopping_distance", "lockup"} <= set(rows.columns)
    meta = json.loads((reference / "meta.json").read_text())
    assert meta["seed"] == 3 and len(meta["gains"]["hash"]) == 64
    timing = meta["engine"]["compile_last_call"]   # one compilation, calibration and runs
    assert timing["trace_s"] > 0 and timing["compile_s"] > 0
    assert set(meta["versions"]) >= {"jax", "numpy", "pyarrow"}
    thresholds = json.loads((reference / "thresholds.json").read_text())
    assert thresholds["J1_th"] > 0 and thresholds["J2_th"] > 0


def test_summary_recomputed_from_rows(reference):
    """Independent recomputation (pandas, by hand) of the headline statistics."""
    from scipy import stats

    rows = _rows(reference / "runs.parquet")
    summary = json.loads((reference / "summary.json").read_text())
    ff = rows[(rows.sensor_kind == "none") & (rows.actuator_kind == "none")]
    fired = ff.sensor_alarm | ff.actuator_alarm
    assert summary["false_alarm_rate"]["k"] == int(fired.sum())
    assert summary["false_alarm_rate"]["n"] == len(ff)
    faulty = rows.drop(ff.index)
    missed = ~(faulty.sensor_alarm | faulty.actuator_alarm)
    md = summary["missed_detection_rate"]
    assert (md["k"], md["n"]) == (int(missed.sum()), len(faulty))
    k, n = md["k"], md["n"]
    if 0 < k < n:
        assert md["ci"][0] == pytest.approx(stats.beta.ppf(0.025, k, n - k + 1))
        assert md["ci"][1] == pytest.approx(stats.beta.ppf(0.975, k + 1, n - k))
    truth = np.where(rows.sensor_kind != "none", 1, 0) + np.where(rows.actuator_kind != "none",
                                                                  2, 0)
    iso = rows.sensor_alarm.astype(int) + 2 * rows.actuator_alarm.astype(int)
    names = ["none", "sensor", "actuator", "both"]
    for t in range(4):
        for i in range(4):
            assert summary["isolation"]["confusion"][names[t]][names[i]] == int(
                ((truth == t) & (iso == i)).sum())
    for runway, group in rows.groupby("runway"):
        entry = summary["by_runway"][runway]
        g_truth = truth[group.index]
        assert entry["isolation_accuracy"]["k"] == int((g_truth == iso[group.index]).sum())
        assert entry["n_runs"] == len(group)
    sensor = rows[(rows.sensor_kind != "none") & rows.sensor_detect_delay.notna()]
    q = summary["channels"]["sensor"]["detection_delay"]
    if len(sensor):
        assert q["q50"]["value"] == pytest.approx(np.quantile(sensor.sensor_detect_delay, 0.5))
    assert sum(summary["status_counts"].values()) == 40


def test_resume_after_kill_gives_identical_rows(setup, reference):
    out = setup / "killed"
    proc = _cli(setup, "--out", str(out))
    deadline = time.time() + 240
    manifest = out / "parts" / "proc-0000-of-0001" / "manifest.jsonl"
    while time.time() < deadline and proc.poll() is None:
        if manifest.exists() and len(manifest.read_text().splitlines()) >= 2:
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.02)
    proc.wait(timeout=60)
    assert not (out / "runs.parquet").exists(), "the run finished before it could be killed"
    done = len(manifest.read_text().splitlines())
    assert 2 <= done < 5
    # debris a crash can leave: a temporary and a renamed chunk without a manifest line
    parts = manifest.parent
    (parts / ".chunk-0000000032-0000000040.parquet.tmp-1").write_bytes(b"partial")
    orphan = parts / "chunk-0000000032-0000000040.parquet"
    orphan.write_bytes(b"not a parquet file")
    # without --resume the directory is refused
    again = _cli(setup, "--out", str(out))
    assert again.wait(timeout=240) == 2
    resumed = _cli(setup, "--out", str(out), "--resume")
    log = resumed.communicate(timeout=300)[0]
    assert resumed.returncode == 0, log
    _assert_same_rows(_rows(reference / "runs.parquet"), _rows(out / "runs.parquet"))
    lines = [json.loads(x) for x in manifest.read_text().splitlines()]
    starts = [x["start"] for x in lines]
    assert sorted(starts) == list(range(0, 40, 8)) and len(set(starts)) == len(starts)


def test_two_processes_and_merge(setup, reference):
    out = setup / "two"
    procs = [_cli(setup, "--out", str(out), "--process-id", str(i), "--num-processes", "2")
             for i in range(2)]
    for proc in procs:
        log = proc.communicate(timeout=300)[0]
        assert proc.returncode == 0, log
    assert not (out / "runs.parquet").exists()
    merge = _cli(setup, "--out", str(out), "--merge")
    log = merge.communicate(timeout=240)[0]
    assert merge.returncode == 0, log
    _assert_same_rows(_rows(reference / "runs.parquet"), _rows(out / "runs.parquet"))


def test_merge_refuses_missing_and_duplicate_runs(setup, reference, tmp_path):
    import shutil

    from studies.montecarlo.storage import merge_parts

    out = tmp_path / "copy"
    shutil.copytree(reference / "parts", out / "parts")
    directory = out / "parts" / "proc-0000-of-0001"
    manifest = directory / "manifest.jsonl"
    lines = manifest.read_text().splitlines()
    manifest.write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(ValueError, match="missing"):
        merge_parts(out, 40)
    manifest.write_text("\n".join(lines + lines[:1]) + "\n")
    dup = directory.parent / "proc-0001-of-0002"
    dup.mkdir()
    first = json.loads(lines[0])
    shutil.copy(directory / first["file"], dup / first["file"])
    (dup / "manifest.jsonl").write_text(lines[0] + "\n")
    with pytest.raises(ValueError, match="more than once"):
        merge_parts(out, 40)


@pytest.mark.parametrize("edit, message", [
    (("[sample]", "[sample]\nmasss = 3.0"), "unknown key"),
    (("[study]", "[study]\ncolour = 'red'"), "unknown key"),
    (('low = 4500.0, high = 5500.0', 'low = -10.0, high = 5500.0'), "mass"),
    (('low = 50.0, high = 72.0', 'low = 60.0, high = 60.0'), "empty uniform range"),
    (('values = ["none", "pulse", "loss_of_effectiveness"]', 'values = ["none", "pulse", "stuck"]'),
     "do not apply"),
    (('low = 0.4, high = 0.7', 'low = 0.4, high = 1.7'), "fraction"),
    (('onset = { dist = "uniform", low = 0.8, high = 1.0 }\nduration',
      'onset = { dist = "uniform", low = 0.8, high = 3.0 }\nduration'), "before t_final"),
    (('reported = "true_preset"', 'reported = "gravel"'), "reported"),
])
def test_bad_configs_refused(setup, tmp_path, edit, message):
    text = (setup / "study.toml").read_text()
    assert edit[0] in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(ValueError, match=message):
        load_study(bad)


def test_gains_for_another_parameter_set_refused_before_simulation(setup, tmp_path, capsys):
    text = (setup / "study.toml").read_text()
    # the gains were made for the default parameters; these overrides change the design point
    bad = tmp_path / "other.toml"
    bad.write_text(text.replace("[sample]", "[params]\nJ_w = 2.5\n\n[sample]", 1))
    out = tmp_path / "out"
    assert main(["montecarlo", "--config", str(bad), "--out", str(out), "--no-progress"]) == 2
    assert "param" in capsys.readouterr().err
    assert not (out / "parts").exists()


def test_second_calibration_pass_flies_the_landings_with_the_first_passes_thresholds(tmp_path):
    """``[thresholds] passes = 2``: the second pass flies the calibration landings again with
    the thresholds of the first, so what an alarm switches on in the loop is in the peaks (a
    fake runner whose J2 rises in sensor-faulty runs once J1 can alarm); the passes are saved
    and a one-pass calibration of the same study is not reused for it."""
    import tomllib
    from types import SimpleNamespace

    from studies.montecarlo.driver import thresholds_for

    sensor = np.array([0, 1, 0, 2, 0, 0, 3, 0, 1, 0])
    seen = []

    class Runner:
        chunk_size = 10

        def run(self, key, part, evaluation, fault_free=False):
            J1_th = float(np.asarray(evaluation.thresholds)[0])
            seen.append(J1_th)
            J1 = np.where(sensor[part] > 0, 50.0, 1.0)
            degraded = (J1 > J1_th) & (sensor[part] > 0)      # J1 alarms: the degraded mode
            samples = SimpleNamespace(sensor=SimpleNamespace(kind=sensor[part]),
                                      actuator=SimpleNamespace(kind=np.zeros_like(part)))
            metrics = SimpleNamespace(peak_J1=J1, peak_J2=np.where(degraded, 0.5, 0.01))
            return SimpleNamespace(indices=part, samples=samples, metrics=metrics)

    text = _toml(tmp_path).replace("calibration_runs = 8", "calibration_runs = 10").replace(
        'mode = "sup"', 'mode = "sup"\ncalibrate_on = "healthy_channel"')
    one = parse_study(tomllib.loads(text))
    two = parse_study(tomllib.loads(text.replace('mode = "sup"', 'mode = "sup"\npasses = 2')))
    out = tmp_path / "th"
    out.mkdir()
    first = thresholds_for(one, Runner(), out, progress=False)
    assert seen == [np.inf] and first["J2_th"] == pytest.approx(1.5 * 0.01)
    seen.clear()
    th = thresholds_for(two, Runner(), out, progress=False)
    assert th["source"] == "calibrated" and seen == [np.inf, pytest.approx(1.5)]
    assert th["J1_th"] == pytest.approx(1.5) and th["J2_th"] == pytest.approx(1.5 * 0.5)
    assert th["passes"] == [[pytest.approx(1.5), pytest.approx(0.015)],
                            [pytest.approx(1.5), pytest.approx(0.75)]]


def test_each_channel_calibrates_by_its_own_rule(tmp_path):
    """``mode``, ``margin`` and ``false_alarm_rate`` as pairs [J1, J2]: J1 from the quantile
    of its peaks, J2 from its sup times its own margin, each over the runs healthy on that
    channel; one value still serves both channels."""
    import tomllib

    from studies.montecarlo.driver import thresholds_of_peaks

    text = _toml(tmp_path).replace('mode = "sup"\nmargin = 1.5', 'mode = ["quantile", "sup"]\n'
                                   'margin = [1.0, 3.0]\nfalse_alarm_rate = [0.1, 0.5]')
    spec = parse_study(tomllib.loads(text)).thresholds
    assert spec.channel(0) == ("quantile", 1.0, 0.1) and spec.channel(1) == ("sup", 3.0, 0.5)
    rng = np.random.default_rng(0)
    peaks = rng.uniform(0.0, 1.0, size=(200, 2))
    healthy = np.ones((200, 2), bool)
    healthy[:20, 1] = False                                     # actuator faults in these runs
    peaks[:20, 1] = 10.0
    values, counts, _ = thresholds_of_peaks(peaks, healthy, spec)
    assert values[0] == pytest.approx(np.quantile(peaks[:, 0], 0.9))
    assert values[1] == pytest.approx(3.0 * peaks[20:, 1].max()) and counts == [200, 180]
    single = parse_study(tomllib.loads(_toml(tmp_path))).thresholds
    assert single.channel(0) == single.channel(1) == (single.mode, single.margin,
                                                       single.false_alarm_rate)


def test_example_study_validates():
    study = load_study(Path(__file__).parents[1] / "studies" / "examples" / "study.toml")
    assert study.n == 2000 and set(study.reported_presets) == set(PRESET_NAMES)


def test_healthy_channel_calibration_takes_each_threshold_from_runs_where_that_channel_is_healthy(
        tmp_path):
    """``calibrate_on = "healthy_channel"`` draws the study's faults; J1's threshold is the sup
    over runs without a sensor fault, J2's over runs without an actuator fault (a fake runner
    with known peaks), and the default still calibrates on fault-free runs."""
    import tomllib
    from types import SimpleNamespace

    from studies.montecarlo.driver import thresholds_for

    sensor = np.array([0, 1, 0, 2, 0, 0, 3, 0, 1, 0])
    actuator = np.array([0, 0, 2, 0, 1, 0, 0, 0, 2, 0])
    J1 = np.where(sensor > 0, 50.0, 1.0 + 0.1 * np.arange(10))
    J2 = np.where(actuator > 0, 40.0, 0.01 * (1 + np.arange(10)))
    calls = []

    class Runner:
        chunk_size = 4

        def run(self, key, part, evaluation, fault_free=False):
            calls.append(fault_free)
            kinds = (np.zeros_like(part), np.zeros_like(part)) if fault_free else (
                sensor[part], actuator[part])
            samples = SimpleNamespace(sensor=SimpleNamespace(kind=kinds[0]),
                                      actuator=SimpleNamespace(kind=kinds[1]))
            metrics = SimpleNamespace(peak_J1=np.where(kinds[0] > 0, 50.0, 1.0 + 0.1 * part),
                                      peak_J2=np.where(kinds[1] > 0, 40.0, 0.01 * (1 + part)))
            return SimpleNamespace(indices=part, samples=samples, metrics=metrics)

    text = _toml(tmp_path).replace("calibration_runs = 8", "calibration_runs = 10")
    healthy = parse_study(tomllib.loads(text.replace(
        'mode = "sup"', 'mode = "sup"\ncalibrate_on = "healthy_channel"')))
    (tmp_path / "healthy").mkdir()
    th = thresholds_for(healthy, Runner(), tmp_path / "healthy", progress=False)
    assert calls and not any(calls)
    assert th["J1_th"] == pytest.approx(1.5 * J1[sensor == 0].max())
    assert th["J2_th"] == pytest.approx(1.5 * J2[actuator == 0].max())
    assert th["healthy_runs"] == [int((sensor == 0).sum()), int((actuator == 0).sum())]
    calls.clear()
    (tmp_path / "free").mkdir()
    th = thresholds_for(parse_study(tomllib.loads(text)), Runner(), tmp_path / "free",
                        progress=False)
    assert calls and all(calls)
    assert th["J1_th"] == pytest.approx(1.5 * (1.0 + 0.1 * 9))
    assert th["J2_th"] == pytest.approx(1.5 * 0.1)
