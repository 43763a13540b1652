"""A flat port: the first interface plane plus optional parallel slabs, and the refrax through it in 3D.

Frame: the camera frame (OpenCV: x right, y down, z forward, metres), camera centre at the origin. The first
interface is the plane {X : n . X = d}, n a unit normal pointing from the camera into the water, d > 0. Between
it and the points' medium lie `layers`, parallel slabs (thickness_i, ratio_i) in order of increasing distance.
Every ratio is relative to the camera-side medium: `ratio` = n_points / n_camera_side, ratio_i = n_slab /
n_camera_side. A glass window in water: ratio=1.333, layers=((t, 1.49),); a water tank seen from air:
ratio=1.0, layers=((tau, 1.333),) (the seed's reciprocal refraction, section 5).

The refrax of a point lies in the plane through the camera centre, the point and the normal (seed section 6),
so the 3D problem is the 2D one in that plane: the distance of the point beyond the last interface plays s_x,
its distance from the axis through the camera along n plays s_y.
"""

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from . import _checks as checks
from . import _config
from ._raysolve import DEFAULT_ITERATIONS, check_iterations, solve_ray_parameter, window_scale
from ._refrax2d import _SATURATED, RATIO_RANGE, _halley_yu
from ._typing import ArrayLike, Bool, Float, Real, RealScalar, Vector3


def _length_or_ratio(value, name, hint, limits=None):
    v = checks.scalar(value, name, positive=True, hint=hint)
    c = checks.concrete_values(v)
    if limits is not None and c is not None and not limits[0] <= c <= limits[1]:
        raise ValueError(
            f"{name} must be in [{limits[0]:g}, {limits[1]:g}] (no media are further apart), got {c:g}"
        )
    return v


class FlatPort(eqx.Module):
    """Flat refractive port in the camera frame. See the module docstring for frames and conventions.

    Args:
        normal: (3,) normal of the first interface, pointing from the camera into the water (normalised here;
            a zero or non-finite normal is an error).
        distance: d > 0, camera centre to the first interface along the normal [m].
        ratio: n_points / n_camera_side > 0 of the medium the points are in (1.333: air to water).
        layers: sequence of (thickness [m] > 0, ratio > 0) slabs between the first interface and that medium.
    """

    normal: Float[Array, "3"]
    distance: Float[Array, ""]
    ratio: Float[Array, ""]
    thicknesses: Float[Array, " L"]
    layer_ratios: Float[Array, " L"]

    def __init__(
        self,
        normal: Vector3,
        distance: RealScalar,
        ratio: RealScalar,
        layers: Sequence[tuple[RealScalar, RealScalar]] = (),
    ) -> None:
        normal = checks.vector(normal, "normal", 3, "the port's normal, from the camera into the water")
        v = checks.concrete_values(normal)
        if v is None:
            self.normal = normal / jnp.linalg.norm(normal)
        else:  # on the host: a concrete port costs no JAX dispatch (nor, the first time, a compilation)
            nrm = np.sqrt(np.sum(v * v))
            if not nrm > 0:
                raise ValueError(
                    "normal must be a finite non-zero 3-vector (the port's normal), got [0, 0, 0]"
                )
            self.normal = jax.device_put(v / nrm)
        self.distance = _length_or_ratio(distance, "distance", "it is the camera-to-port distance in metres")
        self.ratio = _length_or_ratio(
            ratio, "ratio", "it is n_medium / n_camera_side, e.g. 1.333", RATIO_RANGE
        )
        try:
            layers = tuple(layers)
        except TypeError:
            raise TypeError(
                f"layers must be a sequence of (thickness, ratio) pairs, got {layers!r}"
            ) from None
        thick, rats = [], []
        for i, layer in enumerate(layers):
            if isinstance(layer, str) or not hasattr(layer, "__len__") or len(layer) != 2:
                raise ValueError(f"layers[{i}] must be a (thickness, ratio) pair, got {layer!r}")
            t, lr = layer
            thick.append(_length_or_ratio(t, f"layers[{i}] thickness", "slab thickness in metres"))
            rats.append(
                _length_or_ratio(lr, f"layers[{i}] ratio", "slab index / camera-side index", RATIO_RANGE)
            )
        empty = jax.device_put(np.zeros(0))  # (jnp.zeros compiles a program the first time)
        self.thicknesses = jnp.stack(thick) if thick else empty
        self.layer_ratios = jnp.stack(rats) if rats else empty

    @property
    def n_layers(self) -> int:
        return self.thicknesses.shape[0]

    @property
    def layers(self) -> tuple[tuple[Float[Array, ""], Float[Array, ""]], ...]:
        return tuple(zip(self.thicknesses, self.layer_ratios, strict=True))

    @property
    def far_distance(self) -> Float[Array, ""]:
        """Distance from the camera centre to the last interface (where the points' medium starts)."""
        return self.distance + jnp.sum(self.thicknesses)

    def interface_distances(self) -> Float[Array, " C"]:
        """(n_layers + 1,) distances of the interfaces from the camera centre along the normal."""
        return self.distance + jnp.concatenate([jnp.zeros(1), jnp.cumsum(self.thicknesses)])

    def media_indices(self) -> Float[Array, " M"]:
        """(n_layers + 2,) refractive indices relative to the camera side: camera side, slabs, points."""
        return jnp.concatenate([jnp.ones(1), self.layer_ratios, self.ratio[None]])


