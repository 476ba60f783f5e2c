"""The named loop designs: the runway-robust design is the default of ``simulate``,
``design_gains``, the gains cache and the study files of ``eabs montecarlo`` / ``eabs verify``;
the paper's design is selected by name.  No simulation or synthesis runs here: the calls are
stopped where they hand the resolved design on."""
from __future__ import annotations

import tomllib

import pytest

from eabs_jax.closed_loop import (DEFAULT_LOOP, LOOP_DESIGNS, ROBUST_LOOP, LoopConfig,
                                  design_loop, design_params, design_polytope, make_scenario)
from eabs_jax.params import make_params
from studies.montecarlo.study import parse_study

STUDY = """
[study]
{loop}
t_final = 4.0
[gains]
design = "theorem3"
{polytope}
[sample]
mass = {{ dist = "uniform", low = 4000.0, high = 6000.0 }}
"""


class Handed(Exception):
    """Raised by a stand-in to stop a call where it hands its arguments on."""


def _study(loop: str = "", polytope: str = ""):
    return parse_study(tomllib.loads(STUDY.format(loop=loop, polytope=polytope)))


def test_the_robust_design_is_the_default_loop_and_the_paper_design_is_loop_config():
    robust = LOOP_DESIGNS["robust"]
    assert DEFAULT_LOOP == "robust"
    assert design_loop() == LoopConfig(**ROBUST_LOOP)
    assert design_loop("paper") == LoopConfig()
    assert design_loop("paper", ftc=False) == LoopConfig(ftc=False)
    assert design_params().mu_U == robust.mu_U == 1.3 and design_params("paper").mu_U == 0.0
    assert design_polytope("robust", 5000.0) == {"m": robust.mass_box}
    assert design_polytope("robust", 7000.0) == {"m": (4500.0, 7000.0)}
    assert design_polytope("paper", 5000.0) is None
    with pytest.raises(ValueError, match="unknown loop 'fast'"):
        design_loop("fast")


def test_simulate_flies_the_robust_loop_unless_told_otherwise(monkeypatch):
    import importlib

    import jax.numpy as jnp

    from eabs_jax.gains import GainSet

    sim = importlib.import_module("eabs_jax.closed_loop.simulate")
    zero = GainSet(*(jnp.zeros(shape) for shape in ((5, 4), (5, 4), (8, 5, 4), (8, 5, 4),
                                                    (8, 1, 4), (8, 1, 4))), 1.0)
    gains = lambda: zero
    handed = {}

    def stand_in(params, gains, scenario, key, evaluation, dt, n_steps, config):
        handed.update(config=config, start=float(evaluation.start))
        raise Handed

    monkeypatch.setattr(sim, "simulate_jit", stand_in)
    for config, loop, start in ((sim.DEFAULT_LOOP, LoopConfig(**ROBUST_LOOP), 2.0),
                                ("paper", LoopConfig(), 1.0), (LoopConfig(), LoopConfig(), 1.0)):
        with pytest.raises(Handed):
            if config == sim.DEFAULT_LOOP:
                sim.simulate(make_params(), gains(), make_scenario(), t_final=1.0)
            else:
                sim.simulate(make_params(), gains(), make_scenario(), t_final=1.0, config=config)
        assert handed == {"config": loop, "start": start}, config
    with pytest.raises(Handed):    # a longer window sizes the named loop's ring buffer
        sim.simulate(make_params(), gains(), make_scenario(), t_final=3.0, config="robust",
                     evaluation=sim.default_evaluation(window=2.0))
    assert handed["config"].window_capacity == 2002 and handed["start"] == 1.0


def test_design_gains_and_the_gains_cache_certify_over_the_robust_mass_box_by_default(
        monkeypatch):
    import studies.gains_cache as cache
    import synthesis.design as design

    def polytope_model(params, factorization, polytope):
        raise Handed(polytope)

    monkeypatch.setattr(design, "polytope_model", polytope_model)
    for kwargs, box in (({}, {"m": (4500.0, 6500.0)}), ({"polytope": "paper"}, None),
                        ({"polytope": None}, None), ({"polytope": {"m": (1.0, 2.0)}},
                                                     {"m": (1.0, 2.0)})):
        with pytest.raises(Handed) as raised:
            design.design_gains(make_params(m=6000.0), "paper", "theorem3", **kwargs)
        assert raised.value.args[0] == box, kwargs
    with pytest.raises(Handed) as raised:   # the box widens to hold the design mass
        design.design_gains(make_params(m=7000.0), "paper", "theorem3")
    assert raised.value.args[0] == {"m": (4500.0, 7000.0)}
    with pytest.raises(ValueError, match="unknown loop"):
        design.design_gains(make_params(), "paper", "theorem3", polytope="fast")

    monkeypatch.setenv("EABS_CACHE_DIR", "off")
    monkeypatch.setattr(cache, "_designed", lambda p, f, d, u, options: (_ for _ in ()).throw(
        Handed(options)))
    with pytest.raises(Handed) as raised:
        cache.cached_design(make_params(), "paper", "theorem3")
    assert raised.value.args[0] == {"polytope": {"m": (4500.0, 6500.0)}}


def test_a_study_file_gets_the_robust_design_unless_it_names_the_paper_loop():
    robust, paper = _study(), _study('loop = "paper"')
    assert robust.loop == LoopConfig(**ROBUST_LOOP, window_capacity=robust.loop.window_capacity)
    assert (robust.eval_start, dict(robust.overrides)) == (2.0, {"mu_U": 1.3})
    assert robust.base_params("dry").mu_U == 1.3
    # the mass box widened to the sampled masses (4000-6000 kg)
    assert dict(robust.gains.polytope) == {"m": (4000.0, 6500.0)}
    assert paper.loop == LoopConfig(window_capacity=paper.loop.window_capacity)
    assert (paper.eval_start, paper.overrides, paper.gains.polytope) == (1.0, (), ())
    # keys of the file win over the named loop's
    own = _study('eval_start = 1.5', 'polytope = {}')
    assert own.eval_start == 1.5 and own.gains.polytope == () and own.loop == robust.loop
    assert parse_study(tomllib.loads(STUDY.format(loop="", polytope="") + "[params]\nmu_U = 1.2\n"
                                     "[loop]\nguard = false\nguard_deceleration = 0.0\n"
                                     "sensor_suspect = 0.0\n")).base_params("dry").mu_U == 1.2
    with pytest.raises(ValueError, match=r"\[study\].loop must be one of"):
        _study('loop = "fast"')
