"""A chessboard in a tank filled to a water line (issue 25, point 8): the camera looks through the tank's glass
wall; the board's top rows stand above the water, so they are seen through air, the rest through water. Its
corners do not fit one smooth mapping of the board's plane (the magnification jumps at the water line), which
the detection must refuse, while the same board all under water is accepted.

Frames: the camera's OpenCV frame (x right, y down, z forward); the wall's first interface 50 mm ahead, normal
+z, 6 mm of glass (ratio 1.49); behind it air (ratio 1) above the water line, water (1.333) below. The board:
`BoardSpec()` (9 x 6 inner corners, 30 mm squares), centred on the optical axis 0.45 m away, tilted
`tilt_deg` about the board's x axis. The water line is the board row between rows `rows_in_air - 1` and
`rows_in_air` (corner rows counted from the top). Simplification: each corner is projected through the medium
it stands in (the water surface's own refraction and meniscus are left out).
"""

import numpy as np

import flatport

from .boards import BoardSpec
from .views import WATER_RATIO, _project, _rvec

__all__ = ["IMAGE_SIZE", "waterline_cameras", "waterline_grid", "waterline_image"]

IMAGE_SIZE = (640, 480)
K = np.array([[550.0, 0.0, 319.5], [0.0, 550.0, 239.5], [0.0, 0.0, 1.0]])
GLASS = (0.006, 1.49)
WALL_DISTANCE = 0.05
BOARD_DISTANCE = 0.45


def waterline_cameras():
    """(the camera above the water line: air behind the glass, the camera below it: water behind the glass)."""
    n = np.array([0.0, 0.0, 1.0])
    return tuple(
        flatport.RefractiveCamera(K, np.zeros(5), flatport.FlatPort(n, WALL_DISTANCE, ratio, (GLASS,)))
        for ratio in (1.0, WATER_RATIO)
    )


def _pose(board, tilt_deg):
    """(rvec, tvec) board-to-camera: the board's centre on the optical axis at BOARD_DISTANCE, tilted."""
    c = board.object_points().mean(axis=0)
    a = np.radians(tilt_deg)
    R = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    return _rvec(R), np.array([0.0, 0.0, BOARD_DISTANCE]) - R @ c


def waterline_grid(rows_in_air=2, tilt_deg=10.0, noise_px=0.2, seed=0):
    """The board's corners across the water line. Returns (object_points (M, 3) [m], image_points (M, 2) [px]
    with the top `rows_in_air` rows through air and the rest through water, image_points of the same board all
    through water), both with i.i.d. Gaussian noise of `noise_px` [px]."""
    board = BoardSpec()
    obj = board.object_points()
    rvec, tvec = _pose(board, tilt_deg)
    X = obj @ np.asarray(flatport.rotation_from_rvec(rvec)).T + tvec
    (uv_air, ok_a), (uv_water, ok_w) = (_project(cam, X) for cam in waterline_cameras())
    if not (ok_a.all() and ok_w.all()):
        raise ValueError("the board does not project at this tilt_deg")
    in_air = (np.arange(len(obj)) // board.cols < rows_in_air)[:, None]
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, noise_px, (2, *uv_air.shape))
    return obj, np.where(in_air, uv_air, uv_water) + noise[0], uv_water + noise[1]


def waterline_image(rows_in_air=2, tilt_deg=10.0, supersample=2, seed=0, **optics):
    """uint8 image (H, W) of the board across the water line, `render_board_image`'s renders through air and
    through water joined at the image row of the water line as the air camera sees it (at the board's centre
    column), with rows_in_air as in `waterline_grid`; and (rows_in_air=0) the board all under water."""
    from .render import render_board_image

    board = BoardSpec()
    rvec, tvec = _pose(board, tilt_deg)
    air, water = waterline_cameras()
    img_w = render_board_image(water, board, rvec, tvec, IMAGE_SIZE, supersample, seed=seed, **optics)
    if rows_in_air <= 0:
        return img_w
    img_a = render_board_image(air, board, rvec, tvec, IMAGE_SIZE, supersample, seed=seed, **optics)
    y_line = (rows_in_air - 0.5) * board.square  # between two corner rows, on the board
    x_mid = (board.cols - 1) / 2 * board.square
    R = np.asarray(flatport.rotation_from_rvec(rvec))
    uv, ok = _project(air, (np.array([[x_mid, y_line, 0.0]]) @ R.T + tvec))
    if not ok.all():
        raise ValueError("the water line does not project at this tilt_deg")
    row = int(np.clip(np.rint(uv[0, 1]), 0, IMAGE_SIZE[1]))
    return np.concatenate([img_a[:row], img_w[row:]], axis=0)
