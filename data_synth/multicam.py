"""N cameras above one water surface, looking down through it at a ChArUco board: the scenario of AquaCal's
synthetic tests, regenerated from its published parameters (AquaCal 2.1.0, `aquacal.datasets.synthetic`,
preset "minimal": 2 cameras on a line 0.15 m apart, 1.031 m above the water, heights jittered by 3 mm, rolls
up to 0.1 rad, 1920 x 1080 pixels with a 60 degree field of view, 10 frames of a 12 x 9 ChArUco board of
60 mm squares, 0.3 px noise).

Frames: the reference frame is camera 0's camera frame (OpenCV: x right, y down, z forward), which here is
also AquaCal's world frame (+z down into the water). Camera c sits at C_c and is turned by its roll about the
vertical, so cam_from_ref is x_cam = R_c x_ref + t_c with R_c = Rz(roll_c), t_c = -R_c C_c. The water surface
is the plane {X : n . X = d} in the reference frame, n = (0, 0, 1) from the cameras into the water; each
camera's `FlatPort` is that plane in its own frame ({(R_c n) . x = d + (R_c n) . t_c}). Board poses are
ref_from_board: x_ref = R(rvec) x_board + tvec. A camera sees a corner when it projects inside [0, W) x [0, H)
(AquaCal's test), and a frame lists the cameras that see at least `min_corners` corners. Poses and noise are
drawn as AquaCal draws them, so `aquacal_minimal_scene(42)` is its preset's data: the detections of its own
generator (2.1.0) differ from these by at most 6e-13 px, with the same corner ids.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np

import flatport

from .boards import BoardSpec
from .views import WATER_RATIO, ViewSpec, _project, _rotation_from_rvec, _rotation_z

__all__ = [
    "MulticamScene",
    "aquacal_minimal_scene",
    "aquarium_wall_scene",
    "charuco_frames",
    "water_surface_rig",
]

# AquaCal's published generator parameters (aquacal.datasets.synthetic, 2.1.0).
AQUACAL_WATER_Z = 1.031  # [m] camera-to-water gap of the reference camera ("WATER_Z")
AQUACAL_IMAGE_SIZE = (1920, 1080)
AQUACAL_FOV_DEG = 60.0
AQUACAL_BOARD = BoardSpec("charuco", 12, 9, 0.060, 0.045, "DICT_5X5_100")
AQUACAL_MAX_DEPTH = 2.0  # [m] deepest board centre (z in the reference frame)
AQUACAL_TILT_DEG = 15.0  # board rvec x and y components uniform in +-15 degrees
AQUACAL_DEPTH_MARGIN = 0.1  # the shallowest board centre keeps corners 10 % of their rise below the water
AQUACAL_MIN_CORNERS = 8
# aquarium_wall_scene's board views: 0.5-1.5 m from camera 0, otherwise the ViewSpec defaults
AQUARIUM_VIEWS = ViewSpec(distance=(0.5, 1.5))


@dataclasses.dataclass(frozen=True)
class MulticamScene:
    """Synthetic rig of cameras behind one interface plane, board frames and the truth.

    cameras: name -> true `RefractiveCamera` (its port: the shared plane in its frame); cam_from_ref: name ->
    (R (3, 3), t (3,)); interface_normal (3,), interface_distance [m]: the plane in the reference frame (the
    first camera's); ratio: n_water / n_air; frames: one dict per frame, name -> (object_points (m, 3),
    image_points (m, 2) noisy) for the cameras that saw the board; corner_ids / true_image_points: the same
    layout with the corner ids (m,) and the noiseless pixels; ref_from_board: (rvec, tvec) per frame.
    The scenes build it from two runs of fields in this order: the rig (cameras .. interface_distance), as
    `water_surface_rig` returns it, and the observations (frames .. ref_from_board), as `charuco_frames`
    returns them.
    """

    cameras: dict
    cam_from_ref: dict
    interface_normal: np.ndarray
    interface_distance: float
    ratio: float
    board: BoardSpec
    image_size: tuple
    frames: list
    corner_ids: list
    true_image_points: list
    ref_from_board: list
    noise_px: float

    @property
    def names(self):
        return tuple(self.cameras)

    @property
    def in_air(self):
        """name -> (K, dist): the cameras' in-air intrinsics, as `calib.calibrate_rig` takes them."""
        return {n: (np.asarray(c.K), np.asarray(c.dist)) for n, c in self.cameras.items()}

    def water_distances(self):
        """name -> the camera's distance to the water plane [m] (its port's d)."""
        return {n: float(c.port.distance) for n, c in self.cameras.items()}


