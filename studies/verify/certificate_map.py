"""Where the fixed certificates hold: 2-D parameter maps (the boundary of each certificate).

``python -m studies.verify.certificate_map [--design paper|robust] [--out docs/results/verify]
[--n 41]``

Synthesises a design (Theorem 1 + Theorem 3 controller and observer, paper factorisation),
keeps P, eps, Y and every gain fixed and checks, on a grid of (mass x c_b) and (runway peak D x
c_b), the vertex LMIs of Theorem 1, Theorem 3 and the Theorem 3 controller (pivot verdict,
:mod:`eabs_jax.verify.batch_certificate`).

* ``paper``: the paper's design at the nominal parameters (premise box ``mu_m in [mu_L, D]``);
  writes ``certificate_map.png`` / ``.json``.
* ``robust``: the robustness study's design, the friction box ``[mu_L, ROBUST_MU_U]`` and one
  gain set over the mass polytope ``ROBUST_POLYTOPE`` (``studies.landing``); the study's
  ranges are drawn as a box, and the three LMIs are also checked on ``--samples`` uniform
  draws of the study's (mass, runway peak) box; writes ``robust_certificate_map.png`` /
  ``.json``.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

#: Peak-friction range of the robustness study's true runways: ice x 0.7 ... dry x 1.3 (the
#: Burckhardt surface's 1.17 lies inside).
STUDY_PEAK_FRICTION = (0.07, 1.3)


def design_point(design: str):
    """``(params, DesignResult, study box or None)`` of the ``paper`` or ``robust`` design."""
    from eabs_jax.params import make_params
    from studies.landing import ROBUST_MU_U, ROBUST_POLYTOPE
    from synthesis.design import design_gains

    if design == "paper":
        p = make_params()
        return p, design_gains(p, "paper", design="theorem3", polytope=None), None
    p = make_params(mu_U=ROBUST_MU_U)
    result = design_gains(p, "paper", design="theorem3", polytope=dict(ROBUST_POLYTOPE))
    return p, result, {"m": ROBUST_POLYTOPE["m"], "nominal.D": STUDY_PEAK_FRICTION}


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eabs_jax.verify.batch_certificate import batch_certificate
    from synthesis.scaling import scaled_model
    from synthesis.vertex_data import controller_lmi, observer_lmi, scaling_of, theta_of_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", choices=("paper", "robust"), default="paper")
    ap.add_argument("--out", type=Path, default=Path("docs/results/verify"))
    ap.add_argument("--n", type=int, default=41, help="grid points per axis")
    ap.add_argument("--samples", type=int, default=100_000,
                    help="robust: uniform draws of the study's (mass, peak friction) box")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    p, dr, box = design_point(args.design)
    M = scaled_model(p, "paper")
    lmis = [observer_lmi(M, dr.parts["theorem1"], "theorem1"),
            observer_lmi(M, dr.parts["theorem3"], "theorem3", K_si=dr.parts["controller"].K),
            controller_lmi(M, dr.parts["controller"])]
    sc, theta0 = scaling_of(M), theta_of_model(M)
    c_b = float(p.c_b) * np.geomspace(0.1, 10.0, args.n)
    if box is None:
        axes = {"m": float(p.m) * np.geomspace(0.5, 2.0, args.n),
                "nominal.D": float(p.nominal.D) * np.linspace(0.5, 1.5, args.n)}
    else:
        axes = {"m": np.geomspace(3000.0, 10000.0, args.n),
                "nominal.D": np.linspace(0.06, 1.8, args.n)}
    fig, ax = plt.subplots(len(axes), len(lmis), figsize=(4 * len(lmis), 3.4 * len(axes)),
                           squeeze=False)
    summary = {"design": args.design, "polytope": {k: list(v) for k, v in dr.polytope.items()},
               "mu_U": float(p.mu_U),
               "nominal": {"m": float(p.m), "c_b": float(p.c_b), "nominal.D": float(p.nominal.D)}}
    for row, (name, grid) in enumerate(axes.items()):
        X, Y = np.meshgrid(grid, c_b, indexing="ij")
        bc = batch_certificate(lmis, p, sc, "paper", {name: X.ravel(), "c_b": Y.ravel()},
                               theta0)
        entry = {"samples": int(X.size), "seconds": bc.seconds,
                 "compile_seconds": bc.compile_seconds,
                 "holds_fraction": dict(zip(bc.names, bc.per_lmi.mean(0).tolist()))}
        if box is not None:      # the c_b interval on which all three hold over the study's range
            inside = (X >= box[name][0]) & (X <= box[name][1])
            all_hold = bc.holds.reshape(X.shape)
            column = np.all(np.where(inside, all_hold, True), axis=0)
            entry["c_b_holding_over_study_range"] = ([float(c_b[column].min()),
                                                      float(c_b[column].max())]
                                                     if column.any() else None)
        summary[f"{name} x c_b"] = entry
        print(f"{name} x c_b: {X.size} samples in {bc.seconds:.2f} s "
              f"(+{bc.compile_seconds:.1f} s compile) {entry['holds_fraction']}", flush=True)
        for col, lmi in enumerate(bc.names):
            a = ax[row, col]
            ok = bc.per_lmi[:, col].reshape(X.shape)
            a.pcolormesh(X, Y, ok, cmap="RdYlGn", vmin=0, vmax=1, shading="nearest")
            a.plot(float(p.m) if name == "m" else float(p.nominal.D), float(p.c_b), "k*", ms=10)
            if box is not None:
                lo, hi = box[name]
                a.plot([lo, hi], [float(p.c_b)] * 2, "k-", lw=3)
                a.axvline(lo, color="k", ls=":", lw=1)
                a.axvline(hi, color="k", ls=":", lw=1)
            a.set_yscale("log")
            if name == "m":
                a.set_xscale("log")
            a.set_xlabel(name)
            a.set_ylabel("c_b (N/m)")
            a.set_title(f"{lmi}: holds (green)", fontsize=9)
    if box is not None:
        rng = np.random.default_rng(0)
        draws = {k: rng.uniform(lo, hi, args.samples) for k, (lo, hi) in box.items()}
        bc = batch_certificate(lmis, p, sc, "paper", draws, theta0)
        summary["study box"] = {"samples": args.samples, "ranges": {k: list(v) for k, v in
                                                                    box.items()},
                                "c_b": float(p.c_b), "seconds": bc.seconds,
                                "holds_fraction": dict(zip(bc.names,
                                                           bc.per_lmi.mean(0).tolist())),
                                "all_hold": bool(bc.holds.all())}
        print(f"study box: {args.samples} samples, all three hold: {bool(bc.holds.all())} "
              f"{summary['study box']['holds_fraction']}", flush=True)
    fig.suptitle(f"{args.design} design" + (f", gains over m in {dr.polytope['m']} kg"
                                            if dr.polytope else ""), fontsize=10)
    fig.tight_layout()
    stem = "certificate_map" if args.design == "paper" else "robust_certificate_map"
    fig.savefig(args.out / f"{stem}.png", dpi=100)
    (args.out / f"{stem}.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {args.out / f'{stem}.png'}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
