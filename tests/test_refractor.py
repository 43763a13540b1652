"""The refractor-limit transform (reconstruct._refractor): closed form vs finite-eps midpoints and jacfwd.

Tolerances used here (to merge into tests/tolerances.py):
| name              | value | meaning                                                                        |
|-------------------|-------|--------------------------------------------------------------------------------|
| REFRACTOR_REL     | 1e-12 | closed-form identities (normal incidence h/r, meridional b = 2D, sagittal      |
|                   |       | depth, 2D vs 3D, inverse o forward) relative to the point's distance           |
| JACFWD_REL        | 1e-9  | focal distances / t* from the jacfwd Jacobian of the eye-ray direction w.r.t.  |
|                   |       | the eye position vs the closed form (the refrax converges to ~1e-15; the       |
|                   |       | implicit derivative of the fixed point is exact to rounding)                   |
| ORDER_WINDOW      | 0.05  | fitted order of |midpoint(eps) - limit| in eps (eps = 1e-2..1e-6,             |
|                   |       | relative to the scene size) within 1 +- this                                   |
| SENSITIVITY_...   | 1.5,  | measured sensitivity of the inverse over refractor_inverse_error: at most 1.5, |
|                   | 0.05  | median at least 0.05 (see their definition)                                    |
| (flag test)       | 4x    | kept rows behind a tiny port within 4x their estimate (as test_stability)      |
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatport
from flatport.reconstruct import (
    focal_distances,
    refractor,
    refractor_2d,
    refractor_inverse,
    refractor_inverse_error,
    refractor_inverse_with_mask,
    refractor_with_mask,
)
from tests import tolerances as tol
from tests.tolerances import (  # noqa: E402
    JACFWD_REL,
    ORDER_WINDOW,
    REFRACTOR_REL,
    SENSITIVITY_OVER_ESTIMATE_MAX,
    SENSITIVITY_OVER_ESTIMATE_MEDIAN_MIN,
)

R_WATER = 1.333
PORT = flatport.FlatPort([0.0, 0.0, 1.0], 0.08, R_WATER)
TILTED = flatport.FlatPort([0.15, -0.1, 1.0], 0.05, R_WATER, layers=((0.012, 1.49),))
PORTS = {"single": PORT, "tilted_layered": TILTED}
# Oblique points (theta_0 up to ~60 deg), 0.4-3 m.
POINTS = np.array([[0.3, 0.1, 1.0], [-1.2, 0.5, 2.0], [0.8, -1.5, 3.0], [0.05, 0.02, 0.4]])

# Compile time dominates: every call goes through one padded shape and a (N, 3) baseline array.
N_PAD = 64
_fwd = jax.jit(refractor_with_mask)
_inv = jax.jit(refractor_inverse_with_mask)
_focal = jax.jit(focal_distances)


def _padded(fn, pts, port, b):
    pts = np.asarray(pts, dtype=np.float64)
    n = pts.shape[0]
    pad = np.concatenate([pts, np.repeat(pts[-1:], N_PAD - n, axis=0)])
    if b is not None:
        b = np.broadcast_to(np.asarray(b, dtype=np.float64), (n, 3))
        b = np.concatenate([b, np.repeat(b[-1:], N_PAD - n, axis=0)])
    return tuple(np.asarray(a)[:n] for a in fn(pad, port, b))


def refractor_mask_jit(pts, port, b):
    return _padded(_fwd, pts, port, b)


def inverse_mask_jit(pts, port, b):
    return _padded(_inv, pts, port, b)


def refractor_jit(pts, port, b):
    return refractor_mask_jit(pts, port, b)[0]


def inverse_jit(pts, port, b):
    return inverse_mask_jit(pts, port, b)[0]


def focal_jit(pts, port):
    return _padded(lambda p, q, _: _focal(p, q), pts, port, None)


def _shifted_port(port, shift):
    """The port seen from an eye at `shift` (camera frame): same plane, n . X' = d - n . shift."""
    return flatport.FlatPort(port.normal, port.distance - port.normal @ shift, port.ratio, layers=port.layers)


