"""A synthetic stereo rig of two housings (a `flatport.calib.StereoRig` with its image size), board views
seen by both, scene points and fish.

Frames: each camera has its own OpenCV camera frame and its own `FlatPort` in that frame; the rig's extrinsics
map left to right, x_right = R x_left + t (cv2.stereoCalibrate's convention). Points, poses and fish are in the
left camera's frame, metres; pixels (W, H) with the centre of the top-left pixel at (0, 0). Every sampler
takes a `seed` and is deterministic given it.
"""

import dataclasses

import numpy as np

import flatport
from flatport import checks
from flatport._typing import ArrayLike, Real
from flatport.calib import StereoRig

from .views import (
    TYPICAL_DIST,
    TYPICAL_IMAGE_SIZE,
    TYPICAL_K,
    WATER_RATIO,
    ViewSpec,
    _backproject,
    _check_board_points,
    _check_range,
    _project,
    _rvec,
    in_image,
    observe,
    pose_candidates,
    tilted_normal,
    view_spec,
    visible,
)

__all__ = [
    "CameraSpec",
    "Fish",
    "StereoPoints",
    "StereoRig",
    "StereoViews",
    "stereo_rig",
    "stereo_scene_points",
    "stereo_views",
    "synthetic_fish",
]

_BATCH = 256  # candidate points per projection call (fixed shape: one compilation)
_MAX_BATCHES = 400

# A second lens, slightly different from the first, and two ports placed independently.
RIGHT_K = np.array([[1003.5, 0.0, 636.2], [0.0, 1004.1, 483.6], [0.0, 0.0, 1.0]])
RIGHT_DIST = np.array([-0.07, 0.04, -2e-4, 3e-4, 0.0])


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """One camera of `stereo_rig`: its in-air intrinsics K (3, 3), OpenCV distortion dist (None: none) and its
    `flatport.FlatPort` (None: the side's default port)."""

    K: np.ndarray
    dist: np.ndarray | None
    port: object = None


# The sides' defaults: the typical camera on the left, the second lens on the right; their ports (left 50 mm
# tilted 1 deg, right 47 mm tilted 0.7 deg) are built per call (`_default_port`).
LEFT = CameraSpec(TYPICAL_K, TYPICAL_DIST)
RIGHT = CameraSpec(RIGHT_K, RIGHT_DIST)
_SIDES = {"left": LEFT, "right": RIGHT}


def _default_port(side):
    if side == "left":
        return flatport.FlatPort(tilted_normal(1.0, 30.0), 0.05, WATER_RATIO)
    return flatport.FlatPort(tilted_normal(0.7, 200.0), 0.047, WATER_RATIO)


def _side_camera(side, spec, overrides):
    """The `RefractiveCamera` of one side: `spec` (None: the side's default) with the keywords
    "<field>_<side>" of `overrides` (`K_left=...`) put in."""
    if spec is not None:
        checks.instance(spec, side, CameraSpec, "data_synth.CameraSpec (K, dist, port)")
    mine = {k.removesuffix(f"_{side}"): v for k, v in overrides.items() if k.endswith(f"_{side}")}
    spec = checks.options(spec, mine, CameraSpec, "stereo_rig", _SIDES[side])
    port = _default_port(side) if spec.port is None else spec.port
    return flatport.RefractiveCamera(spec.K, spec.dist, port)


def stereo_rig(
    baseline: float = 0.2,
    *,
    left: CameraSpec | None = None,
    right: CameraSpec | None = None,
    convergence_deg: float = 4.0,
    image_size: tuple[int, int] = TYPICAL_IMAGE_SIZE,
    **overrides: object,
) -> StereoRig:
    """A side-by-side rig: the right camera `baseline` [m] along the left's +x, turned towards the left one
    by convergence_deg about the y axis, images of image_size (W, H) [px].

    left, right: a `CameraSpec` each (None: LEFT, the typical camera, and RIGHT, a second lens); **overrides:
    their fields by name and side (K_left, dist_left, port_left, K_right, dist_right, port_right), put in on
    top. Default ports: left 50 mm, tilted 1 deg; right 47 mm, 0.7 deg."""
    if not float(baseline) > 0:
        raise ValueError(f"baseline must be > 0 [m], got {baseline!r}")
    names = [f"{f.name}_{side}" for side in _SIDES for f in dataclasses.fields(CameraSpec)]
    unknown = [k for k in overrides if k not in names]
    if unknown:
        raise TypeError(
            f"stereo_rig() got an unexpected keyword argument {unknown[0]!r}; its options are: "
            + ", ".join(["left", "right", "convergence_deg", "image_size", *names])
        )
    left = _side_camera("left", left, overrides)
    right = _side_camera("right", right, overrides)
    g = np.radians(float(convergence_deg))
    # The right camera's optical axis, in the left frame, is the third row of R: (-sin g, 0, cos g).
    R = np.array([[np.cos(g), 0.0, np.sin(g)], [0.0, 1.0, 0.0], [-np.sin(g), 0.0, np.cos(g)]])
    t = -R @ np.array([float(baseline), 0.0, 0.0])
    return StereoRig(left, right, R, t, (int(image_size[0]), int(image_size[1])))


