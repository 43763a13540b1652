"""The global part of a rig fit: a multi-start per port, the floor of d settled by its profile, and the
warnings of a poor fit.

* `global_search`: for each port in turn, LM from starts spread over d (fractions of the target's distance
  along the port's normal, down to near the floor) and over the normal (the current one and the leader's
  optical axis); the lowest cost is kept. A start that puts a camera on the wrong side of an interface is
  infeasible and skipped (`_rig_start.feasible`), as is a fit the solver refuses: never an error. The result
  does not depend on which start came first, so neither on the order of the cameras (issue 25: one port per
  camera ended in basins 0.1-0.2 px worse than the lab's solution, called "at a bound").
* `settle_floors`: a port whose d ends on its floor is "at a bound" only if the cost, profiled away from the
  bound (d held at values above it, everything else refitted), rises. Where it falls, LM is restarted from the
  lowest profile point. A floor at which a camera is no valid camera (a corner it saw does not project, a
  pixel of it does not back-project) is not returned: d goes to the lowest valid profile point.
* `fit_warnings`: RMS far above the noise the best views imply, a port at its floor, a baseline that moved far
  from its start, a prior the views contradict.
"""

import dataclasses

import numpy as np

from ._model_select import AT_BOUND_FLOORS, nearest_corner_depth
from ._params import DISTANCE_FLOOR, natural_values, with_group
from ._priors import CONTRADICTED_SIGMAS, FROM_PRIOR_RTOL, prior_z
from ._rig_input import rig_cameras
from ._rig_select import label_of
from ._rig_start import feasible, seen_corners
from ._start import MAX_AXIS_TILT_DEG, angle_deg

# Multi-start: d at these fractions of the nearest seen target point's depth along the port's normal (less
# the slabs); a start within START_SKIP_RTOL of the current d with the same normal is the current fit.
START_FRACTIONS = (0.05, 0.3, 0.7)
START_SKIP_RTOL = 0.25
# The coplanarity axis (`_start`) is tried where it is this far [deg] from the fitted normal (nearer, the
# current normal's starts are its starts).
AXIS_SKIP_DEG = 2.0
# A camera alone stops its multi-start once this many starts (the coarse search's fit among them) agree.
AGREE_STARTS = 3
# A start's fit replaces the best when its chi^2 (SSR / sigma^2, sigma from the best fit) is lower by this
# (`_start.AGREE_CHI2`: two fits closer than that reached one minimum).
BETTER_CHI2 = 0.1
SIGMA_FLOOR_PX = 1e-3
# The profile of d from its floor: d held at these fractions of the depth; a point below the floor's cost by
# BETTER_CHI2 means the floor is not a minimum. At most FLOOR_RESTARTS restarts.
PROFILE_FRACTIONS = (1e-3, 1e-2, 0.05, 0.2, 0.5)
FLOOR_RESTARTS = 2
# No d below this is returned: there every corner projected and every pixel back-projected, but
# reconstruct.triangulate's reprojection failed on every point (lab scene, per-camera ports: cam2 at d = 1e-6
# and 1e-5 m gave 0 of 72 valid points, at 1e-4 m all 72). A d on its floor goes to its lowest profile point.
MIN_RETURNED_DISTANCE_M = 1e-4
# Warnings: RMS above POOR_FACTOR times the pooled RMS of the best BEST_SHARE of the views (cameras x
# frames), or above POOR_RMS_PX; a baseline (camera to the reference) that changed by more than
# BASELINE_RTOL from its start. WORST_LISTED views and corners are named.
POOR_FACTOR = 3.0
POOR_RMS_PX = 3.0
BEST_SHARE = 1 / 3
BASELINE_RTOL = 0.20
WORST_LISTED = 3


def _chi2_scale(prob, fit):
    n = max(prob.n_obs - 1, 1)
    return max(float(np.sqrt(fit.ssr / n)), SIGMA_FLOOR_PX) ** 2


def _depth(prob, params, k):
    nat = natural_values(params, k)
    layers = sum(v for g, v in nat.items() if g.startswith("thickness"))
    return nearest_corner_depth(prob, params, k, nat["normal"]) - layers


def _unit(ab):
    n = np.array([ab[0], ab[1], 1.0])
    return n / np.linalg.norm(n)


