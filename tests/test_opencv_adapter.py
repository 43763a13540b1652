"""The OpenCV adapter: plain numpy in/out, round trips on synthetic exact data.

Tolerances (to be merged into tests/tolerances.py):
| name             | value | what                                                                    |
|------------------|-------|-------------------------------------------------------------------------|
| RODRIGUES        | 1e-13 | rvec -> R -> rvec, radians (cv2 re-orthogonalises R by SVD: ~100 eps)   |
| PNP_POSE         | 1e-8  | solve_pnp on perfect data: rvec (rad) and tvec (scene units ~ 1 m)      |
| TRIANGULATE      | 1e-9  | triangulate_points on noiseless pixels, scene units (depth 4-8)         |
| UNDISTORT_CV     | 1e-10 | our undistort vs cv2.undistortPoints (100 iterations), normalised units |
| CHARUCO_PX       | 0.05  | detected ChArUco corners vs their exact position in a rendered board    |
| CALIB_REL        | 1e-4  | calibrate_camera on perfect data (OpenCV keeps float32 object points)   |
"""

import numpy as np
import pytest

import flatport  # noqa: F401
from flatport import opencv_adapter as oa
from flatport._distortion import undistort
from flatport._intrinsics import apply_K_inverse
from tests.tolerances import CALIB_REL, CHARUCO_PX, PNP_POSE, RODRIGUES, TRIANGULATE, UNDISTORT_CV

