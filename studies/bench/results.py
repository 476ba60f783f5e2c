"""Markdown table of a ``bench.json``: ``python -m studies.bench.results DIR/bench.json
[studies/bench/RESULTS.md]`` (prints it, or writes it to the given file)."""
from __future__ import annotations

import json
import sys

import numpy as np


def _mmm(d, fmt="{:.3g}"):
    if not d:
        return "n/a"
    return " / ".join(fmt.format(d[k]) for k in ("min", "median", "max"))


def _med(v):
    return f"{np.median(v['steps_per_s']):.3g}" if v and "steps_per_s" in v else "n/a"


def _grad_modes(g: dict) -> list:
    """The checkpoint modes the reverse-mode section measured (none where it was skipped)."""
    return [ck for ck in ("none", "step", "segment") if f"grad_checkpoint_{ck}" in g]


def _reverse_mode_memory(g: dict) -> str:
    """The reverse-mode section's temp memory, forward and per checkpoint mode."""
    if not g:
        return "Reverse mode: not measured in this run (grad_modes = [])."
    mib = lambda entry: entry["memory"].get("temp_bytes", 0) / 2**20  # noqa: E731
    return (f"Reverse mode (batch {g['batch']}, {g['steps']} steps): temp memory forward "
            f"{mib(g['forward']):.1f} MiB; " + "; ".join(
                f"grad, checkpoint {ck}: {mib(g[f'grad_checkpoint_{ck}']):.1f} MiB"
                for ck in _grad_modes(g)) + ".")


def markdown(r: dict) -> str:
    m, t = r["machine"], r["throughput"]
    res, rat = t["results"], t["ratios"]
    lanes = "" if t.get("lane") is None else f" (lanes of {t['lane']})"
    lines = [
        f"Machine: {m['cpu']} ({m['cores']} cores), {m['date']}, jax {m['jax']} "
        f"({m['backend']}), numpy {m['numpy']} with OpenBLAS kernel `{m['blas']['corename']}` "
        f"(OPENBLAS_CORETYPE={m['blas']['OPENBLAS_CORETYPE']}); load average at start "
        f"{m['loadavg_at_start']}. Mode `{r['mode']}`, dt = {r['dt']} s, "
        f"{t['steps']} steps per run (numpy {r['settings']['numpy_steps']}, scipy "
        f"{r['settings']['scipy_steps']}); gains: {r['gains']}.",
        "",
        "Closed-loop steps per second (median over repeats):",
        "",
        f"| batch | eabs_jax{lanes} | "
        "eabs_jax, one wide vmap | diffrax | numpy_vectorized | scipy_per_run |",
        "|---|---|---|---|---|---|",
    ]
    sc = f"{np.median(res['scipy_per_run']['steps_per_s']):.3g}"
    for b in sorted(res["eabs_jax"], key=int):
        lines.append(f"| {b} | {_med(res['eabs_jax'][b])} | "
                     f"{_med(res.get('eabs_jax_one_vmap', {}).get(b))} | {_med(res['diffrax'].get(b))} "
                     f"| {_med(res['numpy_vectorized'].get(b))} | {sc} |")
    lines += ["", "Ratios (min / median / max over repeats, paired back to back):", "",
              "| ratio | batch | min / median / max |", "|---|---|---|"]
    for name in ("speedup_vs_numpy", "speedup_vs_scipy", "speedup_vs_diffrax",
                 "lanes_over_one_vmap"):
        for b in sorted(rat.get(name, {}), key=int):
            lines.append(f"| `{name}` | {b} | {_mmm(rat[name][b])} |")
    lim, g = r["limit"], r["grad"] or {}
    lines += [
        f"| `fraction_of_peak` | {lim['at_batch']} | {_mmm(lim['fraction_of_peak'])} |",
    ]
    for ck in _grad_modes(g):
        e = g[f"grad_checkpoint_{ck}"]
        lines.append(f"| `grad_over_forward` (checkpoint {ck}) | {g['batch']} | "
                     f"{_mmm(e['grad_over_forward'])} |")
    lines += [
        "",
        f"Limit: {lim['flops_per_step']:.0f} flops and {lim['transcendentals_per_step']:.0f} "
        f"transcendentals per closed-loop step (XLA cost analysis); achieved "
        f"{lim['achieved_flop_s']['median'] / 1e9:.3g} GFLOP/s against a measured float64 "
        f"matmul peak of {lim['peak']['peak_flop_s'] / 1e9:.3g} GFLOP/s.",
        "",
        _reverse_mode_memory(g),
        "",
        "Device scaling (forced host devices, batch {}): ".format(r["devices"]["batch"])
        + ", ".join(f"{d}: {_med(v)} steps/s" for d, v in sorted(
            r["devices"]["by_devices"].items(), key=lambda kv: int(kv[0]))) + ".",
        "",
        *_variants(r),
        "Unroll (batch {}): ".format(r["unroll"]["batch"]) + ", ".join(
            f"{u}: {_med(v)}" for u, v in r["unroll"]["by_unroll"].items()) + " steps/s.",
        "",
        "Lane width (batch {}; None = one wide vmap): ".format(r["lanes"]["batch"]) + ", ".join(
            f"{u}: {_med(v)}" for u, v in r["lanes"]["by_lane"].items()) + " steps/s.",
        "",
        ("Full-horizon gradient, {batch} runs x {steps} steps ({horizon_s:g} s), segment "
         "checkpointing: {gib:.2f} GiB (XLA memory analysis of the compiled gradient).".format(
             gib=g["full_horizon_memory"]["total_gib"], **g["full_horizon_memory"])
         if g.get("full_horizon_memory") else "Full-horizon gradient memory: not measured "
         "in this run (grad_memory_steps = 0)."),
        "",
        "Latency: one jitted closed-loop step called from Python at batch 1 "
        f"{_mmm(r['latency']['step_call_us'])} us; inside the scan "
        f"{_mmm(r['latency']['in_scan_step_us'])} us per step; a single landing runs "
        f"{_mmm(r['latency']['simulated_s_per_wall_s'])} simulated s per wall s.",
    ]
    return "\n".join(lines) + "\n"


def _variants(r: dict) -> list[str]:
    """Loop variants (continuous / digital, paper / runway-robust) and their paired ratios."""
    v = r.get("variants")
    if not v:
        return []
    names = list(v["results"])
    batches = sorted({int(b) for d in v["results"].values() for b in d})
    lines = [f"Loop variants ({v['steps']} steps per run, steps/s, median):", "",
             "| batch | " + " | ".join(names) + " | " + " | ".join(v["ratios"]) + " |",
             "|---" * (1 + len(names) + len(v["ratios"])) + "|"]
    for b in batches:
        cells = [_med(v["results"][n].get(str(b), v["results"][n].get(b))) for n in names]
        ratios = [_mmm(v["ratios"][k].get(str(b), v["ratios"][k].get(b))) for k in v["ratios"]]
        lines.append(f"| {b} | " + " | ".join(cells) + " | " + " | ".join(ratios) + " |")
    return lines + [""]


def main() -> None:
    r = json.load(open(sys.argv[1]))
    text = markdown(r)
    if len(sys.argv) > 2:
        open(sys.argv[2], "w").write(text)
    print(text)


if __name__ == "__main__":
    main()
