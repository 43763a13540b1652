"""calib: housing calibration against its Cramér–Rao bound, model selection, robust loss, layers, stereo, errors.

Tolerances: tests/tolerances.py (the calibration block).
"""

import json

import numpy as np
import pytest

import flatport
from flatport import calib
from flatport.calib._priors import FROM_PRIOR_RTOL, NOMINAL_SD_REL
from flatport.data_synth.calib_scenes import port_errors, scene_bound, stereo_scene, stereo_scene_bound
from flatport.data_synth.views import typical_camera, typical_scene
from tests.tolerances import (
    CLEAN_REJECTED_MAX,
    CRB_SIGMAS,
    NOISELESS_ABS,
    NOMINAL_OPEN_D_SD,
    OUTLIER_RECALL,
    ROBUST_CRB_FACTOR,
)


def _calibrate(scene, **kw):
    return calib.calibrate_housing(scene.object_points, scene.image_points, scene.K, scene.dist, **kw)


def _crb(scene, **kw):
    return scene_bound(scene, **kw)


def test_noiseless_exact_recovery():
    scene = typical_scene(11, noise_px=0.0)
    res = _calibrate(scene, select=False)
    err = port_errors(res.port, scene.port)
    assert res.success
    assert err["normal_deg"] < NOISELESS_ABS
    assert abs(err["distance"]) < NOISELESS_ABS
    assert abs(err["ratio"]) < NOISELESS_ABS
    assert res.rms < 1e-6
    rv = np.array(scene.rvecs)
    assert np.max(np.abs(res.rvecs - rv)) < 1e-6


def test_noisy_errors_consistent_with_crb():
    """One seed of the typical scene (20 views), each error within 4 sigma of the bound. The spread over 30
    seeds against the bound: tests/test_calib_bound.py (slow) and the benchmark sections calibration and
    calibration_bound."""
    ratios = []
    for seed in (1,):
        scene = typical_scene(seed)
        res = _calibrate(scene, select=False)
        crb = _crb(scene)
        err = port_errors(res.port, scene.port)
        assert res.success
        assert abs(err["distance"]) < CRB_SIGMAS * crb.std["distance"]
        assert abs(err["ratio"]) < CRB_SIGMAS * crb.std["ratio"]
        assert err["normal_deg"] < CRB_SIGMAS * crb.normal_deg[""]
        assert abs(res.sigma_px - scene.noise_px) < 0.1 * scene.noise_px
        ratios.append(abs(err["distance"]) / crb.std["distance"])
    print("|err_d| / sigma_CRB per seed:", np.round(ratios, 2))


def test_model_selection_holds_ratio_at_nominal_when_true():
    """Truth r = 1.333 = the nominal ratio: freeing r does not pay (BIC), so it is held, and reported so."""
    scene = typical_scene(4)
    res = _calibrate(scene)
    assert "ratio" in res.held and res.held["ratio"][0] == pytest.approx(1.333)
    assert "normal" in res.determined and "distance" in res.determined  # a 1 degree tilt is detected
    assert "ratio" not in res.std
    tests = {t["group"]: t for t in res.model_tests}
    assert tests["normal"]["kept"] and tests["normal"]["delta_chi2"] > tests["normal"]["threshold"]


def test_robust_with_outliers():
    scene = typical_scene(5, outlier_fraction=0.05, outlier_px=(20.0, 40.0))
    res = _calibrate(scene, robust=True, select=False)
    crb = _crb(scene)
    err = port_errors(res.port, scene.port)
    lim = ROBUST_CRB_FACTOR * CRB_SIGMAS
    assert abs(err["distance"]) < lim * crb.std["distance"]
    assert abs(err["ratio"]) < lim * crb.std["ratio"]
    assert err["normal_deg"] < lim * crb.normal_deg[""]
    truth = np.concatenate(scene.outlier_masks)
    rejected = ~np.concatenate(res.inliers)
    assert rejected[truth].mean() >= OUTLIER_RECALL
    # Clean corners rejected: the chi^2 test alone rejects one in 1e4 (~0.1 here); a pose pulled into a poor
    # minimum by its outliers would lose dozens (a wrong DLT tilt flip once cost one view 38).
    assert rejected[~truth].sum() <= CLEAN_REJECTED_MAX


