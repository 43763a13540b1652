"""Section 4 of Glaeser & Schröcker: characteristic conic, involute conic and diacaustic.

Frame (the paper's 2D frame): eye E = (e, 0), refracting line s = {x = 0}, ratio r = c_1/c_2 (eye's medium
over the far medium; r ≈ 1.333 for an eye in air looking into water). A refrax is R = (0, y). Lengths are in
the unit of e; all arrays are float64 and broadcast against each other.

The pencil E(e) is refracted at R into the pair r2, r2* (mirror images in s; the paper keeps both). The line
r2 meets the x-axis at X = +sqrt(e² r² + (r² - 1) y²) (on the eye's side), r2* at -X. (X, y) lies on the
characteristic conic c, eq. (7); with a = e r, b² = e² r² / (1 - r²) its vertices are (±a, 0), (0, ±b).

Derived here (the envelope of the lines through (0, y) and (±X(y), 0)):
  diacaustic point of the refrax y: D(y) = (±X³ / a², y³ / b²) = (±X³, (1 - r²) y³) / (e² r²),
valid for every r (at r = 1 it is the two points (±e, 0)). Its implicit form is
  g(x, y) = (x/a)^(2/3) + (y²/b²)^(1/3) - 1 = 0   (cube root of the signed b²),
i.e. the affine astroid for r < 1 and the evolute of a hyperbola for r > 1. Four real roots of (5) exactly
where g < 0 (r < 1) or g > 0 (r > 1); nowhere for r = 1.

About the OCR text of eqs. (12)/(13) (checked numerically in tests/test_conics.py):
- (12) lost its cubes and has its two cases swapped. Correct: d(u) = (a C³(u), |b| S³(u)) with
  (C, S) = (cos, sin), u in [-π, π) for the ellipse (r < 1) and (cosh, sinh), u in R for the hyperbola
  (r > 1). The refrax of d(u) is y = ε |b| S(u), ε = +1 (r < 1), -1 (r > 1), as in the tangent
  b S x + ε a C y = a b S C of section 5, which confirms this reading.
- (13) d(u) = (a, |b| S³(u)) / C³(u) is right as printed, with the case assignment as printed after (12):
  (cosh, sinh) for the ellipse (u in R gives the half x > 0 between the cusps (0, ±b)), (cos, sin) for the
  hyperbola (|u| < π/2: branch x > 0; π/2 < |u| <= π: branch x < 0; u = ±π/2: the two cusps at infinity,
  in the asymptote directions (a, ±|b|) of c). It is (12) after the Gudermannian substitution; its refrax is
  y = ε |b| S(u) / C(u).
- Also in that text: for r = 1 the conic (7) is the pair x = ±e (not y = ±e), and the degenerate catacaustic
  is E = (e, 0) and its mirror E* = (-e, 0) (not (0, -e)).
- Theorem 2's four cusps: for r > 1 only (±a, 0) are real and finite; (0, ±b) are imaginary, and the
  other two real cusps lie at infinity (footnote 7's collineation).
"""

import functools
from fractions import Fraction
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from . import _checks as checks
from . import _config  # noqa: F401
from ._quartic import refrax_quartic
from ._typing import ArrayLike, Bool, Float, Int, Real

ELLIPSE, LINES, HYPERBOLA = 0, 1, 2
KIND_NAMES = ("ellipse", "lines", "hyperbola")


def _f64(names, *args):
    """The checked float64 arguments (named by the space-separated `names`), broadcast together."""
    names = names.split()
    arrays = [checks.real(a, n) for n, a in zip(names, args, strict=True)]
    try:
        return jnp.broadcast_arrays(*arrays)
    except ValueError:
        shapes = ", ".join(f"{n}{a.shape}" for n, a in zip(names, arrays, strict=True))
        raise ValueError(f"{', '.join(names)} must broadcast together; got {shapes}") from None


def _one_minus_r2(r):
    # (1 - r)(1 + r) keeps its digits as r -> 1, like N in _quartic.
    return (1.0 - r) * (1.0 + r)


def _kind(r):
    return jnp.where(r < 1.0, ELLIPSE, jnp.where(r > 1.0, HYPERBOLA, LINES)).astype(jnp.int8)


