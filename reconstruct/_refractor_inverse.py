"""The inverse refractor: the true point behind an apparent one (seed section 7; `_refractor` for the
frames, the focal distances and the two-eye limit t*).

Along a fixed eye ray t_T and t_S are affine in the depth h beyond the last interface, and t*(h) is increasing
for every baseline when 1/3.73 < cos(theta_w) / cos(theta_0) < 3.73 = sqrt(7 + sqrt(48)) (air to water:
theta_0 below ~74 deg). Beyond that a mixed baseline can give up to three depths with one apparent point;
the inverse returns the shallowest.

Conditioning. The apparent point A fixes the eye-ray angle to ~eps and |A| to ~eps |A|; the true point moves
with the angle directly and through the depth, which shifts by (eps |A|) / (dt/dh). Behind a tiny port,
grazing rays have dt/dh ~ 1e-23: no float64 inverse can recover h there. `refractor_inverse_error` is this
first-order estimate (eps times the inverse's relative condition number; tests/test_refractor.py checks it
bounds the measured sensitivity), and rows above `max_rel_error` are NaN with a False mask.
"""

import jax
import jax.numpy as jnp
import numpy as np

import flatport
from flatport._typing import AnyArray, ArrayLike, Bool, Float, Real

from ._refractor import (
    _angles,
    _check_baseline,
    _check_port,
    _combine,
    _focal_parts,
    _lateral,
    _media,
    _weights,
)

_BISECTION_STEPS = 64  # halves the bracket to below float64 resolution for any bracket width
_END_ROOT_EPS = 8.0  # |t* - tau| at a bracket end below this many eps * tau: the end is the root
# Relative width (to the apparent distance) below which the depth bracket of a baseline is taken as its midpoint.
NARROW_BRACKET_REL = 1e-10
# Default of refractor_inverse's max_rel_error: rows whose true point the apparent point fixes only to worse
# than this (relative to its distance, from float64 rounding of A alone) are NaN, mask False.
MAX_INVERSE_REL_ERROR = 1e-3
_EPS = float(np.finfo(np.float64).eps)


def _shallowest_depth(tau, t_t0, t_s0, a_t, a_s, bt2, bs2, h_t, h_s):
    """Smallest h >= 0 with t*(h) = tau (NaN if none). Every root lies between h_t and h_s (t* is a mean of
    t_T and t_S). t*(h) - tau has the sign of the cubic G(h) = tT tS (bT2 tS + bS2 tT) - tau (bT2 tS^2 +
    bS2 tT^2); the roots of G' split that bracket into at most three monotone pieces, each bisected."""

    def g(hh):  # hh (k, N): a value of h per piece and row; the row's coefficients broadcast over pieces
        row = lambda x: x[None]  # noqa: E731
        return _combine(row(t_t0) + row(a_t) * hh, row(t_s0) + row(a_s) * hh, row(bt2), row(bs2)) - row(tau)

    # G's coefficients (t_T = P + a h, t_S = Q + c h), from products of linear polynomials.
    P, a, Q, c = t_t0, a_t, t_s0, a_s
    m = (P * Q, P * c + a * Q, a * c)
    w = (bt2 * Q + bs2 * P, bt2 * c + bs2 * a)
    g1 = m[0] * w[1] + m[1] * w[0] - tau * (2.0 * bt2 * Q * c + 2.0 * bs2 * P * a)
    g2 = m[1] * w[1] + m[2] * w[0] - tau * (bt2 * c * c + bs2 * a * a)
    g3 = m[2] * w[1]
    # Roots of G' = g1 + 2 g2 h + 3 g3 h^2 (g3 > 0), the stable quadratic formula.
    disc = g2 * g2 - 3.0 * g3 * g1
    sq = jnp.sqrt(jnp.where(disc > 0, disc, 0.0))
    qq = -(g2 + jnp.where(g2 >= 0, sq, -sq))
    r1 = qq / (3.0 * g3)
    r2 = g1 / jnp.where(qq != 0, qq, 1.0)
    lo = jnp.maximum(jnp.minimum(h_t, h_s), 0.0)
    hi = jnp.maximum(h_t, h_s)
    crit_a = jnp.where(disc > 0, jnp.minimum(r1, r2), hi)
    crit_b = jnp.where(disc > 0, jnp.maximum(r1, r2), hi)
    ends = [lo, jnp.clip(crit_a, lo, hi), jnp.clip(crit_b, lo, hi), hi]
    a0 = jnp.stack(ends[:3])
    b0 = jnp.stack(ends[1:])
    g_a, g_b = g(a0), g(b0)
    change = jnp.sign(g_a) != jnp.sign(g_b)
    # A root on an end of a piece (a nearly pure tangential or sagittal baseline puts it at h_t or h_s) can
    # round to either sign there: within the rounding of t* - tau, the end is the root.
    tol = (_END_ROOT_EPS * _EPS * tau)[None]
    at_a, at_b = jnp.abs(g_a) <= tol, jnp.abs(g_b) <= tol

    def body(_, bounds):
        lo_, hi_ = bounds
        mid = 0.5 * (lo_ + hi_)
        same = (jnp.sign(g(mid)) == jnp.sign(g_a)) & (g_a != 0)
        return jnp.where(same, mid, lo_), jnp.where(same, hi_, mid)

    lo_f, hi_f = jax.lax.fori_loop(0, _BISECTION_STEPS, body, (a0, b0))
    roots = jnp.where(at_a, a0, jnp.where(change, 0.5 * (lo_f + hi_f), jnp.where(at_b, b0, jnp.inf)))
    roots = jnp.where(hi >= lo, roots, jnp.inf)
    best = jnp.min(roots, axis=0)
    return jnp.where(jnp.isfinite(best), best, jnp.nan)


