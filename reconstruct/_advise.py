"""The triangulation rows of `flatport.advise` (issue 24): what a stereo model does with exact pixels.

`flatport.advise` lives in the core, which imports nothing above it. This layer plugs its triangulation in:
importing `flatport.reconstruct` registers `advise_stereo` as advise's default `stereo`
(`flatport.register_advise_stereo`; see flatport/_advise.py's docstring). Frames: everything in the model
rig's left camera frame, metres; pixels as `triangulate`.

No compilation for the rows' numbers. The two triangulations of `triangulate` are evaluated on the pixels
through the cameras' public numpy calls (`backproject_with_mask`, `project`: the native kernels for a
single-interface port), so a new user's first `flatport advise` does not wait for the triangulation kernels
(their XLA compilation is ~6-15 s of CPU each on a 2-core VM, more than advise's 5 s target on its own):
  * midpoint: the common normal (`_rays._common_normal`, the triangulation's own) of the back-projected water
    rays (the normalised form `_midpoint_rays`, which the tests hold the fast midpoint to), its covariance
    propagated to first order by central differences in the four pixel coordinates;
  * refined: from that midpoint, flatport.advise's chord iterations (Gauss-Newton with the exact model's pixel
    Jacobian by central differences of the projections), the covariance sigma^2 (J^T J)^-1 at the point.
tests/test_advise.py holds both to `triangulate`'s own results on the same pixels.

Times. With timed=True (advise's time_triangulation=True) each row's time is `triangulate` itself on
time_pairs pairs (the pixels repeated), warm (its first call, which compiles, is not timed), the median of
TIME_ROUNDS; without, NaN.
"""

import time
from typing import NamedTuple

import numpy as np

import flatport
from flatport._advise import _model_point, _pieces, _pixel_jacobian
from flatport._typing import ArrayLike, Int, Real, StereoRigLike

from ._lengths import segment_lengths
from ._rays import _common_normal
from ._triangulate import triangulate

# Central differences of the midpoint in the pixels: the midpoint is smooth, and this step leaves the
# truncation error (~h^2) far below the propagated covariance's own digits.
MIDPOINT_STEP_PX = 1e-3
TIME_ROUNDS = 3


class StereoAdvice(NamedTuple):
    """points (N, 3) [m], covariance (N, 3, 3) [m^2] at sigma_px (refined: the Cramér–Rao bound at the point;
    midpoint: the midpoint's own covariance, propagated to first order), valid (N,), lengths and sigma_lengths
    (M,) [m] of the segments, time_s: one `triangulate` call on time_pairs pairs (median of 3, warm; NaN when
    not timed)."""

    points: np.ndarray
    covariance: np.ndarray
    valid: np.ndarray
    lengths: np.ndarray
    sigma_lengths: np.ndarray
    time_s: float


_common_normal_jit = flatport.jit(_common_normal)


def _water_rays(cam, uv, rows):
    """Origins and unit directions in water (N, 3) of the pixels through the camera's public back-projection
    (numpy in and out: the native kernel for one interface; pieces of `rows` pixels, advise's shape, for the
    JAX kernel of a layered port), zero rows where invalid, and valid (N,)."""
    o, d, ok = _pieces(cam.backproject_with_mask, uv, rows)
    ok = ok & np.all(np.isfinite(o), axis=1) & np.all(np.isfinite(d), axis=1)
    return np.where(ok[:, None], o, 0.0), np.where(ok[:, None], d, 0.0), ok


def _midpoints(rig, uv_l, uv_r, rows):
    """Common-normal midpoints (N, 3) of the pixel pairs' water rays (left frame; NaN rows where invalid) and
    valid (N,): `_rays._midpoint_rays`' steps, the rays from the public back-projection. Every compiled call
    on pieces of `rows` rows (advise's time_points): the common normal is one small program (closed form)."""
    if len(uv_l) == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    R, t = (np.asarray(a, np.float64) for a in (rig.R, rig.t))
    o1, d1, ok1 = _water_rays(rig.left, uv_l, rows)
    o2, d2, ok2 = _water_rays(rig.right, uv_r, rows)
    o2, d2 = (o2 - t) @ R, d2 @ R  # right rays into the left frame: x_left = R^T (x_right - t)

    def common_normal(rays):  # (rows, 12): o1, d1, o2, d2
        mid, _, _, _, good = _common_normal_jit(
            *(tuple(rays[:, 3 * k + i] for i in range(3)) for k in range(4))
        )
        return np.stack([np.asarray(c) for c in mid], axis=-1), good

    X, ok = _pieces(common_normal, np.concatenate([o1, d1, o2, d2], axis=1), rows)
    ok = ok & ok1 & ok2
    return np.where(ok[:, None], X, np.nan), ok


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