K = np.array([[800.0, 0.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.2, 0.05, 1e-3, -5e-4, 0.01])


def test_rodrigues_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        axis = rng.normal(size=3)
        rvec = axis / np.linalg.norm(axis) * rng.uniform(1e-6, 3.0)  # angle < pi: unique
        R = oa.rodrigues(rvec)
        assert R.shape == (3, 3)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert np.max(np.abs(oa.rodrigues(R) - rvec)) < RODRIGUES
    with pytest.raises(ValueError, match="`a`"):
        oa.rodrigues(np.zeros(4))


@pytest.mark.parametrize("method", ["iterative", "sqpnp"])
def test_pnp_recovers_pose(method):
    rng = np.random.default_rng(1)
    rvec, tvec = np.array([0.1, -0.2, 0.05]), np.array([0.1, 0.2, 0.3])
    obj = rng.uniform([-1, -1, 4], [1, 1, 8], (40, 3))
    uv = oa.project_points(obj, rvec, tvec, K, DIST)
    r, t = oa.solve_pnp(obj, uv, K, DIST, method=method)
    assert np.max(np.abs(r - rvec)) < PNP_POSE and np.max(np.abs(t - tvec)) < PNP_POSE


def test_pnp_planar_ippe():
    rng = np.random.default_rng(2)
    rvec, tvec = np.array([0.3, -0.1, 0.2]), np.array([0.05, -0.1, 1.5])
    obj = np.c_[rng.uniform(-0.3, 0.3, (30, 2)), np.zeros(30)]
    uv = oa.project_points(obj, rvec, tvec, K, DIST)
    r, t = oa.solve_pnp(obj, uv, K, DIST, method="ippe")
    assert np.max(np.abs(r - rvec)) < PNP_POSE and np.max(np.abs(t - tvec)) < PNP_POSE
    with pytest.raises(ValueError, match="`method`"):
        oa.solve_pnp(obj, uv, K, DIST, method="epnp?")
    with pytest.raises(ValueError, match="`image_points`"):
        oa.solve_pnp(obj, uv[:, :1], K, DIST)


def test_triangulate_exact_on_noiseless_data():
    rng = np.random.default_rng(3)
    R2, T2 = oa.rodrigues([0.01, 0.1, -0.02]), np.array([-0.3, 0.01, 0.02])
    P1 = K @ np.c_[np.eye(3), np.zeros(3)]
    P2 = K @ np.c_[R2, T2]
    X = rng.uniform([-1, -1, 4], [1, 1, 8], (50, 3))
    uv1 = oa.project_points(X, np.zeros(3), np.zeros(3), K)
    uv2 = oa.project_points(X, oa.rodrigues(R2), T2, K)
    assert np.max(np.abs(oa.triangulate_points(P1, P2, uv1, uv2) - X)) < TRIANGULATE


def test_undistort_points_agrees_with_ours():
    rng = np.random.default_rng(4)
    xy = rng.uniform(-0.5, 0.5, (200, 2))
    uv = oa.project_points(np.c_[xy, np.ones(200)], np.zeros(3), np.zeros(3), K, DIST)
    cv = oa.undistort_points(uv, K, DIST)
    ours, valid = undistort(apply_K_inverse(K, uv), DIST)
    assert np.all(valid)
    assert np.max(np.abs(cv - xy)) < UNDISTORT_CV
    assert np.max(np.abs(np.asarray(ours) - cv)) < UNDISTORT_CV


def test_filestorage_round_trip(tmp_path):
    data = dict(
        K=K,
        dist=DIST,
        R=oa.rodrigues([0.1, 0.2, 0.3]),
        rms=0.123456789012345678,
        n_views=12,
        name="left camera",
        ids=np.arange(6, dtype=np.int32).reshape(2, 3),
    )
    path = tmp_path / "calib.yaml"
    oa.write_yaml(path, data)
    back = oa.read_yaml(path)
    assert set(back) == set(data)
    for key in ("K", "dist", "R", "ids"):
        assert back[key].shape == data[key].shape and back[key].dtype == data[key].dtype
        np.testing.assert_array_equal(back[key], data[key])
    assert back["rms"] == data["rms"] and back["n_views"] == 12 and back["name"] == "left camera"


def test_charuco_detection_on_rendered_board():
    board = oa.charuco_board(7, 5, 0.04, 0.03, "DICT_4X4_50")
    img = oa.charuco_board_image(board, (700, 500))  # 100 px per square, no margin
    ids, corners = oa.detect_charuco(img, board)
    assert len(ids) == 24
    # Corner id i lies at board position (i % 6 + 1, i // 6 + 1) squares; square edges fall
    # between pixels, i.e. at k * 100 - 0.5 in the pixel-centre convention.
    expected = np.c_[(ids % 6 + 1) * 100 - 0.5, (ids // 6 + 1) * 100 - 0.5]
    assert np.max(np.abs(corners - expected)) < CHARUCO_PX
    obj = oa.charuco_corners_3d(board)[ids]
    np.testing.assert_allclose(obj[:, :2], np.c_[ids % 6 + 1, ids // 6 + 1] * 0.04, atol=1e-7)
    marker_ids, marker_corners = oa.detect_aruco_markers(img, "DICT_4X4_50")
    assert len(marker_ids) == 17 and marker_corners.shape == (17, 4, 2)


def test_chessboard_corners():
    img = np.full((400, 500), 255, np.uint8)
    for r in range(6):
        for c in range(8):
            if (r + c) % 2 == 0:
                img[50 + 50 * r : 100 + 50 * r, 50 + 50 * c : 100 + 50 * c] = 0
    corners = oa.find_chessboard_corners(img, (7, 5))
    assert corners is not None and corners.shape == (35, 2)
    grid = {(round(u), round(v)) for u, v in corners + 0.5}
    assert grid == {(100 + 50 * c, 100 + 50 * r) for r in range(5) for c in range(7)}
    assert oa.find_chessboard_corners(np.zeros((100, 100), np.uint8), (7, 5)) is None


def test_calibrate_and_stereo_calibrate_on_perfect_data():
    rng = np.random.default_rng(5)
    board = np.array([[i * 0.05, j * 0.05, 0.0] for j in range(6) for i in range(9)])
    R12, T12 = oa.rodrigues([0.02, -0.1, 0.01]), np.array([-0.2, 0.0, 0.01])
    objs, im1, im2 = [], [], []
    for _ in range(8):
        rvec = rng.uniform(-0.4, 0.4, 3)
        tvec = np.array([-0.2, -0.12, 1.0]) + rng.uniform(-0.1, 0.1, 3)
        X1 = board @ oa.rodrigues(rvec).T + tvec
        objs.append(board)
        im1.append(oa.project_points(X1, np.zeros(3), np.zeros(3), K, DIST))
        im2.append(oa.project_points(X1 @ R12.T + T12, np.zeros(3), np.zeros(3), K, DIST))
    cal = oa.calibrate_camera(objs, im1, (640, 480))
    assert cal["rms"] < 1e-3 and cal["rvecs"].shape == (8, 3) and cal["dist"].shape == (5,)
    np.testing.assert_allclose(cal["K"], K, rtol=CALIB_REL, atol=CALIB_REL * 800)
    st = oa.stereo_calibrate(objs, im1, im2, K, DIST, K, DIST, (640, 480))
    np.testing.assert_allclose(st["R"], R12, atol=CALIB_REL)
    np.testing.assert_allclose(st["T"], T12, atol=CALIB_REL)


def test_adapter_bad_inputs():
    with pytest.raises(ValueError, match="`points`"):
        oa.project_points(np.zeros((3, 2)), np.zeros(3), np.zeros(3), K)
    with pytest.raises(ValueError, match="`K`"):
        oa.project_points(np.ones((3, 3)), np.zeros(3), np.zeros(3), K + np.eye(3)[0:1].T @ [[0, 1, 0]])
    with pytest.raises(ValueError, match="`dist`"):
        oa.project_points(np.ones((3, 3)), np.zeros(3), np.zeros(3), K, np.zeros(6))
