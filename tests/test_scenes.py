"""Textured ground-truth scenes: exact depth, surface equations, seeded renders, water optics.

Tolerances (tests/tolerances.py): SCENE_SURFACE_M, a traced point satisfies its surface's equation.
"""

import numpy as np
import pytest

import flatport
from flatport.data_synth import (
    Optics,
    fish_scene,
    render_at,
    render_stereo_pair,
    scaled_rig,
    scene_in_frame,
    scene_points,
    stereo_rig,
    terrain_scene,
    textured_plane,
)
from tests.tolerances import SCENE_SURFACE_M


@pytest.fixture(scope="module")
def rig():
    return scaled_rig(stereo_rig(baseline=0.2), 0.125)  # 160 x 120


def _grid(rig, step=7):
    w, h = rig.image_size
    vv, uu = np.mgrid[0:h:step, 0:w:step].astype(float)
    return np.c_[uu.ravel(), vv.ravel()]


def test_plane_points_lie_on_the_plane_and_match_the_depth_map(rig):
    scene = textured_plane(2.0, 40.0)
    pair = render_stereo_pair(rig, scene, supersample=1)
    plane = scene.surfaces[0]
    pix = _grid(rig)
    X, hit = scene_points(rig, scene, pix, "left")
    assert hit.all()
    np.testing.assert_allclose(X @ np.asarray(plane.normal), float(plane.offset), atol=SCENE_SURFACE_M)
    u, v = pix.astype(int).T
    np.testing.assert_allclose(pair.depth_left[v, u], X[:, 2], rtol=1e-12)
    # the right camera sees the same surface: its depth map holds z in its own frame
    Xr, hit_r = scene_points(rig, scene, pix, "right")
    assert hit_r.all()
    z_right = (Xr @ rig.R.T + rig.t)[:, 2]
    np.testing.assert_allclose(pair.depth_right[v, u], z_right, rtol=1e-12)
    lo, hi = np.nanmin(pair.depth_left), np.nanmax(pair.depth_left)
    assert 1.2 < lo < 2.0 < hi < 4.0  # slanted 40 deg about the image's vertical


def test_fish_in_front_of_the_background(rig):
    scene = fish_scene(1.2, 2.6, length=0.5, seed=1)
    fish, back = scene.surfaces
    X, hit = scene_points(rig, scene, _grid(rig, 3), "left")
    assert hit.all()
    body = ((X - np.asarray(fish.centre)) @ np.asarray(fish.rotation)) / np.asarray(fish.semi_axes)
    on_fish = np.abs(np.sum(body**2, 1) - 1) < 1e-9
    on_back = np.abs(X @ np.asarray(back.normal) - float(back.offset)) < SCENE_SURFACE_M
    assert np.all(on_fish | on_back) and 0.02 < on_fish.mean() < 0.5
    assert np.all(X[on_fish, 2] < 1.5) and np.all(X[on_back, 2] > 2.0)


def test_terrain_points_satisfy_the_height_field(rig):
    scene = terrain_scene(2.0, seed=2)
    hf = scene.surfaces[0]
    X, hit = scene_points(rig, scene, _grid(rig), "left")
    assert hit.mean() > 0.99
    p = (X[hit] - np.asarray(hf.origin)) @ np.asarray(hf.frame)
    h = np.sin(p[:, :2] @ np.asarray(hf.wavevectors).T + np.asarray(hf.phases)) @ np.asarray(hf.amplitudes)
    np.testing.assert_allclose(p[:, 2], h, atol=SCENE_SURFACE_M)


def test_moved_terrain_is_the_same_surface(rig):
    """scene_in_frame moves a height field with its frame: the points seen in the moved scene, taken back to
    the world, satisfy the world's height field (issue 20's renders of a rig over a terrain)."""
    scene = terrain_scene(2.0, seed=2)
    hf = scene.surfaces[0]
    rvec, t = np.array([0.05, -0.1, 0.02]), np.array([-0.3, 0.05, 0.1])
    X, hit = scene_points(rig, scene_in_frame(scene, np.r_[rvec, t]), _grid(rig), "left")
    assert hit.mean() > 0.99
    R = flatport.rotations_from_rvecs(rvec)[0]
    p = ((X[hit] - t) @ R - np.asarray(hf.origin)) @ np.asarray(hf.frame)  # world, then the field's frame
    h = np.sin(p[:, :2] @ np.asarray(hf.wavevectors).T + np.asarray(hf.phases)) @ np.asarray(hf.amplitudes)
    np.testing.assert_allclose(p[:, 2], h, atol=SCENE_SURFACE_M)


