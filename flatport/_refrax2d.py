"""The refrax in the paper's 2D frame (Glaeser & Schröcker 2000, section 3).

Frame: eye E = (e, 0) with e >= 0, refracting line x = 0, point S = (s_x, s_y); r = c_1/c_2 > 0 is the ratio of the
point's medium to the eye's. The refrax is R = (0, y), y the unique root in [0, s_y] of the quartic (5), i.e. of
t'(y) = 0 (Theorem 1, Lemma 1); u = s_y - y is the point's lateral offset beyond the refrax. The sign of s_x does
not matter; y has the sign of s_y.

Methods (all broadcast; all but "numpy_roots" jit):
  "halley"       default. Halley on the ray parameter (see `_raysolve`): y and u computed without cancellation,
                 within a few kappa*eps on every stress family, implicit (custom_jvp) derivatives.
  "closed_form"  Ferrari's closed form for (5) with Theorem 1's root selection. Loses digits as r -> 1, where the
                 leading coefficient N = 1/r^2 - 1 vanishes (the benchmark shows how much).
  "newton"       the paper's Newton iteration (6) on the quartic, from the straight-line point.
  "numpy_roots"  numpy.roots (companion matrix eigenvalues) per point: the baseline of the peers.
  "bisection"    bisection on t' in [0, s_y].
Every method returns the exact values at s_y = 0, s_x = 0, e = 0 and r = 1.
"""

import jax
import jax.numpy as jnp
import numpy as np

from . import _blocks, _config, _native
from . import _checks as checks
from ._quartic import refrax_quartic
from ._raysolve import DEFAULT_ITERATIONS, check_iterations, solve_ray_parameter, window_scale
from ._typing import AnyArray, ArrayLike, Float, Real

METHODS = ("halley", "closed_form", "newton", "numpy_roots", "bisection")
# Index ratios the solvers take: far beyond any pair of media (air/water 1.333, vacuum/diamond 2.4).
RATIO_RANGE = (1e-8, 1e8)


# Loop lengths of the iterative baselines (fori_loops, not unrolled): far beyond what changes their result.
MAX_LOOP_ITERATIONS = 1000


def _check_method(method, iterations):
    checks.choice(method, "method", METHODS)
    if iterations is None:
        return None
    if method == "halley":
        return check_iterations(iterations)
    return checks.integer(iterations, "iterations", 1, MAX_LOOP_ITERATIONS)


def _media(e, r, sx, dense=None):
    """(dense, alpha, beta, A, B): s_y = alpha z + beta z / sqrt(A + B z^2), z the tangent in the rarer
    medium. dense: r >= 1, as a Python bool when the caller knows it (see `_halley_yu`), else computed."""
    ax = jnp.abs(sx)
    if dense is True:
        return True, e, ax, r * r, (r - 1.0) * (r + 1.0)
    if dense is False:
        return False, ax, e * r, 1.0, (1.0 - r) * (1.0 + r)
    dense = r >= 1.0
    alpha = jnp.where(dense, e, ax)
    beta = jnp.where(dense, ax, e * r)
    A = jnp.where(dense, r * r, 1.0)
    B = jnp.where(dense, (r - 1.0) * (r + 1.0), (1.0 - r) * (1.0 + r))
    return dense, alpha, beta, A, B


# z beyond this times sqrt(A / B) is "saturated": the nonlinear medium's offset has reached beta / sqrt(B).
_SATURATED = 1e16
# z below this: the refrax's first-order split is exact (its relative error is ~z^2).
_PARAXIAL_Z = 2.0**-27


