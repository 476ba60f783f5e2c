"""Hostile inputs to every ``eabs`` command: each is refused before any simulation or
synthesis with exit status 2, a message naming the field or file, no traceback, and nothing
written to the output directory.

Every case runs in-process (``studies.cli.main``); one small gains file (dry preset) is
synthesised once for the module.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from studies.cli import main

STUDY = """
[study]
loop = "paper"
name = "hostile"
seed = 0
n = 8
t_final = 1.0
dt = 1e-3
window = 0.1
eval_start = 0.3
chunk_size = 4
lane_width = 4

[gains]
file = "{gains}"

[runway]
true = "dry"

[faults.sensor]
kind = "bias"
onset = 0.5
magnitude = 5.0

[thresholds]
values = [1.0, 1.0]
"""

REQUIREMENTS = """
[R2]
t_det = 0.5

[verify]
starts = 1
steps = 1
"""

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A valid gains file, study, requirements and tuning config, and hostile gains files."""
    from eabs_jax.params import make_params
    from synthesis import design_gains, save_gains

    root = tmp_path_factory.mktemp("hostile")
    params = make_params("dry")
    good = root / "dry.npz"
    save_gains(good, design_gains(params, "paper", design="theorem2", fa_update="paper",
                                  polytope=None), params)
    data = good.read_bytes()
    flipped = bytearray(data)
    for i in range(len(data) // 3, len(data) // 3 + 64):
        flipped[i] ^= 0xFF
    bad = {"flipped.npz": bytes(flipped), "truncated.npz": data[: len(data) // 2],
           "empty.npz": b"", "text.npz": b"not a zip archive at all\n"}
    for name, content in bad.items():
        (root / name).write_bytes(content)
    (root / "folder.npz").mkdir()
    with np.load(good) as archive:
        arrays = {k: archive[k] for k in archive.files}
    np.savez(root / "nometa.npz", **{k: v for k, v in arrays.items() if k != "meta"})
    np.savez(root / "metalist.npz", **{**arrays, "meta": np.asarray(json.dumps([1, 2, 3]))})
    np.savez(root / "pickled.npz", **{**arrays, "meta": np.asarray([{"a": 1}], dtype=object)})
    (root / "study.toml").write_text(STUDY.format(gains=good))
    (root / "req.toml").write_text(REQUIREMENTS)
    (root / "tune.toml").write_text((ROOT / "studies/examples/tune.toml").read_text())
    (root / "a_file").write_text("x")
    (root / "config_dir").mkdir()
    (root / "corrupt_out").mkdir()
    (root / "corrupt_out" / "study.json").write_text("{not json")
    _manifest_without_file(root)
    return root


def _manifest_without_file(root: Path) -> None:
    """``root/bad_manifest``: this study's marker and a manifest line that lacks ``file``."""
    from studies.montecarlo.driver import RunOptions, check_out_dir
    from studies.montecarlo.fingerprint import study_fingerprint
    from studies.montecarlo.study import load_study
    from studies.montecarlo.study_gains import study_gains

    study = load_study(root / "study.toml")
    out = root / "bad_manifest"
    check_out_dir(study, RunOptions(out, resume=True),
                  study_fingerprint(study, study_gains(study).hash))
    part = out / "parts" / "proc-0000-of-0001"
    part.mkdir(parents=True)
    (part / "manifest.jsonl").write_text(json.dumps({"start": 0, "stop": 4, "rows": 4}) + "\n")


def _write(base: Path, name: str, text: str) -> Path:
    path = base / "cases" / name
    path.parent.mkdir(exist_ok=True)
    path.write_text(text)
    return path


def study_edit(old: str, new: str):
    """A study file with ``old`` replaced by ``new`` (``old`` must occur)."""
    def make(base: Path, case: str) -> str:
        text = (base / "study.toml").read_text()
        assert old in text, old
        return str(_write(base, f"{case}.toml", text.replace(old, new, 1)))
    return make


def study_add(section: str, line: str):
    """A study file with ``line`` added under ``[section]`` (created when absent)."""
    def make(base: Path, case: str) -> str:
        text = (base / "study.toml").read_text()
        head = f"[{section}]\n"
        text = text.replace(head, head + line + "\n", 1) if head in text else (
            text + "\n" + head + line + "\n")
        return str(_write(base, f"{case}.toml", text))
    return make


def gains_named(name: str):
    def make(base: Path, case: str) -> str:
        return study_edit("dry.npz", name)(base, case)
    return make


def req_edit(text: str):
    def make(base: Path, case: str) -> str:
        return str(_write(base, f"{case}.req.toml", REQUIREMENTS + "\n" + text + "\n"))
    return make


def req_replace(old: str, new: str):
    def make(base: Path, case: str) -> str:
        return str(_write(base, f"{case}.req.toml", REQUIREMENTS.replace(old, new, 1)))
    return make


def tune_edit(*pairs: str):
    """The example tuning file with each ``old`` replaced by ``new`` (pairs, in order)."""
    def make(base: Path, case: str) -> str:
        text = (base / "tune.toml").read_text()
        for old, new in zip(pairs[::2], pairs[1::2]):
            assert old in text, old
            text = text.replace(old, new, 1)
        return str(_write(base, f"{case}.tune.toml", text))
    return make


def tune_landings(text: str):
    """A tuning file on the hostile study's landings (``[montecarlo] study``) plus ``text``."""
    def make(base: Path, case: str) -> str:
        head = '[montecarlo]\nstudy = "../study.toml"\n'
        return str(_write(base, f"{case}.tune.toml", text if "[montecarlo]" in text
                          else head + text + "\n"))
    return make


def fixed(relative: str):
    return lambda base, case: str(base / relative)


# (id, command, {flag: value or maker(base, case)}, extra args, text the message must contain)
CASES = [
    # --- montecarlo: command line
    ("mc-out-is-file", "montecarlo", {"--out": fixed("a_file")}, (), "--out"),
    ("mc-out-under-file", "montecarlo", {"--out": fixed("a_file/sub")}, (), "--out"),
    ("mc-out-unwritable", "montecarlo", {"--out": "/proc/eabs-hostile/out"}, (), "--out"),
    ("mc-config-folder", "montecarlo", {"--config": fixed("config_dir")}, (), "--config"),
    ("mc-config-missing", "montecarlo", {"--config": fixed("nope.toml")}, (), "--config"),
    ("mc-config-not-toml", "montecarlo", {"--config": fixed("a_file")}, (), "a_file"),
    ("mc-n-huge", "montecarlo", {}, ("--n", "4000000000"), "--n"),
    ("mc-n-zero", "montecarlo", {}, ("--n", "0"), "--n"),
    ("mc-n-negative", "montecarlo", {}, ("--n", "-5"), "--n"),
    ("mc-n-float", "montecarlo", {}, ("--n", "2.5"), "--n"),
    ("mc-memory-inf", "montecarlo", {}, ("--memory-mb", "inf"), "--memory-mb"),
    ("mc-memory-nan", "montecarlo", {}, ("--memory-mb", "nan"), "--memory-mb"),
    ("mc-memory-negative", "montecarlo", {}, ("--memory-mb", "-1"), "--memory-mb"),
    ("mc-chunk-zero", "montecarlo", {}, ("--chunk-size", "0"), "--chunk-size"),
    ("mc-merge-nothing", "montecarlo", {}, ("--merge",), "study.json"),
    ("mc-resume-corrupt-marker", "montecarlo", {"--out": fixed("corrupt_out")}, ("--resume",),
     "study.json"),
    ("mc-manifest-line-without-file", "montecarlo", {"--out": fixed("bad_manifest")},
     ("--resume",), "manifest.jsonl line 1: missing ['file']"),
    ("mc-process-alone", "montecarlo", {}, ("--process-id", "1"), "--process-id"),
    # --- montecarlo: [study]
    ("t-final-inf", "montecarlo", {"--config": study_edit("t_final = 1.0", "t_final = inf")},
     (), "[study].t_final"),
    ("dt-tiny", "montecarlo", {"--config": study_edit("dt = 1e-3", "dt = 1e-300")}, (),
     "[study].dt"),
    ("dt-negative", "montecarlo", {"--config": study_edit("dt = 1e-3", "dt = -1e-3")}, (),
     "[study].dt"),
    ("dt-unstable", "montecarlo", {"--config": study_edit("dt = 1e-3", "dt = 0.05")}, (),
     "[study].dt"),
    ("window-huge", "montecarlo", {"--config": study_edit("window = 0.1", "window = 1e9")},
     (), "[study].window"),
    ("window-over-memory", "montecarlo",
     {"--config": study_edit("dt = 1e-3", "dt = 1e-6\nmemory_mb = 0.001")}, (),
     "[study].window"),
    ("memory-mb-inf", "montecarlo", {"--config": study_add("study", "memory_mb = inf")}, (),
     "[study].memory_mb"),
    ("reference-bandwidth-negative", "montecarlo",
     {"--config": study_add("study", "reference_bandwidth = -30")}, (),
     "[study].reference_bandwidth"),
    ("seed-float", "montecarlo", {"--config": study_edit("seed = 0", "seed = 2.5")}, (),
     "[study].seed"),
    ("seed-negative", "montecarlo", {"--config": study_edit("seed = 0", "seed = -1")}, (),
     "[study].seed"),
    ("n-string", "montecarlo", {"--config": study_edit("n = 8", 'n = "8"')}, (), "[study].n"),
    ("study-loop-unknown", "montecarlo",
     {"--config": study_edit('loop = "paper"', 'loop = "fast"')}, (), "[study].loop"),
    ("study-loop-number", "montecarlo", {"--config": study_edit('loop = "paper"', 'loop = 1')},
     (), "[study].loop"),
    ("lane-width-zero", "montecarlo",
     {"--config": study_edit("lane_width = 4", "lane_width = 0")}, (),
     "[study].lane_width"),
    ("name-number", "montecarlo", {"--config": study_edit('name = "hostile"', "name = 5")}, (),
     "[study].name"),
    ("eval-start-inf", "montecarlo",
     {"--config": study_edit("eval_start = 0.3", "eval_start = inf")}, (), "[study].eval_start"),
    ("loop-ftc-string", "montecarlo", {"--config": study_add("loop", 'ftc = "yes"')}, (),
     "[loop].ftc"),
    ("loop-friction-unknown", "montecarlo", {"--config": study_add("loop", 'friction = "magic"')}, (),
     "friction"),
    ("loop-guard-string", "montecarlo", {"--config": study_add("loop", 'guard = "on"')}, (),
     "[loop].guard"),
    ("loop-guard-margin-negative", "montecarlo", {"--config": study_add("loop", 'guard_margin = -0.1')}, (),
     "[loop].guard_margin"),
    ("loop-friction-bandwidth-inf", "montecarlo", {"--config": study_add("loop", 'friction_bandwidth = inf')}, (),
     "[loop].friction_bandwidth"),
    ("loop-scale-rate-zero", "montecarlo", {"--config": study_add("loop", 'scale_rate = 0')}, (),
     "[loop].scale_rate"),
    ("loop-scale-slip-unknown", "montecarlo", {"--config": study_add("loop", 'scale_slip = "gps"')}, (),
     "scale_slip"),
    ("loop-scale-friction-unknown", "montecarlo",
     {"--config": study_add("loop", 'friction = "estimated"\nscale_friction = "gps"')}, (),
     "scale_friction"),
    ("loop-scale-friction-reported-runway", "montecarlo",
     {"--config": study_add("loop", 'scale_friction = "ground_speed"')}, (), "scale_friction"),
    ("loop-scale-friction-number", "montecarlo",
     {"--config": study_add("loop", 'friction = "estimated"\nscale_friction = 1')}, (),
     "[loop].scale_friction"),
    ("loop-scale-bandwidth-negative", "montecarlo",
     {"--config": study_add("loop", 'friction = "estimated"\nscale_friction = "ground_speed"\n'
                            'scale_bandwidth = -4.0')}, (), "[loop].scale_bandwidth"),
    ("loop-scale-bandwidth-without-ground-speed", "montecarlo",
     {"--config": study_add("loop", 'friction = "estimated"\nscale_bandwidth = 4.0')}, (),
     "scale_bandwidth"),
    ("loop-learn-gate-nan", "montecarlo", {"--config": study_add("loop", 'learn_gate = nan')}, (),
     "[loop].learn_gate"),
    ("loop-target-scale-above-one", "montecarlo", {"--config": study_add("loop", 'target_scale = 1.5')}, (),
     "target_scale"),
    ("loop-scale-tracking-string", "montecarlo",
     {"--config": study_add("loop", 'scale_tracking = "fast"')}, (), "[loop].scale_tracking"),
    ("loop-guard-slip-unknown", "montecarlo", {"--config": study_add("loop", 'guard_slip = "gps"')}, (),
     "guard_slip"),
    ("loop-guard-release-unknown", "montecarlo",
     {"--config": study_add("loop", 'guard_release = "pump"')}, (), "guard_release"),
    ("loop-ftc-sensor-unknown", "montecarlo", {"--config": study_add("loop", 'ftc_sensor = "radar"')}, (),
     "ftc_sensor"),
    ("loop-wheel-speed-bound-negative", "montecarlo",
     {"--config": study_add("loop", 'wheel_speed_bound = -1.0')}, (), "[loop].wheel_speed_bound"),
    ("loop-wheel-speed-bound-string", "montecarlo",
     {"--config": study_add("loop", 'wheel_speed_bound = "wide"')}, (), "[loop].wheel_speed_bound"),
    ("loop-controller-unknown", "montecarlo",
     {"--config": study_add("loop", 'controller = "analog"')}, (), "controller"),
    ("loop-controller-number", "montecarlo",
     {"--config": study_add("loop", 'controller = 1')}, (), "[loop].controller"),
    ("loop-precision-unknown", "montecarlo",
     {"--config": study_add("loop", 'precision = "float16"')}, (), "precision"),
    ("loop-precision-number", "montecarlo",
     {"--config": study_add("loop", 'precision = 32')}, (), "[loop].precision"),
    ("loop-plant-substeps-zero", "montecarlo",
     {"--config": study_add("loop", 'controller = "digital"\nplant_substeps = 0')}, (),
     "[loop].plant_substeps"),
    ("loop-plant-substeps-float", "montecarlo",
     {"--config": study_add("loop", 'controller = "digital"\nplant_substeps = 2.5')}, (),
     "[loop].plant_substeps"),
    ("loop-plant-substeps-continuous", "montecarlo",
     {"--config": study_add("loop", 'plant_substeps = 4')}, (), "plant_substeps"),
    ("loop-guard-hold-negative", "montecarlo",
     {"--config": study_add("loop", 'guard_hold = -0.1')}, (), "[loop].guard_hold"),
    ("loop-guard-hold-string", "montecarlo",
     {"--config": study_add("loop", 'guard_hold = "long"')}, (), "[loop].guard_hold"),
    ("loop-guard-deceleration-negative", "montecarlo",
     {"--config": study_add("loop", 'guard = true\nguard_deceleration = -150.0')}, (),
     "[loop].guard_deceleration"),
    ("loop-guard-deceleration-nan", "montecarlo",
     {"--config": study_add("loop", 'guard = true\nguard_deceleration = nan')}, (),
     "[loop].guard_deceleration"),
    ("loop-guard-deceleration-without-guard", "montecarlo",
     {"--config": study_add("loop", 'guard_deceleration = 150.0')}, (), "guard_deceleration"),
    ("loop-guard-release-force-negative", "montecarlo",
     {"--config": study_add("loop", 'guard = true\nguard_release = "reference"\n'
                                    'guard_release_force = -1.0')}, (),
     "[loop].guard_release_force"),
    ("loop-guard-release-force-with-reverse", "montecarlo",
     {"--config": study_add("loop", 'guard = true\nguard_release_force = 3000.0')}, (),
     "guard_release_force"),
    ("loop-observer-contact-string", "montecarlo",
     {"--config": study_add("loop", 'observer_contact = "on"')}, (), "[loop].observer_contact"),
    ("loop-slip-search-string", "montecarlo",
     {"--config": study_add("loop", 'friction = "estimated"\nslip_search = "yes"')}, (),
     "[loop].slip_search"),
    ("loop-slip-search-without-friction-estimate", "montecarlo",
     {"--config": study_add("loop", 'slip_search = true')}, (), "slip_search"),
    ("loop-slip-search-dither-negative", "montecarlo",
     {"--config": study_add("loop", 'friction = "estimated"\nslip_search = true\n'
                                    'slip_search_dither = -0.1')}, (),
     "[loop].slip_search_dither"),
    ("loop-slip-search-dither-nan", "montecarlo",
     {"--config": study_add("loop", 'friction = "estimated"\nslip_search = true\n'
                                    'slip_search_dither = nan')}, (),
     "[loop].slip_search_dither"),
    ("loop-slip-search-dither-too-large", "montecarlo",
     {"--config": study_add("loop", 'friction = "estimated"\nslip_search = true\n'
                                    'slip_search_dither = 0.6')}, (), "slip_search_dither"),
    ("loop-slip-search-dither-without-search", "montecarlo",
     {"--config": study_add("loop", 'friction = "estimated"\nslip_search_dither = 0.1')}, (),
     "slip_search_dither"),
    ("loop-brake-feedforward-string", "montecarlo",
     {"--config": study_add("loop", 'brake_feedforward = "yes"')}, (), "[loop].brake_feedforward"),
    ("loop-fallback-target-scale-zero", "montecarlo",
     {"--config": study_add("loop", 'fallback_target_scale = 0')}, (), "[loop].fallback_target_scale"),
    ("loop-fallback-target-scale-above-one", "montecarlo",
     {"--config": study_add("loop", 'fallback_target_scale = 1.2')}, (), "fallback_target_scale"),
    ("loop-fallback-target-scale-without-fallback", "montecarlo",
     {"--config": study_add("loop", 'friction = "estimated"\nfallback_target_scale = 0.6')}, (),
     "sensor_fallback"),
    ("loop-wheel-speed-bound-without-friction-estimate", "montecarlo",
     {"--config": study_add("loop", 'wheel_speed_bound = 6.0')}, (), "friction"),
    ("loop-sensor-fallback-string", "montecarlo",
     {"--config": study_add("loop", 'sensor_fallback = "yes"')}, (), "[loop].sensor_fallback"),
    ("loop-momentum-scheme-without-friction-estimate", "montecarlo",
     {"--config": study_add("loop", 'scheme = "momentum"')}, (), "friction"),
    ("thresholds-calibrate-on-unknown", "montecarlo",
     {"--config": study_add("thresholds", 'calibrate_on = "faulty"')}, (),
     "[thresholds].calibrate_on"),
    ("thresholds-passes-with-values", "montecarlo",
     {"--config": study_add("thresholds", "passes = 2")}, (), "[thresholds].passes"),
    ("thresholds-passes-zero", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]", 'mode = "sup"\npasses = 0')}, (),
     "[thresholds].passes"),
    ("thresholds-passes-fraction", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]", 'mode = "sup"\npasses = 1.5')}, (),
     "[thresholds].passes"),
    ("params-mu-U-negative", "montecarlo", {"--config": study_add("params", "mu_U = -1")}, (),
     "mu_U"),
    # --- montecarlo: [gains]
    ("gains-file-int", "montecarlo", {"--config": study_edit('file = "', 'file = 5\n#')}, (),
     "[gains].file"),
    ("gains-files-list", "montecarlo",
     {"--config": study_edit('file = "', 'files = { dry = [1] }\n#')}, (), "[gains].files.dry"),
    ("gains-missing", "montecarlo", {"--config": gains_named("missing.npz")}, (),
     "missing.npz"),
    ("loop-sensor-suspect-negative", "montecarlo",
     {"--config": study_add("loop", "sensor_suspect = -0.5")}, (), "[loop].sensor_suspect"),
    ("loop-sensor-suspect-one", "montecarlo",
     {"--config": study_add("loop", "sensor_suspect = 1.0")}, (), "sensor_suspect"),
    ("loop-sensor-suspect-without-deceleration-release", "montecarlo",
     {"--config": study_add("loop", "sensor_suspect = 0.5")}, (), "sensor_suspect"),
    ("loop-sensor-suspect-low-speed-negative", "montecarlo",
     {"--config": study_add("loop", "sensor_suspect_low_speed = -0.3")}, (),
     "[loop].sensor_suspect_low_speed"),
    ("loop-sensor-suspect-low-speed-above-one", "montecarlo",
     {"--config": study_add("loop", "sensor_suspect_low_speed = 1.5")}, (),
     "sensor_suspect_low_speed"),
    ("loop-sensor-suspect-low-speed-string", "montecarlo",
     {"--config": study_add("loop", 'sensor_suspect_low_speed = "0.3"')}, (),
     "[loop].sensor_suspect_low_speed"),
    ("loop-fallback-low-speed-scale-negative", "montecarlo",
     {"--config": study_add("loop", "fallback_low_speed_scale = -0.6")}, (),
     "[loop].fallback_low_speed_scale"),
    ("loop-fallback-low-speed-scale-above-target", "montecarlo",
     {"--config": study_add("loop", 'friction = "estimated"\nsensor_fallback = true\n'
                            "fallback_target_scale = 0.8\nfallback_low_speed_scale = 0.9")},
     (), "fallback_low_speed_scale"),
    ("loop-fallback-low-speed-scale-without-fallback", "montecarlo",
     {"--config": study_add("loop", "fallback_low_speed_scale = 0.6")}, (),
     "fallback_low_speed_scale"),
    ("loop-fallback-force-margin-negative", "montecarlo",
     {"--config": study_add("loop", "fallback_force_margin = -0.1")}, (),
     "[loop].fallback_force_margin"),
    ("loop-fallback-force-margin-string", "montecarlo",
     {"--config": study_add("loop", 'fallback_force_margin = "0.1"')}, (),
     "[loop].fallback_force_margin"),
    ("loop-fallback-force-margin-without-fallback", "montecarlo",
     {"--config": study_add("loop", "fallback_force_margin = 0.1")}, (),
     "fallback_force_margin"),
    ("loop-learn-elasticity-negative", "montecarlo",
     {"--config": study_add("loop", "learn_elasticity = -0.3")}, (),
     "[loop].learn_elasticity"),
    ("loop-learn-elasticity-infinite", "montecarlo",
     {"--config": study_add("loop", "learn_elasticity = inf")}, (),
     "[loop].learn_elasticity"),
    ("loop-learn-elasticity-string", "montecarlo",
     {"--config": study_add("loop", 'learn_elasticity = "0.3"')}, (),
     "[loop].learn_elasticity"),
    ("loop-learn-elasticity-without-estimated-friction", "montecarlo",
     {"--config": study_add("loop", "learn_elasticity = 0.3")}, (),
     "learn_elasticity"),
    ("gains-polytope-with-file", "montecarlo",
     {"--config": study_add("gains", "polytope = { m = [4500.0, 6500.0] }")}, (),
     "[gains].polytope"),
    ("gains-polytope-not-table", "montecarlo",
     {"--config": study_edit('file = "', 'design = "theorem3"\npolytope = 5\n#')}, (),
     "[gains].polytope"),
    ("gains-polytope-unknown-field", "montecarlo",
     {"--config": study_edit('file = "', 'design = "theorem3"\npolytope = { J_w = [1, 2] }\n#')},
     (), "[gains].polytope"),
    ("gains-polytope-inverted", "montecarlo",
     {"--config": study_edit('file = "', 'design = "theorem3"\npolytope = { m = [6500, 4500] }\n#')},
     (), "[gains].polytope.m"),
    ("gains-polytope-one-number", "montecarlo",
     {"--config": study_edit('file = "', 'design = "theorem3"\npolytope = { m = [6500] }\n#')},
     (), "[gains].polytope.m"),
    ("gains-polytope-nan", "montecarlo",
     {"--config": study_edit('file = "', 'design = "theorem3"\npolytope = { c_b = [nan, 3e7] }\n#')},
     (), "[gains].polytope.c_b"),
    ("gains-polytope-misses-sampled-mass", "montecarlo",
     {"--config": study_edit('file = "', 'design = "theorem3"\npolytope = { m = [5100, 6500] }\n#')},
     (), "[gains].polytope.m"),
    ("gains-flipped-bytes", "montecarlo", {"--config": gains_named("flipped.npz")}, (),
     "flipped.npz"),
    ("gains-truncated", "montecarlo", {"--config": gains_named("truncated.npz")}, (),
     "truncated.npz"),
    ("gains-empty", "montecarlo", {"--config": gains_named("empty.npz")}, (), "empty.npz"),
    ("gains-directory", "montecarlo", {"--config": gains_named("folder.npz")}, (),
     "folder.npz"),
    ("gains-not-zip", "montecarlo", {"--config": gains_named("text.npz")}, (), "text.npz"),
    ("gains-no-meta", "montecarlo", {"--config": gains_named("nometa.npz")}, (), "nometa.npz"),
    ("gains-meta-list", "montecarlo", {"--config": gains_named("metalist.npz")}, (),
     "metalist.npz"),
    ("gains-pickled", "montecarlo", {"--config": gains_named("pickled.npz")}, (),
     "pickled.npz"),
    # --- montecarlo: [params], [sample], [runway], [faults], [thresholds]
    ("params-list", "montecarlo", {"--config": study_add("params", "sigma_w = [1, 2]")}, (),
     "[params].sigma_w"),
    ("params-inf", "montecarlo", {"--config": study_add("params", "sigma_w = inf")}, (),
     "[params].sigma_w"),
    ("params-absurd", "montecarlo", {"--config": study_add("params", "J_w = 1e300")}, (),
     "[params].J_w"),
    ("mass-inf", "montecarlo", {"--config": study_add("sample", "mass = inf")}, (),
     "[sample].mass"),
    ("mass-uniform-inf", "montecarlo",
     {"--config": study_add("sample", 'mass = { dist = "uniform", low = 4000.0, high = inf }')},
     (), "[sample].mass"),
    ("runway-D-inf", "montecarlo", {"--config": study_add("runway", "D = inf")}, (),
     "[runway].D"),
    ("runway-E-huge", "montecarlo", {"--config": study_add("runway", "E = 1e300")}, (),
     "[runway].E"),
    ("runway-B-scale-negative", "montecarlo",
     {"--config": study_add("runway", "B_scale = -1.0")}, (), "[runway].B_scale"),
    ("fault-magnitude-inf", "montecarlo",
     {"--config": study_edit("magnitude = 5.0", "magnitude = inf")}, (),
     "[faults.sensor].magnitude"),
    ("fault-magnitude-huge", "montecarlo",
     {"--config": study_edit("magnitude = 5.0", "magnitude = 1e300")}, (),
     "[faults.sensor].magnitude"),
    ("fault-frequency-inf", "montecarlo",
     {"--config": study_edit("magnitude = 5.0", "magnitude = 5.0\nfrequency = inf")}, (),
     "[faults.sensor].frequency"),
    ("noise-scale-huge", "montecarlo", {"--config": study_add("sample", "noise_scale = 1e9")},
     (), "[sample].noise_scale"),
    ("thresholds-string", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]", 'values = [1.0, "a"]')}, (),
     "[thresholds].values"),
    ("thresholds-inf", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]", "values = [inf, 1.0]")}, (),
     "[thresholds].values"),
    ("thresholds-scalar", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]", "values = 5")}, (), "[thresholds].values"),
    ("thresholds-file-int", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]", "file = 7")}, (), "[thresholds].file"),
    ("thresholds-file-missing", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]", 'file = "nothing.json"')}, (),
     "[thresholds].file"),
    ("thresholds-margin-nan", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]", "margin = nan")}, (), "[thresholds].margin"),
    ("thresholds-mode-pair-too-short", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]", 'mode = ["sup"]')}, (), "[thresholds].mode"),
    ("thresholds-mode-pair-unknown", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]", 'mode = ["sup", "max"]')}, (),
     "[thresholds].mode[1]"),
    ("thresholds-margin-pair-below-one", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]", 'mode = "sup"\nmargin = [1.5, 0.5]')}, (),
     "[thresholds].margin"),
    ("thresholds-rate-pair-string", "montecarlo",
     {"--config": study_edit("values = [1.0, 1.0]",
                             'mode = ["quantile", "sup"]\nfalse_alarm_rate = [0.01, "x"]')}, (),
     "[thresholds].false_alarm_rate[1]"),
    # --- reproduce
    ("reproduce-dt-negative", "reproduce", {}, ("--dt=-1e-3",), "--dt"),
    ("reproduce-dt-tiny", "reproduce", {}, ("--dt", "1e-300"), "--dt"),
    ("reproduce-t-final-inf", "reproduce", {}, ("--t-final", "inf"), "--t-final"),
    ("reproduce-trace-over-memory", "reproduce", {}, ("--t-final", "100", "--dt", "1e-5"),
     "memory budget"),
    ("reproduce-seed-negative", "reproduce", {}, ("--seed", "-1"), "--seed"),
    ("reproduce-margin-nan", "reproduce", {}, ("--margin", "nan"), "--margin"),
    ("reproduce-calibration-zero", "reproduce", {}, ("--calibration-runs", "0"),
     "--calibration-runs"),
    ("reproduce-out-file", "reproduce", {"--out": fixed("a_file")}, (), "--out"),
    ("reproduce-gains-flipped", "reproduce", {"--gains": fixed("flipped.npz")}, (), "--gains"),
    ("reproduce-gains-dir", "reproduce", {"--gains": fixed("folder.npz")}, (), "--gains"),
    ("reproduce-gains-meta-list", "reproduce", {"--gains": fixed("metalist.npz")}, (),
     "--gains"),
    ("reproduce-dt-unstable", "reproduce", {"--gains": fixed("dry.npz")}, ("--dt", "0.05"),
     "--dt"),
    # --- verify
    ("verify-bound-list", "verify", {"--requirements": req_edit("[R5]\nlambda_lock = [1, 2]")},
     (), "[R5].lambda_lock"),
    ("verify-enabled-string", "verify", {"--requirements": req_edit('[R1]\nenabled = "false"')},
     (), "[R1].enabled"),
    ("verify-learning-rate-nan", "verify",
     {"--requirements": req_replace("starts = 1", "starts = 1\nlearning_rate = nan")}, (),
     "[verify].learning_rate"),
    ("verify-temperature-negative", "verify",
     {"--requirements": req_replace("starts = 1", "starts = 1\ntemperature = -1")}, (),
     "[verify].temperature"),
    ("verify-starts-float", "verify",
     {"--requirements": req_replace("starts = 1", "starts = 2.7")}, (), "[verify].starts"),
    ("verify-requirements-folder", "verify", {"--requirements": fixed("config_dir")}, (),
     "--requirements"),
    ("verify-threshold-scale-inf", "verify", {}, ("--threshold-scale", "inf"),
     "--threshold-scale"),
    ("verify-gains-scale-nan", "verify", {}, ("--gains-scale", "W1=nan"), "--gains-scale"),
    ("verify-gains-corrupt", "verify", {"--config": gains_named("truncated.npz")}, (),
     "truncated.npz"),
    ("verify-out-file", "verify", {"--out": fixed("a_file")}, (), "--out"),
    # --- tune
    ("tune-config-folder", "tune", {"--config": fixed("config_dir")}, (), "--config"),
    ("tune-out-file", "tune", {"--out": fixed("a_file")}, (), "--out"),
    ("tune-learning-rate-nan", "tune",
     {"--config": tune_edit("learning_rate = 0.05", "learning_rate = nan")}, (),
     "learning_rate"),
    ("tune-dt-tiny", "tune", {"--config": tune_edit("dt = 1e-3", "dt = 1e-300")}, (),
     "[study] dt"),
    ("tune-window-over-memory", "tune",
     {"--config": tune_edit("dt = 1e-3", "dt = 1e-6", "n_test = 64", "n_test = 6400")}, (),
     "[study] window_max"),
    ("tune-calibration-float", "tune",
     {"--config": tune_edit("calibration_runs = 16", "calibration_runs = 2.7")}, (),
     "calibration_runs"),
    ("tune-lmi-observer-unknown", "tune",
     {"--config": tune_edit("[initial]", '[lmi]\nobserver = "theorem5"\ntune = ["eps"]\n'
                                        '[initial]')}, (), "[lmi] observer"),
    ("tune-lmi-theorem4-scalar-unknown", "tune",
     {"--config": tune_edit("[initial]", '[lmi]\nobserver = "theorem4"\n'
                                        'tune = ["gamma", "vartheta1"]\n[initial]')}, (),
     "[lmi] tune"),
    ("tune-lmi-theorem4-theta1-negative", "tune",
     {"--config": tune_edit("[initial]", '[lmi]\nobserver = "theorem4"\ntune = ["theta1"]\n'
                                        'theta1 = -100.0\n[initial]')}, (), "[lmi] theta1"),
    ("tune-lmi-theorem4-eps4-nan", "tune",
     {"--config": tune_edit("[initial]", '[lmi]\nobserver = "theorem4"\ntune = ["eps"]\n'
                                        'eps4 = nan\n[initial]')}, (), "[lmi] eps4"),
    ("tune-lmi-theorem4-gamma-text", "tune",
     {"--config": tune_edit("[initial]", '[lmi]\nobserver = "theorem4"\ntune = ["gamma"]\n'
                                        'gamma = "one"\n[initial]')}, (), "[lmi] gamma"),
    ("tune-landings-study-missing", "tune",
     {"--config": tune_landings('[montecarlo]\nstudy = "nope.toml"\n')}, (),
     "[montecarlo] study"),
    ("tune-landings-study-number", "tune",
     {"--config": tune_landings("[montecarlo]\nstudy = 3\n")}, (), "[montecarlo] study"),
    ("tune-landings-study-invalid", "tune",
     {"--config": tune_landings('[montecarlo]\nstudy = "../req.toml"\n')}, (),
     "[montecarlo] study"),
    ("tune-landings-own-horizon", "tune",
     {"--config": tune_landings("[study]\nt_final = 3.0")}, (), "[study] ['t_final']"),
    ("tune-landings-initial", "tune",
     {"--config": tune_landings("[initial]\nmargin = 1.5")}, (), "[initial]"),
    ("tune-landings-lmi", "tune",
     {"--config": tune_landings('[lmi]\ntune = ["eps"]')}, (), "[lmi]"),
    ("tune-landings-n-train-over-memory", "tune",
     {"--config": tune_landings("[study]\nn_train = 10000000")}, (), "[study] n_train"),
    ("tune-landings-same-seeds", "tune",
     {"--config": tune_landings("[study]\ntrain_seed = 3\ntest_seed = 3")}, (),
     "train_seed and test_seed"),
    ("tune-landings-guard-seed", "tune",
     {"--config": tune_landings("[study]\ntrain_seed = 3\n[guard]\nfa_guard = 1.1\nseed = 3")},
     (), "[guard] seed"),
    ("tune-landings-guard-rule", "tune",
     {"--config": tune_landings('[guard]\nfa_guard = 1.1\nrule = "quantile"')}, (),
     "[guard] rule"),
    # --- synth
    ("synth-eps-nan", "synth", {}, ("--eps", "nan"), "--eps"),
    ("synth-eps-negative", "synth", {}, ("--eps", "-1"), "--eps"),
    ("synth-radius-inf", "synth", {}, ("--observer-radius", "inf"), "--observer-radius"),
    ("synth-out-directory", "synth", {"--out": fixed("folder.npz")}, (), "--out"),
    ("synth-out-unwritable", "synth", {"--out": "/proc/eabs-hostile/g.npz"}, (), "--out"),
    ("tune-out-unwritable", "tune", {"--out": "/proc/eabs-hostile"}, (), "--out"),
    ("synth-out-under-file", "synth", {"--out": fixed("a_file/g.npz")}, (), "--out"),
    # --- simulate
    ("simulate-dt-tiny", "simulate", {}, ("--open-loop", "--dt", "1e-300"), "--dt"),
    ("simulate-t-final-inf", "simulate", {}, ("--open-loop", "--t-final", "inf"), "--t-final"),
    ("simulate-mass-inf", "simulate", {}, ("--open-loop", "--mass", "inf"), "--mass"),
    ("simulate-current-nan", "simulate", {}, ("--open-loop", "--current", "nan"), "--current"),
    ("simulate-v0-negative", "simulate", {}, ("--open-loop", "--v0", "-5"), "--v0"),
    ("simulate-trace-over-memory", "simulate", {},
     ("--open-loop", "--t-final", "100", "--dt", "1e-5"), "memory budget"),
    ("simulate-out-file", "simulate", {"--out": fixed("a_file")}, ("--open-loop",), "--out"),
    ("simulate-friction-step-no-time", "simulate", {}, ("--friction-step", "0.7"),
     "--friction-step"),
    ("simulate-friction-step-nan", "simulate", {}, ("--friction-step", "nan@5"), "--friction-step"),
    ("simulate-friction-step-after-horizon", "simulate", {},
     ("--friction-step", "0.7@99"), "--friction-step"),
    ("simulate-loop-unknown", "simulate", {}, ("--loop", "fast"), "--loop"),
    ("simulate-robust-with-scheme", "simulate", {}, ("--loop", "robust", "--scheme", "paper"),
     "--scheme"),
    # --- model, bench
    ("model-mass-inf", "model", {}, ("--mass", "inf"), "--mass"),
    ("model-samples-zero", "model", {}, ("--samples", "0"), "--samples"),
    ("model-samples-huge", "model", {}, ("--samples", "1000000000"), "--samples"),
    ("bench-out-file", "bench", {"--out": fixed("a_file")}, (), "--out"),
    ("bench-sizes-list", "bench", {}, ("--sizes", "[1]"), "--sizes"),
]

