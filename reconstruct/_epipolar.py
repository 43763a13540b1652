"""Refractive epipolar geometry: the curve in the right image along which a left pixel's match lies.

Behind flat ports the water ray of a left pixel is a straight line in the water, but the right camera sees it
through its own port, so its image is a curve, not a line (the pinhole's epipolar line). The curve is sampled
exactly: points on the left pixel's water ray at given depths z (left camera frame), projected by the right
camera's exact refractive projection.

Frames: `rig` has .left, .right (RefractiveCamera), .R, .t with x_right = R x_left + t; depths are z in the
LEFT camera frame [m]; pixels (u, v), the centre of the top-left pixel at (0, 0). A depth in front of the
ray's origin on the port, or whose point the right camera cannot see (behind its port, outside its lens'
valid range), gives a NaN row.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import flatport
from flatport._typing import AnyArray, ArrayLike, Float, Real, StereoRigLike

from ._triangulate import _check_pixels

# Default depth range of the residual [m]: from just beyond a typical port to where the curve has converged
# on its vanishing point to well below a pixel.
DEFAULT_DEPTH_RANGE = (0.2, 100.0)
DEFAULT_SAMPLES = 64
_GN_STEPS = 3


def _bucket(n):
    """Rows a batch is padded to: 4096 or the next power of two, so that each new N does not recompile (a
    compilation costs seconds, 4096 rows of the residual a few milliseconds)."""
    return max(4096, 1 << int(np.ceil(np.log2(max(n, 1)))))


def _pad(a, size):
    """Pad rows with copies of the first row (or ones when empty) up to `size`."""
    n = a.shape[0]
    if n == size:
        return a
    fill = a[:1] if n else jnp.ones((1,) + a.shape[1:], a.dtype)
    return jnp.concatenate([a, jnp.broadcast_to(fill, (size - n,) + a.shape[1:])])


def _rig_parts(rig):
    for name in ("left", "right", "R", "t"):
        if not hasattr(rig, name):
            raise ValueError(f"rig must have .left, .right, .R, .t (a calib.StereoRig); it has no .{name}")
    R, t = flatport.stereo_rig_parts(rig.left, rig.right, rig.R, rig.t)
    return rig.left, rig.right, jnp.asarray(R), jnp.asarray(t)


def _check_depth_range(depth_range):
    try:
        z0, z1 = (float(z) for z in depth_range)
    except (TypeError, ValueError):
        raise ValueError(f"depth_range must be (z_near, z_far) in metres, got {depth_range!r}") from None
    if not (np.isfinite(z0) and np.isfinite(z1) and 0 < z0 < z1):
        raise ValueError(f"depth_range must satisfy 0 < z_near < z_far (finite, metres), got {depth_range!r}")
    return z0, z1


def _point_at_depth(o, d, z):
    """Points on rays o + lam d (N, 3) at left-frame depth z (N, ...) and validity (lam >= 0, d_z > 0)."""
    dz = d[..., 2]
    ok = dz > 0
    lam = (z - o[..., 2, None]) / jnp.where(ok, dz, 1.0)[..., None]
    ok = ok[..., None] & (lam >= 0)
    return o[..., None, :] + lam[..., None] * d[..., None, :], ok


def _curve(left, right, R, t, uv, z):
    """(N, D, 2) right pixels of the left pixels' rays at depths z (N, D); NaN rows where invalid."""
    o, d, ok = left.backproject_with_mask(uv)
    X, okx = _point_at_depth(o, d, z)
    n, m = z.shape
    Xr = X.reshape(-1, 3) @ R.T + t[None, :]
    px, okp = right.project_with_mask(jnp.where(okx.reshape(-1, 1), Xr, 1.0))
    good = okp.reshape(n, m) & okx & ok[:, None]
    return jnp.where(good[..., None], px.reshape(n, m, 2), jnp.nan)


_curve_jit = flatport.filter_jit(_curve)


