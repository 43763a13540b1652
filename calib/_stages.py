"""The robust stage of every calibration (`_rig_fit.calibrate`, the one pipeline): Huber IRLS with a MAD
scale over every camera's corners, then rejection of corners beyond the chi^2(2) 99.99 % quantile, refitting
on the inliers until the set stops changing.
"""

import numpy as np

HUBER_K = 2.0  # in units of sigma, on the per-corner residual norm
REJECT_CHI2 = 18.42  # chi^2(2) quantile 0.9999: a clean corner is rejected once in 10^4
IRLS_PASSES = 3
REJECT_PASSES = 4  # at most this many refit / re-test rounds of the chi^2 rejection
RAYLEIGH_MEDIAN = 1.1774  # median of |N(0, I_2)|, to turn the median residual norm into sigma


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
    the robust stage of every calibration (`_rig_fit`), over every camera's corners.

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