def test_robust_fit_leaves_a_floor_the_outliers_made():
    """With these outliers (the calibration bench's seed 14) the full model's best d is the floor (cost 5921.9
    px^2 there against 5924.5 at the start's 46 mm); the reweighted fits must not stay there, where d's
    Jacobian column is zero (they did: d = 1 um, truth 50 mm): each is fitted again from above."""
    scene = typical_scene(14, outlier_fraction=0.05, outlier_px=(20.0, 60.0))
    res = _calibrate(scene, robust=True, select=False)
    assert res.verdicts["distance"].kind == "determined"
    err = port_errors(res.port, scene.port)
    assert abs(err["distance"]) < ROBUST_CRB_FACTOR * CRB_SIGMAS * _crb(scene).std["distance"]


def test_tank_thickness_recovered_distance_held():
    """Water tank seen from air: a parallel slab shifts rays independently of where it is, so d is not
    determined (held, reported), while the wall thickness tau is."""
    tau = 0.2
    cam = typical_camera(ratio=1.0, layers=((tau, 1.333),))
    scene = typical_scene(6, camera=cam)
    res = _calibrate(scene, ratio=1.0, layers=((0.15, 1.333),))
    assert "distance" in res.held and "distance" not in res.determined
    assert "thickness0" in res.determined
    crb = _crb(scene, free=("normal", "thickness"))
    err = float(res.port.thicknesses[0]) - tau
    assert abs(err) < CRB_SIGMAS * crb.std["thickness0"]


def test_nominal_distance_is_a_prior_where_the_views_leave_d_open():
    """The tank of the test above with nominal_distance = 60 mm (truth 50 mm, which the views cannot see): d
    is not held but ends at 60 mm within its prior (60, 6) mm, and its verdict says it comes from its prior.
    A priors= distance of the same port beside it is a ValueError naming both."""
    cam = typical_camera(ratio=1.0, layers=((0.2, 1.333),))
    scene = typical_scene(6, camera=cam)
    with pytest.raises(ValueError, match=r"nominal_distance and priors\['camera'\]\['distance'\] both"):
        _calibrate(scene, nominal_distance=0.06, priors={"camera": {"distance": (0.05, 0.01)}})
    res = _calibrate(scene, ratio=1.0, layers=((0.15, 1.333),), nominal_distance=0.06)
    sd = NOMINAL_SD_REL * 0.06
    v = res.verdicts["distance"]
    assert "distance" not in res.held and v.source == "prior" and "from its prior" in v.text()
    assert abs(float(res.port.distance) - 0.06) < NOMINAL_OPEN_D_SD * sd
    assert abs(res.uncertainty.std["distance"] - sd) <= FROM_PRIOR_RTOL * sd


@pytest.mark.parametrize(
    "nominal, message",
    [
        (-0.05, "nominal_distance"),
        (float("nan"), "nominal_distance"),
        ((0.05, -0.01), "nominal_distance"),
        ((0.05, 0.01, 0.0), "nominal_distance"),
        ({"nope": 0.05}, "names port 'nope'"),
    ],
)
def test_nominal_distance_bad_input_is_a_value_error(nominal, message):
    """A negative, NaN, a pair with a negative sd, a triple, or an unknown port: a ValueError naming the option
    (raised before any fit)."""
    scene = typical_scene(6)
    with pytest.raises(ValueError, match=message):
        _calibrate(scene, nominal_distance=nominal)


def test_glass_window_thickness():
    t_glass = 0.012
    cam = typical_camera(ratio=1.333, layers=((t_glass, 1.49),))
    scene = typical_scene(7, camera=cam)
    res = _calibrate(scene, ratio=1.333, layers=((0.008, 1.49),), select=False)
    crb = _crb(scene, free=("normal", "distance", "thickness"))
    err = float(res.port.thicknesses[0]) - t_glass
    assert abs(err) < CRB_SIGMAS * crb.std["thickness0"]
    assert abs(float(res.port.distance) - 0.05) < CRB_SIGMAS * crb.std["distance"]


