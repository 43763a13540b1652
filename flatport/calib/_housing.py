"""`calibrate_housing`: the port (normal, distance, ratio, layer thicknesses) and the board poses of one camera
from views of a known target, by Levenberg–Marquardt (Optimistix) on refractive reprojection residuals.

Stages: pinhole DLT poses per view -> coarse search over d (normal on the axis, r nominal; poses and d free)
-> full model -> [robust: Huber IRLS with a MAD scale, then rejection of corners beyond the chi^2(2) 99.99 %
quantile] -> model selection (`_model_select`) -> uncertainties from the exact Jacobian.
"""

import time

import equinox as eqx
import numpy as np

from ._calib_problem import views_and_problem
from ._init import distance_grid, initial_poses, plane_frame, rotations_from_rvecs
from ._model_select import select_model
from ._params import CameraParams, PortParams, flatten, natural_values
from ._result import HousingResult

NOMINAL_RATIO = 1.333  # sea or fresh water behind air
# Minimum spread of the board orientations [deg]: with all boards parallel (to each other, hence to the
# port in practice) d, r and the normal cannot be separated.
MIN_ORIENTATION_SPREAD_DEG = 3.0
HUBER_K = 2.0  # in units of sigma, on the per-corner residual norm
REJECT_CHI2 = 18.42  # chi^2(2) quantile 0.9999: a clean corner is rejected once in 10^4
IRLS_PASSES = 3
REJECT_PASSES = 4  # at most this many refit / re-test rounds of the chi^2 rejection
RAYLEIGH_MEDIAN = 1.1774  # median of |N(0, I_2)|, to turn the median residual norm into sigma


def _orientation_spread_deg(normals):
    c = np.clip(np.abs(normals @ normals.T), -1.0, 1.0)
    return float(np.degrees(np.arccos(c.min())))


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


def _mad_sigma(e, mask):
    """Per-coordinate pixel sigma from the median residual norm of the masked corners."""
    return max(float(np.median(e[mask])) / RAYLEIGH_MEDIAN, 1e-12)


def _robust_weights(prob, fit):
    """Huber IRLS weights (V, M) from a fit's unweighted residuals (every corner, whatever weights the fit
    used), and the MAD sigma (weights applied to residuals as sqrt)."""
    e = prob.raw_residual_norms(fit.params)[0]
    real = prob.w[0][: prob.V] > 0
    sigma = _mad_sigma(e, real)
    wt = np.where(e <= HUBER_K * sigma, 1.0, HUBER_K * sigma / np.maximum(e, 1e-300))
    w = prob.w[0].copy()
    w[: prob.V] *= np.sqrt(wt)
    return w, sigma, e


