"""The triangulation rows of `flatport.advise` (issue 24): what a stereo model does with exact pixels.

`flatport.advise` lives in the core, which does not import this layer; it takes this function as its `stereo`
argument (see flatport/_advise.py's docstring for the choice). Frames: everything in the model rig's left camera
frame, metres; pixels as `triangulate`.
"""

import time
from typing import NamedTuple

import numpy as np

from flatport._typing import ArrayLike, Int, Real, StereoRigLike

from ._lengths import segment_lengths
from ._triangulate import triangulate

# Central differences of the midpoint in the pixels: the midpoint is smooth, and this step leaves the
# truncation error (~h^2) far below the propagated covariance's own digits.
MIDPOINT_STEP_PX = 1e-3


class StereoAdvice(NamedTuple):
    """points (N, 3) [m], covariance (N, 3, 3) [m^2] at sigma_px (refined: the Cramér–Rao bound at the point;
    midpoint: the midpoint's own covariance, propagated to first order), valid (N,), lengths and sigma_lengths
    (M,) [m] of the segments, time_s: one `triangulate` call on time_pairs pairs (median of 3, warm)."""

    points: np.ndarray
    covariance: np.ndarray
    valid: np.ndarray
    lengths: np.ndarray
    sigma_lengths: np.ndarray
    time_s: float


def _midpoint_covariance(rig, uv_l, uv_r, sigma):
    """sigma^2 J J^T, J (N, 3, 4) the midpoint's derivatives in the four pixel coordinates (central differences)."""
    h = MIDPOINT_STEP_PX
    mid = lambda a, b: np.asarray(triangulate(rig, a, b, method="midpoint", reprojection=False).points)  # noqa: E731
    cols = []
    for side in range(2):
        for axis in range(2):
            step = np.zeros(2)
            step[axis] = h
            if side == 0:
                cols.append((mid(uv_l + step, uv_r) - mid(uv_l - step, uv_r)) / (2 * h))
            else:
                cols.append((mid(uv_l, uv_r + step) - mid(uv_l, uv_r - step)) / (2 * h))
    J = np.stack(cols, axis=-1)
    return sigma * sigma * np.einsum("nik,njk->nij", J, J)


def advise_stereo(
    rig: StereoRigLike,
    uv_left: Real[ArrayLike, "N 2"],
    uv_right: Real[ArrayLike, "N 2"],
    segments: Int[ArrayLike, "M 2"],
    *,
    method: str,
    sigma_px: float,
    time_pairs: int,
) -> StereoAdvice:
    """Triangulate exact pixel pairs with a (simplified) stereo model, for `flatport.advise`.

    Args:
        rig: any stereo rig `triangulate` takes (.left, .right, .R, .t).
        uv_left, uv_right: (N, 2) pixels; segments: (M, 2) row indices of point pairs whose lengths are wanted.
        method: "refined" or "midpoint"; sigma_px: pixel noise [px] of the covariance; time_pairs: pairs per timed
            call (the pixels repeated).
    Returns: `StereoAdvice`.
    """
    uv_l = np.ascontiguousarray(uv_left, np.float64)
    uv_r = np.ascontiguousarray(uv_right, np.float64)
    seg = np.asarray(segments)
    if seg.ndim != 2 or seg.shape[1] != 2 or seg.size and not (0 <= seg.min() and seg.max() < len(uv_l)):
        raise ValueError(f"segments must be (M, 2) row indices into the {len(uv_l)} pixels, got {seg.shape}")
    if method not in ("refined", "midpoint"):
        raise ValueError(f"method must be 'refined' or 'midpoint', got {method!r}")
    kw = dict(sigma_px=sigma_px) if method == "refined" else {}
    call = lambda a, b: triangulate(rig, a, b, method=method, **kw)  # noqa: E731
    # The pixels repeated to time_pairs rows: the first call is both the evaluation (its first rows) and the
    # warm-up of the timed calls, on one compiled shape.
    n = max(int(time_pairs), len(uv_l))
    big_l, big_r = (np.ascontiguousarray(np.resize(a, (n, 2))) for a in (uv_l, uv_r))
    out = call(big_l, big_r)
    X, ok = np.asarray(out.points)[: len(uv_l)], np.asarray(out.valid)[: len(uv_l)]
    if method == "refined":
        cov = np.asarray(out.covariance)[: len(uv_l)]
    else:
        cov = _midpoint_covariance(rig, uv_l, uv_r, sigma_px)
    cov = np.where(ok[:, None, None], cov, np.nan)
    L, sL, _ = segment_lengths(X[seg[:, 0]], X[seg[:, 1]], cov[seg[:, 0]], cov[seg[:, 1]])
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        call(big_l, big_r)
        times.append(time.perf_counter() - t0)
    return StereoAdvice(X, cov, ok, L, sL, float(np.median(times)))
