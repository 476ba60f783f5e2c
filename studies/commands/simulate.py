"""``eabs simulate``: fly one landing (closed loop, or open loop with ``--open-loop``)."""
from __future__ import annotations

import json
import math
from pathlib import Path

from studies.commands import add_command
from studies.commands.model import add_param_options, params_from_args
from studies.landing import FAULT_SPEC_HELP, LOOPS, ROBUST_THRESHOLDS

DESCRIPTION = """\
Fly one landing and plot it.

Closed loop (default): the nonlinear plant with Observers 1-2, residual evaluation and the
fault-tolerant tracking controller (docs/method.md sections 3-4), on a chosen true runway
(preset, B/D-scaled, or the Burckhardt surface burckhardt_dry), a reported runway (the curve
observers and controller use), mass, initial speed and faults per channel.

--loop robust (the default): the runway-robust loop of the committed robustness study
(docs/method.md section 3a: friction estimate, momentum wheel speed and residual, anti-lock
guard, sensor fallback, peak-slip search; gains over the friction box mu_m in [mu_L, 1.3] and
the masses 4500-6500 kg; lambda* = 0.8 x the reported curve's peak slip; alarms from 2 s),
with that study's thresholds J1_th = {j1:g}, J2_th = {j2:g} unless --thresholds is given.
--loop paper: the paper's design (observers and controller on the reported curve, gains
synthesised for the reported runway and mass, lambda* = 0.1, alarms from 1 s), thresholds
calibrated on fault-free runs with other noise seeds (sup x --margin) unless --thresholds is
given. Gains come from the gains cache, a synthesis, or --gains.

Writes DIR/simulate.png (speeds, slip with lambda* and the lock-up line, clamp force,
current, J1/J2 with thresholds, fault estimates against the true faults; fault windows
shaded, alarms marked) and DIR/simulate.json (options and metrics), and prints the metrics
with units.

--friction-step SCALE@T: from T seconds on the true runway returns SCALE times its friction at
every slip (a wet patch: 0.7@5); the reported runway stays.

Examples:
  eabs simulate --sensor-fault stuck@6 --actuator-fault loe:0.3@8 --out out/sim
  eabs simulate --runway wet --nominal dry --mass 5500 --no-ftc --out out/sim_wet
  eabs simulate --runway dry --D-scale 0.8 --friction-step 0.7@5 --out out/robust
  eabs simulate --loop paper --sensor-fault stuck@6 --actuator-fault loe:0.3@8 --out out/paper
  eabs simulate --open-loop --current 8 --out out/open

--open-loop: constant motor current from x(0) = [v0, w0, Pa0, wm0], no controller, until
v <= v_L; writes DIR/open_loop.png and DIR/open_loop.json.
""".format(j1=ROBUST_THRESHOLDS[0], j2=ROBUST_THRESHOLDS[1])


