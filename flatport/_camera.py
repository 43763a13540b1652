"""The refractive camera: a pinhole with OpenCV distortion looking through a flat port.

Conventions (stated once, for the whole project):
  * Camera frame: OpenCV's, x right, y down, z forward (optical axis), camera centre at the origin, metres.
  * Pixels: OpenCV's, (u, v) = (column, row), the centre of the top-left pixel at (0, 0).
  * Lens: K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] and dist = (k1, k2, p1, p2[, k3[, k4, k5, k6]]) applied to
    the normalised direction (x/z, y/z) of the ray in the camera-side medium, exactly as cv2.projectPoints.
  * Port: the plane {X : n . X = d} with unit normal n from the camera into the water and d > 0, then optional
    parallel slabs (see `FlatPort`). Ratios are n_medium / n_camera_side (1.333 for air to water).
  * Stereo extrinsics (elsewhere): x_right = R x_left + t, as cv2.stereoCalibrate.
  * Failures: a row that cannot exist (point on the camera side of the port or inside a slab, refrax behind the
    camera, ray outside the distortion's valid range, total internal reflection, non-finite input) is NaN, and the
    `*_with_mask` variants return the boolean validity mask. Structural mistakes (shapes, dtypes, non-positive
    distance or ratio) raise ValueError/TypeError when the object is built or the method is called.

Projection = refrax on the first interface (exact, see `_raysolve`) -> pinhole normalisation -> distortion -> K.
Back-projection = K^-1 -> undistortion -> ray -> vector Snell at every interface.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _blocks, _config
from ._dask_rows import is_dask_collection, map_dask_rows
from ._distortion import _valid_s, undistort, undistort_columns, validate_dist
from ._intrinsics import _check_points, validate_K
from ._port import FlatPort, lateral_fractions, port_frame
from ._port import _check_points as _check_points3
from ._raysolve import DEFAULT_ITERATIONS
from ._refrax2d import _halley_yu

_EPS = float(jnp.finfo(jnp.float64).eps)
# Newton steps of the undistortion before its convergence test, and after a failed test (see
# `normalized_coordinates`).
FAST_UNDISTORT_STEPS = 3
FULL_UNDISTORT_STEPS = 6
GRAZING_ULPS = 8.0


def refract_direction(v, normal, mu):
    """Vector Snell: unit direction v crossing a plane with unit normal `normal` (n . v > 0), index ratio
    mu = n_from / n_to. Returns (direction (N, 3) unit, valid (N,)); invalid = total internal reflection."""
    c1 = v @ normal
    sin2 = mu * mu * (1.0 - c1 * c1)
    # sin2 carries a few ulps of rounding: a ray that is grazing in exact arithmetic (the image of a point
    # next to the port beyond the critical angle) must not be lost to it, so it leaves at c2 = 0.
    ok = sin2 <= 1.0 + GRAZING_ULPS * _EPS
    c2 = jnp.sqrt(jnp.where(ok, jnp.maximum(1.0 - sin2, 0.0), 1.0))
    out = mu * v + (c2 - mu * c1)[:, None] * normal
    return out, ok


class RefractiveCamera(eqx.Module):
    """Pinhole + OpenCV distortion behind a `FlatPort`. See the module docstring for all conventions.

    Args:
        K: (3, 3) intrinsic matrix. dist: OpenCV coefficients of length 0, 4, 5 or 8 (or None).
        port: a `FlatPort` in this camera's frame.
    """

    K: jax.Array
    dist: jax.Array
    port: FlatPort
    valid_radius_sq: jax.Array
    iterations: int = eqx.field(static=True, default=DEFAULT_ITERATIONS)

    def __init__(self, K, dist, port, iterations=DEFAULT_ITERATIONS):
        if not isinstance(port, FlatPort):
            raise TypeError(f"port must be a flatport.FlatPort, got {type(port).__name__}")
        self.K = validate_K(K)
        self.dist = validate_dist(dist)
        self.port = port
        self.iterations = int(iterations)
        # The distortion's valid range is a root search on dist alone: once here, not on every projection.
        # (A camera rebuilt from traced parameters recomputes it inside the trace.)
        self.valid_radius_sq = _valid_s_jit(self.dist)

    # ------------------------------------------------------------------ projection

    def refrax(self, points_in_camera):
        """(N, 3) refrax of each point on the first interface, and validity (N,)."""
        points = _check_points3(points_in_camera)
        h, rho, radial = port_frame(points, self.port)
        frac = lateral_fractions(h, rho, self.port, self.iterations)
        return self.port.distance * self.port.normal + frac[0][:, None] * radial, h >= 0

    def project_with_mask(self, points_in_camera):
        """Pixels (N, 2) of `points_in_camera` (N, 3) seen through the port, NaN rows where invalid; mask."""
        return self._project(points_in_camera, True)

    def _project_with_mask(self, points_in_camera, dense=None, with_mask=True):
        # Written for XLA's CPU fusion, which cuts a kernel at every expensive (divide, sqrt) value that has
        # several users and then pays a memory pass per kernel: the refrax point is kept homogeneous
        # (scaled by rho, no division), and the distortion is evaluated over a common denominator, so that
        # after the solver one kernel reads the points and writes the pixels.
        port = self.port
        n = port.normal

        def split(points):
            px, py, pz = jnp.transpose(points)
            along = px * n[0] + py * n[1] + pz * n[2]
            return (px - along * n[0], py - along * n[1], pz - along * n[2]), along - port.far_distance

        (rx, ry, rz), h = split(points_in_camera)
        rho = jnp.sqrt(rx * rx + ry * ry + rz * rz)
        h0 = jnp.where(h >= 0, h, 0.0)
        # Memory traffic, not arithmetic, bounds this on CPU: store (h, rho) once for the solver's passes
        # (16 bytes per point instead of re-reading the 24-byte point in each), and let the last pass
        # recompute the radial vector from the points rather than store it. The barrier keeps XLA from
        # merging the two computations of the radial vector.
        h0, rho, points_in_camera = jax.lax.optimization_barrier((h0, rho, points_in_camera))
        (rx, ry, rz), h = split(points_in_camera)
        valid = h >= 0
        if port.n_layers == 0:
            y, _ = _halley_yu(port.distance, port.ratio, h0, rho, self.iterations, dense=dense)
            # refrax = d n + (y / rho) radial, scaled by rho (the pinhole division removes the scale)
            scale, share = rho, y
        else:
            scale, share = 1.0, lateral_fractions(h, rho, port, self.iterations)[0]
        on_axis = rho <= 0
        dn = port.distance * n
        qx = jnp.where(on_axis, dn[0], scale * dn[0] + share * rx)
        qy = jnp.where(on_axis, dn[1], scale * dn[1] + share * ry)
        qz = jnp.where(on_axis, dn[2], scale * dn[2] + share * rz)
        # r < 1: a point on the port beyond the critical angle is seen along a camera ray with no continuation
        # in the points' medium (back-projection reports total internal reflection), so it has no projection
        # either. Snell's invariant of the camera-side ray q: (1 - r^2) |q|^2 <= (q . n)^2; always true for
        # r >= 1, and for points off the port (their ray exists by construction).
        qn = qx * n[0] + qy * n[1] + qz * n[2]
        r = port.ratio
        if dense is not True:  # always true for r >= 1
            valid = valid & ((1.0 - r * r) * (qx * qx + qy * qy + qz * qz) <= qn * qn)
        pixels, valid = self._pixels_from_homogeneous(qx, qy, qz, valid)
        return pixels, (valid if with_mask else None)

    def _pixels_from_homogeneous(self, qx, qy, qz, ok):
        """Pixels of the camera-side ray direction (qx, qy, qz), distortion over one common denominator."""
        d = self.dist
        k1, k2, p1, p2, k3, k4, k5, k6 = (d[i] for i in range(8))
        w = qz * qz
        S = qx * qx + qy * qy  # = s w, s the squared normalised radius
        ok = ok & (qz > 0) & (S < self.valid_radius_sq * w)
        # P(s) w^3 and Q(s) w^3 (Horner in S with powers of w)
        Pw = w * (w * (w + k1 * S) + k2 * S * S) + k3 * S * S * S
        Qw = w * (w * (w + k4 * S) + k5 * S * S) + k6 * S * S * S
        # x_d = (qx qz Pw + (2 p1 qx qy + p2 (S + 2 qx^2)) Qw) / (w Qw), y_d likewise
        nx = qx * qz * Pw + (2.0 * p1 * qx * qy + p2 * (S + 2.0 * qx * qx)) * Qw
        ny = qy * qz * Pw + (p1 * (S + 2.0 * qy * qy) + 2.0 * p2 * qx * qy) * Qw
        den = jnp.where(ok, w * Qw, 1.0)
        K = self.K
        u = jnp.where(ok, (K[0, 0] * nx + K[0, 1] * ny) / den + K[0, 2], jnp.nan)
        v = jnp.where(ok, K[1, 1] * ny / den + K[1, 2], jnp.nan)
        return jnp.stack([u, v], axis=-1), ok

    def project(self, points_in_camera):
        """(N, 2) pixels; NaN rows where the projection does not exist (see `project_with_mask`)."""
        return self._project(points_in_camera, False)[0]

    def _project(self, points_in_camera, with_mask):
        if is_dask_collection(points_in_camera):  # lazy, one task per row chunk
            kernel = lambda p: self._project(p, with_mask)
            return map_dask_rows(
                kernel, [points_in_camera], [(2,), ()], [np.float64, bool if with_mask else None]
            )
        dense = _ratio_at_least_one(self.port)
        points = _host_rows(points_in_camera, 3)
        if points is not None:
            out = _blocks.map_row_blocks(lambda p: _project_jit(self, p, dense, with_mask), [points])
            if out is not None:
                return out
        return _project_jit(self, _check_points3(points_in_camera), dense, with_mask)

    __call__ = project

    # ------------------------------------------------------------------ back-projection

    def camera_rays(self, pixels):
        """Unit ray directions (N, 3) in the camera-side medium for `pixels` (N, 2), and validity (N,)."""
        x, y, ok = self.normalized_coordinates(pixels)
        inv = jax.lax.rsqrt(x * x + y * y + 1.0)
        return jnp.stack([x * inv, y * inv, inv], axis=-1), ok

    def normalized_coordinates(self, pixels):
        """Undistorted normalised coordinates (x, y) = (X/Z, Y/Z) of the camera-side rays through `pixels`
        (N, 2), each (N,), and validity (N,); invalid rows are 0."""
        uv = _check_points(pixels, "pixels")
        K = self.K
        yn = (uv[:, 1] - K[1, 2]) / K[1, 1]
        xn = (uv[:, 0] - K[0, 2] - K[0, 1] * yn) / K[0, 0]
        finite = jnp.isfinite(xn) & jnp.isfinite(yn)
        xn, yn = jnp.where(finite, xn, 0.0), jnp.where(finite, yn, 0.0)
        # Plain Newton from the distorted point converges quadratically: FAST_UNDISTORT_STEPS reach the
        # convergence test for usual lenses (k1 ~ -0.05: the error goes 2e-2, 4e-5, 2e-10, 1e-20). Only if
        # some pixel did not converge do more steps run, for the batch, and if that is not enough either,
        # the bracketed solver (slower: loops, bisection).
        dist, s_c = self.dist, self.valid_radius_sq
        fast = undistort_columns(xn, yn, dist, s_c, FAST_UNDISTORT_STEPS)

        def more_steps(_):
            x, y, ok, converged = undistort_columns(xn, yn, dist, s_c, FULL_UNDISTORT_STEPS)

            def robust(_):
                xy, okr = undistort(jnp.stack([xn, yn], axis=-1), dist, valid_radius=jnp.sqrt(s_c))
                keep = converged
                return jnp.where(keep, x, xy[:, 0]), jnp.where(keep, y, xy[:, 1]), jnp.where(keep, ok, okr)

            return jax.lax.cond(jnp.any(~converged), robust, lambda _: (x, y, ok), None)

        x, y, ok = jax.lax.cond(jnp.any(~fast[3]), more_steps, lambda _: fast[:3], None)
        ok = ok & finite
        return jnp.where(ok, x, 0.0), jnp.where(ok, y, 0.0), ok

    def backproject_path(self, pixels):
        """Interface crossings (N, n_layers + 1, 3), final unit directions (N, 3) in the points' medium, valid."""
        crossings, d, ok = self._backproject_call(pixels, True)
        path = jnp.stack(crossings, axis=1) if len(crossings) > 1 else crossings[0][:, None, :]
        return path, d, ok

    def _backproject(self, pixels, all_crossings):
        """(crossings: list of (N, 3), NaN rows where invalid; directions (N, 3); valid (N,)). Written on
        columns: (N, 3) dot products are a memory pass each on XLA:CPU, columns fuse into one loop."""
        x, y, ok = self.normalized_coordinates(pixels)
        inv = jax.lax.rsqrt(x * x + y * y + 1.0)
        v = (x * inv, y * inv, inv)
        port = self.port
        n = tuple(port.normal[k] for k in range(3))
        dot = lambda a: a[0] * n[0] + a[1] * n[1] + a[2] * n[2]
        c = dot(v)
        ok = ok & (c > 0)
        scale = port.distance / jnp.where(ok, c, 1.0)
        p = tuple(scale * vk for vk in v)
        crossings = [p]
        indices = port.media_indices()
        for k in range(port.n_layers + 1):
            # vector Snell, as `refract_direction`
            mu = indices[k] / indices[k + 1]
            c1 = dot(v)
            sin2 = mu * mu * (1.0 - c1 * c1)
            tir_free = sin2 <= 1.0 + GRAZING_ULPS * _EPS
            c2 = jnp.sqrt(jnp.where(tir_free, jnp.maximum(1.0 - sin2, 0.0), 1.0))
            v = tuple(mu * vk + (c2 - mu * c1) * nk for vk, nk in zip(v, n, strict=True))
            ok = ok & tir_free
            if k < port.n_layers:
                step = port.thicknesses[k] / jnp.where(ok, dot(v), 1.0)
                p = tuple(pk + step * vk for pk, vk in zip(p, v, strict=True))
                crossings.append(p)
        nan_rows = lambda a: jnp.stack([jnp.where(ok, ak, jnp.nan) for ak in a], axis=-1)
        kept = crossings if all_crossings else crossings[-1:]
        return [nan_rows(c) for c in kept], nan_rows(v), ok

    def backproject_with_mask(self, pixels):
        """(origins (N, 3) on the last interface, unit directions (N, 3) in the points' medium, valid (N,))."""
        if is_dask_collection(pixels):  # lazy, one task per row chunk
            return map_dask_rows(
                self.backproject_with_mask, [pixels], [(3,), (3,), ()], [np.float64] * 2 + [bool]
            )
        (o,), d, ok = self._backproject_call(pixels, False)
        return o, d, ok

    def _backproject_call(self, pixels, all_crossings):
        rows = _host_rows(pixels, 2)
        if rows is not None:
            n_out = self.port.n_layers + 1 if all_crossings else 1

            def kernel(uv):
                crossings, d, ok = _backproject_jit(self, uv, all_crossings)
                return (*crossings, d, ok)

            out = _blocks.map_row_blocks(kernel, [rows])
            if out is not None:
                return list(out[:n_out]), out[n_out], out[n_out + 1]
        return _backproject_jit(self, _check_points(pixels, "pixels"), all_crossings)

    def backproject(self, pixels):
        """(origins, directions): rays in the points' medium that project to `pixels`; NaN rows if invalid."""
        o, d, _ = self.backproject_with_mask(pixels)
        return o, d


def _host_rows(a, width):
    """Host input (numpy, lists) as a float64 numpy (N, width) array after the checks of the jax path; None
    for jax arrays and tracers (they take the one-call path and its checks)."""
    if isinstance(a, jax.Array) or isinstance(a, jax.core.Tracer):
        return None
    arr = np.asarray(a)
    if arr.dtype.kind not in "fiu" or arr.ndim != 2 or arr.shape[-1] != width:
        return None  # the jax path raises the error that names the argument
    return arr.astype(np.float64, copy=False)


def _ratio_at_least_one(port):
    """r >= 1 read on the host when the port is concrete (then one branch of the solver is compiled and the
    camera's values stay runtime arguments); None inside a trace (the solver then branches with lax.cond)."""
    if isinstance(port.ratio, jax.core.Tracer):
        return None
    return bool(np.asarray(port.ratio) >= 1.0)


_valid_s_jit = jax.jit(_valid_s)
_project_jit = _config.filter_jit(RefractiveCamera._project_with_mask)
_backproject_jit = _config.filter_jit(RefractiveCamera._backproject)
