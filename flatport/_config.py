"""float64 everywhere: the refrax is conditioned to ~1e-16 only in double precision."""

import jax

jax.config.update("jax_enable_x64", True)
