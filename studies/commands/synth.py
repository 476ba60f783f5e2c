"""``eabs synth``: solve a theorem, print its certificate, write the gains artifact.

``--theorem 1`` and ``2`` write the ``theorem2`` design (Observer 1 from Theorem 1, Observer 2
from Theorem 2, K from Theorem 3 step 1); ``3`` the two-step design; ``4`` the one-step one.
Nothing is written unless every certificate passes.  For Theorem 4 the grid table and the
outcome (solved, shown infeasible, or neither) are printed.
"""
from __future__ import annotations

import json
from pathlib import Path

DESIGN_OF = {1: "theorem2", 2: "theorem2", 3: "theorem3", 4: "theorem4"}
PART_OF = {1: ("theorem1",), 2: ("theorem2",), 3: ("controller", "theorem3"), 4: ("theorem4",)}


def register(sub) -> None:
    parser = sub.add_parser("synth", help="LMI synthesis of the gains (Theorems 1-4)")
    parser.add_argument("--theorem", type=int, choices=(1, 2, 3, 4), default=3)
    parser.add_argument("--factorization", choices=("paper", "slip"), default="paper")
    parser.add_argument("--fa-update", choices=("paper", "integral"), default="paper")
    parser.add_argument("--eps", type=float, help="fix eps of Theorems 1-2 (scaled units)")
    parser.add_argument("--observer-radius", type=float, help="observer disk radius (1/s)")
    parser.add_argument("--out", type=Path, help="gains artifact (.npz)")
    parser.add_argument("--json", action="store_true")
    parser.set_defaults(func=run)


def run(args) -> int:
    from eabs_jax.params import make_params
    from synthesis import SynthesisError, design_gains, save_gains
    from synthesis.artifact import summarize_parts

    if args.out is not None and args.out.suffix != ".npz":
        raise ValueError(f"--out must end in .npz, got {args.out}")
    params = make_params()
    try:
        result = design_gains(params, args.factorization, design=DESIGN_OF[args.theorem],
                              fa_update=args.fa_update, eps=args.eps,
                              observer_radius=args.observer_radius)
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
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        report["content_hash"] = save_gains(args.out, result, params)["content_hash"]
        report["out"] = str(args.out)
    if args.json:
        print(json.dumps(report, indent=2, default=float))
        return 0
    for name, p in parts.items():
        focus = "*" if name in PART_OF[args.theorem] else " "
        print(f"{focus} {name:10s} {p.get('status', '-'):18s} {p['time_s']:6.2f} s  "
              f"certificate margin {p['lmi_margin']:.3g}  eps {p.get('eps', float('nan')):.4g}  "
              f"{p.get('region', '')}")
        for q, s in enumerate(p.get("spectra", [])):
            print(f"      vertex {q}: slowest {complex(*s['slowest']):.4g}  "
                  f"fastest {complex(*s['fastest']):.4g}")
    if args.theorem == 4:
        _print_grid(parts["theorem4"]["grid"])
        print(f"Theorem 4 outcome: {OUTCOME_TEXT[report['outcome']]}; chosen point "
              f"{parts['theorem4']['scalars']}")
    if args.out is not None:
        print(f"wrote {args.out} (content hash {report['content_hash'][:12]})")
    return 0


OUTCOME_TEXT = {"solved": "SOLVED (one-step design certified)",
                "feasible_at_reference": "FEASIBLE, not solved in one step: (31)-(32) certified "
                                         "at the two-step Theorem 3 gains (written as the "
                                         "Theorem 4 gains); the one-step solve certified at "
                                         "no grid point",
                "infeasible": "SHOWN INFEASIBLE over the grid (solver infeasibility certificate)",
                "unsolved": "NEITHER solved nor shown infeasible (no certified point, no "
                            "infeasibility certificate)"}


def _print_grid(table) -> None:
    """One line per Theorem 4 grid point: scalars, status, solve time, eps_4, margin."""
    for r in table or ():
        eps = "-" if r["eps4"] is None else f"{r['eps4']:.4g}"
        margin = f"{r['lmi_margin']:.3g}" if "lmi_margin" in r else "-"
        print(f"  {r.get('mode', ''):18s} gamma={r['gamma']:g} theta1={r['theta1']:g} "
              f"theta2={r['theta2']:g}: "
              f"{r['status']:18s} {r['solve_s']:5.2f} s  eps4 {eps}  margin {margin}  "
              f"{'certified' if r['certified'] else 'not certified'}")
