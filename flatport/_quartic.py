"""The refrax quartic of Glaeser & Schröcker, eq. (5), in the paper's own 2D frame.

Frame: eye E = (e, 0), refracting line x = 0, point S = (s_x, s_y); r = c_1/c_2 is the ratio of the
point's medium to the eye's (r ≈ 1.333 for an eye in air looking into water). The refrax is (0, y).
"""

import jax.numpy as jnp
from jax import Array

from . import _checks as checks
from . import _config  # noqa: F401
from ._typing import ArrayLike, Float, Real


def refrax_quartic(
    e: Real[ArrayLike, "*#B"],
    r: Real[ArrayLike, "*#B"],
    sx: Real[ArrayLike, "*#B"],
    sy: Real[ArrayLike, "*#B"],
) -> Float[Array, "*#B 5"]:
    """Coefficients (c4, c3, c2, c1, c0) of eq. (5), highest degree first, stacked on a last axis.

    f(y) = N y^4 - 2 N s_y y^3 + (N s_y^2 + s_x^2/r^2 - e^2) y^2 + 2 e^2 s_y y - e^2 s_y^2,
    N = 1/r^2 - 1 (written (1 - r)(1 + r)/r^2 so it keeps its digits as r -> 1).

    Args broadcast against each other. Returns an array of shape (*broadcast, 5).
    """
    args = [checks.real(a, n) for n, a in zip(("e", "r", "sx", "sy"), (e, r, sx, sy), strict=True)]
    try:
        e, r, sx, sy = jnp.broadcast_arrays(*args)
    except ValueError:
        shapes = ", ".join(f"{n}{a.shape}" for n, a in zip(("e", "r", "sx", "sy"), args, strict=True))
        raise ValueError(f"e, r, sx, sy must broadcast together; got {shapes}") from None
    n = (1.0 - r) * (1.0 + r) / (r * r)
    e2 = e * e
    c4 = n
    c3 = -2.0 * n * sy
    c2 = n * sy * sy + (sx / r) ** 2 - e2
    c1 = 2.0 * e2 * sy
    c0 = -e2 * sy * sy
    return jnp.stack([c4, c3, c2, c1, c0], axis=-1)
