"""Test-wide settings: float64 JAX, implicit rank promotion an error, a deterministic hypothesis profile.

Unexpected warnings are errors too (pyproject.toml: filterwarnings), so a deprecation or a numerical warning
fails the test that raised it instead of scrolling by.
"""

import jax
from hypothesis import settings

jax.config.update("jax_enable_x64", True)
# (N, 3) + (3,) must be written (N, 3) + (1, 3): an implicit broadcast between ranks hides shape mistakes.
jax.config.update("jax_numpy_rank_promotion", "raise")

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True, print_blob=True)
settings.load_profile("ci")
