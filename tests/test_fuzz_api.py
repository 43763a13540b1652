"""Fuzz suite of the public functions (issue 12): random shapes, dtypes, magnitudes (1e-300..1e300, NaN, inf)
and malformed objects. Each example ends in a correct result (masks agree with NaN rows; invariants checked
where cheap), a NaN row with mask False, or a clear ValueError/TypeError (tests/fuzz_strategies.outcome). The
default run keeps to a few examples per function; `pytest -m slow tests/test_fuzz_api.py` runs 200 each.
"""

import numpy as np
from hypothesis import strategies as st

import flatport
from flatport import calib, data_synth, reconstruct
from flatport.data_synth.rig import stereo_rig

from .fuzz_strategies import (
    MAGNITUDE,
    MODERATE,
    REFUSED,
    arrays,
    check_mask,
    fuzz,
    outcome,
    rig_docs,
    scalars,
)

K = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 480.0], [0.0, 0.0, 1.0]])
RIG = stereo_rig(baseline=0.2)
DISTS = st.sampled_from([None, [], [-0.1, 0.02, 1e-3, -1e-3], [-0.1, 0.02, 1e-3, -1e-3, 0.01], [0.3] * 8])
POS = st.floats(1e-3, 10.0)


@st.composite
def ports(draw):
    normal = draw(st.one_of(st.just([0.0, 0.0, 1.0]), arrays((3,), MODERATE, good=0.9)))
    distance = draw(scalars(st.one_of(POS, st.integers(-300, 300).map(lambda k: 10.0**k))))
    ratio = draw(scalars(st.sampled_from([1.333, 0.75, 1.0, 1.49, 1.0000001])))
    layers = draw(st.lists(st.tuples(scalars(POS), scalars(st.sampled_from([1.49, 1.333, 0.9]))), max_size=2))
    return normal, distance, ratio, layers


@st.composite
def cameras(draw):
    normal, distance, ratio, layers = draw(ports())
    Kc = K if draw(st.floats(0, 1)) < 0.85 else draw(arrays((3, 3), MAGNITUDE, good=0.5))
    it = draw(st.sampled_from([4, 4, 4, 2, 0, 33, 2.5, "4"]))  # few distinct values: each one compiles
    dist = draw(DISTS)
    return lambda: flatport.RefractiveCamera(Kc, dist, flatport.FlatPort(normal, distance, ratio, layers), it)


def _camera_body(make, points, pixels):
    cam = outcome(make)
    if cam is REFUSED:
        return
    res = outcome(lambda: cam.project_with_mask(points))
    if res is not REFUSED:
        check_mask(res[0], res[1], "project_with_mask")
        np.testing.assert_array_equal(np.asarray(cam.project(points)), np.asarray(res[0]))
        _round_trip(cam, np.asarray(points, np.float64), np.asarray(res[0]), np.asarray(res[1]))
    res = outcome(lambda: cam.backproject_with_mask(pixels))
    if res is not REFUSED:
        check_mask(res[0], res[2], "backproject origins")
        check_mask(res[1], res[2], "backproject directions")
        d = np.asarray(res[1])[np.asarray(res[2])]
        assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    res = outcome(lambda: cam.refrax(points))
    if res is not REFUSED:
        check_mask(res[0], res[1], "camera.refrax")
    res = outcome(lambda: cam.camera_rays(pixels))
    if res is not REFUSED:
        check_mask(res[0], res[1], "camera_rays")


def _round_trip(cam, points, uv, ok):
    """A valid pixel's back-projected ray passes through its point (well-conditioned rows: moderate sizes)."""
    # the draws reach 1.7e308, where the size overflows to inf: such rows are left out below anyway
    with np.errstate(over="ignore"):
        size = np.linalg.norm(points, axis=1) if points.size else np.zeros(0)
    keep = ok & (size > 1e-3) & (size < 1e3)
    if not keep.any():
        return
    o, d, okb = (np.asarray(a) for a in cam.backproject_with_mask(uv[keep]))
    c = d @ np.asarray(cam.port.normal)
    good = okb & (c > 0.3)
    miss = np.linalg.norm(np.cross(points[keep] - o, d), axis=1)
    assert np.all(miss[good] <= 1e-6 * size[keep][good]), (miss[good], points[keep][good])


test_camera, test_camera_slow = fuzz(_camera_body, cameras(), arrays((None, 3)), arrays((None, 2)))


