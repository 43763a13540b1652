"""OpenCV lens distortion on normalised image coordinates, its inverse and its valid range.

Coefficients in OpenCV's order, dist = (k1, k2, p1, p2[, k3[, k4, k5, k6]]) (length 0, 4, 5 or 8;
missing ones are zero). For undistorted normalised (x, y) (= X/Z, Y/Z in the camera frame),
s = x^2 + y^2 and
    R(s) = P(s) / Q(s) = (1 + k1 s + k2 s^2 + k3 s^3) / (1 + k4 s + k5 s^2 + k6 s^3)
    x_d  = x R + 2 p1 x y + p2 (s + 2 x^2)
    y_d  = y R + p1 (s + 2 y^2) + 2 p2 x y.
This is cv2.projectPoints' formula (without thin prism / tilt terms).

Valid range. The radial map g(rho) = rho R(rho^2) must be increasing. With s = rho^2,
g'(rho) = N(s) / Q(s)^2, N = (P + 2 s P') Q - 2 s P Q', a degree-6 polynomial with N(0) = Q(0) = 1.
The valid radius is sqrt(s_c), s_c the first s > 0 where N(s) <= 0 or Q(s) <= 0 (inf if none,
searched up to s = 1e150, i.e. far beyond 90 degrees). A point is valid iff x^2 + y^2 < s_c.

How s_c is found (jit-compatible, exact to one ulp, no eigenvalues, so also on GPU): by Rolle, the
sign changes of p^(k+1) split [0, inf) into intervals on which p^(k) is monotone, so each holds at
most one root of p^(k). Going from the 5th derivative (linear) down to p itself, each level's roots
are found by bisection on the float64 bit pattern (64 halvings reach adjacent floats over any
range), and the first interval where p ends <= 0 holds the first root (a touching double root sits
on a breakpoint and is caught too). Polynomial roots via companion eigenvalues would be
inaccurate for the near-double roots that matter here and are CPU-only in JAX.

`distort` is plain (no masking, no NaN) so that the camera can mask once; `distort_with_mask` adds
the validity mask and NaN rows. `undistort` inverts by a bracketed Newton solve of the radial map
(start) followed by full 2D Newton with the exact Jacobian; its derivatives come from the implicit
function theorem (custom_jvp), not from the iterations.
"""

from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.custom_derivatives import SymbolicZero

from . import _checks as checks
from . import _config  # noqa: F401
from ._typing import ArrayLike, Bool, Float, Real, RealScalar

_ACCEPTED_LENGTHS = (0, 4, 5, 8)
# Upper end of the valid-radius search, in s = rho^2; polynomial values may overflow to +-inf
# there, which keeps their sign (coefficients are finite and s > 0, so no inf - inf or 0 * inf).
_S_MAX = 1e150
# Convergence check of `undistort`: the next Newton step (an estimate of the error in x) relative
# to max(1, |x|). Converged solves reach ~1e-16 times the condition number of the Jacobian.
_STEP_TOL = 1e-12
# Upper end of undistort's step counts (they run in a loop; beyond ~20 nothing changes).
MAX_UNDISTORT_STEPS = 1000


def validate_dist(dist: Real[ArrayLike, "..."] | None) -> Float[Array, "8"]:
    """Check OpenCV distortion coefficients; return them zero-padded to a float64 array (8,).

    Accepts None or shapes (n,), (1, n), (n, 1) with n in (0, 4, 5, 8). Finiteness is checked
    whenever dist is concrete (not inside jit/vmap/grad tracing).
    """
    if dist is None:
        return jax.device_put(np.zeros(8))
    d = checks.real(dist, "dist")
    shape = d.shape
    if d.ndim == 2 and 1 in shape:
        d = d.reshape(-1)
    if d.ndim != 1 or d.shape[0] not in _ACCEPTED_LENGTHS:
        raise ValueError(
            f"dist must be a vector of length 0, 4, 5 or 8 (k1, k2, p1, p2[, k3[, k4, k5, k6]]); "
            f"got shape {shape}"
        )
    v = checks.concrete_values(d)
    if v is not None and not np.all(np.isfinite(v)):
        raise ValueError(f"dist must be finite, got {v.tolist()}")
    if v is not None:  # concrete: padded on the host, no JAX dispatch
        return jax.device_put(np.concatenate([v.reshape(-1), np.zeros(8 - d.shape[0])]))
    return jnp.concatenate([d, jnp.zeros(8 - d.shape[0])])