def _halley_yu(e, r, sx, sy, iterations, adaptive=False, saturate=False, dense=None, length_scale=None):
    """(y, u) by the ray-parameter Halley solver (see `_raysolve`). The solver's lengths must keep its degree-2
    products finite: length_scale, a per-point power of two (`window_scale`), scales them for the solve alone
    (the ray parameter z is scale-free; y and u come from the unscaled lengths times z, so results far below
    the inputs keep their digits). saturate: also the closed form where the ray grazes in the denser medium
    (refrax_2d's points 1e200 m along the line, whose z^2 would overflow; a camera's such rays lie ~1e-40 rad
    from the image plane). dense: r >= 1 as a Python bool when the caller read it on the host."""
    kw = dict(saturate=saturate, length_scale=length_scale)
    if dense is not None:
        return _halley_yu_media(e, r, sx, sy, iterations, adaptive, bool(dense), **kw)
    if jnp.ndim(r) == 0:
        if not isinstance(r, jax.core.Tracer):
            dense = bool(np.asarray(r) >= 1.0)
            return _halley_yu_media(e, r, sx, sy, iterations, adaptive, dense, **kw)
        # One port with a traced ratio (a camera passed to a jitted function, calibration): which medium is
        # the rarer one is a single branch for all points, not a per-point select. The select form made XLA
        # carry both media through every Halley step and ran 3x slower (bench: projection).
        return jax.lax.cond(
            r >= 1.0,
            lambda *a: _halley_yu_media(*a, iterations, adaptive, True, **kw),
            lambda *a: _halley_yu_media(*a, iterations, adaptive, False, **kw),
            e,
            r,
            sx,
            sy,
        )
    return _halley_yu_media(e, r, sx, sy, iterations, adaptive, None, **kw)


def _halley_yu_media(e, r, sx, sy, iterations, adaptive, dense, saturate=False, length_scale=None):
    s = jnp.abs(sy)
    dense, alpha, beta, A, B = _media(e, r, sx, dense)
    # alpha = 0 (eye on the line, or point on it with r < 1): the rarer medium has zero length, the ray there may
    # be grazing (z = inf), and the split is closed form: the other medium takes what it can, at most beta/sqrt(B).
    safe_B = jnp.where(B > 0, B, 1.0)
    sat = jnp.where(B > 0, beta * jax.lax.rsqrt(safe_B), jnp.inf)
    degenerate = alpha <= 0.0
    if saturate:
        # z so large (grazing in the denser medium) that its offset is beta / sqrt(B) to float64 (A / (B z^2) <
        # 1e-32) and z^2 would overflow: the closed form of the degenerate case below.
        saturated = (s - sat) * jnp.sqrt(safe_B / A) > _SATURATED * alpha
        degenerate = degenerate | saturated
        s_solve = jnp.where(saturated, 0.0, s)
    else:
        s_solve = s
    safe_alpha = jnp.where(degenerate, 1.0, alpha)
    if length_scale is None:
        z = solve_ray_parameter(safe_alpha, ((beta, A, B),), s_solve, iterations, adaptive)
    else:
        c = length_scale
        z = solve_ray_parameter(safe_alpha * c, ((beta * c, A, B),), s_solve * c, iterations, adaptive)
    lin = safe_alpha * z
    nonlin = beta * z * jax.lax.rsqrt(A + B * z * z)
    lin_deg = jnp.where(beta > 0, jnp.maximum(0.0, s - sat), s)
    nonlin_deg = jnp.where(beta > 0, jnp.minimum(s, sat), 0.0)
    lin = jnp.where(degenerate, lin_deg, lin)
    nonlin = jnp.where(degenerate, nonlin_deg, nonlin)
    if saturate:
        # Closed forms where z leaves the float64 range the solver works in. r = 1 exactly (B = 0): the straight
        # line (its z, s / (alpha + beta), may be 1e241). z below 2^-27 (S 1e-140 off the line at 1e308): the
        # first-order split, exact to z^2 < 2^-54, with no z formed (it may underflow: 1e-449).
        slope = alpha + beta * jax.lax.rsqrt(A)
        straight = ((B <= 0) | (s <= _PARAXIAL_Z * slope)) & ~degenerate
        total = jnp.where(straight, slope, 1.0)
        lin = jnp.where(straight, s * (alpha / total), lin)
        nonlin = jnp.where(straight, s * ((beta * jax.lax.rsqrt(A)) / total), nonlin)
    # beta = 0 (point on the line, r >= 1): y = s_y exactly, not alpha * (s / alpha).
    flat = beta <= 0.0
    lin = jnp.where(flat, s, lin)
    nonlin = jnp.where(flat, 0.0, nonlin)
    y = jnp.where(dense, lin, nonlin)
    u = jnp.where(dense, nonlin, lin)
    sign = jnp.where(sy < 0, -1.0, 1.0)
    return sign * y, sign * u