def _refrax_2d_body(e, r, sx, sy, method, iterations):
    res = outcome(lambda: flatport.refrax_2d_yu(e, r, sx, sy, method=method, iterations=iterations))
    if res is REFUSED:
        return
    y, u = (np.asarray(a) for a in res)
    E, R, SX, SY = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (e, r, sx, sy)))
    lo, hi = flatport._refrax2d.RATIO_RANGE
    bad = ~np.isfinite(E + R + SX + SY) | (E < 0) | (R < lo) | (R > hi)
    assert np.all(np.isnan(y[bad])) and np.all(np.isnan(u[bad]))
    ok = ~bad
    if method == "halley":
        assert np.all(np.isfinite(y[ok]) & np.isfinite(u[ok])), "a valid input gave NaN"
    fin = ok & np.isfinite(y) & np.isfinite(u)
    # y and u lie between 0 and s_y and add up to it
    assert np.all(np.abs(y[fin]) <= np.abs(SY[fin]) * (1 + 1e-12))
    assert np.all(np.abs(y[fin] + u[fin] - SY[fin]) <= 1e-12 * np.abs(SY[fin]) + 1e-300)


test_refrax_2d, test_refrax_2d_slow = fuzz(
    _refrax_2d_body,
    scalars(POS),
    scalars(st.sampled_from([1.333, 0.75, 1.0, 2.5])),
    arrays((None,)),
    st.one_of(arrays((None,)), MAGNITUDE),
    st.sampled_from(["halley", "halley", "closed_form", "newton", "bisection", "numpy_roots", "ferrari"]),
    st.sampled_from([None, None, 3, -2, 0, 33, 2.5, 1001]),
)


def _refrax_3d_body(port_args, points, iterations):
    port = outcome(lambda: flatport.FlatPort(*port_args))
    if port is REFUSED:
        return
    res = outcome(lambda: flatport.refrax_with_mask(points, port, iterations))
    if res is not REFUSED:
        check_mask(res[0], res[1], "refrax_with_mask")
        path = np.asarray(flatport.refrax_path(points, port, iterations))
        assert path.shape == (len(res[1]), port.n_layers + 1, 3)
        assert np.all(np.isfinite(path[np.asarray(res[1])]))


test_refrax_3d, test_refrax_3d_slow = fuzz(
    _refrax_3d_body, ports(), arrays((None, 3)), st.sampled_from([4, 4, 4, 3, -1, 33, 2.5])
)


def _lens_body(xy, dist, Kx, iterations):
    for call in (
        lambda: flatport.distort(xy, dist),
        lambda: flatport.validate_dist(dist),
        lambda: flatport.distortion_valid_radius(dist),
        lambda: flatport.apply_K(Kx, xy),
        lambda: flatport.apply_K_inverse(Kx, xy),
        lambda: flatport.validate_K(Kx),
    ):
        outcome(call)
    res = outcome(lambda: flatport.distort_with_mask(xy, dist))
    if res is not REFUSED:
        check_mask(res[0], res[1], "distort_with_mask")
    res = outcome(lambda: flatport.undistort(xy, dist, iterations=iterations))
    if res is not REFUSED:
        check_mask(res[0], res[1], "undistort")
        back = np.asarray(flatport.distort(np.asarray(res[0])[np.asarray(res[1])], dist))
        xy_ok = np.asarray(xy, np.float64)[np.asarray(res[1])]
        assert np.all(np.abs(back - xy_ok) <= 1e-9 * np.maximum(1.0, np.abs(xy_ok)))


test_lens, test_lens_slow = fuzz(
    _lens_body,
    arrays((None, 2), st.floats(-2.0, 2.0)),
    st.one_of(DISTS, arrays((5,), st.floats(-1, 1), good=0.6)),
    st.one_of(st.just(K), arrays((3, 3), MAGNITUDE, good=0.4)),
    st.sampled_from([10, 10, -1, 2.5, 1001]),
)


def _transforms_body(rvec, R, t, points):
    res = outcome(lambda: flatport.rotation_from_rvec(rvec))
    if res is not REFUSED:
        Rm = np.asarray(res)
        assert np.allclose(Rm.T @ Rm, np.eye(3), atol=1e-9) and np.linalg.det(Rm) > 0
        back = np.asarray(flatport.rotation_from_rvec(flatport.rvec_from_rotation(Rm)))
        assert np.allclose(back, Rm, atol=1e-8)
    for call in (
        lambda: flatport.rvec_from_rotation(R),
        lambda: flatport.transform_points(R, t, points),
        lambda: flatport.invert_transform(R, t),
    ):
        outcome(call)