def global_search(prob, fit, free, weights, refit, axes=None):
    """The best of LM from the multi-start over each port's d and normal (module docstring); returns (fit,
    LM steps, record). refit(start, free): the caller's loose fit (with the floor check). axes: {port index:
    `_start.AxisEstimate`} from coplanarity (a normal tried too where it is more than AXIS_SKIP_DEG from the
    fit's, so that a port far off its camera's axis is found). record: `start_record`'s dict.

    A camera alone (a housing) stops once AGREE_STARTS starts reached the best cost (within BETTER_CHI2): its
    typical scene reached one minimum from every start (9 starts, 135 LM steps, against 3 and 82 with the
    stop, parameters within 1e-8 relative). A rig moves on to its next port once AGREE_STARTS fits of this
    port (the fit its starts began from among them) reached the best cost, checked after each distance
    fraction (so every normal of a fraction runs): the lab rig's 12 starts all reached one minimum but one
    (258 LM steps; with the stop 4 starts, the same fit). The fits run on the cameras in name order
    (`_rig_fit._fitting_problem`), so the starts run, and the result, do not depend on the caller's order."""
    best, steps, tried = fit, 0, []
    for k in list(free)[:1]:
        d = float(natural_values(fit.params, k)["distance"])
        normal = _unit(fit.params.port_of(k).normal_ab).tolist()
        tried.append(
            dict(name="coarse search", normal=normal, distance0=np.nan, cost=float(fit.ssr), distance=d)
        )
    chosen = tried[0]["name"] if tried else None
    for k, groups in free.items():
        if "distance" not in groups:
            continue
        depth = _depth(prob, best.params, k)
        if not (np.isfinite(depth) and depth > 0):
            continue
        label = "" if len(free) == 1 else f"{label_of(prob, k)[0]}: "
        now = np.asarray(best.params.port_of(k).normal_ab, np.float64)
        normals = [("current normal", now)]
        if "normal" in groups and np.any(now != 0):
            normals.append(("optical axis", np.zeros(2)))
        axis = (axes or {}).get(k)
        if "normal" in groups and axis is not None:
            ab = axis.normal[:2] / axis.normal[2]
            if (
                angle_deg(axis.normal, [0.0, 0.0, 1.0]) < MAX_AXIS_TILT_DEG
                and angle_deg(axis.normal, _unit(now)) > AXIS_SKIP_DEG
            ):
                normals.append(("coplanarity axis", ab))
        d_now = natural_values(best.params, k)["distance"]
        # this port's starts are compared with the fit they start from (`_agree`, rigs)
        incoming = [dict(cost=float(best.ssr))] if prob.C > 1 else []
        port_tried = len(tried)
        for f in START_FRACTIONS:
            if prob.C > 1 and _agree(prob, best, incoming + tried[port_tried:]) >= AGREE_STARTS:
                break
            d = f * depth
            for j, (name, ab) in enumerate(normals):
                if j == 0 and abs(d - d_now) < START_SKIP_RTOL * max(d_now, DISTANCE_FLOOR):
                    continue
                start = with_group(with_group(best.params, "distance", d, k), "normal", ab, k)
                if not feasible(prob, start):
                    continue
                try:
                    cand = refit(start, free)
                except ValueError:  # the host kernels refuse an iterate behind a port
                    cand = None
                if cand is None:
                    continue
                steps += cand.steps
                tried.append(dict(name=f"{label}{name}, d = {f:g} x depth", normal=_unit(ab).tolist(),
                                  distance0=float(d), cost=float(cand.ssr),
                                  distance=float(natural_values(cand.params, k)["distance"])))  # fmt: skip
                better = (best.ssr - cand.ssr) / _chi2_scale(prob, best) > BETTER_CHI2
                if np.isfinite(cand.ssr) and better and feasible(prob, cand.params):
                    best, chosen = cand, tried[-1]["name"]
                if prob.C == 1 and _agree(prob, best, tried) >= AGREE_STARTS:
                    return best, steps, start_record(chosen, tried, axes)
    return best, steps, start_record(chosen, tried, axes)


def _agree(prob, best, tried):
    """How many of the starts run reached the best cost (within BETTER_CHI2)."""
    scale = _chi2_scale(prob, best)
    return sum(np.isfinite(t["cost"]) and (t["cost"] - best.ssr) / scale < BETTER_CHI2 for t in tried)


def start_record(chosen, tried, axes):
    """JSON-ready record of the multi-start: the chosen start's name, every start run (name, normal (3,),
    distance0 [m] (NaN: the coarse search's fit), cost [px^2], final d [m]) and the coplanarity evidence of
    the first port (normal, strength, residual; None without it)."""
    axis = next(iter((axes or {}).values()), None)
    evidence = None if axis is None else dict(
        normal=axis.normal.tolist(), strength=axis.strength, residual=axis.residual
    )  # fmt: skip
    return dict(chosen=chosen, axis=evidence, starts=tried)


