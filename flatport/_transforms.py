"""Rigid transforms. Names say target-from-source: `cam_from_board` maps board-frame points to the camera frame.

Rotation vectors are OpenCV's Rodrigues vectors (axis * angle, radians), so rvec/tvec from cv2 plug straight in:
points_in_camera = R(rvec) @ points_in_board + tvec.
"""

import jax.numpy as jnp
import numpy as np
from jax import Array

from . import _checks as checks
from . import _config  # noqa: F401
from ._typing import ArrayLike, Float, Real, Vector3

# Beyond this angle [rad] float64 keeps no digit of the angle modulo 2 pi (and |rvec|^2 overflows at 1e154).
MAX_ANGLE = 1e12


def _rotations(rvec, xp):
    """(..., 3, 3) rotations of Rodrigues vectors (..., 3) in the array library xp (numpy or jax.numpy)."""
    th2 = xp.sum(rvec * rvec, axis=-1)[..., None, None]
    small = th2 < 1e-12
    th2_safe = xp.where(small, 1.0, th2)
    th = xp.sqrt(th2_safe)
    # sin(t)/t and (1 - cos(t))/t^2 by their Taylor series near 0, where the closed forms divide 0 by 0.
    a = xp.where(small, 1.0 - th2 / 6.0, xp.sin(th) / th)
    b = xp.where(small, 0.5 - th2 / 24.0, (1.0 - xp.cos(th)) / th2_safe)
    x, y, z = rvec[..., 0], rvec[..., 1], rvec[..., 2]
    o = xp.zeros_like(x)
    W = xp.stack([xp.stack([o, -z, y], -1), xp.stack([z, o, -x], -1), xp.stack([-y, x, o], -1)], -2)
    return xp.eye(3) + a * W + b * (W @ W)


def _rvecs(R, xp):
    """(..., 3) Rodrigues vectors of rotations (..., 3, 3) in xp (angle in [0, pi])."""
    w = xp.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = 0.5 * xp.sqrt(xp.sum(w * w, axis=-1))
    c = xp.clip(0.5 * (xp.trace(R, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    th = xp.arctan2(s, c)
    # Near pi the antisymmetric part vanishes: take the axis from the symmetric part instead.
    near_pi = c < -0.99
    B = 0.5 * (R + xp.swapaxes(R, -1, -2)) - c[..., None, None] * xp.eye(3)
    k = xp.argmax(xp.diagonal(B, axis1=-2, axis2=-1), axis=-1)
    row = xp.take_along_axis(B, k[..., None, None], axis=-2)[..., 0, :]
    axis_pi = row / xp.sqrt(xp.maximum(xp.take_along_axis(row, k[..., None], axis=-1), 1e-300))
    axis_pi = axis_pi * xp.where(xp.sum(axis_pi * w, axis=-1) < 0, -1.0, 1.0)[..., None]
    big = s > 1e-12
    scale = xp.where(big, th / xp.where(big, 2.0 * s, 1.0), 0.5 + th * th / 12.0)
    norm_pi = xp.sqrt(xp.sum(axis_pi * axis_pi, axis=-1))[..., None]
    unit_pi = axis_pi / xp.where(norm_pi > 0, norm_pi, 1.0)
    return xp.where(near_pi[..., None], th[..., None] * unit_pi, scale[..., None] * w)


def rotation_from_rvec(rvec: Real[ArrayLike, "3"]) -> Float[Array, "3 3"]:
    """(3, 3) rotation matrix of a Rodrigues vector (3,); smooth (finite derivatives) at rvec = 0."""
    rvec = checks.vector(rvec, "rvec", 3, "a Rodrigues vector: axis times angle in radians")
    angle = checks.concrete_values(jnp.linalg.norm(rvec))
    if angle is not None and angle > MAX_ANGLE:
        raise ValueError(
            f"rvec's angle |rvec| = {float(angle):.3g} rad has no digits left; reduce it modulo 2 pi"
        )
    return _rotations(rvec, jnp)


def rvec_from_rotation(R: Real[ArrayLike, "3 3"]) -> Float[Array, "3"]:
    """Rodrigues vector (3,) of a rotation matrix (3, 3) (inverse of `rotation_from_rvec`, angle in [0, pi])."""
    R = checks.rotation(R, "R", "a (3, 3) rotation matrix")
    return _rvecs(R, jnp)


def rotations_from_rvecs(rvecs: Real[ArrayLike, "K 3"] | Real[ArrayLike, "3"]) -> Float[np.ndarray, "K 3 3"]:
    """(k, 3, 3) rotations of (k, 3) Rodrigues vectors: `rotation_from_rvec`'s formula on the host (numpy,
    no JAX dispatch or compilation; for start values and one-off conversions)."""
    rvecs = checks.real_numpy(rvecs, "rvecs")
    if rvecs.ndim > 2 or rvecs.shape[-1:] != (3,):
        raise ValueError(f"rvecs must have shape (k, 3) (or one (3,) vector), got {rvecs.shape}")
    rvecs = rvecs.reshape(-1, 3)
    if np.any(np.sum(rvecs * rvecs, axis=1) > MAX_ANGLE**2):
        raise ValueError(
            f"rvecs: an angle above {MAX_ANGLE:.0e} rad has no digits left; reduce it modulo 2 pi"
        )
    return _rotations(rvecs, np)


def rvecs_from_rotations(Rs: Real[ArrayLike, "K 3 3"] | Real[ArrayLike, "3 3"]) -> Float[np.ndarray, "K 3"]:
    """(k, 3) Rodrigues vectors of (k, 3, 3) rotations: `rvec_from_rotation`'s formula on the host (numpy)."""
    Rs = checks.real_numpy(Rs, "Rs")
    if Rs.ndim not in (2, 3) or Rs.shape[-2:] != (3, 3):
        raise ValueError(f"Rs must have shape (k, 3, 3) (or one (3, 3) matrix), got {Rs.shape}")
    return _rvecs(Rs.reshape(-1, 3, 3), np)


def transform_points(
    R: Real[ArrayLike, "3 3"], t: Vector3, points: Real[ArrayLike, "N 3"]
) -> Float[Array, "N 3"]:
    """R @ p + t for each row of points (N, 3); R a rotation (3, 3), t (3,)."""
    R = checks.rotation(R, "R", "a (3, 3) rotation matrix")
    t = checks.vector(t, "t", 3, "the translation, metres")
    return checks.points(points, "points") @ R.T + t[None, :]  # (rank promotion explicit)


def invert_transform(R: Real[ArrayLike, "3 3"], t: Vector3) -> tuple[Float[Array, "3 3"], Float[Array, "3"]]:
    """(R^T, -R^T t): the inverse of x' = R x + t."""
    R = checks.rotation(R, "R", "a (3, 3) rotation matrix")
    t = checks.vector(t, "t", 3, "the translation, metres")
    return R.T, -R.T @ t