test_transforms, test_transforms_slow = fuzz(
    _transforms_body,
    arrays((3,), MAGNITUDE, good=0.5),
    st.one_of(st.just(np.asarray(RIG.R)), st.just(np.diag([1.0, 1.0, -1.0])), arrays((3, 3), MODERATE)),
    arrays((3,), MODERATE),
    arrays((None, 3)),
)


def _conics_body(e, r, x, y, form, method):
    for fn in (flatport.characteristic_conic, flatport.involute_conic, flatport.diacaustic_cusps):
        outcome(lambda fn=fn: fn(e, r))
    for fn in (
        flatport.characteristic_conic_eval,
        flatport.involute_conic_eval,
        flatport.diacaustic_implicit,
    ):
        outcome(lambda fn=fn: fn(e, r, x, y))
    res = outcome(lambda: flatport.diacaustic(e, r, x, form=form))
    if res is not REFUSED:
        check_mask(np.ravel(res.refrax_y), np.ravel(res.valid), "diacaustic")
    res = outcome(lambda: flatport.diacaustic_from_refrax(e, r, y))
    if res is not REFUSED:
        check_mask(np.ravel(res.refrax_y), np.ravel(res.valid), "diacaustic_from_refrax")
    outcome(lambda: flatport.inside_diacaustic(e, r, x, y))
    outcome(lambda: flatport.refrax_quartic(e, r, x, y))
    res = outcome(lambda: flatport.quartic_real_root_count(e, r, x, y, method=method))
    if res is not REFUSED:
        assert np.all((np.asarray(res) >= -1) & (np.asarray(res) <= 4))


test_conics, test_conics_slow = fuzz(
    _conics_body,
    scalars(POS),
    scalars(st.sampled_from([1.333, 0.75, 1.0])),
    arrays((None,)),
    arrays((None,)),
    st.sampled_from([12, 13, 14, True]),
    st.sampled_from(["eig", "sturm", "qr"]),
)


@st.composite
def extrinsics(draw):
    R = draw(st.sampled_from([RIG.R, np.eye(3), np.diag([1.0, 1.0, -1.0]), 2 * np.eye(3)]))
    t = draw(st.one_of(st.just(RIG.t), arrays((3,), MODERATE, good=0.7)))
    return R, t


def _triangulate_body(uv_l, uv_r, Rt, method, sigma_px, iterations, reprojection):
    R, t = Rt
    if np.shape(uv_r) == np.shape(uv_l) and np.asarray(uv_l).dtype == np.float64:
        uv_r = uv_l + 30.0  # a disparity, so that some pairs triangulate
    res = outcome(
        lambda: reconstruct.triangulate(
            RIG.left,
            RIG.right,
            R,
            t,
            uv_l,
            uv_r,
            method=method,
            sigma_px=sigma_px,
            iterations=iterations,
            reprojection=reprojection,
        )  # fmt: skip
    )
    if res is REFUSED:
        return
    check_mask(res.points, res.valid, "triangulate points")
    if res.covariance is not None:
        check_mask(res.covariance, res.valid, "triangulate covariance")
        cov = np.asarray(res.covariance)[np.asarray(res.valid)]
        assert np.all(np.linalg.eigvalsh(cov)[:, 0] >= -1e-12 * np.abs(cov).max(initial=0.0))
    pts = np.asarray(res.points)
    res2 = outcome(
        lambda: reconstruct.triangulation_covariance(RIG.left, RIG.right, R, t, pts, sigma_px or 1.0)
    )
    if res2 is not REFUSED:
        check_mask(res2[0], res2[1], "triangulation_covariance")


test_triangulate, test_triangulate_slow = fuzz(
    _triangulate_body,
    arrays((None, 2), st.floats(-100.0, 1400.0), good=0.85),
    arrays((None, 2), st.floats(-100.0, 1400.0), good=0.85),
    extrinsics(),
    st.sampled_from(["midpoint", "refined", "dlt"]),
    st.one_of(st.none(), scalars(st.floats(0.05, 2.0))),
    st.sampled_from([1, 1, 1, 0, -1, 17, 1.5]),
    st.booleans(),
)


