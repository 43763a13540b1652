"""OpenCV distortion model, its inverse and valid radius; pinhole intrinsics.

Tolerances (tests/tolerances.py, with their reasons): OPENCV_PX (distort + apply_K vs cv2.projectPoints),
ROUND_TRIP_NORM (undistort(distort(x)) - x inside the valid range), K_ROUND_TRIP, FD_RTOL and
DISTORTION_FD_ATOL (AD Jacobians vs central differences, step 1e-6), RADIUS_RTOL (valid radius vs
1/sqrt(-3 k1)).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatport  # noqa: F401  (x64)
from flatport import opencv_adapter
from flatport._distortion import (
    distort,
    distort_with_mask,
    distortion_valid_radius,
    undistort,
    validate_dist,
)
from flatport._intrinsics import apply_K, apply_K_inverse, validate_K
from tests.helpers import central_difference
from tests.tolerances import DISTORTION_FD_ATOL as FD_ATOL
from tests.tolerances import FD_RTOL, K_ROUND_TRIP, OPENCV_PX, RADIUS_RTOL, ROUND_TRIP_NORM

K_TEST = np.array([[800.0, 0.0, 320.0], [0.0, 780.0, 240.0], [0.0, 0.0, 1.0]])


def random_dist(rng, n):
    """Realistic OpenCV coefficient sets (barrel and pincushion, small tangential)."""
    d = np.zeros(n)
    d[0] = rng.uniform(-0.5, 0.5)
    d[1] = rng.uniform(-0.3, 0.3)
    d[2:4] = rng.uniform(-2e-3, 2e-3, 2)
    if n >= 5:
        d[4] = rng.uniform(-0.1, 0.1)
    if n == 8:
        d[5] = d[0] + rng.uniform(-0.3, 0.3)
        d[6] = rng.uniform(-0.3, 0.3)
        d[7] = rng.uniform(-0.1, 0.1)
    return d


def disk_points(rng, n, radius):
    rho = radius * np.sqrt(rng.uniform(0, 1, n))
    th = rng.uniform(0, 2 * np.pi, n)
    return np.stack([rho * np.cos(th), rho * np.sin(th)], axis=1)


def g_prime(rho, d):
    """d/drho of rho R(rho^2), the radial map's slope (float64 numpy)."""
    k1, k2, _, _, k3, k4, k5, k6 = np.asarray(validate_dist(d))
    s = rho * rho
    p = 1 + s * (k1 + s * (k2 + s * k3))
    q = 1 + s * (k4 + s * (k5 + s * k6))
    dp = k1 + s * (2 * k2 + 3 * k3 * s)
    dq = k4 + s * (2 * k5 + 3 * k6 * s)
    return p / q + 2 * s * (dp * q - p * dq) / q**2, q


@pytest.mark.parametrize("n", [4, 5, 8])
def test_distort_then_K_matches_cv2_project_points(n):
    rng = np.random.default_rng(n)
    for _ in range(10):
        d = random_dist(rng, n)
        xy = disk_points(rng, 500, 1.2)
        z = rng.uniform(0.5, 20.0, (500, 1))
        points = np.concatenate([xy, np.ones((500, 1))], axis=1) * z
        ours = np.asarray(apply_K(K_TEST, distort(xy, d)))
        cv = opencv_adapter.project_points(points, np.zeros(3), np.zeros(3), K_TEST, d)
        assert np.max(np.abs(ours - cv)) < OPENCV_PX


@pytest.mark.parametrize("n", [4, 5, 8])
def test_undistort_round_trip_inside_valid_range(n):
    rng = np.random.default_rng(10 + n)
    for _ in range(8):
        d = random_dist(rng, n)
        rc = float(distortion_valid_radius(d))
        xy = disk_points(rng, 2000, min(0.95 * rc, 2.0))
        xy_d, valid_fwd = distort_with_mask(xy, d)
        assert bool(np.all(valid_fwd))
        x, valid = undistort(xy_d, d)
        assert bool(np.all(valid))
        err = np.max(np.abs(np.asarray(x) - xy) / np.maximum(1.0, np.abs(xy)))
        assert err < ROUND_TRIP_NORM


