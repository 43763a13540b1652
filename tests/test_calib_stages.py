"""The one calibration pipeline's stages one at a time, on a housing (the rig of one camera): pinhole start ->
coarse search -> full model -> multi-start -> robust -> select -> uncertainty -> result. `tests/test_calib.py`
runs the pipeline end to end; these check what each stage hands to the next.

Tolerances: tests/tolerances.py (the calibration block).
"""

import types

import numpy as np
import pytest

import flatport
from flatport import calib
from flatport.calib import _rig_fit as pipeline
from flatport.calib import _stages as stages
from flatport.calib._housing import MONO, _check_orientations, _housing_result
from flatport.calib._params import get_group
from flatport.calib._rig_global import global_search
from flatport.calib._rig_input import RigProblem, check_rig_inputs
from flatport.calib._rig_select import select_rig_model
from flatport.calib._rig_start import coarse_search, pinhole_views, through_port
from flatport.data_synth.calib_scenes import port_errors
from flatport.data_synth.views import typical_scene
from tests.helpers import truth_params
from tests.tolerances import (
    CLEAN_REJECTED_MAX,
    COARSE_D_REL,
    NOISELESS_ABS,
    OUTLIER_RECALL,
    START_DEPTH_REL,
    START_DIR_DEG,
    START_OUTLIER_SHARE,
)

R0 = 1.333
FREE = ["normal", "distance", "ratio"]


def _problem(scene):
    frames = [{MONO: (o, p)} for o, p in zip(scene.object_points, scene.image_points, strict=True)]
    return RigProblem(check_rig_inputs({MONO: (scene.K, scene.dist)}, frames, (), False))


def _radius(prob):
    return [np.sqrt(float(s)) for s in prob.s_valid]


def _caller_order(prob, per_view):
    """Per view (M_pad,) arrays of the problem (its corners sorted) in the scene's corner order."""
    return [per_view[v][rows] for v, rows in enumerate(prob.inputs.rows[0])]


def _centroid_in_camera(R, t, obj):
    return np.asarray(R) @ obj.mean(axis=0) + t


def _refit(prob, weights=None):
    return lambda p, g: pipeline._fit_above_floor(prob, p, g, weights, True)


@pytest.fixture(scope="module")
def noiseless():
    """A noiseless scene and its chain start -> coarse -> full -> multi-start (each stage's output kept)."""
    scene = typical_scene(11, noise_px=0.0)
    prob = _problem(scene)
    views = pinhole_views(prob.inputs, _radius(prob))
    coarse, steps, _ = coarse_search(prob, views, R0, prob.inputs.thicknesses)
    free = {0: FREE}
    full = pipeline._fit_above_floor(prob, coarse.params, free, None, True)
    best, more, record = global_search(prob, full, free, None, _refit(prob))
    return types.SimpleNamespace(
        scene=scene, prob=prob, views=views, coarse=coarse, steps=steps, full=full, best=best, record=record
    )


def test_start_poses_near_truth(noiseless):
    """The pinhole poses moved back through the true port put each board where it is (the DLT's tilt is off
    by up to ~20 deg through the port: the fits correct it, so only where the board is is checked)."""
    s = noiseless
    moved = through_port(s.views, float(s.scene.port.distance), R0)[0]
    assert sorted(moved) == list(range(s.prob.V))
    for v, (rvec, tvec) in enumerate(s.scene.poses):
        R, t, _ = moved[v]
        obj = s.scene.object_points[v]
        a = _centroid_in_camera(R, t, obj)
        b = _centroid_in_camera(flatport.rotation_from_rvec(np.asarray(rvec)), tvec, obj)
        assert np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))) < START_DIR_DEG
        assert abs(np.linalg.norm(a) / np.linalg.norm(b) - 1) < START_DEPTH_REL


def test_start_robust_weights_drop_gross_outliers():
    scene = typical_scene(5, outlier_fraction=0.05, outlier_px=(20.0, 40.0))
    prob = _problem(scene)
    kept = []
    pinhole_views(prob.inputs, _radius(prob), kept)
    w = pipeline._without_outliers(prob, kept)[0]
    dropped = np.concatenate(_caller_order(prob, w == 0))
    truth = np.concatenate(scene.outlier_masks)
    assert dropped[truth].mean() >= START_OUTLIER_SHARE
    assert np.all(w[prob.V :] == 0)  # padding views stay out


def test_coarse_holds_the_ratio_and_the_multi_start_finds_the_truth(noiseless):
    """The coarse search frees d alone (r held at its start); the multi-start records every start it ran,
    and its best is the noiseless truth's d."""
    s = noiseless
    port = s.coarse.params.port_of(0)
    assert np.exp(port.log_ratio) == pytest.approx(R0, abs=1e-15)
    assert np.array_equal(port.normal_ab, [0.0, 0.0]) and s.steps >= s.coarse.steps > 0
    d = float(s.best.params.port_of(0).distance)
    assert abs(d / float(s.scene.port.distance) - 1) < COARSE_D_REL
    names = [t["name"] for t in s.record["starts"]]
    assert s.record["chosen"] in names and len(names) >= 2 and names[0] == "coarse search"
    assert min(t["cost"] for t in s.record["starts"]) == pytest.approx(s.best.ssr)


