"""Covariance of the estimate from the Jacobian, and the Cramér–Rao bound at the truth.

Both are (J^T J / sigma^2)^-1 over the free parameters: at the estimate with sigma from the residuals (the
reported uncertainty), at the truth with the true sigma (the bound no unbiased estimator beats, for Gaussian
pixel noise). Board poses are nuisance parameters: they are part of the inversion (so the port's variances are
marginal over them) and only the port blocks are reported, in natural units (d, r, thickness in metres or
plain, not in log space; the normal as its chart (a, b) and as an angle).
"""

import dataclasses

import numpy as np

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

    def correlation(self, a: str, b: str) -> float:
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


def _normal_jacobian(ab):
    """(3, 2) d n / d(a, b) for n = (a, b, 1) / |(a, b, 1)|: (I - n n^T) / |v| restricted to a, b."""
    v = np.array([ab[0], ab[1], 1.0])
    s = np.linalg.norm(v)
    n = v / s
    return ((np.eye(3) - np.outer(n, n)) / s)[:, :2]


GRAM_BLOCK_ROWS = 512


def gram(J):
    """J^T J of a Jacobian (n_res, n): by blocks of rows, each over the columns it touches. A calibration's
    Jacobian is block-sparse (a frame's rows touch its own pose columns and the shared ones); the small
    products also keep OpenBLAS single-threaded, where its threads made the one large product 5-30x slower
    on a loaded 2-core machine."""
    A = np.zeros((J.shape[1], J.shape[1]))
    for lo in range(0, J.shape[0], GRAM_BLOCK_ROWS):
        B = J[lo : lo + GRAM_BLOCK_ROWS]
        nz = np.flatnonzero(np.any(B != 0, axis=0))
        if nz.size:
            Bn = B[:, nz]
            A[np.ix_(nz, nz)] += Bn.T @ Bn
    return A


def covariance(J, free, sigma, entries, normals=()):
    """Uncertainty from a Jacobian J (n_res, n_params), the free columns (bool (n_params,)) and the pixel
    sigma. entries: (name, column, d natural / d internal) of the parameters to report, in report order;
    normals: (prefix, column a, column b, (a, b)) of each port normal chart, reported as an angle."""
    free_cols = np.flatnonzero(free)
    Jf = J[:, free_cols]
    info = gram(Jf) / sigma**2
    cov, undet, cond = _scaled_inverse(info)
    pos = {int(k): i for i, k in enumerate(free_cols)}
    names, rows, grads, std = [], [], [], {}
    for name, col, grad in entries:
        if col in pos:
            names.append(name)
            rows.append(pos[col])
            grads.append(grad)
    normal_deg = {}
    for prefix, col_a, col_b, ab in normals:
        # angular std of the normal n = (a, b, 1)/|.|: sqrt(trace(G C G^T)) with G = dn/d(a, b)
        if col_a in pos and col_b in pos:
            ia, ib = pos[col_a], pos[col_b]
            Gn = _normal_jacobian(ab)
            C = cov[np.ix_([ia, ib], [ia, ib])]
            bad = undet[ia] or undet[ib]
            normal_deg[prefix] = np.inf if bad else float(np.degrees(np.sqrt(np.trace(Gn @ C @ Gn.T))))
    rows = np.asarray(rows, int)
    g = np.asarray(grads)
    C = cov[np.ix_(rows, rows)] * g[:, None] * g[None, :] if len(rows) else np.zeros((0, 0))
    sd = np.sqrt(np.clip(np.diag(C), 0, None))
    for k, name in enumerate(names):
        std[name] = np.inf if undet[rows[k]] else float(sd[k])
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = C / sd[:, None] / sd[None, :]
    return Uncertainty(tuple(names), std, corr, normal_deg, float(cond), C)