def _radial(s, d):
    """P(s), Q(s), P'(s), Q'(s) of the rational radial factor R = P / Q."""
    k1, k2, k3, k4, k5, k6 = d[0], d[1], d[4], d[5], d[6], d[7]
    p = 1.0 + s * (k1 + s * (k2 + s * k3))
    q = 1.0 + s * (k4 + s * (k5 + s * k6))
    dp = k1 + s * (2.0 * k2 + s * 3.0 * k3)
    dq = k4 + s * (2.0 * k5 + s * 3.0 * k6)
    return p, q, dp, dq


@jax.jit
def _distort_raw(xy, d):
    return _distort_formula(xy, d)


def _distort_stack(xy, d):
    return jnp.stack(_distort_columns(xy[..., 0], xy[..., 1], d), axis=-1)


@jax.custom_jvp
def _distort_formula(xy, d):
    """The distortion of xy (..., 2), whose JVP in xy is the analytic 2x2 Jacobian (`_jacobian_raw`) times
    the tangent: a calibration pushes G + 6 tangents through every corner's distortion, and forward mode
    through the rational polynomial cost ~10x the flops of the 2x2 product per tangent (it was half of
    every LM step). The JVP in d (not symbolically zero only where the coefficients are differentiated) is
    plain forward mode through the formula."""
    return _distort_stack(xy, d)


def _distort_formula_jvp(primals, tangents):
    xy, d = primals
    t_xy, t_d = tangents
    out = _distort_stack(xy, d)
    t_out = jnp.zeros_like(out)
    if not isinstance(t_xy, SymbolicZero):
        j00, j01, j11 = _jacobian_raw(xy, d)
        tx, ty = t_xy[..., 0], t_xy[..., 1]
        t_out = t_out + jnp.stack([j00 * tx + j01 * ty, j01 * tx + j11 * ty], axis=-1)
    if not isinstance(t_d, SymbolicZero):
        t_out = t_out + jax.jvp(lambda dv: _distort_stack(xy, dv), (d,), (t_d,))[1]
    return out, t_out


_distort_formula.defjvp(_distort_formula_jvp, symbolic_zeros=True)


def _distort_columns(x, y, d):
    """The distortion on separate x and y columns (lets the camera keep one fused kernel)."""
    p1, p2 = d[2], d[3]
    s = x * x + y * y
    p, q, _, _ = _radial(s, d)
    radial = p / q
    a1 = 2.0 * x * y
    xd = x * radial + p1 * a1 + p2 * (s + 2.0 * x * x)
    yd = y * radial + p1 * (s + 2.0 * y * y) + p2 * a1
    return xd, yd


def _jacobian_raw(xy, d):
    """The symmetric 2x2 Jacobian d(x_d, y_d)/d(x, y) as its entries (J00, J01, J11)."""
    x, y = xy[..., 0], xy[..., 1]
    p1, p2 = d[2], d[3]
    s = x * x + y * y
    p, q, dp, dq = _radial(s, d)
    radial = p / q
    radial_s = (dp * q - p * dq) / (q * q)
    j00 = radial + 2.0 * x * x * radial_s + 2.0 * p1 * y + 6.0 * p2 * x
    j01 = 2.0 * x * y * radial_s + 2.0 * p1 * x + 2.0 * p2 * y
    j11 = radial + 2.0 * y * y * radial_s + 6.0 * p1 * y + 2.0 * p2 * x
    return j00, j01, j11


def distort(xy: Real[ArrayLike, "N 2"], dist: Real[ArrayLike, "..."] | None) -> Float[Array, "N 2"]:
    """Undistorted normalised coordinates xy (N, 2) -> distorted normalised (N, 2).

    Plain formula, no validity masking (see `distort_with_mask`). Differentiable in xy and dist.
    """
    return _distort_raw(checks.points(xy, "xy", 2), validate_dist(dist))


# ---------------------------------------------------------------- valid radius


