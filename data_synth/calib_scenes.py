"""Calibration scenes with their truth and bounds: the stereo board scene, port errors, Cramér–Rao bounds.

Used by the tests and the benchmarks alike (benchmarks build their scenes here, tests import no benchmark code).
"""

import numpy as np

import flatport
from flatport import calib

from .boards import BoardSpec
from .views import TYPICAL_IMAGE_SIZE, TYPICAL_K, random_board_poses, tilted_normal

# The stereo scene's right camera: a longer lens, its own port 40 mm away tilted 0.7 degree about x.
STEREO_RIGHT_FOCAL_PX = 1050.0
STEREO_RIGHT_FROM_LEFT_RVEC = np.array([0.0, np.radians(-4.0), 0.0])
STEREO_RIGHT_FROM_LEFT_T = np.array([-0.12, 0.002, 0.004])  # [m]


def port_errors(port, truth):
    """Errors of an estimated port against the truth: normal angle [deg], d [m], r, thicknesses [m]."""
    c = float(np.clip(np.asarray(port.normal) @ np.asarray(truth.normal), -1, 1))
    return dict(
        normal_deg=float(np.degrees(np.arccos(c))),
        distance=float(port.distance - truth.distance),
        ratio=float(port.ratio - truth.ratio),
        thickness=[float(a - b) for a, b in zip(port.thicknesses, truth.thicknesses, strict=True)],
    )


def stereo_scene(seed, n_views=20, sigma=0.2):
    """A two-housing rig (left: the typical K, port 50 mm tilted 1 deg; right: f = 1050 px, port 40 mm tilted
    -0.7 deg) and n_views boards (9 x 6, 30 mm) seen whole by both, with sigma-px Gaussian noise. A dict with
    object_points, image_points_left/right, K1, dist1, K2, dist2, port_left/right, R, t (x_right = R x_left
    + t), rvecs, tvecs (board-to-left-camera), sigma."""
    rng = np.random.default_rng(seed)
    port_l = flatport.FlatPort(tilted_normal(1.0, 0.0), 0.05, 1.333)
    port_r = flatport.FlatPort(tilted_normal(0.7, -90.0), 0.04, 1.333)
    K2 = TYPICAL_K.copy()
    K2[0, 0] = K2[1, 1] = STEREO_RIGHT_FOCAL_PX
    cam_l = flatport.RefractiveCamera(TYPICAL_K, np.zeros(5), port_l)
    cam_r = flatport.RefractiveCamera(K2, np.zeros(5), port_r)
    R = np.asarray(flatport.rotation_from_rvec(STEREO_RIGHT_FROM_LEFT_RVEC))
    t = STEREO_RIGHT_FROM_LEFT_T
    obj = BoardSpec().object_points()
    size = np.array(TYPICAL_IMAGE_SIZE)
    rv, tv, imgs_l, imgs_r = [], [], [], []
    while len(rv) < n_views:
        ((r1, t1),) = random_board_poses(1, cam_l, obj, rng, margin_px=10)
        pl = obj @ np.asarray(flatport.rotation_from_rvec(r1)).T + t1
        ul, ur = np.asarray(cam_l.project(pl)), np.asarray(cam_r.project(pl @ R.T + t))
        if not (np.all(np.isfinite(ur)) and np.all((ur > 10) & (ur < size - 10))):
            continue
        rv.append(np.asarray(r1))
        tv.append(np.asarray(t1))
        imgs_l.append(ul + rng.normal(0, sigma, ul.shape))
        imgs_r.append(ur + rng.normal(0, sigma, ur.shape))
    return dict(
        object_points=[obj.copy() for _ in rv],
        image_points_left=imgs_l,
        image_points_right=imgs_r,
        K1=TYPICAL_K,
        dist1=np.zeros(5),
        K2=K2,
        dist2=np.zeros(5),
        port_left=port_l,
        port_right=port_r,
        R=R,
        t=t,
        rvecs=np.asarray(rv),
        tvecs=np.asarray(tv),
        sigma=sigma,
    )


def scene_bound(scene, sigma_px=None, **kw):
    """`calib.cramer_rao_bound` of a typical_scene at its truth (pixel noise: the scene's, unless given)."""
    return calib.cramer_rao_bound(
        scene.object_points,
        scene.K,
        scene.dist,
        scene.port,
        np.array(scene.rvecs),
        np.array(scene.tvecs),
        scene.noise_px if sigma_px is None else sigma_px,
        **kw,
    )


def stereo_scene_bound(s, res):
    """`calib.stereo_cramer_rao_bound` of a `stereo_scene` at its truth, for the groups the fit `res` kept."""
    truth = calib.StereoRig(
        flatport.RefractiveCamera(s["K1"], s["dist1"], s["port_left"]),
        flatport.RefractiveCamera(s["K2"], s["dist2"], s["port_right"]),
        s["R"],
        s["t"],
    )
    return calib.stereo_cramer_rao_bound(
        s["object_points"], truth, s["rvecs"], s["tvecs"], s["sigma"],
        free_left=res.determined["left"], free_right=res.determined["right"],
    )  # fmt: skip