def test_validity_beyond_the_critical_radius():
    d = np.array([-0.3, 0.02, 1e-3, -1e-3, 0.0])
    rc = float(distortion_valid_radius(d))
    slope, _ = g_prime(np.array([rc * (1 - 1e-9), rc * (1 + 1e-9)]), d)
    assert slope[0] > 0 >= slope[1]
    th = np.linspace(0, 2 * np.pi, 50)
    ring = lambda r: np.stack([r * np.cos(th), r * np.sin(th)], axis=1)
    xy_d, valid = distort_with_mask(ring(1.05 * rc), d)
    assert not np.any(valid) and np.all(np.isnan(np.asarray(xy_d)))
    _, valid = distort_with_mask(ring(0.99 * rc), d)
    assert np.all(valid)
    # Distorted radii beyond the radial map's maximum have no preimage inside the valid disk.
    g_max = rc * (1 - 0.3 * rc**2 + 0.02 * rc**4)
    x, valid = undistort(ring(1.02 * g_max), d)
    assert not np.any(valid) and np.all(np.isnan(np.asarray(x)))


def test_valid_radius_closed_form_and_none():
    for k1 in (-0.05, -0.3, -1.7):
        rc = float(distortion_valid_radius([k1, 0.0, 0.0, 0.0]))
        assert abs(rc - 1 / np.sqrt(-3 * k1)) <= RADIUS_RTOL * rc
    assert np.isinf(float(distortion_valid_radius([0.1, 0.02, 0.0, 0.0])))
    assert np.isinf(float(distortion_valid_radius([])))
    # Denominator root first: R = 1 / (1 + k4 s) with k4 < 0 blows up at s = -1/k4 ...
    # ... but g' = (1 - k4 s)/(1 + k4 s)^2 > 0 until then, so the radius is the pole.
    rc = float(distortion_valid_radius([0, 0, 0, 0, 0, -0.5, 0, 0]))
    assert abs(rc - np.sqrt(2.0)) <= RADIUS_RTOL * rc


def test_valid_radius_is_the_first_sign_change_of_the_slope():
    rng = np.random.default_rng(3)
    for n in [4, 5, 8] * 20:
        d = random_dist(rng, n)
        rc = float(distortion_valid_radius(d))
        grid = np.linspace(0, min(rc, 50.0), 20001)[:-1]
        slope, q = g_prime(grid, d)
        assert np.all(slope > 0) and np.all(q > 0)
        if np.isfinite(rc):
            slope, q = g_prime(np.array(rc * (1 + 1e-9)), d)
            assert slope <= 0 or q <= 0


def test_valid_radius_gradient_matches_finite_differences():
    d = jnp.array([-0.3, 0.02, 1e-3, 2e-3, -0.01, 0.05, 0.01, 0.002])  # radius ~1.014
    grad = np.asarray(jax.grad(lambda v: distortion_valid_radius(v))(d))
    h = 1e-6
    fd = np.array(
        [
            (float(distortion_valid_radius(d.at[i].add(h))) - float(distortion_valid_radius(d.at[i].add(-h))))
            / (2 * h)
            for i in range(8)
        ]
    )
    np.testing.assert_allclose(grad, fd, rtol=FD_RTOL, atol=FD_ATOL)


def test_distort_jacobians_match_finite_differences():
    rng = np.random.default_rng(7)
    d = random_dist(rng, 8)
    xy = disk_points(rng, 5, 0.6)
    j_xy = np.asarray(jax.jacfwd(lambda v: distort(v, d))(jnp.asarray(xy)))  # (5, 2, 5, 2)
    fd_xy = central_difference(lambda v: distort(v, d), xy).reshape(5, 2, 5, 2)
    np.testing.assert_allclose(j_xy, fd_xy, rtol=FD_RTOL, atol=FD_ATOL)
    j_d = np.asarray(jax.jacfwd(lambda v: distort(xy, v))(jnp.asarray(d)))
    np.testing.assert_allclose(
        j_d, central_difference(lambda v: distort(xy, v), d), rtol=FD_RTOL, atol=FD_ATOL
    )
    j_rev = np.asarray(jax.jacrev(lambda v: distort(xy, v))(jnp.asarray(d)))
    np.testing.assert_allclose(j_rev, j_d, rtol=1e-12, atol=1e-15)