@jax.jit
def _eye_ray(eye, points, port):
    """Unit directions (N, 3) of the eye rays from `eye` toward the refraxes of `points` (exact refrax)."""
    rx = flatport.refrax(points - eye[None, :], _shifted_port(port, eye))
    return rx / jnp.linalg.norm(rx, axis=-1, keepdims=True)


@jax.jit
def _eye_ray_jacobians(points, port):
    """(N, 3, 3) d v / d E at E = 0, by forward-mode AD through the refrax (implicit derivatives)."""

    def one(point):
        return jax.jacfwd(lambda e: _eye_ray(e, point[None], port)[0])(jnp.zeros(3))

    return jax.vmap(one)(points)


def _midpoint(o1, d1, o2, d2):
    """Common-normal midpoint, cross-product form (no a*c - b^2 cancellation for near-parallel rays)."""
    nn = np.cross(d1, d2)
    n2 = np.sum(nn * nn, -1)
    w = o2 - o1
    s = np.sum(np.cross(w, d2) * nn, -1) / n2
    t = np.sum(np.cross(w, d1) * nn, -1) / n2
    return 0.5 * (o1 + s[:, None] * d1 + o2 + t[:, None] * d2)


def _frame(points, port):
    """Per point: h, cos(theta_0), cos(theta_w), e_T, e_S for a single-interface port (test-side formulas)."""
    n = np.asarray(port.normal)
    v = np.asarray(flatport.refrax(points, port))
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    c0 = v @ n
    s0 = np.sqrt(1 - c0**2)
    cw = np.sqrt(1 - (s0 / float(port.ratio)) ** 2)
    e_s = np.cross(n, v)
    e_s /= np.linalg.norm(e_s, axis=-1, keepdims=True)
    e_t = np.cross(v, e_s)
    return points @ n - float(port.far_distance), c0, cw, e_t, e_s, v


@pytest.mark.parametrize("normal", [[0.0, 0.0, 1.0], [0.2, 0.1, 1.0]])
def test_normal_incidence_apparent_depth_is_h_over_r(normal):
    port = flatport.FlatPort(normal, 0.1, R_WATER)
    n = np.asarray(port.normal)
    # h = 1e-6, not 0: with a tilted normal, (d + 0) n may land a rounding error in front of the port.
    h = np.array([1e-6, 0.01, 0.5, 3.0, 40.0])
    pts = (0.1 + h)[:, None] * n
    for b in (None, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.3, -0.7, 0.2]):
        app = np.asarray(refractor_jit(pts, port, b))
        depth = app @ n - 0.1
        np.testing.assert_allclose(depth, h / R_WATER, rtol=REFRACTOR_REL, atol=1e-15)
        lateral = app - (app @ n)[:, None] * n
        assert np.max(np.abs(lateral)) < REFRACTOR_REL * np.max(np.abs(app))


@pytest.mark.parametrize("name", list(PORTS))
def test_finite_eps_midpoints_converge_with_order_one(name):
    port = PORTS[name]
    rng = np.random.default_rng(3)
    eps = 10.0 ** -np.arange(2.0, 6.5, 0.5)
    orders = []
    for b in ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], rng.normal(size=3)):
        b = np.asarray(b) / np.linalg.norm(b)
        limit = np.asarray(refractor_jit(POINTS, port, b))
        d1 = np.asarray(_eye_ray(jnp.zeros(3), POINTS, port))
        err = []
        for e in eps:
            d2 = np.asarray(_eye_ray(jnp.asarray(e * b), POINTS, port))
            m = _midpoint(np.zeros(3), d1, e * b, d2)
            err.append(np.linalg.norm(m - limit, axis=-1))
        err = np.array(err)  # (n_eps, n_points)
        for k in range(POINTS.shape[0]):
            order = np.polyfit(np.log(eps), np.log(err[:, k]), 1)[0]
            orders.append(order)
        # The error is O(eps) with a constant of order 1 (scene of ~1 m): at eps = 1e-6 it is below 1e-5 m.
        assert np.all(err[-1] < 1e-5)
    orders = np.array(orders)
    print(f"[{name}] observed order: min {orders.min():.4f} max {orders.max():.4f}")
    assert np.all(np.abs(orders - 1.0) < ORDER_WINDOW)


