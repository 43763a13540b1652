"""Random plausible board views through a flat port, their noisy observations, and the typical scene.

Poses are board-to-camera, OpenCV style: points_in_camera = R(rvec) @ points_in_board + tvec (metres).
Images are (W, H) pixels with the centre of the top-left pixel at (0, 0). Every function takes a `seed`
(anything numpy.random.default_rng accepts) and is deterministic given it.

Pose sampling (`random_board_poses`): a pixel uniform over the image (inside the margin) is back-projected
through the port; the board's centroid goes on that ray at a distance uniform in `distance` from the camera
centre; the board normal is tilted from the optical axis by an angle uniform in [0, max_tilt_deg] towards a
uniform azimuth, and the board is rolled about its normal by an angle uniform in [-max_roll_deg,
max_roll_deg]. A candidate is kept iff every board point projects (refractively) inside the image with
`margin_px` to spare; candidates are drawn in fixed-size batches and kept in order (rejection sampling).
"""

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import flatport
from flatport import checks
from flatport._typing import ArrayLike, Float, Pose, Real

from .boards import BoardSpec

__all__ = [
    "Observations",
    "Scene",
    "ViewSpec",
    "in_image",
    "observe",
    "project_board",
    "random_board_poses",
    "tilted_normal",
    "typical_camera",
    "typical_scene",
]

_BATCH = 64  # pose candidates drawn at a time
_MAX_BATCHES = 400  # then give up: the constraints admit (almost) no pose
_CHUNK = 4096  # points per projection call: every call has this shape, so it compiles once per camera type


@eqx.filter_jit
def _project_chunk(camera, points):
    return camera.project_with_mask(points)


@eqx.filter_jit
def _backproject_chunk(camera, pixels):
    return camera.backproject_with_mask(pixels)


