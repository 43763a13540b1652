"""The refractor: where a viewer behind a flat port perceives a point (seed sections 7 and 9).

Frame: the camera frame of `flatport` (the eye E at the origin, port plane n . X = d, optional slabs). Media
j = 0 (camera side, index 1), 1..L (slabs), w (the points' medium) have thickness L_j along n (L_0 = d,
L_w = h, the point's depth beyond the last interface), index n_j relative to the camera side and ray angle
theta_j to n, with n_j sin(theta_j) = p = sin(theta_0) along the eye ray (direction v, from E to the refrax).

Astigmatic pencil. The camera-side rays of the pencil refracted from S form a normal congruence (Malus-Dupin).
Along the eye ray, measured from E, its two focal lines lie at (Coddington's plane-interface formulas, summed
over the media; derived by differentiating the ray's lateral offset w.r.t. its angle)

    t_T = sum_j L_j cos^2(theta_0) / (n_j cos^3(theta_j))   tangential (meridional) focus,
    t_S = sum_j L_j / (n_j cos(theta_j))                     sagittal focus, on the normal line through S.

For one interface: t_T = |ER| + |RS| cos^2(theta_0) / (r cos^2(theta_w)), t_S = |ER| + |RS| / r; at normal
incidence both give the apparent depth h / r below the interface. t_T is the tangent point of the inverse
diacaustic (Definition 4, the paper's plane refractor); the sagittal focus lies on the line through S parallel
to n, at depth h cos(theta_0) / (r cos(theta_w)) below the interface (the tangential one at h cos^3(theta_0) /
(r cos^3(theta_w))).

Two-eye limit (the open problem of section 9). Near the eye ray, a ray of the congruence crossing the plane
through E normal to v at x (transverse) has direction v + J x + O(x^2), J symmetric with eigenvectors e_T (in
the meridional plane through E, S, n) and e_S = n x v / |n x v|, eigenvalues -1/t_T, -1/t_S. The second eye
E + eps b sees the ray through x = eps b_perp (b_perp = b - (b . v) v); the two rays' separation at distance s
along v is eps (I + s J) b_perp, so the common normal sits where |(I + s J) b_perp| is least, and its midpoint
tends, as eps -> 0, to E + t* v with

    t* = (beta_T^2 / t_T + beta_S^2 / t_S) / (beta_T^2 / t_T^2 + beta_S^2 / t_S^2),
    beta_T = b . e_T,  beta_S = b . e_S:

a weighted mean of the two focal distances, weights beta_i^2 / t_i^2. b in the meridional plane gives t_T (the
plane refractor), b across it gives t_S; b along the eye ray has no limit (NaN). The finite-eps midpoint
differs from the limit by O(eps) (fitted order 0.98-1.02, tests/test_refractor.py).

Inverse (apparent -> true point, its conditioning): `_refractor_inverse`.

Layers are supported by the same sums. Per-point failures (point not beyond the last interface, total internal
reflection, b along the eye ray) are NaN rows with a False mask; structural mistakes raise ValueError.
"""

import jax
import jax.numpy as jnp
import numpy as np

import flatport
from flatport._typing import AnyArray, ArrayLike, Bool, Float, Real, RealScalar


def _check_port(port):
    flatport.checks.instance(port, "port", flatport.FlatPort, "flatport.FlatPort")


def _check_baseline(baseline, n_points):
    """None, or a (3,) / (N, 3) direction; its length does not matter (only its direction enters)."""
    if baseline is None:
        return None
    b = flatport.checks.real(baseline, "baseline")
    if b.shape not in ((3,), (n_points, 3)):
        raise ValueError(f"baseline must have shape (3,) or ({n_points}, 3), got {b.shape}")
    if not isinstance(b, jax.core.Tracer):
        bn = np.linalg.norm(np.asarray(b), axis=-1)
        if not np.all(np.isfinite(bn)) or np.any(bn == 0.0):
            raise ValueError("baseline must be a finite non-zero 3-vector (the direction E -> E2)")
    return jnp.broadcast_to(b, (n_points, 3))


def _safe_sqrt(x):
    ok = x > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def _cos2(c0, p, q, nj):
    """cos^2 of the ray angle in a medium of index nj (relative to the camera side), q = p / nj: from p near
    normal incidence, from c0 toward grazing (cos^2 = (c0^2 + nj^2 - 1) / nj^2), where 1 - q^2 would cancel
    (at r = 1 and 89.9 deg it kept 6 digits)."""
    return jnp.where(c0 < p, (c0 * c0 + (nj - 1.0) * (nj + 1.0)) / (nj * nj), (1.0 - q) * (1.0 + q))


