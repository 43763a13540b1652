"""50-digit reference for the 2D refrax (seed paper, section 3, eq. 3-5) and its condition numbers.

Frame (paper's own): eye E = (e, 0), refracting line x = 0, point S = (s_x, s_y), ratio r = c_1/c_2
(r ≈ 1.333 for an eye in air looking into water, r < 1 for an eye in water looking out). The refrax is
R = (0, y): the minimiser of the optical length t(y) = sqrt(e² + y²) + r sqrt(s_x² + (y - s_y)²), i.e. the
unique root of t'(y) = y/sqrt(e² + y²) + r (y - s_y)/sqrt(s_x² + (y - s_y)²) in [0, s_y] (Lemma 1). u = s_y - y.

Method. Every float64 input is converted to mpmath exactly. By symmetry y(-s_y) = -y(s_y) and only |s_x|
matters, so the solve runs with s_y > 0, s_x >= 0. t' is evaluated as y/a - r u/b with y and u both carried
(a = sqrt(e² + y²), b = sqrt(s_x² + u²)), and the unknown is whichever of y, u is the smaller (decided by the
sign of t' at s_y/2), so neither is ever formed by a cancelling subtraction. A vectorised float64 safeguarded
Newton gives the start; in mpmath the bracket [0, s_y/2] is narrowed around it by sign tests, then safeguarded
Newton (bisection when a step leaves the bracket) runs to working precision (dps + 10 digits).

Condition numbers: kappa_y = sum_p |p dy/dp| / |y| over p in (e, r, s_x, s_y), from implicit differentiation
of t'(y; p) = 0 (dy/dp = -t'_p / t''); kappa_u likewise with du/dp = [p = s_y] - dy/dp. They are >= 1 since y
and u are homogeneous of degree 1 in the lengths (e, s_x, s_y).

Exact special cases (all limits of the generic root, checked in the tests):
  s_y = 0                 -> y = u = 0, kappa = 1 by convention.
  r = 1                   -> straight line: y = e s_y / (e + |s_x|).
  e = 0 (s_x != 0)        -> t = |y| + r sqrt(...). The quartic (5) factors as y² (N (y - s_y)² + s_x²/r²),
                             roots y = 0 (double) and y = s_y ± |s_x|/sqrt(r² - 1). Hence
                             y = max(0, s_y - |s_x|/sqrt(r² - 1)) for r > 1 and y = 0 for r <= 1.
  s_x = 0 (e != 0)        -> the mirror case (swap e <-> |s_x|, y <-> u, r <-> 1/r):
                             u = max(0, s_y - r e/sqrt(1 - r²)) for r < 1 and u = 0 (y = s_y) for r >= 1.
                             NOTE for r < 1: y = min(s_y, r e/sqrt(1 - r²)), not s_y. This is the Fermat minimiser
                             of t and the limit s_x -> 0; y = s_y would be discontinuous there.
  e = 0 and s_x = 0       -> y = s_y for r > 1, y = 0 for r < 1; r = 1 has no unique refrax (ok = False).
Where the result is exactly 0 the relative condition number is set to 1 (by convention).
ok = False (and NaN outputs) for non-finite input, r <= 0, e < 0, or the degenerate case above.
"""

import math

import mpmath
import numpy as np

__all__ = ["reference_refrax", "refrax_mp", "tprime_mp", "relative_error"]

_EXTRA_DIGITS = 10  # guard digits beyond the requested dps


def _float_start(e, r, sx, sy):
    """Float64 starting values. Inputs: float64 arrays, e > 0, r > 0, sx > 0, sy > 0 (generic points).

    Returns (mode, v0): mode True -> unknown is u (root in the upper half), else y; v0 in [0, sy/2].
    """
    h = 0.5 * sy
    # Scale-free sign test at the midpoint: t'(h) > 0 means the root is y < h.
    g = h / np.hypot(e, h) - r * h / np.hypot(sx, h)
    mode_u = g <= 0.0
    # In both modes f(v) is increasing in v with f(0) < 0 <= f(h); f' = t''.
    # mode y: y = v, u = sy - v, f = y/a - r u/b. mode u: u = v, y = sy - v, f = r u/b - y/a.
    lo = np.zeros_like(sy)
    hi = h.copy()
    v = 0.5 * h
    with np.errstate(all="ignore"):
        for _ in range(100):
            y = np.where(mode_u, sy - v, v)
            u = np.where(mode_u, v, sy - v)
            a = np.hypot(e, y)
            b = np.hypot(sx, u)
            f = y / a - r * u / b
            f = np.where(mode_u, -f, f)
            fp = e * e / a**3 + r * sx * sx / b**3
            lo = np.where(f < 0.0, v, lo)
            hi = np.where(f > 0.0, v, hi)
            vn = v - f / fp
            bad = ~((vn > lo) & (vn < hi)) | ~np.isfinite(vn)
            vn = np.where(bad, 0.5 * (lo + hi), vn)
            vn = np.where(f == 0.0, v, vn)
            v = vn
    return mode_u, v


