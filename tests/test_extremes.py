"""Numerics at the extremes (issue 12): projection exact and valid from 1e-300 to 1e300 m, on and near the port
axis included; exact derivatives there; points on an interface; refrax_2d over the same range. References:
50-digit mpmath (flatport.data_synth.refrax_reference for the refrax, the pinhole and OpenCV's distortion
written out below in mpmath), and scale invariance (every length times s leaves the pixels unchanged).

Tolerances (tests/tolerances.py): EXTREME_PX_REL bounds |pixel - reference| relative to the pixel's distance
from the principal point plus fx (the float64 rounding of the ray's direction, a few eps, times the
magnification); EXTREME_JAC_REL the derivatives against the mpmath derivative.
"""

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flatport
from flatport.data_synth.refrax_reference import reference_refrax, refrax_mp

from .tolerances import EXTREME_INTERFACE_PX, EXTREME_JAC_REL, EXTREME_PX_REL, REFRAX_KAPPA_EPS

K = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 480.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.05, 0.01, 1e-4, -2e-4, 0.0])
EPS = 2.0**-52
# Each example costs a few mpmath solves; 15 per property keep the file near half a minute.
EXAMPLES = settings(max_examples=15)


def _mp_pixel(camera, point):
    """50-digit pixel of one point (3 floats) seen by a single-interface camera: the refrax from
    `refrax_mp` in the plane of the point and the normal, then the pinhole and OpenCV's distortion."""
    port = camera.port
    with mpmath.workdps(60):
        n = [mpmath.mpf(float(v)) for v in np.asarray(port.normal)]
        norm = mpmath.sqrt(sum(v * v for v in n))
        n = [v / norm for v in n]
        P = [mpmath.mpf(float(v)) for v in point]
        along = sum(a * b for a, b in zip(P, n, strict=True))
        radial = [p - along * v for p, v in zip(P, n, strict=True)]
        rho = mpmath.sqrt(sum(v * v for v in radial))
        d = mpmath.mpf(float(port.distance))
        h = along - d
        if h < 0:
            return None
        if rho == 0:
            R = [d * v for v in n]
        else:
            ref = refrax_mp(float(d), float(port.ratio), float(h), float(rho), dps=50)
            if not ref["ok"]:
                return None
            f = ref["y"] / mpmath.mpf(float(rho))
            R = [d * v + f * w for v, w in zip(n, radial, strict=True)]
        if R[2] <= 0:
            return None
        x, y = R[0] / R[2], R[1] / R[2]
        k1, k2, p1, p2, k3, k4, k5, k6 = (mpmath.mpf(float(v)) for v in np.asarray(camera.dist))
        s = x * x + y * y
        radial_f = (1 + s * (k1 + s * (k2 + s * k3))) / (1 + s * (k4 + s * (k5 + s * k6)))
        xd = x * radial_f + 2 * p1 * x * y + p2 * (s + 2 * x * x)
        yd = y * radial_f + p1 * (s + 2 * y * y) + 2 * p2 * x * y
        Kc = [[mpmath.mpf(float(v)) for v in row] for row in np.asarray(camera.K)]
        return (Kc[0][0] * xd + Kc[0][1] * yd + Kc[0][2], Kc[1][1] * yd + Kc[1][2])


def _check_against_mpmath(camera, points):
    uv, ok = camera.project_with_mask(points)
    uv, ok = np.asarray(uv), np.asarray(ok)
    fx = float(camera.K[0, 0])
    for p, pix, valid in zip(points, uv, ok, strict=True):
        ref = _mp_pixel(camera, p)
        assert valid == (ref is not None), (p, pix, ref)
        if ref is None:
            continue
        ref = np.array([float(ref[0]), float(ref[1])])
        scale = np.abs(ref - np.asarray(camera.K)[:2, 2]) + fx
        assert np.all(np.abs(pix - ref) <= EXTREME_PX_REL * scale), (p, pix, ref)


def _camera(tilt_deg, distorted, ratio=1.333, distance=0.05):
    n = flatport.data_synth.tilted_normal(tilt_deg, 30.0)
    return flatport.RefractiveCamera(K, DIST if distorted else None, flatport.FlatPort(n, distance, ratio))


def _frame(normal):
    """Two unit vectors across `normal`."""
    n = np.asarray(normal)
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    return a, np.cross(n, a)


@EXAMPLES
@given(
    exponents=st.lists(st.integers(-300, -1), min_size=4, max_size=4),
    depth=st.floats(0.1, 20.0),
    phi=st.floats(0.0, 2 * np.pi),
    tilt=st.sampled_from([0.0, 3.0]),
    distorted=st.booleans(),
)
def test_near_the_axis_matches_mpmath(exponents, depth, phi, tilt, distorted):
    """Points 1e-300 to 0.1 m off the port's axis, at 0.1-20 m depth (and one exactly on it)."""
    camera = _camera(tilt, distorted)
    n = np.asarray(camera.port.normal)
    a, b = _frame(n)
    rho = np.array([10.0**k for k in exponents] + [0.0])
    pts = (0.05 + depth) * n + rho[:, None] * (np.cos(phi) * a + np.sin(phi) * b)
    _check_against_mpmath(camera, pts)


