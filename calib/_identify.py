"""Identifiability from the geometry: does the information matrix of the views determine the parameters?

The Fisher information J^T J / sigma^2 (J: the exact Jacobian of the residuals) is scaled to unit diagonal
(so that metres, radians and log-ratios compare) and decomposed. A null direction (eigenvalue below
`NULL_RTOL` of the largest) is a combination of parameters the views cannot see at all: one view of a line
of corners leaves the rotation about the line free; a water tank seen from air leaves the wall's distance
free. The message names the parameters that carry the null direction, the rank and the condition number,
instead of counting views: one view of a non-planar target determines a pose and a port.
"""

import dataclasses

import numpy as np

from flatport import _config  # noqa: F401

from ._params import ABSENT_THICKNESS, DISTANCE_FLOOR, column_indices, flatten, get_group
from ._solve import jacobian

NULL_RTOL = 1e-12
# Report a parameter in a null direction when its share of the (unit) direction exceeds this.
SHARE = 0.05
# A view's target points are collinear when the second singular value of their spread is below this fraction
# of the first (rounding of coordinates given to ~1e-16 relative; a real board spans ~1).
COLLINEAR_RTOL = 1e-9


@dataclasses.dataclass(frozen=True)
class Identifiability:
    """rank and n (number of free parameters) of the scaled information; condition: largest over smallest
    eigenvalue (inf with null directions); null: one dict per null direction, {group: share} (shares sum to
    1, the largest first); zero: groups whose columns are identically zero (the residuals do not depend on
    them at all)."""

    rank: int
    n: int
    condition: float
    null: tuple
    zero: tuple

    @property
    def determined(self):
        return self.rank == self.n

    def describe(self):
        """Words for what is missing, e.g. 'information rank 127 of 128 (condition inf); not determined:
        distance (0.99), view 0 pose (0.01)'."""
        head = f"information rank {self.rank} of {self.n} (condition {self.condition:.3g})"
        parts = []
        if self.zero:
            parts.append("no effect on the pixels: " + ", ".join(self.zero))
        for d in self.null:
            parts.append(" + ".join(f"{g} ({w:.2f})" for g, w in d.items()))
        return head + ("; not determined: " + "; ".join(parts) if parts else "")


def analyse_information(J, groups):
    """`Identifiability` of the free columns of J.

    Args:
        J: (n_residuals, n) Jacobian of the free parameters only.
        groups: (n,) group name per column (e.g. "distance", "view 3 pose"), used in the report.
    """
    J = np.asarray(J, np.float64)
    groups = list(groups)
    if J.shape[1] != len(groups):
        raise ValueError(f"groups has {len(groups)} names for {J.shape[1]} columns")
    info = J.T @ J
    dg = np.sqrt(np.clip(np.diag(info), 0.0, None))
    zero_col = dg <= 1e-300 * max(float(dg.max(initial=0.0)), 1e-300)
    zero = tuple(dict.fromkeys(g for g, z in zip(groups, zero_col, strict=True) if z))
    keep = ~zero_col
    S = info[np.ix_(keep, keep)] / dg[keep][:, None] / dg[keep][None, :]
    w, V = np.linalg.eigh(S) if S.size else (np.zeros(0), np.zeros((0, 0)))
    wmax = max(float(w.max(initial=0.0)), 1e-300)
    null_mask = w <= NULL_RTOL * wmax
    names = [g for g, k in zip(groups, keep, strict=True) if k]
    null = []
    for v in V[:, null_mask].T:
        share = {}
        for g, c in zip(names, v * v, strict=True):
            share[g] = share.get(g, 0.0) + float(c)
        null.append({g: s for g, s in sorted(share.items(), key=lambda kv: -kv[1]) if s > SHARE})
    rank = int((~null_mask).sum())
    if null_mask.any() or zero_col.any() or rank == 0:
        cond = float("inf")
    else:
        cond = float(wmax / w.min())
    return Identifiability(rank, len(groups), cond, tuple(null), zero)


