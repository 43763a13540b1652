"""Which port parameters do the views determine? Identifiability checks, then nested-model tests.

1. Identifiability (condition/correlation check): from the covariance of the full model, a group whose
   marginal std is infinite (a null direction of the information, e.g. the wall distance of a tank seen from
   air) or larger than `UNDETERMINED` below is held at its nominal value and the model refitted.
2. Nested models: for the normal (tilted vs along the optical axis), the ratio (free vs nominal) and each layer
   (present vs absent), the restricted model is fitted and the increase of chi^2 = SSR / sigma^2 compared with
   BIC's penalty dof * ln(n_obs). A group whose freedom does not pay for itself is held at its nominal value.
Held groups are reported with their value; a held parameter is never returned as a noisy estimate.
"""

import numpy as np

from ._params import ABSENT_THICKNESS, group_size, with_group

# A group counts as undetermined above these marginal standard deviations (relative to the value for
# distance and thickness): beyond them the estimate says nothing useful about the housing.
UNDETERMINED = {"distance": 0.5, "thickness": 0.5, "ratio": 0.1, "normal_deg": 10.0, "intrinsics": 0.05}


def _undetermined(group, unc, nat):
    if group == "normal":
        return (
            not np.isfinite(unc.normal_deg.get("", np.inf)) or unc.normal_deg[""] > UNDETERMINED["normal_deg"]
        )
    if group == "distance":
        return unc.std["distance"] > UNDETERMINED["distance"] * nat["distance"]
    if group == "ratio":
        return unc.std["ratio"] > UNDETERMINED["ratio"]
    if group.startswith("thickness"):
        return unc.std[group] > UNDETERMINED["thickness"] * nat[group]
    return any(unc.std[k] > UNDETERMINED["intrinsics"] for k in ("k_fx", "k_fy", "k_cx", "k_cy"))


def _hold(prob, params, group, nominal):
    return prob.hold(params, [group], nominal)


def select_model(prob, fit, free, nominal_block, weights, sigma, nat, tests=("normal", "ratio", "thickness")):
    """Decide which of the `free` groups the views determine.

    Args:
        prob: the one-camera `CalibProblem`; fit: the fit of the full model (all `free` groups free);
        nominal_block: a `RigParams` with the nominal values of the groups; weights: solver weights; sigma: pixel noise estimate of the full fit;
        nat: dict of natural values of the full fit (distance, thickness_i) for the relative checks.
    Returns:
        (fit of the selected model, free groups kept, held {group: reason}, tests: list of dicts).
    """
    free = list(free)
    held, records = {}, []
    # 1. identifiability, one group at a time (the worst first), refitting after each
    for _ in range(len(free)):
        unc = prob.uncertainty(fit.params, prob.mask(free), sigma, weights)
        bad = [g for g in free if _undetermined(g, unc, nat)]
        if not bad:
            break
        g = bad[0]
        free.remove(g)
        held[g] = "undetermined: the views do not constrain it (std above the limit or infinite)"
        records.append(dict(group=g, test="identifiability", kept=False))
        y = _hold(prob, fit.params, g, nominal_block)
        fit = prob.fit(y, prob.mask(free), weights)
    # 2. nested tests against the full model that remains
    penalty_per_dof = np.log(prob.n_obs)
    drop = []
    for g in list(free):
        if not any(g.startswith(t) for t in tests):
            continue
        restricted = nominal_block
        if g.startswith("thickness"):
            restricted = with_group(nominal_block, g, np.log(ABSENT_THICKNESS))
        y = _hold(prob, fit.params, g, restricted)
        others = [h for h in free if h != g]
        fit_r = prob.fit(y, prob.mask(others), weights, loose=True)
        dchi2 = (fit_r.ssr - fit.ssr) / sigma**2
        dof = group_size(g)
        keep = bool(dchi2 > dof * penalty_per_dof)
        records.append(
            dict(
                group=g,
                test="BIC",
                delta_chi2=float(dchi2),
                threshold=float(dof * penalty_per_dof),
                kept=keep,
            )
        )
        if not keep:
            drop.append(g)
    for g in drop:
        free.remove(g)
        held[g] = "not significant: the restricted model explains the views as well (BIC)"
    if drop:
        y = fit.params
        for g in drop:
            y = _hold(prob, y, g, nominal_block)
        fit = prob.fit(y, prob.mask(free), weights)
    return fit, free, held, records
