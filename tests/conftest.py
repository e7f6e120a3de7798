"""Test configuration: float64 everywhere (the entry point switches it on)."""
import jax

jax.config.update("jax_enable_x64", True)
