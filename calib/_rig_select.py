"""Model selection of a rig calibration: which groups of which port the views determine, as in a mono
calibration (`_model_select`), over every port of the rig at once.

A port is addressed by the camera whose groups reach it: the shared port by camera 0, else camera k's own.
1. Identifiability: from the covariance of the full model, a group whose marginal std is infinite or above
   `_model_select.UNDETERMINED` is held at its nominal value (the worst first, refitting after each); for d
   on its floor or with a large std, its profile likelihood decides (`_model_select.undetermined`).
2. Nested models (BIC): the normal (tilted vs on the camera's axis), the ratio (free vs nominal) and each layer
   (present vs absent) of each port; the restricted model is fitted and kept when the increase of chi^2 is
   below dof * ln(n_obs).
"""

import numpy as np

from ._model_select import Profiles, assess, undetermined
from ._params import ABSENT_THICKNESS, group_size, natural_values, with_group

NESTED_TESTS = ("normal", "ratio", "thickness")


def port_labels(prob):
    """Name of each port, in `prob.port_cameras` order: "shared" (or the one group's name), the camera names
    (one port per camera) or the names of `calibrate_rig`'s ports."""
    return tuple(prob.port_names)


def prefixes(prob):
    """Name prefix of each port's entries in the reported uncertainty."""
    return ("",) if prob.shared_port else tuple(f"{n}_" for n in prob.port_names)


def label_of(prob, k):
    """(name, prefix) of the port addressed by camera k (its leader)."""
    i = prob.port_cameras.index(k)
    return port_labels(prob)[i], prefixes(prob)[i]


def rig_names(prob):
    """Names of cam_from_ref's (rvec, t) per camera 1.. in the reported uncertainty."""
    return [
        [f"{n}_rvec{i}" for i in range(3)] + [f"{n}_t{i}" for i in range(3)] for n in prob.inputs.names[1:]
    ]


def uncertainty(prob, fit, free, sigma):
    """`Uncertainty` of every port and the rig at a fit whose free groups were `free` (its own Jacobian)."""
    mask = prob.mask(free)
    return prob.uncertainty(fit.params, mask, sigma, None, prefixes(prob), rig_names(prob), jac=fit.jacobian)


def _drop(free, k, g):
    return {c: [h for h in gs if not (c == k and h == g)] for c, gs in free.items()}


def select_rig_model(prob, fit, free, nominal, weights, sigma, refit=None, keep=()):
    """Decide which groups of `free` ({port index: [groups]}) the views determine.

    nominal: a `RigParams` holding each group's nominal value. refit(start, free): the loose fit of a model
    (default prob.fit; the rig passes its fit with the distance-floor check, so that a restricted model that
    steps onto d's floor by mistake does not look worse than it is). keep: {(port index, group)} never held
    (a group with a prior: the prior determines it). The caller polishes the selected model.
    Returns (fit of the selected model, free kept, held {(port index, group): reason}, tests: list of dicts).
    """
    if refit is None:
        refit = lambda start, groups: prob.fit(start, prob.mask(groups), weights, loose=True)  # noqa: E731
    free = {k: list(gs) for k, gs in free.items()}
    held, records = {}, []
    n_free = sum(len(gs) for gs in free.values())
    for _ in range(n_free):
        unc = uncertainty(prob, fit, free, sigma)
        # d's profile decides for a d on its floor or with a large std (as in mono: `_model_select`)
        bad = [
            (k, g)
            for k, gs in free.items()
            for g in gs
            if (k, g) not in keep
            and undetermined(
                g,
                unc,
                natural_values(fit.params, k),
                Profiles(prob, fit, free, weights, sigma, k),
                label_of(prob, k)[1],
            )
        ]
        if not bad:
            break
        k, g = bad[0]
        free = _drop(free, k, g)
        held[(k, g)] = "undetermined: the views do not constrain it (std above the limit or infinite)"
        records.append(
            dict(
                port=label_of(prob, k)[0],
                group=g,
                test="identifiability",
                delta_chi2=float("nan"),
                kept=False,
            )
        )
        fit = refit(prob.hold(fit.params, [g], nominal, k), free)
    penalty = np.log(prob.n_obs)
    drop = []
    for k, gs in free.items():
        for g in gs:
            if not g.startswith(NESTED_TESTS) or (k, g) in keep:
                continue
            source = nominal
            if g.startswith("thickness"):
                source = with_group(nominal, g, np.log(ABSENT_THICKNESS), k)
            fit_r = refit(prob.hold(fit.params, [g], source, k), _drop(free, k, g))
            dchi2 = (fit_r.ssr - fit.ssr) / sigma**2
            threshold = group_size(g) * penalty
            kept = bool(dchi2 > threshold)
            records.append(
                dict(port=label_of(prob, k)[0], group=g, test="BIC", delta_chi2=float(dchi2), threshold=float(threshold),
                     kept=kept)
            )  # fmt: skip
            if not kept:
                drop.append((k, g))
    for k, g in drop:
        free = _drop(free, k, g)
        held[(k, g)] = "not significant: the restricted model explains the views as well (BIC)"
    if drop:
        params = fit.params
        for k, g in drop:
            params = prob.hold(params, [g], nominal, k)
        fit = refit(params, free)
    return fit, free, held, records


def group_value(params, k, g):
    """Natural value of group g of port k (JSON-able)."""
    v = natural_values(params, k)[g]
    return v.tolist() if isinstance(v, np.ndarray) else float(v)


def rig_verdicts(prob, fit, free, held, weights, sigma, unc, thicknesses, ratio):
    """({port label: {group: `_verdicts.Verdict`}}, [warning]) of a rig's final fit, per port as in mono
    (`_model_select.assess`: determined with sigma, at a bound with the one-sided 95 % profile limit, not
    determined or held at a value). held: {(port index, group): (value, reason)}; thicknesses: the start
    layers [m] of each port; ratio: r's nominal. Each warning names its port ("<label>: ...")."""
    labels, pre = port_labels(prob), prefixes(prob)
    verdicts, warnings = {}, []
    for i, (k, label) in enumerate(zip(prob.port_cameras, labels, strict=True)):
        own = {g: v for (kk, g), v in held.items() if kk == k}
        nat = natural_values(fit.params, k)
        out, warn = assess(prob, fit, free, own, weights, sigma, unc, nat, thicknesses[i], ratio, k, pre[i])
        verdicts[label] = out
        warnings += [f"{label}: {w}" for w in warn]
    return verdicts, warnings
