"""Lengths between triangulated points (fish snout to tail, scale bars) with their first-order uncertainty.

A length L = |P_a - P_b| of two independently triangulated points has variance g^T (C_a + C_b) g with
g = (P_a - P_b) / L (first order; the points' covariances from `triangulate(..., method="refined")`). The
relative standard deviation sigma_L / L is what stereo-video practice screens measurements on (a fish seen
end-on or far away gives an imprecise length whatever the method); `segment_lengths` returns it so a caller
can apply such a rule, e.g. keep sigma_L / L <= 0.2 %.

A core module (geometry of points and covariances, no triangulation): `flatport.advise` uses it for the
Cramér–Rao floor of the lengths; the public name is `flatport.reconstruct.segment_lengths`.
"""

import numpy as np

from . import _checks as checks
from ._typing import AnyArray, ArrayLike, Bool, Float, Real


def segment_lengths(
    points_a: Real[ArrayLike, "N 3"],
    points_b: Real[ArrayLike, "N 3"],
    cov_a: Real[ArrayLike, "N 3 3"],
    cov_b: Real[ArrayLike, "N 3 3"],
) -> tuple[Float[AnyArray, " N"], Float[AnyArray, " N"], Bool[AnyArray, " N"]]:
    """Lengths |P_a - P_b| (N,) [m], their standard deviations (N,) [m], and validity (N,).

    Args:
        points_a, points_b: (N, 3) points in one frame (rows paired), NaN rows allowed.
        cov_a, cov_b: (N, 3, 3) covariances of those points (e.g. `Triangulation.covariance`).
    Rows with a non-finite point or covariance, or a zero length, are invalid (NaN length and sigma). A finite
    covariance that is not symmetric positive semi-definite is a ValueError naming its row.
    """
    pa, pb = (checks.real_numpy(p, name) for p, name in ((points_a, "points_a"), (points_b, "points_b")))
    if pa.ndim != 2 or pa.shape[1] != 3 or pb.shape != pa.shape:
        raise ValueError(f"points_a and points_b must both be (N, 3), got {pa.shape} and {pb.shape}")
    try:
        ca, cb = (
            checks.covariances(c, name, pa.shape[0]) for c, name in ((cov_a, "cov_a"), (cov_b, "cov_b"))
        )
    except ValueError as err:
        if "must have shape" not in str(err):
            raise
        raise ValueError(f"cov_a and cov_b must both be ({pa.shape[0]}, 3, 3): {err}") from None
    d = pa - pb
    length = np.linalg.norm(d, axis=1)
    ok = np.isfinite(length) & (length > 0)
    ok &= np.all(np.isfinite(ca), axis=(1, 2)) & np.all(np.isfinite(cb), axis=(1, 2))
    g = np.where(ok[:, None], d / np.where(ok, length, 1.0)[:, None], 0.0)
    var = np.einsum("ni,nij,nj->n", g, np.where(ok[:, None, None], ca + cb, 0.0), g)
    sigma = np.sqrt(np.clip(var, 0.0, None))
    return np.where(ok, length, np.nan), np.where(ok, sigma, np.nan), ok