class _Ops:
    """The array library of the valid-radius search: jax.numpy and lax for the kernels, numpy and Python loops
    on the host (`valid_s_host`: the same search without a compilation, for one-off concrete lenses)."""

    def __init__(self, xp, fori_loop, as_int, as_float):
        self.xp, self.fori_loop, self.as_int, self.as_float = xp, fori_loop, as_int, as_float


def _host_fori(lo, hi, body, init):
    for i in range(lo, hi):
        init = body(i, init)
    return init


_JAX = _Ops(
    jnp,
    lax.fori_loop,
    lambda v: lax.bitcast_convert_type(v, jnp.int64),
    lambda v: lax.bitcast_convert_type(v, jnp.float64),
)
_HOST = _Ops(
    np,
    _host_fori,
    lambda v: np.asarray(v, np.float64).view(np.int64),
    lambda v: np.asarray(v, np.int64).view(np.float64),
)


def _valid_polys(d, xp=jnp):
    """Ascending coefficients (2, 7) of N(s) (sign of g') and Q(s) (denominator)."""
    z = xp.zeros(())
    p = xp.stack([xp.ones(()), d[0], d[1], d[4]])
    q = xp.stack([xp.ones(()), d[5], d[6], d[7]])
    a = p * xp.arange(1.0, 8.0, 2.0)  # P + 2 s P'
    dq = xp.stack([d[5], 2.0 * d[6], 3.0 * d[7]])
    n = xp.convolve(a, q) - 2.0 * xp.concatenate([z[None], xp.convolve(p, dq)])
    return xp.stack([n, xp.concatenate([q, xp.zeros(3)])])


def _polyval(c, s, xp=jnp):
    """Ascending coefficients c (..., 7) at s (..., m) -> (..., m), Horner."""
    acc = xp.broadcast_to(c[..., -1:], xp.shape(s))
    for i in range(c.shape[-1] - 2, -1, -1):
        acc = acc * s + c[..., i : i + 1]
    return acc


def _bisect(c, lo, hi, ops=_JAX):
    """Per interval, the first float in (lo, hi] where sign(p) differs from sign(p(lo)).

    Bisection on the int64 bit pattern of non-negative floats (ordered like the floats).
    """
    xp = ops.xp
    sign_lo = xp.sign(_polyval(c, lo, xp))

    def step(_, state):
        lo_b, hi_b = state
        mid_b = lo_b + (hi_b - lo_b) // 2
        same = xp.sign(_polyval(c, ops.as_float(mid_b), xp)) == sign_lo
        return xp.where(same, mid_b, lo_b), xp.where(same, hi_b, mid_b)

    _, hi_b = ops.fori_loop(0, 64, step, (ops.as_int(lo), ops.as_int(hi)))
    return ops.as_float(hi_b)


def _first_nonpositive(c, ops=_JAX):
    """First s in (0, _S_MAX] with p(s) <= 0 for ascending coefficients c (B, 7), p(0) > 0; else inf.

    Breakpoints are kept padded to 6 per polynomial (padding _S_MAX gives empty intervals).
    """
    xp = ops.xp
    derivs = [c]
    for _ in range(5):
        derivs.append(
            xp.concatenate([derivs[-1][:, 1:] * xp.arange(1.0, 7.0)[None, :], derivs[-1][:, :1] * 0], 1)
        )
    derivs = xp.stack(derivs)  # (6, B, 7): p, p', ..., p^(5)
    zero = xp.zeros((c.shape[0], 1))
    top = xp.full((c.shape[0], 1), _S_MAX)

    def level(i, breaks):  # roots of p^(5 - i), isolated by those of p^(6 - i)
        ck = derivs[5 - i]
        lo = xp.concatenate([zero, breaks], 1)
        hi = xp.concatenate([breaks, top], 1)
        plo, phi = _polyval(ck, lo, xp), _polyval(ck, hi, xp)
        # Extra breakpoints (a zero at an endpoint) are harmless; missing ones are not.
        change = xp.sign(plo) != xp.sign(phi)
        root = xp.where(plo == 0, lo, _bisect(ck, lo, hi, ops))
        return xp.sort(xp.where(change, root, _S_MAX), axis=1)[:, :6]

    breaks = ops.fori_loop(0, 5, level, xp.full((c.shape[0], 6), _S_MAX))
    lo = xp.concatenate([zero, breaks], 1)
    hi = xp.concatenate([breaks, top], 1)
    hit = _polyval(c, hi, xp) <= 0
    return xp.min(xp.where(hit, _bisect(c, lo, hi, ops), xp.inf), axis=1)