def _t_of(theta, h, port, bt2, bs2):
    """t (tangential, or the baseline's t*), X's (axial, lateral) coordinates and t_T - t_S as functions of
    the eye ray's angle theta to n and the depth h: what _inverse_error differentiates."""
    c0, p = jnp.cos(theta), jnp.sin(theta)
    cos_j, tan_j, _ = _media(c0, p, port)
    t_t0, t_s0, a_t, a_s = _focal_parts(c0, cos_j, port)
    t_t, t_s = t_t0 + a_t * h, t_s0 + a_s * h
    if bt2 is None:
        t = t_t
    else:
        t = jnp.where(bs2 == 0, t_t, jnp.where(bt2 == 0, t_s, _combine(t_t, t_s, bt2, bs2)))
    return t, port.far_distance + h, _lateral(c0, p, tan_j, h, port), t_t - t_s


def _inverse_error(tau, theta, h, port, bt2, bs2, b_over_cross, dh_extra):
    """(relative error of X, absolute error of h) to first order from a relative perturbation eps of the
    apparent point A. A fixes theta to ~eps rad, tau to ~eps tau, and (with a baseline) the weights of t_T
    and t_S to ~eps / (share of b across v). h solves t(theta, h) = tau, so along theta the true point moves
    by J_theta = dX/dtheta - dX/dh (dt/dtheta) / (dt/dh) (the two paths partly cancel: at r = 1 the map is
    the identity), and with tau or the weights by dX/dh / (dt/dh). dh_extra: a bracket taken at its
    midpoint. Unbounded where A carries no depth (dt/dh -> 0) or at a fold of t*(h)."""
    ones, zeros = jnp.ones_like(theta), jnp.zeros_like(theta)
    f = lambda th, hh: _t_of(th, hh, port, bt2, bs2)
    (_, ax, lat, split), (dt_th, dax_th, dlat_th, _) = jax.jvp(f, (theta, h), (ones, zeros))
    _, (dt_h, dax_h, dlat_h, _) = jax.jvp(f, (theta, h), (zeros, ones))
    inv_dt_h = 1.0 / jnp.maximum(jnp.abs(dt_h), 1e-300)
    slope = dt_th * jnp.sign(dt_h) * inv_dt_h  # (dt/dtheta) / (dt/dh) = -dh/dtheta at fixed tau
    j_theta = jnp.hypot(dax_th - dax_h * slope, dlat_th - dlat_h * slope)
    dtau = _EPS * tau
    if bt2 is not None:
        dtau = dtau + _EPS * jnp.abs(split) * b_over_cross
    x_per_h = jnp.hypot(dax_h, dlat_h)
    dx = _EPS * j_theta + (dtau * inv_dt_h + dh_extra) * x_per_h + _EPS * jnp.hypot(ax, lat)
    # h itself (for the on-interface test) moves with theta as well
    dh = (dtau + _EPS * jnp.abs(dt_th)) * inv_dt_h + dh_extra
    return dx / jnp.maximum(jnp.hypot(ax, lat), 1e-300), dh