def _chunked(fn, camera, rows, fill):
    rows = np.asarray(rows, np.float64)
    n = rows.shape[0]
    padded = np.full((-(-n // _CHUNK) * _CHUNK, rows.shape[1]), fill)
    padded[:n] = rows
    outs = [
        [np.asarray(a) for a in fn(camera, jnp.asarray(padded[i : i + _CHUNK]))]
        for i in range(0, padded.shape[0], _CHUNK)
    ]
    return tuple(np.concatenate(parts)[:n] for parts in zip(*outs, strict=True))


def _project(camera, points):
    """camera.project_with_mask on (N, 3) numpy points -> (uv (N, 2), valid (N,)) numpy."""
    return _chunked(_project_chunk, camera, points, 1.0)


def _backproject(camera, pixels):
    """camera.backproject_with_mask on (N, 2) numpy pixels -> (origins, directions, valid) numpy."""
    return _chunked(_backproject_chunk, camera, pixels, 0.0)


def _rotation_from_rvec(rvec):
    """(3, 3) rotation of a Rodrigues vector (3,) (numpy in and out; `flatport.rotation_from_rvec`)."""
    return flatport.rotations_from_rvecs(rvec)[0]


def _rvec(R):
    """Rodrigues vector (3,) of a rotation (3, 3) (numpy in and out; `flatport.rvec_from_rotation`)."""
    return flatport.rvecs_from_rotations(R)[0]


def _rng(seed):
    return np.random.default_rng(seed)


def _rotation_z(phi):
    """(..., 3, 3) rotations by phi (...,) [rad] about z."""
    c, s = np.cos(phi), np.sin(phi)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _check_range(name, value, lower=0.0):
    lo, hi = (float(v) for v in value)
    if not (np.isfinite(lo) and np.isfinite(hi) and lower <= lo <= hi):
        raise ValueError(f"{name} must be a (low, high) pair with {lower} <= low <= high, got {value!r}")
    return lo, hi


def _check_board_points(board_points):
    pts = np.asarray(board_points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 1 or not np.all(np.isfinite(pts)):
        raise ValueError(f"board_points must be a finite (M, 3) array, got shape {pts.shape}")
    return pts


@dataclasses.dataclass(frozen=True)
class ViewSpec:
    """How synthetic board views are drawn and observed: one record, its defaults defined here once, for
    `random_board_poses`, `observe`, `typical_scene`, `rig.stereo_views` and `multicam.aquarium_wall_scene`
    (each takes it as `spec` or its fields as keywords, and uses the fields it has).

    Poses (module docstring): the board centroid at a distance in `distance` (low, high) [m] from the camera
    centre, tilted up to max_tilt_deg from the optical axis, rolled up to max_roll_deg about its normal, every
    kept point margin_px [px] inside the image. Observations (`observe`): i.i.d. Gaussian noise of std noise_px
    [px] per coordinate, then outlier_fraction of the points moved by a distance in outlier_px (low, high) [px].
    """

    distance: tuple = (0.5, 2.0)
    max_tilt_deg: float = 40.0
    max_roll_deg: float = 30.0
    margin_px: float = 20
    noise_px: float = 0.2
    outlier_fraction: float = 0.0
    outlier_px: tuple = (20.0, 60.0)


def view_spec(spec, overrides, where, default=None):
    """`checks.options` for a `ViewSpec`, with its distance checked ((low, high), 0 <= low <= high) and noise_px
    a float (the scenes record it)."""
    spec = checks.options(spec, overrides, ViewSpec, where, default)
    return dataclasses.replace(
        spec, distance=_check_range("distance", spec.distance), noise_px=float(spec.noise_px)
    )


def in_image(pixels, valid, image_size, margin_px):
    """(...,) bool: valid pixels (..., 2) inside [margin, W-1-margin] x [margin, H-1-margin]."""
    w, h = image_size
    uv = np.asarray(pixels)
    with np.errstate(invalid="ignore"):
        inside = (
            (uv[..., 0] >= margin_px)
            & (uv[..., 0] <= w - 1 - margin_px)
            & (uv[..., 1] >= margin_px)
            & (uv[..., 1] <= h - 1 - margin_px)
        )
    return np.asarray(valid) & inside


def pose_candidates(rng, camera, centroid, spec, image_size):
    """_BATCH candidate board-to-camera poses: (R (B, 3, 3), t (B, 3)) by the `ViewSpec`. See the module
    docstring."""
    w, h = image_size
    m = spec.margin_px
    pix = rng.uniform([m, m], [w - 1 - m, h - 1 - m], (_BATCH, 2))
    dist = rng.uniform(spec.distance[0], spec.distance[1], _BATCH)
    tilt = np.radians(rng.uniform(0.0, spec.max_tilt_deg, _BATCH))
    azimuth = rng.uniform(0.0, 2.0 * np.pi, _BATCH)
    roll = np.radians(rng.uniform(-spec.max_roll_deg, spec.max_roll_deg, _BATCH))
    o, d, ok = _backproject(camera, pix)
    # Point on the ray o + lam d at distance `dist` from the camera centre (|o| < dist: o is on the port).
    od = np.sum(o * d, axis=-1)
    disc = od * od - np.sum(o * o, axis=-1) + dist * dist
    ok = ok & (disc > 0)
    lam = -od + np.sqrt(np.where(ok, disc, 0.0))
    target = o + lam[:, None] * d
    axes = np.stack([np.cos(azimuth), np.sin(azimuth), np.zeros(_BATCH)], axis=-1)
    Rs = flatport.rotations_from_rvecs(axes * tilt[:, None]) @ _rotation_z(roll)
    ts = target - np.einsum("bij,j->bi", Rs, centroid)
    ts[~ok] = np.nan
    return Rs, ts


def visible(camera, board_points, Rs, ts, image_size, margin_px):
    """(B,) bool: every board point of each pose (Rs (B, 3, 3), ts (B, 3)) projects inside the image."""
    pts = np.einsum("bij,mj->bmi", Rs, board_points) + ts[:, None, :]
    b, m = pts.shape[:2]
    uv, valid = _project(camera, pts.reshape(-1, 3))
    ok = in_image(uv, valid, image_size, margin_px).reshape(b, m)
    return np.all(ok, axis=1) & np.all(np.isfinite(ts), axis=1)


def random_board_poses(
    n_views: int,
    camera: flatport.RefractiveCamera,
    board_points: Real[ArrayLike, "M 3"],
    seed: int,
    spec: ViewSpec | None = None,
    image_size: tuple[int, int] = (1280, 960),
    **overrides: object,
) -> list[tuple[Float[np.ndarray, "3"], Float[np.ndarray, "3"]]]:
    """n_views board-to-camera poses [(rvec (3,), tvec (3,) [m])] with all `board_points` (M, 3) [m] in
    view through the refractive `camera`, drawn by the pose fields of `spec` (a `ViewSpec`; None: its
    defaults), **overrides its fields by name (`distance=(0.6, 1.2)`). Raises ValueError if the constraints
    admit (almost) no pose."""
    spec = view_spec(spec, overrides, "random_board_poses")
    if int(n_views) != n_views or n_views < 1:
        raise ValueError(f"n_views must be a positive integer, got {n_views!r}")
    pts = _check_board_points(board_points)
    if spec.distance[0] <= 0:
        raise ValueError("distance must be > 0 (metres from the camera centre to the board)")
    image_size = (int(image_size[0]), int(image_size[1]))
    rng = _rng(seed)
    centroid = pts.mean(axis=0)
    poses = []
    for _ in range(_MAX_BATCHES):
        Rs, ts = pose_candidates(rng, camera, centroid, spec, image_size)
        for k in np.flatnonzero(visible(camera, pts, Rs, ts, image_size, spec.margin_px)):
            poses.append((_rvec(Rs[k]), ts[k].copy()))
            if len(poses) == n_views:
                return poses
    raise ValueError(
        f"found only {len(poses)} of {n_views} poses with the board fully in view after "
        f"{_MAX_BATCHES * _BATCH} candidates; increase distance, reduce margin_px or use a smaller board"
    )


class Observations(NamedTuple):
    """Per view: (M, 2) noisy pixels, (M, 2) noiseless pixels, (M,) bool gross-outlier masks."""

    image_points: list
    true_image_points: list
    outlier_masks: list


def project_board(
    camera: flatport.RefractiveCamera, board_points: Real[ArrayLike, "M 3"], poses: Sequence[Pose]
) -> list[Float[np.ndarray, "M 2"]]:
    """Noiseless pixels [(M, 2)] of the board at each pose; NaN rows where a point does not project."""
    pts = _check_board_points(board_points)
    if len(poses) == 0:
        return []
    cam_pts = []
    for rvec, tvec in poses:
        R = _rotation_from_rvec(rvec)
        cam_pts.append(pts @ R.T + np.asarray(tvec, np.float64).reshape(3))
    uv = _project(camera, np.concatenate(cam_pts))[0]
    return np.split(uv, len(poses))


def observe(
    camera: flatport.RefractiveCamera,
    board_points: Real[ArrayLike, "M 3"],
    poses: Sequence[Pose],
    spec: ViewSpec | None = None,
    seed: int = 0,
    **overrides: object,
) -> Observations:
    """`Observations` of the board at `poses` through `camera`, with the errors of `spec` (a `ViewSpec`; None:
    its defaults), **overrides its fields by name (`noise_px=0.5`).

    Every coordinate gets i.i.d. Gaussian noise of std noise_px [px]. Then round(outlier_fraction * N) of all
    N points (chosen uniformly over all views) move by a distance uniform in outlier_px [px] in a uniform
    direction. Points that do not project stay NaN (random_board_poses' poses have none).
    """
    spec = checks.options(spec, overrides, ViewSpec, "observe")
    noise_px, outlier_fraction = spec.noise_px, spec.outlier_fraction
    if not 0.0 <= float(outlier_fraction) <= 1.0:
        raise ValueError(f"outlier_fraction must be in [0, 1], got {outlier_fraction!r}")
    if not float(noise_px) >= 0.0:
        raise ValueError(f"noise_px must be >= 0 [px], got {noise_px!r}")
    outlier_px = _check_range("outlier_px", spec.outlier_px)
    rng = _rng(seed)
    clean = project_board(camera, board_points, poses)
    noisy = [c + rng.normal(0.0, float(noise_px), c.shape) for c in clean]
    sizes = [c.shape[0] for c in clean]
    total = int(np.sum(sizes))
    flat = np.zeros(total, bool)
    flat[rng.choice(total, int(round(float(outlier_fraction) * total)), replace=False)] = True
    masks = np.split(flat, np.cumsum(sizes)[:-1])
    for pts, mask in zip(noisy, masks, strict=True):
        k = int(mask.sum())
        size = rng.uniform(outlier_px[0], outlier_px[1], k)
        angle = rng.uniform(0.0, 2.0 * np.pi, k)
        pts[mask] += size[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    return Observations(noisy, clean, list(masks))


@dataclasses.dataclass(frozen=True)
class Scene:
    """A synthetic calibration data set with its truth. Lists hold one entry per view."""

    camera: flatport.RefractiveCamera  # truth: K, dist and port
    port: flatport.FlatPort
    board: BoardSpec
    image_size: tuple
    object_points: list  # (M, 3) board-frame corners [m]
    image_points: list  # (M, 2) observed pixels (noise and outliers added)
    true_image_points: list  # (M, 2) noiseless pixels
    outlier_masks: list  # (M,) bool
    poses: list  # (rvec (3,), tvec (3,)) board-to-camera, truth
    noise_px: float

    @property
    def K(self):
        return np.asarray(self.camera.K)

    @property
    def dist(self):
        return np.asarray(self.camera.dist)

    @property
    def rvecs(self):
        return [p[0] for p in self.poses]

    @property
    def tvecs(self):
        return [p[1] for p in self.poses]


# The typical camera: 1280 x 960, fx ~ fy ~ 1000 px, principal point off centre, mild barrel distortion.
TYPICAL_IMAGE_SIZE = (1280, 960)
TYPICAL_K = np.array([[1000.0, 0.0, 641.7], [0.0, 1000.8, 478.9], [0.0, 0.0, 1.0]])
TYPICAL_DIST = np.array([-0.08, 0.05, 4e-4, -3e-4, 0.0])
TYPICAL_PORT_DISTANCE = 0.05  # [m]
TYPICAL_PORT_TILT_DEG = 1.0
TYPICAL_PORT_AZIMUTH_DEG = 30.0  # direction of the tilt in the image plane, from +x towards +y
WATER_RATIO = 1.333


def tilted_normal(tilt_deg: float, azimuth_deg: float) -> Float[np.ndarray, "3"]:
    """(3,) unit normal tilted from the optical axis by tilt_deg towards azimuth_deg (from +x to +y)."""
    t, a = np.radians(tilt_deg), np.radians(azimuth_deg)
    return np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])


def typical_camera(
    ratio: float = WATER_RATIO, layers: Sequence[tuple[float, float]] = ()
) -> flatport.RefractiveCamera:
    """The typical truth camera: TYPICAL_K, TYPICAL_DIST, port 50 mm away tilted 1 degree."""
    normal = tilted_normal(TYPICAL_PORT_TILT_DEG, TYPICAL_PORT_AZIMUTH_DEG)
    port = flatport.FlatPort(normal, TYPICAL_PORT_DISTANCE, ratio, layers)
    return flatport.RefractiveCamera(TYPICAL_K, TYPICAL_DIST, port)


def typical_scene(
    seed: int = 0,
    n_views: int = 20,
    spec: ViewSpec | None = None,
    *,
    fronto_parallel: bool = False,
    board: Real[ArrayLike, "M 3"] | None = None,
    camera: flatport.RefractiveCamera | None = None,
    whole_board_in_view: bool = True,
    **overrides: object,
) -> Scene:
    """The issue's typical scene: n_views views of a 9 x 6 board (30 mm squares) drawn and observed by `spec`
    (a `ViewSpec`: 0.5-2 m, tilts up to 40 degrees, 0.2 px noise; **overrides its fields by name), tilts up to
    10 degrees with fronto_parallel=True, the `typical_camera()` (or `camera`).
    whole_board_in_view: keep the printed board and a one-square white border in the image (needed to render
    detectable images), not just the corners."""
    spec = view_spec(spec, overrides, "typical_scene")
    if fronto_parallel:
        spec = dataclasses.replace(spec, max_tilt_deg=10.0)
    board = BoardSpec() if board is None else board
    camera = typical_camera() if camera is None else camera
    pose_seed, noise_seed = np.random.SeedSequence(seed).spawn(2)
    obj = board.object_points()
    keep = np.concatenate([obj, board.outline_points(1.0)]) if whole_board_in_view else obj
    poses = random_board_poses(n_views, camera, keep, pose_seed, spec, TYPICAL_IMAGE_SIZE)
    img, clean, masks = observe(camera, obj, poses, spec, seed=noise_seed)
    return Scene(
        camera=camera,
        port=camera.port,
        board=board,
        image_size=TYPICAL_IMAGE_SIZE,
        object_points=[obj.copy() for _ in poses],
        image_points=img,
        true_image_points=clean,
        outlier_masks=masks,
        poses=poses,
        noise_px=spec.noise_px,
    )