def _special_cases(e, r, sx, sy):
    """Exact (y, u) where a closed form exists, and the mask of those points (for the baseline methods)."""
    y_exact, u_exact = _halley_yu(e, r, sx, sy, 1)
    ax = jnp.abs(sx)
    # r = 1: the straight line from E to S.
    y_line = sy * e / (e + ax)
    u_line = sy * ax / (e + ax)
    is_line = (r == 1.0) & (e + ax > 0)
    y_exact = jnp.where(is_line, y_line, y_exact)
    u_exact = jnp.where(is_line, u_line, u_exact)
    special = (sy == 0) | (sx == 0) | (e == 0) | is_line
    return special, y_exact, u_exact


def _t_prime(y, e, r, ax, sy):
    return y / jnp.sqrt(e * e + y * y) + r * (y - sy) / jnp.sqrt(ax * ax + (y - sy) ** 2)


def _bisection_y(e, r, sx, sy, steps=64):
    ax = jnp.abs(sx)
    lo = jnp.minimum(0.0, sy)
    hi = jnp.maximum(0.0, sy)

    # t' is increasing in y (t is strictly convex), negative at lo and positive at hi.
    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        pos = _t_prime(mid, e, r, ax, sy) > 0
        return jnp.where(pos, lo, mid), jnp.where(pos, mid, hi)

    lo, hi = jax.lax.fori_loop(0, steps, body, (lo, hi))
    return 0.5 * (lo + hi)


def _quartic_value_and_slope(y, c):
    c4, c3, c2, c1, c0 = (c[..., k] for k in range(5))
    f = (((c4 * y + c3) * y + c2) * y + c1) * y + c0
    df = ((4.0 * c4 * y + 3.0 * c3) * y + 2.0 * c2) * y + c1
    return f, df


def _newton_y(e, r, sx, sy, steps=40):
    """The paper's Newton iteration (6) on the quartic, kept inside the bracket f(0) <= 0 <= f(s_y).

    Plain (6) from the straight-line point can cycle between the ends of [0, s_y] (a nearby root outside it
    pulls the tangent); a step that leaves the current bracket is replaced by the midpoint.
    """
    c = refrax_quartic(e, r, sx, sy)
    ax = jnp.abs(sx)
    y = sy * e / jnp.where(e + ax > 0, e + ax, 1.0)
    a, b = jnp.zeros_like(sy), sy

    def body(_, state):
        y, a, b = state
        f, df = _quartic_value_and_slope(y, c)
        a = jnp.where(f < 0, y, a)
        b = jnp.where(f < 0, b, y)
        cand = y - f / jnp.where(df != 0, df, 1.0)
        inside = (df != 0) & ((cand - a) * (cand - b) <= 0)
        nxt = jnp.where(inside, cand, 0.5 * (a + b))
        return jnp.where(f == 0, y, nxt), a, b

    return jax.lax.fori_loop(0, steps, body, (y, a, b))[0]


