"""RefractiveCamera and FlatPort: the OpenCV oracle, round trips, Snell's law, masks, bad input, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import flatport

try:
    from flatport import opencv_adapter
except ImportError:  # the adapter lands with the lens work
    opencv_adapter = None
from tests import tolerances as tol
from tests.helpers import central_difference, tilted_normal

K = np.array([[1000.0, 0.0, 640.0], [0.0, 1005.0, 480.0], [0.0, 0.0, 1.0]])
DISTS = {
    4: np.array([-0.12, 0.03, 4e-4, -3e-4]),
    5: np.array([-0.12, 0.03, 4e-4, -3e-4, -0.004]),
    8: np.array([0.3, -0.1, 4e-4, -3e-4, 0.01, 0.45, -0.08, 0.03]),
}
IMAGE = (1280, 960)


def pixel_grid(nx=17, ny=13):
    u, v = np.meshgrid(np.linspace(0, IMAGE[0] - 1, nx), np.linspace(0, IMAGE[1] - 1, ny))
    return np.c_[u.ravel(), v.ravel()]


def random_points(n, seed, depth=(0.5, 5.0), half_fov=0.5):
    rng = np.random.default_rng(seed)
    z = rng.uniform(*depth, n)
    return np.c_[rng.uniform(-half_fov, half_fov, (n, 2)) * z[:, None], z]


@pytest.mark.parametrize("n_dist", [4, 5, 8])
@pytest.mark.parametrize("tilt", [0.0, 20.0])
def test_ratio_one_equals_cv2_project_points(n_dist, tilt):
    port = flatport.FlatPort(tilted_normal(tilt), 0.05, 1.0)
    cam = flatport.RefractiveCamera(K, DISTS[n_dist], port)
    pts = random_points(2000, seed=n_dist)
    uv, ok = cam.project_with_mask(pts)
    ref = opencv_adapter.project_points(pts, np.zeros(3), np.zeros(3), K, DISTS[n_dist])
    assert bool(np.all(ok))
    assert np.max(np.abs(np.asarray(uv) - ref)) < tol.CV2_PROJECT_PX


PORTS = {
    "water": dict(ratio=1.333, layers=()),
    "glass_window": dict(ratio=1.333, layers=((0.012, 1.49),)),
    "tank_from_air": dict(ratio=1.0, layers=((0.3, 1.333),)),
    "two_slabs": dict(ratio=1.34, layers=((0.01, 1.49), (0.02, 1.6))),
}


@pytest.mark.parametrize("kind", sorted(PORTS))
@pytest.mark.parametrize("tilt", [0.0, 15.0, 30.0])
def test_backproject_project_round_trip(kind, tilt):
    port = flatport.FlatPort(tilted_normal(tilt), 0.05, **PORTS[kind])
    cam = flatport.RefractiveCamera(K, DISTS[5], port)
    pix = pixel_grid()
    origins, dirs, ok = cam.backproject_with_mask(pix)
    assert bool(np.all(ok)), "every pixel of this lens sees through the port"
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-15)
    for depth in (0.01, 0.3, 3.0, 100.0):
        pts = origins + depth * dirs
        uv, okp = cam.project_with_mask(pts)
        assert bool(np.all(okp))
        assert np.max(np.abs(np.asarray(uv) - pix)) < tol.ROUND_TRIP_PX * max(1.0, depth)
        # and the other way: the ray of the projected pixel passes through the point
        o2, d2 = cam.backproject(uv)
        w = pts - o2
        miss = np.linalg.norm(w - np.sum(w * d2, axis=1)[:, None] * d2, axis=1)
        scale = np.asarray(pts @ port.normal)
        assert np.max(miss / scale) < tol.ROUND_TRIP_REL


def test_refrax_path_obeys_snell_at_every_interface():
    port = flatport.FlatPort(tilted_normal(12.0), 0.04, 1.34, layers=((0.01, 1.49), (0.02, 1.6)))
    pts = random_points(500, seed=3, depth=(0.2, 20.0))
    path = np.asarray(flatport.refrax_path(pts, port))
    n = np.asarray(port.normal)
    nodes = np.concatenate([np.zeros((len(pts), 1, 3)), path, pts[:, None, :]], axis=1)
    seg = np.diff(nodes, axis=1)
    seg /= np.linalg.norm(seg, axis=2, keepdims=True)
    sines = np.linalg.norm(np.cross(seg, n), axis=2)
    invariant = sines * np.asarray(port.media_indices())[None, :]
    np.testing.assert_allclose(invariant, np.broadcast_to(invariant[:, :1], invariant.shape), rtol=1e-13)
    # the path stays in the plane through the camera centre, the point and the normal
    plane_normal = np.cross(pts, n)
    assert np.max(np.abs(np.einsum("nkj,nj->nk", path, plane_normal))) < 1e-13 * np.max(np.abs(pts))
    # crossings lie on their interfaces
    np.testing.assert_allclose(
        path @ n, np.broadcast_to(port.interface_distances(), path.shape[:2]), atol=1e-15
    )


def test_layers_of_camera_side_index_change_nothing():
    # A slab with the camera side's own index is no interface at all.
    base = flatport.FlatPort(tilted_normal(10.0), 0.05, 1.333)
    slab = flatport.FlatPort(tilted_normal(10.0), 0.03, 1.333, layers=((0.02, 1.0),))
    pts = random_points(300, seed=4)
    a = np.asarray(flatport.RefractiveCamera(K, None, base).project(pts))
    b = np.asarray(flatport.RefractiveCamera(K, None, slab).project(pts))
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)


def test_invalid_rows_are_nan_with_mask():
    port = flatport.FlatPort([0, 0, 1.0], 0.05, 1.333, layers=((0.01, 1.49),))
    cam = flatport.RefractiveCamera(K, DISTS[5], port)
    pts = np.array(
        [
            [0.1, 0.0, 2.0],  # fine
            [0.1, 0.0, 0.03],  # camera side of the port
            [0.1, 0.0, 0.055],  # inside the glass
            [0.0, 0.0, -1.0],  # behind the camera (and the camera side)
            [50.0, 0.0, 1.0],  # far outside the distortion's valid range
            [np.nan, 0.0, 1.0],  # not finite
        ]
    )
    uv, ok = cam.project_with_mask(pts)
    assert np.asarray(ok).tolist() == [True, False, False, False, False, False]
    assert np.all(np.isnan(np.asarray(uv)[1:]))
    # camera in water looking into air: rays beyond the critical angle are reflected, not refracted
    diver = flatport.RefractiveCamera(K, None, flatport.FlatPort([0, 0, 1.0], 0.05, 0.75))
    o, d, okb = diver.backproject_with_mask(np.array([[640.0, 480.0], [640.0 + 1000 * 1.5, 480.0]]))
    assert np.asarray(okb).tolist() == [True, False]
    assert np.all(np.isnan(np.asarray(d)[1]))


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        (dict(normal=[0, 0, 0], distance=0.05, ratio=1.3), "normal"),
        (dict(normal=[0, 0, np.inf], distance=0.05, ratio=1.3), "normal"),
        (dict(normal=[0, 1], distance=0.05, ratio=1.3), "normal"),
        (dict(normal=[0, 0, 1], distance=0.0, ratio=1.3), "distance"),
        (dict(normal=[0, 0, 1], distance=np.nan, ratio=1.3), "distance"),
        (dict(normal=[0, 0, 1], distance=0.05, ratio=-1.0), "ratio"),
        (dict(normal=[0, 0, 1], distance=0.05, ratio=np.inf), "ratio"),
        (dict(normal=[0, 0, 1], distance=0.05, ratio=1.3, layers=((-0.01, 1.5),)), "thickness"),
        (dict(normal=[0, 0, 1], distance=0.05, ratio=1.3, layers=((0.01, 0.0),)), "ratio"),
        (dict(normal=[0, 0, 1], distance=0.05, ratio=1.3, layers=((0.01,),)), "layers"),
    ],
)
def test_bad_port_raises_value_error_naming_argument(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        flatport.FlatPort(**kwargs)


def test_bad_types_and_shapes():
    with pytest.raises(TypeError, match="normal"):
        flatport.FlatPort(["a", "b", "c"], 0.05, 1.3)
    with pytest.raises(TypeError, match="port"):
        flatport.RefractiveCamera(K, None, port="water")
    cam = flatport.RefractiveCamera(K, None, flatport.FlatPort([0, 0, 1.0], 0.05, 1.333))
    with pytest.raises(ValueError, match="points_in_camera"):
        cam.project(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="pixels"):
        cam.backproject(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="dist"):
        flatport.RefractiveCamera(K, np.zeros(6), flatport.FlatPort([0, 0, 1.0], 0.05, 1.333))
    with pytest.raises(ValueError, match="K"):
        flatport.RefractiveCamera(np.eye(2), None, flatport.FlatPort([0, 0, 1.0], 0.05, 1.333))


def _project(params, pts):
    normal, d, r, fx, fy, cx, cy, t = params
    Kp = jnp.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    port = flatport.FlatPort(normal, d, r, layers=((t, 1.49),))
    return flatport.RefractiveCamera(Kp, DISTS[5], port).project(pts)


def test_gradients_match_finite_differences_forward_and_reverse():
    pts = jnp.asarray(np.vstack([random_points(4, seed=5), [[0.0, 0.0, 1.5]]]))  # incl. a point on the axis
    params = (jnp.asarray(tilted_normal(8.0)), 0.05, 1.333, 1000.0, 1005.0, 640.0, 480.0, 0.01)
    params = tuple(jnp.asarray(p, jnp.float64) for p in params)
    jf = jax.jacfwd(_project)(params, pts)
    jr = jax.jacrev(_project)(params, pts)
    for k in range(len(params)):

        def f(v, k=k):
            p = list(params)
            p[k] = v
            return _project(tuple(p), pts)

        fd = central_difference(f, params[k], 1e-6, relative=True)
        scale = np.max(np.abs(fd)) + 1.0
        assert np.all(np.isfinite(np.asarray(jf[k])))
        np.testing.assert_allclose(np.asarray(jf[k]), fd, rtol=tol.FD_RTOL, atol=tol.FD_RTOL * scale)
        np.testing.assert_allclose(
            np.asarray(jr[k]), np.asarray(jf[k]), rtol=tol.JACREV_REL, atol=tol.JACREV_REL * scale
        )
    jp = jax.jacfwd(lambda p: _project(params, p))(pts)
    fd = central_difference(lambda p: _project(params, p), pts, 1e-7, relative=True)
    np.testing.assert_allclose(np.asarray(jp), fd, rtol=tol.FD_RTOL, atol=tol.FD_RTOL * np.max(np.abs(fd)))


@given(
    st.floats(0.0, 30.0),
    st.floats(1e-3, 0.3),
    st.floats(0.7, 1.8),
    st.floats(-2.0, 2.0),
    st.floats(-2.0, 2.0),
    st.floats(1e-6, 50.0),  # strictly beyond: a point on the plane may round to the camera side
)
def test_refrax_property_snell_and_coplanarity(tilt, d, r, x, y, beyond):
    port = flatport.FlatPort(tilted_normal(tilt, 70.0), d, r)
    n = np.asarray(port.normal)
    p = np.array([[x, y, 1.0]])
    p = p + (d + beyond - float(p[0] @ n)) * n  # put the point `beyond` metres past the port
    R = np.asarray(flatport.refrax(p, port))[0]
    assert abs(R @ n - d) <= 1e-15 * max(1.0, d)
    v1, v2 = R / np.linalg.norm(R), p[0] - R
    if np.linalg.norm(v2) > 1e-12:
        v2 = v2 / np.linalg.norm(v2)
        s1, s2 = np.linalg.norm(np.cross(v1, n)), np.linalg.norm(np.cross(v2, n))
        assert abs(s1 - r * s2) <= 1e-12
        assert abs(np.cross(v1, v2) @ n) <= 1e-12


@pytest.mark.parametrize("ratio", [0.75, 1.0, 1.0 + 1e-12, 1.333])
def test_traced_port_ratio_takes_one_branch_with_the_same_result(ratio):
    # A camera passed into a jitted function has a traced ratio: the solver then picks the rarer medium with
    # one lax.cond for all points. It must agree with the constant-ratio path, for r < 1 (the eye in water),
    # r = 1 and r > 1, values and derivatives.
    port = flatport.FlatPort(tilted_normal(10.0), 0.04, ratio)
    cam = flatport.RefractiveCamera(K, DISTS[5], port)
    pts = random_points(300, seed=7)
    const = jax.jit(lambda p: cam.project_with_mask(p))(pts)
    traced = jax.jit(lambda c, p: c.project_with_mask(p))(cam, pts)
    np.testing.assert_array_equal(np.asarray(traced[1]), np.asarray(const[1]))
    assert np.asarray(const[1]).sum() > 200
    np.testing.assert_allclose(traced[0], const[0], rtol=0, atol=tol.CV2_PROJECT_PX, equal_nan=True)

    def pixels(r):
        c = flatport.RefractiveCamera(K, DISTS[5], flatport.FlatPort(tilted_normal(10.0), 0.04, r))
        return c.project(pts[:20])

    d_ad = jax.jacfwd(pixels)(jnp.float64(ratio))
    h = 1e-6 * ratio
    d_fd = (pixels(ratio + h) - pixels(ratio - h)) / (2 * h)
    scale = float(np.max(np.abs(d_fd)))
    np.testing.assert_allclose(d_ad, d_fd, rtol=tol.FD_RTOL, atol=tol.FD_RTOL * scale)


def test_normalized_coordinates_invert_the_lens_and_flag_bad_rows():
    cam = flatport.RefractiveCamera(K, DISTS[5], flatport.FlatPort(tilted_normal(5.0), 0.05, 1.333))
    pix = pixel_grid(9, 7)
    x, y, ok = cam.normalized_coordinates(pix)
    assert np.asarray(ok).all()
    back = flatport.apply_K(cam.K, flatport.distort(jnp.stack([x, y], axis=-1), cam.dist))
    np.testing.assert_allclose(back, pix, rtol=0, atol=tol.ROUND_TRIP_PX)
    rays, ok_r = cam.camera_rays(pix)
    np.testing.assert_allclose(rays[:, 0] / rays[:, 2], x, rtol=1e-14, atol=1e-15)
    # NaN, inf, and a pixel beyond the lens model's valid radius (2.07 in normalised units for this dist)
    bad = np.array([[np.nan, 10.0], [np.inf, 0.0], [1e5, 480.0], [640.0, 480.0]])
    x, y, ok = cam.normalized_coordinates(bad)
    assert np.asarray(ok).tolist() == [False, False, False, True]
    assert np.all(np.asarray(x)[:3] == 0) and np.all(np.asarray(y)[:3] == 0)
    with pytest.raises(ValueError, match="pixels"):
        cam.normalized_coordinates(np.zeros((4, 3)))
