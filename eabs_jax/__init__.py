"""eabs-jax: differentiable simulator for aircraft electric anti-skid braking (EABS) with T-S
fuzzy fault isolation, estimation and fault-tolerant control.

float64 is not switched on here: call ``jax.config.update("jax_enable_x64", True)`` in your
entry point (the ``eabs`` command and the tests do).
"""
from eabs_jax.integrate import OpenLoopTrace, euler_step, rk4_step
from eabs_jax.open_loop import simulate_open_loop, stopping_metrics
from eabs_jax.params import PARAMETER_TABLE, Params, make_params, validate_params
from eabs_jax.plant import (aero_drag, aero_lift, clamp_force, gear_loads, initial_state,
                            plant_rhs, project_state, residual_thrust, saturate_current,
                            wheel_acceleration, wheel_slip)
from eabs_jax.tyre import (RUNWAY_PRESETS, MagicFormula, TyreCurve, as_tyre_curve, burckhardt,
                           friction_coefficient, magic_formula, peak_slip, secant_stiffness)
from eabs_jax import ts

__all__ = [
    "MagicFormula", "OpenLoopTrace", "PARAMETER_TABLE", "Params", "RUNWAY_PRESETS", "TyreCurve",
    "aero_drag", "aero_lift", "as_tyre_curve", "burckhardt", "clamp_force", "euler_step",
    "friction_coefficient", "gear_loads", "initial_state", "magic_formula", "make_params",
    "peak_slip", "plant_rhs", "project_state", "residual_thrust", "rk4_step",
    "saturate_current", "secant_stiffness", "simulate_open_loop", "stopping_metrics", "ts",
    "validate_params", "wheel_acceleration", "wheel_slip",
]
