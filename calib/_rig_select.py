"""A rig's port names and prefixes, and its model selection and verdicts: the one model selection of every
calibration (`_model_select.select_model`) and its verdicts (`_model_select.assess`), over every port of the
rig at once, each port named by its label.

A port is addressed by the camera whose groups reach it: the shared port by camera 0, else its first camera.
"""

import numpy as np

from ._model_select import free_verdict, held_kind, port_verdicts, select_model
from ._params import natural_values
from ._verdicts import Verdict


def port_labels(prob):
    """Name of each port, in `prob.port_cameras` order: "shared" (or the one group's name), the camera names
    (one port per camera) or the names of `calibrate_rig`'s ports."""
    return tuple(prob.port_names)


def prefixes(prob):
    """Name prefix of each port's entries in the reported uncertainty."""
    return ("",) if prob.shared_port else tuple(f"{n}_" for n in prob.port_names)


def label_of(prob, k):
    """(name, prefix) of the port addressed by camera k (its leader); of camera k itself for a camera that
    leads no port (the key of its intrinsics alone: `camera_prefix`)."""
    if k not in prob.port_cameras:
        return prob.inputs.names[k], camera_prefix(prob, k)
    i = prob.port_cameras.index(k)
    return port_labels(prob)[i], prefixes(prob)[i]


def camera_prefix(prob, c):
    """Name prefix of camera c's intrinsics (k_fx, k_fy, k_cx, k_cy) in the reported uncertainty: its own
    name, whatever port it looks through (intrinsics belong to cameras, never to ports; a port of one camera
    is named as its camera, so there the two prefixes agree)."""
    return f"{prob.inputs.names[c]}_"


def intrinsics_names(prob):
    """Per port (in `port_cameras` order) the (camera, prefix) pairs of its cameras' intrinsics, reported
    after the port's entries (`_params.reported_entries`)."""
    return [tuple((c, camera_prefix(prob, c)) for c in m) for m in prob.inputs.port_members]


def rig_names(prob):
    """Names of cam_from_ref's (rvec, t) per camera 1.. in the reported uncertainty."""
    return [
        [f"{n}_rvec{i}" for i in range(3)] + [f"{n}_t{i}" for i in range(3)] for n in prob.inputs.names[1:]
    ]


def uncertainty(prob, fit, free, sigma):
    """`Uncertainty` of every port and the rig at a fit whose free groups were `free` (its own Jacobian)."""
    mask = prob.mask(free)
    return prob.uncertainty(
        fit.params, mask, sigma, None, prefixes(prob), rig_names(prob), jac=fit.jacobian,
        intrinsics=intrinsics_names(prob),
    )  # fmt: skip


def select_rig_model(prob, fit, free, nominal, weights, sigma, refit=None, keep=()):
    """`_model_select.select_model` over every port of the rig ({port index: [groups]}), each named by its
    label. refit(start, free): the loose fit of a model (default prob.fit; the rig passes its fit with the
    distance-floor check, so that a restricted model that steps onto d's floor by mistake does not look worse
    than it is), for the held groups and the nested tests alike; the caller polishes the selected model.
    Returns (fit of the selected model, free kept, held {(port index, group): reason}, tests: list of dicts)."""
    if refit is None:
        refit = lambda start, groups: prob.fit(start, prob.mask(groups), weights, loose=True)  # noqa: E731
    return select_model(
        prob, fit, free, nominal, weights, sigma, refit=refit, refit_nested=refit,
        uncertainty=lambda f, groups: uncertainty(prob, f, groups, sigma), keep=keep,
        port=lambda k: label_of(prob, k), camera=lambda c: camera_prefix(prob, c),
    )  # fmt: skip


def group_value(params, k, g):
    """Natural value of group g of port k (JSON-able)."""
    v = natural_values(params, k)[g]
    return v.tolist() if isinstance(v, np.ndarray) else float(v)


def rig_verdicts(prob, fit, free, held, weights, sigma, unc, thicknesses, ratio):
    """({port label: {group: `_verdicts.Verdict`}}, [warning]) of a rig's final fit, per port as in mono
    (`_model_select.assess`: determined with sigma, at a bound with the one-sided 95 % profile limit, not
    determined or held at a value). held: {(port index, group): (value, reason)}; thicknesses: the start
    layers [m] of each port; ratio: r's nominal. Each warning names its port ("<label>: ...")."""
    ports = zip(port_labels(prob), prob.port_cameras, prefixes(prob), thicknesses, strict=True)
    port_free = {k: [g for g in gs if g != "intrinsics"] for k, gs in free.items() if k in prob.port_cameras}
    port_held = {key: v for key, v in held.items() if key[1] != "intrinsics"}
    verdicts, warnings = port_verdicts(
        prob, fit, port_free, port_held, weights, sigma, unc, list(ports), ratio
    )
    for c, name in enumerate(prob.inputs.names):
        v = intrinsics_verdict(
            prob, fit, c, "intrinsics" in free.get(c, ()), held.get((c, "intrinsics")), unc
        )
        if v is not None:
            verdicts.setdefault(name, {})["intrinsics"] = v
    return verdicts, warnings


def intrinsics_verdict(prob, fit, c, is_free, held, unc):
    """The `Verdict` of camera c's intrinsics, keyed by the camera's name (`camera_prefix`): determined with
    its largest relative sigma where free, held at its values where held ((value, reason)), else None."""
    if held is not None:
        return Verdict("intrinsics", held_kind(held[1]), held[0], reason=held[1])
    if not is_free:
        return None
    K = np.asarray(prob.camera(fit.params, c).K)
    nat = dict(intrinsics_values=[float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])])
    return free_verdict("intrinsics", nat, unc, None, camera_prefix(prob, c))
