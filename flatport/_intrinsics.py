"""Pinhole intrinsics K: normalised image coordinates <-> pixels.

Convention (OpenCV): K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]], fx, fy > 0 in pixels, skew s allowed;
pixel coordinates (u, v) with u to the right, v down and the centre of the top-left pixel at (0, 0).
    u = fx x + s y + cx,    v = fy y + cy.
Note that cv2.projectPoints ignores K[0, 1] (skew); opencv_adapter refuses a skewed K for that reason.
"""

import jax.numpy as jnp
import numpy as np
from jax import Array

from . import _checks as checks
from . import _config  # noqa: F401
from ._typing import ArrayLike, Float, Real


def validate_K(K: Real[ArrayLike, "3 3"]) -> Float[Array, "3 3"]:
    """Check a 3x3 intrinsic matrix and return it as a float64 jnp array of shape (3, 3).

    Structural checks always run; value checks (finite, fx > 0, fy > 0, K[1, 0] = 0, last row
    (0, 0, 1)) run whenever K is concrete, i.e. not inside jit/vmap/grad tracing.
    """
    K = checks.real(K, "K")
    checks.shape_of(K, "K", (3, 3), "K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] in pixels")
    k = checks.concrete_values(K)
    if k is None:
        return K
    if not np.all(np.isfinite(k)):
        raise ValueError(f"K must be finite, got {k.tolist()}")
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise ValueError(f"K needs fx = K[0,0] > 0 and fy = K[1,1] > 0 (pixels); got {k[0, 0]}, {k[1, 1]}")
    if k[1, 0] != 0 or np.any(k[2] != (0.0, 0.0, 1.0)):
        raise ValueError(
            f"K must be upper triangular with last row (0, 0, 1); got rows {k[1].tolist()}, {k[2].tolist()}"
        )
    return K


def apply_K(K: Real[ArrayLike, "3 3"], xy: Real[ArrayLike, "N 2"]) -> Float[Array, "N 2"]:
    """Normalised image coordinates xy (N, 2) -> pixels uv (N, 2), OpenCV pixel convention."""
    K = validate_K(K)
    xy = checks.points(xy, "xy", 2)
    x, y = xy[..., 0], xy[..., 1]
    u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    v = K[1, 1] * y + K[1, 2]
    return jnp.stack([u, v], axis=-1)


def apply_K_inverse(K: Real[ArrayLike, "3 3"], uv: Real[ArrayLike, "N 2"]) -> Float[Array, "N 2"]:
    """Pixels uv (N, 2) -> normalised image coordinates xy (N, 2); exact inverse of apply_K."""
    K = validate_K(K)
    uv = checks.points(uv, "uv", 2)
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return jnp.stack([x, y], axis=-1)
