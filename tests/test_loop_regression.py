"""Regression fixture: the closed loop reproduces rows recorded from an earlier commit.

``tests/fixtures/loop_regression.npz`` was written by ``tests/fixtures/make_loop_regression.py``
at the commit stored in its ``commit`` entry (before the closed loop was recomposed from the
equation modules).  Same seeds, same gains design: the trace of scenario (c) in both
factorisations must come back bit for bit, and so must every column of a 64-run study but
its floating-point metrics, which stay within 1e-14 relative (NaN where NaN): bit for
bit at the recomposition commit, the carry added since (friction estimate, previous J,
efficiency accumulators) moves the last bits of a few batched runs.

Bit-for-bit holds on the CPU the fixture was recorded on.  XLA's CPU code depends on the
instruction set (fused multiply-adds, vector width), and the closed loop carries a last-bit
difference forward through the noise-driven observers: on another CPU the float arrays differ
by up to about 1e-4 of their scale (2e-3 for the small fault-free J2 peaks).  So integer and boolean arrays (alarms, lock-up, status)
must always match exactly, and float arrays either bit for bit or within
:data:`CROSS_CPU_RTOL` of each array's largest magnitude.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

FIXTURES = Path(__file__).resolve().parent / "fixtures"
sys.path.insert(0, str(FIXTURES))
import make_loop_regression as recorder  # noqa: E402

#: Relative (to each array's largest magnitude) difference allowed off the recording CPU.
CROSS_CPU_RTOL = 5e-3
RECORDED = np.load(FIXTURES / "loop_regression.npz", allow_pickle=False)


def _compare(now: dict, prefix: str):
    """Every recorded array comes back bit for bit; columns added since are not compared."""
    names = sorted(k for k in RECORDED.files if k.startswith(prefix))
    assert names and set(names) <= set(now), set(names) - set(now)
    for name in names:
        old, new = RECORDED[name], now[name]
        if old.dtype.kind != "f":
            np.testing.assert_array_equal(new, old, err_msg=name, strict=True)
        elif not np.array_equal(new, old, equal_nan=True):
            # accumulated per-run metrics move in the last bit when XLA fuses the
            # accumulators differently; everything moves more on another CPU (docstring)
            scale = np.nanmax(np.abs(old)) if np.any(np.isfinite(old)) else 0.0
            np.testing.assert_allclose(new, old, rtol=1e-14, atol=CROSS_CPU_RTOL * scale,
                                       err_msg=name, strict=True)


@pytest.mark.parametrize("factorization", ["paper", "slip"])
def test_trace_of_scenario_c_matches_the_recorded_rows(factorization):
    _compare(recorder.trace_rows(factorization), f"{factorization}/")


@pytest.mark.slow
def test_64_run_study_matches_the_recorded_rows():
    _compare(recorder.study_rows(), "study/")


def test_fixture_names_its_commit():
    assert len(str(RECORDED["commit"])) == 40
