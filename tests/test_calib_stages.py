"""calib's stages one at a time: start -> coarse -> full -> robust -> select -> uncertainty -> result.
`tests/test_calib.py` runs the pipelines end to end; these check what
each stage hands to the next.

Tolerances: tests/tolerances.py (the calibration block).
"""

import types

import numpy as np
import pytest

import flatport
from flatport.calib import _stages as stages
from flatport.calib._calib_problem import views_and_problem
from flatport.calib._params import get_group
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
    return views_and_problem(scene.object_points, scene.image_points, scene.K, scene.dist, ())[0]


def _centroid_in_camera(rvec, tvec, obj):
    return np.asarray(flatport.rotation_from_rvec(np.asarray(rvec))) @ obj.mean(axis=0) + tvec


@pytest.fixture(scope="module")
def noiseless():
    """A noiseless scene and its chain start -> coarse -> full (each stage's output kept)."""
    scene = typical_scene(11, noise_px=0.0)
    prob = _problem(scene)
    start = stages.start(prob, R0)
    coarse = stages.coarse(prob, start, R0, np.zeros(0))
    full = stages.full(prob, coarse.fit, FREE, start.weights, restart_distance=coarse.restart_distance)
    return types.SimpleNamespace(
        scene=scene,
        prob=prob,
        start=start,
        coarse=coarse.fit,
        steps=coarse.steps,
        port_start=coarse.port_start,
        full=full,
    )


def test_start_poses_near_truth(noiseless):
    s = noiseless
    assert s.start.weights is None and s.start.poses.shape == (s.prob.V, 6)
    # (the pinhole DLT's board tilt is off by up to ~20 deg through the port: the coarse search and the full
    # fit correct it, so only where the board is is checked)
    for pose, (rvec, tvec), obj in zip(s.start.poses, s.scene.poses, s.scene.object_points, strict=True):
        a, b = _centroid_in_camera(pose[:3], pose[3:], obj), _centroid_in_camera(rvec, tvec, obj)
        assert np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))) < START_DIR_DEG
        assert abs(np.linalg.norm(a) / np.linalg.norm(b) - 1) < START_DEPTH_REL


def test_start_robust_weights_drop_gross_outliers():
    scene = typical_scene(5, outlier_fraction=0.05, outlier_px=(20.0, 40.0))
    prob = _problem(scene)
    start = stages.start(prob, R0, robust=True)
    dropped = np.concatenate([start.weights[v, : len(m)] == 0 for v, m in enumerate(scene.outlier_masks)])
    truth = np.concatenate(scene.outlier_masks)
    assert dropped[truth].mean() >= START_OUTLIER_SHARE
    assert np.all(start.weights[prob.V :] == 0)  # padding views stay out


def test_coarse_holds_the_ratio_and_frees_the_normal(noiseless):
    """The multi-start frees d and the normal (r held at its start); it records every start it ran."""
    s = noiseless
    port = s.coarse.params.port_of(0)
    assert np.exp(port.log_ratio) == pytest.approx(R0, abs=1e-15)
    assert abs(float(port.distance) / float(s.scene.port.distance) - 1) < COARSE_D_REL
    assert s.steps >= s.coarse.steps > 0 and np.isfinite(s.coarse.ssr)
    summary = s.port_start.summary()
    assert summary["chosen"] == s.port_start.best.name and len(summary["starts"]) >= 2
    assert min(t["cost"] for t in summary["starts"]) == pytest.approx(s.coarse.ssr)


def test_full_recovers_noiseless_truth(noiseless):
    s = noiseless
    err = port_errors(s.prob.camera(s.full.params).port, s.scene.port)
    assert s.full.success and err["normal_deg"] < NOISELESS_ABS
    assert abs(err["distance"]) < NOISELESS_ABS and abs(err["ratio"]) < NOISELESS_ABS
    assert stages.check_orientations(s.prob, s.full.params) is None  # tilted boards: no warning


