"""Gradient-based tuning through the simulation (issue 6): smooth detection surrogates,
exact metrics beside them, and optax loops over thresholds, window and LMI scalars."""
from eabs_jax.tuning.losses import (LossWeights, StudyTerms, SurrogateConfig, exact_terms,
                                    study_loss, surrogate_terms)
from eabs_jax.tuning.optimize import (TuneParams, batch_traces, make_objective, sample_scenarios,
                                      stack_scenarios, tune_evaluation)

__all__ = ["LossWeights", "StudyTerms", "SurrogateConfig", "TuneParams", "batch_traces",
           "exact_terms", "make_objective", "sample_scenarios", "stack_scenarios", "study_loss",
           "surrogate_terms", "tune_evaluation"]
