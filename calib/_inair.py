"""In-air intrinsics: a thin wrapper over cv2.calibrateCamera (through flatport.opencv_adapter), from
corners or from images of a chessboard."""

from collections.abc import Callable, Iterable, Sequence

import numpy as np

import flatport
from flatport._typing import ArrayLike, UInt8, ViewPixels, ViewPoints

from ._problem import check_views


def calibrate_in_air(
    object_points: ViewPoints,
    image_points: ViewPixels,
    image_size: tuple[int, int],
    flags: int = 0,
    n_dist: int | None = None,
) -> dict:
    """Pinhole + distortion calibration in air (no port) from views of a known target.

    Args: object_points, image_points: lists of (M_i, 3) / (M_i, 2) per view; image_size: (width, height) px;
    flags: cv2.calibrateCamera flags (through the adapter); n_dist: distortion model by its number of
    coefficients (0, 4, 5, 8, 12, 14; None: OpenCV's default 5 unless `flags` say otherwise).
    Returns: dict(rms [px], K (3, 3), dist (n,), rvecs (V, 3), tvecs (V, 3), per_view_rms (V,) [px]).
    """
    from flatport import opencv_adapter

    objs, imgs = check_views(object_points, image_points)
    size = tuple(int(v) for v in image_size)
    if len(size) != 2 or min(size) <= 0:
        raise ValueError(f"image_size must be (width, height) in pixels, got {image_size!r}")
    if n_dist is not None:
        flags = int(flags) | opencv_adapter.calibration_flags(n_dist)
    out = opencv_adapter.calibrate_camera(objs, imgs, size, flags=flags)
    keep = 5 if n_dist is None else int(n_dist)
    if n_dist is None and out["dist"].size > 5 and np.any(out["dist"][5:] != 0):
        keep = out["dist"].size  # flags asked for a longer model
    out["dist"] = out["dist"][:keep]
    per_view = []
    for o, p, r, t in zip(objs, imgs, out["rvecs"], out["tvecs"], strict=True):
        uv = opencv_adapter.project_points(o, r, t, out["K"], out["dist"])
        per_view.append(float(np.sqrt(np.mean(np.sum((uv - p) ** 2, axis=1)))))
    out["per_view_rms"] = np.asarray(per_view)
    return out


def detect_chessboard(
    images: Iterable[UInt8[ArrayLike, "H W"]],
    pattern_size: tuple[int, int],
    square: float,
    names: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray], list[str], list[str]]:
    """Detect inner chessboard corners (sub-pixel) in 8-bit grey images.

    Args: images: iterable of (H, W) uint8 arrays; pattern_size: (cols, rows) inner corners; square [m].
    Returns: (object_points list, image_points list, used names, skipped names). Views where the board is
    not found are skipped and listed.
    """
    from flatport import opencv_adapter

    cols, rows = opencv_adapter.pattern_size_arg(pattern_size)
    square = flatport.checks.positive_float(square, "square", "the board's square size in metres")
    if not np.isfinite(square * max(cols, rows)):
        raise ValueError(f"square {square!r} m is too large: the board's corners overflow")
    if isinstance(images, np.ndarray) and images.ndim == 2:
        raise ValueError("images must be a sequence of (H, W) uint8 images, got one image; wrap it in a list")
    images = list(images)
    if names is not None and len(names) != len(images):
        raise ValueError(f"names has {len(names)} entries for {len(images)} images")
    j, i = np.mgrid[0:rows, 0:cols]
    board = np.stack([i.ravel() * square, j.ravel() * square, np.zeros(i.size)], axis=1)
    objs, imgs, used, skipped = [], [], [], []
    for k, img in enumerate(images):
        name = names[k] if names is not None else str(k)
        corners = opencv_adapter.find_chessboard_corners(img, (cols, rows))
        if corners is None:
            skipped.append(name)
        else:
            objs.append(board.copy())
            imgs.append(corners)
            used.append(name)
        if progress:
            progress(f"detect {k + 1}: {name}: {'found' if corners is not None else 'NOT found, skipped'}")
    return objs, imgs, used, skipped
