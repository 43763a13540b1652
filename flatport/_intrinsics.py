"""Pinhole intrinsics K: normalised image coordinates <-> pixels.

Convention (OpenCV): K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]], fx, fy > 0 in pixels, skew s allowed;
pixel coordinates (u, v) with u to the right, v down and the centre of the top-left pixel at (0, 0).
    u = fx x + s y + cx,    v = fy y + cy.
Note that cv2.projectPoints ignores K[0, 1] (skew); opencv_adapter refuses a skewed K for that reason.
"""

import jax
import jax.numpy as jnp
import numpy as np

from . import _config  # noqa: F401


def _check_points(a, name: str):
    """(..., 2) real array -> float64 jnp array; ValueError naming `name` otherwise."""
    a = jnp.asarray(a)
    if a.ndim < 1 or a.shape[-1] != 2:
        raise ValueError(f"`{name}` must have shape (N, 2); got {a.shape}.")
    if not (jnp.issubdtype(a.dtype, jnp.floating) or jnp.issubdtype(a.dtype, jnp.integer)):
        raise ValueError(f"`{name}` must be a real (float) array; got dtype {a.dtype}.")
    return a.astype(jnp.float64)


def validate_K(K) -> jax.Array:
    """Check a 3x3 intrinsic matrix and return it as a float64 jnp array of shape (3, 3).

    Structural checks always run; value checks (finite, fx > 0, fy > 0, K[1, 0] = 0, last row
    (0, 0, 1)) run whenever K is concrete, i.e. not inside jit/vmap/grad tracing.
    """
    if isinstance(K, jax.core.Tracer):
        if K.shape != (3, 3):
            raise ValueError(f"`K` must have shape (3, 3); got {K.shape}.")
        return K.astype(jnp.float64)
    k = np.asarray(K)
    if k.shape != (3, 3):
        raise ValueError(f"`K` must have shape (3, 3); got {k.shape}.")
    if not (np.issubdtype(k.dtype, np.floating) or np.issubdtype(k.dtype, np.integer)):
        raise ValueError(f"`K` must be a real (float) array; got dtype {k.dtype}.")
    k = k.astype(np.float64)
    if not np.all(np.isfinite(k)):
        raise ValueError("`K` must be finite.")
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise ValueError(f"`K` needs fx = K[0,0] > 0 and fy = K[1,1] > 0; got {k[0, 0]}, {k[1, 1]}.")
    if k[1, 0] != 0 or np.any(k[2] != (0.0, 0.0, 1.0)):
        raise ValueError(
            "`K` must be upper triangular with last row (0, 0, 1); got rows "
            f"{k[1].tolist()}, {k[2].tolist()}."
        )
    return jnp.asarray(k)


def apply_K(K, xy) -> jax.Array:
    """Normalised image coordinates xy (N, 2) -> pixels uv (N, 2), OpenCV pixel convention."""
    K = validate_K(K)
    xy = _check_points(xy, "xy")
    x, y = xy[..., 0], xy[..., 1]
    u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    v = K[1, 1] * y + K[1, 2]
    return jnp.stack([u, v], axis=-1)


def apply_K_inverse(K, uv) -> jax.Array:
    """Pixels uv (N, 2) -> normalised image coordinates xy (N, 2); exact inverse of apply_K."""
    K = validate_K(K)
    uv = _check_points(uv, "uv")
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return jnp.stack([x, y], axis=-1)