class Conic(eqx.Module):
    """An axis-aligned central conic x²/a² + y²/b² = 1 of the paper's frame, shapes (...).

    a: semi-axis on the x-axis (real, > 0). b_squared: signed square of the y semi-axis: > 0 ellipse, < 0
    hyperbola (b = i sqrt(-b_squared)), +inf for the line pair x = ±a, 0 for the double line y = 0.
    kind: int8 code ELLIPSE / LINES / HYPERBOLA (names in KIND_NAMES; `kind_name` needs concrete values).
    """

    a: Float[Array, "*#B"]
    b_squared: Float[Array, "*#B"]
    kind: Int[Array, "*#B"]

    @property
    def b_abs(self) -> Float[Array, "*#B"]:
        """|b|: the real half-length of the y-axis (the imaginary one's modulus for a hyperbola)."""
        return jnp.sqrt(jnp.abs(self.b_squared))

    @property
    def kind_name(self) -> str | np.ndarray:
        """ "ellipse" / "lines" / "hyperbola" (a str for a scalar, else an array of str)."""
        names = np.asarray(KIND_NAMES)[np.asarray(self.kind)]
        return str(names) if names.ndim == 0 else names


def characteristic_conic(e: Real[ArrayLike, "*#B"], r: Real[ArrayLike, "*#B"]) -> Conic:
    """Characteristic conic (7) x² + (1 - r²) y² = e² r²: a = e r, b² = e² r² / (1 - r²), eq. (8).

    r < 1 ellipse, r > 1 hyperbola, r = 1 the lines x = ±e (b² = +inf).
    """
    return _characteristic_conic(*_f64("e r", e, r))


@jax.jit
def _characteristic_conic(e, r) -> Conic:
    a = e * r
    m = _one_minus_r2(r)
    safe_m = jnp.where(m == 0.0, 1.0, m)
    b2 = jnp.where(m == 0.0, jnp.inf, a * a / safe_m)
    return Conic(a=a, b_squared=b2, kind=_kind(r))


def characteristic_conic_eval(
    e: Real[ArrayLike, "*#B"], r: Real[ArrayLike, "*#B"], x: Real[ArrayLike, "*#B"], y: Real[ArrayLike, "*#B"]
) -> Float[Array, "*#B"]:
    """Implicit value x² + (1 - r²) y² - e² r² of eq. (7) (zero on the conic), shape (...)."""
    return _characteristic_conic_eval(*_f64("e r x y", e, r, x, y))


@jax.jit
def _characteristic_conic_eval(e, r, x, y) -> Array:
    return x * x + _one_minus_r2(r) * y * y - (e * r) ** 2


def involute_conic(e: Real[ArrayLike, "*#B"], r: Real[ArrayLike, "*#B"]) -> Conic:
    """Involute conic (9) r²(1 - r²) x² + r² y² = e²(1 - r²): a = e/r, b² = e²(1 - r²)/r².

    E is a focus (a² - b² = e²). Its normals are the refracted rays; its evolute is the diacaustic.
    r = 1 degenerates to the double line y = 0 (b² = 0, kind LINES).
    """
    return _involute_conic(*_f64("e r", e, r))


@jax.jit
def _involute_conic(e, r) -> Conic:
    return Conic(a=e / r, b_squared=(e / r) ** 2 * _one_minus_r2(r), kind=_kind(r))


def involute_conic_eval(
    e: Real[ArrayLike, "*#B"], r: Real[ArrayLike, "*#B"], x: Real[ArrayLike, "*#B"], y: Real[ArrayLike, "*#B"]
) -> Float[Array, "*#B"]:
    """Implicit value r²(1 - r²) x² + r² y² - e²(1 - r²) of eq. (9), shape (...)."""
    return _involute_conic_eval(*_f64("e r x y", e, r, x, y))


@jax.jit
def _involute_conic_eval(e, r, x, y) -> Array:
    m = _one_minus_r2(r)
    return r * r * (m * x * x + y * y) - e * e * m


