"""Cramér–Rao bounds of a housing and of a stereo calibration at the truth.

(J^T J / sigma^2)^-1 over the free parameters at the true values, with the true pixel sigma: the covariance
no unbiased estimator beats for Gaussian pixel noise. The board poses (and the rig) are estimated too, so the
ports' bounds are marginal over them.
"""

from collections.abc import Sequence

import numpy as np

import flatport
from flatport._typing import ArrayLike, Real, StereoRigLike, ViewPoints

from ._calib_problem import CalibProblem
from ._params import PortParams
from ._problem import check_intrinsics, check_layers
from ._stereo import PREFIXES, RIG_NAMES
from ._threads import single_threaded_blas
from ._uncertainty import Uncertainty

FREE_DEFAULT = ("normal", "distance", "ratio", "thickness")


def _expand_groups(free, n_layers):
    """Group names of `free` ("thickness": every layer); ValueError for an unknown name."""
    known = {"normal", "distance", "ratio", "intrinsics"} | {f"thickness{i}" for i in range(n_layers)}
    out = []
    for g in free:
        names = [f"thickness{i}" for i in range(n_layers)] if g == "thickness" else [g]
        for h in names:
            if h not in known:
                raise ValueError(
                    f"free: unknown group {g!r}; use normal, distance, ratio, thickness, intrinsics"
                )
            out.append(h)
    return out


def _check_poses(rvecs, tvecs, n_views):
    rv, tv = np.asarray(rvecs, np.float64), np.asarray(tvecs, np.float64)
    if rv.shape != (n_views, 3) or tv.shape != (n_views, 3):
        raise ValueError(f"rvecs and tvecs must have shape ({n_views}, 3), got {rv.shape} and {tv.shape}")
    return np.concatenate([rv, tv], axis=1)


def _truth_problem(object_points, cameras):
    """A problem of the given cameras with no observations (the bound needs none) and their truth ports."""
    objs = [np.asarray(o, np.float64).reshape(-1, 3) for o in object_points]
    imgs = [np.zeros((len(o), 2)) for o in objs]
    Ks, dists, lrs = [], [], []
    for cam in cameras:
        K, dist = check_intrinsics(np.asarray(cam.K), np.asarray(cam.dist))
        _, lr = check_layers(cam.port.layers)
        Ks.append(K)
        dists.append(dist)
        lrs.append(lr)
    prob = CalibProblem(objs, [imgs] * len(cameras), Ks, dists, lrs)
    return prob, [PortParams.from_port(cam.port) for cam in cameras]


@single_threaded_blas
def cramer_rao_bound(
    object_points: ViewPoints,
    K: Real[ArrayLike, "3 3"],
    dist: Real[ArrayLike, " _"],
    port: flatport.FlatPort,
    rvecs: Real[ArrayLike, "V 3"] | Sequence[Real[ArrayLike, "3"]],
    tvecs: Real[ArrayLike, "V 3"] | Sequence[Real[ArrayLike, "3"]],
    sigma_px: float,
    *,
    free: Sequence[str] = FREE_DEFAULT,
) -> Uncertainty:
    """Cramér–Rao bound of the port parameters of one camera at the truth.

    Args:
        object_points: list of (M_i, 3) board points per view. K (3, 3), dist: the camera's lens.
        port: the true `flatport.FlatPort`. rvecs, tvecs: (V, 3) true board-to-camera poses.
        sigma_px: standard deviation of the pixel noise per coordinate.
        free: parameter groups estimated ("normal", "distance", "ratio", "thickness" (all layers),
            "intrinsics"); the poses are always estimated.
    Returns:
        `Uncertainty` (std in natural units: distance/thickness [m], ratio, normal chart; normal_deg[""]).
    """
    K, dist = check_intrinsics(K, dist)
    if not isinstance(port, flatport.FlatPort):
        raise ValueError(f"port must be a flatport.FlatPort, got {type(port).__name__}")
    prob, ports = _truth_problem(object_points, [flatport.RefractiveCamera(K, dist, port)])
    params = prob.params(ports, _check_poses(rvecs, tvecs, prob.V))
    mask = prob.mask(_expand_groups(free, prob.n_layers()))
    return prob.uncertainty(params, mask, float(sigma_px))


@single_threaded_blas
def stereo_cramer_rao_bound(
    object_points: ViewPoints,
    rig: StereoRigLike,
    rvecs: Real[ArrayLike, "V 3"] | Sequence[Real[ArrayLike, "3"]],
    tvecs: Real[ArrayLike, "V 3"] | Sequence[Real[ArrayLike, "3"]],
    sigma_px: float,
    *,
    free_left: Sequence[str] = FREE_DEFAULT,
    free_right: Sequence[str] = FREE_DEFAULT,
) -> Uncertainty:
    """Cramér–Rao bound of a stereo calibration at the truth: both ports, right_from_left and the board poses
    (nuisance) estimated jointly from views of one target, Gaussian pixel noise sigma_px on both images.

    Args:
        object_points: list of (M_i, 3) board points per view. rig: the true rig (.left, .right
            RefractiveCamera; .R, .t with x_right = R x_left + t). rvecs, tvecs: (V, 3) true board-to-LEFT poses.
        free_left, free_right: groups estimated for each camera, as in `cramer_rao_bound`.
    Returns:
        `Uncertainty` with names as `StereoResult.std` (left_*/right_* port parameters, rig_rvec0..2,
        rig_t0..2) and normal_deg["left_"], normal_deg["right_"].
    """
    cams = (rig.left, rig.right)
    for name, cam in zip(("rig.left", "rig.right"), cams, strict=True):
        if not isinstance(cam, flatport.RefractiveCamera):
            raise ValueError(f"{name} must be a flatport.RefractiveCamera, got {type(cam).__name__}")
    poses = _check_poses(rvecs, tvecs, len(object_points))
    if not np.all(np.isfinite(poses)):
        raise ValueError("rvecs and tvecs must be finite (the true board-to-left poses)")
    if not (np.isfinite(sigma_px) and sigma_px > 0):
        raise ValueError(f"sigma_px must be a positive pixel standard deviation, got {sigma_px!r}")
    prob, ports = _truth_problem(object_points, cams)
    rig_pose = np.concatenate([np.asarray(flatport.rvec_from_rotation(np.asarray(rig.R, np.float64))), rig.t])
    params = prob.params(ports, poses, cam_from_ref=[rig_pose])
    mask = prob.mask({c: _expand_groups(f, prob.n_layers(c)) for c, f in enumerate((free_left, free_right))})
    return prob.uncertainty(params, mask, float(sigma_px), prefixes=PREFIXES, rig_names=[RIG_NAMES])