def test_undistort_gradients_are_exact():
    rng = np.random.default_rng(8)
    d = jnp.asarray(random_dist(rng, 5))
    xy = disk_points(rng, 5, 0.8)
    xy_d = distort(xy, d)
    und = lambda v, dv: undistort(v, dv)[0]
    # d undistort / d x_d is the inverse of d distort / d x at the preimage.
    j_u = np.asarray(jax.jacfwd(lambda v: und(v, d))(xy_d))
    j_d = np.asarray(jax.jacfwd(lambda v: distort(v, d))(jnp.asarray(xy)))
    for i in range(5):
        np.testing.assert_allclose(j_u[i, :, i, :] @ j_d[i, :, i, :], np.eye(2), atol=1e-12)
    j_p = np.asarray(jax.jacrev(lambda dv: und(xy_d, dv))(d))
    fd = central_difference(lambda dv: und(xy_d, dv), np.asarray(d))
    np.testing.assert_allclose(j_p, fd, rtol=FD_RTOL, atol=FD_ATOL)


def test_jit_and_vmap():
    rng = np.random.default_rng(9)
    d = jnp.asarray(random_dist(rng, 8))
    xy = jnp.asarray(disk_points(rng, 64, 0.7))
    np.testing.assert_array_equal(jax.jit(distort)(xy, d), distort(xy, d))
    x, valid = jax.jit(undistort)(distort(xy, d), d)
    assert bool(jnp.all(valid)) and float(jnp.max(jnp.abs(x - xy))) < ROUND_TRIP_NORM
    radii = jax.vmap(distortion_valid_radius)(jnp.stack([d, d * 0.5]))
    assert radii.shape == (2,)
    assert float(radii[0]) == float(distortion_valid_radius(d))


def test_bad_inputs_name_the_argument():
    with pytest.raises(ValueError, match="dist"):
        validate_dist(np.zeros(6))
    with pytest.raises(ValueError, match="dist"):
        validate_dist([np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="dist"):
        validate_dist(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="xy"):
        distort(np.zeros((3, 3)), np.zeros(4))
    with pytest.raises(ValueError, match="xy_d"):
        undistort(np.zeros(3), np.zeros(4))
    bad_K = [K_TEST[:2], K_TEST * [[1, 1, 1], [1, -1, 1], [1, 1, 1]], K_TEST + np.diag([0, 0, 1])]
    for K in bad_K + [np.where(np.eye(3) > 0, np.inf, K_TEST)]:
        with pytest.raises(ValueError, match="K"):
            validate_K(K)
    assert validate_dist(None).shape == (8,) and validate_dist(np.zeros((1, 5))).shape == (8,)


def test_intrinsics_round_trip_with_skew():
    rng = np.random.default_rng(11)
    K = K_TEST.copy()
    K[0, 1] = 1.5
    xy = disk_points(rng, 100, 1.0)
    uv = apply_K(K, xy)
    np.testing.assert_allclose(np.asarray(uv)[:, 1], 780 * xy[:, 1] + 240, rtol=0, atol=1e-9)
    assert np.max(np.abs(np.asarray(apply_K_inverse(K, uv)) - xy)) < K_ROUND_TRIP
    # Pixel convention: the principal point maps to (cx, cy); x = 0.5 / fx is half a pixel right.
    np.testing.assert_allclose(apply_K(K_TEST, [[0.5 / 800, 0.0]]), [[320.5, 240.0]], atol=1e-12)
