"""Solver driver: Clarabel first, SCS as the automatic fallback when Clarabel is inaccurate."""
from __future__ import annotations

import time
from dataclasses import dataclass

import cvxpy as cp

from synthesis.errors import SynthesisError

_OK = ("optimal",)
_INACCURATE = ("optimal_inaccurate", "infeasible_inaccurate", "unbounded_inaccurate")
_INFEASIBLE = ("infeasible", "infeasible_inaccurate")


@dataclass
class SolveInfo:
    """Status, solver used, wall time (s), objective value and the attempts made."""

    status: str
    solver: str
    time_s: float
    value: float | None
    attempts: list


def solve(problem: cp.Problem, theorem: str, scs_eps: float = 1e-9, raise_on_fail: bool = True,
          verbose: bool = False, fallback: bool = True) -> SolveInfo:
    """Solve with Clarabel; on an inaccurate status or a solver error retry with SCS.

    Raises ``SynthesisError`` naming the theorem if no solver returns a point (infeasible: the
    status comes from the solver's infeasibility certificate, a dual ray).  An
    ``optimal_inaccurate`` point is returned: the independent certificate decides.
    """
    attempts = []
    t0 = time.perf_counter()
    for name, kwargs in (("CLARABEL", {}), ("SCS", {"eps_abs": scs_eps, "eps_rel": scs_eps,
                                                      "max_iters": 20000})):
        try:
            problem.solve(solver=name, verbose=verbose, **kwargs)
            status = problem.status
        except cp.error.SolverError as err:
            status = f"solver_error ({err})"
        attempts.append((name, status))
        if status in _OK or status == "infeasible" or not fallback:
            break
    elapsed = time.perf_counter() - t0
    status = attempts[-1][1]
    info = SolveInfo(status, attempts[-1][0], elapsed,
                     None if problem.value is None else float(problem.value), attempts)
    if raise_on_fail and status not in _OK + ("optimal_inaccurate",):
        if status in _INFEASIBLE:
            raise SynthesisError(theorem, f"LMIs infeasible (solver certificate: {attempts})")
        raise SynthesisError(theorem, f"solver did not reach an optimal point: {attempts}")
    return info
