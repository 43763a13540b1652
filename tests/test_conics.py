"""Section 4 geometry (flatport._conics) against an independent Snell model of the refracted pencil.

Paper frame: E = (e, 0), refracting line x = 0, refrax R = (0, y). The reference model here is vector Snell
(sin α1 = r sin α2) for the ray E -> R, written out in this file and never taken from _conics.

Tolerances (relative to the problem's length scale unless stated):
| name            | value | used for                                                              |
|-----------------|-------|-----------------------------------------------------------------------|
| TOL_EXACT       | 1e-13 | closed-form identities: conic through Snell intercepts, forms vs D(y) |
| TOL_ENVELOPE    | 1e-12 | envelope condition F = dF/dy = 0, tangency, curvature centres         |
| MARGIN_GRID     | 1e-2  | Fig. 5 grid: distance kept from diacaustic, conic and the two axes    |
| DELTA_NEAR      | 1e-8  | offset from the diacaustic at which the root count must still be right|
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from flatport import _conics as C
from flatport._quartic import refrax_quartic
from tests.tolerances import DELTA_NEAR, MARGIN_GRID, TOL_ENVELOPE, TOL_EXACT

E = 1.0
RATIOS = (0.75, 1.333)


@jax.jit
def snell_direction(e, r, y):
    """Unit direction (x, y) of the refracted ray r2 at R = (0, y) for the ray E -> R (reference model)."""
    norm = jnp.sqrt(e * e + y * y)
    t = (y / norm) / r  # sin α2 = sin α1 / r, tangential component kept in sign
    return jnp.stack([-jnp.sqrt(1.0 - t * t), t], -1)


def refrax_range(r, n=401):
    """Refrax coordinates with a real refracted ray (|y| < b for r < 1), avoiding y = 0 exactly."""
    if r < 1:
        b = E * r / np.sqrt(1 - r * r)
        y = np.linspace(-0.999 * b, 0.999 * b, n)
    else:
        y = np.linspace(-4.0, 4.0, n)
    return y[np.abs(y) > 1e-3]


def cross(u, v):
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


@pytest.mark.parametrize("r", RATIOS)
def test_characteristic_conic_through_snell_intercepts(r):
    y = refrax_range(r)
    d2 = np.asarray(snell_direction(E, r, y))
    big_x = -y * d2[:, 0] / d2[:, 1]  # where the line of r2 meets the x-axis
    assert np.all(big_x > 0)  # on the eye's side
    scale = big_x**2 + y**2 + (E * r) ** 2
    for sign in (1, -1):  # r2 and its mirror r2*
        val = np.asarray(C.characteristic_conic_eval(E, r, sign * big_x, y))
        assert np.max(np.abs(val) / scale) < TOL_EXACT
    conic = C.characteristic_conic(E, r)
    assert conic.kind_name == ("ellipse" if r < 1 else "hyperbola")
    assert np.isclose(conic.a, E * r, rtol=TOL_EXACT)  # eq. (8)
    assert np.isclose(conic.b_squared, (E * r) ** 2 / (1 - r * r), rtol=TOL_EXACT)
    # eq. (10): r and e back from a and b
    assert np.isclose(np.sqrt(1 - conic.a**2 / conic.b_squared), r, rtol=TOL_EXACT)
    if r < 1:  # beyond |y| = b: no refracted ray and no real conic point with that y
        y_far = np.linspace(1.01, 3.0, 20) * float(conic.b_abs)
        assert np.all(np.isnan(np.asarray(snell_direction(E, r, y_far))[:, 0]))
        assert np.all(np.asarray(C.characteristic_conic_eval(E, r, 0.0, y_far)) > 0)


def test_reflection_case_r_equals_one():
    conic, inv = C.characteristic_conic(E, 1.0), C.involute_conic(E, 1.0)
    assert conic.kind_name == "lines" and np.isinf(conic.b_squared)
    assert inv.kind_name == "lines" and inv.b_squared == 0.0
    y = refrax_range(1.0)
    d2 = np.asarray(snell_direction(E, 1.0, y))
    big_x = -y * d2[:, 0] / d2[:, 1]
    # The reflected/straight rays pass through E and E* = (-e, 0): (7) is the pair x = ±e, not y = ±e.
    assert np.allclose(big_x, E, rtol=TOL_EXACT)
    assert np.all(np.asarray(C.characteristic_conic_eval(E, 1.0, E, y)) == 0.0)
    x_off = y[np.abs(np.abs(y) - E) > 1e-2]
    assert np.all(np.asarray(C.characteristic_conic_eval(E, 1.0, x_off, E)) != 0.0)  # y = ±e is not it
    pts = C.diacaustic_from_refrax(E, 1.0, y)
    assert np.all(pts.valid)
    assert np.allclose(pts.points, np.broadcast_to([[E, 0.0], [-E, 0.0]], pts.points.shape))
    assert not np.any(C.diacaustic(E, 1.0, np.linspace(-1, 1, 5), 12).valid)
    g = np.linspace(-3, 3, 60)  # 60 points: hits neither the axes nor x = ±e exactly
    sx, sy = np.meshgrid(g, g)
    assert not np.any(C.inside_diacaustic(E, 1.0, sx, sy))
    assert np.all(C.quartic_real_root_count(E, 1.0, sx, sy) == 2)  # degree 2: two roots at infinity


@pytest.mark.parametrize("r", RATIOS)
def test_involute_evolute_is_diacaustic(r):
    inv = C.involute_conic(E, r)
    big_a, b2 = float(inv.a), float(inv.b_squared)
    big_b = np.sqrt(abs(b2))
    assert np.isclose(big_a**2 - b2, E * E, rtol=TOL_EXACT)  # E is a focus
    if r < 1:
        t = np.linspace(-3.0, 3.0, 301)
        curve = lambda s: jnp.stack([big_a * jnp.cos(s), big_b * jnp.sin(s)])
    else:
        t = np.linspace(-2.0, 2.0, 301)
        curve = lambda s: jnp.stack([big_a * jnp.cosh(s), big_b * jnp.sinh(s)])
    t = t[np.abs(np.sin(t)) > 1e-2]  # the normal at a vertex is an axis: no refrax to compare with
    d1 = jax.jit(jax.vmap(jax.jacfwd(curve)))(t)
    d2 = jax.jit(jax.vmap(jax.jacfwd(jax.jacfwd(curve))))(t)
    p = jax.jit(jax.vmap(curve))(t)
    assert np.max(np.abs(C.involute_conic_eval(E, r, p[:, 0], p[:, 1]))) < TOL_EXACT
    speed2 = jnp.sum(d1 * d1, -1)
    normal = jnp.stack([-d1[:, 1], d1[:, 0]], -1)
    centre = np.asarray(p + (speed2 / cross(d1, d2))[:, None] * normal)
    # The normal of the involute meets the refracting line at the refrax y_r ...
    y_r = np.asarray(p[:, 1] - p[:, 0] * normal[:, 1] / normal[:, 0])
    # ... and is the refracted ray there (Malus): parallel to the Snell direction of r2 or r2*.
    branch = np.where(centre[:, 0] >= 0, 0, 1)
    unit_n = np.asarray(normal / jnp.linalg.norm(normal, axis=-1, keepdims=True))
    ray = np.asarray(snell_direction(E, r, y_r)) * np.where(branch[:, None] == 0, 1.0, [-1.0, 1.0])
    assert np.max(np.abs(cross(unit_n, ray))) < TOL_ENVELOPE
    got = np.asarray(C.diacaustic_from_refrax(E, r, y_r).points)
    expect = got[np.arange(len(t)), branch]
    scale = 1.0 + np.linalg.norm(centre, axis=-1)
    assert np.max(np.linalg.norm(centre - expect, axis=-1) / scale) < TOL_ENVELOPE
    assert np.max(np.abs(C.diacaustic_implicit(E, r, centre[:, 0], centre[:, 1]))) < TOL_ENVELOPE


def _line_family(p, y, e, r, branch):
    """F(P, y) = (P - R(y)) x d(y) for the Snell ray r2 (branch 0) or its mirror r2* (branch 1)."""
    d = snell_direction(e, r, y)
    d = jnp.where(branch == 0, d, d * jnp.array([-1.0, 1.0]))
    return cross(p - jnp.stack([0.0, y]), d)


@pytest.mark.parametrize("r", RATIOS)
def test_diacaustic_is_the_envelope(r):
    y = refrax_range(r)
    pts = C.diacaustic_from_refrax(E, r, y)
    assert np.all(pts.valid)
    dfam = jax.jit(jax.vmap(jax.grad(_line_family, argnums=1), in_axes=(0, 0, None, None, None)))
    fam = jax.jit(jax.vmap(_line_family, in_axes=(0, 0, None, None, None)))
    for branch in (0, 1):
        p = pts.points[:, branch]
        scale = 1.0 + jnp.linalg.norm(p, axis=-1)
        assert np.max(np.abs(fam(p, y, E, r, branch)) / scale) < TOL_ENVELOPE
        assert np.max(np.abs(dfam(p, y, E, r, branch)) / scale) < TOL_ENVELOPE
        # The condition is discriminating: elsewhere on the same ray dF/dy is far from zero.
        d = snell_direction(E, r, y)
        d = d if branch == 0 else d * jnp.array([[-1.0, 1.0]])
        assert np.min(np.abs(dfam(p + 0.1 * d, y, E, r, branch))) > 1e-3
        # Tangency: the curve's velocity is along the ray.
        point = lambda s, k: C.diacaustic_from_refrax(E, r, s).points[k]
        vel = jax.jit(jax.vmap(jax.jacfwd(point), in_axes=(0, None)), static_argnums=1)(y, branch)
        ok = jnp.linalg.norm(vel, axis=-1) > 1e-3
        rel = jnp.abs(cross(vel, d)) / jnp.linalg.norm(vel, axis=-1)
        assert np.max(np.where(ok, rel, 0.0)) < TOL_ENVELOPE


@pytest.mark.parametrize("r", RATIOS)
@pytest.mark.parametrize("form", (12, 13))
def test_paper_forms_match_refrax_parametrisation(r, form):
    if form == 12:
        u = np.linspace(-np.pi, np.pi, 401) if r < 1 else np.linspace(-2.5, 2.5, 401)
    else:
        u = np.linspace(-3.0, 3.0, 401) if r < 1 else np.linspace(-np.pi, np.pi, 400)
        u = u[np.abs(np.cos(u)) > 0.05] if r > 1 else u
    got = C.diacaustic(E, r, u, form)
    assert np.all(got.valid)
    ref = np.asarray(C.diacaustic_from_refrax(E, r, got.refrax_y).points)
    x0 = np.asarray(got.points[:, 0, 0])
    expect = ref[np.arange(len(u)), np.where(x0 >= 0, 0, 1)]
    scale = 1.0 + np.linalg.norm(expect, axis=-1)
    assert np.max(np.linalg.norm(got.points[:, 0] - expect, axis=-1) / scale) < TOL_EXACT
    g = C.diacaustic_implicit(E, r, got.points[..., 0], got.points[..., 1])
    assert np.max(np.abs(g)) < TOL_ENVELOPE


@pytest.mark.parametrize("r", RATIOS)
def test_ocr_form_12_is_not_the_diacaustic(r):
    # (12) as transcribed: (a C, b S), cosh/sinh for the ellipse, cos/sin for the hyperbola.
    conic = C.characteristic_conic(E, r)
    a, b = float(conic.a), float(conic.b_abs)
    u = np.linspace(-1.0, 1.0, 41)
    c, s = (np.cosh(u), np.sinh(u)) if r < 1 else (np.cos(u), np.sin(u))
    g = np.asarray(C.diacaustic_implicit(E, r, a * c, b * s))
    assert np.max(np.abs(g)) > 0.1


@pytest.mark.parametrize("r", RATIOS)
def test_cusps_at_conic_vertices(r):
    pts, valid = (np.asarray(v) for v in C.diacaustic_cusps(E, r))
    conic = C.characteristic_conic(E, r)
    a, b = E * r, E * r / np.sqrt(abs(1 - r * r))
    assert np.allclose(pts[:2], [[a, 0], [-a, 0]], rtol=TOL_EXACT)
    assert list(valid) == [True, True, r < 1, r < 1]
    if r < 1:
        assert np.allclose(pts[2:], [[0, b], [0, -b]], rtol=TOL_EXACT)
        # the refrax parametrisation reaches them at y = 0 and y = ±b
        d = np.asarray(C.diacaustic_from_refrax(E, r, np.array([0.0, b, -b])).points)
        assert np.allclose(d[:, 0], [[a, 0], [0, b], [0, -b]], atol=TOL_EXACT)
    else:
        assert np.all(np.isnan(pts[2:, 1]))
    assert np.max(np.abs(C.characteristic_conic_eval(E, r, *pts[valid].T))) < TOL_EXACT * a * a
    # Cusps of d(u), eq. (12): zero velocity and a reversing tangent at u_c.
    u_c = [0.0, np.pi / 2, np.pi, -np.pi / 2] if r < 1 else [0.0]
    f = lambda s: C.diacaustic(E, r, s, 12).points[0]
    for uc in u_c:
        p = np.asarray(f(uc))
        assert np.min(np.linalg.norm(pts[valid] - p, axis=-1)) < TOL_EXACT * (1 + b)
        assert np.linalg.norm(jax.jacfwd(f)(uc)) < TOL_ENVELOPE
        h = 1e-3
        t_minus, t_plus = np.asarray(jax.jacfwd(f)(uc - h)), np.asarray(jax.jacfwd(f)(uc + h))
        cosang = t_minus @ t_plus / (np.linalg.norm(t_minus) * np.linalg.norm(t_plus))
        assert cosang < -0.999
    if r > 1:  # the two other real cusps: at infinity, along the asymptotes (a, ±|b|) of c (form 13)
        far = np.asarray(C.diacaustic(E, r, np.pi / 2 - 1e-6, 13).points[0])
        direction = far / np.linalg.norm(far)
        assert np.allclose(direction, np.array([a, b]) / np.hypot(a, b), atol=1e-9)
        assert float(conic.b_squared) < 0


def _curve_trees(r):
    """KD-trees of dense samples (arc spacing < 1e-3) of the diacaustic and the characteristic conic."""
    conic = C.characteristic_conic(E, r)
    a, b = float(conic.a), float(conic.b_abs)
    if r < 1:
        u = np.linspace(-np.pi, np.pi, 40001)
        dia = np.asarray(C.diacaustic(E, r, u, 12).points[:, 0])
        con = np.stack([a * np.cos(u), b * np.sin(u)], -1)
    else:
        u = np.linspace(-3.0, 3.0, 40001)
        dia = np.asarray(C.diacaustic(E, r, u, 12).points).reshape(-1, 2)
        con = np.stack([a * np.cosh(u), b * np.sinh(u)], -1)
        con = np.concatenate([con, con * [-1, 1]])
    return cKDTree(dia), cKDTree(con)


@pytest.mark.parametrize("r", RATIOS)
def test_fig5_four_roots_exactly_inside(r):
    g = np.linspace(-2.5, 2.5, 100)  # even count: no grid point on an axis
    sx, sy = (v.ravel() for v in np.meshgrid(g, g))
    p = np.stack([sx, sy], -1)
    dia, con = _curve_trees(r)
    keep = (dia.query(p)[0] > MARGIN_GRID) & (con.query(p)[0] > MARGIN_GRID)
    keep &= np.minimum(np.abs(sx), np.abs(sy)) > MARGIN_GRID
    inside = np.asarray(C.inside_diacaustic(E, r, sx, sy))
    expect = np.where(inside, 4, 2)[keep]
    assert keep.sum() > 8000 and 300 < inside[keep].sum() < keep.sum() - 300
    eig = C.quartic_real_root_count(E, r, sx[keep], sy[keep])
    assert np.array_equal(eig, expect)
    sturm = C.quartic_real_root_count(E, r, sx[keep][::4], sy[keep][::4], method="sturm")
    assert np.array_equal(sturm, expect[::4])


@pytest.mark.parametrize("r", RATIOS)
def test_root_count_right_next_to_the_diacaustic(r):
    y = refrax_range(r, 201)
    b = float(C.characteristic_conic(E, r).b_abs)
    y = y[(np.abs(y) > 0.05) & (np.abs(np.abs(y) - b) > 0.05 * b)]  # cusps: the normal is ill-defined
    d = np.asarray(C.diacaustic_from_refrax(E, r, y).points[:, 0])
    n = np.asarray(snell_direction(E, r, y)) @ [[0, 1], [-1, 0]]
    sides = []
    for sign in (1.0, -1.0):
        p = d + sign * DELTA_NEAR * n
        inside = np.asarray(C.inside_diacaustic(E, r, p[:, 0], p[:, 1]))
        for method in ("eig", "sturm"):
            count = C.quartic_real_root_count(E, r, p[:, 0], p[:, 1], method=method)
            assert np.array_equal(count, np.where(inside, 4, 2))
        sides.append(inside)
    assert np.all(sides[0] != sides[1])  # the two offsets lie on opposite sides of the curve


@pytest.mark.parametrize("r", RATIOS)
def test_no_double_root_on_the_characteristic_conic(r):
    # On c the roots of (5) stay well separated: the count needs no margin there.
    conic = C.characteristic_conic(E, r)
    y = np.linspace(-2.0, 2.0, 41)
    y_max = 0.9 * float(conic.b_abs) if r < 1 else np.inf
    y = y[(np.abs(y) > 0.1) & (np.abs(y) < y_max)]
    x = np.sqrt(float(conic.a) ** 2 - (1 - r * r) * y**2)
    dia, _ = _curve_trees(r)
    far = dia.query(np.stack([x, y], -1))[0] > 0.05
    x, y = x[far], y[far]
    assert len(x) > 10
    coeffs = np.asarray(refrax_quartic(E, r, x, y))
    roots = np.array([np.roots(c) for c in coeffs])
    sep = np.abs(roots[:, :, None] - roots[:, None, :]) + np.eye(4) * 1e9
    assert np.min(sep) > 0.1
    inside = np.asarray(C.inside_diacaustic(E, r, x, y))
    assert np.array_equal(C.quartic_real_root_count(E, r, x, y), np.where(inside, 4, 2))


@pytest.mark.parametrize("r", RATIOS)
def test_axes_carry_double_roots(r):
    # Why the grid keeps off the axes: on s_x = 0 the two branches r2, r2* share the refrax y = s_y, and on
    # s_y = 0 the x-axis is the ray y = 0 of both branches; either way (5) has a double root.
    s = np.linspace(0.3, 2.7, 9)
    for coeffs, root in ((refrax_quartic(E, r, 0.0, s), s), (refrax_quartic(E, r, s, 0.0), 0 * s)):
        coeffs = np.asarray(coeffs)
        powers = root[:, None] ** np.arange(4, -1, -1)
        rho = np.maximum(np.abs(root), E)[:, None] ** np.arange(4, -1, -1)
        size = np.sum(np.abs(coeffs) * rho, axis=-1)  # rounding scale of f near the root
        f = np.sum(coeffs * powers, axis=-1)
        df = np.sum(coeffs[:, :4] * np.arange(4, 0, -1) * powers[:, 1:], axis=-1)
        assert np.max(np.abs(f) / size) < TOL_EXACT
        assert np.max(np.abs(df) * rho[:, 3] / size) < TOL_EXACT
        # ... while f'' there is not small: a genuine double root, not a triple one
        d2f = np.sum(coeffs[:, :3] * [12.0, 6.0, 2.0] * powers[:, 2:], axis=-1)
        assert np.min(np.abs(d2f) * rho[:, 2] / size) > 1e-3


def test_jit_vmap_and_bad_arguments():
    y = jnp.linspace(-0.5, 0.5, 7)
    eager = C.diacaustic_from_refrax(E, 1.333, y)
    jitted = jax.jit(C.diacaustic_from_refrax)(E, 1.333, y)
    assert np.allclose(eager.points, jitted.points, rtol=TOL_EXACT)
    conics = jax.jit(jax.vmap(C.characteristic_conic, in_axes=(None, 0)))(E, jnp.array([0.75, 1.0, 1.3]))
    assert list(conics.kind_name) == ["ellipse", "lines", "hyperbola"]
    grads = jax.grad(lambda rr: C.diacaustic_from_refrax(E, rr, 2.0).points[0, 0])(0.75)
    assert np.isfinite(grads)  # y = 2 > b: invalid point, but the gradient stays finite
    with pytest.raises(ValueError, match="form"):
        C.diacaustic(E, 0.75, 0.0, form=11)
    with pytest.raises(ValueError, match="method"):
        C.quartic_real_root_count(E, 0.75, 0.0, 1.0, method="roots")
