"""LMI synthesis of the observer and controller gains (Theorems 1-4), numpy + cvxpy."""
from synthesis.design import DESIGNS, FA_UPDATES, DesignResult, design_gains
from synthesis.artifact import load_gains, save_gains
from synthesis.errors import SynthesisError

__all__ = ["DESIGNS", "DesignResult", "FA_UPDATES", "SynthesisError", "design_gains", "load_gains",
           "save_gains"]
