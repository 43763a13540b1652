"""`calibrate_stereo`: two housings and right_from_left from synchronised views of one target.

Each camera is first calibrated alone (`calibrate_housing`, with its model selection); the rig's (R, t) starts
from the per-view relative poses (rotation average by SVD, mean translation); then one joint LM refines both
ports (the groups each mono calibration determined), (R, t) and the board poses (board-to-left).
"""

import dataclasses
import time

import jax.numpy as jnp
import numpy as np

import flatport
from flatport import _config  # noqa: F401

from ._housing import calibrate_housing
from ._init import rotations_from_rvecs
from ._mono import MonoProblem
from ._params import block_size, group_indices, pack_block
from ._problem import as_jnp, check_intrinsics, check_layers, check_views
from ._rig import StereoRig
from ._solve import jacobian, run_lm, stereo_residuals_jit
from ._uncertainty import covariance


@dataclasses.dataclass
class StereoResult:
    """Outcome of `calibrate_stereo`.

    rig: the `StereoRig` (left, right cameras; R, t with x_right = R x_left + t); rms, rms_left, rms_right [px];
    per_view_rms: (V, 2) [px]; sigma_px; std: {name: std} (left_*/right_* port parameters in natural units,
    rig_rvec0..2 [rad], rig_t0..2 [m]); rotation_std_deg; corr_names, corr; rvecs, tvecs: board-to-left;
    left, right: the mono `HousingResult`s used as start (their model verdicts decide what is free here).
    """

    rig: StereoRig
    rms: float
    rms_left: float
    rms_right: float
    per_view_rms: np.ndarray
    sigma_px: float
    std: dict
    rotation_std_deg: float
    corr_names: tuple
    corr: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray
    success: bool
    result: str
    num_steps: int
    timings: dict
    left: object
    right: object

    @property
    def R(self):
        return self.rig.R

    @property
    def t(self):
        return self.rig.t


def _average_rotation(Rs):
    u, _, vt = np.linalg.svd(np.sum(Rs, axis=0))
    R = u @ vt
    if np.linalg.det(R) < 0:
        R = u @ np.diag([1, 1, -1]) @ vt
    return R