def _safe_norm(v):
    sq = jnp.sum(v * v, axis=-1)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0), pos


def port_frame(points, port, length_scale=1.0):
    """(h, rho, radial): depth beyond the last interface, distance from the camera's axis along n, and the
    radial vector (points minus their component along n; rho = |radial|). Written per component so XLA
    fuses it with the solver (a matmul would not fuse). length_scale: the points were scaled by it (per point),
    the port's distance is scaled alike. rho has a safe operand at 0: derivatives stay finite on the axis."""
    n = port.normal
    along = points[:, 0] * n[0] + points[:, 1] * n[1] + points[:, 2] * n[2]
    radial = points - along[:, None] * n[None, :]
    sq = radial[:, 0] ** 2 + radial[:, 1] ** 2 + radial[:, 2] ** 2
    pos = sq > 0
    rho = jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)
    return along - port.far_distance * length_scale, rho, radial


def _media_lengths(port, h, length_scale=1.0):
    return [
        jnp.broadcast_to(port.distance * length_scale, h.shape),
        *(port.thicknesses[k] * length_scale + 0 * h for k in range(port.n_layers)),
        h,
    ]


# The paraxial region: rho < 2^-14 A1 (A1 = sum L_j / n_j, the lateral travel per unit of Snell's invariant),
# where the fractions' second-order expansion is exact to (rho / A1)^4 < 2^-56 and the exact forms would lose
# digits in their derivatives (they divide by rho).
PARAXIAL_SQ = 2.0**28


def paraxial_shares(h, rho_sq, port, length_scale=1.0):
    """(A1, [A1 f_j]) near the axis: each medium's lateral fraction f_j to second order in rho, times
    A1 = sum_j L_j / n_j. From tan and asin to third order in Snell's invariant p = rho / A1 - A3 rho^3 / A1^4:
    f_j = (L_j / n_j) / A1 + rho^2 L_j (A1 / n_j^3 - 2 A3 / n_j) / (2 A1^4), A3 = sum_j L_j / (2 n_j^3); the
    next term is O((rho / A1)^4). h, rho_sq: depth and squared distance from the axis (times length_scale)."""
    n = port.media_indices()
    lengths = _media_lengths(port, h, length_scale)
    a1 = sum(L * (1.0 / n[j]) for j, L in enumerate(lengths))
    a3 = sum(L * (0.5 / n[j] ** 3) for j, L in enumerate(lengths))
    k = rho_sq / (2.0 * a1 * a1 * a1)
    return a1, [L * (1.0 / n[j]) + k * L * (a1 / n[j] ** 3 - 2.0 * a3 / n[j]) for j, L in enumerate(lengths)]


def lateral_fractions(h, rho, port, iterations=DEFAULT_ITERATIONS, length_scale=1.0, saturate=False):
    """List of n_layers + 2 arrays (N,): the share of rho travelled in each medium (camera side, slabs,
    points); they sum to 1.

    h: depth of the point beyond the last interface (>= 0), rho: its distance from the camera's axis along
    n; both in the port's lengths times `length_scale` (a per-point scale the caller applied to them). Near the
    axis (rho < 2^-14 A1, `paraxial_shares`) the second-order expansion: exact there, and its derivatives too.
    Invalid rows (h < 0; with slabs, a point on the last interface that no ray reaches, see below) are NaN.
    saturate: also the closed form of rays grazing in every denser medium (see `_refrax2d._halley_yu`).
    """
    valid = h >= 0
    # Materialised once: every Halley step reads them (as 8-byte columns, not the (N, 3) points again).
    h_safe, rho = jax.lax.optimization_barrier((jnp.where(valid, h, 0.0), rho))
    n = port.media_indices()
    # Each medium's offset in the caller's unscaled lengths (times 1 / length_scale, exact): a fraction far
    # below 1 (a refrax 1e-255 m off the axis of a point 1e144 m out) keeps its digits; the solve scales itself.
    scaled = not (isinstance(length_scale, float) and length_scale == 1.0)
    unscale = 1.0 / length_scale
    rho_unscaled = rho * unscale if scaled else rho
    if port.n_layers == 0:
        offsets = _halley_yu(
            port.distance, port.ratio, h_safe * unscale if scaled else h_safe, rho_unscaled, iterations,
            saturate=saturate, length_scale=length_scale if scaled else None,
        )  # fmt: skip
    else:
        n_min = jnp.min(n)
        terms = []
        for j, L in enumerate(_media_lengths(port, h_safe, length_scale)):
            terms.append((L, (n[j] / n_min) ** 2, (n[j] - n_min) * (n[j] + n_min) / (n_min * n_min)))
        # No finite root: r below every slab's ratio and the point on the last interface (h = 0) beyond the
        # reach of the critical ray (rho >= sum L_j / sqrt(B_j)); its only "ray" grazes along the interface.
        # NaN, as for one interface (`RefractiveCamera`: no projection beyond the critical angle).
        lin_all = sum(jnp.where(B > 0, 0.0, L) for L, _, B in terms)
        reach = sum(jnp.where(B > 0, L * jax.lax.rsqrt(jnp.where(B > 0, B, 1.0)), 0.0) for L, _, B in terms)
        valid = valid & ((lin_all > 0) | (rho < reach))
        unscale = unscale if scaled else 1.0
        if saturate:
            offsets = _saturated_offsets(terms, rho, valid, lin_all, reach, iterations, unscale)
        else:
            z = solve_ray_parameter(jnp.zeros_like(rho), terms, jnp.where(valid, rho, 0.0), iterations)
            offsets = [(L * unscale) * z * jax.lax.rsqrt(A + B * z * z) for L, A, B in terms]
    a1, shares = paraxial_shares(h_safe, rho * rho, port, length_scale)
    on_axis = rho * rho * PARAXIAL_SQ < a1 * a1
    inv_rho = 1.0 / jnp.where(on_axis, 1.0, rho_unscaled)
    return [
        jnp.where(valid, jnp.where(on_axis, p / a1, o * inv_rho), jnp.nan)
        for o, p in zip(offsets, shares, strict=True)
    ]