@EXAMPLES
@given(
    exponent=st.integers(0, 300),
    polar=st.floats(0.0, 40.0),
    azimuth=st.floats(0.0, 360.0),
    tilt=st.sampled_from([0.0, 3.0]),
    distorted=st.booleans(),
)
def test_far_points_match_mpmath(exponent, polar, azimuth, tilt, distorted):
    """Points 1 m to 1e300 m away, inside the critical cone (40 deg < 48.6 deg in water)."""
    camera = _camera(tilt, distorted)
    t, az = np.radians(polar), np.radians(azimuth)
    u = np.array([np.sin(t) * np.cos(az), np.sin(t) * np.sin(az), np.cos(t)])
    pts = np.stack([u * 10.0**exponent, u * 10.0 ** (exponent / 2 + 1), u * 3.0])
    _check_against_mpmath(camera, pts)


@EXAMPLES
@given(
    exponent=st.integers(-300, 300),
    tilt=st.sampled_from([0.0, 3.0]),
    distorted=st.booleans(),
    layered=st.booleans(),
    ratio=st.sampled_from([1.333, 0.75]),
)
def test_a_scaled_scene_projects_to_the_same_pixels(exponent, tilt, distorted, layered, ratio):
    """Every length times s = 10^k (port distance, slab, points): the pixels must not change. For one interface
    they also match mpmath."""
    s = 10.0**exponent
    n = flatport.data_synth.tilted_normal(tilt, 30.0)
    layers = ((0.01, 1.49),) if layered else ()
    dist = DIST if distorted else None
    base = flatport.RefractiveCamera(K, dist, flatport.FlatPort(n, 0.05, ratio, layers))
    scaled = flatport.RefractiveCamera(
        K, dist, flatport.FlatPort(n, 0.05 * s, ratio, tuple((t * s, r) for t, r in layers))
    )
    rng = np.random.default_rng(exponent + 400)
    z = rng.uniform(0.3, 5.0, 12)
    pts = np.c_[rng.uniform(-0.3, 0.3, (12, 2)) * z[:, None], z]
    pts[0] = [0.0, 0.0, 1.0]  # on the axis of an untilted port
    uv0, ok0 = (np.asarray(a) for a in base.project_with_mask(pts))
    uv1, ok1 = (np.asarray(a) for a in scaled.project_with_mask(pts * s))
    assert np.array_equal(ok0, ok1) and ok0.sum() >= 6
    scale = np.abs(uv0[ok0] - K[:2, 2]) + K[0, 0]
    assert np.all(np.abs(uv1[ok0] - uv0[ok0]) <= EXTREME_PX_REL * scale)
    if not layered:
        _check_against_mpmath(scaled, (pts * s)[:4])


def _mp_jacobian(camera, point, h_exponent=-25):
    """d pixel / d point by central differences of the 60-digit projection (truncation ~h^2, far below eps)."""
    cols = []
    with mpmath.workdps(60):
        h = mpmath.mpf(10) ** h_exponent
        for k in range(3):
            up, um = list(map(mpmath.mpf, point)), list(map(mpmath.mpf, point))
            step = h * max(1, abs(up[k]))
            up[k] += step
            um[k] -= step
            fp, fm = _mp_pixel_exact(camera, up), _mp_pixel_exact(camera, um)
            cols.append([(a - b) / (2 * step) for a, b in zip(fp, fm, strict=True)])
    return np.array([[float(cols[k][i]) for k in range(3)] for i in range(2)])


def _mp_pixel_exact(camera, P):
    """`_mp_pixel` without rounding the point to float64 (for differencing): the refrax in mpmath from the
    float64 start, to 60 digits, by Newton on t'(y) = 0 in y / rho (the point's own plane)."""
    port = camera.port
    n = [mpmath.mpf(float(v)) for v in np.asarray(port.normal)]
    norm = mpmath.sqrt(sum(v * v for v in n))
    n = [v / norm for v in n]
    along = sum(a * b for a, b in zip(P, n, strict=True))
    radial = [p - along * v for p, v in zip(P, n, strict=True)]
    rho = mpmath.sqrt(sum(v * v for v in radial))
    d, r = mpmath.mpf(float(port.distance)), mpmath.mpf(float(port.ratio))
    h = along - d
    if rho == 0:
        f = d / (d + h / r)
    else:
        # t'(y) = y / sqrt(d^2 + y^2) - r (rho - y) / sqrt(h^2 + (rho - y)^2) = 0, y = f rho
        g = lambda f: (
            f * rho / mpmath.sqrt(d * d + (f * rho) ** 2)
            - r * (1 - f) * rho / mpmath.sqrt(h * h + ((1 - f) * rho) ** 2)
        )
        f = mpmath.findroot(g, d / (d + h / r))
    R = [d * v + f * w for v, w in zip(n, radial, strict=True)]
    x, y = R[0] / R[2], R[1] / R[2]
    Kc = [[mpmath.mpf(float(v)) for v in row] for row in np.asarray(camera.K)]
    return (Kc[0][0] * x + Kc[0][1] * y + Kc[0][2], Kc[1][1] * y + Kc[1][2])


