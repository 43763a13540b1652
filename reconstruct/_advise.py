"""The triangulation rows of `flatport.advise` (issue 24): what a stereo model does with exact pixels.

`flatport.advise` lives in the core, which imports nothing above it. This layer plugs its triangulation in:
importing `flatport.reconstruct` registers `advise_stereo` as advise's default `stereo`
(`flatport.register_advise_stereo`; see flatport/_advise.py's docstring). Frames: everything in the model
rig's left camera frame, metres; pixels as `triangulate`.

Compilations. Every `triangulate` call here runs on exactly `time_pairs` rows (the pixels, or pieces of them,
repeated to that length), the shape of the timed calls: one compiled program per method, whatever the number
of points, and the evaluation's first call is also the timed calls' warm-up.
"""

import time
from typing import NamedTuple

import numpy as np

import flatport
from flatport._typing import ArrayLike, Int, Real, StereoRigLike

from ._lengths import segment_lengths
from ._triangulate import triangulate

# Central differences of the midpoint in the pixels: the midpoint is smooth, and this step leaves the
# truncation error (~h^2) far below the propagated covariance's own digits.
MIDPOINT_STEP_PX = 1e-3
TIME_ROUNDS = 3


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


def _in_pieces(call, uv_l, uv_r, rows):
    """call(a, b) on `rows`-row pieces of (uv_l, uv_r) (the last one filled up by repeating its rows): one
    compiled shape. Returns the points (N, 3), valid (N,) and covariances (N, 3, 3) or None, for the N rows."""
    n = len(uv_l)
    pts, ok, cov = [], [], []
    for lo in range(0, n, rows):
        m = min(rows, n - lo)
        a, b = (np.ascontiguousarray(np.resize(x[lo : lo + m], (rows, 2))) for x in (uv_l, uv_r))
        out = call(a, b)
        pts.append(np.asarray(out.points)[:m])
        ok.append(np.asarray(out.valid)[:m])
        if out.covariance is not None:
            cov.append(np.asarray(out.covariance)[:m])
    return np.concatenate(pts), np.concatenate(ok), (np.concatenate(cov) if cov else None)


def _midpoint_covariance(X_steps, n, sigma):
    """sigma^2 J J^T, J (N, 3, 4) the midpoint's derivatives in the four pixel coordinates, from the midpoints
    X_steps (8 N, 3) of the pixels stepped by +-MIDPOINT_STEP_PX in each coordinate (central differences)."""
    h = MIDPOINT_STEP_PX
    steps = X_steps.reshape(4, 2, n, 3)  # coordinate, sign (+, -), point
    J = np.stack([(steps[k, 0] - steps[k, 1]) / (2 * h) for k in range(4)], axis=-1)
    return sigma * sigma * np.einsum("nik,njk->nij", J, J)


def _stepped(uv_l, uv_r):
    """The pixel pairs stepped by +-MIDPOINT_STEP_PX in each of the four coordinates: (8 N, 2) twice."""
    ls, rs = [], []
    for side in range(2):
        for axis in range(2):
            for sign in (1.0, -1.0):
                step = np.zeros(2)
                step[axis] = sign * MIDPOINT_STEP_PX
                ls.append(uv_l + step if side == 0 else uv_l)
                rs.append(uv_r + step if side == 1 else uv_r)
    return np.concatenate(ls), np.concatenate(rs)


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
            call (the pixels repeated), and rows of every call.
    Returns: `StereoAdvice`.
    """
    uv_l = np.ascontiguousarray(uv_left, np.float64)
    uv_r = np.ascontiguousarray(uv_right, np.float64)
    seg = np.asarray(segments)
    if seg.ndim != 2 or seg.shape[1] != 2 or seg.size and not (0 <= seg.min() and seg.max() < len(uv_l)):
        raise ValueError(f"segments must be (M, 2) row indices into the {len(uv_l)} pixels, got {seg.shape}")
    if method not in ("refined", "midpoint"):
        raise ValueError(f"method must be 'refined' or 'midpoint', got {method!r}")
    rows = flatport.checks.integer(time_pairs, "time_pairs", 1, 1 << 24, "pairs per timed call")
    kw = dict(sigma_px=sigma_px) if method == "refined" else {}
    call = lambda a, b: triangulate(rig, a, b, method=method, **kw)  # noqa: E731
    n = len(uv_l)
    if method == "refined":
        X, ok, cov = _in_pieces(call, uv_l, uv_r, rows)
    else:  # the points and the 8 stepped copies in one pass of pieces
        sl, sr = _stepped(uv_l, uv_r)
        X_all, ok_all, _ = _in_pieces(call, np.concatenate([uv_l, sl]), np.concatenate([uv_r, sr]), rows)
        X, ok = X_all[:n], ok_all[:n]
        cov = _midpoint_covariance(X_all[n:], n, sigma_px)
    cov = np.where(ok[:, None, None], cov, np.nan)
    L, sL, _ = segment_lengths(X[seg[:, 0]], X[seg[:, 1]], cov[seg[:, 0]], cov[seg[:, 1]])
    big_l, big_r = (np.ascontiguousarray(np.resize(a, (rows, 2))) for a in (uv_l, uv_r))
    times = []
    for _ in range(TIME_ROUNDS):
        t0 = time.perf_counter()
        call(big_l, big_r)
        times.append(time.perf_counter() - t0)
    return StereoAdvice(X, cov, ok, L, sL, float(np.median(times)))


flatport.register_advise_stereo(advise_stereo)
