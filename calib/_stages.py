"""The stages of a housing calibration, each a function of the problem and the stage before it.

start -> coarse -> full -> robust -> select -> uncertainty -> result (`calibrate_housing` runs them in this
order; `robust` and `select` are optional):

* `start`: pinhole DLT pose per view (depth scaled by the nominal ratio), and for a robust fit the start
  weights without the pinhole fit's gross outliers.
* `coarse`: the multi-start (`_start`, `_start_fit`): the port axis from Agrawal's coplanarity constraint and
  the optical axis at several distances (then a ring of tilted normals), each a short fit of the poses, then
  of d and the normal (r at its start), until two starts agree; then the check that the views determine the
  board poses (`_identify`: the rank of the information, not a view count).
* `full`: every free group and the poses from the coarse fit (d in metres with its floor: a fit that lands
  on the floor by mistake restarts above it).
* `robust`: Huber IRLS with a MAD scale, then rejection of corners beyond the chi^2(2) 99.99 % quantile,
  refitting on the inliers until the set stops changing.
* `select`: hold what the views do not determine (`_model_select`), against the `nominal` model.
* `uncertainty`: covariance of the free parameters from the exact Jacobian; with a null direction, a
  ValueError naming the rank and the groups involved.
* `verdicts`: determined / at a bound (with its one-sided 95 % profile-likelihood limit) / not determined /
  held, per group, and the plausibility warnings (`_model_select.assess`, `_verdicts`).
* `result`: the `HousingResult`, from the one record of every calibration (`_record.fit_record`).
"""

from typing import NamedTuple

import equinox as eqx
import numpy as np

import flatport

from ._identify import check_model_determined, check_poses_determined
from ._init import initial_poses, plane_frame
from ._model_select import port_verdicts, select_model
from ._params import CameraParams, PortParams, flatten, natural_values
from ._record import fit_record
from ._result import HousingResult
from ._start_fit import fit_floor, start_port

# Minimum spread of the board orientations [deg]: with all boards parallel (to each other, hence to the
# port in practice) d, r and the normal are nearly inseparable (a warning; the information decides what is
# held).
MIN_ORIENTATION_SPREAD_DEG = 3.0
HUBER_K = 2.0  # in units of sigma, on the per-corner residual norm
REJECT_CHI2 = 18.42  # chi^2(2) quantile 0.9999: a clean corner is rejected once in 10^4
IRLS_PASSES = 3
REJECT_PASSES = 4  # at most this many refit / re-test rounds of the chi^2 rejection
RAYLEIGH_MEDIAN = 1.1774  # median of |N(0, I_2)|, to turn the median residual norm into sigma


class Start(NamedTuple):
    """Board poses (V, 6) (rvec, tvec) of the real views, and the start's corner weights (V_pad, M) (None:
    the problem's own; robust: the pinhole fit's gross outliers at 0)."""

    poses: np.ndarray
    weights: np.ndarray | None


class Coarse(NamedTuple):
    """The coarse stage's best fit, the LM steps of all its fits, and the multi-start's record
    (`_start.PortStart`: every start's origin, cost and final d; the coplanarity axis)."""

    fit: object
    steps: int
    port_start: object

    @property
    def restart_distance(self):
        """d [m] a later fit restarts from if it lands on the distance floor by mistake."""
        return self.port_start.best.distance0


class RobustFit(NamedTuple):
    """The robust stage's fit, its weights (V_pad, M), the inliers (V, M) bool and the LM steps it took."""

    fit: object
    weights: np.ndarray
    inliers: np.ndarray
    steps: int


class Selection(NamedTuple):
    """The selected model's fit, its free groups, the held ones {group: reason} and the tests' records."""

    fit: object
    free: list
    held: dict
    tests: list


def start(prob, ratio, robust=False):
    """`Start` of a one-camera problem: pinhole poses with depths scaled by `ratio`."""
    poses, _, kept = initial_poses(
        prob.objs, prob.imgs[0], prob.K[0], prob.dist[0], ratio, np.sqrt(prob.s_valid[0])
    )
    if not robust:
        return Start(poses, None)
    # the start (coarse search, first full fit) leaves out the pinhole fit's gross outliers; every corner is
    # tested again against the refractive fit in `robust`
    w = prob.w[0].copy()
    for v, k in enumerate(kept):
        w[v, : len(k)] *= k
    return Start(poses, w)


def coarse(prob, start, ratio, thicknesses, free_normal=True):
    """`Coarse`: the multi-start (`_start_fit.start_port`) from the start's poses, r = ratio and the layers
    held; d and (free_normal) the normal free. ValueError if the views do not determine the board poses
    even with the port held (the message names the rank and what is missing)."""
    port_start, steps = start_port(prob, start.poses, ratio, thicknesses, start.weights, free_normal)
    fit = port_start.payload
    check_poses_determined(prob, fit.params, start.weights, jac=fit.jacobian)
    return Coarse(port_start.payload, steps, port_start)


