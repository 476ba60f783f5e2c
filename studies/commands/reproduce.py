"""``eabs reproduce``: the paper's scenarios (a)-(c), figures and summary.json."""
from __future__ import annotations

import json
from pathlib import Path

from studies.commands import add_command
from studies.reproduce import ReproduceOptions, run_reproduction

#: The variants comparison table (--variants): name -> option overrides.
VARIANTS = {
    "default (paper fact., Thm 3)": {},
    "slip factorisation": {"factorization": "slip"},
    "Theorem 4 gains": {"design": "theorem4"},
    "Theorem 4, slip": {"design": "theorem4", "factorization": "slip"},
    "fa_update=integral": {"fa_update": "integral"},
    "integral, slip": {"fa_update": "integral", "factorization": "slip"},
    "digital controller": {"controller": "digital"},
    "robust design (Thm 3, 4500-6500 kg)": {"loop": "robust", "schemes": ("momentum",),
                                            "eval_start": 2.0},
}


DESCRIPTION = """\
The paper's experiment (docs/method.md section 6): a 5000 kg aircraft braking from 72 m/s on
the dry runway, (a) an actuator fault f_a = -8 A on 4-6 s, (b) a wheel-speed sensor fault
f_s = 8 sin(pi (t - 3)) rad/s from 3 s, (c) both, and the fault-free run; each with both
isolation schemes (estimate, paper) and with fault compensation on and off. Thresholds are
the sup of J over fault-free runs with other noise seeds times --margin.

Writes Fig. 4-9 as PNG and summary.json to --out and prints the summary table.
"""


def register(sub) -> None:
    parser = add_command(sub, "reproduce", "paper's experiment: scenarios (a)-(c)", DESCRIPTION)
    parser.add_argument("--out", required=True, type=Path,
                        help="output directory (required; created if missing)")
    parser.add_argument("--factorization", default="paper", choices=("paper", "slip"),
                        help="T-S factorisation of the plant")
    parser.add_argument("--design", default="theorem3", choices=("theorem2", "theorem3", "theorem4"),
                        help="which theorem's gains (Observer 1 always from Theorem 1)")
    parser.add_argument("--fa-update", default="paper", choices=("paper", "integral"),
                        help="actuator-fault estimate update: paper (rho = 1) or integral "
                             "(rho = 0)")
    parser.add_argument("--gains", type=Path,
                        help="gains file from eabs synth (default: synthesised, or taken from "
                             "the gains cache)")
    parser.add_argument("--t-final", type=float, default=14.0,
                        help="horizon in s (must exceed 6 s, the end of fault (a))")
    parser.add_argument("--dt", type=float, default=1e-3, help="fixed RK4 step in s")
    parser.add_argument("--seed", type=int, default=0, help="noise and disturbance seed")
    parser.add_argument("--margin", type=float, default=1.5,
                        help="threshold = sup of fault-free J x margin")
    parser.add_argument("--calibration-runs", type=int, default=8,
                        help="fault-free runs (other noise seeds) that set the thresholds")
    parser.add_argument("--load-transfer", action="store_true",
                        help="harder truth plant with friction load transfer (full eq. (2))")
    parser.add_argument("--variants", action="store_true",
                        help="also run the comparison table (slip, Theorem 4, integral, digital, "
                             "the robust design)")
    parser.set_defaults(func=run)


def _options(args, **overrides) -> ReproduceOptions:
    base = dict(factorization=args.factorization, design=args.design, fa_update=args.fa_update,
                t_final=args.t_final, dt=args.dt, seed=args.seed, margin=args.margin,
                calibration_runs=args.calibration_runs, load_transfer=args.load_transfer)
    base.update(overrides)
    return ReproduceOptions(**base)


def _gains(params, options, path):
    from studies.reproduce import gains_for

    if path is None:
        return gains_for(params, options)
    from studies.validation import load_gains

    return load_gains(path, "--gains", params=params, factorization=options.factorization)


def run(args) -> int:
    from eabs_jax.params import make_params
    from studies.figures import reproduction_figures

    if args.t_final <= 6.0:
        raise ValueError(f"--t-final {args.t_final} s ends before the faults of scenario (a) "
                         "(4-6 s); use > 6")
    from studies.progress import stage, wrote

    params = make_params()
    options = _options(args)
    with stage("gains (synthesis or cache)"):
        gains, meta = _gains(params, options, args.gains)
    check_reproduce_step(args.dt, gains, params, options.factorization)
    args.out.mkdir(parents=True, exist_ok=True)
    result = run_reproduction(params, gains, options, gains_meta=meta)
    summary = result["summary"]
    with stage("figures"):
        summary["figures"] = reproduction_figures(result["traces"], summary, args.out, params.R)
    written = [args.out / name for name in summary["figures"]]
    if args.variants:
        with stage(f"variants ({len(VARIANTS)} designs)"):
            summary["variants"] = run_variants(params, args)
        (args.out / "variants.md").write_text(variants_markdown(summary["variants"]))
        written.append(args.out / "variants.md")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    written.append(args.out / "summary.json")
    print(table(summary))
    wrote(written)
    return 0