@dataclasses.dataclass(frozen=True)
class StereoViews:
    """Synchronised board views; lists hold one entry per view. Poses are board-to-camera (rvec, tvec)."""

    poses_left: list
    poses_right: list
    object_points: list  # (M, 3) board frame [m]
    image_points_left: list  # (M, 2) noisy pixels
    image_points_right: list
    true_image_points_left: list  # (M, 2) noiseless
    true_image_points_right: list
    outlier_masks_left: list  # (M,) bool
    outlier_masks_right: list
    noise_px: float


def stereo_views(
    rig: StereoRig,
    board_points: Real[ArrayLike, "M 3"],
    n_views: int,
    seed: int,
    spec: ViewSpec | None = None,
    *,
    visibility_points: Real[ArrayLike, "P 3"] | None = None,
    **overrides: object,
) -> StereoViews:
    """n_views board poses with every point of `visibility_points` (default: board_points) inside both
    images, and noisy observations of board_points (M, 3) in both cameras, drawn and observed by `spec` (a
    `views.ViewSpec`, distance from the left camera centre; None: its defaults), **overrides its fields by
    name (`noise_px=0.3`)."""
    spec = view_spec(spec, overrides, "stereo_views")
    pts = _check_board_points(board_points)
    keep = pts if visibility_points is None else _check_board_points(visibility_points)
    pose_seed, left_seed, right_seed = np.random.SeedSequence(seed).spawn(3)
    rng = np.random.default_rng(pose_seed)
    size = _image_size(rig)
    centroid = pts.mean(axis=0)
    poses = []
    for _ in range(_MAX_BATCHES):
        Rs, ts = pose_candidates(rng, rig.left, centroid, spec, size)
        Rr = np.einsum("ij,bjk->bik", rig.R, Rs)
        tr = ts @ rig.R.T + rig.t
        ok = visible(rig.left, keep, Rs, ts, size, spec.margin_px)
        ok &= visible(rig.right, keep, Rr, tr, size, spec.margin_px)
        for k in np.flatnonzero(ok):
            poses.append((_rvec(Rs[k]), ts[k].copy()))
            if len(poses) == n_views:
                break
        if len(poses) == n_views:
            break
    else:
        raise ValueError(
            f"found only {len(poses)} of {n_views} stereo views with the board in both images; "
            "increase distance, reduce margin_px or the baseline"
        )
    poses_right = [rig.right_pose(r, t) for r, t in poses]
    obs_l = observe(rig.left, pts, poses, spec, left_seed)
    obs_r = observe(rig.right, pts, poses_right, spec, right_seed)
    return StereoViews(
        poses_left=poses,
        poses_right=poses_right,
        object_points=[pts.copy() for _ in poses],
        image_points_left=obs_l.image_points,
        image_points_right=obs_r.image_points,
        true_image_points_left=obs_l.true_image_points,
        true_image_points_right=obs_r.true_image_points,
        outlier_masks_left=obs_l.outlier_masks,
        outlier_masks_right=obs_r.outlier_masks,
        noise_px=spec.noise_px,
    )


def _image_size(rig):
    if getattr(rig, "image_size", None) is None:
        raise ValueError("rig.image_size is None: build the rig with image_size=(width, height) [px]")
    return rig.image_size


def _visible_both(rig, points_left, margin_px):
    """(N,) bool: points (N, 3) in the left frame project inside both images; and both pixel arrays."""
    uv_l, ok_l = _project(rig.left, points_left)
    uv_r, ok_r = _project(rig.right, rig.to_right(points_left))
    size = _image_size(rig)
    ok = in_image(uv_l, ok_l, size, margin_px) & in_image(uv_r, ok_r, size, margin_px)
    return ok & np.all(np.isfinite(points_left), axis=-1), uv_l, uv_r


def _rays_left(rig, rng, margin_px):
    w, h = _image_size(rig)
    pix = rng.uniform([margin_px, margin_px], [w - 1 - margin_px, h - 1 - margin_px], (_BATCH, 2))
    return _backproject(rig.left, pix)


@dataclasses.dataclass(frozen=True)
class StereoPoints:
    """Scene points (N, 3) in the left frame [m] and their pixels (N, 2) in each camera."""

    points_left: np.ndarray
    true_pixels_left: np.ndarray
    true_pixels_right: np.ndarray
    pixels_left: np.ndarray  # with Gaussian noise of std noise_px
    pixels_right: np.ndarray
    noise_px: float


