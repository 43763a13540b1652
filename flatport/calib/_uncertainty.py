"""Covariance of the estimate from the Jacobian, and the Cramér–Rao bound at the truth.

Both are (J^T J / sigma^2)^-1 over the free parameters: at the estimate with sigma from the residuals (the
reported uncertainty), at the truth with the true sigma (the bound no unbiased estimator beats, for Gaussian
pixel noise). Board poses are nuisance parameters: they are part of the inversion (so the port's variances are
marginal over them) and only the port blocks are reported, in natural units (d, r, thickness in metres or
plain, not in log space; the normal as its chart (a, b) and as an angle).
"""

import dataclasses

import numpy as np

from flatport import _config  # noqa: F401

from ._params import block_size, distance_chart_slope, natural_names

# Eigenvalues of the correlation-scaled information below this fraction of the largest count as zero: the
# directions that carry them are not determined by the views (std reported as inf).
NULL_RTOL = 1e-12


@dataclasses.dataclass(frozen=True)
class Uncertainty:
    """Marginal uncertainties of the port parameters (natural units).

    names: free port parameters (e.g. "distance", "right_ratio"); std: dict name -> standard deviation (inf
    when the views do not determine it); corr: (P, P) correlation matrix in the order of `names`;
    normal_deg: dict camera prefix ("" mono, "left_"/"right_") -> angular std of the port normal [deg];
    condition: condition number of the correlation-scaled information (all free parameters, poses included).
    """

    names: tuple
    std: dict
    corr: np.ndarray
    normal_deg: dict
    condition: float
    covariance: np.ndarray = dataclasses.field(repr=False, default=None)

    def correlation(self, a, b):
        return float(self.corr[self.names.index(a), self.names.index(b)])


def _scaled_inverse(info):
    """Pseudo-inverse of a PSD information matrix via correlation scaling; inf variance on null directions."""
    dg = np.sqrt(np.clip(np.diag(info), 0, None))
    zero = dg <= 1e-300 * max(dg.max(), 1e-300)
    ds = np.where(zero, 1.0, dg)
    S = info / ds[:, None] / ds[None, :]
    w, V = np.linalg.eigh(S)
    wmax = max(w.max(), 1e-300)
    null = w <= NULL_RTOL * wmax
    cov_s = (V[:, ~null] / w[~null]) @ V[:, ~null].T
    cov = cov_s / ds[:, None] / ds[None, :]
    undetermined = zero | (np.abs(V[:, null]) > 1e-3).any(axis=1) if null.any() else zero
    cond = wmax / w[~null].min() if (~null).any() else np.inf
    if null.any():
        cond = np.inf
    return cov, undetermined, cond


def _natural_jacobian(block):
    """d natural_block / d block: diagonal, exp() on the log entries, u / d on d's chart (closed form; numpy, no dispatch)."""
    block = np.asarray(block, np.float64)
    L = block.shape[0] - 8
    g = np.ones_like(block)
    g[3 : 4 + L] = np.exp(block[3 : 4 + L])
    g[2] = distance_chart_slope(block[2])
    return np.diag(g)


def _normal_jacobian(ab):
    """(3, 2) d n / d(a, b) for n = (a, b, 1) / |(a, b, 1)|: (I - n n^T) / |v| restricted to a, b."""
    v = np.array([ab[0], ab[1], 1.0])
    s = np.linalg.norm(v)
    n = v / s
    return ((np.eye(3) - np.outer(n, n)) / s)[:, :2]


def covariance(J, mask, sigma, blocks, extra=()):
    """Uncertainty from a Jacobian J (n_res, n_params), free mask (n_params,), pixel sigma, and the port blocks
    as a list of (prefix, start, n_layers, y_block) with y_block the block's internal values; `extra` lists
    (name, index) of further entries reported as they are (e.g. the rig's rvec and t)."""
    free = np.flatnonzero(mask)
    Jf = J[:, free]
    info = Jf.T @ Jf / sigma**2
    cov, undet, cond = _scaled_inverse(info)
    pos = {int(k): i for i, k in enumerate(free)}
    names, rows, grads, std = [], [], [], {}
    normal_deg = {}
    for prefix, start, L, yb in blocks:
        nb = block_size(L)
        G = _natural_jacobian(yb)  # diagonal
        nat_names = natural_names(L, prefix)
        for j in range(nb):
            if start + j in pos:
                names.append(nat_names[j])
                rows.append(pos[start + j])
                grads.append(G[j, j])
        # angular std of the normal n = (a, b, 1)/|.|: sqrt(trace(G C G^T)) with G = dn/d(a, b)
        if start in pos and start + 1 in pos:
            ia, ib = pos[start], pos[start + 1]
            Gn = _normal_jacobian(yb[:2])
            C = cov[np.ix_([ia, ib], [ia, ib])]
            bad = undet[ia] or undet[ib]
            normal_deg[prefix] = np.inf if bad else float(np.degrees(np.sqrt(np.trace(Gn @ C @ Gn.T))))
    for name, k in extra:
        if k in pos:
            names.append(name)
            rows.append(pos[k])
            grads.append(1.0)
    rows = np.asarray(rows, int)
    g = np.asarray(grads)
    C = cov[np.ix_(rows, rows)] * g[:, None] * g[None, :] if len(rows) else np.zeros((0, 0))
    sd = np.sqrt(np.clip(np.diag(C), 0, None))
    for k, name in enumerate(names):
        std[name] = np.inf if undet[rows[k]] else float(sd[k])
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = C / sd[:, None] / sd[None, :]
    return Uncertainty(tuple(names), std, corr, normal_deg, float(cond), C)


def cramer_rao_bound(
    object_points,
    K,
    dist,
    port,
    rvecs,
    tvecs,
    sigma_px,
    *,
    free=("normal", "distance", "ratio", "thickness"),
):
    """Cramér–Rao bound of the port parameters of one camera at the truth.

    Args:
        object_points: list of (M_i, 3) board points per view. K (3, 3), dist: the camera's lens.
        port: the true `flatport.FlatPort`. rvecs, tvecs: (V, 3) true board-to-camera poses.
        sigma_px: standard deviation of the pixel noise per coordinate.
        free: parameter groups estimated ("normal", "distance", "ratio", "thickness" (all layers),
            "intrinsics"); the poses are always estimated.
    Returns:
        `Uncertainty` (std in natural units: distance/thickness [m], ratio, normal chart; normal_deg[""]).
    """
    from ._mono import mono_problem  # late import: _mono builds on this module

    return mono_problem(object_points, K, dist, port, rvecs, tvecs, free).bound(sigma_px)