def _saturated_offsets(terms, rho, valid, lin_all, reach, iterations, unscale=1.0):
    """Each medium's offset, with the closed form where the ray grazes in every denser medium (the point 1e200 m
    out at 1 m depth): there each denser medium's offset is L / sqrt(B) to float64 and z^2 would overflow; the
    rarest media share the rest in proportion to their lengths. Offsets in lengths times `unscale`."""
    grazing = jnp.inf
    for _, A, B in terms:
        grazing = jnp.minimum(grazing, jnp.where(B > 0, jnp.sqrt(B / A), jnp.inf))
    saturated = (lin_all > 0) & ((rho - reach) * grazing > _SATURATED * lin_all)
    rest = jnp.where(saturated, rho - reach, 0.0) / jnp.where(lin_all > 0, lin_all, 1.0)
    z = solve_ray_parameter(jnp.zeros_like(rho), terms, jnp.where(valid & ~saturated, rho, 0.0), iterations)
    out = []
    for L, A, B in terms:
        L = L * unscale
        closed = jnp.where(B > 0, L * jax.lax.rsqrt(jnp.where(B > 0, B, 1.0)), L * rest)
        out.append(jnp.where(saturated, closed, L * z * jax.lax.rsqrt(A + B * z * z)))
    return out


def refrax(
    points_in_camera: Real[ArrayLike, "N 3"], port: FlatPort, iterations: int = DEFAULT_ITERATIONS
) -> Float[Array, "N 3"]:
    """(N, 3) points where the camera's rays to `points_in_camera` cross the first interface.

    Rows whose point is not beyond the last interface are NaN (see `refrax_with_mask`).
    """
    return refrax_path(points_in_camera, port, iterations)[:, 0, :]


def refrax_with_mask(
    points_in_camera: Real[ArrayLike, "N 3"], port: FlatPort, iterations: int = DEFAULT_ITERATIONS
) -> tuple[Float[Array, "N 3"], Bool[Array, " N"]]:
    """(refrax points (N, 3), valid (N,) bool)."""
    path = refrax_path(points_in_camera, port, iterations)
    first = path[:, 0, :]
    return first, jnp.all(jnp.isfinite(first), axis=-1)


def refrax_path(
    points_in_camera: Real[ArrayLike, "N 3"], port: FlatPort, iterations: int = DEFAULT_ITERATIONS
) -> Float[Array, "N C 3"]:
    """(N, n_layers + 1, 3): the ray's crossing of every interface, nearest first.

    For a single interface this is the refrax itself; with slabs, the later rows are where the ray enters each
    next medium. NaN rows where the point is not beyond the last interface.
    """
    points = checks.points(points_in_camera, "points_in_camera")
    checks.instance(port, "port", FlatPort, "flatport.FlatPort")
    return _refrax_path_jit(points, port, check_iterations(iterations))


@_config.filter_jit
def _refrax_path_jit(points, port, iterations):
    # each point's lengths (the port's included) scaled by a power of two, exactly: no overflow at 1e300 m
    c = window_scale(jnp.max(jnp.abs(points), axis=-1), 300, 300)
    h, rho, radial = port_frame(points * c[:, None], port, c)
    frac = lateral_fractions(h, rho, port, iterations, length_scale=c, saturate=True)
    radial = radial / c[:, None]
    cum, acc = [], 0.0
    for f in frac[:-1]:  # share of the radial vector reached at each interface
        acc = acc + f
        cum.append(acc)
    cum = jnp.stack(cum, axis=-1)
    dists = port.interface_distances()
    return dists[None, :, None] * port.normal[None, None, :] + cum[:, :, None] * radial[:, None, :]