def valid_cameras(prob, params):
    """Whether every camera projects every corner it saw and back-projects every pixel it saw (a rig that
    triangulates its own calibration points). A rig with a camera on the wrong side of an interface is not
    (`feasible`: its port, seen from that camera, would have d <= 0), never an error."""
    if not feasible(prob, params):
        return False
    cams, _ = rig_cameras(prob, params)
    for c, cam in enumerate(cams):
        for v, seen, x in seen_corners(prob, params, c):
            _, ok = cam.project_with_mask(x)
            px = np.asarray(prob.img[c][v, : len(seen)])[seen]
            origin, dirs, ok_b = (np.asarray(a) for a in cam.backproject_with_mask(px))
            if not (np.all(ok) and np.all(ok_b) and np.all(np.isfinite(dirs))):
                return False
            # the round trip a triangulation makes: the point of each pixel's ray nearest its corner projects
            # (at d = 1e-6 m every corner projected and every pixel back-projected, but no ray point projected)
            s = np.sum((x - origin) * dirs, axis=1, keepdims=True)
            _, ok_r = cam.project_with_mask(origin + s * dirs)
            if not np.all(np.asarray(ok_r)):
                return False
    return True


def settle_floors(prob, fit, free, weights, sigma):
    """Settle every port whose d is on its floor (module docstring). Returns (fit, notes): notes {port index:
    dict(profile=[(d [m], delta chi^2)], rises=bool, raised_to=d or None)} of the ports that were there."""
    notes = {}
    scale = max(float(sigma), SIGMA_FLOOR_PX) ** 2
    for _ in range(FLOOR_RESTARTS + 1):
        moved = False
        for k, groups in free.items():
            if "distance" not in groups:
                continue
            if natural_values(fit.params, k)["distance"] > AT_BOUND_FLOORS * DISTANCE_FLOOR:
                continue
            depth = _depth(prob, fit.params, k)
            others = {c: [g for g in gs if not (c == k and g == "distance")] for c, gs in free.items()}
            profile, fits = [], []
            for f in PROFILE_FRACTIONS:
                start = with_group(fit.params, "distance", f * depth, k)
                if not feasible(prob, start):
                    continue
                try:
                    pf = prob.fit(start, prob.mask(others), weights, loose=True)
                except ValueError:
                    continue
                profile.append((f * depth, float((pf.ssr - fit.ssr) / scale)))
                fits.append(pf)
            lower = [i for i, (_, dl) in enumerate(profile) if dl < -BETTER_CHI2]
            if lower:
                i = min(lower, key=lambda i: profile[i][1])
                try:
                    cand = prob.fit(fits[i].params, prob.mask(free), weights)
                except ValueError:
                    cand = fits[i]
                if cand.ssr < fit.ssr and feasible(prob, cand.params):
                    fit, moved = cand, True
                    notes.pop(k, None)
                    break
            raised = None
            too_close = natural_values(fit.params, k)["distance"] < MIN_RETURNED_DISTANCE_M
            if too_close or not valid_cameras(prob, fit.params):
                ok = [i for i in range(len(fits)) if valid_cameras(prob, fits[i].params)]
                if ok:
                    fit, raised = fits[ok[0]], profile[ok[0]][0]
            # rises: somewhere above the floor the cost is higher by more than the margin, and nowhere lower
            rises = not lower and any(dl > BETTER_CHI2 for _, dl in profile)
            notes[k] = dict(profile=profile, rises=rises, raised_to=raised)
        if not moved:
            break
    return fit, notes


def _frame(note):
    """The camera a floor note's distances are from, where it is not the port's first camera (the fit ran on
    the cameras in another order: `_rig_fit.calibrate_rig`)."""
    return f"; d from {note['frame']}'s centre" if "frame" in note else ""


