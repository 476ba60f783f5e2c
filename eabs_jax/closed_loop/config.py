"""Options and traced scenario of a closed-loop run.

``LoopConfig`` holds every option; its numeric levels (:data:`LEVEL_FIELDS`: guard margins
and levels, suspect fractions, target scales, bandwidths and rates) enter the jitted loop as
traced values (:class:`LoopLevels`, :func:`split_levels`), the rest as static structure.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from eabs_jax.estimation.friction import FRICTION_BANDWIDTH, SCALE_RATE
from eabs_jax.evaluation import SCHEMES, WINDOWS
from eabs_jax.faults import FaultProfile, make_fault, no_fault
from eabs_jax.ts.premises import check_factorization

REFERENCES = ("slip", "deceleration")
CHECKPOINTS = ("none", "step", "segment")
FRICTION_MODELS = ("reported", "estimated")
SCALE_SLIPS = ("measured", "observer", "touchdown", "momentum")
SCALE_FRICTIONS = ("estimate", "ground_speed")
GUARD_SLIPS = ("controller", "momentum", "both")
GUARD_RELEASES = ("reverse", "reference")
FTC_SENSORS = ("observer", "momentum")
CONTROLLERS = ("continuous", "digital")
PRECISIONS = ("float64", "float32")
#: The runway-robust loop's options (docs/method.md section 3a; the loop of the committed
#: robustness study studies/examples/robust.toml): friction estimated on line (the curve
#: scale from a ground-speed-only estimate at 4.5 rad/s), momentum wheel speed for J1, the
#: sensor correction and the guard (slip and wheel deceleration), guard release through the
#: references, the pad's contact in the observers' model, sensor fallback with a degraded
#: target, the peak-slip search.  ``LoopConfig(**ROBUST_LOOP)``.
ROBUST_LOOP = dict(scheme="momentum", friction="estimated", scale_rate=10.0, guard=True,
                   guard_margin=0.05, scale_tracking=0.1, learn_gate=0.25, ftc_sensor="momentum",
                   guard_slip="both", guard_release="reference", guard_deceleration=150.0,
                   observer_contact=True, brake_feedforward=True,
                   scale_friction="ground_speed", scale_bandwidth=4.5,
                   sensor_fallback=True, fallback_target_scale=0.8,
                   fallback_low_speed_scale=0.6, sensor_suspect=0.5,
                   sensor_suspect_low_speed=0.3, learn_elasticity=0.3,
                   slip_search=True, slip_search_dither=0.1)


class LoopConfig(NamedTuple):
    """Options of the closed loop (hashable).

    The structural options (modes, switches, sizes) are static: each value compiles its own
    loop.  The numeric levels (:data:`LEVEL_FIELDS`) are traced by :func:`simulate_jit
    <eabs_jax.closed_loop.simulate_jit>`: another guard level, suspect fraction or target
    scale runs the same compiled program.  A level whose 0 (1 for the target scales) means
    "off" is off by a mask in that program, with the same values as without the code.

    ``window_capacity`` is the ring-buffer length in steps (>= floor(t*/dt) + 2).
    ``record_every`` > 0 returns a trace every that many steps (0: metrics only).
    ``checkpoint`` rematerialises in reverse mode (``jax.checkpoint``): less memory for
    gradients through long horizons, at the price of recomputing the forward pass; ``"step"``
    (or ``True``) per scan step, ``"segment"`` per segment of ``checkpoint_segment`` steps
    (0: about sqrt(n_steps)), ``"none"`` (or ``False``) stores every step.
    ``unroll`` is the ``lax.scan`` unroll factor over steps (speed only; same values).
    ``friction``: ``"reported"`` (the paper: observers, premises and reference use the
    reported curve) or ``"estimated"`` (the friction estimate of
    :mod:`eabs_jax.estimation.friction` sets the friction premise and scales the reported curve
    in the reference).  ``guard``: release the brake (``u = -i_max``) while the controller's
    slip estimate (Observer 2's with FTC, the measured one without) exceeds
    ``lambda* + guard_margin`` (the anti-lock guard of production anti-skid systems).
    ``friction_bandwidth``: natural frequency (rad/s) of the friction estimate; ``scale_rate``
    (1/s): how fast the reported curve's scale follows it, from the ``scale_slip`` slip
    (``"measured"``, Observer 2's ``"observer"``, or ``"touchdown"``: measured before the
    evaluation start, Observer 2's after it at ``scale_tracking`` x the rate), while J1 stays
    below ``learn_gate`` times its threshold.  ``learn_elasticity`` (> 0; 0 = off): after the
    evaluation start, while the motor current saturates (the brake, not the controller, then
    sets the slip), the scale learns only where the reported curve's elasticity
    ``|d ln mu / d ln lambda|`` at the measured slip is below that bound
    (:func:`eabs_jax.estimation.curve_is_flat`: on the steep part of the curve, where a weakened
    brake holds the wheel, a wheel-speed error of a few rad/s that J1 does not yet see is learnt
    as a different runway).  ``target_scale`` multiplies lambda* (below 1: a
    target that stays below the peak of curves steeper than the reported one).

    Options that use the momentum wheel speed of :mod:`eabs_jax.estimation.momentum` (the
    wheel speed the aircraft's momentum, the clamp force and the friction estimate imply, no
    wheel-speed sensor; they need ``friction = "estimated"``): ``scheme = "momentum"`` (J1 on
    the low-passed wheel-speed sensor residual against it), ``scale_slip = "momentum"``,
    ``ftc_sensor = "momentum"`` (the controller's sensor correction is that residual instead of
    Observer 2's f_s estimate), ``guard_slip`` (``"controller"``, ``"momentum"`` or
    ``"both"``: which slip the guard reads), ``wheel_speed_bound`` (rad/s, 0 = off: the
    controller's wheel speed is clipped to the momentum wheel speed +- the bound) and
    ``sensor_fallback`` (after a J1 alarm the controller reads the momentum wheel speed alone,
    and lambda* moves to ``fallback_target_scale`` x lambda* over ``FALLBACK_RAMP`` seconds:
    a degraded mode further below the peak, since the momentum wheel speed's error grows in
    slip units as the aircraft slows).  In the degraded mode the deceleration release
    (``guard_deceleration``) also reads the momentum wheel speed's deceleration, and with
    ``sensor_suspect`` > 0 it does so already while J1 is above ``sensor_suspect`` x its
    threshold (from the evaluation start): a stuck sensor can hide a wheel running into lock
    before the alarm (0 = only after the alarm; in (0, 1)).  ``sensor_suspect_low_speed``
    (in (0, 1]; 0 = off): that fraction of J1's threshold falls with the estimated ground
    speed like the degraded target, ``sensor_suspect`` above ``FALLBACK_SCHEDULE_SPEEDS[1]``,
    this x ``sensor_suspect`` below ``FALLBACK_SCHEDULE_SPEEDS[0]``, linear between (the
    momentum slip release's tolerance grows as 1/v, so at low speed the deceleration release
    is the one that sees a wheel that a stuck sensor hides).
    ``fallback_low_speed_scale``
    (in (0, ``fallback_target_scale``], needs ``sensor_fallback``; 0 = off): the degraded
    target falls with the estimated ground speed, ``fallback_target_scale`` x lambda* above
    ``FALLBACK_SCHEDULE_SPEEDS[1]``, this x lambda* below ``FALLBACK_SCHEDULE_SPEEDS[0]``,
    linear between (the momentum wheel speed's error in slip units grows as 1/v, and a blind
    wheel at low speed locks in tens of milliseconds).  ``fallback_force_margin`` (> 0,
    needs ``sensor_fallback`` and ``guard``; 0 = off): in the degraded mode the guard also
    releases while the measured clamp force exceeds the clamp-force reference by more than
    that fraction (plus ``FORCE_GUARD_FLOOR``): with the wheel-speed sensor set aside, the
    clamp-force sensor is what still sees a force overshoot (the end of an actuator fault that
    the compensation still cancels, a re-application) before the wheel can lock.
    ``guard_release``: ``"reverse"`` (``u = -i_max`` while released) or ``"reference"`` (the
    clamp-force and motor-speed references go to zero, or to ``guard_release_force`` (N, at most
    the current target) for the clamp force, so that the pad stays on the disc, and re-apply
    through the reference filter); ``guard_hold`` (s) keeps the release that long after the condition clears.
    ``guard_deceleration`` (rad/s^2, 0 = off; needs ``guard``): the guard also releases while
    the measured wheel speed's filtered derivative (bandwidth ``DECELERATION_BANDWIDTH``)
    shows the wheel decelerating faster than that, the wheel-deceleration release of
    production anti-skid systems (a sensor bias or slow drift does not hide it).
    ``observer_contact``: both observers' model carries the pad's contact (the clamp force
    acts on wheel and motor only while the pad presses, ``max(P_a, 0)`` as in the plant),
    through the lifted part of the measured clamp force as a known input
    (:func:`eabs_jax.observers.lift_off_drift`); false: the paper's linear model, which
    explains a retracted stack as an actuator fault.
    ``slip_search``: lambda* follows the true curve's peak slip, found from the local
    friction-slip elasticity (:mod:`eabs_jax.estimation.slip_search`), with a sinusoidal dither
    of relative amplitude ``slip_search_dither`` on lambda* (0: none).
    ``brake_feedforward``: the friction estimate adds the quasi-static brake-torque friction
    of the measured clamp force (:func:`eabs_jax.estimation.brake_friction`), so it leads the
    fuselage deceleration instead of lagging it.  ``scale_friction``: the friction the curve
    scale learns from, ``"estimate"`` (the friction estimate, with the brake-torque prediction
    when that is on) or ``"ground_speed"`` (a second estimate from the ground speed alone,
    :func:`eabs_jax.estimation.friction_estimate_rhs`) at the natural frequency
    ``scale_bandwidth`` (rad/s; 0: ``friction_bandwidth``).

    ``controller``: ``"continuous"`` (the paper: observers, filters and estimators integrated
    with the plant by one joint RK4 step, the control current held over the step) or
    ``"digital"`` (a sampled-data loop as the flight computer runs it: observers, residual
    evaluation, filters and estimators in discrete time at the sample period ``dt``, forward
    Euler at the sample instant; the plant continuous, ``plant_substeps`` RK4 steps per
    sample period; :func:`eabs_jax.integrate.sampled_data_step`).
    ``precision``: ``"float64"`` or ``"float32"`` (the run traced with 64-bit types off:
    parameters, gains, scenario and states in float32, results returned in float64; the noise
    is drawn in float64 from the same keys and rounded, so both precisions see the same
    noise).
    """

    factorization: str = "paper"
    scheme: str = "estimate"
    ftc: bool = True
    load_transfer: bool = False
    reference: str = "slip"
    window: str = "ring"
    window_capacity: int = 1002
    record_every: int = 0
    checkpoint: bool | str = "none"
    checkpoint_segment: int = 0
    unroll: int = 1
    friction: str = "reported"
    guard: bool = False
    guard_margin: float = 0.1
    guard_slip: str = "controller"
    guard_release: str = "reverse"
    guard_hold: float = 0.0
    guard_deceleration: float = 0.0
    guard_release_force: float = 0.0
    observer_contact: bool = False
    slip_search: bool = False
    slip_search_dither: float = 0.0
    wheel_speed_bound: float = 0.0
    ftc_sensor: str = "observer"
    brake_feedforward: bool = False
    sensor_fallback: bool = False
    fallback_target_scale: float = 1.0
    sensor_suspect: float = 0.0
    sensor_suspect_low_speed: float = 0.0
    fallback_low_speed_scale: float = 0.0
    fallback_force_margin: float = 0.0
    learn_elasticity: float = 0.0
    friction_bandwidth: float = FRICTION_BANDWIDTH
    scale_rate: float = SCALE_RATE
    scale_slip: str = "measured"
    scale_friction: str = "estimate"
    scale_bandwidth: float = 0.0
    learn_gate: float = 0.5
    scale_tracking: float = 1.0
    target_scale: float = 1.0
    controller: str = "continuous"
    plant_substeps: int = 1
    precision: str = "float64"

    @property
    def checkpoint_mode(self) -> str:
        """``checkpoint`` as one of :data:`CHECKPOINTS` (booleans mean "step" / "none")."""
        if isinstance(self.checkpoint, bool):
            return "step" if self.checkpoint else "none"
        return self.checkpoint

    def validated(self) -> "LoopConfig":
        check_factorization(self.factorization)
        for name, value, allowed in (("scheme", self.scheme, SCHEMES),
                                     ("window", self.window, WINDOWS),
                                     ("reference", self.reference, REFERENCES),
                                     ("friction", self.friction, FRICTION_MODELS),
                                     ("controller", self.controller, CONTROLLERS),
                                     ("precision", self.precision, PRECISIONS)):
            if value not in allowed:
                raise ValueError(f"unknown {name} {value!r}; choose one of {allowed}")
        if self.checkpoint_mode not in CHECKPOINTS:
            raise ValueError(f"unknown checkpoint {self.checkpoint!r}; choose one of "
                             f"{CHECKPOINTS} (or true/false)")
        if self.window_capacity < 2 or self.record_every < 0:
            raise ValueError("window_capacity must be >= 2 and record_every >= 0")
        if self.checkpoint_segment < 0 or self.unroll < 1:
            raise ValueError("checkpoint_segment must be >= 0 and unroll >= 1")
        if not (self.guard_margin > 0 and self.friction_bandwidth > 0 and self.scale_rate > 0
                and self.learn_gate > 0 and 0 < self.target_scale <= 1
                and 0 < self.fallback_target_scale <= 1
                and self.scale_tracking >= 0):
            raise ValueError("guard_margin, friction_bandwidth, scale_rate and learn_gate must "
                             "be > 0, target_scale and fallback_target_scale in (0, 1], "
                             "scale_tracking >= 0")
        if self.guard_slip not in GUARD_SLIPS:
            raise ValueError(f"unknown guard_slip {self.guard_slip!r}; choose one of "
                             f"{GUARD_SLIPS}")
        if self.ftc_sensor not in FTC_SENSORS:
            raise ValueError(f"unknown ftc_sensor {self.ftc_sensor!r}; choose one of "
                             f"{FTC_SENSORS}")
        if ("momentum" in (self.scheme, self.ftc_sensor, self.scale_slip) or self.sensor_fallback
                or self.wheel_speed_bound > 0 or self.guard_slip in ("momentum", "both")) \
                and self.friction != "estimated":
            raise ValueError('the momentum wheel speed (scheme, ftc_sensor, guard_slip or '
                             'scale_slip "momentum", sensor_fallback, wheel_speed_bound) needs '
                             'friction = "estimated"')
        if isinstance(self.plant_substeps, bool) or not isinstance(self.plant_substeps, int) \
                or not 1 <= self.plant_substeps <= 100:
            raise ValueError(f"plant_substeps must be an integer in 1..100, got "
                             f"{self.plant_substeps!r}")
        if self.plant_substeps != 1 and self.controller != "digital":
            raise ValueError('plant_substeps sub-steps the plant of controller = "digital"; the '
                             'continuous loop integrates plant and observers together')
        if not 0.0 <= self.sensor_suspect < 1.0:
            raise ValueError(f"sensor_suspect must be in [0, 1), got {self.sensor_suspect!r}")
        if self.sensor_suspect and not (self.sensor_fallback and self.guard
                                        and self.guard_deceleration):
            raise ValueError("sensor_suspect widens the degraded mode's deceleration release: "
                             "it needs sensor_fallback = true, guard = true and "
                             "guard_deceleration > 0")
        if not (math.isfinite(self.sensor_suspect_low_speed)
                and 0.0 <= self.sensor_suspect_low_speed <= 1.0):
            raise ValueError(f"sensor_suspect_low_speed must be in (0, 1] (0 = off), got "
                             f"{self.sensor_suspect_low_speed!r}")
        if not (math.isfinite(self.fallback_force_margin) and self.fallback_force_margin >= 0):
            raise ValueError(f"fallback_force_margin must be a finite number >= 0, got "
                             f"{self.fallback_force_margin!r}")
        if self.fallback_force_margin and not (self.sensor_fallback and self.guard):
            raise ValueError("fallback_force_margin releases the brake in the degraded mode: it "
                             "needs sensor_fallback = true and guard = true")
        if not (math.isfinite(self.learn_elasticity) and self.learn_elasticity >= 0.0):
            raise ValueError(f"learn_elasticity must be a finite number > 0 (0 = off), got "
                             f"{self.learn_elasticity!r}")
        if self.learn_elasticity and self.friction != "estimated":
            raise ValueError('learn_elasticity gates the curve scale\'s learning: it needs '
                             'friction = "estimated"')
        if not (math.isfinite(self.fallback_low_speed_scale)
                and 0.0 <= self.fallback_low_speed_scale <= self.fallback_target_scale):
            raise ValueError(f"fallback_low_speed_scale must be in (0, fallback_target_scale "
                             f"= {self.fallback_target_scale}] (0 = off), got "
                             f"{self.fallback_low_speed_scale!r}")
        if self.fallback_low_speed_scale and not self.sensor_fallback:
            raise ValueError("fallback_low_speed_scale lowers the degraded target after a sensor "
                             "alarm: it needs sensor_fallback = true")
        if self.fallback_target_scale != 1.0 and not self.sensor_fallback:
            raise ValueError("fallback_target_scale applies after a sensor alarm only with "
                             "sensor_fallback = true")
        if self.guard_release not in GUARD_RELEASES:
            raise ValueError(f"unknown guard_release {self.guard_release!r}; choose one of "
                             f"{GUARD_RELEASES}")
        if not self.wheel_speed_bound >= 0:
            raise ValueError(f"wheel_speed_bound must be >= 0, got {self.wheel_speed_bound!r}")
        if not (self.guard_release_force >= 0 and np.isfinite(self.guard_release_force)):
            raise ValueError(f"guard_release_force must be finite and >= 0, got "
                             f"{self.guard_release_force!r}")
        if self.guard_release_force and not (self.guard and self.guard_release == "reference"):
            raise ValueError('guard_release_force is the clamp force of guard_release = '
                             '"reference" (needs guard = true)')
        if not self.guard_hold >= 0:
            raise ValueError(f"guard_hold must be >= 0, got {self.guard_hold!r}")
        if not (self.guard_deceleration >= 0 and np.isfinite(self.guard_deceleration)):
            raise ValueError(f"guard_deceleration must be finite and >= 0 (0: off), got "
                             f"{self.guard_deceleration!r}")
        if self.guard_deceleration and not self.guard:
            raise ValueError("guard_deceleration (the wheel-deceleration release of the guard) "
                             "needs guard = true")
        if self.slip_search and self.friction != "estimated":
            raise ValueError('slip_search (the peak-slip search) needs friction = "estimated"')
        if not (0.0 <= self.slip_search_dither < 0.5):
            raise ValueError(f"slip_search_dither must be in [0, 0.5) (a relative amplitude), "
                             f"got {self.slip_search_dither!r}")
        if self.slip_search_dither and not self.slip_search:
            raise ValueError("slip_search_dither is the dither of slip_search = true")
        if self.scale_slip not in SCALE_SLIPS:
            raise ValueError(f"unknown scale_slip {self.scale_slip!r}; choose one of "
                             f"{SCALE_SLIPS}")
        if self.scale_friction not in SCALE_FRICTIONS:
            raise ValueError(f"unknown scale_friction {self.scale_friction!r}; choose one of "
                             f"{SCALE_FRICTIONS}")
        if not (self.scale_bandwidth >= 0 and np.isfinite(self.scale_bandwidth)):
            raise ValueError(f"scale_bandwidth must be finite and >= 0 (0: friction_bandwidth), "
                             f"got {self.scale_bandwidth!r}")
        if self.scale_bandwidth and self.scale_friction != "ground_speed":
            raise ValueError('scale_bandwidth is the bandwidth of scale_friction = '
                             '"ground_speed"')
        if self.scale_friction != "estimate" and self.friction != "estimated":
            raise ValueError('scale_friction applies to the curve scale of friction = '
                             '"estimated"')
        return self


class LoopLevels(NamedTuple):
    """The numeric levels of a :class:`LoopConfig` (each a () float; see its docstring)."""

    guard_margin: float               # slip above lambda* that releases (-)
    guard_hold: float                 # s a release is held after its condition clears
    guard_deceleration: float         # rad/s^2 wheel-deceleration release (0: off)
    guard_release_force: float        # N clamp force while released (reference release)
    slip_search_dither: float         # relative dither amplitude of the peak-slip search
    wheel_speed_bound: float          # rad/s bound around the momentum wheel speed (0: off)
    fallback_target_scale: float      # degraded lambda* / lambda* (1: off)
    sensor_suspect: float             # fraction of J1_th that makes the sensor suspect (0: off)
    sensor_suspect_low_speed: float   # its low-speed factor (0: off)
    fallback_low_speed_scale: float   # degraded target at low speed (0: off)
    fallback_force_margin: float      # degraded-mode clamp-force release margin (0: off)
    learn_elasticity: float           # elasticity bound of the scale's learning (0: off)
    friction_bandwidth: float         # rad/s friction estimate
    scale_rate: float                 # 1/s curve-scale learning rate
    scale_bandwidth: float            # rad/s ground-speed estimate (0: friction_bandwidth)
    learn_gate: float                 # fraction of J1_th below which the scale learns
    scale_tracking: float             # factor of scale_rate after the evaluation start
    target_scale: float               # lambda* factor (1: off)


#: The numeric options of :class:`LoopConfig` that the jitted loop traces (:class:`LoopLevels`).
LEVEL_FIELDS = LoopLevels._fields


def loop_structure(config: LoopConfig) -> LoopConfig:
    """``config`` with its :data:`LEVEL_FIELDS` set to None: the static part, one compiled
    loop for every level (idempotent)."""
    return config._replace(**dict.fromkeys(LEVEL_FIELDS))


def split_levels(config: LoopConfig) -> tuple[LoopConfig, LoopLevels]:
    """``(structure, levels)``: :func:`loop_structure` of ``config`` and its
    :data:`LEVEL_FIELDS`' values."""
    levels = LoopLevels(*(float(getattr(config, name)) for name in LEVEL_FIELDS))
    return loop_structure(config), levels


class Scenario(NamedTuple):
    """Traced scenario: faults, reference target, noise levels and a change of runway
    friction during the landing (vmap-able).

    From ``friction_step_time`` on, the true runway returns ``friction_step_scale`` times its
    curve's friction at every slip (a patch of other friction, e.g. 0.7: a wet stretch on a dry
    runway); the reported runway does not change.
    """

    sensor: FaultProfile     # wheel-speed sensor fault f_s (rad/s)
    actuator: FaultProfile   # actuator fault f_a (A, current deficit)
    target: float            # lambda* (reference="slip") or deceleration m/s^2
    noise_scale: float       # multiplier of the sigma_* measurement-noise levels
    disturbance_scale: float  # multiplier of sigma_tau
    reference_bandwidth: float  # rad/s, clamp-force reference filter
    friction_step_time: float = float("inf")  # s, onset of the friction change (inf: none)
    friction_step_scale: float = 1.0  # true friction multiplier from that time on (-)


def make_scenario(sensor: FaultProfile | None = None, actuator: FaultProfile | None = None,
                  target: float = 0.1, noise_scale: float = 1.0, disturbance_scale: float = 1.0,
                  reference_bandwidth: float = 30.0, friction_step_time: float = float("inf"),
                  friction_step_scale: float = 1.0) -> Scenario:
    """Validated ``Scenario`` (faults default to none, no friction change)."""
    for name, value in (("target", target), ("noise_scale", noise_scale),
                        ("disturbance_scale", disturbance_scale),
                        ("reference_bandwidth", reference_bandwidth)):
        if not np.isfinite(value) or value < 0:
            raise ValueError(f"scenario {name} must be finite and >= 0, got {value}")
    if reference_bandwidth <= 0:
        raise ValueError("scenario reference_bandwidth must be > 0")
    if np.isnan(friction_step_time) or friction_step_time < 0:
        raise ValueError(f"scenario friction_step_time must be >= 0 (inf: no change), got "
                         f"{friction_step_time}")
    if not np.isfinite(friction_step_scale) or friction_step_scale <= 0:
        raise ValueError(f"scenario friction_step_scale must be finite and > 0, got "
                         f"{friction_step_scale}")
    return Scenario(sensor or no_fault(), actuator or no_fault(), float(target),
                    float(noise_scale), float(disturbance_scale), float(reference_bandwidth),
                    float(friction_step_time), float(friction_step_scale))


def paper_scenarios(horizon: float, fa_magnitude: float = -8.0, fs_amplitude: float = 8.0,
                    fs_frequency: float = 0.5, target: float = 0.1, noise_scale: float = 1.0
                    ) -> dict[str, Scenario]:
    """docs/method.md section 6: (a) actuator fault on 4-6 s, (b) oscillatory wheel-speed fault
    from 3 s, (c) both; plus the fault-free run."""
    fa = make_fault("pulse", onset=4.0, duration=2.0, magnitude=fa_magnitude,
                    channel="actuator", horizon=horizon)
    fs = make_fault("oscillation", onset=3.0, magnitude=fs_amplitude, frequency=fs_frequency,
                    channel="sensor", horizon=horizon)
    common = dict(target=target, noise_scale=noise_scale)
    return {
        "fault_free": make_scenario(**common),
        "a_actuator": make_scenario(actuator=fa, **common),
        "b_sensor": make_scenario(sensor=fs, **common),
        "c_both": make_scenario(sensor=fs, actuator=fa, **common),
    }