def test_stereo_rig_recovered_and_round_trip(tmp_path):
    # seed 4: a draw whose right mono fit cannot show the right port's 0.7 deg tilt (the case asserted below;
    # in most draws of data_synth's stereo_scene the mono fit already sees it)
    s = stereo_scene(4)
    res = calib.calibrate_stereo(
        s["object_points"],
        s["image_points_left"],
        s["image_points_right"],
        s["K1"],
        s["dist1"],
        s["K2"],
        s["dist2"],
    )
    dR = res.R @ s["R"].T
    ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    assert ang < CRB_SIGMAS * res.rotation_std_deg
    for i in range(3):
        assert abs(res.t[i] - s["t"][i]) < CRB_SIGMAS * res.std[f"rig_t{i}"]
    assert res.rms < 2 * s["sigma"]
    # against the stereo Cramer-Rao bound at the truth, with the groups the fit kept free
    crb = stereo_scene_bound(s, res)
    # the right port's 0.7 deg tilt is below what one camera shows (its mono fit holds the normal) but far
    # above the joint bound: the joint model selection must free it again
    assert "normal" not in res.right.determined and "normal" in res.determined["right"]
    for side, port, true_port in (("left", res.rig.left.port, s["port_left"]), ("right", res.rig.right.port, s["port_right"])):  # fmt: skip
        err = port_errors(port, true_port)
        assert abs(err["distance"]) < CRB_SIGMAS * crb.std[f"{side}_distance"]
        if "normal" in res.determined[side]:
            assert err["normal_deg"] < CRB_SIGMAS * crb.normal_deg[f"{side}_"]
    # (the reported std against an independent construction: tests/test_calib_bound.py)
    path = tmp_path / "rig.json"
    res.rig.save(path)
    back = calib.StereoRig.load(path)
    assert np.array_equal(back.R, res.rig.R) and np.array_equal(back.t, res.rig.t)
    pts = np.array([[0.1, -0.05, 1.2], [0.0, 0.1, 0.8]])
    assert np.allclose(back.left.project(pts), res.rig.left.project(pts), atol=1e-12)
    assert np.allclose(back.right.project(pts), res.rig.right.project(pts), atol=1e-12)


@pytest.fixture(scope="module")
def small_scene():
    return typical_scene(9, n_views=6)


def test_bad_input_messages(small_scene):
    s = small_scene
    obj, img = s.object_points, s.image_points
    with pytest.raises(ValueError, match="no views given"):
        calib.calibrate_housing([], [], s.K, s.dist)
    with pytest.raises(ValueError, match="views but image_points has"):
        calib.calibrate_housing(obj, img[:-1], s.K, s.dist)
    bad = [i.copy() for i in img]
    bad[2][5] = np.nan
    with pytest.raises(ValueError, match=r"image_points\[2\] has 1 non-finite rows"):
        calib.calibrate_housing(obj, bad, s.K, s.dist)
    with pytest.raises(ValueError, match=r"object_points\[1\] has 54 points but image_points\[1\] has 53"):
        calib.calibrate_housing(obj, [img[0], img[1][:-1], *img[2:]], s.K, s.dist)
    with pytest.raises(ValueError, match=r"must have shape \(M, 2\)"):
        calib.calibrate_housing(obj, [i[:, :1] for i in img], s.K, s.dist)
    with pytest.raises(ValueError, match="fix: unknown parameter"):
        calib.calibrate_housing(obj, img, s.K, s.dist, fix=("focal",))
    with pytest.raises(ValueError, match=r"layers\[0\]"):
        calib.calibrate_housing(obj, img, s.K, s.dist, layers=((0.01,),))


