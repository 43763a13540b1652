"""Brown distortion fitted where two tools centre it differently, with the error it makes in pixels.

Both OpenCV's model (flatport's) and the peers' are linear in their coefficients, so the conversion is one
linear least-squares fit over a grid of the image; its worst pixel error on that grid is what the converter
states (and refuses above `max_error_px`).
"""

import numpy as np

import flatport

GRID = (41, 31)  # pixels of the fit and of the stated error: a 41 x 31 grid spanning the whole image
DEFAULT_MAX_ERROR_PX = 1e-3  # a conversion that is off by more than this is refused unless asked for


def image_grid_normalised(K, image_size):
    """(N, 2) normalised pinhole coordinates K^-1 (u, v) of a GRID over [0, W] x [0, H]."""
    W, H = image_size
    u, v = np.meshgrid(np.linspace(0.0, W, GRID[0]), np.linspace(0.0, H, GRID[1]))
    uv1 = np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    xy = np.linalg.solve(np.asarray(K, np.float64), uv1)
    return (xy[:2] / xy[2]).T


def opencv_distort(xy, dist):
    """OpenCV's distortion of normalised coordinates (N, 2) (flatport's one implementation), as numpy."""
    if len(dist) == 0:
        return np.asarray(xy, np.float64)
    return np.asarray(flatport.distort(np.asarray(xy, np.float64), np.asarray(dist, np.float64)))


def fit_opencv_dist(xy, target):
    """(k1, k2, p1, p2, k3) with OpenCV's distortion of xy (N, 2) closest to target (N, 2), least squares."""
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    ax = np.stack([x * r2, x * r2 * r2, 2 * x * y, r2 + 2 * x * x, x * r2**3], axis=1)
    ay = np.stack([y * r2, y * r2 * r2, r2 + 2 * y * y, 2 * x * y, y * r2**3], axis=1)
    return _lstsq(np.concatenate([ax, ay]), np.concatenate([target[:, 0] - x, target[:, 1] - y]))


def fit_brown_mm(xy_mm, target_mm):
    """OpenPTV's (k1, k2, k3, p1, p2) [mm powers] with its Brown distortion of xy_mm (N, 2) (sensor-centred
    metric image coordinates, y up) closest to target_mm, least squares."""
    x, y = xy_mm[:, 0], xy_mm[:, 1]
    r2 = x * x + y * y
    ax = np.stack([x * r2, x * r2 * r2, x * r2**3, r2 + 2 * x * x, 2 * x * y], axis=1)
    ay = np.stack([y * r2, y * r2 * r2, y * r2**3, 2 * x * y, r2 + 2 * y * y], axis=1)
    return _lstsq(np.concatenate([ax, ay]), np.concatenate([target_mm[:, 0] - x, target_mm[:, 1] - y]))


def _lstsq(A, b):
    scale = np.maximum(np.abs(A).max(axis=0), np.finfo(np.float64).tiny)  # columns of very different size
    coef = np.linalg.lstsq(A / scale, b, rcond=None)[0] / scale
    return coef


def check_error(error_px, max_error_px, what, path):
    """Refuse (ValueError) a conversion whose worst pixel error over the image exceeds max_error_px."""
    if not error_px <= max_error_px:
        raise ValueError(
            f"{path}: {what} cannot be converted exactly; the best fit is off by up to {error_px:.3g} px over "
            f"the image, more than max_error_px={max_error_px:g} (pass a larger max_error_px, "
            "--max-error-px in the CLI, to accept it)"
        )
