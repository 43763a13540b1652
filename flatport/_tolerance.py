"""The cheapest Halley step count that meets a requested tolerance (error against run time, issue 5).

The refrax solver (`_raysolve`) starts from the geometric mean of a lower and an upper bound of the ray parameter
z (the tangent of the ray angle in the optically rarer medium) and takes a fixed number of Halley steps. Its
relative error after k steps, e_k (the larger of y's and u's), was measured as the worst case over every stress
family (`data_synth.stress`, 2 seeds x 300k points each, against the 8-step result), in classes of the ray angle
theta to the port normal in the rarer medium (air, for a camera in air: bounded by the field of view and the
port tilt). The start's error grows towards grazing rays; each step cubes it (Halley's cubic convergence,
e_{k+1} <= C e_k^3 with measured C <= 0.7 for k >= 1, C <= 1 assumed here):

    theta <=  20    30    40    45    50    60    70    80    85    89    90 deg
    e_1      4e-6  4e-5  2e-4  5e-4  9e-4  3e-3  6e-3  9e-3  2e-2  0.25  0.72
    e_2      1e-15 1e-15 2e-13 3e-12 3e-11 2e-9  3e-8  2e-7  4e-6  2e-3  2e-2
    e_3      float64 floor (<= 2.4e-14) up to 85 deg; 4e-9 (89 deg), 5e-6 (90 deg)

The bound used is B_1 = MARGIN e_1, B_2 = MARGIN e_2 (the measured values times a safety factor), then
B_{k+1} = B_k^3. It predicts e_3 <= 8e-6 at 90 deg (measured 5e-6) and full float64 convergence after 4 steps
everywhere: the library's default of 4. Below the convergence error sits the float64 rounding floor, a few
kappa * eps (kappa: the root's condition number), which no step count removes: tolerances below
`FLOAT64_FLOOR` get the converged setting.

`iterations_for_camera` turns a pixel tolerance into a relative one: a relative error eps_rel of the refrax's
lateral share moves the pixel by at most `pixel_sensitivity(camera, image_size)` * eps_rel.
"""

import jax.numpy as jnp
import numpy as np

from . import _checks as checks
from . import _config  # noqa: F401
from ._camera import RefractiveCamera

ANGLE_CLASSES_DEG = (20.0, 30.0, 40.0, 45.0, 50.0, 60.0, 70.0, 80.0, 85.0, 89.0, 90.0)
# Measured worst relative errors after 1 and 2 Halley steps (module docstring), per angle class.
MEASURED_E1 = (4.2e-6, 3.6e-5, 2.2e-4, 4.8e-4, 9.3e-4, 2.7e-3, 5.7e-3, 8.7e-3, 2.4e-2, 2.5e-1, 7.2e-1)
MEASURED_E2 = (7.1e-16, 8.1e-16, 1.9e-13, 3.1e-12, 3.4e-11, 1.8e-9, 2.8e-8, 1.5e-7, 3.9e-6, 2.2e-3, 1.9e-2)
MARGIN = 2.0  # safety factor on the measured worst cases (a third seed stays within it: tests)
FLOAT64_FLOOR = 1e-14  # below this the rounding floor (kappa * eps) dominates: no step count helps
MAX_ITERATIONS = 6


def _angle_class(max_angle_deg):
    a = float(np.asarray(checks.scalar(max_angle_deg, "max_angle_deg")))
    if a < 0 or a > 90:
        raise ValueError(f"max_angle_deg must be an angle in [0, 90] degrees, got {max_angle_deg!r}")
    return int(np.searchsorted(ANGLE_CLASSES_DEG, a - 1e-12))


def iteration_error_bound(k: int, max_angle_deg: float = 90.0) -> float:
    """Bound on the solver's relative error after k Halley steps for rays up to max_angle_deg (rarer medium)."""
    j = _angle_class(max_angle_deg)
    k = checks.integer(k, "k", 0, 1000, "k is a number of Halley steps")
    if k == 0:
        return 2.0  # the start lies within a factor ~2 of the root (measured e_0 <= 1.9)
    b = MARGIN * (MEASURED_E1[j] if k == 1 else MEASURED_E2[j])
    for _ in range(k - 2):
        b = b**3
    return max(b, 0.0)


