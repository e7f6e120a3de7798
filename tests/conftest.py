"""Test configuration: float64 everywhere (the entry point switches it on); no persistent
compilation cache, so that every test compiles what it runs (tests/test_runtime.py tests the cache)."""
import os

import jax

os.environ.setdefault("JAXVES_CACHE_DIR", "off")
jax.config.update("jax_enable_x64", True)