def register(subparsers) -> None:
    parser = add_command(subparsers, "simulate", "fly one landing (closed or open loop) and plot it",
                         DESCRIPTION)
    add_param_options(parser)
    parser.add_argument("--B-scale", type=float, default=1.0, dest="B_scale",
                        help="multiply the true magic-formula B (stiffness) of --runway")
    parser.add_argument("--D-scale", type=float, default=1.0, dest="D_scale",
                        help="multiply the true magic-formula D (peak friction) of --runway")
    parser.add_argument("--v0", type=float, default=None,
                        help="initial speed in m/s (default 72; w0 = v0/R, free rolling)")
    parser.add_argument("--sensor-fault", default="none", metavar="FAULT",
                        help="wheel-speed sensor fault f_s: " + FAULT_SPEC_HELP)
    parser.add_argument("--actuator-fault", default="none", metavar="FAULT",
                        help="actuator fault f_a, same syntax (e.g. loe:0.3@8, bias:-8@4-6)")
    parser.add_argument("--fault-frequency", type=float, default=0.5,
                        help="frequency in Hz of an oscillation fault")
    parser.add_argument("--scenario", type=Path, default=None,
                        help="TOML with [sensor] and/or [actuator] tables (kind, onset, "
                             "duration, magnitude, frequency, edge) instead of the two "
                             "options above (default: none)")
    parser.add_argument("--no-ftc", action="store_true",
                        help="fault compensation off: raw measurements, f_a estimate unused")
    parser.add_argument("--factorization", default="paper", choices=("paper", "slip"),
                        help="T-S factorisation of the plant")
    parser.add_argument("--design", default="theorem3", choices=("theorem2", "theorem3", "theorem4"),
                        help="which theorem's gains")
    parser.add_argument("--fa-update", default="paper", choices=("paper", "integral"),
                        help="actuator-fault estimate update: paper (rho = 1) or integral (rho = 0)")
    parser.add_argument("--gains", type=Path, default=None,
                        help="gains file from eabs synth (default: synthesised for the reported "
                             "runway and mass, or from the gains cache)")
    parser.add_argument("--loop", default="robust", choices=LOOPS,
                        help="the runway-robust loop or the paper's loop (see below)")
    parser.add_argument("--friction-step", default=None, metavar="SCALE@T",
                        help="true friction x SCALE from T s on (e.g. 0.7@5; default: none)")
    parser.add_argument("--scheme", default=None, choices=("estimate", "paper"),
                        help="isolation scheme of the paper loop: J1/J2 on the fault estimates, or "
                             "on the output residuals of Observers 1/2 (default: estimate; "
                             "--loop robust has its own)")
    parser.add_argument("--target", default=None,
                        help="slip reference lambda*, or auto = 0.8 x the peak slip of the "
                             "reported curve (default: auto with --loop robust, 0.1 with "
                             "--loop paper)")
    parser.add_argument("--thresholds", default=None, metavar="J1,J2",
                        help="fixed thresholds (default: the robustness study's with --loop "
                             "robust, calibrated on fault-free runs with --loop paper)")
    parser.add_argument("--margin", type=float, default=1.5,
                        help="calibrated threshold = sup of fault-free J x margin")
    parser.add_argument("--calibration-runs", type=int, default=4,
                        help="fault-free runs that calibrate the thresholds")
    parser.add_argument("--window", type=float, default=0.5,
                        help="residual window t* of eq. (17) in s")
    parser.add_argument("--seed", type=int, default=0, help="noise and disturbance seed")
    parser.add_argument("--open-loop", action="store_true",
                        help="constant motor current, no controller and no faults")
    parser.add_argument("--current", type=float, default=None,
                        help="motor current in A for --open-loop (|current| <= i_max; "
                             "default 8)")
    parser.add_argument("--dt", type=float, default=1e-3, help="fixed RK4 step in s")
    parser.add_argument("--t-final", type=float, default=None,
                        help="horizon in s (default 14 closed loop, 40 open loop; the run "
                             "freezes once v <= v_L)")
    parser.add_argument("--load-transfer", action="store_true",
                        help="plant with friction load transfer (full eq. (2))")
    parser.add_argument("--out", default=None,
                        help="directory for the figure and JSON (default: none, print only)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(func=run_simulate)


def run_simulate(args) -> int:
    if args.t_final is None:
        args.t_final = 40.0 if args.open_loop else 14.0
    if args.open_loop:
        args.current = 8.0 if args.current is None else args.current
        return run_open_loop(args)
    if args.current is not None:
        raise ValueError("--current sets the motor current of --open-loop runs; a closed-loop "
                         "run computes it (drop --current or add --open-loop)")
    return run_closed_loop(args)


def true_params(args):
    """Plant parameters: true runway (optionally B/D-scaled), reported runway, mass, v0."""
    from eabs_jax.params import make_params
    from eabs_jax.tyre import RUNWAY_PRESETS

    for name in ("B_scale", "D_scale"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be a positive number, got {value}")
    overrides = {} if args.mass is None else {"m": args.mass}
    if args.loop == "robust":
        from studies.landing import ROBUST_MU_U

        overrides["mu_U"] = ROBUST_MU_U     # the robust design's friction premise box
    if args.v0 is not None:
        if not (math.isfinite(args.v0) and args.v0 > 0):
            raise ValueError(f"--v0 must be a positive speed in m/s, got {args.v0}")
        overrides.update(v0=args.v0, w0=args.v0 / float(make_params().R))
    runway = args.runway
    if (args.B_scale, args.D_scale) != (1.0, 1.0):
        if runway not in RUNWAY_PRESETS:
            raise ValueError(f"--B-scale/--D-scale scale a magic-formula preset, not {runway!r}")
        mf = RUNWAY_PRESETS[runway]
        runway = mf._replace(B=mf.B * args.B_scale, D=mf.D * args.D_scale)
    nominal = args.nominal or (args.runway if args.runway in RUNWAY_PRESETS else None)
    if nominal is None:
        raise ValueError(f"--nominal (the reported runway) is required with --runway {args.runway}")
    return make_params(runway, nominal, **overrides), nominal


def landing_options(args, p):
    from studies.landing import LandingOptions

    for name in ("dt", "t_final", "margin", "window"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be a positive number, got {value}")
    if args.calibration_runs < 1:
        raise ValueError(f"--calibration-runs must be >= 1, got {args.calibration_runs}")
    from studies.landing import ROBUST_EVAL_START

    start = ROBUST_EVAL_START if args.loop == "robust" else 1.0
    if args.t_final <= start:
        raise ValueError(f"--t-final {args.t_final} s: alarms are evaluated from {start:g} s; "
                         f"use > {start:g}")
    if args.target is None:
        args.target = "auto" if args.loop == "robust" else "0.1"
    if args.target == "auto":
        from eabs_jax.tyre import peak_slip

        target = 0.8 * peak_slip(p.nominal)
    else:
        try:
            target = float(args.target)
        except ValueError:
            raise ValueError(f"--target must be a slip in (0, 1) or auto, got {args.target!r}") from None
        if not 0 < target < 1:
            raise ValueError(f"--target must be a slip in (0, 1) or auto, got {target}")
    if args.loop == "robust" and args.scheme is not None:
        raise ValueError("--scheme chooses the paper loop's residuals; --loop robust has its own "
                         "(the momentum wheel-speed residual): drop --scheme")
    return LandingOptions(factorization=args.factorization, design=args.design,
                          fa_update=args.fa_update, scheme=args.scheme or "estimate",
                          ftc=not args.no_ftc, loop=args.loop,
                          eval_start=start,
                          load_transfer=args.load_transfer, target=float(target), dt=args.dt,
                          t_final=args.t_final, window=args.window, margin=args.margin,
                          calibration_runs=args.calibration_runs, seed=args.seed,
                          record_every=max(1, int(round(0.005 / args.dt))))


def parse_thresholds(text):
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"--thresholds expects two numbers J1,J2, got {text!r}") from None
    if len(values) != 2 or not all(v > 0 and math.isfinite(v) for v in values):
        raise ValueError(f"--thresholds expects two positive numbers J1,J2, got {text!r}")
    return values


def parse_friction_step(text, t_final: float):
    """``SCALE@T`` of ``--friction-step`` as ``(T, SCALE)``; None gives no change."""
    if text is None:
        return math.inf, 1.0
    try:
        scale, onset = (float(part) for part in text.split("@"))
    except ValueError:
        raise ValueError(f"--friction-step expects SCALE@T (e.g. 0.7@5), got {text!r}") from None
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"--friction-step: the friction scale must be a positive number, got "
                         f"{scale}")
    if not (math.isfinite(onset) and 0 <= onset < t_final):
        raise ValueError(f"--friction-step: the time {onset} s must be in [0, --t-final "
                         f"{t_final:g} s)")
    return onset, scale


def scenario_of(args, options):
    from eabs_jax.closed_loop import make_scenario
    from studies.landing import load_scenario_faults, parse_fault_spec

    if args.scenario is not None:
        if (args.sensor_fault, args.actuator_fault) != ("none", "none"):
            raise ValueError("give either --scenario or --sensor-fault/--actuator-fault, not both")
        faults = load_scenario_faults(args.scenario, options.t_final)
    else:
        faults = {ch: parse_fault_spec(getattr(args, f"{ch}_fault"), ch, options.t_final,
                                       args.fault_frequency) for ch in ("sensor", "actuator")}
    onset, scale = parse_friction_step(args.friction_step, options.t_final)
    return make_scenario(faults.get("sensor"), faults.get("actuator"), target=options.target,
                         friction_step_time=onset, friction_step_scale=scale)


def landing_gains(args, p, nominal, options):
    """(GainSet, where it came from): --gains, the cache, or a fresh synthesis."""
    from eabs_jax.closed_loop import check_gains
    from eabs_jax.params import make_params
    from eabs_jax.ts import ts_model

    if args.gains is not None:
        from synthesis import load_gains

        if not Path(args.gains).exists():
            raise ValueError(f"--gains: file {args.gains} does not exist")
        gains, _meta = load_gains(args.gains, factorization=options.factorization)
        source = str(args.gains)
    else:
        from studies.gains_cache import cached_design
        from studies.landing import ROBUST_MU_U, robust_polytope

        wide = {"mu_U": ROBUST_MU_U} if options.loop == "robust" else {}
        if options.loop == "robust" and options.design != "theorem4":
            # the study's gains: one set certified over its mass box (and this mass)
            design_point, box = make_params(nominal, **wide), robust_polytope(float(p.m))
        else:
            design_point, box = make_params(nominal, m=float(p.m), **wide), None
        gains, _meta, source = cached_design(design_point, options.factorization,
                                             options.design, options.fa_update, polytope=box)
    check_gains(gains, ts_model(p, options.factorization))
    return gains, source


def run_closed_loop(args) -> int:
    from studies.figures import landing_figure
    from studies.landing import (ROBUST_THRESHOLDS, calibrated_thresholds, fly, landing_metrics,
                                 loop_config, metrics_text)
    from studies.progress import stage, wrote

    p, nominal = true_params(args)
    options = landing_options(args, p)
    scenario = scenario_of(args, options)
    fixed = parse_thresholds(args.thresholds)
    if fixed is None and options.loop == "robust":
        fixed, threshold_source = list(ROBUST_THRESHOLDS), "robustness study"
    else:
        threshold_source = "given" if fixed else "calibrated"
    out = None if args.out is None else Path(args.out)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    with stage("gains (synthesis or cache)"):
        gains, source = landing_gains(args, p, nominal, options)
    if fixed is None:
        with stage(f"threshold calibration ({options.calibration_runs} fault-free runs)"):
            thresholds = calibrated_thresholds(p, gains, options, loop_config(options))
    else:
        thresholds = fixed
    with stage("closed-loop landing"):
        result = fly(p, gains, scenario, thresholds, options)
    metrics = landing_metrics(result, thresholds, options)
    summary = {"runway": args.runway, "B_scale": args.B_scale, "D_scale": args.D_scale,
               "reported_runway": nominal, "mass_kg": float(p.m), "v0_m_s": float(p.v0),
               "sensor_fault": str(args.scenario or args.sensor_fault),
               "actuator_fault": str(args.scenario or args.actuator_fault),
               "friction_step": args.friction_step, "loop": options.loop,
               "gains": source, "thresholds_source": threshold_source,
               "options": {k: v for k, v in vars(options).items()}, "metrics": metrics}
    written = []
    if out is not None:
        step = ("" if args.friction_step is None else
                f" (friction x{scenario.friction_step_scale:g} from {scenario.friction_step_time:g} s)")
        title = (f"{options.loop} loop, {'FTC' if options.ftc else 'no FTC'}, runway "
                 f"{args.runway}{step}"
                 f"{'' if (args.B_scale, args.D_scale) == (1, 1) else f' (B x{args.B_scale:g}, D x{args.D_scale:g})'}"
                 f", reported {nominal}, m = {float(p.m):g} kg, v0 = {float(p.v0):g} m/s; "
                 f"f_s {summary['sensor_fault']}, f_a {summary['actuator_fault']}")
        with stage("figure"):
            landing_figure(result.trace, p, scenario, metrics, options.target,
                           out / "simulate.png", title)
        (out / "simulate.json").write_text(json.dumps(summary, indent=2))
        written = [out / "simulate.png", out / "simulate.json"]
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"runway {args.runway} (reported {nominal}), m = {float(p.m):g} kg, v0 = "
              f"{float(p.v0):g} m/s, {options.loop} loop, FTC {'on' if options.ftc else 'off'}, "
              f"gains: {source}, thresholds: {threshold_source}")
        print(metrics_text(metrics))
        if metrics["stopping_distance_m"] is None:
            print(f"not stopped within the horizon {options.t_final:g} s (v > v_L = "
                  f"{float(p.v_L):g} m/s at the end); raise --t-final to see the stop")
    if out is not None:
        wrote(written)
    else:
        print("wrote nothing (no --out given)")
    return 0


