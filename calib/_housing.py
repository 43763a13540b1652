"""`calibrate_housing`: the port (normal, distance, ratio, layer thicknesses) and the board poses of one camera
from views of a known target, by Levenberg–Marquardt (Optimistix) on refractive reprojection residuals.

A pipeline of the stages in `_stages`: start -> coarse (the multi-start over the coplanarity axis, the
optical axis and tilted normals) -> full -> [robust] -> [select] -> uncertainty -> verdicts -> result.
"""

import contextlib
import time

from flatport._typing import ArrayLike, Real, ViewPixels, ViewPoints

from . import _stages as stages
from ._calib_problem import views_and_problem
from ._options import CalibOptions, calib_options
from ._problem import check_positive, check_ratios
from ._result import HousingResult
from ._threads import single_threaded_blas


def _parse_fix(fix, n_layers, ratio):
    names = {"normal", "distance", "ratio", "thickness", "intrinsics"} | {
        f"thickness{i}" for i in range(n_layers)
    }
    out = set()
    for f in fix:
        if f not in names:
            raise ValueError(f"fix: unknown parameter {f!r}; choose from {sorted(names)}")
        out |= {f"thickness{i}" for i in range(n_layers)} if f == "thickness" else {f}
    if ratio is not None:
        out.add("ratio")
    return out


def _free_groups(n_layers, fixed, refine_intrinsics):
    candidates = ["normal", "distance", "ratio"] + [f"thickness{i}" for i in range(n_layers)]
    if refine_intrinsics:
        candidates.append("intrinsics")
    return [g for g in candidates if g not in fixed]


@contextlib.contextmanager
def _timed(timings, name):
    t0 = time.perf_counter()
    yield
    timings[name] = time.perf_counter() - t0


@single_threaded_blas
def calibrate_housing(
    object_points: ViewPoints,
    image_points: ViewPixels,
    K: Real[ArrayLike, "3 3"],
    dist: Real[ArrayLike, " _"],
    options: CalibOptions | None = None,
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
    Returns:
        `HousingResult`.
    Raises:
        ValueError: no views, too few corners, mismatched shapes, non-finite corners; views whose information
            does not determine the board poses, or the free groups left after the selection (the message
            names the rank, the condition and what is missing). One view of a non-planar target is enough;
            boards all parallel are a warning in the result, not an error.
        TypeError: a keyword that is not a `CalibOptions` field (naming it), `options` of another type.
    """
    # (The body is the stage pipeline, read top to bottom.)
    opt = calib_options(options, overrides, "calibrate_housing")
    say = opt.progress or (lambda _msg: None)
    ratio, r0 = check_ratios(opt.ratio, opt.nominal_ratio)
    nominal_distance = check_positive(opt.nominal_distance, "nominal_distance", "metres")
    timings = {}
    t0 = time.perf_counter()
    prob, thick0 = views_and_problem(object_points, image_points, K, dist, opt.layers, opt.lm_tolerances)
    fixed = _parse_fix(opt.fix, prob.n_layers(), ratio)
    start = stages.start(prob, r0, opt.robust)
    timings["init_poses"] = time.perf_counter() - t0
    with _timed(timings, "coarse_search"):
        say("start: port axis from coplanarity, short fits over normals and distances")
        coarse = stages.coarse(prob, start, r0, thick0, free_normal="normal" not in fixed)
        fit, steps = coarse.fit, coarse.steps
    free = _free_groups(prob.n_layers(), fixed, opt.refine_intrinsics)
    with _timed(timings, "full_model"):
        say(f"full model: {', '.join(free)} and {prob.V} board poses")
        fit = stages.full(prob, fit, free, start.weights, restart_distance=coarse.restart_distance)
        steps += fit.steps
        weights, inliers = prob.w[0], prob.w[0][: prob.V] > 0
        if opt.robust:
            fit, weights, inliers, robust_steps = stages.robust(prob, fit, free, coarse.restart_distance)
            steps += robust_steps
            say(f"robust: {int((~inliers & (prob.w[0][: prob.V] > 0)).sum())} corners rejected")
    parallel = stages.check_orientations(prob, fit.params)
    sigma = stages.noise_sigma(prob, fit, free, weights)
    held, tests = {}, []
    if opt.select:
        with _timed(timings, "model_selection"):
            say("model selection")
            nominal = stages.nominal(fit.params, r0, thick0, nominal_distance)
            fit, free, held, tests = stages.select(prob, fit, free, nominal, weights, sigma)
            sigma = stages.noise_sigma(prob, fit, free, weights)
    held.update((g, "fixed by the caller") for g in sorted(fixed))
    with _timed(timings, "uncertainty"):
        unc = stages.uncertainty(prob, fit, free, sigma, weights)
    with _timed(timings, "verdicts"):
        verdicts, warnings = stages.verdicts(
            prob, fit, free, held, weights, sigma, unc, thick0, r0, extra_warnings=[parallel]
        )
    timings["total"] = time.perf_counter() - t0
    timings["lm_steps_before_selection"] = steps
    return stages.result(
        prob, fit, free, held, tests, sigma, inliers, unc, timings, coarse.port_start, verdicts, warnings
    )
