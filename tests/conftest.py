"""Test configuration: float64 everywhere (switched on here, never at library import)."""
import jax

jax.config.update("jax_enable_x64", True)