class DiacausticPoints(NamedTuple):
    """Points of the diacaustic.

    points: (..., 2, 2): [branch, (x, y)]; branch 0 is the point given by the formula, branch 1 its mirror
      (x -> -x). From `diacaustic_from_refrax`, branch 0 is touched by r2 and branch 1 by r2*.
    refrax_y: (...) the y of the refrax R = (0, y) whose refracted ray touches the diacaustic there.
    valid: (...) False (and NaN points) where no real point exists (r < 1 and |y| > b; r = 1 in the forms).
    """

    points: Float[Array, "*#B 2 2"]
    refrax_y: Float[Array, "*#B"]
    valid: Bool[Array, "*#B"]


def _branches(x, y, valid):
    nan = jnp.nan
    x = jnp.where(valid, x, nan)
    y = jnp.where(valid, y, nan)
    return jnp.stack([jnp.stack([x, y], -1), jnp.stack([-x, y], -1)], -2)


def diacaustic_from_refrax(
    e: Real[ArrayLike, "*#B"], r: Real[ArrayLike, "*#B"], y: Real[ArrayLike, "*#B"]
) -> DiacausticPoints:
    """Diacaustic by the refrax coordinate y: D(y) = (±X³, (1 - r²) y³) / (e² r²), X² = e²r² + (r²-1)y².

    The envelope of the refracted lines through (0, y) and (±X(y), 0): the point of each line where the
    line family's derivative in y is parallel to the line. Valid where X² >= 0 (all y for r >= 1).
    """
    return _diacaustic_from_refrax(*_f64("e r y", e, r, y))


@jax.jit
def _diacaustic_from_refrax(e, r, y) -> DiacausticPoints:
    a2 = (e * r) ** 2
    m = _one_minus_r2(r)
    x2 = a2 - m * y * y
    # At the cusps y = ±b, X² = 0 up to rounding: accept a few ulps below zero there instead of NaN.
    slack = 8.0 * jnp.finfo(jnp.float64).eps * (a2 + jnp.abs(m) * y * y)
    valid = (x2 >= -slack) & (e > 0.0) & (r > 0.0)
    big_x = jnp.sqrt(jnp.where(valid, jnp.maximum(x2, 0.0), 0.0))  # safe operand: finite gradients
    safe_a2 = jnp.where(valid, a2, 1.0)
    px, py = big_x**3 / safe_a2, m * y**3 / safe_a2
    valid = valid & jnp.isfinite(px) & jnp.isfinite(py)  # a point beyond float64 is not a point
    pts = _branches(px, py, valid)
    return DiacausticPoints(points=pts, refrax_y=jnp.where(valid, y, jnp.nan), valid=valid)


def diacaustic(
    e: Real[ArrayLike, "*#B"], r: Real[ArrayLike, "*#B"], u: Real[ArrayLike, "*#B"], form: int = 12
) -> DiacausticPoints:
    """Diacaustic by the paper's parameter u (not s_y - y here), corrected eq. (12) or eq. (13).

    form=12: d(u) = (a C³, |b| S³), refrax y = ε|b| S; form=13: d(u) = (a, |b| S³)/C³, refrax y = ε|b| S/C.
    (C, S) per form and conic type as in the module docstring; ε = +1 for r < 1, -1 for r > 1. Undefined
    (valid False) at r = 1, where |b| is infinite, and for form 13 where C = 0 (cusps at infinity).
    """
    if isinstance(form, bool) or form not in (12, 13):
        raise ValueError(f"form must be 12 or 13 (the paper's equation number), got {form!r}")
    return _diacaustic(*_f64("e r u", e, r, u), int(form))


