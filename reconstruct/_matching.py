"""Sparse matching through flat ports: OpenCV features, the ratio test, the refractive epipolar test, and
refined triangulation with covariance.

The pinhole practice tests putative matches against an epipolar line (a fundamental matrix found by RANSAC).
Behind flat ports the locus is a curve (`epipolar_curve`), so the test here is the distance of the right
keypoint from the left keypoint's exact curve over the depth range: a match is kept when that distance is
within k sigma sqrt(2) (sigma: the keypoints' localisation noise in each image; both move the pair across the
curve). The rig's calibration replaces RANSAC: no model is estimated from the matches.

Frames: keypoints and pixels (u, v), centre of the top-left pixel at (0, 0); points (M, 3) in the LEFT camera
frame [m]; covariance (M, 3, 3) [m^2] for keypoint noise sigma_px.
"""

from typing import NamedTuple

import numpy as np

from flatport._typing import ArrayLike, Real, StereoRigLike

from ._dense import _grey, check_images_match_rig
from ._epipolar import _check_depth_range, _rig_parts, epipolar_distance
from ._triangulate import triangulate

DETECTORS = ("sift", "orb")


class Matches(NamedTuple):
    """Accepted matches (M rows) and what they came from.

    uv_left, uv_right (M, 2) [px]; points (M, 3) left frame [m]; covariance (M, 3, 3) [m^2]; valid (M,)
    (the triangulation succeeded); epipolar_px (M,) distance of uv_right from uv_left's curve [px];
    pairs (M, 2) indices into keypoints_left / keypoints_right; candidates (C, 2) the pairs that passed the
    ratio test (before the epipolar test), candidate_epipolar_px (C,) their distances.
    """

    uv_left: np.ndarray
    uv_right: np.ndarray
    points: np.ndarray
    covariance: np.ndarray
    valid: np.ndarray
    epipolar_px: np.ndarray
    pairs: np.ndarray
    keypoints_left: np.ndarray
    keypoints_right: np.ndarray
    candidates: np.ndarray
    candidate_epipolar_px: np.ndarray


def _uint8(image, name):
    """uint8 grey image for OpenCV's detectors (float images taken on the same [0, 1] scale as dense)."""
    g = _grey(image, name).astype(np.float64) + 0.5
    return np.clip(np.rint(255.0 * g), 0, 255).astype(np.uint8)


def ratio_test(desc_left, desc_right, ratio):
    """Candidate pairs (C, 2) (left index, right index) whose nearest right descriptor is closer than
    `ratio` times the second nearest (Lowe's test), each right keypoint used at most once (the closest)."""
    from flatport import opencv_adapter  # cv2 loads when matching runs, not with the package

    idx, dist = opencv_adapter.match_knn(desc_left, desc_right, k=2)
    ok = (idx[:, 0] >= 0) & (dist[:, 0] < ratio * dist[:, 1])
    left = np.flatnonzero(ok)
    right = idx[left, 0]
    # a right keypoint claimed by several left ones keeps only its best
    order = np.lexsort((dist[left, 0], right))
    first = np.ones(len(order), bool)
    first[1:] = right[order][1:] != right[order][:-1]
    keep = np.sort(order[first])
    return np.stack([left[keep], right[keep]], axis=1).reshape(-1, 2)


def match_features(
    rig: StereoRigLike,
    image_left: Real[ArrayLike, "H W"] | Real[ArrayLike, "H W 3"],
    image_right: Real[ArrayLike, "H W"] | Real[ArrayLike, "H W 3"],
    *,
    detector: str = "sift",
    max_features: int = 4000,
    ratio: float = 0.8,
    k_sigma: float = 3.0,
    sigma_px: float = 1.0,
    depth_range: tuple[float, float] = (0.2, 100.0),
) -> Matches:
    """Feature matches between a stereo pair through flat ports, triangulated exactly.

    Args:
        rig: .left, .right (RefractiveCamera), .R, .t (x_right = R x_left + t), optionally .image_size.
        image_left, image_right: (H, W) grey or (H, W, 3) colour images of one size.
        detector: "sift" or "orb" (OpenCV). max_features: per image. ratio: Lowe's ratio test.
        k_sigma, sigma_px: keep a candidate whose right keypoint lies within k_sigma sigma_px sqrt(2) [px] of
            the left keypoint's epipolar curve; sigma_px is also the noise of the covariances.
        depth_range: (z_near, z_far) [m, left frame] over which the curve is taken.
    Returns: `Matches`.
    """
    from flatport import opencv_adapter

    _rig_parts(rig)
    if detector not in DETECTORS:
        raise ValueError(f"detector must be one of {DETECTORS}, got {detector!r}")
    g_l, g_r = _uint8(image_left, "image_left"), _uint8(image_right, "image_right")
    check_images_match_rig(rig, g_l.shape, g_r.shape)
    depth_range = _check_depth_range(depth_range)
    if not 0 < ratio <= 1:
        raise ValueError(f"ratio must lie in (0, 1], got {ratio!r}")
    for name, value in (("k_sigma", k_sigma), ("sigma_px", sigma_px)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    kp_l, de_l = opencv_adapter.detect_features(g_l, detector, max_features)
    kp_r, de_r = opencv_adapter.detect_features(g_r, detector, max_features)
    cand = ratio_test(de_l, de_r, ratio)
    dist = np.zeros(0)
    if len(cand):
        res = epipolar_distance(rig, kp_l[cand[:, 0]], kp_r[cand[:, 1]], depth_range)
        dist = np.where(np.asarray(res.valid), np.asarray(res.distance), np.inf)
    keep = dist <= k_sigma * sigma_px * np.sqrt(2.0)
    pairs = cand[keep]
    uv_l, uv_r = kp_l[pairs[:, 0]], kp_r[pairs[:, 1]]
    if len(pairs):
        tri = triangulate(rig, uv_l, uv_r, method="refined", sigma_px=sigma_px)
        points, cov, valid = (np.asarray(a) for a in (tri.points, tri.covariance, tri.valid))
    else:
        points, cov, valid = np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0, bool)
    return Matches(uv_l, uv_r, points, cov, valid, dist[keep], pairs, kp_l, kp_r, cand, dist)