def tprime_mp(e, r, sx, y, u):
    """t'(y) = y/sqrt(e² + y²) - r u/sqrt(s_x² + u²) at mpmath values with u = s_y - y passed separately."""
    return y / mpmath.sqrt(e * e + y * y) - r * u / mpmath.sqrt(sx * sx + u * u)


def _solve_generic(e, r, sx, sy, mode_u, v0, tol):
    """Root of t' for e > 0, sx > 0, sy > 0 (mp numbers, current precision). Returns (y, u)."""
    zero = mpmath.mpf(0)
    h = sy / 2
    # Re-decide the unknown in mp: the float64 sign test can be wrong when the root is within rounding of h.
    mode_mp = h / mpmath.sqrt(e * e + h * h) - r * h / mpmath.sqrt(sx * sx + h * h) <= 0
    if mode_mp != mode_u:
        mode_u, v0 = mode_mp, float(h)

    def f_fp(v):
        if mode_u:
            u, y = v, sy - v
        else:
            y, u = v, sy - v
        a = mpmath.sqrt(e * e + y * y)
        b = mpmath.sqrt(sx * sx + u * u)
        f = y / a - r * u / b
        if mode_u:
            f = -f
        return f, e * e / a**3 + r * sx * sx / b**3

    lo, hi = zero, h  # f(lo) < 0 <= f(hi)
    x = mpmath.mpf(v0) if (0.0 < v0 and math.isfinite(v0)) else h / 2
    if x >= hi:
        x = hi / 2
    # Narrow the bracket around the float64 start: two sign tests at x(1 -+ delta) usually suffice.
    for delta in ("1e-11", "1e-6", "1e-2"):
        d = mpmath.mpf(delta)
        xl, xh = x * (1 - d), x * (1 + d)
        if xl > lo:
            fl = f_fp(xl)[0]
            if fl < 0:
                lo = xl
            else:
                hi = min(hi, xl)
                continue
        if xh < hi:
            fh = f_fp(xh)[0]
            if fh > 0:
                hi = xh
            else:
                lo = max(lo, xh)
                continue
        break
    if not (lo < x < hi):
        x = (lo + hi) / 2
    for _ in range(400):
        f, fp = f_fp(x)
        if f == 0:
            break
        if f < 0:
            lo = x
        else:
            hi = x
        dx = f / fp
        xn = x - dx
        inside = lo < xn < hi
        if abs(dx) <= tol * x:  # converged; rounding noise may put xn just outside the bracket
            x = xn if inside else x
            break
        if not inside:
            # Bisect; geometrically when the bracket spans decades (roots far below s_y).
            if lo == 0:
                xn = hi / 1024
            elif hi > 1024 * lo:
                xn = mpmath.sqrt(lo * hi)
            else:
                xn = (lo + hi) / 2
        x = xn
        if hi - lo <= tol * x:
            break
    else:
        raise RuntimeError("refrax reference did not converge")
    return (sy - x, x) if mode_u else (x, sy - x)


def _grad(e, r, sx, sy, y, u):
    """(dy/de, dy/dr, dy/dsx, dy/dsy) by implicit differentiation of t'(y; p) = 0 (mp numbers)."""
    a = mpmath.sqrt(e * e + y * y)
    b = mpmath.sqrt(sx * sx + u * u)
    a3, b3 = a**3, b**3
    f_y = e * e / a3 + r * sx * sx / b3
    f_p = (-y * e / a3, -u / b, r * u * sx / b3, -r * sx * sx / b3)
    return tuple(-fp / f_y for fp in f_p)


def _kappas(p, y, u, gy):
    """Relative condition numbers of y and u from the gradient gy of y w.r.t. p = (e, r, sx, sy)."""
    one = mpmath.mpf(1)
    gu = tuple((1 if i == 3 else 0) - g for i, g in enumerate(gy))
    ky = sum(abs(pi * g) for pi, g in zip(p, gy, strict=True)) / abs(y) if y != 0 else one
    ku = sum(abs(pi * g) for pi, g in zip(p, gu, strict=True)) / abs(u) if u != 0 else one
    return ky, ku