def test_radiance_is_the_image_before_rounding(rig):
    scene = textured_plane(2.0, 40.0)
    img = render_stereo_pair(rig, scene, supersample=1)
    rad = render_stereo_pair(rig, scene, supersample=1, radiance=True)
    assert rad.left.dtype == np.float64 and rad.left.shape == img.left.shape
    assert np.abs(rad.left - np.rint(rad.left)).max() > 0.1  # not already rounded
    np.testing.assert_array_equal(np.clip(np.rint(rad.right), 0, 255).astype(np.uint8), img.right)


def test_seeded_and_optics(rig):
    scene = textured_plane(2.0, 40.0)
    a = render_stereo_pair(rig, scene, supersample=1, noise_std=2.0, seed=4)
    b = render_stereo_pair(rig, scene, supersample=1, noise_std=2.0, seed=4)
    c = render_stereo_pair(rig, scene, supersample=1, noise_std=2.0, seed=5)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    assert not np.array_equal(a.left, c.left)
    assert a.left.dtype == np.uint8 and a.left.shape == (120, 160)
    clear = render_stereo_pair(rig, scene, supersample=1)
    hazy = render_stereo_pair(rig, scene, supersample=1, attenuation_per_m=0.5, haze=200.0)
    # the texture fades with range towards the haze level: less contrast, brighter, more so far away
    assert hazy.left.std() < 0.5 * clear.left.std() and hazy.left.mean() > clear.left.mean() + 30
    near, far = hazy.depth_left < 1.8, hazy.depth_left > 2.8
    assert hazy.left[near].std() > 1.5 * hazy.left[far].std()


def test_render_at_is_the_renderer_anywhere(rig):
    """render_at at the pixel centres is the rendered image before rounding (within the rounding's 0.5 grey
    level), for both cameras; between them it is a value of the same footprint, not an interpolation: it
    differs from the bilinear blend of the neighbours (the texture is finer than a pixel at 2 m)."""
    scene = textured_plane(2.0, 40.0, seed=3)
    pair = render_stereo_pair(rig, scene, supersample=2)
    pix = _grid(rig, 5)
    i, j = pix[:, 1].astype(int), pix[:, 0].astype(int)
    for camera, img in (("left", pair.left), ("right", pair.right)):
        grey = render_at(rig, scene, pix, camera)
        assert np.max(np.abs(grey - img[i, j])) <= 0.5
    half = pix[(pix[:, 0] < rig.image_size[0] - 1)] + [0.5, 0.0]
    ii, jj = half[:, 1].astype(int), half[:, 0].astype(int)
    blend = 0.5 * (pair.right[ii, jj].astype(float) + pair.right[ii, jj + 1])
    assert np.mean(np.abs(render_at(rig, scene, half) - blend)) > 1.0
    with pytest.raises(ValueError, match="pixels"):
        render_at(rig, scene, np.zeros(3))
    with pytest.raises(ValueError, match="camera must be"):
        render_at(rig, scene, pix[:2], camera="middle")
    with pytest.raises(ValueError, match="camera must be"):  # it was the right camera, silently
        scene_points(rig, scene, pix[:2], camera="middle")
    with pytest.raises(ValueError, match="supersample"):
        render_at(rig, scene, pix[:2], supersample=0)
    grey = render_at(rig, scene, np.array([[np.nan, 3.0], [5.0, np.inf], [5.0, 5.0]]))
    assert np.all(np.isnan(grey[:2])) and np.isfinite(grey[2])


def test_bad_render_arguments(rig):
    scene = textured_plane()
    with pytest.raises(TypeError, match="scene"):
        render_stereo_pair(rig, object())
    with pytest.raises(ValueError, match="haze"):
        render_stereo_pair(rig, scene, haze=300)
    with pytest.raises(ValueError, match="attenuation_per_m"):
        render_stereo_pair(rig, scene, attenuation_per_m=-1)
    with pytest.raises(TypeError, match="'nosie_std'.*blur_px, noise_std"):
        render_stereo_pair(rig, scene, nosie_std=1.0)


def test_optics_and_keywords_are_one_call(rig):
    """An Optics record and its fields as keywords (on top of it) render the same pair."""
    scene = textured_plane()
    a = render_stereo_pair(rig, scene, Optics(noise_std=2.0, haze=150.0), supersample=1, seed=3)
    b = render_stereo_pair(rig, scene, supersample=1, noise_std=2.0, haze=150.0, seed=3)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