def check_reproduce_step(dt, gains, params, factorization) -> None:
    from eabs_jax.ts import ts_model
    from studies.validation import step_against_gains

    step_against_gains(dt, gains, ts_model(params, factorization), "--dt")


def run_variants(params, args) -> dict:
    from eabs_jax.closed_loop import loop_design

    out = {}
    for name, overrides in VARIANTS.items():
        options = _options(args, **overrides)
        # the named loop's friction premise box (the paper's, mu_U = 0: D, is ``params``')
        params_loop = params._replace(mu_U=loop_design(options.loop).mu_U or params.mu_U)
        try:
            gains, meta = _gains(params_loop, options, None)
        except ValueError as err:  # infeasible synthesis is a result, reported as such
            out[name] = {"error": str(err)}
            continue
        out[name] = run_reproduction(params_loop, gains, options, record=0,
                                     gains_meta=meta)["summary"]
    return out


TABLE_KEY = """\
key: J1, J2 = 1 if that residual alarmed (J >= threshold after the evaluation start);
     det f_s, det f_a = detection delay after the fault onset [s]; f_s err, f_a err =
     relative RMS error of the fault estimate in its window [-]; max slip = after 1 s [-];
     stop = stopping distance until v <= v_L [m]; - = no such fault or no alarm."""


def thresholds_text(summary: dict) -> str:
    """One line per scheme: the calibrated thresholds and how they were set."""
    runs = summary["options"]["calibration_runs"]
    margin = summary["options"]["margin"]
    return "\n".join(
        f"thresholds, scheme {scheme}: J1_th = {th['J1_th']:.3g}, J2_th = {th['J2_th']:.3g} "
        f"(sup over {runs} fault-free runs x {margin:g})"
        for scheme, th in summary["thresholds"].items())


def table(summary: dict) -> str:
    rows = [thresholds_text(summary),
            "scheme   scenario     FTC   J1  J2  det f_s det f_a f_s err f_a err max slip stop",
            "                                       [s]     [s]     [-]     [-]     [-]     [m]"]
    for name, per_scheme in summary["scenarios"].items():
        for scheme, entry in per_scheme.items():
            for ftc_key in ("ftc", "no_ftc"):
                s = entry[ftc_key]
                rows.append(
                    f"{scheme:8s} {name:12s} {'on' if ftc_key == 'ftc' else 'off':5s} "
                    f"{int(s['sensor_alarm'])}   {int(s['actuator_alarm'])}   "
                    f"{_fmt(s['sensor_detect_time'], 7)} {_fmt(s['actuator_detect_time'], 7)} "
                    f"{_fmt(s['fs_rms_error'], 7)} {_fmt(s['fa_rms_error'], 7)} "
                    f"{_fmt(s['max_slip_after_1s'], 7)} "
                    f"{_fmt(s['stopping_distance'], 7, 1)}")
    return "\n".join(rows + [TABLE_KEY])


def _fmt(value, width=6, digits=3):
    return f"{'-':>{width}s}" if value is None else f"{value:{width}.{digits}f}"


def variants_markdown(variants: dict) -> str:
    lines = ["| variant | scheme | scenario | J1 | J2 | delay s | delay a | fs rms | fa rms | "
             "max slip | stop (m) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for variant, summary in variants.items():
        if "error" in summary:
            reason = summary["error"]
            reason = reason if len(reason) <= 200 else reason[:200] + " ... (full text in summary.json)"
            lines.append(f"| {variant} | - | synthesis failed: {reason} |" + " |" * 8)
            continue
        for name, per_scheme in summary["scenarios"].items():
            for scheme, entry in per_scheme.items():
                s = entry["ftc"]
                lines.append(
                    f"| {variant} | {scheme} | {name} | {int(s['sensor_alarm'])} | "
                    f"{int(s['actuator_alarm'])} | {_fmt(s['sensor_detect_time'])} | "
                    f"{_fmt(s['actuator_detect_time'])} | {_fmt(s['fs_rms_error'])} | "
                    f"{_fmt(s['fa_rms_error'])} | {_fmt(s['max_slip_after_1s'])} | "
                    f"{_fmt(s['stopping_distance'], 7, 1)} |")
    return "\n".join(lines) + "\n"