def _angles(v, port):
    """For unit eye-ray directions v (N, 3): cos(theta_0), p = sin(theta_0), the radial unit vector, and per
    deeper medium (slabs..., points' medium) cos(theta_j) and tan(theta_j); valid (no TIR, v . n > 0)."""
    n = port.normal
    c0 = v @ n
    radial = v - c0[:, None] * n[None, :]
    p = _safe_sqrt(jnp.sum(radial * radial, axis=-1))
    e_lat = radial / jnp.where(p > 0, p, 1.0)[:, None]
    cos_j, tan_j, ok = _media(c0, p, port)
    return c0, p, e_lat, cos_j, tan_j, ok & (c0 > 0)


def _media(c0, p, port):
    """Per deeper medium (slabs..., points' medium): cos(theta_j), tan(theta_j) (1 and 0 where the ray cannot
    enter), and valid (no total internal reflection anywhere)."""
    ok = jnp.ones_like(c0, dtype=bool)
    cos_j, tan_j = [], []
    for nj in list(port.layer_ratios) + [port.ratio]:
        q = p / nj
        cj2 = _cos2(c0, p, q, nj)
        ok = ok & (cj2 > 0)
        cj = _safe_sqrt(cj2)
        cos_j.append(jnp.where(cj > 0, cj, 1.0))
        tan_j.append(q / jnp.where(cj > 0, cj, 1.0))
    return cos_j, tan_j, ok


def _lateral(c0, p, tan_j, h, port):
    """Distance from the normal through the eye of the point at depth h beyond the last interface."""
    lateral = port.distance * p / jnp.where(c0 > 0, c0, 1.0)
    for k in range(port.n_layers):
        lateral = lateral + port.thicknesses[k] * tan_j[k]
    return lateral + h * tan_j[-1]


def _focal_parts(c0, cos_j, port):
    """(t_T0, t_S0, a_T, a_S): the focal distances are t_T = t_T0 + a_T h, t_S = t_S0 + a_S h (h: depth of
    the point beyond the last interface); t_T0, t_S0 collect the camera side and the slabs."""
    safe_c0 = jnp.where(c0 > 0, c0, 1.0)
    t_s0 = port.distance / safe_c0
    t_t0 = t_s0
    for k in range(port.n_layers):
        L, nk, ck = port.thicknesses[k], port.layer_ratios[k], cos_j[k]
        t_s0 = t_s0 + L / (nk * ck)
        t_t0 = t_t0 + L * safe_c0 * safe_c0 / (nk * ck * ck * ck)
    cw = cos_j[-1]
    a_s = 1.0 / (port.ratio * cw)
    a_t = safe_c0 * safe_c0 / (port.ratio * cw * cw * cw)
    return t_t0, t_s0, a_t, a_s


def _weights(v, port, baseline):
    """(beta_T^2, beta_S^2, valid): squared components of the baseline on e_T and e_S."""
    n = port.normal
    cross = jnp.cross(jnp.broadcast_to(n, v.shape), v)
    sin0 = _safe_sqrt(jnp.sum(cross * cross, axis=-1))
    # On the normal through E (sin0 = 0) the two foci coincide, so any basis across v will do.
    fallback = jnp.cross(v, jnp.where(jnp.abs(v[:, :1]) < 0.9, jnp.eye(3)[0], jnp.eye(3)[1]))
    e_s = jnp.where((sin0 > 0)[:, None], cross / jnp.where(sin0 > 0, sin0, 1.0)[:, None], fallback)
    e_s = e_s / jnp.linalg.norm(e_s, axis=-1, keepdims=True)
    e_t = jnp.cross(v, e_s)
    bt = jnp.sum(baseline * e_t, axis=-1)
    bs = jnp.sum(baseline * e_s, axis=-1)
    bt2, bs2 = bt * bt, bs * bs
    b2 = jnp.sum(baseline * baseline, axis=-1)
    # b (nearly) along the eye ray: both eyes on one ray, the limit does not exist.
    ok = bt2 + bs2 > 1e-24 * b2
    return bt2, bs2, ok


def _combine(t_t, t_s, bt2, bs2):
    """t* = (bT^2/tT + bS^2/tS) / (bT^2/tT^2 + bS^2/tS^2), written without divisions by the t's."""
    num = t_t * t_s * (bt2 * t_s + bs2 * t_t)
    den = bt2 * t_s * t_s + bs2 * t_t * t_t
    return num / jnp.where(den > 0, den, 1.0)