@functools.partial(jax.jit, static_argnames="form")
def _diacaustic(e, r, u, form):
    conic = _characteristic_conic(e, r)
    ell = conic.kind == ELLIPSE
    hyp = conic.kind == HYPERBOLA
    trig = ell if form == 12 else hyp  # which type uses (cos, sin) in this form
    c = jnp.where(trig, jnp.cos(u), jnp.cosh(u))
    s = jnp.where(trig, jnp.sin(u), jnp.sinh(u))
    eps = jnp.where(ell, 1.0, -1.0)
    valid = (ell | hyp) & (e > 0.0) & (r > 0.0)
    b = jnp.where(valid, conic.b_abs, 1.0)
    if form == 12:
        x, y_d, y_r = conic.a * c**3, b * s**3, eps * b * s
    else:
        valid = valid & (c != 0.0)
        inv_c = 1.0 / jnp.where(valid, c, 1.0)
        # S / C as tan or tanh itself: sinh / cosh is inf / inf beyond |u| ~ 710
        s_c = jnp.where(trig, jnp.tan(u), jnp.tanh(u))
        x, y_d, y_r = conic.a * inv_c**3, b * s_c**3, eps * b * s_c
    # a point beyond float64 (cosh^3 of a large u: the branch runs off to infinity) is not a point
    valid = valid & jnp.isfinite(x) & jnp.isfinite(y_d) & jnp.isfinite(y_r)
    return DiacausticPoints(
        points=_branches(x, y_d, valid), refrax_y=jnp.where(valid, y_r, jnp.nan), valid=valid
    )


def diacaustic_cusps(
    e: Real[ArrayLike, "*#B"], r: Real[ArrayLike, "*#B"]
) -> tuple[Float[Array, "*#B 4 2"], Bool[Array, "*#B 4"]]:
    """Real finite cusps (a, 0), (-a, 0), (0, |b|), (0, -|b|): the vertices of the characteristic conic.

    Returns (points (..., 4, 2), valid (..., 4)). The last two are valid only for r < 1 (imaginary for
    r > 1, at infinity for r = 1): NaN there. For r > 1 two more real cusps lie at infinity.
    """
    return _diacaustic_cusps(*_f64("e r", e, r))


@jax.jit
def _diacaustic_cusps(e, r) -> tuple[Array, Array]:
    conic = _characteristic_conic(e, r)
    a, b, zero = conic.a, conic.b_abs, jnp.zeros_like(e)
    ell = conic.kind == ELLIPSE
    b = jnp.where(ell, b, jnp.nan)
    pts = jnp.stack([jnp.stack(p, -1) for p in ((a, zero), (-a, zero), (zero, b), (zero, -b))], axis=-2)
    ok = (e > 0.0) & (r > 0.0)
    return pts, jnp.stack([ok, ok, ok & ell, ok & ell], axis=-1)


def diacaustic_implicit(
    e: Real[ArrayLike, "*#B"], r: Real[ArrayLike, "*#B"], x: Real[ArrayLike, "*#B"], y: Real[ArrayLike, "*#B"]
) -> Float[Array, "*#B"]:
    """g(x, y) = (x/a)^(2/3) + (y²/b²)^(1/3) - 1, zero on the diacaustic (dimensionless), shape (...).

    (y²/b²)^(1/3) = cbrt(1 - r²) (y/a)^(2/3), the real cube root carrying the sign of b².
    """
    return _diacaustic_implicit(*_f64("e r x y", e, r, x, y))


@jax.jit
def _diacaustic_implicit(e, r, x, y) -> Array:
    a = e * r
    return jnp.cbrt((x / a) ** 2) + jnp.cbrt(_one_minus_r2(r) * (y / a) ** 2) - 1.0


def inside_diacaustic(
    e: Real[ArrayLike, "*#B"],
    r: Real[ArrayLike, "*#B"],
    sx: Real[ArrayLike, "*#B"],
    sy: Real[ArrayLike, "*#B"],
) -> Bool[Array, "*#B"]:
    """True where S is in the diacaustic's interior (four real tangents, four real roots of (5)).

    r < 1: g < 0 (inside the affine astroid); r > 1: g > 0 (beyond the hyperbola evolute's branches, on the
    side of its cusps); r = 1: never. g from `diacaustic_implicit`.
    """
    return _inside_diacaustic(*_f64("e r sx sy", e, r, sx, sy))


@jax.jit
def _inside_diacaustic(e, r, sx, sy) -> Array:
    g = _diacaustic_implicit(e, r, sx, sy)
    return jnp.where(r < 1.0, g < 0.0, jnp.where(r > 1.0, g > 0.0, False))