#: Default flags per command (a case's own flags replace them).
DEFAULTS = {
    "montecarlo": {"--config": fixed("study.toml"), "--out": "OUT"},
    "reproduce": {"--out": "OUT"},
    "verify": {"--requirements": fixed("req.toml"), "--config": fixed("study.toml"),
               "--out": "OUT"},
    "tune": {"--config": fixed("tune.toml"), "--out": "OUT"},
    "synth": {},
    "simulate": {},
    "model": {},
    "bench": {"--out": "OUT"},
}
PREFIX = {"model": ["model", "check"], "montecarlo": ["montecarlo", "--no-progress"],
          "verify": ["verify", "--quiet"]}


def _argv(base: Path, case: str, command: str, flags: dict, extra: tuple, out: Path) -> list:
    argv = list(PREFIX.get(command, [command]))
    for flag, value in {**DEFAULTS[command], **flags}.items():
        value = str(out) if value == "OUT" else value(base, case) if callable(value) else value
        argv += [flag, value]
    return argv + list(extra)


def _snapshot(root: Path) -> set:
    return {(str(p.relative_to(root)), p.stat().st_size, p.stat().st_mtime_ns)
            for p in root.rglob("*") if p.is_file()} | {
        (str(p.relative_to(root)), "dir") for p in root.rglob("*") if p.is_dir()}


