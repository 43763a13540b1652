"""Start values that need no guess from the user: pinhole pose per view (linear, no OpenCV), then a coarse
search over the port distance with the normal along the optical axis.

Pinhole poses come from a normalised DLT on undistorted normalised coordinates: a homography for planar
targets, a 3x4 projection for non-planar ones. Seen through a flat port the board looks closer by about the
ratio r (paraxially the depths shrink by 1/r, the lateral positions do not), so tvec_z is multiplied by r.
"""

import jax
import numpy as np

import flatport

# A target is planar if its thinnest extent is below this fraction of its largest.
PLANAR_RTOL = 1e-6
# Pose start: a corner is an outlier of the pinhole fit beyond this many median residuals, and never below
# OUTLIER_FLOOR_PX (the pinhole model itself misfits a view through a port by a few pixels).
OUTLIER_MEDIANS = 3.0
OUTLIER_FLOOR_PX = 3.0
UNDISTORT_BLOCK_ROWS = 1024


def normalised_coords(image_points, K, dist, valid_radius=None):
    """(M, 2) pixels -> undistorted normalised coordinates (x/z, y/z); NaN where undistortion fails.
    valid_radius: the lens' `distortion_valid_radius`, if already known."""
    K = np.asarray(K, np.float64)
    uv = np.asarray(image_points, np.float64)
    yn = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xn = (uv[:, 0] - K[0, 2] - K[0, 1] * yn) / K[0, 0]
    xn = np.stack([xn, yn], -1)
    out = np.empty_like(xn)
    # in blocks of one shape: one compilation serves every view and the stacked views (each new shape cost
    # ~3 s of XLA compilation in a first calibration)
    for lo in range(0, len(xn), UNDISTORT_BLOCK_ROWS):
        blk = xn[lo : lo + UNDISTORT_BLOCK_ROWS]
        padded = np.zeros((UNDISTORT_BLOCK_ROWS, 2))
        padded[: len(blk)] = blk
        xy, ok = flatport.undistort(jax.device_put(padded), jax.device_put(np.asarray(dist, np.float64)),
                                    valid_radius=valid_radius)  # fmt: skip
        xy = np.array(xy)[: len(blk)]
        xy[~np.asarray(ok)[: len(blk)]] = np.nan
        out[lo : lo + len(blk)] = xy
    return out


def plane_frame(obj):
    """(centre (3,), basis (3, 3) with the two in-plane axes first, flatness) of a point set (M, 3)."""
    c = obj.mean(axis=0)
    _, s, vt = np.linalg.svd(obj - c, full_matrices=False)
    B = vt.T.copy()
    if np.linalg.det(B) < 0:
        B[:, 2] *= -1
    return c, B, s[-1] / max(s[0], 1e-300)


def _normalise2(p):
    c = p.mean(axis=0)
    s = np.sqrt(2) / max(np.mean(np.linalg.norm(p - c, axis=1)), 1e-300)
    T = np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1]])
    return T, (p - c) * s


def _nearest_rotation(M):
    u, _, vt = np.linalg.svd(M)
    R = u @ vt
    if np.linalg.det(R) < 0:
        R = u @ np.diag([1, 1, -1]) @ vt
    return R


def pinhole_pose(obj, xy):
    """Board-to-camera (R, t) of points obj (M, 3) seen at normalised coordinates xy (M, 2), pinhole model."""
    c, B, flat = plane_frame(obj)
    if flat < PLANAR_RTOL:
        q = (obj - c) @ B[:, :2]
        Tq, qn = _normalise2(q)
        Tx, xn = _normalise2(xy)
        A = []
        for (X, Y), (u, v) in zip(qn, xn, strict=True):
            A.append([X, Y, 1, 0, 0, 0, -u * X, -u * Y, -u])
            A.append([0, 0, 0, X, Y, 1, -v * X, -v * Y, -v])
        # full_matrices=False: the (2M, 2M) U is not needed, and computing it took 100+ ms per view with
        # OpenBLAS threads on a busy machine (0.03 ms without)
        H = np.linalg.svd(np.asarray(A), full_matrices=False)[2][-1].reshape(3, 3)
        H = np.linalg.inv(Tx) @ H @ Tq
        lam = 2.0 / (np.linalg.norm(H[:, 0]) + np.linalg.norm(H[:, 1]))
        if H[2, 2] < 0:  # the board centre (q = 0) must be in front of the camera
            lam = -lam
        h1, h2, h3 = (H * lam).T
        Rp = _nearest_rotation(np.stack([h1, h2, np.cross(h1, h2)], axis=1))
        R = Rp @ B.T
        return R, h3 - R @ c
    # Non-planar: 3x4 DLT, P ~ [R | t] since the coordinates are already normalised.
    Xc = obj - c
    s = np.sqrt(3) / np.mean(np.linalg.norm(Xc, axis=1))
    Tx, xn = _normalise2(xy)
    A = []
    for X, (u, v) in zip(Xc * s, xn, strict=True):
        Xh = np.append(X, 1.0)
        A.append(np.concatenate([Xh, np.zeros(4), -u * Xh]))
        A.append(np.concatenate([np.zeros(4), Xh, -v * Xh]))
    P = np.linalg.inv(Tx) @ np.linalg.svd(np.asarray(A), full_matrices=False)[2][-1].reshape(3, 4)
    if P[2, 3] < 0:
        P = -P
    M = P[:, :3] * s
    R = _nearest_rotation(M)
    scale = np.mean(np.linalg.svd(M, compute_uv=False))
    t_c = P[:, 3] / scale  # camera position of the centroid
    return R, t_c - R @ c


