"""On-line estimation of the tyre-runway friction from what the aircraft measures."""
from eabs_jax.estimation.friction import (FRICTION_BANDWIDTH, SCALE_RATE, FrictionEstimate,
                                          brake_friction, curve_elasticity, curve_is_flat,
                                          friction_estimate_init, friction_estimate_rhs,
                                          friction_value, scale_learning_rate, torque_friction,
                                          where_level)
from eabs_jax.estimation.momentum import (TRUST_GAIN, MomentumEstimate, momentum_init,
                                          momentum_ratio, momentum_rhs, momentum_wheel_speed)
from eabs_jax.estimation.slip_search import (SlipSearch, elasticity_estimate,
                                             searched_slip, slip_search_init, slip_search_update,
                                             wheel_torque_friction)

__all__ = ["FRICTION_BANDWIDTH", "FrictionEstimate", "SCALE_RATE", "brake_friction",
           "friction_value", "friction_estimate_init",
           "friction_estimate_rhs", "scale_learning_rate", "curve_is_flat", "TRUST_GAIN",
           "MomentumEstimate",
           "momentum_init", "momentum_ratio", "momentum_rhs", "momentum_wheel_speed",
           "torque_friction", "SlipSearch", "curve_elasticity", "elasticity_estimate",
           "searched_slip", "slip_search_init", "slip_search_update", "wheel_torque_friction",
           "where_level"]
