"""`calibrate_housing`: the port (normal, distance, ratio, layer thicknesses) and the board poses of one camera
from views of a known target, by Levenberg–Marquardt (Optimistix) on refractive reprojection residuals.

A front door to the one calibration pipeline (`_rig_fit.calibrate`): a housing is the rig of one camera,
named `MONO`, behind one port of that name. Its `HousingResult` is that rig's record with the port's names
unprefixed: std "distance" (not "camera_distance"), verdicts and held by group, warnings without the port.
"""

import numpy as np

import flatport
from flatport._typing import ArrayLike, Real, ViewPixels, ViewPoints

from ._calib_problem import CalibProblem
from ._identify import check_poses_determined, collinear_views
from ._init import distance_grid, initial_poses, plane_frame
from ._options import CalibOptions, calib_options
from ._params import PortParams
from ._problem import check_intrinsics, check_layers, check_ratios, check_views
from ._result import HousingResult
from ._rig_fit import calibrate
from ._threads import single_threaded_blas
from ._uncertainty import Uncertainty

MONO = "camera"  # the one camera's (and port's) name in the rig a housing is; priors are keyed by it
# Minimum spread of the board orientations [deg]: with all boards parallel (to each other, hence to the
# port in practice) d, r and the normal are nearly inseparable (a warning; the information decides what is
# held).
MIN_ORIENTATION_SPREAD_DEG = 3.0


@single_threaded_blas
def calibrate_housing(
    object_points: ViewPoints,
    image_points: ViewPixels,
    K: Real[ArrayLike, "3 3"],
    dist: Real[ArrayLike, " _"],
    options: CalibOptions | None = None,
    *,
    priors: dict | None = None,
    **overrides: object,
) -> HousingResult:
    """Calibrate one flat-port housing from views of a known target.

    Args:
        object_points: list of (M_i, 3) target points [m] per view (board frame; need not be planar).
        image_points: list of (M_i, 2) detected pixels per view (OpenCV convention), row-matched.
        K: (3, 3) in-air intrinsics; dist: OpenCV distortion (length 0, 4, 5 or 8) from the in-air step.
        options: a `CalibOptions` (None: its defaults): ratio, layers, fix, robust, select, nominal_ratio,
            progress, refine_intrinsics, nominal_distance, lm_tolerances, described there; **overrides: its
            fields by name (`ratio=1.333, fix=("normal",)`), put in on top of `options`.
        priors: {"camera": {group: (mean, sd)}} for what was measured (groups "distance" [m], "ratio",
            "thickness<i>" or "thickness" [m]), as `calibrate_rig` takes them: Gaussian terms in the same
            least squares.
    Returns:
        `HousingResult`.
    Raises:
        ValueError: no views, too few corners, mismatched shapes, non-finite corners; views whose information
            does not determine the board poses, or the free groups left after the selection (the message
            names the rank, the condition and what is missing). One view of a non-planar target is enough;
            boards all parallel are a warning in the result, not an error.
        TypeError: a keyword that is not a `CalibOptions` field (naming it), `options` of another type.
    """
    opt = calib_options(options, overrides, "calibrate_housing")
    objs, imgs = check_views(object_points, image_points)
    K, dist = check_intrinsics(K, dist)
    _refuse_lines(objs, imgs, K, dist, opt)
    frames = [{MONO: (o, p)} for o, p in zip(objs, imgs, strict=True)]
    out = calibrate({MONO: (K, dist)}, frames, opt, priors=priors)
    return _housing_result(out, objs)


def _refuse_lines(objs, imgs, K, dist, opt):
    """A view whose corners lie on a line does not fix its board's pose: the ValueError that names the views
    and the information's rank (`_identify.check_poses_determined`, at the pinhole start)."""
    if not collinear_views(objs):
        return
    thick, lr = check_layers(opt.layers)
    _, r0 = check_ratios(opt.ratio, opt.nominal_ratio)
    prob = CalibProblem(objs, (imgs,), (K,), (dist,), (lr,))
    poses, _, _ = initial_poses(objs, imgs, K, dist, r0, np.sqrt(prob.s_valid[0]))
    d = distance_grid(poses, objs)[0]
    check_poses_determined(prob, prob.params([PortParams.from_values([0.0, 0.0, 1.0], d, r0, thick)], poses))


def _unprefixed(name):
    return name.removeprefix(f"{MONO}_")


def _housing_result(out, objs):
    """The `HousingResult` of the one-camera rig's outcome (`_rig_fit.Calibrated`), its names unprefixed."""
    rec = out.rec
    u = rec.uncertainty
    unc = Uncertainty(
        tuple(_unprefixed(n) for n in u.names), {_unprefixed(k): v for k, v in u.std.items()}, u.corr,
        {_unprefixed(k): v for k, v in u.normal_deg.items()}, u.condition, u.covariance,
    )  # fmt: skip
    rec = rec._replace(uncertainty=unc, verdicts=rec.verdicts.get(MONO, {}))
    warnings = [w.removeprefix(f"{MONO}: ") for w in rec.warnings]
    parallel = _check_orientations(objs, rec.rvecs)
    rec = rec._replace(warnings=([parallel] if parallel else []) + warnings)
    rows = out.prob.inputs.rows[0]
    return HousingResult(
        **rec.shared_fields(),
        camera=out.prob.camera(out.fit.params),
        per_view_rms=rec.per_view_rms[:, 0],
        normal_std_deg=unc.normal_deg.get("", float("nan")),
        held={g: v for (_, g), v in out.held.items()},
        determined=tuple(out.free[0]),
        model_tests=[_mono_test(t) for t in out.tests],
        inliers=[out.inliers[0][v][r] for v, r in enumerate(rows)],
        start=out.start,
    )


def _mono_test(record):
    """A model test's record as a housing's: no port named, an identifiability test without its (NaN) delta."""
    out = {k: v for k, v in record.items() if k != "port"}
    if out.get("test") == "identifiability":
        out.pop("delta_chi2", None)
    return out


def _check_orientations(objs, rvecs):
    """A warning (or None) if two or more (planar) boards all have the same orientation in the refractive fit:
    then d, r and the normal are nearly inseparable (not refused: the information decides what is held, see
    the verdicts). Checked on the fitted poses: pinhole poses of parallel boards look tilted through a port."""
    if len(objs) < 2 or not all(plane_frame(o)[2] < 1e-6 for o in objs):
        return None
    Rs = flatport.rotations_from_rvecs(np.asarray(rvecs))
    normals = np.array([R @ plane_frame(o)[1][:, 2] for R, o in zip(Rs, objs, strict=True)])
    c = np.clip(np.abs(normals @ normals.T), -1.0, 1.0)
    spread = float(np.degrees(np.arccos(c.min())))
    if spread >= MIN_ORIENTATION_SPREAD_DEG:
        return None
    return (
        f"degenerate views: all {len(objs)} boards have the same orientation (spread {spread:.2f} deg < "
        f"{MIN_ORIENTATION_SPREAD_DEG} deg), so distance, ratio and normal are nearly inseparable; tilt the "
        "board by 20-40 degrees in different directions in some views"
    )
