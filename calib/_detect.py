"""Target detection in images, one `ViewDetection` per view: found or not, the corners, and why not.

Boards (any object with a `BoardSpec`'s fields: kind, cols, rows, square, marker, dictionary, pattern_size,
object_points(); e.g. `flatport.data_synth.BoardSpec`):
- "checkerboard": cv2.findChessboardCorners + cornerSubPix; every inner corner must be seen.
- "acircles": asymmetric circle grid, cv2.findCirclesGrid (blob centroids); every circle must be seen.
- "charuco": ChArUco corners by id, so a partly hidden or cropped board still gives a view: its object points
  are the board's corners of those ids.
A view counts as found with at least `min_corners` corners that span the board's plane in two directions
(corners on one line give no pose).
"""

import dataclasses
import os
import threading
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from flatport._typing import ArrayLike, BoardLike, UInt8

from ._problem import MIN_CORNERS

_KINDS = ("checkerboard", "acircles", "charuco")


@dataclasses.dataclass(frozen=True)
class ViewDetection:
    """One view's detection. object_points (M, 3) [m] (board frame), image_points (M, 2) [px], ids (M,) (row
    indices into the board's object_points()); empty when not found. reason: why it was not found ("" if it
    was); note: e.g. "partial: 20 of 24 corners". image_size: (W, H) or None if the image was not read."""

    name: str
    found: bool
    reason: str = ""
    object_points: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    image_points: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    ids: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64), repr=False)
    image_size: tuple | None = None
    note: str = ""

    @property
    def n_corners(self):
        return int(len(self.ids))

    def to_dict(self) -> dict:
        """JSON-able summary (no point arrays): name, found, corners, reason, note, image_size."""
        return dict(
            name=self.name,
            found=bool(self.found),
            corners=self.n_corners,
            reason=self.reason,
            note=self.note,
            image_size=None if self.image_size is None else [int(v) for v in self.image_size],
        )


def _check_board(board):
    kind = getattr(board, "kind", None)
    if kind not in _KINDS:
        raise ValueError(f"board.kind must be one of {_KINDS}, got {kind!r}")
    return kind


def _spans_plane(obj):
    c = obj - obj.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    return len(s) >= 2 and s[1] > 1e-6 * max(s[0], 1e-300)


class _Detector:
    """Holds the board's points and (for ChArUco) the adapter's board object, built once per board."""

    def __init__(self, board, min_corners):
        from flatport import opencv_adapter

        self.adapter = opencv_adapter
        self.board = board
        self.kind = _check_board(board)
        self.points = np.asarray(board.object_points(), np.float64)
        self.min_corners = int(min_corners)
        self.cv_board = None
        if self.kind == "charuco":
            self.cv_board = opencv_adapter.charuco_board(
                board.cols, board.rows, board.square, board.marker, board.dictionary
            )

    def what(self):
        b = self.board
        if self.kind == "checkerboard":
            return f"chessboard of {b.cols}x{b.rows} inner corners"
        if self.kind == "acircles":
            return f"asymmetric circle grid of {b.cols}x{b.rows} circles"
        return f"ChArUco board of {b.cols}x{b.rows} squares ({b.dictionary})"

    def __call__(self, gray, name):
        size = (int(gray.shape[1]), int(gray.shape[0]))
        ids = None
        if self.kind == "checkerboard":
            uv = self.adapter.find_chessboard_corners(gray, self.board.pattern_size)
        elif self.kind == "acircles":
            uv = self.adapter.find_circles_grid(gray, self.board.pattern_size, asymmetric=True)
        else:
            got = self.adapter.detect_charuco(gray, self.cv_board)
            uv = None if got is None else got[1]
            ids = None if got is None else got[0]
        if uv is None:
            hint = (
                "no ChArUco corners found (are the dictionary and the square count right?)"
                if self.kind == "charuco"
                else f"{self.what()} not found (every corner must be in view and sharp; a partly hidden board "
                "needs ChArUco)"
            )
            return ViewDetection(name, False, hint, image_size=size)
        ids = np.arange(len(self.points)) if ids is None else ids
        if np.any(ids < 0) or np.any(ids >= len(self.points)):
            return ViewDetection(
                name, False, f"corner ids outside the board's 0..{len(self.points) - 1}", image_size=size
            )
        obj = self.points[ids]
        if len(ids) < self.min_corners:
            why = f"only {len(ids)} corners found, at least {self.min_corners} are needed"
            return ViewDetection(name, False, why, image_size=size)
        if not _spans_plane(obj):
            return ViewDetection(
                name, False, f"the {len(ids)} corners found lie on one line", image_size=size
            )
        note = f"partial: {len(ids)} of {len(self.points)} corners" if len(ids) < len(self.points) else ""
        return ViewDetection(name, True, "", obj, np.asarray(uv, np.float64), np.asarray(ids), size, note)


def _gray(image, name):
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"{name} must be an 8-bit grey (H, W) uint8 array, got {img.shape} {img.dtype}")
    return img


def detect_board(
    gray_image: UInt8[ArrayLike, "H W"], board: BoardLike, name: str = "", min_corners: int = MIN_CORNERS
) -> ViewDetection:
    """Detect `board` in one 8-bit grey image (H, W); returns a `ViewDetection`."""
    return _Detector(board, min_corners)(_gray(gray_image, "gray_image"), name)


def detect_views(
    images: Iterable[UInt8[ArrayLike, "H W"] | Callable[[], UInt8[ArrayLike, "H W"]]],
    board: BoardLike,
    names: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
    min_corners: int = MIN_CORNERS,
) -> list[ViewDetection]:
    """Detect `board` in each of `images` (iterable of 8-bit grey (H, W) arrays, or callables returning one,
    so that a folder is read one image at a time). Returns a list of `ViewDetection`, one per image.

    The images are read and searched on one thread per core (OpenCV releases the GIL in both), each thread
    with its own detector; results and progress lines keep the images' order."""
    _Detector(board, min_corners)  # a board that cannot be detected is refused before any image is read
    images = list(images)
    local = threading.local()

    def one(k):
        det = getattr(local, "detector", None)
        if det is None:
            det = local.detector = _Detector(board, min_corners)
        img = images[k]() if callable(images[k]) else images[k]
        return det(_gray(img, f"images[{k}]"), names[k] if names is not None else str(k))

    out = []
    with ThreadPoolExecutor(max_workers=max(1, min(len(images), os.cpu_count() or 1))) as pool:
        for k, d in enumerate(pool.map(one, range(len(images)))):
            out.append(d)
            if progress:
                state = f"found {d.n_corners} corners" + (f" ({d.note})" if d.note else "")
                progress(f"detect {k + 1}: {d.name}: {state if d.found else 'NOT used: ' + d.reason}")
    return out
