"""Dense stereo through flat ports on a rendered 160 x 120 pair with exact depth, and its bad input.

Tolerances (tests/tolerances.py): DENSE_MEDIAN_REL_160, DENSE_VALID_SHARE_160 (what 160 x 120 allows).
"""

import numpy as np
import pytest

from flatport import reconstruct
from flatport.data_synth import render_stereo_pair, scaled_rig, stereo_rig, textured_plane
from tests.helpers import calibrated_rig
from tests.tolerances import DENSE_MEDIAN_REL_160, DENSE_VALID_SHARE_160

DEPTHS = (0.5, 4.0)


@pytest.fixture(scope="module")
def rig():
    return scaled_rig(stereo_rig(baseline=0.2), 0.125)


@pytest.fixture(scope="module")
def pair(rig):
    return render_stereo_pair(rig, textured_plane(2.0, 40.0, seed=3), supersample=2, noise_std=1.0, seed=1)


@pytest.fixture(scope="module")
def result(rig, pair):
    return reconstruct.dense_stereo(rig, pair.left, pair.right, DEPTHS)


def test_depth_against_the_truth(result, pair):
    rel = result.depth / pair.depth_left - 1
    ok = result.valid
    assert ok.mean() > DENSE_VALID_SHARE_160
    assert np.all(np.isfinite(result.depth[ok])) and np.all(np.isnan(result.depth[~ok]))
    assert np.median(np.abs(rel[ok])) < DENSE_MEDIAN_REL_160
    assert np.mean(np.abs(rel[ok]) > 0.05) < 0.01  # gross errors are rare


def test_points_are_the_depths_on_the_exact_rays(rig, result):
    h, w = result.depth.shape
    vv, uu = np.mgrid[0:h, 0:w]
    pix = np.c_[uu[result.valid], vv[result.valid]].astype(float)
    assert result.points.shape == (int(result.valid.sum()), 3)
    np.testing.assert_allclose(result.points[:, 2], result.depth[result.valid], rtol=1e-12)
    # each point projects back onto its own left pixel
    np.testing.assert_allclose(np.asarray(rig.left.project(result.points)), pix, atol=1e-6)
    conf = result.confidence
    assert np.all((conf >= 0) & (conf <= 1)) and np.all(conf[~result.valid] == 0)
    assert np.all(conf[result.valid] >= 0.7)


def test_colour_and_float_images_give_the_same_depth(rig, pair, result):
    colour = np.repeat(pair.left[..., None], 3, axis=2)
    res = reconstruct.dense_stereo(rig, colour, pair.right.astype(np.float64) / 255.0, DEPTHS)
    np.testing.assert_array_equal(res.valid, result.valid)
    np.testing.assert_allclose(res.depth[res.valid], result.depth[result.valid], rtol=1e-6)


def test_bad_input(rig, pair):
    with pytest.raises(ValueError, match="one size"):
        reconstruct.dense_stereo(rig, pair.left, pair.right[:, :-2], DEPTHS)
    with pytest.raises(ValueError, match="calibrated for 1280x960"):
        reconstruct.dense_stereo(stereo_rig(0.2), pair.left, pair.right, DEPTHS)
    # a rig without image_size (calib.StereoRig) calibrated at 1280 x 960: its principal points do not fit
    calib_rig = calibrated_rig(stereo_rig(0.2))
    with pytest.raises(ValueError, match="principal point"):
        reconstruct.dense_stereo(calib_rig, pair.left, pair.right, DEPTHS)
    # ... nor do images of twice the rig's resolution
    small = calibrated_rig(rig)
    double = [np.repeat(np.repeat(a, 2, 0), 2, 1) for a in (pair.left, pair.right)]
    with pytest.raises(ValueError, match="principal point"):
        reconstruct.dense_stereo(small, *double, DEPTHS)
    with pytest.raises(ValueError, match="camera side of the left port"):
        reconstruct.dense_stereo(rig, pair.left, pair.right, (0.03, 4.0))
    with pytest.raises(ValueError, match="0 < z_near < z_far"):
        reconstruct.dense_stereo(rig, pair.left, pair.right, (4.0, 1.0))
    with pytest.raises(ValueError, match="window"):
        reconstruct.dense_stereo(rig, pair.left, pair.right, DEPTHS, window=8)
    with pytest.raises(ValueError, match="image_left"):
        reconstruct.dense_stereo(rig, np.zeros((120, 160, 2)), pair.right, DEPTHS)
    with pytest.raises(ValueError, match="window"):
        reconstruct.dense_stereo(rig, pair.left, pair.right, DEPTHS, reconstruct.DenseOptions(window=8))
    # an unknown keyword names itself and the options there are, before any work
    with pytest.raises(TypeError, match="'windows'.*window, levels, min_confidence"):
        reconstruct.dense_stereo(rig, pair.left, pair.right, DEPTHS, windows=7)
    with pytest.raises(TypeError, match="options must be a DenseOptions"):
        reconstruct.dense_stereo(rig, pair.left, pair.right, DEPTHS, {"window": 7})


def test_options_and_keywords_are_one_call(rig, pair):
    """DenseOptions(...) and the same fields as keywords (on top of an options object) give one result."""
    opts = reconstruct.DenseOptions(window=7, subsample=2)
    a = reconstruct.dense_stereo(rig, pair.left, pair.right, DEPTHS, opts, min_confidence=0.6)
    b = reconstruct.dense_stereo(
        rig, pair.left, pair.right, DEPTHS, window=7, subsample=2, min_confidence=0.6
    )
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.confidence, b.confidence)