def _check_options(args, p) -> int:
    for name in ("dt", "t_final", "current"):
        if not math.isfinite(getattr(args, name)):
            raise ValueError(f"--{name.replace('_', '-')} must be finite, got {getattr(args, name)}")
    if args.dt <= 0:
        raise ValueError(f"--dt must be a positive step in seconds, got {args.dt}")
    if args.t_final <= 0:
        raise ValueError(f"--t-final must be positive, got {args.t_final}")
    if abs(args.current) > float(p.i_max):
        raise ValueError(f"--current {args.current} A exceeds the motor limit "
                         f"i_max = {float(p.i_max)} A (it would be saturated)")
    n_steps = int(round(args.t_final / args.dt))
    if n_steps < 1:
        raise ValueError(f"--t-final {args.t_final} s is shorter than one step --dt {args.dt} s")
    return n_steps


def open_loop_summary(p, trace, current, dt) -> dict:
    import numpy as np
    from eabs_jax.open_loop import interpolated_stopping_metrics

    stop_time, stop_distance = (float(z) for z in interpolated_stopping_metrics(
        trace, dt, p.v0, p.v_L))
    x = np.asarray(trace.x)
    slip = 1.0 - x[:, 1] * float(p.R) / np.maximum(x[:, 0], 1e-3)
    active = np.asarray(trace.active)
    return {
        "current": float(current),
        "dt": float(dt),
        "stopped": bool(not active[-1]),
        "stopping_time": None if math.isnan(stop_time) else stop_time,
        "stopping_distance": None if math.isnan(stop_distance) else stop_distance,
        "final_speed": float(x[-1, 0]),
        "max_slip": float(np.max(slip[active])) if active.any() else float("nan"),
        "locked_time": float(np.sum(active & (x[:, 1] <= 0.0)) * dt),
        "max_clamp_force": float(np.max(x[:, 2])),
    }