def test_table_is_large_and_distinct():
    names = [c[0] for c in CASES]
    assert len(names) == len(set(names)) and len(names) >= 60


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_hostile_input_refused(base, case, capsys, tmp_path):
    name, command, flags, extra, field = case
    out = tmp_path / "out"
    before = _snapshot(base)
    argv = _argv(base, name, command, flags, extra, out)
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse refusals
        code = exit_.code
    captured = capsys.readouterr()
    message = captured.err + captured.out
    assert code == 2, (argv, message)
    assert field in message, (field, message)
    assert "Traceback" not in message
    assert not out.exists(), f"{out} was created"
    after = {entry for entry in _snapshot(base) if not entry[0].startswith("cases")}
    assert after == {entry for entry in before if not entry[0].startswith("cases")}, \
        "an input file or directory was modified"


@pytest.mark.parametrize("variable", ["EABS_CACHE_DIR", "EABS_XLA_CACHE_DIR",
                                      "EABS_PROGRAM_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR"])
def test_cache_folder_variable_naming_a_file_refused(variable, monkeypatch, capsys, tmp_path):
    """A cache-folder environment variable that names a file is refused before any work,
    naming the variable, exit 2, nothing written."""
    not_a_folder = tmp_path / "cache.txt"
    not_a_folder.write_text("a file\n")
    monkeypatch.setenv(variable, str(not_a_folder))
    out = tmp_path / "out"
    code = main(["simulate", "--open-loop", "--t-final", "0.1", "--out", str(out)])
    message = "".join(capsys.readouterr())
    assert code == 2, message
    assert variable in message and "Traceback" not in message
    assert not out.exists() and not_a_folder.read_text() == "a file\n"
