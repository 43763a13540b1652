"""The input contract of the public entry points (issue 12): each case the issue lists, as it was found.

Every public entry point checks its arguments through flatport._checks: wrong types and dtypes (complex
included) are TypeErrors, wrong shapes, ranges and structural values ValueErrors, each naming the argument;
per-point problems stay NaN rows with a False mask.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flatport
from flatport import calib, data_synth, reconstruct
from flatport.data_synth.rig import stereo_rig

K = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 480.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def cam():
    return flatport.RefractiveCamera(K, None, flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 1.333))


@pytest.fixture(scope="module")
def syn():
    return stereo_rig(baseline=0.2)


def test_on_axis_points_at_1e_40_and_1e50_project_exactly(cam):
    """project_with_mask([[1e-40, 0, 1], [1e50, 0, 1e50]]) gave NaN pixels with mask True."""
    uv, ok = cam.project_with_mask(np.array([[1e-40, 0.0, 1.0], [1e50, 0.0, 1e50]]))
    uv, ok = np.asarray(uv), np.asarray(ok)
    assert ok.all() and np.all(np.isfinite(uv))
    # 1e-40 m off the axis: the paraxial pixel offset fx * 1e-40 / (d + h / r) is far below rounding
    assert uv[0].tolist() == [640.0, 480.0]
    # 1e50 m along (1, 0, 1): the direction's vanishing point, the water ray at 45 deg and the air ray at
    # asin(1.333 sin 45 deg) (the port's 5 cm moves it by 1e-51 of itself)
    x = np.tan(np.arcsin(1.333 * np.sin(np.pi / 4)))
    assert uv[1, 0] == pytest.approx(640.0 + 1000.0 * x, rel=1e-12)


def test_mask_never_says_valid_for_a_nan_pixel(cam):
    rng = np.random.default_rng(0)
    exps = rng.uniform(-300, 300, (200, 3))
    P = np.sign(rng.normal(size=(200, 3))) * 10.0**exps
    uv, ok = cam.project_with_mask(P)
    assert not np.any(np.asarray(ok) & ~np.all(np.isfinite(np.asarray(uv)), axis=1))


@pytest.mark.parametrize("bad, err", [(-1, ValueError), (0, ValueError), (2.5, TypeError), (100000, ValueError),
                                      (True, TypeError), ("4", TypeError), (np.array([4]), TypeError)])  # fmt: skip
def test_iteration_counts_are_integers_in_range(bad, err, cam, syn):
    """iterations=-1 or 2.5 was accepted (14.5 px off with mask True); 100000 hung the compiler."""
    port = cam.port
    with pytest.raises(err, match="iterations"):
        flatport.RefractiveCamera(K, None, port, iterations=bad)
    with pytest.raises(err, match="iterations"):
        flatport.refrax(np.ones((1, 3)), port, iterations=bad)
    with pytest.raises(err, match="iterations"):
        flatport.refrax_2d(1.0, 1.333, 1.0, 1.0, iterations=bad)
    if not isinstance(bad, int) or bad < 0 or bad > 16:
        with pytest.raises(err, match="iterations"):
            reconstruct.triangulate(syn, np.zeros((1, 2)), np.zeros((1, 2)), method="refined", iterations=bad)
    with pytest.raises(err, match="iterations"):
        flatport.undistort(np.zeros((1, 2)), None, iterations=-1 if bad == 0 else bad)


def test_refrax_2d_far_along_the_line():
    """refrax_2d_yu(1, 1.333, 1e200, 1) returned (0, 0)."""
    y, u = (float(v) for v in flatport.refrax_2d_yu(1.0, 1.333, 1e200, 1.0))
    assert y == pytest.approx(1.333e-200, rel=1e-14) and u == pytest.approx(1.0, rel=1e-15)
    y, u = (float(v) for v in flatport.refrax_2d_yu(1.0, 1.333, 1.0, 1e200))  # far along the line: saturated
    assert u == pytest.approx(1.0 / np.sqrt(1.333**2 - 1.0), rel=1e-14) and y == pytest.approx(
        1e200, rel=1e-15
    )


def test_segment_lengths_refuses_a_negative_covariance():
    """A negative covariance gave sigma = 0, valid."""
    a, b = np.zeros((2, 3)), np.ones((2, 3))
    good = np.stack([np.eye(3) * 1e-6] * 2)
    bad = good.copy()
    bad[1] = -np.eye(3)
    with pytest.raises(ValueError, match=r"cov_b\[1\].*not a covariance"):
        reconstruct.segment_lengths(a, b, good, bad)
    unknown = good.copy()
    unknown[1] = np.nan  # an unknown covariance is a per-row failure, not an error
    L, sd, ok = reconstruct.segment_lengths(a, b, good, unknown)
    assert ok.tolist() == [True, False] and np.isnan(sd[1]) and sd[0] > 0


def _complex_calls(cam, syn):
    c3 = np.zeros((2, 3)) + 1j
    c2 = np.zeros((2, 2)) + 1j
    port = cam.port
    return {
        "points_in_camera": lambda: cam.project(c3),
        "pixels": lambda: cam.backproject(c2),
        "normal": lambda: flatport.FlatPort([0, 0, 1 + 1j], 0.05, 1.333),
        "distance": lambda: flatport.FlatPort([0, 0, 1], 0.05 + 0j, 1.333),
        "K": lambda: flatport.RefractiveCamera(K + 0j, None, port),
        "dist": lambda: flatport.RefractiveCamera(K, np.zeros(4) + 0j, port),
        "sx": lambda: flatport.refrax_2d_yu(1.0, 1.333, 1 + 1j, 1.0),
        "r": lambda: flatport.refrax_quartic(1.0, 1.333 + 0j, 1.0, 1.0),
        "rvec": lambda: flatport.rotation_from_rvec([0.1 + 1j, 0, 0]),
        "points": lambda: flatport.transform_points(np.eye(3), np.zeros(3), c3),
        "xy": lambda: flatport.distort(c2, None),
        "e": lambda: flatport.characteristic_conic(1 + 0j, 1.333),
        "uv_left": lambda: reconstruct.triangulate(syn, c2, np.zeros((2, 2))),
        "points_a": lambda: reconstruct.segment_lengths(c3, c3, np.zeros((2, 3, 3)), np.zeros((2, 3, 3))),
        "R": lambda: calib.StereoRig(syn.left, syn.right, np.eye(3) + 0j, syn.t),
    }


def test_complex_input_is_a_type_error_naming_the_argument(cam, syn):
    """Complex inputs silently lost their imaginary part."""
    for name, call in _complex_calls(cam, syn).items():
        with pytest.raises(TypeError, match=rf"{name} must be real numbers"):
            call()


@pytest.mark.parametrize("rig_class", [calib.StereoRig, data_synth.StereoRig])
def test_stereo_rig_checks_its_parts(rig_class, syn):
    """StereoRig(left="a"), a NaN or inf t, a reflection R were accepted."""
    with pytest.raises(TypeError, match="left must be a flatport.RefractiveCamera"):
        rig_class(left="a", right=syn.right, R=np.eye(3), t=np.zeros(3))
    with pytest.raises(TypeError, match="right must be"):
        rig_class(syn.left, None, np.eye(3), np.zeros(3))
    for t in ([np.nan, 0, 0], [np.inf, 0, 0]):
        with pytest.raises(ValueError, match="t must be finite"):
            rig_class(syn.left, syn.right, syn.R, t)
    with pytest.raises(ValueError, match="reflection"):
        rig_class(syn.left, syn.right, np.diag([1.0, 1.0, -1.0]), syn.t)
    with pytest.raises(ValueError, match="R must be a rotation"):
        rig_class(syn.left, syn.right, 2 * np.eye(3), syn.t)
    with pytest.raises(ValueError, match="t must have shape"):
        rig_class(syn.left, syn.right, syn.R, [0.1, 0.0])


def test_triangulate_checks_extrinsics_and_devices(syn):
    uv = np.zeros((2, 2))
    with pytest.raises(ValueError, match="reflection"):
        reconstruct.triangulate(syn.left, syn.right, np.diag([1.0, 1.0, -1.0]), syn.t, uv, uv)
    with pytest.raises(ValueError, match="t must be finite"):
        reconstruct.triangulate(syn.left, syn.right, syn.R, [np.nan, 0, 0], uv, uv)
    with pytest.raises(TypeError, match="devices must be jax devices"):  # was AttributeError
        reconstruct.triangulate(syn, uv, uv, devices=["cpu"])
    with pytest.raises(TypeError, match="devices must be a sequence"):
        reconstruct.triangulate(syn, uv, uv, devices="cpu")
    # traced: the rotation is checked by equinox.error_if
    f = jax.jit(lambda R: reconstruct.triangulate(syn.left, syn.right, R, syn.t, uv, uv).points)
    assert f(jnp.asarray(syn.R)).shape == (2, 3)
    with pytest.raises(Exception, match="R must be a rotation matrix"):
        f(jnp.diag(jnp.array([1.0, 1.0, -1.0]))).block_until_ready()


def test_rig_dictionaries_that_cannot_be_rigs(syn):
    """StereoRig.from_dict with missing keys raised KeyError, a list AttributeError."""
    rig = calib.StereoRig(syn.left, syn.right, syn.R, syn.t)
    d = rig.to_dict()
    with pytest.raises(ValueError, match="missing key"):
        calib.StereoRig.from_dict({k: v for k, v in d.items() if k != "t"})
    with pytest.raises(ValueError, match="JSON object"):
        calib.StereoRig.from_dict([d])
    bad = {**d, "left": {**d["left"], "port": {**d["left"]["port"], "ratio": "1.333"}}}
    with pytest.raises(ValueError, match="left: ratio must be real numbers"):
        calib.StereoRig.from_dict(bad)
    bad = {**d, "left": {**d["left"], "port": {**d["left"]["port"], "distance": -0.05}}}
    with pytest.raises(ValueError, match="left: distance must be finite and > 0"):
        calib.StereoRig.from_dict(bad)
    assert calib.StereoRig.from_dict(d).baseline == pytest.approx(rig.baseline)


def test_backproject_of_one_pixel_names_the_shape(cam):
    """backproject(np.zeros(2)) raised IndexError."""
    with pytest.raises(ValueError, match=r"pixels must have shape \(N, 2\), got \(2,\).*reshape"):
        cam.backproject(np.zeros(2))


@pytest.mark.parametrize("pattern", [(1, 1), (2, 9), (0, 0), (9,), "9x6", (9.5, 6)])
def test_board_patterns_that_cannot_be_detected(pattern):
    """A (1, 1) board pattern raised cv2.error."""
    from flatport import opencv_adapter

    img = np.zeros((64, 64), np.uint8)
    with pytest.raises(ValueError, match="pattern_size"):
        opencv_adapter.find_chessboard_corners(img, pattern)
    with pytest.raises(ValueError, match="pattern_size"):
        calib.detect_chessboard([img], pattern, 0.03)


def test_a_board_square_whose_corners_overflow_is_refused():
    """square = 1.7e308 m (the slow detection fuzz found it) overflowed into a RuntimeWarning."""
    img = np.zeros((64, 64), np.uint8)
    with pytest.raises(ValueError, match="square .* too large"):
        calib.detect_chessboard([img], (3, 3), 1.7e308)
    with pytest.raises(ValueError, match="square .* too large"):
        data_synth.checkerboard_points(2, 3, 1.7e308)


def test_a_tiny_image_holds_no_board():
    from flatport import opencv_adapter

    assert opencv_adapter.find_chessboard_corners(np.zeros((1, 1), np.uint8), (9, 6)) is None


def test_quartic_root_count_with_a_nan_row():
    """A NaN in one row raised LinAlgError for the whole batch."""
    for method in ("eig", "sturm"):
        counts = flatport.quartic_real_root_count(
            [1.0, np.nan, 1.0], 0.75, [0.1, 1.0, 5.0], [0.1, 1.0, 5.0], method
        )
        assert counts[1] == -1 and counts[0] >= 2 and counts[2] >= 2
    # huge and tiny scales: the scaled quartic, not overflowing coefficients
    big = flatport.quartic_real_root_count(1e100, 0.75, 0.1e100, 0.1e100)
    assert int(big) == int(flatport.quartic_real_root_count(1.0, 0.75, 0.1, 0.1))


@pytest.mark.parametrize(
    "call, err, name",
    [
        (lambda: flatport.characteristic_conic("a", 1.0), TypeError, "e"),
        (lambda: flatport.involute_conic(1.0, None), TypeError, "r"),
        (lambda: flatport.diacaustic(np.ones(3), 1.2, np.zeros(2)), ValueError, "broadcast"),
        (lambda: flatport.diacaustic(1.0, 1.2, 0.0, form=True), ValueError, "form"),
        (lambda: flatport.diacaustic_from_refrax(1.0, 1.2, [[1.0], "x"]), ValueError, "y"),
        (lambda: flatport.inside_diacaustic(1.0, 1.2, 1.0, np.zeros(3, bool)), TypeError, "sy"),
        (lambda: flatport.quartic_real_root_count(1.0, 1.2, 1.0, 1.0, tol=-1.0), ValueError, "tol"),
    ],
)
def test_conics_and_diacaustics_name_the_argument(call, err, name):
    """The conic and diacaustic functions gave raw JAX errors."""
    with pytest.raises(err, match=name):
        call()


def test_axis_derivatives_and_covariance_straight_ahead(cam, syn):
    """jacfwd(project) at the axis gave 0 where finite differences give 1311 px/m; the covariance of a point
    straight ahead came back NaN."""
    f = lambda X: cam.project(X[None])[0]
    expected = 1000.0 / (0.05 + 0.95 / 1.333)  # fx / (d + h / r): the paraxial magnification
    jacfwd, jacrev = jax.jit(jax.jacfwd(f)), jax.jit(jax.jacrev(f))
    for x in (0.0, 1e-300, 1e-13, 1e-12, 1e-9):
        X = jnp.array([x, 0.0, 1.0])
        jf, jr = np.asarray(jacfwd(X)), np.asarray(jacrev(X))
        assert np.all(np.isfinite(jf)) and np.allclose(jf, jr, rtol=1e-13, atol=1e-9)
        assert jf[0, 0] == pytest.approx(expected, rel=1e-9) and jf[1, 1] == pytest.approx(expected, rel=1e-9)
    left = flatport.RefractiveCamera(K, None, flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 1.333))
    cov, ok = reconstruct.triangulation_covariance(left, syn.right, syn.R, syn.t, np.array([[0.0, 0.0, 2.0]]))
    assert bool(ok[0]) and np.all(np.isfinite(np.asarray(cov))) and float(cov[0, 2, 2]) > 0


@pytest.mark.parametrize("layers", [(), ((0.01, 1.49),)])
def test_point_on_the_last_interface_with_r_below_one(layers):
    """With a slab and r < 1 a point on the last interface got a finite pixel whose ray missed it. Now every
    port follows the one-interface convention: within the critical ray's reach the point is seen along its
    own ray (valid, the ray passes through it); beyond it, NaN with mask False."""
    port = flatport.FlatPort([0.0, 0.0, 1.0], 0.05, 0.75, layers=layers)
    camera = flatport.RefractiveCamera(K, None, port)
    far = float(port.far_distance)
    reach = sum(L * 0.75 / np.sqrt(n * n - 0.75**2) for L, n in [(0.05, 1.0), *layers])
    rho = np.array([0.2, 0.9, 0.999, 1.001, 1.5, 20.0]) * reach
    P = np.c_[rho, 0 * rho, np.full_like(rho, far)]
    uv, ok = camera.project_with_mask(P)
    ok = np.asarray(ok)
    assert ok.tolist() == [True, True, True, False, False, False]
    assert np.all(np.isnan(np.asarray(uv)[~ok]))
    o, d, okb = camera.backproject_with_mask(uv[ok])
    miss = np.linalg.norm(np.cross(P[ok] - np.asarray(o), np.asarray(d)), axis=1)
    assert np.asarray(okb).all() and np.max(miss) < 1e-12


def test_ratio_below_zero_names_ratio_not_nan():
    """calibrate_housing(ratio=-1.333) reported "got nan"."""
    objs, imgs = [np.c_[np.arange(6.0), np.arange(6.0) % 2, np.zeros(6)]] * 3, [np.zeros((6, 2))] * 3
    for bad in (-1.333, 0.0, np.nan, "1.333"):
        with pytest.raises(ValueError, match=r"^ratio must be a finite number > 0"):
            calib.calibrate_housing(objs, imgs, K, None, ratio=bad)
        with pytest.raises(ValueError, match=r"^ratio must be a finite number > 0"):
            calib.calibrate_stereo(objs, imgs, imgs, K, None, K, None, ratio=bad)
        with pytest.raises(ValueError, match=r"^ratio must be a finite number > 0"):
            calib.calibrate_rig({"a": (K, None)}, [{"a": (objs[0], imgs[0])}] * 3, ratio=bad)


def test_validation_adds_no_compilation_for_a_new_camera(cam):
    """Checks run on structure at call time: a new camera of the same structure reuses the compiled kernel."""
    P = np.array([[0.1, 0.2, 1.5], [0.0, 0.0, 2.0]])
    cam.project(P)
    other = flatport.RefractiveCamera(
        K * 1.01 + np.diag([0, 0, -0.01]), None, flatport.FlatPort([0.01, 0, 1], 0.06, 1.34)
    )
    events = []

    def listener(event, duration, **kwargs):
        if event.startswith("/jax/core/compile/"):
            events.append((event, kwargs.get("fun_name")))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        other.project(P)
        other.project_with_mask(P + 1.0)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert events == [], events