def valid_s_host(dist):
    """`_valid_s` of concrete coefficients (any length validate_dist takes) on the host: a float, no JAX.
    Cached per lens (the search takes ~10 ms; cameras, undistortions and fits of one lens share it)."""
    d = np.zeros(8)
    flat = np.asarray(dist if dist is not None else (), np.float64).reshape(-1)
    d[: flat.size] = flat
    return _valid_s_of(*d.tolist())


@lru_cache(maxsize=256)
def _valid_s_of(*coefficients):
    with np.errstate(over="ignore", invalid="ignore"):  # polynomials at _S_MAX, as in the kernels
        return float(np.min(_first_nonpositive(_valid_polys(np.array(coefficients), np), _HOST)))


@jax.jit
def _valid_s(d):
    """s_c = (valid radius)^2 for padded coefficients d (8,); no gradient."""
    d = lax.stop_gradient(d)
    return jnp.min(_first_nonpositive(_valid_polys(d)))


@jax.custom_jvp
def _valid_radius(d):
    return jnp.sqrt(_valid_s(d))


@_valid_radius.defjvp
def _valid_radius_jvp(primals, tangents):
    # Implicit function theorem at the root: F(s_c; d) = 0  =>  ds_c = -F_d dd / F_s.
    (d,), (dd,) = primals, tangents
    polys = _valid_polys(d)
    roots = _first_nonpositive(lax.stop_gradient(polys))
    which = jnp.argmin(roots)
    s = roots[which]
    finite = jnp.isfinite(s)
    s_safe = jnp.where(finite, s, 1.0)
    f_d = jax.jvp(lambda dv: _polyval(_valid_polys(dv)[which], s_safe[None])[0], (d,), (dd,))[1]
    c = polys[which]
    f_s = _polyval(c[1:] * jnp.arange(1.0, 7.0), s_safe[None])[0]
    ok = finite & (f_s != 0)
    ds = jnp.where(ok, -f_d / jnp.where(ok, f_s, 1.0), 0.0)
    return jnp.sqrt(s), ds / (2.0 * jnp.sqrt(s_safe))


_valid_radius_jit = jax.jit(_valid_radius)


def distortion_valid_radius(dist: Real[ArrayLike, "..."] | None) -> Float[Array, ""]:
    """First critical undistorted normalised radius rho_c of the radial map (scalar; inf if none).

    Points with x^2 + y^2 < rho_c^2 are valid. Differentiable in dist (implicit function theorem).
    """
    d = validate_dist(dist)
    v = checks.concrete_values(d)
    if v is not None:  # concrete: the same search on the host, no compilation
        return jax.device_put(np.sqrt(np.float64(valid_s_host(v))))
    return _valid_radius_jit(d)


def distort_with_mask(
    xy: Real[ArrayLike, "N 2"], dist: Real[ArrayLike, "..."] | None, valid_radius: RealScalar | None = None
) -> tuple[Float[Array, "N 2"], Bool[Array, " N"]]:
    """`distort` plus validity: returns (xy_d (N, 2) with NaN rows where invalid, valid (N,) bool).

    valid_radius: optional precomputed `distortion_valid_radius(dist)` (saves the root search).
    """
    xy = checks.points(xy, "xy", 2)
    d = validate_dist(dist)
    s_c = _valid_s_arg(d, valid_radius)
    s = jnp.sum(xy * xy, axis=-1)
    valid = (s < s_c) & jnp.all(jnp.isfinite(xy), axis=-1)
    xy_d = _distort_raw(jnp.where(valid[..., None], xy, 0.0), d)
    return jnp.where(valid[..., None], xy_d, jnp.nan), valid


# ---------------------------------------------------------------- inverse