def test_all_views_parallel_warned():
    """Parallel boards are no longer refused by rule: their information decides what is held (issue 11, 3),
    and a warning says why the views are weak."""
    cam = typical_camera()
    board = typical_scene(10, n_views=1).object_points[0]
    poses = [
        (np.zeros(3), np.array([x, y, z])) for x, y, z in [(-0.1, 0, 0.8), (0, -0.05, 1.0), (-0.05, 0, 1.3)]
    ]
    imgs = []
    for _rvec, tvec in poses:
        imgs.append(np.asarray(cam.project(board + tvec)))
    res = calib.calibrate_housing([board] * 3, imgs, cam.K, cam.dist)
    assert any("degenerate views: all 3 boards have the same orientation" in w for w in res.warnings)
    assert set(res.verdicts) == {"normal", "distance", "ratio"}


def test_cramer_rao_bound_fronto_parallel_views_correlate_d_and_r():
    """The issue's qualitative claim: near fronto-parallel views (<= 10 deg) raise corr(d, r) and the bound on
    d. (Absolute values depend on the pose sampler; measured ones are printed for the report.)"""
    scene = typical_scene(12)
    crb = _crb(scene)
    fronto = typical_scene(12, fronto_parallel=True)
    crb_f = _crb(fronto)
    print("CRB typical:", crb.normal_deg, crb.std, crb.correlation("distance", "ratio"))
    print("CRB fronto:", crb_f.normal_deg, crb_f.std, crb_f.correlation("distance", "ratio"))
    assert crb_f.correlation("distance", "ratio") > crb.correlation("distance", "ratio")
    assert crb_f.std["distance"] > 2 * crb.std["distance"]


def _not_json(token):
    raise ValueError(f"{token} is not JSON")


def test_cli_calibrate_from_corners_json(tmp_path, small_scene):
    from flatport.cli.main import main

    s = typical_scene(13)
    doc = dict(
        K=s.K.tolist(),
        dist=s.dist.tolist(),
        views=[
            dict(name=f"v{i}", object_points=o.tolist(), image_points=p.tolist())
            for i, (o, p) in enumerate(zip(s.object_points, s.image_points, strict=True))
        ],
    )
    corners = tmp_path / "corners.json"
    corners.write_text(json.dumps(doc))
    out = tmp_path / "result.json"
    rc = main(["calibrate", "--corners", str(corners), "--ratio", "1.333", "--out", str(out)])
    assert rc == 0
    r = json.loads(out.read_text(), parse_constant=_not_json)  # null where a value is not finite, never NaN
    crb = _crb(s, free=("normal", "distance"))
    assert abs(r["port"]["distance"] - 0.05) < CRB_SIGMAS * crb.std["distance"]
    assert r["solver"]["success"]
    # failure writes nothing
    bad = tmp_path / "bad.json"
    doc["views"] = []
    bad.write_text(json.dumps(doc))
    out2 = tmp_path / "nothing.json"
    assert main(["calibrate", "--corners", str(bad), "--out", str(out2)]) == 1
    assert not out2.exists()


def test_stereo_bound_bad_input():
    s = stereo_scene(8, n_views=4)
    truth = calib.StereoRig(
        flatport.RefractiveCamera(s["K1"], s["dist1"], s["port_left"]),
        flatport.RefractiveCamera(s["K2"], s["dist2"], s["port_right"]),
        s["R"],
        s["t"],
    )
    obj, rv, tv = s["object_points"], s["rvecs"], s["tvecs"]
    with pytest.raises(ValueError, match=r"rvecs and tvecs must have shape \(4, 3\)"):
        calib.stereo_cramer_rao_bound(obj, truth, rv[:3], tv, 0.2)
    bad = rv.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="must be finite"):
        calib.stereo_cramer_rao_bound(obj, truth, bad, tv, 0.2)
    with pytest.raises(ValueError, match="sigma_px must be a positive"):
        calib.stereo_cramer_rao_bound(obj, truth, rv, tv, -1.0)
    with pytest.raises(ValueError, match="unknown group 'tilt'"):
        calib.stereo_cramer_rao_bound(obj, truth, rv, tv, 0.2, free_left=("tilt",))

    class Rig:  # duck-typed rig with a wrong left camera
        left, right, R, t = "not a camera", truth.right, truth.R, truth.t

    with pytest.raises(ValueError, match=r"rig.left must be a flatport.RefractiveCamera"):
        calib.stereo_cramer_rao_bound(obj, Rig(), rv, tv, 0.2)