def epipolar_curve(
    rig: StereoRigLike,
    uv_left: Real[ArrayLike, "N 2"],
    depths: Real[ArrayLike, " D"] | Real[ArrayLike, "N D"],
) -> Float[AnyArray, "N D 2"]:
    """The exact epipolar curve: right-image pixels (N, D, 2) of the points at depths z (left frame) on the
    water rays of `uv_left` (N, 2).

    Args:
        rig: .left, .right, .R, .t (x_right = R x_left + t), e.g. calib.StereoRig.
        uv_left: (N, 2) left pixels.
        depths: (D,) depths for every pixel, or (N, D) per pixel [m].
    Returns: (N, D, 2) right pixels; NaN where the point is not beyond the left port or the right camera
    cannot see it.
    """
    left, right, R, t = _rig_parts(rig)
    uv = _check_pixels("uv_left", uv_left)
    z = jnp.asarray(depths, jnp.float64)
    if z.ndim == 1:
        z = jnp.broadcast_to(z, (uv.shape[0], z.shape[0]))
    if z.ndim != 2 or z.shape[0] != uv.shape[0]:
        raise ValueError(f"depths must have shape (D,) or (N, D) with N = {uv.shape[0]}, got {z.shape}")
    n, m = z.shape
    # depths padded to a power of two >= 8 (repeating the last), rows to a bucket: few compiled shapes
    mb = max(8, 1 << int(np.ceil(np.log2(max(m, 1)))))
    z = jnp.concatenate([z, jnp.repeat(z[:, -1:], mb - m, axis=1)], axis=1) if mb > m else z
    return _curve_jit(left, right, R, t, _pad(uv, _bucket(n)), _pad(z, _bucket(n)))[:n, :m]


class EpipolarResidual(NamedTuple):
    """distance (N,) [px] from each right pixel to its left pixel's curve over the depth range; depth (N,) [m]
    (left frame) of the curve's closest point; valid (N,). Invalid rows NaN."""

    distance: jax.Array
    depth: jax.Array
    valid: jax.Array


def _residual(left, right, R, t, uv_l, uv_r, w_lo, w_hi, samples):
    """Closest point of the curve, parametrised by inverse depth w in [w_lo, w_hi]: the nearest polyline
    segment of `samples` points, then Gauss-Newton on w with the exact projection (clamped to the range)."""
    o, d, ok = left.backproject_with_mask(uv_l)
    o = jnp.where(ok[:, None], o, 0.0)
    d = jnp.where(ok[:, None], d, jnp.array([0.0, 0.0, 1.0]))

    def pixel(w):  # (N,) inverse depths -> (N, 2) right pixels
        X, okx = _point_at_depth(o, d, 1.0 / w[:, None])
        return right.project(X[:, 0] @ R.T + t[None, :]), okx[:, 0]

    ws = jnp.linspace(w_lo, w_hi, samples)
    C = jax.vmap(lambda w: pixel(jnp.full(uv_l.shape[0], w))[0], out_axes=1)(ws)  # (N, S, 2)
    a, b = C[:, :-1], C[:, 1:]
    seg = b - a
    ll = jnp.sum(seg * seg, -1)
    s = jnp.clip(jnp.sum((uv_r[:, None] - a) * seg, -1) / jnp.where(ll > 0, ll, 1.0), 0.0, 1.0)
    foot = a + s[..., None] * seg
    dist2 = jnp.sum((foot - uv_r[:, None]) ** 2, -1)
    dist2 = jnp.where(jnp.isfinite(dist2), dist2, jnp.inf)
    k = jnp.argmin(dist2, axis=1)
    w = ws[k] + jnp.take_along_axis(s, k[:, None], 1)[:, 0] * (ws[1] - ws[0])
    for _ in range(_GN_STEPS):
        p, J = jax.jvp(lambda w: pixel(w)[0], (w,), (jnp.ones_like(w),))
        r = p - uv_r
        step = jnp.sum(J * r, -1) / jnp.maximum(jnp.sum(J * J, -1), 1e-300)
        w_new = jnp.clip(w - step, w_lo, w_hi)
        w = jnp.where(jnp.all(jnp.isfinite(r), -1) & jnp.isfinite(w_new), w_new, w)
    p, okw = pixel(w)
    dist = jnp.linalg.norm(p - uv_r, axis=-1)
    good = ok & okw & jnp.isfinite(dist) & jnp.isfinite(jnp.min(dist2, axis=1))
    nan = jnp.nan
    return EpipolarResidual(jnp.where(good, dist, nan), jnp.where(good, 1.0 / w, nan), good)


_residual_jit = flatport.filter_jit(_residual)


