"""Rigid transforms. Names say target-from-source: `cam_from_board` maps board-frame points to the camera frame.

Rotation vectors are OpenCV's Rodrigues vectors (axis * angle, radians), so rvec/tvec from cv2 plug straight in:
points_in_camera = R(rvec) @ points_in_board + tvec.
"""

import jax.numpy as jnp

from . import _checks as checks
from . import _config  # noqa: F401

# Beyond this angle [rad] float64 keeps no digit of the angle modulo 2 pi (and |rvec|^2 overflows at 1e154).
MAX_ANGLE = 1e12


def rotation_from_rvec(rvec):
    """(3, 3) rotation matrix of a Rodrigues vector (3,); smooth (finite derivatives) at rvec = 0."""
    rvec = checks.vector(rvec, "rvec", 3, "a Rodrigues vector: axis times angle in radians")
    angle = checks.concrete_values(jnp.linalg.norm(rvec))
    if angle is not None and angle > MAX_ANGLE:
        raise ValueError(
            f"rvec's angle |rvec| = {float(angle):.3g} rad has no digits left; reduce it modulo 2 pi"
        )
    th2 = rvec @ rvec
    small = th2 < 1e-12
    th2_safe = jnp.where(small, 1.0, th2)
    th = jnp.sqrt(th2_safe)
    # sin(t)/t and (1 - cos(t))/t^2 by their Taylor series near 0, where the closed forms divide 0 by 0.
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / th2_safe)
    x, y, z = rvec
    W = jnp.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return jnp.eye(3) + a * W + b * (W @ W)


def rvec_from_rotation(R):
    """Rodrigues vector (3,) of a rotation matrix (3, 3) (inverse of `rotation_from_rvec`, angle in [0, pi])."""
    R = checks.rotation(R, "R", "a (3, 3) rotation matrix")
    w = jnp.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = 0.5 * jnp.linalg.norm(w)
    c = jnp.clip(0.5 * (jnp.trace(R) - 1.0), -1.0, 1.0)
    th = jnp.arctan2(s, c)
    # Near pi the antisymmetric part vanishes: take the axis from the symmetric part instead.
    near_pi = c < -0.99
    B = 0.5 * (R + R.T) - c * jnp.eye(3)
    k = jnp.argmax(jnp.diag(B))
    axis_pi = B[k] / jnp.sqrt(jnp.maximum(B[k, k], 1e-300))
    axis_pi = axis_pi * jnp.where(axis_pi @ w < 0, -1.0, 1.0)
    scale = jnp.where(s > 1e-12, th / jnp.where(s > 1e-12, 2.0 * s, 1.0), 0.5 + th * th / 12.0)
    return jnp.where(near_pi, th * axis_pi / jnp.linalg.norm(axis_pi), scale * w)


def transform_points(R, t, points):
    """R @ p + t for each row of points (N, 3); R a rotation (3, 3), t (3,)."""
    R = checks.rotation(R, "R", "a (3, 3) rotation matrix")
    t = checks.vector(t, "t", 3, "the translation, metres")
    return checks.points(points, "points") @ R.T + t


def invert_transform(R, t):
    """(R^T, -R^T t): the inverse of x' = R x + t."""
    R = checks.rotation(R, "R", "a (3, 3) rotation matrix")
    t = checks.vector(t, "t", 3, "the translation, metres")
    return R.T, -R.T @ t
