"""One-sided confidence limits from the profile likelihood.

For a parameter theta with a lower bound b (a distance or a thickness, b = 0), the profile
chi^2(v) = min over the other parameters of SSR(theta = v) / sigma^2, and delta(v) = chi^2(v) - chi^2_min.
The one-sided 95 % upper limit is the v > estimate with delta(v) = 2.706, the 90 % quantile of chi^2(1):
for a parameter whose estimate sits on (or near) its bound the likelihood-ratio statistic is a half-half
mixture of 0 and chi^2(1), so that quantile is the one-sided 95 % point (Self & Liang 1987).
"""

import dataclasses

import numpy as np

ONE_SIDED_95_CHI2 = 2.706
# Bracketing steps multiply the distance from the estimate by this factor; at most this many; bisection in
# log space to this relative width of the bracket.
GROW = 2.0
MAX_GROW_STEPS = 24
BISECT_RTOL = 0.02
MAX_BISECT = 12


@dataclasses.dataclass(frozen=True)
class ProfileLimit:
    """An upper limit: value (inf when delta never reached the threshold before max_value), delta at the
    bound (how strongly the views exclude the bound), and the profile points evaluated [(v, delta)]."""

    limit: float
    delta_at_bound: float
    points: tuple


def profile_upper_limit(delta_chi2, estimate, bound, first_step, max_value, threshold=ONE_SIDED_95_CHI2):
    """Upper one-sided limit of a bounded parameter from its profile.

    Args:
        delta_chi2: callable v -> chi^2(v) - chi^2_min (a fit with the parameter held at v, the others free).
        estimate: the fitted value (>= bound); bound: the lower bound; first_step: the first trial distance
            above max(estimate, bound) (a sigma is a good one); max_value: give up above this (limit = inf).
        threshold: delta that defines the limit (2.706: one-sided 95 %).
    Returns:
        `ProfileLimit`.
    """
    if not (np.isfinite(first_step) and first_step > 0):
        raise ValueError(f"first_step must be finite and > 0, got {first_step!r}")
    base = max(float(estimate), float(bound))
    points = []

    def at(v):
        dv = float(delta_chi2(v))
        points.append((float(v), dv))
        return dv

    d_bound = at(bound) if bound < base else 0.0
    lo, hi, step = base, None, float(first_step)
    for _ in range(MAX_GROW_STEPS):
        v = base + step
        if v > max_value:
            break
        if at(v) >= threshold:
            hi = v
            break
        lo, step = v, step * GROW
    if hi is None:
        return ProfileLimit(float("inf"), d_bound, tuple(points))
    for _ in range(MAX_BISECT):
        if hi - lo <= BISECT_RTOL * hi:
            break
        mid = np.sqrt(lo * hi) if lo > 0 else 0.5 * (lo + hi)
        if at(mid) >= threshold:
            hi = mid
        else:
            lo = mid
    # linear interpolation of delta inside the final bracket
    d_lo = next((d for v, d in reversed(points) if v == lo), 0.0)
    d_hi = next(d for v, d in reversed(points) if v == hi)
    f = (threshold - d_lo) / (d_hi - d_lo) if d_hi > d_lo else 1.0
    return ProfileLimit(float(lo + np.clip(f, 0.0, 1.0) * (hi - lo)), d_bound, tuple(points))
