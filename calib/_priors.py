"""Priors from what the user measured: Gaussian terms on a port's distance, ratio or layer thicknesses, added to
the calibration's least squares as extra residual rows.

A prior value ~ N(mean, sd^2) on a group of port p is the row s (x - mean) / sd, x the group's natural value
(d [m], r, a thickness [m]) and s the pixel noise the fit estimated before the priors went in: the cost is
SSR / s^2 = sum of squared pixel residuals / s^2 + sum ((x - mean) / sd)^2, the negative log posterior. So the
sigmas, correlations and model tests computed from that cost include the priors. Form of `calibrate_rig`'s
priors: {port name: {group: (mean, sd)}}; groups "distance", "ratio", "thickness<i>" ("thickness": every
layer).

Where the rows go: the residual vector is (C, V, S) camera-major, each (camera, frame) block S rows, and the
solver may read it block by block (a frame's rows depend on the shared entries and on that frame's pose only).
A prior depends on shared entries only, so its rows join camera 0's block of frame 0 (always a real frame):
every block grows by `prior_width` rows, zero outside that one block (`with_prior_rows`); `pixel_rows`
drops them again.
"""

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._params import ABSENT_THICKNESS, DISTANCE_FLOOR, column_indices
from ._problem import check_positive

PRIOR_GROUPS = ("distance", "ratio", "thickness")
# A value is "from its prior" when its posterior sigma is within this fraction of the prior's: the views
# added (almost) nothing. A prior the views contradict: |estimate - mean| / sd above this.
FROM_PRIOR_RTOL = 0.10
CONTRADICTED_SIGMAS = 3.0
PRIOR_BUCKET = 8
# `CalibOptions.nominal_distance` x [m] alone is the prior (x, NOMINAL_SD_REL * x): a datasheet's port distance
# is good to a few %. It moves a d the views determine (sigma_views) by w = sigma_views^2 / (sigma_views^2 +
# sd^2) of its distance from x: negligible only where the views fix d well below 10 %. Typical scene 1 (d 50 mm,
# 20 views) does not: sigma_views 4.45 mm (8.9 %), and x = 52.5 mm (5 % off the truth) moved d from 50.18 to
# 51.14 mm, 0.416 of the way (w = 0.418), its sigma 4.45 -> 3.39 mm (verdict still "from the views").
NOMINAL_SD_REL = 0.10
_KIND = {"distance": 1, "ratio": 2}  # 0: a padding row; thickness<i>: 3 (in metres on a floor, like d)


class PriorRows(NamedTuple):
    """The solver's view of the priors: per row the column in the flattened parameters, how the stored entry
    maps to the natural value (1: d's chart max(x, floor), 2: exp, 3: a thickness's max(x, floor)), the mean
    and the scale s / sd."""

    index: jax.Array
    kind: jax.Array
    mean: jax.Array
    scale: jax.Array


def prior_residuals(params, rows):
    """(K,) prior rows at params (traceable): scale * (natural value - mean)."""
    flat = jnp.concatenate([jnp.ravel(x) for x in jax.tree_util.tree_leaves(params)])
    x = flat[rows.index]
    floor = jnp.where(rows.kind == 1, DISTANCE_FLOOR, ABSENT_THICKNESS)
    nat = jnp.where(rows.kind == 2, jnp.exp(jnp.where(rows.kind == 2, x, 0.0)), jnp.maximum(x, floor))
    return (nat - rows.mean) * rows.scale