def focal_distances(
    points_in_camera: Real[ArrayLike, "N 3"], port: flatport.FlatPort
) -> tuple[Float[AnyArray, " N"], Float[AnyArray, " N"], Float[AnyArray, "N 3"], Bool[AnyArray, " N"]]:
    """(t_T (N,), t_S (N,), v (N, 3), valid (N,)): tangential and sagittal focal distances from the eye along
    the unit eye ray v of each point (module docstring). Invalid rows NaN."""
    _check_port(port)
    points = flatport.checks.points(points_in_camera, "points_in_camera")
    return _focal_distances(points, port)


def _focal_distances(points, port):
    r0, ok = flatport.refrax_with_mask(points, port)
    r0 = jnp.where(ok[:, None], r0, port.distance * port.normal)
    v = r0 / jnp.linalg.norm(r0, axis=-1, keepdims=True)
    c0, _, _, cos_j, _, ok_a = _angles(v, port)
    h = points @ port.normal - port.far_distance
    t_t0, t_s0, a_t, a_s = _focal_parts(c0, cos_j, port)
    h = jnp.maximum(h, 0.0)
    t_t, t_s = t_t0 + a_t * h, t_s0 + a_s * h
    # beyond float64 (lengths near 1e308, or their products): not a focal distance
    ok = ok & ok_a & jnp.isfinite(t_t) & jnp.isfinite(t_s) & jnp.all(jnp.isfinite(v), axis=-1)
    t_t = jnp.where(ok, t_t, jnp.nan)
    t_s = jnp.where(ok, t_s, jnp.nan)
    return t_t, t_s, jnp.where(ok[:, None], v, jnp.nan), ok


def refractor_with_mask(
    points_in_camera: Real[ArrayLike, "N 3"],
    port: flatport.FlatPort,
    baseline: Real[ArrayLike, "3"] | Real[ArrayLike, "N 3"] | None = None,
) -> tuple[Float[AnyArray, "N 3"], Bool[AnyArray, " N"]]:
    """Apparent points (N, 3) and validity (N,) of `points_in_camera` (N, 3, camera frame, metres).

    baseline=None: the plane refractor (Definition 4), E + t_T v. baseline=b ((3,) or (N, 3), camera frame;
    only its direction matters): the eps -> 0 limit of the common-normal midpoint of the eye rays from E and
    E + eps b, E + t* v with t* the beta-weighted mean of t_T and t_S (module docstring). Layered ports are
    supported. Invalid rows (point not beyond the last interface, b along the eye ray) are NaN.
    """
    _check_port(port)
    points = flatport.checks.points(points_in_camera, "points_in_camera")
    b = _check_baseline(baseline, points.shape[0])
    t_t, t_s, v, ok = _focal_distances(points, port)
    if b is None:
        t = t_t
    else:
        bt2, bs2, ok_b = _weights(jnp.where(ok[:, None], v, port.normal), port, b)
        ok = ok & ok_b
        t = _combine(t_t, t_s, bt2, bs2)
    out = t[:, None] * v
    ok = ok & jnp.all(jnp.isfinite(out), axis=-1)
    return jnp.where(ok[:, None], out, jnp.nan), ok


def refractor(
    points_in_camera: Real[ArrayLike, "N 3"],
    port: flatport.FlatPort,
    baseline: Real[ArrayLike, "3"] | Real[ArrayLike, "N 3"] | None = None,
) -> Float[AnyArray, "N 3"]:
    """(N, 3) apparent points; NaN rows where invalid. See `refractor_with_mask`."""
    return refractor_with_mask(points_in_camera, port, baseline)[0]


def refractor_2d(
    e: RealScalar, r: RealScalar, sx: Real[ArrayLike, "*#B"], sy: Real[ArrayLike, "*#B"]
) -> tuple[Float[AnyArray, "*B"], Float[AnyArray, "*B"]]:
    """Plane refractor (Definition 4) in the paper's 2D frame: eye (e, 0), line x = 0, S = (sx, sy), ratio r.

    Returns (x, y) of S~ (arrays, broadcast), on the side of S: the tangential focus on the ray E -> refrax.
    """
    y, u = flatport.refrax_2d_yu(e, r, sx, sy)  # checks the arguments
    e, r, sx, sy = (jnp.asarray(a, jnp.float64) for a in (e, r, sx, sy))
    l0 = jnp.sqrt(e * e + y * y)
    ax = jnp.abs(sx)
    c0 = e / l0
    l2sq = ax * ax + u * u
    # |RS| cos^2(theta_0) / (r cos^2(theta_w)) with cos(theta_w) = |sx| / |RS|.
    lam = jnp.sqrt(l2sq) * l2sq * c0 * c0 / (r * ax * ax)
    lam = jnp.where(ax > 0, lam, 0.0)
    return jnp.sign(sx) * lam * c0, y + lam * y / l0
