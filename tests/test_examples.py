"""Every file under studies/examples/ runs as shipped from a clean directory (small sizes).

Each example is copied into an empty temporary directory with only its size keys made small
(runs, horizon, calibration runs, iterations: the substitutions below, each asserted to hit
the shipped text) and run with ``eabs`` from there; the gains come from in-process synthesis
(``[gains] design``) through the session's gains cache.  The montecarlo and verify runs also
check DIR/report.html (parsed) and, for verify, the plain progress lines outside a terminal.
"""
import dataclasses
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

from progress_lines import assert_progress_and_wrote
from studies.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "studies" / "examples"

#: file -> (regex, replacement) size reductions; everything else is the shipped text.
SMALL = {
    "study.toml": [(r"(?m)^t_final = 6\.0", "t_final = 3.0"),
                   (r"(?m)^calibration_runs = 200", "calibration_runs = 4"),
                   (r"(?m)^lane_width = 128", "lane_width = 4"),
                   (r"low = 2\.0, high = 3\.0", "low = 1.5, high = 2.0")],
    # falsification is exercised by tests/test_verify.py; here its budget is set to nothing
    "requirements.toml": [(r'(?m)^falsify = \["R4", "R5"\]', "falsify = []"),
                          (r"(?m)^counterexamples = 2", "counterexamples = 1")],
    "robust.toml": [(r"(?m)^calibration_runs = 4096", "calibration_runs = 2"),
                    (r"(?m)^lane_width = 16", "lane_width = 2")],
    "robust_paper.toml": [(r"(?m)^calibration_runs = 100", "calibration_runs = 2"),
                          (r"(?m)^lane_width = 16", "lane_width = 2")],
    "tune.toml": [(r"(?m)^n_train = 32", "n_train = 4"), (r"(?m)^n_test = 64", "n_test = 4"),
                  (r"(?m)^t_final = 3\.0", "t_final = 2.0"),
                  (r"(?m)^iterations = 30", "iterations = 2"),
                  (r"(?m)^calibration_runs = 16", "calibration_runs = 2"),
                  (r"(?m)^runs = 256", "runs = 2"), (r"onset = \[1\.2, 1\.8\]", "onset = [1.0, 1.4]")],
    "tune_robust.toml": [(r"(?m)^n_train = 128", "n_train = 2"),
                         (r"(?m)^n_test = 2000", "n_test = 2"),
                         (r"(?m)^iterations = 20", "iterations = 2"),
                         (r"(?m)^runs = 4096", "runs = 4")],
}


#: Examples whose smallest run costs minutes (``tune_theorem4.toml``: the one-step Theorem 4
#: base design and the 8-vertex layer's cold solve): file -> its committed run, whose
#: ``tuned.json`` must carry this file's configuration as it parses today.
COMMITTED_RUNS = {"tune_theorem4.toml": "docs/results/tuning/theorem4"}


def test_every_example_is_covered():
    assert sorted(p.name for p in EXAMPLES.iterdir() if p.suffix == ".toml") == sorted(
        [*SMALL, *COMMITTED_RUNS])


@pytest.mark.parametrize("name", sorted(COMMITTED_RUNS))
def test_committed_run_is_the_shipped_examples(name):
    """The committed results were made by this file: its parsed configuration equals the one
    recorded in the run's tuned.json, and the run's held-out table and gains certificate are
    there."""
    from studies.tuning.tuning_file import load_config

    run = EXAMPLES.parents[1] / COMMITTED_RUNS[name]
    tuned = json.loads((run / "tuned.json").read_text())
    assert tuned["config"] == json.loads(json.dumps(load_config(EXAMPLES / name).as_dict()))
    assert tuned["certificate"]["passed"] is True and not tuned["certificate"]["failures"]
    heldout = json.loads((run / "heldout.json").read_text())
    assert {"initial", "tuned", "tuned_evaluation_initial_gains"} <= set(heldout)


def _small_copy(name: str, directory: Path) -> Path:
    text = (EXAMPLES / name).read_text()
    for pattern, replacement in SMALL[name]:
        text, count = re.subn(pattern, replacement, text)
        assert count >= 1, (name, pattern)
    path = directory / name
    path.write_text(text)
    return path


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.images, self.headings, self._h = [], [], [], False
        self.text = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs.get("src", ""))
        if tag in ("link", "script"):
            raise AssertionError(f"report.html references an external {tag}")
        self._h = tag == "h2"

    def handle_data(self, data):
        self.text.append(data)
        if self._h:
            self.headings.append(data)
            self._h = False