def _pinhole_residuals(R, t, obj, xy):
    p = obj @ R.T + t
    return np.linalg.norm(p[:, :2] / p[:, 2:3] - xy, axis=1)


def robust_pinhole_pose(obj, xy, floor):
    """`pinhole_pose` that drops gross outliers: refit without the corners whose pinhole residual exceeds
    max(OUTLIER_MEDIANS x the median residual, floor) (normalised units) until the set is stable. A corner
    moved by tens of pixels otherwise tilts the DLT pose enough for LM to settle on a wrong pose of that view."""
    keep = np.ones(len(obj), bool)
    R, t = pinhole_pose(obj, xy)
    for _ in range(8):
        e = _pinhole_residuals(R, t, obj, xy)
        new = e <= max(OUTLIER_MEDIANS * float(np.median(e[keep])), floor)
        if new.sum() < 6 or np.array_equal(new, keep):
            break
        keep = new
        R, t = pinhole_pose(obj[keep], xy[keep])
    return R, t, keep


def initial_poses(objs, imgs, K, dist, ratio0, valid_radius=None):
    """(V, 6) [rvec, tvec] per view from pinhole DLT, depth scaled by ratio0; the board normals (V, 3); and per
    view a bool mask of the corners the DLT kept (False: gross outlier of the pinhole fit, or not undistortable)."""
    # one undistortion and one rotation conversion for all views: per-view JAX calls cost compile and dispatch
    xy_all = normalised_coords(np.concatenate(imgs), K, dist, valid_radius)
    splits = np.cumsum([len(img) for img in imgs])[:-1]
    Rs, ts, normals, kept = [], [], [], []
    for i, (obj, xy) in enumerate(zip(objs, np.split(xy_all, splits), strict=True)):
        ok = np.all(np.isfinite(xy), axis=1)
        if ok.sum() < 6:
            raise ValueError(
                f"image_points[{i}]: only {int(ok.sum())} corners lie inside the lens model's valid range; "
                "check K and dist (in-air intrinsics) or drop this view"
            )
        R, t, keep = robust_pinhole_pose(obj[ok], xy[ok], OUTLIER_FLOOR_PX / float(np.asarray(K)[0, 0]))
        k = np.zeros(len(obj), bool)
        k[np.flatnonzero(ok)[keep]] = True
        kept.append(k)
        Rs.append(R)
        ts.append(t * np.array([1.0, 1.0, ratio0]))
        normals.append(R @ plane_frame(obj)[1][:, 2])
    rvecs = flatport.rvecs_from_rotations(np.stack(Rs))
    return np.concatenate([rvecs, np.stack(ts)], axis=1), np.asarray(normals), kept


def distance_grid(poses, objs):
    """Candidate port distances [m] for the coarse search: log-spaced, all in front of every corner."""
    zmin = np.inf
    Rs = flatport.rotations_from_rvecs(np.asarray(poses)[:, :3])
    for p, obj, R in zip(poses, objs, Rs, strict=True):
        zmin = min(zmin, float(np.min(obj @ R.T[:, 2] + p[5])))
    hi = 0.5 * zmin if np.isfinite(zmin) and zmin > 0 else 0.3
    return np.geomspace(min(0.005, hi / 4), hi, 3)