def _ferrari_roots(c):
    """All four roots (complex) of c4 y^4 + ... + c0 by Ferrari's resolvent cubic (textbook closed form)."""
    c = c.astype(jnp.complex128)
    a, b, cc, d = (c[..., k] / c[..., 0] for k in (1, 2, 3, 4))
    # Depressed quartic w^4 + p w^2 + q w + rr = 0 with y = w - a/4.
    p = b - 3.0 * a * a / 8.0
    q = cc - a * b / 2.0 + a**3 / 8.0
    rr = d - a * cc / 4.0 + a * a * b / 16.0 - 3.0 * a**4 / 256.0
    # (w^2 + m)^2 = (2m - p) w^2 - q w + m^2 - rr is a square when m solves the resolvent cubic
    # m^3 - (p/2) m^2 - rr m + (p rr/2 - q^2/8) = 0, solved by Cardano.
    a2, a1, a0 = -p / 2.0, -rr, p * rr / 2.0 - q * q / 8.0
    pp = a1 - a2 * a2 / 3.0
    qq = 2.0 * a2**3 / 27.0 - a2 * a1 / 3.0 + a0
    sd = jnp.sqrt(qq * qq / 4.0 + pp**3 / 27.0)
    big = jnp.where(jnp.abs(-qq / 2.0 + sd) >= jnp.abs(-qq / 2.0 - sd), -qq / 2.0 + sd, -qq / 2.0 - sd)
    cr = big ** (1.0 / 3.0)
    omega = jnp.exp(2j * jnp.pi / 3.0)
    ms = []
    for k in range(3):
        ck = cr * omega**k
        ms.append(jnp.where(ck != 0, ck - pp / (3.0 * jnp.where(ck != 0, ck, 1.0)), 0.0) - a2 / 3.0)
    ms = jnp.stack(ms, axis=-1)
    # The cubic root with the largest |2m - p| keeps the division by s below well away from zero.
    k = jnp.argmax(jnp.abs(2.0 * ms - p[..., None]), axis=-1)
    m = jnp.take_along_axis(ms, k[..., None], axis=-1)[..., 0]
    s = jnp.sqrt(2.0 * m - p)
    h = q / (2.0 * jnp.where(s != 0, s, 1.0))
    d1 = jnp.sqrt(s * s - 4.0 * (m + h))
    d2 = jnp.sqrt(s * s - 4.0 * (m - h))
    roots = jnp.stack([(s + d1) / 2.0, (s - d1) / 2.0, (-s + d2) / 2.0, (-s - d2) / 2.0], axis=-1)
    return roots - (a / 4.0)[..., None]


def _select_root(roots, sy):
    """Theorem 1: the root in [0, s_y]; among near-real candidates take the one nearest that interval."""
    re, im = jnp.real(roots), jnp.abs(jnp.imag(roots))
    lo = jnp.minimum(0.0, sy)[..., None]
    hi = jnp.maximum(0.0, sy)[..., None]
    outside = jnp.maximum(lo - re, 0.0) + jnp.maximum(re - hi, 0.0)
    score = outside + im
    k = jnp.argmin(score, axis=-1)
    best = jnp.take_along_axis(re, k[..., None], axis=-1)[..., 0]
    return jnp.clip(best, lo[..., 0], hi[..., 0])


def _closed_form_y(e, r, sx, sy):
    c = refrax_quartic(e, r, sx, sy)
    safe = jnp.where(r == 1.0, 1.5, r)[..., None]
    c_safe = jnp.where(c[..., :1] == 0, refrax_quartic(e, safe[..., 0], sx, sy), c)
    return _select_root(_ferrari_roots(c_safe), sy)


def _numpy_roots_y(e, r, sx, sy):
    """numpy.roots per point (companion-matrix eigenvalues), Theorem 1's selection in numpy: the peers' way."""
    e, r, sx, sy = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (e, r, sx, sy)))
    coeffs = np.asarray(refrax_quartic(e, r, sx, sy)).reshape(-1, 5)
    sy_flat = sy.reshape(-1)
    out = np.full(coeffs.shape[0], np.nan)
    with np.errstate(all="ignore"):
        for i, ci in enumerate(coeffs):
            if not np.all(np.isfinite(ci)):
                continue
            rts = np.roots(ci)
            if rts.size == 0:
                continue
            lo, hi = min(0.0, sy_flat[i]), max(0.0, sy_flat[i])
            re, im = rts.real, np.abs(rts.imag)
            score = np.maximum(lo - re, 0.0) + np.maximum(re - hi, 0.0) + im
            out[i] = min(max(re[np.argmin(score)], lo), hi)
    return jnp.asarray(out.reshape(e.shape))


def _inputs(e, r, sx, sy):
    arrays = [checks.real(a, name) for name, a in (("e", e), ("r", r), ("sx", sx), ("sy", sy))]
    try:
        shape = jnp.broadcast_shapes(*(a.shape for a in arrays))
    except ValueError as err:
        shapes = ", ".join(f"{n}{a.shape}" for n, a in zip("e r sx sy".split(), arrays, strict=True))
        raise ValueError(f"e, r, sx, sy must broadcast together; got {shapes}") from err
    # Broadcast only sx and sy: a scalar port (e, r) must stay scalar, or XLA materialises per-point copies
    # of everything derived from it.
    e, r, sx, sy = arrays
    return e, r, jnp.broadcast_to(sx, shape), jnp.broadcast_to(sy, shape)


