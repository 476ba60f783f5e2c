"""``eabs simulate``: brake the aircraft and plot the run.

``--open-loop``: constant motor current from ``x(0) = [v0, w0, Pa0, wm0]`` (72 m/s by default)
until ``v <= v_L`` (:func:`eabs_jax.open_loop.simulate_open_loop`); writes ``DIR/open_loop.png``
(v and w R, clamp force, slip, motor speed and current against time) and prints the stopping
time and distance.  The closed-loop mode (observers + fault-tolerant controller) is added by
``eabs reproduce`` for now.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from studies.commands.model import add_param_options, params_from_args


def register(subparsers) -> None:
    parser = subparsers.add_parser("simulate", help="simulate a braking run and plot it",
                                   description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--open-loop", action="store_true",
                        help="constant motor current, no controller (the only mode so far)")
    parser.add_argument("--current", type=float, default=8.0,
                        help="motor current in A for --open-loop (default 8; |current| <= i_max)")
    add_param_options(parser)
    parser.add_argument("--v0", type=float, default=None,
                        help="initial speed in m/s (default 72; w0 = v0/R, free rolling)")
    parser.add_argument("--dt", type=float, default=1e-3, help="RK4 step in s (default 1e-3)")
    parser.add_argument("--t-final", type=float, default=40.0,
                        help="horizon in s (default 40; the run freezes once v <= v_L)")
    parser.add_argument("--load-transfer", action="store_true",
                        help="plant with friction load transfer (full eq. (2))")
    parser.add_argument("--out", default=None, help="directory for open_loop.png (and .json)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(func=run_simulate)


def run_simulate(args) -> int:
    if not args.open_loop:
        raise ValueError("closed-loop simulate: use eabs reproduce (only --open-loop so far)")
    return run_open_loop(args)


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
        print(f"figure: {summary['figure']}")
    return 0
