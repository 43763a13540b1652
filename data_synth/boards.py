"""Calibration boards: checkerboard inner corners, ChArUco boards, and a JSON-able `BoardSpec`.

Board frame (metres): the board is the plane z = 0, x along a row of corners, y down the columns, z into the
board (away from a camera that sees its printed face), so board-to-camera poses are OpenCV's (rvec, tvec).

Checkerboard: `cols` x `rows` inner corners (OpenCV's pattern_size), the first at the origin, corner (i, j) at
(i * square, j * square, 0), listed row by row with i fastest. The printed squares span [-square, cols * square]
x [-square, rows * square]; square (a, b) (from (a * square, b * square)) is black iff a + b is even, so the
square outside the origin corner is black. When cols + rows is odd (9 x 6) the pattern has no half-turn
symmetry and cv2.findChessboardCorners with pattern_size (cols, rows) returns exactly this order on images
rendered by `data_synth.render`, whatever the board's roll (tests/test_data_synth.py checks it; rolls in 45 deg
steps were checked by hand). When cols + rows is even the board looks the same turned half a turn and the
detector's order depends on the view. (cv2.findChessboardCornersSB returned the reverse order.)

Asymmetric circle grid ("acircles", OpenCV's CALIB_CB_ASYMMETRIC_GRID): `cols` circles per row, `rows` rows;
circle (i, j) at ((2 i + j mod 2) * square, j * square, 0), listed row by row with i fastest (OpenCV's
sample layout), so `square` is the spacing between rows and half the spacing along a row. `marker` is the
circle diameter (default 0.7 * square; at most sqrt(2) * square, when diagonal neighbours touch). The printed
area is [-square, 2 cols * square] x [-square, rows * square], white with black circles. An odd `rows` gives
the grid no half-turn symmetry, so the detector's order does not depend on the view.

ChArUco: `cols` x `rows` squares (cv2.aruco.CharucoBoard's size), the board's outer corner at the origin and
the printed area [0, cols * square] x [0, rows * square]; the corners are cv2's chessboard corners in id order.
"""

import dataclasses

import numpy as np

import flatport
from flatport._typing import Float

__all__ = ["BoardSpec", "CharucoBoard", "charuco_board", "checkerboard_points"]

_KINDS = ("checkerboard", "charuco", "acircles")
ACIRCLES_DIAMETER = 0.7  # default circle diameter, in squares


def checkerboard_points(cols: int = 9, rows: int = 6, square: float = 0.03) -> Float[np.ndarray, "M 3"]:
    """(cols * rows, 3) inner corners in the board frame [m], row by row (x fastest), z = 0."""
    cols, rows = _check_count("cols", cols, 2), _check_count("rows", rows, 2)
    square = _check_length("square", square)
    if not np.isfinite(square * max(cols, rows)):  # (a Python float: inf, no warning)
        raise ValueError(f"square {square!r} m is too large: the board's corners overflow")
    i, j = np.meshgrid(np.arange(cols), np.arange(rows))
    pts = np.stack([i.ravel(), j.ravel(), np.zeros(cols * rows)], axis=-1)
    return pts * square