def _solve_radial(rho_d, d, s_c, steps):
    """rho in [0, rho_c) with g(rho) = rho_d > 0, by Newton on log g(rho) = log rho_d in log rho.

    log g is close to linear in log rho for polynomial-like R (one step is exact for a power law),
    so far starts converge fast. Safeguards as in rtsafe: a bracket [lo, hi] on rho, and a
    bisection whenever the Newton step leaves it or |log g - log rho_d| did not halve.
    """
    lo = jnp.zeros_like(rho_d)
    hi = jnp.full_like(rho_d, jnp.sqrt(s_c))
    rho = jnp.where(rho_d < hi, rho_d, 0.5 * hi)

    def step(_, state):
        rho, lo, hi, err_prev = state
        s = rho * rho
        p, q, dp, dq = _radial(s, d)
        radial = p / q
        f = rho * radial - rho_d
        slope = 1.0 + 2.0 * s * (dp * q - p * dq) / (p * q)  # d log g / d log rho
        lo = jnp.where(f < 0, rho, lo)
        hi = jnp.where(f > 0, rho, hi)
        ok = (slope > 0) & (radial > 0)
        log_ratio = jnp.log(jnp.where(ok, rho * radial / rho_d, 1.0))
        newton = rho * jnp.exp(-log_ratio / jnp.where(ok, slope, 1.0))
        err = jnp.where(ok, jnp.abs(log_ratio), jnp.inf)
        accept = ok & (newton >= lo) & (newton <= hi) & (err <= 0.5 * err_prev)
        # hi = inf only when g is increasing and unbounded: expand instead of bisecting.
        fallback = jnp.where(jnp.isfinite(hi), 0.5 * (lo + hi), jnp.maximum(2.0 * rho, rho_d))
        rho = jnp.where(f == 0, rho, jnp.where(accept, newton, fallback))
        return rho, lo, hi, jnp.where(accept, err, jnp.inf)

    init = (rho, lo, hi, jnp.full_like(rho_d, jnp.inf))
    return lax.fori_loop(0, steps, step, init)[0]


def _newton_step(x, xy_d, d, s_c=None):
    """One 2D Newton step. With s_c, a step that would leave the valid disk |x|^2 < s_c goes half
    way to its edge instead, so iterates cannot jump across the fold to an outer preimage."""
    j00, j01, j11 = _jacobian_raw(x, d)
    r = _distort_raw(x, d) - xy_d
    det = j00 * j11 - j01 * j01
    delta = jnp.stack([j11 * r[..., 0] - j01 * r[..., 1], j00 * r[..., 1] - j01 * r[..., 0]], -1)
    delta = delta / det[..., None]
    new = x - delta
    if s_c is None:
        return new
    outside = jnp.sum(new * new, axis=-1) >= s_c
    # alpha with |x - alpha delta|^2 = s_c: a alpha^2 - 2 b alpha - c = 0, c > 0 (x inside).
    a = jnp.sum(delta * delta, axis=-1)
    b = jnp.sum(x * delta, axis=-1)
    c = jnp.where(outside, s_c - jnp.sum(x * x, axis=-1), 1.0)
    root = jnp.sqrt(b * b + a * c)
    edge = jnp.where(b >= 0, (b + root) / jnp.where(a > 0, a, 1.0), c / (root - b))
    alpha = jnp.where(outside, 0.5 * edge, 1.0)
    return x - alpha[..., None] * delta


@partial(jax.custom_jvp, nondiff_argnums=(3, 4))
def _undistort_core(xy_d, d, s_c, radial_steps, steps):
    rho_d = jnp.sqrt(jnp.sum(xy_d * xy_d, axis=-1))
    rho = _solve_radial(rho_d, d, s_c, radial_steps)
    scale = jnp.where(rho_d > 0, rho / jnp.where(rho_d > 0, rho_d, 1.0), 1.0)
    x = xy_d * scale[..., None]
    return lax.fori_loop(0, steps, lambda _, x: _newton_step(x, xy_d, d, s_c), x)


