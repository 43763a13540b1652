"""`calibrate_housing`: the port (normal, distance, ratio, layer thicknesses) and the board poses of one camera
from views of a known target, by Levenberg–Marquardt (Optimistix) on refractive reprojection residuals.

Stages: pinhole DLT poses per view -> start (`_start`: the coplanarity axis and the optical axis at several
distances; poses, then normal and d free, r nominal) -> identifiability of the poses (`_identify`) -> full
model -> [robust: Huber IRLS with a MAD scale, then rejection of corners beyond the chi^2(2) 99.99 %
quantile] -> model selection (`_model_select`) -> uncertainties from the exact Jacobian -> verdicts and
warnings (`_verdicts`).
"""

import time

import numpy as np

from flatport import _config  # noqa: F401

from ._identify import check_model_determined, check_poses_determined
from ._init import distance_grid, initial_poses, normalised_coords, plane_frame, rotations_from_rvecs
from ._model_select import assess, select_model
from ._mono import views_and_problem
from ._params import DISTANCE_FLOOR, distance_chart, natural_block, pack_block
from ._result import HousingResult
from ._start import axis_from_coplanarity, fit_off_the_floor, port_start, start_schedule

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
    e = prob.raw_residual_norms(fit.y)
    real = prob.w[: prob.V] > 0
    sigma = _mad_sigma(e, real)
    wt = np.where(e <= HUBER_K * sigma, 1.0, HUBER_K * sigma / np.maximum(e, 1e-300))
    w = prob.w.copy()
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
    Returns:
        `HousingResult`.
    Raises:
        ValueError: no views, too few corners, mismatched shapes, non-finite corners; views whose information
            does not determine the board poses, or (select=False) the free groups (the message names the
            rank, the condition and what is missing). One view of a non-planar target is enough.
    """
    say = progress or (lambda _msg: None)
    timings = {}
    t0 = time.perf_counter()
    prob, thick0 = views_and_problem(object_points, image_points, K, dist, layers)
    fixed = _parse_fix(fix, prob.L, ratio)
    r0 = float(ratio) if ratio is not None else float(nominal_ratio)
    poses0, _, kept = initial_poses(prob.objs, prob.imgs, prob.K, prob.dist, r0, np.sqrt(prob.s_valid))
    # robust: the start (coarse search, first full fit) leaves out the pinhole fit's gross outliers; every
    # corner is tested again against the refractive fit below
    w_start = None
    if robust:
        w_start = prob.w.copy()
        for v, k in enumerate(kept):
            w_start[v, : len(k)] *= k
    timings["init_poses"] = time.perf_counter() - t0

    # start: the port axis from coplanarity and short fits from several normals and distances (`_start`)
    t1 = time.perf_counter()
    say("start: port axis from coplanarity, short fits over normals and distances")
    start, steps = _port_start(prob, poses0, r0, thick0, w_start, "normal" not in fixed)
    best = start.payload
    check_poses_determined(prob, best.y, w_start)
    timings["coarse_search"] = time.perf_counter() - t1

    candidates = ["normal", "distance", "ratio"] + [f"thickness{i}" for i in range(prob.L)]
    if refine_intrinsics:
        candidates.append("intrinsics")
    free = [g for g in candidates if g not in fixed]
    t2 = time.perf_counter()
    say(f"full model: {', '.join(free)} and {prob.V} board poses")
    fit = _fit_floor(prob, best.y, free, w_start, False, start.best.distance0)
    steps += fit.steps
    weights = prob.w
    inl = prob.w[: prob.V] > 0
    if robust:
        for _ in range(IRLS_PASSES):
            weights, sigma_r, e = _robust_weights(prob, fit)
            fit = prob.fit(fit.y, prob.mask(free), weights, loose=True)
            steps += fit.steps
        _, sigma_r, e = _robust_weights(prob, fit)
        real = prob.w[: prob.V] > 0
        inl = (e <= np.sqrt(REJECT_CHI2) * sigma_r) & real
        # The Huber fit is still pulled by the outliers, so its threshold also catches clean corners; refit
        # on the inliers and re-test every corner against the refit until the set stops changing.
        for k in range(REJECT_PASSES):
            weights = prob.w.copy()
            weights[: prob.V] = inl
            fit = prob.fit(fit.y, prob.mask(free), weights)
            steps += fit.steps
            e = prob.raw_residual_norms(fit.y)
            sigma_r = _mad_sigma(e, inl)
            new = (e <= np.sqrt(REJECT_CHI2) * sigma_r) & real
            if np.array_equal(new, inl) or k == REJECT_PASSES - 1:
                break  # inl stays the set the last fit used
            inl = new
        say(f"robust: {int((~inl & real).sum())} corners rejected")
    timings["full_model"] = time.perf_counter() - t2
    parallel = _check_orientations(prob, fit.y)

    n_used = int(2 * weights[weights > 0].size)
    sigma = np.sqrt(fit.ssr / max(n_used - int(prob.mask(free).sum()), 1))
    held = {}
    tests = []
    nominal = fit.y[: prob.nb].copy()
    nominal[:2] = 0.0
    nominal[3] = np.log(r0)
    if nominal_distance is not None:
        nominal[2] = distance_chart(nominal_distance)
    nominal[4 : 4 + prob.L] = np.log(np.maximum(thick0, 1e-300))
    nominal[4 + prob.L :] = 0.0
    if select:
        t3 = time.perf_counter()
        say("model selection")
        nat = _natural(fit.y[: prob.nb], prob.L)
        fit, free, reasons, tests = select_model(
            prob, fit, free, nominal, weights, sigma, nat, natural=lambda y: _natural(y[: prob.nb], prob.L)
        )
        sigma = np.sqrt(fit.ssr / max(n_used - int(prob.mask(free).sum()), 1))
        nat_final = _natural(fit.y[: prob.nb], prob.L)
        for g, why in reasons.items():
            held[g] = (_group_value(g, nat_final), why)
        timings["model_selection"] = time.perf_counter() - t3
    for g in sorted(fixed):
        held[g] = (_group_value(g, _natural(fit.y[: prob.nb], prob.L)), "fixed by the caller")

    t4 = time.perf_counter()
    unc = prob.uncertainty(fit.y, prob.mask(free), sigma, weights)
    if any(not np.isfinite(unc.std.get(k, 0.0)) for k in unc.names) or not np.isfinite(
        unc.normal_deg.get("", 0.0)
    ):
        check_model_determined(prob, fit.y, free, weights)
    timings["uncertainty"] = time.perf_counter() - t4
    t5 = time.perf_counter()
    nat = _natural(fit.y[: prob.nb], prob.L)
    verdicts, warnings = assess(prob, fit, free, held, weights, sigma, unc, nat, thick0, r0)
    warnings = [parallel, *warnings] if parallel else warnings
    for w in warnings:
        say(f"warning: {w}")
    timings["verdicts"] = time.perf_counter() - t5
    timings["total"] = time.perf_counter() - t0
    timings["lm_steps_before_selection"] = steps

    raw = prob.raw_residual_norms(fit.y)
    per_view = np.array([np.sqrt(np.mean(raw[v][inl[v]] ** 2)) for v in range(prob.V)])
    rms = float(np.sqrt(np.sum(raw[inl] ** 2) / inl.sum()))
    rvecs, tvecs = prob.poses(fit.y)
    return HousingResult(
        camera=prob.camera(fit.y),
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
        start=start.summary(),
        verdicts=verdicts,
        warnings=warnings,
    )


def _fit_floor(prob, y0, groups, weights, loose, restart_distance):
    """prob.fit from y0 with `groups` free, restarted above the distance floor if it lands there by mistake
    (`_start.fit_off_the_floor`)."""
    mask = prob.mask(groups)
    if "distance" not in groups:
        return prob.fit(y0, mask, weights, loose)
    (k,) = prob.groups["distance"]
    return fit_off_the_floor(
        lambda y: prob.fit(y, mask, weights, loose),
        y0,
        k,
        DISTANCE_FLOOR,
        restart_distance,
        lambda y: prob.weighted_ssr(y, weights),
    )[0]


def _port_start(prob, poses0, r0, thick0, w_start, free_normal):
    """Multi-start of `_start.port_start` on this problem: each start first fits the poses alone (the pinhole
    poses are too poor to move d with), then frees d and (unless the caller holds it) the normal; r and the
    layers stay at their start values. Returns (PortStart, LM steps)."""
    xys = [normalised_coords(img, prob.K, prob.dist) for img in prob.imgs]
    axis = axis_from_coplanarity(prob.objs, xys) if free_normal else None
    groups = ["normal", "distance"] if free_normal else ["distance"]
    steps = [0]

    def fit_start(normal, d):
        y0 = prob.pack(pack_block(normal, d, r0, thick0), poses0)
        poses_only = prob.fit(y0, prob.mask([]), w_start, True)
        fit = _fit_floor(prob, poses_only.y, groups, w_start, True, d)
        steps[0] += poses_only.steps + fit.steps
        return fit.ssr, float(natural_block(fit.y[: prob.nb])[2]), fit

    schedule = start_schedule(axis, distance_grid(poses0, prob.objs), free_normal)
    return port_start(fit_start, schedule, prob.n_obs, axis), steps[0]


def _check_orientations(prob, y):
    """A warning (or None) if two or more (planar) boards all have the same orientation in the refractive fit:
    then d, r and the normal are nearly inseparable (the information decides what is held; see the
    verdicts). Checked on the fitted poses: pinhole poses of parallel boards seen through a port look tilted
    by several degrees."""
    if prob.V < 2 or not all(plane_frame(o)[2] < 1e-6 for o in prob.objs):
        return None
    rvecs, _ = prob.poses(y)
    Rs = np.asarray(rotations_from_rvecs(rvecs))
    normals = np.array([R @ plane_frame(o)[1][:, 2] for R, o in zip(Rs, prob.objs, strict=True)])
    spread = _orientation_spread_deg(normals)
    if spread >= MIN_ORIENTATION_SPREAD_DEG:
        return None
    return (
        f"degenerate views: all {prob.V} boards have the same orientation (spread {spread:.2f} deg < "
        f"{MIN_ORIENTATION_SPREAD_DEG} deg), so distance, ratio and normal are nearly inseparable; tilt the "
        "board by 20-40 degrees in different directions in some views"
    )


def _natural(block, L):
    nat = np.asarray(natural_block(block))
    out = dict(normal=np.array([nat[0], nat[1], 1.0]) / np.linalg.norm([nat[0], nat[1], 1.0]))
    out["distance"], out["ratio"] = float(nat[2]), float(nat[3])
    for i in range(L):
        out[f"thickness{i}"] = float(nat[4 + i])
    out["intrinsics"] = nat[4 + L :]
    return out


def _group_value(g, nat):
    v = nat[g]
    return v.tolist() if isinstance(v, np.ndarray) else v