def test_meridional_baseline_gives_the_plane_refractor_and_sagittal_a_different_point():
    h, c0, cw, e_t, e_s, v = _frame(POINTS, PORT)
    plane = np.asarray(refractor_jit(POINTS, PORT, None))
    # Any b in the meridional plane (spanned by v and e_T, hence containing n): the 2D result.
    for b in (e_t, v + 0.5 * e_t, np.cross(e_s, np.asarray(PORT.normal))):
        app = np.asarray(refractor_jit(POINTS, PORT, b))
        np.testing.assert_allclose(app, plane, rtol=0, atol=REFRACTOR_REL * 3.0)
    # Tangential focus: depth h cos^3(theta_0) / (r cos^3(theta_w)) below the interface.
    n = np.asarray(PORT.normal)
    np.testing.assert_allclose(plane @ n - 0.08, h * c0**3 / (R_WATER * cw**3), rtol=REFRACTOR_REL * 10)
    # b across the meridional plane: the sagittal focus, on the normal line through S, at depth
    # h cos(theta_0) / (r cos(theta_w)).
    sag = np.asarray(refractor_jit(POINTS, PORT, e_s))
    np.testing.assert_allclose(np.cross(sag - POINTS, n), 0.0, atol=REFRACTOR_REL * 3.0)
    np.testing.assert_allclose(sag @ n - 0.08, h * c0 / (R_WATER * cw), rtol=REFRACTOR_REL * 10)
    # Oblique points: the two differ by (c0/cw)^2 in depth; here by more than 1 cm.
    oblique = c0 < 0.95
    assert np.all(np.linalg.norm(sag - plane, axis=-1)[oblique] > 0.01)


@pytest.mark.parametrize("name", list(PORTS))
def test_closed_form_matches_jacfwd_of_the_eye_ray(name):
    """D = d v / d E: D v = 0, D symmetric on v's normal plane with eigenvalues -1/t_T, -1/t_S, and the
    common-normal limit -b.D b / |D b|^2 equals t*."""
    port = PORTS[name]
    t_t, t_s, v, _ = (np.asarray(a) for a in focal_jit(POINTS, port))
    b = np.array([0.6, -0.3, 0.4])
    app = np.asarray(refractor_jit(POINTS, port, b))
    jacs = np.asarray(_eye_ray_jacobians(POINTS, port))
    for k in range(POINTS.shape[0]):
        jac = jacs[k]
        vk = v[k]
        assert np.linalg.norm(jac @ vk) < JACFWD_REL / t_t[k]
        basis = np.linalg.svd(np.eye(3) - np.outer(vk, vk))[0][:, :2]
        j2 = basis.T @ jac @ basis
        assert abs(j2[0, 1] - j2[1, 0]) < JACFWD_REL * np.abs(j2).max()
        lam = np.sort(np.linalg.eigvalsh(0.5 * (j2 + j2.T)))
        np.testing.assert_allclose(lam, np.sort([-1 / t_t[k], -1 / t_s[k]]), rtol=JACFWD_REL)
        db = jac @ b
        t_star = -(b - (b @ vk) * vk) @ db / (db @ db)
        np.testing.assert_allclose(t_star, np.linalg.norm(app[k]), rtol=JACFWD_REL)


@pytest.mark.parametrize("name", list(PORTS))
@pytest.mark.parametrize("baseline", [None, "x", "random"])
def test_inverse_of_forward_is_identity(name, baseline):
    port = PORTS[name]
    rng = np.random.default_rng(7)
    n_pts = 64
    pts = np.stack(
        [rng.uniform(-2, 2, n_pts), rng.uniform(-1.5, 1.5, n_pts), rng.uniform(0.15, 6.0, n_pts)],
        axis=-1,
    )
    b = {None: None, "x": np.array([1.0, 0.0, 0.0]), "random": rng.normal(size=(n_pts, 3))}[baseline]
    app, ok = refractor_mask_jit(pts, port, b)
    assert bool(np.all(ok))
    back, ok2 = inverse_mask_jit(app, port, b)
    assert bool(np.all(ok2))
    err = np.linalg.norm(np.asarray(back) - pts, axis=-1) / np.linalg.norm(pts, axis=-1)
    assert err.max() < REFRACTOR_REL