def _parse_report(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text())
    assert page.tags.count("table") >= 2
    assert page.images and all(src.startswith("data:image/png;base64,") and len(src) > 2000
                               for src in page.images)
    assert "Configuration" in page.headings
    return page


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A clean directory holding small copies of the examples (and nothing else)."""
    directory = tmp_path_factory.mktemp("fresh")
    for name in SMALL:
        _small_copy(name, directory)
    return directory


def test_montecarlo_example_runs_and_writes_report(workdir, monkeypatch, capsys):
    monkeypatch.chdir(workdir)
    assert main(["montecarlo", "--config", "study.toml", "--out", "mc", "--n", "4"]) == 0
    captured = capsys.readouterr()
    out = captured.out
    # the compilation time in the log (tracing, then XLA or the persistent cache)
    assert re.search(r"loop compiled: tracing \d+\.\d s, XLA compile \d+\.\d s \(",
                     captured.err)
    assert out.strip().splitlines()[-1].startswith("wrote mc/")
    summary = json.loads((workdir / "mc" / "summary.json").read_text())
    assert summary["n_runs"] == 4
    page = _parse_report(workdir / "mc" / "report.html")
    meta = json.loads((workdir / "mc" / "meta.json").read_text())
    text = " ".join(page.text)
    assert all(str(value) in text for value in meta["fingerprint"].values())
    assert "Clopper-Pearson" in text
    assert len(page.images) == len(summary["plots"])


def test_robustness_study_examples_fly_the_same_samples(workdir, monkeypatch, capsys):
    """The committed robustness study's two designs (two landings each): the same sampled
    landings, the robust design's gains from the polytope synthesis (source names the mass
    box), the paper design's from the plain one."""
    import pyarrow.parquet as pq

    monkeypatch.chdir(workdir)
    tables = {}
    for name in ("robust", "robust_paper"):
        assert main(["montecarlo", "--config", f"{name}.toml", "--out", name, "--n", "2"]) == 0
        assert json.loads((workdir / name / "summary.json").read_text())["n_runs"] == 2
        tables[name] = pq.read_table(workdir / name / "runs.parquet").to_pandas()
    capsys.readouterr()
    sampled = ["mass", "v0", "runway", "runway_B", "runway_D", "sensor_kind", "sensor_magnitude",
               "actuator_kind", "actuator_onset"]
    assert tables["robust"][sampled].equals(tables["robust_paper"][sampled])
    sources = {name: json.loads((workdir / name / "meta.json").read_text())["gains"]["sources"]
               for name in tables}
    assert all(s.endswith(":m=4500-6500") for s in sources["robust"].values())
    assert not any(":m=" in s for s in sources["robust_paper"].values())


def test_verify_example_runs_with_progress_and_report(workdir, monkeypatch, capsys):
    monkeypatch.chdir(workdir)
    code = main(["verify", "--requirements", "requirements.toml", "--config", "study.toml",
                 "--out", "ver", "--n", "4"])
    assert code in (0, 1)                      # 1: a requirement is violated on these runs
    captured = capsys.readouterr()
    assert_progress_and_wrote(captured, "verify", [workdir / "ver" / "report.json",
                                                   workdir / "ver" / "report.html"])
    report = json.loads((workdir / "ver" / "report.json").read_text())
    assert code == (0 if report["all_hold"] else 1)
    assert "undecided" in captured.out and "key:" in captured.out
    page = _parse_report(workdir / "ver" / "report.html")
    text = " ".join(page.text)
    for name in report["requirements"]:
        assert name in text