def calibrate_housing(
    object_points,
    image_points,
    K,
    dist,
    *,
    ratio=None,
    layers=(),
    fix=(),
    robust=False,
    refine_intrinsics=False,
    select=True,
    nominal_ratio=NOMINAL_RATIO,
    nominal_distance=None,
    progress=None,
    lm_tolerances=None,
):
    """Calibrate one flat-port housing from views of a known target.

    Args:
        object_points: list of (M_i, 3) target points [m] per view (board frame; need not be planar).
        image_points: list of (M_i, 2) detected pixels per view (OpenCV convention), row-matched.
        K: (3, 3) in-air intrinsics; dist: OpenCV distortion (length 0, 4, 5 or 8) from the in-air step.
        ratio: n_water / n_air if known (then held); None estimates it (start and nominal: `nominal_ratio`).
        layers: ((thickness [m], ratio), ...) slabs between the first interface and the water, in order; the
            thicknesses are estimated starting from these values, the ratios held.
        fix: groups held at their start values: "normal" (along the optical axis), "distance", "ratio",
            "thickness" or "thickness<i>", "intrinsics".
        robust: down-weight and reject gross outliers (Huber IRLS + chi^2 rejection).
        refine_intrinsics: also estimate fx, fy, cx, cy (distortion held).
        select: run the model selection (hold what the views do not determine); False keeps every free group.
        nominal_distance: value at which d is held if the views do not determine it (default: its estimate).
        progress: optional callable(str) told about each stage.
        lm_tolerances: `LMTolerances` of the solver's stopping test (default: the measured defaults).
    Returns:
        `HousingResult`.
    Raises:
        ValueError: too few views or corners, mismatched shapes, non-finite corners, all boards parallel.
    """
    say = progress or (lambda _msg: None)
    timings = {}
    t0 = time.perf_counter()
    prob, thick0 = views_and_problem(object_points, image_points, K, dist, layers, lm_tolerances)
    L = prob.n_layers()
    fixed = _parse_fix(fix, L, ratio)
    r0 = float(ratio) if ratio is not None else float(nominal_ratio)
    poses0, _, kept = initial_poses(
        prob.objs, prob.imgs[0], prob.K[0], prob.dist[0], r0, np.sqrt(prob.s_valid[0])
    )
    # robust: the start (coarse search, first full fit) leaves out the pinhole fit's gross outliers; every
    # corner is tested again against the refractive fit below
    w_start = None
    if robust:
        w_start = prob.w[0].copy()
        for v, k in enumerate(kept):
            w_start[v, : len(k)] *= k
    timings["init_poses"] = time.perf_counter() - t0

    # coarse search over d: normal on the axis, r nominal, only d and the poses free
    t1 = time.perf_counter()
    say("coarse search over the port distance")
    best, steps = None, 0
    for d in distance_grid(poses0, prob.objs):
        fit = prob.fit(
            prob.params([PortParams.from_values([0, 0, 1], d, r0, thick0)], poses0),
            prob.mask(["distance"]),
            w_start,
            loose=True,
        )
        steps += fit.steps
        if np.isfinite(fit.ssr) and (best is None or fit.ssr < best.ssr):
            best = fit
    timings["coarse_search"] = time.perf_counter() - t1

    candidates = ["normal", "distance", "ratio"] + [f"thickness{i}" for i in range(L)]
    if refine_intrinsics:
        candidates.append("intrinsics")
    free = [g for g in candidates if g not in fixed]
    t2 = time.perf_counter()
    say(f"full model: {', '.join(free)} and {prob.V} board poses")
    fit = prob.fit(best.params, prob.mask(free), w_start)
    steps += fit.steps
    weights = prob.w[0]
    inl = prob.w[0][: prob.V] > 0
    if robust:
        for _ in range(IRLS_PASSES):
            weights, sigma_r, e = _robust_weights(prob, fit)
            fit = prob.fit(fit.params, prob.mask(free), weights, loose=True)
            steps += fit.steps
        _, sigma_r, e = _robust_weights(prob, fit)
        real = prob.w[0][: prob.V] > 0
        inl = (e <= np.sqrt(REJECT_CHI2) * sigma_r) & real
        # The Huber fit is still pulled by the outliers, so its threshold also catches clean corners; refit
        # on the inliers and re-test every corner against the refit until the set stops changing.
        for k in range(REJECT_PASSES):
            weights = prob.w[0].copy()
            weights[: prob.V] = inl
            fit = prob.fit(fit.params, prob.mask(free), weights)
            steps += fit.steps
            e = prob.raw_residual_norms(fit.params)[0]
            sigma_r = _mad_sigma(e, inl)
            new = (e <= np.sqrt(REJECT_CHI2) * sigma_r) & real
            if np.array_equal(new, inl) or k == REJECT_PASSES - 1:
                break  # inl stays the set the last fit used
            inl = new
        say(f"robust: {int((~inl & real).sum())} corners rejected")
    timings["full_model"] = time.perf_counter() - t2
    _check_orientations(prob, fit.params)

    n_used = int(2 * weights[weights > 0].size)
    sigma = np.sqrt(fit.ssr / max(n_used - int(flatten(prob.mask(free)).sum()), 1))
    held = {}
    tests = []
    # the nominal model: normal on the axis, r nominal, d as fitted (or nominal_distance), the start's
    # thicknesses, K0
    log_d = np.log(nominal_distance) if nominal_distance is not None else fit.params.port_of(0).log_distance
    nominal_port = PortParams(np.zeros(2), np.array(log_d), np.log(r0), np.log(np.maximum(thick0, 1e-300)))
    nominal = eqx.tree_at(lambda p: p.cameras[0], fit.params, CameraParams(nominal_port, np.zeros(4)))
    if select:
        t3 = time.perf_counter()
        say("model selection")
        nat = natural_values(fit.params)
        fit, free, reasons, tests = select_model(prob, fit, free, nominal, weights, sigma, nat)
        sigma = np.sqrt(fit.ssr / max(n_used - int(flatten(prob.mask(free)).sum()), 1))
        nat_final = natural_values(fit.params)
        for g, why in reasons.items():
            held[g] = (_group_value(g, nat_final), why)
        timings["model_selection"] = time.perf_counter() - t3
    for g in sorted(fixed):
        held[g] = (_group_value(g, natural_values(fit.params)), "fixed by the caller")

    t4 = time.perf_counter()
    unc = prob.uncertainty(fit.params, prob.mask(free), sigma, weights)
    timings["uncertainty"] = time.perf_counter() - t4
    timings["total"] = time.perf_counter() - t0
    timings["lm_steps_before_selection"] = steps

    raw = prob.raw_residual_norms(fit.params)[0]
    per_view = np.array([np.sqrt(np.mean(raw[v][inl[v]] ** 2)) for v in range(prob.V)])
    rms = float(np.sqrt(np.sum(raw[inl] ** 2) / inl.sum()))
    rvecs, tvecs = prob.poses(fit.params)
    return HousingResult(
        camera=prob.camera(fit.params),
        rvecs=rvecs,
        tvecs=tvecs,
        rms=rms,
        per_view_rms=per_view,
        sigma_px=float(sigma),
        std=dict(unc.std),
        normal_std_deg=unc.normal_deg.get("", float("nan")),
        corr_names=unc.names,
        corr=unc.corr,
        held=held,
        determined=tuple(free),
        model_tests=tests,
        success=fit.success,
        result=fit.result_name,
        result_code=fit.code,
        num_steps=fit.steps,
        inliers=[inl[v][: len(prob.objs[v])] for v in range(prob.V)],
        timings=timings,
        uncertainty=unc,
    )


def _check_orientations(prob, params):
    """ValueError if every (planar) board has the same orientation in the refractive fit. Checked on the
    fitted poses: pinhole poses of parallel boards seen through a port look tilted by several degrees."""
    if not all(plane_frame(o)[2] < 1e-6 for o in prob.objs):
        return
    rvecs, _ = prob.poses(params)
    Rs = np.asarray(rotations_from_rvecs(rvecs))
    normals = np.array([R @ plane_frame(o)[1][:, 2] for R, o in zip(Rs, prob.objs, strict=True)])
    spread = _orientation_spread_deg(normals)
    if spread < MIN_ORIENTATION_SPREAD_DEG:
        raise ValueError(
            f"degenerate views: all {prob.V} boards have the same orientation (spread {spread:.2f} deg < "
            f"{MIN_ORIENTATION_SPREAD_DEG} deg), so distance, ratio and normal cannot be separated; tilt the "
            "board by 20-40 degrees in different directions in some views"
        )


def _group_value(g, nat):
    v = nat[g]
    return v.tolist() if isinstance(v, np.ndarray) else v
