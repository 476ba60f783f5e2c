"""``eabs synth``: solve a theorem, print its certificate, write the gains artifact.

``--theorem 1`` and ``2`` write the ``theorem2`` design (Observer 1 from Theorem 1, Observer 2
from Theorem 2, K from Theorem 3 step 1); ``3`` the two-step design; ``4`` the one-step one.
Nothing is written unless every certificate passes.  For Theorem 4 the grid table and the
outcome (solved, shown infeasible, or neither) are printed.
"""
from __future__ import annotations

import json
from pathlib import Path

from studies.commands import add_command
from studies.commands.model import add_param_options, params_from_args

DESIGN_OF = {1: "theorem2", 2: "theorem2", 3: "theorem3", 4: "theorem4"}
PART_OF = {1: ("theorem1",), 2: ("theorem2",), 3: ("controller", "theorem3"), 4: ("theorem4",)}


DESCRIPTION = """\
Solve the LMIs of one theorem for one parameter set, print the independent certificate of
every part and write the gains artifact (.npz) that the other commands load.

--theorem 1 and 2 write the "theorem2" design (Observer 1 from Theorem 1, Observer 2 from
Theorem 2, the controller gain K from Theorem 3 step 1); 3 the two-step design (controller,
then observer); 4 the one-step design. Nothing is written unless every certificate passes,
and nothing at all without --out.

The parameter set is the design point: --runway (true = reported unless --nominal), --mass
and any --param NAME=VALUE. A Monte-Carlo study with [gains] files needs one file per
reported preset, made with that study's [params] overrides, e.g.
  eabs synth --runway wet --out gains/wet.npz
"""