def full(prob, fit, free, weights=None, restart_distance=None):
    """The model with the groups `free` (and the poses) free, from a previous fit. With restart_distance
    [m], a fit that ends on the distance floor is fitted again from there, the lower kept."""
    if restart_distance is None:
        return prob.fit(fit.params, prob.mask(free), weights)
    return fit_floor(prob, fit.params, free, weights, False, restart_distance)


def mad_sigma(e, mask):
    """Per-coordinate pixel sigma from the median residual norm of the masked corners."""
    return max(float(np.median(e[mask])) / RAYLEIGH_MEDIAN, 1e-12)


def _huber_weights(prob, params, norms, real):
    """Huber IRLS weights per camera ((V_pad, M) each, applied to the residuals as sqrt) from the unweighted
    residual norms (C, V, M) of every corner (whatever weights the fit used), and the MAD sigma over the real
    corners of every camera."""
    e = norms(params)
    sigma = mad_sigma(e, real)
    wt = np.where(e <= HUBER_K * sigma, 1.0, HUBER_K * sigma / np.maximum(e, 1e-300))
    out = []
    for c, w in enumerate(prob.w):
        w = w.copy()
        w[: prob.V] *= np.sqrt(wt[c])
        out.append(w)
    return tuple(out), sigma, e


def robust_fit(prob, fit, refit, norms):
    """Huber IRLS passes, then chi^2 rejection refitted and re-tested until the inlier set stops changing:
    the robust stage of a housing (`robust`) and of a rig (`_rig_fit`), over every camera's corners.

    Args:
        prob: the problem; fit: the full model's fit; refit(params, weights, loose): the caller's fit with
            weights per camera (loose: True for the IRLS passes, False for the rejection's refits);
        norms(params): (C, V, M) unweighted residual norms [px].
    Returns:
        (fit, weights per camera, inliers (C, V, M) bool, LM steps).
    """
    real = np.stack([w[: prob.V] > 0 for w in prob.w])
    steps = 0
    for _ in range(IRLS_PASSES):
        weights, _, _ = _huber_weights(prob, fit.params, norms, real)
        fit = refit(fit.params, weights, True)
        steps += fit.steps
    _, sigma, e = _huber_weights(prob, fit.params, norms, real)
    inliers = (e <= np.sqrt(REJECT_CHI2) * sigma) & real
    # The Huber fit is still pulled by the outliers, so its threshold also catches clean corners; refit on the
    # inliers and re-test every corner against the refit until the set stops changing.
    for k in range(REJECT_PASSES):
        weights = tuple(
            np.concatenate([m, np.zeros_like(w[prob.V :])]) for m, w in zip(inliers, prob.w, strict=True)
        )
        fit = refit(fit.params, weights, False)
        steps += fit.steps
        e = norms(fit.params)
        new = (e <= np.sqrt(REJECT_CHI2) * mad_sigma(e, inliers)) & real
        if np.array_equal(new, inliers) or k == REJECT_PASSES - 1:
            break  # the inliers stay the set the last fit used
        inliers = new
    return fit, weights, inliers, steps


def robust(prob, fit, free, restart_distance=None):
    """`RobustFit` from the full model's fit: IRLS passes, then chi^2 rejection refitted to a stable set. With
    restart_distance [m], each refit that ends on the distance floor is fitted again from there, the lower
    kept: the outliers can make the floor the unweighted minimum (a 5 % outlier scene: 5921.9 px^2 at
    d = 0 against 5924.5 at 46 mm, truth 50 mm), and there d's Jacobian column is zero, so a reweighted fit
    started on the floor would never leave it."""

    def refit(params, weights, loose):
        if restart_distance is None:
            return prob.fit(params, prob.mask(free), weights, loose)
        return fit_floor(prob, params, free, weights, loose, restart_distance)

    fit, weights, inliers, steps = robust_fit(prob, fit, refit, prob.raw_residual_norms)
    return RobustFit(fit, weights[0], inliers[0], steps)


def check_orientations(prob, params):
    """A warning (or None) if two or more (planar) boards all have the same orientation in the refractive fit:
    then d, r and the normal are nearly inseparable (not refused: the information decides what is held, see
    the verdicts). Checked on the fitted poses: pinhole poses of parallel boards look tilted through a port."""
    if prob.V < 2 or not all(plane_frame(o)[2] < 1e-6 for o in prob.objs):
        return None
    rvecs, _ = prob.poses(params)
    Rs = flatport.rotations_from_rvecs(rvecs)
    normals = np.array([R @ plane_frame(o)[1][:, 2] for R, o in zip(Rs, prob.objs, strict=True)])
    c = np.clip(np.abs(normals @ normals.T), -1.0, 1.0)
    spread = float(np.degrees(np.arccos(c.min())))
    if spread >= MIN_ORIENTATION_SPREAD_DEG:
        return None
    return (
        f"degenerate views: all {prob.V} boards have the same orientation (spread {spread:.2f} deg < "
        f"{MIN_ORIENTATION_SPREAD_DEG} deg), so distance, ratio and normal are nearly inseparable; tilt the "
        "board by 20-40 degrees in different directions in some views"
    )


