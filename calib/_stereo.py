"""`calibrate_stereo`: two housings and right_from_left from synchronised views of one target, the two-camera
case of `calibrate_rig` (cameras "left" and "right", a port each, one joint fit and model selection).

Each camera calibrated alone (`calibrate_housing`) is still available as `StereoResult.left` / `.right`,
computed when first read: the joint fit no longer needs them.
"""

import dataclasses
import functools
from collections.abc import Mapping, Sequence

import numpy as np

from flatport._typing import ArrayLike, Real, ViewPixels, ViewPoints

from ._housing import calibrate_housing
from ._options import CalibOptions, calib_options
from ._problem import check_intrinsics, check_layers, check_positive, check_views
from ._report import FitReport
from ._rig import StereoRig, entry
from ._rig_fit import calibrate_rig
from ._threads import single_threaded_blas

SIDES = ("left", "right")
PREFIXES = ("left_", "right_")
# names of right_from_left's (rvec, t) in the reported uncertainty
RIG_NAMES = tuple(f"rig_rvec{i}" for i in range(3)) + tuple(f"rig_t{i}" for i in range(3))
_RIG_KEYS = dict(
    zip([f"right_rvec{i}" for i in range(3)] + [f"right_t{i}" for i in range(3)], RIG_NAMES, strict=True)
)
# StereoResult's fields that are the joint fit's (`RigResult`'s) own, under the same names
_AS_FITTED = ("rms", "sigma_px", "corr", "rvecs", "tvecs", "success", "result", "num_steps", "timings")


@dataclasses.dataclass
class StereoResult(FitReport):
    """Outcome of `calibrate_stereo`.

    rig: the `StereoRig` (left, right cameras; R, t with x_right = R x_left + t); rms, rms_left, rms_right [px];
    per_view_rms: (V, 2) [px]; sigma_px; std: {name: std} (left_*/right_* port parameters in natural units,
    rig_rvec0..2 [rad], rig_t0..2 [m]); rotation_std_deg; corr_names, corr; rvecs, tvecs: board-to-left;
    determined: the groups free in the joint fit per camera; held: per camera {group: (value, reason)};
    model_tests: the joint model selection's tests; verdicts: {"left"/"right": {group: `Verdict`}} of the
    joint fit (as in mono: determined, at_bound, not_determined, held); warnings: implausible estimates
    ("left: ..."); rig_result: the `RigResult` of the joint fit; left, right (properties): each camera
    calibrated alone, computed on first access.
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
    determined: dict = dataclasses.field(default_factory=dict)
    held: dict = dataclasses.field(default_factory=dict)
    model_tests: list = dataclasses.field(default_factory=list)
    verdicts: dict = dataclasses.field(default_factory=dict)
    warnings: list = dataclasses.field(default_factory=list)
    rig_result: object = dataclasses.field(default=None, repr=False)
    _alone: object = dataclasses.field(default=None, repr=False)

    @property
    def R(self):
        return self.rig.R

    @property
    def t(self):
        return self.rig.t

    @functools.cached_property
    def _alone_results(self):
        return self._alone()

    left = entry(
        "_alone_results", 0, "The left camera calibrated alone (`HousingResult`), computed on first access."
    )
    right = entry(
        "_alone_results", 1, "The right camera calibrated alone (`HousingResult`), computed on first access."
    )


@single_threaded_blas
def calibrate_stereo(
    object_points: ViewPoints,
    image_points_left: ViewPixels,
    image_points_right: ViewPixels,
    K1: Real[ArrayLike, "3 3"],
    dist1: Real[ArrayLike, " _"],
    K2: Real[ArrayLike, "3 3"],
    dist2: Real[ArrayLike, " _"],
    options: CalibOptions | None = None,
    *,
    layers_left: Sequence[tuple[float, float]] = (),
    layers_right: Sequence[tuple[float, float]] = (),
    shared_port: bool = False,
    priors: Mapping[str, Mapping[str, tuple[float, float]]] | None = None,
    **overrides: object,
) -> StereoResult:
    """Calibrate a rig of two flat-port housings.

    Args:
        object_points: list of (M_i, 3) target points per view, seen by both cameras.
        image_points_left, image_points_right: lists of (M_i, 2) pixels per view, row-matched to object_points.
        K1, dist1, K2, dist2: in-air intrinsics of the left and right camera.
        options: a `CalibOptions` (None: its defaults); calibrate_stereo reads ratio, fix, robust and progress,
            for both cameras, described there; **overrides: those fields by name, put in on top of `options`.
        layers_left, layers_right: each camera's slabs ((thickness [m], ratio), ...), as `CalibOptions.layers`.
        shared_port: both cameras behind one interface (one photo pair through a tank wall), the port
            "shared" in the left camera's frame, its slabs layers_left (layers_right must then be the same or
            empty); else a port each ("left", "right").
        priors: {port: {group: (mean, sd)}} as `calibrate_rig` takes them (ports "left"/"right" or "shared").
    Returns:
        `StereoResult` (its `.rig` can be saved and given to the triangulation).
    """
    opt = calib_options(options, overrides, "calibrate_stereo")
    ratio = check_positive(opt.ratio, "ratio", "n_water / n_air, e.g. 1.333; None estimates it")
    objs, imgs_l = check_views(object_points, image_points_left, "object_points", "image_points_left")
    _, imgs_r = check_views(object_points, image_points_right, "object_points", "image_points_right")
    K1, dist1 = check_intrinsics(K1, dist1, "K1", "dist1")
    K2, dist2 = check_intrinsics(K2, dist2, "K2", "dist2")
    tl, rl = check_layers(layers_left)
    tr, rr = check_layers(layers_right)
    if shared_port and len(tr) and not (np.array_equal(tl, tr) and np.array_equal(rl, rr)):
        raise ValueError(
            "layers_right: with shared_port=True both cameras look through one stack; give it as layers_left"
        )
    res = calibrate_rig(
        {"left": (K1, dist1), "right": (K2, dist2)},
        [{"left": (o, a), "right": (o, b)} for o, a, b in zip(objs, imgs_l, imgs_r, strict=True)],
        opt,
        layers=layers_left if shared_port else {"left": layers_left, "right": layers_right},
        ratio=ratio,
        shared_port=bool(shared_port),
        priors=priors,
    )

    def alone():
        quiet = dataclasses.replace(opt, ratio=ratio, progress=None)  # (each camera alone is not reported)
        return (
            calibrate_housing(objs, imgs_l, K1, dist1, quiet, layers=layers_left),
            calibrate_housing(objs, imgs_r, K2, dist2, quiet, layers=layers_right),
        )

    names = tuple(_RIG_KEYS.get(n, n) for n in res.corr_names)
    rot = [names.index(f"rig_rvec{i}") for i in range(3)]
    cov = res.uncertainty.covariance
    return StereoResult(
        rig=res.stereo_rig("left", "right"),
        rms_left=res.rms_per_camera["left"],
        rms_right=res.rms_per_camera["right"],
        per_view_rms=res.per_frame_rms,
        std={_RIG_KEYS.get(k, k): v for k, v in res.std.items()},
        rotation_std_deg=float(np.degrees(np.sqrt(np.trace(cov[np.ix_(rot, rot)])))),
        corr_names=names,
        determined=dict(res.determined),
        held=dict(res.held),
        model_tests=[dict(t, camera=t["port"]) for t in res.model_tests],
        verdicts=dict(res.verdicts),
        warnings=list(res.warnings),
        rig_result=res,
        _alone=alone,
        **{f: getattr(res, f) for f in _AS_FITTED},
    )