def plot_open_loop(p, trace, current, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    t = np.asarray(trace.t)
    x = np.asarray(trace.x)
    active = np.asarray(trace.active)
    end = int(active.sum()) + 1 if not active[-1] else len(t)
    t, x = t[:end], x[:end]
    slip = 1.0 - x[:, 1] * float(p.R) / np.maximum(x[:, 0], 1e-3)
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(8, 9))
    axes[0].plot(t, x[:, 0], label="v")
    axes[0].plot(t, x[:, 1] * float(p.R), "--", label="w R")
    axes[0].set_ylabel("speed [m/s]")
    axes[0].legend()
    axes[1].plot(t, x[:, 2] / 1e3)
    axes[1].set_ylabel("Pa [kN]")
    axes[2].plot(t, slip)
    axes[2].set_ylabel("slip [-]")
    axes[2].set_ylim(-0.05, 1.05)
    axes[3].plot(t, x[:, 3], label="motor speed wm [rad/s]")
    axes[3].set_ylabel("wm [rad/s]")
    twin = axes[3].twinx()
    twin.plot(t, np.full_like(t, float(current)), "r:", label="current")
    twin.set_ylabel("current [A]", color="r")
    twin.set_ylim(min(0.0, float(current)) - 1.0, max(0.0, float(current)) * 1.25 + 1.0)
    axes[3].set_xlabel("t [s]")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_open_loop(args) -> int:
    from eabs_jax.open_loop import simulate_open_loop

    if (args.sensor_fault, args.actuator_fault, args.scenario) != ("none", "none", None):
        raise ValueError("--open-loop runs without observers: faults are not modelled there")
    if (args.B_scale, args.D_scale) != (1.0, 1.0):
        p, _nominal = true_params(args)
    else:
        p = params_from_args(args)
        if args.v0 is not None:
            p = params_from_args(args, v0=args.v0, w0=args.v0 / float(p.R))
    n_steps = _check_options(args, p)
    out = None
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
    trace = simulate_open_loop(p, args.current, args.dt, n_steps,
                               load_transfer=args.load_transfer)
    summary = open_loop_summary(p, trace, args.current, args.dt)
    summary.update(runway=args.runway, nominal=args.nominal or args.runway, mass=float(p.m),
                   v0=float(p.v0), t_final=n_steps * args.dt)
    if out is not None:
        title = (f"open loop, {args.current:g} A, runway {args.runway}, m = {float(p.m):g} kg")
        plot_open_loop(p, trace, args.current, out / "open_loop.png", title)
        summary["figure"] = str(out / "open_loop.png")
        (out / "open_loop.json").write_text(json.dumps(summary, indent=2))
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    if summary["stopped"]:
        print(f"stopping distance {summary['stopping_distance']:.2f} m, stopping time "
              f"{summary['stopping_time']:.3f} s (until v <= v_L = {float(p.v_L):g} m/s)")
    else:
        print(f"not stopped within {summary['t_final']:g} s: final speed "
              f"{summary['final_speed']:.2f} m/s")
    print(f"max slip {summary['max_slip']:.3f}, wheel locked for {summary['locked_time']:.3f} s, "
          f"max clamp force {summary['max_clamp_force']:.0f} N")
    if out is not None:
        from studies.progress import wrote

        wrote([out / "open_loop.png", out / "open_loop.json"])
    return 0