def test_robust_rejects_outliers_from_a_good_fit():
    scene = typical_scene(5, outlier_fraction=0.05, outlier_px=(20.0, 40.0))
    prob = _problem(scene)
    rob = stages.robust(prob, types.SimpleNamespace(params=truth_params(prob, scene)), FREE)
    truth = np.concatenate(scene.outlier_masks)
    rejected = ~np.concatenate([rob.inliers[v, : len(m)] for v, m in enumerate(scene.outlier_masks)])
    assert rejected[truth].mean() >= OUTLIER_RECALL and rejected[~truth].sum() <= CLEAN_REJECTED_MAX
    assert np.array_equal(rob.weights[: prob.V] > 0, rob.inliers) and np.all(rob.weights[prob.V :] == 0)
    assert rob.fit.success and rob.steps >= rob.fit.steps


@pytest.fixture(scope="module")
def noisy_full():
    """Scene 4 (r = the nominal 1.333) fitted from its truth with normal, distance and ratio free."""
    scene = typical_scene(4)
    prob = _problem(scene)
    full = stages.full(prob, types.SimpleNamespace(params=truth_params(prob, scene)), FREE)
    return scene, prob, full


def test_nominal_and_noise_sigma(noisy_full):
    scene, prob, full = noisy_full
    nom = stages.nominal(full.params, R0, np.zeros(0), distance=0.06)
    port = nom.port_of(0)
    assert np.array_equal(port.normal_ab, [0, 0]) and float(port.distance) == pytest.approx(0.06)
    assert np.array_equal(nom.ref_from_board, full.params.ref_from_board)  # only the camera's groups move
    sigma = stages.noise_sigma(prob, full, FREE, prob.w[0])
    assert abs(sigma - scene.noise_px) < 0.1 * scene.noise_px


def test_select_holds_the_nominal_ratio(noisy_full):
    scene, prob, full = noisy_full
    sigma = stages.noise_sigma(prob, full, FREE, prob.w[0])
    nom = stages.nominal(full.params, R0, np.zeros(0))
    sel = stages.select(prob, full, FREE, nom, prob.w[0], sigma)
    assert sel.free == ["normal", "distance"] and sel.held["ratio"].startswith("not significant")
    assert get_group(sel.fit.params, "ratio") == np.log(R0)  # held at the nominal, exactly
    assert [t["group"] for t in sel.tests] == ["normal", "ratio"]


def test_uncertainty_and_result(noisy_full):
    scene, prob, full = noisy_full
    free = ["normal", "distance"]
    held_at_nominal = prob.hold(full.params, ["ratio"], stages.nominal(full.params, R0, np.zeros(0)))
    fit = stages.full(prob, types.SimpleNamespace(params=held_at_nominal), free)
    sigma = stages.noise_sigma(prob, fit, free, prob.w[0])
    unc = stages.uncertainty(prob, fit, free, sigma, prob.w[0])
    assert set(unc.names) == {"normal_a", "normal_b", "distance"}
    assert np.isfinite(unc.std["distance"]) and unc.std["distance"] > 0
    inliers = prob.w[0][: prob.V] > 0
    res = stages.result(prob, fit, free, {"ratio": "fixed by the caller"}, [], sigma, inliers, unc, {})
    raw = prob.raw_residual_norms(fit.params)[0]
    assert res.rms == pytest.approx(np.sqrt(np.mean(raw[inliers] ** 2)), rel=1e-12)
    assert res.held["ratio"] == (pytest.approx(R0), "fixed by the caller") and res.determined == (
        "normal",
        "distance",
    )
    assert [len(m) for m in res.inliers] == [len(o) for o in scene.object_points]
    assert res.to_dict()["solver"]["success"] is True


def _mono_result(camera, rvecs, tvecs, determined, held, n_corners):
    return types.SimpleNamespace(
        camera=camera,
        rvecs=rvecs,
        tvecs=tvecs,
        determined=determined,
        held=held,
        inliers=[np.ones(n, bool) for n in n_corners],
    )