def _inverse(apparent_points, port, baseline):
    """(true points, valid, estimated relative error) before any max_rel_error screen."""
    _check_port(port)
    app = flatport.checks.points(apparent_points, "apparent_points")
    b = _check_baseline(baseline, app.shape[0])
    tau = jnp.linalg.norm(app, axis=-1)
    ok = tau > 0
    v = app / jnp.where(ok, tau, 1.0)[:, None]
    c0, p, e_lat, cos_j, tan_j, ok_a = _angles(v, port)
    ok = ok & ok_a
    t_t0, t_s0, a_t, a_s = _focal_parts(c0, cos_j, port)
    h_t = (tau - t_t0) / a_t
    bt2 = bs2 = b_over_cross = None
    dh_extra = jnp.zeros_like(tau)
    if b is None:
        h = h_t
    else:
        bt2, bs2, ok_b = _weights(v, port, b)
        ok = ok & ok_b
        h_s = (tau - t_s0) / a_s
        h = _shallowest_depth(tau, t_t0, t_s0, a_t, a_s, bt2, bs2, h_t, h_s)
        # Pure tangential / sagittal baselines: the closed forms are exact (the root is a bracket end, which
        # the bisection may miss by rounding).
        h = jnp.where(bs2 == 0, h_t, jnp.where(bt2 == 0, h_s, h))
        # At r -> 1 the tangential and sagittal depths merge and the bracket [h_t, h_s] shrinks below the
        # rounding of t*(h) - tau, so the bisection sees no sign change. Any depth in so narrow a bracket is
        # the answer to within its width.
        narrow = (jnp.abs(h_t - h_s) <= NARROW_BRACKET_REL * tau) & ~jnp.isfinite(h)
        h = jnp.where(narrow, 0.5 * (h_t + h_s), h)
        dh_extra = jnp.where(narrow, 0.5 * jnp.abs(h_t - h_s), 0.0)
        ok = ok & jnp.isfinite(h)
        b_over_cross = jnp.sqrt(jnp.sum(b * b, axis=-1) / jnp.where(ok_b, bt2 + bs2, 1.0))
    theta = jnp.arctan2(p, c0)
    h0 = jnp.where(jnp.isfinite(h), jnp.maximum(h, 0.0), 0.0)
    err, dh = _inverse_error(tau, theta, h0, port, bt2, bs2, b_over_cross, dh_extra)
    # h below 0 by no more than its own rounding error: a point on the last interface, returned at h = 0 (up
    # to ~4x its estimate off); with dh huge, a depth A does not fix, which max_rel_error screens.
    ok = ok & (h >= -jnp.maximum(4.0 * dh, 1e-12 * tau))
    h = jnp.maximum(h, 0.0)
    lateral = _lateral(c0, p, tan_j, h, port)
    pts = (port.far_distance + h)[:, None] * port.normal[None, :] + lateral[:, None] * e_lat
    ok = ok & jnp.all(jnp.isfinite(pts), axis=-1)  # beyond float64 is not a point
    return pts, ok, jnp.where(ok, err, jnp.nan)


def _check_max_rel_error(max_rel_error):
    if isinstance(max_rel_error, jax.core.Tracer):
        if not jnp.issubdtype(max_rel_error.dtype, jnp.floating) or max_rel_error.shape != ():
            raise TypeError(
                f"max_rel_error must be a real scalar, got {max_rel_error.dtype}{max_rel_error.shape}"
            )
        return max_rel_error  # traced: the comparison below works as it is
    if isinstance(max_rel_error, bool) or not isinstance(
        max_rel_error, (int, float, np.floating, np.integer)
    ):
        raise TypeError(f"max_rel_error must be a number, got {type(max_rel_error).__name__}")
    if not max_rel_error > 0:
        raise ValueError(
            f"max_rel_error must be > 0 (a relative error; inf keeps every row), got {max_rel_error}"
        )
    return float(max_rel_error)


def refractor_inverse_with_mask(
    apparent_points: Real[ArrayLike, "N 3"],
    port: flatport.FlatPort,
    baseline: Real[ArrayLike, "3"] | Real[ArrayLike, "N 3"] | None = None,
    *,
    max_rel_error: float = MAX_INVERSE_REL_ERROR,
) -> tuple[Float[AnyArray, "N 3"], Bool[AnyArray, " N"]]:
    """True points (N, 3) and validity (N,) whose refractor image (same port, baseline) is `apparent_points`.

    The apparent point fixes the eye ray v = A / |A|, hence every ray angle; the focal distances are affine in
    the unknown depth h (t_i = t_i0 + a_i h), so t_T = |A| or t_S = |A| are solved in closed form; a general
    baseline solves t*(h) = |A| by bisection between those two depths (t* lies between t_T and t_S). Invalid
    rows: eye ray away from the port, total internal reflection, no depth h >= 0 (apparent point in front of
    the apparent position of the last interface), b along the ray, and rows whose true point the apparent
    point does not determine: estimated relative error (`refractor_inverse_error`) above `max_rel_error`
    (grazing rays behind a tiny port, a fold of t*(h)). max_rel_error=inf keeps every row that has a depth.
    """
    max_rel_error = _check_max_rel_error(max_rel_error)
    pts, ok, err = _inverse(apparent_points, port, baseline)
    ok = ok & (err <= max_rel_error)
    return jnp.where(ok[:, None], pts, jnp.nan), ok


def refractor_inverse_error(
    apparent_points: Real[ArrayLike, "N 3"],
    port: flatport.FlatPort,
    baseline: Real[ArrayLike, "3"] | Real[ArrayLike, "N 3"] | None = None,
) -> Float[AnyArray, " N"]:
    """(N,) estimated relative error of `refractor_inverse` from float64 rounding of the apparent points alone
    (first order: how far a relative change of eps in A moves the true point, over its distance): eps times
    the inverse's relative condition number. NaN where the inverse has no depth at all."""
    return _inverse(apparent_points, port, baseline)[2]


def refractor_inverse(
    apparent_points: Real[ArrayLike, "N 3"],
    port: flatport.FlatPort,
    baseline: Real[ArrayLike, "3"] | Real[ArrayLike, "N 3"] | None = None,
    *,
    max_rel_error: float = MAX_INVERSE_REL_ERROR,
) -> Float[AnyArray, "N 3"]:
    """(N, 3) true points; NaN rows where invalid. See `refractor_inverse_with_mask`."""
    return refractor_inverse_with_mask(apparent_points, port, baseline, max_rel_error=max_rel_error)[0]