def prior_width(n_priors):
    """Rows each (camera, frame) block gains for n_priors priors: an even count, so a block stays (M', 2)."""
    return 2 * ((int(n_priors) + 1) // 2)


def _bucket(n):
    """The priors' rows are padded (scale 0) to a multiple of PRIOR_BUCKET: one compiled program serves any
    number of priors up to it."""
    return PRIOR_BUCKET * max(1, -(-int(n) // PRIOR_BUCKET))


def with_prior_rows(r, prior):
    """(V, C, S) residual blocks -> (V, C, S + prior_width(K)): the (K,) prior rows in camera 0's block of
    frame 0, zeros elsewhere (traceable)."""
    V, C, _ = r.shape
    extra = jnp.zeros((V, C, prior_width(prior.shape[0])), r.dtype).at[0, 0, : prior.shape[0]].set(prior)
    return jnp.concatenate([r, extra], axis=-1)


def pixel_rows(r, C, V, M):
    """The (2 C V M,) pixel residuals of a flat residual vector, with or without prior rows (numpy)."""
    r = np.asarray(r).reshape(C, V, -1)
    return r[:, :, : 2 * M].reshape(-1)


def _pair(value, where):
    try:
        mean, sd = value
        mean, sd = float(mean), float(sd)
    except (TypeError, ValueError):
        raise ValueError(f"{where} must be a (mean, sd) pair of numbers, got {value!r}") from None
    if not (np.isfinite(mean) and np.isfinite(sd) and sd > 0):
        raise ValueError(f"{where} = ({mean!r}, {sd!r}): mean must be finite and sd finite and > 0")
    return mean, sd


def check_priors(priors, port_names, n_layers):
    """[(port index, group, mean, sd)] from {port: {group: (mean, sd)}}; n_layers: per port. ValueError naming
    the entry at fault (an unknown port or group, a sd <= 0, a distance or thickness <= 0)."""
    if priors is None:
        return []
    if not isinstance(priors, Mapping):
        raise ValueError(
            "priors must be a dict {port: {group: (mean, sd)}}, e.g. {'wall_a': {'distance': (0.44, 0.01)}}"
        )
    out = []
    for port, groups in priors.items():
        if port not in port_names:
            raise ValueError(f"priors names port {port!r}; the ports are {', '.join(map(str, port_names))}")
        if not isinstance(groups, Mapping):
            raise ValueError(f"priors[{port!r}] must be a dict group -> (mean, sd)")
        i = port_names.index(port)
        for group, value in groups.items():
            where = f"priors[{port!r}][{group!r}]"
            names = ["distance", "ratio"] + [f"thickness{j}" for j in range(n_layers[i])]
            expanded = [f"thickness{j}" for j in range(n_layers[i])] if group == "thickness" else [group]
            if group not in names + ["thickness"] or not expanded:
                raise ValueError(
                    f"{where}: unknown group; give one of {', '.join(names)} (the port has {n_layers[i]} "
                    "layers: give them with layers=)"
                )
            mean, sd = _pair(value, where)
            if mean <= 0:
                raise ValueError(f"{where}: the mean must be > 0 (a length [m] or a ratio), got {mean!r}")
            out += [(i, g, mean, sd) for g in expanded]
    return out


def _nominal_pair(value, where):
    """(mean, sd) of one nominal distance: a number x [m] (sd NOMINAL_SD_REL * x) or a (mean, sd) pair."""
    if isinstance(value, str) or not isinstance(value, (Sequence, np.ndarray)) or np.ndim(value) == 0:
        x = check_positive(value, where, "metres, a (mean, sd) pair or a dict port name -> either", False)
        return x, NOMINAL_SD_REL * x
    mean, sd = _pair(value, where)
    if mean <= 0:
        raise ValueError(f"{where}: the mean must be > 0 [m], got {mean!r}")
    return mean, sd


def with_nominal_distance(nominal_distance, priors, port_names):
    """`priors` ({port: {group: (mean, sd)}}, checked: `check_priors`) with `CalibOptions.nominal_distance`
    put in as each port's distance prior: a number x [m] is (x, NOMINAL_SD_REL * x), a pair is (mean, sd),
    either for every port, or a dict port name -> either (a port left out: none). ValueError naming the
    value at fault, and naming both where `priors` has that port's distance too."""
    if nominal_distance is None:
        return priors
    if isinstance(nominal_distance, Mapping):
        unknown = [p for p in nominal_distance if p not in port_names]
        if unknown:
            raise ValueError(
                f"nominal_distance names port {unknown[0]!r}; the ports are {', '.join(map(str, port_names))}"
            )
        given = {p: _nominal_pair(v, f"nominal_distance[{p!r}]") for p, v in nominal_distance.items()}
    else:
        pair = _nominal_pair(nominal_distance, "nominal_distance")
        given = dict.fromkeys(port_names, pair)
    out = {p: dict(gs) for p, gs in (priors or {}).items()}
    for p, pair in given.items():
        if "distance" in out.get(p, {}):
            raise ValueError(
                f"nominal_distance and priors[{p!r}]['distance'] both give the distance of port {p!r} (a "
                "nominal distance is a prior on it): give one of them"
            )
        out.setdefault(p, {})["distance"] = pair
    return out


def prior_rows(params, port_cameras, priors, sigma_px):
    """`PriorRows` of checked priors for a tree shaped like params; sigma_px: the pixel scale s."""
    cols = column_indices(params)
    index, kind = [], []
    for i, g, _, _ in priors:
        port = cols.port_of(port_cameras[i])
        if g == "distance":
            index.append(int(port.distance))
        elif g == "ratio":
            index.append(int(port.log_ratio))
        else:
            index.append(int(np.ravel(port.thickness)[int(g[9:])]))
        kind.append(_KIND.get(g, 3))
    pad = _bucket(len(priors)) - len(priors)  # rows of scale 0: residual 0, no column moved
    return PriorRows(
        np.asarray(index + [0] * pad, np.int32),
        np.asarray(kind + [0] * pad, np.int32),
        np.asarray([m for *_, m, _ in priors] + [0.0] * pad, np.float64),
        np.asarray([sigma_px / sd for *_, sd in priors] + [0.0] * pad, np.float64),
    )


def prior_z(value, mean, sd, std_post):
    """The standardised residual of a prior term at the fit: (value - mean) / sqrt(sd^2 - std_post^2), the
    residual over its own standard deviation (std_post: the posterior sigma, priors included). For a linear
    Gaussian model it equals (views' estimate - mean) / sqrt(sd_views^2 + sd^2), the disagreement of views and
    prior in their joint sigma; 0 where the views add nothing (std_post >= sd)."""
    var = sd**2 - min(float(std_post), sd) ** 2
    if not (np.isfinite(var) and var > 1e-12 * sd**2):
        return 0.0
    return float((value - mean) / np.sqrt(var))


def parse_prior_args(items):
    """CLI priors: each item "port.group=mean:sd" or the path of a JSON file {port: {group: [mean, sd]}};
    returns the dict `calibrate_rig` takes (ValueError naming the item)."""
    out = {}
    for item in items or ():
        if "=" not in item and Path(item).is_file():
            try:
                doc = json.loads(Path(item).read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as err:
                raise ValueError(f"--prior {item}: not a JSON file ({err})") from None
            if not isinstance(doc, dict) or not all(isinstance(v, dict) for v in doc.values()):
                raise ValueError(f"--prior {item}: expected a JSON object {{port: {{group: [mean, sd]}}}}")
            for port, groups in doc.items():
                out.setdefault(port, {}).update(groups)
            continue
        key, sep, value = item.partition("=")
        port, dot, group = key.rpartition(".")
        mean, colon, sd = value.partition(":")
        if not (sep and dot and colon and port and group):
            raise ValueError(
                f"--prior {item!r}: give port.group=mean:sd (e.g. wall_a.distance=0.44:0.01) or a JSON file"
            )
        try:
            out.setdefault(port, {})[group] = (float(mean), float(sd))
        except ValueError:
            raise ValueError(f"--prior {item!r}: mean and sd must be numbers") from None
    return out
