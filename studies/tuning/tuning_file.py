"""The TOML definition of a tuning study (``eabs tune --config``); unknown keys are refused."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from eabs_jax.evaluation import SCHEMES
from eabs_jax.tuning import LossWeights, SurrogateConfig
from studies.toml_files import read_toml
from studies.validation import (TRACE_MEMORY_MB, TRACE_WORDS_PER_STEP, buffer_fits, number,
                                step_and_horizon)

OPTIMIZERS = ("adam",)
#: LMI scalars each differentiable layer can tune: synthesis.differentiable.SCALARS (eps of
#: (18)/(25), observer disk radius) and synthesis.theorem4_layer.SCALARS4 (gamma, vartheta_1,
#: vartheta_2, eps_4 of (31)-(32)).
LMI_TUNABLE = {"theorem1": ("eps", "radius"), "theorem2": ("eps", "radius"),
               "theorem4": ("gamma", "theta1", "theta2", "eps")}
#: Observers with a differentiable layer.
LMI_OBSERVERS = tuple(LMI_TUNABLE)


@dataclass(frozen=True)
class StudySection:
    n_train: int = 16
    n_test: int = 32
    train_seed: int = 0
    test_seed: int = 1
    t_final: float = 4.0          # s
    dt: float = 1e-3              # s
    start: float = 0.5            # evaluation start (s)
    window_max: float = 1.0       # s, upper bound of t* (ring-buffer capacity)
    onset: tuple = (1.2, 1.8)     # fault onsets uniform in this interval (s)
    fs_range: tuple = (3.0, 8.0)  # sensor-bias size (rad/s, random sign)
    fa_range: tuple = (3.0, 8.0)  # actuator current deficit (A)
    noise_scale: float = 1.0
    checkpoint: bool = True       # jax.checkpoint the scan body (memory)
    scheme: str = "estimate"      # residual evaluation (LoopConfig.scheme): estimate | paper


@dataclass(frozen=True)
class OptimizerSection:
    name: str = "adam"
    learning_rate: float = 0.05
    iterations: int = 20


@dataclass(frozen=True)
class InitialSection:
    margin: float = 1.5           # thresholds = sup(fault-free peaks) x margin
    window: float = 0.5           # t* (s)
    calibration_runs: int = 8     # fault-free runs (noise keys from the training seed)


@dataclass(frozen=True)
class GuardSection:
    """False-alarm guard: a constraint, not a weight.

    With ``fa_guard`` set, ``runs`` fault-free calibration runs (noise keys from ``seed``, which
    must differ from the training and held-out seeds) give per-channel floors and every
    iterate is projected onto ``J_th >= floor``.  ``rule = "sup"``: the floor is
    ``max(fault-free peak) x fa_guard``, recomputed at each iterate's t* (forward runs only),
    so it is always the floor of the window actually used.  ``rule = "study"`` (only with
    ``[montecarlo]``): the study's own ``[thresholds]`` rule (its mode, margin and
    false-alarm rate per channel, its passes, its ``calibrate_on``) calibrated on the guard's
    ``runs`` landings of ``seed``, x ``fa_guard``: the false-alarm guard the design itself is
    calibrated to, on landings of its own.
    """

    fa_guard: float | None = None  # None: no guard; else >= 1
    runs: int = 128
    seed: int = 1000
    rule: str = "sup"              # "sup" or "study"


@dataclass(frozen=True)
class LmiSection:
    """LMI scalars of one observer tuned through the differentiable layer.

    ``tune`` empty: the gains are the fixed ``design_gains`` ones.  Otherwise the gains of
    ``observer`` come from its barrier-regularised SDP (``synthesis.differentiable``) at
    ``eps`` and disk ``radius`` (decay ``decay`` 1/s), the named scalars are tuned in log space,
    and an infeasible / uncertified step is halved up to ``max_shrink`` times, then dropped.
    ``observer = "theorem1"``: Observer 1 (W1, eq. (18)) in the Theorem 3 design; its residual
    reaches J only in the ``paper`` scheme.  ``"theorem2"``: Observer 2 (W2, V2, eq. (25)) in
    the Theorem 2 design (observer and controller designed apart, as Theorem 2 assumes); it
    feeds J in both schemes.  ``"theorem4"``: controller and Observer 2 (K, W2, V2) of the
    one-step Theorem 4 design (31)-(32) (``synthesis.theorem4_layer``) at ``gamma``,
    ``theta1`` (vartheta_1), ``theta2`` (vartheta_2) and ``eps4`` (eps_4, scaled units);
    ``tune`` names them ``gamma``, ``theta1``, ``theta2``, ``eps``.
    """

    tune: tuple = ()
    observer: str = "theorem1"
    eps: float = 4.56
    radius: float = 800.0         # 1/s, the default observer disk
    decay: float = 10.0           # 1/s
    gamma: float = 1.0
    theta1: float = 100.0
    theta2: float = 1.0
    eps4: float = 1e6
    max_shrink: int = 6


@dataclass(frozen=True)
class MonteCarloSection:
    """Tune on a Monte-Carlo study's own landings (``studies.tuning.study_landings``).

    ``study``: its TOML file, relative to the tuning file's folder.  Its distribution, loop,
    gains, horizon, dt, t* and evaluation start replace the tuning file's own scenarios; its
    ``[thresholds]`` give the initial thresholds; t* is not tuned.  Only ``n_train``,
    ``n_test``, ``train_seed`` and ``test_seed`` of ``[study]`` apply, and ``[initial]`` and
    ``[lmi]`` are refused.
    """

    study: str | None = None


#: ``[guard] rule`` values, without and with ``[montecarlo]``.
GUARD_RULES = {False: ("sup",), True: ("sup", "study")}

#: The ``[study]`` keys a ``[montecarlo]`` tuning file keeps (the study file sets the rest).
MONTECARLO_STUDY_KEYS = ("n_train", "n_test", "train_seed", "test_seed")


@dataclass(frozen=True)
class TuneConfig:
    study: StudySection = field(default_factory=StudySection)
    loss: LossWeights = LossWeights()
    surrogate: SurrogateConfig = SurrogateConfig()
    optimizer: OptimizerSection = field(default_factory=OptimizerSection)
    initial: InitialSection = field(default_factory=InitialSection)
    lmi: LmiSection = field(default_factory=LmiSection)
    guard: GuardSection = field(default_factory=GuardSection)
    montecarlo: MonteCarloSection = field(default_factory=MonteCarloSection)
    landings: object = None      # the loaded Monte-Carlo Study of [montecarlo] study, or None

    def as_dict(self) -> dict:
        from dataclasses import asdict
        return {"study": asdict(self.study), "loss": self.loss._asdict(),
                "surrogate": self.surrogate._asdict(), "optimizer": asdict(self.optimizer),
                "initial": asdict(self.initial), "lmi": asdict(self.lmi),
                # the default rule is left out, as before the key existed: a configuration
                # recorded then keeps its fingerprint
                "guard": {k: v for k, v in asdict(self.guard).items()
                          if (k, v) != ("rule", "sup")},
                **({} if self.montecarlo.study is None else
                   {"montecarlo": asdict(self.montecarlo)})}


def _check_keys(table, known, where):
    if not isinstance(table, dict):
        raise ValueError(f"[{where}] must be a table")
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ValueError(f"[{where}]: unknown key(s) {unknown}; known: {sorted(known)}")


def _num(where, key, value, kind=float, low=None, high=None, open_low=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
            kind is int and not isinstance(value, int)):
        raise ValueError(f"[{where}] {key} must be {'an integer' if kind is int else 'a number'}"
                         f", got {value!r}")
    value = kind(value)
    if not math.isfinite(value):
        raise ValueError(f"[{where}] {key} must be finite, got {value}")
    if low is not None and (value <= low if open_low else value < low):
        raise ValueError(f"[{where}] {key} must be {'>' if open_low else '>='} {low}, got {value}")
    if high is not None and value > high:
        raise ValueError(f"[{where}] {key} must be <= {high}, got {value}")
    return value


def parse_config(raw: dict, base_dir=Path(".")) -> TuneConfig:
    """Validated :class:`TuneConfig` from a parsed TOML document (``ValueError`` naming the
    field); ``base_dir``: the folder relative paths are read from (the tuning file's)."""
    sections = {"study": StudySection, "loss": LossWeights, "surrogate": SurrogateConfig,
                "optimizer": OptimizerSection, "initial": InitialSection, "lmi": LmiSection,
                "guard": GuardSection, "montecarlo": MonteCarloSection}
    _check_keys(raw, sections, "top level")
    for name, cls in sections.items():
        known = cls._fields if hasattr(cls, "_fields") else cls.__dataclass_fields__
        _check_keys(raw.get(name, {}), known, name)
    if "montecarlo" in raw:
        return _parse_montecarlo(raw, Path(base_dir))
    s = _counts_and_seeds(raw)
    for key in ("t_final", "dt", "window_max", "noise_scale"):
        if key in s:
            s[key] = _num("study", key, s[key], float, 0.0, open_low=key != "noise_scale")
    if "start" in s:
        s["start"] = _num("study", "start", s["start"], float, 0.0)
    for key in ("onset", "fs_range", "fa_range"):
        if key in s:
            o = s[key]
            if not (isinstance(o, list) and len(o) == 2):
                raise ValueError(f"[study] {key} must be [low, high], got {o!r}")
            s[key] = tuple(_num("study", key, v, float, 0.0) for v in o)
            if not s[key][0] <= s[key][1]:
                raise ValueError(f"[study] {key} needs low <= high, got {o}")
    if "checkpoint" in s and not isinstance(s["checkpoint"], bool):
        raise ValueError(f"[study] checkpoint must be true/false, got {s['checkpoint']!r}")
    if s.get("scheme", "estimate") not in SCHEMES:
        raise ValueError(f"[study] scheme {s['scheme']!r}: choose one of {SCHEMES}")
    study = StudySection(**s)
    step_and_horizon(study.dt, study.t_final, "[study] dt", "[study] t_final")
    number(study.window_max, "[study] window_max", 0.0, study.t_final, low_open=True)
    buffer_fits(2 * (study.window_max / study.dt + 2) * max(study.n_train, study.n_test),
                TRACE_MEMORY_MB, f"[study] window_max = {study.window_max:g} s at dt = "
                f"{study.dt:g} s over the training / held-out batch")
    if study.dt >= study.t_final:
        raise ValueError(f"[study] dt {study.dt} must be below t_final {study.t_final}")
    if not study.onset[1] < study.t_final:
        raise ValueError(f"[study] onset {study.onset} must end before t_final {study.t_final}")
    if not study.start < study.onset[0]:
        raise ValueError(f"[study] start {study.start} must precede the earliest onset "
                         f"{study.onset[0]} (no fault-free part to judge false alarms)")
    loss, surrogate = _parse_loss(raw)
    lmi = _parse_lmi(dict(raw.get("lmi", {})), study)
    optimizer = _parse_optimizer(dict(raw.get("optimizer", {})))
    i = dict(raw.get("initial", {}))
    if "margin" in i:
        i["margin"] = _num("initial", "margin", i["margin"], float, 1.0)
    if "window" in i:
        i["window"] = _num("initial", "window", i["window"], float, 0.0, open_low=True)
    if "calibration_runs" in i:
        i["calibration_runs"] = _num("initial", "calibration_runs", i["calibration_runs"], int, 1)
    initial = InitialSection(**i)
    if not 2 * study.dt <= initial.window <= study.window_max:
        raise ValueError(f"[initial] window {initial.window} must lie in [2 dt, window_max = "
                         f"{study.window_max}]")
    guard = _parse_guard(dict(raw.get("guard", {})), study, "guard" in raw)
    return TuneConfig(study, loss, surrogate, optimizer, initial, lmi, guard)


def _parse_montecarlo(raw: dict, base_dir: Path) -> TuneConfig:
    """A tuning file with ``[montecarlo] study``: the study file loaded and validated now;
    the tuning file's own scenario keys refused (the study sets them)."""
    from studies.montecarlo.study import load_study

    path = raw["montecarlo"].get("study")
    if not isinstance(path, str) or not path:
        raise ValueError(f"[montecarlo] study must be the path of a Monte-Carlo study TOML file, "
                         f"got {path!r}")
    for section in ("initial", "lmi"):
        if section in raw:
            raise ValueError(f"[{section}] does not apply with [montecarlo]: the initial "
                             "thresholds are the study's [thresholds] and its gains are fixed; "
                             f"remove [{section}]")
    own = sorted(set(raw.get("study", {})) - set(MONTECARLO_STUDY_KEYS))
    if own:
        raise ValueError(f"[study] {own}: set by the Monte-Carlo study of [montecarlo] (only "
                         f"{list(MONTECARLO_STUDY_KEYS)} apply here); remove them")
    s = _counts_and_seeds(raw)
    study = StudySection(**s)
    file = base_dir / path
    if not file.is_file():
        raise ValueError(f"[montecarlo] study: file {file} does not exist")
    try:
        landings = load_study(file, n=max(study.n_test, 1))
    except ValueError as err:
        raise ValueError(f"[montecarlo] study {file}: {err}") from None
    buffer_fits(study.n_train * landings.n_steps * TRACE_WORDS_PER_STEP, TRACE_MEMORY_MB,
                f"[study] n_train = {study.n_train} recorded landings of {landings.t_final:g} s "
                f"at dt = {landings.dt:g} s")
    loss, surrogate = _parse_loss(raw)
    optimizer = _parse_optimizer(dict(raw.get("optimizer", {})))
    guard = _parse_guard(dict(raw.get("guard", {})), study, "guard" in raw, montecarlo=True)
    return TuneConfig(study, loss, surrogate, optimizer, guard=guard,
                      montecarlo=MonteCarloSection(str(path)), landings=landings)


def _counts_and_seeds(raw: dict) -> dict:
    """``[study]`` with its run counts and seeds checked (the seeds distinct)."""
    s = dict(raw.get("study", {}))
    for key in MONTECARLO_STUDY_KEYS:
        if key in s:
            s[key] = _num("study", key, s[key], int, 0 if "seed" in key else 1)
    seeds = [s.get(k, getattr(StudySection, k)) for k in ("train_seed", "test_seed")]
    if seeds[0] == seeds[1]:
        raise ValueError(f"[study] train_seed and test_seed must differ (both {seeds[0]}): the "
                         "held-out evaluation would reuse the training scenarios")
    return s


def _parse_loss(raw: dict) -> tuple[LossWeights, SurrogateConfig]:
    """The ``[loss]`` weights and the ``[surrogate]`` temperatures."""
    loss = LossWeights(**{k: _num("loss", k, v, float, 0.0)
                          for k, v in raw.get("loss", {}).items()})
    surrogate = SurrogateConfig(**{k: _num("surrogate", k, v, float, 0.0, open_low=True)
                                   for k, v in raw.get("surrogate", {}).items()})
    return loss, surrogate


def _parse_optimizer(o: dict) -> OptimizerSection:
    if o.get("name", "adam") not in OPTIMIZERS:
        raise ValueError(f"[optimizer] name {o['name']!r}: choose one of {OPTIMIZERS}")
    if "learning_rate" in o:
        o["learning_rate"] = _num("optimizer", "learning_rate", o["learning_rate"], float, 0.0,
                                  open_low=True)
    if "iterations" in o:
        o["iterations"] = _num("optimizer", "iterations", o["iterations"], int, 1)
    return OptimizerSection(**o)


def _parse_guard(g: dict, study: StudySection, present: bool,
                 montecarlo: bool = False) -> GuardSection:
    """The ``[guard]`` table: ``fa_guard >= 1``, ``runs >= 1``, a seed of its own, a rule of
    ``GUARD_RULES`` (``"study"`` only on a Monte-Carlo study's landings)."""
    if present and "fa_guard" not in g:
        raise ValueError("[guard] needs fa_guard (>= 1, e.g. 1.05): the floor is the largest "
                         "fault-free calibration peak x fa_guard")
    # fa_guard < 1 would put the floor below known fault-free peaks; runs = 0: no floor at all
    for key, kind, low in (("fa_guard", float, 1.0), ("runs", int, 1), ("seed", int, 0)):
        if key in g:
            g[key] = _num("guard", key, g[key], kind, low)
    if g.get("rule", "sup") not in GUARD_RULES[montecarlo]:
        raise ValueError(f"[guard] rule must be one of {GUARD_RULES[montecarlo]}"
                         + ("" if montecarlo else " (\"study\" needs [montecarlo] study)")
                         + f", got {g['rule']!r}")
    guard = GuardSection(**g)
    if guard.fa_guard is not None and guard.seed in (study.train_seed, study.test_seed):
        raise ValueError(f"[guard] seed {guard.seed} must differ from train_seed "
                         f"{study.train_seed} and test_seed {study.test_seed}: the floor must "
                         "come from calibration runs of its own")
    return guard


def _parse_lmi(m: dict, study: StudySection) -> LmiSection:
    observer = m.get("observer", "theorem1")
    if not (isinstance(observer, str) and observer in LMI_OBSERVERS):
        raise ValueError(f"[lmi] observer must be one of {LMI_OBSERVERS}, got {observer!r}")
    known = LMI_TUNABLE[observer]
    tune = m.get("tune", [])
    if not (isinstance(tune, list) and all(isinstance(n, str) for n in tune)):
        raise ValueError(f"[lmi] tune must be a list of names from {known}, got {tune!r}")
    bad = sorted(set(tune) - set(known)) + sorted(n for n in set(tune) if tune.count(n) > 1)
    if bad:
        raise ValueError(f"[lmi] tune: unknown or repeated scalar(s) {bad}; known for "
                         f"observer {observer!r}: {known}")
    m["tune"] = tuple(tune)
    for key in ("eps", "radius", "decay", "gamma", "theta1", "theta2", "eps4"):
        if key in m:
            m[key] = _num("lmi", key, m[key], float, 0.0, open_low=key != "decay")
    if "max_shrink" in m:
        m["max_shrink"] = _num("lmi", "max_shrink", m["max_shrink"], int, 0)
    lmi = LmiSection(**m)
    if lmi.tune and lmi.observer == "theorem1" and study.scheme != "paper":
        raise ValueError(f"[lmi] tune = {list(lmi.tune)} tunes Observer 1 (Theorem 1), whose "
                         "residual enters J only with [study] scheme = \"paper\" (got "
                         f"{study.scheme!r}): the loss would not depend on the scalars")
    return lmi


def load_config(path) -> TuneConfig:
    path = Path(path)
    return parse_config(read_toml(path, "tuning config"), base_dir=path.parent)