@dataclasses.dataclass(frozen=True)
class BoardSpec:
    """A calibration board. Lengths in metres.

    kind: "checkerboard" (cols x rows inner corners), "charuco" (cols x rows squares, ArUco markers of side
    `marker` from cv2 dictionary `dictionary`, e.g. "DICT_4X4_50") or "acircles" (asymmetric circle grid of
    cols x rows circles, `marker` their diameter; see the module docstring for the layout).
    """

    kind: str = "checkerboard"
    cols: int = 9
    rows: int = 6
    square: float = 0.03
    marker: float | None = None
    dictionary: str | None = None

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise ValueError(f"kind must be one of {_KINDS}, got {self.kind!r}")
        minimum = 2 if self.kind == "checkerboard" else 3
        object.__setattr__(self, "cols", _check_count("cols", self.cols, minimum))
        object.__setattr__(self, "rows", _check_count("rows", self.rows, minimum))
        object.__setattr__(self, "square", _check_length("square", self.square))
        if self.kind == "charuco":
            if self.marker is None or self.dictionary is None:
                raise ValueError(
                    "a charuco BoardSpec needs marker (side in metres) and dictionary (e.g. 'DICT_4X4_50')"
                )
            marker = _check_length("marker", self.marker)
            if marker >= self.square:
                raise ValueError(f"marker ({marker}) must be smaller than square ({self.square})")
            object.__setattr__(self, "marker", marker)
            object.__setattr__(self, "dictionary", str(self.dictionary))
        elif self.kind == "acircles":
            if self.dictionary is not None:
                raise ValueError("dictionary applies to charuco boards only; leave it None")
            diameter = ACIRCLES_DIAMETER * self.square if self.marker is None else self.marker
            diameter = _check_length("marker (circle diameter)", diameter)
            if diameter >= np.sqrt(2.0) * self.square:
                raise ValueError(
                    f"marker (circle diameter {diameter}) must be below sqrt(2) * square ({self.square}), "
                    "or diagonal neighbours overlap"
                )
            object.__setattr__(self, "marker", diameter)
        elif self.marker is not None or self.dictionary is not None:
            raise ValueError(
                "marker and dictionary apply to charuco and acircles boards only; leave them None"
            )

    @property
    def pattern_size(self):
        """(cols, rows) of inner corners (or circles), as cv2.findChessboardCorners/findCirclesGrid take it."""
        if self.kind in ("checkerboard", "acircles"):
            return (self.cols, self.rows)
        return (self.cols - 1, self.rows - 1)

    def object_points(self) -> Float[np.ndarray, "M 3"]:
        """(M, 3) corner points in the board frame [m] (checkerboard order, or ChArUco id order)."""
        if self.kind == "checkerboard":
            return checkerboard_points(self.cols, self.rows, self.square)
        if self.kind == "acircles":
            i, j = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
            x, y = (2 * i + j % 2).ravel(), j.ravel()
            return np.stack([x, y, np.zeros(x.size)], axis=-1) * self.square
        pts = checkerboard_points(self.cols - 1, self.rows - 1, self.square)
        return pts + np.array([self.square, self.square, 0.0])

    def extent(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1): the printed squares' area in the board frame [m]."""
        s = self.square
        if self.kind == "checkerboard":
            return (-s, -s, self.cols * s, self.rows * s)
        if self.kind == "acircles":
            return (-s, -s, 2 * self.cols * s, self.rows * s)
        return (0.0, 0.0, self.cols * s, self.rows * s)

    def outline_points(self, border_squares: float = 1.0, per_edge: int = 16) -> Float[np.ndarray, "P 3"]:
        """(4 * per_edge, 3) points along the edge of the physical board (printed area plus a white border of
        `border_squares` squares): pass them to `random_board_poses` to keep the whole board in view."""
        x0, y0, x1, y1 = self.extent()
        b = float(border_squares) * self.square
        x0, y0, x1, y1 = x0 - b, y0 - b, x1 + b, y1 + b
        f = np.linspace(0.0, 1.0, int(per_edge), endpoint=False)
        edges = [
            np.stack([x0 + f * (x1 - x0), np.full_like(f, y0)], -1),
            np.stack([np.full_like(f, x1), y0 + f * (y1 - y0)], -1),
            np.stack([x1 - f * (x1 - x0), np.full_like(f, y1)], -1),
            np.stack([np.full_like(f, x0), y1 - f * (y1 - y0)], -1),
        ]
        xy = np.concatenate(edges)
        return np.concatenate([xy, np.zeros((xy.shape[0], 1))], axis=-1)

    def to_dict(self) -> dict:
        """JSON-able dict (round-trips through `from_dict`)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "BoardSpec":
        """Inverse of `to_dict`; unknown keys are an error (they are usually typos)."""
        if not isinstance(data, dict):
            raise ValueError(f"board spec must be a dict, got {type(data).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown board spec keys {unknown}; expected a subset of {sorted(names)}")
        return cls(**data)


@dataclasses.dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board: the adapter's board object, its spec, and its corners (M, 3) [m] with ids (M,)."""

    board: object
    spec: BoardSpec
    corner_points: np.ndarray
    corner_ids: np.ndarray


def charuco_board(
    cols: int = 5, rows: int = 7, square: float = 0.04, marker: float = 0.03, dictionary: str = "DICT_4X4_50"
) -> CharucoBoard:
    """A `CharucoBoard` of cols x rows squares, built by the OpenCV adapter (cv2.aruco)."""
    from flatport import opencv_adapter

    spec = BoardSpec("charuco", cols, rows, square, marker, dictionary)
    board = opencv_adapter.charuco_board(spec.cols, spec.rows, spec.square, spec.marker, spec.dictionary)
    corners = spec.object_points()
    # OpenCV's corners are float32: use the exact ones, after checking that both agree on the layout.
    theirs = opencv_adapter.charuco_corners_3d(board)
    if theirs.shape != corners.shape or np.max(np.abs(theirs - corners)) > 1e-6 * spec.square * spec.cols:
        raise ValueError("cv2.aruco's ChArUco corner layout differs from BoardSpec.object_points()")
    return CharucoBoard(board, spec, corners, np.arange(corners.shape[0]))


def _check_count(name, value, minimum):
    try:
        return flatport.checks.integer(value, name, minimum, 10_000)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}") from None


def _check_length(name, value):
    try:
        return flatport.checks.positive_float(value, name)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite length > 0 in metres, got {value!r}") from None