def mark_priors(prob, verdicts, priors, unc, fit, floor_notes):
    """Verdicts with `source="prior"` where a value comes from its prior, the floor's profile in the reason of
    a d at its floor, and warnings for contradicted priors; returns (verdicts, warnings)."""
    out, warnings = verdicts
    for k, note in floor_notes.items():
        label, _ = label_of(prob, k)
        v = out.get(label, {}).get("distance")
        if v is None:
            continue
        pts = ", ".join(f"{d * 1e3:.3g} mm: {dl:+.2f}" for d, dl in note["profile"]) + _frame(note)
        if note["raised_to"] is not None:
            why = (
                f"at d's floor this port's camera does not triangulate its own points, so d is raised to "
                f"{note['raised_to'] * 1e3:.3g} mm, the lowest valid point of its profile (delta chi^2 at {pts})"
            )
        elif note["rises"]:
            why = f"the cost profiled away from the bound rises (delta chi^2 at {pts})"
        else:  # no minimum on the bound: the profile is flat (or fell by less than the restart's margin)
            why = f"the cost profiled away from the bound does not rise (delta chi^2 at {pts})"
            if v.kind == "at_bound":
                v = dataclasses.replace(v, kind="not_determined", bound=None, limit=None)
        out[label]["distance"] = dataclasses.replace(v, reason=f"{v.reason}; {why}" if v.reason else why)
    for i, g, mean, sd in priors:
        label, prefix = prob.port_names[i], ("" if prob.shared_port else f"{prob.port_names[i]}_")
        v = out.get(label, {}).get(g)
        value = natural_values(fit.params, prob.port_cameras[i])[g]
        std = float(unc.std.get(prefix + g, np.inf))
        z = prior_z(value, mean, sd, std)
        if abs(z) > CONTRADICTED_SIGMAS:
            warnings.append(
                f"{label}: the views contradict the prior on {g} ({mean:.6g} ± {sd:.3g}): its normalised "
                f"residual is {z:+.1f} (the estimate {value:.6g} ± {std:.3g}); check the prior or the views"
            )
        if v is not None and v.kind == "determined" and abs(std - sd) <= FROM_PRIOR_RTOL * sd:
            out[label][g] = dataclasses.replace(
                v, source="prior", reason=f"posterior sigma {std:.3g} within 10 % of the prior's {sd:.3g}"
            )
    return out, warnings


def _view_rms(raw, inliers):
    """(C, V) RMS [px] of each camera's view (NaN where it saw nothing)."""
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.sum(raw**2 * inliers, axis=2) / inliers.sum(axis=2))


def fit_warnings(prob, fit, raw, inliers, start_rig, priors, floor_notes, robust):
    """Warnings of a poor fit (module docstring), each naming the views, corners or port at fault."""
    names = prob.inputs.names
    out = []
    n = max(int(inliers.sum()), 1)
    rms = float(np.sqrt(np.sum(raw[inliers] ** 2) / n))
    per_view = _view_rms(raw, inliers)
    seen = np.argwhere(np.isfinite(per_view))
    ranked = sorted(seen.tolist(), key=lambda cv: per_view[cv[0], cv[1]])
    best = ranked[: max(1, int(np.ceil(BEST_SHARE * len(ranked))))]
    e2 = sum(float(np.sum(raw[c, v][inliers[c, v]] ** 2)) for c, v in best)
    m = sum(int(inliers[c, v].sum()) for c, v in best)
    noise = float(np.sqrt(e2 / max(m, 1)))
    if rms > POOR_FACTOR * noise or rms > POOR_RMS_PX:
        worst = ranked[::-1][:WORST_LISTED]
        views = ", ".join(f"{names[c]} frame {v} ({per_view[c, v]:.2f} px)" for c, v in worst)
        flat = np.argsort(np.where(inliers, raw, -1.0), axis=None)[::-1][:WORST_LISTED]
        corners = ", ".join(
            f"{names[c]} frame {v} corner {j} ({raw[c, v, j]:.1f} px)"
            for c, v, j in zip(*np.unravel_index(flat, raw.shape), strict=True)
        )
        hint = "" if robust else "; try robust=True (--robust) to down-weight them"
        out.append(
            f"the fit is poor: RMS {rms:.2f} px, above {POOR_FACTOR:g}x the {noise:.2f} px its best views imply "
            f"or above {POOR_RMS_PX:g} px; worst views: {views}; worst corners: {corners}{hint}"
        )
    for k, note in floor_notes.items():
        label, _ = label_of(prob, k)
        where = "0 mm" if note["raised_to"] is None else f"returned at {note['raised_to'] * 1e3:.3g} mm"
        where += _frame(note)
        out.append(
            f"{label}: d is on its floor ({where}): the views put the camera against the interface; check the "
            "port grouping and the layers, or give a prior on the distance"
        )
    if start_rig is not None and len(start_rig):
        now = np.asarray(fit.params.cam_from_ref, np.float64)[:, 3:]
        for c in range(1, prob.C):
            b0, b1 = float(np.linalg.norm(start_rig[c - 1])), float(np.linalg.norm(now[c - 1]))
            if b0 > 0 and abs(b1 - b0) > BASELINE_RTOL * b0:
                out.append(
                    f"{names[c]}: its baseline to {names[0]} moved from {b0 * 1e3:.1f} mm at the coarse start to "
                    f"{b1 * 1e3:.1f} mm ({100 * (b1 - b0) / b0:+.0f} %); check the port grouping and the views"
                )
    return out