def refrax_mp(e, r, sx, sy, dps=50, _start=None):
    """One point in mpmath. Args: python floats (converted exactly). Returns dict of mpf values
    y, u, kappa_y, kappa_u, grad_y (tuple dy/d(e, r, sx, sy), None on the
    closed-form zero/clamped branches) and ok (bool); mp values are None if not ok.

    Precision: dps + 10 working digits. _start = (mode_u, v0) from the float64 start (internal).
    """
    bad = dict(y=None, u=None, kappa_y=None, kappa_u=None, grad_y=None, ok=False)
    vals = (e, r, sx, sy)
    if not all(math.isfinite(v) for v in vals) or r <= 0.0 or e < 0.0:
        return bad
    with mpmath.workdps(dps + _EXTRA_DIGITS):
        one, zero = mpmath.mpf(1), mpmath.mpf(0)
        E, R, SX, SY = (mpmath.mpf(float(v)) for v in vals)  # exact conversion
        sign = -1 if SY < 0 else 1
        SX, SY = abs(SX), abs(SY)
        grad = None  # only computed on the implicit-differentiation branches
        if SY == 0:
            y, u, ky, ku = zero, zero, one, one
        elif E == 0 and SX == 0:
            if R == 1:
                return bad
            y, u = (SY, zero) if R > 1 else (zero, SY)
            ky = ku = one
        elif E == 0 and (R <= 1 or SY <= SX / mpmath.sqrt(R * R - 1)):
            y, u, ky, ku = zero, SY, one, one  # clamped: the ray grazes along the line from the eye
        elif SX == 0 and (R >= 1 or SY <= R * E / mpmath.sqrt((1 - R) * (1 + R))):
            y, u, ky, ku = SY, zero, one, one
        else:
            if E == 0:  # r > 1, unclamped
                u = SX / mpmath.sqrt((R - 1) * (R + 1))
                y = SY - u
            elif SX == 0:  # r < 1, unclamped
                y = R * E / mpmath.sqrt((1 - R) * (1 + R))
                u = SY - y
            elif R == 1:
                y = E * SY / (E + SX)
                u = SX * SY / (E + SX)
            else:
                if _start is None:
                    m, v = _float_start(*(np.array([abs(float(t))]) for t in (e, r, sx, sy)))
                    _start = (bool(m[0]), float(v[0]))
                tol = mpmath.mpf(10) ** (-(dps + 3))
                y, u = _solve_generic(E, R, SX, SY, _start[0], _start[1], tol)
            grad = _grad(E, R, SX, SY, y, u)
            ky, ku = _kappas((E, R, SX, SY), y, u, grad)
        if sign < 0:
            y, u = -y, -u
        if grad is not None:
            # y(-s_y) = -y(s_y): d/de, d/dr, d/dsx flip sign, d/dsy does not; y depends on |s_x|.
            s0, s2 = (-1 if sign < 0 else 1), (-1 if sx < 0 else 1) * (-1 if sign < 0 else 1)
            grad = (s0 * grad[0], s0 * grad[1], s2 * grad[2], grad[3])
        return dict(y=+y, u=+u, kappa_y=+ky, kappa_u=+ku, grad_y=grad, ok=True)


def reference_refrax(e, r, sx, sy, dps=50):
    """Reference refrax for float64 arrays e, r, sx, sy (broadcast together), in the paper's 2D frame.

    Returns dict(y, u, kappa_y, kappa_u, ok): float64 arrays of the broadcast shape (ok bool); y, u are the
    50-digit values rounded to nearest float64; NaN where ok is False. Cost ~0.4 ms of CPU per point (python mpmath).
    """
    e, r, sx, sy = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (e, r, sx, sy)))
    shape = e.shape
    e, r, sx, sy = (np.ravel(a) for a in (e, r, sx, sy))
    n = e.size
    out = {k: np.full(n, np.nan) for k in ("y", "u", "kappa_y", "kappa_u")}
    out["ok"] = np.zeros(n, dtype=bool)
    generic = np.isfinite(e + r + sx + sy) & (e > 0) & (r > 0) & (r != 1) & (sx != 0) & (sy != 0)
    mode_u = np.zeros(n, dtype=bool)
    v0 = np.zeros(n)
    if generic.any():
        m, v = _float_start(*(np.abs(a[generic]) for a in (e, r, sx, sy)))
        mode_u[generic], v0[generic] = m, v
    for i in range(n):
        start = (bool(mode_u[i]), float(v0[i])) if generic[i] else None
        res = refrax_mp(float(e[i]), float(r[i]), float(sx[i]), float(sy[i]), dps, _start=start)
        if res["ok"]:
            for k in ("y", "u", "kappa_y", "kappa_u"):
                out[k][i] = float(res[k])
            out["ok"][i] = True
    return {k: v.reshape(shape) for k, v in out.items()}


def relative_error(approx, exact):
    """|approx - exact| / |exact| elementwise; 0 where both are 0, inf where only exact is 0, NaN if either is.

    Args: float arrays broadcast together. Returns a float64 array.
    """
    approx, exact = np.broadcast_arrays(np.asarray(approx, np.float64), np.asarray(exact, np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.abs(approx - exact) / np.abs(exact)
    err = np.where(exact == 0, np.where(approx == 0, 0.0, np.inf), err)
    return np.where(np.isnan(approx) | np.isnan(exact), np.nan, err)
