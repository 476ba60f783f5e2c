"""``eabs tune`` on a tiny study writes its files; bad configs are refused early."""
import json

import numpy as np
import pytest

from studies.cli import main

TINY = """
[study]
n_train = 4
n_test = 4
train_seed = 0
test_seed = 1
t_final = 2.5
dt = 1e-3
onset = [1.0, 1.4]
window_max = 0.6
[loss]
delay = 1.0
[surrogate]
temperature = 0.05
max_temperature = 0.005
[optimizer]
iterations = 2
learning_rate = 0.05
[initial]
margin = 1.5
window = 0.5
calibration_runs = 2
"""


#: The false-alarm guard on the tiny run: 2 fault-free calibration runs of their own seed.
GUARD = """
[guard]
fa_guard = 1.05
runs = 2
seed = 7
"""


def _run(tmp_path, text):
    cfg = tmp_path / "tune.toml"
    cfg.write_text(text)
    return main(["tune", "--config", str(cfg), "--out", str(tmp_path / "out")])


@pytest.mark.parametrize("edit, message", [
    (("test_seed = 1", "test_seed = 0"), "must differ"),
    (("[loss]", "[loss]\nfalse_alarms = 1.0"), "unknown key"),
    (("[initial]", "[initial]\nwindow_size = 0.3"), "unknown key"),
    (("iterations = 2", "iterations = 0"), "iterations"),
    (("[initial]", "[lmi]\ntune = [\"eps\"]\n[initial]"), "scheme"),
    (("[initial]", "[lmi]\ntune = [\"gamma\"]\n[initial]"), "unknown or repeated"),
    (("[initial]", "[lmi]\ntune = [\"eps\"]\nobserver = \"theorem3\"\n[initial]"),
     "observer must be one of"),
    (("[initial]", "[lmi]\ntune = [\"radius\"]\nobserver = \"theorem4\"\n[initial]"),
     "known for observer 'theorem4'"),
    (("[initial]", "[lmi]\ntune = [\"gamma\"]\nobserver = \"theorem4\"\ngamma = 0\n"
                   "[initial]"), "[lmi] gamma must be > 0"),
    (("[initial]", "[guard]\nfa_guard = 0.9\n[initial]"), "fa_guard must be >= 1"),
    (("[initial]", "[guard]\nfa_guard = 1.05\nruns = 0\n[initial]"), "runs must be >= 1"),
    (("[initial]", "[guard]\nruns = 64\n[initial]"), "needs fa_guard"),
    (("[initial]", "[guard]\nfa_guard = 1.05\nseed = 1\n[initial]"), "must differ from"),
    (("[initial]", "[guard]\nfa_guard = 1.05\nrule = \"study\"\n[initial]"),
     "\"study\" needs [montecarlo] study"),
])
def test_bad_config_is_refused_before_any_work(tmp_path, capsys, edit, message):
    assert _run(tmp_path, TINY.replace(*edit)) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_theorem4_lmi_section_is_parsed():
    """``observer = "theorem4"`` tunes (gamma, vartheta_1, vartheta_2, eps_4) of (31)-(32)
    from the initial values of the section."""
    import tomllib

    from studies.tuning.tuning_file import parse_config

    text = TINY.replace("[initial]", '[lmi]\nobserver = "theorem4"\n'
                        'tune = ["gamma", "theta1", "theta2", "eps"]\ntheta1 = 1000.0\n'
                        'eps4 = 1e4\n[initial]')
    lmi = parse_config(tomllib.loads(text)).lmi
    assert lmi.tune == ("gamma", "theta1", "theta2", "eps")
    assert (lmi.gamma, lmi.theta1, lmi.theta2, lmi.eps4) == (1.0, 1000.0, 1.0, 1e4)


def test_heldout_table_shows_the_lmi_ablation_column():
    from studies.tuning.driver import TABLE, table

    def run(scale, **extra):
        return {"thresholds": [scale, 2 * scale], "window": 0.5, "exact_loss": scale,
                "surrogate_loss": scale, "exact": {k: scale for k, _, _ in TABLE}, **extra}

    held = {"n_test": 4, "test_seed": 9,
            "initial": run(1.0, floor=[0.5, 0.5], scalars={"eps": 4.56}),
            "tuned": run(2.0, floor=[0.7, 0.7], scalars={"eps": 13.2}),
            "tuned_evaluation_initial_gains": run(3.0, scalars={"eps": 4.56})}
    lines = table(held).splitlines()
    assert "initial gains" in lines[2] and "tuned J_th, t*" in lines[1]
    floor = next(line for line in lines if line.startswith("guard floor J1")).split()
    assert floor[-3:] == ["0.5", "0.7", "-"]          # the ablation has no floor of its own
    eps = next(line for line in lines if line.startswith("LMI eps")).split()
    assert eps[-3:] == ["4.56", "13.2", "4.56"]
    del held["tuned_evaluation_initial_gains"]
    assert "initial gains" not in table(held)