def _lengths_body(a, b, cov_a, cov_b, o1, d1):
    res = outcome(lambda: reconstruct.segment_lengths(a, b, cov_a, cov_b))
    if res is not REFUSED:
        length, sd, ok = res
        check_mask(length, ok, "segment_lengths")
        assert np.all(sd[ok] >= 0)
    res = outcome(lambda: reconstruct.common_normal(o1, d1, o1 + 1.0, d1[::-1] if len(np.shape(d1)) else d1))
    if res is not REFUSED:
        check_mask(res[0], res[4], "common_normal")


@st.composite
def covs(draw):
    n = draw(st.sampled_from([1, 3]))
    kind = draw(st.sampled_from(["psd", "psd", "nan", "negative", "asym", "shape"]))
    c = np.stack([np.eye(3) * 1e-6] * n)
    if kind == "nan":
        c[0] = np.nan
    elif kind == "negative":
        c[-1] = -np.eye(3)
    elif kind == "asym":
        c[0, 0, 1] = 1.0
    elif kind == "shape":
        c = c[:, :2]
    return c


test_lengths, test_lengths_slow = fuzz(
    _lengths_body,
    arrays((3, 3), MODERATE, good=0.9),
    arrays((3, 3), MODERATE, good=0.9),
    covs(),
    covs(),
    arrays((None, 3), MODERATE),
    arrays((None, 3), MODERATE),
)


def _refractor_body(port_args, points, baseline, max_rel_error):
    port = outcome(lambda: flatport.FlatPort(*port_args))
    if port is REFUSED:
        return
    res = outcome(lambda: reconstruct.refractor_with_mask(points, port, baseline))
    if res is not REFUSED:
        check_mask(res[0], res[1], "refractor_with_mask")
        apparent = np.asarray(res[0])
        inv = outcome(
            lambda: reconstruct.refractor_inverse_with_mask(
                apparent, port, baseline, max_rel_error=max_rel_error
            )
        )
        if inv is not REFUSED:
            check_mask(inv[0], inv[1], "refractor_inverse_with_mask")
    res = outcome(lambda: reconstruct.focal_distances(points, port))
    if res is not REFUSED:
        check_mask(res[0], res[3], "focal_distances")
    outcome(lambda: reconstruct.refractor_inverse_error(points, port, baseline))


test_refractor, test_refractor_slow = fuzz(
    _refractor_body,
    ports(),
    arrays((None, 3)),
    st.one_of(st.none(), arrays((3,), MODERATE, good=0.7)),
    st.one_of(st.just(1e-3), scalars(st.floats(1e-9, 1.0)), st.just(True)),
)


def _rig_body(doc):
    res = outcome(lambda: calib.StereoRig.from_dict(doc))
    if res is not REFUSED:
        assert np.isfinite(res.baseline)
        assert abs(np.linalg.det(res.R) - 1.0) < 1e-6
    if isinstance(doc, dict):
        outcome(lambda: calib.camera_from_dict(doc.get("left"), "left"))


test_rig_documents, test_rig_documents_slow = fuzz(_rig_body, rig_docs(RIG))


def _rig_objects_body(left, right, R, t):
    for cls in (calib.StereoRig, data_synth.StereoRig):
        res = outcome(lambda cls=cls: cls(left, right, R, t))
        if res is not REFUSED:
            assert np.all(np.isfinite(res.t)) and np.linalg.det(res.R) > 0


test_rig_objects, test_rig_objects_slow = fuzz(
    _rig_objects_body,
    st.sampled_from([RIG.left, "a", None, RIG.left.port]),
    st.sampled_from([RIG.right, 1.0]),
    st.one_of(st.sampled_from([RIG.R, np.diag([1.0, 1.0, -1.0]), np.eye(3) + 0j]), arrays((3, 3), MODERATE)),
    arrays((3,), MAGNITUDE, good=0.7),
)


