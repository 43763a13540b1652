"""data_synth: boards, pose sampling, observations, stereo rig, rendered images and OpenCV's detectors.

Tolerances used here (to merge into tests/tolerances.py):
| name                 | value | bounds                                                                  |
|----------------------|-------|-------------------------------------------------------------------------|
| DETECT_RMS_PX        | 0.1   | detector corners on rendered images vs camera.project of the truth (the |
|                      |       | issue's requirement; measured ~0.05 with 0.8 px blur)                   |
| ORDER_MAX_PX         | 0.5   | largest corner error when the ordering is right (a wrong order is off   |
|                      |       | by whole squares, > 30 px)                                              |
| TRACE_ABS            | 1e-12 | renderer's tracer vs camera.backproject (same model, both ~1e-16)       |
| NOISE_STD_REL        | 0.10  | sample std of the pixel noise vs requested (2160 samples: SE 1.5%)      |
"""

import json

import numpy as np
import pytest

import flatport
from flatport import opencv_adapter
from flatport.data_synth.boards import BoardSpec, charuco_board, checkerboard_points
from flatport.data_synth.render import Optics, backproject_fast, render_board_image
from flatport.data_synth.rig import stereo_rig, stereo_scene_points, stereo_views, synthetic_fish
from flatport.data_synth.views import (
    ViewSpec,
    _backproject,
    _project,
    _rotation_from_rvec,
    observe,
    random_board_poses,
    typical_camera,
    typical_scene,
)
from tests.tolerances import DETECT_RMS_PX, NOISE_STD_REL, ORDER_MAX_PX, TRACE_ABS

IMAGE = (1280, 960)
MARGIN = 20


def _board_in_camera(points, rvec, tvec):
    return points @ _rotation_from_rvec(rvec).T + np.asarray(tvec)


def _truth_pixels(camera, points, rvec, tvec):
    return _project(camera, _board_in_camera(points, rvec, tvec))[0]


def _rms(err):
    return float(np.sqrt(np.mean(np.sum(err**2, axis=-1))))


def _tilt_deg(rvec):
    return np.degrees(np.arccos(np.clip(_rotation_from_rvec(rvec)[2, 2], -1, 1)))


def _rolled_180(rvec, tvec, centroid):
    """The same board turned half a turn about its normal through `centroid` (same outline in view)."""
    R = _rotation_from_rvec(rvec)
    R2 = R @ np.diag([-1.0, -1.0, 1.0])
    t2 = np.asarray(tvec) + R @ centroid - R2 @ centroid
    return flatport.rvec_from_rotation(R2), t2


# ---------------------------------------------------------------- boards


def test_checkerboard_points_layout():
    pts = checkerboard_points(9, 6, 0.03)
    assert pts.shape == (54, 3)
    np.testing.assert_allclose(pts[1] - pts[0], [0.03, 0.0, 0.0])  # x fastest along a row
    np.testing.assert_allclose(pts[9] - pts[0], [0.0, 0.03, 0.0])  # next row
    np.testing.assert_array_equal(pts[:, 2], 0.0)
    np.testing.assert_allclose(pts[-1], [0.24, 0.15, 0.0])


def test_board_spec_round_trip_and_bad_input():
    for spec in (BoardSpec(), BoardSpec("charuco", 5, 7, 0.04, 0.03, "DICT_4X4_50")):
        again = BoardSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
        assert again == spec
    with pytest.raises(ValueError, match="kind"):
        BoardSpec(kind="circles")
    with pytest.raises(ValueError, match="marker"):
        BoardSpec("charuco", 5, 7, 0.04)
    with pytest.raises(ValueError, match="marker"):
        BoardSpec("charuco", 5, 7, 0.04, 0.05, "DICT_4X4_50")
    with pytest.raises(ValueError, match="square"):
        BoardSpec(square=-0.03)
    with pytest.raises(ValueError, match="unknown"):
        BoardSpec.from_dict({"kind": "checkerboard", "colums": 9})


