"""`scene_tracks`: feature tracks of a synchronised stereo video through flat ports, the input of
`refine_from_scene`.

Within each frame, `reconstruct.match_features` pairs left and right features by the refractive epipolar test
and triangulates them exactly. Between consecutive frames, each left feature is followed by pyramidal
Lucas-Kanade flow (forward and back: both must agree within `flow_px`) to the nearest matched feature of the
next frame (within `link_px`). The links then pass the exact geometry: the rig moved rigidly, so the
triangulated points of linked features must agree after one rigid motion (absolute orientation by RANSAC on
the links' 3D points); a link off by more than `geometry_sigmas` times the two points' combined standard
deviation (their triangulation covariances) is cut. Tracks with fewer than `min_observations` observations
are dropped.
"""

from collections.abc import Callable, Sequence

import numpy as np

from flatport._typing import ArrayLike, Real

from ._rig import StereoRig
from ._scene_obs import SceneObservations, kabsch

RANSAC_ITERATIONS = 200


def rigid_inliers(src, dst, tol, seed=0):
    """(K,) bool: the pairs of points (K, 3) consistent with one rigid motion dst = R src + t within tol (K,)
    (RANSAC on triples, refitted on the largest consensus)."""
    n = len(src)
    if n < 3:
        return np.zeros(n, bool)
    rng = np.random.default_rng(seed)
    best = np.zeros(n, bool)
    for _ in range(RANSAC_ITERATIONS):
        idx = rng.choice(n, 3, replace=False)
        R, t = kabsch(src[idx], dst[idx])
        inl = np.linalg.norm(src @ R.T + t - dst, axis=1) <= tol
        if inl.sum() > best.sum():
            best = inl
    if best.sum() >= 3:
        R, t = kabsch(src[best], dst[best])
        best = np.linalg.norm(src @ R.T + t - dst, axis=1) <= tol
    return best


def scene_tracks(
    rig: StereoRig,
    left_images: Sequence[Real[ArrayLike, "H W *C"]],
    right_images: Sequence[Real[ArrayLike, "H W *C"]],
    *,
    detector: str = "sift",
    max_features: int = 4000,
    sigma_px: float = 1.0,
    depth_range: tuple[float, float] = (0.2, 100.0),
    flow_px: float = 1.0,
    link_px: float = 1.5,
    geometry_sigmas: float = 4.0,
    min_observations: int = 3,
    progress: Callable[[str], None] | None = None,
) -> SceneObservations:
    """Tracks of scene features over a synchronised stereo sequence (see the module docstring).

    Args:
        rig: the `calib.StereoRig` (its calibration, or the nominal start refine_from_scene refines).
        left_images, right_images: sequences of V >= 2 images each (grey or colour, one size), frame v of
            both taken at the same time.
        detector, max_features, sigma_px, depth_range: as `reconstruct.match_features`.
        flow_px, link_px, geometry_sigmas, min_observations: the linking's tests (see the module docstring).
        progress: optional callable(str) told about each frame.

    Returns:
        `calib.SceneObservations` (frame, camera 0/1, track id, pixel).
    """
    from flatport import opencv_adapter
    from flatport.reconstruct import match_features

    from ._scene import _stereo

    rig = _stereo(rig)
    lefts, rights = list(left_images), list(right_images)
    if len(lefts) != len(rights) or len(lefts) < 2:
        raise ValueError(
            f"left_images and right_images must hold the same number (>= 2) of frames, got {len(lefts)} and "
            f"{len(rights)}"
        )
    say = progress or (lambda s: None)
    matches = []
    for v, (L, R) in enumerate(zip(lefts, rights, strict=True)):
        m = match_features(
            rig,
            L,
            R,
            detector=detector,
            max_features=max_features,
            sigma_px=sigma_px,
            depth_range=depth_range,
        )
        ok = np.asarray(m.valid) & np.all(np.isfinite(m.points), axis=1)
        matches.append((m.uv_left[ok], m.uv_right[ok], m.points[ok], m.covariance[ok]))
        say(f"frame {v}: {int(ok.sum())} stereo matches")
    ids = [np.arange(len(matches[0][0]))]
    next_id = len(ids[0])
    for v in range(1, len(matches)):
        uv0, _, X0, C0 = matches[v - 1]
        uv1, _, X1, C1 = matches[v]
        g0, g1 = lefts[v - 1], lefts[v]
        p1, ok = opencv_adapter.optical_flow(g0, g1, uv0)
        back, ok_b = opencv_adapter.optical_flow(g1, g0, p1)
        ok &= ok_b & (np.linalg.norm(back - uv0, axis=1) <= flow_px)
        i = np.flatnonzero(ok)
        j = np.full(len(i), -1)
        if len(uv1) and len(i):
            dist = np.linalg.norm(p1[i, None, :] - uv1[None, :, :], axis=-1)
            j = np.argmin(dist, axis=1)
            near = dist[np.arange(len(i)), j] <= link_px
            i, j = i[near], j[near]
            # a feature of frame v claimed twice keeps neither (an ambiguous link)
            uniq, count = np.unique(j, return_counts=True)
            single = np.isin(j, uniq[count == 1])
            i, j = i[single], j[single]
        tol = geometry_sigmas * np.sqrt(
            np.trace(C0[i], axis1=1, axis2=2) + np.trace(C1[j], axis1=1, axis2=2)
        )  # fmt: skip
        keep = rigid_inliers(X0[i], X1[j], tol, seed=v)
        cur = np.full(len(uv1), -1)
        cur[j[keep]] = ids[v - 1][i[keep]]
        new = cur < 0
        cur[new] = next_id + np.arange(int(new.sum()))
        next_id += int(new.sum())
        ids.append(cur)
        say(f"frame {v}: {int(keep.sum())} of {len(i)} links kept by the geometry")
    frame = np.concatenate([np.full(2 * len(t), v) for v, t in enumerate(ids)])
    camera = np.concatenate([np.r_[np.zeros(len(t), int), np.ones(len(t), int)] for t in ids])
    track = np.concatenate([np.r_[t, t] for t in ids])
    pixels = np.concatenate([np.r_[m[0], m[1]] for m in matches]).reshape(-1, 2)
    counts = np.bincount(track, minlength=next_id)
    keep = counts[track] >= int(min_observations)
    return SceneObservations(frame[keep], camera[keep], track[keep], pixels[keep])