def calibrate_stereo(
    object_points,
    image_points_left,
    image_points_right,
    K1,
    dist1,
    K2,
    dist2,
    *,
    ratio=None,
    layers_left=(),
    layers_right=(),
    fix=(),
    robust=False,
    progress=None,
):
    """Calibrate a rig of two flat-port housings.

    Args:
        object_points: list of (M_i, 3) target points per view, seen by both cameras.
        image_points_left, image_points_right: lists of (M_i, 2) pixels per view, row-matched to object_points.
        K1, dist1, K2, dist2: in-air intrinsics of the left and right camera.
        ratio, fix, robust: as in `calibrate_housing`, for both cameras. layers_left/right: their slabs.
    Returns:
        `StereoResult` (its `.rig` can be saved and given to the triangulation).
    """
    say = progress or (lambda _msg: None)
    t0 = time.perf_counter()
    objs, imgs_l = check_views(object_points, image_points_left, "object_points", "image_points_left")
    _, imgs_r = check_views(object_points, image_points_right, "object_points", "image_points_right")
    K1, dist1 = check_intrinsics(K1, dist1, "K1", "dist1")
    K2, dist2 = check_intrinsics(K2, dist2, "K2", "dist2")
    _, lr1 = check_layers(layers_left)
    _, lr2 = check_layers(layers_right)
    kw = dict(ratio=ratio, fix=fix, robust=robust)
    say("left camera alone")
    res_l = calibrate_housing(objs, imgs_l, K1, dist1, layers=layers_left, **kw)
    say("right camera alone")
    res_r = calibrate_housing(objs, imgs_r, K2, dist2, layers=layers_right, **kw)
    t_mono = time.perf_counter() - t0

    Rl = np.asarray(rotations_from_rvecs(np.asarray(res_l.rvecs)))
    Rr = np.asarray(rotations_from_rvecs(np.asarray(res_r.rvecs)))
    R = _average_rotation([b @ a.T for a, b in zip(Rl, Rr, strict=True)])
    t = np.mean([tr - R @ tl for tl, tr in zip(res_l.tvecs, res_r.tvecs, strict=True)], axis=0)

    pl = MonoProblem(objs, imgs_l, K1, dist1, lr1)
    pr = MonoProblem(objs, imgs_r, K2, dist2, lr2)
    n1, n2 = block_size(len(lr1)), block_size(len(lr2))
    yl = pl.pack(_block_of(res_l.camera, K1), np.concatenate([res_l.rvecs, res_l.tvecs], 1))
    y0 = np.concatenate(
        [yl[:n1], _block_of(res_r.camera, K2), np.asarray(flatport.rvec_from_rotation(R)), t, yl[n1:]]
    )
    mask = np.zeros(len(y0), bool)
    g1, g2 = group_indices(len(lr1)), group_indices(len(lr2))
    for g in res_l.determined:
        mask[g1[g]] = True
    for g in res_r.determined:
        mask[[n1 + i for i in g2[g]]] = True
    mask[n1 + n2 : n1 + n2 + 6 + 6 * pl.V] = True
    w_l = pl.w.copy()
    w_r = pr.w.copy()
    w_l[: pl.V] *= _pad_mask(res_l.inliers, pl.w.shape[1])
    w_r[: pr.V] *= _pad_mask(res_r.inliers, pr.w.shape[1])

    def args(y, wl=w_l, wr=w_r):
        return as_jnp(
            y, mask, pl.obj, pl.img, pr.img, wl, wr, K1, dist1, pl.s_valid, lr1, K2, dist2, pr.s_valid, lr2
        )

    say("joint refinement of both ports, the rig and the board poses")
    t1 = time.perf_counter()
    fit = run_lm("stereo", y0, args(y0))
    t_joint = time.perf_counter() - t1
    n_obs = 2 * (w_l.sum() + w_r.sum())
    sigma = float(np.sqrt(fit.ssr / max(n_obs - mask.sum(), 1)))
    J = jacobian("stereo", fit.y, args(fit.y))
    rig_idx = n1 + n2
    extra = [(f"rig_rvec{i}", rig_idx + i) for i in range(3)] + [
        (f"rig_t{i}", rig_idx + 3 + i) for i in range(3)
    ]
    unc = covariance(
        J,
        mask,
        sigma,
        [("left_", 0, len(lr1), fit.y[:n1]), ("right_", n1, len(lr2), fit.y[n1 : n1 + n2])],
        extra,
    )
    rot = [unc.names.index(f"rig_rvec{i}") for i in range(3)]
    rot_std = float(np.degrees(np.sqrt(np.trace(unc.covariance[np.ix_(rot, rot)]))))

    cam_l = pl.camera(np.concatenate([fit.y[:n1], fit.y[n1 + n2 + 6 :]]))
    cam_r = pr.camera(np.concatenate([fit.y[n1 : n1 + n2], fit.y[n1 + n2 + 6 :]]))
    rig = StereoRig(
        cam_l,
        cam_r,
        np.asarray(flatport.rotation_from_rvec(fit.y[rig_idx : rig_idx + 3])),
        fit.y[rig_idx + 3 : rig_idx + 6],
    )
    V, Vp = pl.V, pl.V_pad
    # raw residuals (unit weights on real corners) for the RMS figures
    raw = stereo_residuals_jit(jnp.asarray(fit.y), args(fit.y, pl.w, pr.w))
    raw = np.linalg.norm(np.asarray(raw).reshape(2, Vp, -1, 2), axis=-1)[:, :V]
    inl = np.stack([w_l[:V] > 0, w_r[:V] > 0])
    per_view = np.sqrt(np.sum(raw**2 * inl, axis=2) / np.maximum(inl.sum(axis=2), 1)).T
    rms_lr = [float(np.sqrt(np.sum(raw[k][inl[k]] ** 2) / inl[k].sum())) for k in range(2)]
    poses = fit.y[n1 + n2 + 6 :].reshape(-1, 6)[:V]
    return StereoResult(
        rig=rig,
        rms=float(np.sqrt(np.sum(raw[inl] ** 2) / inl.sum())),
        rms_left=rms_lr[0],
        rms_right=rms_lr[1],
        per_view_rms=per_view,
        sigma_px=sigma,
        std=dict(unc.std),
        rotation_std_deg=rot_std,
        corr_names=unc.names,
        corr=unc.corr,
        rvecs=poses[:, :3].copy(),
        tvecs=poses[:, 3:].copy(),
        success=fit.success,
        result=fit.result_name,
        num_steps=fit.steps,
        timings=dict(mono=t_mono, joint=t_joint, total=time.perf_counter() - t0),
        left=res_l,
        right=res_r,
    )


def _block_of(camera, K0):
    """Internal block of a calibrated camera (intrinsics offsets relative to K0)."""
    port = camera.port
    b = pack_block(
        np.asarray(port.normal), float(port.distance), float(port.ratio), np.asarray(port.thicknesses)
    )
    K = np.asarray(camera.K)
    b[-4:] = [
        K[0, 0] / K0[0, 0] - 1,
        K[1, 1] / K0[1, 1] - 1,
        (K[0, 2] - K0[0, 2]) / K0[0, 0],
        (K[1, 2] - K0[1, 2]) / K0[1, 1],
    ]
    return b


def _pad_mask(inliers, M):
    out = np.zeros((len(inliers), M))
    for v, m in enumerate(inliers):
        out[v, : len(m)] = m
    return out