def choose_iterations(tol_rel: float, max_angle_deg: float = 90.0) -> int:
    """Fewest Halley steps whose error bound is <= tol_rel (relative error of the refrax's y and u).

    max_angle_deg: the largest ray angle to the port normal in the rarer medium that the scene contains (90:
    anything). tol_rel at or below FLOAT64_FLOOR returns the step count that reaches the floor.
    """
    tol = checks.positive_float(tol_rel, "tol_rel", "a positive relative tolerance, e.g. 1e-12")
    tol = max(tol, FLOAT64_FLOOR)
    for k in range(1, MAX_ITERATIONS + 1):
        if iteration_error_bound(k, max_angle_deg) <= tol:
            return k
    return MAX_ITERATIONS


def _border_pixels(image_size, n=33):
    w, h = image_size
    s = np.linspace(0.0, 1.0, n)
    u = np.r_[s * (w - 1), s * (w - 1), np.zeros(n), np.full(n, w - 1.0)]
    v = np.r_[np.zeros(n), np.full(n, h - 1.0), s * (h - 1), s * (h - 1)]
    return np.c_[u, v]


def camera_max_angle_deg(camera, image_size):
    """Largest angle [deg] between a camera-side ray of the image (border pixels) and the port normal; 90 when
    the camera side is the denser medium (ratio < 1), where the rarer medium's rays are not bounded by the image."""
    if float(camera.port.ratio) < 1.0:
        return 90.0
    pix = _border_pixels(_check_size(image_size))
    v, ok = camera.camera_rays(pix)
    c = np.asarray(v @ camera.port.normal)[np.asarray(ok)]
    if c.size == 0:
        raise ValueError("no pixel of the image border has a valid ray; check image_size and dist")
    return float(np.degrees(np.arccos(np.clip(c.min(), -1.0, 1.0))))


def pixel_sensitivity(camera, image_size, rel=1e-7):
    """Max over the image border of |d pixel| / eps_rel when the refrax's lateral share is scaled by 1 + eps_rel."""
    pix = _border_pixels(_check_size(image_size))
    v, ok = camera.camera_rays(pix)
    n = camera.port.normal
    c = v @ n
    p = (camera.port.distance / jnp.where(c > 0, c, 1.0))[:, None] * v
    dn = (camera.port.distance * n)[None, :]
    q = dn + (1.0 + rel) * (p - dn)
    uv, ok2 = camera._pixels_from_homogeneous(q[:, 0], q[:, 1], q[:, 2], ok & (c > 0))
    uv0, _ = camera._pixels_from_homogeneous(p[:, 0], p[:, 1], p[:, 2], ok & (c > 0))
    d = np.linalg.norm(np.asarray(uv - uv0), axis=1)[np.asarray(ok2)]
    return float(np.max(d) / rel) if d.size else float("nan")


def iterations_for_camera(camera: "RefractiveCamera", tol_px: float, image_size: tuple[int, int]) -> int:
    """Fewest Halley steps (the `iterations` of `RefractiveCamera`) whose projection error is <= tol_px for
    points seen anywhere in an image of image_size = (width, height) pixels."""
    checks.instance(camera, "camera", RefractiveCamera, "flatport.RefractiveCamera")
    tol = checks.positive_float(tol_px, "tol_px", "a positive pixel tolerance, e.g. 0.01")
    angle = camera_max_angle_deg(camera, image_size)
    return choose_iterations(tol / pixel_sensitivity(camera, image_size), angle)


def _check_size(image_size):
    try:
        w, h = (checks.integer(x, "image_size", 2, 1 << 20) for x in image_size)
    except (TypeError, ValueError) as err:
        raise ValueError(f"image_size must be (width, height) >= (2, 2) pixels, got {image_size!r}") from err
    if w < 2 or h < 2:
        raise ValueError(f"image_size must be (width, height) >= (2, 2) pixels, got {image_size!r}")
    return w, h
