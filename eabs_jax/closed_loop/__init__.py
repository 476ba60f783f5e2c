"""The closed loop: plant + Observers 1-2 + fault-tolerant controller + residual evaluation."""
from eabs_jax.closed_loop.config import (REFERENCES, ROBUST_LOOP, LoopConfig, Scenario,
                                         make_scenario, paper_scenarios)
from eabs_jax.closed_loop.designs import (DEFAULT_LOOP, LOOP_DESIGNS, LoopDesign,
                                          design_loop, design_params, design_polytope, loop_design)
from eabs_jax.closed_loop.metrics import STATUS_NAMES, RunMetrics
from eabs_jax.closed_loop.simulate import (SimResult, check_gains, default_evaluation, simulate,
                                           simulate_jit)
from eabs_jax.closed_loop.step import LoopState, StepSignals
from eabs_jax.closed_loop.thresholds import (THRESHOLD_MODES, fault_free_peaks,
                                             thresholds_from_peaks)

__all__ = ["DEFAULT_LOOP", "LOOP_DESIGNS", "LoopConfig", "LoopDesign", "LoopState",
           "REFERENCES", "ROBUST_LOOP", "RunMetrics", "STATUS_NAMES", "Scenario", "SimResult",
           "StepSignals", "THRESHOLD_MODES", "check_gains",
           "default_evaluation", "design_loop", "design_params", "design_polytope",
           "fault_free_peaks", "loop_design", "make_scenario", "paper_scenarios",
           "simulate", "simulate_jit", "thresholds_from_peaks"]