def test_charuco_board_matches_opencv_corners():
    cb = charuco_board(5, 7, 0.04, 0.03, "DICT_4X4_50")
    assert cb.corner_points.shape == (24, 3)
    np.testing.assert_allclose(opencv_adapter.charuco_corners_3d(cb.board), cb.corner_points, atol=1e-7)


# ---------------------------------------------------------------- poses and observations


@pytest.fixture(scope="module")
def scene():
    return typical_scene(0)


def test_typical_scene_views_in_image(scene):
    cam = scene.camera
    assert len(scene.poses) == 20 and scene.board.pattern_size == (9, 6)
    outline = scene.board.outline_points(1.0)
    for (rvec, tvec), uv in zip(scene.poses, scene.true_image_points, strict=True):
        for pix in (uv, _truth_pixels(cam, outline, rvec, tvec)):
            assert np.all(np.isfinite(pix))
            assert np.all((pix >= MARGIN) & (pix <= np.array(IMAGE) - 1 - MARGIN))
        centroid = _board_in_camera(scene.object_points[0].mean(0, keepdims=True), rvec, tvec)
        assert 0.5 <= np.linalg.norm(centroid) <= 2.0
        assert _tilt_deg(rvec) <= 40.0 + 1e-9
    np.testing.assert_allclose(np.asarray(scene.port.distance), 0.05)
    tilt = np.degrees(np.arccos(float(scene.port.normal[2])))
    np.testing.assert_allclose(tilt, 1.0, rtol=1e-9)
    fx, fy = scene.K[0, 0], scene.K[1, 1]
    assert 950 < fx < 1050 and 950 < fy < 1050


def test_fronto_parallel_option():
    fp = typical_scene(1, n_views=10, fronto_parallel=True)
    tilts = [_tilt_deg(r) for r in fp.rvecs]
    assert max(tilts) <= 10.0 + 1e-9


def test_determinism(scene):
    again = typical_scene(0)
    other = typical_scene(1)
    for a, b in zip(scene.image_points, again.image_points, strict=True):
        np.testing.assert_array_equal(a, b)
    for (ra, ta), (rb, tb) in zip(scene.poses, again.poses, strict=True):
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(ta, tb)
    assert not np.allclose(scene.image_points[0], other.image_points[0])


def test_noise_and_outlier_statistics(scene):
    obj = scene.object_points[0]
    for noise in (0.2, 1.0):
        img, clean, masks = observe(scene.camera, obj, scene.poses, noise_px=noise, seed=5)
        resid = np.concatenate([a - b for a, b in zip(img, clean, strict=True)])
        assert abs(resid.std() / noise - 1.0) < NOISE_STD_REL
        assert abs(resid.mean()) < 4 * noise / np.sqrt(resid.size)
        assert not np.any(np.concatenate(masks))
    img, clean, masks = observe(
        scene.camera, obj, scene.poses, noise_px=0.2, outlier_fraction=0.05, outlier_px=(20, 60), seed=6
    )
    mask = np.concatenate(masks)
    assert mask.sum() == round(0.05 * mask.size)
    dist = np.linalg.norm(np.concatenate(img) - np.concatenate(clean), axis=-1)
    assert np.all(dist[mask] > 20 - 2.0) and np.all(dist[mask] < 60 + 2.0)
    assert np.all(dist[~mask] < 2.0)


