"""`eabs reproduce` end to end: figures and summary.json are written."""
import json

from progress_lines import assert_progress_and_wrote
from studies.cli import main


def test_reproduce_writes_figures_and_summary(tmp_path, capsys):
    """The default horizon with the 4 calibration runs of tests/test_closed_loop.py's
    reproduction: the ``estimate`` scheme's programs are that module's (one compilation)."""
    out = tmp_path / "repro"
    assert main(["reproduce", "--out", str(out), "--calibration-runs", "4"]) == 0
    captured = capsys.readouterr()
    # not a terminal: plain progress lines at least every 10 s, last line names the outputs
    assert_progress_and_wrote(captured, "reproduce", [out / "summary.json", out / "fig9_speeds.png"])
    assert "J1_th" in captured.out and "key:" in captured.out
    summary = json.loads((out / "summary.json").read_text())
    for name in ("fault_free", "a_actuator", "b_sensor", "c_both"):
        for scheme in ("estimate", "paper"):
            entry = summary["scenarios"][name][scheme]
            for key in ("sensor_alarm", "actuator_alarm", "sensor_detect_time",
                        "actuator_detect_time", "fs_rms_error", "fa_rms_error",
                        "max_slip_after_1s", "stopping_distance", "stopping_time"):
                assert key in entry["ftc"] and key in entry["no_ftc"]
    assert summary["scenarios"]["a_actuator"]["estimate"]["ftc"]["actuator_alarm"]
    assert not summary["scenarios"]["a_actuator"]["estimate"]["ftc"]["sensor_alarm"]
    for png in summary["figures"]:
        assert (out / png).stat().st_size > 10_000
    assert {"fig4_memberships.png", "fig9_speeds.png", "fig7_fs_ftc.png"} <= set(summary["figures"])


def test_reproduce_refuses_a_horizon_before_the_faults(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--t-final", "5"]) == 2
    assert "4-6 s" in capsys.readouterr().err