def epipolar_distance(
    rig: StereoRigLike,
    uv_left: Real[ArrayLike, "N 2"],
    uv_right: Real[ArrayLike, "N 2"],
    depth_range: tuple[float, float] = DEFAULT_DEPTH_RANGE,
    samples: int = DEFAULT_SAMPLES,
) -> EpipolarResidual:
    """Distance [px] of each right pixel from the epipolar curve of its left pixel, the curve taken over
    depth_range = (z_near, z_far) [m, left frame]: the residual a matcher tests against k sigma.

    The closest point is found on the curve itself (not a polyline): the nearest of `samples` segments
    (uniform in inverse depth), then Gauss-Newton on the inverse depth through the exact projection.
    Returns `EpipolarResidual` (distance, depth of the closest point, valid).
    """
    left, right, R, t = _rig_parts(rig)
    uv_l = _check_pixels("uv_left", uv_left)
    uv_r = _check_pixels("uv_right", uv_right)
    if uv_l.shape != uv_r.shape:
        raise ValueError(f"uv_left {uv_l.shape} and uv_right {uv_r.shape} must have the same number of rows")
    z0, z1 = _check_depth_range(depth_range)
    samples = flatport.checks.integer(samples, "samples", 2, 4096, "curve samples of the polyline start")
    n = uv_l.shape[0]
    size = _bucket(n)
    w_range = jnp.asarray(1.0 / z1), jnp.asarray(1.0 / z0)  # traced: a new range is not a new compilation
    out = _residual_jit(left, right, R, t, _pad(uv_l, size), _pad(uv_r, size), *w_range, samples)
    return EpipolarResidual(*(a[:n] for a in out))


def _undistorted_pixels(camera, uv):
    """Pixels of the pinhole practice: the lens' distortion removed, K applied again (cv2.undistortPoints
    with P = K)."""
    x, y, ok = camera.normalized_coordinates(uv)
    K = camera.K
    u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    v = K[1, 1] * y + K[1, 2]
    return jnp.where(ok[:, None], jnp.stack([u, v], -1), jnp.nan)


def epipolar_departure(
    rig: StereoRigLike,
    uv_left: Real[ArrayLike, "N 2"],
    depth_range: tuple[float, float] = (0.3, 100.0),
    image_size: tuple[int, int] | None = None,
    *,
    undistorted: bool = False,
    samples: int = 512,
) -> Float[AnyArray, " N"]:
    """How far each left pixel's epipolar curve departs from its best straight line [px]: the largest
    distance of the curve from the total-least-squares line through it, over depth_range and, if
    image_size = (W, H) is given, over the part of the curve inside the right image.

    undistorted=True measures the curve after removing the right lens' distortion (pixels K (x_u, y_u, 1)):
    what is left is refraction alone, the error of the pinhole practice's epipolar line after
    cv2.undistortPoints. Samples are uniform in inverse depth. Returns (N,) [px]; NaN where fewer than 3
    curve points are seen.
    """
    left, right, R, t = _rig_parts(rig)
    uv = _check_pixels("uv_left", uv_left)
    z0, z1 = _check_depth_range(depth_range)
    z = 1.0 / np.linspace(1.0 / z1, 1.0 / z0, int(samples))
    C = np.asarray(epipolar_curve(rig, uv, z))
    ok = np.all(np.isfinite(C), -1)
    if image_size is not None:
        W, H = image_size
        ok &= (C[..., 0] >= -0.5) & (C[..., 0] <= W - 0.5) & (C[..., 1] >= -0.5) & (C[..., 1] <= H - 0.5)
    if undistorted:
        flat = np.where(ok.reshape(-1, 1), C.reshape(-1, 2), np.asarray(right.K)[:2, 2])
        C = np.asarray(_undistorted_pixels(right, jnp.asarray(flat))).reshape(C.shape)
        ok &= np.all(np.isfinite(C), -1)
    out = np.full(uv.shape[0], np.nan)
    for i in range(uv.shape[0]):
        P = C[i][ok[i]]
        if len(P) < 3:
            continue
        Q = P - P.mean(axis=0)
        _, _, Vt = np.linalg.svd(Q, full_matrices=False)
        out[i] = np.max(np.abs(Q @ Vt[1]))
    return out
