"""Target detection in images, one `ViewDetection` per view: found or not, the corners, and why not.

Boards (any object with a `BoardSpec`'s fields: kind, cols, rows, square, marker, dictionary, pattern_size,
object_points(); e.g. `flatport.data_synth.BoardSpec`):
- "checkerboard": cv2.findChessboardCorners + cornerSubPix, and where it finds nothing the sector-based
  detector (cv2.findChessboardCornersSB, its order turned to the board's); every inner corner must be seen,
  unless `partial`: then the largest grid the sector-based detector finds (at least 3 x 3 corners) is used. Its
  place on the board is not known, so its corners are given the board's points of a grid of that size at the
  origin (rows and columns swapped if it only fits so): for a planar board that is the true layout moved in
  its plane (turned, shifted, or mirrored, which is a half turn out of the plane), which one camera's board
  pose takes up. So partial grids are for one camera's calibration, not for views that several cameras share.
- "acircles": asymmetric circle grid, cv2.findCirclesGrid (blob centroids); every circle must be seen.
- "charuco": ChArUco corners by id, so a partly hidden or cropped board still gives a view: its object points
  are the board's corners of those ids.
A view counts as found with at least `min_corners` corners that span the board's plane in two directions
(corners on one line give no pose), and whose pixels fit one smooth mapping of the board's plane: a homography
and a cubic in the board's coordinates, within max(SMOOTH_MAX_PX, SMOOTH_MAX_SPACING x the corner spacing in
pixels) RMS. Perspective, lens distortion and refraction at one flat port are smooth (noiseless, measured:
<= 0.03 px on `data_synth.typical_scene`'s views, <= 0.22 px for `data_synth.waterline`'s board under water
tilted by 50 degrees); a grid that crosses a refraction boundary, such as a tank's water line, has a kink where
the magnification jumps (9.5-11 px on `data_synth.waterline` grids) and is refused with that reason.
roi: (x, y, w, h) [px], the region of every image that is searched (corners in full-image pixels).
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
SMOOTH_MAX_PX = 1.0
SMOOTH_MAX_SPACING = 0.02
_PARTIAL_MIN = (3, 3)  # the least grid of corners a partial board gives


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


def check_roi(roi):
    """(x, y, w, h) as ints, x, y >= 0 and w, h >= 16 (None: None); ValueError naming the form otherwise."""
    if roi is None:
        return None
    try:
        x, y, w, h = (int(v) for v in roi)
        ok = all(int(v) == float(v) for v in roi)
    except (TypeError, ValueError):
        ok = False
    if not ok or x < 0 or y < 0 or w < 16 or h < 16:
        raise ValueError(
            f"roi must be (x, y, w, h): four whole pixels, x, y >= 0, w, h >= 16 (e.g. 0,0,640,360); got {roi!r}"
        )
    return x, y, w, h


def smooth_residual_px(board_xy, uv):
    """RMS [px] (per coordinate, over the degrees of freedom left) of `uv` (M, 2) about the best mapping of the
    board's plane `board_xy` (M, 2) that is a homography followed by a cubic in the board's coordinates (a
    quadratic below 20 points, NaN below 12: too few to tell; in a direction with n distinct board values,
    powers up to n - 2)."""
    xy = np.asarray(board_xy, np.float64)
    uv = np.asarray(uv, np.float64)
    deg = 3 if len(xy) >= 20 else 2
    if len(xy) < 12:
        return float("nan")
    x = xy - xy.mean(axis=0)
    x = x / max(np.abs(x).max(), 1e-300)
    centre = uv.mean(axis=0)
    scale = max(np.abs(uv - centre).max(), 1e-300)
    u = (uv - centre) / scale
    one, zero = np.ones(len(x)), np.zeros(len(x))
    a = np.stack(
        [x[:, 0], x[:, 1], one, zero, zero, zero, -u[:, 0] * x[:, 0], -u[:, 0] * x[:, 1], -u[:, 0]], 1
    )
    b = np.stack(
        [zero, zero, zero, x[:, 0], x[:, 1], one, -u[:, 1] * x[:, 0], -u[:, 1] * x[:, 1], -u[:, 1]], 1
    )
    H = np.linalg.svd(np.concatenate([a, b]))[2][-1].reshape(3, 3)  # the DLT homography
    p = np.column_stack([x, one]) @ H.T
    e = u - p[:, :2] / p[:, 2:]
    # along a direction with n distinct board values, powers up to n - 2 only: a cubic through 3 rows would
    # fit any kink between them
    nx, ny = (len(np.unique(np.round(xy[:, k] / 1e-9))) for k in (0, 1))
    powers = [
        (i, j) for i in range(min(deg, nx - 2) + 1) for j in range(min(deg, ny - 2) + 1) if i + j <= deg
    ]
    B = np.stack([x[:, 0] ** i * x[:, 1] ** j for i, j in powers], axis=1)
    coef, *_ = np.linalg.lstsq(B, e, rcond=None)
    r = (e - B @ coef) * scale
    dof = max(2 * len(x) - 2 * B.shape[1] - 8, 1)
    return float(np.sqrt(np.sum(r**2) / dof))


def _spacing_px(board_xy, uv):
    """Median pixel distance between corners that are neighbours on the board."""
    d = np.linalg.norm(board_xy[:, None] - board_xy[None], axis=-1)
    step = np.min(np.where(np.eye(len(d), dtype=bool), np.inf, d))
    near = np.abs(d - step) <= 1e-9 * step
    return float(np.median(np.linalg.norm(uv[:, None] - uv[None], axis=-1)[near]))


def not_smooth(board_xy, uv):
    """The reason a grid's pixels do not fit one smooth mapping of the board's plane, "" if they do (or there
    are too few corners to tell)."""
    res = smooth_residual_px(board_xy, uv)
    if not np.isfinite(res):
        return ""
    spacing = _spacing_px(np.asarray(board_xy, np.float64), np.asarray(uv, np.float64))
    limit = max(SMOOTH_MAX_PX, SMOOTH_MAX_SPACING * spacing)
    if res <= limit:
        return ""
    return (
        f"the {len(uv)} corners do not fit one smooth mapping of the board ({res:.2f} px RMS about a homography "
        f"and a cubic, limit {limit:.2f} px at a {spacing:.0f} px spacing): the grid crosses a refraction "
        "boundary (e.g. a tank's water line); keep the board on one side of it, or search a region (roi) there"
    )


class _Detector:
    """Holds the board's points and (for ChArUco) the adapter's board object, built once per board."""

    def __init__(self, board, min_corners, partial=False, roi=None):
        from flatport import opencv_adapter

        self.adapter = opencv_adapter
        self.board = board
        self.kind = _check_board(board)
        self.points = np.asarray(board.object_points(), np.float64)
        self.min_corners = int(min_corners)
        self.partial = bool(partial)
        self.roi = check_roi(roi)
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

    def _chessboard(self, gray):
        """(uv, ids (None: the board's order), note) of a chessboard, or (None, None, "")."""
        ps = self.board.pattern_size
        uv = self.adapter.find_chessboard_corners(gray, ps)
        if uv is not None:
            return uv, None, ""
        got = self.adapter.find_chessboard_corners_sb(gray, ps)
        if got is not None:  # the sector-based detector lists the corners in the reverse order
            return got[0][::-1], None, "sector-based detector"
        if not self.partial:
            return None, None, ""
        got = self.adapter.find_chessboard_corners_sb(gray, _PARTIAL_MIN, larger=True)
        if got is None:
            return None, None, ""
        uv, (c, r) = got
        cols, rows = ps
        i, j = np.meshgrid(np.arange(c), np.arange(r))
        if c <= cols and r <= rows:
            ids = j.ravel() * cols + i.ravel()
        elif c <= rows and r <= cols:  # the grid fits the board turned: rows and columns swapped
            ids = i.ravel() * cols + j.ravel()
        else:
            return None, None, f"a {c}x{r} grid, larger than the board's {cols}x{rows}"
        return uv, ids, f"sector-based detector, a {c}x{r} grid at an unknown place on the board"

    def __call__(self, gray, name):
        size = (int(gray.shape[1]), int(gray.shape[0]))
        offset = np.zeros(2)
        if self.roi is not None:
            x, y, w, h = self.roi
            if x + w > size[0] or y + h > size[1]:
                why = f"roi {x},{y},{w},{h} is not inside the {size[0]}x{size[1]} image"
                return ViewDetection(name, False, why, image_size=size)
            gray, offset = gray[y : y + h, x : x + w], np.array([x, y], np.float64)
        ids, how = None, ""
        if self.kind == "checkerboard":
            uv, ids, how = self._chessboard(gray)
            if uv is None and how:
                return ViewDetection(name, False, how, image_size=size)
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
        uv = np.asarray(uv, np.float64) + offset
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
        kink = not_smooth(obj[:, :2], uv)
        if kink:
            return ViewDetection(name, False, kink, image_size=size)
        note = f"partial: {len(ids)} of {len(self.points)} corners" if len(ids) < len(self.points) else ""
        note = "; ".join(n for n in (note, how) if n)
        return ViewDetection(name, True, "", obj, uv, np.asarray(ids), size, note)


def _gray(image, name):
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"{name} must be an 8-bit grey (H, W) uint8 array, got {img.shape} {img.dtype}")
    return img


def detect_board(
    gray_image: UInt8[ArrayLike, "H W"],
    board: BoardLike,
    name: str = "",
    min_corners: int = MIN_CORNERS,
    *,
    partial: bool = False,
    roi: tuple[int, int, int, int] | None = None,
) -> ViewDetection:
    """Detect `board` in one 8-bit grey image (H, W); returns a `ViewDetection`. partial: a chessboard partly
    out of view gives the grid in view (for one camera only: see the module docstring); roi: (x, y, w, h)
    [px], the region searched."""
    return _Detector(board, min_corners, partial, roi)(_gray(gray_image, "gray_image"), name)


def detect_views(
    images: Iterable[UInt8[ArrayLike, "H W"] | Callable[[], UInt8[ArrayLike, "H W"]]],
    board: BoardLike,
    names: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
    min_corners: int = MIN_CORNERS,
    *,
    partial: bool = False,
    roi: tuple[int, int, int, int] | None = None,
) -> list[ViewDetection]:
    """Detect `board` in each of `images` (iterable of 8-bit grey (H, W) arrays, or callables returning one,
    so that a folder is read one image at a time). Returns a list of `ViewDetection`, one per image. partial,
    roi: as `detect_board`'s.

    The images are read and searched on one thread per core (OpenCV releases the GIL in both), each thread
    with its own detector; results and progress lines keep the images' order."""
    _Detector(
        board, min_corners, partial, roi
    )  # a board or roi that cannot be used: refused before any image
    images = list(images)
    local = threading.local()

    def one(k):
        det = getattr(local, "detector", None)
        if det is None:
            det = local.detector = _Detector(board, min_corners, partial, roi)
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
