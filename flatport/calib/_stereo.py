"""`calibrate_stereo`: two housings and right_from_left from synchronised views of one target.

Each camera is first calibrated alone (`calibrate_housing`, with its model selection); the rig's (R, t) starts
from the per-view relative poses (rotation average by SVD, mean translation); then one joint LM refines both
ports (the groups each mono calibration determined, plus those it held only as not significant), (R, t) and
the board poses (board-to-left); each such group is tested again by BIC on the joint fit and held if it still
does not pay for itself.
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
    left, right: the mono `HousingResult`s used as start; determined: the groups free in the joint fit per
    camera (the mono verdicts, plus any group the mono fit held as not significant that the joint BIC test
    in `model_tests` keeps).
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
    # groups free in the joint fit per camera ({"left": (...), "right": (...)}) and the joint BIC tests of
    # the groups a mono fit had held as not significant
    determined: dict = dataclasses.field(default_factory=dict)
    model_tests: list = dataclasses.field(default_factory=list)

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
    cols = {}  # (side, group) -> its columns in y
    for side, res, groups, off in (("left", res_l, g1, 0), ("right", res_r, g2, n1)):
        for g in res.determined:
            mask[[off + i for i in groups[g]]] = True
        # A group one camera alone could not show to matter (BIC) may matter for the rig: the joint views
        # pin the ports several times better. It is freed here and tested again on the joint fit.
        for g, (_, why) in res.held.items():
            if why.startswith("not significant"):
                cols[(side, g)] = [off + i for i in groups[g]]
    mask[n1 + n2 : n1 + n2 + 6 + 6 * pl.V] = True
    w_l = pl.w.copy()
    w_r = pr.w.copy()
    w_l[: pl.V] *= _pad_mask(res_l.inliers, pl.w.shape[1])
    w_r[: pr.V] *= _pad_mask(res_r.inliers, pr.w.shape[1])

    def args(y, wl=w_l, wr=w_r, m=None):
        return as_jnp(
            y,
            mask if m is None else m,
            pl.obj,
            pl.img,
            pr.img,
            wl,
            wr,
            K1,
            dist1,
            pl.s_valid,
            lr1,
            K2,
            dist2,
            pr.s_valid,
            lr2,
        )

    say("joint refinement of both ports, the rig and the board poses")
    t1 = time.perf_counter()
    n_obs = 2 * (w_l.sum() + w_r.sum())
    for c in cols.values():
        mask[c] = True
    fit = run_lm("stereo", y0, args(y0))
    sigma = float(np.sqrt(fit.ssr / max(n_obs - mask.sum(), 1)))
    tests, drop = [], []
    for (side, g), c in cols.items():
        y = fit.y.copy()
        y[c] = y0[c]  # back at the value the mono fit held it at (the nominal)
        m = mask.copy()
        m[c] = False
        fit_r = run_lm("stereo", y, args(y, m=m), loose=True)
        dchi2 = (fit_r.ssr - fit.ssr) / sigma**2
        keep = bool(dchi2 > len(c) * np.log(n_obs))
        tests.append(dict(camera=side, group=g, test="BIC (joint)", delta_chi2=float(dchi2), kept=keep))
        if not keep:
            drop.append(c)
    if drop:
        y = fit.y.copy()
        for c in drop:
            y[c] = y0[c]
            mask[c] = False
        fit = run_lm("stereo", y, args(y))
        sigma = float(np.sqrt(fit.ssr / max(n_obs - mask.sum(), 1)))
    t_joint = time.perf_counter() - t1
    J = jacobian("stereo", fit.y, args(fit.y))
    rig_idx = n1 + n2
    extra = _rig_names(rig_idx)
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
        determined={
            side: tuple(g for g, idx in groups.items() if mask[off + idx[0]])
            for side, groups, off in (("left", g1, 0), ("right", g2, n1))
        },
        model_tests=tests,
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


def _rig_names(offset):
    """(name, column) of right_from_left's rvec and t in y, which start at `offset`."""
    return [(f"rig_rvec{i}", offset + i) for i in range(3)] + [
        (f"rig_t{i}", offset + 3 + i) for i in range(3)
    ]


def _pad_mask(inliers, M):
    out = np.zeros((len(inliers), M))
    for v, m in enumerate(inliers):
        out[v, : len(m)] = m
    return out


def stereo_cramer_rao_bound(
    object_points,
    rig,
    rvecs,
    tvecs,
    sigma_px,
    *,
    free_left=("normal", "distance", "ratio", "thickness"),
    free_right=("normal", "distance", "ratio", "thickness"),
):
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
    objs = [np.asarray(o, np.float64).reshape(-1, 3) for o in object_points]
    imgs = [np.zeros((len(o), 2)) for o in objs]
    cams = (rig.left, rig.right)
    for name, cam in zip(("rig.left", "rig.right"), cams, strict=True):
        if not isinstance(cam, flatport.RefractiveCamera):
            raise ValueError(f"{name} must be a flatport.RefractiveCamera, got {type(cam).__name__}")
    rv, tv = np.asarray(rvecs, np.float64), np.asarray(tvecs, np.float64)
    if rv.shape != (len(objs), 3) or tv.shape != (len(objs), 3):
        raise ValueError(f"rvecs and tvecs must have shape ({len(objs)}, 3), got {rv.shape} and {tv.shape}")
    if not (np.all(np.isfinite(rv)) and np.all(np.isfinite(tv))):
        raise ValueError("rvecs and tvecs must be finite (the true board-to-left poses)")
    if not (np.isfinite(sigma_px) and sigma_px > 0):
        raise ValueError(f"sigma_px must be a positive pixel standard deviation, got {sigma_px!r}")
    probs = []
    for cam in cams:
        K, dist = check_intrinsics(np.asarray(cam.K), np.asarray(cam.dist))
        _, lr = check_layers(cam.port.layers)
        probs.append(MonoProblem(objs, imgs, K, dist, lr))
    pl, pr = probs
    n1, n2 = pl.nb, pr.nb
    blocks = [_block_of(cam, p.K) for cam, p in zip(cams, probs, strict=True)]
    R = np.asarray(rig.R, np.float64)
    y = np.concatenate(
        [blocks[0], blocks[1], np.asarray(flatport.rvec_from_rotation(R)), np.asarray(rig.t, np.float64)]
        + [pl.pack(blocks[0], np.concatenate([rv, tv], 1))[n1:]]
    )
    mask = np.zeros(len(y), bool)
    for offset, p, free in ((0, pl, free_left), (n1, pr, free_right)):
        for g in free:
            names = [f"thickness{i}" for i in range(p.L)] if g == "thickness" else [g]
            for h in names:
                if h not in p.groups:
                    raise ValueError(
                        f"free: unknown group {g!r}; use normal, distance, ratio, thickness, intrinsics"
                    )
                mask[[offset + i for i in p.groups[h]]] = True
    mask[n1 + n2 : n1 + n2 + 6 + 6 * pl.V] = True
    args = as_jnp(
        y, mask, pl.obj, pl.img, pr.img, pl.w, pr.w, pl.K, pl.dist, pl.s_valid, pl.layer_ratios,
        pr.K, pr.dist, pr.s_valid, pr.layer_ratios,
    )  # fmt: skip
    J = jacobian("stereo", y, args)
    extra = _rig_names(n1 + n2)
    return covariance(
        J, mask, float(sigma_px), [("left_", 0, pl.L, y[:n1]), ("right_", n1, pr.L, y[n1 : n1 + n2])], extra
    )
