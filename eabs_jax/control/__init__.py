"""Fault-tolerant tracking control (section IV) and its reference generator."""
from eabs_jax.control.ftc import control_law, feedforward
from eabs_jax.control.reference import (ReferenceFilter, clamp_force_target, reference_filter_init,
                                        reference_filter_rhs, reference_state, slip_for_friction,
                                        target_slip)

__all__ = ["ReferenceFilter", "clamp_force_target", "control_law", "feedforward",
           "reference_filter_init", "reference_filter_rhs", "reference_state",
           "slip_for_friction", "target_slip"]