def _intrinsics(image_size, fov_deg):
    """K of square pixels with horizontal field of view fov_deg, principal point at (W/2, H/2) (AquaCal's)."""
    w, h = image_size
    f = w / (2.0 * np.tan(np.radians(fov_deg) / 2.0))
    return np.array([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])


def _layout(n_cameras, layout, spacing):
    """(C, 2) horizontal camera positions, the first at the origin."""
    if layout == "line":
        xy = np.stack([np.arange(n_cameras) * spacing, np.zeros(n_cameras)], -1)
    elif layout == "grid":
        side = int(np.ceil(np.sqrt(n_cameras)))
        i = np.arange(n_cameras)
        xy = np.stack([(i % side - (side - 1) / 2) * spacing, (i // side - (side - 1) / 2) * spacing], -1)
    elif layout == "ring":
        a = np.linspace(0.0, 2.0 * np.pi, n_cameras, endpoint=False)
        xy = spacing * n_cameras / (2.0 * np.pi) * np.stack([np.cos(a), np.sin(a)], -1)
    else:
        raise ValueError(f"layout must be 'line', 'grid' or 'ring', got {layout!r}")
    return xy - xy[0]


def water_surface_rig(
    n_cameras=2,
    *,
    layout="line",
    spacing=0.15,
    height_above_water=AQUACAL_WATER_Z,
    height_variation=0.003,
    max_roll_rad=0.1,
    image_size=AQUACAL_IMAGE_SIZE,
    fov_deg=AQUACAL_FOV_DEG,
    ratio=WATER_RATIO,
    seed=42,
):
    """Cameras looking straight down at one water surface (AquaCal's `generate_camera_array`).

    Camera 0 is the reference (at the origin, no roll); camera c > 0 is rolled about the vertical by a
    uniform angle in +-max_roll_rad and raised by a Gaussian height of std height_variation [m], drawn in
    that order per camera from numpy's default_rng(seed). Returns (cameras, cam_from_ref, normal, distance)
    as `MulticamScene` holds them; names "cam0", "cam1", ...
    """
    if int(n_cameras) != n_cameras or n_cameras < 1:
        raise ValueError(f"n_cameras must be a positive integer, got {n_cameras!r}")
    if not (np.isfinite(height_above_water) and height_above_water > 0):
        raise ValueError(f"height_above_water must be > 0 [m], got {height_above_water!r}")
    rng = np.random.default_rng(seed)
    K = _intrinsics(image_size, fov_deg)
    xy = _layout(int(n_cameras), layout, float(spacing))
    normal = np.array([0.0, 0.0, 1.0])
    cameras, cam_from_ref = {}, {}
    for c in range(int(n_cameras)):
        roll = 0.0 if c == 0 else rng.uniform(-max_roll_rad, max_roll_rad)
        rise = 0.0 if c == 0 else rng.normal(0.0, height_variation)
        centre = np.array([xy[c, 0], xy[c, 1], -rise])  # +z is down: -rise raises the camera
        R = _rotation_z(np.float64(roll))
        t = -R @ centre
        n_cam = R @ normal
        port = flatport.FlatPort(n_cam, height_above_water + n_cam @ t, ratio)
        cameras[f"cam{c}"] = flatport.RefractiveCamera(K, np.zeros(5), port)
        cam_from_ref[f"cam{c}"] = (R, t)
    return cameras, cam_from_ref, normal, float(height_above_water)


def corner_rise(board_points, max_tilt_deg, n_tilt=41, n_spin=180):
    """Largest height [m] a corner rises above the board centre over rotation vectors (rx, ry, rz) with
    |rx|, |ry| <= max_tilt_deg and any rz (evaluated on a grid, as AquaCal's clearance floor is)."""
    p = np.asarray(board_points, np.float64)
    p = p - p.mean(axis=0)
    a = np.radians(max_tilt_deg)
    rx, ry, rz = np.meshgrid(
        np.linspace(-a, a, n_tilt), np.linspace(-a, a, n_tilt), np.linspace(-np.pi, np.pi, n_spin, False)
    )
    rv = np.stack([rx.ravel(), ry.ravel(), rz.ravel()], -1)
    R = flatport.rotations_from_rvecs(rv)
    return float(np.max(-(R[:, 2, :] @ p.T)))  # +z is down: a rise is a negative z offset


def _board_poses(rng, n_frames, centre_xy, xy_extent, depth, max_tilt_deg, centroid):
    """ref_from_board (rvec, tvec) per frame: the board centre uniform in a box, rvec's x and y uniform in
    +-max_tilt_deg and its z in +-pi (AquaCal's `generate_board_trajectory`, drawn in its order)."""
    poses = []
    a = np.radians(max_tilt_deg)
    for _ in range(n_frames):
        x = centre_xy[0] + rng.uniform(-xy_extent, xy_extent)
        y = centre_xy[1] + rng.uniform(-xy_extent, xy_extent)
        z = rng.uniform(*depth)
        rvec = np.array([rng.uniform(-a, a), rng.uniform(-a, a), rng.uniform(-np.pi, np.pi)])
        R = _rotation_from_rvec(rvec)
        poses.append((rvec, np.array([x, y, z]) - R @ centroid))
    return poses


def charuco_frames(
    cameras,
    cam_from_ref,
    n_frames=10,
    *,
    board=AQUACAL_BOARD,
    xy_extent=0.06,
    max_depth=AQUACAL_MAX_DEPTH,
    max_tilt_deg=AQUACAL_TILT_DEG,
    water_distance=AQUACAL_WATER_Z,
    noise_px=0.3,
    min_corners=AQUACAL_MIN_CORNERS,
    image_size=AQUACAL_IMAGE_SIZE,
    seed=42,
    noise_seed=None,
):
    """Board frames under the cameras: centres uniform within +-xy_extent of the cameras' mean position and
    between the clearance floor (every corner under the water) and max_depth; observations per camera.

    Returns (frames, corner_ids, true_image_points, ref_from_board) as `MulticamScene` holds them. Poses are
    drawn from numpy's default_rng(seed), the noise (i.i.d. Gaussian noise_px per coordinate) from
    default_rng(noise_seed, default seed), both in AquaCal's order: seed 42 gives its detections.
    """
    pts = board.object_points()
    centres = np.array([-R.T @ t for R, t in cam_from_ref.values()])
    floor = water_distance + (1.0 + AQUACAL_DEPTH_MARGIN) * corner_rise(pts, max_tilt_deg)
    if not floor < max_depth:
        raise ValueError(f"max_depth {max_depth} m is above the clearance floor {floor:.3f} m")
    poses = _board_poses(
        np.random.default_rng(seed),
        int(n_frames),
        centres[:, :2].mean(axis=0),
        float(xy_extent),
        (floor, float(max_depth)),
        max_tilt_deg,
        pts.mean(axis=0),
    )
    noise = np.random.default_rng(seed if noise_seed is None else noise_seed)
    w, h = image_size
    frames, ids, clean = [], [], []
    for rvec, tvec in poses:
        R = _rotation_from_rvec(rvec)
        in_ref = pts @ R.T + tvec
        frame, frame_ids, frame_clean = {}, {}, {}
        for name, cam in cameras.items():
            Rc, tc = cam_from_ref[name]
            uv, ok = _project(cam, in_ref @ Rc.T + tc)
            with np.errstate(invalid="ignore"):
                ok = ok & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
            # noise for every corner in the image, also of a camera then dropped (AquaCal's draw order)
            noisy = uv[ok] + noise.normal(0.0, noise_px, (int(ok.sum()), 2))
            if ok.sum() < min_corners:
                continue
            frame[name] = (pts[ok].copy(), noisy)
            frame_ids[name] = np.flatnonzero(ok)
            frame_clean[name] = uv[ok]
        frames.append(frame)
        ids.append(frame_ids)
        clean.append(frame_clean)
    return frames, ids, clean, poses


def aquacal_minimal_scene(seed=42, *, n_cameras=2, n_frames=10, noise_px=0.3, layout="line", noise_seed=None):
    """AquaCal's "minimal" scenario (2 cameras, 10 frames, 0.3 px; module docstring) as a `MulticamScene`.
    Other n_cameras/n_frames/layout keep the rest of its parameters; noise_seed draws other noise on the same
    geometry (default: seed, AquaCal's own draw)."""
    cameras, cam_from_ref, normal, d = water_surface_rig(n_cameras, layout=layout, seed=seed)
    frames, ids, clean, poses = charuco_frames(
        cameras, cam_from_ref, n_frames, noise_px=noise_px, water_distance=d, seed=seed, noise_seed=noise_seed
    )
    poses = [(np.asarray(r), np.asarray(t)) for r, t in poses]
    rig, observed = (cameras, cam_from_ref, normal, d), (frames, ids, clean, poses)
    return MulticamScene(*rig, WATER_RATIO, AQUACAL_BOARD, AQUACAL_IMAGE_SIZE, *observed, float(noise_px))


def aquarium_wall_scene(
    n_cameras=3,
    seed=0,
    *,
    n_frames=12,
    spacing=0.12,
    yaw_deg=4.0,
    wall_tilt_deg=8.0,
    wall_distance=0.08,
    glass=(0.01, 1.49),
    ratio=WATER_RATIO,
    board=None,
    spec=None,
    min_corners=AQUACAL_MIN_CORNERS,
    **overrides,
):
    """Cameras side by side behind one aquarium wall (a glass slab, then water), as a `MulticamScene`.

    Camera c sits `spacing` [m] along the reference camera's x axis per index, turned about its y axis by
    yaw_deg * (-1)^c (camera 0 not turned); the wall is the plane at wall_distance [m] from camera 0 whose
    normal is tilted by wall_tilt_deg, with the glass slab (thickness [m], ratio) behind it. Frames: board
    poses drawn around camera 0's view by `spec` (a `views.ViewSpec`, distance from camera 0 [m]; None:
    AQUARIUM_VIEWS; **overrides its fields by name) that camera 0 sees whole and at least one other camera
    sees `min_corners` of; each camera lists the corners inside its image, with spec.noise_px of noise.
    """
    from .boards import BoardSpec as _Spec
    from .views import in_image, pose_candidates, tilted_normal, view_spec

    spec = view_spec(spec, overrides, "aquarium_wall_scene", AQUARIUM_VIEWS)
    board = _Spec() if board is None else board
    pts = board.object_points()
    rng = np.random.default_rng(seed)
    normal = tilted_normal(wall_tilt_deg, 60.0)
    K = np.array([[1000.0, 0.0, 639.5], [0.0, 1000.0, 479.5], [0.0, 0.0, 1.0]])
    size = (1280, 960)
    cameras, cam_from_ref = {}, {}
    for c in range(int(n_cameras)):
        yaw = np.radians(0.0 if c == 0 else yaw_deg * (-1) ** c)
        R = np.array([[np.cos(yaw), 0.0, np.sin(yaw)], [0.0, 1.0, 0.0], [-np.sin(yaw), 0.0, np.cos(yaw)]])
        t = -R @ np.array([c * spacing, 0.0, 0.0])
        n_cam = R @ normal
        port = flatport.FlatPort(n_cam, wall_distance + n_cam @ t, ratio, layers=(tuple(glass),))
        cameras[f"cam{c}"] = flatport.RefractiveCamera(K, np.zeros(5), port)
        cam_from_ref[f"cam{c}"] = (R, t)
    names = list(cameras)
    frames, ids, clean, poses = [], [], [], []
    noise = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    for _ in range(400):
        Rs, ts = pose_candidates(rng, cameras["cam0"], pts.mean(axis=0), spec, size)
        for R, t in zip(Rs, ts, strict=True):
            if not np.all(np.isfinite(t)):
                continue
            in_ref = pts @ R.T + t
            seen = {}
            for n in names:
                Rc, tc = cam_from_ref[n]
                uv, ok = _project(cameras[n], in_ref @ Rc.T + tc)
                ok = in_image(uv, ok, size, 0)
                if ok.sum() >= min_corners:
                    seen[n] = (uv, ok)
            if "cam0" not in seen or not seen["cam0"][1].all() or len(seen) < 2:
                continue
            frame, frame_ids, frame_clean = {}, {}, {}
            for n, (uv, ok) in seen.items():
                frame[n] = (pts[ok].copy(), uv[ok] + noise.normal(0.0, spec.noise_px, (int(ok.sum()), 2)))
                frame_ids[n], frame_clean[n] = np.flatnonzero(ok), uv[ok]
            frames.append(frame)
            ids.append(frame_ids)
            clean.append(frame_clean)
            poses.append((np.asarray(flatport.rvec_from_rotation(jnp.asarray(R))), t.copy()))
            if len(frames) == n_frames:
                break
        if len(frames) == n_frames:
            break
    else:
        raise ValueError(f"found only {len(frames)} of {n_frames} frames; widen distance or reduce spacing")
    rig, observed = (cameras, cam_from_ref, normal, float(wall_distance)), (frames, ids, clean, poses)
    return MulticamScene(*rig, float(ratio), board, size, *observed, spec.noise_px)
