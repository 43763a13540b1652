"""A port normal that does not assume the port is near the optical axis: the axis from coplanarity.

Coplanarity (Agrawal et al., CVPR 2012, "A theory of multi-layer flat refractive geometry"): the camera-side
ray v of a pixel, the port's axis n through the camera centre and the refracted ray's target point P lie in
one plane (the plane of refraction), whatever d, the layers and the ratios. So (n x v) . P = 0 with
P = R X + t, i.e. v^T [n]x [R | t] X~ = 0: one linear equation per corner in the entries of
E = [n]x [r1 r2 t] (3 x 3, planar target, X~ = (x, y, 1)) or E = [n]x [R | t] (3 x 4, non-planar, X~ =
(X, Y, Z, 1)), solved by SVD like the eight-point algorithm. n is then the left null vector of E, shared
by all views: the left null vector of the views' E stacked side by side.

The axis is only as good as the views' departure from a pinhole camera (seen by a pinhole, v ~ [R | t] X~,
every [w]x [R | t] fits and the axis is arbitrary; so E's second-smallest singular value, relative to its
largest, is reported as the strength of the evidence). The multi-start of every calibration
(`_rig_global.global_search`) therefore tries it beside the fitted normal and the optical axis, and keeps the
start whose fit explains the corners best.
"""

import dataclasses

import numpy as np

# Tilted normals (`_ml_reference`'s starts): a ring at this tilt [deg], this many.
RING_TILT_DEG = 20.0
RING_SIZE = 4
# The coplanarity axis is tried only when tilted less than this from the optical axis [deg]: the normal's
# chart n ~ (a, b, 1) needs n_z > 0, and an axis near the image plane comes from views that do not show it
# (e.g. a line of corners, whose E is degenerate).
MAX_AXIS_TILT_DEG = 60.0


def _hartley2(p):
    """(T (3, 3), normalised points) for 2D points (M, 2): centroid to 0, mean distance sqrt(2)."""
    c = p.mean(axis=0)
    s = np.sqrt(2.0) / max(np.mean(np.linalg.norm(p - c, axis=1)), 1e-300)
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]]), (p - c) * s


def _hartley_n(X):
    """(T (k+1, k+1), normalised points) for points (M, k) of a target: centroid to 0, mean norm sqrt(k)."""
    k = X.shape[1]
    c = X.mean(axis=0)
    s = np.sqrt(k) / max(np.mean(np.linalg.norm(X - c, axis=1)), 1e-300)
    T = np.eye(k + 1)
    T[:k, :k] *= s
    T[:k, k] = -s * c
    return T, (X - c) * s


def target_coordinates(obj, flatness_rtol=1e-6):
    """Coordinates of a target's points for E: (M, 2) in the board plane if planar, else (M, 3) as given."""
    c = obj.mean(axis=0)
    _, s, vt = np.linalg.svd(obj - c, full_matrices=False)
    if s[-1] <= flatness_rtol * max(s[0], 1e-300):
        return (obj - c) @ vt[:2].T
    return obj


def coplanarity_matrix(target, xy):
    """E (3, k+1) with v^T E X~ = 0 for the rays v = (x, y, 1) of normalised image points xy (M, 2) and the
    target coordinates (M, k), k = 2 (planar) or 3, by SVD of the normalised linear system. Unit Frobenius norm.
    Needs M >= 3 (k + 1) - 1 corners."""
    Tv, vn = _hartley2(xy)
    Tx, Xn = _hartley_n(target)
    Vh = np.column_stack([vn, np.ones(len(vn))])
    Xh = np.column_stack([Xn, np.ones(len(Xn))])
    A = (Vh[:, :, None] * Xh[:, None, :]).reshape(len(xy), -1)  # row: vec(v X~^T), E row-major
    En = np.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, Xh.shape[1])
    E = Tv.T @ En @ Tx  # v_n^T E_n X_n = v^T (Tv^T E_n Tx) X
    return E / np.linalg.norm(E)


@dataclasses.dataclass(frozen=True)
class AxisEstimate:
    """The port axis from coplanarity: normal (3,), n_z > 0; strength: sigma_2 / sigma_1 of the stacked E
    (how far the views are from a pinhole camera; about 0 when they do not show the axis); residual:
    sigma_3 / sigma_2 (0 for noiseless views)."""

    normal: np.ndarray
    strength: float
    residual: float


def axis_from_coplanarity(objs, xys):
    """Port axis shared by all views from the coplanarity constraint (see the module docstring).

    Args:
        objs: list of (M_i, 3) target points per view; xys: list of (M_i, 2) undistorted normalised image
            coordinates (x/z, y/z), NaN rows ignored.
    Returns:
        `AxisEstimate`, or None when no view has enough corners.
    """
    blocks = []
    for obj, xy in zip(objs, xys, strict=True):
        ok = np.all(np.isfinite(xy), axis=1)
        target = target_coordinates(np.asarray(obj, np.float64)[ok])
        if ok.sum() < 3 * (target.shape[1] + 1) + 2:
            continue
        blocks.append(coplanarity_matrix(target, np.asarray(xy)[ok]))
    if not blocks:
        return None
    u, s, _ = np.linalg.svd(np.concatenate(blocks, axis=1))
    n = u[:, 2] * (1.0 if u[2, 2] >= 0 else -1.0)
    return AxisEstimate(n, float(s[1] / s[0]), float(s[2] / max(s[1], 1e-300)))


def tilted_ring(tilt_deg=RING_TILT_DEG, count=RING_SIZE, azimuth0_deg=45.0):
    """(count, 3) unit normals tilted by tilt_deg from the optical axis, evenly spread in azimuth."""
    t = np.radians(tilt_deg)
    az = np.radians(azimuth0_deg) + 2 * np.pi * np.arange(count) / count
    return np.stack([np.sin(t) * np.cos(az), np.sin(t) * np.sin(az), np.full(count, np.cos(t))], axis=-1)


def angle_deg(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    c = abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
