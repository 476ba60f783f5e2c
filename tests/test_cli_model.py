"""``eabs model check`` and ``eabs simulate --open-loop`` through ``studies.cli.main``."""
import json

import pytest

from studies.cli import main


def _json(capsys):
    return json.loads(capsys.readouterr().out)


def test_model_check_json(capsys):
    assert main(["model", "check", "--json", "--samples", "1000"]) == 0
    out = _json(capsys)
    facts = out["factorizations"]
    assert set(facts) == {"paper", "slip"}
    for name, res in facts.items():
        assert {"max_rel_error", "samples", "fixed_mode", "vertex_eigenvalues"} <= set(res)
        assert res["samples"] == 1000
        assert 0 <= res["max_rel_error"] <= 1e-10
        assert len(res["vertex_eigenvalues"]) == 8
        assert all(len(eigs) == 4 for eigs in res["vertex_eigenvalues"])
    assert facts["paper"]["fixed_mode"] == pytest.approx(-0.25, rel=1e-10)
    assert facts["paper"]["fixed_mode_eigenvector"] == pytest.approx([0, -1, 0, 0, 1], abs=1e-12)
    assert facts["paper"]["fixed_mode_per_vertex"] == [pytest.approx([-0.25])] * 8
    assert facts["slip"]["fixed_mode"] is None
    assert facts["slip"]["fixed_mode_per_vertex"] == [None] * 8
    # the slip factorisation has the fast low-speed wheel poles of SPEC 5 (~ -3e3 1/s)
    assert min(facts["slip"]["vertex_min_real"]) < -1e3


def test_model_check_parameter_sets_and_load_transfer(capsys):
    assert main(["model", "check", "--json", "--runway", "ice", "--mass", "4000",
                 "--factorization", "slip", "--samples", "300"]) == 0
    out = _json(capsys)
    assert set(out["factorizations"]) == {"slip"}
    assert out["params"]["m"] == 4000.0 and out["params"]["nominal"][2] == 0.1
    assert out["factorizations"]["slip"]["max_rel_error"] <= 1e-10
    assert main(["model", "check", "--json", "--load-transfer", "--samples", "300"]) == 0
    out = _json(capsys)
    for res in out["factorizations"].values():
        assert 1e-3 < res["max_rel_error"] < 0.3


def test_model_check_text(capsys):
    assert main(["model", "check", "--samples", "200"]) == 0
    text = capsys.readouterr().out
    assert "[paper] fixed observer mode: -0.25" in text
    assert "[slip] fixed observer mode: none" in text


def test_model_check_bad_input(capsys):
    assert main(["model", "check", "--mass", "-1"]) == 2
    assert "'m'" in capsys.readouterr().err
    assert main(["model", "check", "--samples", "0"]) == 2
    assert "samples" in capsys.readouterr().err


def test_simulate_open_loop_writes_figure(tmp_path, capsys):
    out_dir = tmp_path / "run"
    assert main(["simulate", "--open-loop", "--current", "8", "--out", str(out_dir)]) == 0
    text = capsys.readouterr().out
    assert "stopping distance" in text and "stopping time" in text
    png = out_dir / "open_loop.png"
    assert png.exists() and png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out_dir / "open_loop.json").read_text())
    assert summary["stopped"] and summary["v0"] == 72.0
    assert 300 < summary["stopping_distance"] < 2000
    assert 5 < summary["stopping_time"] < 40


def test_simulate_json_options(capsys):
    assert main(["simulate", "--open-loop", "--current", "5", "--json", "--runway", "wet",
                 "--mass", "4500", "--dt", "5e-4", "--t-final", "3"]) == 0
    out = _json(capsys)
    assert out["stopped"] is False and out["stopping_distance"] is None
    assert out["mass"] == 4500.0 and out["dt"] == 5e-4 and out["t_final"] == pytest.approx(3.0)
    assert 0 < out["final_speed"] < 72


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--current", "8"], "closed-loop"),
    (["simulate", "--open-loop", "--dt", "0"], "--dt"),
    (["simulate", "--open-loop", "--dt=-1e-3"], "--dt"),
    (["simulate", "--open-loop", "--t-final", "0"], "--t-final"),
    (["simulate", "--open-loop", "--current", "45"], "i_max"),
    (["simulate", "--open-loop", "--current", "nan"], "--current"),
    (["simulate", "--open-loop", "--mass", "0"], "'m'"),
    (["simulate", "--open-loop", "--v0", "90"], "v0"),
])
def test_simulate_bad_input(argv, needle, capsys):
    assert main(argv) == 2
    assert needle in capsys.readouterr().err
