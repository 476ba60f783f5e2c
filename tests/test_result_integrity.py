"""Results of different studies never mix; blow-ups are flagged and kept out of the alarm
statistics; a torn manifest line and stale temporaries are repaired; one writer per part.

One 8-run study (2 chunks, 1 s horizon) is run once for the module; every refusal below
happens before any simulation.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pyarrow.parquet as pq
import pytest

from studies.cli import main

STUDY = """
[study]
loop = "paper"
name = "integrity"
seed = 0
n = 8
t_final = 1.0
dt = 1e-3
window = 0.1
eval_start = 0.3
chunk_size = 4
lane_width = 4

[gains]
file = "{gains}"

[runway]
true = "dry"

[faults.sensor]
kind = {{ dist = "choice", values = ["none", "bias"] }}
onset = 0.5
magnitude = 5.0

[thresholds]
values = [1.0, 1.0]
"""


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from eabs_jax.params import make_params
    from synthesis import design_gains, save_gains

    root = tmp_path_factory.mktemp("integrity")
    params = make_params("dry")
    for name, fa_update in (("dry.npz", "paper"), ("other.npz", "integral")):
        result = design_gains(params, "paper", design="theorem2", fa_update=fa_update,
                              polytope=None)
        save_gains(root / name, result, params)
    (root / "study.toml").write_text(STUDY.format(gains=root / "dry.npz"))
    assert _mc(root / "study.toml", root / "ref") == 0
    return root


def _mc(config, out, *extra) -> int:
    return main(["montecarlo", "--config", str(config), "--out", str(out), "--no-progress",
                 *extra])


def _variant(root: Path, name: str, old: str, new: str) -> Path:
    text = (root / "study.toml").read_text()
    assert old in text
    path = root / f"{name}.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def _copy(root: Path, tmp_path: Path) -> Path:
    out = tmp_path / "copy"
    shutil.copytree(root / "ref", out)
    return out


def _files(out: Path) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}


def _assert_same_rows(a: Path, b: Path) -> None:
    x, y = pq.read_table(a).to_pandas(), pq.read_table(b).to_pandas()
    assert list(x.columns) == list(y.columns) and len(x) == len(y) == 8
    for column in x.columns:
        u, v = x[column].to_numpy(), y[column].to_numpy()
        assert (u == v).all() if u.dtype == object else np.array_equal(u, v, equal_nan=True), \
            column


def _manifest(out: Path) -> Path:
    return out / "parts" / "proc-0000-of-0001" / "manifest.jsonl"


@pytest.mark.parametrize("name, old, new, field", [
    ("gains", "dry.npz", "other.npz", "gains"),
    ("thresholds", "values = [1.0, 1.0]", "values = [1000.0, 1000.0]", "thresholds"),
    ("seed", "seed = 0", "seed = 1", "seed"),
    ("config", "window = 0.1", "window = 0.2", "window"),
])
def test_resume_of_another_study_refused(setup, tmp_path, capsys, name, old, new, field):
    out = _copy(setup, tmp_path)
    before = _files(out)
    config = _variant(setup, name, old, new)
    assert _mc(config, out, "--resume") == 2
    err = capsys.readouterr().err
    assert "another study" in err and field in err, err
    assert "Traceback" not in err
    assert _files(out) == before  # nothing rewritten, nothing mixed in


def test_refusal_names_code_that_differs_only_in_uncommitted_changes():
    """Two trees at one commit, one with uncommitted source changes: the message shows both
    code values and they read differently (a cut at 12 characters made them look equal)."""
    from studies.montecarlo.fingerprint import describe

    revision = "52b4bbe2d326b69bc821a96dbeb2893fa6f7b4c8"
    stored, now = {"code": revision}, {"code": revision + "+dirty.0123456789abcdef"}
    message = describe(["code"], stored, now)
    assert message == "code (stored 52b4bbe2d326, now 52b4bbe2d326+dirty.0123456789abcdef)"
    assert describe(["seed"], {"seed": 1}, {"seed": 0}) == "seed (stored 1, now 0)"


def test_fingerprint_in_every_part_manifest_and_meta(setup):
    out = setup / "ref"
    meta = json.loads((out / "meta.json").read_text())
    marker = json.loads((out / "study.json").read_text())
    fields = {"config", "seed", "gains", "thresholds", "params", "package", "code"}
    assert set(meta["fingerprint"]) == fields and marker["fingerprint"] == meta["fingerprint"]
    lines = [json.loads(x) for x in _manifest(out).read_text().splitlines()]
    assert len(lines) == 2 and all(x["fingerprint"] == meta["fingerprint"] for x in lines)
    for line in lines:
        stored = pq.ParquetFile(_manifest(out).parent / line["file"]).schema_arrow.metadata
        assert json.loads(stored[b"eabs_fingerprint"]) == meta["fingerprint"]
    assert meta["fingerprint"]["seed"] == 0 and meta["thresholds"]["J1_th"] == 1.0


def test_merge_of_a_foreign_part_refused(setup, tmp_path, capsys):
    seed1 = _variant(setup, "seed1", "seed = 0", "seed = 1")
    assert _mc(seed1, tmp_path / "s1") == 0
    out = _copy(setup, tmp_path)
    shutil.copytree(tmp_path / "s1" / "parts" / "proc-0000-of-0001",
                    out / "parts" / "proc-0001-of-0002")
    capsys.readouterr()
    assert main(["montecarlo", "--config", str(setup / "study.toml"), "--out", str(out),
                 "--merge"]) == 2
    err = capsys.readouterr().err
    assert "another study" in err and "seed" in err and "proc-0001-of-0002" in err, err
    # the rows of the own study are intact and identical to the reference
    _assert_same_rows(out / "runs.parquet", setup / "ref" / "runs.parquet")


def test_torn_manifest_line_dropped_and_chunk_recomputed(setup, tmp_path):
    out = _copy(setup, tmp_path)
    manifest = _manifest(out)
    lines = manifest.read_text().splitlines()
    manifest.write_text(lines[0] + "\n" + lines[1][:37])           # killed mid-append
    stale = manifest.parent / ".chunk-0000000004-0000000008.parquet.tmp-99"
    stale.write_bytes(b"partial")
    (out / "runs.parquet").unlink()
    assert _mc(setup / "study.toml", out, "--resume") == 0
    repaired = [json.loads(x) for x in manifest.read_text().splitlines()]
    assert [(x["start"], x["stop"]) for x in repaired] == [(0, 4), (4, 8)]
    assert not stale.exists()
    _assert_same_rows(out / "runs.parquet", setup / "ref" / "runs.parquet")


def test_manifest_line_without_file_refused(setup, tmp_path, capsys):
    out = _copy(setup, tmp_path)
    manifest = _manifest(out)
    lines = manifest.read_text().splitlines()
    entry = json.loads(lines[1])
    del entry["file"]
    manifest.write_text(lines[0] + "\n" + json.dumps(entry) + "\n")
    assert _mc(setup / "study.toml", out, "--resume") == 2
    err = capsys.readouterr().err
    assert "manifest" in err and "line 2" in err and "file" in err, err


def test_second_writer_refused_by_the_lock(setup, tmp_path, capsys):
    from studies.montecarlo.storage import acquire_lock

    out = _copy(setup, tmp_path)
    lock = acquire_lock(out, "proc-0000-of-0001")
    try:
        assert _mc(setup / "study.toml", out, "--resume") == 2
    finally:
        lock.release()
    err = capsys.readouterr().err
    assert ".lock-proc-0000-of-0001" in err and "locked" in err, err
    assert _mc(setup / "study.toml", out, "--resume") == 0  # free again once released


def test_dt_beyond_the_stable_step_refused(setup, tmp_path, capsys):
    out = tmp_path / "coarse"
    assert _mc(_variant(setup, "coarse", "dt = 1e-3", "dt = 0.05"), out) == 2
    err = capsys.readouterr().err
    assert "[study].dt" in err and "stable RK4 step" in err, err
    assert not out.exists()


def test_blowup_at_coarse_step_flagged_and_not_an_alarm(setup, tmp_path, monkeypatch):
    """With the stable-step check bypassed, dt = 0.05 s makes the observers diverge: every
    run is flagged and none enters the alarm statistics."""
    import studies.montecarlo.study_gains as sg

    monkeypatch.setattr(sg, "step_against_gains", lambda *a, **k: None)
    out = tmp_path / "coarse"
    config = _variant(setup, "coarse_run", "dt = 1e-3", "dt = 0.05")
    assert _mc(config, out) == 0
    rows = pq.read_table(out / "runs.parquet").to_pandas()
    assert set(rows["status_name"]) <= {"estimator_blowup", "blowup", "nan"}, \
        rows["status_name"].tolist()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["numerically_unhealthy"] == 8 and summary["alarm_statistics_runs"] == 0
    assert summary["false_alarm_rate"]["n"] == 0 and summary["missed_detection_rate"]["n"] == 0


def test_health_flag_from_the_accumulators():
    from eabs_jax.closed_loop.metrics import (ESTIMATE_BOUND, STATUS_NAMES, accumulate,
                                              accumulators_init, finalize)
    from eabs_jax.closed_loop.step import StepSignals

    def signals(xcheck2, J):
        return StepSignals(jnp.asarray(1.0), jnp.asarray([50.0, 160.0, 1e3, 10.0]),
                           jnp.zeros(4), jnp.zeros(5), jnp.asarray(xcheck2), jnp.zeros(1),
                           jnp.asarray(0.0), jnp.asarray(0.0), jnp.asarray(1.0), jnp.zeros(4),
                           jnp.asarray(J), jnp.zeros(8), jnp.zeros(8), jnp.zeros(8),
                           jnp.asarray(True), jnp.asarray(True), jnp.asarray(0.0),
                           jnp.asarray(False), jnp.asarray(0.5), jnp.asarray(1.0),
                           jnp.asarray(160.0), jnp.asarray(1.0))

    spans = ((jnp.asarray(jnp.inf), jnp.asarray(jnp.inf)),) * 2
    from eabs_jax.closed_loop import default_evaluation

    evaluation = default_evaluation(0.1, (1.0, 1.0), 0.0)
    outcomes = {}
    for name, xcheck2, J in (("healthy", [50.0, 160.0, 1e3, 10.0, 0.0], [0.1, 0.1]),
                             ("estimate", [50.0, 160.0, 1e3, 10.0, 10 * ESTIMATE_BOUND],
                              [0.1, 0.1]),
                             ("residual", [50.0, 160.0, 1e3, 10.0, 0.0], [jnp.inf, 0.1])):
        acc = accumulate(accumulators_init(), signals(xcheck2, J), jnp.zeros(2, bool), spans,
                         evaluation, 1e-3, 0.3)
        outcomes[name] = STATUS_NAMES[int(finalize(acc, jnp.asarray(True), spans, 1e-3).status)]
    assert outcomes == {"healthy": "not_stopped", "estimate": "estimator_blowup",
                        "residual": "estimator_blowup"}


def test_summary_excludes_unhealthy_runs_from_alarm_statistics():
    from studies.montecarlo.summary import summarize

    n = 4
    cols = {"truth": np.array(["none"] * n, object), "runway": np.array(["dry"] * n, object),
            "isolation": np.array(["sensor", "none", "none", "none"], object),
            "status_name": np.array(["estimator_blowup", "ok", "ok", "ok"], object),
            "sensor_kind": np.array(["none"] * n, object),
            "actuator_kind": np.array(["none"] * n, object),
            "sensor_alarm": np.array([True, False, False, False]),
            "actuator_alarm": np.zeros(n, bool),
            "sensor_detect_delay": np.full(n, np.nan), "actuator_detect_delay": np.full(n, np.nan),
            "stopping_distance": np.full(n, 900.0), "lockup": np.zeros(n, bool),
            "max_slip_after_1s": np.full(n, 0.1)}
    summary = summarize(cols)
    assert summary["numerically_unhealthy"] == 1 and summary["n_runs"] == 4
    assert summary["false_alarm_rate"]["k"] == 0 and summary["false_alarm_rate"]["n"] == 3
    assert summary["channels"]["sensor"]["false_alarm_rate"]["k"] == 0
    assert summary["status_counts"] == {"estimator_blowup": 1, "ok": 3}