def column_groups(prob, params):
    """Group name per column of the flattened parameter vector of a one-camera problem: camera 0's groups
    ("normal", "distance", ...), "view <v> pose" for the board poses, "rig" for cam_from_ref."""
    cols = column_indices(params)
    names = np.array(["rig"] * flatten(params).size, dtype=object)
    for g in prob.group_names(0):
        names[np.ravel(get_group(cols, g))] = g
    for v, row in enumerate(np.asarray(cols.ref_from_board)):
        names[row] = f"view {v} pose"
    return names


def _free_report(prob, params, groups, weights, jac=None):
    # jac: a fit's Jacobian at params with these weights, whose free columns include `groups` and the poses
    # (held columns are zero, so the free ones are the same numbers): no Jacobian program to trace
    free = prob.mask(groups)
    m = flatten(free).astype(bool)
    J = (jacobian(params, prob.args(params, free, weights)) if jac is None else np.asarray(jac))[:, m]
    return analyse_information(J, column_groups(prob, params)[m])


def collinear_views(objs):
    """Indices of the views whose target points all lie on one line (or one point): such a view leaves the
    rotation about that line free, so it does not fix the board's pose. objs: list of (M_i, 3) [m]."""
    out = []
    for v, o in enumerate(objs):
        o = np.asarray(o, np.float64)
        s = np.linalg.svd(o - o.mean(axis=0), compute_uv=False) if len(o) > 1 else np.zeros(1)
        if len(s) < 2 or s[1] <= COLLINEAR_RTOL * max(float(s[0]), 1e-300):
            out.append(v)
    return out


def _views_text(views):
    return f"view {views[0]}" if len(views) == 1 else "views " + ", ".join(map(str, views))


def check_poses_determined(prob, params, weights=None, jac=None):
    """ValueError unless the views determine every board pose with the port held at params (the least a
    calibration needs); the message says which views do not fix their board's pose and why (corners on a
    line), what to do (drop them or use non-degenerate views), and the rank and condition of the
    information."""
    ident = _free_report(prob, params, [], weights, jac)
    if ident.determined:
        return
    line = collinear_views(prob.objs)
    named = [g for d in ident.null for g in d] + list(ident.zero)
    loose = sorted({int(g.split()[1]) for g in named if g.startswith("view ")} - set(line))
    why = []
    if line:
        why.append(
            f"the corners of {_views_text(line)} are collinear (all on one line), so "
            f"{'that view does' if len(line) == 1 else 'those views do'} not fix the board's pose (the "
            "rotation about the line is free)"
        )
    if loose:
        why.append(f"the board's pose in {_views_text(loose)} is not fixed by the view's corners")
    todo = _views_text(line + loose) if line or loose else "the degenerate views"
    raise ValueError(
        f"the views do not determine the board poses, even with the port held: {'; '.join(why) or 'a view'}. "
        f"Drop {todo}, or replace {'it with a view' if len(line + loose) == 1 else 'them with views'} whose "
        f"corners span a plane (a board seen whole, not edge-on) or of a non-planar target [{ident.describe()}]"
    )


def check_model_determined(prob, params, groups, weights=None):
    """ValueError if the information of the free groups (and the poses) at params has a null direction;
    the message names the groups it involves and how to hold them. A d or a thickness on its floor is left
    out: there its column is zero by construction (the bound is active; its verdict says so)."""
    if float(get_group(params, "distance")) <= DISTANCE_FLOOR:
        groups = [g for g in groups if g != "distance"]
    groups = [
        g for g in groups if not (g.startswith("thickness") and get_group(params, g) <= ABSENT_THICKNESS)
    ]
    ident = _free_report(prob, params, groups, weights)
    if not ident.determined:
        involved = [g for d in ident.null for g in d if not g.startswith("view")] + list(ident.zero)
        hint = ", ".join(dict.fromkeys(involved)) or "the poses"
        raise ValueError(
            f"the views do not determine the model: {ident.describe()}. Hold {hint} (fix=...), or let the "
            "model selection hold what the views do not determine (select=True)"
        )
