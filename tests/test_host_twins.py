"""The core's host twins of its JAX kernels: `flatport.rotations_from_rvecs` / `rvecs_from_rotations`, the
lens' valid-radius search, `flatport.project_numpy`."""

import jax.numpy as jnp
import numpy as np
import pytest

import flatport
from flatport import _native
from flatport._distortion import _valid_s, valid_s_host
from tests.tolerances import HOST_TWIN_REL

needs_native = pytest.mark.skipif(not _native.AVAILABLE, reason="flatport._native_kernels was not built")


def test_rodrigues_host_twins_match_flatport():
    rng = np.random.default_rng(7)
    rvecs = np.concatenate(
        [
            rng.normal(size=(40, 3)),
            1e-9 * rng.normal(size=(5, 3)),
            np.zeros((1, 3)),
            [[np.pi - 1e-4, 0.0, 0.0]],
        ]
    )
    Rs = flatport.rotations_from_rvecs(rvecs)
    ref = np.stack([np.asarray(flatport.rotation_from_rvec(v)) for v in rvecs])
    assert np.max(np.abs(Rs - ref)) <= HOST_TWIN_REL
    back = flatport.rvecs_from_rotations(Rs)
    ref_back = np.stack([np.asarray(flatport.rvec_from_rotation(R)) for R in Rs])
    assert np.max(np.abs(back - ref_back)) <= HOST_TWIN_REL * np.pi
    assert flatport.rotations_from_rvecs(np.zeros((0, 3))).shape == (0, 3, 3)


def test_valid_radius_host_search_matches_the_kernel():
    rng = np.random.default_rng(11)
    for i in range(60):
        d = np.zeros(8)
        n = (4, 5, 8)[i % 3]
        d[:n] = rng.normal(size=n) * (0.01, 0.1, 0.5, 2.0)[i % 4]
        ref, host = float(_valid_s(jnp.asarray(d))), valid_s_host(d)
        assert (np.isinf(ref) and np.isinf(host)) or abs(host - ref) <= HOST_TWIN_REL * ref, (d, ref, host)
    assert np.isinf(valid_s_host(np.zeros(5)))


@needs_native
def test_project_numpy_is_the_cameras_projection():
    K = np.array([[1000.0, 0.0, 639.5], [0.0, 1000.0, 479.5], [0.0, 0.0, 1.0]])
    dist = np.array([-0.12, 0.03, 1e-3, -5e-4, 0.0])
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.normal(size=(500, 3)) * [1.0, 1.0, 0.2] + [0, 0, 1.5], [[0.0, 0.0, 1.0]]])
    cam = flatport.RefractiveCamera(K, dist, flatport.FlatPort([0.05, -0.02, 1.0], 0.03, 1.333))
    uv, ok = flatport.project_numpy(K, dist, [0.05, -0.02, 1.0], 0.03, 1.333, pts)
    uv_ref, ok_ref = cam.project_with_mask(pts)
    assert np.array_equal(ok, ok_ref) and not ok.all()
    np.testing.assert_array_equal(uv[ok], np.asarray(uv_ref)[ok])


_K = np.array([[1000.0, 0.0, 639.5], [0.0, 1000.0, 479.5], [0.0, 0.0, 1.0]])
_GOOD = dict(
    K=_K, dist=None, normal=[0.0, 0.0, 1.0], distance=0.05, ratio=1.333, points=np.array([[0.0, 0.0, 1.0]])
)


@pytest.mark.parametrize(
    ("bad", "error", "names"),
    [
        (dict(K=np.eye(2)), ValueError, "K"),
        (dict(K=np.diag([-1.0, 1.0, 1.0])), ValueError, "K"),
        (dict(dist=[0.1, 0.2, 0.3]), ValueError, "dist"),
        (dict(dist=[np.nan, 0.0, 0.0, 0.0]), ValueError, "dist"),
        (dict(normal=[0.0, 0.0, 0.0]), ValueError, "normal"),
        (dict(normal=[0.0, 1.0]), ValueError, "normal"),
        (dict(distance=-0.01), ValueError, "distance"),
        (dict(distance=True), TypeError, "distance"),
        (dict(ratio=np.nan), ValueError, "ratio"),
        (dict(points=np.ones((4, 2))), ValueError, "points_in_camera"),
        (dict(points=np.ones((4, 3), complex)), TypeError, "points_in_camera"),
    ],
)
def test_project_numpy_refuses_bad_camera_values_by_name(bad, error, names):
    a = {**_GOOD, **bad}
    with pytest.raises(error, match=names):
        flatport.project_numpy(a["K"], a["dist"], a["normal"], a["distance"], a["ratio"], a["points"])


def test_project_numpy_nan_rows_are_nan_with_mask_false():
    pts = np.array([[0.0, 0.0, 1.0], [np.nan, 0.0, 1.0], [0.1, 0.0, -1.0]])
    uv, ok = flatport.project_numpy(_K, None, [0.0, 0.0, 1.0], 0.05, 1.333, pts)
    assert ok.tolist() == [True, False, False]
    assert np.all(np.isfinite(uv[0])) and np.all(np.isnan(uv[1:]))


@pytest.mark.parametrize(
    ("fn", "value", "error"),
    [
        (flatport.rotations_from_rvecs, np.ones((4, 2)), ValueError),
        (flatport.rotations_from_rvecs, np.ones((2, 2, 3)), ValueError),
        (flatport.rotations_from_rvecs, np.ones((1, 3), complex), TypeError),
        (flatport.rotations_from_rvecs, np.full((1, 3), 1e13), ValueError),
        (flatport.rvecs_from_rotations, np.ones((2, 3)), ValueError),
        (flatport.rvecs_from_rotations, np.ones((1, 3, 3), complex), TypeError),
    ],
)
def test_rodrigues_host_twins_refuse_bad_input(fn, value, error):
    with pytest.raises(error, match="rvecs|Rs"):
        fn(value)


def test_rodrigues_host_twins_keep_nan_rows_to_themselves():
    R = flatport.rotations_from_rvecs(np.array([[np.nan, 0.0, 0.0], [0.1, 0.2, 0.3]]))
    assert np.all(np.isnan(R[0])) and np.all(np.isfinite(R[1]))