def noise_sigma(prob, fit, free, weights):
    """Pixel sigma per coordinate from a fit's SSR over the corners `weights` uses, less the free parameters."""
    n_used = int(2 * weights[weights > 0].size)
    return np.sqrt(fit.ssr / max(n_used - int(flatten(prob.mask(free)).sum()), 1))


def nominal(params, ratio, thicknesses, distance=None):
    """The nominal model a held group returns to: normal on the axis, r = ratio, the start's thicknesses, K0
    (intrinsics offsets 0), and d [m] as in params unless `distance` is given."""
    d = distance if distance is not None else params.port_of(0).distance
    port = PortParams(
        np.zeros(2), np.array(d, np.float64), np.log(ratio), np.asarray(thicknesses, np.float64)
    )
    return eqx.tree_at(lambda p: p.cameras[0], params, CameraParams(port, np.zeros(4)))


def select(prob, fit, free, nominal_params, weights, sigma):
    """`Selection`: `select_model` on the full fit, against the nominal model (the held groups refitted tight,
    a nested test's restricted model loose)."""
    fit, kept, held, tests = select_model(
        prob, fit, {0: free}, nominal_params, weights, sigma,
        refit=lambda start, groups: prob.fit(start, prob.mask(groups), weights),
        refit_nested=lambda start, groups: prob.fit(start, prob.mask(groups), weights, loose=True),
        uncertainty=lambda f, groups: prob.uncertainty(
            f.params, prob.mask(groups), sigma, weights, jac=f.jacobian
        ),
    )  # fmt: skip
    return Selection(fit, kept[0], {g: why for (_, g), why in held.items()}, tests)


def uncertainty(prob, fit, free, sigma, weights):
    """`Uncertainty` of the free parameters at the fit (marginal over the poses). ValueError if a std is not
    finite because the information has a null direction (the message names the rank and the groups)."""
    unc = prob.uncertainty(fit.params, prob.mask(free), sigma, weights, jac=fit.jacobian)
    stds = [unc.std.get(k, 0.0) for k in unc.names] + [unc.normal_deg.get("", 0.0)]
    if not all(np.isfinite(stds)):
        check_model_determined(prob, fit.params, free, weights)
    return unc


def verdicts(prob, fit, free, held, weights, sigma, unc, thicknesses, ratio, extra_warnings=()):
    """({group: `_verdicts.Verdict`}, [warning]) of the final fit: determined (value, sigma), at a bound (with
    the one-sided 95 % profile-likelihood limit), not determined or held (at what value); held: {group:
    reason}; thicknesses, ratio: the nominal layers [m] and r for the plausibility warnings; extra_warnings
    (e.g. `check_orientations`') come first."""
    nat = natural_values(fit.params)
    held_values = {(0, g): (_group_value(g, nat), why) for g, why in held.items()}
    ports = [(None, 0, "", thicknesses)]
    out, warnings = port_verdicts(prob, fit, free, held_values, weights, sigma, unc, ports, ratio)
    return out[None], [w for w in extra_warnings if w] + list(warnings)


def _group_value(group, nat):
    v = nat[group]
    return v.tolist() if isinstance(v, np.ndarray) else v


def result(
    prob, fit, free, held, tests, sigma, inliers, unc, timings, port_start=None, verdicts=None, warnings=()
):
    """The `HousingResult` of the final fit; held: {group: reason}, reported with the fit's (held) values;
    port_start: the coarse stage's `_start.PortStart` (its summary is kept); verdicts, warnings: `verdicts`'."""
    nat = natural_values(fit.params)
    raw = prob.raw_residual_norms(fit.params)
    rec = fit_record(prob, fit, raw, inliers[None], sigma, unc, timings, verdicts or {}, warnings)
    return HousingResult(
        **rec.shared_fields(),
        camera=prob.camera(fit.params),
        per_view_rms=rec.per_view_rms[:, 0],
        normal_std_deg=unc.normal_deg.get("", float("nan")),
        held={g: (_group_value(g, nat), why) for g, why in held.items()},
        determined=tuple(free),
        model_tests=tests,
        inliers=[inliers[v][: len(prob.objs[v])] for v in range(prob.V)],
        start=None if port_start is None else port_start.summary(),
    )