def _host_scalar(a):
    """float(a) for a concrete real scalar (Python number, numpy or jax 0-d array), else None."""
    if isinstance(a, jax.core.Tracer) or isinstance(a, bool | np.bool_) or np.ndim(a) != 0:
        return None
    if isinstance(a, int | float):
        return float(a)
    dtype = getattr(a, "dtype", None)
    if dtype is None or np.dtype(dtype).kind not in "fiu":
        return None
    return float(a)


def _as_points(a, name):
    """sx or sy as float64 without a device round trip: numpy stays numpy (the kernel copies blocks of it)."""
    if isinstance(a, jax.Array):
        return checks.real(a, name)
    return checks.real_numpy(a, name)


def _one_port_impl(e, r, sx, sy, dense, iterations, with_u):
    shape = jnp.broadcast_shapes(sx.shape, sy.shape)
    sx, sy = jnp.broadcast_to(sx, shape), jnp.broadcast_to(sy, shape)
    # as `_refrax_2d_impl`: lengths scaled per point by a power of two (exact), into the window of 1e300
    c = window_scale(jnp.maximum(jnp.maximum(jnp.abs(e), jnp.abs(sx)), jnp.abs(sy)), 300, 300)
    y, u = _halley_yu(e, r, sx, sy, iterations, saturate=True, dense=dense, length_scale=c)
    bad = ~(jnp.isfinite(sx) & jnp.isfinite(sy))  # e and r were checked on the host
    y = jnp.where(bad, jnp.nan, y)
    return y, (jnp.where(bad, jnp.nan, u) if with_u else None)


# e and r are runtime scalars (a new port value reuses the compilation); which medium is the rarer one
# (r >= 1) is read on the host and is static, so the kernel holds one branch: with r traced, the lax.cond
# between the media ran ~2x slower than the jit-with-constants pattern (bench: public_speed).
_one_port_jit = _config.jit(_one_port_impl, static_argnums=(4, 5, 6))


def _one_port(e, r, sx, sy, iterations, with_u):
    """The default method for one port (concrete scalar e and r), as `_refrax_2d_impl` computes it; numpy
    points run in cache-sized blocks (numpy in, numpy out)."""
    sx, sy = _as_points(sx, "sx"), _as_points(sy, "sy")
    try:
        shape = np.broadcast_shapes(sx.shape, sy.shape)
    except ValueError as err:
        raise ValueError(f"e, r, sx, sy must broadcast together; got sx{sx.shape}, sy{sy.shape}") from err
    k = DEFAULT_ITERATIONS if iterations is None else int(iterations)
    if not (np.isfinite(e) and np.isfinite(r) and e >= 0 and RATIO_RANGE[0] <= r <= RATIO_RANGE[1]):
        # as the general path: NaN for no such port (r outside RATIO_RANGE: no such media)
        nan = jnp.full(shape, jnp.nan)
        return nan, (nan if with_u else None)
    e, r, dense = np.float64(e), np.float64(r), bool(r >= 1.0)
    if isinstance(sx, np.ndarray) and isinstance(sy, np.ndarray):
        rows = [np.broadcast_to(a, shape).reshape(-1) for a in (sx, sy)]  # views where no broadcast is needed
        kernel = lambda a, b: _one_port_jit(e, r, a, b, dense, k, with_u)
        if _native.ENABLED and e > 0 and r != 1.0 and jax.default_backend() == "cpu":
            # one fused native loop; the rows it flags (closed-form branches, non-finite) by the JAX kernel
            y, u, flag = _native.refrax(e, r, dense, k, rows[0], rows[1], with_u)
            redo = np.flatnonzero(flag)
            block = _blocks.FLAGGED_BLOCK_ROWS
            fixed = _blocks.map_row_blocks(kernel, [rows[0][redo], rows[1][redo]], block=block, fixed=True)
            if fixed is not None:
                y[redo] = fixed[0]
                if with_u:
                    u[redo] = fixed[1]
                return y.reshape(shape), (u.reshape(shape) if with_u else None)
        out = _blocks.map_row_blocks(kernel, rows)
        if out is not None:
            return tuple(None if o is None else o.reshape(shape) for o in out)
    return _one_port_jit(e, r, sx, sy, dense, k, with_u)