def _refined(rig, uv_l, uv_r, sigma, rows):
    """The maximum-likelihood points from the midpoints: flatport.advise's chord iterations (`_model_point`,
    Gauss-Newton with the exact model's pixel Jacobian at the start, by central differences of the public
    projections), and sigma^2 (J^T J)^-1 with J at the point. (X (N, 3), covariance (N, 3, 3), valid (N,))."""
    R, t = (np.asarray(a, np.float64) for a in (rig.R, rig.t))
    cams = (rig.left, rig.right)
    X0, ok = _midpoints(rig, uv_l, uv_r, rows)
    X0 = np.where(ok[:, None], X0, 1.0)  # any point that projects; those rows stay invalid
    uv = np.concatenate([uv_l, uv_r], axis=1)
    X = _model_point(cams, X0, uv, _pixel_jacobian(cams, R, t, X0, rows), R, t, rows)
    ok = ok & np.all(np.isfinite(X), axis=1)
    X = np.where(ok[:, None], X, 1.0)
    J = _pixel_jacobian(cams, R, t, X, rows)
    H = np.einsum("nki,nkj->nij", J, J)
    ok = ok & np.all(np.isfinite(H), axis=(1, 2))
    H = np.where(ok[:, None, None], H, np.eye(3))
    cov = sigma * sigma * np.linalg.inv(H)
    return np.where(ok[:, None], X, np.nan), cov, ok


def advise_stereo(
    rig: StereoRigLike,
    uv_left: Real[ArrayLike, "N 2"],
    uv_right: Real[ArrayLike, "N 2"],
    segments: Int[ArrayLike, "M 2"],
    *,
    method: str,
    sigma_px: float,
    time_pairs: int,
    timed: bool = True,
) -> StereoAdvice:
    """Triangulate exact pixel pairs with a (simplified) stereo model, for `flatport.advise` (see the module
    docstring: the numbers need no compilation; the time is `triangulate`'s).

    Args:
        rig: any stereo rig `triangulate` takes (.left, .right, .R, .t).
        uv_left, uv_right: (N, 2) pixels; segments: (M, 2) row indices of point pairs whose lengths are wanted.
        method: "refined" or "midpoint"; sigma_px: pixel noise [px] of the covariance; time_pairs: pairs per timed
            `triangulate` call (the pixels repeated), and rows of the projections' calls (advise's time_points:
            its shapes); timed: False leaves the time NaN (and `triangulate` uncompiled).
    Returns: `StereoAdvice`.
    """
    uv_l = np.ascontiguousarray(uv_left, np.float64)
    uv_r = np.ascontiguousarray(uv_right, np.float64)
    seg = np.asarray(segments)
    if seg.ndim != 2 or seg.shape[1] != 2 or seg.size and not (0 <= seg.min() and seg.max() < len(uv_l)):
        raise ValueError(f"segments must be (M, 2) row indices into the {len(uv_l)} pixels, got {seg.shape}")
    if method not in ("refined", "midpoint"):
        raise ValueError(f"method must be 'refined' or 'midpoint', got {method!r}")
    sigma = flatport.checks.positive_float(sigma_px, "sigma_px", "pixels")
    rows = flatport.checks.integer(time_pairs, "time_pairs", 1, 1 << 24, "pairs per timed call")
    n = len(uv_l)
    if method == "refined":
        X, cov, ok = _refined(rig, uv_l, uv_r, sigma, rows)
    else:  # the points and the 8 stepped copies in one pass
        sl, sr = _stepped(uv_l, uv_r)
        X_all, ok_all = _midpoints(rig, np.concatenate([uv_l, sl]), np.concatenate([uv_r, sr]), rows)
        X, ok = X_all[:n], ok_all[:n]
        cov = _midpoint_covariance(X_all[n:], n, sigma)
    cov = np.where(ok[:, None, None], cov, np.nan)
    L, sL, _ = segment_lengths(X[seg[:, 0]], X[seg[:, 1]], cov[seg[:, 0]], cov[seg[:, 1]])
    return StereoAdvice(
        X, cov, ok, L, sL, _time(rig, uv_l, uv_r, method, sigma, rows) if timed else float("nan")
    )


def _time(rig, uv_l, uv_r, method, sigma, rows):
    """`triangulate(rig, ..., method)` on `rows` pairs (the pixels repeated): the median of TIME_ROUNDS after
    a first call (compilation is not the call's cost) [s]."""
    if not len(uv_l):
        return float("nan")
    kw = dict(sigma_px=sigma) if method == "refined" else {}
    big_l, big_r = (np.ascontiguousarray(np.resize(a, (rows, 2))) for a in (uv_l, uv_r))
    triangulate(rig, big_l, big_r, method=method, **kw)
    times = []
    for _ in range(TIME_ROUNDS):
        t0 = time.perf_counter()
        triangulate(rig, big_l, big_r, method=method, **kw)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


flatport.register_advise_stereo(advise_stereo)