def register(sub) -> None:
    parser = add_command(sub, "synth", "LMI synthesis of the gains (Theorems 1-4)", DESCRIPTION)
    parser.add_argument("--theorem", type=int, choices=(1, 2, 3, 4), default=3,
                        help="which theorem to solve and certify")
    parser.add_argument("--factorization", choices=("paper", "slip"), default="paper",
                        help="T-S factorisation of the plant (paper: forces divided by v; "
                             "slip: slip stiffness in the wheel row)")
    parser.add_argument("--fa-update", choices=("paper", "integral"), default="paper",
                        help="actuator-fault estimate update: paper (rho = 1 as printed) or "
                             "integral (rho = 0)")
    add_param_options(parser)
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="override one plant parameter (SI units; see the README's "
                             "parameter table), repeatable (default: none)")
    parser.add_argument("--eps", type=float,
                        help="fix eps of Theorems 1-2 in scaled units (default: minimised)")
    parser.add_argument("--observer-radius", type=float,
                        help="observer pole-disk radius in 1/s (default: 800 paper, "
                             "3222 slip)")
    parser.add_argument("--out", type=Path,
                        help="gains artifact to write, ending in .npz (default: none, "
                             "nothing is written)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.set_defaults(func=run)


def parse_overrides(items) -> dict:
    """``["NAME=VALUE", ...]`` -> ``{NAME: float}`` (``--param``)."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--param expects NAME=VALUE, got {item!r}")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--param {item!r}: value is not a number") from None
    return out


def run(args) -> int:
    from synthesis import SynthesisError, design_gains, save_gains
    from synthesis.artifact import summarize_parts

    if args.out is not None and args.out.suffix != ".npz":
        raise ValueError(f"--out must end in .npz, got {args.out}")
    from studies.progress import stage

    params = params_from_args(args, **parse_overrides(args.param))
    try:
        with stage(f"synthesis and certificate, design {DESIGN_OF[args.theorem]}",
                   enabled=not args.json):
            result = design_gains(params, args.factorization, design=DESIGN_OF[args.theorem],
                                  fa_update=args.fa_update, eps=args.eps,
                                  observer_radius=args.observer_radius, polytope=None)
    except SynthesisError as err:
        report = {"status": "failed", "theorem": err.theorem, "reason": err.reason}
        if err.details is not None:
            report.update(outcome=err.outcome, grid=err.details)
        if args.json:
            print(json.dumps(report, default=float))
        else:
            print(f"synthesis failed: {err}")
            _print_grid(err.details)
            if err.details is not None:
                print(f"Theorem 4 outcome: {OUTCOME_TEXT[err.outcome]}")
        return 1
    parts = summarize_parts(result)
    report = {"status": "certified", "theorem": args.theorem, "design": result.design,
              "factorization": args.factorization, "parts": parts}
    if args.theorem == 4:
        report["outcome"] = parts["theorem4"]["outcome"]
        report["mode"] = parts["theorem4"]["mode"]
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        report["content_hash"] = save_gains(args.out, result, params)["content_hash"]
        report["out"] = str(args.out)
    if args.json:
        print(json.dumps(report, indent=2, default=float))
        return 0
    print(f"parameter set: runway {args.runway}, reported {args.nominal or args.runway}, "
          f"m = {float(params.m):g} kg; factorisation {args.factorization}, design "
          f"{result.design}, fa_update {args.fa_update}")
    print(KEY)
    for name, p in parts.items():
        focus = "*" if name in PART_OF[args.theorem] else " "
        eps = p.get("eps", float("nan"))
        print(f"{focus} {name:10s} {p.get('status', '-'):18s} {p['time_s']:6.2f} s  "
              f"margin {p['lmi_margin']:.3g}  eps {'-' if eps != eps else f'{eps:.4g}'}  "
              f"{p.get('region', '')}")
        for q, s in enumerate(p.get("spectra", [])):
            print(f"      vertex {q}: slowest {_eig(s['slowest'])}  fastest {_eig(s['fastest'])}")
    if args.theorem == 4:
        _print_grid(parts["theorem4"]["grid"])
        print(f"Theorem 4 outcome: {OUTCOME_TEXT[report['outcome']]}; mode {report['mode']}, "
              f"certified; chosen point {parts['theorem4']['scalars']}")
    if args.out is not None:
        print(f"wrote {args.out} (content hash {report['content_hash'][:12]})")
    else:
        print("wrote nothing (no --out given): certified gains were not saved")
    return 0


KEY = """\
key: * = a part solved by the requested theorem (the others complete the gain set);
     status = solver status; time = build + solve + certificate (s); margin = certificate
     margin, -(largest eigenvalue of any vertex LMI), > 0 certified; eps = H-infinity
     level in scaled units (- = none); region = pole region imposed (decay <= -a 1/s,
     disk radius r 1/s). Modes exempt from the decay bound: the paper factorisation's
     observer mode -B_w/J_w = -0.25 1/s (no gain can move it) and the controller's speed
     mode (about -0.005 1/s: the aircraft speed, which braking does not control), so
     "slowest" may be slower than the decay bound. Eigenvalues in 1/s, per T-S vertex."""


def _eig(pair) -> str:
    """An eigenvalue ``[re, im]`` as ``-1.23`` or ``-1.23+4.5j`` (1/s)."""
    re, im = pair
    return f"{re:.4g}" if abs(im) < 1e-12 else f"{re:.4g}{im:+.4g}j"


OUTCOME_TEXT = {"solved": "SOLVED (one-step design certified)",
                "feasible_at_reference": "FEASIBLE, not solved in one step: (31)-(32) certified "
                                         "at the two-step Theorem 3 gains (written as the "
                                         "Theorem 4 gains); the one-step solve certified at "
                                         "no grid point",
                "infeasible": "SHOWN INFEASIBLE over the grid (solver infeasibility certificate)",
                "unsolved": "NEITHER solved nor shown infeasible (no certified point, no "
                            "infeasibility certificate)"}


def _print_grid(table) -> None:
    """One line per Theorem 4 grid point: scalars, eps_4 asked, status, solve time, eps_4,
    margin."""
    for r in table or ():
        eps = "-" if r["eps4"] is None else f"{r['eps4']:.4g}"
        margin = f"{r['lmi_margin']:.3g}" if r.get("lmi_margin") is not None else "-"
        asked = r.get("eps4_grid")
        asked = "" if asked is None else f" eps4={asked:g}"
        print(f"  {r.get('mode', ''):18s} gamma={r['gamma']:g} theta1={r['theta1']:g} "
              f"theta2={r['theta2']:g}{asked}: "
              f"{r['status']:18s} {r['solve_s']:5.2f} s  eps4 {eps}  margin {margin}  "
              f"{'certified' if r['certified'] else 'not certified'}")