def test_view_spec_and_keywords_are_one_call():
    """A ViewSpec and its fields as keywords (on top of it) draw the same scene; unknown keywords are named."""
    a = typical_scene(3, 3, ViewSpec(noise_px=0.3, distance=(0.6, 1.5)), outlier_fraction=0.1)
    b = typical_scene(3, 3, noise_px=0.3, distance=(0.6, 1.5), outlier_fraction=0.1)
    for x, y in zip(a.image_points + a.outlier_masks, b.image_points + b.outlier_masks, strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.noise_px == 0.3
    with pytest.raises(TypeError, match="'noise'.*distance, max_tilt_deg"):
        typical_scene(3, 3, noise=0.3)
    with pytest.raises(TypeError, match="options must be a ViewSpec"):
        observe(a.camera, a.object_points[0], a.poses, 0.2)


def test_pose_sampler_rejects_impossible_constraints():
    cam = typical_camera()
    big = checkerboard_points(9, 6, 0.5)  # 4 m wide board at 0.5-0.6 m cannot be in view
    with pytest.raises(ValueError, match="poses"):
        random_board_poses(2, cam, big, seed=0, distance=(0.5, 0.6))
    with pytest.raises(ValueError, match="board_points"):
        random_board_poses(2, cam, np.zeros((5, 2)), seed=0)


# ---------------------------------------------------------------- stereo


@pytest.fixture(scope="module")
def rig():
    return stereo_rig(0.2)


def test_rig_convention(rig):
    centre_right_in_left = -rig.R.T @ rig.t
    np.testing.assert_allclose(centre_right_in_left, [0.2, 0.0, 0.0], atol=1e-15)
    # Toe-in: the right camera's optical axis points towards the left camera's side (-x).
    assert rig.R[2, 0] < 0


def test_stereo_views_visible_in_both(rig):
    pts = BoardSpec().object_points()
    sv = stereo_views(rig, pts, 6, seed=3)
    for pl, pr, ul, ur in zip(
        sv.poses_left, sv.poses_right, sv.true_image_points_left, sv.true_image_points_right, strict=True
    ):
        for uv in (ul, ur):
            assert np.all((uv >= MARGIN) & (uv <= np.array(IMAGE) - 1 - MARGIN))
        # The right pose is the left pose seen through right_from_left.
        via_rig = rig.to_right(_board_in_camera(pts, *pl))
        np.testing.assert_allclose(_board_in_camera(pts, *pr), via_rig, atol=1e-12)
        np.testing.assert_allclose(_project(rig.right, via_rig)[0], ur, atol=1e-9)


def test_stereo_scene_points_visible_in_both(rig):
    sp = stereo_scene_points(rig, 400, depth=(0.5, 8.0), seed=4)
    assert sp.points_left.shape == (400, 3)
    assert np.all((sp.points_left[:, 2] >= 0.5) & (sp.points_left[:, 2] <= 8.0))
    for uv in (sp.true_pixels_left, sp.true_pixels_right):
        assert np.all(np.isfinite(uv))
        assert np.all((uv >= 0) & (uv <= np.array(IMAGE) - 1))
    np.testing.assert_allclose(
        _project(rig.right, rig.to_right(sp.points_left))[0], sp.true_pixels_right, atol=1e-9
    )
    again = stereo_scene_points(rig, 400, depth=(0.5, 8.0), seed=4)
    np.testing.assert_array_equal(again.pixels_left, sp.pixels_left)


def test_synthetic_fish(rig):
    fish = synthetic_fish(30, length=(0.2, 1.5), distance=(1.0, 5.0), seed=7, rig=rig)
    assert fish.points.shape == (30, 2, 3)
    assert np.all((fish.length >= 0.2) & (fish.length <= 1.5))
    mid = 0.5 * (fish.snout + fish.tail)
    assert np.all((np.linalg.norm(mid, axis=-1) >= 1.0) & (np.linalg.norm(mid, axis=-1) <= 5.0))
    for end in (fish.snout, fish.tail):
        for cam, pts in ((rig.left, end), (rig.right, rig.to_right(end))):
            uv, ok = _project(cam, pts)
            assert np.all(ok) and np.all((uv >= 0) & (uv <= np.array(IMAGE) - 1))


# ---------------------------------------------------------------- rendering


def test_render_tracer_matches_camera_backproject():
    rng = np.random.default_rng(0)
    pix = rng.uniform([0, 0], [IMAGE[0] - 1, IMAGE[1] - 1], (2000, 2))
    glass = flatport.FlatPort(np.array([0.02, -0.01, 1.0]), 0.04, 1.333, layers=((0.012, 1.49),))
    for cam in (typical_camera(), flatport.RefractiveCamera(typical_camera().K, None, glass)):
        o, d, ok = backproject_fast(cam, pix)
        o_ref, d_ref, ok_ref = _backproject(cam, pix)
        np.testing.assert_array_equal(np.asarray(ok), np.asarray(ok_ref))
        np.testing.assert_allclose(np.asarray(o), np.asarray(o_ref), atol=TRACE_ABS)
        np.testing.assert_allclose(np.asarray(d), np.asarray(d_ref), atol=TRACE_ABS)


@pytest.fixture(scope="module")
def rendered():
    """Three rendered views of the typical scene's board (one turned half a turn) and their truth."""
    cam = typical_camera()
    spec = BoardSpec()
    obj = spec.object_points()
    keep = np.concatenate([obj, spec.outline_points(1.0)])
    poses = random_board_poses(2, cam, keep, seed=11)
    poses.append(_rolled_180(*poses[0], obj.mean(axis=0)))
    out = []
    for rvec, tvec in poses:
        img = render_board_image(cam, spec, rvec, tvec, IMAGE, supersample=3, blur_px=0.8)
        out.append((img, _truth_pixels(cam, obj, rvec, tvec)))
    return spec, out


def test_render_image_format(rendered):
    _, views = rendered
    img = views[0][0]
    assert img.shape == (IMAGE[1], IMAGE[0]) and img.dtype == np.uint8
    assert img.min() < 60 and img.max() > 200  # black and white squares present
    assert img[0, 0] == 128  # background in the corner


def test_rendered_corner_order_and_accuracy(rendered):
    spec, views = rendered
    errors = []
    for img, truth in views:
        corners = opencv_adapter.find_chessboard_corners(img, spec.pattern_size)
        assert corners is not None, "board not detected in a rendered image"
        err = corners - truth
        # Same order as checkerboard_points, also for the board turned half a turn.
        assert np.max(np.linalg.norm(err, axis=-1)) < ORDER_MAX_PX
        errors.append(err)
    rms = _rms(np.concatenate(errors))
    print(f"detected vs projected corners: RMS {rms:.4f} px over {len(views)} images")
    assert rms < DETECT_RMS_PX


def test_render_deterministic_noise():
    cam = typical_camera()
    spec = BoardSpec()
    pose = ((0.2, -0.1, 0.05), (-0.12, -0.075, 0.9))
    a = render_board_image(cam, spec, *pose, (320, 240), supersample=1, noise_std=3.0, seed=1)
    b = render_board_image(cam, spec, *pose, (320, 240), supersample=1, noise_std=3.0, seed=1)
    c = render_board_image(cam, spec, *pose, (320, 240), supersample=1, noise_std=3.0, seed=2)
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    # the same optics as one record
    d = render_board_image(cam, spec, *pose, (320, 240), 1, Optics(noise_std=3.0, seed=1))
    np.testing.assert_array_equal(a, d)
    with pytest.raises(ValueError, match="no water path"):
        render_board_image(cam, spec, *pose, (320, 240), supersample=1, haze=100.0)
    with pytest.raises(TypeError, match="'blur'"):
        render_board_image(cam, spec, *pose, (320, 240), supersample=1, blur=1.0)


def test_rendered_charuco_detection():
    cam = typical_camera()
    cb = charuco_board(5, 7, 0.04, 0.03, "DICT_4X4_50")
    keep = np.concatenate([cb.corner_points, cb.spec.outline_points(1.0)])
    (rvec, tvec) = random_board_poses(1, cam, keep, seed=12, distance=(0.6, 1.2))[0]
    img = render_board_image(cam, cb.spec, rvec, tvec, IMAGE, supersample=3, blur_px=0.8)
    found = opencv_adapter.detect_charuco(img, cb.board)
    assert found is not None
    ids, corners = found
    assert len(ids) >= 20
    truth = _truth_pixels(cam, cb.corner_points, rvec, tvec)[ids]
    rms = _rms(corners - truth)
    print(f"ChArUco corners: RMS {rms:.4f} px ({len(ids)} corners)")
    assert rms < DETECT_RMS_PX