def refrax_2d_yu(
    e: Real[ArrayLike, "*#B"],
    r: Real[ArrayLike, "*#B"],
    sx: Real[ArrayLike, "*#B"],
    sy: Real[ArrayLike, "*#B"],
    method: str = "halley",
    iterations: int | None = None,
) -> tuple[Float[AnyArray, "*#B"], Float[AnyArray, "*#B"]]:
    """(y, u): refrax coordinate y and the offset u = s_y - y, each computed directly.

    Args broadcast together (float64). e >= 0 (eye to line), r > 0, any sx, sy. Entries with e < 0, r outside
    RATIO_RANGE (no such media; r^2 enters the solver's products) or
    non-finite input give NaN.

    iterations: the step count, the error-against-time knob. "halley": default 4 (3-4 reach full accuracy on
    every stress family from its start; see docs/benchmarks.md), "newton" 40, "bisection" 64.
    """
    iterations = _check_method(method, iterations)
    e_host, r_host = _host_scalar(e), _host_scalar(r)
    if method == "halley" and e_host is not None and r_host is not None:
        return _one_port(e_host, r_host, sx, sy, iterations, True)
    e, r, sx, sy = _inputs(e, r, sx, sy)
    if method == "numpy_roots":
        return _refrax_2d_impl(e, r, sx, sy, method, iterations)
    return _refrax_2d_jit(e, r, sx, sy, method, iterations)


def _refrax_2d_impl(e, r, sx, sy, method, iterations):
    if method == "halley":
        k = DEFAULT_ITERATIONS if iterations is None else int(iterations)
        # the solve's lengths scaled per point by a power of two (exact): no overflow at 1e300
        c = window_scale(jnp.maximum(jnp.maximum(jnp.abs(e), jnp.abs(sx)), jnp.abs(sy)), 300, 300)
        y, u = _halley_yu(e, r, sx, sy, k, saturate=True, length_scale=c)
    else:
        if method == "numpy_roots":
            y = _numpy_roots_y(e, r, sx, sy)
        elif method == "closed_form":
            y = _closed_form_y(e, r, sx, sy)
        elif method == "newton":
            y = _newton_y(e, r, sx, sy, 40 if iterations is None else int(iterations))
        else:
            y = _bisection_y(e, r, sx, sy, 64 if iterations is None else int(iterations))
        u = sy - y
        special, y_exact, u_exact = _special_cases(e, r, sx, sy)
        y = jnp.where(special, y_exact, y)
        u = jnp.where(special, u_exact, u)
    bad = ~(jnp.isfinite(e) & jnp.isfinite(r) & jnp.isfinite(sx) & jnp.isfinite(sy)) | (e < 0)
    bad = bad | (r < RATIO_RANGE[0]) | (r > RATIO_RANGE[1])
    return jnp.where(bad, jnp.nan, y), jnp.where(bad, jnp.nan, u)


_refrax_2d_jit = _config.jit(_refrax_2d_impl, static_argnums=(4, 5))


def refrax_2d(
    e: Real[ArrayLike, "*#B"],
    r: Real[ArrayLike, "*#B"],
    sx: Real[ArrayLike, "*#B"],
    sy: Real[ArrayLike, "*#B"],
    method: str = "halley",
    iterations: int | None = None,
) -> Float[AnyArray, "*#B"]:
    """Refrax coordinate y (the root of eq. (5) in [0, s_y]); see `refrax_2d_yu` for arguments.

    With one port (scalar e and r) and the default method this computes y alone, in one pass over the points.
    """
    iterations = _check_method(method, iterations)
    e_host, r_host = _host_scalar(e), _host_scalar(r)
    if method == "halley" and e_host is not None and r_host is not None:
        return _one_port(e_host, r_host, sx, sy, iterations, False)[0]
    return refrax_2d_yu(e, r, sx, sy, method=method, iterations=iterations)[0]