def test_inverse_at_grazing_view_returns_a_preimage():
    """Past cos(theta_w) > 3.73 cos(theta_0), t*(h) need not be monotone for a mixed baseline: several depths
    can share one apparent point. The inverse returns the shallowest; it must still map forward exactly."""
    pts = np.array([[2.0, -1.0, 1.2], [4.0, 0.5, 0.6]])
    b = np.array([1.0, 0.3, 0.2])
    app = refractor_jit(pts, TILTED, b)
    back = inverse_jit(app, TILTED, b)
    again = np.asarray(refractor_jit(back, TILTED, b))
    np.testing.assert_allclose(again, np.asarray(app), rtol=0, atol=REFRACTOR_REL * 10)
    assert np.all(np.asarray(back) @ np.asarray(TILTED.normal) <= pts @ np.asarray(TILTED.normal) + 1e-9)


def test_2d_plane_refractor_matches_3d():
    e, r = 0.7, R_WATER
    sx = -np.array([0.2, 1.0, 3.0])
    sy = np.array([0.0, 0.5, 4.0])
    x2, y2 = (np.asarray(a) for a in refractor_2d(e, r, sx, sy))
    # Paper frame -> camera frame: the line x = 0 is the port plane z = e, the paper's y is the camera's x.
    pts = np.stack([sy, np.zeros(3), e - sx], axis=-1)
    port = flatport.FlatPort([0.0, 0.0, 1.0], e, r)
    app = np.asarray(refractor_jit(pts, port, None))
    np.testing.assert_allclose(app[:, 0], y2, rtol=REFRACTOR_REL, atol=1e-15)
    np.testing.assert_allclose(app[:, 2], e - x2, rtol=REFRACTOR_REL)


def test_invalid_rows_and_bad_input():
    pts = np.array([[0.0, 0.0, 0.05], [0.1, 0.0, 1.0], [0.0, 0.0, 1.0]])
    app, ok = refractor_mask_jit(pts, PORT, np.array([0.0, 0.0, 1.0]))
    # Row 0 is in front of the port; row 2 is on the axis with b along its eye ray.
    assert np.asarray(ok).tolist() == [False, True, False]
    assert np.all(np.isnan(np.asarray(app)[[0, 2]]))
    # An apparent point in front of the port has no preimage.
    back, ok = inverse_mask_jit(np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.5]]), PORT, None)
    assert np.asarray(ok).tolist() == [False, True]
    with pytest.raises(ValueError, match="points_in_camera"):
        refractor(np.zeros(3), PORT)
    with pytest.raises(ValueError, match="baseline"):
        refractor(pts, PORT, baseline=np.zeros(3))
    with pytest.raises(ValueError, match="baseline"):
        refractor(pts, PORT, baseline=np.ones((2, 3)))
    with pytest.raises(TypeError, match="port"):
        refractor_inverse(pts, "port")