@_undistort_core.defjvp
def _undistort_core_jvp(radial_steps, steps, primals, tangents):
    # Implicit function theorem: distort(x; d) = x_d  =>  J dx = dx_d - (d distort / d d) dd.
    xy_d, d, s_c = primals
    dxy_d, dd, _ = tangents  # the solution does not depend on s_c (it only brackets)
    x = _undistort_core(xy_d, d, s_c, radial_steps, steps)
    ok = jnp.all(jnp.isfinite(x), axis=-1)
    x_safe = jnp.where(ok[..., None], x, 0.0)
    j00, j01, j11 = _jacobian_raw(x_safe, d)
    det = j00 * j11 - j01 * j01
    ok = ok & (det > 0)
    det = jnp.where(ok, det, 1.0)
    rhs = dxy_d - jax.jvp(lambda dv: _distort_raw(x_safe, dv), (d,), (dd,))[1]
    dx = (j11 * rhs[..., 0] - j01 * rhs[..., 1]) / det
    dy = (j00 * rhs[..., 1] - j01 * rhs[..., 0]) / det
    return x, jnp.where(ok[..., None], jnp.stack([dx, dy], axis=-1), 0.0)


def undistort(
    xy_d: Real[ArrayLike, "N 2"],
    dist: Real[ArrayLike, "..."] | None,
    iterations: int = 10,
    radial_iterations: int = 12,
    valid_radius: RealScalar | None = None,
) -> tuple[Float[Array, "N 2"], Bool[Array, " N"]]:
    """Distorted normalised coordinates xy_d (N, 2) -> undistorted (N, 2), and validity (N,) bool.

    Bracketed Newton on the radial map (radial_iterations steps) gives the start, then `iterations`
    full 2D Newton steps with the exact Jacobian, kept inside the valid disk. A point is valid iff
    its preimage lies inside the valid radius, the Jacobian there has positive determinant and the
    next Newton step is <= 1e-12 max(1, |x|) (so valid points are accurate to ~1e-12); invalid
    rows are NaN. Defaults converge everywhere in tests up to 0.99 of the valid radius (fewer
    steps suffice well inside it). Gradients w.r.t. xy_d and dist are exact (implicit function
    theorem), not propagated through the iterations.
    valid_radius: optional precomputed `distortion_valid_radius(dist)`.
    """
    xy_d = checks.points(xy_d, "xy_d", 2)
    d = validate_dist(dist)
    s_c = _valid_s_arg(d, valid_radius)
    steps = checks.integer(iterations, "iterations", 0, MAX_UNDISTORT_STEPS)
    radial = checks.integer(radial_iterations, "radial_iterations", 1, MAX_UNDISTORT_STEPS)
    return _undistort_impl(xy_d, d, s_c, radial, steps)


def _valid_s_arg(d, valid_radius):
    """s_c = valid radius squared: from the argument (a scalar > 0, inf for none) or searched from d."""
    if valid_radius is None:
        v = checks.concrete_values(d)
        if v is not None:  # concrete: the search on the host (no compilation)
            return jax.device_put(np.float64(valid_s_host(v)))
        return _valid_s(lax.stop_gradient(d))
    r = checks.real(valid_radius, "valid_radius")
    if r.shape != ():
        raise ValueError(
            f"valid_radius must be a scalar (distortion_valid_radius(dist)), got shape {r.shape}"
        )
    v = checks.concrete_values(r)
    if v is not None and not v > 0:
        raise ValueError(f"valid_radius must be > 0 (inf: no limit), got {float(v)!r}")
    return r * r


@partial(jax.jit, static_argnums=(3, 4))
def _undistort_impl(xy_d, d, s_c, radial_iterations, iterations):
    s_c = lax.stop_gradient(s_c)
    finite = jnp.all(jnp.isfinite(xy_d), axis=-1)
    xy_d_safe = jnp.where(finite[..., None], xy_d, 0.0)
    x = _undistort_core(xy_d_safe, d, s_c, radial_iterations, iterations)
    # Validity from non-differentiated values; the next Newton step estimates the error in x.
    xs, ds = lax.stop_gradient(x), lax.stop_gradient(d)
    j00, j01, j11 = _jacobian_raw(xs, ds)
    step = jnp.max(jnp.abs(_newton_step(xs, lax.stop_gradient(xy_d_safe), ds) - xs), axis=-1)
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(xs), axis=-1))
    valid = (
        finite & (jnp.sum(xs * xs, axis=-1) < s_c) & (j00 * j11 - j01 * j01 > 0) & (step <= _STEP_TOL * scale)
    )
    return jnp.where(valid[..., None], x, jnp.nan), valid