def test_tune_example_runs(workdir, monkeypatch, capsys):
    """The shipped tuning study (two iterations, the false-alarm guard on): its files, the
    guard's floor at every iterate, the selection by the exact loss, the held-out table."""
    import numpy as np

    monkeypatch.chdir(workdir)
    assert main(["tune", "--config", "tune.toml", "--out", "tune"]) == 0
    out = workdir / "tune"
    for name in ("tuned.json", "heldout.json", "loss_history.png", "gains.npz"):
        assert (out / name).exists(), name
    tuned = json.loads((out / "tuned.json").read_text())
    assert len(tuned["history"]) == 2 and len(tuned["thresholds"]) == 2
    assert tuned["certificate"]["passed"]
    for row in tuned["history"]:          # the guard's floor, at each iterate's own t*
        assert all(t >= f * (1 - 1e-12) for t, f in zip(row["thresholds"], row["floor"]))
    assert tuned["floor"] == tuned["history"][tuned["selected_iteration"]]["floor"]
    assert tuned["history"][tuned["selected_iteration"]]["exact_loss"] == min(
        h["exact_loss"] for h in tuned["history"])
    held = json.loads((out / "heldout.json").read_text())
    for name in ("initial", "tuned"):
        for key in ("false_alarm", "missed", "delay", "isolation"):
            assert np.isfinite(held[name]["exact"][key])
    text = capsys.readouterr().out
    assert "false-alarm rate" in text and "iter   1" in text and "surrogate FA" in text
    assert "exact objective" in text and "guard floor J1" in text


def test_tune_on_the_robustness_study_flies_its_landings(workdir, monkeypatch, capsys):
    """``[montecarlo] study``: the thresholds tuned over the robustness study's landings (two
    iterations), never below the guard floor; the held-out study at the initial and the tuned
    thresholds; the recorded training landings are the study's own (their J peaks equal the
    Monte-Carlo runner's for the same runs at the same thresholds)."""
    import jax.numpy as jnp
    import numpy as np
    import pyarrow.parquet as pq

    from eabs_jax.batch import base_key
    from studies.montecarlo.driver import RunOptions, make_runner, thresholds_for
    from studies.montecarlo.study import load_study
    from studies.montecarlo.study_gains import study_gains
    from studies.tuning.study_landings import landing_traces

    monkeypatch.chdir(workdir)
    assert main(["tune", "--config", "tune_robust.toml", "--out", "tune_robust"]) == 0
    out = workdir / "tune_robust"
    tuned = json.loads((out / "tuned.json").read_text())
    # the study as the tuning loads it (n = n_test), so the oracle's runner has its chunk size
    # and its chunk program is the compiled one
    study = load_study(workdir / "robust.toml", n=2)
    calibrated = json.loads((out / "thresholds.json").read_text())
    assert tuned["initial"]["thresholds"] == [calibrated["J1_th"], calibrated["J2_th"]]
    assert len(tuned["history"]) == 2 and tuned["window"] == study.window
    for row in tuned["history"]:
        assert row["window"] == pytest.approx(study.window, rel=1e-12)
        assert all(t >= f * (1 - 1e-12) for t, f in zip(row["thresholds"], tuned["floor"]))
    held = json.loads((out / "heldout.json").read_text())
    for name in ("initial", "tuned"):
        summary = json.loads((out / f"heldout_{name}" / "summary.json").read_text())
        assert summary["n_runs"] == 2 and held[name]["runs"] == 2
        assert held[name]["missed"] == summary["missed_detection_rate"]
    th = held["tuned"]["thresholds"]
    assert th == tuned["thresholds"]
    # the guard (rule "study", fa_guard 1): the study's own calibration on the guard's landings
    guard = tuned["config"]["guard"]
    assert guard["rule"] == "study" and guard["fa_guard"] == 1.0
    own = dataclasses.replace(study, seed=guard["seed"], thresholds=dataclasses.replace(
        study.thresholds, calibration_runs=guard["runs"]))
    (workdir / "guard_calibration").mkdir()
    again = thresholds_for(own, make_runner(own, study_gains(own), RunOptions(out=out)),
                           workdir / "guard_calibration", progress=False)
    assert tuned["floor"] == [again["J1_th"], again["J2_th"]]
    assert tuned["floor"] != [calibrated["J1_th"], calibrated["J2_th"]]  # landings of its own
    runs = pq.read_table(out / "heldout_tuned" / "runs.parquet").to_pandas()
    trace, _, _ = landing_traces(study, study_gains(study).stack, 2)(
        base_key(held["tuned"]["seed"]), jnp.asarray(th))
    judged = np.asarray(trace.active & (trace.t >= study.eval_start))[..., None]
    peaks = np.max(np.where(judged, np.asarray(trace.J), -np.inf), axis=1)
    np.testing.assert_allclose(peaks, runs[["peak_J1", "peak_J2"]].to_numpy(), rtol=1e-9)
    text = capsys.readouterr().out
    assert "missed, sensor faults" in text and "guard" in text