def _sturm_count(coeffs) -> int:
    """Distinct real roots of a real polynomial (highest degree first), exactly, by a Sturm sequence."""
    p = [Fraction(c) for c in coeffs]
    while p and p[0] == 0:
        p = p[1:]
    if len(p) <= 1:
        return 0
    n = len(p) - 1
    seq = [p, [c * (n - i) for i, c in enumerate(p[:-1])]]
    while len(seq[-1]) > 1:
        num, den = list(seq[-2]), seq[-1]
        while len(num) >= len(den):  # polynomial remainder of num by den
            q = num[0] / den[0]
            num = [x - q * y for x, y in zip(num[1:], den[1:] + [0] * (len(num) - len(den)), strict=True)]
        while num and num[0] == 0:
            num = num[1:]
        if not num:
            break
        seq.append([-c for c in num])

    def changes(signs):
        s = [x for x in signs if x != 0]
        return sum(1 for u, v in zip(s[:-1], s[1:], strict=True) if (u > 0) != (v > 0))

    at_pos = [q[0] for q in seq]
    at_neg = [q[0] * (-1) ** (len(q) - 1) for q in seq]
    return changes(at_neg) - changes(at_pos)


def quartic_real_root_count(
    e: Real[ArrayLike, "*#B"],
    r: Real[ArrayLike, "*#B"],
    sx: Real[ArrayLike, "*#B"],
    sy: Real[ArrayLike, "*#B"],
    method: str = "eig",
    tol: float = 1e-6,
) -> Int[np.ndarray, "*#B"]:
    """Number of real roots of the refrax quartic (5) at S = (sx, sy) (numpy diagnostic, not jittable).

    Both count the roots of the quartic in the scaled variable z = y / L, L = max(e, |sx|, |sy|).
    method="eig": eigenvalues of the companion matrix;
    a root counts as real when |Im| <= tol * max(|root|, L); counts with multiplicity (a double root's
    eigenvalues split by ~sqrt(eps), far below tol). method="sturm": exact Sturm count of the float64
    coefficients in rational arithmetic; counts distinct roots (a double root once), ~0.3 ms per point.
    Exactly vanishing leading coefficients (r = 1) lower the degree: two roots are then at infinity.
    Returns an int array of the broadcast shape; -1 where the input (or a coefficient) is not finite.
    """
    checks.choice(method, "method", ("eig", "sturm"))
    tol = checks.positive_float(tol, "tol", "relative size of an imaginary part that counts as real")
    e, r, sx, sy = (np.asarray(v) for v in _f64("e r sx sy", e, r, sx, sy))
    # Coefficients of the quartic in z = y / L from the inputs over L: the same roots, and no overflow of
    # L^4 (e = 1e100) or underflow (1e-100) in the coefficients.
    with np.errstate(all="ignore"):
        scale = np.maximum.reduce([np.abs(e), np.abs(sx), np.abs(sy)])
        scale = np.where((scale > 0.0) & np.isfinite(scale), scale, 1.0)
        scaled = np.asarray(refrax_quartic(e / scale, r, sx / scale, sy / scale)).reshape(-1, 5)
    # A row with non-finite coefficients (NaN input, r = 0) has no count: -1, not an error for the batch.
    finite = np.all(np.isfinite(scaled), axis=1)
    scaled = np.where(finite[:, None], scaled, 0.0)
    if method == "sturm":
        out = np.array([_sturm_count(c) if ok else -1 for c, ok in zip(scaled.tolist(), finite, strict=True)])
        return out.astype(np.int64).reshape(e.shape)
    nz = scaled != 0.0
    lead = np.where(nz.any(axis=1), nz.argmax(axis=1), 5)  # index of the leading nonzero coefficient
    out = np.zeros(len(scaled), dtype=np.int64)
    for first in range(4):  # degree 4 - first
        rows = np.nonzero(lead == first)[0]
        if rows.size == 0:
            continue
        p = scaled[rows, first:]
        deg = 4 - first
        comp = np.zeros((rows.size, deg, deg))
        comp[:, 0, :] = -p[:, 1:] / p[:, :1]
        comp[:, np.arange(1, deg), np.arange(deg - 1)] = 1.0
        z = np.linalg.eigvals(comp)
        real = np.abs(z.imag) <= tol * np.maximum(np.abs(z), 1.0)
        out[rows] = real.sum(axis=1)
    return np.where(finite, out, -1).reshape(e.shape)
