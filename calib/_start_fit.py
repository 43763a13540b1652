"""The start of a one-camera calibration on a `CalibProblem`: `_start`'s multi-start with its fits, and the
check that a fit did not land on the distance floor by mistake."""

from ._init import distance_grid, normalised_coords
from ._params import DISTANCE_FLOOR, PortParams, get_group, with_group
from ._start import axis_from_coplanarity, fit_off_the_floor, port_start, start_schedule


def fit_floor(prob, start, groups, weights, loose, restart_distance):
    """prob.fit from `start` with `groups` free, restarted above the distance floor if it lands there by
    mistake (`_start.fit_off_the_floor`)."""
    mask = prob.mask(groups)
    if "distance" not in groups:
        return prob.fit(start, mask, weights, loose)
    return fit_off_the_floor(
        lambda p: prob.fit(p, mask, weights, loose),
        start,
        lambda p: float(get_group(p, "distance")),
        lambda p, d: with_group(p, "distance", d),
        DISTANCE_FLOOR,
        restart_distance,
    )[0]


def start_port(prob, poses0, r0, thick0, weights, free_normal):
    """Multi-start (`_start.port_start`) on a one-camera problem: each start first fits the poses alone (the
    pinhole poses are too poor to move d with), then frees d and (unless the caller holds it) the normal; r
    and the layers stay at their start values.

    Args:
        prob: the `CalibProblem`; poses0: (V, 6) pinhole poses; r0: the start ratio; thick0: (L,) layers
        [m]; weights: the start's weights (None: all corners); free_normal: False when the caller holds it.
    Returns:
        (`_start.PortStart` whose payload is the best start's fit, LM steps taken).
    """
    xys = [normalised_coords(img, prob.K[0], prob.dist[0]) for img in prob.imgs[0]]
    axis = axis_from_coplanarity(prob.objs, xys) if free_normal else None
    groups = ["normal", "distance"] if free_normal else ["distance"]
    steps = [0]

    def fit_start(normal, d):
        params = prob.params([PortParams.from_values(normal, d, r0, thick0)], poses0)
        poses_only = prob.fit(params, prob.mask([]), weights, True)
        fit = fit_floor(prob, poses_only.params, groups, weights, True, d)
        steps[0] += poses_only.steps + fit.steps
        return fit.ssr, float(get_group(fit.params, "distance")), fit

    schedule = start_schedule(axis, distance_grid(poses0, prob.objs), free_normal)
    return port_start(fit_start, schedule, prob.n_obs, axis), steps[0]