def stereo_scene_points(
    rig: StereoRig,
    n: int,
    depth: tuple[float, float] = (0.5, 8.0),
    seed: int = 0,
    *,
    noise_px: float = 0.2,
    margin_px: float = 0,
) -> StereoPoints:
    """n points visible in both cameras, depth z (left frame) uniform in `depth` [m], uniform over the left
    image; their noiseless and noisy pixels in both images."""
    depth = _check_range("depth", depth)
    point_seed, noise_seed = np.random.SeedSequence(seed).spawn(2)
    rng = np.random.default_rng(point_seed)
    found = []
    count = 0
    # enough batches for large n too (about half of the candidates are seen by both cameras)
    for _ in range(max(_MAX_BATCHES, 8 * n // _BATCH + 1)):
        o, d, ok = _rays_left(rig, rng, margin_px)
        z = rng.uniform(depth[0], depth[1], _BATCH)
        ok = ok & (d[:, 2] > 0)
        lam = (z - o[:, 2]) / np.where(ok, d[:, 2], 1.0)
        pts = o + lam[:, None] * d
        good, _, _ = _visible_both(rig, np.where((ok & (lam > 0))[:, None], pts, np.nan), margin_px)
        found.append(pts[good])
        count += int(good.sum())
        if count >= n:
            break
    else:
        raise ValueError(f"found only {count} of {n} points visible in both cameras; check the rig")
    points = np.concatenate(found)[: int(n)]
    _, uv_l, uv_r = _visible_both(rig, points, margin_px)
    noise = np.random.default_rng(noise_seed).normal(0.0, float(noise_px), (2,) + uv_l.shape)
    return StereoPoints(points, uv_l, uv_r, uv_l + noise[0], uv_r + noise[1], float(noise_px))


@dataclasses.dataclass(frozen=True)
class Fish:
    """Snout and tail points (N, 3) in the left frame [m]."""

    snout: np.ndarray
    tail: np.ndarray

    @property
    def points(self):
        """(N, 2, 3): (snout, tail) pairs."""
        return np.stack([self.snout, self.tail], axis=1)

    @property
    def length(self):
        """(N,) snout-to-tail distance [m]."""
        return np.linalg.norm(self.snout - self.tail, axis=-1)


def synthetic_fish(
    n_fish: int,
    length: tuple[float, float] = (0.2, 1.5),
    distance: tuple[float, float] = (1.0, 5.0),
    seed: int = 0,
    *,
    rig: StereoRig | None = None,
    max_pitch_deg: float = 30.0,
    margin_px: float = 0,
) -> Fish:
    """n_fish fish: length uniform in `length` [m], midpoint at a distance uniform in `distance` [m] from the
    left camera centre, heading uniform in azimuth about the camera's vertical (y) axis with pitch up to
    max_pitch_deg. Midpoints lie on rays through uniform pixels of the left image (of `rig`, if given, and
    then snout and tail are both visible in both cameras; otherwise in a 30-degree cone about +z)."""
    length = _check_range("length", length)
    distance = _check_range("distance", distance)
    rng = np.random.default_rng(seed)
    snouts, tails, count = [], [], 0
    for _ in range(_MAX_BATCHES):
        if rig is not None:
            o, d, ok = _rays_left(rig, rng, margin_px)
        else:
            polar = np.arccos(rng.uniform(np.cos(np.radians(30.0)), 1.0, _BATCH))
            az = rng.uniform(0.0, 2.0 * np.pi, _BATCH)
            d = np.stack([np.sin(polar) * np.cos(az), np.sin(polar) * np.sin(az), np.cos(polar)], -1)
            o, ok = np.zeros_like(d), np.ones(_BATCH, bool)
        dist = rng.uniform(distance[0], distance[1], _BATCH)
        od = np.sum(o * d, axis=-1)
        disc = np.where(ok, od * od - np.sum(o * o, axis=-1) + dist * dist, 0.0)
        mid = o + (-od + np.sqrt(np.maximum(disc, 0.0)))[:, None] * d
        yaw = rng.uniform(0.0, 2.0 * np.pi, _BATCH)
        pitch = np.radians(rng.uniform(-max_pitch_deg, max_pitch_deg, _BATCH))
        heading = np.stack([np.cos(pitch) * np.cos(yaw), np.sin(pitch), np.cos(pitch) * np.sin(yaw)], axis=-1)
        half = 0.5 * rng.uniform(length[0], length[1], _BATCH)[:, None] * heading
        snout, tail = mid + half, mid - half
        good = ok & (disc > 0)
        if rig is not None:
            good &= _visible_both(rig, snout, margin_px)[0] & _visible_both(rig, tail, margin_px)[0]
        snouts.append(snout[good])
        tails.append(tail[good])
        count += int(good.sum())
        if count >= n_fish:
            return Fish(np.concatenate(snouts)[:n_fish], np.concatenate(tails)[:n_fish])
    raise ValueError(f"found only {count} of {n_fish} fish in view of both cameras")
