"""`eabs simulate` closed loop: one landing with a fault on each channel, figure + JSON."""
import json

import numpy as np
import pytest

from studies.cli import main
from studies.landing import ROBUST_THRESHOLDS


def test_closed_loop_simulate_writes_figure_json_and_metrics(tmp_path, capsys):
    """The paper's loop (``--loop paper``), thresholds calibrated on fault-free runs."""
    out = tmp_path / "sim"
    argv = ["simulate", "--loop", "paper", "--sensor-fault", "stuck@1.5", "--actuator-fault", "loe:0.3@2",
            "--t-final", "3", "--calibration-runs", "2", "--v0", "40", "--out", str(out)]
    assert main(argv) == 0
    captured = capsys.readouterr()
    summary = json.loads((out / "simulate.json").read_text())
    m = summary["metrics"]
    assert summary["sensor_fault"] == "stuck@1.5" and summary["v0_m_s"] == 40.0
    # both faults present: both channels alarm, after their onsets, no false alarm
    assert m["sensor_alarm"] and m["actuator_alarm"]
    assert 1.5 <= m["sensor_alarm_time_s"] < 3 and 2.0 <= m["actuator_alarm_time_s"] < 3
    assert not m["sensor_false_alarm"] and not m["actuator_false_alarm"]
    assert m["J1_threshold"] > 0 and m["J2_threshold"] > 0 and not m["lockup"]
    # the printed table carries units and a key; the last line names both outputs
    assert "max slip after 1 s" in captured.out and "rad/s s^1/2" in captured.out
    assert "key:" in captured.out
    assert captured.out.strip().splitlines()[-1] == f"wrote {out}/ (simulate.png, simulate.json)"
    import matplotlib.image as mpimg

    image = mpimg.imread(out / "simulate.png")
    assert image.shape[0] > 800 and image.shape[1] > 1000 and np.std(image) > 0.05


@pytest.mark.parametrize("argv, field", [
    (["--sensor-fault", "loe:0.3@2"], "--sensor-fault"),      # actuator-only kind
    (["--actuator-fault", "bias@x"], "--actuator-fault"),
    (["--sensor-fault", "stuck@20"], "--sensor-fault"),        # after the horizon
    (["--D-scale", "-1"], "--D-scale"),
    (["--target", "1.5"], "--target"),
    (["--thresholds", "1"], "--thresholds"),
    (["--friction-step", "0.7"], "--friction-step"),
    (["--friction-step", "0@2"], "--friction-step"),
    (["--friction-step", "0.7@9"], "--friction-step"),          # after the horizon
    (["--loop", "robust", "--scheme", "paper"], "--scheme"),
    (["--loop", "robust", "--t-final", "1.5"], "--t-final"),    # alarms from 2 s
])
def test_simulate_bad_input_names_the_option(argv, field, capsys, tmp_path):
    assert main(["simulate", "--t-final", "3", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err
    assert not (tmp_path / "simulate.json").exists()


def test_robust_loop_simulate_on_a_friction_step(tmp_path, capsys):
    """The default loop, ``--loop robust``, flies the robustness study's loop with its
    thresholds and its slip target (0.8 x the reported curve's peak slip); a 30 % friction
    drop mid-landing is learnt (the scale moves towards 0.7) without an alarm or a lock."""
    from eabs_jax.params import make_params
    from eabs_jax.tyre import peak_slip

    out = tmp_path / "robust"
    argv = ["simulate", "--friction-step", "0.7@2.5", "--t-final", "4",
            "--v0", "50", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "simulate.json").read_text())
    m = summary["metrics"]
    assert summary["loop"] == "robust" and summary["friction_step"] == "0.7@2.5"
    auto = 0.8 * float(peak_slip(make_params().nominal))
    assert summary["options"]["target"] == pytest.approx(auto)
    assert summary["thresholds_source"] == "robustness study"
    assert (m["J1_threshold"], m["J2_threshold"]) == ROBUST_THRESHOLDS
    assert not m["sensor_alarm"] and not m["actuator_alarm"] and not m["lockup"]
    assert 0.7 < m["friction_scale_final"] < 0.95
    assert "robust loop" in printed and "learnt scale of the reported curve" in printed


def test_robust_loop_constants_are_the_committed_robust_study():
    """``--loop robust``: the thresholds, friction box, mass polytope and evaluation start of
    studies/examples/robust.toml and its summary; every robust study file designs its gains
    over the same polytope."""
    from pathlib import Path

    from studies.landing import ROBUST_EVAL_START, ROBUST_MU_U, ROBUST_POLYTOPE
    from studies.montecarlo.study import load_study

    robust = Path(__file__).resolve().parents[1] / "docs/results/robust"
    np.testing.assert_allclose(ROBUST_THRESHOLDS,
                               json.loads((robust / "robust.summary.json").read_text())["thresholds"],
                               rtol=3e-3)
    study = load_study(robust.parents[2] / "studies/examples/robust.toml")
    assert study.eval_start == ROBUST_EVAL_START
    assert study.base_params("dry").mu_U == ROBUST_MU_U
    for path in (robust.parents[2] / "studies/examples/robust.toml", robust / "robust_no_ftc.toml",
                 robust / "robust_misreport_dry.toml", robust / "robust_misreport_wet.toml"):
        assert dict(load_study(path).gains.polytope) == ROBUST_POLYTOPE, path