def _grazing_points(n, seed, z=0.06):
    """Points 1-300 m out sideways just beyond a port near z = 0.05: eye rays at cos(theta_0) ~ 0.06 down to
    ~2e-4 (behind a 0.05 m port)."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi, n)
    side = np.c_[np.cos(ang), np.sin(ang), np.zeros(n)] * 10.0 ** rng.uniform(0, 2.5, n)[:, None]
    return side + np.array([0.0, 0.0, z])


def test_refractor_at_ratio_one_is_the_identity_even_grazing():
    """r = 1: both foci sit at the point. Near grazing cos(theta_w) must come from cos(theta_0), not from
    1 - sin^2 (which kept 6 digits at 89.9 deg)."""
    port = flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 1.0)
    pts = np.concatenate([_grazing_points(40, 3), POINTS])
    for b in (None, np.array([1.0, 0.0, 0.0])):
        app = refractor_jit(pts, port, b)
        err = np.linalg.norm(app - pts, axis=-1) / np.linalg.norm(pts, axis=-1)
        assert err.max() < REFRACTOR_REL


_err = jax.jit(refractor_inverse_error)


# r = 1 (the identity map) and a tank seen from air: the angle's direct and depth paths cancel there, which
# an estimate adding their magnitudes overstated ~2700x at grazing.
SENSITIVITY_PORTS = dict(
    PORTS,
    ratio_one=flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 1.0),
    tank=flatport.FlatPort([0.1, 0.0, 1.0], 0.05, 1.0, layers=((0.2, R_WATER),)),
)


@pytest.mark.parametrize("name", list(SENSITIVITY_PORTS))
@pytest.mark.parametrize("baseline", [None, "random"])
def test_inverse_error_estimate_bounds_the_sensitivity(name, baseline):
    """refractor_inverse_error is eps times the inverse's condition number: perturbing the apparent point by a
    small relative delta in random directions moves the true point by at most estimate / eps * delta (typical
    and grazing points, where the estimate spans ~1e-16 to ~1e-4), and by not much less."""
    port = SENSITIVITY_PORTS[name]
    rng = np.random.default_rng(5)
    pts = np.concatenate([POINTS, _grazing_points(20, 6, z=0.2)])
    pts = pts[np.asarray(refractor_mask_jit(pts, port, None)[1])]
    n = len(pts)
    b = None if baseline is None else rng.normal(size=(n, 3))
    app, ok = refractor_mask_jit(pts, port, b)
    est = np.asarray(
        _padded(lambda p, q, bb: (_err(p, q, bb),), app[ok], port, None if b is None else b[ok])[0]
    )
    x0 = inverse_jit(app[ok], port, None if b is None else b[ok])
    assert np.all(np.isfinite(est)) and np.all(np.isfinite(x0))
    if port.ratio != 1.0:
        assert est.max() > 1e3 * est.min()  # the set spans well- and ill-conditioned rows
    # per row a perturbation small enough to stay first order (predicted move <= 1e-4 of the distance)
    delta = np.minimum(1e-9, 1e-4 * tol.EPS / est)
    worst = np.zeros(len(x0))
    for _ in range(8):
        d = rng.normal(size=app[ok].shape)
        d *= (delta * np.linalg.norm(app[ok], axis=-1) / np.linalg.norm(d, axis=-1))[:, None]
        x1 = inverse_jit(app[ok] + d, port, None if b is None else b[ok])
        assert np.all(np.isfinite(x1))
        worst = np.maximum(worst, np.linalg.norm(x1 - x0, axis=-1) / np.linalg.norm(x0, axis=-1) / delta)
    # the estimate bounds the sensitivity (it adds the paths' magnitudes) without overstating it much
    ratio = worst / (est / tol.EPS)
    assert np.all(ratio <= SENSITIVITY_OVER_ESTIMATE_MAX)
    assert np.median(ratio) >= SENSITIVITY_OVER_ESTIMATE_MEDIAN_MIN


def test_inverse_flags_rows_whose_depth_the_apparent_point_does_not_fix():
    """Grazing rays behind a 1e-9 m port: the apparent distance changes by ~1e-23 m per metre of depth, far
    below its rounding, so no inverse can recover the depth. They are NaN with a False mask; max_rel_error=inf
    returns the (meaningless) depths with the estimate saying so."""
    port = flatport.FlatPort([0.0, 0.0, 1.0], 1e-9, R_WATER)
    pts = np.concatenate([_grazing_points(30, 8), POINTS])
    app, ok = refractor_mask_jit(pts, port, None)
    app = app[ok]
    est = np.asarray(refractor_inverse_error(app, port))
    back, ok_inv = refractor_inverse_with_mask(app, port)
    ok_inv = np.asarray(ok_inv)
    undetermined = est > 1e-3
    assert undetermined.sum() >= 10 and (~undetermined).sum() >= len(POINTS)
    assert np.array_equal(ok_inv, ~undetermined)
    assert np.all(np.isnan(np.asarray(back)[undetermined]))
    kept = np.linalg.norm(np.asarray(back)[ok_inv] - pts[ok][ok_inv], axis=-1)
    assert np.all(kept <= 4 * est[ok_inv] * np.linalg.norm(pts[ok][ok_inv], axis=-1))
    _, ok_all = refractor_inverse_with_mask(app, port, max_rel_error=np.inf)
    assert np.all(np.asarray(ok_all) | np.isnan(est))


def test_inverse_max_rel_error_is_checked():
    with pytest.raises(ValueError, match="max_rel_error"):
        refractor_inverse(POINTS, PORT, max_rel_error=0.0)
    with pytest.raises(TypeError, match="max_rel_error"):
        refractor_inverse(POINTS, PORT, max_rel_error="tight")
    with pytest.raises(TypeError, match="max_rel_error"):
        refractor_inverse(POINTS, PORT, max_rel_error=True)
    # traced (under jit) it is a value, not checked, and screens the same rows
    app = refractor(POINTS, PORT)
    traced = jax.jit(lambda a, m: refractor_inverse_with_mask(a, PORT, max_rel_error=m)[1])(app, 1e-3)
    assert np.array_equal(np.asarray(traced), np.asarray(refractor_inverse_with_mask(app, PORT)[1]))


@pytest.mark.parametrize("name", list(PORTS))
def test_inverse_with_pure_tangential_or_sagittal_baseline(name):
    """b in the meridional plane (t* = t_T) or across it (t* = t_S), exactly or nearly: the root sits on an
    end of the depth bracket and must not be lost to rounding there; points on the interface included."""
    port = PORTS[name]
    rng = np.random.default_rng(11)
    n_pts = 60
    pts = np.stack([rng.uniform(-2, 2, n_pts), np.zeros(n_pts), rng.uniform(0.3, 5.0, n_pts)], axis=-1)
    if name == "single":
        pts[:5, 2] = float(port.far_distance)  # on the interface (h = 0)
    n = np.asarray(port.normal)
    for b in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([1.0, 1e-8, 0.0]), n):
        app, ok = refractor_mask_jit(pts, port, b)
        ok = np.asarray(ok)
        back, ok2 = inverse_mask_jit(app[ok], port, b)
        assert np.all(np.asarray(ok2)), (b, np.sum(~np.asarray(ok2)))
        err = np.linalg.norm(np.asarray(back) - pts[ok], axis=-1) / np.linalg.norm(pts[ok], axis=-1)
        assert err.max() < REFRACTOR_REL, b


def test_inverse_error_and_focal_distances_bad_input():
    """The entry points exported with the inverse's estimate: wrong shapes and ports raise, naming them; NaN and
    out-of-domain rows (in front of the port, on the camera's side) are NaN with the inverse's mask False."""
    app = np.array([[np.nan, 0.0, 1.0], [0.0, 0.0, 0.05], [0.0, 0.0, -1.0], [0.1, 0.0, 1.0]])
    est = np.asarray(refractor_inverse_error(app, PORT))
    _, ok = refractor_inverse_with_mask(app, PORT)
    assert np.asarray(ok).tolist() == [False, False, False, True]
    assert np.all(np.isnan(est[:3])) and np.isfinite(est[3])
    t_t, t_s, v, ok_f = focal_distances(
        np.array([[np.nan, 0.0, 1.0], [0.0, 0.0, 0.05], [0.1, 0.0, 1.0]]), PORT
    )
    assert np.asarray(ok_f).tolist() == [False, False, True]
    assert np.all(np.isnan(np.asarray(t_t)[:2])) and np.all(np.isnan(np.asarray(t_s)[:2]))
    with pytest.raises(ValueError, match="apparent_points"):
        refractor_inverse_error(np.zeros((4, 2)), PORT)
    with pytest.raises(ValueError, match="points_in_camera"):
        focal_distances(np.zeros(3), PORT)
    with pytest.raises(TypeError, match="port"):
        refractor_inverse_error(app, "port")
    with pytest.raises(ValueError, match="baseline"):
        refractor_inverse_error(app, PORT, baseline=np.zeros(3))
