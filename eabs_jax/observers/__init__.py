"""Fault isolation and estimation observers with unmatched premises (section III)."""
from eabs_jax.observers.descriptor import descriptor_output, lift_off_drift, output_residual
from eabs_jax.observers.observer1 import observer1_init, observer1_rhs
from eabs_jax.observers.observer2 import observer2_init, observer2_rhs

__all__ = ["descriptor_output", "lift_off_drift", "observer1_init", "observer1_rhs",
           "observer2_init", "observer2_rhs", "output_residual"]
