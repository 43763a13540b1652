"""Peers' published synthetic test scenarios, rebuilt from their parameters (not their code).

`calibmar_flat_scene`: Calibmar's `BasicHousingCalibrationFlat` (MDSKiel/calibmar,
tests/calibrators/housing_calibrator_test.cpp). What the test states, and how it maps here:
  * camera: simple pinhole, f = 864.91 px, principal point (640, 512), image 1280 x 1024, no distortion;
  * housing: a double-layer planar port, normal ∝ (0.1, 0.1, 1) (8.1 deg tilt), interface distance 0.02,
    glass 0.014 thick; indices air 1.003, glass 1.473, water 1.333. flatport's ratios are relative to the
    camera side: ratio = 1.333 / 1.003, glass 1.473 / 1.003;
  * target: 42 points (i, j, 0), i = 1..6, j = 1..7 (the file's units: the translations are 9-22 of them and
    the distance 0.02, so metres with 1 m squares), seen from ten listed poses (quaternion x, y, z, w and a
    translation; x_cam = R x_board + t);
  * noise: per corner a uniformly random direction times one N(0, 0.125) draw, so the per-coordinate std is
    0.125 / sqrt(2) px; corners that land outside the image are dropped;
  * pass bar: normal within 0.04 deg, |d - 0.02| < 0.01 ("distance is not estimated well"); Calibmar
    estimates the normal and d, holding the thickness and the indices.
Their draw comes from C++'s default_random_engine; ours from numpy with `seed` (same distribution).

`tank_two_plane_scene`: the kind of data Agrawal et al. (CVPR 2012) calibrate from: one view of a non-planar
target through a water tank seen from air (air | water | air, 260 mm of water; their real test's tank). Ours:
two 8 x 9 boards (40 mm squares, 144 corners) meeting at a right angle, 0.8 m away, a tank wall 0.1 m from
the camera tilted 3 deg, the typical camera, Gaussian noise. Flatport's port: ratio 1 (air behind the tank),
one layer (the water, 1.333). A slab between two equal media shifts rays independent of where it is, so the
tank's distance is not determined by any views; its thickness and the normal are.
"""

import numpy as np

import flatport

from .boards import BoardSpec, checkerboard_points
from .views import (
    TYPICAL_DIST,
    TYPICAL_IMAGE_SIZE,
    TYPICAL_K,
    Scene,
    _rotation_from_rvec,
    _rvec,
    in_image,
    observe,
    project_board,
    tilted_normal,
)

__all__ = [
    "CALIBMAR_FLAT",
    "CALIBMAR_HELD",
    "CALIBMAR_LAYERS",
    "CALIBMAR_RATIO",
    "TANK",
    "calibmar_flat_scene",
    "tank_two_plane_scene",
]

# (qx, qy, qz, qw, tx, ty, tz) per view, as listed in the test.
_CALIBMAR_POSES = (
    (-0.5673, -0.001805, 0.8235, -0.005699, -2.82, 3.054, 16.32),
    (-0.1591, 0.1589, 0.689, 0.689, 3.22, -2.34, 11.1),
    (0.1915, 0.286, 0.9381, -0.03859, 2.223, 1.838, 9.16),
    (0.186, 0.09415, 0.978, -0.008112, 7.89, 1.188, 19.66),
    (0.0001447, -8.19e-06, 1.0, -2.287e-05, 1.076, 3.037, 10.76),
    (-0.07786, -0.01013, 0.9905, 0.1127, -1.719, -0.3717, 22.02),
    (0.12, -0.08275, 0.9893, 0.006299, 4.62, 3.504, 12.75),
    (-0.02629, 0.06526, 0.9975, -0.01062, 0.5062, 3.065, 12.41),
    (-0.1228, 0.1225, 0.6964, 0.6964, 2.97, -3.191, 10.86),
    (-0.0001644, 0.0003252, 1.0, -1.264e-05, 3.825, 3.037, 10.76),
)

CALIBMAR_FLAT = dict(
    K=np.array([[864.91, 0.0, 640.0], [0.0, 864.91, 512.0], [0.0, 0.0, 1.0]]),
    image_size=(1280, 1024),
    normal=np.array([0.1, 0.1, 1.0]) / np.linalg.norm([0.1, 0.1, 1.0]),
    distance=0.02,
    glass_thickness=0.014,
    n_air=1.003,
    n_glass=1.473,
    n_water=1.333,
    noise_px=0.125,  # std of the noise *norm*'s Gaussian factor (see the module docstring)
    bar_normal_deg=0.04,
    bar_distance=0.01,
)


# the ratios calibmar's test holds, as flatport's arguments: water over air, and its glass layer [m]
CALIBMAR_RATIO = CALIBMAR_FLAT["n_water"] / CALIBMAR_FLAT["n_air"]
CALIBMAR_LAYERS = ((CALIBMAR_FLAT["glass_thickness"], CALIBMAR_FLAT["n_glass"] / CALIBMAR_FLAT["n_air"]),)
# calibrate_housing's keywords that hold what their test holds (ratios and the glass), d and the normal free
CALIBMAR_HELD = dict(ratio=CALIBMAR_RATIO, layers=CALIBMAR_LAYERS, fix=("thickness",))


