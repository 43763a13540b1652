"""`calibrate_stereo`: two housings and right_from_left from synchronised views of one target.

Each camera is first calibrated alone (`calibrate_housing`, with its model selection); the rig's (R, t) starts
from the per-view relative poses (rotation average by SVD, mean translation); then one joint LM refines both
ports (the groups each mono calibration determined, plus those it held only as not significant), (R, t) and
the board poses (board-to-left); each such group is tested again by BIC on the joint fit and held if it still
does not pay for itself.
"""

import dataclasses
import time
from typing import NamedTuple

import numpy as np

import flatport

from ._calib_problem import CalibProblem
from ._housing import calibrate_housing
from ._init import rotations_from_rvecs
from ._params import PortParams, flatten, get_group, group_size, intrinsics_offsets, with_group
from ._problem import check_intrinsics, check_layers, check_positive, check_views
from ._rig import StereoRig

SIDES = ("left", "right")
PREFIXES = ("left_", "right_")
# names of right_from_left's (rvec, t) in the reported uncertainty
RIG_NAMES = tuple(f"rig_rvec{i}" for i in range(3)) + tuple(f"rig_t{i}" for i in range(3))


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


class JointStart(NamedTuple):
    """The joint problem (two cameras), its start y0 (from the mono results), the free groups per camera,
    the (camera, group) pairs to test again by BIC, the corner weights per camera (mono inliers) and the
    number of observations they keep."""

    prob: object
    y0: object
    free: dict
    retest: list
    weights: tuple
    n_obs: float


class JointFit(NamedTuple):
    """A joint fit, its free mask and its pixel sigma."""

    fit: object
    mask: object
    sigma: float


def _average_rotation(Rs):
    u, _, vt = np.linalg.svd(np.sum(Rs, axis=0))
    R = u @ vt
    if np.linalg.det(R) < 0:
        R = u @ np.diag([1, 1, -1]) @ vt
    return R


def rig_start(res_l, res_r):
    """right_from_left (R, t) from the per-view relative poses of two mono fits: rotation average by SVD,
    mean translation."""
    Rl = np.asarray(rotations_from_rvecs(np.asarray(res_l.rvecs)))
    Rr = np.asarray(rotations_from_rvecs(np.asarray(res_r.rvecs)))
    R = _average_rotation([b @ a.T for a, b in zip(Rl, Rr, strict=True)])
    t = np.mean([tr - R @ tl for tl, tr in zip(res_l.tvecs, res_r.tvecs, strict=True)], axis=0)
    return R, t


def _pad_mask(inliers, M):
    out = np.zeros((len(inliers), M))
    for v, m in enumerate(inliers):
        out[v, : len(m)] = m
    return out


def _inlier_weights(w, inliers, V):
    """Padding weights (V_pad, M) times a camera's inlier masks (one (M_i,) bool per real view)."""
    w = w.copy()
    w[:V] *= _pad_mask(inliers, w.shape[1])
    return w


def joint_start(prob, monos, R, t):
    """`JointStart` of a two-camera problem from the mono results (ports, intrinsics, left board poses,
    verdicts, inliers) and the rig start (R, t)."""
    res_l = monos[0]
    y0 = prob.params(
        [PortParams.from_port(r.camera.port) for r in monos],
        np.concatenate([res_l.rvecs, res_l.tvecs], 1),
        cam_from_ref=[np.concatenate([np.asarray(flatport.rvec_from_rotation(R)), t])],
        intrinsics=[intrinsics_offsets(r.camera.K, K) for r, K in zip(monos, prob.K, strict=True)],
    )
    free = {c: list(r.determined) for c, r in enumerate(monos)}
    # A group one camera alone could not show to matter (BIC) may matter for the rig: the joint views pin the
    # ports several times better. It is freed here and tested again on the joint fit.
    retest = [
        (c, g)
        for c, r in enumerate(monos)
        for g, (_, why) in r.held.items()
        if why.startswith("not significant")
    ]
    for c, g in retest:
        free[c].append(g)
    weights = tuple(_inlier_weights(w, r.inliers, prob.V) for w, r in zip(prob.w, monos, strict=True))
    return JointStart(prob, y0, free, retest, weights, 2 * sum(w.sum() for w in weights))


def _sigma(joint, fit, mask):
    return float(np.sqrt(fit.ssr / max(joint.n_obs - flatten(mask).sum(), 1)))


def joint_full(joint):
    """`JointFit` of both ports' free groups, the rig and the board poses, from the joint start."""
    mask = joint.prob.mask(joint.free)
    fit = joint.prob.fit(joint.y0, mask, joint.weights)
    return JointFit(fit, mask, _sigma(joint, fit, mask))