def test_full_recovers_noiseless_truth(noiseless):
    s = noiseless
    fit = s.prob.fit(s.best.params, s.prob.mask(FREE))
    err = port_errors(s.prob.camera(fit.params).port, s.scene.port)
    assert fit.success and err["normal_deg"] < NOISELESS_ABS
    assert abs(err["distance"]) < NOISELESS_ABS and abs(err["ratio"]) < NOISELESS_ABS
    rvecs, _ = s.prob.poses(fit.params)
    assert _check_orientations(s.scene.object_points, rvecs) is None  # tilted boards: no warning


def test_robust_rejects_outliers_from_a_good_fit():
    scene = typical_scene(5, outlier_fraction=0.05, outlier_px=(20.0, 40.0))
    prob = _problem(scene)
    mask = prob.mask(FREE)
    refit = lambda params, w, loose: prob.fit(params, mask, w, loose)  # noqa: E731
    start = types.SimpleNamespace(params=truth_params(prob, scene))
    fit, weights, inliers, steps = stages.robust_fit(prob, start, refit, prob.raw_residual_norms)
    truth = np.concatenate(scene.outlier_masks)
    rejected = ~np.concatenate(_caller_order(prob, inliers[0]))
    assert rejected[truth].mean() >= OUTLIER_RECALL and rejected[~truth].sum() <= CLEAN_REJECTED_MAX
    assert np.array_equal(weights[0][: prob.V] > 0, inliers[0]) and np.all(weights[0][prob.V :] == 0)
    assert fit.success and steps >= fit.steps


@pytest.fixture(scope="module")
def noisy_full():
    """Scene 4 (r = the nominal 1.333) fitted from its truth with normal, distance and ratio free."""
    scene = typical_scene(4)
    prob = _problem(scene)
    full = prob.fit(truth_params(prob, scene), prob.mask(FREE))
    return scene, prob, full


def test_nominal(noisy_full):
    scene, prob, full = noisy_full
    nom = pipeline._nominal(prob, full.params, R0, [np.zeros(0)])
    port = nom.port_of(0)  # d as fitted: a nominal distance is a prior (test_calib), not where d is held
    assert np.array_equal(port.normal_ab, [0, 0]) and port.distance == full.params.port_of(0).distance
    assert np.array_equal(nom.ref_from_board, full.params.ref_from_board)  # only the camera's groups move


def test_select_holds_the_nominal_ratio(noisy_full):
    scene, prob, full = noisy_full
    sigma = float(np.sqrt(full.ssr / (prob.n_obs - 4 - 6 * prob.V)))
    assert abs(sigma - scene.noise_px) < 0.1 * scene.noise_px
    nom = pipeline._nominal(prob, full.params, R0, [np.zeros(0)])
    fit, free, held, tests = select_rig_model(prob, full, {0: FREE}, nom, prob.w, sigma)
    assert free == {0: ["normal", "distance"]} and held[(0, "ratio")].startswith("not significant")
    assert get_group(fit.params, "ratio") == np.log(R0)  # held at the nominal, exactly
    assert [t["group"] for t in tests] == ["normal", "ratio"]


def test_uncertainty_and_result():
    """The pipeline's outcome as a housing's result: its names unprefixed, its inliers in the caller's
    corner order, its rms over the inliers' residuals."""
    scene = typical_scene(4)
    frames = [{MONO: (o, p)} for o, p in zip(scene.object_points, scene.image_points, strict=True)]
    out = pipeline.calibrate({MONO: (scene.K, scene.dist)}, frames, calib.CalibOptions(ratio=R0))
    res = _housing_result(out, scene.object_points)
    assert set(res.uncertainty.names) == {"normal_a", "normal_b", "distance"} == set(res.std)
    assert np.isfinite(res.std["distance"]) and res.std["distance"] > 0 and np.isfinite(res.normal_std_deg)
    raw = pipeline.raw_residual_norms(out.prob, out.fit.params)
    assert res.rms == pytest.approx(np.sqrt(np.mean(raw[out.inliers] ** 2)), rel=1e-12)
    assert res.held["ratio"] == (pytest.approx(R0), "fixed by the caller")
    assert res.determined == ("normal", "distance") and set(res.verdicts) == {"normal", "distance", "ratio"}
    assert [len(m) for m in res.inliers] == [len(o) for o in scene.object_points]
    assert res.start["chosen"] in [t["name"] for t in res.start["starts"]]
    assert res.to_dict()["solver"]["success"] is True