def _rotation_axis_angle(axis, angle):
    """(3, 3) rotation by angle [rad] about the unit axis (3,)."""
    return _rotation_from_rvec(np.asarray(axis, np.float64) * angle)


def _rotation_from_quaternion(qx, qy, qz, qw):
    q = np.array([qw, qx, qy, qz]) / np.linalg.norm([qw, qx, qy, qz])
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def calibmar_camera():
    """The truth `RefractiveCamera` of Calibmar's flat-port test (see the module docstring)."""
    c = CALIBMAR_FLAT
    port = flatport.FlatPort(
        c["normal"],
        c["distance"],
        c["n_water"] / c["n_air"],
        layers=((c["glass_thickness"], c["n_glass"] / c["n_air"]),),
    )
    return flatport.RefractiveCamera(c["K"], np.zeros(5), port)


def calibmar_flat_scene(seed: int = 0, noise_px: float | None = None) -> Scene:
    """Calibmar's `BasicHousingCalibrationFlat` views as a `Scene` (board points, observed and true pixels,
    truth camera and poses). noise_px: the Gaussian factor of the noise norm (default 0.125, theirs; 0 for
    noiseless views). Each view keeps the corners that project inside the 1280 x 1024 image."""
    c = CALIBMAR_FLAT
    noise = float(c["noise_px"] if noise_px is None else noise_px)
    if not noise >= 0.0:
        raise ValueError(f"noise_px must be >= 0 [px], got {noise_px!r}")
    camera = calibmar_camera()
    i, j = np.meshgrid(np.arange(1.0, 7.0), np.arange(1.0, 8.0))
    board = np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], axis=-1)
    poses = []
    for qx, qy, qz, qw, *t in _CALIBMAR_POSES:
        poses.append((_rvec(_rotation_from_quaternion(qx, qy, qz, qw)), np.array(t, np.float64)))
    clean = project_board(camera, board, poses)
    rng = np.random.default_rng(seed)
    objs, imgs, trues = [], [], []
    for uv in clean:
        direction = rng.normal(0.0, 1.0, uv.shape)
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        noisy = uv + direction * rng.normal(0.0, noise, (len(uv), 1))
        keep = in_image(noisy, np.all(np.isfinite(noisy), axis=1), c["image_size"], 0.0)
        objs.append(board[keep])
        imgs.append(noisy[keep])
        trues.append(uv[keep])
    return Scene(
        camera=camera,
        port=camera.port,
        board=BoardSpec("checkerboard", 6, 7, 1.0),
        image_size=c["image_size"],
        object_points=objs,
        image_points=imgs,
        true_image_points=trues,
        outlier_masks=[np.zeros(len(o), bool) for o in objs],
        poses=poses,
        noise_px=noise / np.sqrt(2.0),
    )


TANK = dict(water=0.26, wall_distance=0.1, tilt_deg=3.0, azimuth_deg=30.0, target_distance=0.8, square=0.04)


def tank_target():
    """(144, 3) corners of two 8 x 9 boards (TANK["square"]) meeting at a right angle along their 9-corner
    edges, centred on their centroid [m]."""
    b = checkerboard_points(8, 9, TANK["square"])
    y = np.array([0.0, 1.0, 0.0])
    a = _rotation_axis_angle(y, np.radians(45.0))
    c = _rotation_axis_angle(y, np.radians(-45.0))
    w = 8 * TANK["square"]
    target = np.concatenate([(b - [w, 0.0, 0.0]) @ a.T, (b + [TANK["square"], 0.0, 0.0]) @ c.T])
    return target - target.mean(axis=0)


def tank_two_plane_scene(seed: int = 0, noise_px: float = 0.2) -> Scene:
    """One view of `tank_target()` through the tank (see the module docstring) as a `Scene`."""
    t = TANK
    port = flatport.FlatPort(
        tilted_normal(t["tilt_deg"], t["azimuth_deg"]), t["wall_distance"], 1.0, layers=((t["water"], 1.333),)
    )
    camera = flatport.RefractiveCamera(TYPICAL_K, TYPICAL_DIST, port)
    target = tank_target()
    R = _rotation_axis_angle(np.array([1.0, 0.3, 0.0]) / np.hypot(1.0, 0.3), np.radians(15.0))
    poses = [(_rvec(R), np.array([0.02, -0.01, t["target_distance"]]))]
    img, clean, masks = observe(camera, target, poses, noise_px=noise_px, seed=seed)
    return Scene(
        camera=camera,
        port=port,
        board=BoardSpec("checkerboard", 8, 9, t["square"]),
        image_size=TYPICAL_IMAGE_SIZE,
        object_points=[target],
        image_points=img,
        true_image_points=clean,
        outlier_masks=masks,
        poses=poses,
        noise_px=float(noise_px),
    )