# one compilation for every camera of the same structure (the camera is an argument, not a constant)
_pixel = lambda camera, x: camera.project(x[None])[0]
_JACFWD = jax.jit(jax.jacfwd(_pixel, argnums=1))
_JACREV = jax.jit(jax.jacrev(_pixel, argnums=1))


@pytest.mark.parametrize("offset", [0.0, 1e-300, 1e-160, 1e-40, 1e-13, 1e-12, 1e-11, 1e-6])
@pytest.mark.parametrize("tilt", [0.0, 3.0])
def test_derivatives_on_and_near_the_axis_match_mpmath(offset, tilt):
    """jacfwd and jacrev of project on the axis and within 1e-300..1e-6 m of it, against the mpmath
    derivative (before: 0 on the axis, NaN or wrong within ~1e-12 m)."""
    camera = _camera(tilt, False)
    n = np.asarray(camera.port.normal)
    a, _ = _frame(n)
    X = 1.3 * n + offset * a
    jf = np.asarray(_JACFWD(camera, jnp.asarray(X)))
    jr = np.asarray(_JACREV(camera, jnp.asarray(X)))
    ref = _mp_jacobian(camera, X)
    scale = np.max(np.abs(ref))
    assert np.max(np.abs(jf - ref)) <= EXTREME_JAC_REL * scale, (jf, ref)
    assert np.max(np.abs(jr - ref)) <= EXTREME_JAC_REL * scale, (jr, ref)


@EXAMPLES
@given(
    e_exp=st.integers(-300, 300),
    dx=st.integers(-150, 150),
    dy=st.integers(-150, 150),
    r=st.sampled_from([0.75, 1.0001, 1.333, 2.4]),
)
def test_refrax_2d_over_1e_minus_300_to_1e300(e_exp, dx, dy, r):
    """refrax_2d_yu with e, s_x, s_y each anywhere in 1e-300..1e300 (their ratios up to 1e150) against the
    50-digit reference, within REFRAX_KAPPA_EPS kappa eps (or exact where the reference rounds to 0)."""
    e = 10.0**e_exp
    sx, sy = (
        e * 10.0 ** np.clip(dx, -300 - e_exp, 300 - e_exp),
        e * 10.0 ** np.clip(dy, -300 - e_exp, 300 - e_exp),
    )
    sx = np.array([sx, -0.7 * sx])
    sy = np.array([sy, 1.3 * sy])
    y, u = (np.asarray(a) for a in flatport.refrax_2d_yu(e, r, sx, sy))
    ref = reference_refrax(e, r, sx, sy)
    assert ref["ok"].all()
    for got, exact, kappa in ((y, ref["y"], ref["kappa_y"]), (u, ref["u"], ref["kappa_u"])):
        err = np.abs(got - exact)
        assert np.all(err <= REFRAX_KAPPA_EPS * np.maximum(kappa, 1.0) * EPS * np.abs(exact) + 1e-300), (
            got,
            exact,
            kappa,
        )


@pytest.mark.parametrize("layers", [(), ((0.01, 1.49),), ((0.004, 1.49), (0.02, 1.333))])
@pytest.mark.parametrize("ratio", [1.333, 0.75])
def test_points_on_an_interface_follow_one_convention(layers, ratio):
    """A point on the last interface is in the points' medium: its own refrax (one interface) or the
    one-sided limit h -> 0+ of its ray, valid where that ray continues; a point on the first or an inner
    interface of a layered port is inside the glass: invalid. The back-projected ray of every valid pixel
    passes through its point."""
    port = flatport.FlatPort([0.0, 0.0, 1.0], 0.05, ratio, layers)
    camera = flatport.RefractiveCamera(K, None, port)
    zs = np.asarray(port.interface_distances())
    x = np.array([0.0, 1e-300, 1e-12, 0.01, 0.03])
    for k, z in enumerate(zs):
        P = np.c_[x, np.zeros_like(x), np.full_like(x, z)]
        uv, ok = (np.asarray(a) for a in camera.project_with_mask(P))
        if k < len(zs) - 1:
            assert not ok.any() and np.all(np.isnan(uv))
            continue
        assert ok.all()
        o, d, okb = camera.backproject_with_mask(uv)
        miss = np.linalg.norm(np.cross(P - np.asarray(o), np.asarray(d)), axis=1)
        assert np.asarray(okb).all() and np.max(miss) < 1e-13
        # the limit from the water side: a point 1e-9 m deeper moves its pixel by O(f h / d) = 2e-5 px
        uv2 = np.asarray(camera.project(P + [0.0, 0.0, 1e-9]))
        assert np.allclose(uv2, uv, rtol=0, atol=EXTREME_INTERFACE_PX)