@st.composite
def scene_inputs(draw):
    """A 3-view scene with one thing broken (the calibrations must refuse it before solving)."""
    scene = data_synth.typical_scene(n_views=3, seed=0)
    objs, imgs = [np.asarray(o) for o in scene.object_points], [np.asarray(i) for i in scene.image_points]
    args = dict(K=np.asarray(scene.K), dist=np.asarray(scene.dist), ratio=None, layers=(), fix=())
    broken = draw(
        st.sampled_from(["K", "dist", "ratio", "layers", "fix", "nan_corner", "shape", "views", "rows"])
    )
    if broken == "K":
        args["K"] = draw(st.sampled_from([np.eye(2), K * np.nan, -K, K + 0j, "K"]))
    elif broken == "dist":
        args["dist"] = draw(st.sampled_from([np.zeros(6), [np.nan] * 4, "d", [0.1 + 1j] * 4]))
    elif broken == "ratio":
        args["ratio"] = draw(st.sampled_from([-1.333, 0.0, np.nan, np.inf, "1.333", [1.333], True]))
    elif broken == "layers":
        args["layers"] = draw(
            st.sampled_from([((-0.01, 1.49),), ((0.01,),), (("a", 1.5),), 5, ((0.01, np.nan),)])
        )
    elif broken == "fix":
        args["fix"] = draw(st.sampled_from([("tilt",), "normal", (3,)]))
    elif broken == "nan_corner":
        imgs[1] = imgs[1].copy()
        imgs[1][2] = np.nan
    elif broken == "shape":
        objs[0] = objs[0][:, :2]
    elif broken == "views":  # no views (two views of a board are accepted since issue 11's item 3: the
        objs, imgs = [], []  # information, not a view count, decides what they determine)
    else:
        imgs[2] = imgs[2][:-1]
    return objs, imgs, args


def _calibration_body(inputs, which):
    objs, imgs, a = inputs
    if which == "mono":
        call = lambda: calib.calibrate_housing(
            objs, imgs, a["K"], a["dist"], ratio=a["ratio"], layers=a["layers"], fix=a["fix"]
        )
    elif which == "stereo":
        call = lambda: calib.calibrate_stereo(
            objs,
            imgs,
            imgs,
            a["K"],
            a["dist"],
            K,
            [],
            ratio=a["ratio"],
            layers_left=a["layers"],
            fix=a["fix"],
        )
    else:
        call = lambda: calib.calibrate_in_air(objs, imgs, (1280, 960) if a["ratio"] is None else a["ratio"])
    res = outcome(call)
    assert res is REFUSED or which == "in_air", "a broken input was calibrated"


test_calibration_refuses, test_calibration_refuses_slow = fuzz(
    _calibration_body, scene_inputs(), st.sampled_from(["mono", "stereo", "in_air"])
)


@st.composite
def images(draw):
    kind = draw(st.sampled_from(["u8", "tiny", "float", "rgb", "empty", "3d", "list"]))
    if kind == "u8":
        return np.zeros((draw(st.integers(1, 64)), draw(st.integers(1, 64))), np.uint8)
    if kind == "tiny":
        return np.zeros((1, 1), np.uint8)
    if kind == "float":
        return np.zeros((32, 32))
    if kind == "rgb":
        return np.zeros((32, 32, 3), np.uint8)
    if kind == "empty":
        return np.zeros((0, 0), np.uint8)
    if kind == "3d":
        return np.zeros((2, 2, 2, 2), np.uint8)
    return [[0, 1], [2, 3]]


def _detection_body(image, pattern, square):
    outcome(lambda: calib.detect_chessboard([image], pattern, square))
    from flatport import opencv_adapter

    res = outcome(lambda: opencv_adapter.find_chessboard_corners(image, pattern))
    assert res is REFUSED or res is None or np.asarray(res).shape[1] == 2
    spec = outcome(lambda: data_synth.BoardSpec("checkerboard", *pattern, square))
    if spec is not REFUSED:
        outcome(lambda: calib.detect_board(image, spec))
        outcome(lambda: calib.detect_views([image], spec))
    outcome(lambda: data_synth.checkerboard_points(*pattern, square))


test_detection, test_detection_slow = fuzz(
    _detection_body,
    images(),
    st.one_of(st.tuples(st.integers(-1, 12), st.integers(-1, 12)), st.just((9.5, 6)), st.just((9,))),
    scalars(st.floats(0.001, 0.1)),
)


def _tolerance_body(k, angle, tol, size):
    for call in (
        lambda: flatport.iteration_error_bound(k, angle),
        lambda: flatport.choose_iterations(tol, angle),
        lambda: flatport.iterations_for_camera(RIG.left, tol, size),
    ):
        res = outcome(call)
        assert res is REFUSED or np.isfinite(res)


test_tolerance, test_tolerance_slow = fuzz(
    _tolerance_body,
    scalars(st.integers(0, 8)),
    scalars(st.floats(0.0, 90.0)),
    scalars(st.floats(1e-16, 1.0)),
    st.one_of(st.just((1280, 960)), st.tuples(st.integers(-5, 50), st.integers(-5, 50)), st.just("big")),
    examples=4,
)
