"""The native kernels (flatport/_native.cpp) agree with the JAX kernels, which stay the reference.

The public calls on numpy rows (refrax_2d with one port, RefractiveCamera.project / backproject with one
interface) run the native loop where the extension is built; these tests run each call both ways
(flatport._native.ENABLED) and compare: the same NaN rows and masks, values within NATIVE_REL of each row's
largest value. Rows that the native kernel flags (closed-form branches, extreme inputs, unconverged
undistortion) are the JAX kernel's own results.
"""

import numpy as np
import pytest

import flatport
from flatport import _native
from tests.helpers import native_and_reference
from tests.tolerances import NATIVE_REL

pytestmark = pytest.mark.skipif(not _native.AVAILABLE, reason="flatport._native_kernels was not built")

K = np.array([[1000.0, 0.0, 639.5], [0.0, 1000.0, 479.5], [0.0, 0.0, 1.0]])


def assert_close(a, b, scale):
    """Same NaN entries; elsewhere |a - b| <= NATIVE_REL * scale (the row's largest value, broadcast)."""
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = np.isfinite(b)
    scale = np.broadcast_to(scale, b.shape)[ok]
    err = np.abs(a - b)[ok] / np.maximum(scale, np.finfo(float).tiny)
    assert err.max(initial=0.0) <= NATIVE_REL, err.max()


def row_scale(*arrays):
    """Each row's largest |value| over the arrays (rows first; NaN rows count as 0)."""
    m = [np.nan_to_num(np.abs(a), nan=0.0).reshape(a.shape[0], -1).max(axis=1) for a in arrays]
    out = np.maximum.reduce(m)
    return out.reshape((-1,) + (1,) * (arrays[0].ndim - 1))


def _refrax_rows(seed=0):
    rng = np.random.default_rng(seed)
    n = 20000
    z = rng.uniform(0.3, 5.0, n)
    sx, sy = z - 0.05, rng.uniform(-1.0, 1.0, n) * z
    wild = 10.0 ** rng.uniform(-300, 300, (2, 2000)) * rng.choice([-1.0, 1.0], (2, 2000))
    special = np.array(
        [
            [0.0, 1.0],
            [1.0, 0.0],
            [0.0, 0.0],
            [np.nan, 1.0],
            [1.0, np.inf],
            [-3.0, -2.0],
            [1e300, 1e-300],
            [1e-300, 1e300],
            [1e-12, 1.0],
            [2.0, 1e-12],
            [-0.0, 5.0],
            [5.0, -0.0],
        ]
    ).T
    return np.concatenate([sx, wild[0], special[0]]), np.concatenate([sy, wild[1], special[1]])


@pytest.mark.parametrize(
    "e, r",
    [
        (0.05, 1.333),
        (0.05, 0.75),
        (1e-3, 1.0 + 1e-7),
        (2.0, 2.4),
        (0.0, 1.333),
        (0.05, 1.0),
        (3e-9, 1.5),
        (0.05, 1e6),
    ],
)
@pytest.mark.parametrize("iterations", [None, 2, 7])
def test_refrax_native_matches_jax(e, r, iterations):
    sx, sy = _refrax_rows()
    (yn, un), (yj, uj) = native_and_reference(
        lambda: flatport.refrax_2d_yu(e, r, sx, sy, iterations=iterations)
    )
    # y may be ill-conditioned where u is not (kappa_y ~ 1e4 for a tiny e): the scale is max(|y|, |u|) ~ |s_y|
    scale = np.maximum(np.abs(yj), np.abs(uj))
    assert_close(yn, yj, scale)
    assert_close(un, uj, scale)
    y_only, y_ref = native_and_reference(lambda: flatport.refrax_2d(e, r, sx, sy, iterations=iterations))
    assert_close(y_only, y_ref, scale)
    assert isinstance(yn, np.ndarray) and yn.dtype == np.float64


def test_refrax_native_broadcasts_and_keeps_shapes():
    rng = np.random.default_rng(3)
    sx, sy = rng.uniform(0.1, 2.0, (40, 1)), rng.uniform(-1.0, 1.0, (1, 30))
    yn, yj = native_and_reference(lambda: flatport.refrax_2d(0.05, 1.333, sx, sy))
    assert yn.shape == (40, 30)
    assert_close(yn, yj, np.abs(np.broadcast_to(sy, yj.shape)))


def _scene(n, seed):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.2, 6.0, n)
    pts = np.c_[rng.uniform(-0.7, 0.7, n) * z, rng.uniform(-0.5, 0.5, n) * z, z]
    odd = np.array(
        [
            [0.0, 0.0, 1.0],
            [1e-9, 0.0, 2.0],
            [0.0, 0.0, 0.01],
            [0.0, 0.0, -1.0],
            [np.nan, 0.0, 1.0],
            [np.inf, 0.0, 1.0],
            [1e8, 0.0, 1.0],
            [0.0, 0.0, 1e30],
            [5.0, 5.0, 0.1],
            [0.3, 0.2, 0.05],
        ]
    )
    return np.r_[pts, odd]


LENSES = [
    None,
    [-0.05, 0.01, 0.0, 0.0, 0.0],
    [0.1, 0.0, 0.0, 0.0],
    [-0.3, 0.1, 1e-3, -2e-3, 0.01, 0.1, 0.01, 0.001],
]
PORTS = [
    ([np.sin(0.02), 0.0, np.cos(0.02)], 0.05, 1.333),
    ([0.0, 0.0, 1.0], 0.02, 1.5),
    ([0.0, 0.0, 1.0], 0.02, 0.75),
]


# Every (lens, port) pair once, the skew alternating so that every lens and every port is tested with and
# without skew: 12 of the full grid's 24 cases and 12 of its 16 compiled structures (the grid took 102 s of a
# 2-core suite run).
CASES = [
    pytest.param(d, p, 0.7 * ((i + j) % 2), id=f"lens{i}-port{j}-skew{0.7 * ((i + j) % 2)}")
    for i, d in enumerate(LENSES)
    for j, p in enumerate(PORTS)
]


@pytest.mark.parametrize(("dist", "port", "skew"), CASES)
def test_camera_native_matches_jax(dist, port, skew):
    Kc = K.copy()
    Kc[0, 1] = skew
    cam = flatport.RefractiveCamera(Kc, dist, flatport.FlatPort(*port))
    pts = _scene(30000, 1)
    (uvn, okn), (uvj, okj) = native_and_reference(lambda: cam.project_with_mask(pts))
    np.testing.assert_array_equal(okn, okj)
    # pixels: measured from the image corner, so the scale is at least the focal length (a pixel at (1, 2)
    # is not a small number, it is the corner of a 1000 px projection)
    px_scale = np.maximum(row_scale(uvj), Kc[0, 0])
    assert_close(uvn, uvj, px_scale)
    uv_only, uv_ref = native_and_reference(lambda: cam.project(pts))
    assert_close(uv_only, uv_ref, px_scale)
    pixels = uvj[okj]
    (on, dn, bn), (oj, dj, bj) = native_and_reference(lambda: cam.backproject_with_mask(pixels))
    np.testing.assert_array_equal(bn, bj)
    assert_close(on, oj, row_scale(oj))
    assert_close(dn, dj, row_scale(dj))
    (pn, qn), (pj, qj) = native_and_reference(lambda: cam.backproject(pixels))
    assert_close(pn, pj, row_scale(oj))
    assert_close(qn, qj, row_scale(dj))