# ---------------------------------------------------------------- fast inverse for the camera


def _poly3(s, a, b, c, one):
    """one + s (a + s (b + s c)) and its derivative a + s (2 b + 3 s c), the terms of coefficients given as
    None left out (they would add exact zeros); (one, None) when all are None."""
    if a is None and b is None and c is None:
        return one, None
    z = lambda v: 0.0 if v is None else v
    inner = z(b) if c is None else z(b) + s * c
    value = one + s * (z(a) + s * inner)
    slope = 2.0 * z(b) if c is None else 2.0 * z(b) + s * 3.0 * c
    return value, z(a) + s * slope


def _distort_and_jacobian(x, y, d, zeros=None):
    """Distorted point and the Jacobian's entries. zeros: which of the 8 coefficients are known to be zero
    (static; a camera reads it from its concrete dist): their terms are left out, with the same results."""
    k = [d[i] for i in range(8)]
    if zeros is not None:
        k = [None if zero else c for c, zero in zip(k, zeros, strict=True)]
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    s = x * x + y * y
    p, dp = _poly3(s, k1, k2, k3, 1.0)
    q, dq = _poly3(s, k4, k5, k6, 1.0)
    if dq is None:  # no denominator (k4 = k5 = k6 = 0): R = P
        radial, radial_s = p, (0.0 if dp is None else dp)
    else:
        inv_q = 1.0 / q
        radial = p * inv_q
        radial_s = ((0.0 if dp is None else dp) - radial * dq) * inv_q
    xd, yd = x * radial, y * radial
    j00 = radial + 2.0 * x * x * radial_s
    j01 = 2.0 * x * y * radial_s
    j11 = radial + 2.0 * y * y * radial_s
    if p1 is not None or p2 is not None:
        p1 = 0.0 if p1 is None else p1
        p2 = 0.0 if p2 is None else p2
        xd = xd + 2.0 * p1 * x * y + p2 * (s + 2.0 * x * x)
        yd = yd + p1 * (s + 2.0 * y * y) + 2.0 * p2 * x * y
        j00 = j00 + 2.0 * p1 * y + 6.0 * p2 * x
        j01 = j01 + 2.0 * p1 * x + 2.0 * p2 * y
        j11 = j11 + 6.0 * p1 * y + 2.0 * p2 * x
    return xd, yd, j00, j01, j11


def _newton_columns(x, y, xn, yn, d, zeros=None):
    xd, yd, a, b, c = _distort_and_jacobian(x, y, d, zeros)
    rx, ry = xd - xn, yd - yn
    det = a * c - b * b
    inv = 1.0 / jnp.where(det != 0, det, 1.0)
    return x - (c * rx - b * ry) * inv, y - (a * ry - b * rx) * inv, det


def undistort_columns(xn, yn, d, s_c, steps=6, zeros=None):
    """Undistort columns (xn, yn) by plain Newton from the distorted point, elementwise (no loops, no bracket):
    (x, y, ok, converged). Derivatives: the last step starts from a stop-gradient solution, which gives the
    implicit-function derivatives exactly. `converged` False marks points where this fast path is not to be
    trusted (the caller falls back to `undistort`)."""
    xs, ys, ds = lax.stop_gradient(xn), lax.stop_gradient(yn), lax.stop_gradient(d)
    x, y = xs, ys
    for _ in range(steps):
        x, y, _ = _newton_columns(x, y, xs, ys, ds, zeros)
    x0, y0 = lax.stop_gradient(x), lax.stop_gradient(y)
    x, y, det = _newton_columns(x0, y0, xn, yn, d, zeros)
    step = jnp.maximum(jnp.abs(lax.stop_gradient(x) - x0), jnp.abs(lax.stop_gradient(y) - y0))
    scale = jnp.maximum(1.0, jnp.maximum(jnp.abs(x0), jnp.abs(y0)))
    converged = (step <= _STEP_TOL * scale) & (det > 0)
    ok = converged & (x0 * x0 + y0 * y0 < s_c)
    return x, y, ok, converged
