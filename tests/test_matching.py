"""Sparse matching with the refractive epipolar test on a rendered 320 x 240 pair: the kept matches are the
true ones, their points the scene's; shuffled pairs are rejected; bad input is named."""

import numpy as np
import pytest

from flatport import reconstruct
from flatport.data_synth import render_stereo_pair, scaled_rig, scene_points, stereo_rig, textured_plane


@pytest.fixture(scope="module")
def setup():
    rig = scaled_rig(stereo_rig(baseline=0.2), 0.25)
    scene = textured_plane(2.0, 40.0, seed=7)
    pair = render_stereo_pair(rig, scene, supersample=1, noise_std=1.0, seed=2)
    return rig, scene, pair, reconstruct.match_features(rig, pair.left, pair.right, ratio=0.9)


def test_kept_matches_are_true_and_triangulate_onto_the_scene(setup):
    rig, scene, _, m = setup
    assert len(m.pairs) > 100 and len(m.candidates) >= len(m.pairs)
    X, hit = scene_points(rig, scene, m.uv_left, "left")
    uv_true = np.asarray(rig.right.project(X @ rig.R.T + rig.t))
    right_ok = np.linalg.norm(m.uv_right - uv_true, axis=1) < 2.0
    assert right_ok.mean() > 0.97
    assert m.valid.mean() > 0.97
    good = m.valid & right_ok & hit
    rel = np.linalg.norm(m.points[good] - X[good], axis=1) / X[good, 2]
    assert np.median(rel) < 0.01  # 320 x 240, keypoints to ~0.3 px
    # the covariance is the Cramer-Rao bound for sigma_px = 1 at the point (evaluated at the truth here)
    crb, ok = reconstruct.triangulation_covariance(rig.left, rig.right, rig.R, rig.t, X[good], 1.0)
    assert np.all(np.asarray(ok))
    ratio = np.einsum("nii->n", m.covariance[good]) / np.einsum("nii->n", np.asarray(crb))
    # (it moves with the point: the estimate's error of ~0.5 % of depth changes it by a few %)
    assert np.median(np.abs(ratio - 1)) < 0.03 and np.all(np.abs(ratio - 1) < 0.3)


def test_wrong_pairs_fail_the_epipolar_test(setup):
    rig, _, _, m = setup
    rng = np.random.default_rng(0)
    shuffled = m.uv_right[rng.permutation(len(m.uv_right))]
    res = reconstruct.epipolar_distance(rig, m.uv_left, shuffled, (0.2, 100.0))
    assert np.mean(np.asarray(res.distance) > 3.0 * np.sqrt(2.0)) > 0.95


def test_orb_and_bad_input(setup):
    rig, scene, pair, _ = setup
    m = reconstruct.match_features(rig, pair.left, pair.right, detector="orb", ratio=0.9)
    assert len(m.pairs) > 20
    X, hit = scene_points(rig, scene, m.uv_left, "left")  # the kept ORB matches are true ones too
    uv_true = np.asarray(rig.right.project(X @ rig.R.T + rig.t))
    share = np.mean(np.linalg.norm(m.uv_right - uv_true, axis=1) < 2.0)
    print("ORB: share of kept right pixels within 2 px of the truth", share)
    assert np.all(hit) and share > 0.9
    with pytest.raises(ValueError, match="detector"):
        reconstruct.match_features(rig, pair.left, pair.right, detector="surf")
    with pytest.raises(ValueError, match="one size"):
        reconstruct.match_features(rig, pair.left, pair.right[:-1])
    with pytest.raises(ValueError, match="ratio"):
        reconstruct.match_features(rig, pair.left, pair.right, ratio=1.5)