def joint_select(joint, full):
    """Test each group of `joint.retest` by BIC on the joint fit (held back at its mono value, refitted
    loosely); hold those that do not pay for themselves and refit. Returns (`JointFit`, tests)."""
    prob, fit, mask, sigma = joint.prob, full.fit, full.mask, full.sigma
    tests, drop = [], []
    for c, g in joint.retest:
        y = prob.hold(fit.params, [g], joint.y0, c)  # back at the value the mono fit held it at (the nominal)
        fit_r = prob.fit(y, with_group(mask, g, False, c), joint.weights, loose=True)
        dchi2 = (fit_r.ssr - fit.ssr) / sigma**2
        keep = bool(dchi2 > group_size(g) * np.log(joint.n_obs))
        tests.append(dict(camera=SIDES[c], group=g, test="BIC (joint)", delta_chi2=float(dchi2), kept=keep))
        if not keep:
            drop.append((c, g))
    if not drop:
        return full, tests
    y = fit.params
    for c, g in drop:
        y = prob.hold(y, [g], joint.y0, c)
        mask = with_group(mask, g, False, c)
    fit = prob.fit(y, mask, joint.weights)
    return JointFit(fit, mask, _sigma(joint, fit, mask)), tests


def joint_uncertainty(joint, jf):
    """`Uncertainty` of both ports (left_*/right_*) and the rig (rig_rvec*, rig_t*), and the rig rotation's
    angular std [deg]."""
    unc = joint.prob.uncertainty(jf.fit.params, jf.mask, jf.sigma, joint.weights, PREFIXES, [RIG_NAMES])
    rot = [unc.names.index(f"rig_rvec{i}") for i in range(3)]
    return unc, float(np.degrees(np.sqrt(np.trace(unc.covariance[np.ix_(rot, rot)]))))


def stereo_result(joint, jf, tests, unc, rotation_std_deg, monos, timings):
    """The `StereoResult` of the final joint fit (RMS figures from unit weights on the inlier corners)."""
    prob, fit = joint.prob, jf.fit
    rig_pose = np.asarray(fit.params.cam_from_ref[0])
    rig = StereoRig(
        prob.camera(fit.params, 0),
        prob.camera(fit.params, 1),
        np.asarray(flatport.rotation_from_rvec(rig_pose[:3])),
        rig_pose[3:].copy(),
    )
    V = prob.V
    raw = prob.raw_residual_norms(fit.params)
    inl = np.stack([w[:V] > 0 for w in joint.weights])
    per_view = np.sqrt(np.sum(raw**2 * inl, axis=2) / np.maximum(inl.sum(axis=2), 1)).T
    rms_lr = [float(np.sqrt(np.sum(raw[k][inl[k]] ** 2) / inl[k].sum())) for k in range(2)]
    rvecs, tvecs = prob.poses(fit.params)
    return StereoResult(
        rig=rig,
        rms=float(np.sqrt(np.sum(raw[inl] ** 2) / inl.sum())),
        rms_left=rms_lr[0],
        rms_right=rms_lr[1],
        per_view_rms=per_view,
        sigma_px=jf.sigma,
        std=dict(unc.std),
        rotation_std_deg=rotation_std_deg,
        corr_names=unc.names,
        corr=unc.corr,
        rvecs=rvecs,
        tvecs=tvecs,
        success=fit.success,
        result=fit.result_name,
        num_steps=fit.steps,
        timings=timings,
        left=monos[0],
        right=monos[1],
        determined={
            SIDES[c]: tuple(g for g in prob.group_names(c) if np.ravel(get_group(jf.mask, g, c))[0])
            for c in range(2)
        },
        model_tests=tests,
    )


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

    Stages: each camera alone (`calibrate_housing`) -> `rig_start` -> `joint_start` -> `joint_full` ->
    `joint_select` -> `joint_uncertainty` -> `stereo_result`.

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
    ratio = check_positive(ratio, "ratio", "n_water / n_air, e.g. 1.333; None estimates it")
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
    prob = CalibProblem(objs, (imgs_l, imgs_r), (K1, K2), (dist1, dist2), (lr1, lr2))
    joint = joint_start(prob, (res_l, res_r), *rig_start(res_l, res_r))
    say("joint refinement of both ports, the rig and the board poses")
    t1 = time.perf_counter()
    jf, tests = joint_select(joint, joint_full(joint))
    t_joint = time.perf_counter() - t1
    unc, rot_std = joint_uncertainty(joint, jf)
    timings = dict(mono=t_mono, joint=t_joint, total=time.perf_counter() - t0)
    return stereo_result(joint, jf, tests, unc, rot_std, (res_l, res_r), timings)
