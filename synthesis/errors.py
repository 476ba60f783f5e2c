"""The one exception synthesis raises (a ``ValueError``, so ``eabs`` turns it into exit 2)."""
from __future__ import annotations


class SynthesisError(ValueError):
    """An LMI design failed: infeasible request, solver failure or failed certificate.

    The message always names the theorem and the reason (and, for certificates, the vertex
    and block).
    """

    def __init__(self, theorem: str, reason: str, outcome: str = "failed", details=None):
        self.theorem = theorem
        self.reason = reason
        self.outcome = outcome          # Theorem 4: "infeasible" or "unsolved"
        self.details = details          # Theorem 4: the grid table
        super().__init__(f"{theorem}: {reason}")
